// insta_dm/losses.hpp: the five loss terms of paper §3.3 (eqs. 19-23), one header each under
// losses/, each term as a forward that returns its value and a backward that maps an upstream
// scalar gradient to the gradient of every differentiable input. The one-entry-point objective of
// eq. 1 (objective.hpp) and the instance-wise mini-batch re-arrangement build on these.
//
//   losses/photometric.hpp        photometric_error, the per-pixel map of eq. 19 (paper or reference
//                                 form); reconstruction_loss, L_r of eq. 19: sum(E V pe) / sum(E M)
//   losses/geometric.hpp          geometric_consistency_loss, L_g of eq. 20: sum(M D^diff) / sum(M)
//   losses/smoothness.hpp         smoothness_loss, L_s of eq. 21 (paper or reference form)
//   losses/translation_prior.hpp  translation_prior_loss, L_t of eq. 22
//   losses/height.hpp             height_loss, L_h of eq. 23 (the reference's per-instance form)
//   losses/common.hpp             LossWorkspace, the masked mean, the normalisations
//   depth_inconsistency.hpp       D^diff of eqs. 15-16, the input of L_g
#pragma once

#include "depth_inconsistency.hpp"
#include "losses/common.hpp"
#include "losses/geometric.hpp"
#include "losses/height.hpp"
#include "losses/photometric.hpp"
#include "losses/smoothness.hpp"
#include "losses/translation_prior.hpp"
