// insta_dm/warp.hpp: view synthesis by warping. Inverse warping (paper eq. 2, inverse_warp.hpp)
// is here now; forward warping (eq. 3-6) joins it in forward_warp.hpp.
#pragma once

#include "inverse_warp.hpp"
