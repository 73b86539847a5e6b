// instance_synthesis: the instance-wise view synthesis of the paper (§3.2) on a scene with one
// moving car: stage A forward-warps the source with the ego-motion (eq. 3-4, 7, 8), stage B
// inverse-warps the intermediate frame per instance with the object motion (eq. 10-14, 17).
//
//   build/examples/library/instance_synthesis    (exit status 1 when a check fails)
//
// Frames 0 (source s) and 1 (target t) with exact depths, masks and motions. Check: with the true
// object motion P^1_{t->s} the car is reconstructed better, and its propagated mask (eq. 13)
// matches the true target mask better, than with the identity object motion (the car taken as
// static).
#include <algorithm>
#include <cmath>
#include <cstdio>

#include <insta_dm/forward_warp.hpp>
#include <insta_dm/instance_synthesis.hpp>
#include <insta_dm/masks.hpp>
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

struct ObjectScore {
  double l1 = 0, iou = 0, ddiff = 0;  // on the true target mask of the car
};

}  // namespace

int main() {
  synthetic::SceneConfig config;  // 416 x 128, KITTI-like intrinsics
  config.num_frames = 2;
  config.num_objects = 1;
  config.seed = 5;
  synthetic::Scene scene = synthetic::make_scene(config);
  // The one object: a car 9 m ahead in the ego lane, 2.5 m further and 0.4 m to the right a frame
  // later, turning by 0.06 rad (the camera drives about 1 m per frame).
  synthetic::SceneObject& car = scene.objects[0];
  car.object_class = synthetic::ObjectClass::car;
  car.motion = synthetic::MotionKind::moving;
  car.size = Eigen::Vector3d(1.8, 1.5, 4.2);
  car.material = synthetic::car_material(3, Eigen::Vector3d(0.7, 0.15, 0.1), car.size);
  car.object_to_world = {synthetic::ground_pose(scene.ground_y, car.size, 0.0, 9.0, 0.0),
                         synthetic::ground_pose(scene.ground_y, car.size, 0.4, 11.5, 0.06)};
  const synthetic::Frame fs = synthetic::render_frame(scene, 0), ft = synthetic::render_frame(scene, 1);
  const Index H = scene.height, W = scene.width;
  const Tensor<double, 4> I_s = batch_of_one(fs.image), D_s = batch_of_one(fs.depth), D_t = batch_of_one(ft.depth);
  const Tensor<double, 4> I_t = batch_of_one(ft.image);
  const Tensor<double, 4> M_s = batch_of_one(synthetic::instance_masks(fs.instance_ids, 1));
  const Tensor<double, 4> M_t = batch_of_one(synthetic::instance_masks(ft.instance_ids, 1));
  Tensor<double, 3> K({1, 3, 3});
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) K(0, i, j) = scene.K(i, j);
  Tensor<double, 2> ego_st({1, 6}), ego_ts({1, 6});  // P^0_{s->t} (stage A), P^0_{t->s} (stage B)
  const Vector6<double> e_st = synthetic::camera_motion(scene, 0, 1), e_ts = synthetic::camera_motion(scene, 1, 0);
  for (int k = 0; k < 6; ++k) ego_st(0, k) = e_st(k), ego_ts(0, k) = e_ts(k);

  // Stage A (eq. 7, 8): I^fw, D^fw, M^fw = F_fw(I_s, D_s, P^0_{s->t}), masks rounded (eq. 13).
  Options opt;  // the paper's settings: alpha = 2, splat, ceil
  Tensor<double, 4> I_fw({1, 3, H, W}), D_fw({1, 1, H, W}), V_fw({1, 1, H, W}), M_fw({1, 1, H, W});
  Tensor<std::int32_t, 4> winner({1, 1, H, W});
  ForwardWarpWorkspace<double> fw_ws;
  forward_warp<double>({I_s.cview(), D_s.cview(), ego_st.cview(), K.cview(), M_s.cview()},
                       {I_fw.view(), D_fw.view(), V_fw.view(), M_fw.view(), winner.view()}, fw_ws, opt);
  round_masks<double>(M_fw.view(), opt.mask_rounding);
  // The background mask M^0 of eq. 5: no instance in either frame.
  Tensor<double, 4> M_bg({1, 1, H, W});
  background_mask<double>(M_s.cview(), M_t.cview(), M_bg.view());

  // Stage B (eq. 10-14, 17) for an object motion P^1_{t->s}: the motion of the car's target points
  // to where the intermediate frame shows them (the car at time s seen from camera t).
  const auto stage_b = [&](const Vector6<double>& object_motion) {
    Tensor<double, 3> obj({1, 1, 6});
    for (int k = 0; k < 6; ++k) obj(0, 0, k) = object_motion(k);
    Tensor<double, 4> rec({1, 3, H, W}), valid({1, 1, H, W}), ddiff({1, 1, H, W}), weight({1, 1, H, W}),
        masks({1, 1, H, W});
    instance_reconstruction<double>({I_s.cview(), D_s.cview(), D_t.cview(), M_bg.cview(), ego_ts.cview(), I_fw.cview(),
                                     D_fw.cview(), M_fw.cview(), obj.cview(), K.cview()},
                                    {rec.view(), valid.view(), ddiff.view(), weight.view(), masks.view()}, opt);
    ObjectScore score;
    long n = 0, inter = 0, uni = 0;
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        const bool truth = M_t(0, 0, y, x) != 0, propagated = masks(0, 0, y, x) != 0;
        inter += truth && propagated;
        uni += truth || propagated;
        if (!truth) continue;
        ++n;
        for (Index c = 0; c < 3; ++c) score.l1 += std::abs(rec(0, c, y, x) - I_t(0, c, y, x)) / 3;
        score.ddiff += ddiff(0, 0, y, x);
      }
    score.l1 /= double(n);
    score.ddiff /= double(n);
    score.iou = double(inter) / double(uni);
    return score;
  };
  // True P^1_{t->s}: the car's motion from t back to s (with the camera's), then the ego-motion s -> t.
  const Vector6<double> truth = pose_compose<double>(e_st, synthetic::object_motion(scene, 1, 1, 0));
  const ObjectScore with_truth = stage_b(truth), with_identity = stage_b(Vector6<double>::Zero());

  long car_px = 0;
  for (double m : M_t.storage()) car_px += m != 0;
  std::printf("instance-wise synthesis of frame 1 from frame 0 (%ld x %ld), the car covers %ld target pixels\n",
              long(W), long(H), car_px);
  std::printf("true P^1_{t->s} [%.4f %.4f %.4f | %.4f %.4f %.4f]\n", truth(0), truth(1), truth(2), truth(3), truth(4),
              truth(5));
  std::printf("object motion   mean |I^ - I_t| on the car   D^diff on the car   IoU(propagated mask, true mask)\n");
  std::printf("true            %26.4f   %17.4f   %31.3f\n", with_truth.l1, with_truth.ddiff, with_truth.iou);
  std::printf("identity        %26.4f   %17.4f   %31.3f\n", with_identity.l1, with_identity.ddiff, with_identity.iou);

  const bool ok = with_truth.l1 < 0.5 * with_identity.l1 && with_truth.iou > with_identity.iou + 0.2;
  if (!ok) std::printf("FAILED: the true object motion does not reconstruct the car clearly better\n");
  std::printf("%s\n", ok ? "all checks passed" : "some checks FAILED");
  return ok ? 0 : 1;
}
