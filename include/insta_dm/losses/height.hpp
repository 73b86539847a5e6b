// insta_dm/losses/height.hpp: L_h, the object height constraint of paper eq. 23 (the reference's
// per-instance form). Normalisations and gradient conventions: losses/common.hpp.
#pragma once

#include <array>
#include <cmath>
#include <sstream>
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
struct HeightLossInputs {
  TensorView<const T, 4> depth;  ///< D, (B, 1, H, W)
  TensorView<const T, 4> masks;  ///< M^k, (B, N, H, W); a pixel belongs to instance k where M^k > 0
  TensorView<const T, 3> K;      ///< (B, 3, 3): f_y = K(b, 1, 1)
  T height_prior = T(0);         ///< p_h, the learnable height prior (the reference starts at 0.02)
};

/// Optional outputs.
template <class T>
struct HeightLossOutputs {
  TensorView<T, 2> valid;         ///< (B, N): 1 for the instances that count, else 0
  TensorView<T, 2> pixel_height;  ///< (B, N): h_k (0 for an empty mask)
};

/// Gradients to fill (overwritten).
template <class T>
struct HeightLossGradInputs {
  TensorView<T, 4> depth;       ///< (B, 1, H, W)
  T* height_prior = nullptr;    ///< dL_h/dp_h
};

namespace detail {

template <class T>
std::array<Index, 4> check_height_inputs(const char* fn, const HeightLossInputs<T>& in) {
  check_shape(fn, "masks", in.masks, {kAny, kAny, kAny, kAny});
  const Index B = in.masks.size(0), N = in.masks.size(1), H = in.masks.size(2), W = in.masks.size(3);
  if (B < 1 || H < 1 || W < 1)
    fail(fn, "argument 'masks' must be non-empty (B, H, W >= 1; N may be 0), got shape " +
                 shape_string(in.masks.shape()));
  check_shape(fn, "depth", in.depth, {B, 1, H, W});
  check_shape(fn, "K", in.K, {B, 3, 3});
  check_batch_cameras(fn, in.K);
  using std::isfinite;
  if (!isfinite(in.height_prior)) {
    std::ostringstream os;
    os << "argument 'height_prior' must be finite, got " << in.height_prior;
    fail(fn, os.str());
  }
  return {B, N, H, W};
}

/// Per instance of the height loss.
struct HeightInstance {
  bool valid = false;
  double pixels = 0;  // S_k = sum M^k
  double height = 0;  // h_k
  double depth = 0;   // D_obj = sum M^k D / S_k
  double error = 0;   // e_k = D_obj - f_y p_h / h_k
};

/// Fills `inst` (B, N) and `mean_depth` (B) from per-row sums (sum D; and per k: sum M, sum M D,
/// whether the row holds a pixel of k).
template <class T>
void height_instances(const HeightLossInputs<T>& in, LossWorkspace<T>& ws, std::vector<HeightInstance>& inst,
                      std::vector<double>& mean_depth, PixelHeight pixel_height) {
  const Index B = in.masks.size(0), N = in.masks.size(1), H = in.masks.size(2), W = in.masks.size(3);
  const Index cols = 1 + 3 * N;
  ws.row_sums.resize(static_cast<std::size_t>(B * H * cols));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    double* acc = &ws.row_sums[static_cast<std::size_t>(r * cols)];
    double sd = 0;
    for (Index x = 0; x < W; ++x) sd += double(in.depth(b, 0, y, x));
    acc[0] = sd;
    for (Index k = 0; k < N; ++k) {
      double sm = 0, smd = 0, any = 0;
      for (Index x = 0; x < W; ++x) {
        const T m = in.masks(b, k, y, x);
        if (m != T(0)) {
          sm += double(m);
          smd += double(m) * double(in.depth(b, 0, y, x));
        }
        if (m > T(0)) any = 1;
      }
      acc[1 + 3 * k] = sm;
      acc[2 + 3 * k] = smd;
      acc[3 + 3 * k] = any;
    }
  }
  inst.assign(static_cast<std::size_t>(B * N), HeightInstance{});
  mean_depth.assign(static_cast<std::size_t>(B), 0.0);
  for (Index b = 0; b < B; ++b) {
    double sd = 0;
    for (Index y = 0; y < H; ++y) sd += ws.row_sums[static_cast<std::size_t>((b * H + y) * cols)];
    const double d_avg = sd / double(H * W);
    mean_depth[static_cast<std::size_t>(b)] = d_avg;
    const double fy = double(in.K(b, 1, 1));
    for (Index k = 0; k < N; ++k) {
      HeightInstance& h = inst[static_cast<std::size_t>(b * N + k)];
      double smd = 0;
      Index top = -1, bottom = -1;
      for (Index y = 0; y < H; ++y) {
        const double* acc = &ws.row_sums[static_cast<std::size_t>((b * H + y) * cols + 1 + 3 * k)];
        h.pixels += acc[0];
        smd += acc[1];
        if (acc[2] != 0) {
          if (top < 0) top = y;
          bottom = y;
        }
      }
      if (top >= 0) h.height = double(bottom - top) + (pixel_height == PixelHeight::rows_spanned ? 1.0 : 0.0);
      if (!(h.pixels > 0 && h.height > 0)) continue;
      h.depth = smd / h.pixels;
      if (!(h.depth > 0 && d_avg > 0)) continue;
      h.valid = true;
      h.error = h.depth - fy * double(in.height_prior) / h.height;
    }
  }
}

}  // namespace detail

/// L_h of eq. 23 in the reference's per-instance form, averaged over the valid instances of the
/// batch:  (1/n) sum_{b, k valid} |D_obj^k - f_y p_h / h_k| / mean(D_b),
/// D_obj^k = sum M^k D / sum M^k (the masked mean depth), h_k the pixel height of the mask
/// (Options::pixel_height), mean(D_b) the mean depth of the whole image b (a constant in
/// the backward when Options::height_detach_mean_depth). An instance is valid when its mask has a
/// positive sum, h_k > 0, D_obj > 0 and mean(D_b) > 0 (a NaN depth makes its instances invalid, as
/// in the reference); with no valid instance (also N = 0) L_h = 0, never NaN. The combination of
/// target and reference frames (0.5 (target + reference) in the reference) is the caller's.
template <class T>
double height_loss(const HeightLossInputs<T>& in, LossWorkspace<T>& ws, const Options& opt = {},
                   const HeightLossOutputs<T>& out = {}) {
  static_assert(std::is_floating_point<T>::value, "height_loss: T must be float or double");
  constexpr const char* fn = "height_loss";
  const auto dims = detail::check_height_inputs(fn, in);
  const Index B = dims[0], N = dims[1];
  detail::check_optional_shape(fn, "valid", out.valid, {B, N});
  detail::check_optional_shape(fn, "pixel_height", out.pixel_height, {B, N});
  std::vector<detail::HeightInstance> inst;
  std::vector<double> mean_depth;
  detail::height_instances(in, ws, inst, mean_depth, opt.pixel_height);
  double sum = 0;
  Index count = 0;
  for (Index b = 0; b < B; ++b)
    for (Index k = 0; k < N; ++k) {
      const auto& h = inst[static_cast<std::size_t>(b * N + k)];
      if (out.valid.defined()) out.valid(b, k) = h.valid ? T(1) : T(0);
      if (out.pixel_height.defined()) out.pixel_height(b, k) = static_cast<T>(h.height);
      if (!h.valid) continue;
      sum += std::abs(h.error) / mean_depth[static_cast<std::size_t>(b)];
      ++count;
    }
  return count > 0 ? sum / double(count) : 0.0;
}

/// The backward of height_loss: with s_k = sign(e_k) (sign(0) = 0) and n valid instances,
///   dL_h/dD(x)  = (1/n) sum_k s_k M^k(x) / (S_k mean(D_b))  [ - (1/n) sum_k |e_k| / (mean(D_b)^2 H W)
///                 when the mean depth is not detached ],
///   dL_h/dp_h   = -(1/n) sum_k s_k f_y / (h_k mean(D_b)).
/// All zero without valid instances.
template <class T>
void height_loss_backward(const HeightLossInputs<T>& in, T grad_loss, const HeightLossGradInputs<T>& grad_in,
                          LossWorkspace<T>& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "height_loss_backward: T must be float or double");
  constexpr const char* fn = "height_loss_backward";
  const auto dims = detail::check_height_inputs(fn, in);
  const Index B = dims[0], N = dims[1], H = dims[2], W = dims[3];
  detail::check_optional_shape(fn, "grad_in.depth", grad_in.depth, {B, 1, H, W});
  if (!grad_in.depth.defined() && grad_in.height_prior == nullptr) return;
  std::vector<detail::HeightInstance> inst;
  std::vector<double> mean_depth;
  detail::height_instances(in, ws, inst, mean_depth, opt.pixel_height);
  Index count = 0;
  for (const auto& h : inst) count += h.valid ? 1 : 0;
  const double g = count > 0 ? double(grad_loss) / double(count) : 0.0;
  // Per instance: the coefficient of M^k(x); per image: the constant of the mean depth.
  std::vector<double> coef(static_cast<std::size_t>(B * N), 0.0);
  std::vector<double> constant(static_cast<std::size_t>(B), 0.0);
  double g_prior = 0;
  for (Index b = 0; b < B; ++b) {
    const double d_avg = mean_depth[static_cast<std::size_t>(b)];
    const double fy = double(in.K(b, 1, 1));
    for (Index k = 0; k < N; ++k) {
      const auto& h = inst[static_cast<std::size_t>(b * N + k)];
      if (!h.valid) continue;
      const double s = detail::sign(h.error);
      coef[static_cast<std::size_t>(b * N + k)] = g * s / (h.pixels * d_avg);
      g_prior -= g * s * fy / (h.height * d_avg);
      if (!opt.height_detach_mean_depth)
        constant[static_cast<std::size_t>(b)] -= g * std::abs(h.error) / (d_avg * d_avg * double(H * W));
    }
  }
  if (grad_in.height_prior) *grad_in.height_prior = static_cast<T>(g_prior);
  if (!grad_in.depth.defined()) return;
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    for (Index x = 0; x < W; ++x) {
      double v = constant[static_cast<std::size_t>(b)];
      for (Index k = 0; k < N; ++k) {
        const T m = in.masks(b, k, y, x);
        if (m != T(0)) v += double(m) * coef[static_cast<std::size_t>(b * N + k)];
      }
      grad_in.depth(b, 0, y, x) = static_cast<T>(v);
    }
  }
}

}  // namespace insta_dm
