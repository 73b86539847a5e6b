// insta_dm/eval/depth.hpp against values computed by hand: crops, scaling, clamping, subsets,
// averaging, the released code's batch scaling, bad input. (The training application's wrapper,
// apps/train/metrics.hpp, keeps its own hand-computed tests in tests/train/metrics_test.cpp.)
#include <cmath>
#include <string>
#include <vector>

#include <catch2/catch.hpp>

#include <insta_dm/eval/depth.hpp>

using namespace insta_dm;
using namespace insta_dm::eval;

namespace {
using View2 = TensorView<const double, 2>;
View2 row(const std::vector<double>& v) { return View2(v.data(), {1, static_cast<Index>(v.size())}); }
DepthEvalOptions no_crop() {
  DepthEvalOptions o;
  o.crop = DepthCrop::none;
  return o;
}
}  // namespace

TEST_CASE("eval depth: defaults are the Eigen protocol of SfMLearner's eval_depth.py", "[eval]") {
  const DepthEvalOptions o;
  CHECK(o.min_depth == 1e-3);
  CHECK(o.max_depth == 80.0);
  CHECK(o.scaling == DepthScaling::median);
  CHECK(o.crop == DepthCrop::garg);
  CHECK(o.averaging == DepthAveraging::per_image);
  CHECK(o.clamp);
}

TEST_CASE("eval depth: Garg and Eigen crops on KITTI's 375 x 1242 (truncated fractions)", "[eval]") {
  const CropWindow g = crop_window(DepthCrop::garg, 375, 1242);
  // 0.40810811 * 375 = 153.04, 0.99189189 * 375 = 371.96, 0.03594771 * 1242 = 44.65, 0.96405229 * 1242 = 1197.35
  CHECK(g.r0 == 153);
  CHECK(g.r1 == 371);
  CHECK(g.c0 == 44);
  CHECK(g.c1 == 1197);
  const CropWindow e = crop_window(DepthCrop::eigen, 375, 1242);
  // 0.3324324 * 375 = 124.66, 0.91351351 * 375 = 342.57
  CHECK(e.r0 == 124);
  CHECK(e.r1 == 342);
  CHECK(e.c0 == 44);
  CHECK(e.c1 == 1197);
  const CropWindow n = crop_window(DepthCrop::none, 375, 1242);
  CHECK((n.r0 == 0 && n.r1 == 375 && n.c0 == 0 && n.c1 == 1242));
  CHECK(parse_depth_crop("eigen") == DepthCrop::eigen);
  CHECK_THROWS_WITH(parse_depth_crop("kitti"), Catch::Contains("'kitti'"));
}

TEST_CASE("eval depth: the crop drops the pixels outside it", "[eval]") {
  // 10 x 10: Garg keeps rows int(4.08) = 4 .. int(9.92) = 9 (exclusive), columns 0 .. 9 (exclusive).
  std::vector<double> gt(100, 10.0), pred(100, 10.0);
  pred[0] = 20.0;       // row 0: outside
  pred[9 * 10 + 5] = 20.0;  // row 9: outside
  pred[5 * 10 + 9] = 20.0;  // column 9: outside
  DepthEvalOptions o;
  o.scaling = DepthScaling::none;
  DepthEvaluator garg(o);
  garg.add(View2(pred.data(), {10, 10}), View2(gt.data(), {10, 10}));
  CHECK(garg.result().all.abs_rel == 0.0);
  CHECK(garg.result().all.pixels == 5 * 9);
  o.crop = DepthCrop::none;
  DepthEvaluator all(o);
  all.add(View2(pred.data(), {10, 10}), View2(gt.data(), {10, 10}));
  CHECK(all.result().all.abs_rel == Approx(3.0 / 100));
  CHECK(all.result().all.pixels == 100);
}

TEST_CASE("eval depth: metrics of one image by hand, median scaling and the cap", "[eval]") {
  // gt 2, 4, 8 valid; 100 beyond the cap and 0 invalid. pred 1, 1, 4 -> scale 4 / 1 -> 4, 4, 16.
  const std::vector<double> gt = {2, 4, 8, 100, 0}, pred = {1, 1, 4, 7, 3}, obj = {1, 0, 0, 0, 1};
  DepthEvaluator ev(no_crop(), {"object"});
  CHECK(ev.add(row(pred), row(gt), {row(obj)}) == Approx(4.0));
  const DepthEvalResult r = ev.result();
  CHECK(r.images == 1);
  CHECK(r.all.abs_rel == Approx(2.0 / 3));
  CHECK(r.all.sq_rel == Approx((4.0 / 2 + 64.0 / 8) / 3));
  CHECK(r.all.rmse == Approx(std::sqrt(68.0 / 3)));
  CHECK(r.all.rmse_log == Approx(std::log(2.0) * std::sqrt(2.0 / 3.0)));
  CHECK(r.all.a1 == Approx(1.0 / 3));
  CHECK(r.all.a3 == Approx(1.0 / 3));  // ratio 2 > 1.25^3 = 1.953
  CHECK(r.all.log_ratio == Approx(std::log(2.0)));  // log(4/2), log(4/4), log(16/8): median log 2
  CHECK(r.subset("object").abs_rel == Approx(1.0));
  CHECK(r.subset("object").pixels == 1);
  CHECK(r.subset("object").log_ratio == Approx(std::log(2.0)));
  CHECK(r.scales == std::vector<double>{4.0});
  CHECK_THROWS_WITH(r.subset("moving"), Catch::Contains("'moving'"));
}

TEST_CASE("eval depth: the log ratio is signed, the mean over images of each image's median", "[eval]") {
  DepthEvalOptions o = no_crop();
  o.scaling = DepthScaling::none;
  for (const DepthAveraging averaging : {DepthAveraging::per_image, DepthAveraging::pooled}) {
    o.averaging = averaging;
    DepthEvaluator ev(o);
    // Image 1: four pixels, log ratios 0, 0, log 2, log 2 -> median (even count) log 2 / 2.
    ev.add(row(std::vector<double>{1, 2, 8, 16}), row(std::vector<double>{1, 2, 4, 8}));
    // Image 2: three pixels placed twice too near -> median -log 2.
    ev.add(row(std::vector<double>{1, 2, 3}), row(std::vector<double>{2, 4, 6}));
    CHECK(ev.result().all.log_ratio == Approx((0.5 * std::log(2.0) - std::log(2.0)) / 2));
  }
}

TEST_CASE("eval depth: given scale, no scaling, no clamp", "[eval]") {
  const std::vector<double> gt = {10, 20}, pred = {1, 4};
  DepthEvalOptions o = no_crop();
  o.scaling = DepthScaling::given;
  o.scale = 10;  // -> 10, 40
  DepthEvaluator given(o);
  CHECK(given.add(row(pred), row(gt)) == 10.0);
  CHECK(given.result().all.abs_rel == Approx(0.5));
  o.scaling = DepthScaling::none;  // 1, 4 against 10, 20
  DepthEvaluator none(o);
  CHECK(none.add(row(pred), row(gt)) == 1.0);
  CHECK(none.result().all.abs_rel == Approx((0.9 + 0.8) / 2));
  // Clamping after scaling: 200 -> 80 against 70; without the clamp 200 stays.
  const std::vector<double> g2 = {70}, p2 = {200};
  DepthEvaluator clamped(o);
  clamped.add(row(p2), row(g2));
  CHECK(clamped.result().all.abs_rel == Approx(10.0 / 70));
  o.clamp = false;
  DepthEvaluator raw(o);
  raw.add(row(p2), row(g2));
  CHECK(raw.result().all.abs_rel == Approx(130.0 / 70));
}

TEST_CASE("eval depth: per-image against pooled averaging", "[eval]") {
  DepthEvalOptions o = no_crop();
  o.scaling = DepthScaling::none;
  const std::vector<double> g1 = {10}, p1 = {20};                  // AbsRel 1, squared error 100
  const std::vector<double> g3 = {10, 10, 10}, p3 = {10, 10, 10};  // AbsRel 0
  DepthEvaluator per_image(o);
  per_image.add(row(p1), row(g1));
  per_image.add(row(p3), row(g3));
  CHECK(per_image.result().all.abs_rel == Approx(0.5));
  CHECK(per_image.result().all.rmse == Approx(5.0));  // (10 + 0) / 2
  o.averaging = DepthAveraging::pooled;
  DepthEvaluator pooled(o);
  pooled.add(row(p1), row(g1));
  pooled.add(row(p3), row(g3));
  CHECK(pooled.result().all.abs_rel == Approx(0.25));
  CHECK(pooled.result().all.rmse == Approx(5.0));   // sqrt(100 / 4)
  CHECK(pooled.result().all.a1 == Approx(0.75));
  CHECK(pooled.result().all.images == 2);
  CHECK(pooled.result().all.pixels == 4);
}

TEST_CASE("eval depth: the released code's batch scaling uses the first image's median for the batch", "[eval]") {
  // Image 0: pred = gt / 2 (scale 2); image 1: pred = gt / 4 (its own scale 4).
  const std::vector<double> gt = {10, 20, 30, 10, 20, 30}, pred = {5, 10, 15, 2.5, 5, 7.5};
  const TensorView<const double, 3> G(gt.data(), {2, 1, 3}), P(pred.data(), {2, 1, 3});
  DepthEvaluator per_image(no_crop());
  CHECK(per_image.add_batch(P, G) == std::vector<double>{2.0, 4.0});
  CHECK(per_image.result().all.abs_rel == Approx(0.0).margin(1e-15));
  DepthEvalOptions o = no_crop();
  o.scaling = DepthScaling::batch_first_median;
  DepthEvaluator batch(o);
  CHECK(batch.add_batch(P, G) == std::vector<double>{2.0, 2.0});
  CHECK(batch.result().all.abs_rel == Approx(0.25));  // image 1 at half its depth: 0.5, averaged with 0
  // One image per call: the same as per-image median scaling.
  DepthEvaluator single(o);
  single.add(View2(pred.data() + 3, {1, 3}), View2(gt.data() + 3, {1, 3}));
  CHECK(single.result().scales == std::vector<double>{4.0});
}

TEST_CASE("eval depth: subsets, empty subsets and strided masks", "[eval]") {
  const std::vector<double> gt = {2, 4, 8, 16}, pred = {2, 4, 8, 32};
  const std::vector<double> m = {0, 0, 0, 0};
  DepthEvaluator ev(no_crop(), {"empty", "none_given"});
  ev.add(row(pred), row(gt), {row(m), View2()});
  const DepthEvalResult r = ev.result();
  CHECK(r.subset("empty").images == 0);
  CHECK(r.subset("none_given").images == 0);
  CHECK(r.all.images == 1);
  // A column of a (4, 2) array as the mask of a (1, 4) image: strides are honoured.
  const std::vector<double> two = {1, 0, 0, 1, 0, 1, 1, 0};  // column 0 = 1, 0, 0, 1
  DepthEvaluator s(no_crop(), {"col0"});
  s.add(row(pred), row(gt), {View2(two.data(), {1, 4}, {0, 2})});
  CHECK(s.result().subset("col0").pixels == 2);
}

TEST_CASE("eval depth: bad input names the argument", "[eval]") {
  const std::vector<double> gt = {5, 6}, nan = {1, std::nan("")}, neg = {1, -1}, three = {1, 2, 3};
  DepthEvaluator ev(no_crop(), {"a"});
  CHECK_THROWS_WITH(ev.add(row(nan), row(gt)), Catch::Contains("'pred'") && Catch::Contains("finite"));
  CHECK_THROWS_WITH(ev.add(row(neg), row(gt)), Catch::Contains("'pred'"));
  CHECK_THROWS_WITH(ev.add(row(three), row(gt)), Catch::Contains("'pred' has shape (1, 3), expected (1, 2)"));
  CHECK_THROWS_WITH(ev.add(row(gt), row(gt), {row(gt), row(gt)}), Catch::Contains("'masks'"));
  CHECK_THROWS_WITH(ev.add(row(gt), row(gt), {row(three)}), Catch::Contains("masks[0] ('a')"));
  CHECK_THROWS_WITH(ev.add(row(gt), View2()), Catch::Contains("'gt'"));
  DepthEvalOptions o;
  o.min_depth = 0;
  CHECK_THROWS_WITH(DepthEvaluator(o), Catch::Contains("min_depth"));
  o = DepthEvalOptions();
  o.scaling = DepthScaling::given;
  o.scale = -1;
  CHECK_THROWS_WITH(DepthEvaluator(o), Catch::Contains("'scale'"));
  CHECK_THROWS_WITH(DepthEvaluator({}, {"all"}), Catch::Contains("'subset_names'"));
  CHECK_THROWS_WITH(DepthEvaluator({}, {"x", "x"}), Catch::Contains("repeats 'x'"));
  CHECK_THROWS_WITH(DepthEvaluator({}, {"a\"b"}), Catch::Contains("'subset_names'"));
  CHECK_THROWS_WITH(parse_depth_scaling("mean"), Catch::Contains("'mean'"));
  std::vector<double> empty;
  CHECK_THROWS_WITH(median(empty), Catch::Contains("'v'"));
}

TEST_CASE("eval depth: float views, table and JSON state the options", "[eval]") {
  const std::vector<float> gt = {2, 4}, p = {2, 4}, m = {1, 0};
  DepthEvaluator ev(no_crop(), {"object"});
  using V = TensorView<const float, 2>;
  ev.add<float>(V(p.data(), {1, 2}), V(gt.data(), {1, 2}), {V(m.data(), {1, 2})});
  const std::string j = depth_result_json(ev.result());
  CHECK(j.find("\"scaling\": \"median\"") != std::string::npos);
  CHECK(j.find("\"crop\": \"none\"") != std::string::npos);
  CHECK(j.find("\"averaging\": \"per_image\"") != std::string::npos);
  CHECK(j.find("\"object\": {\"abs_rel\": 0,") != std::string::npos);
  const std::string t = format_depth_table(ev.result());
  CHECK(t.find("AbsRel") != std::string::npos);
  CHECK(t.find("object") != std::string::npos);
  std::vector<double> even = {4, 1, 3, 2}, odd = {3, 1, 2};
  CHECK(median(even) == 2.5);  // numpy: the mean of the two middle values
  CHECK(median(odd) == 2.0);
}
