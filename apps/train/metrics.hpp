// apps/train/metrics.hpp: the depth metrics of the paper's Tables 1 and 2 on the training
// application's held-out frames, through the library's evaluator (insta_dm/eval/depth.hpp: the
// Eigen et al. protocol, one implementation), with the application's subsets.
//
// Options: the library's defaults (1e-3 .. 80 m, per-image median scaling, clamped, averaged per
// image) except the crop: none, since the held-out frames are the synthetic ones or KITTI-VIS
// frames at the network size, not KITTI's raw ground truth. The subsets are all valid pixels,
// background pixels (no instance) and object pixels (any instance), as in Table 1, and, where the
// data says how each object moves (the synthetic scenes' objects.txt), the object pixels split by
// motion: parked, moving, and moving with the camera (the paper's "infinite depth" case: such
// objects look static in the image). An image without pixels of a subset does not count for it.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include <insta_dm/eval/depth.hpp>

namespace insta_dm::train {

using insta_dm::eval::DepthMetrics;
using insta_dm::eval::median;

/// How an object moves in the world (objects.txt of the synthetic data); per-pixel labels of add().
enum class ObjectMotion : std::uint8_t { unknown = 0, parked = 1, moving = 2, with_camera = 3 };

/// ObjectMotion of an objects.txt motion name ("parked", "moving", "with_camera"); unknown otherwise.
inline ObjectMotion object_motion_from_name(const std::string& name) {
  if (name == "parked") return ObjectMotion::parked;
  if (name == "moving") return ObjectMotion::moving;
  if (name == "with_camera") return ObjectMotion::with_camera;
  return ObjectMotion::unknown;
}

struct EvalResult {
  DepthMetrics all, background, object;
  /// The object pixels by ObjectMotion (images = 0 where the data does not say how objects move).
  DepthMetrics parked, moving, with_camera;
  std::int64_t images = 0;
};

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
            r.subsets[4].second, r.images};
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
  return eval::format_depth_table(rows);
}

inline std::string metrics_json(const DepthMetrics& m) { return eval::depth_metrics_json(m); }

inline std::string eval_json(const EvalResult& r) {
  return "{\"all\": " + metrics_json(r.all) + ", \"background\": " + metrics_json(r.background) +
         ", \"object\": " + metrics_json(r.object) + ", \"parked\": " + metrics_json(r.parked) +
         ", \"moving\": " + metrics_json(r.moving) + ", \"with_camera\": " + metrics_json(r.with_camera) +
         ", \"images\": " + std::to_string(r.images) + "}";
}

}  // namespace insta_dm::train
