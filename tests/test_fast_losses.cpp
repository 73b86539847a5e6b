// The blocked kernels of L_s (losses/smoothness.hpp: smoothness_loss_and_backward, the row blocks
// that carry the next row's edge weights) and of the SSIM backward (ssim.hpp: row blocks with a ring
// of G rows): finite differences and agreement of the fused entry point, and images tall enough to
// span several blocks (block boundaries, halo rows) against the brute force and across threads.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <type_traits>
#include <vector>

#include <insta_dm/losses/smoothness.hpp>
#include <insta_dm/ssim.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::central;
using insta_dm::test::kinkless_depth;
using insta_dm::test::random_tensor;
using Catch::Matchers::Contains;

namespace {

template <class T>
bool same_bits(const std::vector<T>& a, const std::vector<T>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(T)) == 0;
}

/// Straightforward L_s (eq. 21, both forms) in double: edge_weight per difference, a plain sum.
double brute_smoothness(const Tensor<double, 4>& D, const Tensor<double, 4>& I, SmoothnessForm form) {
  const Index B = D.shape()[0], C = I.shape()[1], H = D.shape()[2], W = D.shape()[3];
  double total = 0;
  for (Index b = 0; b < B; ++b) {
    double mean = 0;
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) mean += D(b, 0, y, x);
    const double s = form == SmoothnessForm::reference ? 1 / (mean / double(H * W) + kSmoothnessMeanEpsilon) : 1.0;
    const auto term = [&](Index y, Index x, Index y2, Index x2) {
      double e = 0;
      for (Index c = 0; c < C; ++c) e += std::abs(I(b, c, y, x) - I(b, c, y2, x2));
      const double w = std::exp(-e / double(C)), g = (D(b, 0, y, x) - D(b, 0, y2, x2)) * s;
      return form == SmoothnessForm::paper ? (w * g) * (w * g) : w * std::abs(g);
    };
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        if (x > 0) total += term(y, x, y, x - 1);
        if (y > 0) total += term(y, x, y - 1, x);
      }
  }
  return total / double(B * H * W);
}

}  // namespace

// B H = 38 rows: three row blocks of the kernel (16 rows each), one of them across an image boundary.
TEST_CASE("smoothness_loss_and_backward matches finite differences and the brute force in both forms",
          "[losses][smoothness][derivative]") {
  const Index B = 2, C = 3, H = 19, W = 7;
  const auto D = kinkless_depth(B, H, W, 811);
  const auto I = random_tensor<double>({B, C, H, W}, 812, 0, 1);
  for (SmoothnessForm form : {SmoothnessForm::paper, SmoothnessForm::reference}) {
    INFO("form " << (form == SmoothnessForm::paper ? "paper" : "reference"));
    Options opt;
    opt.smoothness = form;
    LossWorkspace<double> ws;
    Tensor<double, 4> Dm = D, gD({B, 1, H, W});
    const double g = 0.7;
    const double loss = smoothness_loss_and_backward<double>(Dm.cview(), I.cview(), g, gD.view(), ws, opt);
    CHECK(loss == Approx(brute_smoothness(D, I, form)).epsilon(1e-12));
    const auto f = [&]() { return g * brute_smoothness(Dm, I, form); };
    double largest = 0;
    for (double v : gD.storage()) largest = std::max(largest, std::abs(v));
    CHECK(largest > 0);
    for (Index i = 0; i < Dm.numel(); ++i) {
      INFO("entry " << i);
      CHECK(gD.data()[i] == Approx(central(Dm.data()[i], f, 1e-6)).epsilon(1e-6).margin(1e-9));
    }
  }
}

TEST_CASE("smoothness_loss_and_backward: bitwise the values of smoothness_loss and smoothness_loss_backward",
          "[losses][smoothness]") {
  const Index B = 3, C = 3, H = 13, W = 41;
  const auto Dd = random_tensor<double>({B, 1, H, W}, 821, 2, 6);
  const auto Id = random_tensor<double>({B, C, H, W}, 822, 0, 1);
  Tensor<float, 4> Df({B, 1, H, W}), If({B, C, H, W});
  for (Index i = 0; i < Dd.numel(); ++i) Df.data()[i] = float(Dd.data()[i]);
  for (Index i = 0; i < Id.numel(); ++i) If.data()[i] = float(Id.data()[i]);
  const auto check = [&](const auto& D, const auto& I) {
    using T = std::decay_t<decltype(D.data()[0])>;
    for (const Options& opt : {Options::paper(), Options::reference()}) {
      LossWorkspace<T> ws;
      Tensor<T, 4> g1({B, 1, H, W}), g2({B, 1, H, W});
      const double l1 = smoothness_loss<T>(D.cview(), I.cview(), ws, opt);
      smoothness_loss_backward<T>(D.cview(), I.cview(), T(1.3), g1.view(), ws, opt);
      const double l2 = smoothness_loss_and_backward<T>(D.cview(), I.cview(), T(1.3), g2.view(), ws, opt);
      CHECK(l1 == l2);
      CHECK(same_bits(g1.storage(), g2.storage()));
      // no gradient asked for: the loss alone
      CHECK(smoothness_loss_and_backward<T>(D.cview(), I.cview(), T(1), TensorView<T, 4>(), ws, opt) == l1);
    }
  };
  check(Dd, Id);
  check(Df, If);
}

TEST_CASE("smoothness kernels: strided views and 1, 2 or 3 threads give bitwise the same results", "[losses][smoothness][parallel]") {
  const int before = max_threads();
  const Index B = 2, C = 3, H = 37, W = 29;  // 74 rows: five row blocks
  const auto D = random_tensor<float>({B, 1, H, W}, 831, 2, 6);
  const auto I = random_tensor<float>({B, C, H, W}, 832, 0, 1);
  // the image with every other column (column stride 2), the depth likewise, the gradient too
  std::vector<float> Ibig(std::size_t(B * C * H * W * 2)), Dbig(std::size_t(B * H * W * 2)), Gbig(Dbig.size());
  const TensorView<float, 4> Is(Ibig.data(), {B, C, H, W}, {C * H * W * 2, H * W * 2, W * 2, 2});
  const TensorView<float, 4> Ds(Dbig.data(), {B, 1, H, W}, {H * W * 2, H * W * 2, W * 2, 2});
  const TensorView<float, 4> Gs(Gbig.data(), {B, 1, H, W}, {H * W * 2, H * W * 2, W * 2, 2});
  for (Index b = 0; b < B; ++b)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        Ds(b, 0, y, x) = D(b, 0, y, x);
        for (Index c = 0; c < C; ++c) Is(b, c, y, x) = I(b, c, y, x);
      }
  for (const Options& opt : {Options::paper(), Options::reference()}) {
    std::vector<double> losses;
    std::vector<std::vector<float>> grads;
    for (int threads : {1, 2, 3}) {
      set_num_threads(threads);
      LossWorkspace<float> ws;  // NaN-filled: a row a block did not compute itself would show
      ws.rows.assign(std::size_t((6 * W + 1) * threads), std::numeric_limits<float>::quiet_NaN());
      Tensor<float, 4> g({B, 1, H, W});
      losses.push_back(smoothness_loss_and_backward<float>(D.cview(), I.cview(), 1.f, g.view(), ws, opt));
      grads.push_back(g.storage());
      losses.push_back(smoothness_loss_and_backward<float>(Ds, Is, 1.f, Gs, ws, opt));
      std::vector<float> gs;
      for (Index b = 0; b < B; ++b)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) gs.push_back(Gs(b, 0, y, x));
      grads.push_back(gs);
    }
    set_num_threads(before);
    for (double l : losses) CHECK(l == losses[0]);
    for (const auto& g : grads) CHECK(same_bits(g, grads[0]));
  }
  set_num_threads(before);
}

TEST_CASE("smoothness_loss_and_backward rejects bad shapes naming the argument", "[losses][smoothness][errors]") {
  LossWorkspace<float> ws;
  Tensor<float, 4> D({2, 1, 4, 5}), I({2, 3, 4, 5}), bad({2, 3, 4, 5});
  CHECK_THROWS_WITH(smoothness_loss_and_backward<float>(I.cview(), I.cview(), 1.f, D.view(), ws),
                    Contains("smoothness_loss_and_backward: argument 'depth' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(smoothness_loss_and_backward<float>(D.cview(), I.cview(), 1.f, bad.view(), ws),
                    Contains("smoothness_loss_and_backward: argument 'grad_depth' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
}

// H = 70: three row blocks of the SSIM backward (32, 32, 6 rows), so the halo rows are exercised.
TEST_CASE("ssim_backward across row blocks: central differences, strides and threads", "[ssim][derivative][parallel]") {
  const Index B = 1, C = 2, H = 70, W = 9;
  const auto x = random_tensor<double>({B, C, H, W}, 841, 0, 1);
  const auto y = random_tensor<double>({B, C, H, W}, 842, 0, 1);
  const auto g = random_tensor<double>({B, C, H, W}, 843, -1, 1);
  SsimWorkspace<double> ws;
  Tensor<double, 4> gx({B, C, H, W}), gy({B, C, H, W}), out({B, C, H, W});
  ssim_backward<double>(x.cview(), y.cview(), g.cview(), gx.view(), gy.view(), ws);
  // d(sum g SSIM)/dx at pixels on both sides of the block boundaries (rows 31, 32, 63, 64) and at the ends
  Tensor<double, 4> xm = x, ym = y;
  const auto f = [&]() {
    ssim<double>(xm.cview(), ym.cview(), out.view(), ws);
    double s = 0;
    for (Index i = 0; i < out.numel(); ++i) s += g.data()[i] * out.data()[i];
    return s;
  };
  for (Index row : {0, 1, 30, 31, 32, 33, 62, 63, 64, 65, 68, 69})
    for (Index c = 0; c < C; ++c)
      for (Index col : {0, 4, 8}) {
        INFO("row " << row << " channel " << c << " column " << col);
        CHECK(gx(0, c, row, col) == Approx(central(xm(0, c, row, col), f, 1e-6)).epsilon(1e-6).margin(1e-9));
        CHECK(gy(0, c, row, col) == Approx(central(ym(0, c, row, col), f, 1e-6)).epsilon(1e-6).margin(1e-9));
      }
  // float, one plane (so that with 2 or 3 threads a thread starts inside the plane, where the ring
  // holds nothing of its own yet): 1, 2 and 3 threads, fresh and NaN-filled workspaces, contiguous
  // and column-strided views, bitwise equal
  const int before = max_threads();
  Tensor<float, 4> xf({1, 1, H, W}), yf({1, 1, H, W}), gf({1, 1, H, W});
  for (Index r = 0; r < H; ++r)
    for (Index q = 0; q < W; ++q) {
      xf(0, 0, r, q) = float(x(0, 1, r, q));
      yf(0, 0, r, q) = float(y(0, 1, r, q));
      gf(0, 0, r, q) = float(g(0, 1, r, q));
    }
  std::vector<float> xbig(std::size_t(2 * H * W));
  const TensorView<float, 4> xs(xbig.data(), {1, 1, H, W}, {H * W * 2, H * W * 2, W * 2, 2});
  for (Index r = 0; r < H; ++r)
    for (Index q = 0; q < W; ++q) xs(0, 0, r, q) = xf(0, 0, r, q);
  std::vector<std::vector<float>> results;
  for (int threads : {1, 2, 3}) {
    set_num_threads(threads);
    for (bool poisoned : {false, true}) {
      SsimWorkspace<float> wsf;
      if (poisoned) wsf.rows.assign(std::size_t(100 * W * threads), std::numeric_limits<double>::quiet_NaN());
      Tensor<float, 4> a({1, 1, H, W}), b({1, 1, H, W});
      ssim_backward<float>(xf.cview(), yf.cview(), gf.cview(), a.view(), b.view(), wsf);
      results.push_back(a.storage());
      results.push_back(b.storage());
      ssim_backward<float>(xs, yf.cview(), gf.cview(), a.view(), b.view(), wsf);
      results.push_back(a.storage());
      results.push_back(b.storage());
    }
  }
  set_num_threads(before);
  for (std::size_t k = 0; k < results.size(); k += 2) {
    INFO("result " << k / 2);
    CHECK(same_bits(results[k], results[0]));
    CHECK(same_bits(results[k + 1], results[1]));
  }
}
