// examples/train/step.cpp: see step.hpp.
#include "step.hpp"

#include "ops.hpp"

namespace insta_dm::train {

using torch::Tensor;

ModelImpl::ModelImpl(const std::string& disparity, double height_prior_init) {
  depth = register_module("depth_net", DepthNet(disparity));
  ego = register_module("ego_pose_net", PoseNet());
  obj = register_module("obj_pose_net", PoseNet());
  height_prior = register_parameter("height_prior", torch::full({}, static_cast<float>(height_prior_init)));
}

ObjectiveConfig step_config(Variant variant, bool temporal_pose) {
  ObjectiveConfig c;
  c.scheme = SynthesisScheme::three_frame();
  c.variant = variant;
  c.object_order = temporal_pose ? ObjectInputOrder::earlier_first : ObjectInputOrder::target_first;
  c.input_mean = kImageMean;
  c.input_std = kImageStd;
  return c;
}

StepOutput training_step(Model& model, TorchObjective& objective, const StepInput& in, bool temporal_pose) {
  const auto& I = in.image;
  const auto& M = in.masks;
  const int64_t B = I[0].size(0), H = I[0].size(2), W = I[0].size(3), N = M[0].size(1);
  const bool instances = flags_of(objective.engine.config().variant).instances && N > 0;
  StepOutput r;

  // 1. Depth of the three frames in one batch.
  r.depth = in.depth.defined() ? in.depth : model->depth->forward(torch::cat({I[0], I[1], I[2]}));

  // 2. Ego-motion: pairs (t-1, t) and (t, t+1) with the background of both frames (eq. 5, 6).
  const std::array<Tensor, 3> norm = {normalize_image(I[0]), normalize_image(I[1]), normalize_image(I[2])};
  std::array<Tensor, 2> bg;
  for (int p = 0; p < 2; ++p) bg[p] = instances ? background_mask(M[2 * p], M[1]) : torch::ones({B, 1, H, W});
  auto& P = r.pose;
  if (temporal_pose) {
    r.ego_net = model->ego->forward(torch::cat({norm[0] * bg[0], norm[1] * bg[1]}),
                                    torch::cat({norm[1] * bg[0], norm[2] * bg[1]}));
    P[0][1] = r.ego_net.narrow(0, 0, B);
    P[1][2] = r.ego_net.narrow(0, B, B);
    P[1][0] = pose_inverse(P[0][1]);
    P[2][1] = pose_inverse(P[1][2]);
  } else {
    std::vector<Tensor> a, b;
    for (int p = 0; p < 2; ++p) {
      const Tensor t = norm[1] * bg[p], s = norm[2 * p] * bg[p];
      a.insert(a.end(), {t, s});
      b.insert(b.end(), {s, t});
    }
    r.ego_net = model->ego->forward(torch::cat(a), torch::cat(b));
    P[1][0] = r.ego_net.narrow(0, 0, B);
    P[0][1] = r.ego_net.narrow(0, B, B);
    P[1][2] = r.ego_net.narrow(0, 2 * B, B);
    P[2][1] = r.ego_net.narrow(0, 3 * B, B);
  }
  // Per direction s -> t of SynthesisScheme::three_frame(), P^0_{t->s}.
  r.ego = torch::stack({P[1][0], P[0][1], P[1][2], P[2][1]});

  // 3. Stage A; 4. Obj-PoseNet on every instance of every direction in one batch.
  const TorchObjective::Warped warped = objective.warp({I[0], I[1], I[2]}, {M[0], M[1], M[2]}, in.K, r.depth, r.ego);
  r.obj_net = torch::zeros({0, 6});
  if (objective.instances().total() > 0) {
    const auto [first, second] = objective.object_inputs(warped);
    r.obj_net = model->obj->forward(first, second);
  }

  // 5. Stage B and the objective.
  r.loss = objective.evaluate(r.depth, r.ego, warped, r.obj_net, model->height_prior);
  return r;
}

}  // namespace insta_dm::train
