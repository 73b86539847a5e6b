// python/src/eval.cpp: the submodule insta_dm.evaluation (not `eval`, which `from insta_dm import *`
// would shadow the builtin with), the library's evaluation (insta_dm/eval/depth.hpp,
// insta_dm/eval/odometry.hpp) on numpy arrays. Results are dicts that repeat every option.
// Trajectories are (N, 3, 4) float64 arrays of camera-to-world [R | t] (a KITTI pose file's rows);
// pose vectors (N, 6) [tx, ty, tz, rx, ry, rz] of P_{i->i+1} (docs/conventions.md, "Poses").
#include <insta_dm/eval/depth.hpp>
#include <insta_dm/eval/odometry.hpp>

#include "common.hpp"

namespace insta_dm::python {
namespace {

using namespace insta_dm::eval;
using Arr = py::array_t<double, py::array::c_style | py::array::forcecast>;

Arr to_array(const std::vector<double>& v) {
  Arr a(static_cast<py::ssize_t>(v.size()));
  std::copy(v.begin(), v.end(), a.mutable_data());
  return a;
}

Trajectory read_traj(const py::handle& h, const char* fn, const char* name) {
  const Arr a = Arr::ensure(h);
  if (!a || a.ndim() != 3 || a.shape(1) != 3 || a.shape(2) != 4)
    value_error(fn, cat("argument '", name, "' must be an (N, 3, 4) array of camera-to-world poses, got ",
                        a ? shape_of(a) : std::string("a non-array")));
  Trajectory T;
  const double* p = a.data();
  for (py::ssize_t i = 0; i < a.shape(0); ++i, p += 12) {
    Eigen::Matrix<double, 3, 4> M;
    for (int k = 0; k < 12; ++k) M(k / 4, k % 4) = p[k];
    T.push_back(Pose::from_matrix(M));
  }
  return T;
}

Arr write_traj(const Trajectory& T) {
  Arr a({static_cast<py::ssize_t>(T.size()), py::ssize_t(3), py::ssize_t(4)});
  double* p = a.mutable_data();
  for (const Pose& P : T) {
    const Eigen::Matrix<double, 3, 4> M = P.matrix();
    for (int k = 0; k < 12; ++k) *p++ = M(k / 4, k % 4);
  }
  return a;
}

std::vector<Vector3d> read_points(const py::handle& h, const char* fn, const char* name) {
  const Arr a = Arr::ensure(h);
  if (!a || a.ndim() != 2 || a.shape(1) != 3)
    value_error(fn, cat("argument '", name, "' must be an (N, 3) array, got ", a ? shape_of(a) : std::string("a non-array")));
  std::vector<Vector3d> v;
  for (py::ssize_t i = 0; i < a.shape(0); ++i) v.emplace_back(a.at(i, 0), a.at(i, 1), a.at(i, 2));
  return v;
}

py::dict stats_dict(const ErrorStats& s) {
  return py::dict("rmse"_a = s.rmse, "mean"_a = s.mean, "median"_a = s.median, "std"_a = s.std, "min"_a = s.min,
                  "max"_a = s.max, "count"_a = s.count);
}

py::dict sim_dict(const Similarity& s) {
  Arr R({py::ssize_t(3), py::ssize_t(3)}), t(py::ssize_t(3));
  for (int i = 0; i < 3; ++i) {
    t.mutable_at(i) = s.t(i);
    for (int j = 0; j < 3; ++j) R.mutable_at(i, j) = s.R(i, j);
  }
  return py::dict("R"_a = R, "t"_a = t, "s"_a = s.s);
}

py::dict metrics_dict(const DepthMetrics& m) {
  return py::dict("abs_rel"_a = m.abs_rel, "sq_rel"_a = m.sq_rel, "rmse"_a = m.rmse, "rmse_log"_a = m.rmse_log,
                  "a1"_a = m.a1, "a2"_a = m.a2, "a3"_a = m.a3, "log_ratio"_a = m.log_ratio, "images"_a = m.images, "pixels"_a = m.pixels);
}

/// A sequence of (H, W) arrays from a list of them or an (N, H, W) array.
std::vector<Arr> images_of(const py::handle& h, const char* fn, const char* name) {
  std::vector<Arr> out;
  if (py::isinstance<py::array>(h) && py::reinterpret_borrow<py::array>(h).ndim() == 3) {
    const Arr a = Arr::ensure(h);
    for (py::ssize_t i = 0; i < a.shape(0); ++i) out.push_back(Arr::ensure(a[py::int_(i)]));
  } else if (py::isinstance<py::array>(h)) {
    out.push_back(Arr::ensure(h));
  } else {
    for (const py::handle& x : py::reinterpret_borrow<py::iterable>(h)) out.push_back(Arr::ensure(x));
  }
  for (std::size_t i = 0; i < out.size(); ++i)
    if (!out[i] || out[i].ndim() != 2)
      value_error(fn, cat("argument '", name, "' must be (H, W) arrays (a list, or an (N, H, W) array); item ", i,
                          " has shape ", out[i] ? shape_of(out[i]) : std::string("?")));
  return out;
}

py::dict evaluate_depth(const py::object& pred, const py::object& gt, const py::object& masks, double min_depth,
                        double max_depth, const std::string& scaling, double scale, const std::string& crop,
                        const std::string& averaging, bool clamp, int batch_size) {
  const char* fn = "evaluate_depth";
  DepthEvalOptions o;
  o.min_depth = min_depth;
  o.max_depth = max_depth;
  o.scaling = parse_depth_scaling(scaling);
  o.scale = scale;
  o.crop = parse_depth_crop(crop);
  o.averaging = parse_depth_averaging(averaging);
  o.clamp = clamp;
  if (batch_size < 1) value_error(fn, cat("argument 'batch_size' must be >= 1, got ", batch_size));
  const std::vector<Arr> P = images_of(pred, fn, "pred"), G = images_of(gt, fn, "gt");
  if (P.size() != G.size()) value_error(fn, cat("arguments 'pred' and 'gt' must hold as many images, got ", P.size(), " and ", G.size()));
  std::vector<std::string> names;
  std::vector<std::vector<Arr>> M;
  if (!masks.is_none())
    for (const auto& kv : py::reinterpret_borrow<py::dict>(masks)) {
      names.push_back(py::str(kv.first));
      M.push_back(images_of(kv.second, fn, "masks"));
      if (M.back().size() != G.size())
        value_error(fn, cat("argument 'masks': '", names.back(), "' holds ", M.back().size(), " masks for ", G.size(), " images"));
    }
  DepthEvaluator ev(o, names);
  const std::size_t B = o.scaling == DepthScaling::batch_first_median ? static_cast<std::size_t>(batch_size) : 1;
  for (std::size_t i0 = 0; i0 < G.size(); i0 += B) {
    const std::size_t n = std::min(B, G.size() - i0);
    const Index H = G[i0].shape(0), W = G[i0].shape(1);
    std::vector<double> p, g;
    std::vector<std::vector<double>> m(names.size());
    for (std::size_t j = i0; j < i0 + n; ++j) {
      if (G[j].shape(0) != H || G[j].shape(1) != W)
        value_error(fn, cat("scaling 'batch_first_median' needs one size per batch of 'batch_size' images; image ", j, " differs"));
      if (P[j].shape(0) != H || P[j].shape(1) != W)
        value_error(fn, cat("argument 'pred': image ", j, " has shape ", shape_of(P[j]), ", 'gt' ", shape_of(G[j])));
      p.insert(p.end(), P[j].data(), P[j].data() + H * W);
      g.insert(g.end(), G[j].data(), G[j].data() + H * W);
      for (std::size_t k = 0; k < names.size(); ++k) {
        if (M[k][j].shape(0) != H || M[k][j].shape(1) != W)
          value_error(fn, cat("argument 'masks': '", names[k], "' mask ", j, " has shape ", shape_of(M[k][j]), ", 'gt' ", shape_of(G[j])));
        m[k].insert(m[k].end(), M[k][j].data(), M[k][j].data() + H * W);
      }
    }
    const Index bn = static_cast<Index>(n);
    std::vector<TensorView<const double, 3>> mv;
    for (auto& v : m) mv.emplace_back(v.data(), std::array<Index, 3>{bn, H, W});
    ev.add_batch<double>(TensorView<const double, 3>(p.data(), {bn, H, W}), TensorView<const double, 3>(g.data(), {bn, H, W}), mv);
  }
  const DepthEvalResult r = ev.result();
  py::dict subsets;
  for (const auto& s : r.subsets) subsets[py::str(s.first)] = metrics_dict(s.second);
  const py::dict opts("min_depth"_a = o.min_depth, "max_depth"_a = o.max_depth, "scaling"_a = to_string(o.scaling),
                      "scale"_a = o.scale, "crop"_a = to_string(o.crop), "averaging"_a = to_string(o.averaging),
                      "clamp"_a = o.clamp);
  return py::dict("all"_a = metrics_dict(r.all), "subsets"_a = subsets, "images"_a = r.images, "scales"_a = to_array(r.scales),
                  "options"_a = opts);
}

}  // namespace

void bind_eval(py::module_& parent) {
  py::module_ m = parent.def_submodule(
      "evaluation", "Evaluation: depth metrics (the KITTI Eigen protocol) and visual odometry (ATE, snippet ATE, RPE), the "
              "library's insta_dm/eval headers. Trajectories: (N, 3, 4) camera-to-world [R | t]; pose vectors (N, 6) "
              "P_{i->i+1}. Results are dicts that repeat every option.");

  m.def("evaluate_depth", &evaluate_depth, "pred"_a, "gt"_a, "masks"_a = py::none(), "min_depth"_a = 1e-3,
        "max_depth"_a = 80.0, "scaling"_a = "median", "scale"_a = 1.0, "crop"_a = "garg", "averaging"_a = "per_image",
        "clamp"_a = true, "batch_size"_a = 1,
        "Depth metrics of predicted against ground-truth depth: lists of (H, W) arrays or (N, H, W) arrays; masks: "
        "{name: masks like gt} (non-zero = in the subset). scaling: median | given (scale) | none | batch_first_median "
        "(the released code's, batches of batch_size images); crop: garg | eigen | none; averaging: per_image | pooled.");

  m.def("read_trajectory", [](const std::string& path) { return write_traj(read_trajectory(path)); }, "path"_a,
        "A KITTI odometry pose file as an (N, 3, 4) array (errors name the file and the line).");
  m.def("write_trajectory", [](const std::string& path, const py::object& T) { write_trajectory(path, read_traj(T, "write_trajectory", "T")); },
        "path"_a, "T"_a, "Writes an (N, 3, 4) array as a KITTI odometry pose file.");
  m.def("relative_pose_vectors",
        [](const py::object& T) {
          const std::vector<PoseVector> xi = relative_pose_vectors(read_traj(T, "relative_pose_vectors", "T"));
          Arr a({static_cast<py::ssize_t>(xi.size()), py::ssize_t(6)});
          for (std::size_t i = 0; i < xi.size(); ++i)
            for (int k = 0; k < 6; ++k) a.mutable_at(static_cast<py::ssize_t>(i), k) = xi[i](k);
          return a;
        },
        "T"_a, "P_{i->i+1} = T_{i+1}^{-1} T_i of an (N, 3, 4) trajectory, as (N - 1, 6) pose vectors.");
  m.def("trajectory_from_relative",
        [](const py::object& xi, const py::object& first) {
          const Arr a = Arr::ensure(xi);
          if (!a || a.ndim() != 2 || a.shape(1) != 6)
            value_error("trajectory_from_relative", cat("argument 'xi' must be an (M, 6) array, got ", a ? shape_of(a) : std::string("?")));
          std::vector<PoseVector> v(static_cast<std::size_t>(a.shape(0)));
          for (py::ssize_t i = 0; i < a.shape(0); ++i)
            for (int k = 0; k < 6; ++k) v[static_cast<std::size_t>(i)](k) = a.at(i, k);
          Pose P0;
          if (!first.is_none()) {
            const Arr f = Arr::ensure(first);
            if (!f || f.ndim() != 2 || f.shape(0) != 3 || f.shape(1) != 4)
              value_error("trajectory_from_relative", cat("argument 'first' must be a (3, 4) pose, got ", f ? shape_of(f) : std::string("?")));
            Eigen::Matrix<double, 3, 4> M;
            for (int k = 0; k < 12; ++k) M(k / 4, k % 4) = f.at(k / 4, k % 4);
            P0 = Pose::from_matrix(M);
          }
          return write_traj(trajectory_from_relative(v, P0));
        },
        "xi"_a, "first"_a = py::none(), "The (M + 1, 3, 4) trajectory of (M, 6) pose vectors P_{i->i+1}, from `first` (identity).");
  m.def("umeyama",
        [](const py::object& source, const py::object& target, bool with_scale) {
          return sim_dict(umeyama(read_points(source, "umeyama", "source"), read_points(target, "umeyama", "target"), with_scale));
        },
        "source"_a, "target"_a, "with_scale"_a = true,
        "Umeyama's least-squares similarity {R, t, s} with target ~ s R source + t, (N, 3) points.");
  m.def("absolute_trajectory_error",
        [](const py::object& gt, const py::object& pred, const std::string& alignment) {
          const AteResult r = absolute_trajectory_error(read_traj(gt, "absolute_trajectory_error", "gt"),
                                                        read_traj(pred, "absolute_trajectory_error", "pred"),
                                                        {parse_alignment(alignment)});
          py::dict d = stats_dict(r.stats);
          d["errors"] = to_array(r.errors);
          d["alignment"] = to_string(r.options.alignment);
          d["transform"] = sim_dict(r.alignment);
          d["aligned"] = write_traj(r.aligned);
          return d;
        },
        "gt"_a, "pred"_a, "alignment"_a = "sim3",
        "Full-trajectory ATE (translation part) after alignment: sim3 (evo_ape -as), se3 (-a), scale (-s), none.");
  m.def("snippet_ate",
        [](const py::object& gt, const py::object& pred, int length, int stride, bool scale, const std::string& norm) {
          SnippetAteOptions o;
          o.length = length;
          o.stride = stride;
          o.scale = scale;
          if (norm != "sfmlearner" && norm != "rmse")
            value_error("snippet_ate", cat("argument 'norm' must be 'sfmlearner' or 'rmse', got '", norm, "'"));
          o.norm = norm == "rmse" ? SnippetErrorNorm::rmse : SnippetErrorNorm::sfmlearner;
          const SnippetAteResult r = snippet_ate(read_traj(gt, "snippet_ate", "gt"), read_traj(pred, "snippet_ate", "pred"), o);
          return py::dict("mean"_a = r.mean, "std"_a = r.std, "snippets"_a = r.snippets, "errors"_a = to_array(r.errors),
                          "scales"_a = to_array(r.scales), "length"_a = length, "stride"_a = stride, "scale"_a = scale,
                          "norm"_a = norm);
        },
        "gt"_a, "pred"_a, "length"_a = 3, "stride"_a = 1, "scale"_a = true, "norm"_a = "sfmlearner",
        "SfMLearner's snippet ATE: every window of `length` frames expressed in its first frame, a least-squares scale, "
        "sqrt(sum ||e||^2) / n (norm 'sfmlearner') or sqrt(mean) ('rmse'); mean and std over the snippets.");
  m.def("relative_pose_error",
        [](const py::object& gt, const py::object& pred, int delta, bool all_pairs, const std::string& alignment) {
          RpeOptions o;
          o.delta = delta;
          o.all_pairs = all_pairs;
          o.alignment = parse_alignment(alignment);
          const RpeResult r = relative_pose_error(read_traj(gt, "relative_pose_error", "gt"), read_traj(pred, "relative_pose_error", "pred"), o);
          return py::dict("translation"_a = stats_dict(r.translation), "rotation_deg"_a = stats_dict(r.rotation_deg),
                          "scale"_a = r.scale, "delta"_a = delta, "all_pairs"_a = all_pairs, "alignment"_a = alignment);
        },
        "gt"_a, "pred"_a, "delta"_a = 1, "all_pairs"_a = false, "alignment"_a = "sim3",
        "RPE (evo_rpe) of frame pairs (i, i + delta): translation (m) and rotation (deg); only the alignment's scale acts.");
  m.def("segment_errors",
        [](const py::object& gt, const py::object& pred, const std::vector<double>& lengths, int step, const std::string& alignment) {
          SegmentErrorOptions o;
          o.lengths = lengths;
          o.step = step;
          o.alignment = parse_alignment(alignment);
          const SegmentErrorResult r = segment_errors(read_traj(gt, "segment_errors", "gt"), read_traj(pred, "segment_errors", "pred"), o);
          py::list per;
          for (const auto& p : r.per_length)
            per.append(py::dict("length"_a = p.length, "t_err_percent"_a = p.t_err_percent,
                                "r_err_deg_per_100m"_a = p.r_err_deg_per_100m, "segments"_a = p.segments));
          return py::dict("t_err_percent"_a = r.t_err_percent, "r_err_deg_per_100m"_a = r.r_err_deg_per_100m,
                          "segments"_a = r.segments, "per_length"_a = per, "scale"_a = r.scale, "step"_a = step,
                          "alignment"_a = alignment);
        },
        "gt"_a, "pred"_a, "lengths"_a = std::vector<double>{100, 200, 300, 400, 500, 600, 700, 800}, "step"_a = 10,
        "alignment"_a = "sim3", "The KITTI odometry devkit's errors over distance windows (t_err %, r_err deg / 100 m).");
}

}  // namespace insta_dm::python
