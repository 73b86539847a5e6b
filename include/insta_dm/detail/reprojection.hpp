// insta_dm/detail/reprojection.hpp: the per-pixel kernel shared by inverse and forward warping.
//
// A pixel p = (x, y, 1) of a grid with intrinsics K_a and depth d moves to the grid with
// intrinsics K_b under the pose [R | t] as
//     P = K_b (R d K_a^-1 p + t) = d (S p + E p) + c,
//     S = K_b K_a^-1,   E = K_b (R - I) K_a^-1,   c = K_b t.
// With base = S p (an exact scale and shift when neither K has skew) and delta = d E p + c,
//     Z = d + delta_z,   p_b = base + (delta_xy - base_xy delta_z) / Z.
// This displacement form keeps the identity motion exact (delta = 0 gives p_b = base and Z = d
// bit for bit) and loses no precision otherwise.
#pragma once

#include <cstdint>

#include <Eigen/Core>

#include "../camera.hpp"
#include "../parallel.hpp"
#include "vector_math.hpp"
#include "../se3.hpp"

INSTA_DM_SIMD_WARNINGS_OFF

namespace insta_dm::detail {

template <class T>
struct ReprojectionFrame {
  Matrix3<T> S, E;
  Vector3<T> c;
};

/// S = K_b K_a^-1, closed form when both are skew-free (so that equal K give S = I exactly).
template <class T>
Matrix3<T> grid_map(const Matrix3<T>& K_a, const Matrix3<T>& K_b) {
  if (K_a(0, 1) != T(0) || K_b(0, 1) != T(0)) return K_b * intrinsics_inverse(K_a);
  const T sx = K_b(0, 0) / K_a(0, 0), sy = K_b(1, 1) / K_a(1, 1);
  Matrix3<T> S;
  S << sx, T(0), K_b(0, 2) - sx * K_a(0, 2), T(0), sy, K_b(1, 2) - sy * K_a(1, 2), T(0), T(0), T(1);
  return S;
}

template <class T>
ReprojectionFrame<T> reprojection_frame(const Matrix3<T>& K_a, const Matrix3<T>& K_b, const Matrix3<T>& R,
                                        const Vector3<T>& t) {
  ReprojectionFrame<T> f;
  f.S = grid_map(K_a, K_b);
  f.E = K_b * (R - Matrix3<T>::Identity()) * intrinsics_inverse(K_a);
  f.c = K_b * t;
  return f;
}

/// Where pixel (x, y) with depth d lands: q = A p (so that P = d q + c), Z and (u, v).
template <class T>
struct Reprojection {
  Vector3<T> q;
  T u, v, z;
  bool clamped;  // P_z < min_depth: Z = min_depth, a constant
};

template <class T>
INSTA_DM_ALWAYS_INLINE Reprojection<T> reproject_pixel(const ReprojectionFrame<T>& f, T x, T y, T d, T min_depth) {
  Reprojection<T> r;
  const T bx = f.S(0, 0) * x + f.S(0, 1) * y + f.S(0, 2);
  const T by = f.S(1, 1) * y + f.S(1, 2);
  const Vector3<T> e = f.E.col(0) * x + f.E.col(1) * y + f.E.col(2);
  r.q = Vector3<T>(bx + e(0), by + e(1), T(1) + e(2));
  const Vector3<T> delta = d * e + f.c;
  const T Pz = d + delta(2);
  r.clamped = Pz < min_depth;  // NaN is not clamped: it propagates
  if (!r.clamped) {
    r.z = Pz;
    r.u = bx + (delta(0) - bx * delta(2)) / Pz;
    r.v = by + (delta(1) - by * delta(2)) / Pz;
  } else {
    r.z = min_depth;
    r.u = (d * bx + delta(0)) / min_depth;
    r.v = (d * by + delta(1)) / min_depth;
  }
  return r;
}

/// q of reproject_pixel (P = d q + c) alone, by the same operations: the backward of a row whose
/// coordinates came from reproject_row needs it for dL/dd = dL/dP . q.
template <class T>
INSTA_DM_ALWAYS_INLINE Vector3<T> reprojection_direction(const ReprojectionFrame<T>& f, T x, T y) {
  const T bx = f.S(0, 0) * x + f.S(0, 1) * y + f.S(0, 2);
  const T by = f.S(1, 1) * y + f.S(1, 2);
  const Vector3<T> e = f.E.col(0) * x + f.E.col(1) * y + f.E.col(2);
  return Vector3<T>(bx + e(0), by + e(1), T(1) + e(2));
}

/// reproject_pixel for the pixels x = x0 .. x0 + n - 1 of row y (depth[j * depth_stride] their
/// depths): u, v and Z, the same values bit for bit (the same operations in the same order), a
/// row at a time so that the loop vectorises (branch-free: both sides of the clamp are computed).
/// `clamped`, when given, receives 1 where reproject_pixel's `clamped` holds, else 0.
template <class T>
void reproject_row(const ReprojectionFrame<T>& f, Index x0, Index n, T y, const T* depth, Index depth_stride,
                   T min_depth, T* u, T* v, T* z, T* clamped = nullptr) {
  const T s00 = f.S(0, 0), s01y = f.S(0, 1) * y, s02 = f.S(0, 2), by = f.S(1, 1) * y + f.S(1, 2);
  const T e0y = f.E(0, 1) * y, e1y = f.E(1, 1) * y, e2y = f.E(2, 1) * y;
  const T e00 = f.E(0, 0), e10 = f.E(1, 0), e20 = f.E(2, 0), e02 = f.E(0, 2), e12 = f.E(1, 2), e22 = f.E(2, 2);
  const T c0 = f.c(0), c1 = f.c(1), c2 = f.c(2);
  const auto pixel = [=](Index j, T d) {
    const T x = T(static_cast<std::int32_t>(x0 + j));  // exact: image widths are far below 2^24
    const T bx = s00 * x + s01y + s02;
    const T ex = e00 * x + e0y + e02, ey = e10 * x + e1y + e12, ez = e20 * x + e2y + e22;
    const T dx = d * ex + c0, dy = d * ey + c1, dz = d * ez + c2;
    const T Pz = d + dz;
    const bool is_clamped = Pz < min_depth;
    const T zz = select(is_clamped, min_depth, Pz);
    const T un = bx + (dx - bx * dz) / zz, vn = by + (dy - by * dz) / zz;
    const T uc = (d * bx + dx) / zz, vc = (d * by + dy) / zz;
    u[j] = select(is_clamped, uc, un);
    v[j] = select(is_clamped, vc, vn);
    z[j] = zz;
    return is_clamped;
  };
  if (depth_stride == 1 && clamped) {  // contiguous rows: the loops vectorise
    INSTA_DM_OMP(simd)
    for (Index j = 0; j < n; ++j) clamped[j] = select(pixel(j, depth[j]), T(1), T(0));
  } else if (depth_stride == 1) {
    INSTA_DM_OMP(simd)
    for (Index j = 0; j < n; ++j) pixel(j, depth[j]);
  } else {
    for (Index j = 0; j < n; ++j) {
      const bool c = pixel(j, depth[j * depth_stride]);
      if (clamped) clamped[j] = c ? T(1) : T(0);
    }
  }
}

/// Per-pixel accumulation of a pose gradient: with P = K_b (R d K_a^-1 p + t) and g = dL/dP,
///     dL/dt = K_b^T sum g,    dL/dr_k = < K_b dR_k K_a^-1, sum g (d p)^T >,
/// so 12 sums (sum g, then sum g (d p)^T row-major) per pixel set are all that is needed.
inline void accumulate_pose_sums(double* sums, const double g[3], double d, double x, double y) {
  const double dp[3] = {d * x, d * y, d};
  for (int i = 0; i < 3; ++i) {
    sums[i] += g[i];
    for (int j = 0; j < 3; ++j) sums[3 + 3 * i + j] += g[i] * dp[j];
  }
}

template <class T>
Vector6<double> pose_gradient_from_sums(const Matrix3<T>& K_a, const Matrix3<T>& K_b, const Vector3<T>& euler,
                                        const double* sums) {
  const Matrix3<double> Kb = K_b.template cast<double>();
  const Matrix3<double> Ka_inv = intrinsics_inverse<double>(K_a.template cast<double>());
  Eigen::Matrix<double, 9, 3> J_R;
  euler2mat<double>(euler.template cast<double>(), J_R);
  Matrix3<double> S;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) S(i, j) = sums[3 + 3 * i + j];
  Vector6<double> g;
  g.head<3>() = Kb.transpose() * Vector3<double>(sums[0], sums[1], sums[2]);
  for (int k = 0; k < 3; ++k)
    g(3 + k) = ((Kb * Eigen::Map<const Matrix3<double>>(J_R.col(k).data()) * Ka_inv).array() * S.array()).sum();
  return g;
}

}  // namespace insta_dm::detail

INSTA_DM_SIMD_WARNINGS_ON
