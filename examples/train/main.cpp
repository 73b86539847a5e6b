// insta_dm_train_minimal: the complete method of "Instance-wise Depth and Motion Learning from
// Monocular Videos" in a minimal LibTorch training loop, read end to end in one sitting:
//   the data    synthetic driving scenes rendered in memory by the library (insta_dm/synthetic/),
//               three-frame samples (t-1, t, t+1) with instance masks whose channel k is object k;
//   the step    step.cpp: DepthNet, Ego-PoseNet, stage A, Obj-PoseNet, stage B (paper §3, Fig. 5),
//               with L of eq. 1 computed and differentiated by the library (objective_fn.hpp);
//   the loop    Adam (beta 0.9, 0.999, lr 1e-4; p_h at a tenth), a loss line every few steps, and
//               the depth error of the target frames against the renderer's true depth.
// The application around it (apps/train: checkpoints, evaluation, inference, the ablation of
// Table 3, KITTI-VIS data, pictures, diagnostics) runs this same step.
//
//   insta_dm_train_minimal [steps=200] [threads=2] [width=208] [height=64]
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <torch/torch.h>

#include <insta_dm/options.hpp>
#include <insta_dm/parallel.hpp>
#include <insta_dm/synthetic/render.hpp>
#include <insta_dm/synthetic/scene.hpp>

#include "step.hpp"

namespace {

using namespace insta_dm;
using namespace insta_dm::train;
using torch::Tensor;

/// One rendered frame: image (3, H, W), depth (1, H, W) in metres, masks (N, H, W).
struct Frame {
  Tensor image, depth, masks;
};

/// Every frame of a few synthetic scenes, and which (scene, t) start a three-frame sample.
struct Dataset {
  std::vector<std::vector<Frame>> scenes;
  std::vector<Eigen::Matrix3d> K;
  Index objects = 0;
};

Dataset render_dataset(Index scenes, Index frames, Index objects, Index width, Index height) {
  Dataset data;
  data.objects = objects;
  for (Index s = 0; s < scenes; ++s) {
    synthetic::SceneConfig config;
    config.width = width;
    config.height = height;
    config.num_frames = frames;
    config.num_objects = objects;
    config.seed = static_cast<std::uint64_t>(s) + 1;
    const synthetic::Scene scene = synthetic::make_scene(config);
    std::vector<Frame> out;
    for (Index t = 0; t < frames; ++t) {
      Frame f{torch::empty({3, height, width}), torch::empty({1, height, width}), torch::zeros({objects, height, width})};
      insta_dm::Tensor<std::int32_t, 2> ids({height, width});
      synthetic::render_frame<float>(scene, t,
                                     {TensorView<float, 3>(f.image.data_ptr<float>(), {3, height, width}),
                                      TensorView<float, 2>(f.depth.data_ptr<float>(), {height, width}), ids.view(), {}});
      auto m = f.masks.accessor<float, 3>();
      for (Index y = 0; y < height; ++y)
        for (Index x = 0; x < width; ++x)
          if (const int id = ids(y, x); id > 0) m[id - 1][y][x] = 1.0f;  // channel k - 1 = object k
      out.push_back(f);
    }
    data.scenes.push_back(out);
    data.K.push_back(scene.K);
  }
  return data;
}

/// B random samples: frames (t-1, t, t+1) of random scenes; also the true depth of frame t.
StepInput sample_batch(const Dataset& data, int64_t B, Tensor& true_depth) {
  StepInput in;
  std::array<std::vector<Tensor>, 3> image, masks;
  std::vector<Tensor> K, depth;
  for (int64_t b = 0; b < B; ++b) {
    const auto s = static_cast<std::size_t>(torch::randint(static_cast<int64_t>(data.scenes.size()), {1}).item<int64_t>());
    const int64_t t = 1 + torch::randint(static_cast<int64_t>(data.scenes[s].size()) - 2, {1}).item<int64_t>();
    for (int f = 0; f < 3; ++f) {
      const Frame& fr = data.scenes[s][static_cast<std::size_t>(t - 1 + f)];
      image[f].push_back(fr.image);
      masks[f].push_back(fr.masks);
    }
    depth.push_back(data.scenes[s][static_cast<std::size_t>(t)].depth);
    K.push_back(torch::from_blob(const_cast<double*>(data.K[s].data()), {3, 3}, torch::kFloat64).t().to(torch::kFloat32));
  }
  for (int f = 0; f < 3; ++f) {
    in.image[f] = torch::stack(image[f]);
    in.masks[f] = torch::stack(masks[f]);
  }
  in.K = torch::stack(K);
  true_depth = torch::stack(depth);
  return in;
}

/// AbsRel of the predicted depth of the target frames after per-image median scaling (the depth of
/// a monocular method is known up to scale), over the pixels with a true depth below 80 m.
double abs_rel(const Tensor& pred, const Tensor& truth) {
  double sum = 0;
  for (int64_t b = 0; b < pred.size(0); ++b) {
    const Tensor valid = truth[b] < 80;
    const Tensor p = pred[b].index({valid}), g = truth[b].index({valid});
    const Tensor scaled = p * (g.median() / p.median());
    sum += ((scaled - g).abs() / g).mean().item<double>();
  }
  return sum / double(pred.size(0));
}

}  // namespace

int main(int argc, char** argv) {
  const int64_t steps = argc > 1 ? std::atoll(argv[1]) : 200;
  const int threads = argc > 2 ? std::atoi(argv[2]) : 2;
  const Index width = argc > 3 ? std::atoll(argv[3]) : 208, height = argc > 4 ? std::atoll(argv[4]) : 64;
  const int64_t batch = 4;
  if (steps < 1 || threads < 1 || width < 32 || height < 32) {
    std::fprintf(stderr, "usage: %s [steps >= 1] [threads >= 1] [width >= 32] [height >= 32]\n", argv[0]);
    return 2;
  }
  at::set_num_threads(threads);
  insta_dm::set_num_threads(threads);
  torch::manual_seed(0);

  std::printf("rendering 4 synthetic scenes of 12 frames at %lldx%lld ...\n", static_cast<long long>(width),
              static_cast<long long>(height));
  const Dataset data = render_dataset(4, 12, 4, width, height);

  // The paper's configuration: every loss of eq. 1 with its weights, the full method of Table 3.
  Model model("sigmoid", 0.02);
  TorchObjective objective(Options::paper(), step_config(Variant::full, /*temporal_pose=*/true));
  std::vector<torch::Tensor> networks, prior{model->height_prior};
  for (const auto& p : model->named_parameters())
    if (p.key() != "height_prior") networks.push_back(p.value());
  torch::optim::Adam optimiser(
      {torch::optim::OptimizerParamGroup(networks), torch::optim::OptimizerParamGroup(prior)},
      torch::optim::AdamOptions(1e-4).betas({0.9, 0.999}));
  static_cast<torch::optim::AdamOptions&>(optimiser.param_groups()[1].options()).lr(1e-5);

  double first_abs_rel = 0, last_abs_rel = 0;
  for (int64_t step = 1; step <= steps; ++step) {
    torch::Tensor true_depth;
    const StepInput in = sample_batch(data, batch, true_depth);
    optimiser.zero_grad();
    const StepOutput out = training_step(model, objective, in, /*temporal_pose=*/true);
    out.loss.backward();
    optimiser.step();
    const double err = abs_rel(out.depth.narrow(0, batch, batch).detach(), true_depth);
    if (step == 1) first_abs_rel = err;
    last_abs_rel = step > steps - 10 ? last_abs_rel + err / double(std::min<int64_t>(10, steps)) : last_abs_rel;
    if (step == 1 || step % 20 == 0 || step == steps) {
      const ObjectiveTerms& t = objective.terms();
      std::printf("step %4lld  L %.4f  L_r %.4f  L_g %.4f  L_s %.4f  L_t %.4f  L_h %.4f  instances %lld  AbsRel %.3f\n",
                  static_cast<long long>(step), t.total, t.reconstruction, t.geometric, t.smoothness, t.translation,
                  t.height, static_cast<long long>(objective.instances().total()), err);
    }
  }
  std::printf("AbsRel of the target frames: %.3f at the first step, %.3f over the last %lld steps\n", first_abs_rel,
              last_abs_rel, static_cast<long long>(std::min<int64_t>(10, steps)));
  return 0;
}
