// bench_inverse_warp: inverse warp (paper eq. 2) forward, backward, and forward + backward,
// float, B = 4, C = 3, at 256x832 and 128x416, on 1 and 2 OpenMP threads.
//
// Its PyTorch counterpart is bench_inverse_warp_torch.py (same sizes, same inputs in spirit);
// bench/README.md says how to run both and how to read the ratio.
//
// What is timed: one call (or a forward and a backward call) on buffers that were allocated and
// touched once before the timed loop, together with the backward's InverseWarpWorkspace; fresh
// pages cost about 15 us per 4 KiB on these machines (docs/experiments.md, "Machine facts"), so
// nothing is allocated inside the loop but the per-call B-element frame vector of the kernel
// itself.
//
// Inputs are meant to look like driving: a textured image in [0, 1], a depth map of 3..50 m (a
// ground plane below the horizon, facades above it), poses with |tz| ~ 0.5 m (half moving
// forward, half backward, so some pixels leave the source image), |t_xy| ~ 2 cm, rotations ~ 0.01
// rad, and KITTI's intrinsics scaled to the image size.
//
// Bytes processed: the sizes of the buffers each call reads or writes, each counted once (a lower
// bound of the memory traffic): forward reads image (3 planes) and depth (1) and writes warped (3),
// valid (1) and computed_depth (1); backward reads image, depth, grad warped (3) and grad
// computed_depth (1) and writes grad image (3) and grad depth (1) (planes of B*H*W floats).
//
// Unless given on the command line, runs use --benchmark_repetitions=5 and
// --benchmark_report_aggregates_only=true, so the output is mean/median/stddev/cv/min of 5 runs.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include <insta_dm/inverse_warp.hpp>

namespace {

using insta_dm::Index;
using insta_dm::Tensor;
using insta_dm::TensorView;

constexpr Index kBatch = 4;
constexpr Index kChannels = 3;

/// Everything one size needs, built once per (H, W) and reused by every benchmark of that size.
struct Problem {
  Index B, C, H, W;
  Tensor<float, 4> image, depth;
  Tensor<float, 2> pose;
  Tensor<float, 3> K;
  // forward outputs
  Tensor<float, 4> warped, valid, computed_depth;
  // upstream gradients and the gradients of the inputs
  Tensor<float, 4> grad_warped, grad_computed_depth;
  Tensor<float, 4> grad_image, grad_depth;
  Tensor<float, 2> grad_pose;
  insta_dm::InverseWarpWorkspace ws;
  double valid_fraction = 0;  // of the inputs above, for comparing with the torch script's

  Problem(Index b, Index c, Index h, Index w)
      : B(b), C(c), H(h), W(w),
        image({b, c, h, w}), depth({b, 1, h, w}), pose({b, 6}), K({b, 3, 3}),
        warped({b, c, h, w}), valid({b, 1, h, w}), computed_depth({b, 1, h, w}),
        grad_warped({b, c, h, w}), grad_computed_depth({b, 1, h, w}),
        grad_image({b, c, h, w}), grad_depth({b, 1, h, w}), grad_pose({b, 6}) {
    std::mt19937 rng(12345);
    std::uniform_real_distribution<float> uni(-1.0f, 1.0f);

    // KITTI raw intrinsics (1242x375: fx = fy = 721.5, cx = 609.6, cy = 172.9) scaled to W x H.
    const Eigen::Matrix3d K_kitti = insta_dm::intrinsics_matrix(721.5377, 721.5377, 609.5593, 172.854);
    const Eigen::Matrix3d Ks = insta_dm::scale_intrinsics(K_kitti, double(w) / 1242.0, double(h) / 375.0);
    const double fy = Ks(1, 1), cy = Ks(1, 2);

    for (Index bi = 0; bi < b; ++bi) {
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) K(bi, i, j) = static_cast<float>(Ks(i, j));

      // Textured image: a few octaves of oriented sinusoids plus per-pixel noise, in [0, 1].
      const float phase = 0.7f * float(bi);
      for (Index ci = 0; ci < c; ++ci)
        for (Index y = 0; y < h; ++y)
          for (Index x = 0; x < w; ++x) {
            const float fx = float(x) * 832.0f / float(w), fyy = float(y) * 256.0f / float(h);
            float v = 0.5f + 0.20f * std::sin(0.021f * fx + 0.013f * fyy + phase + 0.5f * float(ci)) +
                      0.12f * std::sin(0.090f * fx - 0.070f * fyy + 1.3f * float(ci)) +
                      0.08f * std::sin(0.410f * fx + 0.330f * fyy + phase) + 0.06f * uni(rng);
            image(bi, ci, y, x) = std::min(1.0f, std::max(0.0f, v));
          }

      // Depth: a ground plane (camera 1.65 m above the road) below the horizon, facades 8..50 m
      // above it, a slow modulation and 2% noise; clamped to [3, 50] m.
      for (Index y = 0; y < h; ++y)
        for (Index x = 0; x < w; ++x) {
          const double xn = double(x) / double(w);
          const double facade = 8.0 + 42.0 * (0.5 + 0.5 * std::sin(6.283 * (1.7 * xn + 0.1 * double(bi))));
          const double row = double(y) - cy;
          double d = row > 0 ? std::min(facade, 1.65 * fy / row) : facade;
          d *= 1.0 + 0.1 * std::sin(0.05 * double(x)) * std::cos(0.07 * double(y)) + 0.02 * double(uni(rng));
          depth(bi, 0, y, x) = static_cast<float>(std::min(50.0, std::max(3.0, d)));
        }

      // Ego-motion: tz = +-0.5 m (alternating), small lateral translation, ~0.01 rad rotations.
      const float s = (bi % 2 == 0) ? 1.0f : -1.0f;
      const float p[6] = {0.02f * uni(rng), 0.01f * uni(rng), s * (0.5f + 0.05f * uni(rng)),
                          0.005f * uni(rng), 0.01f * (0.5f + 0.5f * std::fabs(uni(rng))) * s, 0.003f * uni(rng)};
      for (int k = 0; k < 6; ++k) pose(bi, k) = p[k];
    }
    for (float& g : grad_warped.storage()) g = uni(rng);
    for (float& g : grad_computed_depth.storage()) g = 0.1f * uni(rng);
    // Tensor() zero-fills, so every output page is touched already; the workspace is sized and
    // touched by the first backward call, made below before any timing.
    insta_dm::set_num_threads(1);
    forward();
    backward();
    double v = 0;
    for (float x : valid.storage()) v += x;
    valid_fraction = v / double(valid.numel());
  }

  insta_dm::InverseWarpInputs<float> inputs() const {
    insta_dm::InverseWarpInputs<float> in;
    in.image = image.cview();
    in.depth = depth.cview();
    in.pose = pose.cview();
    in.K = K.cview();
    return in;
  }

  void forward() {
    insta_dm::InverseWarpOutputs<float> out;
    out.warped = warped.view();
    out.valid = valid.view();
    out.computed_depth = computed_depth.view();
    insta_dm::inverse_warp(inputs(), out);
  }

  void backward() {
    insta_dm::InverseWarpGradOutputs<float> go;
    go.warped = grad_warped.cview();
    go.computed_depth = grad_computed_depth.cview();
    insta_dm::InverseWarpGradInputs<float> gi;
    gi.image = grad_image.view();
    gi.depth = grad_depth.view();
    gi.pose = grad_pose.view();
    insta_dm::inverse_warp_backward(inputs(), go, gi, ws);
  }

  /// Planes of B*H*W floats, see the header comment.
  double plane_bytes() const { return double(B * H * W) * sizeof(float); }
  double forward_bytes() const { return plane_bytes() * double(C + 1 + C + 1 + 1); }
  double backward_bytes() const { return plane_bytes() * double(C + 1 + C + 1 + C + 1); }
};

Problem& problem(Index H, Index W) {
  static std::map<std::pair<Index, Index>, std::unique_ptr<Problem>> cache;
  auto& p = cache[{H, W}];
  if (!p) p = std::make_unique<Problem>(kBatch, kChannels, H, W);
  return *p;
}

enum class Pass { forward, backward, forward_backward };

void run(benchmark::State& state, Pass pass) {
  const Index H = state.range(0), W = state.range(1);
  const int threads = static_cast<int>(state.range(2));
  Problem& p = problem(H, W);
  insta_dm::set_num_threads(threads);
  // One untimed call on this thread count: starts the OpenMP team, warms caches and TLBs.
  if (pass != Pass::backward) p.forward();
  if (pass != Pass::forward) p.backward();

  for (auto _ : state) {
    if (pass != Pass::backward) p.forward();
    if (pass != Pass::forward) p.backward();
    benchmark::DoNotOptimize(p.warped.data());
    benchmark::DoNotOptimize(p.grad_pose.data());
    benchmark::ClobberMemory();
  }

  double bytes = 0;
  if (pass != Pass::backward) bytes += p.forward_bytes();
  if (pass != Pass::forward) bytes += p.backward_bytes();
  state.SetBytesProcessed(static_cast<int64_t>(bytes * double(state.iterations())));
  state.counters["Mpix/s"] = benchmark::Counter(double(p.B * H * W) * double(state.iterations()) * 1e-6,
                                                benchmark::Counter::kIsRate);
  char label[64];
  std::snprintf(label, sizeof label, "B=%d C=%d float valid=%.3f", int(p.B), int(p.C), p.valid_fraction);
  state.SetLabel(label);
}

void BM_InverseWarpForward(benchmark::State& state) { run(state, Pass::forward); }
void BM_InverseWarpBackward(benchmark::State& state) { run(state, Pass::backward); }
void BM_InverseWarpForwardBackward(benchmark::State& state) { run(state, Pass::forward_backward); }

void configure(benchmark::internal::Benchmark* b) {
  b->ArgNames({"H", "W", "threads"});
  for (const auto& hw : {std::pair<Index, Index>{256, 832}, std::pair<Index, Index>{128, 416}})
    for (int t : {1, 2}) b->Args({hw.first, hw.second, t});
  b->UseRealTime();
  b->Unit(benchmark::kMillisecond);
  b->ComputeStatistics("min", [](const std::vector<double>& v) { return *std::min_element(v.begin(), v.end()); });
}

BENCHMARK(BM_InverseWarpForward)->Apply(configure);
BENCHMARK(BM_InverseWarpBackward)->Apply(configure);
BENCHMARK(BM_InverseWarpForwardBackward)->Apply(configure);

}  // namespace

// Our own main: defaults for repetitions and aggregate-only reporting, placed before the user's
// arguments so that anything given on the command line overrides them.
int main(int argc, char** argv) {
  std::vector<char*> args;
  args.push_back(argv[0]);
  static char reps[] = "--benchmark_repetitions=5";
  static char aggr[] = "--benchmark_report_aggregates_only=true";
  args.push_back(reps);
  args.push_back(aggr);
  for (int i = 1; i < argc; ++i) args.push_back(argv[i]);
  int n = static_cast<int>(args.size());
  args.push_back(nullptr);
  benchmark::Initialize(&n, args.data());
  if (benchmark::ReportUnrecognizedArguments(n, args.data())) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
