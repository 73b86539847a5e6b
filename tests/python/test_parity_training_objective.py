"""Parity of the training objective over the paper's three-frame cyclic scheme (Fig. 5,
insta_dm.TrainingObjective, objective.hpp) with its composition from the plain PyTorch
implementation: the four directions' forward warps, the re-arranged Obj-PoseNet batch (instances
present in the target and the intermediate frame; pairs in temporal order, the swapped ones'
outputs inverted; same-direction motions averaged), stage B and the five terms as means. Values
of every term, the Obj-PoseNet inputs, and the gradients of the three depths, the four ego poses,
the network's object motions and the height prior (torch autograd vs the library), for Table 3's
configurations."""
import numpy as np
import pytest
import torch

import insta_dm
import reference_impl as R
from helpers import assert_close, coord_eps, fw_eps, hi, make_K, make_pose, np_, options, smooth_field
from test_parity_instance import boxes

DIRECTIONS = [(0, 1), (1, 0), (2, 1), (1, 2)]  # SynthesisScheme::three_frame()
REVERSE = [1, 0, 3, 2]
SAME_MOTION = [(0, 3), (1, 2)]
MEAN, STD = 0.45, 0.225


def scene(seed, dtype, B=2, C=3, N=2, H=14, W=20):
    rng = np.random.default_rng(seed)
    s = dict(
        images=[smooth_field(rng, B, C, H, W) for _ in range(3)],
        depths=[2.5 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0) for _ in range(3)],
        masks=[boxes(rng, B, N, H, W) for _ in range(3)],
        egos=[make_pose(rng, B, 0.06, 0.015) for _ in range(4)],
        K=make_K(B, H, W, rng),
    )
    return {k: [torch.tensor(a, dtype=dtype) for a in v] if isinstance(v, list) else torch.tensor(v, dtype=dtype)
            for k, v in s.items()}


def reference(s, opt, variant, motion_of, p_h, dtype, e):
    """eq. 1 over the three-frame scheme from reference_impl (float64); motion_of(total) gives the
    network outputs once the instances are known. Also whether every discrete choice is unambiguous
    at the library's precision."""
    instances, geometric, forward = {"baseline": (0, 0, 0), "baseline+gc": (0, 1, 0), "inverse": (1, 0, 0),
                                     "inverse+gc": (1, 1, 0), "forward": (1, 0, 1), "full": (1, 1, 1)}[variant]
    depths = [hi(d).requires_grad_() for d in s["depths"]]
    egos = [hi(p).requires_grad_() for p in s["egos"]]
    images, K = [hi(i) for i in s["images"]], hi(s["K"])
    masks = [hi(m) if instances else hi(m)[:, :0] for m in s["masks"]]
    B, N = masks[0].shape[:2]
    generic = True
    warped = []
    for d, (src, tgt) in enumerate(DIRECTIONS):
        if instances and forward:
            fw = R.forward_warp(images[src], depths[src], egos[REVERSE[d]], K, masks[src], opt, eps=fw_eps(dtype))
            generic &= not bool(fw["unstable"].any())
            wm = R.round_mask(fw["masks"], opt["mask_rounding"]).detach()
            warped.append((fw["warped"], fw["depth"], wm))
        else:
            warped.append((images[src], depths[src], masks[src]))
    # the re-arranged batch, in (direction, image, slot) order
    rows = [(d, b, k) for d, (src, tgt) in enumerate(DIRECTIONS) for b in range(B) for k in range(N)
            if masks[tgt][b, k].sum() > 0.5 and warped[d][2][b, k].sum() > 0.5]
    motion = hi(motion_of(len(rows))).requires_grad_()
    first, second, poses = [], [], [torch.zeros(B, N, 6, dtype=torch.float64) for _ in DIRECTIONS]
    valid = [torch.zeros(B, N, dtype=torch.bool) for _ in DIRECTIONS]
    for i, (d, b, k) in enumerate(rows):
        src, tgt = DIRECTIONS[d]
        target = (images[tgt][b] - MEAN) / STD * masks[tgt][b, k]
        inter = (warped[d][0][b] - MEAN) / STD * warped[d][2][b, k]
        swapped = src < tgt  # earlier_first: the intermediate frame is the earlier one
        first.append(inter if swapped else target)
        second.append(target if swapped else inter)
        p = R.pose_inverse(motion[i:i + 1])[0] if swapped else motion[i]
        poses[d] = poses[d].index_put((torch.tensor([b]), torch.tensor([k])), p[None])
        valid[d][b, k] = True
    if forward:
        for d0, d1 in SAME_MOTION:
            both = (valid[d0] & valid[d1])[..., None]
            avg = 0.5 * (poses[d0] + poses[d1])
            poses[d0], poses[d1] = torch.where(both, avg, poses[d0]), torch.where(both, avg, poses[d1])
    ph = torch.tensor(p_h, dtype=torch.float64, requires_grad=True)
    terms = dict(reconstruction=0, geometric=0, smoothness=0, translation=0, height=0)
    t_count, h_count = 0, 0
    for d, (src, tgt) in enumerate(DIRECTIONS):
        bg = R.background_mask(masks[src], masks[tgt])
        rec, val, incons, weight, _, coords = R.instance_reconstruction(
            images[src], depths[src], depths[tgt], bg, egos[d], warped[d][0], warped[d][1], warped[d][2], poses[d], K,
            opt)
        for u, v in coords:
            generic &= bool(((R.distance_to_integer(u) > e) & (R.distance_to_integer(v) > e)).all())
        terms["reconstruction"] = terms["reconstruction"] + R.reconstruction_loss(
            images[tgt], rec, weight if geometric else val, val, opt) / 4
        if geometric:
            terms["geometric"] = terms["geometric"] + R.geometric_consistency_loss(incons, val) / 4
        if N:
            terms["translation"] = terms["translation"] + R.translation_prior_loss(
                poses[d][..., :3], depths[tgt], masks[tgt], warped[d][1], warped[d][2], K, opt)
            t_count += R.translation_prior_count(warped[d][2], masks[tgt])
    for f in range(3):
        terms["smoothness"] = terms["smoothness"] + R.smoothness_loss(depths[f], images[f], opt) / 3
        if N:
            h, n = R.height_loss(depths[f], masks[f], K, ph, opt, with_count=True)
            terms["height"] = terms["height"] + h * n
            h_count += n
    total = R.finish_terms(terms, t_count, h_count, opt)
    inputs = (torch.stack(first), torch.stack(second)) if rows else None
    return dict(terms=terms, total=total, leaves=depths + egos + [motion, ph], motion=motion, inputs=inputs,
                rows=rows, generic=generic)


# float32 on the configurations without forward warps: with four of them a float32 scene whose every
# splat is unambiguous at the library's precision is too rare (none in 40 seeds at 10x14); the pair
# objective's float32 parity (test_parity_objective.py) covers the forward warp in float32.
CASES = [(torch.float64, v) for v in ["full", "forward", "inverse+gc", "baseline+gc"]] + \
        [(torch.float32, v) for v in ["inverse+gc", "baseline+gc"]]


@pytest.mark.parametrize("dtype,variant", CASES)
def test_training_objective(dtype, variant):
    opt = options("paper", detach=False)
    e = coord_eps(dtype) if dtype == torch.float64 else 2e-4
    rng = np.random.default_rng(3)
    motions = {}

    def motion_of(n):
        if n not in motions:
            motions[n] = torch.tensor(np.array([make_pose(rng, 1, 0.1, 0.02)[0] for _ in range(n)]).reshape(n, 6),
                                      dtype=dtype)
        return motions[n]

    for seed in range(20, 220):
        s = scene(seed, dtype, **(dict(H=10, W=14) if dtype == torch.float32 else {}))
        ref = reference(s, opt, variant, motion_of, 0.7, dtype, e)
        if ref["generic"]:
            break
    else:
        raise AssertionError("no generic seed found")
    obj = insta_dm.TrainingObjective(preset="paper", detach=False, variant=variant, object_order="earlier_first",
                                     normalise_instance_gradients=False, input_mean=MEAN, input_std=STD)
    obj.warp([np_(t) for t in s["images"]], [np_(t) for t in s["depths"]], [np_(t) for t in s["masks"]],
             [np_(t) for t in s["egos"]], np_(s["K"]))
    inst = obj.instances()
    assert inst["total"] == len(ref["rows"])
    B = s["K"].shape[0]
    assert [(img // B, img % B, k) for img, k in zip(inst["image"], inst["slot"])] == ref["rows"]
    G1 = G2 = None
    if ref["inputs"] is not None:
        first, second = obj.object_inputs()
        assert_close(torch.tensor(first), ref["inputs"][0], dtype, "first input")
        assert_close(torch.tensor(second), ref["inputs"][1], dtype, "second input")
        G1, G2 = torch.randn_like(ref["inputs"][0]), torch.randn_like(ref["inputs"][1])
    motion = ref["motion"].detach().to(dtype)
    got = obj.evaluate(np_(motion), 0.7)
    for name in ["reconstruction", "geometric", "smoothness", "translation", "height"]:
        assert_close(torch.tensor(got[name], dtype=dtype), torch.as_tensor(ref["terms"][name]), dtype, "term " + name,
                     nonzero=False)
    assert_close(torch.tensor(got["total"], dtype=dtype), ref["total"], dtype, "total")
    S = 0.5 * ref["total"]
    if G1 is not None:
        S = S + (ref["inputs"][0] * G1).sum() + (ref["inputs"][1] * G2).sum()
    want = torch.autograd.grad(S, ref["leaves"], allow_unused=True)
    g_depths, g_egos, g_motion, g_ph = obj.backward(0.5, None if G1 is None else np_(G1.to(dtype)),
                                                    None if G2 is None else np_(G2.to(dtype)))
    names = [f"depth_{f}" for f in range(3)] + [f"ego_pose_{d}" for d in range(4)] + ["motion", "height_prior"]
    for name, g, r in zip(names, list(g_depths) + list(g_egos) + [g_motion, torch.tensor(g_ph)], want):
        assert_close(torch.as_tensor(g).to(dtype), r, dtype, "grad " + name, nonzero=False)


def test_training_objective_normalises_instance_gradients():
    """§3.3: with normalise_instance_gradients, each instance's motion gradient is scaled by
    InstanceBatch.gradient_scale (1 / pixels, averaging 1)."""
    s = scene(21, torch.float64)
    args = ([np_(t) for t in s["images"]], [np_(t) for t in s["depths"]], [np_(t) for t in s["masks"]],
            [np_(t) for t in s["egos"]], np_(s["K"]))
    grads = []
    for normalise in (False, True):
        obj = insta_dm.TrainingObjective(normalise_instance_gradients=normalise)
        obj.warp(*args)
        inst = obj.instances()
        motion = np.full((inst["total"], 6), 0.01)
        obj.evaluate(motion, 1.0)
        grads.append(obj.backward(1.0)[2])
    inverse = 1.0 / np.maximum(np.asarray(inst["pixels"], dtype=np.float64), 1)
    scale = inverse / inverse.mean()
    np.testing.assert_allclose(grads[1], grads[0] * scale[:, None], rtol=1e-12, atol=1e-15)
    assert np.abs(grads[0]).max() > 0


def test_training_objective_errors():
    obj = insta_dm.TrainingObjective()
    with pytest.raises(ValueError, match=r"call warp\(\) first"):
        obj.evaluate(np.zeros((1, 6)), 1.0)
    s = scene(22, torch.float64)
    with pytest.raises(ValueError, match=r"expected 4 ego poses \(one per direction\), got 3"):
        obj.warp([np_(t) for t in s["images"]], [np_(t) for t in s["depths"]], [np_(t) for t in s["masks"]],
                 [np_(t) for t in s["egos"][:3]], np_(s["K"]))
    with pytest.raises(ValueError, match=r"unknown variant 'fast'"):
        insta_dm.TrainingObjective(variant="fast")
