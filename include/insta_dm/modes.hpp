// insta_dm/modes.hpp: every enum that selects a mode of the kernel layer, in one place: the
// sampling padding and the choices on which the paper and the released code differ (the fields of
// Options, options.hpp; docs/conventions.md, "Paper vs released code"). Each names the function
// that reads it.
#pragma once

namespace insta_dm {

/// How a principal point moves when an image is resized by s (or depth upsampled by alpha, eq. 4;
/// camera.hpp).
enum class IntrinsicsConvention {
  exact,      ///< centre-aligned pixels: c' = s c + (s - 1) / 2 (pixel i covers [i - 1/2, i + 1/2])
  reference,  ///< the released code: c' = s c, (s - 1)/2 px off in the new grid (1/3 of an
              ///< original pixel at s = 3)
};

/// What bilinear sampling reads outside [0, W-1] x [0, H-1]: 0, or the clamped coordinate's value
/// (sampling.hpp, which says what each passes as gradient).
enum class Padding { zeros, border };

/// Which of the two preset Options (options.hpp) Options::from builds.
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

/// Rounding of warped masks back to {0, 1} after each warp (paper eq. 13).
enum class MaskRounding {
  ceil,   ///< paper: "round up" (any coverage counts)
  round,  ///< reference: `.round()` (coverage >= 0.5 counts)
};

/// Object motion model (paper eq. 9).
enum class ObjectMotion {
  full,              ///< paper: 6-DoF per instance
  translation_only,  ///< reference: translation per instance, rotation = ego rotation
};

/// Photometric term of L_r (eq. 19).
enum class PhotometricForm {
  paper,      ///< (1 - gamma) |I - I^|_1 + gamma (1 - SSIM)
  reference,  ///< 0.85 clamp((1 - SSIM) / 2, 0, 1) + 0.15 clamp(|I - I^|, 0, 1)
};

/// The background term of the valid mask M^ (eq. 14) in instance_reconstruction.
/// The paper handles view-exiting pixels "with M^ and D^diff": a background sample out of view
/// reads depth 0, so D^diff = 1 and V = 0 there. Printed literally, eq. 14 still counts such a
/// pixel in M^, i.e. in the normalisers of L_r and L_g, and in L_g itself with D^diff = 1.
enum class BackgroundValidity {
  in_view,  ///< default: M^0 (x) = background mask where the background sample p_s is in view
            ///< ([0, W-1] x [0, H-1], as inverse_warp's valid), else 0; both presets
            ///< (whether the released code differs here was not checked against its source)
  mask,     ///< eq. 14 as printed: M^0 = the background mask, in view or not
};

/// Which pixels of the valid mask M^ (eq. 14) L_r (eq. 19) counts (losses.hpp).
/// The SSIM term at x reads the synthesized image on the 3x3 window around x, and a warp writes 0
/// where its sample falls out of view, so at a valid pixel next to an invalid one the SSIM compares
/// the target with those zeros. The paper does not say what happens there.
enum class ReconstructionSupport {
  window,  ///< default: x counts when M^ > 0 on its whole SSIM window (clipped to the image, whose
           ///< border SSIM reflects); the same as `pixel` when pe has no SSIM term (gamma = 0)
  pixel,   ///< reference: x counts when M^(x) > 0, whatever its SSIM window read
};

/// Which pixels of the valid mask M^ (eq. 14) L_g (eq. 20) counts. Not a difference of the released
/// code: an extension, because on objects whose motion is under-estimated the normalised D^diff
/// (eq. 15-16) falls as the object is placed farther (docs/experiments.md, "why L_g places objects
/// far on this data").
enum class GeometricSupport {
  all,         ///< default (paper, both presets): every pixel of M^
  background,  ///< only the background pixels, M^ M^0 (M^0 of eq. 5); V (eq. 18) is unchanged
};

/// Smoothness term L_s (eq. 21).
enum class SmoothnessForm {
  paper,      ///< sum of squared edge-aware depth gradients
  reference,  ///< mean-normalised depth, L1 gradients weighted by exp(-mean |grad I|), first
              ///< row/column zeroed, mean over H*W
};

/// How h_k, the pixel height of instance k in L_h (eq. 23), is measured from its mask.
enum class PixelHeight {
  rows_spanned,   ///< default: max row - min row + 1, the number of pixel rows the mask spans (an
                  ///< object whose image is L pixels tall covers L pixel centres on average)
  max_minus_min,  ///< reference: max row - min row (one pixel less; 0 for a one-row mask)
};

}  // namespace insta_dm
