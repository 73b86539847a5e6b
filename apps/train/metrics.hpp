// apps/train/metrics.hpp: the depth metrics of the paper's Tables 3 and 4 on the training
// application's held-out frames, through the library's evaluator (insta_dm/eval/depth.hpp: the
// Eigen et al. protocol, one implementation), with the application's subsets.
//
// Options: the library's defaults (1e-3 .. 80 m, per-image median scaling, clamped, averaged per
// image) except the crop: none, since the held-out frames are the synthetic ones or KITTI-VIS
// frames at the network size, not KITTI's raw ground truth. The subsets are all valid pixels,
// background pixels (no instance) and object pixels (any instance), as in Table 3, and, where the
// data says how each object moves (the synthetic scenes' objects.txt), the object pixels split by
// motion: parked, moving, and moving with the camera (the paper's "infinite depth" case: such
// objects look static in the image). An image without pixels of a subset does not count for it.
//
// The Ego-PoseNet's odometry (paper §4.5, the ATE table) on the held-out scenes that have camera
// poses (the synthetic scenes' exact ones, or a KITTI-VIS folder's poses/): the network's P_{i->i+1}
// of every consecutive pair of frames, without instance masks, chained into a trajectory
// (insta_dm/eval/odometry.hpp), scored by SfMLearner's snippet ATE of 3 frames (the paper's) and
// 5 frames, and by the full-trajectory ATE after a Sim(3) alignment (evo_ape -as), in metres; beside
// them the snippet ATE of a constant forward motion, the floor to beat (on nearly straight paths of
// constant speed it is small: the per-snippet scale absorbs the speed).
#pragma once

#include <cstdint>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <vector>

#include <insta_dm/eval/depth.hpp>
#include <insta_dm/eval/odometry.hpp>

namespace insta_dm::train {

using insta_dm::eval::DepthMetrics;
using insta_dm::eval::median;

/// How an object moves in the world (objects.txt of the synthetic data); per-pixel labels of add().
enum class ObjectMotion : std::uint8_t { unknown = 0, parked = 1, moving = 2, with_camera = 3 };

/// The groups of the training log's motion checks: objects driving with the camera, cars and
/// pedestrians moving on their own, parked objects.
enum class MotionGroup : std::uint8_t { unknown = 0, with_camera = 1, moving_car = 2, moving_pedestrian = 3, parked = 4 };

/// ObjectMotion of an objects.txt motion name ("parked", "moving", "with_camera"); unknown otherwise.
inline ObjectMotion object_motion_from_name(const std::string& name) {
  if (name == "parked") return ObjectMotion::parked;
  if (name == "moving") return ObjectMotion::moving;
  if (name == "with_camera") return ObjectMotion::with_camera;
  return ObjectMotion::unknown;
}

/// The MotionGroup of an objects.txt record's motion and class names.
inline MotionGroup motion_group(const std::string& motion, const std::string& object_class) {
  switch (object_motion_from_name(motion)) {
    case ObjectMotion::with_camera: return MotionGroup::with_camera;
    case ObjectMotion::parked: return MotionGroup::parked;
    case ObjectMotion::moving:
      return object_class == "pedestrian" ? MotionGroup::moving_pedestrian
             : object_class == "car"      ? MotionGroup::moving_car
                                          : MotionGroup::unknown;
    default: return MotionGroup::unknown;
  }
}

/// The Ego-PoseNet's odometry on the held-out scenes with camera poses (see the file comment).
struct OdometryMetrics {
  bool evaluated = false;       ///< false: no held-out scene has camera poses (and 3 or more frames)
  std::int64_t sequences = 0, frames = 0;
  double snippet3_mean = 0, snippet3_std = 0;  ///< snippet ATE, 3 frames (m)
  double snippet5_mean = 0, snippet5_std = 0;  ///< snippet ATE, 5 frames (m); 0 snippets: 0
  std::int64_t snippets3 = 0, snippets5 = 0;
  double ate_rmse = 0;          ///< full-trajectory ATE RMSE after Sim(3) alignment, mean over the sequences (m)
  double ate_scale = 0;         ///< the alignment's scale (metres per network unit), mean over the sequences
  std::int64_t ate_sequences = 0;  ///< sequences aligned (a straight, collinear path cannot be)
  /// The snippet ATE of a constant forward motion (P_{i->i+1} = [0, 0, -1, 0, 0, 0]) on the same
  /// sequences: what a network that learnt only "forward" gets (the per-snippet scale absorbs the speed).
  double forward_snippet3_mean = 0, forward_snippet5_mean = 0;
};

struct EvalResult {
  DepthMetrics all, background, object;
  /// The object pixels by ObjectMotion (images = 0 where the data does not say how objects move).
  DepthMetrics parked, moving, with_camera;
  std::int64_t images = 0;
  OdometryMetrics odometry;  ///< filled by the Ego-PoseNet's evaluation, where the data has poses
};

/// OdometryMetrics of predicted relative poses pred[q] (P_{i->i+1}, N_q - 1 of them) against the
/// ground-truth trajectories gt[q] (N_q camera-to-world poses). std::invalid_argument on a count mismatch.
inline OdometryMetrics odometry_metrics(const std::vector<eval::Trajectory>& gt,
                                        const std::vector<std::vector<eval::PoseVector>>& pred) {
  if (gt.size() != pred.size())
    throw std::invalid_argument("odometry_metrics: arguments 'gt' and 'pred' must hold as many sequences, got " +
                                std::to_string(gt.size()) + " and " + std::to_string(pred.size()));
  OdometryMetrics m;
  std::vector<eval::Trajectory> g, p, f;
  for (std::size_t q = 0; q < gt.size(); ++q) {
    if (gt[q].size() < 3) continue;
    if (pred[q].size() + 1 != gt[q].size())
      throw std::invalid_argument("odometry_metrics: sequence " + std::to_string(q) + " has " + std::to_string(gt[q].size()) +
                                  " poses but " + std::to_string(pred[q].size()) + " relative poses (expected one fewer)");
    g.push_back(gt[q]);
    p.push_back(eval::trajectory_from_relative(pred[q], gt[q].front()));
    eval::PoseVector forward;
    forward << 0, 0, -1, 0, 0, 0;
    f.push_back(eval::trajectory_from_relative(std::vector<eval::PoseVector>(pred[q].size(), forward)));
    m.frames += static_cast<std::int64_t>(gt[q].size());
    try {
      const eval::AteResult a = eval::absolute_trajectory_error(g.back(), p.back(), {eval::Alignment::sim3});
      m.ate_rmse += a.stats.rmse;
      m.ate_scale += a.alignment.s;
      m.ate_sequences += 1;
    } catch (const std::invalid_argument&) {  // collinear ground truth or prediction: no Sim(3) ATE
    }
  }
  m.sequences = static_cast<std::int64_t>(g.size());
  if (g.empty()) return m;
  m.evaluated = true;
  if (m.ate_sequences > 0) {
    m.ate_rmse /= static_cast<double>(m.ate_sequences);
    m.ate_scale /= static_cast<double>(m.ate_sequences);
  }
  eval::SnippetAteOptions o;
  o.length = 3;
  const eval::SnippetAteResult s3 = eval::snippet_ate(g, p, o);
  m.snippet3_mean = s3.mean, m.snippet3_std = s3.std, m.snippets3 = s3.snippets;
  m.forward_snippet3_mean = eval::snippet_ate(g, f, o).mean;
  o.length = 5;
  try {
    const eval::SnippetAteResult s5 = eval::snippet_ate(g, p, o);
    m.snippet5_mean = s5.mean, m.snippet5_std = s5.std, m.snippets5 = s5.snippets;
    m.forward_snippet5_mean = eval::snippet_ate(g, f, o).mean;
  } catch (const std::invalid_argument&) {  // every sequence shorter than 5 frames
  }
  return m;
}

inline std::string format_odometry(const OdometryMetrics& m) {
  if (!m.evaluated) return "";
  char buf[600];
  std::snprintf(buf, sizeof buf,
                "Ego-PoseNet, %lld held-out sequences (%lld frames): snippet ATE 3 frames %.4f +- %.4f m (%lld), "
                "5 frames %.4f +- %.4f m (%lld); Sim(3) ATE %.4f m (scale %.4g, %lld sequences)\n"
                "   (a constant forward motion scores snippet ATE %.4f m (3 frames), %.4f m (5 frames))\n",
                static_cast<long long>(m.sequences), static_cast<long long>(m.frames), m.snippet3_mean, m.snippet3_std,
                static_cast<long long>(m.snippets3), m.snippet5_mean, m.snippet5_std, static_cast<long long>(m.snippets5),
                m.ate_rmse, m.ate_scale, static_cast<long long>(m.ate_sequences), m.forward_snippet3_mean,
                m.forward_snippet5_mean);
  return buf;
}

inline std::string odometry_json(const OdometryMetrics& m) {
  char buf[500];
  std::snprintf(buf, sizeof buf,
                "{\"evaluated\": %s, \"sequences\": %lld, \"frames\": %lld, \"snippet_ate_3\": {\"mean\": %.6g, \"std\": %.6g, "
                "\"snippets\": %lld}, \"snippet_ate_5\": {\"mean\": %.6g, \"std\": %.6g, \"snippets\": %lld}, "
                "\"ate_sim3\": {\"rmse\": %.6g, \"scale\": %.6g, \"sequences\": %lld}, "
                "\"constant_forward\": {\"snippet_ate_3\": %.6g, \"snippet_ate_5\": %.6g}}",
                m.evaluated ? "true" : "false", static_cast<long long>(m.sequences), static_cast<long long>(m.frames),
                m.snippet3_mean, m.snippet3_std, static_cast<long long>(m.snippets3), m.snippet5_mean, m.snippet5_std,
                static_cast<long long>(m.snippets5), m.ate_rmse, m.ate_scale, static_cast<long long>(m.ate_sequences),
                m.forward_snippet3_mean, m.forward_snippet5_mean);
  return buf;
}

/// The library's options for the application's frames (see the file comment).
inline eval::DepthEvalOptions depth_eval_options(double min_depth = 1e-3, double max_depth = 80.0) {
  eval::DepthEvalOptions o;
  o.min_depth = min_depth;
  o.max_depth = max_depth;
  o.crop = eval::DepthCrop::none;
  return o;
}

/// Accumulates images; see the file comment.
class DepthEvaluator {
 public:
  explicit DepthEvaluator(double min_depth = 1e-3, double max_depth = 80.0)
      : ev_(checked(min_depth, max_depth), {"background", "object", "parked", "moving", "with_camera"}) {}

  /// One image of n pixels: predicted depth, ground-truth depth, an optional object mask
  /// (non-zero = instance pixel; null: every pixel is background) and optional per-pixel
  /// ObjectMotion labels, read at object pixels (null: unknown). Non-finite or non-positive
  /// predictions at valid pixels and labels above 3 are an error (std::invalid_argument).
  /// Returns the median scale.
  double add(const float* pred, const float* gt, const float* object_mask, std::int64_t n,
             const std::uint8_t* motion = nullptr) {
    if (n <= 0) throw std::invalid_argument("DepthEvaluator::add: argument 'n' must be positive");
    const std::size_t N = static_cast<std::size_t>(n);
    // Subset masks: background, object, parked, moving, with the camera.
    std::vector<float> m[5];
    for (auto& v : m) v.assign(N, 0.0f);
    for (std::size_t i = 0; i < N; ++i) {
      const bool is_object = object_mask != nullptr && object_mask[i] != 0.0f;
      const std::uint8_t label = is_object && motion != nullptr ? motion[i] : 0;
      if (label > static_cast<std::uint8_t>(ObjectMotion::with_camera))
        throw std::invalid_argument("DepthEvaluator::add: argument 'motion' must hold labels 0..3 (ObjectMotion), got " +
                                    std::to_string(int(label)) + " at pixel " + std::to_string(i));
      m[is_object ? 1 : 0][i] = 1.0f;
      if (label > 0) m[1 + label][i] = 1.0f;
    }
    using View = TensorView<const float, 2>;
    std::vector<View> masks;
    for (int k = 0; k < 5; ++k) masks.push_back(k < 2 || motion != nullptr ? View(m[k].data(), {1, n}) : View());
    return ev_.add<float>(View(pred, {1, n}), View(gt, {1, n}), masks);
  }

  EvalResult result() const {
    const eval::DepthEvalResult r = ev_.result();
    return {r.all, r.subsets[0].second, r.subsets[1].second, r.subsets[2].second, r.subsets[3].second,
            r.subsets[4].second, r.images, OdometryMetrics()};
  }

 private:
  static eval::DepthEvalOptions checked(double min_depth, double max_depth) {
    if (!(min_depth > 0) || !(max_depth > min_depth))
      throw std::invalid_argument("DepthEvaluator: need 0 < min_depth < max_depth, got " + std::to_string(min_depth) +
                                  ", " + std::to_string(max_depth));
    return depth_eval_options(min_depth, max_depth);
  }
  eval::DepthEvaluator ev_;
};

inline std::string format_metrics_table(const EvalResult& r) {
  std::vector<std::pair<std::string, DepthMetrics>> rows = {{"all", r.all}, {"background", r.background}, {"object", r.object}};
  if (r.parked.images > 0) rows.emplace_back(" parked", r.parked);
  if (r.moving.images > 0) rows.emplace_back(" moving", r.moving);
  if (r.with_camera.images > 0) rows.emplace_back(" w/ camera", r.with_camera);
  return eval::format_depth_table(rows) + format_odometry(r.odometry);
}

inline std::string metrics_json(const DepthMetrics& m) { return eval::depth_metrics_json(m); }

inline std::string eval_json(const EvalResult& r) {
  return "{\"all\": " + metrics_json(r.all) + ", \"background\": " + metrics_json(r.background) +
         ", \"object\": " + metrics_json(r.object) + ", \"parked\": " + metrics_json(r.parked) +
         ", \"moving\": " + metrics_json(r.moving) + ", \"with_camera\": " + metrics_json(r.with_camera) +
         ", \"images\": " + std::to_string(r.images) + ", \"odometry\": " + odometry_json(r.odometry) + "}";
}

}  // namespace insta_dm::train
