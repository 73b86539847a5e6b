// bench/torch/bench_networks.cpp: what LibTorch settings do for the training application's three
// networks (examples/train/nets.hpp) on this CPU, at the shapes of one default training step
// (apps/train: B = 4 three-frame samples at 208x64; DepthNet on the 3B frames, Ego-PoseNet on the
// 2B temporal pairs, Obj-PoseNet on the re-arranged instance pairs, 46 on average in a default run).
//
//   build/bench/bench_networks [--threads 1,2] [--repeats 7] [--instances 46] [--batch 4] [--size 208x64] [--native 1]
//
// Per thread count, every setting is timed in turn, calls alternated, median of the repeats:
//   memory format  contiguous (the default) or channels_last (weights and inputs);
//   oneDNN         on (the default) or, with --native 1, off as well (native convolutions, 6-12x slower);
//   evaluation     DepthNet forward under NoGradGuard (the application's) or InferenceMode.
// Prints one markdown table, ms per call, and the load average.
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "nets.hpp"

using insta_dm::train::DepthNet;
using insta_dm::train::PoseNet;

namespace {

double now_ms() {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

std::vector<int> parse_list(const std::string& s) {
  std::vector<int> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) v.push_back(std::stoi(item));
  return v;
}

std::string load_average() {
  std::ifstream f("/proc/loadavg");
  std::string a, b, c;
  f >> a >> b >> c;
  return a + " " + b + " " + c;
}

struct Case {
  std::string name;
  std::function<void()> prepare;  // the setting (memory format, oneDNN), outside the timed call
  std::function<void()> run;
};

}  // namespace

int main(int argc, char** argv) {
  std::vector<int> threads = {1, 2};
  int repeats = 7, batch = 4, instances = 46, native = 0;
  int64_t W = 208, H = 64;
  if (argc % 2 == 0) {
    std::fprintf(stderr, "bench_networks: every option takes a value, got %d arguments\n", argc - 1);
    return 2;
  }
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i], v = argv[i + 1];
    try {
      if (a == "--threads") threads = parse_list(v);
      else if (a == "--repeats") repeats = std::stoi(v);
      else if (a == "--batch") batch = std::stoi(v);
      else if (a == "--instances") instances = std::stoi(v);
      else if (a == "--native") native = std::stoi(v);
      else if (a == "--size") {
        const auto x = v.find('x');
        if (x == std::string::npos) throw std::invalid_argument("no 'x'");
        W = std::stoll(v.substr(0, x));
        H = std::stoll(v.substr(x + 1));
      } else {
        std::fprintf(stderr, "bench_networks: unknown option %s\n", a.c_str());
        return 2;
      }
    } catch (const std::exception&) {
      std::fprintf(stderr, "bench_networks: %s expects %s, got '%s'\n", a.c_str(),
                   a == "--size" ? "WxH" : a == "--threads" ? "a comma-separated list of integers" : "an integer",
                   v.c_str());
      return 2;
    }
  }
  const bool threads_ok = !threads.empty() && std::all_of(threads.begin(), threads.end(), [](int t) { return t >= 1; });
  if (repeats < 1 || batch < 1 || instances < 1 || W < 16 || H < 16 || !threads_ok) {
    std::fprintf(stderr,
                 "bench_networks: --repeats, --batch, --instances and every --threads entry must be >= 1 and --size "
                 "at least 16x16\n");
    return 2;
  }
  torch::manual_seed(0);
  DepthNet depth;
  PoseNet ego, obj;
  const torch::Tensor frames = torch::rand({3 * batch, 3, H, W});
  const torch::Tensor ego_a = torch::rand({2 * batch, 3, H, W}), ego_b = torch::rand({2 * batch, 3, H, W});
  const torch::Tensor obj_a = torch::rand({instances, 3, H, W}), obj_b = torch::rand({instances, 3, H, W});

  const auto set_format = [&](bool channels_last) {
    const auto mf = channels_last ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
    torch::NoGradGuard ng;
    for (torch::nn::Module* m : {static_cast<torch::nn::Module*>(depth.get()), static_cast<torch::nn::Module*>(ego.get()),
                                 static_cast<torch::nn::Module*>(obj.get())})
      for (auto& p : m->parameters())
        if (p.dim() == 4) p.set_data(p.contiguous(mf));
  };
  const auto train_step = [](torch::nn::Module& m, const std::function<torch::Tensor()>& f) {
    m.zero_grad(/*set_to_none=*/true);  // the gradients take the layout of their parameters
    f().mean().backward();
  };
  std::map<std::string, std::vector<double>> ms;
  std::vector<std::string> order;
  for (int t : threads) {
    at::set_num_threads(t);
    std::vector<Case> cases;
    for (bool cl : {false, true})
      for (bool mkl : {true, false}) {
        if (!mkl && (cl || !native)) continue;  // channels_last is a oneDNN layout
        const std::string tag = std::string(cl ? "channels_last" : "contiguous") + (mkl ? "" : ", oneDNN off");
        const auto prepare = [=, &set_format]() {
          at::globalContext().setUserEnabledMkldnn(mkl);
          set_format(cl);
        };
        const auto mf = cl ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
        const torch::Tensor x = frames.contiguous(mf);
        cases.push_back({"DepthNet fwd+bwd (" + std::to_string(3 * batch) + " frames), " + tag, prepare,
                         [=, &depth, &train_step]() { train_step(*depth, [&] { return depth->forward(x); }); }});
        const auto pose_case = [&](const std::string& name, PoseNet& net, const torch::Tensor& a0, const torch::Tensor& b0) {
          const torch::Tensor a = a0.contiguous(mf), b = b0.contiguous(mf);
          cases.push_back({name + ", " + tag, prepare, [=, &net, &train_step]() { train_step(*net, [&] { return net->forward(a, b); }); }});
        };
        pose_case("Ego-PoseNet fwd+bwd (" + std::to_string(2 * batch) + " pairs)", ego, ego_a, ego_b);
        pose_case("Obj-PoseNet fwd+bwd (" + std::to_string(instances) + " pairs)", obj, obj_a, obj_b);
        if (mkl) {
          const auto eval_case = [&](const std::string& mode, const std::function<void()>& forward) {
            cases.push_back({"DepthNet eval fwd, " + mode + ", " + tag, prepare, [=, &depth]() {
                               depth->eval();
                               forward();
                               depth->train();
                             }});
          };
          eval_case("NoGradGuard", [=, &depth]() {
            torch::NoGradGuard ng;
            (void)depth->forward(x);
          });
          eval_case("InferenceMode", [=, &depth]() {
            c10::InferenceMode im;
            (void)depth->forward(x);
          });
        }
      }
    for (auto& c : cases) {  // warm-up
      c.prepare();
      c.run();
    }
    for (int r = 0; r < repeats; ++r)
      for (auto& c : cases) {
        c.prepare();
        const double t0 = now_ms();
        c.run();
        const std::string key = std::to_string(t) + "|" + c.name;
        if (!ms.count(key)) order.push_back(key);
        ms[key].push_back(now_ms() - t0);
      }
  }
  at::globalContext().setUserEnabledMkldnn(true);
  std::printf("bench_networks: %lldx%lld, B = %d, %d instances, median of %d, load average %s\n\n", (long long)W,
              (long long)H, batch, instances, repeats, load_average().c_str());
  std::printf("| threads | what | ms |\n| --- | --- | --- |\n");
  for (const auto& key : order) {
    std::vector<double> v = ms[key];
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    const auto bar = key.find('|');
    std::printf("| %s | %s | %.1f |\n", key.substr(0, bar).c_str(), key.substr(bar + 1).c_str(), v[v.size() / 2]);
  }
  return 0;
}
