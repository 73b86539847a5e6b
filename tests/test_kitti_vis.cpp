// The KITTI-VIS layout: images, cam.txt, poses, scene lists and segmentation files round-trip and
// reject malformed input; a synthetic scene written to disk reads back as the same ground truth,
// and its flows agree with the depth, masks and poses read back from the files.
#include <catch2/catch.hpp>

#include "temp_dir.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <string>
#include <vector>


#include <insta_dm/io/kitti_vis.hpp>
#include <insta_dm/se3.hpp>
#include <insta_dm/synthetic/dataset.hpp>

using insta_dm::Index;
using insta_dm::Tensor;
using insta_dm::Vector6;
namespace io = insta_dm::io;
namespace syn = insta_dm::synthetic;
namespace fs = std::filesystem;

namespace {

struct TempDir : insta_dm::test::TempDir {
  explicit TempDir(const std::string& tag) : insta_dm::test::TempDir("kitti_vis", tag) {}
};

void write_text(const std::string& p, const std::string& text) {
  std::ofstream f(p, std::ios::trunc);
  f << text;
}

syn::Scene small_scene(std::uint64_t seed, Index frames = 3) {
  syn::SceneConfig c;
  c.width = 104;
  c.height = 32;
  c.num_frames = frames;
  c.num_objects = 5;
  c.seed = seed;
  return syn::make_scene(c);
}

/// The released loader's channel order: tgt_sort = [0] + argsort(area, descending)[:-1].
std::vector<Index> released_loader_order(const std::vector<double>& areas) {
  std::vector<Index> idx(areas.size());
  std::iota(idx.begin(), idx.end(), 0);
  std::stable_sort(idx.begin(), idx.end(), [&](Index a, Index b) { return areas[static_cast<std::size_t>(a)] > areas[static_cast<std::size_t>(b)]; });
  idx.pop_back();
  idx.insert(idx.begin(), 0);
  return idx;
}

}  // namespace

TEST_CASE("kitti_vis: images round-trip through PNG exactly (8-bit) and through JPEG closely", "[kitti_vis][io]") {
  const TempDir dir("images");
  Tensor<float, 3> img({3, 20, 30});
  for (Index c = 0; c < 3; ++c)
    for (Index y = 0; y < 20; ++y)
      for (Index x = 0; x < 30; ++x)
        img(c, y, x) = 0.5f + 0.45f * std::sin(0.3f * static_cast<float>(x) + 0.2f * static_cast<float>(y) + 2.0f * static_cast<float>(c));
  img(0, 0, 0) = -0.5f;  // clamped
  img(1, 0, 0) = 7.0f;
  io::write_image(dir.file("a.png"), img);
  const Tensor<float, 3> back = io::read_image(dir.file("a.png"));
  REQUIRE(back.shape() == img.shape());
  for (Index i = 0; i < img.numel(); ++i) CHECK(std::abs(back.data()[i] - std::clamp(img.data()[i], 0.0f, 1.0f)) <= 0.5f / 255.0f + 1e-6f);

  io::write_image(dir.file("a.jpg"), img, 98);
  const Tensor<float, 3> jb = io::read_image(dir.file("a.jpg"));
  double mae = 0;
  for (Index i = 0; i < img.numel(); ++i) mae += std::abs(jb.data()[i] - std::clamp(img.data()[i], 0.0f, 1.0f));
  CHECK(mae / static_cast<double>(img.numel()) < 0.02);

  Tensor<float, 3> grey({1, 4, 5}, 0.25f);
  io::write_image(dir.file("g.png"), grey);
  const Tensor<float, 3> gb = io::read_image(dir.file("g.png"));
  REQUIRE(gb.shape() == (std::array<Index, 3>{3, 4, 5}));
  for (Index i = 0; i < gb.numel(); ++i) CHECK(gb.data()[i] == Approx(64.0 / 255.0));

  CHECK_THROWS_WITH(io::write_image(dir.file("a.bmp"), img), Catch::Contains("'path'") && Catch::Contains(".png"));
  CHECK_THROWS_WITH(io::write_image(dir.file("b.png"), Tensor<float, 3>({2, 4, 4})), Catch::Contains("argument 'image'"));
  CHECK_THROWS_WITH(io::write_image(dir.file("b.jpg"), img, 0), Catch::Contains("'jpeg_quality'"));
  write_text(dir.file("bad.png"), "not a png");
  CHECK_THROWS_WITH(io::read_image(dir.file("bad.png")), Catch::Contains("bad.png"));
  CHECK_THROWS_AS(io::read_image(dir.file("missing.png")), std::runtime_error);
}

TEST_CASE("kitti_vis: cam.txt, poses and scene lists", "[kitti_vis][io]") {
  const TempDir dir("text");
  const Eigen::Matrix3d K = syn::kitti_intrinsics(832, 256);
  io::write_intrinsics(dir.file("cam.txt"), K);
  CHECK(io::read_intrinsics(dir.file("cam.txt")) == K);  // 17 significant digits: exact
  write_text(dir.file("cam_commas.txt"), "100, 0, 50\n0, 100, 40\n0, 0, 1\n");
  CHECK(io::read_intrinsics(dir.file("cam_commas.txt"))(0, 2) == 50.0);
  write_text(dir.file("cam_one_line.txt"), "100 0 50 0 100 40 0 0 1");
  CHECK(io::read_intrinsics(dir.file("cam_one_line.txt"))(1, 2) == 40.0);
  write_text(dir.file("cam8.txt"), "100 0 50\n0 100 40\n0 0\n");
  CHECK_THROWS_WITH(io::read_intrinsics(dir.file("cam8.txt")), Catch::Contains("9 numbers") && Catch::Contains("found 8") && Catch::Contains("cam8.txt"));
  write_text(dir.file("cam_neg.txt"), "-100 0 50\n0 100 40\n0 0 1\n");
  CHECK_THROWS_AS(io::read_intrinsics(dir.file("cam_neg.txt")), io::FormatError);
  write_text(dir.file("cam_text.txt"), "fx 0 50\n0 100 40\n0 0 1\n");
  CHECK_THROWS_WITH(io::read_intrinsics(dir.file("cam_text.txt")), Catch::Contains("non-number"));

  std::vector<io::Matrix34d> poses;
  for (int i = 0; i < 4; ++i) {
    syn::RigidTransform T;
    T.R = insta_dm::euler2mat<double>(insta_dm::Vector3<double>(0.01 * i, -0.3 + 0.1 * i, 1e-7 * i));
    T.t = Eigen::Vector3d(0.1 * i, -1.0 / 3.0, 1e5 * i);
    poses.push_back(T.matrix());
  }
  poses[2].setConstant(std::nan(""));  // absent in frame 2
  io::write_poses(dir.file("poses.txt"), poses);
  const std::vector<io::Matrix34d> back = io::read_poses(dir.file("poses.txt"));
  REQUIRE(back.size() == 4);
  for (int i : {0, 1, 3}) {
    CHECK(io::pose_present(back[static_cast<std::size_t>(i)]));
    CHECK(back[static_cast<std::size_t>(i)] == poses[static_cast<std::size_t>(i)]);
  }
  CHECK_FALSE(io::pose_present(back[2]));
  // The file is KITTI's: 12 space-separated numbers per line.
  std::ifstream f(dir.file("poses.txt"));
  std::string line;
  std::getline(f, line);
  CHECK(std::count(line.begin(), line.end(), ' ') == 11);
  write_text(dir.file("p11.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n");
  CHECK_THROWS_WITH(io::read_poses(dir.file("p11.txt")), Catch::Contains("line 2") && Catch::Contains("11 numbers") && Catch::Contains("p11.txt"));
  write_text(dir.file("pbad.txt"), "1 0 0 0 0 1 0 0 0 0 1 x\n");
  CHECK_THROWS_WITH(io::read_poses(dir.file("pbad.txt")), Catch::Contains("line 1"));
  CHECK_THROWS_AS(io::read_poses(dir.file("nothing.txt")), std::runtime_error);

  io::write_scene_list(dir.file("train.txt"), {"a", "scene_b"});
  write_text(dir.file("val.txt"), "x  \n\n y\n");
  CHECK(io::read_scene_list(dir.file("train.txt")) == std::vector<std::string>{"a", "scene_b"});
  CHECK(io::read_scene_list(dir.file("val.txt")) == std::vector<std::string>{"x", " y"});
  CHECK_THROWS_AS(io::write_scene_list(dir.file("t.txt"), {"a", ""}), std::invalid_argument);
}

TEST_CASE("kitti_vis: segmentation files (N+1, H, W) uint8 with channel 0 not an instance", "[kitti_vis][io]") {
  const TempDir dir("seg");
  Tensor<std::int32_t, 2> ids({4, 6});
  // Instance 1: 6 px, instance 2: 3 px, instance 3: absent, instance 4: 1 px; 9 is out of range.
  const std::int32_t v[24] = {1, 1, 1, 0, 2, 2, 1, 1, 1, 0, 2, 0, 0, 0, 0, 0, 0, 0, 4, 0, 9, 0, 0, 0};
  std::copy(v, v + 24, ids.data());
  for (auto mode : {io::SegmentationChannel0::zeros, io::SegmentationChannel0::instance_count}) {
    const std::string p = dir.file(mode == io::SegmentationChannel0::zeros ? "z.npy" : "c.npy");
    io::write_segmentation(p, ids.cview(), 4, mode);
    const io::NpyHeader h = io::read_npy_header(p);
    CHECK(h.dtype.str() == "|u1");
    CHECK(h.shape == std::vector<Index>{5, 4, 6});
    const auto raw = io::read_npy<std::uint8_t>(p);
    for (Index i = 0; i < 24; ++i) CHECK(raw.data[static_cast<std::size_t>(i)] == (mode == io::SegmentationChannel0::zeros ? 0 : 4));
    const io::Segmentation s = io::read_segmentation(p);
    REQUIRE(s.masks.shape() == (std::array<Index, 3>{4, 4, 6}));
    CHECK(s.pixel_counts == std::vector<Index>{6, 3, 0, 1});
    CHECK(s.num_visible() == 3);
    const Tensor<std::int32_t, 2> back = io::instance_ids_from_masks(s.masks);
    for (Index i = 0; i < 24; ++i) CHECK(back.data()[i] == (v[i] == 9 ? 0 : v[i]));
  }
  // Files of other dtypes (the released loader casts with astype(float32)) read the same.
  Tensor<float, 3> fl({3, 2, 2});
  fl(1, 0, 0) = 1.0f;
  fl(2, 1, 1) = 1.0f;
  io::write_npy(dir.file("f.npy"), fl);
  CHECK(io::read_segmentation(dir.file("f.npy")).pixel_counts == std::vector<Index>{1, 1});
  io::write_npy(dir.file("r2.npy"), Tensor<float, 2>({2, 2}));
  CHECK_THROWS_WITH(io::read_segmentation(dir.file("r2.npy")), Catch::Contains("(N + 1, H, W)") && Catch::Contains("r2.npy"));
  // Found by fuzzing: a 128-byte file of shape (10^12, 0, 5) holds no data, but N = 10^12 made the
  // reader allocate 8 TB of pixel counts. Refused now, as is an empty image.
  io::write_npy<std::uint8_t>(dir.file("huge_n.npy"), nullptr, {1000000000000, 0, 5});
  CHECK_THROWS_WITH(io::read_segmentation(dir.file("huge_n.npy")), Catch::Contains("huge_n.npy") && Catch::Contains("0 <= N <= 65535"));
  io::write_npy<std::uint8_t>(dir.file("max_n.npy"), std::vector<std::uint8_t>(65537).data(), {65537, 1, 1});
  CHECK_THROWS_AS(io::read_segmentation(dir.file("max_n.npy")), io::FormatError);
  io::write_npy<std::uint8_t>(dir.file("ok_n.npy"), std::vector<std::uint8_t>(65536).data(), {65536, 1, 1});
  CHECK(io::read_segmentation(dir.file("ok_n.npy")).masks.shape()[0] == 65535);
  io::write_npy<std::uint8_t>(dir.file("empty.npy"), nullptr, {2, 0, 3});
  CHECK_THROWS_AS(io::read_segmentation(dir.file("empty.npy")), io::FormatError);
  CHECK_THROWS_WITH(io::write_segmentation(dir.file("x.npy"), ids.cview(), 255), Catch::Contains("'num_instances'"));

  // Why channel 0 is zeros by default: the released loader keeps channel 0 first, sorts the rest by
  // area and drops the smallest channel of all. With zeros in channel 0 it drops channel 0's
  // duplicate and keeps every instance; with the count there (area N*H*W, the largest) it keeps a
  // copy of channel 0 and loses the smallest instance.
  const std::vector<double> areas_zeros = {0, 6, 3, 5, 1};
  const std::vector<Index> keep_zeros = released_loader_order(areas_zeros);
  for (Index k = 1; k <= 4; ++k) CHECK(std::count(keep_zeros.begin(), keep_zeros.end(), k) == 1);
  const std::vector<double> areas_count = {4.0 * 24, 6, 3, 5, 1};
  const std::vector<Index> keep_count = released_loader_order(areas_count);
  CHECK(std::count(keep_count.begin(), keep_count.end(), 0) == 2);
  CHECK(std::count(keep_count.begin(), keep_count.end(), 4) == 0);
}

TEST_CASE("kitti_vis: a written synthetic scene reads back as its ground truth", "[kitti_vis][synthetic]") {
  const TempDir dir("scene");
  const syn::Scene scene = small_scene(21, 3);
  const io::KittiVisLayout layout(dir.file("root"));
  Index frames_reported = 0;
  syn::write_scene(layout, "seq", scene, {}, [&](Index done, Index total) {
    CHECK(total == 3);
    frames_reported = done;
  });
  CHECK(frames_reported == 3);

  const io::KittiVisScene s = io::read_kitti_vis_scene(layout, "seq");
  REQUIRE(s.num_frames() == 3);
  CHECK(s.K == scene.K);
  CHECK(s.segmentations.size() == 3);
  CHECK(s.flows_forward.size() == 2);
  CHECK(s.flows_backward.size() == 2);
  CHECK(s.depths.size() == 3);
  CHECK(s.occlusions_forward.size() == 2);
  CHECK(s.occlusions_backward.size() == 2);
  REQUIRE(s.camera_poses.size() == 3);
  REQUIRE(s.objects.size() == 5);
  CHECK(fs::path(s.images[1]).filename() == "0000001.png");
  CHECK(s.camera_poses[0].isApprox(io::Matrix34d::Identity(), 1e-15));  // KITTI: world = camera 0

  const Index H = scene.height, W = scene.width;
  for (Index t = 0; t < 3; ++t) {
    const syn::Frame f = syn::render_frame(scene, t);
    const Tensor<float, 3> img = io::read_image(s.images[static_cast<std::size_t>(t)]);
    for (Index i = 0; i < img.numel(); ++i) CHECK(std::abs(img.data()[i] - f.image.data()[i]) <= 0.5f / 255.0f + 1e-6f);
    CHECK(io::read_npy_tensor<float, 2>(s.depths[static_cast<std::size_t>(t)]).storage() == f.depth.storage());
    const io::Segmentation seg = io::read_segmentation(s.segmentations[static_cast<std::size_t>(t)]);
    CHECK(io::instance_ids_from_masks(seg.masks).storage() == f.instance_ids.storage());
  }
  for (Index t = 0; t < 2; ++t) {
    const syn::Flow fw = syn::render_flow(scene, t, t + 1), bw = syn::render_flow(scene, t + 1, t);
    CHECK(io::read_flo(s.flows_forward[static_cast<std::size_t>(t)]).storage() == fw.flow.storage());
    CHECK(io::read_flo(s.flows_backward[static_cast<std::size_t>(t)]).storage() == bw.flow.storage());
    CHECK(io::read_npy_tensor<std::uint8_t, 2>(s.occlusions_forward[static_cast<std::size_t>(t)]).storage() == fw.visibility.storage());
    CHECK(io::read_npy_tensor<std::uint8_t, 2>(s.occlusions_backward[static_cast<std::size_t>(t)]).storage() == bw.visibility.storage());
  }
  // Relative motions from the files are the scene's (world = camera 0 changes nothing).
  for (const io::ObjectRecord& o : s.objects) {
    const syn::SceneObject& so = scene.objects[static_cast<std::size_t>(o.id - 1)];
    CHECK(o.object_class == syn::to_string(so.object_class));
    CHECK(o.motion == syn::to_string(so.motion));
    CHECK(o.size == so.size);
    REQUIRE(o.poses.size() == 3);
  }

  // The loader's view of the data: flow implied by the depth, masks, K and poses read from disk
  // equals the flow file (the same check as in test_synthetic, on what a loader sees).
  for (Index t = 0; t < 2; ++t) {
    const Tensor<float, 2> depth = io::read_npy_tensor<float, 2>(s.depths[static_cast<std::size_t>(t)]);
    const Tensor<std::int32_t, 2> ids = io::instance_ids_from_masks(io::read_segmentation(s.segmentations[static_cast<std::size_t>(t)]).masks);
    const Tensor<float, 3> flow = io::read_flo(s.flows_forward[static_cast<std::size_t>(t)]);
    const syn::RigidTransform C0 = syn::RigidTransform::from_matrix(s.camera_poses[static_cast<std::size_t>(t)]);
    const syn::RigidTransform C1 = syn::RigidTransform::from_matrix(s.camera_poses[static_cast<std::size_t>(t + 1)]);
    CHECK((((C1.inverse() * C0).pose_vector()) - syn::camera_motion(scene, t, t + 1)).cwiseAbs().maxCoeff() < 1e-9);
    std::vector<Vector6<double>> motion = {(C1.inverse() * C0).pose_vector()};
    for (const io::ObjectRecord& o : s.objects) {
      const syn::RigidTransform O0 = syn::RigidTransform::from_matrix(o.poses[static_cast<std::size_t>(t)]);
      const syn::RigidTransform O1 = syn::RigidTransform::from_matrix(o.poses[static_cast<std::size_t>(t + 1)]);
      motion.push_back((C1.inverse() * (O1 * (O0.inverse() * C0))).pose_vector());
      CHECK((motion.back() - syn::object_motion(scene, o.id, t, t + 1)).cwiseAbs().maxCoeff() < 1e-9);
    }
    const Eigen::Matrix3d Ki = insta_dm::intrinsics_inverse(s.K);
    double max_err = 0;
    for (Index v = 0; v < H; ++v)
      for (Index u = 0; u < W; ++u) {
        const Eigen::Vector3d X = insta_dm::backproject<double>(Ki, insta_dm::Vector2<double>(u, v), depth(v, u));
        const Eigen::Vector3d Y = insta_dm::transform_point<double>(motion[static_cast<std::size_t>(ids(v, u))], X);
        if (Y.z() < 0.1) continue;
        const insta_dm::Vector2<double> p = insta_dm::project<double>(s.K, Y, 1e-3);
        max_err = std::max(max_err, std::hypot(p.x() - u - flow(0, v, u), p.y() - v - flow(1, v, u)));
      }
    CHECK(max_err < 1e-4);
  }
}

TEST_CASE("kitti_vis: datasets, splits, and scenes with missing or inconsistent parts", "[kitti_vis][synthetic]") {
  const TempDir dir("dataset");
  syn::DatasetConfig cfg;
  cfg.scene.width = 52;
  cfg.scene.height = 16;
  cfg.scene.num_frames = 2;
  cfg.scene.num_objects = 2;
  cfg.num_scenes = 3;
  cfg.seed = 5;
  cfg.write.image_format = io::ImageFormat::jpg;
  Index calls = 0;
  const std::vector<std::string> names = syn::write_dataset(dir.file("ds"), cfg, [&](Index, Index, Index) { ++calls; });
  CHECK(calls == 6);
  CHECK(names == std::vector<std::string>{"synth_0000", "synth_0001", "synth_0002"});
  const io::KittiVisLayout layout(dir.file("ds"));
  CHECK(io::read_scene_list(layout.split_path("train")) == std::vector<std::string>{"synth_0000", "synth_0001"});
  CHECK(io::read_scene_list(layout.split_path("val")) == std::vector<std::string>{"synth_0002"});
  const io::KittiVisScene s = io::read_kitti_vis_scene(layout, "synth_0001");
  CHECK(s.num_frames() == 2);
  CHECK(fs::path(s.images[0]).extension() == ".jpg");
  // Scene i is the same whatever the number of scenes: synth_0001 equals a scene drawn alone.
  syn::SceneConfig sc = cfg.scene;
  sc.seed = syn::scene_seed(5, 1);
  const syn::Scene alone = syn::make_scene(sc);
  CHECK(io::read_npy_tensor<float, 2>(s.depths[1]).storage() == syn::render_frame(alone, 1).depth.storage());

  // KITTI-VIS as released: only image/, segmentation/, flow_f/, flow_b/; the rest is optional.
  fs::remove_all(fs::path(layout.dir("depth", "synth_0000")));
  fs::remove_all(fs::path(layout.dir("occlusion_f", "synth_0000")));
  fs::remove(layout.poses_path("synth_0000"));
  fs::remove_all(fs::path(layout.dir("objects", "synth_0000")));
  const io::KittiVisScene bare = io::read_kitti_vis_scene(layout, "synth_0000");
  CHECK(bare.depths.empty());
  CHECK(bare.camera_poses.empty());
  CHECK(bare.objects.empty());
  CHECK(bare.flows_forward.size() == 1);

  fs::remove(layout.flow_forward_path("synth_0001", 0));
  io::write_flo(layout.flow_forward_path("synth_0001", 5), Tensor<float, 3>({2, 16, 52}));
  io::write_flo(layout.flow_forward_path("synth_0001", 6), Tensor<float, 3>({2, 16, 52}));
  CHECK_THROWS_WITH(io::read_kitti_vis_scene(layout, "synth_0001"),
                    Catch::Contains("flow_f") && Catch::Contains("holds 2 .flo files, expected 1"));
  write_text(layout.poses_path("synth_0002"), "1 0 0 0 0 1 0 0 0 0 1 0\n");
  CHECK_THROWS_WITH(io::read_kitti_vis_scene(layout, "synth_0002"), Catch::Contains("holds 1 poses, expected 2"));
  CHECK_THROWS_WITH(io::read_kitti_vis_scene(layout, "no_such_scene"), Catch::Contains("no_such_scene"));
  fs::remove(layout.intrinsics_path("synth_0000"));
  CHECK_THROWS_WITH(io::read_kitti_vis_scene(layout, "synth_0000"), Catch::Contains("cam.txt"));

  CHECK_THROWS_WITH(syn::write_dataset(dir.file("bad"), [] {
                      syn::DatasetConfig c;
                      c.num_scenes = 0;
                      return c;
                    }()),
                    Catch::Contains("'config.num_scenes'"));
  CHECK_THROWS_WITH(syn::write_scene(layout, "a/b", small_scene(1, 1)), Catch::Contains("argument 'name'"));
  CHECK_THROWS_AS(io::KittiVisLayout(""), std::invalid_argument);
}
