// python/src/warp.cpp: the inverse warp (eq. 2) and the forward warp (eq. 3-4), with their
// analytic backward.
#include <insta_dm/forward_warp.hpp>
#include <insta_dm/inverse_warp.hpp>

#include "common.hpp"

namespace insta_dm::python {
namespace {

constexpr const char* kBCrHW = "(B, Cr, H, W)";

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

// ---------------------------------------------------------------------------------------------
// Inverse warp (eq. 2)

/// The arguments of inverse_warp (InverseWarpInputs), then those of a backward.
template <class... G>
auto inverse_warp_arrays(const char* fn, py::object image, py::object depth, py::object pose, py::object K,
                         py::object ref_depth, G... grads) {
  return Arrays(fn, In<4>{"image", image, kBCHW}, In<4>{"depth", depth, kB1HW}, In<2>{"pose", pose, kB6},
                Intrinsics{K}, Opt<4>{"ref_depth", ref_depth, kBCrHW}, grads...);
}

py::tuple inverse_warp_py(py::object image, py::object depth, py::object pose, py::object K, py::object ref_depth,
                          const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "inverse_warp";
  const Options opt = make_options(fn, preset, options, kw);
  return inverse_warp_arrays(fn, image, depth, pose, K, ref_depth).call([&](auto tag, const auto&... v) {
    using T = decltype(tag);
    const auto in = as<InverseWarpInputs<T>, 0, 5>(v...);
    const auto s = in.image.shape();
    Output<T, 4> warped(s), valid(one_channel(s)), depth_out(one_channel(s));
    Output<T, 4> sampled = maybe_output<T, 4>(in.ref_map.defined(), {s[0], in.ref_map.size(1), s[2], s[3]});
    renaming_errors({{"'ref_map'", "'ref_depth'"}}, [&] {
      released([&] { inverse_warp<T>(in, {warped.view, valid.view, depth_out.view, sampled.view}, opt); });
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
  const auto arrays = inverse_warp_arrays(fn, image, depth, pose, K, ref_depth,
                                          Opt<4>{"grad_warped", grad_warped, kBCHW},
                                          Opt<4>{"grad_computed_depth", grad_computed_depth, kB1HW},
                                          Opt<4>{"grad_sampled_ref", grad_sampled_ref, kBCrHW});
  return arrays.call([&](auto tag, const auto&... v) {
    using T = decltype(tag);
    const auto in = as<InverseWarpInputs<T>, 0, 5>(v...);
    const auto go = as<InverseWarpGradOutputs<T>, 5, 3>(v...);
    Output<T, 4> gi = maybe_output<T, 4>(needs_image, in.image.shape());
    Output<T, 4> gd = maybe_output<T, 4>(needs_depth, in.depth.shape());
    Output<T, 2> gp = maybe_output<T, 2>(needs_pose, in.pose.shape());
    Output<T, 4> gr = maybe_output<T, 4>(needs_ref_depth && in.ref_map.defined(), shape_or_empty(in.ref_map));
    renaming_errors({{"'ref_map'", "'ref_depth'"}, {"'grad_out.warped'", "'grad_warped'"},
                     {"'grad_out.computed_depth'", "'grad_computed_depth'"},
                     {"'grad_out.sampled_ref'", "'grad_sampled_ref'"}},
                    [&] {
                      released([&] {
                        inverse_warp_backward<T>(in, go, {gi.view, gd.view, gp.view, gr.view},
                                                 inverse_workspace<T>(), opt);
                      });
                    });
    return py::make_tuple(gi.object(), gd.object(), gp.object(), gr.object());
  });
}

// ---------------------------------------------------------------------------------------------
// Forward warp (eq. 3-4)

/// The arguments of forward_warp (ForwardWarpInputs), then those of a backward.
template <class... G>
auto forward_warp_arrays(const char* fn, py::object image, py::object depth, py::object pose, py::object K,
                         py::object masks, G... more) {
  return Arrays(fn, In<4>{"image", image, kBCHW}, In<4>{"depth", depth, kB1HW}, In<2>{"pose", pose, kB6},
                Intrinsics{K}, Opt<4>{"masks", masks, kBNHW}, more...);
}

Options with_alpha(Options opt, py::object alpha, const char* fn) {
  if (!alpha.is_none()) opt.upsample = int_from(alpha, fn, "alpha");
  return opt;
}

py::tuple forward_warp_py(py::object image, py::object depth, py::object pose, py::object K, py::object alpha,
                          py::object masks, const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "forward_warp";
  const Options opt = with_alpha(make_options(fn, preset, options, kw), alpha, fn);
  return forward_warp_arrays(fn, image, depth, pose, K, masks).call([&](auto tag, const auto&... v) {
    using T = decltype(tag);
    const auto in = as<ForwardWarpInputs<T>, 0, 5>(v...);
    const auto s = in.image.shape();
    Output<T, 4> warped(s), depth_out(one_channel(s)), valid(one_channel(s));
    Output<T, 4> masks_out = maybe_output<T, 4>(in.masks.defined(), {s[0], in.masks.size(1), s[2], s[3]});
    Output<std::int32_t, 4> index(one_channel(s));
    released([&] {
      forward_warp<T>(in, {warped.view, depth_out.view, valid.view, masks_out.view, index.view},
                      forward_workspace<T>(), opt);
    });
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
  const auto arrays = forward_warp_arrays(fn, image, depth, pose, K, py::none(),
                                          In<4>{"splat_depth", splat_depth, kB1HW},
                                          Int32<4>{"source_index", source_index, kB1HW},
                                          Opt<4>{"grad_warped", grad_warped, kBCHW},
                                          Opt<4>{"grad_depth", grad_depth, kB1HW});
  return arrays.call([&](auto tag, const auto&... v) {
    using T = decltype(tag);
    const auto in = as<ForwardWarpInputs<T>, 0, 5>(v...);
    const auto [splat, index] = as<std::pair<TensorView<const T, 4>, TensorView<const std::int32_t, 4>>, 5, 2>(v...);
    const auto go = as<ForwardWarpGradOutputs<T>, 7, 2>(v...);
    // The backward only reads out.depth and out.source_index (and the resample path reads
    // out.depth as the splatted depth): const views are enough.
    ForwardWarpOutputs<T> out;
    out.depth = unconst(splat);
    out.source_index = unconst(index);
    Output<T, 4> gi = maybe_output<T, 4>(needs_image, in.image.shape());
    Output<T, 4> gd = maybe_output<T, 4>(needs_depth, in.depth.shape());
    Output<T, 2> gp = maybe_output<T, 2>(needs_pose, in.pose.shape());
    renaming_errors({{"'depth (output)'", "'splat_depth'"}, {"'grad_out.warped'", "'grad_warped'"},
                     {"'grad_out.depth'", "'grad_depth'"}},
                    [&] {
                      released([&] {
                        forward_warp_backward<T>(in, out, go, {gi.view, gd.view, gp.view}, forward_workspace<T>(),
                                                 opt);
                      });
                    });
    return py::make_tuple(gi.object(), gd.object(), gp.object());
  });
}

}  // namespace

void bind_warp(py::module_& m) {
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
        "Forward warp, eq. 3-4: image (B, C, H, W) and depth (B, 1, H, W) of the source, pose = P_{s->t} (B, 6), "
        "K, alpha the depth upsampling (default: the preset's), masks (B, N, H, W) optional. Returns "
        "(warped, depth, valid, source_index[, masks]); source_index (int32) is what the backward needs. "
        "Options: splat_rounding, forward_image, intrinsics, min_depth, padding (inverse_resample mode).");
  m.def("forward_warp_backward", &forward_warp_backward_py, "image"_a, "depth"_a, "pose"_a, "K"_a, "splat_depth"_a,
        "source_index"_a, "grad_warped"_a = py::none(), "grad_depth"_a = py::none(), "alpha"_a = py::none(),
        py::kw_only(), "needs_image"_a = true, "needs_depth"_a = true, "needs_pose"_a = true, "preset"_a = "paper",
        "options"_a = py::none(),
        "The analytic backward of forward_warp with its winners fixed (splat_depth and source_index from the "
        "forward): -> (grad_image, grad_depth, grad_pose). detach_forward_warp gives zero depth and pose grads.");
}

}  // namespace insta_dm::python
