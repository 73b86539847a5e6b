// Fuzz target: a segmentation stack (.npy of any dtype, (N + 1, H, W)) through read_segmentation and
// the instance-id map of its masks (io/kitti_vis.hpp).
#include <cstdint>

#include <insta_dm/io/kitti_vis.hpp>

#include "fuzz_common.hpp"

namespace io = insta_dm::io;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string path = insta_dm_fuzz::write_input(data, size, ".npy");
  insta_dm_fuzz::expect_clean([&] {
    const io::Segmentation s = io::read_segmentation(path);
    (void)s.num_visible();
    (void)io::instance_ids_from_masks(s.masks);
  });
  return 0;
}
