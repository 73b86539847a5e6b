// examples/train/objective_fn.cpp: see objective_fn.hpp.
#include "objective_fn.hpp"

#include "views.hpp"

namespace insta_dm::train {

using torch::Tensor;
using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

namespace {

TorchObjective* objective_of(AutogradContext* ctx) {
  return reinterpret_cast<TorchObjective*>(static_cast<std::intptr_t>(ctx->saved_data["objective"].toInt()));
}

void keep(AutogradContext* ctx, TorchObjective* o) {
  ctx->saved_data["objective"] = static_cast<int64_t>(reinterpret_cast<std::intptr_t>(o));
  ctx->set_materialize_grads(false);
}

/// Slice i (B, C, H, W) of a contiguous (M B, C, H, W) or (M, B, C, H, W) buffer.
template <class T>
TensorView<T, 4> slice4(T* base, Index i, Index B, Index C, Index H, Index W) {
  return TensorView<T, 4>(base + i * B * C * H * W, {B, C, H, W});
}

std::vector<TensorView<float, 4>> slices(const Tensor& t, Index M, Index B, Index C, Index H, Index W) {
  std::vector<TensorView<float, 4>> v;
  for (Index i = 0; i < M; ++i) v.push_back(slice4(t.data_ptr<float>(), i, B, C, H, W));
  return v;
}

std::vector<TensorView<const float, 4>> cslices(const Tensor& t, Index M, Index B, Index C, Index H, Index W) {
  std::vector<TensorView<const float, 4>> v;
  for (Index i = 0; i < M; ++i) v.push_back(slice4<const float>(t.data_ptr<float>(), i, B, C, H, W));
  return v;
}

std::vector<TensorView<float, 2>> pose_slices(const Tensor& t, Index D, Index B) {
  std::vector<TensorView<float, 2>> v;
  for (Index d = 0; d < D; ++d) v.push_back(TensorView<float, 2>(t.data_ptr<float>() + d * B * 6, {B, 6}));
  return v;
}

struct Dims {
  Index F, D, B, C, H, W;
};

Dims dims_of(const TorchObjective& o) {
  const auto& in = o.engine.synthesis().inputs();
  return {o.engine.config().scheme.frames, o.engine.config().scheme.size(), in.image[0].size(0),
          in.image[0].size(1), in.image[0].size(2), in.image[0].size(3)};
}

// Stage A: (depth, ego) -> (warped image, warped depth).
struct WarpFn : torch::autograd::Function<WarpFn> {
  static variable_list forward(AutogradContext* ctx, TorchObjective* o, Tensor depth, Tensor ego) {
    (void)depth;
    (void)ego;  // o->depth_, o->ego_ hold their data (TorchObjective::warp)
    const Dims n = dims_of(*o);
    Tensor image = torch::empty({n.D, n.B, n.C, n.H, n.W}), wd = torch::empty({n.D, n.B, 1, n.H, n.W});
    for (Index d = 0; d < n.D; ++d) {
      const auto& S = o->engine.synthesis().direction(static_cast<int>(d));
      std::copy(S.warped_image.data(), S.warped_image.data() + n.B * n.C * n.H * n.W,
                image.data_ptr<float>() + d * n.B * n.C * n.H * n.W);
      std::copy(S.warped_depth.data(), S.warped_depth.data() + n.B * n.H * n.W, wd.data_ptr<float>() + d * n.B * n.H * n.W);
    }
    keep(ctx, o);
    return {image, wd};
  }

  static variable_list backward(AutogradContext* ctx, variable_list g) {
    TorchObjective* o = objective_of(ctx);
    const Dims n = dims_of(*o);
    if (!g[0].defined() && !g[1].defined()) return {Tensor(), Tensor(), Tensor()};
    const Tensor gi = g[0].defined() ? g[0].contiguous() : torch::zeros({n.D, n.B, n.C, n.H, n.W});
    const Tensor gw = g[1].defined() ? g[1].contiguous() : torch::zeros({n.D, n.B, 1, n.H, n.W});
    Tensor g_depth = torch::empty({n.F * n.B, 1, n.H, n.W}), g_ego = torch::empty({n.D, n.B, 6});
    o->engine.warp_backward(cslices(gi, n.D, n.B, n.C, n.H, n.W), cslices(gw, n.D, n.B, 1, n.H, n.W),
                            slices(g_depth, n.F, n.B, 1, n.H, n.W), pose_slices(g_ego, n.D, n.B));
    return {Tensor(), g_depth, g_ego};
  }
};

// The Obj-PoseNet inputs: warped image -> (first, second).
struct ObjectInputsFn : torch::autograd::Function<ObjectInputsFn> {
  static variable_list forward(AutogradContext* ctx, TorchObjective* o, Tensor warped_image) {
    (void)warped_image;  // the engine's own copy of it is read
    const Dims n = dims_of(*o);
    const Index total = o->engine.instances().total();
    Tensor a = torch::empty({total, n.C, n.H, n.W}), b = torch::empty({total, n.C, n.H, n.W});
    o->engine.object_inputs(view<4>(a), view<4>(b));
    keep(ctx, o);
    return {a, b};
  }

  static variable_list backward(AutogradContext* ctx, variable_list g) {
    TorchObjective* o = objective_of(ctx);
    const Dims n = dims_of(*o);
    Tensor k0, k1, gi = torch::empty({n.D, n.B, n.C, n.H, n.W});
    o->engine.object_inputs_backward(grad_view<4>(g[0], k0), grad_view<4>(g[1], k1), slices(gi, n.D, n.B, n.C, n.H, n.W));
    return {Tensor(), gi};
  }
};

// Stage B: (depth, ego, warped image, warped depth, motion, p_h) -> L.
struct EvaluateFn : torch::autograd::Function<EvaluateFn> {
  static variable_list forward(AutogradContext* ctx, TorchObjective* o, Tensor depth, Tensor ego, Tensor warped_image,
                               Tensor warped_depth, Tensor motion, Tensor height_prior) {
    (void)depth;
    (void)ego;
    (void)warped_image;
    (void)warped_depth;  // stage B reads the engine's copies
    const Tensor m = prep(motion);
    o->terms_ = o->engine.evaluate(cview<2>(m), height_prior.item<float>());
    ctx->saved_data["motion"] = m;
    keep(ctx, o);
    return {torch::full({}, static_cast<float>(o->terms_.total))};
  }

  static variable_list backward(AutogradContext* ctx, variable_list g) {
    TorchObjective* o = objective_of(ctx);
    const Dims n = dims_of(*o);
    const Index total = o->engine.instances().total();
    if (!g[0].defined()) return variable_list(7);
    Tensor g_depth = torch::empty({n.F * n.B, 1, n.H, n.W}), g_ego = torch::empty({n.D, n.B, 6}),
           g_wi = torch::empty({n.D, n.B, n.C, n.H, n.W}), g_wd = torch::empty({n.D, n.B, 1, n.H, n.W}),
           g_motion = torch::empty({total, 6});
    float g_ph = 0;
    ObjectiveGrads<float> G;
    G.depth = slices(g_depth, n.F, n.B, 1, n.H, n.W);
    G.ego_pose = pose_slices(g_ego, n.D, n.B);
    G.object_motion = view<2>(g_motion);
    G.height_prior = &g_ph;
    G.warped_image = slices(g_wi, n.D, n.B, n.C, n.H, n.W);
    G.warped_depth = slices(g_wd, n.D, n.B, 1, n.H, n.W);
    o->engine.backward(G, g[0].item<float>());
    return {Tensor(), g_depth, g_ego, g_wi, g_wd, g_motion, torch::full({}, g_ph)};
  }
};

}  // namespace

TorchObjective::Warped TorchObjective::warp(const std::vector<Tensor>& images, const std::vector<Tensor>& masks,
                                            const Tensor& K, const Tensor& depth, const Tensor& ego) {
  const Index F = engine.config().scheme.frames, D = engine.config().scheme.size();
  TORCH_CHECK(static_cast<Index>(images.size()) == F && static_cast<Index>(masks.size()) == F,
              "TorchObjective::warp: expected ", F, " images and masks, got ", images.size(), " and ", masks.size());
  images_.clear();
  masks_.clear();
  for (Index f = 0; f < F; ++f) {
    images_.push_back(prep(images[static_cast<std::size_t>(f)]));
    masks_.push_back(prep(masks[static_cast<std::size_t>(f)]));
  }
  const Index B = images_[0].size(0), H = images_[0].size(2), W = images_[0].size(3);
  TORCH_CHECK(depth.dim() == 4 && depth.size(0) == F * B, "TorchObjective::warp: depth must be (", F * B, ", 1, H, W), got ",
              depth.sizes());
  TORCH_CHECK(ego.dim() == 3 && ego.size(0) == D && ego.size(1) == B && ego.size(2) == 6,
              "TorchObjective::warp: ego must be (", D, ", ", B, ", 6), got ", ego.sizes());
  K_ = prep(K);
  depth_ = prep(depth);
  ego_ = prep(ego);
  SampleInputs<float> in;
  for (Index f = 0; f < F; ++f) {
    in.image.push_back(cview<4>(images_[static_cast<std::size_t>(f)]));
    in.masks.push_back(cview<4>(masks_[static_cast<std::size_t>(f)]));
    in.depth.push_back(TensorView<const float, 4>(depth_.data_ptr<float>() + f * B * H * W, {B, 1, H, W}));
  }
  for (Index d = 0; d < D; ++d) in.ego_pose.push_back(TensorView<const float, 2>(ego_.data_ptr<float>() + d * B * 6, {B, 6}));
  in.K = cview<3>(K_);
  engine.warp(in);
  const variable_list out = WarpFn::apply(this, depth, ego);
  return {out[0], out[1]};
}

std::pair<Tensor, Tensor> TorchObjective::object_inputs(const Warped& warped) {
  const variable_list out = ObjectInputsFn::apply(this, warped.image);
  return {out[0], out[1]};
}

Tensor TorchObjective::evaluate(const Tensor& depth, const Tensor& ego, const Warped& warped, const Tensor& motion,
                                const Tensor& height_prior) {
  return EvaluateFn::apply(this, depth, ego, warped.image, warped.depth, motion, height_prior)[0];
}

Tensor TorchObjective::object_pose() const {
  const Index D = engine.config().scheme.size();
  const Index B = engine.instances().batch / std::max<Index>(D, 1), N = engine.instances().slots;
  Tensor out = torch::zeros({D, B, N, 6});
  auto a = out.accessor<float, 4>();
  for (Index d = 0; d < D; ++d) {
    const auto v = engine.object_pose(static_cast<int>(d));
    for (Index b = 0; b < B; ++b)
      for (Index k = 0; k < N; ++k)
        for (int j = 0; j < 6; ++j) a[d][b][k][j] = v(b, k, j);
  }
  return out;
}

Tensor TorchObjective::instance_valid() const {
  const InstanceBatch& ib = engine.instances();
  const Index D = engine.config().scheme.size(), B = ib.batch / std::max<Index>(D, 1);
  Tensor out = torch::zeros({D, B, ib.slots}, torch::kBool);
  auto a = out.accessor<bool, 3>();
  for (Index i = 0; i < ib.total(); ++i) {
    const Index img = ib.image[static_cast<std::size_t>(i)];
    a[img / B][img % B][ib.slot[static_cast<std::size_t>(i)]] = true;
  }
  return out;
}

}  // namespace insta_dm::train
