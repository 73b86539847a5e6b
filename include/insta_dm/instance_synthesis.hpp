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
//        inconsistency (15-17) Ddiff = M^0 dd(D^iw,0, D^sc,0) + sum_k M^k dd(D^{fw->iw,k}, D^sc,k)
//                              dd(a, b) = |a - b| / (a + b), where D^iw,0 = D_s sampled with the
//                              background motion, D^{fw->iw,k} = D^fw sampled with P^k, and D^sc the
//                              computed depths of the two inverse warps (inverse_warp.hpp)
//        weight (eq. 18)       V = (1 - Ddiff) (.) M^
// dd is depth_inconsistency (depth_inconsistency.hpp). Out-of-view samples read 0 (zeros padding),
// so they get dd = 1 and V = 0 on their own; by default they are also outside M^, so that they count
// in neither L_g nor the normalisers (BackgroundValidity::mask keeps them in M^).
// An instance k of image b contributes only where its warped mask M^{fw,k} can be read: pixels
// whose p_s falls outside the mask's bounding box (plus one pixel) are skipped, so sampling work
// is bounded by the instances' extents, and so is most reprojection: an instance's coordinates are
// computed only for the row chunks whose depth range can reach its box (detail::chunk_may_reach).
// The backward runs over rows in parallel, then scatters per image and map from the kept samples:
// bitwise the same results for any thread count.
// Options::object_motion = translation_only (the released code) uses [t^k, r^0] for instance k:
// its rotation is the ego rotation, which then receives that rotation gradient.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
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

INSTA_DM_SIMD_WARNINGS_OFF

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

namespace detail {
/// One instance sample of a target pixel, kept by the backward's row pass (eq. 11, 13, 16) for the
/// chain to P once M^ is known, and then for the scatter into I^fw and D^fw.
template <class T>
struct InstanceSample {
  std::int32_t x, k;  // target column, instance
  T u, v, z, mask;    // p_s, Z, rounded M^{fw->iw,k}
  bool clamped;
  T dd_da, dd_db;     // eq. 16 partials (where mask != 0)
  T gu, gv;           // d(sum_c g_c I^{fw->iw,k}_c)/d(u, v)
  T ddx, ddy;         // d D^fw(p_s)/d(u, v) (where mask != 0)
  T ga;               // dL/dD^fw(p_s), for the scatter
};
}  // namespace detail

/// Reusable scratch memory of instance_reconstruction_backward: keep one per thread of the caller
/// and reuse it, so that no call allocates once it has seen the largest batch and, per row, the
/// most instance samples.
struct InstanceReconstructionWorkspace {
  std::vector<double> row_sums;  // (B, H, 1 + N, 12) pose sums per row: ego, then each instance
  std::vector<float> background_f;  // (B, H, W, 3): background p_s and dL/dD_s(p_s), for the scatter
  std::vector<double> background_d;
  std::vector<std::vector<detail::InstanceSample<float>>> samples_f;  // (B * H) instance samples per row
  std::vector<std::vector<detail::InstanceSample<double>>> samples_d;
};

namespace detail {
inline std::vector<float>& workspace_background(InstanceReconstructionWorkspace& ws, float) { return ws.background_f; }
inline std::vector<double>& workspace_background(InstanceReconstructionWorkspace& ws, double) { return ws.background_d; }
inline std::vector<std::vector<InstanceSample<float>>>& workspace_samples(InstanceReconstructionWorkspace& ws, float) {
  return ws.samples_f;
}
inline std::vector<std::vector<InstanceSample<double>>>& workspace_samples(InstanceReconstructionWorkspace& ws,
                                                                           double) {
  return ws.samples_d;
}
}  // namespace detail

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
  // Bounding boxes of the warped masks: per row a count of the nonzero values (vectorised), then
  // the first and the last one of the rows that have any.
  INSTA_DM_OMP(parallel for schedule(dynamic, 1))
  for (Index i = 0; i < B * N; ++i) {
    const Index b = i / N, k = i % N, sx = in.warped_masks.stride(3);
    Index x0 = W, x1 = -1, y0 = H, y1 = -1;
    for (Index y = 0; y < H; ++y) {
      const T* row = &in.warped_masks(b, k, y, 0);
      Index nonzero = 0;
      if (sx == 1) {
        INSTA_DM_OMP(simd reduction(+ : nonzero))
        for (Index x = 0; x < W; ++x) nonzero += row[x] != T(0);
      } else {
        for (Index x = 0; x < W; ++x) nonzero += row[x * sx] != T(0);
      }
      if (nonzero == 0) continue;
      Index first = 0, last = W - 1;
      while (row[first * sx] == T(0)) ++first;
      while (row[last * sx] == T(0)) --last;
      x0 = std::min(x0, first);
      x1 = std::max(x1, last);
      y0 = std::min(y0, y);
      y1 = y;
    }
    auto& fi = f.inst[static_cast<std::size_t>(i)];
    fi.x0 = x0;
    fi.x1 = x1;
    fi.y0 = y0;
    fi.y1 = y1;
  }
  return f;
}

/// Instance k's value in channel c, sum_i w_i M_i I_i (the inverse warp of M^{fw,k} (.) I^fw), and
/// its derivatives along u and v (always written): the kernel of masked_sample and of the backward.
/// masked_sample_partials with the mask's four taps M_i = mask[s.offset[i]] given (read once for
/// every channel).
template <class T>
INSTA_DM_ALWAYS_INLINE T masked_sample_taps(const BilinearStencil<T>& s, const T (&taps)[4], const T* image, T& du,
                                            T& dv) {
  T v = T(0), gu = T(0), gv = T(0);
  for (int i = 0; i < 4; ++i) {
    const T mi = taps[i] * image[s.offset[i]];
    v += s.weight[i] * mi;
    gu += s.dweight_dx[i] * mi;
    gv += s.dweight_dy[i] * mi;
  }
  du = gu;
  dv = gv;
  return v;
}

template <class T>
INSTA_DM_ALWAYS_INLINE T masked_sample_partials(const BilinearStencil<T>& s, const T* mask, const T* image, T& du, T& dv) {
  const T taps[4] = {mask[s.offset[0]], mask[s.offset[1]], mask[s.offset[2]], mask[s.offset[3]]};
  return masked_sample_taps(s, taps, image, du, dv);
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

/// One sample of a target pixel: p_s = (u, v), Z, the stencil `s` into the sampled map (source_image
/// for the background, warped_masks for an instance; the background's only where M^0 != 0), its
/// mask (M^0, or the rounded M^{fw->iw,k} of eq. 13) and, where the mask is nonzero, dd(a, b) of
/// eq. 16 with a read by the depth stencil sd.
template <class T>
struct Sample {
  T u, v, z;
  bool clamped;
  BilinearStencil<T> s, sd;
  T mask = T(0), dd = T(0), dd_da = T(0), dd_db = T(0);
};

/// dd(a, b) of one sample (eq. 16): a = `depth` at p_s, read with the sample's stencil when `depth`
/// has the layout of `stencil_map` (the map the stencil was built for), b = Z.
template <class T>
INSTA_DM_ALWAYS_INLINE void sample_inconsistency(Sample<T>& s, const TensorView<const T, 4>& depth,
                                                 const TensorView<const T, 4>& stencil_map, Index b, Index H, Index W,
                                                 Padding padding) {
  const bool same = depth.stride(2) == stencil_map.stride(2) && depth.stride(3) == stencil_map.stride(3);
  s.sd = same ? s.s : bilinear_stencil(s.u, s.v, H, W, depth.stride(2), depth.stride(3), padding);
  s.dd = depth_inconsistency_partials<T>(s.sd.sample(&depth(b, 0, 0, 0)), s.z, s.dd_da, s.dd_db);
}

/// Pixels per chunk of the row passes of the reconstruction (stack buffers).
constexpr Index kRowChunk = 256;

/// False only where no pixel of the columns xa .. xb of row y with a depth in [d_lo, d_hi] can land
/// within 3 pixels of the box (lx, hx) x (ly, hy), so that evaluate_chunk can skip the chunk:
/// P = d q(x) + c is bilinear in (d, x), so each side's distance l . P (P_x - lx P_z, ...) takes its
/// extremes at the four corners, evaluated in double; with P_z >= min_depth at every corner, no
/// pixel of the chunk is clamped and Z > 0.
template <class T>
bool chunk_may_reach(const ReprojectionFrame<T>& f, Index xa, Index xb, T y, T d_lo, T d_hi, T min_depth, T lx, T hx,
                     T ly, T hy) {
  using std::isfinite;
  if (!(d_lo <= d_hi && isfinite(d_lo) && isfinite(d_hi))) return true;
  const Matrix3<double> A = (f.S + f.E).template cast<double>();  // q = A p
  const Vector3<double> c = f.c.template cast<double>();
  const double m = 3.0, l[4] = {double(lx) - m, double(hx) + m, double(ly) - m, double(hy) + m};
  double reach[4] = {-1.0, -1.0, -1.0, -1.0};  // the most of P_x - l0 P_z, l1 P_z - P_x, ...
  for (const Index x : {xa, xb})
    for (const T d : {d_lo, d_hi}) {
      const Vector3<double> P = double(d) * (A * Vector3<double>(double(x), double(y), 1.0)) + c;
      if (!(P(2) >= double(min_depth))) return true;
      reach[0] = std::max(reach[0], P(0) - l[0] * P(2));
      reach[1] = std::max(reach[1], l[1] * P(2) - P(0));
      reach[2] = std::max(reach[2], P(1) - l[2] * P(2));
      reach[3] = std::max(reach[3], l[3] * P(2) - P(1));
    }
  return reach[0] > 0.0 && reach[1] > 0.0 && reach[2] > 0.0 && reach[3] > 0.0;
}

/// The samples of the pixels x0 .. x0 + n - 1 of row y of image b (n <= kRowChunk): coordinates a
/// row at a time (vectorised), then the gathers. First the background sample of every pixel
/// (detail::reproject_row), then each instance's (k ascending), so that the sums of eq. 12, 14 and
/// 17 add in the order background, k = 0, 1, ... at every pixel. An instance is sampled only where
/// p_s falls inside its mask's bounding box plus one pixel (elsewhere every tap reads 0), and its
/// coordinates are computed only for the chunks that chunk_may_reach keeps. Fills valid (M^,
/// eq. 14) and incons (Ddiff, eq. 17); on_background(j, sample) and on_instance(j, k, sample) see
/// each sample.
template <class T, class OnBackground, class OnInstance>
INSTA_DM_ALWAYS_INLINE void evaluate_chunk(const InstanceReconstructionInputs<T>& in, const SynthesisFrames<T>& f,
                                           const Options& opt, Index b, Index y, Index x0, Index n, Index N, Index H,
                                           Index W, T* valid, T* incons, OnBackground&& on_background,
                                           OnInstance&& on_instance) {
  const T min_depth = T(opt.min_depth);
  const T* depth = &in.target_depth(b, 0, y, x0);
  const Index ds = in.target_depth.stride(3);
  T us[kRowChunk], vs[kRowChunk], zs[kRowChunk], cl[kRowChunk];
  // background: I^iw,0 (eq. 10), its part of M^ (eq. 14) and of Ddiff (eq. 17)
  reproject_row(f.ego[static_cast<std::size_t>(b)], x0, n, T(y), depth, ds, min_depth, us, vs, zs, cl);
  const bool mask_only = opt.background_validity == BackgroundValidity::mask;
  for (Index j = 0; j < n; ++j) {
    Sample<T> s;
    s.u = us[j];
    s.v = vs[j];
    s.z = zs[j];
    s.clamped = cl[j] != T(0);
    s.mask = in.background(b, 0, y, x0 + j);
    const bool in_view = s.u >= T(0) && s.u <= T(W - 1) && s.v >= T(0) && s.v <= T(H - 1);
    valid[j] = mask_only || in_view ? s.mask : T(0);
    incons[j] = T(0);
    if (s.mask != T(0)) {  // (the stencil is not used where M^0 = 0)
      s.s = bilinear_stencil(s.u, s.v, H, W, in.source_image.stride(2), in.source_image.stride(3), opt.padding);
      sample_inconsistency(s, in.source_depth, in.source_image, b, H, W, opt.padding);
      incons[j] += s.mask * s.dd;
    }
    on_background(j, s);
  }
  // instances: I^{fw->iw,k} (eq. 11), M^k (eq. 13), their parts of eq. 14 and 17
  T d_lo = std::numeric_limits<T>::infinity(), d_hi = -d_lo;  // the chunk's depth range (NaN left out)
  if (N > 0)
    for (Index j = 0; j < n; ++j) {
      const T d = depth[j * ds];
      d_lo = d < d_lo ? d : d_lo;
      d_hi = d > d_hi ? d : d_hi;
    }
  for (Index k = 0; k < N; ++k) {
    const auto& fi = f.inst[static_cast<std::size_t>(b * N + k)];
    if (fi.x0 > fi.x1) continue;
    const T lx = T(fi.x0 - 1), hx = T(fi.x1 + 1), ly = T(fi.y0 - 1), hy = T(fi.y1 + 1);
    if (!chunk_may_reach(fi.proj, x0, x0 + n - 1, T(y), d_lo, d_hi, min_depth, lx, hx, ly, hy)) continue;
    reproject_row(fi.proj, x0, n, T(y), depth, ds, min_depth, us, vs, zs, cl);
    const T* mask = &in.warped_masks(b, k, 0, 0);
    for (Index j = 0; j < n; ++j) {
      if (!(us[j] > lx && us[j] < hx && vs[j] > ly && vs[j] < hy)) continue;
      Sample<T> s;
      s.u = us[j];
      s.v = vs[j];
      s.z = zs[j];
      s.clamped = cl[j] != T(0);
      s.s = bilinear_stencil(s.u, s.v, H, W, in.warped_masks.stride(2), in.warped_masks.stride(3), opt.padding);
      s.mask = round_sampled_mask(s.s.sample(mask), opt.mask_rounding);
      valid[j] += s.mask;
      if (s.mask != T(0)) {
        sample_inconsistency(s, in.warped_depth, in.warped_masks, b, H, W, opt.padding);
        incons[j] += s.mask * s.dd;
      }
      on_instance(j, k, s);
    }
  }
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
  const auto& rec = out.reconstruction;
  const bool want_prop = out.propagated_masks.defined();

  INSTA_DM_OMP(parallel for collapse(2) schedule(dynamic, 8))
  for (Index b = 0; b < B; ++b) {
    for (Index y = 0; y < H; ++y) {
      T valid[detail::kRowChunk], incons[detail::kRowChunk];
      for (Index x0 = 0; x0 < W; x0 += detail::kRowChunk) {
        const Index n = std::min(detail::kRowChunk, W - x0);
        if (want_prop)
          for (Index k = 0; k < N; ++k)
            for (Index j = 0; j < n; ++j) out.propagated_masks(b, k, y, x0 + j) = T(0);
        detail::evaluate_chunk(
            in, frames, opt, b, y, x0, n, N, H, W, valid, incons,
            [&](Index j, const detail::Sample<T>& s) {  // eq. 10
              for (Index c = 0; c < C; ++c)
                rec(b, c, y, x0 + j) = s.mask != T(0) ? s.mask * s.s.sample(&in.source_image(b, c, 0, 0)) : T(0);
            },
            [&](Index j, Index k, const detail::Sample<T>& s) {  // eq. 11, summed by eq. 12
              const T* mask = &in.warped_masks(b, k, 0, 0);
              const T taps[4] = {mask[s.s.offset[0]], mask[s.s.offset[1]], mask[s.s.offset[2]], mask[s.s.offset[3]]};
              for (Index c = 0; c < C; ++c) {
                T du, dv;
                rec(b, c, y, x0 + j) += detail::masked_sample_taps(s.s, taps, &in.warped_image(b, c, 0, 0), du, dv);
              }
              if (want_prop) out.propagated_masks(b, k, y, x0 + j) = s.mask;
            });
        for (Index j = 0; j < n; ++j) {
          const Index x = x0 + j;
          if (out.valid_mask.defined()) out.valid_mask(b, 0, y, x) = valid[j];
          if (out.inconsistency.defined()) out.inconsistency(b, 0, y, x) = incons[j];
          if (out.weight.defined()) out.weight(b, 0, y, x) = (T(1) - incons[j]) * valid[j];  // eq. 18
        }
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
  const bool want_ego = grad_in.ego_pose.defined(), want_obj = grad_in.object_pose.defined();
  const bool want_pose = want_ego || want_obj;
  const bool want_background =
      (grad_in.source_image.defined() && g_rec.defined()) || grad_in.source_depth.defined();
  const Index slots = 1 + N;
  if (want_pose) ws.row_sums.assign(static_cast<std::size_t>(B * H * slots * 12), 0.0);
  auto& bg_buf = detail::workspace_background(ws, T());
  if (want_background && bg_buf.size() < static_cast<std::size_t>(3 * B * H * W))
    bg_buf.resize(static_cast<std::size_t>(3 * B * H * W));
  auto& samples = detail::workspace_samples(ws, T());
  if (samples.size() < static_cast<std::size_t>(B * H)) samples.resize(static_cast<std::size_t>(B * H));

  // 1. One pass over the target rows, each row on its own (any thread, any order): the samples, M^,
  // then dL/dDdiff = g_incons - M^ g_weight (through V = (1 - Ddiff) M^), the chain to P and from
  // there to D_t (written) and to the row's pose sums; the background's p_s and dL/dD_s(p_s) and the
  // instance samples are kept for step 2.
  INSTA_DM_OMP(parallel for collapse(2) schedule(dynamic, 8))
  for (Index b = 0; b < B; ++b) {
    for (Index y = 0; y < H; ++y) {
      auto& row = samples[static_cast<std::size_t>(b * H + y)];
      row.clear();
      double* sums = want_pose ? &ws.row_sums[static_cast<std::size_t>((b * H + y) * slots * 12)] : nullptr;
      T* bg_row = want_background ? &bg_buf[static_cast<std::size_t>(3 * (b * H + y) * W)] : nullptr;
      const auto& ego = frames.ego[static_cast<std::size_t>(b)];
      for (Index x0 = 0; x0 < W; x0 += detail::kRowChunk) {
        const Index n = std::min(detail::kRowChunk, W - x0);
        T valid[detail::kRowChunk], incons[detail::kRowChunk], g_d[detail::kRowChunk], gi[detail::kRowChunk];
        // the background sample of each pixel: p_s, Z, M^0, eq. 16 partials, d D_s(p_s)/d(u, v), and
        // d(M^0 sum_c g_c I_s,c(p_s))/d(u, v) (eq. 10)
        T bu[detail::kRowChunk], bv[detail::kRowChunk], bz[detail::kRowChunk], bmask[detail::kRowChunk];
        T bda[detail::kRowChunk], bdb[detail::kRowChunk], bddx[detail::kRowChunk], bddy[detail::kRowChunk];
        T bgu[detail::kRowChunk], bgv[detail::kRowChunk];
        bool bcl[detail::kRowChunk];
        const std::size_t first = row.size();
        detail::evaluate_chunk(
            in, frames, opt, b, y, x0, n, N, H, W, valid, incons,
            [&](Index j, const detail::Sample<T>& s) {
              bu[j] = s.u;
              bv[j] = s.v;
              bz[j] = s.z;
              bcl[j] = s.clamped;
              bmask[j] = s.mask;
              T gu = T(0), gv = T(0);
              if (s.mask != T(0)) {
                bda[j] = s.dd_da;
                bdb[j] = s.dd_db;
                bddx[j] = s.sd.sample_dx(&in.source_depth(b, 0, 0, 0));
                bddy[j] = s.sd.sample_dy(&in.source_depth(b, 0, 0, 0));
                if (g_rec.defined())
                  for (Index c = 0; c < C; ++c) {
                    const T g = s.mask * g_rec(b, c, y, x0 + j);
                    const T* plane = &in.source_image(b, c, 0, 0);
                    gu += g * s.s.sample_dx(plane);
                    gv += g * s.s.sample_dy(plane);
                  }
              }
              bgu[j] = gu;
              bgv[j] = gv;
            },
            [&](Index j, Index k, const detail::Sample<T>& s) {  // d(sum_i w_i M_i I^fw_i)/d(u, v), eq. 11
              detail::InstanceSample<T> r;
              r.x = static_cast<std::int32_t>(x0 + j);
              r.k = static_cast<std::int32_t>(k);
              r.u = s.u;
              r.v = s.v;
              r.z = s.z;
              r.mask = s.mask;
              r.clamped = s.clamped;
              r.gu = r.gv = r.dd_da = r.dd_db = r.ddx = r.ddy = r.ga = T(0);
              if (g_rec.defined()) {
                const T* mask = &in.warped_masks(b, k, 0, 0);
                const T taps[4] = {mask[s.s.offset[0]], mask[s.s.offset[1]], mask[s.s.offset[2]], mask[s.s.offset[3]]};
                for (Index c = 0; c < C; ++c) {
                  const T g = g_rec(b, c, y, x0 + j);
                  T du, dv;
                  detail::masked_sample_taps(s.s, taps, &in.warped_image(b, c, 0, 0), du, dv);
                  r.gu += g * du;
                  r.gv += g * dv;
                }
              }
              if (s.mask != T(0)) {
                r.dd_da = s.dd_da;
                r.dd_db = s.dd_db;
                r.ddx = s.sd.sample_dx(&in.warped_depth(b, 0, 0, 0));
                r.ddy = s.sd.sample_dy(&in.warped_depth(b, 0, 0, 0));
              }
              row.push_back(r);
            });
        // chain (du, dv, dZ) of one sample to P, then to D_t and the pose sums of `slot`
        const auto chain = [&](Index j, const detail::ReprojectionFrame<T>& f, T u, T v, T z, bool clamped, T gu,
                               T gv, T gz, Index slot) {
          const Index x = x0 + j;
          const detail::Reprojection<T> r{detail::reprojection_direction(f, T(x), T(y)), u, v, z, clamped};
          g_d[j] += detail::reprojection_backward(r, gu, gv, gz, in.target_depth(b, 0, y, x), x, y,
                                                  sums ? sums + slot * 12 : nullptr);
        };
        // background: dd(D_s(p_s), Z) of eq. 16 weighted by M^0 in eq. 17
        for (Index j = 0; j < n; ++j) {
          const Index x = x0 + j;
          T g = grad_out.inconsistency.defined() ? grad_out.inconsistency(b, 0, y, x) : T(0);
          if (grad_out.weight.defined()) g -= valid[j] * grad_out.weight(b, 0, y, x);
          gi[j] = g;
          g_d[j] = T(0);
          T ga = T(0);
          if (bmask[j] != T(0)) {
            ga = g * bmask[j] * bda[j];
            const T gz = g * bmask[j] * bdb[j];
            T gu = bgu[j], gv = bgv[j];
            if (ga != T(0)) {
              gu += ga * bddx[j];
              gv += ga * bddy[j];
            }
            chain(j, ego, bu[j], bv[j], bz[j], bcl[j], gu, gv, gz, 0);
          }
          if (bg_row) {
            bg_row[3 * x] = bu[j];
            bg_row[3 * x + 1] = bv[j];
            bg_row[3 * x + 2] = ga;
          }
        }
        // instances (k ascending at every pixel): dd(D^fw(p_s), Z) weighted by M^k in eq. 17
        for (std::size_t i = first; i < row.size(); ++i) {
          auto& r = row[i];
          const Index j = r.x - x0;
          T gu = r.gu, gv = r.gv, gz = T(0);
          if (r.mask != T(0)) {
            r.ga = gi[j] * r.mask * r.dd_da;
            gz = gi[j] * r.mask * r.dd_db;
            if (r.ga != T(0)) {
              gu += r.ga * r.ddx;
              gv += r.ga * r.ddy;
            }
          }
          chain(j, frames.inst[static_cast<std::size_t>(b * N + r.k)].proj, r.u, r.v, r.z, r.clamped, gu, gv, gz,
                1 + r.k);
        }
        if (grad_in.target_depth.defined())
          for (Index j = 0; j < n; ++j) grad_in.target_depth(b, 0, y, x0 + j) = g_d[j];
      }
    }
  }

  // 2. The scatters into the sampled maps from the kept samples, race-free, rows in order whatever
  // the thread count (bitwise deterministic). Per image three tasks: I_s (every channel, one stencil
  // per pixel), D_s, and I^fw with D^fw.
  const auto same_layout = [](const auto& a, const auto& b) {
    return a.stride(2) == b.stride(2) && a.stride(3) == b.stride(3);
  };
  INSTA_DM_OMP(parallel for schedule(dynamic, 1))
  for (Index i = 0; i < 3 * B; ++i) {
    const Index b = i / 3, task = i % 3;
    const auto zero = [&](const TensorView<T, 4>& dst) {
      if (dst.defined())
        for (Index c = 0; c < dst.size(1); ++c)
          for (Index y = 0; y < H; ++y)
            for (Index x = 0; x < W; ++x) dst(b, c, y, x) = T(0);
    };
    if (task == 0) {  // M^0 g_rec into I_s (eq. 10)
      const auto& dst = grad_in.source_image;
      zero(dst);
      if (!dst.defined() || !g_rec.defined()) continue;
      for (Index y = 0; y < H; ++y) {
        const T* bg_row = &bg_buf[static_cast<std::size_t>(3 * (b * H + y) * W)];
        for (Index x = 0; x < W; ++x) {
          const T mask = in.background(b, 0, y, x);
          if (mask == T(0)) continue;
          const auto st = bilinear_stencil(bg_row[3 * x], bg_row[3 * x + 1], H, W, dst.stride(2), dst.stride(3),
                                           opt.padding);
          for (Index c = 0; c < C; ++c) {
            const T g = mask * g_rec(b, c, y, x);
            if (g != T(0)) st.scatter(&dst(b, c, 0, 0), g);
          }
        }
      }
    } else if (task == 1) {  // dL/dD_s(p_s) into D_s (eq. 16)
      const auto& dst = grad_in.source_depth;
      zero(dst);
      if (!dst.defined()) continue;
      for (Index y = 0; y < H; ++y) {
        const T* bg_row = &bg_buf[static_cast<std::size_t>(3 * (b * H + y) * W)];
        for (Index x = 0; x < W; ++x) {
          const T ga = bg_row[3 * x + 2];
          if (ga != T(0))
            bilinear_stencil(bg_row[3 * x], bg_row[3 * x + 1], H, W, dst.stride(2), dst.stride(3), opt.padding)
                .scatter(&dst(b, 0, 0, 0), ga);
        }
      }
    } else {  // w_i M_i g_rec into I^fw (the adjoint of masked_sample), dL/dD^fw(p_s) into D^fw
      const auto &gi = grad_in.warped_image, &gd = grad_in.warped_depth;
      zero(gi);
      zero(gd);
      const bool want_image = gi.defined() && g_rec.defined(), want_depth = gd.defined();
      if (!want_image && !want_depth) continue;
      for (Index y = 0; y < H; ++y)
        for (const auto& r : samples[static_cast<std::size_t>(b * H + y)]) {
          const auto s = bilinear_stencil(r.u, r.v, H, W, in.warped_masks.stride(2), in.warped_masks.stride(3),
                                          opt.padding);
          if (want_image) {
            const auto sg = same_layout(gi, in.warped_masks)
                                ? s
                                : bilinear_stencil(r.u, r.v, H, W, gi.stride(2), gi.stride(3), opt.padding);
            const T* mask = &in.warped_masks(b, r.k, 0, 0);
            for (Index c = 0; c < C; ++c) {
              const T g = g_rec(b, c, y, r.x);
              if (g == T(0)) continue;
              T* plane = &gi(b, c, 0, 0);
              for (int t = 0; t < 4; ++t) plane[sg.offset[t]] += sg.weight[t] * mask[s.offset[t]] * g;
            }
          }
          if (want_depth && r.ga != T(0))
            (same_layout(gd, in.warped_masks) ? s
                                              : bilinear_stencil(r.u, r.v, H, W, gd.stride(2), gd.stride(3), opt.padding))
                .scatter(&gd(b, 0, 0, 0), r.ga);
        }
    }
  }

  if (!want_pose) return;
  // Pose gradients from the per-row sums, reduced in row order (detail::pose_gradient_from_sums).
  for (Index b = 0; b < B; ++b) {
    const Matrix3<T>& K = frames.K[static_cast<std::size_t>(b)];
    const auto slot_sum = [&](Index slot, double* sum) {
      for (int t = 0; t < 12; ++t) sum[t] = 0.0;
      for (Index y = 0; y < H; ++y) {
        const double* src = &ws.row_sums[static_cast<std::size_t>(((b * H + y) * slots + slot) * 12)];
        for (int t = 0; t < 12; ++t) sum[t] += src[t];
      }
    };
    double sum[12];
    slot_sum(0, sum);
    Vector6<double> g_ego =
        detail::pose_gradient_from_sums<T>(K, K, frames.ego_pose[static_cast<std::size_t>(b)].template tail<3>(), sum);
    for (Index k = 0; k < N; ++k) {
      const auto& fi = frames.inst[static_cast<std::size_t>(b * N + k)];
      slot_sum(1 + k, sum);
      Vector6<double> g = detail::pose_gradient_from_sums<T>(K, K, fi.pose.template tail<3>(), sum);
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

INSTA_DM_SIMD_WARNINGS_ON

// InstanceWiseSynthesis, the whole synthesis of a sample, has its own header; included here so that
// this header keeps providing it.
#include "instance_wise_synthesis.hpp"
