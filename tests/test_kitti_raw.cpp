// Real data in: KITTI raw calibration, velodyne scans and OXTS packets in the dataset's own syntax,
// the Eigen-protocol depth map against points placed on known planes (both pixel conventions),
// Cityscapes camera files and sequences, the resize filters (known answers, and their agreement
// with scale_intrinsics), and the synthetic scenes exported as a KITTI raw drive.
#include <catch2/catch.hpp>

#include "temp_dir.hpp"

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <vector>


#include <insta_dm/camera.hpp>
#include <insta_dm/io/cityscapes.hpp>
#include <insta_dm/io/image.hpp>
#include <insta_dm/io/kitti_raw.hpp>
#include <insta_dm/resize.hpp>
#include <insta_dm/synthetic/kitti_raw_export.hpp>

using insta_dm::Index;
using insta_dm::Tensor;
namespace io = insta_dm::io;
namespace syn = insta_dm::synthetic;
namespace fs = std::filesystem;
using Catch::Matchers::Contains;

namespace {

struct TempDir : insta_dm::test::TempDir {
  explicit TempDir(const std::string& tag) : insta_dm::test::TempDir("kitti_raw", tag) {}
};

void write_text(const std::string& p, const std::string& text) {
  fs::create_directories(fs::path(p).parent_path());
  std::ofstream f(p, std::ios::trunc | std::ios::binary);
  f << text;
}

// calib_cam_to_cam.txt and calib_velo_to_cam.txt of KITTI raw 2011_09_26, as distributed (the
// entries the depth needs, with the file's other kinds of lines: calib_time, corner_dist, camera 0).
const char* const kCamToCam =
    "calib_time: 09-Jan-2012 13:57:47\n"
    "corner_dist: 9.950000e-02\n"
    "S_00: 1.392000e+03 5.120000e+02\n"
    "K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00\n"
    "D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02\n"
    "R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00\n"
    "T_00: 2.573699e-16 -1.059758e-16 1.614870e-16\n"
    "S_rect_00: 1.242000e+03 3.750000e+02\n"
    "R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01\n"
    "P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
    "S_rect_02: 1.242000e+03 3.750000e+02\n"
    "R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01\n"
    "P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n"
    "S_rect_03: 1.242000e+03 3.750000e+02\n"
    "P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n";
const char* const kVeloToCam =
    "calib_time: 15-Mar-2012 11:37:16\r\n"  // some copies have CR LF line ends
    "R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02\r\n"
    "T: -4.069766e-03 -7.631618e-02 -2.717806e-01\r\n"
    "delta_f: 0.000000e+00 0.000000e+00\r\n"
    "delta_c: 0.000000e+00 0.000000e+00\r\n";

}  // namespace

TEST_CASE("KITTI calibration files parse in the dataset's syntax", "[kitti_raw]") {
  const io::KittiCalibFile cam = io::parse_kitti_calib(kCamToCam, "calib_cam_to_cam.txt");
  REQUIRE(cam.entries.size() == 15);
  const io::KittiCalibEntry* t = cam.find("calib_time");
  REQUIRE(t != nullptr);
  CHECK_FALSE(t->numeric);
  CHECK(t->text == "09-Jan-2012 13:57:47");  // split at the first ':' only
  const io::KittiCameraCalib c2 = io::kitti_camera_calib(cam, 2);
  CHECK(c2.width == 1242);
  CHECK(c2.height == 375);
  CHECK(c2.P_rect(0, 3) == 4.485728e+01);
  CHECK(c2.R_rect_00(1, 0) == -9.869795e-03);
  const Eigen::Matrix3d K = c2.K();
  CHECK(K(0, 0) == 7.215377e+02);
  CHECK(K(0, 2) == 6.095593e+02);
  CHECK(K(1, 2) == 1.728540e+02);
  CHECK(io::kitti_camera_calib(cam, 3).P_rect(0, 3) == -3.395242e+02);

  const io::KittiVeloToCam v = io::kitti_velo_to_cam(io::parse_kitti_calib(kVeloToCam, "calib_velo_to_cam.txt"));
  CHECK(v.R(0, 1) == -9.999714e-01);
  CHECK(v.R(2, 0) == 9.998621e-01);
  CHECK(v.T(2) == -2.717806e-01);

  TempDir dir("calib");
  write_text(dir.file("calib_cam_to_cam.txt"), kCamToCam);
  CHECK(io::read_kitti_calib(dir.file("calib_cam_to_cam.txt")).entries.size() == 15);
  CHECK_THROWS_WITH(io::read_kitti_calib(dir.file("missing.txt")), Contains("missing.txt"));
}

TEST_CASE("KITTI calibration errors name the file and the line", "[kitti_raw]") {
  CHECK_THROWS_AS(io::parse_kitti_calib("a: 1\nno colon here\n", "c.txt"), io::FormatError);
  CHECK_THROWS_WITH(io::parse_kitti_calib("a: 1\n\nno colon here\n", "c.txt"), Contains("'c.txt' line 3") && Contains("no ':'"));
  CHECK_THROWS_WITH(io::parse_kitti_calib("a: 1\na: 2\n", "c.txt"), Contains("line 2") && Contains("twice"));
  CHECK_THROWS_WITH(io::parse_kitti_calib(": 1\n", "c.txt"), Contains("line 1") && Contains("empty key"));

  std::string text = kCamToCam;
  const std::string full = "2.745884e-03\n";
  text.replace(text.find(full), full.size(), "\n");  // P_rect_02 with 11 numbers, on line 13
  const io::KittiCalibFile f = io::parse_kitti_calib(text, "calib_cam_to_cam.txt");
  CHECK_THROWS_WITH(io::kitti_camera_calib(f, 2),
                    Contains("'calib_cam_to_cam.txt' line 13") && Contains("P_rect_02") && Contains("12 numbers, got 11"));
  CHECK_NOTHROW(io::kitti_camera_calib(f, 3));
  CHECK_THROWS_WITH(io::kitti_camera_calib(f, 1), Contains("no entry 'S_rect_01'"));
  CHECK_THROWS_AS(io::kitti_camera_calib(f, 4), std::invalid_argument);
  CHECK_THROWS_WITH(f.numbers("calib_time", 2), Contains("line 1") && Contains("must hold numbers"));
  CHECK_THROWS_WITH(io::kitti_camera_calib(io::parse_kitti_calib("S_rect_02: 1242.5 375\nR_rect_00: 1 0 0 0 1 0 0 0 1\n", "c.txt"), 2),
                    Contains("line 1") && Contains("positive integers"));
  CHECK_THROWS_WITH(io::kitti_camera_calib(io::parse_kitti_calib("S_rect_02: 8 4\nR_rect_00: 1 0 0 0 1 0 0 0 1\n"
                                                                 "P_rect_02: -1 0 1 0 0 1 1 0 0 0 1 0\n",
                                                                 "c.txt"),
                                           2),
                    Contains("line 3") && Contains("focal length"));
  CHECK_THROWS_WITH(io::kitti_velo_to_cam(io::parse_kitti_calib("R: 1 0 0 0 1 0 0 0 1\nT: 0 nan 0\n", "v.txt")),
                    Contains("'v.txt' line 2") && Contains("non-finite"));
}

TEST_CASE("velodyne scans: float32 x, y, z, r; a size that is not a multiple of 16 is an error", "[kitti_raw]") {
  TempDir dir("velo");
  io::VelodyneScan s;
  s.data = {1.5f, -2.25f, 0.125f, 0.5f, 10.0f, 0.0f, -1.73f, 0.0f};
  io::write_velodyne(dir.file("a.bin"), s);
  CHECK(fs::file_size(dir.file("a.bin")) == 32);
  std::ifstream f(dir.file("a.bin"), std::ios::binary);
  unsigned char b[4];
  f.read(reinterpret_cast<char*>(b), 4);
  CHECK((b[0] == 0x00 && b[1] == 0x00 && b[2] == 0xc0 && b[3] == 0x3f));  // 1.5f little-endian
  const io::VelodyneScan r = io::read_velodyne(dir.file("a.bin"));
  CHECK(r.data == s.data);
  CHECK(r.size() == 2);
  CHECK(r.point(1) == Eigen::Vector3d(10.0, 0.0, static_cast<double>(-1.73f)));
  write_text(dir.file("bad.bin"), std::string(17, 'x'));
  CHECK_THROWS_AS(io::read_velodyne(dir.file("bad.bin")), io::FormatError);
  CHECK_THROWS_WITH(io::read_velodyne(dir.file("bad.bin")), Contains("bad.bin") && Contains("17 bytes"));
  write_text(dir.file("empty.bin"), "");
  CHECK(io::read_velodyne(dir.file("empty.bin")).size() == 0);
  CHECK_THROWS_WITH(io::read_velodyne(dir.file("none.bin")), Contains("none.bin"));
}

namespace {

// Points placed on planes of the velodyne frame, each at the exact centre of a chosen pixel:
// X = A^-1 (z (u, v, 1) - b) with [A | b] = P_rect_02 R_rect_00 [R | T] and z from the plane.
struct PlacedPoint {
  Index u, v;
  double z;  // the depth (third component) the point has, computed in double
};

Eigen::Vector3d place(const Eigen::Matrix<double, 3, 4>& M, double u, double v, double z) {
  return M.leftCols<3>().inverse() * (z * Eigen::Vector3d(u, v, 1.0) - M.col(3));
}

// The depth z at which pixel (u, v)'s ray meets the velodyne-frame plane n . X = d.
double plane_depth(const Eigen::Matrix<double, 3, 4>& M, double u, double v, const Eigen::Vector3d& n, double d) {
  const Eigen::Matrix3d Ai = M.leftCols<3>().inverse();
  return (d + n.dot(Ai * M.col(3))) / n.dot(Ai * Eigen::Vector3d(u, v, 1.0));
}

}  // namespace

TEST_CASE("velodyne depth map: exact on known planes, nearest point per pixel, in front and inside only", "[kitti_raw]") {
  const io::KittiCameraCalib cam = io::kitti_camera_calib(io::parse_kitti_calib(kCamToCam, "cam"), 2);
  const io::KittiVeloToCam velo = io::kitti_velo_to_cam(io::parse_kitti_calib(kVeloToCam, "velo"));
  const Eigen::Matrix<double, 3, 4> M = io::kitti_velo_to_image(velo, cam);
  const Index W = cam.width, H = cam.height;

  io::VelodyneScan scan;
  std::map<std::pair<Index, Index>, double> expected;  // (v, u) -> depth of the nearest point
  auto add = [&](const Eigen::Vector3d& X) {
    scan.data.insert(scan.data.end(), {static_cast<float>(X.x()), static_cast<float>(X.y()), static_cast<float>(X.z()), 0.5f});
  };
  auto add_on_plane = [&](Index u, Index v, const Eigen::Vector3d& n, double d) {
    const double z = plane_depth(M, double(u), double(v), n, d);
    const Eigen::Vector3d X = place(M, double(u), double(v), z);
    REQUIRE(std::abs(n.dot(X) - d) < 1e-9);  // on the plane
    add(X);
    auto [it, fresh] = expected.insert({{v, u}, z});
    if (!fresh) it->second = std::min(it->second, z);
  };
  const Eigen::Vector3d wall_n(1, 0, 0), ground_n(0, 0, 1);
  for (Index v = 20; v < 160; v += 7)
    for (Index u = 3; u < W; u += 11) add_on_plane(u, v, wall_n, 25.0);  // a wall 25 m ahead: x_velo = 25
  for (Index v = 200; v < H; v += 5)
    for (Index u = 0; u < W; u += 13) add_on_plane(u, v, ground_n, -1.73);  // the road, 1.73 m below the sensor
  for (Index v = 20; v < 160; v += 7)
    for (Index u = 3; u < 300; u += 11) add_on_plane(u, v, wall_n, 9.0);  // a nearer box in front of part of the wall
  add_on_plane(W - 1, H - 1, ground_n, -1.73);                            // the last pixel
  // The edges of pixel (0, 0) and (W-1, .): a point 0.49 px left of column 0's centre lands in it,
  // one 0.51 px right of the last centre does not (nor anything further out).
  {
    const double z = 15.0;
    add(place(M, -0.49, 180.0, z));
    expected[{180, 0}] = z;
    add(place(M, double(W - 1) + 0.51, 181.0, z));
    add(place(M, -3.0, 182.0, z));
    add(place(M, 100.0, double(H) + 2.0, z));
  }
  // Behind the camera: a point whose pixel coordinates fall inside the image.
  const Eigen::Vector3d behind = place(M, 700.0, 170.0, -5.0);
  REQUIRE(behind.x() < 0);
  add(behind);

  const Tensor<float, 2> D = io::velodyne_depth_map(scan, velo, cam);
  REQUIRE(D.shape() == std::array<Index, 2>{H, W});
  Index hits = 0, wrong = 0;
  double worst = 0;
  for (Index v = 0; v < H; ++v)
    for (Index u = 0; u < W; ++u) {
      const auto it = expected.find({v, u});
      const double d = D(v, u);
      if (it == expected.end()) {
        wrong += d != 0;
        continue;
      }
      ++hits;
      worst = std::max(worst, std::abs(d - it->second) / it->second);
    }
  CHECK(wrong == 0);
  CHECK(hits == static_cast<Index>(expected.size()));
  CHECK(worst < 2e-6);  // float32 storage of the points (and of the result)
  // (u, v) = (14, 55): the box (x_velo = 9, about 8.7 m from the camera) wins over the wall behind it.
  CHECK(D(55, 14) == Approx(9.0 - 0.27).margin(0.1));
  CHECK(D(55, 311) == Approx(25.0 - 0.27).margin(0.1));  // the wall alone
  CHECK(D(170, 700) == 0.0f);

  SECTION("reference pixels: numpy's round(u) - 1, one pixel left and up, and its negative-depth quirk") {
    // A point just behind the camera plane but in front of the velodyne (x_velo >= 0), in the
    // pixel the reference stores the wall point of (u, v) = (311, 55) in: its min is negative -> 0.
    const Eigen::Vector3d quirk = place(M, 311.0, 55.0, -0.2);
    REQUIRE(quirk.x() >= 0);
    io::VelodyneScan s2 = scan;
    s2.data.insert(s2.data.end(), {float(quirk.x()), float(quirk.y()), float(quirk.z()), 0.f});
    const Tensor<float, 2> R = io::velodyne_depth_map(s2, velo, cam, io::KittiDepthPixels::reference);
    Index shifted = 0, mismatched = 0;
    for (const auto& [vu, z] : expected) {
      const auto [v, u] = vu;
      if (u == 0 || v == 0 || (u == 311 && v == 55)) continue;  // column/row 0 fall out; the quirk pixel
      ++shifted;
      mismatched += R(v - 1, u - 1) != D(v, u);
    }
    CHECK(shifted > 500);
    CHECK(mismatched == 0);
    // (-0.49, 180) rounds to 0 -> column -1: dropped by the reference, kept by ours.
    CHECK(R(179, 0) == 0.0f);
    CHECK(R(54, 310) == 0.0f);  // the reference's quirk: a behind-the-camera point zeroes the pixel
    CHECK(io::velodyne_depth_map(s2, velo, cam)(55, 311) == D(55, 311));  // ours ignores that point
    CHECK(io::detail::round_half_even(2.5) == 2.0);
    CHECK(io::detail::round_half_even(3.5) == 4.0);
    CHECK(io::detail::round_half_even(-0.5) == 0.0);
    CHECK(io::detail::round_half_even(0.49) == 0.0);
    CHECK(std::string(io::to_string(io::KittiDepthPixels::reference)) == "reference");
  }
}

TEST_CASE("OXTS packets: 30 numbers, planar speed from vf and vl", "[kitti_raw]") {
  std::string line;
  for (int i = 0; i < 30; ++i) line += (i ? " " : "") + std::to_string(i == 8 ? 3.0 : (i == 9 ? -4.0 : (i == 10 ? 7.0 : 0.25 * i)));
  const io::KittiOxts o = io::parse_kitti_oxts(line + "\n", "o.txt");
  CHECK(o.vf() == 3.0);
  CHECK(o.vl() == -4.0);
  CHECK(o.vu() == 7.0);
  CHECK(o.planar_speed() == 5.0);
  CHECK_THROWS_WITH(io::parse_kitti_oxts("1 2 3\n", "o.txt"), Contains("'o.txt' line 1") && Contains("3 numbers, expected 30"));
  CHECK_THROWS_WITH(io::parse_kitti_oxts("1 2 x\n", "o.txt"), Contains("non-number"));
}

TEST_CASE("the raw tree: drives found by name, drive ids in split files and Eigen lists", "[kitti_raw]") {
  TempDir dir("tree");
  for (const char* d : {"2011_09_26/2011_09_26_drive_0002_sync/image_02/data", "2011_09_26/2011_09_26_drive_0001_sync/image_02/data",
                        "2011_09_26/2011_09_26_drive_0001_extract", "2011_09_28/2011_09_28_drive_0016_sync", "devkit/x"})
    fs::create_directories(dir.path / d);
  write_text(dir.file("2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000001.png"), "");
  write_text(dir.file("2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000000.png"), "");
  write_text(dir.file("2011_09_26/2011_09_26_drive_0001_sync/image_02/data/timestamps.txt"), "");
  const std::vector<io::KittiRawDrive> drives = io::find_kitti_raw_drives(dir.path.string());
  REQUIRE(drives.size() == 3);
  CHECK(drives[0].name == "2011_09_26_drive_0001_sync");
  CHECK(drives[0].id == "2011_09_26_drive_0001");
  CHECK(drives[2].id == "2011_09_28_drive_0016");
  CHECK(drives[0].frames(2) == std::vector<std::string>{"0000000000", "0000000001"});
  CHECK(drives[0].frames(3).empty());
  CHECK(fs::path(drives[0].cam_to_cam_path()) == dir.path / "2011_09_26" / "calib_cam_to_cam.txt");
  CHECK(fs::path(drives[0].velodyne_path("0000000001")) == dir.path / "2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000001.bin");
  CHECK(io::kitti_drive_id("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l") == "2011_09_26_drive_0002");
  CHECK(io::kitti_drive_id("2011_09_26_drive_0117") == "2011_09_26_drive_0117");
  CHECK(io::kitti_drive_id("2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png") == "2011_09_26_drive_0002");
  CHECK(io::kitti_drive_id("drive_0002") == "");
  CHECK_THROWS_WITH(io::find_kitti_raw_drives(dir.file("nothing")), Contains("nothing"));
}

// ------------------------------------------------------------------------------------------------
// Cityscapes

TEST_CASE("Cityscapes camera files: fx, fy, u0, v0 of the intrinsic block", "[cityscapes]") {
  const std::string json = R"({
    "extrinsic": {
        "baseline": 0.209313,
        "pitch": 0.038,
        "roll": 0.0,
        "x": 1.7,
        "y": 0.1,
        "yaw": -0.0195,
        "z": 1.22
    },
    "intrinsic": {
        "fx": 2262.52,
        "fy": 2265.3017905988554,
        "u0": 1096.98,
        "v0": 513.137
    },
    "name": "aachen \"\u00e9\" \\ /", "list": [1, 2.5e-3, -0, true, false, null, {}, []]
})";
  const Eigen::Matrix3d K = io::parse_cityscapes_camera(json, "cam.json");
  CHECK(K(0, 0) == 2262.52);
  CHECK(K(1, 1) == 2265.3017905988554);
  CHECK(K(0, 2) == 1096.98);
  CHECK(K(1, 2) == 513.137);
  CHECK(K(0, 1) == 0.0);
  CHECK(K(2, 2) == 1.0);

  std::string no_fx = json;
  no_fx.replace(no_fx.find("\"fx\""), 4, "\"fz\"");
  CHECK_THROWS_WITH(io::parse_cityscapes_camera(no_fx, "cam.json"), Contains("'cam.json'") && Contains("intrinsic.fx"));
  std::string extrinsic_only = R"({"extrinsic": {"fx": 1, "fy": 1, "u0": 1, "v0": 1}})";
  CHECK_THROWS_WITH(io::parse_cityscapes_camera(extrinsic_only, "c.json"), Contains("intrinsic.fx"));
  CHECK_THROWS_WITH(io::parse_cityscapes_camera("{\n  \"intrinsic\": {\"fx\": 1,}\n}", "c.json"),
                    Contains("'c.json' line 2 column 25") && Contains("expected a string"));
  CHECK_THROWS_WITH(io::parse_cityscapes_camera("{\"intrinsic\": {\"fx\": 01}}", "c.json"), Contains("expected"));
  CHECK_THROWS_WITH(io::parse_cityscapes_camera("{\"intrinsic\": {\"fx\": \"2262\"}}", "c.json"), Contains("intrinsic.fx"));
  CHECK_THROWS_WITH(io::parse_cityscapes_camera("{\"intrinsic\": {\"fx\": -5, \"fy\": 1, \"u0\": 1, \"v0\": 1}}", "c.json"),
                    Contains("not valid intrinsics"));
  CHECK_THROWS_WITH(io::parse_cityscapes_camera("{\"a\": 1} x", "c.json"), Contains("after the JSON value"));
  CHECK_THROWS_WITH(io::parse_cityscapes_camera("", "c.json"), Contains("end of file"));
  CHECK_THROWS_WITH(io::parse_cityscapes_camera(std::string(100, '[') + std::string(100, ']'), "c.json"), Contains("nested deeper"));
  CHECK_THROWS_WITH(io::parse_cityscapes_camera("{\"a\": \"x\ny\"}", "c.json"), Contains("control character"));
}

TEST_CASE("Cityscapes sequences: consecutive frames of a city and sequence, and their camera file", "[cityscapes]") {
  TempDir dir("cs");
  const fs::path seq = dir.path / "leftImg8bit_sequence" / "train" / "aachen";
  for (int f : {0, 1, 2, 7, 8})
    write_text((seq / ("aachen_000000_" + std::string(f < 10 ? "00000" : "0000") + std::to_string(f) + "_leftImg8bit.png")).string(), "");
  write_text((seq / "aachen_000001_000000_leftImg8bit.png").string(), "");
  write_text((seq / "aachen_000001_000000_gtFine_color.png").string(), "");
  write_text((dir.path / "camera/train/aachen/aachen_000000_000019_camera.json").string(), "{}");
  const std::vector<io::CityscapesSequence> s = io::find_cityscapes_sequences(dir.path.string(), "train");
  REQUIRE(s.size() == 3);
  CHECK(s[0].name() == "aachen_000000_000000");
  CHECK(s[0].frames.size() == 3);
  CHECK(s[1].name() == "aachen_000000_000007");
  CHECK(s[1].frames.size() == 2);
  CHECK(s[2].name() == "aachen_000001_000000");
  CHECK(s[2].frames[0].city == "aachen");
  CHECK(io::find_cityscapes_sequences(dir.path.string(), "val").empty());
  CHECK(fs::path(io::find_cityscapes_camera(dir.path.string(), s[0])) == dir.path / "camera/train/aachen/aachen_000000_000019_camera.json");
  CHECK_THROWS_WITH(io::find_cityscapes_camera(dir.path.string(), s[2]), Contains("aachen_000001_") && Contains("camera"));
}

// ------------------------------------------------------------------------------------------------
// Resizing

TEST_CASE("resize_image known answers: area means, bilinear samples, identity", "[resize]") {
  using insta_dm::ResizeFilter;
  Tensor<double, 3> a({1, 2, 4});
  const double v[8] = {1, 2, 3, 4, 5, 6, 7, 8};
  std::copy(v, v + 8, a.data());
  const Tensor<double, 3> half = insta_dm::resize_image(a, 1, 2);
  CHECK(half(0, 0, 0) == (1 + 2 + 5 + 6) / 4.0);
  CHECK(half(0, 0, 1) == (3 + 4 + 7 + 8) / 4.0);
  // 3 -> 2 columns: footprints [0, 1.5] and [1.5, 3]: weights 2/3, 1/3 and 1/3, 2/3.
  Tensor<double, 3> b({1, 1, 3});
  b(0, 0, 0) = 3;
  b(0, 0, 1) = 6;
  b(0, 0, 2) = 12;
  const Tensor<double, 3> b2 = insta_dm::resize_image(b, 1, 2);
  CHECK(b2(0, 0, 0) == Approx((3 + 0.5 * 6) / 1.5));
  CHECK(b2(0, 0, 1) == Approx((0.5 * 6 + 12) / 1.5));
  const Tensor<double, 3> same = insta_dm::resize_image(a, 2, 4);
  for (Index i = 0; i < 8; ++i) CHECK(same.data()[i] == a.data()[i]);
  // Bilinear 2 -> 4: centres at -0.25, 0.25, 0.75, 1.25, clamped into [0, 1].
  Tensor<double, 3> c({1, 1, 2});
  c(0, 0, 1) = 1;
  const Tensor<double, 3> c4 = insta_dm::resize_image(c, 1, 4, ResizeFilter::bilinear);
  CHECK(c4(0, 0, 0) == 0.0);
  CHECK(c4(0, 0, 1) == 0.25);
  CHECK(c4(0, 0, 2) == 0.75);
  CHECK(c4(0, 0, 3) == 1.0);
  // Nearest: the input pixel holding the mapped centre, floor((i + 1/2) W / W'): 4 -> 3 columns
  // take 0.667, 2, 3.33 -> columns 0, 2, 3; 2 -> 5 take 0.2, 0.6, 1, 1.4, 1.8 -> 0, 0, 1, 1, 1;
  // 4 -> 2 rows x 8 -> 3 columns picks rows 1, 3 (of 4) and columns 1, 4, 6.
  const Tensor<double, 3> n3 = insta_dm::resize_image(a, 2, 3, ResizeFilter::nearest);
  CHECK((n3(0, 0, 0) == 1 && n3(0, 0, 1) == 3 && n3(0, 0, 2) == 4 && n3(0, 1, 0) == 5 && n3(0, 1, 2) == 8));
  const Tensor<double, 3> n5 = insta_dm::resize_image(c, 1, 5, ResizeFilter::nearest);
  CHECK((n5(0, 0, 0) == 0 && n5(0, 0, 1) == 0 && n5(0, 0, 2) == 1 && n5(0, 0, 3) == 1 && n5(0, 0, 4) == 1));
  Tensor<float, 3> ids({1, 4, 8});
  for (Index i = 0; i < 32; ++i) ids.data()[i] = float(i);
  const Tensor<float, 3> n23 = insta_dm::resize_image(ids, 2, 3, ResizeFilter::nearest);
  const float want[6] = {8 + 1, 8 + 4, 8 + 6, 24 + 1, 24 + 4, 24 + 6};
  for (Index i = 0; i < 6; ++i) CHECK(n23.data()[i] == want[i]);  // values copied, never mixed
  CHECK_THROWS_AS(insta_dm::resize_image(a, 0, 2), std::invalid_argument);
  CHECK_THROWS_AS(insta_dm::resize_image(Tensor<double, 3>({1, 0, 2}), 1, 1), std::invalid_argument);
  CHECK(std::string(insta_dm::to_string(ResizeFilter::area)) == "area");
  CHECK(std::string(insta_dm::to_string(ResizeFilter::nearest)) == "nearest");
}

TEST_CASE("resize_image and scale_intrinsics share the centre-aligned pixel mapping", "[resize]") {
  // An image whose value is its own column (row) coordinate: after resizing, pixel i holds the
  // input coordinate its centre maps to, and scale_intrinsics maps that coordinate back to i:
  // exactly for bilinear and for area at integer factors; area at other factors averages a
  // staircase over a footprint that cuts pixels unevenly, a bounded offset.
  struct Case {
    insta_dm::ResizeFilter filter;
    Index W2, H2;
    double tol;
  };
  for (const Case& c : {Case{insta_dm::ResizeFilter::bilinear, 416, 128, 1e-9}, Case{insta_dm::ResizeFilter::area, 414, 125, 1e-9},
                        Case{insta_dm::ResizeFilter::area, 416, 128, 5e-3}}) {
    const Index W = 1242, H = 375;
    Tensor<double, 3> ramp({2, H, W});
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        ramp(0, y, x) = double(x);
        ramp(1, y, x) = double(y);
      }
    const Tensor<double, 3> r = insta_dm::resize_image(ramp, c.H2, c.W2, c.filter);
    const Eigen::Matrix3d K = insta_dm::intrinsics_matrix(721.5377, 721.5377, 609.5593, 172.854);
    const Eigen::Matrix3d Ks = insta_dm::scale_intrinsics<double>(K, double(c.W2) / W, double(c.H2) / H);
    double worst = 0;
    for (Index y = 1; y + 1 < c.H2; ++y)  // away from the borders, where bilinear clamps
      for (Index x = 1; x + 1 < c.W2; ++x) {
        // The point seen at input (r0, r1) at depth 1, projected with the resized intrinsics.
        const Eigen::Vector3d X = insta_dm::intrinsics_inverse(K) * Eigen::Vector3d(r(0, y, x), r(1, y, x), 1.0);
        const Eigen::Vector3d p = Ks * X;
        worst = std::max({worst, std::abs(p.x() / p.z() - double(x)), std::abs(p.y() / p.z() - double(y))});
      }
    INFO(insta_dm::to_string(c.filter) << " to " << c.W2 << " x " << c.H2 << ": worst offset " << worst << " px");
    CHECK(worst < c.tol);
    if (c.tol > 1e-6) CHECK(worst > 1e-4);  // the staircase offset is real (measured 0.0037 px)
  }
}

TEST_CASE("crop_image keeps the rows and columns asked for, as crop_intrinsics says", "[resize]") {
  Tensor<float, 3> a({1, 4, 3});
  for (Index i = 0; i < 12; ++i) a.data()[i] = float(i);
  const Tensor<float, 3> c = insta_dm::crop_image(a, 0, 1, 3, 2);  // the bottom row cropped away
  CHECK(c.shape() == std::array<Index, 3>{1, 3, 2});
  CHECK(c(0, 0, 0) == 1.0f);
  CHECK(c(0, 2, 1) == 8.0f);
  CHECK_THROWS_AS(insta_dm::crop_image(a, 2, 0, 3, 3), std::invalid_argument);
  const Eigen::Matrix3d K = insta_dm::intrinsics_matrix(2.0, 2.0, 1.0, 1.5);
  CHECK(insta_dm::crop_intrinsics<double>(K, 1.0, 0.0)(0, 2) == 0.0);
  CHECK(insta_dm::crop_intrinsics<double>(K, 1.0, 0.0)(1, 2) == 1.5);  // a bottom crop changes nothing
}

// ------------------------------------------------------------------------------------------------
// Synthetic scenes as KITTI raw

TEST_CASE("a synthetic scene exported as a KITTI raw drive reads back as its images, K and exact depth", "[kitti_raw][synthetic]") {
  TempDir dir("export");
  syn::SceneConfig sc;
  sc.width = 96;
  sc.height = 32;
  sc.num_frames = 3;
  sc.num_objects = 2;
  sc.seed = 3;
  const syn::Scene scene = syn::make_scene(sc);
  syn::KittiRawExportOptions opt;
  opt.drive = 7;
  const io::KittiRawDrive drive = syn::write_kitti_raw_drive(dir.path.string(), scene, opt);
  const std::vector<io::KittiRawDrive> found = io::find_kitti_raw_drives(dir.path.string());
  REQUIRE(found.size() == 1);
  CHECK(found[0].name == "2000_01_01_drive_0007_sync");
  CHECK(found[0].dir == drive.dir);
  REQUIRE(found[0].frames(2) == std::vector<std::string>{"0000000000", "0000000001", "0000000002"});

  const io::KittiCameraCalib cam = io::kitti_camera_calib(io::read_kitti_calib(drive.cam_to_cam_path()), 2);
  const io::KittiVeloToCam velo = io::kitti_velo_to_cam(io::read_kitti_calib(drive.velo_to_cam_path()));
  CHECK(cam.K() == scene.K);  // %.16e round-trips
  CHECK(cam.width == 96);
  CHECK(cam.height == 32);
  for (Index t = 0; t < 3; ++t) {
    const std::string frame = syn::kitti_raw_frame_name(t);
    const syn::Frame truth = syn::render_frame(scene, t);
    const Tensor<float, 3> img = io::read_image(drive.image_path(2, frame));
    double worst_px = 0;
    for (Index i = 0; i < img.numel(); ++i) worst_px = std::max(worst_px, double(std::abs(img.data()[i] - truth.image.data()[i])));
    CHECK(worst_px <= 0.5 / 255 + 1e-6);
    const Tensor<float, 2> D = io::velodyne_depth_map(io::read_velodyne(drive.velodyne_path(frame)), velo, cam);
    Index hits = 0, stray = 0;
    double worst = 0;
    for (Index v = 0; v < 32; ++v)
      for (Index u = 0; u < 96; ++u) {
        const bool grid = v % opt.velodyne_stride == 0 && u % opt.velodyne_stride == 0 && truth.depth(v, u) <= opt.velodyne_range;
        if (!grid) {
          stray += D(v, u) != 0;
          continue;
        }
        ++hits;
        worst = std::max(worst, std::abs(double(D(v, u)) - double(truth.depth(v, u))) / double(truth.depth(v, u)));
      }
    CHECK(hits > 300);
    CHECK(stray == 0);
    CHECK(worst < 1e-5);
    const io::KittiOxts o = io::read_kitti_oxts(drive.oxts_path(frame));
    const Index a = t < 2 ? t : 1;
    const Eigen::Vector3d d = scene.camera_to_world[a + 1].t - scene.camera_to_world[a].t;
    CHECK(o.vf() > 5.0);  // 0.6-1.2 m per frame at 10 Hz, forward
    CHECK(std::hypot(o.planar_speed(), o.vu()) == Approx(10 * d.norm()));
  }
  // The same date folder takes another drive of the same camera, not one of another size.
  opt.drive = 8;
  CHECK_NOTHROW(syn::write_kitti_raw_drive(dir.path.string(), scene, opt));
  sc.width = 48;
  CHECK_THROWS_WITH(syn::write_kitti_raw_drive(dir.path.string(), syn::make_scene(sc), opt), Contains("another calibration"));

  SECTION("at twice the training size, resizing gives the training size's intrinsics") {
    const Eigen::Matrix3d Ks = insta_dm::scale_intrinsics<double>(cam.K(), 48.0 / 96.0, 16.0 / 32.0);
    CHECK((Ks - syn::kitti_intrinsics(48, 16)).cwiseAbs().maxCoeff() < 1e-12);
  }
}
