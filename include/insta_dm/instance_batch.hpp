// insta_dm/instance_batch.hpp: the instance-wise mini-batch re-arrangement of paper §3.3.
//
// Obj-PoseNet sees one instance at a time, and the number of instances changes from image to
// image. So we fix a maximum number of instances per image (the largest ones are kept), and
// re-arrange the instances of a mini-batch into one batch for the network: instance counts
// {3, 1, 0, 2} give a re-arranged batch of 6. InstanceBatch records where each re-arranged
// instance lives in the (B, N) slot layout that instance_reconstruction uses; gather/scatter move
// data between the two layouts (and are each other's adjoints). Empty slots keep the identity
// motion, whose instance has no pixels and so contributes nothing.
// The per-instance gradient normalisation of §3.3 is InstanceBatch::gradient_scale.
#pragma once

#include <algorithm>
#include <numeric>
#include <vector>

#include "detail/check.hpp"
#include "tensor.hpp"

namespace insta_dm {

struct InstanceBatch {
  Index batch = 0;              ///< B
  Index slots = 0;              ///< N, the maximum number of instances per image
  std::vector<Index> image;     ///< per re-arranged instance: its image b
  std::vector<Index> slot;      ///< per re-arranged instance: its slot k in (B, N)
  std::vector<Index> source;    ///< per re-arranged instance: its channel in the input masks
  std::vector<Index> pixels;    ///< per re-arranged instance: pixels in both frames together
  std::vector<Index> count;     ///< per image: number of instances kept

  Index total() const { return static_cast<Index>(image.size()); }

  /// §3.3: "the gradients for individual instances are normalised by the number of pixels in an
  /// object, as well as the number of instances": 1 / (pixels_i total), times the batch's constant
  /// that makes the factors average 1, so that the step size of Obj-PoseNet does not depend on the
  /// objects' sizes or number: (1 / pixels_i) / mean_j (1 / pixels_j). A pixel count of 0 counts as 1.
  double gradient_scale(Index i) const {
    const auto inv = [&](std::size_t j) { return 1.0 / double(std::max<Index>(pixels[j], 1)); };
    double mean = 0;
    for (std::size_t j = 0; j < pixels.size(); ++j) mean += inv(j);
    mean /= double(std::max<Index>(total(), 1));
    return inv(static_cast<std::size_t>(i)) / mean;
  }
};

/// Keeps, per image, the at most `max_per_image` largest instances present in both frames
/// (a channel k is an instance when masks_1(b, k) and masks_2(b, k) both have a set pixel,
/// value >= 0.5), ordered by size (pixels in both frames) descending, ties by channel. Writes the
/// kept masks into slots 0.. of out_1, out_2 (B, max_per_image, H, W; unused slots zeroed).
template <class T>
InstanceBatch select_instances(const TensorView<const T, 4>& masks_1, const TensorView<const T, 4>& masks_2,
                               Index max_per_image, const TensorView<T, 4>& out_1, const TensorView<T, 4>& out_2) {
  constexpr const char* fn = "select_instances";
  detail::check_shape(fn, "masks_1", masks_1, {detail::kAny, detail::kAny, detail::kAny, detail::kAny});
  const Index B = masks_1.size(0), Nin = masks_1.size(1), H = masks_1.size(2), W = masks_1.size(3);
  detail::check_shape(fn, "masks_2", masks_2, {B, Nin, H, W});
  if (max_per_image < 0) detail::fail(fn, "argument 'max_per_image' must be >= 0, got " + std::to_string(max_per_image));
  detail::check_shape(fn, "out_1", out_1, {B, max_per_image, H, W});
  detail::check_shape(fn, "out_2", out_2, {B, max_per_image, H, W});
  InstanceBatch ib;
  ib.batch = B;
  ib.slots = max_per_image;
  ib.count.assign(static_cast<std::size_t>(B), 0);
  std::vector<Index> n1(static_cast<std::size_t>(Nin)), n2(static_cast<std::size_t>(Nin)), order;
  for (Index b = 0; b < B; ++b) {
    for (Index k = 0; k < Nin; ++k) {
      Index a = 0, c = 0;
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) {
          a += masks_1(b, k, y, x) >= T(0.5);
          c += masks_2(b, k, y, x) >= T(0.5);
        }
      n1[static_cast<std::size_t>(k)] = a;
      n2[static_cast<std::size_t>(k)] = c;
    }
    order.clear();
    for (Index k = 0; k < Nin; ++k)
      if (n1[static_cast<std::size_t>(k)] > 0 && n2[static_cast<std::size_t>(k)] > 0) order.push_back(k);
    std::stable_sort(order.begin(), order.end(), [&](Index p, Index q) {
      return n1[static_cast<std::size_t>(p)] + n2[static_cast<std::size_t>(p)] >
             n1[static_cast<std::size_t>(q)] + n2[static_cast<std::size_t>(q)];
    });
    if (static_cast<Index>(order.size()) > max_per_image) order.resize(static_cast<std::size_t>(max_per_image));
    for (Index s = 0; s < max_per_image; ++s) {
      const bool used = s < static_cast<Index>(order.size());
      const Index k = used ? order[static_cast<std::size_t>(s)] : 0;
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) {
          out_1(b, s, y, x) = used && masks_1(b, k, y, x) >= T(0.5) ? T(1) : T(0);
          out_2(b, s, y, x) = used && masks_2(b, k, y, x) >= T(0.5) ? T(1) : T(0);
        }
      if (!used) continue;
      ib.image.push_back(b);
      ib.slot.push_back(s);
      ib.source.push_back(k);
      ib.pixels.push_back(n1[static_cast<std::size_t>(k)] + n2[static_cast<std::size_t>(k)]);
      ++ib.count[static_cast<std::size_t>(b)];
    }
  }
  return ib;
}

namespace detail {
inline void check_instance_batch(const char* fn, const InstanceBatch& ib) {
  if (ib.slot.size() != ib.image.size()) fail(fn, "argument 'batch' is inconsistent (image and slot lists differ)");
}
}  // namespace detail

/// Re-arranged instance data from the slot layout: dst(i) = src(image_i, slot_i).
/// src (B, N, ...) with rank R >= 2 as (B, N, M) and dst (total, M) where M is the product of the
/// remaining extents; e.g. instance images (B, N, C, H, W) -> (total, C, H, W) viewed flat.
template <class T>
void gather_instances(const InstanceBatch& ib, const TensorView<const T, 3>& src, const TensorView<T, 2>& dst) {
  constexpr const char* fn = "gather_instances";
  detail::check_instance_batch(fn, ib);
  detail::check_shape(fn, "src", src, {ib.batch, ib.slots, detail::kAny});
  detail::check_shape(fn, "dst", dst, {ib.total(), src.size(2)});
  for (Index i = 0; i < ib.total(); ++i) {
    const Index b = ib.image[static_cast<std::size_t>(i)], s = ib.slot[static_cast<std::size_t>(i)];
    for (Index m = 0; m < src.size(2); ++m) dst(i, m) = src(b, s, m);
  }
}

/// The adjoint of gather_instances, and the way back for per-instance network outputs: dst is
/// zeroed, then dst(image_i, slot_i) = src(i). E.g. object poses (total, 6) -> (B, N, 6) with
/// empty slots 0 (the identity motion).
template <class T>
void scatter_instances(const InstanceBatch& ib, const TensorView<const T, 2>& src, const TensorView<T, 3>& dst) {
  constexpr const char* fn = "scatter_instances";
  detail::check_instance_batch(fn, ib);
  detail::check_shape(fn, "src", src, {ib.total(), detail::kAny});
  detail::check_shape(fn, "dst", dst, {ib.batch, ib.slots, src.size(1)});
  for (Index b = 0; b < ib.batch; ++b)
    for (Index s = 0; s < ib.slots; ++s)
      for (Index m = 0; m < dst.size(2); ++m) dst(b, s, m) = T(0);
  for (Index i = 0; i < ib.total(); ++i)
    for (Index m = 0; m < src.size(1); ++m)
      dst(ib.image[static_cast<std::size_t>(i)], ib.slot[static_cast<std::size_t>(i)], m) = src(i, m);
}

}  // namespace insta_dm
