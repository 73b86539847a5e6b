// Conventions and derivatives of insta_dm/se3.hpp.
#include <catch2/catch.hpp>

#include <cmath>

#include <insta_dm/se3.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::numeric_jacobian;
using insta_dm::test::relative_error;
using insta_dm::test::Rng;
using Jet6 = ceres::Jet<double, 6>;
using Jet3 = ceres::Jet<double, 3>;

namespace {
const double kPi = std::acos(-1.0);

Eigen::VectorXd vec9(const Matrix3<double>& R) { return Eigen::Map<const Eigen::Matrix<double, 9, 1>>(R.data()); }
Matrix3<double> unvec9(const Eigen::VectorXd& v) { return Eigen::Map<const Matrix3<double>>(v.data()); }
}  // namespace

TEST_CASE("quarter turns about each axis follow the right-hand rule", "[se3][convention]") {
  const Vector3<double> ex(1, 0, 0), ey(0, 1, 0), ez(0, 0, 1);
  const double q = kPi / 2;
  CHECK((euler2mat<double>(Vector3<double>(q, 0, 0)) * ey - ez).norm() < 1e-15);  // Rx: y -> z
  CHECK((euler2mat<double>(Vector3<double>(0, q, 0)) * ez - ex).norm() < 1e-15);  // Ry: z -> x
  CHECK((euler2mat<double>(Vector3<double>(0, 0, q)) * ex - ey).norm() < 1e-15);  // Rz: x -> y
}

TEST_CASE("euler2mat composes as R = Rx Ry Rz (z applied first)", "[se3][convention]") {
  const double q = kPi / 2;
  // Rz first: x -> y; then Ry leaves y; then Rx: y -> z. So x -> z.
  const Matrix3<double> R = euler2mat<double>(Vector3<double>(q, q, q));
  CHECK((R * Vector3<double>(1, 0, 0) - Vector3<double>(0, 0, 1)).norm() < 1e-15);
  // Any order other than x-y-z sends x elsewhere: Rz Ry Rx x = Rz Ry x = Rz (0,0,-1) = (0,0,-1).
  const Matrix3<double> zyx = rotation_z(q) * rotation_y(q) * rotation_x(q);
  CHECK((zyx * Vector3<double>(1, 0, 0) - Vector3<double>(0, 0, -1)).norm() < 1e-15);
  Rng rng(1);
  const Vector3<double> e = rng.vector<3>(-1, 1);
  CHECK((euler2mat<double>(e) - rotation_x(e(0)) * rotation_y(e(1)) * rotation_z(e(2))).norm() < 1e-15);
}

TEST_CASE("pose maps camera a into camera b: X_b = R X_a + t", "[se3][convention]") {
  Vector6<double> xi;
  xi << 1, 2, 3, 0, 0, kPi / 2;
  const Vector3<double> Y = transform_point<double>(xi, Vector3<double>(1, 0, 0));
  CHECK((Y - Vector3<double>(1, 3, 3)).norm() < 1e-15);
  const Matrix34<double> P = pose_vec2mat<double>(xi);
  CHECK((P.col(3) - Vector3<double>(1, 2, 3)).norm() == 0);
  CHECK((P.leftCols<3>() - rotation_z(kPi / 2)).norm() < 1e-15);
}

TEST_CASE("mat2euler inverts euler2mat, including ry beyond +-1 rad", "[se3]") {
  Rng rng(2);
  for (int i = 0; i < 200; ++i) {
    Vector3<double> e(rng.uniform(-3.1, 3.1), rng.uniform(-1.55, 1.55), rng.uniform(-3.1, 3.1));
    const Vector3<double> back = mat2euler<double>(euler2mat<double>(e));
    CHECK((back - e).norm() < 1e-12);
  }
}

TEST_CASE("mat2euler gimbal branch on each side of kGimbalEpsilon", "[se3][gimbal]") {
  for (double sign : {1.0, -1.0}) {
    const double rx = 0.3, rz = -0.2;
    // Just outside the branch: cos(ry) = 10 * eps, the regular formulas still recover all three.
    const double ry_regular = sign * std::acos(10 * kGimbalEpsilon);
    const Vector3<double> e(rx, ry_regular, rz);
    const Vector3<double> back = mat2euler<double>(euler2mat<double>(e));
    CHECK(std::abs(back(1) - ry_regular) < 1e-9);
    CHECK(std::abs(back(0) - rx) < 1e-6);
    CHECK(std::abs(back(2) - rz) < 1e-6);
    // Inside (cos ry = eps / 10): only rx + sign * rz is determined; we return rz = 0 and the same R.
    const double ry_gimbal = sign * std::acos(0.1 * kGimbalEpsilon);
    const Matrix3<double> R = euler2mat<double>(Vector3<double>(rx, ry_gimbal, rz));
    const Vector3<double> g = mat2euler<double>(R);
    CHECK(g(2) == 0.0);
    CHECK(std::abs(g(1) - ry_gimbal) < 1e-9);
    CHECK(std::abs(g(0) - (rx + sign * rz)) < 1e-6);
    CHECK((euler2mat<double>(g) - R).norm() < 1e-6);
  }
  // Exactly at ry = pi/2 the branch returns rx + rz and rebuilds R to rounding.
  const Matrix3<double> R = euler2mat<double>(Vector3<double>(0.4, kPi / 2, 0.1));
  const Vector3<double> g = mat2euler<double>(R);
  CHECK(std::abs(g(0) - 0.5) < 1e-12);
  CHECK((euler2mat<double>(g) - R).norm() < 1e-12);
}

TEST_CASE("pose_inverse and pose_compose are exact inverses and compose like matrices", "[se3]") {
  Rng rng(3);
  for (int i = 0; i < 50; ++i) {
    Vector6<double> a, b;
    a << rng.vector<3>(-2, 2), rng.vector<3>(-1.2, 1.2);
    b << rng.vector<3>(-2, 2), rng.vector<3>(-1.2, 1.2);
    const Vector6<double> id = pose_compose<double>(pose_inverse<double>(a), a);
    CHECK(id.norm() < 1e-12);
    CHECK((pose_inverse<double>(pose_inverse<double>(a)) - a).norm() < 1e-12);
    // compose(b, a) applied to X equals b(a(X))
    const Vector3<double> X = rng.vector<3>(-5, 5);
    const Vector6<double> ba = pose_compose<double>(b, a);
    CHECK((transform_point<double>(ba, X) - transform_point<double>(b, transform_point<double>(a, X))).norm() < 1e-12);
    // pose_vec2mat / pose_mat2vec round trip
    CHECK((pose_mat2vec<double>(pose_vec2mat<double>(a)) - a).norm() < 1e-12);
  }
}

TEST_CASE("RigidMotion: known answers for apply, compose, inverse; agrees with the 6-vector forms", "[se3][convention]") {
  const double q = std::acos(-1.0) / 2;  // a quarter turn about z: x -> y
  RigidMotion<double> A;
  A.R = rotation_z(q);
  A.t = Vector3<double>(1, 0, 0);
  RigidMotion<double> B;
  B.t = Vector3<double>(0, 2, 0);
  CHECK(RigidMotion<double>{}.R == Matrix3<double>::Identity());  // default: the identity motion
  CHECK(RigidMotion<double>{}.t == Vector3<double>::Zero());
  const Vector3<double> x(1, 0, 0);
  CHECK((A * x - Vector3<double>(1, 1, 0)).norm() < 1e-15);  // R x + t = (0, 1, 0) + (1, 0, 0)
  // (A * B)(x) = A(B(x)): B(x) = (1, 2, 0), A of it = (-2, 1, 0) + (1, 0, 0)
  CHECK(((A * B) * x - Vector3<double>(-1, 1, 0)).norm() < 1e-15);
  CHECK(((A * B) * x - A * (B * x)).norm() < 1e-15);
  // A^-1(y) = R^T (y - t): A^-1(1, 1, 0) = Rz(-q) (0, 1, 0) = (1, 0, 0)
  CHECK((A.inverse() * Vector3<double>(1, 1, 0) - x).norm() < 1e-15);
  const RigidMotion<double> I = A.inverse() * A;
  CHECK((I.R - Matrix3<double>::Identity()).norm() < 1e-15);
  CHECK(I.t.norm() < 1e-15);
  // matrix / from_matrix, and the 6-vector pose: xi = [t, 0, 0, q] for A
  Vector6<double> xi_A;
  xi_A << 1, 0, 0, 0, 0, q;
  CHECK((A.pose_vector() - xi_A).norm() < 1e-15);
  CHECK((RigidMotion<double>::from_pose_vector(xi_A).matrix() - A.matrix()).norm() < 1e-15);
  const Matrix34<double> M = A.matrix();
  CHECK(M.leftCols<3>() == A.R);
  CHECK(M.col(3) == A.t);
  CHECK(RigidMotion<double>::from_matrix(M).R == A.R);
  CHECK(RigidMotion<double>::from_matrix(M).t == A.t);
  Rng rng(31);
  for (int i = 0; i < 50; ++i) {
    Vector6<double> a, b;
    a << rng.vector<3>(-2, 2), rng.vector<3>(-1.2, 1.2);
    b << rng.vector<3>(-2, 2), rng.vector<3>(-1.2, 1.2);
    const auto Ma = RigidMotion<double>::from_pose_vector(a), Mb = RigidMotion<double>::from_pose_vector(b);
    CHECK((Ma.matrix() - pose_vec2mat<double>(a)).norm() == 0.0);
    CHECK((Ma.pose_vector() - a).norm() < 1e-12);
    CHECK(((Mb * Ma).pose_vector() - pose_compose<double>(b, a)).norm() < 1e-12);
    CHECK((Ma.inverse().pose_vector() - pose_inverse<double>(a)).norm() < 1e-12);
    const Vector3<double> X = rng.vector<3>(-5, 5);
    CHECK((Ma * X - transform_point<double>(a, X)).norm() < 1e-12);
  }
  // float instantiation
  const auto Af = RigidMotion<float>::from_pose_vector(xi_A.cast<float>());
  CHECK((Af * Vector3<float>(1, 0, 0) - Vector3<float>(1, 1, 0)).norm() < 1e-6f);
}

TEST_CASE("euler2mat Jacobian: finite differences and dual numbers", "[se3][derivative]") {
  Rng rng(4);
  for (int i = 0; i < 20; ++i) {
    const Vector3<double> e = rng.vector<3>(-1.3, 1.3);
    Eigen::Matrix<double, 9, 3> J;
    euler2mat<double>(e, J);
    const auto f = [](const Eigen::VectorXd& x) { return vec9(euler2mat<double>(Vector3<double>(x))); };
    CHECK(relative_error(J, numeric_jacobian(f, e)) < 1e-8);
    const Matrix3<Jet3> Rj = euler2mat<Jet3>(test::make_jets<3, 3>(e));
    for (int k = 0; k < 9; ++k) CHECK((J.row(k).transpose() - Rj.data()[k].v).norm() < 1e-14);
  }
}

TEST_CASE("mat2euler Jacobian: finite differences, regular and gimbal branches", "[se3][derivative]") {
  Rng rng(5);
  for (int i = 0; i < 20; ++i) {
    const Vector3<double> e = rng.vector<3>(-1.3, 1.3);
    const Matrix3<double> R = euler2mat<double>(e);
    Eigen::Matrix<double, 3, 9> J;
    mat2euler<double>(R, J);
    // mat2euler is defined on all 3x3 matrices near R; differentiate it as such.
    const auto f = [](const Eigen::VectorXd& x) { return Eigen::VectorXd(mat2euler<double>(unvec9(x))); };
    CHECK(relative_error(J, numeric_jacobian(f, vec9(R))) < 1e-7);
    // Along the manifold: J_euler_R * J_R_euler = I.
    Eigen::Matrix<double, 9, 3> JR;
    euler2mat<double>(e, JR);
    CHECK(((J * JR) - Matrix3<double>::Identity()).norm() < 1e-10);
  }
  // Gimbal branch: at ry = pi/2, turning rx changes the returned rx one for one.
  const Vector3<double> e(0.2, kPi / 2, 0.0);
  Eigen::Matrix<double, 9, 3> JR;
  const Matrix3<double> R = euler2mat<double>(e, JR);
  Eigen::Matrix<double, 3, 9> J;
  mat2euler<double>(R, J);
  const Vector3<double> d = J * JR.col(0);
  CHECK(std::abs(d(0) - 1) < 1e-12);
  CHECK(std::abs(d(2)) == 0);
}

TEST_CASE("pose_vec2mat, transform_point, pose_inverse, pose_compose Jacobians", "[se3][derivative]") {
  Rng rng(6);
  for (int i = 0; i < 20; ++i) {
    Vector6<double> a, b;
    a << rng.vector<3>(-2, 2), rng.vector<3>(-1.2, 1.2);
    b << rng.vector<3>(-2, 2), rng.vector<3>(-1.2, 1.2);
    const Vector3<double> X = rng.vector<3>(-5, 5);

    Eigen::Matrix<double, 12, 6> J_P;
    pose_vec2mat<double>(a, J_P);
    const auto fP = [](const Eigen::VectorXd& x) {
      const Matrix34<double> P = pose_vec2mat<double>(Vector6<double>(x));
      return Eigen::VectorXd(Eigen::Map<const Eigen::Matrix<double, 12, 1>>(P.data()));
    };
    CHECK(relative_error(J_P, numeric_jacobian(fP, a)) < 1e-8);

    Eigen::Matrix<double, 3, 6> J_Y_pose;
    Matrix3<double> J_Y_X;
    transform_point<double>(a, X, J_Y_pose, J_Y_X);
    const auto fY = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(transform_point<double>(Vector6<double>(x), X)); };
    const auto fX = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(transform_point<double>(a, Vector3<double>(x))); };
    CHECK(relative_error(J_Y_pose, numeric_jacobian(fY, a)) < 1e-8);
    CHECK(relative_error(J_Y_X, numeric_jacobian(fX, X)) < 1e-8);
    // Dual numbers give the same Jacobian.
    const Vector3<Jet6> Yj = transform_point<Jet6>(test::make_jets<6, 6>(a), X.cast<Jet6>());
    CHECK((test::jet_jacobian<6, 3>(Yj) - J_Y_pose).norm() < 1e-12);

    Eigen::Matrix<double, 6, 6> J_inv;
    pose_inverse<double>(a, J_inv);
    const auto fI = [](const Eigen::VectorXd& x) { return Eigen::VectorXd(pose_inverse<double>(Vector6<double>(x))); };
    CHECK(relative_error(J_inv, numeric_jacobian(fI, a)) < 1e-7);
    const Vector6<Jet6> Ij = pose_inverse<Jet6>(test::make_jets<6, 6>(a));
    CHECK((test::jet_jacobian<6, 6>(Ij) - J_inv).norm() < 1e-10);

    Eigen::Matrix<double, 6, 6> J_b, J_a;
    pose_compose<double>(b, a, J_b, J_a);
    const auto fb = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(pose_compose<double>(Vector6<double>(x), a)); };
    const auto fa = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(pose_compose<double>(b, Vector6<double>(x))); };
    CHECK(relative_error(J_b, numeric_jacobian(fb, b)) < 1e-7);
    CHECK(relative_error(J_a, numeric_jacobian(fa, a)) < 1e-7);
  }
}

TEST_CASE("float instantiation agrees with double", "[se3]") {
  Vector6<double> a;
  a << 0.1, -0.2, 0.3, 0.05, -0.02, 0.01;
  const Vector6<float> af = a.cast<float>();
  CHECK((pose_inverse<float>(af).cast<double>() - pose_inverse<double>(a)).norm() < 1e-6);
  Eigen::Matrix<float, 6, 6> Jf;
  Eigen::Matrix<double, 6, 6> Jd;
  pose_inverse<float>(af, Jf);
  pose_inverse<double>(a, Jd);
  CHECK((Jf.cast<double>() - Jd).norm() < 1e-5);
}
