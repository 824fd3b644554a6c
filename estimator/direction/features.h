#pragma once
// From an atlas canvas to the N×N image vector that PCA-LDA sees (000 §IV-A: "the pixels
// are recast as an N²-dimensional vector").
//
// 000 classifies the registered green intensities as they are (FeatureMode::raw). The
// subject's zero-force reference image is part of the method anyway (it anchors the
// intrafinger registration), so we also offer the change relative to it:
//   ratio:       x = I / I_ref − 1   (where I_ref > 0.02; 0 elsewhere)
//   difference:  x = I − I_ref
// which removes what makes fingers differ at rest (skin tone, nail colour, texture) and
// leaves the coloration response, the thing that is common to all fingers. `gain`
// divides each image by its median ratio to the reference before that (or, in raw mode,
// by its mean), cancelling global lighting drift. docs/direction.md has the comparison.
#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <string>

namespace nf::direction {

enum class FeatureMode { raw, ratio, difference };
const char* to_string(FeatureMode);
FeatureMode parse_feature_mode(const std::string& s);  // throws nf::Error

struct FeatureSettings {
  int resolution = 50;  // N (000 §IV-B: 50 × 50)
  FeatureMode mode = FeatureMode::ratio;
  bool gain = true;

  void validate() const;  // throws nf::Error naming the field
};

// Area-averages `canvas` (CV_32F) to N×N and returns the feature vector (N², row-major,
// row 0 distal). `reference_canvas` is the subject's reference through the same warp
// (unused in raw mode).
Eigen::VectorXd features(const cv::Mat& canvas, const cv::Mat& reference_canvas, const FeatureSettings& s);

// The N×N image of a canvas (area average), as used by features().
cv::Mat resample(const cv::Mat& canvas, int resolution);

}  // namespace nf::direction
