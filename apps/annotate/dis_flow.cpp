// apps/annotate/dis_flow.cpp: see dis_flow.hpp.
#include "dis_flow.hpp"

#include <stdexcept>

#ifdef INSTA_DM_HAVE_OPENCV
#include <opencv2/core.hpp>
#include <opencv2/video/tracking.hpp>
#endif

namespace insta_dm::annotate {

#ifdef INSTA_DM_HAVE_OPENCV
namespace {
cv::Mat grey(const Tensor<float, 3>& img) {
  const Index C = img.shape()[0], H = img.shape()[1], W = img.shape()[2];
  cv::Mat m(static_cast<int>(H), static_cast<int>(W), CV_8UC1);
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const float v = C >= 3 ? 0.299f * img(0, y, x) + 0.587f * img(1, y, x) + 0.114f * img(2, y, x) : img(0, y, x);
      m.at<unsigned char>(static_cast<int>(y), static_cast<int>(x)) = cv::saturate_cast<unsigned char>(255.0f * v + 0.5f);
    }
  return m;
}
}  // namespace

bool dis_flow_available() { return true; }

Tensor<float, 3> dis_flow(const Tensor<float, 3>& a, const Tensor<float, 3>& b) {
  if (a.shape() != b.shape()) throw std::invalid_argument("dis_flow: images of different sizes");
  const Index H = a.shape()[1], W = a.shape()[2];
  cv::Ptr<cv::DISOpticalFlow> dis = cv::DISOpticalFlow::create(cv::DISOpticalFlow::PRESET_MEDIUM);
  cv::Mat flow;
  dis->calc(grey(a), grey(b), flow);
  Tensor<float, 3> out({2, H, W});
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const cv::Vec2f v = flow.at<cv::Vec2f>(static_cast<int>(y), static_cast<int>(x));
      out(0, y, x) = v[0];
      out(1, y, x) = v[1];
    }
  return out;
}
#else
bool dis_flow_available() { return false; }
Tensor<float, 3> dis_flow(const Tensor<float, 3>&, const Tensor<float, 3>&) {
  throw std::runtime_error("this build has no OpenCV: give the flows as .flo files (--flow-f, --flow-b)");
}
#endif

}  // namespace insta_dm::annotate
