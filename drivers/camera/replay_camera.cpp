#include "drivers/camera/replay_camera.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <thread>

#include "common/settings.h"
#include "session/session.h"
#include "common/error.h"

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
  s.exposure_us = r.number("exposure_us", s.exposure_us, 0, 1e6, "us");
  s.start_delay_s = r.number("start_delay_s", s.start_delay_s, 0, 3600, "s");
  r.finish();
  return s;
}

namespace {

// meta.json camera.exposure_us, 0 when the session does not say.
double meta_exposure_us(const session::Session& ss, const std::string& path) {
  const nlohmann::json& m = ss.meta;
  if (!m.is_object() || !m.contains("camera") || !m["camera"].is_object() || !m["camera"].contains("exposure_us"))
    return 0;
  const nlohmann::json& e = m["camera"]["exposure_us"];
  if (!e.is_number() || !(e.get<double>() > 0) || e.get<double>() > 1e6)
    throw Error("camera.replay.path = \"" + path + "\": meta.json camera.exposure_us = " + e.dump() +
                ": expected microseconds in (0, 1e6] (or set camera.replay.exposure_us)");
  return e.get<double>();
}

}  // namespace

ReplayCamera::ReplayCamera(ReplaySettings s, const CameraDeps& deps)
    : s_(std::move(s)), clock_(deps.clock != nullptr ? deps.clock : &own_clock_), shared_(deps.replay_timeline) {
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
  exposure_us_ = s_.exposure_us > 0 ? s_.exposure_us : meta_exposure_us(ss, s_.path);
  if (shared_ != nullptr) shared_->join(member());
  pool_ = FramePool::create(size_t(s_.pool_frames),
                            size_t(ss.width) * size_t(ss.height) * bytes_per_pixel(format_));
}

ReplayCamera::~ReplayCamera() { stop(); }

size_t ReplayCamera::frame_count() const { return session_->frame_count(); }

ReplayTimeline::Member ReplayCamera::member() const {
  const std::vector<int64_t>& t = session_->frame_t_ns;
  const size_t n = t.size();
  // The next pass starts one mean frame interval after the last frame (30 fps for one frame).
  const int64_t step = n > 1 ? (t[n - 1] - t[0]) / int64_t(n - 1) : 33'333'333;
  return {"camera.replay", t[0], t[n - 1], step, s_.speed, int64_t(std::llround(s_.start_delay_s * 1e9))};
}

void ReplayCamera::sleep_until(int64_t t, const std::stop_token& st) {
  for (int64_t now = clock_->now_ns(); now < t && !st.stop_requested(); now = clock_->now_ns())
    clock_->sleep_until(std::min(t, now + 50'000'000));
}

void ReplayCamera::run(std::stop_token st) {
  const session::Session& ss = *session_;
  const size_t n = ss.frame_count();
  ReplayTimeline* tl = shared_;
  if (tl == nullptr) {  // alone: a time base of its own, anchored at this start
    own_ = std::make_unique<ReplayTimeline>();
    own_->join(member());
    tl = own_.get();
  }
  size_t i = 0;
  uint64_t pass = 0;
  if (s_.speed > 0) {
    tl->start(*clock_);
    if (started_ && tl == shared_) {
      // Started again while the other replay plays on: rejoin where the time base is now.
      const ReplayTimeline::Position p = tl->at(clock_->now_ns());
      pass = p.pass;
      i = size_t(std::lower_bound(ss.frame_t_ns.begin(), ss.frame_t_ns.end(), p.t_ns) - ss.frame_t_ns.begin());
      if (pass > 0 && !s_.loop) i = n, pass = 0;
    }
  }
  started_ = true;
  for (uint64_t id = pass * n + i; !st.stop_requested(); ++i, ++id) {
    if (i == n) {
      if (!s_.loop) {
        emit(EventKind::kEndOfStream, clock_->now_ns(),
             "camera.replay: end of " + s_.path + " after " + std::to_string(n) + " frames");
        break;
      }
      i = 0;
      ++pass;
    }
    int64_t t = clock_->now_ns();
    if (s_.speed > 0) {
      // The frame's time on the shared time base: a late frame keeps it (it is not dropped).
      t = tl->to_clock(ss.frame_t_ns[i], pass);
      sleep_until(t, st);
      if (st.stop_requested()) break;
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
    f.exposure_us = exposure_us_;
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
