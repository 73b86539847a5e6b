// insta_dm/depth_inconsistency.hpp: the depth-inconsistency map of paper eq. 15-16,
//     D^diff = M (.) |D_a - D_b| / (D_a + D_b),
// D_a the source depth brought into the target frame by warping, D_b the computed (scale-consistent)
// depth D^sc of the target points (SC-SfMLearner). Per pixel and as a map, with derivatives.
#pragma once

#include <array>
#include <cmath>

#include <Eigen/Core>

#include "detail/check.hpp"
#include "parallel.hpp"
#include "se3.hpp"
#include "tensor.hpp"

namespace insta_dm {

namespace detail {

/// The value of depth_inconsistency below and its two partial derivatives (always written): the
/// kernel both public forms and the synthesis loops call.
template <class T>
T depth_inconsistency_partials(T a, T b, T& dd_da, T& dd_db) {
  using std::abs;
  const T s = a + b;
  dd_da = T(0);
  dd_db = T(0);
  if (!(s > T(0))) return s == s ? T(1) : s;  // NaN stays NaN
  const T q = abs(a - b) / s;
  if (q > T(1)) return T(1);
  const T sign = a > b ? T(1) : (a < b ? T(-1) : T(0));
  const T g = T(2) * sign / (s * s);
  dd_da = g * b;
  dd_db = -g * a;
  return q;
}

}  // namespace detail

/// min(|a - b| / (a + b), 1) where a + b > 0; 1 where a + b <= 0 (maximally inconsistent: e.g. a
/// sample outside the source, a = 0, with b = 0); NaN if a or b is NaN. For positive depths the
/// value lies in [0, 1) and the clamp (the reference's) is inactive.
/// @param[out] J_dd_ab d dd / d(a, b) (1x2): [2 sign(a - b) b, -2 sign(a - b) a] / (a + b)^2, and 0
///   where the value is 1 by the clamp or by a + b <= 0 (sign(0) = 0).
template <class T>
T depth_inconsistency(T a, T b, OptionalJacobian<T, 1, 2> J_dd_ab = std::nullopt) {
  T dd_da, dd_db;
  const T v = detail::depth_inconsistency_partials(a, b, dd_da, dd_db);
  if (J_dd_ab) {
    (*J_dd_ab)(0, 0) = dd_da;
    (*J_dd_ab)(0, 1) = dd_db;
  }
  return v;
}

/// Deprecated: the raw-pointer form of depth_inconsistency above (*dd_da, *dd_db: the two entries
/// of J_dd_ab, each filled when not null). Kept for existing callers; new code passes J_dd_ab.
template <class T>
T depth_inconsistency(T a, T b, T* dd_da, T* dd_db = nullptr) {
  T da, db;
  const T v = detail::depth_inconsistency_partials(a, b, da, db);
  if (dd_da) *dd_da = da;
  if (dd_db) *dd_db = db;
  return v;
}

namespace detail {

/// The shapes shared by depth_inconsistency and its backward: depth_a, depth_b (B, 1, H, W) and an
/// optional mask of the same shape. Returns (B, H, W).
template <class T>
std::array<Index, 3> check_depth_pair(const char* fn, const TensorView<const T, 4>& depth_a,
                                      const TensorView<const T, 4>& depth_b, const TensorView<const T, 4>& mask) {
  check_shape(fn, "depth_a", depth_a, {kAny, kAny, kAny, kAny});
  const Index B = depth_a.size(0), H = depth_a.size(2), W = depth_a.size(3);
  check_shape(fn, "depth_a", depth_a, {B, 1, H, W});
  check_shape(fn, "depth_b", depth_b, {B, 1, H, W});
  check_optional_shape(fn, "mask", mask, {B, 1, H, W});
  return {B, H, W};
}

}  // namespace detail

/// D^diff of eqs. 15-16 as a map: out = M * min(|Da - Db| / (Da + Db), 1), all (B, 1, H, W); M
/// optional (undefined: 1). For positive depths this is eq. 15 exactly (the value lies in [0, 1)).
/// Where Da + Db <= 0 it is 1 (as the per-pixel depth_inconsistency above), and the
/// clamp at 1 (the reference's) keeps V = 1 - D^diff in [0, 1] for depths of mixed sign. NaN depth
/// gives NaN. Where M = 0 the output is 0 whatever the depths (holes of a forward warp read 0).
template <class T>
void depth_inconsistency(const TensorView<const T, 4>& depth_a, const TensorView<const T, 4>& depth_b,
                         const TensorView<const T, 4>& mask, const TensorView<T, 4>& out) {
  static_assert(std::is_floating_point<T>::value, "depth_inconsistency: T must be float or double");
  constexpr const char* fn = "depth_inconsistency";
  const auto dims = detail::check_depth_pair(fn, depth_a, depth_b, mask);
  const Index B = dims[0], H = dims[1], W = dims[2];
  detail::check_shape(fn, "out", out, {B, 1, H, W});
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    for (Index x = 0; x < W; ++x) {
      const T m = mask.defined() ? mask(b, 0, y, x) : T(1);
      out(b, 0, y, x) = m != T(0) ? m * depth_inconsistency<T>(depth_a(b, 0, y, x), depth_b(b, 0, y, x)) : T(0);
    }
  }
}

/// The backward of depth_inconsistency: with s = Da + Db,
///   dD^diff/dDa = 2 M sign(Da - Db) Db / s^2,  dD^diff/dDb = -2 M sign(Da - Db) Da / s^2
/// times dL/dout, and 0 where M = 0, where s <= 0 and where the clamp at 1 is active. sign(0) = 0.
template <class T>
void depth_inconsistency_backward(const TensorView<const T, 4>& depth_a, const TensorView<const T, 4>& depth_b,
                                  const TensorView<const T, 4>& mask, const TensorView<const T, 4>& grad_out,
                                  const TensorView<T, 4>& grad_a, const TensorView<T, 4>& grad_b) {
  static_assert(std::is_floating_point<T>::value, "depth_inconsistency_backward: T must be float or double");
  constexpr const char* fn = "depth_inconsistency_backward";
  const auto dims = detail::check_depth_pair(fn, depth_a, depth_b, mask);
  const Index B = dims[0], H = dims[1], W = dims[2];
  detail::check_shape(fn, "grad_out", grad_out, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_a", grad_a, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_b", grad_b, {B, 1, H, W});
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    for (Index x = 0; x < W; ++x) {
      const T m = mask.defined() ? mask(b, 0, y, x) : T(1);
      T da = T(0), db = T(0);
      if (m != T(0)) {
        detail::depth_inconsistency_partials<T>(depth_a(b, 0, y, x), depth_b(b, 0, y, x), da, db);
        const T g = m * grad_out(b, 0, y, x);
        da *= g;
        db *= g;
      }
      if (grad_a.defined()) grad_a(b, 0, y, x) = da;
      if (grad_b.defined()) grad_b(b, 0, y, x) = db;
    }
  }
}

}  // namespace insta_dm
