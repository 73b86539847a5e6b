// examples/train/ops.cpp: see ops.hpp.
#include "ops.hpp"

#include <insta_dm/inverse_warp.hpp>
#include <insta_dm/masks.hpp>
#include <insta_dm/se3.hpp>

#include "views.hpp"

namespace insta_dm::train {

using torch::Tensor;
using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

namespace {

/// The inverse motion of each row of (M, 6) poses (insta_dm::pose_inverse, in double).
struct PoseInverseFn : torch::autograd::Function<PoseInverseFn> {
  static variable_list forward(AutogradContext* ctx, Tensor pose) {
    TORCH_CHECK(pose.dim() == 2 && pose.size(1) == 6, "pose_inverse: expected poses (M, 6), got ", pose.sizes());
    const Tensor p = pose.to(torch::kFloat64).contiguous();
    const int64_t M = p.size(0);
    Tensor inv = torch::empty({M, 6}, torch::kFloat64), jac = torch::empty({M, 6, 6}, torch::kFloat64);
    const double* in = p.data_ptr<double>();
    double* out = inv.data_ptr<double>();
    double* J = jac.data_ptr<double>();
    for (int64_t m = 0; m < M; ++m) {
      Eigen::Matrix<double, 6, 6> Jm;
      const Vector6<double> xi = Eigen::Map<const Vector6<double>>(in + 6 * m);
      Eigen::Map<Vector6<double>>(out + 6 * m) = insta_dm::pose_inverse<double>(xi, Jm);
      Eigen::Map<Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>(J + 36 * m) = Jm;
    }
    ctx->save_for_backward({jac});
    return {inv.to(pose.scalar_type())};
  }

  static variable_list backward(AutogradContext* ctx, variable_list g) {
    const Tensor jac = ctx->get_saved_variables()[0];  // (M, 6, 6): d inverse / d pose
    const Tensor gi = g[0].to(torch::kFloat64).unsqueeze(1);  // (M, 1, 6)
    return {torch::bmm(gi, jac).squeeze(1).to(g[0].scalar_type())};
  }
};

}  // namespace

// ------------------------------------------------------------------------------------------------

Tensor background_mask(const Tensor& masks_1, const Tensor& masks_2) {
  torch::NoGradGuard ng;
  const Tensor a = prep(masks_1.detach()), b = prep(masks_2.detach());
  Tensor bg = torch::empty({a.size(0), 1, a.size(2), a.size(3)});
  insta_dm::background_mask<float>(cview<4>(a), cview<4>(b), view<4>(bg));
  return bg;
}

Tensor inverse_warp_image(const Options& options, const Tensor& image, const Tensor& depth, const Tensor& pose_ts,
                          const Tensor& K) {
  torch::NoGradGuard ng;
  const Tensor i = prep(image.detach()), d = prep(depth.detach()), p = prep(pose_ts.detach()), k = prep(K.detach());
  Tensor out = torch::empty_like(i);
  insta_dm::inverse_warp<float>({cview<4>(i), cview<4>(d), cview<2>(p), cview<3>(k), {}}, {view<4>(out), {}, {}, {}},
                                options);
  return out;
}

Tensor pose_inverse(const Tensor& pose) { return PoseInverseFn::apply(pose)[0]; }

Tensor pose_compose(const Tensor& bc, const Tensor& ab) {
  TORCH_CHECK(bc.dim() == 2 && bc.size(1) == 6 && ab.sizes() == bc.sizes(),
              "pose_compose: expected two (M, 6) pose tensors of the same shape, got ", bc.sizes(), " and ", ab.sizes());
  const Tensor a = bc.detach().to(torch::kFloat64).contiguous(), b = ab.detach().to(torch::kFloat64).contiguous();
  Tensor out = torch::empty_like(a);
  for (int64_t m = 0; m < a.size(0); ++m)
    Eigen::Map<Vector6<double>>(out.data_ptr<double>() + 6 * m) = insta_dm::pose_compose<double>(
        Eigen::Map<const Vector6<double>>(a.data_ptr<double>() + 6 * m), Eigen::Map<const Vector6<double>>(b.data_ptr<double>() + 6 * m));
  return out.to(bc.scalar_type());
}

}  // namespace insta_dm::train
