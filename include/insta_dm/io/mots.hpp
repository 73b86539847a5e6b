// insta_dm/io/mots.hpp: per-frame instance masks on disk, for the auto-annotation (paper §4.2)
// and the MOTS evaluation (Voigtlaender et al., "MOTS: Multi-Object Tracking and Segmentation",
// CVPR 2019):
//   * COCO compressed RLE, as pycocotools writes it (maskApi.c rleToString / rleFrString): the
//     mask is flattened column by column (Fortran order), counts alternate background and
//     foreground runs starting with background (a mask starting with a foreground pixel starts
//     with a 0 count); from the fourth count on (index i > 2), count[i] - count[i-2] is stored
//     instead; each value is written as 5-bit groups, least significant first, with 0x20 set on
//     all but the last group, the last one's 0x10 bit the sign, and 48 added to every byte
//     (characters '0' .. 'o').
//   * KITTI MOTS / MOTSChallenge text: one object per line, "frame id class_id height width rle";
//     id = class_id * 1000 + instance (class 1 car, 2 pedestrian; 10 with id 10000 is an ignore
//     region).
//   * (N, H, W) or (N+1, H, W) .npy mask stacks (the (N+1) one is the KITTI-VIS segmentation,
//     docs/dataset_layout.md; its channel 0 is skipped).
// Malformed input gives FormatError naming the file (and the line) and what is wrong.
#pragma once

#include <cstdint>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "../tensor.hpp"
#include "npy.hpp"

namespace insta_dm::io {

// ------------------------------------------------------------------------------------------------
// COCO RLE

/// An uncompressed RLE: run lengths over the column-major pixels, background first.
struct Rle {
  Index height = 0, width = 0;
  std::vector<std::uint32_t> counts;
  /// Foreground pixels (the odd runs).
  Index area() const {
    Index a = 0;
    for (std::size_t i = 1; i < counts.size(); i += 2) a += counts[i];
    return a;
  }
};

/// RLE of the mask (H, W) (a value > 0.5 is foreground).
inline Rle rle_encode(const TensorView<const float, 2>& mask) {
  Rle r;
  r.height = mask.size(0);
  r.width = mask.size(1);
  bool current = false;
  std::uint32_t run = 0;
  for (Index x = 0; x < r.width; ++x)
    for (Index y = 0; y < r.height; ++y) {
      const bool on = mask(y, x) > 0.5f;
      if (on != current) {
        r.counts.push_back(run);
        run = 0;
        current = on;
      }
      ++run;
    }
  r.counts.push_back(run);
  return r;
}
inline Rle rle_encode(const Tensor<float, 2>& mask) { return rle_encode(mask.cview()); }

/// The mask (H, W) of an RLE (1 foreground, 0 background); invalid_argument if its counts do not
/// add up to height * width.
inline Tensor<float, 2> rle_decode(const Rle& r) {
  Index total = 0;
  for (std::uint32_t c : r.counts) total += c;
  if (r.height < 0 || r.width < 0 || total != r.height * r.width)
    throw std::invalid_argument("rle_decode: the counts add up to " + std::to_string(total) + ", expected height * width = " +
                                std::to_string(r.height) + " * " + std::to_string(r.width));
  Tensor<float, 2> m({r.height, r.width});
  Index p = 0;
  for (std::size_t i = 0; i < r.counts.size(); ++i) {
    const bool on = i % 2 == 1;
    for (std::uint32_t k = 0; k < r.counts[i]; ++k, ++p)
      if (on) m(p % r.height, p / r.height) = 1.0f;
  }
  return m;
}

/// The compressed string of an RLE (pycocotools' rleToString, see the file comment).
inline std::string rle_to_string(const Rle& r) {
  std::string s;
  for (std::size_t i = 0; i < r.counts.size(); ++i) {
    std::int64_t x = r.counts[i];
    if (i > 2) x -= static_cast<std::int64_t>(r.counts[i - 2]);
    bool more = true;
    while (more) {
      int c = static_cast<int>(x & 0x1f);
      x >>= 5;  // arithmetic shift: x stays negative
      more = (c & 0x10) ? x != -1 : x != 0;
      if (more) c |= 0x20;
      s += static_cast<char>(c + 48);
    }
  }
  return s;
}

namespace detail {
[[noreturn]] inline void rle_error(const std::string& where, const std::string& what) {
  throw FormatError(where + ": " + what);
}
}  // namespace detail

/// Parses a compressed RLE string of a height x width mask (pycocotools' rleFrString) and checks
/// it: characters in '0' .. 'o', no count below 0 or above 2^32 - 1, counts adding up to
/// height * width. `where` (a file and line) starts the FormatError's message.
inline Rle rle_from_string(const std::string& s, Index height, Index width, const std::string& where = "rle_from_string") {
  if (height < 0 || width < 0)
    detail::rle_error(where, "negative mask size " + std::to_string(height) + " x " + std::to_string(width));
  Rle r;
  r.height = height;
  r.width = width;
  std::size_t p = 0;
  Index total = 0;
  while (p < s.size()) {
    std::int64_t x = 0;
    int k = 0;
    bool more = true;
    while (more) {
      if (p >= s.size()) detail::rle_error(where, "RLE string ends inside a count (at character " + std::to_string(p) + ")");
      const int c = static_cast<unsigned char>(s[p]) - 48;
      if (c < 0 || c > 0x3f)
        detail::rle_error(where, "RLE string has the character '" + std::string(1, s[p]) + "' (code " +
                                     std::to_string(static_cast<unsigned char>(s[p])) + ") at " + std::to_string(p) +
                                     ", expected '0' .. 'o'");
      if (k >= 7) detail::rle_error(where, "RLE count at character " + std::to_string(p) + " has more than 7 groups");
      x |= static_cast<std::int64_t>(c & 0x1f) << (5 * k);
      more = (c & 0x20) != 0;
      ++p;
      ++k;
      if (!more && (c & 0x10)) x |= static_cast<std::int64_t>(-1) * (std::int64_t(1) << (5 * k));  // sign extension
    }
    const std::size_t m = r.counts.size();
    if (m > 2) x += static_cast<std::int64_t>(r.counts[m - 2]);
    if (x < 0 || x > 0xffffffffll)
      detail::rle_error(where, "RLE count " + std::to_string(m) + " is " + std::to_string(x) + ", outside [0, 2^32 - 1]");
    r.counts.push_back(static_cast<std::uint32_t>(x));
    total += x;
    if (total > height * width) break;
  }
  if (total != height * width)
    detail::rle_error(where, "RLE does not decode to height * width = " + std::to_string(height) + " * " + std::to_string(width) +
                                 " = " + std::to_string(height * width) + " pixels (its counts add up to " +
                                 (total > height * width ? "more" : std::to_string(total)) + ")");
  return r;
}

// ------------------------------------------------------------------------------------------------
// KITTI MOTS / MOTSChallenge text

constexpr int kMotsIgnoreClass = 10;  ///< class_id of ignore regions (id 10000)

/// One line of a MOTS text file.
struct MotsObject {
  Index frame = 0;
  int id = 0;        ///< class_id * 1000 + instance
  int class_id = 0;  ///< 1 car, 2 pedestrian, 10 ignore
  Rle mask;
};

/// Parses MOTS text (`name` names the source in messages). Blank lines are skipped.
inline std::vector<MotsObject> parse_mots_text(const std::string& text, const std::string& name) {
  std::vector<MotsObject> out;
  std::istringstream in(text);
  std::string line;
  for (Index lineno = 1; std::getline(in, line); ++lineno) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    const std::string where = "MOTS file '" + name + "', line " + std::to_string(lineno);
    std::istringstream is(line);
    long long frame, id, cls, h, w;
    std::string rle, extra;
    if (!(is >> frame >> id >> cls >> h >> w >> rle))
      throw FormatError(where + ": expected 'frame id class_id height width rle', got '" + line.substr(0, 80) + "'");
    if (is >> extra) throw FormatError(where + ": unexpected text after the RLE: '" + extra.substr(0, 40) + "'");
    if (frame < 0 || id < 0 || cls < 0 || id > 2147483647ll || cls > 2147483647ll)
      throw FormatError(where + ": frame, id and class_id must be >= 0 (and fit in 32 bits)");
    if (h < 1 || w < 1 || h > 100000 || w > 100000)
      throw FormatError(where + ": implausible mask size " + std::to_string(h) + " x " + std::to_string(w) +
                        " (height x width, each in 1 .. 100000)");
    MotsObject o;
    o.frame = frame;
    o.id = static_cast<int>(id);
    o.class_id = static_cast<int>(cls);
    o.mask = rle_from_string(rle, h, w, where);
    out.push_back(std::move(o));
  }
  return out;
}

/// Reads a MOTS text file (FormatError naming the file and line).
inline std::vector<MotsObject> read_mots_text(const std::string& path) {
  return parse_mots_text(detail::read_file_bytes(path, "read_mots_text"), path);
}

/// The MOTS text of `objects`, one line each, in the given order.
inline std::string format_mots_text(const std::vector<MotsObject>& objects) {
  std::string s;
  for (const MotsObject& o : objects)
    s += std::to_string(o.frame) + " " + std::to_string(o.id) + " " + std::to_string(o.class_id) + " " +
         std::to_string(o.mask.height) + " " + std::to_string(o.mask.width) + " " + rle_to_string(o.mask) + "\n";
  return s;
}

inline void write_mots_text(const std::string& path, const std::vector<MotsObject>& objects) {
  detail::write_file_bytes(path, format_mots_text(objects), "write_mots_text");
}

/// The objects of one frame as a mask stack (N, H, W) with their ids and classes (file order).
struct FrameMasks {
  Tensor<float, 3> masks;
  std::vector<int> ids, class_ids;
};

/// Groups objects by frame: frames 0 .. max(frame, num_frames - 1), every frame with H x W
/// (FormatError naming `name` if an object's size differs).
inline std::vector<FrameMasks> group_mots_frames(const std::vector<MotsObject>& objects, Index height, Index width,
                                                 Index num_frames = 0, const std::string& name = "MOTS objects") {
  Index F = num_frames;
  for (const MotsObject& o : objects) F = std::max(F, o.frame + 1);
  std::vector<std::vector<const MotsObject*>> by_frame(static_cast<std::size_t>(F));
  for (const MotsObject& o : objects) {
    if (o.mask.height != height || o.mask.width != width)
      throw FormatError(name + ": object " + std::to_string(o.id) + " of frame " + std::to_string(o.frame) + " is " +
                        std::to_string(o.mask.width) + " x " + std::to_string(o.mask.height) + ", expected " +
                        std::to_string(width) + " x " + std::to_string(height));
    by_frame[static_cast<std::size_t>(o.frame)].push_back(&o);
  }
  std::vector<FrameMasks> out(static_cast<std::size_t>(F));
  for (Index t = 0; t < F; ++t) {
    const auto& objs = by_frame[static_cast<std::size_t>(t)];
    FrameMasks& fm = out[static_cast<std::size_t>(t)];
    fm.masks = Tensor<float, 3>({static_cast<Index>(objs.size()), height, width});
    for (std::size_t k = 0; k < objs.size(); ++k) {
      const Tensor<float, 2> m = rle_decode(objs[k]->mask);
      std::copy(m.data(), m.data() + m.numel(), fm.masks.data() + static_cast<Index>(k) * height * width);
      fm.ids.push_back(objs[k]->id);
      fm.class_ids.push_back(objs[k]->class_id);
    }
  }
  return out;
}

// ------------------------------------------------------------------------------------------------
// .npy mask stacks

/// Whether a stack's channel 0 is an instance.
enum class MaskStackLayout {
  instances,          ///< (N, H, W): every channel is an instance
  with_channel0,      ///< (N+1, H, W): channel 0 is skipped (KITTI-VIS segmentation)
};

/// Reads a mask stack of any numeric dtype, binarised at 0.5, as (N, H, W) 0/1 floats.
inline Tensor<float, 3> read_mask_stack(const std::string& path, MaskStackLayout layout) {
  const NpyArray<float> a = read_npy_converted<float>(path);
  const Index skip = layout == MaskStackLayout::with_channel0 ? 1 : 0;
  if (a.shape.size() != 3 || a.shape[0] < skip)
    throw FormatError("npy file '" + path + "': shape " + detail::shape_text(a.shape) + ", expected " +
                      (skip ? "(N + 1, H, W)" : "(N, H, W)") + " masks");
  const Index N = a.shape[0] - skip, HW = a.shape[1] * a.shape[2];
  Tensor<float, 3> m({N, a.shape[1], a.shape[2]});
  for (Index i = 0; i < N * HW; ++i) m.data()[i] = a.data[static_cast<std::size_t>(skip * HW + i)] > 0.5f ? 1.0f : 0.0f;
  return m;
}

/// Writes masks (N, H, W) as uint8, with an all-zero channel 0 first for with_channel0 (the
/// KITTI-VIS segmentation file, docs/dataset_layout.md).
inline void write_mask_stack(const std::string& path, const Tensor<float, 3>& masks, MaskStackLayout layout) {
  const Index skip = layout == MaskStackLayout::with_channel0 ? 1 : 0;
  const Index N = masks.shape()[0], H = masks.shape()[1], W = masks.shape()[2];
  std::vector<std::uint8_t> data(static_cast<std::size_t>((N + skip) * H * W), 0);
  for (Index i = 0; i < N * H * W; ++i) data[static_cast<std::size_t>(skip * H * W + i)] = masks.data()[i] > 0.5f;
  write_npy<std::uint8_t>(path, data.data(), {N + skip, H, W});
}

}  // namespace insta_dm::io
