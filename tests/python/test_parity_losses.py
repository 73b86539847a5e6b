"""Parity of SSIM, the photometric error and the five loss terms (eq. 19-23) with the plain PyTorch
implementation, outputs and gradients, float32 and float64, paper and reference forms."""
import numpy as np
import pytest
import torch

import insta_dm
import reference_impl as R
from helpers import DTYPES, PRESETS, assert_close, hi, np_, options, ref_grads, smooth_field, upstream


def images(seed, dtype, B=2, C=3, H=18, W=26, noise=0.05):
    """A target and a "synthesized" image that differs from it by smooth structure plus noise."""
    rng = np.random.default_rng(seed)
    target = smooth_field(rng, B, C, H, W)
    synth = target + smooth_field(rng, B, C, H, W, amplitude=0.05, offset=0.0) + rng.normal(0, noise, target.shape)
    return torch.tensor(target, dtype=dtype), torch.tensor(synth, dtype=dtype)


def masks_and_weights(seed, dtype, B=2, H=18, W=26):
    rng = np.random.default_rng(seed)
    valid = (rng.uniform(size=(B, 1, H, W)) < 0.8).astype(np.float64)
    weight = valid * rng.uniform(0.2, 1.0, size=(B, 1, H, W))
    return torch.tensor(weight, dtype=dtype), torch.tensor(valid, dtype=dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_ssim(dtype):
    x, y = images(1, dtype)
    out = insta_dm.ssim(np_(x), np_(y))
    lx, ly = hi(x).requires_grad_(), hi(y).requires_grad_()
    ref = R.ssim(lx, ly)
    assert_close(out, ref, dtype, "ssim")
    assert_close(insta_dm.ssim(np_(x), np_(x)), torch.ones_like(hi(x)), dtype, "ssim(x, x)")
    g = upstream(x.shape, dtype, 1)
    gx, gy = insta_dm.ssim_backward(np_(x), np_(y), np_(g))
    rx, ry = ref_grads([(ref, hi(g))], [lx, ly])
    assert_close(gx, rx, dtype, "grad x")
    assert_close(gy, ry, dtype, "grad y")
    # other constants
    out = insta_dm.ssim(np_(x), np_(y), c1=1e-3, c2=2e-3)
    assert_close(out, R.ssim(hi(x), hi(y), 1e-3, 2e-3), dtype, "ssim (c1, c2)")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("preset", PRESETS)
def test_photometric_error(dtype, preset):
    opt = options(preset)
    t, s = images(2, dtype, noise=0.3 if preset == "reference" else 0.05)  # exercise the clamps
    out = insta_dm.photometric_error(np_(t), np_(s), preset=preset)
    lt, ls = hi(t).requires_grad_(), hi(s).requires_grad_()
    ref = R.photometric_error(lt, ls, opt)
    assert_close(out, ref, dtype, "photometric_error")
    g = upstream(ref.shape, dtype, 2)
    gt, gs = insta_dm.photometric_error_backward(np_(t), np_(s), np_(g), preset=preset)
    rt, rs = ref_grads([(ref, hi(g))], [lt, ls])
    assert_close(gt, rt, dtype, "grad target")
    assert_close(gs, rs, dtype, "grad synthesized")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("gamma", [None, 0.5, 0.0])
@pytest.mark.parametrize("support", [None, "pixel", "window"])
def test_reconstruction_loss(dtype, preset, gamma, support):
    opt = options(preset, ssim_gamma=gamma, reconstruction_support=support)
    t, s = images(3, dtype)
    w, m = masks_and_weights(3, dtype)
    loss, det = insta_dm.reconstruction_loss(np_(t), np_(s), np_(w), np_(m), preset=preset, ssim_gamma=gamma,
                                             reconstruction_support=support, details=True)
    leaves = [hi(a).requires_grad_() for a in (t, s, w)]
    ref = R.reconstruction_loss(leaves[0], leaves[1], leaves[2], hi(m), opt)
    assert_close(torch.tensor(loss, dtype=dtype), ref, dtype, "L_r")
    assert_close(det["photometric_map"], R.photometric_error(hi(t), hi(s), opt), dtype, "photometric map")
    gt, gs, gw = insta_dm.reconstruction_loss_backward(np_(t), np_(s), np_(w), np_(m), 0.7, preset=preset,
                                                       ssim_gamma=gamma, reconstruction_support=support)
    rt, rs, rw = torch.autograd.grad(0.7 * ref, leaves)
    assert_close(gt, rt, dtype, "grad target")
    assert_close(gs, rs, dtype, "grad synthesized")
    assert_close(gw, rw, dtype, "grad weight")


@pytest.mark.parametrize("dtype", DTYPES)
def test_reconstruction_loss_empty_mask(dtype):
    t, s = images(4, dtype)
    z = torch.zeros(t.shape[0], 1, *t.shape[2:], dtype=dtype)
    assert insta_dm.reconstruction_loss(np_(t), np_(s), np_(z), np_(z)) == 0.0
    grads = insta_dm.reconstruction_loss_backward(np_(t), np_(s), np_(z), np_(z))
    assert all(not np.any(g) for g in grads)


def depth_pair(seed, dtype, B=2, H=16, W=22):
    rng = np.random.default_rng(seed)
    a = 2 + 2 * smooth_field(rng, B, 1, H, W, amplitude=0.2, offset=0.0)
    b = a * (1 + rng.normal(0, 0.1, a.shape))
    mask = (rng.uniform(size=a.shape) < 0.7).astype(np.float64)
    return [torch.tensor(v, dtype=dtype) for v in (a, b, mask)]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("with_mask", [True, False])
def test_depth_inconsistency_and_geometric_loss(dtype, with_mask):
    a, b, m = depth_pair(5, dtype)
    mask = m if with_mask else None
    out = insta_dm.depth_inconsistency(np_(a), np_(b), np_(mask))
    la, lb = hi(a).requires_grad_(), hi(b).requires_grad_()
    ref = R.depth_inconsistency(la, lb, hi(mask))
    assert_close(out, ref, dtype, "D^diff")
    g = upstream(a.shape, dtype, 5)
    ga, gb = insta_dm.depth_inconsistency_backward(np_(a), np_(b), np_(g), np_(mask))
    ra, rb = ref_grads([(ref, hi(g))], [la, lb])
    assert_close(ga, ra, dtype, "grad a")
    assert_close(gb, rb, dtype, "grad b")

    dd = torch.as_tensor(out)
    loss = insta_dm.geometric_consistency_loss(np_(dd), np_(m))
    ld = hi(dd).requires_grad_()
    ref_loss = R.geometric_consistency_loss(ld, hi(m))
    assert_close(torch.tensor(loss, dtype=dtype), ref_loss, dtype, "L_g")
    g_dd = insta_dm.geometric_consistency_loss_backward(np_(dd), np_(m), 1.5)
    (r_dd,) = torch.autograd.grad(1.5 * ref_loss, [ld])
    assert_close(g_dd, r_dd, dtype, "grad ddiff")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("form", ["paper", "reference"])
def test_smoothness_loss(dtype, form):
    opt = options(smoothness=form)
    rng = np.random.default_rng(6)
    depth = torch.tensor(2 + smooth_field(rng, 2, 1, 16, 22, amplitude=0.3, offset=0) + rng.normal(0, 0.05, (2, 1, 16, 22)),
                         dtype=dtype)
    image = torch.tensor(smooth_field(rng, 2, 3, 16, 22) + rng.normal(0, 0.05, (2, 3, 16, 22)), dtype=dtype)
    loss = insta_dm.smoothness_loss(np_(depth), np_(image), smoothness=form)
    ld = hi(depth).requires_grad_()
    ref = R.smoothness_loss(ld, hi(image), opt)
    assert_close(torch.tensor(loss, dtype=dtype), ref, dtype, "L_s")
    g = insta_dm.smoothness_loss_backward(np_(depth), np_(image), 2.0, smoothness=form)
    (rg,) = torch.autograd.grad(2.0 * ref, [ld])
    assert_close(g, rg, dtype, "grad depth")
    # the presets select the forms
    assert insta_dm.smoothness_loss(np_(depth), np_(image), preset="reference") == pytest.approx(
        insta_dm.smoothness_loss(np_(depth), np_(image), smoothness="reference"), rel=0, abs=0)


def instance_scene(seed, dtype, B=2, N=3, H=16, W=22):
    rng = np.random.default_rng(seed)
    td = 3 + 3 * smooth_field(rng, B, 1, H, W, amplitude=0.1, offset=0)
    wd = 3.2 + 3 * smooth_field(rng, B, 1, H, W, amplitude=0.1, offset=0)
    tm = np.zeros((B, N, H, W))
    wm = np.zeros((B, N, H, W))
    for b in range(B):
        for k in range(N):
            y0, x0 = rng.integers(0, H - 5), rng.integers(0, W - 5)
            tm[b, k, y0:y0 + rng.integers(2, 6), x0:x0 + rng.integers(2, 6)] = 1
            wm[b, k, y0 + 1:y0 + rng.integers(3, 6), x0:x0 + rng.integers(2, 6)] = 1
    wm[0, N - 1] = 0  # an instance without a warped mask: invalid for L_t
    trans = rng.normal(0, 0.3, (B, N, 3))
    K = np.array([[[20.0, 0, 10.5], [0, 19, 7.5], [0, 0, 1]]] * B)
    return [torch.tensor(v, dtype=dtype) for v in (trans, td, tm, wd, wm, K)]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("constant", [True, False])
def test_translation_prior_loss(dtype, constant):
    opt = options(translation_prior_constant=constant)
    trans, td, tm, wd, wm, K = instance_scene(7, dtype)
    args = [np_(a) for a in (trans, td, tm, wd, wm, K)]
    loss, det = insta_dm.translation_prior_loss(*args, translation_prior_constant=constant, details=True)
    leaves = [hi(a).requires_grad_() for a in (trans, td, wd)]
    ref = R.translation_prior_loss(leaves[0], leaves[1], hi(tm), leaves[2], hi(wm), hi(K), opt)
    assert_close(torch.tensor(loss, dtype=dtype), ref, dtype, "L_t")
    assert det["valid"][0, -1] == 0 and det["valid"].sum() == det["valid"].size - 1
    gt, gtd, gwd = insta_dm.translation_prior_loss_backward(*args, 1.3, translation_prior_constant=constant)
    rt, rtd, rwd = torch.autograd.grad(1.3 * ref, leaves, allow_unused=True)
    assert_close(gt, rt, dtype, "grad translation")
    assert_close(gtd, rtd, dtype, "grad target depth", nonzero=not constant)
    assert_close(gwd, rwd, dtype, "grad warped depth", nonzero=not constant)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("detach", [True, False])
@pytest.mark.parametrize("pixel_height", ["rows_spanned", "max_minus_min"])
def test_height_loss(dtype, detach, pixel_height):
    opt = options(height_detach_mean_depth=detach, pixel_height=pixel_height)
    _, depth, masks, _, _, K = instance_scene(8, dtype)
    p_h = 0.9
    loss = insta_dm.height_loss(np_(depth), np_(masks), np_(K), p_h, pixel_height=pixel_height,
                                height_detach_mean_depth=detach)
    ld = hi(depth).requires_grad_()
    lp = torch.tensor(p_h, dtype=torch.float64, requires_grad=True)
    ref = R.height_loss(ld, hi(masks), hi(K), lp, opt)
    assert_close(torch.tensor(loss, dtype=dtype), ref, dtype, "L_h")
    gd, gp = insta_dm.height_loss_backward(np_(depth), np_(masks), np_(K), p_h, 0.5, pixel_height=pixel_height,
                                           height_detach_mean_depth=detach)
    rd, rp = torch.autograd.grad(0.5 * ref, [ld, lp])
    assert_close(gd, rd, dtype, "grad depth")
    assert_close(torch.tensor(gp, dtype=dtype), rp, dtype, "grad height prior")


@pytest.mark.parametrize("dtype", DTYPES)
def test_height_loss_without_instances_is_zero(dtype):
    _, depth, masks, _, _, K = instance_scene(9, dtype)
    assert insta_dm.height_loss(np_(depth), np_(masks * 0), np_(K), 0.02) == 0.0
    # the presets select h_k: rows spanned (paper) or max row - min row (reference)
    ref = insta_dm.height_loss(np_(depth), np_(masks), np_(K), 0.9, preset="reference")
    assert ref == insta_dm.height_loss(np_(depth), np_(masks), np_(K), 0.9, pixel_height="max_minus_min")
    assert ref != insta_dm.height_loss(np_(depth), np_(masks), np_(K), 0.9)
    gd, gp = insta_dm.height_loss_backward(np_(depth), np_(masks * 0), np_(K), 0.02)
    assert not np.any(gd) and gp == 0.0
