// insta_dm/synthetic/texture.hpp: procedural solid textures for the synthetic scenes.
//
// Every colour is a pure function of a point in the surface's own frame (world coordinates for
// the static world, object coordinates for a moving object, a direction for the sky), so a
// texture moves rigidly with its surface: the same 3-D point has the same colour in every frame.
// That is what makes warping frame t+1 into frame t with the true depth and motion reproduce
// frame t up to the bilinear interpolation error.
//
// The building block is 3-D value noise with quintic (C2) interpolation of hashed lattice values,
// summed over octaves (fBm), plus smooth (C1) stripes and pulses for lane markings and windows.
// Nothing is flat: every material has noise on top of its pattern, and hard edges are avoided
// (soft transitions of a few centimetres to decimetres) so that images are band-limited enough for
// bilinear resampling; patterns on surfaces seen at grazing angles (road, facades) are stretched
// along the road axis z, where perspective compresses them most, but the road's only moderately
// (shade_ground: a pattern constant along the road hides the forward motion).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

#include <Eigen/Core>

#include "random.hpp"

namespace insta_dm::synthetic {

using Vec3 = Eigen::Vector3d;

/// A hashed value in [0, 1) at an integer lattice point.
inline double lattice_value(std::int64_t x, std::int64_t y, std::int64_t z, std::uint64_t seed) {
  std::uint64_t h = seed;
  h ^= static_cast<std::uint64_t>(x) * 0x9e3779b97f4a7c15ULL;
  h ^= static_cast<std::uint64_t>(y) * 0xc2b2ae3d27d4eb4fULL;
  h ^= static_cast<std::uint64_t>(z) * 0x165667b19e3779f9ULL;
  return static_cast<double>(mix64(h) >> 11) * 0x1.0p-53;
}

/// The quintic fade 6t^5 - 15t^4 + 10t^3 (C2 at the lattice planes).
inline double fade(double t) { return t * t * t * (t * (t * 6.0 - 15.0) + 10.0); }

/// 3-D value noise in [0, 1]: trilinear interpolation (with quintic weights) of lattice values.
/// (lattice_value of the eight corners, with the per-axis products hoisted.)
inline double value_noise(const Vec3& p, std::uint64_t seed) {
  const double fx = std::floor(p.x()), fy = std::floor(p.y()), fz = std::floor(p.z());
  const std::uint64_t ix = static_cast<std::uint64_t>(static_cast<std::int64_t>(fx));
  const std::uint64_t iy = static_cast<std::uint64_t>(static_cast<std::int64_t>(fy));
  const std::uint64_t iz = static_cast<std::uint64_t>(static_cast<std::int64_t>(fz));
  const double tx = fade(p.x() - fx), ty = fade(p.y() - fy), tz = fade(p.z() - fz);
  const std::uint64_t hx[2] = {ix * 0x9e3779b97f4a7c15ULL, (ix + 1) * 0x9e3779b97f4a7c15ULL};
  const std::uint64_t hy[2] = {iy * 0xc2b2ae3d27d4eb4fULL, (iy + 1) * 0xc2b2ae3d27d4eb4fULL};
  const std::uint64_t hz[2] = {iz * 0x165667b19e3779f9ULL, (iz + 1) * 0x165667b19e3779f9ULL};
  auto val = [&](int a, int b, int c) {
    return static_cast<double>(mix64(seed ^ hx[a] ^ hy[b] ^ hz[c]) >> 11) * 0x1.0p-53;
  };
  double c[2][2];
  for (int dz = 0; dz < 2; ++dz)
    for (int dy = 0; dy < 2; ++dy) {
      const double a = val(0, dy, dz), b = val(1, dy, dz);
      c[dz][dy] = a + (b - a) * tx;
    }
  const double y0 = c[0][0] + (c[0][1] - c[0][0]) * ty;
  const double y1 = c[1][0] + (c[1][1] - c[1][0]) * ty;
  return y0 + (y1 - y0) * tz;
}

/// Three independent value noises in [0, 1] from one lattice hash (21 bits each), for colour tints.
inline Vec3 value_noise3(const Vec3& p, std::uint64_t seed) {
  const double fx = std::floor(p.x()), fy = std::floor(p.y()), fz = std::floor(p.z());
  const std::int64_t ix = static_cast<std::int64_t>(fx), iy = static_cast<std::int64_t>(fy), iz = static_cast<std::int64_t>(fz);
  const double w[3] = {fade(p.x() - fx), fade(p.y() - fy), fade(p.z() - fz)};
  Vec3 acc = Vec3::Zero();
  for (int c = 0; c < 8; ++c) {
    const int dx = c & 1, dy = (c >> 1) & 1, dz = (c >> 2) & 1;
    std::uint64_t h = seed;
    h ^= static_cast<std::uint64_t>(ix + dx) * 0x9e3779b97f4a7c15ULL;
    h ^= static_cast<std::uint64_t>(iy + dy) * 0xc2b2ae3d27d4eb4fULL;
    h ^= static_cast<std::uint64_t>(iz + dz) * 0x165667b19e3779f9ULL;
    h = mix64(h);
    const double weight = (dx ? w[0] : 1 - w[0]) * (dy ? w[1] : 1 - w[1]) * (dz ? w[2] : 1 - w[2]);
    const double k = 0x1.0p-21;
    acc += weight * Vec3(static_cast<double>(h & 0x1fffff) * k, static_cast<double>((h >> 21) & 0x1fffff) * k,
                         static_cast<double>((h >> 42) & 0x1fffff) * k);
  }
  return acc;
}

/// Fractal sum of `octaves` value noises at frequencies 1, 2, 4, ... with amplitudes 1, 1/2, ...,
/// normalised to [0, 1] (mean 0.5).
inline double fbm(const Vec3& p, int octaves, std::uint64_t seed) {
  double sum = 0, amp = 1, norm = 0, f = 1;
  for (int o = 0; o < octaves; ++o) {
    sum += amp * value_noise(p * f, hash_combine(seed, static_cast<std::uint64_t>(o)));
    norm += amp;
    amp *= 0.5;
    f *= 2.0;
  }
  return sum / norm;
}

/// C1 smoothstep from 0 at e0 to 1 at e1.
inline double smoothstep(double e0, double e1, double x) {
  const double t = std::clamp((x - e0) / (e1 - e0), 0.0, 1.0);
  return t * t * (3.0 - 2.0 * t);
}

/// A smooth bump of half-width w centred at 0: (1 + cos(pi d / w)) / 2 for |d| < w, else 0.
inline double bump(double d, double w) {
  const double a = std::abs(d) / w;
  return a >= 1.0 ? 0.0 : 0.5 * (1.0 + std::cos(3.14159265358979323846 * a));
}

/// A periodic soft rectangle in [0, 1]: 1 over a fraction `duty` of each period, with smooth
/// edges `soft` (in units of the period) wide, centred on the middle of each period.
inline double soft_pulse(double x, double period, double duty, double soft) {
  const double t = x / period - std::floor(x / period);
  const double a = 0.5 * (1.0 - duty), b = 0.5 * (1.0 + duty);
  return smoothstep(a - soft, a + soft, t) * (1.0 - smoothstep(b - soft, b + soft, t));
}

enum class MaterialKind : std::uint8_t { ground, facade, car, pedestrian, sky };

/// The parameters of one surface's texture. Units are metres of the surface's own frame.
struct Material {
  MaterialKind kind = MaterialKind::facade;
  std::uint64_t seed = 0;
  Vec3 base{0.5, 0.5, 0.5};    ///< main colour
  Vec3 accent{0.2, 0.2, 0.3};  ///< windows, lane markings, trousers, ...
  Vec3 scale{1, 1, 1};         ///< noise cell size along the frame's x, y, z (anisotropy)
  double period_h = 3.5;       ///< facade: window period along the facade
  double period_v = 3.2;       ///< facade: window (storey) period in height
  Vec3 size{1, 1, 1};          ///< objects: box extents (width x, height y, length z)
  double road_half_width = 7;  ///< ground: |x| of the kerb
  double lane_width = 3.5;     ///< ground: distance between lane lines
};

namespace detail {

inline Vec3 clamp01(const Vec3& c) { return c.cwiseMax(0.02).cwiseMin(0.98); }

inline Vec3 tint(const Vec3& p, std::uint64_t seed, double amount) {
  return Vec3::Ones() + amount * (value_noise3(p, hash_combine(seed, 101)) - Vec3::Constant(0.5));
}

inline Vec3 shade_ground(const Material& m, const Vec3& p) {
  // Seen at grazing angles, the ground compresses strongly in the image (along z most, and along x
  // at the sides of the road), so its texture is smooth: coarse asphalt noise (the scene's cells are
  // 1.5 m across and 2 m along the road), wide lane lines with a cosine profile, a soft kerb, a
  // sidewalk of lighter, coarser noise. The noise must not be much longer along the road than
  // across: under forward motion the ground's flow runs along the road, and a pattern that is
  // constant in that direction (like the lane lines) shows no motion, so its depth is unobservable
  // (with cells 10 m long the learnt road depth drifted to the far limit; examples/train/README.md).
  const Vec3 q(p.x() / m.scale.x(), p.y() / m.scale.y(), p.z() / m.scale.z());
  const double n = fbm(q, 3, m.seed);
  const double ax = std::abs(p.x());
  const double side = smoothstep(m.road_half_width - 0.3, m.road_half_width + 0.3, ax);
  const Vec3 asphalt = m.base * (0.6 + 0.8 * n);
  Vec3 c = asphalt;
  if (side > 0.0) {
    const Vec3 sidewalk = Vec3(0.62, 0.58, 0.52) * (0.65 + 0.5 * fbm(q * 0.5, 2, hash_combine(m.seed, 9)));
    c = asphalt * (1.0 - side) + sidewalk * side;
  }
  double mark = bump(ax - (m.road_half_width - 0.45), 0.3);  // edge lines
  for (int k = 1; (k - 0.5) * m.lane_width < m.road_half_width - 1.0; ++k)  // lines between lanes
    mark = std::max(mark, bump(ax - (k - 0.5) * m.lane_width, 0.3));
  c += 0.6 * mark * (1.0 - side) * (m.accent * (0.85 + 0.3 * n) - c);
  return clamp01(c.cwiseProduct(tint(q * 0.25, m.seed, 0.12)));
}

inline Vec3 shade_facade(const Material& m, const Vec3& p, int axis) {
  // Walls facing the road (normal along x) are seen at grazing angles: ribbon windows (storeys,
  // varying with height y only) and pilasters far apart along z. Walls facing along the street
  // (normal along z) are seen head-on and also get window columns.
  const Vec3 q(p.x() / m.scale.x(), p.y() / m.scale.y(), p.z() / m.scale.z());
  const double n = fbm(q, 3, m.seed);
  double win = soft_pulse(p.y(), m.period_v, 0.45, 0.1);
  if (axis == 0)
    win *= 1.0 - 0.7 * soft_pulse(p.z(), 3.0 * m.period_h, 0.2, 0.15);
  else
    win *= soft_pulse(p.x(), m.period_h, 0.55, 0.22);
  Vec3 c = m.base * (0.7 + 0.6 * n);
  if (win > 0.0) {
    const Vec3 glass = m.accent * (0.6 + 0.8 * fbm(q * 0.5, 2, hash_combine(m.seed, 7)));
    c += win * (glass - c);
  }
  return clamp01(c.cwiseProduct(tint(q * 0.3, m.seed, 0.2)));
}

inline Vec3 shade_car(const Material& m, const Vec3& p, int axis) {
  // Body colour with noise; a band of windows in the upper part (all around, with pillars on the
  // front and back faces) and a dark band of tyres low on the sides. The long sides are often seen
  // at grazing angles, so along the length (z) only the noise varies, slowly.
  const Vec3 q(p.x() / m.scale.x(), p.y() / m.scale.y(), p.z() / m.scale.z());
  const double n = fbm(q, 3, m.seed);
  const double yr = (p.y() + 0.5 * m.size.y()) / m.size.y();  // 0 at the roof, 1 at the bottom
  const Vec3 body = m.base * (0.75 + 0.5 * n);
  double win = smoothstep(0.04, 0.22, yr) * (1.0 - smoothstep(0.34, 0.52, yr));
  if (axis == 2) win *= 1.0 - smoothstep(0.3, 0.45, std::abs(p.x() / m.size.x()));
  if (axis == 1) win = 0.0;
  const Vec3 glass = m.accent * (0.7 + 0.6 * n);
  Vec3 c = body + win * (glass - body);
  const double tyre = axis == 0 ? smoothstep(0.68, 0.88, yr) : 0.0;
  c += tyre * (Vec3(0.1, 0.1, 0.11) * (0.8 + 0.4 * n) - c);
  return clamp01(c.cwiseProduct(tint(q * 0.5, m.seed, 0.2)));
}

inline Vec3 shade_pedestrian(const Material& m, const Vec3& p) {
  const Vec3 q(p.x() / m.scale.x(), p.y() / m.scale.y(), p.z() / m.scale.z());
  const double n = fbm(q, 2, m.seed);
  const double yr = (p.y() + 0.5 * m.size.y()) / m.size.y();
  const double legs = smoothstep(0.42, 0.55, yr);
  const double head = 1.0 - smoothstep(0.08, 0.17, yr);
  Vec3 c = m.base * (0.75 + 0.5 * n);
  c += legs * (m.accent * (0.75 + 0.5 * n) - c);
  c += head * (Vec3(0.8, 0.62, 0.5) * (0.85 + 0.3 * n) - c);
  return clamp01(c);
}

inline Vec3 shade_sky(const Material& m, const Vec3& dir) {
  const double elev = -dir.y();  // y points down
  const double g = smoothstep(-0.05, 0.5, elev);
  const Vec3 horizon(0.78, 0.82, 0.88), zenith(0.32, 0.5, 0.82);
  Vec3 c = horizon + g * (zenith - horizon);
  const double cloud = fbm(dir * 6.0, 4, m.seed);
  c += smoothstep(0.35, 0.75, cloud) * 0.8 * (Vec3(0.95, 0.95, 0.97) - c);
  return clamp01(c);
}

}  // namespace detail

/// The colour (linear RGB in [0, 1]) of material `m` at point `p` of its own frame; `axis` is the
/// frame axis (0 x, 1 y, 2 z) of the face's normal. For the sky, `p` is the unit direction.
inline Vec3 shade(const Material& m, const Vec3& p, int axis) {
  switch (m.kind) {
    case MaterialKind::ground:
      return detail::shade_ground(m, p);
    case MaterialKind::facade:
      return detail::shade_facade(m, p, axis);
    case MaterialKind::car:
      return detail::shade_car(m, p, axis);
    case MaterialKind::pedestrian:
      return detail::shade_pedestrian(m, p);
    case MaterialKind::sky:
    default:
      return detail::shade_sky(m, p);
  }
}

}  // namespace insta_dm::synthetic
