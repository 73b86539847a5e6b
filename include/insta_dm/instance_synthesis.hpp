// insta_dm/instance_synthesis.hpp: instance-wise view synthesis and geometric consistency,
// paper eq. 10-18, with the analytic backward.
//
// Synthesising the target frame t from the source frame s happens in two stages with the
// Obj-PoseNet in between:
//   A. forward_warp (forward_warp.hpp) of I_s and its masks with D_s and the ego-motion P^0_{s->t}
//      (eq. 7, 8), then round_masks (masks.hpp): the intermediate frame I^fw, D^fw, M^fw;
//      instance_images gives the Obj-PoseNet inputs (eq. 9), which predicts P^k_{t->s}.
//   B. instance_reconstruction (this file), for every target pixel p with depth D_t(p):
//        background (eq. 10)   I^iw,0 = M^0 (.) F_iw(I_s, D_t, P^0_{t->s})
//        instance k (eq. 11)   I^{fw->iw,k} = F_iw(M^{fw,k} (.) I^fw, D_t, P^k_{t->s})
//        masks (eq. 13)        M^k = round(F_iw(M^{fw,k}, D_t, P^k_{t->s}))   (Options::mask_rounding)
//        image (eq. 12)        I^ = I^iw,0 + sum_k I^{fw->iw,k}
//        valid (eq. 14)        M^ = M^0 [p_s in view] + sum_k M^k   (Options::background_validity)
//        inconsistency (17-19) Ddiff = M^0 dd(D^iw,0, D^sc,0) + sum_k M^k dd(D^{fw->iw,k}, D^sc,k)
//                              dd(a, b) = |a - b| / (a + b), where D^iw,0 = D_s sampled with the
//                              background motion, D^{fw->iw,k} = D^fw sampled with P^k, and D^sc the
//                              computed depths of the two inverse warps (inverse_warp.hpp)
//        weight (eq. 18)       V = (1 - Ddiff) (.) M^
// dd is depth_inconsistency (depth_inconsistency.hpp). Out-of-view samples read 0 (zeros padding),
// so they get dd = 1 and V = 0 on their own; by default they are also outside M^, so that they count
// in neither L_g nor the normalisers (BackgroundValidity::mask keeps them in M^).
// An instance k of image b contributes only where its warped mask M^{fw,k} can be read: pixels
// whose p_s falls outside the mask's bounding box (plus one pixel) are skipped, so sampling work
// is bounded by the instances' extents; reprojection (a few flops per pixel and instance) is not.
// Options::object_motion = translation_only (the released code) uses [t^k, r^0] for instance k:
// its rotation is the ego rotation, which then receives that rotation gradient.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "camera.hpp"
#include "depth_inconsistency.hpp"
#include "detail/camera_checks.hpp"
#include "detail/check.hpp"
#include "detail/reprojection.hpp"
#include "forward_warp.hpp"
#include "inverse_warp.hpp"
#include "masks.hpp"
#include "options.hpp"
#include "parallel.hpp"
#include "sampling.hpp"
#include "se3.hpp"
#include "tensor.hpp"

namespace insta_dm {

/// The largest number of instances per image instance_reconstruction accepts (N of the masks).
constexpr Index kMaxInstancesPerImage = 32;

template <class T>
struct InstanceReconstructionInputs {
  TensorView<const T, 4> source_image;  ///< I_s (B, C, H, W)
  TensorView<const T, 4> source_depth;  ///< D_s (B, 1, H, W)
  TensorView<const T, 4> target_depth;  ///< D_t (B, 1, H, W)
  TensorView<const T, 4> background;    ///< M^0_{s,t} (B, 1, H, W), eq. 5
  TensorView<const T, 2> ego_pose;      ///< P^0_{t->s} (B, 6)
  TensorView<const T, 4> warped_image;  ///< I^fw_{s->t} (B, C, H, W), stage A
  TensorView<const T, 4> warped_depth;  ///< D^fw_{s->t} (B, 1, H, W), stage A
  TensorView<const T, 4> warped_masks;  ///< M^fw_{s->t} (B, N, H, W), stage A, rounded
  TensorView<const T, 3> object_pose;   ///< P^k_{t->s} (B, N, 6)
  TensorView<const T, 3> K;             ///< (B, 3, 3)
};

template <class T>
struct InstanceReconstructionOutputs {
  TensorView<T, 4> reconstruction;    ///< I^_{s->t}, eq. 12 (B, C, H, W)
  TensorView<T, 4> valid_mask;        ///< M^_{s->t}, eq. 14 (B, 1, H, W)
  TensorView<T, 4> inconsistency;     ///< D^diff_{s->t}, eq. 17 (B, 1, H, W)
  TensorView<T, 4> weight;            ///< V_{s->t}, eq. 18 (B, 1, H, W)
  TensorView<T, 4> propagated_masks;  ///< optional: M^{fw->iw,k}, eq. 13 (B, N, H, W)
};

/// Upstream gradients; undefined means zero. M^ and the propagated masks have none (rounded).
template <class T>
struct InstanceReconstructionGradOutputs {
  TensorView<const T, 4> reconstruction;  ///< (B, C, H, W)
  TensorView<const T, 4> inconsistency;   ///< (B, 1, H, W)
  TensorView<const T, 4> weight;          ///< (B, 1, H, W)
};

/// Gradients to fill (overwritten); undefined ones are not computed.
template <class T>
struct InstanceReconstructionGradInputs {
  TensorView<T, 4> source_image;  ///< (B, C, H, W)
  TensorView<T, 4> source_depth;  ///< (B, 1, H, W)
  TensorView<T, 4> target_depth;  ///< (B, 1, H, W)
  TensorView<T, 2> ego_pose;      ///< (B, 6)
  TensorView<T, 4> warped_image;  ///< (B, C, H, W)
  TensorView<T, 4> warped_depth;  ///< (B, 1, H, W)
  TensorView<T, 3> object_pose;   ///< (B, N, 6)
};

struct InstanceReconstructionWorkspace {
  std::vector<double> row_sums;  // (B, 1 + N, 12) pose sums per image: ego, then each instance
};

namespace detail {

template <class T>
struct InstanceFrame {
  ReprojectionFrame<T> proj;
  Vector6<T> pose;      // the pose actually used (translation-only: ego rotation)
  Index x0, x1, y0, y1;  // bounding box of M^fw,k; empty when x0 > x1
};

template <class T>
struct SynthesisFrames {
  std::vector<Matrix3<T>> K;
  std::vector<ReprojectionFrame<T>> ego;
  std::vector<Vector6<T>> ego_pose;
  std::vector<InstanceFrame<T>> inst;  // (B, N)
};

template <class T>
SynthesisFrames<T> synthesis_frames(const InstanceReconstructionInputs<T>& in, const Options& opt, Index B, Index N,
                                    Index H, Index W) {
  SynthesisFrames<T> f;
  f.inst.resize(static_cast<std::size_t>(B * N));
  for (Index b = 0; b < B; ++b) {
    const Matrix3<T> K = read_matrix3(in.K, b);
    const Vector6<T> ego = read_pose(in.ego_pose, b);
    f.K.push_back(K);
    f.ego_pose.push_back(ego);
    f.ego.push_back(reprojection_frame<T>(K, K, euler2mat<T>(ego.template tail<3>()), ego.template head<3>()));
    for (Index k = 0; k < N; ++k) {
      auto& fi = f.inst[static_cast<std::size_t>(b * N + k)];
      for (int j = 0; j < 6; ++j) fi.pose(j) = in.object_pose(b, k, j);
      if (opt.object_motion == ObjectMotion::translation_only) fi.pose.template tail<3>() = ego.template tail<3>();
      fi.proj = reprojection_frame<T>(K, K, euler2mat<T>(fi.pose.template tail<3>()), fi.pose.template head<3>());
    }
  }
  // Bounding boxes of the warped masks.
  INSTA_DM_OMP(parallel for schedule(dynamic, 1))
  for (Index i = 0; i < B * N; ++i) {
    const Index b = i / N, k = i % N;
    Index x0 = W, x1 = -1, y0 = H, y1 = -1;
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x)
        if (in.warped_masks(b, k, y, x) != T(0)) {
          x0 = std::min(x0, x);
          x1 = std::max(x1, x);
          y0 = std::min(y0, y);
          y1 = std::max(y1, y);
        }
    auto& fi = f.inst[static_cast<std::size_t>(i)];
    fi.x0 = x0;
    fi.x1 = x1;
    fi.y0 = y0;
    fi.y1 = y1;
  }
  return f;
}

/// Everything of one target pixel: the background sample and each instance's.
template <class T>
struct PixelSample {
  Reprojection<T> r;
  BilinearStencil<T> s;
  T mask = T(0);      // background mask, or the rounded propagated instance mask
  T a = T(0), b = T(0), dd = T(0), dd_da = T(0), dd_db = T(0);  // dd(a, b), a sampled, b = Z
  bool active = false;  // instance: p_s near the mask's bounding box
};

template <class T>
struct PixelEvaluation {
  PixelSample<T> bg;
  std::array<PixelSample<T>, kMaxInstancesPerImage> inst;
  T valid = T(0);   // M^
  T incons = T(0);  // Ddiff
};

/// dd(a, b) of one sample (eq. 16): a = `depth` at p_s, read with the sample's stencil when `depth`
/// has the layout of `stencil_map` (the map the stencil was built for), b = Z.
template <class T>
INSTA_DM_ALWAYS_INLINE void sample_inconsistency(PixelSample<T>& s, const TensorView<const T, 4>& depth,
                          const TensorView<const T, 4>& stencil_map, Index b, Index H, Index W, Padding padding) {
  const bool same = depth.stride(2) == stencil_map.stride(2) && depth.stride(3) == stencil_map.stride(3);
  const auto sd = same ? s.s : bilinear_stencil(s.r.u, s.r.v, H, W, depth.stride(2), depth.stride(3), padding);
  s.a = sd.sample(&depth(b, 0, 0, 0));
  s.b = s.r.z;
  s.dd = depth_inconsistency_partials<T>(s.a, s.b, s.dd_da, s.dd_db);
}

/// Pixels per chunk of the row passes of the reconstruction (stack buffers).
constexpr Index kRowChunk = 256;

/// For the pixels x0 .. x0 + n - 1 of row y of image b: bit k of cand[j] is set where instance k's
/// p_s falls near its mask's bounding box, the test of evaluate_pixel on the same coordinates
/// (detail::reproject_row, bit-identical to reproject_pixel), a row at a time and vectorised, so
/// that the per-pixel work of an instance is spent only near it.
template <class T>
void instance_candidates(const InstanceReconstructionInputs<T>& in, const SynthesisFrames<T>& f, T min_depth,
                         Index b, Index y, Index x0, Index n, Index N, std::uint32_t* cand) {
  T us[kRowChunk], vs[kRowChunk], zs[kRowChunk];
  for (Index j = 0; j < n; ++j) cand[j] = 0;
  for (Index k = 0; k < N; ++k) {
    const auto& fi = f.inst[static_cast<std::size_t>(b * N + k)];
    if (fi.x0 > fi.x1) continue;
    reproject_row(fi.proj, x0, n, T(y), &in.target_depth(b, 0, y, x0), in.target_depth.stride(3), min_depth, us, vs,
                  zs);
    const T lx = T(fi.x0 - 1), hx = T(fi.x1 + 1), ly = T(fi.y0 - 1), hy = T(fi.y1 + 1);
    const std::uint32_t bit = std::uint32_t(1) << k;
    for (Index j = 0; j < n; ++j)
      if (us[j] > lx && us[j] < hx && vs[j] > ly && vs[j] < hy) cand[j] |= bit;
  }
}

/// `candidates`: the instances to consider (instance_candidates); the others are inactive, as the
/// box test would find them.
template <class T>
void evaluate_pixel(const InstanceReconstructionInputs<T>& in, const SynthesisFrames<T>& f, const Options& opt,
                    Index b, Index y, Index x, Index N, Index H, Index W, PixelEvaluation<T>& e,
                    std::uint32_t candidates = ~std::uint32_t(0)) {
  const T min_depth = T(opt.min_depth);
  const T d = in.target_depth(b, 0, y, x);
  auto& bg = e.bg;
  bg.r = reproject_pixel(f.ego[static_cast<std::size_t>(b)], T(x), T(y), d, min_depth);
  bg.s = bilinear_stencil(bg.r.u, bg.r.v, H, W, in.source_image.stride(2), in.source_image.stride(3), opt.padding);
  bg.mask = in.background(b, 0, y, x);
  const bool in_view = bg.r.u >= T(0) && bg.r.u <= T(W - 1) && bg.r.v >= T(0) && bg.r.v <= T(H - 1);
  e.valid = opt.background_validity == BackgroundValidity::mask || in_view ? bg.mask : T(0);
  e.incons = T(0);
  if (bg.mask != T(0)) {
    sample_inconsistency(bg, in.source_depth, in.source_image, b, H, W, opt.padding);
    e.incons += bg.mask * bg.dd;
  }
  for (Index k = 0; k < N; ++k) {
    const auto& fi = f.inst[static_cast<std::size_t>(b * N + k)];
    auto& s = e.inst[static_cast<std::size_t>(k)];
    s.active = false;
    s.mask = T(0);
    if (fi.x0 > fi.x1 || !((candidates >> k) & 1u)) continue;
    s.r = reproject_pixel(fi.proj, T(x), T(y), d, min_depth);
    if (!(s.r.u > T(fi.x0 - 1) && s.r.u < T(fi.x1 + 1) && s.r.v > T(fi.y0 - 1) && s.r.v < T(fi.y1 + 1))) continue;
    s.active = true;
    s.s = bilinear_stencil(s.r.u, s.r.v, H, W, in.warped_masks.stride(2), in.warped_masks.stride(3), opt.padding);
    s.mask = round_sampled_mask(s.s.sample(&in.warped_masks(b, k, 0, 0)), opt.mask_rounding);
    e.valid += s.mask;
    if (s.mask != T(0)) {
      sample_inconsistency(s, in.warped_depth, in.warped_masks, b, H, W, opt.padding);
      e.incons += s.mask * s.dd;
    }
  }
}

/// Instance k's value in channel c, sum_i w_i M_i I_i (the inverse warp of M^{fw,k} (.) I^fw), and
/// its derivatives along u and v (always written): the kernel of masked_sample and of the backward.
template <class T>
INSTA_DM_ALWAYS_INLINE T masked_sample_partials(const BilinearStencil<T>& s, const T* mask, const T* image, T& du, T& dv) {
  T v = T(0), gu = T(0), gv = T(0);
  for (int i = 0; i < 4; ++i) {
    const T mi = mask[s.offset[i]] * image[s.offset[i]];
    v += s.weight[i] * mi;
    gu += s.dweight_dx[i] * mi;
    gv += s.dweight_dy[i] * mi;
  }
  du = gu;
  dv = gv;
  return v;
}

/// Instance k's value in channel c: sum_i w_i M_i I_i (the inverse warp of M^{fw,k} (.) I^fw).
/// @param[out] J_value_uv d value / d(u, v) (1x2)
template <class T>
T masked_sample(const BilinearStencil<T>& s, const T* mask, const T* image,
                OptionalJacobian<T, 1, 2> J_value_uv = std::nullopt) {
  T du, dv;
  const T v = masked_sample_partials(s, mask, image, du, dv);
  if (J_value_uv) {
    (*J_value_uv)(0, 0) = du;
    (*J_value_uv)(0, 1) = dv;
  }
  return v;
}

template <class T>
std::array<Index, 5> check_instance_reconstruction_inputs(const char* fn, const InstanceReconstructionInputs<T>& in,
                                                          const Options& opt) {
  check_shape(fn, "source_image", in.source_image, {kAny, kAny, kAny, kAny});
  const Index B = in.source_image.size(0), C = in.source_image.size(1), H = in.source_image.size(2),
              W = in.source_image.size(3);
  if (B < 1 || C < 1 || H < 1 || W < 1)
    fail(fn, "argument 'source_image' must be non-empty (B, C, H, W >= 1), got shape " +
                 shape_string(in.source_image.shape()));
  check_shape(fn, "source_depth", in.source_depth, {B, 1, H, W});
  check_shape(fn, "target_depth", in.target_depth, {B, 1, H, W});
  check_shape(fn, "background", in.background, {B, 1, H, W});
  check_shape(fn, "ego_pose", in.ego_pose, {B, 6});
  check_shape(fn, "warped_image", in.warped_image, {B, C, H, W});
  check_shape(fn, "warped_depth", in.warped_depth, {B, 1, H, W});
  check_shape(fn, "warped_masks", in.warped_masks, {B, kAny, H, W});
  const Index N = in.warped_masks.size(1);
  if (N > kMaxInstancesPerImage)
    fail(fn, "argument 'warped_masks' has " + std::to_string(N) + " instances per image, at most " +
                 std::to_string(kMaxInstancesPerImage) + " are supported");
  check_shape(fn, "object_pose", in.object_pose, {B, N, 6});
  check_shape(fn, "K", in.K, {B, 3, 3});
  check_positive_finite(fn, "min_depth", opt.min_depth);
  // The stencils of each sampled map are built from that map's strides, but the instance images
  // read masks and image with one stencil: they must share the layout.
  if (N > 0 && (in.warped_masks.stride(2) != in.warped_image.stride(2) ||
                in.warped_masks.stride(3) != in.warped_image.stride(3)))
    fail(fn, "arguments 'warped_image' and 'warped_masks' must have the same row and column strides");
  check_batch_cameras(fn, in.K, finite_parameter("ego_pose", in.ego_pose, false),
                      finite_parameter("object_pose", in.object_pose, false));
  return {B, C, H, W, N};
}

}  // namespace detail

/// Stage B of the instance-wise synthesis (eq. 10-18) for one direction s -> t; see the header.
template <class T>
void instance_reconstruction(const InstanceReconstructionInputs<T>& in, const InstanceReconstructionOutputs<T>& out,
                             const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "instance_reconstruction: T must be float or double");
  constexpr const char* fn = "instance_reconstruction";
  const auto dims = detail::check_instance_reconstruction_inputs(fn, in, opt);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3], N = dims[4];
  detail::check_shape(fn, "reconstruction", out.reconstruction, {B, C, H, W});
  detail::check_optional_shape(fn, "valid_mask", out.valid_mask, {B, 1, H, W});
  detail::check_optional_shape(fn, "inconsistency", out.inconsistency, {B, 1, H, W});
  detail::check_optional_shape(fn, "weight", out.weight, {B, 1, H, W});
  detail::check_optional_shape(fn, "propagated_masks", out.propagated_masks, {B, N, H, W});
  const auto frames = detail::synthesis_frames(in, opt, B, N, H, W);

  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b) {
    for (Index y = 0; y < H; ++y) {
      detail::PixelEvaluation<T> e;
      std::uint32_t cand[detail::kRowChunk];
      for (Index x = 0; x < W; ++x) {
        if (x % detail::kRowChunk == 0)
          detail::instance_candidates(in, frames, T(opt.min_depth), b, y, x, std::min(detail::kRowChunk, W - x), N, cand);
        detail::evaluate_pixel(in, frames, opt, b, y, x, N, H, W, e, cand[x % detail::kRowChunk]);
        for (Index c = 0; c < C; ++c) {
          T v = e.bg.mask != T(0) ? e.bg.mask * e.bg.s.sample(&in.source_image(b, c, 0, 0)) : T(0);
          for (Index k = 0; k < N; ++k) {
            const auto& s = e.inst[static_cast<std::size_t>(k)];
            if (s.active) v += detail::masked_sample(s.s, &in.warped_masks(b, k, 0, 0), &in.warped_image(b, c, 0, 0));
          }
          out.reconstruction(b, c, y, x) = v;
        }
        if (out.valid_mask.defined()) out.valid_mask(b, 0, y, x) = e.valid;
        if (out.inconsistency.defined()) out.inconsistency(b, 0, y, x) = e.incons;
        if (out.weight.defined()) out.weight(b, 0, y, x) = (T(1) - e.incons) * e.valid;
        if (out.propagated_masks.defined())
          for (Index k = 0; k < N; ++k) out.propagated_masks(b, k, y, x) = e.inst[static_cast<std::size_t>(k)].mask;
      }
    }
  }
}

/// The backward of instance_reconstruction (rounded masks held fixed).
template <class T>
void instance_reconstruction_backward(const InstanceReconstructionInputs<T>& in,
                                      const InstanceReconstructionGradOutputs<T>& grad_out,
                                      const InstanceReconstructionGradInputs<T>& grad_in,
                                      InstanceReconstructionWorkspace& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "instance_reconstruction_backward: T must be float or double");
  constexpr const char* fn = "instance_reconstruction_backward";
  const auto dims = detail::check_instance_reconstruction_inputs(fn, in, opt);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3], N = dims[4];
  detail::check_optional_shape(fn, "grad_out.reconstruction", grad_out.reconstruction, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_out.inconsistency", grad_out.inconsistency, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_out.weight", grad_out.weight, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.source_image", grad_in.source_image, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_in.source_depth", grad_in.source_depth, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.target_depth", grad_in.target_depth, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.ego_pose", grad_in.ego_pose, {B, 6});
  detail::check_optional_shape(fn, "grad_in.warped_image", grad_in.warped_image, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_in.warped_depth", grad_in.warped_depth, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.object_pose", grad_in.object_pose, {B, N, 6});
  const auto frames = detail::synthesis_frames(in, opt, B, N, H, W);
  const auto& g_rec = grad_out.reconstruction;

  // dL/dDdiff at a pixel: direct, plus through V = (1 - Ddiff) M^.
  const auto grad_incons = [&](Index b, Index y, Index x, const detail::PixelEvaluation<T>& e) {
    T g = grad_out.inconsistency.defined() ? grad_out.inconsistency(b, 0, y, x) : T(0);
    if (grad_out.weight.defined()) g -= e.valid * grad_out.weight(b, 0, y, x);
    return g;
  };

  // One pass over the target pixels, one image per thread: the scatters into the sampled maps of
  // image b stay within that image, so they are race-free, and every sum runs in pixel order
  // whatever the thread count (bitwise deterministic). The price: no parallelism below B images.
  const TensorView<T, 4>* scatter_dst[4] = {&grad_in.source_image, &grad_in.source_depth, &grad_in.warped_image,
                                            &grad_in.warped_depth};
  const bool want_ego = grad_in.ego_pose.defined(), want_obj = grad_in.object_pose.defined();
  const bool want_pose = want_ego || want_obj;
  const Index slots = 1 + N;
  ws.row_sums.assign(static_cast<std::size_t>(B * slots * 12), 0.0);
  const auto same_layout = [](const auto& a, const auto& b) {
    return a.stride(2) == b.stride(2) && a.stride(3) == b.stride(3);
  };
  INSTA_DM_OMP(parallel for schedule(dynamic, 1))
  for (Index b = 0; b < B; ++b) {
    for (const TensorView<T, 4>* dst : scatter_dst)
      if (dst->defined())
        for (Index c = 0; c < dst->size(1); ++c)
          for (Index y = 0; y < H; ++y)
            for (Index x = 0; x < W; ++x) (*dst)(b, c, y, x) = T(0);
    double* sums = &ws.row_sums[static_cast<std::size_t>(b * slots * 12)];
    detail::PixelEvaluation<T> e;
    std::uint32_t cand[detail::kRowChunk];
    for (Index y = 0; y < H; ++y) {
      for (Index x = 0; x < W; ++x) {
        if (x % detail::kRowChunk == 0)
          detail::instance_candidates(in, frames, T(opt.min_depth), b, y, x, std::min(detail::kRowChunk, W - x), N, cand);
        detail::evaluate_pixel(in, frames, opt, b, y, x, N, H, W, e, cand[x % detail::kRowChunk]);
        const T d = in.target_depth(b, 0, y, x);
        const T gi = grad_incons(b, y, x, e);
        T g_d = T(0);
        // chain (du, dv, dZ) of one sample to P, then to d and the pose sums of `slot`
        const auto chain = [&](const detail::Reprojection<T>& r, T gu, T gv, T gz, Index slot) {
          g_d += detail::reprojection_backward(r, gu, gv, gz, d, x, y, want_pose ? sums + slot * 12 : nullptr);
        };
        // background: I^iw,0 = M^0 I_s(p_s), dd(D_s(p_s), Z)
        if (e.bg.mask != T(0)) {
          const auto& st = e.bg.s;  // built with source_image's strides
          T gu = T(0), gv = T(0);
          if (g_rec.defined()) {
            const auto sg = grad_in.source_image.defined() && !same_layout(grad_in.source_image, in.source_image)
                                ? bilinear_stencil(e.bg.r.u, e.bg.r.v, H, W, grad_in.source_image.stride(2),
                                                   grad_in.source_image.stride(3), opt.padding)
                                : st;
            for (Index c = 0; c < C; ++c) {
              const T g = e.bg.mask * g_rec(b, c, y, x);
              const T* plane = &in.source_image(b, c, 0, 0);
              gu += g * st.sample_dx(plane);
              gv += g * st.sample_dy(plane);
              if (grad_in.source_image.defined()) sg.scatter(&grad_in.source_image(b, c, 0, 0), g);
            }
          }
          const T ga = gi * e.bg.mask * e.bg.dd_da, gz = gi * e.bg.mask * e.bg.dd_db;
          if (ga != T(0)) {
            const auto sd = same_layout(in.source_depth, in.source_image)
                                ? st
                                : bilinear_stencil(e.bg.r.u, e.bg.r.v, H, W, in.source_depth.stride(2),
                                                   in.source_depth.stride(3), opt.padding);
            gu += ga * sd.sample_dx(&in.source_depth(b, 0, 0, 0));
            gv += ga * sd.sample_dy(&in.source_depth(b, 0, 0, 0));
            if (grad_in.source_depth.defined()) {
              const auto sg = same_layout(grad_in.source_depth, in.source_depth)
                                  ? sd
                                  : bilinear_stencil(e.bg.r.u, e.bg.r.v, H, W, grad_in.source_depth.stride(2),
                                                     grad_in.source_depth.stride(3), opt.padding);
              sg.scatter(&grad_in.source_depth(b, 0, 0, 0), ga);
            }
          }
          chain(e.bg.r, gu, gv, gz, 0);
        }
        // instances: sum_i w_i M_i I^fw_i, dd(D^fw(p_s), Z)
        for (Index k = 0; k < N; ++k) {
          const auto& s = e.inst[static_cast<std::size_t>(k)];
          if (!s.active) continue;
          const T* mask = &in.warped_masks(b, k, 0, 0);
          T gu = T(0), gv = T(0);
          if (g_rec.defined()) {
            const auto sg = grad_in.warped_image.defined() && !same_layout(grad_in.warped_image, in.warped_image)
                                ? bilinear_stencil(s.r.u, s.r.v, H, W, grad_in.warped_image.stride(2),
                                                   grad_in.warped_image.stride(3), opt.padding)
                                : s.s;
            for (Index c = 0; c < C; ++c) {
              const T g = g_rec(b, c, y, x);
              T du, dv;
              detail::masked_sample_partials(s.s, mask, &in.warped_image(b, c, 0, 0), du, dv);
              gu += g * du;
              gv += g * dv;
              if (grad_in.warped_image.defined()) {
                T* plane = &grad_in.warped_image(b, c, 0, 0);
                for (int t = 0; t < 4; ++t) plane[sg.offset[t]] += sg.weight[t] * mask[s.s.offset[t]] * g;
              }
            }
          }
          T gz = T(0);
          if (s.mask != T(0)) {
            const T ga = gi * s.mask * s.dd_da;
            gz = gi * s.mask * s.dd_db;
            if (ga != T(0)) {
              const auto sd = same_layout(in.warped_depth, in.warped_masks)
                                  ? s.s
                                  : bilinear_stencil(s.r.u, s.r.v, H, W, in.warped_depth.stride(2),
                                                     in.warped_depth.stride(3), opt.padding);
              gu += ga * sd.sample_dx(&in.warped_depth(b, 0, 0, 0));
              gv += ga * sd.sample_dy(&in.warped_depth(b, 0, 0, 0));
              if (grad_in.warped_depth.defined()) {
                const auto sg = same_layout(grad_in.warped_depth, in.warped_depth)
                                    ? sd
                                    : bilinear_stencil(s.r.u, s.r.v, H, W, grad_in.warped_depth.stride(2),
                                                       grad_in.warped_depth.stride(3), opt.padding);
                sg.scatter(&grad_in.warped_depth(b, 0, 0, 0), ga);
              }
            }
          }
          chain(s.r, gu, gv, gz, 1 + k);
        }
        if (grad_in.target_depth.defined()) grad_in.target_depth(b, 0, y, x) = g_d;
      }
    }
  }
  if (!want_pose) return;
  for (Index b = 0; b < B; ++b) {
    const double* sum = &ws.row_sums[static_cast<std::size_t>(b * slots * 12)];
    const Matrix3<T>& K = frames.K[static_cast<std::size_t>(b)];
    Vector6<double> g_ego =
        detail::pose_gradient_from_sums<T>(K, K, frames.ego_pose[static_cast<std::size_t>(b)].template tail<3>(), sum);
    for (Index k = 0; k < N; ++k) {
      const auto& fi = frames.inst[static_cast<std::size_t>(b * N + k)];
      Vector6<double> g = detail::pose_gradient_from_sums<T>(K, K, fi.pose.template tail<3>(), sum + (1 + k) * 12);
      if (opt.object_motion == ObjectMotion::translation_only) {
        g_ego.template tail<3>() += g.template tail<3>();
        g.template tail<3>().setZero();
      }
      if (want_obj)
        for (int j = 0; j < 6; ++j) grad_in.object_pose(b, k, j) = static_cast<T>(g(j));
    }
    if (want_ego)
      for (int j = 0; j < 6; ++j) grad_in.ego_pose(b, j) = static_cast<T>(g_ego(j));
  }
}

}  // namespace insta_dm

// InstanceWiseSynthesis, the whole synthesis of a sample, has its own header; included here so that
// this header keeps providing it.
#include "instance_wise_synthesis.hpp"
