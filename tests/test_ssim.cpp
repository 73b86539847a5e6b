// SSIM (insta_dm/ssim.hpp): known values, the reflection-padding convention, a brute-force
// cross-check, finite differences of the backward, thread determinism, errors.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <insta_dm/ssim.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::Rng;
using Catch::Matchers::Contains;

namespace {

constexpr double C1 = 0.01 * 0.01, C2 = 0.03 * 0.03;

template <class T>
Tensor<T, 4> random_images(Index B, Index C, Index H, Index W, std::uint64_t seed, double lo = 0, double hi = 1) {
  Tensor<T, 4> t({B, C, H, W});
  Rng rng(seed);
  for (auto& v : t.storage()) v = T(rng.uniform(lo, hi));
  return t;
}

/// Straightforward SSIM: explicit reflection (index -1 -> 1, n -> n-2) and nine-tap means.
double brute_ssim(const Tensor<double, 4>& x, const Tensor<double, 4>& y, Index b, Index c, Index i, Index j) {
  const Index H = x.shape()[2], W = x.shape()[3];
  const auto refl = [](Index k, Index n) { return k < 0 ? Index(1) : (k >= n ? n - 2 : k); };
  double mx = 0, my = 0, mxx = 0, myy = 0, mxy = 0;
  for (Index di = -1; di <= 1; ++di)
    for (Index dj = -1; dj <= 1; ++dj) {
      const double a = x(b, c, refl(i + di, H), refl(j + dj, W)), e = y(b, c, refl(i + di, H), refl(j + dj, W));
      mx += a / 9;
      my += e / 9;
      mxx += a * a / 9;
      myy += e * e / 9;
      mxy += a * e / 9;
    }
  const double sx = mxx - mx * mx, sy = myy - my * my, sxy = mxy - mx * my;
  return (2 * mx * my + C1) * (2 * sxy + C2) / ((mx * mx + my * my + C1) * (sx + sy + C2));
}

}  // namespace

TEST_CASE("SSIM of identical images is 1, of constant images the luminance term", "[ssim][known]") {
  auto x = random_images<double>(2, 3, 5, 7, 1);
  Tensor<double, 4> out({2, 3, 5, 7});
  SsimWorkspace<double> ws;
  ssim<double>(x.cview(), x.cview(), out.view(), ws);
  for (double v : out.storage()) CHECK(v == Approx(1.0).margin(1e-15));
  auto xf = random_images<float>(1, 2, 4, 6, 2);
  Tensor<float, 4> outf({1, 2, 4, 6});
  SsimWorkspace<float> wsf;
  ssim<float>(xf.cview(), xf.cview(), outf.view(), wsf);
  for (float v : outf.storage()) CHECK(v == Approx(1.0f).margin(1e-6));
  // Constant images a and b: no variance, SSIM = (2ab + C1) / (a^2 + b^2 + C1).
  Tensor<double, 4> a({1, 1, 3, 4}, 0.3), b({1, 1, 3, 4}, 0.7);
  Tensor<double, 4> o({1, 1, 3, 4});
  ssim<double>(a.cview(), b.cview(), o.view(), ws);
  const double expected = (2 * 0.3 * 0.7 + C1) / (0.09 + 0.49 + C1);
  for (double v : o.storage()) CHECK(v == Approx(expected).epsilon(1e-13));
}

TEST_CASE("SSIM pads by reflection: row and column -1 read index 1", "[ssim][convention]") {
  // x = [[0, 1, 2], [3, 4, 5]], y = 0. At (0, 0) the window reads rows {1, 0, 1} and columns {1, 0, 1}:
  // mu_x = 24 / 9, box(x^2) = 84 / 9, sigma_x = 20 / 9, and with y = 0, SSIM = C1 C2 / ((mu^2 + C1)(s + C2)).
  Tensor<double, 4> x({1, 1, 2, 3}), y({1, 1, 2, 3}, 0.0), out({1, 1, 2, 3});
  for (Index i = 0; i < 2; ++i)
    for (Index j = 0; j < 3; ++j) x(0, 0, i, j) = double(3 * i + j);
  SsimWorkspace<double> ws;
  ssim<double>(x.cview(), y.cview(), out.view(), ws);
  const double mu = 24.0 / 9, s = 84.0 / 9 - mu * mu;
  CHECK(s == Approx(20.0 / 9));
  CHECK(out(0, 0, 0, 0) == Approx(C1 * C2 / ((mu * mu + C1) * (s + C2))).epsilon(1e-12));
  // At (1, 2) (bottom right): rows {0, 1, 0}, columns {1, 2, 1}: 1 2 1 / 4 5 4 / 1 2 1.
  const double mu2 = (1 + 2 + 1 + 4 + 5 + 4 + 1 + 2 + 1) / 9.0;
  const double s2 = (1 + 4 + 1 + 16 + 25 + 16 + 1 + 4 + 1) / 9.0 - mu2 * mu2;
  CHECK(out(0, 0, 1, 2) == Approx(C1 * C2 / ((mu2 * mu2 + C1) * (s2 + C2))).epsilon(1e-12));
}

TEST_CASE("SSIM agrees with a brute-force nine-tap implementation and is symmetric", "[ssim]") {
  for (auto hw : {std::pair<Index, Index>{2, 2}, {3, 2}, {2, 5}, {6, 9}}) {
    const Index H = hw.first, W = hw.second;
    auto x = random_images<double>(2, 2, H, W, 3);
    auto y = random_images<double>(2, 2, H, W, 4);
    Tensor<double, 4> out({2, 2, H, W}), out2({2, 2, H, W});
    SsimWorkspace<double> ws;
    ssim<double>(x.cview(), y.cview(), out.view(), ws);
    ssim<double>(y.cview(), x.cview(), out2.view(), ws);
    for (Index b = 0; b < 2; ++b)
      for (Index c = 0; c < 2; ++c)
        for (Index i = 0; i < H; ++i)
          for (Index j = 0; j < W; ++j) {
            CHECK(out(b, c, i, j) == Approx(brute_ssim(x, y, b, c, i, j)).margin(1e-13));
            CHECK(out2(b, c, i, j) == Approx(out(b, c, i, j)).margin(1e-14));
          }
  }
}

TEST_CASE("ssim_backward matches central differences for both images", "[ssim][derivative]") {
  // Includes the smallest sizes, where the reflected taps of the adjoint coincide (H = 2, 3).
  for (auto hw : {std::pair<Index, Index>{2, 2}, {3, 4}, {5, 3}, {4, 6}}) {
    const Index B = 2, C = 2, H = hw.first, W = hw.second;
    auto x = random_images<double>(B, C, H, W, 5);
    auto y = random_images<double>(B, C, H, W, 6);
    auto g = random_images<double>(B, C, H, W, 7, -1, 1);
    SsimWorkspace<double> ws;
    const auto loss = [&]() {
      Tensor<double, 4> out({B, C, H, W});
      ssim<double>(x.cview(), y.cview(), out.view(), ws);
      double L = 0;
      for (Index i = 0; i < out.numel(); ++i) L += g.data()[i] * out.data()[i];
      return L;
    };
    Tensor<double, 4> gx({B, C, H, W}), gy({B, C, H, W});
    ssim_backward<double>(x.cview(), y.cview(), g.cview(), gx.view(), gy.view(), ws);
    const double h = 1e-6;
    for (int which = 0; which < 2; ++which) {
      auto& img = which == 0 ? x : y;
      const auto& grad = which == 0 ? gx : gy;
      for (Index i = 0; i < img.numel(); ++i) {
        const double v = img.data()[i];
        img.data()[i] = v + h;
        const double lp = loss();
        img.data()[i] = v - h;
        const double lm = loss();
        img.data()[i] = v;
        CHECK(grad.data()[i] == Approx((lp - lm) / (2 * h)).epsilon(1e-6).margin(1e-8));
      }
    }
  }
}

TEST_CASE("ssim_backward fills only the gradients asked for", "[ssim][derivative]") {
  auto x = random_images<double>(1, 2, 4, 5, 8);
  auto y = random_images<double>(1, 2, 4, 5, 9);
  auto g = random_images<double>(1, 2, 4, 5, 10, -1, 1);
  SsimWorkspace<double> ws;
  Tensor<double, 4> gx({1, 2, 4, 5}), gy({1, 2, 4, 5}), gx_only({1, 2, 4, 5}, 7.0), gy_only({1, 2, 4, 5}, 7.0);
  ssim_backward<double>(x.cview(), y.cview(), g.cview(), gx.view(), gy.view(), ws);
  ssim_backward<double>(x.cview(), y.cview(), g.cview(), gx_only.view(), {}, ws);
  ssim_backward<double>(x.cview(), y.cview(), g.cview(), {}, gy_only.view(), ws);
  CHECK(gx.storage() == gx_only.storage());
  CHECK(gy.storage() == gy_only.storage());
}

TEST_CASE("SSIM: strided views give bitwise the same results", "[ssim][tensor]") {
  auto x = random_images<double>(2, 3, 5, 6, 11);
  auto y = random_images<double>(2, 3, 5, 6, 12);
  auto g = random_images<double>(2, 3, 5, 6, 13, -1, 1);
  SsimWorkspace<double> ws;
  Tensor<double, 4> out({2, 3, 5, 6}), gx({2, 3, 5, 6}), gy({2, 3, 5, 6});
  ssim<double>(x.cview(), y.cview(), out.view(), ws);
  ssim_backward<double>(x.cview(), y.cview(), g.cview(), gx.view(), gy.view(), ws);
  // x as a column-major-in-(H, W) view with padding: strides (B, C, H, W) = (120, 40, 1, 6).
  std::vector<double> big(2 * 120, std::numeric_limits<double>::quiet_NaN());
  TensorView<double, 4> xs(big.data(), {2, 3, 5, 6}, {120, 40, 1, 6});
  for (Index b = 0; b < 2; ++b)
    for (Index c = 0; c < 3; ++c)
      for (Index i = 0; i < 5; ++i)
        for (Index j = 0; j < 6; ++j) xs(b, c, i, j) = x(b, c, i, j);
  Tensor<double, 4> out2({2, 3, 5, 6}), gx2({2, 3, 5, 6}), gy2({2, 3, 5, 6});
  ssim<double>(xs, y.cview(), out2.view(), ws);
  ssim_backward<double>(xs, y.cview(), g.cview(), gx2.view(), gy2.view(), ws);
  CHECK(out2.storage() == out.storage());
  CHECK(gx2.storage() == gx.storage());
  CHECK(gy2.storage() == gy.storage());
}

TEST_CASE("SSIM: float agrees with double", "[ssim]") {
  auto xd = random_images<double>(2, 3, 8, 11, 14);
  auto yd = random_images<double>(2, 3, 8, 11, 15);
  auto xf = random_images<float>(2, 3, 8, 11, 14);
  auto yf = random_images<float>(2, 3, 8, 11, 15);
  Tensor<double, 4> od({2, 3, 8, 11});
  Tensor<float, 4> of({2, 3, 8, 11});
  SsimWorkspace<double> wsd;
  SsimWorkspace<float> wsf;
  ssim<double>(xd.cview(), yd.cview(), od.view(), wsd);
  ssim<float>(xf.cview(), yf.cview(), of.view(), wsf);
  for (Index i = 0; i < od.numel(); ++i) CHECK(of.data()[i] == Approx(od.data()[i]).margin(1e-5));
}

TEST_CASE("SSIM: float forward and backward are accurate to float rounding, not to the variances' cancellation",
          "[ssim][precision]") {
  // The float library against the double library on the same (float-representable) inputs. The
  // variances box(x^2) - box(x)^2 and the backward's A[G_mx] + 2 x A[G_mxx] cancel; rounded in
  // float (the former all-float arithmetic) they cost, measured on exactly these inputs, 2.8e-6 in
  // SSIM and 5.0e-6 in the gradients on [0, 1] images, 2.4e-4 and 3.0e-3 on low-contrast [0.9, 1]
  // images: every check below fails. With the double accumulator only the final rounding to float
  // is left, measured: SSIM 3.0e-8 (ulp(1) / 2 = 6e-8) in both cases; gradients 1.8e-7 on [0, 1]
  // (max |grad| 4.2) and 9.5e-7 on [0.9, 1] (max |grad| 27: ulp(16) / 2 = 9.5e-7).
  struct Case {
    double lo, hi, ssim_bound, grad_bound;
  };
  for (const Case k : {Case{0.0, 1.0, 1e-7, 5e-7}, Case{0.9, 1.0, 1e-7, 2e-6}}) {
    const Index B = 2, C = 3, H = 24, W = 31;
    auto xf = random_images<float>(B, C, H, W, 21, k.lo, k.hi);
    auto yf = random_images<float>(B, C, H, W, 22, k.lo, k.hi);
    auto gf = random_images<float>(B, C, H, W, 23, -1, 1);
    Tensor<double, 4> xd({B, C, H, W}), yd({B, C, H, W}), gd({B, C, H, W});
    for (Index i = 0; i < xf.numel(); ++i) {
      xd.data()[i] = xf.data()[i];
      yd.data()[i] = yf.data()[i];
      gd.data()[i] = gf.data()[i];
    }
    Tensor<float, 4> of({B, C, H, W}), gxf({B, C, H, W}), gyf({B, C, H, W});
    Tensor<double, 4> od({B, C, H, W}), gxd({B, C, H, W}), gyd({B, C, H, W});
    SsimWorkspace<float> wsf;
    SsimWorkspace<double> wsd;
    ssim<float>(xf.cview(), yf.cview(), of.view(), wsf);
    ssim<double>(xd.cview(), yd.cview(), od.view(), wsd);
    ssim_backward<float>(xf.cview(), yf.cview(), gf.cview(), gxf.view(), gyf.view(), wsf);
    ssim_backward<double>(xd.cview(), yd.cview(), gd.cview(), gxd.view(), gyd.view(), wsd);
    double e_ssim = 0, e_grad = 0, max_grad = 0;
    for (Index i = 0; i < od.numel(); ++i) {
      e_ssim = std::max(e_ssim, std::abs(double(of.data()[i]) - od.data()[i]));
      e_grad = std::max({e_grad, std::abs(double(gxf.data()[i]) - gxd.data()[i]),
                         std::abs(double(gyf.data()[i]) - gyd.data()[i])});
      max_grad = std::max({max_grad, std::abs(gxd.data()[i]), std::abs(gyd.data()[i])});
    }
    INFO("images in [" << k.lo << ", " << k.hi << "]: max |grad| " << max_grad);
    CHECK(e_ssim < k.ssim_bound);
    CHECK(e_grad < k.grad_bound);
  }
}

TEST_CASE("SSIM: 1 and 2 threads give bitwise equal forward and backward", "[ssim][parallel]") {
  const int before = max_threads();
  auto x = random_images<double>(3, 3, 17, 23, 16);
  auto y = random_images<double>(3, 3, 17, 23, 17);
  auto g = random_images<double>(3, 3, 17, 23, 18, -1, 1);
  std::vector<std::vector<double>> results[2];
  for (int threads : {1, 2}) {
    set_num_threads(threads);
    SsimWorkspace<double> ws;
    Tensor<double, 4> out({3, 3, 17, 23}), gx({3, 3, 17, 23}), gy({3, 3, 17, 23});
    ssim<double>(x.cview(), y.cview(), out.view(), ws);
    ssim_backward<double>(x.cview(), y.cview(), g.cview(), gx.view(), gy.view(), ws);
    results[threads - 1] = {out.storage(), gx.storage(), gy.storage()};
  }
  set_num_threads(before);
  for (std::size_t k = 0; k < results[0].size(); ++k) CHECK(results[0][k] == results[1][k]);
}

TEST_CASE("SSIM: bad input is rejected with the argument, the expected and the given shape", "[ssim][errors]") {
  SsimWorkspace<float> ws;
  Tensor<float, 4> x({2, 3, 4, 5}), y({2, 3, 4, 5}), out({2, 3, 4, 5});
  Tensor<float, 4> y_bad({2, 1, 4, 5});
  CHECK_THROWS_WITH(ssim<float>(x.cview(), y_bad.cview(), out.view(), ws),
                    Contains("ssim: argument 'y' has shape (2, 1, 4, 5), expected (2, 3, 4, 5)"));
  Tensor<float, 4> out_bad({2, 3, 4, 4});
  CHECK_THROWS_WITH(ssim<float>(x.cview(), y.cview(), out_bad.view(), ws),
                    Contains("argument 'out' has shape (2, 3, 4, 4), expected (2, 3, 4, 5)"));
  Tensor<float, 4> thin({2, 3, 1, 5});
  CHECK_THROWS_WITH(ssim<float>(thin.cview(), thin.cview(), thin.view(), ws),
                    Contains("argument 'x' must be at least 2 x 2 pixels") && Contains("got shape (2, 3, 1, 5)"));
  Tensor<float, 4> empty({0, 3, 4, 5});
  CHECK_THROWS_WITH(ssim<float>(empty.cview(), empty.cview(), empty.view(), ws),
                    Contains("argument 'x' must be non-empty"));
  CHECK_THROWS_WITH(ssim<float>({}, y.cview(), out.view(), ws), Contains("argument 'x' is required"));
  CHECK_THROWS_WITH(ssim_backward<float>(x.cview(), y.cview(), {}, {}, {}, ws),
                    Contains("ssim_backward: argument 'grad_out' is required"));
  CHECK_THROWS_WITH(ssim_backward<float>(x.cview(), y.cview(), out.cview(), out_bad.view(), {}, ws),
                    Contains("ssim_backward: argument 'grad_x' has shape (2, 3, 4, 4), expected (2, 3, 4, 5)"));
  // The constants: finite and > 0 (C1 = -1 or NaN used to give NaN maps silently).
  for (const double bad : {0.0, -1.0, std::nan(""), std::numeric_limits<double>::infinity()}) {
    CHECK_THROWS_WITH(ssim<float>(x.cview(), y.cview(), out.view(), ws, SsimConstants{bad, 9e-4}),
                      Contains("ssim: argument 'constants.c1' must be finite and > 0"));
    CHECK_THROWS_WITH(ssim_backward<float>(x.cview(), y.cview(), out.cview(), out.view(), {}, ws, SsimConstants{1e-4, bad}),
                      Contains("ssim_backward: argument 'constants.c2' must be finite and > 0"));
  }
}
