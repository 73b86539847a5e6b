// Middlebury .flo reader/writer: exact byte layout, round trips (float, double, strided views),
// rejection of malformed files with the file named.
#include <catch2/catch.hpp>

#include "temp_dir.hpp"

#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>


#include <insta_dm/io/flo.hpp>

using insta_dm::Index;
using insta_dm::Tensor;
using insta_dm::TensorView;
namespace io = insta_dm::io;
namespace fs = std::filesystem;

namespace {

struct TempDir : insta_dm::test::TempDir {
  explicit TempDir(const std::string& tag) : insta_dm::test::TempDir("flo", tag) {}
};

std::string read_bytes(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}
void write_bytes(const std::string& p, const std::string& b) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(b.data(), static_cast<std::streamsize>(b.size()));
}
template <class T>
std::string le(T v) {  // little-endian bytes on this (little-endian) test machine
  return std::string(reinterpret_cast<const char*>(&v), sizeof v);
}

Tensor<float, 3> ramp_flow(Index H, Index W) {
  Tensor<float, 3> f({2, H, W});
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      f(0, y, x) = 0.25f * static_cast<float>(x) - 3.5f + 0.001f * static_cast<float>(y);
      f(1, y, x) = -0.5f * static_cast<float>(y) + 1.0f / 3.0f;
    }
  return f;
}

}  // namespace

TEST_CASE("flo: header and interleaved (u, v) layout match the Middlebury format", "[flo]") {
  const TempDir dir("layout");
  const Tensor<float, 3> f = ramp_flow(2, 3);
  io::write_flo(dir.file("a.flo"), f);
  const std::string b = read_bytes(dir.file("a.flo"));
  REQUIRE(b.size() == 12 + 2 * 3 * 8);
  CHECK(b.substr(0, 4) == "PIEH");  // the bytes of 202021.25f
  CHECK(b.substr(4, 4) == le<std::int32_t>(3));  // width first
  CHECK(b.substr(8, 4) == le<std::int32_t>(2));  // then height
  std::size_t off = 12;
  for (Index y = 0; y < 2; ++y)
    for (Index x = 0; x < 3; ++x)
      for (Index c = 0; c < 2; ++c, off += 4) CHECK(b.substr(off, 4) == le<float>(f(c, y, x)));
}

TEST_CASE("flo: round trips", "[flo]") {
  const TempDir dir("rt");
  const Tensor<float, 3> f = ramp_flow(17, 29);
  io::write_flo(dir.file("f.flo"), f);
  const Tensor<float, 3> g = io::read_flo(dir.file("f.flo"));
  REQUIRE(g.shape() == f.shape());
  CHECK(g.storage() == f.storage());

  // Double input is stored as float32.
  Tensor<double, 3> d({2, 4, 5});
  for (Index i = 0; i < d.numel(); ++i) d.data()[i] = 0.1 * static_cast<double>(i) - 1.0;
  io::write_flo(dir.file("d.flo"), d);
  const Tensor<float, 3> dg = io::read_flo(dir.file("d.flo"));
  for (Index i = 0; i < d.numel(); ++i) CHECK(dg.data()[i] == static_cast<float>(d.data()[i]));

  // A strided view: the (u, v) planes of a (4, H, W) buffer taken every other channel.
  Tensor<float, 3> big({4, 6, 7});
  for (Index i = 0; i < big.numel(); ++i) big.data()[i] = static_cast<float>(i);
  const TensorView<const float, 3> every_other(big.data(), {2, 6, 7}, {2 * 6 * 7, 7, 1});
  io::write_flo(dir.file("s.flo"), every_other);
  const Tensor<float, 3> sg = io::read_flo(dir.file("s.flo"));
  for (Index c = 0; c < 2; ++c)
    for (Index y = 0; y < 6; ++y)
      for (Index x = 0; x < 7; ++x) CHECK(sg(c, y, x) == big(2 * c, y, x));

  // Middlebury's "unknown" marker (> 1e9) and other special values pass through unchanged.
  Tensor<float, 3> u({2, 1, 2});
  u(0, 0, 0) = 1e10f;
  u(1, 0, 0) = -1e10f;
  u(0, 0, 1) = std::numeric_limits<float>::infinity();
  u(1, 0, 1) = -0.0f;
  io::write_flo(dir.file("u.flo"), u);
  const Tensor<float, 3> ug = io::read_flo(dir.file("u.flo"));
  CHECK(std::memcmp(ug.data(), u.data(), 4 * sizeof(float)) == 0);
}

TEST_CASE("flo: malformed files are rejected with the file named", "[flo][errors]") {
  const TempDir dir("bad");
  io::write_flo(dir.file("good.flo"), ramp_flow(3, 4));
  const std::string good = read_bytes(dir.file("good.flo"));
  const std::string p = dir.file("bad.flo");
  auto expect_format_error = [&](const std::string& bytes, const std::string& what) {
    write_bytes(p, bytes);
    try {
      (void)io::read_flo(p);
      FAIL("accepted a file that is " << what);
    } catch (const io::FormatError& e) {
      const std::string msg = e.what();
      INFO(msg);
      CHECK(msg.find(p) != std::string::npos);
      CHECK(msg.find(what) != std::string::npos);
    }
  };
  expect_format_error("", "too short (0 bytes)");
  expect_format_error(good.substr(0, 11), "too short (11 bytes)");
  expect_format_error("PIEG" + good.substr(4), "bad magic");
  expect_format_error(le<float>(202021.0f) + good.substr(4), "bad magic");
  expect_format_error(good.substr(0, good.size() - 4), "truncated data: 4 x 3 needs 96 bytes, the file has 92");
  expect_format_error(good.substr(0, 12), "truncated data");
  expect_format_error(good + std::string(8, '\0'), "8 unexpected bytes");
  expect_format_error("PIEH" + le<std::int32_t>(0) + le<std::int32_t>(3), "implausible size 0 x 3");
  expect_format_error("PIEH" + le<std::int32_t>(4) + le<std::int32_t>(-3), "implausible size 4 x -3");
  expect_format_error("PIEH" + le<std::int32_t>(100000) + le<std::int32_t>(1), "implausible size 100000 x 1");

  CHECK_THROWS_WITH(io::read_flo(dir.file("missing.flo")), Catch::Contains("cannot open") && Catch::Contains("missing.flo"));
  // Wrong shapes on writing.
  CHECK_THROWS_WITH(io::write_flo(dir.file("w.flo"), Tensor<float, 3>({3, 4, 5})),
                    Catch::Contains("argument 'flow'") && Catch::Contains("(3, 4, 5)") && Catch::Contains("(2, *, *)"));
  CHECK_THROWS_WITH(io::write_flo(dir.file("w.flo"), Tensor<float, 3>({2, 0, 5})), Catch::Contains("argument 'flow'"));
  CHECK_THROWS_AS(io::write_flo(dir.file("no_dir/w.flo"), ramp_flow(2, 2)), std::runtime_error);
}
