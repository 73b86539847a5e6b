"""Parity of the whole training objective (paper eq. 1, objective.hpp) with its composition from the
plain PyTorch implementation: both directions' forward warp (stage A), mask rounding, instance-wise
reconstruction (stage B) and the five terms; values of every term and gradients of both depths,
both ego-motions, the object motions and the height prior (torch autograd vs the library)."""
import pytest
import torch

import insta_dm
import reference_impl as R
from helpers import DTYPES, PRESETS, assert_close, coord_eps, fw_eps, hi, np_, options
from test_parity_instance import synthesis_scene

NAMES = ["image_1", "image_2", "depth_1", "depth_2", "masks_1", "masks_2", "ego_pose_12", "ego_pose_21", "K"]
LEAVES = ["depth_1", "depth_2", "ego_pose_12", "ego_pose_21", "object_pose_0", "object_pose_1"]


def reference_objective(s, opt, p_h, dtype, e):
    """eq. 1 from reference_impl (R.objective), on float64 copies of the scene; also whether every
    discrete choice (z-buffer winners, splat and mask rounding, sampling cells) is unambiguous at
    the library's precision, so that the objective is differentiable and the two implementations
    agree."""
    L = {k: hi(s[k]).requires_grad_() for k in LEAVES}
    p = torch.tensor(p_h, dtype=torch.float64, requires_grad=True)
    terms, total, directions = R.objective(
        [hi(s["image_1"]), hi(s["image_2"])], [L["depth_1"], L["depth_2"]], [hi(s["masks_1"]), hi(s["masks_2"])],
        [L["ego_pose_12"], L["ego_pose_21"]], [L["object_pose_0"], L["object_pose_1"]], hi(s["K"]), p, opt,
        eps=fw_eps(dtype))
    generic = True
    for src, fw, wm, coords in directions:
        generic &= not bool(fw["unstable"].any())
        if opt["forward_image"] == "inverse_resample":
            u, v = R.sample_coordinates(fw["depth"], R.pose_inverse(L[LEAVES[2 + src]]), hi(s["K"]), opt)
            generic &= bool(((R.distance_to_integer(u) > e) & (R.distance_to_integer(v) > e)).all())
        if opt["mask_rounding"] == "round":
            generic &= bool(((fw["masks"] - 0.5).abs() > 1e-4).all())
        for k, (u, v) in enumerate(coords):  # stage B's sample points
            generic &= bool(((R.distance_to_integer(u) > e) & (R.distance_to_integer(v) > e)).all())
            if k > 0 and opt["mask_rounding"] == "round":
                sm = R.bilinear_sample(wm[:, k - 1:k], u, v, opt["padding"])
                generic &= bool(((sm - 0.5).abs() > 1e-4).all())
    return terms, total, [L[k] for k in LEAVES] + [p], generic


def generic_scene(dtype, preset, opt, p_h, start):
    """The first seed whose scene is generic (see reference_objective). Every pixel of the objective
    counts, so float32 (whose margins must cover ~1e-5 px of rounding) takes a smaller scene and a
    margin of 2e-4 px (as the forward warp's) instead of 1e-3."""
    size = dict(H=14, W=20) if dtype == torch.float64 else dict(H=10, W=14)
    e = coord_eps(dtype) if dtype == torch.float64 else 2e-4
    for seed in range(start, start + 200):
        s = synthesis_scene(seed, dtype, **size)
        ref = reference_objective(s, opt, p_h, dtype, e)
        if ref[3]:
            return s, ref
    raise AssertionError("no generic seed found")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("support", ["all", "background"])
def test_objective(dtype, preset, support):
    opt = options(preset, geometric_support=support)
    p_h = 0.6
    s, (terms, total, leaves, _) = generic_scene(dtype, preset, opt, p_h, 70 + 100 * (preset == "reference"))
    obj = insta_dm.Objective(preset=preset, geometric_support=support)
    obj.warp(*(np_(s[k]) for k in NAMES))
    assert obj.direction(0)["warped_image"].shape == s["image_1"].shape
    got = obj.evaluate(np_(s["object_pose_0"]), np_(s["object_pose_1"]), p_h)
    for name in ["reconstruction", "geometric", "smoothness", "translation", "height"]:
        assert_close(torch.tensor(got[name], dtype=dtype), terms[name], dtype, "term " + name)
    assert_close(torch.tensor(got["total"], dtype=dtype), total, dtype, "total")
    grads = obj.backward(0.5)
    want = torch.autograd.grad(0.5 * total, leaves, allow_unused=True)
    for name, g, r in zip(LEAVES + ["height_prior"], grads, want):
        if name == "height_prior":
            g = torch.tensor(g, dtype=dtype)
        assert_close(g, r, dtype, "grad " + name)
