#pragma once
// `nailforce calibrate` in the daemon (issue 8, docs/calibration.md): one unattended, safe
// run — prechecks, engage, the calibration grid, the held-out validation points, disengage,
// everything recorded in one session, fit, validate, report, model live.
//
// Threads. The Calibrator's public calls are the main thread's (the control socket's
// calibrate_* commands, the 20 ms timer); the run itself is a worker thread (prechecks,
// engage, draining the control thread's ticks, the fit), so the main epoll thread never
// waits on it. The control thread flies the program (haptic_path.h). Status is a snapshot
// under a mutex (never touched by the control thread). Every wait of the worker is on
// CalibrationEnv::clock (Clock::wait_until), so a test drives a whole run on a ManualClock.
//
// Files: calibration.cpp (these calls, the worker that sequences the stages),
// calibration_config.cpp, calibration_request.cpp (calibrate_start, resume, run state),
// calibration_prechecks.cpp, calibration_ticks.cpp (flying: tick log, progress, stop trace),
// calibration_fit.cpp (frame selection, fit, validate, report, model live),
// calibration_session.cpp (reading the run's session); calibration_run.h is theirs.
#include <atomic>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include <nlohmann/json.hpp>
#include <toml++/toml.h>

#include "daemon/runtime/haptic_path.h"
#include "common/clock.h"
#include "control/controller.h"
#include "drivers/haptic/estop.h"
#include "control/safety/supervisor.h"
#include "control/trajectory.h"

namespace nf::drivers {
class SimWorld;
}

namespace nf::rt {

// [haptic], [estop] and [calibrate] (docs/daemon.md). Validated like the rest of the file.
struct CalibrationConfig {
  bool enabled = false;              // a [haptic] table is present
  toml::table haptic;                // [haptic] as written (the device factory reads it)
  std::string backend;               // haptic.backend
  haptic::ControllerSettings controller;
  haptic::SupervisorSettings supervisor;
  bool estop_configured = false;     // an [estop] table is present
  haptic::EStopSettings estop;
  haptic::TrajectorySettings trajectory;  // [calibrate.trajectory]
  std::string method = "auto";       // offline fit method (daemon/offline/pipeline.h)
  std::string fit_frames = "hold_end";  // "hold_end" | "all"
  double hold_end_ms = 100;          // hold_end: frames whose exposure lies in the last ... of a hold
  std::string resolution = "20x20";  // registered image size
  double engage_s = 2.5;             // hold at the preload while the gains ramp up. Unit: [s]
  double preload_n = 0;              // contact preload fz; 0: trajectory.fz_min_n. Unit: [N]
  int break_every = 0;               // a break after every N calibration setpoints; 0: none
  double break_s = 10;               // each break (a hold at the preload). Unit: [s]
  double settle_s = 1.0;             // plate clear before the tare (tissue relaxes). Unit: [s]
  int tare_samples = 100;
  double sensor_fresh_ms = 50;       // precheck: the newest force sample is at most this old
  double min_registered = 0.8;       // precheck: fraction of recent frames registered
  // During a run: no frame processed for this long stops the run safely (supervisor ramp,
  // landing; resumable). 0: off. Unit: [ms]
  double camera_timeout_ms = 1000;
  bool report = true;                // write the report directory next to the session
};

// Reads the three tables of the daemon's file (absent [haptic]: enabled = false). Throws
// nf::Error naming the dotted key.
CalibrationConfig parse_calibration_config(const toml::table& root);

// What the run needs from the daemon. Every function may be called from the worker thread.
struct CalibrationEnv {
  Clock* clock = nullptr;
  std::filesystem::path session_dir;
  std::function<bool()> camera_streaming;
  std::function<int64_t()> last_sample_t_ns;
  std::function<void(int)> request_tare;
  std::function<uint64_t()> tare_generation;
  std::function<uint64_t()> frames_processed;
  std::function<uint64_t()> frames_unregistered;
  // Start recording `path` (append: reopen an existing session and add to it); `done` on
  // any thread.
  std::function<void(const std::filesystem::path&, const nlohmann::json& meta, bool append,
                     std::function<void(bool, const nlohmann::json&)>)> record_start;
  std::function<void(std::function<void(bool, const nlohmann::json&)>)> record_stop;
  // "" while the run's recording goes on; else why the recorder stopped it (disk full).
  std::function<std::string()> recording_lost;
  std::function<void(int64_t, const nlohmann::json&)> event;     // to the session's /events
  std::function<void(const nlohmann::json&)> broadcast;          // a status-topic message
  std::function<std::string(const std::filesystem::path&)> load_model;  // returns the model id; throws
  int64_t exposure_ns = 8'000'000;         // the camera's exposure (hold-end frame selection). Unit: [ns]
  drivers::SimWorld* sim = nullptr;        // the simulated world: its contact switch (null: real finger)
};

// A run's stage: `calibrate_status.state` ("idle": no run yet) and the status topic's
// `"event": "calibrate"` stage. prechecks → engaging → running → fitting → done; a run ends
// done, stopped (a safety or operator stop: resumable) or failed.
enum class CalStage : uint8_t { idle, starting, prechecks, engaging, running, fitting, done, stopped, failed };
const char* to_string(CalStage s) noexcept;
// done, stopped, failed (and idle): no run in progress.
bool finished(CalStage s) noexcept;

namespace calib {
struct Run;         // calibration_run.h
class RunContext;
}  // namespace calib

struct CalError {
  std::string code;     // protocol error code: invalid_value, busy, latched, not_found, failed
  std::string message;
};

class Calibrator {
 public:
  Calibrator(const CalibrationConfig& cfg, CalibrationEnv env, HapticPath& path);
  ~Calibrator();  // aborts a run (safe stop) and joins
  Calibrator(const Calibrator&) = delete;
  Calibrator& operator=(const Calibrator&) = delete;

  // ---- main thread ----
  // calibrate_start's body. Returns the reply's result; throws CalError.
  nlohmann::json start(const nlohmann::json& body);
  // calibrate_stop: the supervisor's operator stop (safe ramp-down), then disengage.
  nlohmann::json stop();
  nlohmann::json status() const;
  // calibrate_clear: asks the control thread; done(ok, result-or-error) from on_timer.
  void clear(std::function<void(bool, const nlohmann::json&)> done);
  // Every main-thread timer tick: the supervisor's heartbeat, pending clears.
  void on_timer(int64_t now_ns);
  bool active() const;
  // Test hook: the next control tick throws in the control path.
  void inject_exception() { path_.inject_exception(); }

 private:
  void worker(std::shared_ptr<calib::Run> run);
  // The stages, in order; throws on a failure. prog: the program flown (the caller's, so it
  // outlives the landing after a failure).
  void sequence(calib::RunContext& ctx, Program& prog);

  CalibrationConfig cfg_;
  CalibrationEnv env_;
  HapticPath& path_;
  std::unique_ptr<haptic::UsbEStop> estop_;
  std::thread thread_;
  std::atomic<bool> abort_{false};
  mutable std::mutex mu_;
  std::shared_ptr<calib::Run> run_;  // the current or last run (status)
  nlohmann::json last_stop_;       // the last safety stop (reason, ramp, trace)
  struct PendingClear {
    uint64_t gen;
    int64_t deadline_ns;
    std::function<void(bool, const nlohmann::json&)> done;
  };
  std::optional<PendingClear> clear_;
};

// Reads a calibration run's session file the way --resume does (its calib_setpoint
// events), for the probe child (file_probe.h: `nailforced --probe calibration-session
// PATH`): a damaged file that hangs or crashes libhdf5 does so in the child. Throws
// nf::Error naming the file.
void read_calibration_session(const std::filesystem::path& path);

}  // namespace nf::rt
