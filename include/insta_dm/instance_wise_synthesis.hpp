// insta_dm/instance_wise_synthesis.hpp: the instance-wise view synthesis of a training sample in
// every direction of its scheme (paper eq. 5-18, Fig. 5), holding every intermediate and workspace.
//
// A sample is F frames (2: a pair; 3: t-1, t, t+1, the paper's three-frame cyclic training) and a
// list of directions s -> t (SynthesisScheme). For direction d:
//   stage A  warp(frames)             M^0 = background_mask(M_s, M_t) (eq. 5), then the forward warp of
//                                     I_s, D_s, M_s with P^0_{s->t} (eq. 7, 8) and round_masks (eq. 13):
//                                     the intermediate frame I^fw, D^fw, M^fw, which Obj-PoseNet sees;
//   stage B  reconstruct(object_pose) instance_reconstruction (instance_synthesis.hpp, eq. 10-18) with
//                                     P^0_{t->s} and the object motions P^k_{t->s} (B, N, 6);
//   backward                          both stages back to the depths, ego poses and object poses.
// Without instances (SynthesisMode::instances false) every pixel is background and N is taken as 0;
// with inverse object warping (forward_objects false, Table 3's "inverse" rows) stage A is the
// identity: the "intermediate frame" is the source frame itself.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "detail/check.hpp"
#include "forward_warp.hpp"
#include "instance_synthesis.hpp"
#include "masks.hpp"
#include "options.hpp"
#include "tensor.hpp"

namespace insta_dm {

/// One warping direction of a sample: frame `target` is synthesised from frame `source`.
struct WarpDirection {
  int source = 0, target = 1;
};

/// The frames of a training sample and the directions it is trained in.
struct SynthesisScheme {
  int frames = 2;
  std::vector<WarpDirection> directions{{0, 1}, {1, 0}};
  /// Pairs of directions whose object motions are averaged (Fig. 5: "two motions in the same
  /// direction"), where an instance is valid in both.
  std::vector<std::array<int, 2>> same_motion;

  /// Two frames, both directions: (0 -> 1), (1 -> 0).
  static SynthesisScheme pair() { return {}; }
  /// The paper's three-frame cyclic training (§4.1, Fig. 5): frames 0, 1, 2 = t-1, t, t+1, target
  /// and references in both directions, (0 -> 1), (1 -> 0), (2 -> 1), (1 -> 2). The object motions
  /// of directions 0 and 3 (target to the earlier frame: t -> t-1 and t+1 -> t) are averaged, and so
  /// are those of 1 and 2 (t-1 -> t and t -> t+1).
  static SynthesisScheme three_frame() { return {3, {{0, 1}, {1, 0}, {2, 1}, {1, 2}}, {{0, 3}, {1, 2}}}; }

  Index size() const { return static_cast<Index>(directions.size()); }
  /// The index of the direction t -> s of direction d (every scheme here has both).
  int reverse(int d) const {
    const WarpDirection w = directions[static_cast<std::size_t>(d)];
    for (std::size_t e = 0; e < directions.size(); ++e)
      if (directions[e].source == w.target && directions[e].target == w.source) return static_cast<int>(e);
    detail::fail("SynthesisScheme::reverse", "direction " + std::to_string(d) + " has no reverse in the scheme");
  }
  /// std::invalid_argument unless every direction names two different frames in [0, frames) and
  /// has its reverse.
  void check(const char* fn) const {
    if (frames < 2) detail::fail(fn, "the scheme needs at least 2 frames, got " + std::to_string(frames));
    for (std::size_t d = 0; d < directions.size(); ++d) {
      const WarpDirection w = directions[d];
      if (w.source < 0 || w.source >= frames || w.target < 0 || w.target >= frames || w.source == w.target)
        detail::fail(fn, "direction " + std::to_string(d) + " must name two different frames in [0, " +
                             std::to_string(frames) + "), got " + std::to_string(w.source) + " -> " +
                             std::to_string(w.target));
    }
    for (std::size_t d = 0; d < directions.size(); ++d) (void)reverse(static_cast<int>(d));
    for (const auto& p : same_motion)
      for (int d : p)
        if (d < 0 || d >= static_cast<int>(directions.size()))
          detail::fail(fn, "same_motion names direction " + std::to_string(d) + ", the scheme has " +
                               std::to_string(directions.size()));
  }
};

/// Which parts of the instance-wise method run (the rows of Table 3; objective.hpp's Variant).
struct SynthesisMode {
  bool instances = true;        ///< instance masks used; false: every pixel is background
  bool forward_objects = true;  ///< objects through the forward-warped intermediate frame, else from I_s
};

/// The frames of a sample and their predicted depths and ego-motions; the views must stay valid
/// until the backward pass returns.
template <class T>
struct SampleInputs {
  std::vector<TensorView<const T, 4>> image;     ///< per frame (B, C, H, W)
  std::vector<TensorView<const T, 4>> depth;     ///< per frame (B, 1, H, W)
  std::vector<TensorView<const T, 4>> masks;     ///< per frame (B, N, H, W), channel k = the same object
  std::vector<TensorView<const T, 2>> ego_pose;  ///< per direction d: P^0_{t->s} (B, 6)
  TensorView<const T, 3> K;                      ///< (B, 3, 3)
};

/// The frames of one training pair (the pair scheme). Index 0 is frame 1, index 1 frame 2;
/// direction d synthesises frame 1 - d from frame d.
template <class T>
struct SynthesisInputs {
  std::array<TensorView<const T, 4>, 2> image;     ///< I_1, I_2 (B, C, H, W)
  std::array<TensorView<const T, 4>, 2> depth;     ///< D_1, D_2 (B, 1, H, W)
  std::array<TensorView<const T, 4>, 2> masks;     ///< M_1, M_2 (B, N, H, W), matched ids
  std::array<TensorView<const T, 2>, 2> ego_pose;  ///< P^0_{1->2}, P^0_{2->1} (B, 6)
  TensorView<const T, 3> K;                        ///< (B, 3, 3)

  /// As SampleInputs of the pair scheme: direction d = (d -> 1 - d) takes P^0_{t->s} = ego_pose[1 - d].
  SampleInputs<T> sample() const {
    return {{image[0], image[1]}, {depth[0], depth[1]}, {masks[0], masks[1]}, {ego_pose[1], ego_pose[0]}, K};
  }
};

/// Upstream gradients of stage B per direction (undefined = zero).
template <class T>
struct ReconstructionGrads {
  std::vector<TensorView<const T, 4>> reconstruction;  ///< (B, C, H, W)
  std::vector<TensorView<const T, 4>> inconsistency;   ///< (B, 1, H, W)
  std::vector<TensorView<const T, 4>> weight;          ///< (B, 1, H, W)
};

/// Gradients of a sample's inputs; every defined view is overwritten.
template <class T>
struct SampleGrads {
  std::vector<TensorView<T, 4>> depth;        ///< per frame (B, 1, H, W)
  std::vector<TensorView<T, 2>> ego_pose;     ///< per direction: dL/dP^0_{t->s} (B, 6)
  std::vector<TensorView<T, 3>> object_pose;  ///< per direction: dL/dP^k_{t->s} (B, N, 6)
};

/// Gradients of one direction's outputs in the pair API (undefined = zero), plus any gradient that
/// reaches the forward-warped image through the Obj-PoseNet input (eq. 9) or the forward-warped
/// depth (L_t).
template <class T>
struct SynthesisGradOutputs {
  std::array<TensorView<const T, 4>, 2> reconstruction;  ///< per direction (B, C, H, W)
  std::array<TensorView<const T, 4>, 2> inconsistency;   ///< (B, 1, H, W)
  std::array<TensorView<const T, 4>, 2> weight;          ///< (B, 1, H, W)
  std::array<TensorView<const T, 4>, 2> warped_image;    ///< (B, C, H, W)
  std::array<TensorView<const T, 4>, 2> warped_depth;    ///< (B, 1, H, W), e.g. from L_t
};

template <class T>
struct SynthesisGradInputs {
  std::array<TensorView<T, 4>, 2> depth;        ///< D_1, D_2 (B, 1, H, W)
  std::array<TensorView<T, 2>, 2> ego_pose;     ///< P^0_{1->2}, P^0_{2->1} (B, 6)
  std::array<TensorView<T, 3>, 2> object_pose;  ///< per direction: P^k_{t->s} (B, N, 6)
};

namespace detail {
template <class T, int R>
void resize(Tensor<T, R>& t, const std::array<Index, static_cast<std::size_t>(R)>& shape) {
  if (t.shape() != shape) t = Tensor<T, R>(shape);
}
template <class T>
void fill(const TensorView<T, 4>& v, T value) {
  for (Index b = 0; b < v.size(0); ++b)
    for (Index c = 0; c < v.size(1); ++c)
      for (Index y = 0; y < v.size(2); ++y)
        for (Index x = 0; x < v.size(3); ++x) v(b, c, y, x) = value;
}
/// dst += src (same shape).
template <class T>
void add_to(const TensorView<T, 4>& dst, const TensorView<const T, 4>& src) {
  for (Index b = 0; b < dst.size(0); ++b)
    for (Index c = 0; c < dst.size(1); ++c)
      for (Index y = 0; y < dst.size(2); ++y)
        for (Index x = 0; x < dst.size(3); ++x) dst(b, c, y, x) += src(b, c, y, x);
}
template <class T>
void copy_to(const TensorView<T, 4>& dst, const TensorView<const T, 4>& src) {
  for (Index b = 0; b < dst.size(0); ++b)
    for (Index c = 0; c < dst.size(1); ++c)
      for (Index y = 0; y < dst.size(2); ++y)
        for (Index x = 0; x < dst.size(3); ++x) dst(b, c, y, x) = src(b, c, y, x);
}
template <class T, int R>
void zero(const TensorView<T, R>& v) {
  if (!v.defined()) return;
  if constexpr (R == 2) {
    for (Index i = 0; i < v.size(0); ++i)
      for (Index j = 0; j < v.size(1); ++j) v(i, j) = T(0);
  } else if constexpr (R == 3) {
    for (Index i = 0; i < v.size(0); ++i)
      for (Index j = 0; j < v.size(1); ++j)
        for (Index k = 0; k < v.size(2); ++k) v(i, j, k) = T(0);
  } else {
    fill(v, T(0));
  }
}
}  // namespace detail

/// Stage A and B of every direction of a sample, and their backward.
template <class T>
class InstanceWiseSynthesis {
 public:
  struct Direction {
    Tensor<T, 4> background, warped_image, warped_depth, warped_valid, warped_masks;
    Tensor<std::int32_t, 4> source_index;
    Tensor<T, 4> reconstruction, valid_mask, inconsistency, weight, propagated_masks;
    TensorView<const T, 3> object_pose;
    ForwardWarpWorkspace<T> forward_ws;
    InstanceReconstructionWorkspace reconstruction_ws;
    Tensor<T, 4> g_source_depth, g_target_depth, g_warped_image, g_warped_depth, g_fw_depth;
    Tensor<T, 2> g_ego_bg, g_ego_fw;
  };

  explicit InstanceWiseSynthesis(Options options = {}, SynthesisScheme scheme = SynthesisScheme::pair(),
                                 SynthesisMode mode = {})
      : opt_(options), scheme_(std::move(scheme)), mode_(mode) {
    scheme_.check("InstanceWiseSynthesis");
    dir_.resize(static_cast<std::size_t>(scheme_.size()));
  }
  const Options& options() const { return opt_; }
  const SynthesisScheme& scheme() const { return scheme_; }
  const SynthesisMode& mode() const { return mode_; }
  const Direction& direction(int d) const { return dir_.at(static_cast<std::size_t>(d)); }
  /// The inputs of the last warp (masks with N = 0 channels without instances).
  const SampleInputs<T>& inputs() const { return in_; }
  /// The instances per image of the last warp (0 without instances).
  Index instances_per_image() const { return in_.masks.empty() ? 0 : in_.masks[0].size(1); }

  /// Stage A of every direction. The views in `in` must stay valid until backward returns.
  void warp(const SampleInputs<T>& in) {
    constexpr const char* fn = "InstanceWiseSynthesis::warp";
    const auto F = static_cast<std::size_t>(scheme_.frames), D = static_cast<std::size_t>(scheme_.size());
    if (in.image.size() != F || in.depth.size() != F || in.masks.size() != F)
      detail::fail(fn, "expected " + std::to_string(F) + " images, depths and masks, got " +
                           std::to_string(in.image.size()) + ", " + std::to_string(in.depth.size()) + ", " +
                           std::to_string(in.masks.size()));
    if (in.ego_pose.size() != D)
      detail::fail(fn, "expected " + std::to_string(D) + " ego poses (one per direction), got " +
                           std::to_string(in.ego_pose.size()));
    detail::check_shape(fn, "image[0]", in.image[0], {detail::kAny, detail::kAny, detail::kAny, detail::kAny});
    const Index B = in.image[0].size(0), C = in.image[0].size(1), H = in.image[0].size(2), W = in.image[0].size(3);
    detail::check_shape(fn, "masks[0]", in.masks[0], {B, detail::kAny, H, W});
    const Index N = mode_.instances ? in.masks[0].size(1) : 0;
    for (std::size_t f = 0; f < F; ++f) {
      const std::string i = "[" + std::to_string(f) + "]";
      detail::check_shape(fn, ("image" + i).c_str(), in.image[f], {B, C, H, W});
      detail::check_shape(fn, ("depth" + i).c_str(), in.depth[f], {B, 1, H, W});
      detail::check_shape(fn, ("masks" + i).c_str(), in.masks[f], {B, in.masks[0].size(1), H, W});
    }
    in_ = in;
    if (!mode_.instances)
      for (auto& m : in_.masks) m = TensorView<const T, 4>(m.data(), {B, 0, H, W}, m.strides());
    for (std::size_t d = 0; d < D; ++d) {
      auto& Dd = dir_[d];
      const auto [s, t] = frames_of(static_cast<int>(d));
      detail::resize(Dd.background, {B, 1, H, W});
      detail::resize(Dd.warped_image, {B, C, H, W});
      detail::resize(Dd.warped_depth, {B, 1, H, W});
      detail::resize(Dd.warped_valid, {B, 1, H, W});
      detail::resize(Dd.warped_masks, {B, N, H, W});
      detail::resize(Dd.source_index, {B, 1, H, W});
      background_mask<T>(in_.masks[s], in_.masks[t], Dd.background.view());
      if (forward_warps()) {
        forward_warp<T>(forward_inputs(static_cast<int>(d)), forward_outputs(static_cast<int>(d)), Dd.forward_ws, opt_);
        round_masks<T>(Dd.warped_masks.view(), opt_.mask_rounding);
      } else {  // stage A is the identity
        detail::copy_to(Dd.warped_image.view(), in_.image[s]);
        detail::copy_to(Dd.warped_depth.view(), in_.depth[s]);
        detail::copy_to(Dd.warped_masks.view(), in_.masks[s]);
        detail::fill(Dd.warped_valid.view(), T(1));
      }
    }
  }

  /// Stage B of every direction with object_pose[d] = P^k_{t->s} of direction d (B, N, 6).
  void reconstruct(const std::vector<TensorView<const T, 3>>& object_pose) {
    constexpr const char* fn = "InstanceWiseSynthesis::reconstruct";
    if (in_.image.empty()) detail::fail(fn, "call warp() first");
    if (object_pose.size() != dir_.size())
      detail::fail(fn, "expected " + std::to_string(dir_.size()) + " object poses (one per direction), got " +
                           std::to_string(object_pose.size()));
    for (std::size_t d = 0; d < dir_.size(); ++d) {
      auto& D = dir_[d];
      D.object_pose = object_pose[d];
      const auto sh = D.warped_image.shape();
      detail::resize(D.reconstruction, sh);
      detail::resize(D.valid_mask, {sh[0], 1, sh[2], sh[3]});
      detail::resize(D.inconsistency, {sh[0], 1, sh[2], sh[3]});
      detail::resize(D.weight, {sh[0], 1, sh[2], sh[3]});
      detail::resize(D.propagated_masks, D.warped_masks.shape());
      instance_reconstruction<T>(reconstruction_inputs(static_cast<int>(d)),
                                 {D.reconstruction.view(), D.valid_mask.view(), D.inconsistency.view(),
                                  D.weight.view(), D.propagated_masks.view()},
                                 opt_);
    }
  }

  /// The backward of stage B: adds to out.depth and out.ego_pose (the background's P^0_{t->s});
  /// overwrites out.object_pose and g_warped_image / g_warped_depth per direction ((B, C, H, W),
  /// (B, 1, H, W)): the gradients of stage A's outputs.
  void reconstruct_backward(const ReconstructionGrads<T>& g, const SampleGrads<T>& out,
                            const std::vector<TensorView<T, 4>>& g_warped_image,
                            const std::vector<TensorView<T, 4>>& g_warped_depth) {
    const auto sh = dir_[0].warped_image.shape();
    const Index B = sh[0], H = sh[2], W = sh[3];
    for (std::size_t d = 0; d < dir_.size(); ++d) {
      auto& D = dir_[d];
      const auto [s, t] = frames_of(static_cast<int>(d));
      detail::resize(D.g_source_depth, {B, 1, H, W});
      detail::resize(D.g_target_depth, {B, 1, H, W});
      detail::resize(D.g_ego_bg, {B, 6});
      instance_reconstruction_backward<T>(
          reconstruction_inputs(static_cast<int>(d)), {at(g.reconstruction, d), at(g.inconsistency, d), at(g.weight, d)},
          {{}, D.g_source_depth.view(), D.g_target_depth.view(), D.g_ego_bg.view(), g_warped_image[d],
           g_warped_depth[d], at(out.object_pose, d)},
          D.reconstruction_ws, opt_);
      if (auto v = at(out.depth, static_cast<std::size_t>(s)); v.defined()) detail::add_to(v, D.g_source_depth.cview());
      if (auto v = at(out.depth, static_cast<std::size_t>(t)); v.defined()) detail::add_to(v, D.g_target_depth.cview());
      if (auto v = at(out.ego_pose, d); v.defined())
        for (Index b = 0; b < B; ++b)
          for (Index j = 0; j < 6; ++j) v(b, j) += D.g_ego_bg(b, j);
    }
  }

  /// The backward of stage A from the gradients of its outputs per direction (undefined = zero):
  /// adds to out.depth (D_s) and out.ego_pose (P^0_{s->t}, the reverse direction's slot).
  void warp_backward(const std::vector<TensorView<const T, 4>>& g_warped_image,
                     const std::vector<TensorView<const T, 4>>& g_warped_depth, const SampleGrads<T>& out) {
    const auto sh = dir_[0].warped_image.shape();
    const Index B = sh[0], H = sh[2], W = sh[3];
    for (std::size_t d = 0; d < dir_.size(); ++d) {
      auto& D = dir_[d];
      const int s = frames_of(static_cast<int>(d))[0];
      const auto gd = at(out.depth, static_cast<std::size_t>(s));
      const auto gi = at(g_warped_image, d), gw = at(g_warped_depth, d);
      if (!forward_warps()) {  // identity: the image is data, the depth is D_s
        if (gd.defined() && gw.defined()) detail::add_to(gd, gw);
        continue;
      }
      if (!gi.defined() && !gw.defined()) continue;
      detail::resize(D.g_fw_depth, {B, 1, H, W});
      detail::resize(D.g_ego_fw, {B, 6});
      forward_warp_backward<T>(forward_inputs(static_cast<int>(d)), forward_outputs(static_cast<int>(d)), {gi, gw},
                               {{}, D.g_fw_depth.view(), D.g_ego_fw.view()}, D.forward_ws, opt_);
      if (gd.defined()) detail::add_to(gd, D.g_fw_depth.cview());
      if (auto v = at(out.ego_pose, static_cast<std::size_t>(scheme_.reverse(static_cast<int>(d)))); v.defined())
        for (Index b = 0; b < B; ++b)
          for (Index j = 0; j < 6; ++j) v(b, j) += D.g_ego_fw(b, j);
    }
  }

  /// Both stages back to the depths, ego poses and object poses (every defined view overwritten).
  /// extra_warped_image / extra_warped_depth[d], where given, are gradients that reach stage A's
  /// outputs other than through stage B (the Obj-PoseNet input, eq. 9; L_t).
  void backward(const ReconstructionGrads<T>& g, const SampleGrads<T>& out,
                const std::vector<TensorView<const T, 4>>& extra_warped_image = {},
                const std::vector<TensorView<const T, 4>>& extra_warped_depth = {}) {
    for (const auto& v : out.depth) detail::zero(v);
    for (const auto& v : out.ego_pose) detail::zero(v);
    std::vector<TensorView<T, 4>> gi(dir_.size()), gw(dir_.size());
    std::vector<TensorView<const T, 4>> ci(dir_.size()), cw(dir_.size());
    for (std::size_t d = 0; d < dir_.size(); ++d) {
      auto& D = dir_[d];
      detail::resize(D.g_warped_image, D.warped_image.shape());
      detail::resize(D.g_warped_depth, D.warped_depth.shape());
      detail::zero(D.g_warped_image.view());
      detail::zero(D.g_warped_depth.view());
      gi[d] = D.g_warped_image.view();
      gw[d] = D.g_warped_depth.view();
    }
    reconstruct_backward(g, out, gi, gw);
    for (std::size_t d = 0; d < dir_.size(); ++d) {
      if (auto e = at(extra_warped_image, d); e.defined()) detail::add_to(gi[d], e);
      if (auto e = at(extra_warped_depth, d); e.defined()) detail::add_to(gw[d], e);
      ci[d] = gi[d];
      cw[d] = gw[d];
    }
    warp_backward(ci, cw, out);
  }

  // The pair API (SynthesisInputs, arrays of two), kept for its callers.
  void warp(const SynthesisInputs<T>& in) { warp(in.sample()); }
  template <std::size_t D>  // (deduced: a braced list goes to the vector overload)
  void reconstruct(const std::array<TensorView<const T, 3>, D>& object_pose) {
    reconstruct(std::vector<TensorView<const T, 3>>(object_pose.begin(), object_pose.end()));
  }
  void backward(const SynthesisGradOutputs<T>& g, const SynthesisGradInputs<T>& out) {
    backward({{g.reconstruction[0], g.reconstruction[1]}, {g.inconsistency[0], g.inconsistency[1]},
              {g.weight[0], g.weight[1]}},
             {{out.depth[0], out.depth[1]}, {out.ego_pose[1], out.ego_pose[0]}, {out.object_pose[0], out.object_pose[1]}},
             {g.warped_image[0], g.warped_image[1]}, {g.warped_depth[0], g.warped_depth[1]});
  }

 private:
  template <class V>
  static V at(const std::vector<V>& v, std::size_t i) {
    return i < v.size() ? v[i] : V();
  }
  std::array<int, 2> frames_of(int d) const {
    const WarpDirection w = scheme_.directions[static_cast<std::size_t>(d)];
    return {w.source, w.target};
  }
  bool forward_warps() const { return mode_.forward_objects && instances_per_image() > 0; }
  ForwardWarpInputs<T> forward_inputs(int d) const {
    const auto [s, t] = frames_of(d);
    (void)t;
    return {in_.image[static_cast<std::size_t>(s)], in_.depth[static_cast<std::size_t>(s)],
            in_.ego_pose[static_cast<std::size_t>(scheme_.reverse(d))], in_.K, in_.masks[static_cast<std::size_t>(s)]};
  }
  ForwardWarpOutputs<T> forward_outputs(int d) {
    auto& D = dir_[static_cast<std::size_t>(d)];
    return {D.warped_image.view(), D.warped_depth.view(), D.warped_valid.view(), D.warped_masks.view(),
            D.source_index.view()};
  }
  InstanceReconstructionInputs<T> reconstruction_inputs(int d) const {
    const auto& D = dir_[static_cast<std::size_t>(d)];
    const auto [s, t] = frames_of(d);
    const auto si = static_cast<std::size_t>(s), ti = static_cast<std::size_t>(t);
    return {in_.image[si],         in_.depth[si],         in_.depth[ti],          D.background.cview(),
            in_.ego_pose[static_cast<std::size_t>(d)], D.warped_image.cview(), D.warped_depth.cview(),
            D.warped_masks.cview(), D.object_pose,          in_.K};
  }

  Options opt_;
  SynthesisScheme scheme_;
  SynthesisMode mode_;
  SampleInputs<T> in_;
  std::vector<Direction> dir_;
};

}  // namespace insta_dm
