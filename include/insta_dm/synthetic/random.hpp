// insta_dm/synthetic/random.hpp: a small deterministic PRNG (splitmix64) and integer hashing.
//
// The synthetic scenes must be bit-identical for a seed on every platform, so nothing here uses
// <random>'s distributions (whose algorithms differ between standard libraries). Uniform doubles
// take the top 53 bits of splitmix64 (Steele, Lea, Flood, "Fast splittable pseudorandom number
// generators", 2014); integers in a range scale a uniform double (IEEE arithmetic, so identical
// everywhere).
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>

namespace insta_dm::synthetic {

/// The splitmix64 output function: a bijective 64-bit mixer with full avalanche.
constexpr std::uint64_t mix64(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

/// A hash of several 64-bit words (order matters), e.g. (seed, scene index) or a lattice point.
constexpr std::uint64_t hash_combine(std::uint64_t seed, std::uint64_t v) {
  return mix64(seed ^ (v + 0x9e3779b97f4a7c15ULL + (seed << 6) + (seed >> 2)));
}

/// splitmix64: 64 bits of state, period 2^64, passes BigCrush; plenty for scene layout.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) : state_(seed) {}

  std::uint64_t next_u64() {
    state_ += 0x9e3779b97f4a7c15ULL;
    return mix64(state_);
  }
  /// Uniform in [0, 1) with 53 random bits.
  double uniform() { return static_cast<double>(next_u64() >> 11) * 0x1.0p-53; }
  /// Uniform in [a, b).
  double uniform(double a, double b) { return a + (b - a) * uniform(); }
  /// Uniform integer in [lo, hi] (inclusive); requires lo <= hi.
  std::int64_t integer(std::int64_t lo, std::int64_t hi) {
    if (hi < lo)
      throw std::invalid_argument("Rng::integer: argument 'hi' (" + std::to_string(hi) + ") must be >= 'lo' (" +
                                  std::to_string(lo) + ")");
    const double range = static_cast<double>(hi - lo) + 1.0;
    const std::int64_t k = static_cast<std::int64_t>(uniform() * range);  // exact IEEE arithmetic
    return k > hi - lo ? hi : lo + k;
  }
  /// True with probability p.
  bool bernoulli(double p) { return uniform() < p; }
  /// Picks an index in [0, n) with probability proportional to weights[i].
  template <class Container>
  std::size_t choose(const Container& weights) {
    double total = 0;
    for (double w : weights) total += w;
    double r = uniform() * total;
    std::size_t i = 0;
    for (double w : weights) {
      if (r < w) return i;
      r -= w;
      ++i;
    }
    return i - 1;
  }
  /// An independent generator for sub-stream `stream` (state of this one untouched).
  Rng fork(std::uint64_t stream) const { return Rng(hash_combine(state_, stream)); }

 private:
  std::uint64_t state_;
};

}  // namespace insta_dm::synthetic
