// apps/prepare/prepare.hpp: the work of insta_dm_prepare (main.cpp parses the command line): KITTI
// raw and Cityscapes into the training layout (io/kitti_vis.hpp, docs/dataset_layout.md), KITTI's
// ground-truth depth, and the synthetic scenes as a KITTI raw tree. Everything geometric is the
// library's: io/kitti_raw.hpp, io/cityscapes.hpp, resize.hpp, scale_intrinsics (camera.hpp).
#pragma once

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <insta_dm/camera.hpp>
#include <insta_dm/io/cityscapes.hpp>
#include <insta_dm/io/image.hpp>
#include <insta_dm/io/kitti_raw.hpp>
#include <insta_dm/io/kitti_vis.hpp>
#include <insta_dm/io/npy.hpp>
#include <insta_dm/resize.hpp>
#include <insta_dm/synthetic/kitti_raw_export.hpp>
#include <insta_dm/synthetic/scene.hpp>

namespace insta_dm::prepare {

namespace fs = std::filesystem;

/// Called after each frame with (frames done, frames total, what is being done).
using Progress = std::function<void(long long, long long, const std::string&)>;

/// What a run did, for the summary.
struct Summary {
  long long scenes = 0, frames = 0, dropped_static = 0, skipped_short = 0, depth_maps = 0;
  long long bytes = 0;  ///< of the files written
  std::vector<std::string> notes;
  std::vector<std::string> train, val;
};

/// Output images and how they are made.
struct ImageOptions {
  Index width = 832, height = 256;
  ResizeFilter filter = ResizeFilter::area;
  io::ImageFormat format = io::ImageFormat::png;
  int jpeg_quality = 95;
};

/// Refuses to write into a non-empty `dir` unless `force` (then files are overwritten in place;
/// other files there are left alone).
inline void check_output(const std::string& dir, bool force) {
  std::error_code ec;
  if (fs::exists(dir, ec) && !fs::is_directory(dir, ec)) throw std::runtime_error("output '" + dir + "' exists and is not a folder");
  if (!force && fs::is_directory(dir, ec) && !fs::is_empty(dir, ec))
    throw std::runtime_error("output folder '" + dir + "' exists and is not empty: nothing written (use --force to overwrite)");
  fs::create_directories(dir);
}

inline long long file_size_or_0(const std::string& p) {
  std::error_code ec;
  const auto n = fs::file_size(p, ec);
  return ec ? 0 : static_cast<long long>(n);
}

/// Writes one resized frame and returns the scaled intrinsics (scale_intrinsics, centre-aligned).
inline Eigen::Matrix3d write_frame(const Tensor<float, 3>& image, const Eigen::Matrix3d& K, const ImageOptions& o, const std::string& path,
                                   Summary& s) {
  const Index H = image.shape()[1], W = image.shape()[2];
  const Tensor<float, 3> out = resize_image(image, o.height, o.width, o.filter);
  io::write_image(path, out, o.jpeg_quality);
  s.bytes += file_size_or_0(path);
  return scale_intrinsics<double>(K, static_cast<double>(o.width) / static_cast<double>(W),
                                  static_cast<double>(o.height) / static_cast<double>(H));
}

/// Removes every folder of `scene` (image, depth, segmentation, flows, ...) so that a --force run
/// leaves no file of an earlier one behind in it.
inline void reset_scene(const io::KittiVisLayout& layout, const std::string& scene) {
  for (const char* k : {"image", "segmentation", "flow_f", "flow_b", "depth", "occlusion_f", "occlusion_b", "objects"})
    fs::remove_all(layout.dir(k, scene));
}

inline void write_lists(const io::KittiVisLayout& layout, Summary& s) {
  io::write_scene_list(layout.split_path("train"), s.train);
  io::write_scene_list(layout.split_path("val"), s.val);
}

// ------------------------------------------------------------------------------------------------
// KITTI raw

struct KittiOptions {
  std::string raw, output;
  ImageOptions image;
  std::vector<int> cameras{2, 3};
  std::string split_file;       ///< "DRIVE [train|val]" per line; empty: every drive -> train
  std::string test_scenes_file;  ///< drives excluded from train and val (any text naming drives)
  double min_speed = 0;          ///< drop frames whose OXTS hypot(vf, vl) is below (m/s); 0: keep all
  Index min_frames = 3;          ///< scenes with fewer frames (after dropping) are skipped
  bool depth = false;            ///< also depth/SCENE/%07d.npy, full resolution, from the velodyne
  io::KittiDepthPixels depth_pixels = io::KittiDepthPixels::nearest;
  bool force = false;
};

/// The drive ids named in a text file (one or more per line, any syntax: see io::kitti_drive_id).
inline std::set<std::string> read_drive_ids(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("cannot open '" + path + "' for reading");
  std::set<std::string> ids;
  std::string line;
  while (std::getline(f, line)) {
    const std::string id = io::kitti_drive_id(line);
    if (!id.empty()) ids.insert(id);
  }
  return ids;
}

/// A split file: per non-empty line a drive (any name holding YYYY_MM_DD_drive_NNNN) and
/// optionally "train" (the default) or "val"; '#' starts a comment.
inline std::map<std::string, std::string> read_split_file(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("cannot open split file '" + path + "' for reading");
  std::map<std::string, std::string> split;
  std::string line;
  for (int lineno = 1; std::getline(f, line); ++lineno) {
    const std::size_t hash = line.find('#');
    if (hash != std::string::npos) line = line.substr(0, hash);
    std::istringstream is(line);
    std::string name, label = "train", extra;
    if (!(is >> name)) continue;
    is >> label;
    const std::string where = "split file '" + path + "' line " + std::to_string(lineno) + ": ";
    if (is >> extra) throw io::FormatError(where + "expected 'DRIVE [train|val]', got more");
    const std::string id = io::kitti_drive_id(name);
    if (id.empty()) throw io::FormatError(where + "'" + name + "' names no drive (YYYY_MM_DD_drive_NNNN)");
    if (label != "train" && label != "val") throw io::FormatError(where + "the split must be 'train' or 'val', got '" + label + "'");
    split[id] = label;
  }
  return split;
}

inline std::string scene_name(const io::KittiRawDrive& d, int camera) { return d.name + "_0" + std::to_string(camera); }

inline Summary prepare_kitti(const KittiOptions& o, const Progress& progress = {}) {
  Summary s;
  const std::vector<io::KittiRawDrive> drives = io::find_kitti_raw_drives(o.raw);
  if (drives.empty()) throw std::runtime_error("no drives (DATE/DATE_drive_NNNN_sync) under '" + o.raw + "'");
  std::map<std::string, std::string> split;
  if (!o.split_file.empty()) split = read_split_file(o.split_file);
  std::set<std::string> test;
  if (!o.test_scenes_file.empty()) test = read_drive_ids(o.test_scenes_file);

  struct Job {
    io::KittiRawDrive drive;
    int camera;
    std::vector<std::string> frames;
    std::string split;
  };
  std::vector<Job> jobs;
  long long total = 0, excluded_test = 0, not_in_split = 0;
  std::set<std::string> found;
  for (const io::KittiRawDrive& d : drives) {
    found.insert(d.id);
    if (test.count(d.id)) {
      ++excluded_test;
      continue;
    }
    std::string label = "train";
    if (!o.split_file.empty()) {
      const auto it = split.find(d.id);
      if (it == split.end()) {
        ++not_in_split;
        continue;
      }
      label = it->second;
    }
    for (int c : o.cameras) {
      Job j{d, c, d.frames(c), label};
      if (j.frames.empty()) {
        s.notes.push_back("no images in '" + d.image_dir(c) + "': camera " + std::to_string(c) + " of " + d.name + " skipped");
        continue;
      }
      total += static_cast<long long>(j.frames.size());
      jobs.push_back(std::move(j));
    }
  }
  if (excluded_test) s.notes.push_back(std::to_string(excluded_test) + " drives excluded as test scenes (" + o.test_scenes_file + ")");
  if (not_in_split) s.notes.push_back(std::to_string(not_in_split) + " drives not in the split file, skipped");
  for (const auto& [id, label] : split)
    if (!found.count(id)) s.notes.push_back("split file drive " + id + " (" + label + ") is not under '" + o.raw + "'");
  for (const auto& [id, label] : split)
    if (test.count(id)) s.notes.push_back("split file drive " + id + " is a test scene: excluded");

  // Every calibration file is read before anything is written.
  std::map<std::string, std::pair<io::KittiCameraCalib, io::KittiVeloToCam>> calib;  // by calib_dir and camera
  auto key_of = [](const Job& j) { return j.drive.calib_dir + "#" + std::to_string(j.camera); };
  for (const Job& j : jobs)
    if (!calib.count(key_of(j))) {
      const io::KittiCameraCalib cam = io::kitti_camera_calib(io::read_kitti_calib(j.drive.cam_to_cam_path()), j.camera);
      io::KittiVeloToCam velo;
      if (o.depth) velo = io::kitti_velo_to_cam(io::read_kitti_calib(j.drive.velo_to_cam_path()));
      calib.emplace(key_of(j), std::make_pair(cam, velo));
    }
  check_output(o.output, o.force);
  const io::KittiVisLayout layout(o.output);
  long long done = 0;
  for (const Job& j : jobs) {
    const auto& [cam, velo] = calib.at(key_of(j));
    std::vector<std::string> kept;
    for (const std::string& f : j.frames) {
      if (o.min_speed > 0 && io::read_kitti_oxts(j.drive.oxts_path(f)).planar_speed() < o.min_speed) {
        ++s.dropped_static;
        continue;
      }
      kept.push_back(f);
    }
    const std::string scene = scene_name(j.drive, j.camera);
    if (static_cast<Index>(kept.size()) < o.min_frames) {
      ++s.skipped_short;
      s.notes.push_back(scene + ": " + std::to_string(kept.size()) + " frames left, fewer than --min-frames " +
                        std::to_string(o.min_frames) + ": skipped");
      done += static_cast<long long>(j.frames.size());
      continue;
    }
    reset_scene(layout, scene);
    fs::create_directories(layout.dir("image", scene));
    if (o.depth) fs::create_directories(layout.dir("depth", scene));
    Eigen::Matrix3d K_out;
    for (std::size_t i = 0; i < kept.size(); ++i) {
      const std::string src = j.drive.image_path(j.camera, kept[i]);
      const Tensor<float, 3> img = io::read_image(src);
      if (img.shape()[1] != cam.height || img.shape()[2] != cam.width)
        throw io::FormatError("'" + src + "' is " + std::to_string(img.shape()[2]) + " x " + std::to_string(img.shape()[1]) +
                              ", but S_rect_0" + std::to_string(j.camera) + " of '" + j.drive.cam_to_cam_path() + "' says " +
                              std::to_string(cam.width) + " x " + std::to_string(cam.height));
      const Index t = static_cast<Index>(i);
      K_out = write_frame(img, cam.K(), o.image, layout.image_path(scene, t, o.image.format), s);
      if (o.depth) {
        const std::string velo_path = j.drive.velodyne_path(kept[i]);
        const Tensor<float, 2> d = io::velodyne_depth_map(io::read_velodyne(velo_path), velo, cam, o.depth_pixels);
        io::write_npy(layout.depth_path(scene, t), d);
        s.bytes += file_size_or_0(layout.depth_path(scene, t));
        ++s.depth_maps;
      }
      ++s.frames;
      if (progress) progress(++done, total, scene);
    }
    done += static_cast<long long>(j.frames.size() - kept.size());
    io::write_intrinsics(layout.intrinsics_path(scene), K_out);
    (j.split == "val" ? s.val : s.train).push_back(scene);
    ++s.scenes;
  }
  write_lists(layout, s);
  return s;
}

// ------------------------------------------------------------------------------------------------
// KITTI ground-truth depth of a list of frames (the Eigen test files)

struct KittiDepthOptions {
  std::string raw, files, output;
  io::KittiDepthPixels depth_pixels = io::KittiDepthPixels::nearest;
  bool force = false;
};

/// One line of a test-file list: monodepth2's "DATE/DRIVE_sync FRAME l|r" or SfMLearner's
/// "DATE/DRIVE_sync/image_0c/data/FRAME.png".
struct KittiFrameRef {
  std::string drive_id, frame;
  int camera = 2;
};

inline KittiFrameRef parse_frame_ref(const std::string& line, const std::string& where) {
  KittiFrameRef r;
  r.drive_id = io::kitti_drive_id(line);
  if (r.drive_id.empty()) throw io::FormatError(where + "names no drive (YYYY_MM_DD_drive_NNNN)");
  std::istringstream is(line);
  std::string a, b, c;
  is >> a >> b >> c;
  if (!b.empty()) {  // monodepth2
    char* end = nullptr;
    const long n = std::strtol(b.c_str(), &end, 10);
    if (*end != '\0' || n < 0) throw io::FormatError(where + "expected a frame number after the drive, got '" + b + "'");
    r.frame = synthetic::kitti_raw_frame_name(n);
    if (c == "r")
      r.camera = 3;
    else if (!c.empty() && c != "l")
      throw io::FormatError(where + "the side must be 'l' or 'r', got '" + c + "'");
  } else {  // a path
    const std::size_t p = a.find("image_0");
    if (p == std::string::npos || p + 7 >= a.size()) throw io::FormatError(where + "expected 'DRIVE FRAME l|r' or an image_0c path");
    r.camera = a[p + 7] - '0';
    if (r.camera != 2 && r.camera != 3) throw io::FormatError(where + "camera must be image_02 or image_03");
    r.frame = fs::path(a).stem().string();
  }
  return r;
}

inline Summary prepare_kitti_depth(const KittiDepthOptions& o, const Progress& progress = {}) {
  Summary s;
  std::map<std::string, io::KittiRawDrive> drives;
  for (const io::KittiRawDrive& d : io::find_kitti_raw_drives(o.raw)) drives[d.id] = d;
  std::ifstream f(o.files);
  if (!f) throw std::runtime_error("cannot open '" + o.files + "' for reading");
  std::vector<std::pair<KittiFrameRef, std::string>> refs;
  std::string line;
  for (int lineno = 1; std::getline(f, line); ++lineno) {
    if (io::detail::trim(line).empty()) continue;
    const KittiFrameRef r = parse_frame_ref(line, "'" + o.files + "' line " + std::to_string(lineno) + ": ");
    if (!drives.count(r.drive_id))
      throw std::runtime_error("'" + o.files + "' line " + std::to_string(lineno) + ": drive " + r.drive_id + " is not under '" + o.raw + "'");
    refs.push_back({r, io::detail::trim(line)});
  }
  // Every calibration file is read before anything is written.
  std::map<std::string, std::pair<io::KittiCameraCalib, io::KittiVeloToCam>> calib;  // by calib_dir and camera
  auto key_of = [&](const KittiFrameRef& r) { return drives.at(r.drive_id).calib_dir + "#" + std::to_string(r.camera); };
  for (const auto& [r, text] : refs)
    if (!calib.count(key_of(r))) {
      const io::KittiRawDrive& d = drives.at(r.drive_id);
      calib.emplace(key_of(r), std::make_pair(io::kitti_camera_calib(io::read_kitti_calib(d.cam_to_cam_path()), r.camera),
                                              io::kitti_velo_to_cam(io::read_kitti_calib(d.velo_to_cam_path()))));
    }
  check_output(o.output, o.force);
  std::string listing;
  for (std::size_t i = 0; i < refs.size(); ++i) {
    const KittiFrameRef& r = refs[i].first;
    const io::KittiRawDrive& d = drives.at(r.drive_id);
    const auto& [cam, velo] = calib.at(key_of(r));
    const Tensor<float, 2> depth = io::velodyne_depth_map(io::read_velodyne(d.velodyne_path(r.frame)), velo, cam, o.depth_pixels);
    char name[32];
    std::snprintf(name, sizeof name, "%06zu.npy", i);
    const std::string out = (fs::path(o.output) / name).string();
    io::write_npy(out, depth);
    s.bytes += file_size_or_0(out);
    listing += std::string(name) + " " + d.name + "/image_0" + std::to_string(r.camera) + "/data/" + r.frame + "\n";
    ++s.depth_maps;
    if (progress) progress(static_cast<long long>(i + 1), static_cast<long long>(refs.size()), r.drive_id);
  }
  io::detail::write_text((fs::path(o.output) / "files.txt").string(), listing, "prepare_kitti_depth");
  return s;
}

// ------------------------------------------------------------------------------------------------
// Cityscapes

struct CityscapesOptions {
  std::string root, output;
  ImageOptions image;
  Index crop_bottom = 256;  ///< rows removed at the bottom (the ego vehicle): 1024 -> 768, SfMLearner's 3/4
  std::vector<std::string> train_splits{"train"}, val_splits{"val"};
  Index min_frames = 3;
  bool force = false;
};

inline Summary prepare_cityscapes(const CityscapesOptions& o, const Progress& progress = {}) {
  Summary s;
  struct Job {
    io::CityscapesSequence seq;
    bool val;
    Eigen::Matrix3d K;
  };
  std::vector<Job> jobs;
  long long total = 0;
  for (const auto* splits : {&o.train_splits, &o.val_splits})
    for (const std::string& sp : *splits) {
      const std::vector<io::CityscapesSequence> seqs = io::find_cityscapes_sequences(o.root, sp);
      if (seqs.empty())
        s.notes.push_back("no frames in '" + (fs::path(o.root) / "leftImg8bit_sequence" / sp).string() + "'");
      for (const io::CityscapesSequence& q : seqs) {
        if (static_cast<Index>(q.frames.size()) < o.min_frames) {
          ++s.skipped_short;
          continue;
        }
        total += static_cast<long long>(q.frames.size());
        jobs.push_back({q, splits == &o.val_splits, io::read_cityscapes_camera(io::find_cityscapes_camera(o.root, q))});
      }
    }
  if (jobs.empty()) throw std::runtime_error("no sequences of at least " + std::to_string(o.min_frames) + " frames under '" + o.root + "'");
  if (s.skipped_short) s.notes.push_back(std::to_string(s.skipped_short) + " sequences shorter than --min-frames skipped");
  check_output(o.output, o.force);
  const io::KittiVisLayout layout(o.output);
  long long done = 0;
  for (const Job& j : jobs) {
    const Eigen::Matrix3d& K = j.K;
    const std::string scene = j.seq.name();
    reset_scene(layout, scene);
    fs::create_directories(layout.dir("image", scene));
    Eigen::Matrix3d K_out;
    for (std::size_t i = 0; i < j.seq.frames.size(); ++i) {
      const std::string& src = j.seq.frames[i].path;
      const Tensor<float, 3> img = io::read_image(src);
      const Index H = img.shape()[1], W = img.shape()[2];
      if (o.crop_bottom < 0 || o.crop_bottom >= H)
        throw std::invalid_argument("--crop-bottom " + std::to_string(o.crop_bottom) + " must be in [0, " + std::to_string(H) +
                                    ") for '" + src + "' (" + std::to_string(W) + " x " + std::to_string(H) + ")");
      const Tensor<float, 3> cropped = crop_image(img, 0, 0, H - o.crop_bottom, W);
      K_out = write_frame(cropped, crop_intrinsics<double>(K, 0.0, 0.0), o.image, layout.image_path(scene, static_cast<Index>(i), o.image.format), s);
      ++s.frames;
      if (progress) progress(++done, total, scene);
    }
    io::write_intrinsics(layout.intrinsics_path(scene), K_out);
    (j.val ? s.val : s.train).push_back(scene);
    ++s.scenes;
  }
  write_lists(layout, s);
  return s;
}

// ------------------------------------------------------------------------------------------------
// Synthetic scenes as a KITTI raw tree

struct SyntheticRawOptions {
  std::string output;
  synthetic::SceneConfig scene;  ///< its seed is the dataset seed: scene i uses scene_seed(seed, i), as insta_dm_synth
  Index num_scenes = 2;
  synthetic::KittiRawExportOptions exporter;  ///< drive numbers 1..num_scenes
  bool force = false;
};

inline Summary prepare_synthetic_raw(const SyntheticRawOptions& o, const Progress& progress = {}) {
  Summary s;
  check_output(o.output, o.force);
  if (o.force)  // the exporter refuses a date folder calibrated for another camera: --force replaces it
    for (const char* f : {"calib_cam_to_cam.txt", "calib_velo_to_cam.txt"}) fs::remove(fs::path(o.output) / o.exporter.date / f);
  const long long total = static_cast<long long>(o.num_scenes) * static_cast<long long>(o.scene.num_frames);
  for (Index i = 0; i < o.num_scenes; ++i) {
    synthetic::SceneConfig c = o.scene;
    c.seed = synthetic::scene_seed(o.scene.seed, i);
    const synthetic::Scene scene = synthetic::make_scene(c);
    synthetic::KittiRawExportOptions e = o.exporter;
    e.drive = static_cast<int>(i + 1);
    const io::KittiRawDrive d = synthetic::write_kitti_raw_drive(o.output, scene, e, [&](Index done, Index) {
      if (progress) progress(static_cast<long long>(i) * o.scene.num_frames + done, total, "drive " + std::to_string(i + 1));
    });
    s.train.push_back(d.name);
    for (const auto& e : fs::recursive_directory_iterator(d.dir))
      if (e.is_regular_file()) s.bytes += static_cast<long long>(e.file_size());
    s.frames += scene.num_frames();
    ++s.scenes;
  }
  return s;
}

}  // namespace insta_dm::prepare
