// TensorView / Tensor (insta_dm/tensor.hpp), shape checks (detail/check.hpp), parallel.hpp.
#include <catch2/catch.hpp>

#include <vector>

#include <insta_dm/detail/check.hpp>
#include <insta_dm/parallel.hpp>
#include <insta_dm/tensor.hpp>

using namespace insta_dm;
using Catch::Matchers::Contains;

TEST_CASE("contiguous views are row-major", "[tensor]") {
  std::vector<float> data(2 * 3 * 4 * 5);
  for (std::size_t i = 0; i < data.size(); ++i) data[i] = float(i);
  TensorView<float, 4> v(data.data(), {2, 3, 4, 5});
  CHECK(v.stride(0) == 60);
  CHECK(v.stride(3) == 1);
  CHECK(v(1, 2, 3, 4) == 119.0f);
  CHECK(v.numel() == 120);
  CHECK(v.is_contiguous());
  CHECK(v.defined());
  CHECK_FALSE(TensorView<float, 2>().defined());
}

TEST_CASE("slices and strided views address the same memory", "[tensor]") {
  std::vector<double> data(2 * 3 * 4);
  for (std::size_t i = 0; i < data.size(); ++i) data[i] = double(i);
  TensorView<double, 3> v(data.data(), {2, 3, 4});
  const TensorView<double, 2> s = v[1];
  CHECK(s(2, 3) == 23.0);
  // channel 1 only, as a (2, 1, 4) view: x[:, 1:2] of a (2, 3, 4) tensor
  TensorView<double, 3> c1(data.data() + 4, {2, 1, 4}, {12, 4, 1});
  CHECK(c1(1, 0, 2) == 18.0);
  CHECK_FALSE(c1.is_contiguous());  // batch stride 12, not 4
  TensorView<double, 3> first(data.data() + 12, {1, 3, 4}, {999, 4, 1});
  CHECK(first.is_contiguous());  // the stride of an extent-1 dimension does not matter
  TensorView<double, 3> cols(data.data(), {2, 3, 2}, {12, 4, 2});  // every other column
  CHECK_FALSE(cols.is_contiguous());
  CHECK(cols(1, 2, 1) == 22.0);
  TensorView<const double, 3> cv = v;  // mutable converts to const
  CHECK(cv(0, 1, 1) == 5.0);
  cv = c1;
  CHECK(cv.shape() == std::array<Index, 3>{2, 1, 4});
}

TEST_CASE("Tensor owns zeroed storage and rejects negative extents", "[tensor][errors]") {
  Tensor<float, 2> t({3, 2}, 1.5f);
  CHECK(t.numel() == 6);
  CHECK(t(2, 1) == 1.5f);
  t(2, 1) = 4;
  CHECK(t.view()(2, 1) == 4.0f);
  CHECK_THROWS_WITH((Tensor<float, 2>({3, -1})), Contains("negative extent") && Contains("(3, -1)"));
}

TEST_CASE("check_shape names the argument, the expected and the given shape", "[tensor][errors]") {
  std::vector<float> data(24);
  TensorView<const float, 4> v(data.data(), {1, 2, 3, 4});
  CHECK_NOTHROW(detail::check_shape("f", "image", v, {1, detail::kAny, 3, 4}));
  CHECK_THROWS_WITH(detail::check_shape("f", "depth", v, {1, 1, 3, 4}),
                    Contains("f: argument 'depth' has shape (1, 2, 3, 4), expected (1, 1, 3, 4)"));
  CHECK_THROWS_WITH(detail::check_shape("f", "depth", v, {2, detail::kAny, 3, 4}), Contains("expected (2, *, 3, 4)"));
  CHECK_THROWS_WITH(detail::check_shape("f", "mask", TensorView<const float, 4>(), {1, 1, 3, 4}),
                    Contains("'mask' is required"));
  CHECK_NOTHROW(detail::check_optional_shape("f", "mask", TensorView<const float, 4>(), {1, 1, 3, 4}));
}

TEST_CASE("thread-count control", "[parallel]") {
  CHECK_THROWS_WITH(set_num_threads(0), Contains("'n' must be in [1, ") && Contains("], got 0"));
  // An absurd count is refused (libgomp crashed creating 100000 threads), the bound is sane.
  CHECK(max_num_threads() >= 1);
  CHECK(max_num_threads() <= 1024);
  CHECK_THROWS_WITH(set_num_threads(100000), Contains("'n' must be in [1, " + std::to_string(max_num_threads()) + "], got 100000"));
  CHECK_THROWS_AS(set_num_threads(max_num_threads() + 1), std::invalid_argument);
  const int before = max_threads();
  set_num_threads(max_num_threads());  // the bound itself is accepted (threads are created only at the next loop)
  set_num_threads(2);
  CHECK(max_threads() == (has_openmp() ? 2 : 1));
  set_num_threads(before);
}
