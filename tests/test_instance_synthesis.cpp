// Instance-wise reconstruction, paper eq. 10-18 (insta_dm/instance_synthesis.hpp), and the mask
// helpers of insta_dm/masks.hpp: known answers, finite differences, determinism, errors.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <insta_dm/depth_inconsistency.hpp>
#include <insta_dm/instance_synthesis.hpp>
#include <insta_dm/masks.hpp>
#include <insta_dm/warp.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::Rng;
using Catch::Matchers::Contains;

TEST_CASE("background mask is 1 only where no instance of either frame is (eq. 5)", "[masks]") {
  Tensor<float, 4> m1({1, 2, 1, 4}), m2({1, 1, 1, 4}), bg({1, 1, 1, 4});
  m1(0, 0, 0, 0) = 1;
  m1(0, 1, 0, 1) = 1;
  m2(0, 0, 0, 1) = 1;
  m2(0, 0, 0, 2) = 1;
  background_mask<float>(m1.cview(), m2.cview(), bg.view());
  CHECK(bg.storage() == std::vector<float>{0, 0, 0, 1});
  Tensor<float, 4> wrong({2, 1, 1, 4});
  CHECK_THROWS_WITH(background_mask<float>(m1.cview(), wrong.cview(), bg.view()),
                    Contains("'masks_2' has shape (2, 1, 1, 4), expected (1, *, 1, 4)"));
}

TEST_CASE("mask rounding: ceil is round-up, round is torch's half-to-even", "[masks][convention]") {
  Tensor<double, 4> m({1, 1, 1, 5});
  m.storage() = {0.0, 1e-9, 0.5, 0.50001, 1.0};
  Tensor<double, 4> c = m;
  round_masks<double>(c.view(), MaskRounding::ceil);
  CHECK(c.storage() == std::vector<double>{0, 1, 1, 1, 1});
  round_masks<double>(m.view(), MaskRounding::round);
  CHECK(m.storage() == std::vector<double>{0, 0, 0, 1, 1});
  // round_masks is torch's ceil / round of any value (the released code's) ...
  CHECK(round_mask_value(1.5, MaskRounding::ceil) == 2.0);
  // ... while a bilinear sample of a binary mask (stage B), which can land 1 ulp outside [0, 1],
  // is clamped first: still a binary mask.
  const double above = std::nextafter(1.0, 2.0), below = -std::numeric_limits<double>::denorm_min();
  CHECK(round_mask_value(above, MaskRounding::ceil) == 2.0);
  for (MaskRounding r : {MaskRounding::ceil, MaskRounding::round}) {
    CHECK(round_sampled_mask(above, r) == 1.0);
    CHECK(round_sampled_mask(below, r) == 0.0);
    CHECK_FALSE(std::signbit(round_sampled_mask(below, r)));
    CHECK(round_sampled_mask(std::nextafter(1.0f, 2.0f), r) == 1.0f);
    CHECK(round_sampled_mask(0.25, r) == (r == MaskRounding::ceil ? 1.0 : 0.0));
  }
}

TEST_CASE("apply_mask and instance_images multiply; the adjoint sums over instances", "[masks]") {
  Tensor<double, 4> img({1, 2, 2, 2}), masks({1, 2, 2, 2}), bg({1, 1, 2, 2}), out({1, 2, 2, 2});
  for (Index i = 0; i < 8; ++i) img.data()[i] = double(i + 1);
  masks(0, 0, 0, 0) = 1;
  masks(0, 1, 1, 1) = 1;
  bg(0, 0, 0, 1) = 1;
  apply_mask<double>(img.cview(), bg.cview(), out.view());
  CHECK(out.storage() == std::vector<double>{0, 2, 0, 0, 0, 6, 0, 0});
  Tensor<double, 5> inst({1, 2, 2, 2, 2});
  instance_images<double>(img.cview(), masks.cview(), inst.view());
  CHECK(inst(0, 0, 1, 0, 0) == 5.0);
  CHECK(inst(0, 1, 1, 1, 1) == 8.0);
  CHECK(inst(0, 1, 0, 0, 0) == 0.0);
  Tensor<double, 5> g({1, 2, 2, 2, 2}, 1.0);
  Tensor<double, 4> gi({1, 2, 2, 2});
  instance_images_backward<double>(masks.cview(), g.cview(), gi.view());
  CHECK(gi.storage() == std::vector<double>{1, 0, 0, 1, 1, 0, 0, 1});
}

TEST_CASE("depth_inconsistency |a-b|/(a+b) and its derivatives", "[instance_synthesis][derivative]") {
  double da, db;
  CHECK(depth_inconsistency(3.0, 1.0, &da, &db) == Approx(0.5));
  CHECK(da == Approx(2.0 * 1.0 / 16.0));
  CHECK(db == Approx(-2.0 * 3.0 / 16.0));
  const double h = 1e-6;
  for (double a : {0.7, 2.0, 5.0})
    for (double b : {1.1, 3.3}) {
      depth_inconsistency(a, b, &da, &db);
      CHECK(da == Approx((depth_inconsistency(a + h, b) - depth_inconsistency(a - h, b)) / (2 * h)).margin(1e-8));
      CHECK(db == Approx((depth_inconsistency(a, b + h) - depth_inconsistency(a, b - h)) / (2 * h)).margin(1e-8));
    }
  CHECK(depth_inconsistency(0.0, 0.0, &da, &db) == 1.0);  // nothing sampled: full inconsistency
  CHECK(da == 0.0);
}

TEST_CASE("depth_inconsistency J_dd_ab: known values, finite differences, the deprecated pointer form", "[instance_synthesis][derivative]") {
  Eigen::Matrix<double, 1, 2> J;
  CHECK(depth_inconsistency<double>(3.0, 1.0, J) == Approx(0.5));
  CHECK(J(0, 0) == Approx(2.0 * 1.0 / 16.0));
  CHECK(J(0, 1) == Approx(-2.0 * 3.0 / 16.0));
  const double h = 1e-6;
  for (double a : {0.7, 2.0, 5.0})
    for (double b : {1.1, 3.3}) {
      depth_inconsistency<double>(a, b, J);
      CHECK(J(0, 0) == Approx((depth_inconsistency(a + h, b) - depth_inconsistency(a - h, b)) / (2 * h)).margin(1e-8));
      CHECK(J(0, 1) == Approx((depth_inconsistency(a, b + h) - depth_inconsistency(a, b - h)) / (2 * h)).margin(1e-8));
    }
  J.setConstant(7.0);
  CHECK(depth_inconsistency<double>(0.0, 0.0, J) == 1.0);
  CHECK(J(0, 0) == 0.0);
  CHECK(J(0, 1) == 0.0);
  // The deprecated raw-pointer form (a, b, dd_da, dd_db = nullptr) gives the same values, bitwise.
  for (double a : {-1.0, 0.0, 0.7, 2.0, 5.0})
    for (double b : {0.0, 1.1, 3.3}) {
      double da = 9.0, db = 9.0, da_only = 9.0;
      const double v = depth_inconsistency<double>(a, b, J);
      CHECK(depth_inconsistency<double>(a, b, &da, &db) == v);
      CHECK(da == J(0, 0));
      CHECK(db == J(0, 1));
      CHECK(depth_inconsistency<double>(a, b, &da_only) == v);
      CHECK(da_only == J(0, 0));
      CHECK(depth_inconsistency<float>(float(a), float(b), nullptr, nullptr) == depth_inconsistency<float>(float(a), float(b)));
    }
}

TEST_CASE("masked_sample J_value_uv: finite differences, and the partials the backward uses", "[instance_synthesis][derivative]") {
  // A 3x4 mask and image; the value is sum_i w_i M_i I_i of the stencil at (u, v).
  const double mask[12] = {1, 1, 0, 1, 0, 1, 1, 1, 1, 0, 1, 1};
  double image[12];
  for (int i = 0; i < 12; ++i) image[i] = 0.3 * i - 1.0 + 0.05 * i * i;
  const auto value = [&](double u, double v) {
    const auto st = bilinear_stencil(u, v, Index(3), Index(4), Index(4), Index(1), Padding::zeros);
    return detail::masked_sample(st, mask, image);
  };
  const double h = 1e-6;
  for (double u : {0.3, 1.6, 2.45})
    for (double v : {0.2, 1.7}) {
      const auto st = bilinear_stencil(u, v, Index(3), Index(4), Index(4), Index(1), Padding::zeros);
      Eigen::Matrix<double, 1, 2> J;
      const double val = detail::masked_sample<double>(st, mask, image, J);
      CHECK(J(0, 0) == Approx((value(u + h, v) - value(u - h, v)) / (2 * h)).margin(1e-8));
      CHECK(J(0, 1) == Approx((value(u, v + h) - value(u, v - h)) / (2 * h)).margin(1e-8));
      double du = 9, dv = 9;
      CHECK(detail::masked_sample_partials(st, mask, image, du, dv) == val);
      CHECK(du == J(0, 0));
      CHECK(dv == J(0, 1));
    }
  // at (1, 1) with M = 1 and the weight all on one tap: the value is I(1, 1)
  CHECK(value(1.0, 1.0) == image[5]);
}

namespace {

/// Two frames with N instances: random content, one static background motion, object motions.
struct SynthProblem {
  Index B = 2, C = 3, H = 10, W = 14, N = 2;
  Tensor<double, 4> src_image{{2, 3, 10, 14}}, src_depth{{2, 1, 10, 14}}, tgt_depth{{2, 1, 10, 14}},
      background{{2, 1, 10, 14}}, warped_image{{2, 3, 10, 14}}, warped_depth{{2, 1, 10, 14}},
      warped_masks{{2, 2, 10, 14}};
  Tensor<double, 2> ego{{2, 6}};
  Tensor<double, 3> obj{{2, 2, 6}}, K{{2, 3, 3}};
  explicit SynthProblem(std::uint64_t seed) {
    Rng rng(seed);
    for (auto& v : src_image.storage()) v = rng.uniform(0, 1);
    for (auto& v : warped_image.storage()) v = rng.uniform(0, 1);
    for (auto& v : src_depth.storage()) v = rng.uniform(3, 5);
    for (auto& v : tgt_depth.storage()) v = rng.uniform(3, 5);
    for (auto& v : warped_depth.storage()) v = rng.uniform(3, 5);
    for (Index b = 0; b < B; ++b) {
      const Matrix3<double> Kb = intrinsics_matrix(12.0, 12.5, 6.3, 4.6);
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) K(b, i, j) = Kb(i, j);
      for (int j = 0; j < 3; ++j) ego(b, j) = rng.uniform(-0.1, 0.1);
      for (int j = 3; j < 6; ++j) ego(b, j) = rng.uniform(-0.03, 0.03);
      for (Index k = 0; k < N; ++k) {
        for (int j = 0; j < 3; ++j) obj(b, k, j) = rng.uniform(-0.1, 0.1);
        for (int j = 3; j < 6; ++j) obj(b, k, j) = rng.uniform(-0.03, 0.03);
      }
      // instance 0: a block; instance 1: another block (image 1 has only instance 0)
      for (Index y = 2; y < 6; ++y)
        for (Index x = 3; x < 8; ++x) warped_masks(b, 0, y, x) = 1;
      if (b == 0)
        for (Index y = 5; y < 9; ++y)
          for (Index x = 8; x < 12; ++x) warped_masks(b, 1, y, x) = 1;
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) background(b, 0, y, x) = (x >= 3 && x < 8 && y >= 1 && y < 6) ? 0 : 1;
    }
  }
  InstanceReconstructionInputs<double> inputs() const {
    return {src_image.cview(),    src_depth.cview(),    tgt_depth.cview(),    background.cview(), ego.cview(),
            warped_image.cview(), warped_depth.cview(), warped_masks.cview(), obj.cview(),        K.cview()};
  }
};

struct SynthOut {
  Tensor<double, 4> rec{{2, 3, 10, 14}}, valid{{2, 1, 10, 14}}, incons{{2, 1, 10, 14}}, weight{{2, 1, 10, 14}},
      prop{{2, 2, 10, 14}};
  InstanceReconstructionOutputs<double> views() {
    return {rec.view(), valid.view(), incons.view(), weight.view(), prop.view()};
  }
};

}  // namespace

TEST_CASE("without instances the reconstruction is the masked inverse warp (eq. 10)", "[instance_synthesis]") {
  // M^ = the background mask times the inverse warp's in-view mask (BackgroundValidity::in_view), or
  // the background mask alone (BackgroundValidity::mask, eq. 14 as printed).
  SynthProblem p(61);
  for (auto& v : p.warped_masks.storage()) v = 0;
  Tensor<double, 4> warped({2, 3, 10, 14}), in_view({2, 1, 10, 14}), zsc({2, 1, 10, 14}), sampled({2, 1, 10, 14});
  inverse_warp<double>({p.src_image.cview(), p.tgt_depth.cview(), p.ego.cview(), p.K.cview(), p.src_depth.cview()},
                       {warped.view(), in_view.view(), zsc.view(), sampled.view()});
  Index out_of_view = 0;
  for (double v : in_view.storage()) out_of_view += v == 0.0;
  REQUIRE(out_of_view > 0);  // the problem's ego-motion moves some samples out of view
  for (BackgroundValidity validity : {BackgroundValidity::in_view, BackgroundValidity::mask}) {
    INFO("background_validity " << (validity == BackgroundValidity::in_view ? "in_view" : "mask"));
    Options opt;
    opt.background_validity = validity;
    SynthOut o;
    instance_reconstruction(p.inputs(), o.views(), opt);
    for (Index b = 0; b < 2; ++b)
      for (Index y = 0; y < 10; ++y)
        for (Index x = 0; x < 14; ++x) {
          const double m = p.background(b, 0, y, x);
          const double mv = validity == BackgroundValidity::in_view ? m * in_view(b, 0, y, x) : m;
          for (Index c = 0; c < 3; ++c) CHECK(o.rec(b, c, y, x) == Approx(m * warped(b, c, y, x)).margin(1e-14));
          CHECK(o.valid(b, 0, y, x) == mv);
          const double dd = m * depth_inconsistency(sampled(b, 0, y, x), zsc(b, 0, y, x));
          CHECK(o.incons(b, 0, y, x) == Approx(dd).margin(1e-14));
          CHECK(o.weight(b, 0, y, x) == Approx((1 - dd) * mv).margin(1e-14));
        }
  }
}

TEST_CASE("static scene, identity motions: background + instances rebuild the frame (eq. 12, 14)",
          "[instance_synthesis][convention]") {
  SynthProblem p(62);
  for (auto& v : p.ego.storage()) v = 0;
  for (auto& v : p.obj.storage()) v = 0;
  p.tgt_depth = p.src_depth;
  p.warped_depth = p.src_depth;   // the forward warp of a static frame with identity motion
  p.warped_image = p.src_image;
  // background exactly the complement of the instances
  for (Index b = 0; b < 2; ++b)
    for (Index y = 0; y < 10; ++y)
      for (Index x = 0; x < 14; ++x) {
        double any = 0;
        for (Index k = 0; k < 2; ++k) any = std::max(any, p.warped_masks(b, k, y, x));
        p.background(b, 0, y, x) = 1 - any;
      }
  SynthOut o;
  instance_reconstruction(p.inputs(), o.views());
  CHECK(o.rec.storage() == p.src_image.storage());
  for (double v : o.valid.storage()) CHECK(v == 1.0);
  for (double v : o.incons.storage()) CHECK(v == 0.0);
  CHECK(o.prop.storage() == p.warped_masks.storage());
}

namespace {

struct SynthLoss {
  SynthProblem& p;
  Options opt;
  Tensor<double, 4> g_rec{{2, 3, 10, 14}}, g_incons{{2, 1, 10, 14}}, g_weight{{2, 1, 10, 14}};
  std::vector<double> base_masks;
  SynthLoss(SynthProblem& p_, Options o) : p(p_), opt(o) {
    Rng rng(63);
    for (auto& v : g_rec.storage()) v = rng.uniform(-1, 1);
    for (auto& v : g_incons.storage()) v = rng.uniform(-1, 1);
    for (auto& v : g_weight.storage()) v = rng.uniform(-1, 1);
    SynthOut o2;
    instance_reconstruction(p.inputs(), o2.views(), opt);
    base_masks = o2.prop.storage();
  }
  double operator()() const {
    SynthOut o;
    instance_reconstruction(p.inputs(), o.views(), opt);
    REQUIRE(o.prop.storage() == base_masks);  // rounded masks fixed under the perturbation
    double L = 0;
    for (Index i = 0; i < g_rec.numel(); ++i) L += g_rec.data()[i] * o.rec.data()[i];
    for (Index i = 0; i < g_incons.numel(); ++i)
      L += g_incons.data()[i] * o.incons.data()[i] + g_weight.data()[i] * o.weight.data()[i];
    return L;
  }
  double fd(double& x, double h) const {
    const double x0 = x;
    x = x0 + h;
    const double lp = (*this)();
    x = x0 - h;
    const double lm = (*this)();
    x = x0;
    return (lp - lm) / (2 * h);
  }
};

void check_synthesis_backward(const Options& opt) {
  SynthProblem p(64);
  SynthLoss loss(p, opt);
  Tensor<double, 4> g_si({2, 3, 10, 14}, 9.0), g_sd({2, 1, 10, 14}, 9.0), g_td({2, 1, 10, 14}, 9.0),
      g_wi({2, 3, 10, 14}, 9.0), g_wd({2, 1, 10, 14}, 9.0);
  Tensor<double, 2> g_ego({2, 6}, 9.0);
  Tensor<double, 3> g_obj({2, 2, 6}, 9.0);
  InstanceReconstructionWorkspace ws;
  instance_reconstruction_backward<double>(
      p.inputs(), {loss.g_rec.cview(), loss.g_incons.cview(), loss.g_weight.cview()},
      {g_si.view(), g_sd.view(), g_td.view(), g_ego.view(), g_wi.view(), g_wd.view(), g_obj.view()}, ws, opt);
  const double h = 1e-6;
  for (Index i = 0; i < g_td.numel(); ++i) CHECK(g_td.data()[i] == Approx(loss.fd(p.tgt_depth.data()[i], h)).epsilon(1e-6).margin(1e-7));
  for (Index i = 0; i < g_sd.numel(); ++i) CHECK(g_sd.data()[i] == Approx(loss.fd(p.src_depth.data()[i], h)).epsilon(1e-6).margin(1e-7));
  for (Index i = 0; i < g_wd.numel(); ++i) CHECK(g_wd.data()[i] == Approx(loss.fd(p.warped_depth.data()[i], h)).epsilon(1e-6).margin(1e-7));
  for (Index i = 0; i < g_si.numel(); i += 2) CHECK(g_si.data()[i] == Approx(loss.fd(p.src_image.data()[i], 1e-3)).margin(1e-9));
  for (Index i = 0; i < g_wi.numel(); i += 2) CHECK(g_wi.data()[i] == Approx(loss.fd(p.warped_image.data()[i], 1e-3)).margin(1e-9));
  for (Index b = 0; b < 2; ++b) {
    for (int j = 0; j < 6; ++j) CHECK(g_ego(b, j) == Approx(loss.fd(p.ego(b, j), h)).epsilon(1e-6).margin(1e-7));
    for (Index k = 0; k < 2; ++k)
      for (int j = 0; j < 6; ++j) CHECK(g_obj(b, k, j) == Approx(loss.fd(p.obj(b, k, j), h)).epsilon(1e-6).margin(1e-7));
  }
}

}  // namespace

TEST_CASE("instance_reconstruction_backward matches finite differences for every input",
          "[instance_synthesis][derivative]") {
  check_synthesis_backward(Options::paper());
  Options round = Options::paper();
  round.mask_rounding = MaskRounding::round;
  check_synthesis_backward(round);
}

TEST_CASE("translation-only objects: rotation follows the ego motion and its gradient goes there",
          "[instance_synthesis][derivative]") {
  Options opt = Options::paper();
  opt.object_motion = ObjectMotion::translation_only;
  check_synthesis_backward(opt);  // the FD of object rotations is then 0, and the ego gets it
  SynthProblem p(65);
  SynthOut a, b;
  instance_reconstruction(p.inputs(), a.views(), opt);
  for (Index k = 0; k < 2; ++k) p.obj(0, k, 4) += 0.3;  // ignored rotation
  instance_reconstruction(p.inputs(), b.views(), opt);
  CHECK(a.rec.storage() == b.rec.storage());
}

TEST_CASE("instance_reconstruction is bitwise deterministic for 1 and 2 threads", "[instance_synthesis][parallel]") {
  const int before = max_threads();
  SynthProblem p(66);
  std::vector<std::vector<double>> res[2];
  for (int t : {1, 2}) {
    set_num_threads(t);
    SynthOut o;
    instance_reconstruction(p.inputs(), o.views());
    Tensor<double, 4> g({2, 3, 10, 14}, 0.3), gw({2, 1, 10, 14}, -0.7), g_si({2, 3, 10, 14}), g_sd({2, 1, 10, 14}),
        g_td({2, 1, 10, 14}), g_wi({2, 3, 10, 14}), g_wd({2, 1, 10, 14});
    Tensor<double, 2> g_ego({2, 6});
    Tensor<double, 3> g_obj({2, 2, 6});
    InstanceReconstructionWorkspace ws;
    instance_reconstruction_backward<double>(p.inputs(), {g.cview(), {}, gw.cview()},
                                             {g_si.view(), g_sd.view(), g_td.view(), g_ego.view(), g_wi.view(),
                                              g_wd.view(), g_obj.view()},
                                             ws);
    res[t - 1] = {o.rec.storage(), o.weight.storage(), g_si.storage(), g_sd.storage(), g_td.storage(),
                  g_wi.storage(),  g_wd.storage(),     g_ego.storage(), g_obj.storage()};
  }
  set_num_threads(before);
  for (std::size_t k = 0; k < res[0].size(); ++k) CHECK(res[0][k] == res[1][k]);
}

namespace {

/// One wide image (several row chunks of the kernels, of which some an instance cannot reach):
/// driving-like motions, three instances in different chunks.
struct WideProblem {
  static constexpr Index B = 1, C = 3, H = 24, W = 600, N = 3;
  Tensor<double, 4> src_image{{B, C, H, W}}, src_depth{{B, 1, H, W}}, tgt_depth{{B, 1, H, W}},
      background{{B, 1, H, W}, 1.0}, warped_image{{B, C, H, W}}, warped_depth{{B, 1, H, W}}, warped_masks{{B, N, H, W}};
  Tensor<double, 2> ego{{B, 6}};
  Tensor<double, 3> obj{{B, N, 6}}, K{{B, 3, 3}};
  WideProblem() {
    Rng rng(71);
    for (auto& v : src_image.storage()) v = rng.uniform(0, 1);
    for (auto& v : warped_image.storage()) v = rng.uniform(0, 1);
    for (auto* d : {&src_depth, &tgt_depth, &warped_depth})
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) (*d)(0, 0, y, x) = 4.0 + 16.0 * (0.5 + 0.5 * std::sin(0.02 * x)) + rng.uniform(0, 0.5);
    const Matrix3<double> Kb = intrinsics_matrix(300.0, 300.0, 300.0, 12.0);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(0, i, j) = Kb(i, j);
    const double e[6] = {0.02, -0.01, -0.3, 0.004, -0.01, 0.002};
    for (int j = 0; j < 6; ++j) ego(0, j) = e[j];
    const Index box[N][4] = {{20, 60, 8, 16}, {300, 340, 10, 20}, {520, 590, 4, 12}};  // x0, x1, y0, y1
    for (Index k = 0; k < N; ++k) {
      for (int j = 0; j < 3; ++j) obj(0, k, j) = e[j] + rng.uniform(-0.2, 0.2);
      for (int j = 3; j < 6; ++j) obj(0, k, j) = e[j] + rng.uniform(-0.005, 0.005);
      for (Index y = box[k][2]; y < box[k][3]; ++y)
        for (Index x = box[k][0]; x < box[k][1]; ++x) {
          warped_masks(0, k, y, x) = 1;
          background(0, 0, y, x) = 0;
        }
    }
  }
  InstanceReconstructionInputs<double> inputs() const {
    return {src_image.cview(),    src_depth.cview(),    tgt_depth.cview(),    background.cview(), ego.cview(),
            warped_image.cview(), warped_depth.cview(), warped_masks.cview(), obj.cview(),        K.cview()};
  }
};

}  // namespace

TEST_CASE("wide rows: each instance term is the inverse warp of its masked frame (eq. 11-13)", "[instance_synthesis]") {
  WideProblem p;
  constexpr Index B = WideProblem::B, C = WideProblem::C, H = WideProblem::H, W = WideProblem::W, N = WideProblem::N;
  Tensor<double, 4> rec({B, C, H, W}), valid({B, 1, H, W}), incons({B, 1, H, W}), weight({B, 1, H, W}),
      prop({B, N, H, W});
  instance_reconstruction(p.inputs(), {rec.view(), valid.view(), incons.view(), weight.view(), prop.view()});
  // eq. 10: M^0 (.) F_iw(I_s, D_t, P^0); eq. 11: F_iw(M^{fw,k} (.) I^fw, D_t, P^k); eq. 13: round(F_iw(M^{fw,k}))
  Tensor<double, 4> expected({B, C, H, W}), warped({B, C, H, W});
  inverse_warp<double>({p.src_image.cview(), p.tgt_depth.cview(), p.ego.cview(), p.K.cview(), {}}, {warped.view(), {}, {}, {}});
  for (Index c = 0; c < C; ++c)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) expected(0, c, y, x) = p.background(0, 0, y, x) * warped(0, c, y, x);
  Index inside = 0;
  for (Index k = 0; k < N; ++k) {
    Tensor<double, 4> masked({B, C, H, W}), mask({B, 1, H, W}), wm({B, 1, H, W});
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        mask(0, 0, y, x) = p.warped_masks(0, k, y, x);
        for (Index c = 0; c < C; ++c) masked(0, c, y, x) = mask(0, 0, y, x) * p.warped_image(0, c, y, x);
      }
    Tensor<double, 2> pose({B, 6});
    for (int j = 0; j < 6; ++j) pose(0, j) = p.obj(0, k, j);
    inverse_warp<double>({masked.cview(), p.tgt_depth.cview(), pose.cview(), p.K.cview(), mask.cview()},
                         {warped.view(), {}, {}, wm.view()});
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        const double m = round_sampled_mask(wm(0, 0, y, x), MaskRounding::ceil);
        CHECK(prop(0, k, y, x) == m);
        inside += m != 0.0;
        for (Index c = 0; c < C; ++c) expected(0, c, y, x) += warped(0, c, y, x);
      }
  }
  CHECK(inside > 3 * 300);  // the instances are seen
  for (Index i = 0; i < rec.numel(); ++i) CHECK(rec.data()[i] == Approx(expected.data()[i]).margin(1e-12));
}

TEST_CASE("instance_reconstruction_backward, one wide image: 1 and 2 threads bitwise equal, workspace reused",
          "[instance_synthesis][parallel]") {
  // One image: the backward runs in parallel over rows; a workspace that served a larger batch
  // first gives the same results as a fresh one.
  WideProblem p;
  constexpr Index B = WideProblem::B, C = WideProblem::C, H = WideProblem::H, W = WideProblem::W, N = WideProblem::N;
  Rng rng(72);
  Tensor<double, 4> g_rec({B, C, H, W}), g_incons({B, 1, H, W}), g_weight({B, 1, H, W});
  for (auto* t : {&g_rec, &g_incons, &g_weight})
    for (auto& v : t->storage()) v = rng.uniform(-1, 1);
  const int before = max_threads();
  const auto run = [&](int threads, InstanceReconstructionWorkspace& ws) {
    set_num_threads(threads);
    Tensor<double, 4> g_si({B, C, H, W}, 9.0), g_sd({B, 1, H, W}, 9.0), g_td({B, 1, H, W}, 9.0),
        g_wi({B, C, H, W}, 9.0), g_wd({B, 1, H, W}, 9.0);
    Tensor<double, 2> g_ego({B, 6}, 9.0);
    Tensor<double, 3> g_obj({B, N, 6}, 9.0);
    instance_reconstruction_backward<double>(
        p.inputs(), {g_rec.cview(), g_incons.cview(), g_weight.cview()},
        {g_si.view(), g_sd.view(), g_td.view(), g_ego.view(), g_wi.view(), g_wd.view(), g_obj.view()}, ws);
    return std::vector<std::vector<double>>{g_si.storage(), g_sd.storage(), g_td.storage(), g_wi.storage(),
                                            g_wd.storage(), g_ego.storage(), g_obj.storage()};
  };
  InstanceReconstructionWorkspace fresh1, fresh2, used;
  {  // a larger batch first (B = 2, N = 2) in `used`
    SynthProblem big(73);
    Tensor<double, 4> g({2, 3, 10, 14}, 0.3), g_td({2, 1, 10, 14});
    Tensor<double, 2> g_ego({2, 6});
    instance_reconstruction_backward<double>(big.inputs(), {g.cview(), {}, {}},
                                             {{}, {}, g_td.view(), g_ego.view(), {}, {}, {}}, used);
  }
  const auto one = run(1, fresh1), two = run(2, fresh2), reused = run(2, used);
  set_num_threads(before);
  REQUIRE(one.size() == two.size());
  for (std::size_t k = 0; k < one.size(); ++k) {
    INFO("gradient " << k);
    CHECK(one[k] == two[k]);
    CHECK(one[k] == reused[k]);
  }
  CHECK(std::any_of(one[4].begin(), one[4].end(), [](double v) { return v != 0.0; }));  // D^fw gets gradient
}

TEST_CASE("instance_reconstruction rejects bad input", "[instance_synthesis][errors]") {
  SynthProblem p(67);
  SynthOut o;
  auto in = p.inputs();
  Tensor<double, 3> obj({2, 3, 6});
  in.object_pose = obj.cview();
  CHECK_THROWS_WITH(instance_reconstruction(in, o.views()),
                    Contains("instance_reconstruction: argument 'object_pose' has shape (2, 3, 6), expected (2, 2, 6)"));
  in = p.inputs();
  Tensor<double, 4> many({2, 33, 10, 14});
  in.warped_masks = many.cview();
  CHECK_THROWS_WITH(instance_reconstruction(in, o.views()), Contains("33 instances per image, at most 32"));
  in = p.inputs();
  p.ego(1, 2) = std::nan("");
  CHECK_THROWS_WITH(instance_reconstruction(in, o.views()), Contains("'ego_pose' must be finite"));
}

namespace {

/// A pair of frames for the full two-direction pipeline.
struct PairProblem {
  Index B = 1, C = 3, H = 9, W = 12, N = 1;
  std::array<Tensor<double, 4>, 2> image{Tensor<double, 4>({1, 3, 9, 12}), Tensor<double, 4>({1, 3, 9, 12})};
  std::array<Tensor<double, 4>, 2> depth{Tensor<double, 4>({1, 1, 9, 12}), Tensor<double, 4>({1, 1, 9, 12})};
  std::array<Tensor<double, 4>, 2> masks{Tensor<double, 4>({1, 1, 9, 12}), Tensor<double, 4>({1, 1, 9, 12})};
  std::array<Tensor<double, 2>, 2> ego{Tensor<double, 2>({1, 6}), Tensor<double, 2>({1, 6})};
  std::array<Tensor<double, 3>, 2> obj{Tensor<double, 3>({1, 1, 6}), Tensor<double, 3>({1, 1, 6})};
  Tensor<double, 3> K{{1, 3, 3}};
  explicit PairProblem(std::uint64_t seed) {
    Rng rng(seed);
    for (int f = 0; f < 2; ++f) {
      for (auto& v : image[f].storage()) v = rng.uniform(0, 1);
      for (auto& v : depth[f].storage()) v = rng.uniform(3, 4);
      for (Index y = 3; y < 7; ++y)
        for (Index x = 3 + f; x < 8 + f; ++x) masks[f](0, 0, y, x) = 1;
      for (int j = 0; j < 6; ++j) obj[f](0, 0, j) = rng.uniform(-0.02, 0.02);
    }
    ego[0](0, 2) = -0.15;
    ego[0](0, 0) = 0.05;
    ego[0](0, 4) = 0.01;
    const Vector6<double> inv = pose_inverse<double>(Vector6<double>(ego[0].data()));
    for (int j = 0; j < 6; ++j) ego[1](0, j) = inv(j) + rng.uniform(-0.01, 0.01);  // predicted: not exact
    const Matrix3<double> Kb = intrinsics_matrix(10.0, 10.0, 5.6, 4.3);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(0, i, j) = Kb(i, j);
  }
  SynthesisInputs<double> inputs() const {
    return {{image[0].cview(), image[1].cview()}, {depth[0].cview(), depth[1].cview()},
            {masks[0].cview(), masks[1].cview()}, {ego[0].cview(), ego[1].cview()}, K.cview()};
  }
};

}  // namespace

TEST_CASE("InstanceWiseSynthesis: both directions, backward matches finite differences", "[instance_synthesis][derivative]") {
  for (auto mode : {ForwardImageMode::splat, ForwardImageMode::inverse_resample}) {
    PairProblem p(68);
    Options opt;
    opt.forward_image = mode;
    // alpha = 1: with alpha > 1 the sub-pixels of one source pixel tie in depth up to rounding, and
    // a 1e-6 step of the pose can swap z-buffer winners (test_forward_warp covers alpha 2 and 3).
    opt.upsample = 1;
    Rng rng(69);
    std::array<Tensor<double, 4>, 2> g_rec{Tensor<double, 4>({1, 3, 9, 12}), Tensor<double, 4>({1, 3, 9, 12})};
    std::array<Tensor<double, 4>, 2> g_w{Tensor<double, 4>({1, 1, 9, 12}), Tensor<double, 4>({1, 1, 9, 12})};
    std::array<Tensor<double, 4>, 2> g_fw{Tensor<double, 4>({1, 3, 9, 12}), Tensor<double, 4>({1, 3, 9, 12})};
    for (int d = 0; d < 2; ++d) {
      for (auto& v : g_rec[d].storage()) v = rng.uniform(-1, 1);
      for (auto& v : g_w[d].storage()) v = rng.uniform(-1, 1);
      for (auto& v : g_fw[d].storage()) v = rng.uniform(-1, 1);
    }
    InstanceWiseSynthesis<double> syn(opt);
    std::vector<std::int32_t> winners[2];
    const auto loss = [&](bool record) {
      syn.warp(p.inputs());
      syn.reconstruct({p.obj[0].cview(), p.obj[1].cview()});
      double L = 0;
      for (int d = 0; d < 2; ++d) {
        const auto& D = syn.direction(d);
        if (record)
          winners[d] = D.source_index.storage();
        else
          REQUIRE(D.source_index.storage() == winners[d]);
        for (Index i = 0; i < g_rec[d].numel(); ++i) L += g_rec[d].data()[i] * D.reconstruction.data()[i];
        for (Index i = 0; i < g_w[d].numel(); ++i) L += g_w[d].data()[i] * D.weight.data()[i];
        for (Index i = 0; i < g_fw[d].numel(); ++i) L += g_fw[d].data()[i] * D.warped_image.data()[i];
      }
      return L;
    };
    loss(true);
    std::array<Tensor<double, 4>, 2> gd{Tensor<double, 4>({1, 1, 9, 12}), Tensor<double, 4>({1, 1, 9, 12})};
    std::array<Tensor<double, 2>, 2> ge{Tensor<double, 2>({1, 6}), Tensor<double, 2>({1, 6})};
    std::array<Tensor<double, 3>, 2> go{Tensor<double, 3>({1, 1, 6}), Tensor<double, 3>({1, 1, 6})};
    syn.backward({{g_rec[0].cview(), g_rec[1].cview()}, {}, {g_w[0].cview(), g_w[1].cview()}, {g_fw[0].cview(), g_fw[1].cview()}, {}},
                 {{gd[0].view(), gd[1].view()}, {ge[0].view(), ge[1].view()}, {go[0].view(), go[1].view()}});
    const auto fd = [&](double& x) {
      const double h = 1e-6, x0 = x;
      x = x0 + h;
      const double lp = loss(false);
      x = x0 - h;
      const double lm = loss(false);
      x = x0;
      return (lp - lm) / (2 * h);
    };
    for (int f = 0; f < 2; ++f) {
      for (Index i = 0; i < gd[f].numel(); i += 3) CHECK(gd[f].data()[i] == Approx(fd(p.depth[f].data()[i])).epsilon(1e-5).margin(1e-6));
      for (int j = 0; j < 6; ++j) CHECK(ge[f](0, j) == Approx(fd(p.ego[f](0, j))).epsilon(1e-5).margin(1e-6));
      for (int j = 0; j < 6; ++j) CHECK(go[f](0, 0, j) == Approx(fd(p.obj[f](0, 0, j))).epsilon(1e-5).margin(1e-6));
    }
  }
}
