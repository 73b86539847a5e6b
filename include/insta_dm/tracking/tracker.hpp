// insta_dm/tracking/tracker.hpp: track ids over a whole sequence from per-frame instance masks
// (a segmenter's output, no identities) and the optical flow between adjacent frames: the paper's
// auto-annotation (§4.2). Frame t's masks are matched with frame t-1's (association.hpp:
// carried_iou on the flow-consistent pixels, match_iou with tau); a matched mask continues the
// track of its match, an unmatched one starts a new track. Ids are 1, 2, ... in order of
// appearance and never reused: a track that misses one frame has ended, and its object, seen
// again, gets a new id (the paper needs adjacent frames only).
#pragma once

#include <algorithm>
#include <numeric>
#include <string>
#include <vector>

#include "../detail/check.hpp"
#include "../tensor.hpp"
#include "association.hpp"
#include "flow_consistency.hpp"

namespace insta_dm::tracking {

struct TrackerOptions {
  double tau = 0.5;                    ///< tracked when IoU > tau (paper §4.2)
  MatchRule rule = MatchRule::greedy;  ///< greedy (the paper's) or hungarian
  bool use_consistency = true;         ///< leave out flow-inconsistent pixels (UnFlow); else all pixels
                                       ///< whose flow lands inside the image count
  FlowConsistencyOptions consistency;
  Index min_mask_pixels = 1;  ///< smaller masks are dropped (id 0) before matching
  Index max_instances = 0;    ///< per frame, the largest masks first; 0: no limit
};

/// One track of a sequence.
struct Track {
  int id = 0;
  int class_id = 0;
  Index first_frame = 0, last_frame = 0;  ///< the frames it spans (consecutive: no gaps)
  Index length() const { return last_frame - first_frame + 1; }
};

class Tracker {
 public:
  explicit Tracker(const TrackerOptions& options = {}) : options_(options) {
    constexpr const char* fn = "Tracker";
    if (!(options.tau >= 0 && options.tau < 1))
      insta_dm::detail::fail(fn, "option 'tau' must be in [0, 1), got " + std::to_string(options.tau));
    if (options.min_mask_pixels < 0)
      insta_dm::detail::fail(fn, "option 'min_mask_pixels' must be >= 0, got " + std::to_string(options.min_mask_pixels));
    if (options.max_instances < 0)
      insta_dm::detail::fail(fn, "option 'max_instances' must be >= 0, got " + std::to_string(options.max_instances));
  }

  /// Adds the next frame's masks (N, H, W) and returns the track id of each mask (0: dropped by
  /// min_mask_pixels / max_instances). From the second frame on, flow_to_prev (2, H, W; this frame
  /// -> the previous, on this frame's pixels: flow_b of the pair) is required, and flow_from_prev
  /// (previous -> this frame, on the previous frame's pixels: flow_f) when use_consistency is on.
  /// class_ids: one per mask, or empty (all 0); masks of different classes never match.
  std::vector<int> add_frame(const Tensor<float, 3>& masks, const Tensor<float, 3>* flow_to_prev = nullptr,
                             const Tensor<float, 3>* flow_from_prev = nullptr, const std::vector<int>& class_ids = {}) {
    constexpr const char* fn = "Tracker::add_frame";
    const Index N = masks.shape()[0], H = masks.shape()[1], W = masks.shape()[2];
    if (!class_ids.empty() && static_cast<Index>(class_ids.size()) != N)
      insta_dm::detail::fail(fn, "argument 'class_ids' must be empty or hold one id per mask (" + std::to_string(N) +
                                     "), got " + std::to_string(class_ids.size()));
    if (frames_ > 0 && (H != H_ || W != W_))
      insta_dm::detail::fail(fn, "argument 'masks' has shape " + shape_string(masks.shape()) + ", expected (*, " +
                                     std::to_string(H_) + ", " + std::to_string(W_) + ") like the previous frames");
    // Which masks take part: large enough, at most max_instances, the largest first.
    const std::vector<Index> area = mask_areas(masks);
    std::vector<Index> keep;
    for (Index k = 0; k < N; ++k)
      if (area[static_cast<std::size_t>(k)] >= std::max<Index>(options_.min_mask_pixels, 1)) keep.push_back(k);
    if (options_.max_instances > 0 && static_cast<Index>(keep.size()) > options_.max_instances) {
      std::stable_sort(keep.begin(), keep.end(),
                       [&](Index a, Index b) { return area[static_cast<std::size_t>(a)] > area[static_cast<std::size_t>(b)]; });
      keep.resize(static_cast<std::size_t>(options_.max_instances));
      std::sort(keep.begin(), keep.end());
    }
    const Index K = static_cast<Index>(keep.size());
    Tensor<float, 3> kept({K, H, W});
    std::vector<int> kept_class(static_cast<std::size_t>(K), 0);
    for (Index i = 0; i < K; ++i) {
      const Index k = keep[static_cast<std::size_t>(i)];
      std::copy(masks.data() + k * H * W, masks.data() + (k + 1) * H * W, kept.data() + i * H * W);
      if (!class_ids.empty()) kept_class[static_cast<std::size_t>(i)] = class_ids[static_cast<std::size_t>(k)];
    }
    std::vector<int> match(static_cast<std::size_t>(K), -1);
    if (frames_ > 0) {
      if (!flow_to_prev) insta_dm::detail::fail(fn, "argument 'flow_to_prev' is required from the second frame on");
      detail::check_flow(fn, "flow_to_prev", *flow_to_prev, H, W);
      Tensor<float, 2> consistent;
      if (options_.use_consistency) {
        if (!flow_from_prev)
          insta_dm::detail::fail(fn, "argument 'flow_from_prev' is required with use_consistency");
        detail::check_flow(fn, "flow_from_prev", *flow_from_prev, H, W);
        consistent = flow_consistency(*flow_to_prev, *flow_from_prev, options_.consistency);
      } else {
        consistent = in_view(*flow_to_prev);
      }
      Tensor<double, 2> iou = carried_iou(kept, prev_masks_, *flow_to_prev, consistent);
      for (Index i = 0; i < K; ++i)
        for (Index j = 0; j < iou.shape()[1]; ++j)
          if (kept_class[static_cast<std::size_t>(i)] != prev_class_[static_cast<std::size_t>(j)]) iou(i, j) = 0.0;
      match = match_iou(iou, options_.tau, options_.rule);
    }
    std::vector<int> ids(static_cast<std::size_t>(N), 0), kept_ids(static_cast<std::size_t>(K), 0);
    for (Index i = 0; i < K; ++i) {
      const int m = match[static_cast<std::size_t>(i)];
      int id;
      if (m >= 0) {
        id = prev_ids_[static_cast<std::size_t>(m)];
        tracks_[static_cast<std::size_t>(id - 1)].last_frame = frames_;
      } else {
        id = static_cast<int>(tracks_.size()) + 1;
        tracks_.push_back(Track{id, kept_class[static_cast<std::size_t>(i)], frames_, frames_});
      }
      kept_ids[static_cast<std::size_t>(i)] = id;
      ids[static_cast<std::size_t>(keep[static_cast<std::size_t>(i)])] = id;
    }
    prev_masks_ = std::move(kept);
    prev_ids_ = std::move(kept_ids);
    prev_class_ = std::move(kept_class);
    H_ = H;
    W_ = W;
    ++frames_;
    return ids;
  }

  const std::vector<Track>& tracks() const { return tracks_; }  ///< tracks()[id - 1] is track id
  Index num_frames() const { return frames_; }
  const TrackerOptions& options() const { return options_; }

 private:
  static Tensor<float, 2> in_view(const Tensor<float, 3>& f) {
    const Index H = f.shape()[1], W = f.shape()[2];
    Tensor<float, 2> m({H, W});
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        const double qx = double(x) + f(0, y, x), qy = double(y) + f(1, y, x);
        m(y, x) = (qx >= 0 && qx <= double(W - 1) && qy >= 0 && qy <= double(H - 1)) ? 1.0f : 0.0f;
      }
    return m;
  }

  TrackerOptions options_;
  std::vector<Track> tracks_;
  Tensor<float, 3> prev_masks_;
  std::vector<int> prev_ids_, prev_class_;
  Index frames_ = 0, H_ = 0, W_ = 0;
};

/// The track ids of a whole sequence: ids[t][k] for mask k of frame t (0: dropped).
struct TrackedSequence {
  std::vector<std::vector<int>> ids;
  std::vector<Track> tracks;
};

/// Tracks F frames: masks[t] (N_t, H, W), flow_f[t] (t -> t+1 on t's pixels) and flow_b[t]
/// (t+1 -> t on t+1's pixels) for t < F-1 (the KITTI-VIS naming); class_ids empty or one list
/// per frame.
inline TrackedSequence track_sequence(const std::vector<Tensor<float, 3>>& masks, const std::vector<Tensor<float, 3>>& flow_f,
                                      const std::vector<Tensor<float, 3>>& flow_b, const TrackerOptions& options = {},
                                      const std::vector<std::vector<int>>& class_ids = {}) {
  constexpr const char* fn = "track_sequence";
  const std::size_t F = masks.size();
  if (F > 0 && (flow_b.size() != F - 1 || (options.use_consistency && flow_f.size() != F - 1)))
    insta_dm::detail::fail(fn, "expected " + std::to_string(F - 1) + " forward and backward flows for " +
                                   std::to_string(F) + " frames, got " + std::to_string(flow_f.size()) + " and " +
                                   std::to_string(flow_b.size()));
  if (!class_ids.empty() && class_ids.size() != F)
    insta_dm::detail::fail(fn, "argument 'class_ids' must be empty or hold one list per frame (" + std::to_string(F) +
                                   "), got " + std::to_string(class_ids.size()));
  Tracker tracker(options);
  TrackedSequence out;
  for (std::size_t t = 0; t < F; ++t) {
    const std::vector<int> none;
    const std::vector<int>& cls = class_ids.empty() ? none : class_ids[t];
    if (t == 0)
      out.ids.push_back(tracker.add_frame(masks[t], nullptr, nullptr, cls));
    else
      out.ids.push_back(tracker.add_frame(masks[t], &flow_b[t - 1], options.use_consistency ? &flow_f[t - 1] : nullptr, cls));
  }
  out.tracks = tracker.tracks();
  return out;
}

}  // namespace insta_dm::tracking
