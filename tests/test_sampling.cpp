// Bilinear sampling (insta_dm/sampling.hpp): known values, paddings, adjoint, coordinate gradient.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <vector>

#include <Eigen/Core>

#include <insta_dm/sampling.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::Rng;

namespace {
// A 2-channel 3x4 image with I_0(x, y) = 10 y + x and I_1 = -I_0: bilinear sampling is exact on it.
Tensor<double, 3> ramp() {
  Tensor<double, 3> img({2, 3, 4});
  for (Index y = 0; y < 3; ++y)
    for (Index x = 0; x < 4; ++x) {
      img(0, y, x) = 10.0 * y + x;
      img(1, y, x) = -(10.0 * y + x);
    }
  return img;
}
double sample0(const Tensor<double, 3>& img, double x, double y, Padding p) {
  double out[2];
  bilinear_sample<double>(img.cview(), x, y, p, out);
  return out[0];
}
}  // namespace

TEST_CASE("bilinear sampling: pixel centres at integers, exact on a ramp", "[sampling][convention]") {
  const auto img = ramp();
  double out[2], dx[2], dy[2];
  bilinear_sample<double>(img.cview(), 1.0, 2.0, Padding::zeros, out);
  CHECK(out[0] == 21.0);  // integer coordinates read the pixel itself
  CHECK(out[1] == -21.0);
  bilinear_sample<double>(img.cview(), 1.25, 0.5, Padding::zeros, out, dx, dy);
  CHECK(out[0] == Approx(6.25));
  CHECK(dx[0] == Approx(1.0));
  CHECK(dy[0] == Approx(10.0));
  CHECK(dx[1] == Approx(-1.0));
}

TEST_CASE("zeros padding reads 0 outside, border padding clamps", "[sampling]") {
  const auto img = ramp();
  // Half a pixel left of column 0: zeros mixes in 0, border repeats column 0.
  CHECK(sample0(img, -0.5, 1.0, Padding::zeros) == Approx(5.0));  // 0.5 * 0 + 0.5 * I(0,1) = 0.5*10
  CHECK(sample0(img, -0.5, 1.0, Padding::border) == Approx(10.0));
  CHECK(sample0(img, -1.0, 1.0, Padding::zeros) == 0.0);
  CHECK(sample0(img, 3.5, 2.0, Padding::zeros) == Approx(0.5 * 23.0));
  CHECK(sample0(img, 7.0, 9.0, Padding::border) == 23.0);
  CHECK(sample0(img, 1e30, 0.0, Padding::zeros) == 0.0);  // far outside: no integer overflow
  CHECK(sample0(img, -1e30, -1e30, Padding::border) == 0.0);
  double out[2], dx[2], dy[2];
  bilinear_sample<double>(img.cview(), -0.5, 1.5, Padding::border, out, dx, dy);
  CHECK(dx[0] == 0.0);  // clamped direction has no coordinate gradient
  CHECK(dy[0] == Approx(10.0));
}

TEST_CASE("non-finite coordinates sample 0 with no gradient", "[sampling]") {
  const auto img = ramp();
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  for (Padding p : {Padding::zeros, Padding::border}) {
    double out[2], dx[2], dy[2];
    bilinear_sample<double>(img.cview(), nan, 1.0, p, out, dx, dy);
    CHECK(out[0] == 0.0);
    CHECK(dx[0] == 0.0);
    bilinear_sample<double>(img.cview(), 1.0, inf, p, out, dx, dy);
    CHECK(out[1] == 0.0);
    CHECK(dy[1] == 0.0);
  }
}

TEST_CASE("coordinate gradient matches finite differences", "[sampling][derivative]") {
  Rng rng(21);
  Tensor<double, 3> img({3, 5, 6});
  for (auto& v : img.storage()) v = rng.uniform(-1, 1);
  for (Padding p : {Padding::zeros, Padding::border}) {
    for (int i = 0; i < 40; ++i) {
      // Keep away from integers, where the derivative jumps.
      const double x = std::floor(rng.uniform(-1, 6)) + rng.uniform(0.1, 0.9);
      const double y = std::floor(rng.uniform(-1, 5)) + rng.uniform(0.1, 0.9);
      double out[3], dx[3], dy[3], op[3], om[3];
      bilinear_sample<double>(img.cview(), x, y, p, out, dx, dy);
      const double h = 1e-6;
      bilinear_sample<double>(img.cview(), x + h, y, p, op);
      bilinear_sample<double>(img.cview(), x - h, y, p, om);
      for (int c = 0; c < 3; ++c) CHECK(dx[c] == Approx((op[c] - om[c]) / (2 * h)).margin(1e-8));
      bilinear_sample<double>(img.cview(), x, y + h, p, op);
      bilinear_sample<double>(img.cview(), x, y - h, p, om);
      for (int c = 0; c < 3; ++c) CHECK(dy[c] == Approx((op[c] - om[c]) / (2 * h)).margin(1e-8));
    }
  }
}

TEST_CASE("coordinate Jacobian J_out_xy matches finite differences", "[sampling][derivative]") {
  Rng rng(23);
  Tensor<double, 3> img({3, 5, 6});
  for (auto& v : img.storage()) v = rng.uniform(-1, 1);
  for (Padding p : {Padding::zeros, Padding::border}) {
    for (int i = 0; i < 40; ++i) {
      const double x = std::floor(rng.uniform(-1, 6)) + rng.uniform(0.1, 0.9);
      const double y = std::floor(rng.uniform(-1, 5)) + rng.uniform(0.1, 0.9);
      double out[3], op[3], om[3];
      Eigen::Matrix<double, Eigen::Dynamic, 2> J(3, 2);
      bilinear_sample<double>(img.cview(), x, y, p, out, J);
      const double h = 1e-6;
      bilinear_sample<double>(img.cview(), x + h, y, p, op);
      bilinear_sample<double>(img.cview(), x - h, y, p, om);
      for (int c = 0; c < 3; ++c) CHECK(J(c, 0) == Approx((op[c] - om[c]) / (2 * h)).margin(1e-8));
      bilinear_sample<double>(img.cview(), x, y + h, p, op);
      bilinear_sample<double>(img.cview(), x, y - h, p, om);
      for (int c = 0; c < 3; ++c) CHECK(J(c, 1) == Approx((op[c] - om[c]) / (2 * h)).margin(1e-8));
    }
  }
}

TEST_CASE("J_out_xy: known values on the ramp, wrong row count, the deprecated pointer form", "[sampling]") {
  const auto img = ramp();
  double out[2];
  Eigen::Matrix<double, Eigen::Dynamic, 2> J(2, 2);
  bilinear_sample<double>(img.cview(), 1.25, 0.5, Padding::zeros, out, J);
  CHECK(out[0] == Approx(6.25));
  CHECK(J(0, 0) == Approx(1.0));
  CHECK(J(0, 1) == Approx(10.0));
  CHECK(J(1, 0) == Approx(-1.0));
  CHECK(J(1, 1) == Approx(-10.0));
  Eigen::Matrix<double, Eigen::Dynamic, 2> J3(3, 2);
  CHECK_THROWS_WITH(bilinear_sample<double>(img.cview(), 1.0, 1.0, Padding::zeros, out, J3),
                    "bilinear_sample: argument 'J_out_xy' has 3 rows, expected C = 2");
  // The deprecated raw-pointer form (out, d_out_dx, d_out_dy = nullptr): the columns of J, bitwise.
  for (Padding p : {Padding::zeros, Padding::border})
    for (double x : {-0.5, 0.3, 1.25, 3.0})
      for (double y : {-0.2, 0.5, 1.75}) {
        double o1[2], o2[2], dx[2] = {9, 9}, dy[2] = {9, 9}, dx_only[2] = {9, 9};
        bilinear_sample<double>(img.cview(), x, y, p, o1, J);
        bilinear_sample<double>(img.cview(), x, y, p, o2, dx, dy);
        for (int c = 0; c < 2; ++c) {
          CHECK(o2[c] == o1[c]);
          CHECK(dx[c] == J(c, 0));
          CHECK(dy[c] == J(c, 1));
        }
        bilinear_sample<double>(img.cview(), x, y, p, o2, dx_only);
        CHECK(dx_only[0] == J(0, 0));
        CHECK(dx_only[1] == J(1, 0));
        bilinear_sample<double>(img.cview(), x, y, p, o2, nullptr, nullptr);
        CHECK(o2[0] == o1[0]);
      }
}

TEST_CASE("the adjoint is the transpose: <S(I), g> = <I, S^T(g)>", "[sampling][derivative]") {
  Rng rng(22);
  Tensor<double, 3> img({2, 4, 5}), grad({2, 4, 5});
  for (auto& v : img.storage()) v = rng.uniform(-1, 1);
  for (Padding p : {Padding::zeros, Padding::border}) {
    for (int i = 0; i < 30; ++i) {
      const double x = rng.uniform(-1.5, 5.5), y = rng.uniform(-1.5, 4.5);
      const double g[2] = {rng.uniform(-1, 1), rng.uniform(-1, 1)};
      double out[2];
      bilinear_sample<double>(img.cview(), x, y, p, out);
      std::fill(grad.storage().begin(), grad.storage().end(), 0.0);
      bilinear_sample_adjoint<double>(grad.view(), x, y, p, g);
      double lhs = out[0] * g[0] + out[1] * g[1], rhs = 0;
      for (Index k = 0; k < img.numel(); ++k) rhs += img.data()[k] * grad.data()[k];
      CHECK(lhs == Approx(rhs).margin(1e-14));
    }
  }
}

TEST_CASE("sampling reads through strides: a padded-row layout gives the same values", "[sampling][tensor]") {
  const auto img = ramp();
  std::vector<double> padded(2 * 3 * 7, -99.0);  // row stride 7 instead of 4
  TensorView<double, 3> v(padded.data(), {2, 3, 4}, {21, 7, 1});
  for (Index c = 0; c < 2; ++c)
    for (Index y = 0; y < 3; ++y)
      for (Index x = 0; x < 4; ++x) v(c, y, x) = img(c, y, x);
  double a[2], b[2];
  for (double x : {-0.3, 0.4, 2.7, 3.2})
    for (double y : {-0.6, 0.5, 1.9}) {
      bilinear_sample<double>(img.cview(), x, y, Padding::zeros, a);
      bilinear_sample<double>(TensorView<const double, 3>(v), x, y, Padding::zeros, b);
      CHECK(a[0] == b[0]);
      CHECK(a[1] == b[1]);
    }
}

TEST_CASE("stencil floor is exact just below integers", "[sampling]") {
  Tensor<float, 3> img({1, 2, 3});
  for (Index x = 0; x < 3; ++x) img(0, 0, x) = float(x);
  for (float x : {-3e-8f, 1.0f - 3e-8f, 2.0f - 1e-7f}) {
    const auto s = bilinear_stencil<float>(x, 0.5f, 2, 3, 3, 1, Padding::zeros);
    for (int i = 0; i < 4; ++i) CHECK(s.weight[i] >= 0.0f);  // no negative weight from a wrong floor
  }
}
