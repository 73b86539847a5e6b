// insta_dm/se3.hpp: rigid motions as 6-vectors, the parametrisation the pose networks regress.
//
// Conventions: docs/conventions.md, "Poses" (xi = [tx, ty, tz, rx, ry, rz], R = Rx Ry Rz,
// P_{a->b} maps camera a into camera b: X_b = R X_a + t).
// Matrix Jacobians use vec(R), the column-major stacking of R: R(i, j) is entry i + 3 j.
// Every function is templated on the scalar, so float, double and ceres::Jet all work.
#pragma once

#include <cmath>
#include <optional>

#include <Eigen/Core>

namespace insta_dm {

template <class T>
using Vector3 = Eigen::Matrix<T, 3, 1>;
template <class T>
using Vector6 = Eigen::Matrix<T, 6, 1>;
template <class T>
using Matrix3 = Eigen::Matrix<T, 3, 3>;
template <class T>
using Matrix34 = Eigen::Matrix<T, 3, 4>;
template <class T, int R, int C>
using OptionalJacobian = std::optional<Eigen::Ref<Eigen::Matrix<T, R, C>>>;

/// mat2euler takes its gimbal-lock branch when cos(ry) = sqrt(R00^2 + R01^2) is below this.
constexpr double kGimbalEpsilon = 1e-6;

/// Elementary rotations about x, y, z by `angle` radians, and their derivatives d/d(angle).
template <class T>
Matrix3<T> rotation_x(const T& a) {
  using std::cos;
  using std::sin;
  Matrix3<T> R;
  R << T(1), T(0), T(0), T(0), cos(a), -sin(a), T(0), sin(a), cos(a);
  return R;
}
template <class T>
Matrix3<T> rotation_y(const T& a) {
  using std::cos;
  using std::sin;
  Matrix3<T> R;
  R << cos(a), T(0), sin(a), T(0), T(1), T(0), -sin(a), T(0), cos(a);
  return R;
}
template <class T>
Matrix3<T> rotation_z(const T& a) {
  using std::cos;
  using std::sin;
  Matrix3<T> R;
  R << cos(a), -sin(a), T(0), sin(a), cos(a), T(0), T(0), T(0), T(1);
  return R;
}

namespace detail {
template <class T>
Matrix3<T> d_rotation_x(const T& a) {
  using std::cos;
  using std::sin;
  Matrix3<T> R;
  R << T(0), T(0), T(0), T(0), -sin(a), -cos(a), T(0), cos(a), -sin(a);
  return R;
}
template <class T>
Matrix3<T> d_rotation_y(const T& a) {
  using std::cos;
  using std::sin;
  Matrix3<T> R;
  R << -sin(a), T(0), cos(a), T(0), T(0), T(0), -cos(a), T(0), -sin(a);
  return R;
}
template <class T>
Matrix3<T> d_rotation_z(const T& a) {
  using std::cos;
  using std::sin;
  Matrix3<T> R;
  R << -sin(a), -cos(a), T(0), cos(a), -sin(a), T(0), T(0), T(0), T(0);
  return R;
}
template <class T>
Eigen::Matrix<T, 9, 1> vec(const Matrix3<T>& M) {
  return Eigen::Map<const Eigen::Matrix<T, 9, 1>>(M.data());
}
}  // namespace detail

/// R = Rx(rx) Ry(ry) Rz(rz) from euler = [rx, ry, rz].
/// @param[out] J_R_euler d vec(R) / d euler (9x3); column k reshaped column-major is dR/d euler_k.
template <class T>
Matrix3<T> euler2mat(const Vector3<T>& euler, OptionalJacobian<T, 9, 3> J_R_euler = std::nullopt) {
  const Matrix3<T> Rx = rotation_x(euler(0)), Ry = rotation_y(euler(1)), Rz = rotation_z(euler(2));
  if (J_R_euler) {
    J_R_euler->col(0) = detail::vec<T>(detail::d_rotation_x(euler(0)) * Ry * Rz);
    J_R_euler->col(1) = detail::vec<T>(Rx * detail::d_rotation_y(euler(1)) * Rz);
    J_R_euler->col(2) = detail::vec<T>(Rx * Ry * detail::d_rotation_z(euler(2)));
  }
  return Rx * Ry * Rz;
}

/// The exact inverse of euler2mat: [rx, ry, rz] with ry in [-pi/2, pi/2], for R = Rx Ry Rz.
/// In the gimbal branch (cos ry < kGimbalEpsilon) only rx + rz (or rx - rz) is determined; we
/// return rz = 0 and rx = atan2(R21, R11).
/// @param[out] J_euler_R d euler / d vec(R) (3x9). In the gimbal branch it is the derivative of
///   that branch's formulas (rz held at 0); Euler angles are not differentiable in R there.
template <class T>
Vector3<T> mat2euler(const Matrix3<T>& R, OptionalJacobian<T, 3, 9> J_euler_R = std::nullopt) {
  using std::atan2;
  using std::sqrt;
  const T cy = sqrt(R(0, 0) * R(0, 0) + R(0, 1) * R(0, 1));  // |cos ry|
  Vector3<T> e;
  e(1) = atan2(R(0, 2), cy);
  const bool gimbal = cy < T(kGimbalEpsilon);
  if (!gimbal) {
    e(0) = atan2(-R(1, 2), R(2, 2));  // R12 = -sin rx cos ry, R22 = cos rx cos ry
    e(2) = atan2(-R(0, 1), R(0, 0));  // R01 = -cos ry sin rz, R00 = cos ry cos rz
  } else {
    e(0) = atan2(R(2, 1), R(1, 1));  // with rz = 0: R21 = sin rx, R11 = cos rx
    e(2) = T(0);
  }
  if (J_euler_R) {
    auto& J = *J_euler_R;
    J.setZero();
    const auto at = [](int i, int j) { return i + 3 * j; };
    const T m = R(0, 2) * R(0, 2) + cy * cy;
    J(1, at(0, 2)) = cy / m;
    if (!gimbal) {
      const T dcy = -R(0, 2) / m;  // d ry / d cy
      J(1, at(0, 0)) = dcy * R(0, 0) / cy;
      J(1, at(0, 1)) = dcy * R(0, 1) / cy;
      const T n = R(1, 2) * R(1, 2) + R(2, 2) * R(2, 2);
      J(0, at(1, 2)) = -R(2, 2) / n;
      J(0, at(2, 2)) = R(1, 2) / n;
      const T q = cy * cy;
      J(2, at(0, 1)) = -R(0, 0) / q;
      J(2, at(0, 0)) = R(0, 1) / q;
    } else {
      const T n = R(2, 1) * R(2, 1) + R(1, 1) * R(1, 1);
      J(0, at(2, 1)) = R(1, 1) / n;
      J(0, at(1, 1)) = -R(2, 1) / n;
    }
  }
  return e;
}

/// [R | t] (3x4) from xi = [tx, ty, tz, rx, ry, rz], the reference's pose_vec2mat.
/// @param[out] J_Rt_pose d vec([R|t]) / d xi (12x6), column-major vec of the 3x4 matrix.
template <class T>
Matrix34<T> pose_vec2mat(const Vector6<T>& xi, OptionalJacobian<T, 12, 6> J_Rt_pose = std::nullopt) {
  Matrix34<T> P;
  Eigen::Matrix<T, 9, 3> J_R;
  P.template leftCols<3>() = J_Rt_pose ? euler2mat<T>(xi.template tail<3>(), J_R) : euler2mat<T>(xi.template tail<3>());
  P.col(3) = xi.template head<3>();
  if (J_Rt_pose) {
    J_Rt_pose->setZero();
    J_Rt_pose->template block<9, 3>(0, 3) = J_R;
    J_Rt_pose->template block<3, 3>(9, 0).setIdentity();
  }
  return P;
}

/// xi from [R | t], the inverse of pose_vec2mat (mat2euler for the angles, with its gimbal branch).
template <class T>
Vector6<T> pose_mat2vec(const Matrix34<T>& P) {
  Vector6<T> xi;
  xi.template head<3>() = P.col(3);
  xi.template tail<3>() = mat2euler<T>(P.template leftCols<3>());
  return xi;
}

/// A rigid motion X_b = R X_a + t as a rotation matrix and a translation: the form to compose,
/// invert and apply motions in (the 6-vector pose above is the form the networks regress).
/// R is assumed orthonormal (inverse() uses R^T). Compose as P_{a->c} = P_{b->c} * P_{a->b}.
template <class T>
struct RigidMotion {
  Matrix3<T> R = Matrix3<T>::Identity();
  Vector3<T> t = Vector3<T>::Zero();

  /// R x + t
  Vector3<T> operator*(const Vector3<T>& x) const { return R * x + t; }
  /// (this * other)(x) = this(other(x)): R = R_this R_other, t = R_this t_other + t_this.
  RigidMotion operator*(const RigidMotion& o) const { return {R * o.R, R * o.t + t}; }
  /// [R^T | -R^T t]
  RigidMotion inverse() const {
    const Matrix3<T> Rt = R.transpose();
    return {Rt, -Rt * t};
  }
  /// [R | t] as 3x4.
  Matrix34<T> matrix() const {
    Matrix34<T> M;
    M.template leftCols<3>() = R;
    M.col(3) = t;
    return M;
  }
  static RigidMotion from_matrix(const Matrix34<T>& M) { return {M.template leftCols<3>(), M.col(3)}; }
  /// The pose vector xi = [tx, ty, tz, rx, ry, rz] of this motion (pose_mat2vec; mat2euler's
  /// gimbal branch applies).
  Vector6<T> pose_vector() const { return pose_mat2vec<T>(matrix()); }
  /// The motion of a pose vector (pose_vec2mat).
  static RigidMotion from_pose_vector(const Vector6<T>& xi) { return from_matrix(pose_vec2mat<T>(xi)); }
};

/// Y = R X + t, the point X of camera a seen from camera b for xi = P_{a->b}.
/// @param[out] J_Y_pose dY/dxi (3x6)   @param[out] J_Y_X dY/dX (3x3) = R
template <class T>
Vector3<T> transform_point(const Vector6<T>& xi, const Vector3<T>& X,
                           OptionalJacobian<T, 3, 6> J_Y_pose = std::nullopt,
                           OptionalJacobian<T, 3, 3> J_Y_X = std::nullopt) {
  Eigen::Matrix<T, 9, 3> J_R;
  const Matrix3<T> R = J_Y_pose ? euler2mat<T>(xi.template tail<3>(), J_R) : euler2mat<T>(xi.template tail<3>());
  if (J_Y_pose) {
    J_Y_pose->template leftCols<3>().setIdentity();
    for (int k = 0; k < 3; ++k)
      J_Y_pose->col(3 + k) = Eigen::Map<const Matrix3<T>>(J_R.col(k).data()) * X;
  }
  if (J_Y_X) *J_Y_X = R;
  return R * X + xi.template head<3>();
}

/// The inverse motion P_{b->a} of xi = P_{a->b}, as a 6-vector: [-R^T t, mat2euler(R^T)].
/// @param[out] J_inv_pose d xi_inv / d xi (6x6)
template <class T>
Vector6<T> pose_inverse(const Vector6<T>& xi, OptionalJacobian<T, 6, 6> J_inv_pose = std::nullopt) {
  Eigen::Matrix<T, 9, 3> J_R;
  const Matrix3<T> R = euler2mat<T>(xi.template tail<3>(), J_R);
  const Vector3<T> t = xi.template head<3>();
  const Matrix3<T> Rt = R.transpose();
  Eigen::Matrix<T, 3, 9> J_e;
  Vector6<T> out;
  out.template head<3>() = -Rt * t;
  out.template tail<3>() = J_inv_pose ? mat2euler<T>(Rt, J_e) : mat2euler<T>(Rt);
  if (J_inv_pose) {
    auto& J = *J_inv_pose;
    J.setZero();
    J.template block<3, 3>(0, 0) = -Rt;
    for (int k = 0; k < 3; ++k) {
      const Matrix3<T> dRt = Eigen::Map<const Matrix3<T>>(J_R.col(k).data()).transpose();
      J.template block<3, 1>(0, 3 + k) = -dRt * t;
      J.template block<3, 1>(3, 3 + k) = J_e * detail::vec<T>(dRt);
    }
  }
  return out;
}

/// The composed motion P_{a->c} = P_{b->c} o P_{a->b}: R = R_bc R_ab, t = R_bc t_ab + t_bc.
/// @param[out] J_ac_bc d xi_ac / d xi_bc (6x6)   @param[out] J_ac_ab d xi_ac / d xi_ab (6x6)
template <class T>
Vector6<T> pose_compose(const Vector6<T>& xi_bc, const Vector6<T>& xi_ab,
                        OptionalJacobian<T, 6, 6> J_ac_bc = std::nullopt,
                        OptionalJacobian<T, 6, 6> J_ac_ab = std::nullopt) {
  Eigen::Matrix<T, 9, 3> J_bc, J_ab;
  const Matrix3<T> R_bc = euler2mat<T>(xi_bc.template tail<3>(), J_bc);
  const Matrix3<T> R_ab = euler2mat<T>(xi_ab.template tail<3>(), J_ab);
  const Vector3<T> t_ab = xi_ab.template head<3>();
  const Matrix3<T> R = R_bc * R_ab;
  Eigen::Matrix<T, 3, 9> J_e;
  Vector6<T> out;
  out.template head<3>() = R_bc * t_ab + xi_bc.template head<3>();
  out.template tail<3>() = (J_ac_bc || J_ac_ab) ? mat2euler<T>(R, J_e) : mat2euler<T>(R);
  if (J_ac_bc) {
    auto& J = *J_ac_bc;
    J.setZero();
    J.template block<3, 3>(0, 0).setIdentity();
    for (int k = 0; k < 3; ++k) {
      const Matrix3<T> dR = Eigen::Map<const Matrix3<T>>(J_bc.col(k).data());
      J.template block<3, 1>(0, 3 + k) = dR * t_ab;
      J.template block<3, 1>(3, 3 + k) = J_e * detail::vec<T>(dR * R_ab);
    }
  }
  if (J_ac_ab) {
    auto& J = *J_ac_ab;
    J.setZero();
    J.template block<3, 3>(0, 0) = R_bc;
    for (int k = 0; k < 3; ++k) {
      const Matrix3<T> dR = Eigen::Map<const Matrix3<T>>(J_ab.col(k).data());
      J.template block<3, 1>(3, 3 + k) = J_e * detail::vec<T>(R_bc * dR);
    }
  }
  return out;
}

}  // namespace insta_dm
