// examples/train/nets.hpp: the three networks of the method (paper §3.1, §4.1), in LibTorch.
//
// DepthNet: DispResNet-style encoder-decoder. A ResNet-18 encoder (written here; no pretrained
//   weights can be downloaded, so it trains from scratch), a decoder with skip connections
//   (the Monodepth2 / SC-SfMLearner DispResNet layout: 3x3 conv + ELU, nearest upsampling to the
//   skip's size, concatenation, 3x3 conv + ELU), one output at the input resolution (single-scale
//   training), disparity = 10 sigmoid + 0.01 (or softplus + 0.01), depth = 1 / disparity.
// PoseNet: seven stride-2 convolutions (16, 32, 64, 128, 256, 256, 256 channels, kernels 7, 5, 3,
//   ...), a 1x1 convolution to 6 channels, the spatial mean, times 0.01: [tx, ty, tz, rx, ry, rz].
//   Ego-PoseNet and Obj-PoseNet are two instances (separate weights). PoseNet(I_a, I_b) regresses
//   P_{a->b}, the motion that maps points of camera a into camera b (docs/conventions.md, "Poses").
// DepthNet takes images in [0, 1] and normalises them ((x - 0.45) / 0.225) itself. PoseNet takes
// normalised images multiplied by their masks (so that masked-out pixels read 0, the mean grey, as
// in the released code, which masks normalised images).
#pragma once

#include <functional>
#include <string>
#include <vector>

#include <torch/torch.h>

namespace insta_dm::train {

struct BasicBlockImpl : torch::nn::Module {
  BasicBlockImpl(int64_t in, int64_t out, int64_t stride);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Conv2d conv1{nullptr}, conv2{nullptr}, down_conv{nullptr};
  torch::nn::BatchNorm2d bn1{nullptr}, bn2{nullptr}, down_bn{nullptr};
};
TORCH_MODULE(BasicBlock);

struct ResNet18EncoderImpl : torch::nn::Module {
  ResNet18EncoderImpl();
  /// Features at 1/2 (64), 1/4 (64), 1/8 (128), 1/16 (256), 1/32 (512) of the input size.
  std::vector<torch::Tensor> forward(const torch::Tensor& x);
  torch::nn::Conv2d conv1{nullptr};
  torch::nn::BatchNorm2d bn1{nullptr};
  torch::nn::Sequential layer1{nullptr}, layer2{nullptr}, layer3{nullptr}, layer4{nullptr};
};
TORCH_MODULE(ResNet18Encoder);

struct DepthNetImpl : torch::nn::Module {
  explicit DepthNetImpl(std::string disparity = "sigmoid");
  /// Images (B, 3, H, W) in [0, 1] -> disparity (B, 1, H, W).
  torch::Tensor disparity(const torch::Tensor& image);
  /// Images -> depth = 1 / disparity.
  torch::Tensor forward(const torch::Tensor& image) { return 1.0 / disparity(image); }
  ResNet18Encoder encoder{nullptr};
  std::vector<torch::nn::Conv2d> up0, up1;  // per level i = 4..0 (index i)
  torch::nn::Conv2d disp_conv{nullptr};
  std::string activation;
};
TORCH_MODULE(DepthNet);

struct PoseNetImpl : torch::nn::Module {
  PoseNetImpl();
  /// (B, 3, H, W) x 2, normalised and masked -> P_{a->b} (B, 6) = [tx, ty, tz, rx, ry, rz].
  torch::Tensor forward(const torch::Tensor& image_a, const torch::Tensor& image_b);
  std::vector<torch::nn::Conv2d> convs;
  torch::nn::Conv2d pose_pred{nullptr};
};
TORCH_MODULE(PoseNet);

/// The BatchNorm layers of the networks (the DepthNet's encoder) in training mode call this hook
/// instead of their own forward while one is installed: data-parallel training's synchronised
/// BatchNorm (apps/train/distributed.hpp). None is installed by default; empty removes it.
using BatchNormHook = std::function<torch::Tensor(torch::nn::BatchNorm2dImpl&, const torch::Tensor&)>;
void set_batch_norm_hook(BatchNormHook hook);
/// bn(x), or the hook's result (see set_batch_norm_hook).
torch::Tensor batch_norm(torch::nn::BatchNorm2d& bn, const torch::Tensor& x);

/// The input normalisation of every network: (x - kImageMean) / kImageStd.
inline constexpr double kImageMean = 0.45, kImageStd = 0.225;
torch::Tensor normalize_image(const torch::Tensor& image);

}  // namespace insta_dm::train
