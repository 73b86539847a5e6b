// Gradients of the training example's autograd wrappers (examples/train/ops.cpp): every
// torch::autograd::Function there returns each gradient in the slot of the input it belongs to,
// with the right value, and nothing to the inputs that have none.
//  1. Per op and per differentiable input x: L = sum_i <w_i, output_i> with fixed random weights,
//     L.backward(), and the directional derivative <dL/dx, dx> against the central difference
//     L(x + dx) - L(x - dx) through the same wrapper's forward in float32, along a random direction
//     over all elements at once (dx = h * scale * U(-1, 1), h = 1e-3). The scene is small and
//     well-conditioned: depths smooth, monotone ramps in [3, 6] (no zero depth gradient for the L1
//     smoothness), poses of about 0.15 px (stage A: splat targets >= 0.04 px from a rounding or
//     truncation boundary) and 0.5 px (stage B: bilinear samples >= 0.28 px from integer positions,
//     so neither a stencil nor a rounded instance mask switches), depth ratios away from 1 (no kink of
//     |a - b|), L1 residuals bounded away from 0. The discrete outputs (validity, rounded masks,
//     z-buffer winners) are required unchanged at x +- dx, so each difference sees one branch.
//     Inputs without a gradient (images, masks, K, validity) must get an undefined grad; inputs the
//     wrapper defines as constants (depth under a constant translation prior, a detached forward
//     warp) a defined, zero one.
//  2. Exact: the wrapper's gradients equal the library's backward called directly with the same
//     upstream gradients, bitwise (pins the argument slot order of each backward).
//
// Measured relative errors |dL - <g, dx>| / |<g, dx>| of part 1 (GCC 12, Release, x86-64, float32
// rounding of the outputs), against the tolerance kTolerance = 2e-2:
//   ForwardWarpFn             depth 2e-5, pose 3e-4 (paper); depth 1e-4, pose 4e-4 (reference)
//   InstanceReconstructionFn  source depth 7e-6, target depth 5e-4, ego pose 6e-4, warped image 1e-5,
//                             warped depth 8e-4, object pose 2e-3 (translation-only objects: the
//                             smallest directional derivative, 7e-4 of a 3e-3 |g|.|dx|)
//   ReconstructionLossFn      synthesized 6e-5, weight 8e-4;  GeometricLossFn 2e-4
//   SmoothnessLossFn          7e-5;  TranslationLossFn 2e-4;  HeightLossFn 7e-5
// A wrong slot or a missing term gives errors of order 1. Runtime about 1 s.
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
#include "ops.hpp"
#undef CHECK

#include <catch2/catch.hpp>

using namespace insta_dm::train;
using insta_dm::ForwardWarpInputs;
using insta_dm::ForwardWarpWorkspace;
using insta_dm::Index;
using insta_dm::InstanceReconstructionInputs;
using insta_dm::InstanceReconstructionWorkspace;
using insta_dm::LossWorkspace;
using insta_dm::ObjectMotion;
using insta_dm::Options;
using insta_dm::PhotometricForm;
using insta_dm::SmoothnessForm;
using insta_dm::TensorView;
using insta_dm::TranslationPriorInputs;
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

struct Scene {
  Tensor K = intrinsics();
  Tensor image_s, image_t, depth_s, depth_t, masks_s, masks_t;
  Tensor warped_image, warped_depth, warped_masks, background;
  // Stage A, P_{s->t}: about 0.15 px of shift (|rotation| ~ 0.009 rad at f = 14).
  Tensor pose_st = poses({{0.004f, -0.003f, 0.005f, 0.009f, 0.0085f, 0.001f},
                          {-0.003f, 0.004f, -0.004f, -0.0085f, -0.009f, -0.001f}});
  // Stage B, P^0_{t->s} and P^k_{t->s}: about 0.5 px of shift.
  Tensor ego_ts = poses({{0.004f, -0.003f, 0.005f, 0.031f, 0.030f, 0.001f},
                         {-0.003f, 0.004f, -0.004f, -0.030f, 0.031f, -0.001f}});
  Tensor object_ts = poses({{0.010f, 0.006f, -0.005f, -0.030f, -0.032f, 0.002f},
                            {-0.008f, 0.005f, 0.006f, 0.032f, -0.030f, -0.002f},
                            {0.007f, -0.006f, 0.004f, 0.031f, 0.029f, 0.001f},
                            {-0.006f, -0.007f, -0.006f, -0.029f, -0.031f, -0.001f}})
                         .view({B, N, 6});

  explicit Scene(std::uint64_t seed) {
    Rng rng(seed);
    image_s = rng.tensor({B, C, H, W}, 0.1, 0.9);
    image_t = rng.tensor({B, C, H, W}, 0.1, 0.9);
    warped_image = rng.tensor({B, C, H, W}, 0.1, 0.9);
    depth_t = smooth_depth(rng);
    depth_s = depth_t * 1.25f;       // the sampled source depth is ~1.25 Z: |a - b| / (a + b) ~ 0.11
    warped_depth = depth_t * 0.8f;   // and ~0.8 Z for the instances
    masks_t = box_masks(0);
    masks_s = box_masks(1);
    warped_masks = box_masks(1);
    background = 1.0f - torch::clamp(masks_t.sum(1, true) + warped_masks.sum(1, true), 0.0f, 1.0f);
  }
};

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

/// Directions with zero mean per image: they leave mean(D_b) unchanged.
Tensor zero_image_mean(const Tensor& v) { return v - v.mean({1, 2, 3}, true); }

// ------------------------------------------------------------------------------------------------
// The ops as functions of their inputs

Op forward_warp_op(OpState& st) {
  return [&st](const Inputs& x) {
    const ForwardWarped r = forward_warp(st, x[0], x[1], x[2], x[3], x[4]);
    return std::vector<Tensor>{r.image, r.depth, r.valid, r.masks, r.source_index};
  };
}

Inputs forward_warp_inputs(const Scene& s) { return {s.image_s, s.depth_s, s.pose_st, s.K, s.masks_s}; }

Op reconstruction_op(OpState& st) {
  return [&st](const Inputs& x) {
    const Reconstructed r = instance_reconstruction(st, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9]);
    return std::vector<Tensor>{r.image, r.valid, r.inconsistency, r.weight, r.propagated};
  };
}

Inputs reconstruction_inputs(const Scene& s) {
  return {s.image_s,      s.depth_s,      s.depth_t,      s.background, s.ego_ts,
          s.warped_image, s.warped_depth, s.warped_masks, s.object_ts,  s.K};
}

Inputs translation_inputs(const Scene& s, OpState& st) {
  // t^k = t_p^k + an offset of 0.05 to 0.3 of random sign: |t - t_p| is away from its kink.
  Tensor prior = torch::empty({B, N, 3});
  const Tensor zero = torch::zeros({B, N, 3});
  insta_dm::translation_prior_loss<float>({cview<3>(zero), cview<4>(s.depth_t), cview<4>(s.masks_t),
                                           cview<4>(s.warped_depth), cview<4>(s.warped_masks), cview<3>(s.K)},
                                          st.loss_ws, st.options, {view<3>(prior), {}});
  Rng rng(91);
  return {prior + rng.signed_tensor({B, N, 3}, 0.05, 0.3), s.depth_t, s.masks_t, s.warped_depth, s.warped_masks, s.K};
}

Op translation_op(OpState& st) {
  return [&st](const Inputs& x) {
    int64_t n = -1;
    const Tensor L = translation_loss(st, x[0], x[1], x[2], x[3], x[4], x[5], &n);
    return std::vector<Tensor>{L, torch::full({}, static_cast<float>(n))};
  };
}

Op height_op(OpState& st) {
  return [&st](const Inputs& x) {
    int64_t n = -1;
    const Tensor L = height_loss(st, x[0], x[1], x[2], x[3], &n);
    return std::vector<Tensor>{L, torch::full({}, static_cast<float>(n))};
  };
}

}  // namespace

// ------------------------------------------------------------------------------------------------
// 1. Central differences

TEST_CASE("ForwardWarpFn: depth and pose gradients match central differences; image, K, masks get none",
          "[ops]") {
  const Scene s(11);
  OpState st;
  GradCheck c{"forward_warp, paper (splat)", forward_warp_inputs(s), forward_warp_op(st), {0, 1}, {2, 3, 4},
              {{1, 4.0}, {2, 0.05}}, {}, {0, 3, 4}};
  check_gradients(c, 12);

  // The released code's way (inverse_resample, truncation, alpha 3), with the gradient kept: the
  // warped image depends on depth and pose too.
  st.options = Options::reference();
  st.options.detach_forward_warp = false;
  c.name = "forward_warp, reference, not detached";
  check_gradients(c, 13);

  // Detached (the released code): depth and pose get defined, zero gradients.
  st.options = Options::reference();
  c.name = "forward_warp, reference, detached";
  c.grads = {};
  c.zero = {1, 2};
  check_gradients(c, 14);
}

TEST_CASE("InstanceReconstructionFn: every differentiable input's gradient matches central differences",
          "[ops]") {
  const Scene s(21);
  OpState st;
  GradCheck c{"instance_reconstruction, paper",
              reconstruction_inputs(s),
              reconstruction_op(st),
              {0, 2, 3},
              {1, 4},
              {{1, 4.0}, {2, 4.0}, {4, 0.05}, {5, 1.0}, {6, 4.0}, {8, 0.05}},
              {},
              {0, 3, 7, 9}};
  check_gradients(c, 22);
  // Translation-only objects: their rotation follows the ego motion (0 gradient, no effect).
  st.options.object_motion = ObjectMotion::translation_only;
  c.name = "instance_reconstruction, translation-only objects";
  check_gradients(c, 23);
}

TEST_CASE("ReconstructionLossFn, GeometricLossFn, SmoothnessLossFn match central differences", "[ops]") {
  const Scene s(31);
  Rng rng(32);
  OpState st;
  // L_r: synthesized = target + a residual of 0.05 to 0.25 of random sign (|residual| away from 0).
  const Tensor residual = rng.signed_tensor({B, C, H, W}, 0.05, 0.25);
  const Tensor valid = (rng.tensor({B, 1, H, W}, 0, 1) >= 0.15f).to(torch::kFloat32);
  const Tensor weight = rng.tensor({B, 1, H, W}, 0.3, 1.0) * valid;
  GradCheck r{"reconstruction_loss, paper",
              {s.image_t, s.image_t + residual, weight, valid},
              [&st](const Inputs& x) { return std::vector<Tensor>{reconstruction_loss(st, x[0], x[1], x[2], x[3])}; },
              {0},
              {},
              {{1, 1.0}, {2, 1.0}},
              {},
              {0, 3}};
  check_gradients(r, 33);
  st.options.photometric = PhotometricForm::reference;
  r.name = "reconstruction_loss, reference";
  check_gradients(r, 34);

  GradCheck g{"geometric_loss",
              {rng.tensor({B, 1, H, W}, 0.0, 0.5), valid},
              [&st](const Inputs& x) { return std::vector<Tensor>{geometric_loss(st, x[0], x[1])}; },
              {0},
              {},
              {{0, 0.5}},
              {},
              {1}};
  check_gradients(g, 35);

  GradCheck sm{"smoothness_loss, paper",
               {s.depth_t, s.image_t},
               [&st](const Inputs& x) { return std::vector<Tensor>{smoothness_loss(st, x[0], x[1])}; },
               {0},
               {},
               {{0, 4.0}},
               {},
               {1}};
  check_gradients(sm, 36);
  st.options.smoothness = SmoothnessForm::reference;
  sm.name = "smoothness_loss, reference";
  check_gradients(sm, 37);
}

TEST_CASE("TranslationLossFn: translation (and depth when t_p is not constant) match central differences",
          "[ops]") {
  const Scene s(41);
  OpState st;
  GradCheck c{"translation_loss, constant prior",
              translation_inputs(s, st),
              translation_op(st),
              {0},
              {1},
              {{0, 0.3}},
              {1, 3},
              {2, 4, 5}};
  {
    torch::NoGradGuard ng;
    CHECK(c.op(c.inputs)[1].item<float>() == float(B * N));  // every instance valid
  }
  check_gradients(c, 42);
  st.options.translation_prior_constant = false;
  c.name = "translation_loss, prior through the depths";
  c.grads = {{0, 0.3}, {1, 4.0}, {3, 4.0}};
  c.zero = {};
  check_gradients(c, 43);
}

TEST_CASE("HeightLossFn: depth and height prior gradients match central differences", "[ops]") {
  const Scene s(51);
  OpState st;
  // p_h = 1.5: f_y p_h / h_k is ~5.4 for the 4-row boxes (above D_obj) and ~2.7 for the 8-row ones
  // (below): errors of both signs.
  const Tensor p_h = torch::full({}, 1.5f);
  st.options.height_detach_mean_depth = false;
  GradCheck c{"height_loss, mean depth not detached",
              {s.depth_t, s.masks_t, s.K, p_h},
              height_op(st),
              {0},
              {1},
              {{0, 4.0}, {3, 1.5}},
              {},
              {1, 2}};
  {
    torch::NoGradGuard ng;
    CHECK(c.op(c.inputs)[1].item<float>() == float(B * N));
  }
  check_gradients(c, 52);
  // Detached (the default): 1/mean(D_b) is a constant of the backward, so the depth is checked
  // along directions that keep mean(D_b).
  st.options.height_detach_mean_depth = true;
  c.name = "height_loss, mean depth detached";
  c.grads = {{0, 4.0, zero_image_mean}, {3, 1.5}};
  check_gradients(c, 53);
}

// ------------------------------------------------------------------------------------------------
// 2. The wrappers' gradients are the library's backward, slot for slot

TEST_CASE("ForwardWarpFn's gradients are forward_warp_backward's, bitwise", "[ops]") {
  const Scene s(61);
  for (const bool reference : {false, true}) {
    INFO((reference ? "reference, not detached" : "paper"));
    OpState st;
    if (reference) {
      st.options = Options::reference();
      st.options.detach_forward_warp = false;
    }
    Rng rng(62);
    const Tensor w_image = rng.tensor({B, C, H, W}, -1, 1), w_depth = rng.tensor({B, 1, H, W}, -1, 1);
    const Tensor depth = s.depth_s.clone().set_requires_grad(true), pose = s.pose_st.clone().set_requires_grad(true);
    const ForwardWarped r = forward_warp(st, s.image_s, depth, pose, s.K, s.masks_s);
    ((r.image * w_image).sum() + (r.depth * w_depth).sum()).backward();

    Tensor warped = torch::empty({B, C, H, W}), d = torch::empty({B, 1, H, W}), valid = torch::empty({B, 1, H, W}),
           masks = torch::empty({B, N, H, W}), idx = torch::empty({B, 1, H, W}, torch::kInt32);
    const ForwardWarpInputs<float> in{cview<4>(s.image_s), cview<4>(s.depth_s), cview<2>(s.pose_st), cview<3>(s.K),
                                      cview<4>(s.masks_s)};
    const TensorView<std::int32_t, 4> iv(idx.data_ptr<std::int32_t>(), {B, 1, H, W});
    ForwardWarpWorkspace<float> ws;
    insta_dm::forward_warp<float>(in, {view<4>(warped), view<4>(d), view<4>(valid), view<4>(masks), iv}, ws,
                                  st.options);
    Tensor g_depth = torch::empty({B, 1, H, W}), g_pose = torch::empty({B, 6});
    insta_dm::forward_warp_backward<float>(in, {view<4>(warped), view<4>(d), view<4>(valid), {}, iv},
                                           {cview<4>(w_image), cview<4>(w_depth)},
                                           {{}, view<4>(g_depth), view<2>(g_pose)}, ws, st.options);
    REQUIRE(depth.grad().defined());
    REQUIRE(pose.grad().defined());
    CHECK(torch::equal(depth.grad(), g_depth));
    CHECK(torch::equal(pose.grad(), g_pose));
    CHECK(g_depth.abs().sum().item<double>() > 0);
    CHECK(g_pose.abs().sum().item<double>() > 0);
  }
}

TEST_CASE("InstanceReconstructionFn's gradients are instance_reconstruction_backward's, bitwise", "[ops]") {
  const Scene s(71);
  OpState st;
  Rng rng(72);
  const Tensor w_rec = rng.tensor({B, C, H, W}, -1, 1), w_inc = rng.tensor({B, 1, H, W}, -1, 1),
               w_weight = rng.tensor({B, 1, H, W}, -1, 1);
  Inputs x = reconstruction_inputs(s);
  for (Tensor& t : x) t = t.detach().clone().set_requires_grad(true);
  const Reconstructed r = instance_reconstruction(st, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9]);
  ((r.image * w_rec).sum() + (r.inconsistency * w_inc).sum() + (r.weight * w_weight).sum()).backward();

  auto d = [](const Tensor& t) { return t.detach(); };
  const InstanceReconstructionInputs<float> in{cview<4>(d(x[0])), cview<4>(d(x[1])), cview<4>(d(x[2])),
                                               cview<4>(d(x[3])), cview<2>(d(x[4])), cview<4>(d(x[5])),
                                               cview<4>(d(x[6])), cview<4>(d(x[7])), cview<3>(d(x[8])),
                                               cview<3>(d(x[9]))};
  Tensor g_sd = torch::empty({B, 1, H, W}), g_td = torch::empty({B, 1, H, W}), g_ego = torch::empty({B, 6}),
         g_wi = torch::empty({B, C, H, W}), g_wd = torch::empty({B, 1, H, W}), g_obj = torch::empty({B, N, 6});
  InstanceReconstructionWorkspace ws;
  insta_dm::instance_reconstruction_backward<float>(
      in, {cview<4>(w_rec), cview<4>(w_inc), cview<4>(w_weight)},
      {{}, view<4>(g_sd), view<4>(g_td), view<2>(g_ego), view<4>(g_wi), view<4>(g_wd), view<3>(g_obj)}, ws,
      st.options);
  const std::vector<std::pair<int, Tensor>> expected = {{1, g_sd}, {2, g_td}, {4, g_ego},
                                                         {5, g_wi}, {6, g_wd}, {8, g_obj}};
  for (const auto& [i, g] : expected) {
    INFO("input " << i);
    REQUIRE(x[static_cast<std::size_t>(i)].grad().defined());
    CHECK(torch::equal(x[static_cast<std::size_t>(i)].grad(), g));
    CHECK(g.abs().sum().item<double>() > 0);
  }
  for (int i : {0, 3, 7, 9}) {
    INFO("input " << i);
    CHECK_FALSE(x[static_cast<std::size_t>(i)].grad().defined());
  }
}

TEST_CASE("TranslationLossFn's gradients are translation_prior_loss_backward's, bitwise", "[ops]") {
  const Scene s(81);
  OpState st;
  st.options.translation_prior_constant = false;
  Inputs x = translation_inputs(s, st);
  for (Tensor& t : x) t = t.detach().clone().set_requires_grad(true);
  const float w = 0.7f;
  (translation_loss(st, x[0], x[1], x[2], x[3], x[4], x[5], nullptr) * w).backward();

  auto d = [](const Tensor& t) { return t.detach(); };
  const TranslationPriorInputs<float> in{cview<3>(d(x[0])), cview<4>(d(x[1])), cview<4>(d(x[2])),
                                         cview<4>(d(x[3])), cview<4>(d(x[4])), cview<3>(d(x[5]))};
  Tensor g_t = torch::empty({B, N, 3}), g_dt = torch::empty({B, 1, H, W}), g_dw = torch::empty({B, 1, H, W});
  LossWorkspace<float> ws;
  insta_dm::translation_prior_loss_backward<float>(in, w, {view<3>(g_t), view<4>(g_dt), view<4>(g_dw)}, ws,
                                                   st.options);
  CHECK(torch::equal(x[0].grad(), g_t));
  CHECK(torch::equal(x[1].grad(), g_dt));
  CHECK(torch::equal(x[3].grad(), g_dw));
  for (int i : {2, 4, 5}) CHECK_FALSE(x[static_cast<std::size_t>(i)].grad().defined());
}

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
