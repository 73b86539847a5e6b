"""Parity of the instance-wise parts (eq. 5-18): masks, instance images, the instance-wise
reconstruction with its backward, and the whole two-direction synthesis (InstanceWiseSynthesis),
against the plain PyTorch implementation, float32 and float64, both presets."""
import numpy as np
import pytest
import torch

import insta_dm
import reference_impl as R
from helpers import (DTYPES, PRESETS, assert_close, coord_eps, fw_eps, hi, make_K, make_pose, np_, options, ref_grads,
                     smooth_field, upstream)


def boxes(rng, B, N, H, W, lo=4):
    m = np.zeros((B, N, H, W))
    for b in range(B):
        for k in range(N):
            y0, x0 = rng.integers(1, H - lo - 1), rng.integers(1, W - lo - 1)
            m[b, k, y0:y0 + rng.integers(lo, H // 2), x0:x0 + rng.integers(lo, W // 2)] = 1
    return m


def reconstruction_scene(seed, dtype, B=2, C=3, N=2, H=20, W=28):
    rng = np.random.default_rng(seed)
    s = dict(
        source_image=smooth_field(rng, B, C, H, W),
        source_depth=2.5 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0),
        target_depth=2.5 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0),
        warped_image=smooth_field(rng, B, C, H, W),
        warped_depth=2.6 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0),
        ego_pose=make_pose(rng, B, 0.06, 0.015),
        object_pose=np.stack([make_pose(rng, B, 0.1, 0.02) for _ in range(N)], 1),
        K=make_K(B, H, W, rng),
    )
    m1, m2 = boxes(rng, B, N, H, W), boxes(rng, B, N, H, W)
    s["warped_masks"] = m2
    s = {k: torch.tensor(v, dtype=dtype) for k, v in s.items()}
    s["background"] = R.background_mask(torch.tensor(m1, dtype=dtype), torch.tensor(m2, dtype=dtype))
    return s


ORDER = ["source_image", "source_depth", "target_depth", "background", "ego_pose", "warped_image", "warped_depth",
         "warped_masks", "object_pose", "K"]
DIFFERENTIABLE = ["source_image", "source_depth", "target_depth", "ego_pose", "warped_image", "warped_depth",
                  "object_pose"]


def stable_pixels(coords, sampled_masks, dtype, rounding):
    """Pixels whose sample points are all off integers (bilinear sampling is differentiable there and
    the rounded masks cannot flip)."""
    e = coord_eps(dtype)
    ok = torch.ones_like(coords[0][0], dtype=torch.bool)
    for u, v in coords:
        ok &= (R.distance_to_integer(u) > e) & (R.distance_to_integer(v) > e)
    ok = ok.unsqueeze(1)
    if rounding == "round":
        ok &= ((sampled_masks - 0.5).abs() > 1e-4).all(1, keepdim=True)
    return ok


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("padding", ["zeros", "border"])
@pytest.mark.parametrize("validity", [None, "mask"])
def test_instance_reconstruction(dtype, preset, padding, validity):
    opt = options(preset, padding=padding, background_validity=validity)
    s = reconstruction_scene(40 + (preset == "reference") + 2 * (padding == "border"), dtype)
    args = [np_(s[k]) for k in ORDER]
    rec, valid, incons, weight, prop = insta_dm.instance_reconstruction(*args, preset=preset, padding=padding,
                                                                        background_validity=validity)
    if validity == "mask":  # the scene has view-exiting background pixels: the two settings differ
        in_view = insta_dm.instance_reconstruction(*args, preset=preset, padding=padding)[1]
        assert np.any(in_view != valid)
    leaves = {k: hi(s[k]).requires_grad_() if k in DIFFERENTIABLE else hi(s[k]) for k in ORDER}
    r_rec, r_valid, r_incons, r_weight, r_prop, coords = R.instance_reconstruction(*(leaves[k] for k in ORDER), opt)
    with torch.no_grad():
        sampled = torch.cat([R.bilinear_sample(leaves["warped_masks"][:, k:k + 1], u, v, padding)
                             for k, (u, v) in enumerate(coords[1:])], 1)
    stable = stable_pixels(coords, sampled, dtype, opt["mask_rounding"])
    assert float(stable.double().mean()) > 0.95
    assert float(r_prop.sum()) > 0 and float((r_valid > 1).sum()) >= 0
    assert_close(rec, r_rec, dtype, "reconstruction", stable)
    assert_close(valid, r_valid, dtype, "valid_mask", stable)
    assert_close(incons, r_incons, dtype, "inconsistency", stable)
    assert_close(weight, r_weight, dtype, "weight", stable)
    assert_close(prop, r_prop, dtype, "propagated_masks", stable)

    # L = 0.1 sum(w * out), as in test_instance_wise_synthesis: the ego and object rotation
    # gradients carry a factor ~f (pixels per radian); 0.1 keeps them O(1).
    g_rec = 0.1 * upstream(r_rec.shape, dtype, 7) * stable.to(dtype)
    g_inc = 0.1 * upstream(r_incons.shape, dtype, 8) * stable.to(dtype)
    g_w = 0.1 * upstream(r_weight.shape, dtype, 9) * stable.to(dtype)
    grads = insta_dm.instance_reconstruction_backward(*args, np_(g_rec), np_(g_inc), np_(g_w), preset=preset,
                                                      padding=padding, background_validity=validity)
    refs = ref_grads([(r_rec, hi(g_rec)), (r_incons, hi(g_inc)), (r_weight, hi(g_w))],
                     [leaves[k] for k in DIFFERENTIABLE])
    for name, g, r in zip(DIFFERENTIABLE, grads, refs):
        assert_close(g, r, dtype, "grad " + name)
    if opt["object_motion"] == "translation_only":
        assert not np.any(grads[-1][..., 3:]), "translation-only object motion has no rotation gradient"


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("rounding", ["ceil", "round"])
def test_masks(dtype, rounding):
    rng = np.random.default_rng(11)
    m1 = torch.tensor(boxes(rng, 2, 3, 12, 16), dtype=dtype)
    m2 = torch.tensor(boxes(rng, 2, 2, 12, 16), dtype=dtype)
    assert_close(insta_dm.background_mask(np_(m1), np_(m2)), R.background_mask(hi(m1), hi(m2)), dtype, "background")
    soft = torch.tensor(rng.choice([0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.5], size=(2, 3, 12, 16)), dtype=dtype)
    assert_close(insta_dm.round_masks(np_(soft), rounding), R.round_mask(hi(soft), rounding), dtype, "round_masks")
    # in place, through a strided view (zero-copy: the caller's array changes)
    buf = np_(soft).copy()
    view = buf[:, ::2]
    out = insta_dm.round_masks(view, rounding, inplace=True)
    assert out is view or np.shares_memory(out, buf)
    assert_close(buf[:, ::2], R.round_mask(hi(soft[:, ::2]), rounding), dtype, "round_masks in place")
    assert_close(buf[:, 1::2], hi(soft[:, 1::2]), dtype, "round_masks in place (untouched channels)")
    image = torch.tensor(smooth_field(rng, 2, 3, 12, 16), dtype=dtype)
    bg = R.background_mask(hi(m1), hi(m2))
    assert_close(insta_dm.apply_mask(np_(image), np_(bg.to(dtype))), bg * hi(image), dtype, "apply_mask")
    inst = insta_dm.instance_images(np_(image), np_(m1))
    assert_close(inst, hi(m1)[:, :, None] * hi(image)[:, None], dtype, "instance_images")
    g = upstream(inst.shape, dtype, 12)
    assert_close(insta_dm.instance_images_backward(np_(m1), np_(g)), (hi(m1)[:, :, None] * hi(g)).sum(1), dtype,
                 "instance_images_backward")


def synthesis_scene(seed, dtype, B=2, C=3, N=2, H=18, W=26):
    rng = np.random.default_rng(seed)
    s = dict(
        image_1=smooth_field(rng, B, C, H, W), image_2=smooth_field(rng, B, C, H, W),
        depth_1=2.5 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0),
        depth_2=2.5 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0),
        masks_1=boxes(rng, B, N, H, W), masks_2=boxes(rng, B, N, H, W),
        ego_pose_12=make_pose(rng, B, 0.06, 0.015), ego_pose_21=make_pose(rng, B, 0.06, 0.015),
        K=make_K(B, H, W, rng),
        object_pose_0=np.stack([make_pose(rng, B, 0.1, 0.02) for _ in range(N)], 1),
        object_pose_1=np.stack([make_pose(rng, B, 0.1, 0.02) for _ in range(N)], 1),
    )
    return {k: torch.tensor(v, dtype=dtype) for k, v in s.items()}


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("preset", PRESETS)
def test_instance_wise_synthesis(dtype, preset):
    """The whole pipeline of a pair (eq. 5-18, both directions) against the composition of the
    reference's forward warp, mask rounding and instance reconstruction, with gradients to both
    depths, both ego-motions and the object motions."""
    opt = options(preset, detach=False)  # gradients through the forward warp too
    s = synthesis_scene(50 + (preset == "reference"), dtype)
    syn = insta_dm.InstanceWiseSynthesis(preset=preset, detach=False)
    names = ["image_1", "image_2", "depth_1", "depth_2", "masks_1", "masks_2", "ego_pose_12", "ego_pose_21", "K"]
    syn.warp(*(np_(s[k]) for k in names))
    syn.reconstruct(np_(s["object_pose_0"]), np_(s["object_pose_1"]))

    L = {k: hi(s[k]).requires_grad_() for k in ["depth_1", "depth_2", "ego_pose_12", "ego_pose_21", "object_pose_0",
                                                  "object_pose_1"]}
    images, depths = [hi(s["image_1"]), hi(s["image_2"])], [L["depth_1"], L["depth_2"]]
    masks, egos = [hi(s["masks_1"]), hi(s["masks_2"])], [L["ego_pose_12"], L["ego_pose_21"]]
    objs, K = [L["object_pose_0"], L["object_pose_1"]], hi(s["K"])
    outs, grads_in = [], []
    for d in range(2):
        src, tgt = d, 1 - d
        D = syn.direction(d)
        bg = R.background_mask(masks[0], masks[1])
        fw = R.forward_warp(images[src], depths[src], egos[src], K, masks[src], opt, eps=fw_eps(dtype))
        wm = R.round_mask(fw["masks"], opt["mask_rounding"]).detach()
        stable_fw = ~fw["unstable"]
        if opt["forward_image"] == "inverse_resample":
            u, v = R.sample_coordinates(fw["depth"], R.pose_inverse(egos[src]), K, opt)
            e = coord_eps(dtype)
            stable_fw &= ((R.distance_to_integer(u) > e) & (R.distance_to_integer(v) > e)).unsqueeze(1)
            stable_fw &= ((fw["masks"] - 0.5).abs() > 1e-4).all(1, keepdim=True).detach()
        # Stage A: compare where the z-buffer and the rounding are unambiguous.
        assert float(stable_fw.double().mean()) > 0.9
        assert_close(D["background"], bg, dtype, "background", nonzero=True)
        assert_close(D["warped_depth"], fw["depth"], dtype, "warped_depth", stable_fw)
        assert_close(D["warped_image"], fw["warped"], dtype, "warped_image", stable_fw)
        assert_close(D["warped_masks"], wm, dtype, "warped_masks", stable_fw)
        # Stage B from the reference's own stage A, where all of stage A is stable.
        rec, valid, incons, weight, prop, coords = R.instance_reconstruction(
            images[src], depths[src], depths[tgt], bg, egos[tgt], fw["warped"], fw["depth"], wm, objs[d], K, opt)
        with torch.no_grad():
            sampled = torch.cat([R.bilinear_sample(wm[:, k:k + 1], u, v, opt["padding"])
                                 for k, (u, v) in enumerate(coords[1:])], 1)
            # a target pixel reads stage A at the four taps of each instance's sample point: all stable
            unstable_fw = (~stable_fw).to(dtype=torch.float64)
            near_unstable = torch.zeros_like(unstable_fw)
            for u, v in coords[1:]:
                near_unstable = torch.maximum(near_unstable, R.bilinear_sample(unstable_fw, u, v, "zeros"))
        stable = stable_pixels(coords, sampled, dtype, opt["mask_rounding"]) & (near_unstable == 0)
        assert float(stable.double().mean()) > 0.8
        assert_close(D["reconstruction"], rec, dtype, "reconstruction", stable)
        assert_close(D["valid_mask"], valid, dtype, "valid_mask", stable)
        assert_close(D["inconsistency"], incons, dtype, "inconsistency", stable)
        assert_close(D["weight"], weight, dtype, "weight", stable)
        # L = 0.1 sum(w * out): rotation gradients carry a factor ~f (pixels per radian); the 0.1 keeps
        # the largest gradient O(1), where an absolute bound of 1e-5 means ~1e-6 relative in float32.
        g = [0.1 * upstream(t.shape, dtype, 60 + 3 * d + i) * stable.to(dtype)
             for i, t in enumerate((rec, incons, weight))]
        outs += [(rec, hi(g[0])), (incons, hi(g[1])), (weight, hi(g[2]))]
        grads_in.append(g)
    got = syn.backward([np_(grads_in[0][0]), np_(grads_in[1][0])], [np_(grads_in[0][1]), np_(grads_in[1][1])],
                       [np_(grads_in[0][2]), np_(grads_in[1][2])])
    want = ref_grads(outs, [L[k] for k in ["depth_1", "depth_2", "ego_pose_12", "ego_pose_21", "object_pose_0",
                                           "object_pose_1"]])
    for name, a, b in zip(["depth_1", "depth_2", "ego_pose_12", "ego_pose_21", "object_pose_0", "object_pose_1"],
                          got, want):
        assert_close(a, b, dtype, "grad " + name)


@pytest.mark.parametrize("dtype", DTYPES)
def test_instance_batch_rearrangement(dtype):
    """§3.3: the largest instances present in both frames, per image, re-arranged into one batch;
    gather and scatter are each other's adjoints (checked against plain indexing)."""
    rng = np.random.default_rng(13)
    B, Nin, H, W, Nmax = 3, 4, 10, 12, 2
    m1 = boxes(rng, B, Nin, H, W, lo=2)
    m2 = boxes(rng, B, Nin, H, W, lo=2)
    m2[1] = 0  # image 1: no instance in frame 2, so none is kept
    m1[2, 3] = 0  # image 2, channel 3: only in frame 2
    ib, o1, o2 = insta_dm.select_instances(m1.astype(dtype_np(dtype)), m2.astype(dtype_np(dtype)), Nmax)
    # the plain-Python selection
    image, slot, source = [], [], []
    for b in range(B):
        sizes = [(-(m1[b, k].sum() + m2[b, k].sum()), k) for k in range(Nin) if m1[b, k].any() and m2[b, k].any()]
        for s, (_, k) in enumerate(sorted(sizes)[:Nmax]):
            image.append(b)
            slot.append(s)
            source.append(k)
            np.testing.assert_array_equal(o1[b, s], m1[b, k])
            np.testing.assert_array_equal(o2[b, s], m2[b, k])
    assert (ib.image, ib.slot, ib.source) == (image, slot, source)
    assert ib.total == len(image) and ib.count[1] == 0 and not o1[1].any()
    inverse = [1 / p for p in ib.pixels]  # §3.3: 1 / pixels, scaled to average 1
    for i in range(ib.total):
        assert ib.gradient_scale(i) == pytest.approx(inverse[i] / (sum(inverse) / ib.total))
    src = rng.normal(size=(B, Nmax, 3, 2, 2)).astype(dtype_np(dtype))
    g = insta_dm.gather_instances(ib, src)
    np.testing.assert_array_equal(g, src[image, slot])
    poses = rng.normal(size=(ib.total, 6)).astype(dtype_np(dtype))
    sc = insta_dm.scatter_instances(ib, poses)
    want = np.zeros((B, Nmax, 6), dtype=dtype_np(dtype))
    want[image, slot] = poses
    np.testing.assert_array_equal(sc, want)
    # adjoint: <gather(x), y> = <x, scatter(y)>
    y = rng.normal(size=g.shape).astype(np.float64)
    x = src.astype(np.float64)
    lhs = float((insta_dm.gather_instances(ib, x) * y).sum())
    rhs = float((x * insta_dm.scatter_instances(ib, y)).sum())
    assert lhs == pytest.approx(rhs, rel=1e-12)
    with pytest.raises(ValueError, match="collapsible"):
        insta_dm.gather_instances(ib, src.transpose(0, 1, 3, 4, 2))


def dtype_np(dtype):
    return np.float32 if dtype == torch.float32 else np.float64
