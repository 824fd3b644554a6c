#pragma once
// A closed (periodic) uniform cubic B-spline curve in the plane, fitted to edge points by
// penalised least squares (000 §III-B, Fig. 7c: "cubic B-splines fit the edges and achieve
// a close-loop contour").
//
// With K control points c_0..c_{K-1} the curve is
//   p(t) = Σ_k c_k · B3(t − k),  t ∈ [0, K), indices modulo K,
// where B3 is the uniform cubic B-spline kernel (support [−2, 2]). Periodicity makes the
// curve closed with continuous position, tangent and curvature at every t, the seam
// t = 0 ≡ K included: closure is a property of the representation, not of the data.
#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <vector>

namespace nf::direction {

class ClosedBSpline {
 public:
  ClosedBSpline() = default;
  explicit ClosedBSpline(std::vector<cv::Point2d> control) : c_(std::move(control)) {}

  // Fits K control points to points `p` at parameters `t` (any real; taken modulo K)
  // with weights `w` (empty: all 1), minimising
  //   Σ_i w_i |p(t_i) − p_i|² + smoothness · Σ_k |c_{k+1} − 2 c_k + c_{k−1}|².
  // Throws nf::Error when K < 4, the sizes disagree, or the points do not determine the
  // curve (fewer than 4 distinct parameters with positive weight).
  static ClosedBSpline fit(const std::vector<cv::Point2d>& p, const std::vector<double>& t, int K, double smoothness,
                           const std::vector<double>& w = {});

  int size() const { return int(c_.size()); }  // K
  const std::vector<cv::Point2d>& control() const { return c_; }
  cv::Point2d point(double t) const;
  cv::Point2d derivative(double t) const;         // dp/dt
  cv::Point2d second_derivative(double t) const;  // d²p/dt²
  // n points at t = k·K/n (a closed polygon; the last point is not repeated).
  std::vector<cv::Point2d> sample(int n) const;

 private:
  std::vector<cv::Point2d> c_;
};

// Uniform cubic B-spline kernel and its first two derivatives (support [−2, 2]).
double bspline3(double x);
double bspline3_d1(double x);
double bspline3_d2(double x);

}  // namespace nf::direction
