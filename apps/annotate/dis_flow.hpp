// apps/annotate/dis_flow.hpp: optical flow with OpenCV's DIS (Kroeger et al., ECCV 2016) for users
// without a flow of their own. Built only when OpenCV (core, imgproc, video) is found; the library
// headers never see OpenCV.
#pragma once

#include <insta_dm/tensor.hpp>

namespace insta_dm::annotate {

/// Whether this build has OpenCV's DIS flow.
bool dis_flow_available();
/// The flow (2, H, W) from image a to image b (each (3, H, W) or (1, H, W) in [0, 1]), on a's
/// pixels: DIS at its "medium" preset on the grey images. std::runtime_error without OpenCV.
Tensor<float, 3> dis_flow(const Tensor<float, 3>& a, const Tensor<float, 3>& b);

}  // namespace insta_dm::annotate
