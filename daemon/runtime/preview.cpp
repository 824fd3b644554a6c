#include "daemon/runtime/preview.h"

#include <pthread.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "daemon/runtime/log.h"

namespace nf::rt {

std::string base64_encode(const unsigned char* d, size_t n) {
  static const char* k = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string o;
  o.reserve((n + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < n; i += 3) {
    const uint32_t v = uint32_t(d[i]) << 16 | uint32_t(d[i + 1]) << 8 | d[i + 2];
    o += k[v >> 18], o += k[(v >> 12) & 63], o += k[(v >> 6) & 63], o += k[v & 63];
  }
  if (i + 1 == n) {
    const uint32_t v = uint32_t(d[i]) << 16;
    o += k[v >> 18], o += k[(v >> 12) & 63], o += "==";
  } else if (i + 2 == n) {
    const uint32_t v = uint32_t(d[i]) << 16 | uint32_t(d[i + 1]) << 8;
    o += k[v >> 18], o += k[(v >> 12) & 63], o += k[(v >> 6) & 63], o += '=';
  }
  return o;
}

Preview::Preview(int fps, int max_width, Publish publish)
    : fps_(fps), max_width_(max_width), publish_(std::move(publish)) {
  if (fps_ > 0) thread_ = std::jthread([this](std::stop_token st) { run(st); });
}

Preview::~Preview() {
  if (thread_.joinable()) {
    thread_.request_stop();
    cv_.notify_all();
    thread_.join();
  }
}

void Preview::offer(const FrameResult& r, const camera::Frame& f) {
  if (fps_ <= 0 || !wanted_.load(std::memory_order_relaxed) || f.image.empty()) return;
  // Rate on the frames' own clock (mid-exposure), so it does not depend on delivery jitter.
  if (last_t_ns_ != INT64_MIN && r.frame_t_ns - last_t_ns_ < 1'000'000'000 / fps_ - 2'000'000) return;
  last_t_ns_ = r.frame_t_ns;
  {
    std::lock_guard lk(m_);
    f.image.copyTo(pending_.image);  // the pool buffer goes back to the camera after this call
    pending_.format = f.format;
    pending_.result = r;
    has_pending_ = true;
  }
  cv_.notify_one();
}

void Preview::run(std::stop_token st) {
  pthread_setname_np(pthread_self(), "nf-preview");
  Pending p;
  cv::Mat bgr, small;
  std::vector<unsigned char> jpeg;
  const std::vector<int> params = {cv::IMWRITE_JPEG_QUALITY, 80};
  for (;;) {
    {
      std::unique_lock lk(m_);
      cv_.wait(lk, st, [&] { return has_pending_; });
      if (st.stop_requested()) return;
      std::swap(p, pending_);
      has_pending_ = false;
    }
    try {
      const cv::Mat& img = p.image;
      if (p.format == camera::PixelFormat::kRgb8) cv::cvtColor(img, bgr, cv::COLOR_RGB2BGR);
      else if (p.format == camera::PixelFormat::kMono16) img.convertTo(bgr, CV_8U, 1.0 / 256.0);
      else bgr = img;
      const double s = bgr.cols > max_width_ ? double(max_width_) / bgr.cols : 1.0;
      if (s < 1.0) cv::resize(bgr, small, cv::Size(), s, s, cv::INTER_AREA);
      else small = bgr;
      if (!cv::imencode(".jpg", small, jpeg, params)) continue;
      const FrameResult& r = p.result;
      nlohmann::json roi = nullptr;
      if (r.has_roi) {
        nlohmann::json corners = nlohmann::json::array();
        for (int i = 0; i < 4; ++i) corners.push_back({r.roi_corners[2 * i] * s, r.roi_corners[2 * i + 1] * s});
        roi = {{"corners", corners},  // crop box: tip-left, tip-right, base-right, base-left
               {"centroid", {r.roi_cx * s, r.roi_cy * s}},
               {"axis_deg", r.roi_axis_deg},
               {"width_px", r.roi_width_px * s}};
      }
      nlohmann::json j = {{"type", "frame"},
                          {"seq", r.seq},
                          {"frame_id", r.frame_id},
                          {"t_ns", r.frame_t_ns},
                          {"width", small.cols},
                          {"height", small.rows},
                          {"scale", s},
                          {"roi", roi},
                          {"force", r.predicted() ? nlohmann::json{r.force[0], r.force[1], r.force[2]}
                                                  : nlohmann::json(nullptr)},
                          {"jpeg_b64", base64_encode(jpeg.data(), jpeg.size())}};
      std::string line = j.dump();
      line.push_back('\n');
      encoded_.fetch_add(1, std::memory_order_relaxed);
      publish_(std::move(line));
    } catch (const std::exception& e) {
      log_limited("preview", Level::warning, "preview: cannot encode frame: %s", e.what());
    }
  }
}

}  // namespace nf::rt
