// apps/train/trainer.cpp: the training application of the complete method (paper §3, §4.1): the
// loop around examples/train's training step (step.hpp: the three-frame cyclic scheme of Fig. 5 on
// the library's objective, insta_dm/objective.hpp), its checkpoints, CSV logs, pictures,
// evaluation, inference and the Table 3 ablation. See api.hpp for the interface and README.md in
// this folder for a tour.
// Where the data has ground-truth poses (the synthetic data), every step also compares the
// predicted translations with the true ones (check_motion, StepLog's *_motion_* columns).
#include <algorithm>
#include <chrono>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <numeric>
#include <sstream>
#include <stdexcept>
#include <thread>

#include <fcntl.h>
#include <malloc.h>
#include <unistd.h>

#include <torch/torch.h>

#include <insta_dm/eval/odometry.hpp>
#include <insta_dm/io/kitti_vis.hpp>
#include <insta_dm/io/npy.hpp>
#include <insta_dm/parallel.hpp>

#include "api.hpp"
#include "data.hpp"
#include "distributed.hpp"
#include "nets.hpp"
#include "ops.hpp"
#include "step.hpp"

namespace insta_dm::train {

namespace fs = std::filesystem;
using torch::Tensor;

namespace {

/// Freed memory stays in the heap for the next step instead of going back to the kernel: touching
/// fresh pages costs ~15 us per 4 KiB here (docs/experiments.md, "Machine facts"), which made up a
/// third of a step.
void keep_freed_memory() {
  static const bool done = [] {
    mallopt(M_MMAP_THRESHOLD, 32 << 20);  // the largest value glibc accepts
    mallopt(M_TRIM_THRESHOLD, 1 << 30);
    mallopt(M_TOP_PAD, 64 << 20);
    return true;
  }();
  (void)done;
}

int resolve_threads(int n) {
  if (n > 0) return n;
  const unsigned h = std::thread::hardware_concurrency();
  return h > 0 ? static_cast<int>(h) : 1;
}

void set_threads(int n) {
  keep_freed_memory();
  n = resolve_threads(n);
  at::set_num_threads(n);
  insta_dm::set_num_threads(n);
}

std::string join_path(const std::string& a, const std::string& b) { return (fs::path(a) / b).string(); }

// ------------------------------------------------------------------------------------------------
// Pictures

/// Turbo colour map (Mikhailov's polynomial approximation) of x in [0, 1]: (3, H, W) from (H, W).
Tensor turbo(const Tensor& x01) {
  const Tensor x = x01.clamp(0, 1);
  const auto poly = [&](double c0, double c1, double c2, double c3, double c4, double c5) {
    return (c0 + x * (c1 + x * (c2 + x * (c3 + x * (c4 + x * c5))))).clamp(0, 1);
  };
  return torch::stack({poly(0.13572138, 4.61539260, -42.66032258, 132.13108234, -152.94239396, 59.28637943),
                       poly(0.09140261, 2.19418839, 4.84296658, -14.18503333, 4.27729857, 2.82956604),
                       poly(0.10667330, 12.64194608, -60.58204836, 110.36276771, -89.90310912, 27.34824973)});
}

/// Depth (H, W) as a colour map of its disparity between its 2nd and 98th percentiles (near = warm).
Tensor depth_picture(const Tensor& depth) {
  const Tensor disp = 1.0 / depth.clamp_min(1e-6);
  const Tensor flat = std::get<0>(disp.flatten().sort());
  const double lo = flat[static_cast<int64_t>(0.02 * double(flat.numel() - 1))].item<double>();
  const double hi = flat[static_cast<int64_t>(0.98 * double(flat.numel() - 1))].item<double>();
  return turbo((disp - lo) / std::max(hi - lo, 1e-12 * std::max(1.0, hi)));
}

/// Instance masks (N, H, W) over a grey image (3, H, W): one colour per channel.
Tensor mask_picture(const Tensor& image, const Tensor& masks) {
  Tensor out = image.mean(0, true).repeat({3, 1, 1}) * 0.6;
  static const float colours[8][3] = {{1, 0.2f, 0.2f}, {0.2f, 1, 0.2f}, {0.3f, 0.5f, 1}, {1, 1, 0.2f},
                                      {1, 0.3f, 1},    {0.2f, 1, 1},    {1, 0.6f, 0.2f}, {0.6f, 0.3f, 1}};
  for (int64_t k = 0; k < masks.size(0); ++k) {
    const Tensor m = masks[k].unsqueeze(0) > 0.5;
    const Tensor c = torch::tensor({colours[k % 8][0], colours[k % 8][1], colours[k % 8][2]}).view({3, 1, 1});
    out = torch::where(m, 0.5 * out + 0.5 * c.expand_as(out), out);
  }
  return out;
}

void write_png(const std::string& path, const Tensor& chw) {
  const Tensor c = chw.detach().to(torch::kFloat32).contiguous();
  const TensorView<const float, 3> v(c.data_ptr<float>(), {c.size(0), c.size(1), c.size(2)});
  io::write_image(path, v);
}

// ------------------------------------------------------------------------------------------------
// One training step

struct BatchTensors {
  std::array<Tensor, 3> image, masks, depth;  // depth: ground truth, when loaded
  Tensor K;
  int64_t instances = 0;
  std::array<Tensor, 4> ego_motion, object_motion;  // ground truth (Batch::has_motion), else undefined
  Tensor object_group;                              // (B, N) MotionGroup, with the ground truth
};

BatchTensors to_tensors(const Batch& b) {
  BatchTensors t;
  for (int f = 0; f < 3; ++f) {
    t.image[f] = torch::from_blob(const_cast<float*>(b.image[f].data()), {b.B, 3, b.H, b.W}).clone();
    if (b.has_depth)
      t.depth[f] = torch::from_blob(const_cast<float*>(b.depth[f].data()), {b.B, 1, b.H, b.W}).clone().clamp(0.1, 200.0);
    t.masks[f] = b.N > 0 ? torch::from_blob(const_cast<float*>(b.masks[f].data()), {b.B, b.N, b.H, b.W}).clone()
                         : torch::zeros({b.B, 0, b.H, b.W});
  }
  t.K = torch::from_blob(const_cast<float*>(b.K.data()), {b.B, 3, 3}).clone();
  t.instances = b.instances;
  for (int d = 0; d < 4 && b.has_motion; ++d) {
    t.ego_motion[d] = torch::from_blob(const_cast<float*>(b.ego_motion[d].data()), {b.B, 3}).clone();
    t.object_motion[d] = torch::from_blob(const_cast<float*>(b.object_motion[d].data()), {b.B, b.N, 3}).clone();
  }
  if (b.has_motion)
    t.object_group = torch::from_blob(const_cast<std::uint8_t*>(b.object_group.data()), {b.B, b.N}, torch::kUInt8).clone();
  return t;
}

/// StepLog's checks of the predicted motions against the ground truth (api.hpp); NaN without it.
struct MotionCheck {
  double ego_cos = std::nan(""), ego_scale = std::nan(""), obj_cos = std::nan(""), obj_ratio = std::nan(""),
         parked_ratio = std::nan("");
  // obj_cos and obj_ratio of each group: objects driving with the camera, moving cars, moving pedestrians
  std::array<double, 3> group_cos{std::nan(""), std::nan(""), std::nan("")},
      group_ratio{std::nan(""), std::nan(""), std::nan("")};
};

/// Objects whose true motion (ego-compensated) is below this many metres per frame count as parked.
constexpr double kParkedMetres = 0.05;

/// The inverse variants warp an object straight from I_s with P^k_{t->s}, which includes the camera's
/// motion; P^0_{s->t} o P^k_{t->s} is the object's own motion in the target frame, what the forward
/// variants' P^k_{t->fw} is. obj (B, N, 6), ego_st (B, 6); returns (B, N, 6).
Tensor own_motion(const Tensor& obj, const Tensor& ego_st) {
  const int64_t B = obj.size(0), N = obj.size(1);
  return pose_compose(ego_st.unsqueeze(1).expand({B, N, 6}).reshape({B * N, 6}), obj.reshape({B * N, 6})).view({B, N, 6});
}

/// ego[d]: P^0_{t->s} (B, 6) of direction d; obj[d]: the object motions of direction d (B, N, 6),
/// P^k_{t->fw}, or with ego_st (the inverse variants: P^0_{s->t} per direction) P^k_{t->s};
/// obj_valid[d]: (B, N), or undefined without instances. Translations only: the ground truth is in
/// metres, the prediction in depth units, so the checks are cosines and ratios of magnitudes.
MotionCheck check_motion(const BatchTensors& bt, const std::array<Tensor, 4>& ego, const std::array<Tensor, 4>& obj,
                         const std::array<Tensor, 4>& obj_valid, const std::array<Tensor, 4>* ego_st) {
  MotionCheck m;
  if (!bt.ego_motion[0].defined()) return m;
  torch::NoGradGuard no_grad;
  const auto cosine = [](const Tensor& a, const Tensor& b) {
    return ((a * b).sum(-1) / (a.norm(2, -1) * b.norm(2, -1)).clamp_min(1e-12)).mean().item<double>();
  };
  std::vector<Tensor> pe, ge;
  for (int d = 0; d < 4; ++d) {
    pe.push_back(ego[d].detach().narrow(1, 0, 3));
    ge.push_back(bt.ego_motion[d]);
  }
  const Tensor Pe = torch::cat(pe), Ge = torch::cat(ge);
  m.ego_cos = cosine(Pe, Ge);
  const double true_ego = Ge.norm(2, 1).sum().item<double>();
  if (true_ego > 0) m.ego_scale = Pe.norm(2, 1).sum().item<double>() / true_ego;
  if (!obj_valid[0].defined()) return m;
  std::vector<Tensor> po, go, gr;
  for (int d = 0; d < 4; ++d) {
    const Tensor valid = obj_valid[d].logical_and(torch::isfinite(bt.object_motion[d]).all(-1));
    const Tensor own = ego_st ? own_motion(obj[d], (*ego_st)[d]) : obj[d].detach();
    po.push_back(own.narrow(2, 0, 3).index({valid}));
    go.push_back(bt.object_motion[d].index({valid}));
    gr.push_back(bt.object_group.index({valid}));
  }
  const Tensor Po = torch::cat(po), Go = torch::cat(go), Gr = torch::cat(gr);
  const auto cos_ratio = [&](const Tensor& subset, double& cos, double& ratio) {
    if (!subset.any().item<bool>()) return;
    const Tensor p = Po.index({subset}), g = Go.index({subset});
    cos = cosine(p, g);
    ratio = p.norm(2, 1).sum().item<double>() / g.norm(2, 1).sum().item<double>() / m.ego_scale;
  };
  const Tensor moving = Go.norm(2, 1) > kParkedMetres, parked = moving.logical_not();
  cos_ratio(moving, m.obj_cos, m.obj_ratio);
  const MotionGroup groups[3] = {MotionGroup::with_camera, MotionGroup::moving_car, MotionGroup::moving_pedestrian};
  for (int i = 0; i < 3; ++i)
    cos_ratio(moving.logical_and(Gr == static_cast<int>(groups[i])), m.group_cos[static_cast<std::size_t>(i)],
              m.group_ratio[static_cast<std::size_t>(i)]);
  if (parked.any().item<bool>()) m.parked_ratio = Po.index({parked}).norm(2, 1).mean().item<double>() / Pe.norm(2, 1).mean().item<double>();
  return m;
}

struct StepResult {
  Tensor loss;
  ObjectiveTerms terms;  ///< the library objective's terms (the supervised step: its loss as reconstruction)
  double ego_t = 0, ego_forward = 0, obj_t = 0, mean_depth = 0, valid_fraction = 0;
  int64_t obj_instances = 0;
  MotionCheck motion;
  // For pictures (first sample of the batch).
  std::array<Tensor, 3> depth;
  Tensor ego_only, reconstruction, intermediate, propagated, target_masks, valid, weight;
};

/// --supervised-depth (diagnostics): DepthNet on the three frames against the ground truth, with
/// the scale-invariant log loss of Eigen et al. (lambda = 1: per image the variance of
/// log D - log D_gt over the pixels with 0.1 < D_gt < 80), since a monocular depth is known up to
/// scale. No pose network and no library operation is involved.
StepResult supervised_depth_step(Model& model, const BatchTensors& bt) {
  StepResult r;
  const Tensor D = model->depth->forward(torch::cat({bt.image[0], bt.image[1], bt.image[2]}));
  const Tensor gt = torch::cat({bt.depth[0], bt.depth[1], bt.depth[2]});
  const Tensor valid = (gt > 0.1).logical_and(gt < 80).to(torch::kFloat32);
  const Tensor n = valid.sum({1, 2, 3}).clamp_min(1.0);
  const Tensor d = (D.log() - gt.log()) * valid;
  const Tensor mean = d.sum({1, 2, 3}) / n;
  const Tensor var = (d * d).sum({1, 2, 3}) / n - mean * mean;
  r.loss = var.mean();
  r.terms.reconstruction = r.loss.item<double>();
  r.mean_depth = D.mean().item<double>();
  return r;
}

/// Image b of a (B, C, H, W) buffer of the library's engine, as a (C, H, W) tensor (a copy).
Tensor engine_image(const insta_dm::Tensor<float, 4>& t, int64_t b) {
  const auto s = t.shape();
  return torch::from_blob(const_cast<float*>(t.data()) + b * s[1] * s[2] * s[3], {s[1], s[2], s[3]}).clone();
}

// The step of examples/train (training_step) on the library's objective, and what the application
// logs of it. oracle_scale multiplies the ground-truth depth when the batch carries it
// (--oracle-depth). temporal_pose: TrainConfig::pose_order "temporal".
StepResult run_step(Model& model, TorchObjective& objective, const BatchTensors& bt, bool pictures, double oracle_scale,
                    bool temporal_pose) {
  const int64_t B = bt.image[0].size(0);
  StepInput in{bt.image, bt.masks, bt.K, Tensor()};
  if (bt.depth[0].defined()) in.depth = oracle_scale * torch::cat({bt.depth[0], bt.depth[1], bt.depth[2]});
  const StepOutput s = training_step(model, objective, in, temporal_pose);
  StepResult r;
  r.loss = s.loss;
  r.terms = objective.terms();
  r.obj_instances = objective.instances().total();
  if (r.obj_instances > 0) r.obj_t = s.obj_net.narrow(1, 0, 3).norm(2, 1).mean().item<double>();
  r.ego_t = s.ego_net.narrow(1, 0, 3).norm(2, 1).mean().item<double>();
  const auto& P = s.pose;
  // The camera looks along +z: moving forward from a to b, P_{a->b} has t_z < 0.
  r.ego_forward = ((P[1][0].select(1, 2) + P[2][1].select(1, 2) - P[0][1].select(1, 2) - P[1][2].select(1, 2)) / 4.0)
                      .mean()
                      .item<double>();
  r.mean_depth = s.depth.narrow(0, B, B).mean().item<double>();
  const auto& scheme = objective.engine.config().scheme;
  for (int d = 0; d < 4; ++d) {
    const auto& v = objective.engine.synthesis().direction(d).valid_mask;
    double sum = 0;
    for (float x : v.storage()) sum += std::clamp(double(x), 0.0, 1.0);
    r.valid_fraction += sum / double(v.numel()) / 4.0;
  }
  {
    const bool inst = flags_of(objective.engine.config().variant).instances && bt.masks[0].size(1) > 0;
    const Tensor op = objective.object_pose(), valid = objective.instance_valid();
    std::array<Tensor, 4> ego, ego_st, obj, obj_valid;
    for (int d = 0; d < 4; ++d) {
      ego[d] = s.ego[d];
      ego_st[d] = s.ego[scheme.reverse(d)];  // P^0_{s->t}
      obj[d] = op[d];
      if (inst) obj_valid[d] = valid[d];
    }
    r.motion = check_motion(bt, ego, obj, obj_valid,
                            flags_of(objective.engine.config().variant).forward_objects ? nullptr : &ego_st);
  }
  if (pictures) {
    const auto& D0 = objective.engine.synthesis().direction(0);  // direction t-1 -> t
    for (int f = 0; f < 3; ++f) r.depth[f] = s.depth[f * B][0].detach();
    r.reconstruction = engine_image(D0.reconstruction, 0);
    r.ego_only = inverse_warp_image(objective.engine.options(), bt.image[0], s.depth.narrow(0, B, B), P[1][0], bt.K)[0];
    r.intermediate = engine_image(D0.warped_image, 0);
    r.propagated = engine_image(D0.propagated_masks, 0);
    r.valid = engine_image(D0.valid_mask, 0);
    r.weight = engine_image(D0.weight, 0);
    r.target_masks = bt.masks[1][0];
  }
  return r;
}

/// The picture of a step: 4 rows x 3 columns of H x W tiles (legend in README.md).
void write_step_picture(const std::string& path, const BatchTensors& bt, const StepResult& r) {
  const Tensor black = torch::zeros_like(bt.image[1][0]);
  const Tensor target = bt.image[1][0];
  const Tensor error = ((r.reconstruction - target).abs().mean(0) * r.valid[0].clamp(0, 1)) / 0.3;
  const std::vector<std::vector<Tensor>> rows = {
      {bt.image[0][0], target, bt.image[2][0]},
      {depth_picture(r.depth[0]), depth_picture(r.depth[1]), depth_picture(r.depth[2])},
      {r.ego_only, r.reconstruction, r.intermediate.defined() ? r.intermediate : black},
      {mask_picture(target, r.propagated.size(0) > 0 ? r.propagated : r.target_masks),
       r.weight.clamp(0, 1).repeat({3, 1, 1}), turbo(error)}};
  std::vector<Tensor> lines;
  for (const auto& row : rows) lines.push_back(torch::cat(row, 2));
  write_png(path, torch::cat(lines, 1));
}

// ------------------------------------------------------------------------------------------------
// Checkpoints

struct TrainState {
  int64_t step = 0;
  Rng rng;
  std::vector<int64_t> perm;
  int64_t perm_pos = 0;
  // --sampler epoch: samples drawn so far by all ranks together (the position in the global order).
  std::string sampler = "shuffle";
  int64_t sample_pos = 0;
};

// ------------------------------------------------------------------------------------------------
// The epoch sampler (TrainConfig::sampler "epoch", data-parallel training): the global sample order
// is the concatenation of the permutations of epochs 0, 1, 2, ..., the one of epoch e drawn from
// (seed, e) alone; position p of it is sample perm_e[p mod N], e = p / N. A step of W ranks with
// batch b takes positions sample_pos .. sample_pos + W b - 1, rank r those congruent to r modulo W,
// and each sample is augmented by a random stream of (seed, p). The order, and what each sample
// looks like, do not depend on the number of processes: a run resumed with another world size
// continues the same sequence from the checkpoint's sample_pos, dealt to the new ranks.

std::uint64_t mix_seed(std::uint64_t seed, std::uint64_t salt, std::uint64_t i) {
  Rng r(seed * 0x9E3779B97F4A7C15ull ^ (salt + 0x632BE59BD9B4E019ull * (i + 1)));
  r.next();
  return r.next();
}

class EpochSampler {
 public:
  EpochSampler(std::uint64_t seed, int64_t n) : seed_(seed), n_(n) {}
  int64_t sample(int64_t pos) {
    const int64_t e = pos / n_;
    if (e != epoch_) {
      perm_.resize(static_cast<std::size_t>(n_));
      std::iota(perm_.begin(), perm_.end(), 0);
      Rng rng(mix_seed(seed_, 1, static_cast<std::uint64_t>(e)));
      for (int64_t i = n_ - 1; i > 0; --i) std::swap(perm_[static_cast<std::size_t>(i)], perm_[static_cast<std::size_t>(rng.below(i + 1))]);
      epoch_ = e;
    }
    return perm_[static_cast<std::size_t>(pos % n_)];
  }
  Rng augmentation(int64_t pos) const { return Rng(mix_seed(seed_, 2, static_cast<std::uint64_t>(pos))); }

 private:
  std::uint64_t seed_;
  int64_t n_, epoch_ = -1;
  std::vector<int64_t> perm_;
};

std::string model_signature(const TrainConfig& c) {
  std::ostringstream os;
  os << "width=" << c.data.width << " height=" << c.data.height << " disparity=" << c.disparity
     << " variant=" << name_of(c.variant) << " mni=" << c.data.max_instances << " pose_order=" << c.pose_order;
  return os.str();
}

// fsync(2) of a file or a directory; an error names the path.
void sync_to_disk(const std::string& path, bool directory) {
  const int fd = ::open(path.c_str(), directory ? (O_RDONLY | O_DIRECTORY) : O_RDONLY);
  if (fd < 0) throw std::runtime_error("cannot open '" + path + "' to sync it to disk: " + std::strerror(errno));
  const int rc = ::fsync(fd);
  const int err = errno;
  ::close(fd);
  if (rc != 0) throw std::runtime_error("cannot sync '" + path + "' to disk: " + std::strerror(err));
}

void save_checkpoint(const std::string& path, const TrainConfig& c, Model& model, torch::optim::Adam& optim,
                     const TrainState& st) {
  torch::serialize::OutputArchive ar, m, o;
  model->save(m);
  optim.save(o);
  ar.write("model", m);
  ar.write("optimizer", o);
  ar.write("step", c10::IValue(st.step));
  ar.write("rng", c10::IValue(static_cast<int64_t>(st.rng.state())));
  ar.write("perm", torch::tensor(st.perm, torch::kInt64), true);
  ar.write("perm_pos", c10::IValue(st.perm_pos));
  ar.write("sampler", c10::IValue(st.sampler));
  ar.write("sample_pos", c10::IValue(st.sample_pos));
  ar.write("signature", c10::IValue(model_signature(c)));
  ar.write("width", c10::IValue(c.data.width));
  ar.write("height", c10::IValue(c.data.height));
  ar.write("disparity", c10::IValue(c.disparity));
  ar.write("torch_rng", at::detail::getDefaultCPUGenerator().get_state(), true);
  const std::string tmp = path + ".tmp";
  ar.save_to(tmp);
  // Durable as well as atomic: the new file's data reaches the disk before the rename, and the
  // rename before we go on, so a power loss leaves the old or the new checkpoint, never an empty one.
  sync_to_disk(tmp, false);
  fs::rename(tmp, path);  // atomic on POSIX: a reader sees the old or the new file, never half of one
  sync_to_disk(fs::path(path).parent_path().empty() ? "." : fs::path(path).parent_path().string(), true);
}

int64_t read_int(torch::serialize::InputArchive& ar, const char* key) {
  c10::IValue v;
  if (!ar.try_read(key, v) || !v.isInt()) throw std::runtime_error(std::string("checkpoint: missing '") + key + "'");
  return v.toInt();
}

std::string read_string(torch::serialize::InputArchive& ar, const char* key) {
  c10::IValue v;
  if (!ar.try_read(key, v) || !v.isString()) throw std::runtime_error(std::string("checkpoint: missing '") + key + "'");
  return v.toStringRef();
}

torch::serialize::InputArchive open_checkpoint(const std::string& path) {
  if (!fs::is_regular_file(path)) throw std::invalid_argument("checkpoint '" + path + "' does not exist");
  torch::serialize::InputArchive ar;
  try {
    ar.load_from(path);
  } catch (const std::exception& e) {
    throw std::invalid_argument("checkpoint '" + path + "' cannot be read: " + std::string(e.what()).substr(0, 300));
  }
  return ar;
}

// Runs `read` on an opened checkpoint; a missing or corrupt entry becomes an error naming the file.
template <class F>
auto read_checkpoint_entries(const std::string& path, F&& read) {
  try {
    return read();
  } catch (const std::invalid_argument&) {
    throw;
  } catch (const std::exception& e) {
    std::string what = e.what();
    what = what.substr(0, std::min(what.find('\n'), std::size_t(300)));
    throw std::invalid_argument("checkpoint '" + path + "' is incomplete or corrupt: " + what);
  }
}

TrainState load_checkpoint(const std::string& path, const TrainConfig& c, Model& model, torch::optim::Adam& optim) {
  auto ar = open_checkpoint(path);
  return read_checkpoint_entries(path, [&] {
    const std::string sig = read_string(ar, "signature");
    if (sig != model_signature(c))
      throw std::invalid_argument("checkpoint '" + path + "' was written by a run with " + sig + ", this run has " +
                                  model_signature(c));
    torch::serialize::InputArchive m, o;
    ar.read("model", m);
    ar.read("optimizer", o);
    model->load(m);
    optim.load(o);
    TrainState st;
    st.step = read_int(ar, "step");
    st.rng.set_state(static_cast<std::uint64_t>(read_int(ar, "rng")));
    Tensor perm;
    ar.read("perm", perm, true);
    st.perm.assign(perm.data_ptr<int64_t>(), perm.data_ptr<int64_t>() + perm.numel());
    st.perm_pos = read_int(ar, "perm_pos");
    c10::IValue v;  // written since data-parallel training; older checkpoints used the shuffle sampler
    if (ar.try_read("sampler", v) && v.isString()) st.sampler = v.toStringRef();
    if (ar.try_read("sample_pos", v) && v.isInt()) st.sample_pos = v.toInt();
    Tensor g;
    ar.read("torch_rng", g, true);
    at::Generator gen = at::detail::getDefaultCPUGenerator();  // a handle sharing the global state
    gen.set_state(g);
    return st;
  });
}

// ------------------------------------------------------------------------------------------------
// Progress, CSV

std::string format_seconds(double s) {
  char buf[32];
  if (s < 60)
    std::snprintf(buf, sizeof buf, "%.0fs", s);
  else if (s < 3600)
    std::snprintf(buf, sizeof buf, "%dm%02ds", int(s) / 60, int(s) % 60);
  else
    std::snprintf(buf, sizeof buf, "%dh%02dm", int(s) / 3600, (int(s) % 3600) / 60);
  return buf;
}

class Progress {
 public:
  Progress(int64_t first, int64_t total, bool enabled)
      : first_(first), total_(total), enabled_(enabled), tty_(isatty(2) != 0), t0_(std::chrono::steady_clock::now()) {}
  void update(const StepLog& s) {
    if (!enabled_) return;
    const int64_t done = s.step + 1;
    const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
    const double rate = el > 0 ? double(done - first_) / el : 0;
    const double eta = rate > 0 ? double(total_ - done) / rate : 0;
    const double frac = double(done) / double(std::max<int64_t>(total_, 1));
    char line[320];
    std::snprintf(line, sizeof line,
                  "%lld/%lld loss %.4f | r %.3g g %.3g s %.3g t %.3g h %.3g | %.2f it/s ETA %s",
                  static_cast<long long>(done), static_cast<long long>(total_), s.loss, s.reconstruction, s.geometric,
                  s.smoothness, s.translation, s.height, rate, format_seconds(eta).c_str());
    if (tty_) {
      const int width = 24, fill = static_cast<int>(frac * width + 0.5);
      std::fprintf(stderr, "\r[%s%s] %s  ", std::string(static_cast<std::size_t>(fill), '#').c_str(),
                   std::string(static_cast<std::size_t>(width - fill), '.').c_str(), line);
      if (done == total_) std::fputc('\n', stderr);
    } else {
      const int64_t every = std::max<int64_t>(1, total_ / 20);
      if (done == total_ || done % every == 0 || done == first_ + 1) std::fprintf(stderr, "%s\n", line);
    }
    std::fflush(stderr);
  }
  void finish_line() {
    if (enabled_ && tty_) std::fputc('\n', stderr);
  }

 private:
  int64_t first_, total_;
  bool enabled_, tty_;
  std::chrono::steady_clock::time_point t0_;
};

const char* kCsvHeader =
    "step,epoch,lr,loss,L_r,L_g,L_s,L_t,L_h,height_prior,ego_translation,ego_forward,obj_translation,"
    "mean_depth,valid_fraction,obj_instances,seconds,ego_motion_cos,ego_motion_scale,obj_motion_cos,obj_motion_ratio,"
    "parked_motion_ratio,wcam_motion_cos,wcam_motion_ratio,car_motion_cos,car_motion_ratio,ped_motion_cos,ped_motion_ratio";

const char* kEvalCsvHeader =
    "step,abs_rel_all,abs_rel_background,abs_rel_object,sq_rel_all,rmse_all,rmse_log_all,a1_all,a1_background,"
    "a1_object,abs_rel_parked,abs_rel_moving,abs_rel_with_camera,ate_snippet3,ate_sim3";

void prepare_csv(const std::string& path, const char* header, int64_t keep_below) {
  // Keeps the rows whose step is below keep_below (a resumed run continues the same file).
  std::vector<std::string> keep;
  std::ifstream in(path);
  std::string line;
  if (in && std::getline(in, line) && line == header)
    while (std::getline(in, line)) {
      const long long s = std::atoll(line.c_str());
      if (s < keep_below) keep.push_back(line);
    }
  in.close();
  std::ofstream out(path, std::ios::trunc);
  out << header << "\n";
  for (const auto& l : keep) out << l << "\n";
}

void append_csv(std::ofstream& f, const StepLog& s) {
  char buf[700];
  std::snprintf(buf, sizeof buf,
                "%lld,%lld,%.6g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.6g,%.6g,%.6g,%.6g,%.6g,%lld,%.4f,%.6g,%.6g,%.6g,%.6g,%.6g,"
                "%.6g,%.6g,%.6g,%.6g,%.6g,%.6g\n",
                static_cast<long long>(s.step), static_cast<long long>(s.epoch), s.lr, s.loss, s.reconstruction,
                s.geometric, s.smoothness, s.translation, s.height, s.height_prior, s.ego_translation, s.ego_forward,
                s.obj_translation, s.mean_depth, s.valid_fraction, static_cast<long long>(s.instances), s.seconds,
                s.ego_motion_cos, s.ego_motion_scale, s.obj_motion_cos, s.obj_motion_ratio, s.parked_motion_ratio,
                s.group_motion_cos[0], s.group_motion_ratio[0], s.group_motion_cos[1], s.group_motion_ratio[1],
                s.group_motion_cos[2], s.group_motion_ratio[2]);
  f << buf;
  f.flush();
}

void append_eval_csv(std::ofstream& f, int64_t steps_done, const EvalResult& e) {
  char buf[300];
  // The motion subsets are empty (written as empty cells) where the data does not say how objects move.
  const auto cell = [](const DepthMetrics& m) {
    char c[32] = "";
    if (m.images > 0) std::snprintf(c, sizeof c, "%.6g", m.abs_rel);
    return std::string(c);
  };
  // The Ego-PoseNet's odometry (metres), empty without held-out camera poses.
  char ate3[32] = "", ate[32] = "";
  if (e.odometry.evaluated) std::snprintf(ate3, sizeof ate3, "%.6g", e.odometry.snippet3_mean);
  if (e.odometry.ate_sequences > 0) std::snprintf(ate, sizeof ate, "%.6g", e.odometry.ate_rmse);
  std::snprintf(buf, sizeof buf, "%lld,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%s,%s,%s,%s,%s\n",
                static_cast<long long>(steps_done), e.all.abs_rel, e.background.abs_rel, e.object.abs_rel,
                e.all.sq_rel, e.all.rmse, e.all.rmse_log, e.all.a1, e.background.a1, e.object.a1,
                cell(e.parked).c_str(), cell(e.moving).c_str(), cell(e.with_camera).c_str(), ate3, ate);
  f << buf;
  f.flush();
}

void validate(const TrainConfig& c) {
  const auto bad = [](const std::string& m) { throw std::invalid_argument(m); };
  if (c.batch_size < 1) bad("--batch-size must be >= 1, got " + std::to_string(c.batch_size));
  if (c.steps < 0) bad("--steps must be >= 0, got " + std::to_string(c.steps));
  if (!(c.lr > 0) || !std::isfinite(c.lr)) bad("--lr must be positive, got " + std::to_string(c.lr));
  if (!(c.beta1 >= 0 && c.beta1 < 1) || !(c.beta2 >= 0 && c.beta2 < 1)) bad("Adam betas must be in [0, 1)");
  if (!(c.pose_lr_scale > 0) || !std::isfinite(c.pose_lr_scale))
    bad("--pose-lr-scale must be positive, got " + std::to_string(c.pose_lr_scale));
  if (c.pose_order != "both" && c.pose_order != "temporal")
    bad("--pose-order must be 'both' or 'temporal', got '" + c.pose_order + "'");
  if (!(c.oracle_depth_scale > 0) || !std::isfinite(c.oracle_depth_scale))
    bad("--oracle-depth-scale must be positive, got " + std::to_string(c.oracle_depth_scale));
  if (c.lr_decay_epochs < 0) bad("--lr-decay-epochs must be >= 0");
  if (c.epoch_size < 0) bad("--epoch-size must be >= 0");
  if (c.vis_every < 0 || c.checkpoint_every < 0) bad("--vis-every and --checkpoint-every must be >= 0");
  if (c.eval_every < 0) bad("--eval-every must be >= 0, got " + std::to_string(c.eval_every));
  if (c.supervised_depth && c.oracle_depth) bad("--supervised-depth and --oracle-depth exclude each other");
  if (c.out.empty()) bad("--out must not be empty");
  const LossWeights& w = c.options.weights;
  for (double v : {w.reconstruction, w.geometric, w.smoothness, w.translation, w.height})
    if (!(v >= 0) || !std::isfinite(v)) bad("loss weights must be finite and >= 0");
  if (c.disparity != "sigmoid" && c.disparity != "softplus")
    bad("--disparity must be 'sigmoid' or 'softplus', got '" + c.disparity + "'");
  if (c.data.max_instances < 1 && flags_of(c.variant).instances)
    bad("variant '" + std::string(name_of(c.variant)) + "' uses instances: --mni must be >= 1");
  if (c.dist.world_size < 1) bad("--world-size must be >= 1, got " + std::to_string(c.dist.world_size));
  if (c.dist.rank < 0 || c.dist.rank >= c.dist.world_size)
    bad("--rank must be in 0 .. world size - 1 = " + std::to_string(c.dist.world_size - 1) + ", got " +
        std::to_string(c.dist.rank));
  if (c.dist.check_every < 0) bad("--check-every must be >= 0, got " + std::to_string(c.dist.check_every));
  if (c.sampler != "auto" && c.sampler != "shuffle" && c.sampler != "epoch")
    bad("--sampler must be 'auto', 'shuffle' or 'epoch', got '" + c.sampler + "'");
  if (c.sampler == "shuffle" && c.dist.world_size > 1)
    bad("--sampler shuffle is one process's order; with --world-size " + std::to_string(c.dist.world_size) +
        " use --sampler epoch (the default)");
  if (c.batch_norm != "batch" && c.batch_norm != "frozen" && c.batch_norm != "sync")
    bad("--batch-norm must be 'batch', 'sync' or 'frozen', got '" + c.batch_norm + "'");
}

/// --batch-norm frozen: every BatchNorm layer in eval mode (its running statistics; no update).
void apply_batch_norm_mode(Model& model, const std::string& mode) {
  if (mode != "frozen") return;
  for (const auto& m : model->modules(/*include_self=*/false))
    if (auto* bn = m->as<torch::nn::BatchNorm2d>()) bn->eval();
}

/// What every rank must agree on (Distributed::check_same_options): everything that changes the
/// computation, not where the outputs go or how many threads a rank uses.
std::vector<std::pair<std::string, std::string>> options_fingerprint(const TrainConfig& c) {
  std::vector<std::pair<std::string, std::string>> f;
  const auto add = [&](const char* k, const auto& v) {
    std::ostringstream os;
    os.precision(17);
    os << v;
    f.emplace_back(k, os.str());
  };
  const DataConfig& d = c.data;
  add("--variant", name_of(c.variant));
  add("--size", std::to_string(d.width) + "x" + std::to_string(d.height));
  add("--batch-size", c.batch_size);
  add("--steps", c.steps);
  add("--lr", c.lr);
  add("betas", std::to_string(c.beta1) + "," + std::to_string(c.beta2));
  add("--lr-decay-epochs", c.lr_decay_epochs);
  add("--epoch-size", c.epoch_size);
  add("--height-prior", c.height_prior_init);
  add("height prior lr scale", c.height_prior_lr_scale);
  add("--pose-lr-scale", c.pose_lr_scale);
  add("--pose-order", c.pose_order);
  add("--disparity", c.disparity);
  add("--seed", c.seed);
  add("--sampler", c.sampler);
  add("--batch-norm", c.batch_norm);
  add("--data", d.data.empty() ? std::string("(synthetic)") : d.data);
  add("--mni", d.max_instances);
  add("--association", d.association);
  add("--iou", d.iou_threshold);
  add("--no-augment", d.augment ? "no" : "yes");
  add("--synthetic-*", std::to_string(d.synthetic_scenes) + " scenes " + std::to_string(d.synthetic_frames) +
                           " frames " + std::to_string(d.synthetic_objects) + " objects seed " +
                           std::to_string(d.synthetic_seed) + " aa " + std::to_string(d.synthetic_supersampling));
  const Options& o = c.options;
  const LossWeights& w = o.weights;
  std::ostringstream ws;
  ws.precision(17);
  ws << w.reconstruction << "," << w.geometric << "," << w.smoothness << "," << w.translation << "," << w.height;
  add("--weights", ws.str());
  std::ostringstream os;
  os << int(o.intrinsics) << " " << o.min_depth << " " << int(o.padding) << " " << o.upsample << " "
     << int(o.splat_rounding) << " " << int(o.forward_image) << " " << o.detach_forward_warp << " "
     << int(o.mask_rounding) << " " << int(o.background_validity) << " " << int(o.object_motion) << " "
     << int(o.photometric) << " " << o.ssim_gamma << " " << int(o.reconstruction_support) << " " << int(o.smoothness)
     << " " << o.height_detach_mean_depth << " " << int(o.pixel_height) << " " << o.translation_prior_constant << " "
     << int(o.geometric_support);
  add("--preset and the objective's options", os.str());
  add("--resume", c.resume ? "yes" : "no");
  add("--time-limit", c.time_limit_s);
  add("--oracle-depth", std::string(c.oracle_depth ? "yes " : "no ") + std::to_string(c.oracle_depth_scale));
  add("--supervised-depth", c.supervised_depth ? "yes" : "no");
  add("--overfit-batch", c.overfit_batch ? "yes" : "no");
  add("--dist-timeout", c.dist.timeout_s);
  add("--bucket-mb", c.dist.bucket_mb);
  add("--check-every", c.dist.check_every);
  return f;
}

bool all_finite(Model& model) {
  for (const auto& p : model->parameters())
    if (!torch::isfinite(p).all().item<bool>()) return false;
  return true;
}

EvalResult evaluate_model(Model& model, const std::vector<EvalFrame>& frames, EvalResult* constant = nullptr) {
  torch::NoGradGuard ng;
  const bool was_training = model->is_training();
  model->eval();
  DepthEvaluator ev, ev_constant;
  const std::size_t chunk = 8;
  for (std::size_t i = 0; i < frames.size(); i += chunk) {
    std::vector<Tensor> imgs;
    const std::size_t n = std::min(chunk, frames.size() - i);
    for (std::size_t j = 0; j < n; ++j) {
      const auto& im = frames[i + j].image;
      imgs.push_back(torch::from_blob(const_cast<float*>(im.data()), {3, im.shape()[1], im.shape()[2]}).clone());
    }
    const Tensor disp = model->depth->disparity(torch::stack(imgs));
    for (std::size_t j = 0; j < n; ++j) {
      const auto& fr = frames[i + j];
      const int64_t H0 = fr.depth.shape()[0], W0 = fr.depth.shape()[1];
      const Tensor d = torch::nn::functional::interpolate(
          disp.narrow(0, static_cast<int64_t>(j), 1),
          torch::nn::functional::InterpolateFuncOptions().size(std::vector<int64_t>{H0, W0}).mode(torch::kBilinear).align_corners(false));
      const Tensor depth = (1.0 / d).contiguous();
      const std::uint8_t* motion = fr.motion.empty() ? nullptr : fr.motion.data();
      ev.add(depth.data_ptr<float>(), fr.depth.data(), fr.object.data(), H0 * W0, motion);
      if (constant) {
        const std::vector<float> one(static_cast<std::size_t>(H0 * W0), 1.0f);
        ev_constant.add(one.data(), fr.depth.data(), fr.object.data(), H0 * W0, motion);
      }
    }
  }
  if (was_training) model->train();
  if (constant) *constant = ev_constant.result();
  return ev.result();
}

/// The Ego-PoseNet's odometry on the held-out sequences (metrics.hpp, OdometryMetrics): P_{i->i+1} =
/// Ego-PoseNet(I_i, I_{i+1}) of every consecutive pair, the frames normalised, without masks.
OdometryMetrics evaluate_odometry(Model& model, const std::vector<EvalSequence>& sequences) {
  if (sequences.empty()) return {};
  torch::NoGradGuard ng;
  const bool was_training = model->is_training();
  model->eval();
  std::vector<eval::Trajectory> gt;
  std::vector<std::vector<eval::PoseVector>> rel;
  const int64_t chunk = 16;
  for (const EvalSequence& s : sequences) {
    std::vector<Tensor> frames;
    for (const auto& im : s.images)
      frames.push_back(normalize_image(torch::from_blob(const_cast<float*>(im.data()), {1, 3, im.shape()[1], im.shape()[2]})));
    const Tensor all = torch::cat(frames);
    const int64_t F = all.size(0);
    std::vector<eval::PoseVector> xi;
    for (int64_t i = 0; i + 1 < F; i += chunk) {
      const int64_t n = std::min(chunk, F - 1 - i);
      const Tensor p = model->ego->forward(all.narrow(0, i, n), all.narrow(0, i + 1, n)).to(torch::kDouble).contiguous();
      const auto a = p.accessor<double, 2>();
      for (int64_t j = 0; j < n; ++j) {
        eval::PoseVector v;
        for (int k = 0; k < 6; ++k) v(k) = a[j][k];
        xi.push_back(v);
      }
    }
    eval::Trajectory T;
    for (const io::Matrix34d& M : s.camera_to_world) T.push_back(eval::Pose::from_matrix(M));
    gt.push_back(std::move(T));
    rel.push_back(std::move(xi));
  }
  if (was_training) model->train();
  return odometry_metrics(gt, rel);
}

void write_text_file(const std::string& path, const std::string& text) {
  std::ofstream f(path, std::ios::trunc);
  if (!f) throw std::runtime_error("cannot write '" + path + "'");
  f << text;
}

}  // namespace

// ------------------------------------------------------------------------------------------------
// train

TrainResult train_model(const TrainConfig& config) {
  validate(config);
  const auto t_start = std::chrono::steady_clock::now();
  set_threads(config.threads);
  const VariantFlags flags = flags_of(config.variant);
  TrainResult result;

  // Data-parallel training (distributed.hpp): only with several processes; rank 0 alone writes.
  const std::string ckpt = join_path(config.out, "checkpoint.pt");
  std::unique_ptr<Distributed> dist;
  if (config.dist.world_size > 1) {
    dist = std::make_unique<Distributed>(config.dist);
    dist->check_same_options("options", options_fingerprint(config));
    if (config.batch_norm == "sync") dist->synchronise_batch_norm();  // one process: "sync" is "batch"
  }
  const int rank = dist ? dist->rank() : 0, world = dist ? dist->world_size() : 1;
  const bool lead = rank == 0;
  // "auto": epoch for several processes; for one, shuffle, or a resumed checkpoint's sampler.
  std::string sampler = config.sampler != "auto" ? config.sampler : world > 1 ? "epoch" : "shuffle";
  const bool sampler_from_checkpoint = config.sampler == "auto" && world == 1;

  DataConfig dc = config.data;
  dc.load_depth = config.oracle_depth || config.supervised_depth;
  dc.verbose = dc.verbose && lead;
  if (dist && !lead) dist->wait_for(0, "prepare the data");  // one process generates the synthetic data
  Dataset data(dc, flags.instances);
  if (dist && lead) dist->wait_for(0, "prepare the data");
  if (dc.verbose) std::fprintf(stderr, "== data: %s\n", data.describe().c_str());
  if (lead) fs::create_directories(config.out);
  if (lead && config.write_pictures) fs::create_directories(join_path(config.out, "pictures"));

  torch::manual_seed(config.seed);
  Model model(config.disparity, config.height_prior_init);
  model->train();
  apply_batch_norm_mode(model, config.batch_norm);
  // Three Adam groups: DepthNet, p_h (lr x height_prior_lr_scale), the two PoseNets (lr x pose_lr_scale).
  std::vector<Tensor> depth_params, pose_params;
  for (const auto& p : model->named_parameters()) {
    if (p.key() == "height_prior") continue;
    (p.key().rfind("depth_net.", 0) == 0 ? depth_params : pose_params).push_back(p.value());
  }
  const auto adam = [&](double scale) {
    return std::make_unique<torch::optim::AdamOptions>(
        torch::optim::AdamOptions(config.lr * scale).betas({config.beta1, config.beta2}));
  };
  std::vector<torch::optim::OptimizerParamGroup> groups;
  groups.emplace_back(depth_params, adam(1.0));
  groups.emplace_back(std::vector<Tensor>{model->height_prior}, adam(config.height_prior_lr_scale));
  groups.emplace_back(pose_params, adam(config.pose_lr_scale));
  torch::optim::Adam optim(std::move(groups), torch::optim::AdamOptions(config.lr).betas({config.beta1, config.beta2}));

  TrainState st;
  st.rng = Rng(config.seed * 0x9E3779B97F4A7C15ull + 1);
  st.sampler = sampler;
  if (config.resume) {
    if (fs::is_regular_file(ckpt)) {
      st = load_checkpoint(ckpt, config, model, optim);
      if (sampler_from_checkpoint) sampler = st.sampler;
      if (st.sampler != sampler)
        throw std::invalid_argument("checkpoint '" + ckpt + "' was written with --sampler " + st.sampler +
                                    ", this run has --sampler " + sampler +
                                    (sampler == "epoch" ? " (a --world-size > 1 run continues only a run trained with --sampler epoch)"
                                                        : ""));
      result.checkpoint = ckpt;
      if (dc.verbose) std::fprintf(stderr, "== resumed from %s at step %lld\n", ckpt.c_str(), static_cast<long long>(st.step));
    } else if (dc.verbose) {
      std::fprintf(stderr, "== --resume: no checkpoint at %s yet, starting from scratch\n", ckpt.c_str());
    }
  }

  // Every rank starts from rank 0's weights (and resumed at the same step, from the same checkpoint).
  std::vector<Tensor> params = model->parameters();  // p_h included
  std::vector<Tensor> buffers = model->buffers();
  if (dist) {
    dist->check_same_options("resume", {{"the resumed step (each rank reads OUT/checkpoint.pt; on several machines "
                                         "OUT must be shared or the checkpoint copied)",
                                         std::to_string(st.step) + " sample " + std::to_string(st.sample_pos)}});
    std::vector<Tensor> all = params;
    all.insert(all.end(), buffers.begin(), buffers.end());
    dist->broadcast(all, "initial parameters");
  }

  TorchObjective objective(config.options, step_config(config.variant, config.pose_order == "temporal"));
  const int64_t B = config.batch_size, global_batch = B * world;
  const bool epoch_sampler = sampler == "epoch";
  EpochSampler epoch_order(config.seed, data.num_samples());
  const int64_t epoch_size = config.epoch_size > 0 ? config.epoch_size
                                                   : std::max<int64_t>(1, data.num_samples() / global_batch);
  const std::string csv_path = join_path(config.out, "log.csv");
  if (lead) prepare_csv(csv_path, kCsvHeader, st.step);
  std::ofstream csv;
  if (lead) csv.open(csv_path, std::ios::app);
  // Data-parallel runs: OUT/distributed.csv, a row per step (rank 0).
  std::ofstream dist_csv;
  if (dist && lead) {
    const std::string path = join_path(config.out, "distributed.csv");
    const char* header = "step,world_size,global_batch,seconds,communication_seconds,bytes_all_reduced,checksum";
    prepare_csv(path, header, st.step);
    dist_csv.open(path, std::ios::app);
  }
  // --eval-every: held-out metrics during training (row "step" = steps done; evaluation runs in
  // eval mode without gradients and draws no random numbers, so it leaves the training unchanged).
  std::vector<EvalFrame> eval_frames;
  std::vector<EvalSequence> eval_sequences;
  std::ofstream eval_csv;
  if (config.eval_every > 0 && lead) {
    eval_frames = data.eval_frames();
    eval_sequences = data.eval_sequences();
    if (eval_frames.empty()) {
      if (dc.verbose) std::fprintf(stderr, "== --eval-every: no held-out frames with ground-truth depth\n");
    } else {
      const std::string eval_path = join_path(config.out, "eval_log.csv");
      prepare_csv(eval_path, kEvalCsvHeader, st.step + 1);
      eval_csv.open(eval_path, std::ios::app);
    }
  }
  Progress progress(st.step, config.steps, config.progress && lead);
  if (dc.verbose)
    std::fprintf(stderr,
                 "== training '%s' %lldx%lld, batch %lld, steps %lld -> %lld (%lld per epoch), %d threads, "
                 "weights r,g,s,t,h %g,%g,%g,%g,%g, log %s\n",
                 name_of(config.variant), static_cast<long long>(dc.width), static_cast<long long>(dc.height),
                 static_cast<long long>(B), static_cast<long long>(st.step), static_cast<long long>(config.steps),
                 static_cast<long long>(epoch_size), at::get_num_threads(), config.options.weights.reconstruction,
                 config.options.weights.geometric, config.options.weights.smoothness, config.options.weights.translation,
                 config.options.weights.height, csv_path.c_str());
  if (dc.verbose && dist)
    std::fprintf(stderr,
                 "== data-parallel: %d processes x batch %lld = global batch %lld (sampler %s, from sample %lld), "
                 "gradients all-reduced over Gloo at %s:%d in buckets of %g MB; OUT/distributed.csv\n",
                 world, static_cast<long long>(B), static_cast<long long>(global_batch), sampler.c_str(),
                 static_cast<long long>(st.sample_pos), config.dist.master_addr.c_str(), config.dist.master_port,
                 config.dist.bucket_mb);

  const auto write_checkpoint = [&]() {
    if (!lead) return;
    save_checkpoint(ckpt, config, model, optim, st);
    result.checkpoint = ckpt;
  };
  BatchTensors last_batch, fixed_batch;
  StepResult last_pictures;
  bool have_pictures = false;
  // Steps in a row whose batch had (almost) no pixel in view: see the warning below.
  constexpr double kOutOfViewFraction = 0.01;
  constexpr int64_t kOutOfViewSteps = 20;
  int64_t steps_out_of_view = 0;
  while (st.step < config.steps) {
    bool time_up = config.time_limit_s > 0 &&
                   std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count() > config.time_limit_s;
    if (dist && config.time_limit_s > 0) time_up = dist->sum({time_up ? 1.0 : 0.0}, "time limit")[0] > 0;
    if (time_up) {
      progress.finish_line();
      if (dc.verbose) std::fprintf(stderr, "== time limit reached at step %lld\n", static_cast<long long>(st.step));
      break;
    }
    const auto t0 = std::chrono::steady_clock::now();
    // The next B samples of the shuffled order (reshuffled when used up).
    std::vector<int64_t> ids;
    std::vector<Rng> sample_rngs;  // the epoch sampler's per-sample augmentation
    if (dist && config.batch_norm == "batch") dist->broadcast(buffers, "BatchNorm buffers");  // as DDP does
    while (epoch_sampler && static_cast<int64_t>(ids.size()) < B && !(config.overfit_batch && fixed_batch.K.defined())) {
      const int64_t pos = st.sample_pos + rank + world * static_cast<int64_t>(ids.size());
      ids.push_back(epoch_order.sample(pos));
      sample_rngs.push_back(epoch_order.augmentation(pos));
    }
    while (!epoch_sampler && static_cast<int64_t>(ids.size()) < B && !(config.overfit_batch && fixed_batch.K.defined())) {
      if (st.perm_pos >= static_cast<int64_t>(st.perm.size())) {
        st.perm.resize(static_cast<std::size_t>(data.num_samples()));
        std::iota(st.perm.begin(), st.perm.end(), 0);
        for (int64_t i = data.num_samples() - 1; i > 0; --i) std::swap(st.perm[i], st.perm[st.rng.below(i + 1)]);
        st.perm_pos = 0;
      }
      ids.push_back(st.perm[static_cast<std::size_t>(st.perm_pos++)]);
    }
    const auto load = [&] { return to_tensors(epoch_sampler ? data.batch(ids, sample_rngs) : data.batch(ids, st.rng)); };
    if (config.overfit_batch && !fixed_batch.K.defined()) fixed_batch = load();
    const BatchTensors bt = config.overfit_batch ? fixed_batch : load();
    // Epochs of the lr decay: of steps, or with the epoch sampler (and no --epoch-size) of samples.
    const int64_t epoch = epoch_sampler && config.epoch_size == 0 ? st.sample_pos / std::max<int64_t>(1, data.num_samples())
                                                                   : st.step / epoch_size;
    const double lr = config.lr * (config.lr_decay_epochs > 0 ? std::pow(0.5, double(epoch / config.lr_decay_epochs)) : 1.0);
    static_cast<torch::optim::AdamOptions&>(optim.param_groups()[0].options()).lr(lr);
    static_cast<torch::optim::AdamOptions&>(optim.param_groups()[1].options()).lr(lr * config.height_prior_lr_scale);
    static_cast<torch::optim::AdamOptions&>(optim.param_groups()[2].options()).lr(lr * config.pose_lr_scale);

    const bool pictures = config.write_pictures && !config.supervised_depth && config.vis_every > 0 &&
                          (st.step + 1) % config.vis_every == 0;
    optim.zero_grad();
    StepResult r;
    std::string failure;
    try {
      r = config.supervised_depth ? supervised_depth_step(model, bt)
                                  : run_step(model, objective, bt, pictures || st.step + 1 == config.steps,
                                             config.oracle_depth_scale, config.pose_order == "temporal");
    } catch (const std::invalid_argument& e) {
      // The data and the configuration were checked before the first step: what the library
      // rejects now are non-finite numbers (poses, intrinsics after augmentation, ...).
      failure = e.what();
      r.loss = torch::full({}, std::nan(""));
    }
    double loss = r.loss.item<double>();
    if (st.step == config.inject_nan_at_step) loss = std::nan("");
    StepLog log;
    log.step = st.step;
    log.epoch = epoch;
    log.lr = lr;
    log.loss = loss;
    log.reconstruction = r.terms.reconstruction;
    log.geometric = r.terms.geometric;
    log.smoothness = r.terms.smoothness;
    log.translation = r.terms.translation;
    log.height = r.terms.height;
    log.instances = r.obj_instances;
    log.ego_translation = r.ego_t;
    log.ego_forward = r.ego_forward;
    log.obj_translation = r.obj_t;
    log.mean_depth = r.mean_depth;
    log.valid_fraction = r.valid_fraction;
    // With M^ (eq. 14) empty every masked mean of the objective is 0: nothing is learnt, and a
    // network that has moved every pixel out of view gets no gradient back (docs/experiments.md,
    // "alternatives to the recommended configuration").
    steps_out_of_view = r.valid_fraction < kOutOfViewFraction ? steps_out_of_view + 1 : 0;
    if (lead && steps_out_of_view == kOutOfViewSteps) {
      progress.finish_line();
      std::fprintf(stderr,
                   "insta_dm_train: warning: at step %lld, for %lld steps in a row, under %g%% of the pixels stayed in "
                   "view (valid fraction %g): the losses are 0 and nothing is learnt. The ego-motion has left the "
                   "image; train again with a smaller --lr or --pose-lr-scale.\n",
                   static_cast<long long>(st.step), static_cast<long long>(kOutOfViewSteps), 100 * kOutOfViewFraction,
                   r.valid_fraction);
    }
    log.ego_motion_cos = r.motion.ego_cos;
    log.ego_motion_scale = r.motion.ego_scale;
    log.obj_motion_cos = r.motion.obj_cos;
    log.obj_motion_ratio = r.motion.obj_ratio;
    log.parked_motion_ratio = r.motion.parked_ratio;
    log.group_motion_cos = r.motion.group_cos;
    log.group_motion_ratio = r.motion.group_ratio;
    bool finite = std::isfinite(loss);
    if (finite) r.loss.backward();
    int64_t bytes_reduced = 0;
    if (dist) {
      // One small all-reduce: whether every rank's loss is finite, the global mean of the loss terms,
      // and which parameters have a gradient anywhere; then the gradients, averaged.
      std::vector<double> v = {finite ? 0.0 : 1.0, finite ? loss : 0.0, r.terms.reconstruction, r.terms.geometric,
                               r.terms.smoothness, r.terms.translation, r.terms.height};
      for (const Tensor& p : params) v.push_back(p.grad().defined() ? 1.0 : 0.0);
      const std::vector<double> g = dist->sum(v, "loss terms");
      if (g[0] > 0) {
        if (finite) failure = "the loss of " + std::to_string(int64_t(g[0])) + " other rank(s) was not finite";
        finite = false;
      } else {
        double* terms[6] = {&log.loss, &log.reconstruction, &log.geometric, &log.smoothness, &log.translation, &log.height};
        for (int k = 0; k < 6; ++k) *terms[k] = g[static_cast<std::size_t>(1 + k)] / double(world);
        loss = log.loss;
        std::vector<bool> defined(params.size());
        for (std::size_t k = 0; k < params.size(); ++k) defined[k] = g[7 + k] > 0;
        bytes_reduced = dist->average_gradients(params, defined);
      }
    }
    if (finite) {
      optim.step();
      finite = all_finite(model);
      if (!finite) failure = "the weights became non-finite in the optimiser step";
    }
    if (!finite) {
      progress.finish_line();
      std::fprintf(stderr,
                   "insta_dm_train: the loss became NaN/inf at step %lld (L_r %g, L_g %g, L_s %g, L_t %g, L_h %g)%s%s; "
                   "stopping. The last good checkpoint is %s. Try a smaller --lr.\n",
                   static_cast<long long>(st.step), r.terms.reconstruction, r.terms.geometric, r.terms.smoothness,
                   r.terms.translation, r.terms.height,
                   failure.empty() ? "" : ": ", failure.c_str(),
                   result.checkpoint.empty() ? "(none written yet)" : result.checkpoint.c_str());
      result.stopped_on_nan = true;
      result.log.push_back(log);
      if (lead) append_csv(csv, log);
      break;
    }
    int64_t checksum = 0;
    if (dist && config.dist.check_every > 0 && (st.step + 1) % config.dist.check_every == 0)
      checksum = dist->check_replicas(params, st.step);
    log.height_prior = model->height_prior.item<double>();
    log.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    ++st.step;
    if (epoch_sampler) st.sample_pos += global_batch;
    result.log.push_back(log);
    if (lead) append_csv(csv, log);
    if (dist_csv.is_open()) {
      char row[200];
      std::snprintf(row, sizeof row, "%lld,%d,%lld,%.4f,%.4f,%lld,%016llx\n", static_cast<long long>(log.step), world,
                    static_cast<long long>(global_batch), log.seconds, dist->take_communication_seconds(),
                    static_cast<long long>(bytes_reduced), static_cast<unsigned long long>(checksum));
      dist_csv << row;
      dist_csv.flush();
    }
    progress.update(log);
    if (!config.supervised_depth && (pictures || st.step == config.steps)) {
      last_batch = bt;
      last_pictures = r;
      have_pictures = true;
    }
    if (pictures && lead) {
      char name[64];
      std::snprintf(name, sizeof name, "step_%06lld.png", static_cast<long long>(st.step));
      write_step_picture(join_path(join_path(config.out, "pictures"), name), bt, r);
    }
    if (eval_csv.is_open() && st.step % config.eval_every == 0) {
      result.eval_history.emplace_back(st.step, evaluate_model(model, eval_frames));
      result.eval_history.back().second.odometry = evaluate_odometry(model, eval_sequences);
      append_eval_csv(eval_csv, st.step, result.eval_history.back().second);
      apply_batch_norm_mode(model, config.batch_norm);  // evaluate_model restores train mode
    }
    if (config.checkpoint_every > 0 && st.step % config.checkpoint_every == 0) write_checkpoint();
  }
  if (dist) {
    dist->finish();  // every rank got here: the others may leave, rank 0 writes and evaluates
    if (!lead) {
      result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
      return result;
    }
  }
  if (!config.dump_parameters.empty()) {
    std::vector<Tensor> flat;
    for (const Tensor& p : params) flat.push_back(p.detach().reshape({-1}).to(torch::kFloat32));
    const Tensor all = torch::cat(flat).contiguous();
    io::write_npy<float>(config.dump_parameters, all.data_ptr<float>(), {all.numel()});
  }
  if (!result.stopped_on_nan) {
    write_checkpoint();
    if (config.write_pictures && have_pictures)
      write_step_picture(join_path(config.out, "pictures/last.png"), last_batch, last_pictures);
    if (config.evaluate_at_end) {
      if (eval_frames.empty()) eval_frames = data.eval_frames();  // already read for --eval-every
      const std::vector<EvalFrame>& frames = eval_frames;
      if (frames.empty()) {
        if (dc.verbose) std::fprintf(stderr, "== no held-out frames with ground-truth depth: no evaluation\n");
      } else {
        result.eval = evaluate_model(model, frames, &result.eval_constant);
        if (eval_sequences.empty()) eval_sequences = data.eval_sequences();  // already read for --eval-every
        result.eval.odometry = evaluate_odometry(model, eval_sequences);
        result.evaluated = true;
        write_text_file(join_path(config.out, "eval.json"), eval_json(result.eval) + "\n");
        write_text_file(join_path(config.out, "eval_constant.json"), eval_json(result.eval_constant) + "\n");
        const std::string table = format_metrics_table(result.eval);
        write_text_file(join_path(config.out, "eval.txt"), table);
        if (dc.verbose) {
          std::fprintf(stderr, "== evaluation on %lld held-out frames (median scaling, 80 m cap):\n%s",
                       static_cast<long long>(frames.size()), table.c_str());
          const EvalResult& k = result.eval_constant;
          std::fprintf(stderr, "   (a constant depth scores AbsRel %.4f all, %.4f background, %.4f object", k.all.abs_rel,
                       k.background.abs_rel, k.object.abs_rel);
          if (k.parked.images > 0 || k.moving.images > 0 || k.with_camera.images > 0)
            std::fprintf(stderr, "; %.4f parked, %.4f moving, %.4f w/ camera", k.parked.abs_rel, k.moving.abs_rel,
                         k.with_camera.abs_rel);
          std::fprintf(stderr, ")\n");
        }
      }
    }
  }
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  if (dc.verbose && result.log.size() >= 20) {
    const std::size_t n = result.log.size(), k = std::max<std::size_t>(5, n / 10);
    double a = 0, b = 0;
    for (std::size_t i = 0; i < k; ++i) {
      a += result.log[i].loss / double(k);
      b += result.log[n - k + i].loss / double(k);
    }
    std::fprintf(stderr, "== loss: mean %.5f over the first %zu steps, %.5f over the last %zu (%+.1f%%); %.0f s\n", a, k,
                 b, k, 100.0 * (b - a) / a, result.seconds);
  }
  return result;
}

// ------------------------------------------------------------------------------------------------
// evaluate, infer

namespace {

struct LoadedModel {
  Model model{nullptr};
  int64_t width = 0, height = 0;
};

LoadedModel load_model(const std::string& path) {
  auto ar = open_checkpoint(path);
  return read_checkpoint_entries(path, [&] {
    LoadedModel lm;
    lm.width = read_int(ar, "width");
    lm.height = read_int(ar, "height");
    lm.model = Model(read_string(ar, "disparity"), 0.02);
    torch::serialize::InputArchive m;
    ar.read("model", m);
    lm.model->load(m);
    lm.model->eval();
    return lm;
  });
}

}  // namespace

EvalResult evaluate(const EvalConfig& config) {
  set_threads(config.threads);
  LoadedModel lm = load_model(config.checkpoint);
  DataConfig dc = config.data;
  dc.width = lm.width;
  dc.height = lm.height;
  Dataset data(dc, false);
  const auto frames = data.eval_frames();
  if (frames.empty())
    throw std::invalid_argument("'" + data.root() + "' has no held-out (val.txt) frames with ground-truth depth/*.npy");
  EvalResult r = evaluate_model(lm.model, frames);
  r.odometry = evaluate_odometry(lm.model, data.eval_sequences());
  if (!config.json.empty()) write_text_file(config.json, eval_json(r) + "\n");
  return r;
}

std::vector<std::string> infer(const InferConfig& config) {
  if (config.images.empty()) throw std::invalid_argument("infer: no input images given");
  set_threads(config.threads);
  LoadedModel lm = load_model(config.checkpoint);
  fs::create_directories(config.out_dir);
  std::vector<std::string> written;
  torch::NoGradGuard ng;
  for (const std::string& path : config.images) {
    insta_dm::Tensor<float, 3> img;
    try {
      img = io::read_image(path);
    } catch (const std::exception& e) {
      throw std::invalid_argument(e.what());
    }
    const int64_t H0 = img.shape()[1], W0 = img.shape()[2];
    const insta_dm::Tensor<float, 3> small = resize_picture(img, lm.height, lm.width);
    const torch::Tensor x = torch::from_blob(const_cast<float*>(small.data()), {1, 3, lm.height, lm.width}).clone();
    const torch::Tensor disp = torch::nn::functional::interpolate(
        lm.model->depth->disparity(x),
        torch::nn::functional::InterpolateFuncOptions().size(std::vector<int64_t>{H0, W0}).mode(torch::kBilinear).align_corners(false));
    const torch::Tensor depth = (1.0 / disp[0][0]).contiguous();
    const std::string stem = join_path(config.out_dir, fs::path(path).stem().string() + "_depth");
    io::write_npy<float>(stem + ".npy", depth.data_ptr<float>(), {H0, W0});
    write_png(stem + ".png", depth_picture(depth));
    written.push_back(stem + ".png");
    written.push_back(stem + ".npy");
  }
  return written;
}

// ------------------------------------------------------------------------------------------------
// ablation

std::string format_ablation_table(const std::vector<AblationRow>& rows) {
  // The paper's Table 3 (KITTI Eigen split) beside ours, for orientation only.
  static const double paper[6][3] = {{0.156, 0.142, 0.396}, {0.137, 0.124, 0.309}, {0.151, 0.138, 0.377},
                                     {0.146, 0.131, 0.362}, {0.143, 0.133, 0.285}, {0.124, 0.119, 0.178}};
  std::ostringstream os;
  char buf[256];
  std::snprintf(buf, sizeof buf, "%-12s %-5s %-5s %-8s | %-22s | %-7s | %-15s | %-22s | %8s %7s\n", "config", "inst",
                "geo", "objects", "AbsRel all / bg / obj", "w/ cam", "ATE 3f / Sim(3)", "paper (KITTI)", "loss", "time");
  os << buf;
  // AbsRel of the objects that move with the camera (synthetic data only; "-" elsewhere).
  const auto with_camera = [](const EvalResult& e) {
    char c[16] = "-";
    if (e.with_camera.images > 0) std::snprintf(c, sizeof c, "%6.4f", e.with_camera.abs_rel);
    return std::string(c);
  };
  // The Ego-PoseNet's snippet ATE (3 frames) and full-trajectory Sim(3) ATE, in metres ("-" without poses).
  const auto ate = [](const EvalResult& e) {
    char c[32] = "-";
    if (e.odometry.evaluated) std::snprintf(c, sizeof c, "%6.4f %6.3f", e.odometry.snippet3_mean, e.odometry.ate_rmse);
    return std::string(c);
  };
  for (const auto& r : rows) {
    const VariantFlags f = flags_of(r.variant);
    const int i = static_cast<int>(r.variant);
    std::snprintf(buf, sizeof buf,
                  "%-12s %-5s %-5s %-8s | %6.4f %6.4f %6.4f   | %-7s | %-15s | %6.3f %6.3f %6.3f   | %8.4f %6.0fs\n",
                  name_of(r.variant), f.instances ? "yes" : "-", f.geometric ? "yes" : "-",
                  f.instances ? (f.forward_objects ? "forward" : "inverse") : "-", r.eval.all.abs_rel,
                  r.eval.background.abs_rel, r.eval.object.abs_rel, with_camera(r.eval).c_str(), ate(r.eval).c_str(), paper[i][0],
                  paper[i][1], paper[i][2], r.final_loss, r.seconds);
    os << buf;
  }
  if (!rows.empty()) {
    // The same held-out frames scored for a constant depth: what a network that learnt no
    // structure gets (median scaling makes every constant equivalent).
    const EvalResult& k = rows.front().eval_constant;
    std::snprintf(buf, sizeof buf, "%-12s %-5s %-5s %-8s | %6.4f %6.4f %6.4f   | %-7s | %-15s |\n", "(constant)", "", "",
                  "", k.all.abs_rel, k.background.abs_rel, k.object.abs_rel, with_camera(k).c_str(), "-");
    os << buf;
  }
  return os.str();
}

std::vector<AblationRow> ablation(const AblationConfig& config) {
  if (config.variants.empty()) throw std::invalid_argument("ablation: no variants given");
  std::vector<AblationRow> rows;
  std::string json = "[\n";
  for (Variant v : config.variants) {
    TrainConfig c = config.base;
    c.variant = v;
    c.out = join_path(config.base.out, name_of(v));
    c.evaluate_at_end = true;
    if (c.data.verbose) std::fprintf(stderr, "\n==== ablation: %s\n", name_of(v));
    const TrainResult tr = train_model(c);
    if (tr.stopped_on_nan) throw std::runtime_error(std::string("ablation: variant '") + name_of(v) + "' diverged (NaN)");
    if (!tr.evaluated) throw std::invalid_argument("ablation: the data has no held-out frames with ground-truth depth");
    AblationRow row{v, tr.eval, tr.eval_constant, tr.log.empty() ? 0.0 : tr.log.back().loss, tr.seconds};
    rows.push_back(row);
    json += std::string(rows.size() > 1 ? ",\n" : "") + "  {\"variant\": \"" + name_of(v) + "\", \"eval\": " +
            eval_json(tr.eval) + ", \"final_loss\": " + std::to_string(row.final_loss) + ", \"seconds\": " +
            std::to_string(row.seconds) + "}";
  }
  if (!rows.empty()) json += ",\n  {\"variant\": \"constant depth\", \"eval\": " + eval_json(rows.front().eval_constant) + "}";
  json += "\n]\n";
  fs::create_directories(config.base.out);
  write_text_file(join_path(config.base.out, "ablation.json"), json);
  write_text_file(join_path(config.base.out, "ablation.txt"), format_ablation_table(rows));
  return rows;
}

}  // namespace insta_dm::train
