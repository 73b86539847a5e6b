// insta_dm/io/kitti_raw.hpp: the KITTI raw dataset as distributed (Geiger et al., "Vision meets
// robotics"), read as it is on disk, and the ground-truth depth of the Eigen protocol.
//
//   RAW/DATE/calib_cam_to_cam.txt                  S_rect_0c, R_rect_00, P_rect_0c, ... ("key: v1 v2 ...")
//   RAW/DATE/calib_velo_to_cam.txt                 R (3x3, row-major), T (3): X_cam0 = R X_velo + T
//   RAW/DATE/DATE_drive_NNNN_sync/image_02/data/%010d.png     left colour camera (image_03: right)
//   RAW/DATE/DATE_drive_NNNN_sync/velodyne_points/data/%010d.bin  float32 x, y, z, reflectance
//   RAW/DATE/DATE_drive_NNNN_sync/oxts/data/%010d.txt         30 numbers: lat lon alt roll pitch yaw
//                                                             vn ve vf vl vu ... (vf: forward, vl:
//                                                             leftward speed in m/s: the 9th and 10th numbers)
//
// Errors: a malformed file throws FormatError (io/npy.hpp) naming the file and, for text files, the
// line; a missing file std::runtime_error naming it.
//
// Depth (velodyne_depth_map): X_img = P_rect_0c R_rect_00 [R | T] X_velo, as monodepth2's and
// SfMLearner's generate_depth_map compose it; the depth is X_img's third component, the Z of the
// point in the rectified camera c. KittiDepthPixels says which pixel a point lands in:
//   nearest    our convention (docs/conventions.md, "Camera frame and pixel grid": P_rect is taken
//              to give 0-based pixel coordinates with centres at integers): the point at (u, v)
//              goes to column floor(u + 1/2), row floor(v + 1/2); points with Z > 0 only.
//   reference  generate_depth_map exactly: velodyne x >= 0, column round(u) - 1, row round(v) - 1
//              (numpy's round, half to even; the -1 "to get the same value as KITTI's MATLAB code",
//              i.e. one pixel left of and above the pixel the point projects into under our
//              convention), the smallest third component per pixel even when negative, then
//              negative depths set to 0. For comparisons with published Eigen-split numbers.
// Both keep the nearest point of each pixel; pixels without a point are 0.
#pragma once

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <regex>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "../camera.hpp"
#include "../detail/check.hpp"
#include "../tensor.hpp"
#include "npy.hpp"

namespace insta_dm::io {

// ------------------------------------------------------------------------------------------------
// Calibration files

/// One "key: values" line of a KITTI calibration file.
struct KittiCalibEntry {
  std::string key;
  std::string text;             ///< everything after the colon, trimmed
  std::vector<double> numbers;  ///< the values when every token is a number (else empty)
  bool numeric = false;         ///< false for e.g. "calib_time: 09-Jan-2012 13:57:47"
  int line = 0;                 ///< 1-based
};

/// A parsed calibration file (calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt).
struct KittiCalibFile {
  std::string path;
  std::vector<KittiCalibEntry> entries;

  const KittiCalibEntry* find(const std::string& key) const {
    for (const KittiCalibEntry& e : entries)
      if (e.key == key) return &e;
    return nullptr;
  }
  bool has(const std::string& key) const { return find(key) != nullptr; }

  /// The `count` finite numbers of `key`; FormatError naming the file (and line) otherwise.
  std::vector<double> numbers(const std::string& key, std::size_t count) const {
    const KittiCalibEntry* e = find(key);
    if (!e) throw FormatError("KITTI calibration '" + path + "': no entry '" + key + "'");
    const std::string where = "KITTI calibration '" + path + "' line " + std::to_string(e->line) + ": '" + key + "' ";
    if (!e->numeric) throw FormatError(where + "must hold numbers, got '" + e->text + "'");
    if (e->numbers.size() != count)
      throw FormatError(where + "must hold " + std::to_string(count) + " numbers, got " + std::to_string(e->numbers.size()));
    for (double v : e->numbers)
      if (!std::isfinite(v)) throw FormatError(where + "holds a non-finite number");
    return e->numbers;
  }
};

namespace detail {

inline std::string trim(const std::string& s) {
  std::size_t a = 0, b = s.size();
  while (a < b && std::isspace(static_cast<unsigned char>(s[a]))) ++a;
  while (b > a && std::isspace(static_cast<unsigned char>(s[b - 1]))) --b;
  return s.substr(a, b - a);
}

/// All whitespace-separated tokens as numbers; false when one is not a number (strtod, whole token).
inline bool all_numbers(const std::string& text, std::vector<double>& out) {
  std::istringstream is(text);
  std::string tok;
  out.clear();
  while (is >> tok) {
    char* end = nullptr;
    const double v = std::strtod(tok.c_str(), &end);
    if (end == tok.c_str() || *end != '\0') {
      out.clear();
      return false;
    }
    out.push_back(v);
  }
  return true;
}

}  // namespace detail

/// Parses the text of a KITTI calibration file: one "key: v1 v2 ..." per line (blank lines
/// skipped, CR LF accepted). `name` is used in messages. FormatError for a line without ':', an
/// empty key or a key given twice, naming the file and the line.
inline KittiCalibFile parse_kitti_calib(const std::string& text, const std::string& name) {
  KittiCalibFile f;
  f.path = name;
  std::istringstream is(text);
  std::string line;
  for (int lineno = 1; std::getline(is, line); ++lineno) {
    if (detail::trim(line).empty()) continue;
    const std::size_t colon = line.find(':');
    const std::string where = "KITTI calibration '" + name + "' line " + std::to_string(lineno) + ": ";
    if (colon == std::string::npos) throw FormatError(where + "expected 'key: values', found no ':'");
    KittiCalibEntry e;
    e.key = detail::trim(line.substr(0, colon));
    e.text = detail::trim(line.substr(colon + 1));
    e.line = lineno;
    if (e.key.empty()) throw FormatError(where + "empty key before ':'");
    if (const KittiCalibEntry* prev = f.find(e.key))
      throw FormatError(where + "key '" + e.key + "' given twice (first on line " + std::to_string(prev->line) + ")");
    e.numeric = detail::all_numbers(e.text, e.numbers);
    f.entries.push_back(std::move(e));
  }
  return f;
}

/// Reads and parses a calibration file (parse_kitti_calib).
inline KittiCalibFile read_kitti_calib(const std::string& path) {
  return parse_kitti_calib(detail::read_file_bytes(path, "read_kitti_calib"), path);
}

/// One rectified camera of calib_cam_to_cam.txt.
struct KittiCameraCalib {
  int camera = 2;                                        ///< 0..3 (2: left colour, 3: right colour)
  Index width = 0, height = 0;                           ///< S_rect_0c, the rectified image size
  Eigen::Matrix3d R_rect_00 = Eigen::Matrix3d::Identity();  ///< rectifying rotation of camera 0
  Eigen::Matrix<double, 3, 4> P_rect = Eigen::Matrix<double, 3, 4>::Zero();  ///< P_rect_0c

  /// The intrinsics of the rectified images: the left 3x3 block of P_rect_0c.
  Eigen::Matrix3d K() const { return P_rect.leftCols<3>(); }
};

/// The calibration of camera `camera` (0..3) from a parsed calib_cam_to_cam.txt: S_rect_0c (two
/// positive integers), R_rect_00 (9), P_rect_0c (12, whose left 3x3 block must be a valid K).
inline KittiCameraCalib kitti_camera_calib(const KittiCalibFile& cam_to_cam, int camera) {
  if (camera < 0 || camera > 3)
    insta_dm::detail::fail("kitti_camera_calib", "argument 'camera' must be 0, 1, 2 or 3, got " + std::to_string(camera));
  const std::string c = "0" + std::to_string(camera);
  KittiCameraCalib k;
  k.camera = camera;
  const std::vector<double> S = cam_to_cam.numbers("S_rect_" + c, 2);
  for (double s : S)
    if (!(s >= 1 && s <= 65535 && s == std::floor(s)))
      throw FormatError("KITTI calibration '" + cam_to_cam.path + "' line " + std::to_string(cam_to_cam.find("S_rect_" + c)->line) +
                        ": 'S_rect_" + c + "' must be two positive integers (width height)");
  k.width = static_cast<Index>(S[0]);
  k.height = static_cast<Index>(S[1]);
  const std::vector<double> R = cam_to_cam.numbers("R_rect_00", 9);
  for (int i = 0; i < 9; ++i) k.R_rect_00(i / 3, i % 3) = R[static_cast<std::size_t>(i)];
  const std::vector<double> P = cam_to_cam.numbers("P_rect_" + c, 12);
  for (int i = 0; i < 12; ++i) k.P_rect(i / 4, i % 4) = P[static_cast<std::size_t>(i)];
  try {
    insta_dm::check_intrinsics<double>(k.K(), "kitti_camera_calib", ("P_rect_" + c).c_str());
  } catch (const std::invalid_argument& e) {
    throw FormatError("KITTI calibration '" + cam_to_cam.path + "' line " + std::to_string(cam_to_cam.find("P_rect_" + c)->line) +
                      ": not a rectified projection matrix [K | t]: " + e.what());
  }
  return k;
}

/// calib_velo_to_cam.txt: X_cam0 = R X_velo + T (unrectified camera 0).
struct KittiVeloToCam {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d T = Eigen::Vector3d::Zero();
};

/// R (9 numbers, row-major) and T (3) of a parsed calib_velo_to_cam.txt.
inline KittiVeloToCam kitti_velo_to_cam(const KittiCalibFile& velo_to_cam) {
  KittiVeloToCam v;
  const std::vector<double> R = velo_to_cam.numbers("R", 9), T = velo_to_cam.numbers("T", 3);
  for (int i = 0; i < 9; ++i) v.R(i / 3, i % 3) = R[static_cast<std::size_t>(i)];
  for (int i = 0; i < 3; ++i) v.T(i) = T[static_cast<std::size_t>(i)];
  return v;
}

// ------------------------------------------------------------------------------------------------
// Velodyne scans

/// A velodyne scan: N points of four float32 (x, y, z, reflectance), velodyne frame (x forward,
/// y left, z up), metres.
struct VelodyneScan {
  std::vector<float> data;  ///< 4 N values, point after point
  Index size() const { return static_cast<Index>(data.size() / 4); }
  Eigen::Vector3d point(Index i) const {
    const float* p = data.data() + 4 * i;
    return {static_cast<double>(p[0]), static_cast<double>(p[1]), static_cast<double>(p[2])};
  }
};

/// Parses the bytes of a velodyne .bin (little-endian float32, 16 bytes a point); FormatError
/// naming `name` when the size is not a multiple of 16. Non-finite values are data (the
/// projection skips such points).
inline VelodyneScan parse_velodyne(const unsigned char* bytes, std::size_t size, const std::string& name) {
  if (size % 16 != 0)
    throw FormatError("velodyne scan '" + name + "': " + std::to_string(size) +
                      " bytes is not a whole number of points (16 bytes each: float32 x, y, z, reflectance)");
  VelodyneScan s;
  s.data.resize(size / 4);
  const std::uint32_t probe = 1;
  unsigned char first = 0;
  std::memcpy(&first, &probe, 1);
  for (std::size_t i = 0; i < s.data.size(); ++i) {
    unsigned char b[4];
    std::memcpy(b, bytes + 4 * i, 4);
    if (first == 0) std::swap(b[0], b[3]), std::swap(b[1], b[2]);  // big-endian host
    std::memcpy(&s.data[i], b, 4);
  }
  return s;
}

inline VelodyneScan read_velodyne(const std::string& path) {
  const std::string bytes = detail::read_file_bytes(path, "read_velodyne");
  return parse_velodyne(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size(), path);
}

/// Writes a velodyne .bin (little-endian float32 x, y, z, reflectance per point).
inline void write_velodyne(const std::string& path, const VelodyneScan& scan) {
  if (scan.data.size() % 4 != 0)
    insta_dm::detail::fail("write_velodyne", "argument 'scan' must hold 4 values a point, got " + std::to_string(scan.data.size()));
  std::vector<unsigned char> bytes(scan.data.size() * 4);
  const std::uint32_t probe = 1;
  unsigned char first = 0;
  std::memcpy(&first, &probe, 1);
  for (std::size_t i = 0; i < scan.data.size(); ++i) {
    unsigned char* b = bytes.data() + 4 * i;
    std::memcpy(b, &scan.data[i], 4);
    if (first == 0) std::swap(b[0], b[3]), std::swap(b[1], b[2]);
  }
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  if (!f) throw std::runtime_error("write_velodyne: cannot open '" + path + "' for writing");
  f.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  if (!f) throw std::runtime_error("write_velodyne: error while writing '" + path + "'");
}

// ------------------------------------------------------------------------------------------------
// Ground-truth depth (the Eigen protocol)

enum class KittiDepthPixels { nearest, reference };

inline const char* to_string(KittiDepthPixels p) { return p == KittiDepthPixels::nearest ? "nearest" : "reference"; }

/// P_rect_0c R_rect_00 [R | T]: velodyne points to homogeneous pixel coordinates of camera c.
inline Eigen::Matrix<double, 3, 4> kitti_velo_to_image(const KittiVeloToCam& velo, const KittiCameraCalib& cam) {
  Eigen::Matrix4d Rr = Eigen::Matrix4d::Identity(), V = Eigen::Matrix4d::Identity();
  Rr.topLeftCorner<3, 3>() = cam.R_rect_00;
  V.topLeftCorner<3, 3>() = velo.R;
  V.topRightCorner<3, 1>() = velo.T;
  return cam.P_rect * Rr * V;
}

namespace detail {
inline double round_half_even(double x) {
  double r = std::floor(x + 0.5);
  if (r - x == 0.5 && std::fmod(r, 2.0) != 0.0) r -= 1.0;
  return r;
}
}  // namespace detail

/// The sparse depth map (height, width) of camera `cam` from a velodyne scan: at each pixel the
/// smallest depth of the points landing in it, 0 where none does (see the file comment for
/// `pixels`). The size is S_rect_0c (the full resolution of the rectified images).
inline Tensor<float, 2> velodyne_depth_map(const VelodyneScan& scan, const KittiVeloToCam& velo, const KittiCameraCalib& cam,
                                           KittiDepthPixels pixels = KittiDepthPixels::nearest) {
  const Index H = cam.height, W = cam.width;
  if (H < 1 || W < 1)
    insta_dm::detail::fail("velodyne_depth_map", "argument 'cam' has image size " + std::to_string(W) + " x " + std::to_string(H) +
                                                     ", expected positive S_rect");
  const Eigen::Matrix<double, 3, 4> M = kitti_velo_to_image(velo, cam);
  const bool ref = pixels == KittiDepthPixels::reference;
  std::vector<double> best(static_cast<std::size_t>(H * W), std::numeric_limits<double>::infinity());
  for (Index i = 0; i < scan.size(); ++i) {
    const Eigen::Vector3d X = scan.point(i);
    if (!X.allFinite()) continue;
    if (ref && !(X.x() >= 0)) continue;
    const Eigen::Vector3d p = M.leftCols<3>() * X + M.col(3);
    const double z = p.z();
    if (!ref && !(z > 0)) continue;
    const double u = p.x() / z, v = p.y() / z;
    double col, row;
    if (ref) {
      col = detail::round_half_even(u) - 1.0;
      row = detail::round_half_even(v) - 1.0;
    } else {
      col = std::floor(u + 0.5);
      row = std::floor(v + 0.5);
    }
    if (!(col >= 0 && row >= 0 && col < static_cast<double>(W) && row < static_cast<double>(H))) continue;
    double& b = best[static_cast<std::size_t>(static_cast<Index>(row) * W + static_cast<Index>(col))];
    b = std::min(b, z);
  }
  Tensor<float, 2> depth({H, W});
  for (std::size_t k = 0; k < best.size(); ++k) {
    const double b = best[k];
    // Depths beyond float's range (only from absurd coordinates) are stored as its largest value.
    depth.data()[k] = (std::isinf(b) || b < 0) ? 0.0f : static_cast<float>(std::min(b, double(std::numeric_limits<float>::max())));
  }
  return depth;
}

// ------------------------------------------------------------------------------------------------
// OXTS and the raw tree

/// One OXTS packet (oxts/data/%010d.txt): 30 numbers on one line.
struct KittiOxts {
  std::array<double, 30> fields{};
  double vf() const { return fields[8]; }  ///< forward speed, m/s
  double vl() const { return fields[9]; }  ///< leftward speed, m/s
  double vu() const { return fields[10]; }  ///< upward speed, m/s
  /// The speed over the ground plane of the vehicle, hypot(vf, vl): what static-frame dropping uses.
  double planar_speed() const { return std::hypot(vf(), vl()); }
};

inline KittiOxts parse_kitti_oxts(const std::string& text, const std::string& name) {
  std::vector<double> v;
  if (!detail::all_numbers(text, v)) throw FormatError("OXTS packet '" + name + "' line 1: holds a non-number");
  if (v.size() != 30) throw FormatError("OXTS packet '" + name + "' line 1: holds " + std::to_string(v.size()) + " numbers, expected 30");
  KittiOxts o;
  for (std::size_t i = 0; i < 30; ++i) o.fields[i] = v[i];
  if (!std::isfinite(o.vf()) || !std::isfinite(o.vl()))
    throw FormatError("OXTS packet '" + name + "' line 1: vf or vl (the 9th and 10th numbers) is not finite");
  return o;
}

inline KittiOxts read_kitti_oxts(const std::string& path) {
  return parse_kitti_oxts(detail::read_file_bytes(path, "read_kitti_oxts"), path);
}

/// The "YYYY_MM_DD_drive_NNNN" part of a name or path ("" if it has none): how split files and
/// Eigen test lists (SfMLearner's test_scenes_eigen.txt, monodepth2's and SfMLearner's
/// test_files) name drives.
inline std::string kitti_drive_id(const std::string& text) {
  static const std::regex re("[0-9]{4}_[0-9]{2}_[0-9]{2}_drive_[0-9]{4}");
  std::smatch m;
  return std::regex_search(text, m, re) ? m.str(0) : std::string();
}

/// One synchronised drive of the raw tree.
struct KittiRawDrive {
  std::string id;         ///< "2011_09_26_drive_0001"
  std::string name;       ///< the folder name, "2011_09_26_drive_0001_sync"
  std::string dir;        ///< RAW/DATE/NAME
  std::string calib_dir;  ///< RAW/DATE

  std::string image_dir(int camera) const { return join(dir, "image_0" + std::to_string(camera), "data"); }
  std::string velodyne_path(const std::string& frame) const { return join(dir, "velodyne_points", "data") + "/" + frame + ".bin"; }
  std::string oxts_path(const std::string& frame) const { return join(dir, "oxts", "data") + "/" + frame + ".txt"; }
  std::string cam_to_cam_path() const { return (std::filesystem::path(calib_dir) / "calib_cam_to_cam.txt").string(); }
  std::string velo_to_cam_path() const { return (std::filesystem::path(calib_dir) / "calib_velo_to_cam.txt").string(); }

  /// The frame names (file stems, "0000000000", ...) of camera `camera`'s images, sorted; empty
  /// when the camera's folder is missing.
  std::vector<std::string> frames(int camera) const {
    std::vector<std::string> out;
    std::error_code ec;
    const std::string d = image_dir(camera);
    if (!std::filesystem::is_directory(d, ec)) return out;
    for (const auto& e : std::filesystem::directory_iterator(d)) {
      if (!e.is_regular_file()) continue;
      std::string ext = e.path().extension().string();
      std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
      if (ext == ".png" || ext == ".jpg" || ext == ".jpeg") out.push_back(e.path().stem().string());
    }
    std::sort(out.begin(), out.end());
    return out;
  }
  /// The image of a frame (.png, or .jpg as some re-encoded copies have it).
  std::string image_path(int camera, const std::string& frame) const {
    const std::string base = image_dir(camera) + "/" + frame;
    for (const char* ext : {".png", ".jpg", ".jpeg"})
      if (std::filesystem::is_regular_file(base + ext)) return base + ext;
    return base + ".png";
  }

 private:
  static std::string join(const std::string& a, const std::string& b, const std::string& c) {
    return (std::filesystem::path(a) / b / c).string();
  }
};

/// The drives under a raw root: RAW/DATE/DATE_drive_NNNN_sync folders (DATE = YYYY_MM_DD), sorted
/// by name. std::runtime_error when `root` is not a folder.
inline std::vector<KittiRawDrive> find_kitti_raw_drives(const std::string& root) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(root, ec)) throw std::runtime_error("find_kitti_raw_drives: '" + root + "' is not a folder");
  static const std::regex date_re("[0-9]{4}_[0-9]{2}_[0-9]{2}");
  std::vector<KittiRawDrive> out;
  for (const auto& d : fs::directory_iterator(root)) {
    if (!d.is_directory() || !std::regex_match(d.path().filename().string(), date_re)) continue;
    const std::string date = d.path().filename().string();
    const std::regex drive_re(date + "_drive_[0-9]{4}_sync");
    for (const auto& e : fs::directory_iterator(d.path())) {
      const std::string n = e.path().filename().string();
      if (!e.is_directory() || !std::regex_match(n, drive_re)) continue;
      KittiRawDrive k;
      k.name = n;
      k.id = n.substr(0, n.size() - 5);
      k.dir = e.path().string();
      k.calib_dir = d.path().string();
      out.push_back(k);
    }
  }
  std::sort(out.begin(), out.end(), [](const KittiRawDrive& a, const KittiRawDrive& b) { return a.name < b.name; });
  return out;
}

}  // namespace insta_dm::io
