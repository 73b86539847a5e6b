// The inverse warp's fast paths (insta_dm/inverse_warp.hpp: interior stencils a row chunk at a
// time, the scatter over bands of source rows) against the general path written out per pixel:
// detail::reproject_pixel, then bilinear_stencil's sample, sample_dx/dy and scatter, plane by plane
// in pixel order. Both must agree bit for bit, NaN aside (the same operations in the same order) under both
// paddings, for points inside, on the edges, on integer coordinates and outside, for NaN, infinite
// and non-positive depth (the Z clamp), zero upstream gradients, strided maps, and any thread count.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include <insta_dm/inverse_warp.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::Rng;

namespace {

/// Equal bit for bit, or both NaN (a NaN's sign and payload depend on the operand order that the
/// compiler picks for commutative operations).
template <class T>
bool same(T a, T b) {
  return (std::isnan(a) && std::isnan(b)) || std::memcmp(&a, &b, sizeof(T)) == 0;
}

template <class T>
bool same_bits(const TensorView<const T, 4>& a, const TensorView<const T, 4>& b) {
  for (Index i = 0; i < a.size(0); ++i)
    for (Index c = 0; c < a.size(1); ++c)
      for (Index y = 0; y < a.size(2); ++y)
        for (Index x = 0; x < a.size(3); ++x) {
          const T u = a(i, c, y, x), v = b(i, c, y, x);
          if (!same(u, v)) {
            UNSCOPED_INFO("first difference at (" << i << ", " << c << ", " << y << ", " << x << "): " << u << " vs "
                                                  << v);
            return false;
          }
        }
  return true;
}

/// A (B, C, H, W) view into a buffer with padded rows (row stride W + 3), so that its strides
/// differ from a contiguous tensor's.
template <class T>
struct Padded {
  std::vector<T> buf;
  TensorView<T, 4> view;
  Padded(Index B, Index C, Index H, Index W)
      : buf(static_cast<std::size_t>(B * C * H * (W + 3)), T(0)),
        view(buf.data(), {B, C, H, W}, {C * H * (W + 3), H * (W + 3), W + 3, 1}) {}
};

template <class T>
struct Case {
  Index B, C, H, W, Cr;
  Tensor<T, 4> image, depth, ref;
  Padded<T> ref_padded;  // the same values as ref, other strides
  Tensor<T, 2> pose;
  Tensor<T, 3> K;
  Tensor<T, 4> gw, gz, gr;
  Case(Index B_, Index C_, Index H_, Index W_, std::uint64_t seed)
      : B(B_), C(C_), H(H_), W(W_), Cr(2), image({B_, C_, H_, W_}), depth({B_, 1, H_, W_}), ref({B_, 2, H_, W_}),
        ref_padded(B_, 2, H_, W_), pose({B_, 6}), K({B_, 3, 3}), gw({B_, C_, H_, W_}), gz({B_, 1, H_, W_}),
        gr({B_, 2, H_, W_}) {
    Rng rng(seed);
    for (auto& v : image.storage()) v = T(rng.uniform(0, 1));
    for (auto& v : ref.storage()) v = T(rng.uniform(2, 6));
    for (Index b = 0; b < B; ++b)
      for (Index c = 0; c < Cr; ++c)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) ref_padded.view(b, c, y, x) = ref(b, c, y, x);
    for (auto& v : depth.storage()) v = T(rng.uniform(2, 6));
    const T nan = std::numeric_limits<T>::quiet_NaN(), inf = std::numeric_limits<T>::infinity();
    const T special[] = {nan, inf, -inf, T(-1), T(0), T(1e-9), T(1e4)};
    for (Index b = 0; b < B; ++b) {
      for (int k = 0; k < 7; ++k) depth(b, 0, (3 * k + 1) % H, (5 * k + 2 * b) % W) = special[k];
      // b % 3 == 0: the identity (p_s on integer coordinates, the last row and column on the edge);
      // 1: a generic small motion; 2: a large one (many points outside, some behind the camera).
      const double scale = b % 3 == 0 ? 0.0 : b % 3 == 1 ? 1.0 : 8.0;
      for (int k = 0; k < 3; ++k) pose(b, k) = T(scale * rng.uniform(-0.1, 0.1));
      for (int k = 3; k < 6; ++k) pose(b, k) = T(scale * rng.uniform(-0.03, 0.03));
      const Matrix3<double> Kb = intrinsics_matrix(0.9 * W, 0.95 * W, 0.5 * (W - 1) + 0.3, 0.5 * (H - 1) - 0.2);
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) K(b, i, j) = T(Kb(i, j));
    }
    for (auto& v : gw.storage()) v = T(rng.uniform(-1, 1));
    for (auto& v : gz.storage()) v = T(rng.uniform(-1, 1));
    for (auto& v : gr.storage()) v = T(rng.uniform(-1, 1));
    // zero upstream gradients here and there (the kernels skip them)
    for (Index i = 0; i < gw.numel(); i += 7) gw.data()[i] = T(0);
    for (Index i = 0; i < gr.numel(); i += 5) gr.data()[i] = T(0);
    for (Index i = 0; i < gz.numel(); i += 3) gz.data()[i] = T(0);
  }
  InverseWarpInputs<T> inputs(bool padded_ref) const {
    return {image.cview(), depth.cview(), pose.cview(), K.cview(),
            padded_ref ? TensorView<const T, 4>(ref_padded.view) : ref.cview()};
  }
};

template <class T>
struct Results {
  Tensor<T, 4> warped, valid, zsc, sampled, gi, gd, gr;
  Tensor<T, 2> gp;
  Results(Index B, Index C, Index H, Index W, Index Cr)
      : warped({B, C, H, W}), valid({B, 1, H, W}), zsc({B, 1, H, W}), sampled({B, Cr, H, W}), gi({B, C, H, W}),
        gd({B, 1, H, W}), gr({B, Cr, H, W}), gp({B, 6}) {}
};

/// The general path, per pixel: what inverse_warp and inverse_warp_backward compute.
template <class T>
void general_path(const InverseWarpInputs<T>& in, const InverseWarpGradOutputs<T>& go, const TensorView<T, 4>& gr,
                  Results<T>& out, const Options& opt) {
  const Index B = in.image.size(0), C = in.image.size(1), H = in.image.size(2), W = in.image.size(3);
  const Index Cr = in.ref_map.size(1);
  const T min_depth = T(opt.min_depth);
  for (auto* t : {&out.gi, &out.gd}) std::fill(t->storage().begin(), t->storage().end(), T(0));
  for (Index b = 0; b < B; ++b)
    for (Index c = 0; c < Cr; ++c)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) gr(b, c, y, x) = T(0);
  for (Index b = 0; b < B; ++b) {
    const auto f = detail::inverse_warp_frame(in, b);
    double sum[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
    for (Index y = 0; y < H; ++y) {
      double acc[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
      for (Index x = 0; x < W; ++x) {
        const T d = in.depth(b, 0, y, x);
        const auto r = detail::reproject_pixel(f, x, y, d, min_depth);
        const auto s = bilinear_stencil(r.u, r.v, H, W, in.image.stride(2), in.image.stride(3), opt.padding);
        const auto sr = bilinear_stencil(r.u, r.v, H, W, in.ref_map.stride(2), in.ref_map.stride(3), opt.padding);
        for (Index c = 0; c < C; ++c) out.warped(b, c, y, x) = s.sample(&in.image(b, c, 0, 0));
        for (Index c = 0; c < Cr; ++c) out.sampled(b, c, y, x) = sr.sample(&in.ref_map(b, c, 0, 0));
        out.valid(b, 0, y, x) = (r.u >= T(0) && r.u <= T(W - 1) && r.v >= T(0) && r.v <= T(H - 1)) ? T(1) : T(0);
        out.zsc(b, 0, y, x) = r.z;
        T gu = T(0), gv = T(0);
        for (Index c = 0; c < C; ++c) {
          const T g = go.warped(b, c, y, x);
          if (g == T(0)) continue;
          gu += g * s.sample_dx(&in.image(b, c, 0, 0));
          gv += g * s.sample_dy(&in.image(b, c, 0, 0));
        }
        for (Index c = 0; c < Cr; ++c) {
          const T g = go.sampled_ref(b, c, y, x);
          if (g == T(0)) continue;
          gu += g * sr.sample_dx(&in.ref_map(b, c, 0, 0));
          gv += g * sr.sample_dy(&in.ref_map(b, c, 0, 0));
        }
        out.gd(b, 0, y, x) = detail::reprojection_backward(r, gu, gv, go.computed_depth(b, 0, y, x), d, x, y, acc);
        // the image and ref-map gradients: the adjoint of each sample
        const auto sg = bilinear_stencil(r.u, r.v, H, W, out.gi.view().stride(2), out.gi.view().stride(3), opt.padding);
        const auto sgr = bilinear_stencil(r.u, r.v, H, W, gr.stride(2), gr.stride(3), opt.padding);
        for (Index c = 0; c < C; ++c)
          if (go.warped(b, c, y, x) != T(0)) sg.scatter(&out.gi(b, c, 0, 0), go.warped(b, c, y, x));
        for (Index c = 0; c < Cr; ++c)
          if (go.sampled_ref(b, c, y, x) != T(0)) sgr.scatter(&gr(b, c, 0, 0), go.sampled_ref(b, c, y, x));
      }
      for (int k = 0; k < 12; ++k) sum[k] += acc[k];
    }
    const Vector6<double> g = detail::pose_gradient_from_sums<T>(f.K, f.K, f.pose.template tail<3>(), sum);
    for (int k = 0; k < 6; ++k) out.gp(b, k) = T(g(k));
  }
}

template <class T>
void check_paths(Index B, Index H, Index W, std::uint64_t seed) {
  Case<T> p(B, 3, H, W, seed);
  const InverseWarpGradOutputs<T> go{p.gw.cview(), p.gz.cview(), p.gr.cview()};
  for (Padding padding : {Padding::zeros, Padding::border})
    for (bool padded : {false, true}) {  // padded: the ref map and its gradient with other strides
      Options opt;
      opt.padding = padding;
      const auto in = p.inputs(padded);
      Results<T> want(B, p.C, H, W, p.Cr);
      Padded<T> want_gr(B, p.Cr, H, W);
      const TensorView<T, 4> want_grv = padded ? want_gr.view : want.gr.view();
      general_path(in, go, want_grv, want, opt);
      for (int threads : {1, 2, 3}) {
        INFO("padding " << (padding == Padding::zeros ? "zeros" : "border") << ", padded ref " << padded << ", "
                        << threads << " threads");
        set_num_threads(threads);
        Results<T> got(B, p.C, H, W, p.Cr);
        Padded<T> got_gr(B, p.Cr, H, W);
        const TensorView<T, 4> got_grv = padded ? got_gr.view : got.gr.view();
        for (Index i = 0; i < got.gi.numel(); ++i) got.gi.data()[i] = T(7);  // overwritten, not accumulated
        inverse_warp(in, {got.warped.view(), got.valid.view(), got.zsc.view(), got.sampled.view()}, opt);
        InverseWarpWorkspace ws;
        inverse_warp_backward(in, go, {got.gi.view(), got.gd.view(), got.gp.view(), got_grv}, ws, opt);
        CHECK(same_bits<T>(got.warped.cview(), want.warped.cview()));
        CHECK(same_bits<T>(got.valid.cview(), want.valid.cview()));
        CHECK(same_bits<T>(got.zsc.cview(), want.zsc.cview()));
        CHECK(same_bits<T>(got.sampled.cview(), want.sampled.cview()));
        CHECK(same_bits<T>(got.gi.cview(), want.gi.cview()));
        CHECK(same_bits<T>(got.gd.cview(), want.gd.cview()));
        CHECK(same_bits<T>(TensorView<const T, 4>(got_grv), TensorView<const T, 4>(want_grv)));
        for (Index b = 0; b < B; ++b)
          for (int k = 0; k < 6; ++k) {
            const T a = got.gp(b, k), e = want.gp(b, k);
            INFO("pose " << b << " " << k << ": " << a << " vs " << e);
            CHECK(same(a, e));
          }
      }
      set_num_threads(1);
    }
}

}  // namespace

TEMPLATE_TEST_CASE("inverse warp: the fast paths equal the general path bit for bit", "[inverse_warp][paths]", float,
                   double) {
  // B = 3: identity, small and large motion; B = 1 splits one item's rows into several bands.
  check_paths<TestType>(3, 24, 20, 71);
  check_paths<TestType>(1, 37, 300, 72);  // wider than one row chunk (256 pixels)
}

TEST_CASE("inverse warp: the test's inputs reach every path", "[inverse_warp][paths]") {
  // Guards the test above against inputs that would never leave the interior: it needs interior
  // pixels, pixels on the edge (u = W - 1 exactly), outside, non-finite, and clamped Z.
  Case<double> p(3, 3, 24, 20, 71);
  Index interior = 0, edge = 0, outside = 0, nonfinite = 0, clamped = 0;
  for (Index b = 0; b < 3; ++b) {
    const auto f = detail::inverse_warp_frame(p.inputs(false), b);
    for (Index y = 0; y < 24; ++y)
      for (Index x = 0; x < 20; ++x) {
        const auto r = detail::reproject_pixel(f, x, y, p.depth(b, 0, y, x), 1e-3);
        clamped += r.clamped;
        if (!(std::isfinite(r.u) && std::isfinite(r.v)))
          ++nonfinite;
        else if (r.u >= 0 && r.u < 19 && r.v >= 0 && r.v < 23)
          ++interior;
        else if (r.u == 19 || r.v == 23)
          ++edge;
        else
          ++outside;
      }
  }
  CHECK(interior > 100);
  CHECK(edge > 10);
  CHECK(outside > 10);
  CHECK(nonfinite > 0);
  CHECK(clamped > 0);
}
