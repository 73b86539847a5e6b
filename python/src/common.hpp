// python/src/common.hpp: what the translation units of the extension `insta_dm._insta_dm` share:
// messages, the options of a call, numpy arrays -> TensorViews, outputs, and `Arrays`, the one
// wrapper for the array -> dtype dispatch -> view -> library call pattern of every binding.
//
// Arrays. Every array argument is read in place (no copy) through a TensorView built from the
// numpy array's pointer, shape and strides (bytes -> elements): C-contiguous, sliced, transposed,
// negative-stride and broadcast (stride 0) float32 / float64 arrays all work. The dtype of the
// first array argument (the "primary" one, e.g. `image`) fixes the scalar type of the call; every
// other float array must have the same dtype. Rejected with ValueError: other dtypes, non-native
// byte order, strides that are not a multiple of the item size, misaligned data, a wrong number of
// dimensions. Python lists and scalars (not arrays) are converted to the call's dtype (a copy is
// unavoidable there). Anything with __array__ (a CPU torch tensor) is viewed through numpy.
// Outputs are new C-contiguous numpy arrays of the call's dtype (source_index: int32).
//
// Options. Every function takes `preset="paper"` (insta_dm::Options::paper()) or
// `preset="reference"` (the released code's conventions), or `options=insta_dm.Options(...)`, plus
// keyword overrides of single fields (padding="border", min_depth=1e-3, upsample=3 (alias alpha),
// splat_rounding="truncate", forward_image="inverse_resample", detach_forward_warp=True (alias
// detach), mask_rounding="round", object_motion="translation_only", photometric="reference",
// ssim_gamma=0.85, smoothness="reference", ...). A keyword whose value is None is ignored.
//
// Errors. std::invalid_argument from the library surfaces as ValueError with the library's message
// (an exception translator, module.cpp); argument errors found here are ValueError too; unknown
// keywords are TypeError, as in Python.
//
// Threads. The GIL is released around every library call. Workspaces are thread_local and reused
// across calls. insta_dm.set_num_threads(n) sets the OpenMP threads of the library's loops.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <initializer_list>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>
#include <type_traits>
#include <utility>
#include <vector>

#include <insta_dm/options.hpp>
#include <insta_dm/tensor.hpp>

namespace py = pybind11;

namespace insta_dm::python {

using namespace py::literals;

// ---------------------------------------------------------------------------------------------
// The binders, one per translation unit (module.cpp calls them in this order).

void bind_options(py::module_& m);    // options.cpp: Options, options(), threads
void bind_geometry(py::module_& m);   // geometry.cpp: poses, rotations, intrinsics
void bind_warp(py::module_& m);       // warp.cpp: inverse and forward warp (eq. 2-4)
void bind_synthesis(py::module_& m);  // synthesis.cpp: masks, instance-wise reconstruction, InstanceBatch
void bind_objective(py::module_& m);  // objective.cpp: InstanceWiseSynthesis, Objective
void bind_training_objective(py::module_& m);  // training_objective.cpp: TrainingObjective
void bind_losses(py::module_& m);     // losses.cpp: SSIM and the loss terms (eq. 19-23)
void bind_eval(py::module_& m);       // eval.cpp: the submodule evaluation (depth metrics, odometry)
void bind_tracking(py::module_& m);   // tracking.cpp: auto-annotation, RLE, MOTS measures (submodule)

// ---------------------------------------------------------------------------------------------
// Messages

template <class... A>
std::string cat(const A&... a) {
  std::ostringstream os;
  (os << ... << a);
  return os.str();
}

[[noreturn]] void value_error(const char* fn, const std::string& msg);

std::string shape_of(const py::array& a);

// ---------------------------------------------------------------------------------------------
// Options (options.cpp)

/// The options of a call: `options` (an insta_dm.Options) if given, else the preset, then the
/// keyword overrides (None values skipped). Unknown keywords raise TypeError.
Options make_options(const char* fn, const std::string& preset, const py::object& options, const py::kwargs& kw);

double double_from(py::handle v, const char* fn, const char* what);
int int_from(py::handle v, const char* fn, const char* what);
IntrinsicsConvention intrinsics_from(py::handle v, const char* fn, const char* what);
MaskRounding mask_rounding_from(py::handle v, const char* fn, const char* what);

// ---------------------------------------------------------------------------------------------
// Arrays (common.cpp)

enum class DType { f32, f64 };

py::object numpy();

/// The array of the primary argument; its dtype is the call's.
py::array primary_array(const char* fn, const char* name, py::handle obj, DType& dtype);

/// A float array argument of the call's dtype. Lists and scalars are converted to it; arrays (and
/// array-likes) must have it already.
py::array float_array(const char* fn, const char* name, py::handle obj, DType dtype);

std::optional<py::array> optional_array(const char* fn, const char* name, py::handle obj, DType dtype);

py::array int32_array(const char* fn, const char* name, py::handle obj);

template <class F>
auto dispatch(DType d, F&& f) {
  if (d == DType::f32) return f(float{});
  return f(double{});
}

// The layouts of the messages.
inline constexpr const char* kBCHW = "(B, C, H, W)";
inline constexpr const char* kB1HW = "(B, 1, H, W)";
inline constexpr const char* kBNHW = "(B, N, H, W)";
inline constexpr const char* kB6 = "(B, 6)";

/// Element strides and shape of `a`, checked: ndim == N, strides multiples of sizeof(T), aligned.
template <class T, int N>
void layout(const py::array& a, const char* fn, const char* name, const char* dims, std::array<Index, N>& shape,
            std::array<Index, N>& strides) {
  if (a.ndim() != N)
    value_error(fn, cat("argument '", name, "' must have ", N, " dimensions ", dims, ", got shape ", shape_of(a)));
  const auto itemsize = static_cast<py::ssize_t>(sizeof(T));
  for (int d = 0; d < N; ++d) {
    shape[d] = static_cast<Index>(a.shape(d));
    const py::ssize_t s = a.strides(d);
    if (s % itemsize != 0)
      value_error(fn, cat("argument '", name, "' has a stride of ", s, " bytes in dimension ", d,
                          ", not a multiple of its item size ", itemsize));
    strides[d] = static_cast<Index>(s / itemsize);
  }
  if (reinterpret_cast<std::uintptr_t>(a.data()) % alignof(T) != 0)
    value_error(fn, cat("argument '", name, "' is not aligned to its item size"));
}

template <class T, int N>
TensorView<const T, N> view(const py::array& a, const char* fn, const char* name, const char* dims) {
  std::array<Index, N> shape{}, strides{};
  layout<T, N>(a, fn, name, dims, shape, strides);
  return TensorView<const T, N>(static_cast<const T*>(a.data()), shape, strides);
}

template <class T, int N>
TensorView<const T, N> view(const std::optional<py::array>& a, const char* fn, const char* name, const char* dims) {
  return a ? view<T, N>(*a, fn, name, dims) : TensorView<const T, N>();
}

/// A writable view (for in-place operations).
template <class T, int N>
TensorView<T, N> mutable_view(const py::array& a, const char* fn, const char* name, const char* dims) {
  if (!a.writeable()) value_error(fn, cat("argument '", name, "' must be writeable"));
  std::array<Index, N> shape{}, strides{};
  layout<T, N>(a, fn, name, dims, shape, strides);
  return TensorView<T, N>(static_cast<T*>(const_cast<void*>(a.data())), shape, strides);
}

/// K as (B, 3, 3): a (3, 3) array is broadcast over the batch with a zero batch stride (no copy).
template <class T>
TensorView<const T, 3> intrinsics_view(const py::array& a, Index B, const char* fn, const char* name = "K") {
  if (a.ndim() == 2) {
    const auto K2 = view<T, 2>(a, fn, name, "(3, 3) or (B, 3, 3)");
    return TensorView<const T, 3>(K2.data(), {B, K2.size(0), K2.size(1)}, {0, K2.stride(0), K2.stride(1)});
  }
  return view<T, 3>(a, fn, name, "(3, 3) or (B, 3, 3)");
}

/// A view that the library writes through but that only reads here (the forward's outputs given
/// back to a backward).
template <class T, int N>
TensorView<T, N> unconst(const TensorView<const T, N>& v) {
  return TensorView<T, N>(const_cast<T*>(v.data()), v.shape(), v.strides());
}

/// A new C-contiguous output array and its view.
template <class T, int N>
struct Output {
  py::array_t<T> array;
  TensorView<T, N> view;
  Output() = default;
  explicit Output(const std::array<Index, N>& shape) {
    std::vector<py::ssize_t> sh(shape.begin(), shape.end());
    for (auto& s : sh) s = std::max<py::ssize_t>(s, 0);
    array = py::array_t<T>(sh);
    std::array<Index, N> clamped{};
    for (int d = 0; d < N; ++d) clamped[d] = static_cast<Index>(sh[static_cast<std::size_t>(d)]);
    view = TensorView<T, N>(array.mutable_data(), clamped);
  }
  py::object object() const { return view.defined() ? py::object(array) : py::object(py::none()); }
};

/// A new array holding a copy of a library-owned tensor (an engine's intermediates).
template <class U, int N>
py::array copy_array(const Tensor<U, N>& t) {
  Output<U, N> out(t.shape());
  std::copy(t.data(), t.data() + t.numel(), out.array.mutable_data());
  return out.array;
}

/// The intermediates of one direction of an InstanceWiseSynthesis (stage A) and, when `evaluated`,
/// its stage-B results, copied out.
template <class Direction>
py::dict direction_dict(const Direction& D, bool evaluated) {
  py::dict out;
  out["background"] = copy_array(D.background);
  out["warped_image"] = copy_array(D.warped_image);
  out["warped_depth"] = copy_array(D.warped_depth);
  out["warped_valid"] = copy_array(D.warped_valid);
  out["warped_masks"] = copy_array(D.warped_masks);
  out["source_index"] = copy_array(D.source_index);
  if (evaluated) {
    out["reconstruction"] = copy_array(D.reconstruction);
    out["valid_mask"] = copy_array(D.valid_mask);
    out["inconsistency"] = copy_array(D.inconsistency);
    out["weight"] = copy_array(D.weight);
    out["propagated_masks"] = copy_array(D.propagated_masks);
  }
  return out;
}

/// An output that is only allocated when `wanted`.
template <class T, int N>
Output<T, N> maybe_output(bool wanted, const std::array<Index, N>& shape) {
  return wanted ? Output<T, N>(shape) : Output<T, N>();
}

template <class T, int N>
std::array<Index, N> shape_or_empty(const TensorView<const T, N>& v) {
  if (v.defined()) return v.shape();
  std::array<Index, N> s{};
  return s;
}

/// (B, 1, H, W) for a (B, C, H, W) shape.
inline std::array<Index, 4> one_channel(const std::array<Index, 4>& s) { return {s[0], 1, s[2], s[3]}; }

/// Runs f (a library call) with the GIL released.
template <class F>
decltype(auto) released(F&& f) {
  py::gil_scoped_release nogil;
  return f();
}

/// Runs f (a library call, usually with the GIL released inside) and renames the library's argument
/// names in its error message to the Python ones, e.g. {"'ref_map'", "'ref_depth'"}.
template <class F>
void renaming_errors(std::initializer_list<std::pair<const char*, const char*>> names, F&& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    std::string msg = e.what();
    for (const auto& [from, to] : names)
      for (std::size_t at = msg.find(from); at != std::string::npos; at = msg.find(from, at + std::strlen(to)))
        msg.replace(at, std::strlen(from), to);
    throw py::value_error(msg);
  }
}

// ---------------------------------------------------------------------------------------------
// The one wrapper: array arguments -> dtype dispatch -> views -> the call.
//
//   const Arrays a(fn, In<4>{"image", image, kBCHW}, Opt<4>{"mask", mask, kB1HW}, Intrinsics{K});
//   return a.call([&](auto tag, const auto& image_v, const auto& mask_v, const auto& K_v) { ... });
//
// The constructor converts every argument in order (the first fixes the call's dtype, the others
// must have it); call() dispatches on that dtype, views every argument in order (the same checks
// and messages as view<T, N>) and calls f(T{}, views...).

template <int N>
struct In {  // a float array of rank N, viewed as TensorView<const T, N>
  const char* name;
  py::handle obj;
  const char* dims;
};
template <int N>
struct Opt {  // the same, or None: an undefined view
  const char* name;
  py::handle obj;
  const char* dims;
};
struct Intrinsics {  // K, (3, 3) (broadcast) or (B, 3, 3), with B the batch of argument batch_of
  py::handle obj;
  std::size_t batch_of = 0;
};
template <int N>
struct Int32 {  // an int32 array of rank N, viewed as TensorView<const std::int32_t, N>
  const char* name;
  py::handle obj;
  const char* dims;
};
struct Raw {  // a float array of the call's dtype, passed on as the py::array
  const char* name;
  py::handle obj;
};

namespace detail {
template <class S>
const char* name_of(const S& s) {
  if constexpr (std::is_same_v<S, Intrinsics>)
    return "K";
  else
    return s.name;
}
template <class S>
constexpr bool is_opt = false;
template <int N>
constexpr bool is_opt<Opt<N>> = true;
template <class S>
constexpr bool is_int32 = false;
template <int N>
constexpr bool is_int32<Int32<N>> = true;
}  // namespace detail

template <class... S>
class Arrays {
 public:
  static_assert(sizeof...(S) >= 1, "Arrays: at least the primary argument");
  static constexpr std::size_t n = sizeof...(S);

  Arrays(const char* fn, S... specs) : fn_(fn), specs_(specs...) { convert(std::index_sequence_for<S...>{}); }

  DType dtype() const { return dtype_; }

  template <class F>
  decltype(auto) call(F&& f) const {
    return dispatch(dtype_, [&](auto tag) { return apply<decltype(tag)>(f, std::index_sequence_for<S...>{}); });
  }

 private:
  template <std::size_t... I>
  void convert(std::index_sequence<I...>) {
    (convert_one<I>(std::get<I>(specs_)), ...);
  }

  template <std::size_t I, class Spec>
  void convert_one(const Spec& s) {
    const char* name = detail::name_of(s);
    if constexpr (I == 0) {
      static_assert(!detail::is_opt<Spec> && !detail::is_int32<Spec>, "Arrays: the primary argument is a float array");
      arrays_[I] = primary_array(fn_, name, s.obj, dtype_);
    } else if constexpr (detail::is_opt<Spec>) {
      arrays_[I] = optional_array(fn_, name, s.obj, dtype_);
    } else if constexpr (detail::is_int32<Spec>) {
      arrays_[I] = int32_array(fn_, name, s.obj);
    } else {
      arrays_[I] = float_array(fn_, name, s.obj, dtype_);
    }
  }

  template <class T, int N>
  TensorView<const T, N> make(const In<N>& s, const std::optional<py::array>& a, const std::array<Index, n>&) const {
    return view<T, N>(*a, fn_, s.name, s.dims);
  }
  template <class T, int N>
  TensorView<const T, N> make(const Opt<N>& s, const std::optional<py::array>& a, const std::array<Index, n>&) const {
    return view<T, N>(a, fn_, s.name, s.dims);
  }
  template <class T, int N>
  TensorView<const std::int32_t, N> make(const Int32<N>& s, const std::optional<py::array>& a,
                                         const std::array<Index, n>&) const {
    return view<std::int32_t, N>(*a, fn_, s.name, s.dims);
  }
  template <class T>
  TensorView<const T, 3> make(const Intrinsics& s, const std::optional<py::array>& a,
                              const std::array<Index, n>& batch) const {
    return intrinsics_view<T>(*a, batch[s.batch_of], fn_);
  }
  template <class T>
  py::array make(const Raw&, const std::optional<py::array>& a, const std::array<Index, n>&) const {
    return *a;
  }

  template <class V>
  static Index batch_of(const V& v) {
    if constexpr (std::is_same_v<V, py::array>)
      return v.ndim() > 0 ? static_cast<Index>(v.shape(0)) : 0;
    else
      return v.defined() ? v.size(0) : 0;
  }

  template <class T, class F, std::size_t... I>
  decltype(auto) apply(F& f, std::index_sequence<I...>) const {
    std::tuple<decltype(make<T>(std::get<I>(specs_), arrays_[I], std::declval<const std::array<Index, n>&>()))...>
        views;
    std::array<Index, n> batch{};
    // In order (a fold over the comma operator): the checks and their messages come argument by argument.
    ((std::get<I>(views) = make<T>(std::get<I>(specs_), arrays_[I], batch), batch[I] = batch_of(std::get<I>(views))),
     ...);
    return f(T{}, std::get<I>(views)...);
  }

  const char* fn_;
  std::tuple<S...> specs_;
  std::array<std::optional<py::array>, n> arrays_;
  DType dtype_ = DType::f32;
};

namespace detail {
template <class S, std::size_t First, class Tuple, std::size_t... I>
S as(const Tuple& t, std::index_sequence<I...>) {
  return S{std::get<First + I>(t)...};
}
}  // namespace detail

/// Views First .. First + Count - 1 of a pack, as the library's aggregate of them (its inputs or
/// gradients struct): as<InverseWarpInputs<T>, 0, 5>(views...).
template <class S, std::size_t First, std::size_t Count, class... V>
S as(const V&... v) {
  return detail::as<S, First>(std::forward_as_tuple(v...), std::make_index_sequence<Count>{});
}

}  // namespace insta_dm::python
