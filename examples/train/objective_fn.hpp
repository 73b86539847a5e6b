// examples/train/objective_fn.hpp: the library's training objective (insta_dm/objective.hpp) as
// LibTorch autograd Functions, one per stage, so that the networks between the stages get their
// gradients from the library's analytic backward:
//
//   depth (F B, 1, H, W), ego (D, B, 6) --warp-->            intermediate frames (D, B, C, H, W),
//                                                            their depths (D, B, 1, H, W)
//   intermediate frames --object_inputs-->                   Obj-PoseNet's input pairs (total, C, H, W) x 2
//   depth, ego, intermediate frames and depths,
//   Obj-PoseNet's output (total, 6), p_h --evaluate-->       L of eq. 1 (a 0-d tensor)
//
// F frames and D directions of the scheme (SynthesisScheme::three_frame(): 3 and 4, frames t-1, t,
// t+1); ego[d] is P^0_{t->s} of direction d. Images, masks and K are data. One TorchObjective holds
// one Objective<float> (its buffers hold the step's intermediates): run warp, object_inputs and
// evaluate in this order, then one backward, before the next warp. Float32 CPU tensors.
#pragma once

#include <utility>
#include <vector>

#include <torch/torch.h>

#include <insta_dm/objective.hpp>

namespace insta_dm::train {

class TorchObjective {
 public:
  TorchObjective(const Options& options, const ObjectiveConfig& config) : engine(options, config) {}

  struct Warped {
    torch::Tensor image;  ///< I^fw per direction (D, B, C, H, W)
    torch::Tensor depth;  ///< D^fw per direction (D, B, 1, H, W)
  };
  /// Stage A: images and masks per frame ((B, C, H, W), (B, N, H, W)), K (B, 3, 3).
  Warped warp(const std::vector<torch::Tensor>& images, const std::vector<torch::Tensor>& masks,
              const torch::Tensor& K, const torch::Tensor& depth, const torch::Tensor& ego);
  /// Obj-PoseNet's input pairs (eq. 9) in the configured order; total = instances().total().
  std::pair<torch::Tensor, torch::Tensor> object_inputs(const Warped& warped);
  /// Stage B and L (eq. 1); the arguments are those given to and returned by warp.
  torch::Tensor evaluate(const torch::Tensor& depth, const torch::Tensor& ego, const Warped& warped,
                         const torch::Tensor& motion, const torch::Tensor& height_prior);

  /// The terms of the last evaluate.
  const ObjectiveTerms& terms() const { return terms_; }
  const InstanceBatch& instances() const { return engine.instances(); }
  /// The object motions P^k_{t->s} of the last evaluate (D, B, N, 6) and which slots hold an
  /// instance (D, B, N), no gradient.
  torch::Tensor object_pose() const;
  torch::Tensor instance_valid() const;

  Objective<float> engine;
  // Kept alive for the engine's views until the next warp.
  std::vector<torch::Tensor> images_, masks_;
  torch::Tensor K_, depth_, ego_;
  ObjectiveTerms terms_;
};

}  // namespace insta_dm::train
