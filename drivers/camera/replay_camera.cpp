#include "drivers/camera/replay_camera.h"

#include <chrono>
#include <cmath>
#include <thread>

#include "common/settings.h"
#include "daemon/session/session.h"
#include "estimator/error.h"

namespace nf::camera {

ReplaySettings parse_replay_settings(const toml::table& t) {
  Settings r(t, "camera.replay");
  ReplaySettings s;
  s.path = r.string("path", "");
  if (s.path.empty()) r.refuse("path", "a session file (*.h5) or import directory");
  s.speed = r.number("speed", s.speed, 0, 100);
  if (s.speed > 0 && s.speed < 0.01) r.refuse("speed", "0 (as fast as possible) or 0.01..100");
  s.loop = r.boolean("loop", s.loop);
  s.pool_frames = int(r.integer("pool_frames", s.pool_frames, 2, 256));
  r.finish();
  return s;
}

ReplayCamera::ReplayCamera(ReplaySettings s, const CameraDeps& deps)
    : s_(std::move(s)), clock_(deps.clock != nullptr ? deps.clock : &own_clock_) {
  session_ = std::make_unique<session::Session>(session::open_session(s_.path));
  const session::Session& ss = *session_;
  if (ss.frame_count() == 0) throw Error("camera.replay.path = \"" + s_.path + "\": no frames");
  if (ss.channels == 3 && ss.depth_bits == 8)
    format_ = PixelFormat::kRgb8;
  else if (ss.channels == 1 && ss.depth_bits == 8)
    format_ = PixelFormat::kMono8;
  else if (ss.channels == 1 && ss.depth_bits == 16)
    format_ = PixelFormat::kMono16;
  else
    throw Error("camera.replay.path = \"" + s_.path + "\": frames of " +
                std::to_string(ss.channels) + " channels at " + std::to_string(ss.depth_bits) +
                " bits cannot be replayed (expected RGB8, Mono8 or Mono16)");
  pool_ = FramePool::create(size_t(s_.pool_frames),
                            size_t(ss.width) * size_t(ss.height) * bytes_per_pixel(format_));
}

ReplayCamera::~ReplayCamera() { stop(); }

size_t ReplayCamera::frame_count() const { return session_->frame_count(); }

void ReplayCamera::run(std::stop_token st) {
  const session::Session& ss = *session_;
  const size_t n = ss.frame_count();
  int64_t start = clock_->now_ns();
  uint64_t id = 0;
  for (size_t i = 0; !st.stop_requested(); ++i, ++id) {
    if (i == n) {
      if (!s_.loop) {
        emit(EventKind::kEndOfStream, clock_->now_ns(),
             "camera.replay: end of " + s_.path + " after " + std::to_string(n) + " frames");
        break;
      }
      i = 0;
      start = clock_->now_ns() + (n > 1 ? (ss.frame_t_ns[n - 1] - ss.frame_t_ns[0]) / int64_t(n - 1) : 0);
    }
    int64_t t = clock_->now_ns();
    if (s_.speed > 0) {
      t = start + int64_t(std::llround(double(ss.frame_t_ns[i] - ss.frame_t_ns[0]) / s_.speed));
      clock_->sleep_until(t);
    }
    FrameHandle h;
    if (s_.speed > 0) {
      h = acquire_or_drop();
      if (!h) continue;
    } else {
      while (!(h = pool_->acquire()) && !st.stop_requested())
        std::this_thread::sleep_for(std::chrono::microseconds(200));
      if (!h) break;
    }
    Frame& f = *h;
    f.frame_id = id;
    f.device_t_ns = ss.frame_t_ns[i];
    f.mid_exposure_t_ns = t;
    f.status = FrameStatus::kInvalid;
    h.shape(ss.width, ss.height, format_);
    try {
      const cv::Mat img = ss.frames->read(i);
      if (img.rows == f.height && img.cols == f.width && img.type() == f.image.type()) {
        img.copyTo(f.image);
        f.status = FrameStatus::kOk;
      }
    } catch (const Error& e) {
      emit(EventKind::kError, clock_->now_ns(), std::string("camera.replay: ") + e.what());
    }
    if (f.status != FrameStatus::kOk) f.image = cv::Mat();
    f.host_t_ns = clock_->now_ns();
    deliver(std::move(h));
  }
}

namespace {
std::unique_ptr<Camera> make_replay(const toml::table& t, const CameraDeps& deps) {
  return std::make_unique<ReplayCamera>(parse_replay_settings(t), deps);
}
}  // namespace

}  // namespace nf::camera

NF_REGISTER_CAMERA(replay, &nf::camera::make_replay, &nf::camera::parse_replay_settings)
