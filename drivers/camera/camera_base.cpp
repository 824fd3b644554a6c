#include "drivers/camera/camera_base.h"

#include "common/error.h"

namespace nf::camera {

const char* to_string(EventKind k) {
  switch (k) {
    case EventKind::kLost: return "lost";
    case EventKind::kReconnected: return "reconnected";
    case EventKind::kError: return "error";
    case EventKind::kEndOfStream: return "end-of-stream";
  }
  return "?";
}

const char* to_string(LinkState s) {
  switch (s) {
    case LinkState::kStopped: return "stopped";
    case LinkState::kStreaming: return "streaming";
    case LinkState::kLost: return "lost";
  }
  return "?";
}

CameraBase::~CameraBase() { stop(); }

void CameraBase::start(Sink sink, EventSink events) {
  std::lock_guard lock(lifecycle_mu_);
  if (thread_.joinable()) throw Error(std::string("camera.") + backend() + ": already started");
  if (!sink) throw Error(std::string("camera.") + backend() + ": start() needs a sink");
  sink_ = std::move(sink);
  events_ = std::move(events);
  before_start();
  set_state(LinkState::kStreaming);
  thread_ = std::jthread([this](std::stop_token st) { run(st); });
}

void CameraBase::stop() {
  std::lock_guard lock(lifecycle_mu_);
  if (!thread_.joinable()) return;
  thread_.request_stop();
  wake();
  thread_.join();
  thread_ = std::jthread();
  set_state(LinkState::kStopped);
}

CameraStatus CameraBase::status() const {
  CameraStatus s;
  s.state = state_.load(std::memory_order_acquire);
  auto& c = s.counters;
  const auto ld = [](const std::atomic<uint64_t>& a) { return a.load(std::memory_order_relaxed); };
  c.delivered = ld(counters_.delivered);
  c.completed = ld(counters_.completed);
  c.incomplete = ld(counters_.incomplete);
  c.failed = ld(counters_.failed);
  c.missing_packets = ld(counters_.missing_packets);
  c.resent_packets = ld(counters_.resent_packets);
  c.resend_requests = ld(counters_.resend_requests);
  c.underruns = ld(counters_.underruns);
  c.missing_frames = ld(counters_.missing_frames);
  c.pool_drops = ld(counters_.pool_drops);
  c.disconnects = ld(counters_.disconnects);
  c.reconnects = ld(counters_.reconnects);
  std::lock_guard lock(status_mu_);
  s.fit = fit_;
  s.last_error = last_error_;
  return s;
}

void CameraBase::deliver(FrameHandle h) {
  h->seq = seq_.fetch_add(1, std::memory_order_relaxed);
  counters_.delivered.fetch_add(1, std::memory_order_relaxed);
  if (h->status == FrameStatus::kOk)
    counters_.completed.fetch_add(1, std::memory_order_relaxed);
  else
    counters_.incomplete.fetch_add(1, std::memory_order_relaxed);
  sink_(std::move(h));
}

FrameHandle CameraBase::acquire_or_drop() {
  FrameHandle h = pool_->acquire();
  if (!h) counters_.pool_drops.fetch_add(1, std::memory_order_relaxed);
  return h;
}

void CameraBase::emit(EventKind kind, int64_t t_ns, std::string message) {
  if (kind == EventKind::kLost || kind == EventKind::kError) {
    std::lock_guard lock(status_mu_);
    last_error_ = message;
  }
  if (events_) events_(Event{kind, t_ns, std::move(message)});
}

void CameraBase::publish_fit(const TimestampFit& fit) {
  std::unique_lock lock(status_mu_, std::try_to_lock);
  if (lock.owns_lock()) fit_ = fit;
}

}  // namespace nf::camera
