// insta_dm/synthetic/render.hpp: exact ray casting of a Scene, and its ground truth.
//
// For pixel (u, v) of frame t the primary ray is X(s) = c + s R K^-1 [u, v, 1]^T (c, R the camera
// centre and camera-to-world rotation), so its parameter s is the depth Z of the point it hits.
// Intersections are analytic: the ground plane, slab tests against the boxes (in each box's own
// frame) and the sky sphere, which every ray reaches, so depth is finite everywhere. Colours come
// from texture.hpp evaluated at the hit point in the surface's own frame.
//
// Ground truth per frame: RGB (3, H, W) in [0, 1]; depth Z (H, W) in metres; instance ids (H, W)
// (0 background, k = object k, the same k in every frame); surface ids (H, W), one per planar face
// (kSkySurface, kGroundSurface, then 6 per building and 6 per object, see surface_id_*), which tell
// where bilinear sampling would mix two faces.
//
// Flow from frame a to frame b (any two frames): the point X hit at pixel p of frame a is moved
// with its surface (static, or by T_wo_k(b) T_wo_k(a)^-1 for object k), projected into camera b
// at p'; flow(p) = p' - p. visibility(p) is Visibility::visible when p' lies in [0, W-1] x [0, H-1]
// (up to 1e-6 px) and the segment from camera b to the moved point crosses no surface (an exact
// shadow ray, not a depth-map comparison), occluded when something is in front of it, out_of_view
// when p' is outside the image or the point is behind camera b (its flow is then computed with Z
// clamped to min_depth, as `project` does, so that it stays finite).
//
// Speed: boxes are culled to each frame's view frustum and listed per 16 x 16 pixel tile, nearest
// first, so a pixel ray tests a handful of boxes and stops at the first that cannot be nearer than
// its hit.
//
// All loops over rows run under OpenMP (INSTA_DM_OMP) and give identical results for any number
// of threads.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <sstream>
#include <vector>

#include <Eigen/Core>

#include "../detail/check.hpp"
#include "../parallel.hpp"
#include "../tensor.hpp"
#include "scene.hpp"
#include "texture.hpp"

namespace insta_dm::synthetic {

constexpr std::int32_t kSkySurface = 0;
constexpr std::int32_t kGroundSurface = 1;

/// Face f (0..5 = -x, +x, -y, +y, -z, +z of its frame) of building b.
inline std::int32_t surface_id_building(Index b, int face) { return static_cast<std::int32_t>(2 + 6 * b + face); }
/// Face f of object `id` (1-based) in `scene`.
inline std::int32_t surface_id_object(const Scene& scene, int id, int face) {
  return static_cast<std::int32_t>(2 + 6 * static_cast<Index>(scene.buildings.size()) + 6 * (id - 1) + face);
}

/// Where the moved point of a flow ends up.
enum class Visibility : std::uint8_t { visible = 0, occluded = 1, out_of_view = 2 };

struct RenderOptions {
  int supersampling = 1;     ///< s x s rays per pixel for the RGB only (1: none); depth and ids
                             ///< always come from the pixel-centre ray
  double min_depth = 1e-3;   ///< flow: Z clamp when projecting a point behind the next camera
};

/// The first surface along a ray.
struct RayHit {
  double s = std::numeric_limits<double>::infinity();  ///< ray parameter (= Z for primary rays)
  std::int32_t instance = 0;                           ///< object id, 0 for the static world
  std::int32_t surface = kSkySurface;
  int box = -1;   ///< index into FrameGeometry's boxes, -1 for the ground and the sky
  int axis = 1;   ///< the normal axis of the face hit, in the surface's frame
};

/// The geometry of one frame (static boxes and the objects at their pose of that frame), culled
/// to the view frustum of that frame's camera (with one pixel of margin), and per 16 x 16 pixel
/// tile to the boxes that tile can see, so that a pixel ray tests only a few boxes.
class FrameGeometry {
 public:
  static constexpr Index kTile = 16;

  FrameGeometry(const Scene& scene, Index frame) : scene_(&scene), frame_(frame) {
    scene.validate("FrameGeometry");
    if (frame < 0 || frame >= scene.num_frames()) {
      std::ostringstream os;
      os << "argument 'frame' must be in [0, " << scene.num_frames() - 1 << "], got " << frame;
      insta_dm::detail::fail("FrameGeometry", os.str());
    }
    const RigidTransform& cam = camera_to_world();
    const RigidTransform world_to_cam = cam.inverse();
    const double W = static_cast<double>(scene.width), H = static_cast<double>(scene.height);
    std::vector<std::array<Eigen::Vector3d, 8>> corners;  // camera-frame corners of kept boxes
    auto add = [&](const RigidTransform& local_to_world, const Eigen::Vector3d& half, std::int32_t instance,
                   std::int32_t surface_base, const Material* material, bool aligned) {
      std::array<Eigen::Vector3d, 8> cc;
      for (int c = 0; c < 8; ++c) {
        const Eigen::Vector3d corner((c & 1) ? half.x() : -half.x(), (c & 2) ? half.y() : -half.y(),
                                     (c & 4) ? half.z() : -half.z());
        cc[static_cast<std::size_t>(c)] = world_to_cam * (local_to_world * corner);
      }
      if (!sees(cc, -1.0, W, -1.0, H)) return;
      Box b;
      b.centre = local_to_world.t;
      b.world_to_local = local_to_world.R.transpose();
      b.lo = aligned ? Eigen::Vector3d(b.centre - half) : Eigen::Vector3d(-half);
      b.hi = aligned ? Eigen::Vector3d(b.centre + half) : Eigen::Vector3d(half);
      b.aligned = aligned;
      b.instance = instance;
      b.surface_base = surface_base;
      b.material = material;
      b.near = (b.centre - cam.t).norm() - half.norm();
      boxes_.push_back(b);
      corners.push_back(cc);
    };
    for (std::size_t i = 0; i < scene.buildings.size(); ++i) {
      const StaticBox& sb = scene.buildings[i];
      RigidTransform T;
      T.t = 0.5 * (sb.min + sb.max);
      add(T, 0.5 * (sb.max - sb.min), 0, surface_id_building(static_cast<Index>(i), 0), &sb.material, true);
    }
    for (const SceneObject& o : scene.objects)
      add(o.object_to_world[static_cast<std::size_t>(frame)], 0.5 * o.size, o.id, surface_id_object(scene, o.id, 0),
          &o.material, false);
    // Nearest first, so that a ray can stop at the first box that cannot be closer than its hit.
    // Stable, so ties keep the scene order whatever the sort implementation.
    std::vector<std::size_t> order(boxes_.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return boxes_[a].near < boxes_[b].near; });
    std::vector<Box> sorted;
    std::vector<std::array<Eigen::Vector3d, 8>> sorted_corners;
    for (std::size_t i : order) {
      sorted.push_back(boxes_[i]);
      sorted_corners.push_back(corners[i]);
    }
    boxes_.swap(sorted);
    // Tiles: pixel range [u0 - 1, u0 + kTile] x [v0 - 1, v0 + kTile] (one pixel of margin, for
    // supersampling offsets and shadow rays through non-integer pixels).
    tiles_x_ = (scene.width + kTile - 1) / kTile;
    tiles_y_ = (scene.height + kTile - 1) / kTile;
    tile_begin_.assign(static_cast<std::size_t>(tiles_x_ * tiles_y_) + 1, 0);
    for (Index ty = 0; ty < tiles_y_; ++ty)
      for (Index tx = 0; tx < tiles_x_; ++tx) {
        const double u0 = static_cast<double>(tx * kTile) - 1.0, v0 = static_cast<double>(ty * kTile) - 1.0;
        for (std::size_t i = 0; i < boxes_.size(); ++i)
          if (sees(sorted_corners[i], u0, u0 + kTile + 1.0, v0, v0 + kTile + 1.0))
            tile_boxes_.push_back(static_cast<std::uint32_t>(i));
        tile_begin_[static_cast<std::size_t>(ty * tiles_x_ + tx) + 1] = tile_boxes_.size();
      }
  }

  const Scene& scene() const { return *scene_; }
  Index frame() const { return frame_; }
  const RigidTransform& camera_to_world() const { return scene_->camera_to_world[static_cast<std::size_t>(frame_)]; }
  /// Boxes left after frustum culling (for tests and statistics).
  std::size_t num_boxes() const { return boxes_.size(); }

  /// The first surface hit by o + s d, s > 0 (the sky if nothing else). Any ray.
  RayHit cast(const Eigen::Vector3d& o, const Eigen::Vector3d& d) const {
    return cast_list(o, d, nullptr, boxes_.size());
  }

  /// As cast(), for a ray from this frame's camera centre through pixel coordinates (x, y) (within
  /// half a pixel of [0, W-1] x [0, H-1]); tests only the boxes of that pixel's tile.
  RayHit cast_pixel(const Eigen::Vector3d& d, double x, double y) const {
    const std::size_t t = tile_of(x, y);
    return cast_list(camera_to_world().t, d, tile_boxes_.data() + tile_begin_[t], tile_begin_[t + 1] - tile_begin_[t]);
  }

  /// True if the ground or a box crosses o + s d for some s in (0, s_max). Any ray.
  bool blocked(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double s_max) const {
    return blocked_list(o, d, s_max, nullptr, boxes_.size());
  }

  /// As blocked(), for a ray from this frame's camera centre through pixel coordinates (x, y).
  bool blocked_pixel(const Eigen::Vector3d& d, double x, double y, double s_max) const {
    const std::size_t t = tile_of(x, y);
    return blocked_list(camera_to_world().t, d, s_max, tile_boxes_.data() + tile_begin_[t], tile_begin_[t + 1] - tile_begin_[t]);
  }

  /// The colour of the surface at hit h of ray o + s d.
  Eigen::Vector3d colour(const RayHit& h, const Eigen::Vector3d& o, const Eigen::Vector3d& d) const {
    const Eigen::Vector3d X = o + h.s * d;
    if (h.box >= 0) {
      const Box& b = boxes_[static_cast<std::size_t>(h.box)];
      if (b.aligned) return shade(*b.material, X, h.axis);  // buildings: world coordinates
      return shade(*b.material, b.world_to_local * (X - b.centre), h.axis);
    }
    if (h.surface == kGroundSurface) return shade(scene_->ground, X, 1);
    return shade(scene_->sky, (X - scene_->sky_centre) / scene_->sky_radius, 1);
  }

 private:
  struct Box {
    Eigen::Vector3d centre;          // origin of the box frame in the world
    Eigen::Matrix3d world_to_local;  // rotation (identity for aligned boxes)
    Eigen::Vector3d lo, hi;          // bounds: world (aligned) or box frame (objects)
    bool aligned;
    std::int32_t instance;
    std::int32_t surface_base;
    const Material* material;
    double near;  // lower bound of the distance from the frame's camera centre to the box
  };

  // A ray with what every slab test needs: 1/d, and for the early exit |d| and a bound on how much
  // nearer than the camera centre its origin can be to a box.
  struct Ray {
    Ray(const Eigen::Vector3d& o_, const Eigen::Vector3d& d_, const Eigen::Vector3d& cam)
        : o(o_), d(d_), inv(1.0 / d_.x(), 1.0 / d_.y(), 1.0 / d_.z()), length(d_.norm()), offset((o_ - cam).norm()) {}
    Eigen::Vector3d o, d, inv;
    double length, offset;
  };

  /// Could a box with these camera-frame corners be seen through pixels [u0, u1] x [v0, v1]? False
  /// only if all corners lie outside one of the half-spaces (through the camera centre) bounding
  /// that frustum: Z >= 0, u >= u0, u <= u1, v >= v0, v <= v1.
  bool sees(const std::array<Eigen::Vector3d, 8>& cc, double u0, double u1, double v0, double v1) const {
    const Eigen::Matrix3d& K = scene_->K;
    const double fx = K(0, 0), sk = K(0, 1), cx = K(0, 2), fy = K(1, 1), cy = K(1, 2);
    const std::array<Eigen::Vector3d, 5> planes = {
        Eigen::Vector3d(0, 0, 1), Eigen::Vector3d(fx, sk, cx - u0), Eigen::Vector3d(-fx, -sk, u1 - cx),
        Eigen::Vector3d(0, fy, cy - v0), Eigen::Vector3d(0, -fy, v1 - cy)};
    for (const auto& n : planes) {
      bool all_out = true;
      for (const auto& X : cc)
        if (n.dot(X) >= -1e-9 * (1.0 + X.norm())) {
          all_out = false;
          break;
        }
      if (all_out) return false;
    }
    return true;
  }

  std::size_t tile_of(double x, double y) const {
    const Index tx = std::clamp<Index>(static_cast<Index>(std::floor(x + 0.5)) / kTile, 0, tiles_x_ - 1);
    const Index ty = std::clamp<Index>(static_cast<Index>(std::floor(y + 0.5)) / kTile, 0, tiles_y_ - 1);
    return static_cast<std::size_t>(ty * tiles_x_ + tx);
  }

  // Boxes `list[0..n)` (indices into boxes_), or boxes_[0..n) when list is null.
  RayHit cast_list(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const std::uint32_t* list, std::size_t n) const {
    RayHit h;
    h.s = sky_parameter(o, d);
    h.surface = kSkySurface;
    h.axis = 1;
    if (d.y() > 0 && o.y() < scene_->ground_y) {
      const double s = (scene_->ground_y - o.y()) / d.y();
      if (s < h.s) {
        h.s = s;
        h.surface = kGroundSurface;
        h.axis = 1;
      }
    }
    const Ray r(o, d, camera_to_world().t);
    for (std::size_t j = 0; j < n; ++j) {
      const std::size_t i = list ? list[j] : j;
      const Box& b = boxes_[i];
      if (b.near - r.offset > h.s * r.length) break;  // this box and all later ones are farther
      double s;
      int face;
      if (intersect(b, r, h.s, s, face)) {
        h.s = s;
        h.instance = b.instance;
        h.surface = b.surface_base + face;
        h.box = static_cast<int>(i);
        h.axis = face / 2;
      }
    }
    return h;
  }

  bool blocked_list(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double s_max, const std::uint32_t* list,
                    std::size_t n) const {
    if (d.y() > 0 && o.y() < scene_->ground_y) {
      const double s = (scene_->ground_y - o.y()) / d.y();
      if (s < s_max) return true;
    }
    const Ray r(o, d, camera_to_world().t);
    for (std::size_t j = 0; j < n; ++j) {
      const Box& b = boxes_[list ? list[j] : j];
      if (b.near - r.offset > s_max * r.length) break;
      double s;
      int face;
      if (intersect(b, r, s_max, s, face)) return true;
    }
    return false;
  }

  double sky_parameter(const Eigen::Vector3d& o, const Eigen::Vector3d& d) const {
    const Eigen::Vector3d oc = o - scene_->sky_centre;
    const double a = d.squaredNorm(), b = d.dot(oc), c = oc.squaredNorm() - scene_->sky_radius * scene_->sky_radius;
    const double disc = std::max(b * b - a * c, 0.0);  // c < 0 inside the sphere
    // The positive root (-b + sqrt(disc)) / a, in the form without cancellation.
    return b > 0 ? (-c) / (b + std::sqrt(disc)) : (-b + std::sqrt(disc)) / a;
  }

  /// Slab test: entry parameter s in (0, s_max) and the entry face (2 axis + (entered from +side)).
  static bool intersect(const Box& b, const Ray& r, double s_max, double& s, int& face) {
    Eigen::Vector3d ol, dl, inv;
    if (b.aligned) {
      ol = r.o;
      dl = r.d;
      inv = r.inv;
    } else {
      ol = b.world_to_local * (r.o - b.centre);
      dl = b.world_to_local * r.d;
      inv = Eigen::Vector3d(1.0 / dl.x(), 1.0 / dl.y(), 1.0 / dl.z());
    }
    double t_in = -std::numeric_limits<double>::infinity(), t_out = std::numeric_limits<double>::infinity();
    int f_in = 0;
    for (int a = 0; a < 3; ++a) {
      if (dl(a) == 0.0) {  // parallel to this slab
        if (ol(a) < b.lo(a) || ol(a) > b.hi(a)) return false;
        continue;
      }
      double t0 = (b.lo(a) - ol(a)) * inv(a), t1 = (b.hi(a) - ol(a)) * inv(a);
      int f0 = 2 * a;  // entering through the lower face when moving towards +
      if (t0 > t1) {
        std::swap(t0, t1);
        f0 = 2 * a + 1;
      }
      if (t0 > t_in) {
        t_in = t0;
        f_in = f0;
      }
      t_out = std::min(t_out, t1);
      if (t_in > t_out || t_out <= 0.0) return false;
    }
    if (!(t_in > 0.0) || !(t_in < s_max)) return false;  // origin inside a box: not a hit
    s = t_in;
    face = f_in;
    return true;
  }

  const Scene* scene_;
  Index frame_;
  std::vector<Box> boxes_;
  Index tiles_x_ = 0, tiles_y_ = 0;
  std::vector<std::size_t> tile_begin_;     // tile t: tile_boxes_[tile_begin_[t] .. tile_begin_[t + 1])
  std::vector<std::uint32_t> tile_boxes_;  // indices into boxes_, nearest first
};

/// Views to fill with one frame's ground truth; undefined views are skipped.
template <class T>
struct FrameOutputs {
  TensorView<T, 3> image;                  ///< (3, H, W) RGB in [0, 1]
  TensorView<T, 2> depth;                  ///< (H, W) Z in metres
  TensorView<std::int32_t, 2> instance_ids;  ///< (H, W) 0 background, k = object k
  TensorView<std::int32_t, 2> surface_ids;   ///< (H, W) one id per face
};

/// Views to fill with the flow from one frame to another; flow is required.
template <class T>
struct FlowOutputs {
  TensorView<T, 3> flow;                      ///< (2, H, W): (u' - u, v' - v)
  TensorView<std::uint8_t, 2> visibility;     ///< (H, W) Visibility codes
};

namespace detail {

inline void check_render_options(const char* fn, const RenderOptions& opt) {
  if (opt.supersampling < 1 || opt.supersampling > 16) {
    std::ostringstream os;
    os << "argument 'options.supersampling' must be in [1, 16], got " << opt.supersampling;
    insta_dm::detail::fail(fn, os.str());
  }
  insta_dm::detail::check_positive_finite(fn, "options.min_depth", opt.min_depth);
}

inline void check_frame_index(const char* fn, const char* name, const Scene& scene, Index t) {
  if (t < 0 || t >= scene.num_frames()) {
    std::ostringstream os;
    os << "argument '" << name << "' must be a frame in [0, " << scene.num_frames() - 1 << "], got " << t;
    insta_dm::detail::fail(fn, os.str());
  }
}

}  // namespace detail

/// Renders frame t of `scene` into the given views (each (.., H, W) of the scene's size).
template <class T>
void render_frame(const Scene& scene, Index t, const FrameOutputs<T>& out, const RenderOptions& options = {}) {
  const char* fn = "render_frame";
  scene.validate(fn);
  detail::check_frame_index(fn, "t", scene, t);
  detail::check_render_options(fn, options);
  const Index H = scene.height, W = scene.width;
  insta_dm::detail::check_optional_shape(fn, "image", out.image, {3, H, W});
  insta_dm::detail::check_optional_shape(fn, "depth", out.depth, {H, W});
  insta_dm::detail::check_optional_shape(fn, "instance_ids", out.instance_ids, {H, W});
  insta_dm::detail::check_optional_shape(fn, "surface_ids", out.surface_ids, {H, W});
  const FrameGeometry geo(scene, t);
  const RigidTransform& cam = geo.camera_to_world();
  const Eigen::Matrix3d M = cam.R * intrinsics_inverse(scene.K);  // pixel -> world ray direction
  const Eigen::Vector3d o = cam.t;
  const int ss = options.supersampling;
  const bool want_image = out.image.defined();
  INSTA_DM_OMP(parallel for schedule(dynamic, 2))
  for (Index v = 0; v < H; ++v) {
    for (Index u = 0; u < W; ++u) {
      const Eigen::Vector3d d = M * Eigen::Vector3d(static_cast<double>(u), static_cast<double>(v), 1.0);
      const RayHit h = geo.cast_pixel(d, static_cast<double>(u), static_cast<double>(v));
      if (out.depth.defined()) out.depth(v, u) = static_cast<T>(h.s);
      if (out.instance_ids.defined()) out.instance_ids(v, u) = h.instance;
      if (out.surface_ids.defined()) out.surface_ids(v, u) = h.surface;
      if (!want_image) continue;
      Eigen::Vector3d c = Eigen::Vector3d::Zero();
      if (ss == 1) {
        c = geo.colour(h, o, d);
      } else {
        for (int j = 0; j < ss; ++j)
          for (int i = 0; i < ss; ++i) {
            const double du = (i + 0.5) / ss - 0.5, dv = (j + 0.5) / ss - 0.5;
            const Eigen::Vector3d dd = M * Eigen::Vector3d(static_cast<double>(u) + du, static_cast<double>(v) + dv, 1.0);
            c += geo.colour(geo.cast_pixel(dd, static_cast<double>(u) + du, static_cast<double>(v) + dv), o, dd);
          }
        c /= static_cast<double>(ss * ss);
      }
      for (int k = 0; k < 3; ++k) out.image(k, v, u) = static_cast<T>(c(k));
    }
  }
}

/// Renders the flow from frame `from` to frame `to` (and where each point ends up).
template <class T>
void render_flow(const Scene& scene, Index from, Index to, const FlowOutputs<T>& out, const RenderOptions& options = {}) {
  const char* fn = "render_flow";
  scene.validate(fn);
  detail::check_frame_index(fn, "from", scene, from);
  detail::check_frame_index(fn, "to", scene, to);
  detail::check_render_options(fn, options);
  const Index H = scene.height, W = scene.width;
  insta_dm::detail::check_shape(fn, "flow", out.flow, {2, H, W});
  insta_dm::detail::check_optional_shape(fn, "visibility", out.visibility, {H, W});
  const FrameGeometry geo_from(scene, from), geo_to(scene, to);
  const RigidTransform& cam0 = geo_from.camera_to_world();
  const RigidTransform& cam1 = geo_to.camera_to_world();
  const RigidTransform world_to_cam1 = cam1.inverse();
  const Eigen::Matrix3d M = cam0.R * intrinsics_inverse(scene.K);
  const Eigen::Vector3d o = cam0.t, o1 = cam1.t;
  std::vector<RigidTransform> moves(static_cast<std::size_t>(scene.num_objects()) + 1);  // world(from) -> world(to)
  for (const SceneObject& obj : scene.objects)
    moves[static_cast<std::size_t>(obj.id)] =
        obj.object_to_world[static_cast<std::size_t>(to)] * obj.object_to_world[static_cast<std::size_t>(from)].inverse();
  const Eigen::Matrix3d& K = scene.K;
  // In view: [0, W-1] x [0, H-1], widened by 1e-6 px so that rounding does not push points that
  // map exactly onto the border (e.g. a static point under zero motion) outside.
  constexpr double tol = 1e-6;
  const double umin = -tol, vmin = -tol, umax = static_cast<double>(W - 1) + tol, vmax = static_cast<double>(H - 1) + tol;
  INSTA_DM_OMP(parallel for schedule(dynamic, 2))
  for (Index v = 0; v < H; ++v) {
    for (Index u = 0; u < W; ++u) {
      const Eigen::Vector3d d = M * Eigen::Vector3d(static_cast<double>(u), static_cast<double>(v), 1.0);
      const RayHit h = geo_from.cast_pixel(d, static_cast<double>(u), static_cast<double>(v));
      Eigen::Vector3d X = o + h.s * d;
      if (h.instance > 0) X = moves[static_cast<std::size_t>(h.instance)] * X;
      const Eigen::Vector3d Xc = world_to_cam1 * X;
      const Eigen::Vector3d P = K * Xc;
      const bool behind = !(P.z() > options.min_depth);
      const double z = behind ? options.min_depth : P.z();
      const double u1 = P.x() / z, v1 = P.y() / z;
      out.flow(0, v, u) = static_cast<T>(u1 - static_cast<double>(u));
      out.flow(1, v, u) = static_cast<T>(v1 - static_cast<double>(v));
      if (!out.visibility.defined()) continue;
      Visibility vis = Visibility::visible;
      if (behind || !(u1 >= umin && u1 <= umax && v1 >= vmin && v1 <= vmax))
        vis = Visibility::out_of_view;
      else if (geo_to.blocked_pixel(X - o1, u1, v1, 1.0 - 1e-7))
        vis = Visibility::occluded;
      out.visibility(v, u) = static_cast<std::uint8_t>(vis);
    }
  }
}

/// One frame's ground truth, owned.
struct Frame {
  Tensor<float, 3> image;                 ///< (3, H, W)
  Tensor<float, 2> depth;                 ///< (H, W)
  Tensor<std::int32_t, 2> instance_ids;   ///< (H, W)
  Tensor<std::int32_t, 2> surface_ids;    ///< (H, W)
};

/// A flow between two frames, owned.
struct Flow {
  Tensor<float, 3> flow;                  ///< (2, H, W)
  Tensor<std::uint8_t, 2> visibility;     ///< (H, W)
};

inline Frame render_frame(const Scene& scene, Index t, const RenderOptions& options = {}) {
  scene.validate("render_frame");
  const Index H = scene.height, W = scene.width;
  Frame f{Tensor<float, 3>({3, H, W}), Tensor<float, 2>({H, W}), Tensor<std::int32_t, 2>({H, W}),
          Tensor<std::int32_t, 2>({H, W})};
  render_frame<float>(scene, t, FrameOutputs<float>{f.image.view(), f.depth.view(), f.instance_ids.view(), f.surface_ids.view()},
                      options);
  return f;
}

inline Flow render_flow(const Scene& scene, Index from, Index to, const RenderOptions& options = {}) {
  scene.validate("render_flow");
  const Index H = scene.height, W = scene.width;
  Flow f{Tensor<float, 3>({2, H, W}), Tensor<std::uint8_t, 2>({H, W})};
  render_flow<float>(scene, from, to, FlowOutputs<float>{f.flow.view(), f.visibility.view()}, options);
  return f;
}

/// Binary masks (N, H, W) from an instance-id map: masks(k - 1) = [ids == k] (the library's
/// layout: channel 0 is instance 1). Ids outside [1, N] are background.
template <class T>
void instance_masks(const TensorView<const std::int32_t, 2>& ids, const TensorView<T, 3>& masks) {
  insta_dm::detail::check_shape("instance_masks", "ids", ids, {insta_dm::detail::kAny, insta_dm::detail::kAny});
  insta_dm::detail::check_shape("instance_masks", "masks", masks, {insta_dm::detail::kAny, ids.size(0), ids.size(1)});
  const Index N = masks.size(0), H = ids.size(0), W = ids.size(1);
  for (Index k = 0; k < N; ++k)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) masks(k, y, x) = ids(y, x) == k + 1 ? T(1) : T(0);
}

inline Tensor<float, 3> instance_masks(const Tensor<std::int32_t, 2>& ids, Index num_instances) {
  if (num_instances < 0)
    insta_dm::detail::fail("instance_masks", "argument 'num_instances' must be >= 0, got " + std::to_string(num_instances));
  Tensor<float, 3> m({num_instances, ids.shape()[0], ids.shape()[1]});
  instance_masks<float>(ids.view(), m.view());
  return m;
}

/// Number of pixels of each object id 1..N in an id map (index 0: background).
inline std::vector<Index> instance_pixel_counts(const TensorView<const std::int32_t, 2>& ids, Index num_instances) {
  std::vector<Index> n(static_cast<std::size_t>(std::max<Index>(num_instances, 0)) + 1, 0);
  for (Index y = 0; y < ids.size(0); ++y)
    for (Index x = 0; x < ids.size(1); ++x) {
      const std::int32_t k = ids(y, x);
      if (k >= 0 && k <= num_instances) ++n[static_cast<std::size_t>(k)];
    }
  return n;
}

}  // namespace insta_dm::synthetic
