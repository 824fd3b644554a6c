#include "control/controller.h"

#include <algorithm>
#include <cmath>

#include "drivers/haptic/settings.h"
#include "common/error.h"

namespace nf::haptic {

namespace {

std::string shown(const Eigen::Vector3d& v) {
  return "[" + fmt_number(v.x()) + ", " + fmt_number(v.y()) + ", " + fmt_number(v.z()) + "]";
}

[[noreturn]] void refuse(const std::string& prefix, const char* key, const std::string& value,
                         const std::string& expected) {
  throw Error(prefix + "." + key + " = " + value + ": expected " + expected);
}

void check_range(const std::string& prefix, const char* key, const Eigen::Vector3d& v, double lo, double hi) {
  if (!v.allFinite() || (v.array() < lo).any() || (v.array() > hi).any())
    refuse(prefix, key, shown(v), "each " + fmt_number(lo) + ".." + fmt_number(hi));
}

void check_range(const std::string& prefix, const char* key, double v, double lo, double hi) {
  if (!std::isfinite(v) || v < lo || v > hi)
    refuse(prefix, key, fmt_number(v), fmt_number(lo) + ".." + fmt_number(hi));
}

}  // namespace

void validate(const ControllerSettings& s, const std::string& prefix) {
  check_range(prefix, "loop_hz", s.loop_hz, 10, 20000);
  check_range(prefix, "kff", s.kff, 0, 2);
  check_range(prefix, "kp", s.kp, 0, 50);
  check_range(prefix, "ki", s.ki, 0, 1000);
  check_range(prefix, "kv", s.kv, 0, 1000);
  check_range(prefix, "kt", s.kt, 0, 1e4);
  check_range(prefix, "u_max_n", s.u_max_n, 0.1, 200);
  check_range(prefix, "setpoint_rate_n_per_s", s.setpoint_rate_n_per_s, 0.1, 1e4);
  check_range(prefix, "gain_ramp_s", s.gain_ramp_s, 0, 60);
  for (int a = 0; a < 3; ++a) {
    if (s.ki[a] > 0 && s.kt[a] <= 0)
      refuse(prefix, "kt", shown(s.kt), "> 0 on every axis with ki > 0 (back-calculation anti-windup)");
  }
  // Forward-Euler integration of dI/dt = −K_t I is stable only for K_t·dt < 2; keep it < 1
  // so the tracking never rings.
  if ((s.kt.array() >= s.loop_hz).any())
    refuse(prefix, "kt", shown(s.kt), "each < loop_hz (" + fmt_number(s.loop_hz) + ") for a stable discrete integrator");
  if ((s.ki.array() >= 0.5 * s.loop_hz).any())
    refuse(prefix, "ki", shown(s.ki), "each < loop_hz / 2 (" + fmt_number(0.5 * s.loop_hz) + ")");
}

ControllerSettings parse_controller_settings(const toml::table& t, const std::string& prefix) {
  Table tb(t, prefix);
  ControllerSettings s;
  s.loop_hz = tb.number("loop_hz", s.loop_hz, 10, 20000);
  s.kff = tb.vec3("kff", s.kff, 0, 2);
  s.kp = tb.vec3("kp", s.kp, 0, 50);
  s.ki = tb.vec3("ki", s.ki, 0, 1000);
  s.kv = tb.vec3("kv", s.kv, 0, 1000);
  s.kt = tb.vec3("kt", s.kt, 0, 1e4);
  s.u_max_n = tb.vec3("u_max_n", s.u_max_n, 0.1, 200);
  s.setpoint_rate_n_per_s = tb.number("setpoint_rate_n_per_s", s.setpoint_rate_n_per_s, 0.1, 1e4);
  s.gain_ramp_s = tb.number("gain_ramp_s", s.gain_ramp_s, 0, 60);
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
