// insta_dm/reprojection.hpp: one target pixel through paper eq. 2, with its per-pixel Jacobians
// (the building block of a direct, photometric method: Gauss-Newton on poses or depths).
//
// A target pixel p_t = (u, v) with depth d = D_t(p_t) and the pose P_{t->s} = [R | t] lands at
//     P = K (R d K^-1 [u, v, 1]^T + t),   Z = max(P_z, min_depth),   p_s = (P_x / Z, P_y / Z)
// (Z is D^sc). The values come from the dense kernels' own per-pixel code
// (detail/reprojection.hpp), so the identity pose returns p_t and d exactly; the Jacobians chain
// those of backproject (camera.hpp) and transform_point (se3.hpp). Where the clamp is active, Z is
// a constant.
#pragma once

#include <cmath>
#include <optional>
#include <sstream>

#include <Eigen/Core>

#include "camera.hpp"
#include "detail/check.hpp"
#include "detail/reprojection.hpp"
#include "se3.hpp"

namespace insta_dm {

/// Where a target pixel lands in the source: p_s, its depth Z there, and whether Z was clamped.
template <class T>
struct PixelReprojection {
  Vector2<T> uv;  ///< p_s = (u_s, v_s), in the source image's pixels
  T z;            ///< Z = max(P_z, min_depth): D^sc, the depth of the point in the source camera
  bool clamped;   ///< P_z < min_depth (the point is behind the source camera): Z = min_depth
};

/// Eq. 2 for one pixel: target pixel uv with depth `depth` under pose = P_{t->s} (both images
/// with intrinsics K). NaN depth propagates; K, pose and min_depth are checked.
/// @param[out] J_uv_pose  d p_s / d pose (2x6), pose = [tx, ty, tz, rx, ry, rz]
/// @param[out] J_uv_depth d p_s / d depth (2x1)
/// @param[out] J_z_pose   d Z / d pose (1x6)      @param[out] J_z_depth d Z / d depth (1x1)
template <class T>
PixelReprojection<T> reproject_pixel(const Matrix3<T>& K, const Vector6<T>& pose, const Vector2<T>& uv,
                                     const T& depth, const T& min_depth,
                                     OptionalJacobian<T, 2, 6> J_uv_pose = std::nullopt,
                                     OptionalJacobian<T, 2, 1> J_uv_depth = std::nullopt,
                                     OptionalJacobian<T, 1, 6> J_z_pose = std::nullopt,
                                     OptionalJacobian<T, 1, 1> J_z_depth = std::nullopt) {
  constexpr const char* fn = "reproject_pixel";
  check_intrinsics(K, fn);
  detail::check_positive_finite(fn, "min_depth", min_depth);
  for (int k = 0; k < 6; ++k) {
    using std::isfinite;
    if (!isfinite(pose(k))) {
      std::ostringstream os;
      os << "argument 'pose' must be finite, got pose[" << k << "] = " << pose(k);
      detail::fail(fn, os.str());
    }
  }
  const auto frame =
      detail::reprojection_frame<T>(K, K, euler2mat<T>(pose.template tail<3>()), pose.template head<3>());
  const auto r = detail::reproject_pixel(frame, uv(0), uv(1), depth, min_depth);
  const PixelReprojection<T> out{Vector2<T>(r.u, r.v), r.z, r.clamped};
  if (!(J_uv_pose || J_uv_depth || J_z_pose || J_z_depth)) return out;

  // (u_s, v_s, Z) from P: u_s = P_x / Z, v_s = P_y / Z, Z = P_z (a constant where clamped).
  Matrix3<T> J_out_P;
  J_out_P << T(1) / r.z, T(0), r.clamped ? T(0) : -r.u / r.z, T(0), T(1) / r.z, r.clamped ? T(0) : -r.v / r.z, T(0),
      T(0), r.clamped ? T(0) : T(1);
  if (J_uv_pose || J_z_pose) {
    // dP/d pose = K dY/d pose, Y = R X + t, X = d K^-1 p.
    Eigen::Matrix<T, 3, 6> J_Y_pose;
    transform_point<T>(pose, backproject<T>(intrinsics_inverse(K), uv, depth), J_Y_pose);
    const Eigen::Matrix<T, 3, 6> J_out_pose = J_out_P * K * J_Y_pose;
    if (J_uv_pose) *J_uv_pose = J_out_pose.template topRows<2>();
    if (J_z_pose) *J_z_pose = J_out_pose.template bottomRows<1>();
  }
  if (J_uv_depth || J_z_depth) {
    const Vector3<T> J_out_depth = J_out_P * r.q;  // dP/d depth = K R K^-1 p = q
    if (J_uv_depth) *J_uv_depth = J_out_depth.template head<2>();
    if (J_z_depth) (*J_z_depth)(0, 0) = J_out_depth(2);
  }
  return out;
}

/// reproject_pixel as one 3-vector (u_s, v_s, Z), with the Jacobians stacked the same way.
/// @param[out] J_out_depth d(u_s, v_s, Z) / d depth (3x1)   @param[out] J_out_pose ... / d pose (3x6)
template <class T>
Vector3<T> reproject(const Matrix3<T>& K, const Vector6<T>& pose, const Vector2<T>& uv, const T& depth,
                     const T& min_depth, OptionalJacobian<T, 3, 1> J_out_depth = std::nullopt,
                     OptionalJacobian<T, 3, 6> J_out_pose = std::nullopt) {
  Eigen::Matrix<T, 2, 6> J_uv_pose;
  Eigen::Matrix<T, 2, 1> J_uv_depth;
  Eigen::Matrix<T, 1, 6> J_z_pose;
  Eigen::Matrix<T, 1, 1> J_z_depth;
  const bool jp = bool(J_out_pose), jd = bool(J_out_depth);
  const auto r = reproject_pixel<T>(K, pose, uv, depth, min_depth,
                                    jp ? OptionalJacobian<T, 2, 6>(J_uv_pose) : std::nullopt,
                                    jd ? OptionalJacobian<T, 2, 1>(J_uv_depth) : std::nullopt,
                                    jp ? OptionalJacobian<T, 1, 6>(J_z_pose) : std::nullopt,
                                    jd ? OptionalJacobian<T, 1, 1>(J_z_depth) : std::nullopt);
  if (jp) *J_out_pose << J_uv_pose, J_z_pose;
  if (jd) *J_out_depth << J_uv_depth, J_z_depth;
  return Vector3<T>(r.uv(0), r.uv(1), r.z);
}

}  // namespace insta_dm
