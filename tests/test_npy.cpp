// .npy reader/writer: round trips of every supported dtype and layout, numpy's exact header bytes,
// hand-written headers of the other versions, byte orders and dict spellings, and rejection of
// malformed files with messages that name the file.
#include <catch2/catch.hpp>

#include "temp_dir.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <vector>


#include <insta_dm/io/npy.hpp>

using insta_dm::Index;
using insta_dm::Tensor;
using insta_dm::TensorView;
namespace io = insta_dm::io;
namespace fs = std::filesystem;

namespace {

/// A fresh folder under the system temp dir, removed at the end of the test.
struct TempDir : insta_dm::test::TempDir {
  explicit TempDir(const std::string& tag) : insta_dm::test::TempDir("npy", tag) {}
};

std::string read_bytes(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

void write_bytes(const std::string& p, const std::string& b) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(b.data(), static_cast<std::streamsize>(b.size()));
}

/// A .npy file with the given raw header text (padded like numpy) and raw data bytes.
std::string make_file(const std::string& dict, const std::string& data, int major = 1) {
  std::string out = "\x93NUMPY";
  out += static_cast<char>(major);
  out += '\0';
  const std::size_t prefix = major == 1 ? 10 : 12;
  std::string header = dict;
  const std::size_t total = prefix + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header += '\n';
  for (std::size_t k = 0; k < prefix - 8; ++k) out += static_cast<char>((header.size() >> (8 * k)) & 0xff);
  return out + header + data;
}

template <class T>
std::string raw(const std::vector<T>& v) {
  return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(T));
}

template <class T>
void check_round_trip(const TempDir& dir, const std::vector<Index>& shape, const char* descr) {
  Index n = 1;
  for (Index s : shape) n *= s;
  std::vector<T> data(static_cast<std::size_t>(n));
  for (Index i = 0; i < n; ++i) data[static_cast<std::size_t>(i)] = static_cast<T>((i * 37) % 101 - (std::is_signed<T>::value ? 50 : 0));
  const std::string p = dir.file(std::string("rt_") + descr + ".npy");
  io::write_npy<T>(p, data.data(), shape);
  const io::NpyHeader h = io::read_npy_header(p);
  CHECK(h.dtype.str() == descr);
  CHECK(h.shape == shape);
  CHECK_FALSE(h.fortran_order);
  CHECK(h.data_offset % 64 == 0);
  const io::NpyArray<T> a = io::read_npy<T>(p);
  CHECK(a.shape == shape);
  CHECK(a.data == data);
}

}  // namespace

TEST_CASE("npy: round trips of every supported dtype and rank", "[npy]") {
  const TempDir dir("rt");
  check_round_trip<float>(dir, {2, 3, 4}, "<f4");
  check_round_trip<double>(dir, {5}, "<f8");
  check_round_trip<std::uint8_t>(dir, {3, 7}, "|u1");
  check_round_trip<std::int8_t>(dir, {3, 7}, "|i1");
  check_round_trip<std::int16_t>(dir, {2, 2, 2, 2}, "<i2");
  check_round_trip<std::uint16_t>(dir, {9}, "<u2");
  check_round_trip<std::int32_t>(dir, {4, 1, 3}, "<i4");
  check_round_trip<std::uint32_t>(dir, {4}, "<u4");
  check_round_trip<std::int64_t>(dir, {2, 5}, "<i8");
  check_round_trip<std::uint64_t>(dir, {1}, "<u8");
  check_round_trip<float>(dir, {}, "<f4");       // 0-d: one element
  check_round_trip<float>(dir, {0}, "<f4");      // empty
  check_round_trip<float>(dir, {3, 0, 2}, "<f4");

  // Special values survive bit for bit.
  const std::vector<float> special = {0.0f, -0.0f, std::numeric_limits<float>::infinity(), -1e-45f, 3.4e38f,
                                      std::numeric_limits<float>::quiet_NaN()};
  io::write_npy<float>(dir.file("special.npy"), special.data(), {6});
  const auto back = io::read_npy<float>(dir.file("special.npy"));
  REQUIRE(back.data.size() == special.size());
  CHECK(std::memcmp(back.data.data(), special.data(), special.size() * sizeof(float)) == 0);

  // bool
  const bool flags[4] = {true, false, false, true};
  io::write_npy<bool>(dir.file("b.npy"), flags, {2, 2});
  CHECK(io::read_npy_header(dir.file("b.npy")).dtype.str() == "|b1");
  CHECK(io::read_npy_converted<std::uint8_t>(dir.file("b.npy")).data == std::vector<std::uint8_t>{1, 0, 0, 1});
  CHECK_THROWS_WITH(io::read_npy<std::uint8_t>(dir.file("b.npy")), Catch::Contains("dtype is '|b1', expected '|u1'"));
}

TEST_CASE("npy: the writer produces numpy's exact bytes (version 1.0, 64-byte aligned header)", "[npy]") {
  // np.save('a.npy', np.arange(6, dtype='<f4').reshape(2, 3)) writes the magic, version 1.0, the
  // header length 118 as uint16 LE, this dict padded with spaces to 10 + 118 = 128 bytes including
  // the final '\n', then the 24 data bytes.
  const TempDir dir("bytes");
  const std::vector<float> v = {0, 1, 2, 3, 4, 5};
  io::write_npy<float>(dir.file("a.npy"), v.data(), {2, 3});
  const std::string dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }";
  std::string expected = std::string("\x93NUMPY\x01\x00", 8) + std::string("\x76\x00", 2) + dict;
  expected.append(128 - expected.size() - 1, ' ');
  expected += '\n';
  expected += raw(v);
  CHECK(read_bytes(dir.file("a.npy")) == expected);

  // 1-d shapes are written as Python 1-tuples, "(5,)".
  io::write_npy<double>(dir.file("b.npy"), std::vector<double>(5, 1.0).data(), {5});
  CHECK(read_bytes(dir.file("b.npy")).find("'shape': (5,), }") != std::string::npos);
}

TEST_CASE("npy: strided views are written in C order", "[npy]") {
  const TempDir dir("strided");
  Tensor<float, 3> t({2, 3, 4});
  for (Index i = 0; i < t.numel(); ++i) t.data()[i] = static_cast<float>(i);
  // Channel 1 only, and the transposed H/W view of channel 0.
  const TensorView<const float, 2> ch1 = t.cview()[1];
  io::write_npy(dir.file("ch1.npy"), ch1);
  const auto a = io::read_npy_tensor<float, 2>(dir.file("ch1.npy"));
  for (Index y = 0; y < 3; ++y)
    for (Index x = 0; x < 4; ++x) CHECK(a(y, x) == t(1, y, x));
  const TensorView<const float, 2> tr(t.data(), {4, 3}, {1, 4});
  io::write_npy(dir.file("tr.npy"), tr);
  const auto b = io::read_npy_tensor<float, 2>(dir.file("tr.npy"));
  REQUIRE(b.shape() == (std::array<Index, 2>{4, 3}));
  for (Index y = 0; y < 4; ++y)
    for (Index x = 0; x < 3; ++x) CHECK(b(y, x) == t(0, x, y));
  io::write_npy(dir.file("t.npy"), t);
  CHECK(io::read_npy_tensor<float, 3>(dir.file("t.npy")).storage() == t.storage());
}

TEST_CASE("npy: headers of other versions, byte orders and spellings are read", "[npy]") {
  const TempDir dir("variants");
  const std::vector<float> v = {1.5f, -2.0f, 3.25f};

  SECTION("version 2.0 and 3.0 (uint32 header length)") {
    for (int major : {2, 3}) {
      write_bytes(dir.file("v.npy"), make_file("{'descr': '<f4', 'fortran_order': False, 'shape': (3,), }", raw(v), major));
      const auto a = io::read_npy<float>(dir.file("v.npy"));
      CHECK(a.data == v);
      CHECK(io::read_npy_header(dir.file("v.npy")).version_major == major);
    }
  }
  SECTION("keys in another order, double quotes, no trailing comma, extra spaces") {
    write_bytes(dir.file("v.npy"), make_file("{ \"shape\" : ( 3 , ) ,\"fortran_order\":False,  'descr':'<f4'}", raw(v)));
    CHECK(io::read_npy<float>(dir.file("v.npy")).data == v);
  }
  SECTION("big-endian data is swapped") {
    std::string be = raw(v);
    for (std::size_t i = 0; i < be.size(); i += 4) std::reverse(be.begin() + static_cast<std::ptrdiff_t>(i), be.begin() + static_cast<std::ptrdiff_t>(i) + 4);
    write_bytes(dir.file("be.npy"), make_file("{'descr': '>f4', 'fortran_order': False, 'shape': (3,), }", be));
    CHECK(io::read_npy_header(dir.file("be.npy")).dtype.big_endian);
    CHECK(io::read_npy<float>(dir.file("be.npy")).data == v);
    const std::vector<std::int32_t> iv = {1, -2, 0x01020304};
    std::string bi = raw(iv);
    for (std::size_t i = 0; i < bi.size(); i += 4) std::reverse(bi.begin() + static_cast<std::ptrdiff_t>(i), bi.begin() + static_cast<std::ptrdiff_t>(i) + 4);
    write_bytes(dir.file("bi.npy"), make_file("{'descr': '>i4', 'fortran_order': False, 'shape': (3,), }", bi));
    CHECK(io::read_npy<std::int32_t>(dir.file("bi.npy")).data == iv);
  }
  SECTION("'=' (native) and '?' (bool)") {
    write_bytes(dir.file("n.npy"), make_file("{'descr': '=f4', 'fortran_order': False, 'shape': (3,), }", raw(v)));
    CHECK(io::read_npy<float>(dir.file("n.npy")).data == v);
    write_bytes(dir.file("q.npy"), make_file("{'descr': '?', 'fortran_order': False, 'shape': (2,), }", std::string("\x01\x00", 2)));
    CHECK(io::read_npy_converted<std::uint8_t>(dir.file("q.npy")).data == std::vector<std::uint8_t>{1, 0});
  }
  SECTION("converted reads, like numpy's astype") {
    const std::vector<std::int32_t> iv = {-3, 0, 7};
    io::write_npy<std::int32_t>(dir.file("i.npy"), iv.data(), {3});
    CHECK(io::read_npy_converted<float>(dir.file("i.npy")).data == std::vector<float>{-3.0f, 0.0f, 7.0f});
    const std::vector<double> dv = {1.9, -1.9, 255.0};
    io::write_npy<double>(dir.file("d.npy"), dv.data(), {3});
    CHECK(io::read_npy_converted<std::int32_t>(dir.file("d.npy")).data == std::vector<std::int32_t>{1, -1, 255});
    const std::vector<std::uint8_t> uv = {0, 1, 255};
    io::write_npy<std::uint8_t>(dir.file("u.npy"), uv.data(), {3});
    CHECK(io::read_npy_converted<double>(dir.file("u.npy")).data == std::vector<double>{0, 1, 255});
  }
}

TEST_CASE("npy: malformed or unexpected files are rejected with the file named", "[npy][errors]") {
  const TempDir dir("bad");
  const std::vector<float> v = {1, 2, 3, 4};
  const std::string good = make_file("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2), }", raw(v));
  const std::string p = dir.file("bad.npy");
  auto expect_format_error = [&](const std::string& bytes, const std::string& what) {
    write_bytes(p, bytes);
    try {
      (void)io::read_npy<float>(p);
      FAIL("accepted a file that is " << what);
    } catch (const io::FormatError& e) {
      const std::string msg = e.what();
      INFO(msg);
      CHECK(msg.find(p) != std::string::npos);
      CHECK(msg.find(what) != std::string::npos);
    }
  };
  write_bytes(p, good);
  REQUIRE(io::read_npy<float>(p).data == v);

  expect_format_error("hello", "too short");
  expect_format_error("\x89PNG\r\n\x1a\n" + good.substr(8), "bad magic");
  expect_format_error(good.substr(0, 9), "too short");  // 9 bytes: shorter than the preamble
  expect_format_error(good.substr(0, 40), "truncated header");
  expect_format_error(good.substr(0, good.size() - 1), "truncated data");
  expect_format_error(good.substr(0, good.size() - 5), "truncated data: shape (2, 2) of <f4 needs 16 bytes, the file has 11");
  expect_format_error(good + "x", "unexpected bytes");
  std::string v4 = good;
  v4[6] = 4;
  expect_format_error(v4, "unsupported format version 4.0");
  expect_format_error(make_file("{'descr': '<f4', 'fortran_order': True, 'shape': (2, 2), }", raw(v)), "fortran_order is True");
  expect_format_error(make_file("{'descr': '<c8', 'fortran_order': False, 'shape': (2,), }", raw(v)), "unsupported dtype '<c8'");
  expect_format_error(make_file("{'descr': '<f2', 'fortran_order': False, 'shape': (2,), }", raw(v)), "unsupported dtype '<f2'");
  expect_format_error(make_file("{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (2,), }", raw(v)), "structured");
  expect_format_error(make_file("{'descr': '<f4', 'fortran_order': False, }", raw(v)), "no 'shape'");
  expect_format_error(make_file("{'descr': '<f4', 'fortran_order': False, 'shape': (-1,), }", raw(v)), "non-negative integers");
  expect_format_error(make_file("{'descr': '<f4', 'fortran_order': Maybe, 'shape': (4,), }", raw(v)), "True or False");
  expect_format_error(make_file("{'descr': '<f4', 'fortran_order': False, 'shape': (4,), 'extra': 1}", raw(v)), "unexpected key");
  expect_format_error(make_file("'descr': '<f4'", raw(v)), "expected '{'");
  // The right file, the wrong requested type.
  expect_format_error(make_file("{'descr': '<f8', 'fortran_order': False, 'shape': (2,), }", raw(std::vector<double>{1, 2})),
                      "dtype is '<f8', expected '<f4'");
  expect_format_error(make_file("{'descr': '|u1', 'fortran_order': False, 'shape': (4,), }", "abcd"),
                      "dtype is '|u1', expected '<f4'");
  write_bytes(p, good);
  CHECK_THROWS_AS((io::read_npy<std::int32_t>(p)), io::FormatError);
  CHECK_THROWS_WITH((io::read_npy_tensor<float, 3>(p)), Catch::Contains("rank 2") && Catch::Contains("expected rank 3") && Catch::Contains(p));

  // I/O errors are std::runtime_error (not FormatError) and name the file.
  const std::string missing = dir.file("missing.npy");
  try {
    (void)io::read_npy<float>(missing);
    FAIL("read a missing file");
  } catch (const io::FormatError&) {
    FAIL("a missing file is not a format error");
  } catch (const std::runtime_error& e) {
    CHECK(std::string(e.what()).find(missing) != std::string::npos);
  }
  CHECK_THROWS_AS(io::write_npy<float>(dir.file("no_such_dir/x.npy"), v.data(), {4}), std::runtime_error);

  // Bad arguments to the writer.
  CHECK_THROWS_WITH(io::write_npy<float>(dir.file("neg.npy"), v.data(), {2, -2}),
                    Catch::Contains("argument 'shape'") && Catch::Contains("(2, -2)"));
  CHECK_THROWS_WITH(io::write_npy<float>(dir.file("null.npy"), nullptr, {2}), Catch::Contains("argument 'data'"));
  CHECK_THROWS_AS((io::NpyArray<float>{{2, 2}, v}.view<3>()), std::invalid_argument);
}

TEST_CASE("npy: converted reads refuse values the requested type cannot hold, naming the file", "[npy][errors]") {
  const TempDir dir("convert");
  // The file: '<f4' data 256.0, -1.0, NaN (a 140-byte file before; static_cast was UB).
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const std::vector<float> fv = {256.0f, -1.0f, nan};
  const std::string p = dir.file("f.npy");
  io::write_npy<float>(p, fv.data(), {3});
  CHECK_THROWS_AS(io::read_npy_converted<std::uint8_t>(p), io::FormatError);
  CHECK_THROWS_WITH(io::read_npy_converted<std::uint8_t>(p),
                    Catch::Contains(p) && Catch::Contains("element 0") && Catch::Contains("256") && Catch::Contains("|u1"));
  CHECK_THROWS_WITH(io::read_npy_converted<std::int32_t>(p), Catch::Contains(p) && Catch::Contains("element 2") && Catch::Contains("nan"));
  CHECK(io::read_npy_converted<double>(p).data[1] == -1.0);  // floats hold NaN
  CHECK(std::isnan(io::read_npy_converted<double>(p).data[2]));

  auto converts = [&](const auto& values, auto want) -> bool {
    using Src = typename std::decay_t<decltype(values)>::value_type;
    using Dst = decltype(want);
    io::write_npy<Src>(p, values.data(), {static_cast<Index>(values.size())});
    try {
      const io::NpyArray<Dst> a = io::read_npy_converted<Dst>(p);
      for (std::size_t i = 0; i < values.size(); ++i)
        if (!(a.data[i] == static_cast<Dst>(values[i]))) FAIL("element " << i << " converted wrongly");
      return true;
    } catch (const io::FormatError& e) {
      CHECK(std::string(e.what()).find(p) != std::string::npos);
      return false;
    }
  };
  // Floats to integers: truncation toward zero, within range on both sides of each edge.
  CHECK(converts(std::vector<double>{-0.9, 0.0, 255.9}, std::uint8_t{}));
  CHECK_FALSE(converts(std::vector<double>{256.0}, std::uint8_t{}));
  CHECK_FALSE(converts(std::vector<double>{-1.0}, std::uint8_t{}));
  CHECK(converts(std::vector<double>{-128.9, 127.9}, std::int8_t{}));
  CHECK_FALSE(converts(std::vector<double>{-129.0}, std::int8_t{}));
  CHECK(converts(std::vector<double>{-2147483648.0, 2147483647.5}, std::int32_t{}));
  CHECK_FALSE(converts(std::vector<double>{2147483648.0}, std::int32_t{}));
  CHECK(converts(std::vector<double>{-9223372036854775808.0, 9223372036854774784.0}, std::int64_t{}));
  CHECK_FALSE(converts(std::vector<double>{9223372036854775808.0}, std::int64_t{}));
  CHECK_FALSE(converts(std::vector<double>{std::numeric_limits<double>::infinity()}, std::int64_t{}));
  CHECK_FALSE(converts(std::vector<float>{-std::numeric_limits<float>::infinity()}, std::int16_t{}));
  CHECK_FALSE(converts(std::vector<double>{1.8446744073709552e19}, std::uint64_t{}));
  // Integers to integers: no silent wrap.
  CHECK(converts(std::vector<std::int32_t>{0, 255}, std::uint8_t{}));
  CHECK_FALSE(converts(std::vector<std::int32_t>{300}, std::uint8_t{}));
  CHECK_FALSE(converts(std::vector<std::uint8_t>{200}, std::int8_t{}));
  CHECK_FALSE(converts(std::vector<std::int8_t>{-1}, std::uint64_t{}));
  CHECK(converts(std::vector<std::uint64_t>{9223372036854775807ULL}, std::int64_t{}));
  CHECK_FALSE(converts(std::vector<std::uint64_t>{9223372036854775808ULL}, std::int64_t{}));
  // Doubles to float: finite values beyond float's range are refused, infinities pass.
  CHECK(converts(std::vector<double>{1e38, std::numeric_limits<double>::infinity(), -1e-300}, float{}));
  CHECK_FALSE(converts(std::vector<double>{1e39}, float{}));
  CHECK(converts(std::vector<std::int64_t>{-9223372036854775807LL}, float{}));  // rounds, always in range
}
