"""The module itself: import, dtypes, zero-copy strided views, errors, options and presets,
threads and the GIL."""
import pickle
import threading
import time

import numpy as np
import pytest

import insta_dm


def scene(dtype=np.float32, B=2, C=3, H=10, W=14, seed=0):
    rng = np.random.default_rng(seed)
    image = rng.uniform(0, 1, (B, C, H, W)).astype(dtype)
    depth = (2 + rng.uniform(0, 1, (B, 1, H, W))).astype(dtype)
    pose = np.concatenate([rng.normal(0, 0.05, (B, 3)), rng.normal(0, 0.01, (B, 3))], 1).astype(dtype)
    K = np.array([[12.0, 0, 6.5], [0, 12.0, 4.5], [0, 0, 1]], dtype=dtype)
    return image, depth, pose, K


def test_import_and_metadata():
    assert insta_dm.__version__ == "0.1.0"
    assert isinstance(insta_dm.has_openmp(), bool)
    for name in ["pose_vec2mat", "upsample_intrinsics", "inverse_warp", "inverse_warp_backward", "forward_warp",
                 "forward_warp_backward", "background_mask", "round_masks", "instance_reconstruction",
                 "instance_reconstruction_backward", "InstanceWiseSynthesis", "ssim", "ssim_backward",
                 "photometric_error", "reconstruction_loss", "depth_inconsistency", "geometric_consistency_loss",
                 "smoothness_loss", "translation_prior_loss", "height_loss", "set_num_threads", "Options"]:
        assert hasattr(insta_dm, name), name
    import importlib

    idt = importlib.import_module("insta_dm.torch")
    assert idt.InverseWarp is not None and insta_dm.torch is idt


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_outputs_have_the_input_dtype(dtype):
    image, depth, pose, K = scene(dtype)
    for out in insta_dm.inverse_warp(image, depth, pose, K, ref_depth=depth):
        assert out.dtype == dtype and out.flags.c_contiguous
    w, d, v, idx = insta_dm.forward_warp(image, depth, pose, K)
    assert w.dtype == d.dtype == v.dtype == dtype and idx.dtype == np.int32
    assert insta_dm.ssim(image, image).dtype == dtype
    assert insta_dm.pose_vec2mat(pose).dtype == dtype


def test_strided_views_are_read_in_place():
    """Slices, transposes, negative and zero strides give the same results as contiguous copies
    (bit for bit: the same arithmetic), i.e. the strides reach the library as element strides."""
    image, depth, pose, K = scene(np.float64, B=3)
    ref = insta_dm.inverse_warp(image, depth, pose, K, ref_depth=depth)
    # (B, H, W, C) storage viewed as (B, C, H, W)
    hwc = np.ascontiguousarray(image.transpose(0, 2, 3, 1)).transpose(0, 3, 1, 2)
    assert not hwc.flags.c_contiguous
    # a padded buffer, sliced
    big = np.zeros((3, 1, 14, 20))
    big[:, :, 2:12, 3:17] = depth
    sliced = big[:, :, 2:12, 3:17]
    # a reversed batch, flipped back (negative strides)
    rev = np.ascontiguousarray(pose[::-1])[::-1]
    assert rev.strides[0] < 0
    out = insta_dm.inverse_warp(hwc, sliced, rev, K, ref_depth=sliced)
    for a, b in zip(out, ref):
        np.testing.assert_array_equal(a, b)
    # broadcast (stride-0) batch
    one = insta_dm.inverse_warp(image[:1], depth[:1], pose[:1], K)
    bcast = insta_dm.inverse_warp(np.broadcast_to(image[:1], image.shape), np.broadcast_to(depth[:1], depth.shape),
                                  np.broadcast_to(pose[:1], pose.shape), K)
    for a, b in zip(bcast, one):
        np.testing.assert_array_equal(a, np.broadcast_to(b, a.shape))
    # K as (3, 3) (broadcast with a zero batch stride) or (B, 3, 3)
    Kb = np.broadcast_to(K, (3, 3, 3)).copy()
    for a, b in zip(insta_dm.inverse_warp(image, depth, pose, Kb, ref_depth=depth), ref):
        np.testing.assert_array_equal(a, b)
    # read-only arrays are fine
    ro = image.copy()
    ro.setflags(write=False)
    np.testing.assert_array_equal(insta_dm.inverse_warp(ro, depth, pose, K)[0], ref[0])


def test_in_place_rounding_writes_through_a_strided_view():
    m = np.full((2, 4, 3, 5), 0.3)
    insta_dm.round_masks(m[:, 1::2], "ceil", inplace=True)
    assert (m[:, 1::2] == 1).all() and (m[:, ::2] == 0.3).all()
    ro = np.full((1, 1, 2, 2), 0.3)
    ro.setflags(write=False)
    with pytest.raises(ValueError, match="writeable"):
        insta_dm.round_masks(ro, inplace=True)
    assert (insta_dm.round_masks(ro) == 1).all()  # a rounded copy


def test_dtype_errors():
    image, depth, pose, K = scene(np.float32)
    with pytest.raises(ValueError, match=r"inverse_warp: argument 'depth' must have dtype float32 .* got float64"):
        insta_dm.inverse_warp(image, depth.astype(np.float64), pose, K)
    with pytest.raises(ValueError, match="argument 'image' must be a float32 or float64 array"):
        insta_dm.inverse_warp(image.astype(np.int32), depth, pose, K)
    with pytest.raises(ValueError, match="float32 or float64"):
        insta_dm.inverse_warp(image.astype(np.float16), depth, pose, K)
    with pytest.raises(ValueError, match="float32 or float64"):
        insta_dm.inverse_warp(image.astype(">f4"), depth, pose, K)  # non-native byte order
    with pytest.raises(ValueError, match="float32 or float64"):
        insta_dm.ssim(image.astype(np.complex64), image)
    # Python lists and scalars are converted to the call's dtype
    out = insta_dm.inverse_warp(image, depth, pose.tolist(), K.tolist())
    np.testing.assert_array_equal(out[0], insta_dm.inverse_warp(image, depth, pose, K)[0])


def test_stride_and_alignment_errors():
    image, depth, pose, K = scene(np.float32)
    raw = np.zeros(image.nbytes * 2 + 8, dtype=np.uint8)
    odd = np.ndarray(image.shape, dtype=np.float32, buffer=raw, offset=0,
                     strides=(image.strides[0] + 2, image.strides[1], image.strides[2], image.strides[3]))
    with pytest.raises(ValueError, match="stride of .* bytes in dimension 0, not a multiple of its item size 4"):
        insta_dm.inverse_warp(odd, depth, pose, K)
    misaligned = np.ndarray(image.shape, dtype=np.float32, buffer=raw, offset=1)
    with pytest.raises(ValueError, match="not aligned"):
        insta_dm.inverse_warp(misaligned, depth, pose, K)
    with pytest.raises(ValueError, match=r"argument 'image' must have 4 dimensions \(B, C, H, W\), got shape"):
        insta_dm.inverse_warp(image[0], depth, pose, K)
    with pytest.raises(ValueError, match="argument 'depth' is required but was None"):
        insta_dm.inverse_warp(image, None, pose, K)


def test_library_errors_are_value_errors_with_the_library_message():
    image, depth, pose, K = scene(np.float64)
    with pytest.raises(ValueError, match=r"^inverse_warp: argument 'depth' has shape \(2, 1, 9, 14\), expected "
                                         r"\(2, 1, 10, 14\)$"):
        insta_dm.inverse_warp(image, depth[:, :, :9], pose, K)
    with pytest.raises(ValueError, match=r"^inverse_warp: argument 'ref_depth' has shape \(2, 1, 9, 14\), expected "
                                         r"\(2, \*, 10, 14\)$"):
        insta_dm.inverse_warp(image, depth, pose, K, ref_depth=depth[:, :, :9])
    fw = insta_dm.forward_warp(image, depth, pose, K)
    with pytest.raises(ValueError, match=r"^forward_warp_backward: argument 'splat_depth' has shape"):
        insta_dm.forward_warp_backward(image, depth, pose, K, fw[1][:, :, :9], fw[3])
    bad = K.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"^forward_warp: argument 'K\[0\]' must be finite"):
        insta_dm.forward_warp(image, depth, pose, bad)
    with pytest.raises(ValueError, match=r"option 'upsample' \(alpha\) must be in \[1, 8\], got 9"):
        insta_dm.forward_warp(image, depth, pose, K, alpha=9)
    with pytest.raises(ValueError, match="ssim: argument 'x' must be at least 2 x 2 pixels"):
        insta_dm.ssim(image[:, :, :1], image[:, :, :1])
    with pytest.raises(ValueError, match=r"set_num_threads: argument 'n' must be in \[1, \d+\], got 0"):
        insta_dm.set_num_threads(0)
    # The crash: 100000 threads were accepted and the next call died in libgomp.
    for n in (100000, insta_dm.max_num_threads() + 1, 2**70, -2**70):
        with pytest.raises(ValueError, match=r"set_num_threads: argument 'n' must be in \[1, %d\], got %d" % (insta_dm.max_num_threads(), n)):
            insta_dm.set_num_threads(n)
    with pytest.raises(ValueError, match="set_num_threads: argument 'n' must be an integer"):
        insta_dm.set_num_threads(2.5)
    for c in (0.0, -1.0, float("nan")):  # accepted before, and gave NaN maps
        with pytest.raises(ValueError, match="ssim: argument 'constants.c1' must be finite and > 0"):
            insta_dm.ssim(image, image, c1=c)
    with pytest.raises(ValueError, match="upsample_intrinsics: argument 'alpha' must be finite and > 0"):
        insta_dm.upsample_intrinsics(K, -1.0)


def test_option_errors():
    image, depth, pose, K = scene()
    with pytest.raises(TypeError, match=r"inverse_warp\(\) got an unexpected keyword argument 'paddin'"):
        insta_dm.inverse_warp(image, depth, pose, K, paddin="zeros")
    with pytest.raises(ValueError, match=r"option 'padding' must be one of \"zeros\", \"border\", got \"edge\""):
        insta_dm.inverse_warp(image, depth, pose, K, padding="edge")
    with pytest.raises(ValueError, match="option 'preset' must be one of"):
        insta_dm.inverse_warp(image, depth, pose, K, preset="papers")
    with pytest.raises(ValueError, match="option 'alpha' must be an integer"):
        insta_dm.forward_warp(image, depth, pose, K, alpha=2.5)
    with pytest.raises(ValueError, match="option 'min_depth' must be a number"):
        insta_dm.inverse_warp(image, depth, pose, K, min_depth="small")
    with pytest.raises(ValueError, match="inverse_warp: argument 'min_depth' must be finite and > 0"):
        insta_dm.inverse_warp(image, depth, pose, K, min_depth=-1.0)


def test_options_and_presets():
    paper, ref = insta_dm.options(), insta_dm.options(preset="reference")
    assert paper == insta_dm.Options().to_dict() == insta_dm.Options.paper().to_dict()
    assert ref == insta_dm.Options.reference().to_dict()
    # docs/conventions.md, "Paper vs released code"
    assert (paper["upsample"], ref["upsample"]) == (2, 3)
    assert (paper["intrinsics"], ref["intrinsics"]) == ("exact", "reference")
    assert (paper["splat_rounding"], ref["splat_rounding"]) == ("nearest", "truncate")
    assert (paper["forward_image"], ref["forward_image"]) == ("splat", "inverse_resample")
    assert (paper["detach_forward_warp"], ref["detach_forward_warp"]) == (False, True)
    assert (paper["mask_rounding"], ref["mask_rounding"]) == ("ceil", "round")
    assert (paper["object_motion"], ref["object_motion"]) == ("full", "translation_only")
    assert (paper["photometric"], ref["photometric"]) == ("paper", "reference")
    assert (paper["smoothness"], ref["smoothness"]) == ("paper", "reference")
    assert (paper["reconstruction_support"], ref["reconstruction_support"]) == ("window", "pixel")
    assert (paper["geometric_support"], ref["geometric_support"]) == ("all", "all")  # an extension, not a difference
    assert (paper["background_validity"], ref["background_validity"]) == ("in_view", "in_view")
    assert (paper["pixel_height"], ref["pixel_height"]) == ("rows_spanned", "max_minus_min")
    assert ref["weights"] == {"reconstruction": 2.0, "geometric": 1.0, "smoothness": 0.1, "translation": 0.0,
                              "height": 0.02}
    # overrides, aliases, None ignored
    o = insta_dm.options(preset="reference", alpha=2, detach=False, padding=None, weights={"height": 0.5})
    assert o["upsample"] == 2 and o["detach_forward_warp"] is False and o["padding"] == "zeros"
    assert o["weights"]["height"] == 0.5 and o["weights"]["reconstruction"] == 2.0
    opts = insta_dm.Options("reference", upsample=2)
    assert opts.to_dict()["upsample"] == 2 and opts.replace(upsample=4).to_dict()["upsample"] == 4
    assert pickle.loads(pickle.dumps(opts)) == opts
    assert "insta_dm.Options(" in repr(opts)
    # an Options object and keyword overrides in a call
    image, depth, pose, K = scene(np.float64)
    a = insta_dm.forward_warp(image, depth, pose, K, options=opts)
    b = insta_dm.forward_warp(image, depth, pose, K, preset="reference", alpha=2)
    c = insta_dm.forward_warp(image, depth, pose, K, options=insta_dm.Options("reference"), upsample=2)
    for x, y, z in zip(a, b, c):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    # presets matter
    p = insta_dm.forward_warp(image, depth, pose, K)
    assert not np.array_equal(p[0], b[0])


def test_threads_and_thread_safety():
    n0 = insta_dm.get_num_threads()
    try:
        insta_dm.set_num_threads(1)
        assert insta_dm.get_num_threads() == 1 or not insta_dm.has_openmp()
        image, depth, pose, K = scene(np.float64, B=4, H=40, W=60)
        serial = insta_dm.forward_warp(image, depth, pose, K)
        insta_dm.set_num_threads(2)
        for a, b in zip(insta_dm.forward_warp(image, depth, pose, K), serial):
            np.testing.assert_array_equal(a, b)  # bitwise independent of the thread count
        results = [None] * 4

        def work(i):
            results[i] = insta_dm.forward_warp(image, depth, pose, K)

        threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        for r in results:
            for a, b in zip(r, serial):
                np.testing.assert_array_equal(a, b)
    finally:
        insta_dm.set_num_threads(n0)


def test_the_gil_is_released_during_library_calls():
    """While a long library call runs in one thread, another Python thread keeps running: its longest
    pause stays well below the duration of the call (with the GIL held it would be the whole call)."""
    image, depth, pose, K = scene(np.float64, B=4, C=3, H=256, W=416)
    n0 = insta_dm.get_num_threads()
    insta_dm.set_num_threads(1)
    try:
        insta_dm.forward_warp(image, depth, pose, K, alpha=3)  # warm-up
        done = threading.Event()
        call = []

        def work():
            t0 = time.perf_counter()
            insta_dm.forward_warp(image, depth, pose, K, alpha=3)
            call.append(time.perf_counter() - t0)
            done.set()

        th = threading.Thread(target=work)
        last, worst = time.perf_counter(), 0.0
        th.start()
        while not done.is_set():
            now = time.perf_counter()
            worst, last = max(worst, now - last), now
        th.join()
    finally:
        insta_dm.set_num_threads(n0)
    assert call[0] > 0.02, "the call is too short to tell"
    assert worst < 0.8 * call[0], f"main thread paused {worst * 1e3:.1f} ms during a {call[0] * 1e3:.1f} ms call"


def test_pair_engines_check_their_call_order():
    obj = insta_dm.Objective(preset="reference", upsample=2)
    assert obj.options.to_dict()["upsample"] == 2
    z = np.zeros((1, 2, 6), np.float32)
    with pytest.raises(ValueError, match=r"Objective.evaluate: call warp\(\) first"):
        obj.evaluate(z, z, 0.02)
    with pytest.raises(ValueError, match=r"call warp\(\) and evaluate\(\) first"):
        obj.backward()
    syn = insta_dm.InstanceWiseSynthesis()
    with pytest.raises(ValueError, match=r"call warp\(\) first"):
        syn.direction(0)
    image, depth, pose, K = scene(np.float32, B=1)
    masks = np.zeros((1, 2) + image.shape[2:], np.float32)
    masks[:, 0, 2:5, 3:7] = 1
    syn.warp(image, image, depth, depth, masks, masks, pose, pose, K)
    assert set(syn.direction(1)) >= {"warped_image", "warped_depth", "warped_masks", "background"}
    with pytest.raises(ValueError, match=r"call warp\(\) and reconstruct\(\) first"):
        syn.backward()
    with pytest.raises(ValueError, match="object_pose_0"):
        syn.reconstruct(z.astype(np.float64), z)
    with pytest.raises(ValueError, match=r"InstanceWiseSynthesis.warp: argument 'depth_2' must have dtype float32"):
        syn.warp(image, image, depth, depth.astype(np.float64), masks, masks, pose, pose, K)
    with pytest.raises(ValueError, match=r"call warp\(\) first"):  # a failed warp leaves nothing to use
        syn.reconstruct(z, z)
