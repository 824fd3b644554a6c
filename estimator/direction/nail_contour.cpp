#include "estimator/direction/nail_contour.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "common/error.h"

namespace nf::direction {

void NailSettings::validate() const {
  auto bad = [](const std::string& field, double v, const char* expected) {
    throw Error("nail." + field + " = " + std::to_string(v) + ": expected " + expected);
  };
  if (!(blur_px >= 0 && blur_px <= 10)) bad("blur_px", blur_px, "0..10");
  if (!(contrast_gain > 0)) bad("contrast_gain", contrast_gain, "> 0");
  if (!(canny_low > 0 && canny_high >= canny_low)) bad("canny_high", canny_high, ">= canny_low > 0");
  if (!(silhouette_margin_frac >= 0 && silhouette_margin_frac < 0.3))
    bad("silhouette_margin_frac", silhouette_margin_frac, "0..0.3");
  if (rays < 16 || rays > 4096) bad("rays", rays, "16..4096");
  if (control_points < 4 || control_points > rays / 2) bad("control_points", control_points, "4..rays/2");
  if (!(smoothness >= 0)) bad("smoothness", smoothness, ">= 0");
  if (robust_iterations < 0 || robust_iterations > 20) bad("robust_iterations", robust_iterations, "0..20");
}

namespace {

double median_in(const cv::Mat& img, const cv::Mat& mask) {
  std::vector<float> v;
  v.reserve(size_t(cv::countNonZero(mask)));
  for (int y = 0; y < img.rows; ++y) {
    const float* p = img.ptr<float>(y);
    const uchar* m = mask.ptr<uchar>(y);
    for (int x = 0; x < img.cols; ++x)
      if (m[x]) v.push_back(p[x]);
  }
  if (v.empty()) return 1.0;
  std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
  return v[v.size() / 2];
}

struct Rays {
  std::vector<cv::Point2d> pts;
  std::vector<double> t;  // spline parameter of each point
};

// The outermost edge pixel along each ray from `c` before the ray leaves `inner`.
Rays cast(const cv::Mat& edges, const cv::Mat& inner, cv::Point2d c, const FingerPose& pose, int n, int K) {
  Rays r;
  for (int j = 0; j < n; ++j) {
    const double th = 2 * std::numbers::pi * j / n;
    const cv::Point2d dir = std::cos(th) * pose.v + std::sin(th) * pose.d;
    double last = -1;
    for (double rho = 1.0;; rho += 0.25) {
      const cv::Point2d p = c + rho * dir;
      const int x = int(std::lround(p.x)), y = int(std::lround(p.y));
      if (x < 0 || y < 0 || x >= inner.cols || y >= inner.rows || !inner.at<uchar>(y, x)) break;
      if (edges.at<uchar>(y, x)) last = rho;
    }
    if (last > 0) {
      r.pts.push_back(c + last * dir);
      r.t.push_back(double(j) * K / n);
    }
  }
  return r;
}

}  // namespace

NailContour find_nail(const FingerView& ref, const NailSettings& s) {
  s.validate();
  NailContour out;
  if (!ref.ok) {
    out.failure = ref.failure;
    return out;
  }
  cv::Mat chroma;
  if (!ref.red.empty() && !ref.green.empty()) {
    cv::divide(ref.red, ref.green + 1e-3, chroma);
  } else {
    chroma = ref.intensity.clone();
  }
  const double med = median_in(chroma, ref.mask);
  cv::Mat rel = chroma * (1.0 / med) - 1.0;
  rel.setTo(0, ref.mask == 0);
  if (s.blur_px > 0) cv::GaussianBlur(rel, rel, cv::Size(0, 0), s.blur_px);
  cv::Mat u8, edges;
  rel.convertTo(u8, CV_8U, s.contrast_gain, 128);
  cv::Canny(u8, edges, s.canny_low, s.canny_high, 3, true);

  const int m = 2 * int(std::ceil(s.silhouette_margin_frac * ref.pose.width_px)) + 1;
  cv::Mat inner;
  cv::erode(ref.mask, inner, cv::getStructuringElement(cv::MORPH_ELLIPSE, {m, m}));

  const int K = s.control_points;
  // Start inside the nail: on the axis, 0.575 finger widths below the tip (the nail's
  // centre lies 0.5–0.67 widths below it on every finger we know of).
  cv::Point2d centre = ref.pose.tip - 0.575 * ref.pose.width_px * ref.pose.d;
  for (int pass = 0; pass < 2; ++pass) {
    const Rays rays = cast(edges, inner, centre, ref.pose, s.rays, K);
    if (int(rays.pts.size()) < s.rays / 2) {
      out.failure = "nail boundary: only " + std::to_string(rays.pts.size()) + " of " + std::to_string(s.rays) +
                    " rays found an edge";
      return out;
    }
    std::vector<double> w(rays.pts.size(), 1.0);
    ClosedBSpline curve;
    double rms = 0;
    for (int it = 0; it <= s.robust_iterations; ++it) {
      try {
        curve = ClosedBSpline::fit(rays.pts, rays.t, K, s.smoothness, w);
      } catch (const Error& e) {
        out.failure = std::string("nail boundary: ") + e.what();
        return out;
      }
      std::vector<double> res(rays.pts.size());
      for (size_t i = 0; i < res.size(); ++i) {
        const cv::Point2d e = curve.point(rays.t[i]) - rays.pts[i];
        res[i] = std::hypot(e.x, e.y);
      }
      std::vector<double> kept;
      for (size_t i = 0; i < res.size(); ++i)
        if (w[i] > 0) kept.push_back(res[i]);
      std::nth_element(kept.begin(), kept.begin() + long(kept.size() / 2), kept.end());
      const double sigma = std::max(0.5, 1.4826 * kept[kept.size() / 2]);
      double sse = 0;
      int n = 0;
      for (size_t i = 0; i < res.size(); ++i) {
        w[i] = res[i] <= 3 * sigma ? 1.0 : 0.0;
        if (w[i] > 0) sse += res[i] * res[i], ++n;
      }
      rms = n ? std::sqrt(sse / n) : 0;
      out.rays_used = n;
    }
    out.curve = curve;
    out.edges = rays.pts;
    out.rms_px = rms;
    // Centroid of the fitted region (shoelace).
    const std::vector<cv::Point2d> poly = curve.sample(360);
    double a2 = 0, cx = 0, cy = 0;
    for (size_t i = 0; i < poly.size(); ++i) {
      const cv::Point2d& p = poly[i];
      const cv::Point2d& q = poly[(i + 1) % poly.size()];
      const double cr = p.x * q.y - q.x * p.y;
      a2 += cr, cx += (p.x + q.x) * cr, cy += (p.y + q.y) * cr;
    }
    if (std::abs(a2) < 1e-9) {
      out.failure = "nail boundary: degenerate contour";
      return out;
    }
    out.area_px = std::abs(a2) / 2;
    const cv::Point2d fitted_centre(cx / (3 * a2), cy / (3 * a2));
    if (pass == 0) {
      centre = fitted_centre;
    } else {
      out.centre = centre;  // the curve's parameter is the angle about the rays' origin
    }
  }

  // Plausibility: a nail inside the finger, between 10 % and 80 % of width² in area.
  const double w2 = ref.pose.width_px * ref.pose.width_px;
  if (out.area_px < 0.1 * w2 || out.area_px > 0.8 * w2) {
    out.failure = "nail boundary: area " + std::to_string(int(out.area_px)) + " px² is implausible for a finger " +
                  std::to_string(int(ref.pose.width_px)) + " px wide";
    return out;
  }
  for (const cv::Point2d& p : out.curve.sample(120)) {
    const int x = int(std::lround(p.x)), y = int(std::lround(p.y));
    if (x < 0 || y < 0 || x >= ref.mask.cols || y >= ref.mask.rows || !ref.mask.at<uchar>(y, x)) {
      out.failure = "nail boundary leaves the finger";
      return out;
    }
  }
  if (out.rays_used < s.rays / 2) {
    out.failure = "nail boundary: only " + std::to_string(out.rays_used) + " consistent edge points";
    return out;
  }
  out.ok = true;
  return out;
}

cv::Mat nail_mask(const NailContour& c, cv::Size size) {
  cv::Mat m(size, CV_8U, cv::Scalar(0));
  if (c.curve.size() == 0) return m;
  const std::vector<cv::Point2d> poly = c.curve.sample(720);
  std::vector<cv::Point> ip;
  constexpr int kShift = 4;
  for (const cv::Point2d& p : poly)
    ip.emplace_back(int(std::lround(p.x * (1 << kShift))), int(std::lround(p.y * (1 << kShift))));
  cv::fillPoly(m, std::vector<std::vector<cv::Point>>{ip}, cv::Scalar(255), cv::LINE_8, kShift);
  return m;
}

}  // namespace nf::direction
