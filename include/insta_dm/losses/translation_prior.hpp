// insta_dm/losses/translation_prior.hpp: L_t, the object translation prior of paper eq. 22.
// Normalisations and gradient conventions: losses/common.hpp.
#pragma once

#include <array>
#include <cmath>
#include <string>
#include <type_traits>
#include <vector>

#include <Eigen/Core>

#include "../camera.hpp"
#include "../detail/camera_checks.hpp"
#include "../detail/check.hpp"
#include "../options.hpp"
#include "../parallel.hpp"
#include "../tensor.hpp"
#include "common.hpp"

namespace insta_dm {

template <class T>
struct TranslationPriorInputs {
  TensorView<const T, 3> translation;   ///< t^k of the object motions P^k_{t->s}, (B, N, 3)
  TensorView<const T, 4> target_depth;  ///< D_t, (B, 1, H, W)
  TensorView<const T, 4> target_masks;  ///< M_t^k, (B, N, H, W)
  TensorView<const T, 4> warped_depth;  ///< the forward-warped depth, (B, 1, H, W)
  TensorView<const T, 4> warped_masks;  ///< its forward-warped instance masks, (B, N, H, W)
  TensorView<const T, 3> K;             ///< intrinsics of both depth maps, (B, 3, 3)
};

/// Optional outputs.
template <class T>
struct TranslationPriorOutputs {
  TensorView<T, 3> prior;  ///< t_p^k, (B, N, 3); 0 for invalid instances
  TensorView<T, 2> valid;  ///< (B, N): 1 where both masks have weight (the instance counts), else 0
};

/// Gradients to fill (overwritten). The depth gradients are 0 when
/// Options::translation_prior_constant (t_p is a constant prior).
template <class T>
struct TranslationPriorGradInputs {
  TensorView<T, 3> translation;   ///< (B, N, 3)
  TensorView<T, 4> target_depth;  ///< (B, 1, H, W)
  TensorView<T, 4> warped_depth;  ///< (B, 1, H, W)
};

namespace detail {

template <class T>
std::array<Index, 4> check_translation_prior_inputs(const char* fn, const TranslationPriorInputs<T>& in) {
  check_shape(fn, "target_masks", in.target_masks, {kAny, kAny, kAny, kAny});
  const Index B = in.target_masks.size(0), N = in.target_masks.size(1), H = in.target_masks.size(2),
              W = in.target_masks.size(3);
  if (B < 1 || H < 1 || W < 1)
    fail(fn, "argument 'target_masks' must be non-empty (B, H, W >= 1; N may be 0), got shape " +
                 shape_string(in.target_masks.shape()));
  check_shape(fn, "warped_masks", in.warped_masks, {B, N, H, W});
  check_shape(fn, "target_depth", in.target_depth, {B, 1, H, W});
  check_shape(fn, "warped_depth", in.warped_depth, {B, 1, H, W});
  check_shape(fn, "translation", in.translation, {B, N, 3});
  check_shape(fn, "K", in.K, {B, 3, 3});
  check_batch_cameras(fn, in.K, finite_parameter("translation", in.translation));
  return {B, N, H, W};
}

/// Per instance: the mask-weighted sums (sum M, sum M D x, sum M D y, sum M D) of the target and the
/// warped frame, into ws.totals as (B, N, 8); then t_p = K^-1 s_w / S_w - K^-1 s_t / S_t into
/// `prior` (B, N, 3 doubles) and the validity into `valid` (B, N).
template <class T>
void translation_prior_sums(const TranslationPriorInputs<T>& in, LossWorkspace<T>& ws, std::vector<double>& prior,
                            std::vector<char>& valid) {
  const Index B = in.target_masks.size(0), N = in.target_masks.size(1), H = in.target_masks.size(2),
              W = in.target_masks.size(3);
  const Index cols = 8 * N;
  ws.row_sums.resize(static_cast<std::size_t>(B * H * cols));
  if (N > 0) {
    INSTA_DM_OMP(parallel for schedule(static))
    for (Index r = 0; r < B * H; ++r) {
      const Index b = r / H, y = r % H;
      double* acc = &ws.row_sums[static_cast<std::size_t>(r * cols)];
      for (Index k = 0; k < cols; ++k) acc[k] = 0.0;
      for (Index k = 0; k < N; ++k) {
        double* a = acc + 8 * k;
        for (Index x = 0; x < W; ++x) {
          const T mt = in.target_masks(b, k, y, x);
          if (mt != T(0)) {
            const double md = double(mt) * double(in.target_depth(b, 0, y, x));
            a[0] += double(mt);
            a[1] += md * double(x);
            a[2] += md * double(y);
            a[3] += md;
          }
          const T mw = in.warped_masks(b, k, y, x);
          if (mw != T(0)) {
            const double md = double(mw) * double(in.warped_depth(b, 0, y, x));
            a[4] += double(mw);
            a[5] += md * double(x);
            a[6] += md * double(y);
            a[7] += md;
          }
        }
      }
    }
  }
  ws.totals.resize(static_cast<std::size_t>(B * cols));
  prior.assign(static_cast<std::size_t>(B * N * 3), 0.0);
  valid.assign(static_cast<std::size_t>(B * N), 0);
  for (Index b = 0; b < B; ++b) {
    double* tot = &ws.totals[static_cast<std::size_t>(b * cols)];
    if (N > 0) sum_rows(ws.row_sums, b * H, H, cols, tot);
    const Matrix3<double> K = read_matrix3(in.K, b).template cast<double>();
    const Matrix3<double> K_inv = intrinsics_inverse(K);
    for (Index k = 0; k < N; ++k) {
      const double* s = tot + 8 * k;
      if (!(s[0] > 0 && s[4] > 0)) continue;
      valid[static_cast<std::size_t>(b * N + k)] = 1;
      const Vector3<double> t_mean = K_inv * Vector3<double>(s[1], s[2], s[3]) / s[0];
      const Vector3<double> w_mean = K_inv * Vector3<double>(s[5], s[6], s[7]) / s[4];
      for (int j = 0; j < 3; ++j) prior[static_cast<std::size_t>((b * N + k) * 3 + j)] = w_mean(j) - t_mean(j);
    }
  }
}

}  // namespace detail

/// L_t of eq. 22, summed over the images of the batch: sum_b sum_k |t^k - t_p^k|_1 over the valid
/// instances, with t_p^k = mean_{M_fw^k} X_fw - mean_{M_t^k} X_t, X = D K^-1 [u, v, 1]^T
/// (back-projection; means weighted by the masks): the mean 3-D motion of the object's points from
/// the target frame to the warped one, in the orientation of the object motion P^k_{t->s} that
/// warps them (instance_reconstruction's object_pose), so that t^k is its translation as it is.
/// (The paper's words subtract the other way round, the opposite motion; docs/conventions.md.) An instance is valid when both its masks have a
/// positive sum; invalid ones (and N = 0) contribute 0. Divide by B, or by the number of valid
/// instances (outputs.valid), for a per-image or per-instance mean. Pixels whose mask is 0 are
/// skipped (so the holes of a forward-warped depth must have mask 0); NaN depth inside a mask gives
/// NaN.
template <class T>
double translation_prior_loss(const TranslationPriorInputs<T>& in, LossWorkspace<T>& ws, const Options& opt = {},
                              const TranslationPriorOutputs<T>& out = {}) {
  static_assert(std::is_floating_point<T>::value, "translation_prior_loss: T must be float or double");
  (void)opt;
  constexpr const char* fn = "translation_prior_loss";
  const auto dims = detail::check_translation_prior_inputs(fn, in);
  const Index B = dims[0], N = dims[1];
  detail::check_optional_shape(fn, "prior", out.prior, {B, N, 3});
  detail::check_optional_shape(fn, "valid", out.valid, {B, N});
  std::vector<double> prior;
  std::vector<char> valid;
  detail::translation_prior_sums(in, ws, prior, valid);
  double loss = 0;
  for (Index b = 0; b < B; ++b)
    for (Index k = 0; k < N; ++k) {
      const std::size_t i = static_cast<std::size_t>(b * N + k);
      if (out.valid.defined()) out.valid(b, k) = valid[i] ? T(1) : T(0);
      for (int j = 0; j < 3; ++j) {
        const double tp = prior[i * 3 + static_cast<std::size_t>(j)];
        if (out.prior.defined()) out.prior(b, k, j) = static_cast<T>(tp);
        if (valid[i]) loss += std::abs(double(in.translation(b, k, j)) - tp);
      }
    }
  return loss;
}

/// The backward of translation_prior_loss: dL_t/dt^k = sign(t^k - t_p^k) (sign(0) = 0) for valid
/// instances, 0 otherwise; with Options::translation_prior_constant == false also through t_p to
/// both depth maps: dL/dD_fw(x) = sum_k M_fw^k(x) / S_fw^k (dL/dt_p^k . K^-1 [u, v, 1]), and minus the
/// same with the target masks for the target depth.
template <class T>
void translation_prior_loss_backward(const TranslationPriorInputs<T>& in, T grad_loss,
                                     const TranslationPriorGradInputs<T>& grad_in, LossWorkspace<T>& ws,
                                     const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "translation_prior_loss_backward: T must be float or double");
  constexpr const char* fn = "translation_prior_loss_backward";
  const auto dims = detail::check_translation_prior_inputs(fn, in);
  const Index B = dims[0], N = dims[1], H = dims[2], W = dims[3];
  detail::check_optional_shape(fn, "grad_in.translation", grad_in.translation, {B, N, 3});
  detail::check_optional_shape(fn, "grad_in.target_depth", grad_in.target_depth, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_in.warped_depth", grad_in.warped_depth, {B, 1, H, W});
  const bool want_depth = grad_in.target_depth.defined() || grad_in.warped_depth.defined();
  if (!grad_in.translation.defined() && !want_depth) return;
  std::vector<double> prior;
  std::vector<char> valid;
  detail::translation_prior_sums(in, ws, prior, valid);
  // Per instance: r_t = -K^-T dL/dt_p / S_t and r_w = K^-T dL/dt_p / S_w, so that
  // dL/dD_t(x) = sum_k M_t^k(x) r_t^k . [u, v, 1] and likewise for the warped depth.
  std::vector<double> coef(static_cast<std::size_t>(B * N * 6), 0.0);
  for (Index b = 0; b < B; ++b) {
    const Matrix3<double> K = detail::read_matrix3(in.K, b).template cast<double>();
    const Matrix3<double> K_inv_T = intrinsics_inverse(K).transpose();
    for (Index k = 0; k < N; ++k) {
      const std::size_t i = static_cast<std::size_t>(b * N + k);
      Vector3<double> g_t = Vector3<double>::Zero();
      if (valid[i])
        for (int j = 0; j < 3; ++j)
          g_t(j) = double(grad_loss) *
                   detail::sign(double(in.translation(b, k, j)) - prior[i * 3 + static_cast<std::size_t>(j)]);
      if (grad_in.translation.defined())
        for (int j = 0; j < 3; ++j) grad_in.translation(b, k, j) = static_cast<T>(g_t(j));
      if (!valid[i]) continue;
      const double* s = &ws.totals[static_cast<std::size_t>(b * 8 * N + 8 * k)];
      const Vector3<double> r = K_inv_T * (-g_t);  // K^-T dL/dt_p
      for (int j = 0; j < 3; ++j) {
        coef[i * 6 + static_cast<std::size_t>(j)] = -r(j) / s[0];
        coef[i * 6 + 3 + static_cast<std::size_t>(j)] = r(j) / s[4];
      }
    }
  }
  if (!want_depth) return;
  const bool constant = opt.translation_prior_constant;
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    for (Index x = 0; x < W; ++x) {
      double gt = 0, gw = 0;
      if (!constant) {
        for (Index k = 0; k < N; ++k) {
          const double* c = &coef[static_cast<std::size_t>((b * N + k) * 6)];
          const T mt = in.target_masks(b, k, y, x), mw = in.warped_masks(b, k, y, x);
          if (mt != T(0)) gt += double(mt) * (c[0] * double(x) + c[1] * double(y) + c[2]);
          if (mw != T(0)) gw += double(mw) * (c[3] * double(x) + c[4] * double(y) + c[5]);
        }
      }
      if (grad_in.target_depth.defined()) grad_in.target_depth(b, 0, y, x) = static_cast<T>(gt);
      if (grad_in.warped_depth.defined()) grad_in.warped_depth(b, 0, y, x) = static_cast<T>(gw);
    }
  }
}

}  // namespace insta_dm
