// insta_dm/resize.hpp: resizing planar images (C, H, W) to another size, with centre-aligned pixels.
//
// Geometry (docs/conventions.md, "Camera frame and pixel grid"): pixel i covers [i - 1/2, i + 1/2],
// so an image of width W spans [-1/2, W - 1/2]. Resizing to W' maps input u to
//     u' + 1/2 = (W'/W) (u + 1/2),
// the centre-aligned mapping of scale_intrinsics(K, W'/W, H'/H) with IntrinsicsConvention::exact
// (camera.hpp): the intrinsics of a resized image are that function's, never re-derived.
//
// Filters (separable, one axis after the other, in double):
//   area      output pixel i is the mean of the input over its footprint [i, i + 1] W/W' (in
//             edge coordinates u + 1/2), each input pixel weighted by its overlap: exact box
//             antialiasing for any factor (OpenCV's INTER_AREA for shrinking). A factor of 1
//             is the identity; at integer factors a linear ramp comes out as the ramp sampled at
//             the mapped pixel centres; at other factors a footprint cuts pixels unevenly and the
//             ramp is off by a bounded amount (0.0037 px for 1242 -> 416, tests/test_kitti_raw.cpp).
//             The default.
//   bilinear  the input interpolated at the mapped centre u = (u' + 1/2) W/W' - 1/2, clamped to
//             [0, W - 1] (torch's interpolate(..., align_corners=False) without antialiasing): a ramp
//             comes out exactly as the ramp at the mapped centres, but shrinking aliases.
//   nearest   the input pixel that contains the mapped centre, floor((u' + 1/2) W/W'), capped at
//             W - 1 (torch's interpolate(..., mode='nearest')): for masks, ids and sparse depth,
//             whose values must not be mixed.
#pragma once

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "detail/check.hpp"
#include "tensor.hpp"

namespace insta_dm {

enum class ResizeFilter { area, bilinear, nearest };

inline const char* to_string(ResizeFilter f) {
  return f == ResizeFilter::area ? "area" : f == ResizeFilter::bilinear ? "bilinear" : "nearest";
}

namespace detail {

/// The weights of one output sample along one axis: input indices first..first + w.size() - 1.
struct ResizeTap {
  Index first = 0;
  std::vector<double> w;
};

inline std::vector<ResizeTap> resize_taps(Index in, Index out, ResizeFilter filter) {
  std::vector<ResizeTap> taps(static_cast<std::size_t>(out));
  const double scale = static_cast<double>(in) / static_cast<double>(out);  // input pixels per output pixel
  for (Index i = 0; i < out; ++i) {
    ResizeTap& t = taps[static_cast<std::size_t>(i)];
    if (filter == ResizeFilter::area) {
      const double a = static_cast<double>(i) * scale, b = static_cast<double>(i + 1) * scale;  // edge coordinates
      const Index j0 = std::max<Index>(0, static_cast<Index>(std::floor(a)));
      const Index j1 = std::min<Index>(in - 1, static_cast<Index>(std::ceil(b)) - 1);
      t.first = j0;
      double sum = 0;
      for (Index j = j0; j <= j1; ++j) {
        const double overlap = std::min(b, static_cast<double>(j + 1)) - std::max(a, static_cast<double>(j));
        t.w.push_back(std::max(overlap, 0.0));
        sum += t.w.back();
      }
      for (double& x : t.w) x /= sum;
    } else if (filter == ResizeFilter::nearest) {
      const double u = (static_cast<double>(i) + 0.5) * static_cast<double>(in) / static_cast<double>(out);
      t.first = std::min<Index>(static_cast<Index>(u), in - 1);
      t.w.push_back(1.0);
    } else {
      const double u = std::clamp((static_cast<double>(i) + 0.5) * scale - 0.5, 0.0, static_cast<double>(in - 1));
      const Index j0 = std::min<Index>(static_cast<Index>(std::floor(u)), in - 1);
      const double f = u - static_cast<double>(j0);
      t.first = j0;
      t.w.push_back(1.0 - f);
      if (j0 + 1 < in && f > 0) t.w.push_back(f);
    }
  }
  return taps;
}

}  // namespace detail

/// Resizes a planar image (C, H, W) to (C, height, width) with `filter` (see the file comment).
template <class T>
Tensor<T, 3> resize_image(const TensorView<const T, 3>& image, Index height, Index width,
                          ResizeFilter filter = ResizeFilter::area) {
  const char* fn = "resize_image";
  detail::check_shape(fn, "image", image, {detail::kAny, detail::kAny, detail::kAny});
  const Index C = image.size(0), H = image.size(1), W = image.size(2);
  if (H < 1 || W < 1) detail::fail(fn, "argument 'image' must be non-empty, got shape " + shape_string(image.shape()));
  if (height < 1 || width < 1)
    detail::fail(fn, "arguments 'height' and 'width' must be >= 1, got " + std::to_string(height) + " x " + std::to_string(width));
  const std::vector<detail::ResizeTap> tx = detail::resize_taps(W, width, filter), ty = detail::resize_taps(H, height, filter);
  Tensor<T, 3> out({C, height, width});
  std::vector<double> rows(static_cast<std::size_t>(H * width));  // horizontally resized plane
  for (Index c = 0; c < C; ++c) {
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < width; ++x) {
        const detail::ResizeTap& t = tx[static_cast<std::size_t>(x)];
        double s = 0;
        for (std::size_t k = 0; k < t.w.size(); ++k) s += t.w[k] * static_cast<double>(image(c, y, t.first + static_cast<Index>(k)));
        rows[static_cast<std::size_t>(y * width + x)] = s;
      }
    for (Index y = 0; y < height; ++y) {
      const detail::ResizeTap& t = ty[static_cast<std::size_t>(y)];
      for (Index x = 0; x < width; ++x) {
        double s = 0;
        for (std::size_t k = 0; k < t.w.size(); ++k) s += t.w[k] * rows[static_cast<std::size_t>((t.first + static_cast<Index>(k)) * width + x)];
        out(c, y, x) = static_cast<T>(s);
      }
    }
  }
  return out;
}

template <class T>
Tensor<T, 3> resize_image(const Tensor<T, 3>& image, Index height, Index width, ResizeFilter filter = ResizeFilter::area) {
  return resize_image<T>(image.cview(), height, width, filter);
}

/// The rows [top, top + height) and columns [left, left + width) of a planar image (C, H, W); the
/// intrinsics of the crop are crop_intrinsics(K, left, top) (camera.hpp).
template <class T>
Tensor<T, 3> crop_image(const TensorView<const T, 3>& image, Index top, Index left, Index height, Index width) {
  const char* fn = "crop_image";
  detail::check_shape(fn, "image", image, {detail::kAny, detail::kAny, detail::kAny});
  const Index C = image.size(0), H = image.size(1), W = image.size(2);
  if (top < 0 || left < 0 || height < 1 || width < 1 || top + height > H || left + width > W)
    detail::fail(fn, "the crop rows [" + std::to_string(top) + ", " + std::to_string(top + height) + ") x columns [" +
                         std::to_string(left) + ", " + std::to_string(left + width) + ") must be non-empty and inside the image " +
                         shape_string(image.shape()));
  Tensor<T, 3> out({C, height, width});
  for (Index c = 0; c < C; ++c)
    for (Index y = 0; y < height; ++y)
      for (Index x = 0; x < width; ++x) out(c, y, x) = image(c, top + y, left + x);
  return out;
}

template <class T>
Tensor<T, 3> crop_image(const Tensor<T, 3>& image, Index top, Index left, Index height, Index width) {
  return crop_image<T>(image.cview(), top, left, height, width);
}

}  // namespace insta_dm
