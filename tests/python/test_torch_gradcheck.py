"""insta_dm.torch: the autograd Functions' backward (the library's analytic backward) against
torch.autograd.gradcheck in float64, and their forward against the numpy bindings. Sample points
are kept away from integer pixel positions, rounding boundaries and z-buffer ties (seeds are
searched until the inputs are generic in that sense), where the functions are not differentiable."""
import numpy as np
import pytest
import torch
from torch.autograd import gradcheck

import insta_dm
import insta_dm.torch as idt
import reference_impl as R
from helpers import make_K, make_pose, np_, options, smooth_field

D = torch.float64


def t(a, grad=False):
    x = torch.tensor(a, dtype=D)
    return x.requires_grad_() if grad else x


def generic_inverse_scene(B=2, C=2, H=6, W=7, start=0, eps=1e-3, **kw):
    """The first seed whose sample points are all > eps from integer coordinates."""
    for seed in range(start, start + 200):
        rng = np.random.default_rng(seed)
        image = smooth_field(rng, B, C, H, W, amplitude=0.3)
        depth = 2 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0)
        ref = 2 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0)
        pose = make_pose(rng, B, kw.get("t", 0.2), kw.get("r", 0.05))
        K = make_K(B, H, W, rng)
        u, v = R.sample_coordinates(t(depth), t(pose), t(K), options())
        if bool((R.distance_to_integer(u) > eps).all() and (R.distance_to_integer(v) > eps).all()):
            return image, depth, pose, K, ref
    raise AssertionError("no generic seed found")


@pytest.mark.parametrize("preset", ["paper", "reference"])
@pytest.mark.parametrize("padding", ["zeros", "border"])
def test_inverse_warp_gradcheck(preset, padding):
    image, depth, pose, K, ref = generic_inverse_scene(start=100 + 10 * (padding == "border"))
    opt = idt.resolve_options(preset, padding=padding)
    Kt = t(K)

    def f(img, d, p, r):
        w, valid, z, s = idt.InverseWarp.apply(img, d, p, Kt, r, opt)
        assert not valid.requires_grad
        return w, z, s

    assert gradcheck(f, (t(image, True), t(depth, True), t(pose, True), t(ref, True)))
    # without ref_depth, and the forward equals the numpy binding
    out = idt.inverse_warp(t(image), t(depth), t(pose), Kt, preset=preset, padding=padding)
    assert len(out) == 3
    for a, b in zip(out, insta_dm.inverse_warp(image, depth, pose, K, preset=preset, padding=padding)):
        np.testing.assert_array_equal(a.numpy(), b)


def generic_forward_scene(opt, B=2, C=2, H=6, W=7, N=1, start=0):
    """The first seed whose sub-pixels are > 1e-3 px from rounding boundaries, whose z-buffer keys
    are > 1e-4 apart (relative), and (inverse_resample) whose resampling points are off integers."""
    for seed in range(start, start + 500):
        rng = np.random.default_rng(seed)
        image = smooth_field(rng, B, C, H, W, amplitude=0.3)
        depth = 2 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.1, offset=0)
        pose = make_pose(rng, B, 0.15, 0.04)
        K = make_K(B, H, W, rng)
        masks = (rng.uniform(size=(B, N, H, W)) < 0.5).astype(np.float64)
        fw = R.forward_warp(t(image), t(depth), t(pose), t(K), t(masks), opt, eps=(1e-3, 1e-4))
        if bool(fw["unstable"].any()) or float(fw["valid"].mean()) < 0.5:
            continue
        if opt["forward_image"] == "inverse_resample":
            u, v = R.sample_coordinates(fw["depth"], R.pose_inverse(t(pose)), t(K), opt)
            if not bool((R.distance_to_integer(u) > 1e-3).all() and (R.distance_to_integer(v) > 1e-3).all()):
                continue
        return image, depth, pose, K, masks
    raise AssertionError("no generic seed found")


@pytest.mark.parametrize("preset,over", [("paper", {}), ("paper", {"alpha": 1}), ("reference", {"detach": False}),
                                         ("reference", {}), ("paper", {"splat_rounding": "truncate", "alpha": 3})])
def test_forward_warp_gradcheck(preset, over):
    opt = idt.resolve_options(preset, **over)
    image, depth, pose, K, masks = generic_forward_scene(opt.to_dict(), start=200)
    Kt, Mt = t(K), t(masks)
    detached = opt.to_dict()["detach_forward_warp"]

    if detached:  # the reference: no gradient to depth or pose, so only the image is an input
        def f(img):
            w, d, valid, idx, m = idt.ForwardWarp.apply(img, t(depth), t(pose), Kt, Mt, opt)
            return w
        assert gradcheck(f, (t(image, True),))
        w, d, *_ = idt.ForwardWarp.apply(t(image, True), t(depth, True), t(pose, True), Kt, Mt, opt)
        (w.sum() + d.sum()).backward()
        return

    def f(img, dep, p):
        w, d, valid, idx, m = idt.ForwardWarp.apply(img, dep, p, Kt, Mt, opt)
        assert not (valid.requires_grad or idx.requires_grad or m.requires_grad)
        return w, d

    assert gradcheck(f, (t(image, True), t(depth, True), t(pose, True)))
    out = idt.forward_warp(t(image), t(depth), t(pose), Kt, masks=Mt, preset=preset, **over)
    ref = insta_dm.forward_warp(image, depth, pose, K, masks=masks, preset=preset, **over)
    for a, b in zip(out, ref):
        np.testing.assert_array_equal(a.numpy(), b)


def reconstruction_inputs(seed, N=2, B=2, C=2, H=7, W=9):
    rng = np.random.default_rng(seed)
    m = np.zeros((B, N, H, W))
    for b in range(B):
        for k in range(N):
            y0, x0 = rng.integers(0, H - 3), rng.integers(0, W - 3)
            m[b, k, y0:y0 + 3, x0:x0 + 4] = 1
    return dict(
        source_image=smooth_field(rng, B, C, H, W, amplitude=0.3),
        source_depth=2 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0),
        target_depth=2 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0),
        background=(rng.uniform(size=(B, 1, H, W)) < 0.6).astype(np.float64),
        ego_pose=make_pose(rng, B, 0.15, 0.04),
        warped_image=smooth_field(rng, B, C, H, W, amplitude=0.3),
        warped_depth=2.2 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0),
        warped_masks=m,
        object_pose=np.stack([make_pose(rng, B, 0.2, 0.05) for _ in range(N)], 1),
        K=make_K(B, H, W, rng),
    )


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_instance_reconstruction_gradcheck(preset):
    opt = idt.resolve_options(preset)
    o = opt.to_dict()
    order = ["source_image", "source_depth", "target_depth", "background", "ego_pose", "warped_image",
             "warped_depth", "warped_masks", "object_pose", "K"]
    diff = {"source_image", "source_depth", "target_depth", "ego_pose", "warped_image", "warped_depth", "object_pose"}
    for seed in range(300, 600):
        x = reconstruction_inputs(seed)
        tx = {k: t(v) for k, v in x.items()}
        *_, coords = R.instance_reconstruction(*(tx[k] for k in order), o)
        ok = all(bool((R.distance_to_integer(u) > 1e-3).all() and (R.distance_to_integer(v) > 1e-3).all())
                 for u, v in coords)
        if ok and o["mask_rounding"] == "round":
            for k, (u, v) in enumerate(coords[1:]):
                sm = R.bilinear_sample(tx["warped_masks"][:, k:k + 1], u, v, o["padding"])
                ok &= bool(((sm - 0.5).abs() > 1e-3).all())
        if ok:
            break
    else:
        raise AssertionError("no generic seed found")
    leaves = [t(x[k], k in diff) for k in order]

    def f(*xs):
        it = iter(xs)
        args = [next(it) if k in diff else t(x[k]) for k in order]
        rec, valid, incons, weight, prop = idt.InstanceReconstruction.apply(*args, opt)
        return rec, incons, weight

    assert gradcheck(f, tuple(a for k, a in zip(order, leaves) if k in diff))


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_ssim_and_photometric_gradcheck(preset):
    rng = np.random.default_rng(7)
    x = smooth_field(rng, 2, 2, 5, 6, amplitude=0.3) + rng.normal(0, 0.05, (2, 2, 5, 6))
    y = x + rng.normal(0, 0.1, x.shape)
    assert gradcheck(lambda a, b: idt.ssim(a, b), (t(x, True), t(y, True)))
    assert gradcheck(lambda a, b: idt.photometric_error(a, b, preset=preset), (t(x, True), t(y, True)))
    w = rng.uniform(0.2, 1, (2, 1, 5, 6))
    m = (rng.uniform(size=(2, 1, 5, 6)) < 0.8).astype(np.float64)
    assert gradcheck(lambda a, b, c: idt.reconstruction_loss(a, b, c, t(m), preset=preset),
                     (t(x, True), t(y, True), t(w, True)))


def test_depth_losses_gradcheck():
    rng = np.random.default_rng(8)
    a = 2 + rng.uniform(0, 1, (2, 1, 5, 6))
    b = a * (1 + rng.normal(0, 0.1, a.shape))
    m = (rng.uniform(size=a.shape) < 0.7).astype(np.float64)
    assert gradcheck(lambda x, y: idt.depth_inconsistency(x, y, t(m)), (t(a, True), t(b, True)))
    assert gradcheck(lambda x, y: idt.depth_inconsistency(x, y), (t(a, True), t(b, True)))
    assert gradcheck(lambda d: idt.geometric_consistency_loss(d, t(m)), (t(np.abs(a - b) / (a + b), True),))
    img = rng.uniform(0, 1, (2, 3, 5, 6))
    for form in ["paper", "reference"]:
        assert gradcheck(lambda d: idt.smoothness_loss(d, t(img), smoothness=form), (t(a, True),))


def test_translation_and_height_gradcheck():
    rng = np.random.default_rng(9)
    B, N, H, W = 2, 2, 6, 7
    tm = np.zeros((B, N, H, W))
    wm = np.zeros((B, N, H, W))
    for b in range(B):
        for k in range(N):
            tm[b, k, 1 + k:4 + k, 1:4 + k] = 1
            wm[b, k, 2:5, k:3 + k] = 1
    td = 2 + rng.uniform(0, 1, (B, 1, H, W))
    wd = 2 + rng.uniform(0, 1, (B, 1, H, W))
    tr = rng.normal(0, 1, (B, N, 3))
    K = make_K(B, H, W, rng)
    assert gradcheck(lambda a, x, y: idt.translation_prior_loss(a, x, t(tm), y, t(wm), t(K),
                                                                translation_prior_constant=False),
                     (t(tr, True), t(td, True), t(wd, True)))
    # height_detach_mean_depth=True (the default, as both the paper and the reference) treats
    # 1/mean(D) as a constant on purpose, so only the undetached form is the true derivative.
    for pixel_height in ["rows_spanned", "max_minus_min"]:
        assert gradcheck(lambda d, p: idt.height_loss(d, t(tm), t(K), p, pixel_height=pixel_height,
                                                      height_detach_mean_depth=False),
                         (t(td, True), torch.tensor(0.3, dtype=D, requires_grad=True)))
    assert gradcheck(lambda p: idt.height_loss(t(td), t(tm), t(K), p), (torch.tensor(0.3, dtype=D, requires_grad=True),))


def test_float32_training_step():
    """A float32 smoke test of the wrappers in an optimisation loop: depth and pose learn to explain
    a shifted image (the photometric loss decreases)."""
    torch.manual_seed(0)
    B, C, H, W = 1, 3, 24, 32
    rng = np.random.default_rng(10)
    src = torch.tensor(smooth_field(rng, B, C, H, W, amplitude=0.3), dtype=torch.float32)
    K = torch.tensor(make_K(B, H, W), dtype=torch.float32)
    true_pose = torch.tensor([[0.1, 0.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float32)
    depth0 = torch.full((B, 1, H, W), 2.0)
    target, _, _ = idt.inverse_warp(src, depth0, true_pose, K)
    pose = torch.zeros(B, 6, requires_grad=True)
    depth = torch.full((B, 1, H, W), 2.0, requires_grad=True)
    optim = torch.optim.Adam([pose, depth], lr=1e-2)
    losses = []
    for _ in range(30):
        warped, valid, _ = idt.inverse_warp(src, depth, pose, K)
        loss = idt.reconstruction_loss(target, warped, valid, valid, ssim_gamma=0.0)
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(float(loss))
    assert losses[-1] < 0.5 * losses[0]
    assert pose.grad is not None and pose.grad.dtype == torch.float32
