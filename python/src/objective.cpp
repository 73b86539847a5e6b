// python/src/objective.cpp: the pair-level engines, InstanceWiseSynthesis (instance_synthesis.hpp)
// and Objective (objective.hpp, eq. 1), both directions of a pair.
#include <insta_dm/instance_synthesis.hpp>
#include <insta_dm/objective.hpp>

#include "common.hpp"

namespace insta_dm::python {
namespace {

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
      return direction_dict(synthesis_of(engine<T>(false)).direction(d), evaluated_);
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

}  // namespace

void bind_objective(py::module_& m) {
  const char* warp_doc = "Stage A for both directions: background masks, forward-warped images, depths, rounded masks.";
  const char* direction_doc =
      "The intermediates of direction d (0: frame 1 -> 2, 1: 2 -> 1) as a dict of copies: background, warped_image "
      "(the Obj-PoseNet input), warped_depth, warped_valid, warped_masks, source_index, and after stage B "
      "reconstruction, valid_mask, inconsistency, weight, propagated_masks.";
  py::class_<PySynthesis>(m, "InstanceWiseSynthesis",
                          "The instance-wise synthesis of a pair in both directions (eq. 5-18): warp(), then "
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
           "the forward-warped images through the Obj-PoseNet input (eq. 9).");
}

}  // namespace insta_dm::python
