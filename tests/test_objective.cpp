// The objective of paper eq. 1 (insta_dm/objective.hpp): the total is the weighted sum of the
// terms, and its backward matches finite differences for every input.
#include <catch2/catch.hpp>

#include <array>
#include <cmath>

#include <insta_dm/instance_wise_synthesis.hpp>
#include <insta_dm/objective.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::Rng;
using Catch::Matchers::Contains;

namespace {

struct Pair {
  static constexpr Index B = 2, C = 3, H = 10, W = 13, N = 2;
  std::array<Tensor<double, 4>, 2> image{Tensor<double, 4>({B, C, H, W}), Tensor<double, 4>({B, C, H, W})};
  std::array<Tensor<double, 4>, 2> depth{Tensor<double, 4>({B, 1, H, W}), Tensor<double, 4>({B, 1, H, W})};
  std::array<Tensor<double, 4>, 2> masks{Tensor<double, 4>({B, N, H, W}), Tensor<double, 4>({B, N, H, W})};
  std::array<Tensor<double, 2>, 2> ego{Tensor<double, 2>({B, 6}), Tensor<double, 2>({B, 6})};
  std::array<Tensor<double, 3>, 2> obj{Tensor<double, 3>({B, N, 6}), Tensor<double, 3>({B, N, 6})};
  Tensor<double, 3> K{{B, 3, 3}};
  explicit Pair(std::uint64_t seed) {
    Rng rng(seed);
    for (int f = 0; f < 2; ++f) {
      for (auto& v : image[f].storage()) v = rng.uniform(0, 1);
      for (auto& v : depth[f].storage()) v = rng.uniform(3, 4);
      for (Index b = 0; b < B; ++b) {
        for (Index y = 2; y < 6; ++y)
          for (Index x = 2 + f; x < 6 + f; ++x) masks[f](b, 0, y, x) = 1;
        if (b == 0)
          for (Index y = 6; y < 9; ++y)
            for (Index x = 8; x < 11; ++x) masks[f](b, 1, y, x) = 1;
        // object motions well away from the identity, so that no sample sits on a pixel centre
        for (Index k = 0; k < N; ++k)
          for (int j = 0; j < 6; ++j) obj[f](b, k, j) = rng.uniform(-0.03, 0.03) + (j < 3 ? 0.07 : 0.0);
      }
    }
    for (Index b = 0; b < B; ++b) {
      ego[0](b, 2) = -0.12;
      ego[0](b, 0) = 0.04 * double(b + 1);
      ego[0](b, 4) = 0.01;
      const Vector6<double> inv = pose_inverse<double>(Vector6<double>(Eigen::Map<const Vector6<double>>(&ego[0](b, 0))));
      for (int j = 0; j < 6; ++j) ego[1](b, j) = inv(j) + rng.uniform(-0.01, 0.01);
      const Matrix3<double> Kb = intrinsics_matrix(11.0, 11.5, 6.1, 4.7);
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) K(b, i, j) = Kb(i, j);
    }
  }
  SynthesisInputs<double> frames() const {
    return {{image[0].cview(), image[1].cview()}, {depth[0].cview(), depth[1].cview()},
            {masks[0].cview(), masks[1].cview()}, {ego[0].cview(), ego[1].cview()}, K.cview()};
  }
};

ObjectiveTerms evaluate(Objective<double>& f, const Pair& p, double ph) {
  f.warp(p.frames());
  return f.evaluate({p.obj[0].cview(), p.obj[1].cview()}, ph);
}

/// With all_inputs, opt must differentiate everything (t_p and the height loss's mean depth):
/// finite differences see what a detached factor leaves out of the gradient. t_p depends on the
/// depths and, through the forward warp, on the ego poses; the object poses and p_h are exact
/// either way.
void check_objective_gradients(Options opt, bool all_inputs) {
  opt.upsample = 1;  // stable z-buffer winners under 1e-6 steps (see test_instance_synthesis)
  Pair p(81);
  double ph = 1.6;
  Objective<double> f(opt);
  const ObjectiveTerms t0 = evaluate(f, p, ph);
  const LossWeights& w = opt.weights;
  CHECK(t0.total == Approx(w.reconstruction * t0.reconstruction + w.geometric * t0.geometric +
                           w.smoothness * t0.smoothness + w.translation * t0.translation + w.height * t0.height));
  CHECK(t0.reconstruction > 0);
  CHECK(t0.geometric > 0);
  CHECK(t0.smoothness > 0);
  CHECK(t0.translation > 0);
  CHECK(t0.height > 0);
  std::array<Tensor<double, 4>, 2> gd{Tensor<double, 4>({2, 1, 10, 13}), Tensor<double, 4>({2, 1, 10, 13})};
  std::array<Tensor<double, 2>, 2> ge{Tensor<double, 2>({2, 6}), Tensor<double, 2>({2, 6})};
  std::array<Tensor<double, 3>, 2> go{Tensor<double, 3>({2, 2, 6}), Tensor<double, 3>({2, 2, 6})};
  double gph = 0;
  f.backward({{gd[0].view(), gd[1].view()}, {ge[0].view(), ge[1].view()}, {go[0].view(), go[1].view()}, &gph});
  const auto fd = [&](double& x) {
    const double h = 1e-7, x0 = x;
    x = x0 + h;
    const double lp = evaluate(f, p, ph).total;
    x = x0 - h;
    const double lm = evaluate(f, p, ph).total;
    x = x0;
    return (lp - lm) / (2 * h);
  };
  for (int fr = 0; fr < 2; ++fr) {
    if (all_inputs)
      for (Index i = 0; i < gd[fr].numel(); i += 3) CHECK(gd[fr].data()[i] == Approx(fd(p.depth[fr].data()[i])).epsilon(1e-5).margin(1e-7));
    if (all_inputs)
      for (Index i = 0; i < ge[fr].numel(); ++i) CHECK(ge[fr].data()[i] == Approx(fd(p.ego[fr].data()[i])).epsilon(1e-5).margin(1e-7));
    for (Index i = 0; i < go[fr].numel(); ++i) CHECK(go[fr].data()[i] == Approx(fd(p.obj[fr].data()[i])).epsilon(1e-5).margin(1e-7));
  }
  CHECK(gph == Approx(fd(ph)).epsilon(1e-5).margin(1e-9));
}

}  // namespace

TEST_CASE("objective: weighted total, object-pose and height-prior gradients by finite differences",
          "[objective][derivative]") {
  check_objective_gradients(Options::paper(), false);
}

TEST_CASE("objective differentiated through t_p and mean depth: every gradient by finite differences",
          "[objective][derivative]") {
  Options opt = Options::paper();
  opt.translation_prior_constant = false;
  opt.height_detach_mean_depth = false;
  check_objective_gradients(opt, true);
}

TEST_CASE("objective with the reference's weights and loss forms", "[objective][derivative]") {
  Options opt = Options::reference();
  opt.forward_image = ForwardImageMode::splat;  // keep the gradient path (reference: detached)
  opt.detach_forward_warp = false;
  opt.weights.translation = 0.1;  // the reference has no L_t; keep it to test its gradient here
  opt.translation_prior_constant = false;
  opt.height_detach_mean_depth = false;
  check_objective_gradients(opt, true);
}

TEST_CASE("objective with L_g on the background only: every gradient by finite differences",
          "[objective][derivative]") {
  Options opt = Options::paper();
  opt.geometric_support = GeometricSupport::background;
  opt.translation_prior_constant = false;
  opt.height_detach_mean_depth = false;
  check_objective_gradients(opt, true);
}

TEST_CASE("objective: GeometricSupport::background counts L_g over M^ M^0, the rest unchanged", "[objective]") {
  const Pair p(81);
  Options all = Options::paper();
  Options bg = all;
  bg.geometric_support = GeometricSupport::background;
  Objective<double> fa(all), fb(bg);
  const ObjectiveTerms ta = evaluate(fa, p, 1.6), tb = evaluate(fb, p, 1.6);
  // eq. 20 over the pixels that are background in both frames (eq. 5) and valid (eq. 14)
  LossWorkspace<double> ws;
  double expected = 0;
  for (int d = 0; d < 2; ++d) {
    const auto& S = fb.synthesis().direction(d);
    Tensor<double, 4> m(S.valid_mask.shape());
    Index dropped = 0;
    for (Index i = 0; i < m.numel(); ++i) {
      m.data()[i] = S.valid_mask.data()[i] * S.background.data()[i];
      dropped += S.valid_mask.data()[i] > 0 && S.background.data()[i] == 0;
    }
    CHECK(dropped > 0);  // the instances cover valid pixels: the two supports differ
    expected += geometric_consistency_loss<double>(S.inconsistency.cview(), m.cview(), ws) / 2;
  }
  CHECK(tb.geometric == Approx(expected).epsilon(1e-12));
  CHECK(tb.geometric != Approx(ta.geometric).epsilon(1e-6));
  // V (eq. 18) keeps D^diff on every pixel: the other terms are the same
  CHECK(tb.reconstruction == Approx(ta.reconstruction).epsilon(1e-14));
  CHECK(tb.smoothness == Approx(ta.smoothness).epsilon(1e-14));
  CHECK(tb.translation == Approx(ta.translation).epsilon(1e-14));
  CHECK(tb.height == Approx(ta.height).epsilon(1e-14));
}

TEST_CASE("objective rejects object poses of the wrong shape", "[objective][errors]") {
  Pair p(82);
  Objective<double> f;
  f.warp(p.frames());
  Tensor<double, 3> bad({2, 3, 6});
  CHECK_THROWS_WITH(f.evaluate({bad.cview(), p.obj[1].cview()}, 1.0),
                    Contains("'object_pose[0]' has shape (2, 3, 6), expected (2, 2, 6)"));
}

// ------------------------------------------------------------------------------------------------
// The three-frame cyclic scheme (Fig. 5) with the re-arranged Obj-PoseNet batch (§3.3).

namespace {

struct Triple {
  static constexpr Index B = 2, C = 3, H = 10, W = 13, N = 2;
  std::array<Tensor<double, 4>, 3> image, depth, masks;
  std::array<Tensor<double, 2>, 4> ego;  // per direction d of SynthesisScheme::three_frame(): P^0_{t->s}
  Tensor<double, 3> K{{B, 3, 3}};
  explicit Triple(std::uint64_t seed) {
    Rng rng(seed);
    for (int f = 0; f < 3; ++f) {
      image[f] = Tensor<double, 4>({B, C, H, W});
      depth[f] = Tensor<double, 4>({B, 1, H, W});
      masks[f] = Tensor<double, 4>({B, N, H, W});
      for (auto& v : image[f].storage()) v = rng.uniform(0, 1);
      for (auto& v : depth[f].storage()) v = rng.uniform(3, 4);
      for (Index b = 0; b < B; ++b) {
        for (Index y = 2; y < 6; ++y)
          for (Index x = 2 + f; x < 6 + f; ++x) masks[f](b, 0, y, x) = 1;
        if (b == 0 && f != 2)  // instance 2 only in frames 0 and 1
          for (Index y = 6; y < 9; ++y)
            for (Index x = 8; x < 11; ++x) masks[f](b, 1, y, x) = 1;
      }
    }
    // directions (0 -> 1), (1 -> 0), (2 -> 1), (1 -> 2): P_{1->0}, P_{0->1}, P_{1->2}, P_{2->1}
    for (int d = 0; d < 4; ++d) ego[d] = Tensor<double, 2>({B, 6});
    for (Index b = 0; b < B; ++b) {
      for (int p = 0; p < 2; ++p) {  // P_{0->1} and P_{1->2}: forward motion
        Tensor<double, 2>& fwd = ego[p == 0 ? 1 : 2];
        Tensor<double, 2>& back = ego[p == 0 ? 0 : 3];
        fwd(b, 2) = -0.12 - 0.02 * p;
        fwd(b, 0) = 0.04 * double(b + 1);
        fwd(b, 4) = 0.01;
        const Vector6<double> inv = pose_inverse<double>(Vector6<double>(Eigen::Map<const Vector6<double>>(&fwd(b, 0))));
        for (int j = 0; j < 6; ++j) back(b, j) = inv(j) + rng.uniform(-0.01, 0.01);
      }
      const Matrix3<double> Kb = intrinsics_matrix(11.0, 11.5, 6.1, 4.7);
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) K(b, i, j) = Kb(i, j);
    }
  }
  SampleInputs<double> sample() const {
    SampleInputs<double> s;
    for (int f = 0; f < 3; ++f) {
      s.image.push_back(image[f].cview());
      s.depth.push_back(depth[f].cview());
      s.masks.push_back(masks[f].cview());
    }
    for (int d = 0; d < 4; ++d) s.ego_pose.push_back(ego[d].cview());
    s.K = K.cview();
    return s;
  }
};

ObjectiveConfig three_frame_config(Variant v, bool normalise) {
  ObjectiveConfig c;
  c.scheme = SynthesisScheme::three_frame();
  c.variant = v;
  c.object_order = ObjectInputOrder::earlier_first;
  c.normalise_instance_gradients = normalise;
  c.input_mean = 0.45;
  c.input_std = 0.225;
  return c;
}

/// Network outputs for the re-arranged instances: motions well away from the identity.
Tensor<double, 2> network_motion(Index total, std::uint64_t seed) {
  Rng rng(seed);
  Tensor<double, 2> m({total, 6});
  for (Index i = 0; i < total; ++i)
    for (int j = 0; j < 6; ++j) m(i, j) = rng.uniform(-0.03, 0.03) + (j < 3 ? 0.07 : 0.0);
  return m;
}

double dot(const Tensor<double, 4>& a, const Tensor<double, 4>& b) {
  double s = 0;
  for (std::size_t i = 0; i < a.storage().size(); ++i) s += a.storage()[i] * b.storage()[i];
  return s;
}

/// S = L + <G1, first> + <G2, second> (the Obj-PoseNet inputs, eq. 9, with fixed upstream
/// gradients G1, G2) as a function of every input; its backward against finite differences.
void check_three_frame_gradients(Variant variant, bool normalise, Index depth_stride = 3) {
  Options opt = Options::paper();
  opt.upsample = 1;  // stable z-buffer winners under 1e-6 steps
  opt.translation_prior_constant = false;
  opt.height_detach_mean_depth = false;
  Triple p(91);
  double ph = 1.6;
  Objective<double> f(opt, three_frame_config(variant, normalise));
  f.warp(p.sample());
  const Index total = f.instances().total();
  const bool instances = flags_of(variant).instances;
  if (instances) {
    CHECK(total == 4 * 2 + 1 + 1);  // instance 1 in all 4 directions x 2 images; instance 2 in (0 -> 1), (1 -> 0)
  } else {
    CHECK(total == 0);
  }
  Tensor<double, 2> motion = network_motion(total, 5);
  Rng rng(6);
  Tensor<double, 4> G1({total, 3, 10, 13}), G2({total, 3, 10, 13}), first({total, 3, 10, 13}), second({total, 3, 10, 13});
  for (auto& v : G1.storage()) v = rng.uniform(-0.1, 0.1);
  for (auto& v : G2.storage()) v = rng.uniform(-0.1, 0.1);
  const auto value = [&] {
    f.warp(p.sample());
    const double L = f.evaluate(motion.cview(), ph).total;
    f.object_inputs(first.view(), second.view());
    return L + dot(G1, first) + dot(G2, second);
  };
  value();
  const ObjectiveTerms t0 = f.evaluate(motion.cview(), ph);
  const LossWeights& w = opt.weights;
  CHECK(t0.total == Approx(w.reconstruction * t0.reconstruction + w.geometric * t0.geometric +
                           w.smoothness * t0.smoothness + w.translation * t0.translation + w.height * t0.height));
  CHECK(t0.reconstruction > 0);
  CHECK(t0.smoothness > 0);
  CHECK((t0.geometric > 0) == flags_of(variant).geometric);
  CHECK((t0.translation > 0) == instances);
  CHECK((t0.height > 0) == instances);
  std::vector<Tensor<double, 4>> gd(3, Tensor<double, 4>({2, 1, 10, 13})), gw(4, Tensor<double, 4>({2, 3, 10, 13}));
  std::vector<Tensor<double, 2>> ge(4, Tensor<double, 2>({2, 6}));
  Tensor<double, 2> gm({total, 6});
  double gph = 0;
  ObjectiveGrads<double> g;
  for (auto& t : gd) g.depth.push_back(t.view());
  for (auto& t : ge) g.ego_pose.push_back(t.view());
  g.object_motion = gm.view();
  g.height_prior = &gph;
  std::vector<TensorView<double, 4>> gwv;
  for (auto& t : gw) gwv.push_back(t.view());
  f.object_inputs_backward(G1.cview(), G2.cview(), gwv);
  f.backward(g, 1.0, {gw[0].cview(), gw[1].cview(), gw[2].cview(), gw[3].cview()});
  const auto fd = [&](double& x) {
    const double h = 1e-7, x0 = x;
    x = x0 + h;
    const double lp = value();
    x = x0 - h;
    const double lm = value();
    x = x0;
    return (lp - lm) / (2 * h);
  };
  for (int fr = 0; fr < 3; ++fr)
    for (Index i = 0; i < gd[fr].numel(); i += depth_stride)
      CHECK(gd[fr].data()[i] == Approx(fd(p.depth[fr].data()[i])).epsilon(1e-5).margin(1e-7));
  for (int d = 0; d < 4; ++d)
    for (Index i = 0; i < ge[d].numel(); ++i) CHECK(ge[d].data()[i] == Approx(fd(p.ego[d].data()[i])).epsilon(1e-5).margin(1e-7));
  for (Index i = 0; i < total; ++i)
    for (int j = 0; j < 6; ++j) {
      const double scale = normalise ? f.instances().gradient_scale(i) : 1.0;
      CHECK(gm(i, j) == Approx(scale * fd(motion(i, j))).epsilon(1e-5).margin(1e-7));
    }
  CHECK(gph == Approx(fd(ph)).epsilon(1e-5).margin(1e-9));
}

}  // namespace

TEST_CASE("three-frame objective: every gradient by finite differences, through the Obj-PoseNet inputs",
          "[objective][derivative]") {
  check_three_frame_gradients(Variant::full, false);
}

TEST_CASE("three-frame objective: §3.3 scales each instance's motion gradient by gradient_scale",
          "[objective][derivative]") {
  check_three_frame_gradients(Variant::full, true, 7);
}

TEST_CASE("three-frame objective, Table 3's other configurations: gradients by finite differences",
          "[objective][derivative]") {
  for (Variant v : {Variant::baseline, Variant::baseline_gc, Variant::inverse, Variant::inverse_gc, Variant::forward}) {
    INFO(name_of(v));
    check_three_frame_gradients(v, false, 7);
  }
}

TEST_CASE("three-frame objective: stage by stage (one autograd Function each) equals the whole backward",
          "[objective]") {
  Options opt = Options::paper();
  opt.translation_prior_constant = false;
  Triple p(92);
  Objective<double> f(opt, three_frame_config(Variant::full, true));
  f.warp(p.sample());
  const Tensor<double, 2> motion = network_motion(f.instances().total(), 7);
  f.evaluate(motion.cview(), 1.2);
  const auto grads = [&](bool split) {
    std::vector<Tensor<double, 4>> gd(3, Tensor<double, 4>({2, 1, 10, 13})), wi(4, Tensor<double, 4>({2, 3, 10, 13})),
        wd(4, Tensor<double, 4>({2, 1, 10, 13}));
    std::vector<Tensor<double, 2>> ge(4, Tensor<double, 2>({2, 6}));
    ObjectiveGrads<double> g;
    for (auto& t : gd) g.depth.push_back(t.view());
    for (auto& t : ge) g.ego_pose.push_back(t.view());
    if (split)
      for (int d = 0; d < 4; ++d) {
        g.warped_image.push_back(wi[d].view());
        g.warped_depth.push_back(wd[d].view());
      }
    f.backward(g);
    if (split) {
      std::vector<Tensor<double, 4>> gd2(3, Tensor<double, 4>({2, 1, 10, 13}));
      std::vector<Tensor<double, 2>> ge2(4, Tensor<double, 2>({2, 6}));
      std::vector<TensorView<double, 4>> gdv;
      std::vector<TensorView<double, 2>> gev;
      for (auto& t : gd2) gdv.push_back(t.view());
      for (auto& t : ge2) gev.push_back(t.view());
      f.warp_backward({wi[0].cview(), wi[1].cview(), wi[2].cview(), wi[3].cview()},
                      {wd[0].cview(), wd[1].cview(), wd[2].cview(), wd[3].cview()}, gdv, gev);
      for (int fr = 0; fr < 3; ++fr)
        for (std::size_t i = 0; i < gd[fr].storage().size(); ++i) gd[fr].storage()[i] += gd2[fr].storage()[i];
      for (int d = 0; d < 4; ++d)
        for (std::size_t i = 0; i < ge[d].storage().size(); ++i) ge[d].storage()[i] += ge2[d].storage()[i];
    }
    return std::make_pair(gd, ge);
  };
  const auto whole = grads(false), staged = grads(true);
  for (int fr = 0; fr < 3; ++fr)
    for (std::size_t i = 0; i < whole.first[fr].storage().size(); ++i)
      CHECK(staged.first[fr].storage()[i] == Approx(whole.first[fr].storage()[i]).margin(1e-14));
  for (int d = 0; d < 4; ++d)
    for (std::size_t i = 0; i < whole.second[d].storage().size(); ++i)
      CHECK(staged.second[d].storage()[i] == Approx(whole.second[d].storage()[i]).margin(1e-14));
}

TEST_CASE("three-frame objective: swapped pairs are inverted and same-direction motions averaged (Fig. 5)",
          "[objective][convention]") {
  Triple p(93);
  Objective<double> f(Options::paper(), three_frame_config(Variant::full, true));
  f.warp(p.sample());
  const InstanceBatch& ib = f.instances();
  const Tensor<double, 2> motion = network_motion(ib.total(), 8);
  f.evaluate(motion.cview(), 1.0);
  // earlier_first: direction (0 -> 1) and (1 -> 2) have an intermediate frame earlier than the target
  for (Index i = 0; i < ib.total(); ++i) {
    const Index d = ib.image[static_cast<std::size_t>(i)] / 2;
    CHECK(f.swapped(i) == (d == 0 || d == 3));
  }
  // instance 1 of image 1 is in every direction: directions 0 and 3 share one motion, 1 and 2 another
  const auto pose = [&](int d) {
    Vector6<double> v;
    for (int j = 0; j < 6; ++j) v(j) = f.object_pose(d)(1, 0, j);
    return v;
  };
  CHECK((pose(0) - pose(3)).norm() == Approx(0.0).margin(1e-15));
  CHECK((pose(1) - pose(2)).norm() == Approx(0.0).margin(1e-15));
  // ... which is the mean of direction 1's network output and direction 2's
  Vector6<double> m1, m2;
  for (Index i = 0; i < ib.total(); ++i) {
    const Index img = ib.image[static_cast<std::size_t>(i)];
    if (ib.slot[static_cast<std::size_t>(i)] != 0) continue;
    for (int j = 0; j < 6; ++j) {
      if (img == 1 * 2 + 1) m1(j) = motion(i, j);
      if (img == 2 * 2 + 1) m2(j) = motion(i, j);
    }
  }
  CHECK((pose(1) - 0.5 * (m1 + m2)).norm() == Approx(0.0).margin(1e-15));
  // instance 2 (frames 0 and 1 only) keeps its own motion in direction 1: nothing to average with
  CHECK(f.object_pose(2)(0, 1, 0) == 0.0);
  // the Obj-PoseNet inputs are the normalised, masked target and intermediate frames
  Tensor<double, 4> a({ib.total(), 3, 10, 13}), b({ib.total(), 3, 10, 13});
  f.object_inputs(a.view(), b.view());
  const Index i0 = 0;  // direction 0, image 0, slot 0: swapped, so the target (frame 1) is second
  REQUIRE(f.swapped(i0));
  CHECK(b(i0, 1, 3, 3) == Approx((p.image[1](0, 1, 3, 3) - 0.45) / 0.225));
  CHECK(b(i0, 1, 0, 0) == 0.0);
}

TEST_CASE("objective: a bad scheme or motion batch is a clear error", "[objective][errors]") {
  ObjectiveConfig c;
  c.scheme.directions = {{0, 1}, {1, 3}};
  CHECK_THROWS_WITH(Objective<double>(Options::paper(), c), Contains("direction 1 must name two different frames in [0, 2)"));
  c.scheme.directions = {{0, 1}};
  CHECK_THROWS_WITH(Objective<double>(Options::paper(), c), Contains("direction 0 has no reverse"));
  Triple p(94);
  Objective<double> f(Options::paper(), three_frame_config(Variant::full, true));
  Tensor<double, 2> m({3, 6});
  CHECK_THROWS_WITH(f.evaluate(m.cview(), 1.0), Contains("call warp() first"));
  f.warp(p.sample());
  CHECK_THROWS_WITH(f.evaluate(m.cview(), 1.0), Contains("'motion' has shape (3, 6), expected (10, 6)"));
  SampleInputs<double> s = p.sample();
  s.ego_pose.pop_back();
  CHECK_THROWS_WITH(f.warp(s), Contains("expected 4 ego poses (one per direction), got 3"));
}
