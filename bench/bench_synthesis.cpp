// bench_synthesis: forward warp (eq. 3-4) at alpha 2 and 3, and the instance-wise reconstruction
// (eq. 10-18) with 0, 1, 3 and 8 instances per image; forward and forward + backward; and the
// library's share of a training step (the objective of eq. 1 for a target and 2 reference frames,
// 3 instances, forward and backward); float, B = 4, C = 3, 256x832, 1 and 2 OpenMP threads.
//
// Inputs look like driving (as in bench_inverse_warp.cpp): a textured image, depth 3..50 m, an
// ego-motion of ~0.5 m forward with ~0.01 rad rotations, KITTI intrinsics scaled to the size, and
// car-sized instances (about 110x60 px at 832x256) at fixed pseudo-random places with small
// object motions. Buffers and workspaces are allocated and touched before the timed loop.
//
// Defaults: --benchmark_repetitions=5 --benchmark_report_aggregates_only=true (read the median).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <insta_dm/instance_synthesis.hpp>
#include <insta_dm/objective.hpp>
#include <insta_dm/warp.hpp>

namespace {

using insta_dm::Index;
using insta_dm::Tensor;

constexpr Index kB = 4, kC = 3, kH = 256, kW = 832;

struct Problem {
  Tensor<float, 4> image{{kB, kC, kH, kW}}, depth{{kB, 1, kH, kW}};
  Tensor<float, 2> pose{{kB, 6}};
  Tensor<float, 3> K{{kB, 3, 3}};
  Problem() {
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
    const Eigen::Matrix3d Kk = insta_dm::intrinsics_matrix(721.5377, 721.5377, 609.5593, 172.854);
    const Eigen::Matrix3d Ks = insta_dm::scale_intrinsics(Kk, double(kW) / 1242.0, double(kH) / 375.0);
    for (Index b = 0; b < kB; ++b) {
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) K(b, i, j) = float(Ks(i, j));
      for (Index c = 0; c < kC; ++c)
        for (Index y = 0; y < kH; ++y)
          for (Index x = 0; x < kW; ++x)
            image(b, c, y, x) = 0.5f + 0.2f * std::sin(0.021f * x + 0.013f * y + c) + 0.1f * std::sin(0.41f * x - 0.33f * y) +
                                0.05f * uni(rng);
      for (Index y = 0; y < kH; ++y)
        for (Index x = 0; x < kW; ++x) {
          const double row = double(y) - Ks(1, 2);
          const double facade = 8.0 + 42.0 * (0.5 + 0.5 * std::sin(6.283 * 1.7 * double(x) / kW));
          const double d = row > 0 ? std::min(facade, 1.65 * Ks(1, 1) / row) : facade;
          depth(b, 0, y, x) = float(std::min(50.0, std::max(3.0, d)));
        }
      const float p[6] = {0.02f * uni(rng), 0.01f * uni(rng), -0.5f, 0.005f * uni(rng), 0.01f, 0.003f * uni(rng)};
      for (int k = 0; k < 6; ++k) pose(b, k) = p[k];
    }
  }
};

Problem& problem() {
  static Problem p;
  return p;
}

void BM_ForwardWarp(benchmark::State& state) {
  const int alpha = int(state.range(0)), threads = int(state.range(1));
  const bool backward = state.range(2) != 0;
  auto& p = problem();
  insta_dm::Options opt;
  opt.upsample = alpha;
  Tensor<float, 4> warped({kB, kC, kH, kW}), depth({kB, 1, kH, kW}), valid({kB, 1, kH, kW}), gw({kB, kC, kH, kW}, 0.1f),
      gd({kB, 1, kH, kW}, 0.01f), g_image({kB, kC, kH, kW}), g_depth({kB, 1, kH, kW});
  Tensor<std::int32_t, 4> index({kB, 1, kH, kW});
  Tensor<float, 2> g_pose({kB, 6});
  insta_dm::ForwardWarpWorkspace<float> ws;
  const insta_dm::ForwardWarpInputs<float> in{p.image.cview(), p.depth.cview(), p.pose.cview(), p.K.cview(), {}};
  const insta_dm::ForwardWarpOutputs<float> out{warped.view(), depth.view(), valid.view(), {}, index.view()};
  insta_dm::set_num_threads(threads);
  const auto run = [&] {
    insta_dm::forward_warp(in, out, ws, opt);
    if (backward)
      insta_dm::forward_warp_backward<float>(in, out, {gw.cview(), gd.cview()}, {g_image.view(), g_depth.view(), g_pose.view()},
                                             ws, opt);
  };
  run();  // size and touch the workspace
  for (auto _ : state) {
    run();
    benchmark::ClobberMemory();
  }
  double holes = 0;
  for (float v : valid.storage()) holes += v == 0.0f;
  state.counters["hole_fraction"] = holes / double(valid.numel());
}

struct SynthesisProblem {
  Index N;
  Tensor<float, 4> background, warped_image, warped_depth, warped_masks;
  Tensor<float, 3> obj;
  Tensor<float, 4> rec, valid, incons, weight;
  Tensor<float, 4> g_rec, g_weight, g_sd, g_td, g_wi, g_wd;
  Tensor<float, 2> g_ego;
  Tensor<float, 3> g_obj;
  insta_dm::InstanceReconstructionWorkspace ws;
  explicit SynthesisProblem(Index n)
      : N(n), background({kB, 1, kH, kW}, 1.0f), warped_image({kB, kC, kH, kW}), warped_depth({kB, 1, kH, kW}),
        warped_masks({kB, n, kH, kW}), obj({kB, n, 6}), rec({kB, kC, kH, kW}), valid({kB, 1, kH, kW}),
        incons({kB, 1, kH, kW}), weight({kB, 1, kH, kW}), g_rec({kB, kC, kH, kW}, 0.1f), g_weight({kB, 1, kH, kW}, 0.05f),
        g_sd({kB, 1, kH, kW}), g_td({kB, 1, kH, kW}), g_wi({kB, kC, kH, kW}), g_wd({kB, 1, kH, kW}), g_ego({kB, 6}),
        g_obj({kB, n, 6}) {
    auto& p = problem();
    warped_image = p.image;
    warped_depth = p.depth;
    std::mt19937 rng(11);
    std::uniform_int_distribution<int> ux(0, int(kW) - 111), uy(int(kH) / 2 - 40, int(kH) - 61);
    for (Index b = 0; b < kB; ++b)
      for (Index k = 0; k < n; ++k) {
        const Index x0 = ux(rng), y0 = uy(rng);
        for (Index y = y0; y < y0 + 60; ++y)
          for (Index x = x0; x < x0 + 110; ++x) {
            warped_masks(b, k, y, x) = 1.0f;
            background(b, 0, y, x) = 0.0f;
          }
        obj(b, k, 2) = 0.05f * float(k % 3);
        obj(b, k, 0) = 0.02f;
      }
  }
  insta_dm::InstanceReconstructionInputs<float> inputs() const {
    auto& p = problem();
    return {p.image.cview(), p.depth.cview(), p.depth.cview(), background.cview(), p.pose.cview(),
            warped_image.cview(), warped_depth.cview(), warped_masks.cview(), obj.cview(), p.K.cview()};
  }
};

void BM_InstanceReconstruction(benchmark::State& state) {
  const Index n = state.range(0);
  const int threads = int(state.range(1));
  const bool backward = state.range(2) != 0;
  static std::map<Index, std::unique_ptr<SynthesisProblem>> cache;
  auto& slot = cache[n];
  if (!slot) slot = std::make_unique<SynthesisProblem>(n);
  auto& s = *slot;
  insta_dm::set_num_threads(threads);
  const auto in = s.inputs();
  const auto run = [&] {
    insta_dm::instance_reconstruction<float>(in, {s.rec.view(), s.valid.view(), s.incons.view(), s.weight.view(), {}});
    if (backward)
      insta_dm::instance_reconstruction_backward<float>(
          in, {s.g_rec.cview(), {}, s.g_weight.cview()},
          {{}, s.g_sd.view(), s.g_td.view(), s.g_ego.view(), s.g_wi.view(), s.g_wd.view(), s.g_obj.view()}, s.ws);
  };
  run();
  for (auto _ : state) {
    run();
    benchmark::ClobberMemory();
  }
}

/// One training step's library work for a target frame and 2 reference frames (2 pairs): stage A,
/// stage B and every loss term, forward and backward, 3 instances per image.
void BM_ObjectiveStep(benchmark::State& state) {
  const int threads = int(state.range(0));
  auto& p = problem();
  constexpr Index N = 3;
  static SynthesisProblem masks_source(N);
  Tensor<float, 4> masks = masks_source.warped_masks;
  std::array<Tensor<float, 2>, 2> ego{p.pose, Tensor<float, 2>({kB, 6})};
  for (Index b = 0; b < kB; ++b) {
    Eigen::Matrix<float, 6, 1> xi;
    for (int j = 0; j < 6; ++j) xi(j) = p.pose(b, j);
    const auto inv = insta_dm::pose_inverse<float>(xi);
    for (int j = 0; j < 6; ++j) ego[1](b, j) = inv(j);
  }
  Tensor<float, 3> obj({kB, N, 6});
  for (Index b = 0; b < kB; ++b)
    for (Index k = 0; k < N; ++k) obj(b, k, 2) = 0.1f;
  std::array<Tensor<float, 4>, 2> gd{Tensor<float, 4>({kB, 1, kH, kW}), Tensor<float, 4>({kB, 1, kH, kW})};
  std::array<Tensor<float, 2>, 2> ge{Tensor<float, 2>({kB, 6}), Tensor<float, 2>({kB, 6})};
  std::array<Tensor<float, 3>, 2> go{Tensor<float, 3>({kB, N, 6}), Tensor<float, 3>({kB, N, 6})};
  float g_ph = 0;
  insta_dm::Objective<float> pair[2];  // target with each of the 2 reference frames
  const insta_dm::SynthesisInputs<float> frames{{p.image.cview(), p.image.cview()},
                                                {p.depth.cview(), p.depth.cview()},
                                                {masks.cview(), masks.cview()},
                                                {ego[0].cview(), ego[1].cview()},
                                                p.K.cview()};
  insta_dm::set_num_threads(threads);
  const auto step = [&] {
    for (auto& f : pair) {
      f.warp(frames);
      f.evaluate({obj.cview(), obj.cview()}, 1.5f);
      f.backward({{gd[0].view(), gd[1].view()}, {ge[0].view(), ge[1].view()}, {go[0].view(), go[1].view()}, &g_ph});
    }
  };
  step();
  for (auto _ : state) {
    step();
    benchmark::ClobberMemory();
  }
}

void forward_warp_args(benchmark::internal::Benchmark* b) {
  b->ArgNames({"alpha", "threads", "backward"});
  for (int bw : {0, 1})
    for (int alpha : {2, 3})
      for (int t : {1, 2}) b->Args({alpha, t, bw});
  b->UseRealTime()->Unit(benchmark::kMillisecond);
}

void synthesis_args(benchmark::internal::Benchmark* b) {
  b->ArgNames({"instances", "threads", "backward"});
  for (int bw : {0, 1})
    for (int n : {0, 1, 3, 8})
      for (int t : {1, 2}) b->Args({n, t, bw});
  b->UseRealTime()->Unit(benchmark::kMillisecond);
}

BENCHMARK(BM_ForwardWarp)->Apply(forward_warp_args);
BENCHMARK(BM_InstanceReconstruction)->Apply(synthesis_args);
BENCHMARK(BM_ObjectiveStep)->ArgName("threads")->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace

int main(int argc, char** argv) {
  std::vector<char*> args(argv, argv + argc);
  std::string reps = "--benchmark_repetitions=5", agg = "--benchmark_report_aggregates_only=true";
  bool has_reps = false, has_agg = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    has_reps |= a.rfind("--benchmark_repetitions", 0) == 0;
    has_agg |= a.rfind("--benchmark_report_aggregates_only", 0) == 0;
  }
  if (!has_reps) args.push_back(reps.data());
  if (!has_agg) args.push_back(agg.data());
  int n = int(args.size());
  benchmark::Initialize(&n, args.data());
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
