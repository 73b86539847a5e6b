"""Parity of the geometry bindings with the plain PyTorch implementation (reference_impl.py):
poses, intrinsics, inverse warping (eq. 2) and forward warping (eq. 3-4), outputs and gradients
(the library's analytic backward vs torch autograd), float32 and float64, both presets."""
import numpy as np
import pytest
import torch

import insta_dm
import reference_impl as R
from helpers import (DTYPES, PRESETS, assert_close, coord_eps, fw_eps, hi, np_, options, ref_grads, scene,
                     upstream)

# ---------------------------------------------------------------------------------------------
# Small geometry


@pytest.mark.parametrize("dtype", DTYPES)
def test_pose_vec2mat_and_inverse(dtype):
    rng = np.random.default_rng(1)
    pose = torch.tensor(np.concatenate([rng.normal(0, 1, (5, 3)), rng.uniform(-1.2, 1.2, (5, 3))], 1), dtype=dtype)
    assert_close(insta_dm.pose_vec2mat(np_(pose)), R.pose_vec2mat(hi(pose)), dtype, "pose_vec2mat")
    assert_close(insta_dm.pose_vec2mat(np_(pose[0])), R.pose_vec2mat(hi(pose[:1]))[0], dtype, "pose_vec2mat (6,)")
    assert_close(insta_dm.euler2mat(np_(pose[:, 3:])), R.euler2mat(hi(pose[:, 3:])), dtype, "euler2mat")
    assert_close(insta_dm.mat2euler(np_(R.euler2mat(pose[:, 3:]))), pose[:, 3:], dtype, "mat2euler(euler2mat)")
    assert_close(insta_dm.pose_inverse(np_(pose)), R.pose_inverse(hi(pose)), dtype, "pose_inverse")
    P = insta_dm.pose_vec2mat(np_(pose))
    assert_close(insta_dm.pose_mat2vec(P), pose, dtype, "pose_mat2vec")
    # composing with the inverse gives the identity
    ident = insta_dm.pose_compose(insta_dm.pose_inverse(np_(pose)), np_(pose))
    assert_close(ident, torch.zeros_like(pose), dtype, "pose_compose(inverse, pose)", nonzero=False)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("convention", ["exact", "reference"])
@pytest.mark.parametrize("alpha", [1, 2, 3])
def test_upsample_intrinsics(dtype, convention, alpha):
    K = torch.tensor([[[500.0, 0, 320.5], [0, 480.0, 240.25], [0, 0, 1]], [[100.0, 0, 50], [0, 90, 40], [0, 0, 1]]],
                     dtype=dtype)
    out = insta_dm.upsample_intrinsics(np_(K), alpha, convention)
    assert_close(out, R.upsample_intrinsics(hi(K), alpha, convention), dtype, "upsample_intrinsics")
    assert_close(insta_dm.upsample_intrinsics(np_(K[0]), alpha, convention), R.upsample_intrinsics(hi(K), alpha, convention)[0],
                 dtype, "upsample_intrinsics (3, 3)")


def test_upsample_intrinsics_defaults_follow_the_preset():
    K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    paper = insta_dm.upsample_intrinsics(K)  # alpha 2, exact
    ref = insta_dm.upsample_intrinsics(K, preset="reference")  # alpha 3, c' = alpha c
    np.testing.assert_array_equal(paper, [[200, 0, 100.5], [0, 200, 80.5], [0, 0, 1]])
    np.testing.assert_array_equal(ref, [[300, 0, 150], [0, 300, 120], [0, 0, 1]])


# ---------------------------------------------------------------------------------------------
# Inverse warp (eq. 2)


def inverse_warp_case(dtype, preset, seed, padding=None, batched_K=True, with_ref=True, **kw):
    s = scene(seed, dtype, batched_K=batched_K, **kw)
    opt = options(preset, padding=padding)
    return s, opt


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("padding", ["zeros", "border"])
@pytest.mark.parametrize("batched_K", [True, False])
def test_inverse_warp_forward_and_backward(dtype, preset, padding, batched_K):
    seed = 10 + 2 * batched_K + (padding == "border")
    s, opt = inverse_warp_case(dtype, preset, seed, padding, batched_K, t=0.15, r=0.03)
    image, depth, pose, K, ref = s["image"], s["depth"], s["pose"], s["K"], s["ref"]
    warped, valid, z, sampled = insta_dm.inverse_warp(np_(image), np_(depth), np_(pose), np_(K), np_(ref),
                                                      preset=preset, padding=padding)
    leaves = [hi(t).requires_grad_() for t in (image, depth, pose, ref)]
    rw, rv, rz, rs = R.inverse_warp(leaves[0], leaves[1], leaves[2], hi(K), leaves[3], opt)
    assert_close(warped, rw, dtype, "warped")
    assert_close(valid, rv, dtype, "valid")
    assert 0.05 < float(rv.mean()) < 0.98, "the pose should move some points out of view"
    assert_close(z, rz, dtype, "computed_depth")
    assert_close(sampled, rs, dtype, "sampled_ref")

    # Gradients, away from integer sample positions (where bilinear sampling has no derivative).
    u, v = R.sample_coordinates(hi(depth), hi(pose), hi(K), opt)
    smooth = ((R.distance_to_integer(u) > coord_eps(dtype)) & (R.distance_to_integer(v) > coord_eps(dtype)))
    smooth = smooth.unsqueeze(1).to(dtype)
    gw = upstream(rw.shape, dtype, 1) * smooth
    gz = upstream(rz.shape, dtype, 2) * smooth
    gs = upstream(rs.shape, dtype, 3) * smooth
    gi, gd, gp, gr = insta_dm.inverse_warp_backward(np_(image), np_(depth), np_(pose), np_(K), np_(gw), np_(gz),
                                                    np_(ref), np_(gs), preset=preset, padding=padding)
    ri, rd, rp, rr = ref_grads([(rw, hi(gw)), (rz, hi(gz)), (rs, hi(gs))], leaves)
    assert_close(gi, ri, dtype, "grad image")
    assert_close(gd, rd, dtype, "grad depth")
    assert_close(gp, rp, dtype, "grad pose")
    assert_close(gr, rr, dtype, "grad ref_depth")


@pytest.mark.parametrize("dtype", DTYPES)
def test_inverse_warp_partial_gradients_and_no_ref(dtype):
    s, opt = inverse_warp_case(dtype, "paper", 20)
    image, depth, pose, K = s["image"], s["depth"], s["pose"], s["K"]
    out = insta_dm.inverse_warp(np_(image), np_(depth), np_(pose), np_(K))
    assert len(out) == 3
    gw = upstream(image.shape, dtype, 4)
    gi, gd, gp, gr = insta_dm.inverse_warp_backward(np_(image), np_(depth), np_(pose), np_(K), np_(gw),
                                                    needs_image=False, needs_pose=False)
    assert gi is None and gp is None and gr is None and gd is not None
    full = insta_dm.inverse_warp_backward(np_(image), np_(depth), np_(pose), np_(K), np_(gw))
    np.testing.assert_array_equal(gd, full[1])


@pytest.mark.parametrize("dtype", DTYPES)
def test_inverse_warp_points_behind_the_camera(dtype):
    """Negative depth is data: Z is clamped to min_depth, the point projects far out (0, invalid)."""
    s, opt = inverse_warp_case(dtype, "paper", 21)
    depth = s["depth"].clone()
    depth[:, :, ::5, ::7] *= -1
    out = insta_dm.inverse_warp(np_(s["image"]), np_(depth), np_(s["pose"]), np_(s["K"]), min_depth=1e-2)
    ref = R.inverse_warp(hi(s["image"]), hi(depth), hi(s["pose"]), hi(s["K"]), None, dict(opt, min_depth=1e-2))
    for a, b, name in zip(out, ref, ["warped", "valid", "computed_depth"]):
        assert_close(a, b, dtype, name)
    assert float(torch.as_tensor(out[2]).min()) == pytest.approx(1e-2)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("preset", PRESETS)
def test_inverse_warp_fronto_parallel_plane(dtype, preset):
    """A synthetic scene: a plane at Z = 2 under a translation tx shifts the image by fx tx / Z."""
    B, C, H, W = 1, 2, 16, 24
    fx, tx, Z = 20.0, 0.13, 2.0
    K = torch.tensor([[fx, 0, 11.5], [0, fx, 7.5], [0, 0, 1]], dtype=dtype)
    y, x = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    image = torch.stack([0.3 + 0.02 * x + 0.01 * y, 0.5 - 0.01 * x]).unsqueeze(0)  # linear ramps
    depth = torch.full((B, 1, H, W), Z, dtype=dtype)
    pose = torch.tensor([[tx, 0, 0, 0, 0, 0]], dtype=dtype)
    warped, valid, z = insta_dm.inverse_warp(np_(image), np_(depth), np_(pose), np_(K), preset=preset)
    rw, rv, rz, _ = R.inverse_warp(hi(image), hi(depth), hi(pose), hi(K), None, options(preset))
    assert_close(warped, rw, dtype, "warped")
    assert_close(valid, rv, dtype, "valid")
    assert_close(z, rz, dtype, "computed_depth")
    shift = fx * tx / Z  # 1.3 px
    inside = (x + shift <= W - 1).unsqueeze(0).unsqueeze(0)
    expected = torch.stack([0.3 + 0.02 * (x + shift) + 0.01 * y, 0.5 - 0.01 * (x + shift)]).unsqueeze(0)
    assert_close(torch.as_tensor(warped), expected, dtype, "warped (known answer)", mask=inside)


# ---------------------------------------------------------------------------------------------
# Forward warp (eq. 3-4)


def forward_case(dtype, seed, B=2, C=3, H=20, W=28, N=2, t=0.08, r=0.02):
    s = scene(seed, dtype, B=B, C=C, H=H, W=W, t=t, r=r)
    rng = np.random.default_rng(seed + 1000)
    masks = np.zeros((B, N, H, W))
    for b in range(B):
        for k in range(N):
            y0, x0 = rng.integers(0, H // 2), rng.integers(0, W // 2)
            masks[b, k, y0:y0 + rng.integers(3, H // 2), x0:x0 + rng.integers(3, W // 2)] = 1
    s["masks"] = torch.tensor(masks, dtype=dtype)
    return s


FORWARD_MODES = [
    ("paper", {}),
    ("paper", {"alpha": 1}),
    ("paper", {"alpha": 3, "splat_rounding": "truncate"}),
    ("reference", {}),
    ("reference", {"detach": False}),
    ("reference", {"alpha": 2, "forward_image": "splat", "detach": False}),
    ("paper", {"forward_image": "inverse_resample", "padding": "border"}),
]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("mode", range(len(FORWARD_MODES)))
def test_forward_warp_forward_and_backward(dtype, mode):
    preset, over = FORWARD_MODES[mode]
    opt = options(preset, **over)
    s = forward_case(dtype, 30 + mode)
    image, depth, pose, K, masks = s["image"], s["depth"], s["pose"], s["K"], s["masks"]
    warped, splat, valid, index, wmasks = insta_dm.forward_warp(np_(image), np_(depth), np_(pose), np_(K),
                                                                masks=np_(masks), preset=preset, **over)
    leaves = [hi(t).requires_grad_() for t in (image, depth, pose)]
    ref = R.forward_warp(leaves[0], leaves[1], leaves[2], hi(K), hi(masks), opt, eps=fw_eps(dtype))
    stable = ~ref["unstable"]
    resample = opt["forward_image"] == "inverse_resample"
    if resample:  # the inverse resampling of the image adds sample points: keep them off integers too
        u, v = R.sample_coordinates(ref["depth"], R.pose_inverse(hi(pose)), hi(K), opt)
        e = coord_eps(dtype)
        stable &= ((R.distance_to_integer(u) > e) & (R.distance_to_integer(v) > e)).unsqueeze(1)
    assert float(stable.double().mean()) > 0.9, "too many ambiguous pixels for a meaningful comparison"
    assert float(ref["valid"].mean()) > 0.3
    np.testing.assert_array_equal(np.asarray(index)[stable.numpy()], ref["source_index"][stable].numpy())
    assert_close(splat, ref["depth"], dtype, "splatted depth", stable)
    assert_close(valid, ref["valid"], dtype, "valid", stable)
    assert_close(warped, ref["warped"], dtype, "warped", stable)
    assert_close(wmasks, ref["masks"], dtype, "masks", stable)
    assert index.dtype == np.int32 and warped.dtype == np.dtype(str(dtype).split(".")[1])

    gw = upstream(image.shape, dtype, 5) * stable.to(dtype)
    gd = upstream(ref["depth"].shape, dtype, 6) * stable.to(dtype)
    gi, gdep, gp = insta_dm.forward_warp_backward(np_(image), np_(depth), np_(pose), np_(K), splat, index, np_(gw),
                                                   np_(gd), preset=preset, **over)
    ri, rd, rp = ref_grads([(ref["warped"], hi(gw)), (ref["depth"], hi(gd))], leaves)
    assert_close(gi, ri, dtype, "grad image")
    detached = opt["detach_forward_warp"]
    assert_close(gdep, rd, dtype, "grad depth", nonzero=not detached)
    assert_close(gp, rp, dtype, "grad pose", nonzero=not detached)
    if detached:
        assert not np.any(gdep) and not np.any(gp)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("preset", PRESETS)
def test_forward_warp_plane_scene(dtype, preset):
    """A synthetic scene: a plane at Z = 2 translated by (tx, ty) splats every pixel fx tx / Z columns
    and fy ty / Z rows over; the columns it leaves behind are holes. (ty != 0 keeps the sub-pixels
    off integer rows: truncation is discontinuous there, docs/conventions.md.)"""
    B, C, H, W = 1, 1, 12, 20
    fx, tx, ty, Z = 16.0, 0.205, 0.0125, 2.0  # shift (1.64, 0.1) px
    K = torch.tensor([[fx, 0, 9.5], [0, fx, 5.5], [0, 0, 1]], dtype=dtype)
    y, x = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    image = (0.2 + 0.03 * x + 0.01 * y).view(B, C, H, W)
    depth = torch.full((B, 1, H, W), Z, dtype=dtype)
    pose = torch.tensor([[tx, ty, 0, 0, 0, 0]], dtype=dtype)
    out = insta_dm.forward_warp(np_(image), np_(depth), np_(pose), np_(K), preset=preset)
    ref = R.forward_warp(hi(image), hi(depth), hi(pose), hi(K), None, options(preset), eps=fw_eps(dtype))
    stable = ~ref["unstable"]
    assert bool(stable.all())
    for a, name in zip(out[:3], ["warped", "depth", "valid"]):
        assert_close(a, ref[name], dtype, name)
    np.testing.assert_array_equal(out[3], ref["source_index"].numpy())
    assert float(ref["valid"][..., :, :1].sum()) == 0  # the first column is a hole
    assert_close(out[1], depth, dtype, "depth (known answer)", mask=ref["valid"].bool())
