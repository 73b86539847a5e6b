// apps/train/distributed.hpp: data-parallel training over LibTorch's c10d (TCPStore + ProcessGroupGloo),
// what torch.nn.parallel.DistributedDataParallel does around a training step, for insta_dm_train:
//   - rendezvous of world_size processes at rank 0's TCPStore (torchrun's environment or options);
//   - the same options on every rank (checked through the store, a mismatch named);
//   - parameters and buffers (p_h included: it is a parameter) broadcast from rank 0;
//   - after backward, the gradients flattened into buckets of about DistConfig::bucket_mb,
//     all-reduced (sum) and divided by world_size, so every rank applies the same Adam step;
//   - optionally, BatchNorm statistics over all ranks (synchronise_batch_norm);
//   - every collective bounded by DistConfig::timeout_s; a heartbeat per rank in the store names
//     the rank that died or hangs when a collective fails.
// The training step itself stays examples/train's (step.hpp); only trainer.cpp calls this.
// world_size 1 never constructs a Distributed (no store, no process group).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <torch/torch.h>

#include "api.hpp"

namespace insta_dm::train {

class Distributed {
 public:
  /// Rendezvous: rank 0 listens on master_addr:master_port, every rank connects; throws
  /// std::invalid_argument for a bad rank / world size, std::runtime_error naming the master or the
  /// missing ranks when the rendezvous does not complete within timeout_s.
  explicit Distributed(const DistConfig& config);
  ~Distributed();
  Distributed(const Distributed&) = delete;
  Distributed& operator=(const Distributed&) = delete;

  int rank() const { return config_.rank; }
  int world_size() const { return config_.world_size; }
  const DistConfig& config() const { return config_; }

  /// Every rank publishes (name, value) pairs under `round` (a new name per call); throws
  /// std::invalid_argument on every rank, naming the first option whose value differs from rank 0's
  /// and both values.
  void check_same_options(const std::string& round, const std::vector<std::pair<std::string, std::string>>& options);

  /// Rank `root` has done `what` (e.g. prepared the data) before the others go on: the others wait.
  void wait_for(int root, const std::string& what);

  /// Overwrites the tensors of every rank with rank 0's (in flat buckets).
  void broadcast(const std::vector<torch::Tensor>& tensors, const char* what);

  /// Sums `values` over the ranks (one small all-reduce, doubles).
  std::vector<double> sum(const std::vector<double>& values, const char* what);

  /// Averages the gradients of `params` over the ranks in flat buckets: a parameter without a
  /// gradient on this rank counts as a zero gradient; one without a gradient on every rank
  /// (`defined_anywhere` false) keeps none. Returns the bytes all-reduced.
  std::int64_t average_gradients(const std::vector<torch::Tensor>& params, const std::vector<bool>& defined_anywhere);

  /// A 64-bit checksum of the tensors' bytes, the same on every rank or a std::runtime_error naming
  /// the step. Returns it.
  std::int64_t check_replicas(const std::vector<torch::Tensor>& tensors, std::int64_t step);

  /// --batch-norm sync: from now on until destruction every BatchNorm layer of the networks in
  /// training mode normalises by the mean and variance of all ranks' batches together (one
  /// all-reduce of per-channel sums in forward, one in backward), as torch.nn.SyncBatchNorm; the
  /// running statistics are updated alike on every rank.
  void synchronise_batch_norm();

  /// All ranks reach this point (the end of training) and stop their heartbeats.
  void finish();

  /// Seconds spent in collectives since the last call (communication time of a step).
  double take_communication_seconds();

 private:
  struct Impl;
  friend struct SyncBatchNormFunction;
  DistConfig config_;
  std::unique_ptr<Impl> impl_;
};

/// The hash of check_replicas (no communication): FNV-style over 64-bit words of every tensor.
std::int64_t parameter_checksum(const std::vector<torch::Tensor>& tensors);

}  // namespace insta_dm::train
