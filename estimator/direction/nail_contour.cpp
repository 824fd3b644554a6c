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
  if (!(guide_band > 0 && guide_band < 1)) bad("guide_band", guide_band, "0..1");
  if (!(min_edge_snr > 0)) bad("min_edge_snr", min_edge_snr, "> 0");
  if (!(prior_weight > 0 && prior_weight <= 1)) bad("prior_weight", prior_weight, "0..1");
  if (!(min_guided_share > 0 && min_guided_share < 1)) bad("min_guided_share", min_guided_share, "0..1");
  if (!prior.radii.empty() && (prior.radii.size() < 8 || prior.radii.size() > 720))
    bad("prior.radii (count)", double(prior.radii.size()), "0 or 8..720");
  for (double r : prior.radii)
    if (!(r > 0.02 && r < 1.5)) bad("prior.radii", r, "0.02..1.5 finger widths");
  if (!(std::abs(prior.centre_u) < 0.5 && prior.centre_d < 0 && prior.centre_d > -2))
    bad("prior.centre_d", prior.centre_d, "-2..0 finger widths below the tip, |centre_u| < 0.5");
}

const char* to_string(NailSource s) {
  switch (s) {
    case NailSource::none:
      return "none";
    case NailSource::edges:
      return "edges";
    case NailSource::guided:
      return "guided";
    case NailSource::prior:
      return "prior";
  }
  return "?";
}

NailPrior NailPrior::builtin(int n) {
  NailPrior p;
  const double a = 0.30, b = 0.40;  // semi-axes across and along [widths]
  for (int k = 0; k < n; ++k) {
    const double th = 2 * std::numbers::pi * k / n;
    p.radii.push_back(a * b / std::hypot(b * std::cos(th), a * std::sin(th)));
  }
  return p;
}

double NailPrior::radius(double theta) const {
  if (radii.empty()) return builtin().radius(theta);
  const double n = double(radii.size());
  double x = theta / (2 * std::numbers::pi) * n;
  x -= n * std::floor(x / n);
  const size_t i = size_t(x) % radii.size(), j = (i + 1) % radii.size();
  const double f = x - std::floor(x);
  return (1 - f) * radii[i] + f * radii[j];
}

NailPrior prior_of(const NailContour& c, const FingerPose& pose, int n) {
  NailPrior p;
  const double W = pose.width_px;
  const cv::Point2d rc = c.centre - pose.tip;
  p.centre_u = rc.dot(pose.v) / W;
  p.centre_d = rc.dot(pose.d) / W;
  const int K = int(c.curve.size());
  for (int k = 0; k < n; ++k) {
    const cv::Point2d q = c.curve.point(double(k) * K / n) - c.centre;
    p.radii.push_back(std::hypot(q.x, q.y) / W);
  }
  return p;
}

NailPrior mean_prior(const std::vector<NailPrior>& priors) {
  if (priors.empty()) return NailPrior::builtin();
  NailPrior m;
  m.centre_u = m.centre_d = 0;
  const size_t n = priors.front().radii.empty() ? 36 : priors.front().radii.size();
  m.radii.assign(n, 0.0);
  for (const NailPrior& p : priors) {
    m.centre_u += p.centre_u / double(priors.size());
    m.centre_d += p.centre_d / double(priors.size());
    for (size_t k = 0; k < n; ++k) m.radii[k] += p.radius(2 * std::numbers::pi * double(k) / double(n)) / double(priors.size());
  }
  return m;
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

namespace {

// Robust closed-spline fit of ray points (weights w: 1 an edge, < 1 a prior point);
// fills curve, rms, rays_used (edge points kept), area and returns the region's centroid.
bool robust_fit(const Rays& rays, std::vector<double> w, int K, const NailSettings& s, NailContour& out,
                cv::Point2d& fitted_centre) {
  const std::vector<double> base = w;
  ClosedBSpline curve;
  double rms = 0;
  for (int it = 0; it <= s.robust_iterations; ++it) {
    try {
      curve = ClosedBSpline::fit(rays.pts, rays.t, K, s.smoothness, w);
    } catch (const Error& e) {
      out.failure = std::string("nail boundary: ") + e.what();
      return false;
    }
    std::vector<double> res(rays.pts.size());
    for (size_t i = 0; i < res.size(); ++i) {
      const cv::Point2d e = curve.point(rays.t[i]) - rays.pts[i];
      res[i] = std::hypot(e.x, e.y);
    }
    std::vector<double> kept;
    for (size_t i = 0; i < res.size(); ++i)
      if (w[i] > 0) kept.push_back(res[i]);
    if (kept.empty()) break;
    std::nth_element(kept.begin(), kept.begin() + long(kept.size() / 2), kept.end());
    const double sigma = std::max(0.5, 1.4826 * kept[kept.size() / 2]);
    double sse = 0;
    int n = 0;
    for (size_t i = 0; i < res.size(); ++i) {
      w[i] = res[i] <= 3 * sigma ? base[i] : 0.0;
      if (w[i] >= 1) sse += res[i] * res[i], ++n;
    }
    rms = n ? std::sqrt(sse / n) : 0;
    out.rays_used = n;
  }
  out.curve = curve;
  out.edges.clear();
  for (size_t i = 0; i < rays.pts.size(); ++i)
    if (base[i] >= 1) out.edges.push_back(rays.pts[i]);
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
    return false;
  }
  out.area_px = std::abs(a2) / 2;
  fitted_centre = {cx / (3 * a2), cy / (3 * a2)};
  return true;
}

// Plausibility: a nail inside the finger, between 10 % and 80 % of width² in area.
bool plausible(const FingerView& ref, NailContour& out) {
  const double w2 = ref.pose.width_px * ref.pose.width_px;
  if (out.area_px < 0.1 * w2 || out.area_px > 0.8 * w2) {
    out.failure = "nail boundary: area " + std::to_string(int(out.area_px)) + " px² is implausible for a finger " +
                  std::to_string(int(ref.pose.width_px)) + " px wide";
    return false;
  }
  for (const cv::Point2d& p : out.curve.sample(120)) {
    const int x = int(std::lround(p.x)), y = int(std::lround(p.y));
    if (x < 0 || y < 0 || x >= ref.mask.cols || y >= ref.mask.rows || !ref.mask.at<uchar>(y, x)) {
      out.failure = "nail boundary leaves the finger";
      return false;
    }
  }
  return true;
}

// 000's detector: Canny on the relative chromaticity, outermost edge along each ray.
NailContour edge_nail(const FingerView& ref, const NailSettings& s, const cv::Mat& rel, const cv::Mat& inner) {
  NailContour out;
  cv::Mat u8, edges;
  rel.convertTo(u8, CV_8U, s.contrast_gain, 128);
  cv::Canny(u8, edges, s.canny_low, s.canny_high, 3, true);
  const int K = s.control_points;
  // Start inside the nail: on the axis, 0.575 finger widths below the tip (the nail's
  // centre lies 0.5–0.67 widths below it on every finger we know of).
  cv::Point2d centre = ref.pose.tip - 0.575 * ref.pose.width_px * ref.pose.d;
  for (int pass = 0; pass < 2; ++pass) {
    const Rays rays = cast(edges, inner, centre, ref.pose, s.rays, K);
    out.edge_share = double(rays.pts.size()) / s.rays;
    if (int(rays.pts.size()) < s.rays / 2) {
      out.failure = "nail boundary: only " + std::to_string(rays.pts.size()) + " of " + std::to_string(s.rays) +
                    " rays found an edge";
      return out;
    }
    cv::Point2d fitted_centre;
    if (!robust_fit(rays, std::vector<double>(rays.pts.size(), 1.0), K, s, out, fitted_centre)) return out;
    if (pass == 0) {
      centre = fitted_centre;
    } else {
      out.centre = centre;  // the curve's parameter is the angle about the rays' origin
    }
  }
  if (!plausible(ref, out)) return out;
  if (out.rays_used < s.rays / 2) {
    out.failure = "nail boundary: only " + std::to_string(out.rays_used) + " consistent edge points";
    return out;
  }
  out.ok = true;
  out.source = NailSource::edges;
  return out;
}

// Robust spread (1.4826 MAD about 0) of a CV_32F image's values inside a mask.
double spread_in(const cv::Mat& img, const cv::Mat& mask) {
  std::vector<float> v;
  for (int y = 0; y < img.rows; ++y) {
    const float* p = img.ptr<float>(y);
    const uchar* m = mask.ptr<uchar>(y);
    for (int x = 0; x < img.cols; ++x)
      if (m[x]) v.push_back(std::abs(p[x]));
  }
  if (v.empty()) return 1.0;
  std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
  return std::max(1e-6, 1.4826 * double(v[v.size() / 2]));
}

// The prior placed on the finger, refined by the strongest colour or intensity step near
// it on each ray (see the header). Falls back to the prior alone.
NailContour guided_nail(const FingerView& ref, const NailSettings& s, const cv::Mat& rel, const cv::Mat& inner) {
  NailContour out;
  const FingerPose& pose = ref.pose;
  const double W = pose.width_px;
  const cv::Point2d centre = pose.tip + W * (s.prior.centre_u * pose.v + s.prior.centre_d * pose.d);
  // Gradient images of chromaticity and intensity, each in units of its robust spread.
  cv::Mat inten;
  if (s.blur_px > 0)
    cv::GaussianBlur(ref.intensity, inten, cv::Size(0, 0), s.blur_px);
  else
    inten = ref.intensity;
  cv::Mat cgx, cgy, igx, igy;
  cv::Sobel(rel, cgx, CV_32F, 1, 0, 3, 0.125);
  cv::Sobel(rel, cgy, CV_32F, 0, 1, 3, 0.125);
  cv::Sobel(inten, igx, CV_32F, 1, 0, 3, 0.125);
  cv::Sobel(inten, igy, CV_32F, 0, 1, 3, 0.125);
  const double sc = 1.0 / std::hypot(spread_in(cgx, inner), spread_in(cgy, inner));
  const double si = 1.0 / std::hypot(spread_in(igx, inner), spread_in(igy, inner));
  const int K = s.control_points;
  Rays rays;
  std::vector<double> w;
  int found = 0;
  for (int j = 0; j < s.rays; ++j) {
    const double th = 2 * std::numbers::pi * j / s.rays;
    const cv::Point2d dir = std::cos(th) * pose.v + std::sin(th) * pose.d;
    const double r0 = s.prior.radius(th) * W;
    double best = 0, best_rho = -1, last_inside = -1;
    for (double rho = std::max(1.0, (1 - s.guide_band) * r0); rho <= (1 + s.guide_band) * r0; rho += 0.5) {
      const cv::Point2d p = centre + rho * dir;
      const int x = int(std::lround(p.x)), y = int(std::lround(p.y));
      if (x < 0 || y < 0 || x >= inner.cols || y >= inner.rows || !inner.at<uchar>(y, x)) break;
      last_inside = rho;
      // Step across the ray's direction, colour and intensity in their own units.
      const double gc = (cgx.at<float>(y, x) * dir.x + cgy.at<float>(y, x) * dir.y) * sc;
      const double gi = (igx.at<float>(y, x) * dir.x + igy.at<float>(y, x) * dir.y) * si;
      const double g = std::hypot(gc, gi);
      if (g > best) best = g, best_rho = rho;
    }
    rays.t.push_back(double(j) * K / s.rays);
    if (best >= s.min_edge_snr) {
      rays.pts.push_back(centre + best_rho * dir);
      w.push_back(1.0);
      ++found;
    } else {
      // The prior's point, kept inside the finger.
      const double rho = last_inside > 0 ? std::min(r0, last_inside) : r0;
      rays.pts.push_back(centre + rho * dir);
      w.push_back(s.prior_weight);
    }
  }
  out.edge_share = double(found) / s.rays;
  out.centre = centre;
  const bool guided = out.edge_share >= s.min_guided_share;
  if (!guided) std::fill(w.begin(), w.end(), 1.0);  // the prior's points alone
  if (!guided)
    for (int j = 0; j < s.rays; ++j) {
      const double th = 2 * std::numbers::pi * j / s.rays;
      rays.pts[size_t(j)] = centre + s.prior.radius(th) * W * (std::cos(th) * pose.v + std::sin(th) * pose.d);
    }
  cv::Point2d fitted_centre;
  if (!robust_fit(rays, w, K, s, out, fitted_centre)) return out;
  if (!guided) out.rays_used = 0;
  if (!plausible(ref, out)) return out;
  out.ok = true;
  out.source = guided ? NailSource::guided : NailSource::prior;
  return out;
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

  const int m = 2 * int(std::ceil(s.silhouette_margin_frac * ref.pose.width_px)) + 1;
  cv::Mat inner;
  cv::erode(ref.mask, inner, cv::getStructuringElement(cv::MORPH_ELLIPSE, {m, m}));

  out = edge_nail(ref, s, rel, inner);
  if (out.ok || !s.prior_fallback) return out;
  NailContour g = guided_nail(ref, s, rel, inner);
  g.edges_failure = out.failure;
  if (!g.ok) g.failure = out.failure + "; shape prior: " + g.failure;
  return g;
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
