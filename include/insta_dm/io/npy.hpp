// insta_dm/io/npy.hpp: numpy .npy files (format versions 1.0, 2.0 and 3.0), read and written.
//
// The format (numpy/lib/format.py): the magic "\x93NUMPY", a major and a minor version byte, the
// header length (uint16 little-endian in 1.0, uint32 in 2.0 and 3.0), then an ASCII (3.0: UTF-8)
// Python dict literal such as
//     {'descr': '<f4', 'fortran_order': False, 'shape': (3, 256, 832), }
// padded with spaces and a final '\n' so that the data starts at a multiple of 64 bytes, then the
// raw array in C order. Supported dtypes are the plain numeric ones: '?'/'b1' (bool), 'i1' ... 'i8',
// 'u1' ... 'u8', 'f4', 'f8', with byte order '<', '>', '|' (single bytes) or '=' (native); data of
// the other byte order is swapped on reading. Writers always produce little-endian version 1.0
// (2.0 when the header does not fit in 65535 bytes), as numpy's np.save does.
//
// Errors: a file that cannot be opened, read or written throws std::runtime_error; a file that is
// not what the caller asked for (bad magic, unknown version, malformed header, fortran_order True,
// structured or unsupported dtype, a dtype other than the requested type, truncated or oversized
// data, a rank other than the requested one, an element that does not fit the type
// read_npy_converted converts to) throws insta_dm::io::FormatError, a
// std::runtime_error. Bad arguments (a negative extent, a data pointer missing) throw
// std::invalid_argument. Every message names the file.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "../tensor.hpp"

namespace insta_dm::io {

/// A file whose contents are malformed or not what the caller asked for. Its message names the file.
class FormatError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// A numpy dtype of the supported kinds: kind 'b' (bool), 'i' (signed), 'u' (unsigned), 'f' (float).
struct NpyDtype {
  char kind = 'f';
  int itemsize = 4;
  bool big_endian = false;

  /// The descr string numpy writes for it: "<f4", "|u1", ">i8", "|b1".
  std::string str() const {
    std::string s;
    s += itemsize == 1 ? '|' : (big_endian ? '>' : '<');
    s += kind;
    s += std::to_string(itemsize);
    return s;
  }
  bool same_type(const NpyDtype& o) const { return kind == o.kind && itemsize == o.itemsize; }
};

/// The dtype of a C++ element type (little-endian): float "<f4", double "<f8", uint8_t "|u1", ...
template <class T>
NpyDtype npy_dtype_of() {
  using U = std::remove_cv_t<T>;
  static_assert(std::is_arithmetic<U>::value, "npy: element type must be bool, an integer or a floating type");
  NpyDtype d;
  d.itemsize = static_cast<int>(sizeof(U));
  if (std::is_same<U, bool>::value)
    d.kind = 'b';
  else if (std::is_floating_point<U>::value)
    d.kind = 'f';
  else if (std::is_signed<U>::value)
    d.kind = 'i';
  else
    d.kind = 'u';
  static_assert(!std::is_floating_point<U>::value || sizeof(U) == 4 || sizeof(U) == 8,
                "npy: only 4- and 8-byte floating types are supported");
  return d;
}

/// What a .npy header says.
struct NpyHeader {
  int version_major = 1;
  int version_minor = 0;
  NpyDtype dtype;
  bool fortran_order = false;
  std::vector<Index> shape;  ///< empty for a 0-d array (one element)
  std::size_t data_offset = 0;  ///< bytes before the data

  Index numel() const {
    Index n = 1;
    for (Index s : shape) n *= s;
    return n;
  }
};

/// An owning array read from a .npy file: C-order data and its shape (T is not bool: bool arrays
/// are read as std::uint8_t 0/1).
template <class T>
struct NpyArray {
  std::vector<Index> shape;
  std::vector<T> data;

  Index numel() const { return static_cast<Index>(data.size()); }
  /// A view of the data with rank N; throws std::invalid_argument if the rank differs.
  template <int N>
  TensorView<const T, N> view() const {
    if (static_cast<int>(shape.size()) != N)
      throw std::invalid_argument("NpyArray::view: argument 'N' is " + std::to_string(N) + " but the array has rank " +
                                  std::to_string(shape.size()));
    std::array<Index, N> sh{};
    for (int d = 0; d < N; ++d) sh[d] = shape[d];
    return TensorView<const T, N>(data.data(), sh);
  }
};

namespace detail {

inline bool host_is_big_endian() {
  const std::uint16_t one = 1;
  unsigned char b[2];
  std::memcpy(b, &one, 2);
  return b[0] == 0;
}

inline void byteswap_inplace(unsigned char* p, std::size_t itemsize, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i, p += itemsize) std::reverse(p, p + itemsize);
}

[[noreturn]] inline void npy_format_error(const std::string& path, const std::string& what) {
  throw FormatError("npy file '" + path + "': " + what);
}

inline std::string shape_text(const std::vector<Index>& shape) {
  std::ostringstream os;
  os << '(';
  for (std::size_t d = 0; d < shape.size(); ++d) os << (d ? ", " : "") << shape[d];
  if (shape.size() == 1) os << ',';
  os << ')';
  return os.str();
}

/// A tiny parser for the Python dict literal of a .npy header.
class NpyHeaderParser {
 public:
  NpyHeaderParser(const std::string& text, const std::string& path) : s_(text), path_(path) {}

  void parse(NpyHeader& h) {
    bool have_descr = false, have_order = false, have_shape = false;
    skip_ws();
    expect('{');
    while (true) {
      skip_ws();
      if (peek() == '}') {
        ++i_;
        break;
      }
      const std::string key = parse_string();
      skip_ws();
      expect(':');
      skip_ws();
      if (key == "descr") {
        if (peek() == '[') fail("structured dtypes (a list as 'descr') are not supported");
        parse_descr(parse_string(), h.dtype);
        have_descr = true;
      } else if (key == "fortran_order") {
        h.fortran_order = parse_bool();
        have_order = true;
      } else if (key == "shape") {
        h.shape = parse_shape();
        have_shape = true;
      } else {
        fail("unexpected key '" + key + "' in the header");
      }
      skip_ws();
      if (peek() == ',') {
        ++i_;
        continue;
      }
      skip_ws();
      if (peek() == '}') {
        ++i_;
        break;
      }
      fail("expected ',' or '}' at offset " + std::to_string(i_) + " of the header");
    }
    skip_ws();
    if (i_ != s_.size()) fail("unexpected text after the header dict");
    if (!have_descr) fail("header has no 'descr'");
    if (!have_order) fail("header has no 'fortran_order'");
    if (!have_shape) fail("header has no 'shape'");
  }

 private:
  [[noreturn]] void fail(const std::string& what) const { npy_format_error(path_, "malformed header: " + what); }
  char peek() const { return i_ < s_.size() ? s_[i_] : '\0'; }
  void skip_ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r')) ++i_;
  }
  void expect(char c) {
    if (peek() != c) fail(std::string("expected '") + c + "' at offset " + std::to_string(i_));
    ++i_;
  }
  std::string parse_string() {
    const char q = peek();
    if (q != '\'' && q != '"') fail("expected a quoted string at offset " + std::to_string(i_));
    ++i_;
    const std::size_t start = i_;
    while (i_ < s_.size() && s_[i_] != q) ++i_;
    if (i_ >= s_.size()) fail("unterminated string");
    std::string out = s_.substr(start, i_ - start);
    ++i_;
    return out;
  }
  bool parse_bool() {
    if (s_.compare(i_, 4, "True") == 0) {
      i_ += 4;
      return true;
    }
    if (s_.compare(i_, 5, "False") == 0) {
      i_ += 5;
      return false;
    }
    fail("'fortran_order' must be True or False");
  }
  std::vector<Index> parse_shape() {
    std::vector<Index> shape;
    expect('(');
    while (true) {
      skip_ws();
      if (peek() == ')') {
        ++i_;
        break;
      }
      if (!(peek() >= '0' && peek() <= '9')) fail("shape entries must be non-negative integers");
      Index v = 0;
      while (peek() >= '0' && peek() <= '9') {
        if (v > (std::numeric_limits<Index>::max() - 9) / 10) fail("shape entry too large");
        v = v * 10 + (peek() - '0');
        ++i_;
      }
      if (peek() == 'L') ++i_;  // Python 2 longs
      shape.push_back(v);
      skip_ws();
      if (peek() == ',') {
        ++i_;
        continue;
      }
      skip_ws();
      if (peek() == ')') {
        ++i_;
        break;
      }
      fail("expected ',' or ')' in 'shape'");
    }
    return shape;
  }
  void parse_descr(const std::string& d, NpyDtype& out) const {
    std::size_t i = 0;
    char order = '=';
    if (!d.empty() && (d[0] == '<' || d[0] == '>' || d[0] == '|' || d[0] == '=')) order = d[i++];
    if (i >= d.size()) fail("empty dtype '" + d + "'");
    const char kind = d[i++];
    int size = 0;
    if (kind == '?' && i == d.size()) {
      out.kind = 'b';
      out.itemsize = 1;
      out.big_endian = false;
      return;
    }
    if (kind != 'b' && kind != 'i' && kind != 'u' && kind != 'f')
      npy_format_error(path_, "unsupported dtype '" + d + "' (supported: bool, int8..int64, uint8..uint64, float32, float64)");
    if (i >= d.size()) fail("dtype '" + d + "' has no item size");
    for (; i < d.size(); ++i) {
      if (d[i] < '0' || d[i] > '9' || size > 1000) fail("bad item size in dtype '" + d + "'");
      size = size * 10 + (d[i] - '0');
    }
    const bool ok = (kind == 'b' && size == 1) || ((kind == 'i' || kind == 'u') && (size == 1 || size == 2 || size == 4 || size == 8)) ||
                    (kind == 'f' && (size == 4 || size == 8));
    if (!ok) npy_format_error(path_, "unsupported dtype '" + d + "'");
    out.kind = kind;
    out.itemsize = size;
    out.big_endian = size > 1 && (order == '>' || (order == '=' && host_is_big_endian()));
  }

  const std::string& s_;
  const std::string& path_;
  std::size_t i_ = 0;
};

/// Parses the preamble and header of a .npy file held in `bytes` (at least the header part).
inline NpyHeader parse_npy_preamble(const std::string& bytes, const std::string& path) {
  static const char magic[6] = {'\x93', 'N', 'U', 'M', 'P', 'Y'};
  if (bytes.size() >= 6 && std::memcmp(bytes.data(), magic, 6) != 0) npy_format_error(path, "bad magic (not a .npy file)");
  if (bytes.size() < 10)
    npy_format_error(path, "too short to be a .npy file (" + std::to_string(bytes.size()) + " bytes)");
  NpyHeader h;
  h.version_major = static_cast<unsigned char>(bytes[6]);
  h.version_minor = static_cast<unsigned char>(bytes[7]);
  std::size_t header_len = 0, prefix = 0;
  if (h.version_major == 1) {
    header_len = static_cast<unsigned char>(bytes[8]) | (static_cast<std::size_t>(static_cast<unsigned char>(bytes[9])) << 8);
    prefix = 10;
  } else if (h.version_major == 2 || h.version_major == 3) {
    if (bytes.size() < 12) npy_format_error(path, "truncated in the header length");
    for (int k = 0; k < 4; ++k)
      header_len |= static_cast<std::size_t>(static_cast<unsigned char>(bytes[8 + k])) << (8 * k);
    prefix = 12;
  } else {
    npy_format_error(path, "unsupported format version " + std::to_string(h.version_major) + "." +
                               std::to_string(h.version_minor) + " (supported: 1.0, 2.0, 3.0)");
  }
  if (bytes.size() < prefix + header_len)
    npy_format_error(path, "truncated header: it announces " + std::to_string(header_len) + " bytes, the file has " +
                               std::to_string(bytes.size() - prefix));
  const std::string text = bytes.substr(prefix, header_len);
  NpyHeaderParser(text, path).parse(h);
  if (h.fortran_order)
    npy_format_error(path, "fortran_order is True; only C-order arrays are supported (save with np.ascontiguousarray)");
  Index n = 1;
  for (Index s : h.shape) {
    if (s != 0 && n > std::numeric_limits<Index>::max() / 16 / s) npy_format_error(path, "shape " + shape_text(h.shape) + " is too large");
    n *= s;
  }
  h.data_offset = prefix + header_len;
  return h;
}

inline std::string read_file_bytes(const std::string& path, const char* function) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error(std::string(function) + ": cannot open '" + path + "' for reading");
  std::ostringstream os;
  os << f.rdbuf();
  if (f.bad()) throw std::runtime_error(std::string(function) + ": error while reading '" + path + "'");
  return os.str();
}

inline void write_file_bytes(const std::string& path, const std::string& bytes, const char* function) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  if (!f) throw std::runtime_error(std::string(function) + ": cannot open '" + path + "' for writing");
  f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  f.close();
  if (!f) throw std::runtime_error(std::string(function) + ": error while writing '" + path + "'");
}

/// The complete header block (magic ... '\n') of an array of `dtype` and `shape`.
inline std::string make_npy_header(const NpyDtype& dtype, const std::vector<Index>& shape) {
  std::string dict = "{'descr': '" + dtype.str() + "', 'fortran_order': False, 'shape': " + shape_text(shape) + ", }";
  std::size_t prefix = 10;
  int major = 1;
  std::size_t total = prefix + dict.size() + 1;
  std::size_t padded = (total + 63) / 64 * 64;
  if (padded - prefix > 65535) {
    prefix = 12;
    major = 2;
    total = prefix + dict.size() + 1;
    padded = (total + 63) / 64 * 64;
  }
  const std::size_t header_len = padded - prefix;
  std::string out;
  out.reserve(padded);
  out += "\x93NUMPY";
  out += static_cast<char>(major);
  out += '\0';
  for (std::size_t k = 0; k < prefix - 8; ++k) out += static_cast<char>((header_len >> (8 * k)) & 0xff);
  out += dict;
  out.append(padded - out.size() - 1, ' ');
  out += '\n';
  return out;
}

/// Whether v converts to Dst without undefined behaviour or a silent wrap: floats to integers
/// truncate toward zero and must land in Dst's range (NaN and infinities never do); integers must
/// be in Dst's range; doubles to float must be within float's range (or be inf/NaN).
template <class Dst, class Src>
bool fits_in(Src v) {
  if constexpr (std::is_floating_point<Dst>::value) {
    if constexpr (std::is_floating_point<Src>::value && sizeof(Src) > sizeof(Dst))
      return !(std::fabs(v) <= std::numeric_limits<Src>::max()) ||  // inf and NaN convert exactly
             std::fabs(v) <= static_cast<Src>(std::numeric_limits<Dst>::max());
    return true;
  } else if constexpr (std::is_floating_point<Src>::value) {
    const double t = std::trunc(static_cast<double>(v));  // NaN stays NaN and fails both tests
    // lowest() is 0 or -2^k and max() + 1 is 2^k: both exact in double.
    return t >= static_cast<double>(std::numeric_limits<Dst>::lowest()) &&
           t < static_cast<double>(std::numeric_limits<Dst>::max()) + 1.0;
  } else if constexpr (std::is_signed<Src>::value) {
    if (v < 0)
      return std::is_signed<Dst>::value && static_cast<std::intmax_t>(v) >= static_cast<std::intmax_t>(std::numeric_limits<Dst>::lowest());
    return static_cast<std::uintmax_t>(v) <= static_cast<std::uintmax_t>(std::numeric_limits<Dst>::max());
  } else {
    return static_cast<std::uintmax_t>(v) <= static_cast<std::uintmax_t>(std::numeric_limits<Dst>::max());
  }
}

template <class Src, class Dst>
void convert_elements(const unsigned char* src, std::size_t n, Dst* dst, const NpyDtype& dtype, const std::string& path) {
  for (std::size_t i = 0; i < n; ++i) {
    Src v;
    std::memcpy(&v, src + i * sizeof(Src), sizeof(Src));
    if (!fits_in<Dst>(v)) {
      std::ostringstream os;
      os.precision(17);
      os << "element " << i << " (" << +v << " as '" << dtype.str() << "') does not fit the requested type '"
         << npy_dtype_of<Dst>().str() << "' (range " << +std::numeric_limits<Dst>::lowest() << " .. "
         << +std::numeric_limits<Dst>::max() << ")";
      npy_format_error(path, os.str());
    }
    dst[i] = static_cast<Dst>(v);
  }
}

/// Converts n elements of `dtype` (already in host byte order) to Dst; FormatError naming `path`
/// and the element when one does not fit Dst (see fits_in).
template <class Dst>
void convert_from_dtype(const NpyDtype& dtype, const unsigned char* src, std::size_t n, Dst* dst, const std::string& path) {
  switch (dtype.kind) {
    case 'b':
      for (std::size_t i = 0; i < n; ++i) dst[i] = static_cast<Dst>(src[i] != 0);
      return;
    case 'f':
      if (dtype.itemsize == 4) return convert_elements<float>(src, n, dst, dtype, path);
      return convert_elements<double>(src, n, dst, dtype, path);
    case 'i':
      if (dtype.itemsize == 1) return convert_elements<std::int8_t>(src, n, dst, dtype, path);
      if (dtype.itemsize == 2) return convert_elements<std::int16_t>(src, n, dst, dtype, path);
      if (dtype.itemsize == 4) return convert_elements<std::int32_t>(src, n, dst, dtype, path);
      return convert_elements<std::int64_t>(src, n, dst, dtype, path);
    default:
      if (dtype.itemsize == 1) return convert_elements<std::uint8_t>(src, n, dst, dtype, path);
      if (dtype.itemsize == 2) return convert_elements<std::uint16_t>(src, n, dst, dtype, path);
      if (dtype.itemsize == 4) return convert_elements<std::uint32_t>(src, n, dst, dtype, path);
      return convert_elements<std::uint64_t>(src, n, dst, dtype, path);
  }
}

/// Reads the whole file, validates header and size; returns the header and the data bytes in host order.
inline NpyHeader load_npy_bytes(const std::string& path, std::string& bytes, const char* function) {
  bytes = read_file_bytes(path, function);
  NpyHeader h = parse_npy_preamble(bytes, path);
  const std::size_t expected = static_cast<std::size_t>(h.numel()) * static_cast<std::size_t>(h.dtype.itemsize);
  const std::size_t have = bytes.size() - h.data_offset;
  if (have < expected)
    npy_format_error(path, "truncated data: shape " + shape_text(h.shape) + " of " + h.dtype.str() + " needs " +
                               std::to_string(expected) + " bytes, the file has " + std::to_string(have));
  if (have > expected)
    npy_format_error(path, std::to_string(have - expected) + " unexpected bytes after the data of shape " +
                               shape_text(h.shape) + " of " + h.dtype.str());
  if (h.dtype.itemsize > 1 && h.dtype.big_endian != host_is_big_endian())
    byteswap_inplace(reinterpret_cast<unsigned char*>(&bytes[h.data_offset]), static_cast<std::size_t>(h.dtype.itemsize),
                     static_cast<std::size_t>(h.numel()));
  return h;
}

}  // namespace detail

/// The header of a .npy file (dtype, shape, order), checking that the data size matches it.
inline NpyHeader read_npy_header(const std::string& path) {
  std::string bytes;
  return detail::load_npy_bytes(path, bytes, "read_npy_header");
}

/// Reads a .npy file whose dtype is exactly T's (either byte order), e.g. '<f4' for float.
/// Throws FormatError naming the file for any other dtype: use read_npy_converted to convert.
template <class T>
NpyArray<T> read_npy(const std::string& path) {
  static_assert(!std::is_same<T, bool>::value, "read_npy: read bool arrays as std::uint8_t with read_npy_converted");
  std::string bytes;
  const NpyHeader h = detail::load_npy_bytes(path, bytes, "read_npy");
  const NpyDtype want = npy_dtype_of<T>();
  if (!h.dtype.same_type(want))
    detail::npy_format_error(path, "dtype is '" + h.dtype.str() + "', expected '" + want.str() + "'");
  NpyArray<T> a;
  a.shape = h.shape;
  a.data.resize(static_cast<std::size_t>(h.numel()));
  if (!a.data.empty()) std::memcpy(a.data.data(), bytes.data() + h.data_offset, a.data.size() * sizeof(T));
  return a;
}

/// Reads a .npy file of any supported dtype and converts its elements to T (as numpy's astype:
/// floats to integers truncate toward zero, bool gives 0/1), except that a value T cannot hold (NaN,
/// an infinity or an out-of-range number to an integer type, an out-of-range integer, a finite double
/// beyond float's range) is refused with FormatError naming the file and the element, where
/// astype would wrap or be undefined.
template <class T>
NpyArray<T> read_npy_converted(const std::string& path) {
  static_assert(!std::is_same<T, bool>::value, "read_npy_converted: read bool arrays as std::uint8_t");
  std::string bytes;
  const NpyHeader h = detail::load_npy_bytes(path, bytes, "read_npy_converted");
  NpyArray<T> a;
  a.shape = h.shape;
  a.data.resize(static_cast<std::size_t>(h.numel()));
  detail::convert_from_dtype(h.dtype, reinterpret_cast<const unsigned char*>(bytes.data() + h.data_offset), a.data.size(),
                             a.data.data(), path);
  return a;
}

/// Reads a .npy file of rank N and dtype exactly T's into a Tensor; FormatError if the rank differs.
template <class T, int N>
Tensor<T, N> read_npy_tensor(const std::string& path) {
  NpyArray<T> a = read_npy<T>(path);
  if (static_cast<int>(a.shape.size()) != N)
    detail::npy_format_error(path, "has rank " + std::to_string(a.shape.size()) + " (shape " + detail::shape_text(a.shape) +
                                       "), expected rank " + std::to_string(N));
  std::array<Index, N> sh{};
  for (int d = 0; d < N; ++d) sh[d] = a.shape[d];
  Tensor<T, N> t(sh);
  std::copy(a.data.begin(), a.data.end(), t.data());
  return t;
}

/// Writes n = prod(shape) contiguous C-order elements of T as a little-endian .npy file.
template <class T>
void write_npy(const std::string& path, const T* data, const std::vector<Index>& shape) {
  Index n = 1;
  for (std::size_t d = 0; d < shape.size(); ++d) {
    if (shape[d] < 0)
      throw std::invalid_argument("write_npy: argument 'shape' must have non-negative extents, got " + detail::shape_text(shape) +
                                  " for '" + path + "'");
    n *= shape[d];
  }
  if (n > 0 && data == nullptr) throw std::invalid_argument("write_npy: argument 'data' is null for '" + path + "'");
  std::string bytes = detail::make_npy_header(npy_dtype_of<T>(), shape);
  const std::size_t off = bytes.size();
  bytes.resize(off + static_cast<std::size_t>(n) * sizeof(T));
  if (n > 0) std::memcpy(&bytes[off], data, static_cast<std::size_t>(n) * sizeof(T));
  if (detail::host_is_big_endian() && sizeof(T) > 1)
    detail::byteswap_inplace(reinterpret_cast<unsigned char*>(&bytes[off]), sizeof(T), static_cast<std::size_t>(n));
  detail::write_file_bytes(path, bytes, "write_npy");
}

/// Writes a (possibly strided) view as a C-order .npy file of its shape.
template <class T, int N>
void write_npy(const std::string& path, const TensorView<T, N>& view) {
  using U = std::remove_const_t<T>;
  if (!view.defined() && view.numel() > 0) throw std::invalid_argument("write_npy: argument 'view' is undefined for '" + path + "'");
  std::vector<Index> shape(view.shape().begin(), view.shape().end());
  if (view.is_contiguous()) return write_npy<U>(path, view.data(), shape);
  std::vector<U> buf(static_cast<std::size_t>(view.numel()));
  std::array<Index, N> idx{};
  for (std::size_t i = 0; i < buf.size(); ++i) {
    Index off = 0;
    for (int d = 0; d < N; ++d) off += idx[d] * view.stride(d);
    buf[i] = view.data()[off];
    for (int d = N - 1; d >= 0; --d) {
      if (++idx[d] < view.size(d)) break;
      idx[d] = 0;
    }
  }
  write_npy<U>(path, buf.data(), shape);
}

template <class T, int N>
void write_npy(const std::string& path, const Tensor<T, N>& tensor) {
  write_npy(path, tensor.view());
}

}  // namespace insta_dm::io
