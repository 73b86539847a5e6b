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
// the inputs; each pixel once) and fills caller-provided gradient buffers. Gradients are bitwise
// independent of the thread count: every image-gradient value receives its terms in target-pixel
// order (a thread owns whole batch items, or a band of source rows), pose gradients are summed per
// row in double and then reduced in row order.
//
// Fast path: where all four taps of p_s lie inside the source (0 <= u < W-1, 0 <= v < H-1) both
// paddings agree, so the kernels take that case for a row chunk at a time without branches or
// clamps (detail::interior_stencils) and the rest through bilinear_stencil; the two give the same
// values bit for bit (tests/test_inverse_warp_paths.cpp).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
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

INSTA_DM_SIMD_WARNINGS_OFF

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
  std::vector<float> coords_f;   // (B, H, W, 2): p_s of every target pixel, for the banded scatter (float)
  std::vector<double> coords_d;  // the same for double
  std::vector<std::int32_t> source_rows;  // (B, H, 2): the first and last source row each target row's stencils touch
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

constexpr Index kWarpChunk = 256;

/// Per-row-chunk scratch of the inverse warps: p_s = (u, v), Z, and the interior stencils.
template <class T>
struct WarpChunk {
  T u[kWarpChunk], v[kWarpChunk], z[kWarpChunk];
  T wx[kWarpChunk], wy[kWarpChunk];             // x - x0, y - y0
  T w[4][kWarpChunk];                           // BilinearStencil::weight
  std::int32_t x0[kWarpChunk], y0[kWarpChunk];  // floor(u), floor(v); x0 = -1 where not interior
};

/// For the pixels j < n of a chunk: where all four taps lie inside (0 <= u < W-1, 0 <= v < H-1,
/// false for NaN) bilinear_stencil takes its interior branch under either padding, with
/// x0 = floor(u), wx = u - x0 (and likewise v) and the same weights: those are stored, the same
/// values bit for bit. Elsewhere x0 = -1 (the rest is meaningless) and the caller takes the
/// general stencil. Branch-free, so that it vectorises.
template <class T>
INSTA_DM_ALWAYS_INLINE void interior_stencils(WarpChunk<T>& k, Index n, Index H, Index W) {
  const T umax = T(W - 1), vmax = T(H - 1);
  INSTA_DM_OMP(simd)
  for (Index j = 0; j < n; ++j) {
    const T u = k.u[j], v = k.v[j];
    const bool interior = (u >= T(0)) & (u < umax) & (v >= T(0)) & (v < vmax);  // no branches
    const T uc = select(interior, u, T(0)), vc = select(interior, v, T(0));
    const std::int32_t xi = static_cast<std::int32_t>(uc), yi = static_cast<std::int32_t>(vc);  // floor: uc, vc >= 0
    const T wx = uc - T(xi), wy = vc - T(yi);
    k.wx[j] = wx;
    k.wy[j] = wy;
    k.w[0][j] = (T(1) - wx) * (T(1) - wy);
    k.w[1][j] = wx * (T(1) - wy);
    k.w[2][j] = (T(1) - wx) * wy;
    k.w[3][j] = wx * wy;
    const std::int32_t m = -static_cast<std::int32_t>(interior);  // all ones where interior
    k.x0[j] = (xi & m) | ~m;                                      // xi, or -1
    k.y0[j] = yi;
  }
}

/// The most planes one pass of interior_gather serves.
constexpr Index kGatherPlanes = 8;

/// BilinearStencil::sample of the interior pixels of a chunk for up to kGatherPlanes planes of
/// equal strides (sy, sx) at once: dst[c][j * dst_stride[c]] = sum_i w_i planes[c][offset_i].
/// Non-interior pixels are left alone.
template <class T>
INSTA_DM_ALWAYS_INLINE void interior_gather(const WarpChunk<T>& k, Index n, const T* const* planes, Index np,
                                            Index sy, Index sx, T* const* dst, const Index* dst_stride) {
  for (Index j = 0; j < n; ++j) {
    if (k.x0[j] < 0) continue;
    const Index o = Index(k.y0[j]) * sy + Index(k.x0[j]) * sx;
    const T w0 = k.w[0][j], w1 = k.w[1][j], w2 = k.w[2][j], w3 = k.w[3][j];
    for (Index c = 0; c < np; ++c) {
      const T* p = planes[c] + o;
      dst[c][j * dst_stride[c]] = w0 * p[0] + w1 * p[sx] + w2 * p[sy] + w3 * p[sy + sx];
    }
  }
}

/// For every interior pixel of a chunk, su[j] += sum_c g_c d sample_c / du and likewise sv[j] for
/// dv, over up to kGatherPlanes planes of equal strides (sy, sx) in order, g_c =
/// grads[c][j * grad_stride[c]] (BilinearStencil::sample_dx, sample_dy; skipped where g_c = 0).
template <class T>
INSTA_DM_ALWAYS_INLINE void interior_sample_gradient(const WarpChunk<T>& k, Index n, const T* const* planes,
                                                     const T* const* grads, const Index* grad_stride, Index np,
                                                     Index sy, Index sx, T* su, T* sv) {
  for (Index j = 0; j < n; ++j) {
    if (k.x0[j] < 0) continue;
    const T wx = k.wx[j], wy = k.wy[j];
    const T dx0 = -(T(1) - wy), dx1 = T(1) - wy, dx2 = -wy, dx3 = wy;  // dweight_dx
    const T dy0 = -(T(1) - wx), dy1 = -wx, dy2 = T(1) - wx, dy3 = wx;  // dweight_dy
    const Index o = Index(k.y0[j]) * sy + Index(k.x0[j]) * sx;
    T au = su[j], av = sv[j];
    for (Index c = 0; c < np; ++c) {
      const T g = grads[c][j * grad_stride[c]];
      if (g == T(0)) continue;
      const T* p = planes[c] + o;
      const T p0 = p[0], p1 = p[sx], p2 = p[sy], p3 = p[sy + sx];
      au += g * (dx0 * p0 + dx1 * p1 + dx2 * p2 + dx3 * p3);
      av += g * (dy0 * p0 + dy1 * p1 + dy2 * p2 + dy3 * p3);
    }
    su[j] = au;
    sv[j] = av;
  }
}

/// Widens [lo, hi] to hold the source rows that the stencils at (u[j], v[j]), j < n, may touch
/// (a superset: rows floor(v) and floor(v) + 1 clipped to the image; none where bilinear_stencil
/// has no tap).
template <class T>
inline void touched_source_rows(const T* u, const T* v, Index n, Index H, Index W, Padding padding,
                                std::int32_t& lo, std::int32_t& hi) {
  for (Index j = 0; j < n; ++j) {
    if (!(std::isfinite(u[j]) && std::isfinite(v[j]))) continue;
    if (padding == Padding::zeros && !(u[j] > T(-1) && u[j] < T(W) && v[j] > T(-1) && v[j] < T(H))) continue;
    const T vv = std::min(std::max(v[j], T(-1)), T(H));
    const std::int32_t f = static_cast<std::int32_t>(std::floor(vv));
    const std::int32_t last = std::int32_t(H - 1);
    lo = std::min(lo, std::min(std::max(f, std::int32_t(0)), last));  // f = H under border padding
    hi = std::max(hi, std::min(f + 1, last));
  }
}

/// Up to kGatherPlanes gradient planes of batch item b (the image's, then the ref map's, from
/// plane c0 on) and their upstream gradients, for scatter_pixel.
template <class T>
struct ScatterPlanes {
  Index np = 0;
  T* dst[kGatherPlanes];
  Index dst_sy[kGatherPlanes], dst_sx[kGatherPlanes];
  const T* up[kGatherPlanes];
  Index up_sy[kGatherPlanes], up_sx[kGatherPlanes];
  Index gsy = 0, gsx = 0;  // the strides of dst[0]
  bool uniform = true;     // all dst planes have strides (gsy, gsx): one offset serves them all
};

template <class T>
ScatterPlanes<T> scatter_planes(const InverseWarpGradOutputs<T>& grad_out, const InverseWarpGradInputs<T>& grad_in,
                                bool want_image, bool want_ref, Index b, Index c0, Index C, Index Cr) {
  ScatterPlanes<T> sp;
  const Index planes_total = (want_image ? C : 0) + (want_ref ? Cr : 0);
  sp.np = std::min(kGatherPlanes, planes_total - c0);
  for (Index i = 0; i < sp.np; ++i) {
    const Index c = c0 + i, cr = want_image ? c - C : c;  // cr >= 0: a ref-map plane
    const TensorView<T, 4>& g = cr >= 0 ? grad_in.ref_map : grad_in.image;
    const TensorView<const T, 4>& u = cr >= 0 ? grad_out.sampled_ref : grad_out.warped;
    const Index ch = cr >= 0 ? cr : c;
    sp.dst[i] = &g(b, ch, 0, 0);
    sp.dst_sy[i] = g.stride(2);
    sp.dst_sx[i] = g.stride(3);
    sp.up[i] = &u(b, ch, 0, 0);
    sp.up_sy[i] = u.stride(2);
    sp.up_sx[i] = u.stride(3);
    sp.uniform = sp.uniform && sp.dst_sy[i] == sp.dst_sy[0] && sp.dst_sx[i] == sp.dst_sx[0];
  }
  sp.gsy = sp.dst_sy[0];
  sp.gsx = sp.dst_sx[0];
  return sp;
}

/// The terms of target pixel (x, ty) with p_s = (u, v) that land in source rows [r0, r1): the
/// adjoint of the sampling (BilinearStencil::scatter, taps in order; skipped where the upstream
/// gradient is 0). up_row[i]: row ty of sp.up[i].
template <class T>
INSTA_DM_ALWAYS_INLINE void scatter_pixel(const ScatterPlanes<T>& sp, const T* const* up_row, Index x, T u, T v,
                                          Index r0, Index r1, Index H, Index W, Padding padding) {
  if (sp.uniform && u >= T(0) && u < T(W - 1) && v >= T(0) && v < T(H - 1)) {  // interior (interior_stencils)
    const std::int32_t xi = static_cast<std::int32_t>(u), yi = static_cast<std::int32_t>(v);
    if (yi + 1 < r0 || yi >= r1) return;
    const T wx = u - T(xi), wy = v - T(yi);
    const T w0 = (T(1) - wx) * (T(1) - wy), w1 = wx * (T(1) - wy), w2 = (T(1) - wx) * wy, w3 = wx * wy;
    const Index gsy = sp.gsy, gsx = sp.gsx, o = Index(yi) * gsy + Index(xi) * gsx;
    const bool top = yi >= r0, bottom = yi + 1 < r1;
    for (Index i = 0; i < sp.np; ++i) {
      const T g = up_row[i][x * sp.up_sx[i]];
      if (g == T(0)) continue;
      T* p = sp.dst[i] + o;
      if (top) {
        p[0] += w0 * g;
        p[gsx] += w1 * g;
      }
      if (bottom) {
        p[gsy] += w2 * g;
        p[gsy + gsx] += w3 * g;
      }
    }
    return;
  }
  // The general stencil; its rows come from the same function with strides (1, 0). Taps of weight
  // 0 (outside under zeros padding, or on an edge) add nothing and are skipped.
  const auto rows = bilinear_stencil(u, v, H, W, Index(1), Index(0), padding);
  for (Index i = 0; i < sp.np; ++i) {
    const T g = up_row[i][x * sp.up_sx[i]];
    if (g == T(0)) continue;
    const auto s = bilinear_stencil(u, v, H, W, sp.dst_sy[i], sp.dst_sx[i], padding);
    for (int t = 0; t < 4; ++t)
      if (s.weight[t] != T(0) && rows.offset[t] >= r0 && rows.offset[t] < r1) sp.dst[i][s.offset[t]] += s.weight[t] * g;
  }
}

/// The image and ref-map gradient terms of batch item b that land in source rows [r0, r1), target
/// pixels in order (scatter_pixel), from the kept p_s and per target row the span of source rows.
template <class T>
void scatter_band(const InverseWarpGradOutputs<T>& grad_out, const InverseWarpGradInputs<T>& grad_in, bool want_image,
                  bool want_ref, const std::vector<T>& coords, const std::vector<std::int32_t>& source_rows, Index b,
                  Index r0, Index r1, Index C, Index Cr, Index H, Index W, Padding padding) {
  const Index planes_total = (want_image ? C : 0) + (want_ref ? Cr : 0);
  for (Index c0 = 0; c0 < planes_total; c0 += kGatherPlanes) {
    const auto sp = scatter_planes(grad_out, grad_in, want_image, want_ref, b, c0, C, Cr);
    for (Index ty = 0; ty < H; ++ty) {
      const std::int32_t lo = source_rows[static_cast<std::size_t>(2 * (b * H + ty))];
      const std::int32_t hi = source_rows[static_cast<std::size_t>(2 * (b * H + ty) + 1)];
      if (hi < r0 || lo >= r1) continue;  // also the empty span (lo > hi)
      const T* uv = &coords[static_cast<std::size_t>(2 * ((b * H + ty) * W))];
      const T* up_row[kGatherPlanes];
      for (Index i = 0; i < sp.np; ++i) up_row[i] = sp.up[i] + ty * sp.up_sy[i];
      for (Index x = 0; x < W; ++x) scatter_pixel(sp, up_row, x, uv[2 * x], uv[2 * x + 1], r0, r1, H, W, padding);
    }
  }
}

/// Zeroes rows [r0, r1) of every given image and ref-map gradient plane of batch item b.
template <class T>
void zero_gradient_rows(const InverseWarpGradInputs<T>& grad_in, Index b, Index r0, Index r1, Index C, Index Cr,
                        Index W) {
  for (Index c = 0; c < (grad_in.image.defined() ? C : 0); ++c)
    for (Index y = r0; y < r1; ++y)
      for (Index x = 0; x < W; ++x) grad_in.image(b, c, y, x) = T(0);
  for (Index c = 0; c < (grad_in.ref_map.defined() ? Cr : 0); ++c)
    for (Index y = r0; y < r1; ++y)
      for (Index x = 0; x < W; ++x) grad_in.ref_map(b, c, y, x) = T(0);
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
  const Index sy = in.image.stride(2), sx = in.image.stride(3);
  const Index rsy = Cr > 0 ? in.ref_map.stride(2) : 0, rsx = Cr > 0 ? in.ref_map.stride(3) : 0;
  const bool ref_same = rsy == sy && rsx == sx;  // then the image's stencils serve the ref map

  // Per row, in chunks: the coordinates (detail::reproject_row) and the interior stencils
  // (detail::interior_stencils), both vectorisable, then the gathers of every channel.
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b) {
    for (Index y = 0; y < H; ++y) {
      const auto& f = frames[static_cast<std::size_t>(b)];
      detail::WarpChunk<T> k;
      for (Index x0 = 0; x0 < W; x0 += detail::kWarpChunk) {
        const Index n = std::min(detail::kWarpChunk, W - x0);
        detail::reproject_row(f.proj, x0, n, T(y), &in.depth(b, 0, y, x0), in.depth.stride(3), min_depth, k.u, k.v,
                              k.z);
        detail::interior_stencils(k, n, H, W);
        // the image planes, then the ref-map planes, kGatherPlanes at a time
        const Index planes_total = C + (ref_same ? Cr : 0);
        for (Index c0 = 0; c0 < planes_total; c0 += detail::kGatherPlanes) {
          const Index np = std::min(detail::kGatherPlanes, planes_total - c0);
          const T* src[detail::kGatherPlanes];
          T* dst[detail::kGatherPlanes];
          Index dst_stride[detail::kGatherPlanes];
          for (Index i = 0; i < np; ++i) {
            const Index c = c0 + i;
            const bool ref = c >= C;
            src[i] = ref ? &in.ref_map(b, c - C, 0, 0) : &in.image(b, c, 0, 0);
            dst[i] = ref ? &out.sampled_ref(b, c - C, y, x0) : &out.warped(b, c, y, x0);
            dst_stride[i] = ref ? out.sampled_ref.stride(3) : out.warped.stride(3);
          }
          detail::interior_gather(k, n, src, np, sy, sx, dst, dst_stride);
        }
        if (Cr > 0 && !ref_same) {
          for (Index j = 0; j < n; ++j)
            if (k.x0[j] >= 0) {
              const auto sr = bilinear_stencil(k.u[j], k.v[j], H, W, rsy, rsx, opt.padding);
              for (Index c = 0; c < Cr; ++c) out.sampled_ref(b, c, y, x0 + j) = sr.sample(&in.ref_map(b, c, 0, 0));
            }
        }
        for (Index j = 0; j < n; ++j) {
          if (k.x0[j] >= 0) continue;  // an edge, outside, or not finite: the general stencil
          const Index x = x0 + j;
          const auto s = bilinear_stencil(k.u[j], k.v[j], H, W, sy, sx, opt.padding);
          for (Index c = 0; c < C; ++c) out.warped(b, c, y, x) = s.sample(&in.image(b, c, 0, 0));
          if (Cr > 0) {
            const auto sr = bilinear_stencil(k.u[j], k.v[j], H, W, rsy, rsx, opt.padding);
            for (Index c = 0; c < Cr; ++c) out.sampled_ref(b, c, y, x) = sr.sample(&in.ref_map(b, c, 0, 0));
          }
        }
        if (out.valid.defined()) {
          T* dst = &out.valid(b, 0, y, x0);
          const Index ds = out.valid.stride(3);
          for (Index j = 0; j < n; ++j) {
            const T u = k.u[j], v = k.v[j];
            dst[j * ds] = (u >= T(0) && u <= umax && v >= T(0) && v <= vmax) ? T(1) : T(0);
          }
        }
        if (out.computed_depth.defined()) {
          T* dst = &out.computed_depth(b, 0, y, x0);
          const Index ds = out.computed_depth.stride(3);
          for (Index j = 0; j < n; ++j) dst[j * ds] = k.z[j];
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

  // 1. One pass over the target pixels (each reprojected once): the depth and pose gradients
  // through the coordinates and D^sc, and the image and ref-map gradients, a scatter. Where the
  // batch items divide among the threads (always on one thread), a thread takes whole items and
  // scatters each row as it goes; otherwise p_s is kept, with per target row the source rows its
  // stencils touch, for step 2. Either way every source value receives its terms in the order of a
  // serial scatter (target pixels in order), whatever the thread count.
  const bool want_image = grad_in.image.defined() && grad_out.warped.defined();
  const bool want_ref = grad_in.ref_map.defined() && grad_out.sampled_ref.defined();
  const bool want_scatter = want_image || want_ref;
  const bool want_pose = grad_in.pose.defined();
  const bool want_chain = grad_in.depth.defined() || want_pose;
  const bool chain_image = grad_out.warped.defined(), chain_ref = Cr > 0 && grad_out.sampled_ref.defined();
  const bool zero_grads = grad_in.image.defined() || grad_in.ref_map.defined();
  const Index threads = Index(max_threads());
  const bool fused = threads == 1 || B % threads == 0;
  const bool keep_coords = want_scatter && !fused;
  auto& coords = detail::workspace_coords(ws, T());
  // sized whenever a scatter is asked for, whichever path runs, so that no later call allocates
  if (want_scatter && coords.size() < static_cast<std::size_t>(2 * B * H * W))
    coords.resize(static_cast<std::size_t>(2 * B * H * W));
  if (want_scatter && ws.source_rows.size() < static_cast<std::size_t>(2 * B * H))
    ws.source_rows.resize(static_cast<std::size_t>(2 * B * H));
  if (want_pose) ws.row_sums.assign(static_cast<std::size_t>(B * H * 12), 0.0);
  const Index sy = in.image.stride(2), sx = in.image.stride(3);
  const Index rsy = Cr > 0 ? in.ref_map.stride(2) : 0, rsx = Cr > 0 ? in.ref_map.stride(3) : 0;
  const bool ref_same = rsy == sy && rsx == sx;  // then the image's stencils serve the ref map
  const Index scatter_planes_total = (want_image ? C : 0) + (want_ref ? Cr : 0);

  // One target row: the chain to depth and pose, then (fused) its scatter or (else) its p_s.
  const auto row = [&](Index b, Index y) {
    const auto& f = frames[static_cast<std::size_t>(b)];
    double acc[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
    T* uv = keep_coords ? &coords[static_cast<std::size_t>(2 * ((b * H + y) * W))] : nullptr;
    std::int32_t rows_lo = std::int32_t(H), rows_hi = -1;
    detail::WarpChunk<T> k;
    T clamped[detail::kWarpChunk], gu[detail::kWarpChunk], gv[detail::kWarpChunk];
    for (Index x0 = 0; x0 < W; x0 += detail::kWarpChunk) {
      const Index n = std::min(detail::kWarpChunk, W - x0);
      const T* depth = &in.depth(b, 0, y, x0);
      const Index ds = in.depth.stride(3);
      detail::reproject_row(f.proj, x0, n, T(y), depth, ds, min_depth, k.u, k.v, k.z, clamped);
      if (uv) {
        for (Index j = 0; j < n; ++j) {
          uv[2 * (x0 + j)] = k.u[j];
          uv[2 * (x0 + j) + 1] = k.v[j];
        }
        detail::touched_source_rows(k.u, k.v, n, H, W, opt.padding, rows_lo, rows_hi);
      }
      if (want_chain) {
        detail::interior_stencils(k, n, H, W);
        // d(sum_c g_c sample_c)/d(u, v) of the sampled maps (image, then ref_map), channel by
        // channel: the interior pixels kGatherPlanes planes at a time, then the others by the
        // general stencil.
        for (Index j = 0; j < n; ++j) gu[j] = gv[j] = T(0);
        const Index planes_total = (chain_image ? C : 0) + (chain_ref && ref_same ? Cr : 0);
        for (Index c0 = 0; c0 < planes_total; c0 += detail::kGatherPlanes) {
          const Index np = std::min(detail::kGatherPlanes, planes_total - c0);
          const T* src[detail::kGatherPlanes];
          const T* up[detail::kGatherPlanes];
          Index up_stride[detail::kGatherPlanes];
          for (Index i = 0; i < np; ++i) {
            const Index c = c0 + i, cr = chain_image ? c - C : c;  // cr >= 0: a ref-map plane
            src[i] = cr >= 0 ? &in.ref_map(b, cr, 0, 0) : &in.image(b, c, 0, 0);
            up[i] = cr >= 0 ? &grad_out.sampled_ref(b, cr, y, x0) : &grad_out.warped(b, c, y, x0);
            up_stride[i] = cr >= 0 ? grad_out.sampled_ref.stride(3) : grad_out.warped.stride(3);
          }
          detail::interior_sample_gradient(k, n, src, up, up_stride, np, sy, sx, gu, gv);
        }
        for (Index j = 0; j < n; ++j) {
          if (k.x0[j] >= 0 && (ref_same || !chain_ref)) continue;
          const Index x = x0 + j;
          T su = T(0), sv = T(0);
          const auto add = [&](const auto& map, const auto& grad, Index channels) {
            const auto s = bilinear_stencil(k.u[j], k.v[j], H, W, map.stride(2), map.stride(3), opt.padding);
            for (Index c = 0; c < channels; ++c) {
              const T g = grad(b, c, y, x);
              if (g == T(0)) continue;
              const T* plane = &map(b, c, 0, 0);
              su += g * s.sample_dx(plane);
              sv += g * s.sample_dy(plane);
            }
          };
          if (chain_image) add(in.image, grad_out.warped, C);
          if (chain_ref) add(in.ref_map, grad_out.sampled_ref, Cr);
          gu[j] = su;
          gv[j] = sv;
        }
        // Through the coordinates and D^sc to dL/dP, then to dL/dd and the pose sums
        // (detail::reprojection_backward, the same operations).
        for (Index j = 0; j < n; ++j) {
          const Index x = x0 + j;
          detail::Reprojection<T> r;
          r.q = detail::reprojection_direction(f.proj, T(x), T(y));
          r.u = k.u[j];
          r.v = k.v[j];
          r.z = k.z[j];
          r.clamped = clamped[j] != T(0);
          const T gz = grad_out.computed_depth.defined() ? grad_out.computed_depth(b, 0, y, x) : T(0);
          const T g_d = detail::reprojection_backward(r, gu[j], gv[j], gz, depth[j * ds], x, y, want_pose ? acc : nullptr);
          if (grad_in.depth.defined()) grad_in.depth(b, 0, y, x) = g_d;
        }
      }
      if (want_scatter && fused) {
        for (Index c0 = 0; c0 < scatter_planes_total; c0 += detail::kGatherPlanes) {
          const auto sp = detail::scatter_planes(grad_out, grad_in, want_image, want_ref, b, c0, C, Cr);
          const T* up_row[detail::kGatherPlanes];
          for (Index i = 0; i < sp.np; ++i) up_row[i] = sp.up[i] + y * sp.up_sy[i] + x0 * sp.up_sx[i];
          for (Index j = 0; j < n; ++j) detail::scatter_pixel(sp, up_row, j, k.u[j], k.v[j], 0, H, H, W, opt.padding);
        }
      }
    }
    if (want_pose) {
      double* dst = &ws.row_sums[static_cast<std::size_t>((b * H + y) * 12)];
      for (int i = 0; i < 12; ++i) dst[i] = acc[i];
    }
    if (uv) {
      ws.source_rows[static_cast<std::size_t>(2 * (b * H + y))] = rows_lo;
      ws.source_rows[static_cast<std::size_t>(2 * (b * H + y) + 1)] = rows_hi;
    }
  };

  if (fused) {
    INSTA_DM_OMP(parallel for schedule(static))
    for (Index b = 0; b < B; ++b) {
      if (zero_grads) detail::zero_gradient_rows(grad_in, b, 0, H, C, Cr, W);
      if (want_scatter || want_chain)
        for (Index y = 0; y < H; ++y) row(b, y);
    }
  } else {
    if (want_scatter || want_chain) {
      INSTA_DM_OMP(parallel for collapse(2) schedule(static))
      for (Index b = 0; b < B; ++b)
        for (Index y = 0; y < H; ++y) row(b, y);
    }
    // 2. The scatter from the kept p_s. Each task owns a band of source rows of one batch item and
    // visits the target pixels whose taps land in it, in pixel order (detail::scatter_band).
    if (zero_grads) {
      const Index per_item = std::min(H, std::max<Index>(1, (2 * threads + B - 1) / B));
      const Index band = (H + per_item - 1) / per_item;
      const Index tasks = B * per_item;
      INSTA_DM_OMP(parallel for schedule(dynamic, 1))
      for (Index task = 0; task < tasks; ++task) {
        const Index b = task / per_item, r0 = (task % per_item) * band, r1 = std::min(H, r0 + band);
        if (r0 >= r1) continue;
        detail::zero_gradient_rows(grad_in, b, r0, r1, C, Cr, W);
        if (want_scatter)
          detail::scatter_band(grad_out, grad_in, want_image, want_ref, coords, ws.source_rows, b, r0, r1, C, Cr, H, W,
                               opt.padding);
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

INSTA_DM_SIMD_WARNINGS_ON
