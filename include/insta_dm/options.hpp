// insta_dm/options.hpp: every convention on which the paper and the authors' released code
// ("the reference") differ, in one object (docs/conventions.md, "Paper vs released code"); the
// enums of its fields are in modes.hpp.
// Options::paper() is the default; Options::reference() reproduces the released code. Each field
// can also be set on its own. Each field names the function that reads it.
#pragma once

#include "camera.hpp"
#include "modes.hpp"
#include "sampling.hpp"

namespace insta_dm {

/// The loss weights lambda of eq. 1.
struct LossWeights {
  double reconstruction = 1.0;  ///< lambda_r
  double geometric = 0.5;       ///< lambda_g
  double smoothness = 0.05;     ///< lambda_s
  double translation = 0.1;     ///< lambda_t
  double height = 0.001;        ///< lambda_h
};

struct Options {
  // Geometry (camera.hpp, inverse_warp.hpp, forward_warp.hpp)
  IntrinsicsConvention intrinsics = IntrinsicsConvention::exact;  ///< K^up of eq. 4
  double min_depth = 1e-3;                                        ///< Z clamp of every projection
  Padding padding = Padding::zeros;                               ///< inverse-warp sampling
  int upsample = 2;                                               ///< alpha of eq. 3 / 4
  SplatRounding splat_rounding = SplatRounding::nearest;
  ForwardImageMode forward_image = ForwardImageMode::splat;
  bool detach_forward_warp = false;  ///< reference: no gradient through the forward warp
  // Instance-wise synthesis (eq. 5-18)
  MaskRounding mask_rounding = MaskRounding::ceil;
  BackgroundValidity background_validity = BackgroundValidity::in_view;  ///< M^0 of eq. 14
  ObjectMotion object_motion = ObjectMotion::full;
  // Losses (eq. 19-23)
  PhotometricForm photometric = PhotometricForm::paper;
  double ssim_gamma = 0.8;  ///< gamma of eq. 19 (paper form only)
  ReconstructionSupport reconstruction_support = ReconstructionSupport::window;  ///< L_r's pixels
  GeometricSupport geometric_support = GeometricSupport::all;  ///< L_g's pixels
  SmoothnessForm smoothness = SmoothnessForm::paper;
  bool height_detach_mean_depth = true;  ///< L_h: 1/mean(D) treated as a constant (both do)
  PixelHeight pixel_height = PixelHeight::rows_spanned;  ///< L_h: h_k of an instance mask
  bool translation_prior_constant = true;  ///< L_t: t_p treated as a constant prior
  LossWeights weights;

  static Options paper() { return Options{}; }

  static Options reference() {
    Options o;
    o.intrinsics = IntrinsicsConvention::reference;
    o.upsample = 3;
    o.splat_rounding = SplatRounding::truncate;
    o.forward_image = ForwardImageMode::inverse_resample;
    o.detach_forward_warp = true;
    o.mask_rounding = MaskRounding::round;
    o.object_motion = ObjectMotion::translation_only;
    o.photometric = PhotometricForm::reference;
    o.reconstruction_support = ReconstructionSupport::pixel;
    o.smoothness = SmoothnessForm::reference;
    o.pixel_height = PixelHeight::max_minus_min;
    // The released code's weights: photometric 2, geometric 1, smoothness 0.1, object height 0.02;
    // it has no L_t (a motion-field cycle loss instead).
    o.weights = LossWeights{2.0, 1.0, 0.1, 0.0, 0.02};
    return o;
  }

  static Options from(Preset preset) { return preset == Preset::reference ? reference() : paper(); }
};

}  // namespace insta_dm
