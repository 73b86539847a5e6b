// tests/test_inverse_warp_independent.cpp: an independent check of the dense inverse warp (paper
// eq. 2) and its analytic backward, derived from the formulas rather than from the library's kernel.
//
// A naive reference, templated on the scalar, follows the formulas literally: for every target
// pixel p = (x, y), X = D(p) K^-1 [x, y, 1]^T, Y = Rx(rx) Ry(ry) Rz(rz) X + t, P = K Y,
// Z = max(P_z, min_depth), p_s = (P_x / Z, P_y / Z), then align_corners bilinear sampling with
// zeros (or border) padding; valid iff p_s lies in [0, W-1] x [0, H-1]. Instantiated with
// ceres::Jet it gives exact derivatives, which the library's inverse_warp_backward must match.
// Further sections pin the documented edge semantics (padding at the border, NaN and
// non-positive depth, the Z clamp), float vs double agreement, strided views, overwrite (not
// accumulate) semantics of the gradient buffers, and thread-count independence.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include <catch2/catch.hpp>
#include <ceres/jet.h>
#include <Eigen/Dense>

#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/parallel.hpp>

namespace {

using insta_dm::Index;
using insta_dm::Padding;
using insta_dm::TensorView;

// ---------------------------------------------------------------------------------------------
// Problem: all inputs and upstream gradients, contiguous, in double.

struct Problem {
  Index B = 2, C = 3, H = 6, W = 9, Cr = 2;
  std::vector<double> image, depth, pose, K, ref;  // (B,C,H,W) (B,1,H,W) (B,6) (B,3,3) (B,Cr,H,W)
  std::vector<double> g_warped, g_cdepth, g_ref;   // upstream gradients of the three outputs
  double min_depth = 1e-3;
  Padding padding = Padding::zeros;

  std::size_t at_img(Index b, Index c, Index y, Index x) const {
    return static_cast<std::size_t>(((b * C + c) * H + y) * W + x);
  }
  std::size_t at_ref(Index b, Index c, Index y, Index x) const {
    return static_cast<std::size_t>(((b * Cr + c) * H + y) * W + x);
  }
  std::size_t at_px(Index b, Index y, Index x) const { return static_cast<std::size_t>((b * H + y) * W + x); }
};

double scalar_of(double x) { return x; }
template <int N>
double scalar_of(const ceres::Jet<double, N>& j) {
  return j.a;
}

template <class S>
using M3 = std::array<std::array<S, 3>, 3>;

template <class S>
M3<S> matmul(const M3<S>& a, const M3<S>& b) {
  M3<S> r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      S acc(0);
      for (int k = 0; k < 3; ++k) acc += a[i][k] * b[k][j];
      r[i][j] = acc;
    }
  return r;
}

// Elementary rotations written out here, not taken from se3.hpp.
template <class S>
M3<S> my_rot_x(const S& a) {
  using std::cos;
  using std::sin;
  const S c = cos(a), s = sin(a);
  return {{{S(1), S(0), S(0)}, {S(0), c, -s}, {S(0), s, c}}};
}
template <class S>
M3<S> my_rot_y(const S& a) {
  using std::cos;
  using std::sin;
  const S c = cos(a), s = sin(a);
  return {{{c, S(0), s}, {S(0), S(1), S(0)}, {-s, S(0), c}}};
}
template <class S>
M3<S> my_rot_z(const S& a) {
  using std::cos;
  using std::sin;
  const S c = cos(a), s = sin(a);
  return {{{c, -s, S(0)}, {s, c, S(0)}, {S(0), S(0), S(1)}}};
}

// align_corners bilinear lookup in a contiguous H x W plane.
template <class S>
S my_bilinear(const S* plane, Index H, Index W, S u, S v, Padding padding) {
  double uu = scalar_of(u), vv = scalar_of(v);
  if (!(std::isfinite(uu) && std::isfinite(vv))) return S(0);
  if (padding == Padding::border) {
    if (uu < 0) u = S(0);
    if (uu > double(W - 1)) u = S(double(W - 1));
    if (vv < 0) v = S(0);
    if (vv > double(H - 1)) v = S(double(H - 1));
    uu = scalar_of(u);
    vv = scalar_of(v);
  } else if (uu <= -1.0 || uu >= double(W) || vv <= -1.0 || vv >= double(H)) {
    return S(0);
  }
  const Index x0 = static_cast<Index>(std::floor(uu)), y0 = static_cast<Index>(std::floor(vv));
  const S wx = u - double(x0), wy = v - double(y0);
  S acc(0);
  for (int dy = 0; dy < 2; ++dy)
    for (int dx = 0; dx < 2; ++dx) {
      Index xi = x0 + dx, yi = y0 + dy;
      const S w = (dx ? wx : S(1) - wx) * (dy ? wy : S(1) - wy);
      if (xi < 0 || xi >= W || yi < 0 || yi >= H) {
        if (padding == Padding::zeros) continue;
        xi = std::min(std::max(xi, Index(0)), W - 1);
        yi = std::min(std::max(yi, Index(0)), H - 1);
      }
      acc += w * plane[yi * W + xi];
    }
  return acc;
}

template <class S>
struct RefResult {
  std::vector<S> warped, cdepth, sref, us, vs;
  std::vector<double> valid, u, v;
  std::vector<int> clamped;
};

// The naive reference. K is data (double), everything else may carry derivatives.
template <class S>
RefResult<S> reference_inverse_warp(const Problem& p, const std::vector<S>& image, const std::vector<S>& depth,
                                    const std::vector<S>& pose, const std::vector<S>& ref) {
  const Index B = p.B, C = p.C, H = p.H, W = p.W, Cr = p.Cr;
  RefResult<S> r;
  r.warped.assign(static_cast<std::size_t>(B * C * H * W), S(0));
  r.sref.assign(static_cast<std::size_t>(B * Cr * H * W), S(0));
  r.cdepth.assign(static_cast<std::size_t>(B * H * W), S(0));
  r.us = r.vs = r.cdepth;
  r.valid.assign(static_cast<std::size_t>(B * H * W), 0.0);
  r.u = r.v = r.valid;
  r.clamped.assign(static_cast<std::size_t>(B * H * W), 0);
  for (Index b = 0; b < B; ++b) {
    Eigen::Matrix3d Kd;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) Kd(i, j) = p.K[static_cast<std::size_t>(b * 9 + i * 3 + j)];
    const Eigen::Matrix3d Kinv = Kd.inverse();  // general inverse, not the library's closed form
    const S* xi = &pose[static_cast<std::size_t>(b * 6)];
    const M3<S> R = matmul(matmul(my_rot_x(xi[3]), my_rot_y(xi[4])), my_rot_z(xi[5]));
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        const std::size_t px = p.at_px(b, y, x);
        const S d = depth[px];
        const Eigen::Vector3d ray = Kinv * Eigen::Vector3d(double(x), double(y), 1.0);
        S X[3], Y[3], P[3];
        for (int i = 0; i < 3; ++i) X[i] = d * ray(i);
        for (int i = 0; i < 3; ++i) Y[i] = R[i][0] * X[0] + R[i][1] * X[1] + R[i][2] * X[2] + xi[i];
        for (int i = 0; i < 3; ++i) P[i] = Kd(i, 0) * Y[0] + Kd(i, 1) * Y[1] + Kd(i, 2) * Y[2];
        const bool clamped = !(scalar_of(P[2]) > p.min_depth);
        const S Z = clamped ? S(p.min_depth) : P[2];
        const S u = P[0] / Z, v = P[1] / Z;
        r.clamped[px] = clamped;
        r.cdepth[px] = Z;
        r.us[px] = u;
        r.vs[px] = v;
        r.u[px] = scalar_of(u);
        r.v[px] = scalar_of(v);
        r.valid[px] = (r.u[px] >= 0 && r.u[px] <= double(W - 1) && r.v[px] >= 0 && r.v[px] <= double(H - 1)) ? 1 : 0;
        for (Index c = 0; c < C; ++c)
          r.warped[p.at_img(b, c, y, x)] = my_bilinear(&image[p.at_img(b, c, 0, 0)], H, W, u, v, p.padding);
        for (Index c = 0; c < Cr; ++c)
          r.sref[p.at_ref(b, c, y, x)] = my_bilinear(&ref[p.at_ref(b, c, 0, 0)], H, W, u, v, p.padding);
      }
  }
  return r;
}

template <class S>
std::vector<S> to_const(const std::vector<double>& v) {
  std::vector<S> r;
  r.reserve(v.size());
  for (double x : v) r.push_back(S(x));
  return r;
}

RefResult<double> reference_values(const Problem& p) {
  return reference_inverse_warp<double>(p, p.image, p.depth, p.pose, p.ref);
}

double frac_distance(double a) { return std::abs(a - std::round(a)); }

// A random problem with generic geometry: projected coordinates kept away from integers and P_z
// away from the clamp, so that every output is smooth at the sample.
Problem make_problem(std::uint64_t seed, double dmin = 2.0, double dmax = 6.0, double min_depth = 1e-3,
                     Padding padding = Padding::zeros, double tmax = 0.15, double rmax = 0.05, double skew = 0.0) {
  Problem p;
  p.min_depth = min_depth;
  p.padding = padding;
  std::mt19937_64 rng(seed);
  auto U = [&](double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(rng); };
  const Index B = p.B, C = p.C, H = p.H, W = p.W, Cr = p.Cr;
  p.K.assign(static_cast<std::size_t>(B * 9), 0.0);
  p.pose.assign(static_cast<std::size_t>(B * 6), 0.0);
  for (Index b = 0; b < B; ++b) {
    double* K = &p.K[static_cast<std::size_t>(b * 9)];
    K[0] = double(W) * U(0.9, 1.1);
    K[4] = double(W) * U(0.9, 1.1);
    K[1] = skew * double(b + 1);
    K[2] = double(W - 1) / 2 + U(-0.3, 0.3);
    K[5] = double(H - 1) / 2 + U(-0.3, 0.3);
    K[8] = 1;
    for (int k = 0; k < 3; ++k) p.pose[static_cast<std::size_t>(b * 6 + k)] = U(-tmax, tmax);
    for (int k = 3; k < 6; ++k) p.pose[static_cast<std::size_t>(b * 6 + k)] = U(-rmax, rmax);
  }
  auto fill = [&](std::vector<double>& v, std::size_t n, double lo, double hi) {
    v.resize(n);
    for (auto& x : v) x = U(lo, hi);
  };
  fill(p.image, static_cast<std::size_t>(B * C * H * W), 0.0, 1.0);
  fill(p.ref, static_cast<std::size_t>(B * Cr * H * W), 1.0, 5.0);
  fill(p.g_warped, p.image.size(), -1.0, 1.0);
  fill(p.g_ref, p.ref.size(), -1.0, 1.0);
  fill(p.g_cdepth, static_cast<std::size_t>(B * H * W), -1.0, 1.0);
  p.depth.assign(static_cast<std::size_t>(B * H * W), 0.0);
  // Draw every depth until its pixel is generic: projected coordinates kMargin px from integers and
  // the unclamped P_z kMargin from min_depth, so library, reference, float and double all take the
  // same branches (floor and clamp) at every pixel. (Some pixels cannot be pushed much further:
  // near the epipole p_s barely moves with depth.)
  constexpr double kMargin = 2e-3;
  Problem unclamped = p;
  unclamped.min_depth = -std::numeric_limits<double>::infinity();  // cdepth is then P_z itself
  for (std::size_t i = 0; i < p.depth.size(); ++i) {
    bool ok = false;
    for (int attempt = 0; attempt < 10000 && !ok; ++attempt) {
      p.depth[i] = unclamped.depth[i] = U(dmin, dmax);
      const auto r = reference_values(p);
      const double Pz = reference_values(unclamped).cdepth[i];
      ok = frac_distance(r.u[i]) > kMargin && frac_distance(r.v[i]) > kMargin && std::abs(Pz - min_depth) > kMargin;
    }
    INFO("pixel " << i << " has no generic depth in [" << dmin << ", " << dmax << "]");
    REQUIRE(ok);
  }
  return p;
}

// ---------------------------------------------------------------------------------------------
// Running the library on contiguous copies of a problem.

template <class T>
std::vector<T> cast_vec(const std::vector<double>& v) {
  return std::vector<T>(v.begin(), v.end());
}

template <class T>
struct LibResult {
  std::vector<T> warped, valid, cdepth, sref;
  std::vector<T> g_image, g_depth, g_pose, g_ref;
};

template <class T>
insta_dm::InverseWarpInputs<T> make_inputs(const Problem& p, const std::vector<T>& image, const std::vector<T>& depth,
                                           const std::vector<T>& pose, const std::vector<T>& K,
                                           const std::vector<T>& ref) {
  insta_dm::InverseWarpInputs<T> in;
  in.image = TensorView<const T, 4>(image.data(), {p.B, p.C, p.H, p.W});
  in.depth = TensorView<const T, 4>(depth.data(), {p.B, 1, p.H, p.W});
  in.pose = TensorView<const T, 2>(pose.data(), {p.B, 6});
  in.K = TensorView<const T, 3>(K.data(), {p.B, 3, 3});
  if (p.Cr > 0) in.ref_map = TensorView<const T, 4>(ref.data(), {p.B, p.Cr, p.H, p.W});
  return in;
}

template <class T>
LibResult<T> run_library(const Problem& p, bool backward = true) {
  const auto image = cast_vec<T>(p.image), depth = cast_vec<T>(p.depth), pose = cast_vec<T>(p.pose),
             K = cast_vec<T>(p.K), ref = cast_vec<T>(p.ref);
  const auto gw = cast_vec<T>(p.g_warped), gz = cast_vec<T>(p.g_cdepth), gr = cast_vec<T>(p.g_ref);
  const auto in = make_inputs<T>(p, image, depth, pose, K, ref);
  insta_dm::Options opt;
  opt.min_depth = p.min_depth;
  opt.padding = p.padding;
  LibResult<T> r;
  r.warped.assign(image.size(), T(-7));
  r.sref.assign(ref.size(), T(-7));
  r.valid.assign(depth.size(), T(-7));
  r.cdepth.assign(depth.size(), T(-7));
  insta_dm::InverseWarpOutputs<T> out;
  out.warped = TensorView<T, 4>(r.warped.data(), {p.B, p.C, p.H, p.W});
  out.valid = TensorView<T, 4>(r.valid.data(), {p.B, 1, p.H, p.W});
  out.computed_depth = TensorView<T, 4>(r.cdepth.data(), {p.B, 1, p.H, p.W});
  if (p.Cr > 0) out.sampled_ref = TensorView<T, 4>(r.sref.data(), {p.B, p.Cr, p.H, p.W});
  insta_dm::inverse_warp(in, out, opt);
  if (!backward) return r;
  insta_dm::InverseWarpGradOutputs<T> go;
  go.warped = TensorView<const T, 4>(gw.data(), {p.B, p.C, p.H, p.W});
  go.computed_depth = TensorView<const T, 4>(gz.data(), {p.B, 1, p.H, p.W});
  if (p.Cr > 0) go.sampled_ref = TensorView<const T, 4>(gr.data(), {p.B, p.Cr, p.H, p.W});
  r.g_image.assign(image.size(), T(0));
  r.g_depth.assign(depth.size(), T(0));
  r.g_pose.assign(pose.size(), T(0));
  r.g_ref.assign(ref.size(), T(0));
  insta_dm::InverseWarpGradInputs<T> gi;
  gi.image = TensorView<T, 4>(r.g_image.data(), {p.B, p.C, p.H, p.W});
  gi.depth = TensorView<T, 4>(r.g_depth.data(), {p.B, 1, p.H, p.W});
  gi.pose = TensorView<T, 2>(r.g_pose.data(), {p.B, 6});
  if (p.Cr > 0) gi.ref_map = TensorView<T, 4>(r.g_ref.data(), {p.B, p.Cr, p.H, p.W});
  insta_dm::InverseWarpWorkspace ws;
  insta_dm::inverse_warp_backward(in, go, gi, ws, opt);
  return r;
}

// ---------------------------------------------------------------------------------------------
// Exact gradients of L = <g_warped, warped> + <g_cdepth, computed_depth> + <g_ref, sampled_ref>
// from the Jet reference.

struct RefGrads {
  std::vector<double> image, depth, pose, ref;
};

template <int HW>
RefGrads reference_gradients(const Problem& p) {
  REQUIRE(p.H * p.W == HW);
  RefGrads g;
  // Pass 1: Jet<7>, slots 0..5 = pose of the pixel's batch, slot 6 = the pixel's own depth. Each
  // target pixel depends only on its own depth and its batch's pose, so this is exact.
  {
    using J = ceres::Jet<double, 7>;
    std::vector<J> depth, pose;
    for (double d : p.depth) depth.emplace_back(d, 6);
    for (std::size_t i = 0; i < p.pose.size(); ++i) pose.emplace_back(p.pose[i], static_cast<int>(i % 6));
    const auto r = reference_inverse_warp<J>(p, to_const<J>(p.image), depth, pose, to_const<J>(p.ref));
    g.depth.assign(p.depth.size(), 0.0);
    g.pose.assign(p.pose.size(), 0.0);
    for (Index b = 0; b < p.B; ++b)
      for (Index y = 0; y < p.H; ++y)
        for (Index x = 0; x < p.W; ++x) {
          Eigen::Matrix<double, 7, 1> dL = p.g_cdepth[p.at_px(b, y, x)] * r.cdepth[p.at_px(b, y, x)].v;
          for (Index c = 0; c < p.C; ++c) dL += p.g_warped[p.at_img(b, c, y, x)] * r.warped[p.at_img(b, c, y, x)].v;
          for (Index c = 0; c < p.Cr; ++c) dL += p.g_ref[p.at_ref(b, c, y, x)] * r.sref[p.at_ref(b, c, y, x)].v;
          g.depth[p.at_px(b, y, x)] = dL(6);
          for (int k = 0; k < 6; ++k) g.pose[static_cast<std::size_t>(b * 6 + k)] += dL(k);
        }
  }
  // Pass 2: Jet<H*W>, slot j*W+i = image (and ref map) pixel (j, i) of every (b, c) plane. Plane
  // (b, c) of warped depends only on plane (b, c) of the image, so this is the full transpose.
  {
    using J = ceres::Jet<double, HW>;
    std::vector<J> image, ref;
    for (std::size_t i = 0; i < p.image.size(); ++i) image.emplace_back(p.image[i], static_cast<int>(i % HW));
    for (std::size_t i = 0; i < p.ref.size(); ++i) ref.emplace_back(p.ref[i], static_cast<int>(i % HW));
    const auto r = reference_inverse_warp<J>(p, image, to_const<J>(p.depth), to_const<J>(p.pose), ref);
    g.image.assign(p.image.size(), 0.0);
    g.ref.assign(p.ref.size(), 0.0);
    for (Index b = 0; b < p.B; ++b) {
      for (Index c = 0; c < p.C; ++c) {
        Eigen::Matrix<double, HW, 1> acc = Eigen::Matrix<double, HW, 1>::Zero();
        for (Index y = 0; y < p.H; ++y)
          for (Index x = 0; x < p.W; ++x) acc += p.g_warped[p.at_img(b, c, y, x)] * r.warped[p.at_img(b, c, y, x)].v;
        for (int k = 0; k < HW; ++k) g.image[p.at_img(b, c, 0, 0) + static_cast<std::size_t>(k)] = acc(k);
      }
      for (Index c = 0; c < p.Cr; ++c) {
        Eigen::Matrix<double, HW, 1> acc = Eigen::Matrix<double, HW, 1>::Zero();
        for (Index y = 0; y < p.H; ++y)
          for (Index x = 0; x < p.W; ++x) acc += p.g_ref[p.at_ref(b, c, y, x)] * r.sref[p.at_ref(b, c, y, x)].v;
        for (int k = 0; k < HW; ++k) g.ref[p.at_ref(b, c, 0, 0) + static_cast<std::size_t>(k)] = acc(k);
      }
    }
  }
  return g;
}

// The explicit transpose of the (linear in the image) warp, from the double reference's
// coordinates: grad_I[tap] += g * weight. A second, Jet-free derivation of the image gradient.
std::vector<double> explicit_transpose(const Problem& p, const RefResult<double>& r, const std::vector<double>& g_up,
                                       Index channels) {
  std::vector<double> out(static_cast<std::size_t>(p.B * channels * p.H * p.W), 0.0);
  for (Index b = 0; b < p.B; ++b)
    for (Index y = 0; y < p.H; ++y)
      for (Index x = 0; x < p.W; ++x) {
        const std::size_t px = p.at_px(b, y, x);
        // A unit image at each tap gives the tap's weight: sample a one-hot plane (HW <= 64 here).
        for (Index j = 0; j < p.H; ++j)
          for (Index i = 0; i < p.W; ++i) {
            std::vector<double> onehot(static_cast<std::size_t>(p.H * p.W), 0.0);
            onehot[static_cast<std::size_t>(j * p.W + i)] = 1.0;
            const double w = my_bilinear<double>(onehot.data(), p.H, p.W, r.u[px], r.v[px], p.padding);
            if (w == 0) continue;
            for (Index c = 0; c < channels; ++c) {
              const std::size_t up = static_cast<std::size_t>(((b * channels + c) * p.H + y) * p.W + x);
              out[static_cast<std::size_t>(((b * channels + c) * p.H + j) * p.W + i)] += g_up[up] * w;
            }
          }
      }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Comparison helpers.

template <class A, class Bv>
double max_abs_diff(const std::vector<A>& got, const std::vector<Bv>& want, std::size_t* worst = nullptr) {
  REQUIRE(got.size() == want.size());
  double err = 0;
  for (std::size_t i = 0; i < got.size(); ++i) {
    const double e = std::abs(double(got[i]) - double(want[i]));
    if (!(e <= err)) {
      err = e;
      if (worst) *worst = i;
    }
  }
  return err;
}
template <class Bv>
double scale_of(const std::vector<Bv>& want) {
  double s = 1;
  for (const auto& w : want) s = std::max(s, std::abs(double(w)));
  return s;
}

#define CHECK_CLOSE_VEC(got, want, rtol)                                                                         \
  do {                                                                                                           \
    std::size_t worst_ = 0;                                                                                      \
    const double err_ = max_abs_diff(got, want, &worst_);                                                        \
    const double scale_ = scale_of(want);                                                                        \
    INFO(#got << " vs " << #want << ": max abs err " << err_ << " (scale " << scale_ << ") at flat index "      \
              << worst_ << ": got " << double((got)[worst_]) << ", want " << double((want)[worst_]));           \
    CHECK(err_ <= (rtol)*scale_);                                                                                \
  } while (0)

template <class T>
bool same_bits(T a, T b) {
  return std::memcmp(&a, &b, sizeof(T)) == 0;
}

template <class T>
bool bitwise_equal(const std::vector<T>& a, const std::vector<T>& b, std::size_t* first = nullptr) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (!same_bits(a[i], b[i])) {
      if (first) *first = i;
      return false;
    }
  return true;
}

#define CHECK_BITWISE(a, b)                                                                    \
  do {                                                                                         \
    std::size_t first_ = 0;                                                                    \
    const bool eq_ = bitwise_equal(a, b, &first_);                                             \
    INFO(#a << " vs " << #b << " first difference at flat index " << first_ << " of "          \
            << (a).size());                                                                    \
    CHECK(eq_);                                                                                \
  } while (0)

template <class T>
void check_forward_against_reference(const Problem& p, const LibResult<T>& lib, double rtol) {
  const auto r = reference_values(p);
  CHECK_CLOSE_VEC(lib.warped, r.warped, rtol);
  CHECK_CLOSE_VEC(lib.cdepth, r.cdepth, rtol);
  CHECK_CLOSE_VEC(lib.sref, r.sref, rtol);
  CHECK_CLOSE_VEC(lib.valid, r.valid, 0.0);
}

template <int HW>
void check_backward_against_reference(const Problem& p, const LibResult<double>& lib, double rtol) {
  const auto g = reference_gradients<HW>(p);
  CHECK_CLOSE_VEC(lib.g_image, g.image, rtol);
  CHECK_CLOSE_VEC(lib.g_depth, g.depth, rtol);
  CHECK_CLOSE_VEC(lib.g_pose, g.pose, rtol);
  CHECK_CLOSE_VEC(lib.g_ref, g.ref, rtol);
}

struct Coverage {
  int valid = 0, invalid = 0, partial = 0, clamped = 0, clamped_inside = 0;
};
Coverage coverage_of(const Problem& p) {
  const auto r = reference_values(p);
  Coverage cv;
  for (std::size_t i = 0; i < r.valid.size(); ++i) {
    (r.valid[i] != 0 ? cv.valid : cv.invalid)++;
    const bool in_band_u = (r.u[i] > -1 && r.u[i] < 0) || (r.u[i] > double(p.W - 1) && r.u[i] < double(p.W));
    const bool in_band_v = (r.v[i] > -1 && r.v[i] < 0) || (r.v[i] > double(p.H - 1) && r.v[i] < double(p.H));
    if (in_band_u || in_band_v) cv.partial++;
    if (r.clamped[i]) {
      cv.clamped++;
      if (r.valid[i] != 0) cv.clamped_inside++;
    }
  }
  return cv;
}

constexpr int kHW = 6 * 9;
constexpr double kTightRel = 1e-11;  // observed: <= 1e-15 relative to the largest entry

}  // namespace

// =============================================================================================
// 1. The library against the naive Jet reference on generic random inputs.

TEST_CASE("independent: inverse_warp forward matches the naive reference (zeros padding)", "[inverse_warp][independent]") {
  for (std::uint64_t seed : {11u, 12u, 13u}) {
    INFO("seed " << seed);
    const Problem p = make_problem(seed);
    const auto cv = coverage_of(p);
    INFO("valid " << cv.valid << " invalid " << cv.invalid << " partial-band " << cv.partial);
    REQUIRE(cv.valid > 0);
    REQUIRE(cv.invalid > 0);  // some pixels leave the image: zeros padding and valid = 0 are exercised
    check_forward_against_reference(p, run_library<double>(p, false), 1e-12);
  }
}

TEST_CASE("independent: inverse_warp_backward matches Jet derivatives (zeros padding)", "[inverse_warp][independent]") {
  for (std::uint64_t seed : {21u, 22u, 23u}) {
    INFO("seed " << seed);
    const Problem p = make_problem(seed);
    REQUIRE(coverage_of(p).partial > 0);  // some samples straddle the image edge
    const auto lib = run_library<double>(p);
    check_forward_against_reference(p, lib, 1e-12);
    check_backward_against_reference<kHW>(p, lib, kTightRel);
  }
}

TEST_CASE("independent: image and ref-map gradients equal the explicit transpose of the warp", "[inverse_warp][independent]") {
  const Problem p = make_problem(31);
  const auto lib = run_library<double>(p);
  const auto r = reference_values(p);
  CHECK_CLOSE_VEC(lib.g_image, explicit_transpose(p, r, p.g_warped, p.C), kTightRel);
  CHECK_CLOSE_VEC(lib.g_ref, explicit_transpose(p, r, p.g_ref, p.Cr), kTightRel);
}

TEST_CASE("independent: forward and backward match the reference under border padding", "[inverse_warp][independent]") {
  for (std::uint64_t seed : {41u, 42u}) {
    INFO("seed " << seed);
    const Problem p = make_problem(seed, 2.0, 6.0, 1e-3, Padding::border, 0.25);
    REQUIRE(coverage_of(p).invalid > 0);
    const auto lib = run_library<double>(p);
    check_forward_against_reference(p, lib, 1e-12);
    check_backward_against_reference<kHW>(p, lib, kTightRel);
  }
}

TEST_CASE("independent: a skewed K (accepted by check_intrinsics) matches the reference too", "[inverse_warp][independent]") {
  // camera.hpp allows K(0, 1) != 0; the kernel then leaves its skew-free fast path.
  for (Padding padding : {Padding::zeros, Padding::border}) {
    INFO("padding " << int(padding));
    const Problem p = make_problem(45, 2.0, 6.0, 1e-3, padding, 0.15, 0.05, 0.4);
    REQUIRE(p.K[1] != 0.0);
    const auto lib = run_library<double>(p);
    check_forward_against_reference(p, lib, 1e-12);
    check_backward_against_reference<kHW>(p, lib, kTightRel);
  }
}

TEST_CASE("independent: the Z clamp: clamped pixels have Z = min_depth and no gradient through Z", "[inverse_warp][independent]") {
  // min_depth = 3 with depths 1.5..6: a good share of pixels clamps yet still projects inside the
  // image, so the clamp's effect on the coordinate gradient is visible (not hidden by zeros).
  const Problem p = make_problem(51, 1.5, 6.0, 3.0);
  const auto cv = coverage_of(p);
  INFO("clamped " << cv.clamped << " of which inside " << cv.clamped_inside);
  REQUIRE(cv.clamped_inside > 5);
  REQUIRE(cv.clamped < p.B * p.H * p.W);
  const auto lib = run_library<double>(p);
  check_forward_against_reference(p, lib, 1e-12);
  check_backward_against_reference<kHW>(p, lib, kTightRel);

  // Only an upstream gradient on computed_depth: dL/dd = g_z dP_z/dd where unclamped, 0 where clamped.
  Problem pz = p;
  std::fill(pz.g_warped.begin(), pz.g_warped.end(), 0.0);
  std::fill(pz.g_ref.begin(), pz.g_ref.end(), 0.0);
  const auto libz = run_library<double>(pz);
  const auto r = reference_values(pz);
  int checked_clamped = 0;
  for (std::size_t i = 0; i < r.clamped.size(); ++i) {
    if (!r.clamped[i]) continue;
    ++checked_clamped;
    INFO("pixel " << i);
    CHECK(libz.cdepth[i] == p.min_depth);
    CHECK(libz.g_depth[i] == 0.0);
  }
  CHECK(checked_clamped == cv.clamped);
  for (double g : libz.g_image) CHECK(g == 0.0);  // overwritten with zeros: no warped upstream
}

TEST_CASE("independent: non-positive depth (and zero depth) follow the formula", "[inverse_warp][independent]") {
  // Depths in [-3, 6]: d < 0 puts the point behind the camera, Z clamps to min_depth.
  const Problem p = make_problem(61, -3.0, 6.0);
  const auto lib = run_library<double>(p);
  check_forward_against_reference(p, lib, 1e-12);
  check_backward_against_reference<kHW>(p, lib, kTightRel);
  int negatives = 0;
  for (std::size_t i = 0; i < p.depth.size(); ++i) {
    if (!(p.depth[i] < -0.2)) continue;
    ++negatives;
    INFO("pixel " << i << " depth " << p.depth[i]);
    CHECK(lib.cdepth[i] == p.min_depth);
    CHECK(lib.valid[i] == 0.0);
    const Index b = static_cast<Index>(i) / (p.H * p.W), yx = static_cast<Index>(i) % (p.H * p.W);
    for (Index c = 0; c < p.C; ++c) CHECK(lib.warped[p.at_img(b, c, 0, 0) + static_cast<std::size_t>(yx)] == 0.0);
    CHECK(lib.g_depth[i] == 0.0);
  }
  CHECK(negatives > 10);

  // d = 0: the point is the target camera centre, P = K t. With t_z = 0.1 > min_depth Z is NOT
  // clamped: p_s = (K t)_{xy} / t_z, the principal point here, inside the image.
  Problem q = make_problem(62);
  for (Index b = 0; b < q.B; ++b) {
    q.pose[static_cast<std::size_t>(b * 6 + 0)] = 0;
    q.pose[static_cast<std::size_t>(b * 6 + 1)] = 0;
    q.pose[static_cast<std::size_t>(b * 6 + 2)] = 0.1;
  }
  q.depth[q.at_px(0, 2, 3)] = 0.0;
  const auto lq = run_library<double>(q, false);
  const std::size_t i = q.at_px(0, 2, 3);
  CHECK(lq.cdepth[i] == Approx(0.1).epsilon(1e-14));
  CHECK(lq.valid[i] == 1.0);
  const double cx = q.K[2], cy = q.K[5];
  const Index x0 = static_cast<Index>(std::floor(cx)), y0 = static_cast<Index>(std::floor(cy));
  const double wx = cx - double(x0), wy = cy - double(y0);
  for (Index c = 0; c < q.C; ++c) {
    const double want = (1 - wx) * (1 - wy) * q.image[q.at_img(0, c, y0, x0)] +
                        wx * (1 - wy) * q.image[q.at_img(0, c, y0, x0 + 1)] +
                        (1 - wx) * wy * q.image[q.at_img(0, c, y0 + 1, x0)] + wx * wy * q.image[q.at_img(0, c, y0 + 1, x0 + 1)];
    CHECK(lq.warped[q.at_img(0, c, 2, 3)] == Approx(want).epsilon(1e-12));
  }
}

TEST_CASE("independent: reproject() and its Jacobians match the Jet reference", "[inverse_warp][independent]") {
  const Problem p = make_problem(71, 1.5, 6.0, 3.0);
  using J = ceres::Jet<double, 7>;
  Eigen::Matrix3d K;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) K(i, j) = p.K[static_cast<std::size_t>(i * 3 + j)];
  Eigen::Matrix<double, 6, 1> xi;
  for (int k = 0; k < 6; ++k) xi(k) = p.pose[static_cast<std::size_t>(k)];
  std::vector<J> pose;
  for (int k = 0; k < 6; ++k) pose.emplace_back(xi(k), k);
  pose.resize(static_cast<std::size_t>(p.B * 6), J(0));
  std::vector<J> depth;
  for (double d : p.depth) depth.emplace_back(d, 6);
  const auto r = reference_inverse_warp<J>(p, to_const<J>(p.image), depth, pose, to_const<J>(p.ref));
  int clamped = 0;
  for (Index y = 0; y < p.H; ++y)
    for (Index x = 0; x < p.W; ++x) {
      const std::size_t px = p.at_px(0, y, x);
      Eigen::Vector3d J_d;
      Eigen::Matrix<double, 3, 6> J_p;
      const Eigen::Vector3d out = insta_dm::reproject<double>(K, xi, Eigen::Vector2d(double(x), double(y)), p.depth[px],
                                                              p.min_depth, J_d, J_p);
      INFO("pixel (" << x << ", " << y << ")");
      CHECK(out(0) == Approx(r.u[px]).epsilon(1e-12));
      CHECK(out(1) == Approx(r.v[px]).epsilon(1e-12));
      CHECK(out(2) == Approx(r.cdepth[px].a).epsilon(1e-12));
      const Eigen::Matrix<double, 7, 1> dZ = r.cdepth[px].v, du = r.us[px].v, dv = r.vs[px].v;
      CHECK((J_p.row(0).transpose() - du.head<6>()).cwiseAbs().maxCoeff() <= 1e-10 * std::max(1.0, du.cwiseAbs().maxCoeff()));
      CHECK((J_p.row(1).transpose() - dv.head<6>()).cwiseAbs().maxCoeff() <= 1e-10 * std::max(1.0, dv.cwiseAbs().maxCoeff()));
      CHECK((J_p.row(2).transpose() - dZ.head<6>()).cwiseAbs().maxCoeff() <= 1e-10 * std::max(1.0, dZ.cwiseAbs().maxCoeff()));
      CHECK(std::abs(J_d(0) - du(6)) <= 1e-10 * std::max(1.0, std::abs(du(6))));
      CHECK(std::abs(J_d(1) - dv(6)) <= 1e-10 * std::max(1.0, std::abs(dv(6))));
      CHECK(std::abs(J_d(2) - dZ(6)) <= 1e-10);
      if (r.clamped[px]) {
        ++clamped;
        CHECK(J_p.row(2).cwiseAbs().maxCoeff() == 0.0);
        CHECK(J_d(2) == 0.0);
      }
    }
  CHECK(clamped > 0);
  CHECK(clamped < p.H * p.W);
}

// =============================================================================================
// 2. Documented edge semantics.

TEST_CASE("independent: border vs zeros padding at the image edge (known answers)", "[inverse_warp][independent]") {
  // Identity rotation, fronto-parallel depth d = 2, fx = fy = 10: P = d [x, y, 1] + K t, so
  // p_s = (x + fx tx / d + cx tz / d, ...) = (x + shift_u, y + shift_v) with tz = 0.
  Problem p;
  p.B = 3;
  p.C = 1;
  p.Cr = 0;
  p.H = 4;
  p.W = 5;
  p.K.clear();
  for (Index b = 0; b < p.B; ++b) {
    const double K[9] = {10, 0, 2.2, 0, 10, 1.4, 0, 0, 1};
    p.K.insert(p.K.end(), K, K + 9);
  }
  // batch 0: shift (-0.3, +0.25); batch 1: shift (+0.3, -0.25); batch 2: shift (-1.5, +0.1)
  p.pose = {-0.06, 0.05, 0, 0, 0, 0, 0.06, -0.05, 0, 0, 0, 0, -0.3, 0.02, 0, 0, 0, 0};
  p.depth.assign(static_cast<std::size_t>(p.B * p.H * p.W), 2.0);
  p.image.resize(static_cast<std::size_t>(p.B * p.H * p.W));
  for (std::size_t i = 0; i < p.image.size(); ++i) p.image[i] = 1.0 + 0.37 * double(i % 20) + 0.011 * double(i);
  const auto I = [&](Index b, Index y, Index x) { return p.image[p.at_img(b, 0, y, x)]; };
  const Index H = p.H, W = p.W;

  Problem pz = p, pb = p;
  pz.padding = Padding::zeros;
  pb.padding = Padding::border;
  const auto lz = run_library<double>(pz, false), lb = run_library<double>(pb, false);
  const auto out = [&](const LibResult<double>& r, Index b, Index y, Index x) { return r.warped[p.at_img(b, 0, y, x)]; };
  const auto val = [&](const LibResult<double>& r, Index b, Index y, Index x) { return r.valid[p.at_px(b, y, x)]; };
  constexpr double eps = 1e-12;

  // batch 0, column 0: u = -0.3, v = y + 0.25.
  for (Index y = 0; y + 1 < H; ++y) {
    INFO("batch 0 row " << y);
    CHECK(out(lz, 0, y, 0) == Approx(0.7 * (0.75 * I(0, y, 0) + 0.25 * I(0, y + 1, 0))).epsilon(eps));
    CHECK(out(lb, 0, y, 0) == Approx(0.75 * I(0, y, 0) + 0.25 * I(0, y + 1, 0)).epsilon(eps));
    CHECK(val(lz, 0, y, 0) == 0.0);
    CHECK(val(lb, 0, y, 0) == 0.0);
    // an interior column is identical under both paddings and valid
    CHECK(out(lz, 0, y, 2) == Approx(0.3 * (0.75 * I(0, y, 1) + 0.25 * I(0, y + 1, 1)) +
                                     0.7 * (0.75 * I(0, y, 2) + 0.25 * I(0, y + 1, 2))).epsilon(eps));
    CHECK(same_bits(out(lz, 0, y, 2), out(lb, 0, y, 2)));
    CHECK(val(lz, 0, y, 2) == 1.0);
  }
  // batch 0, last row: v = H - 0.75 (outside): zeros drops row H, border clamps v to H-1.
  CHECK(out(lz, 0, H - 1, 2) == Approx(0.75 * (0.3 * I(0, H - 1, 1) + 0.7 * I(0, H - 1, 2))).epsilon(eps));
  CHECK(out(lb, 0, H - 1, 2) == Approx(0.3 * I(0, H - 1, 1) + 0.7 * I(0, H - 1, 2)).epsilon(eps));
  CHECK(out(lz, 0, H - 1, 0) == Approx(0.7 * 0.75 * I(0, H - 1, 0)).epsilon(eps));
  CHECK(out(lb, 0, H - 1, 0) == Approx(I(0, H - 1, 0)).epsilon(eps));
  CHECK(val(lz, 0, H - 1, 2) == 0.0);

  // batch 1, last column: u = W - 0.7, v = y - 0.25; first row v = -0.25.
  for (Index y = 1; y < H; ++y) {
    INFO("batch 1 row " << y);
    CHECK(out(lz, 1, y, W - 1) == Approx(0.7 * (0.25 * I(1, y - 1, W - 1) + 0.75 * I(1, y, W - 1))).epsilon(eps));
    CHECK(out(lb, 1, y, W - 1) == Approx(0.25 * I(1, y - 1, W - 1) + 0.75 * I(1, y, W - 1)).epsilon(eps));
    CHECK(val(lz, 1, y, W - 1) == 0.0);
  }
  CHECK(out(lz, 1, 0, 1) == Approx(0.75 * (0.7 * I(1, 0, 1) + 0.3 * I(1, 0, 2))).epsilon(eps));
  CHECK(out(lb, 1, 0, 1) == Approx(0.7 * I(1, 0, 1) + 0.3 * I(1, 0, 2)).epsilon(eps));

  // batch 2: u = x - 1.5, v = y + 0.1. Column 0 -> -1.5: zeros 0, border clamps u to 0.
  // Column 1 -> -0.5: zeros keep half of column 0, border clamps u to 0.
  const auto rows = [&](Index y, Index x) { return 0.9 * I(2, y, x) + 0.1 * I(2, y + 1, x); };
  for (Index y = 0; y + 1 < H; ++y) {
    INFO("batch 2 row " << y);
    CHECK(out(lz, 2, y, 0) == 0.0);
    CHECK(out(lb, 2, y, 0) == Approx(rows(y, 0)).epsilon(eps));
    CHECK(out(lz, 2, y, 1) == Approx(0.5 * rows(y, 0)).epsilon(eps));
    CHECK(out(lb, 2, y, 1) == Approx(rows(y, 0)).epsilon(eps));
    CHECK(out(lz, 2, y, 3) == Approx(0.5 * rows(y, 1) + 0.5 * rows(y, 2)).epsilon(eps));
    CHECK(same_bits(out(lz, 2, y, 3), out(lb, 2, y, 3)));
    CHECK(val(lz, 2, y, 0) == 0.0);
    CHECK(val(lb, 2, y, 1) == 0.0);
    CHECK(val(lz, 2, y, 2) == 1.0);
  }
  CHECK(out(lz, 2, H - 1, 3) == Approx(0.9 * (0.5 * I(2, H - 1, 1) + 0.5 * I(2, H - 1, 2))).epsilon(eps));
  CHECK(out(lb, 2, H - 1, 3) == Approx(0.5 * I(2, H - 1, 1) + 0.5 * I(2, H - 1, 2)).epsilon(eps));
  CHECK(out(lb, 2, H - 1, 0) == Approx(I(2, H - 1, 0)).epsilon(eps));
}

TEST_CASE("independent: NaN depth gives warped 0, valid 0, computed_depth NaN (as documented)", "[inverse_warp][independent]") {
  // inverse_warp.hpp: "NaN depth gives warped 0, valid 0, computed_depth NaN (and NaN gradients,
  // as in torch)". NaN must stay where it is: the pixel's own depth gradient and its batch's pose
  // gradient; nothing else (sampling.hpp: non-finite coordinates sample 0 and scatter nothing).
  for (Padding padding : {Padding::zeros, Padding::border}) {
    INFO("padding " << (padding == Padding::zeros ? "zeros" : "border"));
    Problem p = make_problem(81, 2.0, 6.0, 1e-3, padding);
    const std::size_t nan_px = p.at_px(1, 2, 4);
    Problem p_ok = p;  // the same problem with that pixel's upstream gradients zeroed
    for (Index c = 0; c < p.C; ++c) p_ok.g_warped[p.at_img(1, c, 2, 4)] = 0;
    for (Index c = 0; c < p.Cr; ++c) p_ok.g_ref[p.at_ref(1, c, 2, 4)] = 0;
    p_ok.g_cdepth[nan_px] = 0;
    p.depth[nan_px] = std::numeric_limits<double>::quiet_NaN();
    const auto lib = run_library<double>(p);
    for (Index c = 0; c < p.C; ++c) CHECK(lib.warped[p.at_img(1, c, 2, 4)] == 0.0);
    for (Index c = 0; c < p.Cr; ++c) CHECK(lib.sref[p.at_ref(1, c, 2, 4)] == 0.0);
    CHECK(lib.valid[nan_px] == 0.0);
    INFO("computed_depth at the NaN pixel: " << lib.cdepth[nan_px]);
    CHECK(std::isnan(lib.cdepth[nan_px]));
    CHECK(std::isnan(lib.g_depth[nan_px]));
    for (int k = 0; k < 6; ++k) CHECK(std::isnan(lib.g_pose[static_cast<std::size_t>(6 + k)]));

    const auto ok = run_library<double>(p_ok);
    for (std::size_t i = 0; i < p.depth.size(); ++i) {
      if (i == nan_px) continue;
      CHECK(same_bits(lib.cdepth[i], ok.cdepth[i]));
      CHECK(same_bits(lib.valid[i], ok.valid[i]));
      CHECK(same_bits(lib.g_depth[i], ok.g_depth[i]));
    }
    // warped: identical everywhere but at the NaN pixel
    for (std::size_t i = 0; i < p.image.size(); ++i)
      if (i % static_cast<std::size_t>(p.H * p.W) != nan_px % static_cast<std::size_t>(p.H * p.W) ||
          i / static_cast<std::size_t>(p.C * p.H * p.W) != 1)
        CHECK(same_bits(lib.warped[i], ok.warped[i]));
    for (int k = 0; k < 6; ++k) CHECK(same_bits(lib.g_pose[static_cast<std::size_t>(k)], ok.g_pose[static_cast<std::size_t>(k)]));
    CHECK_CLOSE_VEC(lib.g_image, ok.g_image, 1e-15);
    CHECK_CLOSE_VEC(lib.g_ref, ok.g_ref, 1e-15);
  }
}

TEST_CASE("independent: infinite depth samples nothing and is never valid", "[inverse_warp][independent]") {
  for (double bad : {std::numeric_limits<double>::infinity(), -std::numeric_limits<double>::infinity()}) {
    INFO("depth " << bad);
    Problem p = make_problem(82);
    const std::size_t px = p.at_px(0, 3, 5);
    p.depth[px] = bad;
    const auto lib = run_library<double>(p, false);
    for (Index c = 0; c < p.C; ++c) CHECK(lib.warped[p.at_img(0, c, 3, 5)] == 0.0);
    for (Index c = 0; c < p.Cr; ++c) CHECK(lib.sref[p.at_ref(0, c, 3, 5)] == 0.0);
    CHECK(lib.valid[px] == 0.0);
  }
}

TEMPLATE_TEST_CASE("independent: the identity motion reproduces the image bit for bit", "[inverse_warp][independent]", float,
                   double) {
  // inverse_warp.hpp: the displacement form "keeps the identity motion exact (p_s = p, Z = d, bit
  // for bit)". Then every weight is 1 or 0, so warped == image, computed_depth == depth, valid == 1,
  // and the image gradient is the upstream gradient itself, under both paddings.
  for (Padding padding : {Padding::zeros, Padding::border}) {
    INFO("padding " << int(padding));
    Problem p = make_problem(131, 2.0, 6.0, 1e-3, padding);
    std::fill(p.pose.begin(), p.pose.end(), 0.0);
    const auto lib = run_library<TestType>(p);
    CHECK_BITWISE(lib.warped, cast_vec<TestType>(p.image));
    CHECK_BITWISE(lib.sref, cast_vec<TestType>(p.ref));
    CHECK_BITWISE(lib.cdepth, cast_vec<TestType>(p.depth));
    CHECK_BITWISE(lib.valid, std::vector<TestType>(p.depth.size(), TestType(1)));
    CHECK_BITWISE(lib.g_image, cast_vec<TestType>(p.g_warped));
    CHECK_BITWISE(lib.g_ref, cast_vec<TestType>(p.g_ref));
  }
}

// =============================================================================================
// 3. float against double on the same inputs.

TEST_CASE("independent: float agrees with double to ~1e-5", "[inverse_warp][independent]") {
  for (Padding padding : {Padding::zeros, Padding::border}) {
    INFO("padding " << (padding == Padding::zeros ? "zeros" : "border"));
    // Round the inputs to float first, so both precisions see exactly the same data.
    Problem p = make_problem(91, 2.0, 6.0, 1e-3, padding);
    for (auto* v : {&p.image, &p.depth, &p.pose, &p.K, &p.ref, &p.g_warped, &p.g_cdepth, &p.g_ref})
      for (auto& x : *v) x = double(float(x));
    const auto d = run_library<double>(p);
    const auto f = run_library<float>(p);
    CHECK_CLOSE_VEC(f.warped, d.warped, 1e-5);
    CHECK_CLOSE_VEC(f.cdepth, d.cdepth, 1e-5);
    CHECK_CLOSE_VEC(f.sref, d.sref, 1e-5);
    CHECK_CLOSE_VEC(f.valid, d.valid, 0.0);
    CHECK_CLOSE_VEC(f.g_image, d.g_image, 1e-5);
    CHECK_CLOSE_VEC(f.g_depth, d.g_depth, 1e-5);
    CHECK_CLOSE_VEC(f.g_pose, d.g_pose, 1e-5);
    CHECK_CLOSE_VEC(f.g_ref, d.g_ref, 1e-5);
  }
}

// =============================================================================================
// 4. Strided and non-contiguous views give bitwise the contiguous results.

namespace {

// A strided copy of a logical (B, C, H, W) array: element (b, c, y, x) at
// base + b*sb + c*sc + y*sy + x*sx of `storage`, the rest filled with `fill`.
template <class T>
struct Strided4 {
  std::vector<T> storage;
  Index base = 0;
  std::array<Index, 4> shape{}, strides{};
  TensorView<T, 4> view() { return TensorView<T, 4>(storage.data() + base, shape, strides); }
  TensorView<const T, 4> cview() const { return TensorView<const T, 4>(storage.data() + base, shape, strides); }
  std::vector<T> logical() const {
    std::vector<T> out;
    for (Index b = 0; b < shape[0]; ++b)
      for (Index c = 0; c < shape[1]; ++c)
        for (Index y = 0; y < shape[2]; ++y)
          for (Index x = 0; x < shape[3]; ++x) out.push_back(cview()(b, c, y, x));
    return out;
  }
  std::vector<bool> used() const {
    std::vector<bool> u(storage.size(), false);
    for (Index b = 0; b < shape[0]; ++b)
      for (Index c = 0; c < shape[1]; ++c)
        for (Index y = 0; y < shape[2]; ++y)
          for (Index x = 0; x < shape[3]; ++x)
            u[static_cast<std::size_t>(base + b * strides[0] + c * strides[1] + y * strides[2] + x * strides[3])] = true;
    return u;
  }
};

enum class Layout {
  padded_rows,    // (B, C, H, W + 3), plus 2 extra leading channels: a channel slice with row padding
  channels_last,  // (B, H, W, C) storage viewed as (B, C, H, W): the numpy HWC -> CHW permute
  flipped_rows,   // rows stored bottom-up, stride(2) < 0
};

template <class T>
Strided4<T> make_strided(const std::vector<T>& contiguous, const std::array<Index, 4>& shape, Layout layout, T fill) {
  const Index B = shape[0], C = shape[1], H = shape[2], W = shape[3];
  Strided4<T> s;
  s.shape = shape;
  switch (layout) {
    case Layout::padded_rows: {
      const Index Cs = C + 2, Ws = W + 3;
      s.storage.assign(static_cast<std::size_t>(B * Cs * H * Ws), fill);
      s.strides = {Cs * H * Ws, H * Ws, Ws, 1};
      s.base = 1 * H * Ws + 1;  // channel 1, column 1
      break;
    }
    case Layout::channels_last:
      s.storage.assign(static_cast<std::size_t>(B * H * W * C + 5), fill);
      s.strides = {H * W * C, 1, W * C, C};
      s.base = 2;
      break;
    case Layout::flipped_rows: {
      const Index Ws = W + 1;
      s.storage.assign(static_cast<std::size_t>(B * C * H * Ws), fill);
      s.strides = {C * H * Ws, H * Ws, -Ws, 1};
      s.base = (H - 1) * Ws;
      break;
    }
  }
  std::size_t i = 0;
  for (Index b = 0; b < B; ++b)
    for (Index c = 0; c < C; ++c)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) s.view()(b, c, y, x) = contiguous[i++];
  return s;
}

// Checks the storage outside the view still holds `fill` (the library wrote only inside its view).
template <class T>
bool untouched_outside(const Strided4<T>& s, T fill) {
  const auto used = s.used();
  for (std::size_t i = 0; i < s.storage.size(); ++i)
    if (!used[i] && !same_bits(s.storage[i], fill)) return false;
  return true;
}

template <class T>
LibResult<T> run_library_strided(const Problem& p, Layout layout, T garbage) {
  const std::array<Index, 4> img_shape{p.B, p.C, p.H, p.W}, px_shape{p.B, 1, p.H, p.W}, ref_shape{p.B, p.Cr, p.H, p.W};
  const T sentinel = T(-12345.5);
  auto image = make_strided(cast_vec<T>(p.image), img_shape, layout, sentinel);
  auto depth = make_strided(cast_vec<T>(p.depth), px_shape, layout, sentinel);
  auto ref = make_strided(cast_vec<T>(p.ref), ref_shape, layout, sentinel);
  auto gw = make_strided(cast_vec<T>(p.g_warped), img_shape, layout, sentinel);
  auto gz = make_strided(cast_vec<T>(p.g_cdepth), px_shape, layout, sentinel);
  auto gr = make_strided(cast_vec<T>(p.g_ref), ref_shape, layout, sentinel);
  // pose (B, 6) with row stride 8; K (B, 3, 3) stored transposed (column-major 3x3 blocks).
  std::vector<T> pose_store(static_cast<std::size_t>(p.B * 8), sentinel), K_store(static_cast<std::size_t>(p.B * 9));
  for (Index b = 0; b < p.B; ++b) {
    for (int k = 0; k < 6; ++k) pose_store[static_cast<std::size_t>(b * 8 + k)] = T(p.pose[static_cast<std::size_t>(b * 6 + k)]);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        K_store[static_cast<std::size_t>(b * 9 + j * 3 + i)] = T(p.K[static_cast<std::size_t>(b * 9 + i * 3 + j)]);
  }
  insta_dm::InverseWarpInputs<T> in;
  in.image = image.cview();
  in.depth = depth.cview();
  in.ref_map = ref.cview();
  in.pose = TensorView<const T, 2>(pose_store.data(), {p.B, 6}, {8, 1});
  in.K = TensorView<const T, 3>(K_store.data(), {p.B, 3, 3}, {9, 1, 3});
  insta_dm::Options opt;
  opt.min_depth = p.min_depth;
  opt.padding = p.padding;

  const std::vector<T> fill_img(p.image.size(), garbage), fill_px(p.depth.size(), garbage),
      fill_ref(p.ref.size(), garbage);
  auto warped = make_strided(fill_img, img_shape, layout, sentinel);
  auto valid = make_strided(fill_px, px_shape, layout, sentinel);
  auto cdepth = make_strided(fill_px, px_shape, layout, sentinel);
  auto sref = make_strided(fill_ref, ref_shape, layout, sentinel);
  insta_dm::InverseWarpOutputs<T> out{warped.view(), valid.view(), cdepth.view(), sref.view()};
  insta_dm::inverse_warp(in, out, opt);

  auto g_image = make_strided(fill_img, img_shape, layout, sentinel);
  auto g_depth = make_strided(fill_px, px_shape, layout, sentinel);
  auto g_ref = make_strided(fill_ref, ref_shape, layout, sentinel);
  std::vector<T> g_pose_store(static_cast<std::size_t>(p.B * 8), sentinel);
  for (Index b = 0; b < p.B; ++b)
    for (int k = 0; k < 6; ++k) g_pose_store[static_cast<std::size_t>(b * 8 + k)] = garbage;
  insta_dm::InverseWarpGradOutputs<T> go{gw.cview(), gz.cview(), gr.cview()};
  insta_dm::InverseWarpGradInputs<T> gi{g_image.view(), g_depth.view(), TensorView<T, 2>(g_pose_store.data(), {p.B, 6}, {8, 1}),
                                        g_ref.view()};
  insta_dm::InverseWarpWorkspace ws;
  insta_dm::inverse_warp_backward(in, go, gi, ws, opt);

  for (const auto* s : {&warped, &valid, &cdepth, &sref, &g_image, &g_depth, &g_ref}) CHECK(untouched_outside(*s, sentinel));
  for (Index b = 0; b < p.B; ++b)
    for (int k = 6; k < 8; ++k) CHECK(same_bits(g_pose_store[static_cast<std::size_t>(b * 8 + k)], sentinel));

  LibResult<T> r;
  r.warped = warped.logical();
  r.valid = valid.logical();
  r.cdepth = cdepth.logical();
  r.sref = sref.logical();
  r.g_image = g_image.logical();
  r.g_depth = g_depth.logical();
  r.g_ref = g_ref.logical();
  for (Index b = 0; b < p.B; ++b)
    for (int k = 0; k < 6; ++k) r.g_pose.push_back(g_pose_store[static_cast<std::size_t>(b * 8 + k)]);
  return r;
}

template <class T>
void check_all_bitwise(const LibResult<T>& a, const LibResult<T>& b) {
  CHECK_BITWISE(a.warped, b.warped);
  CHECK_BITWISE(a.valid, b.valid);
  CHECK_BITWISE(a.cdepth, b.cdepth);
  CHECK_BITWISE(a.sref, b.sref);
  CHECK_BITWISE(a.g_image, b.g_image);
  CHECK_BITWISE(a.g_depth, b.g_depth);
  CHECK_BITWISE(a.g_pose, b.g_pose);
  CHECK_BITWISE(a.g_ref, b.g_ref);
}

}  // namespace

TEMPLATE_TEST_CASE("independent: strided views give bitwise the contiguous results", "[inverse_warp][independent]", float,
                   double) {
  for (Padding padding : {Padding::zeros, Padding::border}) {
    const Problem p = make_problem(101, 2.0, 6.0, 1e-3, padding, 0.25);
    const auto base = run_library<TestType>(p);
    for (Layout layout : {Layout::padded_rows, Layout::channels_last, Layout::flipped_rows}) {
      INFO("padding " << int(padding) << " layout " << int(layout));
      check_all_bitwise(base, run_library_strided<TestType>(p, layout, TestType(0)));
    }
  }
}

// =============================================================================================
// 5. Gradient buffers are overwritten, not accumulated.

TEMPLATE_TEST_CASE("independent: backward overwrites garbage in the gradient buffers", "[inverse_warp][independent]", float,
                   double) {
  const Problem p = make_problem(111);
  const auto clean = run_library<TestType>(p);
  for (TestType garbage : {TestType(1e30), std::numeric_limits<TestType>::quiet_NaN(), TestType(-3.25)}) {
    INFO("garbage " << garbage);
    check_all_bitwise(clean, run_library_strided<TestType>(p, Layout::padded_rows, garbage));
  }

  // Missing upstream gradients: every requested buffer still gets written (with zeros).
  using T = TestType;
  const auto image = cast_vec<T>(p.image), depth = cast_vec<T>(p.depth), pose = cast_vec<T>(p.pose),
             K = cast_vec<T>(p.K), ref = cast_vec<T>(p.ref), gz = cast_vec<T>(p.g_cdepth);
  const auto in = make_inputs<T>(p, image, depth, pose, K, ref);
  const T nan = std::numeric_limits<T>::quiet_NaN();
  std::vector<T> g_image(image.size(), nan), g_depth(depth.size(), nan), g_pose(pose.size(), nan), g_ref(ref.size(), nan);
  insta_dm::InverseWarpGradInputs<T> gi;
  gi.image = TensorView<T, 4>(g_image.data(), {p.B, p.C, p.H, p.W});
  gi.depth = TensorView<T, 4>(g_depth.data(), {p.B, 1, p.H, p.W});
  gi.pose = TensorView<T, 2>(g_pose.data(), {p.B, 6});
  gi.ref_map = TensorView<T, 4>(g_ref.data(), {p.B, p.Cr, p.H, p.W});
  insta_dm::InverseWarpWorkspace ws;
  SECTION("no upstream gradient at all") {
    insta_dm::inverse_warp_backward(in, insta_dm::InverseWarpGradOutputs<T>{}, gi, ws);
    for (const auto* v : {&g_image, &g_depth, &g_pose, &g_ref})
      for (T g : *v) CHECK(same_bits(g, T(0)));
  }
  SECTION("only computed_depth upstream") {
    insta_dm::InverseWarpGradOutputs<T> go;
    go.computed_depth = TensorView<const T, 4>(gz.data(), {p.B, 1, p.H, p.W});
    insta_dm::inverse_warp_backward(in, go, gi, ws);
    for (T g : g_image) CHECK(same_bits(g, T(0)));
    for (T g : g_ref) CHECK(same_bits(g, T(0)));
    // dL/dd = g_z dP_z/dd, dL/dpose from the Jet reference with only g_z.
    Problem q = p;
    std::fill(q.g_warped.begin(), q.g_warped.end(), 0.0);
    std::fill(q.g_ref.begin(), q.g_ref.end(), 0.0);
    const auto want = reference_gradients<kHW>(q);
    const double tol = std::is_same<T, float>::value ? 1e-5 : kTightRel;
    CHECK_CLOSE_VEC(g_depth, want.depth, tol);
    CHECK_CLOSE_VEC(g_pose, want.pose, tol);
  }
  SECTION("any subset of gradient buffers gets the values of the full backward") {
    insta_dm::InverseWarpGradOutputs<T> go;
    const auto gw = cast_vec<T>(p.g_warped), gr = cast_vec<T>(p.g_ref);
    go.warped = TensorView<const T, 4>(gw.data(), {p.B, p.C, p.H, p.W});
    go.computed_depth = TensorView<const T, 4>(gz.data(), {p.B, 1, p.H, p.W});
    go.sampled_ref = TensorView<const T, 4>(gr.data(), {p.B, p.Cr, p.H, p.W});
    for (int mask = 1; mask < 16; ++mask) {
      INFO("requested subset " << mask << " (1 image, 2 depth, 4 pose, 8 ref_map)");
      for (auto* v : {&g_image, &g_depth, &g_pose, &g_ref}) std::fill(v->begin(), v->end(), nan);
      insta_dm::InverseWarpGradInputs<T> sub;
      if (mask & 1) sub.image = gi.image;
      if (mask & 2) sub.depth = gi.depth;
      if (mask & 4) sub.pose = gi.pose;
      if (mask & 8) sub.ref_map = gi.ref_map;
      insta_dm::inverse_warp_backward(in, go, sub, ws);
      if (mask & 1) CHECK_BITWISE(g_image, clean.g_image);
      if (mask & 2) CHECK_BITWISE(g_depth, clean.g_depth);
      if (mask & 4) CHECK_BITWISE(g_pose, clean.g_pose);
      if (mask & 8) CHECK_BITWISE(g_ref, clean.g_ref);
      // buffers not requested are not touched
      if (!(mask & 1)) CHECK(std::all_of(g_image.begin(), g_image.end(), [](T g) { return std::isnan(g); }));
      if (!(mask & 2)) CHECK(std::all_of(g_depth.begin(), g_depth.end(), [](T g) { return std::isnan(g); }));
      if (!(mask & 4)) CHECK(std::all_of(g_pose.begin(), g_pose.end(), [](T g) { return std::isnan(g); }));
      if (!(mask & 8)) CHECK(std::all_of(g_ref.begin(), g_ref.end(), [](T g) { return std::isnan(g); }));
    }
  }
  SECTION("a workspace used before on a larger batch, and reused twice") {
    insta_dm::InverseWarpGradOutputs<T> go;
    const auto gw = cast_vec<T>(p.g_warped), gr = cast_vec<T>(p.g_ref);
    go.warped = TensorView<const T, 4>(gw.data(), {p.B, p.C, p.H, p.W});
    go.computed_depth = TensorView<const T, 4>(gz.data(), {p.B, 1, p.H, p.W});
    go.sampled_ref = TensorView<const T, 4>(gr.data(), {p.B, p.Cr, p.H, p.W});
    // First fill the workspace with a larger problem's row sums (B = 2, H = 13).
    {
      std::vector<T> img2(static_cast<std::size_t>(2 * 3 * 13 * 9), T(0.5)), dep2(static_cast<std::size_t>(2 * 13 * 9), T(3)),
          g2(img2.size(), T(1)), gpose2(12, T(0));
      insta_dm::InverseWarpInputs<T> in2;
      in2.image = TensorView<const T, 4>(img2.data(), {2, 3, 13, 9});
      in2.depth = TensorView<const T, 4>(dep2.data(), {2, 1, 13, 9});
      in2.pose = in.pose;
      in2.K = in.K;
      insta_dm::InverseWarpGradOutputs<T> go2;
      go2.warped = TensorView<const T, 4>(g2.data(), {2, 3, 13, 9});
      insta_dm::InverseWarpGradInputs<T> gi2;
      gi2.pose = TensorView<T, 2>(gpose2.data(), {2, 6});
      insta_dm::inverse_warp_backward(in2, go2, gi2, ws);
    }
    for (int rep = 0; rep < 2; ++rep) {
      std::fill(g_pose.begin(), g_pose.end(), nan);
      std::fill(g_depth.begin(), g_depth.end(), T(1e6));
      insta_dm::inverse_warp_backward(in, go, gi, ws);
      CHECK_BITWISE(g_image, clean.g_image);
      CHECK_BITWISE(g_depth, clean.g_depth);
      CHECK_BITWISE(g_pose, clean.g_pose);
      CHECK_BITWISE(g_ref, clean.g_ref);
    }
  }
}

// =============================================================================================
// 6. Thread counts.

TEMPLATE_TEST_CASE("independent: 1, 2 and 3 threads give bitwise equal forward and backward", "[inverse_warp][independent]",
                   float, double) {
  // A larger problem than the Jet tests so that every loop is actually split between threads.
  Problem p;
  p.B = 3;
  p.C = 3;
  p.H = 23;
  p.W = 37;
  p.Cr = 2;
  {
    std::mt19937_64 rng(121);
    auto U = [&](double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(rng); };
    for (Index b = 0; b < p.B; ++b) {
      const double K[9] = {double(p.W) * U(0.9, 1.1), 0, double(p.W - 1) / 2 + U(-1, 1), 0, double(p.W) * U(0.9, 1.1),
                           double(p.H - 1) / 2 + U(-1, 1), 0, 0, 1};
      p.K.insert(p.K.end(), K, K + 9);
      for (int k = 0; k < 3; ++k) p.pose.push_back(U(-0.2, 0.2));
      for (int k = 0; k < 3; ++k) p.pose.push_back(U(-0.05, 0.05));
    }
    auto fill = [&](std::vector<double>& v, std::size_t n, double lo, double hi) {
      v.resize(n);
      for (auto& x : v) x = U(lo, hi);
    };
    fill(p.image, static_cast<std::size_t>(p.B * p.C * p.H * p.W), 0, 1);
    fill(p.ref, static_cast<std::size_t>(p.B * p.Cr * p.H * p.W), 1, 5);
    fill(p.depth, static_cast<std::size_t>(p.B * p.H * p.W), 1, 8);
    fill(p.g_warped, p.image.size(), -1, 1);
    fill(p.g_ref, p.ref.size(), -1, 1);
    fill(p.g_cdepth, p.depth.size(), -1, 1);
  }
  const int saved = insta_dm::max_threads();
  std::vector<LibResult<TestType>> results;
  for (Padding padding : {Padding::zeros, Padding::border}) {
    p.padding = padding;
    results.clear();
    for (int threads : {1, 2, 3}) {
      insta_dm::set_num_threads(threads);
      results.push_back(run_library<TestType>(p));
    }
    insta_dm::set_num_threads(saved);
    INFO("has_openmp " << insta_dm::has_openmp() << " padding " << int(padding));
    check_all_bitwise(results[0], results[1]);
    check_all_bitwise(results[0], results[2]);
  }
}
