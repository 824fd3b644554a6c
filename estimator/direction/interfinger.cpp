#include "estimator/direction/interfinger.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "common/error.h"

namespace nf::direction {

namespace {

constexpr double kTwoPi = 2 * std::numbers::pi;
constexpr int kTable = 720;  // boundary samples per loop (0.5°)

// A closed polyline with cumulative arc length.
struct Loop {
  std::vector<cv::Point2d> p;
  std::vector<double> cum;  // arc length from p[0] to p[i]
  double total = 0;

  explicit Loop(std::vector<cv::Point2d> pts) : p(std::move(pts)) {
    cum.resize(p.size());
    double s = 0;
    for (size_t i = 0; i < p.size(); ++i) {
      cum[i] = s;
      const cv::Point2d e = p[(i + 1) % p.size()] - p[i];
      s += std::hypot(e.x, e.y);
    }
    total = s;
  }
  // Arc length at fractional index u (0 <= u < size).
  double arc_at_index(double u) const {
    const size_t i = size_t(std::floor(u)) % p.size();
    const double f = u - std::floor(u);
    const double next = i + 1 < p.size() ? cum[i + 1] : total;
    return cum[i] + f * (next - cum[i]);
  }
  cv::Point2d at(double s) const {
    s -= total * std::floor(s / total);
    const auto it = std::upper_bound(cum.begin(), cum.end(), s);
    const size_t i = size_t(std::max<long>(0, long(it - cum.begin()) - 1));
    const double next = i + 1 < p.size() ? cum[i + 1] : total;
    const double f = next > cum[i] ? (s - cum[i]) / (next - cum[i]) : 0.0;
    return (1 - f) * p[i] + f * p[(i + 1) % p.size()];
  }
};

// Finger-frame angle of p about c: counter-clockwise from +v toward +d, in [0, 2π).
double finger_angle(cv::Point2d p, cv::Point2d c, const FingerPose& pose) {
  const cv::Point2d q = p - c;
  double a = std::atan2(q.dot(pose.d), q.dot(pose.v));
  if (a < 0) a += kTwoPi;
  return a;
}

// Arc length of `loop` where it crosses the ray at finger angle `target` from `c`.
double arc_at_angle(const Loop& loop, cv::Point2d c, const FingerPose& pose, double target) {
  const size_t n = loop.p.size();
  // Unwrapped angles along the loop.
  std::vector<double> a(n + 1);
  a[0] = finger_angle(loop.p[0], c, pose);
  for (size_t i = 1; i <= n; ++i) {
    double d = finger_angle(loop.p[i % n], c, pose) - finger_angle(loop.p[i - 1], c, pose);
    if (d > std::numbers::pi) d -= kTwoPi;
    if (d < -std::numbers::pi) d += kTwoPi;
    a[i] = a[i - 1] + d;
  }
  double t = target;
  while (t < a[0]) t += kTwoPi;
  while (t >= a[0] + kTwoPi) t -= kTwoPi;
  for (size_t i = 0; i < n; ++i) {
    if (t >= a[i] && t < a[i + 1]) {
      const double f = (t - a[i]) / (a[i + 1] - a[i]);
      return loop.arc_at_index(double(i) + f);
    }
  }
  return 0;  // not star-shaped about c at this angle; the anchor falls back to the start
}

// Source points for atlas angles 2πk/n, by arc length between matching anchors.
// atlas: the atlas loop sampled at those angles; a_anchor/s_anchor: anchor arc lengths
// on the atlas and source loops, in loop order.
std::vector<cv::Point2d> correspond(const Loop& atlas, const std::vector<double>& a_anchor, const Loop& source,
                                    const std::vector<double>& s_anchor) {
  const size_t m = a_anchor.size();
  if (m == 0 || s_anchor.size() != m) throw Error("interfinger: anchor lists differ");
  // Source anchors as increasing arc lengths from the first.
  std::vector<double> s(m);
  s[0] = s_anchor[0];
  for (size_t j = 1; j < m; ++j) {
    s[j] = s_anchor[j];
    while (s[j] < s[j - 1]) s[j] += source.total;
  }
  std::vector<cv::Point2d> out(atlas.p.size());
  for (size_t k = 0; k < atlas.p.size(); ++k) {
    double a = atlas.cum[k];
    if (a < a_anchor[0]) a += atlas.total;
    size_t j = m - 1;
    for (size_t q = 0; q + 1 < m; ++q)
      if (a >= a_anchor[q] && a < a_anchor[q + 1]) j = q;
    const double a0 = a_anchor[j], a1 = j + 1 < m ? a_anchor[j + 1] : a_anchor[0] + atlas.total;
    const double s0 = s[j], s1 = j + 1 < m ? s[j + 1] : s[0] + source.total;
    const double f = a1 > a0 ? (a - a0) / (a1 - a0) : 0.0;
    out[k] = source.at(s0 + f * (s1 - s0));
  }
  return out;
}

}  // namespace

SubjectWarp build_subject_warp(const FingerView& ref, const AtlasShape& shape, const NailSettings& nail_settings) {
  shape.validate();
  SubjectWarp w;
  if (!ref.ok) {
    w.failure = ref.failure;
    return w;
  }
  w.nail = find_nail(ref, nail_settings);
  if (!w.nail.ok) {
    w.failure = w.nail.failure;
    return w;
  }
  const FingerPose& pose = ref.pose;
  const cv::Point2d c = w.nail.centre;

  // Nail boundary: dense polyline of the spline, anchors where it crosses the axes.
  const Loop nail_loop(w.nail.curve.sample(2048));
  std::vector<double> nail_src_anchor;
  for (int q = 0; q < 4; ++q) nail_src_anchor.push_back(arc_at_angle(nail_loop, c, pose, q * kTwoPi / 4));
  std::vector<cv::Point2d> circle(kTable);
  for (int k = 0; k < kTable; ++k) {
    const double th = kTwoPi * k / kTable;
    circle[size_t(k)] = {shape.nail_radius * std::cos(th), shape.nail_radius * std::sin(th)};
  }
  const Loop circle_loop(circle);
  std::vector<double> circle_anchor;
  for (int q = 0; q < 4; ++q) circle_anchor.push_back(circle_loop.arc_at_index(q * kTable / 4.0));
  BoundaryMap b;
  b.nail_centre = c;
  b.nail = correspond(circle_loop, circle_anchor, nail_loop, nail_src_anchor);

  // Skin outline: rays from the nail's centre to the silhouette or the proximal cut.
  const double proximal =
      std::hypot((nail_loop.at(nail_src_anchor[3]) - c).x, (nail_loop.at(nail_src_anchor[3]) - c).y);
  w.cut_depth_px = shape.trapezoid_height / shape.nail_radius * proximal;
  enum Hit { kSilhouette, kCut };
  std::vector<cv::Point2d> outline(kTable);
  std::vector<Hit> hit(kTable, kSilhouette);
  const cv::Mat& mask = ref.mask;
  for (int k = 0; k < kTable; ++k) {
    const double ph = kTwoPi * k / kTable;
    const cv::Point2d dir = std::cos(ph) * pose.v + std::sin(ph) * pose.d;
    const double down = -std::sin(ph);
    const double r_cut = down > 1e-9 ? w.cut_depth_px / down : 1e30;
    double r = 0.5, last_in = 0;
    Hit h = kSilhouette;
    for (;; r += 0.5) {
      if (r >= r_cut) {
        last_in = r_cut, h = kCut;
        break;
      }
      const cv::Point2d p = c + r * dir;
      const int x = int(std::lround(p.x)), y = int(std::lround(p.y));
      if (x < 0 || y < 0 || x >= mask.cols || y >= mask.rows) {
        h = kCut, w.cut_clipped = true;
        break;
      }
      if (!mask.at<uchar>(y, x)) break;
      last_in = r;
    }
    if (h == kSilhouette) last_in += 0.25;  // halfway to the first background sample
    outline[size_t(k)] = c + last_in * dir;
    hit[size_t(k)] = h;
  }
  int bl = -1, br = -1;
  for (int k = kTable / 2 + 1; k < kTable; ++k) {
    if (hit[size_t(k)] == kCut) {
      if (bl < 0) bl = k;
      br = k;
    }
  }
  if (bl < 0 || br <= bl) bl = 5 * kTable / 8, br = 7 * kTable / 8;
  const Loop src_outline(outline);
  w.outline = outline;
  const std::vector<double> outline_anchor = {src_outline.arc_at_index(0), src_outline.arc_at_index(kTable / 4.0),
                                              src_outline.arc_at_index(kTable / 2.0), src_outline.arc_at_index(bl),
                                              src_outline.arc_at_index(br)};
  std::vector<cv::Point2d> atlas_outline(kTable);
  for (int k = 0; k < kTable; ++k) {
    const double th = kTwoPi * k / kTable, rho = shape.outer_radius(th);
    atlas_outline[size_t(k)] = {rho * std::cos(th), rho * std::sin(th)};
  }
  const Loop atlas_loop(atlas_outline);
  const double half_b = shape.trapezoid_bottom / 2, h = shape.trapezoid_height;
  const double th_bl = std::atan2(-h, -half_b) + kTwoPi, th_br = std::atan2(-h, half_b) + kTwoPi;
  const std::vector<double> atlas_anchor = {
      atlas_loop.arc_at_index(0), atlas_loop.arc_at_index(kTable / 4.0), atlas_loop.arc_at_index(kTable / 2.0),
      atlas_loop.arc_at_index(th_bl / kTwoPi * kTable), atlas_loop.arc_at_index(th_br / kTwoPi * kTable)};
  b.outer = correspond(atlas_loop, atlas_anchor, src_outline, outline_anchor);

  w.map = ElasticWarp::for_shape(shape)->solve(b);

  // Fold-over check: the Jacobian's sign must agree with the orientation of (v, −d).
  const double orient = pose.v.x * (-pose.d.y) - pose.v.y * (-pose.d.x) > 0 ? 1.0 : -1.0;
  for (int y = 0; y + 1 < w.map.rows; ++y) {
    for (int x = 0; x + 1 < w.map.cols; ++x) {
      const cv::Vec2f p = w.map.at<cv::Vec2f>(y, x), px = w.map.at<cv::Vec2f>(y, x + 1),
                      py = w.map.at<cv::Vec2f>(y + 1, x);
      if (p[0] < 0 || px[0] < 0 || py[0] < 0) continue;
      const double det = double(px[0] - p[0]) * (py[1] - p[1]) - double(px[1] - p[1]) * (py[0] - p[0]);
      if (orient * det <= 0) ++w.folds;
    }
  }
  w.ok = true;
  return w;
}

cv::Mat similarity_map(const FingerPose& pose, const AtlasShape& shape) {
  shape.validate();
  const cv::Size sz = shape.canvas();
  cv::Mat map(sz, CV_32FC2, cv::Scalar(-1, -1));
  const cv::Point2d top(shape.centre().x, shape.centre().y - shape.ring_outer);
  const double k = pose.width_px / (2 * shape.ring_outer);
  for (int y = 0; y < sz.height; ++y) {
    for (int x = 0; x < sz.width; ++x) {
      const cv::Point2d a = shape.atlas_of(x, y);
      if (!shape.in_domain(a)) continue;
      const cv::Point2d dlt = a - top;
      const cv::Point2d s = pose.tip + k * (dlt.x * pose.v - dlt.y * pose.d);
      map.at<cv::Vec2f>(y, x) = cv::Vec2f(float(s.x), float(s.y));
    }
  }
  return map;
}

cv::Mat compose(const cv::Mat& map, const cv::Matx33d& H) {
  const cv::Matx33d Hi = H.inv();
  cv::Mat out(map.size(), CV_32FC2, cv::Scalar(-1, -1));
  for (int y = 0; y < map.rows; ++y) {
    const auto* src = map.ptr<cv::Vec2f>(y);
    auto* dst = out.ptr<cv::Vec2f>(y);
    for (int x = 0; x < map.cols; ++x) {
      if (src[x][0] < 0 && src[x][1] < 0) continue;
      const double px = src[x][0], py = src[x][1];
      const double w = Hi(2, 0) * px + Hi(2, 1) * py + Hi(2, 2);
      dst[x] = cv::Vec2f(float((Hi(0, 0) * px + Hi(0, 1) * py + Hi(0, 2)) / w),
                         float((Hi(1, 0) * px + Hi(1, 1) * py + Hi(1, 2)) / w));
    }
  }
  return out;
}

cv::Mat sample(const cv::Mat& image, const cv::Mat& map, int interpolation) {
  cv::Mat out;
  cv::remap(image, out, map, cv::noArray(), interpolation, cv::BORDER_CONSTANT, cv::Scalar(0));
  for (int y = 0; y < map.rows; ++y) {
    const auto* m = map.ptr<cv::Vec2f>(y);
    for (int x = 0; x < map.cols; ++x) {
      const bool outside = m[x][0] < 0 && m[x][1] < 0;
      if (out.depth() == CV_32F) {
        float& v = out.at<float>(y, x);
        if (outside || v < 0) v = 0;
      } else if (outside) {
        out.at<uchar>(y, x) = 0;
      }
    }
  }
  return out;
}

double dice(const cv::Mat& a, const cv::Mat& b) {
  CV_Assert(a.size() == b.size() && a.type() == CV_8U && b.type() == CV_8U);
  const int na = cv::countNonZero(a), nb = cv::countNonZero(b);
  if (na + nb == 0) return 1.0;
  cv::Mat both;
  cv::bitwise_and(a != 0, b != 0, both);
  return 2.0 * cv::countNonZero(both) / double(na + nb);
}

}  // namespace nf::direction
