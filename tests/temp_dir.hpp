// tests/temp_dir.hpp: a scratch folder for the tests that write files, removed with its contents
// when it goes out of scope: <tmp>/insta_dm_test_<suite>[_<tag>]_<pid>.
#pragma once

#include <unistd.h>

#include <filesystem>
#include <string>
#include <system_error>

namespace insta_dm::test {

struct TempDir {
  std::filesystem::path path;
  explicit TempDir(const std::string& suite, const std::string& tag = "") {
    path = std::filesystem::temp_directory_path() /
           ("insta_dm_test_" + suite + (tag.empty() ? "" : "_" + tag) + "_" + std::to_string(::getpid()));
    std::filesystem::remove_all(path);
    std::filesystem::create_directories(path);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path, ec);
  }
  std::string file(const std::string& name) const { return (path / name).string(); }
};

}  // namespace insta_dm::test
