// Fuzz target: velodyne .bin scans (float32 x, y, z, reflectance) parsed and projected into a small
// image with KITTI-like calibration, in both pixel conventions: any bytes, NaN and infinities
// included, give a depth map or FormatError (a size that is not a multiple of 16), nothing else.
#include <cmath>
#include <cstdint>
#include <stdexcept>

#include <insta_dm/io/kitti_raw.hpp>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  namespace io = insta_dm::io;
  io::VelodyneScan scan;
  try {
    scan = io::parse_velodyne(data, size, "fuzz.bin");
  } catch (const io::FormatError&) {
    return 0;
  }
  io::KittiCameraCalib cam;
  cam.width = 40;
  cam.height = 12;
  cam.P_rect << 24, 0, 19.5, 1.5, 0, 24, 5.5, 0.01, 0, 0, 1, 0.0027;
  io::KittiVeloToCam velo;
  velo.R << 0, -1, 0, 0, 0, -1, 1, 0, 0;
  velo.T << -0.004, -0.076, -0.27;
  for (const auto px : {io::KittiDepthPixels::nearest, io::KittiDepthPixels::reference}) {
    const insta_dm::Tensor<float, 2> d = io::velodyne_depth_map(scan, velo, cam, px);
    for (insta_dm::Index i = 0; i < d.numel(); ++i)
      if (!(d.data()[i] >= 0) || std::isinf(d.data()[i])) __builtin_trap();  // depths are finite and >= 0
  }
  return 0;
}
