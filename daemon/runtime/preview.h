#pragma once
// The `frames` topic (docs/protocol.md): at most `fps` JPEG previews per second of the
// latest camera frame, downscaled to at most `max_width` px wide, with the registration
// box when the frame was registered. For `nailforce view` (docs/view.md).
//
// offer() runs on the estimator thread and costs a comparison unless someone subscribed
// and a preview is due; then it copies the image into the one pending slot (a newer frame
// replaces an older one not yet encoded). Scaling, JPEG encoding (OpenCV) and base64 run
// on the preview's own thread (`nf-preview`), never on the control or estimator thread.
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <thread>

#include <opencv2/core.hpp>

#include "daemon/runtime/frame_result.h"
#include "drivers/camera/frame.h"

namespace nf::rt {

class Preview {
 public:
  // `publish` gets one complete message line (JSON + '\n'), on the preview thread.
  using Publish = std::function<void(std::string line)>;
  Preview(int fps, int max_width, Publish publish);
  ~Preview();
  Preview(const Preview&) = delete;
  Preview& operator=(const Preview&) = delete;

  void set_wanted(bool on) { wanted_.store(on, std::memory_order_relaxed); }
  void offer(const FrameResult& r, const camera::Frame& f);
  uint64_t encoded() const { return encoded_.load(std::memory_order_relaxed); }

 private:
  struct Pending {
    cv::Mat image;
    camera::PixelFormat format{};
    FrameResult result;
  };
  void run(std::stop_token st);

  const int fps_, max_width_;
  Publish publish_;
  std::atomic<bool> wanted_{false};
  std::atomic<uint64_t> encoded_{0};
  int64_t last_t_ns_ = INT64_MIN;  // estimator thread only
  std::mutex m_;
  std::condition_variable_any cv_;
  Pending pending_;
  bool has_pending_ = false;
  std::jthread thread_;
};

// RFC 4648 base64 (with padding).
std::string base64_encode(const unsigned char* data, size_t n);

}  // namespace nf::rt
