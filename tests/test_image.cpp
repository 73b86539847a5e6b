// io/image.hpp: PNG (8- and 16-bit, grey and RGB) round-trips exactly, JPEG closely; hand-built
// PNG and JPEG files (independent of our writer) decode to known values; files that claim a huge
// size, truncated files, files of other formats and stb's crash cases are refused with an error
// naming the file.
#include <catch2/catch.hpp>

#include "temp_dir.hpp"

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <zlib.h>    // compress, crc32: hand-built PNG files (libpng's own dependency)

#include <insta_dm/io/image.hpp>
#include <insta_dm/io/kitti_vis.hpp>  // the image functions are still reached through it
#include <insta_dm/io/stb_impl.hpp>   // deprecated: now only includes image.hpp, must still build

using insta_dm::Index;
using insta_dm::Tensor;
namespace io = insta_dm::io;
namespace fs = std::filesystem;
using Bytes = std::vector<unsigned char>;

namespace {

struct TempDir : insta_dm::test::TempDir {
  TempDir() : insta_dm::test::TempDir("image") {}
};

void write_bytes(const std::string& p, const Bytes& b) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}
Bytes read_bytes(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return Bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

void put32(Bytes& b, std::uint32_t v) {
  for (int k = 3; k >= 0; --k) b.push_back(static_cast<unsigned char>(v >> (8 * k)));
}
void chunk(Bytes& png, const char* type, const Bytes& data) {
  put32(png, static_cast<std::uint32_t>(data.size()));
  Bytes td(type, type + 4);
  td.insert(td.end(), data.begin(), data.end());
  png.insert(png.end(), td.begin(), td.end());
  put32(png, static_cast<std::uint32_t>(::crc32(0, td.data(), static_cast<uInt>(td.size()))));
}
/// A PNG from its IHDR fields and its filtered scanlines (each row: filter byte 0, then the samples).
Bytes make_png(std::uint32_t w, std::uint32_t h, int bit_depth, int color_type, const Bytes& scanlines,
               const std::vector<std::pair<const char*, Bytes>>& extra = {}) {
  Bytes png = {0x89, 'P', 'N', 'G', 0x0d, 0x0a, 0x1a, 0x0a};
  Bytes ihdr;
  put32(ihdr, w);
  put32(ihdr, h);
  ihdr.insert(ihdr.end(), {static_cast<unsigned char>(bit_depth), static_cast<unsigned char>(color_type), 0, 0, 0});
  chunk(png, "IHDR", ihdr);
  for (const auto& e : extra) chunk(png, e.first, e.second);
  uLongf n = compressBound(static_cast<uLong>(scanlines.size()));
  Bytes z(n);
  REQUIRE(compress(z.data(), &n, scanlines.data(), static_cast<uLong>(scanlines.size())) == Z_OK);
  z.resize(n);
  chunk(png, "IDAT", z);
  chunk(png, "IEND", {});
  return png;
}

/// A baseline JPEG header (SOI, SOF0, SOS) with no tables and no data: enough for the header.
Bytes jpeg_header_only(std::uint16_t w, std::uint16_t h) {
  return {0xff, 0xd8,                                                       // SOI
          0xff, 0xc0, 0x00, 0x0b, 0x08, static_cast<unsigned char>(h >> 8), static_cast<unsigned char>(h & 0xff),
          static_cast<unsigned char>(w >> 8), static_cast<unsigned char>(w & 0xff), 0x01, 0x01, 0x11, 0x00,  // SOF0, 1 comp
          0xff, 0xda, 0x00, 0x08, 0x01, 0x01, 0x00, 0x00, 0x3f, 0x00};      // SOS
}

Tensor<float, 3> test_pattern(Index C, Index H, Index W) {
  Tensor<float, 3> img({C, H, W});
  for (Index c = 0; c < C; ++c)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) img(c, y, x) = static_cast<float>((37 * x + 11 * y + 101 * c) % 256) / 255.0f;
  return img;
}

}  // namespace

TEST_CASE("image: 8-bit PNG round-trips exactly, RGB and grey", "[image][io]") {
  const TempDir dir;
  const Tensor<float, 3> rgb = test_pattern(3, 19, 23);
  io::write_image(dir.file("rgb.png"), rgb);
  const Tensor<float, 3> back = io::read_image(dir.file("rgb.png"));
  REQUIRE(back.shape() == rgb.shape());
  for (Index i = 0; i < rgb.numel(); ++i) REQUIRE(back.data()[i] == rgb.data()[i]);  // k/255 exactly
  const io::ImageInfo info = io::read_image_info(dir.file("rgb.png"));
  CHECK(info.width == 23);
  CHECK(info.height == 19);
  CHECK(info.channels == 3);
  CHECK(info.bit_depth == 8);
  CHECK(info.format == io::ImageFormat::png);

  const Tensor<float, 3> grey = test_pattern(1, 7, 5);
  io::write_image(dir.file("grey.png"), grey);
  CHECK(io::read_image_info(dir.file("grey.png")).channels == 1);
  const Tensor<float, 3> gb = io::read_image(dir.file("grey.png"));
  REQUIRE(gb.shape() == (std::array<Index, 3>{3, 7, 5}));
  for (Index c = 0; c < 3; ++c)
    for (Index y = 0; y < 7; ++y)
      for (Index x = 0; x < 5; ++x) REQUIRE(gb(c, y, x) == grey(0, y, x));
  // Grey 8-bit PNG through read_png16: the raw values.
  const Tensor<std::uint16_t, 2> raw = io::read_png16(dir.file("grey.png"));
  for (Index y = 0; y < 7; ++y)
    for (Index x = 0; x < 5; ++x) REQUIRE(raw(y, x) == (37 * x + 11 * y) % 256);

  // Clamping and NaN (write_image's documented semantics), and the format from the signature:
  Tensor<float, 3> odd({3, 1, 3}, 0.5f);
  odd(0, 0, 0) = -0.5f;
  odd(1, 0, 0) = 7.0f;
  odd(2, 0, 0) = std::numeric_limits<float>::quiet_NaN();
  io::write_image(dir.file("odd.png"), odd);
  fs::rename(dir.file("odd.png"), dir.file("odd.jpg"));  // a PNG named .jpg is still read as PNG
  const Tensor<float, 3> ob = io::read_image(dir.file("odd.jpg"));
  CHECK(ob(0, 0, 0) == 0.0f);
  CHECK(ob(1, 0, 0) == 1.0f);
  CHECK(ob(2, 0, 0) == 0.0f);
  CHECK(ob(0, 0, 1) == 128.0f / 255.0f);  // floor(0.5 * 255 + 0.5)
}

TEST_CASE("image: 16-bit PNG round-trips exactly; read_image scales it to [0, 1]", "[image][io]") {
  const TempDir dir;
  Tensor<std::uint16_t, 2> v({5, 9});
  for (Index i = 0; i < v.numel(); ++i) v.data()[i] = static_cast<std::uint16_t>((i * 7919 + 13) % 65536);
  v(0, 0) = 0;
  v(0, 1) = 65535;
  v(0, 2) = 256;  // high and low bytes differ: catches a byte-order mistake
  io::write_png16(dir.file("ids.png"), v);
  const io::ImageInfo info = io::read_image_info(dir.file("ids.png"));
  CHECK(info.bit_depth == 16);
  CHECK(info.channels == 1);
  const Tensor<std::uint16_t, 2> back = io::read_png16(dir.file("ids.png"));
  REQUIRE(back.shape() == v.shape());
  for (Index i = 0; i < v.numel(); ++i) REQUIRE(back.data()[i] == v.data()[i]);
  const Tensor<float, 3> f = io::read_image(dir.file("ids.png"));
  for (Index c = 0; c < 3; ++c)
    for (Index y = 0; y < 5; ++y)
      for (Index x = 0; x < 9; ++x) REQUIRE(f(c, y, x) == static_cast<float>(v(y, x)) / 65535.0f);

  CHECK_THROWS_WITH(io::write_png16(dir.file("ids.jpg"), v), Catch::Contains("'path'") && Catch::Contains(".png"));
  CHECK_THROWS_WITH(io::write_png16(dir.file("e.png"), Tensor<std::uint16_t, 2>({0, 3})), Catch::Contains("argument 'values'"));
  // read_png16 wants one channel: an RGB PNG or a JPEG is refused, naming the file.
  io::write_image(dir.file("rgb.png"), test_pattern(3, 4, 4));
  CHECK_THROWS_AS(io::read_png16(dir.file("rgb.png")), io::FormatError);
  CHECK_THROWS_WITH(io::read_png16(dir.file("rgb.png")), Catch::Contains("rgb.png") && Catch::Contains("single-channel"));
  io::write_image(dir.file("g.jpg"), test_pattern(1, 8, 8));
  CHECK_THROWS_WITH(io::read_png16(dir.file("g.jpg")), Catch::Contains("g.jpg") && Catch::Contains("JPEG"));
}

TEST_CASE("image: hand-built PNGs decode to their known samples", "[image][io]") {
  const TempDir dir;
  // 2 x 2 palette image (indices 0 1 / 2 1) with a transparency chunk: RGB from the palette, alpha dropped.
  const Bytes plte = {10, 20, 30, 40, 50, 60, 70, 80, 90};
  write_bytes(dir.file("pal.png"), make_png(2, 2, 8, 3, {0, 0, 1, 0, 2, 1}, {{"PLTE", plte}, {"tRNS", {255, 0, 128}}}));
  const io::ImageInfo pi = io::read_image_info(dir.file("pal.png"));
  CHECK(pi.channels == 4);  // palette + transparency
  const Tensor<float, 3> p = io::read_image(dir.file("pal.png"));
  const int idx[2][2] = {{0, 1}, {2, 1}};
  for (Index y = 0; y < 2; ++y)
    for (Index x = 0; x < 2; ++x)
      for (Index c = 0; c < 3; ++c) REQUIRE(p(c, y, x) == static_cast<float>(plte[static_cast<std::size_t>(3 * idx[y][x] + c)]) / 255.0f);
  const Tensor<std::uint16_t, 2> pidx = io::read_png16(dir.file("pal.png"));  // the indices themselves
  CHECK(pidx(1, 0) == 2);
  CHECK(pidx(0, 1) == 1);

  // Grey + alpha, 8-bit: grey expanded, alpha dropped.
  write_bytes(dir.file("ga.png"), make_png(2, 1, 8, 4, {0, 51, 0, 204, 255}));
  const Tensor<float, 3> ga = io::read_image(dir.file("ga.png"));
  CHECK(ga(0, 0, 0) == 51.0f / 255.0f);
  CHECK(ga(2, 0, 1) == 204.0f / 255.0f);
  CHECK_THROWS_WITH(io::read_png16(dir.file("ga.png")), Catch::Contains("single-channel"));
  // RGBA 16-bit: one pixel (0x0102, 0x8000, 0xffff, alpha 0).
  write_bytes(dir.file("rgba16.png"), make_png(1, 1, 16, 6, {0, 1, 2, 0x80, 0, 0xff, 0xff, 0, 0}));
  const Tensor<float, 3> r16 = io::read_image(dir.file("rgba16.png"));
  CHECK(r16(0, 0, 0) == 258.0f / 65535.0f);
  CHECK(r16(1, 0, 0) == 32768.0f / 65535.0f);
  CHECK(r16(2, 0, 0) == 1.0f);
  // 4-bit grey, 3 pixels 0x1, 0xf, 0x7 (packed 0x1f 0x70): read_image expands to 8 bits (x 17),
  // read_png16 returns the raw 4-bit values.
  write_bytes(dir.file("g4.png"), make_png(3, 1, 4, 0, {0, 0x1f, 0x70}));
  CHECK(io::read_image_info(dir.file("g4.png")).bit_depth == 4);
  const Tensor<float, 3> g4 = io::read_image(dir.file("g4.png"));
  CHECK(g4(1, 0, 1) == 255.0f / 255.0f);
  CHECK(g4(0, 0, 2) == 119.0f / 255.0f);
  const Tensor<std::uint16_t, 2> g4raw = io::read_png16(dir.file("g4.png"));
  CHECK(g4raw(0, 0) == 1);
  CHECK(g4raw(0, 1) == 15);
  CHECK(g4raw(0, 2) == 7);
}

TEST_CASE("image: JPEG round-trips within a tolerance, RGB and grey", "[image][io]") {
  const TempDir dir;
  Tensor<float, 3> img({3, 20, 30});
  for (Index c = 0; c < 3; ++c)
    for (Index y = 0; y < 20; ++y)
      for (Index x = 0; x < 30; ++x)
        img(c, y, x) = 0.5f + 0.45f * std::sin(0.3f * static_cast<float>(x) + 0.2f * static_cast<float>(y) + 2.0f * static_cast<float>(c));
  for (int q : {98, 75}) {
    const std::string p = dir.file("a" + std::to_string(q) + ".jpeg");
    io::write_image(p, img, q);
    const io::ImageInfo info = io::read_image_info(p);
    CHECK(info.format == io::ImageFormat::jpg);
    CHECK(info.width == 30);
    CHECK(info.height == 20);
    CHECK(info.channels == 3);
    CHECK(info.bit_depth == 8);
    const Tensor<float, 3> jb = io::read_image(p);
    REQUIRE(jb.shape() == img.shape());
    double mae = 0;
    for (Index i = 0; i < img.numel(); ++i) mae += std::abs(jb.data()[i] - img.data()[i]);
    mae /= static_cast<double>(img.numel());
    CHECK(mae < (q == 98 ? 0.01 : 0.04));  // q 75: 4:2:0 chroma subsampling of a colourful pattern
    CHECK(mae > 0.0);  // lossy: the decoder really decoded the file
  }
  io::write_image(dir.file("g.jpg"), Tensor<float, 3>({1, 16, 16}, 0.25f), 90);
  CHECK(io::read_image_info(dir.file("g.jpg")).channels == 1);
  const Tensor<float, 3> gb = io::read_image(dir.file("g.jpg"));
  for (Index i = 0; i < gb.numel(); ++i) CHECK(std::abs(gb.data()[i] - 64.0f / 255.0f) <= 1.0f / 255.0f);  // flat: near exact
}

TEST_CASE("image: a header claiming a huge size is refused before decoding", "[image][io]") {
  const TempDir dir;
  // 100000 x 100000 8-bit grey (10^10 pixels): the IDAT holds one short row only.
  write_bytes(dir.file("huge.png"), make_png(100000, 100000, 8, 0, Bytes(100001, 0)));
  const io::ImageInfo info = io::read_image_info(dir.file("huge.png"));
  CHECK(info.width == 100000);
  CHECK(info.height == 100000);
  const auto t0 = std::chrono::steady_clock::now();
  CHECK_THROWS_AS(io::read_image(dir.file("huge.png")), io::FormatError);
  CHECK_THROWS_WITH(io::read_image(dir.file("huge.png")),
                    Catch::Contains("huge.png") && Catch::Contains("100000 x 100000") && Catch::Contains("max_pixels"));
  CHECK_THROWS_WITH(io::read_png16(dir.file("huge.png")), Catch::Contains("max_pixels"));
  CHECK(std::chrono::steady_clock::now() - t0 < std::chrono::seconds(2));  // nothing decoded

  write_bytes(dir.file("huge.jpg"), jpeg_header_only(60000, 60000));
  const io::ImageInfo ji = io::read_image_info(dir.file("huge.jpg"));
  CHECK(ji.width == 60000);
  CHECK(ji.height == 60000);
  CHECK_THROWS_WITH(io::read_image(dir.file("huge.jpg")), Catch::Contains("huge.jpg") && Catch::Contains("60000 x 60000"));

  // The limit is the caller's: 16 pixels pass a limit of 16, not one of 15.
  io::write_image(dir.file("small.png"), test_pattern(3, 4, 4));
  io::write_image(dir.file("small.jpg"), test_pattern(3, 4, 4));
  for (const char* name : {"small.png", "small.jpg"}) {
    CHECK(io::read_image(dir.file(name), io::ImageLimits{16}).numel() == 48);
    CHECK_THROWS_WITH(io::read_image(dir.file(name), io::ImageLimits{15}), Catch::Contains("4 x 4"));
  }
  CHECK_THROWS_AS(io::read_image(dir.file("small.png"), io::ImageLimits{0}), std::invalid_argument);
  // A zero-sized PNG header is invalid (libpng says so).
  write_bytes(dir.file("zero.png"), make_png(0, 5, 8, 0, {0}));
  CHECK_THROWS_AS(io::read_image(dir.file("zero.png")), io::FormatError);
}

TEST_CASE("image: truncated, foreign and malformed files give an error naming the file", "[image][io]") {
  const TempDir dir;
  io::write_image(dir.file("ok.png"), test_pattern(3, 32, 32));
  io::write_image(dir.file("ok.jpg"), test_pattern(3, 32, 32));
  for (const char* name : {"ok.png", "ok.jpg"}) {
    const Bytes full = read_bytes(dir.file(name));
    for (std::size_t keep : {std::size_t(3), std::size_t(20), full.size() / 2, full.size() - 3}) {
      const std::string cut = dir.file("cut_" + std::to_string(keep) + "_" + name);
      write_bytes(cut, Bytes(full.begin(), full.begin() + static_cast<std::ptrdiff_t>(keep)));
      INFO(cut);
      CHECK_THROWS_AS(io::read_image(cut), io::FormatError);
      CHECK_THROWS_WITH(io::read_image(cut), Catch::Contains(cut));
    }
  }
  // The 36-byte TGA (stb accepted it, TGA has no magic number, and allocated 4112 x 36865).
  Bytes tga(36, 0);
  tga[2] = 2;                                   // uncompressed true-colour
  tga[12] = 0x10, tga[13] = 0x10;               // width 4112
  tga[14] = 0x01, tga[15] = 0x90;               // height 36865
  tga[16] = 24;                                 // bits per pixel
  write_bytes(dir.file("x.tga"), tga);
  CHECK_THROWS_WITH(io::read_image(dir.file("x.tga")), Catch::Contains("x.tga") && Catch::Contains("not a PNG or JPEG"));
  CHECK_THROWS_WITH(io::read_image_info(dir.file("x.tga")), Catch::Contains("not a PNG or JPEG"));
  // The 9-byte JPEG that overflowed stb's Huffman table.
  write_bytes(dir.file("huff.jpg"), {0xff, 0xd8, 0xff, 0xc4, 0xf3, 0x00, 0x00, 0xf3, 0xb1});
  CHECK_THROWS_AS(io::read_image(dir.file("huff.jpg")), io::FormatError);
  CHECK_THROWS_AS(io::read_image_info(dir.file("huff.jpg")), io::FormatError);
  // A PNG with a wrong CRC, an empty file, a text file.
  Bytes bad = read_bytes(dir.file("ok.png"));
  bad[29] ^= 0x55;  // inside IHDR's CRC
  write_bytes(dir.file("crc.png"), bad);
  CHECK_THROWS_WITH(io::read_image(dir.file("crc.png")), Catch::Contains("crc.png") && Catch::Contains("PNG"));
  write_bytes(dir.file("empty.png"), {});
  CHECK_THROWS_AS(io::read_image(dir.file("empty.png")), io::FormatError);
  write_bytes(dir.file("text.png"), {'n', 'o', 't', ' ', 'a', ' ', 'p', 'n', 'g'});
  CHECK_THROWS_WITH(io::read_image(dir.file("text.png")), Catch::Contains("text.png"));
  CHECK_THROWS_AS(io::read_image(dir.file("missing.png")), std::runtime_error);
  CHECK_THROWS_WITH(io::read_image_info(dir.file("missing.png")), Catch::Contains("missing.png"));
}

TEST_CASE("image: write_image checks its arguments and reports unwritable paths", "[image][io]") {
  const TempDir dir;
  const Tensor<float, 3> img = test_pattern(3, 4, 4);
  CHECK_THROWS_WITH(io::write_image(dir.file("a.bmp"), img), Catch::Contains("'path'") && Catch::Contains(".png"));
  CHECK_THROWS_WITH(io::write_image(dir.file("b.png"), Tensor<float, 3>({2, 4, 4})), Catch::Contains("argument 'image'"));
  CHECK_THROWS_WITH(io::write_image(dir.file("b.jpg"), img, 0), Catch::Contains("'jpeg_quality'"));
  CHECK_THROWS_WITH(io::write_image(dir.file("b.jpg"), img, 101), Catch::Contains("'jpeg_quality'"));
  CHECK_THROWS_WITH(io::write_image(dir.file("no/such/dir.png"), img), Catch::Contains("dir.png"));
  CHECK_THROWS_AS(io::write_image(dir.file("no/such/dir.jpg"), img), std::runtime_error);
  // A strided view (every other column) and double samples are written too.
  Tensor<double, 3> wide({1, 2, 6});
  for (Index x = 0; x < 6; ++x) wide(0, 0, x) = wide(0, 1, x) = static_cast<double>(x) / 255.0;
  const insta_dm::TensorView<const double, 3> every_other(wide.data(), {1, 2, 3}, {12, 6, 2});
  io::write_image(dir.file("strided.png"), every_other);
  const Tensor<std::uint16_t, 2> raw = io::read_png16(dir.file("strided.png"));
  CHECK(raw(1, 0) == 0);
  CHECK(raw(1, 1) == 2);
  CHECK(raw(1, 2) == 4);
}
