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
//
// When that fails (issue 18: no white free edge, a faint nail–skin contrast at rest, a
// low-resolution or defocused camera), two fallbacks, each saying so in `source`:
//  - guided: a shape prior (the atlas's mean nail, in finger widths about the tip and
//    axis, placed by the silhouette's pose) gives each ray an expected radius; along the
//    ray, within ±guide_band of it, the strongest step of chromaticity and of intensity
//    (each in units of its own robust spread over the finger, so neither needs a fixed
//    contrast) is the edge, taken if it stands min_edge_snr above that spread. Rays
//    without one keep the prior's point at a low weight (prior_weight), and the spline
//    is fitted as above: colour, gradient and shape together.
//  - prior: fewer than min_guided_share of the rays found an edge: the prior shape
//    itself, scaled to the finger, is the nail.
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "estimator/direction/bspline.h"
#include "estimator/direction/finger_view.h"

namespace nf::direction {

// A nail outline in finger units: the centre and radii at n equally spaced angles about
// it (θ_k = 2πk/n, counter-clockwise from +v toward +d, as the rays), lengths in finger
// widths, relative to the fingertip (centre = tip + w·(centre_u·v + centre_d·d)).
struct NailPrior {
  double centre_u = 0, centre_d = -0.575;
  std::vector<double> radii;  // empty: the built-in ellipse (0.30 × 0.40 widths)

  static NailPrior builtin(int n = 36);
  double radius(double theta) const;  // interpolated [widths]
  bool operator==(const NailPrior&) const = default;
};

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
  // Fallbacks (issue 18).
  bool prior_fallback = true;    // false: fail when the edges do not close a nail
  NailPrior prior;               // the atlas's mean nail (atlas build), else built in
  double guide_band = 0.35;      // search band about the prior's radius, relative
  double min_edge_snr = 4;       // edge step over its robust spread, at least
  double prior_weight = 0.2;     // weight of the prior's point on a ray without an edge
  double min_guided_share = 0.4; // rays with an edge for a guided contour, at least

  void validate() const;  // throws nf::Error naming the field
};

enum class NailSource { none, edges, guided, prior };
const char* to_string(NailSource s);

struct NailContour {
  bool ok = false;
  NailSource source = NailSource::none;  // which detector produced the contour
  std::string edges_failure;             // why the edge detector did not (guided, prior)
  double edge_share = 0;                 // share of rays that found an edge (last detector)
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

// The outline of a found nail in finger units (the mean of such outlines is the atlas's
// prior). `c` must be ok; n angles.
NailPrior prior_of(const NailContour& c, const FingerPose& pose, int n = 36);
// The mean of outlines (radii averaged per angle); empty input gives the built-in prior.
NailPrior mean_prior(const std::vector<NailPrior>& priors);

// Filled nail region (CV_8U, 255 inside) of `c` in an image of `size`.
cv::Mat nail_mask(const NailContour& c, cv::Size size);

}  // namespace nf::direction
