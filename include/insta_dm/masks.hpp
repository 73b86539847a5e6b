// insta_dm/masks.hpp: instance masks around the warps: the background mask (paper eq. 5), the
// masked inputs of the pose networks (eq. 6, 9), and rounding after warping (eq. 13).
// A mask pixel counts as set when its value is >= 0.5 (masks are 0/1 data, stored as float).
#pragma once

#include <cmath>

#include "detail/check.hpp"
#include "options.hpp"
#include "parallel.hpp"
#include "tensor.hpp"

namespace insta_dm {

/// M^0_{1,2} = (1 - U_k M^k_1) (1 - U_k M^k_2), eq. 5: 1 where no instance of either frame is.
/// masks_1 (B, N1, H, W), masks_2 (B, N2, H, W) -> background (B, 1, H, W).
template <class T>
void background_mask(const TensorView<const T, 4>& masks_1, const TensorView<const T, 4>& masks_2,
                     const TensorView<T, 4>& background) {
  constexpr const char* fn = "background_mask";
  detail::check_shape(fn, "masks_1", masks_1, {detail::kAny, detail::kAny, detail::kAny, detail::kAny});
  const Index B = masks_1.size(0), H = masks_1.size(2), W = masks_1.size(3);
  detail::check_shape(fn, "masks_2", masks_2, {B, detail::kAny, H, W});
  detail::check_shape(fn, "background", background, {B, 1, H, W});
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        bool any = false;
        for (Index k = 0; k < masks_1.size(1) && !any; ++k) any = masks_1(b, k, y, x) >= T(0.5);
        for (Index k = 0; k < masks_2.size(1) && !any; ++k) any = masks_2(b, k, y, x) >= T(0.5);
        background(b, 0, y, x) = any ? T(0) : T(1);
      }
}

/// out(b, c) = mask(b, 0) * image(b, c): the masked frames fed to Ego-PoseNet (eq. 6, with the
/// background mask). image (B, C, H, W), mask (B, 1, H, W) -> out (B, C, H, W); out may be image.
template <class T>
void apply_mask(const TensorView<const T, 4>& image, const TensorView<const T, 4>& mask, const TensorView<T, 4>& out) {
  constexpr const char* fn = "apply_mask";
  detail::check_shape(fn, "image", image, {detail::kAny, detail::kAny, detail::kAny, detail::kAny});
  const Index B = image.size(0), C = image.size(1), H = image.size(2), W = image.size(3);
  detail::check_shape(fn, "mask", mask, {B, 1, H, W});
  detail::check_shape(fn, "out", out, {B, C, H, W});
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b)
    for (Index y = 0; y < H; ++y)
      for (Index c = 0; c < C; ++c)
        for (Index x = 0; x < W; ++x) out(b, c, y, x) = mask(b, 0, y, x) * image(b, c, y, x);
}

/// I^{fw,k} = M^{fw,k} (.) I^fw (the line after eq. 8): one masked image per instance, the input
/// of Obj-PoseNet (eq. 9). image (B, C, H, W), masks (B, N, H, W) -> out (B, N, C, H, W).
template <class T>
void instance_images(const TensorView<const T, 4>& image, const TensorView<const T, 4>& masks,
                     const TensorView<T, 5>& out) {
  constexpr const char* fn = "instance_images";
  detail::check_shape(fn, "image", image, {detail::kAny, detail::kAny, detail::kAny, detail::kAny});
  const Index B = image.size(0), C = image.size(1), H = image.size(2), W = image.size(3);
  detail::check_shape(fn, "masks", masks, {B, detail::kAny, H, W});
  const Index N = masks.size(1);
  detail::check_shape(fn, "out", out, {B, N, C, H, W});
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b)
    for (Index k = 0; k < N; ++k)
      for (Index c = 0; c < C; ++c)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) out(b, k, c, y, x) = masks(b, k, y, x) * image(b, c, y, x);
}

/// The adjoint of instance_images with respect to the image: grad_image = sum_k M^k (.) grad_out_k.
template <class T>
void instance_images_backward(const TensorView<const T, 4>& masks, const TensorView<const T, 5>& grad_out,
                              const TensorView<T, 4>& grad_image) {
  constexpr const char* fn = "instance_images_backward";
  detail::check_shape(fn, "masks", masks, {detail::kAny, detail::kAny, detail::kAny, detail::kAny});
  const Index B = masks.size(0), N = masks.size(1), H = masks.size(2), W = masks.size(3);
  detail::check_shape(fn, "grad_out", grad_out, {B, N, detail::kAny, H, W});
  const Index C = grad_out.size(2);
  detail::check_shape(fn, "grad_image", grad_image, {B, C, H, W});
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b)
    for (Index c = 0; c < C; ++c)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) {
          T g = T(0);
          for (Index k = 0; k < N; ++k) g += masks(b, k, y, x) * grad_out(b, k, c, y, x);
          grad_image(b, c, y, x) = g;
        }
}

/// One warped mask value back to {0, 1} (eq. 13): ceil ("round up": any coverage counts) or
/// torch's round (half to even: 0.5 -> 0).
template <class T>
T round_mask_value(T v, MaskRounding rounding) {
  using std::ceil;
  using std::nearbyint;
  return rounding == MaskRounding::ceil ? ceil(v) : nearbyint(v);
}

/// A bilinear sample of a binary mask back to {0, 1} (eq. 13, stage B): clamped to [0, 1] before
/// round_mask_value. The sample is in [0, 1] in exact arithmetic but can come out 1 ulp above 1
/// (weights summing to 1 + ulp) or below 0, which ceil would turn into 2 or -0.
template <class T>
T round_sampled_mask(T v, MaskRounding rounding) {
  return round_mask_value(v < T(0) ? T(0) : (v > T(1) ? T(1) : v), rounding);
}

/// Rounds every value of `masks` in place (eq. 13).
template <class T>
void round_masks(const TensorView<T, 4>& masks, MaskRounding rounding) {
  detail::check_shape("round_masks", "masks", masks, {detail::kAny, detail::kAny, detail::kAny, detail::kAny});
  const Index B = masks.size(0), N = masks.size(1), H = masks.size(2), W = masks.size(3);
  INSTA_DM_OMP(parallel for collapse(2) schedule(static))
  for (Index b = 0; b < B; ++b)
    for (Index k = 0; k < N; ++k)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) masks(b, k, y, x) = round_mask_value(masks(b, k, y, x), rounding);
}

}  // namespace insta_dm
