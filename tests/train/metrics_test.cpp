// The depth metrics of apps/train/metrics.hpp against values computed by hand.
#include <cmath>
#include <vector>

#include <catch2/catch.hpp>

#include <insta_dm/synthetic/scene.hpp>

#include "metrics.hpp"

using namespace insta_dm::train;

TEST_CASE("median of odd and even counts", "[metrics]") {
  std::vector<double> a = {3, 1, 2};
  CHECK(median(a) == 2.0);
  std::vector<double> b = {4, 1, 3, 2};
  CHECK(median(b) == 2.5);
  std::vector<double> e;
  CHECK_THROWS_AS(median(e), std::invalid_argument);
}

TEST_CASE("metrics of one image by hand: median scaling, the 80 m cap, subsets", "[metrics]") {
  // gt 2, 4, 8 valid; 100 beyond the cap (ignored); 0 invalid (ignored).
  // pred 1, 1, 4 -> scale median(gt) / median(pred) = 4 / 1 -> 4, 4, 16.
  const std::vector<float> gt = {2, 4, 8, 100, 0};
  const std::vector<float> pred = {1, 1, 4, 7, 3};
  const std::vector<float> obj = {1, 0, 0, 0, 1};  // pixel 0 is an object pixel
  DepthEvaluator ev;
  const double scale = ev.add(pred.data(), gt.data(), obj.data(), 5);
  CHECK(scale == Approx(4.0));
  const EvalResult r = ev.result();
  CHECK(r.images == 1);
  // all: errors 2, 0, 8 at gt 2, 4, 8
  CHECK(r.all.abs_rel == Approx((1.0 + 0.0 + 1.0) / 3));
  CHECK(r.all.sq_rel == Approx((4.0 / 2 + 0 + 64.0 / 8) / 3));
  CHECK(r.all.rmse == Approx(std::sqrt((4.0 + 0 + 64.0) / 3)));
  CHECK(r.all.rmse_log == Approx(std::log(2.0) * std::sqrt(2.0 / 3.0)));
  CHECK(r.all.a1 == Approx(1.0 / 3));
  CHECK(r.all.a2 == Approx(1.0 / 3));
  CHECK(r.all.a3 == Approx(1.0 / 3));  // ratio 2 > 1.25^3 = 1.953
  CHECK(r.all.pixels == 3);
  // object: pixel 0 only; background: pixels 1, 2
  CHECK(r.object.abs_rel == Approx(1.0));
  CHECK(r.object.pixels == 1);
  CHECK(r.background.abs_rel == Approx(0.5));
  CHECK(r.background.rmse == Approx(std::sqrt(64.0 / 2)));
  CHECK(r.background.a1 == Approx(0.5));
}

TEST_CASE("metrics: predictions clamped to the cap after scaling; averaged per image", "[metrics]") {
  DepthEvaluator ev;
  // Image 1: perfect up to scale (pred = gt / 10): all errors 0.
  const std::vector<float> gt1 = {10, 20, 30}, p1 = {1, 2, 3};
  ev.add(p1.data(), gt1.data(), nullptr, 3);
  // Image 2: gt 10, 10, 70; pred 1, 1, 16 -> scale 10 -> 10, 10, 160 -> clamped to 80.
  const std::vector<float> gt2 = {10, 10, 70}, p2 = {1, 1, 16};
  ev.add(p2.data(), gt2.data(), nullptr, 3);
  const EvalResult r = ev.result();
  CHECK(r.images == 2);
  CHECK(r.all.images == 2);
  const double abs_rel2 = (10.0 / 70) / 3;
  CHECK(r.all.abs_rel == Approx(abs_rel2 / 2));
  CHECK(r.all.rmse == Approx(std::sqrt(100.0 / 3) / 2));
  CHECK(r.all.a1 == Approx(1.0));  // 80 / 70 = 1.14 < 1.25
  // No mask given: everything is background, no object image.
  CHECK(r.object.images == 0);
  CHECK(r.object.abs_rel == 0.0);
  CHECK(r.background.abs_rel == Approx(r.all.abs_rel));
}

TEST_CASE("metrics reject bad predictions and bad ranges", "[metrics]") {
  DepthEvaluator ev;
  const std::vector<float> gt = {5, 6}, bad = {1, std::nanf("")}, neg = {1, -1};
  CHECK_THROWS_AS(ev.add(bad.data(), gt.data(), nullptr, 2), std::invalid_argument);
  CHECK_THROWS_AS(ev.add(neg.data(), gt.data(), nullptr, 2), std::invalid_argument);
  CHECK_THROWS_AS(ev.add(gt.data(), gt.data(), nullptr, 0), std::invalid_argument);
  CHECK_THROWS_AS(DepthEvaluator(0, 80), std::invalid_argument);
  CHECK_THROWS_AS(DepthEvaluator(1, 0.5), std::invalid_argument);
  // An image without valid ground truth counts as an image but adds no pixels.
  const std::vector<float> none = {0, 200};
  ev.add(gt.data(), none.data(), nullptr, 2);
  CHECK(ev.result().images == 1);
  CHECK(ev.result().all.images == 0);
}

TEST_CASE("metrics: object pixels split by motion label; background and unknown objects in no split", "[metrics]") {
  // scale: median(gt) / median(pred) = 4 / 4 = 1 (gt 2, 4, 4, 8, 8 sorted; pred 2, 4, 4, 4, 16).
  const std::vector<float> gt = {2, 4, 4, 8, 8};
  const std::vector<float> pred = {4, 4, 2, 4, 16};
  const std::vector<float> obj = {1, 1, 1, 1, 0};
  // pixel 0 parked (|4-2|/2 = 1), 1 unknown object (0), 2 with the camera (|2-4|/4 = 0.5),
  // 3 with the camera (|4-8|/8 = 0.5), 4 background labelled 1 (ignored: not an object pixel).
  const std::vector<std::uint8_t> motion = {1, 0, 3, 3, 1};
  DepthEvaluator ev;
  CHECK(ev.add(pred.data(), gt.data(), obj.data(), 5, motion.data()) == Approx(1.0));
  const EvalResult r = ev.result();
  CHECK(r.object.pixels == 4);
  CHECK(r.object.abs_rel == Approx((1.0 + 0 + 0.5 + 0.5) / 4));
  CHECK(r.parked.pixels == 1);
  CHECK(r.parked.abs_rel == Approx(1.0));
  CHECK(r.moving.images == 0);
  CHECK(r.with_camera.pixels == 2);
  CHECK(r.with_camera.abs_rel == Approx(0.5));
  CHECK(r.with_camera.a1 == Approx(0.0));  // ratios 2 and 2
  CHECK(r.background.pixels == 1);
  // Without labels no split has images.
  DepthEvaluator plain;
  plain.add(pred.data(), gt.data(), obj.data(), 5);
  CHECK(plain.result().parked.images == 0);
  CHECK(plain.result().with_camera.images == 0);
  CHECK(plain.result().object.abs_rel == Approx(r.object.abs_rel));
  // Labels beyond ObjectMotion::with_camera are an error naming the argument.
  const std::vector<std::uint8_t> bad = {4, 0, 0, 0, 0};
  CHECK_THROWS_WITH(ev.add(pred.data(), gt.data(), obj.data(), 5, bad.data()), Catch::Contains("'motion'"));
  CHECK(object_motion_from_name("with_camera") == ObjectMotion::with_camera);
  CHECK(object_motion_from_name("parked") == ObjectMotion::parked);
  CHECK(object_motion_from_name("moving") == ObjectMotion::moving);
  CHECK(object_motion_from_name("car") == ObjectMotion::unknown);
  CHECK(motion_group("with_camera", "car") == MotionGroup::with_camera);
  CHECK(motion_group("moving", "car") == MotionGroup::moving_car);
  CHECK(motion_group("moving", "pedestrian") == MotionGroup::moving_pedestrian);
  CHECK(motion_group("parked", "pedestrian") == MotionGroup::parked);
  CHECK(motion_group("moving", "cyclist") == MotionGroup::unknown);
  CHECK(motion_group("flying", "car") == MotionGroup::unknown);
}

TEST_CASE("metrics JSON and table name every subset", "[metrics]") {
  DepthEvaluator ev;
  const std::vector<float> gt = {2, 4}, p = {2, 4}, m = {1, 0};
  ev.add(p.data(), gt.data(), m.data(), 2);
  const std::string j = eval_json(ev.result());
  CHECK(j.find("\"all\"") != std::string::npos);
  CHECK(j.find("\"background\"") != std::string::npos);
  CHECK(j.find("\"object\"") != std::string::npos);
  CHECK(j.find("\"abs_rel\": 0,") != std::string::npos);
  CHECK(j.find("\"parked\"") != std::string::npos);
  CHECK(j.find("\"moving\"") != std::string::npos);
  CHECK(j.find("\"with_camera\"") != std::string::npos);
  const std::string t = format_metrics_table(ev.result());
  CHECK(t.find("AbsRel") != std::string::npos);
  CHECK(t.find("object") != std::string::npos);
  CHECK(t.find("w/ camera") == std::string::npos);  // no motion labels: no such row
  const std::vector<std::uint8_t> labels = {3, 0};
  ev.add(p.data(), gt.data(), m.data(), 2, labels.data());
  CHECK(format_metrics_table(ev.result()).find("w/ camera") != std::string::npos);
  CHECK(format_metrics_table(ev.result()).find("parked") == std::string::npos);
}

TEST_CASE("odometry metrics: exact relative poses score 0; a scale error is aligned away", "[metrics]") {
  insta_dm::synthetic::SceneConfig sc;
  sc.num_frames = 12;
  sc.num_objects = 0;
  std::vector<insta_dm::eval::Trajectory> gt;
  std::vector<std::vector<insta_dm::eval::PoseVector>> rel;
  for (std::uint64_t seed : {1, 2}) {
    sc.seed = seed;
    gt.push_back(insta_dm::synthetic::make_scene(sc).camera_to_world);
    rel.push_back(insta_dm::eval::relative_pose_vectors(gt.back()));
    for (auto& xi : rel.back()) xi.head<3>() *= 0.01;  // network units: 0.01 per metre
  }
  const OdometryMetrics m = odometry_metrics(gt, rel);
  CHECK(m.evaluated);
  CHECK(m.sequences == 2);
  CHECK(m.frames == 24);
  CHECK(m.snippets3 == 2 * 10);
  CHECK(m.snippets5 == 2 * 8);
  CHECK(m.snippet3_mean < 1e-9);
  CHECK(m.snippet5_mean < 1e-9);
  CHECK(m.ate_sequences == 2);
  CHECK(m.ate_rmse < 1e-6);
  CHECK(m.ate_scale == Approx(100.0));
  CHECK(m.forward_snippet3_mean > 0);  // the synthetic camera turns and bobs
  // On a straight path at constant speed a constant forward motion is exact.
  insta_dm::eval::Trajectory line;
  for (int i = 0; i < 6; ++i) line.push_back({Eigen::Matrix3d::Identity(), Eigen::Vector3d(0, 0, 0.8 * i)});
  const OdometryMetrics straight = odometry_metrics({line}, {insta_dm::eval::relative_pose_vectors(line)});
  CHECK(straight.forward_snippet3_mean < 1e-12);
  CHECK(straight.forward_snippet5_mean < 1e-12);
  CHECK(straight.ate_sequences == 0);  // collinear: no Sim(3) alignment
  // A prediction that does not move scores the ground truth's own motion.
  for (auto& r : rel)
    for (auto& xi : r) xi.setZero();
  const OdometryMetrics still = odometry_metrics(gt, rel);
  CHECK(still.snippet3_mean > 0.1);
  CHECK(still.ate_sequences == 0);  // a single point cannot be aligned
  EvalResult e;
  e.odometry = m;
  CHECK(format_metrics_table(e).find("snippet ATE 3 frames") != std::string::npos);
  CHECK(eval_json(e).find("\"odometry\": {\"evaluated\": true") != std::string::npos);
  CHECK(format_metrics_table(EvalResult()).find("ATE") == std::string::npos);  // no poses: no line
  rel[0].pop_back();
  CHECK_THROWS_WITH(odometry_metrics(gt, rel), Catch::Contains("sequence 0 has 12 poses but 10 relative poses"));
  CHECK_THROWS_WITH(odometry_metrics(gt, {}), Catch::Contains("as many sequences"));
}
