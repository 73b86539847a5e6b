// examples/train/step.hpp: the networks of the method and one training step of the paper's
// three-frame cyclic scheme (§4.1, Fig. 5) on the library's objective (objective_fn.hpp):
//   1. DepthNet on the three frames t-1, t, t+1;
//   2. Ego-PoseNet on the background-masked pairs (eq. 5, 6): P^0 between t and t-1, t and t+1, in
//      both orders (pose_order "both") or the temporal order only, the reverse by pose_inverse;
//   3. stage A of the four directions (t-1 -> t, t -> t-1, t+1 -> t, t -> t+1);
//   4. Obj-PoseNet on the re-arranged instance pairs of all four directions at once (§3.3);
//   5. stage B and L (eq. 1).
#pragma once

#include <array>
#include <string>

#include <torch/torch.h>

#include "nets.hpp"
#include "objective_fn.hpp"

namespace insta_dm::train {

/// The three networks and the learnable height prior p_h of L_h: one module, one archive.
struct ModelImpl : torch::nn::Module {
  ModelImpl(const std::string& disparity, double height_prior_init);
  DepthNet depth{nullptr};
  PoseNet ego{nullptr}, obj{nullptr};
  torch::Tensor height_prior;
};
TORCH_MODULE(Model);

/// The objective configuration of a training step: the three-frame scheme, Table 3's `variant`,
/// Obj-PoseNet pairs in temporal order when `temporal_pose`, the networks' image normalisation.
ObjectiveConfig step_config(Variant variant, bool temporal_pose);

/// A batch of B three-frame samples: frames 0, 1, 2 = t-1, t, t+1.
struct StepInput {
  std::array<torch::Tensor, 3> image;  ///< (B, 3, H, W) in [0, 1]
  std::array<torch::Tensor, 3> masks;  ///< (B, N, H, W) 0/1, channel k = the same object in all three
  torch::Tensor K;                     ///< (B, 3, 3)
  torch::Tensor depth;                 ///< optional (3 B, 1, H, W): replaces DepthNet (diagnostics)
};

struct StepOutput {
  torch::Tensor loss;                 ///< L (0-d), to call backward() on
  torch::Tensor depth;                ///< (3 B, 1, H, W): D_{t-1}, D_t, D_{t+1}
  torch::Tensor ego;                  ///< (4, B, 6): P^0_{t->s} of each direction
  std::array<std::array<torch::Tensor, 3>, 3> pose;  ///< pose[a][b] = P^0_{a->b} (B, 6) where defined
  torch::Tensor ego_net, obj_net;     ///< the PoseNets' outputs (obj_net: (total, 6), maybe empty)
};

/// One forward pass; `objective` must be configured by step_config and outlive loss.backward().
StepOutput training_step(Model& model, TorchObjective& objective, const StepInput& in, bool temporal_pose);

}  // namespace insta_dm::train
