// insta_dm/synthetic/kitti_raw_export.hpp: a synthetic scene written as a drive of the KITTI raw
// dataset (io/kitti_raw.hpp), so that the preparation of real data can be run, and checked, on
// scenes whose ground truth is exact.
//
//   RAW/DATE/calib_cam_to_cam.txt, calib_velo_to_cam.txt        KITTI's syntax, numbers as %.16e
//   RAW/DATE/DATE_drive_NNNN_sync/image_02/data/%010d.png        the rendered frames (camera 2)
//   RAW/DATE/DATE_drive_NNNN_sync/velodyne_points/data/%010d.bin velodyne-like points
//   RAW/DATE/DATE_drive_NNNN_sync/oxts/data/%010d.txt            speeds from the trajectory
//
// The rendered camera is camera 2. Its calibration: P_rect_02 = K [I | t02] (K = scene.K, t02 the
// offset of camera 2 from the rectified camera 0, as in KITTI), R_rect_00 and the velodyne-to-camera
// [R | T] of KittiRawExportOptions. The velodyne points are the surface points seen at the
// pixel centres of a grid (every `velodyne_stride`-th pixel), at the rendered depth, carried into
// the velodyne frame through the inverse of that calibration: io::velodyne_depth_map of a scan
// gives back the rendered depth at those pixels (to float32 rounding of the stored points). The
// OXTS packets hold vf, vl, vu (0-based fields 8-10): the camera's displacement to the next frame (the last
// frame: from the previous one) in its own frame times 10 Hz, as KITTI's vehicle axes (forward = z,
// left = -x, up = -y of the camera); the other fields are 0.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "../io/image.hpp"
#include "../io/kitti_raw.hpp"
#include "../io/npy.hpp"
#include "render.hpp"
#include "scene.hpp"

namespace insta_dm::synthetic {

struct KittiRawExportOptions {
  std::string date = "2000_01_01";  ///< the date folder, YYYY_MM_DD
  int drive = 1;                     ///< NNNN of DATE_drive_NNNN_sync, 0..9999
  RenderOptions render;
  Index velodyne_stride = 2;         ///< a point at every n-th pixel centre, in both directions
  double velodyne_range = 120;       ///< no points farther than this (metres; the sky is >= 1000 m)
  /// calib_velo_to_cam: X_cam0 = R X_velo + T. KITTI's axes (velodyne x forward, y left, z up) and
  /// about KITTI's offsets, with a small extra rotation so that no entry is trivially 0 or 1.
  Eigen::Matrix3d velo_R = (Eigen::Matrix3d() << 0, -1, 0, 0, 0, -1, 1, 0, 0).finished() *
                           Eigen::AngleAxisd(0.01, Eigen::Vector3d(0.3, 0.5, 0.8).normalized()).toRotationMatrix();
  Eigen::Vector3d velo_T{-4.07e-3, -7.63e-2, -2.72e-1};
  Eigen::Matrix3d R_rect_00 = Eigen::AngleAxisd(0.0098, Eigen::Vector3d(0.4, -0.7, 0.6).normalized()).toRotationMatrix();
  Eigen::Vector3d t02{5.95e-2, -3.0e-4, 2.75e-3};  ///< camera 2 in rectified camera 0, metres
};

namespace detail {

inline std::string kitti_numbers(const double* v, int n) {
  std::string s;
  char buf[40];
  for (int i = 0; i < n; ++i) {
    std::snprintf(buf, sizeof buf, "%.16e", v[i]);
    s += (i ? " " : "") + std::string(buf);
  }
  return s;
}

template <class M>
std::string kitti_matrix(const M& m) {  // row-major
  std::vector<double> v;
  for (Index i = 0; i < m.rows(); ++i)
    for (Index j = 0; j < m.cols(); ++j) v.push_back(m(i, j));
  return kitti_numbers(v.data(), static_cast<int>(v.size()));
}

}  // namespace detail

/// The text of calib_cam_to_cam.txt for camera 2 = a camera with intrinsics K and image size
/// width x height (cameras 0, 1, 3 get the same K, placed at KITTI's offsets).
inline std::string kitti_cam_to_cam_text(const Eigen::Matrix3d& K, Index width, Index height, const KittiRawExportOptions& o) {
  std::string s = "calib_time: 01-Jan-2000 00:00:00\ncorner_dist: 9.950000e-02\n";
  const double offsets[4][3] = {{0, 0, 0}, {-0.537, 0, 0}, {o.t02.x(), o.t02.y(), o.t02.z()}, {-0.473, 0.002, 0.0033}};
  for (int c = 0; c < 4; ++c) {
    char id[4];
    std::snprintf(id, sizeof id, "%02d", c);
    const double size[2] = {static_cast<double>(width), static_cast<double>(height)};
    const double D[5] = {0, 0, 0, 0, 0};
    const Eigen::Vector3d t(offsets[c][0], offsets[c][1], offsets[c][2]);
    Eigen::Matrix<double, 3, 4> P;
    P.leftCols<3>() = K;
    P.col(3) = K * t;
    s += std::string("S_") + id + ": " + detail::kitti_numbers(size, 2) + "\n";
    s += std::string("K_") + id + ": " + detail::kitti_matrix(K) + "\n";
    s += std::string("D_") + id + ": " + detail::kitti_numbers(D, 5) + "\n";
    s += std::string("R_") + id + ": " + detail::kitti_matrix(Eigen::Matrix3d::Identity()) + "\n";
    s += std::string("T_") + id + ": " + detail::kitti_matrix(t.transpose()) + "\n";
    s += std::string("S_rect_") + id + ": " + detail::kitti_numbers(size, 2) + "\n";
    s += std::string("R_rect_") + id + ": " + detail::kitti_matrix(c == 0 ? o.R_rect_00 : Eigen::Matrix3d::Identity()) + "\n";
    s += std::string("P_rect_") + id + ": " + detail::kitti_matrix(P) + "\n";
  }
  return s;
}

inline std::string kitti_velo_to_cam_text(const KittiRawExportOptions& o) {
  return "calib_time: 01-Jan-2000 00:00:00\nR: " + detail::kitti_matrix(o.velo_R) + "\nT: " +
         detail::kitti_matrix(o.velo_T.transpose()) + "\ndelta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n";
}

/// "%010d"
inline std::string kitti_raw_frame_name(Index i) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%010lld", static_cast<long long>(i));
  return buf;
}

/// Called after each frame: (frames done, frames total).
using KittiRawProgress = std::function<void(Index, Index)>;

/// Writes `scene` as RAW/DATE/DATE_drive_NNNN_sync (see the file comment) and returns the drive.
/// The calibration files of the date folder are written when missing; when present they must be
/// the ones this scene would write (std::invalid_argument otherwise: one date folder, one camera).
inline io::KittiRawDrive write_kitti_raw_drive(const std::string& raw_root, const Scene& scene, const KittiRawExportOptions& o = {},
                                               const KittiRawProgress& progress = {}) {
  namespace fs = std::filesystem;
  const char* fn = "write_kitti_raw_drive";
  scene.validate(fn);
  if (o.drive < 0 || o.drive > 9999) insta_dm::detail::fail(fn, "argument 'options.drive' must be in [0, 9999], got " + std::to_string(o.drive));
  if (o.date.size() != 10 || io::kitti_drive_id(o.date + "_drive_0000") != o.date + "_drive_0000")
    insta_dm::detail::fail(fn, "argument 'options.date' must be YYYY_MM_DD, got '" + o.date + "'");
  if (o.velodyne_stride < 1)
    insta_dm::detail::fail(fn, "argument 'options.velodyne_stride' must be >= 1, got " + std::to_string(o.velodyne_stride));
  const Index H = scene.height, W = scene.width, F = scene.num_frames();
  const fs::path date_dir = fs::path(raw_root) / o.date;
  char drive[64];
  std::snprintf(drive, sizeof drive, "%s_drive_%04d_sync", o.date.c_str(), o.drive);
  const fs::path dir = date_dir / drive;
  for (const char* sub : {"image_02/data", "velodyne_points/data", "oxts/data"}) fs::create_directories(dir / sub);

  const std::string cam_text = kitti_cam_to_cam_text(scene.K, W, H, o), velo_text = kitti_velo_to_cam_text(o);
  for (const auto& [name, text] : {std::pair<std::string, std::string>{"calib_cam_to_cam.txt", cam_text}, {"calib_velo_to_cam.txt", velo_text}}) {
    const std::string p = (date_dir / name).string();
    if (fs::exists(p)) {
      if (io::detail::read_file_bytes(p, fn) != text)
        insta_dm::detail::fail(fn, "'" + p + "' exists with another calibration (another image size or K): use another options.date");
    } else {
      io::detail::write_file_bytes(p, text, fn);
    }
  }

  // Camera 2 -> rectified camera 0 -> camera 0 -> velodyne.
  const Eigen::Matrix3d Kinv = intrinsics_inverse(scene.K);
  const Eigen::Matrix3d R_cam2_to_velo = o.velo_R.transpose() * o.R_rect_00.transpose();
  const Eigen::Vector3d t_cam2_to_velo = -o.velo_R.transpose() * (o.R_rect_00.transpose() * o.t02 + o.velo_T);

  Tensor<float, 3> image({3, H, W});
  Tensor<float, 2> depth({H, W});
  for (Index t = 0; t < F; ++t) {
    const std::string frame = kitti_raw_frame_name(t);
    render_frame<float>(scene, t, FrameOutputs<float>{image.view(), depth.view(), {}, {}}, o.render);
    io::write_image((dir / "image_02/data" / (frame + ".png")).string(), image);
    io::VelodyneScan scan;
    for (Index v = 0; v < H; v += o.velodyne_stride)
      for (Index u = 0; u < W; u += o.velodyne_stride) {
        const double Z = static_cast<double>(depth(v, u));
        if (!(Z > 0 && Z <= o.velodyne_range)) continue;
        const Eigen::Vector3d X = R_cam2_to_velo * (Z * (Kinv * Eigen::Vector3d(double(u), double(v), 1.0))) + t_cam2_to_velo;
        const float grey = (image(0, v, u) + image(1, v, u) + image(2, v, u)) / 3.0f;
        scan.data.insert(scan.data.end(), {static_cast<float>(X.x()), static_cast<float>(X.y()), static_cast<float>(X.z()), grey});
      }
    io::write_velodyne((dir / "velodyne_points/data" / (frame + ".bin")).string(), scan);
    // Speed: displacement to the next frame in this camera's frame, x 10 Hz.
    const Index a = t + 1 < F ? t : std::max<Index>(t - 1, 0), b = t + 1 < F ? t + 1 : t;
    const RigidTransform& ca = scene.camera_to_world[static_cast<std::size_t>(a)];
    const Eigen::Vector3d d = ca.R.transpose() * (scene.camera_to_world[static_cast<std::size_t>(b)].t - ca.t) * 10.0;
    double fields[30] = {};
    fields[8] = d.z();
    fields[9] = -d.x();
    fields[10] = -d.y();
    io::detail::write_file_bytes((dir / "oxts/data" / (frame + ".txt")).string(), detail::kitti_numbers(fields, 30) + "\n", fn);
    if (progress) progress(t + 1, F);
  }
  io::KittiRawDrive k;
  k.name = drive;
  k.id = k.name.substr(0, k.name.size() - 5);
  k.dir = dir.string();
  k.calib_dir = date_dir.string();
  return k;
}

}  // namespace insta_dm::synthetic
