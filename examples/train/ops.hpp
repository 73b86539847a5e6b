// examples/train/ops.hpp: the library's small helpers that the training step and its diagnostics
// call on LibTorch tensors besides the objective (objective_fn.hpp): the background mask of the
// Ego-PoseNet input (eq. 5, 6), a differentiable pose inverse for the pose order, and two
// diagnostics without gradient.
#pragma once

#include <torch/torch.h>

#include <insta_dm/options.hpp>

namespace insta_dm::train {

/// M^0 of eq. 5 (no gradient).
torch::Tensor background_mask(const torch::Tensor& masks_1, const torch::Tensor& masks_2);

/// Plain inverse warp of an image (eq. 2), no gradient: for pictures.
torch::Tensor inverse_warp_image(const Options& options, const torch::Tensor& image, const torch::Tensor& depth,
                                 const torch::Tensor& pose_ts, const torch::Tensor& K);

/// The inverse motion P_{b->a} of each row of P_{a->b} (M, 6) (insta_dm::pose_inverse), differentiable.
torch::Tensor pose_inverse(const torch::Tensor& pose);

/// The composed motion P_{a->c} = P_{b->c} o P_{a->b} of each row of bc and ab (M, 6)
/// (insta_dm::pose_compose), no gradient: for the motion diagnostics.
torch::Tensor pose_compose(const torch::Tensor& bc, const torch::Tensor& ab);

}  // namespace insta_dm::train
