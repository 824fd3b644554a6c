#pragma once
// The nail boundary of a reference image (000 §III-B, Fig. 7a–e): Canny edges, a closed
// cubic B-spline fitted to them, the region inside it is the nail.
//
// Which edges. 000 notes that "the automatically detected boundary is noisy and rarely
// forms a smooth curve" and does not say how the nail's edges are told from the others.
// Ours: Canny runs on a chromaticity image (R/G, relative to the finger's median) when
// the frame has colour, because shading, skin creases and texture multiply all channels
// alike and vanish from it while the pink nail bed, the whitish lunula and free edge
// stay (green alone shows creases and shading edges stronger than the nail's). Rays
// from a point inside the nail take the outermost edge short of the silhouette: inside
// the nail lie the lunula's and the free edge's inner boundaries, outside it only skin.
// The spline is fitted robustly (points further than 3 robust SDs from the fit are
// dropped and it is refitted), then the centre is re-taken from the fitted region and
// the rays are cast once more.
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "estimator/direction/bspline.h"
#include "estimator/direction/finger_view.h"

namespace nf::direction {

struct NailSettings {
  double blur_px = 1.5;                    // Gaussian sigma before Canny [working px]
  double contrast_gain = 400;              // 8-bit levels per unit relative chromaticity change
  double canny_low = 15, canny_high = 40;  // Canny hysteresis thresholds (L2 gradient)
  double silhouette_margin_frac = 0.035;   // edges this close to the silhouette are ignored,
                                           // as a fraction of the finger width
  int rays = 180;
  int control_points = 20;  // K of the closed B-spline
  double smoothness = 0.5;  // second-difference penalty of the fit
  int robust_iterations = 3;

  void validate() const;  // throws nf::Error naming the field
};

struct NailContour {
  bool ok = false;
  std::string failure;
  cv::Point2d centre;              // centroid of the nail region [working px]
  ClosedBSpline curve;             // parameter t in [0, K): angle t·360°/K about the centre
                                   // of the last ray cast, counter-clockwise from +v toward +d
  std::vector<cv::Point2d> edges;  // the edge point of each ray that had one (last pass)
  int rays_used = 0;               // edge points kept by the robust fit
  double rms_px = 0;               // their distance from the curve [working px]
  double area_px = 0;
};

// `ref` must be ok. Uses its colour planes when present, its intensity otherwise.
NailContour find_nail(const FingerView& ref, const NailSettings& s = {});

// Filled nail region (CV_8U, 255 inside) of `c` in an image of `size`.
cv::Mat nail_mask(const NailContour& c, cv::Size size);

}  // namespace nf::direction
