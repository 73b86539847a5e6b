// insta_dm/detail/vector_math.hpp: elementary functions written so that a compiler can vectorise a
// loop that calls them (`#pragma omp simd`, enabled by -fopenmp or -fopenmp-simd; without it the
// same code runs scalar and gives the same results).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>

/// Forces inlining of the small per-pixel helpers into the pixel loops (GCC and Clang).
#if defined(__GNUC__) || defined(__clang__)
#define INSTA_DM_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define INSTA_DM_ALWAYS_INLINE inline
#endif

namespace insta_dm::detail {

inline float bits_to_float(std::int32_t b) {
  float f;
  std::memcpy(&f, &b, sizeof f);
  return f;
}
inline std::int32_t float_to_bits(float f) {
  std::int32_t b;
  std::memcpy(&b, &f, sizeof b);
  return b;
}

/// c ? a : b, by bit masks (the same value; vectorises where a float select would not).
inline float select(bool c, float a, float b) {
  const std::int32_t m = -static_cast<std::int32_t>(c);
  return bits_to_float((float_to_bits(a) & m) | (float_to_bits(b) & ~m));
}
inline double select(bool c, double a, double b) {
  std::int64_t ia, ib;
  std::memcpy(&ia, &a, sizeof a);
  std::memcpy(&ib, &b, sizeof b);
  const std::int64_t m = -static_cast<std::int64_t>(c);
  const std::int64_t r = (ia & m) | (ib & ~m);
  double out;
  std::memcpy(&out, &r, sizeof out);
  return out;
}

/// exp(x) for x <= 0 in float, by Cephes' expf (range reduction to |r| <= ln(2) / 2 and a degree-6
/// polynomial): within 2 ulp of std::exp on [-87, 0] (tests/test_losses.cpp), 0 below -87.3 (where
/// std::exp gives a subnormal or 0), NaN for NaN. Selections by bit masks, not branches, so that
/// loops calling it vectorise (GCC does not if-convert float selects under trapping math); the
/// double overload is std::exp.
inline float exp_nonpositive(float x) {
  const float lo = -87.3f;
  const std::int32_t under = -static_cast<std::int32_t>(x < lo);  // all ones where x < lo
  x = bits_to_float((float_to_bits(x) & ~under) | (float_to_bits(lo) & under));
  const float fx = x * 1.44269504088896341f;          // x / ln 2
  const float nr = (fx + 12582912.0f) - 12582912.0f;  // rounded to nearest (|fx| < 2^22)
  const float n = bits_to_float(float_to_bits(nr) & -static_cast<std::int32_t>(nr == nr));  // NaN -> 0: no UB cast
  float r = x - n * 0.693359375f;                    // x - n ln 2 in two parts
  r = r - n * -2.12194440e-4f;
  const float r2 = r * r;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  const float y = p * r2 + r + 1.0f;
  const float scale = bits_to_float((static_cast<std::int32_t>(n) + 127) << 23);  // 2^n, n in [-126, 0]
  return bits_to_float(float_to_bits(y * scale) & ~under);
}

inline double exp_nonpositive(double x) { return std::exp(x); }

}  // namespace insta_dm::detail
