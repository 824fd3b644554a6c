#include "estimator/direction/finger_view.h"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "common/error.h"

namespace nf::direction {

void ViewSettings::validate() const {
  auto bad = [](const std::string& field, double v, const char* expected) {
    throw Error("view." + field + " = " + std::to_string(v) + ": expected " + expected);
  };
  if (work_max_dim < 64 || work_max_dim > 4096) bad("work_max_dim", work_max_dim, "64..4096");
  if (channel < 0 || channel > 2) bad("channel", channel, "0 (R), 1 (G) or 2 (B)");
  if (!(min_contrast >= 0 && min_contrast < 255)) bad("min_contrast", min_contrast, "0..255");
  if (!(min_area_fraction >= 0 && min_area_fraction < 1)) bad("min_area_fraction", min_area_fraction, "0..1");
}

namespace {

RegistrationSettings pose_settings(const ViewSettings& s) {
  s.validate();
  RegistrationSettings r;
  r.rows = r.cols = 2;  // only the pose is used
  r.channel = 0;        // it is given the single working channel
  r.crop_aspect = 0.6;  // the pose needs the distal finger only; keeps low fingers in view
  r.segment_max_dim = s.work_max_dim;
  r.min_contrast = s.min_contrast;
  r.min_area_fraction = s.min_area_fraction;
  return r;
}

}  // namespace

FingerViewer::FingerViewer(const ViewSettings& s) : s_(s), pose_(pose_settings(s)) {}

void FingerViewer::prepare(const cv::Mat& frame, FingerView& out, bool keep_colour) {
  out.ok = false;
  out.failure.clear();
  if (frame.empty() || (frame.channels() != 1 && frame.channels() != 3) ||
      (frame.depth() != CV_8U && frame.depth() != CV_16U)) {
    out.failure = "unsupported image (expected 8- or 16-bit, 1 or 3 channels)";
    return;
  }
  out.input_size = frame.size();
  const double f = std::min(1.0, double(s_.work_max_dim) / std::max(frame.cols, frame.rows));
  out.scale = f;
  const double full = frame.depth() == CV_16U ? 65535.0 : 255.0;
  auto reduce = [&](int c, cv::Mat& dst) {
    if (frame.channels() == 3) {
      cv::extractChannel(frame, channel_, c);
    } else {
      channel_ = frame;
    }
    if (f < 1.0) {
      cv::resize(channel_, small_, cv::Size(), f, f, cv::INTER_AREA);
    } else {
      small_ = channel_;
    }
    small_.convertTo(dst, CV_32F, 1.0 / full);
  };
  reduce(frame.channels() == 3 ? s_.channel : 0, out.intensity);
  if (keep_colour && frame.channels() == 3) {
    reduce(0, out.red);
    reduce(1, out.green);
  } else {
    out.red.release();
    out.green.release();
  }

  // Background subtraction: the finger is the largest component above Otsu's threshold.
  out.intensity.convertTo(small8_, CV_8U, 255.0);
  cv::threshold(small8_, out.mask, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
  const int n = cv::connectedComponentsWithStats(out.mask, labels_, stats_, centroids_, 8, CV_32S);
  int best = 0, best_area = 0;
  for (int i = 1; i < n; ++i) {
    const int a = stats_.at<int>(i, cv::CC_STAT_AREA);
    if (a > best_area) best_area = a, best = i;
  }
  if (best == 0 || best_area < s_.min_area_fraction * double(small8_.total())) {
    out.failure = "no finger: largest bright component covers " +
                  std::to_string(100.0 * best_area / double(small8_.total())) + "% of the image";
    return;
  }
  cv::compare(labels_, best, out.mask, cv::CMP_EQ);
  // Close pinholes (dark pores, noise) so the mask is the silhouette.
  cv::morphologyEx(out.mask, out.mask, cv::MORPH_CLOSE, cv::getStructuringElement(cv::MORPH_ELLIPSE, {5, 5}));
  out.intensity.setTo(0, out.mask == 0);

  // The pose needs the silhouette only: pad the frame with background so a finger close to
  // the border (its crop running off the image) still has one; a tip on the border fails.
  constexpr int kPad = 16;
  cv::copyMakeBorder(small8_, padded_, kPad, kPad, kPad, kPad, cv::BORDER_CONSTANT, cv::Scalar(0));
  Eigen::VectorXd dummy(4);
  const Registration r = pose_.run(padded_, dummy);
  if (!r.ok) {
    out.failure = r.failure;
    return;
  }
  const cv::Point2d off(kPad, kPad);
  const cv::Point2d tl = cv::Point2d(r.crop_corners[0]) - off, tr = cv::Point2d(r.crop_corners[1]) - off;
  const cv::Point2d br = cv::Point2d(r.crop_corners[2]) - off, bl = cv::Point2d(r.crop_corners[3]) - off;
  const cv::Point2d tip = 0.5 * (tl + tr), base = 0.5 * (bl + br);
  if (tip.x < 1 || tip.y < 1 || tip.x > small8_.cols - 2 || tip.y > small8_.rows - 2) {
    out.failure = "finger tip at the image edge (finger not fully in view)";
    return;
  }
  cv::Point2d d = tip - base, v = tr - tl;
  d *= 1.0 / std::hypot(d.x, d.y);
  v *= 1.0 / std::hypot(v.x, v.y);
  out.pose = {tip, d, v, r.width_px};
  out.ok = true;
}

}  // namespace nf::direction
