// insta_dm/synthetic/segmenter.hpp: per-frame instance masks of a synthetic scene *as an
// off-the-shelf instance segmenter would give them* (the input of the paper's auto-annotation,
// §4.2): no identities (the channels of every frame in a random order), and optionally the
// errors of a real segmenter: small instances dropped, boundaries eroded or dilated, false
// positives, one object split into two masks. The ground truth of the same frame (the renderer's
// instance ids) is kept beside it, for the MOTS evaluation (tracking/mots_metrics.hpp).
//
// Deterministic for a seed (splitmix64, random.hpp).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <string>
#include <vector>

#include "../detail/check.hpp"
#include "../tensor.hpp"
#include "random.hpp"
#include "scene.hpp"

namespace insta_dm::synthetic {

/// The errors of the simulated segmenter (all off by default: exact masks).
struct SegmenterErrors {
  Index min_pixels = 1;              ///< instances with fewer visible pixels are not detected
  double boundary_probability = 0;   ///< per mask: eroded or dilated (either with probability 1/2)
  int boundary_pixels = 1;           ///< ... by this many pixels (3x3 steps)
  double false_positives = 0;        ///< expected false-positive masks per frame (ellipses)
  double split_probability = 0;      ///< per mask of >= 2 columns: split into left and right halves

  /// A one-knob family for experiments: level 0 = exact, 1 = strong errors (instances below 200
  /// pixels missed, 50 % of the boundaries off by one pixel, one false positive per frame, 10 %
  /// of the masks split).
  static SegmenterErrors at_level(double level) {
    SegmenterErrors e;
    e.min_pixels = std::max<Index>(1, static_cast<Index>(std::lround(200.0 * level)));
    e.boundary_probability = 0.5 * level;
    e.boundary_pixels = 1;
    e.false_positives = 1.0 * level;
    e.split_probability = 0.1 * level;
    return e;
  }
};

/// One frame of the simulated segmenter.
struct SegmentedFrame {
  Tensor<float, 3> masks;        ///< (N, H, W) 0/1, random channel order, may overlap after dilation
  std::vector<int> class_ids;    ///< per channel: 1 car, 2 pedestrian (the MOTS classes)
  std::vector<int> source_ids;   ///< per channel: the object it came from, 0 for a false positive
};

/// The MOTS class of a synthetic object (KITTI MOTS: 1 car, 2 pedestrian).
inline int mots_class(ObjectClass c) { return c == ObjectClass::car ? 1 : 2; }

namespace detail {
inline std::vector<std::uint8_t> morph(const std::vector<std::uint8_t>& m, Index H, Index W, bool dilate) {
  std::vector<std::uint8_t> out(m.size(), 0);
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      bool any = false, all = true;
      for (Index dy = -1; dy <= 1; ++dy)
        for (Index dx = -1; dx <= 1; ++dx) {
          const Index yy = y + dy, xx = x + dx;
          const bool v = yy >= 0 && yy < H && xx >= 0 && xx < W && m[static_cast<std::size_t>(yy * W + xx)];
          any = any || v;
          all = all && v;
        }
      out[static_cast<std::size_t>(y * W + x)] = dilate ? any : all;
    }
  return out;
}
}  // namespace detail

/// The segmenter's masks of one frame from its instance-id map (H, W) (0 background, k = object
/// k, scene.objects[k - 1]); `seed` decides the errors and the channel order.
inline SegmentedFrame segment_frame(const Scene& scene, const Tensor<std::int32_t, 2>& instance_ids,
                                    const SegmenterErrors& errors, std::uint64_t seed) {
  constexpr const char* fn = "segment_frame";
  if (errors.min_pixels < 1) insta_dm::detail::fail(fn, "errors.min_pixels must be >= 1, got " + std::to_string(errors.min_pixels));
  if (errors.boundary_pixels < 0)
    insta_dm::detail::fail(fn, "errors.boundary_pixels must be >= 0, got " + std::to_string(errors.boundary_pixels));
  for (double p : {errors.boundary_probability, errors.split_probability})
    if (!(p >= 0 && p <= 1)) insta_dm::detail::fail(fn, "error probabilities must be in [0, 1], got " + std::to_string(p));
  if (!(errors.false_positives >= 0))
    insta_dm::detail::fail(fn, "errors.false_positives must be >= 0, got " + std::to_string(errors.false_positives));
  const Index H = instance_ids.shape()[0], W = instance_ids.shape()[1], N = scene.num_objects();
  Rng rng(seed);
  std::vector<std::vector<std::uint8_t>> masks;
  std::vector<int> cls, src;
  for (Index k = 1; k <= N; ++k) {
    std::vector<std::uint8_t> m(static_cast<std::size_t>(H * W), 0);
    Index area = 0;
    for (Index i = 0; i < H * W; ++i)
      if (instance_ids.data()[i] == k) {
        m[static_cast<std::size_t>(i)] = 1;
        ++area;
      }
    if (area < errors.min_pixels) continue;
    if (rng.bernoulli(errors.boundary_probability)) {
      const bool dilate = rng.bernoulli(0.5);
      for (int s = 0; s < errors.boundary_pixels; ++s) m = detail::morph(m, H, W, dilate);
    }
    const int c = mots_class(scene.objects[static_cast<std::size_t>(k - 1)].object_class);
    // Split at the median column of the mask.
    Index x_lo = W, x_hi = -1;
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x)
        if (m[static_cast<std::size_t>(y * W + x)]) {
          x_lo = std::min(x_lo, x);
          x_hi = std::max(x_hi, x);
        }
    if (x_hi < 0) continue;  // eroded away
    if (x_hi > x_lo && rng.bernoulli(errors.split_probability)) {
      const Index cut = (x_lo + x_hi + 1) / 2;
      std::vector<std::uint8_t> right(m.size(), 0);
      for (Index y = 0; y < H; ++y)
        for (Index x = cut; x < W; ++x) std::swap(right[static_cast<std::size_t>(y * W + x)], m[static_cast<std::size_t>(y * W + x)]);
      masks.push_back(std::move(right));
      cls.push_back(c);
      src.push_back(static_cast<int>(k));
    }
    masks.push_back(std::move(m));
    cls.push_back(c);
    src.push_back(static_cast<int>(k));
  }
  // False positives: a Poisson-like count (the expected value split into whole and fraction).
  Index n_fp = static_cast<Index>(errors.false_positives);
  if (rng.bernoulli(errors.false_positives - double(n_fp))) ++n_fp;
  for (Index f = 0; f < n_fp; ++f) {
    const double cx = rng.uniform(0, double(W - 1)), cy = rng.uniform(0, double(H - 1));
    const double rx = rng.uniform(0.02, 0.08) * double(W), ry = rng.uniform(0.05, 0.2) * double(H);
    std::vector<std::uint8_t> m(static_cast<std::size_t>(H * W), 0);
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        const double dx = (double(x) - cx) / rx, dy = (double(y) - cy) / ry;
        m[static_cast<std::size_t>(y * W + x)] = dx * dx + dy * dy <= 1.0;
      }
    masks.push_back(std::move(m));
    cls.push_back(rng.bernoulli(0.5) ? 1 : 2);
    src.push_back(0);
  }
  // Shuffle the channels (Fisher-Yates).
  std::vector<std::size_t> order(masks.size());
  std::iota(order.begin(), order.end(), std::size_t(0));
  for (std::size_t i = order.size(); i > 1; --i)
    std::swap(order[i - 1], order[static_cast<std::size_t>(rng.integer(0, static_cast<std::int64_t>(i - 1)))]);
  SegmentedFrame out;
  out.masks = Tensor<float, 3>({static_cast<Index>(masks.size()), H, W});
  for (std::size_t i = 0; i < order.size(); ++i) {
    const auto& m = masks[order[i]];
    for (Index p = 0; p < H * W; ++p) out.masks.data()[static_cast<Index>(i) * H * W + p] = m[static_cast<std::size_t>(p)];
    out.class_ids.push_back(cls[order[i]]);
    out.source_ids.push_back(src[order[i]]);
  }
  return out;
}

}  // namespace insta_dm::synthetic
