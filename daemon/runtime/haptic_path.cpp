#include "daemon/runtime/haptic_path.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <stdexcept>

#include "drivers/sim_world.h"

namespace nf::rt {

const char* to_string(CalPhase p) noexcept {
  switch (p) {
    case CalPhase::none: return "none";
    case CalPhase::engage: return "engage";
    case CalPhase::calibration: return "calibration";
    case CalPhase::validation: return "validation";
    case CalPhase::rest: return "rest";
    case CalPhase::unload: return "unload";
    case CalPhase::landing: return "landing";
    case CalPhase::done: return "done";
  }
  return "?";
}

void Program::add(haptic::Trajectory t, CalPhase phase, int index_base) {
  const double start = duration_s();
  segments.push_back(Segment{std::move(t), phase, index_base, start});
}

double Program::duration_s() const noexcept {
  if (segments.empty()) return engage_s;
  const Segment& s = segments.back();
  return s.start_s + s.traj.duration_s();
}

Program make_program(const ProgramPlan& plan) {
  Program prog;
  prog.preload = plan.preload;
  prog.engage_s = plan.engage_s;
  Eigen::Vector3d last = plan.preload;
  auto add_points = [&](const std::vector<Eigen::Vector3d>& pts, int from, CalPhase phase) {
    const bool breaks = phase == CalPhase::calibration && plan.break_every > 0;
    int i = std::max(from, 0);
    while (i < int(pts.size())) {
      int j = int(pts.size());
      if (breaks) j = std::min(j, (i / plan.break_every + 1) * plan.break_every);
      std::vector<Eigen::Vector3d> chunk(pts.begin() + i, pts.begin() + j);
      prog.add(haptic::Trajectory(chunk, plan.ramp_s, plan.hold_s, last, plan.rate_n_per_s), phase, i);
      last = chunk.back();
      i = j;
      if (breaks && i < int(pts.size())) {
        prog.add(haptic::Trajectory({plan.preload}, plan.break_ramp_s, plan.break_s, last, plan.rate_n_per_s),
                 CalPhase::rest, 0);
        last = plan.preload;
      }
    }
  };
  add_points(plan.cal_points, plan.cal_from, CalPhase::calibration);
  add_points(plan.val_points, plan.val_from, CalPhase::validation);
  prog.add(haptic::Trajectory({plan.preload}, plan.unload_ramp_s, plan.unload_hold_s, last, plan.rate_n_per_s),
           CalPhase::unload, 0);
  return prog;
}

Program::At Program::at(double t_s) const noexcept {
  At a;
  if (t_s < engage_s) {
    a.force = preload;
    a.phase = CalPhase::engage;
    a.index = 0;
    a.sp = haptic::Trajectory::Phase::hold;
    return a;
  }
  for (const Segment& s : segments) {
    const double local = t_s - s.start_s;
    if (local < s.traj.duration_s()) {
      const haptic::Trajectory::Setpoint sp = s.traj.setpoint_at(local);
      a.force = sp.force_n;
      a.phase = s.phase;
      a.index = s.index_base + sp.index;
      a.sp = sp.phase;
      return a;
    }
  }
  a.force = segments.empty() ? preload : segments.back().traj.points().back();
  a.phase = CalPhase::done;
  return a;
}

HapticPath::HapticPath(haptic::HapticDevice& dev, const haptic::ControllerSettings& cs,
                       const haptic::SupervisorSettings& ss, drivers::ContactSink* history, size_t ring)
    : dev_(dev), history_(history), ctrl_(cs), sup_(ss), ticks_(ring) {}

void HapticPath::start(const Program* program, int64_t now_ns) noexcept {
  // Worker, state idle: the control thread does not touch these until the store below.
  sup_.reset(now_ns);
  ctrl_.reset();
  ctrl_.engage(true);
  t0_ns_ = now_ns;
  last_ns_ = now_ns;
  last_t_ns_ = now_ns;
  ctrl_disengaging_ = false;
  latched_.store(false, std::memory_order_release);
  reason_.store(0, std::memory_order_release);
  release_req_.store(false, std::memory_order_relaxed);
  program_.store(program, std::memory_order_release);
  state_.store(State::running, std::memory_order_release);
}

void HapticPath::land() noexcept {
  dev_.command(Eigen::Vector3d::Zero());
  dev_.disengage();
  ctrl_.reset();
  state_.store(State::landed, std::memory_order_release);
}

void HapticPath::tick(int64_t wake_ns, const ForceSample* sample) noexcept {
  const State st = state_.load(std::memory_order_acquire);
  // The control instant: the sample's time when one arrived (the sensor's 2 ms grid, also
  // when a late-woken loop works through a backlog of samples in a burst), else the wake-up
  // time; never backwards. The supervisor's rate and staleness rules are on this time base.
  int64_t now = sample ? sample->t_ns : wake_ns;
  if (st != State::idle) {  // idle: start() (the worker) owns last_t_ns_
    if (now < last_t_ns_) now = last_t_ns_;
    last_t_ns_ = now;
  }
  const double nan = std::numeric_limits<double>::quiet_NaN();
  if (sample) {
    meas_ = Eigen::Vector3d(sample->w[0], sample->w[1], sample->w[2]);
    meas_t_ns_ = sample->t_ns;
    have_sample_ = true;
  }
  if (st == State::idle) {
    // The worker owns the device: the plate is clear of the pad.
    if (history_) history_->publish(now, Eigen::Vector3d::Zero());
    return;
  }

  haptic::DeviceState ds;
  dev_.read(ds);
  Eigen::Vector3d contact(nan, nan, nan);
  const bool known = dev_.true_contact_force(contact);
  if (!known) contact.setConstant(nan);
  if (history_) history_->publish(now, known ? contact : Eigen::Vector3d::Zero());

  const auto* estop = estop_src_.load(std::memory_order_acquire);
  haptic::SupervisorInput in;
  in.t_ns = now;
  in.measured_n = meas_;
  in.measured_t_ns = meas_t_ns_;
  in.position_m = ds.position_m;
  in.device_faults = ds.faults;
  in.estop = estop ? estop->active() : false;

  CalTick tk;
  tk.t_ns = now;
  tk.sample_t_ns = meas_t_ns_;

  if (st == State::landed) {
    // Landed: keep a latched supervisor's view of the inputs current (for clear), command 0.
    if (sup_.state() != haptic::Supervisor::State::running) sup_.step(in);
    if (clear_req_.exchange(false, std::memory_order_acq_rel)) {
      const auto r = sup_.clear();
      std::snprintf(clear_text_, sizeof clear_text_, "%s", sup_.clear_text());
      clear_result_.store(static_cast<uint8_t>(r), std::memory_order_release);
      if (r == haptic::Supervisor::ClearResult::cleared) latched_.store(false, std::memory_order_release);
      clear_gen_.fetch_add(1, std::memory_order_acq_rel);
    }
    if (release_req_.exchange(false, std::memory_order_acq_rel)) {
      state_.store(State::idle, std::memory_order_release);
      return;
    }
    return;
  }

  // Running.
  const Program* prog = program_.load(std::memory_order_acquire);
  const double t_s = 1e-9 * static_cast<double>(now - t0_ns_);
  const Program::At at = prog->at(t_s);
  if (at.phase == CalPhase::done && !ctrl_disengaging_) {
    ctrl_.disengage();  // bumpless: the output falls to zero over gain_ramp_s
    ctrl_disengaging_ = true;
  }
  const double period = 1.0 / ctrl_.settings().loop_hz;
  const double dt = std::clamp(1e-9 * static_cast<double>(now - last_ns_), 0.25 * period, 4 * period);
  last_ns_ = now;
  Eigen::Vector3d u = Eigen::Vector3d::Zero();
  try {
    if (inject_exception_.exchange(false, std::memory_order_acq_rel))
      throw std::runtime_error("injected exception (debug_calibrate_fault)");
    u = ctrl_.step(dt, at.force, meas_, ds.velocity_mps);
  } catch (const std::exception& e) {
    sup_.on_exception(e.what());
  } catch (...) {
    sup_.on_exception("unknown exception");
  }
  in.command_n = u;
  const haptic::SupervisorOutput out = sup_.step(in);
  dev_.command(out.command_n);

  if (sup_.state() != haptic::Supervisor::State::running && !latched_.load(std::memory_order_relaxed)) {
    std::snprintf(reason_text_, sizeof reason_text_, "%s", sup_.reason_text());
    reason_.store(static_cast<uint8_t>(sup_.reason()), std::memory_order_release);
    latched_.store(true, std::memory_order_release);
  }

  for (int k = 0; k < 3; ++k) {
    tk.desired[k] = at.force[k];
    tk.command[k] = out.command_n[k];
    tk.measured[k] = meas_[k];
    tk.contact[k] = contact[k];
  }
  tk.index = at.index;
  tk.phase = at.phase == CalPhase::done ? CalPhase::landing : at.phase;
  tk.sp_phase = static_cast<uint8_t>(at.sp);
  tk.sup_state = static_cast<uint8_t>(sup_.state());
  tk.reason = static_cast<uint8_t>(sup_.reason());
  tk.engaged = ds.engaged;
  const bool done = ctrl_disengaging_ && ctrl_.mode() == haptic::Controller::Mode::idle;
  if (out.disengage || done) {
    tk.engaged = false;
    tk.phase = CalPhase::done;
    ticks_.push(tk);  // before the state store in land(): the worker sees it once landed
    land();
    return;
  }
  ticks_.push(tk);
}

}  // namespace nf::rt
