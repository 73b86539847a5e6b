// python/src/options.cpp: insta_dm::Options from Python (preset, options=, keyword overrides), and
// the bindings of Options, options() and the thread settings.
#include <limits>

#include <insta_dm/parallel.hpp>

#include "common.hpp"

namespace insta_dm::python {
namespace {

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
const EnumEntry<GeometricSupport> kGeometricSupport[] = {{"all", GeometricSupport::all},
                                                         {"background", GeometricSupport::background}};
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

}  // namespace

double double_from(py::handle v, const char* fn, const char* what) {
  if (py::isinstance<py::bool_>(v) || !(py::isinstance<py::float_>(v) || py::isinstance<py::int_>(v) ||
                                         py::hasattr(v, "__float__")))
    value_error(fn, cat("option '", what, "' must be a number"));
  return py::float_(py::reinterpret_borrow<py::object>(v)).cast<double>();
}

int int_from(py::handle v, const char* fn, const char* what) {
  if (py::isinstance<py::bool_>(v) || !py::hasattr(v, "__index__"))
    value_error(fn, cat("option '", what, "' must be an integer"));
  const py::int_ i(py::reinterpret_borrow<py::object>(v));
  int overflow = 0;
  const long long x = PyLong_AsLongLongAndOverflow(i.ptr(), &overflow);
  if (overflow != 0 || x < std::numeric_limits<int>::min() || x > std::numeric_limits<int>::max())
    value_error(fn, cat("option '", what, "' must fit a 32-bit int, got ", py::str(py::handle(i)).cast<std::string>()));
  return static_cast<int>(x);
}

namespace {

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
  } else if (key == "geometric_support") {
    opt.geometric_support = enum_from(kGeometricSupport, v, fn, k);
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
                  "geometric_support"_a = enum_name(kGeometricSupport, o.geometric_support),
                  "background_validity"_a = enum_name(kBackgroundValidity, o.background_validity),
                  "smoothness"_a = enum_name(kSmoothness, o.smoothness),
                  "height_detach_mean_depth"_a = o.height_detach_mean_depth,
                  "pixel_height"_a = enum_name(kPixelHeight, o.pixel_height),
                  "translation_prior_constant"_a = o.translation_prior_constant, "weights"_a = w);
}

}  // namespace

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

IntrinsicsConvention intrinsics_from(py::handle v, const char* fn, const char* what) {
  return enum_from(kIntrinsics, v, fn, what);
}

MaskRounding mask_rounding_from(py::handle v, const char* fn, const char* what) {
  return enum_from(kMaskRounding, v, fn, what);
}

void bind_options(py::module_& m) {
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
  m.def(
      "set_num_threads",
      [](py::handle n) {
        const char* fn = "set_num_threads";
        if (py::isinstance<py::bool_>(n) || !py::hasattr(n, "__index__")) value_error(fn, "argument 'n' must be an integer");
        const py::int_ i(py::reinterpret_borrow<py::object>(n));
        int overflow = 0;
        const long long x = PyLong_AsLongLongAndOverflow(i.ptr(), &overflow);
        if (overflow != 0 || x < 1 || x > insta_dm::max_num_threads())  // the library's message, for any Python int
          value_error(fn, cat("argument 'n' must be in [1, ", insta_dm::max_num_threads(), "], got ", py::str(py::handle(i)).cast<std::string>()));
        insta_dm::set_num_threads(static_cast<int>(x));
      },
      "n"_a,
      "Sets the number of OpenMP threads of the library's pixel loops, n in [1, max_num_threads()] (no effect "
      "without OpenMP).");
  m.def("max_num_threads", &insta_dm::max_num_threads,
        "The most threads set_num_threads accepts: 1024, or OMP_THREAD_LIMIT if lower.");
  m.def("get_num_threads", &insta_dm::max_threads, "The number of threads the next parallel loop will use.");
  m.def("has_openmp", [] { return insta_dm::has_openmp(); }, "True when the extension was built with OpenMP.");
}

}  // namespace insta_dm::python
