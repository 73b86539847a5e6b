// Fuzz target: KITTI raw calibration text (calib_cam_to_cam.txt, calib_velo_to_cam.txt) and OXTS
// packets, through the parser and the accessors the preparation uses. Malformed input must end in
// insta_dm::io::FormatError (or std::invalid_argument for an argument), never in anything else.
#include <cstdint>
#include <stdexcept>
#include <string>

#include <insta_dm/io/kitti_raw.hpp>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  namespace io = insta_dm::io;
  try {
    const io::KittiCalibFile f = io::parse_kitti_calib(text, "fuzz.txt");
    for (int c = 0; c < 4; ++c) {
      try {
        const io::KittiCameraCalib cam = io::kitti_camera_calib(f, c);
        (void)cam.K();
      } catch (const io::FormatError&) {
      }
    }
    try {
      (void)io::kitti_velo_to_cam(f);
    } catch (const io::FormatError&) {
    }
  } catch (const io::FormatError&) {
  }
  try {
    (void)io::parse_kitti_oxts(text, "fuzz.txt").planar_speed();
  } catch (const io::FormatError&) {
  }
  (void)io::kitti_drive_id(text.substr(0, 256));
  return 0;
}
