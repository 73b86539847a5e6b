// gauss_newton_pose: direct (photometric) pose estimation from two frames and a depth map with
// the per-pixel Jacobians of reprojection.hpp, in a hand-written Gauss-Newton: the tracking step
// of a direct-SLAM front end.
//
//   build/examples/library/gauss_newton_pose     (exit status 1 when a check fails)
//
// For every target pixel p with depth D_t(p) and every channel c, photometric constancy under the
// warp of eq. 2 gives the residual
//     r_pc(xi) = I_s,c(p_s(xi)) - I_t,c(p),    p_s(xi) = reproject_pixel(K, xi, p, D_t(p)).uv
// with the Jacobian dr/dxi = grad I_s,c(p_s) (1x2, the bilinear coordinate gradient of
// sampling.hpp) * J_uv_pose (2x6). Each iteration solves the 6x6 normal equations
//     (sum w J^T J) dxi = -sum w J^T r,    xi <- xi + dxi
// with Huber weights w (disocclusions and texture aliasing are outliers), starting from a
// perturbed pose. Checks: the estimate converges to the true P_{t->s}, to float rounding when the
// target is made from the source by eq. 2 itself, and within 2 cm / 2e-4 rad on the rendered one.
#include <algorithm>
#include <cmath>
#include <cstdio>

#include <Eigen/Dense>

#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/reprojection.hpp>
#include <insta_dm/sampling.hpp>
#include <insta_dm/synthetic/render.hpp>
#include <insta_dm/synthetic/scene.hpp>

using namespace insta_dm;

namespace {

struct Step {
  Vector6<double> dxi;
  double cost;  // mean Huber cost
  long pixels;  // pixels whose p_s is inside the source
};

/// One Gauss-Newton step at xi = P_{t->s}, images (3, H, W), depth (H, W).
Step gauss_newton_step(const Tensor<float, 3>& source, const Tensor<float, 3>& target, const Tensor<float, 2>& depth,
                       const Matrix3<double>& K, const Vector6<double>& xi) {
  const Index H = depth.shape()[0], W = depth.shape()[1];
  const double huber = 0.05;  // intensities are in [0, 1]
  Eigen::Matrix<double, 6, 6> A = Eigen::Matrix<double, 6, 6>::Zero();
  Vector6<double> b = Vector6<double>::Zero();
  Step step{Vector6<double>::Zero(), 0.0, 0};
  const auto src = source.cview();
  Eigen::Matrix<double, 2, 6> J_uv_pose;
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const Vector2<double> p(static_cast<double>(x), static_cast<double>(y));
      const auto r = reproject_pixel<double>(K, xi, p, depth(y, x), 1e-3, J_uv_pose);
      const double us = r.uv(0), vs = r.uv(1);
      if (r.clamped || !(us >= 0 && us <= double(W - 1) && vs >= 0 && vs <= double(H - 1))) continue;
      float value[3], d_du[3], d_dv[3];
      bilinear_sample<float>(src, float(us), float(vs), Padding::border, value, d_du, d_dv);
      ++step.pixels;
      for (int c = 0; c < 3; ++c) {
        const double res = double(value[c]) - double(target(c, y, x));
        const Eigen::Matrix<double, 1, 6> J = Eigen::RowVector2d(d_du[c], d_dv[c]) * J_uv_pose;
        const double a = std::abs(res), w = a <= huber ? 1.0 : huber / a;  // IRLS weight of the Huber cost
        step.cost += a <= huber ? 0.5 * res * res : huber * (a - 0.5 * huber);
        A += w * J.transpose() * J;
        b += w * J.transpose() * res;
      }
    }
  step.cost /= double(3 * step.pixels);
  step.dxi = A.ldlt().solve(-b);
  return step;
}

/// Gauss-Newton from truth + delta until the step is below 1e-7; prints the iterations and
/// returns the final error (translation in m, rotation in rad).
Eigen::Vector2d track(const char* name, const Tensor<float, 3>& source, const Tensor<float, 3>& target,
                      const Tensor<float, 2>& depth, const Matrix3<double>& K, const Vector6<double>& truth,
                      const Vector6<double>& delta) {
  std::printf("%s\niter   Huber cost   pixels   |t - t_true| (m)   |r - r_true| (rad)\n", name);
  Vector6<double> xi = truth + delta;
  for (int it = 0; it < 30; ++it) {
    const Step s = gauss_newton_step(source, target, depth, K, xi);
    std::printf("%4d   %10.3e   %6ld   %16.2e   %18.2e\n", it, s.cost, s.pixels, (xi - truth).head<3>().norm(),
                (xi - truth).tail<3>().norm());
    xi += s.dxi;
    if (s.dxi.norm() < 1e-7) break;
  }
  const Vector6<double> e = xi - truth;
  std::printf("final error [%.1e %.1e %.1e | %.1e %.1e %.1e]\n", e(0), e(1), e(2), e(3), e(4), e(5));
  return {e.head<3>().norm(), e.tail<3>().norm()};
}

bool check(const char* name, const Eigen::Vector2d& error, double t_tol, double r_tol) {
  const bool ok = error(0) < t_tol && error(1) < r_tol;
  std::printf("%s: translation error %.2e m (tolerance %.0e), rotation error %.2e rad (tolerance %.0e): %s\n", name,
              error(0), t_tol, error(1), r_tol, ok ? "ok" : "FAILED");
  return ok;
}

}  // namespace

int main() {
  synthetic::SceneConfig config;  // 416 x 128, KITTI-like intrinsics
  config.num_frames = 2;
  config.num_objects = 0;  // a static world: one rigid motion explains every pixel
  config.seed = 11;
  const synthetic::Scene scene = synthetic::make_scene(config);
  synthetic::RenderOptions render;
  render.supersampling = 4;  // anti-aliased colours, which bilinear interpolation follows closely
  const synthetic::Frame source = synthetic::render_frame(scene, 0, render), target = synthetic::render_frame(scene, 1, render);
  const Index H = scene.height, W = scene.width;
  const Vector6<double> truth = synthetic::camera_motion(scene, 1, 0);  // P_{t->s}
  Vector6<double> delta;  // the start: 5 cm / 4 cm / 20 cm and 0.3 - 0.5 degrees off
  delta << 0.05, -0.04, 0.2, 0.006, -0.008, 0.005;
  std::printf("direct pose tracking of frame 1 against frame 0 (%ld x %ld) with the true D_t\n", long(W), long(H));
  std::printf("true P_{t->s} [%.5f %.5f %.5f | %.6f %.6f %.6f]\n", truth(0), truth(1), truth(2), truth(3), truth(4),
              truth(5));

  // 1. A target made from the source by eq. 2 itself (inverse_warp with D_t and the true pose):
  //    the model is exact, so Gauss-Newton must land on the true pose up to float rounding.
  Tensor<float, 4> exact({1, 3, H, W}), src({1, 3, H, W}), depth({1, 1, H, W});
  Tensor<float, 2> pose({1, 6});
  Tensor<float, 3> K({1, 3, 3});
  std::copy(source.image.storage().begin(), source.image.storage().end(), src.storage().begin());
  std::copy(target.depth.storage().begin(), target.depth.storage().end(), depth.storage().begin());
  for (int k = 0; k < 6; ++k) pose(0, k) = float(truth(k));
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) K(0, i, j) = float(scene.K(i, j));
  inverse_warp<float>({src.cview(), depth.cview(), pose.cview(), K.cview(), {}}, {exact.view(), {}, {}, {}});
  Tensor<float, 3> exact_target({3, H, W});
  std::copy(exact.storage().begin(), exact.storage().end(), exact_target.storage().begin());
  const Eigen::Vector2d e1 = track("1. target = eq. 2 applied to the source", source.image, exact_target, target.depth,
                                   scene.K, truth, delta);
  // 2. The rendered target: point-sampled depth, pixel footprints that change with the motion and
  //    disocclusions make the photometric minimum differ from the true pose a little (mostly t_z,
  //    the least observable direction).
  const Eigen::Vector2d e2 = track("2. rendered target", source.image, target.image, target.depth, scene.K, truth, delta);

  bool ok = check("eq. 2 target", e1, 1e-5, 1e-6);
  ok = check("rendered target", e2, 2e-2, 2e-4) && ok;
  std::printf("%s\n", ok ? "all checks passed" : "some checks FAILED");
  return ok ? 0 : 1;
}
