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

/// The edge weights of one row, from p = &I(b, 0, y, x0) with channel, row and column strides sc, sy,
/// sx (Unit: sx == 1, so that the loops vectorise): wx[j] between x0 + j and its left neighbour
/// (computed for j >= j0 only; wx may be null), wy[j] between x0 + j and the pixel above (wy may be
/// null, never with y = 0). Channel 0 is assigned, not added to 0: the same sums as edge_weight.
template <bool Unit, class T>
INSTA_DM_ALWAYS_INLINE void edge_weights_strided(const T* p, Index sc, Index sy, Index sx_, Index j0, Index n,
                                                 Index C, T* wx, T* wy) {
  using std::abs;
  const Index sx = Unit ? 1 : sx_;
  for (Index c = 0; c < C; ++c) {
    const T* q = p + c * sc;
    if (wx) {
      if (c == 0) {
        INSTA_DM_OMP(simd)
        for (Index j = j0; j < n; ++j) wx[j] = abs(q[j * sx] - q[(j - 1) * sx]);
      } else {
        INSTA_DM_OMP(simd)
        for (Index j = j0; j < n; ++j) wx[j] += abs(q[j * sx] - q[(j - 1) * sx]);
      }
    }
    if (wy) {
      if (c == 0) {
        INSTA_DM_OMP(simd)
        for (Index j = 0; j < n; ++j) wy[j] = abs(q[j * sx] - q[j * sx - sy]);
      } else {
        INSTA_DM_OMP(simd)
        for (Index j = 0; j < n; ++j) wy[j] += abs(q[j * sx] - q[j * sx - sy]);
      }
    }
  }
  if (wx) {
    INSTA_DM_OMP(simd)
    for (Index j = j0; j < n; ++j) wx[j] = exp_nonpositive(-wx[j] / T(C));
  }
  if (wy) {
    INSTA_DM_OMP(simd)
    for (Index j = 0; j < n; ++j) wy[j] = exp_nonpositive(-wy[j] / T(C));
  }
}

/// The edge weights of row y of image b for the pixels [x0, x0 + n): wx[j] between (y, x) and
/// (y, x - 1) (0 at x = 0), wy[j] between (y, x) and (y - 1, x) (0 at y = 0), x = x0 + j; the same
/// values as edge_weight, computed a row at a time so that the loops vectorise.
template <class T>
void edge_weights_row(const TensorView<const T, 4>& I, Index b, Index y, Index x0, Index n, Index C, T* wx, T* wy) {
  const Index j0 = x0 == 0 ? 1 : 0;  // x = 0 has no left neighbour
  const T* p = &I(b, 0, y, x0);
  if (I.stride(3) == 1)
    edge_weights_strided<true>(p, I.stride(1), I.stride(2), 1, j0, n, C, wx, y > 0 ? wy : nullptr);
  else
    edge_weights_strided<false>(p, I.stride(1), I.stride(2), I.stride(3), j0, n, C, wx, y > 0 ? wy : nullptr);
  if (j0 == 1) wx[0] = T(0);
  if (y == 0)
    for (Index j = 0; j < n; ++j) wy[j] = T(0);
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

/// The strides and pointers the L_s row kernel reads and writes (Unit: every column stride is 1).
template <class T>
struct SmoothnessRows {
  TensorView<const T, 4> depth, image;
  TensorView<T, 4> grad;      // undefined: no gradient
  const double* scales;       // per image: 1 / (mean(D) + eps) or 1
  bool paper, loss;           // the form; whether to sum the loss
  T inv_n;                    // grad_loss / (B H W)
};

/// The terms between d and du (row pair (y - 1, y) with step 0, or the pixels (x - 1, x) of one row
/// with d == du and step 1) with weights w, j in [j0, n), diff = (d[j] - du[j - step]) scale: the
/// loss sum (Loss, through the per-pixel buffer e, by lane_sum) and/or t[j] = d(term)/d(diff)
/// (Grad). The same arithmetic on every path (Unit or not), so strided views give the same bits.
template <bool Unit, bool Loss, bool Grad, class T>
INSTA_DM_ALWAYS_INLINE double smoothness_pair(const T* d, const T* du, Index sx_, const T* w, T scale, bool paper,
                                              Index j0, Index n, Index step, T* t, double* e) {
  using std::abs;
  const Index sx = Unit ? 1 : sx_;
  if (paper) {
    INSTA_DM_OMP(simd)
    for (Index j = j0; j < n; ++j) {
      const T g = (d[j * sx] - du[(j - step) * sx]) * scale;
      if (Loss) {
        const T wg = w[j] * g;
        e[j] = double(wg) * double(wg);
      }
      if (Grad) t[j] = T(2) * w[j] * w[j] * g;
    }
  } else {
    INSTA_DM_OMP(simd)
    for (Index j = j0; j < n; ++j) {
      const T g = (d[j * sx] - du[(j - step) * sx]) * scale;
      if (Loss) e[j] = double(w[j] * abs(g));
      if (Grad) t[j] = w[j] * (T(g > T(0)) - T(g < T(0)));  // w sign(g), sign(0) = 0
    }
  }
  return Loss ? lane_sum(e + j0, n - j0) : 0.0;
}

/// Rows [r0, r1) of L_s (r = b H + y): the loss sum of each row into row_sums[2 r] (a.loss) and, with
/// a.grad defined, dL/dD (paper) or dL/dD' (reference) into a.grad and sum_x dL/dD' D into
/// row_sums[2 r + 1]. The weights and terms of the next row's y-differences are carried from row to
/// row (buf: 6 W + 1 values; e: W doubles); they are the same values as when computed afresh, so the results do
/// not depend on where [r0, r1) starts.
template <bool Unit, class T>
void smoothness_block(const SmoothnessRows<T>& a, Index r0, Index r1, T* buf, double* e,
                       std::vector<double>& row_sums) {
  const Index H = a.depth.size(2), W = a.depth.size(3), C = a.image.size(1);
  const Index isc = a.image.stride(1), isy = a.image.stride(2), isx = a.image.stride(3);
  const Index dsy = a.depth.stride(2), dsx = a.depth.stride(3);
  const bool grad = a.grad.defined();
  T *wx = buf, *wy = buf + W, *wyn = buf + 2 * W, *ty = buf + 3 * W, *tyn = buf + 4 * W, *tx = buf + 5 * W;
  tx[0] = T(0);  // x = 0: no x-term
  tx[W] = T(0);  // x = W - 1 has no right neighbour
  bool carried = false;  // wy, ty hold row y's weights and terms
  for (Index r = r0; r < r1; ++r) {
    const Index b = r / H, y = r % H;
    const T scale = static_cast<T>(a.scales[b]);
    const T* d = &a.depth(b, 0, y, 0);
    const T* I = &a.image(b, 0, y, 0);
    double acc_x = 0, acc_y = 0;
    // The x-terms of row y.
    edge_weights_strided<Unit>(I, isc, isy, isx, 1, W, C, wx, static_cast<T*>(nullptr));
    if (grad)
      acc_x = a.loss ? smoothness_pair<Unit, true, true>(d, d, dsx, wx, scale, a.paper, 1, W, 1, tx, e)
                     : smoothness_pair<Unit, false, true>(d, d, dsx, wx, scale, a.paper, 1, W, 1, tx, e);
    else
      acc_x = smoothness_pair<Unit, true, false>(d, d, dsx, wx, scale, a.paper, 1, W, 1, tx, e);
    // The y-terms between rows y - 1 and y.
    if (y > 0) {
      const T* du = d - dsy;
      if (!carried) edge_weights_strided<Unit>(I, isc, isy, isx, 0, W, C, static_cast<T*>(nullptr), wy);
      if (grad && !carried)
        acc_y = a.loss ? smoothness_pair<Unit, true, true>(d, du, dsx, wy, scale, a.paper, 0, W, 0, ty, e)
                       : smoothness_pair<Unit, false, true>(d, du, dsx, wy, scale, a.paper, 0, W, 0, ty, e);
      else if (a.loss)
        acc_y = smoothness_pair<Unit, true, false>(d, du, dsx, wy, scale, a.paper, 0, W, 0, ty, e);
    } else if (grad) {
      for (Index x = 0; x < W; ++x) ty[x] = T(0);
    }
    if (a.loss) row_sums[static_cast<std::size_t>(2 * r)] = acc_x + acc_y;
    carried = false;
    if (!grad) continue;
    // The y-terms between rows y and y + 1 (row y + 1's ty), then the gradient of row y.
    if (y + 1 < H) {
      const T* dn = d + dsy;
      edge_weights_strided<Unit>(I + isy, isc, isy, isx, 0, W, C, static_cast<T*>(nullptr), wyn);
      smoothness_pair<Unit, false, true>(dn, d, dsx, wyn, scale, a.paper, 0, W, 0, tyn, e);
    } else {
      for (Index x = 0; x < W; ++x) tyn[x] = T(0);
    }
    T* gp = &a.grad(b, 0, y, 0);
    const Index gsx = Unit ? 1 : a.grad.stride(3);
    const Index sx = Unit ? 1 : dsx;
    const T inv_n = a.inv_n;
    INSTA_DM_OMP(simd)
    for (Index x = 0; x < W; ++x) {
      const T g = (((tx[x] - tx[x + 1]) + ty[x]) - tyn[x]) * inv_n;
      gp[x * gsx] = g;
      e[x] = double(g) * double(d[x * sx]);
    }
    row_sums[static_cast<std::size_t>(2 * r + 1)] = lane_sum(e, W);
    std::swap(wy, wyn);
    std::swap(ty, tyn);
    carried = y + 1 < H;
  }
}

/// Rows per block of smoothness_block (the carried rows restart at each block).
constexpr Index kSmoothnessBlock = 16;

/// The shared body of smoothness_loss, smoothness_loss_backward and smoothness_loss_and_backward:
/// returns L_s when `loss`, fills grad_depth when defined (both in one pass over the rows).
template <class T>
double smoothness_impl(const TensorView<const T, 4>& depth, const TensorView<const T, 4>& image, T grad_loss,
                       const TensorView<T, 4>& grad_depth, bool loss, LossWorkspace<T>& ws, const Options& opt) {
  const Index B = depth.size(0), H = depth.size(2), W = depth.size(3);
  smoothness_scales(depth, ws, opt);
  const bool paper = opt.smoothness == SmoothnessForm::paper;
  const Index n = B * H * W;
  const SmoothnessRows<T> a{depth, image, grad_depth, ws.totals.data(), paper, loss,
                            static_cast<T>(double(grad_loss) / double(n))};
  const bool unit = depth.stride(3) == 1 && image.stride(3) == 1 && (!grad_depth.defined() || grad_depth.stride(3) == 1);
  ws.row_sums.resize(static_cast<std::size_t>(2 * B * H));
  const Index stride = 6 * W + 1;
  reserve_rows(ws, stride);
  const Index blocks = (B * H + kSmoothnessBlock - 1) / kSmoothnessBlock;
  ws.row_terms.resize(static_cast<std::size_t>(max_threads()) * static_cast<std::size_t>(W));
  INSTA_DM_OMP(parallel) {
    T* buf = thread_row(ws, stride);
    double* e = ws.row_terms.data() + static_cast<std::size_t>(thread_index()) * static_cast<std::size_t>(W);
    INSTA_DM_OMP(for schedule(static))
    for (Index k = 0; k < blocks; ++k) {
      const Index r0 = k * kSmoothnessBlock, r1 = std::min(B * H, r0 + kSmoothnessBlock);
      if (unit)
        smoothness_block<true>(a, r0, r1, buf, e, ws.row_sums);
      else
        smoothness_block<false>(a, r0, r1, buf, e, ws.row_sums);
    }
  }
  double total = 0;
  if (loss) {
    for (Index r = 0; r < B * H; ++r) total += ws.row_sums[static_cast<std::size_t>(2 * r)];
    total /= double(n);
  }
  if (!grad_depth.defined() || paper) return total;
  // D' = D s, s = 1 / (mean(D) + eps):  dL/dD = s dL/dD' - s^2 sum(dL/dD' D) / (H W).
  ws.totals.resize(static_cast<std::size_t>(2 * B));  // [0, B): s, [B, 2B): the constant term
  for (Index b = 0; b < B; ++b) {
    double sum = 0;
    for (Index r = b * H; r < (b + 1) * H; ++r) sum += ws.row_sums[static_cast<std::size_t>(2 * r + 1)];
    const double s = ws.totals[static_cast<std::size_t>(b)];
    ws.totals[static_cast<std::size_t>(B + b)] = -s * s * sum / double(H * W);
  }
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    const T s = static_cast<T>(ws.totals[static_cast<std::size_t>(b)]);
    const T c = static_cast<T>(ws.totals[static_cast<std::size_t>(B + b)]);
    T* gp = &grad_depth(b, 0, y, 0);
    const Index gsx = grad_depth.stride(3);
    if (gsx == 1) {
      INSTA_DM_OMP(simd)
      for (Index x = 0; x < W; ++x) gp[x] = s * gp[x] + c;
    } else {
      for (Index x = 0; x < W; ++x) gp[x * gsx] = s * gp[x * gsx] + c;
    }
  }
  return total;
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
  detail::check_smoothness_inputs("smoothness_loss", depth, image);
  return detail::smoothness_impl<T>(depth, image, T(0), {}, true, ws, opt);
}

/// The backward of smoothness_loss: dL_s/dD (B, 1, H, W), including, in the reference form, the
/// gradient through the mean normalisation. |.| has gradient sign with sign(0) = 0.
template <class T>
void smoothness_loss_backward(const TensorView<const T, 4>& depth, const TensorView<const T, 4>& image, T grad_loss,
                              const TensorView<T, 4>& grad_depth, LossWorkspace<T>& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "smoothness_loss_backward: T must be float or double");
  constexpr const char* fn = "smoothness_loss_backward";
  const auto dims = detail::check_smoothness_inputs(fn, depth, image);
  detail::check_optional_shape(fn, "grad_depth", grad_depth, {dims[0], 1, dims[2], dims[3]});
  if (!grad_depth.defined()) return;
  detail::smoothness_impl<T>(depth, image, grad_loss, grad_depth, false, ws, opt);
}

/// smoothness_loss and smoothness_loss_backward in one pass (the edge weights computed once): returns
/// L_s and writes dL_s/dD * grad_loss into grad_depth (when defined), bitwise the values of the two
/// separate calls.
template <class T>
double smoothness_loss_and_backward(const TensorView<const T, 4>& depth, const TensorView<const T, 4>& image,
                                    T grad_loss, const TensorView<T, 4>& grad_depth, LossWorkspace<T>& ws,
                                    const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "smoothness_loss_and_backward: T must be float or double");
  constexpr const char* fn = "smoothness_loss_and_backward";
  const auto dims = detail::check_smoothness_inputs(fn, depth, image);
  detail::check_optional_shape(fn, "grad_depth", grad_depth, {dims[0], 1, dims[2], dims[3]});
  return detail::smoothness_impl<T>(depth, image, grad_loss, grad_depth, true, ws, opt);
}

}  // namespace insta_dm

INSTA_DM_SIMD_WARNINGS_ON
