// insta_dm/camera.hpp: pinhole intrinsics, their change under resizing and upsampling (paper
// eq. 4), back-projection and projection with Jacobians.
//
// Pixel (u, v) has its centre at integer coordinates, u in [0, W-1], v in [0, H-1]. K is upper
// triangular with last row [0, 0, 1]:
//     K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]     (s, the skew, is 0 for every real camera here)
#pragma once

#include <algorithm>
#include <cmath>
#include <optional>
#include <sstream>

#include <Eigen/Core>

#include "detail/check.hpp"
#include "modes.hpp"
#include "se3.hpp"

namespace insta_dm {

template <class T>
using Vector2 = Eigen::Matrix<T, 2, 1>;

/// K from focal lengths and principal point.
template <class T>
Matrix3<T> intrinsics_matrix(T fx, T fy, T cx, T cy) {
  Matrix3<T> K;
  K << fx, T(0), cx, T(0), fy, cy, T(0), T(0), T(1);
  return K;
}

/// Throws std::invalid_argument unless K is finite, upper triangular with last row [0, 0, 1]
/// and positive focal lengths. `function` and `name` go into the message.
template <class T>
void check_intrinsics(const Matrix3<T>& K, const char* function = "check_intrinsics", const char* name = "K") {
  using std::isfinite;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      if (!isfinite(K(i, j))) {
        std::ostringstream os;
        os << "argument '" << name << "' must be finite, got K(" << i << ", " << j << ") = " << K(i, j);
        detail::fail(function, os.str());
      }
  if (!(K(0, 0) > T(0))) {
    std::ostringstream os;
    os << "argument '" << name << "' must have a positive focal length fx = K(0, 0), got " << K(0, 0);
    detail::fail(function, os.str());
  }
  if (!(K(1, 1) > T(0))) {
    std::ostringstream os;
    os << "argument '" << name << "' must have a positive focal length fy = K(1, 1), got " << K(1, 1);
    detail::fail(function, os.str());
  }
  if (K(1, 0) != T(0) || K(2, 0) != T(0) || K(2, 1) != T(0) || K(2, 2) != T(1)) {
    std::ostringstream os;
    os << "argument '" << name << "' must be upper triangular with last row [0, 0, 1], got rows [" << K(1, 0)
       << ", ...] and [" << K(2, 0) << ", " << K(2, 1) << ", " << K(2, 2) << "]";
    detail::fail(function, os.str());
  }
}

/// K^-1 in closed form for K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]].
template <class T>
Matrix3<T> intrinsics_inverse(const Matrix3<T>& K) {
  check_intrinsics(K, "intrinsics_inverse");
  const T fx = K(0, 0), s = K(0, 1), cx = K(0, 2), fy = K(1, 1), cy = K(1, 2);
  Matrix3<T> Ki;
  Ki << T(1) / fx, -s / (fx * fy), (s * cy - cx * fy) / (fx * fy), T(0), T(1) / fy, -cy / fy, T(0), T(0), T(1);
  return Ki;
}

/// K of the same camera after resizing the image by sx horizontally and sy vertically
/// (e.g. sx = W_new / W_old). Linear in K, so its derivative is the map itself.
template <class T>
Matrix3<T> scale_intrinsics(const Matrix3<T>& K, T sx, T sy,
                            IntrinsicsConvention convention = IntrinsicsConvention::exact) {
  check_intrinsics(K, "scale_intrinsics");
  detail::check_positive_finite("scale_intrinsics", "sx", sx);
  detail::check_positive_finite("scale_intrinsics", "sy", sy);
  Matrix3<T> Ks = K;
  Ks.row(0) *= sx;
  Ks.row(1) *= sy;
  if (convention == IntrinsicsConvention::exact) {
    Ks(0, 2) += (sx - T(1)) / T(2);
    Ks(1, 2) += (sy - T(1)) / T(2);
  }
  return Ks;
}

/// K^up of paper eq. 4: the intrinsics of a depth map upsampled by alpha (nearest) for forward
/// warping. exact: f' = alpha f, c' = alpha c + (alpha - 1)/2; reference: c' = alpha c.
template <class T>
Matrix3<T> upsample_intrinsics(const Matrix3<T>& K, T alpha,
                               IntrinsicsConvention convention = IntrinsicsConvention::exact) {
  detail::check_positive_finite("upsample_intrinsics", "alpha", alpha);
  return scale_intrinsics(K, alpha, alpha, convention);
}

/// K of a crop whose top-left pixel is (x0, y0) of the original image: c' = c - (x0, y0).
template <class T>
Matrix3<T> crop_intrinsics(const Matrix3<T>& K, T x0, T y0) {
  check_intrinsics(K, "crop_intrinsics");
  Matrix3<T> Kc = K;
  Kc(0, 2) -= x0;
  Kc(1, 2) -= y0;
  return Kc;
}

/// K of the horizontally mirrored image of width W: u' = W - 1 - u, so cx' = W - 1 - cx (skew flips
/// sign). Used by flip augmentation.
template <class T>
Matrix3<T> flip_intrinsics_horizontally(const Matrix3<T>& K, Index width) {
  check_intrinsics(K, "flip_intrinsics_horizontally");
  if (width < 1) {
    std::ostringstream os;
    os << "argument 'width' must be >= 1, got " << width;
    detail::fail("flip_intrinsics_horizontally", os.str());
  }
  Matrix3<T> Kf = K;
  Kf(0, 2) = T(width - 1) - K(0, 2);
  Kf(0, 1) = -K(0, 1);
  return Kf;
}

/// X = depth * K^-1 [u, v, 1]^T: the 3-D point seen at pixel uv with Z = depth.
/// @param[out] J_X_depth dX/d depth (3x1)   @param[out] J_X_uv dX/d uv (3x2)
template <class T>
Vector3<T> backproject(const Matrix3<T>& K_inv, const Vector2<T>& uv, const T& depth,
                       OptionalJacobian<T, 3, 1> J_X_depth = std::nullopt,
                       OptionalJacobian<T, 3, 2> J_X_uv = std::nullopt) {
  const Vector3<T> ray = K_inv * Vector3<T>(uv(0), uv(1), T(1));
  if (J_X_depth) *J_X_depth = ray;
  if (J_X_uv) *J_X_uv = depth * K_inv.template leftCols<2>();
  return depth * ray;
}

/// uv = (K X)_{0,1} / max(Z, min_depth), the reference's cam2pixel (Z clamped below, not rejected;
/// NaN propagates).
/// @param[out] J_uv_X d uv / dX (2x3); with the clamp active, Z is a constant.
template <class T>
Vector2<T> project(const Matrix3<T>& K, const Vector3<T>& X, const T& min_depth,
                   OptionalJacobian<T, 2, 3> J_uv_X = std::nullopt) {
  const Vector3<T> P = K * X;
  const bool clamped = P(2) < min_depth;  // NaN is not clamped: it propagates
  const T z = clamped ? min_depth : P(2);
  const Vector2<T> uv(P(0) / z, P(1) / z);
  if (J_uv_X) {
    Eigen::Matrix<T, 2, 3> J_uv_P;
    J_uv_P << T(1) / z, T(0), clamped ? T(0) : -uv(0) / z, T(0), T(1) / z, clamped ? T(0) : -uv(1) / z;
    *J_uv_X = J_uv_P * K;
  }
  return uv;
}

}  // namespace insta_dm
