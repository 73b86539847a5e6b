// examples/train/ops.hpp: the library's dense operations and loss terms as LibTorch autograd
// functions. Each forward wraps contiguous float32 CPU tensors in insta_dm::TensorView (zero
// copy: data_ptr, sizes) and calls the library's forward; each backward calls the library's
// analytic backward with the upstream gradients. Masks, validity maps and indices are outputs
// without gradient (marked non-differentiable). Nothing here differentiates numerically.
//
// An OpState holds the Options and the library's reusable workspaces; it must outlive the
// backward pass of every op that used it (the trainer owns one for the whole run).
#pragma once

#include <torch/torch.h>

#include <insta_dm/forward_warp.hpp>
#include <insta_dm/instance_synthesis.hpp>
#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/losses.hpp>
#include <insta_dm/options.hpp>

namespace insta_dm::train {

struct OpState {
  Options options;
  ForwardWarpWorkspace<float> forward_ws;
  InverseWarpWorkspace inverse_ws;
  InstanceReconstructionWorkspace reconstruction_ws;
  LossWorkspace<float> loss_ws;
};

/// Stage A (eq. 9, 10): forward warp of the source with its depth and P^0_{s->t}; masks are rounded
/// (eq. 15, Options::mask_rounding). masks may have N = 0 channels.
struct ForwardWarped {
  torch::Tensor image;         ///< I^fw (B, C, H, W), differentiable
  torch::Tensor depth;         ///< D^fw (B, 1, H, W), differentiable (0 at holes)
  torch::Tensor valid;         ///< (B, 1, H, W)
  torch::Tensor masks;         ///< M^fw (B, N, H, W), rounded
  torch::Tensor source_index;  ///< int32 (B, 1, H, W)
};
ForwardWarped forward_warp(OpState& state, const torch::Tensor& image, const torch::Tensor& depth,
                           const torch::Tensor& pose, const torch::Tensor& K, const torch::Tensor& masks);

/// Stage B (eq. 12-20) of one direction s -> t.
struct Reconstructed {
  torch::Tensor image;          ///< I^_{s->t} (B, C, H, W)
  torch::Tensor valid;          ///< M^ (B, 1, H, W), no gradient
  torch::Tensor inconsistency;  ///< D^diff (B, 1, H, W)
  torch::Tensor weight;         ///< V (B, 1, H, W)
  torch::Tensor propagated;     ///< M^{fw->iw,k} (B, N, H, W), no gradient
};
Reconstructed instance_reconstruction(OpState& state, const torch::Tensor& source_image,
                                      const torch::Tensor& source_depth, const torch::Tensor& target_depth,
                                      const torch::Tensor& background, const torch::Tensor& ego_pose_ts,
                                      const torch::Tensor& warped_image, const torch::Tensor& warped_depth,
                                      const torch::Tensor& warped_masks, const torch::Tensor& object_pose_ts,
                                      const torch::Tensor& K);

/// M^0 of eq. 7 (no gradient).
torch::Tensor background_mask(const torch::Tensor& masks_1, const torch::Tensor& masks_2);

/// Plain inverse warp of an image (eq. 2), no gradient: for pictures.
torch::Tensor inverse_warp_image(OpState& state, const torch::Tensor& image, const torch::Tensor& depth,
                                 const torch::Tensor& pose_ts, const torch::Tensor& K);

/// The inverse motion P_{b->a} of each row of P_{a->b} (M, 6) (insta_dm::pose_inverse), differentiable.
torch::Tensor pose_inverse(const torch::Tensor& pose);

/// The composed motion P_{a->c} = P_{b->c} o P_{a->b} of each row of bc and ab (M, 6)
/// (insta_dm::pose_compose), no gradient: for the motion diagnostics.
torch::Tensor pose_compose(const torch::Tensor& bc, const torch::Tensor& ab);

/// L_r (eq. 21): scalar; gradients to the synthesized image and the weight.
torch::Tensor reconstruction_loss(OpState& state, const torch::Tensor& target, const torch::Tensor& synthesized,
                                  const torch::Tensor& weight, const torch::Tensor& valid);
/// L_g (eq. 22): scalar; gradient to D^diff.
torch::Tensor geometric_loss(OpState& state, const torch::Tensor& inconsistency, const torch::Tensor& valid);
/// L_s (eq. 23): scalar; gradient to the depth.
torch::Tensor smoothness_loss(OpState& state, const torch::Tensor& depth, const torch::Tensor& image);
/// L_t (eq. 24) summed over the valid instances: scalar; gradient to the translations (B, N, 3)
/// (and to the depths unless Options::translation_prior_constant). `valid_count` gets the number of
/// valid instances.
torch::Tensor translation_loss(OpState& state, const torch::Tensor& translation, const torch::Tensor& target_depth,
                               const torch::Tensor& target_masks, const torch::Tensor& warped_depth,
                               const torch::Tensor& warped_masks, const torch::Tensor& K, int64_t* valid_count);
/// L_h (eq. 25), the mean over valid instances: scalar; gradients to the depth and p_h (a 0-d tensor).
/// `valid_count` gets the number of valid instances.
torch::Tensor height_loss(OpState& state, const torch::Tensor& depth, const torch::Tensor& masks,
                          const torch::Tensor& K, const torch::Tensor& height_prior, int64_t* valid_count);

}  // namespace insta_dm::train
