// insta_dm/objective.hpp: the training objective of paper eq. 1 for a pair of frames, both
// directions, with gradients of every depth map, ego pose, object pose and the height prior.
//
//   L = lambda_r L_r + lambda_g L_g + lambda_s L_s + lambda_t L_t + lambda_h L_h      (eq. 1)
//   L_r = sum_d L_r(I_t, I^_d, V_d, M^_d)           eq. 21, direction d: s = d -> t = 1 - d
//   L_g = sum_d L_g(D^diff_d, M^_d)                  eq. 22
//   L_s = L_s(D_1, I_1) + L_s(D_2, I_2)              eq. 23 (each frame once)
//   L_t = sum_d L_t(t(P^k_{t->s}), D^fw_d M^fw_d, D_t M_t)   eq. 24, see below
//   L_h = (L_h(D_1, M_1) + L_h(D_2, M_2)) / 2        eq. 25 (as the reference averages)
// with the weights and forms of Options (Options::paper() or Options::reference()).
//
// L_t, sign and frame: direction d inverse-warps the forward-warped instance with P^k_{t->s}, which
// maps the object's points in the target frame onto the forward-warped frame. So its translation
// is compared with t_p = mean(X_fw^k) - mean(X_t^k), both in camera t. (The paper's words, "the
// mean of the forward-warped frame subtracted from the target's", describe the opposite motion
// P^k_{s->t}; we pick the one that lives in the same camera as the pose it constrains.) t_p is a
// constant prior unless Options::translation_prior_constant is false.
//
// Use: warp(frames) runs stage A (the Obj-PoseNet inputs are then in synthesis().direction(d)),
// evaluate(object_pose, height_prior) runs stage B and the terms, backward(...) the gradients.
// The gradients are those of L exactly; the per-instance normalisation of the mini-batch
// re-arrangement (instance_batch.hpp, InstanceBatch::gradient_scale) is for the caller to apply
// to the object-pose gradients it feeds Obj-PoseNet.
#pragma once

#include <array>
#include <vector>

#include "detail/check.hpp"
#include "instance_synthesis.hpp"
#include "losses.hpp"
#include "options.hpp"
#include "tensor.hpp"

namespace insta_dm {

/// The value of every term of eq. 1 (unweighted) and the weighted total.
struct ObjectiveTerms {
  double reconstruction = 0, geometric = 0, smoothness = 0, translation = 0, height = 0;
  double total = 0;
};

template <class T>
struct ObjectiveGradients {
  std::array<TensorView<T, 4>, 2> depth;        ///< dL/dD_1, dL/dD_2 (B, 1, H, W)
  std::array<TensorView<T, 2>, 2> ego_pose;     ///< dL/dP^0_{1->2}, dL/dP^0_{2->1} (B, 6)
  std::array<TensorView<T, 3>, 2> object_pose;  ///< per direction: dL/dP^k_{t->s} (B, N, 6)
  T* height_prior = nullptr;                    ///< dL/dp_h
};

template <class T>
class Objective {
 public:
  explicit Objective(Options options = {}) : opt_(options), synthesis_(options) {}
  const Options& options() const { return opt_; }
  const InstanceWiseSynthesis<T>& synthesis() const { return synthesis_; }

  /// Stage A of both directions (forward warps); `frames` must stay valid until backward returns.
  void warp(const SynthesisInputs<T>& frames) {
    frames_ = frames;
    synthesis_.warp(frames);
  }

  /// Stage B with object_pose[d] = P^k_{t->s} (B, N, 6) of direction d, then every term.
  ObjectiveTerms evaluate(const std::array<TensorView<const T, 3>, 2>& object_pose, T height_prior) {
    constexpr const char* fn = "Objective::evaluate";
    const Index B = frames_.depth[0].size(0), N = frames_.masks[0].size(1);
    for (int d = 0; d < 2; ++d)
      detail::check_shape(fn, d == 0 ? "object_pose[0]" : "object_pose[1]", object_pose[d], {B, N, 6});
    object_pose_ = object_pose;
    height_prior_ = height_prior;
    synthesis_.reconstruct(object_pose);
    ObjectiveTerms t;
    for (int d = 0; d < 2; ++d) {
      const auto& D = synthesis_.direction(d);
      t.reconstruction += reconstruction_loss<T>(reconstruction_inputs(d), ws_, opt_);
      t.geometric += geometric_consistency_loss<T>(D.inconsistency.cview(), D.valid_mask.cview(), ws_);
      t.smoothness += smoothness_loss<T>(frames_.depth[d], frames_.image[d], ws_, opt_);
      split_translation(d);
      t.translation += translation_prior_loss<T>(translation_inputs(d), ws_, opt_);
      t.height += 0.5 * height_loss<T>(height_inputs(d), ws_, opt_);
    }
    const LossWeights& w = opt_.weights;
    t.total = w.reconstruction * t.reconstruction + w.geometric * t.geometric + w.smoothness * t.smoothness +
              w.translation * t.translation + w.height * t.height;
    return t;
  }

  /// dL/d(every input) for the last evaluate, scaled by grad_total (dLoss/dL). Overwrites `g`.
  /// extra_warped_image[d], if given, is a gradient that reaches direction d's forward-warped image
  /// through the Obj-PoseNet input (eq. 11).
  void backward(const ObjectiveGradients<T>& g, T grad_total = T(1),
                const std::array<TensorView<const T, 4>, 2>& extra_warped_image = {}) {
    const auto sh = frames_.depth[0].shape();
    const Index B = sh[0], H = sh[2], W = sh[3], C = frames_.image[0].size(1), N = frames_.masks[0].size(1);
    const LossWeights& w = opt_.weights;
    SynthesisGradOutputs<T> up;
    for (int d = 0; d < 2; ++d) {
      auto& G = grads_[static_cast<std::size_t>(d)];
      resize(G.reconstruction, {B, C, H, W});
      resize(G.weight, {B, 1, H, W});
      resize(G.inconsistency, {B, 1, H, W});
      resize(G.smooth_depth, {B, 1, H, W});
      resize(G.height_depth, {B, 1, H, W});
      resize(G.target_depth, {B, 1, H, W});
      resize(G.warped_depth, {B, 1, H, W});
      if (G.translation.shape() != std::array<Index, 3>{B, N, 3}) G.translation = Tensor<T, 3>({B, N, 3});
      reconstruction_loss_backward<T>(reconstruction_inputs(d), T(w.reconstruction) * grad_total,
                                      {{}, G.reconstruction.view(), G.weight.view()}, ws_, opt_);
      const auto& D = synthesis_.direction(d);
      geometric_consistency_loss_backward<T>(D.inconsistency.cview(), D.valid_mask.cview(),
                                             T(w.geometric) * grad_total, G.inconsistency.view(), ws_);
      up.reconstruction[d] = G.reconstruction.cview();
      up.weight[d] = G.weight.cview();
      up.inconsistency[d] = G.inconsistency.cview();
      up.warped_image[d] = extra_warped_image[d];
      // L_t: translations always; depths only when t_p is differentiated
      split_translation(d);
      const bool through_depth = !opt_.translation_prior_constant;
      translation_prior_loss_backward<T>(
          translation_inputs(d), T(w.translation) * grad_total,
          {G.translation.view(), through_depth ? G.warped_depth.view() : TensorView<T, 4>(),
           through_depth ? G.target_depth.view() : TensorView<T, 4>()},
          ws_, opt_);
      // (the roles are swapped in translation_inputs: its "target" is the forward-warped frame)
      up.warped_depth[d] = through_depth ? G.warped_depth.cview() : TensorView<const T, 4>();
    }
    synthesis_.backward(up, {g.depth, g.ego_pose, g.object_pose});
    T g_height = T(0);
    for (int d = 0; d < 2; ++d) {
      auto& G = grads_[static_cast<std::size_t>(d)];
      const int t = 1 - d;
      smoothness_loss_backward<T>(frames_.depth[d], frames_.image[d], T(w.smoothness) * grad_total,
                                  G.smooth_depth.view(), ws_, opt_);
      T gp = T(0);
      height_loss_backward<T>(height_inputs(d), T(0.5 * w.height) * grad_total, {G.height_depth.view(), &gp}, ws_, opt_);
      g_height += gp;
      if (g.depth[d].defined()) {
        add(g.depth[d], G.smooth_depth.cview());
        add(g.depth[d], G.height_depth.cview());
      }
      if (!opt_.translation_prior_constant && g.depth[t].defined()) add(g.depth[t], G.target_depth.cview());
      if (g.object_pose[d].defined())
        for (Index b = 0; b < B; ++b)
          for (Index k = 0; k < N; ++k)
            for (int j = 0; j < 3; ++j) g.object_pose[d](b, k, j) += G.translation(b, k, j);
    }
    if (g.height_prior) *g.height_prior = g_height;
  }

 private:
  struct DirectionGrads {
    Tensor<T, 4> reconstruction, weight, inconsistency, smooth_depth, height_depth, target_depth, warped_depth;
    Tensor<T, 3> translation, object_translation;
  };

  static void resize(Tensor<T, 4>& t, const std::array<Index, 4>& shape) {
    if (t.shape() != shape) t = Tensor<T, 4>(shape);
  }
  static void add(const TensorView<T, 4>& dst, const TensorView<const T, 4>& src) {
    for (Index b = 0; b < dst.size(0); ++b)
      for (Index c = 0; c < dst.size(1); ++c)
        for (Index y = 0; y < dst.size(2); ++y)
          for (Index x = 0; x < dst.size(3); ++x) dst(b, c, y, x) += src(b, c, y, x);
  }

  ReconstructionInputs<T> reconstruction_inputs(int d) const {
    const auto& D = synthesis_.direction(d);
    return {frames_.image[1 - d], D.reconstruction.cview(), D.weight.cview(), D.valid_mask.cview()};
  }
  /// The translations t(P^k_{t->s}) of direction d, (B, N, 3).
  void split_translation(int d) {
    auto& G = grads_[static_cast<std::size_t>(d)];
    const auto& P = object_pose_[static_cast<std::size_t>(d)];
    const std::array<Index, 3> shape{P.size(0), P.size(1), 3};
    if (G.object_translation.shape() != shape) G.object_translation = Tensor<T, 3>(shape);
    for (Index b = 0; b < shape[0]; ++b)
      for (Index k = 0; k < shape[1]; ++k)
        for (int j = 0; j < 3; ++j) G.object_translation(b, k, j) = P(b, k, j);
  }
  /// L_t of direction d with t_p = mean X_fw - mean X_t: the library's translation prior takes
  /// "target minus warped", so the forward-warped frame goes in the target slots.
  TranslationPriorInputs<T> translation_inputs(int d) const {
    const auto& D = synthesis_.direction(d);
    return {grads_[static_cast<std::size_t>(d)].object_translation.cview(), D.warped_depth.cview(),
            D.warped_masks.cview(), frames_.depth[1 - d], frames_.masks[1 - d], frames_.K};
  }
  HeightLossInputs<T> height_inputs(int d) const {
    return {frames_.depth[d], frames_.masks[d], frames_.K, height_prior_};
  }

  Options opt_;
  InstanceWiseSynthesis<T> synthesis_;
  SynthesisInputs<T> frames_;
  std::array<TensorView<const T, 3>, 2> object_pose_;
  T height_prior_ = T(0);
  LossWorkspace<T> ws_;
  std::array<DirectionGrads, 2> grads_;
};

}  // namespace insta_dm
