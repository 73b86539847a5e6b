// insta_dm/eval/odometry.hpp: pose files, relative poses, Umeyama, ATE (full and snippet), RPE,
// against known answers; the whole path on a synthetic scene's exact trajectory; bad input.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <catch2/catch.hpp>

#include <insta_dm/eval/odometry.hpp>
#include <insta_dm/synthetic/scene.hpp>

using namespace insta_dm;
using namespace insta_dm::eval;

namespace {

Pose pose(double tx, double ty, double tz, double rx = 0, double ry = 0, double rz = 0) {
  PoseVector xi;
  xi << tx, ty, tz, rx, ry, rz;
  return Pose::from_pose_vector(xi);
}

/// Camera centres at `z` along the optical axis, no rotation.
Trajectory line_z(const std::vector<double>& z) {
  Trajectory T;
  for (double v : z) T.push_back(pose(0, 0, v));
  return T;
}

/// A deterministic, non-degenerate trajectory of n poses (a curve with rotations).
Trajectory curve(int n) {
  Trajectory T;
  for (int i = 0; i < n; ++i) {
    const double s = 0.37 * i;
    T.push_back(pose(2 * std::sin(s), 0.3 * std::cos(1.7 * s), 1.1 * i, 0.05 * std::sin(s), 0.2 * s, -0.03 * i));
  }
  return T;
}

std::string scratch(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() / "insta_dm_test_eval_odometry";
  std::filesystem::create_directories(dir);
  return (dir / name).string();
}

void write_file(const std::string& path, const std::string& text) { std::ofstream(path) << text; }

const char* kIdentityRow = "1 0 0 0 0 1 0 0 0 0 1 0\n";

}  // namespace

TEST_CASE("eval odometry: KITTI pose files round-trip; errors name the file and the line", "[eval]") {
  const Trajectory T = curve(6);
  const std::string p = scratch("round_trip.txt");
  write_trajectory(p, T);
  const Trajectory R = read_trajectory(p);
  REQUIRE(R.size() == T.size());
  for (std::size_t i = 0; i < T.size(); ++i) CHECK(R[i].matrix() == T[i].matrix());  // %.17g round-trips

  const std::string bad = scratch("bad.txt");
  write_file(bad, std::string(kIdentityRow) + "\n# a comment\n1 0 0 0 0 1 0 0 0 0 1\n");
  CHECK_THROWS_WITH(read_trajectory(bad), Catch::Contains(bad) && Catch::Contains("line 4") && Catch::Contains("11 numbers"));
  write_file(bad, std::string(kIdentityRow) + "\n" + "1 0 0 0 0 1 0 0 0 0 1 nan\n");
  CHECK_THROWS_WITH(read_trajectory(bad), Catch::Contains(bad) && Catch::Contains("line 3") && Catch::Contains("non-finite"));
  write_file(bad, std::string(kIdentityRow) + "1 0 0 0 0 1 0 0 0 0 1 inf\n");
  CHECK_THROWS_WITH(read_trajectory(bad), Catch::Contains("line 2") && Catch::Contains("non-finite"));
  write_file(bad, std::string(kIdentityRow) + "2 0 0 0 0 1 0 0 0 0 1 0\n");
  CHECK_THROWS_WITH(read_trajectory(bad), Catch::Contains("line 2") && Catch::Contains("not a pose"));
  // Just inside and just outside kRotationTolerance: R = diag(1 + 4e-4, 1, 1) (R^T R - I = 8e-4),
  // diag(1 + 6e-4, 1, 1) (1.2e-3).
  write_file(bad, "1.0004 0 0 0 0 1 0 0 0 0 1 0\n");
  CHECK(read_trajectory(bad).size() == 1);
  write_file(bad, "1.0006 0 0 0 0 1 0 0 0 0 1 0\n");
  CHECK_THROWS_WITH(read_trajectory(bad), Catch::Contains("line 1") && Catch::Contains("not a pose"));
  write_file(bad, "-1 0 0 0 0 1 0 0 0 0 1 0\n");  // a reflection
  CHECK_THROWS_WITH(read_trajectory(bad), Catch::Contains("line 1") && Catch::Contains("determinant"));
  write_file(bad, "1 0 0 0 0 1 0 0 0 0 1 x\n");
  CHECK_THROWS_WITH(read_trajectory(bad), Catch::Contains("line 1") && Catch::Contains("non-number"));
  write_file(bad, "\n# nothing\n");
  CHECK_THROWS_WITH(read_trajectory(bad), Catch::Contains("no pose"));
  CHECK_THROWS_WITH(read_trajectory(scratch("missing.txt")), Catch::Contains("missing.txt"));
  Trajectory nonfinite = T;
  nonfinite[2].t(0) = std::nan("");
  CHECK_THROWS_WITH(write_trajectory(p, nonfinite), Catch::Contains("index 2"));
}

TEST_CASE("eval odometry: pose vector files round-trip; errors name the file and the line", "[eval]") {
  const std::vector<PoseVector> xi = relative_pose_vectors(curve(5));
  const std::string p = scratch("vectors.txt");
  write_pose_vectors(p, xi);
  const std::vector<PoseVector> back = read_pose_vectors(p);
  REQUIRE(back.size() == xi.size());
  for (std::size_t i = 0; i < xi.size(); ++i) CHECK(back[i] == xi[i]);
  write_file(p, "0 0 1 0 0 0\n\n0 0 1 0 0\n");
  CHECK_THROWS_WITH(read_pose_vectors(p), Catch::Contains(p) && Catch::Contains("line 3") && Catch::Contains("expected 6"));
  write_file(p, "0 0 1 0 0 nan\n");
  CHECK_THROWS_WITH(read_pose_vectors(p), Catch::Contains("line 1") && Catch::Contains("non-finite"));
  write_file(p, "# empty\n");
  CHECK_THROWS_WITH(read_pose_vectors(p), Catch::Contains("no pose vector"));
}

TEST_CASE("eval odometry: relative pose vectors P_{i->i+1} and back", "[eval]") {
  // Camera 1 is 1 m ahead of camera 0 (camera-to-world t = (0, 0, 1)): a point 5 m ahead of
  // camera 0 is 4 m ahead of camera 1, so P_{0->1} = [0, 0, -1, 0, 0, 0].
  const std::vector<PoseVector> xi = relative_pose_vectors(line_z({0, 1}));
  REQUIRE(xi.size() == 1);
  PoseVector expected;
  expected << 0, 0, -1, 0, 0, 0;
  CHECK((xi[0] - expected).norm() == Approx(0.0).margin(1e-15));
  CHECK(transform_point<double>(xi[0], Vector3d(0, 0, 5)).isApprox(Vector3d(0, 0, 4)));
  // Round trip on a curve with rotations.
  const Trajectory T = curve(7);
  const Trajectory back = trajectory_from_relative(relative_pose_vectors(T), T.front());
  REQUIRE(back.size() == T.size());
  for (std::size_t i = 0; i < T.size(); ++i) CHECK((back[i].matrix() - T[i].matrix()).cwiseAbs().maxCoeff() < 1e-12);
  // Each vector maps camera i into camera i + 1: X_{i+1} = T_{i+1}^{-1} T_i X_i.
  const std::vector<PoseVector> r = relative_pose_vectors(T);
  const Vector3d X(0.3, -0.2, 4.0);
  CHECK(transform_point<double>(r[3], X).isApprox(T[4].inverse() * (T[3] * X), 1e-12));
  std::vector<PoseVector> bad = r;
  bad[1](4) = std::nan("");
  CHECK_THROWS_WITH(trajectory_from_relative(bad), Catch::Contains("'xi'") && Catch::Contains("index 1"));
  CHECK(trajectory_from_relative({}).size() == 1);
}

TEST_CASE("eval odometry: Umeyama recovers a known Sim(3) exactly", "[eval]") {
  const Trajectory G = curve(9);
  Similarity S0;
  S0.R = euler2mat<double>(Vector3d(0.3, -1.1, 0.7));
  S0.t = Vector3d(4, -2, 9);
  S0.s = 2.5;
  // The prediction is the ground truth moved by S0^{-1}: the alignment must be S0.
  Similarity inv;
  inv.R = S0.R.transpose();
  inv.s = 1.0 / S0.s;
  inv.t = -inv.s * (inv.R * S0.t);
  Trajectory P;
  for (const Pose& g : G) P.push_back(inv.apply(g));
  const Similarity S = umeyama(positions(P), positions(G), true);
  CHECK((S.R - S0.R).cwiseAbs().maxCoeff() < 1e-12);
  CHECK((S.t - S0.t).cwiseAbs().maxCoeff() < 1e-12);
  CHECK(S.s == Approx(S0.s).epsilon(1e-13));
  const AteResult a = absolute_trajectory_error(G, P);
  CHECK(a.options.alignment == Alignment::sim3);
  CHECK(a.stats.rmse < 1e-12);
  CHECK(a.alignment.s == Approx(2.5));
  // Without scale, a rigid motion is recovered exactly too.
  Trajectory Q;
  Similarity rigid = S0;
  rigid.s = 1;
  for (const Pose& g : G) Q.push_back(rigid.apply(g));
  const AteResult b = absolute_trajectory_error(G, Q, {Alignment::se3});
  CHECK(b.stats.rmse < 1e-12);
  CHECK(b.alignment.s == 1.0);
  CHECK((b.alignment.R - S0.R.transpose()).cwiseAbs().maxCoeff() < 1e-12);
}

TEST_CASE("eval odometry: Umeyama with noise against the closed form", "[eval]") {
  // Ground truth: the corners (+-1, +-1, 0) of a square; prediction: the corners lifted by
  // +-eps c_i with c_i = x_i y_i (a saddle), then moved by a known similarity. The cross-covariance
  // is diag(1, 1, 0): the optimal rotation is exact, the optimal scale c = 2 / (2 + eps^2), and
  //   SE(3): every error is eps;   Sim(3): every error is sqrt(2 eps^2 / (2 + eps^2)).
  const double eps = 0.3;
  const double xs[4] = {1, 1, -1, -1}, ys[4] = {1, -1, -1, 1};
  Similarity M;
  M.R = euler2mat<double>(Vector3d(-0.4, 0.9, 0.2));
  M.t = Vector3d(-3, 1, 5);
  for (const double scale : {1.0, 0.1}) {
    M.s = scale;
    Trajectory G, P;
    for (int i = 0; i < 4; ++i) {
      G.push_back(pose(xs[i], ys[i], 0));
      P.push_back(M.apply(pose(xs[i], ys[i], eps * xs[i] * ys[i])));
    }
    if (scale == 1.0) {
      const AteResult se3 = absolute_trajectory_error(G, P, {Alignment::se3});
      for (double e : se3.errors) CHECK(e == Approx(eps).epsilon(1e-12));
      CHECK(se3.stats.rmse == Approx(eps).epsilon(1e-12));
      CHECK(se3.stats.std == Approx(0.0).margin(1e-12));
    }
    const AteResult sim3 = absolute_trajectory_error(G, P, {Alignment::sim3});
    const double expected = std::sqrt(2 * eps * eps / (2 + eps * eps));
    for (double e : sim3.errors) CHECK(e == Approx(expected).epsilon(1e-12));
    CHECK(sim3.alignment.s * scale == Approx(2 / (2 + eps * eps)).epsilon(1e-12));
  }
}

TEST_CASE("eval odometry: degenerate inputs are refused clearly", "[eval]") {
  const std::vector<Vector3d> two = {Vector3d(0, 0, 0), Vector3d(1, 0, 0)};
  CHECK_THROWS_WITH(umeyama(two, two, true), Catch::Contains("at least 3 points, got 2"));
  const std::vector<Vector3d> line = {Vector3d(0, 0, 0), Vector3d(0, 0, 1), Vector3d(0, 0, 2), Vector3d(0, 0, 5)};
  CHECK_THROWS_WITH(umeyama(line, line, true), Catch::Contains("collinear"));
  const std::vector<Vector3d> same(4, Vector3d(1, 2, 3));
  CHECK_THROWS_WITH(umeyama(same, line, false), Catch::Contains("collinear or coincide"));
  CHECK_THROWS_WITH(umeyama(line, two, false), Catch::Contains("as many points, got 4 and 2"));
  // Just off the line (second singular value ~1e-8 of the first, above kCollinearEpsilon): solved.
  std::vector<Vector3d> near = line;
  near[1].x() = 1e-4;
  CHECK(umeyama(near, near, true).R.isApprox(Eigen::Matrix3d::Identity(), 1e-9));
  std::vector<Vector3d> nan = near;
  nan[2].y() = std::nan("");
  CHECK_THROWS_WITH(umeyama(nan, near, true), Catch::Contains("point 2"));
  // ATE on a straight line cannot be aligned, but needs no alignment.
  const Trajectory L = line_z({0, 1, 2, 3});
  CHECK_THROWS_WITH(absolute_trajectory_error(L, L), Catch::Contains("collinear"));
  CHECK(absolute_trajectory_error(L, L, {Alignment::none}).stats.rmse == 0.0);
  CHECK_THROWS_WITH(absolute_trajectory_error(L, line_z({0, 1, 2})), Catch::Contains("as many poses, got 4 and 3"));
  CHECK_THROWS_WITH(absolute_trajectory_error(line_z({0, 1}), line_z({0, 1})), Catch::Contains("at least 3 poses"));
  CHECK_THROWS_WITH(parse_alignment("sim2"), Catch::Contains("'sim2'"));
}

TEST_CASE("eval odometry: snippet ATE on a hand-made trajectory", "[eval]") {
  // Ground-truth centres z = 0, 1, 2, 3; predicted z = 0, 1, 1, 2 (the camera stalls once).
  //   snippet 0-2: g (0, 1, 2), p (0, 1, 1): s = 3 / 2, errors (0, 0.5, -0.5)
  //   snippet 1-3: g (0, 1, 2), p (0, 0, 1): s = 2,     errors (0, -1, 0)
  const Trajectory G = line_z({0, 1, 2, 3}), P = line_z({0, 1, 1, 2});
  const SnippetAteResult r = snippet_ate(G, P);
  CHECK(r.options.length == 3);
  REQUIRE(r.snippets == 2);
  CHECK(r.scales[0] == Approx(1.5));
  CHECK(r.scales[1] == Approx(2.0));
  CHECK(r.errors[0] == Approx(std::sqrt(0.5) / 3));
  CHECK(r.errors[1] == Approx(1.0 / 3));
  CHECK(r.mean == Approx((std::sqrt(0.5) + 1) / 6));
  CHECK(r.std == Approx((1 - std::sqrt(0.5)) / 6));  // population std of two values
  SnippetAteOptions o;
  o.norm = SnippetErrorNorm::rmse;
  CHECK(snippet_ate(G, P, o).errors[0] == Approx(std::sqrt(0.5 / 3)));
  o = SnippetAteOptions();
  o.scale = false;  // snippet 0: errors (0, 0, -1)
  CHECK(snippet_ate(G, P, o).errors[0] == Approx(1.0 / 3));
  o.length = 4;
  o.scale = true;  // g (0, 1, 2, 3), p (0, 1, 1, 2): s = 9 / 6, errors (0, .5, -.5, 0)
  const SnippetAteResult four = snippet_ate(G, P, o);
  CHECK(four.snippets == 1);
  CHECK(four.errors[0] == Approx(std::sqrt(0.5) / 4));
  // First-frame alignment: a prediction in another world frame, scaled, has no error.
  Similarity W;
  W.R = euler2mat<double>(Vector3d(0.2, 0.5, -0.3));
  W.t = Vector3d(7, 8, 9);
  W.s = 0.25;
  const Trajectory C = curve(12);
  Trajectory moved;
  for (const Pose& c : C) moved.push_back(W.apply(c));
  for (int n : {3, 5}) {
    SnippetAteOptions on;
    on.length = n;
    const SnippetAteResult m = snippet_ate(C, moved, on);
    CHECK(m.snippets == 12 - n + 1);
    CHECK(m.mean < 1e-12);
    for (double s : m.scales) CHECK(s == Approx(4.0));
  }
  // Several sequences pool their snippets; stride.
  o = SnippetAteOptions();
  o.stride = 2;
  CHECK(snippet_ate({C, G}, {C, P}, o).snippets == 5 + 1);
  // Bad input.
  o = SnippetAteOptions();
  o.length = 1;
  CHECK_THROWS_WITH(snippet_ate(G, P, o), Catch::Contains("'length'"));
  o.length = 5;
  CHECK_THROWS_WITH(snippet_ate(G, P, o), Catch::Contains("no sequence has 5 or more poses"));
  CHECK_THROWS_WITH(snippet_ate(G, line_z({0, 1, 2})), Catch::Contains("as many poses, got 4 and 3"));
  CHECK_THROWS_WITH(snippet_ate(std::vector<Trajectory>{G}, std::vector<Trajectory>{}), Catch::Contains("as many sequences"));
  // A prediction without motion: scale 0, the error is the ground truth's.
  const SnippetAteResult still = snippet_ate(line_z({0, 1, 2}), line_z({0, 0, 0}));
  CHECK(still.errors[0] == Approx(std::sqrt(5.0) / 3));
}

TEST_CASE("eval odometry: RPE per frame pair and over distance windows", "[eval]") {
  // Ground truth 1 m per frame straight ahead; the prediction's every step moves 1.1 m along its
  // camera's z and turns 0.01 rad about y: E of a pair = [Ry(0.01) | (0, 0, 0.1)].
  const Pose step = pose(0, 0, 1.1, 0, 0.01, 0);
  Trajectory G, P = {Pose()};
  for (int i = 0; i < 30; ++i) G.push_back(pose(0, 0, i));
  for (int i = 1; i < 30; ++i) P.push_back(P.back() * step);
  RpeOptions o;
  o.alignment = Alignment::none;
  const RpeResult r = relative_pose_error(G, P, o);
  CHECK(r.translation.count == 29);
  CHECK(r.translation.mean == Approx(0.1));
  CHECK(r.translation.std == Approx(0.0).margin(1e-12));
  CHECK(r.rotation_deg.mean == Approx(0.01 * 180 / kPi));
  o.delta = 2;
  CHECK(relative_pose_error(G, P, o).translation.count == 14);  // (0, 2), (2, 4), ..., (26, 28)
  o.all_pairs = true;
  CHECK(relative_pose_error(G, P, o).translation.count == 28);
  // E of (i, i + 2) = [I | (0, 0, 2)]^{-1} step step.
  CHECK(relative_pose_error(G, P, o).translation.mean == Approx(((step * step).t - Vector3d(0, 0, 2)).norm()));
  o.delta = 0;
  CHECK_THROWS_WITH(relative_pose_error(G, P, o), Catch::Contains("'delta'"));
  // KITTI devkit windows of 10 m from frames 0, 10, 20: the first frame beyond 10 m is 11 frames on;
  // from frame 20 none is. t_err = 1.1 / 10, r_err = 0.11 rad / 10 m.
  SegmentErrorOptions so;
  so.lengths = {10, 100};
  so.alignment = Alignment::none;
  const SegmentErrorResult s = segment_errors(G, P, so);
  CHECK(s.segments == 2);
  REQUIRE(s.per_length.size() == 2);
  CHECK(s.per_length[0].segments == 2);
  CHECK(s.per_length[1].segments == 0);
  Pose eleven;  // the prediction over 11 steps
  for (int i = 0; i < 11; ++i) eleven = eleven * step;
  const double t_err = (eleven.inverse() * pose(0, 0, 11)).t.norm() / 10;  // the devkit's E = P^{-1} G
  CHECK(t_err > 0.11);  // 10 % longer steps, and the turn bends the path sideways
  CHECK(s.t_err_percent == Approx(100 * t_err));
  CHECK(s.r_err_deg_per_100m == Approx(0.11 / 10 * 180 / kPi * 100));
  so.step = 0;
  CHECK_THROWS_WITH(segment_errors(G, P, so), Catch::Contains("'step'"));
}

TEST_CASE("eval odometry: the whole path on a synthetic scene's exact trajectory", "[eval]") {
  synthetic::SceneConfig sc;
  sc.num_frames = 20;
  sc.num_objects = 0;
  sc.seed = 3;
  const Trajectory G = synthetic::make_scene(sc).camera_to_world;
  // The ground truth's relative poses, as a pose network would output them.
  std::vector<PoseVector> xi = relative_pose_vectors(G);
  const Trajectory P = trajectory_from_relative(xi);
  CHECK(absolute_trajectory_error(G, P).stats.rmse < 1e-9);
  CHECK(snippet_ate(G, P).mean < 1e-12);
  CHECK(relative_pose_error(G, P).translation.max < 1e-9);
  // A known scale error (every translation halved) is removed by the scale alignment ...
  for (PoseVector& x : xi) x.head<3>() *= 0.5;
  const Trajectory H = trajectory_from_relative(xi);
  const AteResult sim3 = absolute_trajectory_error(G, H);
  CHECK(sim3.stats.rmse < 1e-9);
  CHECK(sim3.alignment.s == Approx(2.0));
  CHECK(absolute_trajectory_error(G, H, {Alignment::scale}).stats.rmse < 1e-9);
  CHECK(snippet_ate(G, H).mean < 1e-12);
  // ... and reported without it: the camera starts at the origin, so every error is |t_i| / 2.
  REQUIRE(G.front().t.norm() < 1e-12);
  const AteResult none = absolute_trajectory_error(G, H, {Alignment::none});
  double sq = 0;
  for (const Pose& g : G) sq += 0.25 * g.t.squaredNorm();
  CHECK(none.stats.rmse == Approx(std::sqrt(sq / G.size())));
  SnippetAteOptions raw;
  raw.scale = false;
  CHECK(snippet_ate(G, H, raw).mean > 0.1);
  RpeOptions ro;
  ro.alignment = Alignment::none;
  CHECK(relative_pose_error(G, H, ro).translation.mean > 0.2);  // half of a 0.6 .. 1.2 m step
  CHECK(relative_pose_error(G, H).translation.max < 1e-9);
  // The JSON states every option.
  CHECK(ate_json(none).find("\"alignment\": \"none\"") != std::string::npos);
  CHECK(snippet_ate_json(snippet_ate(G, H)).find("\"length\": 3") != std::string::npos);
  CHECK(rpe_json(relative_pose_error(G, H)).find("\"delta\": 1") != std::string::npos);
  CHECK(segment_errors_json(segment_errors(G, H)).find("\"segments\": 0") != std::string::npos);
}
