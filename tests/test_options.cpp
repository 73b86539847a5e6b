// The paper and reference presets (insta_dm/options.hpp) select every documented difference.
#include <catch2/catch.hpp>

#include <type_traits>

#include <insta_dm/modes.hpp>  // first: it stands alone
#include <insta_dm/options.hpp>

using namespace insta_dm;

TEST_CASE("the mode enums of Options are those of modes.hpp", "[options]") {
  STATIC_REQUIRE(std::is_same<decltype(Options::intrinsics), IntrinsicsConvention>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::padding), Padding>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::splat_rounding), SplatRounding>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::forward_image), ForwardImageMode>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::mask_rounding), MaskRounding>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::background_validity), BackgroundValidity>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::object_motion), ObjectMotion>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::photometric), PhotometricForm>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::reconstruction_support), ReconstructionSupport>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::geometric_support), GeometricSupport>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::smoothness), SmoothnessForm>::value);
  STATIC_REQUIRE(std::is_same<decltype(Options::pixel_height), PixelHeight>::value);
  CHECK(Options::from(Preset::reference).padding == Padding::zeros);
}

TEST_CASE("paper preset is the default and follows the paper", "[options][convention]") {
  const Options p = Options::from(Preset::paper);
  CHECK(p.intrinsics == IntrinsicsConvention::exact);
  CHECK(p.upsample == 2);
  CHECK(p.splat_rounding == SplatRounding::nearest);
  CHECK(p.forward_image == ForwardImageMode::splat);
  CHECK_FALSE(p.detach_forward_warp);
  CHECK(p.mask_rounding == MaskRounding::ceil);
  CHECK(p.object_motion == ObjectMotion::full);
  CHECK(p.photometric == PhotometricForm::paper);
  CHECK(p.ssim_gamma == 0.8);
  CHECK(p.smoothness == SmoothnessForm::paper);
  CHECK(p.reconstruction_support == ReconstructionSupport::window);
  CHECK(p.geometric_support == GeometricSupport::all);
  CHECK(p.pixel_height == PixelHeight::rows_spanned);
  CHECK(p.min_depth == 1e-3);
  CHECK(p.weights.reconstruction == 1.0);
  CHECK(p.weights.geometric == 0.5);
  CHECK(p.weights.smoothness == 0.05);
  CHECK(p.weights.translation == 0.1);
  CHECK(p.weights.height == 0.001);
  const Options d;
  CHECK(d.upsample == p.upsample);
  CHECK(d.intrinsics == p.intrinsics);
}

TEST_CASE("reference preset reproduces the released code's choices", "[options][convention]") {
  const Options r = Options::from(Preset::reference);
  CHECK(r.intrinsics == IntrinsicsConvention::reference);
  CHECK(r.upsample == 3);
  CHECK(r.splat_rounding == SplatRounding::truncate);
  CHECK(r.forward_image == ForwardImageMode::inverse_resample);
  CHECK(r.detach_forward_warp);
  CHECK(r.mask_rounding == MaskRounding::round);
  CHECK(r.object_motion == ObjectMotion::translation_only);
  CHECK(r.photometric == PhotometricForm::reference);
  CHECK(r.smoothness == SmoothnessForm::reference);
  CHECK(r.reconstruction_support == ReconstructionSupport::pixel);
  CHECK(r.geometric_support == GeometricSupport::all);  // an extension: both presets leave it off
  CHECK(r.pixel_height == PixelHeight::max_minus_min);
  CHECK(r.weights.reconstruction == 2.0);
  CHECK(r.weights.geometric == 1.0);
  CHECK(r.weights.smoothness == 0.1);
  CHECK(r.weights.translation == 0.0);
  CHECK(r.weights.height == 0.02);
  CHECK(r.min_depth == 1e-3);  // the same clamp in both
}
