// Fuzz target: the image readers of io/image.hpp (read_image_info, read_image, read_png16) on one
// file (the input). The pixel cap is 2^22 here (not the default 8192^2) so that a run stays fast and
// -malloc_limit_mb (run.sh: 256) catches any allocation the cap should have prevented.
#include <cstdint>

#include <insta_dm/io/image.hpp>

#include "fuzz_common.hpp"

namespace io = insta_dm::io;
using insta_dm_fuzz::expect_clean;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string path = insta_dm_fuzz::write_input(data, size, ".img");
  const io::ImageLimits limits{std::int64_t(1) << 22};
  expect_clean([&] { (void)io::read_image_info(path); });
  expect_clean([&] { (void)io::read_image(path, limits); });
  expect_clean([&] { (void)io::read_png16(path, limits); });
  return 0;
}
