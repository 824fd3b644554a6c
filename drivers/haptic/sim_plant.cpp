#include "drivers/haptic/sim_plant.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>

#include "common/settings.h"
#include "drivers/haptic/faults.h"

namespace nf::haptic {

namespace {

using PS = PlantSettings;
// Each number and vector setting with its key and range.
constexpr auto kNumbers = std::to_array<Field<PS, double>>({
    {"mass_kg", &PS::mass_kg, 0.05, 10},
    {"levitation_error", &PS::levitation_error, -0.5, 0.5},
    {"actuator_bandwidth_hz", &PS::actuator_bandwidth_hz, 1, 10000},
    {"flotor_damping_nspm", &PS::flotor_damping_nspm, 0, 1000},
    {"range_m", &PS::range_m, 0.001, 0.1},
    {"stop_stiffness_npm", &PS::stop_stiffness_npm, 100, 1e6},
    {"stop_damping_nspm", &PS::stop_damping_nspm, 0, 1e4},
    {"overspeed_mps", &PS::overspeed_mps, 0.01, 100},
    {"landed_z_m", &PS::landed_z_m, -0.1, 0},
    {"contact_gap_m", &PS::contact_gap_m, 0, 0.01},
    {"k0_npm", &PS::k0_npm, 1, 1e6},
    {"k1_npm2", &PS::k1_npm2, 0, 1e9},
    {"hc_damping_spm", &PS::hc_damping_spm, 0, 100},
    {"kt0_npm", &PS::kt0_npm, 1, 1e6},
    {"kt1_pm", &PS::kt1_pm, 0, 1e5},
    {"shear_damping_nspm", &PS::shear_damping_nspm, 0, 1000},
    {"mu", &PS::mu, 0.05, 5},
    {"force_noise_n", &PS::force_noise_n, 0, 1},
    {"position_noise_m", &PS::position_noise_m, 0, 1e-3},
    {"velocity_noise_mps", &PS::velocity_noise_mps, 0, 0.1},
    {"substep_s", &PS::substep_s, 1e-6, 1e-3},
});
constexpr auto kVectors = std::to_array<Field<PS, Eigen::Vector3d>>({
    {"gravity_mps2", &PS::gravity_mps2, -20, 20},
    {"force_limit_n", &PS::force_limit_n, 0.1, 200},
});

}  // namespace

PlantSettings parse_plant_settings(const toml::table& t, const std::string& prefix) {
  Settings tb(t, prefix);
  PlantSettings s;
  tb.read(s, kNumbers);
  tb.read(s, kVectors);
  s.seed = static_cast<uint64_t>(tb.integer("seed", static_cast<int64_t>(s.seed), 0, INT64_MAX));
  if (s.landed_z_m >= s.contact_gap_m) tb.refuse("landed_z_m", "below contact_gap_m");
  tb.finish();
  return s;
}

SimPlant::SimPlant(const PlantSettings& s) : s_(s), rng_(s.seed) {
  p_ = {0, 0, s_.landed_z_m};
  update_reading();
}

bool SimPlant::engage() noexcept {
  if (faults_ != 0) return false;
  engaged_ = true;
  p_.setZero();
  v_.setZero();
  fa_.setZero();
  u_.setZero();
  anchor_ = p_.head<2>() - finger_.head<2>();
  contact_ = contact_at(p_, v_, true);
  update_reading();
  return true;
}

void SimPlant::disengage() noexcept {
  engaged_ = false;
  fa_.setZero();
  u_.setZero();
  v_.setZero();
  p_ = {0, 0, s_.landed_z_m};
  contact_ = contact_at(p_, v_, true);
  update_reading();
}

void SimPlant::clear_faults() noexcept {
  injected_ = 0;
  uint32_t still = 0;
  if ((p_.array().abs() > s_.range_m).any()) still |= kFaultBoundary;
  if (v_.norm() > s_.overspeed_mps) still |= kFaultFlotorOverspeed;
  faults_ = still;
}

Eigen::Vector3d SimPlant::contact_at(const Eigen::Vector3d& p, const Eigen::Vector3d& v, bool update) noexcept {
  const Eigen::Vector2d rel = p.head<2>() - finger_.head<2>();  // plate relative to the finger
  if (update) slipping_ = false;
  const double d = p.z() - (s_.contact_gap_m + finger_.z());   // compression. Unit: [m]
  if (!finger_present_ || d <= 0) {
    if (update) anchor_ = rel;  // out of contact the pad relaxes
    return Eigen::Vector3d::Zero();
  }
  const double f_el = s_.k0_npm * d + 0.5 * s_.k1_npm2 * d * d;   // ∫ (k0 + k1 δ) dδ
  const double fz = f_el * (1 + s_.hc_damping_spm * v.z());
  if (fz <= 0) {  // pulling away faster than the pad recovers: the plate separates
    if (update) anchor_ = rel;
    return Eigen::Vector3d::Zero();
  }
  const double kt = s_.kt0_npm + s_.kt1_pm * fz;
  Eigen::Vector2d fs = kt * (rel - anchor_) + s_.shear_damping_nspm * v.head<2>();
  const double limit = s_.mu * fz;
  const double n = fs.norm();
  if (n > limit) {  // Coulomb: the pad slips; the anchor moves so the spring holds μ·fz
    fs *= limit / n;
    if (update) {
      anchor_ = rel - (fs - s_.shear_damping_nspm * v.head<2>()) / kt;
      slipping_ = true;
    }
  }
  return {fs.x(), fs.y(), fz};
}

const PlantReading& SimPlant::step(double dt, const Eigen::Vector3d& command_n) noexcept {
  if (!(dt > 0) || !std::isfinite(dt)) return reading_;
  t_s_ += dt;
  if (command_n.allFinite() && engaged_)
    u_ = command_n.cwiseMax(-s_.force_limit_n).cwiseMin(s_.force_limit_n);
  else
    u_.setZero();
  if (!engaged_) {
    contact_ = contact_at(p_, v_, true);
    update_reading();
    return reading_;
  }
  const int n = std::max(1, static_cast<int>(std::ceil(dt / s_.substep_s - 1e-9)));
  const double h = dt / n;
  const double blend = 1 - std::exp(-2 * std::numbers::pi * s_.actuator_bandwidth_hz * h);
  // Gravity and the device's bias together: what the bias misses.
  const Eigen::Vector3d weight_residual = s_.levitation_error * s_.mass_kg * s_.gravity_mps2;
  for (int i = 0; i < n; ++i) {
    fa_ += (u_ - fa_) * blend;
    const Eigen::Vector3d fc = contact_at(p_, v_, true);
    Eigen::Vector3d f_stop = Eigen::Vector3d::Zero();
    for (int a = 0; a < 3; ++a) {
      const double over = std::abs(p_[a]) - s_.range_m;
      if (over > 0) f_stop[a] = -std::copysign(s_.stop_stiffness_npm * over, p_[a]) - s_.stop_damping_nspm * v_[a];
    }
    const Eigen::Vector3d acc =
        (fa_ + weight_residual - fc - s_.flotor_damping_nspm * v_ + f_stop) / s_.mass_kg;
    v_ += acc * h;  // semi-implicit Euler
    p_ += v_ * h;
    if ((p_.array().abs() > s_.range_m).any()) faults_ |= kFaultBoundary;
    if (v_.norm() > s_.overspeed_mps) faults_ |= kFaultFlotorOverspeed;
  }
  contact_ = contact_at(p_, v_, true);
  update_reading();
  return reading_;
}

void SimPlant::update_reading() noexcept {
  PlantReading& r = reading_;
  for (int a = 0; a < 3; ++a) {
    r.position_m[a] = p_[a] + s_.position_noise_m * rng_.normal();
    r.velocity_mps[a] = v_[a] + s_.velocity_noise_mps * rng_.normal();
    r.force_n[a] = contact_[a] + s_.force_noise_n * rng_.normal();
  }
  r.commanded_n = u_;
  r.actuator_n = fa_;
  r.faults = faults_;
  r.engaged = engaged_;
}

}  // namespace nf::haptic
