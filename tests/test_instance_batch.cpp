// The instance-wise mini-batch re-arrangement of paper §3.3 (insta_dm/instance_batch.hpp).
#include <catch2/catch.hpp>

#include <vector>

#include <insta_dm/instance_batch.hpp>

using namespace insta_dm;
using Catch::Matchers::Contains;

namespace {
// Image b gets instances of sizes sizes[b][k] pixels (a horizontal run in row k), in both frames.
Tensor<float, 4> make_masks(const std::vector<std::vector<Index>>& sizes, Index N, Index H, Index W) {
  Tensor<float, 4> m({Index(sizes.size()), N, H, W});
  for (Index b = 0; b < Index(sizes.size()); ++b)
    for (Index k = 0; k < Index(sizes[b].size()); ++k)
      for (Index x = 0; x < sizes[b][k]; ++x) m(b, k, k, x) = 1;
  return m;
}
}  // namespace

TEST_CASE("instance counts {3, 1, 0, 2} re-arrange into a batch of 6, largest first", "[instance_batch]") {
  const auto m = make_masks({{2, 5, 3}, {4}, {}, {1, 6}}, 4, 4, 8);
  Tensor<float, 4> o1({4, 3, 4, 8}), o2({4, 3, 4, 8});
  const InstanceBatch ib = select_instances<float>(m.cview(), m.cview(), 3, o1.view(), o2.view());
  CHECK(ib.total() == 6);
  CHECK(ib.count == std::vector<Index>{3, 1, 0, 2});
  CHECK(ib.image == std::vector<Index>{0, 0, 0, 1, 3, 3});
  CHECK(ib.source == std::vector<Index>{1, 2, 0, 0, 1, 0});  // by size: 5, 3, 2 | 4 | 6, 1
  CHECK(ib.slot == std::vector<Index>{0, 1, 2, 0, 0, 1});
  CHECK(ib.pixels == std::vector<Index>{10, 6, 4, 8, 12, 2});
  // slot 0 of image 0 holds source channel 1 (5 pixels in row 1)
  float n = 0;
  for (Index x = 0; x < 8; ++x) n += o1(0, 0, 1, x);
  CHECK(n == 5.0f);
  // image 2 has none: all its slots are empty
  for (Index s = 0; s < 3; ++s)
    for (Index x = 0; x < 8; ++x) CHECK(o1(2, s, s, x) == 0.0f);
  // §3.3 normalisation: 1 / pixels, scaled so that the factors average 1 over the 6 instances
  const double mean_inverse = (1.0 / 10 + 1.0 / 6 + 1.0 / 4 + 1.0 / 8 + 1.0 / 12 + 1.0 / 2) / 6.0;
  CHECK(ib.gradient_scale(0) == Approx(0.1 / mean_inverse));
  CHECK(ib.gradient_scale(5) == Approx(0.5 / mean_inverse));
  double sum = 0;
  for (Index i = 0; i < ib.total(); ++i) sum += ib.gradient_scale(i);
  CHECK(sum == Approx(6.0));
}

TEST_CASE("at most max_per_image are kept, and only instances seen in both frames", "[instance_batch]") {
  const auto m1 = make_masks({{2, 5, 3, 7}}, 4, 4, 8);
  auto m2 = m1;
  for (Index x = 0; x < 8; ++x) m2(0, 3, 3, x) = 0;  // the largest one left the view in frame 2
  Tensor<float, 4> o1({1, 2, 4, 8}), o2({1, 2, 4, 8});
  const InstanceBatch ib = select_instances<float>(m1.cview(), m2.cview(), 2, o1.view(), o2.view());
  CHECK(ib.total() == 2);
  CHECK(ib.source == std::vector<Index>{1, 2});
  Tensor<float, 4> z1({1, 0, 4, 8}), z2({1, 0, 4, 8});
  CHECK(select_instances<float>(m1.cview(), m2.cview(), 0, z1.view(), z2.view()).total() == 0);
  CHECK_THROWS_WITH(select_instances<float>(m1.cview(), m2.cview(), -1, z1.view(), z2.view()),
                    Contains("'max_per_image' must be >= 0, got -1"));
  CHECK_THROWS_WITH(select_instances<float>(m1.cview(), m2.cview(), 3, o1.view(), o2.view()),
                    Contains("'out_1' has shape (1, 2, 4, 8), expected (1, 3, 4, 8)"));
}

TEST_CASE("gather and scatter move data between layouts and are adjoint", "[instance_batch]") {
  const auto m = make_masks({{2, 5}, {}, {4}}, 2, 2, 6);
  Tensor<float, 4> o1({3, 2, 2, 6}), o2({3, 2, 2, 6});
  const InstanceBatch ib = select_instances<float>(m.cview(), m.cview(), 2, o1.view(), o2.view());
  REQUIRE(ib.total() == 3);
  Tensor<float, 3> poses({3, 2, 6});
  for (Index i = 0; i < poses.numel(); ++i) poses.data()[i] = float(i + 1);
  Tensor<float, 2> flat({3, 6});
  gather_instances<float>(ib, poses.cview(), flat.view());
  CHECK(flat(2, 0) == poses(2, 0, 0));
  CHECK(flat(1, 5) == poses(0, 1, 5));
  Tensor<float, 3> back({3, 2, 6}, -1.0f);
  scatter_instances<float>(ib, flat.cview(), back.view());
  CHECK(back(0, 0, 3) == poses(0, 0, 3));
  CHECK(back(1, 0, 0) == 0.0f);  // empty slot: identity motion
  CHECK(back(2, 1, 0) == 0.0f);
  // <gather(x), y> == <x, scatter(y)>
  Tensor<float, 2> y({3, 6});
  for (Index i = 0; i < y.numel(); ++i) y.data()[i] = float(2 * i - 5);
  Tensor<float, 3> sy({3, 2, 6});
  scatter_instances<float>(ib, y.cview(), sy.view());
  double lhs = 0, rhs = 0;
  for (Index i = 0; i < y.numel(); ++i) lhs += flat.data()[i] * y.data()[i];
  for (Index i = 0; i < sy.numel(); ++i) rhs += poses.data()[i] * sy.data()[i];
  CHECK(lhs == rhs);
  Tensor<float, 2> wrong({4, 6});
  CHECK_THROWS_WITH(gather_instances<float>(ib, poses.cview(), wrong.view()), Contains("'dst' has shape (4, 6), expected (3, 6)"));
}
