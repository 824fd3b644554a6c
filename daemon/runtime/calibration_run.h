#pragma once
// The calibration run's parts shared by its stage files (private to
// daemon/runtime/calibration*.cpp; docs/calibration.md): the run (calib::Run), the worker's
// view of its Calibrator (calib::RunContext), and the stages the worker sequences:
//
//   make_run            calibrate_start checked, the resume found, the names taken (request)
//   run_prechecks       estop, camera, sensor, settle, tare, finger, device (prechecks)
//   start_recording     the session opened (or reopened for a resume); the run state
//   engage, fly         the program handed over, the ticks drained until landed (ticks)
//   fit_and_publish     frames selected, fit, validated, reported, the model live (fit)
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <future>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "daemon/runtime/calibration.h"

namespace nf::rt::calib {

// ---- calibration_config.cpp: the trajectory in the run state and the session's meta
nlohmann::json to_json(const haptic::TrajectorySettings& s);
haptic::TrajectorySettings trajectory_from_json(const nlohmann::json& j);  // throws on a missing key
nlohmann::json vec(const Eigen::Vector3d& v);

// ---- calibration_session.cpp: what the run reads back from its session file
// One setpoint whose hold completed: a row of the session's calibration events.
struct HoldWindow {
  CalPhase phase{};
  int index{};
  int64_t start_ns{}, end_ns{};
};
// The calib_setpoint events of a session file. Throws nf::Error naming the file.
std::vector<HoldWindow> read_hold_windows(const std::filesystem::path& path);

// One run: fixed at start, then progress shared with status() under Calibrator::mu_.
struct Run {
  // Fixed at start.
  std::string subject;
  haptic::TrajectorySettings traj;
  std::string method;
  bool resume = false;
  std::filesystem::path session, state_file, tick_log, model_path, report_dir;
  std::vector<Eigen::Vector3d> cal_points, val_points;
  int cal_done0 = 0, val_done0 = 0;  // completed before this run (resume)
  int break_every = 0;
  double break_s = 10;
  int64_t requested_ns = 0;
  std::string estimate;
  // Shared with status() (under Calibrator::mu_).
  CalStage stage = CalStage::starting;
  std::string message;
  std::string error;
  int cal_done = 0, val_done = 0;
  CalPhase phase = CalPhase::none;
  int index = -1;
  double elapsed_s = 0, program_s = 0;
  double tracking_rms_n = 0;   // last second of hold ticks, |f_d − f_meas|
  double hold_rms_n = 0;       // every hold tick of this run
  double truth_rms_n = NAN;    // sim: |f_d − f_true| over every hold tick
  nlohmann::json prechecks = nlohmann::json::object();
  nlohmann::json result;       // fit, validation, model
  std::atomic<bool> stop_requested{false};
};

// ---- calibration_request.cpp
// calibrate_start's parameters: an unknown one is refused (before anything else is judged).
void check_start_keys(const nlohmann::json& body);  // throws CalError
// The run calibrate_start asks for, checked against the config and the supervisor's limits,
// its files named (a resume: the newest unfinished run state's). Throws CalError.
std::shared_ptr<Run> make_run(const nlohmann::json& body, const CalibrationConfig& cfg, const CalibrationEnv& env,
                              HapticPath& path);
// <stem>.calib.json, whole or not at all (a full disk keeps the previous state). Throws nf::Error.
void write_run_state(const Run& r, bool completed);

// The worker's view of its Calibrator: the config, the daemon, the haptic path and the
// status the main thread reads. Every wait is on env.clock.
class RunContext {
 public:
  RunContext(const CalibrationConfig& c, const CalibrationEnv& e, HapticPath& p, Run& run, std::mutex& mu,
             const std::atomic<bool>& abort, std::unique_ptr<haptic::UsbEStop>& es, nlohmann::json& last_stop,
             std::function<nlohmann::json()> status)
      : cfg(c), env(e), path(p), clock(*e.clock), r(run), estop(es), mu_(mu), abort_(abort), last_stop_(last_stop),
        status_(std::move(status)) {}

  const CalibrationConfig& cfg;
  const CalibrationEnv& env;
  HapticPath& path;
  Clock& clock;
  Run& r;
  std::unique_ptr<haptic::UsbEStop>& estop;  // opened at the first run's prechecks
  bool recording = false;                    // the run's session is being recorded

  // f() under the status mutex.
  template <class F>
  void set(F&& f) {
    std::lock_guard lock(mu_);
    f();
  }
  // The new stage: status, the log, the status topic's "calibrate" event.
  void stage(CalStage s, const std::string& msg);
  void fail(const std::string& why);  // stage failed, with the error
  void set_last_stop(const nlohmann::json& j);
  nlohmann::json status() const { return status_(); }
  // The Calibrator is going away (its destructor), or calibrate_stop was asked.
  bool abort_requested() const { return abort_.load(); }
  bool aborted() const { return abort_.load() || r.stop_requested.load(); }
  // On the clock: for ms; until pred() or ms have passed, looking every poll_ms (returns pred()).
  void wait_ms(double ms);
  template <class Pred>
  bool wait_for(Pred pred, double ms, double poll_ms) {
    const int64_t deadline = clock.now_ns() + int64_t(ms * 1e6);
    while (!pred()) {
      const int64_t now = clock.now_ns();
      if (now >= deadline) return pred();
      clock.wait_until(std::min(deadline, now + int64_t(poll_ms * 1e6)));
    }
    return true;
  }
  // A reply from the recorder (its callback, any thread), waited for on the clock.
  using Reply = std::pair<bool, nlohmann::json>;
  bool wait_reply(std::future<Reply>& f, double ms) {
    return wait_for([&] { return f.wait_for(std::chrono::seconds(0)) == std::future_status::ready; }, ms, 5);
  }

 private:
  std::mutex& mu_;
  const std::atomic<bool>& abort_;
  nlohmann::json& last_stop_;
  std::function<nlohmann::json()> status_;
};

// ---- calibration_prechecks.cpp: each check into r.prechecks; the first that fails throws
// nf::Error("precheck NAME: detail"). The sim rig's contact is already the plant's.
void run_prechecks(RunContext& ctx);

// ---- calibration.cpp: the recorder hand-shake (env.record_start / record_stop, 10 s each)
void start_recording(RunContext& ctx);  // and the run state, not completed
void stop_recording(RunContext& ctx);   // no-op when not recording

// ---- calibration_ticks.cpp
// The program the control thread flies: preload, engage, the setpoints from where the run
// stands, breaks, validation, unload (make_program, haptic_path.h).
Program make_run_program(const RunContext& ctx);
// How a flight ended.
struct Flight {
  bool latched = false;   // a supervisor stop (any reason, the operator's too)
  std::string lost;       // the worker stopped it: "camera lost: ..." / "recording stopped: ..."
};
// Stage engaging: the device engaged, `prog` handed to the control thread (it must outlive
// the flight), calib_start recorded; then stage running. Returns the program's start time.
int64_t engage(RunContext& ctx, const Program& prog);
// Drains the control thread's ticks until the device has landed: the tick log, the setpoint
// events and progress, the camera and recording watches; a supervisor stop's trace into
// last_stop and the session.
Flight fly(RunContext& ctx, int64_t t_start);

// ---- calibration_fit.cpp: the session registered, the fit frames selected, fit, validated,
// the model and report written, the model loaded live. Returns status.result. Throws nf::Error.
nlohmann::json fit_and_publish(RunContext& ctx);

}  // namespace nf::rt::calib
