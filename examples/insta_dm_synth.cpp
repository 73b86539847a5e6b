// insta_dm_synth: generates a synthetic dynamic-driving dataset with exact ground truth in the
// KITTI-VIS layout (docs/dataset_layout.md).
//
//   insta_dm_synth --output data/synth --width 416 --height 128 --scenes 20 --frames 30 --objects 6 --seed 0
//
// Every scene is drawn from scene_seed(seed, index), so the same seed gives the same files on every
// machine, and scene i does not depend on how many scenes are generated.
#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include <unistd.h>  // isatty

#include <insta_dm/parallel.hpp>
#include <insta_dm/synthetic/dataset.hpp>

namespace {

const char* const kUsage = R"(usage: insta_dm_synth --output DIR [options]

Generates synthetic driving scenes with exact ground truth (RGB, depth, instance masks, camera and
object poses, forward/backward flow, occlusion masks) in the KITTI-VIS layout.

options:
  -o, --output DIR        output folder (created; existing files are overwritten)   [required]
  -W, --width N           image width in pixels                                     [416]
  -H, --height N          image height in pixels                                    [128]
  -s, --scenes N          number of scenes                                          [4]
  -f, --frames N          frames per scene                                          [20]
  -n, --objects N         dynamic objects per scene (0..254)                        [6]
      --seed N            dataset seed (unsigned 64-bit)                            [0]
      --val-scenes N      scenes listed in val.txt (the last ones); -1: a fifth     [-1]
      --format png|jpg    image format (the released loader globs *.jpg)            [png]
      --jpeg-quality N    1..100                                                    [95]
      --supersampling N   N x N rays per pixel for the RGB (anti-aliasing)          [1]
      --channel0 zeros|count  what channel 0 of the segmentation .npy holds         [zeros]
      --no-ground-truth   only what KITTI-VIS has (images, cam.txt, masks, flows)
      --threads N         OpenMP threads (default: all)
  -q, --quiet             no progress bar
  -h, --help              this text
)";

[[noreturn]] void usage_error(const std::string& msg) {
  std::cerr << "insta_dm_synth: " << msg << "\n(run with --help for the options)\n";
  std::exit(2);
}

long long parse_int(const std::string& name, const std::string& value) {
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(value.c_str(), &end, 10);
  if (value.empty() || *end != '\0' || errno != 0) usage_error("option " + name + " needs an integer, got '" + value + "'");
  return v;
}

std::uint64_t parse_u64(const std::string& name, const std::string& value) {
  char* end = nullptr;
  errno = 0;
  const unsigned long long v = std::strtoull(value.c_str(), &end, 10);
  if (value.empty() || value[0] == '-' || *end != '\0' || errno != 0)
    usage_error("option " + name + " needs an unsigned integer, got '" + value + "'");
  return v;
}

class ProgressBar {
 public:
  ProgressBar(long long total, bool enabled) : total_(total), enabled_(enabled), tty_(isatty(2) != 0) {
    start_ = std::chrono::steady_clock::now();
  }
  void update(long long done, const std::string& label) {
    if (!enabled_) return;
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
    const double frac = total_ > 0 ? static_cast<double>(done) / static_cast<double>(total_) : 1.0;
    const double eta = done > 0 ? secs * (1.0 - frac) / frac : 0.0;
    if (tty_) {
      const int width = 30, fill = static_cast<int>(frac * width + 0.5);
      std::fprintf(stderr, "\r[%s%s] %5.1f%%  %s  %.0fs elapsed, ~%.0fs left   ", std::string(fill, '#').c_str(),
                   std::string(width - fill, ' ').c_str(), 100.0 * frac, label.c_str(), secs, eta);
      if (done == total_) std::fputc('\n', stderr);
    } else if (done == total_ || done * 10 / std::max<long long>(total_, 1) != last_decile_) {
      last_decile_ = done * 10 / std::max<long long>(total_, 1);
      std::fprintf(stderr, "%5.1f%%  %s  %.0fs elapsed\n", 100.0 * frac, label.c_str(), secs);
    }
    std::fflush(stderr);
  }

 private:
  long long total_;
  bool enabled_, tty_;
  long long last_decile_ = -1;
  std::chrono::steady_clock::time_point start_;
};

}  // namespace

int main(int argc, char** argv) {
  using namespace insta_dm;
  synthetic::DatasetConfig config;
  config.num_scenes = 4;
  config.scene.num_frames = 20;
  config.scene.num_objects = 6;
  std::string output;
  bool quiet = false;
  int threads = 0;

  const std::map<std::string, std::string> aliases = {{"-o", "--output"}, {"-W", "--width"},  {"-H", "--height"},
                                                      {"-s", "--scenes"}, {"-f", "--frames"}, {"-n", "--objects"},
                                                      {"-q", "--quiet"},  {"-h", "--help"}};
  std::vector<std::string> args(argv + 1, argv + argc);
  for (std::size_t i = 0; i < args.size(); ++i) {
    std::string opt = args[i], value;
    const std::size_t eq = opt.find('=');
    bool has_value = false;
    if (opt.rfind("--", 0) == 0 && eq != std::string::npos) {
      value = opt.substr(eq + 1);
      opt = opt.substr(0, eq);
      has_value = true;
    }
    if (aliases.count(opt)) opt = aliases.at(opt);
    auto next = [&]() -> std::string {
      if (has_value) return value;
      if (i + 1 >= args.size()) usage_error("option " + opt + " needs a value");
      return args[++i];
    };
    if (opt == "--help") {
      std::cout << kUsage;
      return 0;
    } else if (opt == "--output") {
      output = next();
    } else if (opt == "--width") {
      config.scene.width = parse_int(opt, next());
    } else if (opt == "--height") {
      config.scene.height = parse_int(opt, next());
    } else if (opt == "--scenes") {
      config.num_scenes = parse_int(opt, next());
    } else if (opt == "--frames") {
      config.scene.num_frames = parse_int(opt, next());
    } else if (opt == "--objects") {
      config.scene.num_objects = parse_int(opt, next());
    } else if (opt == "--seed") {
      config.seed = parse_u64(opt, next());
    } else if (opt == "--val-scenes") {
      config.num_val_scenes = parse_int(opt, next());
    } else if (opt == "--format") {
      const std::string f = next();
      if (f == "png")
        config.write.image_format = io::ImageFormat::png;
      else if (f == "jpg" || f == "jpeg")
        config.write.image_format = io::ImageFormat::jpg;
      else
        usage_error("--format must be png or jpg, got '" + f + "'");
    } else if (opt == "--jpeg-quality") {
      config.write.jpeg_quality = static_cast<int>(parse_int(opt, next()));
    } else if (opt == "--supersampling") {
      config.write.render.supersampling = static_cast<int>(parse_int(opt, next()));
    } else if (opt == "--channel0") {
      const std::string c = next();
      if (c == "zeros")
        config.write.channel0 = io::SegmentationChannel0::zeros;
      else if (c == "count")
        config.write.channel0 = io::SegmentationChannel0::instance_count;
      else
        usage_error("--channel0 must be zeros or count, got '" + c + "'");
    } else if (opt == "--no-ground-truth") {
      config.write.ground_truth = false;
    } else if (opt == "--threads") {
      threads = static_cast<int>(parse_int(opt, next()));
      if (threads < 1) usage_error("--threads must be >= 1");
    } else if (opt == "--quiet") {
      quiet = true;
    } else {
      usage_error("unknown option '" + args[i] + "'");
    }
  }
  if (output.empty()) usage_error("--output DIR is required");
  if (config.scene.width < 1 || config.scene.height < 1) usage_error("--width and --height must be >= 1");
  if (config.num_scenes < 1) usage_error("--scenes must be >= 1");
  if (config.scene.num_frames < 1) usage_error("--frames must be >= 1");
  if (config.scene.num_objects < 0 || config.scene.num_objects > 254) usage_error("--objects must be in [0, 254]");
  if (config.num_val_scenes < -1 || config.num_val_scenes > config.num_scenes)
    usage_error("--val-scenes must be -1 or in [0, --scenes]");
  if (config.write.jpeg_quality < 1 || config.write.jpeg_quality > 100) usage_error("--jpeg-quality must be in [1, 100]");
  if (config.write.render.supersampling < 1 || config.write.render.supersampling > 16)
    usage_error("--supersampling must be in [1, 16]");
  if (threads > 0) set_num_threads(threads);

  try {
    const long long total = static_cast<long long>(config.num_scenes) * static_cast<long long>(std::max<Index>(config.scene.num_frames, 0));
    ProgressBar bar(total, !quiet);
    const auto t0 = std::chrono::steady_clock::now();
    const std::vector<std::string> names = synthetic::write_dataset(output, config, [&](Index scene, Index done, Index frames) {
      const long long d = static_cast<long long>(scene) * frames + done;
      bar.update(d, synthetic::synthetic_scene_name(scene) + " frame " + std::to_string(done) + "/" + std::to_string(frames));
    });
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (!quiet)
      std::fprintf(stderr, "wrote %zu scenes x %lld frames of %lldx%lld to '%s' in %.1f s (%.1f ms per frame, %d threads)\n",
                   names.size(), static_cast<long long>(config.scene.num_frames), static_cast<long long>(config.scene.width),
                   static_cast<long long>(config.scene.height), output.c_str(), secs, 1e3 * secs / static_cast<double>(std::max(total, 1LL)),
                   max_threads());
  } catch (const std::invalid_argument& e) {
    usage_error(e.what());
  } catch (const std::exception& e) {
    std::cerr << "insta_dm_synth: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
