// Smoke test of the training application (apps/train): a few steps of the complete method at a tiny
// size on a tiny synthetic dataset. The loss decreases, checkpoints round-trip (the evaluation of
// the reloaded checkpoint equals the one at the end of training), --resume gives exactly the losses
// of an uninterrupted run, and a NaN loss stops the run keeping the last good checkpoint.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <string>
#include <vector>

#include <catch2/catch.hpp>

#include "api.hpp"

using namespace insta_dm;
using namespace insta_dm::train;
namespace fs = std::filesystem;

namespace {

std::string work_dir() {
  static const std::string dir = [] {
    const fs::path p = fs::temp_directory_path() / "insta_dm_train_smoke";
    fs::remove_all(p / "runs");
    fs::create_directories(p);
    return p.string();
  }();
  return dir;
}

TrainConfig tiny_config(const std::string& run) {
  TrainConfig c;
  c.data.cache = work_dir() + "/cache";
  c.data.width = 64;
  c.data.height = 32;
  c.data.synthetic_scenes = 2;
  c.data.synthetic_frames = 8;
  c.data.synthetic_objects = 4;
  c.data.eval_frames = 4;
  c.data.verbose = false;
  c.out = work_dir() + "/runs/" + run;
  c.batch_size = 2;
  c.steps = 6;
  c.lr = 2e-4;
  c.threads = 2;
  c.vis_every = 3;
  c.checkpoint_every = 3;
  c.progress = false;
  return c;
}

// A run of `steps` steps without evaluation and pictures, for tests of single options.
TrainConfig short_config(const std::string& run, std::int64_t steps) {
  TrainConfig c = tiny_config(run);
  c.steps = steps;
  c.evaluate_at_end = false;
  c.write_pictures = false;
  return c;
}

double mean(const std::vector<StepLog>& log, std::size_t first, std::size_t count) {
  double s = 0;
  for (std::size_t i = first; i < first + count; ++i) s += log[i].loss;
  return s / double(count);
}

// The rows of a CSV file after its header, each split at the commas.
std::vector<std::vector<std::string>> csv_rows(const std::string& path, std::string* header = nullptr) {
  std::ifstream f(path);
  std::string line;
  std::getline(f, line);
  if (header) *header = line;
  std::vector<std::vector<std::string>> rows;
  while (std::getline(f, line)) {
    std::vector<std::string> cells(1);
    for (const char ch : line) {
      if (ch == ',') cells.emplace_back();
      else cells.back() += ch;
    }
    rows.push_back(cells);
  }
  return rows;
}

}  // namespace

TEST_CASE("the complete method trains: finite terms, decreasing loss, pictures, evaluation", "[smoke]") {
  TrainConfig c = tiny_config("decrease");
  c.steps = 40;
  c.lr = 1e-3;
  c.overfit_batch = true;  // one fixed batch: the loss must fall
  c.vis_every = 20;
  const TrainResult r = train_model(c);
  REQUIRE(r.log.size() == 40);
  CHECK_FALSE(r.stopped_on_nan);
  for (const StepLog& s : r.log) {
    CHECK(std::isfinite(s.loss));
    CHECK(s.reconstruction > 0);
    CHECK(s.smoothness >= 0);
  }
  // Instances reach Obj-PoseNet, L_g and L_t are active.
  CHECK(std::accumulate(r.log.begin(), r.log.end(), std::int64_t(0),
                        [](std::int64_t a, const StepLog& s) { return a + s.instances; }) > 0);
  CHECK(r.log.back().geometric > 0);
  const double first = mean(r.log, 0, 5), last = mean(r.log, 35, 5);
  INFO("mean loss of steps 0-4: " << first << ", of steps 35-39: " << last);
  CHECK(last < 0.9 * first);  // measured: last / first = 0.24
  CHECK(fs::is_regular_file(c.out + "/checkpoint.pt"));
  CHECK(fs::is_regular_file(c.out + "/log.csv"));
  CHECK(fs::is_regular_file(c.out + "/pictures/step_000020.png"));
  CHECK(fs::is_regular_file(c.out + "/pictures/last.png"));
  REQUIRE(r.evaluated);
  CHECK(fs::is_regular_file(c.out + "/eval.json"));
  CHECK(r.eval.all.images == 4);
  CHECK(r.eval.all.abs_rel > 0);
  CHECK(std::isfinite(r.eval.all.abs_rel));
  // No bound on the model's held-out AbsRel: 40 steps on one batch at lr 1e-3 overfit it (with the
  // default --pose-order temporal, measured 1.71; before, with both: 0.51, about a constant). The floor
  // on the same frames is a constant depth's, about 0.5.
  CHECK(r.eval_constant.all.abs_rel > 0.3);
  CHECK(r.eval_constant.all.abs_rel < 0.7);
  // Round trip: the reloaded checkpoint evaluates exactly as the model at the end of training.
  EvalConfig e;
  e.data = c.data;
  e.checkpoint = r.checkpoint;
  e.threads = 2;
  const EvalResult again = evaluate(e);
  CHECK(again.all.abs_rel == r.eval.all.abs_rel);
  CHECK(again.object.abs_rel == r.eval.object.abs_rel);
  // Inference writes a depth map.
  InferConfig ic;
  ic.checkpoint = r.checkpoint;
  ic.out_dir = c.out + "/infer";
  ic.images = {c.out + "/pictures/last.png"};
  ic.threads = 2;
  CHECK(infer(ic).size() == 2);
  CHECK(fs::is_regular_file(c.out + "/infer/last_depth.npy"));
}

TEST_CASE("--resume continues exactly: same losses as an uninterrupted run", "[smoke]") {
  TrainConfig whole = tiny_config("whole");
  const TrainResult a = train_model(whole);
  REQUIRE(a.log.size() == 6);

  TrainConfig part = tiny_config("part");
  part.steps = 3;
  part.evaluate_at_end = false;
  const TrainResult b1 = train_model(part);
  REQUIRE(b1.log.size() == 3);
  for (int i = 0; i < 3; ++i) CHECK(b1.log[static_cast<std::size_t>(i)].loss == a.log[static_cast<std::size_t>(i)].loss);
  part.steps = 6;
  part.resume = true;
  part.evaluate_at_end = true;
  const TrainResult b2 = train_model(part);
  REQUIRE(b2.log.size() == 3);
  for (int i = 0; i < 3; ++i) {
    CHECK(b2.log[static_cast<std::size_t>(i)].step == i + 3);
    CHECK(b2.log[static_cast<std::size_t>(i)].loss == a.log[static_cast<std::size_t>(i + 3)].loss);
  }
  CHECK(b2.eval.all.abs_rel == a.eval.all.abs_rel);
  // A checkpoint of another configuration is refused.
  TrainConfig other = part;
  other.data.max_instances = 2;
  CHECK_THROWS_AS(train_model(other), std::invalid_argument);
  other = part;
  other.pose_order = "both";  // the same weights, another meaning of the second PoseNet call
  CHECK_THROWS_WITH(train_model(other), Catch::Contains("pose_order=temporal") && Catch::Contains("pose_order=both"));
}

TEST_CASE("--eval-every: held-out metrics during training, the training unchanged, resumed without duplicates",
          "[smoke]") {
  TrainConfig plain = tiny_config("eval_every_none");
  plain.write_pictures = false;
  const TrainResult a = train_model(plain);
  CHECK(a.eval_history.empty());
  CHECK_FALSE(fs::exists(plain.out + "/eval_log.csv"));

  TrainConfig c = tiny_config("eval_every");
  c.write_pictures = false;
  c.eval_every = 3;
  const TrainResult b = train_model(c);
  REQUIRE(b.log.size() == a.log.size());
  for (std::size_t i = 0; i < a.log.size(); ++i) CHECK(b.log[i].loss == a.log[i].loss);  // bitwise
  CHECK(b.eval.all.abs_rel == a.eval.all.abs_rel);
  REQUIRE(b.eval_history.size() == 2);
  CHECK(b.eval_history[0].first == 3);
  CHECK(b.eval_history[1].first == 6);
  // After the last step the model is the one evaluated at the end.
  CHECK(b.eval_history[1].second.all.abs_rel == b.eval.all.abs_rel);
  CHECK(b.eval_history[1].second.object.a1 == b.eval.object.a1);
  CHECK(b.eval_history[0].second.all.abs_rel != b.eval_history[1].second.all.abs_rel);
  std::string header;
  const auto rows = csv_rows(c.out + "/eval_log.csv", &header);
  CHECK(header.rfind("step,abs_rel_all,abs_rel_background,abs_rel_object,", 0) == 0);
  REQUIRE(rows.size() == 2);
  CHECK(rows[0][0] == "3");
  CHECK(rows[1][0] == "6");
  CHECK(std::stod(rows[1][1]) == Approx(b.eval.all.abs_rel).epsilon(1e-5));
  CHECK(std::stod(rows[1][3]) == Approx(b.eval.object.abs_rel).epsilon(1e-5));
  // The Ego-PoseNet's odometry in the columns ate_snippet3 and ate_sim3, as at the end of the run.
  CHECK(header.find(",ate_snippet3,ate_sim3") != std::string::npos);
  REQUIRE(b.eval.odometry.evaluated);
  CHECK(b.eval_history[1].second.odometry.snippet3_mean == b.eval.odometry.snippet3_mean);
  CHECK(std::stod(rows[1][13]) == Approx(b.eval.odometry.snippet3_mean).epsilon(1e-5));
  CHECK(b.eval_history[0].second.odometry.snippet3_mean != b.eval.odometry.snippet3_mean);

  // A run that stops (NaN) after the row of step 3 was written but with the checkpoint of step 2
  // on disk: resuming drops that row and writes it again, so rows 3 and 6 appear once each.
  TrainConfig part = tiny_config("eval_every_part");
  part.write_pictures = false;
  part.eval_every = 3;
  part.steps = 6;
  part.checkpoint_every = 2;
  part.inject_nan_at_step = 3;
  const TrainResult stopped = train_model(part);
  REQUIRE(stopped.stopped_on_nan);
  REQUIRE(csv_rows(part.out + "/eval_log.csv").size() == 1);
  part.inject_nan_at_step = -1;
  part.steps = 6;
  part.resume = true;
  const TrainResult resumed = train_model(part);
  REQUIRE(resumed.eval_history.size() == 2);
  CHECK(resumed.eval_history[0].second.all.abs_rel == b.eval_history[0].second.all.abs_rel);
  CHECK(resumed.eval_history[1].second.all.abs_rel == b.eval.all.abs_rel);
  const auto rows2 = csv_rows(part.out + "/eval_log.csv");
  REQUIRE(rows2.size() == 2);
  CHECK(rows2[0][0] == "3");
  CHECK(rows2[1][0] == "6");
  CHECK(rows2[0][1] == rows[0][1]);
  // Resumed from the checkpoint of step 3, an evaluated step: its row is kept, not written twice.
  TrainConfig at3 = tiny_config("eval_every_at3");
  at3.write_pictures = false;
  at3.evaluate_at_end = false;
  at3.eval_every = 3;
  at3.steps = 3;
  train_model(at3);
  at3.steps = 6;
  at3.resume = true;
  train_model(at3);
  const auto rows3 = csv_rows(at3.out + "/eval_log.csv");
  REQUIRE(rows3.size() == 2);
  CHECK(rows3[0] == rows[0]);
  CHECK(rows3[1] == rows[1]);

  TrainConfig bad = short_config("eval_every_bad", 1);
  bad.eval_every = -1;
  CHECK_THROWS_WITH(train_model(bad), Catch::Contains("--eval-every"));
}

TEST_CASE("a NaN loss stops the run and keeps the last good checkpoint", "[smoke]") {
  TrainConfig c = tiny_config("nan");
  c.steps = 10;
  c.checkpoint_every = 2;
  c.inject_nan_at_step = 5;
  const TrainResult r = train_model(c);
  CHECK(r.stopped_on_nan);
  CHECK(r.log.size() == 6);
  CHECK(fs::is_regular_file(c.out + "/checkpoint.pt"));
  // The checkpoint is the one of step 4: resuming (without the NaN) continues from there.
  c.inject_nan_at_step = -1;
  c.resume = true;
  c.steps = 5;
  c.evaluate_at_end = false;
  const TrainResult again = train_model(c);
  REQUIRE(again.log.size() == 1);
  CHECK(again.log[0].step == 4);
  CHECK(again.log[0].loss == r.log[4].loss);
}

TEST_CASE("every variant of Table 3 runs a step", "[smoke]") {
  for (Variant v : all_variants()) {
    TrainConfig c = tiny_config(std::string("variant_") + name_of(v));
    c.variant = v;
    c.steps = 1;
    c.evaluate_at_end = false;
    c.write_pictures = v == Variant::inverse;
    const TrainResult r = train_model(c);
    REQUIRE(r.log.size() == 1);
    CHECK(std::isfinite(r.log[0].loss));
    CHECK((r.log[0].geometric > 0) == flags_of(v).geometric);
  }
  CHECK_THROWS_AS(parse_variant("nope"), std::invalid_argument);
  TrainConfig bad = tiny_config("bad");
  bad.batch_size = 0;
  CHECK_THROWS_AS(train_model(bad), std::invalid_argument);
  bad = tiny_config("bad");
  bad.data.width = 8;
  CHECK_THROWS_AS(train_model(bad), std::invalid_argument);
  for (double v : {0.0, -1.0, std::nan("")}) {
    bad = tiny_config("bad");
    bad.pose_lr_scale = v;
    CHECK_THROWS_AS(train_model(bad), std::invalid_argument);
    bad = tiny_config("bad");
    bad.oracle_depth = true;
    bad.oracle_depth_scale = v;
    CHECK_THROWS_AS(train_model(bad), std::invalid_argument);
  }
}

TEST_CASE("--pose-lr-scale changes only the PoseNets' learning rate", "[smoke]") {
  // Same seed: the same first loss. The depth after one step depends on DepthNet's update only, so
  // it is the same; the poses after one step depend on the PoseNets' update, which is 10x larger.
  std::vector<StepLog> logs[2];
  for (int i = 0; i < 2; ++i) {
    TrainConfig c = short_config(i == 0 ? "pose_lr_1" : "pose_lr_10", 2);
    c.overfit_batch = true;
    c.pose_lr_scale = i == 0 ? 1.0 : 10.0;
    logs[i] = train_model(c).log;
    REQUIRE(logs[i].size() == 2);
  }
  CHECK(logs[0][0].loss == logs[1][0].loss);
  CHECK(logs[0][1].mean_depth == logs[1][1].mean_depth);
  CHECK(logs[0][1].ego_translation != logs[1][1].ego_translation);
}

TEST_CASE("--oracle-depth replaces DepthNet by the ground truth times --oracle-depth-scale", "[smoke]") {
  double depth[2] = {0, 0};
  for (int i = 0; i < 2; ++i) {
    TrainConfig c = short_config(i == 0 ? "oracle_1" : "oracle_001", 1);
    c.oracle_depth = true;
    c.oracle_depth_scale = i == 0 ? 1.0 : 0.01;
    const TrainResult r = train_model(c);
    REQUIRE(r.log.size() == 1);
    depth[i] = r.log[0].mean_depth;
  }
  CHECK(depth[0] > 1.0);  // metres: the synthetic scenes' ground truth
  CHECK(depth[1] == Approx(0.01 * depth[0]).epsilon(1e-5));
}

TEST_CASE("--pose-order temporal: with the true depth the PoseNets find the direction of travel and the objects' motion",
          "[smoke]") {
  // The synthetic camera drives forward (about 1 m per frame). Seeing every pair in temporal order,
  // the PoseNet's mean output alone carries that motion, and the mean forward translation becomes
  // positive within a few steps. With both orders (the PoseNet regresses P_{a->b} and P_{b->a}) the
  // two orders' gradients cancel until it learns to tell them apart: it stays near zero.
  // The Obj-PoseNet too sees every instance pair in temporal order: where the intermediate frame
  // is the earlier one its pair is swapped and its output inverted. Were the swapped rows left
  // uninverted, half its outputs would mean the opposite motion and their gradients would cancel
  // in the same way. (Inverting the other rows instead is an equivalent convention: the network
  // then regresses P_{b->a}.)
  // Measured (64x32, dataset v2): mean ego_forward over steps 20-39, temporal 9.9e-4, both 1.2e-5;
  // mean object |t| over steps 40-59, temporal 8.5e-3, both 1.6e-4 (the same on the library's
  // objective, 2026-12-18); with the swapped rows left uninverted (a temporary mutation of the step
  // before it moved onto the library's objective) 1.4e-4, and with the other rows inverted 8.8e-3.
  double forward[2] = {0, 0}, object[2] = {0, 0}, ego_cos[2] = {0, 0}, parked[2] = {0, 0};
  for (int i = 0; i < 2; ++i) {
    TrainConfig c = short_config(i == 0 ? "pose_order_temporal" : "pose_order_both", 60);
    c.oracle_depth = true;
    c.pose_order = i == 0 ? "temporal" : "both";
    const TrainResult r = train_model(c);
    REQUIRE(r.log.size() == 60);
    for (std::size_t k = 20; k < 40; ++k) forward[i] += r.log[k].ego_forward / 20.0;
    for (std::size_t k = 40; k < 60; ++k) {
      object[i] += r.log[k].obj_translation / 20.0;
      ego_cos[i] += r.log[k].ego_motion_cos / 20.0;
      parked[i] += r.log[k].parked_motion_ratio / 20.0;
    }
  }
  UNSCOPED_INFO("mean object |t| over steps 40-59: temporal " << object[0] << ", both " << object[1]);
  UNSCOPED_INFO("mean cosine of the ego translation with the ground truth over steps 40-59: temporal "
                << ego_cos[0] << ", both " << ego_cos[1] << "; parked_motion_ratio " << parked[0] << ", " << parked[1]);
  // The ground truth of the synthetic data (Batch::ego_motion): the temporal-order Ego-PoseNet
  // points its translations the right way (measured: mean cosine 0.946 over steps 40-59, with
  // both orders 0.031). Its magnitude is still ~10% of the truth (ego_motion_scale 9.5e-4 against
  // the oracle scale 0.01): the only instances this tiny scene shows are parked (objects.txt), and
  // the Obj-PoseNet's 8.5e-3 makes up for the missing ego-motion on them (parked_motion_ratio 8.5).
  CHECK(ego_cos[0] > 0.8);
  CHECK(ego_cos[0] > ego_cos[1] + 0.5);
  CHECK(std::isfinite(parked[0]));
  CHECK(forward[0] > 2e-4);
  CHECK(forward[0] > 10 * std::abs(forward[1]));
  CHECK(object[0] > 2e-3);
  CHECK(object[0] > 10 * object[1]);
  TrainConfig bad = tiny_config("bad");
  bad.pose_order = "sideways";
  CHECK_THROWS_WITH(train_model(bad), Catch::Contains("--pose-order") && Catch::Contains("sideways"));
}
