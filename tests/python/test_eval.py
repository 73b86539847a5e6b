"""insta_dm.evaluation: the library's depth metrics and odometry from numpy, against values worked
out by hand and against numpy re-computations of the protocols' formulas."""
import numpy as np
import pytest

import insta_dm

ev = insta_dm.evaluation


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def curve(n):
    """A bent, non-planar camera path (camera-to-world, (n, 3, 4))."""
    T = np.zeros((n, 3, 4))
    for i in range(n):
        T[i, :, :3] = rot_y(0.1 * i)
        T[i, :, 3] = [2 * np.sin(0.37 * i), 0.3 * np.cos(0.6 * i), 1.1 * i]
    return T


def test_depth_metrics_by_hand_and_options():
    gt = np.array([[2.0, 4.0, 8.0, 100.0, 0.0]])
    pred = np.array([[1.0, 1.0, 4.0, 7.0, 3.0]])  # median scale 4 -> 4, 4, 16 on the valid pixels
    obj = np.array([[1, 0, 0, 0, 1]], dtype=np.float64)
    r = ev.evaluate_depth([pred], [gt], masks={"object": [obj]}, crop="none")
    assert r["options"] == {"min_depth": 1e-3, "max_depth": 80.0, "scaling": "median", "scale": 1.0, "crop": "none",
                            "averaging": "per_image", "clamp": True}
    assert r["all"]["abs_rel"] == pytest.approx(2 / 3)
    assert r["all"]["rmse"] == pytest.approx(np.sqrt(68 / 3))
    assert r["subsets"]["object"]["abs_rel"] == pytest.approx(1.0)
    assert list(r["scales"]) == [4.0]
    # The numpy form of eval_depth.py on the same pixels.
    valid = (gt > 1e-3) & (gt < 80)
    g, p = gt[valid], pred[valid] * np.median(gt[valid]) / np.median(pred[valid])
    assert r["all"]["sq_rel"] == pytest.approx(np.mean((p - g) ** 2 / g))
    assert r["all"]["rmse_log"] == pytest.approx(np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2)))
    assert r["all"]["log_ratio"] == pytest.approx(np.median(np.log(p / g)))
    # Defaults: the Garg crop; float32 and an (N, H, W) stack work too.
    rng = np.random.default_rng(0)
    G = rng.uniform(1, 50, size=(3, 20, 30)).astype(np.float32)
    P = G * rng.uniform(0.8, 1.2, size=G.shape).astype(np.float32)
    d = ev.evaluate_depth(P, G)
    assert d["options"]["crop"] == "garg"
    assert d["images"] == 3
    assert d["all"]["pixels"] == 3 * (int(0.99189189 * 20) - int(0.40810811 * 20)) * (int(0.96405229 * 30) - int(0.03594771 * 30))
    pooled = ev.evaluate_depth(P, G, averaging="pooled", scaling="none")
    assert pooled["options"]["averaging"] == "pooled"


def test_depth_batch_first_median_is_the_released_codes():
    gt = np.array([[10.0, 20.0, 30.0], [10.0, 20.0, 30.0]])[:, None, :]
    pred = np.concatenate([gt[:1] / 2, gt[1:] / 4])
    assert ev.evaluate_depth(pred, gt, crop="none")["all"]["abs_rel"] == pytest.approx(0, abs=1e-15)
    r = ev.evaluate_depth(pred, gt, crop="none", scaling="batch_first_median", batch_size=2)
    assert list(r["scales"]) == [2.0, 2.0]
    assert r["all"]["abs_rel"] == pytest.approx(0.25)


def test_depth_bad_input():
    g = np.ones((1, 4, 4)) * 5
    with pytest.raises(ValueError, match="'pred'"):
        ev.evaluate_depth(np.ones((1, 4, 3)), g, crop="none")
    with pytest.raises(ValueError, match="finite"):
        ev.evaluate_depth(np.full((1, 4, 4), np.nan), g, crop="none")
    with pytest.raises(ValueError, match="'crop_x'|expected none, garg or eigen"):
        ev.evaluate_depth(g, g, crop="crop_x")
    with pytest.raises(ValueError, match="as many images"):
        ev.evaluate_depth([g[0]], [g[0], g[0]])
    with pytest.raises(ValueError, match="'masks'"):
        ev.evaluate_depth(g, g, masks={"m": [np.ones((3, 3))]})


def test_trajectory_files_and_relative_poses(tmp_path):
    T = curve(8)
    path = str(tmp_path / "poses.txt")
    ev.write_trajectory(path, T)
    np.testing.assert_array_equal(ev.read_trajectory(path), T)
    xi = ev.relative_pose_vectors(T)
    assert xi.shape == (7, 6)
    back = ev.trajectory_from_relative(xi, first=T[0])
    np.testing.assert_allclose(back, T, atol=1e-12)
    # P_{0->1} maps camera 0 into camera 1: X_1 = T_1^{-1} T_0 X_0.
    X0 = np.array([0.3, -0.2, 4.0])
    Xw = T[0, :, :3] @ X0 + T[0, :, 3]
    X1 = T[1, :, :3].T @ (Xw - T[1, :, 3])
    R01 = insta_dm.euler2mat(xi[0, 3:])
    np.testing.assert_allclose(R01 @ X0 + xi[0, :3], X1, atol=1e-12)
    (tmp_path / "bad.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(RuntimeError, match="bad.txt.*line 2"):
        ev.read_trajectory(str(tmp_path / "bad.txt"))
    (tmp_path / "nan.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 nan\n")
    with pytest.raises(RuntimeError, match="line 1.*non-finite"):
        ev.read_trajectory(str(tmp_path / "nan.txt"))
    with pytest.raises(ValueError, match=r"\(N, 3, 4\)"):
        ev.relative_pose_vectors(np.zeros((3, 4)))


def test_umeyama_and_ate_against_numpy():
    T = curve(10)
    R0, t0, s0 = rot_y(0.7) @ insta_dm.euler2mat(np.array([0.2, 0.0, -0.4])), np.array([3.0, -1.0, 2.0]), 0.3
    # pred = S0^{-1}(gt): the alignment recovers S0.
    P = T.copy()
    P[:, :, :3] = np.einsum("ij,njk->nik", R0.T, T[:, :, :3])
    P[:, :, 3] = (T[:, :, 3] - t0) @ R0 / s0
    S = ev.umeyama(P[:, :, 3], T[:, :, 3])
    np.testing.assert_allclose(S["R"], R0, atol=1e-12)
    np.testing.assert_allclose(S["t"], t0, atol=1e-12)
    assert S["s"] == pytest.approx(s0)
    a = ev.absolute_trajectory_error(T, P)
    assert a["alignment"] == "sim3" and a["rmse"] < 1e-12
    # With noise: the errors are those of the returned transform, and no other similarity does better.
    rng = np.random.default_rng(1)
    Pn = P.copy()
    Pn[:, :, 3] += rng.normal(scale=0.05, size=(10, 3))
    b = ev.absolute_trajectory_error(T, Pn)
    tr = b["transform"]
    e = np.linalg.norm(T[:, :, 3] - (tr["s"] * Pn[:, :, 3] @ tr["R"].T + tr["t"]), axis=1)
    np.testing.assert_allclose(b["errors"], e, atol=1e-12)
    assert b["rmse"] == pytest.approx(np.sqrt(np.mean(e ** 2)))
    assert b["std"] == pytest.approx(np.std(e))
    for k in range(3):  # perturbing the optimum raises the sum of squares
        d = np.zeros(3)
        d[k] = 1e-3
        e2 = np.linalg.norm(T[:, :, 3] - (tr["s"] * Pn[:, :, 3] @ tr["R"].T + tr["t"] + d), axis=1)
        assert np.sum(e2 ** 2) > np.sum(e ** 2)
    with pytest.raises(ValueError, match="collinear"):
        line = np.zeros((4, 3))
        line[:, 2] = np.arange(4)
        ev.umeyama(line, line)
    with pytest.raises(ValueError, match="at least 3 points"):
        ev.umeyama(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="as many poses"):
        ev.absolute_trajectory_error(T, P[:5])


def sfmlearner_compute_ate(gt_xyz, pred_xyz):
    """SfMLearner's kitti_eval/pose_evaluation_utils.py compute_ate, on first-frame-relative centres."""
    offset = gt_xyz[0] - pred_xyz[0]
    pred_xyz = pred_xyz + offset[None, :]
    scale = np.sum(gt_xyz * pred_xyz) / np.sum(pred_xyz ** 2)
    alignment_error = pred_xyz * scale - gt_xyz
    return np.sqrt(np.sum(alignment_error ** 2)) / len(gt_xyz)


def relative_to_first(T):
    R0, t0 = T[0, :, :3], T[0, :, 3]
    return (T[:, :, 3] - t0) @ R0  # R0^T (t_k - t0)


@pytest.mark.parametrize("n", [3, 5])
def test_snippet_ate_matches_sfmlearners_formula(n):
    T = curve(14)
    rng = np.random.default_rng(n)
    xi = ev.relative_pose_vectors(T)
    xi_noisy = xi * (1 + rng.normal(scale=0.1, size=xi.shape)) * 0.01  # network units, noisy
    P = ev.trajectory_from_relative(xi_noisy)
    r = ev.snippet_ate(T, P, length=n)
    assert r["length"] == n and r["norm"] == "sfmlearner" and r["snippets"] == 14 - n + 1
    expected = [sfmlearner_compute_ate(relative_to_first(T[i:i + n]), relative_to_first(P[i:i + n]))
                for i in range(14 - n + 1)]
    np.testing.assert_allclose(r["errors"], expected, rtol=1e-10)
    assert r["mean"] == pytest.approx(np.mean(expected))
    assert r["std"] == pytest.approx(np.std(expected))
    with pytest.raises(ValueError, match="'length'"):
        ev.snippet_ate(T, P, length=1)
    with pytest.raises(ValueError, match="'norm'"):
        ev.snippet_ate(T, P, norm="l2")


def test_rpe_and_segments():
    step = np.zeros((3, 4))
    step[:, :3] = rot_y(0.01)
    step[:, 3] = [0, 0, 1.1]
    G = np.zeros((30, 3, 4))
    G[:, :, :3] = np.eye(3)
    G[:, 2, 3] = np.arange(30)
    xi = np.tile(ev.relative_pose_vectors(np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]), step])), (29, 1))
    P = ev.trajectory_from_relative(xi)
    r = ev.relative_pose_error(G, P, alignment="none")
    assert r["translation"]["count"] == 29
    assert r["translation"]["mean"] == pytest.approx(0.1)
    assert r["rotation_deg"]["mean"] == pytest.approx(np.degrees(0.01))
    s = ev.segment_errors(G, P, lengths=[10.0], alignment="none")
    assert s["segments"] == 2 and s["per_length"][0]["segments"] == 2
    assert s["r_err_deg_per_100m"] == pytest.approx(np.degrees(0.11) / 10 * 100)
