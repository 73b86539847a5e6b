// insta_dm_prepare: real datasets into the training layout (docs/dataset_layout.md).
//
//   insta_dm_prepare kitti --raw RAW --output OUT [--split FILE] [--test-scenes FILE] [--depth] ...
//   insta_dm_prepare kitti-depth --raw RAW --files eigen_test_files.txt --output GT
//   insta_dm_prepare cityscapes --root CITYSCAPES --output OUT [--crop-bottom 256] ...
//   insta_dm_prepare synthetic-kitti-raw --output RAW [--width 416 --height 128 --scenes 2 ...]
//
// Exit status: 0 done, 1 a file could not be read or written (the message names it), 2 bad
// command-line arguments.
#include <chrono>
#include <cstdio>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include <unistd.h>  // isatty

#include <CLI/CLI.hpp>

#include "prepare.hpp"

namespace {

using namespace insta_dm;

class ProgressBar {
 public:
  explicit ProgressBar(bool enabled) : enabled_(enabled), tty_(isatty(2) != 0), start_(std::chrono::steady_clock::now()) {}
  void operator()(long long done, long long total, const std::string& label) {
    if (!enabled_) return;
    const double secs = seconds();
    const double frac = total > 0 ? static_cast<double>(done) / static_cast<double>(total) : 1.0;
    if (tty_) {
      const int width = 30, fill = static_cast<int>(frac * width + 0.5);
      std::fprintf(stderr, "\r[%s%s] %5.1f%%  %lld/%lld  %s  %.0fs  ", std::string(fill, '#').c_str(), std::string(width - fill, ' ').c_str(),
                   100.0 * frac, done, total, label.c_str(), secs);
      if (done == total) std::fputc('\n', stderr);
    } else if (done == total || done * 10 / std::max(total, 1LL) != decile_) {
      decile_ = done * 10 / std::max(total, 1LL);
      std::fprintf(stderr, "%5.1f%%  %lld/%lld  %s  %.0fs\n", 100.0 * frac, done, total, label.c_str(), secs);
    }
    std::fflush(stderr);
  }
  double seconds() const { return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count(); }

 private:
  bool enabled_, tty_;
  long long decile_ = -1;
  std::chrono::steady_clock::time_point start_;
};

void print_summary(const char* what, const prepare::Summary& s, const std::string& output, double secs, bool quiet) {
  if (quiet) return;
  for (const std::string& n : s.notes) std::fprintf(stderr, "note: %s\n", n.c_str());
  if (std::string(what) == "synthetic-kitti-raw")
    std::fprintf(stderr, "%s: %lld drives, %lld frames", what, s.scenes, s.frames);
  else
    std::fprintf(stderr, "%s: %lld scenes (%zu train, %zu val), %lld frames", what, s.scenes, s.train.size(), s.val.size(), s.frames);
  if (s.dropped_static) std::fprintf(stderr, ", %lld static frames dropped", s.dropped_static);
  if (s.skipped_short) std::fprintf(stderr, ", %lld scenes too short skipped", s.skipped_short);
  if (s.depth_maps) std::fprintf(stderr, ", %lld depth maps", s.depth_maps);
  std::fprintf(stderr, "; %.1f MB written to '%s' in %.1f s\n", static_cast<double>(s.bytes) / 1e6, output.c_str(), secs);
}

const std::map<std::string, io::ImageFormat> kFormats{{"png", io::ImageFormat::png}, {"jpg", io::ImageFormat::jpg}};
const std::map<std::string, ResizeFilter> kFilters{{"area", ResizeFilter::area}, {"bilinear", ResizeFilter::bilinear}};
const std::map<std::string, io::KittiDepthPixels> kPixels{{"nearest", io::KittiDepthPixels::nearest},
                                                         {"reference", io::KittiDepthPixels::reference}};

void add_image_options(CLI::App* c, prepare::ImageOptions& o) {
  c->add_option("--width", o.width, "output width in pixels")->capture_default_str()->check(CLI::Range(1, 65535));
  c->add_option("--height", o.height, "output height in pixels")->capture_default_str()->check(CLI::Range(1, 65535));
  c->add_option("--filter", o.filter, "resampling filter: area (box antialiasing) or bilinear")
      ->transform(CLI::CheckedTransformer(kFilters, CLI::ignore_case))
      ->default_str("area");
  c->add_option("--format", o.format, "image format: png (lossless) or jpg (what the released loader globs)")
      ->transform(CLI::CheckedTransformer(kFormats, CLI::ignore_case))
      ->default_str("png");
  c->add_option("--jpeg-quality", o.jpeg_quality, "JPEG quality")->capture_default_str()->check(CLI::Range(1, 100));
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"insta_dm_prepare: KITTI raw and Cityscapes into the training layout (docs/dataset_layout.md)"};
  app.require_subcommand(1);
  app.fallthrough();  // -q after the subcommand too
  bool quiet = false;
  app.add_flag("-q,--quiet", quiet, "no progress bar and no summary");

  prepare::KittiOptions kitti;
  CLI::App* k = app.add_subcommand("kitti", "KITTI raw -> one scene per drive and camera (DRIVE_sync_0c)");
  k->add_option("--raw", kitti.raw, "the raw root (holding DATE/ folders)")->required();
  k->add_option("-o,--output", kitti.output, "output folder")->required();
  add_image_options(k, kitti.image);
  k->add_option("--cameras", kitti.cameras, "cameras to prepare (2: left, 3: right colour)")
      ->capture_default_str()
      ->check(CLI::IsMember({2, 3}))
      ->delimiter(',');
  k->add_option("--split", kitti.split_file, "split file: 'DRIVE [train|val]' per line (default: every drive -> train)")
      ->check(CLI::ExistingFile);
  k->add_option("--test-scenes", kitti.test_scenes_file,
                "drives never prepared (the Eigen test scenes): any list naming YYYY_MM_DD_drive_NNNN")
      ->check(CLI::ExistingFile);
  k->add_option("--min-speed", kitti.min_speed, "drop frames whose OXTS speed hypot(vf, vl) is below this (m/s); 0 keeps all")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  k->add_option("--min-frames", kitti.min_frames, "skip scenes with fewer frames")->capture_default_str()->check(CLI::Range(1, 1000000));
  k->add_flag("--depth", kitti.depth, "also write depth/SCENE/%07d.npy: velodyne depth in metres at full resolution (0 = no point)");
  k->add_option("--depth-pixels", kitti.depth_pixels, "nearest (our pixel grid) or reference (monodepth2's round(u) - 1)")
      ->transform(CLI::CheckedTransformer(kPixels))
      ->default_str("nearest");
  k->add_flag("--force", kitti.force, "write into a non-empty output folder, overwriting");

  prepare::KittiDepthOptions depth;
  CLI::App* kd = app.add_subcommand("kitti-depth", "ground-truth depth .npy of listed KITTI frames (e.g. the Eigen test files)");
  kd->add_option("--raw", depth.raw, "the raw root")->required();
  kd->add_option("--files", depth.files, "'DATE/DRIVE_sync FRAME l|r' (monodepth2) or image paths (SfMLearner), one a line")
      ->required()
      ->check(CLI::ExistingFile);
  kd->add_option("-o,--output", depth.output, "output folder: %06d.npy in list order, files.txt")->required();
  kd->add_option("--depth-pixels", depth.depth_pixels, "nearest or reference")->transform(CLI::CheckedTransformer(kPixels))->default_str("nearest");
  kd->add_flag("--force", depth.force, "write into a non-empty output folder, overwriting");

  prepare::CityscapesOptions city;
  CLI::App* c = app.add_subcommand("cityscapes", "Cityscapes leftImg8bit_sequence -> one scene per run of consecutive frames");
  c->add_option("--root", city.root, "the Cityscapes root (holding leftImg8bit_sequence/ and camera/)")->required();
  c->add_option("-o,--output", city.output, "output folder")->required();
  add_image_options(c, city.image);
  c->add_option("--crop-bottom", city.crop_bottom, "rows removed at the bottom (the ego vehicle) before resizing")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  c->add_option("--train-splits", city.train_splits, "Cityscapes splits listed in train.txt")->capture_default_str()->delimiter(',');
  c->add_option("--val-splits", city.val_splits, "Cityscapes splits listed in val.txt")->capture_default_str()->delimiter(',');
  c->add_option("--min-frames", city.min_frames, "skip sequences with fewer frames")->capture_default_str()->check(CLI::Range(1, 1000000));
  c->add_flag("--force", city.force, "write into a non-empty output folder, overwriting");

  prepare::SyntheticRawOptions syn;
  syn.scene.width = 416;
  syn.scene.height = 128;
  syn.scene.num_frames = 20;
  syn.scene.num_objects = 6;
  CLI::App* s = app.add_subcommand("synthetic-kitti-raw", "the synthetic scenes (as insta_dm_synth draws them) as a KITTI raw tree");
  s->add_option("-o,--output", syn.output, "the raw root to write")->required();
  s->add_option("--width", syn.scene.width, "image width")->capture_default_str()->check(CLI::Range(1, 65535));
  s->add_option("--height", syn.scene.height, "image height")->capture_default_str()->check(CLI::Range(1, 65535));
  s->add_option("--scenes", syn.num_scenes, "drives (scene i -> drive i + 1)")->capture_default_str()->check(CLI::Range(1, 9999));
  s->add_option("--frames", syn.scene.num_frames, "frames per drive")->capture_default_str()->check(CLI::Range(1, 1000000));
  s->add_option("--objects", syn.scene.num_objects, "dynamic objects per scene")->capture_default_str()->check(CLI::Range(0, 254));
  s->add_option("--seed", syn.scene.seed, "dataset seed (scene i: scene_seed(seed, i), as insta_dm_synth)")->capture_default_str();
  s->add_option("--date", syn.exporter.date, "the date folder YYYY_MM_DD")->capture_default_str();
  s->add_option("--velodyne-stride", syn.exporter.velodyne_stride, "a velodyne point every n-th pixel")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000));
  s->add_flag("--force", syn.force, "write into a non-empty output folder, overwriting");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;  // --help: 0; bad arguments: CLI11's message, status 2
  }

  ProgressBar bar(!quiet);
  auto progress = [&](long long done, long long total, const std::string& label) { bar(done, total, label); };
  try {
    if (k->parsed()) {
      print_summary("kitti", prepare::prepare_kitti(kitti, progress), kitti.output, bar.seconds(), quiet);
    } else if (kd->parsed()) {
      print_summary("kitti-depth", prepare::prepare_kitti_depth(depth, progress), depth.output, bar.seconds(), quiet);
    } else if (c->parsed()) {
      print_summary("cityscapes", prepare::prepare_cityscapes(city, progress), city.output, bar.seconds(), quiet);
    } else if (s->parsed()) {
      print_summary("synthetic-kitti-raw", prepare::prepare_synthetic_raw(syn, progress), syn.output, bar.seconds(), quiet);
    }
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "\ninsta_dm_prepare: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "\ninsta_dm_prepare: %s\n", e.what());
    return 1;
  }
  return 0;
}
