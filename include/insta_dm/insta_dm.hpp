// insta_dm/insta_dm.hpp: the whole library.
//
// insta_dm: the geometry and losses of "Instance-wise Depth and Motion Learning from Monocular
// Videos" (Lee, Im, Lin, Kweon) as header-only C++17 with analytic derivatives.
//
// User-settable macros (define before the first include):
//   INSTA_DM_NO_OPENMP   run every pixel loop serially even when compiled with -fopenmp.
//
// Conventions (layouts, poses, pixel grid, presets, derivatives, errors): docs/conventions.md.
#pragma once

#include "camera.hpp"
#include "instance_batch.hpp"
#include "instance_synthesis.hpp"
#include "io/flo.hpp"
#include "io/mots.hpp"
#include "io/npy.hpp"
#include "losses.hpp"
#include "masks.hpp"
#include "objective.hpp"
#include "options.hpp"
#include "parallel.hpp"
#include "reprojection.hpp"
#include "sampling.hpp"
#include "se3.hpp"
#include "ssim.hpp"
#include "synthetic/render.hpp"
#include "tensor.hpp"
#include "tracking/mots_metrics.hpp"
#include "tracking/tracker.hpp"
#include "warp.hpp"
// Not included (they need libpng and libjpeg at link time, see io/image.hpp): io/image.hpp,
// io/kitti_vis.hpp, synthetic/dataset.hpp.
