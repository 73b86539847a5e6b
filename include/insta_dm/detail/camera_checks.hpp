// insta_dm/detail/camera_checks.hpp: reading the per-image intrinsics and poses of a batch, and the
// per-image checks every warp and loss runs on them, with the messages of detail/check.hpp.
#pragma once

#include <array>
#include <cmath>
#include <sstream>
#include <string>

#include "../camera.hpp"
#include "../se3.hpp"
#include "../tensor.hpp"
#include "check.hpp"

namespace insta_dm::detail {

/// K[b] of a (B, 3, 3) view.
template <class T>
Matrix3<T> read_matrix3(const TensorView<const T, 3>& K, Index b) {
  Matrix3<T> M;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) M(i, j) = K(b, i, j);
  return M;
}

/// Pose b of a (B, 6) view.
template <class T>
Vector6<T> read_pose(const TensorView<const T, 2>& pose, Index b) {
  Vector6<T> xi;
  for (int k = 0; k < 6; ++k) xi(k) = pose(b, k);
  return xi;
}

/// A (B, ...) parameter whose values of each image must be finite (poses, translations). The
/// message is "argument '<name>' must be finite", followed, when `with_value`, by
/// ", got <name>[b][i]... = <value>" for the first non-finite value in index order.
template <class T, int N>
struct FiniteParameter {
  const char* name;
  TensorView<const T, N> view;
  bool with_value = true;
};

template <class T, int N>
FiniteParameter<T, N> finite_parameter(const char* name, const TensorView<const T, N>& view, bool with_value = true) {
  return {name, view, with_value};
}

/// Throws unless every value of image b of `p` is finite (N = 2 or 3).
template <class T, int N>
void check_finite_image(const char* fn, const FiniteParameter<T, N>& p, Index b) {
  static_assert(N == 2 || N == 3, "check_finite_image: a (B, n) or (B, m, n) parameter");
  using std::isfinite;
  const Index rows = N == 3 ? p.view.size(1) : 1, cols = p.view.size(N - 1);
  for (Index i = 0; i < rows; ++i)
    for (Index j = 0; j < cols; ++j) {
      const T v = p.view.data()[b * p.view.stride(0) + (N == 3 ? i * p.view.stride(1) : 0) +
                                j * p.view.stride(N - 1)];
      if (isfinite(v)) continue;
      std::ostringstream os;
      os << "argument '" << p.name << "' must be finite";
      if (p.with_value) {
        os << ", got " << p.name << '[' << b << ']';
        if (N == 3) os << '[' << i << ']';
        os << '[' << j << "] = " << v;
      }
      fail(fn, os.str());
    }
}

/// The shapes every warp checks first: image (B, C, H, W) non-empty, depth (B, 1, H, W), pose (B, 6),
/// K (B, 3, 3). Returns {B, C, H, W}.
template <class T>
std::array<Index, 4> check_warp_batch(const char* fn, const TensorView<const T, 4>& image,
                                      const TensorView<const T, 4>& depth, const TensorView<const T, 2>& pose,
                                      const TensorView<const T, 3>& K) {
  check_shape(fn, "image", image, {kAny, kAny, kAny, kAny});
  const Index B = image.size(0), C = image.size(1), H = image.size(2), W = image.size(3);
  if (B < 1 || C < 1 || H < 1 || W < 1)
    fail(fn, "argument 'image' must be non-empty (B, C, H, W >= 1), got shape " + shape_string(image.shape()));
  check_shape(fn, "depth", depth, {B, 1, H, W});
  check_shape(fn, "pose", pose, {B, 6});
  check_shape(fn, "K", K, {B, 3, 3});
  return {B, C, H, W};
}

/// The per-image camera checks of a batch, image by image: K[b] of the (B, 3, 3) view K is valid
/// intrinsics (check_intrinsics, named "K[b]"), then image b of each parameter is finite. Shapes
/// are checked before.
template <class T, class... Parameters>
void check_batch_cameras(const char* fn, const TensorView<const T, 3>& K, const Parameters&... parameters) {
  for (Index b = 0; b < K.size(0); ++b) {
    const std::string name = "K[" + std::to_string(b) + "]";
    check_intrinsics(read_matrix3(K, b), fn, name.c_str());
    (check_finite_image(fn, parameters, b), ...);
  }
}

}  // namespace insta_dm::detail
