"""The small geometry with an empty batch (B = 0, issue 18): the result keeps the shape of one
element, (0, 3, 4) for pose_vec2mat and so on, as for any other B (it was (0, 0, 0))."""
import numpy as np
import pytest

import insta_dm

# name, call, what one input element is, the shape of one output element
CASES = [
    ("pose_vec2mat", lambda x: insta_dm.pose_vec2mat(x), "pose", (3, 4)),
    ("pose_mat2vec", lambda x: insta_dm.pose_mat2vec(x), "Rt", (6,)),
    ("euler2mat", lambda x: insta_dm.euler2mat(x), "euler", (3, 3)),
    ("mat2euler", lambda x: insta_dm.mat2euler(x), "R", (3,)),
    ("pose_inverse", lambda x: insta_dm.pose_inverse(x), "pose", (6,)),
    ("pose_compose", lambda x: insta_dm.pose_compose(x, 0.5 * x), "pose", (6,)),
    ("upsample_intrinsics", lambda x: insta_dm.upsample_intrinsics(x, 2), "K", (3, 3)),
    ("scale_intrinsics", lambda x: insta_dm.scale_intrinsics(x, 0.5, 0.25), "K", (3, 3)),
]
IN_SHAPE = {"pose": (6,), "Rt": (3, 4), "euler": (3,), "R": (3, 3), "K": (3, 3)}


def element(kind, rng):
    """A valid input element (float64)."""
    if kind == "pose":
        return np.concatenate([rng.normal(0, 1, 3), rng.normal(0, 0.2, 3)])
    if kind == "euler":
        return rng.normal(0, 0.2, 3)
    if kind == "Rt":
        return insta_dm.pose_vec2mat(element("pose", rng))
    if kind == "R":
        return insta_dm.euler2mat(element("euler", rng))
    return np.array([[20.0, 0, 7.5], [0, 18.0, 5.5], [0, 0, 1]]) * np.array([[1 + rng.uniform()], [1], [1]])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("name, fn, kind, out_shape", CASES, ids=[c[0] for c in CASES])
def test_empty_batch_keeps_the_element_shape(name, fn, kind, out_shape, dtype):
    out = fn(np.zeros((0,) + IN_SHAPE[kind], dtype))
    assert out.shape == (0,) + out_shape, name
    assert out.dtype == dtype


@pytest.mark.parametrize("name, fn, kind, out_shape", CASES, ids=[c[0] for c in CASES])
def test_empty_batch_is_a_batch_like_any_other(name, fn, kind, out_shape):
    # B = 0, 1, 3 give (B,) + the unbatched result's shape, and each batch element is the unbatched result.
    rng = np.random.default_rng(0)
    xs = np.stack([element(kind, rng) for _ in range(3)])
    single = [fn(x) for x in xs]
    assert single[0].shape == out_shape
    for B in (0, 1, 3):
        out = fn(xs[:B])
        assert out.shape == (B,) + out_shape, (name, B)
        for b in range(B):
            np.testing.assert_allclose(out[b], single[b], rtol=1e-12, atol=1e-12)


def test_empty_batch_still_checks_the_element_shape():
    with pytest.raises(ValueError, match=r"argument 'pose' must have shape \(6,\) or \(B, 6\), got \(0, 5\)"):
        insta_dm.pose_vec2mat(np.zeros((0, 5)))
    with pytest.raises(ValueError, match=r"argument 'K' must have shape \(3, 3\) or \(B, 3, 3\), got \(0, 3, 4\)"):
        insta_dm.upsample_intrinsics(np.zeros((0, 3, 4)), 2)
    with pytest.raises(ValueError, match="must have the same shape"):
        insta_dm.pose_compose(np.zeros((0, 6)), np.zeros((1, 6)))


def test_instance_reconstruction_without_instances_from_torch():
    """N = 0 instances from torch tensors: torch's .numpy() gives an empty mask array zero strides,
    which instance_reconstruction refused as a layout mismatch with warped_image (issue 17's
    benchmark); the result is the background term alone, as the PyTorch implementation's."""
    torch = pytest.importorskip("torch")
    import insta_dm.torch as idt
    import reference_impl as R

    rng = np.random.default_rng(3)
    B, C, H, W = 2, 3, 6, 9
    t = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731
    K = t(np.broadcast_to([[8.0, 0, 4], [0, 7.0, 2.5], [0, 0, 1]], (B, 3, 3)).copy())
    args = [t(rng.uniform(0, 1, (B, C, H, W))), t(rng.uniform(2, 3, (B, 1, H, W))), t(rng.uniform(2, 3, (B, 1, H, W))),
            t(np.ones((B, 1, H, W))), t(rng.normal(0, 0.01, (B, 6))), t(rng.uniform(0, 1, (B, C, H, W))),
            t(rng.uniform(2, 3, (B, 1, H, W))), torch.zeros(B, 0, H, W, dtype=torch.float64),
            torch.zeros(B, 0, 6, dtype=torch.float64), K]
    opt = insta_dm.Options("paper")
    got = idt.InstanceReconstruction.apply(*args, opt)
    want = R.instance_reconstruction(*args, opt.to_dict())
    assert got[4].shape == (B, 0, H, W)
    for g, w in zip(got[:4], want[:4]):
        assert torch.allclose(g, w, rtol=1e-10, atol=1e-12)
