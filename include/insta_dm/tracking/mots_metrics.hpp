// insta_dm/tracking/mots_metrics.hpp: the MOTS measures of Voigtlaender et al. ("MOTS:
// Multi-Object Tracking and Segmentation", CVPR 2019, §4) that the paper's Table "Validation of
// our auto-annotation" reports, per class:
//   a hypothesis mask h and a ground-truth mask m of the same frame and class correspond when
//   IoU(h, m) > 0.5 (one-to-one: with non-overlapping masks a mask can correspond to one mask at
//   most; overlapping masks are matched greedily by IoU, association.hpp);
//   TP = corresponding pairs, soft TP = the sum of their IoUs, FN = unmatched ground truth,
//   FP = unmatched hypotheses (except those whose area lies mostly, > ignore_overlap, inside the
//   frame's ignore regions: class 10 in KITTI MOTS);
//   IDS = ground-truth masks whose hypothesis id differs from the id of the last corresponding
//   hypothesis of the same ground-truth track (its predecessor);
//   MOTSA = (TP - FP - IDS) / |M|, sMOTSA = (soft TP - FP - IDS) / |M|, MOTSP = soft TP / TP,
//   with |M| the number of ground-truth masks.
// Empty masks (an object not visible in a frame) are no masks: they are skipped on both sides.
// The paper sets IDS to 0 for its own method ("we set IDS as zero when measuring sMOTSA and
// MOTSA", §4.2): smotsa(false), motsa(false).
#pragma once

#include <cmath>
#include <limits>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "../detail/check.hpp"
#include "../tensor.hpp"
#include "association.hpp"

namespace insta_dm::tracking {

/// One frame's masks (N, H, W) with a track id and a class per mask.
struct InstanceFrame {
  Tensor<float, 3> masks;
  std::vector<int> track_ids;
  std::vector<int> class_ids;
};

struct MotsOptions {
  double iou_threshold = 0.5;  ///< correspondence: IoU > this
  int ignore_class = 10;       ///< ground-truth masks of this class are ignore regions (-1: none)
  double ignore_overlap = 0.5; ///< an unmatched hypothesis is not a FP when |h & ignore| / |h| > this
};

/// Counts over one or more sequences of one class.
struct MotsCounts {
  Index tp = 0, fp = 0, fn = 0, ids = 0;
  Index gt = 0;          ///< ground-truth masks |M|
  Index hypotheses = 0;  ///< hypothesis masks (ignored ones included)
  Index ignored = 0;     ///< unmatched hypotheses inside ignore regions
  double soft_tp = 0.0;  ///< sum of the IoUs of the TPs

  double motsa(bool count_ids = true) const {
    return gt > 0 ? (double(tp) - double(fp) - (count_ids ? double(ids) : 0.0)) / double(gt)
                  : std::numeric_limits<double>::quiet_NaN();
  }
  double smotsa(bool count_ids = true) const {
    return gt > 0 ? (soft_tp - double(fp) - (count_ids ? double(ids) : 0.0)) / double(gt)
                  : std::numeric_limits<double>::quiet_NaN();
  }
  double motsp() const { return tp > 0 ? soft_tp / double(tp) : std::numeric_limits<double>::quiet_NaN(); }
  MotsCounts& operator+=(const MotsCounts& o) {
    tp += o.tp;
    fp += o.fp;
    fn += o.fn;
    ids += o.ids;
    gt += o.gt;
    hypotheses += o.hypotheses;
    ignored += o.ignored;
    soft_tp += o.soft_tp;
    return *this;
  }
};

namespace detail {
inline void check_frame(const char* fn, const char* what, const InstanceFrame& f, std::size_t t) {
  const std::size_t N = static_cast<std::size_t>(f.masks.shape()[0]);
  if (f.track_ids.size() != N || f.class_ids.size() != N)
    insta_dm::detail::fail(fn, std::string(what) + " frame " + std::to_string(t) + ": " + std::to_string(N) +
                                   " masks but " + std::to_string(f.track_ids.size()) + " track ids and " +
                                   std::to_string(f.class_ids.size()) + " class ids");
}
inline Tensor<float, 3> select(const Tensor<float, 3>& m, const std::vector<Index>& ks) {
  const Index H = m.shape()[1], W = m.shape()[2];
  Tensor<float, 3> out({static_cast<Index>(ks.size()), H, W});
  for (std::size_t i = 0; i < ks.size(); ++i)
    std::copy(m.data() + ks[i] * H * W, m.data() + (ks[i] + 1) * H * W, out.data() + static_cast<Index>(i) * H * W);
  return out;
}
}  // namespace detail

namespace detail {

/// One frame of one class: updates `c` and the predecessors `last_hyp` (ground-truth track -> id of
/// its last corresponding hypothesis). hyp may be null (no hypotheses in this frame).
inline void mots_frame(const InstanceFrame& g, const InstanceFrame* hyp, int class_id, const MotsOptions& options,
                       std::size_t t, MotsCounts& c, std::map<int, int>& last_hyp) {
  constexpr const char* fn = "evaluate_mots";
  check_frame(fn, "ground-truth", g, t);
  const Index H = g.masks.shape()[1], W = g.masks.shape()[2];
  std::vector<Index> gk, ik, hk;
  const std::vector<Index> g_area = mask_areas(g.masks);
  for (Index k = 0; k < g.masks.shape()[0]; ++k) {
    if (g_area[static_cast<std::size_t>(k)] == 0) continue;
    const int cl = g.class_ids[static_cast<std::size_t>(k)];
    if (cl == class_id) gk.push_back(k);
    else if (options.ignore_class >= 0 && cl == options.ignore_class) ik.push_back(k);
  }
  Tensor<float, 3> hm({0, H, W});
  std::vector<int> hid;
  if (hyp) {
    const InstanceFrame& h = *hyp;
    check_frame(fn, "hypothesis", h, t);
    if (h.masks.shape()[0] > 0 && (h.masks.shape()[1] != H || h.masks.shape()[2] != W))
      insta_dm::detail::fail(fn, "hypothesis frame " + std::to_string(t) + " has masks " + shape_string(h.masks.shape()) +
                                     ", the ground truth (*, " + std::to_string(H) + ", " + std::to_string(W) + ")");
    const std::vector<Index> h_area = mask_areas(h.masks);
    for (Index k = 0; k < h.masks.shape()[0]; ++k)
      if (h.class_ids[static_cast<std::size_t>(k)] == class_id && h_area[static_cast<std::size_t>(k)] > 0) hk.push_back(k);
    hm = select(h.masks, hk);
    for (Index k : hk) hid.push_back(h.track_ids[static_cast<std::size_t>(k)]);
  }
  const Tensor<float, 3> gm = select(g.masks, gk);
  const Tensor<double, 2> iou = mask_iou(gm, hm);
  const std::vector<int> match = match_iou(iou, options.iou_threshold, MatchRule::greedy);
  std::vector<char> hyp_used(hk.size(), 0);
  c.gt += static_cast<Index>(gk.size());
  c.hypotheses += static_cast<Index>(hk.size());
  for (std::size_t i = 0; i < gk.size(); ++i) {
    const int j = match[i];
    if (j < 0) {
      ++c.fn;
      continue;
    }
    hyp_used[static_cast<std::size_t>(j)] = 1;
    ++c.tp;
    c.soft_tp += iou(static_cast<Index>(i), j);
    const int gid = g.track_ids[static_cast<std::size_t>(gk[i])], h_id = hid[static_cast<std::size_t>(j)];
    const auto it = last_hyp.find(gid);
    if (it != last_hyp.end() && it->second != h_id) ++c.ids;
    last_hyp[gid] = h_id;
  }
  // Unmatched hypotheses: FP unless mostly inside the ignore regions.
  std::vector<Index> unmatched;
  for (std::size_t j = 0; j < hk.size(); ++j)
    if (!hyp_used[j]) unmatched.push_back(static_cast<Index>(j));
  if (unmatched.empty()) return;
  std::vector<char> ignore(static_cast<std::size_t>(H * W), 0);
  for (Index k : ik)
    for (Index p = 0; p < H * W; ++p) ignore[static_cast<std::size_t>(p)] |= g.masks.data()[k * H * W + p] > 0.5f;
  for (Index j : unmatched) {
    Index area = 0, inside = 0;
    for (Index p = 0; p < H * W; ++p)
      if (hm.data()[j * H * W + p] > 0.5f) {
        ++area;
        inside += ignore[static_cast<std::size_t>(p)];
      }
    if (area > 0 && double(inside) / double(area) > options.ignore_overlap)
      ++c.ignored;
    else
      ++c.fp;
  }
}

}  // namespace detail

/// The MOTS counts accumulated frame by frame, per class (so that long sequences need not be held
/// in memory): add_frame for each frame of a sequence in order, end_sequence between sequences
/// (IDS never cross sequences).
class MotsAccumulator {
 public:
  explicit MotsAccumulator(const MotsOptions& options = {}) : options_(options) {
    if (!(options.iou_threshold >= 0.5 && options.iou_threshold < 1))
      insta_dm::detail::fail("MotsAccumulator", "option 'iou_threshold' must be in [0.5, 1) (one-to-one matches), got " +
                                                    std::to_string(options.iou_threshold));
  }
  /// Frame t of the current sequence; hyp null or empty when nothing was predicted.
  void add_frame(const InstanceFrame& gt, const InstanceFrame* hyp = nullptr) {
    std::set<int> classes;
    for (int c : gt.class_ids) classes.insert(c);
    if (hyp)
      for (int c : hyp->class_ids) classes.insert(c);
    classes.erase(options_.ignore_class);
    for (int c : classes) detail::mots_frame(gt, hyp, c, options_, frame_, counts_[c], last_hyp_[c]);
    ++frame_;
  }
  void end_sequence() {
    last_hyp_.clear();
    frame_ = 0;
  }
  const std::map<int, MotsCounts>& counts() const { return counts_; }
  MotsCounts total() const {
    MotsCounts all;
    for (const auto& [c, n] : counts_) all += n;
    return all;
  }

 private:
  MotsOptions options_;
  std::map<int, MotsCounts> counts_;
  std::map<int, std::map<int, int>> last_hyp_;
  std::size_t frame_ = 0;
};

/// Counts per class (every class of the ground truth and the hypotheses but the ignore class) of
/// one sequence: gt[t] and hyp[t] are frame t's masks (missing frames at the end of hyp count as
/// empty; all frames the same H x W).
inline std::map<int, MotsCounts> evaluate_mots(const std::vector<InstanceFrame>& gt, const std::vector<InstanceFrame>& hyp,
                                               const MotsOptions& options = {}) {
  if (hyp.size() > gt.size())
    insta_dm::detail::fail("evaluate_mots", "the hypothesis has " + std::to_string(hyp.size()) +
                                                " frames, the ground truth only " + std::to_string(gt.size()));
  MotsAccumulator acc(options);
  for (std::size_t t = 0; t < gt.size(); ++t) acc.add_frame(gt[t], t < hyp.size() ? &hyp[t] : nullptr);
  return acc.counts();
}

}  // namespace insta_dm::tracking
