#include "control/controller.h"

#include <algorithm>
#include <array>
#include <cmath>

#include "common/settings.h"
#include "common/error.h"

namespace nf::haptic {

namespace {

using CS = ControllerSettings;
// Each number and vector setting with its key and range (the parser and validate()).
constexpr auto kNumbers = std::to_array<Field<CS, double>>({
    {"loop_hz", &CS::loop_hz, 10, 20000},
    {"setpoint_rate_n_per_s", &CS::setpoint_rate_n_per_s, 0.1, 1e4},
    {"gain_ramp_s", &CS::gain_ramp_s, 0, 60},
});
constexpr auto kVectors = std::to_array<Field<CS, Eigen::Vector3d>>({
    {"kff", &CS::kff, 0, 2},
    {"kp", &CS::kp, 0, 50},
    {"ki", &CS::ki, 0, 1000},
    {"kv", &CS::kv, 0, 1000},
    {"kt", &CS::kt, 0, 1e4},
    {"u_max_n", &CS::u_max_n, 0.1, 200},
});

}  // namespace

void validate(const ControllerSettings& s, const std::string& prefix) {
  check_ranges(prefix, s, kNumbers);
  check_ranges(prefix, s, kVectors);
  const std::string kt = prefix + ".kt";
  for (int a = 0; a < 3; ++a) {
    if (s.ki[a] > 0 && s.kt[a] <= 0)
      refuse_value(kt, fmt_number(s.kt), "> 0 on every axis with ki > 0 (back-calculation anti-windup)");
  }
  // Forward-Euler integration of dI/dt = −K_t I is stable only for K_t·dt < 2; keep it < 1
  // so the tracking never rings.
  if ((s.kt.array() >= s.loop_hz).any())
    refuse_value(kt, fmt_number(s.kt),
                 "each < loop_hz (" + fmt_number(s.loop_hz) + ") for a stable discrete integrator");
  if ((s.ki.array() >= 0.5 * s.loop_hz).any())
    refuse_value(prefix + ".ki", fmt_number(s.ki), "each < loop_hz / 2 (" + fmt_number(0.5 * s.loop_hz) + ")");
}

ControllerSettings parse_controller_settings(const toml::table& t, const std::string& prefix) {
  Settings tb(t, prefix);
  ControllerSettings s;
  tb.read(s, kNumbers);
  tb.read(s, kVectors);
  tb.finish();
  validate(s, prefix);
  return s;
}

const char* to_string(Controller::Mode m) noexcept {
  switch (m) {
    case Controller::Mode::idle: return "idle";
    case Controller::Mode::engaging: return "engaging";
    case Controller::Mode::engaged: return "engaged";
    case Controller::Mode::disengaging: return "disengaging";
  }
  return "?";
}

Controller::Controller(const ControllerSettings& s) : s_(s) { validate(s_); }

void Controller::engage(bool bumpless) noexcept {
  if (mode_ == Mode::idle) {
    integ_.setZero();
    ref_.setZero();
    u_raw_.setZero();
  }
  if (!bumpless || s_.gain_ramp_s <= 0) {
    alpha_ = 1;
    mode_ = Mode::engaged;
  } else if (mode_ != Mode::engaged) {
    mode_ = Mode::engaging;
  }
}

void Controller::disengage() noexcept {
  if (mode_ != Mode::idle) mode_ = Mode::disengaging;
}

void Controller::reset() noexcept {
  mode_ = Mode::idle;
  alpha_ = 0;
  integ_.setZero();
  ref_.setZero();
  u_raw_.setZero();
}

Eigen::Vector3d Controller::step(double dt, const Eigen::Vector3d& desired, const Eigen::Vector3d& measured,
                                 const Eigen::Vector3d& velocity) noexcept {
  if (!(dt > 0) || !std::isfinite(dt) || !desired.allFinite() || !measured.allFinite() || !velocity.allFinite())
    return Eigen::Vector3d::Zero();

  // Gain ramp: linear in time, so the output moves smoothly from and to zero.
  const double ramp = s_.gain_ramp_s > 0 ? dt / s_.gain_ramp_s : 1.0;
  // (The 1e-9 absorbs the rounding of summing dt/ramp: a 2 s ramp ends on its 1000th tick.)
  if (mode_ == Mode::engaging) {
    alpha_ = alpha_ + ramp >= 1 - 1e-9 ? 1.0 : alpha_ + ramp;
    if (alpha_ >= 1) mode_ = Mode::engaged;
  } else if (mode_ == Mode::disengaging) {
    alpha_ = alpha_ - ramp <= 1e-9 ? 0.0 : alpha_ - ramp;
    if (alpha_ <= 0) {
      mode_ = Mode::idle;
      integ_.setZero();
    }
  }

  // Setpoint rate limit.
  const double max_step = s_.setpoint_rate_n_per_s * dt;
  ref_ += (desired - ref_).cwiseMax(-max_step).cwiseMin(max_step);

  const Eigen::Vector3d e = ref_ - measured;
  u_raw_ = alpha_ * (s_.kff.cwiseProduct(ref_) + s_.kp.cwiseProduct(e) + integ_ - s_.kv.cwiseProduct(velocity));
  const Eigen::Vector3d u = u_raw_.cwiseMax(-s_.u_max_n).cwiseMin(s_.u_max_n);
  // Back-calculation: while saturated, (u − u_raw) pulls the integrator back so that the
  // unsaturated output stays within K_i e / K_t of the limit instead of winding up.
  integ_ += dt * (alpha_ * s_.ki.cwiseProduct(e) + s_.kt.cwiseProduct(u - u_raw_));
  return u;
}

}  // namespace nf::haptic
