// insta_dm_train: trains, evaluates and runs the complete method of "Instance-wise Depth and
// Motion Learning from Monocular Videos" on the built-in synthetic data or a KITTI-VIS folder.
//
//   insta_dm_train train                      # synthetic data, 208x64, a few minutes on 2 cores
//   insta_dm_train train --data KITTI_VIS --size 832x256 --steps 200000
//   insta_dm_train eval --checkpoint out/train/checkpoint.pt
//   insta_dm_train infer --checkpoint out/train/checkpoint.pt image.png
//   insta_dm_train ablation --steps 300       # the six configurations of the paper's Table 3
//
// Exit status: 0 success, 2 bad command line or data, 3 the loss became NaN (the last good
// checkpoint is kept), 1 anything else.
#include <cstdio>
#include <exception>
#include <iostream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <insta_dm/parallel.hpp>

#include "api.hpp"
#include "data.hpp"

namespace {

using namespace insta_dm;
using namespace insta_dm::train;

/// lambda_h of `--preset recommended`: ten times the paper's 0.001 (the released code's lambda_h /
/// lambda_r = 0.02 / 2). With the paper's weights the objects that drive with the camera end at
/// the far end and one seed in four stays worse than a constant depth; with this one every seed
/// beats it (docs/experiments.md, "the recommended configuration").
constexpr double kRecommendedHeightWeight = 0.01;

struct Cli {
  TrainConfig train;
  std::string size;
  std::string preset = "recommended";
  std::string variant = "full";
  std::string smoothness, photometric, reconstruction_support, background_validity, geometric_support;
  std::vector<double> weights;
  int upsample = 0;
  double ssim_gamma = -1;
  bool no_augment = false, no_eval = false, quiet = false, no_pictures = false;
  // eval / infer
  std::string checkpoint, json;
  std::vector<std::string> images;
  std::string infer_out = ".";
  std::vector<std::string> variants;
};

void add_data_options(CLI::App* app, Cli& c, bool with_size) {
  DataConfig& d = c.train.data;
  app->add_option("--data", d.data, "KITTI-VIS-layout folder (default: the built-in synthetic dataset)");
  app->add_option("--cache", d.cache, "cache folder of the synthetic dataset (default: ~/.cache/insta_dm)");
  if (with_size) {
    app->add_option("--size", c.size, "network input size WxH (e.g. 208x64, 416x128, 832x256)")->default_str("208x64");
    app->add_option("--mni", d.max_instances, "max instances per frame (largest first)")->capture_default_str();
  }
  app->add_option("--association", d.association, "instance association: auto, flow, ids")
      ->check(CLI::IsMember({"auto", "flow", "ids"}))
      ->capture_default_str();
  app->add_option("--iou", d.iou_threshold, "IoU threshold tau of the association")->capture_default_str();
  app->add_option("--synthetic-scenes", d.synthetic_scenes, "synthetic: number of scenes (a fifth held out)")
      ->capture_default_str();
  app->add_option("--synthetic-frames", d.synthetic_frames, "synthetic: frames per scene")->capture_default_str();
  app->add_option("--synthetic-objects", d.synthetic_objects, "synthetic: dynamic objects per scene")
      ->capture_default_str();
  app->add_option("--synthetic-seed", d.synthetic_seed, "synthetic: dataset seed")->capture_default_str();
  app->add_option("--synthetic-aa", d.synthetic_supersampling, "synthetic: s x s rays per pixel (anti-aliasing)")
      ->capture_default_str();
  app->add_option("--eval-frames", d.eval_frames, "held-out frames to evaluate (0: all)")->capture_default_str();
}

void add_train_options(CLI::App* app, Cli& c) {
  TrainConfig& t = c.train;
  add_data_options(app, c, true);
  app->add_option("--out", t.out, "run folder (log.csv, checkpoint.pt, pictures/, eval.json)")->capture_default_str();
  app->add_option("--variant", c.variant, "full, forward, inverse+gc, inverse, baseline+gc, baseline (Table 3)")
      ->capture_default_str();
  app->add_option("--preset", c.preset,
                  "recommended (the paper's choices with lambda_h = 0.01, what learns the objects here), paper, or "
                  "reference (the released code's choices)")
      ->check(CLI::IsMember({"recommended", "paper", "reference"}))
      ->capture_default_str();
  app->add_option("--steps", t.steps, "total optimiser steps")->capture_default_str();
  app->add_option("--batch-size", t.batch_size, "samples (three-frame snippets) per step")->capture_default_str();
  app->add_option("--lr", t.lr, "Adam learning rate")->capture_default_str();
  app->add_option("--pose-order", t.pose_order,
                  "frame pairs the PoseNets see: temporal (earlier frame first, the reverse motion inverted) "
                  "or both (each order regressed); the paper does not say which")
      ->check(CLI::IsMember({"both", "temporal"}))
      ->capture_default_str();
  app->add_option("--pose-lr-scale", t.pose_lr_scale, "learning rate of the two PoseNets = lr x this")
      ->capture_default_str();
  app->add_option("--lr-decay-epochs", t.lr_decay_epochs, "halve the lr every N epochs (0: never)")->capture_default_str();
  app->add_option("--epoch-size", t.epoch_size, "steps per epoch (0: one pass over the samples)")->capture_default_str();
  app->add_option("--weights", c.weights, "loss weights r,g,s,t,h (default: the preset's; paper 1,0.5,0.05,0.1,0.001, recommended 1,0.5,0.05,0.1,0.01)")
      ->delimiter(',')
      ->expected(5);
  app->add_option("--upsample", c.upsample, "alpha of the forward warp (default: the preset's)");
  app->add_option("--ssim-gamma", c.ssim_gamma, "gamma of L_r's paper form: (1 - gamma) L1 + gamma (1 - SSIM) [0.8]");
  app->add_option("--smoothness", c.smoothness, "L_s form: paper or reference")->check(CLI::IsMember({"paper", "reference"}));
  app->add_option("--photometric", c.photometric, "L_r form: paper or reference")->check(CLI::IsMember({"paper", "reference"}));
  app->add_option("--reconstruction-support", c.reconstruction_support,
                  "pixels L_r counts: window (whole SSIM window valid; paper preset) or pixel (reference)")
      ->check(CLI::IsMember({"window", "pixel"}));
  app->add_option("--geometric-support", c.geometric_support,
                  "pixels L_g counts: all (eq. 20; both presets) or background (M^ M^0, not in the paper)")
      ->check(CLI::IsMember({"all", "background"}));
  app->add_option("--background-validity", c.background_validity,
                  "M^'s background term: in_view (view-exiting pixels invalid; default) or mask (eq. 14 as printed)")
      ->check(CLI::IsMember({"in_view", "mask"}));
  app->add_option("--disparity", t.disparity, "DepthNet output: sigmoid or softplus")
      ->check(CLI::IsMember({"sigmoid", "softplus"}))
      ->capture_default_str();
  app->add_option("--height-prior", t.height_prior_init, "initial p_h of L_h")->capture_default_str();
  app->add_option("--seed", t.seed, "seed of the weights, the sample order and the augmentation")->capture_default_str();
  app->add_option("--threads", t.threads, "threads (0: all cores)")->capture_default_str();
  app->add_option("--vis-every", t.vis_every, "write a picture every N steps (0: only the last)")->capture_default_str();
  app->add_option("--eval-every", t.eval_every, "evaluate on the held-out frames every N steps into OUT/eval_log.csv (0: never)")
      ->capture_default_str();
  app->add_option("--checkpoint-every", t.checkpoint_every, "write the checkpoint every N steps")->capture_default_str();
  app->add_option("--time-limit", t.time_limit_s, "stop after this many seconds (0: none)")->capture_default_str();
  app->add_flag("--resume", t.resume, "continue from OUT/checkpoint.pt (same next loss as without the break)");
  app->add_flag("--no-augment", c.no_augment, "no random scale, crop and flip");
  app->add_flag("--overfit-batch", t.overfit_batch, "debugging: train on the first batch only (the loss must fall)");
  app->add_flag("--oracle-depth", t.oracle_depth,
                "diagnostics: ground-truth depth instead of DepthNet's (only the pose networks learn)");
  app->add_option("--oracle-depth-scale", t.oracle_depth_scale,
                  "the oracle depth is the ground truth (m) x this (0.01: 1 m/frame is a translation of 0.01)")
      ->capture_default_str();
  app->add_flag("--supervised-depth", t.supervised_depth,
                "diagnostics: DepthNet learns the ground-truth depth (scale-invariant log loss; no pose networks)");
  app->add_flag("--no-eval", c.no_eval, "no evaluation at the end");
  app->add_flag("--no-pictures", c.no_pictures, "no PNG pictures");
  app->add_flag("-q,--quiet", c.quiet, "no progress bar and messages");
  app->add_option("--dump-parameters", t.dump_parameters, "testing: write the parameters at the end as one float32 .npy");
  // Data-parallel training (apps/train/README.md): unset options come from torchrun's environment.
  DistConfig& d = t.dist;
  app->add_option("--rank", d.rank, "this process's rank, 0 .. world size - 1 [$RANK, else 0]");
  app->add_option("--world-size", d.world_size, "processes training together [$WORLD_SIZE, else 1]");
  app->add_option("--local-rank", d.local_rank, "rank on this machine [$LOCAL_RANK, else the rank]");
  app->add_option("--master-addr", d.master_addr, "address of rank 0's store [$MASTER_ADDR, else 127.0.0.1]");
  app->add_option("--master-port", d.master_port, "port of rank 0's store [$MASTER_PORT, else 29500]");
  app->add_option("--dist-timeout", d.timeout_s, "seconds after which a dead or hung rank ends the others")
      ->capture_default_str();
  app->add_option("--bucket-mb", d.bucket_mb, "gradients are all-reduced in flat buckets of about this many MB")
      ->capture_default_str();
  app->add_option("--check-every", d.check_every, "compare the parameters' checksums of all ranks every N steps (0: never)")
      ->capture_default_str();
  app->add_option("--sampler", t.sampler,
                  "sample order: shuffle (one process), epoch (seeded per epoch, dealt to the ranks; the default with "
                  "several), auto")
      ->check(CLI::IsMember({"auto", "shuffle", "epoch"}))
      ->capture_default_str();
  app->add_option("--batch-norm", t.batch_norm,
                  "batch: each process's batch statistics (DDP's default); sync: the statistics of all processes' "
                  "batches (SyncBatchNorm); frozen: running statistics (eval mode)")
      ->check(CLI::IsMember({"batch", "sync", "frozen"}))
      ->capture_default_str();
}

void finish_train_config(Cli& c) {
  TrainConfig& t = c.train;
  if (!c.size.empty()) {
    long long w = 0, h = 0;
    char x = 0, extra = 0;
    std::istringstream is(c.size);
    if (!(is >> w >> x >> h) || (x != 'x' && x != 'X') || (is >> extra) || w < 16 || h < 16)
      throw std::invalid_argument("--size must be WxH with W, H >= 16 (e.g. 416x128), got '" + c.size + "'");
    t.data.width = w;
    t.data.height = h;
  }
  t.options = c.preset == "reference" ? Options::reference() : Options::paper();
  if (c.preset == "recommended") t.options.weights.height = kRecommendedHeightWeight;
  if (!c.smoothness.empty())
    t.options.smoothness = c.smoothness == "reference" ? SmoothnessForm::reference : SmoothnessForm::paper;
  if (!c.photometric.empty())
    t.options.photometric = c.photometric == "reference" ? PhotometricForm::reference : PhotometricForm::paper;
  if (!c.reconstruction_support.empty())
    t.options.reconstruction_support =
        c.reconstruction_support == "pixel" ? ReconstructionSupport::pixel : ReconstructionSupport::window;
  if (!c.geometric_support.empty())
    t.options.geometric_support =
        c.geometric_support == "background" ? GeometricSupport::background : GeometricSupport::all;
  if (!c.background_validity.empty())
    t.options.background_validity =
        c.background_validity == "mask" ? BackgroundValidity::mask : BackgroundValidity::in_view;
  if (c.upsample != 0) t.options.upsample = c.upsample;
  if (c.ssim_gamma >= 0) t.options.ssim_gamma = c.ssim_gamma;
  if (!c.weights.empty()) t.options.weights = LossWeights{c.weights[0], c.weights[1], c.weights[2], c.weights[3], c.weights[4]};
  t.variant = parse_variant(c.variant);
  t.data.augment = !c.no_augment;
  t.evaluate_at_end = !c.no_eval;
  t.write_pictures = !c.no_pictures;
  t.progress = !c.quiet;
  t.data.verbose = !c.quiet;
  resolve_distributed_config(t.dist);
}

}  // namespace

int main(int argc, char** argv) {
  Cli c;
  // Data-parallel options left unset fall back to torchrun's environment (resolve_distributed_config).
  c.train.dist.rank = c.train.dist.world_size = c.train.dist.local_rank = c.train.dist.master_port = -1;
  c.train.dist.master_addr.clear();
  CLI::App app{"insta_dm_train: the complete method of Insta-DM (instance-wise depth and motion learning) in LibTorch"};
  app.require_subcommand(1);
  CLI::App* train_cmd = app.add_subcommand("train", "train (default: the built-in synthetic dataset, a few minutes)");
  add_train_options(train_cmd, c);
  CLI::App* ablation_cmd = app.add_subcommand("ablation", "train and evaluate the six configurations of Table 3");
  add_train_options(ablation_cmd, c);
  ablation_cmd->add_option("--variants", c.variants, "a subset, e.g. baseline+gc,full")->delimiter(',');
  CLI::App* eval_cmd = app.add_subcommand("eval", "evaluate a checkpoint on the held-out frames");
  add_data_options(eval_cmd, c, false);
  eval_cmd->add_option("--checkpoint", c.checkpoint, "checkpoint.pt written by train")->required();
  eval_cmd->add_option("--json", c.json, "also write the result as JSON here");
  eval_cmd->add_option("--threads", c.train.threads, "threads (0: all cores)");
  CLI::App* infer_cmd = app.add_subcommand("infer", "predict depth: writes NAME_depth.png and NAME_depth.npy");
  infer_cmd->add_option("--checkpoint", c.checkpoint, "checkpoint.pt written by train")->required();
  infer_cmd->add_option("images", c.images, "PNG or JPEG images")->required();
  infer_cmd->add_option("--out", c.infer_out, "output folder")->capture_default_str();
  infer_cmd->add_option("--threads", c.train.threads, "threads (0: all cores)");
  CLI::App* gen_cmd = app.add_subcommand("generate", "only generate (or find) the synthetic dataset; prints its path");
  add_data_options(gen_cmd, c, true);
  gen_cmd->add_option("--threads", c.train.threads, "threads of the renderer (0: all cores)");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // --help and --version exit 0; any malformed command line is bad input: status 2, as below.
    return app.exit(e) == 0 ? 0 : 2;
  }
  try {
    if (train_cmd->parsed()) {
      finish_train_config(c);
      const TrainResult r = train_model(c.train);
      if (r.stopped_on_nan) return 3;
      if (c.train.dist.rank != 0) return 0;  // data-parallel: rank 0 writes and reports
      if (r.evaluated) std::cout << format_metrics_table(r.eval);
      std::cout << "checkpoint: " << r.checkpoint << "\nlog: " << c.train.out << "/log.csv\npictures: " << c.train.out
                << "/pictures/\n";
    } else if (ablation_cmd->parsed()) {
      finish_train_config(c);
      if (c.train.dist.world_size > 1)
        throw std::invalid_argument("ablation runs in one process (--world-size / WORLD_SIZE " +
                                    std::to_string(c.train.dist.world_size) + ")");
      AblationConfig a;
      a.base = c.train;
      if (!c.variants.empty()) {
        a.variants.clear();
        for (const auto& v : c.variants) a.variants.push_back(parse_variant(v));
      }
      const auto rows = ablation(a);
      std::cout << "\nAbsRel of the six configurations of Table 3 (same budget: " << c.train.steps << " steps):\n"
                << format_ablation_table(rows) << "written: " << c.train.out << "/ablation.json\n";
    } else if (eval_cmd->parsed()) {
      EvalConfig e;
      e.data = c.train.data;
      e.checkpoint = c.checkpoint;
      e.json = c.json;
      e.threads = c.train.threads;
      const EvalResult r = evaluate(e);
      std::cout << format_metrics_table(r);
      if (!c.json.empty()) std::cout << "written: " << c.json << "\n";
    } else if (infer_cmd->parsed()) {
      InferConfig ic;
      ic.checkpoint = c.checkpoint;
      ic.images = c.images;
      ic.out_dir = c.infer_out;
      ic.threads = c.train.threads;
      for (const auto& p : infer(ic)) std::cout << "written: " << p << "\n";
    } else if (gen_cmd->parsed()) {
      finish_train_config(c);
      if (!c.train.data.data.empty()) throw std::invalid_argument("generate: --data makes no sense here");
      if (c.train.threads > 0) insta_dm::set_num_threads(c.train.threads);
      std::cout << ensure_synthetic_dataset(c.train.data) << "\n";
    }
  } catch (const std::invalid_argument& e) {
    std::cerr << "insta_dm_train: error: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::string what = e.what();  // LibTorch errors carry a stack trace after the message
    const std::size_t cut = what.find("\nException raised from");
    if (cut != std::string::npos) what.resize(cut);
    std::cerr << "insta_dm_train: " << what << "\n";
    return 1;
  }
  return 0;
}
