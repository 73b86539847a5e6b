// examples/train/nets.cpp: see nets.hpp.
#include "nets.hpp"

#include <stdexcept>

namespace insta_dm::train {

namespace F = torch::nn::functional;

namespace {

torch::nn::Conv2d conv(int64_t in, int64_t out, int64_t k, int64_t stride, int64_t pad, bool bias) {
  return torch::nn::Conv2d(torch::nn::Conv2dOptions(in, out, k).stride(stride).padding(pad).bias(bias));
}

/// 3x3 convolution with reflection padding (the decoder's ConvBlock / Conv3x3); replication where
/// a feature map is a single row or column (tiny inputs), which reflection cannot pad.
torch::Tensor conv3x3_reflect(torch::nn::Conv2d c, const torch::Tensor& x) {
  if (x.size(2) < 2 || x.size(3) < 2) return c->forward(F::pad(x, F::PadFuncOptions({1, 1, 1, 1}).mode(torch::kReplicate)));
  return c->forward(F::pad(x, F::PadFuncOptions({1, 1, 1, 1}).mode(torch::kReflect)));
}

void init_kaiming(torch::nn::Module& m) {
  torch::NoGradGuard ng;
  for (auto& p : m.named_parameters()) {
    const std::string& name = p.key();
    torch::Tensor& t = p.value();
    if (t.dim() == 4 && name.find("weight") != std::string::npos)
      torch::nn::init::kaiming_normal_(t, 0.0, torch::kFanOut, torch::kReLU);
    else if (name.find("bias") != std::string::npos)
      t.zero_();
  }
}

}  // namespace

torch::Tensor normalize_image(const torch::Tensor& image) { return (image - kImageMean) / kImageStd; }

namespace {
BatchNormHook& batch_norm_hook() {
  static BatchNormHook hook;
  return hook;
}
}  // namespace

void set_batch_norm_hook(BatchNormHook hook) { batch_norm_hook() = std::move(hook); }

torch::Tensor batch_norm(torch::nn::BatchNorm2d& bn, const torch::Tensor& x) {
  const BatchNormHook& hook = batch_norm_hook();
  return hook && bn->is_training() ? hook(*bn, x) : bn(x);
}

BasicBlockImpl::BasicBlockImpl(int64_t in, int64_t out, int64_t stride) {
  conv1 = register_module("conv1", conv(in, out, 3, stride, 1, false));
  bn1 = register_module("bn1", torch::nn::BatchNorm2d(out));
  conv2 = register_module("conv2", conv(out, out, 3, 1, 1, false));
  bn2 = register_module("bn2", torch::nn::BatchNorm2d(out));
  if (stride != 1 || in != out) {
    down_conv = register_module("down_conv", conv(in, out, 1, stride, 0, false));
    down_bn = register_module("down_bn", torch::nn::BatchNorm2d(out));
  }
}

torch::Tensor BasicBlockImpl::forward(const torch::Tensor& x) {
  torch::Tensor y = torch::relu(batch_norm(bn1, conv1(x)));
  y = batch_norm(bn2, conv2(y));
  const torch::Tensor skip = down_conv ? batch_norm(down_bn, down_conv(x)) : x;
  return torch::relu(y + skip);
}

ResNet18EncoderImpl::ResNet18EncoderImpl() {
  conv1 = register_module("conv1", conv(3, 64, 7, 2, 3, false));
  bn1 = register_module("bn1", torch::nn::BatchNorm2d(64));
  const auto layer = [](int64_t in, int64_t out, int64_t stride) {
    return torch::nn::Sequential(BasicBlock(in, out, stride), BasicBlock(out, out, 1));
  };
  layer1 = register_module("layer1", layer(64, 64, 1));
  layer2 = register_module("layer2", layer(64, 128, 2));
  layer3 = register_module("layer3", layer(128, 256, 2));
  layer4 = register_module("layer4", layer(256, 512, 2));
  init_kaiming(*this);
}

std::vector<torch::Tensor> ResNet18EncoderImpl::forward(const torch::Tensor& x) {
  std::vector<torch::Tensor> f;
  f.push_back(torch::relu(batch_norm(bn1, conv1(x))));
  f.push_back(layer1->forward(F::max_pool2d(f.back(), F::MaxPool2dFuncOptions(3).stride(2).padding(1))));
  f.push_back(layer2->forward(f.back()));
  f.push_back(layer3->forward(f.back()));
  f.push_back(layer4->forward(f.back()));
  return f;
}

DepthNetImpl::DepthNetImpl(std::string disparity) : activation(std::move(disparity)) {
  if (activation != "sigmoid" && activation != "softplus")
    throw std::invalid_argument("DepthNet: disparity activation must be 'sigmoid' or 'softplus', got '" + activation + "'");
  encoder = register_module("encoder", ResNet18Encoder());
  const int64_t enc[5] = {64, 64, 128, 256, 512}, dec[5] = {16, 32, 64, 128, 256};
  up0.resize(5, torch::nn::Conv2d(nullptr));
  up1.resize(5, torch::nn::Conv2d(nullptr));
  for (int i = 4; i >= 0; --i) {
    const int64_t in0 = i == 4 ? enc[4] : dec[i + 1];
    up0[static_cast<std::size_t>(i)] = register_module("up0_" + std::to_string(i), conv(in0, dec[i], 3, 1, 0, true));
    const int64_t in1 = dec[i] + (i > 0 ? enc[i - 1] : 0);
    up1[static_cast<std::size_t>(i)] = register_module("up1_" + std::to_string(i), conv(in1, dec[i], 3, 1, 0, true));
  }
  disp_conv = register_module("disp_conv", conv(dec[0], 1, 3, 1, 0, true));
}

torch::Tensor DepthNetImpl::disparity(const torch::Tensor& image) {
  const auto f = encoder->forward(normalize_image(image));
  torch::Tensor x = f[4];
  for (int i = 4; i >= 0; --i) {
    x = F::elu(conv3x3_reflect(up0[static_cast<std::size_t>(i)], x));
    const std::vector<int64_t> size = i > 0 ? std::vector<int64_t>{f[static_cast<std::size_t>(i - 1)].size(2),
                                                                    f[static_cast<std::size_t>(i - 1)].size(3)}
                                            : std::vector<int64_t>{image.size(2), image.size(3)};
    x = F::interpolate(x, F::InterpolateFuncOptions().size(size).mode(torch::kNearest));
    if (i > 0) x = torch::cat({x, f[static_cast<std::size_t>(i - 1)]}, 1);
    x = F::elu(conv3x3_reflect(up1[static_cast<std::size_t>(i)], x));
  }
  const torch::Tensor y = conv3x3_reflect(disp_conv, x);
  if (activation == "softplus") return F::softplus(y) + 0.01;
  return 10.0 * torch::sigmoid(y) + 0.01;
}

PoseNetImpl::PoseNetImpl() {
  const int64_t ch[8] = {6, 16, 32, 64, 128, 256, 256, 256};
  const int64_t k[7] = {7, 5, 3, 3, 3, 3, 3};
  for (int i = 0; i < 7; ++i)
    convs.push_back(register_module("conv" + std::to_string(i + 1), conv(ch[i], ch[i + 1], k[i], 2, (k[i] - 1) / 2, true)));
  pose_pred = register_module("pose_pred", conv(256, 6, 1, 1, 0, true));
  {
    // He initialisation (fan-in, ReLU) keeps the features O(1) through the seven layers, so that the
    // 0.01-scaled output can move at Adam's step size from the first steps (Xavier, as SfMLearner,
    // shrinks them about 2x per layer and the ego-motion then needs thousands of steps to appear).
    torch::NoGradGuard ng;
    for (auto& c : convs) {
      torch::nn::init::kaiming_normal_(c->weight, 0.0, torch::kFanIn, torch::kReLU);
      c->bias.zero_();
    }
    torch::nn::init::xavier_uniform_(pose_pred->weight);
    pose_pred->bias.zero_();
  }
}

torch::Tensor PoseNetImpl::forward(const torch::Tensor& image_a, const torch::Tensor& image_b) {
  torch::Tensor x = torch::cat({image_a, image_b}, 1);
  for (auto& c : convs) x = torch::relu(c->forward(x));
  return 0.01 * pose_pred->forward(x).mean({2, 3});
}

}  // namespace insta_dm::train
