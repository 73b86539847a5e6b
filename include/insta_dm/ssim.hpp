// insta_dm/ssim.hpp: the structural similarity map (Wang et al. 2004) of two image batches, as the
// photometric term of L_r (paper eq. 19) uses it, with its analytic backward.
//
// Per channel and pixel, over the 3x3 window of the reflection-padded images (torch's
// ReflectionPad2d(1): row -1 reads row 1, row H reads row H-2; likewise for columns), with box
// means (every window tap weighs 1/9):
//     mu_x = box(x),  mu_y = box(y)
//     s_xx = box(x^2) - mu_x^2,  s_yy = box(y^2) - mu_y^2,  s_xy = box(x y) - mu_x mu_y
//     SSIM = n1 n2 / (d1 d2),   n1 = 2 mu_x mu_y + C1,       n2 = 2 s_xy + C2,
//                               d1 = mu_x^2 + mu_y^2 + C1,   d2 = s_xx + s_yy + C2
// with C1 = 0.01^2, C2 = 0.03^2 (the reference's SSIM, docs/conventions.md). The map has the shape of the
// images, (B, C, H, W); SSIM(x, x) = 1 and SSIM is symmetric in x and y. d1 >= C1 > 0 and
// d2 >= C2 > 0 (up to rounding of the variances), so the map and its gradient are smooth
// everywhere.
//
// Backward. With g = dL/dSSIM at a pixel, the gradient with respect to that pixel's five box means
// (m_x = mu_x, m_y = mu_y, m_xx = box(x^2), m_yy, m_xy) is, with D = d1 d2,
//     a1 = g n2 / D, a2 = g n1 / D, b1 = -g SSIM / d1, b2 = -g SSIM / d2   (dL/dn1, dn2, dd1, dd2)
//     G_mx = 2 mu_y (a1 - a2) + 2 mu_x (b1 - b2),   G_my = 2 mu_x (a1 - a2) + 2 mu_y (b1 - b2)
//     G_mxx = G_myy = b2,   G_mxy = 2 a2.
// A box mean is linear in its input map, so the gradient of an input map is the adjoint box filter
// of the G maps: each pixel collects the G of every window that reads it, reflected taps included
// (separable: a 3-tap adjoint along columns, then along rows). Then
//     dL/dx = A[G_mx] + 2 x A[G_mxx] + y A[G_mxy],   dL/dy = A[G_my] + 2 y A[G_myy] + x A[G_mxy].
//
// Precision. The variances are differences of box means, s_xx = box(x^2) - mu_x^2, and the
// backward's dL/dx = A[G_mx] + 2 x A[G_mxx] + ... cancels in the same way (G_mx holds -2 mu_x G_mxx):
// on [0, 1] images of small local contrast the terms are ~ 1/(s_xx + s_yy + C2) times larger than
// their sum. So the moments, the SSIM terms, the G maps and the adjoint sums are all accumulated in
// SsimAccumulator<T> (double for float; T itself for double and wider) and only the results are
// rounded to T: a float SSIM map and its gradients are then within a few float ulps of the exact
// values (rounding in float instead costs up to ~2e-4 in SSIM and ~2e-3 in its gradient on
// low-contrast images: ulp(0.25) / 1e-3). The inputs are read as they are; only the arithmetic is
// wider.
//
// Cost: the forward is one pass (a 3-row vertical sum into a row buffer, then a 3-tap horizontal
// sum); the backward runs over blocks of rows of each plane, keeping the four G rows of rows
// row - 1, row, row + 1 in a ring (each block recomputes the G rows just outside it), so that no
// G map of the batch is stored. Every pixel is computed by the same sequence of operations whatever
// the thread count and the strides, so results are bitwise independent of them.
#pragma once

#include <algorithm>
#include <array>
#include <string>
#include <type_traits>
#include <vector>

#include "detail/check.hpp"
#include "detail/vector_math.hpp"
#include "parallel.hpp"
#include "tensor.hpp"

INSTA_DM_SIMD_WARNINGS_OFF

namespace insta_dm {

/// The stabilising constants of SSIM: (0.01 L)^2 and (0.03 L)^2 for a dynamic range L = 1 (the
/// reference keeps these values with its images normalised to [-1, 1]).
struct SsimConstants {
  double c1 = 0.01 * 0.01;  ///< C1
  double c2 = 0.03 * 0.03;  ///< C2
};

/// The type SSIM of T-valued images is accumulated in (see "Precision" in the file comment):
/// double for float, T for every other scalar.
template <class T>
struct SsimAccumulator {
  using type = T;
};
template <>
struct SsimAccumulator<float> {
  using type = double;
};
template <class T>
using ssim_accumulator_t = typename SsimAccumulator<T>::type;

/// Reusable scratch memory of ssim and ssim_backward; keep one per thread of the caller and reuse
/// it so that no call allocates once the largest batch has been seen. Holds accumulator values
/// (double for float images).
template <class T>
struct SsimWorkspace {
  using Acc = ssim_accumulator_t<T>;
  std::vector<Acc> rows;   // per OpenMP thread: 10 (forward) or 23 (backward) row buffers of W values
  std::vector<Acc> grads;  // unused since the backward keeps its G rows in `rows` (kept for callers)
};

namespace detail {

/// Rows per block of ssim_backward (each block recomputes the G rows just outside it).
constexpr Index kSsimBackwardBlock = 32;

/// Reflection of an index into [0, n-1] for a pad of 1 (n >= 2): -1 -> 1, n -> n-2.
inline Index reflect_index(Index i, Index n) { return i < 0 ? -i : (i >= n ? 2 * (n - 1) - i : i); }


/// Validates a pair of SSIM operands; returns {B, C, H, W}.
template <class T>
std::array<Index, 4> check_ssim_pair(const char* fn, const char* name_x, const TensorView<const T, 4>& x,
                                     const char* name_y, const TensorView<const T, 4>& y) {
  check_shape(fn, name_x, x, {kAny, kAny, kAny, kAny});
  const Index B = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3);
  if (B < 1 || C < 1)
    fail(fn, std::string("argument '") + name_x + "' must be non-empty (B, C >= 1), got shape " +
                 shape_string(x.shape()));
  if (H < 2 || W < 2)
    fail(fn, std::string("argument '") + name_x +
                 "' must be at least 2 x 2 pixels (3x3 window with reflection padding), got shape " +
                 shape_string(x.shape()));
  check_shape(fn, name_y, y, {B, C, H, W});
  return {B, C, H, W};
}

/// C1 and C2 must be finite and > 0 (the denominators of eq. 19 are then > 0 wherever SSIM is defined).
inline void check_ssim_constants(const char* fn, const SsimConstants& c) {
  check_positive_finite(fn, "constants.c1", c.c1);
  check_positive_finite(fn, "constants.c2", c.c2);
}

/// The five box means of one row from its three input rows (x0, x1, x2: rows row-1, row, row+1
/// after reflection; likewise y) with column strides sx, sy (Unit: both 1, so that the loops
/// vectorise; the same arithmetic either way): m[k * W + i] for k = mu_x, mu_y, box(x^2), box(y^2),
/// box(x y). v is a scratch row buffer of 5 W values (the column sums; `rows` false: only those).
/// Accumulated in A.
template <bool Unit, class T, class A>
INSTA_DM_ALWAYS_INLINE void ssim_box_means_rows(const T* x0, const T* x1, const T* x2, const T* y0, const T* y1,
                                                const T* y2, Index sx_, Index sy_, Index W, A* v, A* m,
                                                bool rows = true) {
  const Index sx = Unit ? 1 : sx_, sy = Unit ? 1 : sy_;
  A* vx = v;
  A* vy = v + W;
  A* vxx = v + 2 * W;
  A* vyy = v + 3 * W;
  A* vxy = v + 4 * W;
  INSTA_DM_OMP(simd)
  for (Index i = 0; i < W; ++i) {
    const A a0 = A(x0[i * sx]), a1 = A(x1[i * sx]), a2 = A(x2[i * sx]);
    const A c0 = A(y0[i * sy]), c1 = A(y1[i * sy]), c2 = A(y2[i * sy]);
    vx[i] = a0 + a1 + a2;
    vy[i] = c0 + c1 + c2;
    vxx[i] = a0 * a0 + a1 * a1 + a2 * a2;
    vyy[i] = c0 * c0 + c1 * c1 + c2 * c2;
    vxy[i] = a0 * c0 + a1 * c1 + a2 * c2;
  }
  if (!rows) return;  // the caller sums along the row itself
  const A ninth = A(1) / A(9);
  for (int k = 0; k < 5; ++k) {
    const A* vk = v + k * W;
    A* mk = m + k * W;
    mk[0] = (vk[1] + vk[0] + vk[1]) * ninth;
    INSTA_DM_OMP(simd)
    for (Index i = 1; i < W - 1; ++i) mk[i] = (vk[i - 1] + vk[i] + vk[i + 1]) * ninth;
    mk[W - 1] = (vk[W - 2] + vk[W - 1] + vk[W - 2]) * ninth;
  }
}

/// The five box means of row `row` of plane (b, c): m[k * W + i] for k = mu_x, mu_y, box(x^2),
/// box(y^2), box(x y). v is a scratch row buffer of 5 W values. Accumulated in A (the inputs are
/// converted to A before any arithmetic).
template <class T, class A = ssim_accumulator_t<T>>
void ssim_box_means_row(const TensorView<const T, 4>& X, const TensorView<const T, 4>& Y, Index b, Index c,
                        Index row, Index H, Index W, A* v, A* m) {
  const Index r0 = reflect_index(row - 1, H), r2 = reflect_index(row + 1, H);
  const T *x0 = &X(b, c, r0, 0), *x1 = &X(b, c, row, 0), *x2 = &X(b, c, r2, 0);
  const T *y0 = &Y(b, c, r0, 0), *y1 = &Y(b, c, row, 0), *y2 = &Y(b, c, r2, 0);
  if (X.stride(3) == 1 && Y.stride(3) == 1)
    ssim_box_means_rows<true>(x0, x1, x2, y0, y1, y2, 1, 1, W, v, m);
  else
    ssim_box_means_rows<false>(x0, x1, x2, y0, y1, y2, X.stride(3), Y.stride(3), W, v, m);
}

/// The four terms of SSIM at one pixel from its box means (T: the accumulator type).
template <class T>
struct SsimTerms {
  T n1, n2, d1, d2;
  SsimTerms(T mx, T my, T mxx, T myy, T mxy, T c1, T c2) {
    n1 = T(2) * mx * my + c1;
    n2 = T(2) * (mxy - mx * my) + c2;
    d1 = mx * mx + my * my + c1;
    d2 = (mxx - mx * mx) + (myy - my * my) + c2;
  }
  T value() const { return (n1 * n2) / (d1 * d2); }
};

/// Adjoint of the reflected 3-tap sum along one axis at tap i of n (n >= 2): the sum of in[j] over
/// every window j that reads tap i, reflected reads included. `at(j)` reads in[j].
template <class T, class F>
T adjoint_tap3(F&& at, Index i, Index n) {
  T s = at(i);
  if (i > 0) s += at(i - 1);
  if (i + 1 < n) s += at(i + 1);
  if (i == 1) s += at(0);
  if (i == n - 2) s += at(n - 1);
  return s;
}

/// The rows (and their multiplicities, 1 or 2) whose windows read row `row` of n: rows[0..count).
struct AdjointRows {
  Index rows[3];
  int weight[3];
  int count = 0;
  AdjointRows(Index row, Index n) {
    const Index cand[3] = {row - 1, row, row + 1};
    for (Index j : cand) {
      if (j < 0 || j >= n) continue;
      int w = 1;
      if (j == 0 && row == 1) ++w;      // window 0 reads row 1 twice (row -1 reflects to 1)
      if (j == n - 1 && row == n - 2) ++w;  // window n-1 reads row n-2 twice
      rows[count] = j;
      weight[count] = w;
      ++count;
    }
  }
};

/// out[i] = the adjoint 3-tap sum of in along a row of n >= 2 values (out and in distinct).
template <class T>
void adjoint_tap3_row(const T* in, T* out, Index n) {
  const auto at = [in](Index j) { return in[j]; };
  for (Index i = 0; i < std::min<Index>(2, n); ++i) out[i] = adjoint_tap3<T>(at, i, n);
  for (Index i = 2; i + 2 < n; ++i) out[i] = in[i - 1] + in[i] + in[i + 1];
  for (Index i = std::max<Index>(2, n - 2); i < n; ++i) out[i] = adjoint_tap3<T>(at, i, n);
}

}  // namespace detail

/// The SSIM map of x and y (B, C, H, W), H, W >= 2, into out (B, C, H, W). See the file comment.
template <class T>
void ssim(const TensorView<const T, 4>& x, const TensorView<const T, 4>& y, const TensorView<T, 4>& out,
          SsimWorkspace<T>& ws, const SsimConstants& constants = {}) {
  static_assert(std::is_floating_point<T>::value, "ssim: T must be float or double");
  constexpr const char* fn = "ssim";
  const auto dims = detail::check_ssim_pair(fn, "x", x, "y", y);
  detail::check_ssim_constants(fn, constants);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::check_shape(fn, "out", out, {B, C, H, W});
  using A = ssim_accumulator_t<T>;
  const A c1 = static_cast<A>(constants.c1), c2 = static_cast<A>(constants.c2);
  const int threads = max_threads();
  ws.rows.resize(static_cast<std::size_t>(threads) * static_cast<std::size_t>(10 * W));
  const Index rows = B * C * H;
  const A ninth = A(1) / A(9);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < rows; ++r) {
    const Index b = r / (C * H), c = (r / H) % C, row = r % H;
    A* v = ws.rows.data() + static_cast<std::size_t>(detail::thread_index()) * static_cast<std::size_t>(10 * W);
    A* m = v + 5 * W;
    // the column sums (ssim_box_means_row's first pass); the row sums inline below, the same arithmetic
    const Index r0 = detail::reflect_index(row - 1, H), r2 = detail::reflect_index(row + 1, H);
    const T *x0 = &x(b, c, r0, 0), *x1 = &x(b, c, row, 0), *x2 = &x(b, c, r2, 0);
    const T *y0 = &y(b, c, r0, 0), *y1 = &y(b, c, row, 0), *y2 = &y(b, c, r2, 0);
    const bool unit = x.stride(3) == 1 && y.stride(3) == 1 && out.stride(3) == 1;
    if (!unit) {
      detail::ssim_box_means_rows<false>(x0, x1, x2, y0, y1, y2, x.stride(3), y.stride(3), W, v, m);
      T* o = &out(b, c, row, 0);
      const Index so = out.stride(3);
      for (Index i = 0; i < W; ++i)
        o[i * so] = static_cast<T>(detail::SsimTerms<A>(m[i], m[W + i], m[2 * W + i], m[3 * W + i], m[4 * W + i], c1, c2).value());
      continue;
    }
    detail::ssim_box_means_rows<true>(x0, x1, x2, y0, y1, y2, 1, 1, W, v, m, /*rows=*/false);
    T* o = &out(b, c, row, 0);
    const A *vx = v, *vy = v + W, *vxx = v + 2 * W, *vyy = v + 3 * W, *vxy = v + 4 * W;
    for (Index i : {Index(0), W - 1}) {
      const Index l = i == 0 ? 1 : W - 2, rr = i == 0 ? 1 : W - 2;  // reflected neighbours
      o[i] = static_cast<T>(detail::SsimTerms<A>((vx[l] + vx[i] + vx[rr]) * ninth, (vy[l] + vy[i] + vy[rr]) * ninth,
                                                 (vxx[l] + vxx[i] + vxx[rr]) * ninth, (vyy[l] + vyy[i] + vyy[rr]) * ninth,
                                                 (vxy[l] + vxy[i] + vxy[rr]) * ninth, c1, c2)
                                .value());
    }
    INSTA_DM_OMP(simd)
    for (Index i = 1; i < W - 1; ++i)
      o[i] = static_cast<T>(detail::SsimTerms<A>((vx[i - 1] + vx[i] + vx[i + 1]) * ninth,
                                                 (vy[i - 1] + vy[i] + vy[i + 1]) * ninth,
                                                 (vxx[i - 1] + vxx[i] + vxx[i + 1]) * ninth,
                                                 (vyy[i - 1] + vyy[i] + vyy[i + 1]) * ninth,
                                                 (vxy[i - 1] + vxy[i] + vxy[i + 1]) * ninth, c1, c2)
                                .value());
  }
}

namespace detail {

/// A pointwise gradient term added to grad_x and grad_y by ssim_backward_impl.
template <class T>
struct PointwiseGrad {
  T dx, dy;
};

/// No pointwise term.
struct NoPointwiseGrad {
  template <class T>
  PointwiseGrad<T> operator()(Index, Index, Index, Index, T, T) const {
    return {T(0), T(0)};
  }
};

/// The backward of ssim with the upstream gradient given per pixel as
/// `upstream(b, c, row, col, ssim_value)` (so that a clamp of SSIM downstream needs no second pass),
/// plus `pointwise(b, c, row, col, x, y)`, a gradient of a pointwise term of x and y added on the
/// way (the L1 term of the photometric error), and, when `ssim_out` is defined, the SSIM map
/// written on the way. Shapes checked by the caller. All intermediate values are accumulator values
/// (ssim_accumulator_t<T>); upstream, pointwise and the outputs are in T.
///
/// Each plane is processed in blocks of kSsimBackwardBlock rows; within a block the G rows live in
/// a ring of three (rows row - 1, row, row + 1), so that no G map of the batch is stored. A block
/// recomputes the G rows just outside it (the same values as the neighbouring block's), so the
/// results do not depend on the blocks' assignment to threads.
template <class T, class Upstream, class Pointwise>
void ssim_backward_impl(const TensorView<const T, 4>& x, const TensorView<const T, 4>& y, Upstream&& upstream,
                        Pointwise&& pointwise, const TensorView<T, 4>& grad_x, const TensorView<T, 4>& grad_y,
                        SsimWorkspace<T>& ws, const SsimConstants& constants, const TensorView<T, 4>& ssim_out) {
  using A = ssim_accumulator_t<T>;
  const Index B = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3);
  const A c1 = static_cast<A>(constants.c1), c2 = static_cast<A>(constants.c2);
  const int threads = max_threads();
  // per thread: v (5 W), m (5 W), the ring of G rows (3 x 4 W), g (W)
  const std::size_t row_len = static_cast<std::size_t>(23 * W);
  ws.rows.resize(static_cast<std::size_t>(threads) * row_len);
  const Index per_plane = (H + kSsimBackwardBlock - 1) / kSsimBackwardBlock;
  const Index blocks = B * C * per_plane;
  const A ninth = A(1) / A(9);
  const bool unit = x.stride(3) == 1 && y.stride(3) == 1;
  const Index sx = x.stride(3), sy = y.stride(3);

  INSTA_DM_OMP(parallel for schedule(static))
  for (Index k = 0; k < blocks; ++k) {
    const Index plane = k / per_plane, b = plane / C, c = plane % C;
    const Index y0 = (k % per_plane) * kSsimBackwardBlock, y1 = std::min(H, y0 + kSsimBackwardBlock);
    A* const v = ws.rows.data() + static_cast<std::size_t>(thread_index()) * row_len;
    A* const m = v + 5 * W;
    A* const ring = v + 10 * W;  // G row j in slot j % 3: G_mx, G_my, G_mxx (= G_myy), G_mxy, W each
    A* const g = v + 22 * W;
    // 1. dL/d(box means) of row j, with the 1/9 of the mean folded in, into its ring slot.
    const auto g_row = [&](Index j) {
      const Index r0 = reflect_index(j - 1, H), r2 = reflect_index(j + 1, H);
      const T *x0 = &x(b, c, r0, 0), *x1 = &x(b, c, j, 0), *x2 = &x(b, c, r2, 0);
      const T *q0 = &y(b, c, r0, 0), *q1 = &y(b, c, j, 0), *q2 = &y(b, c, r2, 0);
      if (unit)
        ssim_box_means_rows<true>(x0, x1, x2, q0, q1, q2, 1, 1, W, v, m);
      else
        ssim_box_means_rows<false>(x0, x1, x2, q0, q1, q2, sx, sy, W, v, m);
      A* const G = ring + (j % 3) * 4 * W;
      // SSIM (as the forward computes it, bit for bit) and 1 / (d1 d2) into G_mx's and G_my's slots
      INSTA_DM_OMP(simd)
      for (Index i = 0; i < W; ++i) {
        const SsimTerms<A> t(m[i], m[W + i], m[2 * W + i], m[3 * W + i], m[4 * W + i], c1, c2);
        const A d = t.d1 * t.d2;
        G[i] = (t.n1 * t.n2) / d;  // t.value()
        G[W + i] = A(1) / d;
      }
      const bool own = j >= y0 && j < y1;  // the halo rows' SSIM values are the neighbour block's to write
      T* so = own && ssim_out.defined() ? &ssim_out(b, c, j, 0) : nullptr;
      const Index sso = ssim_out.defined() ? ssim_out.stride(3) : 0;
      for (Index i = 0; i < W; ++i) {
        const T value_t = static_cast<T>(G[i]);
        if (so) so[i * sso] = value_t;
        g[i] = A(upstream(b, c, j, i, value_t)) * ninth;
      }
      INSTA_DM_OMP(simd)
      for (Index i = 0; i < W; ++i) {
        const A mx = m[i], my = m[W + i];
        const SsimTerms<A> t(mx, my, m[2 * W + i], m[3 * W + i], m[4 * W + i], c1, c2);
        const A value = G[i], invD = G[W + i];
        const A inv1 = t.d2 * invD, inv2 = t.d1 * invD;
        const A gi = g[i], gs = gi * value;
        const A a1 = gi * t.n2 * invD, a2 = gi * t.n1 * invD, b1 = -gs * inv1, b2 = -gs * inv2;
        G[i] = A(2) * my * (a1 - a2) + A(2) * mx * (b1 - b2);
        G[W + i] = A(2) * mx * (a1 - a2) + A(2) * my * (b1 - b2);
        G[2 * W + i] = b2;
        G[3 * W + i] = A(2) * a2;
      }
    };
    if (y0 > 0) g_row(y0 - 1);
    g_row(y0);
    for (Index row = y0; row < y1; ++row) {
      if (row + 1 < H) g_row(row + 1);
      // 2. The adjoint box filter of the G rows (columns, then rows), combined with x and y.
      const AdjointRows adj(row, H);
      const bool plain = adj.count == 3 && adj.weight[0] == 1 && adj.weight[1] == 1 && adj.weight[2] == 1;
      for (int q = 0; q < 4; ++q) {
        A* vk = v + q * W;
        if (plain) {  // the sum below in one pass: (G[row-1] + G[row]) + G[row+1]
          const A* G0 = ring + (adj.rows[0] % 3) * 4 * W + q * W;
          const A* G1 = ring + (adj.rows[1] % 3) * 4 * W + q * W;
          const A* G2 = ring + (adj.rows[2] % 3) * 4 * W + q * W;
          INSTA_DM_OMP(simd)
          for (Index i = 0; i < W; ++i) vk[i] = (G0[i] + G1[i]) + G2[i];
          continue;
        }
        for (int j = 0; j < adj.count; ++j) {
          const A* Gj = ring + (adj.rows[j] % 3) * 4 * W + q * W;
          if (j == 0 && adj.weight[j] == 1) {
            INSTA_DM_OMP(simd)
            for (Index i = 0; i < W; ++i) vk[i] = Gj[i];
          } else if (j == 0) {
            INSTA_DM_OMP(simd)
            for (Index i = 0; i < W; ++i) vk[i] = Gj[i] + Gj[i];
          } else if (adj.weight[j] == 1) {
            INSTA_DM_OMP(simd)
            for (Index i = 0; i < W; ++i) vk[i] += Gj[i];
          } else {
            INSTA_DM_OMP(simd)
            for (Index i = 0; i < W; ++i) vk[i] += Gj[i] + Gj[i];
          }
        }
      }
      // The pointwise term into g (dx) and m (dy); then, along the row, the adjoint 3-tap sums of
      // the four column sums (adjoint_tap3_row's arithmetic: inline in the interior [2, W - 2))
      // combined with x and y into the gradients.
      const T* xr = &x(b, c, row, 0);
      const T* yr = &y(b, c, row, 0);
      for (Index i = 0; i < W; ++i) {
        const PointwiseGrad<T> e = pointwise(b, c, row, i, xr[i * sx], yr[i * sy]);
        g[i] = A(e.dx);
        m[i] = A(e.dy);
      }
      T* gx = grad_x.defined() ? &grad_x(b, c, row, 0) : nullptr;
      T* gy = grad_y.defined() ? &grad_y(b, c, row, 0) : nullptr;
      const Index sgx = grad_x.defined() ? grad_x.stride(3) : 0, sgy = grad_y.defined() ? grad_y.stride(3) : 0;
      const A *V_mx = v, *V_my = v + W, *V_v = v + 2 * W, *V_xy = v + 3 * W;
      const auto edge = [&](Index i) {  // a column outside the interior
        const auto tap = [i, W](const A* in) { return adjoint_tap3<A>([in](Index j) { return in[j]; }, i, W); };
        const A a_mx = tap(V_mx), a_my = tap(V_my), a_v = tap(V_v), a_xy = tap(V_xy);
        const A xa = A(xr[i * sx]), ya = A(yr[i * sy]);
        if (gx) gx[i * sgx] = static_cast<T>(a_mx + A(2) * xa * a_v + ya * a_xy + g[i]);
        if (gy) gy[i * sgy] = static_cast<T>(a_my + A(2) * ya * a_v + xa * a_xy + m[i]);
      };
      const Index i0 = std::min<Index>(2, W), i1 = std::max<Index>(i0, W - 2);
      for (Index i = 0; i < i0; ++i) edge(i);
      for (Index i = i1; i < W; ++i) edge(i);
      if (unit && gx && gy && sgx == 1 && sgy == 1) {  // both in one pass (the shared sums once)
        INSTA_DM_OMP(simd)
        for (Index i = i0; i < i1; ++i) {
          const A a_v = V_v[i - 1] + V_v[i] + V_v[i + 1], a_xy = V_xy[i - 1] + V_xy[i] + V_xy[i + 1];
          const A a_mx = V_mx[i - 1] + V_mx[i] + V_mx[i + 1], a_my = V_my[i - 1] + V_my[i] + V_my[i + 1];
          const A xa = A(xr[i]), ya = A(yr[i]);
          gx[i] = static_cast<T>(a_mx + A(2) * xa * a_v + ya * a_xy + g[i]);
          gy[i] = static_cast<T>(a_my + A(2) * ya * a_v + xa * a_xy + m[i]);
        }
      } else if (unit && (!gx || sgx == 1) && (!gy || sgy == 1)) {
        if (gx) {
          INSTA_DM_OMP(simd)
          for (Index i = i0; i < i1; ++i) {
            const A a_mx = V_mx[i - 1] + V_mx[i] + V_mx[i + 1], a_v = V_v[i - 1] + V_v[i] + V_v[i + 1];
            const A a_xy = V_xy[i - 1] + V_xy[i] + V_xy[i + 1];
            gx[i] = static_cast<T>(a_mx + A(2) * A(xr[i]) * a_v + A(yr[i]) * a_xy + g[i]);
          }
        }
        if (gy) {
          INSTA_DM_OMP(simd)
          for (Index i = i0; i < i1; ++i) {
            const A a_my = V_my[i - 1] + V_my[i] + V_my[i + 1], a_v = V_v[i - 1] + V_v[i] + V_v[i + 1];
            const A a_xy = V_xy[i - 1] + V_xy[i] + V_xy[i + 1];
            gy[i] = static_cast<T>(a_my + A(2) * A(yr[i]) * a_v + A(xr[i]) * a_xy + m[i]);
          }
        }
      } else {
        for (Index i = i0; i < i1; ++i) {
          const A a_mx = V_mx[i - 1] + V_mx[i] + V_mx[i + 1], a_my = V_my[i - 1] + V_my[i] + V_my[i + 1];
          const A a_v = V_v[i - 1] + V_v[i] + V_v[i + 1], a_xy = V_xy[i - 1] + V_xy[i] + V_xy[i + 1];
          const A xa = A(xr[i * sx]), ya = A(yr[i * sy]);
          if (gx) gx[i * sgx] = static_cast<T>(a_mx + A(2) * xa * a_v + ya * a_xy + g[i]);
          if (gy) gy[i * sgy] = static_cast<T>(a_my + A(2) * ya * a_v + xa * a_xy + m[i]);
        }
      }
    }
  }
}

}  // namespace detail

/// The backward of ssim: from grad_out = dL/dSSIM (B, C, H, W) to grad_x and grad_y (each filled,
/// overwritten, only when given). Recomputes the box means from x and y.
template <class T>
void ssim_backward(const TensorView<const T, 4>& x, const TensorView<const T, 4>& y,
                   const TensorView<const T, 4>& grad_out, const TensorView<T, 4>& grad_x,
                   const TensorView<T, 4>& grad_y, SsimWorkspace<T>& ws, const SsimConstants& constants = {}) {
  static_assert(std::is_floating_point<T>::value, "ssim_backward: T must be float or double");
  constexpr const char* fn = "ssim_backward";
  const auto dims = detail::check_ssim_pair(fn, "x", x, "y", y);
  detail::check_ssim_constants(fn, constants);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::check_shape(fn, "grad_out", grad_out, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_x", grad_x, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_y", grad_y, {B, C, H, W});
  if (!grad_x.defined() && !grad_y.defined()) return;
  const auto upstream = [&grad_out](Index b, Index c, Index row, Index i, T) { return grad_out(b, c, row, i); };
  detail::ssim_backward_impl<T>(x, y, upstream, detail::NoPointwiseGrad{}, grad_x, grad_y, ws, constants,
                                TensorView<T, 4>());
}

}  // namespace insta_dm

INSTA_DM_SIMD_WARNINGS_ON
