// insta_dm/io/cityscapes.hpp: what the preparation of Cityscapes (Cordts et al.) reads: the camera
// intrinsics of camera/SPLIT/CITY/CITY_SEQ_FRAME_camera.json and the frames of
// leftImg8bit_sequence/SPLIT/CITY/CITY_SEQ_FRAME_leftImg8bit.png.
//
// The camera files are JSON ({"extrinsic": {...}, "intrinsic": {"fx": .., "fy": .., "u0": ..,
// "v0": ..}}). They are read by a small, complete JSON parser (RFC 8259 syntax, nesting at most 64
// deep) that keeps numbers only, so no JSON library is needed. Malformed files throw FormatError
// naming the file, the line and the column.
#pragma once

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <regex>
#include <string>
#include <tuple>
#include <vector>

#include <Eigen/Core>

#include "../camera.hpp"
#include "kitti_raw.hpp"  // detail::read_file_bytes
#include "npy.hpp"        // FormatError

namespace insta_dm::io {

namespace detail {

/// A JSON reader that records every number under its path of object keys ("intrinsic.fx"; array
/// elements as "key.0", "key.1", ...). It checks the whole syntax.
class JsonNumbers {
 public:
  JsonNumbers(const std::string& text, const std::string& name) : s_(text), name_(name) {
    skip_ws();
    value("", 0);
    skip_ws();
    if (i_ != s_.size()) error("unexpected text after the JSON value");
  }
  const std::map<std::string, double>& numbers() const { return numbers_; }

 private:
  static constexpr int kMaxDepth = 64;
  const std::string& s_;
  const std::string& name_;
  std::size_t i_ = 0;
  std::map<std::string, double> numbers_;

  [[noreturn]] void error(const std::string& what) const {
    std::size_t line = 1, col = 1;
    for (std::size_t k = 0; k < i_ && k < s_.size(); ++k) {
      if (s_[k] == '\n') {
        ++line;
        col = 1;
      } else {
        ++col;
      }
    }
    throw FormatError("JSON file '" + name_ + "' line " + std::to_string(line) + " column " + std::to_string(col) + ": " + what);
  }
  void skip_ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r')) ++i_;
  }
  bool eat(char c) {
    skip_ws();
    if (i_ < s_.size() && s_[i_] == c) {
      ++i_;
      return true;
    }
    return false;
  }
  void expect(char c) {
    if (!eat(c)) error(std::string("expected '") + c + "'");
  }
  static std::string child(const std::string& path, const std::string& key) { return path.empty() ? key : path + "." + key; }

  void value(const std::string& path, int depth) {
    if (depth > kMaxDepth) error("nested deeper than " + std::to_string(kMaxDepth));
    skip_ws();
    if (i_ >= s_.size()) error("unexpected end of file");
    const char c = s_[i_];
    if (c == '{') {
      ++i_;
      if (eat('}')) return;
      do {
        skip_ws();
        const std::string key = string();
        expect(':');
        value(child(path, key), depth + 1);
      } while (eat(','));
      expect('}');
    } else if (c == '[') {
      ++i_;
      if (eat(']')) return;
      std::size_t k = 0;
      do value(child(path, std::to_string(k++)), depth + 1);
      while (eat(','));
      expect(']');
    } else if (c == '"') {
      string();
    } else if (c == '-' || (c >= '0' && c <= '9')) {
      numbers_[path] = number();
    } else if (!literal("true") && !literal("false") && !literal("null")) {
      error(std::string("unexpected character '") + c + "'");
    }
  }
  bool literal(const char* word) {
    const std::size_t n = std::char_traits<char>::length(word);
    if (s_.compare(i_, n, word) != 0) return false;
    i_ += n;
    return true;
  }
  std::string string() {
    if (i_ >= s_.size() || s_[i_] != '"') error("expected a string");
    ++i_;
    std::string out;
    while (true) {
      if (i_ >= s_.size()) error("unterminated string");
      const char c = s_[i_++];
      if (c == '"') return out;
      if (static_cast<unsigned char>(c) < 0x20) error("control character in a string");
      if (c != '\\') {
        out += c;
        continue;
      }
      if (i_ >= s_.size()) error("unterminated string");
      const char e = s_[i_++];
      if (e == 'u') {
        for (int k = 0; k < 4; ++k, ++i_)
          if (i_ >= s_.size() || !std::isxdigit(static_cast<unsigned char>(s_[i_]))) error("bad \\u escape");
        out += '?';  // keys we look up are ASCII
      } else if (std::string("\"\\/bfnrt").find(e) != std::string::npos) {
        out += e;
      } else {
        error(std::string("bad escape '\\") + e + "'");
      }
    }
  }
  double number() {
    const std::size_t start = i_;
    auto digits = [&] {
      const std::size_t d = i_;
      while (i_ < s_.size() && std::isdigit(static_cast<unsigned char>(s_[i_]))) ++i_;
      return i_ > d;
    };
    if (s_[i_] == '-') ++i_;
    if (i_ < s_.size() && s_[i_] == '0')
      ++i_;
    else if (!digits())
      error("bad number");
    if (i_ < s_.size() && s_[i_] == '.') {
      ++i_;
      if (!digits()) error("bad number");
    }
    if (i_ < s_.size() && (s_[i_] == 'e' || s_[i_] == 'E')) {
      ++i_;
      if (i_ < s_.size() && (s_[i_] == '+' || s_[i_] == '-')) ++i_;
      if (!digits()) error("bad number");
    }
    return std::strtod(s_.substr(start, i_ - start).c_str(), nullptr);
  }
};

}  // namespace detail

/// The intrinsics of a Cityscapes camera file: K = [[fx, 0, u0], [0, fy, v0], [0, 0, 1]] from
/// "intrinsic": {"fx", "fy", "u0", "v0"} (pixels of the 2048 x 1024 images). `name` is used in
/// messages. FormatError for malformed JSON, a missing or non-numeric field, or an invalid K.
inline Eigen::Matrix3d parse_cityscapes_camera(const std::string& text, const std::string& name) {
  const detail::JsonNumbers json(text, name);
  double v[4];
  const char* keys[4] = {"fx", "fy", "u0", "v0"};
  for (int k = 0; k < 4; ++k) {
    const auto it = json.numbers().find(std::string("intrinsic.") + keys[k]);
    if (it == json.numbers().end())
      throw FormatError("Cityscapes camera file '" + name + "': no number 'intrinsic." + keys[k] + "'");
    v[k] = it->second;
  }
  const Eigen::Matrix3d K = insta_dm::intrinsics_matrix(v[0], v[1], v[2], v[3]);
  try {
    insta_dm::check_intrinsics<double>(K, "parse_cityscapes_camera", "intrinsic");
    if (!K.allFinite()) throw std::invalid_argument("non-finite intrinsics");
  } catch (const std::invalid_argument& e) {
    throw FormatError("Cityscapes camera file '" + name + "': not valid intrinsics: " + e.what());
  }
  return K;
}

inline Eigen::Matrix3d read_cityscapes_camera(const std::string& path) {
  return parse_cityscapes_camera(detail::read_file_bytes(path, "read_cityscapes_camera"), path);
}

/// One frame of leftImg8bit_sequence.
struct CityscapesFrame {
  std::string split, city;
  std::string sequence;  ///< "000000"
  long frame = 0;        ///< the frame number, 19 for "..._000019_leftImg8bit.png"
  std::string path;
};

/// A run of consecutive frames (frame numbers n, n + 1, ...) of one city and sequence.
struct CityscapesSequence {
  std::string split, city, sequence;
  std::vector<CityscapesFrame> frames;
  /// "CITY_SEQ_FIRST", e.g. "aachen_000000_000000".
  std::string name() const {
    char buf[16];
    std::snprintf(buf, sizeof buf, "%06ld", frames.empty() ? 0L : frames.front().frame);
    return city + "_" + sequence + "_" + buf;
  }
};

/// The frames of ROOT/leftImg8bit_sequence/SPLIT/CITY/*_leftImg8bit.png grouped into runs of
/// consecutive frame numbers, sorted by city, sequence and first frame. Empty when the split's
/// folder is missing.
inline std::vector<CityscapesSequence> find_cityscapes_sequences(const std::string& root, const std::string& split) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::path(root) / "leftImg8bit_sequence" / split;
  std::error_code ec;
  std::vector<CityscapesFrame> frames;
  if (!fs::is_directory(dir, ec)) return {};
  static const std::regex re("(.+)_([0-9]{6})_([0-9]{6})_leftImg8bit\\.(png|jpg)");
  for (const auto& c : fs::directory_iterator(dir)) {
    if (!c.is_directory()) continue;
    for (const auto& e : fs::directory_iterator(c.path())) {
      std::smatch m;
      const std::string n = e.path().filename().string();
      if (!e.is_regular_file() || !std::regex_match(n, m, re)) continue;
      CityscapesFrame f;
      f.split = split;
      f.city = m.str(1);
      f.sequence = m.str(2);
      f.frame = std::strtol(m.str(3).c_str(), nullptr, 10);
      f.path = e.path().string();
      frames.push_back(f);
    }
  }
  std::sort(frames.begin(), frames.end(), [](const CityscapesFrame& a, const CityscapesFrame& b) {
    return std::tie(a.city, a.sequence, a.frame) < std::tie(b.city, b.sequence, b.frame);
  });
  std::vector<CityscapesSequence> out;
  for (const CityscapesFrame& f : frames) {
    if (out.empty() || out.back().city != f.city || out.back().sequence != f.sequence || out.back().frames.back().frame + 1 != f.frame)
      out.push_back(CityscapesSequence{f.split, f.city, f.sequence, {}});
    out.back().frames.push_back(f);
  }
  return out;
}

/// The camera file of a sequence: ROOT/camera/SPLIT/CITY/CITY_SEQ_*_camera.json (Cityscapes has
/// one per annotated frame; all of a sequence hold the same intrinsics); the first in name order.
/// std::runtime_error naming the folder when there is none.
inline std::string find_cityscapes_camera(const std::string& root, const CityscapesSequence& seq) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::path(root) / "camera" / seq.split / seq.city;
  const std::string prefix = seq.city + "_" + seq.sequence + "_";
  std::vector<std::string> found;
  std::error_code ec;
  if (fs::is_directory(dir, ec))
    for (const auto& e : fs::directory_iterator(dir)) {
      const std::string n = e.path().filename().string();
      if (e.is_regular_file() && n.rfind(prefix, 0) == 0 && n.size() > 12 && n.compare(n.size() - 12, 12, "_camera.json") == 0)
        found.push_back(e.path().string());
    }
  if (found.empty())
    throw std::runtime_error("find_cityscapes_camera: no '" + prefix + "*_camera.json' in '" + dir.string() + "' for sequence " +
                             seq.name());
  std::sort(found.begin(), found.end());
  return found.front();
}

}  // namespace insta_dm::io
