// Tests of the auto-annotation (insta_dm/tracking/, paper §4.2), its file formats
// (insta_dm/io/mots.hpp) and the simulated segmenter (insta_dm/synthetic/segmenter.hpp).
#include <catch2/catch.hpp>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>

#include <insta_dm/io/kitti_vis.hpp>
#include <insta_dm/io/mots.hpp>
#include <insta_dm/io/mots_png.hpp>
#include <insta_dm/synthetic/render.hpp>
#include <insta_dm/synthetic/scene.hpp>
#include <insta_dm/synthetic/segmenter.hpp>
#include <insta_dm/tracking/association.hpp>
#include <insta_dm/tracking/flow_consistency.hpp>
#include <insta_dm/tracking/mots_metrics.hpp>
#include <insta_dm/tracking/tracker.hpp>

using namespace insta_dm;
namespace fs = std::filesystem;

namespace {

Tensor<float, 3> uniform_flow(Index H, Index W, float u, float v) {
  Tensor<float, 3> f({2, H, W});
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      f(0, y, x) = u;
      f(1, y, x) = v;
    }
  return f;
}

/// A stack of axis-aligned boxes [x0, x1) x [y0, y1).
Tensor<float, 3> boxes(Index H, Index W, const std::vector<std::array<Index, 4>>& b) {
  Tensor<float, 3> m({static_cast<Index>(b.size()), H, W});
  for (std::size_t k = 0; k < b.size(); ++k)
    for (Index y = b[k][1]; y < b[k][3]; ++y)
      for (Index x = b[k][0]; x < b[k][2]; ++x) m(static_cast<Index>(k), y, x) = 1;
  return m;
}

std::string temp_dir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("insta_dm_test_tracking_" + name);
  fs::remove_all(p);
  fs::create_directories(p);
  return p.string();
}

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "(no exception)";
}

}  // namespace

// ------------------------------------------------------------------------------------------------
// Flow consistency (UnFlow)

TEST_CASE("flow consistency: a known occlusion and disocclusion", "[tracking]") {
  // Background static, an object at x = 2, 3 moves right by 2: in frame b it covers x = 4, 5.
  const Index H = 1, W = 8;
  Tensor<float, 3> f_ab({2, H, W}), f_ba({2, H, W});
  f_ab(0, 0, 2) = f_ab(0, 0, 3) = 2;
  f_ba(0, 0, 4) = f_ba(0, 0, 5) = -2;
  const auto c = tracking::flow_consistency(f_ab, f_ba);
  for (Index x : {0, 1, 2, 3, 6, 7}) CHECK(c(0, x) == 1.0f);
  CHECK(c(0, 4) == 0.0f);  // background of a behind the object in b: occluded
  CHECK(c(0, 5) == 0.0f);
  const auto d = tracking::flow_consistency(f_ba, f_ab);
  CHECK(d(0, 2) == 0.0f);  // background of b uncovered by the object: disoccluded
  CHECK(d(0, 3) == 0.0f);
  for (Index x : {0, 1, 4, 5, 6, 7}) CHECK(d(0, x) == 1.0f);
  // Leaving the image is never consistent.
  const auto e = tracking::flow_consistency(uniform_flow(H, W, 1, 0), uniform_flow(H, W, -1, 0));
  CHECK(e(0, 6) == 1.0f);
  CHECK(e(0, 7) == 0.0f);
}

TEST_CASE("flow consistency: UnFlow's alpha_1 = 0.01, alpha_2 = 0.5", "[tracking]") {
  // |10 + b|^2 < 0.01 (100 + b^2) + 0.5: b = -9 gives 1 < 2.31, b = -8 gives 4 > 2.14.
  const Index H = 1, W = 30;
  const auto f = uniform_flow(H, W, 10, 0);
  CHECK(tracking::flow_consistency(f, uniform_flow(H, W, -9, 0))(0, 3) == 1.0f);
  CHECK(tracking::flow_consistency(f, uniform_flow(H, W, -8, 0))(0, 3) == 0.0f);
  // Small motions: the constant 0.5 alone, |d|^2 < 0.5 + 0.01 (...).
  const auto z = uniform_flow(H, W, 0, 0);
  CHECK(tracking::flow_consistency(z, uniform_flow(H, W, 0.7f, 0))(0, 3) == 1.0f);   // 0.49 < 0.5049
  CHECK(tracking::flow_consistency(z, uniform_flow(H, W, 0.72f, 0))(0, 3) == 0.0f);  // 0.5184 > 0.5052
  tracking::FlowConsistencyOptions o;
  o.alpha2 = 1.0;
  CHECK(tracking::flow_consistency(z, uniform_flow(H, W, 0.72f, 0), o)(0, 3) == 1.0f);
  CHECK_THROWS_AS(tracking::flow_consistency(f, Tensor<float, 3>({2, 2, W})), std::invalid_argument);
}

// ------------------------------------------------------------------------------------------------
// IoU tables and matching

TEST_CASE("IoU: plain and carried along the flow", "[tracking]") {
  const Index H = 6, W = 8;
  const auto a = boxes(H, W, {{0, 0, 2, 2}, {4, 2, 8, 6}});
  const auto b = boxes(H, W, {{1, 0, 3, 2}});
  const auto iou = tracking::mask_iou(a, b);
  CHECK(iou(0, 0) == Approx(2.0 / 6.0));  // 2 common pixels of 6
  CHECK(iou(1, 0) == 0.0);
  // Reference masks two pixels to the right of the target's: with the true flow they coincide.
  const auto tgt = boxes(H, W, {{1, 1, 3, 3}, {4, 3, 6, 5}});
  const auto ref = boxes(H, W, {{6, 3, 8, 5}, {3, 1, 5, 3}});
  const auto flow = uniform_flow(H, W, 2, 0);
  const auto consistent = tracking::flow_consistency(flow, uniform_flow(H, W, -2, 0));
  const auto c = tracking::carried_iou(tgt, ref, flow, consistent);
  CHECK(c(0, 1) == 1.0);
  CHECK(c(1, 0) == 1.0);
  CHECK(c(0, 0) == 0.0);
  // A flow one pixel short: the carried box overlaps by one column of two: 2 / 6.
  const auto c0 = tracking::carried_iou(tgt, ref, uniform_flow(H, W, 1, 0), Tensor<float, 2>({H, W}, 1.0f));
  CHECK(c0(0, 1) == Approx(2.0 / 6.0));
  // Inconsistent pixels count for neither mask: only the left column of target 0 left.
  Tensor<float, 2> half({H, W}, 1.0f);
  for (Index y = 0; y < H; ++y) half(y, 2) = 0;
  const auto c1 = tracking::carried_iou(tgt, boxes(H, W, {{3, 1, 4, 3}}), flow, half);
  CHECK(c1(0, 0) == 1.0);
  // A non-finite flow carries nothing, even where the caller calls it consistent.
  Tensor<float, 3> nan_flow = uniform_flow(H, W, std::nanf(""), 0);
  CHECK(tracking::carried_iou(tgt, ref, nan_flow, Tensor<float, 2>({H, W}, 1.0f))(0, 1) == 0.0);
  CHECK(tracking::flow_consistency(nan_flow, flow)(1, 1) == 0.0f);
  CHECK_THROWS_AS(tracking::carried_iou(tgt, boxes(3, 3, {}), flow, consistent), std::invalid_argument);
}

TEST_CASE("matching: greedy (the paper's) and Hungarian", "[tracking]") {
  Tensor<double, 2> iou({2, 2});
  iou(0, 0) = 0.6;
  iou(0, 1) = 0.5;
  iou(1, 0) = 0.5;
  // Greedy takes 0.6 first and leaves row 1 nothing; Hungarian maximises the sum (0.5 + 0.5).
  CHECK(tracking::match_iou(iou, 0.3, tracking::MatchRule::greedy) == std::vector<int>{0, -1});
  CHECK(tracking::match_iou(iou, 0.3, tracking::MatchRule::hungarian) == std::vector<int>{1, 0});
  // tau = 0.5 is strict: only 0.6 is above it, both rules agree.
  CHECK(tracking::match_iou(iou, 0.5, tracking::MatchRule::greedy) == std::vector<int>{0, -1});
  CHECK(tracking::match_iou(iou, 0.5, tracking::MatchRule::hungarian) == std::vector<int>{0, -1});
  // Rectangular tables, empty ones.
  Tensor<double, 2> r({1, 3});
  r(0, 2) = 0.9;
  CHECK(tracking::match_iou(r, 0.5, tracking::MatchRule::hungarian) == std::vector<int>{2});
  CHECK(tracking::match_iou(Tensor<double, 2>({2, 0}), 0.5).size() == 2);
  CHECK_THROWS_AS(tracking::match_iou(iou, 1.0), std::invalid_argument);
  CHECK(tracking::match_rule_from_string("hungarian") == tracking::MatchRule::hungarian);
  CHECK_THROWS_AS(tracking::match_rule_from_string("best"), std::invalid_argument);
  // Hungarian against all permutations of a 4 x 4 table.
  synthetic::Rng rng(3);
  Tensor<double, 2> t({4, 4});
  for (Index i = 0; i < 16; ++i) t.data()[i] = rng.uniform();
  std::vector<int> perm{0, 1, 2, 3};
  double best = -1;
  do {
    double s = 0;
    for (int i = 0; i < 4; ++i) s += t(i, perm[static_cast<std::size_t>(i)]);
    best = std::max(best, s);
  } while (std::next_permutation(perm.begin(), perm.end()));
  const auto h = tracking::match_iou(t, 0.0, tracking::MatchRule::hungarian);
  double s = 0;
  for (int i = 0; i < 4; ++i) s += t(i, h[static_cast<std::size_t>(i)]);
  CHECK(s == Approx(best));
}

// ------------------------------------------------------------------------------------------------
// Tracker

TEST_CASE("tracker: ids over a sequence, new objects, ended tracks never reused", "[tracking]") {
  const Index H = 8, W = 12;
  const auto still = uniform_flow(H, W, 0, 0);
  tracking::Tracker tr;
  // Frame 0: A (left), B (right).
  CHECK(tr.add_frame(boxes(H, W, {{0, 0, 3, 3}, {8, 0, 11, 3}})) == std::vector<int>{1, 2});
  // Frame 1: B first in the stack, A, and a new C.
  CHECK(tr.add_frame(boxes(H, W, {{8, 0, 11, 3}, {0, 0, 3, 3}, {4, 5, 7, 8}}), &still, &still) == std::vector<int>{2, 1, 3});
  // Frame 2: A is gone.
  CHECK(tr.add_frame(boxes(H, W, {{8, 0, 11, 3}, {4, 5, 7, 8}}), &still, &still) == std::vector<int>{2, 3});
  // Frame 3: A is back: its track ended, it gets a new id.
  CHECK(tr.add_frame(boxes(H, W, {{0, 0, 3, 3}, {8, 0, 11, 3}}), &still, &still) == std::vector<int>{4, 2});
  REQUIRE(tr.tracks().size() == 4);
  CHECK(tr.tracks()[0].first_frame == 0);
  CHECK(tr.tracks()[0].last_frame == 1);
  CHECK(tr.tracks()[1].length() == 4);
  CHECK(tr.tracks()[2].last_frame == 2);
  CHECK(tr.tracks()[3].first_frame == 3);
  CHECK_THROWS_AS(tr.add_frame(boxes(H, W, {})), std::invalid_argument);  // flow required
  CHECK_THROWS_AS(tr.add_frame(boxes(4, 4, {}), &still, &still), std::invalid_argument);
}

TEST_CASE("tracker: follows the flow, minimum size, maximum instances, classes", "[tracking]") {
  const Index H = 8, W = 16;
  // A box moving right by 3 pixels per frame: without the flow its IoU is 1/5 and it would not match.
  const auto back = uniform_flow(H, W, -3, 0), fwd = uniform_flow(H, W, 3, 0);
  tracking::Tracker tr;
  tr.add_frame(boxes(H, W, {{0, 2, 4, 6}}));
  CHECK(tr.add_frame(boxes(H, W, {{3, 2, 7, 6}}), &back, &fwd) == std::vector<int>{1});
  const auto still = uniform_flow(H, W, 0, 0);
  CHECK(tr.add_frame(boxes(H, W, {{6, 2, 10, 6}}), &still, &still) == std::vector<int>{2});
  tracking::TrackerOptions no_consistency;
  no_consistency.use_consistency = false;
  tracking::Tracker tr2(no_consistency);
  tr2.add_frame(boxes(H, W, {{0, 2, 4, 6}}));
  CHECK(tr2.add_frame(boxes(H, W, {{3, 2, 7, 6}}), &back) == std::vector<int>{1});

  tracking::TrackerOptions o;
  o.min_mask_pixels = 5;
  o.max_instances = 2;
  tracking::Tracker tr3(o);
  // 4 pixels (dropped), 9, 16, 6 pixels: the two largest are kept.
  CHECK(tr3.add_frame(boxes(H, W, {{0, 0, 2, 2}, {4, 0, 7, 3}, {8, 0, 12, 4}, {0, 5, 3, 7}})) == std::vector<int>{0, 1, 2, 0});
  // The same masks with other classes do not continue the tracks.
  CHECK(tr3.add_frame(boxes(H, W, {{4, 0, 7, 3}, {8, 0, 12, 4}}), &still, &still, {1, 2}) == std::vector<int>{3, 4});
  CHECK_THROWS_AS(tr3.add_frame(boxes(H, W, {{4, 0, 7, 3}}), &still, &still, {1, 2}), std::invalid_argument);
  tracking::TrackerOptions bad;
  bad.tau = 1.0;
  CHECK_THROWS_AS(tracking::Tracker(bad), std::invalid_argument);
}

// ------------------------------------------------------------------------------------------------
// COCO RLE

TEST_CASE("RLE: known strings of pycocotools' format", "[tracking][rle]") {
  const auto enc = [](Index H, Index W, const std::vector<std::array<Index, 2>>& on) {
    Tensor<float, 2> m({H, W});
    for (const auto& p : on) m(p[0], p[1]) = 1;
    return io::rle_encode(m);
  };
  // All background: one count. All foreground: a 0 count first.
  CHECK(io::rle_to_string(enc(2, 2, {})) == "4");
  CHECK(io::rle_to_string(enc(2, 2, {{0, 0}, {0, 1}, {1, 0}, {1, 1}})) == "04");
  // Column-major: pixel (row 1, column 1) of 3 x 3 is the 5th; counts 4 1 4.
  const io::Rle centre = enc(3, 3, {{1, 1}});
  CHECK(centre.counts == std::vector<std::uint32_t>{4, 1, 4});
  CHECK(io::rle_to_string(centre) == "414");
  // (row 0, column 1) of 2 x 3 is the 3rd pixel, not the 2nd as row-major would have it.
  CHECK(enc(2, 3, {{0, 1}}).counts == std::vector<std::uint32_t>{2, 1, 3});
  // Delta coding from the fourth count: 1 2 3 1 2 -> 1 2 3 (1-2) (2-3) = -1 -1 -> 'O' ('0' + 31).
  io::Rle r{3, 3, {1, 2, 3, 1, 2}};
  CHECK(io::rle_to_string(r) == "123OO");
  // Multi-group values: 100 = 4 + 3 * 32 -> (4 | 0x20) + 48 = 'T', then '3'; 16 needs a second
  // group because its 0x10 bit would read as the sign: (16 | 0x20) + 48 = '`', then '0'.
  CHECK(io::rle_to_string(io::Rle{10, 10, {100}}) == "T3");
  CHECK(io::rle_to_string(io::Rle{4, 4, {16}}) == "`0");
  CHECK(io::rle_from_string("4", 2, 2).counts == std::vector<std::uint32_t>{4});
  CHECK(io::rle_from_string("04", 2, 2).counts == std::vector<std::uint32_t>{0, 4});
  CHECK(io::rle_from_string("414", 3, 3).counts == centre.counts);
  CHECK(io::rle_from_string("123OO", 3, 3).counts == r.counts);
  CHECK(io::rle_from_string("T3", 10, 10).counts == std::vector<std::uint32_t>{100});
  CHECK(io::rle_from_string("`0", 4, 4).counts == std::vector<std::uint32_t>{16});
}

TEST_CASE("RLE: a published pycocotools string decodes to height * width", "[tracking][rle]") {
  // The 50 x 70 example mask of armengot/COCOtoolsFORK python/README.md (encoded by pycocotools).
  const std::string s =
      "0g05b08J4M2N2NA^O1`0OCO=0E090H080IO68DH;>@C>a0_O_O`0j0OWOF<:CM72I24NL43JM92FN;1ENKO72L0LO91J0MO92INO0NO122OO0M03"
      "1O000NO31OO11MO40N011MO41MO21L06OL021L06OL021L06OL021L060J040L060J040L060J040L060J040L060J040L060J040L060KO31L060"
      "KO31L06OL021L06OL021L06OL021MO41MO21MO40N100NO310O00M0310O00NO1220NO92IONO91KOMO72M0<1EO:2GN63KM34OLM73JF<;=1G_O_"
      "Ob0=AC`07EH=1IO71H090F0:1DO>1_O1b0>2N2N3L6H]O";
  const io::Rle r = io::rle_from_string(s, 50, 70);
  Index total = 0;
  for (auto c : r.counts) total += c;
  CHECK(total == 3500);
  CHECK(io::rle_to_string(r) == s);  // pycocotools' encoding is canonical: the same string back
  const auto m = io::rle_decode(r);
  CHECK(io::rle_to_string(io::rle_encode(m)) == s);
}

TEST_CASE("RLE: round trips and bad strings", "[tracking][rle]") {
  synthetic::Rng rng(7);
  for (int trial = 0; trial < 20; ++trial) {
    const Index H = rng.integer(1, 9), W = rng.integer(1, 9);
    Tensor<float, 2> m({H, W});
    for (Index i = 0; i < H * W; ++i) m.data()[i] = rng.bernoulli(0.4) ? 1.0f : 0.0f;
    const io::Rle r = io::rle_encode(m);
    CHECK(r.area() == static_cast<Index>(std::count(m.data(), m.data() + H * W, 1.0f)));
    const io::Rle back = io::rle_from_string(io::rle_to_string(r), H, W);
    CHECK(back.counts == r.counts);
    CHECK(io::rle_decode(back).storage() == m.storage());
  }
  // Counts of thousands (multi-group) round-trip too.
  const io::Rle big{375, 1242, {200000, 1000, 64000, 70, 200680}};
  CHECK(io::rle_from_string(io::rle_to_string(big), 375, 1242).counts == big.counts);
  // Errors name the place and what is wrong.
  CHECK(error_of([] { io::rle_from_string("414", 3, 4, "f.txt, line 2"); }).find("f.txt, line 2") != std::string::npos);
  CHECK(error_of([] { io::rle_from_string("414", 3, 4); }).find("height * width") != std::string::npos);
  CHECK(error_of([] { io::rle_from_string("41 4", 3, 3); }).find("character") != std::string::npos);
  CHECK(error_of([] { io::rle_from_string("4T", 3, 3); }).find("ends inside") != std::string::npos);
  CHECK(error_of([] { io::rle_from_string("12O", 3, 3); }).find("RLE") != std::string::npos);  // 1 2 -1
  CHECK_THROWS_AS(io::rle_decode(io::Rle{2, 2, {3}}), std::invalid_argument);
}

// ------------------------------------------------------------------------------------------------
// MOTS text and .npy stacks

TEST_CASE("MOTS text: round trip, frames, errors naming file and line", "[tracking][mots]") {
  const std::string dir = temp_dir("mots");
  const auto m = boxes(4, 5, {{0, 0, 2, 2}, {3, 1, 5, 4}});
  std::vector<io::MotsObject> objs;
  objs.push_back({0, 1001, 1, io::rle_encode(Tensor<float, 2>({4, 5}))});
  for (Index k = 0; k < 2; ++k) {
    Tensor<float, 2> mk({4, 5});
    std::copy(m.data() + k * 20, m.data() + (k + 1) * 20, mk.data());
    objs.push_back({2, static_cast<int>(2000 + k), 2, io::rle_encode(mk)});
  }
  const std::string path = dir + "/0000.txt";
  io::write_mots_text(path, objs);
  std::ifstream in(path);
  std::string first;
  std::getline(in, first);
  // 20 background pixels: 20 has the 0x10 (sign) bit, so two groups: (20 | 0x20) + 48 = 'd', '0'.
  CHECK(first == "0 1001 1 4 5 d0");
  const auto back = io::read_mots_text(path);
  REQUIRE(back.size() == 3);
  CHECK(back[2].id == 2001);
  CHECK(back[2].class_id == 2);
  CHECK(back[2].mask.counts == objs[2].mask.counts);
  const auto frames = io::group_mots_frames(back, 4, 5);
  REQUIRE(frames.size() == 3);
  CHECK(frames[1].masks.shape()[0] == 0);
  CHECK(frames[2].masks.storage() == m.storage());
  CHECK(frames[2].ids == std::vector<int>{2000, 2001});
  CHECK_THROWS_AS(io::group_mots_frames(back, 5, 5, 0, path), io::FormatError);

  const auto bad = [&](const std::string& text) {
    std::ofstream(dir + "/bad.txt") << text;
    return error_of([&] { io::read_mots_text(dir + "/bad.txt"); });
  };
  std::string e = bad("0 1001 1 4 5 d0\n1 1001 1 4 5\n");
  CHECK(e.find("bad.txt") != std::string::npos);
  CHECK(e.find("line 2") != std::string::npos);
  e = bad("0 1001 1 4 5 e0\n");  // 21 pixels for 4 x 5
  CHECK(e.find("height * width") != std::string::npos);
  CHECK(bad("0 1001 1 0 5 d0\n").find("size") != std::string::npos);
  CHECK(bad("0 1001 1 4 5 d0 extra\n").find("unexpected") != std::string::npos);
  CHECK(bad("\n\n0 1001 1 4 5 d0\n").find("(no exception)") != std::string::npos);
  CHECK(error_of([&] { io::read_mots_text(dir + "/missing.txt"); }).find("missing.txt") != std::string::npos);
}

TEST_CASE("npy mask stacks: (N, H, W) and (N+1, H, W), truncated files", "[tracking][mots]") {
  const std::string dir = temp_dir("npy");
  const auto m = boxes(3, 4, {{0, 0, 2, 2}, {2, 1, 4, 3}});
  io::write_mask_stack(dir + "/a.npy", m, io::MaskStackLayout::with_channel0);
  CHECK(io::read_npy_header(dir + "/a.npy").shape == std::vector<Index>{3, 3, 4});
  CHECK(io::read_mask_stack(dir + "/a.npy", io::MaskStackLayout::with_channel0).storage() == m.storage());
  CHECK(io::read_segmentation(dir + "/a.npy").masks.storage() == m.storage());  // the training loader's reader
  io::write_mask_stack(dir + "/b.npy", m, io::MaskStackLayout::instances);
  CHECK(io::read_mask_stack(dir + "/b.npy", io::MaskStackLayout::instances).storage() == m.storage());
  // Truncated: the message names the file and says so.
  std::string bytes;
  {
    std::ifstream f(dir + "/b.npy", std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(f), {});
  }
  std::ofstream(dir + "/t.npy", std::ios::binary) << bytes.substr(0, bytes.size() - 5);
  const std::string e = error_of([&] { io::read_mask_stack(dir + "/t.npy", io::MaskStackLayout::instances); });
  CHECK(e.find("t.npy") != std::string::npos);
  CHECK(e.find("truncated") != std::string::npos);
  io::write_npy(dir + "/r2.npy", Tensor<float, 2>({3, 4}));
  CHECK(error_of([&] { io::read_mask_stack(dir + "/r2.npy", io::MaskStackLayout::instances); }).find("r2.npy") !=
        std::string::npos);
}

// ------------------------------------------------------------------------------------------------
// MOTS metrics, by hand

namespace {
tracking::InstanceFrame frame_of(Index H, Index W, const std::vector<std::array<Index, 4>>& b, std::vector<int> ids,
                                 std::vector<int> classes = {}) {
  tracking::InstanceFrame f;
  f.masks = boxes(H, W, b);
  if (classes.empty()) classes.assign(ids.size(), 1);
  f.track_ids = std::move(ids);
  f.class_ids = std::move(classes);
  return f;
}
}  // namespace

TEST_CASE("MOTS metrics: an ID switch", "[tracking][metrics]") {
  // One car in 3 frames, found exactly each time, but the hypothesis id changes in frame 2.
  std::vector<tracking::InstanceFrame> gt, hyp;
  for (int t = 0; t < 3; ++t) {
    gt.push_back(frame_of(4, 4, {{0, 0, 2, 2}}, {1001}));
    hyp.push_back(frame_of(4, 4, {{0, 0, 2, 2}}, {t < 2 ? 5 : 6}));
  }
  const auto r = tracking::evaluate_mots(gt, hyp);
  REQUIRE(r.size() == 1);
  const tracking::MotsCounts& c = r.at(1);
  CHECK(c.tp == 3);
  CHECK(c.fp == 0);
  CHECK(c.fn == 0);
  CHECK(c.ids == 1);
  CHECK(c.gt == 3);
  CHECK(c.motsa() == Approx(2.0 / 3.0));   // (3 - 0 - 1) / 3
  CHECK(c.smotsa() == Approx(2.0 / 3.0));  // (3.0 - 0 - 1) / 3
  CHECK(c.motsp() == Approx(1.0));
  CHECK(c.motsa(false) == Approx(1.0));    // the paper's variant: IDS counted as 0
  CHECK(c.smotsa(false) == Approx(1.0));
  // A switch back counts again (the predecessor is the last matched id), a gap does not reset it.
  hyp[1] = frame_of(4, 4, {}, {});
  hyp[2] = frame_of(4, 4, {{0, 0, 2, 2}}, {5});
  const auto c2 = tracking::evaluate_mots(gt, hyp).at(1);
  CHECK(c2.ids == 0);
  CHECK(c2.fn == 1);
  // Frame by frame over two sequences: the same ground-truth id in the next sequence is another
  // object, so a different hypothesis id there is no switch.
  tracking::MotsAccumulator acc;
  acc.add_frame(gt[0], &hyp[0]);
  acc.end_sequence();
  const auto other = frame_of(4, 4, {{0, 0, 2, 2}}, {9});
  acc.add_frame(gt[0], &other);
  acc.add_frame(gt[0]);  // nothing predicted: a miss
  CHECK(acc.counts().at(1).ids == 0);
  CHECK(acc.counts().at(1).tp == 2);
  CHECK(acc.total().fn == 1);
  tracking::MotsOptions loose;
  loose.iou_threshold = 0.3;  // not one-to-one any more
  CHECK_THROWS_AS(tracking::MotsAccumulator(loose), std::invalid_argument);
}

TEST_CASE("MOTS metrics: a false positive and an ignore region", "[tracking][metrics]") {
  std::vector<tracking::InstanceFrame> gt, hyp;
  gt.push_back(frame_of(6, 6, {{0, 0, 2, 2}}, {1001}));
  gt.push_back(frame_of(6, 6, {{0, 0, 2, 2}, {3, 3, 6, 6}}, {1001, 10000}, {1, 10}));
  hyp.push_back(frame_of(6, 6, {{0, 0, 2, 2}, {4, 0, 6, 2}}, {7, 8}));  // + a FP
  hyp.push_back(frame_of(6, 6, {{0, 0, 2, 2}, {4, 4, 6, 6}}, {7, 9}));  // + one inside the ignore region
  const auto c = tracking::evaluate_mots(gt, hyp).at(1);
  CHECK(c.tp == 2);
  CHECK(c.fp == 1);
  CHECK(c.ignored == 1);
  CHECK(c.fn == 0);
  CHECK(c.ids == 0);
  CHECK(c.motsa() == Approx(0.5));  // (2 - 1 - 0) / 2
  CHECK(c.smotsa() == Approx(0.5));
  CHECK(tracking::evaluate_mots(gt, hyp).count(10) == 0);  // the ignore class is no class
}

TEST_CASE("MOTS metrics: a miss, a partial mask, IoU of exactly 0.5, per class", "[tracking][metrics]") {
  std::vector<tracking::InstanceFrame> gt, hyp;
  // Car 1 (4 pixels) found by a 3-pixel mask inside it: IoU 3/4. Car 2 missed. A pedestrian
  // (2 pixels) covered by a 4-pixel hypothesis: IoU 2/4 = 0.5 is not > 0.5: a FN and a FP.
  gt.push_back(frame_of(6, 6, {{0, 0, 2, 2}, {3, 0, 5, 2}, {0, 4, 2, 5}}, {1001, 1002, 2001}, {1, 1, 2}));
  tracking::InstanceFrame h = frame_of(6, 6, {{0, 0, 2, 2}, {0, 4, 2, 6}}, {3, 4}, {1, 2});
  h.masks(0, 1, 1) = 0;
  hyp.push_back(h);
  const auto r = tracking::evaluate_mots(gt, hyp);
  REQUIRE(r.size() == 2);
  const auto car = r.at(1), ped = r.at(2);
  CHECK(car.tp == 1);
  CHECK(car.fn == 1);
  CHECK(car.fp == 0);
  CHECK(car.soft_tp == Approx(0.75));
  CHECK(car.smotsa() == Approx(0.375));  // (0.75 - 0 - 0) / 2
  CHECK(car.motsa() == Approx(0.5));     // (1 - 0 - 0) / 2
  CHECK(car.motsp() == Approx(0.75));
  CHECK(ped.tp == 0);
  CHECK(ped.fn == 1);
  CHECK(ped.fp == 1);
  CHECK(ped.motsa() == Approx(-1.0));
  CHECK(std::isnan(ped.motsp()));
  tracking::MotsCounts all = car;
  all += ped;
  CHECK(all.gt == 3);
  CHECK(all.motsa() == Approx((1.0 - 1.0) / 3.0));
  CHECK_THROWS_AS(tracking::evaluate_mots({}, hyp), std::invalid_argument);
}

// ------------------------------------------------------------------------------------------------
// The simulated segmenter and the tracker on synthetic scenes

namespace {
struct SyntheticRun {
  tracking::MotsCounts counts;
  Index tracks = 0;
};

/// The annotation of a 160 x 64 scene from the simulated segmenter and the exact flow, against the
/// true tracks. Ground-truth masks smaller than the segmenter's min_pixels are ignore regions (as
/// KITTI MOTS marks objects too small to annotate), and the tracker drops masks below that size.
SyntheticRun run_synthetic(std::uint64_t seed, const synthetic::SegmenterErrors& errors) {
  synthetic::SceneConfig sc;
  sc.width = 160;
  sc.height = 64;
  sc.num_frames = 8;
  sc.num_objects = 5;
  sc.seed = seed;
  const synthetic::Scene scene = synthetic::make_scene(sc);
  tracking::TrackerOptions options;
  options.min_mask_pixels = errors.min_pixels;
  tracking::Tracker tracker(options);
  std::vector<tracking::InstanceFrame> gt, hyp;
  for (Index t = 0; t < scene.num_frames(); ++t) {
    const synthetic::Frame f = synthetic::render_frame(scene, t);
    const synthetic::SegmentedFrame seg = synthetic::segment_frame(scene, f.instance_ids, errors, synthetic::hash_combine(seed, std::uint64_t(t)));
    tracking::InstanceFrame g;
    g.masks = synthetic::instance_masks(f.instance_ids, scene.num_objects());
    const std::vector<Index> area = tracking::mask_areas(g.masks);
    for (const auto& o : scene.objects) {
      g.track_ids.push_back(o.id);
      const bool small = area[static_cast<std::size_t>(o.id - 1)] < errors.min_pixels;
      g.class_ids.push_back(small ? io::kMotsIgnoreClass : synthetic::mots_class(o.object_class));
    }
    gt.push_back(std::move(g));
    tracking::InstanceFrame h;
    if (t == 0) {
      h.track_ids = tracker.add_frame(seg.masks, nullptr, nullptr, seg.class_ids);
    } else {
      const auto back = synthetic::render_flow(scene, t, t - 1).flow, fwd = synthetic::render_flow(scene, t - 1, t).flow;
      h.track_ids = tracker.add_frame(seg.masks, &back, &fwd, seg.class_ids);
    }
    h.masks = seg.masks;
    h.class_ids = seg.class_ids;
    hyp.push_back(std::move(h));
  }
  SyntheticRun r;
  for (const auto& [cls, c] : tracking::evaluate_mots(gt, hyp)) r.counts += c;
  r.tracks = static_cast<Index>(tracker.tracks().size());
  return r;
}
}  // namespace

TEST_CASE("segmenter: no identities, shuffled, the errors it is asked for", "[tracking][synthetic]") {
  synthetic::SceneConfig sc;
  sc.width = 96;
  sc.height = 48;
  sc.num_frames = 2;
  sc.num_objects = 4;
  sc.seed = 1;
  const synthetic::Scene scene = synthetic::make_scene(sc);
  const auto f = synthetic::render_frame(scene, 0);
  const auto exact = synthetic::segment_frame(scene, f.instance_ids, {}, 11);
  const auto visible = synthetic::instance_pixel_counts(f.instance_ids.cview(), scene.num_objects());
  const Index n_visible = static_cast<Index>(std::count_if(visible.begin() + 1, visible.end(), [](Index n) { return n > 0; }));
  REQUIRE(exact.masks.shape()[0] == n_visible);
  REQUIRE(n_visible >= 2);
  for (Index k = 0; k < n_visible; ++k) {
    const int id = exact.source_ids[static_cast<std::size_t>(k)];
    REQUIRE(id >= 1);
    Index same = 0;
    for (Index p = 0; p < 96 * 48; ++p) same += (exact.masks.data()[k * 96 * 48 + p] > 0.5f) == (f.instance_ids.data()[p] == id);
    CHECK(same == 96 * 48);  // exact masks
  }
  // Another seed, another channel order (for some seed of a few).
  bool reordered = false;
  for (std::uint64_t s = 12; s < 20 && !reordered; ++s)
    reordered = synthetic::segment_frame(scene, f.instance_ids, {}, s).source_ids != exact.source_ids;
  CHECK(reordered);
  synthetic::SegmenterErrors e;
  e.false_positives = 2;
  e.split_probability = 1;
  const auto noisy = synthetic::segment_frame(scene, f.instance_ids, e, 11);
  CHECK(std::count(noisy.source_ids.begin(), noisy.source_ids.end(), 0) == 2);
  CHECK(noisy.masks.shape()[0] >= 2 + n_visible + 1);  // splits of masks wider than one column
  e = {};
  e.min_pixels = 1000000;
  CHECK(synthetic::segment_frame(scene, f.instance_ids, e, 11).masks.shape()[0] == 0);
  CHECK_THROWS_AS(synthetic::segment_frame(scene, f.instance_ids, synthetic::SegmenterErrors::at_level(-1), 1),
                  std::invalid_argument);
}

TEST_CASE("tracker on synthetic scenes: exact masks + exact flow recover the true tracks", "[tracking][synthetic]") {
  // Objects of 50 pixels and more. (Smaller ones break tracks at this size: carried by the nearest
  // pixel, a mask of a few pixels loses most of its IoU at its boundary; docs/experiments.md.)
  synthetic::SegmenterErrors exact;
  exact.min_pixels = 50;
  for (std::uint64_t seed : {1u, 2u}) {
    const SyntheticRun r = run_synthetic(seed, exact);
    INFO("seed " << seed);
    CHECK(r.counts.gt >= 8);
    CHECK(r.counts.ids == 0);
    CHECK(r.counts.fp == 0);
    CHECK(r.counts.fn == 0);
    CHECK(r.counts.smotsa() == Approx(1.0));
  }
  // Segmenter errors lower the scores (and are not all IDS-free).
  const SyntheticRun noisy = run_synthetic(1, synthetic::SegmenterErrors::at_level(1.0));
  CHECK(noisy.counts.smotsa() < 0.95);
  CHECK(noisy.counts.fp > 0);
}

TEST_CASE("instance PNGs: KITTI MOTS 16-bit id maps", "[tracking][mots]") {
  const std::string dir = temp_dir("png");
  const auto m = boxes(4, 6, {{0, 0, 2, 2}, {3, 1, 6, 4}});
  io::write_instance_png(dir + "/000000.png", m, {2003, 1001});
  const Tensor<std::uint16_t, 2> raw = io::read_png16(dir + "/000000.png");
  CHECK(raw(0, 0) == 2003);
  CHECK(raw(3, 5) == 1001);
  CHECK(raw(3, 0) == 0);
  const io::IdMapMasks back = io::read_instance_png(dir + "/000000.png");
  CHECK(back.ids == std::vector<int>{1001, 2003});  // by increasing value
  CHECK(back.class_ids == std::vector<int>{1, 2});
  const Tensor<float, 3> swapped = boxes(4, 6, {{3, 1, 6, 4}, {0, 0, 2, 2}});
  CHECK(back.masks.storage() == swapped.storage());
  // Overlaps: the first mask wins.
  const auto o = io::id_map_from_masks(boxes(2, 2, {{0, 0, 2, 1}, {0, 0, 2, 2}}), {5, 7});
  CHECK(o(0, 0) == 5);
  CHECK(o(1, 0) == 7);
  CHECK_THROWS_AS(io::id_map_from_masks(m, {1}), std::invalid_argument);
  CHECK_THROWS_AS(io::id_map_from_masks(m, {1, 70000}), std::invalid_argument);
  // A colour PNG is no id map: the message names the file.
  io::write_image(dir + "/rgb.png", Tensor<float, 3>({3, 2, 2}));
  CHECK(error_of([&] { io::read_instance_png(dir + "/rgb.png"); }).find("rgb.png") != std::string::npos);
}
