#include "control/safety/supervisor.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "common/settings.h"
#include "common/error.h"

namespace nf::haptic {

namespace {

void copy_text(char* dst, size_t size, const char* src) noexcept {
  if (size == 0) return;
  std::snprintf(dst, size, "%s", src ? src : "");
}

}  // namespace

const char* to_string(StopReason r) noexcept {
  switch (r) {
    case StopReason::none: return "none";
    case StopReason::command_fz: return "command_fz";
    case StopReason::command_shear: return "command_shear";
    case StopReason::command_rate: return "command_rate";
    case StopReason::invalid_command: return "invalid_command";
    case StopReason::measured_force: return "measured_force";
    case StopReason::sensor_stale: return "sensor_stale";
    case StopReason::device_fault: return "device_fault";
    case StopReason::workspace: return "workspace";
    case StopReason::slip: return "slip";
    case StopReason::heartbeat: return "heartbeat";
    case StopReason::exception: return "exception";
    case StopReason::emergency_stop: return "emergency_stop";
    case StopReason::operator_stop: return "operator_stop";
  }
  return "?";
}

const char* to_string(Supervisor::State s) noexcept {
  switch (s) {
    case Supervisor::State::running: return "running";
    case Supervisor::State::ramping_down: return "ramping_down";
    case Supervisor::State::stopped: return "stopped";
  }
  return "?";
}

const char* to_string(Supervisor::ClearResult r) noexcept {
  switch (r) {
    case Supervisor::ClearResult::cleared: return "cleared";
    case Supervisor::ClearResult::not_latched: return "not_latched";
    case Supervisor::ClearResult::still_ramping: return "still_ramping";
    case Supervisor::ClearResult::condition_persists: return "condition_persists";
  }
  return "?";
}

namespace {

using SS = SupervisorSettings;
// Each number setting with its key and range (the parser and validate()).
constexpr auto kNumbers = std::to_array<Field<SS, double>>({
    {"fz_max_n", &SS::fz_max_n, 0.1, 100},
    {"mu", &SS::mu, 0, 5},
    {"cone_margin_n", &SS::cone_margin_n, 0, 10},
    {"fs_max_n", &SS::fs_max_n, 0, 100},
    {"rate_max_n_per_s", &SS::rate_max_n_per_s, 0.1, 1e5},
    {"command_tolerance_n", &SS::command_tolerance_n, 0, 10},
    {"rate_abort_n_per_s", &SS::rate_abort_n_per_s, 0.1, 1e6},
    {"abort_fz_n", &SS::abort_fz_n, 0.1, 200},
    {"abort_fs_n", &SS::abort_fs_n, 0.1, 200},
    {"sensor_period_s", &SS::sensor_period_s, 1e-5, 1},
    {"heartbeat_timeout_s", &SS::heartbeat_timeout_s, 0.001, 60},
    {"slip_distance_m", &SS::slip_distance_m, 0, 0.1},
    {"slip_contact_fz_n", &SS::slip_contact_fz_n, 0.01, 100},
});
constexpr int kStaleMin = 1, kStaleMax = 100;

}  // namespace

void validate(const SupervisorSettings& s, const std::string& prefix) {
  const auto refuse = [&](const char* key, double v, const std::string& expected) {
    refuse_value(prefix + "." + key, fmt_number(v), expected);
  };
  check_ranges(prefix, s, kNumbers);
  check_range(prefix + ".stale_samples", s.stale_samples, kStaleMin, kStaleMax);
  // The bound the issue sets: force at zero within 100 ms of a violation.
  if (!(s.ramp_down_s > 0) || s.ramp_down_s > 0.1) refuse("ramp_down_s", s.ramp_down_s, "> 0 and <= 0.1");
  if (s.abort_fz_n <= s.fz_max_n)
    refuse("abort_fz_n", s.abort_fz_n, "> fz_max_n (" + fmt_number(s.fz_max_n) + ")");
  if (s.abort_fs_n <= s.fs_max_n)
    refuse("abort_fs_n", s.abort_fs_n, "> fs_max_n (" + fmt_number(s.fs_max_n) + ")");
  if (s.rate_abort_n_per_s <= s.rate_max_n_per_s)
    refuse("rate_abort_n_per_s", s.rate_abort_n_per_s,
           "> rate_max_n_per_s (" + fmt_number(s.rate_max_n_per_s) + ")");
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(s.workspace_min_m[a]) || !std::isfinite(s.workspace_max_m[a]) ||
        s.workspace_min_m[a] >= s.workspace_max_m[a])
      throw Error(prefix + ".workspace_min_m: expected below workspace_max_m on every axis (axis " +
                  std::to_string(a) + ": " + fmt_number(s.workspace_min_m[a]) + " vs " +
                  fmt_number(s.workspace_max_m[a]) + ")");
  }
}

SupervisorSettings parse_supervisor_settings(const toml::table& t, const std::string& prefix) {
  Settings tb(t, prefix);
  SupervisorSettings s;
  tb.read(s, kNumbers);
  s.stale_samples = static_cast<int>(tb.integer("stale_samples", s.stale_samples, kStaleMin, kStaleMax));
  s.workspace_min_m = tb.vec3("workspace_min_m", s.workspace_min_m, -0.1, 0.1);
  s.workspace_max_m = tb.vec3("workspace_max_m", s.workspace_max_m, -0.1, 0.1);
  s.fault_mask = static_cast<uint32_t>(tb.integer("fault_mask", s.fault_mask, 0, UINT32_MAX));
  s.ramp_down_s = tb.number("ramp_down_s", s.ramp_down_s, 0.001, 0.1);
  tb.finish();
  validate(s, prefix);
  return s;
}

Supervisor::Supervisor(const SupervisorSettings& s) : s_(s) {
  validate(s_);
  reset(0);
}

void Supervisor::reset(int64_t t_ns) noexcept {
  state_ = State::running;
  reason_ = StopReason::none;
  reason_text_[0] = '\0';
  clear_text_[0] = '\0';
  armed_t_ns_ = t_ns;
  in_contact_ = false;
  anchor_xy_.setZero();
  latched_t_ns_ = 0;
  have_tick_ = false;
  last_t_ns_ = t_ns;
  last_out_.setZero();
  last_raw_.setZero();
  ramp_from_.setZero();
  last_in_ = SupervisorInput{};
  last_in_.t_ns = t_ns;
  last_in_.measured_t_ns = t_ns;
  last_dt_s_ = 0;
  pending_exception_ = false;
  exception_text_[0] = '\0';
  heartbeat_ns_.store(t_ns, std::memory_order_release);
  stop_requested_.store(false, std::memory_order_release);
}

Eigen::Vector3d Supervisor::clamp_limits(const Eigen::Vector3d& f) const noexcept {
  const double fz = std::clamp(f.z(), 0.0, s_.fz_max_n);
  const double limit = std::max(0.0, std::min(s_.mu * fz - s_.cone_margin_n, s_.fs_max_n));
  Eigen::Vector2d fs = f.head<2>();
  const double n = fs.norm();
  if (n > limit) fs *= (n > 0 ? limit / n : 0.0);
  return {fs.x(), fs.y(), fz};
}

bool Supervisor::admissible(const Eigen::Vector3d& f) const noexcept {
  return f.allFinite() && (clamp_limits(f) - f).norm() <= 1e-12;
}

StopReason Supervisor::check(const SupervisorInput& in, double rate, char* buf, size_t size) const noexcept {
  const double t_s = 1e-9 * static_cast<double>(in.t_ns);
  if (in.estop) {
    std::snprintf(buf, size, "emergency stop input active");
    return StopReason::emergency_stop;
  }
  if (const uint32_t f = in.device_faults & s_.fault_mask) {
    char names[128];
    fault_names(f, names, sizeof names);
    std::snprintf(buf, size, "device faults 0x%x (%s)", f, names);
    return StopReason::device_fault;
  }
  {
    const int64_t since = in.t_ns - std::max(in.measured_t_ns, armed_t_ns_);
    const double window_s = s_.stale_samples * s_.sensor_period_s;
    if (static_cast<double>(since) * 1e-9 > window_s + 1e-12) {
      std::snprintf(buf, size, "no force sample for %.1f ms (> %d samples of %.2f ms) at t = %.3f s",
                    1e-6 * static_cast<double>(since), s_.stale_samples, 1e3 * s_.sensor_period_s, t_s);
      return StopReason::sensor_stale;
    }
  }
  if (!in.measured_n.allFinite()) {
    std::snprintf(buf, size, "measured force is not finite");
    return StopReason::measured_force;
  }
  if (std::abs(in.measured_n.z()) > s_.abort_fz_n) {
    std::snprintf(buf, size, "measured |fz| = %.3f N > abort_fz_n %.3g N", std::abs(in.measured_n.z()), s_.abort_fz_n);
    return StopReason::measured_force;
  }
  if (const double fs = in.measured_n.head<2>().norm(); fs > s_.abort_fs_n) {
    std::snprintf(buf, size, "measured |fs| = %.3f N > abort_fs_n %.3g N", fs, s_.abort_fs_n);
    return StopReason::measured_force;
  }
  for (int a = 0; a < 3; ++a) {
    const double p = in.position_m[a];
    if (!std::isfinite(p) || p < s_.workspace_min_m[a] || p > s_.workspace_max_m[a]) {
      std::snprintf(buf, size, "flotor %c = %.2f mm outside the workspace [%.2f, %.2f] mm", "xyz"[a], 1e3 * p,
                    1e3 * s_.workspace_min_m[a], 1e3 * s_.workspace_max_m[a]);
      return StopReason::workspace;
    }
  }
  if (s_.slip_distance_m > 0 && in_contact_) {
    const double d = (in.position_m.head<2>() - anchor_xy_).norm();
    if (d > s_.slip_distance_m) {
      std::snprintf(buf, size,
                    "plate slid %.2f mm sideways since contact (> slip_distance_m %.2f mm) at |fs| = %.2f N, fz = %.2f N: "
                    "it slips on the finger",
                    1e3 * d, 1e3 * s_.slip_distance_m, in.measured_n.head<2>().norm(), in.measured_n.z());
      return StopReason::slip;
    }
  }
  {
    const int64_t hb = heartbeat_ns_.load(std::memory_order_acquire);
    const int64_t since = in.t_ns - std::max(hb, armed_t_ns_);
    if (static_cast<double>(since) * 1e-9 > s_.heartbeat_timeout_s) {
      std::snprintf(buf, size, "main-thread heartbeat silent for %.1f ms (> %.1f ms)", 1e-6 * static_cast<double>(since),
                    1e3 * s_.heartbeat_timeout_s);
      return StopReason::heartbeat;
    }
  }
  const Eigen::Vector3d& u = in.command_n;
  if (!u.allFinite()) {
    std::snprintf(buf, size, "commanded force is not finite");
    return StopReason::invalid_command;
  }
  if (u.z() > s_.fz_max_n + s_.command_tolerance_n) {
    std::snprintf(buf, size, "commanded fz = %.3f N > fz_max_n %.3g N + tolerance %.3g N", u.z(), s_.fz_max_n,
                  s_.command_tolerance_n);
    return StopReason::command_fz;
  }
  {
    const double fz = std::clamp(u.z(), 0.0, s_.fz_max_n);
    const double cone = std::max(0.0, s_.mu * fz - s_.cone_margin_n);
    const double limit = std::min(cone, s_.fs_max_n);
    const double fs = u.head<2>().norm();
    if (fs > limit + s_.command_tolerance_n) {
      std::snprintf(buf, size,
                    "commanded |fs| = %.3f N > limit %.3f N (mu %.3g * fz %.3f N - margin %.3g N, fs_max_n %.3g N) + "
                    "tolerance %.3g N",
                    fs, limit, s_.mu, fz, s_.cone_margin_n, s_.fs_max_n, s_.command_tolerance_n);
      return StopReason::command_shear;
    }
  }
  if (rate > s_.rate_abort_n_per_s) {
    std::snprintf(buf, size, "command changing at %.1f N/s > rate_abort_n_per_s %.4g N/s", rate, s_.rate_abort_n_per_s);
    return StopReason::command_rate;
  }
  return StopReason::none;
}

void Supervisor::latch(StopReason r, const char* text, int64_t t_ns) noexcept {
  reason_ = r;
  std::snprintf(reason_text_, sizeof reason_text_, "%s: %s", to_string(r), text);
  latched_t_ns_ = t_ns;
  ramp_from_ = last_out_;
  state_ = State::ramping_down;
}

void Supervisor::on_exception(const char* what) noexcept {
  pending_exception_ = true;
  copy_text(exception_text_, sizeof exception_text_, what);
}

SupervisorOutput Supervisor::step(const SupervisorInput& in) noexcept {
  const double dt = have_tick_ ? 1e-9 * static_cast<double>(in.t_ns - last_t_ns_) : 0.0;
  double rate = 0;
  if (dt > 0 && in.command_n.allFinite() && last_raw_.allFinite()) rate = (in.command_n - last_raw_).norm() / dt;
  last_dt_s_ = dt;
  last_rate_ = rate;
  // Slip rule's contact anchor: where the plate was when contact began (hysteresis 2:1).
  if (in.measured_n.allFinite() && in.position_m.allFinite()) {
    if (!in_contact_ && in.measured_n.z() > s_.slip_contact_fz_n) {
      in_contact_ = true;
      anchor_xy_ = in.position_m.head<2>();
    } else if (in_contact_ && in.measured_n.z() < 0.5 * s_.slip_contact_fz_n) {
      in_contact_ = false;
    }
  }

  if (state_ == State::running) {
    char text[160];
    StopReason r = StopReason::none;
    if (pending_exception_) {
      r = StopReason::exception;
      std::snprintf(text, sizeof text, "exception in the control path: %s", exception_text_);
    } else if (stop_requested_.exchange(false, std::memory_order_acq_rel)) {
      r = StopReason::operator_stop;
      std::snprintf(text, sizeof text, "operator stop requested");
    } else {
      r = check(in, rate, text, sizeof text);
    }
    if (r != StopReason::none) latch(r, text, in.t_ns);
  }
  pending_exception_ = false;

  SupervisorOutput out;
  if (state_ == State::running) {
    const Eigen::Vector3d limited = clamp_limits(in.command_n);
    Eigen::Vector3d c = limited;
    if (dt > 0) {
      // Slew clamp. The force limits are a convex set and last_out_ is inside it, so the
      // point on the way from last_out_ to `limited` is inside it too.
      const double max_step = s_.rate_max_n_per_s * dt;
      const Eigen::Vector3d d = limited - last_out_;
      const double n = d.norm();
      if (n > max_step) c = last_out_ + d * (max_step / n);
    } else if (!have_tick_) {
      // The first tick of a run has no slew reference but the zero of reset().
      const double max_step = s_.rate_max_n_per_s * s_.sensor_period_s;
      const double n = limited.norm();
      if (n > max_step) c = limited * (max_step / n);
    }
    if ((c - in.command_n).norm() > 1e-12) ++clamped_ticks_;
    out.command_n = c;
  } else {
    // Linear ramp from the last output to zero, reached ramp_down_s after the latch. The
    // scaled vector stays inside mu·fz, and clamping it keeps it inside the margin too (the
    // margin does not scale); its norm still only falls.
    const double left = s_.ramp_down_s - 1e-9 * static_cast<double>(in.t_ns - latched_t_ns_);
    const double k = std::clamp(left / s_.ramp_down_s, 0.0, 1.0);
    out.command_n = clamp_limits(ramp_from_ * k);
    if (k <= 0) {
      state_ = State::stopped;
      out.command_n.setZero();
    }
    out.disengage = state_ == State::stopped;
  }

  have_tick_ = true;
  last_t_ns_ = in.t_ns;
  last_raw_ = in.command_n;
  last_out_ = out.command_n;
  last_in_ = in;
  return out;
}

Supervisor::ClearResult Supervisor::clear() noexcept {
  if (state_ == State::running) {
    std::snprintf(clear_text_, sizeof clear_text_, "nothing to clear");
    return ClearResult::not_latched;
  }
  if (state_ == State::ramping_down) {
    std::snprintf(clear_text_, sizeof clear_text_, "refused: still ramping the force to zero (%s)", reason_text_);
    return ClearResult::still_ramping;
  }
  char text[160];
  const StopReason r = check(last_in_, last_rate_, text, sizeof text);
  if (r != StopReason::none) {
    std::snprintf(clear_text_, sizeof clear_text_, "refused: %s: %s", to_string(r), text);
    return ClearResult::condition_persists;
  }
  std::snprintf(clear_text_, sizeof clear_text_, "cleared (%s)", reason_text_);
  state_ = State::running;
  reason_ = StopReason::none;
  reason_text_[0] = '\0';
  last_out_.setZero();
  ramp_from_.setZero();
  return ClearResult::cleared;
}

}  // namespace nf::haptic
