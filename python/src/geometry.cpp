// python/src/geometry.cpp: the small geometry (poses, rotations, intrinsics), batched over a
// leading dimension or not: (B, r, c) -> (B, r', c'), (r, c) -> (r', c'); vectors are (B, r) or (r,).
#include <insta_dm/camera.hpp>
#include <insta_dm/se3.hpp>

#include "common.hpp"

namespace insta_dm::python {
namespace {

/// `a` as (B, R, C) or (R, C) (C == 1: (B, R) or (R,)) -> B fixed-size matrices; `batched` says which.
template <class T, int R, int C>
std::vector<Eigen::Matrix<T, R, C>> read_batch(const py::array& a, const char* fn, const char* name, bool& batched) {
  constexpr int rank = C == 1 ? 1 : 2;  // of one element
  const std::string expected = C == 1 ? cat("(", R, ",) or (B, ", R, ")")
                                      : cat("(", R, ", ", C, ") or (B, ", R, ", ", C, ")");
  batched = a.ndim() == rank + 1;
  if (a.ndim() != rank && !batched)
    value_error(fn, cat("argument '", name, "' must have shape ", expected, ", got ", shape_of(a)));
  // As (B, R, C): an unbatched array gets B = 1, a vector C = 1 (both with stride 0).
  TensorView<const T, 3> v;
  if (a.ndim() == 3) {
    v = view<T, 3>(a, fn, name, "");
  } else if (a.ndim() == 2) {
    const auto w = view<T, 2>(a, fn, name, "");
    v = C == 1 ? TensorView<const T, 3>(w.data(), {w.size(0), w.size(1), 1}, {w.stride(0), w.stride(1), 0})
               : TensorView<const T, 3>(w.data(), {1, w.size(0), w.size(1)}, {0, w.stride(0), w.stride(1)});
  } else {
    const auto w = view<T, 1>(a, fn, name, "");
    v = TensorView<const T, 3>(w.data(), {1, w.size(0), 1}, {0, w.stride(0), 0});
  }
  if (v.size(1) != R || v.size(2) != C)
    value_error(fn, cat("argument '", name, "' must have shape ", expected, ", got ", shape_of(a)));
  std::vector<Eigen::Matrix<T, R, C>> out(static_cast<std::size_t>(v.size(0)));
  for (Index b = 0; b < v.size(0); ++b)
    for (Index i = 0; i < R; ++i)
      for (Index j = 0; j < C; ++j) out[static_cast<std::size_t>(b)](i, j) = v(b, i, j);
  return out;
}

/// f(b) for b < n, each a fixed-size matrix, as (n, r, c) (or (r, c) when not batched); column
/// vectors as (n, r) (or (r,)). The shape comes from f's type, so an empty batch keeps it.
template <class T, class F>
py::array write_batch(std::size_t n, bool batched, F&& f) {
  using M = std::decay_t<decltype(f(std::size_t{0}))>;
  constexpr py::ssize_t r = M::RowsAtCompileTime, c = M::ColsAtCompileTime;
  std::vector<py::ssize_t> shape{static_cast<py::ssize_t>(n), r};
  if (c != 1) shape.push_back(c);
  py::array_t<T> out(shape);
  T* p = out.mutable_data();
  for (std::size_t b = 0; b < n; ++b) {
    const M m = f(b);
    for (py::ssize_t i = 0; i < r; ++i)
      for (py::ssize_t j = 0; j < c; ++j) *p++ = m(i, j);
  }
  if (batched) return py::array(out);
  shape.erase(shape.begin());
  return py::array(out.attr("reshape")(py::tuple(py::cast(shape))));
}

/// The pattern of this file: one array of R x C matrices (C == 1: vectors) -> f of each.
template <int R, int C, class F>
py::array map_matrices(const char* fn, const char* name, py::handle obj, F&& f) {
  const Arrays arrays(fn, Raw{name, obj});
  return arrays.call([&](auto tag, const py::array& a) {
    using T = decltype(tag);
    bool batched;
    const auto xs = read_batch<T, R, C>(a, fn, name, batched);
    return write_batch<T>(xs.size(), batched, [&](std::size_t b) { return f(xs[b]); });
  });
}

py::array pose_vec2mat_py(py::object pose) {
  return map_matrices<6, 1>("pose_vec2mat", "pose", pose, [](const auto& x) { return pose_vec2mat(x); });
}

py::array pose_mat2vec_py(py::object P) {
  return map_matrices<3, 4>("pose_mat2vec", "P", P, [](const auto& M) { return pose_mat2vec(M); });
}

py::array euler2mat_py(py::object euler) {
  return map_matrices<3, 1>("euler2mat", "euler", euler, [](const auto& e) { return euler2mat(e); });
}

py::array mat2euler_py(py::object R) {
  return map_matrices<3, 3>("mat2euler", "R", R, [](const auto& M) { return mat2euler(M); });
}

py::array pose_inverse_py(py::object pose) {
  return map_matrices<6, 1>("pose_inverse", "pose", pose, [](const auto& x) { return pose_inverse(x); });
}

py::array pose_compose_py(py::object pose_bc, py::object pose_ab) {
  constexpr const char* fn = "pose_compose";
  const Arrays arrays(fn, Raw{"pose_bc", pose_bc}, Raw{"pose_ab", pose_ab});
  return arrays.call([&](auto tag, const py::array& a, const py::array& b) {
    using T = decltype(tag);
    bool ba, bb;
    const auto xa = read_batch<T, 6, 1>(a, fn, "pose_bc", ba);
    const auto xb = read_batch<T, 6, 1>(b, fn, "pose_ab", bb);
    if (ba != bb || xa.size() != xb.size())
      value_error(fn, cat("arguments 'pose_bc' ", shape_of(a), " and 'pose_ab' ", shape_of(b),
                          " must have the same shape"));
    return write_batch<T>(xa.size(), ba, [&](std::size_t i) { return pose_compose(xa[i], xb[i]); });
  });
}

/// The intrinsics convention of a call: the argument `convention` if given, else the options'.
Options with_convention(Options opt, py::object convention, const char* fn) {
  if (!convention.is_none()) opt.intrinsics = intrinsics_from(convention, fn, "convention");
  return opt;
}

py::array upsample_intrinsics_py(py::object K, py::object alpha, py::object convention, const std::string& preset,
                                 py::object options, py::kwargs kw) {
  constexpr const char* fn = "upsample_intrinsics";
  const Options opt = with_convention(make_options(fn, preset, options, kw), convention, fn);
  const double alpha_v = alpha.is_none() ? double(opt.upsample) : double_from(alpha, fn, "alpha");
  return map_matrices<3, 3>(fn, "K", K, [&](const auto& M) {
    using T = typename std::decay_t<decltype(M)>::Scalar;
    return upsample_intrinsics<T>(M, T(alpha_v), opt.intrinsics);
  });
}

py::array scale_intrinsics_py(py::object K, double sx, double sy, py::object convention, const std::string& preset,
                              py::object options, py::kwargs kw) {
  constexpr const char* fn = "scale_intrinsics";
  const Options opt = with_convention(make_options(fn, preset, options, kw), convention, fn);
  return map_matrices<3, 3>(fn, "K", K, [&](const auto& M) {
    using T = typename std::decay_t<decltype(M)>::Scalar;
    return scale_intrinsics<T>(M, T(sx), T(sy), opt.intrinsics);
  });
}

}  // namespace

void bind_geometry(py::module_& m) {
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
}

}  // namespace insta_dm::python
