// insta_dm/losses.hpp: the five loss terms of paper §3.3 (eqs. 21-25), each as a forward that
// returns the term's value and a backward that maps an upstream scalar gradient to the gradient of
// every differentiable input. The one-entry-point objective of eq. 1 and the instance-wise
// mini-batch re-arrangement build on these.
//
//   photometric_error        per-pixel photometric map of eq. 21 (paper or reference form)
//   reconstruction_loss      L_r, eq. 21: sum(E V pe) / sum(E M), E the SSIM-window support
//   depth_inconsistency      D^diff of eqs. 17-18: M * min(|Da - Db| / (Da + Db), 1)
//   geometric_consistency_loss  L_g, eq. 22: sum(M * D^diff) / sum(M)
//   smoothness_loss          L_s, eq. 23 (paper or reference form)
//   translation_prior_loss   L_t, eq. 24
//   height_loss              L_h, eq. 25 (the reference's per-instance form)
//
// Normalisations (the paper writes plain sums over pixels; DESIGN.md lists the reference's):
// - A per-pixel term of channels is the mean over its C channels (the reference's mean_on_mask
//   expands the mask over the channels, which is the same thing).
// - "Normalised over valid pixels" is sum over the whole batch of weight * value divided by the
//   sum over the batch of the valid mask M (not of the weight V = (1 - D^diff) M: a pixel that
//   D^diff down-weights still counts as valid, as in the reference). When sum(M) <= 0 (an empty
//   mask) the term is 0 and its gradients are 0, never NaN. Terms whose weight is exactly 0 are
//   skipped, so NaN or inf values outside the mask do not reach the result.
// - Sums over pixels run per row in double, then over rows in order: results are bitwise
//   independent of the thread count. Values are returned in double; gradients are written in T.
//
// Masks and weight maps are of the image's scalar type T (0/1 for binary masks). Upstream gradients
// are a scalar `grad_loss` (dL/d term). Gradient views are overwritten, not accumulated; an
// undefined view is not computed. Masks, h_k and the image of L_s are constants (no gradient).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <sstream>
#include <string>
#include <type_traits>
#include <vector>

#include <Eigen/Core>

#include "camera.hpp"
#include "depth_inconsistency.hpp"
#include "detail/check.hpp"
#include "options.hpp"
#include "parallel.hpp"
#include "ssim.hpp"
#include "tensor.hpp"

namespace insta_dm {

/// The reference photometric mix: 0.85 clamp((1 - SSIM) / 2, 0, 1) + 0.15 clamp(|I - I^|, 0, 1).
constexpr double kReferenceSsimWeight = 0.85;
constexpr double kReferenceL1Weight = 0.15;
/// The reference's epsilon in the mean normalisation of the depth in L_s: D / (mean(D) + 1e-7).
constexpr double kSmoothnessMeanEpsilon = 1e-7;


/// Reusable scratch memory of every function here (SSIM maps, edge weights, row sums); keep one per
/// thread of the caller and reuse it, so that no call allocates once the largest batch was seen.
template <class T>
struct LossWorkspace {
  SsimWorkspace<T> ssim;
  std::vector<T> ssim_map;   // (B, C, H, W)
  std::vector<T> pixel;      // (B, 1, H, W)
  std::vector<T> support;    // (B, 1, H, W): E of reconstruction_loss
  std::vector<T> edge;       // 2 x (B, 1, H, W): the edge weights of L_s
  std::vector<T> rows;       // per OpenMP thread: one row of W values
  std::vector<double> row_sums;
  std::vector<double> totals;
};

namespace detail {

template <class T>
T sign(T v) {
  return v > T(0) ? T(1) : (v < T(0) ? T(-1) : T(0));
}

/// Validates a (B, C, H, W) argument with B, C, H, W >= 1; returns its shape.
template <class T>
std::array<Index, 4> check_nonempty_image(const char* fn, const char* name, const TensorView<const T, 4>& v) {
  check_shape(fn, name, v, {kAny, kAny, kAny, kAny});
  if (v.size(0) < 1 || v.size(1) < 1 || v.size(2) < 1 || v.size(3) < 1)
    fail(fn, std::string("argument '") + name + "' must be non-empty (B, C, H, W >= 1), got shape " +
                 shape_string(v.shape()));
  return v.shape();
}

/// A contiguous (B, C, H, W) view over a workspace vector (resized, contents unspecified).
template <class T>
TensorView<T, 4> workspace_view(std::vector<T>& buffer, Index B, Index C, Index H, Index W) {
  buffer.resize(static_cast<std::size_t>(B * C * H * W));
  return TensorView<T, 4>(buffer.data(), {B, C, H, W});
}

/// Sums `cols` doubles per row over rows [first, first + count) in order: out[k] = sum_r rows[r][k].
inline void sum_rows(const std::vector<double>& row_sums, Index first, Index count, Index cols, double* out) {
  for (Index k = 0; k < cols; ++k) out[k] = 0.0;
  for (Index r = first; r < first + count; ++r)
    for (Index k = 0; k < cols; ++k) out[k] += row_sums[static_cast<std::size_t>(r * cols + k)];
}

/// Sum of channel 0 of a (B, *, H, W) map over the batch (per row in double into row_sums, then the
/// rows in order), over the pixels where the (B, 1, H, W) 0/1 map E is non-zero when E is defined.
template <class T>
double mask_sum(const TensorView<const T, 4>& mask, std::vector<double>& row_sums,
                const TensorView<const T, 4>& E = {}) {
  const Index B = mask.size(0), H = mask.size(2), W = mask.size(3);
  row_sums.resize(static_cast<std::size_t>(B * H));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    double s = 0;
    for (Index x = 0; x < W; ++x)
      if (!E.defined() || E(b, 0, y, x) != T(0)) s += double(mask(b, 0, y, x));
    row_sums[static_cast<std::size_t>(r)] = s;
  }
  double total = 0;
  sum_rows(row_sums, 0, B * H, 1, &total);
  return total;
}

template <class T>
void fill_zero(const TensorView<T, 4>& v) {
  if (!v.defined()) return;
  const Index B = v.size(0), C = v.size(1), H = v.size(2), W = v.size(3);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * C * H; ++r) {
    const Index b = r / (C * H), c = (r / H) % C, y = r % H;
    for (Index x = 0; x < W; ++x) v(b, c, y, x) = T(0);
  }
}

template <class T>
void check_gamma(const char* fn, const Options& opt) {
  if (opt.photometric == PhotometricForm::paper && !(opt.ssim_gamma >= 0.0 && opt.ssim_gamma <= 1.0)) {
    std::ostringstream os;
    os << "argument 'opt.ssim_gamma' must be in [0, 1], got " << opt.ssim_gamma;
    fail(fn, os.str());
  }
}

/// A per-thread row buffer of W values from ws.rows (sized by reserve_rows before the loop).
template <class T>
void reserve_rows(LossWorkspace<T>& ws, Index W) {
  ws.rows.resize(static_cast<std::size_t>(max_threads()) * static_cast<std::size_t>(W));
}
template <class T>
T* thread_row(LossWorkspace<T>& ws, Index W) {
  return ws.rows.data() + static_cast<std::size_t>(thread_index()) * static_cast<std::size_t>(W);
}

/// pe of row y of image b into pe[0, W): the channel mean of the photometric error, given the SSIM
/// map S. Channels outer, pixels inner (contiguous rows vectorise).
template <class T>
void photometric_row(const TensorView<const T, 4>& I, const TensorView<const T, 4>& Ih, const TensorView<T, 4>& S,
                     Index b, Index y, PhotometricForm form, T gamma, T* pe) {
  using std::abs;
  const Index C = I.size(1), W = I.size(3);
  const Index si = I.stride(3), sh = Ih.stride(3), ss = S.stride(3);
  for (Index x = 0; x < W; ++x) pe[x] = T(0);
  for (Index c = 0; c < C; ++c) {
    const T* i = &I(b, c, y, 0);
    const T* h = &Ih(b, c, y, 0);
    const T* s = &S(b, c, y, 0);
    if (form == PhotometricForm::paper) {
      const T wl = T(1) - gamma;
      for (Index x = 0; x < W; ++x) pe[x] += wl * abs(i[x * si] - h[x * sh]) + gamma * (T(1) - s[x * ss]);
    } else {
      const T ws = T(kReferenceSsimWeight), wl = T(kReferenceL1Weight);
      for (Index x = 0; x < W; ++x) {
        const T dssim = std::min(std::max((T(1) - s[x * ss]) / T(2), T(0)), T(1));
        pe[x] += ws * dssim + wl * std::min(abs(i[x * si] - h[x * sh]), T(1));
      }
    }
  }
  for (Index x = 0; x < W; ++x) pe[x] /= T(C);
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

// ---------------------------------------------------------------------------------------------
// Photometric error and L_r (eq. 21)

/// The per-pixel photometric error of eq. 21 between the target I and the synthesized I^, both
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
  const T gamma = static_cast<T>(opt.ssim_gamma);
  detail::reserve_rows(ws, W);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    T* pe = detail::thread_row(ws, W);
    detail::photometric_row(target, synthesized, S, b, y, opt.photometric, gamma, pe);
    for (Index x = 0; x < W; ++x) out(b, 0, y, x) = pe[x];
  }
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
  TensorView<const T, 4> weight;       ///< V_{1->2} = (1 - D^diff) M^, eq. 20, (B, 1, H, W)
  TensorView<const T, 4> valid;        ///< M^_{1->2}, eq. 16, (B, 1, H, W): the normaliser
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
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index row = 0; row < B * H; ++row) {
    const Index b = row / H, y = row % H;
    const Index y0 = std::max<Index>(y - 1, 0), y1 = std::min<Index>(y + 1, H - 1);
    for (Index x = 0; x < W; ++x) {
      const Index x0 = std::max<Index>(x - 1, 0), x1 = std::min<Index>(x + 1, W - 1);
      bool all = true;
      for (Index v = y0; v <= y1 && all; ++v)
        for (Index u = x0; u <= x1; ++u)
          if (!(valid(b, 0, v, u) > T(0))) {
            all = false;
            break;
          }
      E(b, 0, y, x) = all ? T(1) : T(0);
    }
  }
  return TensorView<const T, 4>(E.data(), E.shape());
}

}  // namespace detail

/// L_r of eq. 21 over the batch: sum_x E(x) V(x) pe(x) / sum_x E(x) M(x), pe of photometric_error,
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
  ws.row_sums.resize(static_cast<std::size_t>(2 * B * H));
  detail::reserve_rows(ws, W);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    T* pe = detail::thread_row(ws, W);
    detail::photometric_row(in.target, in.synthesized, S, b, y, opt.photometric, gamma, pe);
    double sw = 0, sm = 0;
    for (Index x = 0; x < W; ++x) {
      if (photometric_map.defined()) photometric_map(b, 0, y, x) = pe[x];
      if (E.defined() && E(b, 0, y, x) == T(0)) continue;
      const T w = in.weight(b, 0, y, x);
      if (w != T(0)) sw += double(w) * double(pe[x]);
      sm += double(in.valid(b, 0, y, x));
    }
    ws.row_sums[static_cast<std::size_t>(2 * r)] = sw;
    ws.row_sums[static_cast<std::size_t>(2 * r + 1)] = sm;
  }
  double tot[2];
  detail::sum_rows(ws.row_sums, 0, B * H, 2, tot);
  return tot[1] > 0 ? tot[0] / tot[1] : 0.0;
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
  const T scale = static_cast<T>(double(grad_loss) / total);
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
  const T gamma = static_cast<T>(opt.ssim_gamma);
  detail::reserve_rows(ws, W);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    T* pe = detail::thread_row(ws, W);
    detail::photometric_row(in.target, in.synthesized, S, b, y, opt.photometric, gamma, pe);
    for (Index x = 0; x < W; ++x) grad_in.weight(b, 0, y, x) = counts(b, y, x) ? scale * pe[x] : T(0);
  }
}

// ---------------------------------------------------------------------------------------------
// Depth inconsistency (eqs. 17-18) and L_g (eq. 22)

namespace detail {


}  // namespace detail


/// L_g of eq. 22 over the batch: sum_x M(x) D^diff(x) / sum_x M(x), both (B, 1, H, W); 0 when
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
  ws.row_sums.resize(static_cast<std::size_t>(2 * B * H));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    double sw = 0, sm = 0;
    for (Index x = 0; x < W; ++x) {
      const T m = mask(b, 0, y, x);
      if (m != T(0)) sw += double(m) * double(ddiff(b, 0, y, x));
      sm += double(m);
    }
    ws.row_sums[static_cast<std::size_t>(2 * r)] = sw;
    ws.row_sums[static_cast<std::size_t>(2 * r + 1)] = sm;
  }
  double tot[2];
  detail::sum_rows(ws.row_sums, 0, B * H, 2, tot);
  return tot[1] > 0 ? tot[0] / tot[1] : 0.0;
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
  const T scale = total > 0 ? static_cast<T>(double(grad_loss) / total) : T(0);
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    for (Index x = 0; x < W; ++x) {
      const T m = mask(b, 0, y, x);
      grad_ddiff(b, 0, y, x) = m != T(0) ? scale * m : T(0);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// L_s (eq. 23)

namespace detail {

/// exp(-mean_c |I(y, x) - I(y2, x2)|): the edge weight between a pixel and its left or upper
/// neighbour.
template <class T>
T edge_weight(const TensorView<const T, 4>& I, Index b, Index y, Index x, Index y2, Index x2, Index C) {
  using std::abs;
  using std::exp;
  T s = T(0);
  for (Index c = 0; c < C; ++c) s += abs(I(b, c, y, x) - I(b, c, y2, x2));
  return exp(-s / T(C));
}

template <class T>
std::array<Index, 4> check_smoothness_inputs(const char* fn, const TensorView<const T, 4>& depth,
                                             const TensorView<const T, 4>& image) {
  const auto dims = check_nonempty_image(fn, "image", image);
  check_shape(fn, "depth", depth, {dims[0], 1, dims[2], dims[3]});
  return dims;
}

/// Per image b: 1 / (mean(D_b) + 1e-7) (reference form) or 1 (paper form), into ws.totals[b].
template <class T>
void smoothness_scales(const TensorView<const T, 4>& depth, LossWorkspace<T>& ws, const Options& opt) {
  const Index B = depth.size(0), H = depth.size(2), W = depth.size(3);
  ws.totals.assign(static_cast<std::size_t>(B), 1.0);
  if (opt.smoothness != SmoothnessForm::reference) return;
  mask_sum(depth, ws.row_sums);  // per-row sums of D
  for (Index b = 0; b < B; ++b) {
    double s;
    sum_rows(ws.row_sums, b * H, H, 1, &s);
    ws.totals[static_cast<std::size_t>(b)] = 1.0 / (s / double(H * W) + kSmoothnessMeanEpsilon);
  }
}

}  // namespace detail

/// L_s of eq. 23 for depth D (B, 1, H, W) and image I (B, C, H, W). With the backward differences
/// dx D(y, x) = D(y, x) - D(y, x-1) (x >= 1), dy D(y, x) = D(y, x) - D(y-1, x) (y >= 1) and the
/// edge weights w_x = exp(-mean_c |dx I_c|), w_y = exp(-mean_c |dy I_c|), as a mean over the
/// B H W pixels (the first column has no dx term and the first row no dy term: "zeroed"):
///   paper:      sum (w_x dx D)^2 + (w_y dy D)^2                      / (B H W)
///   reference:  sum w_x |dx D'| + w_y |dy D'|,  D' = D / (mean(D) + 1e-7) per image,  / (B H W)
/// Selected by Options::smoothness. The image is data (no gradient).
template <class T>
double smoothness_loss(const TensorView<const T, 4>& depth, const TensorView<const T, 4>& image,
                       LossWorkspace<T>& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "smoothness_loss: T must be float or double");
  constexpr const char* fn = "smoothness_loss";
  const auto dims = detail::check_smoothness_inputs(fn, depth, image);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::smoothness_scales(depth, ws, opt);
  const bool paper = opt.smoothness == SmoothnessForm::paper;
  ws.row_sums.resize(static_cast<std::size_t>(B * H));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    using std::abs;
    const Index b = r / H, y = r % H;
    const T scale = static_cast<T>(ws.totals[static_cast<std::size_t>(b)]);
    double acc = 0;
    for (Index x = 0; x < W; ++x) {
      const T d = depth(b, 0, y, x);
      if (x > 0) {
        const T w = detail::edge_weight(image, b, y, x, y, x - 1, C);
        const T g = (d - depth(b, 0, y, x - 1)) * scale;
        acc += paper ? double(w * g) * double(w * g) : double(w * abs(g));
      }
      if (y > 0) {
        const T w = detail::edge_weight(image, b, y, x, y - 1, x, C);
        const T g = (d - depth(b, 0, y - 1, x)) * scale;
        acc += paper ? double(w * g) * double(w * g) : double(w * abs(g));
      }
    }
    ws.row_sums[static_cast<std::size_t>(r)] = acc;
  }
  double total;
  detail::sum_rows(ws.row_sums, 0, B * H, 1, &total);
  return total / double(B * H * W);
}

/// The backward of smoothness_loss: dL_s/dD (B, 1, H, W), including, in the reference form, the
/// gradient through the mean normalisation. |.| has gradient sign with sign(0) = 0.
template <class T>
void smoothness_loss_backward(const TensorView<const T, 4>& depth, const TensorView<const T, 4>& image, T grad_loss,
                              const TensorView<T, 4>& grad_depth, LossWorkspace<T>& ws, const Options& opt = {}) {
  static_assert(std::is_floating_point<T>::value, "smoothness_loss_backward: T must be float or double");
  constexpr const char* fn = "smoothness_loss_backward";
  const auto dims = detail::check_smoothness_inputs(fn, depth, image);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  detail::check_optional_shape(fn, "grad_depth", grad_depth, {B, 1, H, W});
  if (!grad_depth.defined()) return;
  detail::smoothness_scales(depth, ws, opt);
  const bool paper = opt.smoothness == SmoothnessForm::paper;
  // 1. Edge weights, computed once: wx(y, x) between (y, x) and (y, x-1), wy between (y, x), (y-1, x).
  const Index n = B * H * W;
  ws.edge.resize(static_cast<std::size_t>(2 * n));
  T* const wx = ws.edge.data();
  T* const wy = wx + n;
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    for (Index x = 0; x < W; ++x) {
      wx[r * W + x] = x > 0 ? detail::edge_weight(image, b, y, x, y, x - 1, C) : T(0);
      wy[r * W + x] = y > 0 ? detail::edge_weight(image, b, y, x, y - 1, x, C) : T(0);
    }
  }
  // 2. The gradient with respect to D' (reference) or D (paper), gathered per pixel from the (up to)
  // four differences it takes part in; in the reference form also sum_x dL/dD' D per row.
  const T inv_n = static_cast<T>(double(grad_loss) / double(n));
  ws.row_sums.resize(static_cast<std::size_t>(B * H));
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    const T scale = static_cast<T>(ws.totals[static_cast<std::size_t>(b)]);
    double acc = 0;
    for (Index x = 0; x < W; ++x) {
      const Index i = r * W + x;
      const T d = depth(b, 0, y, x);
      // term(w, diff): d/d(diff) of the pixel's contribution, diff = (later - earlier) * scale
      const auto term = [&](T w, T diff) {
        return paper ? T(2) * w * w * diff : w * detail::sign(diff);
      };
      T g = T(0);
      if (x > 0) g += term(wx[i], (d - depth(b, 0, y, x - 1)) * scale);
      if (x + 1 < W) g -= term(wx[i + 1], (depth(b, 0, y, x + 1) - d) * scale);
      if (y > 0) g += term(wy[i], (d - depth(b, 0, y - 1, x)) * scale);
      if (y + 1 < H) g -= term(wy[i + W], (depth(b, 0, y + 1, x) - d) * scale);
      g *= inv_n;  // dL/dD' (reference) or dL/dD (paper, scale = 1)
      grad_depth(b, 0, y, x) = g;
      if (!paper) acc += double(g) * double(d);
    }
    ws.row_sums[static_cast<std::size_t>(r)] = acc;
  }
  if (paper) return;
  // 3. D' = D s, s = 1 / (mean(D) + eps):  dL/dD = s dL/dD' - s^2 sum(dL/dD' D) / (H W).
  ws.totals.resize(static_cast<std::size_t>(2 * B));  // [0, B): s, [B, 2B): the constant term
  for (Index b = 0; b < B; ++b) {
    double sum;
    detail::sum_rows(ws.row_sums, b * H, H, 1, &sum);
    const double s = ws.totals[static_cast<std::size_t>(b)];
    ws.totals[static_cast<std::size_t>(B + b)] = -s * s * sum / double(H * W);
  }
  INSTA_DM_OMP(parallel for schedule(static))
  for (Index r = 0; r < B * H; ++r) {
    const Index b = r / H, y = r % H;
    const T s = static_cast<T>(ws.totals[static_cast<std::size_t>(b)]);
    const T c = static_cast<T>(ws.totals[static_cast<std::size_t>(B + b)]);
    for (Index x = 0; x < W; ++x) grad_depth(b, 0, y, x) = s * grad_depth(b, 0, y, x) + c;
  }
}

// ---------------------------------------------------------------------------------------------
// L_t (eq. 24)

template <class T>
struct TranslationPriorInputs {
  TensorView<const T, 3> translation;   ///< t^k, the predicted object translations, (B, N, 3)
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
  for (Index b = 0; b < B; ++b) {
    Matrix3<T> K;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(i, j) = in.K(b, i, j);
    const std::string name = "K[" + std::to_string(b) + "]";
    check_intrinsics(K, fn, name.c_str());
    for (Index k = 0; k < N; ++k)
      for (int j = 0; j < 3; ++j) {
        using std::isfinite;
        if (!isfinite(in.translation(b, k, j))) {
          std::ostringstream os;
          os << "argument 'translation' must be finite, got translation[" << b << "][" << k << "][" << j
             << "] = " << in.translation(b, k, j);
          fail(fn, os.str());
        }
      }
  }
  return {B, N, H, W};
}

/// Per instance: the mask-weighted sums (sum M, sum M D x, sum M D y, sum M D) of the target and the
/// warped frame, into ws.totals as (B, N, 8); then t_p = K^-1 s_t / S_t - K^-1 s_w / S_w into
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
    Matrix3<double> K;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(i, j) = double(in.K(b, i, j));
    const Matrix3<double> K_inv = intrinsics_inverse(K);
    for (Index k = 0; k < N; ++k) {
      const double* s = tot + 8 * k;
      if (!(s[0] > 0 && s[4] > 0)) continue;
      valid[static_cast<std::size_t>(b * N + k)] = 1;
      const Vector3<double> t_mean = K_inv * Vector3<double>(s[1], s[2], s[3]) / s[0];
      const Vector3<double> w_mean = K_inv * Vector3<double>(s[5], s[6], s[7]) / s[4];
      for (int j = 0; j < 3; ++j) prior[static_cast<std::size_t>((b * N + k) * 3 + j)] = t_mean(j) - w_mean(j);
    }
  }
}

}  // namespace detail

/// L_t of eq. 24, summed over the images of the batch: sum_b sum_k |t^k - t_p^k|_1 over the valid
/// instances, with t_p^k = mean_{M_t^k} X_t - mean_{M_fw^k} X_fw, X = D K^-1 [u, v, 1]^T
/// (back-projection; means weighted by the masks). An instance is valid when both its masks have a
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
/// both depth maps: dL/dD_t(x) = sum_k M_t^k(x) / S_t^k (dL/dt_p^k . K^-1 [u, v, 1]), and minus the
/// same with the warped masks for the warped depth.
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
  // Per instance: r_t = K^-T dL/dt_p / S_t and r_w = -K^-T dL/dt_p / S_w, so that
  // dL/dD_t(x) = sum_k M_t^k(x) r_t^k . [u, v, 1] and likewise for the warped depth.
  std::vector<double> coef(static_cast<std::size_t>(B * N * 6), 0.0);
  for (Index b = 0; b < B; ++b) {
    Matrix3<double> K;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(i, j) = double(in.K(b, i, j));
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
        coef[i * 6 + static_cast<std::size_t>(j)] = r(j) / s[0];
        coef[i * 6 + 3 + static_cast<std::size_t>(j)] = -r(j) / s[4];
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

// ---------------------------------------------------------------------------------------------
// L_h (eq. 25)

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
  for (Index b = 0; b < B; ++b) {
    Matrix3<T> K;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(i, j) = in.K(b, i, j);
    const std::string name = "K[" + std::to_string(b) + "]";
    check_intrinsics(K, fn, name.c_str());
  }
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

/// L_h of eq. 25 in the reference's per-instance form, averaged over the valid instances of the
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
