// The forward geometry, the instance-wise synthesis and the objective against the exact ground
// truth of the synthetic scenes: hole statistics of forward warping (paper Fig. 4), instance-wise
// reconstruction of moving objects vs ego-only inverse warping (Fig. 3), propagated masks vs the
// true masks, and the objective's minimum at the true depth and motions.
#include <catch2/catch.hpp>

#include <array>
#include <cmath>
#include <cstdio>
#include <utility>
#include <vector>

#include <insta_dm/objective.hpp>
#include <insta_dm/synthetic/render.hpp>
#include <insta_dm/synthetic/scene.hpp>
#include <insta_dm/warp.hpp>

using namespace insta_dm;
using namespace insta_dm::synthetic;

namespace {

/// Frames t and t+1 of a scene as a batch of one, with the true motions.
struct TruePair {
  Scene scene;
  Index H, W, N;
  std::array<Frame, 2> frame;
  std::array<Tensor<float, 4>, 2> image, depth, masks;
  std::array<Tensor<float, 2>, 2> ego;  // P^0_{t->t+1}, P^0_{t+1->t}
  std::array<Tensor<float, 3>, 2> obj;  // per direction d (source d, target 1-d): P^k_{target->source}, residual
  Tensor<float, 3> K;
  Flow visible_12;                      // flow t+1 -> t: which target pixels of direction 0 are seen in t

  TruePair(const Scene& s, Index t) : scene(s), H(s.height), W(s.width), N(s.num_objects()), K({1, 3, 3}) {
    for (int f = 0; f < 2; ++f) {
      frame[f] = render_frame(s, t + f);
      image[f] = Tensor<float, 4>({1, 3, H, W});
      std::copy(frame[f].image.storage().begin(), frame[f].image.storage().end(), image[f].storage().begin());
      depth[f] = Tensor<float, 4>({1, 1, H, W});
      std::copy(frame[f].depth.storage().begin(), frame[f].depth.storage().end(), depth[f].storage().begin());
      const Tensor<float, 3> m = instance_masks(frame[f].instance_ids, N);
      masks[f] = Tensor<float, 4>({1, N, H, W});
      std::copy(m.storage().begin(), m.storage().end(), masks[f].storage().begin());
      ego[f] = Tensor<float, 2>({1, 6});
      obj[f] = Tensor<float, 3>({1, N, 6});
    }
    const Vector6<double> e01 = camera_motion(s, t, t + 1), e10 = camera_motion(s, t + 1, t);
    for (int j = 0; j < 6; ++j) {
      ego[0](0, j) = float(e01(j));
      ego[1](0, j) = float(e10(j));
    }
    for (Index k = 0; k < N; ++k) {
      const int id = int(k + 1);
      // direction 0 (t -> t+1): target points of t+1 back to time t, then the ego-motion to camera t+1
      const Vector6<double> r0 = pose_compose<double>(e01, object_motion(s, id, t + 1, t));
      const Vector6<double> r1 = pose_compose<double>(e10, object_motion(s, id, t, t + 1));
      for (int j = 0; j < 6; ++j) {
        obj[0](0, k, j) = float(r0(j));
        obj[1](0, k, j) = float(r1(j));
      }
    }
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) K(0, i, j) = float(s.K(i, j));
    visible_12 = render_flow(s, t + 1, t);
  }
  SynthesisInputs<float> frames() const {
    return {{image[0].cview(), image[1].cview()}, {depth[0].cview(), depth[1].cview()},
            {masks[0].cview(), masks[1].cview()}, {ego[0].cview(), ego[1].cview()}, K.cview()};
  }
  bool moving(int id) const { return scene.objects[static_cast<std::size_t>(id - 1)].motion != MotionKind::parked; }
};

Scene generated(std::uint64_t seed, Index objects = 8) {
  SceneConfig c;
  c.width = 416;
  c.height = 128;
  c.num_frames = 2;
  c.num_objects = objects;
  c.seed = seed;
  return make_scene(c);
}

struct Psnr {
  double se = 0;
  long n = 0;
  void add(double e2) {
    se += e2;
    ++n;
  }
  double value() const { return 10.0 * std::log10(3.0 * double(n) / se); }
};

double err2(const Tensor<float, 4>& a, const Tensor<float, 4>& b, Index y, Index x) {
  double e = 0;
  for (Index c = 0; c < 3; ++c) e += std::pow(double(a(0, c, y, x)) - double(b(0, c, y, x)), 2);
  return e;
}

/// The car driving with the camera with the most pixels in the pair (its smaller count of the two
/// frames), and that count; -1 without one.
std::pair<Index, Index> largest_with_camera(const TruePair& p) {
  Index best = -1, best_px = 0;
  for (Index k = 0; k < p.N; ++k) {
    if (p.scene.objects[static_cast<std::size_t>(k)].motion != MotionKind::with_camera) continue;
    Index n = 0, m = 0;
    for (Index y = 0; y < p.H; ++y)
      for (Index x = 0; x < p.W; ++x) {
        n += p.masks[0](0, k, y, x) != 0.0f;
        m += p.masks[1](0, k, y, x) != 0.0f;
      }
    if (std::min(n, m) > best_px) {
      best_px = std::min(n, m);
      best = k;
    }
  }
  return {best, best_px};
}

}  // namespace

TEST_CASE("scenes: pre-upsampling by alpha fills the holes of forward warping (Fig. 4)", "[scenes][forward_warp]") {
  double hole[4] = {0, 0, 0, 0};
  long n = 0;
  for (std::uint64_t seed : {1, 2}) {
    const TruePair p(generated(seed, 0), 0);  // static world: every hole is an artefact of splatting
    // target pixels of frame t+1 that frame t sees (not occluded there, not out of its view)
    std::vector<char> seen(static_cast<std::size_t>(p.H * p.W));
    for (Index y = 0; y < p.H; ++y)
      for (Index x = 0; x < p.W; ++x) seen[static_cast<std::size_t>(y * p.W + x)] = p.visible_12.visibility(y, x) == 0;
    for (int alpha = 1; alpha <= 3; ++alpha) {
      Options opt;
      opt.upsample = alpha;
      Tensor<float, 4> w({1, 3, p.H, p.W}), d({1, 1, p.H, p.W}), v({1, 1, p.H, p.W});
      Tensor<std::int32_t, 4> idx({1, 1, p.H, p.W});
      ForwardWarpWorkspace<float> ws;
      forward_warp<float>({p.image[0].cview(), p.depth[0].cview(), p.ego[0].cview(), p.K.cview(), {}},
                          {w.view(), d.view(), v.view(), {}, idx.view()}, ws, opt);
      for (Index y = 0; y < p.H; ++y)
        for (Index x = 0; x < p.W; ++x)
          if (seen[static_cast<std::size_t>(y * p.W + x)]) {
            hole[alpha] += v(0, 0, y, x) == 0.0f;
            if (alpha == 1) ++n;
          }
    }
  }
  for (int a = 1; a <= 3; ++a) hole[a] /= double(n);
  std::printf("[test_synthesis_scenes] hole fraction of forward warping on visible pixels (416x128, %ld px): "
              "alpha 1: %.4f, alpha 2: %.4f, alpha 3: %.4f\n", n, hole[1], hole[2], hole[3]);
  CHECK(hole[1] > 0.02);
  CHECK(hole[2] < 0.2 * hole[1]);
  CHECK(hole[3] <= hole[2]);
}

TEST_CASE("scenes: instance-wise synthesis fixes moving objects; propagated masks match the truth",
          "[scenes][instance_synthesis]") {
  // Target frame t+1 synthesised from frame t with the true depths and motions, on target pixels
  // seen in frame t and away from surface boundaries. Pixels that two instances claim (M^ > 1: one
  // instance's warp lands on another's, eq. 12 then adds both) are counted apart.
  for (auto mode : {ForwardImageMode::splat, ForwardImageMode::inverse_resample}) {
    Psnr static_bg, moving_ego, moving_inst, parked_inst;
    long overlap = 0;
    double iou_sum = 0;
    int iou_n = 0;
    for (std::uint64_t seed : {1, 2, 3}) {
      const TruePair p(generated(seed), 0);
      Options opt;  // paper preset: alpha 2, exact intrinsics, ceil; the image mode varies
      opt.forward_image = mode;
      InstanceWiseSynthesis<float> syn(opt);
      syn.warp(p.frames());
      syn.reconstruct({p.obj[0].cview(), p.obj[1].cview()});
      const auto& D = syn.direction(0);  // frame t -> frame t+1
      // ego-only: inverse warp of frame t with D_{t+1} and P^0_{t+1->t}
      Tensor<float, 4> ego({1, 3, p.H, p.W}), ego_valid({1, 1, p.H, p.W});
      inverse_warp<float>({p.image[0].cview(), p.depth[1].cview(), p.ego[1].cview(), p.K.cview(), {}},
                          {ego.view(), ego_valid.view(), {}, {}});
      const Frame& tgt = p.frame[1];
      for (Index y = 1; y + 1 < p.H; ++y)
        for (Index x = 1; x + 1 < p.W; ++x) {
          if (p.visible_12.visibility(y, x) != 0) continue;  // seen in frame t
          bool interior = true;
          for (Index dy = -1; dy <= 1; ++dy)
            for (Index dx = -1; dx <= 1; ++dx) interior &= tgt.surface_ids(y + dy, x + dx) == tgt.surface_ids(y, x);
          if (!interior || D.valid_mask(0, 0, y, x) == 0.0f) continue;
          const int id = tgt.instance_ids(y, x);
          if (id == 0) {
            static_bg.add(err2(D.reconstruction, p.image[1], y, x));
          } else if (D.valid_mask(0, 0, y, x) > 1.0f) {
            ++overlap;
          } else if (p.moving(id)) {
            moving_ego.add(err2(ego, p.image[1], y, x));
            moving_inst.add(err2(D.reconstruction, p.image[1], y, x));
          } else {
            parked_inst.add(err2(D.reconstruction, p.image[1], y, x));
          }
        }
      for (Index k = 0; k < p.N; ++k) {
        Index inter = 0, uni = 0, truth = 0;
        for (Index y = 0; y < p.H; ++y)
          for (Index x = 0; x < p.W; ++x) {
            const bool a = D.propagated_masks(0, k, y, x) != 0.0f, b = p.masks[1](0, k, y, x) != 0.0f;
            inter += a && b;
            uni += a || b;
            truth += b;
          }
        if (truth < 200) continue;  // small or absent in the target
        iou_sum += double(inter) / double(uni);
        ++iou_n;
      }
    }
    const double iou = iou_sum / iou_n;
    std::printf("[test_synthesis_scenes] %s, 416x128, seeds 1-3: static background (eq. 10) %.2f dB (%ld px); moving "
                "objects: ego-only inverse warp %.2f dB, instance-wise fw->iw (eq. 11) %.2f dB (%ld px); parked objects "
                "fw->iw %.2f dB (%ld px); %ld px claimed by two instances; propagated vs true target masks: mean IoU "
                "%.3f over %d instances\n",
                mode == ForwardImageMode::splat ? "splat (paper)" : "inverse_resample (reference)", static_bg.value(),
                static_bg.n, moving_ego.value(), moving_inst.value(), moving_inst.n, parked_inst.value(), parked_inst.n,
                overlap, iou, iou_n);
    REQUIRE(moving_inst.n > 2000);
    REQUIRE(iou_n >= 5);
    if (mode == ForwardImageMode::splat) {
      CHECK(iou > 0.85);
      // Nearest-neighbour colours in the intermediate frame cost accuracy on fine object textures,
      // but the instance-wise warp still clearly beats the ego-only one on moving objects.
      CHECK(moving_inst.value() > moving_ego.value() + 3.0);
    } else {
      CHECK(iou > 0.8);  // bilinear masks rounded up are a little fatter than splatted ones
      // Resampling the intermediate frame bilinearly, moving objects come out near the static level.
      CHECK(moving_inst.value() > moving_ego.value() + 8.0);
      CHECK(moving_inst.value() > static_bg.value() - 6.0);
    }
  }
}

TEST_CASE("scenes: the objective is minimal at the true depth and object motion", "[scenes][objective]") {
  // The paper's hard case: a car driving with the camera, which ego-only warping explains best with
  // infinite depth. We take the largest one (seed 3, present in both frames). For such a car the
  // instance-wise warp is blind to a depth scale (forward and inverse translations cancel), which is
  // why the paper adds L_h: the instance-wise objective here is L_r + 0.5 L_g on the car plus its L_h.
  const TruePair p(generated(3), 0);
  const std::pair<Index, Index> car = largest_with_camera(p);
  const Index best = car.first, best_px = car.second;
  REQUIRE(best >= 0);
  REQUIRE(best_px > 300);
  Options opt;
  opt.weights = LossWeights{1.0, 0.5, 0.0, 0.0, 0.0};  // the view-synthesis terms L_r + L_g
  const auto objective = [&](float depth_scale, float dx, bool instances) {
    TruePair q = p;
    for (int f = 0; f < 2; ++f)
      for (auto& v : q.depth[f].storage()) v *= depth_scale;
    q.obj[0](0, best, 0) += dx;
    if (!instances) {  // ego-only: no instance knowledge, the whole frame is background
      for (int f = 0; f < 2; ++f) std::fill(q.masks[f].storage().begin(), q.masks[f].storage().end(), 0.0f);
    }
    Objective<float> f(opt);
    f.warp(q.frames());
    f.evaluate({q.obj[0].cview(), q.obj[1].cview()}, 1.6f);
    // L_r + 0.5 L_g of direction 0, on the pixels of the chosen object in the target frame
    const auto& D = f.synthesis().direction(0);
    double num = 0, den = 0;
    for (Index y = 0; y < p.H; ++y)
      for (Index x = 0; x < p.W; ++x) {
        if (p.masks[1](0, best, y, x) == 0.0f || D.valid_mask(0, 0, y, x) == 0.0f) continue;
        double l1 = 0;
        for (Index c = 0; c < 3; ++c) l1 += std::abs(double(D.reconstruction(0, c, y, x)) - double(q.image[1](0, c, y, x)));
        num += D.weight(0, 0, y, x) * l1 / 3.0 + 0.5 * D.inconsistency(0, 0, y, x);
        den += 1;
      }
    double value = den > 0 ? num / den : 1e9;
    if (instances) {  // + L_h (eq. 23) of the object in the target, with its true height as p_h
      Tensor<float, 4> mask({1, 1, p.H, p.W});
      for (Index y = 0; y < p.H; ++y)
        for (Index x = 0; x < p.W; ++x) mask(0, 0, y, x) = p.masks[1](0, best, y, x);
      LossWorkspace<float> ws;
      const float height = float(p.scene.objects[static_cast<std::size_t>(best)].size.y());
      value += height_loss<float>({q.depth[1].cview(), mask.cview(), q.K.cview(), height}, ws, opt);
    }
    return value;
  };
  const float scales[] = {0.7f, 0.85f, 1.0f, 1.3f, 2.0f};
  const float offsets[] = {-0.4f, -0.2f, 0.0f, 0.2f, 0.4f};
  double inst_scale[5], ego_scale[5], inst_dx[5];
  for (int i = 0; i < 5; ++i) {
    inst_scale[i] = objective(scales[i], 0.0f, true);
    ego_scale[i] = objective(scales[i], 0.0f, false);
    inst_dx[i] = objective(1.0f, offsets[i], true);
  }
  const auto argmin = [](const double* v) { return int(std::min_element(v, v + 5) - v); };
  std::printf("[test_synthesis_scenes] seed 3, car %ld driving with the camera (%ld px), L_r + 0.5 L_g on its pixels (+ L_h, instance-wise):\n"
              "  depth scale   ", best + 1, best_px);
  for (float s : scales) std::printf("%8.2f", s);
  std::printf("\n  instance-wise ");
  for (double v : inst_scale) std::printf("%8.4f", v);
  std::printf("\n  ego-only      ");
  for (double v : ego_scale) std::printf("%8.4f", v);
  std::printf("\n  x offset (m)  ");
  for (float s : offsets) std::printf("%8.2f", s);
  std::printf("\n  instance-wise ");
  for (double v : inst_dx) std::printf("%8.4f", v);
  std::printf("\n");
  CHECK(argmin(inst_scale) == 2);  // instance-wise: the true depth ...
  CHECK(argmin(inst_dx) == 2);     // ... and the true object motion minimise it
  CHECK(argmin(ego_scale) > 2);    // ego-only: a larger depth explains the object better
  CHECK(ego_scale[2] > inst_scale[2]);
}

TEST_CASE("scenes: with an under-estimated object motion, L_g places a car driving with the camera far away",
          "[scenes][objective]") {
  // Why adding L_g made object depth worse in our Table 3 runs (docs/experiments.md): the
  // Obj-PoseNet's motions start near zero and stay at 0.5-0.65 of the truth. For a car driving with
  // the camera whose own motion is predicted as c times the true one, the instance-wise warp leaves
  // it a residual (1 - c) x the camera's translation; D^diff (eq. 16) of that residual is
  // ~|(1 - c) t_z| / (2 D): the further the car is placed, the smaller L_g (eq. 20), whatever its
  // texture. At c = 1 the warp is blind to the car's depth scale (the case above).
  const TruePair p(generated(3), 0);
  const std::pair<Index, Index> car = largest_with_camera(p);
  const Index best = car.first, best_px = car.second;
  REQUIRE(best >= 0);
  const int id = int(best + 1);
  // its own motion P^k_{t->fw} per direction (target -> intermediate frame; see TruePair)
  const Vector6<double> own[2] = {pose_compose<double>(camera_motion(p.scene, 0, 1), object_motion(p.scene, id, 1, 0)),
                                  pose_compose<double>(camera_motion(p.scene, 1, 0), object_motion(p.scene, id, 0, 1))};
  Options opt;
  opt.weights = LossWeights{1.0, 0.5, 0.0, 0.0, 0.0};
  struct Terms {
    double photometric, geometric;  // means over the car's valid target pixels, direction 0
  };
  const auto terms = [&](double depth_scale, double c) {
    TruePair q = p;
    for (int f = 0; f < 2; ++f) {
      for (Index y = 0; y < p.H; ++y)  // the car alone is placed depth_scale times further
        for (Index x = 0; x < p.W; ++x)
          if (p.masks[f](0, best, y, x) != 0.0f) q.depth[f](0, 0, y, x) *= float(depth_scale);
      for (int j = 0; j < 6; ++j) q.obj[f](0, best, j) = float(c * own[f](j));
    }
    Objective<float> f(opt);
    f.warp(q.frames());
    f.evaluate({q.obj[0].cview(), q.obj[1].cview()}, 1.6f);
    const auto& D = f.synthesis().direction(0);
    Terms t{0, 0};
    long n = 0;
    for (Index y = 0; y < p.H; ++y)
      for (Index x = 0; x < p.W; ++x) {
        if (p.masks[1](0, best, y, x) == 0.0f || D.valid_mask(0, 0, y, x) == 0.0f) continue;
        double l1 = 0;
        for (Index ch = 0; ch < 3; ++ch) l1 += std::abs(double(D.reconstruction(0, ch, y, x)) - double(q.image[1](0, ch, y, x)));
        t.photometric += D.weight(0, 0, y, x) * l1 / 3.0;
        t.geometric += D.inconsistency(0, 0, y, x);
        ++n;
      }
    REQUIRE(n > 100);
    t.photometric /= double(n);
    t.geometric /= double(n);
    return t;
  };
  const double scales[] = {1.0, 1.5, 2.0, 3.0, 5.0, 8.0};
  const double cs[] = {0.0, 0.25, 0.5, 0.65, 0.8, 1.0};
  double G[6][6], P[6][6];
  std::printf("[test_synthesis_scenes] seed 3, car %ld driving with the camera (%ld px): its own motion x c, its depth x s;\n"
              "  L_g = mean D^diff / L_r = mean (1 - D^diff) |I - I^| on its pixels (direction 0)\n  c \\ s ", best + 1, best_px);
  for (double s : scales) std::printf("%16.1f", s);
  std::printf("\n");
  for (int i = 0; i < 6; ++i) {
    std::printf("  %5.2f ", cs[i]);
    for (int j = 0; j < 6; ++j) {
      const Terms t = terms(scales[j], cs[i]);
      G[i][j] = t.geometric;
      P[i][j] = t.photometric;
      std::printf("   %6.4f/%6.4f", G[i][j], P[i][j]);
    }
    std::printf("\n");
  }
  for (int i = 0; i < 4; ++i) {  // c <= 0.65: the further the car, the smaller L_g ...
    for (int j = 0; j + 1 < 6; ++j) CHECK(G[i][j + 1] < G[i][j]);
    CHECK(G[i][5] < 0.5 * G[i][0]);
  }
  for (int j = 0; j < 6; ++j) CHECK(G[5][j] <= G[4][j]);  // ... and L_g at the true motion lowest at every scale
  // At c = 0.5, L_r alone places the car nearer than L_r + 0.5 L_g does: L_g pulls it to the far end.
  const auto argmin_s = [&](double g) {
    int best_j = 0;
    for (int j = 1; j < 6; ++j)
      if (P[2][j] + g * G[2][j] < P[2][best_j] + g * G[2][best_j]) best_j = j;
    return best_j;
  };
  std::printf("  c = 0.5: L_r is least at s = %.1f, L_r + 0.5 L_g at s = %.1f\n", scales[argmin_s(0.0)], scales[argmin_s(0.5)]);
  CHECK(argmin_s(0.5) > argmin_s(0.0));
  CHECK(argmin_s(0.5) == 5);
  CHECK(G[0][0] - G[5][0] > 4.0 * (G[0][5] - G[5][5]));
}
