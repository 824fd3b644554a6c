#pragma once
// The simulated haptic plant: a maglev flotor pressing a plate on a fingerpad
// (docs/haptic.md, "Plant model", has the equations). Pure: no threads, no clock; it moves
// only when step(dt, command) is called and is exactly repeatable for a seed.
//
//   flotor     m dv/dt = f_a + f_lev + m g − f_c − b v + f_stop,   dp/dt = v
//   actuator   df_a/dt = 2π·bw·(sat(u) − f_a)          (coil current → force, first order)
//   levitation f_lev = −(1 − e_lev)·m·g                 (the device's own gravity bias)
//   normal     δ = p_z − z_pad,  f_el = k0 δ + k1 δ²/2  (stiffness k = k0 + k1 δ, rising)
//              f_z = max(0, f_el·(1 + λ dδ/dt))          (Hunt–Crossley damping), δ > 0
//   shear      f_s = k_t(f_z)·(p_xy − a) + c_t v_xy,  k_t = kt0 + kt1·f_z,
//              Coulomb: |f_s| ≤ μ f_z; beyond it the pad slips (the anchor a moves)
//   sensor     f_meas = f_c + N(0, σ_f²);  position, velocity with their own noise
// f_c = (f_s, f_z) is the force the plate applies to the finger, in the force frame
// (docs/force-frame.md). Positions are from the flotor's home (where engage() puts it).
#include <cstdint>

#include <Eigen/Core>
#include <toml++/toml.h>

#include "drivers/haptic/random.h"

namespace nf::haptic {

struct PlantSettings {
  // Flotor and device
  double mass_kg = 0.55;                        // Maglev 200 flotor with plate and sensor. Unit: [kg]
  Eigen::Vector3d gravity_mps2{0, 0, -9.81};    // in the force frame (plate pushes up). Unit: [m/s²]
  double levitation_error = 0.02;               // fraction of the weight the bias misses
  double actuator_bandwidth_hz = 100;           // current loop + coil, first order. Unit: [Hz]
  Eigen::Vector3d force_limit_n{20, 20, 40};    // actuator saturation per axis. Unit: [N]
  double flotor_damping_nspm = 0.5;             // eddy currents and air. Unit: [N·s/m]
  double range_m = 0.012;                       // motion range ± per axis from home. Unit: [m]
  double stop_stiffness_npm = 2e4;              // beyond the range. Unit: [N/m]
  double stop_damping_nspm = 50;                // beyond the range. Unit: [N·s/m]
  double overspeed_mps = 0.5;                   // flotor_overspeed fault above. Unit: [m/s]
  double landed_z_m = -0.005;                   // where the flotor rests when landed. Unit: [m]
  // Fingerpad
  double contact_gap_m = 0.001;                 // home to the pad's surface along +z. Unit: [m]
  double k0_npm = 500;                          // normal stiffness at first touch. Unit: [N/m]
  double k1_npm2 = 2e6;                         // its rise with compression. Unit: [N/m²]
  double hc_damping_spm = 2;                    // Hunt–Crossley λ. Unit: [s/m]
  double kt0_npm = 500;                         // shear stiffness at zero normal force. Unit: [N/m]
  double kt1_pm = 300;                          // its rise with normal force. Unit: [1/m]
  double shear_damping_nspm = 5;                // Unit: [N·s/m]
  double mu = 1.0;                              // pad–plate Coulomb friction
  // Sensors
  double force_noise_n = 0.005;                 // per axis, std. Unit: [N]
  double position_noise_m = 2e-6;               // per axis, std. Unit: [m]
  double velocity_noise_mps = 2e-4;             // per axis, std. Unit: [m/s]
  // Integration
  double substep_s = 1e-4;                      // longest internal step. Unit: [s]
  uint64_t seed = 1;
};

// Throws nf::Error naming "<prefix>.<key>", the value and the accepted range.
PlantSettings parse_plant_settings(const toml::table& t, const std::string& prefix = "haptic.sim");

// What the device and its force sensor report after a step (noisy).
struct PlantReading {
  Eigen::Vector3d position_m{Eigen::Vector3d::Zero()};    // Unit: [m]
  Eigen::Vector3d velocity_mps{Eigen::Vector3d::Zero()};  // Unit: [m/s]
  Eigen::Vector3d commanded_n{Eigen::Vector3d::Zero()};   // saturated command. Unit: [N]
  Eigen::Vector3d actuator_n{Eigen::Vector3d::Zero()};    // actuator force. Unit: [N]
  Eigen::Vector3d force_n{Eigen::Vector3d::Zero()};       // force sensor: f_c + noise. Unit: [N]
  uint32_t faults{};                                      // FaultBit mask (latched)
  bool engaged{};
};

class SimPlant {
 public:
  explicit SimPlant(const PlantSettings& s);

  // Advances the plant by dt [s] with the force command held (zero-order hold). Pure
  // arithmetic, no allocation. Returns the reading at the end of the step.
  const PlantReading& step(double dt, const Eigen::Vector3d& command_n) noexcept;

  // Take off: flotor at home, at rest, actuator at zero, levitation on. Refused (false)
  // while a fault is latched.
  bool engage() noexcept;
  // Land: actuator off, flotor at rest on its landing stop, out of contact.
  void disengage() noexcept;
  bool engaged() const noexcept { return engaged_; }

  // The true force the plate applies to the finger [fx, fy, fz] at the current time, no
  // noise. Unit: [N]. This is what drives the sim camera's tissue and the sim force sensor.
  const Eigen::Vector3d& contact_force() const noexcept { return contact_; }
  const Eigen::Vector3d& position() const noexcept { return p_; }   // true. Unit: [m]
  const Eigen::Vector3d& velocity() const noexcept { return v_; }   // true. Unit: [m/s]
  const PlantReading& reading() const noexcept { return reading_; }
  double time_s() const noexcept { return t_s_; }                   // stepped time. Unit: [s]
  bool in_contact() const noexcept { return contact_[2] > 0; }
  // Whether the pad is slipping on the plate (shear at the friction limit) now.
  bool slipping() const noexcept { return slipping_; }
  const PlantSettings& settings() const noexcept { return s_; }

  // Fault injection and the finger's own motion, for tests and the sim rig.
  // offset: the finger's displacement from its rest pose in the force frame. The plate
  // presses along +z, so a finger pushing down onto the plate moves along −z. Unit: [m]
  void set_finger_offset(const Eigen::Vector3d& offset_m) noexcept { finger_ = offset_m; }
  // Fault injection: the pad–plate friction changes (sweat, a slippery plate).
  void set_friction(double mu) noexcept { s_.mu = mu; }
  // The finger withdrawn (no contact at all) or back.
  void set_finger_present(bool present) noexcept { finger_present_ = present; }
  void inject_faults(uint32_t bits) noexcept { injected_ |= bits; faults_ |= bits; }
  // Clears latched bits whose condition has gone; injected bits are cleared too.
  void clear_faults() noexcept;
  uint32_t faults() const noexcept { return faults_; }

 private:
  // Contact force at (p, v); with update, moves the slip anchor.
  Eigen::Vector3d contact_at(const Eigen::Vector3d& p, const Eigen::Vector3d& v, bool update) noexcept;
  void update_reading() noexcept;

  PlantSettings s_;
  Rng rng_;
  Eigen::Vector3d p_{Eigen::Vector3d::Zero()};
  Eigen::Vector3d v_{Eigen::Vector3d::Zero()};
  Eigen::Vector3d fa_{Eigen::Vector3d::Zero()};        // actuator force. Unit: [N]
  Eigen::Vector3d u_{Eigen::Vector3d::Zero()};         // saturated command. Unit: [N]
  Eigen::Vector2d anchor_{Eigen::Vector2d::Zero()};    // unstretched pad point (finger frame). Unit: [m]
  Eigen::Vector3d contact_{Eigen::Vector3d::Zero()};
  Eigen::Vector3d finger_{Eigen::Vector3d::Zero()};
  bool finger_present_{true};
  bool engaged_{false};
  bool slipping_{false};
  uint32_t faults_{};
  uint32_t injected_{};
  double t_s_{};
  PlantReading reading_;
};

}  // namespace nf::haptic
