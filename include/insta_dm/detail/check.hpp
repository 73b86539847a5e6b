// insta_dm/detail/check.hpp: argument validation with messages that name the argument, what was
// expected and what was given (docs/conventions.md, "Errors").
#pragma once

#include <array>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <string>

#include "../tensor.hpp"

namespace insta_dm::detail {

/// Extent placeholder in an expected shape: any size is accepted.
constexpr Index kAny = -1;

[[noreturn]] inline void fail(const std::string& function, const std::string& message) {
  throw std::invalid_argument(function + ": " + message);
}

template <std::size_t N>
std::string expected_string(const std::array<Index, N>& shape) {
  std::ostringstream os;
  os << '(';
  for (std::size_t d = 0; d < N; ++d) {
    os << (d ? ", " : "");
    if (shape[d] == kAny)
      os << '*';
    else
      os << shape[d];
  }
  os << ')';
  return os.str();
}

/// Throws unless `view` is defined and its shape matches `expected` (kAny matches any extent).
template <class T, int N>
void check_shape(const char* function, const char* name, const TensorView<T, N>& view,
                 const std::array<Index, static_cast<std::size_t>(N)>& expected) {
  if (!view.defined()) fail(function, std::string("argument '") + name + "' is required but was not given");
  for (int d = 0; d < N; ++d) {
    if (view.size(d) < 0 || (expected[d] != kAny && view.size(d) != expected[d])) {
      fail(function, std::string("argument '") + name + "' has shape " + shape_string(view.shape()) +
                         ", expected " + expected_string(expected));
    }
  }
  if (view.numel() > 0 && view.data() == nullptr)
    fail(function, std::string("argument '") + name + "' has shape " + shape_string(view.shape()) + " but no data");
}

/// As check_shape, for an optional argument: an undefined view passes.
template <class T, int N>
void check_optional_shape(const char* function, const char* name, const TensorView<T, N>& view,
                          const std::array<Index, static_cast<std::size_t>(N)>& expected) {
  if (view.defined()) check_shape(function, name, view, expected);
}

template <class T>
void check_positive_finite(const char* function, const char* name, T value) {
  using std::isfinite;
  if (!(isfinite(value) && value > T(0))) {
    std::ostringstream os;
    os << "argument '" << name << "' must be finite and > 0, got " << value;
    fail(function, os.str());
  }
}

}  // namespace insta_dm::detail
