#include "estimator/registration.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include <opencv2/imgproc.hpp>

#include "common/error.h"

namespace nf {

void RegistrationSettings::validate() const {
  auto bad = [](const std::string& field, double v, const char* expected) {
    throw Error("registration." + field + " = " + std::to_string(v) + ": expected " + expected);
  };
  if (rows < 2 || rows > 512) bad("rows", rows, "2..512");
  if (cols < 2 || cols > 512) bad("cols", cols, "2..512");
  if (channel < 0 || channel > 2) bad("channel", channel, "0 (R), 1 (G) or 2 (B)");
  if (threshold > 255) bad("threshold", threshold, "-1 (Otsu) or 0..255");
  if (!(crop_aspect > 0.2 && crop_aspect < 5)) bad("crop_aspect", crop_aspect, "0.2..5");
  if (!(min_area_fraction >= 0 && min_area_fraction < 1))
    bad("min_area_fraction", min_area_fraction, "0..1");
  if (segment_max_dim < 32) bad("segment_max_dim", segment_max_dim, ">= 32");
  if (!(min_contrast >= 0 && min_contrast < 255)) bad("min_contrast", min_contrast, "0..255");
  if (!std::isfinite(nominal_axis_deg)) bad("nominal_axis_deg", nominal_axis_deg, "a finite angle");
}

Registrar::Registrar(const RegistrationSettings& s) : s_(s) { s_.validate(); }

Registration Registrar::run(const cv::Mat& image, Eigen::Ref<Eigen::VectorXd> out) {
  Registration r;
  if (image.empty() || (image.channels() != 1 && image.channels() != 3) ||
      (image.depth() != CV_8U && image.depth() != CV_16U)) {
    r.failure = "unsupported image (expected 8- or 16-bit, 1 or 3 channels)";
    return r;
  }
  if (out.size() != s_.rows * s_.cols) {
    r.failure = "output vector has the wrong size";
    return r;
  }
  if (image.channels() == 3) {
    cv::extractChannel(image, channel_, s_.channel);
  } else {
    channel_ = image;
  }
  const double full_scale = image.depth() == CV_16U ? 65535.0 : 255.0;

  // Segment on a small 8-bit copy: the finger is large, so this loses nothing and
  // keeps the per-frame cost independent of the camera's resolution.
  const double f = std::min(1.0, double(s_.segment_max_dim) / std::max(image.cols, image.rows));
  if (f < 1.0) {
    cv::resize(channel_, small_, cv::Size(), f, f, cv::INTER_AREA);
  } else {
    small_ = channel_;
  }
  if (small_.depth() != CV_8U) small_.convertTo(small_, CV_8U, 255.0 / 65535.0);
  if (s_.threshold < 0) {
    cv::threshold(small_, mask_, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
  } else {
    cv::threshold(small_, mask_, s_.threshold, 255, cv::THRESH_BINARY);
  }
  // Otsu always splits the histogram somewhere; demand a real step between the two sides.
  const double inside = cv::mean(small_, mask_)[0];
  cv::bitwise_not(mask_, inverse_);
  const int n_out = cv::countNonZero(inverse_);
  const double outside = n_out ? cv::mean(small_, inverse_)[0] : 0.0;
  if (n_out == 0 || inside - outside < s_.min_contrast) {
    r.failure = "no finger: no contrast between finger and background (" +
                std::to_string(int(inside - outside)) + " levels, need " +
                std::to_string(int(s_.min_contrast)) + ")";
    return r;
  }
  const int n_labels = cv::connectedComponentsWithStats(mask_, labels_, stats_, centroids_, 8, CV_32S);
  int best = 0, best_area = 0;
  for (int i = 1; i < n_labels; ++i) {
    const int a = stats_.at<int>(i, cv::CC_STAT_AREA);
    if (a > best_area) best_area = a, best = i;
  }
  r.area_fraction = double(best_area) / (double(small_.rows) * small_.cols);
  if (best == 0 || r.area_fraction < s_.min_area_fraction) {
    r.failure = "no finger: largest component covers " + std::to_string(r.area_fraction * 100) +
                "% of the image";
    return r;
  }

  // The finger's axis is its midline. Slice the component across the nominal direction
  // (1-pixel bins); the midpoint of each slice lies on the midline whatever the slice's
  // angle, because the finger's sides are near-parallel. A line fitted through the
  // midpoints of the distal slices (below the rounded tip, above where the image border
  // may clip the finger) gives the axis; unlike the second moments of the whole
  // component (002 Fig. 6b), it is not tilted by the border cutting the finger at an
  // angle. Directions within ±45° of nominal are resolved.
  const int bx = stats_.at<int>(best, cv::CC_STAT_LEFT), by = stats_.at<int>(best, cv::CC_STAT_TOP);
  const int bw = stats_.at<int>(best, cv::CC_STAT_WIDTH), bh = stats_.at<int>(best, cv::CC_STAT_HEIGHT);
  const double phi = s_.nominal_axis_deg * std::numbers::pi / 180.0;
  const double nx = std::cos(phi), ny = -std::sin(phi);  // nominal, image coords (y down)
  const double px = -ny, py = nx;                       // across it
  const double cx = centroids_.at<double>(best, 0), cy = centroids_.at<double>(best, 1);
  const double span = std::hypot(bw, bh) + 2;
  const int nbins = int(2 * span) + 1;
  slice_min_.assign(size_t(nbins), std::numeric_limits<double>::infinity());
  slice_max_.assign(size_t(nbins), -std::numeric_limits<double>::infinity());
  int bin_tip = 0;
  for (int y = by; y < by + bh; ++y) {
    const int* row = labels_.ptr<int>(y);
    for (int x = bx; x < bx + bw; ++x) {
      if (row[x] != best) continue;
      const double dx = x - cx, dy = y - cy;
      const int b = int(std::lround(dx * nx + dy * ny + span));
      const double t = dx * px + dy * py;
      slice_min_[size_t(b)] = std::min(slice_min_[size_t(b)], t);
      slice_max_[size_t(b)] = std::max(slice_max_[size_t(b)], t);
      bin_tip = std::max(bin_tip, b);
    }
  }
  widths_.clear();
  for (int b = 0; b <= bin_tip; ++b) {
    if (slice_max_[size_t(b)] >= slice_min_[size_t(b)]) widths_.push_back(slice_max_[size_t(b)] - slice_min_[size_t(b)] + 1);
  }
  std::nth_element(widths_.begin(), widths_.begin() + long(widths_.size() / 2), widths_.end());
  const double w0 = widths_[widths_.size() / 2];
  const int b_hi = bin_tip - int(std::ceil(0.5 * w0));
  const int b_lo = bin_tip - int(std::ceil(std::max(s_.crop_aspect, 1.0) * w0));
  double sb = 0, st = 0, sbb = 0, sbt = 0, nb = 0;
  for (int b = std::max(0, b_lo); b <= b_hi; ++b) {
    if (!(slice_max_[size_t(b)] >= slice_min_[size_t(b)])) continue;
    const double t = 0.5 * (slice_min_[size_t(b)] + slice_max_[size_t(b)]);
    sb += b, st += t, sbb += double(b) * b, sbt += b * t, ++nb;
  }
  const double denom = nb * sbb - sb * sb;
  const double beta = (nb >= 3 && denom > 0) ? (nb * sbt - sb * st) / denom : 0.0;
  const double norm = std::hypot(1.0, beta);
  const double dxu = (nx + beta * px) / norm, dyu = (ny + beta * py) / norm;
  const double vx = -dyu, vy = dxu;  // across the finger, toward +fx

  // Tip: the furthest component point along the axis. Width and lateral centre: the
  // extent across the axis of the crop region's pixels.
  double s_max = -std::numeric_limits<double>::infinity();
  int tip_x = 0, tip_y = 0;
  for (int y = by; y < by + bh; ++y) {
    const int* row = labels_.ptr<int>(y);
    for (int x = bx; x < bx + bw; ++x) {
      if (row[x] != best) continue;
      const double sp = (x - cx) * dxu + (y - cy) * dyu;
      if (sp > s_max) s_max = sp, tip_x = x, tip_y = y;
    }
  }
  double t_min = std::numeric_limits<double>::infinity(), t_max = -t_min;
  const double s_cut = s_max - s_.crop_aspect * w0;
  for (int y = by; y < by + bh; ++y) {
    const int* row = labels_.ptr<int>(y);
    for (int x = bx; x < bx + bw; ++x) {
      if (row[x] != best) continue;
      const double dx = x - cx, dy = y - cy;
      if (dx * dxu + dy * dyu < s_cut) continue;
      const double t = dx * vx + dy * vy;
      t_min = std::min(t_min, t), t_max = std::max(t_max, t);
    }
  }
  if (tip_x <= 0 || tip_y <= 0 || tip_x >= small_.cols - 1 || tip_y >= small_.rows - 1) {
    r.failure = "finger tip at the image edge (finger not fully in view)";
    return r;
  }
  // Back to input pixel coordinates (pixel centres at integers).
  auto to_input = [f](double v) { return (v + 0.5) / f - 0.5; };
  const double ccx = to_input(cx), ccy = to_input(cy);
  const double s_tip = (s_max + 0.5) / f, t_c = 0.5 * (t_min + t_max) / f;
  const double width = (t_max - t_min + 1.0) / f;
  const double length = s_.crop_aspect * width;
  const cv::Point2d tip(ccx + s_tip * dxu + t_c * vx, ccy + s_tip * dyu + t_c * vy);
  const cv::Point2d d(dxu, dyu), v(vx, vy);
  const cv::Point2d tl = tip - v * (width / 2), tr = tip + v * (width / 2);
  const cv::Point2d br = tr - d * length, bl = tl - d * length;
  r.centroid_x = ccx, r.centroid_y = ccy;
  r.axis_deg = std::atan2(-dyu, dxu) * 180.0 / std::numbers::pi;
  r.width_px = width;
  r.crop_corners[0] = tl, r.crop_corners[1] = tr, r.crop_corners[2] = br, r.crop_corners[3] = bl;
  const double margin = 2.0;
  for (const cv::Point2d& p : {tl, tr, br, bl}) {
    if (p.x < -margin || p.y < -margin || p.x > image.cols - 1 + margin ||
        p.y > image.rows - 1 + margin) {
      r.failure = "finger crop extends outside the image (finger not fully in view)";
      return r;
    }
  }

  // One affine warp from the crop canvas (native scale) into the image, then an
  // area-averaging resize, so every output pixel averages all input pixels under it.
  const int cw = std::max(s_.cols, int(std::lround(width)));
  const int ch = std::max(s_.rows, int(std::lround(length)));
  const double sw = width / cw, sl = length / ch;
  cv::Matx23d m(v.x * sw, -d.x * sl, tl.x + 0.5 * (v.x * sw - d.x * sl),
                v.y * sw, -d.y * sl, tl.y + 0.5 * (v.y * sw - d.y * sl));
  cv::warpAffine(channel_, crop_, m, cv::Size(cw, ch), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                 cv::BORDER_REPLICATE);
  cv::resize(crop_, resized_, cv::Size(s_.cols, s_.rows), 0, 0, cv::INTER_AREA);
  const double inv = 1.0 / full_scale;
  for (int y = 0; y < s_.rows; ++y) {
    for (int x = 0; x < s_.cols; ++x) {
      out[y * s_.cols + x] = inv * (resized_.depth() == CV_8U ? resized_.at<uint8_t>(y, x)
                                                              : resized_.at<uint16_t>(y, x));
    }
  }
  r.ok = true;
  return r;
}

}  // namespace nf
