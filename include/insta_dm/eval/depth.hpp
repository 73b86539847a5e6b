// insta_dm/eval/depth.hpp: single-view depth metrics, the Eigen et al. protocol of the paper's
// Tables 3 and 4 as SfMLearner's kitti_eval/eval_depth.py computes them (the protocol the paper
// follows, §4.4 "Test setup"), with every choice an option (DepthEvalOptions).
//
// Per image (H, W) of predicted and ground-truth depth Z in metres:
//   1. valid pixels: min_depth < gt < max_depth (1e-3 .. 80 m), inside the crop (Garg by default);
//   2. scale: median(gt) / median(pred) over the valid pixels (numpy's median: the mean of the two
//      middle values for an even count; torch.median, used by some training code, takes the lower
//      one), or a given scale, or none;
//   3. the scaled prediction clamped to [min_depth, max_depth];
//   4. over a subset of the valid pixels (all; or a mask: background, objects, any user mask),
//        AbsRel = mean |p - g| / g        SqRel = mean (p - g)^2 / g
//        RMSE = sqrt(mean (p - g)^2)      RMSE log = sqrt(mean (log p - log g)^2)
//        delta_k = fraction with max(p / g, g / p) < 1.25^k, k = 1, 2, 3;
//        log ratio = median log(p / g): signed, > 0 where the subset is placed too far relative to
//        the image's scale, < 0 too near (not in the paper's tables; it says where an error lies);
//   5. averaged over images (per_image: each metric per image, then the mean over the images with
//      pixels of the subset, as eval_depth.py) or pooled (every pixel of every image counted once;
//      the log ratio stays the mean of the per-image medians, so that no pixel list is kept).
// DepthScaling::batch_first_median reproduces the released training code's validation metric,
// which scales every image of a batch by its first image's median ratio (docs/conventions.md,
// "Pitfalls of the released code"): not a protocol, kept to compare against its logs.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "../detail/check.hpp"
#include "../tensor.hpp"

namespace insta_dm::eval {

/// The seven metrics of the paper's Table 4 over one subset of pixels.
struct DepthMetrics {
  double abs_rel = 0, sq_rel = 0, rmse = 0, rmse_log = 0, a1 = 0, a2 = 0, a3 = 0;
  double log_ratio = 0;     ///< mean over the images of the median of log(p / g) (signed)
  std::int64_t images = 0;  ///< images that had pixels of this subset
  std::int64_t pixels = 0;  ///< pixels of this subset over all images
};

enum class DepthScaling {
  median,              ///< per image, median(gt) / median(pred) (the protocol; default)
  given,               ///< DepthEvalOptions::scale for every image (e.g. a stereo-trained model's 1)
  none,                ///< the prediction as it is (metric depth)
  batch_first_median,  ///< the released code's validation: every image of an add_batch() call
                       ///< scaled by its first image's median ratio (not a protocol)
};

/// The evaluation crops of KITTI, as fractions of the ground truth's height H and width W:
/// rows [int(r0 H), int(r1 H)), columns [int(c0 W), int(c1 W)) (numpy's astype(int32): truncation).
///   garg:  r0 0.40810811, r1 0.99189189, c0 0.03594771, c1 0.96405229 (Garg et al., ECCV 2016;
///          SfMLearner's kitti_eval/eval_depth.py, and monodepth's evaluate_kitti.py --garg_crop)
///   eigen: r0 0.3324324,  r1 0.91351351, c0 0.0359477,  c1 0.96405229 (Eigen et al., NIPS 2014;
///          monodepth's evaluate_kitti.py --eigen_crop)
/// On KITTI's 375 x 1242 the Garg crop keeps rows 153..370 and columns 44..1196.
enum class DepthCrop { none, garg, eigen };

enum class DepthAveraging {
  per_image,  ///< each metric per image, then the mean over images (the protocol; default)
  pooled,     ///< every pixel of every image counted once (RMSE = sqrt of the pooled mean)
};

inline const char* to_string(DepthScaling s) {
  switch (s) {
    case DepthScaling::median: return "median";
    case DepthScaling::given: return "given";
    case DepthScaling::none: return "none";
    case DepthScaling::batch_first_median: return "batch_first_median";
  }
  return "?";
}
inline const char* to_string(DepthCrop c) { return c == DepthCrop::none ? "none" : (c == DepthCrop::garg ? "garg" : "eigen"); }
inline const char* to_string(DepthAveraging a) { return a == DepthAveraging::per_image ? "per_image" : "pooled"; }

inline DepthScaling parse_depth_scaling(const std::string& s) {
  for (DepthScaling v : {DepthScaling::median, DepthScaling::given, DepthScaling::none, DepthScaling::batch_first_median})
    if (s == to_string(v)) return v;
  throw std::invalid_argument("parse_depth_scaling: expected median, given, none or batch_first_median, got '" + s + "'");
}
inline DepthCrop parse_depth_crop(const std::string& s) {
  for (DepthCrop v : {DepthCrop::none, DepthCrop::garg, DepthCrop::eigen})
    if (s == to_string(v)) return v;
  throw std::invalid_argument("parse_depth_crop: expected none, garg or eigen, got '" + s + "'");
}
inline DepthAveraging parse_depth_averaging(const std::string& s) {
  for (DepthAveraging v : {DepthAveraging::per_image, DepthAveraging::pooled})
    if (s == to_string(v)) return v;
  throw std::invalid_argument("parse_depth_averaging: expected per_image or pooled, got '" + s + "'");
}

/// The defaults are the KITTI Eigen-split protocol of SfMLearner's eval_depth.py.
struct DepthEvalOptions {
  double min_depth = 1e-3;  ///< valid ground truth: min_depth < gt < max_depth; the clamp
  double max_depth = 80.0;
  DepthScaling scaling = DepthScaling::median;
  double scale = 1.0;  ///< DepthScaling::given
  DepthCrop crop = DepthCrop::garg;
  DepthAveraging averaging = DepthAveraging::per_image;
  bool clamp = true;  ///< clamp the scaled prediction to [min_depth, max_depth] (eval_depth.py)

  void validate(const char* fn) const {
    if (!(min_depth > 0) || !std::isfinite(min_depth) || !(max_depth > min_depth) || !std::isfinite(max_depth))
      detail::fail(fn, "options need finite 0 < min_depth < max_depth, got min_depth " + std::to_string(min_depth) +
                           ", max_depth " + std::to_string(max_depth));
    if (scaling == DepthScaling::given) detail::check_positive_finite(fn, "scale", scale);
  }
};

/// The rows [r0, r1) and columns [c0, c1) a crop keeps of an H x W image (see DepthCrop).
struct CropWindow {
  Index r0 = 0, r1 = 0, c0 = 0, c1 = 0;
};
inline CropWindow crop_window(DepthCrop crop, Index H, Index W) {
  const auto at = [](double f, Index n) { return static_cast<Index>(f * static_cast<double>(n)); };
  switch (crop) {
    case DepthCrop::garg: return {at(0.40810811, H), at(0.99189189, H), at(0.03594771, W), at(0.96405229, W)};
    case DepthCrop::eigen: return {at(0.3324324, H), at(0.91351351, H), at(0.0359477, W), at(0.96405229, W)};
    case DepthCrop::none: break;
  }
  return {0, H, 0, W};
}

/// numpy's median of v (the mean of the two middle values for an even count); v is reordered.
inline double median(std::vector<double>& v) {
  if (v.empty()) throw std::invalid_argument("median: argument 'v' is empty");
  const std::size_t n = v.size(), h = n / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(h), v.end());
  const double hi = v[h];
  if (n % 2 == 1) return hi;
  const double lo = *std::max_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(h));
  return 0.5 * (lo + hi);
}

/// Sums of the metrics of one subset, per image and pooled.
class DepthMetricSums {
 public:
  /// One image's pixels of the subset (scaled, clamped prediction p and ground truth g > 0).
  void add_image(const std::vector<double>& p, const std::vector<double>& g) {
    if (p.empty()) return;
    double s[7] = {0, 0, 0, 0, 0, 0, 0};  // |d|/g, d^2/g, d^2, dlog^2, a1, a2, a3
    for (std::size_t i = 0; i < p.size(); ++i) {
      const double d = p[i] - g[i], dl = std::log(p[i]) - std::log(g[i]), r = std::max(p[i] / g[i], g[i] / p[i]);
      s[0] += std::abs(d) / g[i];
      s[1] += d * d / g[i];
      s[2] += d * d;
      s[3] += dl * dl;
      s[4] += r < 1.25;
      s[5] += r < 1.25 * 1.25;
      s[6] += r < 1.25 * 1.25 * 1.25;
    }
    std::vector<double> log_ratio(p.size());
    for (std::size_t i = 0; i < p.size(); ++i) log_ratio[i] = std::log(p[i] / g[i]);
    log_ratio_ += median(log_ratio);
    const double n = static_cast<double>(p.size());
    image_[0] += s[0] / n;
    image_[1] += s[1] / n;
    image_[2] += std::sqrt(s[2] / n);
    image_[3] += std::sqrt(s[3] / n);
    for (int k = 4; k < 7; ++k) image_[k] += s[k] / n;
    for (int k = 0; k < 7; ++k) pooled_[k] += s[k];
    images_ += 1;
    pixels_ += static_cast<std::int64_t>(p.size());
  }

  DepthMetrics result(DepthAveraging averaging) const {
    DepthMetrics m;
    m.images = images_;
    m.pixels = pixels_;
    if (images_ == 0) return m;
    m.log_ratio = log_ratio_ / static_cast<double>(images_);
    if (averaging == DepthAveraging::per_image) {
      const double n = static_cast<double>(images_);
      m.abs_rel = image_[0] / n, m.sq_rel = image_[1] / n, m.rmse = image_[2] / n, m.rmse_log = image_[3] / n;
      m.a1 = image_[4] / n, m.a2 = image_[5] / n, m.a3 = image_[6] / n;
    } else {
      const double n = static_cast<double>(pixels_);
      m.abs_rel = pooled_[0] / n, m.sq_rel = pooled_[1] / n, m.rmse = std::sqrt(pooled_[2] / n);
      m.rmse_log = std::sqrt(pooled_[3] / n);
      m.a1 = pooled_[4] / n, m.a2 = pooled_[5] / n, m.a3 = pooled_[6] / n;
    }
    return m;
  }

 private:
  double image_[7] = {0, 0, 0, 0, 0, 0, 0}, pooled_[7] = {0, 0, 0, 0, 0, 0, 0}, log_ratio_ = 0;
  std::int64_t images_ = 0, pixels_ = 0;
};

struct DepthEvalResult {
  DepthMetrics all;                                         ///< every valid pixel
  std::vector<std::pair<std::string, DepthMetrics>> subsets;  ///< in the evaluator's order
  std::int64_t images = 0;                                  ///< images added (with or without valid pixels)
  std::vector<double> scales;                               ///< the scale applied to each image (1 without valid pixels)
  DepthEvalOptions options;                                 ///< what was computed

  /// The metrics of subset `name`; std::invalid_argument if there is none.
  const DepthMetrics& subset(const std::string& name) const {
    for (const auto& s : subsets)
      if (s.first == name) return s.second;
    throw std::invalid_argument("DepthEvalResult::subset: no subset named '" + name + "'");
  }
};

/// Accumulates images; see the file comment. Subsets are named at construction; each image then
/// passes one mask per subset (non-zero = in the subset; an undefined view: no pixel of it).
class DepthEvaluator {
 public:
  explicit DepthEvaluator(const DepthEvalOptions& options = {}, std::vector<std::string> subset_names = {})
      : options_(options), names_(std::move(subset_names)), sums_(names_.size()) {
    options_.validate("DepthEvaluator");
    for (std::size_t i = 0; i < names_.size(); ++i) {
      if (names_[i].empty() || names_[i] == "all" || names_[i].find_first_of("\"\\\n\r\t") != std::string::npos)
        detail::fail("DepthEvaluator", "argument 'subset_names' must hold non-empty names other than 'all', without "
                                       "quotes, backslashes or line breaks, got '" + names_[i] + "'");
      for (std::size_t j = 0; j < i; ++j)
        if (names_[j] == names_[i]) detail::fail("DepthEvaluator", "argument 'subset_names' repeats '" + names_[i] + "'");
    }
  }

  const DepthEvalOptions& options() const { return options_; }
  const std::vector<std::string>& subset_names() const { return names_; }

  /// One image: pred and gt (H, W); masks: one (H, W) view per subset (or none at all).
  /// Non-finite or non-positive predictions at valid pixels are an error. Returns the scale applied.
  template <class T>
  double add(const TensorView<const T, 2>& pred, const TensorView<const T, 2>& gt,
             const std::vector<TensorView<const T, 2>>& masks = {}) {
    const char* fn = "DepthEvaluator::add";
    detail::check_shape(fn, "gt", gt, {detail::kAny, detail::kAny});
    detail::check_shape(fn, "pred", pred, {gt.size(0), gt.size(1)});
    if (!masks.empty() && masks.size() != names_.size())
      detail::fail(fn, "argument 'masks' must hold one mask per subset (" + std::to_string(names_.size()) + "), got " +
                           std::to_string(masks.size()));
    for (std::size_t k = 0; k < masks.size(); ++k)
      detail::check_optional_shape(fn, ("masks[" + std::to_string(k) + "] ('" + names_[k] + "')").c_str(), masks[k],
                                   {gt.size(0), gt.size(1)});
    std::vector<TensorView<const T, 3>> m3;
    for (const auto& m : masks) m3.push_back(m.defined() ? lift(m) : TensorView<const T, 3>());
    return add_impl(fn, lift(pred), lift(gt), m3, 1).front();
  }

  /// B images at once, pred and gt (B, H, W), masks (B, H, W) per subset. The same as B add()
  /// calls except with DepthScaling::batch_first_median. Returns the scales applied.
  template <class T>
  std::vector<double> add_batch(const TensorView<const T, 3>& pred, const TensorView<const T, 3>& gt,
                                const std::vector<TensorView<const T, 3>>& masks = {}) {
    const char* fn = "DepthEvaluator::add_batch";
    detail::check_shape(fn, "gt", gt, {detail::kAny, detail::kAny, detail::kAny});
    return add_impl(fn, pred, gt, masks, gt.size(0));
  }

  DepthEvalResult result() const {
    DepthEvalResult r;
    r.all = all_.result(options_.averaging);
    for (std::size_t i = 0; i < names_.size(); ++i) r.subsets.emplace_back(names_[i], sums_[i].result(options_.averaging));
    r.images = images_;
    r.scales = scales_;
    r.options = options_;
    return r;
  }

 private:
  template <class T>
  static TensorView<const T, 3> lift(const TensorView<const T, 2>& v) {
    if (!v.defined()) return {};
    return TensorView<const T, 3>(v.data(), {1, v.size(0), v.size(1)}, {0, v.stride(0), v.stride(1)});
  }

  template <class T>
  std::vector<double> add_impl(const char* fn, const TensorView<const T, 3>& pred, const TensorView<const T, 3>& gt,
                               const std::vector<TensorView<const T, 3>>& masks, Index B) {
    const Index H = gt.size(1), W = gt.size(2);
    if (B < 1 || H < 1 || W < 1)
      detail::fail(fn, "argument 'gt' must hold at least one pixel, got shape " + shape_string(gt.shape()));
    detail::check_shape(fn, "pred", pred, {B, H, W});
    if (!masks.empty() && masks.size() != names_.size())
      detail::fail(fn, "argument 'masks' must hold one mask per subset (" + std::to_string(names_.size()) + "), got " +
                           std::to_string(masks.size()));
    for (std::size_t k = 0; k < masks.size(); ++k)
      detail::check_optional_shape(fn, ("masks[" + std::to_string(k) + "] ('" + names_[k] + "')").c_str(), masks[k],
                                   {B, H, W});
    const CropWindow c = crop_window(options_.crop, H, W);
    std::vector<double> out;
    double batch_scale = 1.0;
    for (Index b = 0; b < B; ++b) {
      std::vector<double> p, g;
      std::vector<Index> where;  // y * W + x of each valid pixel
      for (Index y = c.r0; y < c.r1; ++y)
        for (Index x = c.c0; x < c.c1; ++x) {
          const double gi = static_cast<double>(gt(b, y, x));
          if (!(gi > options_.min_depth && gi < options_.max_depth)) continue;
          const double pi = static_cast<double>(pred(b, y, x));
          if (!std::isfinite(pi) || !(pi > 0))
            detail::fail(fn, "argument 'pred' must be finite and positive where the ground truth is valid, got " +
                                 std::to_string(pi) + " at (" + std::to_string(b) + ", " + std::to_string(y) + ", " +
                                 std::to_string(x) + ")");
          p.push_back(pi);
          g.push_back(gi);
          where.push_back(y * W + x);
        }
      images_ += 1;
      double scale = 1.0;
      if (!p.empty()) {
        if (options_.scaling == DepthScaling::median ||
            (options_.scaling == DepthScaling::batch_first_median && b == 0)) {
          std::vector<double> tp = p, tg = g;
          scale = median(tg) / median(tp);
          if (b == 0) batch_scale = scale;
        } else if (options_.scaling == DepthScaling::batch_first_median) {
          scale = batch_scale;
        } else if (options_.scaling == DepthScaling::given) {
          scale = options_.scale;
        }
        for (double& v : p) {
          v *= scale;
          if (options_.clamp) v = std::clamp(v, options_.min_depth, options_.max_depth);
        }
      }
      all_.add_image(p, g);
      for (std::size_t k = 0; k < masks.size(); ++k) {
        if (!masks[k].defined()) continue;
        std::vector<double> sp, sg;
        for (std::size_t i = 0; i < p.size(); ++i)
          if (masks[k](b, where[i] / W, where[i] % W) != T(0)) {
            sp.push_back(p[i]);
            sg.push_back(g[i]);
          }
        sums_[k].add_image(sp, sg);
      }
      scales_.push_back(scale);
      out.push_back(scale);
    }
    return out;
  }

  DepthEvalOptions options_;
  std::vector<std::string> names_;
  DepthMetricSums all_;
  std::vector<DepthMetricSums> sums_;
  std::int64_t images_ = 0;
  std::vector<double> scales_;
};

// ------------------------------------------------------------------------------------------------
// Output

/// A fixed-width table, one row per (name, metrics); rows without images are skipped when
/// `skip_empty`.
inline std::string format_depth_table(const std::vector<std::pair<std::string, DepthMetrics>>& rows,
                                      bool skip_empty = false) {
  std::ostringstream os;
  char buf[256];
  std::snprintf(buf, sizeof buf, "%-11s %8s %8s %8s %9s %8s %8s %8s %9s\n", "pixels", "AbsRel", "SqRel", "RMSE",
                "RMSE log", "d<1.25", "d<1.25^2", "d<1.25^3", "images");
  os << buf;
  for (const auto& [name, m] : rows) {
    if (skip_empty && m.images == 0) continue;
    std::snprintf(buf, sizeof buf, "%-11s %8.4f %8.4f %8.3f %9.4f %8.4f %8.4f %8.4f %9lld\n", name.c_str(), m.abs_rel,
                  m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3, static_cast<long long>(m.images));
    os << buf;
  }
  return os.str();
}

/// The result's rows: "all", then the subsets.
inline std::string format_depth_table(const DepthEvalResult& r) {
  std::vector<std::pair<std::string, DepthMetrics>> rows = {{"all", r.all}};
  rows.insert(rows.end(), r.subsets.begin(), r.subsets.end());
  return format_depth_table(rows);
}

inline std::string depth_metrics_json(const DepthMetrics& m) {
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "{\"abs_rel\": %.6g, \"sq_rel\": %.6g, \"rmse\": %.6g, \"rmse_log\": %.6g, \"a1\": %.6g, \"a2\": %.6g, "
                "\"a3\": %.6g, \"log_ratio\": %.6g, \"images\": %lld, \"pixels\": %lld}",
                m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3, m.log_ratio, static_cast<long long>(m.images),
                static_cast<long long>(m.pixels));
  return buf;
}

inline std::string depth_options_json(const DepthEvalOptions& o) {
  char buf[400];
  std::snprintf(buf, sizeof buf,
                "{\"min_depth\": %.6g, \"max_depth\": %.6g, \"scaling\": \"%s\", \"scale\": %.6g, \"crop\": \"%s\", "
                "\"averaging\": \"%s\", \"clamp\": %s}",
                o.min_depth, o.max_depth, to_string(o.scaling), o.scale, to_string(o.crop), to_string(o.averaging),
                o.clamp ? "true" : "false");
  return buf;
}

/// {"options": ..., "images": n, "all": {...}, "subsets": {"name": {...}, ...}}
inline std::string depth_result_json(const DepthEvalResult& r) {
  std::string s = "{\"options\": " + depth_options_json(r.options) + ", \"images\": " + std::to_string(r.images) +
                  ", \"all\": " + depth_metrics_json(r.all) + ", \"subsets\": {";
  for (std::size_t i = 0; i < r.subsets.size(); ++i)
    s += (i ? ", \"" : "\"") + r.subsets[i].first + "\": " + depth_metrics_json(r.subsets[i].second);
  return s + "}}";
}

}  // namespace insta_dm::eval
