// Fuzz target: the dense entry points (inverse and forward warp, SSIM, depth inconsistency, the
// mask operations, bilinear sampling), forward and backward, in float or double. The input decodes
// to the operation, the shapes (an empty batch included), the options, the strides of every input
// view (contiguous, permuted, padded, reversed or broadcast) and the values (moderate numbers, raw
// bit patterns, NaN, infinities). Every input buffer is sized exactly to the elements its view
// reaches, so AddressSanitizer sees any read outside it.
#include <array>
#include <cstdint>
#include <memory>
#include <numeric>
#include <vector>

#include <insta_dm/depth_inconsistency.hpp>
#include <insta_dm/forward_warp.hpp>
#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/masks.hpp>
#include <insta_dm/sampling.hpp>
#include <insta_dm/ssim.hpp>

#include "fuzz_common.hpp"

namespace {

using insta_dm::Index;
using insta_dm::Options;
using insta_dm::Tensor;
using insta_dm::TensorView;
using insta_dm_fuzz::Reader;

/// What values an input holds.
enum class Fill { any, positive, unit, intrinsics };

/// Owns the buffers of the inputs of one run.
template <class T>
struct Inputs {
  std::vector<std::unique_ptr<std::vector<T>>> buffers;

  template <int N>
  TensorView<const T, N> make(Reader& r, const std::array<Index, N>& shape, Fill fill) {
    // Strides: contiguous in a random dimension order, then padded, reversed or broadcast.
    std::array<int, N> order;
    std::iota(order.begin(), order.end(), 0);
    const std::uint8_t layout = r.byte();
    if (layout & 1)
      for (int i = N - 1; i > 0; --i) std::swap(order[i], order[r.range(0, i)]);
    std::array<Index, N> strides{};
    Index s = 1;
    for (int i = N - 1; i >= 0; --i) {
      const int d = order[i];
      strides[d] = s;
      s *= std::max<Index>(shape[d], 1) + ((layout & 2) ? r.range(0, 2) : 0);
    }
    if (layout & 4) strides[r.range(0, N - 1)] *= -1;
    if (layout & 8) {
      const int d = static_cast<int>(r.range(0, N - 1));
      strides[d] = 0;  // broadcast: a read-only view may repeat elements
    }
    Index lo = 0, hi = 0, numel = 1;
    for (int d = 0; d < N; ++d) {
      numel *= shape[d];
      if (shape[d] > 0) (strides[d] < 0 ? lo : hi) += (shape[d] - 1) * strides[d];
    }
    auto buf = std::make_unique<std::vector<T>>(static_cast<std::size_t>(numel > 0 ? hi - lo + 1 : 0));
    for (std::size_t i = 0; i < buf->size(); ++i) {
      T v = r.value<T>();
      if (fill == Fill::positive && v == v) v = T(0.5) + std::abs(v);
      if (fill == Fill::unit && v == v) v = std::abs(v) < T(1) ? std::abs(v) : (v > T(0) ? T(1) : T(0));  // masks: [0, 1]
      (*buf)[i] = v;
    }
    if (fill == Fill::intrinsics && numel > 0 && !r.flag()) {  // mostly a valid K, perturbed
      for (Index b = 0; b < shape[0]; ++b) {
        const T k[9] = {T(8) + r.value<T>(), T(0), T(4) + r.value<T>(), T(0), T(8) + r.value<T>(), T(4) + r.value<T>(),
                        T(0),                T(0), T(1)};
        for (int i = 0; i < 9; ++i) (*buf)[static_cast<std::size_t>(b * strides[0] - lo + (i / 3) * strides[1] + (i % 3) * strides[2])] = k[i];
      }
    }
    const T* base = buf->empty() ? nullptr : buf->data() - lo;
    buffers.push_back(std::move(buf));
    return TensorView<const T, N>(base, shape, strides);
  }
};

Options decode_options(Reader& r) {
  Options o = r.flag() ? Options::reference() : Options::paper();
  const std::uint8_t bits = r.byte();
  if (bits & 1) o.intrinsics = insta_dm::IntrinsicsConvention::reference;
  if (bits & 2) o.padding = insta_dm::Padding::border;
  if (bits & 4) o.splat_rounding = insta_dm::SplatRounding::truncate;
  if (bits & 8) o.forward_image = insta_dm::ForwardImageMode::inverse_resample;
  if (bits & 16) o.mask_rounding = insta_dm::MaskRounding::round;
  if (bits & 32) o.upsample = static_cast<int>(r.range(-1, 9));  // 1 .. 8 valid
  if (bits & 64) o.min_depth = r.value<double>();
  return o;
}

template <class T, int N>
Tensor<T, N> out_tensor(Reader& r, std::array<Index, N> shape) {
  if (r.byte() == 255) shape[static_cast<std::size_t>(r.range(0, N - 1))] += 1;  // sometimes a wrong shape
  return Tensor<T, N>(shape);
}

template <class T>
void run(Reader& r) {
  const int op = static_cast<int>(r.range(0, 5));
  const Index B = r.range(0, 2), C = r.range(1, 3), H = r.range(1, 9), W = r.range(1, 9), Nm = r.range(0, 3);
  const Options opt = decode_options(r);
  Inputs<T> in;
  using insta_dm_fuzz::expect_clean;
  switch (op) {
    case 0: {  // inverse warp
      insta_dm::InverseWarpInputs<T> iw;
      iw.image = in.template make<4>(r, {B, C, H, W}, Fill::any);
      iw.depth = in.template make<4>(r, {B, 1, H, W}, r.flag() ? Fill::positive : Fill::any);
      iw.pose = in.template make<2>(r, {B, 6}, Fill::any);
      iw.K = in.template make<3>(r, {B, 3, 3}, Fill::intrinsics);
      const bool ref = r.flag();
      if (ref) iw.ref_map = in.template make<4>(r, {B, 2, H, W}, Fill::any);
      Tensor<T, 4> warped = out_tensor<T, 4>(r, {B, C, H, W}), valid({B, 1, H, W}), zc({B, 1, H, W}), sref({B, 2, H, W});
      insta_dm::InverseWarpOutputs<T> out{warped.view(), valid.view(), zc.view(), ref ? sref.view() : TensorView<T, 4>()};
      expect_clean([&] { insta_dm::inverse_warp(iw, out, opt); });
      insta_dm::InverseWarpGradOutputs<T> go{in.template make<4>(r, {B, C, H, W}, Fill::any),
                                             in.template make<4>(r, {B, 1, H, W}, Fill::any),
                                             ref ? in.template make<4>(r, {B, 2, H, W}, Fill::any) : TensorView<const T, 4>()};
      Tensor<T, 4> gi({B, C, H, W}), gd({B, 1, H, W}), gr({B, 2, H, W});
      Tensor<T, 2> gp({B, 6});
      insta_dm::InverseWarpWorkspace ws;
      expect_clean([&] {
        insta_dm::inverse_warp_backward(iw, go, {gi.view(), gd.view(), gp.view(), ref ? gr.view() : TensorView<T, 4>()}, ws, opt);
      });
      break;
    }
    case 1: {  // forward warp
      insta_dm::ForwardWarpInputs<T> fw;
      fw.image = in.template make<4>(r, {B, C, H, W}, Fill::any);
      fw.depth = in.template make<4>(r, {B, 1, H, W}, r.flag() ? Fill::positive : Fill::any);
      fw.pose = in.template make<2>(r, {B, 6}, Fill::any);
      fw.K = in.template make<3>(r, {B, 3, 3}, Fill::intrinsics);
      if (Nm > 0) fw.masks = in.template make<4>(r, {B, Nm, H, W}, Fill::unit);
      Tensor<T, 4> warped = out_tensor<T, 4>(r, {B, C, H, W}), depth({B, 1, H, W}), valid({B, 1, H, W}), masks({B, Nm, H, W});
      Tensor<std::int32_t, 4> index({B, 1, H, W});
      insta_dm::ForwardWarpOutputs<T> out{warped.view(), depth.view(), valid.view(), Nm > 0 ? masks.view() : TensorView<T, 4>(),
                                          index.view()};
      insta_dm::ForwardWarpWorkspace<T> ws;
      bool ok = false;
      expect_clean([&] {
        insta_dm::forward_warp(fw, out, ws, opt);
        ok = true;
      });
      if (!ok) break;
      insta_dm::ForwardWarpGradOutputs<T> go{in.template make<4>(r, {B, C, H, W}, Fill::any),
                                             in.template make<4>(r, {B, 1, H, W}, Fill::any)};
      Tensor<T, 4> gi({B, C, H, W}), gd({B, 1, H, W});
      Tensor<T, 2> gp({B, 6});
      expect_clean([&] { insta_dm::forward_warp_backward(fw, out, go, {gi.view(), gd.view(), gp.view()}, ws, opt); });
      break;
    }
    case 2: {  // SSIM
      const auto x = in.template make<4>(r, {B, C, H, W}, Fill::any);
      const auto y = in.template make<4>(r, {B, C, H, W}, Fill::any);
      insta_dm::SsimConstants k;
      if (r.flag()) k.c1 = r.value<double>(), k.c2 = r.value<double>();
      Tensor<T, 4> out = out_tensor<T, 4>(r, {B, C, H, W}), gx({B, C, H, W}), gy({B, C, H, W});
      insta_dm::SsimWorkspace<T> ws;
      expect_clean([&] { insta_dm::ssim(x, y, out.view(), ws, k); });
      const auto g = in.template make<4>(r, {B, C, H, W}, Fill::any);
      expect_clean([&] { insta_dm::ssim_backward(x, y, g, gx.view(), gy.view(), ws, k); });
      break;
    }
    case 3: {  // depth inconsistency
      const auto a = in.template make<4>(r, {B, 1, H, W}, Fill::any);
      const auto b = in.template make<4>(r, {B, 1, H, W}, Fill::any);
      const auto m = r.flag() ? in.template make<4>(r, {B, 1, H, W}, Fill::unit) : TensorView<const T, 4>();
      Tensor<T, 4> out = out_tensor<T, 4>(r, {B, 1, H, W}), ga({B, 1, H, W}), gb({B, 1, H, W});
      expect_clean([&] { insta_dm::depth_inconsistency(a, b, m, out.view()); });
      const auto g = in.template make<4>(r, {B, 1, H, W}, Fill::any);
      expect_clean([&] { insta_dm::depth_inconsistency_backward(a, b, m, g, ga.view(), gb.view()); });
      break;
    }
    case 4: {  // masks
      const auto m1 = in.template make<4>(r, {B, Nm, H, W}, Fill::unit);
      const auto m2 = in.template make<4>(r, {B, r.range(0, 3), H, W}, Fill::any);
      const auto image = in.template make<4>(r, {B, C, H, W}, Fill::any);
      Tensor<T, 4> bg = out_tensor<T, 4>(r, {B, 1, H, W}), masked({B, C, H, W}), gimg({B, C, H, W});
      Tensor<T, 5> inst({B, Nm, C, H, W});
      expect_clean([&] { insta_dm::background_mask(m1, m2, bg.view()); });
      expect_clean([&] { insta_dm::apply_mask(image, bg.cview(), masked.view()); });
      expect_clean([&] { insta_dm::instance_images(image, m1, inst.view()); });
      expect_clean([&] { insta_dm::instance_images_backward(m1, inst.cview(), gimg.view()); });
      Tensor<T, 4> rm({B, Nm, H, W});
      for (Index i = 0; i < rm.numel(); ++i) rm.data()[i] = r.value<T>();
      expect_clean([&] { insta_dm::round_masks(rm.view(), opt.mask_rounding); });
      break;
    }
    default: {  // bilinear sampling of one point, value, derivative and adjoint
      const auto image = in.template make<3>(r, {C, H, W}, Fill::any);
      const T x = r.flag() ? r.value<T>() * T(W) : r.value<T>(), y = r.flag() ? r.value<T>() * T(H) : r.value<T>();
      std::vector<T> out(static_cast<std::size_t>(C)), dx(static_cast<std::size_t>(C)), dy(static_cast<std::size_t>(C));
      expect_clean([&] { insta_dm::bilinear_sample(image, x, y, opt.padding, out.data(), dx.data(), dy.data()); });
      Tensor<T, 3> grad({C, H, W});
      expect_clean([&] { insta_dm::bilinear_sample_adjoint(grad.view(), x, y, opt.padding, out.data()); });
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  Reader r(data, size);
  if (r.flag())
    run<float>(r);
  else
    run<double>(r);
  return 0;
}
