// examples/train/ops.cpp: see ops.hpp.
#include "ops.hpp"

#include <insta_dm/masks.hpp>
#include <insta_dm/se3.hpp>

namespace insta_dm::train {

using torch::Tensor;
using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

namespace {

template <int N>
TensorView<float, N> view(const Tensor& t) {
  TORCH_CHECK(t.dim() == N, "insta_dm op: expected a ", N, "-d tensor, got ", t.sizes());
  TORCH_CHECK(t.scalar_type() == torch::kFloat32, "insta_dm op: expected float32, got ", t.scalar_type());
  std::array<Index, N> sh{}, st{};
  for (int d = 0; d < N; ++d) {
    sh[d] = t.size(d);
    st[d] = t.stride(d);
  }
  return TensorView<float, N>(t.numel() > 0 ? t.data_ptr<float>() : nullptr, sh, st);
}

template <int N>
TensorView<const float, N> cview(const Tensor& t) {
  return view<N>(t);
}

/// A defined upstream gradient as a contiguous view, or an undefined view.
template <int N>
TensorView<const float, N> grad_view(const Tensor& g, Tensor& keep) {
  if (!g.defined()) return {};
  keep = g.contiguous();
  return view<N>(keep);
}

Tensor prep(const Tensor& t) { return t.to(torch::kFloat32).contiguous(); }

OpState* state_of(AutogradContext* ctx) {
  return reinterpret_cast<OpState*>(static_cast<std::intptr_t>(ctx->saved_data["state"].toInt()));
}

void keep_state(AutogradContext* ctx, OpState* st) {
  ctx->saved_data["state"] = static_cast<int64_t>(reinterpret_cast<std::intptr_t>(st));
  ctx->set_materialize_grads(false);
}

Tensor scalar(double v) { return torch::full({}, static_cast<float>(v)); }

// ------------------------------------------------------------------------------------------------

struct ForwardWarpFn : torch::autograd::Function<ForwardWarpFn> {
  static variable_list forward(AutogradContext* ctx, OpState* st, Tensor image, Tensor depth, Tensor pose, Tensor K,
                               Tensor masks) {
    image = prep(image);
    depth = prep(depth);
    pose = prep(pose);
    K = prep(K);
    masks = prep(masks);
    const int64_t B = image.size(0), C = image.size(1), H = image.size(2), W = image.size(3), N = masks.size(1);
    Tensor warped = torch::empty({B, C, H, W}), d = torch::empty({B, 1, H, W}), valid = torch::empty({B, 1, H, W});
    Tensor mw = torch::zeros({B, N, H, W}), idx = torch::empty({B, 1, H, W}, torch::kInt32);
    ForwardWarpInputs<float> in{cview<4>(image), cview<4>(depth), cview<2>(pose), cview<3>(K),
                                N > 0 ? cview<4>(masks) : TensorView<const float, 4>()};
    const TensorView<std::int32_t, 4> iv(idx.data_ptr<std::int32_t>(), {B, 1, H, W});
    ForwardWarpOutputs<float> out{view<4>(warped), view<4>(d), view<4>(valid),
                                  N > 0 ? view<4>(mw) : TensorView<float, 4>(), iv};
    insta_dm::forward_warp<float>(in, out, st->forward_ws, st->options);
    if (N > 0) round_masks<float>(view<4>(mw), st->options.mask_rounding);
    keep_state(ctx, st);
    ctx->save_for_backward({image, depth, pose, K, masks, warped, d, valid, idx});
    ctx->mark_non_differentiable({valid, mw, idx});
    return {warped, d, valid, mw, idx};
  }

  static variable_list backward(AutogradContext* ctx, variable_list g) {
    OpState* st = state_of(ctx);
    const auto s = ctx->get_saved_variables();
    const Tensor &image = s[0], &depth = s[1], &pose = s[2], &K = s[3], &masks = s[4], &warped = s[5], &d = s[6],
                 &valid = s[7], &idx = s[8];
    if (!g[0].defined() && !g[1].defined()) return {Tensor(), Tensor(), Tensor(), Tensor(), Tensor(), Tensor()};
    const int64_t B = image.size(0), H = image.size(2), W = image.size(3), N = masks.size(1);
    Tensor keep0, keep1;
    Tensor g_depth = torch::empty_like(depth), g_pose = torch::empty_like(pose);
    ForwardWarpInputs<float> in{cview<4>(image), cview<4>(depth), cview<2>(pose), cview<3>(K),
                                N > 0 ? cview<4>(masks) : TensorView<const float, 4>()};
    const TensorView<std::int32_t, 4> iv(idx.data_ptr<std::int32_t>(), {B, 1, H, W});
    ForwardWarpOutputs<float> out{view<4>(warped), view<4>(d), view<4>(valid), {}, iv};
    insta_dm::forward_warp_backward<float>(in, out, {grad_view<4>(g[0], keep0), grad_view<4>(g[1], keep1)},
                                           {{}, view<4>(g_depth), view<2>(g_pose)}, st->forward_ws, st->options);
    return {Tensor(), Tensor(), g_depth, g_pose, Tensor(), Tensor()};
  }
};

struct InstanceReconstructionFn : torch::autograd::Function<InstanceReconstructionFn> {
  static InstanceReconstructionInputs<float> inputs(const variable_list& v) {
    return {cview<4>(v[0]), cview<4>(v[1]), cview<4>(v[2]), cview<4>(v[3]), cview<2>(v[4]),
            cview<4>(v[5]), cview<4>(v[6]), cview<4>(v[7]), cview<3>(v[8]), cview<3>(v[9])};
  }

  static variable_list forward(AutogradContext* ctx, OpState* st, Tensor source_image, Tensor source_depth,
                               Tensor target_depth, Tensor background, Tensor ego_pose, Tensor warped_image,
                               Tensor warped_depth, Tensor warped_masks, Tensor object_pose, Tensor K) {
    variable_list v = {prep(source_image), prep(source_depth), prep(target_depth), prep(background),
                       prep(ego_pose),     prep(warped_image), prep(warped_depth), prep(warped_masks),
                       prep(object_pose),  prep(K)};
    // The instance images share one stencil for mask and image: give them the same layout.
    const int64_t B = v[0].size(0), C = v[0].size(1), H = v[0].size(2), W = v[0].size(3), N = v[7].size(1);
    Tensor rec = torch::empty({B, C, H, W}), valid = torch::empty({B, 1, H, W}), inc = torch::empty({B, 1, H, W}),
           weight = torch::empty({B, 1, H, W}), prop = torch::zeros({B, N, H, W});
    insta_dm::instance_reconstruction<float>(
        inputs(v), {view<4>(rec), view<4>(valid), view<4>(inc), view<4>(weight), view<4>(prop)}, st->options);
    keep_state(ctx, st);
    ctx->save_for_backward(v);
    ctx->mark_non_differentiable({valid, prop});
    return {rec, valid, inc, weight, prop};
  }

  static variable_list backward(AutogradContext* ctx, variable_list g) {
    OpState* st = state_of(ctx);
    const auto v = ctx->get_saved_variables();
    const int n_args = 11;
    if (!g[0].defined() && !g[2].defined() && !g[3].defined()) return variable_list(n_args);
    Tensor k0, k2, k3;
    Tensor g_sd = torch::empty_like(v[1]), g_td = torch::empty_like(v[2]), g_ego = torch::empty_like(v[4]),
           g_wi = torch::empty_like(v[5]), g_wd = torch::empty_like(v[6]), g_obj = torch::empty_like(v[8]);
    insta_dm::instance_reconstruction_backward<float>(
        inputs(v), {grad_view<4>(g[0], k0), grad_view<4>(g[2], k2), grad_view<4>(g[3], k3)},
        {{}, view<4>(g_sd), view<4>(g_td), view<2>(g_ego), view<4>(g_wi), view<4>(g_wd), view<3>(g_obj)},
        st->reconstruction_ws, st->options);
    return {Tensor(), Tensor(), g_sd, g_td, Tensor(), g_ego, g_wi, g_wd, Tensor(), g_obj, Tensor()};
  }
};

// ------------------------------------------------------------------------------------------------
// Losses

struct ReconstructionLossFn : torch::autograd::Function<ReconstructionLossFn> {
  static Tensor forward(AutogradContext* ctx, OpState* st, Tensor target, Tensor synthesized, Tensor weight,
                        Tensor valid) {
    target = prep(target);
    synthesized = prep(synthesized);
    weight = prep(weight);
    valid = prep(valid);
    const double L = insta_dm::reconstruction_loss<float>(
        {cview<4>(target), cview<4>(synthesized), cview<4>(weight), cview<4>(valid)}, st->loss_ws, st->options);
    keep_state(ctx, st);
    ctx->save_for_backward({target, synthesized, weight, valid});
    return scalar(L);
  }
  static variable_list backward(AutogradContext* ctx, variable_list g) {
    if (!g[0].defined()) return variable_list(5);
    OpState* st = state_of(ctx);
    const auto v = ctx->get_saved_variables();
    Tensor g_syn = torch::empty_like(v[1]), g_w = torch::empty_like(v[2]);
    insta_dm::reconstruction_loss_backward<float>({cview<4>(v[0]), cview<4>(v[1]), cview<4>(v[2]), cview<4>(v[3])},
                                                  g[0].item<float>(), {{}, view<4>(g_syn), view<4>(g_w)}, st->loss_ws,
                                                  st->options);
    return {Tensor(), Tensor(), g_syn, g_w, Tensor()};
  }
};

struct GeometricLossFn : torch::autograd::Function<GeometricLossFn> {
  static Tensor forward(AutogradContext* ctx, OpState* st, Tensor ddiff, Tensor valid) {
    ddiff = prep(ddiff);
    valid = prep(valid);
    const double L = insta_dm::geometric_consistency_loss<float>(cview<4>(ddiff), cview<4>(valid), st->loss_ws);
    keep_state(ctx, st);
    ctx->save_for_backward({ddiff, valid});
    return scalar(L);
  }
  static variable_list backward(AutogradContext* ctx, variable_list g) {
    if (!g[0].defined()) return variable_list(3);
    OpState* st = state_of(ctx);
    const auto v = ctx->get_saved_variables();
    Tensor gd = torch::empty_like(v[0]);
    insta_dm::geometric_consistency_loss_backward<float>(cview<4>(v[0]), cview<4>(v[1]), g[0].item<float>(),
                                                         view<4>(gd), st->loss_ws);
    return {Tensor(), gd, Tensor()};
  }
};

struct SmoothnessLossFn : torch::autograd::Function<SmoothnessLossFn> {
  static Tensor forward(AutogradContext* ctx, OpState* st, Tensor depth, Tensor image) {
    depth = prep(depth);
    image = prep(image);
    const double L = insta_dm::smoothness_loss<float>(cview<4>(depth), cview<4>(image), st->loss_ws, st->options);
    keep_state(ctx, st);
    ctx->save_for_backward({depth, image});
    return scalar(L);
  }
  static variable_list backward(AutogradContext* ctx, variable_list g) {
    if (!g[0].defined()) return variable_list(3);
    OpState* st = state_of(ctx);
    const auto v = ctx->get_saved_variables();
    Tensor gd = torch::empty_like(v[0]);
    insta_dm::smoothness_loss_backward<float>(cview<4>(v[0]), cview<4>(v[1]), g[0].item<float>(), view<4>(gd),
                                              st->loss_ws, st->options);
    return {Tensor(), gd, Tensor()};
  }
};

struct TranslationLossFn : torch::autograd::Function<TranslationLossFn> {
  static TranslationPriorInputs<float> inputs(const variable_list& v) {
    return {cview<3>(v[0]), cview<4>(v[1]), cview<4>(v[2]), cview<4>(v[3]), cview<4>(v[4]), cview<3>(v[5])};
  }
  static variable_list forward(AutogradContext* ctx, OpState* st, Tensor translation, Tensor target_depth,
                               Tensor target_masks, Tensor warped_depth, Tensor warped_masks, Tensor K) {
    variable_list v = {prep(translation), prep(target_depth), prep(target_masks),
                       prep(warped_depth), prep(warped_masks), prep(K)};
    const int64_t B = v[0].size(0), N = v[0].size(1);
    Tensor valid = torch::zeros({B, N});
    const double L =
        insta_dm::translation_prior_loss<float>(inputs(v), st->loss_ws, st->options, {{}, view<2>(valid)});
    keep_state(ctx, st);
    ctx->save_for_backward(v);
    Tensor count = valid.sum();
    ctx->mark_non_differentiable({count});
    return {scalar(L), count};
  }
  static variable_list backward(AutogradContext* ctx, variable_list g) {
    if (!g[0].defined()) return variable_list(7);
    OpState* st = state_of(ctx);
    const auto v = ctx->get_saved_variables();
    Tensor gt = torch::empty_like(v[0]), gdt = torch::empty_like(v[1]), gdw = torch::empty_like(v[3]);
    insta_dm::translation_prior_loss_backward<float>(inputs(v), g[0].item<float>(),
                                                     {view<3>(gt), view<4>(gdt), view<4>(gdw)}, st->loss_ws,
                                                     st->options);
    return {Tensor(), gt, gdt, Tensor(), gdw, Tensor(), Tensor()};
  }
};

struct HeightLossFn : torch::autograd::Function<HeightLossFn> {
  static HeightLossInputs<float> inputs(const variable_list& v, const OpState*) {
    return {cview<4>(v[0]), cview<4>(v[1]), cview<3>(v[2]), v[3].item<float>()};
  }
  static variable_list forward(AutogradContext* ctx, OpState* st, Tensor depth, Tensor masks, Tensor K,
                               Tensor height_prior) {
    variable_list v = {prep(depth), prep(masks), prep(K), prep(height_prior)};
    const int64_t B = v[1].size(0), N = v[1].size(1);
    Tensor valid = torch::zeros({B, N});
    const double L = insta_dm::height_loss<float>(inputs(v, st), st->loss_ws, st->options, {view<2>(valid), {}});
    keep_state(ctx, st);
    ctx->save_for_backward(v);
    Tensor count = valid.sum();
    ctx->mark_non_differentiable({count});
    return {scalar(L), count};
  }
  static variable_list backward(AutogradContext* ctx, variable_list g) {
    if (!g[0].defined()) return variable_list(5);
    OpState* st = state_of(ctx);
    const auto v = ctx->get_saved_variables();
    Tensor gd = torch::empty_like(v[0]);
    float gp = 0;
    insta_dm::height_loss_backward<float>(inputs(v, st), g[0].item<float>(), {view<4>(gd), &gp}, st->loss_ws,
                                          st->options);
    return {Tensor(), gd, Tensor(), Tensor(), torch::full_like(v[3], gp)};
  }
};

// ------------------------------------------------------------------------------------------------

/// The inverse motion of each row of (M, 6) poses (insta_dm::pose_inverse, in double).
struct PoseInverseFn : torch::autograd::Function<PoseInverseFn> {
  static variable_list forward(AutogradContext* ctx, Tensor pose) {
    TORCH_CHECK(pose.dim() == 2 && pose.size(1) == 6, "pose_inverse: expected poses (M, 6), got ", pose.sizes());
    const Tensor p = pose.to(torch::kFloat64).contiguous();
    const int64_t M = p.size(0);
    Tensor inv = torch::empty({M, 6}, torch::kFloat64), jac = torch::empty({M, 6, 6}, torch::kFloat64);
    const double* in = p.data_ptr<double>();
    double* out = inv.data_ptr<double>();
    double* J = jac.data_ptr<double>();
    for (int64_t m = 0; m < M; ++m) {
      Eigen::Matrix<double, 6, 6> Jm;
      const Vector6<double> xi = Eigen::Map<const Vector6<double>>(in + 6 * m);
      Eigen::Map<Vector6<double>>(out + 6 * m) = insta_dm::pose_inverse<double>(xi, Jm);
      Eigen::Map<Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>(J + 36 * m) = Jm;
    }
    ctx->save_for_backward({jac});
    return {inv.to(pose.scalar_type())};
  }

  static variable_list backward(AutogradContext* ctx, variable_list g) {
    const Tensor jac = ctx->get_saved_variables()[0];  // (M, 6, 6): d inverse / d pose
    const Tensor gi = g[0].to(torch::kFloat64).unsqueeze(1);  // (M, 1, 6)
    return {torch::bmm(gi, jac).squeeze(1).to(g[0].scalar_type())};
  }
};

}  // namespace

// ------------------------------------------------------------------------------------------------

ForwardWarped forward_warp(OpState& state, const Tensor& image, const Tensor& depth, const Tensor& pose,
                           const Tensor& K, const Tensor& masks) {
  auto r = ForwardWarpFn::apply(&state, image, depth, pose, K, masks);
  return {r[0], r[1], r[2], r[3], r[4]};
}

Reconstructed instance_reconstruction(OpState& state, const Tensor& source_image, const Tensor& source_depth,
                                      const Tensor& target_depth, const Tensor& background, const Tensor& ego_pose_ts,
                                      const Tensor& warped_image, const Tensor& warped_depth,
                                      const Tensor& warped_masks, const Tensor& object_pose_ts, const Tensor& K) {
  auto r = InstanceReconstructionFn::apply(&state, source_image, source_depth, target_depth, background, ego_pose_ts,
                                           warped_image, warped_depth, warped_masks, object_pose_ts, K);
  return {r[0], r[1], r[2], r[3], r[4]};
}

Tensor background_mask(const Tensor& masks_1, const Tensor& masks_2) {
  torch::NoGradGuard ng;
  const Tensor a = prep(masks_1.detach()), b = prep(masks_2.detach());
  Tensor bg = torch::empty({a.size(0), 1, a.size(2), a.size(3)});
  insta_dm::background_mask<float>(cview<4>(a), cview<4>(b), view<4>(bg));
  return bg;
}

Tensor inverse_warp_image(OpState& state, const Tensor& image, const Tensor& depth, const Tensor& pose_ts,
                          const Tensor& K) {
  torch::NoGradGuard ng;
  const Tensor i = prep(image.detach()), d = prep(depth.detach()), p = prep(pose_ts.detach()), k = prep(K.detach());
  Tensor out = torch::empty_like(i);
  insta_dm::inverse_warp<float>({cview<4>(i), cview<4>(d), cview<2>(p), cview<3>(k), {}}, {view<4>(out), {}, {}, {}},
                                state.options);
  return out;
}

Tensor pose_inverse(const Tensor& pose) { return PoseInverseFn::apply(pose)[0]; }

Tensor pose_compose(const Tensor& bc, const Tensor& ab) {
  TORCH_CHECK(bc.dim() == 2 && bc.size(1) == 6 && ab.sizes() == bc.sizes(),
              "pose_compose: expected two (M, 6) pose tensors of the same shape, got ", bc.sizes(), " and ", ab.sizes());
  const Tensor a = bc.detach().to(torch::kFloat64).contiguous(), b = ab.detach().to(torch::kFloat64).contiguous();
  Tensor out = torch::empty_like(a);
  for (int64_t m = 0; m < a.size(0); ++m)
    Eigen::Map<Vector6<double>>(out.data_ptr<double>() + 6 * m) = insta_dm::pose_compose<double>(
        Eigen::Map<const Vector6<double>>(a.data_ptr<double>() + 6 * m), Eigen::Map<const Vector6<double>>(b.data_ptr<double>() + 6 * m));
  return out.to(bc.scalar_type());
}

Tensor reconstruction_loss(OpState& state, const Tensor& target, const Tensor& synthesized, const Tensor& weight,
                           const Tensor& valid) {
  return ReconstructionLossFn::apply(&state, target, synthesized, weight, valid);
}

Tensor geometric_loss(OpState& state, const Tensor& inconsistency, const Tensor& valid) {
  return GeometricLossFn::apply(&state, inconsistency, valid);
}

Tensor smoothness_loss(OpState& state, const Tensor& depth, const Tensor& image) {
  return SmoothnessLossFn::apply(&state, depth, image);
}

Tensor translation_loss(OpState& state, const Tensor& translation, const Tensor& target_depth,
                        const Tensor& target_masks, const Tensor& warped_depth, const Tensor& warped_masks,
                        const Tensor& K, int64_t* valid_count) {
  auto r = TranslationLossFn::apply(&state, translation, target_depth, target_masks, warped_depth, warped_masks, K);
  if (valid_count) *valid_count = static_cast<int64_t>(r[1].item<float>());
  return r[0];
}

Tensor height_loss(OpState& state, const Tensor& depth, const Tensor& masks, const Tensor& K,
                   const Tensor& height_prior, int64_t* valid_count) {
  auto r = HeightLossFn::apply(&state, depth, masks, K, height_prior);
  if (valid_count) *valid_count = static_cast<int64_t>(r[1].item<float>());
  return r[0];
}

}  // namespace insta_dm::train
