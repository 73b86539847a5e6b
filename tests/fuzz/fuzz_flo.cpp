// Fuzz target: io::read_flo on one file (the input).
#include <cstdint>

#include <insta_dm/io/flo.hpp>

#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string path = insta_dm_fuzz::write_input(data, size, ".flo");
  insta_dm_fuzz::expect_clean([&] { (void)insta_dm::io::read_flo(path); });
  return 0;
}
