// insta_dm/io/kitti_vis.hpp: the on-disk layout of the authors' KITTI-VIS / Cityscapes-VIS data
// (Insta-DM's datasets/sequence_folders.py), extended with exact ground truth; a writer and a reader.
//
//   ROOT/train.txt, ROOT/val.txt              scene names, one per line
//   ROOT/image/SCENE/%07d.png (or .jpg)       RGB frames 0 .. F-1
//   ROOT/image/SCENE/cam.txt                  3x3 K, three whitespace-separated rows
//   ROOT/segmentation/SCENE/%07d.npy          (N+1, H, W) uint8 instance masks of frame i
//   ROOT/flow_f/SCENE/%07d.flo                flow of frame i to i+1, on frame i's pixels (i < F-1)
//   ROOT/flow_b/SCENE/%07d.flo                flow of frame i+1 to i, on frame i+1's pixels
//   ground truth (synthetic data only; the reader treats all of it as optional):
//   ROOT/depth/SCENE/%07d.npy                 (H, W) float32 depth Z in metres
//   ROOT/occlusion_f/SCENE/%07d.npy           (H, W) uint8: 0 visible, 1 occluded, 2 out of view,
//   ROOT/occlusion_b/SCENE/%07d.npy           for the points of flow_f / flow_b
//   ROOT/poses/SCENE.txt                      KITTI odometry format: one line per frame, 12 numbers,
//                                             the row-major 3x4 camera-to-world [R | t], world =
//                                             camera 0 (so line 0 is the identity)
//   ROOT/objects/SCENE/objects.txt            one line per object: id class motion width height length
//   ROOT/objects/SCENE/obj_%03d.txt           object id's object-to-world pose per frame, same
//                                             format; a line of 12 'nan' = absent in that frame
// docs/dataset_layout.md explains every file and the choices made.
//
// Segmentation files: channel k (1..N) is the binary mask of instance k; channel 0 is not an
// instance. The released loader keeps channel 0 in place, sorts the others by area and drops the
// smallest channel of all (`argsort(...)[:-1]`), which is correct only when channel 0 has the
// smallest area: so channel 0 is written as zeros by default (SegmentationChannel0::zeros);
// SegmentationChannel0::instance_count writes the number of instance channels N in every pixel
// instead (the form the released loader produces in memory after matching). Our reader accepts both
// and every dtype numpy writes.
//
// Images (read_image, write_image, ImageFormat) are io/image.hpp's: a program including this header
// links libpng and libjpeg (CMake: insta_dm_use_image_io(target)).
#pragma once

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "../camera.hpp"
#include "../detail/check.hpp"
#include "../tensor.hpp"
#include "flo.hpp"
#include "image.hpp"  // ImageFormat, read_image, write_image
#include "npy.hpp"

namespace insta_dm::io {

using Matrix34d = Eigen::Matrix<double, 3, 4>;

// ------------------------------------------------------------------------------------------------
// Text files: cam.txt, poses, scene lists

namespace detail {

inline std::string format_double(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", v);  // round-trips every double
  return buf;
}

/// Parses all whitespace- (or comma-) separated numbers of a line; false if a token is not a number.
inline bool parse_numbers(std::string line, std::vector<double>& out) {
  std::replace(line.begin(), line.end(), ',', ' ');
  std::istringstream is(line);
  std::string tok;
  out.clear();
  while (is >> tok) {
    char* end = nullptr;
    const double v = std::strtod(tok.c_str(), &end);
    if (end == tok.c_str() || *end != '\0') return false;
    out.push_back(v);
  }
  return true;
}

inline std::string strip_comment(const std::string& line) {
  const std::size_t p = line.find('#');
  return p == std::string::npos ? line : line.substr(0, p);
}

inline std::ifstream open_text(const std::string& path, const char* fn) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error(std::string(fn) + ": cannot open '" + path + "' for reading");
  return f;
}

inline void write_text(const std::string& path, const std::string& text, const char* fn) {
  std::ofstream f(path, std::ios::trunc);
  if (!f) throw std::runtime_error(std::string(fn) + ": cannot open '" + path + "' for writing");
  f << text;
  f.close();
  if (!f) throw std::runtime_error(std::string(fn) + ": error while writing '" + path + "'");
}

[[noreturn]] inline void text_format_error(const std::string& path, const std::string& what) {
  throw FormatError("'" + path + "': " + what);
}

}  // namespace detail

/// Writes K as three rows of three numbers (what np.genfromtxt(...).reshape(3, 3) reads).
inline void write_intrinsics(const std::string& path, const Eigen::Matrix3d& K) {
  std::string s;
  for (int i = 0; i < 3; ++i)
    s += detail::format_double(K(i, 0)) + " " + detail::format_double(K(i, 1)) + " " + detail::format_double(K(i, 2)) + "\n";
  detail::write_text(path, s, "write_intrinsics");
}

/// Reads a cam.txt: nine numbers (whitespace or commas, any line breaks) forming a valid K
/// (finite, positive focal lengths, last row 0 0 1); FormatError naming the file otherwise.
inline Eigen::Matrix3d read_intrinsics(const std::string& path) {
  std::ifstream f = detail::open_text(path, "read_intrinsics");
  std::vector<double> all, row;
  std::string line;
  while (std::getline(f, line)) {
    if (!detail::parse_numbers(detail::strip_comment(line), row)) detail::text_format_error(path, "cam.txt holds a non-number");
    all.insert(all.end(), row.begin(), row.end());
  }
  if (all.size() != 9) detail::text_format_error(path, "cam.txt must hold 9 numbers (a 3x3 K), found " + std::to_string(all.size()));
  Eigen::Matrix3d K;
  for (int i = 0; i < 9; ++i) K(i / 3, i % 3) = all[static_cast<std::size_t>(i)];
  try {
    insta_dm::check_intrinsics<double>(K, "read_intrinsics", "K");
  } catch (const std::invalid_argument& e) {
    detail::text_format_error(path, std::string("not a valid K: ") + e.what());
  }
  return K;
}

/// True when the pose holds numbers (a NaN row marks a frame where the object is absent).
inline bool pose_present(const Matrix34d& P) { return P.allFinite(); }

/// Writes poses in the KITTI odometry format: one line per pose, the 12 entries of the 3x4 matrix
/// in row-major order, separated by single spaces, full double precision; NaN entries as "nan".
inline void write_poses(const std::string& path, const std::vector<Matrix34d>& poses) {
  std::string s;
  for (const Matrix34d& P : poses) {
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 4; ++j) s += detail::format_double(P(i, j)) + ((i == 2 && j == 3) ? "\n" : " ");
  }
  detail::write_text(path, s, "write_poses");
}

/// Reads a KITTI odometry pose file: every non-empty line must hold exactly 12 numbers (nan
/// allowed, see pose_present). FormatError naming the file and the line otherwise.
inline std::vector<Matrix34d> read_poses(const std::string& path) {
  std::ifstream f = detail::open_text(path, "read_poses");
  std::vector<Matrix34d> poses;
  std::vector<double> v;
  std::string line;
  for (int lineno = 1; std::getline(f, line); ++lineno) {
    if (!detail::parse_numbers(detail::strip_comment(line), v))
      detail::text_format_error(path, "line " + std::to_string(lineno) + " holds a non-number");
    if (v.empty()) continue;
    if (v.size() != 12)
      detail::text_format_error(path, "line " + std::to_string(lineno) + " holds " + std::to_string(v.size()) +
                                          " numbers, expected 12 (a row-major 3x4 pose)");
    Matrix34d P;
    for (int k = 0; k < 12; ++k) P(k / 4, k % 4) = v[static_cast<std::size_t>(k)];
    poses.push_back(P);
  }
  return poses;
}

/// One name per line (train.txt / val.txt).
inline void write_scene_list(const std::string& path, const std::vector<std::string>& names) {
  std::string s;
  for (const std::string& n : names) {
    if (n.empty() || n.find_first_of("\n\r") != std::string::npos)
      throw std::invalid_argument("write_scene_list: argument 'names' holds an empty or multi-line name for '" + path + "'");
    s += n + "\n";
  }
  detail::write_text(path, s, "write_scene_list");
}

/// The non-empty lines of a scene list, trailing whitespace removed.
inline std::vector<std::string> read_scene_list(const std::string& path) {
  std::ifstream f = detail::open_text(path, "read_scene_list");
  std::vector<std::string> names;
  std::string line;
  while (std::getline(f, line)) {
    while (!line.empty() && std::isspace(static_cast<unsigned char>(line.back()))) line.pop_back();
    if (!line.empty()) names.push_back(line);
  }
  return names;
}

// ------------------------------------------------------------------------------------------------
// Instance segmentation

/// What channel 0 of a written segmentation file holds (see the file comment).
enum class SegmentationChannel0 { zeros, instance_count };

/// Writes the masks of ids 1..num_instances of an instance-id map (H, W) (0 = background, other
/// values ignored) as a (num_instances + 1, H, W) uint8 .npy: channel k = [ids == k].
inline void write_segmentation(const std::string& path, const TensorView<const std::int32_t, 2>& ids, Index num_instances,
                               SegmentationChannel0 channel0 = SegmentationChannel0::zeros) {
  const char* fn = "write_segmentation";
  insta_dm::detail::check_shape(fn, "ids", ids, {insta_dm::detail::kAny, insta_dm::detail::kAny});
  if (num_instances < 0 || num_instances > 254)
    insta_dm::detail::fail(fn, "argument 'num_instances' must be in [0, 254], got " + std::to_string(num_instances));
  const Index H = ids.size(0), W = ids.size(1);
  std::vector<std::uint8_t> data(static_cast<std::size_t>((num_instances + 1) * H * W), 0);
  if (channel0 == SegmentationChannel0::instance_count)
    std::fill(data.begin(), data.begin() + H * W, static_cast<std::uint8_t>(num_instances));
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const std::int32_t k = ids(y, x);
      if (k >= 1 && k <= num_instances) data[static_cast<std::size_t>((k * H + y) * W + x)] = 1;
    }
  write_npy<std::uint8_t>(path, data.data(), {num_instances + 1, H, W});
}

/// The instance masks of a segmentation file.
struct Segmentation {
  Tensor<float, 3> masks;           ///< (N, H, W) 0/1: masks[k - 1] is instance k (channel k of the file)
  std::vector<Index> pixel_counts;  ///< pixels of each mask, N entries
  Index num_visible() const {
    return static_cast<Index>(std::count_if(pixel_counts.begin(), pixel_counts.end(), [](Index n) { return n > 0; }));
  }
};

/// Reads an (N+1, H, W) segmentation .npy of any numeric dtype; channel 0 is skipped (zeros or the
/// instance count), channels 1..N are binarised (value > 0.5). FormatError if the rank is not 3.
inline Segmentation read_segmentation(const std::string& path) {
  const NpyArray<float> a = read_npy_converted<float>(path);
  if (a.shape.size() != 3 || a.shape[0] < 1)
    throw FormatError("read_segmentation: '" + path + "' has shape " + detail::shape_text(a.shape) +
                      ", expected (N + 1, H, W) with N >= 0");
  const Index N = a.shape[0] - 1, H = a.shape[1], W = a.shape[2];
  Segmentation s;
  s.masks = Tensor<float, 3>({N, H, W});
  s.pixel_counts.assign(static_cast<std::size_t>(N), 0);
  for (Index k = 0; k < N; ++k)
    for (Index i = 0; i < H * W; ++i) {
      const bool on = a.data[static_cast<std::size_t>((k + 1) * H * W + i)] > 0.5f;
      s.masks.data()[k * H * W + i] = on ? 1.0f : 0.0f;
      s.pixel_counts[static_cast<std::size_t>(k)] += on;
    }
  return s;
}

/// The instance-id map (H, W) of masks (N, H, W): the smallest k with masks[k - 1] set, 0 if none.
inline Tensor<std::int32_t, 2> instance_ids_from_masks(const Tensor<float, 3>& masks) {
  const Index N = masks.shape()[0], H = masks.shape()[1], W = masks.shape()[2];
  Tensor<std::int32_t, 2> ids({H, W});
  for (Index k = N - 1; k >= 0; --k)
    for (Index i = 0; i < H * W; ++i)
      if (masks.data()[k * H * W + i] > 0.5f) ids.data()[i] = static_cast<std::int32_t>(k + 1);
  return ids;
}

// ------------------------------------------------------------------------------------------------
// The layout

/// Paths of the layout under one root (see the file comment).
struct KittiVisLayout {
  std::string root;

  explicit KittiVisLayout(std::string root_dir) : root(std::move(root_dir)) {
    if (root.empty()) throw std::invalid_argument("KittiVisLayout: argument 'root' must not be empty");
  }

  /// "%07d"
  static std::string frame_name(Index i) {
    if (i < 0 || i > 9999999) throw std::invalid_argument("KittiVisLayout: frame index must be in [0, 9999999], got " + std::to_string(i));
    char buf[16];
    std::snprintf(buf, sizeof buf, "%07lld", static_cast<long long>(i));
    return buf;
  }
  std::string dir(const char* kind, const std::string& scene) const { return join(join(root, kind), scene); }
  std::string image_path(const std::string& scene, Index i, ImageFormat f = ImageFormat::png) const {
    return join(dir("image", scene), frame_name(i) + extension(f));
  }
  std::string intrinsics_path(const std::string& scene) const { return join(dir("image", scene), "cam.txt"); }
  std::string segmentation_path(const std::string& scene, Index i) const { return join(dir("segmentation", scene), frame_name(i) + ".npy"); }
  std::string flow_forward_path(const std::string& scene, Index i) const { return join(dir("flow_f", scene), frame_name(i) + ".flo"); }
  std::string flow_backward_path(const std::string& scene, Index i) const { return join(dir("flow_b", scene), frame_name(i) + ".flo"); }
  std::string depth_path(const std::string& scene, Index i) const { return join(dir("depth", scene), frame_name(i) + ".npy"); }
  std::string occlusion_forward_path(const std::string& scene, Index i) const {
    return join(dir("occlusion_f", scene), frame_name(i) + ".npy");
  }
  std::string occlusion_backward_path(const std::string& scene, Index i) const {
    return join(dir("occlusion_b", scene), frame_name(i) + ".npy");
  }
  std::string poses_path(const std::string& scene) const { return join(join(root, "poses"), scene + ".txt"); }
  std::string objects_info_path(const std::string& scene) const { return join(dir("objects", scene), "objects.txt"); }
  std::string object_poses_path(const std::string& scene, int id) const {
    char buf[32];
    std::snprintf(buf, sizeof buf, "obj_%03d.txt", id);
    return join(dir("objects", scene), buf);
  }
  std::string split_path(const std::string& split) const { return join(root, split + ".txt"); }

  /// Creates every folder of `scene` (and the root).
  void create_scene_dirs(const std::string& scene) const {
    for (const char* k : {"image", "segmentation", "flow_f", "flow_b", "depth", "occlusion_f", "occlusion_b", "objects"})
      std::filesystem::create_directories(dir(k, scene));
    std::filesystem::create_directories(join(root, "poses"));
  }

 private:
  static std::string join(const std::string& a, const std::string& b) { return (std::filesystem::path(a) / b).string(); }
};

/// One line of objects.txt, with the object's poses.
struct ObjectRecord {
  int id = 0;
  std::string object_class;  ///< "car", "pedestrian", ...
  std::string motion;        ///< "parked", "moving", "with_camera"
  Eigen::Vector3d size = Eigen::Vector3d::Zero();  ///< width (x), height (y), length (z) of its box
  std::vector<Matrix34d> poses;                    ///< object-to-world per frame (NaN when absent)
};

/// Writes objects.txt (a comment line, then "id class motion width height length" per object).
inline void write_object_records(const std::string& path, const std::vector<ObjectRecord>& objects) {
  std::string s = "# id class motion width height length\n";
  for (const ObjectRecord& o : objects)
    s += std::to_string(o.id) + " " + o.object_class + " " + o.motion + " " + detail::format_double(o.size.x()) + " " +
         detail::format_double(o.size.y()) + " " + detail::format_double(o.size.z()) + "\n";
  detail::write_text(path, s, "write_object_records");
}

/// Reads objects.txt (without poses).
inline std::vector<ObjectRecord> read_object_records(const std::string& path) {
  std::ifstream f = detail::open_text(path, "read_object_records");
  std::vector<ObjectRecord> out;
  std::string line;
  for (int lineno = 1; std::getline(f, line); ++lineno) {
    std::istringstream is(detail::strip_comment(line));
    ObjectRecord o;
    if (!(is >> o.id)) continue;  // blank or comment line
    if (!(is >> o.object_class >> o.motion >> o.size.x() >> o.size.y() >> o.size.z()))
      detail::text_format_error(path, "line " + std::to_string(lineno) + " must be 'id class motion width height length'");
    out.push_back(o);
  }
  return out;
}

/// What read_kitti_vis_scene finds for one scene. Optional parts are empty when absent.
struct KittiVisScene {
  std::string name;
  Eigen::Matrix3d K = Eigen::Matrix3d::Identity();
  std::vector<std::string> images;              ///< F paths, sorted
  std::vector<std::string> segmentations;       ///< F or none
  std::vector<std::string> flows_forward;       ///< F - 1 or none
  std::vector<std::string> flows_backward;      ///< F - 1 or none
  std::vector<std::string> depths;              ///< F or none
  std::vector<std::string> occlusions_forward;  ///< F - 1 or none
  std::vector<std::string> occlusions_backward; ///< F - 1 or none
  std::vector<Matrix34d> camera_poses;          ///< F or none (camera-to-world)
  std::vector<ObjectRecord> objects;            ///< from objects/SCENE (with poses), or none

  Index num_frames() const { return static_cast<Index>(images.size()); }
};

namespace detail {
inline std::vector<std::string> list_files(const std::string& dir, std::initializer_list<const char*> exts) {
  std::vector<std::string> out;
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec)) return out;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    if (!e.is_regular_file()) continue;
    std::string ext = e.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
    for (const char* x : exts)
      if (ext == x) out.push_back(e.path().string());
  }
  std::sort(out.begin(), out.end());
  return out;
}
}  // namespace detail

/// Lists and checks one scene: image/SCENE must hold cam.txt and at least one image; each other
/// part is optional but, when present, must have the right number of files (F, or F - 1 for the
/// flows and occlusions), else FormatError naming the folder and the counts.
inline KittiVisScene read_kitti_vis_scene(const KittiVisLayout& layout, const std::string& scene) {
  KittiVisScene s;
  s.name = scene;
  const std::string image_dir = layout.dir("image", scene);
  if (!std::filesystem::is_directory(image_dir))
    throw std::runtime_error("read_kitti_vis_scene: no folder '" + image_dir + "' for scene '" + scene + "'");
  s.K = read_intrinsics(layout.intrinsics_path(scene));
  s.images = detail::list_files(image_dir, {".png", ".jpg", ".jpeg"});
  if (s.images.empty()) throw FormatError("read_kitti_vis_scene: '" + image_dir + "' holds no .png or .jpg images");
  const std::size_t F = s.images.size();
  auto optional_part = [&](const char* kind, const char* ext, std::size_t expected, std::vector<std::string>& out) {
    out = detail::list_files(layout.dir(kind, scene), {ext});
    if (!out.empty() && out.size() != expected)
      throw FormatError("read_kitti_vis_scene: '" + layout.dir(kind, scene) + "' holds " + std::to_string(out.size()) +
                        " " + ext + " files, expected " + std::to_string(expected) + " for " + std::to_string(F) + " images");
  };
  optional_part("segmentation", ".npy", F, s.segmentations);
  optional_part("flow_f", ".flo", F - 1, s.flows_forward);
  optional_part("flow_b", ".flo", F - 1, s.flows_backward);
  optional_part("depth", ".npy", F, s.depths);
  optional_part("occlusion_f", ".npy", F - 1, s.occlusions_forward);
  optional_part("occlusion_b", ".npy", F - 1, s.occlusions_backward);
  const std::string poses = layout.poses_path(scene);
  if (std::filesystem::is_regular_file(poses)) {
    s.camera_poses = read_poses(poses);
    if (s.camera_poses.size() != F)
      throw FormatError("read_kitti_vis_scene: '" + poses + "' holds " + std::to_string(s.camera_poses.size()) +
                        " poses, expected " + std::to_string(F));
  }
  const std::string info = layout.objects_info_path(scene);
  if (std::filesystem::is_regular_file(info)) {
    s.objects = read_object_records(info);
    for (ObjectRecord& o : s.objects) {
      const std::string p = layout.object_poses_path(scene, o.id);
      o.poses = read_poses(p);
      if (o.poses.size() != F)
        throw FormatError("read_kitti_vis_scene: '" + p + "' holds " + std::to_string(o.poses.size()) + " poses, expected " +
                          std::to_string(F));
    }
  }
  return s;
}

}  // namespace insta_dm::io
