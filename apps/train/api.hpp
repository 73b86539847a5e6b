// apps/train/api.hpp: the training application's programmatic interface, free of LibTorch headers.
//
// insta_dm_train (main.cpp) parses its command line into these structs and calls these functions;
// the tests (tests/train/) call them directly. Everything that needs LibTorch lives in the
// libraries insta_dm_train_core (examples/train: the networks and the training step) and
// insta_dm_train_lib (trainer.cpp), so that only those translation units pay LibTorch's compile time.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include <insta_dm/objective.hpp>
#include <insta_dm/options.hpp>

#include "metrics.hpp"

namespace insta_dm::train {

// The six configurations of the paper's Table 3 are the library's (insta_dm/objective.hpp).
using insta_dm::all_variants;
using insta_dm::flags_of;
using insta_dm::name_of;
using insta_dm::parse_variant;
using insta_dm::Variant;
using insta_dm::VariantFlags;

/// Where the frames come from and how they are prepared.
struct DataConfig {
  std::string data;        ///< a KITTI-VIS-layout folder; empty: the built-in synthetic dataset
  std::string cache;       ///< root of the synthetic dataset cache; empty: $XDG_CACHE_HOME/insta_dm
                           ///< or ~/.cache/insta_dm
  std::int64_t width = 208, height = 64;  ///< network input size (frames are resized to it)
  std::int64_t max_instances = 3;         ///< mni: instances per frame, the largest first
  std::string association = "auto";       ///< "flow" (the authors' loader), "ids" (channels
                                          ///< already tracked), "auto" (flow when flows exist)
  double iou_threshold = 0.5;             ///< tau of the IoU matching (paper §4.2)
  bool augment = true;                    ///< random scale [1, 1.15], crop, horizontal flip
  // The synthetic dataset (ignored with `data`).
  std::int64_t synthetic_scenes = 12;
  std::int64_t synthetic_frames = 40;
  std::int64_t synthetic_objects = 6;
  std::uint64_t synthetic_seed = 0;
  int synthetic_supersampling = 1;  ///< s x s rays per pixel for the RGB (anti-aliasing)
  // Evaluation: frames of the val split with ground-truth depth, evenly spaced; 0: all.
  std::int64_t eval_frames = 160;
  bool load_depth = false;  ///< also load ground-truth depth into batches (TrainConfig::oracle_depth)
  bool verbose = true;  ///< print what is loaded or generated
};

/// Data-parallel training (distributed.hpp): N processes, one machine or several, each with its own
/// shard of every epoch and its own batch; gradients averaged every step over c10d / Gloo.
/// world_size 1 (the default) creates no process group and leaves the training unchanged.
struct DistConfig {
  int rank = 0;                          ///< 0 .. world_size - 1; rank 0 hosts the store and writes the outputs
  int world_size = 1;
  int local_rank = 0;                    ///< rank on this machine (torchrun's LOCAL_RANK; logged)
  std::string master_addr = "127.0.0.1"; ///< where rank 0's TCPStore listens
  int master_port = 29500;
  double timeout_s = 300;                ///< store, rendezvous and every collective: a dead or hung rank
                                         ///< ends the others after at most this long
  double bucket_mb = 25;                 ///< gradients are all-reduced in flat buckets of about this size
  std::int64_t check_every = 1;          ///< compare a checksum of the parameters of every rank every N steps (0: never)
};

struct TrainConfig {
  DataConfig data;
  DistConfig dist;
  std::string sampler = "auto";    ///< sample order: "shuffle" (one process: a permutation drawn from the
                                   ///< run's random stream, as before), "epoch" (the permutation of epoch e
                                   ///< seeded by (seed, e), dealt to the ranks round-robin; per-sample
                                   ///< augmentation seeds), "auto": shuffle for one process, epoch for several
  std::string batch_norm = "batch";  ///< "batch": batch statistics of each process's own batch (DDP's
                                     ///< default); "sync": of all processes' batches together (one process:
                                     ///< the same as "batch"); "frozen": BatchNorm layers in eval mode
  std::string out = "out/train";  ///< run folder: log.csv, checkpoint.pt, pictures/, eval.json
  Options options = Options::paper();
  Variant variant = Variant::full;
  std::int64_t batch_size = 4;
  std::int64_t steps = 1200;          ///< total optimiser steps of the run (a resumed run continues to it)
  double lr = 1e-4;
  double beta1 = 0.9, beta2 = 0.999;
  std::int64_t lr_decay_epochs = 50;  ///< lr halves every this many epochs (0: never)
  std::int64_t epoch_size = 0;        ///< steps per epoch; 0: one pass over the training samples
  double height_prior_init = 0.02;    ///< p_h of L_h (learnable)
  double height_prior_lr_scale = 0.1;
  double pose_lr_scale = 1.0;         ///< lr of Ego- and Obj-PoseNet = lr x this (1: the paper's one lr)
  std::string pose_order = "temporal";  ///< the frame pairs the PoseNets see: "temporal", the earlier
                                        ///< frame first, the other order's motion by pose_inverse; or
                                        ///< "both" orders, each regressed (the paper does not say which;
                                        ///< with "both" the ego-motion is not learnt in a short run)
  std::string disparity = "sigmoid";  ///< DepthNet output: "sigmoid" (10 s + 0.01) or "softplus"
  std::uint64_t seed = 0;
  int threads = 0;                    ///< 0: all cores
  std::int64_t vis_every = 100;       ///< PNG every this many steps (0: only at the end)
  std::int64_t checkpoint_every = 100;
  std::int64_t eval_every = 0;        ///< evaluate on the held-out frames every N steps into eval_log.csv (0: never)
  bool evaluate_at_end = true;
  bool resume = false;                ///< continue from out/checkpoint.pt
  bool progress = true;               ///< progress bar on stderr
  bool write_pictures = true;
  double time_limit_s = 0;            ///< stop (with a checkpoint) after this many seconds; 0: none
  bool oracle_depth = false;          ///< diagnostics: the ground-truth depth replaces DepthNet's
                                      ///< (only the pose networks learn): checks the geometry
  double oracle_depth_scale = 0.01;   ///< the oracle depth is the ground truth (m) x this: 0.01 puts a
                                      ///< 1 m/frame motion at translation 0.01, an output of 1 before
                                      ///< the pose networks' 0.01 scaling (DepthNet's range is 0.1-100)
  bool supervised_depth = false;      ///< diagnostics: DepthNet learns the ground-truth depth (scale-
                                      ///< invariant log loss), no self-supervision: checks network and data
  bool overfit_batch = false;         ///< debugging: every step uses the first batch (the loss must fall)
  std::int64_t inject_nan_at_step = -1;  ///< testing: the loss of this step becomes NaN
  std::string dump_parameters;        ///< testing: write every parameter, flattened in the model's order,
                                      ///< as one float32 .npy here at the end (rank 0)
};

/// Every loss term of one step (the weighted total and each unweighted term).
struct StepLog {
  std::int64_t step = 0, epoch = 0;
  double lr = 0;
  double loss = 0, reconstruction = 0, geometric = 0, smoothness = 0, translation = 0, height = 0;
  double height_prior = 0;
  double ego_translation = 0;  ///< mean |t| of the predicted ego-motions (depth units)
  double ego_forward = 0;      ///< mean forward ego translation per frame in temporal order (-t_z of
                               ///< P_{t-1->t}, P_{t->t+1}; t_z of P_{t->t-1}, P_{t+1->t}): > 0 when the
                               ///< PoseNet tells the direction of travel
  double obj_translation = 0;  ///< mean |t| of the predicted object motions of valid instances
  double mean_depth = 0;       ///< mean predicted depth of the target frames
  double valid_fraction = 0;   ///< mean of the valid mask M^ (eq. 14) over the four directions
  std::int64_t instances = 0;  ///< instances in the re-arranged Obj-PoseNet batch
  // The predicted translations against the ground truth, where the data has it (the synthetic data;
  // Batch::ego_motion, object_motion in data.hpp), over the four directions; NaN without it:
  double ego_motion_cos = std::nan("");       ///< mean cosine of predicted and true ego translation
  double ego_motion_scale = std::nan("");     ///< sum of predicted / sum of true |t| (depth units per metre;
                                              ///< the oracle scale with --oracle-depth)
  double obj_motion_cos = std::nan("");       ///< mean cosine for the moving objects (true |t| > 5 cm)
                                              ///< among the valid instances, of their own motion in the
                                              ///< target frame (P^k_{t->fw}; inverse variants:
                                              ///< P^0_{s->t} o P^k_{t->s})
  double obj_motion_ratio = std::nan("");     ///< their sum of predicted / sum of true |t|, divided by
                                              ///< ego_motion_scale: 1 when the object motions are as large,
                                              ///< relative to the ego-motion, as they truly are
  double parked_motion_ratio = std::nan("");  ///< mean predicted |t| of parked objects / that of the ego-motion (0 ideally)
  /// obj_motion_cos and obj_motion_ratio of the moving objects by group (MotionGroup, metrics.hpp):
  /// [0] driving with the camera, [1] cars moving on their own, [2] pedestrians moving on their own
  std::array<double, 3> group_motion_cos{std::nan(""), std::nan(""), std::nan("")};
  std::array<double, 3> group_motion_ratio{std::nan(""), std::nan(""), std::nan("")};
  double seconds = 0;          ///< wall time of the step
};

struct TrainResult {
  std::vector<StepLog> log;       ///< the steps run by this call
  std::string checkpoint;         ///< the last checkpoint written
  bool stopped_on_nan = false;
  bool evaluated = false;
  EvalResult eval;
  EvalResult eval_constant;       ///< the same frames scored for a constant depth (a floor to beat)
  std::vector<std::pair<std::int64_t, EvalResult>> eval_history;  ///< (steps done, result) of --eval-every by this call
  double seconds = 0;
};

/// Fills the unset fields of `c` (rank, world_size, local_rank, master_port < 0; master_addr empty)
/// from torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT), else the
/// defaults of DistConfig (local_rank: the rank). std::invalid_argument names a malformed variable.
void resolve_distributed_config(DistConfig& c);

/// Trains; see TrainConfig. Throws std::invalid_argument on bad configuration or data, and
/// std::runtime_error when resuming from a missing or incompatible checkpoint.
TrainResult train_model(const TrainConfig& config);

struct EvalConfig {
  DataConfig data;
  std::string checkpoint;  ///< a checkpoint.pt written by train
  std::string json;        ///< where to write the result as JSON; empty: nowhere
  int threads = 0;
};

/// Evaluates a checkpoint's DepthNet on the held-out frames (paper Table 3/2 metrics).
EvalResult evaluate(const EvalConfig& config);

struct InferConfig {
  std::string checkpoint;
  std::vector<std::string> images;  ///< PNG or JPEG files
  std::string out_dir = ".";        ///< writes NAME_depth.png (colour map) and NAME_depth.npy
  int threads = 0;
};

/// Predicts depth for each image (resized to the network size, the depth resized back).
/// Returns the paths written.
std::vector<std::string> infer(const InferConfig& config);

struct AblationConfig {
  TrainConfig base;                 ///< budget, data and options shared by every configuration
  std::vector<Variant> variants = all_variants();
};

struct AblationRow {
  Variant variant;
  EvalResult eval;
  EvalResult eval_constant;  ///< the same frames scored for a constant depth
  double final_loss = 0;
  double seconds = 0;
};

/// Trains each configuration with the same budget into base.out/NAME and evaluates it; writes
/// base.out/ablation.json and prints the table. Returns the rows.
std::vector<AblationRow> ablation(const AblationConfig& config);
std::string format_ablation_table(const std::vector<AblationRow>& rows);

}  // namespace insta_dm::train
