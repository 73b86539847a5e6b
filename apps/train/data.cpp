// apps/train/data.cpp: see data.hpp.
#include "data.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <sstream>
#include <stdexcept>

#include <unistd.h>

#include <insta_dm/camera.hpp>
#include <insta_dm/instance_wise_synthesis.hpp>
#include <insta_dm/resize.hpp>
#include <insta_dm/synthetic/dataset.hpp>
#include <insta_dm/tracking/association.hpp>

namespace insta_dm::train {

namespace fs = std::filesystem;

// ------------------------------------------------------------------------------------------------
// Image helpers

Tensor<float, 3> resize_picture(const Tensor<float, 3>& image, Index h, Index w) {
  const bool shrinks = h < image.shape()[1] || w < image.shape()[2];
  return resize_image(image, h, w, shrinks ? ResizeFilter::area : ResizeFilter::bilinear);
}

// ------------------------------------------------------------------------------------------------
// Association: the library's (insta_dm/tracking/), the same code as insta_dm_annotate.

Tensor<float, 2> flow_consistency_mask(const Tensor<float, 3>& flow_tr, const Tensor<float, 3>& flow_rt) {
  return tracking::flow_consistency(flow_tr, flow_rt);
}

std::vector<int> match_instances(const Tensor<float, 3>& target_masks, const Tensor<float, 3>& reference_masks,
                                 const Tensor<float, 3>& flow_tr, const Tensor<float, 2>& consistent, double tau) {
  return tracking::match_iou(tracking::carried_iou(target_masks, reference_masks, flow_tr, consistent), tau,
                             tracking::MatchRule::greedy);
}

namespace {

std::vector<double> mask_areas(const Tensor<float, 3>& m) {
  const std::vector<Index> a = tracking::mask_areas(m);
  return std::vector<double>(a.begin(), a.end());
}

Association sorted_association(const std::vector<std::array<int, 3>>& kept, const std::vector<double>& area,
                               std::int64_t max_instances) {
  if (max_instances < 0) throw std::invalid_argument("associate: max_instances must be >= 0, got " + std::to_string(max_instances));
  std::vector<std::array<int, 3>> order = kept;
  std::stable_sort(order.begin(), order.end(), [&](const std::array<int, 3>& a, const std::array<int, 3>& b) {
    return area[static_cast<std::size_t>(a[1])] > area[static_cast<std::size_t>(b[1])];
  });
  if (static_cast<std::int64_t>(order.size()) > max_instances) order.resize(static_cast<std::size_t>(max_instances));
  Association as;
  for (const auto& o : order)
    for (int f = 0; f < 3; ++f) as.channel[static_cast<std::size_t>(f)].push_back(o[static_cast<std::size_t>(f)]);
  return as;
}

}  // namespace

Association associate(const Tensor<float, 3>& target_masks, const std::vector<int>& match_prev,
                      const std::vector<int>& match_next, std::int64_t max_instances) {
  const Index N = target_masks.shape()[0];
  if (static_cast<Index>(match_prev.size()) != N || static_cast<Index>(match_next.size()) != N)
    throw std::invalid_argument("associate: one match per target instance expected (" + std::to_string(N) + ")");
  const std::vector<double> area = mask_areas(target_masks);
  std::vector<std::array<int, 3>> kept;
  for (Index i = 0; i < N; ++i) {
    const int a = match_prev[static_cast<std::size_t>(i)], b = match_next[static_cast<std::size_t>(i)];
    if (a >= 0 && b >= 0 && area[static_cast<std::size_t>(i)] > 0) kept.push_back({a, static_cast<int>(i), b});
  }
  return sorted_association(kept, area, max_instances);
}

Association associate_by_ids(const std::array<const Tensor<float, 3>*, 3>& masks, std::int64_t max_instances) {
  std::array<std::vector<double>, 3> area;
  Index N = masks[1]->shape()[0];
  for (int f = 0; f < 3; ++f) {
    area[static_cast<std::size_t>(f)] = mask_areas(*masks[static_cast<std::size_t>(f)]);
    N = std::min(N, masks[static_cast<std::size_t>(f)]->shape()[0]);
  }
  std::vector<std::array<int, 3>> kept;
  for (Index k = 0; k < N; ++k) {
    bool all = true;
    for (int f = 0; f < 3; ++f) all = all && area[static_cast<std::size_t>(f)][static_cast<std::size_t>(k)] > 0;
    if (all) kept.push_back({static_cast<int>(k), static_cast<int>(k), static_cast<int>(k)});
  }
  return sorted_association(kept, area[1], max_instances);
}

// ------------------------------------------------------------------------------------------------
// The synthetic dataset cache

/// Part of the cache folder's name: bumped whenever the generator's output changes, so that a cache
/// of an older generator is never read as the current dataset. 2: asphalt cells 2 m along the road
/// (were 10 m).
constexpr int kSyntheticVersion = 2;

std::string synthetic_dataset_path(const DataConfig& c) {
  std::string cache = c.cache;
  if (cache.empty()) {
    const char* xdg = std::getenv("XDG_CACHE_HOME");
    const char* home = std::getenv("HOME");
    if (xdg && *xdg)
      cache = (fs::path(xdg) / "insta_dm").string();
    else if (home && *home)
      cache = (fs::path(home) / ".cache" / "insta_dm").string();
    else
      cache = ".cache/insta_dm";
  }
  char name[160];
  std::snprintf(name, sizeof name, "synth%d-%lldx%lld-s%lld-f%lld-o%lld-seed%llu", kSyntheticVersion,
                static_cast<long long>(c.width), static_cast<long long>(c.height), static_cast<long long>(c.synthetic_scenes),
                static_cast<long long>(c.synthetic_frames), static_cast<long long>(c.synthetic_objects),
                static_cast<unsigned long long>(c.synthetic_seed));
  std::string n = name;
  if (c.synthetic_supersampling != 1) n += "-aa" + std::to_string(c.synthetic_supersampling);
  return (fs::path(cache) / n).string();
}

std::string ensure_synthetic_dataset(const DataConfig& c) {
  const std::string root = synthetic_dataset_path(c);
  if (fs::exists(fs::path(root) / "complete")) return root;
  if (c.synthetic_scenes < 2)
    throw std::invalid_argument("synthetic dataset: need at least 2 scenes (one for training, one held out), got " +
                                std::to_string(c.synthetic_scenes));
  if (c.synthetic_frames < 3)
    throw std::invalid_argument("synthetic dataset: need at least 3 frames per scene, got " +
                                std::to_string(c.synthetic_frames));
  synthetic::DatasetConfig dc;
  dc.scene.width = c.width;
  dc.scene.height = c.height;
  dc.scene.num_frames = c.synthetic_frames;
  dc.scene.num_objects = c.synthetic_objects;
  dc.num_scenes = c.synthetic_scenes;
  dc.seed = c.synthetic_seed;
  if (c.synthetic_supersampling < 1 || c.synthetic_supersampling > 8)
    throw std::invalid_argument("synthetic supersampling must be in [1, 8], got " + std::to_string(c.synthetic_supersampling));
  dc.write.render.supersampling = c.synthetic_supersampling;
  const std::string tmp = root + ".tmp-" + std::to_string(::getpid());
  fs::remove_all(tmp);
  fs::create_directories(tmp);
  const auto t0 = std::chrono::steady_clock::now();
  if (c.verbose)
    std::fprintf(stderr, "== generating the synthetic dataset (%lld scenes x %lld frames, %lldx%lld) into %s\n",
                 static_cast<long long>(c.synthetic_scenes), static_cast<long long>(c.synthetic_frames),
                 static_cast<long long>(c.width), static_cast<long long>(c.height), root.c_str());
  const bool tty = isatty(2) != 0;
  synthetic::write_dataset(tmp, dc, [&](Index scene, Index done, Index total) {
    if (!c.verbose) return;
    if (tty)
      std::fprintf(stderr, "\r   scene %lld/%lld frame %lld/%lld   ", static_cast<long long>(scene + 1),
                   static_cast<long long>(c.synthetic_scenes), static_cast<long long>(done), static_cast<long long>(total));
    else if (done == total)
      std::fprintf(stderr, "   scene %lld/%lld done\n", static_cast<long long>(scene + 1),
                   static_cast<long long>(c.synthetic_scenes));
  });
  { std::FILE* f = std::fopen((fs::path(tmp) / "complete").string().c_str(), "w"); if (f) std::fclose(f); }
  std::error_code ec;
  fs::rename(tmp, root, ec);
  if (ec) {  // another process finished first
    fs::remove_all(tmp);
    if (!fs::exists(fs::path(root) / "complete"))
      throw std::runtime_error("cannot move the synthetic dataset into place at '" + root + "': " + ec.message());
  }
  if (c.verbose)
    std::fprintf(stderr, "%s   done in %.1f s\n", tty ? "\n" : "",
                 std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  return root;
}

// ------------------------------------------------------------------------------------------------
// Dataset

struct Dataset::Frame {
  Tensor<float, 3> image;  // (3, H, W) at the network size
  Tensor<float, 3> masks;  // (N, H0, W0) native
  Tensor<float, 3> depth;  // (1, H, W) ground truth at the network size, or (0, H, W) without
  Eigen::Matrix3d K;       // of the network size
  std::size_t bytes() const {
    return sizeof(float) * static_cast<std::size_t>(image.numel() + masks.numel() + depth.numel());
  }
};

namespace {

std::vector<io::KittiVisScene> read_split(const io::KittiVisLayout& layout, const std::string& split, bool required) {
  const std::string path = layout.split_path(split);
  if (!fs::is_regular_file(path)) {
    if (required)
      throw std::invalid_argument("data folder '" + layout.root + "': no " + split +
                                  ".txt (expected the KITTI-VIS layout, docs/dataset_layout.md)");
    return {};
  }
  std::vector<io::KittiVisScene> out;
  for (const std::string& name : io::read_scene_list(path)) {
    try {
      out.push_back(io::read_kitti_vis_scene(layout, name));
    } catch (const std::exception& e) {
      throw std::invalid_argument("data folder '" + layout.root + "', scene '" + name + "' of " + split + ".txt: " + e.what());
    }
  }
  return out;
}

}  // namespace

Dataset::Dataset(const DataConfig& config, bool need_instances) : config_(config), instances_(need_instances) {
  if (config.width < 16 || config.height < 16)
    throw std::invalid_argument("image size must be at least 16 x 16, got " + std::to_string(config.width) + " x " +
                                std::to_string(config.height));
  if (config.max_instances < 0 || config.max_instances > 32)
    throw std::invalid_argument("max instances per frame (mni) must be in [0, 32], got " +
                                std::to_string(config.max_instances));
  if (config.association != "auto" && config.association != "flow" && config.association != "ids")
    throw std::invalid_argument("association must be 'auto', 'flow' or 'ids', got '" + config.association + "'");
  if (!(config.iou_threshold >= 0 && config.iou_threshold < 1))
    throw std::invalid_argument("IoU threshold must be in [0, 1), got " + std::to_string(config.iou_threshold));
  if (config.data.empty()) {
    root_ = ensure_synthetic_dataset(config);
  } else {
    root_ = config.data;
    if (!fs::is_directory(root_)) throw std::invalid_argument("--data '" + root_ + "' is not a folder");
  }
  const io::KittiVisLayout layout(root_);
  scenes_ = read_split(layout, "train", true);
  val_scenes_ = read_split(layout, "val", false);
  bool all_flows = true;
  for (const auto& s : scenes_) {
    if (s.num_frames() < 3) continue;
    if (instances_ && s.segmentations.empty())
      throw std::invalid_argument("data folder '" + root_ + "', scene '" + s.name +
                                  "': no segmentation/*.npy instance masks (needed by this variant)");
    all_flows = all_flows && !s.flows_forward.empty() && !s.flows_backward.empty();
    for (Index t = 1; t + 1 < s.num_frames(); ++t) samples_.push_back({static_cast<std::size_t>(&s - scenes_.data()), t});
  }
  if (samples_.empty())
    throw std::invalid_argument("data folder '" + root_ + "': train.txt lists no scene with 3 or more frames");
  if (config.association == "flow" && instances_ && !all_flows)
    throw std::invalid_argument("data folder '" + root_ +
                                "': association 'flow' needs flow_f/ and flow_b/ for every training scene");
  use_flow_ = config.association == "flow" || (config.association == "auto" && all_flows);
}

Dataset::~Dataset() = default;

std::string Dataset::describe() const {
  std::ostringstream os;
  Index val_frames = 0;
  for (const auto& s : val_scenes_) val_frames += s.depths.empty() ? 0 : s.num_frames();
  os << root_ << ": " << scenes_.size() << " training scenes, " << samples_.size() << " three-frame samples, "
     << val_scenes_.size() << " held-out scenes (" << val_frames << " frames with depth); association "
     << (instances_ ? (use_flow_ ? "by flow + IoU" : "by channel ids") : "none (no instances)");
  return os.str();
}

std::shared_ptr<const Dataset::Frame> Dataset::frame(std::size_t scene, Index t) const {
  const auto key = std::make_pair(scene, t);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    const auto it = frames_.find(key);
    if (it != frames_.end()) return it->second;
  }
  const io::KittiVisScene& s = scenes_[scene];
  auto f = std::make_shared<Frame>();
  const std::string& path = s.images[static_cast<std::size_t>(t)];
  Tensor<float, 3> img;
  try {
    img = io::read_image(path);
  } catch (const std::exception& e) {
    throw std::invalid_argument(e.what());
  }
  const Index H0 = img.shape()[1], W0 = img.shape()[2];
  f->image = resize_picture(img, config_.height, config_.width);
  f->K = scale_intrinsics<double>(s.K, double(config_.width) / double(W0), double(config_.height) / double(H0));
  if (instances_ && !s.segmentations.empty()) {
    io::Segmentation seg = io::read_segmentation(s.segmentations[static_cast<std::size_t>(t)]);
    if (seg.masks.shape()[1] != H0 || seg.masks.shape()[2] != W0)
      throw std::invalid_argument("'" + s.segmentations[static_cast<std::size_t>(t)] + "' has masks of " +
                                  std::to_string(seg.masks.shape()[2]) + " x " + std::to_string(seg.masks.shape()[1]) +
                                  ", but its image is " + std::to_string(W0) + " x " + std::to_string(H0));
    f->masks = std::move(seg.masks);
  } else {
    f->masks = Tensor<float, 3>({0, H0, W0});
  }
  f->depth = Tensor<float, 3>({0, config_.height, config_.width});
  if (config_.load_depth && !s.depths.empty()) {
    try {
      const Tensor<float, 2> d = io::read_npy_tensor<float, 2>(s.depths[static_cast<std::size_t>(t)]);
      Tensor<float, 3> d3({1, d.shape()[0], d.shape()[1]});
      std::copy(d.data(), d.data() + d.numel(), d3.data());
      f->depth = resize_image(d3, config_.height, config_.width, ResizeFilter::nearest);
    } catch (const std::exception& e) {
      throw std::invalid_argument(e.what());
    }
  }
  std::lock_guard<std::mutex> lock(mutex_);
  constexpr std::size_t kMaxCacheBytes = std::size_t(1) << 31;
  if (cached_bytes_ + f->bytes() <= kMaxCacheBytes) {
    cached_bytes_ += f->bytes();
    frames_[key] = f;
  }
  return f;
}

const Association& Dataset::association(std::int64_t i) const {
  if (i < 0 || i >= num_samples())
    throw std::invalid_argument("sample index " + std::to_string(i) + " out of range [0, " + std::to_string(num_samples()) + ")");
  {
    std::lock_guard<std::mutex> lock(mutex_);
    const auto it = associations_.find(i);
    if (it != associations_.end()) return it->second;
  }
  const Sample& smp = samples_[static_cast<std::size_t>(i)];
  const io::KittiVisScene& s = scenes_[smp.scene];
  Association as;
  if (instances_ && config_.max_instances > 0) {
    const auto f0 = frame(smp.scene, smp.t - 1), f1 = frame(smp.scene, smp.t), f2 = frame(smp.scene, smp.t + 1);
    if (use_flow_) {
      const std::size_t t = static_cast<std::size_t>(smp.t);
      const auto read = [](const std::string& p) {
        try {
          return io::read_flo(p);
        } catch (const std::exception& e) {
          throw std::invalid_argument(e.what());
        }
      };
      // t -> t-1 lives in flow_b/(t-1) (on frame t's pixels), t-1 -> t in flow_f/(t-1).
      const Tensor<float, 3> f_tp = read(s.flows_backward[t - 1]), f_pt = read(s.flows_forward[t - 1]);
      const Tensor<float, 3> f_tn = read(s.flows_forward[t]), f_nt = read(s.flows_backward[t]);
      const Index H0 = f1->masks.shape()[1], W0 = f1->masks.shape()[2];
      for (const auto* fl : {&f_tp, &f_pt, &f_tn, &f_nt})
        if (fl->shape()[1] != H0 || fl->shape()[2] != W0)
          throw std::invalid_argument("scene '" + s.name + "': flows of " + std::to_string(fl->shape()[2]) + " x " +
                                      std::to_string(fl->shape()[1]) + " do not match its masks of " +
                                      std::to_string(W0) + " x " + std::to_string(H0));
      const auto m_prev = match_instances(f1->masks, f0->masks, f_tp, flow_consistency_mask(f_tp, f_pt), config_.iou_threshold);
      const auto m_next = match_instances(f1->masks, f2->masks, f_tn, flow_consistency_mask(f_tn, f_nt), config_.iou_threshold);
      as = associate(f1->masks, m_prev, m_next, config_.max_instances);
    } else {
      as = associate_by_ids({&f0->masks, &f1->masks, &f2->masks}, config_.max_instances);
    }
  }
  std::lock_guard<std::mutex> lock(mutex_);
  return associations_.emplace(i, std::move(as)).first->second;
}

namespace {

/// Batch::ego_motion and object_motion of sample i (see data.hpp), before any flip.
void ground_truth_motion(const io::KittiVisScene& s, Index t, const Association& as, Index N, std::int64_t i,
                         Batch& b) {
  using synthetic::RigidTransform;
  const Index first = t - 1;
  const auto directions = SynthesisScheme::three_frame().directions;  // the objective's order
  for (int d = 0; d < 4; ++d) {
    const WarpDirection w = directions[static_cast<std::size_t>(d)];
    const Index fs = first + w.source, ft = first + w.target;
    const RigidTransform cam_s = RigidTransform::from_matrix(s.camera_poses[static_cast<std::size_t>(fs)]);
    const RigidTransform cam_t = RigidTransform::from_matrix(s.camera_poses[static_cast<std::size_t>(ft)]);
    const RigidTransform world_to_t = cam_t.inverse();
    const Eigen::Vector3d ego = (cam_s.inverse() * cam_t).t;
    for (int c = 0; c < 3; ++c) b.ego_motion[static_cast<std::size_t>(d)][static_cast<std::size_t>(i * 3 + c)] = float(ego[c]);
    for (Index k = 0; k < std::min<Index>(N, as.size()); ++k) {
      // Segmentation channel j (after channel 0) is the object with id j + 1 (kitti_vis.hpp).
      const int id = as.channel[1][static_cast<std::size_t>(k)] + 1;
      if (as.channel[0][static_cast<std::size_t>(k)] + 1 != id || as.channel[2][static_cast<std::size_t>(k)] + 1 != id) continue;
      const auto o = std::find_if(s.objects.begin(), s.objects.end(), [&](const io::ObjectRecord& r) { return r.id == id; });
      if (o == s.objects.end()) continue;
      const io::Matrix34d& obj_s = o->poses[static_cast<std::size_t>(fs)];
      const io::Matrix34d& obj_t = o->poses[static_cast<std::size_t>(ft)];
      if (!obj_s.allFinite() || !obj_t.allFinite()) continue;
      b.object_group[static_cast<std::size_t>(i * N + k)] = static_cast<std::uint8_t>(motion_group(o->motion, o->object_class));
      const Eigen::Vector3d m =
          (world_to_t * RigidTransform::from_matrix(obj_s) * RigidTransform::from_matrix(obj_t).inverse() * cam_t).t;
      for (int c = 0; c < 3; ++c)
        b.object_motion[static_cast<std::size_t>(d)][static_cast<std::size_t>((i * N + k) * 3 + c)] = float(m[c]);
    }
  }
}

}  // namespace

Batch Dataset::batch(const std::vector<std::int64_t>& samples, Rng& rng) const { return make_batch(samples, &rng, nullptr); }

Batch Dataset::batch(const std::vector<std::int64_t>& samples, std::vector<Rng>& rngs) const {
  if (rngs.size() != samples.size())
    throw std::invalid_argument("Dataset::batch: " + std::to_string(samples.size()) + " samples but " +
                                std::to_string(rngs.size()) + " random streams");
  return make_batch(samples, nullptr, &rngs);
}

Batch Dataset::make_batch(const std::vector<std::int64_t>& samples, Rng* shared, std::vector<Rng>* per_sample) const {
  Batch b;
  b.B = static_cast<std::int64_t>(samples.size());
  b.N = instances_ ? config_.max_instances : 0;
  b.H = config_.height;
  b.W = config_.width;
  const Index H = b.H, W = b.W, N = b.N, HW = H * W;
  for (int f = 0; f < 3; ++f) {
    b.image[static_cast<std::size_t>(f)].assign(static_cast<std::size_t>(b.B * 3 * HW), 0.0f);
    b.masks[static_cast<std::size_t>(f)].assign(static_cast<std::size_t>(b.B * N * HW), 0.0f);
    b.depth[static_cast<std::size_t>(f)].clear();
  }
  b.has_depth = config_.load_depth;
  b.K.assign(static_cast<std::size_t>(b.B * 9), 0.0f);
  b.has_motion = std::all_of(samples.begin(), samples.end(), [&](std::int64_t id) {
    return id >= 0 && id < num_samples() && !scenes_[samples_[static_cast<std::size_t>(id)].scene].camera_poses.empty();
  });
  for (int d = 0; d < 4 && b.has_motion; ++d) {
    b.ego_motion[static_cast<std::size_t>(d)].assign(static_cast<std::size_t>(b.B * 3), 0.0f);
    b.object_motion[static_cast<std::size_t>(d)].assign(static_cast<std::size_t>(b.B * N * 3), std::nanf(""));
  }
  b.object_group.assign(b.has_motion ? static_cast<std::size_t>(b.B * N) : 0, 0);
  for (std::int64_t i = 0; i < b.B; ++i) {
    const std::int64_t id = samples[static_cast<std::size_t>(i)];
    const Association& as = association(id);
    const Sample& smp = samples_[static_cast<std::size_t>(id)];
    Rng& rng = per_sample ? (*per_sample)[static_cast<std::size_t>(i)] : *shared;
    std::array<std::shared_ptr<const Frame>, 3> fr = {frame(smp.scene, smp.t - 1), frame(smp.scene, smp.t),
                                                      frame(smp.scene, smp.t + 1)};
    // Augmentation parameters, shared by the three frames.
    double sx = 1, sy = 1;
    Index x0 = 0, y0 = 0;
    bool flip = false;
    if (config_.augment) {
      sx = 1 + 0.15 * rng.uniform();
      sy = 1 + 0.15 * rng.uniform();
      const Index W2 = static_cast<Index>(std::lround(double(W) * sx)), H2 = static_cast<Index>(std::lround(double(H) * sy));
      x0 = rng.below(W2 - W + 1);
      y0 = rng.below(H2 - H + 1);
      flip = rng.uniform() < 0.5;
    }
    const Index W2 = static_cast<Index>(std::lround(double(W) * sx)), H2 = static_cast<Index>(std::lround(double(H) * sy));
    Eigen::Matrix3d K = fr[1]->K;
    if (config_.augment) {
      K = scale_intrinsics<double>(K, double(W2) / double(W), double(H2) / double(H));
      K = crop_intrinsics<double>(K, double(x0), double(y0));
      if (flip) K = flip_intrinsics_horizontally<double>(K, W);
    }
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) b.K[static_cast<std::size_t>(i * 9 + r * 3 + c)] = static_cast<float>(K(r, c));
    const auto place = [&](const Tensor<float, 3>& src, std::vector<float>& dst, Index C, Index offset_channels) {
      // src (C, H2, W2) -> crop (x0, y0), flip -> dst (B, *, H, W) at image i, channels offset..
      for (Index c = 0; c < C; ++c)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) {
            const Index xs = flip ? x0 + (W - 1 - x) : x0 + x;
            dst[static_cast<std::size_t>(((i * offset_channels + c) * H + y) * W + x)] = src(c, y0 + y, xs);
          }
    };
    for (int f = 0; f < 3; ++f) {
      const Frame& F = *fr[static_cast<std::size_t>(f)];
      const Tensor<float, 3> img = (W2 == W && H2 == H) ? F.image : resize_picture(F.image, H2, W2);
      place(img, b.image[static_cast<std::size_t>(f)], 3, 3);
      if (b.has_depth) {
        if (F.depth.shape()[0] == 0)
          throw std::invalid_argument("scene '" + scenes_[smp.scene].name + "' has no depth/*.npy ground truth");
        auto& dd = b.depth[static_cast<std::size_t>(f)];
        dd.resize(static_cast<std::size_t>(b.B * HW));
        place((W2 == W && H2 == H) ? F.depth : resize_image(F.depth, H2, W2, ResizeFilter::nearest), dd, 1, 1);
      }
      if (N == 0) continue;
      const Index n = as.size(), H0 = F.masks.shape()[1], W0 = F.masks.shape()[2];
      Tensor<float, 3> chosen({N, H0, W0});
      for (Index k = 0; k < n; ++k) {
        const int ch = as.channel[static_cast<std::size_t>(f)][static_cast<std::size_t>(k)];
        std::copy(F.masks.data() + ch * H0 * W0, F.masks.data() + (ch + 1) * H0 * W0, chosen.data() + k * H0 * W0);
      }
      place(resize_image(chosen, H2, W2, ResizeFilter::nearest), b.masks[static_cast<std::size_t>(f)], N, N);
    }
    if (b.has_motion) {
      ground_truth_motion(scenes_[smp.scene], smp.t, as, N, i, b);
      if (flip)  // the mirrored camera frame: x -> -x
        for (int d = 0; d < 4; ++d) {
          b.ego_motion[static_cast<std::size_t>(d)][static_cast<std::size_t>(i * 3)] *= -1.0f;
          for (Index k = 0; k < N; ++k) b.object_motion[static_cast<std::size_t>(d)][static_cast<std::size_t>((i * N + k) * 3)] *= -1.0f;
        }
    }
    // Instances whose target mask survived the crop.
    for (Index k = 0; k < N; ++k) {
      const float* m = &b.masks[1][static_cast<std::size_t>((i * N + k) * HW)];
      if (std::any_of(m, m + HW, [](float v) { return v > 0.5f; })) ++b.instances;
    }
  }
  return b;
}

std::vector<EvalFrame> Dataset::eval_frames() const {
  std::vector<std::pair<std::size_t, Index>> all;
  for (std::size_t s = 0; s < val_scenes_.size(); ++s)
    if (!val_scenes_[s].depths.empty())
      for (Index t = 0; t < val_scenes_[s].num_frames(); ++t) all.push_back({s, t});
  std::vector<std::pair<std::size_t, Index>> chosen;
  const std::size_t n = all.size(), m = config_.eval_frames > 0 ? std::min<std::size_t>(n, std::size_t(config_.eval_frames)) : n;
  for (std::size_t i = 0; i < m; ++i) chosen.push_back(all[i * n / m]);
  std::vector<EvalFrame> out;
  for (const auto& [s, t] : chosen) {
    const io::KittiVisScene& sc = val_scenes_[s];
    EvalFrame e;
    e.name = sc.name + "/" + io::KittiVisLayout::frame_name(t);
    try {
      const Tensor<float, 3> img = io::read_image(sc.images[static_cast<std::size_t>(t)]);
      e.image = resize_picture(img, config_.height, config_.width);
      e.depth = io::read_npy_tensor<float, 2>(sc.depths[static_cast<std::size_t>(t)]);
    } catch (const std::exception& ex) {
      throw std::invalid_argument(std::string("evaluation frame ") + e.name + ": " + ex.what());
    }
    const Index H0 = e.depth.shape()[0], W0 = e.depth.shape()[1];
    e.object = Tensor<float, 2>({H0, W0});
    if (!sc.segmentations.empty()) {
      const io::Segmentation seg = io::read_segmentation(sc.segmentations[static_cast<std::size_t>(t)]);
      if (seg.masks.shape()[1] == H0 && seg.masks.shape()[2] == W0) {
        // Channel k of the file (masks[k - 1]) is the object with id k in objects.txt.
        std::vector<std::uint8_t> kind(static_cast<std::size_t>(seg.masks.shape()[0]), 0);
        for (const io::ObjectRecord& o : sc.objects)
          if (o.id >= 1 && o.id <= seg.masks.shape()[0])
            kind[static_cast<std::size_t>(o.id - 1)] = static_cast<std::uint8_t>(object_motion_from_name(o.motion));
        if (!sc.objects.empty()) e.motion.assign(static_cast<std::size_t>(H0 * W0), 0);
        for (Index k = 0; k < seg.masks.shape()[0]; ++k)
          for (Index p = 0; p < H0 * W0; ++p)
            if (seg.masks.data()[k * H0 * W0 + p] > 0.5f) {
              e.object.data()[p] = 1.0f;
              if (!e.motion.empty() && e.motion[static_cast<std::size_t>(p)] == 0)
                e.motion[static_cast<std::size_t>(p)] = kind[static_cast<std::size_t>(k)];
            }
      }
    }
    out.push_back(std::move(e));
  }
  return out;
}

std::vector<EvalSequence> Dataset::eval_sequences() const {
  std::vector<EvalSequence> out;
  for (const io::KittiVisScene& sc : val_scenes_) {
    if (sc.camera_poses.empty() || sc.num_frames() < 3) continue;
    EvalSequence e;
    e.name = sc.name;
    e.camera_to_world = sc.camera_poses;
    for (Index t = 0; t < sc.num_frames(); ++t) {
      try {
        e.images.push_back(resize_picture(io::read_image(sc.images[static_cast<std::size_t>(t)]), config_.height, config_.width));
      } catch (const std::exception& ex) {
        throw std::invalid_argument("evaluation sequence " + sc.name + ", frame " + std::to_string(t) + ": " + ex.what());
      }
    }
    out.push_back(std::move(e));
  }
  return out;
}

}  // namespace insta_dm::train
