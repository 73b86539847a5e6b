// insta_dm_annotate_benchmark: the auto-annotation on synthetic scenes, whose true tracks are
// known: the simulated segmenter (synthetic/segmenter.hpp) at several error levels, the exact
// flow (and OpenCV's DIS flow where this build has it), the tracker, and the MOTS measures.
//
//   insta_dm_annotate_benchmark --scenes 4 --frames 20 --size 416x128 --levels 0,0.25,0.5,1
//   insta_dm_annotate_benchmark --write DIR   # a KITTI-VIS dataset + the segmenter's masks
//                                             # (segmenter/SCENE/*.npy, (N, H, W)) + the true
//                                             # tracks (mots_gt/SCENE.txt), for the CLI tools
//
// Ground-truth masks smaller than --gt-min-pixels are ignore regions (class 10), as KITTI MOTS
// leaves objects too small to annotate out; the tracker drops masks below the same size.
#include <chrono>
#include <cstdio>
#include <exception>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <insta_dm/io/mots.hpp>
#include <insta_dm/io/image.hpp>
#include <insta_dm/synthetic/dataset.hpp>
#include <insta_dm/synthetic/segmenter.hpp>
#include <insta_dm/tracking/mots_metrics.hpp>
#include <insta_dm/tracking/tracker.hpp>

#include "common.hpp"
#include "dis_flow.hpp"

namespace {

using namespace insta_dm;
namespace fs = std::filesystem;

struct RenderedScene {
  std::uint64_t seed = 0;
  synthetic::Scene scene;
  std::vector<tracking::InstanceFrame> gt;
  std::vector<Tensor<std::int32_t, 2>> ids;
  std::vector<Tensor<float, 3>> images, flow_f, flow_b, dis_f, dis_b;
};

RenderedScene render(const synthetic::SceneConfig& sc, Index gt_min_pixels, bool dis) {
  RenderedScene r;
  r.seed = sc.seed;
  r.scene = synthetic::make_scene(sc);
  const Index F = r.scene.num_frames(), N = r.scene.num_objects();
  for (Index t = 0; t < F; ++t) {
    synthetic::Frame f = synthetic::render_frame(r.scene, t);
    tracking::InstanceFrame g;
    g.masks = synthetic::instance_masks(f.instance_ids, N);
    const std::vector<Index> area = tracking::mask_areas(g.masks);
    for (const auto& o : r.scene.objects) {
      g.track_ids.push_back(o.id);
      g.class_ids.push_back(area[static_cast<std::size_t>(o.id - 1)] < gt_min_pixels ? io::kMotsIgnoreClass
                                                                                      : synthetic::mots_class(o.object_class));
    }
    r.gt.push_back(std::move(g));
    r.ids.push_back(std::move(f.instance_ids));
    r.images.push_back(std::move(f.image));
    if (t + 1 < F) {
      r.flow_f.push_back(synthetic::render_flow(r.scene, t, t + 1).flow);
      r.flow_b.push_back(synthetic::render_flow(r.scene, t + 1, t).flow);
    }
  }
  if (dis)
    for (Index t = 0; t + 1 < F; ++t) {
      r.dis_f.push_back(annotate::dis_flow(r.images[static_cast<std::size_t>(t)], r.images[static_cast<std::size_t>(t + 1)]));
      r.dis_b.push_back(annotate::dis_flow(r.images[static_cast<std::size_t>(t + 1)], r.images[static_cast<std::size_t>(t)]));
    }
  return r;
}

std::vector<synthetic::SegmentedFrame> segment(const RenderedScene& r, const synthetic::SegmenterErrors& e, std::uint64_t seed) {
  std::vector<synthetic::SegmentedFrame> out;
  for (std::size_t t = 0; t < r.ids.size(); ++t)
    out.push_back(synthetic::segment_frame(r.scene, r.ids[t], e, synthetic::hash_combine(seed, t)));
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  Index scenes = 4, frames = 20, objects = 6, gt_min = 50;
  std::string size = "416x128", write;
  std::vector<double> levels{0, 0.25, 0.5, 1};
  std::uint64_t seed = 0;
  bool no_dis = false;
  CLI::App app{"insta_dm_annotate_benchmark: the auto-annotation on synthetic scenes against their true tracks"};
  app.add_option("--scenes", scenes, "scenes")->capture_default_str();
  app.add_option("--frames", frames, "frames per scene")->capture_default_str();
  app.add_option("--objects", objects, "objects per scene")->capture_default_str();
  app.add_option("--size", size, "WxH")->capture_default_str();
  app.add_option("--seed", seed, "seed")->capture_default_str();
  app.add_option("--levels", levels, "segmenter error levels (SegmenterErrors::at_level)")->delimiter(',');
  app.add_option("--gt-min-pixels", gt_min, "smaller ground-truth masks are ignore regions")->capture_default_str();
  app.add_flag("--no-dis", no_dis, "do not run the OpenCV DIS flow even where available");
  app.add_option("--write", write, "write a dataset for the CLI tools instead (level: the first of --levels)");
  CLI11_PARSE(app, argc, argv);
  try {
    Index W = 0, H = 0;
    if (std::sscanf(size.c_str(), "%lldx%lld", reinterpret_cast<long long*>(&W), reinterpret_cast<long long*>(&H)) != 2)
      throw std::invalid_argument("--size must be WxH, got '" + size + "'");
    if (levels.empty()) throw std::invalid_argument("--levels: give at least one");
    synthetic::SceneConfig sc;
    sc.width = W;
    sc.height = H;
    sc.num_frames = frames;
    sc.num_objects = objects;
    if (!write.empty()) {
      synthetic::DatasetConfig dc;
      dc.scene = sc;
      dc.num_scenes = scenes;
      dc.seed = seed;
      const auto names = synthetic::write_dataset(write, dc);
      const io::KittiVisLayout layout(write);
      for (Index i = 0; i < scenes; ++i) {
        sc.seed = synthetic::scene_seed(seed, i);
        const RenderedScene r = render(sc, gt_min, false);
        const auto seg = segment(r, synthetic::SegmenterErrors::at_level(levels[0]), sc.seed);
        const std::string name = names[static_cast<std::size_t>(i)];
        fs::create_directories(fs::path(write) / "segmenter" / name);
        for (std::size_t t = 0; t < seg.size(); ++t)
          io::write_mask_stack((fs::path(write) / "segmenter" / name / (io::KittiVisLayout::frame_name(static_cast<Index>(t)) + ".npy")).string(),
                               seg[t].masks, io::MaskStackLayout::instances);
        fs::create_directories(fs::path(write) / "mots_gt");
        io::write_mots_text((fs::path(write) / "mots_gt" / (name + ".txt")).string(), annotate::to_mots_objects(r.gt));
      }
      std::printf("%s\n", write.c_str());
      return 0;
    }
    const bool dis = !no_dis && annotate::dis_flow_available();
    const auto t0 = std::chrono::steady_clock::now();
    std::vector<RenderedScene> rs;
    for (Index i = 0; i < scenes; ++i) {
      sc.seed = synthetic::scene_seed(seed, i);
      rs.push_back(render(sc, gt_min, dis));
    }
    std::printf("%lld scenes x %lld frames, %lldx%lld, %lld objects each, seed %llu; ground truth below %lld pixels ignored\n",
                static_cast<long long>(scenes), static_cast<long long>(frames), static_cast<long long>(W),
                static_cast<long long>(H), static_cast<long long>(objects), static_cast<unsigned long long>(seed),
                static_cast<long long>(gt_min));
    std::printf("%-6s %-5s %7s %7s %7s %5s %6s %5s %5s %6s | %12s\n", "level", "flow", "sMOTSA", "MOTSA", "MOTSP", "IDS", "TP",
                "FP", "FN", "tracks", "sMOTSA(IDS0)");
    for (std::size_t li = 0; li < levels.size(); ++li) {
      const synthetic::SegmenterErrors e = synthetic::SegmenterErrors::at_level(levels[li]);
      for (int flow_kind = 0; flow_kind < (dis ? 2 : 1); ++flow_kind) {
        tracking::MotsCounts all;
        Index tracks = 0;
        for (const RenderedScene& r : rs) {
          const auto seg = segment(r, e, synthetic::hash_combine(r.seed, li));
          tracking::TrackerOptions to;
          to.min_mask_pixels = gt_min;
          std::vector<Tensor<float, 3>> masks;
          std::vector<std::vector<int>> cls;
          for (const auto& s : seg) {
            masks.push_back(s.masks);
            cls.push_back(s.class_ids);
          }
          const auto tr = tracking::track_sequence(masks, flow_kind ? r.dis_f : r.flow_f, flow_kind ? r.dis_b : r.flow_b, to, cls);
          std::vector<tracking::InstanceFrame> hyp;
          for (std::size_t t = 0; t < seg.size(); ++t) hyp.push_back({seg[t].masks, tr.ids[t], seg[t].class_ids});
          for (const auto& [c, cnt] : tracking::evaluate_mots(r.gt, hyp)) all += cnt;
          tracks += static_cast<Index>(tr.tracks.size());
        }
        std::printf("%-6.2f %-5s %7.1f %7.1f %7.1f %5lld %6lld %5lld %5lld %6lld | %12.1f\n", levels[li], flow_kind ? "DIS" : "exact",
                    100 * all.smotsa(), 100 * all.motsa(), 100 * all.motsp(), static_cast<long long>(all.ids),
                    static_cast<long long>(all.tp), static_cast<long long>(all.fp), static_cast<long long>(all.fn),
                    static_cast<long long>(tracks), 100 * all.smotsa(false));
      }
    }
    std::printf("(all classes; sMOTSA and MOTSA count IDS, sMOTSA(IDS0) is the paper's variant)\n%.1f s\n",
                std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "insta_dm_annotate_benchmark: error: %s\n", e.what());
    return 2;
  }
}
