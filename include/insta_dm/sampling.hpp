// insta_dm/sampling.hpp: bilinear sampling of a planar multi-channel image at real coordinates,
// its adjoint (the gradient with respect to the image, a scatter) and its gradient with respect to
// the coordinates.
//
// Pixel centres are at integer coordinates (torch's grid_sample with align_corners=True). With
// x0 = floor(x), wx = x - x0 (and likewise y), the sample is
//     I(x, y) = (1-wx)(1-wy) I[y0][x0] + wx (1-wy) I[y0][x0+1] + (1-wx) wy I[y0+1][x0] + wx wy I[y0+1][x0+1]
// and is piecewise bilinear: its derivative jumps where x or y is an integer.
// Padding (modes.hpp) decides what lies outside [0, W-1] x [0, H-1]:
//   zeros   corners outside the image read 0 (and receive no gradient);
//   border  the coordinate is clamped into the image first (no coordinate gradient where clamped).
// Non-finite coordinates sample 0 under both paddings and propagate no gradient.
#pragma once

#include <algorithm>
#include <cmath>
#include <string>

#include <Eigen/Core>

#include "detail/check.hpp"
#include "detail/vector_math.hpp"
#include "modes.hpp"
#include "se3.hpp"
#include "tensor.hpp"

namespace insta_dm {

/// The four taps of one bilinear lookup: element offsets of (x0,y0), (x0+1,y0), (x0,y0+1),
/// (x0+1,y0+1) in a plane with the given strides, their weights, and d weight / dx, dy.
/// Taps outside the image (zeros padding) have offset 0 and weight 0.
template <class T>
struct BilinearStencil {
  Index offset[4] = {0, 0, 0, 0};
  T weight[4] = {T(0), T(0), T(0), T(0)};
  T dweight_dx[4] = {T(0), T(0), T(0), T(0)};
  T dweight_dy[4] = {T(0), T(0), T(0), T(0)};

  /// sum_i weight_i * plane[offset_i]
  T sample(const T* plane) const {
    return weight[0] * plane[offset[0]] + weight[1] * plane[offset[1]] + weight[2] * plane[offset[2]] +
           weight[3] * plane[offset[3]];
  }
  /// d sample / dx and d sample / dy
  T sample_dx(const T* plane) const {
    return dweight_dx[0] * plane[offset[0]] + dweight_dx[1] * plane[offset[1]] + dweight_dx[2] * plane[offset[2]] +
           dweight_dx[3] * plane[offset[3]];
  }
  T sample_dy(const T* plane) const {
    return dweight_dy[0] * plane[offset[0]] + dweight_dy[1] * plane[offset[1]] + dweight_dy[2] * plane[offset[2]] +
           dweight_dy[3] * plane[offset[3]];
  }
  /// The adjoint of sample: plane[offset_i] += weight_i * g
  void scatter(T* plane, T g) const {
    for (int i = 0; i < 4; ++i) plane[offset[i]] += weight[i] * g;
  }
};

/// The stencil of a lookup at (x, y) in an H x W plane with strides (stride_y, stride_x). Always
/// inlined: the per-pixel loops then keep it in registers and drop the parts they do not use.
template <class T>
INSTA_DM_ALWAYS_INLINE BilinearStencil<T> bilinear_stencil(T x, T y, Index height, Index width, Index stride_y, Index stride_x,
                                    Padding padding) {
  using std::isfinite;
  BilinearStencil<T> s;
  if (!(isfinite(x) && isfinite(y))) return s;
  T gx = T(1), gy = T(1);  // coordinate-gradient factors (0 where border padding clamps)
  if (padding == Padding::border) {
    const T xmax = T(width - 1), ymax = T(height - 1);
    if (x < T(0) || x > xmax) gx = T(0);
    if (y < T(0) || y > ymax) gy = T(0);
    x = std::min(std::max(x, T(0)), xmax);
    y = std::min(std::max(y, T(0)), ymax);
  } else if (!(x > T(-1) && x < T(width) && y > T(-1) && y < T(height))) {
    return s;  // no tap inside: all zero (also keeps huge coordinates away from integer casts)
  }
  // floor by truncation and a correction: exact, and cheaper than std::floor without SSE4.1
  Index x0 = static_cast<Index>(x), y0 = static_cast<Index>(y);
  x0 -= T(x0) > x;
  y0 -= T(y0) > y;
  const T wx = x - T(x0), wy = y - T(y0);
  if (x0 >= 0 && x0 + 1 < width && y0 >= 0 && y0 + 1 < height) {  // all four taps inside
    const Index o = y0 * stride_y + x0 * stride_x;
    s.offset[0] = o;
    s.offset[1] = o + stride_x;
    s.offset[2] = o + stride_y;
    s.offset[3] = o + stride_y + stride_x;
    s.weight[0] = (T(1) - wx) * (T(1) - wy);
    s.weight[1] = wx * (T(1) - wy);
    s.weight[2] = (T(1) - wx) * wy;
    s.weight[3] = wx * wy;
    s.dweight_dx[0] = -gx * (T(1) - wy);
    s.dweight_dx[1] = gx * (T(1) - wy);
    s.dweight_dx[2] = -gx * wy;
    s.dweight_dx[3] = gx * wy;
    s.dweight_dy[0] = -gy * (T(1) - wx);
    s.dweight_dy[1] = -gy * wx;
    s.dweight_dy[2] = gy * (T(1) - wx);
    s.dweight_dy[3] = gy * wx;
    return s;
  }
  const Index xs[4] = {x0, x0 + 1, x0, x0 + 1};
  const Index ys[4] = {y0, y0, y0 + 1, y0 + 1};
  const T w[4] = {(T(1) - wx) * (T(1) - wy), wx * (T(1) - wy), (T(1) - wx) * wy, wx * wy};
  const T dx[4] = {-(T(1) - wy), T(1) - wy, -wy, wy};
  const T dy[4] = {-(T(1) - wx), -wx, T(1) - wx, wx};
  for (int i = 0; i < 4; ++i) {
    Index xi = xs[i], yi = ys[i];
    if (xi < 0 || xi >= width || yi < 0 || yi >= height) {
      if (padding == Padding::zeros) continue;  // reads 0, gets no gradient
      xi = std::min(xi, width - 1);             // border: only reached with weight 0 (x = W-1)
      yi = std::min(yi, height - 1);
    }
    s.offset[i] = yi * stride_y + xi * stride_x;
    s.weight[i] = w[i];
    s.dweight_dx[i] = gx * dx[i];
    s.dweight_dy[i] = gy * dy[i];
  }
  return s;
}

/// Samples every channel of `image` (C, H, W) at (x, y): out[c] = I_c(x, y).
/// @param[out] J_out_xy d out / d(x, y) (C x 2): column 0 holds d I_c / dx, column 1 d I_c / dy.
template <class T>
void bilinear_sample(const TensorView<const T, 3>& image, T x, T y, Padding padding, T* out,
                     OptionalJacobian<T, Eigen::Dynamic, 2> J_out_xy = std::nullopt) {
  if (J_out_xy && J_out_xy->rows() != image.size(0))
    detail::fail("bilinear_sample", "argument 'J_out_xy' has " + std::to_string(J_out_xy->rows()) +
                                        " rows, expected C = " + std::to_string(image.size(0)));
  const auto s = bilinear_stencil(x, y, image.size(1), image.size(2), image.stride(1), image.stride(2), padding);
  for (Index c = 0; c < image.size(0); ++c) {
    const T* plane = image.data() + c * image.stride(0);
    out[c] = s.sample(plane);
    if (J_out_xy) {
      (*J_out_xy)(c, 0) = s.sample_dx(plane);
      (*J_out_xy)(c, 1) = s.sample_dy(plane);
    }
  }
}

/// Deprecated: the raw-pointer form of bilinear_sample above (d_out_dx, d_out_dy: the columns of
/// J_out_xy, C values each, filled when not null). Kept for existing callers; new code passes
/// J_out_xy.
template <class T>
void bilinear_sample(const TensorView<const T, 3>& image, T x, T y, Padding padding, T* out, T* d_out_dx,
                     T* d_out_dy = nullptr) {
  if (!d_out_dx && !d_out_dy) return bilinear_sample<T>(image, x, y, padding, out);
  Eigen::Matrix<T, Eigen::Dynamic, 2> J(image.size(0), 2);
  bilinear_sample<T>(image, x, y, padding, out, J);
  for (Index c = 0; c < image.size(0); ++c) {
    if (d_out_dx) d_out_dx[c] = J(c, 0);
    if (d_out_dy) d_out_dy[c] = J(c, 1);
  }
}

/// The adjoint of bilinear_sample with respect to the image: grad_image_c += g_c * (weights at x, y).
/// Accumulates; zero grad_image first for a plain gradient.
template <class T>
void bilinear_sample_adjoint(const TensorView<T, 3>& grad_image, T x, T y, Padding padding, const T* grad_out) {
  const auto s = bilinear_stencil(x, y, grad_image.size(1), grad_image.size(2), grad_image.stride(1),
                                  grad_image.stride(2), padding);
  for (Index c = 0; c < grad_image.size(0); ++c) s.scatter(grad_image.data() + c * grad_image.stride(0), grad_out[c]);
}

}  // namespace insta_dm
