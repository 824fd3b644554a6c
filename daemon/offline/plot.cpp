#include "daemon/offline/plot.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "common/output_files.h"

namespace nf::offline {

std::vector<double> nice_ticks(double lo, double hi, int target) {
  std::vector<double> ticks;
  if (!(hi > lo) || !std::isfinite(lo) || !std::isfinite(hi)) return ticks;
  const double raw = (hi - lo) / std::max(1, target);
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  int m = 1;
  for (int c : {1, 2, 5, 10}) {
    m = c;
    if (c * mag >= raw) break;
  }
  const double step = m * mag;
  // Integer tick indices, and values as (i·m)/10^k where the step is below 1, so the
  // ticks are the shortest decimals (0.3, not 0.30000000000000004).
  const double inv = mag < 1 ? std::round(1.0 / mag) : 0.0;
  const long i0 = long(std::ceil(lo / step - 1e-9)), i1 = long(std::floor(hi / step + 1e-9));
  for (long i = i0; i <= i1; ++i) ticks.push_back(inv > 0 ? double(i * m) / inv : double(i * m) * mag);
  return ticks;
}

namespace {

constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;

std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

void text(cv::Mat& img, const std::string& s, cv::Point at, double scale, int align = 0,
          cv::Scalar color = {40, 40, 40}) {
  int base = 0;
  const cv::Size sz = cv::getTextSize(s, kFont, scale, 1, &base);
  at.x -= align == 0 ? 0 : align == 1 ? sz.width / 2 : sz.width;
  cv::putText(img, s, at, kFont, scale, color, 1, cv::LINE_AA);
}

void draw_axes(cv::Mat& img, const Axes& ax) {
  const int W = img.cols, H = img.rows;
  const int left = 64, right = 16, top = 30, bottom = 48;
  const cv::Rect area(left, top, W - left - right, H - top - bottom);

  double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, y0 = x0, y1 = -x0;
  for (const Series& s : ax.series) {
    for (size_t i = 0; i < s.x.size(); ++i) {
      const double b = s.band.empty() ? 0.0 : s.band[i];
      x0 = std::min(x0, s.x[i]), x1 = std::max(x1, s.x[i]);
      y0 = std::min(y0, s.y[i] - b), y1 = std::max(y1, s.y[i] + b);
    }
  }
  if (ax.identity_line) x0 = y0 = std::min(x0, y0), x1 = y1 = std::max(x1, y1);
  if (ax.xlim) x0 = ax.xlim->first, x1 = ax.xlim->second;
  if (ax.ylim) y0 = ax.ylim->first, y1 = ax.ylim->second;
  if (!(x1 > x0)) x0 -= 1, x1 += 1;
  if (!(y1 > y0)) y0 -= 1, y1 += 1;
  const double padx = ax.xlim ? 0 : 0.02 * (x1 - x0), pady = ax.ylim ? 0 : 0.05 * (y1 - y0);
  x0 -= padx, x1 += padx, y0 -= pady, y1 += pady;
  auto px = [&](double x) { return area.x + (x - x0) / (x1 - x0) * area.width; };
  auto py = [&](double y) { return area.y + area.height - (y - y0) / (y1 - y0) * area.height; };
  auto pt = [&](double x, double y) { return cv::Point(int(std::lround(px(x))), int(std::lround(py(y)))); };

  cv::rectangle(img, area, {250, 250, 250}, cv::FILLED);
  for (double t : nice_ticks(x0, x1)) {
    cv::line(img, pt(t, y0), pt(t, y1), {225, 225, 225}, 1);
    text(img, fmt(t), {int(px(t)), area.y + area.height + 16}, 0.4, 1);
  }
  for (double t : nice_ticks(y0, y1)) {
    cv::line(img, pt(x0, t), pt(x1, t), {225, 225, 225}, 1);
    text(img, fmt(t), {area.x - 6, int(py(t)) + 4}, 0.4, 2);
  }
  cv::rectangle(img, area, {90, 90, 90}, 1);
  cv::Mat clip = img(area);
  const cv::Point off(-area.x, -area.y);
  if (ax.identity_line) cv::line(clip, pt(x0, x0) + off, pt(x1, x1) + off, {150, 150, 150}, 1, cv::LINE_AA);

  for (const Series& s : ax.series) {
    if (!s.band.empty()) {
      std::vector<cv::Point> poly;
      for (size_t i = 0; i < s.x.size(); ++i) poly.push_back(pt(s.x[i], s.y[i] + s.band[i]) + off);
      for (size_t i = s.x.size(); i-- > 0;) poly.push_back(pt(s.x[i], s.y[i] - s.band[i]) + off);
      cv::Mat overlay = clip.clone();
      cv::fillPoly(overlay, std::vector<std::vector<cv::Point>>{poly}, s.color, cv::LINE_AA);
      cv::addWeighted(overlay, 0.25, clip, 0.75, 0, clip);
    }
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (s.line && i > 0) {
        cv::line(clip, pt(s.x[i - 1], s.y[i - 1]) + off, pt(s.x[i], s.y[i]) + off, s.color, 1, cv::LINE_AA);
      } else if (!s.line) {
        cv::circle(clip, pt(s.x[i], s.y[i]) + off, s.marker_radius, s.color, cv::FILLED, cv::LINE_AA);
      }
    }
  }
  text(img, ax.title, {W / 2, 20}, 0.5, 1, {0, 0, 0});
  text(img, ax.xlabel, {area.x + area.width / 2, H - 10}, 0.45, 1);
  // y label, rotated: draw on a strip and rotate it.
  if (!ax.ylabel.empty()) {
    cv::Mat strip(18, area.height, img.type(), cv::Scalar(255, 255, 255));
    text(strip, ax.ylabel, {strip.cols / 2, 13}, 0.45, 1);
    cv::Mat rot;
    cv::rotate(strip, rot, cv::ROTATE_90_COUNTERCLOCKWISE);
    rot.copyTo(img(cv::Rect(4, area.y, rot.cols, rot.rows)));
  }
  int ly = area.y + 14;
  for (const Series& s : ax.series) {
    if (s.label.empty()) continue;
    const cv::Point at(area.x + area.width - 150, ly);
    if (s.line) {
      cv::line(img, at + cv::Point(0, -4), at + cv::Point(18, -4), s.color, 2);
    } else {
      cv::circle(img, at + cv::Point(9, -4), 3, s.color, cv::FILLED);
    }
    text(img, s.label, at + cv::Point(24, 0), 0.4);
    ly += 16;
  }
}

}  // namespace

cv::Mat render_plots(const std::vector<Axes>& panels, int columns, int panel_w, int panel_h) {
  columns = std::max(1, std::min<int>(columns, int(panels.size())));
  const int rows = int((panels.size() + size_t(columns) - 1) / size_t(columns));
  cv::Mat img(rows * panel_h, columns * panel_w, CV_8UC3, cv::Scalar(255, 255, 255));
  for (size_t i = 0; i < panels.size(); ++i) {
    cv::Mat cell = img(cv::Rect(int(i % size_t(columns)) * panel_w, int(i / size_t(columns)) * panel_h,
                                panel_w, panel_h));
    draw_axes(cell, panels[i]);
  }
  return img;
}

void save_png(const std::filesystem::path& file, const cv::Mat& bgr) {
  // Encoded in memory and written with every write checked: imwrite's stdio buffer can
  // lose the end of a file on a full disk without an error.
  std::vector<uchar> png;
  if (!cv::imencode(".png", bgr, png)) throw Error(file.string() + ": cannot encode PNG");
  out::write_text_file(file, std::string(png.begin(), png.end()));
}

}  // namespace nf::offline
