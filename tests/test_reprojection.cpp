// insta_dm/reprojection.hpp: one pixel through eq. 2 and its Jacobians J_uv_pose, J_uv_depth,
// J_z_pose, J_z_depth: known answers, finite differences, dual numbers, the dense kernel, errors.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <vector>

#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/reprojection.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::numeric_jacobian;
using insta_dm::test::relative_error;
using insta_dm::test::Rng;
using Catch::Matchers::Contains;

namespace {
Matrix3<double> kitti_like() { return intrinsics_matrix(241.7, 246.3, 204.1, 62.8); }

struct Jacobians {
  Eigen::Matrix<double, 2, 6> uv_pose;
  Eigen::Matrix<double, 2, 1> uv_depth;
  Eigen::Matrix<double, 1, 6> z_pose;
  Eigen::Matrix<double, 1, 1> z_depth;
};

PixelReprojection<double> with_jacobians(const Matrix3<double>& K, const Vector6<double>& xi, const Vector2<double>& uv,
                                         double d, double min_depth, Jacobians& J) {
  return reproject_pixel<double>(K, xi, uv, d, min_depth, J.uv_pose, J.uv_depth, J.z_pose, J.z_depth);
}
}  // namespace

TEST_CASE("reproject_pixel: the identity pose returns the pixel and the depth exactly", "[reprojection][convention]") {
  const Matrix3<double> K = kitti_like();
  const Vector6<double> id = Vector6<double>::Zero();
  for (double u : {0.0, 17.25, 415.0})
    for (double v : {0.0, 63.5, 127.0}) {
      Jacobians J;
      const auto r = with_jacobians(K, id, Vector2<double>(u, v), 7.3, 1e-3, J);
      CHECK(r.uv(0) == u);  // bit for bit
      CHECK(r.uv(1) == v);
      CHECK(r.z == 7.3);
      CHECK_FALSE(r.clamped);
      // Without motion the pixel does not move with depth (up to rounding of 1/Z u - u/Z); Z is the depth.
      CHECK(J.uv_depth.cwiseAbs().maxCoeff() < 1e-15 * 415.0);
      CHECK(J.z_depth(0, 0) == 1.0);
      // The classic direct-method Jacobian at the identity (x, y the normalised coordinates, Z = d):
      //   du/dt = fx [1/Z, 0, -x/Z], du/dr = fx [-x y, 1 + x^2, -y]
      //   dv/dt = fy [0, 1/Z, -y/Z], dv/dr = fy [-(1 + y^2), x y, x]
      const double fx = K(0, 0), fy = K(1, 1), Z = 7.3;
      const double x = (u - K(0, 2)) / fx, y = (v - K(1, 2)) / fy;
      Eigen::Matrix<double, 2, 6> want;
      want << fx / Z, 0, -fx * x / Z, -fx * x * y, fx * (1 + x * x), -fx * y,  //
          0, fy / Z, -fy * y / Z, -fy * (1 + y * y), fy * x * y, fy * x;
      CHECK((J.uv_pose - want).cwiseAbs().maxCoeff() < 1e-12 * want.cwiseAbs().maxCoeff());
      Eigen::Matrix<double, 1, 6> want_z;
      want_z << 0, 0, 1, Z * y, -Z * x, 0;  // Z' = Z + tz + (omega x X)_z = Z + tz + rx Y - ry X
      CHECK((J.z_pose - want_z).cwiseAbs().maxCoeff() < 1e-12 * Z);
    }
}

TEST_CASE("reproject_pixel: a translation tx shifts u by fx tx / d", "[reprojection][convention]") {
  const Matrix3<double> K = kitti_like();
  const double tx = 0.25, d = 4.0, fx = K(0, 0);
  Vector6<double> xi = Vector6<double>::Zero();
  xi(0) = tx;
  Jacobians J;
  const auto r = with_jacobians(K, xi, Vector2<double>(100.0, 40.0), d, 1e-3, J);
  CHECK(r.uv(0) == Approx(100.0 + fx * tx / d).epsilon(1e-15));
  CHECK(r.uv(1) == 40.0);
  CHECK(r.z == d);
  CHECK(J.uv_depth(0) == Approx(-fx * tx / (d * d)).epsilon(1e-14));  // d/dd (fx tx / d)
  CHECK(J.uv_depth(1) == Approx(0.0).margin(1e-15 * 40.0));
  // tz: the source camera 1 m back (X_s = X_t + (0, 0, 1)) sees the point at Z = d + 1, nearer the centre.
  xi << 0, 0, 1.0, 0, 0, 0;
  const auto b = reproject_pixel<double>(K, xi, Vector2<double>(100.0, 40.0), d, 1e-3);
  CHECK(b.z == Approx(d + 1.0).epsilon(1e-15));
  CHECK(b.uv(0) == Approx(K(0, 2) + (100.0 - K(0, 2)) * d / (d + 1.0)).epsilon(1e-14));
  CHECK(b.uv(1) == Approx(K(1, 2) + (40.0 - K(1, 2)) * d / (d + 1.0)).epsilon(1e-14));
}

TEST_CASE("reproject_pixel: behind the source camera Z is clamped and constant", "[reprojection][convention]") {
  const Matrix3<double> K = kitti_like();
  Vector6<double> xi;
  xi << 0.1, 0.0, -5.0, 0.0, 0.02, 0.0;  // the source camera 5 m ahead of a point at depth 3
  Jacobians J;
  const auto r = with_jacobians(K, xi, Vector2<double>(150.0, 70.0), 3.0, 1e-3, J);
  CHECK(r.clamped);
  CHECK(r.z == 1e-3);
  CHECK(J.z_pose.cwiseAbs().maxCoeff() == 0.0);
  CHECK(J.z_depth(0, 0) == 0.0);
}

TEST_CASE("reproject_pixel: Jacobians by finite differences", "[reprojection][derivative]") {
  Rng rng(151);
  const Matrix3<double> K = kitti_like();
  int clamped = 0;
  for (int i = 0; i < 40; ++i) {
    Vector6<double> xi;
    xi << rng.vector<3>(-0.8, 0.8), rng.vector<3>(-0.2, 0.2);  // generic, away from zero
    const Vector2<double> uv(rng.uniform(0, 415), rng.uniform(0, 127));
    // a few negative depths: the point is behind the source camera, the clamped branch
    const double d = i % 8 == 7 ? rng.uniform(-6, -2) : rng.uniform(2, 60);
    Jacobians J;
    const auto r = with_jacobians(K, xi, uv, d, 1e-3, J);
    clamped += r.clamped;
    const auto f = [&](const Vector6<double>& p, double dd) {
      const auto q = reproject_pixel<double>(K, p, uv, dd, 1e-3);
      REQUIRE(q.clamped == r.clamped);  // the steps stay on one branch
      return Eigen::Vector3d(q.uv(0), q.uv(1), q.z);
    };
    const auto fp = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(f(Vector6<double>(x), d)); };
    const auto fd = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(f(xi, x(0))); };
    const Eigen::MatrixXd Np = numeric_jacobian(fp, xi), Nd = numeric_jacobian(fd, Eigen::VectorXd::Constant(1, d), 1e-5);
    INFO("draw " << i << ", clamped " << r.clamped);
    CHECK(relative_error(J.uv_pose, Np.topRows(2)) < 1e-7);
    CHECK(relative_error(J.z_pose, Np.bottomRows(1)) < 1e-7);
    CHECK(relative_error(J.uv_depth, Nd.topRows(2)) < 1e-7);
    CHECK(relative_error(J.z_depth, Nd.bottomRows(1)) < 1e-7);
  }
  CHECK(clamped >= 3);
  CHECK(clamped < 40);
}

TEST_CASE("reproject_pixel: Jacobians by dual numbers", "[reprojection][derivative]") {
  using J7 = ceres::Jet<double, 7>;
  Rng rng(152);
  const Matrix3<double> K = kitti_like();
  for (int i = 0; i < 20; ++i) {
    Vector6<double> xi;
    xi << rng.vector<3>(-0.5, 0.5), rng.vector<3>(-0.1, 0.1);
    const Vector2<double> uv(rng.uniform(0, 415), rng.uniform(0, 127));
    const double d = rng.uniform(3, 60);
    Jacobians J;
    const auto r = with_jacobians(K, xi, uv, d, 1e-3, J);
    const auto rj = reproject_pixel<J7>(K.cast<J7>(), test::make_jets<7, 6>(xi), uv.cast<J7>(), J7(d, 6), J7(1e-3));
    const Eigen::Matrix<J7, 3, 1> out(rj.uv(0), rj.uv(1), rj.z);
    const Eigen::Matrix<double, 3, 7> Jj = test::jet_jacobian<7, 3>(out);
    CHECK((test::jet_values<7, 3>(out) - Eigen::Vector3d(r.uv(0), r.uv(1), r.z)).norm() < 1e-12);
    CHECK((Jj.topLeftCorner<2, 6>() - J.uv_pose).norm() < 1e-10 * J.uv_pose.norm());
    CHECK((Jj.topRightCorner<2, 1>() - J.uv_depth).norm() < 1e-10 * std::max(1.0, J.uv_depth.norm()));
    CHECK((Jj.bottomLeftCorner<1, 6>() - J.z_pose).norm() < 1e-10 * J.z_pose.norm());
    CHECK(std::abs(Jj(2, 6) - J.z_depth(0, 0)) < 1e-12);
  }
}

TEST_CASE("reproject_pixel agrees with the dense inverse warp and with reproject", "[reprojection]") {
  const Index H = 7, W = 11;
  const Matrix3<double> Km = intrinsics_matrix(9.5, 10.0, 5.2, 2.9);
  Vector6<double> xi;
  xi << 0.12, -0.07, 0.3, 0.03, -0.05, 0.02;
  Rng rng(153);
  Tensor<double, 4> image({1, 1, H, W}), depth({1, 1, H, W}), warped({1, 1, H, W}), zsc({1, 1, H, W});
  for (auto& v : image.storage()) v = rng.uniform(0, 1);
  for (auto& v : depth.storage()) v = rng.uniform(2, 6);
  Tensor<double, 2> pose({1, 6});
  Tensor<double, 3> K({1, 3, 3});
  for (int k = 0; k < 6; ++k) pose(0, k) = xi(k);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) K(0, i, j) = Km(i, j);
  inverse_warp<double>({image.cview(), depth.cview(), pose.cview(), K.cview(), {}}, {warped.view(), {}, zsc.view(), {}});
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const Vector2<double> uv(static_cast<double>(x), static_cast<double>(y));
      const auto r = reproject_pixel<double>(Km, xi, uv, depth(0, 0, y, x), 1e-3);
      double c;
      bilinear_sample<double>(image.cview()[0], r.uv(0), r.uv(1), Padding::zeros, &c);
      CHECK(warped(0, 0, y, x) == Approx(c).margin(1e-13));
      CHECK(zsc(0, 0, y, x) == Approx(r.z).epsilon(1e-14));
      Vector3<double> Jd;
      Eigen::Matrix<double, 3, 6> Jp;
      Jacobians J;
      with_jacobians(Km, xi, uv, depth(0, 0, y, x), 1e-3, J);
      const Vector3<double> e = reproject<double>(Km, xi, uv, depth(0, 0, y, x), 1e-3, Jd, Jp);
      CHECK(e == Vector3<double>(r.uv(0), r.uv(1), r.z));
      CHECK(Jp.topRows<2>() == J.uv_pose);
      CHECK(Jp.bottomRows<1>() == J.z_pose);
      CHECK(Jd.head<2>() == J.uv_depth);
      CHECK(Jd(2) == J.z_depth(0, 0));
    }
}

TEST_CASE("reproject_row (the vectorised row kernel) equals detail::reproject_pixel bit for bit", "[reprojection]") {
  // clamped, NaN, negative and ordinary depths; float and double; a strided depth row
  const auto check = [](auto zero) {
    using T = decltype(zero);
    Rng rng(23);
    const Matrix3<T> K = kitti_like().cast<T>();
    for (int trial = 0; trial < 4; ++trial) {
      const Vector3<T> euler(T(rng.uniform(-0.1, 0.1)), T(rng.uniform(-0.1, 0.1)), T(rng.uniform(-0.1, 0.1)));
      const Vector3<T> t(T(rng.uniform(-1, 1)), T(rng.uniform(-1, 1)), T(rng.uniform(-2, 2)));
      const auto f = detail::reprojection_frame<T>(K, K, euler2mat<T>(euler), t);
      const Index n = 37, x0 = 5, stride = 2;
      std::vector<T> depth(static_cast<std::size_t>(n * stride)), u(n), v(n), z(n);
      for (Index j = 0; j < n; ++j)
        depth[std::size_t(j * stride)] = j % 9 == 0 ? std::numeric_limits<T>::quiet_NaN()
                                        : j % 7 == 0 ? T(-1) : T(rng.uniform(0.05, 60));
      const T y = T(3 + trial), min_depth = T(1e-3);
      detail::reproject_row(f, x0, n, y, depth.data(), stride, min_depth, u.data(), v.data(), z.data());
      for (Index j = 0; j < n; ++j) {
        const auto r = detail::reproject_pixel(f, T(x0 + j), y, depth[std::size_t(j * stride)], min_depth);
        const auto same = [](T a, T b) { return (std::isnan(a) && std::isnan(b)) || a == b; };
        CHECK(same(u[std::size_t(j)], r.u));
        CHECK(same(v[std::size_t(j)], r.v));
        CHECK(same(z[std::size_t(j)], r.z));
      }
    }
  };
  check(0.0f);
  check(0.0);
}

TEST_CASE("reproject_pixel: bad arguments name themselves", "[reprojection][errors]") {
  const Matrix3<double> K = kitti_like();
  const Vector6<double> xi = Vector6<double>::Zero();
  const Vector2<double> uv(1.0, 2.0);
  Matrix3<double> bad = K;
  bad(0, 0) = -1;
  CHECK_THROWS_WITH(reproject_pixel<double>(bad, xi, uv, 3.0, 1e-3),
                    Contains("reproject_pixel: argument 'K' must have a positive focal length fx = K(0, 0), got -1"));
  CHECK_THROWS_WITH(reproject_pixel<double>(K, xi, uv, 3.0, 0.0),
                    Contains("reproject_pixel: argument 'min_depth' must be finite and > 0, got 0"));
  Vector6<double> nan_pose = xi;
  nan_pose(4) = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_WITH(reproject_pixel<double>(K, nan_pose, uv, 3.0, 1e-3),
                    Contains("reproject_pixel: argument 'pose' must be finite, got pose[4] = nan"));
  // NaN depth is data: it propagates.
  const auto r = reproject_pixel<double>(K, xi, uv, std::numeric_limits<double>::quiet_NaN(), 1e-3);
  CHECK(std::isnan(r.uv(0)));
  CHECK(std::isnan(r.z));
}
