// Fuzz target: every .npy reader of io/npy.hpp on one file (the input).
#include <cstdint>

#include <insta_dm/io/npy.hpp>

#include "fuzz_common.hpp"

namespace io = insta_dm::io;
using insta_dm_fuzz::expect_clean;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string path = insta_dm_fuzz::write_input(data, size, ".npy");
  expect_clean([&] { (void)io::read_npy_header(path); });
  expect_clean([&] { (void)io::read_npy<float>(path); });
  expect_clean([&] { (void)io::read_npy<double>(path); });
  expect_clean([&] { (void)io::read_npy<std::uint8_t>(path); });
  expect_clean([&] { (void)io::read_npy<std::int64_t>(path); });
  expect_clean([&] { (void)io::read_npy_converted<float>(path); });
  expect_clean([&] { (void)io::read_npy_converted<double>(path); });
  expect_clean([&] { (void)io::read_npy_converted<std::uint8_t>(path); });
  expect_clean([&] { (void)io::read_npy_converted<std::int8_t>(path); });
  expect_clean([&] { (void)io::read_npy_converted<std::int32_t>(path); });
  expect_clean([&] { (void)io::read_npy_converted<std::uint64_t>(path); });
  expect_clean([&] { (void)io::read_npy_tensor<float, 3>(path); });
  expect_clean([&] { (void)io::read_npy_tensor<std::uint8_t, 2>(path); });
  return 0;
}
