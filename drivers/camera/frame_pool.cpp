#include "drivers/camera/frame_pool.h"

#include <string>

#include "common/error.h"

namespace nf::camera {

const char* to_string(PixelFormat f) {
  switch (f) {
    case PixelFormat::kMono8: return "mono8";
    case PixelFormat::kMono16: return "mono16";
    case PixelFormat::kRgb8: return "rgb8";
  }
  return "?";
}

int cv_type(PixelFormat f) {
  switch (f) {
    case PixelFormat::kMono8: return CV_8UC1;
    case PixelFormat::kMono16: return CV_16UC1;
    case PixelFormat::kRgb8: return CV_8UC3;
  }
  return CV_8UC1;
}

size_t bytes_per_pixel(PixelFormat f) {
  switch (f) {
    case PixelFormat::kMono8: return 1;
    case PixelFormat::kMono16: return 2;
    case PixelFormat::kRgb8: return 3;
  }
  return 1;
}

const char* to_string(FrameStatus s) {
  switch (s) {
    case FrameStatus::kOk: return "ok";
    case FrameStatus::kIncomplete: return "incomplete";
    case FrameStatus::kInvalid: return "invalid";
  }
  return "?";
}

FrameHandle::FrameHandle(FrameHandle&& o) noexcept
    : pool_(std::move(o.pool_)), slot_(o.slot_), frame_(o.frame_) {
  o.frame_ = nullptr;
}

FrameHandle& FrameHandle::operator=(FrameHandle&& o) noexcept {
  if (this != &o) {
    reset();
    pool_ = std::move(o.pool_);
    slot_ = o.slot_;
    frame_ = o.frame_;
    o.frame_ = nullptr;
  }
  return *this;
}

void FrameHandle::reset() {
  if (frame_ != nullptr) {
    frame_ = nullptr;
    pool_->release(slot_);
    pool_.reset();
  }
}

bool FrameHandle::shape(int width, int height, PixelFormat f) {
  if (frame_ == nullptr || width <= 0 || height <= 0) return false;
  const size_t need = size_t(width) * size_t(height) * bytes_per_pixel(f);
  if (need > pool_->bytes_each()) {
    frame_->image = cv::Mat();
    return false;
  }
  frame_->width = width;
  frame_->height = height;
  frame_->format = f;
  frame_->image = cv::Mat(height, width, cv_type(f), pool_->data(slot_));
  return true;
}

std::shared_ptr<FramePool> FramePool::create(size_t count, size_t bytes_each) {
  if (count == 0 || bytes_each == 0)
    throw Error("frame pool: need at least one buffer of at least one byte (got " +
                std::to_string(count) + " x " + std::to_string(bytes_each) + " B)");
  return std::make_shared<FramePool>(count, bytes_each);
}

FramePool::FramePool(size_t count, size_t bytes_each)
    : bytes_each_(bytes_each), storage_(count * bytes_each), frames_(count) {
  free_.reserve(count);
  for (size_t i = count; i-- > 0;) free_.push_back(uint32_t(i));
}

FrameHandle FramePool::acquire() {
  uint32_t slot{};
  {
    std::lock_guard lock(mu_);
    if (free_.empty()) return {};
    slot = free_.back();
    free_.pop_back();
  }
  Frame& f = frames_[slot];
  f = Frame{};
  return FrameHandle(shared_from_this(), slot, &f);
}

size_t FramePool::free_count() const {
  std::lock_guard lock(mu_);
  return free_.size();
}

void FramePool::release(uint32_t slot) {
  frames_[slot].image = cv::Mat();
  std::lock_guard lock(mu_);
  free_.push_back(slot);  // capacity reserved: never allocates
}

}  // namespace nf::camera
