#include "estimator/direction/bspline.h"

#include <Eigen/Cholesky>
#include <cmath>
#include <set>

#include "common/error.h"

namespace nf::direction {

double bspline3(double x) {
  const double a = std::abs(x);
  if (a >= 2) return 0;
  if (a >= 1) {
    const double b = 2 - a;
    return b * b * b / 6;
  }
  return (4 - 6 * a * a + 3 * a * a * a) / 6;
}

double bspline3_d1(double x) {
  const double a = std::abs(x), s = x < 0 ? -1.0 : 1.0;
  if (a >= 2) return 0;
  if (a >= 1) return -s * (2 - a) * (2 - a) / 2;
  return s * (-2 * a + 1.5 * a * a);
}

double bspline3_d2(double x) {
  const double a = std::abs(x);
  if (a >= 2) return 0;
  if (a >= 1) return 2 - a;
  return -2 + 3 * a;
}

namespace {

// The four control indices (mod K) and kernel arguments that carry weight at t.
template <class F>
cv::Point2d eval(const std::vector<cv::Point2d>& c, double t, F kernel) {
  const int K = int(c.size());
  if (K == 0) return {0, 0};
  const double tm = t - K * std::floor(t / K);
  const int i0 = int(std::floor(tm));
  cv::Point2d p(0, 0);
  for (int j = i0 - 1; j <= i0 + 2; ++j) {
    const int k = ((j % K) + K) % K;
    p += c[size_t(k)] * kernel(tm - j);
  }
  return p;
}

}  // namespace

cv::Point2d ClosedBSpline::point(double t) const { return eval(c_, t, bspline3); }
cv::Point2d ClosedBSpline::derivative(double t) const { return eval(c_, t, bspline3_d1); }
cv::Point2d ClosedBSpline::second_derivative(double t) const { return eval(c_, t, bspline3_d2); }

std::vector<cv::Point2d> ClosedBSpline::sample(int n) const {
  std::vector<cv::Point2d> out;
  out.reserve(size_t(std::max(n, 0)));
  for (int i = 0; i < n; ++i) out.push_back(point(double(i) * size() / n));
  return out;
}

ClosedBSpline ClosedBSpline::fit(const std::vector<cv::Point2d>& p, const std::vector<double>& t, int K,
                                 double smoothness, const std::vector<double>& w) {
  if (K < 4) throw Error("B-spline fit: " + std::to_string(K) + " control points, expected >= 4");
  if (p.size() != t.size() || (!w.empty() && w.size() != p.size()))
    throw Error("B-spline fit: points, parameters and weights differ in number");
  if (!(smoothness >= 0)) throw Error("B-spline fit: smoothness must be >= 0");
  std::set<long> distinct;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(K, K);
  Eigen::MatrixXd b = Eigen::MatrixXd::Zero(K, 2);
  for (size_t i = 0; i < p.size(); ++i) {
    const double wi = w.empty() ? 1.0 : w[i];
    if (!(wi > 0)) continue;
    const double tm = t[i] - K * std::floor(t[i] / K);
    distinct.insert(std::lround(tm * 64));
    const int i0 = int(std::floor(tm));
    int idx[4];
    double val[4];
    for (int j = 0; j < 4; ++j) {
      idx[j] = (((i0 - 1 + j) % K) + K) % K;
      val[j] = bspline3(tm - (i0 - 1 + j));
    }
    for (int a = 0; a < 4; ++a) {
      for (int c = 0; c < 4; ++c) A(idx[a], idx[c]) += wi * val[a] * val[c];
      b(idx[a], 0) += wi * val[a] * p[i].x;
      b(idx[a], 1) += wi * val[a] * p[i].y;
    }
  }
  if (distinct.size() < 4)
    throw Error("B-spline fit: " + std::to_string(distinct.size()) +
                " distinct parameters with positive weight, expected >= 4");
  // Second differences around the loop: D^T D is circulant with stencil (1, −4, 6, −4, 1).
  for (int k = 0; k < K; ++k) {
    const int stencil[5] = {1, -4, 6, -4, 1};
    for (int j = -2; j <= 2; ++j) A(k, ((k + j) % K + K) % K) += smoothness * stencil[j + 2];
  }
  Eigen::LDLT<Eigen::MatrixXd> ldlt(A);
  const Eigen::MatrixXd c = ldlt.solve(b);
  if (ldlt.info() != Eigen::Success || !c.allFinite())
    throw Error("B-spline fit: the normal equations are singular (points do not span the loop)");
  std::vector<cv::Point2d> ctrl(static_cast<size_t>(K));
  for (int k = 0; k < K; ++k) ctrl[size_t(k)] = {c(k, 0), c(k, 1)};
  return ClosedBSpline(std::move(ctrl));
}

}  // namespace nf::direction
