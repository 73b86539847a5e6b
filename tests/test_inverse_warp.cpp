// Inverse warping, paper eq. 2 (insta_dm/warp.hpp): known answers, finite differences of the
// dense backward, thread determinism, errors.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <vector>

#include <insta_dm/warp.hpp>

#include "numdiff.hpp"

using namespace insta_dm;
using insta_dm::test::numeric_jacobian;
using insta_dm::test::relative_error;
using insta_dm::test::Rng;
using Catch::Matchers::Contains;

namespace {

/// A small batch with generic content: textured source, depth 2..6, small generic motions.
template <class T>
struct Problem {
  Index B, C, H, W, Cr;
  Tensor<T, 4> image, depth, ref;
  Tensor<T, 2> pose;
  Tensor<T, 3> K;
  Problem(Index B_, Index C_, Index H_, Index W_, Index Cr_, std::uint64_t seed)
      : B(B_), C(C_), H(H_), W(W_), Cr(Cr_), image({B_, C_, H_, W_}), depth({B_, 1, H_, W_}),
        ref({B_, Cr_ > 0 ? Cr_ : 1, H_, W_}), pose({B_, 6}), K({B_, 3, 3}) {
    Rng rng(seed);
    for (auto& v : image.storage()) v = T(rng.uniform(0, 1));
    for (auto& v : depth.storage()) v = T(rng.uniform(2, 6));
    for (auto& v : ref.storage()) v = T(rng.uniform(2, 6));
    for (Index b = 0; b < B; ++b) {
      for (int k = 0; k < 3; ++k) pose(b, k) = T(rng.uniform(-0.15, 0.15));
      for (int k = 3; k < 6; ++k) pose(b, k) = T(rng.uniform(-0.05, 0.05));
      const Matrix3<double> Kb = intrinsics_matrix(0.9 * W, 0.95 * W, 0.5 * (W - 1) + 0.3, 0.5 * (H - 1) - 0.2);
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) K(b, i, j) = T(Kb(i, j));
    }
  }
  InverseWarpInputs<T> inputs() const {
    return {image.cview(), depth.cview(), pose.cview(), K.cview(), Cr > 0 ? ref.cview() : TensorView<const T, 4>()};
  }
};

template <class T>
struct Outputs {
  Tensor<T, 4> warped, valid, zsc, sampled;
  Outputs(Index B, Index C, Index H, Index W, Index Cr)
      : warped({B, C, H, W}), valid({B, 1, H, W}), zsc({B, 1, H, W}), sampled({B, Cr > 0 ? Cr : 1, H, W}) {}
  InverseWarpOutputs<T> views(bool with_ref) {
    return {warped.view(), valid.view(), zsc.view(), with_ref ? sampled.view() : TensorView<T, 4>()};
  }
};

}  // namespace

TEST_CASE("identity pose returns the image, valid everywhere, D^sc = depth", "[inverse_warp][convention]") {
  Problem<double> p(2, 3, 5, 8, 1, 31);
  for (auto& v : p.pose.storage()) v = 0;
  Outputs<double> o(2, 3, 5, 8, 1);
  inverse_warp(p.inputs(), o.views(true));
  CHECK(o.warped.storage() == p.image.storage());
  CHECK(o.sampled.storage() == p.ref.storage());
  CHECK(o.zsc.storage() == p.depth.storage());
  for (double v : o.valid.storage()) CHECK(v == 1.0);
}

TEST_CASE("a fronto-parallel plane at depth Z under translation tx shifts by fx*tx/Z", "[inverse_warp][convention]") {
  const Index H = 6, W = 20;
  const double fx = 50, Z = 4, tx = 0.25;  // shift 3.125 px
  Tensor<double, 4> image({1, 1, H, W}), depth({1, 1, H, W}, Z), out({1, 1, H, W}), valid({1, 1, H, W});
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) image(0, 0, y, x) = 0.5 * x + 0.1 * y;  // linear: bilinear is exact
  Tensor<double, 2> pose({1, 6});
  pose(0, 0) = tx;
  Tensor<double, 3> K({1, 3, 3});
  const Matrix3<double> Km = intrinsics_matrix(fx, 40.0, 9.5, 2.5);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) K(0, i, j) = Km(i, j);
  inverse_warp<double>({image.cview(), depth.cview(), pose.cview(), K.cview(), {}},
                       {out.view(), valid.view(), {}, {}});
  const double shift = fx * tx / Z;
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const bool inside = x + shift <= W - 1;
      CHECK(valid(0, 0, y, x) == (inside ? 1.0 : 0.0));
      if (inside) CHECK(out(0, 0, y, x) == Approx(0.5 * (x + shift) + 0.1 * y).epsilon(1e-13));
    }
  // Forward motion tz > 0 with the same plane: the plane comes closer (Z - tz) and p_s expands about c.
  pose(0, 0) = 0;
  pose(0, 2) = -1.0;  // P_{t->s}: X_s = X_t + (0, 0, -1): the source camera is 1 m closer
  Tensor<double, 4> zsc({1, 1, H, W});
  inverse_warp<double>({image.cview(), depth.cview(), pose.cview(), K.cview(), {}}, {out.view(), {}, zsc.view(), {}});
  CHECK(zsc(0, 0, 3, 7) == Approx(3.0));
}

TEST_CASE("reproject: Jacobians by finite differences and dual numbers", "[inverse_warp][derivative]") {
  Rng rng(32);
  const Matrix3<double> K = intrinsics_matrix(241.7, 246.3, 204.1, 62.8);
  for (int i = 0; i < 20; ++i) {
    Vector6<double> xi;
    xi << rng.vector<3>(-0.5, 0.5), rng.vector<3>(-0.1, 0.1);
    const Vector2<double> uv(rng.uniform(0, 415), rng.uniform(0, 127));
    const double d = rng.uniform(3, 60);
    Vector3<double> J_d;
    Eigen::Matrix<double, 3, 6> J_pose;
    const Vector3<double> out = reproject<double>(K, xi, uv, d, 1e-3, J_d, J_pose);
    const auto fd = [&](const Eigen::VectorXd& x) { return Eigen::VectorXd(reproject<double>(K, xi, uv, x(0), 1e-3)); };
    const auto fp = [&](const Eigen::VectorXd& x) {
      return Eigen::VectorXd(reproject<double>(K, Vector6<double>(x), uv, d, 1e-3));
    };
    CHECK(relative_error(J_d, numeric_jacobian(fd, Eigen::VectorXd::Constant(1, d), 1e-5)) < 1e-7);
    CHECK(relative_error(J_pose, numeric_jacobian(fp, xi)) < 1e-7);
    using J7 = ceres::Jet<double, 7>;
    Vector6<J7> xj = test::make_jets<7, 6>(xi);
    const Vector3<J7> oj = reproject<J7>(K.cast<J7>(), xj, uv.cast<J7>(), J7(d, 6), J7(1e-3));
    const Eigen::Matrix<double, 3, 7> Jj = test::jet_jacobian<7, 3>(oj);
    CHECK((Jj.leftCols<6>() - J_pose).norm() < 1e-9 * std::max(1.0, J_pose.norm()));
    CHECK((Jj.col(6) - J_d).norm() < 1e-12);
    CHECK((test::jet_values<7, 3>(oj) - out).norm() < 1e-12);
  }
}

TEST_CASE("the dense kernel agrees with reproject + bilinear_sample per pixel", "[inverse_warp]") {
  Problem<double> p(2, 3, 6, 9, 2, 33);
  Outputs<double> o(2, 3, 6, 9, 2);
  inverse_warp(p.inputs(), o.views(true));
  for (Index b = 0; b < 2; ++b) {
    Matrix3<double> K;
    Vector6<double> xi;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(i, j) = p.K(b, i, j);
    for (int k = 0; k < 6; ++k) xi(k) = p.pose(b, k);
    for (Index y = 0; y < 6; ++y)
      for (Index x = 0; x < 9; ++x) {
        const Vector3<double> r = reproject<double>(K, xi, Vector2<double>(x, y), p.depth(b, 0, y, x), 1e-3);
        double c[3], s[2];
        bilinear_sample<double>(p.image.cview()[b], r(0), r(1), Padding::zeros, c);
        bilinear_sample<double>(p.ref.cview()[b], r(0), r(1), Padding::zeros, s);
        for (int ch = 0; ch < 3; ++ch) CHECK(o.warped(b, ch, y, x) == Approx(c[ch]).margin(1e-12));
        for (int ch = 0; ch < 2; ++ch) CHECK(o.sampled(b, ch, y, x) == Approx(s[ch]).margin(1e-12));
        CHECK(o.zsc(b, 0, y, x) == Approx(r(2)).epsilon(1e-13));
        const bool in = r(0) >= 0 && r(0) <= 8 && r(1) >= 0 && r(1) <= 5;
        CHECK(o.valid(b, 0, y, x) == (in ? 1.0 : 0.0));
      }
  }
}

namespace {

/// L = <gw, warped> + <gz, D^sc> + <gr, sampled> as a function of every input, for finite differences.
struct ScalarLoss {
  Problem<double>& p;
  Tensor<double, 4> gw, gz, gr;
  Options opt;
  ScalarLoss(Problem<double>& p_, std::uint64_t seed, Options o)
      : p(p_), gw({p_.B, p_.C, p_.H, p_.W}), gz({p_.B, 1, p_.H, p_.W}), gr({p_.B, p_.Cr, p_.H, p_.W}), opt(o) {
    Rng rng(seed);
    for (auto& v : gw.storage()) v = rng.uniform(-1, 1);
    for (auto& v : gz.storage()) v = rng.uniform(-1, 1);
    for (auto& v : gr.storage()) v = rng.uniform(-1, 1);
  }
  double operator()() const {
    Outputs<double> o(p.B, p.C, p.H, p.W, p.Cr);
    inverse_warp(p.inputs(), o.views(true), opt);
    double L = 0;
    for (Index i = 0; i < gw.numel(); ++i) L += gw.data()[i] * o.warped.data()[i];
    for (Index i = 0; i < gz.numel(); ++i) L += gz.data()[i] * o.zsc.data()[i];
    for (Index i = 0; i < gr.numel(); ++i) L += gr.data()[i] * o.sampled.data()[i];
    return L;
  }
  double fd(double& x, double h) const {
    const double x0 = x;
    x = x0 + h;
    const double lp = (*this)();
    x = x0 - h;
    const double lm = (*this)();
    x = x0;
    return (lp - lm) / (2 * h);
  }
};

}  // namespace

TEST_CASE("inverse_warp_backward matches finite differences for every input", "[inverse_warp][derivative]") {
  for (Padding padding : {Padding::zeros, Padding::border}) {
    Problem<double> p(2, 3, 6, 9, 1, 34);
    // Make a few target points land behind the camera so that the Z clamp is exercised.
    p.depth(1, 0, 2, 3) = -1.0;
    p.depth(0, 0, 5, 0) = -0.5;
    Options opt;
    opt.padding = padding;
    ScalarLoss loss(p, 35, opt);
    Tensor<double, 4> g_image({2, 3, 6, 9}), g_depth({2, 1, 6, 9}), g_ref({2, 1, 6, 9});
    Tensor<double, 2> g_pose({2, 6});
    InverseWarpWorkspace ws;
    inverse_warp_backward<double>(p.inputs(), {loss.gw.cview(), loss.gz.cview(), loss.gr.cview()},
                                  {g_image.view(), g_depth.view(), g_pose.view(), g_ref.view()}, ws, opt);
    const double h = 1e-6;
    for (Index b = 0; b < 2; ++b)
      for (int k = 0; k < 6; ++k) CHECK(g_pose(b, k) == Approx(loss.fd(p.pose(b, k), h)).epsilon(1e-6).margin(1e-7));
    for (Index i = 0; i < g_depth.numel(); ++i)
      CHECK(g_depth.data()[i] == Approx(loss.fd(p.depth.data()[i], h)).epsilon(1e-6).margin(1e-7));
    for (Index i = 0; i < g_image.numel(); i += 3)  // linear in the image: FD is exact up to rounding
      CHECK(g_image.data()[i] == Approx(loss.fd(p.image.data()[i], 1e-3)).margin(1e-10));
    for (Index i = 0; i < g_ref.numel(); ++i)
      CHECK(g_ref.data()[i] == Approx(loss.fd(p.ref.data()[i], 1e-3)).margin(1e-10));
  }
}

TEST_CASE("backward fills only the gradients asked for, and overwrites them", "[inverse_warp][derivative]") {
  Problem<double> p(1, 2, 5, 7, 0, 36);
  Tensor<double, 4> gw({1, 2, 5, 7}, 1.0), g_depth({1, 1, 5, 7}, 123.0), g_depth2({1, 1, 5, 7}, -7.0);
  Tensor<double, 2> g_pose({1, 6}, 99.0);
  InverseWarpWorkspace ws;
  inverse_warp_backward<double>(p.inputs(), {gw.cview(), {}, {}}, {{}, g_depth.view(), {}, {}}, ws);
  inverse_warp_backward<double>(p.inputs(), {gw.cview(), {}, {}}, {{}, g_depth2.view(), g_pose.view(), {}}, ws);
  CHECK(g_depth.storage() == g_depth2.storage());
  CHECK(g_pose(0, 0) != 99.0);
  // No upstream gradient at all: every requested gradient is zero.
  Tensor<double, 4> g_image({1, 2, 5, 7}, 5.0);
  inverse_warp_backward<double>(p.inputs(), {}, {g_image.view(), g_depth.view(), g_pose.view(), {}}, ws);
  for (double v : g_image.storage()) CHECK(v == 0.0);
  for (double v : g_depth.storage()) CHECK(v == 0.0);
  for (Index k = 0; k < 6; ++k) CHECK(g_pose(0, k) == 0.0);
}

TEST_CASE("depth values are data: NaN and non-positive depth", "[inverse_warp]") {
  Problem<double> p(1, 1, 4, 5, 0, 37);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  p.depth(0, 0, 1, 1) = nan;
  p.depth(0, 0, 2, 2) = -3.0;
  p.depth(0, 0, 3, 3) = 0.0;
  Outputs<double> o(1, 1, 4, 5, 0);
  inverse_warp(p.inputs(), o.views(false));
  CHECK(o.warped(0, 0, 1, 1) == 0.0);
  CHECK(o.valid(0, 0, 1, 1) == 0.0);
  CHECK(std::isnan(o.zsc(0, 0, 1, 1)));
  // Behind the camera: Z clamps to min_depth and the point lands far outside.
  CHECK(o.zsc(0, 0, 2, 2) == 1e-3);
  CHECK(o.valid(0, 0, 2, 2) == 0.0);
  // Depth 0 is the target camera's centre, seen by the source camera at Z = tz.
  CHECK(o.zsc(0, 0, 3, 3) == Approx(p.pose(0, 2)).margin(1e-15));
}

TEST_CASE("strided inputs give bitwise the same results as contiguous ones", "[inverse_warp][tensor]") {
  Problem<double> p(2, 3, 5, 6, 1, 38);
  Outputs<double> o(2, 3, 5, 6, 1);
  inverse_warp(p.inputs(), o.views(true));
  // The image as channels 1..3 of a 5-channel tensor with padded rows (row stride 8).
  std::vector<double> big(2 * 5 * 5 * 8, std::numeric_limits<double>::quiet_NaN());
  TensorView<double, 4> sub(big.data() + 40, {2, 3, 5, 6}, {200, 40, 8, 1});
  for (Index b = 0; b < 2; ++b)
    for (Index c = 0; c < 3; ++c)
      for (Index y = 0; y < 5; ++y)
        for (Index x = 0; x < 6; ++x) sub(b, c, y, x) = p.image(b, c, y, x);
  auto in = p.inputs();
  in.image = sub;
  Outputs<double> o2(2, 3, 5, 6, 1);
  inverse_warp(in, o2.views(true));
  CHECK(o2.warped.storage() == o.warped.storage());
  CHECK(o2.sampled.storage() == o.sampled.storage());
}

TEST_CASE("float agrees with double", "[inverse_warp]") {
  Problem<double> pd(2, 3, 8, 12, 1, 39);
  Problem<float> pf(2, 3, 8, 12, 1, 39);
  Outputs<double> od(2, 3, 8, 12, 1);
  Outputs<float> of(2, 3, 8, 12, 1);
  inverse_warp(pd.inputs(), od.views(true));
  inverse_warp(pf.inputs(), of.views(true));
  for (Index i = 0; i < od.warped.numel(); ++i) CHECK(of.warped.data()[i] == Approx(od.warped.data()[i]).margin(2e-5));
  for (Index i = 0; i < od.zsc.numel(); ++i) CHECK(of.zsc.data()[i] == Approx(od.zsc.data()[i]).epsilon(1e-5));
}

TEST_CASE("1 and 2 threads give bitwise equal forward and backward", "[inverse_warp][parallel]") {
  const int before = max_threads();
  Problem<double> p(3, 3, 17, 23, 1, 40);
  Tensor<double, 4> gw({3, 3, 17, 23}, 0.3), gz({3, 1, 17, 23}, -0.2), gr({3, 1, 17, 23}, 0.1);
  std::vector<std::vector<double>> results[2];
  for (int threads : {1, 2}) {
    set_num_threads(threads);
    Outputs<double> o(3, 3, 17, 23, 1);
    inverse_warp(p.inputs(), o.views(true));
    Tensor<double, 4> g_image({3, 3, 17, 23}), g_depth({3, 1, 17, 23}), g_ref({3, 1, 17, 23});
    Tensor<double, 2> g_pose({3, 6});
    InverseWarpWorkspace ws;
    inverse_warp_backward<double>(p.inputs(), {gw.cview(), gz.cview(), gr.cview()},
                                  {g_image.view(), g_depth.view(), g_pose.view(), g_ref.view()}, ws);
    results[threads - 1] = {o.warped.storage(), o.valid.storage(), o.zsc.storage(), o.sampled.storage(),
                            g_image.storage(),  g_depth.storage(), g_pose.storage(), g_ref.storage()};
  }
  set_num_threads(before);
  for (std::size_t k = 0; k < results[0].size(); ++k) CHECK(results[0][k] == results[1][k]);
}

TEST_CASE("bad input is rejected with the argument, the expected and the given shape", "[inverse_warp][errors]") {
  Problem<float> p(2, 3, 4, 5, 1, 41);
  Outputs<float> o(2, 3, 4, 5, 1);
  auto in = p.inputs();
  Tensor<float, 4> wrong_depth({2, 2, 4, 5});
  in.depth = wrong_depth.cview();
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)),
                    Contains("inverse_warp: argument 'depth' has shape (2, 2, 4, 5), expected (2, 1, 4, 5)"));
  in = p.inputs();
  Tensor<float, 2> pose1({1, 6});
  in.pose = pose1.cview();
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'pose' has shape (1, 6), expected (2, 6)"));
  in = p.inputs();
  Tensor<float, 3> K1({3, 3, 3});
  in.K = K1.cview();
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'K' has shape (3, 3, 3), expected (2, 3, 3)"));
  in = p.inputs();
  p.K(1, 0, 0) = -5.f;
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'K[1]'") && Contains("fx") && Contains("got -5"));
  p.K(1, 0, 0) = std::numeric_limits<float>::infinity();
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'K[1]' must be finite"));
  p.K(1, 0, 0) = 4.f;
  p.K(0, 1, 1) = 0.f;
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'K[0]'") && Contains("fy"));
  p.K(0, 1, 1) = 4.f;
  p.pose(1, 4) = std::numeric_limits<float>::quiet_NaN();
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'pose' must be finite") && Contains("pose[1][4]"));
  p.pose(1, 4) = 0.f;
  CHECK_NOTHROW(inverse_warp(in, o.views(true)));
  Tensor<float, 4> empty({2, 3, 0, 5});
  in.image = empty.cview();
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'image' must be non-empty"));
  in = p.inputs();
  in.image = {};
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'image' is required"));
  in = p.inputs();
  Tensor<float, 4> small_out({2, 3, 4, 4});
  CHECK_THROWS_WITH(inverse_warp(in, {small_out.view(), {}, {}, o.sampled.view()}),
                    Contains("'warped' has shape (2, 3, 4, 4), expected (2, 3, 4, 5)"));
  CHECK_THROWS_WITH(inverse_warp(in, {o.warped.view(), {}, {}, {}}), Contains("'sampled_ref' is required"));
  Options opt;
  opt.min_depth = 0;
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true), opt), Contains("'min_depth' must be finite and > 0, got 0"));
  in.ref_map = {};
  CHECK_THROWS_WITH(inverse_warp(in, o.views(true)), Contains("'sampled_ref' was given without 'ref_map'"));
  // backward
  InverseWarpWorkspace ws;
  Tensor<float, 2> g_pose({3, 6});
  CHECK_THROWS_WITH(inverse_warp_backward<float>(p.inputs(), {}, {{}, {}, g_pose.view(), {}}, ws),
                    Contains("inverse_warp_backward: argument 'grad_in.pose' has shape (3, 6), expected (2, 6)"));
  Tensor<float, 4> g_bad({2, 1, 4, 5});
  CHECK_THROWS_WITH(inverse_warp_backward<float>(p.inputs(), {g_bad.cview(), {}, {}}, {}, ws),
                    Contains("'grad_out.warped' has shape (2, 1, 4, 5), expected (2, 3, 4, 5)"));
}

#include <insta_dm/detail/reprojection.hpp>

TEST_CASE("reprojection kernel: identity motion is exact, and it agrees with reproject", "[inverse_warp][convention]") {
  const Matrix3<double> K = intrinsics_matrix(241.7, 246.3, 204.1, 62.8);
  const auto id = detail::reprojection_frame<double>(K, K, Matrix3<double>::Identity(), Vector3<double>::Zero());
  for (double x : {0.0, 17.0, 415.0})
    for (double y : {0.0, 63.0, 127.0}) {
      const auto r = detail::reproject_pixel(id, x, y, 7.3, 1e-3);
      CHECK(r.u == x);  // bit for bit
      CHECK(r.v == y);
      CHECK(r.z == 7.3);
    }
  Vector6<double> xi;
  xi << 0.1, -0.05, 0.4, 0.01, -0.02, 0.015;
  const auto f = detail::reprojection_frame<double>(K, K, euler2mat<double>(xi.tail<3>()), xi.head<3>());
  const auto r = detail::reproject_pixel(f, 100.0, 50.0, 12.0, 1e-3);
  const Vector3<double> e = reproject<double>(K, xi, Vector2<double>(100.0, 50.0), 12.0, 1e-3);
  CHECK(r.u == Approx(e(0)).epsilon(1e-12));
  CHECK(r.v == Approx(e(1)).epsilon(1e-12));
  CHECK(r.z == Approx(e(2)).epsilon(1e-12));
}
