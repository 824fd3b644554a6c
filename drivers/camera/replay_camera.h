#pragma once
// Replay backend: plays a recorded session (HDF5 file or import directory, read through
// nf::session::open_session) as a camera, configured from [camera.replay].
//   speed > 0: frame i is delivered at its time on the replay time base
//              (drivers/replay_timeline.h): anchor + (t_i − origin) / speed on the injected
//              Clock (1 = recorded timing), the base shared with a force replay when the
//              factory hands one over (CameraDeps::replay_timeline); a full pool drops and
//              counts, like a real camera.
//   speed = 0: as fast as possible; the driver waits for a free pool buffer instead of
//              dropping, since nothing real is lost by waiting on a file. Alone only.
// Frames keep their recorded time in device_t_ns; mid_exposure_t_ns is the playback time
// on the Clock (so a force replay on the same time base pairs as recorded); exposure_us is
// camera.replay.exposure_us, else the session's meta.json camera.exposure_us, else 0.
#include <memory>
#include <string>

#include "drivers/camera/camera_base.h"
#include "drivers/replay_timeline.h"

namespace nf::session {
struct Session;
}

namespace nf::camera {

struct ReplaySettings {
  std::string path;          // session file (*.h5) or import directory
  double speed = 1.0;        // 0 = as fast as possible; else playback rate factor
  bool loop = false;         // start again after the last frame
  int pool_frames = 8;
  double exposure_us = 0;    // 0 = the session's meta.json camera.exposure_us (0 if absent)
  double start_delay_s = 0;  // playback starts this long after start (the time base's anchor)
};

ReplaySettings parse_replay_settings(const toml::table& t);

class ReplayCamera final : public CameraBase {
 public:
  // Opens the session (throws nf::Error from the session reader, naming the file).
  ReplayCamera(ReplaySettings s, const CameraDeps& deps);
  ~ReplayCamera() override;
  const char* backend() const override { return "replay"; }
  size_t frame_count() const;

 private:
  void run(std::stop_token st) override;
  ReplayTimeline::Member member() const;
  // Sleeps until t on the clock, in slices, so stop() is not held up by a long wait.
  void sleep_until(int64_t t, const std::stop_token& st);

  ReplaySettings s_;
  std::unique_ptr<session::Session> session_;
  Clock* clock_;
  MonotonicClock own_clock_;
  PixelFormat format_{};
  double exposure_us_ = 0;
  ReplayTimeline* shared_ = nullptr;     // the factory's, or null
  std::unique_ptr<ReplayTimeline> own_;  // made at each start when there is no shared one
  bool started_ = false;                 // a later start rejoins the shared time base
};

}  // namespace nf::camera
