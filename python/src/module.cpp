// python/src/module.cpp: the pybind11 extension `insta_dm._insta_dm`, re-exported by the package
// `insta_dm` (python/insta_dm/__init__.py). Each concept is bound in its own translation unit
// (common.hpp lists them); how arrays, options, errors and threads work is in common.hpp.
#include <exception>
#include <stdexcept>

#include "common.hpp"

PYBIND11_MODULE(_insta_dm, m) {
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

  bind_options(m);
  bind_geometry(m);
  bind_warp(m);
  bind_synthesis(m);
  bind_objective(m);
  bind_training_objective(m);
  bind_losses(m);
  bind_eval(m);
  bind_tracking(m);
}
