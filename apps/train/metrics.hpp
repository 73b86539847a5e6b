// apps/train/metrics.hpp: the depth metrics of the paper's Tables 1 and 2 (the Eigen et al.
// protocol as the SfMLearner / SC-SfMLearner evaluation code computes them), free of LibTorch.
//
// Per image: valid pixels are those with min_depth < gt < max_depth (the 80 m cap); the prediction
// is scaled by median(gt) / median(pred) over the valid pixels of the whole image (per-image median
// scaling, never one batch-wide scale), then clamped to [min_depth, max_depth]. Then, over a subset
// of the valid pixels,
//   AbsRel = mean |p - g| / g        SqRel = mean (p - g)^2 / g
//   RMSE = sqrt(mean (p - g)^2)      RMSE log = sqrt(mean (log p - log g)^2)
//   delta_k = fraction with max(p / g, g / p) < 1.25^k, k = 1, 2, 3.
// The subsets are all valid pixels, background pixels (no instance) and object pixels (any
// instance), as in Table 1, and, where the data says how each object moves (the synthetic
// scenes' objects.txt), the object pixels split by motion: parked, moving, and moving with the
// camera (the paper's "infinite depth" case: such objects look static in the image). Each metric is
// averaged over images (an image without pixels of a subset does not count for that subset).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace insta_dm::train {

struct DepthMetrics {
  double abs_rel = 0, sq_rel = 0, rmse = 0, rmse_log = 0, a1 = 0, a2 = 0, a3 = 0;
  std::int64_t images = 0;  ///< images that had pixels of this subset
  std::int64_t pixels = 0;
};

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

/// Sums of per-image metrics of one subset.
class MetricSums {
 public:
  void add_image(const std::vector<double>& pred, const std::vector<double>& gt) {
    if (pred.empty()) return;
    double abs_rel = 0, sq_rel = 0, se = 0, sle = 0, a1 = 0, a2 = 0, a3 = 0;
    for (std::size_t i = 0; i < pred.size(); ++i) {
      const double p = pred[i], g = gt[i], d = p - g;
      abs_rel += std::abs(d) / g;
      sq_rel += d * d / g;
      se += d * d;
      const double dl = std::log(p) - std::log(g);
      sle += dl * dl;
      const double r = std::max(p / g, g / p);
      a1 += r < 1.25;
      a2 += r < 1.25 * 1.25;
      a3 += r < 1.25 * 1.25 * 1.25;
    }
    const double n = static_cast<double>(pred.size());
    m_.abs_rel += abs_rel / n;
    m_.sq_rel += sq_rel / n;
    m_.rmse += std::sqrt(se / n);
    m_.rmse_log += std::sqrt(sle / n);
    m_.a1 += a1 / n;
    m_.a2 += a2 / n;
    m_.a3 += a3 / n;
    m_.images += 1;
    m_.pixels += static_cast<std::int64_t>(pred.size());
  }
  DepthMetrics mean() const {
    DepthMetrics r = m_;
    if (r.images > 0) {
      const double n = static_cast<double>(r.images);
      r.abs_rel /= n;
      r.sq_rel /= n;
      r.rmse /= n;
      r.rmse_log /= n;
      r.a1 /= n;
      r.a2 /= n;
      r.a3 /= n;
    }
    return r;
  }

 private:
  DepthMetrics m_;
};

/// The median of v (the mean of the two middle values for an even count); v is reordered.
inline double median(std::vector<double>& v) {
  if (v.empty()) throw std::invalid_argument("median: empty input");
  const std::size_t n = v.size(), h = n / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(h), v.end());
  const double hi = v[h];
  if (n % 2 == 1) return hi;
  const double lo = *std::max_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(h));
  return 0.5 * (lo + hi);
}

/// Accumulates images; see the file comment.
class DepthEvaluator {
 public:
  explicit DepthEvaluator(double min_depth = 1e-3, double max_depth = 80.0) : min_(min_depth), max_(max_depth) {
    if (!(min_depth > 0) || !(max_depth > min_depth))
      throw std::invalid_argument("DepthEvaluator: need 0 < min_depth < max_depth, got " + std::to_string(min_depth) +
                                  ", " + std::to_string(max_depth));
  }

  /// One image of n pixels: predicted depth, ground-truth depth, an optional object mask
  /// (non-zero = instance pixel; null: every pixel is background) and optional per-pixel
  /// ObjectMotion labels, read at object pixels (null: unknown). Non-finite or non-positive
  /// predictions at valid pixels and labels above 3 are an error (std::invalid_argument).
  /// Returns the median scale.
  double add(const float* pred, const float* gt, const float* object_mask, std::int64_t n,
             const std::uint8_t* motion = nullptr) {
    if (n <= 0) throw std::invalid_argument("DepthEvaluator::add: argument 'n' must be positive");
    std::vector<double> p, g;
    std::vector<std::uint8_t> obj;  // 0: background, 1 + ObjectMotion: object
    for (std::int64_t i = 0; i < n; ++i) {
      const double gi = gt[i];
      if (!(gi > min_ && gi < max_)) continue;
      const double pi = pred[i];
      if (!std::isfinite(pi) || !(pi > 0))
        throw std::invalid_argument("DepthEvaluator::add: prediction must be finite and positive, got " +
                                    std::to_string(pi) + " at pixel " + std::to_string(i));
      const bool is_object = object_mask != nullptr && object_mask[i] != 0.0f;
      const std::uint8_t m = is_object && motion != nullptr ? motion[i] : 0;
      if (m > static_cast<std::uint8_t>(ObjectMotion::with_camera))
        throw std::invalid_argument("DepthEvaluator::add: argument 'motion' must hold labels 0..3 (ObjectMotion), got " +
                                    std::to_string(int(m)) + " at pixel " + std::to_string(i));
      p.push_back(pi);
      g.push_back(gi);
      obj.push_back(is_object ? static_cast<std::uint8_t>(1 + m) : 0);
    }
    images_ += 1;
    if (p.empty()) return 1.0;
    std::vector<double> tp = p, tg = g;
    const double scale = median(tg) / median(tp);
    for (double& v : p) v = std::clamp(v * scale, min_, max_);
    all_.add_image(p, g);
    // Subsets: 0 background, 1 object, 2 + (ObjectMotion - 1) parked / moving / with the camera.
    std::vector<double> sp[5], sg[5];
    for (std::size_t i = 0; i < p.size(); ++i) {
      const int label = obj[i];
      const int first = label == 0 ? 0 : 1;
      sp[first].push_back(p[i]);
      sg[first].push_back(g[i]);
      if (label >= 2) {
        sp[label].push_back(p[i]);
        sg[label].push_back(g[i]);
      }
    }
    background_.add_image(sp[0], sg[0]);
    object_.add_image(sp[1], sg[1]);
    parked_.add_image(sp[2], sg[2]);
    moving_.add_image(sp[3], sg[3]);
    with_camera_.add_image(sp[4], sg[4]);
    return scale;
  }

  EvalResult result() const {
    return {all_.mean(), background_.mean(), object_.mean(), parked_.mean(), moving_.mean(), with_camera_.mean(),
            images_};
  }

 private:
  double min_, max_;
  MetricSums all_, background_, object_, parked_, moving_, with_camera_;
  std::int64_t images_ = 0;
};

inline std::string format_metrics_table(const EvalResult& r) {
  std::ostringstream os;
  char buf[256];
  std::snprintf(buf, sizeof buf, "%-11s %8s %8s %8s %9s %8s %8s %8s %9s\n", "pixels", "AbsRel", "SqRel", "RMSE",
                "RMSE log", "d<1.25", "d<1.25^2", "d<1.25^3", "images");
  os << buf;
  const auto row = [&](const char* name, const DepthMetrics& m) {
    std::snprintf(buf, sizeof buf, "%-11s %8.4f %8.4f %8.3f %9.4f %8.4f %8.4f %8.4f %9lld\n", name, m.abs_rel, m.sq_rel,
                  m.rmse, m.rmse_log, m.a1, m.a2, m.a3, static_cast<long long>(m.images));
    os << buf;
  };
  row("all", r.all);
  row("background", r.background);
  row("object", r.object);
  if (r.parked.images > 0) row(" parked", r.parked);
  if (r.moving.images > 0) row(" moving", r.moving);
  if (r.with_camera.images > 0) row(" w/ camera", r.with_camera);
  return os.str();
}

inline std::string metrics_json(const DepthMetrics& m) {
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "{\"abs_rel\": %.6g, \"sq_rel\": %.6g, \"rmse\": %.6g, \"rmse_log\": %.6g, \"a1\": %.6g, \"a2\": %.6g, "
                "\"a3\": %.6g, \"images\": %lld, \"pixels\": %lld}",
                m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3, static_cast<long long>(m.images),
                static_cast<long long>(m.pixels));
  return buf;
}

inline std::string eval_json(const EvalResult& r) {
  return "{\"all\": " + metrics_json(r.all) + ", \"background\": " + metrics_json(r.background) +
         ", \"object\": " + metrics_json(r.object) + ", \"parked\": " + metrics_json(r.parked) +
         ", \"moving\": " + metrics_json(r.moving) + ", \"with_camera\": " + metrics_json(r.with_camera) +
         ", \"images\": " + std::to_string(r.images) + "}";
}

}  // namespace insta_dm::train
