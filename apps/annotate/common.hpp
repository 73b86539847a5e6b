// apps/annotate/common.hpp: what insta_dm_annotate, insta_dm_eval_mots and
// insta_dm_annotate_benchmark share: reading a sequence's per-frame masks in any of the supported
// formats (io/mots.hpp), a progress bar, and the colour preview of tracked masks.
#pragma once

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include <unistd.h>

#include <insta_dm/io/kitti_vis.hpp>
#include <insta_dm/io/mots.hpp>
#include <insta_dm/tracking/mots_metrics.hpp>

namespace insta_dm::annotate {

namespace fs = std::filesystem;

/// Progress on stderr: a bar redrawn in place on a terminal, a line per tenth otherwise.
class Progress {
 public:
  Progress(std::string what, Index total, bool quiet) : what_(std::move(what)), total_(total), quiet_(quiet), tty_(isatty(2) != 0) {}
  void update(Index done) {
    if (quiet_ || total_ <= 0) return;
    if (tty_) {
      const int width = 30, fill = static_cast<int>(width * done / total_);
      std::fprintf(stderr, "\r%s [%s%s] %lld/%lld", what_.c_str(), std::string(static_cast<std::size_t>(fill), '=').c_str(),
                   std::string(static_cast<std::size_t>(width - fill), ' ').c_str(), static_cast<long long>(done),
                   static_cast<long long>(total_));
      if (done == total_) std::fprintf(stderr, "\n");
    } else if (done == total_ || (done * 10 / total_) != ((done - 1) * 10 / total_)) {
      std::fprintf(stderr, "%s %lld/%lld\n", what_.c_str(), static_cast<long long>(done), static_cast<long long>(total_));
    }
  }

 private:
  std::string what_;
  Index total_;
  bool quiet_, tty_;
};

/// Files of `dir` with one of the extensions (lower case, with the dot), sorted.
inline std::vector<std::string> sorted_files(const std::string& dir, std::initializer_list<const char*> exts) {
  if (!fs::is_directory(dir)) throw std::invalid_argument("'" + dir + "' is not a folder");
  return io::detail::list_files(dir, exts);
}

/// One sequence's masks: per frame a stack with ids (0 where unknown) and classes.
struct MaskSequence {
  std::vector<tracking::InstanceFrame> frames;
  Index height = 0, width = 0;
};

/// Reads masks from `path`: a MOTS .txt file, or a folder of .npy stacks ((N+1, H, W) with
/// `npy_channel0`, else (N, H, W); every mask gets `default_class`). `num_frames` (if > 0) pads a
/// MOTS file's missing last frames with empty ones.
inline MaskSequence read_mask_sequence(const std::string& path, bool npy_channel0, int default_class, Index num_frames = 0,
                                       Index height = 0, Index width = 0) {
  MaskSequence s;
  if (fs::is_regular_file(path)) {
    const auto objects = io::read_mots_text(path);
    if (objects.empty() && (height <= 0 || width <= 0))
      throw std::invalid_argument("MOTS file '" + path + "' holds no objects (and no image size is known)");
    s.height = objects.empty() ? height : objects.front().mask.height;
    s.width = objects.empty() ? width : objects.front().mask.width;
    for (io::FrameMasks& f : io::group_mots_frames(objects, s.height, s.width, num_frames, "MOTS file '" + path + "'"))
      s.frames.push_back({std::move(f.masks), std::move(f.ids), std::move(f.class_ids)});
    return s;
  }
  const auto files = sorted_files(path, {".npy"});
  if (files.empty()) throw std::invalid_argument("'" + path + "' holds no .npy mask stacks (and is not a MOTS .txt file)");
  for (const std::string& f : files) {
    tracking::InstanceFrame fr;
    fr.masks = io::read_mask_stack(f, npy_channel0 ? io::MaskStackLayout::with_channel0 : io::MaskStackLayout::instances);
    if (s.frames.empty()) {
      s.height = fr.masks.shape()[1];
      s.width = fr.masks.shape()[2];
    } else if (fr.masks.shape()[1] != s.height || fr.masks.shape()[2] != s.width) {
      throw io::FormatError("npy file '" + f + "': masks of " + std::to_string(fr.masks.shape()[2]) + " x " +
                            std::to_string(fr.masks.shape()[1]) + ", the first frame's are " + std::to_string(s.width) +
                            " x " + std::to_string(s.height));
    }
    fr.track_ids.assign(static_cast<std::size_t>(fr.masks.shape()[0]), 0);
    fr.class_ids.assign(static_cast<std::size_t>(fr.masks.shape()[0]), default_class);
    s.frames.push_back(std::move(fr));
  }
  return s;
}

/// The MOTS objects of a tracked sequence (ids: class_id * 1000 + track id; empty masks and id 0
/// left out).
inline std::vector<io::MotsObject> to_mots_objects(const std::vector<tracking::InstanceFrame>& frames) {
  std::vector<io::MotsObject> out;
  for (std::size_t t = 0; t < frames.size(); ++t) {
    const auto& f = frames[t];
    const Index H = f.masks.shape()[1], W = f.masks.shape()[2];
    for (Index k = 0; k < f.masks.shape()[0]; ++k) {
      const int id = f.track_ids[static_cast<std::size_t>(k)];
      if (id <= 0) continue;
      Tensor<float, 2> m({H, W});
      std::copy(f.masks.data() + k * H * W, f.masks.data() + (k + 1) * H * W, m.data());
      if (std::none_of(m.data(), m.data() + H * W, [](float v) { return v > 0.5f; })) continue;  // not visible
      const int cls = f.class_ids[static_cast<std::size_t>(k)];
      out.push_back({static_cast<Index>(t), cls * 1000 + id, cls, io::rle_encode(m)});
    }
  }
  return out;
}

/// A distinct colour per track id (golden-ratio hues), in [0, 1].
inline std::array<float, 3> track_colour(int id) {
  const double h = std::fmod(0.618033988749895 * double(id), 1.0) * 6.0, s = 0.75, v = 0.95;
  const int i = static_cast<int>(h) % 6;
  const double f = h - std::floor(h), p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
  const double rgb[6][3] = {{v, t, p}, {q, v, p}, {p, v, t}, {p, q, v}, {t, p, v}, {v, p, q}};
  return {float(rgb[i][0]), float(rgb[i][1]), float(rgb[i][2])};
}

/// A preview image (3, rows * H, W): up to `rows` evenly spaced frames stacked vertically, each
/// frame's tracked masks in their track's colour over the (darkened) image, or black.
inline Tensor<float, 3> preview(const std::vector<tracking::InstanceFrame>& frames, const std::vector<std::string>& images,
                                Index rows) {
  const Index F = static_cast<Index>(frames.size());
  if (F == 0) return Tensor<float, 3>({3, 1, 1});
  const Index H = frames[0].masks.shape()[1], W = frames[0].masks.shape()[2], R = std::min(rows, F);
  Tensor<float, 3> out({3, R * H, W});
  for (Index r = 0; r < R; ++r) {
    const Index t = R > 1 ? r * (F - 1) / (R - 1) : 0;
    if (static_cast<std::size_t>(t) < images.size()) {
      const Tensor<float, 3> img = io::read_image(images[static_cast<std::size_t>(t)]);
      if (img.shape()[1] == H && img.shape()[2] == W)
        for (Index c = 0; c < 3; ++c)
          for (Index i = 0; i < H * W; ++i) out.data()[(c * R * H + r * H) * W + i] = 0.5f * img.data()[(img.shape()[0] == 3 ? c : 0) * H * W + i];
    }
    const auto& f = frames[static_cast<std::size_t>(t)];
    for (Index k = 0; k < f.masks.shape()[0]; ++k) {
      const int id = f.track_ids[static_cast<std::size_t>(k)];
      if (id <= 0) continue;
      const auto col = track_colour(id);
      for (Index i = 0; i < H * W; ++i)
        if (f.masks.data()[k * H * W + i] > 0.5f)
          for (Index c = 0; c < 3; ++c) {
            float& o = out.data()[(c * R * H + r * H) * W + i];
            o = 0.35f * o + 0.65f * col[static_cast<std::size_t>(c)];
          }
    }
  }
  return out;
}

}  // namespace insta_dm::annotate
