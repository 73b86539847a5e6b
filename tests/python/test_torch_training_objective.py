"""insta_dm.torch.TrainingObjective: the gradients that torch autograd assembles through its two
Functions, with a small differentiable "Obj-PoseNet" between them, equal the numpy engine's
backward with the network's input gradients (insta_dm.TrainingObjective.backward), for the forward
and the inverse configurations; and a swapped-in tensor is refused."""
import numpy as np
import pytest
import torch

import insta_dm
import insta_dm.torch as idt
from helpers import np_
from test_parity_training_objective import MEAN, STD, scene


def network(first, second, weight):
    """A differentiable stand-in for Obj-PoseNet: (total, C, H, W) x 2 -> (total, 6)."""
    feats = torch.cat([first.mean((2, 3)), second.mean((2, 3))], 1)  # (total, 2C)
    return 0.01 * torch.tanh(feats @ weight)


@pytest.mark.parametrize("variant", ["full", "inverse+gc"])
def test_torch_training_objective_matches_the_engine(variant):
    s = scene(31, torch.float64)
    kw = dict(variant=variant, input_mean=MEAN, input_std=STD, detach=False)
    depths = [d.clone().requires_grad_() for d in s["depths"]]
    egos = [p.clone().requires_grad_() for p in s["egos"]]
    weight = torch.linspace(-1, 1, 36, dtype=torch.float64).reshape(6, 6).requires_grad_()
    ph = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
    obj = idt.TrainingObjective(**kw)
    first, second = obj.warp(s["images"], depths, s["masks"], egos, s["K"])
    assert obj.instances()["total"] == first.shape[0] > 0
    motion = network(first, second, weight)
    terms = obj.evaluate(motion, ph)
    terms.total.backward()

    # The same chain by hand: the engine's backward with the network's input gradients.
    e = insta_dm.TrainingObjective(**kw)
    e.warp([np_(t) for t in s["images"]], [np_(t) for t in s["depths"]], [np_(t) for t in s["masks"]],
           [np_(t) for t in s["egos"]], np_(s["K"]))
    a, b = (torch.from_numpy(x).requires_grad_() for x in e.object_inputs())
    m = network(a, b, weight.detach())
    got = e.evaluate(np_(m), 0.8)
    assert got["total"] == pytest.approx(float(terms.total), rel=1e-12)
    g_depths, g_egos, g_motion, g_ph = e.backward(1.0)
    m.backward(torch.from_numpy(g_motion))
    g_depths2, g_egos2 = e.object_inputs_backward(np_(a.grad), np_(b.grad))
    for d, g1, g2 in zip(depths, g_depths, g_depths2):
        np.testing.assert_allclose(np_(d.grad), g1 + g2, rtol=1e-10, atol=1e-14)
    for p, g1, g2 in zip(egos, g_egos, g_egos2):
        np.testing.assert_allclose(np_(p.grad), g1 + g2, rtol=1e-10, atol=1e-14)
    assert float(ph.grad) == pytest.approx(g_ph, rel=1e-12)
    assert np.abs(np_(weight.grad)).max() > 0


def test_torch_training_objective_refuses_inputs_changed_in_place():
    s = scene(32, torch.float64)
    obj = idt.TrainingObjective()
    depths = [d.clone() for d in s["depths"]]
    first, second = obj.warp(s["images"], depths, s["masks"], s["egos"], s["K"])
    depths[0].add_(1.0)
    with pytest.raises(RuntimeError, match=r"'depths\[0\]' was modified in place"):
        obj.evaluate(torch.zeros(first.shape[0], 6, dtype=torch.float64), 1.0)
