// insta_dm/losses/smoothness.hpp: L_s, the edge-aware depth smoothness of paper eq. 21 (paper or
// reference form, Options::smoothness). Normalisations and gradient conventions: losses/common.hpp.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <type_traits>

#include "../detail/check.hpp"
#include "../detail/vector_math.hpp"
#include "../options.hpp"
#include "../parallel.hpp"
#include "../tensor.hpp"
#include "common.hpp"

INSTA_DM_SIMD_WARNINGS_OFF

namespace insta_dm {

/// The reference's epsilon in the mean normalisation of the depth in L_s: D / (mean(D) + 1e-7).
constexpr double kSmoothnessMeanEpsilon = 1e-7;

namespace detail {

/// exp(-mean_c |I(y, x) - I(y2, x2)|): the edge weight between a pixel and its left or upper
/// neighbour (scalar form, kept for callers; the kernels use edge_weights_row).
template <class T>
T edge_weight(const TensorView<const T, 4>& I, Index b, Index y, Index x, Index y2, Index x2, Index C) {
  using std::abs;
  T s = T(0);
  for (Index c = 0; c < C; ++c) s += abs(I(b, c, y, x) - I(b, c, y2, x2));
  return exp_nonpositive(-s / T(C));
}

/// The edge weights of row y of image b for the pixels [x0, x0 + n): wx[j] between (y, x) and
/// (y, x - 1) (0 at x = 0), wy[j] between (y, x) and (y - 1, x) (0 at y = 0), x = x0 + j; the same
/// values as edge_weight, computed a row at a time so that the loops vectorise.
template <class T>
void edge_weights_row(const TensorView<const T, 4>& I, Index b, Index y, Index x0, Index n, Index C, T* wx, T* wy) {
  using std::abs;
  const Index sy = I.stride(2), sx = I.stride(3);
  for (Index j = 0; j < n; ++j) wx[j] = wy[j] = T(0);
  const Index j0 = x0 == 0 ? 1 : 0;  // x = 0 has no left neighbour
  for (Index c = 0; c < C; ++c) {
    const T* p = &I(b, c, y, x0);
    INSTA_DM_OMP(simd)
    for (Index j = j0; j < n; ++j) wx[j] += abs(p[j * sx] - p[(j - 1) * sx]);
    if (y > 0) {
      INSTA_DM_OMP(simd)
      for (Index j = 0; j < n; ++j) wy[j] += abs(p[j * sx] - p[j * sx - sy]);
    }
  }
  INSTA_DM_OMP(simd)
  for (Index j = 0; j < n; ++j) wx[j] = exp_nonpositive(-wx[j] / T(C));
  if (x0 == 0) wx[0] = T(0);
  if (y > 0) {
    INSTA_DM_OMP(simd)
    for (Index j = 0; j < n; ++j) wy[j] = exp_nonpositive(-wy[j] / T(C));
  }
}

/// Pixels per chunk of edge_weights_row in the forward (stack buffers).
constexpr Index kEdgeChunk = 256;

template <class T>
std::array<Index, 4> check_smoothness_inputs(const char* fn, const TensorView<const T, 4>& depth,
                                             const TensorView<const T, 4>& image) {
  const auto dims = check_nonempty_image(fn, "image", image);
  check_shape(fn, "depth", depth, {dims[0], 1, dims[2], dims[3]});
  return dims;
}

/// Per image b: 1 / (mean(D_b) + 1e-7) (reference form) or 1 (paper form), into ws.totals[b].
template <class T>
void smoothness_scales(const TensorView<const T, 4>& depth, LossWorkspace<T>& ws, const Options& opt) {
  const Index B = depth.size(0), H = depth.size(2), W = depth.size(3);
  ws.totals.assign(static_cast<std::size_t>(B), 1.0);
  if (opt.smoothness != SmoothnessForm::reference) return;
  mask_sum(depth, ws.row_sums);  // per-row sums of D
  for (Index b = 0; b < B; ++b) {
    double s;
    sum_rows(ws.row_sums, b * H, H, 1, &s);
    ws.totals[static_cast<std::size_t>(b)] = 1.0 / (s / double(H * W) + kSmoothnessMeanEpsilon);
  }
}

}  // namespace detail

/// L_s of eq. 21 for depth D (B, 1, H, W) and image I (B, C, H, W). With the backward differences
/// dx D(y, x) = D(y, x) - D(y, x-1) (x >= 1), dy D(y, x) = D(y, x) - D(y-1, x) (y >= 1) and the
/// edge weights w_x = exp(-mean_c |dx I_c|), w_y = exp(-mean_c |dy I_c|), as a mean over the
/// B H W pixels (the first column has no dx term and the first row no dy term: "zeroed"):
///   paper:      sum (w_x dx D)^2 + (w_y dy D)^2                      / (B H W)
///   reference:  sum w_x |dx D'| + w_y |dy D'|,  D' = D / (mean(D) + 1e-7) per image,  / (B H W)
/// Selected by Options::smoothness. The image is data (no gradient).
template <class T>
double smoothness_loss(const TensorView<const T, 4>& depth, const TensorView<const T, 4>& image,
                       LossWorkspace<T>& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "smoothness_loss: T must be float or double");
  constexpr const char* fn = "smoothness_loss";
  const auto dims = detail::check_smoothness_inputs(fn, depth, image);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::smoothness_scales(depth, ws, opt);
  const bool paper = opt.smoothness == SmoothnessForm::paper;
  ws.row_sums.resize(static_cast<std::size_t>(B * H));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    using std::abs;
    const Index b = r / H, y = r % H;
    const T scale = static_cast<T>(ws.totals[static_cast<std::size_t>(b)]);
    double acc = 0;
    T wx[detail::kEdgeChunk], wy[detail::kEdgeChunk];
    for (Index x0 = 0; x0 < W; x0 += detail::kEdgeChunk) {
      const Index n = std::min(detail::kEdgeChunk, W - x0);
      detail::edge_weights_row(image, b, y, x0, n, C, wx, wy);
      for (Index j = 0; j < n; ++j) {
        const Index x = x0 + j;
        const T d = depth(b, 0, y, x);
        if (x > 0) {
          const T w = wx[j];
          const T g = (d - depth(b, 0, y, x - 1)) * scale;
          acc += paper ? double(w * g) * double(w * g) : double(w * abs(g));
        }
        if (y > 0) {
          const T w = wy[j];
          const T g = (d - depth(b, 0, y - 1, x)) * scale;
          acc += paper ? double(w * g) * double(w * g) : double(w * abs(g));
        }
      }
    }
    ws.row_sums[static_cast<std::size_t>(r)] = acc;
  }
  double total;
  detail::sum_rows(ws.row_sums, 0, B * H, 1, &total);
  return total / double(B * H * W);
}

/// The backward of smoothness_loss: dL_s/dD (B, 1, H, W), including, in the reference form, the
/// gradient through the mean normalisation. |.| has gradient sign with sign(0) = 0.
template <class T>
void smoothness_loss_backward(const TensorView<const T, 4>& depth, const TensorView<const T, 4>& image, T grad_loss,
                              const TensorView<T, 4>& grad_depth, LossWorkspace<T>& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "smoothness_loss_backward: T must be float or double");
  constexpr const char* fn = "smoothness_loss_backward";
  const auto dims = detail::check_smoothness_inputs(fn, depth, image);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::check_optional_shape(fn, "grad_depth", grad_depth, {B, 1, H, W});
  if (!grad_depth.defined()) return;
  detail::smoothness_scales(depth, ws, opt);
  const bool paper = opt.smoothness == SmoothnessForm::paper;
  // 1. Edge weights, computed once: wx(y, x) between (y, x) and (y, x-1), wy between (y, x), (y-1, x).
  const Index n = B * H * W;
  ws.edge.resize(static_cast<std::size_t>(2 * n));
  T* const wx = ws.edge.data();
  T* const wy = wx + n;
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) detail::edge_weights_row(image, r / H, r % H, 0, W, C, wx + r * W, wy + r * W);
  // 2. The gradient with respect to D' (reference) or D (paper), gathered per pixel from the (up to)
  // four differences it takes part in; in the reference form also sum_x dL/dD' D per row.
  const T inv_n = static_cast<T>(double(grad_loss) / double(n));
  ws.row_sums.resize(static_cast<std::size_t>(B * H));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    const T scale = static_cast<T>(ws.totals[static_cast<std::size_t>(b)]);
    double acc = 0;
    for (Index x = 0; x < W; ++x) {
      const Index i = r * W + x;
      const T d = depth(b, 0, y, x);
      // term(w, diff): d/d(diff) of the pixel's contribution, diff = (later - earlier) * scale
      const auto term = [&](T w, T diff) {
        return paper ? T(2) * w * w * diff : w * detail::sign(diff);
      };
      T g = T(0);
      if (x > 0) g += term(wx[i], (d - depth(b, 0, y, x - 1)) * scale);
      if (x + 1 < W) g -= term(wx[i + 1], (depth(b, 0, y, x + 1) - d) * scale);
      if (y > 0) g += term(wy[i], (d - depth(b, 0, y - 1, x)) * scale);
      if (y + 1 < H) g -= term(wy[i + W], (depth(b, 0, y + 1, x) - d) * scale);
      g *= inv_n;  // dL/dD' (reference) or dL/dD (paper, scale = 1)
      grad_depth(b, 0, y, x) = g;
      if (!paper) acc += double(g) * double(d);
    }
    ws.row_sums[static_cast<std::size_t>(r)] = acc;
  }
  if (paper) return;
  // 3. D' = D s, s = 1 / (mean(D) + eps):  dL/dD = s dL/dD' - s^2 sum(dL/dD' D) / (H W).
  ws.totals.resize(static_cast<std::size_t>(2 * B));  // [0, B): s, [B, 2B): the constant term
  for (Index b = 0; b < B; ++b) {
    double sum;
    detail::sum_rows(ws.row_sums, b * H, H, 1, &sum);
    const double s = ws.totals[static_cast<std::size_t>(b)];
    ws.totals[static_cast<std::size_t>(B + b)] = -s * s * sum / double(H * W);
  }
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    const T s = static_cast<T>(ws.totals[static_cast<std::size_t>(b)]);
    const T c = static_cast<T>(ws.totals[static_cast<std::size_t>(B + b)]);
    for (Index x = 0; x < W; ++x) grad_depth(b, 0, y, x) = s * grad_depth(b, 0, y, x) + c;
  }
}

}  // namespace insta_dm

INSTA_DM_SIMD_WARNINGS_ON
