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
from helpers import make_K, make_pose, np_, options, smooth_field, upstream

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


# ---------------------------------------------------------------------------------------------
# The pair-level engines: InstanceWiseSynthesis (eq. 5-18) and Objective (eq. 1), both directions.

from test_parity_instance import synthesis_scene  # noqa: E402

FRAMES = ["image_1", "image_2", "depth_1", "depth_2", "masks_1", "masks_2", "ego_pose_12", "ego_pose_21", "K"]
PAIR_LEAVES = ["depth_1", "depth_2", "ego_pose_12", "ego_pose_21", "object_pose_0", "object_pose_1"]
# gradcheck's central differences in float64 with eps = 1e-6 agree with the library's analytic
# gradients to ~3e-9 on these scenes (measured), so the bounds are 30x tighter than gradcheck's
# defaults (atol 1e-5, rtol 1e-3): the objective's small-weight terms (lambda_h = 0.001) still count.
PAIR_GRADCHECK = dict(eps=1e-6, atol=1e-7, rtol=1e-5)
# Every discrete choice (z-buffer winner, splat rounding, mask rounding, bilinear cell) must stay
# put under gradcheck's perturbations: eps = 1e-6 moves a sample point by < 1e-4 px (f ~ 13 px per
# radian, x alpha = 3 on the upsampled grid) and a z-buffer key by < 1e-6 relative.
MARGIN_PX, MARGIN_KEY, MARGIN_MASK = 1e-4, 1e-5, 1e-4


def pair_posenet(B, N, C, H, W, seed=0):
    """A fixed linear 'Obj-PoseNet' of each direction: (warped_image, warped_depth) -> a (B, N, 6)
    offset of the object poses, O(0.01), so that gradients reach the forward-warped frames (eq. 9)."""
    g = torch.Generator().manual_seed(seed)
    A = [torch.randn(N, 6, C, H, W, generator=g, dtype=D) / (C * H * W) ** 0.5 for _ in range(2)]
    Bd = [torch.randn(N, 6, H, W, generator=g, dtype=D) / (H * W) ** 0.5 for _ in range(2)]

    def net(d, warped_image, warped_depth):
        return 0.02 * torch.einsum("bchw,nkchw->bnk", warped_image, A[d]) + \
            0.002 * torch.einsum("bhw,nkhw->bnk", warped_depth[:, 0], Bd[d])
    return net


def pair_is_generic(s, opt, posenet=None):
    """Whether every discrete choice of both directions is > the margins away from flipping, per
    reference_impl (whose stage A agrees with the library's to rounding). With `posenet`, the
    object poses are s['object_pose_d'] + posenet(d, warped image, warped depth)."""
    images, depths, masks = [s["image_1"], s["image_2"]], [s["depth_1"], s["depth_2"]], [s["masks_1"], s["masks_2"]]
    egos, K = [s["ego_pose_12"], s["ego_pose_21"]], s["K"]

    def off(x):
        return bool((R.distance_to_integer(x) > MARGIN_PX).all())

    for d in range(2):
        src, tgt = d, 1 - d
        fw = R.forward_warp(images[src], depths[src], egos[src], K, masks[src], opt, eps=(MARGIN_PX, MARGIN_KEY))
        if bool(fw["unstable"].any()) or float(fw["valid"].mean()) < 0.5:
            return False
        if opt["forward_image"] == "inverse_resample":
            u, v = R.sample_coordinates(fw["depth"], R.pose_inverse(egos[src]), K, opt)
            if not (off(u) and off(v)):
                return False
        if opt["mask_rounding"] == "round" and not bool(((fw["masks"] - 0.5).abs() > MARGIN_MASK).all()):
            return False
        wm = R.round_mask(fw["masks"], opt["mask_rounding"])
        pose = s[f"object_pose_{d}"]
        if posenet is not None:
            pose = pose + posenet(d, fw["warped"], fw["depth"])
        bg = R.background_mask(masks[0], masks[1])
        *_, coords = R.instance_reconstruction(images[src], depths[src], depths[tgt], bg, egos[tgt], fw["warped"],
                                               fw["depth"], wm, pose, K, opt)
        for k, (u, v) in enumerate(coords):
            if not (off(u) and off(v)):
                return False
            if k > 0 and opt["mask_rounding"] == "round":
                sm = R.bilinear_sample(wm[:, k - 1:k], u, v, opt["padding"])
                if not bool(((sm - 0.5).abs() > MARGIN_MASK).all()):
                    return False
    return True


PAIR_SIZE = dict(B=2, C=2, N=2, H=10, W=14)


def generic_pair_scene(opt, start, posenet=None, size=PAIR_SIZE):
    """synthesis_scene (test_parity_instance) of the first generic seed, float64."""
    for seed in range(start, start + 300):
        s = synthesis_scene(seed, D, **size)
        if pair_is_generic(s, opt.to_dict(), posenet):
            return s
    raise AssertionError("no generic seed found")


def synthesis_outputs(opt, s, posenet=None):
    """f(depth_1, depth_2, ego_pose_12, ego_pose_21, object_pose_0, object_pose_1) -> every
    differentiable output of both directions, through idt.InstanceWiseSynthesis."""
    def f(d1, d2, e12, e21, o0, o1):
        syn = idt.InstanceWiseSynthesis(options=opt)
        w = syn.warp(s["image_1"], s["image_2"], d1, d2, s["masks_1"], s["masks_2"], e12, e21, s["K"])
        if posenet is not None:
            o0 = o0 + posenet(0, w[0].warped_image, w[0].warped_depth)
            o1 = o1 + posenet(1, w[1].warped_image, w[1].warped_depth)
        r = syn.reconstruct(o0, o1)
        return tuple(x for d in range(2) for x in (r[d].reconstruction, r[d].inconsistency, r[d].weight,
                                                   w[d].warped_image, w[d].warped_depth))
    return f


def objective_total(opt, s, posenet=None):
    """f(depth_1, depth_2, ego_pose_12, ego_pose_21, object_pose_0, object_pose_1, height_prior) ->
    the total of eq. 1 through idt.Objective."""
    def f(d1, d2, e12, e21, o0, o1, p):
        obj = idt.Objective(options=opt)
        w = obj.warp(s["image_1"], s["image_2"], d1, d2, s["masks_1"], s["masks_2"], e12, e21, s["K"])
        if posenet is not None:
            o0 = o0 + posenet(0, w[0].warped_image, w[0].warped_depth)
            o1 = o1 + posenet(1, w[1].warped_image, w[1].warped_depth)
        return obj.evaluate(o0, o1, p).total
    return f


def pair_leaves(s, height=None):
    out = [s[k].clone().requires_grad_() for k in PAIR_LEAVES]
    return out if height is None else out + [torch.tensor(height, dtype=D, requires_grad=True)]


# Options whose analytic gradient is the derivative of the forward: the gradient through the
# forward warp (the reference detaches it), the height loss's 1/mean(D) and the translation prior
# t_p differentiated (both presets hold them constant on purpose).
TRUE_DERIVATIVE = {"paper": dict(translation_prior_constant=False, height_detach_mean_depth=False),
                   "reference": dict(detach=False, translation_prior_constant=False, height_detach_mean_depth=False)}
ONES = dict(reconstruction=1.0, geometric=1.0, smoothness=1.0, translation=1.0, height=1.0)


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_instance_wise_synthesis_gradcheck(preset):
    """Both stages, both directions, every differentiable output, with object poses that depend on
    the forward-warped frames (a linear Obj-PoseNet): the engine's backward against central
    differences of its forward. The reference preset with detach=False (its own detaches the
    forward warp, checked in test_pair_detached_defaults)."""
    opt = idt.resolve_options(preset, **({} if preset == "paper" else {"detach": False}))
    net = pair_posenet(PAIR_SIZE["B"], PAIR_SIZE["N"], PAIR_SIZE["C"], PAIR_SIZE["H"], PAIR_SIZE["W"])
    s = generic_pair_scene(opt, 0 + 300 * (preset == "reference"), net)
    assert gradcheck(synthesis_outputs(opt, s, net), tuple(pair_leaves(s)), **PAIR_GRADCHECK)

    # the forward is the numpy engine's; the rounded and discrete outputs carry no gradient
    syn = idt.InstanceWiseSynthesis(options=opt)
    leaves = pair_leaves(s)
    frames = dict(s, **dict(zip(PAIR_LEAVES, leaves)))
    warped = syn.warp(*(frames[k] for k in FRAMES))
    rec = syn.reconstruct(leaves[4], leaves[5])
    ref = insta_dm.InstanceWiseSynthesis(options=opt)
    ref.warp(*(np_(s[k]) for k in FRAMES))
    ref.reconstruct(np_(s["object_pose_0"]), np_(s["object_pose_1"]))
    for d in range(2):
        want = ref.direction(d)
        for part in (warped[d], rec[d]):
            for name, value in part._asdict().items():
                np.testing.assert_array_equal(value.numpy() if not value.requires_grad else value.detach().numpy(),
                                              want[name], err_msg=name)
        for x in (warped[d].background, warped[d].warped_valid, warped[d].warped_masks, warped[d].source_index,
                  rec[d].valid_mask, rec[d].propagated_masks):
            assert not x.requires_grad
        assert warped[d].source_index.dtype == torch.int32
        for x in (warped[d].warped_image, warped[d].warped_depth, rec[d].reconstruction, rec[d].inconsistency,
                  rec[d].weight):
            assert x.requires_grad


@pytest.mark.parametrize("preset", ["paper", "reference"])
@pytest.mark.parametrize("weights", ["preset", "ones"])
def test_objective_gradcheck(preset, weights):
    """The total of eq. 1 (both directions, every term) against central differences, with respect
    to both depths, both ego-motions, the object motions (through a linear Obj-PoseNet on the
    forward-warped frames too) and the height prior; with the preset's weights and with every
    weight 1 (so that lambda_h = 0.001 does not hide the height term)."""
    over = dict(TRUE_DERIVATIVE[preset], **({"weights": ONES} if weights == "ones" else {}))
    opt = idt.resolve_options(preset, **over)
    net = pair_posenet(PAIR_SIZE["B"], PAIR_SIZE["N"], PAIR_SIZE["C"], PAIR_SIZE["H"], PAIR_SIZE["W"], seed=1)
    # (The first generic seed from 600 once failed here: mask_rounding='ceil' rounded a propagated
    # mask sampled inside an instance, 1 mathematically, to 2 when the four bilinear weights summed
    # to 1 + 1 ulp under one of gradcheck's perturbations; round_mask_value now clamps to [0, 1].)
    s = generic_pair_scene(opt, 600 + 300 * (preset == "reference"), net)
    assert gradcheck(objective_total(opt, s, net), tuple(pair_leaves(s, 0.6)), **PAIR_GRADCHECK)

    # the terms are the numpy engine's; only the total is differentiable
    leaves = pair_leaves(s, 0.6)
    frames = dict(s, **dict(zip(PAIR_LEAVES, leaves)))
    terms = idt.objective(*(frames[k] for k in FRAMES), leaves[4], leaves[5], leaves[6], options=opt)
    ref = insta_dm.Objective(options=opt)
    ref.warp(*(np_(s[k]) for k in FRAMES))
    want = ref.evaluate(np_(s["object_pose_0"]), np_(s["object_pose_1"]), 0.6)
    for name, value in terms._asdict().items():
        assert float(value) == want[name], name
        assert value.requires_grad == (name == "total") and value.dim() == 0 and value.dtype == D
    with pytest.raises(RuntimeError):
        terms.reconstruction.backward()


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_pair_detached_defaults(preset):
    """The presets' own options detach on purpose (the reference: the forward warp; both: the
    height loss's 1/mean(D) and the translation prior t_p), so their depth and ego-motion gradients
    are not the forward's derivatives: gradcheck must see that (the checks above are not vacuous),
    while the gradients that nothing detaches (object motions, height prior) still pass it."""
    opt = idt.resolve_options(preset)
    s = generic_pair_scene(opt, 1200 + 300 * (preset == "reference"))
    syn, total = synthesis_outputs(opt, s), objective_total(opt, s)
    loose = dict(PAIR_GRADCHECK, raise_exception=False)
    if preset == "reference":
        assert not gradcheck(syn, tuple(pair_leaves(s)), **loose)
    assert not gradcheck(total, tuple(pair_leaves(s, 0.6)), **loose)
    fixed = pair_leaves(s, 0.6)

    def syn_objects(o0, o1):
        return syn(*fixed[:4], o0, o1)

    def total_objects(o0, o1, p):
        return total(*fixed[:4], o0, o1, p)

    assert gradcheck(syn_objects, tuple(fixed[4:6]), **PAIR_GRADCHECK)
    assert gradcheck(total_objects, tuple(fixed[4:]), **PAIR_GRADCHECK)


def vjp(f, x, g):
    """<g, f(x)> differentiated at x (torch), for the Obj-PoseNet's share of a gradient."""
    x = x.detach().requires_grad_()
    return torch.autograd.grad(f(x), x, grad_outputs=g)[0]


@pytest.mark.parametrize("preset", ["paper", "reference"])
@pytest.mark.parametrize("engine", ["synthesis", "objective"])
def test_pair_wrappers_in_a_torch_graph(preset, engine):
    """As in training, with the preset's own options: depths from a torch op (exp of a parameter),
    ego-motions and the height prior too, object poses from an Obj-PoseNet on the forward-warped
    frames. loss.backward() reaches every parameter with the gradient of the numpy engine's own
    backward (given the Obj-PoseNet's share of the warped-image gradient as extra_warped_image /
    grad_warped_image), times the chain rule of the torch ops."""
    opt = idt.resolve_options(preset)
    s = synthesis_scene(5, D, B=2, C=3, N=2, H=12, W=16)
    net = pair_posenet(2, 2, 3, 12, 16, seed=2)
    log_depth = [torch.log(s["depth_1"]).requires_grad_(), torch.log(s["depth_2"]).requires_grad_()]
    ego = [(s["ego_pose_12"] / 2).requires_grad_(), (s["ego_pose_21"] / 2).requires_grad_()]
    obj_bias = [s["object_pose_0"].clone().requires_grad_(), s["object_pose_1"].clone().requires_grad_()]
    log_height = torch.tensor(np.log(0.6), dtype=D, requires_grad=True)
    depth = [torch.exp(x) for x in log_depth]
    ego_pose = [2 * x for x in ego]
    E = idt.InstanceWiseSynthesis(options=opt) if engine == "synthesis" else idt.Objective(options=opt)
    warped = E.warp(s["image_1"], s["image_2"], depth[0], depth[1], s["masks_1"], s["masks_2"], ego_pose[0],
                    ego_pose[1], s["K"])
    obj_pose = [obj_bias[d] + net(d, warped[d].warped_image, warped[d].warped_depth) for d in range(2)]
    up = [[upstream(s["image_1"].shape, D, 20 + d), upstream(s["depth_1"].shape, D, 22 + d),
           upstream(s["depth_1"].shape, D, 24 + d), upstream(s["depth_1"].shape, D, 26 + d)] for d in range(2)]
    if engine == "synthesis":
        rec = E.reconstruct(obj_pose[0], obj_pose[1])
        loss = sum((up[d][0] * rec[d].reconstruction).sum() + (up[d][1] * rec[d].inconsistency).sum() +
                   (up[d][2] * rec[d].weight).sum() + (up[d][3] * warped[d].warped_depth).sum() for d in range(2))
    else:
        loss = E.evaluate(obj_pose[0], obj_pose[1], torch.exp(log_height)).total
    loss.backward()

    # the same step on the numpy engine
    ref = insta_dm.InstanceWiseSynthesis(options=opt) if engine == "synthesis" else insta_dm.Objective(options=opt)
    ref.warp(*(np_(x) for x in (s["image_1"], s["image_2"], depth[0], depth[1], s["masks_1"], s["masks_2"],
                                ego_pose[0], ego_pose[1], s["K"])))
    stage_a = [ref.direction(d) for d in range(2)]
    poses = [np_(obj_pose[d]) for d in range(2)]
    for d in range(2):
        np.testing.assert_array_equal(warped[d].warped_image.detach().numpy(), stage_a[d]["warped_image"])
    if engine == "synthesis":
        ref.reconstruct(*poses)
        g_rec, g_inc, g_w, g_wd = ([np_(up[d][i]) for d in range(2)] for i in range(4))
        g_obj = ref.backward(g_rec, g_inc, g_w, None, g_wd)[4:]
    else:
        ref.evaluate(*poses, 0.6)
        g_obj = ref.backward(1.0)[4:6]

    def net_image(d):
        wd = torch.from_numpy(stage_a[d]["warped_depth"])
        return lambda x: net(d, x, wd)

    def net_depth(d):
        wi = torch.from_numpy(stage_a[d]["warped_image"])
        return lambda x: net(d, wi, x)

    extra_image = [np_(vjp(net_image(d), torch.from_numpy(stage_a[d]["warped_image"]), torch.from_numpy(g_obj[d])))
                   for d in range(2)]
    extra_depth = [vjp(net_depth(d), torch.from_numpy(stage_a[d]["warped_depth"]), torch.from_numpy(g_obj[d]))
                   for d in range(2)]
    if engine == "synthesis":
        g_wd = [g_wd[d] + np_(extra_depth[d]) for d in range(2)]
        want = ref.backward(g_rec, g_inc, g_w, extra_image, g_wd)
        g_height = None
    else:
        # the Objective's backward takes no warped-depth gradient: the Obj-PoseNet's share of it
        # goes through the library's forward_warp_backward of each direction
        *want, g_height = ref.backward(1.0, extra_image)
        want = list(want)
        for d in range(2):
            _, gd, gp = insta_dm.forward_warp_backward(
                np_(s["image_1" if d == 0 else "image_2"]), np_(depth[d]), np_(ego_pose[d]), np_(s["K"]),
                stage_a[d]["warped_depth"], stage_a[d]["source_index"], grad_depth=np_(extra_depth[d]),
                needs_image=False, options=opt)
            want[d] = want[d] + gd
            want[2 + d] = want[2 + d] + gp
    close = dict(rtol=1e-12, atol=1e-13)
    for d in range(2):
        np.testing.assert_allclose(log_depth[d].grad.numpy(), want[d] * np_(depth[d]), **close)
        np.testing.assert_allclose(ego[d].grad.numpy(), 2 * want[2 + d], **close)
        np.testing.assert_allclose(obj_bias[d].grad.numpy(), want[4 + d], **close)
        np.testing.assert_array_equal(want[4 + d], g_obj[d])
    assert float(np.abs(want[0]).max()) > 0 and float(np.abs(want[4]).max()) > 0
    if engine == "objective":
        np.testing.assert_allclose(float(log_height.grad), g_height * 0.6, **close)


def test_pair_wrappers_repeated_stage_b_and_errors():
    """Several reconstruct / evaluate calls after one warp: each graph's backward is that of its
    own stage B (the engine re-runs it when another one came since). float32 works; misuse raises."""
    s = synthesis_scene(6, D, B=1, C=2, N=2, H=10, W=12)
    for engine in ["synthesis", "objective"]:
        E = idt.InstanceWiseSynthesis() if engine == "synthesis" else idt.Objective()
        with pytest.raises(RuntimeError, match="warp"):
            E.reconstruct(s["object_pose_0"], s["object_pose_1"]) if engine == "synthesis" else \
                E.evaluate(s["object_pose_0"], s["object_pose_1"], 0.6)
        leaves = pair_leaves(s)
        frames = dict(s, **dict(zip(PAIR_LEAVES, leaves)))
        E.warp(*(frames[k] for k in FRAMES))

        def stage_b(E, o0, o1):
            if engine == "synthesis":
                return E.reconstruct(o0, o1)[0].reconstruction.sum()
            return E.evaluate(o0, o1, 0.6).total
        first = stage_b(E, leaves[4], leaves[5])
        second = stage_b(E, leaves[4] * 1.5, leaves[5] * 0.5)
        g_first = torch.autograd.grad(first, leaves, retain_graph=True)
        g_second = torch.autograd.grad(second, leaves)
        alone = pair_leaves(s)
        frames = dict(s, **dict(zip(PAIR_LEAVES, alone)))
        F = idt.InstanceWiseSynthesis() if engine == "synthesis" else idt.Objective()
        F.warp(*(frames[k] for k in FRAMES))
        g_alone = torch.autograd.grad(stage_b(F, alone[4], alone[5]), alone)
        for a, b in zip(g_first, g_alone):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
        assert any(not torch.equal(a, c) for a, c in zip(g_first, g_second))

    # float32 in, float32 gradients out, equal to the numpy engine's
    s32 = {k: v.float() for k, v in s.items()}
    leaves = [s32[k].clone().requires_grad_() for k in PAIR_LEAVES]
    frames = dict(s32, **dict(zip(PAIR_LEAVES, leaves)))
    terms = idt.objective(*(frames[k] for k in FRAMES), leaves[4], leaves[5], 0.6, preset="reference")
    assert terms.total.dtype == torch.float32
    terms.total.backward()
    ref = insta_dm.Objective(preset="reference")
    ref.warp(*(np_(s32[k]) for k in FRAMES))
    ref.evaluate(np_(s32["object_pose_0"]), np_(s32["object_pose_1"]), 0.6)
    for x, want in zip(leaves, ref.backward(1.0)):
        assert x.grad.dtype == torch.float32
        np.testing.assert_array_equal(x.grad.numpy(), want)
    with pytest.raises(TypeError, match="torch.Tensor"):
        idt.InstanceWiseSynthesis().warp(*(np_(s[k]) for k in FRAMES))
    # the engine reads the frames in place: changing one after warp() is an error, not a wrong result
    frames = {k: s[k].clone() for k in FRAMES}
    syn = idt.InstanceWiseSynthesis()
    syn.warp(*(frames[k] for k in FRAMES))
    frames["image_2"].add_(0.1)
    with pytest.raises(RuntimeError, match="'image_2' was modified in place"):
        syn.reconstruct(s["object_pose_0"], s["object_pose_1"])
