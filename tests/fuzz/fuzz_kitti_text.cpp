// Fuzz target: the text files of the KITTI-VIS layout (io/kitti_vis.hpp). The first byte picks the
// reader: 0 cam.txt (read_intrinsics), 1 a KITTI pose file (read_poses), 2 objects.txt
// (read_object_records), 3 a split / scene list (read_scene_list); the rest is the file.
#include <cstdint>

#include <insta_dm/io/kitti_vis.hpp>

#include "fuzz_common.hpp"

namespace io = insta_dm::io;
using insta_dm_fuzz::expect_clean;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const std::string path = insta_dm_fuzz::write_input(data + 1, size - 1, ".txt");
  switch (data[0] % 4) {
    case 0:
      expect_clean([&] { (void)io::read_intrinsics(path); });
      break;
    case 1:
      expect_clean([&] {
        for (const io::Matrix34d& P : io::read_poses(path)) (void)io::pose_present(P);
      });
      break;
    case 2:
      expect_clean([&] { (void)io::read_object_records(path); });
      break;
    default:
      expect_clean([&] { (void)io::read_scene_list(path); });
  }
  return 0;
}
