// Consumer check (CMake find_package): an inverse warp with the identity pose returns the image.
// float here, double in the pkg-config consumer, so both instantiations are compiled from the
// installed headers. Exit code 0 on success.
#include <insta_dm/warp.hpp>
#include <insta_dm/parallel.hpp>  // has_openmp()

#include <cmath>
#include <cstdio>
#include <cstring>
#include <vector>

int main(int argc, char** argv) {
  using T = float;
  using insta_dm::Index;
  using insta_dm::TensorView;
  constexpr Index B = 2, C = 3, H = 6, W = 9;

  std::vector<T> image(B * C * H * W), depth(B * H * W), pose(B * 6, T(0)), K(B * 9, T(0));
  std::vector<T> warped(B * C * H * W, T(-7)), valid(B * H * W, T(-7));
  for (std::size_t i = 0; i < image.size(); ++i) image[i] = T(0.05) + T(0.1) * T(i % 17);
  for (std::size_t i = 0; i < depth.size(); ++i) depth[i] = T(1) + T(0.25) * T(i % 5);
  for (Index b = 0; b < B; ++b) {
    T* k = K.data() + 9 * b;
    k[0] = T(5.5);              // fx
    k[2] = T(0.5) * T(W - 1);   // cx
    k[4] = T(4.5);              // fy
    k[5] = T(0.5) * T(H - 1);   // cy
    k[8] = T(1);
  }

  insta_dm::InverseWarpInputs<T> in;
  in.image = TensorView<const T, 4>(image.data(), {B, C, H, W});
  in.depth = TensorView<const T, 4>(depth.data(), {B, 1, H, W});
  in.pose = TensorView<const T, 2>(pose.data(), {B, 6});
  in.K = TensorView<const T, 3>(K.data(), {B, 3, 3});
  insta_dm::InverseWarpOutputs<T> out;
  out.warped = TensorView<T, 4>(warped.data(), {B, C, H, W});
  out.valid = TensorView<T, 4>(valid.data(), {B, 1, H, W});
  insta_dm::inverse_warp(in, out);

  double max_err = 0;
  for (std::size_t i = 0; i < image.size(); ++i) {
    max_err = std::fmax(max_err, std::fabs(double(warped[i]) - double(image[i])));
  }
  // Border pixels may project one ulp outside [0, W-1]; interior pixels must be valid.
  int invalid_interior = 0;
  for (Index b = 0; b < B; ++b)
    for (Index v = 1; v + 1 < H; ++v)
      for (Index u = 1; u + 1 < W; ++u) invalid_interior += valid[(b * H + v) * W + u] != T(1);

  int expect_openmp = -1;  // --expect-openmp=0|1: check the flags reached this build
  for (int a = 1; a < argc; ++a) {
    if (std::strncmp(argv[a], "--expect-openmp=", 16) == 0) expect_openmp = argv[a][16] == '1';
  }
  const int has_openmp = insta_dm::has_openmp() ? 1 : 0;

  std::printf("cmake consumer (float): max |warped - image| = %.3g, invalid interior pixels = %d, openmp = %d\n",
              max_err, invalid_interior, has_openmp);
  if (!(max_err <= 1e-5)) return 1;
  if (invalid_interior != 0) return 2;
  if (expect_openmp >= 0 && expect_openmp != has_openmp) {
    std::printf("expected openmp = %d\n", expect_openmp);
    return 3;
  }
  return 0;
}
