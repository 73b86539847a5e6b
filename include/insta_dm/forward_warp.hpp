// insta_dm/forward_warp.hpp: forward projective geometry, paper eq. 3-4, with its backward.
//
// The source frame is warped into the target frame with the source's own depth and the pose
// P_{s->t}:
//   1. upsample the source depth by alpha (nearest) and the intrinsics with it (eq. 4,
//      Options::intrinsics): sub-pixel (xu, yu) of the (alpha H, alpha W) grid carries the depth,
//      colour and masks of source pixel (xu / alpha, yu / alpha);
//   2. p_t ~ K P_{s->t} D^up(p_u) (K^up)^-1 p_u   (eq. 3), Z = depth in the target camera;
//   3. splat to the integer pixel (Options::splat_rounding); drop points outside the view and
//      points with Z <= min_depth (behind the camera: they would otherwise win the z-buffer);
//   4. z-buffer: per target pixel the nearest point wins. The test is a 64-bit atomic max over
//      (float(1/Z) bits, ~point index), so ties go to the lower index and the result is bitwise
//      the same for any thread count and from run to run.
// Outputs: the splatted depth (0 at holes), the forward-valid mask (holes 0), the index of the
// winning sub-pixel (-1 at holes), and the warped image and masks, produced one of two ways
// (Options::forward_image):
//   splat             values of the winning source pixel (paper);
//   inverse_resample  inverse-warp the source with the splatted depth and the exact inverse pose,
//                     valid = forward-valid * inverse-valid (the released code).
// Derivatives (with the winners fixed): splatted depth -> source depth and pose through the
// winning point; warped image -> source image, and in inverse_resample mode also -> splatted
// depth -> source depth and pose, and -> the inverse pose -> pose. Options::detach_forward_warp
// (the released code) gives no depth or pose gradient.
#pragma once

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <vector>

#include <Eigen/Core>

#include "camera.hpp"
#include "detail/camera_checks.hpp"
#include "detail/check.hpp"
#include "detail/reprojection.hpp"
#include "inverse_warp.hpp"
#include "options.hpp"
#include "parallel.hpp"
#include "se3.hpp"
#include "tensor.hpp"

namespace insta_dm {

template <class T>
struct ForwardWarpInputs {
  TensorView<const T, 4> image;  ///< source image I_s (B, C, H, W)
  TensorView<const T, 4> depth;  ///< source depth D_s (B, 1, H, W)
  TensorView<const T, 2> pose;   ///< P_{s->t} as [tx, ty, tz, rx, ry, rz] (B, 6)
  TensorView<const T, 3> K;      ///< intrinsics of the (H, W) images (B, 3, 3)
  TensorView<const T, 4> masks;  ///< optional source masks (B, N, H, W), warped like the image
};

template <class T>
struct ForwardWarpOutputs {
  TensorView<T, 4> warped;                   ///< (B, C, H, W)
  TensorView<T, 4> depth;                    ///< splatted Z in the target camera, 0 at holes (B, 1, H, W)
  TensorView<T, 4> valid;                    ///< (B, 1, H, W)
  TensorView<T, 4> masks;                    ///< (B, N, H, W), required iff masks are given
  TensorView<std::int32_t, 4> source_index;  ///< winning sub-pixel yu * alpha W + xu, -1 at holes (B, 1, H, W)
};

template <class T>
struct ForwardWarpGradOutputs {
  TensorView<const T, 4> warped;  ///< (B, C, H, W)
  TensorView<const T, 4> depth;   ///< (B, 1, H, W)
};

template <class T>
struct ForwardWarpGradInputs {
  TensorView<T, 4> image;  ///< (B, C, H, W)
  TensorView<T, 4> depth;  ///< (B, 1, H, W)
  TensorView<T, 2> pose;   ///< (B, 6)
};

/// Scratch memory of forward_warp and its backward; reuse it across calls.
template <class T>
struct ForwardWarpWorkspace {
  std::unique_ptr<std::atomic<std::uint64_t>[]> zbuffer;  // (B, H, W) packed (1/Z, ~index)
  std::size_t zbuffer_size = 0;
  std::vector<std::int32_t> won_target;  // (B, alpha H, alpha W): target pixel a sub-pixel won, -1
  std::vector<double> row_sums;          // (B, H, 4): sum g and sum g X per source row
  std::vector<T> pose_inv;               // (B, 6)
  std::vector<T> valid_iw;               // (B, 1, H, W)
  std::vector<T> grad_splat;             // (B, 1, H, W)
  std::vector<T> grad_pose_inv;          // (B, 6)
  std::vector<T> grad_resample_depth;    // (B, 1, H, W): inverse_resample path into the splatted depth
  std::vector<T> grad_pose_direct;       // (B, 6): inverse_resample path into the pose
  InverseWarpWorkspace inverse;
};

namespace detail {

template <class T>
struct ForwardWarpFrame {
  ReprojectionFrame<T> proj;
  Matrix3<T> K_up_inv;
  Matrix3<T> R;
  std::array<Matrix3<T>, 3> dR;
};

template <class T>
ForwardWarpFrame<T> forward_warp_frame(const ForwardWarpInputs<T>& in, Index b, const Options& opt) {
  ForwardWarpFrame<T> f;
  const Matrix3<T> K = read_matrix3(in.K, b);
  const Matrix3<T> K_up = upsample_intrinsics<T>(K, T(opt.upsample), opt.intrinsics);
  const Vector6<T> xi = read_pose(in.pose, b);
  Eigen::Matrix<T, 9, 3> J_R;
  f.R = euler2mat<T>(xi.template tail<3>(), J_R);
  for (int k = 0; k < 3; ++k) f.dR[k] = Eigen::Map<const Matrix3<T>>(J_R.col(k).data());
  f.K_up_inv = intrinsics_inverse(K_up);
  f.proj = reprojection_frame<T>(K_up, K, f.R, xi.template head<3>());
  return f;
}

/// The target pixel of a point reprojected to (u, v) with depth Z, or false if it is dropped (out
/// of view, behind: Z <= min_depth, which includes every clamped point, whose Z is min_depth).
template <class T>
bool splat_target(T u, T v, T z, Index H, Index W, T min_depth, SplatRounding rounding, Index& xt, Index& yt) {
  using std::isfinite;
  if (!(z > min_depth) || !isfinite(u) || !isfinite(v)) return false;
  if (rounding == SplatRounding::nearest) {
    if (!(u >= T(-0.5) && u < T(W) - T(0.5) && v >= T(-0.5) && v < T(H) - T(0.5))) return false;
    xt = static_cast<Index>(u + T(0.5));  // u + 1/2 >= 0: truncation is floor
    yt = static_cast<Index>(v + T(0.5));
  } else {  // truncation toward zero, as `.long()`: (-1, 0) lands in column 0
    if (!(u > T(-1) && u < T(W) && v > T(-1) && v < T(H))) return false;
    xt = static_cast<Index>(u);
    yt = static_cast<Index>(v);
  }
  return xt >= 0 && xt < W && yt >= 0 && yt < H;
}

template <class T>
bool splat_target(const Reprojection<T>& r, Index H, Index W, T min_depth, SplatRounding rounding, Index& xt,
                  Index& yt) {
  return !r.clamped && splat_target(r.u, r.v, r.z, H, W, min_depth, rounding, xt, yt);
}

inline std::uint64_t zbuffer_key(float inverse_depth, std::uint32_t index) {
  std::uint32_t bits;
  std::memcpy(&bits, &inverse_depth, sizeof bits);  // positive floats order like their bits
  return (std::uint64_t(bits) << 32) | std::uint64_t(0xFFFFFFFFu - index);
}

inline void atomic_max(std::atomic<std::uint64_t>& a, std::uint64_t v) {
  std::uint64_t cur = a.load(std::memory_order_relaxed);
  while (cur < v && !a.compare_exchange_weak(cur, v, std::memory_order_relaxed)) {
  }
}

/// Validates the inputs; returns {B, C, H, W, N, alpha}.
template <class T>
std::array<Index, 6> check_forward_warp_inputs(const char* fn, const ForwardWarpInputs<T>& in, const Options& opt) {
  const auto dims = check_warp_batch(fn, in.image, in.depth, in.pose, in.K);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  check_optional_shape(fn, "masks", in.masks, {B, kAny, H, W});
  check_positive_finite(fn, "min_depth", opt.min_depth);
  if (opt.upsample < 1 || opt.upsample > 8)
    fail(fn, "option 'upsample' (alpha) must be in [1, 8], got " + std::to_string(opt.upsample));
  const Index alpha = opt.upsample;
  if (alpha * alpha * H * W >= Index(1) << 31)
    fail(fn, "the upsampled grid alpha^2 H W = " + std::to_string(alpha * alpha * H * W) + " must be < 2^31");
  check_batch_cameras(fn, in.K, finite_parameter("pose", in.pose));
  return {B, C, H, W, in.masks.defined() ? in.masks.size(1) : 0, alpha};
}

template <class T>
InverseWarpInputs<T> resample_inputs(const ForwardWarpInputs<T>& in, const ForwardWarpOutputs<T>& out,
                                     ForwardWarpWorkspace<T>& ws, Index B) {
  return {in.image, TensorView<const T, 4>(out.depth), TensorView<const T, 2>(ws.pose_inv.data(), {B, 6}), in.K,
          in.masks};
}

}  // namespace detail

/// Forward warp of a batch (eq. 3-4); see the header comment. All of out.warped, out.depth,
/// out.valid and out.source_index are required (the backward needs source_index and depth).
template <class T>
void forward_warp(const ForwardWarpInputs<T>& in, const ForwardWarpOutputs<T>& out, ForwardWarpWorkspace<T>& ws,
                  const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "forward_warp: T must be float or double");
  constexpr const char* fn = "forward_warp";
  const auto dims = detail::check_forward_warp_inputs(fn, in, opt);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3], N = dims[4], alpha = dims[5];
  detail::check_shape(fn, "warped", out.warped, {B, C, H, W});
  detail::check_shape(fn, "depth (output)", out.depth, {B, 1, H, W});
  detail::check_shape(fn, "valid", out.valid, {B, 1, H, W});
  detail::check_shape(fn, "source_index", out.source_index, {B, 1, H, W});
  if (N > 0)
    detail::check_shape(fn, "masks (output)", out.masks, {B, N, H, W});
  else if (out.masks.defined())
    detail::fail(fn, "output 'masks' was given without input 'masks'");

  const Index HW = H * W, Hu = alpha * H, Wu = alpha * W;
  const std::size_t total = static_cast<std::size_t>(B * HW);
  if (ws.zbuffer_size < total) {
    ws.zbuffer.reset(new std::atomic<std::uint64_t>[total]);
    ws.zbuffer_size = total;
  }
  std::vector<detail::ForwardWarpFrame<T>> frames;
  frames.reserve(static_cast<std::size_t>(B));
  for (Index b = 0; b < B; ++b) frames.push_back(detail::forward_warp_frame(in, b, opt));
  const T min_depth = static_cast<T>(opt.min_depth);
  std::atomic<std::uint64_t>* zbuf = ws.zbuffer.get();

  INSTA_DM_OMP(parallel for schedule(static))
  for (Index i = 0; i < B * HW; ++i) zbuf[i].store(0, std::memory_order_relaxed);

  // Splat every sub-pixel into the z-buffer.
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b) {
    for (Index yu = 0; yu < Hu; ++yu) {
      const auto& f = frames[static_cast<std::size_t>(b)];
      const T* depth_row = &in.depth(b, 0, yu / alpha, 0);
      const Index depth_stride = in.depth.stride(3);
      // a row of sub-pixels in chunks: the coordinates first (detail::reproject_row, the values of
      // reproject_pixel), then the splats
      constexpr Index kChunk = 256;
      T ds[kChunk], us[kChunk], vs[kChunk], zs[kChunk];
      for (Index x0 = 0; x0 < Wu; x0 += kChunk) {
        const Index n = std::min(kChunk, Wu - x0);
        for (Index j = 0; j < n; ++j) ds[j] = depth_row[((x0 + j) / alpha) * depth_stride];
        detail::reproject_row(f.proj, x0, n, T(yu), ds, 1, min_depth, us, vs, zs);
        for (Index j = 0; j < n; ++j) {
          Index xt, yt;
          if (!detail::splat_target(us[j], vs[j], zs[j], H, W, min_depth, opt.splat_rounding, xt, yt)) continue;
          const auto index = static_cast<std::uint32_t>(yu * Wu + x0 + j);
          detail::atomic_max(zbuf[b * HW + yt * W + xt], detail::zbuffer_key(float(T(1) / zs[j]), index));
        }
      }
    }
  }

  // Resolve the winners.
  const bool splat_values = opt.forward_image == ForwardImageMode::splat;
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b) {
    for (Index yt = 0; yt < H; ++yt) {
      const auto& f = frames[static_cast<std::size_t>(b)];
      for (Index xt = 0; xt < W; ++xt) {
        const std::uint64_t key = zbuf[b * HW + yt * W + xt].load(std::memory_order_relaxed);
        if (key == 0) {
          out.depth(b, 0, yt, xt) = T(0);
          out.valid(b, 0, yt, xt) = T(0);
          out.source_index(b, 0, yt, xt) = -1;
          if (splat_values) {
            for (Index c = 0; c < C; ++c) out.warped(b, c, yt, xt) = T(0);
            for (Index k = 0; k < N; ++k) out.masks(b, k, yt, xt) = T(0);
          }
          continue;
        }
        const auto index = static_cast<Index>(0xFFFFFFFFu - std::uint32_t(key & 0xFFFFFFFFu));
        const Index xu = index % Wu, yu = index / Wu, xs = xu / alpha, ys = yu / alpha;
        const auto r = detail::reproject_pixel(f.proj, T(xu), T(yu), in.depth(b, 0, ys, xs), min_depth);
        out.depth(b, 0, yt, xt) = r.z;
        out.valid(b, 0, yt, xt) = T(1);
        out.source_index(b, 0, yt, xt) = static_cast<std::int32_t>(index);
        if (splat_values) {
          for (Index c = 0; c < C; ++c) out.warped(b, c, yt, xt) = in.image(b, c, ys, xs);
          for (Index k = 0; k < N; ++k) out.masks(b, k, yt, xt) = in.masks(b, k, ys, xs);
        }
      }
    }
  }
  if (splat_values) return;

  // The released code's way: inverse-warp the source with the splatted depth and P_{s->t}^-1.
  ws.pose_inv.resize(static_cast<std::size_t>(B * 6));
  for (Index b = 0; b < B; ++b) {
    const Vector6<T> inv = pose_inverse<T>(detail::read_pose(in.pose, b));
    for (int k = 0; k < 6; ++k) ws.pose_inv[static_cast<std::size_t>(b * 6 + k)] = inv(k);
  }
  ws.valid_iw.resize(total);
  const TensorView<T, 4> valid_iw(ws.valid_iw.data(), {B, 1, H, W});
  inverse_warp<T>(detail::resample_inputs(in, out, ws, B), {out.warped, valid_iw, {}, out.masks}, opt);
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) out.valid(b, 0, y, x) *= valid_iw(b, 0, y, x);
}

/// The backward of forward_warp with the winners of `out` held fixed. Fills the gradients given
/// (overwritten). Masks carry no gradient.
template <class T>
void forward_warp_backward(const ForwardWarpInputs<T>& in, const ForwardWarpOutputs<T>& out,
                           const ForwardWarpGradOutputs<T>& grad_out, const ForwardWarpGradInputs<T>& grad_in,
                           ForwardWarpWorkspace<T>& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "forward_warp_backward: T must be float or double");
  constexpr const char* fn = "forward_warp_backward";
  const auto dims = detail::check_forward_warp_inputs(fn, in, opt);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3], alpha = dims[5];
  detail::check_shape(fn, "depth (output)", out.depth, {B, 1, H, W});
  detail::check_shape(fn, "source_index", out.source_index, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_out.warped", grad_out.warped, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_out.depth", grad_out.depth, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.image", grad_in.image, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_in.depth", grad_in.depth, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.pose", grad_in.pose, {B, 6});

  const Index HW = H * W, Hu = alpha * H, Wu = alpha * W;
  const std::size_t total = static_cast<std::size_t>(B * HW);
  const bool splat_values = opt.forward_image == ForwardImageMode::splat;
  const bool want_geometry = (grad_in.depth.defined() || grad_in.pose.defined()) && !opt.detach_forward_warp;
  const T min_depth = static_cast<T>(opt.min_depth);

  // Upstream gradient of the splatted depth; in inverse_resample mode the image path adds to it.
  ws.grad_splat.assign(total, T(0));
  const TensorView<T, 4> grad_splat(ws.grad_splat.data(), {B, 1, H, W});
  if (grad_out.depth.defined() && want_geometry) {
    INSTA_DM_OMP(parallel for collapse(2) schedule(static))
    for (Index b = 0; b < B; ++b)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) grad_splat(b, 0, y, x) = grad_out.depth(b, 0, y, x);
  }
  ws.grad_pose_direct.clear();  // (B, 6) through the inverse pose, inverse_resample mode only
  if (!splat_values && (grad_in.image.defined() || want_geometry)) {
    ws.pose_inv.resize(static_cast<std::size_t>(B * 6));
    for (Index b = 0; b < B; ++b) {
      const Vector6<T> inv = pose_inverse<T>(detail::read_pose(in.pose, b));
      for (int k = 0; k < 6; ++k) ws.pose_inv[static_cast<std::size_t>(b * 6 + k)] = inv(k);
    }
    ws.grad_pose_inv.assign(static_cast<std::size_t>(B * 6), T(0));
    ws.grad_resample_depth.resize(want_geometry ? total : 0);
    const TensorView<T, 4> g_depth_view =
        want_geometry ? TensorView<T, 4>(ws.grad_resample_depth.data(), {B, 1, H, W}) : TensorView<T, 4>();
    const TensorView<T, 2> g_pose_view =
        want_geometry ? TensorView<T, 2>(ws.grad_pose_inv.data(), {B, 6}) : TensorView<T, 2>();
    auto rin = detail::resample_inputs(in, out, ws, B);
    rin.ref_map = {};  // masks carry no gradient
    inverse_warp_backward<T>(rin, {grad_out.warped, {}, {}}, {grad_in.image, g_depth_view, g_pose_view, {}},
                             ws.inverse, opt);
    if (want_geometry) {
      for (std::size_t i = 0; i < total; ++i) ws.grad_splat[i] += ws.grad_resample_depth[i];
      ws.grad_pose_direct.assign(static_cast<std::size_t>(B * 6), T(0));
      for (Index b = 0; b < B; ++b) {
        Eigen::Matrix<T, 6, 6> J_inv;
        pose_inverse<T>(detail::read_pose(in.pose, b), J_inv);
        const Eigen::Map<const Vector6<T>> g(&ws.grad_pose_inv[static_cast<std::size_t>(b * 6)]);
        const Vector6<T> gp = J_inv.transpose() * g;
        for (int k = 0; k < 6; ++k) ws.grad_pose_direct[static_cast<std::size_t>(b * 6 + k)] = gp(k);
      }
    }
  }
  const bool gather_image = splat_values && grad_in.image.defined();
  if (!gather_image && !want_geometry) {
    if (grad_in.depth.defined())
      for (Index b = 0; b < B; ++b)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) grad_in.depth(b, 0, y, x) = T(0);
    if (grad_in.pose.defined())
      for (Index b = 0; b < B; ++b)
        for (int k = 0; k < 6; ++k) grad_in.pose(b, k) = T(0);
    return;
  }

  // Which target pixel each sub-pixel won (each wins at most one): the gather below is race-free.
  ws.won_target.assign(static_cast<std::size_t>(B * Hu * Wu), -1);
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        const std::int32_t s = out.source_index(b, 0, y, x);
        if (s >= 0 && s < Hu * Wu) ws.won_target[static_cast<std::size_t>(b * Hu * Wu + s)] = std::int32_t(y * W + x);
      }

  std::vector<detail::ForwardWarpFrame<T>> frames;
  frames.reserve(static_cast<std::size_t>(B));
  for (Index b = 0; b < B; ++b) frames.push_back(detail::forward_warp_frame(in, b, opt));
  const bool want_pose = want_geometry && grad_in.pose.defined();
  if (want_pose) ws.row_sums.assign(static_cast<std::size_t>(B * H * 4), 0.0);

  // Per source pixel, gather from the targets its alpha^2 sub-pixels won.
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b) {
    for (Index ys = 0; ys < H; ++ys) {
      const auto& f = frames[static_cast<std::size_t>(b)];
      double acc[4] = {0, 0, 0, 0};
      for (Index xs = 0; xs < W; ++xs) {
        const T d = in.depth(b, 0, ys, xs);
        T g_d = T(0);
        if (gather_image)
          for (Index c = 0; c < C; ++c) grad_in.image(b, c, ys, xs) = T(0);
        for (Index j = 0; j < alpha; ++j) {
          for (Index i = 0; i < alpha; ++i) {
            const Index yu = ys * alpha + j, xu = xs * alpha + i;
            const std::int32_t t = ws.won_target[static_cast<std::size_t>(b * Hu * Wu + yu * Wu + xu)];
            if (t < 0) continue;
            const Index yt = t / W, xt = t % W;
            if (gather_image)
              for (Index c = 0; c < C; ++c)
                if (grad_out.warped.defined()) grad_in.image(b, c, ys, xs) += grad_out.warped(b, c, yt, xt);
            if (!want_geometry) continue;
            const T g = grad_splat(b, 0, yt, xt);
            if (g == T(0)) continue;
            // Z = (R X + t)_z with X = d K_up^-1 p_u:  dZ/dd = q_z, dZ/dt_z = 1, dZ/dr_k = (dR_k X)_z
            const auto r = detail::reproject_pixel(f.proj, T(xu), T(yu), d, min_depth);
            g_d += g * r.q(2);
            if (want_pose) {
              const Vector3<T> X = d * (f.K_up_inv * Vector3<T>(T(xu), T(yu), T(1)));
              acc[0] += double(g);
              for (int k = 0; k < 3; ++k) acc[1 + k] += double(g) * double(X(k));
            }
          }
        }
        if (grad_in.depth.defined()) grad_in.depth(b, 0, ys, xs) = want_geometry ? g_d : T(0);
      }
      if (want_pose)
        for (int k = 0; k < 4; ++k) ws.row_sums[static_cast<std::size_t>((b * H + ys) * 4 + k)] = acc[k];
    }
  }
  if (!grad_in.pose.defined()) return;
  for (Index b = 0; b < B; ++b) {
    if (!want_geometry) {
      for (int k = 0; k < 6; ++k) grad_in.pose(b, k) = T(0);
      continue;
    }
    double sum[4] = {0, 0, 0, 0};
    for (Index y = 0; y < H; ++y)
      for (int k = 0; k < 4; ++k) sum[k] += ws.row_sums[static_cast<std::size_t>((b * H + y) * 4 + k)];
    const auto& f = frames[static_cast<std::size_t>(b)];
    const Vector3<double> gX(sum[1], sum[2], sum[3]);
    double g[6] = {0, 0, sum[0], 0, 0, 0};
    for (int k = 0; k < 3; ++k) g[3 + k] = f.dR[k].row(2).template cast<double>().dot(gX);
    for (int k = 0; k < 6; ++k) {
      const double direct =
          ws.grad_pose_direct.empty() ? 0.0 : double(ws.grad_pose_direct[static_cast<std::size_t>(b * 6 + k)]);
      grad_in.pose(b, k) = static_cast<T>(g[k] + direct);
    }
  }
}

}  // namespace insta_dm
