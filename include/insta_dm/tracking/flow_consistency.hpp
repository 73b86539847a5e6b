// insta_dm/tracking/flow_consistency.hpp: the bidirectional flow consistency test of UnFlow
// (Meister, Hur, Roth, "UnFlow: Unsupervised Learning of Optical Flow with a Bidirectional Census
// Loss", AAAI 2018, eq. 2), which the paper's auto-annotation (§4.2) uses to leave occluded and
// disoccluded pixels out of the IoU between carried masks.
//
// A pixel p of frame a, with forward flow f_ab(p) and the backward flow sampled where it lands,
// f_ba(p + f_ab(p)) (bilinear), is consistent when
//   |f_ab + f_ba(warped)|^2 < alpha_1 (|f_ab|^2 + |f_ba(warped)|^2) + alpha_2
// with UnFlow's alpha_1 = 0.01, alpha_2 = 0.5, and p + f_ab(p) lands inside [0, W-1] x [0, H-1].
// Flows are planar (2, H, W): channel 0 = u (right), 1 = v (down), pixel centres at integers
// (docs/conventions.md, docs/dataset_layout.md "Flow").
#pragma once

#include <algorithm>
#include <string>

#include "../detail/check.hpp"
#include "../tensor.hpp"

namespace insta_dm::tracking {

/// UnFlow's constants (eq. 2 of UnFlow).
struct FlowConsistencyOptions {
  double alpha1 = 0.01;
  double alpha2 = 0.5;
};

namespace detail {
inline void check_flow(const char* fn, const char* name, const Tensor<float, 3>& f, Index H, Index W) {
  if (f.shape()[0] != 2 || f.shape()[1] != H || f.shape()[2] != W || H < 1 || W < 1)
    insta_dm::detail::fail(fn, std::string("argument '") + name + "' must have shape (2, " + std::to_string(H) + ", " +
                                   std::to_string(W) + ") with H, W >= 1, got " + shape_string(f.shape()));
}
}  // namespace detail

/// (H, W) 1 where pixel p of frame a is consistent (see the file comment), 0 where it is occluded,
/// disoccluded or leaves the image. flow_ab (2, H, W) on a's pixels, flow_ba (2, H, W) on b's.
inline Tensor<float, 2> flow_consistency(const Tensor<float, 3>& flow_ab, const Tensor<float, 3>& flow_ba,
                                         const FlowConsistencyOptions& options = {}) {
  constexpr const char* fn = "flow_consistency";
  const Index H = flow_ab.shape()[1], W = flow_ab.shape()[2];
  detail::check_flow(fn, "flow_ab", flow_ab, H, W);
  detail::check_flow(fn, "flow_ba", flow_ba, H, W);
  if (!(options.alpha1 >= 0) || !(options.alpha2 >= 0))
    insta_dm::detail::fail(fn, "options alpha1, alpha2 must be >= 0, got " + std::to_string(options.alpha1) + ", " +
                                   std::to_string(options.alpha2));
  Tensor<float, 2> m({H, W});
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const double u = flow_ab(0, y, x), v = flow_ab(1, y, x);
      const double qx = double(x) + u, qy = double(y) + v;
      if (!(qx >= 0 && qx <= double(W - 1) && qy >= 0 && qy <= double(H - 1))) continue;
      const Index x0 = std::min<Index>(static_cast<Index>(qx), std::max<Index>(W - 2, 0));
      const Index y0 = std::min<Index>(static_cast<Index>(qy), std::max<Index>(H - 2, 0));
      const Index x1 = std::min<Index>(x0 + 1, W - 1), y1 = std::min<Index>(y0 + 1, H - 1);
      const double ax = qx - double(x0), ay = qy - double(y0);
      double b[2];
      for (int c = 0; c < 2; ++c)
        b[c] = (1 - ay) * ((1 - ax) * flow_ba(c, y0, x0) + ax * flow_ba(c, y0, x1)) +
               ay * ((1 - ax) * flow_ba(c, y1, x0) + ax * flow_ba(c, y1, x1));
      const double dx = u + b[0], dy = v + b[1];
      const double lhs = dx * dx + dy * dy;
      const double rhs = options.alpha1 * (u * u + v * v + b[0] * b[0] + b[1] * b[1]) + options.alpha2;
      if (lhs < rhs) m(y, x) = 1.0f;
    }
  return m;
}

}  // namespace insta_dm::tracking
