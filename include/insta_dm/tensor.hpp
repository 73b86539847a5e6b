// insta_dm/tensor.hpp: non-owning strided views over image batches, and a small owning tensor.
//
// Every dense operation of insta_dm reads and writes through TensorView<T, N>: a pointer, a shape
// and strides in elements, exactly what a torch tensor (`t.data_ptr()`, `t.sizes()`,
// `t.strides()`) or a numpy array (`a.ctypes.data`, `a.shape`, `a.strides / itemsize`) carries.
// So the same code runs over torch, numpy and std::vector storage without copies, and a slice
// (`x[:, 1:2]`) is just another view. Layouts: docs/conventions.md, "Data layouts".
#pragma once

#include <array>
#include <cstddef>
#include <sstream>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

namespace insta_dm {

using Index = std::ptrdiff_t;

template <class T, int N>
class TensorView {
  static_assert(N >= 1, "TensorView needs rank >= 1");

 public:
  using element_type = T;
  using value_type = std::remove_const_t<T>;
  static constexpr int rank = N;

  /// An undefined view: optional arguments and outputs use it to mean "not given". (A defined view
  /// may be empty: an extent of 0, possibly with a null data pointer.)
  TensorView() { shape_.fill(-1); }

  /// A view with explicit strides (in elements, may be any sign or zero for broadcasting reads).
  TensorView(T* data, const std::array<Index, N>& shape, const std::array<Index, N>& strides)
      : data_(data), shape_(shape), strides_(strides) {}

  /// A contiguous row-major (C-order) view.
  TensorView(T* data, const std::array<Index, N>& shape) : data_(data), shape_(shape) {
    Index s = 1;
    for (int d = N - 1; d >= 0; --d) {
      strides_[d] = s;
      s *= shape_[d];
    }
  }

  /// Mutable views convert to const views.
  template <class U, class = std::enable_if_t<std::is_same<const U, T>::value && !std::is_const<U>::value>>
  TensorView(const TensorView<U, N>& other)  // NOLINT: implicit by design
      : data_(other.data()), shape_(other.shape()), strides_(other.strides()) {}

  bool defined() const { return shape_[0] >= 0; }
  T* data() const { return data_; }
  const std::array<Index, N>& shape() const { return shape_; }
  const std::array<Index, N>& strides() const { return strides_; }
  Index size(int d) const { return shape_[d]; }
  Index stride(int d) const { return strides_[d]; }
  Index numel() const {
    if (!defined()) return 0;
    Index n = 1;
    for (Index s : shape_) n *= s;
    return n;
  }

  bool is_contiguous() const {
    Index s = 1;
    for (int d = N - 1; d >= 0; --d) {
      if (shape_[d] != 1 && strides_[d] != s) return false;
      s *= shape_[d];
    }
    return true;
  }

  template <class... I>
  T& operator()(I... i) const {
    static_assert(sizeof...(I) == N, "TensorView: wrong number of indices");
    return data_[offset(std::make_index_sequence<N>{}, i...)];
  }

  /// The sub-view at index i of the first dimension (rank N-1).
  template <int M = N, class = std::enable_if_t<(M > 1)>>
  TensorView<T, N - 1> operator[](Index i) const {
    std::array<Index, N - 1> sh{}, st{};
    for (int d = 1; d < N; ++d) {
      sh[d - 1] = shape_[d];
      st[d - 1] = strides_[d];
    }
    return TensorView<T, N - 1>(data_ + i * strides_[0], sh, st);
  }

 private:
  template <std::size_t... D, class... I>
  Index offset(std::index_sequence<D...>, I... i) const {
    return ((static_cast<Index>(i) * strides_[D]) + ...);  // unrolled: one multiply-add per index
  }

  T* data_ = nullptr;
  std::array<Index, N> shape_{};
  std::array<Index, N> strides_{};
};

template <class T>
using ImageBatchView = TensorView<T, 4>;  // (B, C, H, W)

/// "(4, 3, 256, 832)"
template <std::size_t N>
std::string shape_string(const std::array<Index, N>& shape) {
  std::ostringstream os;
  os << '(';
  for (std::size_t d = 0; d < N; ++d) os << (d ? ", " : "") << shape[d];
  os << ')';
  return os.str();
}

/// A small owning, contiguous, zero-initialised tensor; `view()` gives the TensorView.
template <class T, int N>
class Tensor {
 public:
  Tensor() = default;
  explicit Tensor(const std::array<Index, N>& shape, T value = T(0)) : shape_(shape) {
    Index n = 1;
    for (Index s : shape) {
      if (s < 0) throw std::invalid_argument("Tensor: negative extent in shape " + shape_string(shape));
      n *= s;
    }
    data_.assign(static_cast<std::size_t>(n), value);
  }
  TensorView<T, N> view() { return TensorView<T, N>(data_.data(), shape_); }
  TensorView<const T, N> view() const { return TensorView<const T, N>(data_.data(), shape_); }
  TensorView<const T, N> cview() const { return view(); }
  T* data() { return data_.data(); }
  const T* data() const { return data_.data(); }
  const std::array<Index, N>& shape() const { return shape_; }
  Index numel() const { return static_cast<Index>(data_.size()); }
  template <class... I>
  T& operator()(I... i) {
    return view()(i...);
  }
  template <class... I>
  const T& operator()(I... i) const {
    return view()(i...);
  }
  std::vector<T>& storage() { return data_; }
  const std::vector<T>& storage() const { return data_; }

 private:
  std::array<Index, N> shape_{};
  std::vector<T> data_;
};

}  // namespace insta_dm
