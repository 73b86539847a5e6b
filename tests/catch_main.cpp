// The one translation unit that holds Catch2's main(); every tests/test_*.cpp links against it.
// Compiled once (a static library in CMake and meson), so adding or editing a test rebuilds only
// that test. Random draws in tests are seeded (Catch2's default --rng-seed is 0, fixed), never
// from the clock.
#define CATCH_CONFIG_MAIN
#include <catch2/catch.hpp>
