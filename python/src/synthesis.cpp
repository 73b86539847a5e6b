// python/src/synthesis.cpp: the pieces of the instance-wise synthesis: masks (eq. 5, 6, 9, 13),
// the instance-wise reconstruction (eq. 10-18) with its backward, and the instance mini-batch
// re-arrangement (§3.3).
#include <insta_dm/instance_batch.hpp>
#include <insta_dm/instance_synthesis.hpp>
#include <insta_dm/masks.hpp>

#include "common.hpp"

namespace insta_dm::python {
namespace {

// ---------------------------------------------------------------------------------------------
// Masks (eq. 5, 6, 9, 13)

py::array background_mask_py(py::object masks_1, py::object masks_2) {
  const Arrays arrays("background_mask", In<4>{"masks_1", masks_1, kBNHW}, In<4>{"masks_2", masks_2, kBNHW});
  return arrays.call([](auto tag, const auto& m1, const auto& m2) {
    using T = decltype(tag);
    Output<T, 4> out(one_channel(m1.shape()));
    released([&] { background_mask<T>(m1, m2, out.view); });
    return py::array(out.array);
  });
}

py::array apply_mask_py(py::object image, py::object mask) {
  const Arrays arrays("apply_mask", In<4>{"image", image, kBCHW}, In<4>{"mask", mask, kB1HW});
  return arrays.call([](auto tag, const auto& I, const auto& M) {
    using T = decltype(tag);
    Output<T, 4> out(I.shape());
    released([&] { apply_mask<T>(I, M, out.view); });
    return py::array(out.array);
  });
}

py::array instance_images_py(py::object image, py::object masks) {
  const Arrays arrays("instance_images", In<4>{"image", image, kBCHW}, In<4>{"masks", masks, kBNHW});
  return arrays.call([](auto tag, const auto& I, const auto& M) {
    using T = decltype(tag);
    Output<T, 5> out({I.size(0), M.size(1), I.size(1), I.size(2), I.size(3)});
    released([&] { instance_images<T>(I, M, out.view); });
    return py::array(out.array);
  });
}

py::array instance_images_backward_py(py::object masks, py::object grad_out) {
  const Arrays arrays("instance_images_backward", In<4>{"masks", masks, kBNHW},
                      In<5>{"grad_out", grad_out, "(B, N, C, H, W)"});
  return arrays.call([](auto tag, const auto& M, const auto& G) {
    using T = decltype(tag);
    Output<T, 4> out({M.size(0), G.size(2), M.size(2), M.size(3)});
    released([&] { instance_images_backward<T>(M, G, out.view); });
    return py::array(out.array);
  });
}

py::array round_masks_py(py::object masks, py::object rounding, bool inplace, const std::string& preset,
                         py::object options, py::kwargs kw) {
  constexpr const char* fn = "round_masks";
  Options opt = make_options(fn, preset, options, kw);
  if (!rounding.is_none()) opt.mask_rounding = mask_rounding_from(rounding, fn, "rounding");
  const Arrays arrays(fn, Raw{"masks", masks});
  return arrays.call([&](auto tag, const py::array& given) {
    using T = decltype(tag);
    const py::array a = inplace ? given : py::array(numpy().attr("array")(given, "copy"_a = true));
    const auto M = mutable_view<T, 4>(a, fn, "masks", kBNHW);
    released([&] { round_masks<T>(M, opt.mask_rounding); });
    return a;
  });
}

// ---------------------------------------------------------------------------------------------
// Instance-wise reconstruction (eq. 10-18)

template <class T>
InstanceReconstructionWorkspace& reconstruction_workspace() {
  thread_local InstanceReconstructionWorkspace ws;
  return ws;
}

/// The arguments of instance_reconstruction (InstanceReconstructionInputs), then a backward's.
template <class... G>
auto reconstruction_arrays(const char* fn, py::object source_image, py::object source_depth,
                           py::object target_depth, py::object background, py::object ego_pose,
                           py::object warped_image, py::object warped_depth, py::object warped_masks,
                           py::object object_pose, py::object K, G... grads) {
  return Arrays(fn, In<4>{"source_image", source_image, kBCHW}, In<4>{"source_depth", source_depth, kB1HW},
                In<4>{"target_depth", target_depth, kB1HW}, In<4>{"background", background, kB1HW},
                In<2>{"ego_pose", ego_pose, kB6}, In<4>{"warped_image", warped_image, kBCHW},
                In<4>{"warped_depth", warped_depth, kB1HW}, In<4>{"warped_masks", warped_masks, kBNHW},
                In<3>{"object_pose", object_pose, "(B, N, 6)"}, Intrinsics{K}, grads...);
}

py::tuple instance_reconstruction_py(py::object source_image, py::object source_depth, py::object target_depth,
                                     py::object background, py::object ego_pose, py::object warped_image,
                                     py::object warped_depth, py::object warped_masks, py::object object_pose,
                                     py::object K, const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "instance_reconstruction";
  const Options opt = make_options(fn, preset, options, kw);
  const auto arrays = reconstruction_arrays(fn, source_image, source_depth, target_depth, background, ego_pose,
                                            warped_image, warped_depth, warped_masks, object_pose, K);
  return arrays.call([&](auto tag, const auto&... v) {
    using T = decltype(tag);
    const auto in = as<InstanceReconstructionInputs<T>, 0, 10>(v...);
    const auto s = in.source_image.shape();
    const auto s1 = one_channel(s);
    Output<T, 4> rec(s), valid(s1), incons(s1), weight(s1), masks({s[0], in.warped_masks.size(1), s[2], s[3]});
    released([&] { instance_reconstruction<T>(in, {rec.view, valid.view, incons.view, weight.view, masks.view}, opt); });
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
  const auto arrays = reconstruction_arrays(
      fn, source_image, source_depth, target_depth, background, ego_pose, warped_image, warped_depth, warped_masks,
      object_pose, K, Opt<4>{"grad_reconstruction", grad_reconstruction, kBCHW},
      Opt<4>{"grad_inconsistency", grad_inconsistency, kB1HW}, Opt<4>{"grad_weight", grad_weight, kB1HW});
  return arrays.call([&](auto tag, const auto&... v) {
    using T = decltype(tag);
    const auto in = as<InstanceReconstructionInputs<T>, 0, 10>(v...);
    const auto go = as<InstanceReconstructionGradOutputs<T>, 10, 3>(v...);
    auto g_si = maybe_output<T, 4>(needs_source_image, in.source_image.shape());
    auto g_sd = maybe_output<T, 4>(needs_source_depth, in.source_depth.shape());
    auto g_td = maybe_output<T, 4>(needs_target_depth, in.target_depth.shape());
    auto g_ep = maybe_output<T, 2>(needs_ego_pose, in.ego_pose.shape());
    auto g_wi = maybe_output<T, 4>(needs_warped_image, in.warped_image.shape());
    auto g_wd = maybe_output<T, 4>(needs_warped_depth, in.warped_depth.shape());
    auto g_op = maybe_output<T, 3>(needs_object_pose, in.object_pose.shape());
    released([&] {
      instance_reconstruction_backward<T>(
          in, go, {g_si.view, g_sd.view, g_td.view, g_ep.view, g_wi.view, g_wd.view, g_op.view},
          reconstruction_workspace<T>(), opt);
    });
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

py::tuple select_instances_py(py::object masks_1, py::object masks_2, Index max_per_image) {
  const Arrays arrays("select_instances", In<4>{"masks_1", masks_1, kBNHW}, In<4>{"masks_2", masks_2, kBNHW});
  return arrays.call([&](auto tag, const auto& m1, const auto& m2) {
    using T = decltype(tag);
    const std::array<Index, 4> shape{m1.size(0), std::max<Index>(max_per_image, 0), m1.size(2), m1.size(3)};
    Output<T, 4> o1(shape), o2(shape);
    const InstanceBatch ib = released([&] { return select_instances<T>(m1, m2, max_per_image, o1.view, o2.view); });
    return py::make_tuple(ib, o1.array, o2.array);
  });
}

/// src (lead..., trailing...) -> a new array (out_lead..., trailing...) of the call's dtype, and
/// the views f reads and writes: src as (lead..., M), the output as (out_lead..., M).
template <int Lead, int OutLead, class F>
py::array rearranged(const char* fn, py::object src, std::array<Index, OutLead> out_lead, F&& f) {
  const Arrays arrays(fn, Raw{"src", src});
  return arrays.call([&](auto tag, const py::array& a) {
    using T = decltype(tag);
    const auto s = collapse_trailing<T, TensorView<const T, Lead + 1>>(a, fn, "src", Lead);
    std::vector<py::ssize_t> shape(out_lead.begin(), out_lead.end());
    for (py::ssize_t d = Lead; d < a.ndim(); ++d) shape.push_back(a.shape(d));
    py::array_t<T> out(shape);
    std::array<Index, OutLead + 1> out_shape{};
    std::copy(out_lead.begin(), out_lead.end(), out_shape.begin());
    out_shape[OutLead] = s.size(Lead);
    const TensorView<T, OutLead + 1> d(out.mutable_data(), out_shape);
    released([&] { f(s, d); });
    return py::array(out);
  });
}

py::array gather_instances_py(const InstanceBatch& ib, py::object src) {
  return rearranged<2, 1>("gather_instances", src, {ib.total()},
                          [&](const auto& s, const auto& d) { gather_instances(ib, s, d); });
}

py::array scatter_instances_py(const InstanceBatch& ib, py::object src) {
  return rearranged<1, 2>("scatter_instances", src, {ib.batch, ib.slots},
                          [&](const auto& s, const auto& d) { scatter_instances(ib, s, d); });
}

}  // namespace

void bind_synthesis(py::module_& m) {
  // Masks
  m.def("background_mask", &background_mask_py, "masks_1"_a, "masks_2"_a,
        "M^0 = (1 - U_k M^k_1)(1 - U_k M^k_2), eq. 5: (B, N1, H, W), (B, N2, H, W) -> (B, 1, H, W).");
  m.def("apply_mask", &apply_mask_py, "image"_a, "mask"_a, "mask (B, 1, H, W) * image (B, C, H, W), eq. 6.");
  m.def("instance_images", &instance_images_py, "image"_a, "masks"_a,
        "M^k * I per instance (eq. 9 inputs): (B, C, H, W), (B, N, H, W) -> (B, N, C, H, W).");
  m.def("instance_images_backward", &instance_images_backward_py, "masks"_a, "grad_out"_a,
        "sum_k M^k * grad_out_k -> (B, C, H, W).");
  m.def("round_masks", &round_masks_py, "masks"_a, "rounding"_a = py::none(), py::kw_only(), "inplace"_a = false,
        "preset"_a = "paper", "options"_a = py::none(),
        "Warped masks back to {0, 1} (eq. 13): 'ceil' (paper) or 'round' (reference, half to even). "
        "Returns a rounded copy, or rounds `masks` in place with inplace=True.");

  // Instance-wise reconstruction
  m.def("instance_reconstruction", &instance_reconstruction_py, "source_image"_a, "source_depth"_a,
        "target_depth"_a, "background"_a, "ego_pose"_a, "warped_image"_a, "warped_depth"_a, "warped_masks"_a,
        "object_pose"_a, "K"_a, py::kw_only(), "preset"_a = "paper", "options"_a = py::none(),
        "Stage B of the instance-wise synthesis, eq. 10-18 -> (reconstruction, valid_mask, inconsistency, weight, "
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
}

}  // namespace insta_dm::python
