// python/src/tracking.cpp: the auto-annotation (insta_dm/tracking/, paper §4.2), COCO RLE and the
// MOTS measures (io/mots.hpp, tracking/mots_metrics.hpp) as the submodule insta_dm.tracking.
// Arrays are copied in (float32 masks and flows, any numeric dtype accepted) and out, and the GIL
// is released around the library calls; the library's checks raise ValueError, malformed RLE
// strings too.
#include <map>

#include <insta_dm/io/mots.hpp>
#include <insta_dm/tracking/association.hpp>
#include <insta_dm/tracking/flow_consistency.hpp>
#include <insta_dm/tracking/mots_metrics.hpp>
#include <insta_dm/tracking/tracker.hpp>

#include "common.hpp"

namespace insta_dm::python {

namespace {

using farray = py::array_t<float, py::array::c_style | py::array::forcecast>;

template <int N>
Tensor<float, N> to_tensor(const farray& a, const char* name) {
  if (a.ndim() != N) throw std::invalid_argument(cat("argument '", name, "' must have ", N, " dimensions, got ", a.ndim()));
  std::array<Index, N> sh{};
  for (int d = 0; d < N; ++d) sh[static_cast<std::size_t>(d)] = static_cast<Index>(a.shape(d));
  Tensor<float, N> t(sh);
  std::copy(a.data(), a.data() + t.numel(), t.data());
  return t;
}

template <class T, int N>
py::array_t<T> to_numpy(const Tensor<T, N>& t) {
  std::vector<py::ssize_t> sh(t.shape().begin(), t.shape().end());
  py::array_t<T> out(sh);
  std::copy(t.data(), t.data() + t.numel(), out.mutable_data());
  return out;
}

tracking::TrackerOptions tracker_options(double tau, const std::string& rule, bool use_consistency, Index min_mask_pixels,
                                         Index max_instances) {
  tracking::TrackerOptions o;
  o.tau = tau;
  o.rule = tracking::match_rule_from_string(rule);
  o.use_consistency = use_consistency;
  o.min_mask_pixels = min_mask_pixels;
  o.max_instances = max_instances;
  return o;
}

std::vector<tracking::InstanceFrame> frames_from(const py::list& seq, const char* name) {
  std::vector<tracking::InstanceFrame> out;
  for (const py::handle& h : seq) {
    const auto t = h.cast<py::tuple>();
    if (t.size() != 3)
      throw std::invalid_argument(cat("argument '", name, "': each frame must be a tuple (masks (N, H, W), track_ids, class_ids)"));
    tracking::InstanceFrame f;
    f.masks = to_tensor<3>(t[0].cast<farray>(), name);
    f.track_ids = t[1].cast<std::vector<int>>();
    f.class_ids = t[2].cast<std::vector<int>>();
    out.push_back(std::move(f));
  }
  return out;
}

py::dict counts_dict(const tracking::MotsCounts& c) {
  py::dict d;
  d["sMOTSA"] = c.smotsa();
  d["MOTSA"] = c.motsa();
  d["MOTSP"] = c.motsp();
  d["sMOTSA_ids0"] = c.smotsa(false);
  d["MOTSA_ids0"] = c.motsa(false);
  d["IDS"] = c.ids;
  d["TP"] = c.tp;
  d["FP"] = c.fp;
  d["FN"] = c.fn;
  d["GT"] = c.gt;
  d["soft_TP"] = c.soft_tp;
  d["ignored"] = c.ignored;
  return d;
}

}  // namespace

void bind_tracking(py::module_& parent) {
  py::module_ m = parent.def_submodule(
      "tracking", "The paper's auto-annotation (§4.2): UnFlow flow consistency, carried-mask IoU, matching, a sequence "
                  "tracker; COCO compressed RLE; the MOTS measures of Voigtlaender et al. 2019.");
  m.def(
      "flow_consistency",
      [](const farray& flow_ab, const farray& flow_ba, double alpha1, double alpha2) {
        tracking::FlowConsistencyOptions o{alpha1, alpha2};
        const Tensor<float, 3> a = to_tensor<3>(flow_ab, "flow_ab"), b = to_tensor<3>(flow_ba, "flow_ba");
        return to_numpy(released([&] { return tracking::flow_consistency(a, b, o); }));
      },
      "flow_ab"_a, "flow_ba"_a, "alpha1"_a = 0.01, "alpha2"_a = 0.5,
      "(H, W) 1 where |f_ab + f_ba(warped)|^2 < alpha1 (|f_ab|^2 + |f_ba(warped)|^2) + alpha2 and the point stays in view "
      "(UnFlow). Flows (2, H, W).");
  m.def(
      "mask_iou",
      [](const farray& a, const farray& b) {
        const Tensor<float, 3> ta = to_tensor<3>(a, "a"), tb = to_tensor<3>(b, "b");
        return to_numpy(released([&] { return tracking::mask_iou(ta, tb); }));
      },
      "a"_a, "b"_a, "IoU table (Na, Nb) of two mask stacks (N, H, W).");
  m.def(
      "carried_iou",
      [](const farray& t, const farray& r, const farray& f, const farray& c) {
        const Tensor<float, 3> tt = to_tensor<3>(t, "target_masks"), tr = to_tensor<3>(r, "reference_masks"),
                               tf = to_tensor<3>(f, "flow_tr");
        const Tensor<float, 2> tc = to_tensor<2>(c, "consistent");
        return to_numpy(released([&] { return tracking::carried_iou(tt, tr, tf, tc); }));
      },
      "target_masks"_a, "reference_masks"_a, "flow_tr"_a, "consistent"_a,
      "IoU table (Nt, Nr) of the target masks and the reference masks carried along flow_tr, on consistent pixels.");
  m.def(
      "match_iou",
      [](const py::array_t<double, py::array::c_style | py::array::forcecast>& iou, double tau, const std::string& rule) {
        if (iou.ndim() != 2) throw std::invalid_argument("match_iou: argument 'iou' must be 2-D");
        Tensor<double, 2> t({static_cast<Index>(iou.shape(0)), static_cast<Index>(iou.shape(1))});
        std::copy(iou.data(), iou.data() + t.numel(), t.data());
        return tracking::match_iou(t, tau, tracking::match_rule_from_string(rule));
      },
      "iou"_a, "tau"_a = 0.5, "rule"_a = "greedy", "Matched column of each row (-1: none), pairs with IoU > tau, 'greedy' or 'hungarian'.");

  py::class_<tracking::Tracker>(m, "Tracker", "Track ids over a sequence (new ids for new objects, ended tracks never reused).")
      .def(py::init([](double tau, const std::string& rule, bool use_consistency, Index min_mask_pixels, Index max_instances) {
             return tracking::Tracker(tracker_options(tau, rule, use_consistency, min_mask_pixels, max_instances));
           }),
           py::kw_only(), "tau"_a = 0.5, "rule"_a = "greedy", "use_consistency"_a = true, "min_mask_pixels"_a = 1,
           "max_instances"_a = 0)
      .def(
          "add_frame",
          [](tracking::Tracker& tr, const farray& masks, std::optional<farray> flow_to_prev, std::optional<farray> flow_from_prev,
             std::optional<std::vector<int>> class_ids) {
            const Tensor<float, 3> m = to_tensor<3>(masks, "masks");
            Tensor<float, 3> b, f;
            if (flow_to_prev) b = to_tensor<3>(*flow_to_prev, "flow_to_prev");
            if (flow_from_prev) f = to_tensor<3>(*flow_from_prev, "flow_from_prev");
            const std::vector<int> cls = class_ids.value_or(std::vector<int>{});
            return released([&] { return tr.add_frame(m, flow_to_prev ? &b : nullptr, flow_from_prev ? &f : nullptr, cls); });
          },
          "masks"_a, "flow_to_prev"_a = py::none(), "flow_from_prev"_a = py::none(), "class_ids"_a = py::none(),
          "Track id of each mask (N, H, W) of the next frame (0: dropped). flow_to_prev: this -> previous frame (flow_b), "
          "flow_from_prev: previous -> this (flow_f), both (2, H, W), from the second frame on.")
      .def_property_readonly("num_frames", &tracking::Tracker::num_frames)
      .def_property_readonly("tracks", [](const tracking::Tracker& tr) {
        py::list out;
        for (const auto& t : tr.tracks())
          out.append(py::dict("id"_a = t.id, "class_id"_a = t.class_id, "first_frame"_a = t.first_frame, "last_frame"_a = t.last_frame));
        return out;
      });

  m.def(
      "rle_encode",
      [](const farray& mask) { return io::rle_to_string(io::rle_encode(to_tensor<2>(mask, "mask"))); }, "mask"_a,
      "COCO compressed RLE string (pycocotools' format, column-major) of a mask (H, W).");
  m.def(
      "rle_decode",
      [](const std::string& s, Index height, Index width) {
        io::Rle r;
        try {
          r = io::rle_from_string(s, height, width);
        } catch (const io::FormatError& e) {
          throw std::invalid_argument(e.what());
        }
        const Tensor<float, 2> m = io::rle_decode(r);
        Tensor<std::uint8_t, 2> u({height, width});
        for (Index i = 0; i < m.numel(); ++i) u.data()[i] = m.data()[i] > 0.5f;
        return to_numpy(u);
      },
      "counts"_a, "height"_a, "width"_a, "The mask (H, W) uint8 of a COCO compressed RLE string; ValueError if malformed.");
  m.def(
      "rle_counts",
      [](const std::string& s, Index height, Index width) {
        try {
          return io::rle_from_string(s, height, width).counts;
        } catch (const io::FormatError& e) {
          throw std::invalid_argument(e.what());
        }
      },
      "counts"_a, "height"_a, "width"_a, "The uncompressed run lengths of a COCO compressed RLE string.");
  m.def(
      "evaluate_mots",
      [](const py::list& gt, const py::list& hyp, double iou_threshold, int ignore_class, double ignore_overlap) {
        tracking::MotsOptions o{iou_threshold, ignore_class, ignore_overlap};
        const std::vector<tracking::InstanceFrame> g = frames_from(gt, "gt"), h = frames_from(hyp, "hyp");
        const auto r = released([&] { return tracking::evaluate_mots(g, h, o); });
        py::dict out;
        tracking::MotsCounts all;
        for (const auto& [cls, c] : r) {
          out[py::int_(cls)] = counts_dict(c);
          all += c;
        }
        out["all"] = counts_dict(all);
        return out;
      },
      "gt"_a, "hyp"_a, "iou_threshold"_a = 0.5, "ignore_class"_a = 10, "ignore_overlap"_a = 0.5,
      "MOTS measures per class and 'all': gt and hyp are lists of frames (masks (N, H, W), track_ids, class_ids). "
      "Fractions (not percent); *_ids0 are the paper's variant with IDS counted as 0.");
}

}  // namespace insta_dm::python
