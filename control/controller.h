#pragma once
// The force controller (002 §2: "a standard PIV force feedback controller with a
// feed-forward term"), one per axis of the force frame, run at the force-loop rate:
//
//   r      = rate_limit(f_d)                       setpoint, at most R [N/s] per axis
//   e      = r − f_meas
//   u_raw  = α · (k_ff r + K_p e + I − K_v v)      α: the gain ramp, 0 → 1 on engage
//   u      = clamp(u_raw, ±u_max)                  the actuator's saturation
//   dI/dt  = α K_i e + K_t (u − u_raw)             back-calculation anti-windup
//
// Units: forces [N], v the flotor velocity [m/s], K_p [N/N], K_i [1/s], K_v [N·s/m],
// K_t [1/s], k_ff [N/N]. The integrator state I is a force [N], so changing α or K_i never
// makes the output jump (bumpless). Pure: step() is arithmetic on its arguments and the
// controller's own state; it does not allocate, lock, log or throw. It knows nothing about
// safety: every command it makes goes through the Supervisor (supervisor.h).
#include <cstdint>
#include <string>

#include <Eigen/Core>
#include <toml++/toml.h>

namespace nf::haptic {

struct ControllerSettings {
  double loop_hz = 500;                            // the rate step() is called at. Unit: [Hz]
  Eigen::Vector3d kff{1, 1, 1};                    // feed-forward gain. Unit: [N/N]
  Eigen::Vector3d kp{2.0, 2.0, 1.5};               // proportional. Unit: [N/N]
  Eigen::Vector3d ki{2, 2, 2};                     // integral. Unit: [1/s]
  Eigen::Vector3d kv{50, 50, 60};                  // velocity damping. Unit: [N·s/m]
  Eigen::Vector3d kt{100, 100, 100};               // anti-windup tracking. Unit: [1/s]
  Eigen::Vector3d u_max_n{15, 15, 30};             // actuator saturation. Unit: [N]
  double setpoint_rate_n_per_s = 20;               // setpoint rate limit per axis. Unit: [N/s]
  double gain_ramp_s = 2.0;                        // bumpless ramp on engage/disengage. Unit: [s]
};

// Reads and validates a [haptic.controller] table. Throws nf::Error naming
// "<prefix>.<key>", the value and what was expected (ranges, and the cross-checks:
// kt > 0 when ki > 0; kt and ki·K below the loop rate so the discrete loop is stable).
ControllerSettings parse_controller_settings(const toml::table& t,
                                             const std::string& prefix = "haptic.controller");
// The same checks on settings made in code. Throws nf::Error naming "<prefix>.<key>".
void validate(const ControllerSettings& s, const std::string& prefix = "haptic.controller");

class Controller {
 public:
  enum class Mode : uint8_t { idle, engaging, engaged, disengaging };

  // Validates s (throws nf::Error).
  explicit Controller(const ControllerSettings& s);

  // Start the gain ramp up (from idle: integrator and setpoint follower start at zero).
  // bumpless = false: full gains at once (for tests of the tracking alone).
  void engage(bool bumpless = true) noexcept;
  // Start the gain ramp down to zero output.
  void disengage() noexcept;
  // Idle at once: α = 0, integrator and setpoint follower zero.
  void reset() noexcept;

  // One control period. dt [s]; desired, measured [N]; velocity [m/s]. Returns the force
  // command [N]. Non-finite inputs or dt ≤ 0 leave the state untouched and return zero.
  Eigen::Vector3d step(double dt, const Eigen::Vector3d& desired, const Eigen::Vector3d& measured,
                       const Eigen::Vector3d& velocity) noexcept;

  Mode mode() const noexcept { return mode_; }
  double gain_scale() const noexcept { return alpha_; }                    // α in [0, 1]
  const Eigen::Vector3d& integrator() const noexcept { return integ_; }   // I. Unit: [N]
  const Eigen::Vector3d& reference() const noexcept { return ref_; }      // r. Unit: [N]
  const Eigen::Vector3d& unsaturated() const noexcept { return u_raw_; }  // u_raw. Unit: [N]
  const ControllerSettings& settings() const noexcept { return s_; }

 private:
  ControllerSettings s_;
  Mode mode_{Mode::idle};
  double alpha_{0};
  Eigen::Vector3d integ_{Eigen::Vector3d::Zero()};
  Eigen::Vector3d ref_{Eigen::Vector3d::Zero()};
  Eigen::Vector3d u_raw_{Eigen::Vector3d::Zero()};
};

const char* to_string(Controller::Mode m) noexcept;

}  // namespace nf::haptic
