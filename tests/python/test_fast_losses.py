"""insta_dm.smoothness_loss_and_backward (L_s, eq. 21, in one pass) and the autograd Function that
uses it: bitwise the values of the separate calls, parity with the plain PyTorch L_s, float32 and
float64, both forms."""
import numpy as np
import pytest
import torch

import insta_dm
import insta_dm.torch as idt
import reference_impl as R
from helpers import DTYPES, assert_close, hi, np_, options, smooth_field


def scene(dtype, B=2, H=19, W=23, seed=7):
    rng = np.random.default_rng(seed)
    depth = 2 + smooth_field(rng, B, 1, H, W, amplitude=0.3, offset=0) + rng.normal(0, 0.05, (B, 1, H, W))
    image = smooth_field(rng, B, 3, H, W) + rng.normal(0, 0.05, (B, 3, H, W))
    return torch.tensor(depth, dtype=dtype), torch.tensor(image, dtype=dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("form", ["paper", "reference"])
def test_smoothness_loss_and_backward_is_the_separate_calls(dtype, form):
    depth, image = scene(dtype)
    loss, g = insta_dm.smoothness_loss_and_backward(np_(depth), np_(image), 1.7, smoothness=form)
    assert loss == insta_dm.smoothness_loss(np_(depth), np_(image), smoothness=form)
    np.testing.assert_array_equal(g, insta_dm.smoothness_loss_backward(np_(depth), np_(image), 1.7, smoothness=form))
    # parity with the plain PyTorch L_s
    ld = hi(depth).requires_grad_()
    ref = R.smoothness_loss(ld, hi(image), options(smoothness=form))
    (rg,) = torch.autograd.grad(1.7 * ref, [ld])
    assert_close(torch.tensor(loss, dtype=dtype), ref, dtype, "L_s")
    assert_close(g, rg, dtype, "grad depth")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("form", ["paper", "reference"])
def test_autograd_smoothness_uses_the_fused_pass(dtype, form):
    depth, image = scene(dtype)
    d = depth.clone().requires_grad_()
    loss = idt.smoothness_loss(d, image, smoothness=form)
    loss.backward()
    # upstream gradient 1: bitwise the library's backward; another upstream gradient: scaled
    np.testing.assert_array_equal(d.grad.numpy(),
                                  insta_dm.smoothness_loss_backward(np_(depth), np_(image), 1.0, smoothness=form))
    L = insta_dm.smoothness_loss(np_(depth), np_(image), smoothness=form)
    assert loss.item() == torch.tensor(L, dtype=dtype).item()
    d2 = depth.clone().requires_grad_()
    (0.3 * idt.smoothness_loss(d2, image, smoothness=form)).backward()
    g = insta_dm.smoothness_loss_backward(np_(depth), np_(image), 0.3, smoothness=form)
    assert_close(d2.grad, torch.from_numpy(g), dtype, "grad depth, upstream 0.3")
    # no gradient asked for: the forward alone
    with torch.no_grad():
        assert idt.smoothness_loss(depth, image, smoothness=form).item() == loss.item()
