// examples/train/views.hpp: zero-copy insta_dm::TensorView over contiguous float32 CPU tensors.
#pragma once

#include <array>

#include <torch/torch.h>

#include <insta_dm/tensor.hpp>

namespace insta_dm::train {

/// The tensor's memory as a rank-N view (float32, any strides).
template <int N>
TensorView<float, N> view(const torch::Tensor& t) {
  TORCH_CHECK(t.dim() == N, "insta_dm op: expected a ", N, "-d tensor, got ", t.sizes());
  TORCH_CHECK(t.scalar_type() == torch::kFloat32, "insta_dm op: expected float32, got ", t.scalar_type());
  std::array<Index, N> sh{}, st{};
  for (int d = 0; d < N; ++d) {
    sh[d] = t.size(d);
    st[d] = t.stride(d);
  }
  return TensorView<float, N>(t.numel() > 0 ? t.data_ptr<float>() : nullptr, sh, st);
}

template <int N>
TensorView<const float, N> cview(const torch::Tensor& t) {
  return view<N>(t);
}

/// A defined upstream gradient as a contiguous view (kept alive by `keep`), or an undefined view.
template <int N>
TensorView<const float, N> grad_view(const torch::Tensor& g, torch::Tensor& keep) {
  if (!g.defined()) return {};
  keep = g.contiguous();
  return view<N>(keep);
}

/// Contiguous float32 data (no gradient history).
inline torch::Tensor prep(const torch::Tensor& t) { return t.detach().to(torch::kFloat32).contiguous(); }

}  // namespace insta_dm::train
