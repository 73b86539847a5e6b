// insta_dm_eval_odometry: visual-odometry metrics (insta_dm/eval/odometry.hpp) of a predicted
// trajectory (a KITTI pose file, or relative pose vectors P_{i->i+1}) against a ground-truth KITTI
// pose file: full-trajectory ATE, snippet ATE, RPE and the KITTI devkit's segment errors; a table
// on stdout, a JSON file, a PNG of the trajectories seen from above. See README.md in this folder.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include <insta_dm/eval/odometry.hpp>
#include <insta_dm/io/image.hpp>

using namespace insta_dm;
using namespace insta_dm::eval;

namespace {

[[noreturn]] void bad(const std::string& m) { throw std::invalid_argument(m); }

/// The trajectories seen from above (the first drawn wider) (x to the right, z up the picture: the camera frame's ground
/// plane, docs/conventions.md), one colour each, on white, fitted with a margin and equal axes.
Tensor<float, 3> plot_top_view(const std::vector<std::pair<Trajectory, std::array<float, 3>>>& curves, int size) {
  double x0 = 1e300, x1 = -1e300, z0 = 1e300, z1 = -1e300;
  for (const auto& c : curves)
    for (const Pose& P : c.first) {
      x0 = std::min(x0, P.t.x()), x1 = std::max(x1, P.t.x());
      z0 = std::min(z0, P.t.z()), z1 = std::max(z1, P.t.z());
    }
  const double span = std::max({x1 - x0, z1 - z0, 1e-9});
  const double px = 0.9 * (size - 1) / span, cx = 0.5 * (x0 + x1), cz = 0.5 * (z0 + z1);
  Tensor<float, 3> img({3, size, size}, 1.0f);
  const auto dot = [&](double u, double v, const std::array<float, 3>& col, int r) {
    const int iu = static_cast<int>(std::lround(u)), iv = static_cast<int>(std::lround(v));
    for (int dv = -r; dv <= r; ++dv)
      for (int du = -r; du <= r; ++du) {
        const int a = iu + du, b = iv + dv;
        if (a < 0 || b < 0 || a >= size || b >= size) continue;
        for (int c = 0; c < 3; ++c) img(c, b, a) = col[static_cast<std::size_t>(c)];
      }
  };
  const auto to_px = [&](const Pose& P) {
    return std::pair<double, double>{0.5 * (size - 1) + (P.t.x() - cx) * px, 0.5 * (size - 1) - (P.t.z() - cz) * px};
  };
  for (std::size_t k = 0; k < curves.size(); ++k) {
    const Trajectory& T = curves[k].first;
    const std::array<float, 3>& col = curves[k].second;
    const int width = k == 0 ? 2 : 1;  // the first (the ground truth) drawn wider, so that both show
    for (std::size_t i = 0; i + 1 < T.size(); ++i) {
      const auto [u0, v0] = to_px(T[i]);
      const auto [u1, v1] = to_px(T[i + 1]);
      const int steps = 1 + static_cast<int>(std::max(std::abs(u1 - u0), std::abs(v1 - v0)));
      for (int s = 0; s <= steps; ++s) {
        const double f = static_cast<double>(s) / steps;
        dot(u0 + f * (u1 - u0), v0 + f * (v1 - v0), col, width);
      }
    }
    if (!T.empty()) {
      const auto [u, v] = to_px(T.front());
      dot(u, v, col, 4);  // the start
    }
  }
  return img;
}

std::vector<int> parse_ints(const std::string& s, const char* what) {
  std::vector<int> v;
  std::stringstream ss(s);
  std::string tok;
  while (std::getline(ss, tok, ',')) {
    char* end = nullptr;
    const long x = std::strtol(tok.c_str(), &end, 10);
    if (tok.empty() || *end != '\0' || x < 2 || x > 1000) bad(std::string(what) + " must be integers in [2, 1000] separated by commas, got '" + s + "'");
    v.push_back(static_cast<int>(x));
  }
  return v;
}

std::vector<double> parse_doubles(const std::string& s, const char* what) {
  std::vector<double> v;
  std::stringstream ss(s);
  std::string tok;
  while (std::getline(ss, tok, ',')) {
    char* end = nullptr;
    const double x = std::strtod(tok.c_str(), &end);
    if (tok.empty() || *end != '\0' || !(x > 0) || !std::isfinite(x))
      bad(std::string(what) + " must be positive numbers separated by commas, got '" + s + "'");
    v.push_back(x);
  }
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"insta_dm_eval_odometry: ATE (full trajectory and SfMLearner's snippets), RPE and KITTI segment errors "
               "of a predicted trajectory against a KITTI odometry ground-truth pose file"};
  std::string gt_path, pred_path, rel_path, json, plot, alignment = "sim3", snippets = "3,5", norm = "sfmlearner";
  std::string lengths = "100,200,300,400,500,600,700,800";
  int delta = 1, step = 10, plot_size = 512;
  bool snippet_no_scale = false;
  app.add_option("--gt", gt_path, "ground truth: KITTI odometry poses (12 numbers a line, camera-to-world 3x4)")->required();
  auto* pred = app.add_option("--pred", pred_path, "prediction: KITTI odometry poses, as --gt");
  auto* rel = app.add_option("--pred-relative", rel_path,
                             "prediction as relative pose vectors, one a line: tx ty tz rx ry rz of P_{i->i+1} (camera i "
                             "into camera i+1, R = Rx Ry Rz; what Ego-PoseNet(I_i, I_{i+1}) regresses); N - 1 lines");
  pred->excludes(rel);
  app.add_option("--alignment", alignment, "full-trajectory alignment: sim3 (default; evo_ape -as), se3 (-a), scale (-s), none")
      ->check(CLI::IsMember({"sim3", "se3", "scale", "none"}));
  app.add_option("--snippets", snippets, "snippet lengths for snippet ATE (default 3,5: the paper's and SfMLearner's)");
  app.add_option("--snippet-norm", norm, "sfmlearner (sqrt of the sum / n; default) or rmse (sqrt of the mean)")
      ->check(CLI::IsMember({"sfmlearner", "rmse"}));
  app.add_flag("--snippet-no-scale", snippet_no_scale, "no least-squares scale per snippet");
  app.add_option("--rpe-delta", delta, "RPE frame distance (default 1)");
  app.add_option("--segments", lengths, "KITTI devkit window lengths in metres (default 100,...,800)");
  app.add_option("--segment-step", step, "a KITTI window starts every this many frames (default 10)");
  app.add_option("--json", json, "write the results (and every option) as JSON here");
  app.add_option("--plot", plot, "write a PNG of the ground truth (black) and the aligned prediction (red) seen from above");
  app.add_option("--plot-size", plot_size, "its width and height in pixels (default 512)");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  try {
    if (pred_path.empty() && rel_path.empty()) bad("give the prediction: --pred FILE or --pred-relative FILE");
    if (plot_size < 16 || plot_size > 8192) bad("--plot-size must be in [16, 8192], got " + std::to_string(plot_size));
    const Trajectory G = read_trajectory(gt_path);
    const Trajectory P = pred_path.empty() ? trajectory_from_relative(read_pose_vectors(rel_path)) : read_trajectory(pred_path);
    if (P.size() != G.size())
      bad("the prediction has " + std::to_string(P.size()) + " poses" + (rel_path.empty() ? "" : " (from N - 1 = " +
          std::to_string(P.size() - 1) + " relative vectors)") + ", the ground truth '" + gt_path + "' " +
          std::to_string(G.size()));
    const Alignment a = parse_alignment(alignment);
    // A metric whose alignment is degenerate (collinear centres: the rotation about the line is
    // undetermined) is reported as such; the others are still computed.
    const auto attempt = [](auto&& f, std::string& why) {
      try {
        f();
        return true;
      } catch (const std::invalid_argument& e) {
        why = e.what();
        return false;
      }
    };
    const auto json_str = [](const std::string& t) {
      std::string o = "\"";
      for (char c : t) o += (c == '"' || c == '\\') ? std::string("\\") + c : std::string(1, c);
      return o + "\"";
    };
    AteResult ate;
    std::string ate_why, rpe_why, seg_why;
    const bool have_ate = attempt([&] { ate = absolute_trajectory_error(G, P, {a}); }, ate_why);
    std::vector<SnippetAteResult> snip;
    for (int n : parse_ints(snippets, "--snippets")) {
      SnippetAteOptions o;
      o.length = n;
      o.scale = !snippet_no_scale;
      o.norm = norm == "rmse" ? SnippetErrorNorm::rmse : SnippetErrorNorm::sfmlearner;
      snip.push_back(snippet_ate(G, P, o));
    }
    RpeOptions ro;
    ro.delta = delta;
    ro.alignment = a;
    RpeResult rpe;
    const bool have_rpe = attempt([&] { rpe = relative_pose_error(G, P, ro); }, rpe_why);
    SegmentErrorOptions so;
    so.lengths = parse_doubles(lengths, "--segments");
    so.step = step;
    so.alignment = a;
    SegmentErrorResult seg;
    const bool have_seg = attempt([&] { seg = segment_errors(G, P, so); }, seg_why);

    std::printf("%zu poses; ground truth %s, prediction %s\n", G.size(), gt_path.c_str(),
                (pred_path.empty() ? rel_path + " (relative)" : pred_path).c_str());
    std::printf("%-34s %10s %10s %10s %10s %10s %10s\n", "metric", "rmse", "mean", "median", "std", "min", "max");
    const auto row = [](const std::string& name, const ErrorStats& s) {
      std::printf("%-34s %10.4f %10.4f %10.4f %10.4f %10.4f %10.4f\n", name.c_str(), s.rmse, s.mean, s.median, s.std, s.min,
                  s.max);
    };
    char name[120];
    if (have_ate) {
      std::snprintf(name, sizeof name, "ATE (m, %s, scale %.4g)", alignment.c_str(), ate.alignment.s);
      row(name, ate.stats);
    } else {
      std::printf("ATE (m, %s): not computed: %s\n", alignment.c_str(), ate_why.c_str());
    }
    if (have_rpe) {
      std::snprintf(name, sizeof name, "RPE trans (m, delta %d)", delta);
      row(name, rpe.translation);
      std::snprintf(name, sizeof name, "RPE rot (deg, delta %d)", delta);
      row(name, rpe.rotation_deg);
    } else {
      std::printf("RPE (delta %d): not computed: %s\n", delta, rpe_why.c_str());
    }
    for (const SnippetAteResult& s : snip)
      std::printf("snippet ATE (%d frames, %s%s): %.4f +- %.4f over %lld snippets\n", s.options.length,
                  s.options.scale ? "first frame aligned, least-squares scale" : "first frame aligned, no scale",
                  s.options.norm == SnippetErrorNorm::rmse ? ", rmse" : "", s.mean, s.std, static_cast<long long>(s.snippets));
    if (!have_seg)
      std::printf("KITTI segments: not computed: %s\n", seg_why.c_str());
    else if (seg.segments > 0)
      std::printf("KITTI segments (%s m, step %d, %s scale %.4g): t_err %.3f %%, r_err %.4f deg/100 m over %lld segments\n",
                  lengths.c_str(), step, alignment.c_str(), seg.scale, seg.t_err_percent, seg.r_err_deg_per_100m,
                  static_cast<long long>(seg.segments));
    else
      std::printf("KITTI segments (%s m): none (the trajectory is shorter than every window)\n", lengths.c_str());

    if (!json.empty()) {
      std::ofstream f(json);
      if (!f) throw std::runtime_error("cannot write '" + json + "'");
      f << "{\"poses\": " << G.size() << ", \"ate\": " << (have_ate ? ate_json(ate) : "{\"error\": " + json_str(ate_why) + "}")
        << ", \"snippet_ate\": [";
      for (std::size_t i = 0; i < snip.size(); ++i) f << (i ? ", " : "") << snippet_ate_json(snip[i]);
      f << "], \"rpe\": " << (have_rpe ? rpe_json(rpe) : "{\"error\": " + json_str(rpe_why) + "}")
        << ", \"segments\": " << (have_seg ? segment_errors_json(seg) : "{\"error\": " + json_str(seg_why) + "}") << "}\n";
    }
    if (!plot.empty()) {
      // Without an alignment the prediction is drawn as it is.
      const Tensor<float, 3> img =
          plot_top_view({{G, {0.0f, 0.0f, 0.0f}}, {have_ate ? ate.aligned : P, {0.85f, 0.1f, 0.1f}}}, plot_size);
      io::write_image(plot, img);
    }
    return 0;
  } catch (const std::exception& e) {  // bad arguments (invalid_argument) and unreadable or malformed files
    std::fprintf(stderr, "insta_dm_eval_odometry: error: %s\n", e.what());
    return 2;
  }
}
