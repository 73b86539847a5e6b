// Fuzz target: KITTI MOTS / MOTSChallenge text (io/mots.hpp parse_mots_text, group_mots_frames).
// Sizes are capped at 64 x 64 pixels and 64 frames to keep each input fast; beyond that only the
// parser runs.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include <insta_dm/io/mots.hpp>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  std::vector<insta_dm::io::MotsObject> objs;
  try {
    objs = insta_dm::io::parse_mots_text(text, "fuzz");
  } catch (const insta_dm::io::FormatError&) {
    return 0;
  }
  if (objs.empty()) return 0;
  const auto H = objs[0].mask.height, W = objs[0].mask.width;
  if (H * W > 64 * 64) return 0;
  for (const auto& o : objs)
    if (o.frame > 64) return 0;
  try {
    const auto frames = insta_dm::io::group_mots_frames(objs, H, W, 0, "fuzz");
    const auto again = insta_dm::io::parse_mots_text(insta_dm::io::format_mots_text(objs), "fuzz-again");
    if (again.size() != objs.size()) std::abort();
    (void)frames;
  } catch (const insta_dm::io::FormatError&) {
  }
  return 0;
}
