// insta_dm_annotate: the paper's auto-annotation (§4.2): per-frame instance masks of a video (a
// segmenter's output, no identities) + optical flow -> tracked instances, written as a KITTI-VIS
// scene the training reads (docs/dataset_layout.md, "Annotating your own video") and as KITTI
// MOTS text.
//
//   insta_dm_annotate --masks seg/0001 --flow-f flow_f/0001 --flow-b flow_b/0001
//       --images frames/0001 --intrinsics cam.txt --output KITTI_VIS --scene 0001
//
// Exit status: 0 success, 2 bad command line or input files, 1 anything else.
#include <chrono>
#include <cstdio>
#include <exception>
#include <fstream>
#include <numeric>
#include <set>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <insta_dm/io/flo.hpp>
#include <insta_dm/io/kitti_vis.hpp>
#include <insta_dm/io/mots.hpp>
#include <insta_dm/io/mots_png.hpp>
#include <insta_dm/io/image.hpp>
#include <insta_dm/tracking/tracker.hpp>

#include "common.hpp"
#include "dis_flow.hpp"

namespace {

using namespace insta_dm;
namespace fs = std::filesystem;

struct Cli {
  std::string masks, flow_f, flow_b, images, intrinsics, output, scene, split = "train", mots_out, preview, png_dir;
  std::string match = "greedy", channels = "track";
  bool npy_no_channel0 = false, no_consistency = false, quiet = false, no_copy_flow = false;
  int default_class = 1;
  double tau = 0.5;
  Index min_pixels = 1, max_instances = 0, preview_rows = 6;
};

[[noreturn]] void bad(const std::string& what) { throw std::invalid_argument(what); }

void add_to_split(const io::KittiVisLayout& layout, const std::string& split, const std::string& scene) {
  const std::string path = layout.split_path(split);
  std::vector<std::string> names;
  if (fs::is_regular_file(path)) names = io::read_scene_list(path);
  if (std::find(names.begin(), names.end(), scene) == names.end()) names.push_back(scene);
  io::write_scene_list(path, names);
}

int run(const Cli& c) {
  const auto t0 = std::chrono::steady_clock::now();
  tracking::TrackerOptions opt;
  opt.tau = c.tau;
  opt.rule = tracking::match_rule_from_string(c.match);
  opt.use_consistency = !c.no_consistency;
  opt.min_mask_pixels = c.min_pixels;
  opt.max_instances = c.max_instances;
  tracking::Tracker tracker(opt);  // checks the options first

  std::vector<std::string> images;
  if (!c.images.empty()) images = annotate::sorted_files(c.images, {".png", ".jpg", ".jpeg"});
  const annotate::MaskSource source(c.masks, !c.npy_no_channel0, c.default_class, static_cast<Index>(images.size()));
  const Index F = source.num_frames(), H = source.height(), W = source.width();
  if (!images.empty() && static_cast<Index>(images.size()) != F)
    bad("--images '" + c.images + "' holds " + std::to_string(images.size()) + " images, --masks has " + std::to_string(F) + " frames");
  std::vector<std::string> flow_f, flow_b;
  const bool own_flow = c.flow_f.empty() && c.flow_b.empty();
  if (own_flow) {
    if (images.empty()) bad("give the flows (--flow-f and --flow-b, .flo) or the frames (--images) to compute them");
    if (!annotate::dis_flow_available())
      bad("this build has no OpenCV to compute the flow: give --flow-f and --flow-b (.flo files)");
  } else {
    if (c.flow_f.empty() || c.flow_b.empty()) bad("--flow-f and --flow-b go together");
    flow_f = annotate::sorted_files(c.flow_f, {".flo"});
    flow_b = annotate::sorted_files(c.flow_b, {".flo"});
    if (static_cast<Index>(flow_f.size()) != F - 1 || static_cast<Index>(flow_b.size()) != F - 1)
      bad("expected " + std::to_string(F - 1) + " .flo files in each of --flow-f and --flow-b for " + std::to_string(F) +
          " frames, got " + std::to_string(flow_f.size()) + " and " + std::to_string(flow_b.size()));
  }
  const std::string scene = c.scene.empty() ? fs::path(c.masks).stem().string() : c.scene;
  if (scene.empty() || scene.find_first_of("/\\ ") != std::string::npos) bad("--scene must be a folder name, got '" + scene + "'");
  const io::KittiVisLayout layout(c.output);
  for (const char* k : {"segmentation", "flow_f", "flow_b"}) fs::create_directories(layout.dir(k, scene));

  // Track frame by frame, writing as we go: segmentation (channel k = track k, so frame t's stack
  // has as many channels as tracks so far; or the frame's tracked masks in id order), flows.
  const auto read_flow = [&](const std::string& path) {
    Tensor<float, 3> fl = io::read_flo(path);
    if (fl.shape()[1] != H || fl.shape()[2] != W)
      throw io::FormatError("flo file '" + path + "': " + std::to_string(fl.shape()[2]) + " x " + std::to_string(fl.shape()[1]) +
                            ", the masks are " + std::to_string(W) + " x " + std::to_string(H));
    return fl;
  };
  const std::vector<Index> shown = annotate::preview_frames(F, c.preview_rows);
  std::vector<tracking::InstanceFrame> preview_frames;
  std::vector<std::string> preview_images;
  std::vector<io::MotsObject> mots;
  annotate::Progress progress("tracking " + scene, F, c.quiet);
  Tensor<float, 3> prev_img;
  Index masks_in = 0, masks_kept = 0;
  for (Index t = 0; t < F; ++t) {
    tracking::InstanceFrame fr = source.frame(t);
    masks_in += fr.masks.shape()[0];
    if (t > 0) {
      Tensor<float, 3> fb, ff;
      if (own_flow) {
        const Tensor<float, 3> img = io::read_image(images[static_cast<std::size_t>(t)]);
        ff = annotate::dis_flow(prev_img, img);
        fb = annotate::dis_flow(img, prev_img);
        prev_img = img;
      } else {
        ff = read_flow(flow_f[static_cast<std::size_t>(t - 1)]);
        fb = read_flow(flow_b[static_cast<std::size_t>(t - 1)]);
      }
      if (own_flow || !c.no_copy_flow) {
        io::write_flo(layout.flow_forward_path(scene, t - 1), ff);
        io::write_flo(layout.flow_backward_path(scene, t - 1), fb);
      }
      fr.track_ids = tracker.add_frame(fr.masks, &fb, &ff, fr.class_ids);
    } else {
      if (own_flow) prev_img = io::read_image(images[0]);
      fr.track_ids = tracker.add_frame(fr.masks, nullptr, nullptr, fr.class_ids);
    }
    const Index T = static_cast<Index>(tracker.tracks().size());
    if (c.channels == "track" && T > 254)
      bad("frame " + std::to_string(t) + ": more than 254 tracks, the channels of --channels track; use --channels frame");
    std::vector<std::pair<int, Index>> order;
    for (Index k = 0; k < fr.masks.shape()[0]; ++k)
      if (fr.track_ids[static_cast<std::size_t>(k)] > 0) order.push_back({fr.track_ids[static_cast<std::size_t>(k)], k});
    std::sort(order.begin(), order.end());
    masks_kept += static_cast<Index>(order.size());
    Tensor<float, 3> out({c.channels == "track" ? T : static_cast<Index>(order.size()), H, W});
    for (std::size_t i = 0; i < order.size(); ++i) {
      const Index ch = c.channels == "track" ? order[i].first - 1 : static_cast<Index>(i);
      std::copy(fr.masks.data() + order[i].second * H * W, fr.masks.data() + (order[i].second + 1) * H * W,
                out.data() + ch * H * W);
    }
    io::write_mask_stack(layout.segmentation_path(scene, t), out, io::MaskStackLayout::with_channel0);
    annotate::append_mots_objects(fr, t, mots);
    if (!c.png_dir.empty()) {
      std::vector<int> values;
      for (std::size_t i = 0; i < order.size(); ++i) {
        if (order[i].first > 999) bad("--png-dir: track " + std::to_string(order[i].first) + " does not fit class * 1000 + id");
        values.push_back(fr.class_ids[static_cast<std::size_t>(order[i].second)] * 1000 + order[i].first);
      }
      Tensor<float, 3> tracked({static_cast<Index>(order.size()), H, W});
      for (std::size_t i = 0; i < order.size(); ++i)
        std::copy(fr.masks.data() + order[i].second * H * W, fr.masks.data() + (order[i].second + 1) * H * W,
                  tracked.data() + static_cast<Index>(i) * H * W);
      char name[32];
      std::snprintf(name, sizeof name, "%06lld.png", static_cast<long long>(t));
      fs::create_directories(c.png_dir);
      io::write_instance_png((fs::path(c.png_dir) / name).string(), tracked, values);
    }
    if (std::find(shown.begin(), shown.end(), t) != shown.end()) {
      preview_images.push_back(images.empty() ? std::string() : images[static_cast<std::size_t>(t)]);
      preview_frames.push_back(std::move(fr));
    }
    progress.update(t + 1);
  }
  const auto& tracks = tracker.tracks();
  const Index T = static_cast<Index>(tracks.size());
  const std::string mots_path = c.mots_out.empty() ? (fs::path(c.output) / "mots" / (scene + ".txt")).string() : c.mots_out;
  if (fs::path(mots_path).has_parent_path()) fs::create_directories(fs::path(mots_path).parent_path());
  io::write_mots_text(mots_path, mots);
  if (!images.empty()) {
    fs::create_directories(layout.dir("image", scene));
    for (Index t = 0; t < F; ++t) {
      std::string ext = fs::path(images[static_cast<std::size_t>(t)]).extension().string();
      std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
      fs::copy_file(images[static_cast<std::size_t>(t)], fs::path(layout.dir("image", scene)) / (io::KittiVisLayout::frame_name(t) + ext),
                    fs::copy_options::overwrite_existing);
    }
  }
  if (!c.intrinsics.empty()) io::write_intrinsics(layout.intrinsics_path(scene), io::read_intrinsics(c.intrinsics));
  add_to_split(layout, c.split, scene);
  const std::string preview_path = c.preview.empty() ? (fs::path(c.output) / "preview" / (scene + ".png")).string() : c.preview;
  if (fs::path(preview_path).has_parent_path()) fs::create_directories(fs::path(preview_path).parent_path());
  io::write_image(preview_path, annotate::preview(preview_frames, preview_images));

  // Summary.
  std::vector<Index> len;
  for (const auto& tr : tracks) len.push_back(tr.length());
  std::sort(len.begin(), len.end());
  const Index usable = static_cast<Index>(std::count_if(len.begin(), len.end(), [](Index l) { return l >= 3; }));
  std::map<int, Index> per_class;
  for (const auto& tr : tracks) ++per_class[tr.class_id];
  std::printf("scene %s: %lld frames of %lld x %lld, %lld masks (%lld tracked, %lld dropped by size/count)\n", scene.c_str(),
              static_cast<long long>(F), static_cast<long long>(W), static_cast<long long>(H), static_cast<long long>(masks_in),
              static_cast<long long>(masks_kept), static_cast<long long>(masks_in - masks_kept));
  std::printf("tracks: %lld", static_cast<long long>(T));
  for (const auto& [cls, n] : per_class) std::printf(" (class %d: %lld)", cls, static_cast<long long>(n));
  if (T > 0)
    std::printf(", length min %lld / median %lld / max %lld frames, %lld spanning >= 3 frames (usable for training)\n",
                static_cast<long long>(len.front()), static_cast<long long>(len[len.size() / 2]),
                static_cast<long long>(len.back()), static_cast<long long>(usable));
  else
    std::printf("\n");
  std::printf("flow: %s; matching: %s, tau %.2f%s\n", own_flow ? "OpenCV DIS (written to flow_f/, flow_b/)" : "given .flo files",
              tracking::to_string(opt.rule), opt.tau, opt.use_consistency ? ", UnFlow consistency" : "");
  std::printf("wrote %s (segmentation/%s, %s.txt), %s, %s in %.1f s\n", c.output.c_str(), scene.c_str(), c.split.c_str(),
              mots_path.c_str(), preview_path.c_str(), std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  if (images.empty() || c.intrinsics.empty())
    std::printf("note: without --images and --intrinsics the scene has no image/%s/ frames or cam.txt, which training needs\n",
                scene.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Cli c;
  CLI::App app{"insta_dm_annotate: per-frame instance masks + optical flow -> a tracked video instance segmentation "
               "(the paper's auto-annotation, §4.2), written in the KITTI-VIS layout and as KITTI MOTS text"};
  app.add_option("--masks", c.masks, "per-frame masks: a folder of .npy stacks or of 16-bit instance-id PNGs (sorted), "
                                     "or a KITTI MOTS .txt file")->required();
  app.add_flag("--npy-no-channel0", c.npy_no_channel0, ".npy stacks are (N, H, W) (default: (N+1, H, W), channel 0 skipped)");
  app.add_option("--class", c.default_class, "MOTS class of .npy masks (1 car, 2 pedestrian)")->capture_default_str();
  app.add_option("--flow-f", c.flow_f, "folder of F-1 .flo files, frame i -> i+1 (sorted)");
  app.add_option("--flow-b", c.flow_b, "folder of F-1 .flo files, frame i+1 -> i (sorted)");
  app.add_flag("--no-copy-flow", c.no_copy_flow, "do not copy the given flows into the output");
  app.add_option("--images", c.images, "folder of the F frames (.png/.jpg): copied to image/SCENE; the flow is computed "
                                       "from them (OpenCV DIS) when no .flo is given");
  app.add_option("--intrinsics", c.intrinsics, "cam.txt (3 x 3) of the frames, copied to image/SCENE/cam.txt");
  app.add_option("--output", c.output, "KITTI-VIS root to write into")->required();
  app.add_option("--scene", c.scene, "scene name (default: the name of --masks)");
  app.add_option("--split", c.split, "split list the scene is added to")->check(CLI::IsMember({"train", "val"}))->capture_default_str();
  app.add_option("--tau", c.tau, "IoU threshold: tracked when IoU > tau")->capture_default_str();
  app.add_option("--match", c.match, "greedy (the paper's) or hungarian")->check(CLI::IsMember({"greedy", "hungarian"}))->capture_default_str();
  app.add_flag("--no-consistency", c.no_consistency, "count all pixels, not only the flow-consistent ones (UnFlow)");
  app.add_option("--min-pixels", c.min_pixels, "drop masks smaller than this")->capture_default_str();
  app.add_option("--max-instances", c.max_instances, "keep at most this many masks per frame, the largest (0: all)")->capture_default_str();
  app.add_option("--channels", c.channels, "segmentation channels: 'track' (channel k = track k in every frame) or "
                                          "'frame' (the frame's tracked masks in id order)")
      ->check(CLI::IsMember({"track", "frame"}))
      ->capture_default_str();
  app.add_option("--mots-out", c.mots_out, "KITTI MOTS text to write (default OUTPUT/mots/SCENE.txt)");
  app.add_option("--preview", c.preview, "preview PNG (default OUTPUT/preview/SCENE.png)");
  app.add_option("--png-dir", c.png_dir, "also write KITTI MOTS instance PNGs (16-bit, class * 1000 + track id) here");
  app.add_option("--preview-rows", c.preview_rows, "frames in the preview")->capture_default_str();
  app.add_flag("--quiet", c.quiet, "no progress bar");
  CLI11_PARSE(app, argc, argv);
  try {
    return run(c);
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "insta_dm_annotate: error: %s\n", e.what());
    return 2;
  } catch (const insta_dm::io::FormatError& e) {
    std::fprintf(stderr, "insta_dm_annotate: error: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "insta_dm_annotate: error: %s\n", e.what());
    return 1;
  }
}
