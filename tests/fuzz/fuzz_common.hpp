// tests/fuzz/fuzz_common.hpp: shared helpers of the libFuzzer targets (tests/fuzz/README.md).
//
// A target fails (libFuzzer reports a crash) on a sanitizer report, on an allocation above
// -malloc_limit_mb, on a timeout, and on any exception other than the library's documented ones:
// std::invalid_argument (bad arguments) and std::runtime_error (I/O errors, io::FormatError).
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include <unistd.h>

namespace insta_dm_fuzz {

/// Runs f; swallows the documented exceptions (the library refused the input cleanly).
template <class F>
void expect_clean(F&& f) {
  try {
    f();
  } catch (const std::invalid_argument&) {
  } catch (const std::runtime_error&) {
  }
}

/// Writes the input to a per-process file (in /dev/shm when there is one) and returns its path;
/// the readers under test take paths.
inline std::string write_input(const std::uint8_t* data, std::size_t size, const char* ext) {
  static const std::string dir = [] {
    if (const char* t = std::getenv("INSTA_DM_FUZZ_TMP")) return std::string(t);
    return std::string(::access("/dev/shm", W_OK) == 0 ? "/dev/shm" : "/tmp");
  }();
  const std::string path = dir + "/insta_dm_fuzz_" + std::to_string(::getpid()) + ext;
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) std::abort();
  if (size > 0 && std::fwrite(data, 1, size, f) != size) std::abort();
  if (std::fclose(f) != 0) std::abort();
  return path;
}

/// Consumes the input from the front: small integers, choices, floats (raw bit patterns, so NaN,
/// infinities and denormals occur), and zeros once the input is exhausted.
class Reader {
 public:
  Reader(const std::uint8_t* data, std::size_t size) : p_(data), end_(data + size) {}
  std::size_t left() const { return static_cast<std::size_t>(end_ - p_); }
  std::uint8_t byte() { return p_ < end_ ? *p_++ : 0; }
  std::uint32_t u32() {
    std::uint32_t v = 0;
    for (int k = 0; k < 4; ++k) v |= static_cast<std::uint32_t>(byte()) << (8 * k);
    return v;
  }
  /// An integer in [lo, hi].
  long long range(long long lo, long long hi) { return lo + static_cast<long long>(u32() % static_cast<std::uint32_t>(hi - lo + 1)); }
  bool flag() { return byte() & 1; }
  /// A float: mostly moderate values in [-4, 4] (so that warps land inside images), sometimes raw bits.
  template <class T>
  T value() {
    const std::uint8_t kind = byte();
    if (kind < 200) return static_cast<T>((static_cast<double>(static_cast<std::int16_t>(u32() & 0xffff)) / 8192.0));
    if (kind < 250) {
      float f;
      const std::uint32_t bits = u32();
      std::memcpy(&f, &bits, 4);
      return static_cast<T>(f);
    }
    const T special[] = {std::numeric_limits<T>::quiet_NaN(), std::numeric_limits<T>::infinity(),
                         -std::numeric_limits<T>::infinity(), T(0), std::numeric_limits<T>::denorm_min(), T(1e30)};
    return special[kind % 6];
  }

 private:
  const std::uint8_t* p_;
  const std::uint8_t* end_;
};

}  // namespace insta_dm_fuzz
