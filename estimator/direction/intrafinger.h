#pragma once
// Intrafinger registration (000 §III-A): every image of one finger is mapped onto that
// finger's zero-force reference image by a plane transform x_ref ~ H x (000: a homography).
//
//   1. Harris corners (000 step 1), on a locally contrast-normalised band-pass of the
//      intensity (texture: coloration changes are smooth and drop out);
//   2. pairs by normalised cross-correlation of the windows around them, kept only when
//      each is the other's best match (step 2: "only points that correlate most strongly
//      with each other are paired");
//   3. a transform fitted robustly with RANSAC, then by least squares on its inliers
//      (step 3; cv::findHomography for 000's homography).
//
// Where we add to 000:
//  - its reference images were "taken with a standard orientation" and its frames stayed
//    close to it. Ours are put down anew for every recording (±15°, ±15 % of the width),
//    which square correlation windows do not survive. So a coarse similarity from the two
//    silhouettes (tip, axis, width: FingerPose) is applied first; the result composes both.
//  - the phantom's (and skin's) texture gives corners that are not found again in a frame
//    whose nail has whitened, so corner-to-corner pairing loses most pairs. Corners are
//    detected in the reference; each is paired with the correlation peak within
//    search_px in the aligned frame, and kept when the frame's window there, correlated
//    back over the reference, peaks at the corner again (mutual best match).
//  - the fitted model is a choice: 000's homography, or the 4-parameter similarity (the
//    default: on the phantom, whose poses are similarities, the homography's four extra
//    parameters fitted to ~30 pairs over part of the finger extrapolate worse than the
//    silhouette alone; docs/direction.md has the figures).
//
// No single cue is load-bearing (issue 18). A finger with little texture (smooth or dark
// skin, defocus, a low-resolution webcam) gives few corners or few correlated pairs. Then:
//  - intensity: the coarsely aligned frame is refined by ECC (enhanced correlation
//    coefficient, OpenCV's findTransformECC; a Euclidean motion, the scale being the
//    silhouettes') on the smoothed intensity inside the finger. It uses the whole
//    finger's shading, outline and nail, not its texture. Accepted when it converges, its
//    correlation is at least ecc_min_correlation and it moves no point of the finger more
//    than ecc_max_shift_px from the silhouette alignment;
//  - contour: otherwise the silhouette similarity alone (the finger's outline: tip, axis,
//    width; 002's scaled rigid-body registration), the cue that never needs texture.
// Each result says which path it took (`path`) and why the corners were not used.

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "estimator/direction/finger_view.h"

namespace nf::direction {

// The transform fitted to the pairs (after the coarse similarity).
enum class IntrafingerModel { homography, affine, similarity };

// Which cue registered a frame.
enum class RegistrationPath { none, corners, intensity, contour };
inline constexpr int kRegistrationPaths = 4;
const char* to_string(RegistrationPath p);

struct IntrafingerSettings {
  IntrafingerModel model = IntrafingerModel::similarity;  // 000: homography (see docs/direction.md)
  int max_features = 120;                                 // Harris corners of the reference
  double quality = 0.001;                                 // corner strength relative to the strongest
  double min_distance_px = 6;                             // between corners [working px]
  int block_size = 5;                                     // Harris structure-tensor window [px]
  double harris_k = 0.04;
  double edge_margin_px = 6;     // corners this close to the silhouette are ignored [px]
  int window_px = 11;            // correlation window side (odd) [px]
  double search_px = 4;          // match radius after the coarse alignment [px]
  double min_correlation = 0.7;  // NCC of a pair, at least
  double ransac_px = 1.0;        // RANSAC inlier threshold [px]
  int min_inliers = 12;
  double max_perspective = 2e-3;  // |h31|, |h32| of a plausible homography [1/px]
  // Fallbacks when the corners cannot register a frame (false: fail, as before issue 18).
  bool fallbacks = true;
  double ecc_min_correlation = 0.5;  // ECC correlation coefficient, at least (a sanity bound)
  double ecc_max_shift_px = 6;       // ECC's correction of the silhouette alignment, at most [px]

  void validate() const;  // throws nf::Error naming the field
};

struct IntrafingerResult {
  bool ok = false;
  std::string failure;                      // why not, when !ok
  cv::Matx33d H = cv::Matx33d::eye();       // frame working px -> reference working px
  cv::Matx33d coarse = cv::Matx33d::eye();  // the silhouette similarity alone
  int features = 0;                         // Harris corners of the reference
  int pairs = 0;                            // mutual-best correlated pairs
  int inliers = 0;                          // RANSAC inliers
  double rms_px = 0;                        // inlier reprojection error [working px]
  RegistrationPath path = RegistrationPath::none;  // the cue that registered the frame
  std::string corner_failure;  // why the corners did not (path intensity or contour)
  double ecc_correlation = 0;  // ECC's correlation coefficient, when tried
};

// Holds one reference image's corners and windows. run() is const and thread-safe.
class IntrafingerRegistrar {
 public:
  IntrafingerRegistrar() = default;
  // `reference` must be ok (FingerViewer::prepare succeeded).
  IntrafingerRegistrar(const FingerView& reference, const IntrafingerSettings& s = {});
  IntrafingerResult run(const FingerView& frame) const;
  const std::vector<cv::Point2f>& reference_corners() const { return ref_pts_; }

 private:
  IntrafingerResult corners_path(const cv::Mat& warped, const cv::Mat& warped_mask) const;
  // ECC refinement E (reference px -> reference px) of the coarsely aligned frame.
  bool ecc(const cv::Mat& warped, const cv::Mat& warped_mask, const cv::Mat& frame_valid, cv::Matx33d& E,
           double& rho, std::string& why) const;

  IntrafingerSettings s_;
  FingerPose ref_pose_;
  cv::Mat ref_texture_;
  std::vector<cv::Point2f> ref_pts_;
  cv::Mat ref_windows_;          // normalised window of each corner, one per row
  std::vector<bool> ref_ok_;     // the corner's window is whole and not flat
  cv::Mat ref_sum_, ref_sqsum_;  // integral images of ref_texture_
  cv::Mat ref_smooth_;           // smoothed intensity, for ECC
  cv::Mat ref_mask_;             // the reference's finger, eroded (ECC's template mask)
  cv::Rect ref_box_;             // its bounding box, padded
};

// The similarity that takes pose `from` onto pose `to` (tip onto tip, axis onto axis,
// width onto width), as a 3×3 matrix.
cv::Matx33d pose_similarity(const FingerPose& from, const FingerPose& to);

}  // namespace nf::direction
