// insta_dm/io/image.hpp: the one image reader and writer (PNG and JPEG), for files users bring.
//
// Why libpng and libjpeg-turbo, not stb_image: images come from users (datasets, photos), so the
// decoder must be safe on hostile input. stb_image says itself that it is not meant for untrusted
// files, and it showed it here (an out-of-bounds Huffman index on a 9-byte JPEG, a TGA with no magic
// number accepted and its claimed size allocated); stb_image_write's JPEG encoder left-shifts
// negative ints (undefined behaviour). libpng and libjpeg-turbo are fuzzed continuously (OSS-Fuzz)
// and are in every distribution (Debian: libpng-dev, libjpeg62-turbo-dev). On top of them:
//   - the format comes from the file's magic number, never from its extension: PNG (89 'PNG' ...)
//     or JPEG (FF D8 FF); anything else (TGA, BMP, text) is refused;
//   - the pixel count in the header is checked against ImageLimits::max_pixels BEFORE any pixel
//     buffer is allocated; libjpeg's memory is capped as well (progressive JPEGs buffer the
//     whole image) and so is the number of progressive scans (a CPU bomb otherwise);
//   - a truncated file is an error (libjpeg would pad it with grey and only warn);
//   - gamma chunks are ignored: samples are returned as stored (what stb did).
// Errors: a file that cannot be opened or written -> std::runtime_error; a file that is not a
// valid PNG/JPEG, is truncated, or exceeds the limits -> insta_dm::io::FormatError; bad arguments
// -> std::invalid_argument. Every message names the file.
//
// Linking: the header is header-only but the program links libpng and libjpeg (CMake:
// insta_dm_use_image_io(target), or `pkg-config --libs libpng libjpeg`).
#pragma once

#include <algorithm>
#include <cctype>
#include <csetjmp>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include <jpeglib.h>  // after <cstdio>: it needs FILE and size_t
#include <jerror.h>
#include <png.h>

#include "../detail/check.hpp"
#include "../tensor.hpp"
#include "npy.hpp"  // FormatError

namespace insta_dm::io {

enum class ImageFormat { png, jpg };

inline const char* extension(ImageFormat f) { return f == ImageFormat::png ? ".png" : ".jpg"; }

/// The format of `path` from its extension (.png, .jpg, .jpeg; any case): what the writers use.
inline ImageFormat image_format_of(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (ext == ".png") return ImageFormat::png;
  if (ext == ".jpg" || ext == ".jpeg") return ImageFormat::jpg;
  throw std::invalid_argument("image_format_of: argument 'path' must end in .png, .jpg or .jpeg, got '" + path + "'");
}

/// What the readers accept. max_pixels (width * height) is checked on the header, before decoding.
struct ImageLimits {
  std::int64_t max_pixels = 8192LL * 8192;
};

/// What an image file's header says. channels: as stored (1 grey, 2 grey + alpha, 3 RGB, 4 RGBA;
/// a palette PNG counts 3, or 4 with transparency); bit_depth: bits per stored sample (PNG: 1, 2,
/// 4, 8 or 16; JPEG: 8).
struct ImageInfo {
  Index width = 0, height = 0, channels = 0, bit_depth = 0;
  ImageFormat format = ImageFormat::png;
};

namespace detail {

[[noreturn]] inline void image_format_error(const char* fn, const std::string& path, const std::string& what) {
  throw FormatError(std::string(fn) + ": image file '" + path + "': " + what);
}

inline void check_limits(const char* fn, const ImageLimits& limits) {
  if (limits.max_pixels < 1)
    insta_dm::detail::fail(fn, "argument 'limits.max_pixels' must be >= 1, got " + std::to_string(limits.max_pixels));
}

/// An open FILE closed on scope exit (trivial to jump over: the setjmp functions below take it by pointer).
struct File {
  std::FILE* f = nullptr;
  File(const std::string& path, const char* mode, const char* fn) : f(std::fopen(path.c_str(), mode)) {
    if (!f)
      throw std::runtime_error(std::string(fn) + ": cannot open '" + path + "' for " + (mode[0] == 'r' ? "reading" : "writing"));
  }
  File(const File&) = delete;
  File& operator=(const File&) = delete;
  ~File() {
    if (f) std::fclose(f);
  }
  bool close() {
    const bool ok = std::fclose(f) == 0;
    f = nullptr;
    return ok;
  }
};

/// The magic number of the open file (rewinds it): PNG, JPEG, or neither (error).
inline ImageFormat sniff_format(std::FILE* f, const char* fn, const std::string& path) {
  unsigned char sig[8] = {};
  const std::size_t n = std::fread(sig, 1, 8, f);
  std::rewind(f);
  static const unsigned char png_sig[8] = {0x89, 'P', 'N', 'G', 0x0d, 0x0a, 0x1a, 0x0a};
  if (n == 8 && std::memcmp(sig, png_sig, 8) == 0) return ImageFormat::png;
  if (n >= 3 && sig[0] == 0xff && sig[1] == 0xd8 && sig[2] == 0xff) return ImageFormat::jpg;
  image_format_error(fn, path, "not a PNG or JPEG file (no PNG or JPEG signature in its first bytes)");
}

inline void check_pixel_count(const char* fn, const std::string& path, std::int64_t w, std::int64_t h, const ImageLimits& limits) {
  if (w < 1 || h < 1) image_format_error(fn, path, "header claims an empty image (" + std::to_string(w) + " x " + std::to_string(h) + ")");
  if (w > limits.max_pixels / h)
    image_format_error(fn, path, "header claims " + std::to_string(w) + " x " + std::to_string(h) +
                                     " pixels, more than the limit of " + std::to_string(limits.max_pixels) +
                                     " (ImageLimits::max_pixels)");
}

// ---- PNG (libpng). libpng reports errors by longjmp to the setjmp of the function that called it.
// The functions that call setjmp hold no C++ objects of their own (everything lives in the caller
// and is reached through pointers), so the jump skips no destructor and leaves no local indeterminate.

struct PngState {
  png_structp png = nullptr;
  png_infop info = nullptr;
  bool write = false;
  char message[200] = {};
  ~PngState() {
    if (!png) return;
    if (write)
      png_destroy_write_struct(&png, info ? &info : nullptr);
    else
      png_destroy_read_struct(&png, info ? &info : nullptr, nullptr);
  }
};

inline void png_error_callback(png_structp png, png_const_charp msg) {
  PngState* s = static_cast<PngState*>(png_get_error_ptr(png));
  std::snprintf(s->message, sizeof s->message, "%s", msg ? msg : "unknown libpng error");
  png_longjmp(png, 1);
}
inline void png_warning_callback(png_structp, png_const_charp) {}  // e.g. a bad gAMA: ignored

struct PngHeader {
  png_uint_32 width = 0, height = 0;
  int bit_depth = 0, color_type = 0, channels = 0;  // channels as stored (palette: 3 or 4)
};

/// Reads the PNG signature and every chunk before the image data. False with s.message on error.
inline bool png_read_header(PngState* s, std::FILE* f, PngHeader* h) {
  s->png = png_create_read_struct(PNG_LIBPNG_VER_STRING, s, png_error_callback, png_warning_callback);
  if (s->png) s->info = png_create_info_struct(s->png);
  if (!s->info) {
    std::snprintf(s->message, sizeof s->message, "out of memory");
    return false;
  }
  if (setjmp(png_jmpbuf(s->png))) return false;
  png_init_io(s->png, f);
  png_read_info(s->png, s->info);
  h->width = png_get_image_width(s->png, s->info);
  h->height = png_get_image_height(s->png, s->info);
  h->bit_depth = png_get_bit_depth(s->png, s->info);
  h->color_type = png_get_color_type(s->png, s->info);
  const bool trns = png_get_valid(s->png, s->info, PNG_INFO_tRNS) != 0;
  h->channels = h->color_type == PNG_COLOR_TYPE_PALETTE ? (trns ? 4 : 3) : png_get_channels(s->png, s->info);
  return true;
}

/// Sets the transforms, checks the decoded row size and reads every row into rows[0 .. height).
/// `alloc(rowbytes)` must return a buffer of height * rowbytes bytes (called once, after the checks).
template <class Alloc>
bool png_read_pixels(PngState* s, bool to_rgb_or_grey8plus, png_uint_32 height, Alloc* alloc, png_bytep* rows) {
  if (setjmp(png_jmpbuf(s->png))) return false;
  const int ct = png_get_color_type(s->png, s->info);
  if (to_rgb_or_grey8plus) {  // read_image: grey or RGB (alpha, if any, ignored by the caller), 8 or 16 bits
    if (ct == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(s->png);
    if (ct == PNG_COLOR_TYPE_GRAY && png_get_bit_depth(s->png, s->info) < 8) png_set_expand_gray_1_2_4_to_8(s->png);
    png_set_strip_alpha(s->png);
  } else {  // read_png16: one channel, raw values
    png_set_packing(s->png);
  }
  png_set_interlace_handling(s->png);
  png_read_update_info(s->png, s->info);
  const std::size_t rowbytes = png_get_rowbytes(s->png, s->info);
  unsigned char* buf = (*alloc)(rowbytes);
  for (png_uint_32 y = 0; y < height; ++y) rows[y] = buf + static_cast<std::size_t>(y) * rowbytes;
  png_read_image(s->png, rows);
  png_read_end(s->png, nullptr);
  return true;
}

/// Writes rows (8- or 16-bit big-endian samples, grey or RGB) as a PNG.
inline bool png_write_rows(PngState* s, std::FILE* f, png_uint_32 w, png_uint_32 h, int bit_depth, int color_type,
                           png_bytep* rows) {
  s->write = true;
  s->png = png_create_write_struct(PNG_LIBPNG_VER_STRING, s, png_error_callback, png_warning_callback);
  if (s->png) s->info = png_create_info_struct(s->png);
  if (!s->info) {
    std::snprintf(s->message, sizeof s->message, "out of memory");
    return false;
  }
  if (setjmp(png_jmpbuf(s->png))) return false;
  png_init_io(s->png, f);
  png_set_IHDR(s->png, s->info, w, h, bit_depth, color_type, PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
               PNG_FILTER_TYPE_DEFAULT);
  png_write_info(s->png, s->info);
  png_write_image(s->png, rows);
  png_write_end(s->png, nullptr);
  return true;
}

// ---- JPEG (libjpeg-turbo, libjpeg 6b API). Same longjmp discipline as for PNG.

/// The most progressive scans accepted (libjpeg-turbo's own fuzzers and djpeg -maxscans use 500).
constexpr int kJpegMaxScans = 1000;

struct JpegError {
  jpeg_error_mgr mgr;  // first member: libjpeg's err pointer is cast back to JpegError
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX + 40] = {};
};

inline void jpeg_error_exit_callback(j_common_ptr cinfo) {
  JpegError* e = reinterpret_cast<JpegError*>(cinfo->err);
  (*cinfo->err->format_message)(cinfo, e->message);
  std::longjmp(e->jump, 1);
}
/// Warnings are ignored (libjpeg reports harmless ones, e.g. extraneous bytes), except the end of
/// the data before the image is complete: libjpeg would pad with grey, we call the file truncated.
inline void jpeg_emit_message_callback(j_common_ptr cinfo, int level) {
  if (level == -1 && cinfo->err->msg_code == JWRN_JPEG_EOF) {
    JpegError* e = reinterpret_cast<JpegError*>(cinfo->err);
    std::snprintf(e->message, sizeof e->message, "truncated (the data ends before the image is complete)");
    std::longjmp(e->jump, 1);
  }
}
inline void jpeg_progress_callback(j_common_ptr cinfo) {
  if (!cinfo->is_decompressor) return;
  j_decompress_ptr d = reinterpret_cast<j_decompress_ptr>(cinfo);
  if (d->progressive_mode && d->input_scan_number > kJpegMaxScans) {
    JpegError* e = reinterpret_cast<JpegError*>(cinfo->err);
    std::snprintf(e->message, sizeof e->message, "more than %d progressive scans", kJpegMaxScans);
    std::longjmp(e->jump, 1);
  }
}

struct JpegReadState {
  jpeg_decompress_struct cinfo;
  JpegError err;
  jpeg_progress_mgr progress;
  bool created = false;
  ~JpegReadState() {
    if (created) jpeg_destroy_decompress(&cinfo);
  }
};

inline bool jpeg_read_header_of(JpegReadState* s, std::FILE* f) {
  s->cinfo.err = jpeg_std_error(&s->err.mgr);
  s->err.mgr.error_exit = jpeg_error_exit_callback;
  s->err.mgr.emit_message = jpeg_emit_message_callback;
  if (setjmp(s->err.jump)) return false;
  jpeg_create_decompress(&s->cinfo);
  s->created = true;
  s->progress.progress_monitor = jpeg_progress_callback;
  s->cinfo.progress = &s->progress;
  jpeg_stdio_src(&s->cinfo, f);
  jpeg_read_header(&s->cinfo, TRUE);
  return true;
}

/// Decodes to 8-bit grey (1 component) or RGB (3), after the caller checked the size. `alloc(bytes)`
/// returns the output buffer of output_height * row bytes.
template <class Alloc>
bool jpeg_read_pixels(JpegReadState* s, long max_memory, Alloc* alloc) {
  if (setjmp(s->err.jump)) return false;
  s->cinfo.mem->max_memory_to_use = max_memory;
  s->cinfo.out_color_space = s->cinfo.num_components == 1 ? JCS_GRAYSCALE : JCS_RGB;
  jpeg_start_decompress(&s->cinfo);
  const std::size_t row = static_cast<std::size_t>(s->cinfo.output_width) * static_cast<std::size_t>(s->cinfo.output_components);
  unsigned char* buf = (*alloc)(row * s->cinfo.output_height);
  while (s->cinfo.output_scanline < s->cinfo.output_height) {
    JSAMPROW r = buf + static_cast<std::size_t>(s->cinfo.output_scanline) * row;
    jpeg_read_scanlines(&s->cinfo, &r, 1);
  }
  jpeg_finish_decompress(&s->cinfo);
  return true;
}

struct JpegWriteState {
  jpeg_compress_struct cinfo;
  JpegError err;
  bool created = false;
  ~JpegWriteState() {
    if (created) jpeg_destroy_compress(&cinfo);
  }
};

inline bool jpeg_write_rows(JpegWriteState* s, std::FILE* f, int w, int h, int channels, int quality, unsigned char* px) {
  s->cinfo.err = jpeg_std_error(&s->err.mgr);
  s->err.mgr.error_exit = jpeg_error_exit_callback;
  if (setjmp(s->err.jump)) return false;
  jpeg_create_compress(&s->cinfo);
  s->created = true;
  jpeg_stdio_dest(&s->cinfo, f);
  s->cinfo.image_width = static_cast<JDIMENSION>(w);
  s->cinfo.image_height = static_cast<JDIMENSION>(h);
  s->cinfo.input_components = channels;
  s->cinfo.in_color_space = channels == 1 ? JCS_GRAYSCALE : JCS_RGB;
  jpeg_set_defaults(&s->cinfo);
  jpeg_set_quality(&s->cinfo, quality, TRUE);
  if (channels == 3 && quality > 90) {  // no chroma subsampling at high quality (as stb_image_write did)
    s->cinfo.comp_info[0].h_samp_factor = 1;
    s->cinfo.comp_info[0].v_samp_factor = 1;
  }
  jpeg_start_compress(&s->cinfo, TRUE);
  const std::size_t row = static_cast<std::size_t>(w) * static_cast<std::size_t>(channels);
  while (s->cinfo.next_scanline < s->cinfo.image_height) {
    JSAMPROW r = px + static_cast<std::size_t>(s->cinfo.next_scanline) * row;
    jpeg_write_scanlines(&s->cinfo, &r, 1);
  }
  jpeg_finish_compress(&s->cinfo);
  return true;
}

/// Decoded samples: height rows of width * channels samples, 8 (bytes) or 16 bits (big-endian pairs).
struct DecodedImage {
  Index width = 0, height = 0, channels = 0, bit_depth = 8;
  std::vector<unsigned char> bytes;
  std::size_t rowbytes = 0;
  unsigned sample(Index y, Index x, Index c) const {
    const std::size_t i = static_cast<std::size_t>(y) * rowbytes + static_cast<std::size_t>(x * channels + c) * (bit_depth == 16 ? 2 : 1);
    return bit_depth == 16 ? (static_cast<unsigned>(bytes[i]) << 8) | bytes[i + 1] : bytes[i];
  }
};

enum class DecodeTarget { rgb_or_grey, single_channel_raw };

inline void decode_png(const char* fn, const std::string& path, std::FILE* f, const ImageLimits& limits, DecodeTarget target,
                       DecodedImage& out) {
  PngState s;
  PngHeader h;
  if (!png_read_header(&s, f, &h)) image_format_error(fn, path, std::string("not a valid PNG: ") + s.message);
  check_pixel_count(fn, path, h.width, h.height, limits);
  if (target == DecodeTarget::single_channel_raw && h.color_type != PNG_COLOR_TYPE_GRAY && h.color_type != PNG_COLOR_TYPE_PALETTE)
    image_format_error(fn, path, "expected a single-channel PNG (grey or palette indices), got " + std::to_string(h.channels) +
                                     " channels");
  std::vector<png_bytep> rows(h.height);
  std::size_t rowbytes = 0;
  std::vector<unsigned char>& bytes = out.bytes;
  auto alloc = [&](std::size_t rb) {
    rowbytes = rb;
    bytes.assign(rb * h.height, 0);
    return bytes.data();
  };
  if (!png_read_pixels(&s, target == DecodeTarget::rgb_or_grey, h.height, &alloc, rows.data()))
    image_format_error(fn, path, std::string("not a valid PNG: ") + s.message);
  out.width = h.width;
  out.height = h.height;
  out.bit_depth = png_get_bit_depth(s.png, s.info) == 16 ? 16 : 8;
  out.channels = png_get_channels(s.png, s.info);
  out.rowbytes = rowbytes;
  if (rowbytes != static_cast<std::size_t>(out.width * out.channels * (out.bit_depth / 8)))
    image_format_error(fn, path, "unexpected PNG row size");  // cannot happen with the transforms above
}

inline void decode_jpeg(const char* fn, const std::string& path, std::FILE* f, const ImageLimits& limits, DecodedImage& out) {
  JpegReadState s;
  if (!jpeg_read_header_of(&s, f)) image_format_error(fn, path, std::string("not a valid JPEG: ") + s.err.message);
  check_pixel_count(fn, path, s.cinfo.image_width, s.cinfo.image_height, limits);
  if (s.cinfo.num_components != 1 && s.cinfo.num_components != 3)
    image_format_error(fn, path, "JPEG with " + std::to_string(s.cinfo.num_components) +
                                     " components (CMYK?) is not supported: expected grey or RGB/YCbCr");
  // libjpeg's own buffers: a progressive JPEG keeps 2 bytes per coefficient of the whole image.
  const std::int64_t mem = std::min<std::int64_t>(limits.max_pixels, 8192LL * 8192 * 4) * 8 + (16LL << 20);
  auto alloc = [&](std::size_t n) {
    out.bytes.assign(n, 0);
    return out.bytes.data();
  };
  if (!jpeg_read_pixels(&s, static_cast<long>(mem), &alloc))
    image_format_error(fn, path, std::string("not a valid JPEG: ") + s.err.message);
  out.width = s.cinfo.output_width;
  out.height = s.cinfo.output_height;
  out.channels = s.cinfo.output_components;
  out.bit_depth = 8;
  out.rowbytes = static_cast<std::size_t>(out.width * out.channels);
}

inline DecodedImage decode_file(const char* fn, const std::string& path, const ImageLimits& limits, DecodeTarget target) {
  check_limits(fn, limits);
  File file(path, "rb", fn);
  const ImageFormat format = sniff_format(file.f, fn, path);
  DecodedImage img;
  if (format == ImageFormat::png) {
    decode_png(fn, path, file.f, limits, target, img);
  } else {
    if (target == DecodeTarget::single_channel_raw) image_format_error(fn, path, "is a JPEG, expected a PNG (lossless ids)");
    decode_jpeg(fn, path, file.f, limits, img);
  }
  return img;
}

inline unsigned char quantize8(double v) {
  return static_cast<unsigned char>(std::isnan(v) ? 0.0 : std::floor(std::clamp(v, 0.0, 1.0) * 255.0 + 0.5));
}

inline void finish_write(const char* fn, const std::string& path, File& file, bool ok, const char* message) {
  const bool closed = file.close();
  if (!ok || !closed) {
    std::remove(path.c_str());
    throw std::runtime_error(std::string(fn) + ": cannot write '" + path + "': " + (ok ? "error while closing the file" : message));
  }
}

}  // namespace detail

/// The header of a PNG or JPEG file (no pixel is decoded). FormatError naming the file if it is neither.
inline ImageInfo read_image_info(const std::string& path) {
  const char* fn = "read_image_info";
  detail::File file(path, "rb", fn);
  ImageInfo info;
  info.format = detail::sniff_format(file.f, fn, path);
  if (info.format == ImageFormat::png) {
    detail::PngState s;
    detail::PngHeader h;
    if (!detail::png_read_header(&s, file.f, &h)) detail::image_format_error(fn, path, std::string("not a valid PNG: ") + s.message);
    info.width = h.width;
    info.height = h.height;
    info.channels = h.channels;
    info.bit_depth = h.bit_depth;
  } else {
    detail::JpegReadState s;
    if (!detail::jpeg_read_header_of(&s, file.f))
      detail::image_format_error(fn, path, std::string("not a valid JPEG: ") + s.err.message);
    info.width = s.cinfo.image_width;
    info.height = s.cinfo.image_height;
    info.channels = s.cinfo.num_components;
    info.bit_depth = s.cinfo.data_precision;
  }
  return info;
}

/// Reads a PNG or JPEG as a planar RGB float image (3, H, W) in [0, 1]: 8-bit samples / 255, 16-bit
/// PNG samples / 65535; grey is expanded to three equal channels, alpha is dropped, a palette is
/// expanded. The format is taken from the file's signature, not its name.
inline Tensor<float, 3> read_image(const std::string& path, const ImageLimits& limits = {}) {
  const detail::DecodedImage d = detail::decode_file("read_image", path, limits, detail::DecodeTarget::rgb_or_grey);
  const float denom = d.bit_depth == 16 ? 65535.0f : 255.0f;
  Tensor<float, 3> img({3, d.height, d.width});
  for (Index y = 0; y < d.height; ++y)
    for (Index x = 0; x < d.width; ++x)
      for (Index c = 0; c < 3; ++c) img(c, y, x) = static_cast<float>(d.sample(y, x, d.channels <= 2 ? 0 : c)) / denom;
  return img;
}

/// Reads a single-channel PNG (grey of 1 to 16 bits, or palette indices) as its raw values (H, W):
/// instance-id maps, 16-bit depth. FormatError for colour, alpha or JPEG files.
inline Tensor<std::uint16_t, 2> read_png16(const std::string& path, const ImageLimits& limits = {}) {
  const detail::DecodedImage d = detail::decode_file("read_png16", path, limits, detail::DecodeTarget::single_channel_raw);
  Tensor<std::uint16_t, 2> out({d.height, d.width});
  for (Index y = 0; y < d.height; ++y)
    for (Index x = 0; x < d.width; ++x) out(y, x) = static_cast<std::uint16_t>(d.sample(y, x, 0));
  return out;
}

/// Writes a planar image (C, H, W), C = 1 or 3, values in [0, 1] (clamped; NaN -> 0), as an 8-bit
/// PNG or JPEG chosen by the extension of `path`. jpeg_quality in [1, 100].
template <class T>
void write_image(const std::string& path, const TensorView<T, 3>& image, int jpeg_quality = 95) {
  const char* fn = "write_image";
  insta_dm::detail::check_shape(fn, "image", image, {insta_dm::detail::kAny, insta_dm::detail::kAny, insta_dm::detail::kAny});
  const Index C = image.size(0), H = image.size(1), W = image.size(2);
  const ImageFormat format = image_format_of(path);
  const Index max_extent = format == ImageFormat::jpg ? JPEG_MAX_DIMENSION : 65535;
  if ((C != 1 && C != 3) || H < 1 || W < 1 || H > max_extent || W > max_extent)
    insta_dm::detail::fail(fn, "argument 'image' must be (1 or 3, H, W) with 1 <= H, W <= " + std::to_string(max_extent) +
                                   ", got " + shape_string(image.shape()) + " for '" + path + "'");
  if (jpeg_quality < 1 || jpeg_quality > 100)
    insta_dm::detail::fail(fn, "argument 'jpeg_quality' must be in [1, 100], got " + std::to_string(jpeg_quality));
  std::vector<unsigned char> px(static_cast<std::size_t>(C * H * W));
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x)
      for (Index c = 0; c < C; ++c)
        px[static_cast<std::size_t>((y * W + x) * C + c)] = detail::quantize8(static_cast<double>(image(c, y, x)));
  detail::File file(path, "wb", fn);
  if (format == ImageFormat::png) {
    std::vector<png_bytep> rows(static_cast<std::size_t>(H));
    for (Index y = 0; y < H; ++y) rows[static_cast<std::size_t>(y)] = px.data() + static_cast<std::size_t>(y * W * C);
    detail::PngState s;
    const bool ok = detail::png_write_rows(&s, file.f, static_cast<png_uint_32>(W), static_cast<png_uint_32>(H), 8,
                                           C == 1 ? PNG_COLOR_TYPE_GRAY : PNG_COLOR_TYPE_RGB, rows.data());
    detail::finish_write(fn, path, file, ok, s.message);
  } else {
    detail::JpegWriteState s;
    const bool ok = detail::jpeg_write_rows(&s, file.f, static_cast<int>(W), static_cast<int>(H), static_cast<int>(C), jpeg_quality,
                                            px.data());
    detail::finish_write(fn, path, file, ok, s.err.message);
  }
}

template <class T>
void write_image(const std::string& path, const Tensor<T, 3>& image, int jpeg_quality = 95) {
  write_image(path, image.view(), jpeg_quality);
}

/// Writes (H, W) raw 16-bit values as a 16-bit grey PNG (what read_png16 reads back exactly).
inline void write_png16(const std::string& path, const TensorView<const std::uint16_t, 2>& values) {
  const char* fn = "write_png16";
  insta_dm::detail::check_shape(fn, "values", values, {insta_dm::detail::kAny, insta_dm::detail::kAny});
  const Index H = values.size(0), W = values.size(1);
  if (H < 1 || W < 1 || H > 1000000 || W > 1000000)
    insta_dm::detail::fail(fn, "argument 'values' must be (H, W) with 1 <= H, W <= 1000000, got " + shape_string(values.shape()) +
                                   " for '" + path + "'");
  if (image_format_of(path) != ImageFormat::png)
    insta_dm::detail::fail(fn, "argument 'path' must end in .png, got '" + path + "'");
  std::vector<unsigned char> px(static_cast<std::size_t>(2 * H * W));
  std::vector<png_bytep> rows(static_cast<std::size_t>(H));
  for (Index y = 0; y < H; ++y) {
    rows[static_cast<std::size_t>(y)] = px.data() + static_cast<std::size_t>(2 * y * W);
    for (Index x = 0; x < W; ++x) {
      const std::uint16_t v = values(y, x);
      px[static_cast<std::size_t>(2 * (y * W + x))] = static_cast<unsigned char>(v >> 8);  // PNG is big-endian
      px[static_cast<std::size_t>(2 * (y * W + x) + 1)] = static_cast<unsigned char>(v & 0xff);
    }
  }
  detail::File file(path, "wb", fn);
  detail::PngState s;
  const bool ok = detail::png_write_rows(&s, file.f, static_cast<png_uint_32>(W), static_cast<png_uint_32>(H), 16,
                                         PNG_COLOR_TYPE_GRAY, rows.data());
  detail::finish_write(fn, path, file, ok, s.message);
}

inline void write_png16(const std::string& path, const Tensor<std::uint16_t, 2>& values) { write_png16(path, values.view()); }

}  // namespace insta_dm::io
