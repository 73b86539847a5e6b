// apps/train/distributed.cpp: see distributed.hpp. The one translation unit with c10d's headers.
#include "distributed.hpp"

#include "nets.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <thread>

#ifdef INSTA_DM_HAVE_GLOO
#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#endif

namespace insta_dm::train {

namespace {

using Clock = std::chrono::steady_clock;

/// The first line of an exception's message (LibTorch appends a stack trace).
std::string first_line(const std::exception& e) {
  std::string s = e.what();
  const std::size_t cut = std::min(s.find('\n'), std::size_t(400));
  return cut == std::string::npos ? s : s.substr(0, cut);
}

bool parse_int(const char* text, long long& out) {
  if (text == nullptr || *text == 0) return false;
  char* end = nullptr;
  out = std::strtoll(text, &end, 10);
  return end != nullptr && *end == 0;
}

int env_int(const char* name, int fallback) {
  const char* v = std::getenv(name);
  if (v == nullptr || *v == 0) return fallback;
  long long x = 0;
  if (!parse_int(v, x) || x < -1 || x > 1 << 30)
    throw std::invalid_argument(std::string("environment variable ") + name + " must be an integer, got '" + v + "'");
  return static_cast<int>(x);
}

std::vector<std::uint8_t> bytes(const std::string& s) { return {s.begin(), s.end()}; }
std::string text(const std::vector<std::uint8_t>& b) { return {b.begin(), b.end()}; }

}  // namespace

void resolve_distributed_config(DistConfig& c) {
  if (c.rank < 0) c.rank = env_int("RANK", 0);
  if (c.world_size < 0) c.world_size = env_int("WORLD_SIZE", 1);
  if (c.local_rank < 0) c.local_rank = env_int("LOCAL_RANK", c.rank);
  if (c.master_port < 0) c.master_port = env_int("MASTER_PORT", 29500);
  if (c.master_addr.empty()) {
    const char* a = std::getenv("MASTER_ADDR");
    c.master_addr = a != nullptr && *a != 0 ? a : "127.0.0.1";
  }
}

std::int64_t parameter_checksum(const std::vector<torch::Tensor>& tensors) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (const auto& t0 : tensors) {
    const torch::Tensor t = t0.detach().contiguous();
    const auto* p = static_cast<const unsigned char*>(t.data_ptr());
    const std::size_t n = static_cast<std::size_t>(t.numel()) * t.element_size();
    std::size_t i = 0;
    for (; i + 8 <= n; i += 8) {
      std::uint64_t w;
      std::memcpy(&w, p + i, 8);
      h = (h ^ w) * 0x100000001b3ull;
      h ^= h >> 29;
    }
    for (; i < n; ++i) h = (h ^ p[i]) * 0x100000001b3ull;
  }
  return static_cast<std::int64_t>(h);
}

#ifdef INSTA_DM_HAVE_GLOO

struct Distributed::Impl {
  DistConfig cfg;
  std::string where;  // "MASTER:PORT"
  c10::intrusive_ptr<c10d::TCPStore> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> pg;
  // Heartbeat: its own store connection, a counter per rank every 0.5 s.
  c10::intrusive_ptr<c10d::TCPStore> hb_store;
  std::mutex hb_mutex;
  std::thread hb_thread;
  std::mutex stop_mutex;
  std::condition_variable stop_cv;
  bool stop = false;
  double comm_seconds = 0;
  std::int64_t collectives = 0;
  bool sync_batch_norm = false;

  std::chrono::milliseconds timeout() const {
    return std::chrono::milliseconds(static_cast<std::int64_t>(cfg.timeout_s * 1000.0));
  }

  void start_heartbeat() {
    c10d::TCPStoreOptions o;
    o.port = static_cast<std::uint16_t>(cfg.master_port);
    o.isServer = false;
    o.waitWorkers = false;
    o.timeout = std::chrono::milliseconds(5000);
    hb_store = c10::make_intrusive<c10d::TCPStore>(cfg.master_addr, o);
    hb_thread = std::thread([this] {
      const std::string key = "insta_dm/heartbeat/" + std::to_string(cfg.rank);
      for (std::int64_t beat = 1;; ++beat) {
        try {
          std::lock_guard<std::mutex> l(hb_mutex);
          hb_store->set(key, bytes(std::to_string(beat)));
        } catch (const std::exception&) {
          return;  // the store is gone (rank 0 ended): the next collective reports it
        }
        std::unique_lock<std::mutex> l(stop_mutex);
        if (stop_cv.wait_for(l, std::chrono::milliseconds(500), [this] { return stop; })) return;
      }
    });
  }

  void stop_heartbeat() {
    {
      std::lock_guard<std::mutex> l(stop_mutex);
      stop = true;
    }
    stop_cv.notify_all();
    if (hb_thread.joinable()) hb_thread.join();
  }

  /// Which ranks stopped beating: read every counter, wait 2 s, read again.
  std::string diagnose() {
    if (!hb_store) return "";
    const auto read_all = [&](std::vector<std::string>& out) {
      std::lock_guard<std::mutex> l(hb_mutex);
      out.assign(static_cast<std::size_t>(cfg.world_size), "");
      for (int r = 0; r < cfg.world_size; ++r) {
        const std::string key = "insta_dm/heartbeat/" + std::to_string(r);
        if (hb_store->check({key})) out[static_cast<std::size_t>(r)] = text(hb_store->get(key));
      }
    };
    std::vector<std::string> a, b;
    try {
      read_all(a);
      std::this_thread::sleep_for(std::chrono::milliseconds(2000));
      read_all(b);
    } catch (const std::exception&) {
      return "rank 0 (which hosts the store at " + where + ") is unreachable: it died or hangs";
    }
    std::string stale;
    for (int r = 0; r < cfg.world_size; ++r)
      if (r != cfg.rank && a[static_cast<std::size_t>(r)] == b[static_cast<std::size_t>(r)])
        stale += (stale.empty() ? "" : ", ") + std::to_string(r);
    if (stale.empty()) return "every other rank still answers (one may be busy for longer than --dist-timeout)";
    return std::string(stale.find(',') == std::string::npos ? "rank " : "ranks ") + stale +
           " stopped responding (its heartbeat in the store stopped): it died or hangs";
  }

  /// Waits for a collective; a failure becomes a std::runtime_error that names the rank at fault.
  void wait(const c10::intrusive_ptr<c10d::Work>& work, const char* what) {
    const auto t0 = Clock::now();
    try {
      work->wait();
    } catch (const std::exception& e) {
      const double s = std::chrono::duration<double>(Clock::now() - t0).count();
      char head[160];
      std::snprintf(head, sizeof head, "distributed training: rank %d of %d: the all-reduce '%s' failed after %.1f s: ",
                    cfg.rank, cfg.world_size, what, s);
      throw std::runtime_error(head + diagnose() + " (Gloo: " + first_line(e) + ")");
    }
    comm_seconds += std::chrono::duration<double>(Clock::now() - t0).count();
    ++collectives;
  }

  /// Calls f on buckets of at most bucket_mb of consecutive tensors (one flat tensor per bucket).
  template <class F>
  void for_buckets(const std::vector<torch::Tensor>& ts, F&& f) {
    const std::int64_t limit = std::max<std::int64_t>(1, static_cast<std::int64_t>(cfg.bucket_mb * 1e6));
    std::size_t i = 0;
    while (i < ts.size()) {
      std::size_t j = i;
      std::int64_t size = 0;
      const auto dtype = ts[i].scalar_type();
      while (j < ts.size() && ts[j].scalar_type() == dtype &&
             (j == i || size + ts[j].numel() * ts[j].element_size() <= limit)) {
        size += ts[j].numel() * ts[j].element_size();
        ++j;
      }
      f(i, j);
      i = j;
    }
  }
};

Distributed::Distributed(const DistConfig& config) : config_(config), impl_(std::make_unique<Impl>()) {
  const DistConfig& c = config_;
  if (c.world_size < 1) throw std::invalid_argument("--world-size must be >= 1, got " + std::to_string(c.world_size));
  if (c.rank < 0 || c.rank >= c.world_size)
    throw std::invalid_argument("--rank must be in 0 .. world size - 1 = " + std::to_string(c.world_size - 1) + ", got " +
                                std::to_string(c.rank));
  if (c.master_port < 1 || c.master_port > 65535)
    throw std::invalid_argument("--master-port must be in 1 .. 65535, got " + std::to_string(c.master_port));
  if (!(c.timeout_s > 0)) throw std::invalid_argument("--dist-timeout must be positive");
  if (!(c.bucket_mb > 0)) throw std::invalid_argument("--bucket-mb must be positive");
  if (c.master_addr.empty()) throw std::invalid_argument("--master-addr must not be empty");
  Impl& m = *impl_;
  m.cfg = c;
  m.where = c.master_addr + ":" + std::to_string(c.master_port);
  c10d::TCPStoreOptions o;
  o.port = static_cast<std::uint16_t>(c.master_port);
  o.isServer = c.rank == 0;
  o.numWorkers = static_cast<std::size_t>(c.world_size);
  o.waitWorkers = true;
  o.timeout = m.timeout();
  const auto t0 = Clock::now();
  try {
    m.store = c10::make_intrusive<c10d::TCPStore>(c.master_addr, o);
  } catch (const std::exception& e) {
    char buf[200];
    const double s = std::chrono::duration<double>(Clock::now() - t0).count();
    if (c.rank == 0)
      std::snprintf(buf, sizeof buf, "rank 0 could not host the store at %s, or not all %d ranks joined within %.1f s",
                    m.where.c_str(), c.world_size, s);
    else
      std::snprintf(buf, sizeof buf, "rank %d could not reach the master (rank 0's store) at %s within %.1f s", c.rank,
                    m.where.c_str(), s);
    throw std::runtime_error(std::string("distributed training: ") + buf + " (c10d: " + first_line(e) + ")");
  }
  // Every rank says it is here; a rank that never comes is named.
  {
    std::vector<std::string> keys;
    for (int r = 0; r < c.world_size; ++r) keys.push_back("insta_dm/joined/" + std::to_string(r));
    try {
      m.store->set(keys[static_cast<std::size_t>(c.rank)], bytes("1"));
      m.store->wait(keys);
    } catch (const std::exception& e) {
      std::string missing;
      try {
        for (int r = 0; r < c.world_size; ++r)
          if (!m.store->check({keys[static_cast<std::size_t>(r)]})) missing += (missing.empty() ? "" : ", ") + std::to_string(r);
      } catch (const std::exception&) {
        missing = "(the store is gone)";
      }
      char buf[200];
      std::snprintf(buf, sizeof buf, "distributed training: rank %d: not all %d ranks joined at %s within %.1f s; missing: ",
                    c.rank, c.world_size, m.where.c_str(), std::chrono::duration<double>(Clock::now() - t0).count());
      throw std::runtime_error(buf + missing + " (c10d: " + first_line(e) + ")");
    }
  }
  try {
    auto opts = c10d::ProcessGroupGloo::Options::create(m.timeout());
    const char* ifname = std::getenv("GLOO_SOCKET_IFNAME");
    const bool loopback = c.master_addr == "localhost" || c.master_addr.rfind("127.", 0) == 0;
    if (ifname != nullptr && *ifname != 0)
      opts->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(ifname));
    else if (loopback)
      opts->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1"));
    else
      opts->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
    opts->threads = 1;
    m.pg = c10::make_intrusive<c10d::ProcessGroupGloo>(c10::make_intrusive<c10d::PrefixStore>("insta_dm/gloo", m.store),
                                                        c.rank, c.world_size, opts);
  } catch (const std::exception& e) {
    throw std::runtime_error("distributed training: rank " + std::to_string(c.rank) +
                             ": the Gloo process group did not form (" + first_line(e) + ")");
  }
  m.start_heartbeat();
}

Distributed::~Distributed() {
  if (impl_ && impl_->sync_batch_norm) set_batch_norm_hook(nullptr);
  if (impl_) impl_->stop_heartbeat();
}

void Distributed::check_same_options(const std::string& round,
                                     const std::vector<std::pair<std::string, std::string>>& options) {
  Impl& m = *impl_;
  std::ostringstream os;
  for (const auto& [k, v] : options) os << k << '\x1f' << v << '\x1e';
  try {
    m.store->set("insta_dm/" + round + "/" + std::to_string(rank()), bytes(os.str()));
  } catch (const std::exception& e) {
    throw std::runtime_error("distributed training: rank " + std::to_string(rank()) + ": the store at " + m.where +
                             " failed (" + first_line(e) + ")");
  }
  const auto parse = [](const std::string& s) {
    std::vector<std::pair<std::string, std::string>> out;
    std::size_t i = 0;
    while (i < s.size()) {
      const std::size_t a = s.find('\x1f', i), b = s.find('\x1e', a);
      out.emplace_back(s.substr(i, a - i), s.substr(a + 1, b - a - 1));
      i = b + 1;
    }
    return out;
  };
  for (int r = 0; r < world_size(); ++r) {
    std::string s;
    try {
      s = text(m.store->get("insta_dm/" + round + "/" + std::to_string(r)));
    } catch (const std::exception& e) {
      throw std::runtime_error("distributed training: rank " + std::to_string(rank()) + ": rank " + std::to_string(r) +
                               " did not publish its options within the timeout (" + first_line(e) + ")");
    }
    const auto theirs = parse(s), ours = r == 0 ? parse(s) : parse(text(m.store->get("insta_dm/" + round + "/0")));
    for (std::size_t i = 0; i < std::max(theirs.size(), ours.size()); ++i) {
      const std::string key = i < ours.size() ? ours[i].first : theirs[i].first;
      const std::string a = i < ours.size() ? ours[i].second : "(none)", b = i < theirs.size() ? theirs[i].second : "(none)";
      if (a != b || (i < ours.size() && i < theirs.size() && ours[i].first != theirs[i].first))
        throw std::invalid_argument("distributed training: the ranks disagree on " + key + ": rank 0 has '" + a +
                                    "', rank " + std::to_string(r) + " has '" + b + "'; every rank needs the same options");
    }
  }
}

void Distributed::wait_for(int root, const std::string& what) {
  Impl& m = *impl_;
  const std::string key = "insta_dm/done/" + what;
  try {
    if (rank() == root)
      m.store->set(key, bytes("1"));
    else
      m.store->wait({key});
  } catch (const std::exception& e) {
    throw std::runtime_error("distributed training: rank " + std::to_string(rank()) + " waited in vain for rank " +
                             std::to_string(root) + " to " + what + " (" + first_line(e) + ")");
  }
}

void Distributed::broadcast(const std::vector<torch::Tensor>& tensors, const char* what) {
  Impl& m = *impl_;
  torch::NoGradGuard ng;
  m.for_buckets(tensors, [&](std::size_t i, std::size_t j) {
    std::vector<torch::Tensor> parts;
    for (std::size_t k = i; k < j; ++k) parts.push_back(tensors[k].detach().reshape({-1}));
    std::vector<torch::Tensor> flat{torch::cat(parts)};
    c10d::BroadcastOptions o;
    o.rootRank = 0;
    m.wait(m.pg->broadcast(flat, o), what);
    std::int64_t off = 0;
    for (std::size_t k = i; k < j; ++k) {
      const std::int64_t n = tensors[k].numel();
      tensors[k].detach().copy_(flat[0].narrow(0, off, n).view_as(tensors[k]));
      off += n;
    }
  });
}

std::vector<double> Distributed::sum(const std::vector<double>& values, const char* what) {
  Impl& m = *impl_;
  std::vector<torch::Tensor> t{torch::tensor(values, torch::kFloat64)};
  m.wait(m.pg->allreduce(t), what);
  const torch::Tensor r = t[0].contiguous();
  return {r.data_ptr<double>(), r.data_ptr<double>() + r.numel()};
}

std::int64_t Distributed::average_gradients(const std::vector<torch::Tensor>& params,
                                            const std::vector<bool>& defined_anywhere) {
  Impl& m = *impl_;
  torch::NoGradGuard ng;
  std::vector<torch::Tensor> ps;
  for (std::size_t k = 0; k < params.size(); ++k)
    if (defined_anywhere[k]) ps.push_back(params[k]);
  std::int64_t total = 0;
  const double scale = 1.0 / double(world_size());
  // Every bucket's all-reduce is queued at once (Gloo works through them in order), then awaited.
  std::vector<std::pair<std::size_t, std::size_t>> ranges;
  std::vector<std::vector<torch::Tensor>> flats;
  std::vector<c10::intrusive_ptr<c10d::Work>> works;
  m.for_buckets(ps, [&](std::size_t i, std::size_t j) {
    std::vector<torch::Tensor> parts;
    for (std::size_t k = i; k < j; ++k) {
      const torch::Tensor& g = ps[k].grad();
      parts.push_back(g.defined() ? g.reshape({-1}) : torch::zeros({ps[k].numel()}, ps[k].options()));
    }
    flats.push_back({torch::cat(parts)});
    total += flats.back()[0].numel() * flats.back()[0].element_size();
    ranges.emplace_back(i, j);
    works.push_back(m.pg->allreduce(flats.back()));
  });
  for (std::size_t b = 0; b < works.size(); ++b) {
    m.wait(works[b], "gradients");
    const torch::Tensor flat = flats[b][0].mul_(scale);
    std::int64_t off = 0;
    for (std::size_t k = ranges[b].first; k < ranges[b].second; ++k) {
      torch::Tensor p = ps[k];
      const std::int64_t n = p.numel();
      const torch::Tensor avg = flat.narrow(0, off, n).view_as(p);
      if (p.grad().defined())
        p.mutable_grad().copy_(avg);
      else
        p.mutable_grad() = avg.clone();
      off += n;
    }
  }
  return total;
}

std::int64_t Distributed::check_replicas(const std::vector<torch::Tensor>& tensors, std::int64_t step) {
  Impl& m = *impl_;
  const std::int64_t h = parameter_checksum(tensors);
  std::vector<torch::Tensor> t{torch::tensor(std::vector<std::int64_t>{h, ~h}, torch::kInt64)};
  c10d::AllreduceOptions o;
  o.reduceOp = c10d::ReduceOp::MAX;
  m.wait(m.pg->allreduce(t, o), "parameter checksums");
  const std::int64_t hi = t[0][0].item<std::int64_t>(), lo = ~t[0][1].item<std::int64_t>();
  if (hi != h || lo != h) {
    char buf[256];
    std::snprintf(buf, sizeof buf,
                  "distributed training: rank %d: the parameters of the ranks differ after step %lld (checksum here "
                  "%016llx, others between %016llx and %016llx)",
                  rank(), static_cast<long long>(step), static_cast<unsigned long long>(h),
                  static_cast<unsigned long long>(lo), static_cast<unsigned long long>(hi));
    throw std::runtime_error(buf);
  }
  return h;
}

// Synchronised BatchNorm: y = (x - mean) / sqrt(var + eps) w + b with mean and (biased) var over
// the N pixels of every rank's batch; in backward, with the upstream gradients' sums over all ranks,
// dx = w / sqrt(var + eps) (dy - sum(dy) / N - xhat sum(dy xhat) / N) (torch.nn.SyncBatchNorm's).
// dw, db stay this rank's: average_gradients averages them with the other parameters.
struct SyncBatchNormFunction : torch::autograd::Function<SyncBatchNormFunction> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x, const torch::Tensor& weight,
                               const torch::Tensor& bias, torch::nn::BatchNorm2dImpl* bn, Distributed::Impl* m) {
    const int64_t C = x.size(1);
    std::vector<torch::Tensor> stats{torch::cat({x.sum({0, 2, 3}, false, torch::kFloat64),
                                                 x.square().sum({0, 2, 3}, false, torch::kFloat64),
                                                 torch::full({1}, double(x.numel() / C), torch::kFloat64)})};
    m->wait(m->pg->allreduce(stats), "synchronised BatchNorm");
    const double N = stats[0][2 * C].item<double>();
    const torch::Tensor mean = stats[0].narrow(0, 0, C) / N;
    const torch::Tensor var = (stats[0].narrow(0, C, C) / N - mean * mean).clamp_min(0);
    const auto& o = bn->options;
    if (o.track_running_stats()) {
      bn->num_batches_tracked += 1;
      const double momentum = o.momentum() ? *o.momentum() : 1.0 / bn->num_batches_tracked.item<double>();
      bn->running_mean.mul_(1 - momentum).add_(mean.to(x.scalar_type()), momentum);
      bn->running_var.mul_(1 - momentum).add_((var * (N / std::max(N - 1, 1.0))).to(x.scalar_type()), momentum);
    }
    const torch::Tensor invstd = (var + o.eps()).rsqrt().to(x.scalar_type()).view({1, C, 1, 1});
    const torch::Tensor xhat = (x - mean.to(x.scalar_type()).view({1, C, 1, 1})) * invstd;
    ctx->save_for_backward({xhat, weight, invstd});
    ctx->saved_data["N"] = N;
    ctx->saved_data["impl"] = static_cast<int64_t>(reinterpret_cast<std::intptr_t>(m));
    if (!weight.defined()) return xhat;
    return xhat * weight.view({1, C, 1, 1}) + bias.view({1, C, 1, 1});
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const torch::Tensor &xhat = saved[0], &weight = saved[1], &invstd = saved[2];
    const torch::Tensor dy = grads[0];
    const double N = ctx->saved_data["N"].toDouble();
    auto* m = reinterpret_cast<Distributed::Impl*>(static_cast<std::intptr_t>(ctx->saved_data["impl"].toInt()));
    const int64_t C = xhat.size(1);
    const torch::Tensor db = dy.sum({0, 2, 3}), dw = (dy * xhat).sum({0, 2, 3});
    std::vector<torch::Tensor> sums{torch::cat({db, dw}).to(torch::kFloat64)};
    m->wait(m->pg->allreduce(sums), "synchronised BatchNorm (backward)");
    const torch::Tensor mean_dy = (sums[0].narrow(0, 0, C) / N).to(dy.scalar_type()).view({1, C, 1, 1});
    const torch::Tensor mean_dy_xhat = (sums[0].narrow(0, C, C) / N).to(dy.scalar_type()).view({1, C, 1, 1});
    const torch::Tensor scale = weight.defined() ? weight.view({1, C, 1, 1}) * invstd : invstd;
    const torch::Tensor dx = scale * (dy - mean_dy - xhat * mean_dy_xhat);
    return {dx, weight.defined() ? dw : torch::Tensor(), weight.defined() ? db : torch::Tensor(), torch::Tensor(),
            torch::Tensor()};
  }
};

void Distributed::synchronise_batch_norm() {
  Impl* m = impl_.get();
  set_batch_norm_hook([m](torch::nn::BatchNorm2dImpl& bn, const torch::Tensor& x) {
    return SyncBatchNormFunction::apply(x, bn.weight, bn.bias, &bn, m);
  });
  impl_->sync_batch_norm = true;
}

void Distributed::finish() {
  Impl& m = *impl_;
  m.stop_heartbeat();
  std::vector<torch::Tensor> t{torch::ones({1})};
  m.wait(m.pg->allreduce(t), "end of training");
}

double Distributed::take_communication_seconds() {
  const double s = impl_->comm_seconds;
  impl_->comm_seconds = 0;
  return s;
}

#else  // built without Gloo's headers (Debian: libgloo-dev)

struct Distributed::Impl {};

Distributed::Distributed(const DistConfig& config) : config_(config) {
  throw std::invalid_argument("--world-size " + std::to_string(config.world_size) +
                              ": this insta_dm_train was built without Gloo (install libgloo-dev and reconfigure)");
}
Distributed::~Distributed() = default;
void Distributed::check_same_options(const std::string&, const std::vector<std::pair<std::string, std::string>>&) {}
void Distributed::wait_for(int, const std::string&) {}
void Distributed::broadcast(const std::vector<torch::Tensor>&, const char*) {}
std::vector<double> Distributed::sum(const std::vector<double>& v, const char*) { return v; }
std::int64_t Distributed::average_gradients(const std::vector<torch::Tensor>&, const std::vector<bool>&) { return 0; }
std::int64_t Distributed::check_replicas(const std::vector<torch::Tensor>& t, std::int64_t) { return parameter_checksum(t); }
void Distributed::finish() {}
void Distributed::synchronise_batch_norm() {}
double Distributed::take_communication_seconds() { return 0; }

#endif

}  // namespace insta_dm::train
