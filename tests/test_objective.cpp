// The objective of paper eq. 1 (insta_dm/objective.hpp): the total is the weighted sum of the
// terms, and its backward matches finite differences for every input.
#include <catch2/catch.hpp>

#include <array>
#include <cmath>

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

TEST_CASE("objective rejects object poses of the wrong shape", "[objective][errors]") {
  Pair p(82);
  Objective<double> f;
  f.warp(p.frames());
  Tensor<double, 3> bad({2, 3, 6});
  CHECK_THROWS_WITH(f.evaluate({bad.cview(), p.obj[1].cview()}, 1.0),
                    Contains("'object_pose[0]' has shape (2, 3, 6), expected (2, 2, 6)"));
}
