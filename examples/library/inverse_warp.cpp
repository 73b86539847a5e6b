// inverse_warp: inverse warping (paper eq. 2) of a synthetic frame pair, the photometric error
// L_r (eq. 19) and its backward to the depth and the pose, chained by hand the way an autograd
// wrapper chains them.
//
//   build/examples/library/inverse_warp          (exit status 1 when a check fails)
//
// Frames 0 (source s) and 1 (target t) of a static synthetic scene, with the exact target depth
// D_t and camera motion P_{t->s}. Checks: L_r with the true pose is far below L_r with a perturbed
// pose, and at the perturbed pose the descent direction -dL_r/dpose points back toward the truth.
#include <algorithm>
#include <cstdio>

#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/losses.hpp>
#include <insta_dm/synthetic/render.hpp>
#include <insta_dm/synthetic/scene.hpp>

using namespace insta_dm;

namespace {

/// A (C, H, W) image or (H, W) map of the renderer as a (1, C, H, W) double batch.
template <int N>
Tensor<double, 4> batch_of_one(const Tensor<float, N>& m) {
  const auto& s = m.shape();
  Tensor<double, 4> out({1, N == 3 ? s[0] : 1, s[N - 2], s[N - 1]});
  std::copy(m.storage().begin(), m.storage().end(), out.storage().begin());
  return out;
}

struct Evaluation {
  double loss;
  Vector6<double> grad_pose;
  double grad_depth_norm;
};

/// L_r(I_t, I_s warped with D_t and `xi` = P_{t->s}) and its gradients to the pose and D_t.
Evaluation evaluate(const Tensor<double, 4>& source, const Tensor<double, 4>& target, const Tensor<double, 4>& depth,
                    const Tensor<double, 3>& K, const Vector6<double>& xi) {
  const Index C = source.shape()[1], H = source.shape()[2], W = source.shape()[3];
  Tensor<double, 2> pose({1, 6});
  for (int k = 0; k < 6; ++k) pose(0, k) = xi(k);
  // Eq. 2: warped(p_t) = I_s(p_s), valid(p_t) = [p_s inside the source image].
  const InverseWarpInputs<double> in{source.cview(), depth.cview(), pose.cview(), K.cview(), {}};
  Tensor<double, 4> warped({1, C, H, W}), valid({1, 1, H, W});
  inverse_warp<double>(in, {warped.view(), valid.view(), {}, {}});
  // Eq. 19 with V = M^ = valid: no instances and no D^diff weighting in this example.
  const ReconstructionInputs<double> lr{target.cview(), warped.cview(), valid.cview(), valid.cview()};
  LossWorkspace<double> loss_ws;
  Evaluation e;
  e.loss = reconstruction_loss<double>(lr, loss_ws);
  // Backward: dL_r/d warped, then through the warp to D_t and the pose (valid is a step: no gradient).
  Tensor<double, 4> g_warped({1, C, H, W}), g_depth({1, 1, H, W});
  Tensor<double, 2> g_pose({1, 6});
  reconstruction_loss_backward<double>(lr, 1.0, {{}, g_warped.view(), {}}, loss_ws);
  InverseWarpWorkspace warp_ws;
  inverse_warp_backward<double>(in, {g_warped.cview(), {}, {}}, {{}, g_depth.view(), g_pose.view(), {}}, warp_ws);
  for (int k = 0; k < 6; ++k) e.grad_pose(k) = g_pose(0, k);
  double sq = 0;
  for (double g : g_depth.storage()) sq += g * g;
  e.grad_depth_norm = std::sqrt(sq);
  return e;
}

void print(const char* name, const Vector6<double>& xi, const Evaluation& e) {
  std::printf("%-14s pose [%8.4f %8.4f %8.4f %8.5f %8.5f %8.5f]  L_r %.5f  |dL/dpose| %.4f  |dL/dD_t| %.3e\n", name,
              xi(0), xi(1), xi(2), xi(3), xi(4), xi(5), e.loss, e.grad_pose.norm(), e.grad_depth_norm);
}

}  // namespace

int main() {
  synthetic::SceneConfig config;  // 416 x 128, KITTI-like intrinsics
  config.num_frames = 2;
  config.num_objects = 0;  // a static world: the camera motion explains every pixel
  config.seed = 7;
  const synthetic::Scene scene = synthetic::make_scene(config);
  const synthetic::Frame source_frame = synthetic::render_frame(scene, 0), target_frame = synthetic::render_frame(scene, 1);
  const Tensor<double, 4> source = batch_of_one(source_frame.image), target = batch_of_one(target_frame.image);
  const Tensor<double, 4> depth = batch_of_one(target_frame.depth);  // D_t, exact
  Tensor<double, 3> K({1, 3, 3});
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) K(0, i, j) = scene.K(i, j);

  const Vector6<double> truth = synthetic::camera_motion(scene, 1, 0);  // P_{t->s}
  Vector6<double> delta;  // a few pixels of error: 3 cm, 2 cm, 15 cm; 0.2 - 0.35 degrees
  delta << 0.03, -0.02, 0.15, 0.004, -0.006, 0.003;
  const Evaluation at_truth = evaluate(source, target, depth, K, truth);
  const Evaluation at_perturbed = evaluate(source, target, depth, K, truth + delta);
  std::printf("inverse warp of frame 0 into frame 1 (%ld x %ld), L_r of eq. 19 (paper form)\n", long(scene.width),
              long(scene.height));
  print("true pose", truth, at_truth);
  print("perturbed pose", truth + delta, at_perturbed);
  // At truth + delta the way back is -delta: the directional derivative along it, -g . delta, must
  // be negative (the descent direction -g has a positive component along -delta).
  const Vector6<double>& g = at_perturbed.grad_pose;
  const double toward_truth = -g.dot(delta);
  std::printf("dL/dpose at the perturbed pose [%.4f %.4f %.4f %.3f %.3f %.3f]\n", g(0), g(1), g(2), g(3), g(4), g(5));
  std::printf("derivative along the way back -g . delta = %.4f (L_r(true) - L_r(perturbed) = %.4f), cosine %.3f\n",
              toward_truth, at_truth.loss - at_perturbed.loss, toward_truth / (g.norm() * delta.norm()));

  bool ok = true;
  if (!(at_truth.loss < 0.5 * at_perturbed.loss)) {
    std::printf("FAILED: L_r with the true pose is not far below L_r with the perturbed pose\n");
    ok = false;
  }
  if (!(toward_truth < 0)) {
    std::printf("FAILED: the descent direction at the perturbed pose does not point back to the truth\n");
    ok = false;
  }
  std::printf("%s\n", ok ? "all checks passed" : "some checks FAILED");
  return ok ? 0 : 1;
}
