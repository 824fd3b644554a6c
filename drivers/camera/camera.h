#pragma once
// Camera role: one interface every camera backend implements (docs/drivers-camera.md).
//
// Lifecycle calls — make_camera(), start(), stop() — may block for seconds and throw
// nf::Error. Once started, the backend's own acquisition thread hands each frame to the
// sink as a FrameHandle that owns one preallocated pool buffer; releasing the handle
// returns the buffer. Nothing waits on a slow consumer: when every pool buffer is still
// held, the new frame is dropped and counted (CameraCounters::pool_drops).
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <opencv2/core.hpp>
#include <toml++/toml.h>

#include "drivers/camera/frame.h"
#include "drivers/camera/frame_pool.h"
#include "common/clock.h"

namespace nf {
class ReplayTimeline;  // drivers/replay_timeline.h
}

namespace nf::camera {

// Called on the driver's acquisition thread for every frame. Must return quickly (it
// delays the next frame); move the handle into a queue and return.
using Sink = std::function<void(FrameHandle)>;

enum class EventKind : uint8_t {
  kLost,         // device stopped delivering (control lost, frame gap, device error)
  kReconnected,  // device objects rebuilt, frames flowing again
  kError,        // a recoverable problem (reconnect attempt failed, control refused)
  kEndOfStream,  // replay reached the end of the session
};
const char* to_string(EventKind k);

struct Event {
  EventKind kind{};
  int64_t t_ns{};  // host CLOCK_MONOTONIC (or the injected clock) when detected. Unit: [ns]
  std::string message;
};
// Called on the driver thread, rarely (state changes only).
using EventSink = std::function<void(const Event&)>;

// Totals since construction; never reset by a reconnect.
struct CameraCounters {
  uint64_t delivered{};        // frames handed to the sink (any status)
  uint64_t completed{};        // frames the device delivered complete (status kOk)
  uint64_t incomplete{};       // delivered marked kIncomplete / kInvalid
  uint64_t failed{};           // backend buffer failures (Aravis n_failures)
  uint64_t missing_packets{};  // GigE packets never received
  uint64_t resent_packets{};   // GigE packets recovered by resend
  uint64_t resend_requests{};  // GigE resend requests sent
  uint64_t underruns{};        // backend had no free buffer for an incoming frame
  uint64_t missing_frames{};   // gaps in the device frame id
  uint64_t pool_drops{};       // frame dropped because every pool buffer was held
  uint64_t disconnects{};      // times the device was declared lost
  uint64_t reconnects{};       // times streaming resumed after a loss
};

enum class LinkState : uint8_t { kStopped, kStreaming, kLost };
const char* to_string(LinkState s);

// The device-clock -> host-clock fit (timestamp_mapper.h).
struct TimestampFit {
  bool ready{};              // enough frames seen for a drift estimate
  double drift_ppm{};        // device clock rate error vs host. Unit: [ppm]
  int64_t residual_ns{};     // RMS of the envelope points about the fitted line. Unit: [ns]
  int64_t jitter_p50_ns{};   // median host-stamp delay above the envelope. Unit: [ns]
  uint64_t resets{};         // fit restarts (device clock jumped, reconnect)
};

struct CameraStatus {
  LinkState state{};
  CameraCounters counters;
  TimestampFit fit;
  std::string last_error;  // last loss / error message, "" when none
};

// What a backend may need from the rig. Unused members may stay empty.
// Renders one simulated frame for mid-exposure time t_ns into image (preallocated,
// the configured size and type; RGB channel order or single-channel green).
using FrameRenderer = std::function<void(int64_t t_ns, cv::Mat& image)>;
struct CameraDeps {
  Clock* clock{};           // sim and replay pace on it; nullptr = host monotonic clock
  FrameRenderer renderer;   // sim only
  ReplayTimeline* replay_timeline{};  // replay: the time base shared with a force replay; null: its own
};

class Camera {
 public:
  virtual ~Camera() = default;
  Camera(const Camera&) = delete;
  Camera& operator=(const Camera&) = delete;

  virtual const char* backend() const = 0;
  // Starts the acquisition thread. Throws nf::Error if already started or if the device
  // refuses to stream.
  virtual void start(Sink sink, EventSink events = {}) = 0;
  // Stops and joins the acquisition thread; idempotent. Frames already handed out stay
  // valid until released.
  virtual void stop() = 0;
  // Thread-safe snapshot.
  virtual CameraStatus status() const = 0;

 protected:
  Camera() = default;
};

// Builds a backend from its settings table (the [camera.<name>] table). Every key is
// validated; unknown keys are refused. Throws nf::Error naming key, value, expectation.
std::unique_ptr<Camera> make_camera(std::string_view name, const toml::table& settings,
                                    const CameraDeps& deps = {});
// Reads [camera] with `backend = "<name>"` and passes [camera.<name>] to make_camera.
std::unique_ptr<Camera> make_camera_from_config(const toml::table& camera_table,
                                                const CameraDeps& deps = {});
// Parses and range-checks [camera.<name>] exactly as make_camera does, opening nothing
// (nailforced --check and every configuration load). Throws nf::Error naming the key.
void check_camera_settings(std::string_view name, const toml::table& settings);
// Validates a whole [camera] table: `backend` names a compiled-in backend, and every
// [camera.<name>] table present passes its backend's check — the selected one and any
// other kept for switching, so a typo in an unused table is refused too. Any other key of
// [camera] is refused.
void check_camera_config(const toml::table& camera_table);
// Names of the compiled-in backends, sorted.
std::vector<std::string> camera_backends();

// Backend registration (one line at the end of each backend's .cpp): the factory and the
// settings check (the backend's parser, run without opening a device).
using CameraFactory = std::unique_ptr<Camera> (*)(const toml::table&, const CameraDeps&);
using CameraSettingsCheck = void (*)(const toml::table&);
bool register_camera(const char* name, CameraFactory factory, CameraSettingsCheck check);

}  // namespace nf::camera

// Registers a backend and defines a link anchor so a static library keeps the object
// file (camera.cpp references every anchor).
// `parser`: the backend's settings parser, `Settings parse(const toml::table&)`.
#define NF_REGISTER_CAMERA(id, factory, parser)                                     \
  namespace nf::camera {                                                            \
  extern const bool kCameraAnchor_##id;                                             \
  const bool kCameraAnchor_##id = ::nf::camera::register_camera(                    \
      #id, (factory), [](const toml::table& t) { (void)(parser)(t); });             \
  }
