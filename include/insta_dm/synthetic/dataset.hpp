// insta_dm/synthetic/dataset.hpp: synthetic scenes written in the KITTI-VIS layout of
// io/kitti_vis.hpp (docs/dataset_layout.md), so that the loader for real data reads them too.
//
// Poses on disk follow KITTI odometry: world = camera 0, so camera poses are T_c0_ct =
// T_wc(0)^-1 T_wc(t) and object poses T_c0_w T_wo(t). Relative motions (what the networks
// regress) do not depend on that choice: P_{t->t+1} = T_c(t+1)^-1 T_c(t) in either world.
//
// Links libpng and libjpeg, like io/image.hpp.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "../io/kitti_vis.hpp"
#include "render.hpp"
#include "scene.hpp"

namespace insta_dm::synthetic {

/// What write_scene writes besides images, cam.txt, segmentation and flows.
struct SceneWriteOptions {
  io::ImageFormat image_format = io::ImageFormat::png;  ///< png (lossless) or jpg (what the released loader globs)
  int jpeg_quality = 95;
  RenderOptions render;
  io::SegmentationChannel0 channel0 = io::SegmentationChannel0::zeros;
  bool ground_truth = true;  ///< depth, occlusion masks, poses, objects
};

/// Called after each frame: (frames done, frames total) of the current scene.
using FrameProgress = std::function<void(Index, Index)>;

/// Renders every frame of `scene` and writes it as scene `name` under `layout`.
inline void write_scene(const io::KittiVisLayout& layout, const std::string& name, const Scene& scene,
                        const SceneWriteOptions& options = {}, const FrameProgress& progress = {}) {
  scene.validate("write_scene");
  if (name.empty() || name.find_first_of("/\\\n") != std::string::npos)
    insta_dm::detail::fail("write_scene", "argument 'name' must be a non-empty folder name, got '" + name + "'");
  layout.create_scene_dirs(name);
  const Index F = scene.num_frames(), N = scene.num_objects(), H = scene.height, W = scene.width;
  io::write_intrinsics(layout.intrinsics_path(name), scene.K);

  Tensor<float, 3> image({3, H, W});
  Tensor<float, 2> depth({H, W});
  Tensor<std::int32_t, 2> ids({H, W});
  Tensor<float, 3> flow({2, H, W});
  Tensor<std::uint8_t, 2> vis({H, W});
  for (Index t = 0; t < F; ++t) {
    render_frame<float>(scene, t, FrameOutputs<float>{image.view(), depth.view(), ids.view(), {}}, options.render);
    io::write_image(layout.image_path(name, t, options.image_format), image, options.jpeg_quality);
    io::write_segmentation(layout.segmentation_path(name, t), ids.cview(), N, options.channel0);
    if (options.ground_truth) io::write_npy(layout.depth_path(name, t), depth);
    if (t + 1 < F) {
      render_flow<float>(scene, t, t + 1, FlowOutputs<float>{flow.view(), vis.view()}, options.render);
      io::write_flo(layout.flow_forward_path(name, t), flow);
      if (options.ground_truth) io::write_npy(layout.occlusion_forward_path(name, t), vis);
      render_flow<float>(scene, t + 1, t, FlowOutputs<float>{flow.view(), vis.view()}, options.render);
      io::write_flo(layout.flow_backward_path(name, t), flow);
      if (options.ground_truth) io::write_npy(layout.occlusion_backward_path(name, t), vis);
    }
    if (progress) progress(t + 1, F);
  }
  if (!options.ground_truth) return;
  const RigidTransform c0_from_world = scene.camera_to_world.front().inverse();
  std::vector<io::Matrix34d> poses;
  for (const RigidTransform& T : scene.camera_to_world) poses.push_back((c0_from_world * T).matrix());
  io::write_poses(layout.poses_path(name), poses);
  std::vector<io::ObjectRecord> records;
  for (const SceneObject& o : scene.objects) {
    io::ObjectRecord r;
    r.id = o.id;
    r.object_class = to_string(o.object_class);
    r.motion = to_string(o.motion);
    r.size = o.size;
    for (const RigidTransform& T : o.object_to_world) r.poses.push_back((c0_from_world * T).matrix());
    io::write_poses(layout.object_poses_path(name, o.id), r.poses);
    records.push_back(r);
  }
  io::write_object_records(layout.objects_info_path(name), records);
}

/// A whole dataset: num_scenes scenes drawn from `scene` with seeds scene_seed(seed, i).
struct DatasetConfig {
  SceneConfig scene;           ///< size, frames, objects per scene (its seed is ignored)
  Index num_scenes = 1;
  Index num_val_scenes = -1;   ///< the last ones go to val.txt; -1: a fifth (at least 1 when >= 2 scenes)
  std::uint64_t seed = 0;
  SceneWriteOptions write;
};

/// "synth_0000", ...
inline std::string synthetic_scene_name(Index i) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "synth_%04lld", static_cast<long long>(i));
  return buf;
}

/// Called after each frame: (scene index, frames done, frames total).
using DatasetProgress = std::function<void(Index, Index, Index)>;

/// Writes the dataset under `root` (created if needed), train.txt and val.txt included; returns
/// the scene names.
inline std::vector<std::string> write_dataset(const std::string& root, const DatasetConfig& config,
                                              const DatasetProgress& progress = {}) {
  const char* fn = "write_dataset";
  if (config.num_scenes < 1)
    insta_dm::detail::fail(fn, "argument 'config.num_scenes' must be >= 1, got " + std::to_string(config.num_scenes));
  if (config.num_val_scenes < -1 || config.num_val_scenes > config.num_scenes)
    insta_dm::detail::fail(fn, "argument 'config.num_val_scenes' must be -1 (automatic) or in [0, num_scenes = " +
                                   std::to_string(config.num_scenes) + "], got " + std::to_string(config.num_val_scenes));
  detail::check_config(config.scene);
  const io::KittiVisLayout layout(root);
  const Index n_val =
      config.num_val_scenes >= 0 ? config.num_val_scenes : (config.num_scenes >= 2 ? std::max<Index>(1, config.num_scenes / 5) : 0);
  std::vector<std::string> names, train, val;
  for (Index i = 0; i < config.num_scenes; ++i) {
    SceneConfig sc = config.scene;
    sc.seed = scene_seed(config.seed, i);
    const Scene scene = make_scene(sc);
    const std::string name = synthetic_scene_name(i);
    FrameProgress fp;
    if (progress) fp = [&](Index done, Index total) { progress(i, done, total); };
    write_scene(layout, name, scene, config.write, fp);
    names.push_back(name);
    (i >= config.num_scenes - n_val ? val : train).push_back(name);
  }
  std::filesystem::create_directories(root);
  io::write_scene_list(layout.split_path("train"), train);
  io::write_scene_list(layout.split_path("val"), val);
  return names;
}

}  // namespace insta_dm::synthetic
