// insta_dm/inverse_warp.hpp: inverse warping, paper eq. 2, with its analytic backward.
//
// For every target pixel p_t = (u, v) with depth D_t(p_t) and the pose P_{t->s} = [R | t]:
//     P   = K (R D_t(p_t) K^-1 [u, v, 1]^T + t)          (homogeneous source pixel)
//     Z   = max(P_z, min_depth)                          (D^sc, the scale-consistent depth)
//     p_s = (P_x / Z, P_y / Z)
//     warped(p_t)  = I_s(p_s)          bilinear, see sampling.hpp
//     valid(p_t)   = [p_s in [0, W-1] x [0, H-1]]
//     sampled(p_t) = M_s(p_s)          optional: any source map (e.g. D_s for L_g) at the same p_s
// Since P = d A p + K t with A = K R K^-1, the kernel needs one 3x3 product per pixel
// (detail/reprojection.hpp evaluates it in displacement form, exact for the identity motion).
//
// The dense API is shaped for autograd wrappers: `inverse_warp` fills caller-provided outputs, and
// `inverse_warp_backward` recomputes the coordinates from the same inputs (nothing needs saving but
// the inputs; each pixel once, kept in the workspace for the image-gradient scatter) and fills
// caller-provided gradient buffers. Gradients are bitwise independent of the
// thread count: image gradients are scattered plane by plane, pose gradients summed per row in
// double and then reduced in row order.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Core>

#include "camera.hpp"
#include "detail/camera_checks.hpp"
#include "detail/check.hpp"
#include "detail/reprojection.hpp"
#include "options.hpp"
#include "parallel.hpp"
#include "reprojection.hpp"
#include "sampling.hpp"
#include "se3.hpp"
#include "tensor.hpp"

namespace insta_dm {

template <class T>
struct InverseWarpInputs {
  TensorView<const T, 4> image;    ///< source image I_s (B, C, H, W)
  TensorView<const T, 4> depth;    ///< target depth D_t (B, 1, H, W)
  TensorView<const T, 2> pose;     ///< P_{t->s} as [tx, ty, tz, rx, ry, rz] (B, 6)
  TensorView<const T, 3> K;        ///< intrinsics (B, 3, 3)
  TensorView<const T, 4> ref_map;  ///< optional source map sampled at the same p_s (B, Cr, H, W)
};

template <class T>
struct InverseWarpOutputs {
  TensorView<T, 4> warped;          ///< required, (B, C, H, W)
  TensorView<T, 4> valid;           ///< optional, (B, 1, H, W), 1 where p_s is inside the source
  TensorView<T, 4> computed_depth;  ///< optional, (B, 1, H, W), D^sc = max(P_z, min_depth)
  TensorView<T, 4> sampled_ref;     ///< required iff ref_map is given, (B, Cr, H, W)
};

/// Upstream gradients (dL/d output). Undefined views mean zero.
template <class T>
struct InverseWarpGradOutputs {
  TensorView<const T, 4> warped;          ///< (B, C, H, W)
  TensorView<const T, 4> computed_depth;  ///< (B, 1, H, W)
  TensorView<const T, 4> sampled_ref;     ///< (B, Cr, H, W)
};

/// Gradients to fill (overwritten, not accumulated). Undefined views are not computed.
template <class T>
struct InverseWarpGradInputs {
  TensorView<T, 4> image;    ///< (B, C, H, W)
  TensorView<T, 4> depth;    ///< (B, 1, H, W)
  TensorView<T, 2> pose;     ///< (B, 6)
  TensorView<T, 4> ref_map;  ///< (B, Cr, H, W)
};

/// Reusable scratch memory of inverse_warp_backward; keep one per thread of the caller and reuse it
/// across calls so that no call allocates once the largest batch has been seen.
struct InverseWarpWorkspace {
  std::vector<double> row_sums;  // (B, H, 12): sum of dL/dP and of dL/dP (d p)^T per row
  std::vector<float> coords_f;   // (B, H, W, 2): p_s of every target pixel, for the scatter (float)
  std::vector<double> coords_d;  // the same for double
};

namespace detail {
inline std::vector<float>& workspace_coords(InverseWarpWorkspace& ws, float) { return ws.coords_f; }
inline std::vector<double>& workspace_coords(InverseWarpWorkspace& ws, double) { return ws.coords_d; }
}  // namespace detail

namespace detail {

/// Validates the inputs shared by forward and backward; returns {B, C, H, W, Cr}.
template <class T>
std::array<Index, 5> check_inverse_warp_inputs(const char* fn, const InverseWarpInputs<T>& in,
                                               const Options& opt) {
  const auto dims = check_warp_batch(fn, in.image, in.depth, in.pose, in.K);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  check_optional_shape(fn, "ref_map", in.ref_map, {B, kAny, H, W});
  const Index Cr = in.ref_map.defined() ? in.ref_map.size(1) : 0;
  check_positive_finite(fn, "min_depth", opt.min_depth);
  check_batch_cameras(fn, in.K, finite_parameter("pose", in.pose));
  return {B, C, H, W, Cr};
}

/// Per-batch constants of the kernel (see detail/reprojection.hpp): the target grid and the
/// source image share K.
template <class T>
struct InverseWarpFrame {
  ReprojectionFrame<T> proj;
  Matrix3<T> K;
  Matrix3<T> K_inv;
  Vector6<T> pose;
};

template <class T>
InverseWarpFrame<T> inverse_warp_frame(const InverseWarpInputs<T>& in, Index b) {
  InverseWarpFrame<T> f;
  f.K = read_matrix3(in.K, b);
  f.K_inv = intrinsics_inverse(f.K);
  f.pose = read_pose(in.pose, b);
  f.proj = reprojection_frame<T>(f.K, f.K, euler2mat<T>(f.pose.template tail<3>()), f.pose.template head<3>());
  return f;
}

template <class T>
INSTA_DM_ALWAYS_INLINE Reprojection<T> reproject_pixel(const InverseWarpFrame<T>& f, Index x, Index y, T d, T min_depth) {
  return reproject_pixel(f.proj, T(x), T(y), d, min_depth);
}

/// The backward of one reprojected pixel (detail/reprojection.hpp), shared by the inverse warps:
/// from g = (dL/du, dL/dv, dL/dZ) to dL/dP (u = P_x / Z, v = P_y / Z, Z = P_z; dL/dZ is dropped
/// where the clamp holds Z constant), added to the 12 pose sums (accumulate_pose_sums) when
/// `pose_sums` is given and dL/dP != 0; returns dL/dd = dL/dP . q (P = d q + c).
template <class T>
INSTA_DM_ALWAYS_INLINE T reprojection_backward(const Reprojection<T>& r, T gu, T gv, T gz, T d, Index x, Index y, double* pose_sums) {
  T gP[3] = {gu / r.z, gv / r.z, T(0)};
  if (!r.clamped) gP[2] = gz - (gu * r.u + gv * r.v) / r.z;
  if (pose_sums && (gP[0] != T(0) || gP[1] != T(0) || gP[2] != T(0))) {
    const double g[3] = {double(gP[0]), double(gP[1]), double(gP[2])};
    accumulate_pose_sums(pose_sums, g, double(d), double(x), double(y));
  }
  return gP[0] * r.q(0) + gP[1] * r.q(1) + gP[2] * r.q(2);
}

}  // namespace detail

/// Inverse warp of a batch (eq. 2). Fills out.warped and whichever of out.valid,
/// out.computed_depth, out.sampled_ref are given. Depth values are data: a point that lands
/// behind the source camera (P_z < min_depth, e.g. d < 0) gets Z = min_depth and usually projects
/// far outside (warped 0, valid 0); NaN depth gives warped 0, valid 0, computed_depth NaN (and NaN
/// gradients, as in torch).
template <class T>
void inverse_warp(const InverseWarpInputs<T>& in, const InverseWarpOutputs<T>& out,
                  const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "inverse_warp: T must be float or double");
  constexpr const char* fn = "inverse_warp";
  const auto dims = detail::check_inverse_warp_inputs(fn, in, opt);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3], Cr = dims[4];
  detail::check_shape(fn, "warped", out.warped, {B, C, H, W});
  detail::check_optional_shape(fn, "valid", out.valid, {B, 1, H, W});
  detail::check_optional_shape(fn, "computed_depth", out.computed_depth, {B, 1, H, W});
  if (Cr > 0)
    detail::check_shape(fn, "sampled_ref", out.sampled_ref, {B, Cr, H, W});
  else if (out.sampled_ref.defined())
    detail::fail(fn, "argument 'sampled_ref' was given without 'ref_map'");

  std::vector<detail::InverseWarpFrame<T>> frames;
  frames.reserve(static_cast<std::size_t>(B));
  for (Index b = 0; b < B; ++b) frames.push_back(detail::inverse_warp_frame(in, b));
  const T min_depth = static_cast<T>(opt.min_depth);
  const T umax = T(W - 1), vmax = T(H - 1);

  // Per row, in chunks: the coordinates first (detail::reproject_row, vectorisable), then the gathers.
  constexpr Index kChunk = 256;
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b) {
    for (Index y = 0; y < H; ++y) {
      const auto& f = frames[static_cast<std::size_t>(b)];
      T us[kChunk], vs[kChunk], zs[kChunk];
      for (Index x0 = 0; x0 < W; x0 += kChunk) {
        const Index n = std::min(kChunk, W - x0);
        detail::reproject_row(f.proj, x0, n, T(y), &in.depth(b, 0, y, x0), in.depth.stride(3), min_depth, us, vs, zs);
        for (Index j = 0; j < n; ++j) {
          const Index x = x0 + j;
          const T u = us[j], v = vs[j];
          const auto s = bilinear_stencil(u, v, H, W, in.image.stride(2), in.image.stride(3), opt.padding);
          for (Index c = 0; c < C; ++c) out.warped(b, c, y, x) = s.sample(&in.image(b, c, 0, 0));
          if (out.valid.defined())
            out.valid(b, 0, y, x) = (u >= T(0) && u <= umax && v >= T(0) && v <= vmax) ? T(1) : T(0);
          if (out.computed_depth.defined()) out.computed_depth(b, 0, y, x) = zs[j];
          if (Cr > 0) {
            const auto sr = in.ref_map.stride(2) == in.image.stride(2) && in.ref_map.stride(3) == in.image.stride(3)
                                ? s
                                : bilinear_stencil(u, v, H, W, in.ref_map.stride(2), in.ref_map.stride(3), opt.padding);
            for (Index c = 0; c < Cr; ++c) out.sampled_ref(b, c, y, x) = sr.sample(&in.ref_map(b, c, 0, 0));
          }
        }
      }
    }
  }
}

/// The backward of inverse_warp: maps upstream gradients of warped, computed_depth and sampled_ref
/// to gradients of image, depth, pose and ref_map (each filled only when given). `valid` is a
/// step function and has no gradient. Where the Z clamp is active, Z is constant.
template <class T>
void inverse_warp_backward(const InverseWarpInputs<T>& in, const InverseWarpGradOutputs<T>& grad_out,
                           const InverseWarpGradInputs<T>& grad_in, InverseWarpWorkspace& ws,
                           const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "inverse_warp_backward: T must be float or double");
  constexpr const char* fn = "inverse_warp_backward";
  const auto dims = detail::check_inverse_warp_inputs(fn, in, opt);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3], Cr = dims[4];
  detail::check_optional_shape(fn, "grad_out.warped", grad_out.warped, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_out.computed_depth", grad_out.computed_depth, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.image", grad_in.image, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_in.depth", grad_in.depth, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.pose", grad_in.pose, {B, 6});
  if (Cr > 0) {
    detail::check_optional_shape(fn, "grad_out.sampled_ref", grad_out.sampled_ref, {B, Cr, H, W});
    detail::check_optional_shape(fn, "grad_in.ref_map", grad_in.ref_map, {B, Cr, H, W});
  } else if (grad_out.sampled_ref.defined() || grad_in.ref_map.defined()) {
    detail::fail(fn, "a gradient of 'sampled_ref' or 'ref_map' was given without 'ref_map'");
  }

  std::vector<detail::InverseWarpFrame<T>> frames;
  frames.reserve(static_cast<std::size_t>(B));
  for (Index b = 0; b < B; ++b) frames.push_back(detail::inverse_warp_frame(in, b));
  const T min_depth = static_cast<T>(opt.min_depth);

  // 1. One pass over the target pixels (each reprojected once): p_s kept for the scatter of step 2,
  // and the depth and pose gradients through the coordinates and D^sc.
  const bool want_image = grad_in.image.defined() && grad_out.warped.defined();
  const bool want_ref = grad_in.ref_map.defined() && grad_out.sampled_ref.defined();
  const bool want_scatter = want_image || want_ref;
  const bool want_pose = grad_in.pose.defined();
  const bool want_chain = grad_in.depth.defined() || want_pose;
  auto& coords = detail::workspace_coords(ws, T());
  if (want_scatter && coords.size() < static_cast<std::size_t>(2 * B * H * W))
    coords.resize(static_cast<std::size_t>(2 * B * H * W));
  if (want_pose) ws.row_sums.assign(static_cast<std::size_t>(B * H * 12), 0.0);
  if (want_scatter || want_chain) {
    INSTA_DM_OMP(parallel for collapse(2) schedule(static))
    for (Index b = 0; b < B; ++b) {
      for (Index y = 0; y < H; ++y) {
        const auto& f = frames[static_cast<std::size_t>(b)];
        double acc[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
        T* uv = want_scatter ? &coords[static_cast<std::size_t>(2 * ((b * H + y) * W))] : nullptr;
        for (Index x = 0; x < W; ++x) {
          const T d = in.depth(b, 0, y, x);
          const auto r = detail::reproject_pixel(f, x, y, d, min_depth);
          if (uv) {
            uv[2 * x] = r.u;
            uv[2 * x + 1] = r.v;
          }
          if (!want_chain) continue;
          T gu = T(0), gv = T(0);
          // d(sum_c g_c sample_c)/d(u, v) of one sampled map (image or ref_map) and its output gradient.
          const auto add_sampling_gradient = [&](const auto& map, const auto& grad, Index channels) {
            const auto s = bilinear_stencil(r.u, r.v, H, W, map.stride(2), map.stride(3), opt.padding);
            for (Index c = 0; c < channels; ++c) {
              const T g = grad(b, c, y, x);
              if (g == T(0)) continue;
              const T* plane = &map(b, c, 0, 0);
              gu += g * s.sample_dx(plane);
              gv += g * s.sample_dy(plane);
            }
          };
          if (grad_out.warped.defined()) add_sampling_gradient(in.image, grad_out.warped, C);
          if (Cr > 0 && grad_out.sampled_ref.defined()) add_sampling_gradient(in.ref_map, grad_out.sampled_ref, Cr);
          const T gz = grad_out.computed_depth.defined() ? grad_out.computed_depth(b, 0, y, x) : T(0);
          const T g_d = detail::reprojection_backward(r, gu, gv, gz, d, x, y, want_pose ? acc : nullptr);
          if (grad_in.depth.defined()) grad_in.depth(b, 0, y, x) = g_d;
        }
        if (want_pose) {
          double* dst = &ws.row_sums[static_cast<std::size_t>((b * H + y) * 12)];
          for (int k = 0; k < 12; ++k) dst[k] = acc[k];
        }
      }
    }
  }

  // 2. Image and ref-map gradients: a scatter from the kept p_s, one (b, channel) plane per
  // iteration, race-free, in pixel order whatever the thread count.
  if (grad_in.image.defined() || grad_in.ref_map.defined()) {
    const Index planes = B * (C + Cr);
    INSTA_DM_OMP(parallel for schedule(dynamic, 1))
    for (Index i = 0; i < planes; ++i) {
      const Index b = i / (C + Cr), c = i % (C + Cr);
      const bool is_ref = c >= C;
      const TensorView<T, 4>& g_src = is_ref ? grad_in.ref_map : grad_in.image;
      if (!g_src.defined()) continue;
      const Index ch = is_ref ? c - C : c;
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) g_src(b, ch, y, x) = T(0);
      if (is_ref ? !want_ref : !want_image) continue;
      const TensorView<const T, 4>& g_up = is_ref ? grad_out.sampled_ref : grad_out.warped;
      T* plane = &g_src(b, ch, 0, 0);
      const Index sy = g_src.stride(2), sx = g_src.stride(3);
      for (Index y = 0; y < H; ++y) {
        const T* uv = &coords[static_cast<std::size_t>(2 * ((b * H + y) * W))];
        for (Index x = 0; x < W; ++x) {
          const T g = g_up(b, ch, y, x);
          if (g == T(0)) continue;
          bilinear_stencil(uv[2 * x], uv[2 * x + 1], H, W, sy, sx, opt.padding).scatter(plane, g);
        }
      }
    }
  }

  if (!want_pose) return;
  // Pose gradients from the per-row sums, reduced in row order (detail::pose_gradient_from_sums).
  for (Index b = 0; b < B; ++b) {
    double sum[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
    for (Index y = 0; y < H; ++y) {
      const double* src = &ws.row_sums[static_cast<std::size_t>((b * H + y) * 12)];
      for (int k = 0; k < 12; ++k) sum[k] += src[k];
    }
    const auto& f = frames[static_cast<std::size_t>(b)];
    const Vector6<double> g = detail::pose_gradient_from_sums<T>(f.K, f.K, f.pose.template tail<3>(), sum);
    for (int k = 0; k < 6; ++k) grad_in.pose(b, k) = static_cast<T>(g(k));
  }
}

}  // namespace insta_dm
