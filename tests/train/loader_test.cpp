// The KITTI-VIS loader of apps/train (data.hpp) on a tiny folder this test writes: boxes that
// move by known amounts, exact flows, per-frame segmentation channels in a different order in every
// frame (as an instance segmenter produces them), so that only the flow + IoU association can find
// which channels are the same object.
#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include <catch2/catch.hpp>

#include <insta_dm/io/flo.hpp>
#include <insta_dm/io/kitti_vis.hpp>
#include <insta_dm/io/npy.hpp>
#include <insta_dm/resize.hpp>

#include "data.hpp"

using namespace insta_dm;
using namespace insta_dm::train;
namespace fs = std::filesystem;

namespace {

constexpr Index kW = 48, kH = 32, kF = 5;

struct Box {
  Index x0, y0, w, h, dx;  // left, top, size, motion in x per frame
  Index first, last;       // frames in which it exists
};

// A: big, moving right; B: medium, moving left; C: tiny, static; D: only in frames 0 and 1.
const std::array<Box, 4> kBoxes = {{{4, 12, 12, 8, 2, 0, kF - 1},
                                    {30, 3, 8, 6, -1, 0, kF - 1},
                                    {42, 26, 2, 2, 0, 0, kF - 1},
                                    {20, 26, 4, 3, 0, 0, 1}}};

bool inside(const Box& b, Index t, Index x, Index y) {
  const Index x0 = b.x0 + b.dx * t;
  return t >= b.first && t <= b.last && x >= x0 && x < x0 + b.w && y >= b.y0 && y < b.y0 + b.h;
}

/// Which box is at (x, y) in frame t (-1: background); earlier boxes are in front.
int box_at(Index t, Index x, Index y) {
  for (int k = 0; k < 4; ++k)
    if (inside(kBoxes[static_cast<std::size_t>(k)], t, x, y)) return k;
  return -1;
}

/// The segmentation channel (1-based id) of box k in frame t: a different order in every frame, or
/// with `tracked` (the synthetic data's form) box k is channel k + 1 in every frame.
int channel_of(int k, Index t, bool tracked = false) {
  return 1 + (tracked ? k : static_cast<int>((k + 3 * t) % 4));
}

Eigen::Matrix3d test_K() {
  Eigen::Matrix3d K;
  K << 40, 0, 23.5, 0, 40, 15.5, 0, 0, 1;
  return K;
}

void write_scene(const io::KittiVisLayout& layout, const std::string& name, bool with_depth, bool tracked = false) {
  layout.create_scene_dirs(name);
  io::write_intrinsics(layout.intrinsics_path(name), test_K());
  for (Index t = 0; t < kF; ++t) {
    Tensor<float, 3> img({3, kH, kW});
    Tensor<std::int32_t, 2> ids({kH, kW});
    Tensor<float, 2> depth({kH, kW});
    for (Index y = 0; y < kH; ++y)
      for (Index x = 0; x < kW; ++x) {
        const int k = box_at(t, x, y);
        for (Index c = 0; c < 3; ++c)
          img(c, y, x) = k < 0 ? 0.2f + 0.01f * float((x * 7 + y * 3 + c) % 50) : 0.3f + 0.15f * float(k) + 0.05f * float(c);
        ids(y, x) = k < 0 ? 0 : channel_of(k, t, tracked);
        depth(y, x) = k < 0 ? 30.0f : 10.0f + float(k);
      }
    io::write_image(layout.image_path(name, t), img);
    io::write_segmentation(layout.segmentation_path(name, t), ids.cview(), 4);
    if (with_depth) io::write_npy(layout.depth_path(name, t), depth);
    if (t + 1 < kF) {
      Tensor<float, 3> ff({2, kH, kW}), fb({2, kH, kW});
      for (Index y = 0; y < kH; ++y)
        for (Index x = 0; x < kW; ++x) {
          const int a = box_at(t, x, y), b = box_at(t + 1, x, y);
          ff(0, y, x) = a < 0 ? 0.0f : float(kBoxes[static_cast<std::size_t>(a)].dx);
          fb(0, y, x) = b < 0 ? 0.0f : -float(kBoxes[static_cast<std::size_t>(b)].dx);
        }
      io::write_flo(layout.flow_forward_path(name, t), ff);
      io::write_flo(layout.flow_backward_path(name, t), fb);
    }
  }
}

std::string write_dataset(const std::string& tag, bool tracked = false) {
  const std::string root = (fs::temp_directory_path() / ("insta_dm_loader_test_" + tag)).string();
  fs::remove_all(root);
  const io::KittiVisLayout layout(root);
  write_scene(layout, "seq_a", false, tracked);
  write_scene(layout, "seq_b", true);
  io::write_scene_list(layout.split_path("train"), {"seq_a"});
  io::write_scene_list(layout.split_path("val"), {"seq_b"});
  return root;
}

DataConfig config_for(const std::string& root) {
  DataConfig c;
  c.data = root;
  c.width = kW;
  c.height = kH;
  c.max_instances = 3;
  c.augment = false;
  c.verbose = false;
  return c;
}

double mask_sum(const std::vector<float>& m, Index b, Index k, Index N) {
  double s = 0;
  for (Index i = 0; i < kH * kW; ++i) s += m[static_cast<std::size_t>((b * N + k) * kH * kW + i)];
  return s;
}

}  // namespace

TEST_CASE("loader: flow + IoU association recovers the objects behind permuted channels", "[loader]") {
  const std::string root = write_dataset("assoc");
  Dataset data(config_for(root));
  REQUIRE(data.num_samples() == kF - 2);  // t = 1, 2, 3
  for (Index i = 0; i < data.num_samples(); ++i) {
    const Index t = i + 1;
    const Association& as = data.association(i);
    // A (96 px), B (48 px), C (4 px) are matched in both neighbours, sorted by size; D exists only
    // in frames 0 and 1, so never in all three frames of a sample.
    REQUIRE(as.size() == 3);
    for (int k = 0; k < 3; ++k)
      for (int f = 0; f < 3; ++f)
        CHECK(as.channel[static_cast<std::size_t>(f)][static_cast<std::size_t>(k)] == channel_of(k, t - 1 + f) - 1);
  }
  // mni caps the count, keeping the largest.
  DataConfig c2 = config_for(root);
  c2.max_instances = 2;
  Dataset data2(c2);
  CHECK(data2.association(0).size() == 2);
  CHECK(data2.association(0).channel[1][0] == channel_of(0, 1) - 1);
  // "ids" trusts the channel numbers: here they name different objects in consecutive frames
  // (channel_of(k, t) != channel_of(k, t + 1)), which is why the default uses the flows.
  DataConfig c3 = config_for(root);
  c3.association = "ids";
  Dataset data3(c3);
  for (Index i = 0; i < data3.num_samples(); ++i) {
    const Association& a = data3.association(i);
    CHECK(a.channel[0] == a.channel[1]);
    CHECK(a.channel[2] == a.channel[1]);
  }
  CHECK(channel_of(0, 1) != channel_of(0, 2));
}

TEST_CASE("loader: batches hold the same object in channel k of all three frames", "[loader]") {
  const std::string root = write_dataset("batch");
  Dataset data(config_for(root));
  Rng rng(1);
  const Batch b = data.batch({0, 2}, rng);
  CHECK(b.B == 2);
  CHECK(b.N == 3);
  CHECK(b.H == kH);
  CHECK(b.W == kW);
  CHECK(b.instances == 6);
  for (Index s = 0; s < 2; ++s)
    for (int f = 0; f < 3; ++f) {
      CHECK(mask_sum(b.masks[static_cast<std::size_t>(f)], s, 0, 3) == 96);  // A
      CHECK(mask_sum(b.masks[static_cast<std::size_t>(f)], s, 1, 3) == 48);  // B
      CHECK(mask_sum(b.masks[static_cast<std::size_t>(f)], s, 2, 3) == 4);   // C
    }
  // A's left edge in sample 1 (t = 3), frame t+1 = 4: x0 = 4 + 2 * 4 = 12.
  const auto& m = b.masks[2];
  const Index base = (1 * 3 + 0) * kH * kW;
  CHECK(m[static_cast<std::size_t>(base + 14 * kW + 12)] == 1.0f);
  CHECK(m[static_cast<std::size_t>(base + 14 * kW + 11)] == 0.0f);
  // K unchanged without augmentation.
  CHECK(b.K[0] == Approx(40));
  CHECK(b.K[2] == Approx(23.5));
  CHECK(b.K[5] == Approx(15.5));
  CHECK(std::all_of(b.image[1].begin(), b.image[1].end(), [](float v) { return v >= 0.0f && v <= 1.0f; }));
}

TEST_CASE("loader: augmentation keeps masks binary and updates K consistently", "[loader]") {
  const std::string root = write_dataset("augment");
  DataConfig c = config_for(root);
  c.augment = true;
  Dataset data(c);
  Rng rng(7);
  int flipped = 0;
  for (int trial = 0; trial < 12; ++trial) {
    const Batch b = data.batch({1}, rng);
    const double fx = b.K[0], cx = b.K[2], fy = b.K[4];
    CHECK(fx >= 40 - 1e-4);
    CHECK(fx <= 40 * 1.15 + 1e-3);
    CHECK(fy >= 40 - 1e-4);
    for (int f = 0; f < 3; ++f) {
      const auto& m = b.masks[static_cast<std::size_t>(f)];
      CHECK(std::all_of(m.begin(), m.end(), [](float v) { return v == 0.0f || v == 1.0f; }));
    }
    // The static tiny box C (channel 2) sits at x in [42, 44) of the original image, right of the
    // principal point: after a flip it is left of it. Its centre column u must satisfy
    // (u - cx) / fx ~ (43 - 23.5) / 40 in the original camera (sign flipped by the flip).
    const auto& m = b.masks[1];
    double su = 0, n = 0;
    for (Index y = 0; y < kH; ++y)
      for (Index x = 0; x < kW; ++x)
        if (m[static_cast<std::size_t>((0 * 3 + 2) * kH * kW + y * kW + x)] > 0.5f) {
          su += double(x);
          n += 1;
        }
    if (n == 0) continue;  // cropped away
    const double ray = (su / n - cx) / fx, expected = (42.5 - 23.5) / 40;
    if (ray < 0) ++flipped;
    CHECK(std::abs(std::abs(ray) - expected) < 0.06);
  }
  CHECK(flipped > 0);
}

TEST_CASE("loader: held-out frames with depth and object masks", "[loader]") {
  const std::string root = write_dataset("eval");
  DataConfig c = config_for(root);
  c.eval_frames = 3;
  Dataset data(c);
  const auto frames = data.eval_frames();
  REQUIRE(frames.size() == 3);
  for (const auto& e : frames) {
    CHECK(e.image.shape()[1] == kH);
    CHECK(e.depth.shape()[1] == kW);
    double obj = 0;
    for (Index i = 0; i < kH * kW; ++i) obj += e.object.data()[i];
    CHECK(obj >= 96 + 48 + 4);
  }
}

TEST_CASE("loader: held-out frames label object pixels with objects.txt's motion, by channel id", "[loader]") {
  const std::string root = write_dataset("eval_motion");
  const io::KittiVisLayout layout(root);
  // Object id = segmentation channel: 1 parked, 2 moving, 3 with the camera, 4 an unknown name.
  const std::array<const char*, 4> names = {"parked", "moving", "with_camera", "hovering"};
  const std::array<std::uint8_t, 5> label_of_channel = {0, 1, 2, 3, 0};
  std::vector<io::ObjectRecord> records;
  for (int id = 1; id <= 4; ++id) {
    io::ObjectRecord o;
    o.id = id;
    o.object_class = "car";
    o.motion = names[static_cast<std::size_t>(id - 1)];
    o.size = Eigen::Vector3d(1.8, 1.5, 4.0);
    o.poses.assign(static_cast<std::size_t>(kF), io::Matrix34d::Identity());
    io::write_poses(layout.object_poses_path("seq_b", id), o.poses);
    records.push_back(o);
  }
  io::write_object_records(layout.objects_info_path("seq_b"), records);
  DataConfig c = config_for(root);
  c.eval_frames = 0;
  Dataset data(c);
  const auto frames = data.eval_frames();
  REQUIRE(frames.size() == static_cast<std::size_t>(kF));
  std::array<int, 4> seen{};
  for (Index t = 0; t < kF; ++t) {
    const EvalFrame& e = frames[static_cast<std::size_t>(t)];
    REQUIRE(e.motion.size() == static_cast<std::size_t>(kH * kW));
    for (Index y = 0; y < kH; ++y)
      for (Index x = 0; x < kW; ++x) {
        const int k = box_at(t, x, y);
        const std::uint8_t want = k < 0 ? 0 : label_of_channel[static_cast<std::size_t>(channel_of(k, t))];
        CHECK(e.motion[static_cast<std::size_t>(y * kW + x)] == want);
        if (k >= 0) seen[want] += 1;
      }
  }
  for (int label = 0; label < 4; ++label) CHECK(seen[static_cast<std::size_t>(label)] > 0);
  // Without objects.txt (the scenes of write_dataset elsewhere) the labels are absent.
  Dataset plain(config_for(write_dataset("eval_no_motion")));
  CHECK(plain.eval_frames().front().motion.empty());
}

namespace {

/// [R | t] with R the rotation by 90 degrees about y: the camera's z axis is the world's x axis.
io::Matrix34d yawed(double x, double y, double z) {
  io::Matrix34d P;
  P << 0, 0, 1, x, 0, 1, 0, y, -1, 0, 0, z;
  return P;
}

/// Translation (x, y, z) of direction d, sample i, channel k (or the ego-motion with k < 0).
std::array<float, 3> motion_at(const Batch& b, int d, Index i, Index k) {
  const std::vector<float>& v = k < 0 ? b.ego_motion[static_cast<std::size_t>(d)] : b.object_motion[static_cast<std::size_t>(d)];
  const std::size_t at = static_cast<std::size_t>(k < 0 ? i * 3 : (i * b.N + k) * 3);
  return {v[at], v[at + 1], v[at + 2]};
}

}  // namespace

TEST_CASE("loader: ground-truth ego and object motions from poses/ and objects/", "[loader]") {
  // The camera drives along the world's x axis, 0.5 m per frame, its z axis along the world's x
  // (yawed by 90 degrees, so that a mix-up of world and camera frames shows). Object 1 (box A)
  // moves by (0.8, 0, -0.3) m per frame in the world, that is by (0.3, 0, 0.8) in the camera's
  // frame; object 2 (box B) is parked; object 3 (box C) has no pose in frame 3; object 4 (box D)
  // leaves after frame 1 and is never associated.
  const std::string root = write_dataset("motion", /*tracked=*/true);
  const io::KittiVisLayout layout(root);
  std::vector<io::Matrix34d> camera;
  for (Index t = 0; t < kF; ++t) camera.push_back(yawed(0.5 * double(t), 0, 0));
  io::write_poses(layout.poses_path("seq_a"), camera);
  std::vector<io::ObjectRecord> records;
  for (int id = 1; id <= 4; ++id) {
    io::ObjectRecord o;
    o.id = id;
    o.object_class = "car";
    o.motion = id == 1 ? "moving" : "parked";
    o.size = Eigen::Vector3d(1.8, 1.5, 4.0);
    for (Index t = 0; t < kF; ++t) {
      io::Matrix34d P = io::Matrix34d::Identity();
      P.col(3) = id == 1 ? Eigen::Vector3d(10 + 0.8 * double(t), 0, -0.3 * double(t)) : Eigen::Vector3d(5, 1, double(id));
      if (id == 3 && t == 3) P.setConstant(std::nan(""));
      o.poses.push_back(P);
    }
    io::write_poses(layout.object_poses_path("seq_a", id), o.poses);
    records.push_back(o);
  }
  io::write_object_records(layout.objects_info_path("seq_a"), records);

  Dataset data(config_for(root));
  Rng rng(0);
  // Samples 0, 1, 2 are t = 1, 2, 3 (frames t-1, t, t+1).
  const Batch b = data.batch({0, 1, 2}, rng);
  REQUIRE(b.has_motion);
  REQUIRE(b.N == 3);
  // Directions (s, t) of SynthesisScheme::three_frame(): (t-1 -> t), (t -> t-1), (t+1 -> t), (t -> t+1); with
  // dt = frame(s) - frame(t): -1, +1, +1, -1.
  const std::array<double, 4> dt = {-1, 1, 1, -1};
  for (int d = 0; d < 4; ++d)
    for (Index i = 0; i < 3; ++i) {
      INFO("direction " << d << ", sample " << i);
      // P^0_{t->s}: the earlier camera is behind, so target points lie further ahead of it.
      const auto ego = motion_at(b, d, i, -1);
      CHECK(ego[0] == Approx(0).margin(1e-6));
      CHECK(ego[1] == Approx(0).margin(1e-6));
      CHECK(ego[2] == Approx(-0.5 * dt[static_cast<std::size_t>(d)]));
      // Box A, the largest, is channel 0: it moved by dt (0.3, 0, 0.8) between the two frames.
      const auto a = motion_at(b, d, i, 0);
      CHECK(a[0] == Approx(0.3 * dt[static_cast<std::size_t>(d)]));
      CHECK(a[1] == Approx(0).margin(1e-6));
      CHECK(a[2] == Approx(0.8 * dt[static_cast<std::size_t>(d)]));
      const auto parked = motion_at(b, d, i, 1);
      for (float v : parked) CHECK(v == Approx(0).margin(1e-6));
      // Box C: unknown where frame 3 is involved (sample 1: t+1 = 3; sample 2: t = 3).
      const auto c = motion_at(b, d, i, 2);
      const bool frame3 = (i == 1 && (d == 2 || d == 3)) || i == 2;
      for (float v : c) CHECK(std::isnan(v) == frame3);
      if (!frame3)
        for (float v : c) CHECK(v == Approx(0).margin(1e-6));
    }
  // The motion checks' groups (objects.txt): A a moving car, B parked; C unknown in the samples
  // where its motion is (sample 2 always; sample 1 only in two directions, so its group is kept).
  REQUIRE(b.object_group.size() == 9);
  for (Index i = 0; i < 3; ++i) {
    CHECK(b.object_group[static_cast<std::size_t>(i * 3 + 0)] == static_cast<std::uint8_t>(MotionGroup::moving_car));
    CHECK(b.object_group[static_cast<std::size_t>(i * 3 + 1)] == static_cast<std::uint8_t>(MotionGroup::parked));
  }
  CHECK(b.object_group[2] == static_cast<std::uint8_t>(MotionGroup::parked));
  CHECK(b.object_group[8] == static_cast<std::uint8_t>(MotionGroup::unknown));

  SECTION("a horizontal flip mirrors the x components") {
    DataConfig c = config_for(root);
    c.augment = true;
    Dataset augmented(c);
    Rng arng(3);
    std::array<int, 2> signs{};
    for (int trial = 0; trial < 12; ++trial) {
      const Batch f = augmented.batch({0}, arng);
      // The flip is told by K: flip_intrinsics puts cx at W - 1 - cx, so the static box C
      // (x in [42, 44)) ends up left of the principal point. A is channel 0 unless cropped away.
      const auto a = motion_at(f, 0, 0, 0);
      if (std::isnan(a[0])) continue;
      const auto ego = motion_at(f, 0, 0, -1);
      CHECK(ego[2] == Approx(0.5));
      CHECK(std::abs(a[0]) == Approx(0.3));
      CHECK(a[2] == Approx(-0.8));
      double su = 0, n = 0;
      for (Index y = 0; y < kH; ++y)
        for (Index x = 0; x < kW; ++x)
          if (f.masks[1][static_cast<std::size_t>((0 * 3 + 2) * kH * kW + y * kW + x)] > 0.5f) {
            su += double(x);
            n += 1;
          }
      if (n == 0) continue;
      const bool flipped = su / n < f.K[2];
      CHECK(a[0] == Approx(flipped ? 0.3 : -0.3));
      signs[flipped ? 1 : 0] += 1;
    }
    CHECK(signs[0] > 0);
    CHECK(signs[1] > 0);
  }
  SECTION("channels of different objects in the three frames have no object motion") {
    const std::string permuted = write_dataset("motion_permuted");
    const io::KittiVisLayout pl(permuted);
    io::write_poses(pl.poses_path("seq_a"), camera);
    for (const auto& o : records) io::write_poses(pl.object_poses_path("seq_a", o.id), o.poses);
    io::write_object_records(pl.objects_info_path("seq_a"), records);
    Dataset pdata(config_for(permuted));
    const Batch p = pdata.batch({0}, rng);
    REQUIRE(p.has_motion);
    CHECK(motion_at(p, 0, 0, -1)[2] == Approx(0.5));
    for (int d = 0; d < 4; ++d)
      CHECK(std::all_of(p.object_motion[static_cast<std::size_t>(d)].begin(), p.object_motion[static_cast<std::size_t>(d)].end(),
                        [](float v) { return std::isnan(v); }));
  }
  SECTION("without poses/ there is none") {
    Dataset plain(config_for(write_dataset("motion_none")));
    const Batch p = plain.batch({0}, rng);
    CHECK_FALSE(p.has_motion);
    CHECK(p.ego_motion[0].empty());
    CHECK(p.object_motion[0].empty());
  }
}

TEST_CASE("loader: flow consistency marks occluded and out-of-view pixels", "[loader]") {
  Tensor<float, 3> f({2, 4, 6}), b({2, 4, 6});
  for (Index y = 0; y < 4; ++y)
    for (Index x = 0; x < 6; ++x) {
      f(0, y, x) = 1;   // everything moves right by 1
      b(0, y, x) = -1;  // and back
    }
  b(0, 2, 3) = 3;  // inconsistent where pixel (2, 2) lands
  const auto m = flow_consistency_mask(f, b);
  CHECK(m(0, 0) == 1.0f);
  CHECK(m(2, 2) == 0.0f);  // inconsistent
  CHECK(m(1, 5) == 0.0f);  // leaves the image
  CHECK(m(1, 4) == 1.0f);
}

TEST_CASE("loader: images are resized by the library, area to shrink and bilinear to enlarge", "[loader]") {
  Tensor<float, 3> img({1, 2, 4});
  for (Index x = 0; x < 4; ++x) img(0, 0, x) = img(0, 1, x) = float(x);
  const auto up = resize_picture(img, 4, 8);
  // bilinear, x_src = (x + 0.5) / 2 - 0.5: x = 3 -> 1.25
  CHECK(up(0, 1, 3) == Approx(1.25));
  CHECK(up(0, 0, 0) == Approx(0.0));  // clamped at the border
  const auto down = resize_picture(up, 2, 4);
  CHECK(down(0, 0, 1) == Approx((0.75 + 1.25) / 2));  // area: the mean of columns 2 and 3
  const auto same = insta_dm::resize_image(up, 2, 4, insta_dm::ResizeFilter::area);
  for (Index i = 0; i < 8; ++i) CHECK(down.data()[i] == same.data()[i]);
  // masks and depth: the nearest input pixel, x_src = floor((x + 0.5) / 2)
  const auto nn = insta_dm::resize_image(img, 2, 8, insta_dm::ResizeFilter::nearest);
  CHECK(nn(0, 0, 2) == 1.0f);
  CHECK(nn(0, 0, 7) == 3.0f);
}

TEST_CASE("loader: clear errors for bad folders and options", "[loader]") {
  const std::string root = write_dataset("errors");
  DataConfig c = config_for(root);
  c.data = root + "/missing";
  CHECK_THROWS_AS(Dataset(c), std::invalid_argument);
  c = config_for(root);
  c.association = "magic";
  CHECK_THROWS_AS(Dataset(c), std::invalid_argument);
  c = config_for(root);
  c.max_instances = 99;
  CHECK_THROWS_AS(Dataset(c), std::invalid_argument);
  // No train.txt.
  fs::remove(fs::path(root) / "train.txt");
  try {
    Dataset d(config_for(root));
    FAIL("no exception");
  } catch (const std::invalid_argument& e) {
    CHECK(std::string(e.what()).find("train.txt") != std::string::npos);
  }
  // Flows of the wrong size.
  const std::string root2 = write_dataset("errors2");
  const io::KittiVisLayout layout(root2);
  io::write_flo(layout.flow_forward_path("seq_a", 0), Tensor<float, 3>({2, 3, 3}));
  Dataset d2(config_for(root2));
  CHECK_THROWS_AS(d2.association(0), std::invalid_argument);
  // Missing segmentation for a variant that needs instances; fine without instances.
  const std::string root3 = write_dataset("errors3");
  fs::remove_all(fs::path(root3) / "segmentation" / "seq_a");
  CHECK_THROWS_AS(Dataset(config_for(root3), true), std::invalid_argument);
  Dataset d3(config_for(root3), false);
  Rng rng(0);
  CHECK(d3.batch({0}, rng).N == 0);
}

TEST_CASE("loader: association helpers on their own", "[loader]") {
  Tensor<float, 3> tgt({2, 4, 4}), ref({3, 4, 4}), flow({2, 4, 4});
  Tensor<float, 2> ok({4, 4}, 1.0f);
  for (Index y = 0; y < 2; ++y)
    for (Index x = 0; x < 2; ++x) {
      tgt(0, y, x) = 1;          // top-left
      ref(2, y, x) = 1;          // same place, other channel
      tgt(1, y + 2, x + 2) = 1;  // bottom-right
      ref(0, y, x + 2) = 1;      // top-right: not overlapping
    }
  const auto m = match_instances(tgt, ref, flow, ok, 0.5);
  REQUIRE(m.size() == 2);
  CHECK(m[0] == 2);
  CHECK(m[1] == -1);
  const Association as = associate(tgt, {2, -1}, {1, 0}, 3);
  CHECK(as.size() == 1);
  CHECK(as.channel[0][0] == 2);
  CHECK(as.channel[1][0] == 0);
  CHECK(as.channel[2][0] == 1);
  CHECK_THROWS_AS(match_instances(tgt, ref, flow, ok, 1.5), std::invalid_argument);
  CHECK_THROWS_AS(associate(tgt, {0}, {0, 0}, 3), std::invalid_argument);
}
