// Fuzz target: Cityscapes camera .json files through the JSON reader and the intrinsics lookup:
// any bytes (deep nesting, broken escapes, truncated numbers) give K or FormatError, nothing else.
#include <cstdint>
#include <stdexcept>
#include <string>

#include <insta_dm/io/cityscapes.hpp>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const Eigen::Matrix3d K = insta_dm::io::parse_cityscapes_camera(text, "fuzz.json");
    if (!(K(0, 0) > 0 && K(1, 1) > 0)) __builtin_trap();
  } catch (const insta_dm::io::FormatError&) {
  }
  return 0;
}
