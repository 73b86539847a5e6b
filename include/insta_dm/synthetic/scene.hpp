// insta_dm/synthetic/scene.hpp: procedural dynamic driving scenes with exact ground truth.
//
// A scene is plain data: a camera trajectory, a static world (ground plane, building boxes, a sky
// sphere) and dynamic objects (boxes) with one rigid pose per frame. `make_scene` draws one from a
// seed, deterministically: the random stream is splitmix64 (no <random> distributions, whose
// output differs between standard libraries), so every platform draws the same numbers; the
// trajectories then go through std::sin / std::cos / std::atan2, which different libms may round
// differently in the last bit. Tests and users may also edit or build a Scene by hand.
// render.hpp ray-casts it.
//
// The world ("road") frame follows the camera convention: x right, y down, z forward along the
// road. The camera starts at the origin, the ground is the plane y = camera_height, the road axis
// is x = 0. Road cross-section: three 3.5 m lanes centred at x = -3.5 (oncoming), 0 (ego), +3.5,
// parking strips up to |x| = 7 (the kerb), sidewalks up to |x| = 9.5, then building facades.
//
// Object frames: origin at the box centre, x across (width), y down (height), z along the heading
// (length); an object's pose object_to_world[t] is a rotation about y (yaw, heading) and a
// translation that keeps the box on the ground. Motion kinds:
//   parked       the same pose in every frame (parked cars, standing pedestrians);
//   moving       its own trajectory: same-direction or oncoming traffic, overtaking, lane changes,
//                pedestrians walking along the sidewalk or crossing;
//   with_camera  translates with the camera (same speed, constant offset), so that its points move
//                in the image only through the camera's rotation: the paper's "infinite depth"
//                ambiguity.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "../camera.hpp"
#include "../detail/check.hpp"
#include "../se3.hpp"
#include "../tensor.hpp"
#include "random.hpp"
#include "texture.hpp"

namespace insta_dm::synthetic {

/// A rigid transform X_dst = R X_src + t (R orthonormal), in double: the library's RigidMotion
/// (se3.hpp), under the name the scenes, their users and examples/train have always used.
using RigidTransform = RigidMotion<double>;

enum class ObjectClass : std::uint8_t { car = 1, pedestrian = 2 };
enum class MotionKind : std::uint8_t { parked = 0, moving = 1, with_camera = 2 };

inline const char* to_string(ObjectClass c) { return c == ObjectClass::car ? "car" : "pedestrian"; }
inline const char* to_string(MotionKind m) {
  return m == MotionKind::parked ? "parked" : (m == MotionKind::moving ? "moving" : "with_camera");
}

/// A static, world-axis-aligned box (a building).
struct StaticBox {
  Eigen::Vector3d min = Eigen::Vector3d::Zero();
  Eigen::Vector3d max = Eigen::Vector3d::Ones();
  Material material;
};

/// A dynamic object: a box of `size` = (width x, height y, length z) in its own frame, centred on
/// its origin, with a pose per frame.
struct SceneObject {
  int id = 1;  ///< 1..N, the instance id in every frame (0 is the background)
  ObjectClass object_class = ObjectClass::car;
  MotionKind motion = MotionKind::parked;
  Eigen::Vector3d size{1.6, 1.5, 4.2};
  Material material;
  std::vector<RigidTransform> object_to_world;  ///< one per frame
};

/// What make_scene draws. Sizes in pixels, lengths in metres, speeds in metres per frame.
struct SceneConfig {
  Index width = 416;
  Index height = 128;
  Index num_frames = 5;
  Index num_objects = 4;        ///< dynamic objects (ids 1..num_objects), at most 254
  std::uint64_t seed = 0;
  double camera_height = 1.65;  ///< above the ground (KITTI's camera)
  double min_speed = 0.6;       ///< ego speed range (KITTI: ~1 m per frame at 10 Hz)
  double max_speed = 1.2;
  double pedestrian_fraction = 0.25;
  double sky_radius = 1000;     ///< at least; grown for long sequences, see Scene::sky_radius
};

/// A complete scene description.
struct Scene {
  Index width = 0, height = 0;
  Eigen::Matrix3d K = Eigen::Matrix3d::Identity();  ///< intrinsics of the rendered images
  double ground_y = 1.65;                          ///< the ground plane y = ground_y
  Eigen::Vector3d sky_centre = Eigen::Vector3d::Zero();
  double sky_radius = 1000;                        ///< the sky: a sphere, every ray ends on it
  Material ground, sky;
  std::vector<RigidTransform> camera_to_world;     ///< one per frame
  std::vector<StaticBox> buildings;
  std::vector<SceneObject> objects;                ///< objects[k - 1].id == k

  Index num_frames() const { return static_cast<Index>(camera_to_world.size()); }
  Index num_objects() const { return static_cast<Index>(objects.size()); }

  /// Throws std::invalid_argument if sizes, K, ids or per-frame pose counts are inconsistent.
  void validate(const char* function = "Scene::validate") const {
    if (width < 1 || height < 1) {
      std::ostringstream os;
      os << "scene size must be >= 1 x 1, got width " << width << ", height " << height;
      insta_dm::detail::fail(function, os.str());
    }
    check_intrinsics(K, function, "scene.K");
    if (camera_to_world.empty()) insta_dm::detail::fail(function, "scene has no frames (camera_to_world is empty)");
    if (!(sky_radius > 0)) insta_dm::detail::fail(function, "scene.sky_radius must be > 0");
    for (std::size_t k = 0; k < objects.size(); ++k) {
      if (objects[k].id != static_cast<int>(k) + 1)
        insta_dm::detail::fail(function, "scene.objects[" + std::to_string(k) + "].id must be " + std::to_string(k + 1) +
                                             ", got " + std::to_string(objects[k].id));
      if (objects[k].object_to_world.size() != camera_to_world.size())
        insta_dm::detail::fail(function, "scene.objects[" + std::to_string(k) + "] has " +
                                             std::to_string(objects[k].object_to_world.size()) + " poses, expected " +
                                             std::to_string(camera_to_world.size()) + " (one per frame)");
      if (!(objects[k].size.minCoeff() > 0))
        insta_dm::detail::fail(function, "scene.objects[" + std::to_string(k) + "].size must be positive");
    }
  }
};

/// KITTI's rectified left colour camera (1242 x 375: fx = fy = 721.5377, cx = 609.5593,
/// cy = 172.854) resized to width x height with scale_intrinsics (centre-aligned pixels), the way
/// the training images (832 x 256, 416 x 128) are made from KITTI.
inline Eigen::Matrix3d kitti_intrinsics(Index width, Index height) {
  if (width < 1 || height < 1) {
    std::ostringstream os;
    os << "arguments 'width' and 'height' must be >= 1, got " << width << " x " << height;
    insta_dm::detail::fail("kitti_intrinsics", os.str());
  }
  const Eigen::Matrix3d K = intrinsics_matrix(721.5377, 721.5377, 609.5593, 172.854);
  return scale_intrinsics<double>(K, static_cast<double>(width) / 1242.0, static_cast<double>(height) / 375.0);
}

/// The seed of scene `index` of a dataset drawn with `dataset_seed` (independent of the number of
/// scenes, so scene i is the same in a dataset of 10 or of 1000 scenes).
inline std::uint64_t scene_seed(std::uint64_t dataset_seed, Index index) {
  return hash_combine(mix64(dataset_seed), static_cast<std::uint64_t>(index));
}

/// T_{to <- from} for points of object `id` (1-based): camera `from` -> world -> the object's
/// frame at `from` -> world at `to` -> camera `to`:
///     T = T_wc(to)^-1 * T_wo(to) * T_wo(from)^-1 * T_wc(from)
/// For the background (id 0) it is the ego-motion T_wc(to)^-1 T_wc(from).
inline RigidTransform motion_transform(const Scene& scene, int id, Index from, Index to) {
  const Index F = scene.num_frames();
  if (from < 0 || from >= F || to < 0 || to >= F) {
    std::ostringstream os;
    os << "arguments 'from' (" << from << ") and 'to' (" << to << ") must be frames in [0, " << F - 1 << "]";
    insta_dm::detail::fail("motion_transform", os.str());
  }
  if (id < 0 || id > scene.num_objects()) {
    std::ostringstream os;
    os << "argument 'id' must be in [0, " << scene.num_objects() << "], got " << id;
    insta_dm::detail::fail("motion_transform", os.str());
  }
  const RigidTransform& c0 = scene.camera_to_world[static_cast<std::size_t>(from)];
  const RigidTransform& c1 = scene.camera_to_world[static_cast<std::size_t>(to)];
  if (id == 0) return c1.inverse() * c0;
  const SceneObject& o = scene.objects[static_cast<std::size_t>(id - 1)];
  const RigidTransform& o0 = o.object_to_world[static_cast<std::size_t>(from)];
  const RigidTransform& o1 = o.object_to_world[static_cast<std::size_t>(to)];
  return c1.inverse() * (o1 * (o0.inverse() * c0));
}

/// The ego-motion P_{from->to} as the library's pose vector (what Ego-PoseNet regresses).
inline Vector6<double> camera_motion(const Scene& scene, Index from, Index to) {
  return motion_transform(scene, 0, from, to).pose_vector();
}

/// The motion P^{i=id}_{from->to} of points on object `id` from camera `from` to camera `to`
/// (object motion composed with the ego-motion), as a pose vector.
inline Vector6<double> object_motion(const Scene& scene, int id, Index from, Index to) {
  return motion_transform(scene, id, from, to).pose_vector();
}

/// The pose of a box of `size` standing on the ground plane y = ground_y at (x, z) with heading
/// `yaw` (a rotation about the y axis; yaw 0 faces +z, the road direction).
inline RigidTransform ground_pose(double ground_y, const Eigen::Vector3d& size, double x, double z, double yaw) {
  RigidTransform T;
  T.R = rotation_y<double>(yaw);
  T.t = Eigen::Vector3d(x, ground_y - 0.5 * size.y(), z);
  return T;
}

/// The car texture make_scene uses: body `colour`, dark windows and tyres (see texture.hpp).
inline Material car_material(std::uint64_t seed, const Eigen::Vector3d& colour, const Eigen::Vector3d& size) {
  Material m;
  m.kind = MaterialKind::car;
  m.seed = seed;
  m.base = colour;
  m.accent = Eigen::Vector3d(0.12, 0.14, 0.18);
  m.scale = Eigen::Vector3d(0.7, 0.5, 2.0);
  m.size = size;
  return m;
}

/// The pedestrian texture make_scene uses: `shirt` above, `trousers` below, a skin-coloured head.
inline Material pedestrian_material(std::uint64_t seed, const Eigen::Vector3d& shirt, const Eigen::Vector3d& trousers,
                                    const Eigen::Vector3d& size) {
  Material m;
  m.kind = MaterialKind::pedestrian;
  m.seed = seed;
  m.base = shirt;
  m.accent = trousers;
  m.scale = Eigen::Vector3d(0.3, 0.4, 0.3);
  m.size = size;
  return m;
}

namespace detail {

inline void check_config(const SceneConfig& c) {
  const char* fn = "make_scene";
  auto need = [&](bool ok, const char* name, const std::string& expected, double given) {
    if (!ok) {
      std::ostringstream os;
      os << "argument 'config." << name << "' must be " << expected << ", got " << given;
      insta_dm::detail::fail(fn, os.str());
    }
  };
  need(c.width >= 1, "width", ">= 1", static_cast<double>(c.width));
  need(c.height >= 1, "height", ">= 1", static_cast<double>(c.height));
  need(c.num_frames >= 1, "num_frames", ">= 1", static_cast<double>(c.num_frames));
  need(c.num_objects >= 0, "num_objects", ">= 0", static_cast<double>(c.num_objects));
  need(c.num_objects <= 254, "num_objects", "<= 254 (ids are stored as uint8)", static_cast<double>(c.num_objects));
  need(std::isfinite(c.camera_height) && c.camera_height > 0.1, "camera_height", "finite and > 0.1", c.camera_height);
  need(std::isfinite(c.min_speed) && c.min_speed > 0, "min_speed", "finite and > 0", c.min_speed);
  need(std::isfinite(c.max_speed) && c.max_speed >= c.min_speed, "max_speed", ">= min_speed", c.max_speed);
  need(c.max_speed <= 5, "max_speed", "<= 5 m per frame", c.max_speed);
  need(c.pedestrian_fraction >= 0 && c.pedestrian_fraction <= 1, "pedestrian_fraction", "in [0, 1]", c.pedestrian_fraction);
  need(std::isfinite(c.sky_radius) && c.sky_radius >= 300, "sky_radius", "finite and >= 300 (beyond the closing building)",
       c.sky_radius);
}

inline Vec3 jitter_colour(Rng& rng, const Vec3& c, double amount) {
  return Vec3(c.x() + rng.uniform(-amount, amount), c.y() + rng.uniform(-amount, amount), c.z() + rng.uniform(-amount, amount))
      .cwiseMax(0.05)
      .cwiseMin(0.9);
}

/// A planned object: per-frame ground position (x, z) and heading.
struct Track {
  std::vector<double> x, z, yaw;
};

constexpr double kPi = 3.14159265358979323846;

}  // namespace detail

/// Draws a scene from config.seed. See the file comment for what it contains.
inline Scene make_scene(const SceneConfig& config) {
  detail::check_config(config);
  Scene s;
  s.width = config.width;
  s.height = config.height;
  s.K = kitti_intrinsics(config.width, config.height);
  s.ground_y = config.camera_height;
  const Index F = config.num_frames;
  const double road = 7.0, sidewalk = 2.5, lane = 3.5;

  Rng rng(hash_combine(config.seed, 0x5eedULL));
  Rng cam_rng = rng.fork(1), world_rng = rng.fork(2), obj_rng = rng.fork(3);

  // Camera: forward along z at a constant speed, heading oscillating slowly (small yaw), with a
  // little pitch and roll; the position integrates the heading.
  const double speed = cam_rng.uniform(config.min_speed, config.max_speed);
  const double a_yaw = cam_rng.uniform(0.0, 0.03), p_yaw = cam_rng.uniform(30, 80), f_yaw = cam_rng.uniform(0, 2 * detail::kPi);
  const double a_pitch = cam_rng.uniform(0.0, 0.01), p_pitch = cam_rng.uniform(8, 25), f_pitch = cam_rng.uniform(0, 2 * detail::kPi);
  const double a_roll = cam_rng.uniform(0.0, 0.005), p_roll = cam_rng.uniform(10, 30), f_roll = cam_rng.uniform(0, 2 * detail::kPi);
  const double a_bob = cam_rng.uniform(0.0, 0.02), p_bob = cam_rng.uniform(5, 12), f_bob = cam_rng.uniform(0, 2 * detail::kPi);
  std::vector<Vec3> cam_pos(static_cast<std::size_t>(F));
  std::vector<double> cam_yaw(static_cast<std::size_t>(F));
  const double yaw0 = a_yaw * std::sin(f_yaw);
  double cx = 0, cz = 0;
  for (Index t = 0; t < F; ++t) {
    const double td = static_cast<double>(t);
    const double yaw = a_yaw * std::sin(2 * detail::kPi * td / p_yaw + f_yaw) - yaw0;
    if (t > 0) {
      const double mid = 0.5 * (yaw + cam_yaw[static_cast<std::size_t>(t - 1)]);
      cx += speed * std::sin(mid);
      cz += speed * std::cos(mid);
    }
    cam_yaw[static_cast<std::size_t>(t)] = yaw;
    const double pitch = a_pitch * (std::sin(2 * detail::kPi * td / p_pitch + f_pitch) - std::sin(f_pitch));
    const double roll = a_roll * (std::sin(2 * detail::kPi * td / p_roll + f_roll) - std::sin(f_roll));
    const double bob = a_bob * (std::sin(2 * detail::kPi * td / p_bob + f_bob) - std::sin(f_bob));
    cam_pos[static_cast<std::size_t>(t)] = Vec3(cx, bob, cz);
    RigidTransform T;
    T.R = euler2mat<double>(Vector3<double>(pitch, yaw, roll));
    T.t = Vec3(cx, bob, cz);
    s.camera_to_world.push_back(T);
  }
  const double z_first = 0.0, z_last = cz;

  // Sky: a sphere around the middle of the drive, at least sky_radius from every camera position.
  const double half_path = 0.5 * (z_last - z_first);
  s.sky_centre = Vec3(0.0, 0.0, 0.5 * (z_first + z_last));
  s.sky_radius = config.sky_radius + half_path;
  s.sky.kind = MaterialKind::sky;
  s.sky.seed = world_rng.next_u64();

  // Ground.
  s.ground.kind = MaterialKind::ground;
  s.ground.seed = world_rng.next_u64();
  s.ground.base = detail::jitter_colour(world_rng, Vec3(0.34, 0.34, 0.36), 0.04);
  s.ground.accent = Vec3(0.86, 0.86, 0.8);
  s.ground.scale = Vec3(1.5, 1.0, 2.0);  // see shade_ground
  s.ground.road_half_width = road;
  s.ground.lane_width = lane;

  // Buildings on both sides, from behind the start to a closing building across the street.
  static const Vec3 palette[] = {{0.72, 0.62, 0.5}, {0.6, 0.35, 0.28}, {0.75, 0.74, 0.7}, {0.55, 0.58, 0.62},
                                 {0.8, 0.7, 0.55},  {0.45, 0.4, 0.36}, {0.68, 0.55, 0.42}, {0.5, 0.55, 0.5}};
  auto facade = [&](Rng& r) {
    Material m;
    m.kind = MaterialKind::facade;
    m.seed = r.next_u64();
    m.base = detail::jitter_colour(r, palette[r.integer(0, 7)], 0.06);
    m.accent = detail::jitter_colour(r, Vec3(0.22, 0.27, 0.35), 0.05);
    m.scale = Vec3(3.0, 0.8, 6.0);
    m.period_h = r.uniform(3.0, 4.5);
    m.period_v = r.uniform(3.0, 3.6);
    return m;
  };
  const double z_close = z_last + world_rng.uniform(120, 180);
  for (int side = -1; side <= 1; side += 2) {
    double z = z_first - 40.0;
    while (z < z_close) {
      const double length = world_rng.uniform(8, 24);
      const double setback = world_rng.uniform(0.0, 2.5);
      const double depth = world_rng.uniform(8, 15);
      const double height = world_rng.uniform(6, 22);
      const double x_in = road + sidewalk + setback;
      StaticBox b;
      b.min = Vec3(side > 0 ? x_in : -x_in - depth, s.ground_y - height, z);
      b.max = Vec3(side > 0 ? x_in + depth : -x_in, s.ground_y, std::min(z + length, z_close));
      b.material = facade(world_rng);
      s.buildings.push_back(b);
      z += length + (world_rng.bernoulli(0.3) ? world_rng.uniform(2.0, 6.0) : 0.0);
    }
  }
  {
    StaticBox b;
    b.min = Vec3(-80.0, s.ground_y - world_rng.uniform(20, 35), z_close);
    b.max = Vec3(80.0, s.ground_y, z_close + 12.0);
    b.material = facade(world_rng);
    s.buildings.push_back(b);
  }

  // Dynamic objects, placed by rejection sampling so that they never intersect each other, the
  // ego vehicle (a disc around the camera and 2.5 m behind it) or the buildings.
  auto radius = [](const Vec3& size) { return 0.5 * std::hypot(size.x(), size.z()); };
  std::vector<detail::Track> tracks;
  auto clashes = [&](const detail::Track& tr, const Vec3& size) {
    const double r = radius(size);
    for (Index t = 0; t < F; ++t) {
      const std::size_t i = static_cast<std::size_t>(t);
      const Vec3& c = cam_pos[i];
      for (double back : {0.0, 1.25, 2.5}) {
        const double ex = c.x() - back * std::sin(cam_yaw[i]), ez = c.z() - back * std::cos(cam_yaw[i]);
        if (std::hypot(tr.x[i] - ex, tr.z[i] - ez) < r + 1.3) return true;
      }
      if (std::abs(tr.x[i]) + r > road + sidewalk) return true;
      for (std::size_t k = 0; k < tracks.size(); ++k) {
        const double rk = radius(s.objects[k].size);
        if (std::hypot(tr.x[i] - tracks[k].x[i], tr.z[i] - tracks[k].z[i]) < r + rk + 0.3) return true;
      }
    }
    return false;
  };
  static const Vec3 car_colours[] = {{0.85, 0.85, 0.85}, {0.6, 0.62, 0.65}, {0.15, 0.15, 0.17}, {0.7, 0.12, 0.1},
                                     {0.15, 0.25, 0.6},   {0.15, 0.4, 0.2},  {0.85, 0.7, 0.15}, {0.45, 0.3, 0.2}};
  for (Index k = 1; k <= config.num_objects; ++k) {
    Rng r = obj_rng.fork(static_cast<std::uint64_t>(k));
    SceneObject o;
    o.id = static_cast<int>(k);
    const bool pedestrian = r.bernoulli(config.pedestrian_fraction);
    o.object_class = pedestrian ? ObjectClass::pedestrian : ObjectClass::car;
    const std::uint64_t material_seed = r.next_u64();
    if (pedestrian) {
      const double w = r.uniform(0.5, 0.7);
      o.size = Vec3(w, r.uniform(1.55, 1.85), r.uniform(0.45, 0.65));
      const Vec3 shirt = detail::jitter_colour(r, car_colours[r.integer(0, 7)], 0.1);
      o.material = pedestrian_material(material_seed, shirt, detail::jitter_colour(r, Vec3(0.2, 0.22, 0.35), 0.1), o.size);
    } else {
      o.size = Vec3(r.uniform(1.55, 1.85), r.uniform(1.4, 1.6), r.uniform(3.9, 4.6));
      o.material = car_material(material_seed, detail::jitter_colour(r, car_colours[r.integer(0, 7)], 0.05), o.size);
      o.material.accent = detail::jitter_colour(r, o.material.accent, 0.03);
    }

    detail::Track tr;
    bool placed = false;
    for (int attempt = 0; attempt < 200 && !placed; ++attempt) {
      tr.x.assign(static_cast<std::size_t>(F), 0.0);
      tr.z.assign(static_cast<std::size_t>(F), 0.0);
      tr.yaw.assign(static_cast<std::size_t>(F), 0.0);
      const double z_lo = z_first - 10.0, z_hi = z_last + 60.0;
      const double side = r.bernoulli(0.5) ? 1.0 : -1.0;
      double x0 = 0, z0 = 0, vx = 0, vz = 0, yaw = 0;
      double lc_from = 0, lc_to = 0, lc_t0 = 0, lc_dur = 1;
      bool lane_change = false, follow = false;
      MotionKind kind = MotionKind::moving;
      if (pedestrian) {
        const std::size_t choice = r.choose(std::array<double, 3>{0.3, 0.4, 0.3});
        if (choice == 0) {  // standing on the sidewalk
          kind = MotionKind::parked;
          x0 = side * r.uniform(7.6, 9.0);
          z0 = r.uniform(z_lo + 15.0, z_hi);
          yaw = r.uniform(-detail::kPi, detail::kPi);
        } else if (choice == 1) {  // walking along the sidewalk
          x0 = side * r.uniform(7.8, 8.8);
          z0 = r.uniform(z_lo + 15.0, z_hi);
          vz = (r.bernoulli(0.5) ? 1.0 : -1.0) * r.uniform(0.08, 0.18);
          yaw = vz > 0 ? 0.0 : detail::kPi;
        } else {  // crossing the street, possibly a little diagonally
          x0 = side * r.uniform(7.5, 9.0);
          z0 = r.uniform(z_first + 12.0, z_hi);
          const double heading = -side * detail::kPi / 2 + r.uniform(-0.25, 0.25);
          const double v = r.uniform(0.1, 0.18);
          vx = v * std::sin(heading);
          vz = v * std::cos(heading);
          yaw = heading;
          x0 -= vx * r.uniform(0.0, static_cast<double>(F));  // start anywhere along the way
        }
      } else {
        const std::size_t choice = r.choose(std::array<double, 6>{0.25, 0.2, 0.2, 0.1, 0.15, 0.1});
        if (choice == 0) {  // parked at the kerb
          kind = MotionKind::parked;
          x0 = side * r.uniform(5.5, 5.8);
          z0 = r.uniform(z_lo + 12.0, z_hi);
          yaw = (r.bernoulli(0.7) ? 0.0 : detail::kPi) + r.uniform(-0.06, 0.06);
        } else if (choice == 1) {  // ahead, same direction
          x0 = r.bernoulli(0.5) ? 0.0 : lane;
          z0 = r.uniform(10.0, 50.0);
          vz = r.uniform(0.3, 1.6);
        } else if (choice == 2) {  // oncoming
          x0 = -lane + r.uniform(-0.3, 0.3);
          vz = -r.uniform(0.5, 1.5);
          z0 = r.uniform(20.0, 40.0 + (speed - vz) * static_cast<double>(F));
          yaw = detail::kPi;
        } else if (choice == 3) {  // overtaking from behind
          x0 = lane + r.uniform(-0.3, 0.3);
          z0 = -r.uniform(4.0, 12.0);
          vz = speed + r.uniform(0.2, 0.6);
        } else if (choice == 4) {  // with the camera: same speed, constant offset
          kind = MotionKind::with_camera;
          follow = true;
          x0 = r.uniform(-0.3, 0.3) + (r.bernoulli(0.3) ? lane : 0.0);
          z0 = r.uniform(8.0, 25.0);
        } else {  // lane change
          lane_change = true;
          lc_from = r.bernoulli(0.5) ? 0.0 : lane;
          lc_to = lc_from == 0.0 ? lane : 0.0;
          z0 = r.uniform(10.0, 45.0);
          vz = r.uniform(0.5, 1.3);
          lc_dur = r.uniform(10.0, 30.0);
          lc_t0 = r.uniform(-0.5 * lc_dur, static_cast<double>(F) - 0.5 * lc_dur);
          x0 = lc_from;
        }
      }
      for (Index t = 0; t < F; ++t) {
        const std::size_t i = static_cast<std::size_t>(t);
        const double td = static_cast<double>(t);
        if (follow) {
          tr.x[i] = cam_pos[i].x() + x0;
          tr.z[i] = cam_pos[i].z() + z0;
          tr.yaw[i] = 0.0;
        } else if (lane_change) {
          // x(t) = from + (to - from) smoothstep((t - t0) / T); heading along the velocity.
          const double a = (td - lc_t0) / lc_dur;
          const double sm = smoothstep(0.0, 1.0, a);
          const double dsm = (a > 0 && a < 1) ? 6.0 * a * (1.0 - a) / lc_dur : 0.0;
          tr.x[i] = lc_from + (lc_to - lc_from) * sm;
          tr.z[i] = z0 + vz * td;
          tr.yaw[i] = std::atan2((lc_to - lc_from) * dsm, vz);
        } else {
          tr.x[i] = x0 + vx * td;
          tr.z[i] = z0 + vz * td;
          tr.yaw[i] = yaw;
        }
      }
      o.motion = kind;
      placed = !clashes(tr, o.size);
    }
    if (!placed) {  // fall back to a parked object far down the street, alternating sides
      o.motion = MotionKind::parked;
      const double side = (k % 2 == 0) ? 1.0 : -1.0;
      const double x = pedestrian ? side * 8.5 : side * 5.65;
      const double z = z_last + 70.0 + 6.0 * static_cast<double>(k);
      tr.x.assign(static_cast<std::size_t>(F), x);
      tr.z.assign(static_cast<std::size_t>(F), z);
      tr.yaw.assign(static_cast<std::size_t>(F), 0.0);
    }
    for (Index t = 0; t < F; ++t) {
      const std::size_t i = static_cast<std::size_t>(t);
      o.object_to_world.push_back(ground_pose(s.ground_y, o.size, tr.x[i], tr.z[i], tr.yaw[i]));
    }
    tracks.push_back(tr);
    s.objects.push_back(o);
  }
  return s;
}

}  // namespace insta_dm::synthetic
