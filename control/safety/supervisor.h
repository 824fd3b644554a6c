#pragma once
// The safety supervisor (issue 8): every force command on its way to the haptic device
// passes through Supervisor::step(). It is independent of the controller — its own header,
// its own settings table, its own library (nf_safety, control/safety/), no include of controller.h —
// so a controller bug cannot switch it off. docs/haptic.md, "Supervisor", lists the rules.
//
// Always (no violation needed): the output is clamped to fz in [0, fz_max], shear inside the
// friction cone |fs| <= min(mu·fz − margin, fs_max), and a slew of at most rate_max.
// Violations latch a reason (enum + text with the values): the output then ramps linearly
// from its last value to zero within ramp_down_s (≤ 0.1 s), after which disengage is
// requested. Only clear() — an explicit operator command — unlatches, and only once the
// output is at zero and no rule is violated by the latest inputs.
//
// Threads: step(), on_exception(), clear() and reset() on the control thread; heartbeat()
// and request_stop() from any thread (atomics). step() does not allocate, lock, log or throw.
// Time is only what the caller passes in (t_ns of the tick and of the force sample).
#include <atomic>
#include <cstdint>
#include <string>

#include <Eigen/Core>
#include <toml++/toml.h>

#include "drivers/haptic/faults.h"

namespace nf::haptic {

struct SupervisorSettings {
  double fz_max_n = 10;                    // commanded normal force ceiling. Unit: [N]
  double mu = 1.0;                         // friction-cone slope the commands stay inside
  double cone_margin_n = 0.2;              // shear stays this far inside mu·fz. Unit: [N]
  double fs_max_n = 4;                     // shear ceiling. Unit: [N]
  double rate_max_n_per_s = 200;           // output slew clamp (vector norm). Unit: [N/s]
  double command_tolerance_n = 0.5;        // a command this far beyond a force limit latches. Unit: [N]
  double rate_abort_n_per_s = 2000;        // a command changing faster latches. Unit: [N/s]
  double abort_fz_n = 12;                  // measured |fz| above latches. Unit: [N]
  double abort_fs_n = 5;                   // measured |fs| above latches. Unit: [N]
  double sensor_period_s = 0.002;          // the force sensor's sample period. Unit: [s]
  int stale_samples = 3;                   // no new sample for this many periods latches
  Eigen::Vector3d workspace_min_m{-0.008, -0.008, -0.008};  // flotor position box. Unit: [m]
  Eigen::Vector3d workspace_max_m{0.008, 0.008, 0.006};     // Unit: [m]
  uint32_t fault_mask = kAllFaults;        // device fault bits that latch
  double heartbeat_timeout_s = 0.5;        // main thread silent this long latches. Unit: [s]
  // Slip: in contact (measured fz above slip_contact_fz_n), the plate has slid more than
  // slip_distance_m sideways from where contact began — more than the fingerpad's shear
  // deflection (≈ |fs| / k_t, 1–3 mm) can be, so the plate slides on the skin. 0: off.
  double slip_distance_m = 0.004;          // Unit: [m]
  double slip_contact_fz_n = 0.2;          // Unit: [N]
  double ramp_down_s = 0.1;                // violation → zero output, ≤ 0.1. Unit: [s]
};

// Reads and validates a [haptic.supervisor] table (nf::Error naming "<prefix>.<key>", the
// value and what was expected, including cross-checks such as abort_fz_n > fz_max_n).
SupervisorSettings parse_supervisor_settings(const toml::table& t,
                                             const std::string& prefix = "haptic.supervisor");
void validate(const SupervisorSettings& s, const std::string& prefix = "haptic.supervisor");

// Why the supervisor stopped. Stable names (to_string) for logs and the protocol.
enum class StopReason : uint8_t {
  none,
  command_fz,        // commanded fz above fz_max (+ tolerance)
  command_shear,     // commanded shear outside the cone or above fs_max (+ tolerance)
  command_rate,      // command changing faster than rate_abort
  invalid_command,   // non-finite command
  measured_force,    // measured force above an abort threshold, or non-finite
  sensor_stale,      // no new force sample for stale_samples periods
  device_fault,      // a device fault bit in fault_mask
  workspace,         // flotor outside the workspace box
  slip,              // the plate slid sideways on the finger (beyond slip_distance_m)
  heartbeat,         // main-thread heartbeat older than heartbeat_timeout
  exception,         // on_exception() from the control path
  emergency_stop,    // the e-stop input is active (button, unplug, read error)
  operator_stop,     // request_stop(): Ctrl-C, `nailforce calibrate stop`
};
const char* to_string(StopReason r) noexcept;

// What the control loop knows at one tick.
struct SupervisorInput {
  int64_t t_ns{};                                        // this tick. Unit: [ns]
  Eigen::Vector3d command_n{Eigen::Vector3d::Zero()};    // the controller's command. Unit: [N]
  Eigen::Vector3d measured_n{Eigen::Vector3d::Zero()};   // latest force sample. Unit: [N]
  int64_t measured_t_ns{};                               // its timestamp. Unit: [ns]
  Eigen::Vector3d position_m{Eigen::Vector3d::Zero()};   // flotor position. Unit: [m]
  uint32_t device_faults{};                              // FaultBit mask from the device
  bool estop{};                                          // e-stop input active
};

struct SupervisorOutput {
  Eigen::Vector3d command_n{Eigen::Vector3d::Zero()};    // what to send to the device. Unit: [N]
  bool disengage{};                                      // land the device now
};

class Supervisor {
 public:
  enum class State : uint8_t { running, ramping_down, stopped };
  enum class ClearResult : uint8_t { cleared, not_latched, still_ramping, condition_persists };

  // Validates s (throws nf::Error).
  explicit Supervisor(const SupervisorSettings& s);

  // Start of a run at t_ns: running, output zero, heartbeat and sensor freshness counted
  // from t_ns. Clears any latch. Call it before the first step() of every run: a supervisor
  // never reset counts from t = 0 and, on the monotonic clock, stops at the first tick.
  void reset(int64_t t_ns) noexcept;

  // One control tick.
  SupervisorOutput step(const SupervisorInput& in) noexcept;

  // The control path caught an exception: latch `exception`. Keep calling step() each tick
  // (its command is ignored once latched) so the ramp to zero and the disengage happen.
  void on_exception(const char* what) noexcept;
  // Main thread: "I am alive" at t_ns (same clock as the ticks).
  void heartbeat(int64_t t_ns) noexcept { heartbeat_ns_.store(t_ns, std::memory_order_release); }
  // Any thread: an operator stop, latched at the next step().
  void request_stop() noexcept { stop_requested_.store(true, std::memory_order_release); }

  // The operator's clear command. Refused while ramping, and while the latest inputs still
  // violate a rule (clear_text() says which).
  ClearResult clear() noexcept;
  const char* clear_text() const noexcept { return clear_text_; }

  State state() const noexcept { return state_; }
  StopReason reason() const noexcept { return reason_; }
  // "measured_force: |fz| = 13.2 N > abort_fz_n 12 N" (valid while latched).
  const char* reason_text() const noexcept { return reason_text_; }
  int64_t latched_t_ns() const noexcept { return latched_t_ns_; }
  // Ticks whose output was clamped (force limits or slew) without a violation.
  uint64_t clamped_ticks() const noexcept { return clamped_ticks_; }

  // Whether f lies inside the force limits (fz, cone, fs_max) unchanged: check a
  // trajectory's setpoints before starting it.
  bool admissible(const Eigen::Vector3d& f_n) const noexcept;
  // f clamped to the force limits (not the slew).
  Eigen::Vector3d clamp_limits(const Eigen::Vector3d& f_n) const noexcept;
  const SupervisorSettings& settings() const noexcept { return s_; }

 private:
  // The first violated rule for `in` (none if all hold); writes its text into buf.
  // rate: |Δcommand|/dt of the tick [N/s].
  StopReason check(const SupervisorInput& in, double rate, char* buf, size_t size) const noexcept;
  void latch(StopReason r, const char* text, int64_t t_ns) noexcept;

  SupervisorSettings s_;
  State state_{State::running};
  StopReason reason_{StopReason::none};
  char reason_text_[192]{};
  char clear_text_[288]{};
  int64_t armed_t_ns_{};
  bool in_contact_{false};                          // slip rule: contact began at anchor_xy_
  Eigen::Vector2d anchor_xy_{Eigen::Vector2d::Zero()};  // Unit: [m]
  int64_t latched_t_ns_{};
  bool have_tick_{false};
  int64_t last_t_ns_{};
  Eigen::Vector3d last_out_{Eigen::Vector3d::Zero()};
  Eigen::Vector3d last_raw_{Eigen::Vector3d::Zero()};
  Eigen::Vector3d ramp_from_{Eigen::Vector3d::Zero()};
  SupervisorInput last_in_{};
  double last_dt_s_{};
  double last_rate_{};  // |Δcommand|/dt of the last tick. Unit: [N/s]
  bool pending_exception_{false};
  char exception_text_[128]{};
  uint64_t clamped_ticks_{};
  std::atomic<int64_t> heartbeat_ns_{INT64_MIN};
  std::atomic<bool> stop_requested_{false};
};

const char* to_string(Supervisor::State s) noexcept;
const char* to_string(Supervisor::ClearResult r) noexcept;

}  // namespace nf::haptic
