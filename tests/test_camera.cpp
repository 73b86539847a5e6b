// Conventions, derivatives and errors of insta_dm/camera.hpp.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>

#include <insta_dm/camera.hpp>
#include <insta_dm/detail/camera_checks.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::numeric_jacobian;
using insta_dm::test::relative_error;
using insta_dm::test::Rng;
using Jet3 = ceres::Jet<double, 3>;
using Catch::Matchers::Contains;

namespace {
Matrix3<double> kitti_like() { return intrinsics_matrix(241.7, 246.3, 204.1, 62.8); }
}  // namespace

TEST_CASE("intrinsics_inverse is the inverse, skew included", "[camera]") {
  Matrix3<double> K = kitti_like();
  CHECK((K * intrinsics_inverse(K) - Matrix3<double>::Identity()).norm() < 1e-14);
  K(0, 1) = 0.7;
  CHECK((K * intrinsics_inverse(K) - Matrix3<double>::Identity()).norm() < 1e-14);
}

TEST_CASE("upsampling intrinsics: exact centre-aligned vs the reference's alpha*c", "[camera][convention]") {
  const Matrix3<double> K = intrinsics_matrix(100.0, 80.0, 50.0, 20.0);
  const Matrix3<double> Ke = upsample_intrinsics(K, 2.0, IntrinsicsConvention::exact);
  const Matrix3<double> Kr = upsample_intrinsics(K, 2.0, IntrinsicsConvention::reference);
  CHECK(Ke(0, 0) == 200.0);
  CHECK(Ke(1, 1) == 160.0);
  CHECK(Ke(0, 2) == 100.5);  // 2 * 50 + (2 - 1) / 2
  CHECK(Ke(1, 2) == 40.5);
  CHECK(Kr(0, 2) == 100.0);  // 2 * 50
  CHECK(Kr(1, 2) == 40.0);
  const Matrix3<double> K3 = upsample_intrinsics(K, 3.0, IntrinsicsConvention::exact);
  CHECK(K3(0, 2) == 151.0);  // 3 * 50 + 1
  // The exact convention maps the centre of original pixel u to the centre of its alpha x alpha
  // block: sub-pixels alpha*u .. alpha*u + alpha - 1 average to alpha*u + (alpha - 1)/2.
  for (double alpha : {2.0, 3.0}) {
    const Matrix3<double> Ka = upsample_intrinsics(K, alpha);
    const Vector3<double> X(0.3, -0.2, 4.0);
    const Vector2<double> uv = project<double>(K, X, 1e-3);
    const Vector2<double> uva = project<double>(Ka, X, 1e-3);
    CHECK(std::abs(uva(0) - (alpha * uv(0) + (alpha - 1) / 2)) < 1e-12);
    CHECK(std::abs(uva(1) - (alpha * uv(1) + (alpha - 1) / 2)) < 1e-12);
  }
}

TEST_CASE("scale, crop and flip intrinsics", "[camera][convention]") {
  const Matrix3<double> K = intrinsics_matrix(100.0, 80.0, 50.0, 20.0);
  // Halving an image: pixel centres 0,1 -> 0.25 ... c' = c/2 - 1/4 under the exact convention.
  const Matrix3<double> Kh = scale_intrinsics(K, 0.5, 0.5);
  CHECK(Kh(0, 0) == 50.0);
  CHECK(Kh(0, 2) == 24.75);
  CHECK(scale_intrinsics(K, 0.5, 0.25, IntrinsicsConvention::reference)(1, 2) == 5.0);
  const Matrix3<double> Kc = crop_intrinsics(K, 10.0, 5.0);
  CHECK(Kc(0, 2) == 40.0);
  CHECK(Kc(1, 2) == 15.0);
  // A point projecting to u in the original projects to W - 1 - u in the mirrored image (X -> -X).
  const Matrix3<double> Kf = flip_intrinsics_horizontally(K, 120);
  const Vector3<double> X(0.7, 0.1, 3.0);
  const double u = project<double>(K, X, 1e-3)(0);
  const double uf = project<double>(Kf, Vector3<double>(-X(0), X(1), X(2)), 1e-3)(0);
  CHECK(std::abs(uf - (119 - u)) < 1e-12);
}

TEST_CASE("bad intrinsics are rejected with a message naming the problem", "[camera][errors]") {
  Matrix3<double> K = intrinsics_matrix(100.0, 80.0, 50.0, 20.0);
  K(0, 0) = 0;
  CHECK_THROWS_WITH(intrinsics_inverse(K), Contains("intrinsics_inverse") && Contains("fx") && Contains("got 0"));
  K(0, 0) = 100;
  K(1, 1) = -3;
  CHECK_THROWS_WITH(intrinsics_inverse(K), Contains("fy") && Contains("got -3"));
  K(1, 1) = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_WITH(intrinsics_inverse(K), Contains("must be finite") && Contains("K(1, 1)"));
  K(1, 1) = 80;
  K(2, 2) = 2;
  CHECK_THROWS_WITH(intrinsics_inverse(K), Contains("last row [0, 0, 1]"));
  K(2, 2) = 1;
  CHECK_THROWS_AS(upsample_intrinsics(K, 0.0), std::invalid_argument);
  CHECK_THROWS_WITH(upsample_intrinsics(K, -2.0), Contains("'alpha'") && Contains("got -2"));
  CHECK_THROWS_WITH(scale_intrinsics(K, 1.0, std::numeric_limits<double>::infinity()), Contains("'sy'"));
  CHECK_THROWS_WITH(flip_intrinsics_horizontally(K, 0), Contains("'width'") && Contains("got 0"));
}

TEST_CASE("backproject and project are inverse, with Jacobians", "[camera][derivative]") {
  const Matrix3<double> K = kitti_like();
  const Matrix3<double> Ki = intrinsics_inverse(K);
  Rng rng(11);
  for (int i = 0; i < 30; ++i) {
    const Vector2<double> uv(rng.uniform(0, 415), rng.uniform(0, 127));
    const double d = rng.uniform(1, 80);
    Vector3<double> J_X_d;
    Eigen::Matrix<double, 3, 2> J_X_uv;
    const Vector3<double> X = backproject<double>(Ki, uv, d, J_X_d, J_X_uv);
    CHECK(std::abs(X(2) - d) < 1e-12);
    Eigen::Matrix<double, 2, 3> J_uv_X;
    CHECK((project<double>(K, X, 1e-3, J_uv_X) - uv).norm() < 1e-10);
    const auto fd = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(backproject<double>(Ki, uv, x(0))); };
    const auto fuv = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(backproject<double>(Ki, Vector2<double>(x), d)); };
    const auto fX = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(project<double>(K, Vector3<double>(x), 1e-3)); };
    CHECK(relative_error(J_X_d, numeric_jacobian(fd, Eigen::VectorXd::Constant(1, d))) < 1e-8);
    CHECK(relative_error(J_X_uv, numeric_jacobian(fuv, uv)) < 1e-8);
    CHECK(relative_error(J_uv_X, numeric_jacobian(fX, X, 1e-5)) < 1e-7);
    // Dual numbers agree with the hand-derived projection Jacobian.
    const Vector2<Jet3> uvj = project<Jet3>(K.cast<Jet3>(), test::make_jets<3, 3>(X), Jet3(1e-3));
    CHECK((test::jet_jacobian<3, 2>(uvj) - J_uv_X).norm() < 1e-10);
  }
}

TEST_CASE("project clamps Z at min_depth and then has no Z derivative", "[camera]") {
  const Matrix3<double> K = intrinsics_matrix(100.0, 100.0, 10.0, 10.0);
  Eigen::Matrix<double, 2, 3> J;
  const Vector2<double> uv = project<double>(K, Vector3<double>(0.001, 0.002, -1.0), 0.01, J);
  // P = K X = (0.001*100 - 10, 0.002*100 - 10, -1); divided by the clamp 0.01
  CHECK(std::abs(uv(0) - (0.1 - 10.0) / 0.01) < 1e-9);
  CHECK(std::abs(uv(1) - (0.2 - 10.0) / 0.01) < 1e-9);
  CHECK(J(0, 2) == Approx(10.0 / 0.01));  // only through cx * Z in the numerator
  CHECK(J(0, 0) == Approx(100.0 / 0.01));
}

TEST_CASE("the per-batch camera checks every dense operation shares (detail/camera_checks.hpp)", "[camera][errors]") {
  Tensor<double, 3> K({2, 3, 3});
  Tensor<double, 2> pose({2, 6});
  Tensor<double, 3> t({2, 2, 3});
  for (Index b = 0; b < 2; ++b) {
    const Matrix3<double> Kb = intrinsics_matrix(10.0, 11.0, 4.0, 3.0);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(b, i, j) = Kb(i, j);
  }
  const auto check = [&] {
    detail::check_batch_cameras("op", K.cview(), detail::finite_parameter("pose", pose.cview()),
                                detail::finite_parameter("translation", t.cview()));
  };
  CHECK_NOTHROW(check());
  CHECK(detail::read_matrix3(K.cview(), 1)(0, 2) == 4.0);
  pose(1, 4) = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_WITH(check(), Contains("op: argument 'pose' must be finite, got pose[1][4] = nan"));
  pose(1, 4) = 0;
  t(0, 1, 2) = std::numeric_limits<double>::infinity();
  CHECK_THROWS_WITH(check(), Contains("argument 'translation' must be finite, got translation[0][1][2] = inf"));
  t(0, 1, 2) = 0;
  K(1, 0, 0) = -1;  // image 1's K fails before any parameter of image 1 is read
  pose(1, 0) = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_WITH(check(), Contains("'K[1]'"));
}
