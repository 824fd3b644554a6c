#pragma once
// The closed loop on the simulated plant: SimPlant + Controller + Supervisor at the loop
// rate (500 Hz), stepped with an explicit dt and no clock, for the tests and the benchmark.
// One tick, at t_k = k·dt:
//   1. the device reading and the force sample of t_k (a frozen sensor keeps its old one)
//   2. u     = controller.step(dt, desired, f_meas, v)     (an exception → on_exception)
//   3. u'    = u + injected command offset                  (a controller bug, for tests)
//   4. out   = supervisor.step({t_k, u', f_meas, t_sample, p, faults, estop})
//   5. out.disengage → device lands, controller reset
//   6. plant.step(dt, out.command)
// Also the step-response and hold-tracking figures docs/haptic.md quotes.
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "control/controller.h"
#include "drivers/haptic/sim_plant.h"
#include "control/safety/supervisor.h"
#include "control/trajectory.h"

namespace nf::haptic {

struct SimLoopSettings {
  double loop_hz = 500;             // Unit: [Hz]
  PlantSettings plant;
  ControllerSettings controller;
  SupervisorSettings supervisor;
};

// What one tick did (all at t_k, before the plant step).
struct LoopTick {
  double t_s{};                                          // Unit: [s]
  Eigen::Vector3d desired{Eigen::Vector3d::Zero()};      // setpoint given. Unit: [N]
  Eigen::Vector3d controller{Eigen::Vector3d::Zero()};   // controller command (+ injection). Unit: [N]
  Eigen::Vector3d command{Eigen::Vector3d::Zero()};      // supervisor output to the device. Unit: [N]
  Eigen::Vector3d contact{Eigen::Vector3d::Zero()};      // true force on the finger. Unit: [N]
  Eigen::Vector3d measured{Eigen::Vector3d::Zero()};     // force sample used. Unit: [N]
  Supervisor::State state{Supervisor::State::running};
  bool engaged{};                                        // plant engaged after the tick
};

class SimLoop {
 public:
  explicit SimLoop(const SimLoopSettings& s);

  // Take off, reset the supervisor and start the controller's gain ramp. With
  // ramp_gains = false the controller starts at full gain (tests of the tracking itself).
  void engage(bool ramp_gains = true);
  // Starts the controller's bumpless ramp down; the device lands when it reaches zero.
  void disengage();

  // One tick with the given setpoint [N]. No allocation.
  const LoopTick& step(const Eigen::Vector3d& desired_n) noexcept;
  // Ticks of setpoint `desired` for duration_s [s], appending each tick to trace if given.
  void run(const Eigen::Vector3d& desired_n, double duration_s, std::vector<LoopTick>* trace = nullptr);
  // Follows a trajectory from its start to its end.
  void run(const Trajectory& traj, std::vector<LoopTick>* trace = nullptr);

  double dt_s() const noexcept { return dt_s_; }
  int64_t now_ns() const noexcept { return k_ * dt_ns_; }
  double now_s() const noexcept { return 1e-9 * static_cast<double>(now_ns()); }

  SimPlant& plant() noexcept { return plant_; }
  Controller& controller() noexcept { return controller_; }
  Supervisor& supervisor() noexcept { return supervisor_; }

  // Fault injection.
  void freeze_sensor(bool frozen) noexcept { sensor_frozen_ = frozen; }
  void stop_heartbeat(bool stopped) noexcept { heartbeat_stopped_ = stopped; }
  void set_estop(bool active) noexcept { estop_ = active; }
  void inject_command_offset(const Eigen::Vector3d& offset_n) noexcept { command_offset_ = offset_n; }
  // The next controller call throws std::runtime_error(what) (what must outlive the call).
  void throw_in_controller(const char* what) noexcept { throw_what_ = what; }

 private:
  Eigen::Vector3d control(const Eigen::Vector3d& desired, const PlantReading& r);

  double dt_s_;
  int64_t dt_ns_;
  int64_t k_{0};
  SimPlant plant_;
  Controller controller_;
  Supervisor supervisor_;
  LoopTick tick_;
  Eigen::Vector3d sample_{Eigen::Vector3d::Zero()};
  int64_t sample_t_ns_{0};
  bool sensor_frozen_{false};
  bool heartbeat_stopped_{false};
  bool estop_{false};
  bool disengaging_{false};
  Eigen::Vector3d command_offset_{Eigen::Vector3d::Zero()};
  const char* throw_what_{nullptr};
};

// --- Figures --------------------------------------------------------------------------

// The response of one axis to a setpoint step at t_step_s from `initial` to `target` [N].
struct StepResponse {
  Eigen::Vector3d from{Eigen::Vector3d::Zero()};   // Unit: [N]
  Eigen::Vector3d to{Eigen::Vector3d::Zero()};     // Unit: [N]
  int axis{};                                      // the axis that steps (0 x, 1 y, 2 z)
  double settling_s{};   // from the step until the true force's stepped component stays
                         // within 2% of the step of its target. Unit: [s]
  double overshoot{};    // largest excursion beyond the target, as a fraction of the step
  bool settled{};        // settled within the observation window
};

// From contact-free to holding f [N]: fz ramped in 0.3 s and held 0.3 s, then the shear
// ramped in 0.3 s and held 1.5 s (the integrator takes up the
// levitation bias).
void approach(SimLoop& loop, const Eigen::Vector3d& f_n);

// 1 N steps along ±x, ±y, ±z between points of the cone of `cone` (its mu, fz range and
// fs_max; spacing ignored): base points every 1.5 N in fz and on a ring grid in shear, and
// every step whose both ends lie inside the cone. Deterministic.
std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> cone_step_cases(const TrajectorySettings& cone,
                                                                         double step_n = 1.0);

// Runs each case on a fresh engaged loop: approach(`from`), step to `to`,
// observe for observe_s [s]. The true contact force is measured (no sensor noise).
std::vector<StepResponse> measure_steps(const SimLoopSettings& s,
                                        const std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>>& cases,
                                        double observe_s = 0.5);

// Hold-phase tracking: RMS over each hold of |f_true − f_d| [N], on a trajectory.
struct HoldTracking {
  std::vector<double> rms_n;        // one per setpoint. Unit: [N]
  std::vector<double> max_abs_n;    // largest |f_true − f_d| in each hold. Unit: [N]
};
HoldTracking measure_holds(const SimLoopSettings& s, const Trajectory& traj);

// Median and max of v (0 for empty).
double median(std::vector<double> v);
double max_of(const std::vector<double>& v);

}  // namespace nf::haptic
