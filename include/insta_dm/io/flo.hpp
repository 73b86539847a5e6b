// insta_dm/io/flo.hpp: optical flow in the Middlebury .flo format, read and written.
//
// The format (Baker et al., "A Database and Evaluation Methodology for Optical Flow"), all
// little-endian: the float32 magic 202021.25 (the bytes "PIEH"), int32 width, int32 height, then
// height * width * 2 float32 in row order, each pixel's (u, v) interleaved. u is the horizontal
// displacement in pixels (positive to the right), v the vertical one (positive down). Middlebury
// marks unknown flow with |u| or |v| > 1e9; these values pass through unchanged.
//
// In memory we use the library's planar layout: flow (2, H, W), channel 0 = u, channel 1 = v.
// Errors: cannot open/read/write -> std::runtime_error; bad magic, non-positive or absurd
// (> 99999, the Middlebury reference's limit) dimensions, truncated or oversized data ->
// insta_dm::io::FormatError; a flow argument not shaped (2, H, W) -> std::invalid_argument.
// Every message names the file.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <string>

#include "../detail/check.hpp"
#include "../tensor.hpp"
#include "npy.hpp"  // FormatError, file helpers

namespace insta_dm::io {

/// The .flo magic number, the float whose little-endian bytes read "PIEH".
constexpr float kFloMagic = 202021.25f;
/// The largest width or height accepted, as in the Middlebury reference reader.
constexpr Index kFloMaxExtent = 99999;

namespace detail {
inline void put_le32(std::string& out, const void* p) {
  unsigned char b[4];
  std::memcpy(b, p, 4);
  if (host_is_big_endian()) std::reverse(b, b + 4);
  out.append(reinterpret_cast<const char*>(b), 4);
}
inline void get_le32(const char* in, void* p) {
  unsigned char b[4];
  std::memcpy(b, in, 4);
  if (host_is_big_endian()) std::reverse(b, b + 4);
  std::memcpy(p, b, 4);
}
[[noreturn]] inline void flo_format_error(const std::string& path, const std::string& what) {
  throw FormatError("flo file '" + path + "': " + what);
}
}  // namespace detail

/// Writes a planar flow (2, H, W) (float or double, any strides) as a .flo file.
template <class T>
void write_flo(const std::string& path, const TensorView<T, 3>& flow) {
  insta_dm::detail::check_shape("write_flo", "flow", flow, {2, insta_dm::detail::kAny, insta_dm::detail::kAny});
  const Index H = flow.size(1), W = flow.size(2);
  if (H < 1 || W < 1 || H > kFloMaxExtent || W > kFloMaxExtent)
    insta_dm::detail::fail("write_flo", "argument 'flow' must have 1 <= H, W <= 99999, got shape " +
                                            shape_string(flow.shape()) + " for '" + path + "'");
  std::string bytes;
  bytes.reserve(12 + static_cast<std::size_t>(H * W) * 8);
  const float magic = kFloMagic;
  const std::int32_t w32 = static_cast<std::int32_t>(W), h32 = static_cast<std::int32_t>(H);
  detail::put_le32(bytes, &magic);
  detail::put_le32(bytes, &w32);
  detail::put_le32(bytes, &h32);
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x)
      for (Index c = 0; c < 2; ++c) {
        const float v = static_cast<float>(flow(c, y, x));
        detail::put_le32(bytes, &v);
      }
  detail::write_file_bytes(path, bytes, "write_flo");
}

template <class T>
void write_flo(const std::string& path, const Tensor<T, 3>& flow) {
  write_flo(path, flow.view());
}

/// Reads a .flo file as a planar float flow (2, H, W).
inline Tensor<float, 3> read_flo(const std::string& path) {
  const std::string bytes = detail::read_file_bytes(path, "read_flo");
  if (bytes.size() < 12)
    detail::flo_format_error(path, "too short (" + std::to_string(bytes.size()) + " bytes) for the 12-byte header");
  float magic;
  std::int32_t w32, h32;
  detail::get_le32(bytes.data(), &magic);
  detail::get_le32(bytes.data() + 4, &w32);
  detail::get_le32(bytes.data() + 8, &h32);
  if (magic != kFloMagic) detail::flo_format_error(path, "bad magic (expected 202021.25, \"PIEH\"): not a .flo file");
  if (w32 < 1 || h32 < 1 || w32 > kFloMaxExtent || h32 > kFloMaxExtent)
    detail::flo_format_error(path, "implausible size " + std::to_string(w32) + " x " + std::to_string(h32) +
                                       " (width x height must be within 1 .. 99999)");
  const Index W = w32, H = h32;
  const std::size_t expected = static_cast<std::size_t>(W * H) * 8;
  const std::size_t have = bytes.size() - 12;
  if (have < expected)
    detail::flo_format_error(path, "truncated data: " + std::to_string(W) + " x " + std::to_string(H) + " needs " +
                                       std::to_string(expected) + " bytes, the file has " + std::to_string(have));
  if (have > expected)
    detail::flo_format_error(path, std::to_string(have - expected) + " unexpected bytes after the " + std::to_string(W) +
                                       " x " + std::to_string(H) + " flow");
  Tensor<float, 3> flow({2, H, W});
  const char* p = bytes.data() + 12;
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x)
      for (Index c = 0; c < 2; ++c, p += 4) detail::get_le32(p, &flow(c, y, x));
  return flow;
}

}  // namespace insta_dm::io
