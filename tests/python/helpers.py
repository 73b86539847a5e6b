"""Shared inputs and comparisons of the parity suite."""
import math
import os

import numpy as np
import torch

import insta_dm

DTYPES = [torch.float32, torch.float64]
PRESETS = ["paper", "reference"]


def tol(dtype):
    """The suite's bound on max |library - reference| for outputs and gradients."""
    return 1e-5 if dtype == torch.float32 else 1e-10


# SSIM-based quantities need no looser float32 bound: SSIM's variances box(x^2) - box(x)^2 (and the
# matching cancellation in its backward) would cost ~ulp(0.25) / (s_xx + s_yy + C2) ~ 1e-4 relative
# if rounded in float32, but ssim.hpp accumulates float images' moments, SSIM terms and gradient
# maps in double and rounds only the results (float32 SSIM within ~3e-8 of the exact value).


def coord_eps(dtype):
    """Sample points closer than this to an integer (in pixels) are where bilinear sampling is not
    differentiable; gradients are compared away from them."""
    return 1e-3 if dtype == torch.float32 else 1e-7


def fw_eps(dtype):
    """(pixels, relative 1/Z) margins of reference_impl.forward_warp's ambiguity mask for the
    library's working precision."""
    return (2e-4, 1e-5) if dtype == torch.float32 else (1e-8, 1e-12)


def options(preset="paper", **overrides):
    return insta_dm.options(preset=preset, **overrides)


def smooth_field(rng, B, C, H, W, amplitude=0.15, waves=4, offset=0.5):
    """Seeded smooth random images: a sum of low-frequency plane waves (at most ~2 cycles across the
    image), so that a rounding-level difference in a sample position changes the value by far less
    than the float32 tolerance."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    out = np.full((B, C, H, W), float(offset))
    for b in range(B):
        for c in range(C):
            for _ in range(waves):
                fx, fy = rng.uniform(-2, 2), rng.uniform(-2, 2)
                phase = rng.uniform(0, 2 * math.pi)
                a = amplitude * rng.uniform(0.3, 1.0)
                out[b, c] += a * np.sin(2 * math.pi * (fx * x / W + fy * y / H) + phase)
    return out


def make_K(B, H, W, rng=None, batched=True):
    K = np.zeros((B, 3, 3))
    for b in range(B):
        j = rng.uniform(-1, 1, 4) if rng is not None else np.zeros(4)
        K[b] = [[0.8 * W * (1 + 0.05 * j[0]), 0, (W - 1) / 2 + j[1]],
                [0, 0.8 * W * (1 + 0.05 * j[2]), (H - 1) / 2 + j[3]], [0, 0, 1]]
    return K if batched else K[0]


def make_pose(rng, B, t=0.05, r=0.01):
    return np.concatenate([rng.normal(0, t, (B, 3)), rng.normal(0, r, (B, 3))], 1)


def scene(seed, dtype, B=2, C=3, H=24, W=40, batched_K=True, t=0.05, r=0.01):
    """A seeded random scene: smooth source image, smooth positive depth in [1.5, 3], intrinsics,
    a small generic pose. Returns a dict of torch tensors of `dtype`."""
    rng = np.random.default_rng(seed)
    d = dict(
        image=smooth_field(rng, B, C, H, W),
        depth=2.25 + 4 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0.0),
        ref=2.0 + 3 * smooth_field(rng, B, 1, H, W, amplitude=0.05, offset=0.0),
        pose=make_pose(rng, B, t, r),
        K=make_K(B, H, W, rng, batched_K),
    )
    return {k: torch.tensor(v, dtype=dtype) for k, v in d.items()}


def upstream(shape, dtype, seed):
    """Seeded upstream gradients N(0, 1) / sqrt(numel): dL/d(output) of L = sum(w * output), so that
    gradients of every input are O(1) or smaller."""
    g = torch.Generator().manual_seed(seed)
    n = int(np.prod(shape))
    return (torch.randn(shape, generator=g, dtype=torch.float64) / math.sqrt(n)).to(dtype)


def np_(t):
    return None if t is None else t.detach().numpy()


def as_tensor(a, like):
    if a is None:
        return torch.zeros_like(like)
    return torch.as_tensor(np.asarray(a))


def hi(t):
    """The reference's working precision: the PyTorch implementation is evaluated in float64 on the
    same values (exact for float32 inputs), so that a float32 comparison measures the library's
    float32 rounding, not the reference's (whose straightforward float32 projection is ~5x less
    accurate than the library's displacement form)."""
    return None if t is None else t.detach().double()


def assert_close(lib, ref, dtype, what, mask=None, nonzero=True):
    """max |lib - ref| <= tol(dtype), over `mask` (bool, broadcastable) if given; `lib` (the
    library's result) must have dtype `dtype`; `ref` (the PyTorch implementation's) is compared in
    float64 and may be None (no gradient: zero)."""
    lib = torch.as_tensor(np.asarray(lib)) if not isinstance(lib, torch.Tensor) else lib.detach()
    assert lib.dtype == dtype, f"{what}: dtype {lib.dtype}, expected {dtype}"
    ref = torch.zeros_like(lib) if ref is None else ref.detach()
    assert lib.shape == ref.shape, f"{what}: shape {tuple(lib.shape)} vs reference {tuple(ref.shape)}"
    diff = (lib.double() - ref.double()).abs()
    if mask is not None:
        diff = diff[mask.expand_as(diff)]
    both_nan = torch.isnan(lib.double()) & torch.isnan(ref.double())
    if mask is not None:
        both_nan = both_nan[mask.expand_as(both_nan)]
    diff = torch.where(both_nan, torch.zeros_like(diff), diff)
    worst = float(diff.max()) if diff.numel() else 0.0
    bound = tol(dtype)
    assert not math.isnan(worst) and worst <= bound, (
        f"{what}: max abs diff {worst:.3e} > {bound:.0e} (max |ref| {float(ref.abs().max()):.3e})")
    if nonzero:
        assert float(ref.abs().max()) > 0, f"{what}: the reference is all zero (a vacuous comparison)"
    log = os.environ.get("INSTA_DM_PARITY_LOG")  # optional: one line per comparison, for reports
    if log:
        with open(log, "a") as f:
            f.write(f"{str(dtype)[6:]}\t{what}\t{worst:.3e}\t{bound:.0e}\t{float(ref.abs().max()):.3e}\n")
    return worst


def ref_grads(outputs_and_grads, inputs):
    """torch autograd of L = sum_i <g_i, o_i> with respect to `inputs` (None where unused)."""
    outs = [o for o, g in outputs_and_grads if g is not None]
    gs = [g for o, g in outputs_and_grads if g is not None]
    L = sum((o * g).sum() for o, g in zip(outs, gs))
    return torch.autograd.grad(L, inputs, allow_unused=True)
