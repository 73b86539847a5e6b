// examples/train/metrics.hpp: the depth metrics of the paper's Tables 1 and 2 (the Eigen et al.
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
// instance), as in Table 1. Each metric is averaged over images (an image without pixels of a
// subset does not count for that subset).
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

struct EvalResult {
  DepthMetrics all, background, object;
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

  /// One image of n pixels: predicted depth, ground-truth depth, and an optional object mask
  /// (non-zero = instance pixel; null: every pixel is background). Non-finite or non-positive
  /// predictions at valid pixels are an error (std::invalid_argument). Returns the median scale.
  double add(const float* pred, const float* gt, const float* object_mask, std::int64_t n) {
    if (n <= 0) throw std::invalid_argument("DepthEvaluator::add: argument 'n' must be positive");
    std::vector<double> p, g;
    std::vector<char> obj;
    for (std::int64_t i = 0; i < n; ++i) {
      const double gi = gt[i];
      if (!(gi > min_ && gi < max_)) continue;
      const double pi = pred[i];
      if (!std::isfinite(pi) || !(pi > 0))
        throw std::invalid_argument("DepthEvaluator::add: prediction must be finite and positive, got " +
                                    std::to_string(pi) + " at pixel " + std::to_string(i));
      p.push_back(pi);
      g.push_back(gi);
      obj.push_back(object_mask != nullptr && object_mask[i] != 0.0f);
    }
    images_ += 1;
    if (p.empty()) return 1.0;
    std::vector<double> tp = p, tg = g;
    const double scale = median(tg) / median(tp);
    for (double& v : p) v = std::clamp(v * scale, min_, max_);
    all_.add_image(p, g);
    std::vector<double> pb, gb, po, go;
    for (std::size_t i = 0; i < p.size(); ++i) {
      (obj[i] ? po : pb).push_back(p[i]);
      (obj[i] ? go : gb).push_back(g[i]);
    }
    background_.add_image(pb, gb);
    object_.add_image(po, go);
    return scale;
  }

  EvalResult result() const { return {all_.mean(), background_.mean(), object_.mean(), images_}; }

 private:
  double min_, max_;
  MetricSums all_, background_, object_;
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
         ", \"object\": " + metrics_json(r.object) + ", \"images\": " + std::to_string(r.images) + "}";
}

}  // namespace insta_dm::train
