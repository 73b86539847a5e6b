// The autograd Functions of the training example (examples/train):
//  1. TorchObjective (objective_fn.hpp), the library's objective as three Functions (stage A, the
//     Obj-PoseNet inputs, stage B): the gradients autograd assembles through them equal the
//     engine's own backward called directly (Objective::backward with the Obj-PoseNet inputs'
//     gradient), so every gradient reaches the slot of the input it belongs to. The engine's
//     gradients themselves are checked against finite differences in tests/test_objective.cpp.
//  2. pose_inverse and pose_compose (ops.hpp): known answers, and pose_inverse's gradient against
//     the central difference L(x + dx) - L(x - dx) along a random direction (float32, h = 1e-3,
//     relative tolerance kTolerance = 2e-2).
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <utility>
#include <vector>

// LibTorch first: it brings glog, whose CHECK (abort on failure) would silently replace Catch's.
#include "objective_fn.hpp"
#include "ops.hpp"
#include "step.hpp"
#undef CHECK

#include <catch2/catch.hpp>

using namespace insta_dm::train;
using insta_dm::Index;
using insta_dm::ObjectiveGrads;
using insta_dm::Options;
using insta_dm::TensorView;
using insta_dm::Variant;
using torch::Tensor;

namespace {

constexpr int64_t B = 2, C = 3, H = 12, W = 16, N = 2;
constexpr double kStep = 1e-3;       // h: the perturbation, relative to each input's scale
constexpr double kTolerance = 2e-2;  // relative error of the directional derivative

struct Rng {
  explicit Rng(std::uint64_t seed) : engine(seed) {}
  double uniform(double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(engine); }
  /// A float32 tensor of U(lo, hi) draws.
  Tensor tensor(std::vector<int64_t> shape, double lo, double hi) {
    Tensor t = torch::empty(shape);
    float* p = t.data_ptr<float>();
    for (int64_t i = 0; i < t.numel(); ++i) p[i] = static_cast<float>(uniform(lo, hi));
    return t;
  }
  /// A float32 tensor of U(lo, hi) magnitudes with random signs.
  Tensor signed_tensor(std::vector<int64_t> shape, double lo, double hi) {
    Tensor t = tensor(shape, lo, hi);
    float* p = t.data_ptr<float>();
    for (int64_t i = 0; i < t.numel(); ++i)
      if (uniform(-1, 1) < 0) p[i] = -p[i];
    return t;
  }
  std::mt19937_64 engine;
};

// Views for calling the library directly (as ops.cpp does).
template <int R>
TensorView<float, R> view(const Tensor& t) {
  REQUIRE(t.is_contiguous());
  REQUIRE(t.scalar_type() == torch::kFloat32);
  std::array<Index, R> sh{};
  for (int d = 0; d < R; ++d) sh[static_cast<std::size_t>(d)] = t.size(d);
  return TensorView<float, R>(t.data_ptr<float>(), sh);
}

template <int R>
TensorView<const float, R> cview(const Tensor& t) {
  return view<R>(t);
}

// ------------------------------------------------------------------------------------------------
// The scene

Tensor intrinsics() {
  Tensor K = torch::zeros({B, 3, 3});
  const float f[B] = {14.0f, 15.0f}, cx[B] = {7.5f, 7.3f}, cy[B] = {5.5f, 5.6f};
  for (int64_t b = 0; b < B; ++b) {
    K[b][0][0] = f[b];
    K[b][1][1] = f[b];
    K[b][0][2] = cx[b];
    K[b][1][2] = cy[b];
    K[b][2][2] = 1.0f;
  }
  return K;
}

/// A smooth depth map, increasing in x and y (the slope beats the ripple): values in about [3, 6].
Tensor smooth_depth(Rng& rng) {
  Tensor d = torch::empty({B, 1, H, W});
  auto a = d.accessor<float, 4>();
  for (int64_t b = 0; b < B; ++b) {
    const double base = rng.uniform(3.0, 3.5), sx = rng.uniform(0.9, 1.4), sy = rng.uniform(0.6, 0.9),
                 phase = rng.uniform(0, 6.28);
    for (int64_t y = 0; y < H; ++y)
      for (int64_t x = 0; x < W; ++x)
        a[b][0][y][x] = static_cast<float>(base + sx * double(x) / double(W - 1) + sy * double(y) / double(H - 1) +
                                           0.04 * std::sin(0.6 * double(x) + 0.5 * double(y) + phase));
  }
  return d;
}

/// Instance masks as boxes: instance 0 spans 4 rows, instance 1 spans 8; `dx` shifts them right,
/// image 1 has them one pixel lower.
Tensor box_masks(int64_t dx) {
  Tensor m = torch::zeros({B, N, H, W});
  for (int64_t b = 0; b < B; ++b) {
    m[b][0].slice(0, 2 + b, 6 + b).slice(1, 3 + dx, 8 + dx).fill_(1.0f);
    m[b][1].slice(0, 3 + b, 11 + b).slice(1, 9 + dx, 14 + dx).fill_(1.0f);
  }
  return m;
}

Tensor poses(const std::vector<std::vector<float>>& rows) {
  Tensor p = torch::empty({static_cast<int64_t>(rows.size()), 6});
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (int j = 0; j < 6; ++j) p[static_cast<int64_t>(i)][j] = rows[i][static_cast<std::size_t>(j)];
  return p;
}

// ------------------------------------------------------------------------------------------------
// The directional finite-difference check

using Inputs = std::vector<Tensor>;
using Op = std::function<std::vector<Tensor>(const Inputs&)>;

struct Differentiable {
  Differentiable(int i, double s, std::function<Tensor(const Tensor&)> p = {})
      : input(i), scale(s), project(std::move(p)) {}
  int input;     ///< index into the inputs
  double scale;  ///< typical magnitude: dx = kStep * scale * U(-1, 1)
  std::function<Tensor(const Tensor&)> project;  ///< optional: restricts the direction
};

struct GradCheck {
  std::string name;
  Inputs inputs;
  Op op;
  std::vector<int> outputs;                 ///< the differentiable outputs, weighted into L
  std::vector<int> discrete = {};           ///< outputs that must not change under the perturbations
  std::vector<Differentiable> grads = {};   ///< checked against central differences
  std::vector<int> zero = {};               ///< inputs whose gradient is defined and 0
  std::vector<int> none = {};               ///< inputs that get no gradient (undefined)
};

double weighted_sum(const std::vector<Tensor>& out, const std::vector<int>& idx, const std::vector<Tensor>& w) {
  double L = 0;
  for (std::size_t i = 0; i < idx.size(); ++i)
    L += (out[static_cast<std::size_t>(idx[i])].to(torch::kFloat64) * w[i].to(torch::kFloat64)).sum().item<double>();
  return L;
}

/// Runs the check.
void check_gradients(const GradCheck& c, std::uint64_t seed) {
  INFO(c.name);
  Rng rng(seed);
  std::vector<Tensor> base;
  {
    torch::NoGradGuard ng;
    base = c.op(c.inputs);
  }
  std::vector<Tensor> w;
  for (int i : c.outputs) w.push_back(rng.tensor(base[static_cast<std::size_t>(i)].sizes().vec(), -1, 1));

  // Analytic: every input a leaf that requires grad, L = sum_i <w_i, out_i>.
  Inputs leaves;
  for (const Tensor& t : c.inputs) leaves.push_back(t.detach().clone().set_requires_grad(true));
  const std::vector<Tensor> out = c.op(leaves);
  Tensor L = torch::zeros({});
  for (std::size_t i = 0; i < c.outputs.size(); ++i) L = L + (out[static_cast<std::size_t>(c.outputs[i])] * w[i]).sum();
  L.backward();

  for (int i : c.none) {
    INFO("input " << i << " must get no gradient");
    CHECK_FALSE(leaves[static_cast<std::size_t>(i)].grad().defined());
  }
  for (int i : c.zero) {
    INFO("input " << i << " must get a zero gradient");
    const Tensor g = leaves[static_cast<std::size_t>(i)].grad();
    REQUIRE(g.defined());
    CHECK(g.abs().max().item<float>() == 0.0f);
  }

  for (const Differentiable& d : c.grads) {
    INFO("input " << d.input);
    const Tensor g = leaves[static_cast<std::size_t>(d.input)].grad();
    REQUIRE(g.defined());
    const Tensor& x = c.inputs[static_cast<std::size_t>(d.input)];
    REQUIRE(g.sizes() == x.sizes());
    CHECK(g.abs().sum().item<double>() > 0);
    Tensor v = rng.tensor(x.sizes().vec(), -1, 1);
    if (d.project) v = d.project(v);
    const Tensor step = (v * static_cast<float>(kStep * d.scale)).to(torch::kFloat32);
    const Tensor xp = x + step, xm = x - step;  // float32: the realised difference is xp - xm
    double Lp = 0, Lm = 0;
    {
      torch::NoGradGuard ng;
      Inputs in = c.inputs;
      in[static_cast<std::size_t>(d.input)] = xp;
      const std::vector<Tensor> out_p = c.op(in);
      in[static_cast<std::size_t>(d.input)] = xm;
      const std::vector<Tensor> out_m = c.op(in);
      for (int k : c.discrete) {
        INFO("discrete output " << k << " must not change under the perturbation");
        REQUIRE(torch::equal(out_p[static_cast<std::size_t>(k)], base[static_cast<std::size_t>(k)]));
        REQUIRE(torch::equal(out_m[static_cast<std::size_t>(k)], base[static_cast<std::size_t>(k)]));
      }
      Lp = weighted_sum(out_p, c.outputs, w);
      Lm = weighted_sum(out_m, c.outputs, w);
    }
    const double numeric = Lp - Lm;
    const double analytic = (g.to(torch::kFloat64) * (xp - xm).to(torch::kFloat64)).sum().item<double>();
    const double err = std::abs(numeric - analytic) / std::abs(analytic);
    INFO("central difference " << numeric << ", <grad, dx> " << analytic << ", relative error " << err);
    CHECK(err < kTolerance);
  }
}

}  // namespace

TEST_CASE("pose_inverse: known answers, the library's inverse per row, gradient by central differences", "[ops]") {
  // Known answers: a pure translation negates; a yaw a about z with t = (1, 0, 0) gives
  // t' = -R^T t = (-cos a, sin a, 0) and euler (0, 0, -a).
  const double a = 0.3;
  const Tensor inv = pose_inverse(poses({{1.f, 2.f, 3.f, 0.f, 0.f, 0.f}, {1.f, 0.f, 0.f, 0.f, 0.f, float(a)}}));
  const Tensor expected = poses({{-1.f, -2.f, -3.f, 0.f, 0.f, 0.f},
                                 {float(-std::cos(a)), float(std::sin(a)), 0.f, 0.f, 0.f, float(-a)}});
  CHECK(torch::allclose(inv, expected, 1e-6, 1e-6));
  CHECK(inv.scalar_type() == torch::kFloat32);

  // Every row composes with its inverse to the identity.
  const Tensor p = poses({{0.4f, -0.3f, 0.9f, 0.05f, -0.12f, 0.2f}, {-0.02f, 0.01f, -0.9f, -0.3f, 0.25f, -0.1f},
                          {0.f, 0.f, 0.f, 0.f, 0.f, 0.f}});
  const Tensor q = pose_inverse(p);
  for (int64_t m = 0; m < p.size(0); ++m) {
    insta_dm::Vector6<double> xi, xi_inv;
    for (int j = 0; j < 6; ++j) {
      xi[j] = p[m][j].item<double>();
      xi_inv[j] = q[m][j].item<double>();
    }
    CHECK(insta_dm::pose_compose<double>(xi_inv, xi).norm() < 1e-6);
  }
  CHECK_THROWS(pose_inverse(torch::zeros({2, 5})));

  GradCheck c{"pose_inverse", {p}, [](const Inputs& x) { return std::vector<Tensor>{pose_inverse(x[0])}; }, {0}, {},
              {{0, 0.3}}};
  check_gradients(c, 91);
}

TEST_CASE("pose_compose: P_{b->c} o P_{a->b} per row, known answers", "[ops]") {
  // A yaw a about z after a translation (1, 0, 0): t = R_z(a) (1, 0, 0) = (cos a, sin a, 0), euler
  // (0, 0, a). In the other order the translation would stay (1, 0, 0).
  const double a = 0.3;
  const Tensor bc = poses({{0.f, 0.f, 0.f, 0.f, 0.f, float(a)}, {0.5f, 0.f, 0.f, 0.f, 0.f, 0.f}});
  const Tensor ab = poses({{1.f, 0.f, 0.f, 0.f, 0.f, 0.f}, {0.f, 0.f, 0.f, 0.f, 0.f, float(a)}});
  const Tensor expected = poses({{float(std::cos(a)), float(std::sin(a)), 0.f, 0.f, 0.f, float(a)},
                                 {0.5f, 0.f, 0.f, 0.f, 0.f, float(a)}});
  CHECK(torch::allclose(pose_compose(bc, ab), expected, 1e-6, 1e-6));
  // A motion composed with its inverse is the identity.
  const Tensor p = poses({{0.4f, -0.3f, 0.9f, 0.05f, -0.12f, 0.2f}, {-0.02f, 0.01f, -0.9f, -0.3f, 0.25f, -0.1f}});
  CHECK(pose_compose(pose_inverse(p), p).abs().max().item<double>() < 1e-6);
  CHECK(pose_compose(p, pose_inverse(p)).abs().max().item<double>() < 1e-6);
  CHECK_THROWS(pose_compose(p, torch::zeros({3, 6})));
}

TEST_CASE("TorchObjective: the gradients through its three Functions are the engine's backward", "[ops]") {
  Rng rng(31);
  Options opt = Options::paper();
  opt.translation_prior_constant = false;  // every gradient path of L_t open
  for (const Variant v : {Variant::full, Variant::inverse_gc}) {
    INFO(insta_dm::name_of(v));
    const auto config = step_config(v, /*temporal_pose=*/true);
    std::vector<Tensor> images, masks;
    for (int f = 0; f < 3; ++f) {
      images.push_back(rng.tensor({B, C, H, W}, 0.1, 0.9));
      masks.push_back(box_masks(f));
    }
    const Tensor K = intrinsics();
    const Tensor depth0 = torch::cat({smooth_depth(rng), smooth_depth(rng), smooth_depth(rng)});
    const Tensor ego0 = rng.signed_tensor({4, B, 6}, 0.002, 0.02);
    const Tensor ph0 = torch::full({}, 1.3f);

    // Through the Functions, with an upstream gradient G1, G2 on the Obj-PoseNet inputs.
    TorchObjective fn(opt, config);
    const Tensor depth = depth0.clone().set_requires_grad(true), ego = ego0.clone().set_requires_grad(true);
    const Tensor ph = ph0.clone().set_requires_grad(true);
    const TorchObjective::Warped w = fn.warp(images, masks, K, depth, ego);
    const Index total = fn.instances().total();
    REQUIRE(total > 0);
    const auto [first, second] = fn.object_inputs(w);
    const Tensor motion = rng.signed_tensor({total, 6}, 0.002, 0.02).set_requires_grad(true);
    const Tensor G1 = rng.tensor({total, C, H, W}, -0.1, 0.1), G2 = rng.tensor({total, C, H, W}, -0.1, 0.1);
    const Tensor L = fn.evaluate(depth, ego, w, motion, ph) + (first * G1).sum() + (second * G2).sum();
    L.backward();

    // The engine directly.
    insta_dm::Objective<float> e(opt, config);
    insta_dm::SampleInputs<float> in;
    for (int f = 0; f < 3; ++f) {
      in.image.push_back(cview<4>(images[static_cast<std::size_t>(f)]));
      in.masks.push_back(cview<4>(masks[static_cast<std::size_t>(f)]));
      in.depth.push_back(TensorView<const float, 4>(depth0.data_ptr<float>() + f * B * H * W, {B, 1, H, W}));
    }
    for (int d = 0; d < 4; ++d) in.ego_pose.push_back(TensorView<const float, 2>(ego0.data_ptr<float>() + d * B * 6, {B, 6}));
    in.K = cview<3>(K);
    e.warp(in);
    const Tensor m = motion.detach().contiguous();
    const auto terms = e.evaluate(cview<2>(m), 1.3f);
    CHECK(terms.total == Approx(fn.terms().total));
    std::vector<Tensor> extra(4, torch::empty({B, C, H, W}));
    std::vector<TensorView<float, 4>> extra_v;
    for (auto& t : extra) extra_v.push_back(view<4>(t));
    e.object_inputs_backward(cview<4>(G1), cview<4>(G2), extra_v);
    Tensor g_depth = torch::empty({3 * B, 1, H, W}), g_ego = torch::empty({4, B, 6}), g_motion = torch::empty({total, 6});
    float g_ph = 0;
    ObjectiveGrads<float> g;
    for (int f = 0; f < 3; ++f) g.depth.push_back(TensorView<float, 4>(g_depth.data_ptr<float>() + f * B * H * W, {B, 1, H, W}));
    for (int d = 0; d < 4; ++d) g.ego_pose.push_back(TensorView<float, 2>(g_ego.data_ptr<float>() + d * B * 6, {B, 6}));
    g.object_motion = view<2>(g_motion);
    g.height_prior = &g_ph;
    e.backward(g, 1.0f, {cview<4>(extra[0]), cview<4>(extra[1]), cview<4>(extra[2]), cview<4>(extra[3])});

    const auto close = [](const Tensor& a, const Tensor& b) {
      const double scale = std::max(1e-6, b.abs().max().item<double>());
      return (a - b).abs().max().item<double>() / scale;
    };
    REQUIRE(depth.grad().defined());
    CHECK(g_depth.abs().max().item<double>() > 0);
    CHECK(close(depth.grad(), g_depth) < 1e-5);
    CHECK(close(ego.grad(), g_ego) < 1e-5);
    CHECK(close(motion.grad(), g_motion) < 1e-6);
    CHECK(ph.grad().item<float>() == Approx(g_ph).epsilon(1e-6));
  }
}
