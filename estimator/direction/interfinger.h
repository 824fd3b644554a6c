#pragma once
// Interfinger registration (000 §III-B): the reference image of a finger is warped onto
// the atlas (atlas_shape.h) by an elastic sheet pinned at two boundaries: the nail
// contour (nail_contour.h) onto the disk's circle, and the skin's outline onto the
// atlas's outline (the ring's upper arc and the trapezoid's sides and proximal base).
//
// The skin's outline in the image: rays from the nail's centre to the silhouette, cut
// across the finger at `trapezoid_height / nail_radius` times the nail's proximal extent
// below its centre (where the atlas's proximal base lies). Boundary points correspond by
// arc length between anchors: on the nail, the four points on the finger's axes through
// its centre (distal, lateral ×2, proximal) go to the circle's top, sides and bottom; on
// the outline, the two lateral points level with the nail's centre, the distal point and
// the two ends of the cut go to the ring's sides, its top and the trapezoid's corners.
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "estimator/direction/atlas_shape.h"
#include "estimator/direction/finger_view.h"
#include "estimator/direction/nail_contour.h"

namespace nf::direction {

struct SubjectWarp {
  bool ok = false;
  std::string failure;
  NailContour nail;
  std::vector<cv::Point2d> outline;  // the skin's outer outline in the image, closed
  double cut_depth_px = 0;           // proximal cut below the nail's centre [working px]
  bool cut_clipped = false;          // the cut reached the image border at some ray
  cv::Mat map;                       // CV_32FC2 canvas -> reference working px ((−1,−1) outside)
  int folds = 0;                     // domain pixels where the map folds over (Jacobian <= 0)
};

// Builds the warp of one finger from its (zero-force) reference view.
SubjectWarp build_subject_warp(const FingerView& ref, const AtlasShape& shape, const NailSettings& nail = {});

// The baseline without interfinger registration: a similarity that puts the fingertip at
// the top of the ring and scales the finger's width to the ring's diameter (the scaled
// rigid-body registration of 002, applied to the atlas). Same layout as SubjectWarp::map.
cv::Mat similarity_map(const FingerPose& pose, const AtlasShape& shape);

// Composes a canvas map (canvas -> reference px) with the homography `H` (frame px ->
// reference px): the result maps canvas -> frame px. Pixels outside stay (−1, −1).
cv::Mat compose(const cv::Mat& map, const cv::Matx33d& H);

// Samples `image` (CV_32F or CV_8U) through `map` onto the canvas; 0 outside the domain
// and outside the image.
cv::Mat sample(const cv::Mat& image, const cv::Mat& map, int interpolation);

// Dice coefficient 2|A∩B| / (|A|+|B|) of two CV_8U masks (non-zero = in).
double dice(const cv::Mat& a, const cv::Mat& b);

}  // namespace nf::direction
