// The loss terms of paper §3.3 (insta_dm/losses.hpp): known values on hand-computable inputs, the
// normalisations and their empty cases, finite differences of every backward with respect to every
// input, both option forms, thread determinism, errors.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <limits>
#include <vector>

#include <insta_dm/losses.hpp>
#include <insta_dm/losses/common.hpp>
#include <insta_dm/losses/geometric.hpp>
#include <insta_dm/losses/height.hpp>
#include <insta_dm/losses/photometric.hpp>
#include <insta_dm/losses/smoothness.hpp>
#include <insta_dm/losses/translation_prior.hpp>
#include <insta_dm/detail/vector_math.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::central;
using insta_dm::test::kinkless_depth;
using insta_dm::test::random_tensor;
using insta_dm::test::Rng;
using Catch::Matchers::Contains;

namespace {

constexpr double C1 = 0.01 * 0.01;  // SSIM of constant images involves C1 only

Tensor<double, 3> intrinsics(Index B, double fx, double fy, double cx, double cy) {
  Tensor<double, 3> K({B, 3, 3});
  for (Index b = 0; b < B; ++b) {
    K(b, 0, 0) = fx + 3.0 * b;
    K(b, 1, 1) = fy - 2.0 * b;
    K(b, 0, 2) = cx + 0.25 * b;
    K(b, 1, 2) = cy - 0.5 * b;
    K(b, 2, 2) = 1;
  }
  return K;
}

/// Checks every entry of `grad` against central differences of f with respect to `input`.
template <int N, int M, class F>
void check_gradient(Tensor<double, N>& input, const Tensor<double, M>& grad, F&& f, double h = 1e-6,
                    double eps = 1e-6, double margin = 1e-8) {
  REQUIRE(input.numel() == grad.numel());
  double largest = 0;
  for (Index i = 0; i < grad.numel(); ++i) largest = std::max(largest, std::abs(grad.data()[i]));
  CHECK(largest > 0);  // a check against an all-zero gradient would prove nothing
  for (Index i = 0; i < input.numel(); ++i) {
    INFO("entry " << i);
    CHECK(grad.data()[i] == Approx(central(input.data()[i], f, h)).epsilon(eps).margin(margin));
  }
}

/// A photometric problem: target, synthesized = target + offsets with |offset| in [0.05, 0.35] (away
/// from |.|'s kink), weight V in [0, 1] and a binary valid mask M (V = 0 where M = 0).
struct PhotoProblem {
  Index B, C, H, W;
  Tensor<double, 4> target, synth, weight, valid;
  PhotoProblem(Index B_, Index C_, Index H_, Index W_, std::uint64_t seed)
      : B(B_), C(C_), H(H_), W(W_), target({B_, C_, H_, W_}), synth({B_, C_, H_, W_}), weight({B_, 1, H_, W_}),
        valid({B_, 1, H_, W_}) {
    Rng rng(seed);
    for (Index i = 0; i < target.numel(); ++i) {
      target.data()[i] = rng.uniform(-0.8, 0.8);
      const double off = rng.uniform(0.05, 0.35);
      synth.data()[i] = target.data()[i] + (rng.uniform(0, 1) < 0.5 ? -off : off);
    }
    for (Index i = 0; i < weight.numel(); ++i) {
      valid.data()[i] = rng.uniform(0, 1) < 0.8 ? 1.0 : 0.0;
      weight.data()[i] = valid.data()[i] * rng.uniform(0.1, 1.0);
    }
  }
  ReconstructionInputs<double> inputs() const {
    return {target.cview(), synth.cview(), weight.cview(), valid.cview()};
  }
};

}  // namespace

// ---------------------------------------------------------------------------------------------
// Photometric error and L_r

TEST_CASE("photometric error of a constant offset: L1 and SSIM of constant images", "[losses][reconstruction][known]") {
  // target = 0.3, synthesized = 0.3 + 0.2 everywhere: |I - I^| = 0.2, no variance, so
  // (SSIM of constant images is exact up to the rounding of box(x^2) - mu^2 against C2: ~1e-12.)
  // SSIM = (2 a b + C1) / (a^2 + b^2 + C1), the same for every pixel and channel.
  const double a = 0.3, d = 0.2, b = a + d;
  Tensor<double, 4> I({2, 3, 4, 5}, a), Ih({2, 3, 4, 5}, b), pe({2, 1, 4, 5});
  LossWorkspace<double> ws;
  const double S = (2 * a * b + C1) / (a * a + b * b + C1);
  Options opt;
  opt.ssim_gamma = 0.0;  // pure L1: the mean over channels of |d| is d
  photometric_error<double>(I.cview(), Ih.cview(), pe.view(), ws, opt);
  for (double v : pe.storage()) CHECK(v == Approx(d).epsilon(1e-14));
  opt.ssim_gamma = 0.8;
  photometric_error<double>(I.cview(), Ih.cview(), pe.view(), ws, opt);
  for (double v : pe.storage()) CHECK(v == Approx(0.2 * d + 0.8 * (1 - S)).epsilon(1e-11));
  opt.photometric = PhotometricForm::reference;
  photometric_error<double>(I.cview(), Ih.cview(), pe.view(), ws, opt);
  for (double v : pe.storage()) CHECK(v == Approx(0.15 * d + 0.85 * (1 - S) / 2).epsilon(1e-11));
  // The reference clamps |d| at 1: an offset of 1.5 counts as 1.
  Tensor<double, 4> far({2, 3, 4, 5}, a + 1.5);
  photometric_error<double>(I.cview(), far.cview(), pe.view(), ws, opt);
  const double Sf = (2 * a * (a + 1.5) + C1) / (a * a + (a + 1.5) * (a + 1.5) + C1);
  for (double v : pe.storage()) CHECK(v == Approx(0.15 * 1.0 + 0.85 * (1 - Sf) / 2).epsilon(1e-11));
  // Identical images: 0 in both forms.
  photometric_error<double>(I.cview(), I.cview(), pe.view(), ws, opt);
  for (double v : pe.storage()) CHECK(v == Approx(0.0).margin(1e-15));
  opt.photometric = PhotometricForm::paper;
  photometric_error<double>(I.cview(), I.cview(), pe.view(), ws, opt);
  for (double v : pe.storage()) CHECK(v == Approx(0.0).margin(1e-15));
}

TEST_CASE("photometric error is the mean over channels", "[losses][reconstruction][known]") {
  // Channel offsets 0.1, 0.2, 0.6 on constant images, gamma = 0: pe = (0.1 + 0.2 + 0.6) / 3.
  Tensor<double, 4> I({1, 3, 3, 3}, 0.5), Ih({1, 3, 3, 3}), pe({1, 1, 3, 3});
  const double offs[3] = {0.1, -0.2, 0.6};
  for (Index c = 0; c < 3; ++c)
    for (Index y = 0; y < 3; ++y)
      for (Index x = 0; x < 3; ++x) Ih(0, c, y, x) = 0.5 + offs[c];
  LossWorkspace<double> ws;
  Options opt;
  opt.ssim_gamma = 0;
  photometric_error<double>(I.cview(), Ih.cview(), pe.view(), ws, opt);
  for (double v : pe.storage()) CHECK(v == Approx(0.3).epsilon(1e-14));
}

TEST_CASE("reconstruction loss: sum(V pe) / sum(M) over the batch; empty mask gives 0", "[losses][reconstruction][known]") {
  const double a = 0.3, d = 0.2;
  Tensor<double, 4> I({2, 1, 4, 5}, a), Ih({2, 1, 4, 5}, a + d);
  Tensor<double, 4> V({2, 1, 4, 5}, 0.0), M({2, 1, 4, 5}, 0.0), pe({2, 1, 4, 5});
  LossWorkspace<double> ws;
  Options opt;
  opt.ssim_gamma = 0;
  // M covers 6 pixels (4 in image 0, 2 in image 1); V = 0.5 on them, and V = 0.25 on one pixel
  // outside M (counted in the numerator, not in the normaliser).
  for (Index x = 0; x < 4; ++x) M(0, 0, 1, x) = 1, V(0, 0, 1, x) = 0.5;
  for (Index x = 0; x < 2; ++x) M(1, 0, 3, x) = 1, V(1, 0, 3, x) = 0.5;
  V(1, 0, 0, 0) = 0.25;
  const double L = reconstruction_loss<double>({I.cview(), Ih.cview(), V.cview(), M.cview()}, ws, opt, pe.view());
  CHECK(L == Approx((6 * 0.5 * d + 0.25 * d) / 6).epsilon(1e-13));
  for (double v : pe.storage()) CHECK(v == Approx(d).epsilon(1e-13));
  // V = M = 1: the plain mean of pe.
  Tensor<double, 4> ones({2, 1, 4, 5}, 1.0);
  CHECK(reconstruction_loss<double>({I.cview(), Ih.cview(), ones.cview(), ones.cview()}, ws, opt) ==
        Approx(d).epsilon(1e-13));
  // Empty mask: 0, and zero gradients, never NaN (even with a non-zero V and a NaN outside).
  Tensor<double, 4> zeros({2, 1, 4, 5}, 0.0);
  Ih(1, 0, 2, 2) = std::numeric_limits<double>::quiet_NaN();
  CHECK(reconstruction_loss<double>({I.cview(), Ih.cview(), V.cview(), zeros.cview()}, ws, opt) == 0.0);
  Tensor<double, 4> gI({2, 1, 4, 5}, 9.0), gIh({2, 1, 4, 5}, 9.0), gV({2, 1, 4, 5}, 9.0);
  reconstruction_loss_backward<double>({I.cview(), Ih.cview(), V.cview(), zeros.cview()}, 1.0,
                                       {gI.view(), gIh.view(), gV.view()}, ws, opt);
  for (auto* t : {&gI, &gIh, &gV})
    for (double v : t->storage()) CHECK(v == 0.0);
}

TEST_CASE("reconstruction loss counts only pixels whose SSIM window is valid (window support)", "[losses][reconstruction][known]") {
  // Image 0 (4 x 5): M = 0 at (1, 3) and (3, 0). Each removes the pixels whose 3x3 window (clipped
  // to the image) contains it; seven pixels are left. Image 1: M = 1 everywhere, and the image
  // border does not count as invalid: all 20 pixels count.
  auto I = random_tensor<double, 4>({2, 3, 4, 5}, 201, 0.1, 0.9);
  auto Ih = random_tensor<double, 4>({2, 3, 4, 5}, 202, 0.1, 0.9);
  auto V = random_tensor<double, 4>({2, 1, 4, 5}, 203, 0.2, 1.0);
  Tensor<double, 4> M({2, 1, 4, 5}, 1.0), pe({2, 1, 4, 5});
  M(0, 0, 1, 3) = 0, M(0, 0, 3, 0) = 0;
  V(0, 0, 1, 3) = 0, V(0, 0, 3, 0) = 0;
  const int counted[7][2] = {{0, 0}, {0, 1}, {1, 0}, {1, 1}, {3, 2}, {3, 3}, {3, 4}};
  // sum(V pe) over the seven pixels of image 0 and all of image 1, and over every pixel.
  const auto window_sum = [&] {
    double sum = 0;
    for (const auto& yx : counted) sum += V(0, 0, yx[0], yx[1]) * pe(0, 0, yx[0], yx[1]);
    for (Index i = 0; i < 20; ++i) sum += V.data()[20 + i] * pe.data()[20 + i];
    return sum;
  };
  const auto all_sum = [&] {
    double sum = 0;
    for (Index i = 0; i < V.numel(); ++i) sum += V.data()[i] * pe.data()[i];
    return sum;
  };
  LossWorkspace<double> lws;
  const auto loss = [&](const Options& opt) {
    return reconstruction_loss<double>({I.cview(), Ih.cview(), V.cview(), M.cview()}, lws, opt, pe.view());
  };
  Options opt;
  REQUIRE(opt.reconstruction_support == ReconstructionSupport::window);  // the default (paper)
  const double L = loss(opt);
  CHECK(L == Approx(window_sum() / (7 + 20)).epsilon(1e-13));
  // The pixel support (reference) counts all 18 + 20 valid pixels.
  opt.reconstruction_support = ReconstructionSupport::pixel;
  CHECK(loss(opt) == Approx(all_sum() / 38).epsilon(1e-13));
  // Without an SSIM term (gamma = 0) pe reads no neighbour, and the window support is the pixel one.
  opt.reconstruction_support = ReconstructionSupport::window;
  opt.ssim_gamma = 0;
  const double L1 = loss(opt);
  CHECK(L1 == Approx(all_sum() / 38).epsilon(1e-13));
  // The reference form always has an SSIM term.
  opt = Options::reference();
  opt.reconstruction_support = ReconstructionSupport::window;
  const double Lref = loss(opt);
  CHECK(Lref == Approx(window_sum() / 27).epsilon(1e-13));
  // No pixel with a valid window: 0 and zero gradients.
  Tensor<double, 4> sparse({1, 1, 4, 5}, 1.0), Vs({1, 1, 4, 5}, 0.5);
  sparse(0, 0, 1, 1) = 0, sparse(0, 0, 1, 3) = 0, sparse(0, 0, 3, 1) = 0, sparse(0, 0, 3, 4) = 0;
  auto I1 = random_tensor<double, 4>({1, 3, 4, 5}, 204, 0.1, 0.9), Ih1 = random_tensor<double, 4>({1, 3, 4, 5}, 205, 0.1, 0.9);
  opt = Options{};
  LossWorkspace<double> ws;
  CHECK(reconstruction_loss<double>({I1.cview(), Ih1.cview(), Vs.cview(), sparse.cview()}, ws, opt) == 0.0);
  Tensor<double, 4> gI({1, 3, 4, 5}, 9.0), gIh({1, 3, 4, 5}, 9.0), gV({1, 1, 4, 5}, 9.0);
  reconstruction_loss_backward<double>({I1.cview(), Ih1.cview(), Vs.cview(), sparse.cview()}, 1.0,
                                       {gI.view(), gIh.view(), gV.view()}, ws, opt);
  for (auto* t : {&gI, &gIh, &gV})
    for (double v : t->storage()) CHECK(v == 0.0);
}

TEST_CASE("reconstruction_loss_backward matches finite differences (paper form)", "[losses][reconstruction][derivative]") {
  for (ReconstructionSupport support : {ReconstructionSupport::window, ReconstructionSupport::pixel}) {
    INFO("support " << (support == ReconstructionSupport::window ? "window" : "pixel"));
    PhotoProblem p(2, 3, 5, 6, 101);
    LossWorkspace<double> ws;
    Options opt;  // paper, gamma = 0.8
    opt.reconstruction_support = support;
    const auto f = [&]() { return reconstruction_loss<double>(p.inputs(), ws, opt); };
    Tensor<double, 4> gI({2, 3, 5, 6}), gIh({2, 3, 5, 6}), gV({2, 1, 5, 6});
    const double g = 1.7;
    reconstruction_loss_backward<double>(p.inputs(), g, {gI.view(), gIh.view(), gV.view()}, ws, opt);
    const auto fg = [&]() { return g * f(); };
    check_gradient(p.target, gI, fg);
    check_gradient(p.synth, gIh, fg);
    check_gradient(p.weight, gV, fg);
    // The window support drops some valid pixels of this mask (80% valid): their V gets no gradient.
    if (support == ReconstructionSupport::window) {
      Index dropped = 0;
      for (Index i = 0; i < gV.numel(); ++i) dropped += p.valid.data()[i] > 0 && gV.data()[i] == 0.0;
      CHECK(dropped > 0);
    }
  }
}

TEST_CASE("reconstruction_loss_backward matches finite differences (reference form)", "[losses][reconstruction][derivative]") {
  PhotoProblem p(2, 3, 5, 6, 102);
  // A few offsets beyond the clamp at 1: there the L1 part has no gradient.
  p.synth(0, 0, 1, 1) = p.target(0, 0, 1, 1) + 1.4;
  p.synth(1, 2, 4, 5) = p.target(1, 2, 4, 5) - 1.3;
  LossWorkspace<double> ws;
  Options opt = Options::reference();
  for (ReconstructionSupport support : {ReconstructionSupport::pixel, ReconstructionSupport::window}) {
  opt.reconstruction_support = support;
  const auto f = [&]() { return reconstruction_loss<double>(p.inputs(), ws, opt); };
  Tensor<double, 4> gI({2, 3, 5, 6}), gIh({2, 3, 5, 6}), gV({2, 1, 5, 6});
  reconstruction_loss_backward<double>(p.inputs(), 1.0, {gI.view(), gIh.view(), gV.view()}, ws, opt);
  check_gradient(p.target, gI, f);
  check_gradient(p.synth, gIh, f);
  check_gradient(p.weight, gV, f);
  }
}

TEST_CASE("photometric_error_backward matches finite differences in both forms", "[losses][reconstruction][derivative]") {
  for (PhotometricForm form : {PhotometricForm::paper, PhotometricForm::reference}) {
    PhotoProblem p(1, 2, 4, 5, 103);
    auto gpe = random_tensor<double, 4>({1, 1, 4, 5}, 104, -1, 1);
    LossWorkspace<double> ws;
    Options opt;
    opt.photometric = form;
    opt.ssim_gamma = 0.6;
    const auto f = [&]() {
      Tensor<double, 4> pe({1, 1, 4, 5});
      photometric_error<double>(p.target.cview(), p.synth.cview(), pe.view(), ws, opt);
      double L = 0;
      for (Index i = 0; i < pe.numel(); ++i) L += gpe.data()[i] * pe.data()[i];
      return L;
    };
    Tensor<double, 4> gI({1, 2, 4, 5}), gIh({1, 2, 4, 5});
    photometric_error_backward<double>(p.target.cview(), p.synth.cview(), gpe.cview(), gI.view(), gIh.view(), ws, opt);
    check_gradient(p.target, gI, f);
    check_gradient(p.synth, gIh, f);
    // Only one of the two asked for: the same values.
    Tensor<double, 4> gI_only({1, 2, 4, 5});
    photometric_error_backward<double>(p.target.cview(), p.synth.cview(), gpe.cview(), gI_only.view(), {}, ws, opt);
    CHECK(gI_only.storage() == gI.storage());
  }
}

// ---------------------------------------------------------------------------------------------
// D^diff and L_g

TEST_CASE("depth inconsistency: known values, the mask, and non-positive depths", "[losses][geometric][known]") {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  Tensor<double, 4> a({1, 1, 1, 9}), b({1, 1, 1, 9}), m({1, 1, 1, 9}, 1.0), out({1, 1, 1, 9});
  const double va[9] = {3, 2, 0, 1, 0, 5, 3, -1, nan}, vb[9] = {1, 2, 0, -1, 4, 7, -1, -2, 1};
  for (Index x = 0; x < 9; ++x) a(0, 0, 0, x) = va[x], b(0, 0, 0, x) = vb[x];
  m(0, 0, 0, 5) = 0.5;
  depth_inconsistency<double>(a.cview(), b.cview(), m.cview(), out.view());
  CHECK(out(0, 0, 0, 0) == Approx(0.5));  // |3 - 1| / 4
  CHECK(out(0, 0, 0, 1) == 0.0);          // equal depths
  CHECK(out(0, 0, 0, 2) == 1.0);          // Da + Db = 0: maximally inconsistent ...
  CHECK(out(0, 0, 0, 3) == 1.0);
  CHECK(out(0, 0, 0, 4) == 1.0);          // one depth 0
  CHECK(out(0, 0, 0, 5) == Approx(0.5 * 2.0 / 12.0));
  CHECK(out(0, 0, 0, 6) == 1.0);          // mixed signs: |4| / 2, clamped at 1
  CHECK(out(0, 0, 0, 7) == 1.0);          // Da + Db < 0
  CHECK(std::isnan(out(0, 0, 0, 8)));     // NaN depth stays NaN ...
  m(0, 0, 0, 8) = 0;                      // ... unless masked out: 0
  depth_inconsistency<double>(a.cview(), b.cview(), m.cview(), out.view());
  CHECK(out(0, 0, 0, 8) == 0.0);
  // The per-pixel convention of instance_synthesis.hpp, for the inputs both define alike.
  for (Index x = 0; x < 8; ++x) {
    if (x == 6) continue;  // mixed signs with a positive sum: the reference's clamp here
    double da, db;
    const double v = depth_inconsistency<double>(va[x], vb[x], &da, &db);
    CHECK(v == (va[x] + vb[x] > 0 ? std::abs(va[x] - vb[x]) / (va[x] + vb[x]) : 1.0));
  }
  Tensor<double, 4> g({1, 1, 1, 9}, 1.0), ga({1, 1, 1, 9}), gb({1, 1, 1, 9});
  depth_inconsistency_backward<double>(a.cview(), b.cview(), m.cview(), g.cview(), ga.view(), gb.view());
  CHECK(ga(0, 0, 0, 0) == Approx(2.0 * 1 / 16));  // 2 Db / s^2
  CHECK(gb(0, 0, 0, 0) == Approx(-2.0 * 3 / 16));
  CHECK(ga(0, 0, 0, 1) == 0.0);  // sign(0) = 0
  for (Index x : {2, 3, 6, 7, 8}) {  // s <= 0, clamped, masked out: no gradient
    CHECK(ga(0, 0, 0, x) == 0.0);
    CHECK(gb(0, 0, 0, x) == 0.0);
  }
  CHECK(ga(0, 0, 0, 4) == Approx(-2.0 * 4 / 16));  // at the bound q = 1 the gradient passes (a < b)
  CHECK(ga(0, 0, 0, 5) == Approx(-0.5 * 2.0 * 7 / 144));
  // Without a mask: every pixel counts.
  depth_inconsistency<double>(a.cview(), b.cview(), {}, out.view());
  CHECK(out(0, 0, 0, 5) == Approx(2.0 / 12.0));
  CHECK(std::isnan(out(0, 0, 0, 8)));
}

TEST_CASE("depth_inconsistency_backward matches finite differences", "[losses][geometric][derivative]") {
  auto a = random_tensor<double, 4>({2, 1, 4, 5}, 201, 1, 6);
  auto b = random_tensor<double, 4>({2, 1, 4, 5}, 202, 1, 6);
  auto m = random_tensor<double, 4>({2, 1, 4, 5}, 203, 0, 1);
  for (auto& v : m.storage()) v = v < 0.2 ? 0.0 : v;
  auto g = random_tensor<double, 4>({2, 1, 4, 5}, 204, -1, 1);
  for (Index i = 0; i < a.numel(); ++i)
    if (std::abs(a.data()[i] - b.data()[i]) < 0.05) a.data()[i] += 0.1;  // away from |.|'s kink
  const auto f = [&]() {
    Tensor<double, 4> out({2, 1, 4, 5});
    depth_inconsistency<double>(a.cview(), b.cview(), m.cview(), out.view());
    double L = 0;
    for (Index i = 0; i < out.numel(); ++i) L += g.data()[i] * out.data()[i];
    return L;
  };
  Tensor<double, 4> ga({2, 1, 4, 5}), gb({2, 1, 4, 5});
  depth_inconsistency_backward<double>(a.cview(), b.cview(), m.cview(), g.cview(), ga.view(), gb.view());
  check_gradient(a, ga, f);
  check_gradient(b, gb, f);
}

TEST_CASE("geometric consistency loss: the masked mean, empty mask 0, gradient M / sum(M)", "[losses][geometric]") {
  Tensor<double, 4> dd({2, 1, 3, 4}, 0.3), m({2, 1, 3, 4}, 0.0);
  LossWorkspace<double> ws;
  CHECK(geometric_consistency_loss<double>(dd.cview(), m.cview(), ws) == 0.0);
  Tensor<double, 4> g({2, 1, 3, 4}, 5.0);
  geometric_consistency_loss_backward<double>(dd.cview(), m.cview(), 1.0, g.view(), ws);
  for (double v : g.storage()) CHECK(v == 0.0);
  for (Index x = 0; x < 4; ++x) m(1, 0, 2, x) = 1;
  m(0, 0, 0, 0) = 1;
  dd(0, 0, 0, 0) = 0.8;
  dd(0, 0, 1, 1) = std::numeric_limits<double>::quiet_NaN();  // outside the mask: skipped
  CHECK(geometric_consistency_loss<double>(dd.cview(), m.cview(), ws) == Approx((0.8 + 4 * 0.3) / 5));
  // Finite differences (L_g is linear in D^diff).
  dd(0, 0, 1, 1) = 0.1;
  auto mm = random_tensor<double, 4>({2, 1, 3, 4}, 205, 0, 1);
  auto ddr = random_tensor<double, 4>({2, 1, 3, 4}, 206, 0, 1);
  const auto f = [&]() { return 0.7 * geometric_consistency_loss<double>(ddr.cview(), mm.cview(), ws); };
  geometric_consistency_loss_backward<double>(ddr.cview(), mm.cview(), 0.7, g.view(), ws);
  check_gradient(ddr, g, f, 1e-4, 1e-9, 1e-12);
}

// ---------------------------------------------------------------------------------------------
// L_s

TEST_CASE("smoothness, paper form: the squared gradient of a linear ramp", "[losses][smoothness][known]") {
  const Index B = 2, C = 3, H = 4, W = 6;
  const double a = 0.3, b = -0.7;
  Tensor<double, 4> D({B, 1, H, W}), I({B, C, H, W}, 0.25);
  for (Index k = 0; k < B; ++k)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) D(k, 0, y, x) = 5 + a * x + b * y;
  LossWorkspace<double> ws;
  const Options opt;  // paper
  // Constant image: weights 1. Per image H (W-1) horizontal and (H-1) W vertical differences, over H W.
  const double expected = (a * a * H * (W - 1) + b * b * (H - 1) * W) / double(H * W);
  CHECK(smoothness_loss<double>(D.cview(), I.cview(), ws, opt) == Approx(expected).epsilon(1e-13));
  // An image ramp along x, I = 0.4 x in every channel: w_x = exp(-0.4), w_y = 1.
  for (Index k = 0; k < B; ++k)
    for (Index c = 0; c < C; ++c)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) I(k, c, y, x) = 0.4 * x;
  const double expected_edge = (std::exp(-0.8) * a * a * H * (W - 1) + b * b * (H - 1) * W) / double(H * W);
  CHECK(smoothness_loss<double>(D.cview(), I.cview(), ws, opt) == Approx(expected_edge).epsilon(1e-13));
  // A constant depth: 0.
  Tensor<double, 4> flat({B, 1, H, W}, 3.0);
  CHECK(smoothness_loss<double>(flat.cview(), I.cview(), ws, opt) == 0.0);
}

TEST_CASE("smoothness, reference form: zero on a constant depth, mean-normalised L1 of a ramp", "[losses][smoothness][known]") {
  const Index B = 2, C = 1, H = 3, W = 5;
  Tensor<double, 4> flat({B, 1, H, W}, 4.2), I({B, C, H, W}, 0.0);
  auto noisy_image = random_tensor<double, 4>({B, C, H, W}, 301, 0, 1);
  LossWorkspace<double> ws;
  const Options opt = Options::reference();
  CHECK(smoothness_loss<double>(flat.cview(), noisy_image.cview(), ws, opt) == 0.0);
  Tensor<double, 4> g({B, 1, H, W});
  // D = 2 + 0.5 x: mean 3, |dx D'| = 0.5 / (3 + 1e-7) on H (W-1) pixels, over H W.
  Tensor<double, 4> D({B, 1, H, W});
  for (Index k = 0; k < B; ++k)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) D(k, 0, y, x) = 2 + 0.5 * x;
  const double expected = 0.5 / (3 + 1e-7) * H * (W - 1) / double(H * W);
  CHECK(smoothness_loss<double>(D.cview(), I.cview(), ws, opt) == Approx(expected).epsilon(1e-13));
  // Scale invariant up to the 1e-7: 10 D gives the same loss.
  for (auto& v : D.storage()) v *= 10;
  CHECK(smoothness_loss<double>(D.cview(), I.cview(), ws, opt) == Approx(expected).epsilon(1e-7));
}

TEST_CASE("smoothness_loss_backward matches finite differences in both forms", "[losses][smoothness][derivative]") {
  for (SmoothnessForm form : {SmoothnessForm::paper, SmoothnessForm::reference}) {
    const Index B = 2, C = 3, H = 5, W = 6;
    auto D = kinkless_depth(B, H, W, 302);  // away from the kink of the reference's |.|
    auto I = random_tensor<double, 4>({B, C, H, W}, 303, 0, 1);
    LossWorkspace<double> ws;
    Options opt;
    opt.smoothness = form;
    const double g = 0.9;
    const auto f = [&]() { return g * smoothness_loss<double>(D.cview(), I.cview(), ws, opt); };
    Tensor<double, 4> gD({B, 1, H, W});
    smoothness_loss_backward<double>(D.cview(), I.cview(), g, gD.view(), ws, opt);
    check_gradient(D, gD, f);
  }
}

TEST_CASE("exp_nonpositive, the edge weights' exp: within 2 ulp of std::exp on [-87, 0], 0 below", "[losses][smoothness]") {
  Rng rng(41);
  int worst = 0;
  for (int i = 0; i < 200000; ++i) {
    const float x = i < 100 ? -float(i) * 0.87f : float(rng.uniform(i % 2 ? -87.0 : -1.0, 0.0));
    const float a = detail::exp_nonpositive(x), b = std::exp(x);
    std::int32_t ia, ib;
    std::memcpy(&ia, &a, 4);
    std::memcpy(&ib, &b, 4);
    worst = std::max(worst, std::abs(ia - ib));
  }
  CHECK(worst <= 2);
  CHECK(detail::exp_nonpositive(0.0f) == 1.0f);
  CHECK(detail::exp_nonpositive(-100.0f) == 0.0f);
  CHECK(detail::exp_nonpositive(-std::numeric_limits<float>::infinity()) == 0.0f);
  CHECK(std::isnan(detail::exp_nonpositive(std::numeric_limits<float>::quiet_NaN())));
  CHECK(detail::exp_nonpositive(-0.5) == std::exp(-0.5));  // double: std::exp
}

TEST_CASE("smoothness: the row kernel's edge weights are edge_weight's, in float and double", "[losses][smoothness]") {
  // an odd width that spans two chunks of the forward, and a strided image view
  const Index B = 2, C = 3, H = 3, W = detail::kEdgeChunk + 37;
  const auto check = [&](auto zero) {
    using T = decltype(zero);
    auto big = random_tensor<T, 4>({B, C, H, 2 * W}, 5, 0.0, 1.0);
    const TensorView<const T, 4> I(big.data(), {B, C, H, W}, {C * H * 2 * W, H * 2 * W, 2 * W, 2});
    std::vector<T> wx(static_cast<std::size_t>(W)), wy(wx.size());
    for (Index b = 0; b < B; ++b)
      for (Index y = 0; y < H; ++y) {
        detail::edge_weights_row(I, b, y, 0, W, C, wx.data(), wy.data());
        for (Index x = 0; x < W; ++x) {
          CHECK(wx[std::size_t(x)] == (x > 0 ? detail::edge_weight(I, b, y, x, y, x - 1, C) : T(0)));
          CHECK(wy[std::size_t(x)] == (y > 0 ? detail::edge_weight(I, b, y, x, y - 1, x, C) : T(0)));
        }
      }
  };
  check(0.0f);
  check(0.0);
}

TEST_CASE("smoothness on one row or one column", "[losses][smoothness]") {
  Tensor<double, 4> D({1, 1, 1, 4}), I({1, 2, 1, 4}, 0.0);
  for (Index x = 0; x < 4; ++x) D(0, 0, 0, x) = x * 0.5;
  LossWorkspace<double> ws;
  CHECK(smoothness_loss<double>(D.cview(), I.cview(), ws) == Approx(3 * 0.25 / 4));
  Tensor<double, 4> one({1, 1, 1, 1}, 2.0), I1({1, 1, 1, 1});
  CHECK(smoothness_loss<double>(one.cview(), I1.cview(), ws) == 0.0);
  Tensor<double, 4> g({1, 1, 1, 1}, 3.0);
  smoothness_loss_backward<double>(one.cview(), I1.cview(), 1.0, g.view(), ws, Options::reference());
  CHECK(g(0, 0, 0, 0) == 0.0);
}

// ---------------------------------------------------------------------------------------------
// L_t

namespace {

/// Instances as boxes: target masks, warped masks (shifted boxes), depths, K, translations.
struct TranslationProblem {
  Index B, N, H, W;
  Tensor<double, 4> Dt, Mt, Dw, Mw;
  Tensor<double, 3> t, K;
  TranslationProblem(Index B_, Index N_, Index H_, Index W_, std::uint64_t seed)
      : B(B_), N(N_), H(H_), W(W_), Dt({B_, 1, H_, W_}), Mt({B_, N_, H_, W_}), Dw({B_, 1, H_, W_}),
        Mw({B_, N_, H_, W_}), t({B_, N_, 3}), K(intrinsics(B_, 40, 42, 0.5 * (W_ - 1) + 0.3, 0.5 * (H_ - 1) - 0.2)) {
    Rng rng(seed);
    for (auto& v : Dt.storage()) v = rng.uniform(3, 8);
    for (auto& v : Dw.storage()) v = rng.uniform(3, 8);
    for (Index b = 0; b < B; ++b)
      for (Index k = 0; k < N; ++k) {
        const Index y0 = Index(rng.uniform(0, H - 3)), x0 = Index(rng.uniform(0, W - 3));
        const Index sx = Index(rng.uniform(-1, 2)), sy = Index(rng.uniform(-1, 2));
        for (Index y = y0; y < y0 + 3; ++y)
          for (Index x = x0; x < x0 + 3; ++x) {
            Mt(b, k, y, x) = 1;
            const Index yw = std::min(std::max(y + sy, Index(0)), H - 1), xw = std::min(std::max(x + sx, Index(0)), W - 1);
            Mw(b, k, yw, xw) = 1;
          }
        for (int j = 0; j < 3; ++j) t(b, k, j) = rng.uniform(-1, 1);
      }
  }
  TranslationPriorInputs<double> inputs() const {
    return {t.cview(), Dt.cview(), Mt.cview(), Dw.cview(), Mw.cview(), K.cview()};
  }
};

}  // namespace

TEST_CASE("translation prior of boxes: t_p from the mean 3-D points", "[losses][translation][known]") {
  // One instance, a 3x3 box centred on the principal point at depth 5 in the target and at depth 6
  // in the forward-warped frame: the object moved 1 away, t_p = 6 K^-1 c - 5 K^-1 c = (0, 0, 1), the
  // translation of P^k_{t->s} (which maps the target's points onto the warped frame's).
  const Index H = 7, W = 9;
  Tensor<double, 4> Dt({1, 1, H, W}, 5.0), Dw({1, 1, H, W}, 6.0), Mt({1, 1, H, W}), Mw({1, 1, H, W});
  Tensor<double, 3> K({1, 3, 3});
  K(0, 0, 0) = 50, K(0, 1, 1) = 45, K(0, 0, 2) = 4, K(0, 1, 2) = 3, K(0, 2, 2) = 1;
  for (Index y = 2; y <= 4; ++y)
    for (Index x = 3; x <= 5; ++x) Mt(0, 0, y, x) = Mw(0, 0, y, x) = 1;
  Tensor<double, 3> t({1, 1, 3});
  t(0, 0, 0) = 0.1, t(0, 0, 1) = -0.05, t(0, 0, 2) = 1.0;
  Tensor<double, 3> prior({1, 1, 3});
  Tensor<double, 2> valid({1, 1});
  LossWorkspace<double> ws;
  TranslationPriorInputs<double> in{t.cview(), Dt.cview(), Mt.cview(), Dw.cview(), Mw.cview(), K.cview()};
  double L = translation_prior_loss<double>(in, ws, {}, {prior.view(), valid.view()});
  CHECK(prior(0, 0, 0) == Approx(0.0).margin(1e-14));
  CHECK(prior(0, 0, 1) == Approx(0.0).margin(1e-14));
  CHECK(prior(0, 0, 2) == Approx(1.0).epsilon(1e-14));
  CHECK(valid(0, 0) == 1.0);
  CHECK(L == Approx(0.15).epsilon(1e-13));
  // The warped box 2 px to the right at the same depth 5: t_p = 5 (2 / fx) along x.
  Tensor<double, 4> Mw2({1, 1, H, W});
  for (Index y = 2; y <= 4; ++y)
    for (Index x = 5; x <= 7; ++x) Mw2(0, 0, y, x) = 1;
  in.warped_masks = Mw2.cview();
  in.warped_depth = Dt.cview();
  L = translation_prior_loss<double>(in, ws, {}, {prior.view(), {}});
  CHECK(prior(0, 0, 0) == Approx(5 * 2.0 / 50).epsilon(1e-13));
  CHECK(prior(0, 0, 1) == Approx(0.0).margin(1e-14));
  CHECK(prior(0, 0, 2) == Approx(0.0).margin(1e-14));
  CHECK(L == Approx(std::abs(0.1 - 0.2) + 0.05 + 1.0).epsilon(1e-13));
}

TEST_CASE("translation prior agrees with explicit back-projection of every pixel", "[losses][translation]") {
  TranslationProblem p(2, 3, 8, 10, 401);
  Tensor<double, 3> prior({2, 3, 3});
  LossWorkspace<double> ws;
  const double L = translation_prior_loss<double>(p.inputs(), ws, {}, {prior.view(), {}});
  double expected = 0;
  for (Index b = 0; b < 2; ++b) {
    Matrix3<double> K;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(i, j) = p.K(b, i, j);
    const Matrix3<double> K_inv = intrinsics_inverse(K);
    for (Index k = 0; k < 3; ++k) {
      Vector3<double> st = Vector3<double>::Zero(), sw = Vector3<double>::Zero();
      double nt = 0, nw = 0;
      for (Index y = 0; y < 8; ++y)
        for (Index x = 0; x < 10; ++x) {
          const Vector2<double> uv{double(x), double(y)};
          if (p.Mt(b, k, y, x) != 0) st += backproject<double>(K_inv, uv, p.Dt(b, 0, y, x)), nt += 1;
          if (p.Mw(b, k, y, x) != 0) sw += backproject<double>(K_inv, uv, p.Dw(b, 0, y, x)), nw += 1;
        }
      const Vector3<double> tp = sw / nw - st / nt;
      for (int j = 0; j < 3; ++j) {
        CHECK(prior(b, k, j) == Approx(tp(j)).margin(1e-13));
        expected += std::abs(p.t(b, k, j) - tp(j));
      }
    }
  }
  CHECK(L == Approx(expected).epsilon(1e-13));
}

TEST_CASE("translation prior: empty masks and no instances give 0", "[losses][translation]") {
  TranslationProblem p(2, 2, 6, 7, 402);
  for (Index y = 0; y < 6; ++y)
    for (Index x = 0; x < 7; ++x) p.Mw(1, 0, y, x) = 0, p.Mt(0, 1, y, x) = 0;  // two invalid instances
  Tensor<double, 2> valid({2, 2});
  Tensor<double, 3> prior({2, 2, 3}, 9.0);
  LossWorkspace<double> ws;
  const double L = translation_prior_loss<double>(p.inputs(), ws, {}, {prior.view(), valid.view()});
  CHECK(valid(0, 0) == 1.0);
  CHECK(valid(0, 1) == 0.0);
  CHECK(valid(1, 0) == 0.0);
  CHECK(valid(1, 1) == 1.0);
  for (int j = 0; j < 3; ++j) CHECK(prior(0, 1, j) == 0.0);
  double expected = 0;
  for (int j = 0; j < 3; ++j)
    expected += std::abs(p.t(0, 0, j) - prior(0, 0, j)) + std::abs(p.t(1, 1, j) - prior(1, 1, j));
  CHECK(L == Approx(expected).epsilon(1e-14));
  Tensor<double, 3> gt({2, 2, 3}, 9.0);
  Options opt;
  opt.translation_prior_constant = false;
  translation_prior_loss_backward<double>(p.inputs(), 1.0, {gt.view(), {}, {}}, ws, opt);
  for (int j = 0; j < 3; ++j) {
    CHECK(gt(0, 1, j) == 0.0);
    CHECK(gt(1, 0, j) == 0.0);
  }
  // N = 0: no instances at all.
  Tensor<double, 4> M0({2, 0, 6, 7});
  Tensor<double, 3> t0({2, 0, 3});
  TranslationPriorInputs<double> in0{t0.cview(), p.Dt.cview(), M0.cview(), p.Dw.cview(), M0.cview(), p.K.cview()};
  CHECK(translation_prior_loss<double>(in0, ws) == 0.0);
  Tensor<double, 4> gD({2, 1, 6, 7}, 9.0);
  translation_prior_loss_backward<double>(in0, 1.0, {t0.view(), gD.view(), {}}, ws, opt);
  for (double v : gD.storage()) CHECK(v == 0.0);
}

TEST_CASE("translation_prior_loss_backward matches finite differences; constant prior has no depth gradient", "[losses][translation][derivative]") {
  TranslationProblem p(2, 3, 7, 9, 403);
  // Weighted (non-binary) masks are allowed: the means are weighted by them.
  p.Mt(0, 1, 3, 3) *= 0.5;
  LossWorkspace<double> ws;
  Tensor<double, 3> prior({2, 3, 3});
  translation_prior_loss<double>(p.inputs(), ws, {}, {prior.view(), {}});
  for (Index i = 0; i < p.t.numel(); ++i)  // keep t away from t_p (the kink of |.|)
    if (std::abs(p.t.data()[i] - prior.data()[i]) < 0.05) p.t.data()[i] += 0.1;
  const double g = 1.3;
  for (bool constant : {true, false}) {
    Options opt;
    opt.translation_prior_constant = constant;
    const auto f = [&]() { return g * translation_prior_loss<double>(p.inputs(), ws, opt); };
    Tensor<double, 3> gt({2, 3, 3});
    Tensor<double, 4> gDt({2, 1, 7, 9}, 5.0), gDw({2, 1, 7, 9}, 5.0);
    translation_prior_loss_backward<double>(p.inputs(), g, {gt.view(), gDt.view(), gDw.view()}, ws, opt);
    check_gradient(p.t, gt, f);
    if (constant) {
      for (double v : gDt.storage()) CHECK(v == 0.0);
      for (double v : gDw.storage()) CHECK(v == 0.0);
    } else {
      check_gradient(p.Dt, gDt, f);
      check_gradient(p.Dw, gDw, f);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// L_h

namespace {

/// Image of depth `background` with one box of rows [r0, r1] and columns [c0, c1] at depth `z`.
struct HeightScene {
  Tensor<double, 4> D, M;
  Tensor<double, 3> K;
  HeightScene(Index H, Index W, double background, double z, Index r0, Index r1, Index c0, Index c1, double fy)
      : D({1, 1, H, W}, background), M({1, 1, H, W}), K(intrinsics(1, 30, fy, 0.5 * (W - 1), 0.5 * (H - 1))) {
    for (Index y = r0; y <= r1; ++y)
      for (Index x = c0; x <= c1; ++x) D(0, 0, y, x) = z, M(0, 0, y, x) = 1;
  }
  HeightLossInputs<double> inputs(double p_h) const { return {D.cview(), M.cview(), K.cview(), p_h}; }
};

}  // namespace

TEST_CASE("height loss of a box of known size at known depth is 0 when p_h matches", "[losses][height][known]") {
  // A box 4 rows tall (rows 2..5) at depth 8, f_y = 40: p_h = Z h / f_y.
  const double Z = 8, fy = 40;
  HeightScene s(10, 12, 20.0, Z, 2, 5, 3, 7, fy);
  LossWorkspace<double> ws;
  Tensor<double, 2> valid({1, 1}), height({1, 1});
  CHECK(height_loss<double>(s.inputs(Z * 4 / fy), ws, {}, {valid.view(), height.view()}) == Approx(0.0).margin(1e-15));
  CHECK(height(0, 0) == 4.0);
  CHECK(valid(0, 0) == 1.0);
  // The reference measures max row - min row = 3.
  Options ref_height;
  ref_height.pixel_height = PixelHeight::max_minus_min;
  CHECK(height_loss<double>(s.inputs(Z * 3 / fy), ws, ref_height, {{}, height.view()}) ==
        Approx(0.0).margin(1e-15));
  CHECK(height(0, 0) == 3.0);
  // A mismatched prior: |Z - f_y p_h / h| / mean(D).
  const double mean = (20.0 * (120 - 20) + Z * 20) / 120;
  CHECK(height_loss<double>(s.inputs(1.0), ws) == Approx(std::abs(Z - fy * 1.0 / 4) / mean).epsilon(1e-13));
}

TEST_CASE("height loss: averaged over valid instances; empty masks and no instances give 0", "[losses][height]") {
  const Index B = 2, N = 3, H = 8, W = 9;
  auto D = random_tensor<double, 4>({B, 1, H, W}, 501, 3, 9);
  Tensor<double, 4> M({B, N, H, W});
  // Image 0: instances 0 and 1 boxes; instance 2 empty. Image 1: instance 0 a box; instance 1 one row
  // (h = 1 rows spanned, h = 0 and skipped by max_minus_min); instance 2 empty.
  for (Index y = 1; y <= 3; ++y)
    for (Index x = 2; x <= 4; ++x) M(0, 0, y, x) = 1;
  for (Index y = 4; y <= 7; ++y)
    for (Index x = 5; x <= 6; ++x) M(0, 1, y, x) = 1;
  for (Index y = 0; y <= 5; ++y)
    for (Index x = 0; x <= 2; ++x) M(1, 0, y, x) = 1;
  for (Index x = 3; x <= 8; ++x) M(1, 1, 6, x) = 1;
  const auto K = intrinsics(B, 30, 35, 4, 3.5);
  LossWorkspace<double> ws;
  const double p_h = 0.9;
  Tensor<double, 2> valid({B, N}), height({B, N});
  const double L = height_loss<double>({D.cview(), M.cview(), K.cview(), p_h}, ws, {}, {valid.view(), height.view()});
  const double expect_valid[2][3] = {{1, 1, 0}, {1, 1, 0}};
  const double expect_h[2][3] = {{3, 4, 0}, {6, 1, 0}};
  double sum = 0;
  for (Index b = 0; b < B; ++b) {
    double mean = 0;
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) mean += D(b, 0, y, x) / (H * W);
    for (Index k = 0; k < N; ++k) {
      CHECK(valid(b, k) == expect_valid[b][k]);
      CHECK(height(b, k) == expect_h[b][k]);
      if (!expect_valid[b][k]) continue;
      double s = 0, n = 0;
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x)
          if (M(b, k, y, x) != 0) s += D(b, 0, y, x), n += 1;
      sum += std::abs(s / n - K(b, 1, 1) * p_h / expect_h[b][k]) / mean;
    }
  }
  CHECK(L == Approx(sum / 4).epsilon(1e-13));
  // max_minus_min: the one-row instance has h = 0 and is skipped (3 valid instances).
  HeightLossInputs<double> in{D.cview(), M.cview(), K.cview(), p_h};
  Options ref_height;
  ref_height.pixel_height = PixelHeight::max_minus_min;
  height_loss<double>(in, ws, ref_height, {valid.view(), {}});
  CHECK(valid(1, 1) == 0.0);
  // No instance valid at all: 0, and zero gradients (never NaN).
  Tensor<double, 4> empty({B, N, H, W});
  HeightLossInputs<double> in_empty{D.cview(), empty.cview(), K.cview(), p_h};
  CHECK(height_loss<double>(in_empty, ws) == 0.0);
  Tensor<double, 4> gD({B, 1, H, W}, 4.0);
  double g_ph = 4.0;
  height_loss_backward<double>(in_empty, 1.0, {gD.view(), &g_ph}, ws);
  CHECK(g_ph == 0.0);
  for (double v : gD.storage()) CHECK(v == 0.0);
  Tensor<double, 4> none({B, 0, H, W});
  CHECK(height_loss<double>({D.cview(), none.cview(), K.cview(), p_h}, ws) == 0.0);
  // A NaN depth inside a mask makes the instance invalid, as in the reference: not NaN.
  D(0, 0, 2, 3) = std::numeric_limits<double>::quiet_NaN();
  const double Lnan = height_loss<double>({D.cview(), M.cview(), K.cview(), p_h}, ws, {}, {valid.view(), {}});
  CHECK(std::isfinite(Lnan));
  CHECK(valid(0, 0) == 0.0);
  CHECK(valid(0, 1) == 0.0);  // the image mean is NaN too
}

TEST_CASE("height_loss_backward matches finite differences (mean depth detached or not)", "[losses][height][derivative]") {
  const Index B = 2, N = 2, H = 7, W = 8;
  auto D = random_tensor<double, 4>({B, 1, H, W}, 502, 3, 9);
  Tensor<double, 4> M({B, N, H, W});
  for (Index y = 1; y <= 4; ++y)
    for (Index x = 1; x <= 3; ++x) M(0, 0, y, x) = 1, M(1, 1, y + 2, x + 3) = 1;
  for (Index y = 0; y <= 2; ++y)
    for (Index x = 4; x <= 7; ++x) M(0, 1, y, x) = 1;
  M(0, 1, 1, 5) = 0.5;  // a weighted pixel
  const auto K = intrinsics(B, 30, 35, 4, 3.5);
  double p_h = 0.6;  // approximate depths 35 * 0.6 / h = 5.25 (h = 4), 7 (h = 3): some above, some below
  const double g = 0.8;
  LossWorkspace<double> ws;
  for (bool detach : {true, false}) {
    Options opt;
    opt.height_detach_mean_depth = detach;
    const auto loss = [&]() { return g * height_loss<double>({D.cview(), M.cview(), K.cview(), p_h}, ws, opt); };
    Tensor<double, 4> gD({B, 1, H, W});
    double g_ph = 0;
    height_loss_backward<double>({D.cview(), M.cview(), K.cview(), p_h}, g, {gD.view(), &g_ph}, ws, opt);
    CHECK(g_ph == Approx(central(p_h, loss)).epsilon(1e-6).margin(1e-9));
    if (!detach) {
      check_gradient(D, gD, loss);
      continue;
    }
    // Detached: the loss holds mean(D) fixed, which finite differences of D cannot. Along
    // e_p - e_q (q a pixel outside every mask) the mean is unchanged, so the directional derivative
    // is gD(p) - gD(q); and outside the masks the detached gradient is 0, which pins the rest.
    for (Index b = 0; b < B; ++b) {
      Index yq = -1, xq = -1;
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) {
          bool inside = false;
          for (Index k = 0; k < N; ++k) inside = inside || M(b, k, y, x) != 0;
          if (!inside) {
            CHECK(gD(b, 0, y, x) == 0.0);
            if (yq < 0) yq = y, xq = x;
          }
        }
      REQUIRE(yq >= 0);
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) {
          if (y == yq && x == xq) continue;
          double& dp = D(b, 0, y, x);
          double& dq = D(b, 0, yq, xq);
          const double p0 = dp, q0 = dq, h = 1e-6;
          dp = p0 + h, dq = q0 - h;
          const double lp = loss();
          dp = p0 - h, dq = q0 + h;
          const double lm = loss();
          dp = p0, dq = q0;
          CHECK(gD(b, 0, y, x) - gD(b, 0, yq, xq) == Approx((lp - lm) / (2 * h)).epsilon(1e-6).margin(1e-9));
        }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Every term: float, threads, errors

TEST_CASE("every loss term: float agrees with double", "[losses]") {
  PhotoProblem p(2, 3, 6, 7, 601);
  const auto to_float = [](const Tensor<double, 4>& t) {
    Tensor<float, 4> f(t.shape());
    for (Index i = 0; i < t.numel(); ++i) f.data()[i] = float(t.data()[i]);
    return f;
  };
  const auto I = to_float(p.target), Ih = to_float(p.synth), V = to_float(p.weight), M = to_float(p.valid);
  LossWorkspace<double> wsd;
  LossWorkspace<float> wsf;
  for (const Options& opt : {Options::paper(), Options::reference()}) {
    const double Ld = reconstruction_loss<double>(p.inputs(), wsd, opt);
    const double Lf = reconstruction_loss<float>({I.cview(), Ih.cview(), V.cview(), M.cview()}, wsf, opt);
    CHECK(Lf == Approx(Ld).epsilon(1e-5));
    auto Dd = random_tensor<double, 4>({2, 1, 6, 7}, 602, 2, 6);
    const auto Df = to_float(Dd);
    CHECK(smoothness_loss<float>(Df.cview(), I.cview(), wsf, opt) ==
          Approx(smoothness_loss<double>(Dd.cview(), p.target.cview(), wsd, opt)).epsilon(1e-5));
    Tensor<float, 4> gIf({2, 3, 6, 7}), gDf({2, 1, 6, 7});
    Tensor<double, 4> gId({2, 3, 6, 7}), gDd({2, 1, 6, 7});
    reconstruction_loss_backward<float>({I.cview(), Ih.cview(), V.cview(), M.cview()}, 1.f, {gIf.view(), {}, {}}, wsf, opt);
    reconstruction_loss_backward<double>(p.inputs(), 1.0, {gId.view(), {}, {}}, wsd, opt);
    for (Index i = 0; i < gId.numel(); ++i) CHECK(gIf.data()[i] == Approx(gId.data()[i]).margin(1e-5));
    smoothness_loss_backward<float>(Df.cview(), I.cview(), 1.f, gDf.view(), wsf, opt);
    smoothness_loss_backward<double>(Dd.cview(), p.target.cview(), 1.0, gDd.view(), wsd, opt);
    for (Index i = 0; i < gDd.numel(); ++i) CHECK(gDf.data()[i] == Approx(gDd.data()[i]).margin(1e-5));
  }
  // L_t and L_h instantiate for float too.
  TranslationProblem tp(1, 2, 6, 7, 603);
  const auto Dt = to_float(tp.Dt), Mt = to_float(tp.Mt), Dw = to_float(tp.Dw), Mw = to_float(tp.Mw);
  Tensor<float, 3> t({1, 2, 3}), K({1, 3, 3});
  for (Index i = 0; i < t.numel(); ++i) t.data()[i] = float(tp.t.data()[i]);
  for (Index i = 0; i < K.numel(); ++i) K.data()[i] = float(tp.K.data()[i]);
  TranslationPriorInputs<float> inf{t.cview(), Dt.cview(), Mt.cview(), Dw.cview(), Mw.cview(), K.cview()};
  CHECK(translation_prior_loss<float>(inf, wsf) == Approx(translation_prior_loss<double>(tp.inputs(), wsd)).epsilon(1e-5));
  Tensor<float, 3> gt({1, 2, 3});
  Tensor<float, 4> gDt({1, 1, 6, 7});
  Options opt;
  opt.translation_prior_constant = false;
  translation_prior_loss_backward<float>(inf, 1.f, {gt.view(), gDt.view(), {}}, wsf, opt);
  HeightLossInputs<float> hin{Dt.cview(), Mt.cview(), K.cview(), 0.5f};
  HeightLossInputs<double> hind{tp.Dt.cview(), tp.Mt.cview(), tp.K.cview(), 0.5};
  CHECK(height_loss<float>(hin, wsf) == Approx(height_loss<double>(hind, wsd)).epsilon(1e-5));
  float gph = 0;
  height_loss_backward<float>(hin, 1.f, {gDt.view(), &gph}, wsf);
  Tensor<float, 4> dd({1, 1, 6, 7});
  depth_inconsistency<float>(Dt.cview(), Dw.cview(), {}, dd.view());
  const TensorView<const float, 4> mask0(Mt.data(), {1, 1, 6, 7}, {84, 42, 7, 1});  // instance 0 as a slice
  CHECK(std::isfinite(geometric_consistency_loss<float>(dd.cview(), mask0, wsf)));
}

TEST_CASE("every loss term: 1 and 2 threads give bitwise equal values and gradients", "[losses][parallel]") {
  const int before = max_threads();
  PhotoProblem p(3, 3, 17, 23, 701);
  TranslationProblem tp(3, 3, 17, 23, 702);
  auto D = random_tensor<double, 4>({3, 1, 17, 23}, 703, 2, 6);
  std::vector<double> values[2];
  std::vector<std::vector<double>> grads[2];
  for (int threads : {1, 2}) {
    set_num_threads(threads);
    LossWorkspace<double> ws;
    auto& v = values[threads - 1];
    auto& g = grads[threads - 1];
    for (const Options& base : {Options::paper(), Options::reference()}) {
      Options opt = base;
      opt.translation_prior_constant = false;
      opt.height_detach_mean_depth = base.photometric == PhotometricForm::paper;
      Tensor<double, 4> pe({3, 1, 17, 23}), gI({3, 3, 17, 23}), gIh({3, 3, 17, 23}), gV({3, 1, 17, 23});
      v.push_back(reconstruction_loss<double>(p.inputs(), ws, opt, pe.view()));
      reconstruction_loss_backward<double>(p.inputs(), 1.0, {gI.view(), gIh.view(), gV.view()}, ws, opt);
      Tensor<double, 4> dd({3, 1, 17, 23}), ga({3, 1, 17, 23}), gb({3, 1, 17, 23}), gdd({3, 1, 17, 23});
      depth_inconsistency<double>(tp.Dt.cview(), tp.Dw.cview(), p.valid.cview(), dd.view());
      v.push_back(geometric_consistency_loss<double>(dd.cview(), p.valid.cview(), ws));
      geometric_consistency_loss_backward<double>(dd.cview(), p.valid.cview(), 1.0, gdd.view(), ws);
      depth_inconsistency_backward<double>(tp.Dt.cview(), tp.Dw.cview(), p.valid.cview(), gdd.cview(), ga.view(), gb.view());
      Tensor<double, 4> gD({3, 1, 17, 23});
      v.push_back(smoothness_loss<double>(D.cview(), p.target.cview(), ws, opt));
      smoothness_loss_backward<double>(D.cview(), p.target.cview(), 1.0, gD.view(), ws, opt);
      Tensor<double, 3> gt({3, 3, 3});
      Tensor<double, 4> gDt({3, 1, 17, 23}), gDw({3, 1, 17, 23});
      v.push_back(translation_prior_loss<double>(tp.inputs(), ws, opt));
      translation_prior_loss_backward<double>(tp.inputs(), 1.0, {gt.view(), gDt.view(), gDw.view()}, ws, opt);
      Tensor<double, 4> gH({3, 1, 17, 23});
      double gph = 0;
      const HeightLossInputs<double> hin{D.cview(), tp.Mt.cview(), tp.K.cview(), 0.7};
      v.push_back(height_loss<double>(hin, ws, opt));
      height_loss_backward<double>(hin, 1.0, {gH.view(), &gph}, ws, opt);
      v.push_back(gph);
      for (auto* t : {&pe, &gI, &gIh, &gV, &dd, &ga, &gb, &gdd, &gD, &gDt, &gDw, &gH}) g.push_back(t->storage());
      g.push_back(gt.storage());
    }
  }
  set_num_threads(before);
  CHECK(values[0] == values[1]);
  REQUIRE(grads[0].size() == grads[1].size());
  for (std::size_t k = 0; k < grads[0].size(); ++k) CHECK(grads[0][k] == grads[1][k]);
}

TEST_CASE("loss terms: strided inputs give bitwise the same results", "[losses][tensor]") {
  PhotoProblem p(2, 3, 5, 6, 801);
  LossWorkspace<double> ws;
  const Options opt = Options::reference();
  Tensor<double, 4> gI({2, 3, 5, 6});
  const double L = reconstruction_loss<double>(p.inputs(), ws, opt);
  reconstruction_loss_backward<double>(p.inputs(), 1.0, {{}, gI.view(), {}}, ws, opt);
  // The synthesized image as channels 1..3 of a 5-channel buffer with padded rows (row stride 8).
  std::vector<double> big(2 * 5 * 5 * 8, std::numeric_limits<double>::quiet_NaN());
  TensorView<double, 4> sub(big.data() + 40, {2, 3, 5, 6}, {200, 40, 8, 1});
  for (Index b = 0; b < 2; ++b)
    for (Index c = 0; c < 3; ++c)
      for (Index y = 0; y < 5; ++y)
        for (Index x = 0; x < 6; ++x) sub(b, c, y, x) = p.synth(b, c, y, x);
  auto in = p.inputs();
  in.synthesized = sub;
  Tensor<double, 4> gI2({2, 3, 5, 6});
  CHECK(reconstruction_loss<double>(in, ws, opt) == L);
  reconstruction_loss_backward<double>(in, 1.0, {{}, gI2.view(), {}}, ws, opt);
  CHECK(gI2.storage() == gI.storage());
}

TEST_CASE("loss terms: bad input is rejected with the argument, the expected and the given value", "[losses][errors]") {
  LossWorkspace<float> ws;
  Tensor<float, 4> I({2, 3, 4, 5}), Ih({2, 3, 4, 5}), V({2, 1, 4, 5}), M({2, 1, 4, 5});
  Tensor<float, 4> bad({2, 3, 4, 4}), one_row({2, 3, 1, 5});
  // L_r
  CHECK_THROWS_WITH(reconstruction_loss<float>({I.cview(), bad.cview(), V.cview(), M.cview()}, ws),
                    Contains("reconstruction_loss: argument 'synthesized' has shape (2, 3, 4, 4), expected (2, 3, 4, 5)"));
  CHECK_THROWS_WITH(reconstruction_loss<float>({I.cview(), Ih.cview(), I.cview(), M.cview()}, ws),
                    Contains("argument 'weight' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(reconstruction_loss<float>({I.cview(), Ih.cview(), V.cview(), {}}, ws),
                    Contains("argument 'valid' is required"));
  CHECK_THROWS_WITH(reconstruction_loss<float>({one_row.cview(), one_row.cview(), V.cview(), M.cview()}, ws),
                    Contains("argument 'target' must be at least 2 x 2 pixels"));
  Options opt;
  opt.ssim_gamma = 1.5;
  CHECK_THROWS_WITH(reconstruction_loss<float>({I.cview(), Ih.cview(), V.cview(), M.cview()}, ws, opt),
                    Contains("argument 'opt.ssim_gamma' must be in [0, 1], got 1.5"));
  CHECK_THROWS_WITH(reconstruction_loss<float>({I.cview(), Ih.cview(), V.cview(), M.cview()}, ws, {}, I.view()),
                    Contains("argument 'photometric_map' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(reconstruction_loss_backward<float>({I.cview(), Ih.cview(), V.cview(), M.cview()}, 1.f,
                                                        {{}, {}, bad.view()}, ws),
                    Contains("reconstruction_loss_backward: argument 'grad_in.weight' has shape (2, 3, 4, 4), "
                             "expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(photometric_error<float>(I.cview(), Ih.cview(), I.view(), ws),
                    Contains("photometric_error: argument 'out' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(photometric_error_backward<float>(I.cview(), Ih.cview(), {}, {}, {}, ws),
                    Contains("photometric_error_backward: argument 'grad_out' is required"));
  // D^diff and L_g
  CHECK_THROWS_WITH(depth_inconsistency<float>(I.cview(), V.cview(), {}, V.view()),
                    Contains("depth_inconsistency: argument 'depth_a' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(depth_inconsistency<float>(V.cview(), V.cview(), bad.cview(), V.view()),
                    Contains("argument 'mask' has shape (2, 3, 4, 4), expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(depth_inconsistency_backward<float>(V.cview(), V.cview(), {}, {}, V.view(), {}),
                    Contains("depth_inconsistency_backward: argument 'grad_out' is required"));
  CHECK_THROWS_WITH(geometric_consistency_loss<float>(V.cview(), I.cview(), ws),
                    Contains("geometric_consistency_loss: argument 'mask' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(geometric_consistency_loss_backward<float>(V.cview(), M.cview(), 1.f, I.view(), ws),
                    Contains("argument 'grad_ddiff' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  // L_s
  CHECK_THROWS_WITH(smoothness_loss<float>(I.cview(), I.cview(), ws),
                    Contains("smoothness_loss: argument 'depth' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  Tensor<float, 4> empty({2, 0, 4, 5});
  CHECK_THROWS_WITH(smoothness_loss<float>(V.cview(), empty.cview(), ws),
                    Contains("argument 'image' must be non-empty (B, C, H, W >= 1), got shape (2, 0, 4, 5)"));
  CHECK_THROWS_WITH(smoothness_loss_backward<float>(V.cview(), I.cview(), 1.f, I.view(), ws),
                    Contains("smoothness_loss_backward: argument 'grad_depth' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  // L_t
  Tensor<float, 4> masks({2, 2, 4, 5});
  Tensor<float, 3> t({2, 2, 3}), K({2, 3, 3}), t_bad({2, 3, 3});
  for (Index b = 0; b < 2; ++b) K(b, 0, 0) = K(b, 1, 1) = 10.f, K(b, 2, 2) = 1.f;
  TranslationPriorInputs<float> tin{t.cview(), V.cview(), masks.cview(), V.cview(), masks.cview(), K.cview()};
  CHECK_NOTHROW(translation_prior_loss<float>(tin, ws));
  auto tb = tin;
  tb.translation = t_bad.cview();
  CHECK_THROWS_WITH(translation_prior_loss<float>(tb, ws),
                    Contains("translation_prior_loss: argument 'translation' has shape (2, 3, 3), expected (2, 2, 3)"));
  tb = tin;
  tb.warped_masks = M.cview();
  CHECK_THROWS_WITH(translation_prior_loss<float>(tb, ws),
                    Contains("argument 'warped_masks' has shape (2, 1, 4, 5), expected (2, 2, 4, 5)"));
  tb = tin;
  tb.warped_depth = {};
  CHECK_THROWS_WITH(translation_prior_loss<float>(tb, ws), Contains("argument 'warped_depth' is required"));
  t(1, 0, 2) = std::numeric_limits<float>::infinity();
  CHECK_THROWS_WITH(translation_prior_loss<float>(tin, ws),
                    Contains("argument 'translation' must be finite, got translation[1][0][2] = inf"));
  t(1, 0, 2) = 0.f;
  K(1, 1, 1) = -3.f;
  CHECK_THROWS_WITH(translation_prior_loss<float>(tin, ws), Contains("'K[1]'") && Contains("fy") && Contains("got -3"));
  K(1, 1, 1) = 10.f;
  CHECK_THROWS_WITH(translation_prior_loss_backward<float>(tin, 1.f, {t_bad.view(), {}, {}}, ws),
                    Contains("translation_prior_loss_backward: argument 'grad_in.translation' has shape (2, 3, 3), "
                             "expected (2, 2, 3)"));
  Tensor<float, 2> valid_bad({2, 3});
  CHECK_THROWS_WITH(translation_prior_loss<float>(tin, ws, {}, {{}, valid_bad.view()}),
                    Contains("argument 'valid' has shape (2, 3), expected (2, 2)"));
  // L_h
  HeightLossInputs<float> hin{V.cview(), masks.cview(), K.cview(), 0.02f};
  CHECK_NOTHROW(height_loss<float>(hin, ws));
  auto hb = hin;
  hb.depth = I.cview();
  CHECK_THROWS_WITH(height_loss<float>(hb, ws),
                    Contains("height_loss: argument 'depth' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
  hb = hin;
  hb.height_prior = std::numeric_limits<float>::quiet_NaN();
  CHECK_THROWS_WITH(height_loss<float>(hb, ws), Contains("argument 'height_prior' must be finite, got nan"));
  hb = hin;
  Tensor<float, 3> K1({1, 3, 3});
  hb.K = K1.cview();
  CHECK_THROWS_WITH(height_loss<float>(hb, ws), Contains("argument 'K' has shape (1, 3, 3), expected (2, 3, 3)"));
  Tensor<float, 4> no_pixels({2, 2, 0, 5});
  hb = hin;
  hb.masks = no_pixels.cview();
  CHECK_THROWS_WITH(height_loss<float>(hb, ws), Contains("argument 'masks' must be non-empty (B, H, W >= 1; N may be 0)"));
  CHECK_THROWS_WITH(height_loss_backward<float>(hin, 1.f, {I.view(), nullptr}, ws),
                    Contains("height_loss_backward: argument 'grad_in.depth' has shape (2, 3, 4, 5), expected (2, 1, 4, 5)"));
}
