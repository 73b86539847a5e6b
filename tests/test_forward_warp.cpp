// Forward warping, paper eq. 3-4 (insta_dm/forward_warp.hpp): known answers, z-buffer,
// rounding conventions, finite differences of the backward, thread determinism, errors.
#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include <insta_dm/forward_warp.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::Rng;
using Catch::Matchers::Contains;

namespace {

template <class T>
struct Scene {
  Index B, C, H, W, N;
  Tensor<T, 4> image, depth, masks;
  Tensor<T, 2> pose;
  Tensor<T, 3> K;
  Scene(Index B_, Index C_, Index H_, Index W_, Index N_, double fx)
      : B(B_), C(C_), H(H_), W(W_), N(N_), image({B_, C_, H_, W_}), depth({B_, 1, H_, W_}, T(4)),
        masks({B_, N_ > 0 ? N_ : 1, H_, W_}), pose({B_, 6}), K({B_, 3, 3}) {
    for (Index b = 0; b < B; ++b) {
      const Matrix3<double> Kb = intrinsics_matrix(fx, fx, 0.5 * (W - 1), 0.5 * (H - 1));
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) K(b, i, j) = T(Kb(i, j));
    }
    for (Index i = 0; i < image.numel(); ++i) image.data()[i] = T(std::sin(0.37 * double(i)) * 0.5 + 0.5);
  }
  ForwardWarpInputs<T> inputs() const {
    return {image.cview(), depth.cview(), pose.cview(), K.cview(), N > 0 ? masks.cview() : TensorView<const T, 4>()};
  }
};

template <class T>
struct Result {
  Tensor<T, 4> warped, depth, valid, masks;
  Tensor<std::int32_t, 4> index;
  Result(Index B, Index C, Index H, Index W, Index N)
      : warped({B, C, H, W}), depth({B, 1, H, W}), valid({B, 1, H, W}), masks({B, N > 0 ? N : 1, H, W}),
        index({B, 1, H, W}) {}
  ForwardWarpOutputs<T> views(bool with_masks) {
    return {warped.view(), depth.view(), valid.view(), with_masks ? masks.view() : TensorView<T, 4>(), index.view()};
  }
};

template <class T>
Result<T> run(const Scene<T>& s, const Options& opt) {
  Result<T> r(s.B, s.C, s.H, s.W, s.N);
  ForwardWarpWorkspace<T> ws;
  forward_warp(s.inputs(), r.views(s.N > 0), ws, opt);
  return r;
}

Options with(int alpha, ForwardImageMode mode = ForwardImageMode::splat) {
  Options o;
  o.upsample = alpha;
  o.forward_image = mode;
  return o;
}

}  // namespace

TEST_CASE("identity pose with alpha = 1 returns the image, depth and masks", "[forward_warp][convention]") {
  for (auto mode : {ForwardImageMode::splat, ForwardImageMode::inverse_resample}) {
    Scene<double> s(2, 3, 5, 7, 2, 6.0);
    Rng rng(51);
    for (auto& v : s.depth.storage()) v = rng.uniform(1, 9);
    for (auto& v : s.masks.storage()) v = rng.uniform(0, 1) < 0.5 ? 1.0 : 0.0;
    const auto r = run(s, with(1, mode));
    CHECK(r.warped.storage() == s.image.storage());
    CHECK(r.depth.storage() == s.depth.storage());
    CHECK(r.masks.storage() == s.masks.storage());
    for (double v : r.valid.storage()) CHECK(v == 1.0);
    for (Index b = 0; b < 2; ++b)
      for (Index y = 0; y < 5; ++y)
        for (Index x = 0; x < 7; ++x) CHECK(r.index(b, 0, y, x) == y * 7 + x);
  }
}

TEST_CASE("identity with alpha = 2: exact intrinsics keep every sub-pixel home, alpha*c shifts half of them",
          "[forward_warp][convention]") {
  Scene<double> s(1, 1, 4, 6, 0, 5.0);
  const auto exact = run(s, with(2));
  CHECK(exact.warped.storage() == s.image.storage());
  for (double v : exact.valid.storage()) CHECK(v == 1.0);
  // The four sub-pixels of a pixel tie in depth; the lowest index (top-left) wins.
  CHECK(exact.index(0, 0, 2, 3) == (2 * 2) * 12 + 2 * 3);
  Options ref = with(2);
  ref.intrinsics = IntrinsicsConvention::reference;
  const auto shifted = run(s, ref);
  // With c' = 2c the sub-pixel grid is offset by half an upsampled pixel: sub-pixel (xu, yu) lands
  // on (xu / 2, yu / 2), so the odd sub-pixels of pixel x - 1 reach x (rounding 1/2 up) and win the
  // depth tie with their lower index: pixel (x, y) >= (1, 1) shows the bottom-right sub-pixel of
  // (x - 1, y - 1), i.e. the warp shifts by half a pixel.
  for (Index y = 1; y < 4; ++y) {
    for (Index x = 1; x < 6; ++x) CHECK(shifted.index(0, 0, y, x) == (2 * y - 1) * 12 + 2 * x - 1);
    CHECK(shifted.index(0, 0, y, 0) == (2 * y - 1) * 12);
  }
}

TEST_CASE("two points landing on one pixel: the nearer wins; out-of-view and behind are dropped",
          "[forward_warp][zbuffer]") {
  // One row, fx = 1, tx = 2: u_t = x + 2 / Z. Source x = 0 at Z = 1 and x = 1 at Z = 2 both land on 2.
  Scene<double> s(1, 1, 1, 5, 0, 1.0);
  s.K(0, 0, 2) = 0.0;
  s.K(0, 1, 2) = 0.0;
  s.pose(0, 0) = 2.0;
  s.depth(0, 0, 0, 0) = 1.0;
  s.depth(0, 0, 0, 1) = 2.0;
  s.depth(0, 0, 0, 2) = 1.0;   // lands on 4
  s.depth(0, 0, 0, 3) = 1.0;   // lands on 5: out of view, dropped
  s.depth(0, 0, 0, 4) = -1.0;  // behind the camera (Z = -1): dropped, although it projects to 6 - 4 ...
  const auto r = run(s, with(1));
  CHECK(r.index(0, 0, 0, 2) == 0);  // the nearer one
  CHECK(r.depth(0, 0, 0, 2) == 1.0);
  CHECK(r.warped(0, 0, 0, 2) == s.image(0, 0, 0, 0));
  CHECK(r.index(0, 0, 0, 4) == 2);
  for (Index x : {0, 1, 3}) {
    CHECK(r.index(0, 0, 0, x) == -1);  // holes
    CHECK(r.valid(0, 0, 0, x) == 0.0);
    CHECK(r.depth(0, 0, 0, x) == 0.0);
    CHECK(r.warped(0, 0, 0, x) == 0.0);
  }
  // A point behind the camera that would project into view is dropped too.
  s.pose(0, 0) = 0.0;
  s.depth(0, 0, 0, 4) = -1.0;
  const auto r2 = run(s, with(1));
  CHECK(r2.index(0, 0, 0, 4) == -1);
}

TEST_CASE("nearest rounding vs the reference's truncation differ only as documented", "[forward_warp][convention]") {
  // One row, fx = 1, u_t = x + tx / Z with Z = 1.
  Scene<double> s(1, 1, 1, 4, 0, 1.0);
  s.K(0, 0, 2) = 0.0;
  s.K(0, 1, 2) = 0.0;
  Options trunc = with(1);
  trunc.splat_rounding = SplatRounding::truncate;
  for (double tx : {-0.7, -0.3, 0.4, 0.6}) {
    s.depth.storage().assign(4, 1.0);
    s.pose(0, 0) = tx;
    const auto n = run(s, with(1));
    const auto t = run(s, trunc);
    // Equal depths: each target shows the lowest source x that lands on it, or a hole.
    std::int32_t expect_n[4] = {-1, -1, -1, -1}, expect_t[4] = {-1, -1, -1, -1};
    for (Index x = 3; x >= 0; --x) {
      const double u = x + tx;
      const Index xn = Index(std::floor(u + 0.5)), xt = Index(u);  // nearest; toward zero
      if (xn >= 0 && xn < 4) expect_n[xn] = std::int32_t(x);
      if (u > -1 && xt < 4) expect_t[xt] = std::int32_t(x);
    }
    for (Index x = 0; x < 4; ++x) {
      CHECK(n.index(0, 0, 0, x) == expect_n[x]);
      CHECK(t.index(0, 0, 0, x) == expect_t[x]);
    }
  }
  // x = 0 at u = -0.7: truncation keeps it in column 0, nearest drops it.
  s.pose(0, 0) = -0.7;
  CHECK(run(s, trunc).index(0, 0, 0, 0) == 0);
  CHECK(run(s, with(1)).index(0, 0, 0, 0) == 1);  // u = 0.3 from x = 1
}

TEST_CASE("upsampling fills holes: alpha = 2 leaves fewer holes than alpha = 1 under forward motion",
          "[forward_warp][holes]") {
  Scene<double> s(1, 1, 32, 48, 0, 40.0);
  for (Index y = 0; y < 32; ++y)
    for (Index x = 0; x < 48; ++x) s.depth(0, 0, y, x) = 3.0 + 0.05 * y;  // a slanted surface
  s.pose(0, 2) = -0.6;  // moving towards it: the image expands
  double holes[4];
  for (int alpha = 1; alpha <= 3; ++alpha) {
    const auto r = run(s, with(alpha));
    // count holes inside the region every source point projects into (its bounding box)
    Index n = 0, h = 0;
    for (Index y = 4; y < 28; ++y)
      for (Index x = 6; x < 42; ++x, ++n) h += r.valid(0, 0, y, x) == 0.0;
    holes[alpha] = double(h) / double(n);
  }
  CHECK(holes[1] > 0.1);
  CHECK(holes[2] < 0.25 * holes[1]);
  CHECK(holes[3] <= holes[2]);
}

namespace {

struct FwLoss {
  Scene<double>& s;
  Options opt;
  Tensor<double, 4> gw, gd;
  Result<double> base;
  FwLoss(Scene<double>& s_, Options o, std::uint64_t seed)
      : s(s_), opt(o), gw({s_.B, s_.C, s_.H, s_.W}), gd({s_.B, 1, s_.H, s_.W}), base(run(s_, o)) {
    Rng rng(seed);
    for (auto& v : gw.storage()) v = rng.uniform(-1, 1);
    for (auto& v : gd.storage()) v = rng.uniform(-1, 1);
  }
  double operator()(bool check_winners) const {
    const auto r = run(s, opt);
    if (check_winners) REQUIRE(r.index.storage() == base.index.storage());
    double L = 0;
    for (Index i = 0; i < gw.numel(); ++i) L += gw.data()[i] * r.warped.data()[i];
    for (Index i = 0; i < gd.numel(); ++i) L += gd.data()[i] * r.depth.data()[i];
    return L;
  }
  double fd(double& x, double h) const {
    const double x0 = x;
    x = x0 + h;
    const double lp = (*this)(true);
    x = x0 - h;
    const double lm = (*this)(true);
    x = x0;
    return (lp - lm) / (2 * h);
  }
};

void check_backward(ForwardImageMode mode, int alpha, bool detach) {
  Scene<double> s(2, 2, 6, 8, 0, 7.0);
  Rng rng(52 + alpha);
  for (auto& v : s.depth.storage()) v = rng.uniform(3, 5);
  for (Index b = 0; b < 2; ++b) {
    for (int k = 0; k < 3; ++k) s.pose(b, k) = rng.uniform(-0.2, 0.2);
    for (int k = 3; k < 6; ++k) s.pose(b, k) = rng.uniform(-0.04, 0.04);
  }
  Options opt = with(alpha, mode);
  opt.detach_forward_warp = detach;
  FwLoss loss(s, opt, 53);
  Tensor<double, 4> g_image({2, 2, 6, 8}, 7.0), g_depth({2, 1, 6, 8}, 7.0);
  Tensor<double, 2> g_pose({2, 6}, 7.0);
  ForwardWarpWorkspace<double> ws;
  auto r = run(s, opt);
  forward_warp_backward<double>(s.inputs(), r.views(false), {loss.gw.cview(), loss.gd.cview()},
                                {g_image.view(), g_depth.view(), g_pose.view()}, ws, opt);
  const double h = 1e-7;
  for (Index i = 0; i < g_image.numel(); ++i)
    CHECK(g_image.data()[i] == Approx(loss.fd(s.image.data()[i], 1e-3)).margin(1e-9));
  for (Index i = 0; i < g_depth.numel(); ++i)
    if (detach)
      CHECK(g_depth.data()[i] == 0.0);
    else
      CHECK(g_depth.data()[i] == Approx(loss.fd(s.depth.data()[i], h)).epsilon(1e-5).margin(1e-6));
  for (Index b = 0; b < 2; ++b)
    for (int k = 0; k < 6; ++k)
      if (detach)
        CHECK(g_pose(b, k) == 0.0);
      else
        CHECK(g_pose(b, k) == Approx(loss.fd(s.pose(b, k), h)).epsilon(1e-5).margin(1e-6));
}

}  // namespace

TEST_CASE("forward_warp_backward (splat) matches finite differences with winners fixed", "[forward_warp][derivative]") {
  check_backward(ForwardImageMode::splat, 1, false);
  check_backward(ForwardImageMode::splat, 2, false);
}

TEST_CASE("forward_warp_backward (inverse_resample) matches finite differences", "[forward_warp][derivative]") {
  check_backward(ForwardImageMode::inverse_resample, 1, false);
  check_backward(ForwardImageMode::inverse_resample, 3, false);
}

TEST_CASE("detached forward warp passes image gradients only", "[forward_warp][derivative]") {
  check_backward(ForwardImageMode::splat, 2, true);
  check_backward(ForwardImageMode::inverse_resample, 2, true);
}

TEST_CASE("forward warp is bitwise deterministic for 1 and 2 threads", "[forward_warp][parallel]") {
  const int before = max_threads();
  Scene<double> s(2, 3, 20, 30, 2, 25.0);
  Rng rng(54);
  for (auto& v : s.depth.storage()) v = std::round(rng.uniform(2, 6));  // many exact depth ties
  for (auto& v : s.masks.storage()) v = rng.uniform(0, 1) < 0.3 ? 1.0 : 0.0;
  s.pose(0, 2) = -0.5;
  s.pose(1, 0) = 0.3;
  s.pose(1, 4) = 0.02;
  std::vector<std::vector<double>> out[2];
  std::vector<std::int32_t> idx[2];
  for (auto mode : {ForwardImageMode::splat, ForwardImageMode::inverse_resample}) {
    for (int threads : {1, 2}) {
      set_num_threads(threads);
      const Options opt = with(2, mode);
      auto r = run(s, opt);
      Tensor<double, 4> gw({2, 3, 20, 30}, 0.5), gd({2, 1, 20, 30}, 0.25), g_image({2, 3, 20, 30}),
          g_depth({2, 1, 20, 30});
      Tensor<double, 2> g_pose({2, 6});
      ForwardWarpWorkspace<double> ws;
      forward_warp_backward<double>(s.inputs(), r.views(true), {gw.cview(), gd.cview()},
                                    {g_image.view(), g_depth.view(), g_pose.view()}, ws, opt);
      out[threads - 1] = {r.warped.storage(), r.depth.storage(), r.valid.storage(), r.masks.storage(),
                          g_image.storage(),  g_depth.storage(), g_pose.storage()};
      idx[threads - 1] = r.index.storage();
    }
    for (std::size_t k = 0; k < out[0].size(); ++k) CHECK(out[0][k] == out[1][k]);
    CHECK(idx[0] == idx[1]);
    // run to run
    set_num_threads(2);
    CHECK(run(s, with(2, mode)).index.storage() == idx[1]);
  }
  set_num_threads(before);
}

TEST_CASE("forward warp runs in float", "[forward_warp]") {
  Scene<float> s(1, 3, 8, 10, 1, 9.0);
  s.pose(0, 0) = 0.1f;
  const auto r = run(s, with(2));
  Index valid = 0;
  for (float v : r.valid.storage()) valid += v == 1.0f;
  CHECK(valid > 60);
}

TEST_CASE("forward warp rejects bad input with clear messages", "[forward_warp][errors]") {
  Scene<float> s(2, 3, 4, 5, 1, 4.0);
  Result<float> r(2, 3, 4, 5, 1);
  ForwardWarpWorkspace<float> ws;
  Options opt;
  opt.upsample = 0;
  CHECK_THROWS_WITH(forward_warp(s.inputs(), r.views(true), ws, opt), Contains("'upsample' (alpha) must be in [1, 8], got 0"));
  auto in = s.inputs();
  Tensor<float, 4> d({2, 1, 4, 6});
  in.depth = d.cview();
  CHECK_THROWS_WITH(forward_warp(in, r.views(true), ws), Contains("forward_warp: argument 'depth' has shape (2, 1, 4, 6), expected (2, 1, 4, 5)"));
  CHECK_THROWS_WITH(forward_warp(s.inputs(), r.views(false), ws), Contains("'masks (output)' is required"));
  auto outs = r.views(true);
  outs.source_index = {};
  CHECK_THROWS_WITH(forward_warp(s.inputs(), outs, ws), Contains("'source_index' is required"));
  s.K(1, 1, 1) = -1.f;
  CHECK_THROWS_WITH(forward_warp(s.inputs(), r.views(true), ws), Contains("'K[1]'") && Contains("fy"));
}
