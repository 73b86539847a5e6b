// Fuzz target: COCO compressed RLE strings (io/mots.hpp rle_from_string). The first two bytes give
// the mask size (1..32 x 1..32), the rest is the string. Anything may be rejected with
// FormatError; what is accepted must decode to height * width pixels and encode back to the
// canonical string of its counts.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include <insta_dm/io/mots.hpp>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 2) return 0;
  const insta_dm::Index H = data[0] % 32 + 1, W = data[1] % 32 + 1;
  const std::string s(reinterpret_cast<const char*>(data + 2), size - 2);
  insta_dm::io::Rle r;
  try {
    r = insta_dm::io::rle_from_string(s, H, W, "fuzz");
  } catch (const insta_dm::io::FormatError&) {
    return 0;
  }
  const auto m = insta_dm::io::rle_decode(r);
  const insta_dm::io::Rle back = insta_dm::io::rle_encode(m);
  // Decoding merges zero-length runs, so compare masks, not counts.
  if (insta_dm::io::rle_decode(back).storage() != m.storage()) std::abort();
  if (insta_dm::io::rle_from_string(insta_dm::io::rle_to_string(back), H, W).counts != back.counts) std::abort();
  return 0;
}
