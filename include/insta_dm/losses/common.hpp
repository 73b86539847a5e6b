// insta_dm/losses/common.hpp: what the loss terms of losses/ (paper §3.3, eqs. 19-23) share: the
// workspace, the masked mean of eqs. 19-20 and the row sums every reduction runs through.
//
// Normalisations (the paper writes plain sums over pixels; the released code's are listed in
// docs/conventions.md, "Paper vs released code"):
// - A per-pixel term of channels is the mean over its C channels (the reference's mean_on_mask
//   expands the mask over the channels, which is the same thing).
// - "Normalised over valid pixels" is sum over the whole batch of weight * value divided by the
//   sum over the batch of the valid mask M (not of the weight V = (1 - D^diff) M: a pixel that
//   D^diff down-weights still counts as valid, as in the reference). When sum(M) <= 0 (an empty
//   mask) the term is 0 and its gradients are 0, never NaN. Terms whose weight is exactly 0 are
//   skipped, so NaN or inf values outside the mask do not reach the result (detail::masked_mean).
// - Sums over pixels run per row in double, then over rows in order: results are bitwise
//   independent of the thread count. Values are returned in double; gradients are written in T.
//
// Masks and weight maps are of the image's scalar type T (0/1 for binary masks). Upstream gradients
// are a scalar `grad_loss` (dL/d term). Gradient views are overwritten, not accumulated; an
// undefined view is not computed. Masks, h_k and the image of L_s are constants (no gradient).
#pragma once

#include <array>
#include <cstddef>
#include <string>
#include <vector>

#include "../detail/check.hpp"
#include "../parallel.hpp"
#include "../ssim.hpp"
#include "../tensor.hpp"

namespace insta_dm {

/// Reusable scratch memory of every loss term (losses/) (SSIM maps, edge weights, row sums); keep one per
/// thread of the caller and reuse it, so that no call allocates once the largest batch was seen.
template <class T>
struct LossWorkspace {
  SsimWorkspace<T> ssim;
  std::vector<T> ssim_map;   // (B, C, H, W)
  std::vector<T> pixel;      // (B, 1, H, W)
  std::vector<T> support;    // (B, 1, H, W): E of reconstruction_loss
  std::vector<T> edge;       // unused since L_s carries its edge weights in `rows` (kept for callers)
  std::vector<T> rows;       // per OpenMP thread: a few rows of W values (reserve_rows)
  std::vector<double> row_sums;
  std::vector<double> totals;
  std::vector<double> row_terms;  // per OpenMP thread: one row of per-pixel terms (lane_sum)
};

namespace detail {

template <class T>
T sign(T v) {
  return v > T(0) ? T(1) : (v < T(0) ? T(-1) : T(0));
}

/// Validates a (B, C, H, W) argument with B, C, H, W >= 1; returns its shape.
template <class T>
std::array<Index, 4> check_nonempty_image(const char* fn, const char* name, const TensorView<const T, 4>& v) {
  check_shape(fn, name, v, {kAny, kAny, kAny, kAny});
  if (v.size(0) < 1 || v.size(1) < 1 || v.size(2) < 1 || v.size(3) < 1)
    fail(fn, std::string("argument '") + name + "' must be non-empty (B, C, H, W >= 1), got shape " +
                 shape_string(v.shape()));
  return v.shape();
}

/// A contiguous (B, C, H, W) view over a workspace vector (resized, contents unspecified).
template <class T>
TensorView<T, 4> workspace_view(std::vector<T>& buffer, Index B, Index C, Index H, Index W) {
  buffer.resize(static_cast<std::size_t>(B * C * H * W));
  return TensorView<T, 4>(buffer.data(), {B, C, H, W});
}

/// Sums `cols` doubles per row over rows [first, first + count) in order: out[k] = sum_r rows[r][k].
inline void sum_rows(const std::vector<double>& row_sums, Index first, Index count, Index cols, double* out) {
  for (Index k = 0; k < cols; ++k) out[k] = 0.0;
  for (Index r = first; r < first + count; ++r)
    for (Index k = 0; k < cols; ++k) out[k] += row_sums[static_cast<std::size_t>(r * cols + k)];
}

/// Sum of channel 0 of a (B, *, H, W) map over the batch (per row in double into row_sums, then the
/// rows in order), over the pixels where the (B, 1, H, W) 0/1 map E is non-zero when E is defined.
template <class T>
double mask_sum(const TensorView<const T, 4>& mask, std::vector<double>& row_sums,
                const TensorView<const T, 4>& E = {}) {
  const Index B = mask.size(0), H = mask.size(2), W = mask.size(3);
  row_sums.resize(static_cast<std::size_t>(B * H));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    double s = 0;
    for (Index x = 0; x < W; ++x)
      if (!E.defined() || E(b, 0, y, x) != T(0)) s += double(mask(b, 0, y, x));
    row_sums[static_cast<std::size_t>(r)] = s;
  }
  double total = 0;
  sum_rows(row_sums, 0, B * H, 1, &total);
  return total;
}

template <class T>
void fill_zero(const TensorView<T, 4>& v) {
  if (!v.defined()) return;
  const Index B = v.size(0), C = v.size(1), H = v.size(2), W = v.size(3);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * C * H; ++r) {
    const Index b = r / (C * H), c = (r / H) % C, y = r % H;
    for (Index x = 0; x < W; ++x) v(b, c, y, x) = T(0);
  }
}

/// A per-thread row buffer of W values from ws.rows (sized by reserve_rows before the loop).
template <class T>
void reserve_rows(LossWorkspace<T>& ws, Index W) {
  ws.rows.resize(static_cast<std::size_t>(max_threads()) * static_cast<std::size_t>(W));
}
template <class T>
T* thread_row(LossWorkspace<T>& ws, Index W) {
  return ws.rows.data() + static_cast<std::size_t>(thread_index()) * static_cast<std::size_t>(W);
}

/// sum of t[0, n) in double, in a fixed order whatever the loop's vectorisation: 8 partial sums
/// (t[k], t[k + 8], ... in order), then added in order. Bitwise the same on every path.
inline double lane_sum(const double* t, Index n) {
  double s[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  Index j = 0;
  for (; j + 8 <= n; j += 8)
    for (int k = 0; k < 8; ++k) s[k] += t[j + k];
  for (int k = 0; j < n; ++j, ++k) s[k] += t[j];
  return ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]));
}

/// x / sum(M) with the empty-mask fallback of every masked mean: 0 when sum(M) <= 0 (or NaN). The
/// forward divides sum(w v) by it, the backward the upstream gradient (dL/dv = w dL / sum(M)).
inline double masked_ratio(double x, double mask_total) { return mask_total > 0 ? x / mask_total : 0.0; }

/// One row's share of a masked mean: sum w v over the pixels with w != 0 (so that a NaN or inf value
/// under a zero weight is never read into the sum) and sum m over all of them, in double.
struct MaskedRowSums {
  double weighted = 0;
  double mask = 0;
  template <class T>
  void add(T w, T v, T m) {
    if (w != T(0)) weighted += double(w) * double(v);
    mask += double(m);
  }
};

/// The masked mean of eqs. 19-20 over a batch of B images of H rows: sum w v / sum m, with the
/// per-row sums of `row(b, y, MaskedRowSums&)` (which calls add(w, v, m) for each pixel it counts)
/// reduced in row order; 0 when sum m <= 0 (an empty mask: never NaN).
template <class Row>
double masked_mean(Index B, Index H, std::vector<double>& row_sums, const Row& row) {
  row_sums.resize(static_cast<std::size_t>(2 * B * H));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    MaskedRowSums s;
    row(r / H, r % H, s);
    row_sums[static_cast<std::size_t>(2 * r)] = s.weighted;
    row_sums[static_cast<std::size_t>(2 * r + 1)] = s.mask;
  }
  double tot[2];
  sum_rows(row_sums, 0, B * H, 2, tot);
  return masked_ratio(tot[0], tot[1]);
}

}  // namespace detail

}  // namespace insta_dm
