// insta_dm/warp.hpp: view synthesis by warping. Inverse warping (paper eq. 2, inverse_warp.hpp)
// and forward warping (eq. 3-4, forward_warp.hpp).
#pragma once

#include "forward_warp.hpp"
#include "inverse_warp.hpp"
