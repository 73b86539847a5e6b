// python/src/losses.cpp: SSIM and the loss terms of eq. 19-23, each with its analytic backward.
#include <insta_dm/losses.hpp>
#include <insta_dm/ssim.hpp>

#include "common.hpp"

namespace insta_dm::python {
namespace {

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

SsimConstants ssim_constants(double c1, double c2) {
  SsimConstants c;
  c.c1 = c1;
  c.c2 = c2;
  return c;
}

// ---------------------------------------------------------------------------------------------
// SSIM and the photometric error (eq. 19)

py::array ssim_py(py::object x, py::object y, double c1, double c2) {
  const Arrays arrays("ssim", In<4>{"x", x, kBCHW}, In<4>{"y", y, kBCHW});
  return arrays.call([&](auto tag, const auto& X, const auto& Y) {
    using T = decltype(tag);
    Output<T, 4> out(X.shape());
    released([&] { ssim<T>(X, Y, out.view, ssim_workspace<T>(), ssim_constants(c1, c2)); });
    return py::array(out.array);
  });
}

py::tuple ssim_backward_py(py::object x, py::object y, py::object grad_out, bool needs_x, bool needs_y, double c1,
                           double c2) {
  const Arrays arrays("ssim_backward", In<4>{"x", x, kBCHW}, In<4>{"y", y, kBCHW},
                      In<4>{"grad_out", grad_out, kBCHW});
  return arrays.call([&](auto tag, const auto& X, const auto& Y, const auto& G) {
    using T = decltype(tag);
    auto gx = maybe_output<T, 4>(needs_x, X.shape());
    auto gy = maybe_output<T, 4>(needs_y, Y.shape());
    released([&] { ssim_backward<T>(X, Y, G, gx.view, gy.view, ssim_workspace<T>(), ssim_constants(c1, c2)); });
    return py::make_tuple(gx.object(), gy.object());
  });
}

py::array photometric_error_py(py::object target, py::object synthesized, const std::string& preset,
                               py::object options, py::kwargs kw) {
  constexpr const char* fn = "photometric_error";
  const Options opt = make_options(fn, preset, options, kw);
  const Arrays arrays(fn, In<4>{"target", target, kBCHW}, In<4>{"synthesized", synthesized, kBCHW});
  return arrays.call([&](auto tag, const auto& I, const auto& Ih) {
    using T = decltype(tag);
    Output<T, 4> out(one_channel(I.shape()));
    released([&] { photometric_error<T>(I, Ih, out.view, loss_workspace<T>(), opt); });
    return py::array(out.array);
  });
}

py::tuple photometric_error_backward_py(py::object target, py::object synthesized, py::object grad_out,
                                        bool needs_target, bool needs_synthesized, const std::string& preset,
                                        py::object options, py::kwargs kw) {
  constexpr const char* fn = "photometric_error_backward";
  const Options opt = make_options(fn, preset, options, kw);
  const Arrays arrays(fn, In<4>{"target", target, kBCHW}, In<4>{"synthesized", synthesized, kBCHW},
                      In<4>{"grad_out", grad_out, kB1HW});
  return arrays.call([&](auto tag, const auto& I, const auto& Ih, const auto& G) {
    using T = decltype(tag);
    auto gt = maybe_output<T, 4>(needs_target, I.shape());
    auto gs = maybe_output<T, 4>(needs_synthesized, Ih.shape());
    released([&] { photometric_error_backward<T>(I, Ih, G, gt.view, gs.view, loss_workspace<T>(), opt); });
    return py::make_tuple(gt.object(), gs.object());
  });
}

// ---------------------------------------------------------------------------------------------
// L_r (eq. 19)

/// The arguments of reconstruction_loss (ReconstructionInputs).
Arrays<In<4>, In<4>, In<4>, In<4>> reconstruction_loss_arrays(const char* fn, py::object target,
                                                                py::object synthesized, py::object weight,
                                                                py::object valid) {
  return {fn, In<4>{"target", target, kBCHW}, In<4>{"synthesized", synthesized, kBCHW},
          In<4>{"weight", weight, kB1HW}, In<4>{"valid", valid, kB1HW}};
}

py::object reconstruction_loss_py(py::object target, py::object synthesized, py::object weight, py::object valid,
                                  bool details, const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "reconstruction_loss";
  const Options opt = make_options(fn, preset, options, kw);
  const auto arrays = reconstruction_loss_arrays(fn, target, synthesized, weight, valid);
  return arrays.call([&](auto tag, const auto&... v) -> py::object {
    using T = decltype(tag);
    const auto in = as<ReconstructionInputs<T>, 0, 4>(v...);
    auto pe = maybe_output<T, 4>(details, one_channel(in.target.shape()));
    const double loss = released([&] { return reconstruction_loss<T>(in, loss_workspace<T>(), opt, pe.view); });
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
  const auto arrays = reconstruction_loss_arrays(fn, target, synthesized, weight, valid);
  return arrays.call([&](auto tag, const auto&... v) {
    using T = decltype(tag);
    const auto in = as<ReconstructionInputs<T>, 0, 4>(v...);
    auto gt = maybe_output<T, 4>(needs_target, in.target.shape());
    auto gs = maybe_output<T, 4>(needs_synthesized, in.synthesized.shape());
    auto gw = maybe_output<T, 4>(needs_weight, in.weight.shape());
    released([&] {
      reconstruction_loss_backward<T>(in, T(grad_loss), {gt.view, gs.view, gw.view}, loss_workspace<T>(), opt);
    });
    return py::make_tuple(gt.object(), gs.object(), gw.object());
  });
}

// ---------------------------------------------------------------------------------------------
// D^diff (eq. 15-16) and L_g (eq. 20)

py::array depth_inconsistency_py(py::object depth_a, py::object depth_b, py::object mask) {
  const Arrays arrays("depth_inconsistency", In<4>{"depth_a", depth_a, kB1HW}, In<4>{"depth_b", depth_b, kB1HW},
                      Opt<4>{"mask", mask, kB1HW});
  return arrays.call([](auto tag, const auto& A, const auto& Bv, const auto& M) {
    using T = decltype(tag);
    Output<T, 4> out(A.shape());
    released([&] { depth_inconsistency<T>(A, Bv, M, out.view); });
    return py::array(out.array);
  });
}

py::tuple depth_inconsistency_backward_py(py::object depth_a, py::object depth_b, py::object grad_out,
                                          py::object mask, bool needs_a, bool needs_b) {
  constexpr const char* fn = "depth_inconsistency_backward";
  // grad_out is converted before mask (the order of the arguments) and viewed after it.
  const Arrays arrays(fn, In<4>{"depth_a", depth_a, kB1HW}, In<4>{"depth_b", depth_b, kB1HW},
                      Raw{"grad_out", grad_out}, Opt<4>{"mask", mask, kB1HW});
  return arrays.call([&](auto tag, const auto& A, const auto& Bv, const py::array& g, const auto& M) {
    using T = decltype(tag);
    const auto G = view<T, 4>(g, fn, "grad_out", kB1HW);
    auto ga = maybe_output<T, 4>(needs_a, A.shape());
    auto gb = maybe_output<T, 4>(needs_b, Bv.shape());
    released([&] { depth_inconsistency_backward<T>(A, Bv, M, G, ga.view, gb.view); });
    return py::make_tuple(ga.object(), gb.object());
  });
}

double geometric_consistency_loss_py(py::object ddiff, py::object mask) {
  const Arrays arrays("geometric_consistency_loss", In<4>{"ddiff", ddiff, kB1HW}, In<4>{"mask", mask, kB1HW});
  return arrays.call([](auto tag, const auto& D, const auto& M) {
    return released([&] { return geometric_consistency_loss<decltype(tag)>(D, M, loss_workspace<decltype(tag)>()); });
  });
}

py::array geometric_consistency_loss_backward_py(py::object ddiff, py::object mask, double grad_loss) {
  const Arrays arrays("geometric_consistency_loss_backward", In<4>{"ddiff", ddiff, kB1HW},
                      In<4>{"mask", mask, kB1HW});
  return arrays.call([&](auto tag, const auto& D, const auto& M) {
    using T = decltype(tag);
    Output<T, 4> g(D.shape());
    released([&] { geometric_consistency_loss_backward<T>(D, M, T(grad_loss), g.view, loss_workspace<T>()); });
    return py::array(g.array);
  });
}

// ---------------------------------------------------------------------------------------------
// L_s (eq. 21)

double smoothness_loss_py(py::object depth, py::object image, const std::string& preset, py::object options,
                          py::kwargs kw) {
  constexpr const char* fn = "smoothness_loss";
  const Options opt = make_options(fn, preset, options, kw);
  const Arrays arrays(fn, In<4>{"depth", depth, kB1HW}, In<4>{"image", image, kBCHW});
  return arrays.call([&](auto tag, const auto& D, const auto& I) {
    return released([&] { return smoothness_loss<decltype(tag)>(D, I, loss_workspace<decltype(tag)>(), opt); });
  });
}

py::array smoothness_loss_backward_py(py::object depth, py::object image, double grad_loss, const std::string& preset,
                                      py::object options, py::kwargs kw) {
  constexpr const char* fn = "smoothness_loss_backward";
  const Options opt = make_options(fn, preset, options, kw);
  const Arrays arrays(fn, In<4>{"depth", depth, kB1HW}, In<4>{"image", image, kBCHW});
  return arrays.call([&](auto tag, const auto& D, const auto& I) {
    using T = decltype(tag);
    Output<T, 4> g(D.shape());
    released([&] { smoothness_loss_backward<T>(D, I, T(grad_loss), g.view, loss_workspace<T>(), opt); });
    return py::array(g.array);
  });
}

py::tuple smoothness_loss_and_backward_py(py::object depth, py::object image, double grad_loss,
                                          const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "smoothness_loss_and_backward";
  const Options opt = make_options(fn, preset, options, kw);
  const Arrays arrays(fn, In<4>{"depth", depth, kB1HW}, In<4>{"image", image, kBCHW});
  return arrays.call([&](auto tag, const auto& D, const auto& I) {
    using T = decltype(tag);
    Output<T, 4> g(D.shape());
    const double loss =
        released([&] { return smoothness_loss_and_backward<T>(D, I, T(grad_loss), g.view, loss_workspace<T>(), opt); });
    return py::make_tuple(loss, py::array(g.array));
  });
}

// ---------------------------------------------------------------------------------------------
// L_t (eq. 22)

/// The arguments of translation_prior_loss (TranslationPriorInputs; K broadcast over target_depth's batch).
Arrays<In<3>, In<4>, In<4>, In<4>, In<4>, Intrinsics> translation_prior_arrays(
    const char* fn, py::object translation, py::object target_depth, py::object target_masks,
    py::object warped_depth, py::object warped_masks, py::object K) {
  return {fn,
          In<3>{"translation", translation, "(B, N, 3)"},
          In<4>{"target_depth", target_depth, kB1HW},
          In<4>{"target_masks", target_masks, kBNHW},
          In<4>{"warped_depth", warped_depth, kB1HW},
          In<4>{"warped_masks", warped_masks, kBNHW},
          Intrinsics{K, 1}};
}

py::object translation_prior_loss_py(py::object translation, py::object target_depth, py::object target_masks,
                                     py::object warped_depth, py::object warped_masks, py::object K, bool details,
                                     const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "translation_prior_loss";
  const Options opt = make_options(fn, preset, options, kw);
  const auto arrays = translation_prior_arrays(fn, translation, target_depth, target_masks, warped_depth,
                                               warped_masks, K);
  return arrays.call([&](auto tag, const auto&... v) -> py::object {
    using T = decltype(tag);
    const auto in = as<TranslationPriorInputs<T>, 0, 6>(v...);
    const Index B = in.translation.size(0), N = in.translation.size(1);
    auto prior = maybe_output<T, 3>(details, {B, N, 3});
    auto valid = maybe_output<T, 2>(details, {B, N});
    const double loss = released(
        [&] { return translation_prior_loss<T>(in, loss_workspace<T>(), opt, {prior.view, valid.view}); });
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
  const auto arrays = translation_prior_arrays(fn, translation, target_depth, target_masks, warped_depth,
                                               warped_masks, K);
  return arrays.call([&](auto tag, const auto&... v) {
    using T = decltype(tag);
    const auto in = as<TranslationPriorInputs<T>, 0, 6>(v...);
    auto gt = maybe_output<T, 3>(needs_translation, in.translation.shape());
    auto gtd = maybe_output<T, 4>(needs_target_depth, in.target_depth.shape());
    auto gwd = maybe_output<T, 4>(needs_warped_depth, in.warped_depth.shape());
    released([&] {
      translation_prior_loss_backward<T>(in, T(grad_loss), {gt.view, gtd.view, gwd.view}, loss_workspace<T>(), opt);
    });
    return py::make_tuple(gt.object(), gtd.object(), gwd.object());
  });
}

// ---------------------------------------------------------------------------------------------
// L_h (eq. 23)

/// The arguments of height_loss (HeightLossInputs but the prior).
Arrays<In<4>, In<4>, Intrinsics> height_loss_arrays(const char* fn, py::object depth, py::object masks,
                                                     py::object K) {
  return {fn, In<4>{"depth", depth, kB1HW}, In<4>{"masks", masks, kBNHW}, Intrinsics{K}};
}

py::object height_loss_py(py::object depth, py::object masks, py::object K, double height_prior, bool details,
                          const std::string& preset, py::object options, py::kwargs kw) {
  constexpr const char* fn = "height_loss";
  const Options opt = make_options(fn, preset, options, kw);
  return height_loss_arrays(fn, depth, masks, K).call([&](auto tag, const auto& D, const auto& M, const auto& Kv)
                                                           -> py::object {
    using T = decltype(tag);
    const HeightLossInputs<T> in{D, M, Kv, T(height_prior)};
    const Index B = in.masks.size(0), N = in.masks.size(1);
    auto valid = maybe_output<T, 2>(details, {B, N});
    auto heights = maybe_output<T, 2>(details, {B, N});
    const double loss =
        released([&] { return height_loss<T>(in, loss_workspace<T>(), opt, {valid.view, heights.view}); });
    if (details) return py::make_tuple(loss, py::dict("valid"_a = valid.array, "pixel_height"_a = heights.array));
    return py::float_(loss);
  });
}

py::tuple height_loss_backward_py(py::object depth, py::object masks, py::object K, double height_prior,
                                  double grad_loss, bool needs_depth, const std::string& preset, py::object options,
                                  py::kwargs kw) {
  constexpr const char* fn = "height_loss_backward";
  const Options opt = make_options(fn, preset, options, kw);
  return height_loss_arrays(fn, depth, masks, K).call([&](auto tag, const auto& D, const auto& M, const auto& Kv) {
    using T = decltype(tag);
    const HeightLossInputs<T> in{D, M, Kv, T(height_prior)};
    auto gd = maybe_output<T, 4>(needs_depth, in.depth.shape());
    T g_prior = T(0);
    released([&] { height_loss_backward<T>(in, T(grad_loss), {gd.view, &g_prior}, loss_workspace<T>(), opt); });
    return py::make_tuple(gd.object(), double(g_prior));
  });
}

}  // namespace

void bind_losses(py::module_& m) {
  // SSIM and losses
  const double c1 = SsimConstants{}.c1, c2 = SsimConstants{}.c2;
  m.def("ssim", &ssim_py, "x"_a, "y"_a, py::kw_only(), "c1"_a = c1, "c2"_a = c2,
        "The SSIM map (B, C, H, W) of x and y: 3x3 box filter, reflection padding, C1 = 0.01^2, C2 = 0.03^2.");
  m.def("ssim_backward", &ssim_backward_py, "x"_a, "y"_a, "grad_out"_a, py::kw_only(), "needs_x"_a = true,
        "needs_y"_a = true, "c1"_a = c1, "c2"_a = c2, "-> (grad_x, grad_y).");
  m.def("photometric_error", &photometric_error_py, "target"_a, "synthesized"_a, py::kw_only(), "preset"_a = "paper",
        "options"_a = py::none(),
        "Per-pixel photometric error of eq. 19 (B, 1, H, W); options photometric, ssim_gamma.");
  m.def("photometric_error_backward", &photometric_error_backward_py, "target"_a, "synthesized"_a, "grad_out"_a,
        py::kw_only(), "needs_target"_a = true, "needs_synthesized"_a = true, "preset"_a = "paper",
        "options"_a = py::none(), "-> (grad_target, grad_synthesized).");
  m.def("reconstruction_loss", &reconstruction_loss_py, "target"_a, "synthesized"_a, "weight"_a, "valid"_a,
        py::kw_only(), "details"_a = false, "preset"_a = "paper", "options"_a = py::none(),
        "L_r of eq. 19: sum(V pe) / sum(M) (0 when sum(M) <= 0). details=True: (loss, {'photometric_map'}).");
  m.def("reconstruction_loss_backward", &reconstruction_loss_backward_py, "target"_a, "synthesized"_a, "weight"_a,
        "valid"_a, "grad_loss"_a = 1.0, py::kw_only(), "needs_target"_a = true, "needs_synthesized"_a = true,
        "needs_weight"_a = true, "preset"_a = "paper", "options"_a = py::none(),
        "-> (grad_target, grad_synthesized, grad_weight).");
  m.def("depth_inconsistency", &depth_inconsistency_py, "depth_a"_a, "depth_b"_a, "mask"_a = py::none(),
        "D^diff of eq. 15-16: M clamp(|Da - Db| / (Da + Db), 0, 1), (B, 1, H, W).");
  m.def("depth_inconsistency_backward", &depth_inconsistency_backward_py, "depth_a"_a, "depth_b"_a, "grad_out"_a,
        "mask"_a = py::none(), py::kw_only(), "needs_a"_a = true, "needs_b"_a = true, "-> (grad_a, grad_b).");
  m.def("geometric_consistency_loss", &geometric_consistency_loss_py, "ddiff"_a, "mask"_a,
        "L_g of eq. 20: sum(M D^diff) / sum(M).");
  m.def("geometric_consistency_loss_backward", &geometric_consistency_loss_backward_py, "ddiff"_a, "mask"_a,
        "grad_loss"_a = 1.0, "-> grad_ddiff.");
  m.def("smoothness_loss", &smoothness_loss_py, "depth"_a, "image"_a, py::kw_only(), "preset"_a = "paper",
        "options"_a = py::none(), "L_s of eq. 21 (option smoothness='paper'|'reference').");
  m.def("smoothness_loss_backward", &smoothness_loss_backward_py, "depth"_a, "image"_a, "grad_loss"_a = 1.0,
        py::kw_only(), "preset"_a = "paper", "options"_a = py::none(), "-> grad_depth.");
  m.def("smoothness_loss_and_backward", &smoothness_loss_and_backward_py, "depth"_a, "image"_a, "grad_loss"_a = 1.0,
        py::kw_only(), "preset"_a = "paper", "options"_a = py::none(),
        "smoothness_loss and smoothness_loss_backward in one pass -> (loss, grad_depth).");
  m.def("translation_prior_loss", &translation_prior_loss_py, "translation"_a, "target_depth"_a, "target_masks"_a,
        "warped_depth"_a, "warped_masks"_a, "K"_a, py::kw_only(), "details"_a = false, "preset"_a = "paper",
        "options"_a = py::none(),
        "L_t of eq. 22, summed over the batch. details=True: (loss, {'prior', 'valid'}).");
  m.def("translation_prior_loss_backward", &translation_prior_loss_backward_py, "translation"_a, "target_depth"_a,
        "target_masks"_a, "warped_depth"_a, "warped_masks"_a, "K"_a, "grad_loss"_a = 1.0, py::kw_only(),
        "needs_translation"_a = true, "needs_target_depth"_a = true, "needs_warped_depth"_a = true,
        "preset"_a = "paper", "options"_a = py::none(),
        "-> (grad_translation, grad_target_depth, grad_warped_depth); option translation_prior_constant.");
  m.def("height_loss", &height_loss_py, "depth"_a, "masks"_a, "K"_a, "height_prior"_a, py::kw_only(),
        "details"_a = false, "preset"_a = "paper", "options"_a = py::none(),
        "L_h of eq. 23 (per-instance form), mean over valid instances. Options pixel_height 'rows_spanned' "
        "(paper) | 'max_minus_min' (reference), height_detach_mean_depth. details=True: (loss, {'valid', "
        "'pixel_height'}).");
  m.def("height_loss_backward", &height_loss_backward_py, "depth"_a, "masks"_a, "K"_a, "height_prior"_a,
        "grad_loss"_a = 1.0, py::kw_only(), "needs_depth"_a = true, "preset"_a = "paper", "options"_a = py::none(),
        "-> (grad_depth, grad_height_prior); options pixel_height, height_detach_mean_depth.");
}

}  // namespace insta_dm::python
