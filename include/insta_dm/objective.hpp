// insta_dm/objective.hpp: the training objective of paper eq. 1 over a training sample (a pair, or
// the three-frame cyclic scheme of §4.1 and Fig. 5), with the instance-wise mini-batch of §3.3 and
// the gradients of every depth map, ego pose, object motion and the height prior.
//
//   L = lambda_r L_r + lambda_g L_g + lambda_s L_s + lambda_t L_t + lambda_h L_h      (eq. 1)
// over the directions d (s -> t) of the SynthesisScheme and its F frames, every term a mean:
//   L_r = mean_d L_r(I_t, I^_d, W_d, M^_d)      eq. 19; W_d = V_d (eq. 18), or M^_d without L_g
//   L_g = mean_d L_g(D^diff_d, M^_d)            eq. 20 (M^_d M^0_d with GeometricSupport::background)
//   L_s = mean_f L_s(D_f, I_f)                  eq. 21
//   L_t = mean over the valid instances of every direction of |t(P^k_{t->s}) - t_p^k|_1   eq. 22
//   L_h = mean over the valid instances of every frame                                      eq. 23
// with the forms and weights of Options (Options::paper() or Options::reference()), and the
// configurations of Table 3 (Variant). Means, so that the weights do not depend on the scheme, the
// image size or the number of instances (docs/conventions.md, "The training objective").
//
// L_t's frame: direction d warps the instance of the intermediate frame with P^k_{t->s}, which maps
// the object's points of the target frame onto the intermediate frame; translation_prior_loss
// compares its translation with t_p = mean X_fw - mean X_t, the same motion's (in camera t).
//
// Obj-PoseNet sits between the two stages:
//   1. warp(sample)                   stage A; instances() lists the re-arranged instances (§3.3):
//                                     every instance present in the target and the intermediate frame
//                                     of every direction, one network batch;
//   2. object_inputs(first, second)   the network's input pairs (eq. 9), in ObjectInputOrder;
//   3. evaluate(motion, p_h)          the network's output (total, 6) -> P^k_{t->s} per direction
//                                     (inverted where the pair was swapped, averaged per
//                                     SynthesisScheme::same_motion), stage B and the terms;
//   4. backward(grads)                every gradient; the object motions' is normalised per instance
//                                     (InstanceBatch::gradient_scale) when the config says so.
// An autograd system wraps one Function per stage: stage A (depths, ego poses -> intermediate
// frames: ObjectiveGrads::warped_* given to backward, then warp_backward), the object inputs
// (object_inputs_backward) and stage B.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "detail/check.hpp"
#include "instance_batch.hpp"
#include "instance_wise_synthesis.hpp"
#include "losses.hpp"
#include "options.hpp"
#include "se3.hpp"
#include "tensor.hpp"

namespace insta_dm {

/// The configurations of the paper's Table 3.
enum class Variant { baseline, baseline_gc, inverse, inverse_gc, forward, full };

struct VariantFlags {
  bool instances;        ///< instance masks used (background-masked Ego-PoseNet input, Obj-PoseNet)
  bool geometric;        ///< L_g and the (1 - D^diff) factor of V (eq. 18)
  bool forward_objects;  ///< objects through the forward-warped intermediate frame (else from I_s)
};

inline VariantFlags flags_of(Variant v) {
  switch (v) {
    case Variant::baseline: return {false, false, false};
    case Variant::baseline_gc: return {false, true, false};
    case Variant::inverse: return {true, false, false};
    case Variant::inverse_gc: return {true, true, false};
    case Variant::forward: return {true, false, true};
    case Variant::full: break;
  }
  return {true, true, true};
}

inline const char* name_of(Variant v) {
  switch (v) {
    case Variant::baseline: return "baseline";
    case Variant::baseline_gc: return "baseline+gc";
    case Variant::inverse: return "inverse";
    case Variant::inverse_gc: return "inverse+gc";
    case Variant::forward: return "forward";
    case Variant::full: break;
  }
  return "full";
}

inline std::vector<Variant> all_variants() {
  return {Variant::baseline, Variant::baseline_gc, Variant::inverse, Variant::inverse_gc, Variant::forward, Variant::full};
}

/// The inverse of name_of; std::invalid_argument naming the accepted values otherwise.
inline Variant parse_variant(const std::string& name) {
  for (Variant v : all_variants())
    if (name == name_of(v)) return v;
  throw std::invalid_argument("unknown variant '" + name +
                              "': expected one of baseline, baseline+gc, inverse, inverse+gc, forward, full");
}

/// The order of the two images of an Obj-PoseNet input pair, whose output is the motion from the
/// first to the second.
enum class ObjectInputOrder {
  target_first,   ///< (M^k_t I_t, M^{fw,k} I^fw): the output is P^k_{t->s} itself
  earlier_first,  ///< the earlier frame in time first: pairs whose intermediate frame is earlier
                  ///< than the target are swapped and their output inverted (pose_inverse)
};

struct ObjectiveConfig {
  SynthesisScheme scheme = SynthesisScheme::pair();
  Variant variant = Variant::full;
  ObjectInputOrder object_order = ObjectInputOrder::target_first;
  /// §3.3: scale each instance's object-motion gradient by InstanceBatch::gradient_scale.
  bool normalise_instance_gradients = true;
  /// The network's image normalisation in object_inputs: (I - mean) / std before masking.
  double input_mean = 0.0, input_std = 1.0;
};

/// The value of every term of eq. 1 (unweighted) and the weighted total.
struct ObjectiveTerms {
  double reconstruction = 0, geometric = 0, smoothness = 0, translation = 0, height = 0;
  double total = 0;
  Index translation_instances = 0;  ///< instances that count in L_t
  Index height_instances = 0;       ///< instances that count in L_h
};

/// Gradients to fill; every defined view is overwritten.
template <class T>
struct ObjectiveGrads {
  std::vector<TensorView<T, 4>> depth;        ///< per frame (B, 1, H, W)
  std::vector<TensorView<T, 2>> ego_pose;     ///< per direction: dL/dP^0_{t->s} (B, 6)
  TensorView<T, 2> object_motion;             ///< the network outputs' (total, 6), after evaluate(motion)
  std::vector<TensorView<T, 3>> object_pose;  ///< per direction dL/dP^k_{t->s} (B, N, 6), not normalised
  T* height_prior = nullptr;                  ///< dL/dp_h
  /// If given (one per direction), stage A is left out: these get the gradients of the
  /// intermediate frames (B, C, H, W) and depths (B, 1, H, W), for warp_backward.
  std::vector<TensorView<T, 4>> warped_image, warped_depth;
};

/// The pair API's gradients (SynthesisInputs order).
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
  explicit Objective(Options options = {}, ObjectiveConfig config = {})
      : opt_(options),
        cfg_(std::move(config)),
        flags_(flags_of(cfg_.variant)),
        synthesis_(options, cfg_.scheme, {flags_.instances, flags_.forward_objects}) {
    if (!(cfg_.input_std > 0))
      detail::fail("Objective", "config.input_std must be > 0, got " + std::to_string(cfg_.input_std));
  }
  const Options& options() const { return opt_; }
  const ObjectiveConfig& config() const { return cfg_; }
  const InstanceWiseSynthesis<T>& synthesis() const { return synthesis_; }
  /// The re-arranged instances of the last warp: "image" d B + b is image b of direction d.
  const InstanceBatch& instances() const { return batch_; }
  /// Whether re-arranged instance i's input pair is swapped (ObjectInputOrder::earlier_first).
  bool swapped(Index i) const { return swapped_[static_cast<std::size_t>(i)] != 0; }
  /// The object motions P^k_{t->s} of direction d used by the last evaluate (B, N, 6).
  TensorView<const T, 3> object_pose(int d) const { return direction_view(pose_, d); }

  /// Stage A of every direction, and the instance list.
  void warp(const SampleInputs<T>& sample) {
    synthesis_.warp(sample);
    const SampleInputs<T>& in = synthesis_.inputs();
    const Index D = cfg_.scheme.size(), B = in.image[0].size(0), N = synthesis_.instances_per_image();
    batch_ = InstanceBatch{};
    batch_.batch = D * B;
    batch_.slots = N;
    batch_.count.assign(static_cast<std::size_t>(D * B), 0);
    swapped_.clear();
    valid_.assign(static_cast<std::size_t>(D * B * N), 0);
    for (Index d = 0; d < D; ++d) {
      const WarpDirection w = cfg_.scheme.directions[static_cast<std::size_t>(d)];
      const auto& Mt = in.masks[static_cast<std::size_t>(w.target)];
      const auto& Mw = synthesis_.direction(static_cast<int>(d)).warped_masks;
      for (Index b = 0; b < B; ++b)
        for (Index k = 0; k < N; ++k) {
          const double pt = mask_sum(Mt, b, k), pw = mask_sum(Mw.cview(), b, k);
          if (!(pt > 0.5 && pw > 0.5)) continue;
          valid_[static_cast<std::size_t>((d * B + b) * N + k)] = 1;
          batch_.image.push_back(d * B + b);
          batch_.slot.push_back(k);
          batch_.source.push_back(k);
          batch_.pixels.push_back(static_cast<Index>(pt + pw + 0.5));
          ++batch_.count[static_cast<std::size_t>(d * B + b)];
          swapped_.push_back(cfg_.object_order == ObjectInputOrder::earlier_first && w.source < w.target);
        }
    }
  }
  void warp(const SynthesisInputs<T>& pair) { warp(pair.sample()); }

  /// Obj-PoseNet's input pairs (eq. 9), (total, C, H, W) each: the target image and the
  /// intermediate frame, each normalised ((I - mean) / std) and masked by its instance mask, in
  /// ObjectInputOrder.
  void object_inputs(const TensorView<T, 4>& first, const TensorView<T, 4>& second) const {
    constexpr const char* fn = "Objective::object_inputs";
    const auto& in = synthesis_.inputs();
    if (in.image.empty()) detail::fail(fn, "call warp() first");
    const Index C = in.image[0].size(1), H = in.image[0].size(2), W = in.image[0].size(3);
    detail::check_shape(fn, "first", first, {batch_.total(), C, H, W});
    detail::check_shape(fn, "second", second, {batch_.total(), C, H, W});
    const T mean = static_cast<T>(cfg_.input_mean), std = static_cast<T>(cfg_.input_std);
    for (Index i = 0; i < batch_.total(); ++i) {
      const auto [d, b, k] = locate(i);
      const auto& Mt = in.masks[static_cast<std::size_t>(cfg_.scheme.directions[static_cast<std::size_t>(d)].target)];
      const auto& It = in.image[static_cast<std::size_t>(cfg_.scheme.directions[static_cast<std::size_t>(d)].target)];
      const auto& Dd = synthesis_.direction(d);
      const auto& tgt = swapped(i) ? second : first;
      const auto& fw = swapped(i) ? first : second;
      for (Index c = 0; c < C; ++c)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) {
            tgt(i, c, y, x) = (It(b, c, y, x) - mean) / std * Mt(b, k, y, x);
            fw(i, c, y, x) = (Dd.warped_image(b, c, y, x) - mean) / std * Dd.warped_masks(b, k, y, x);
          }
    }
  }

  /// The backward of object_inputs to the intermediate frames (the target image is data):
  /// g_warped_image[d] (B, C, H, W), overwritten.
  void object_inputs_backward(const TensorView<const T, 4>& g_first, const TensorView<const T, 4>& g_second,
                              const std::vector<TensorView<T, 4>>& g_warped_image) const {
    constexpr const char* fn = "Objective::object_inputs_backward";
    const auto& in = synthesis_.inputs();
    if (in.image.empty()) detail::fail(fn, "call warp() first");
    const Index C = in.image[0].size(1), H = in.image[0].size(2), W = in.image[0].size(3);
    detail::check_optional_shape(fn, "g_first", g_first, {batch_.total(), C, H, W});
    detail::check_optional_shape(fn, "g_second", g_second, {batch_.total(), C, H, W});
    if (g_warped_image.size() != static_cast<std::size_t>(cfg_.scheme.size()))
      detail::fail(fn, "expected " + std::to_string(cfg_.scheme.size()) + " g_warped_image views, got " +
                           std::to_string(g_warped_image.size()));
    for (const auto& g : g_warped_image) detail::zero(g);
    const T std = static_cast<T>(cfg_.input_std);
    for (Index i = 0; i < batch_.total(); ++i) {
      const auto [d, b, k] = locate(i);
      const auto& g = swapped(i) ? g_first : g_second;
      const auto& out = g_warped_image[static_cast<std::size_t>(d)];
      if (!g.defined() || !out.defined()) continue;
      const auto& Mw = synthesis_.direction(d).warped_masks;
      for (Index c = 0; c < C; ++c)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) out(b, c, y, x) += g(i, c, y, x) * Mw(b, k, y, x) / std;
    }
  }

  /// Stage B from Obj-PoseNet's outputs (total, 6), the motion from the first input to the second,
  /// then every term.
  ObjectiveTerms evaluate(const TensorView<const T, 2>& motion, T height_prior) {
    constexpr const char* fn = "Objective::evaluate";
    if (synthesis_.inputs().image.empty()) detail::fail(fn, "call warp() first");
    detail::check_shape(fn, "motion", motion, {batch_.total(), 6});
    const Index D = cfg_.scheme.size(), B = batch_.batch / std::max<Index>(D, 1), N = batch_.slots;
    detail::resize(pose_, {D * B, N, 6});
    detail::zero(pose_.view());
    for (Index i = 0; i < batch_.total(); ++i) {
      Vector6<T> p;
      for (int j = 0; j < 6; ++j) p(j) = motion(i, j);
      if (swapped(i)) p = pose_inverse<T>(p);
      for (int j = 0; j < 6; ++j) pose_(batch_.image[static_cast<std::size_t>(i)], batch_.slot[static_cast<std::size_t>(i)], j) = p(j);
    }
    average_same_motion(pose_);
    from_motion_ = true;
    motion_ = motion;
    return stage_b(height_prior);
  }

  /// Stage B from the object motions P^k_{t->s} of every direction (B, N, 6) in the slot layout
  /// (no re-arrangement, no averaging: the caller's motions are used as they are).
  ObjectiveTerms evaluate(const std::vector<TensorView<const T, 3>>& object_pose, T height_prior) {
    constexpr const char* fn = "Objective::evaluate";
    if (synthesis_.inputs().image.empty()) detail::fail(fn, "call warp() first");
    const Index D = cfg_.scheme.size(), B = batch_.batch / std::max<Index>(D, 1), N = batch_.slots;
    if (object_pose.size() != static_cast<std::size_t>(D))
      detail::fail(fn, "expected " + std::to_string(D) + " object poses (one per direction), got " +
                           std::to_string(object_pose.size()));
    detail::resize(pose_, {D * B, N, 6});
    const Index given = flags_.instances ? N : detail::kAny;
    for (Index d = 0; d < D; ++d) {
      const std::string name = "object_pose[" + std::to_string(d) + "]";
      detail::check_shape(fn, name.c_str(), object_pose[static_cast<std::size_t>(d)], {B, given, 6});
      for (Index b = 0; b < B; ++b)
        for (Index k = 0; k < N; ++k)
          for (int j = 0; j < 6; ++j) pose_(d * B + b, k, j) = object_pose[static_cast<std::size_t>(d)](b, k, j);
    }
    from_motion_ = false;
    return stage_b(height_prior);
  }

  template <std::size_t D>  // (deduced: a braced list goes to the vector overload)
  ObjectiveTerms evaluate(const std::array<TensorView<const T, 3>, D>& object_pose, T height_prior) {
    return evaluate(std::vector<TensorView<const T, 3>>(object_pose.begin(), object_pose.end()), height_prior);
  }

  /// dL/d(every input) of the last evaluate, scaled by grad_total (dLoss/dL); see ObjectiveGrads.
  /// extra_warped_image[d], where given, is a gradient that reaches direction d's intermediate frame
  /// through the Obj-PoseNet input (object_inputs_backward); only when stage A is run here.
  void backward(const ObjectiveGrads<T>& g, T grad_total = T(1),
                const std::vector<TensorView<const T, 4>>& extra_warped_image = {}) {
    constexpr const char* fn = "Objective::backward";
    if (synthesis_.inputs().image.empty()) detail::fail(fn, "call warp() and evaluate() first");
    const auto& in = synthesis_.inputs();
    const auto F = static_cast<std::size_t>(cfg_.scheme.frames), D = static_cast<std::size_t>(cfg_.scheme.size());
    const Index B = in.image[0].size(0), C = in.image[0].size(1), H = in.image[0].size(2), W = in.image[0].size(3);
    const Index N = synthesis_.instances_per_image();
    const LossWeights& w = opt_.weights;
    const bool split = !g.warped_image.empty();
    if (split && (g.warped_image.size() != D || g.warped_depth.size() != D))
      detail::fail(fn, "expected " + std::to_string(D) + " warped_image and warped_depth gradients, got " +
                           std::to_string(g.warped_image.size()) + " and " + std::to_string(g.warped_depth.size()));
    // The gradients of stage A's outputs: the caller's (split) or ours.
    std::vector<TensorView<T, 4>> gi(D), gw(D);
    for (std::size_t d = 0; d < D; ++d) {
      auto& G = grads_[d];
      detail::resize(G.warped_image, {B, C, H, W});
      detail::resize(G.warped_depth, {B, 1, H, W});
      gi[d] = split ? g.warped_image[d] : G.warped_image.view();
      gw[d] = split ? g.warped_depth[d] : G.warped_depth.view();
      detail::zero(gi[d]);
      detail::zero(gw[d]);
    }
    for (const auto& v : g.depth) detail::zero(v);
    for (const auto& v : g.ego_pose) detail::zero(v);
    // Stage B's upstream gradients: L_r, L_g per direction.
    ReconstructionGrads<T> up;
    up.reconstruction.resize(D);
    up.inconsistency.resize(D);
    up.weight.resize(D);
    for (std::size_t d = 0; d < D; ++d) {
      auto& G = grads_[d];
      detail::resize(G.reconstruction, {B, C, H, W});
      detail::resize(G.weight, {B, 1, H, W});
      detail::resize(G.inconsistency, {B, 1, H, W});
      reconstruction_loss_backward<T>(reconstruction_inputs(static_cast<int>(d)),
                                      T(w.reconstruction / double(D)) * grad_total,
                                      {{}, G.reconstruction.view(), G.weight.view()}, ws_, opt_);
      up.reconstruction[d] = G.reconstruction.cview();
      if (flags_.geometric) {
        up.weight[d] = G.weight.cview();
        const auto& S = synthesis_.direction(static_cast<int>(d));
        geometric_consistency_loss_backward<T>(S.inconsistency.cview(), geometric_mask(static_cast<int>(d)),
                                               T(w.geometric / double(D)) * grad_total, G.inconsistency.view(), ws_);
        up.inconsistency[d] = G.inconsistency.cview();
      }
    }
    // The object motions' gradients in the slot layout.
    detail::resize(g_pose_, {static_cast<Index>(D) * B, N, 6});
    std::vector<TensorView<T, 3>> g_obj(D);
    for (std::size_t d = 0; d < D; ++d) g_obj[d] = direction_view(g_pose_, static_cast<int>(d));
    synthesis_.reconstruct_backward(up, {g.depth, g.ego_pose, g_obj}, gi, gw);
    // L_t: to the translations; to the depths only when t_p is differentiated.
    if (translation_count_ > 0 && w.translation != 0) {
      const bool through_depth = !opt_.translation_prior_constant;
      for (std::size_t d = 0; d < D; ++d) {
        auto& G = grads_[d];
        detail::resize(G.translation, {B, N, 3});
        detail::resize(G.target_depth, {B, 1, H, W});
        detail::resize(G.warped_depth_t, {B, 1, H, W});
        translation_prior_loss_backward<T>(
            translation_inputs(static_cast<int>(d)), T(w.translation / double(translation_count_)) * grad_total,
            {G.translation.view(), through_depth ? G.target_depth.view() : TensorView<T, 4>(),
             through_depth ? G.warped_depth_t.view() : TensorView<T, 4>()},
            ws_, opt_);
        for (Index b = 0; b < B; ++b)
          for (Index k = 0; k < N; ++k)
            for (int j = 0; j < 3; ++j) g_obj[d](b, k, j) += G.translation(b, k, j);
        if (through_depth) {
          detail::add_to(gw[d], G.warped_depth_t.cview());
          const auto t = static_cast<std::size_t>(cfg_.scheme.directions[d].target);
          if (t < g.depth.size() && g.depth[t].defined()) detail::add_to(g.depth[t], G.target_depth.cview());
        }
      }
    }
    // L_s and L_h per frame.
    T g_height = T(0);
    detail::resize(frame_grad_, {B, 1, H, W});
    for (std::size_t f = 0; f < F; ++f) {
      const TensorView<T, 4> gd = f < g.depth.size() ? g.depth[f] : TensorView<T, 4>();
      if (gd.defined()) {
        smoothness_loss_backward<T>(in.depth[f], in.image[f], T(w.smoothness / double(F)) * grad_total,
                                    frame_grad_.view(), ws_, opt_);
        detail::add_to(gd, frame_grad_.cview());
      }
      if (w.height == 0 || height_counts_[f] == 0 || (!gd.defined() && g.height_prior == nullptr)) continue;
      T gp = T(0);
      const double share = double(height_counts_[f]) / double(height_count_);
      height_loss_backward<T>(height_inputs(static_cast<int>(f)), T(w.height * share) * grad_total,
                              {gd.defined() ? frame_grad_.view() : TensorView<T, 4>(), &gp}, ws_, opt_);
      g_height += gp;
      if (gd.defined()) detail::add_to(gd, frame_grad_.cview());
    }
    if (g.height_prior) *g.height_prior = g_height;
    // Object motions: per direction, and back through the averaging and the re-arrangement.
    for (std::size_t d = 0; d < D && d < g.object_pose.size(); ++d)
      if (g.object_pose[d].defined())
        for (Index b = 0; b < B; ++b)
          for (Index k = 0; k < N; ++k)
            for (int j = 0; j < 6; ++j) g.object_pose[d](b, k, j) = g_obj[d](b, k, j);
    if (g.object_motion.defined()) motion_backward(g.object_motion);
    if (split) return;
    for (std::size_t d = 0; d < D && d < extra_warped_image.size(); ++d)
      if (extra_warped_image[d].defined()) detail::add_to(gi[d], extra_warped_image[d]);
    std::vector<TensorView<const T, 4>> ci(gi.begin(), gi.end()), cw(gw.begin(), gw.end());
    synthesis_.warp_backward(ci, cw, {g.depth, g.ego_pose, {}});
  }

  /// The backward of stage A alone (after backward with ObjectiveGrads::warped_*): from the
  /// gradients of the intermediate frames and depths to the depths and ego poses (overwritten).
  void warp_backward(const std::vector<TensorView<const T, 4>>& g_warped_image,
                     const std::vector<TensorView<const T, 4>>& g_warped_depth, const std::vector<TensorView<T, 4>>& depth,
                     const std::vector<TensorView<T, 2>>& ego_pose) {
    for (const auto& v : depth) detail::zero(v);
    for (const auto& v : ego_pose) detail::zero(v);
    synthesis_.warp_backward(g_warped_image, g_warped_depth, {depth, ego_pose, {}});
  }

  /// The pair API.
  void backward(const ObjectiveGradients<T>& g, T grad_total = T(1),
                const std::array<TensorView<const T, 4>, 2>& extra_warped_image = {}) {
    ObjectiveGrads<T> G;
    G.depth = {g.depth[0], g.depth[1]};
    G.ego_pose = {g.ego_pose[1], g.ego_pose[0]};  // direction d takes P^0_{t->s}
    G.object_pose = {g.object_pose[0], g.object_pose[1]};
    G.height_prior = g.height_prior;
    backward(G, grad_total, {extra_warped_image[0], extra_warped_image[1]});
  }

 private:
  struct DirectionGrads {
    Tensor<T, 4> reconstruction, weight, inconsistency, target_depth, warped_depth_t, warped_image, warped_depth;
    Tensor<T, 4> geometric_mask;
    Tensor<T, 3> translation, object_translation;
  };

  /// The pixels L_g (eq. 20) counts in direction d (Options::geometric_support): M^, or M^ M^0,
  /// which stage_b forms once per evaluation (make_geometric_mask) for the loss and its backward.
  TensorView<const T, 4> geometric_mask(int d) const {
    if (opt_.geometric_support == GeometricSupport::all) return synthesis_.direction(d).valid_mask.cview();
    return grads_[static_cast<std::size_t>(d)].geometric_mask.cview();
  }
  void make_geometric_mask(int d) {
    if (opt_.geometric_support == GeometricSupport::all) return;
    const auto& S = synthesis_.direction(d);
    Tensor<T, 4>& m = grads_[static_cast<std::size_t>(d)].geometric_mask;
    detail::resize(m, S.valid_mask.shape());
    const T* valid = S.valid_mask.data();
    const T* background = S.background.data();
    T* out = m.data();
    for (Index i = 0; i < m.numel(); ++i) out[i] = valid[i] * background[i];
  }

  static double mask_sum(const TensorView<const T, 4>& m, Index b, Index k) {
    double s = 0;
    for (Index y = 0; y < m.size(2); ++y)
      for (Index x = 0; x < m.size(3); ++x) s += double(m(b, k, y, x));
    return s;
  }
  bool valid(Index d, Index b, Index k) const {
    const Index B = batch_.batch / std::max<Index>(cfg_.scheme.size(), 1);
    return valid_[static_cast<std::size_t>((d * B + b) * batch_.slots + k)] != 0;
  }
  /// (direction, image, slot) of re-arranged instance i.
  std::array<Index, 3> locate(Index i) const {
    const Index B = batch_.batch / std::max<Index>(cfg_.scheme.size(), 1);
    const Index img = batch_.image[static_cast<std::size_t>(i)];
    return {img / B, img % B, batch_.slot[static_cast<std::size_t>(i)]};
  }
  /// Direction d's (B, N, 6) block of a (D B, N, 6) slot-layout tensor.
  TensorView<T, 3> direction_view(Tensor<T, 3>& t, int d) const {
    const Index B = batch_.batch / std::max<Index>(cfg_.scheme.size(), 1), N = batch_.slots;
    return TensorView<T, 3>(t.data() + static_cast<Index>(d) * B * N * 6, {B, N, 6});
  }
  TensorView<const T, 3> direction_view(const Tensor<T, 3>& t, int d) const {
    return direction_view(const_cast<Tensor<T, 3>&>(t), d);
  }

  ObjectiveTerms stage_b(T height_prior) {
    const auto& in = synthesis_.inputs();
    const auto F = static_cast<std::size_t>(cfg_.scheme.frames), D = static_cast<std::size_t>(cfg_.scheme.size());
    const Index B = in.image[0].size(0), N = synthesis_.instances_per_image();
    height_prior_ = height_prior;
    std::vector<TensorView<const T, 3>> poses(D);
    for (std::size_t d = 0; d < D; ++d) poses[d] = direction_view(pose_, static_cast<int>(d));
    synthesis_.reconstruct(poses);
    grads_.resize(D);
    ObjectiveTerms t;
    translation_count_ = 0;
    for (std::size_t d = 0; d < D; ++d) {
      const auto& S = synthesis_.direction(static_cast<int>(d));
      t.reconstruction += reconstruction_loss<T>(reconstruction_inputs(static_cast<int>(d)), ws_, opt_) / double(D);
      if (flags_.geometric) {
        make_geometric_mask(static_cast<int>(d));
        t.geometric += geometric_consistency_loss<T>(S.inconsistency.cview(), geometric_mask(static_cast<int>(d)), ws_) / double(D);
      }
      if (N == 0) continue;
      auto& G = grads_[d];
      detail::resize(G.object_translation, {B, N, 3});
      detail::resize(count_buffer_, {B, N});
      for (Index b = 0; b < B; ++b)
        for (Index k = 0; k < N; ++k)
          for (int j = 0; j < 3; ++j) G.object_translation(b, k, j) = poses[d](b, k, j);
      t.translation += translation_prior_loss<T>(translation_inputs(static_cast<int>(d)), ws_, opt_,
                                                 {TensorView<T, 3>(), count_buffer_.view()});
      translation_count_ += count(count_buffer_);
    }
    if (translation_count_ > 0) t.translation /= double(translation_count_);
    t.translation_instances = translation_count_;
    height_counts_.assign(F, 0);
    height_count_ = 0;
    double height_sum = 0;
    for (std::size_t f = 0; f < F; ++f) {
      t.smoothness += smoothness_loss<T>(in.depth[f], in.image[f], ws_, opt_) / double(F);
      if (N == 0) continue;
      detail::resize(count_buffer_, {B, N});
      const double l = height_loss<T>(height_inputs(static_cast<int>(f)), ws_, opt_, {count_buffer_.view(), {}});
      height_counts_[f] = count(count_buffer_);
      height_count_ += height_counts_[f];
      height_sum += l * double(height_counts_[f]);
    }
    if (height_count_ > 0) t.height = height_sum / double(height_count_);
    t.height_instances = height_count_;
    const LossWeights& w = opt_.weights;
    t.total = w.reconstruction * t.reconstruction + w.geometric * t.geometric + w.smoothness * t.smoothness +
              w.translation * t.translation + w.height * t.height;
    return t;
  }

  static Index count(const Tensor<T, 2>& valid) {
    Index n = 0;
    for (T v : valid.storage()) n += v != T(0);
    return n;
  }

  /// Fig. 5's regularisation, in place on a (D B, N, 6) slot tensor: the motions of two directions
  /// in the same temporal direction (SynthesisScheme::same_motion) are replaced by their mean where
  /// the instance is valid in both; forward variants only. The map is symmetric: its own adjoint.
  void average_same_motion(Tensor<T, 3>& t) const {
    if (!flags_.forward_objects) return;
    const Index B = batch_.batch / std::max<Index>(cfg_.scheme.size(), 1), N = batch_.slots;
    for (const auto& pr : cfg_.scheme.same_motion)
      for (Index b = 0; b < B; ++b)
        for (Index k = 0; k < N; ++k) {
          if (!valid(pr[0], b, k) || !valid(pr[1], b, k)) continue;
          for (int j = 0; j < 6; ++j) {
            T& a = t(pr[0] * B + b, k, j);
            T& c = t(pr[1] * B + b, k, j);
            a = c = T(0.5) * (a + c);
          }
        }
  }

  /// The adjoint of evaluate(motion)'s mapping, scaled per instance (§3.3) when configured.
  void motion_backward(const TensorView<T, 2>& out) {
    constexpr const char* fn = "Objective::backward";
    if (!from_motion_) detail::fail(fn, "object_motion gradients need evaluate(motion) (the re-arranged batch)");
    detail::check_shape(fn, "object_motion", out, {batch_.total(), 6});
    Tensor<T, 3> g = g_pose_;
    average_same_motion(g);  // its own adjoint
    for (Index i = 0; i < batch_.total(); ++i) {
      Vector6<T> gp;
      for (int j = 0; j < 6; ++j) gp(j) = g(batch_.image[static_cast<std::size_t>(i)], batch_.slot[static_cast<std::size_t>(i)], j);
      if (swapped(i)) {
        Vector6<T> p;
        for (int j = 0; j < 6; ++j) p(j) = motion_(i, j);
        Eigen::Matrix<T, 6, 6> J;
        pose_inverse<T>(p, J);
        gp = (J.transpose() * gp).eval();
      }
      const T s = cfg_.normalise_instance_gradients ? static_cast<T>(batch_.gradient_scale(i)) : T(1);
      for (int j = 0; j < 6; ++j) out(i, j) = s * gp(j);
    }
  }

  ReconstructionInputs<T> reconstruction_inputs(int d) const {
    const auto& S = synthesis_.direction(d);
    const auto t = static_cast<std::size_t>(cfg_.scheme.directions[static_cast<std::size_t>(d)].target);
    return {synthesis_.inputs().image[t], S.reconstruction.cview(),
            flags_.geometric ? S.weight.cview() : S.valid_mask.cview(), S.valid_mask.cview()};
  }
  /// L_t of direction d: t(P^k_{t->s}) against t_p = mean X_fw - mean X_t.
  TranslationPriorInputs<T> translation_inputs(int d) const {
    const auto& S = synthesis_.direction(d);
    const auto t = static_cast<std::size_t>(cfg_.scheme.directions[static_cast<std::size_t>(d)].target);
    return {grads_[static_cast<std::size_t>(d)].object_translation.cview(), synthesis_.inputs().depth[t],
            synthesis_.inputs().masks[t], S.warped_depth.cview(), S.warped_masks.cview(), synthesis_.inputs().K};
  }
  HeightLossInputs<T> height_inputs(int f) const {
    const auto& in = synthesis_.inputs();
    return {in.depth[static_cast<std::size_t>(f)], in.masks[static_cast<std::size_t>(f)], in.K, height_prior_};
  }

  Options opt_;
  ObjectiveConfig cfg_;
  VariantFlags flags_;
  InstanceWiseSynthesis<T> synthesis_;
  InstanceBatch batch_;
  std::vector<char> swapped_, valid_;
  Tensor<T, 3> pose_, g_pose_;
  TensorView<const T, 2> motion_;
  bool from_motion_ = false;
  T height_prior_ = T(0);
  Index translation_count_ = 0, height_count_ = 0;
  std::vector<Index> height_counts_;
  Tensor<T, 2> count_buffer_;
  Tensor<T, 4> frame_grad_;
  LossWorkspace<T> ws_;
  std::vector<DirectionGrads> grads_;
};

}  // namespace insta_dm
