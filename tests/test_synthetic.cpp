// The synthetic scenes as a geometric oracle: known answers of the ray caster, determinism,
// consistency of ids, masks, depth, poses and flows, and the first end-to-end checks of the warping
// core (paper Fig. 3): inverse warping frame t+1 into frame t with the true depth and ego-motion
// reproduces the static world, fails on moving objects, and succeeds on them again with each
// object's own motion composed with the ego-motion.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <string>
#include <type_traits>
#include <vector>

#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/parallel.hpp>
#include <insta_dm/se3.hpp>
#include <insta_dm/synthetic/render.hpp>
#include <insta_dm/synthetic/scene.hpp>

using insta_dm::Index;
using insta_dm::Tensor;
using insta_dm::TensorView;
using insta_dm::Vector6;
using namespace insta_dm::synthetic;
using Vec = Eigen::Vector3d;

namespace {

struct Mse {
  double se = 0;  // sum of squared errors over the three channels
  long n = 0;     // pixels
  void add(double e2) {
    se += e2;
    ++n;
  }
  void add(const Mse& o) {
    se += o.se;
    n += o.n;
  }
  double mse() const { return se / (3.0 * static_cast<double>(n)); }
  double psnr() const { return 10.0 * std::log10(1.0 / mse()); }
};

/// Inverse-warps image b into frame a with depth(a) and pose (the core's inverse_warp, eq. 2).
void warp_into(const Scene& s, const Frame& a, const Frame& b, const Vector6<double>& pose, Tensor<float, 4>& warped,
               Tensor<float, 4>& valid) {
  const Index H = s.height, W = s.width;
  Tensor<float, 2> xi({1, 6});
  for (int k = 0; k < 6; ++k) xi(0, k) = static_cast<float>(pose(k));
  Tensor<float, 3> K({1, 3, 3});
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) K(0, i, j) = static_cast<float>(s.K(i, j));
  warped = Tensor<float, 4>({1, 3, H, W});
  valid = Tensor<float, 4>({1, 1, H, W});
  insta_dm::InverseWarpInputs<float> in;
  in.image = TensorView<const float, 4>(b.image.data(), {1, 3, H, W});
  in.depth = TensorView<const float, 4>(a.depth.data(), {1, 1, H, W});
  in.pose = xi.cview();
  in.K = K.cview();
  insta_dm::InverseWarpOutputs<float> out;
  out.warped = warped.view();
  out.valid = valid.view();
  insta_dm::inverse_warp(in, out);
}

/// Pixel (u, v) of frame a is visible in frame b and the bilinear footprint of where it lands lies
/// on the same face: the pixels where bilinear resampling of frame b can reproduce frame a.
bool interior(const Frame& a, const Frame& b, const Flow& f, Index v, Index u) {
  if (f.visibility(v, u) != static_cast<std::uint8_t>(Visibility::visible)) return false;
  const Index H = a.depth.shape()[0], W = a.depth.shape()[1];
  const double x = static_cast<double>(u) + f.flow(0, v, u), y = static_cast<double>(v) + f.flow(1, v, u);
  const Index x0 = static_cast<Index>(std::floor(x)), y0 = static_cast<Index>(std::floor(y));
  for (Index dy = 0; dy < 2; ++dy)
    for (Index dx = 0; dx < 2; ++dx) {
      const Index xx = std::min(x0 + dx, W - 1), yy = std::min(y0 + dy, H - 1);
      if (b.surface_ids(yy, xx) != a.surface_ids(v, u)) return false;
    }
  return true;
}

struct WarpErrors {
  Mse static_world;            // background pixels, ego-motion
  Mse parked;                  // pixels of parked objects, ego-motion
  Mse moving_ego;              // pixels of moving / with_camera objects, ego-motion only
  Mse moving_own;              // the same pixels, each object's composed motion
};

/// Warps frame t+1 into frame t with the true depth of t and (a) the ego-motion, (b) each
/// object's composed motion; accumulates squared errors over interior pixels.
void accumulate_warp_errors(const Scene& s, Index t, WarpErrors& e) {
  const Frame a = render_frame(s, t), b = render_frame(s, t + 1);
  const Flow f = render_flow(s, t, t + 1);
  const Index H = s.height, W = s.width;
  Tensor<float, 4> ego, ego_valid;
  warp_into(s, a, b, camera_motion(s, t, t + 1), ego, ego_valid);
  auto err2 = [&](const Tensor<float, 4>& w, Index v, Index u) {
    double se = 0;
    for (Index c = 0; c < 3; ++c) se += std::pow(static_cast<double>(w(0, c, v, u)) - a.image(c, v, u), 2);
    return se;
  };
  for (Index v = 0; v < H; ++v)
    for (Index u = 0; u < W; ++u) {
      if (!interior(a, b, f, v, u) || ego_valid(0, 0, v, u) == 0) continue;
      const int id = a.instance_ids(v, u);
      if (id == 0)
        e.static_world.add(err2(ego, v, u));
      else if (s.objects[static_cast<std::size_t>(id - 1)].motion == MotionKind::parked)
        e.parked.add(err2(ego, v, u));
      else
        e.moving_ego.add(err2(ego, v, u));
    }
  for (const SceneObject& o : s.objects) {
    if (o.motion == MotionKind::parked) continue;
    Tensor<float, 4> own, own_valid;
    warp_into(s, a, b, object_motion(s, o.id, t, t + 1), own, own_valid);
    for (Index v = 0; v < H; ++v)
      for (Index u = 0; u < W; ++u)
        if (a.instance_ids(v, u) == o.id && interior(a, b, f, v, u) && ego_valid(0, 0, v, u) != 0) {
          REQUIRE(own_valid(0, 0, v, u) == 1.0f);  // visible in b: the own-motion warp lands inside
          e.moving_own.add(err2(own, v, u));
        }
  }
}

/// A scene of the generator's static world (seed 7, 1 m per frame) with hand-placed objects at
/// moderate distances covering every kind of motion: a car ahead, an oncoming car, a turning car
/// (yaw rate), a crossing pedestrian, a car driving with the camera, a parked car.
Scene hand_placed_scene(Index W, Index H, Index F) {
  SceneConfig c;
  c.width = W;
  c.height = H;
  c.num_frames = F;
  c.num_objects = 0;
  c.seed = 7;
  c.min_speed = c.max_speed = 1.0;
  Scene s = make_scene(c);
  using Path = std::function<Vec(double)>;  // t -> (x, z, yaw)
  auto add = [&](ObjectClass cls, MotionKind m, const Vec& size, const Vec& colour, const Path& path) {
    SceneObject o;
    o.id = static_cast<int>(s.objects.size()) + 1;
    o.object_class = cls;
    o.motion = m;
    o.size = size;
    o.material = cls == ObjectClass::car ? car_material(100 + static_cast<std::uint64_t>(o.id), colour, size)
                                         : pedestrian_material(100 + static_cast<std::uint64_t>(o.id), colour, Vec(0.2, 0.2, 0.4), size);
    for (Index t = 0; t < F; ++t) {
      const Vec p = path(static_cast<double>(t));
      o.object_to_world.push_back(ground_pose(s.ground_y, size, p.x(), p.y(), p.z()));
    }
    s.objects.push_back(o);
  };
  const Vec car(1.7, 1.5, 4.2), ped(0.6, 1.7, 0.5);
  const double pi = 3.14159265358979323846;
  add(ObjectClass::car, MotionKind::moving, car, Vec(0.8, 0.15, 0.1), [](double t) { return Vec(0.2, 12.0 + 0.5 * t, 0.0); });
  add(ObjectClass::car, MotionKind::moving, car, Vec(0.2, 0.3, 0.7), [&](double t) { return Vec(-3.5, 20.0 - 1.2 * t, pi); });
  add(ObjectClass::car, MotionKind::moving, car, Vec(0.85, 0.8, 0.2),
      [](double t) { return Vec(3.5 - 0.25 * t, 9.0 + 0.8 * t, -0.1 - 0.06 * t); });
  add(ObjectClass::pedestrian, MotionKind::moving, ped, Vec(0.9, 0.3, 0.3),
      [&](double t) { return Vec(5.5 - 0.15 * t, 7.0, -pi / 2 + 0.2); });
  add(ObjectClass::car, MotionKind::with_camera, car, Vec(0.9, 0.9, 0.9), [&](double t) {
    const Vec c = s.camera_to_world[static_cast<std::size_t>(t)].t;
    return Vec(c.x() + 3.5, c.z() + 16.0, 0.0);
  });
  add(ObjectClass::car, MotionKind::parked, car, Vec(0.3, 0.6, 0.3), [](double) { return Vec(-5.6, 10.0, 0.02); });
  s.validate();
  return s;
}

}  // namespace

TEST_CASE("synthetic: bad inputs throw std::invalid_argument naming the argument", "[synthetic][errors]") {
  SceneConfig c;
  auto bad = [](SceneConfig cfg, const char* name) {
    try {
      (void)make_scene(cfg);
      FAIL("make_scene accepted a bad " << name);
    } catch (const std::invalid_argument& e) {
      INFO(e.what());
      CHECK(std::string(e.what()).find(std::string("'config.") + name + "'") != std::string::npos);
    }
  };
  c.width = 0;
  bad(c, "width");
  c = SceneConfig{};
  c.height = -4;
  bad(c, "height");
  c = SceneConfig{};
  c.num_frames = 0;
  bad(c, "num_frames");
  c = SceneConfig{};
  c.num_objects = -1;
  bad(c, "num_objects");
  c.num_objects = 255;
  bad(c, "num_objects");
  c = SceneConfig{};
  c.min_speed = -1;
  bad(c, "min_speed");
  c = SceneConfig{};
  c.max_speed = 0.1;
  bad(c, "max_speed");
  c = SceneConfig{};
  c.camera_height = std::nan("");
  bad(c, "camera_height");

  CHECK_THROWS_WITH(kitti_intrinsics(0, 10), Catch::Contains("'width'"));
  SceneConfig small;
  small.width = 32;
  small.height = 16;
  small.num_frames = 2;
  const Scene s = make_scene(small);
  CHECK_THROWS_WITH(render_frame(s, 2), Catch::Contains("argument 't'") && Catch::Contains("[0, 1]"));
  CHECK_THROWS_WITH(render_flow(s, 0, -1), Catch::Contains("argument 'to'"));
  CHECK_THROWS_WITH(motion_transform(s, 5, 0, 1), Catch::Contains("argument 'id'"));
  Tensor<float, 3> wrong({3, 16, 31});
  CHECK_THROWS_WITH(render_frame<float>(s, 0, FrameOutputs<float>{wrong.view(), {}, {}, {}}),
                    Catch::Contains("argument 'image'") && Catch::Contains("(3, 16, 31)"));
  CHECK_THROWS_WITH(render_flow<float>(s, 0, 1, FlowOutputs<float>{{}, {}}), Catch::Contains("argument 'flow'"));
  RenderOptions ro;
  ro.supersampling = 0;
  CHECK_THROWS_WITH(render_frame(s, 0, ro), Catch::Contains("options.supersampling"));
  Scene broken = s;
  broken.objects.push_back(SceneObject{});
  broken.objects.back().id = 3;
  CHECK_THROWS_WITH(render_frame(broken, 0), Catch::Contains("].id must be ") && Catch::Contains("got 3"));
  CHECK_THROWS_WITH(instance_masks(Tensor<std::int32_t, 2>({2, 2}), -1), Catch::Contains("'num_instances'"));
}

TEST_CASE("synthetic: KITTI intrinsics scaled to the image size", "[synthetic]") {
  const Eigen::Matrix3d K = kitti_intrinsics(1242, 375);
  CHECK(K(0, 0) == Approx(721.5377));
  CHECK(K(1, 1) == Approx(721.5377));
  CHECK(K(0, 2) == Approx(609.5593));
  CHECK(K(1, 2) == Approx(172.854));
  const Eigen::Matrix3d K2 = kitti_intrinsics(832, 256);
  const double sx = 832.0 / 1242.0, sy = 256.0 / 375.0;
  CHECK(K2(0, 0) == Approx(721.5377 * sx));
  CHECK(K2(1, 1) == Approx(721.5377 * sy));
  CHECK(K2(0, 2) == Approx(609.5593 * sx + (sx - 1) / 2));  // centre-aligned pixels
  CHECK(K2(1, 2) == Approx(172.854 * sy + (sy - 1) / 2));
}

TEST_CASE("synthetic: known answers of the ray caster (ground, box, sky, flow, occlusion)", "[synthetic]") {
  // A camera at the origin looking down +z, the ground 1.5 m below, one 2 m cube 10 m ahead that
  // moves 1 m to the right between the two frames; no buildings.
  Scene s;
  s.width = 64;
  s.height = 48;
  s.K = insta_dm::intrinsics_matrix(50.0, 50.0, 31.5, 23.5);
  s.ground_y = 1.5;
  s.sky_radius = 1000;
  s.ground.kind = MaterialKind::ground;
  s.sky.kind = MaterialKind::sky;
  s.camera_to_world = {RigidTransform{}, RigidTransform{}};
  SceneObject box;
  box.id = 1;
  box.motion = MotionKind::moving;
  box.size = Vec(2, 2, 2);
  box.material = car_material(1, Vec(0.5, 0.5, 0.5), box.size);
  RigidTransform p0, p1;
  p0.t = Vec(0, 0, 10);
  p1.t = Vec(1, 0, 10);
  box.object_to_world = {p0, p1};
  s.objects.push_back(box);
  const Frame f = render_frame(s, 0);
  const Flow fl = render_flow(s, 0, 1);
  const double fx = 50, cx = 31.5, cy = 23.5;
  // The cube's front face z = 9, x and y in [-1, 1], spans u in 31.5 +- 50/9 = [25.94, 37.06] and
  // v in 23.5 +- 50/9 = [17.94, 29.06].
  for (Index v = 18; v <= 29; ++v)
    for (Index u = 26; u <= 37; ++u) {
      CHECK(f.depth(v, u) == Approx(9.0).epsilon(1e-6));
      CHECK(f.instance_ids(v, u) == 1);
      CHECK(f.surface_ids(v, u) == surface_id_object(s, 1, 4));  // the -z face
      CHECK(fl.flow(0, v, u) == Approx(fx * 1.0 / 9.0).epsilon(1e-5));  // 1 m at 9 m: 5.56 px
      CHECK(std::abs(fl.flow(1, v, u)) < 1e-4f);
      CHECK(fl.visibility(v, u) == static_cast<std::uint8_t>(Visibility::visible));
    }
  CHECK(f.instance_ids(17, 30) == 0);
  CHECK(f.instance_ids(30, 30) == 0);
  CHECK(f.instance_ids(23, 25) == 0);
  CHECK(f.instance_ids(23, 38) == 0);
  // Ground rows below the cube: Z = fy * 1.5 / (v - cy), and the static ground does not move.
  for (Index v = 31; v < 48; ++v) {
    CHECK(f.depth(v, 5) == Approx(50.0 * 1.5 / (static_cast<double>(v) - cy)).epsilon(1e-6));
    CHECK(f.instance_ids(v, 5) == 0);
    CHECK(f.surface_ids(v, 5) == kGroundSurface);
    CHECK(std::abs(fl.flow(0, v, 5)) < 1e-5f);
    CHECK(std::abs(fl.flow(1, v, 5)) < 1e-5f);
    CHECK(fl.visibility(v, 5) == static_cast<std::uint8_t>(Visibility::visible));
  }
  // The sky: finite, on the sphere of radius 1000 around the origin.
  CHECK(f.surface_ids(0, 0) == kSkySurface);
  const Vec ray((0 - cx) / fx, (0 - cy) / 50.0, 1.0);
  CHECK((f.depth(0, 0) * ray).norm() == Approx(1000.0).epsilon(1e-7));  // float32 depth
  // Sky and ground just right of the cube in frame 0 are hidden by the cube in frame 1 (it moved to
  // u in [31.5, 42.6]).
  for (Index v = 18; v <= 29; ++v)
    for (Index u = 38; u <= 41; ++u) {
      CHECK(f.instance_ids(v, u) == 0);
      CHECK(fl.visibility(v, u) == static_cast<std::uint8_t>(Visibility::occluded));
    }
  // Moved 7 m to the right instead, the cube's points leave the image (u > 63): out of view; the
  // ground it uncovers is visible.
  Scene s2 = s;
  s2.objects[0].object_to_world[1].t = Vec(7, 0, 10);
  const Flow fl2 = render_flow(s2, 0, 1);
  for (Index v = 18; v <= 29; ++v)
    for (Index u = 26; u <= 37; ++u) CHECK(fl2.visibility(v, u) == static_cast<std::uint8_t>(Visibility::out_of_view));
  CHECK(fl2.visibility(29, 40) == static_cast<std::uint8_t>(Visibility::visible));
}

TEST_CASE("synthetic: output is deterministic for a seed and independent of the thread count", "[synthetic]") {
  SceneConfig c;
  c.width = 104;
  c.height = 32;
  c.num_frames = 3;
  c.num_objects = 6;
  c.seed = 42;
  const Scene a = make_scene(c), b = make_scene(c);
  const Frame fa = render_frame(a, 1), fb = render_frame(b, 1);
  CHECK(fa.image.storage() == fb.image.storage());
  CHECK(fa.depth.storage() == fb.depth.storage());
  CHECK(fa.instance_ids.storage() == fb.instance_ids.storage());
  CHECK(render_flow(a, 1, 2).flow.storage() == render_flow(b, 1, 2).flow.storage());
  for (std::size_t k = 0; k < a.objects.size(); ++k)
    CHECK(a.objects[k].object_to_world[2].matrix() == b.objects[k].object_to_world[2].matrix());

  c.seed = 43;
  const Frame fc = render_frame(make_scene(c), 1);
  CHECK(fc.image.storage() != fa.image.storage());
  CHECK(scene_seed(0, 0) != scene_seed(0, 1));
  CHECK(scene_seed(0, 3) == scene_seed(0, 3));
  CHECK(scene_seed(1, 0) != scene_seed(0, 0));

  // The layout is drawn from splitmix64 only: pin a few values, so that a change of the generator
  // (or a platform giving other numbers) is caught here.
  Rng r(0);
  CHECK(r.next_u64() == 0xe220a8397b1dcdafULL);  // splitmix64's published first output for seed 0
  CHECK(r.next_u64() == 0x6e789e6aa1b965f4ULL);

  if (insta_dm::has_openmp()) {
    const int threads = insta_dm::max_threads();
    insta_dm::set_num_threads(1);
    const Frame serial = render_frame(a, 1);
    const Flow serial_flow = render_flow(a, 1, 2);
    insta_dm::set_num_threads(std::max(2, threads));
    const Frame parallel = render_frame(a, 1);
    insta_dm::set_num_threads(threads);
    CHECK(serial.image.storage() == parallel.image.storage());
    CHECK(serial_flow.flow.storage() == render_flow(a, 1, 2).flow.storage());
  }
}

TEST_CASE("synthetic: ids, masks and counts are consistent within and across frames", "[synthetic]") {
  SceneConfig c;
  c.width = 208;
  c.height = 64;
  c.num_frames = 6;
  c.num_objects = 10;
  c.seed = 3;
  const Scene s = make_scene(c);
  REQUIRE(s.num_objects() == 10);
  const Index H = s.height, W = s.width, N = s.num_objects();
  std::vector<Frame> frames;
  for (Index t = 0; t < s.num_frames(); ++t) frames.push_back(render_frame(s, t));
  Index tracked = 0, visible_total = 0;
  for (Index t = 0; t < s.num_frames(); ++t) {
    const Frame& f = frames[static_cast<std::size_t>(t)];
    const Tensor<float, 3> masks = instance_masks(f.instance_ids, N);
    const std::vector<Index> counts = instance_pixel_counts(f.instance_ids.cview(), N);
    Index sum = 0;
    for (Index k = 0; k <= N; ++k) sum += counts[static_cast<std::size_t>(k)];
    CHECK(sum == H * W);  // every id is 0..N
    for (Index v = 0; v < H; ++v)
      for (Index u = 0; u < W; ++u) {
        const int id = f.instance_ids(v, u);
        float total = 0;
        for (Index k = 0; k < N; ++k) total += masks(k, v, u);
        CHECK(total == (id > 0 ? 1.0f : 0.0f));  // masks are disjoint and cover the objects
        if (id > 0) {
          CHECK(masks(id - 1, v, u) == 1.0f);
          // The face hit belongs to that object.
          const int face = f.surface_ids(v, u) - surface_id_object(s, id, 0);
          CHECK((face >= 0 && face < 6));
        } else {
          CHECK(f.surface_ids(v, u) < surface_id_object(s, 1, 0));
        }
      }
    for (Index k = 1; k <= N; ++k) visible_total += counts[static_cast<std::size_t>(k)] > 0;
    if (t + 1 == s.num_frames()) break;
    // Ids are tracked: a visible point of object k lands on a pixel of object k in frame t+1.
    const Flow fl = render_flow(s, t, t + 1);
    const Frame& g = frames[static_cast<std::size_t>(t + 1)];
    for (Index v = 0; v < H; ++v)
      for (Index u = 0; u < W; ++u) {
        const int id = f.instance_ids(v, u);
        if (id == 0 || !interior(f, g, fl, v, u)) continue;
        const Index x = static_cast<Index>(std::lround(u + fl.flow(0, v, u)));
        const Index y = static_cast<Index>(std::lround(v + fl.flow(1, v, u)));
        CHECK(g.instance_ids(y, x) == id);
        ++tracked;
      }
  }
  CHECK(tracked > 500);
  CHECK(visible_total > 10);
}

TEST_CASE("synthetic: the renderer's flow equals the flow implied by depth, ids and poses", "[synthetic]") {
  SceneConfig c;
  c.width = 208;
  c.height = 64;
  c.num_frames = 3;
  c.num_objects = 10;
  c.seed = 11;
  const Scene s = make_scene(c);
  const Eigen::Matrix3d Ki = insta_dm::intrinsics_inverse(s.K);
  double max_err = 0;
  Index object_pixels = 0;
  for (Index t = 0; t + 1 < s.num_frames(); ++t)
    for (const Index to : {t + 1, t == 0 ? Index(2) : Index(0)}) {  // neighbours and a frame further away
      const Frame f = render_frame(s, t);
      const Flow fl = render_flow(s, t, to);
      std::vector<Vector6<double>> motion;
      for (int k = 0; k <= s.num_objects(); ++k) motion.push_back(object_motion(s, k, t, to));
      for (Index v = 0; v < s.height; ++v)
        for (Index u = 0; u < s.width; ++u) {
          const int id = f.instance_ids(v, u);
          const Vec X = insta_dm::backproject<double>(Ki, insta_dm::Vector2<double>(u, v), f.depth(v, u));
          const Vec Y = insta_dm::transform_point<double>(motion[static_cast<std::size_t>(id)], X);
          if (Y.z() < 0.1) continue;  // behind the camera (flow there is clamped)
          const insta_dm::Vector2<double> p = insta_dm::project<double>(s.K, Y, 1e-3);
          const double err = std::hypot(p.x() - u - fl.flow(0, v, u), p.y() - v - fl.flow(1, v, u));
          max_err = std::max(max_err, err);
          object_pixels += id > 0;
        }
    }
  INFO("max |flow(depth, poses) - flow(renderer)| = " << max_err << " px");
  CHECK(max_err < 1e-4);  // float32 depth (relative 6e-8): a few 1e-6 px
  CHECK(object_pixels > 100);
}

TEST_CASE("synthetic: forward and backward flows agree except on occlusions", "[synthetic]") {
  SceneConfig c;
  c.width = 208;
  c.height = 64;
  c.num_frames = 2;
  c.num_objects = 10;
  c.seed = 5;
  const Scene s = make_scene(c);
  const Frame a = render_frame(s, 0), b = render_frame(s, 1);
  const Flow fw = render_flow(s, 0, 1), bw = render_flow(s, 1, 0);
  const Index H = s.height, W = s.width;
  double max_interior = 0;
  Index n_interior = 0, n_occluded = 0, n_occluded_inconsistent = 0, n_visible = 0;
  for (Index v = 0; v < H; ++v)
    for (Index u = 0; u < W; ++u) {
      const double x = static_cast<double>(u) + fw.flow(0, v, u), y = static_cast<double>(v) + fw.flow(1, v, u);
      const std::uint8_t vis = fw.visibility(v, u);
      if (vis == static_cast<std::uint8_t>(Visibility::out_of_view)) {
        CHECK_FALSE((x >= 0 && x <= W - 1 && y >= 0 && y <= H - 1));
        continue;
      }
      float back[2];
      insta_dm::bilinear_sample<float>(bw.flow.cview(), static_cast<float>(x), static_cast<float>(y), insta_dm::Padding::border,
                                       back);
      const double gap = std::hypot(fw.flow(0, v, u) + back[0], fw.flow(1, v, u) + back[1]);
      if (vis == static_cast<std::uint8_t>(Visibility::visible)) {
        ++n_visible;
        if (interior(a, b, fw, v, u)) {
          max_interior = std::max(max_interior, gap);
          ++n_interior;
        }
      } else {
        ++n_occluded;
        n_occluded_inconsistent += gap > 0.5;
      }
    }
  INFO("max forward-backward gap on interior visible pixels " << max_interior << " px over " << n_interior
                                                              << "; occluded " << n_occluded << ", of which "
                                                              << n_occluded_inconsistent << " inconsistent by > 0.5 px");
  CHECK(n_interior > H * W / 2);
  CHECK(max_interior < 0.005);  // only the bilinear interpolation error of a smooth flow field (~1e-3 px)
  CHECK(n_visible > n_interior);
  // Occluded points land on another surface, whose backward flow leads elsewhere.
  CHECK(n_occluded > 20);
  CHECK(n_occluded_inconsistent > 0.7 * static_cast<double>(n_occluded));
}

TEST_CASE("synthetic: composed object motion, with pose_compose / pose_inverse", "[synthetic]") {
  const Scene s = hand_placed_scene(208, 64, 3);
  for (const SceneObject& o : s.objects) {
    for (Index t = 0; t + 1 < s.num_frames(); ++t) {
      // P^k_{t->t+1} = T_cam(t+1)^-1 T_obj(t+1) T_obj(t)^-1 T_cam(t): camera t -> world -> object
      // -> world at t+1 -> camera t+1, composed right to left with pose_compose(xi_bc, xi_ab).
      const Vector6<double> C0 = s.camera_to_world[static_cast<std::size_t>(t)].pose_vector();  // P_{cam t -> world}
      const Vector6<double> C1 = s.camera_to_world[static_cast<std::size_t>(t + 1)].pose_vector();
      const Vector6<double> O0 = o.object_to_world[static_cast<std::size_t>(t)].pose_vector();  // P_{obj -> world at t}
      const Vector6<double> O1 = o.object_to_world[static_cast<std::size_t>(t + 1)].pose_vector();
      using insta_dm::pose_compose;
      using insta_dm::pose_inverse;
      const Vector6<double> P =
          pose_compose<double>(pose_inverse<double>(C1), pose_compose<double>(O1, pose_compose<double>(pose_inverse<double>(O0), C0)));
      const Vector6<double> ref = object_motion(s, o.id, t, t + 1);
      CHECK((P - ref).cwiseAbs().maxCoeff() < 1e-12);
      // It maps a corner of the box seen from camera t onto the same corner seen from camera t+1.
      const Vec corner_local = 0.5 * o.size;
      const Vec in_t = s.camera_to_world[static_cast<std::size_t>(t)].inverse() * (o.object_to_world[static_cast<std::size_t>(t)] * corner_local);
      const Vec in_t1 =
          s.camera_to_world[static_cast<std::size_t>(t + 1)].inverse() * (o.object_to_world[static_cast<std::size_t>(t + 1)] * corner_local);
      CHECK((insta_dm::transform_point<double>(P, in_t) - in_t1).norm() < 1e-12);
      if (o.motion == MotionKind::parked) CHECK((P - camera_motion(s, t, t + 1)).cwiseAbs().maxCoeff() < 1e-12);
      if (o.motion == MotionKind::with_camera) {
        // The "infinite depth" case: only the camera's rotation remains (plus its tiny vertical bob).
        const Vector6<double> ego = camera_motion(s, t, t + 1);
        CHECK(P.head<3>().norm() < 0.05);
        CHECK((P.tail<3>() - insta_dm::mat2euler<double>(insta_dm::euler2mat<double>(ego.tail<3>()))).norm() < 1e-12);
      }
    }
  }
}

TEST_CASE("synthetic: inverse warping with true depth and motion (paper Fig. 3)", "[synthetic][warp]") {
  // Frame t+1 warped into frame t with the true depth of t, on pixels visible in t+1 whose bilinear
  // footprint stays on one face; 416 x 128, no anti-aliasing.
  auto report = [](const char* what, const WarpErrors& e) {
    std::printf("[test_synthetic] %s: static %.2f dB (%ld px), parked objects %.2f dB (%ld px), moving objects: ego-motion "
                "only %.2f dB, own composed motion %.2f dB (%ld px)\n",
                what, e.static_world.psnr(), e.static_world.n, e.parked.n ? e.parked.psnr() : 0.0, e.parked.n,
                e.moving_ego.psnr(), e.moving_own.psnr(), e.moving_own.n);
  };
  SECTION("hand-placed objects of every motion kind") {
    const Scene s = hand_placed_scene(416, 128, 3);
    WarpErrors e;
    for (Index t = 0; t + 1 < s.num_frames(); ++t) accumulate_warp_errors(s, t, e);
    report("hand-placed scene", e);
    REQUIRE(e.static_world.n > 30000);
    REQUIRE(e.moving_own.n > 2000);
    REQUIRE(e.parked.n > 300);
    CHECK(e.static_world.psnr() > 35.0);
    CHECK(e.parked.psnr() > 35.0);                                 // parked objects are static
    CHECK(e.moving_ego.psnr() < e.static_world.psnr() - 10.0);     // moving objects: measurably wrong
    CHECK(e.moving_ego.mse() > 20.0 * e.static_world.mse());
    CHECK(e.moving_own.psnr() > 35.0);                             // own motion fixes it ...
    CHECK(e.moving_own.psnr() > e.static_world.psnr() - 3.0);      // ... to the static level
  }
  SECTION("generated scenes") {
    WarpErrors all;
    for (std::uint64_t seed : {1, 2, 3}) {
      SceneConfig c;
      c.width = 416;
      c.height = 128;
      c.num_frames = 2;
      c.num_objects = 8;
      c.seed = seed;
      WarpErrors e;
      accumulate_warp_errors(make_scene(c), 0, e);
      CHECK(e.static_world.psnr() > 35.0);
      all.static_world.add(e.static_world);
      all.parked.add(e.parked);
      all.moving_ego.add(e.moving_ego);
      all.moving_own.add(e.moving_own);
    }
    report("generated scenes (seeds 1-3)", all);
    REQUIRE(all.moving_own.n > 1000);
    CHECK(all.moving_ego.psnr() < all.static_world.psnr() - 10.0);
    CHECK(all.moving_own.psnr() > all.moving_ego.psnr() + 15.0);
  }
}

TEST_CASE("synthetic: supersampling changes only the RGB; depth is finite everywhere", "[synthetic]") {
  SceneConfig c;
  c.width = 104;
  c.height = 32;
  c.num_frames = 4;
  c.num_objects = 6;
  c.seed = 9;
  const Scene s = make_scene(c);
  RenderOptions aa;
  aa.supersampling = 3;
  const Frame f = render_frame(s, 3), g = render_frame(s, 3, aa);
  CHECK(f.depth.storage() == g.depth.storage());
  CHECK(f.instance_ids.storage() == g.instance_ids.storage());
  CHECK(f.image.storage() != g.image.storage());
  double diff = 0;
  for (Index i = 0; i < f.image.numel(); ++i) diff += std::abs(f.image.data()[i] - g.image.data()[i]);
  CHECK(diff / static_cast<double>(f.image.numel()) < 0.05);  // an average, not another picture
  for (Index i = 0; i < f.depth.numel(); ++i) {
    const float d = f.depth.data()[i];
    CHECK((std::isfinite(d) && d > 0.5f && d < 1.01f * static_cast<float>(s.sky_radius + (s.camera_to_world.back().t - s.sky_centre).norm())));
  }
  for (Index i = 0; i < f.image.numel(); ++i) CHECK((f.image.data()[i] >= 0.0f && f.image.data()[i] <= 1.0f));
  // The same frame rendered in double precision rounds to the float one.
  Tensor<double, 3> image_d({3, s.height, s.width});
  Tensor<double, 2> depth_d({s.height, s.width});
  render_frame<double>(s, 3, FrameOutputs<double>{image_d.view(), depth_d.view(), {}, {}});
  for (Index i = 0; i < f.depth.numel(); ++i) CHECK(static_cast<float>(depth_d.data()[i]) == f.depth.data()[i]);
  for (Index i = 0; i < f.image.numel(); ++i) CHECK(static_cast<float>(image_d.data()[i]) == f.image.data()[i]);
}

TEST_CASE("synthetic: generated scenes hold every kind of object and motion, without collisions", "[synthetic]") {
  Index parked = 0, moving = 0, with_camera = 0, pedestrians = 0, cars = 0, entering_or_leaving = 0;
  for (std::uint64_t seed = 0; seed < 8; ++seed) {
    SceneConfig c;
    c.width = 104;
    c.height = 32;
    c.num_frames = 12;
    c.num_objects = 8;
    c.seed = seed;
    const Scene s = make_scene(c);
    REQUIRE(s.num_objects() == 8);
    std::vector<std::vector<bool>> seen(8, std::vector<bool>(12, false));
    for (Index t = 0; t < 12; ++t) {
      const Frame f = render_frame(s, t, RenderOptions{});
      const std::vector<Index> n = instance_pixel_counts(f.instance_ids.cview(), 8);
      for (std::size_t k = 0; k < 8; ++k) seen[k][static_cast<std::size_t>(t)] = n[k + 1] > 0;
    }
    for (const SceneObject& o : s.objects) {
      parked += o.motion == MotionKind::parked;
      moving += o.motion == MotionKind::moving;
      with_camera += o.motion == MotionKind::with_camera;
      pedestrians += o.object_class == ObjectClass::pedestrian;
      cars += o.object_class == ObjectClass::car;
      const auto& v = seen[static_cast<std::size_t>(o.id - 1)];
      entering_or_leaving += std::count(v.begin(), v.end(), true) > 0 && std::count(v.begin(), v.end(), false) > 0;
      // Boxes stand on the ground, and no two objects overlap in any frame (footprint discs).
      for (Index t = 0; t < 12; ++t) {
        const RigidTransform& T = o.object_to_world[static_cast<std::size_t>(t)];
        CHECK(T.t.y() + 0.5 * o.size.y() == Approx(s.ground_y));
        for (const SceneObject& p : s.objects) {
          if (p.id <= o.id) continue;
          const Vec d = T.t - p.object_to_world[static_cast<std::size_t>(t)].t;
          CHECK(std::hypot(d.x(), d.z()) > 0.5 * (std::hypot(o.size.x(), o.size.z()) + std::hypot(p.size.x(), p.size.z())));
        }
      }
    }
  }
  CHECK(parked > 3);
  CHECK(moving > 10);
  CHECK(with_camera > 2);
  CHECK(pedestrians > 3);
  CHECK(cars > 20);
  CHECK(entering_or_leaving > 3);
}

#include <insta_dm/synthetic/random.hpp>
#include <insta_dm/synthetic/texture.hpp>

TEST_CASE("synthetic: the generator's random stream and textures are deterministic and bounded", "[synthetic]") {
  Rng a(42), b(42), c(43);
  for (int i = 0; i < 100; ++i) {
    const std::uint64_t va = a.next_u64();
    CHECK(va == b.next_u64());
    CHECK(va != c.next_u64());
  }
  Rng u(7);
  for (int i = 0; i < 1000; ++i) {
    const double v = u.uniform();
    CHECK(v >= 0.0);
    CHECK(v < 1.0);
  }
  // value noise: a function of the point (so textures move rigidly with their surface), in [0, 1]
  for (int i = 0; i < 200; ++i) {
    const Eigen::Vector3d p(0.37 * i, -1.3 + 0.11 * i, 2.0 - 0.05 * i);
    const double n = value_noise(p, 9);
    CHECK(n == value_noise(p, 9));
    CHECK(n >= 0.0);
    CHECK(n <= 1.0);
  }
}

TEST_CASE("synthetic::RigidTransform is the library's rigid motion (se3.hpp), kept as an alias", "[synthetic][se3]") {
  STATIC_REQUIRE(std::is_same<insta_dm::synthetic::RigidTransform, insta_dm::RigidMotion<double>>::value);
  // The operations the scenes and examples/train use, through the old name.
  RigidTransform T;
  T.R = insta_dm::rotation_y(0.3);
  T.t = Vec(1, -2, 3);
  const RigidTransform U = RigidTransform::from_matrix(T.matrix());
  CHECK(U.R == T.R);
  CHECK(U.t == T.t);
  const RigidTransform I = T.inverse() * T;
  CHECK((I.R - Eigen::Matrix3d::Identity()).norm() < 1e-15);
  CHECK(I.t.norm() < 1e-15);
  CHECK((RigidTransform::from_pose_vector(T.pose_vector()).matrix() - T.matrix()).norm() < 1e-12);
}
