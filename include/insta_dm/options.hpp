// insta_dm/options.hpp: every convention on which the paper and the authors' released code
// ("the reference") differ, in one object (docs/conventions.md, "Paper vs released code").
// Options::paper() is the default; Options::reference() reproduces the released code. Each field
// can also be set on its own. Each field names the function that reads it.
#pragma once

#include "camera.hpp"
#include "sampling.hpp"

namespace insta_dm {

enum class Preset { paper, reference };

/// Forward splat: which integer pixel a projected point lands on (forward_warp.hpp).
enum class SplatRounding {
  nearest,   ///< paper: round to the nearest pixel centre
  truncate,  ///< reference: `.long()`, so x in (-1, 0) lands in column 0
};

/// How the forward-warped image is produced (forward_warp.hpp).
enum class ForwardImageMode {
  splat,             ///< paper: splat the image values with the z-buffer winner
  inverse_resample,  ///< reference: splat depth only, inverse-warp the image with it and the
                     ///< inverse pose; valid = forward-valid * inverse-valid
};

/// Rounding of warped masks back to {0, 1} after each warp (paper eq. 15).
enum class MaskRounding {
  ceil,   ///< paper: "round up" (any coverage counts)
  round,  ///< reference: `.round()` (coverage >= 0.5 counts)
};

/// Object motion model (paper eq. 11).
enum class ObjectMotion {
  full,              ///< paper: 6-DoF per instance
  translation_only,  ///< reference: translation per instance, rotation = ego rotation
};

/// Photometric term of L_r (eq. 21).
enum class PhotometricForm {
  paper,      ///< (1 - gamma) |I - I^|_1 + gamma (1 - SSIM)
  reference,  ///< 0.85 clamp((1 - SSIM) / 2, 0, 1) + 0.15 clamp(|I - I^|, 0, 1)
};

/// The background term of the valid mask M^ (eq. 16) in instance_reconstruction.
/// The paper handles view-exiting pixels "with M^ and D^diff": a background sample out of view
/// reads depth 0, so D^diff = 1 and V = 0 there. Printed literally, eq. 16 still counts such a
/// pixel in M^, i.e. in the normalisers of L_r and L_g, and in L_g itself with D^diff = 1.
enum class BackgroundValidity {
  in_view,  ///< default: M^0 (x) = background mask where the background sample p_s is in view
            ///< ([0, W-1] x [0, H-1], as inverse_warp's valid), else 0; both presets
            ///< (whether the released code differs here was not checked against its source)
  mask,     ///< eq. 16 as printed: M^0 = the background mask, in view or not
};

/// Which pixels of the valid mask M^ (eq. 16) L_r (eq. 21) counts (losses.hpp).
/// The SSIM term at x reads the synthesized image on the 3x3 window around x, and a warp writes 0
/// where its sample falls out of view, so at a valid pixel next to an invalid one the SSIM compares
/// the target with those zeros. The paper does not say what happens there.
enum class ReconstructionSupport {
  window,  ///< default: x counts when M^ > 0 on its whole SSIM window (clipped to the image, whose
           ///< border SSIM reflects); the same as `pixel` when pe has no SSIM term (gamma = 0)
  pixel,   ///< reference: x counts when M^(x) > 0, whatever its SSIM window read
};

/// Smoothness term L_s (eq. 23).
enum class SmoothnessForm {
  paper,      ///< sum of squared edge-aware depth gradients
  reference,  ///< mean-normalised depth, L1 gradients weighted by exp(-mean |grad I|), first
              ///< row/column zeroed, mean over H*W
};

/// How h_k, the pixel height of instance k in L_h (eq. 25), is measured from its mask.
enum class PixelHeight {
  rows_spanned,   ///< default: max row - min row + 1, the number of pixel rows the mask spans (an
                  ///< object whose image is L pixels tall covers L pixel centres on average)
  max_minus_min,  ///< reference: max row - min row (one pixel less; 0 for a one-row mask)
};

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
  // Instance-wise synthesis (eq. 7-20)
  MaskRounding mask_rounding = MaskRounding::ceil;
  BackgroundValidity background_validity = BackgroundValidity::in_view;  ///< M^0 of eq. 16
  ObjectMotion object_motion = ObjectMotion::full;
  // Losses (eq. 21-25)
  PhotometricForm photometric = PhotometricForm::paper;
  double ssim_gamma = 0.8;  ///< gamma of eq. 21 (paper form only)
  ReconstructionSupport reconstruction_support = ReconstructionSupport::window;  ///< L_r's pixels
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
