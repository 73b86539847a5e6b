// Fuzz target: .npy mask stacks (io/mots.hpp read_mask_stack, both layouts) through a temporary
// file, as the tools read them. Malformed files must give FormatError, never a crash.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <string>

#include <unistd.h>

#include <insta_dm/io/mots.hpp>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size > (1u << 16)) return 0;  // the reader loads whole files; keep inputs small
  static const std::string path = "/tmp/insta_dm_fuzz_mask_stack_" + std::to_string(::getpid()) + ".npy";
  if (std::FILE* f = std::fopen(path.c_str(), "wb")) {
    if (size) std::fwrite(data, 1, size, f);
    std::fclose(f);
  } else {
    return 0;
  }
  for (auto layout : {insta_dm::io::MaskStackLayout::instances, insta_dm::io::MaskStackLayout::with_channel0}) {
    try {
      const auto m = insta_dm::io::read_mask_stack(path, layout);
      (void)m;
    } catch (const insta_dm::io::FormatError&) {
    }
  }
  return 0;
}
