// insta_dm/losses/geometric.hpp: L_g, the geometric consistency loss of paper eq. 20, over the
// depth-inconsistency map D^diff of eqs. 15-17 (depth_inconsistency.hpp, instance_synthesis.hpp).
// Normalisations and gradient conventions: losses/common.hpp.
#pragma once

#include <type_traits>

#include "../detail/check.hpp"
#include "../parallel.hpp"
#include "../tensor.hpp"
#include "common.hpp"

namespace insta_dm {

/// L_g of eq. 20 over the batch: sum_x M(x) D^diff(x) / sum_x M(x), both (B, 1, H, W); 0 when
/// sum(M) <= 0. Pixels with M = 0 are skipped.
template <class T>
double geometric_consistency_loss(const TensorView<const T, 4>& ddiff, const TensorView<const T, 4>& mask,
                                  LossWorkspace<T>& ws) {
  static_assert(std::is_floating_point<T>::value, "geometric_consistency_loss: T must be float or double");
  constexpr const char* fn = "geometric_consistency_loss";
  const auto dims = detail::check_nonempty_image(fn, "ddiff", ddiff);
  const Index B = dims[0], H = dims[2], W = dims[3];
  detail::check_shape(fn, "ddiff", ddiff, {B, 1, H, W});
  detail::check_shape(fn, "mask", mask, {B, 1, H, W});
  return detail::masked_mean(B, H, ws.row_sums, [&](Index b, Index y, detail::MaskedRowSums& sums) {
    for (Index x = 0; x < W; ++x) sums.add(mask(b, 0, y, x), ddiff(b, 0, y, x), mask(b, 0, y, x));
  });
}

/// The backward of geometric_consistency_loss: dL_g/dD^diff = M / sum(M) (0 when sum(M) <= 0).
template <class T>
void geometric_consistency_loss_backward(const TensorView<const T, 4>& ddiff, const TensorView<const T, 4>& mask,
                                         T grad_loss, const TensorView<T, 4>& grad_ddiff, LossWorkspace<T>& ws) {
  static_assert(std::is_floating_point<T>::value, "geometric_consistency_loss_backward: T must be float or double");
  constexpr const char* fn = "geometric_consistency_loss_backward";
  const auto dims = detail::check_nonempty_image(fn, "ddiff", ddiff);
  const Index B = dims[0], H = dims[2], W = dims[3];
  detail::check_shape(fn, "ddiff", ddiff, {B, 1, H, W});
  detail::check_shape(fn, "mask", mask, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_ddiff", grad_ddiff, {B, 1, H, W});
  if (!grad_ddiff.defined()) return;
  const double total = detail::mask_sum(mask, ws.row_sums);
  const T scale = static_cast<T>(detail::masked_ratio(double(grad_loss), total));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    for (Index x = 0; x < W; ++x) {
      const T m = mask(b, 0, y, x);
      grad_ddiff(b, 0, y, x) = m != T(0) ? scale * m : T(0);
    }
  }
}

}  // namespace insta_dm
