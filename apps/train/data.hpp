// apps/train/data.hpp: training data for the application, free of LibTorch: the KITTI-VIS loader
// (the layout of insta_dm/io/kitti_vis.hpp, real or synthetic data through the same code), the
// authors' video instance association, augmentation, and the built-in synthetic dataset cache.
//
// A training sample is three consecutive frames (t-1, t, t+1) of one scene. Their instance masks
// are associated as the authors' loader does (paper §4.2), steps 1-3 by the library's
// insta_dm/tracking/ (flow_consistency, carried_iou, match_iou: the code insta_dm_annotate runs):
//   1. per reference frame r, the non-occluded target pixels from the bidirectional flow
//      consistency of UnFlow: |F_tr(p) + F_rt(p + F_tr(p))|^2 < 0.01 (|F_tr|^2 + |F_rt|^2) + 0.5,
//      and p + F_tr(p) inside the image;
//   2. each reference mask is carried into the target frame along F_tr (nearest pixel) on those
//      pixels, and the IoU of every (target, carried reference) pair is computed there;
//   3. pairs with IoU > tau (0.5) are matched, greedily by decreasing IoU, each mask at most once;
//   4. a target instance matched in both references is kept; the kept instances are sorted by their
//      size in the target frame (largest first) and at most mni of them are used. Channel k of the
//      three frames' mask stacks is then the same object; unused channels are zero.
// An unmatched instance is part of the background, as in the released code.
// "ids" association (channels already tracked, e.g. the synthetic data without flows) keeps the
// channels that are non-empty in all three frames, sorted the same way.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <Eigen/Core>

#include <insta_dm/io/kitti_vis.hpp>
#include <insta_dm/tensor.hpp>

#include "api.hpp"

namespace insta_dm::train {

/// splitmix64: small, fast, fully specified (the same stream on every platform), one 64-bit state
/// that a checkpoint stores.
class Rng {
 public:
  explicit Rng(std::uint64_t seed = 0) : state_(seed) {}
  std::uint64_t next() {
    std::uint64_t z = (state_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  double uniform() { return static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0); }  // [0, 1)
  std::int64_t below(std::int64_t n) { return static_cast<std::int64_t>(uniform() * static_cast<double>(n)); }
  std::uint64_t state() const { return state_; }
  void set_state(std::uint64_t s) { state_ = s; }

 private:
  std::uint64_t state_;
};

// ------------------------------------------------------------------------------------------------
// Image helpers (planar float tensors)

/// An image (C, H, W) at (C, h, w) by the library's resize_image (insta_dm/resize.hpp, the pixel
/// mapping of scale_intrinsics): ResizeFilter::area where it shrinks (antialiased), bilinear where it
/// enlarges (the augmentation's zoom). Masks and depth use ResizeFilter::nearest.
Tensor<float, 3> resize_picture(const Tensor<float, 3>& image, Index h, Index w);

// ------------------------------------------------------------------------------------------------
// Instance association

/// 1 where the target pixel's flow to the reference is consistent with the flow back (UnFlow) and
/// lands inside the image. flow_tr (2, H, W) on the target's pixels, flow_rt (2, H, W) on the
/// reference's pixels.
Tensor<float, 2> flow_consistency_mask(const Tensor<float, 3>& flow_tr, const Tensor<float, 3>& flow_rt);

/// For each target instance, the index of its matched reference instance or -1 (steps 2-3 of the
/// file comment). masks (N, H, W) 0/1.
std::vector<int> match_instances(const Tensor<float, 3>& target_masks, const Tensor<float, 3>& reference_masks,
                                 const Tensor<float, 3>& flow_tr, const Tensor<float, 2>& consistent, double tau);

/// channel[f][k]: the index, in frame f's (t-1, t, t+1) segmentation, of the k-th kept instance.
struct Association {
  std::array<std::vector<int>, 3> channel;
  std::int64_t size() const { return static_cast<std::int64_t>(channel[1].size()); }
};

/// Step 4: from the target's matches in both references, sorted by target size, at most mni.
Association associate(const Tensor<float, 3>& target_masks, const std::vector<int>& match_prev,
                      const std::vector<int>& match_next, std::int64_t max_instances);
/// The "ids" association: channels non-empty in all three frames.
Association associate_by_ids(const std::array<const Tensor<float, 3>*, 3>& masks, std::int64_t max_instances);

// ------------------------------------------------------------------------------------------------
// Batches


/// B samples of three frames at the network size, augmented: frame 0 = t-1, 1 = t, 2 = t+1.
struct Batch {
  std::int64_t B = 0, N = 0, H = 0, W = 0;
  std::array<std::vector<float>, 3> image;  ///< (B, 3, H, W) in [0, 1]
  std::array<std::vector<float>, 3> masks;  ///< (B, N, H, W) 0/1, channel k = the same object
  std::vector<float> K;                     ///< (B, 3, 3)
  bool has_depth = false;                   ///< DataConfig::load_depth
  std::array<std::vector<float>, 3> depth;  ///< (B, 1, H, W) ground truth, with has_depth
  std::int64_t instances = 0;               ///< non-empty target channels over the batch
  /// Ground-truth motions, where the data has poses/ (and objects/ for the objects; the synthetic
  /// data does): translations in metres, in the camera frame of the batch (mirrored with a flip).
  /// Per direction d of SynthesisScheme::three_frame() (s, t): (t-1 -> t), (t -> t-1), (t+1 -> t),
  /// (t -> t+1), frames 0 = t-1, 1 = t, 2 = t+1:
  ///   ego_motion[d]    (B, 3)     of P^0_{t->s} = T_{c_s <- c_t}, the ego-motion that warps I_s to I_t;
  ///   object_motion[d] (B, N, 3)  of P^k_{t->fw} = T_{c_t <- w} T_{w <- o}(s) T_{o <- w}(t) T_{w <- c_t},
  ///                    object k's motion from the target to the intermediate frame (eq. 9):
  ///                    zero for a parked object; NaN where unknown (an empty channel, an object
  ///                    absent in either frame, or channels of different objects in the three frames).
  bool has_motion = false;  ///< every sample's scene has camera poses
  std::array<std::vector<float>, 4> ego_motion, object_motion;
  /// (B, N) with has_motion: instance k's MotionGroup (how the object moves and what it is, from
  /// objects.txt), for the motion checks by group; unknown where object_motion is NaN.
  std::vector<std::uint8_t> object_group;
};

/// A held-out frame with ground truth.
struct EvalFrame {
  Tensor<float, 3> image;   ///< (3, H, W) at the network size
  Tensor<float, 2> depth;   ///< ground truth at its native size
  Tensor<float, 2> object;  ///< (same size) 1 on instance pixels
  /// (same size, row-major) ObjectMotion (metrics.hpp) of each instance pixel, from the scene's
  /// objects/SCENE/objects.txt (written with the synthetic data); empty when there is none.
  std::vector<std::uint8_t> motion;
  std::string name;
};

/// A held-out scene with camera poses, every frame at the network size: the Ego-PoseNet's odometry
/// (metrics.hpp, OdometryMetrics).
struct EvalSequence {
  std::string name;
  std::vector<Tensor<float, 3>> images;          ///< (3, H, W) in [0, 1], frames 0 .. F-1
  std::vector<io::Matrix34d> camera_to_world;    ///< poses/SCENE.txt, one per frame
};

/// The folder of the built-in synthetic dataset for `config` (under config.cache or the default cache).
std::string synthetic_dataset_path(const DataConfig& config);
/// Generates it unless it is complete (written to a temporary folder, then renamed). Returns the path.
std::string ensure_synthetic_dataset(const DataConfig& config);

class Dataset {
 public:
  /// Opens config.data (a KITTI-VIS folder) or the synthetic dataset (generated on first use).
  /// `need_instances`: the variant uses masks (segmentation required). std::invalid_argument on
  /// missing or malformed data.
  explicit Dataset(const DataConfig& config, bool need_instances = true);
  ~Dataset();
  Dataset(const Dataset&) = delete;
  Dataset& operator=(const Dataset&) = delete;

  std::int64_t num_samples() const { return static_cast<std::int64_t>(samples_.size()); }
  const std::string& root() const { return root_; }
  std::string describe() const;

  /// The association of training sample i (computed once, then cached).
  const Association& association(std::int64_t i) const;
  /// A batch of the given samples; `rng` drives the augmentation (when enabled in the config).
  Batch batch(const std::vector<std::int64_t>& samples, Rng& rng) const;
  /// The same with one random stream per sample (rngs[i] drives sample i's augmentation), so that a
  /// sample is augmented alike whichever batch or process it lands in (data-parallel training).
  Batch batch(const std::vector<std::int64_t>& samples, std::vector<Rng>& rngs) const;
  /// Held-out frames of the val split that have ground-truth depth (evenly spaced, at most
  /// config.eval_frames); empty if there are none.
  std::vector<EvalFrame> eval_frames() const;
  /// The held-out scenes that have poses/SCENE.txt and 3 or more frames, all frames (empty if none).
  std::vector<EvalSequence> eval_sequences() const;

 private:
  struct Frame;
  struct Sample {
    std::size_t scene;
    Index t;
  };
  std::shared_ptr<const Frame> frame(std::size_t scene, Index t) const;
  Batch make_batch(const std::vector<std::int64_t>& samples, Rng* shared, std::vector<Rng>* per_sample) const;

  DataConfig config_;
  bool instances_;
  std::string root_;
  std::vector<io::KittiVisScene> scenes_;     // train split
  std::vector<io::KittiVisScene> val_scenes_;
  std::vector<Sample> samples_;
  bool use_flow_ = true;
  mutable std::mutex mutex_;
  mutable std::map<std::pair<std::size_t, Index>, std::shared_ptr<const Frame>> frames_;
  mutable std::size_t cached_bytes_ = 0;
  mutable std::map<std::int64_t, Association> associations_;
};

}  // namespace insta_dm::train
