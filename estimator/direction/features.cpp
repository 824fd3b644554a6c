#include "estimator/direction/features.h"

#include <algorithm>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "common/error.h"

namespace nf::direction {

const char* to_string(FeatureMode m) {
  switch (m) {
    case FeatureMode::raw:
      return "raw";
    case FeatureMode::ratio:
      return "ratio";
    case FeatureMode::difference:
      return "difference";
  }
  return "?";
}

FeatureMode parse_feature_mode(const std::string& s) {
  if (s == "raw") return FeatureMode::raw;
  if (s == "ratio") return FeatureMode::ratio;
  if (s == "difference") return FeatureMode::difference;
  throw Error("feature mode '" + s + "': expected raw, ratio or difference");
}

void FeatureSettings::validate() const {
  if (resolution < 2 || resolution > 200)
    throw Error("features.resolution = " + std::to_string(resolution) + ": expected 2..200");
}

cv::Mat resample(const cv::Mat& canvas, int resolution) {
  cv::Mat out;
  cv::resize(canvas, out, cv::Size(resolution, resolution), 0, 0, cv::INTER_AREA);
  return out;
}

namespace {

constexpr float kMinReference = 0.02f;  // below: background, no ratio

double median(std::vector<float>& v) {
  if (v.empty()) return 1.0;
  std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
  return v[v.size() / 2];
}

}  // namespace

Eigen::VectorXd features(const cv::Mat& canvas, const cv::Mat& reference_canvas, const FeatureSettings& s) {
  const int N = s.resolution;
  const cv::Mat img = resample(canvas, N);
  const bool need_ref = s.mode != FeatureMode::raw;
  cv::Mat ref;
  if (need_ref) {
    if (reference_canvas.size() != canvas.size()) throw Error("features: reference canvas size differs");
    ref = resample(reference_canvas, N);
  }
  Eigen::VectorXd x(N * N);
  double g = 1.0;
  if (s.gain) {
    std::vector<float> v;
    v.reserve(size_t(N * N));
    for (int y = 0; y < N; ++y)
      for (int c = 0; c < N; ++c) {
        const float i = img.at<float>(y, c);
        if (s.mode == FeatureMode::raw) {
          if (i > kMinReference) v.push_back(i);
        } else if (const float r = ref.at<float>(y, c); r > kMinReference) {
          v.push_back(i / r);
        }
      }
    if (s.mode == FeatureMode::raw) {
      double sum = 0;
      for (float f : v) sum += f;
      g = v.empty() ? 1.0 : sum / double(v.size());
    } else {
      g = median(v);
    }
    if (!(g > 1e-6)) g = 1.0;
  }
  for (int y = 0; y < N; ++y) {
    for (int c = 0; c < N; ++c) {
      const double i = img.at<float>(y, c) / g;
      double v = i;
      if (s.mode != FeatureMode::raw) {
        const double r = ref.at<float>(y, c);
        if (s.mode == FeatureMode::ratio) {
          v = r > kMinReference ? i / r - 1.0 : 0.0;
        } else {
          v = i - r;
        }
      }
      x[y * N + c] = v;
    }
  }
  return x;
}

}  // namespace nf::direction
