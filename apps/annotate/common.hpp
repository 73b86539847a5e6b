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
#include <insta_dm/io/mots_png.hpp>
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

/// One sequence's per-frame masks, read frame by frame (a long sequence's decoded masks need not
/// fit in memory): a KITTI MOTS .txt file (kept as RLE), a folder of KITTI MOTS instance PNGs
/// (16-bit id maps, value class_id * 1000 + instance), or a folder of .npy stacks, sorted
/// ((N+1, H, W) with `npy_channel0`, else (N, H, W); every mask gets `default_class`).
class MaskSource {
 public:
  /// `num_frames`, `height`, `width` (if > 0): a MOTS file's frame count and size when it has
  /// fewer frames or no objects at all (a prediction).
  MaskSource(const std::string& path, bool npy_channel0, int default_class, Index num_frames = 0, Index height = 0,
             Index width = 0)
      : path_(path), channel0_(npy_channel0), default_class_(default_class) {
    if (fs::is_regular_file(path)) {
      const std::vector<io::MotsObject> objects = io::read_mots_text(path);
      if (objects.empty() && (height <= 0 || width <= 0))
        throw std::invalid_argument("MOTS file '" + path + "' holds no objects (and no image size is known)");
      height_ = objects.empty() ? height : objects.front().mask.height;
      width_ = objects.empty() ? width : objects.front().mask.width;
      Index F = num_frames;
      for (const io::MotsObject& o : objects) {
        if (o.mask.height != height_ || o.mask.width != width_)
          throw io::FormatError("MOTS file '" + path + "': object " + std::to_string(o.id) + " of frame " +
                                std::to_string(o.frame) + " is " + std::to_string(o.mask.width) + " x " +
                                std::to_string(o.mask.height) + ", expected " + std::to_string(width_) + " x " +
                                std::to_string(height_));
        F = std::max(F, o.frame + 1);
      }
      by_frame_.resize(static_cast<std::size_t>(F));
      for (const io::MotsObject& o : objects) by_frame_[static_cast<std::size_t>(o.frame)].push_back(o);
      frames_ = F;
      return;
    }
    files_ = sorted_files(path, {".npy"});
    if (files_.empty()) {
      files_ = sorted_files(path, {".png"});
      png_ = !files_.empty();
    }
    if (files_.empty())
      throw std::invalid_argument("'" + path + "' holds no .npy mask stacks or .png id maps (and is not a MOTS .txt file)");
    frames_ = static_cast<Index>(files_.size());
    if (png_) {
      const io::ImageInfo info = io::read_image_info(files_.front());
      height_ = info.height;
      width_ = info.width;
      return;
    }
    const io::NpyHeader h = io::read_npy_header(files_.front());
    if (h.shape.size() != 3)
      throw io::FormatError("npy file '" + files_.front() + "': shape " + io::detail::shape_text(h.shape) + ", expected " +
                            (npy_channel0 ? "(N + 1, H, W)" : "(N, H, W)") + " masks");
    height_ = h.shape[1];
    width_ = h.shape[2];
    frames_ = static_cast<Index>(files_.size());
  }

  Index num_frames() const { return frames_; }
  Index height() const { return height_; }
  Index width() const { return width_; }

  /// Frame t's masks with their ids (0 for .npy) and classes.
  tracking::InstanceFrame frame(Index t) const {
    tracking::InstanceFrame fr;
    if (files_.empty()) {
      const auto& objs = by_frame_[static_cast<std::size_t>(t)];
      fr.masks = Tensor<float, 3>({static_cast<Index>(objs.size()), height_, width_});
      for (std::size_t k = 0; k < objs.size(); ++k) {
        const Tensor<float, 2> m = io::rle_decode(objs[k].mask);
        std::copy(m.data(), m.data() + m.numel(), fr.masks.data() + static_cast<Index>(k) * height_ * width_);
        fr.track_ids.push_back(objs[k].id);
        fr.class_ids.push_back(objs[k].class_id);
      }
      return fr;
    }
    const std::string& f = files_[static_cast<std::size_t>(t)];
    if (png_) {
      io::IdMapMasks m = io::read_instance_png(f);
      if (m.masks.shape()[1] != height_ || m.masks.shape()[2] != width_)
        throw io::FormatError("png file '" + f + "': " + std::to_string(m.masks.shape()[2]) + " x " +
                              std::to_string(m.masks.shape()[1]) + ", the first frame's is " + std::to_string(width_) + " x " +
                              std::to_string(height_));
      fr.masks = std::move(m.masks);
      fr.track_ids = std::move(m.ids);
      fr.class_ids = std::move(m.class_ids);
      return fr;
    }
    fr.masks = io::read_mask_stack(f, channel0_ ? io::MaskStackLayout::with_channel0 : io::MaskStackLayout::instances);
    if (fr.masks.shape()[1] != height_ || fr.masks.shape()[2] != width_)
      throw io::FormatError("npy file '" + f + "': masks of " + std::to_string(fr.masks.shape()[2]) + " x " +
                            std::to_string(fr.masks.shape()[1]) + ", the first frame's are " + std::to_string(width_) +
                            " x " + std::to_string(height_));
    fr.track_ids.assign(static_cast<std::size_t>(fr.masks.shape()[0]), 0);
    fr.class_ids.assign(static_cast<std::size_t>(fr.masks.shape()[0]), default_class_);
    return fr;
  }

 private:
  std::string path_;
  bool channel0_;
  bool png_ = false;
  int default_class_;
  Index frames_ = 0, height_ = 0, width_ = 0;
  std::vector<std::string> files_;
  std::vector<std::vector<io::MotsObject>> by_frame_;
};

/// The MOTS objects of one tracked frame (ids: class_id * 1000 + track id; empty masks and id 0
/// left out).
inline void append_mots_objects(const tracking::InstanceFrame& f, Index t, std::vector<io::MotsObject>& out) {
  const Index H = f.masks.shape()[1], W = f.masks.shape()[2];
  for (Index k = 0; k < f.masks.shape()[0]; ++k) {
    const int id = f.track_ids[static_cast<std::size_t>(k)];
    if (id <= 0) continue;
    Tensor<float, 2> m({H, W});
    std::copy(f.masks.data() + k * H * W, f.masks.data() + (k + 1) * H * W, m.data());
    if (std::none_of(m.data(), m.data() + H * W, [](float v) { return v > 0.5f; })) continue;  // not visible
    const int cls = f.class_ids[static_cast<std::size_t>(k)];
    out.push_back({t, cls * 1000 + id, cls, io::rle_encode(m)});
  }
}

/// The MOTS objects of a tracked sequence.
inline std::vector<io::MotsObject> to_mots_objects(const std::vector<tracking::InstanceFrame>& frames) {
  std::vector<io::MotsObject> out;
  for (std::size_t t = 0; t < frames.size(); ++t) append_mots_objects(frames[t], static_cast<Index>(t), out);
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

/// The frames a preview of `rows` rows shows: evenly spaced over F frames.
inline std::vector<Index> preview_frames(Index F, Index rows) {
  std::vector<Index> out;
  const Index R = std::min(rows, F);
  for (Index r = 0; r < R; ++r) out.push_back(R > 1 ? r * (F - 1) / (R - 1) : 0);
  return out;
}

/// A preview image (3, rows * H, W): the given frames stacked vertically, each frame's tracked masks
/// in their track's colour over its (darkened) image (images[i], or black if empty).
inline Tensor<float, 3> preview(const std::vector<tracking::InstanceFrame>& frames, const std::vector<std::string>& images) {
  const Index R = static_cast<Index>(frames.size());
  if (R == 0) return Tensor<float, 3>({3, 1, 1});
  const Index H = frames[0].masks.shape()[1], W = frames[0].masks.shape()[2];
  Tensor<float, 3> out({3, R * H, W});
  for (Index r = 0; r < R; ++r) {
    if (static_cast<std::size_t>(r) < images.size() && !images[static_cast<std::size_t>(r)].empty()) {
      const Tensor<float, 3> img = io::read_image(images[static_cast<std::size_t>(r)]);
      if (img.shape()[1] == H && img.shape()[2] == W)
        for (Index c = 0; c < 3; ++c)
          for (Index i = 0; i < H * W; ++i)
            out.data()[(c * R * H + r * H) * W + i] = 0.5f * img.data()[(img.shape()[0] == 3 ? c : 0) * H * W + i];
    }
    const auto& f = frames[static_cast<std::size_t>(r)];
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
