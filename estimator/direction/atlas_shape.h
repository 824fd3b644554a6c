#pragma once
// The atlas of the back of the fingertip (000 §III-B, Fig. 7f) and the elastic sheet that
// warps a finger onto it.
//
// Shape, in atlas pixels, distal end up: the nail is a disk of radius 70; the surrounding
// skin is a ring (radii 70–80) and an isosceles trapezoid whose 160-pixel base lies on the
// disk's horizontal diameter and whose 200-pixel base lies trapezoid_height below it, less
// the disk. 000 does not give the trapezoid's height; we take 100, which keeps the
// proximal skin band (between the nail's base and the cut across the finger) as deep as
// the ring is wide at the sides, 30 px. The canvas is 200 × 180 atlas pixels drawn at
// `scale` canvas pixels per atlas pixel; the registered image is the canvas area-
// averaged to N × N (000 §IV-B: 50 × 50).
//
// Elastic model: 000 warps "both the fingernail and surrounding skin regions as elastic
// sheets ... by an external force field applied to the boundaries" ([8], [21]) without
// fixing the model. We use the membrane (harmonic) model: the source position s(p) of every
// atlas pixel p solves Laplace's equation Δs = 0 inside the disk and inside the skin, with
// s given on the disk's circle (the nail contour) and on the outer outline (silhouette and
// the proximal cut). Harmonic maps onto a convex nail are one-to-one (Radó–Kneser–Choquet),
// and the system matrix depends only on the atlas, so it is factorised once and each
// finger costs two sparse back-substitutions.
#include <memory>
#include <opencv2/core.hpp>
#include <vector>

namespace nf::direction {

struct AtlasShape {
  double nail_radius = 70;        // [atlas px]
  double ring_outer = 80;         // [atlas px]
  double trapezoid_top = 160;     // base on the disk's diameter [atlas px]
  double trapezoid_bottom = 200;  // proximal base [atlas px]
  double trapezoid_height = 100;  // [atlas px]
  double scale = 0.5;             // canvas px per atlas px

  void validate() const;  // throws nf::Error naming the field
  bool operator==(const AtlasShape&) const = default;

  cv::Size canvas() const;     // canvas size [canvas px]
  cv::Point2d centre() const;  // disk centre [atlas px]
  // Atlas position [atlas px] of canvas pixel (col, row) (pixel centres at +0.5).
  cv::Point2d atlas_of(int col, int row) const { return {(col + 0.5) / scale, (row + 0.5) / scale}; }
  bool in_nail(cv::Point2d a) const;
  bool in_skin(cv::Point2d a) const;
  bool in_domain(cv::Point2d a) const { return in_nail(a) || in_skin(a); }
  // Distance from the centre to the outer outline along the ray at `theta` [rad],
  // counter-clockwise from +x (atlas right) toward the distal end (atlas up).
  double outer_radius(double theta) const;
  cv::Mat nail_mask() const;    // CV_8U canvas mask of the disk
  cv::Mat domain_mask() const;  // CV_8U canvas mask of disk + skin
};

// Boundary positions for one finger, as functions of the atlas angle theta [rad] (as in
// outer_radius): where the nail circle's point at theta and the outer outline's point at
// theta come from in the source image.
struct BoundaryMap {
  cv::Point2d nail_centre;         // source position of the disk's centre (used to scale the
                                   // circle's values radially for pixels just off it)
  std::vector<cv::Point2d> nail;   // n samples at theta = 2π k / n
  std::vector<cv::Point2d> outer;  // n samples at theta = 2π k / n
};

// Solves the membrane for one finger: CV_32FC2 canvas map of source positions (x, y),
// as cv::remap wants it; pixels outside the domain map to (−1, −1).
class ElasticWarp {
 public:
  explicit ElasticWarp(const AtlasShape& shape);  // factorises; ~10 ms at scale 0.5
  ~ElasticWarp();
  ElasticWarp(const ElasticWarp&) = delete;
  ElasticWarp& operator=(const ElasticWarp&) = delete;
  const AtlasShape& shape() const;
  cv::Mat solve(const BoundaryMap& b) const;
  // Shared instance per shape (thread-safe).
  static std::shared_ptr<const ElasticWarp> for_shape(const AtlasShape& shape);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace nf::direction
