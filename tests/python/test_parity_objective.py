"""Parity of the whole training objective (paper eq. 1, objective.hpp) with its composition from the
plain PyTorch implementation: both directions' forward warp (stage A), mask rounding, instance-wise
reconstruction (stage B) and the five terms; values of every term and gradients of both depths,
both ego-motions, the object motions and the height prior (torch autograd vs the library)."""
import numpy as np
import pytest
import torch

import insta_dm
import reference_impl as R
from helpers import DTYPES, PRESETS, assert_close, coord_eps, fw_eps, hi, np_, options
from test_parity_instance import synthesis_scene

NAMES = ["image_1", "image_2", "depth_1", "depth_2", "masks_1", "masks_2", "ego_pose_12", "ego_pose_21", "K"]
LEAVES = ["depth_1", "depth_2", "ego_pose_12", "ego_pose_21", "object_pose_0", "object_pose_1"]


def reference_objective(s, opt, p_h, dtype, e):
    """eq. 1 from reference_impl, on float64 copies of the scene; also whether every discrete choice
    (z-buffer winners, splat and mask rounding, sampling cells) is unambiguous at the library's
    precision, so that the objective is differentiable and the two implementations agree."""
    L = {k: hi(s[k]).requires_grad_() for k in LEAVES}
    p = torch.tensor(p_h, dtype=torch.float64, requires_grad=True)
    images, depths = [hi(s["image_1"]), hi(s["image_2"])], [L["depth_1"], L["depth_2"]]
    masks, egos = [hi(s["masks_1"]), hi(s["masks_2"])], [L["ego_pose_12"], L["ego_pose_21"]]
    objs, K = [L["object_pose_0"], L["object_pose_1"]], hi(s["K"])
    generic = True
    terms = dict(reconstruction=0, geometric=0, smoothness=0, translation=0, height=0)
    t_count, h_count = 0, 0
    for d in range(2):
        src, tgt = d, 1 - d
        bg = R.background_mask(masks[0], masks[1])
        fw = R.forward_warp(images[src], depths[src], egos[src], K, masks[src], opt, eps=fw_eps(dtype))
        generic &= not bool(fw["unstable"].any())
        if opt["forward_image"] == "inverse_resample":
            u, v = R.sample_coordinates(fw["depth"], R.pose_inverse(egos[src]), K, opt)
            generic &= bool(((R.distance_to_integer(u) > e) & (R.distance_to_integer(v) > e)).all())
        if opt["mask_rounding"] == "round":
            generic &= bool(((fw["masks"] - 0.5).abs() > 1e-4).all())
        wm = R.round_mask(fw["masks"], opt["mask_rounding"]).detach()
        rec, valid, incons, weight, prop, coords = R.instance_reconstruction(
            images[src], depths[src], depths[tgt], bg, egos[tgt], fw["warped"], fw["depth"], wm, objs[d], K, opt)
        for k, (u, v) in enumerate(coords):  # stage B's sample points
            generic &= bool(((R.distance_to_integer(u) > e) & (R.distance_to_integer(v) > e)).all())
            if k > 0 and opt["mask_rounding"] == "round":
                sm = R.bilinear_sample(wm[:, k - 1:k], u, v, opt["padding"])
                generic &= bool(((sm - 0.5).abs() > 1e-4).all())
        # every term a mean (objective.hpp): L_r, L_g over the two directions, L_s over the two frames,
        # L_t and L_h over the instances they count
        terms["reconstruction"] = terms["reconstruction"] + R.reconstruction_loss(images[tgt], rec, weight, valid, opt) / 2
        terms["geometric"] = terms["geometric"] + R.geometric_consistency_loss(incons, valid) / 2
        terms["smoothness"] = terms["smoothness"] + R.smoothness_loss(depths[d], images[d], opt) / 2
        # L_t: t(P^k_{t->s}) against t_p = mean X_fw - mean X_t
        terms["translation"] = terms["translation"] + R.translation_prior_loss(
            objs[d][..., :3], depths[tgt], masks[tgt], fw["depth"], wm, K, opt)
        t_count += R.translation_prior_count(wm, masks[tgt])
        h, n = R.height_loss(depths[d], masks[d], K, p, opt, with_count=True)
        terms["height"] = terms["height"] + h * n
        h_count += n
    terms["translation"] = terms["translation"] / max(t_count, 1)
    terms["height"] = terms["height"] / max(h_count, 1)
    w = opt["weights"]
    total = sum(w[k] * v for k, v in terms.items())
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
def test_objective(dtype, preset):
    opt = options(preset)
    p_h = 0.6
    s, (terms, total, leaves, _) = generic_scene(dtype, preset, opt, p_h, 70 + 100 * (preset == "reference"))
    obj = insta_dm.Objective(preset=preset)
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
