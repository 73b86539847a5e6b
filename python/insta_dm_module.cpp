// python/insta_dm_module.cpp: the pybind11 extension `insta_dm._insta_dm`, re-exported by the
// package `insta_dm` (python/insta_dm/__init__.py).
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
// (an exception translator); argument errors found here are ValueError too; unknown keywords are
// TypeError, as in Python.
//
// Threads. The GIL is released around every library call. Workspaces are thread_local and reused
// across calls. insta_dm.set_num_threads(n) sets the OpenMP threads of the library's loops.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <cstring>
#include <initializer_list>
#include <utility>
#include <memory>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include <insta_dm/forward_warp.hpp>
#include <insta_dm/insta_dm.hpp>
#include <insta_dm/instance_batch.hpp>
#include <insta_dm/instance_synthesis.hpp>
#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/losses.hpp>
#include <insta_dm/masks.hpp>
#include <insta_dm/objective.hpp>
#include <insta_dm/ssim.hpp>

namespace py = pybind11;
using namespace py::literals;

namespace insta_dm::python {
namespace {

// ---------------------------------------------------------------------------------------------
// Messages

template <class... A>
std::string cat(const A&... a) {
  std::ostringstream os;
  (os << ... << a);
  return os.str();
}

[[noreturn]] void value_error(const char* fn, const std::string& msg) { throw py::value_error(cat(fn, ": ", msg)); }

std::string shape_of(const py::array& a) {
  std::ostringstream os;
  os << '(';
  for (py::ssize_t d = 0; d < a.ndim(); ++d) os << (d ? ", " : "") << a.shape(d);
  if (a.ndim() == 1) os << ',';
  os << ')';
  return os.str();
}

// ---------------------------------------------------------------------------------------------
// Options

template <class E>
struct EnumEntry {
  const char* name;
  E value;
};

const EnumEntry<IntrinsicsConvention> kIntrinsics[] = {{"exact", IntrinsicsConvention::exact},
                                                       {"reference", IntrinsicsConvention::reference}};
const EnumEntry<Padding> kPadding[] = {{"zeros", Padding::zeros}, {"border", Padding::border}};
const EnumEntry<SplatRounding> kSplatRounding[] = {{"nearest", SplatRounding::nearest},
                                                   {"truncate", SplatRounding::truncate}};
const EnumEntry<ForwardImageMode> kForwardImage[] = {{"splat", ForwardImageMode::splat},
                                                     {"inverse_resample", ForwardImageMode::inverse_resample}};
const EnumEntry<MaskRounding> kMaskRounding[] = {{"ceil", MaskRounding::ceil}, {"round", MaskRounding::round}};
const EnumEntry<ObjectMotion> kObjectMotion[] = {{"full", ObjectMotion::full},
                                                 {"translation_only", ObjectMotion::translation_only}};
const EnumEntry<PhotometricForm> kPhotometric[] = {{"paper", PhotometricForm::paper},
                                                   {"reference", PhotometricForm::reference}};
const EnumEntry<BackgroundValidity> kBackgroundValidity[] = {{"in_view", BackgroundValidity::in_view},
                                                             {"mask", BackgroundValidity::mask}};
const EnumEntry<ReconstructionSupport> kReconstructionSupport[] = {{"window", ReconstructionSupport::window},
                                                                   {"pixel", ReconstructionSupport::pixel}};
const EnumEntry<SmoothnessForm> kSmoothness[] = {{"paper", SmoothnessForm::paper},
                                                 {"reference", SmoothnessForm::reference}};
const EnumEntry<PixelHeight> kPixelHeight[] = {{"rows_spanned", PixelHeight::rows_spanned},
                                               {"max_minus_min", PixelHeight::max_minus_min}};
const EnumEntry<Preset> kPreset[] = {{"paper", Preset::paper}, {"reference", Preset::reference}};

template <class E, std::size_t N>
const char* enum_name(const EnumEntry<E> (&table)[N], E value) {
  for (const auto& e : table)
    if (e.value == value) return e.name;
  return "?";
}

template <class E, std::size_t N>
E parse_enum(const EnumEntry<E> (&table)[N], const std::string& s, const char* fn, const char* what) {
  for (const auto& e : table)
    if (s == e.name) return e.value;
  std::string allowed;
  for (std::size_t i = 0; i < N; ++i) allowed += cat(i ? ", " : "", '"', table[i].name, '"');
  value_error(fn, cat("option '", what, "' must be one of ", allowed, ", got \"", s, "\""));
}

template <class E, std::size_t N>
E enum_from(const EnumEntry<E> (&table)[N], py::handle v, const char* fn, const char* what) {
  if (!py::isinstance<py::str>(v)) value_error(fn, cat("option '", what, "' must be a string"));
  return parse_enum(table, v.cast<std::string>(), fn, what);
}

double double_from(py::handle v, const char* fn, const char* what) {
  if (py::isinstance<py::bool_>(v) || !(py::isinstance<py::float_>(v) || py::isinstance<py::int_>(v) ||
                                         py::hasattr(v, "__float__")))
    value_error(fn, cat("option '", what, "' must be a number"));
  return py::float_(py::reinterpret_borrow<py::object>(v)).cast<double>();
}

int int_from(py::handle v, const char* fn, const char* what) {
  if (py::isinstance<py::bool_>(v) || !py::hasattr(v, "__index__"))
    value_error(fn, cat("option '", what, "' must be an integer"));
  return py::int_(py::reinterpret_borrow<py::object>(v)).cast<int>();
}

bool bool_from(py::handle v, const char* fn, const char* what) {
  if (!py::isinstance<py::bool_>(v) && !py::hasattr(v, "__bool__"))
    value_error(fn, cat("option '", what, "' must be a bool"));
  return py::bool_(py::reinterpret_borrow<py::object>(v)).cast<bool>();
}

/// Sets one field of `opt` from a keyword; false if the name is not an option.
bool set_option(Options& opt, const std::string& key, py::handle v, const char* fn) {
  const char* k = key.c_str();
  if (key == "intrinsics" || key == "convention") {
    opt.intrinsics = enum_from(kIntrinsics, v, fn, k);
  } else if (key == "min_depth") {
    opt.min_depth = double_from(v, fn, k);
  } else if (key == "padding") {
    opt.padding = enum_from(kPadding, v, fn, k);
  } else if (key == "upsample" || key == "alpha") {
    opt.upsample = int_from(v, fn, k);
  } else if (key == "splat_rounding") {
    opt.splat_rounding = enum_from(kSplatRounding, v, fn, k);
  } else if (key == "forward_image") {
    opt.forward_image = enum_from(kForwardImage, v, fn, k);
  } else if (key == "detach_forward_warp" || key == "detach") {
    opt.detach_forward_warp = bool_from(v, fn, k);
  } else if (key == "mask_rounding") {
    opt.mask_rounding = enum_from(kMaskRounding, v, fn, k);
  } else if (key == "object_motion") {
    opt.object_motion = enum_from(kObjectMotion, v, fn, k);
  } else if (key == "photometric") {
    opt.photometric = enum_from(kPhotometric, v, fn, k);
  } else if (key == "ssim_gamma") {
    opt.ssim_gamma = double_from(v, fn, k);
  } else if (key == "background_validity") {
    opt.background_validity = enum_from(kBackgroundValidity, v, fn, k);
  } else if (key == "reconstruction_support") {
    opt.reconstruction_support = enum_from(kReconstructionSupport, v, fn, k);
  } else if (key == "smoothness") {
    opt.smoothness = enum_from(kSmoothness, v, fn, k);
  } else if (key == "height_detach_mean_depth") {
    opt.height_detach_mean_depth = bool_from(v, fn, k);
  } else if (key == "pixel_height") {
    opt.pixel_height = enum_from(kPixelHeight, v, fn, k);
  } else if (key == "translation_prior_constant") {
    opt.translation_prior_constant = bool_from(v, fn, k);
  } else if (key == "weights") {
    if (!py::isinstance<py::dict>(v)) value_error(fn, "option 'weights' must be a dict");
    for (auto item : py::reinterpret_borrow<py::dict>(v)) {
      const std::string w = py::str(item.first);
      const double x = double_from(item.second, fn, "weights");
      if (w == "reconstruction")
        opt.weights.reconstruction = x;
      else if (w == "geometric")
        opt.weights.geometric = x;
      else if (w == "smoothness")
        opt.weights.smoothness = x;
      else if (w == "translation")
        opt.weights.translation = x;
      else if (w == "height")
        opt.weights.height = x;
      else
        value_error(fn, cat("option 'weights' has no entry '", w,
                            "' (reconstruction, geometric, smoothness, translation, height)"));
    }
  } else {
    return false;
  }
  return true;
}

py::dict options_dict(const Options& o) {
  py::dict w("reconstruction"_a = o.weights.reconstruction, "geometric"_a = o.weights.geometric,
             "smoothness"_a = o.weights.smoothness, "translation"_a = o.weights.translation,
             "height"_a = o.weights.height);
  return py::dict("intrinsics"_a = enum_name(kIntrinsics, o.intrinsics), "min_depth"_a = o.min_depth,
                  "padding"_a = enum_name(kPadding, o.padding), "upsample"_a = o.upsample,
                  "splat_rounding"_a = enum_name(kSplatRounding, o.splat_rounding),
                  "forward_image"_a = enum_name(kForwardImage, o.forward_image),
                  "detach_forward_warp"_a = o.detach_forward_warp,
                  "mask_rounding"_a = enum_name(kMaskRounding, o.mask_rounding),
                  "object_motion"_a = enum_name(kObjectMotion, o.object_motion),
                  "photometric"_a = enum_name(kPhotometric, o.photometric), "ssim_gamma"_a = o.ssim_gamma,
                  "reconstruction_support"_a = enum_name(kReconstructionSupport, o.reconstruction_support),
                  "background_validity"_a = enum_name(kBackgroundValidity, o.background_validity),
                  "smoothness"_a = enum_name(kSmoothness, o.smoothness),
                  "height_detach_mean_depth"_a = o.height_detach_mean_depth,
                  "pixel_height"_a = enum_name(kPixelHeight, o.pixel_height),
                  "translation_prior_constant"_a = o.translation_prior_constant, "weights"_a = w);
}

/// The options of a call: `options` (an insta_dm.Options) if given, else the preset, then the
/// keyword overrides (None values skipped). Unknown keywords raise TypeError.
Options make_options(const char* fn, const std::string& preset, const py::object& options, const py::kwargs& kw) {
  Options opt;
  if (!options.is_none()) {
    if (!py::isinstance<Options>(options))
      throw py::type_error(cat(fn, ": argument 'options' must be an insta_dm.Options or None"));
    opt = options.cast<Options>();
  } else {
    opt = Options::from(parse_enum(kPreset, preset, fn, "preset"));
  }
  for (auto item : kw) {
    const std::string key = py::str(item.first);
    if (item.second.is_none()) continue;
    if (!set_option(opt, key, item.second, fn))
      throw py::type_error(cat(fn, "() got an unexpected keyword argument '", key, "'"));
  }
  return opt;
}

// ---------------------------------------------------------------------------------------------
// Arrays -> views

enum class DType { f32, f64 };

const char* dtype_name(DType d) { return d == DType::f32 ? "float32" : "float64"; }

std::string dtype_str(const py::dtype& dt) { return dt.attr("name").cast<std::string>(); }

py::object numpy() { return py::module_::import("numpy"); }

bool is_plain_python(py::handle obj) {
  return py::isinstance<py::list>(obj) || py::isinstance<py::tuple>(obj) || py::isinstance<py::float_>(obj) ||
         py::isinstance<py::int_>(obj);
}

/// A float32/float64 dtype with native byte order, or nullopt.
std::optional<DType> float_dtype(const py::array& a) {
  const py::dtype dt = a.dtype();
  if (dt.kind() != 'f' || !dt.attr("isnative").cast<bool>()) return std::nullopt;
  if (dt.itemsize() == 4) return DType::f32;
  if (dt.itemsize() == 8) return DType::f64;
  return std::nullopt;
}

/// The array of the primary argument; its dtype is the call's.
py::array primary_array(const char* fn, const char* name, py::handle obj, DType& dtype) {
  if (obj.is_none()) value_error(fn, cat("argument '", name, "' is required but was None"));
  py::array a = py::isinstance<py::array>(obj)
                    ? py::reinterpret_borrow<py::array>(obj)
                    : (is_plain_python(obj) ? py::array(numpy().attr("asarray")(obj, "dtype"_a = "float64"))
                                            : py::array(numpy().attr("asarray")(obj)));
  const auto dt = float_dtype(a);
  if (!dt)
    value_error(fn, cat("argument '", name, "' must be a float32 or float64 array (native byte order), got dtype ",
                        dtype_str(a.dtype())));
  dtype = *dt;
  return a;
}

/// A float array argument of the call's dtype. Lists and scalars are converted to it; arrays (and
/// array-likes) must have it already.
py::array float_array(const char* fn, const char* name, py::handle obj, DType dtype) {
  if (obj.is_none()) value_error(fn, cat("argument '", name, "' is required but was None"));
  py::array a;
  if (py::isinstance<py::array>(obj))
    a = py::reinterpret_borrow<py::array>(obj);
  else if (is_plain_python(obj))
    a = numpy().attr("asarray")(obj, "dtype"_a = dtype_name(dtype));
  else
    a = numpy().attr("asarray")(obj);
  const auto dt = float_dtype(a);
  if (!dt || *dt != dtype)
    value_error(fn, cat("argument '", name, "' must have dtype ", dtype_name(dtype),
                        " (the dtype of the call's first array), got ", dtype_str(a.dtype())));
  return a;
}

std::optional<py::array> optional_array(const char* fn, const char* name, py::handle obj, DType dtype) {
  if (obj.is_none()) return std::nullopt;
  return float_array(fn, name, obj, dtype);
}

py::array int32_array(const char* fn, const char* name, py::handle obj) {
  if (obj.is_none()) value_error(fn, cat("argument '", name, "' is required but was None"));
  py::array a = py::isinstance<py::array>(obj) ? py::reinterpret_borrow<py::array>(obj)
                                                : py::array(numpy().attr("asarray")(obj, "dtype"_a = "int32"));
  const py::dtype dt = a.dtype();
  if (dt.kind() != 'i' || dt.itemsize() != 4 || !dt.attr("isnative").cast<bool>())
    value_error(fn, cat("argument '", name, "' must have dtype int32, got ", dtype_str(dt)));
  return a;
}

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

/// An output that is only allocated when `wanted`.
template <class T, int N>
Output<T, N> maybe_output(bool wanted, const std::array<Index, N>& shape) {
  return wanted ? Output<T, N>(shape) : Output<T, N>();
}

template <class F>
auto dispatch(DType d, F&& f) {
  if (d == DType::f32) return f(float{});
  return f(double{});
}

template <class T, int N>
std::array<Index, N> shape_or_empty(const TensorView<const T, N>& v) {
  if (v.defined()) return v.shape();
  std::array<Index, N> s{};
  return s;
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
// Small geometry: batched over a leading dimension or not.

/// Reads `obj` as (B, n) or (n,) and returns (array, batched).
template <class T>
std::vector<Eigen::Matrix<T, Eigen::Dynamic, 1>> read_vectors(const py::array& a, Index n, const char* fn,
                                                              const char* name, bool& batched) {
  batched = a.ndim() == 2;
  if (a.ndim() != 1 && a.ndim() != 2)
    value_error(fn, cat("argument '", name, "' must have shape (", n, ",) or (B, ", n, "), got ", shape_of(a)));
  const auto v = batched ? view<T, 2>(a, fn, name, "") : TensorView<const T, 2>();
  const auto v1 = batched ? TensorView<const T, 1>() : view<T, 1>(a, fn, name, "");
  const Index B = batched ? v.size(0) : 1, m = batched ? v.size(1) : v1.size(0);
  if (m != n) value_error(fn, cat("argument '", name, "' must have shape (", n, ",) or (B, ", n, "), got ", shape_of(a)));
  std::vector<Eigen::Matrix<T, Eigen::Dynamic, 1>> out(static_cast<std::size_t>(B));
  for (Index b = 0; b < B; ++b) {
    out[static_cast<std::size_t>(b)].resize(n);
    for (Index k = 0; k < n; ++k) out[static_cast<std::size_t>(b)](k) = batched ? v(b, k) : v1(k);
  }
  return out;
}

/// Reads `obj` as (B, r, c) or (r, c).
template <class T>
std::vector<Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic>> read_matrices(const py::array& a, Index r, Index c,
                                                                          const char* fn, const char* name,
                                                                          bool& batched) {
  batched = a.ndim() == 3;
  if (a.ndim() != 2 && a.ndim() != 3)
    value_error(fn, cat("argument '", name, "' must have shape (", r, ", ", c, ") or (B, ", r, ", ", c, "), got ",
                        shape_of(a)));
  TensorView<const T, 3> v;
  if (batched) {
    v = view<T, 3>(a, fn, name, "");
  } else {
    const auto v2 = view<T, 2>(a, fn, name, "");
    v = TensorView<const T, 3>(v2.data(), {1, v2.size(0), v2.size(1)}, {0, v2.stride(0), v2.stride(1)});
  }
  if (v.size(1) != r || v.size(2) != c)
    value_error(fn, cat("argument '", name, "' must have shape (", r, ", ", c, ") or (B, ", r, ", ", c, "), got ",
                        shape_of(a)));
  std::vector<Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic>> out(static_cast<std::size_t>(v.size(0)));
  for (Index b = 0; b < v.size(0); ++b) {
    auto& M = out[static_cast<std::size_t>(b)];
    M.resize(r, c);
    for (Index i = 0; i < r; ++i)
      for (Index j = 0; j < c; ++j) M(i, j) = v(b, i, j);
  }
  return out;
}

template <class T, class M>
py::array write_matrices(const std::vector<M>& ms, bool batched) {
  const Index B = static_cast<Index>(ms.size());
  const Index r = ms.empty() ? 0 : ms[0].rows(), c = ms.empty() ? 0 : ms[0].cols();
  if (c == 1) {
    Output<T, 2> out({B, r});
    for (Index b = 0; b < B; ++b)
      for (Index i = 0; i < r; ++i) out.view(b, i) = ms[static_cast<std::size_t>(b)](i, 0);
    return batched ? py::array(out.array) : py::array(out.array.attr("reshape")(r));
  }
  Output<T, 3> out({B, r, c});
  for (Index b = 0; b < B; ++b)
    for (Index i = 0; i < r; ++i)
      for (Index j = 0; j < c; ++j) out.view(b, i, j) = ms[static_cast<std::size_t>(b)](i, j);
  return batched ? py::array(out.array) : py::array(out.array.attr("reshape")(r, c));
}

py::array pose_vec2mat_py(py::object pose) {
  constexpr const char* fn = "pose_vec2mat";
  DType dt;
  const py::array a = primary_array(fn, "pose", pose, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    bool batched;
    const auto xs = read_vectors<T>(a, 6, fn, "pose", batched);
    std::vector<Matrix34<T>> Ps;
    for (const auto& x : xs) Ps.push_back(pose_vec2mat<T>(Vector6<T>(x)));
    return write_matrices<T>(Ps, batched);
  });
}

py::array pose_mat2vec_py(py::object P) {
  constexpr const char* fn = "pose_mat2vec";
  DType dt;
  const py::array a = primary_array(fn, "P", P, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    bool batched;
    const auto Ms = read_matrices<T>(a, 3, 4, fn, "P", batched);
    std::vector<Vector6<T>> xs;
    for (const auto& M : Ms) xs.push_back(pose_mat2vec<T>(Matrix34<T>(M)));
    return write_matrices<T>(xs, batched);
  });
}

py::array euler2mat_py(py::object euler) {
  constexpr const char* fn = "euler2mat";
  DType dt;
  const py::array a = primary_array(fn, "euler", euler, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    bool batched;
    const auto es = read_vectors<T>(a, 3, fn, "euler", batched);
    std::vector<Matrix3<T>> Rs;
    for (const auto& e : es) Rs.push_back(euler2mat<T>(Vector3<T>(e)));
    return write_matrices<T>(Rs, batched);
  });
}

py::array mat2euler_py(py::object R) {
  constexpr const char* fn = "mat2euler";
  DType dt;
  const py::array a = primary_array(fn, "R", R, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    bool batched;
    const auto Rs = read_matrices<T>(a, 3, 3, fn, "R", batched);
    std::vector<Vector3<T>> es;
    for (const auto& M : Rs) es.push_back(mat2euler<T>(Matrix3<T>(M)));
    return write_matrices<T>(es, batched);
  });
}

py::array pose_inverse_py(py::object pose) {
  constexpr const char* fn = "pose_inverse";
  DType dt;
  const py::array a = primary_array(fn, "pose", pose, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    bool batched;
    const auto xs = read_vectors<T>(a, 6, fn, "pose", batched);
    std::vector<Vector6<T>> out;
    for (const auto& x : xs) out.push_back(pose_inverse<T>(Vector6<T>(x)));
    return write_matrices<T>(out, batched);
  });
}

py::array pose_compose_py(py::object pose_bc, py::object pose_ab) {
  constexpr const char* fn = "pose_compose";
  DType dt;
  const py::array a = primary_array(fn, "pose_bc", pose_bc, dt);
  const py::array b = float_array(fn, "pose_ab", pose_ab, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    bool ba, bb;
    const auto xa = read_vectors<T>(a, 6, fn, "pose_bc", ba);
    const auto xb = read_vectors<T>(b, 6, fn, "pose_ab", bb);
    if (ba != bb || xa.size() != xb.size())
      value_error(fn, cat("arguments 'pose_bc' ", shape_of(a), " and 'pose_ab' ", shape_of(b),
                          " must have the same shape"));
    std::vector<Vector6<T>> out;
    for (std::size_t i = 0; i < xa.size(); ++i) out.push_back(pose_compose<T>(Vector6<T>(xa[i]), Vector6<T>(xb[i])));
    return write_matrices<T>(out, ba);
  });
}

py::array upsample_intrinsics_py(py::object K, py::object alpha, py::object convention, const std::string& preset,
                                 py::object options, py::kwargs kw) {
  constexpr const char* fn = "upsample_intrinsics";
  Options opt = make_options(fn, preset, options, kw);
  if (!convention.is_none()) opt.intrinsics = enum_from(kIntrinsics, convention, fn, "convention");
  const double alpha_v = alpha.is_none() ? double(opt.upsample) : double_from(alpha, fn, "alpha");
  DType dt;
  const py::array a = primary_array(fn, "K", K, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    bool batched;
    const auto Ks = read_matrices<T>(a, 3, 3, fn, "K", batched);
    std::vector<Matrix3<T>> out;
    for (const auto& M : Ks) out.push_back(upsample_intrinsics<T>(Matrix3<T>(M), T(alpha_v), opt.intrinsics));
    return write_matrices<T>(out, batched);
  });
}

py::array scale_intrinsics_py(py::object K, double sx, double sy, py::object convention, const std::string& preset,
                              py::object options, py::kwargs kw) {
  constexpr const char* fn = "scale_intrinsics";
  Options opt = make_options(fn, preset, options, kw);
  if (!convention.is_none()) opt.intrinsics = enum_from(kIntrinsics, convention, fn, "convention");
  DType dt;
  const py::array a = primary_array(fn, "K", K, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    bool batched;
    const auto Ks = read_matrices<T>(a, 3, 3, fn, "K", batched);
    std::vector<Matrix3<T>> out;
    for (const auto& M : Ks) out.push_back(scale_intrinsics<T>(Matrix3<T>(M), T(sx), T(sy), opt.intrinsics));
    return write_matrices<T>(out, batched);
  });
}

// ---------------------------------------------------------------------------------------------
// Inverse warp (eq. 2)

constexpr const char* kBCHW = "(B, C, H, W)";
constexpr const char* kB1HW = "(B, 1, H, W)";
constexpr const char* kBNHW = "(B, N, H, W)";
constexpr const char* kB6 = "(B, 6)";

template <class T>
InverseWarpWorkspace& inverse_workspace() {
  thread_local InverseWarpWorkspace ws;
  return ws;
}
template <class T>
ForwardWarpWorkspace<T>& forward_workspace() {
  thread_local ForwardWarpWorkspace<T> ws;
  return ws;
}
template <class T>
SsimWorkspace<T>& ssim_workspace() {
  thread_local SsimWorkspace<T> ws;
  return ws;
}
template <class T>
LossWorkspace<T>& loss_workspace() {
  thread_local LossWorkspace<T> ws;
  return ws;
}
template <class T>
InstanceReconstructionWorkspace& reconstruction_workspace() {
  thread_local InstanceReconstructionWorkspace ws;
  return ws;
}

struct InverseWarpArrays {
  DType dt;
  py::array image, depth, pose, K;
  std::optional<py::array> ref;
};

InverseWarpArrays inverse_warp_arrays(const char* fn, py::object image, py::object depth, py::object pose,
                                      py::object K, py::object ref) {
  InverseWarpArrays a;
  a.image = primary_array(fn, "image", image, a.dt);
  a.depth = float_array(fn, "depth", depth, a.dt);
  a.pose = float_array(fn, "pose", pose, a.dt);
  a.K = float_array(fn, "K", K, a.dt);
  a.ref = optional_array(fn, "ref_depth", ref, a.dt);
  return a;
}

template <class T>
InverseWarpInputs<T> inverse_warp_inputs(const char* fn, const InverseWarpArrays& a) {
  InverseWarpInputs<T> in;
  in.image = view<T, 4>(a.image, fn, "image", kBCHW);
  in.depth = view<T, 4>(a.depth, fn, "depth", kB1HW);
  in.pose = view<T, 2>(a.pose, fn, "pose", kB6);
  in.K = intrinsics_view<T>(a.K, in.image.size(0), fn);
  in.ref_map = view<T, 4>(a.ref, fn, "ref_depth", "(B, Cr, H, W)");
  return in;
}

py::tuple inverse_warp_py(py::object image, py::object depth, py::object pose, py::object K, py::object ref_depth,
                          const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "inverse_warp";
  const Options opt = make_options(fn, preset, options, kw);
  const auto a = inverse_warp_arrays(fn, image, depth, pose, K, ref_depth);
  return dispatch(a.dt, [&](auto tag) {
    using T = decltype(tag);
    const auto in = inverse_warp_inputs<T>(fn, a);
    const auto s = in.image.shape();
    Output<T, 4> warped(s), valid({s[0], 1, s[2], s[3]}), depth_out({s[0], 1, s[2], s[3]});
    Output<T, 4> sampled = maybe_output<T, 4>(in.ref_map.defined(), {s[0], in.ref_map.size(1), s[2], s[3]});
    renaming_errors({{"'ref_map'", "'ref_depth'"}}, [&] {
      py::gil_scoped_release nogil;
      inverse_warp<T>(in, {warped.view, valid.view, depth_out.view, sampled.view}, opt);
    });
    if (in.ref_map.defined()) return py::make_tuple(warped.array, valid.array, depth_out.array, sampled.array);
    return py::make_tuple(warped.array, valid.array, depth_out.array);
  });
}

py::tuple inverse_warp_backward_py(py::object image, py::object depth, py::object pose, py::object K,
                                   py::object grad_warped, py::object grad_computed_depth, py::object ref_depth,
                                   py::object grad_sampled_ref, bool needs_image, bool needs_depth, bool needs_pose,
                                   bool needs_ref_depth, const std::string& preset, py::object options,
                                   py::kwargs kw) {
  constexpr const char* fn = "inverse_warp_backward";
  const Options opt = make_options(fn, preset, options, kw);
  const auto a = inverse_warp_arrays(fn, image, depth, pose, K, ref_depth);
  const auto g_w = optional_array(fn, "grad_warped", grad_warped, a.dt);
  const auto g_z = optional_array(fn, "grad_computed_depth", grad_computed_depth, a.dt);
  const auto g_r = optional_array(fn, "grad_sampled_ref", grad_sampled_ref, a.dt);
  return dispatch(a.dt, [&](auto tag) {
    using T = decltype(tag);
    const auto in = inverse_warp_inputs<T>(fn, a);
    InverseWarpGradOutputs<T> go;
    go.warped = view<T, 4>(g_w, fn, "grad_warped", kBCHW);
    go.computed_depth = view<T, 4>(g_z, fn, "grad_computed_depth", kB1HW);
    go.sampled_ref = view<T, 4>(g_r, fn, "grad_sampled_ref", "(B, Cr, H, W)");
    Output<T, 4> gi = maybe_output<T, 4>(needs_image, in.image.shape());
    Output<T, 4> gd = maybe_output<T, 4>(needs_depth, in.depth.shape());
    Output<T, 2> gp = maybe_output<T, 2>(needs_pose, in.pose.shape());
    Output<T, 4> gr = maybe_output<T, 4>(needs_ref_depth && in.ref_map.defined(), shape_or_empty(in.ref_map));
    renaming_errors({{"'ref_map'", "'ref_depth'"}, {"'grad_out.warped'", "'grad_warped'"},
                     {"'grad_out.computed_depth'", "'grad_computed_depth'"},
                     {"'grad_out.sampled_ref'", "'grad_sampled_ref'"}},
                    [&] {
                      py::gil_scoped_release nogil;
                      inverse_warp_backward<T>(in, go, {gi.view, gd.view, gp.view, gr.view}, inverse_workspace<T>(),
                                               opt);
                    });
    return py::make_tuple(gi.object(), gd.object(), gp.object(), gr.object());
  });
}

// ---------------------------------------------------------------------------------------------
// Forward warp (eq. 3-6)

struct ForwardWarpArrays {
  DType dt;
  py::array image, depth, pose, K;
  std::optional<py::array> masks;
};

ForwardWarpArrays forward_warp_arrays(const char* fn, py::object image, py::object depth, py::object pose,
                                      py::object K, py::object masks) {
  ForwardWarpArrays a;
  a.image = primary_array(fn, "image", image, a.dt);
  a.depth = float_array(fn, "depth", depth, a.dt);
  a.pose = float_array(fn, "pose", pose, a.dt);
  a.K = float_array(fn, "K", K, a.dt);
  a.masks = optional_array(fn, "masks", masks, a.dt);
  return a;
}

template <class T>
ForwardWarpInputs<T> forward_warp_inputs(const char* fn, const ForwardWarpArrays& a) {
  ForwardWarpInputs<T> in;
  in.image = view<T, 4>(a.image, fn, "image", kBCHW);
  in.depth = view<T, 4>(a.depth, fn, "depth", kB1HW);
  in.pose = view<T, 2>(a.pose, fn, "pose", kB6);
  in.K = intrinsics_view<T>(a.K, in.image.size(0), fn);
  in.masks = view<T, 4>(a.masks, fn, "masks", kBNHW);
  return in;
}

Options with_alpha(Options opt, py::object alpha, const char* fn) {
  if (!alpha.is_none()) opt.upsample = int_from(alpha, fn, "alpha");
  return opt;
}

py::tuple forward_warp_py(py::object image, py::object depth, py::object pose, py::object K, py::object alpha,
                          py::object masks, const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "forward_warp";
  const Options opt = with_alpha(make_options(fn, preset, options, kw), alpha, fn);
  const auto a = forward_warp_arrays(fn, image, depth, pose, K, masks);
  return dispatch(a.dt, [&](auto tag) {
    using T = decltype(tag);
    const auto in = forward_warp_inputs<T>(fn, a);
    const auto s = in.image.shape();
    const std::array<Index, 4> s1{s[0], 1, s[2], s[3]};
    Output<T, 4> warped(s), depth_out(s1), valid(s1);
    Output<T, 4> masks_out = maybe_output<T, 4>(in.masks.defined(), {s[0], in.masks.size(1), s[2], s[3]});
    Output<std::int32_t, 4> index(s1);
    {
      py::gil_scoped_release nogil;
      forward_warp<T>(in, {warped.view, depth_out.view, valid.view, masks_out.view, index.view},
                      forward_workspace<T>(), opt);
    }
    if (in.masks.defined())
      return py::make_tuple(warped.array, depth_out.array, valid.array, index.array, masks_out.array);
    return py::make_tuple(warped.array, depth_out.array, valid.array, index.array);
  });
}

py::tuple forward_warp_backward_py(py::object image, py::object depth, py::object pose, py::object K,
                                   py::object splat_depth, py::object source_index, py::object grad_warped,
                                   py::object grad_depth, py::object alpha, bool needs_image, bool needs_depth,
                                   bool needs_pose, const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "forward_warp_backward";
  const Options opt = with_alpha(make_options(fn, preset, options, kw), alpha, fn);
  const auto a = forward_warp_arrays(fn, image, depth, pose, K, py::none());
  const py::array a_splat = float_array(fn, "splat_depth", splat_depth, a.dt);
  const py::array a_index = int32_array(fn, "source_index", source_index);
  const auto g_w = optional_array(fn, "grad_warped", grad_warped, a.dt);
  const auto g_d = optional_array(fn, "grad_depth", grad_depth, a.dt);
  return dispatch(a.dt, [&](auto tag) {
    using T = decltype(tag);
    const auto in = forward_warp_inputs<T>(fn, a);
    ForwardWarpOutputs<T> out;
    // The backward only reads out.depth and out.source_index (and the resample path reads
    // out.depth as the splatted depth): const views are enough.
    const auto splat = view<T, 4>(a_splat, fn, "splat_depth", kB1HW);
    out.depth = TensorView<T, 4>(const_cast<T*>(splat.data()), splat.shape(), splat.strides());
    std::array<Index, 4> ish{}, ist{};
    layout<std::int32_t, 4>(a_index, fn, "source_index", kB1HW, ish, ist);
    out.source_index =
        TensorView<std::int32_t, 4>(static_cast<std::int32_t*>(const_cast<void*>(a_index.data())), ish, ist);
    ForwardWarpGradOutputs<T> go;
    go.warped = view<T, 4>(g_w, fn, "grad_warped", kBCHW);
    go.depth = view<T, 4>(g_d, fn, "grad_depth", kB1HW);
    Output<T, 4> gi = maybe_output<T, 4>(needs_image, in.image.shape());
    Output<T, 4> gd = maybe_output<T, 4>(needs_depth, in.depth.shape());
    Output<T, 2> gp = maybe_output<T, 2>(needs_pose, in.pose.shape());
    renaming_errors({{"'depth (output)'", "'splat_depth'"}, {"'grad_out.warped'", "'grad_warped'"},
                     {"'grad_out.depth'", "'grad_depth'"}},
                    [&] {
                      py::gil_scoped_release nogil;
                      forward_warp_backward<T>(in, out, go, {gi.view, gd.view, gp.view}, forward_workspace<T>(), opt);
                    });
    return py::make_tuple(gi.object(), gd.object(), gp.object());
  });
}

// ---------------------------------------------------------------------------------------------
// Masks (eq. 7, 8, 11, 15)

py::array background_mask_py(py::object masks_1, py::object masks_2) {
  constexpr const char* fn = "background_mask";
  DType dt;
  const py::array a1 = primary_array(fn, "masks_1", masks_1, dt);
  const py::array a2 = float_array(fn, "masks_2", masks_2, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto m1 = view<T, 4>(a1, fn, "masks_1", kBNHW), m2 = view<T, 4>(a2, fn, "masks_2", kBNHW);
    Output<T, 4> out({m1.size(0), 1, m1.size(2), m1.size(3)});
    {
      py::gil_scoped_release nogil;
      background_mask<T>(m1, m2, out.view);
    }
    return py::array(out.array);
  });
}

py::array apply_mask_py(py::object image, py::object mask) {
  constexpr const char* fn = "apply_mask";
  DType dt;
  const py::array ai = primary_array(fn, "image", image, dt);
  const py::array am = float_array(fn, "mask", mask, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto I = view<T, 4>(ai, fn, "image", kBCHW), M = view<T, 4>(am, fn, "mask", kB1HW);
    Output<T, 4> out(I.shape());
    {
      py::gil_scoped_release nogil;
      apply_mask<T>(I, M, out.view);
    }
    return py::array(out.array);
  });
}

py::array instance_images_py(py::object image, py::object masks) {
  constexpr const char* fn = "instance_images";
  DType dt;
  const py::array ai = primary_array(fn, "image", image, dt);
  const py::array am = float_array(fn, "masks", masks, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto I = view<T, 4>(ai, fn, "image", kBCHW), M = view<T, 4>(am, fn, "masks", kBNHW);
    Output<T, 5> out({I.size(0), M.size(1), I.size(1), I.size(2), I.size(3)});
    {
      py::gil_scoped_release nogil;
      instance_images<T>(I, M, out.view);
    }
    return py::array(out.array);
  });
}

py::array instance_images_backward_py(py::object masks, py::object grad_out) {
  constexpr const char* fn = "instance_images_backward";
  DType dt;
  const py::array am = primary_array(fn, "masks", masks, dt);
  const py::array ag = float_array(fn, "grad_out", grad_out, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto M = view<T, 4>(am, fn, "masks", kBNHW);
    const auto G = view<T, 5>(ag, fn, "grad_out", "(B, N, C, H, W)");
    Output<T, 4> out({M.size(0), G.size(2), M.size(2), M.size(3)});
    {
      py::gil_scoped_release nogil;
      instance_images_backward<T>(M, G, out.view);
    }
    return py::array(out.array);
  });
}

py::array round_masks_py(py::object masks, py::object rounding, bool inplace, const std::string& preset,
                         py::object options, py::kwargs kw) {
  constexpr const char* fn = "round_masks";
  Options opt = make_options(fn, preset, options, kw);
  if (!rounding.is_none()) opt.mask_rounding = enum_from(kMaskRounding, rounding, fn, "rounding");
  DType dt;
  py::array a = primary_array(fn, "masks", masks, dt);
  if (!inplace) a = py::array(numpy().attr("array")(a, "copy"_a = true));
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto M = mutable_view<T, 4>(a, fn, "masks", kBNHW);
    {
      py::gil_scoped_release nogil;
      round_masks<T>(M, opt.mask_rounding);
    }
    return a;
  });
}

// ---------------------------------------------------------------------------------------------
// Instance-wise reconstruction (eq. 12-20)

struct ReconstructionArrays {
  DType dt;
  py::array source_image, source_depth, target_depth, background, ego_pose, warped_image, warped_depth,
      warped_masks, object_pose, K;
};

ReconstructionArrays reconstruction_arrays(const char* fn, py::object source_image, py::object source_depth,
                                           py::object target_depth, py::object background, py::object ego_pose,
                                           py::object warped_image, py::object warped_depth,
                                           py::object warped_masks, py::object object_pose, py::object K) {
  ReconstructionArrays a;
  a.source_image = primary_array(fn, "source_image", source_image, a.dt);
  a.source_depth = float_array(fn, "source_depth", source_depth, a.dt);
  a.target_depth = float_array(fn, "target_depth", target_depth, a.dt);
  a.background = float_array(fn, "background", background, a.dt);
  a.ego_pose = float_array(fn, "ego_pose", ego_pose, a.dt);
  a.warped_image = float_array(fn, "warped_image", warped_image, a.dt);
  a.warped_depth = float_array(fn, "warped_depth", warped_depth, a.dt);
  a.warped_masks = float_array(fn, "warped_masks", warped_masks, a.dt);
  a.object_pose = float_array(fn, "object_pose", object_pose, a.dt);
  a.K = float_array(fn, "K", K, a.dt);
  return a;
}

template <class T>
InstanceReconstructionInputs<T> reconstruction_inputs(const char* fn, const ReconstructionArrays& a) {
  InstanceReconstructionInputs<T> in;
  in.source_image = view<T, 4>(a.source_image, fn, "source_image", kBCHW);
  in.source_depth = view<T, 4>(a.source_depth, fn, "source_depth", kB1HW);
  in.target_depth = view<T, 4>(a.target_depth, fn, "target_depth", kB1HW);
  in.background = view<T, 4>(a.background, fn, "background", kB1HW);
  in.ego_pose = view<T, 2>(a.ego_pose, fn, "ego_pose", kB6);
  in.warped_image = view<T, 4>(a.warped_image, fn, "warped_image", kBCHW);
  in.warped_depth = view<T, 4>(a.warped_depth, fn, "warped_depth", kB1HW);
  in.warped_masks = view<T, 4>(a.warped_masks, fn, "warped_masks", kBNHW);
  in.object_pose = view<T, 3>(a.object_pose, fn, "object_pose", "(B, N, 6)");
  in.K = intrinsics_view<T>(a.K, in.source_image.size(0), fn);
  return in;
}

py::tuple instance_reconstruction_py(py::object source_image, py::object source_depth, py::object target_depth,
                                     py::object background, py::object ego_pose, py::object warped_image,
                                     py::object warped_depth, py::object warped_masks, py::object object_pose,
                                     py::object K, const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "instance_reconstruction";
  const Options opt = make_options(fn, preset, options, kw);
  const auto a = reconstruction_arrays(fn, source_image, source_depth, target_depth, background, ego_pose,
                                       warped_image, warped_depth, warped_masks, object_pose, K);
  return dispatch(a.dt, [&](auto tag) {
    using T = decltype(tag);
    const auto in = reconstruction_inputs<T>(fn, a);
    const auto s = in.source_image.shape();
    const std::array<Index, 4> s1{s[0], 1, s[2], s[3]};
    Output<T, 4> rec(s), valid(s1), incons(s1), weight(s1), masks({s[0], in.warped_masks.size(1), s[2], s[3]});
    {
      py::gil_scoped_release nogil;
      instance_reconstruction<T>(in, {rec.view, valid.view, incons.view, weight.view, masks.view}, opt);
    }
    return py::make_tuple(rec.array, valid.array, incons.array, weight.array, masks.array);
  });
}

py::tuple instance_reconstruction_backward_py(py::object source_image, py::object source_depth,
                                              py::object target_depth, py::object background, py::object ego_pose,
                                              py::object warped_image, py::object warped_depth,
                                              py::object warped_masks, py::object object_pose, py::object K,
                                              py::object grad_reconstruction, py::object grad_inconsistency,
                                              py::object grad_weight, bool needs_source_image,
                                              bool needs_source_depth, bool needs_target_depth, bool needs_ego_pose,
                                              bool needs_warped_image, bool needs_warped_depth,
                                              bool needs_object_pose, const std::string& preset, py::object options,
                                              py::kwargs kw) {
  constexpr const char* fn = "instance_reconstruction_backward";
  const Options opt = make_options(fn, preset, options, kw);
  const auto a = reconstruction_arrays(fn, source_image, source_depth, target_depth, background, ego_pose,
                                       warped_image, warped_depth, warped_masks, object_pose, K);
  const auto g_rec = optional_array(fn, "grad_reconstruction", grad_reconstruction, a.dt);
  const auto g_inc = optional_array(fn, "grad_inconsistency", grad_inconsistency, a.dt);
  const auto g_w = optional_array(fn, "grad_weight", grad_weight, a.dt);
  return dispatch(a.dt, [&](auto tag) {
    using T = decltype(tag);
    const auto in = reconstruction_inputs<T>(fn, a);
    InstanceReconstructionGradOutputs<T> go;
    go.reconstruction = view<T, 4>(g_rec, fn, "grad_reconstruction", kBCHW);
    go.inconsistency = view<T, 4>(g_inc, fn, "grad_inconsistency", kB1HW);
    go.weight = view<T, 4>(g_w, fn, "grad_weight", kB1HW);
    auto g_si = maybe_output<T, 4>(needs_source_image, in.source_image.shape());
    auto g_sd = maybe_output<T, 4>(needs_source_depth, in.source_depth.shape());
    auto g_td = maybe_output<T, 4>(needs_target_depth, in.target_depth.shape());
    auto g_ep = maybe_output<T, 2>(needs_ego_pose, in.ego_pose.shape());
    auto g_wi = maybe_output<T, 4>(needs_warped_image, in.warped_image.shape());
    auto g_wd = maybe_output<T, 4>(needs_warped_depth, in.warped_depth.shape());
    auto g_op = maybe_output<T, 3>(needs_object_pose, in.object_pose.shape());
    {
      py::gil_scoped_release nogil;
      instance_reconstruction_backward<T>(
          in, go, {g_si.view, g_sd.view, g_td.view, g_ep.view, g_wi.view, g_wd.view, g_op.view},
          reconstruction_workspace<T>(), opt);
    }
    return py::make_tuple(g_si.object(), g_sd.object(), g_td.object(), g_ep.object(), g_wi.object(), g_wd.object(),
                          g_op.object());
  });
}

// ---------------------------------------------------------------------------------------------
// The instance-wise mini-batch re-arrangement (§3.3)

/// (B, N, ...) as (B, N, M) without a copy: the trailing extents must be collapsible.
template <class T, class V>
V collapse_trailing(const py::array& a, const char* fn, const char* name, Index lead) {
  using E = std::remove_const_t<typename V::element_type>;
  if (a.ndim() < lead)
    value_error(fn, cat("argument '", name, "' must have at least ", lead, " dimensions, got shape ", shape_of(a)));
  std::array<Index, V::rank> shape{}, strides{};
  const auto itemsize = static_cast<py::ssize_t>(sizeof(E));
  for (int d = 0; d < a.ndim(); ++d)
    if (a.strides(d) % itemsize != 0)
      value_error(fn, cat("argument '", name, "' has a stride of ", a.strides(d), " bytes in dimension ", d,
                          ", not a multiple of its item size ", itemsize));
  for (Index d = 0; d < lead; ++d) {
    shape[d] = static_cast<Index>(a.shape(d));
    strides[d] = static_cast<Index>(a.strides(d) / itemsize);
  }
  Index m = 1, stride = 1, expect = 0;
  bool first = true;
  for (py::ssize_t d = a.ndim() - 1; d >= lead; --d) {
    const Index n = static_cast<Index>(a.shape(d));
    m *= n;
    if (n == 1 || m == 0) continue;
    const Index s = static_cast<Index>(a.strides(d) / itemsize);
    if (!first && s != expect)
      value_error(fn, cat("argument '", name, "': its dimensions after the first ", lead,
                          " must be collapsible into one (C-contiguous among themselves)"));
    if (first) stride = s;
    first = false;
    expect = s * n;
  }
  shape[lead] = m;
  strides[lead] = stride;
  if (reinterpret_cast<std::uintptr_t>(a.data()) % alignof(E) != 0)
    value_error(fn, cat("argument '", name, "' is not aligned to its item size"));
  return V(static_cast<typename V::element_type*>(const_cast<void*>(a.data())), shape, strides);
}

std::vector<py::ssize_t> trailing_shape(const py::array& a, py::ssize_t from) {
  std::vector<py::ssize_t> s;
  for (py::ssize_t d = from; d < a.ndim(); ++d) s.push_back(a.shape(d));
  return s;
}

py::tuple select_instances_py(py::object masks_1, py::object masks_2, Index max_per_image) {
  constexpr const char* fn = "select_instances";
  DType dt;
  const py::array a1 = primary_array(fn, "masks_1", masks_1, dt);
  const py::array a2 = float_array(fn, "masks_2", masks_2, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto m1 = view<T, 4>(a1, fn, "masks_1", kBNHW), m2 = view<T, 4>(a2, fn, "masks_2", kBNHW);
    Output<T, 4> o1({m1.size(0), std::max<Index>(max_per_image, 0), m1.size(2), m1.size(3)});
    Output<T, 4> o2({m1.size(0), std::max<Index>(max_per_image, 0), m1.size(2), m1.size(3)});
    InstanceBatch ib;
    {
      py::gil_scoped_release nogil;
      ib = select_instances<T>(m1, m2, max_per_image, o1.view, o2.view);
    }
    return py::make_tuple(ib, o1.array, o2.array);
  });
}

py::array gather_instances_py(const InstanceBatch& ib, py::object src) {
  constexpr const char* fn = "gather_instances";
  DType dt;
  const py::array a = primary_array(fn, "src", src, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto s = collapse_trailing<T, TensorView<const T, 3>>(a, fn, "src", 2);
    std::vector<py::ssize_t> shape{static_cast<py::ssize_t>(ib.total())};
    for (auto e : trailing_shape(a, 2)) shape.push_back(e);
    py::array_t<T> out(shape);
    const TensorView<T, 2> d(out.mutable_data(), {ib.total(), s.size(2)});
    {
      py::gil_scoped_release nogil;
      gather_instances<T>(ib, s, d);
    }
    return py::array(out);
  });
}

py::array scatter_instances_py(const InstanceBatch& ib, py::object src) {
  constexpr const char* fn = "scatter_instances";
  DType dt;
  const py::array a = primary_array(fn, "src", src, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto s = collapse_trailing<T, TensorView<const T, 2>>(a, fn, "src", 1);
    std::vector<py::ssize_t> shape{static_cast<py::ssize_t>(ib.batch), static_cast<py::ssize_t>(ib.slots)};
    for (auto e : trailing_shape(a, 1)) shape.push_back(e);
    py::array_t<T> out(shape);
    const TensorView<T, 3> d(out.mutable_data(), {ib.batch, ib.slots, s.size(1)});
    {
      py::gil_scoped_release nogil;
      scatter_instances<T>(ib, s, d);
    }
    return py::array(out);
  });
}

// ---------------------------------------------------------------------------------------------
// The whole instance-wise synthesis of a pair (eq. 7-20), both directions.

/// What InstanceWiseSynthesis and Objective share in Python: the frames of the pair (kept alive:
/// the engine holds views into them), stage A, and the per-direction intermediates. One engine per
/// scalar type, made on the first warp() of that dtype.
template <template <class> class Engine>
class PairEngine {
 public:
  PairEngine(const char* name, const std::string& preset, py::object options, py::kwargs kw)
      : name_(name), opt_(make_options(name, preset, options, kw)) {}

  const Options& options() const { return opt_; }

  void warp(py::object image_1, py::object image_2, py::object depth_1, py::object depth_2, py::object masks_1,
            py::object masks_2, py::object ego_pose_12, py::object ego_pose_21, py::object K) {
    const std::string fn_s = name_ + ".warp";
    const char* fn = fn_s.c_str();
    warped_ = evaluated_ = false;  // until this warp succeeds (the engine may hold views of new arrays)
    DType dt;
    std::vector<py::array> keep;
    keep.push_back(primary_array(fn, "image_1", image_1, dt));
    const char* names[] = {"image_2", "depth_1", "depth_2", "masks_1", "masks_2", "ego_pose_12", "ego_pose_21", "K"};
    py::object objs[] = {image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K};
    for (int i = 0; i < 8; ++i) keep.push_back(float_array(fn, names[i], objs[i], dt));
    dispatch(dt, [&](auto tag) {
      using T = decltype(tag);
      SynthesisInputs<T> in;
      in.image[0] = view<T, 4>(keep[0], fn, "image_1", kBCHW);
      in.image[1] = view<T, 4>(keep[1], fn, "image_2", kBCHW);
      in.depth[0] = view<T, 4>(keep[2], fn, "depth_1", kB1HW);
      in.depth[1] = view<T, 4>(keep[3], fn, "depth_2", kB1HW);
      in.masks[0] = view<T, 4>(keep[4], fn, "masks_1", kBNHW);
      in.masks[1] = view<T, 4>(keep[5], fn, "masks_2", kBNHW);
      in.ego_pose[0] = view<T, 2>(keep[6], fn, "ego_pose_12", kB6);
      in.ego_pose[1] = view<T, 2>(keep[7], fn, "ego_pose_21", kB6);
      in.K = intrinsics_view<T>(keep[8], in.image[0].size(0), fn);
      auto& e = engine<T>(true);
      {
        py::gil_scoped_release nogil;
        e.warp(in);
      }
      return 0;
    });
    dtype_ = dt;
    inputs_ = std::move(keep);
    object_pose_.clear();
    warped_ = true;
  }

  /// The intermediates (and, after stage B, the results) of direction d (source d, target 1 - d),
  /// copied out.
  py::dict direction(int d) {
    const std::string fn = name_ + ".direction";
    if (d != 0 && d != 1) value_error(fn.c_str(), cat("argument 'd' must be 0 or 1, got ", d));
    if (!warped_) value_error(fn.c_str(), "call warp() first");
    return dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      const auto& D = synthesis_of(engine<T>(false)).direction(d);
      py::dict out;
      out["background"] = copy(D.background);
      out["warped_image"] = copy(D.warped_image);
      out["warped_depth"] = copy(D.warped_depth);
      out["warped_valid"] = copy(D.warped_valid);
      out["warped_masks"] = copy(D.warped_masks);
      out["source_index"] = copy(D.source_index);
      if (evaluated_) {
        out["reconstruction"] = copy(D.reconstruction);
        out["valid_mask"] = copy(D.valid_mask);
        out["inconsistency"] = copy(D.inconsistency);
        out["weight"] = copy(D.weight);
        out["propagated_masks"] = copy(D.propagated_masks);
      }
      return out;
    });
  }

 protected:
  template <class T>
  static InstanceWiseSynthesis<T>& synthesis_of(InstanceWiseSynthesis<T>& s) {
    return s;
  }
  template <class T>
  static const InstanceWiseSynthesis<T>& synthesis_of(Objective<T>& o) {
    return o.synthesis();
  }

  template <class T>
  Engine<T>& engine(bool create) {
    auto& p = std::get<std::unique_ptr<Engine<T>>>(engines_);
    if (create && !p) p = std::make_unique<Engine<T>>(opt_);
    if (!p) value_error(name_.c_str(), "call warp() first");
    return *p;
  }

  template <class U, int N>
  static py::array copy(const Tensor<U, N>& t) {
    Output<U, N> out(t.shape());
    std::copy(t.data(), t.data() + t.numel(), out.array.mutable_data());
    return out.array;
  }

  /// The object poses of stage B, kept alive (the engine holds views of them).
  template <class T>
  std::array<TensorView<const T, 3>, 2> object_poses(const char* fn, py::object pose_0, py::object pose_1) {
    if (!warped_) value_error(fn, "call warp() first");
    evaluated_ = false;
    object_pose_ = {float_array(fn, "object_pose_0", pose_0, dtype_), float_array(fn, "object_pose_1", pose_1, dtype_)};
    return {view<T, 3>(object_pose_[0], fn, "object_pose_0", "(B, N, 6)"),
            view<T, 3>(object_pose_[1], fn, "object_pose_1", "(B, N, 6)")};
  }

  /// Gradient outputs shaped like the frames: depths (B, 1, H, W), ego poses (B, 6), object poses (B, N, 6).
  template <class T>
  struct PairGrads {
    Output<T, 4> depth[2];
    Output<T, 2> ego[2];
    Output<T, 3> object[2];
    PairGrads(Index B, Index N, Index H, Index W)
        : depth{Output<T, 4>({B, 1, H, W}), Output<T, 4>({B, 1, H, W})},
          ego{Output<T, 2>({B, 6}), Output<T, 2>({B, 6})},
          object{Output<T, 3>({B, N, 6}), Output<T, 3>({B, N, 6})} {}
  };

  /// A pair (direction 0, direction 1) of optional arrays.
  std::array<std::optional<py::array>, 2> pair_of(const char* fn, const char* name, py::object obj) const {
    if (obj.is_none()) return {};
    const py::sequence seq = obj.cast<py::sequence>();
    if (seq.size() != 2) value_error(fn, cat("argument '", name, "' must be a pair (direction 0, direction 1)"));
    return {optional_array(fn, name, seq[0], dtype_), optional_array(fn, name, seq[1], dtype_)};
  }

  std::string name_;
  Options opt_;
  DType dtype_ = DType::f32;
  bool warped_ = false, evaluated_ = false;
  std::vector<py::array> inputs_, object_pose_;
  std::tuple<std::unique_ptr<Engine<float>>, std::unique_ptr<Engine<double>>> engines_;
};

class PySynthesis : public PairEngine<InstanceWiseSynthesis> {
 public:
  PySynthesis(const std::string& preset, py::object options, py::kwargs kw)
      : PairEngine("InstanceWiseSynthesis", preset, options, kw) {}

  void reconstruct(py::object object_pose_0, py::object object_pose_1) {
    constexpr const char* fn = "InstanceWiseSynthesis.reconstruct";
    dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      const auto op = object_poses<T>(fn, object_pose_0, object_pose_1);
      auto& s = engine<T>(false);
      {
        py::gil_scoped_release nogil;
        s.reconstruct(op);
      }
      return 0;
    });
    evaluated_ = true;
  }

  /// Gradients of both directions' outputs -> (grad_depth_1, grad_depth_2, grad_ego_pose_12,
  /// grad_ego_pose_21, grad_object_pose_0, grad_object_pose_1). Each grad_* argument is a pair
  /// (direction 0, direction 1) of arrays or None.
  py::tuple backward(py::object grad_reconstruction, py::object grad_inconsistency, py::object grad_weight,
                     py::object grad_warped_image, py::object grad_warped_depth) {
    constexpr const char* fn = "InstanceWiseSynthesis.backward";
    if (!evaluated_) value_error(fn, "call warp() and reconstruct() first");
    const auto g_rec = pair_of(fn, "grad_reconstruction", grad_reconstruction);
    const auto g_inc = pair_of(fn, "grad_inconsistency", grad_inconsistency);
    const auto g_w = pair_of(fn, "grad_weight", grad_weight);
    const auto g_wi = pair_of(fn, "grad_warped_image", grad_warped_image);
    const auto g_wd = pair_of(fn, "grad_warped_depth", grad_warped_depth);
    return dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      auto& s = engine<T>(false);
      SynthesisGradOutputs<T> go;
      for (int d = 0; d < 2; ++d) {
        go.reconstruction[d] = view<T, 4>(g_rec[d], fn, "grad_reconstruction", kBCHW);
        go.inconsistency[d] = view<T, 4>(g_inc[d], fn, "grad_inconsistency", kB1HW);
        go.weight[d] = view<T, 4>(g_w[d], fn, "grad_weight", kB1HW);
        go.warped_image[d] = view<T, 4>(g_wi[d], fn, "grad_warped_image", kBCHW);
        go.warped_depth[d] = view<T, 4>(g_wd[d], fn, "grad_warped_depth", kB1HW);
      }
      const auto& D0 = s.direction(0);
      const auto sh = D0.warped_image.shape();
      PairGrads<T> g(sh[0], D0.warped_masks.shape()[1], sh[2], sh[3]);
      {
        py::gil_scoped_release nogil;
        s.backward(go, {{g.depth[0].view, g.depth[1].view}, {g.ego[0].view, g.ego[1].view},
                        {g.object[0].view, g.object[1].view}});
      }
      return py::make_tuple(g.depth[0].array, g.depth[1].array, g.ego[0].array, g.ego[1].array, g.object[0].array,
                            g.object[1].array);
    });
  }
};

class PyObjective : public PairEngine<Objective> {
 public:
  PyObjective(const std::string& preset, py::object options, py::kwargs kw)
      : PairEngine("Objective", preset, options, kw) {}

  /// Stage B with P^k_{t->s} of each direction, then every term of eq. 1.
  py::dict evaluate(py::object object_pose_0, py::object object_pose_1, double height_prior) {
    constexpr const char* fn = "Objective.evaluate";
    const ObjectiveTerms t = dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      const auto op = object_poses<T>(fn, object_pose_0, object_pose_1);
      auto& o = engine<T>(false);
      py::gil_scoped_release nogil;
      return o.evaluate(op, T(height_prior));
    });
    evaluated_ = true;
    return py::dict("reconstruction"_a = t.reconstruction, "geometric"_a = t.geometric,
                    "smoothness"_a = t.smoothness, "translation"_a = t.translation, "height"_a = t.height,
                    "total"_a = t.total);
  }

  /// d(grad_total * L)/d(inputs) -> (grad_depth_1, grad_depth_2, grad_ego_pose_12, grad_ego_pose_21,
  /// grad_object_pose_0, grad_object_pose_1, grad_height_prior).
  py::tuple backward(double grad_total, py::object extra_warped_image) {
    constexpr const char* fn = "Objective.backward";
    if (!evaluated_) value_error(fn, "call warp() and evaluate() first");
    const auto extra = pair_of(fn, "extra_warped_image", extra_warped_image);
    return dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      auto& o = engine<T>(false);
      std::array<TensorView<const T, 4>, 2> ex{view<T, 4>(extra[0], fn, "extra_warped_image", kBCHW),
                                               view<T, 4>(extra[1], fn, "extra_warped_image", kBCHW)};
      const auto& D0 = o.synthesis().direction(0);
      const auto sh = D0.warped_image.shape();
      PairGrads<T> g(sh[0], D0.warped_masks.shape()[1], sh[2], sh[3]);
      T g_height = T(0);
      ObjectiveGradients<T> og;
      og.depth = {g.depth[0].view, g.depth[1].view};
      og.ego_pose = {g.ego[0].view, g.ego[1].view};
      og.object_pose = {g.object[0].view, g.object[1].view};
      og.height_prior = &g_height;
      {
        py::gil_scoped_release nogil;
        o.backward(og, T(grad_total), ex);
      }
      return py::make_tuple(g.depth[0].array, g.depth[1].array, g.ego[0].array, g.ego[1].array, g.object[0].array,
                            g.object[1].array, double(g_height));
    });
  }
};

// ---------------------------------------------------------------------------------------------
// SSIM and the loss terms (eq. 21-25)

SsimConstants ssim_constants(double c1, double c2) {
  SsimConstants c;
  c.c1 = c1;
  c.c2 = c2;
  return c;
}

py::array ssim_py(py::object x, py::object y, double c1, double c2) {
  constexpr const char* fn = "ssim";
  DType dt;
  const py::array ax = primary_array(fn, "x", x, dt);
  const py::array ay = float_array(fn, "y", y, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto X = view<T, 4>(ax, fn, "x", kBCHW), Y = view<T, 4>(ay, fn, "y", kBCHW);
    Output<T, 4> out(X.shape());
    {
      py::gil_scoped_release nogil;
      ssim<T>(X, Y, out.view, ssim_workspace<T>(), ssim_constants(c1, c2));
    }
    return py::array(out.array);
  });
}

py::tuple ssim_backward_py(py::object x, py::object y, py::object grad_out, bool needs_x, bool needs_y, double c1,
                           double c2) {
  constexpr const char* fn = "ssim_backward";
  DType dt;
  const py::array ax = primary_array(fn, "x", x, dt);
  const py::array ay = float_array(fn, "y", y, dt);
  const py::array ag = float_array(fn, "grad_out", grad_out, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto X = view<T, 4>(ax, fn, "x", kBCHW), Y = view<T, 4>(ay, fn, "y", kBCHW);
    const auto G = view<T, 4>(ag, fn, "grad_out", kBCHW);
    auto gx = maybe_output<T, 4>(needs_x, X.shape());
    auto gy = maybe_output<T, 4>(needs_y, Y.shape());
    {
      py::gil_scoped_release nogil;
      ssim_backward<T>(X, Y, G, gx.view, gy.view, ssim_workspace<T>(), ssim_constants(c1, c2));
    }
    return py::make_tuple(gx.object(), gy.object());
  });
}

py::array photometric_error_py(py::object target, py::object synthesized, const std::string& preset,
                               py::object options, py::kwargs kw) {
  constexpr const char* fn = "photometric_error";
  const Options opt = make_options(fn, preset, options, kw);
  DType dt;
  const py::array at = primary_array(fn, "target", target, dt);
  const py::array as = float_array(fn, "synthesized", synthesized, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto I = view<T, 4>(at, fn, "target", kBCHW), Ih = view<T, 4>(as, fn, "synthesized", kBCHW);
    Output<T, 4> out({I.size(0), 1, I.size(2), I.size(3)});
    {
      py::gil_scoped_release nogil;
      photometric_error<T>(I, Ih, out.view, loss_workspace<T>(), opt);
    }
    return py::array(out.array);
  });
}

py::tuple photometric_error_backward_py(py::object target, py::object synthesized, py::object grad_out,
                                        bool needs_target, bool needs_synthesized, const std::string& preset,
                                        py::object options, py::kwargs kw) {
  constexpr const char* fn = "photometric_error_backward";
  const Options opt = make_options(fn, preset, options, kw);
  DType dt;
  const py::array at = primary_array(fn, "target", target, dt);
  const py::array as = float_array(fn, "synthesized", synthesized, dt);
  const py::array ag = float_array(fn, "grad_out", grad_out, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto I = view<T, 4>(at, fn, "target", kBCHW), Ih = view<T, 4>(as, fn, "synthesized", kBCHW);
    const auto G = view<T, 4>(ag, fn, "grad_out", kB1HW);
    auto gt = maybe_output<T, 4>(needs_target, I.shape());
    auto gs = maybe_output<T, 4>(needs_synthesized, Ih.shape());
    {
      py::gil_scoped_release nogil;
      photometric_error_backward<T>(I, Ih, G, gt.view, gs.view, loss_workspace<T>(), opt);
    }
    return py::make_tuple(gt.object(), gs.object());
  });
}

struct ReconstructionLossArrays {
  DType dt;
  py::array target, synthesized, weight, valid;
};

ReconstructionLossArrays reconstruction_loss_arrays(const char* fn, py::object target, py::object synthesized,
                                                    py::object weight, py::object valid) {
  ReconstructionLossArrays a;
  a.target = primary_array(fn, "target", target, a.dt);
  a.synthesized = float_array(fn, "synthesized", synthesized, a.dt);
  a.weight = float_array(fn, "weight", weight, a.dt);
  a.valid = float_array(fn, "valid", valid, a.dt);
  return a;
}

template <class T>
ReconstructionInputs<T> reconstruction_loss_inputs(const char* fn, const ReconstructionLossArrays& a) {
  return {view<T, 4>(a.target, fn, "target", kBCHW), view<T, 4>(a.synthesized, fn, "synthesized", kBCHW),
          view<T, 4>(a.weight, fn, "weight", kB1HW), view<T, 4>(a.valid, fn, "valid", kB1HW)};
}

py::object reconstruction_loss_py(py::object target, py::object synthesized, py::object weight, py::object valid,
                                  bool details, const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "reconstruction_loss";
  const Options opt = make_options(fn, preset, options, kw);
  const auto a = reconstruction_loss_arrays(fn, target, synthesized, weight, valid);
  return dispatch(a.dt, [&](auto tag) -> py::object {
    using T = decltype(tag);
    const auto in = reconstruction_loss_inputs<T>(fn, a);
    auto pe = maybe_output<T, 4>(details, {in.target.size(0), 1, in.target.size(2), in.target.size(3)});
    double loss;
    {
      py::gil_scoped_release nogil;
      loss = reconstruction_loss<T>(in, loss_workspace<T>(), opt, pe.view);
    }
    if (details) return py::make_tuple(loss, py::dict("photometric_map"_a = pe.array));
    return py::float_(loss);
  });
}

py::tuple reconstruction_loss_backward_py(py::object target, py::object synthesized, py::object weight,
                                          py::object valid, double grad_loss, bool needs_target,
                                          bool needs_synthesized, bool needs_weight, const std::string& preset,
                                          py::object options, py::kwargs kw) {
  constexpr const char* fn = "reconstruction_loss_backward";
  const Options opt = make_options(fn, preset, options, kw);
  const auto a = reconstruction_loss_arrays(fn, target, synthesized, weight, valid);
  return dispatch(a.dt, [&](auto tag) {
    using T = decltype(tag);
    const auto in = reconstruction_loss_inputs<T>(fn, a);
    auto gt = maybe_output<T, 4>(needs_target, in.target.shape());
    auto gs = maybe_output<T, 4>(needs_synthesized, in.synthesized.shape());
    auto gw = maybe_output<T, 4>(needs_weight, in.weight.shape());
    {
      py::gil_scoped_release nogil;
      reconstruction_loss_backward<T>(in, T(grad_loss), {gt.view, gs.view, gw.view}, loss_workspace<T>(), opt);
    }
    return py::make_tuple(gt.object(), gs.object(), gw.object());
  });
}

py::array depth_inconsistency_py(py::object depth_a, py::object depth_b, py::object mask) {
  constexpr const char* fn = "depth_inconsistency";
  DType dt;
  const py::array a = primary_array(fn, "depth_a", depth_a, dt);
  const py::array b = float_array(fn, "depth_b", depth_b, dt);
  const auto m = optional_array(fn, "mask", mask, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto A = view<T, 4>(a, fn, "depth_a", kB1HW), Bv = view<T, 4>(b, fn, "depth_b", kB1HW);
    const auto M = view<T, 4>(m, fn, "mask", kB1HW);
    Output<T, 4> out(A.shape());
    {
      py::gil_scoped_release nogil;
      depth_inconsistency<T>(A, Bv, M, out.view);
    }
    return py::array(out.array);
  });
}

py::tuple depth_inconsistency_backward_py(py::object depth_a, py::object depth_b, py::object grad_out,
                                          py::object mask, bool needs_a, bool needs_b) {
  constexpr const char* fn = "depth_inconsistency_backward";
  DType dt;
  const py::array a = primary_array(fn, "depth_a", depth_a, dt);
  const py::array b = float_array(fn, "depth_b", depth_b, dt);
  const py::array g = float_array(fn, "grad_out", grad_out, dt);
  const auto m = optional_array(fn, "mask", mask, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto A = view<T, 4>(a, fn, "depth_a", kB1HW), Bv = view<T, 4>(b, fn, "depth_b", kB1HW);
    const auto M = view<T, 4>(m, fn, "mask", kB1HW);
    const auto G = view<T, 4>(g, fn, "grad_out", kB1HW);
    auto ga = maybe_output<T, 4>(needs_a, A.shape());
    auto gb = maybe_output<T, 4>(needs_b, Bv.shape());
    {
      py::gil_scoped_release nogil;
      depth_inconsistency_backward<T>(A, Bv, M, G, ga.view, gb.view);
    }
    return py::make_tuple(ga.object(), gb.object());
  });
}

double geometric_consistency_loss_py(py::object ddiff, py::object mask) {
  constexpr const char* fn = "geometric_consistency_loss";
  DType dt;
  const py::array d = primary_array(fn, "ddiff", ddiff, dt);
  const py::array m = float_array(fn, "mask", mask, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto D = view<T, 4>(d, fn, "ddiff", kB1HW), M = view<T, 4>(m, fn, "mask", kB1HW);
    py::gil_scoped_release nogil;
    return geometric_consistency_loss<T>(D, M, loss_workspace<T>());
  });
}

py::array geometric_consistency_loss_backward_py(py::object ddiff, py::object mask, double grad_loss) {
  constexpr const char* fn = "geometric_consistency_loss_backward";
  DType dt;
  const py::array d = primary_array(fn, "ddiff", ddiff, dt);
  const py::array m = float_array(fn, "mask", mask, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto D = view<T, 4>(d, fn, "ddiff", kB1HW), M = view<T, 4>(m, fn, "mask", kB1HW);
    Output<T, 4> g(D.shape());
    {
      py::gil_scoped_release nogil;
      geometric_consistency_loss_backward<T>(D, M, T(grad_loss), g.view, loss_workspace<T>());
    }
    return py::array(g.array);
  });
}

double smoothness_loss_py(py::object depth, py::object image, const std::string& preset, py::object options,
                          py::kwargs kw) {
  constexpr const char* fn = "smoothness_loss";
  const Options opt = make_options(fn, preset, options, kw);
  DType dt;
  const py::array d = primary_array(fn, "depth", depth, dt);
  const py::array i = float_array(fn, "image", image, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto D = view<T, 4>(d, fn, "depth", kB1HW), I = view<T, 4>(i, fn, "image", kBCHW);
    py::gil_scoped_release nogil;
    return smoothness_loss<T>(D, I, loss_workspace<T>(), opt);
  });
}

py::array smoothness_loss_backward_py(py::object depth, py::object image, double grad_loss, const std::string& preset,
                                      py::object options, py::kwargs kw) {
  constexpr const char* fn = "smoothness_loss_backward";
  const Options opt = make_options(fn, preset, options, kw);
  DType dt;
  const py::array d = primary_array(fn, "depth", depth, dt);
  const py::array i = float_array(fn, "image", image, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    const auto D = view<T, 4>(d, fn, "depth", kB1HW), I = view<T, 4>(i, fn, "image", kBCHW);
    Output<T, 4> g(D.shape());
    {
      py::gil_scoped_release nogil;
      smoothness_loss_backward<T>(D, I, T(grad_loss), g.view, loss_workspace<T>(), opt);
    }
    return py::array(g.array);
  });
}

struct TranslationPriorArrays {
  DType dt;
  py::array translation, target_depth, target_masks, warped_depth, warped_masks, K;
};

TranslationPriorArrays translation_prior_arrays(const char* fn, py::object translation, py::object target_depth,
                                                py::object target_masks, py::object warped_depth,
                                                py::object warped_masks, py::object K) {
  TranslationPriorArrays a;
  a.translation = primary_array(fn, "translation", translation, a.dt);
  a.target_depth = float_array(fn, "target_depth", target_depth, a.dt);
  a.target_masks = float_array(fn, "target_masks", target_masks, a.dt);
  a.warped_depth = float_array(fn, "warped_depth", warped_depth, a.dt);
  a.warped_masks = float_array(fn, "warped_masks", warped_masks, a.dt);
  a.K = float_array(fn, "K", K, a.dt);
  return a;
}

template <class T>
TranslationPriorInputs<T> translation_prior_inputs(const char* fn, const TranslationPriorArrays& a) {
  TranslationPriorInputs<T> in;
  in.translation = view<T, 3>(a.translation, fn, "translation", "(B, N, 3)");
  in.target_depth = view<T, 4>(a.target_depth, fn, "target_depth", kB1HW);
  in.target_masks = view<T, 4>(a.target_masks, fn, "target_masks", kBNHW);
  in.warped_depth = view<T, 4>(a.warped_depth, fn, "warped_depth", kB1HW);
  in.warped_masks = view<T, 4>(a.warped_masks, fn, "warped_masks", kBNHW);
  in.K = intrinsics_view<T>(a.K, in.target_depth.size(0), fn);
  return in;
}

py::object translation_prior_loss_py(py::object translation, py::object target_depth, py::object target_masks,
                                     py::object warped_depth, py::object warped_masks, py::object K, bool details,
                                     const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "translation_prior_loss";
  const Options opt = make_options(fn, preset, options, kw);
  const auto a = translation_prior_arrays(fn, translation, target_depth, target_masks, warped_depth, warped_masks, K);
  return dispatch(a.dt, [&](auto tag) -> py::object {
    using T = decltype(tag);
    const auto in = translation_prior_inputs<T>(fn, a);
    const Index B = in.translation.size(0), N = in.translation.size(1);
    auto prior = maybe_output<T, 3>(details, {B, N, 3});
    auto valid = maybe_output<T, 2>(details, {B, N});
    double loss;
    {
      py::gil_scoped_release nogil;
      loss = translation_prior_loss<T>(in, loss_workspace<T>(), opt, {prior.view, valid.view});
    }
    if (details) return py::make_tuple(loss, py::dict("prior"_a = prior.array, "valid"_a = valid.array));
    return py::float_(loss);
  });
}

py::tuple translation_prior_loss_backward_py(py::object translation, py::object target_depth,
                                             py::object target_masks, py::object warped_depth,
                                             py::object warped_masks, py::object K, double grad_loss,
                                             bool needs_translation, bool needs_target_depth,
                                             bool needs_warped_depth, const std::string& preset, py::object options,
                                             py::kwargs kw) {
  constexpr const char* fn = "translation_prior_loss_backward";
  const Options opt = make_options(fn, preset, options, kw);
  const auto a = translation_prior_arrays(fn, translation, target_depth, target_masks, warped_depth, warped_masks, K);
  return dispatch(a.dt, [&](auto tag) {
    using T = decltype(tag);
    const auto in = translation_prior_inputs<T>(fn, a);
    auto gt = maybe_output<T, 3>(needs_translation, in.translation.shape());
    auto gtd = maybe_output<T, 4>(needs_target_depth, in.target_depth.shape());
    auto gwd = maybe_output<T, 4>(needs_warped_depth, in.warped_depth.shape());
    {
      py::gil_scoped_release nogil;
      translation_prior_loss_backward<T>(in, T(grad_loss), {gt.view, gtd.view, gwd.view}, loss_workspace<T>(), opt);
    }
    return py::make_tuple(gt.object(), gtd.object(), gwd.object());
  });
}

py::object height_loss_py(py::object depth, py::object masks, py::object K, double height_prior, bool details,
                          const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "height_loss";
  const Options opt = make_options(fn, preset, options, kw);
  DType dt;
  const py::array d = primary_array(fn, "depth", depth, dt);
  const py::array m = float_array(fn, "masks", masks, dt);
  const py::array k = float_array(fn, "K", K, dt);
  return dispatch(dt, [&](auto tag) -> py::object {
    using T = decltype(tag);
    HeightLossInputs<T> in;
    in.depth = view<T, 4>(d, fn, "depth", kB1HW);
    in.masks = view<T, 4>(m, fn, "masks", kBNHW);
    in.K = intrinsics_view<T>(k, in.depth.size(0), fn);
    in.height_prior = T(height_prior);
    const Index B = in.masks.size(0), N = in.masks.size(1);
    auto valid = maybe_output<T, 2>(details, {B, N});
    auto heights = maybe_output<T, 2>(details, {B, N});
    double loss;
    {
      py::gil_scoped_release nogil;
      loss = height_loss<T>(in, loss_workspace<T>(), opt, {valid.view, heights.view});
    }
    if (details) return py::make_tuple(loss, py::dict("valid"_a = valid.array, "pixel_height"_a = heights.array));
    return py::float_(loss);
  });
}

py::tuple height_loss_backward_py(py::object depth, py::object masks, py::object K, double height_prior,
                                  double grad_loss, bool needs_depth, const std::string& preset, py::object options,
                                  py::kwargs kw) {
  constexpr const char* fn = "height_loss_backward";
  const Options opt = make_options(fn, preset, options, kw);
  DType dt;
  const py::array d = primary_array(fn, "depth", depth, dt);
  const py::array m = float_array(fn, "masks", masks, dt);
  const py::array k = float_array(fn, "K", K, dt);
  return dispatch(dt, [&](auto tag) {
    using T = decltype(tag);
    HeightLossInputs<T> in;
    in.depth = view<T, 4>(d, fn, "depth", kB1HW);
    in.masks = view<T, 4>(m, fn, "masks", kBNHW);
    in.K = intrinsics_view<T>(k, in.depth.size(0), fn);
    in.height_prior = T(height_prior);
    auto gd = maybe_output<T, 4>(needs_depth, in.depth.shape());
    T g_prior = T(0);
    {
      py::gil_scoped_release nogil;
      height_loss_backward<T>(in, T(grad_loss), {gd.view, &g_prior}, loss_workspace<T>(), opt);
    }
    return py::make_tuple(gd.object(), double(g_prior));
  });
}

}  // namespace
}  // namespace insta_dm::python

// ---------------------------------------------------------------------------------------------

PYBIND11_MODULE(_insta_dm, m) {
  using namespace insta_dm;
  using namespace insta_dm::python;
  m.doc() = "insta_dm: instance-wise depth and motion geometry and losses with analytic derivatives "
            "(numpy bindings; see insta_dm.torch for autograd Functions).";
  m.attr("__version__") = "0.1.0";

  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const std::invalid_argument& e) {
      PyErr_SetString(PyExc_ValueError, e.what());
    }
  });

  // Options
  py::class_<Options>(m, "Options",
                      "Every convention on which the paper and the released code differ (insta_dm::Options).\n"
                      "Options(preset='paper', **overrides); fields as in options.hpp, enums as strings.")
      .def(py::init([](const std::string& preset, py::kwargs kw) {
             return make_options("Options", preset, py::none(), kw);
           }),
           "preset"_a = "paper")
      .def_static("paper", &Options::paper)
      .def_static("reference", &Options::reference)
      .def("to_dict", &options_dict)
      .def("replace",
           [](const Options& o, py::kwargs kw) {
             return make_options("Options.replace", "paper", py::cast(o), kw);
           })
      .def("__repr__",
           [](const Options& o) { return "insta_dm.Options(**" + std::string(py::repr(options_dict(o))) + ")"; })
      .def("__eq__", [](const Options& a, const Options& b) { return options_dict(a).equal(options_dict(b)); })
      .def(py::pickle([](const Options& o) { return options_dict(o); },
                      [](py::dict d) {
                        py::kwargs kw;
                        for (auto item : d) kw[item.first] = item.second;
                        return make_options("Options", "paper", py::none(), kw);
                      }));

  m.def(
      "options",
      [](const std::string& preset, py::object options, py::kwargs kw) {
        return options_dict(make_options("options", preset, options, kw));
      },
      "The resolved options of a call with these arguments, as a dict.", "preset"_a = "paper",
      "options"_a = py::none());

  // Threads
  m.def("set_num_threads", &insta_dm::set_num_threads, "n"_a,
        "Sets the number of OpenMP threads of the library's pixel loops (no effect without OpenMP).");
  m.def("get_num_threads", &insta_dm::max_threads, "The number of threads the next parallel loop will use.");
  m.def("has_openmp", [] { return insta_dm::has_openmp(); }, "True when the extension was built with OpenMP.");

  // Small geometry
  m.def("pose_vec2mat", &pose_vec2mat_py, "pose"_a,
        "[R | t] (B, 3, 4) from pose vectors [tx, ty, tz, rx, ry, rz] (B, 6), R = Rx Ry Rz; (6,) -> (3, 4).");
  m.def("pose_mat2vec", &pose_mat2vec_py, "P"_a, "The inverse of pose_vec2mat: (B, 3, 4) -> (B, 6).");
  m.def("euler2mat", &euler2mat_py, "euler"_a, "R = Rx(rx) Ry(ry) Rz(rz): (B, 3) -> (B, 3, 3).");
  m.def("mat2euler", &mat2euler_py, "R"_a, "The exact inverse of euler2mat: (B, 3, 3) -> (B, 3).");
  m.def("pose_inverse", &pose_inverse_py, "pose"_a, "P_{b->a} from P_{a->b}, as pose vectors (B, 6).");
  m.def("pose_compose", &pose_compose_py, "pose_bc"_a, "pose_ab"_a, "P_{a->c} = P_{b->c} o P_{a->b} (B, 6).");
  m.def("upsample_intrinsics", &upsample_intrinsics_py, "K"_a, "alpha"_a = py::none(), "convention"_a = py::none(),
        py::kw_only(), "preset"_a = "paper", "options"_a = py::none(),
        "K^up of eq. 4 for a depth map upsampled by alpha (default: the preset's upsample). "
        "convention 'exact': c' = alpha c + (alpha - 1)/2; 'reference': c' = alpha c (default: the preset's). "
        "K (3, 3) or (B, 3, 3).");
  m.def("scale_intrinsics", &scale_intrinsics_py, "K"_a, "sx"_a, "sy"_a, "convention"_a = py::none(), py::kw_only(),
        "preset"_a = "paper", "options"_a = py::none(), "K of the same camera after resizing by (sx, sy).");

  // Inverse warp
  m.def("inverse_warp", &inverse_warp_py, "image"_a, "depth"_a, "pose"_a, "K"_a, "ref_depth"_a = py::none(),
        py::kw_only(), "preset"_a = "paper", "options"_a = py::none(),
        "Inverse warp, eq. 2: image (B, C, H, W) of the source, depth (B, 1, H, W) of the target, pose = "
        "P_{t->s} (B, 6), K (B, 3, 3) or (3, 3), ref_depth (B, Cr, H, W) an optional source map sampled at the "
        "same points. Returns (warped, valid, computed_depth[, sampled_ref]). Options: padding, min_depth.");
  m.def("inverse_warp_backward", &inverse_warp_backward_py, "image"_a, "depth"_a, "pose"_a, "K"_a,
        "grad_warped"_a = py::none(), "grad_computed_depth"_a = py::none(), "ref_depth"_a = py::none(),
        "grad_sampled_ref"_a = py::none(), py::kw_only(), "needs_image"_a = true, "needs_depth"_a = true,
        "needs_pose"_a = true, "needs_ref_depth"_a = true, "preset"_a = "paper", "options"_a = py::none(),
        "The analytic backward of inverse_warp: upstream gradients (None = 0) -> "
        "(grad_image, grad_depth, grad_pose, grad_ref_depth), None where not asked for.");

  // Forward warp
  m.def("forward_warp", &forward_warp_py, "image"_a, "depth"_a, "pose"_a, "K"_a, "alpha"_a = py::none(),
        "masks"_a = py::none(), py::kw_only(), "preset"_a = "paper", "options"_a = py::none(),
        "Forward warp, eq. 3-6: image (B, C, H, W) and depth (B, 1, H, W) of the source, pose = P_{s->t} (B, 6), "
        "K, alpha the depth upsampling (default: the preset's), masks (B, N, H, W) optional. Returns "
        "(warped, depth, valid, source_index[, masks]); source_index (int32) is what the backward needs. "
        "Options: splat_rounding, forward_image, intrinsics, min_depth, padding (inverse_resample mode).");
  m.def("forward_warp_backward", &forward_warp_backward_py, "image"_a, "depth"_a, "pose"_a, "K"_a, "splat_depth"_a,
        "source_index"_a, "grad_warped"_a = py::none(), "grad_depth"_a = py::none(), "alpha"_a = py::none(),
        py::kw_only(), "needs_image"_a = true, "needs_depth"_a = true, "needs_pose"_a = true, "preset"_a = "paper",
        "options"_a = py::none(),
        "The analytic backward of forward_warp with its winners fixed (splat_depth and source_index from the "
        "forward): -> (grad_image, grad_depth, grad_pose). detach_forward_warp gives zero depth and pose grads.");

  // Masks
  m.def("background_mask", &background_mask_py, "masks_1"_a, "masks_2"_a,
        "M^0 = (1 - U_k M^k_1)(1 - U_k M^k_2), eq. 7: (B, N1, H, W), (B, N2, H, W) -> (B, 1, H, W).");
  m.def("apply_mask", &apply_mask_py, "image"_a, "mask"_a, "mask (B, 1, H, W) * image (B, C, H, W), eq. 8.");
  m.def("instance_images", &instance_images_py, "image"_a, "masks"_a,
        "M^k * I per instance (eq. 11 inputs): (B, C, H, W), (B, N, H, W) -> (B, N, C, H, W).");
  m.def("instance_images_backward", &instance_images_backward_py, "masks"_a, "grad_out"_a,
        "sum_k M^k * grad_out_k -> (B, C, H, W).");
  m.def("round_masks", &round_masks_py, "masks"_a, "rounding"_a = py::none(), py::kw_only(), "inplace"_a = false,
        "preset"_a = "paper", "options"_a = py::none(),
        "Warped masks back to {0, 1} (eq. 15): 'ceil' (paper) or 'round' (reference, half to even). "
        "Returns a rounded copy, or rounds `masks` in place with inplace=True.");

  // Instance-wise reconstruction
  m.def("instance_reconstruction", &instance_reconstruction_py, "source_image"_a, "source_depth"_a,
        "target_depth"_a, "background"_a, "ego_pose"_a, "warped_image"_a, "warped_depth"_a, "warped_masks"_a,
        "object_pose"_a, "K"_a, py::kw_only(), "preset"_a = "paper", "options"_a = py::none(),
        "Stage B of the instance-wise synthesis, eq. 12-20 -> (reconstruction, valid_mask, inconsistency, weight, "
        "propagated_masks). ego_pose = P^0_{t->s} (B, 6), object_pose = P^k_{t->s} (B, N, 6).");
  m.def("instance_reconstruction_backward", &instance_reconstruction_backward_py, "source_image"_a,
        "source_depth"_a, "target_depth"_a, "background"_a, "ego_pose"_a, "warped_image"_a, "warped_depth"_a,
        "warped_masks"_a, "object_pose"_a, "K"_a, "grad_reconstruction"_a = py::none(),
        "grad_inconsistency"_a = py::none(), "grad_weight"_a = py::none(), py::kw_only(),
        "needs_source_image"_a = true, "needs_source_depth"_a = true, "needs_target_depth"_a = true,
        "needs_ego_pose"_a = true, "needs_warped_image"_a = true, "needs_warped_depth"_a = true,
        "needs_object_pose"_a = true, "preset"_a = "paper", "options"_a = py::none(),
        "The analytic backward of instance_reconstruction -> (grad_source_image, grad_source_depth, "
        "grad_target_depth, grad_ego_pose, grad_warped_image, grad_warped_depth, grad_object_pose).");

  // Instance-wise mini-batch re-arrangement
  py::class_<InstanceBatch>(m, "InstanceBatch",
                            "Where each re-arranged instance of a mini-batch lives in the (B, N) slot layout "
                            "(paper §3.3); made by select_instances.")
      .def_readonly("batch", &InstanceBatch::batch)
      .def_readonly("slots", &InstanceBatch::slots)
      .def_readonly("image", &InstanceBatch::image)
      .def_readonly("slot", &InstanceBatch::slot)
      .def_readonly("source", &InstanceBatch::source)
      .def_readonly("pixels", &InstanceBatch::pixels)
      .def_readonly("count", &InstanceBatch::count)
      .def_property_readonly("total", &InstanceBatch::total)
      .def("gradient_scale", &InstanceBatch::gradient_scale, "i"_a,
           "1 / (pixels_i * total): the per-instance gradient normalisation of §3.3.")
      .def("__len__", &InstanceBatch::total)
      .def("__repr__", [](const InstanceBatch& ib) {
        return cat("insta_dm.InstanceBatch(batch=", ib.batch, ", slots=", ib.slots, ", total=", ib.total(), ")");
      });
  m.def("select_instances", &select_instances_py, "masks_1"_a, "masks_2"_a, "max_per_image"_a,
        "Keeps per image the at most max_per_image largest instances present in both frames: -> (InstanceBatch, "
        "masks_1 (B, max_per_image, H, W), masks_2 (B, max_per_image, H, W)).");
  m.def("gather_instances", &gather_instances_py, "batch"_a, "src"_a,
        "Slot layout -> re-arranged: src (B, N, ...) -> (total, ...).");
  m.def("scatter_instances", &scatter_instances_py, "batch"_a, "src"_a,
        "Re-arranged -> slot layout (the adjoint of gather_instances): src (total, ...) -> (B, N, ...), empty "
        "slots 0 (the identity motion for poses).");

  const char* warp_doc = "Stage A for both directions: background masks, forward-warped images, depths, rounded masks.";
  const char* direction_doc =
      "The intermediates of direction d (0: frame 1 -> 2, 1: 2 -> 1) as a dict of copies: background, warped_image "
      "(the Obj-PoseNet input), warped_depth, warped_valid, warped_masks, source_index, and after stage B "
      "reconstruction, valid_mask, inconsistency, weight, propagated_masks.";
  py::class_<PySynthesis>(m, "InstanceWiseSynthesis",
                          "The instance-wise synthesis of a pair in both directions (eq. 7-20): warp(), then "
                          "reconstruct(object_pose_0, object_pose_1), then backward(...). Direction d "
                          "synthesises frame 1 - d from frame d (0: 1 -> 2, 1: 2 -> 1).")
      .def(py::init<const std::string&, py::object, py::kwargs>(), "preset"_a = "paper", "options"_a = py::none())
      .def_property_readonly("options", &PySynthesis::options)
      .def("warp", &PySynthesis::warp, "image_1"_a, "image_2"_a, "depth_1"_a, "depth_2"_a, "masks_1"_a, "masks_2"_a,
           "ego_pose_12"_a, "ego_pose_21"_a, "K"_a, warp_doc)
      .def("reconstruct", &PySynthesis::reconstruct, "object_pose_0"_a, "object_pose_1"_a,
           "Stage B with P^k_{t->s} (B, N, 6) of each direction.")
      .def("direction", &PySynthesis::direction, "d"_a, direction_doc)
      .def("backward", &PySynthesis::backward, "grad_reconstruction"_a = py::none(),
           "grad_inconsistency"_a = py::none(), "grad_weight"_a = py::none(), "grad_warped_image"_a = py::none(),
           "grad_warped_depth"_a = py::none(),
           "Each argument: a pair (direction 0, direction 1) of upstream gradients (arrays or None). Returns "
           "(grad_depth_1, grad_depth_2, grad_ego_pose_12, grad_ego_pose_21, grad_object_pose_0, "
           "grad_object_pose_1).");

  py::class_<PyObjective>(m, "Objective",
                          "The training objective of eq. 1 for a pair, both directions: warp(...) (stage A; the "
                          "Obj-PoseNet inputs are then in direction(d)['warped_image']), evaluate(object_pose_0, "
                          "object_pose_1, height_prior) -> the terms, backward(grad_total=1) -> the gradients of "
                          "both depths, both ego-motions, the object motions and the height prior. Weights and "
                          "forms from the options (preset='paper' or 'reference').")
      .def(py::init<const std::string&, py::object, py::kwargs>(), "preset"_a = "paper", "options"_a = py::none())
      .def_property_readonly("options", &PyObjective::options)
      .def("warp", &PyObjective::warp, "image_1"_a, "image_2"_a, "depth_1"_a, "depth_2"_a, "masks_1"_a, "masks_2"_a,
           "ego_pose_12"_a, "ego_pose_21"_a, "K"_a, warp_doc)
      .def("direction", &PyObjective::direction, "d"_a, direction_doc)
      .def("evaluate", &PyObjective::evaluate, "object_pose_0"_a, "object_pose_1"_a, "height_prior"_a,
           "-> dict(reconstruction, geometric, smoothness, translation, height, total): the unweighted terms "
           "and the weighted total.")
      .def("backward", &PyObjective::backward, "grad_total"_a = 1.0, "extra_warped_image"_a = py::none(),
           "-> (grad_depth_1, grad_depth_2, grad_ego_pose_12, grad_ego_pose_21, grad_object_pose_0, "
           "grad_object_pose_1, grad_height_prior). extra_warped_image: an optional pair of gradients reaching "
           "the forward-warped images through the Obj-PoseNet input (eq. 11).");

  // SSIM and losses
  const double c1 = SsimConstants{}.c1, c2 = SsimConstants{}.c2;
  m.def("ssim", &ssim_py, "x"_a, "y"_a, py::kw_only(), "c1"_a = c1, "c2"_a = c2,
        "The SSIM map (B, C, H, W) of x and y: 3x3 box filter, reflection padding, C1 = 0.01^2, C2 = 0.03^2.");
  m.def("ssim_backward", &ssim_backward_py, "x"_a, "y"_a, "grad_out"_a, py::kw_only(), "needs_x"_a = true,
        "needs_y"_a = true, "c1"_a = c1, "c2"_a = c2, "-> (grad_x, grad_y).");
  m.def("photometric_error", &photometric_error_py, "target"_a, "synthesized"_a, py::kw_only(), "preset"_a = "paper",
        "options"_a = py::none(),
        "Per-pixel photometric error of eq. 21 (B, 1, H, W); options photometric, ssim_gamma.");
  m.def("photometric_error_backward", &photometric_error_backward_py, "target"_a, "synthesized"_a, "grad_out"_a,
        py::kw_only(), "needs_target"_a = true, "needs_synthesized"_a = true, "preset"_a = "paper",
        "options"_a = py::none(), "-> (grad_target, grad_synthesized).");
  m.def("reconstruction_loss", &reconstruction_loss_py, "target"_a, "synthesized"_a, "weight"_a, "valid"_a,
        py::kw_only(), "details"_a = false, "preset"_a = "paper", "options"_a = py::none(),
        "L_r of eq. 21: sum(V pe) / sum(M) (0 when sum(M) <= 0). details=True: (loss, {'photometric_map'}).");
  m.def("reconstruction_loss_backward", &reconstruction_loss_backward_py, "target"_a, "synthesized"_a, "weight"_a,
        "valid"_a, "grad_loss"_a = 1.0, py::kw_only(), "needs_target"_a = true, "needs_synthesized"_a = true,
        "needs_weight"_a = true, "preset"_a = "paper", "options"_a = py::none(),
        "-> (grad_target, grad_synthesized, grad_weight).");
  m.def("depth_inconsistency", &depth_inconsistency_py, "depth_a"_a, "depth_b"_a, "mask"_a = py::none(),
        "D^diff of eq. 17-18: M clamp(|Da - Db| / (Da + Db), 0, 1), (B, 1, H, W).");
  m.def("depth_inconsistency_backward", &depth_inconsistency_backward_py, "depth_a"_a, "depth_b"_a, "grad_out"_a,
        "mask"_a = py::none(), py::kw_only(), "needs_a"_a = true, "needs_b"_a = true, "-> (grad_a, grad_b).");
  m.def("geometric_consistency_loss", &geometric_consistency_loss_py, "ddiff"_a, "mask"_a,
        "L_g of eq. 22: sum(M D^diff) / sum(M).");
  m.def("geometric_consistency_loss_backward", &geometric_consistency_loss_backward_py, "ddiff"_a, "mask"_a,
        "grad_loss"_a = 1.0, "-> grad_ddiff.");
  m.def("smoothness_loss", &smoothness_loss_py, "depth"_a, "image"_a, py::kw_only(), "preset"_a = "paper",
        "options"_a = py::none(), "L_s of eq. 23 (option smoothness='paper'|'reference').");
  m.def("smoothness_loss_backward", &smoothness_loss_backward_py, "depth"_a, "image"_a, "grad_loss"_a = 1.0,
        py::kw_only(), "preset"_a = "paper", "options"_a = py::none(), "-> grad_depth.");
  m.def("translation_prior_loss", &translation_prior_loss_py, "translation"_a, "target_depth"_a, "target_masks"_a,
        "warped_depth"_a, "warped_masks"_a, "K"_a, py::kw_only(), "details"_a = false, "preset"_a = "paper",
        "options"_a = py::none(),
        "L_t of eq. 24, summed over the batch. details=True: (loss, {'prior', 'valid'}).");
  m.def("translation_prior_loss_backward", &translation_prior_loss_backward_py, "translation"_a, "target_depth"_a,
        "target_masks"_a, "warped_depth"_a, "warped_masks"_a, "K"_a, "grad_loss"_a = 1.0, py::kw_only(),
        "needs_translation"_a = true, "needs_target_depth"_a = true, "needs_warped_depth"_a = true,
        "preset"_a = "paper", "options"_a = py::none(),
        "-> (grad_translation, grad_target_depth, grad_warped_depth); option translation_prior_constant.");
  m.def("height_loss", &height_loss_py, "depth"_a, "masks"_a, "K"_a, "height_prior"_a, py::kw_only(),
        "details"_a = false, "preset"_a = "paper", "options"_a = py::none(),
        "L_h of eq. 25 (per-instance form), mean over valid instances. Options pixel_height 'rows_spanned' "
        "(paper) | 'max_minus_min' (reference), height_detach_mean_depth. details=True: (loss, {'valid', "
        "'pixel_height'}).");
  m.def("height_loss_backward", &height_loss_backward_py, "depth"_a, "masks"_a, "K"_a, "height_prior"_a,
        "grad_loss"_a = 1.0, py::kw_only(), "needs_depth"_a = true, "preset"_a = "paper", "options"_a = py::none(),
        "-> (grad_depth, grad_height_prior); options pixel_height, height_detach_mean_depth.");
}
