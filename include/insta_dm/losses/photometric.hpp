// insta_dm/losses/photometric.hpp: the photometric error and L_r of paper eq. 19, each as a forward
// that returns the value and a backward that maps an upstream gradient to every differentiable
// input. Normalisations and gradient conventions: losses/common.hpp.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <sstream>
#include <type_traits>

#include "../detail/check.hpp"
#include "../detail/vector_math.hpp"
#include "../options.hpp"
#include "../parallel.hpp"
#include "../ssim.hpp"
#include "../tensor.hpp"
#include "common.hpp"

INSTA_DM_SIMD_WARNINGS_OFF

namespace insta_dm {

/// The reference photometric mix: 0.85 clamp((1 - SSIM) / 2, 0, 1) + 0.15 clamp(|I - I^|, 0, 1).
constexpr double kReferenceSsimWeight = 0.85;
constexpr double kReferenceL1Weight = 0.15;

namespace detail {

template <class T>
void check_gamma(const char* fn, const Options& opt) {
  if (opt.photometric == PhotometricForm::paper && !(opt.ssim_gamma >= 0.0 && opt.ssim_gamma <= 1.0)) {
    std::ostringstream os;
    os << "argument 'opt.ssim_gamma' must be in [0, 1], got " << opt.ssim_gamma;
    fail(fn, os.str());
  }
}

template <bool Unit, class T>
INSTA_DM_ALWAYS_INLINE void photometric_row_strided(const TensorView<const T, 4>& I, const TensorView<const T, 4>& Ih,
                                                    const TensorView<T, 4>& S, Index b, Index y, PhotometricForm form,
                                                    T gamma, T* pe) {
  using std::abs;
  const Index C = I.size(1), W = I.size(3);
  const Index si = Unit ? 1 : I.stride(3), sh = Unit ? 1 : Ih.stride(3), ss = Unit ? 1 : S.stride(3);
  for (Index x = 0; x < W; ++x) pe[x] = T(0);
  for (Index c = 0; c < C; ++c) {
    const T* i = &I(b, c, y, 0);
    const T* h = &Ih(b, c, y, 0);
    const T* s = &S(b, c, y, 0);
    if (form == PhotometricForm::paper) {
      const T wl = T(1) - gamma;
      INSTA_DM_OMP(simd)
      for (Index x = 0; x < W; ++x) pe[x] += wl * abs(i[x * si] - h[x * sh]) + gamma * (T(1) - s[x * ss]);
    } else {
      const T ws = T(kReferenceSsimWeight), wl = T(kReferenceL1Weight);
      INSTA_DM_OMP(simd)
      for (Index x = 0; x < W; ++x) {
        const T dssim = std::min(std::max((T(1) - s[x * ss]) / T(2), T(0)), T(1));
        pe[x] += ws * dssim + wl * std::min(abs(i[x * si] - h[x * sh]), T(1));
      }
    }
  }
  INSTA_DM_OMP(simd)
  for (Index x = 0; x < W; ++x) pe[x] /= T(C);
}

/// pe of row y of image b into pe[0, W): the channel mean of the photometric error, given the SSIM
/// map S. Channels outer, pixels inner (contiguous rows vectorise; the same arithmetic otherwise).
template <class T>
void photometric_row(const TensorView<const T, 4>& I, const TensorView<const T, 4>& Ih, const TensorView<T, 4>& S,
                     Index b, Index y, PhotometricForm form, T gamma, T* pe) {
  if (I.stride(3) == 1 && Ih.stride(3) == 1 && S.stride(3) == 1)
    photometric_row_strided<true>(I, Ih, S, b, y, form, gamma, pe);
  else
    photometric_row_strided<false>(I, Ih, S, b, y, form, gamma, pe);
}

/// f(b, y, pe) for every row y of every image b, in parallel over the rows, with pe the row's
/// photometric error (photometric_row, given the SSIM map S) in a per-thread buffer of ws.
template <class T, class F>
void for_each_photometric_row(const TensorView<const T, 4>& I, const TensorView<const T, 4>& Ih,
                              const TensorView<T, 4>& S, LossWorkspace<T>& ws, const Options& opt, const F& f) {
  const Index B = I.size(0), H = I.size(2), W = I.size(3);
  const T gamma = static_cast<T>(opt.ssim_gamma);
  reserve_rows(ws, W);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    T* pe = thread_row(ws, W);
    photometric_row(I, Ih, S, r / H, r % H, opt.photometric, gamma, pe);
    f(r / H, r % H, pe);
  }
}

/// The backward of the photometric map: gpe = dL/dpe (B, 1, H, W) to the image gradients. The SSIM
/// map is computed on the way (for the reference form's clamp) and, when ssim_out is defined, kept.
template <class T>
void photometric_backward_impl(const TensorView<const T, 4>& I, const TensorView<const T, 4>& Ih,
                               const TensorView<const T, 4>& gpe, const TensorView<T, 4>& grad_I,
                               const TensorView<T, 4>& grad_Ih, LossWorkspace<T>& ws, const Options& opt,
                               const TensorView<T, 4>& ssim_out) {
  using std::abs;
  const Index C = I.size(1);
  const bool paper = opt.photometric == PhotometricForm::paper;
  const T gamma = static_cast<T>(opt.ssim_gamma);
  const T half_ws = T(kReferenceSsimWeight) / T(2), wl = T(kReferenceL1Weight);
  // dL/dSSIM = -gamma dL/dpe / C (paper); -0.85 / 2 dL/dpe / C inside the clamp (reference)
  const auto upstream = [&](Index b, Index, Index y, Index x, T s) {
    const T g = gpe(b, 0, y, x) / T(C);
    if (paper) return -gamma * g;
    const T d = (T(1) - s) / T(2);
    return (d >= T(0) && d <= T(1)) ? -half_ws * g : T(0);
  };
  // + the L1 term: (1 - gamma) or 0.15 times dL/dpe / C times sign(I - I^) (sign(0) = 0; the
  // reference's clamp at 1 passes gradient where |I - I^| <= 1), added in the same pass.
  const T w_l1 = paper ? T(1) - gamma : wl;
  const auto l1 = [&](Index b, Index, Index y, Index x, T i, T h) {
    const T d = i - h;
    const T g = (paper || abs(d) <= T(1)) ? w_l1 * (gpe(b, 0, y, x) / T(C)) * sign(d) : T(0);
    return PointwiseGrad<T>{g, -g};
  };
  detail::ssim_backward_impl<T>(I, Ih, upstream, l1, grad_I, grad_Ih, ws.ssim, SsimConstants{}, ssim_out);
}

}  // namespace detail

/// The per-pixel photometric error of eq. 19 between the target I and the synthesized I^, both
/// (B, C, H, W) with H, W >= 2, as the mean over the C channels of
///   paper (Options::photometric == paper):  (1 - gamma) |I - I^| + gamma (1 - SSIM(I, I^))
///   reference:                              0.85 clamp((1 - SSIM) / 2, 0, 1) + 0.15 clamp(|I - I^|, 0, 1)
/// with gamma = Options::ssim_gamma (0.8) and SSIM of ssim.hpp. Writes out (B, 1, H, W).
template <class T>
void photometric_error(const TensorView<const T, 4>& target, const TensorView<const T, 4>& synthesized,
                       const TensorView<T, 4>& out, LossWorkspace<T>& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "photometric_error: T must be float or double");
  constexpr const char* fn = "photometric_error";
  const auto dims = detail::check_ssim_pair(fn, "target", target, "synthesized", synthesized);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::check_shape(fn, "out", out, {B, 1, H, W});
  detail::check_gamma<T>(fn, opt);
  const TensorView<T, 4> S = detail::workspace_view(ws.ssim_map, B, C, H, W);
  ssim<T>(target, synthesized, S, ws.ssim);
  detail::for_each_photometric_row(target, synthesized, S, ws, opt, [&](Index b, Index y, const T* pe) {
    for (Index x = 0; x < W; ++x) out(b, 0, y, x) = pe[x];
  });
}

/// The backward of photometric_error: from grad_out = dL/dpe (B, 1, H, W) to the gradients of the
/// target and of the synthesized image (each filled only when given). |.| has gradient sign(d) with
/// sign(0) = 0; the reference form's clamps pass gradient inside [0, 1] (bounds included, as torch).
template <class T>
void photometric_error_backward(const TensorView<const T, 4>& target, const TensorView<const T, 4>& synthesized,
                                const TensorView<const T, 4>& grad_out, const TensorView<T, 4>& grad_target,
                                const TensorView<T, 4>& grad_synthesized, LossWorkspace<T>& ws,
                                const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "photometric_error_backward: T must be float or double");
  constexpr const char* fn = "photometric_error_backward";
  const auto dims = detail::check_ssim_pair(fn, "target", target, "synthesized", synthesized);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::check_shape(fn, "grad_out", grad_out, {B, 1, H, W});
  detail::check_optional_shape(fn, "grad_target", grad_target, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_synthesized", grad_synthesized, {B, C, H, W});
  detail::check_gamma<T>(fn, opt);
  if (!grad_target.defined() && !grad_synthesized.defined()) return;
  detail::photometric_backward_impl<T>(target, synthesized, grad_out, grad_target, grad_synthesized, ws, opt, {});
}

template <class T>
struct ReconstructionInputs {
  TensorView<const T, 4> target;       ///< I_2, (B, C, H, W), H, W >= 2
  TensorView<const T, 4> synthesized;  ///< I^_{1->2}, (B, C, H, W)
  TensorView<const T, 4> weight;       ///< V_{1->2} = (1 - D^diff) M^, eq. 18, (B, 1, H, W)
  TensorView<const T, 4> valid;        ///< M^_{1->2}, eq. 14, (B, 1, H, W): the normaliser
};

/// Gradients to fill (overwritten). `valid` is a mask: no gradient.
template <class T>
struct ReconstructionGradInputs {
  TensorView<T, 4> target;       ///< (B, C, H, W)
  TensorView<T, 4> synthesized;  ///< (B, C, H, W)
  TensorView<T, 4> weight;       ///< (B, 1, H, W)
};

namespace detail {

template <class T>
std::array<Index, 4> check_reconstruction_inputs(const char* fn, const ReconstructionInputs<T>& in,
                                                 const Options& opt) {
  const auto dims = check_ssim_pair(fn, "target", in.target, "synthesized", in.synthesized);
  check_shape(fn, "weight", in.weight, {dims[0], 1, dims[2], dims[3]});
  check_shape(fn, "valid", in.valid, {dims[0], 1, dims[2], dims[3]});
  check_gamma<T>(fn, opt);
  return dims;
}

/// Whether L_r restricts M^ to the pixels whose whole SSIM window is valid: only when pe has an SSIM
/// term (the reference form always, the paper form when gamma > 0).
inline bool uses_window_support(const Options& opt) {
  return opt.reconstruction_support == ReconstructionSupport::window &&
         (opt.photometric == PhotometricForm::reference || opt.ssim_gamma > 0.0);
}

/// E of reconstruction_loss, (B, 1, H, W) in ws.support: E(x) = 1 when M(y) > 0 for every y of the
/// 3x3 window around x that lies in the image (SSIM reflects at the border, so it reads no other
/// pixel), else 0. Undefined (E = 1 everywhere) when !uses_window_support(opt).
template <class T>
TensorView<const T, 4> reconstruction_support(const TensorView<const T, 4>& valid, LossWorkspace<T>& ws,
                                              const Options& opt) {
  if (!uses_window_support(opt)) return {};
  const Index B = valid.size(0), H = valid.size(2), W = valid.size(3);
  const TensorView<T, 4> E = workspace_view(ws.support, B, 1, H, W);
  // Per row: h(y, x) = 1 when M > 0 on the (in-image) columns x-1..x+1 of row y; then E = the
  // product of h over the rows y-1..y+1 (in the image). In a per-thread row buffer.
  const Index len = W;
  reserve_rows(ws, len);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index row = 0; row < B * H; ++row) {
    const Index b = row / H, y = row % H;
    const Index y0 = std::max<Index>(y - 1, 0), y1 = std::min<Index>(y + 1, H - 1);
    T* h = thread_row(ws, len);
    T* e = &E(b, 0, y, 0);
    for (Index x = 0; x < W; ++x) e[x] = T(1);
    for (Index v = y0; v <= y1; ++v) {
      for (Index x = 0; x < W; ++x) h[x] = valid(b, 0, v, x) > T(0) ? T(1) : T(0);
      e[0] *= h[0];
      if (W > 1) e[0] *= h[1];
      INSTA_DM_OMP(simd)
      for (Index x = 1; x < W - 1; ++x) e[x] *= h[x - 1] * h[x] * h[x + 1];
      if (W > 1) e[W - 1] *= h[W - 2] * h[W - 1];
    }
  }
  return TensorView<const T, 4>(E.data(), E.shape());
}

}  // namespace detail

/// L_r of eq. 19 over the batch: sum_x E(x) V(x) pe(x) / sum_x E(x) M(x), pe of photometric_error,
/// sums over every pixel of every image of the batch; 0 when the normaliser is <= 0. E selects the
/// pixels L_r counts (Options::reconstruction_support): by default E(x) = 1 when M > 0 on the whole
/// SSIM window of x, else 0, so that no SSIM value that read an out-of-view sample enters L_r; with
/// ReconstructionSupport::pixel (reference), or when pe has no SSIM term, E = 1: sum(V pe) / sum(M).
/// Pixels with E V = 0 are skipped.
/// @param[out] photometric_map optional (B, 1, H, W): pe (on every pixel).
template <class T>
double reconstruction_loss(const ReconstructionInputs<T>& in, LossWorkspace<T>& ws, const Options& opt = {},
                           const TensorView<T, 4>& photometric_map = {}) {
  static_assert(std::is_floating_point<T>::value, "reconstruction_loss: T must be float or double");
  constexpr const char* fn = "reconstruction_loss";
  const auto dims = detail::check_reconstruction_inputs(fn, in, opt);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::check_optional_shape(fn, "photometric_map", photometric_map, {B, 1, H, W});
  const TensorView<const T, 4> E = detail::reconstruction_support(in.valid, ws, opt);
  const TensorView<T, 4> S = detail::workspace_view(ws.ssim_map, B, C, H, W);
  ssim<T>(in.target, in.synthesized, S, ws.ssim);
  const T gamma = static_cast<T>(opt.ssim_gamma);
  detail::reserve_rows(ws, W);
  return detail::masked_mean(B, H, ws.row_sums, [&](Index b, Index y, detail::MaskedRowSums& sums) {
    T* pe = detail::thread_row(ws, W);
    detail::photometric_row(in.target, in.synthesized, S, b, y, opt.photometric, gamma, pe);
    for (Index x = 0; x < W; ++x) {
      if (photometric_map.defined()) photometric_map(b, 0, y, x) = pe[x];
      if (E.defined() && E(b, 0, y, x) == T(0)) continue;
      sums.add(in.weight(b, 0, y, x), pe[x], in.valid(b, 0, y, x));
    }
  });
}

/// The backward of reconstruction_loss: dL_r/dV = E pe / sum(E M), dL_r/dpe = E V / sum(E M), then
/// through photometric_error to the target and the synthesized image. All zero when sum(E M) <= 0.
template <class T>
void reconstruction_loss_backward(const ReconstructionInputs<T>& in, T grad_loss,
                                  const ReconstructionGradInputs<T>& grad_in, LossWorkspace<T>& ws,
                                  const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "reconstruction_loss_backward: T must be float or double");
  constexpr const char* fn = "reconstruction_loss_backward";
  const auto dims = detail::check_reconstruction_inputs(fn, in, opt);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::check_optional_shape(fn, "grad_in.target", grad_in.target, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_in.synthesized", grad_in.synthesized, {B, C, H, W});
  detail::check_optional_shape(fn, "grad_in.weight", grad_in.weight, {B, 1, H, W});
  const bool want_images = grad_in.target.defined() || grad_in.synthesized.defined();
  if (!want_images && !grad_in.weight.defined()) return;
  const TensorView<const T, 4> E = detail::reconstruction_support(in.valid, ws, opt);
  const double total = detail::mask_sum(in.valid, ws.row_sums, E);
  if (!(total > 0)) {
    detail::fill_zero(grad_in.target);
    detail::fill_zero(grad_in.synthesized);
    detail::fill_zero(grad_in.weight);
    return;
  }
  const T scale = static_cast<T>(detail::masked_ratio(double(grad_loss), total));
  const auto counts = [&E](Index b, Index y, Index x) { return !E.defined() || E(b, 0, y, x) != T(0); };
  // dL_r/dpe = E V / sum(E M), then through the photometric map (which leaves the SSIM map in S) ...
  const TensorView<T, 4> S = detail::workspace_view(ws.ssim_map, B, C, H, W);
  if (want_images) {
    const TensorView<T, 4> gpe = detail::workspace_view(ws.pixel, B, 1, H, W);
    INSTA_DM_OMP(parallel for schedule(static))
    for (Index r = 0; r < B * H; ++r) {
      const Index b = r / H, y = r % H;
      for (Index x = 0; x < W; ++x) {
        const T w = in.weight(b, 0, y, x);
        gpe(b, 0, y, x) = w != T(0) && counts(b, y, x) ? scale * w : T(0);
      }
    }
    detail::photometric_backward_impl<T>(in.target, in.synthesized, gpe, grad_in.target, grad_in.synthesized, ws,
                                         opt, S);
  } else {
    ssim<T>(in.target, in.synthesized, S, ws.ssim);
  }
  // ... and dL_r/dV = E pe / sum(E M).
  if (!grad_in.weight.defined()) return;
  detail::for_each_photometric_row(in.target, in.synthesized, S, ws, opt, [&](Index b, Index y, const T* pe) {
    for (Index x = 0; x < W; ++x) grad_in.weight(b, 0, y, x) = counts(b, y, x) ? scale * pe[x] : T(0);
  });
}

}  // namespace insta_dm

INSTA_DM_SIMD_WARNINGS_ON
