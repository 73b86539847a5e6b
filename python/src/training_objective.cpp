// python/src/training_objective.cpp: insta_dm.TrainingObjective, the training objective of eq. 1
// over a sample scheme (the paper's three-frame cyclic training by default) with the re-arranged
// Obj-PoseNet batch of §3.3: the same C++ engine (insta_dm::Objective) as the pair-level
// insta_dm.Objective and the LibTorch training step.
#include <memory>

#include <insta_dm/objective.hpp>

#include "common.hpp"

namespace insta_dm::python {

namespace {

SynthesisScheme scheme_from(const std::string& name) {
  if (name == "three_frame") return SynthesisScheme::three_frame();
  if (name == "pair") return SynthesisScheme::pair();
  throw py::value_error("TrainingObjective: argument 'scheme' must be 'three_frame' or 'pair', got '" + name + "'");
}

ObjectInputOrder order_from(const std::string& name) {
  if (name == "earlier_first") return ObjectInputOrder::earlier_first;
  if (name == "target_first") return ObjectInputOrder::target_first;
  throw py::value_error("TrainingObjective: argument 'object_order' must be 'earlier_first' or 'target_first', got '" +
                        name + "'");
}


/// New arrays for the gradients of a sample's depths (per frame) and ego poses (per direction).
template <class T>
struct SampleGradArrays {
  std::vector<Output<T, 4>> depth_arrays;
  std::vector<Output<T, 2>> ego_arrays;
  std::vector<TensorView<T, 4>> depth;
  std::vector<TensorView<T, 2>> ego;
  SampleGradArrays(std::size_t F, std::size_t D, Index B, Index H, Index W) {
    for (std::size_t f = 0; f < F; ++f) {
      depth_arrays.emplace_back(std::array<Index, 4>{B, 1, H, W});
      depth.push_back(depth_arrays.back().view);
    }
    for (std::size_t d = 0; d < D; ++d) {
      ego_arrays.emplace_back(std::array<Index, 2>{B, 6});
      ego.push_back(ego_arrays.back().view);
    }
  }
  /// (list of depth gradients, list of ego-pose gradients)
  py::tuple lists() const {
    py::list depths, egos;
    for (const auto& o : depth_arrays) depths.append(o.array);
    for (const auto& o : ego_arrays) egos.append(o.array);
    return py::make_tuple(depths, egos);
  }
};

class PyTrainingObjective {
 public:
  PyTrainingObjective(const std::string& preset, py::object options, const std::string& variant,
                      const std::string& scheme, const std::string& object_order, bool normalise, double input_mean,
                      double input_std, py::kwargs kw)
      : opt_(make_options("TrainingObjective", preset, options, kw)) {
    try {
      cfg_.variant = parse_variant(variant);
    } catch (const std::invalid_argument& e) {
      throw py::value_error(std::string("TrainingObjective: ") + e.what());
    }
    cfg_.scheme = scheme_from(scheme);
    cfg_.object_order = order_from(object_order);
    cfg_.normalise_instance_gradients = normalise;
    cfg_.input_mean = input_mean;
    cfg_.input_std = input_std;
    Objective<double> check(opt_, cfg_);  // rejects a bad configuration now
  }

  const Options& options() const { return opt_; }
  Index frames() const { return cfg_.scheme.frames; }
  Index directions() const { return cfg_.scheme.size(); }

  void warp(py::sequence images, py::sequence depths, py::sequence masks, py::sequence ego_poses, py::object K) {
    constexpr const char* fn = "TrainingObjective.warp";
    warped_ = evaluated_ = false;
    const auto F = static_cast<std::size_t>(cfg_.scheme.frames), D = static_cast<std::size_t>(cfg_.scheme.size());
    if (py::len(images) != F || py::len(depths) != F || py::len(masks) != F)
      value_error(fn, cat("expected ", F, " images, depths and masks, got ", py::len(images), ", ", py::len(depths),
                          ", ", py::len(masks)));
    if (py::len(ego_poses) != D)
      value_error(fn, cat("expected ", D, " ego poses (one per direction), got ", py::len(ego_poses)));
    DType dt;
    std::vector<py::array> keep{primary_array(fn, "images[0]", images[0], dt)};
    const auto add = [&](const char* what, py::sequence seq, std::size_t from) {
      for (std::size_t i = from; i < py::len(seq); ++i)
        keep.push_back(float_array(fn, cat(what, "[", i, "]").c_str(), seq[i], dt));
    };
    add("images", images, 1);
    add("depths", depths, 0);
    add("masks", masks, 0);
    add("ego_poses", ego_poses, 0);
    keep.push_back(float_array(fn, "K", K, dt));
    dispatch(dt, [&](auto tag) {
      using T = decltype(tag);
      SampleInputs<T> in;
      std::size_t at = 0;
      for (std::size_t f = 0; f < F; ++f) in.image.push_back(view<T, 4>(keep[at++], fn, "images", kBCHW));
      for (std::size_t f = 0; f < F; ++f) in.depth.push_back(view<T, 4>(keep[at++], fn, "depths", kB1HW));
      for (std::size_t f = 0; f < F; ++f) in.masks.push_back(view<T, 4>(keep[at++], fn, "masks", kBNHW));
      for (std::size_t d = 0; d < D; ++d) in.ego_pose.push_back(view<T, 2>(keep[at++], fn, "ego_poses", kB6));
      in.K = intrinsics_view<T>(keep[at], in.image[0].size(0), fn);
      auto& e = engine<T>(true);
      released([&] {
        e.warp(in);
        return 0;
      });
      return 0;
    });
    dtype_ = dt;
    inputs_ = std::move(keep);
    warped_ = true;
  }

  /// The re-arranged instances: total, and per instance its image d B + b (direction d, image b),
  /// slot (mask channel), pixels (target and intermediate frame) and whether its pair is swapped.
  py::dict instances() {
    require_warp("TrainingObjective.instances");
    return dispatch(dtype_, [&](auto tag) {
      const auto& e = engine<decltype(tag)>(false);
      const InstanceBatch& ib = e.instances();
      py::list swapped;
      for (Index i = 0; i < ib.total(); ++i) swapped.append(e.swapped(i));
      return py::dict("total"_a = ib.total(), "image"_a = ib.image, "slot"_a = ib.slot, "pixels"_a = ib.pixels,
                      "swapped"_a = swapped, "gradient_scale"_a = [&] {
                        std::vector<double> s;
                        for (Index i = 0; i < ib.total(); ++i) s.push_back(ib.gradient_scale(i));
                        return s;
                      }());
    });
  }

  /// Obj-PoseNet's input pairs (eq. 9) -> (first, second), (total, C, H, W) each.
  py::tuple object_inputs() {
    require_warp("TrainingObjective.object_inputs");
    return dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      auto& e = engine<T>(false);
      const auto sh = e.synthesis().direction(0).warped_image.shape();
      const Index total = e.instances().total();
      Output<T, 4> a({total, sh[1], sh[2], sh[3]}), b({total, sh[1], sh[2], sh[3]});
      released([&] {
        e.object_inputs(a.view, b.view);
        return 0;
      });
      return py::make_tuple(a.array, b.array);
    });
  }

  /// Stage B from Obj-PoseNet's outputs (total, 6) and p_h, then every term of eq. 1.
  py::dict evaluate(py::object motion, double height_prior) {
    constexpr const char* fn = "TrainingObjective.evaluate";
    require_warp(fn);
    evaluated_ = false;
    motion_ = float_array(fn, "motion", motion, dtype_);
    const ObjectiveTerms t = dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      auto& e = engine<T>(false);
      const auto m = view<T, 2>(motion_, fn, "motion", "(total, 6)");
      return released([&] { return e.evaluate(m, T(height_prior)); });
    });
    evaluated_ = true;
    return py::dict("reconstruction"_a = t.reconstruction, "geometric"_a = t.geometric, "smoothness"_a = t.smoothness,
                    "translation"_a = t.translation, "height"_a = t.height, "total"_a = t.total,
                    "translation_instances"_a = t.translation_instances, "height_instances"_a = t.height_instances);
  }

  /// d(grad_total L + <grad_first, first> + <grad_second, second>)/d(inputs) -> (depth gradients
  /// per frame, ego-pose gradients per direction, the motions' (total, 6) (normalised per instance
  /// when configured), p_h's). grad_first / grad_second: the gradients of object_inputs()' outputs,
  /// or None.
  py::tuple backward(double grad_total, py::object grad_first, py::object grad_second) {
    constexpr const char* fn = "TrainingObjective.backward";
    if (!evaluated_) value_error(fn, "call warp() and evaluate() first");
    const auto g1 = optional_array(fn, "grad_first", grad_first, dtype_);
    const auto g2 = optional_array(fn, "grad_second", grad_second, dtype_);
    return dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      auto& e = engine<T>(false);
      const auto extra = warped_image_grads<T>(e, fn, g1, g2);
      SampleGradArrays<T> out = grad_arrays<T>(e);
      ObjectiveGrads<T> g;
      g.depth = out.depth;
      g.ego_pose = out.ego;
      Output<T, 2> gm({e.instances().total(), 6});
      g.object_motion = gm.view;
      T gph = T(0);
      g.height_prior = &gph;
      released([&] {
        e.backward(g, T(grad_total), extra);
        return 0;
      });
      const py::tuple lists = out.lists();
      return py::make_tuple(lists[0], lists[1], gm.array, double(gph));
    });
  }

  /// The gradients that reach the depths and ego poses from object_inputs()' outputs alone (through
  /// the intermediate frames, stage A) -> (depth gradients per frame, ego-pose gradients per
  /// direction); backward(0, grad_first, grad_second) gives the same plus stage B's zeros.
  py::tuple object_inputs_backward(py::object grad_first, py::object grad_second) {
    constexpr const char* fn = "TrainingObjective.object_inputs_backward";
    require_warp(fn);
    const auto g1 = optional_array(fn, "grad_first", grad_first, dtype_);
    const auto g2 = optional_array(fn, "grad_second", grad_second, dtype_);
    return dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      auto& e = engine<T>(false);
      const auto image = warped_image_grads<T>(e, fn, g1, g2);
      SampleGradArrays<T> out = grad_arrays<T>(e);
      released([&] {
        e.warp_backward(image, {}, out.depth, out.ego);
        return 0;
      });
      return out.lists();
    });
  }

  /// Direction d's intermediates (stage A) and, after evaluate, its stage-B results; the object
  /// motions P^k_{t->s} it used (B, N, 6).
  py::dict direction(int d) {
    constexpr const char* fn = "TrainingObjective.direction";
    require_warp(fn);
    if (d < 0 || d >= cfg_.scheme.size()) value_error(fn, cat("argument 'd' must be in [0, ", cfg_.scheme.size(), "), got ", d));
    return dispatch(dtype_, [&](auto tag) {
      using T = decltype(tag);
      auto& e = engine<T>(false);
      py::dict out = direction_dict(e.synthesis().direction(d), evaluated_);
      if (evaluated_) {
        const auto p = e.object_pose(d);
        Output<T, 3> pose(p.shape());
        for (Index b = 0; b < p.size(0); ++b)
          for (Index k = 0; k < p.size(1); ++k)
            for (Index j = 0; j < 6; ++j) pose.view(b, k, j) = p(b, k, j);
        out["object_pose"] = pose.array;
      }
      return out;
    });
  }

 private:
  template <class T>
  SampleGradArrays<T> grad_arrays(const Objective<T>& e) const {
    const auto& in = e.synthesis().inputs();
    return SampleGradArrays<T>(static_cast<std::size_t>(cfg_.scheme.frames), static_cast<std::size_t>(cfg_.scheme.size()),
                               in.image[0].size(0), in.image[0].size(2), in.image[0].size(3));
  }
  /// The gradients of the intermediate frames (one per direction; kept in warped_grads_) from those
  /// of object_inputs()' outputs; empty when neither is given.
  template <class T>
  std::vector<TensorView<const T, 4>> warped_image_grads(const Objective<T>& e, const char* fn,
                                                         const std::optional<py::array>& g1,
                                                         const std::optional<py::array>& g2) {
    const auto v1 = view<T, 4>(g1, fn, "grad_first", "(total, C, H, W)");
    const auto v2 = view<T, 4>(g2, fn, "grad_second", "(total, C, H, W)");
    if (!v1.defined() && !v2.defined()) return {};
    auto& buffers = std::get<std::vector<Tensor<T, 4>>>(warped_grads_);
    const auto& shape = e.synthesis().direction(0).warped_image.shape();
    buffers.assign(static_cast<std::size_t>(cfg_.scheme.size()), Tensor<T, 4>(shape));
    std::vector<TensorView<T, 4>> out;
    for (auto& b : buffers) out.push_back(b.view());
    released([&] {
      e.object_inputs_backward(v1, v2, out);
      return 0;
    });
    return std::vector<TensorView<const T, 4>>(out.begin(), out.end());
  }
  void require_warp(const char* fn) const {
    if (!warped_) value_error(fn, "call warp() first");
  }
  template <class T>
  Objective<T>& engine(bool create) {
    auto& p = std::get<std::unique_ptr<Objective<T>>>(engines_);
    if (create && !p) p = std::make_unique<Objective<T>>(opt_, cfg_);
    return *p;
  }

  Options opt_;
  ObjectiveConfig cfg_;
  DType dtype_ = DType::f32;
  bool warped_ = false, evaluated_ = false;
  std::vector<py::array> inputs_;
  py::array motion_;
  std::tuple<std::unique_ptr<Objective<float>>, std::unique_ptr<Objective<double>>> engines_;
  std::tuple<std::vector<Tensor<float, 4>>, std::vector<Tensor<double, 4>>> warped_grads_;
};

}  // namespace

void bind_training_objective(py::module_& m) {
  py::class_<PyTrainingObjective>(m, "TrainingObjective", R"doc(
The training objective of eq. 1 over a training sample, with the re-arranged Obj-PoseNet batch of
§3.3 (objective.hpp): by default the paper's three-frame cyclic scheme (Fig. 5: frames t-1, t, t+1,
directions (0 -> 1), (1 -> 0), (2 -> 1), (1 -> 2)), the full method, pairs in temporal order.

    obj = insta_dm.TrainingObjective(variant="full")
    obj.warp(images, depths, masks, ego_poses, K)   # stage A; ego_poses[d] = P^0_{t->s} of direction d
    first, second = obj.object_inputs()             # Obj-PoseNet's input pairs (eq. 9)
    terms = obj.evaluate(motion, p_h)               # the network's outputs (total, 6); the five terms
    g_depths, g_egos, g_motion, g_ph = obj.backward(1.0, grad_first, grad_second)

Every term is a mean (docs/conventions.md, "The training objective"). variant: one of Table 3's
baseline, baseline+gc, inverse, inverse+gc, forward, full; scheme: three_frame or pair;
object_order: earlier_first or target_first; input_mean / input_std: the networks' image
normalisation in object_inputs. preset= / options= / keyword overrides as elsewhere.)doc")
      .def(py::init<const std::string&, py::object, const std::string&, const std::string&, const std::string&, bool,
                    double, double, py::kwargs>(),
           "preset"_a = "paper", "options"_a = py::none(), "variant"_a = "full", "scheme"_a = "three_frame",
           "object_order"_a = "earlier_first", "normalise_instance_gradients"_a = true, "input_mean"_a = 0.0,
           "input_std"_a = 1.0)
      .def_property_readonly("options", &PyTrainingObjective::options)
      .def_property_readonly("frames", &PyTrainingObjective::frames)
      .def_property_readonly("directions", &PyTrainingObjective::directions)
      .def("warp", &PyTrainingObjective::warp, "images"_a, "depths"_a, "masks"_a, "ego_poses"_a, "K"_a,
           "Stage A of every direction; lists of arrays per frame (images, depths, masks) and per direction (ego poses).")
      .def("instances", &PyTrainingObjective::instances, "The re-arranged instances of the last warp (a dict).")
      .def("object_inputs", &PyTrainingObjective::object_inputs, "Obj-PoseNet's input pairs -> (first, second).")
      .def("evaluate", &PyTrainingObjective::evaluate, "motion"_a, "height_prior"_a,
           "Stage B from the network's outputs (total, 6) and p_h -> the terms (a dict).")
      .def("backward", &PyTrainingObjective::backward, "grad_total"_a = 1.0, "grad_first"_a = py::none(),
           "grad_second"_a = py::none(),
           "-> (depth gradients per frame, ego-pose gradients per direction, motion gradient, p_h gradient)")
      .def("object_inputs_backward", &PyTrainingObjective::object_inputs_backward, "grad_first"_a = py::none(),
           "grad_second"_a = py::none(),
           "Gradients of object_inputs()' outputs -> (depth gradients per frame, ego-pose gradients per direction).")
      .def("direction", &PyTrainingObjective::direction, "d"_a, "Direction d's intermediates and results (a dict).");
}

}  // namespace insta_dm::python
