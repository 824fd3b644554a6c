#include "drivers/camera/sim_camera.h"

#include <cmath>

#include "common/settings.h"

namespace nf::camera {

SimSettings parse_sim_settings(const toml::table& t) {
  Settings r(t, "camera.sim");
  SimSettings s;
  s.fps = r.number("fps", s.fps, 1, 500, "1/s");
  s.width = int(r.integer("width", s.width, 32, 8192));  // 32: the phantom renderer's least
  s.height = int(r.integer("height", s.height, 32, 8192));
  s.output = r.choice("output", s.output, {"rgb", "green"});
  s.exposure_us = r.number("exposure_us", s.exposure_us, 1, 1e6, "us");
  if (s.exposure_us * 1e-6 > 1.0 / s.fps)
    r.refuse("exposure_us", "at most one frame period (" + std::to_string(1e6 / s.fps) + " us)");
  s.pool_frames = int(r.integer("pool_frames", s.pool_frames, 2, 256));
  r.finish();
  return s;
}

SimCamera::SimCamera(SimSettings s, const CameraDeps& deps)
    : s_(std::move(s)), clock_(deps.clock != nullptr ? deps.clock : &own_clock_),
      renderer_(deps.renderer) {
  const PixelFormat f = s_.output == "rgb" ? PixelFormat::kRgb8 : PixelFormat::kMono8;
  pool_ = FramePool::create(size_t(s_.pool_frames),
                            size_t(s_.width) * size_t(s_.height) * bytes_per_pixel(f));
}

SimCamera::~SimCamera() { stop(); }

void SimCamera::run(std::stop_token st) {
  const PixelFormat fmt = s_.output == "rgb" ? PixelFormat::kRgb8 : PixelFormat::kMono8;
  const double period_ns = 1e9 / s_.fps;
  const int64_t t0 = clock_->now_ns();
  for (uint64_t k = 0; !st.stop_requested(); ++k) {
    // Absolute deadlines: no drift accumulates over a long run.
    const int64_t t = t0 + int64_t(std::llround(double(k) * period_ns));
    clock_->sleep_until(t);
    if (st.stop_requested()) break;
    FrameHandle h = acquire_or_drop();
    if (!h) continue;
    Frame& f = *h;
    f.frame_id = k;
    f.device_t_ns = t;
    f.mid_exposure_t_ns = t;
    f.exposure_us = s_.exposure_us;
    f.status = FrameStatus::kOk;
    h.shape(s_.width, s_.height, fmt);
    if (renderer_) {
      renderer_(t, f.image);
    } else {
      // Test ramp that moves one pixel per frame.
      for (int y = 0; y < f.height; ++y) {
        uint8_t* row = f.image.ptr<uint8_t>(y);
        const int n = f.width * f.image.channels();
        for (int i = 0; i < n; ++i) row[i] = uint8_t((i / f.image.channels() + y + int(k)) & 0xff);
      }
    }
    f.host_t_ns = clock_->now_ns();
    deliver(std::move(h));
  }
}

namespace {
std::unique_ptr<Camera> make_sim(const toml::table& t, const CameraDeps& deps) {
  return std::make_unique<SimCamera>(parse_sim_settings(t), deps);
}
}  // namespace

}  // namespace nf::camera

NF_REGISTER_CAMERA(sim, &nf::camera::make_sim, &nf::camera::parse_sim_settings)
