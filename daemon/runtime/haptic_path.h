#pragma once
// The control thread's haptic path (issue 8): every tick, after the force read,
//   program setpoint → Controller (PIV + FF) → Supervisor → HapticDevice::command
// with the supervisor seeing the latest force sample and its time (staleness), the device's
// state (faults, position), the main thread's heartbeat and the e-stop. Anything thrown in
// the control path goes to Supervisor::on_exception; the supervisor then ramps the force to
// zero (≤ ramp_down_s) and asks for the landing, which this path does on the same tick.
//
// Ownership of the device, controller and supervisor moves between the calibration worker
// and the control thread through one atomic state (acquire/release):
//   idle     the worker's: it may engage() the device and reset() the supervisor
//   running  the control thread's: it flies the program
//   landed   the control thread's: the device has landed; a latched supervisor keeps being
//            stepped (zero command) so calibrate_clear can judge whether its condition persists
// request_release() (worker) turns landed back into idle at the next tick.
//
// tick() does not allocate, lock, log or throw (an injected fault throws and is caught, as a
// real bug in the path would). Each tick is pushed to a ring for the worker (CalTick).
#include <atomic>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "daemon/runtime/spsc_ring.h"
#include "control/controller.h"
#include "drivers/haptic/estop.h"
#include "drivers/haptic/haptic_device.h"
#include "drivers/haptic/haptic_device.h"
#include "control/safety/supervisor.h"
#include "control/trajectory.h"
#include "common/force.h"

namespace nf::drivers {
class ContactSink;
}

namespace nf::rt {

// landing: the program has ended and the controller's gains ramp down; done: the tick the
// device landed on (and the program's end, for Program::at).
enum class CalPhase : uint8_t { none, engage, calibration, validation, rest, unload, landing, done };
const char* to_string(CalPhase p) noexcept;

// A run's setpoints, played back to back from t = 0: a hold at the preload while the
// controller's gains ramp up (engage), then the segments. Immutable while flown.
struct Program {
  struct Segment {
    haptic::Trajectory traj;
    CalPhase phase{};
    int index_base{};   // the phase's setpoint index of traj's setpoint 0
    double start_s{};   // from the program's start. Unit: [s]
  };
  Eigen::Vector3d preload{Eigen::Vector3d::Zero()};  // Unit: [N]
  double engage_s{};                                 // Unit: [s]
  std::vector<Segment> segments;

  // Appends a segment after the last one.
  void add(haptic::Trajectory t, CalPhase phase, int index_base);
  double duration_s() const noexcept;

  struct At {
    Eigen::Vector3d force{Eigen::Vector3d::Zero()};
    CalPhase phase{CalPhase::done};
    int index{-1};                                          // phase's setpoint index
    haptic::Trajectory::Phase sp{haptic::Trajectory::Phase::done};
  };
  At at(double t_s) const noexcept;
};

// What a calibration run flies (docs/calibration.md): the calibration setpoints from
// cal_from on, a break (a hold at the preload for break_s) after every break_every
// calibration setpoints counted from setpoint 0 (so a resumed run keeps the schedule; none
// after the last), the validation setpoints from val_from on, and an unload to the preload.
struct ProgramPlan {
  Eigen::Vector3d preload{Eigen::Vector3d::Zero()};  // Unit: [N]
  double engage_s{};                                 // Unit: [s]
  std::vector<Eigen::Vector3d> cal_points, val_points;  // Unit: [N]
  int cal_from{}, val_from{};
  double ramp_s{}, hold_s{};                         // Unit: [s]
  double rate_n_per_s{};                             // ramp rate ceiling. Unit: [N/s]
  int break_every{};                                 // 0: no breaks
  double break_s{};                                  // Unit: [s]
  double break_ramp_s = 0.5, unload_ramp_s = 0.5, unload_hold_s = 0.3;  // Unit: [s]
};
Program make_program(const ProgramPlan& plan);

// One control tick, for the worker (progress, setpoint events, stop trace, tick log).
struct CalTick {
  int64_t t_ns{};
  double desired[3]{};    // program setpoint. Unit: [N]
  double command[3]{};    // supervisor output sent to the device. Unit: [N]
  double measured[3]{};   // latest force sample. Unit: [N]
  double contact[3]{};    // sim: the plant's true contact force (NaN for a real device). Unit: [N]
  int64_t sample_t_ns{};  // the force sample's time
  int32_t index{-1};
  CalPhase phase{CalPhase::none};
  uint8_t sp_phase{};     // haptic::Trajectory::Phase
  uint8_t sup_state{};    // haptic::Supervisor::State
  uint8_t reason{};       // haptic::StopReason
  bool engaged{};
};

class HapticPath {
 public:
  enum class State : uint8_t { idle, running, landed };

  // dev outlives the path. history: where the device's true contact force is published
  // every tick when it knows one (the sim plant: HapticDevice::true_contact_force), else
  // zero; null: nowhere.
  HapticPath(haptic::HapticDevice& dev, const haptic::ControllerSettings& cs, const haptic::SupervisorSettings& ss,
             drivers::ContactSink* history, size_t ring = 16384);

  // ---- control thread ----
  // wake_ns: when the loop got this tick's read back; sample: the force sample read this
  // tick (null: none arrived). The control instant is the sample's time (else wake_ns).
  void tick(int64_t wake_ns, const ForceSample* sample) noexcept;

  // ---- worker (state idle) ----
  haptic::HapticDevice& device() noexcept { return dev_; }
  haptic::Supervisor& supervisor() noexcept { return sup_; }
  // The device engaged, the program built: hand over and fly it from now_ns.
  void start(const Program* program, int64_t now_ns) noexcept;
  // landed → idle at the next tick (wait for state() == idle).
  void request_release() noexcept { release_req_.store(true, std::memory_order_release); }

  // ---- any thread ----
  State state() const noexcept { return state_.load(std::memory_order_acquire); }
  void request_stop() noexcept { sup_.request_stop(); }
  void heartbeat(int64_t t_ns) noexcept { sup_.heartbeat(t_ns); }
  void set_estop_source(const haptic::UsbEStop* e) noexcept { estop_src_.store(e, std::memory_order_release); }
  // Test hook: the next tick's controller call throws.
  void inject_exception() noexcept { inject_exception_.store(true, std::memory_order_release); }
  // Whether the supervisor holds a latch (published by the control thread).
  bool latched() const noexcept { return latched_.load(std::memory_order_acquire); }
  // Clear: ask, then wait for clear_generation() to move; the result is clear_result().
  void request_clear() noexcept { clear_req_.store(true, std::memory_order_release); }
  uint64_t clear_generation() const noexcept { return clear_gen_.load(std::memory_order_acquire); }
  haptic::Supervisor::ClearResult clear_result() const noexcept {
    return static_cast<haptic::Supervisor::ClearResult>(clear_result_.load(std::memory_order_acquire));
  }
  // The clear refusal's text (valid after clear_generation() moved, until the next request).
  const char* clear_text() const noexcept { return clear_text_; }
  // The latched reason's text (valid while latched(), until a clear).
  const char* reason_text() const noexcept { return reason_text_; }
  haptic::StopReason reason() const noexcept { return static_cast<haptic::StopReason>(reason_.load(std::memory_order_acquire)); }
  // Ticks lost because the worker did not drain the ring.
  uint64_t tick_drops() const noexcept { return ticks_.drops(); }
  SpscRing<CalTick>& ticks() noexcept { return ticks_; }
  const haptic::ControllerSettings& controller_settings() const noexcept { return ctrl_.settings(); }

 private:
  void land() noexcept;

  haptic::HapticDevice& dev_;
  drivers::ContactSink* history_;
  haptic::Controller ctrl_;
  haptic::Supervisor sup_;
  SpscRing<CalTick> ticks_;
  std::atomic<State> state_{State::idle};
  std::atomic<const Program*> program_{nullptr};
  std::atomic<bool> release_req_{false}, clear_req_{false}, inject_exception_{false}, latched_{false};
  std::atomic<const haptic::UsbEStop*> estop_src_{nullptr};
  std::atomic<uint64_t> clear_gen_{0};
  std::atomic<uint8_t> clear_result_{0}, reason_{0};
  char clear_text_[288]{};
  char reason_text_[192]{};
  // Control thread only.
  int64_t t0_ns_{};
  int64_t last_ns_{};
  int64_t last_t_ns_{};  // the last control instant (monotonic)
  bool ctrl_disengaging_{false};
  Eigen::Vector3d meas_{Eigen::Vector3d::Zero()};
  int64_t meas_t_ns_{};
  bool have_sample_{false};
};

}  // namespace nf::rt
