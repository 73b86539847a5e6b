// python/src/common.cpp: messages and numpy arguments -> arrays of the call's dtype (common.hpp).
#include "common.hpp"

namespace insta_dm::python {

[[noreturn]] void value_error(const char* fn, const std::string& msg) { throw py::value_error(cat(fn, ": ", msg)); }

std::string shape_of(const py::array& a) {
  std::ostringstream os;
  os << '(';
  for (py::ssize_t d = 0; d < a.ndim(); ++d) os << (d ? ", " : "") << a.shape(d);
  if (a.ndim() == 1) os << ',';
  os << ')';
  return os.str();
}

namespace {

const char* dtype_name(DType d) { return d == DType::f32 ? "float32" : "float64"; }

std::string dtype_str(const py::dtype& dt) { return dt.attr("name").cast<std::string>(); }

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

}  // namespace

py::object numpy() { return py::module_::import("numpy"); }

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

}  // namespace insta_dm::python
