"""insta_dm.tracking: the auto-annotation (paper §4.2), COCO RLE and the MOTS measures through the
bindings, against independent numpy computations and hand-derived values."""
import numpy as np
import pytest

from insta_dm import tracking


def np_rle_counts(mask):
    """Run lengths of the column-major pixels, background first (pycocotools' convention)."""
    flat = np.asarray(mask, dtype=np.uint8).flatten(order="F")
    counts, current, run = [], 0, 0
    for v in flat:
        if v != current:
            counts.append(run)
            run, current = 0, v
        run += 1
    counts.append(run)
    return counts


def boxes(h, w, bs):
    m = np.zeros((len(bs), h, w), np.float32)
    for k, (x0, y0, x1, y1) in enumerate(bs):
        m[k, y0:y1, x0:x1] = 1
    return m


def test_rle_known_strings_and_round_trip():
    assert tracking.rle_encode(np.zeros((2, 2))) == "4"
    assert tracking.rle_encode(np.ones((2, 2))) == "04"
    m = np.zeros((3, 3))
    m[1, 1] = 1
    assert tracking.rle_encode(m) == "414"
    assert tracking.rle_counts("123OO", 3, 3) == [1, 2, 3, 1, 2]  # deltas from the fourth count
    rng = np.random.default_rng(0)
    for _ in range(20):
        h, w = rng.integers(1, 12, size=2)
        mask = (rng.random((h, w)) < 0.3).astype(np.uint8)
        s = tracking.rle_encode(mask)
        assert tracking.rle_counts(s, h, w) == np_rle_counts(mask)
        np.testing.assert_array_equal(tracking.rle_decode(s, h, w), mask)
    with pytest.raises(ValueError, match="height \\* width"):
        tracking.rle_decode("414", 3, 4)


def test_flow_consistency_matches_numpy():
    rng = np.random.default_rng(1)
    h, w = 6, 9
    f = rng.normal(0, 1.5, (2, h, w)).astype(np.float32)
    b = rng.normal(0, 1.5, (2, h, w)).astype(np.float32)
    got = tracking.flow_consistency(f, b)
    ys, xs = np.mgrid[0:h, 0:w]
    qx, qy = xs + f[0], ys + f[1]
    inside = (qx >= 0) & (qx <= w - 1) & (qy >= 0) & (qy <= h - 1)
    x0 = np.clip(np.floor(qx), 0, w - 2).astype(int)
    y0 = np.clip(np.floor(qy), 0, h - 2).astype(int)
    ax, ay = qx - x0, qy - y0
    bw = np.stack([(1 - ay) * ((1 - ax) * b[c, y0, x0] + ax * b[c, y0, x0 + 1]) +
                   ay * ((1 - ax) * b[c, y0 + 1, x0] + ax * b[c, y0 + 1, x0 + 1]) for c in range(2)])
    lhs = ((f + bw) ** 2).sum(0)
    rhs = 0.01 * ((f ** 2).sum(0) + (bw ** 2).sum(0)) + 0.5
    want = (inside & (lhs < rhs)).astype(np.float32)
    np.testing.assert_array_equal(got, want)
    assert 0 < want.sum() < h * w  # both outcomes present


def test_iou_and_matching():
    a = boxes(6, 8, [(0, 0, 2, 2), (4, 2, 8, 6)])
    b = boxes(6, 8, [(1, 0, 3, 2)])
    np.testing.assert_allclose(tracking.mask_iou(a, b), [[2 / 6], [0]])
    iou = np.array([[0.6, 0.5], [0.5, 0.0]])
    assert tracking.match_iou(iou, 0.3, "greedy") == [0, -1]
    assert tracking.match_iou(iou, 0.3, "hungarian") == [1, 0]
    flow = np.zeros((2, 6, 8), np.float32)
    flow[0] = 2
    c = tracking.carried_iou(boxes(6, 8, [(1, 1, 3, 3)]), boxes(6, 8, [(3, 1, 5, 3)]), flow, np.ones((6, 8), np.float32))
    assert c[0, 0] == 1.0
    with pytest.raises(ValueError):
        tracking.match_iou(iou, 1.5)


def test_tracker_ids():
    still = np.zeros((2, 8, 12), np.float32)
    tr = tracking.Tracker(min_mask_pixels=1)
    assert tr.add_frame(boxes(8, 12, [(0, 0, 3, 3), (8, 0, 11, 3)])) == [1, 2]
    assert tr.add_frame(boxes(8, 12, [(8, 0, 11, 3)]), still, still) == [2]
    assert tr.add_frame(boxes(8, 12, [(0, 0, 3, 3), (8, 0, 11, 3)]), still, still) == [3, 2]  # 1 ended: new id
    assert [t["id"] for t in tr.tracks] == [1, 2, 3]
    assert tr.tracks[1]["last_frame"] == 2 and tr.num_frames == 3
    with pytest.raises(ValueError):
        tr.add_frame(boxes(8, 12, []))  # flows missing


def test_mots_metrics_by_hand():
    m = boxes(4, 4, [(0, 0, 2, 2)])
    gt = [(m, [1001], [1])] * 3
    hyp = [(m, [5], [1]), (m, [5], [1]), (m, [6], [1])]  # one ID switch
    r = tracking.evaluate_mots(gt, hyp)
    assert r[1]["IDS"] == 1 and r[1]["TP"] == 3 and r[1]["FP"] == 0 and r[1]["FN"] == 0
    assert r[1]["MOTSA"] == pytest.approx(2 / 3)
    assert r[1]["sMOTSA"] == pytest.approx(2 / 3)
    assert r[1]["sMOTSA_ids0"] == pytest.approx(1.0)
    assert r["all"]["MOTSP"] == pytest.approx(1.0)
    # A miss and a partial mask (IoU 3/4): sMOTSA (0.75 - 0 - 0) / 2.
    g2 = [(boxes(6, 6, [(0, 0, 2, 2), (3, 0, 5, 2)]), [1001, 1002], [1, 1])]
    h = boxes(6, 6, [(0, 0, 2, 2)])
    h[0, 1, 1] = 0
    r2 = tracking.evaluate_mots(g2, [(h, [3], [1])])
    assert r2[1]["FN"] == 1 and r2[1]["sMOTSA"] == pytest.approx(0.375) and r2[1]["MOTSP"] == pytest.approx(0.75)
