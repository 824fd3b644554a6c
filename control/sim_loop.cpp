#include "control/sim_loop.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>

#include "common/error.h"

namespace nf::haptic {

SimLoop::SimLoop(const SimLoopSettings& s)
    : dt_s_(1.0 / s.loop_hz),
      dt_ns_(static_cast<int64_t>(std::llround(1e9 / s.loop_hz))),
      plant_(s.plant),
      controller_(s.controller),
      supervisor_(s.supervisor) {
  if (!(s.loop_hz >= 10 && s.loop_hz <= 20000)) throw Error("sim loop: loop_hz out of 10..20000");
  dt_s_ = 1e-9 * static_cast<double>(dt_ns_);
}

void SimLoop::engage(bool ramp_gains) {
  plant_.engage();
  supervisor_.reset(now_ns());
  sample_ = plant_.reading().force_n;
  sample_t_ns_ = now_ns();
  controller_.reset();
  controller_.engage(ramp_gains);
  disengaging_ = false;
}

void SimLoop::disengage() {
  controller_.disengage();
  disengaging_ = true;
}

Eigen::Vector3d SimLoop::control(const Eigen::Vector3d& desired, const PlantReading& r) {
  // The shape of the daemon's control path: anything thrown goes to the supervisor, which
  // then ramps the force down on its own.
  try {
    if (throw_what_) {
      const char* what = throw_what_;
      throw_what_ = nullptr;
      throw std::runtime_error(what);
    }
    return controller_.step(dt_s_, desired, sample_, r.velocity_mps);
  } catch (const std::exception& e) {
    supervisor_.on_exception(e.what());
  }
  return Eigen::Vector3d::Zero();
}

const LoopTick& SimLoop::step(const Eigen::Vector3d& desired) noexcept {
  const int64_t t = now_ns();
  const PlantReading& r = plant_.reading();
  if (!sensor_frozen_) {
    sample_ = r.force_n;
    sample_t_ns_ = t;
  }
  Eigen::Vector3d u = Eigen::Vector3d::Zero();
  try {
    u = control(desired, r);
  } catch (...) {  // control() catches std::exception; anything else is still a stop
    supervisor_.on_exception("unknown exception");
  }
  u += command_offset_;
  if (!heartbeat_stopped_) supervisor_.heartbeat(t);
  SupervisorInput in;
  in.t_ns = t;
  in.command_n = u;
  in.measured_n = sample_;
  in.measured_t_ns = sample_t_ns_;
  in.position_m = r.position_m;
  in.device_faults = r.faults;
  in.estop = estop_;
  const SupervisorOutput out = supervisor_.step(in);

  tick_.t_s = 1e-9 * static_cast<double>(t);
  tick_.desired = desired;
  tick_.controller = u;
  tick_.command = out.command_n;
  tick_.contact = plant_.contact_force();
  tick_.measured = sample_;
  tick_.state = supervisor_.state();

  if (out.disengage && plant_.engaged()) {
    plant_.disengage();
    controller_.reset();
  }
  if (disengaging_ && controller_.mode() == Controller::Mode::idle) {
    plant_.disengage();
    disengaging_ = false;
  }
  plant_.step(dt_s_, out.command_n);
  tick_.engaged = plant_.engaged();
  ++k_;
  return tick_;
}

void SimLoop::run(const Eigen::Vector3d& desired, double duration_s, std::vector<LoopTick>* trace) {
  const int64_t n = std::llround(duration_s / dt_s_);
  for (int64_t i = 0; i < n; ++i) {
    const LoopTick& t = step(desired);
    if (trace) trace->push_back(t);
  }
}

void SimLoop::run(const Trajectory& traj, std::vector<LoopTick>* trace) {
  const double t0 = now_s();
  const int64_t n = std::llround(traj.duration_s() / dt_s_);
  for (int64_t i = 0; i < n; ++i) {
    const LoopTick& t = step(traj.setpoint_at(now_s() - t0).force_n);
    if (trace) trace->push_back(t);
  }
}

// --- Figures --------------------------------------------------------------------------

void approach(SimLoop& loop, const Eigen::Vector3d& f) {
  // Press first (shear without normal force would slide the plate freely), then shear.
  const Eigen::Vector3d normal(0, 0, f.z());
  const int n = static_cast<int>(std::lround(0.3 / loop.dt_s()));
  for (int i = 1; i <= n; ++i) loop.step(normal * (static_cast<double>(i) / n));
  loop.run(normal, 0.3);
  for (int i = 1; i <= n; ++i) loop.step(normal + (f - normal) * (static_cast<double>(i) / n));
  loop.run(f, 1.5);  // long enough for the integrator to take up the levitation bias
}

std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> cone_step_cases(const TrajectorySettings& cone,
                                                                         double step_n) {
  std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> cases;
  const Eigen::Vector3d dirs[6] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  for (double fz = cone.fz_min_n; fz <= cone.fz_max_n + 1e-9; fz += 1.5) {
    const double radius = cone_radius(cone, fz);
    std::vector<Eigen::Vector3d> bases{{0, 0, fz}};
    for (double frac : {0.5, 1.0}) {
      for (int k = 0; k < 4; ++k) {
        const double th = k * std::numbers::pi / 2;
        bases.emplace_back(frac * radius * std::cos(th), frac * radius * std::sin(th), fz);
      }
    }
    for (const Eigen::Vector3d& b : bases) {
      if (b.head<2>().norm() > 1e-9 && radius < 1e-9) continue;
      for (const Eigen::Vector3d& d : dirs) {
        const Eigen::Vector3d to = b + step_n * d;
        if (inside_cone(cone, b, 1e-9) && inside_cone(cone, to, 1e-9)) cases.emplace_back(b, to);
      }
    }
  }
  return cases;
}

std::vector<StepResponse> measure_steps(const SimLoopSettings& s,
                                        const std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>>& cases,
                                        double observe_s) {
  std::vector<StepResponse> out;
  out.reserve(cases.size());
  std::vector<LoopTick> trace;
  for (const auto& [from, to] : cases) {
    SimLoop loop(s);
    loop.engage(false);
    approach(loop, from);
    trace.clear();
    loop.run(to, observe_s, &trace);

    StepResponse r;
    r.from = from;
    r.to = to;
    Eigen::Index axis = 0;
    (to - from).cwiseAbs().maxCoeff(&axis);
    r.axis = static_cast<int>(axis);
    const double step = to[axis] - from[axis];
    const double band = 0.02 * std::abs(step);
    size_t last_out = SIZE_MAX;
    double over = 0;
    for (size_t i = 0; i < trace.size(); ++i) {
      const double f = trace[i].contact[axis];
      if (std::abs(f - to[axis]) > band) last_out = i;
      over = std::max(over, (f - to[axis]) * (step > 0 ? 1 : -1));
    }
    r.overshoot = over / std::abs(step);
    if (last_out == SIZE_MAX) {
      r.settling_s = 0;
      r.settled = true;
    } else {
      r.settled = last_out + 1 < trace.size();
      r.settling_s = static_cast<double>(last_out + 1) * loop.dt_s();
    }
    out.push_back(r);
  }
  return out;
}

HoldTracking measure_holds(const SimLoopSettings& s, const Trajectory& traj) {
  SimLoop loop(s);
  loop.engage(false);
  approach(loop, traj.setpoint_at(-1).force_n);
  std::vector<LoopTick> trace;
  trace.reserve(static_cast<size_t>(traj.duration_s() / loop.dt_s()) + 2);
  const double t0 = loop.now_s();
  loop.run(traj, &trace);

  HoldTracking h;
  h.rms_n.assign(traj.size(), 0);
  h.max_abs_n.assign(traj.size(), 0);
  std::vector<int> n(traj.size(), 0);
  for (const LoopTick& t : trace) {
    const Trajectory::Setpoint sp = traj.setpoint_at(t.t_s - t0);
    if (sp.phase != Trajectory::Phase::hold) continue;
    const double e = (t.contact - sp.force_n).norm();
    const size_t i = static_cast<size_t>(sp.index);
    h.rms_n[i] += e * e;
    h.max_abs_n[i] = std::max(h.max_abs_n[i], e);
    ++n[i];
  }
  for (size_t i = 0; i < h.rms_n.size(); ++i) h.rms_n[i] = n[i] ? std::sqrt(h.rms_n[i] / n[i]) : 0;
  return h;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  const size_t k = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  if (v.size() % 2) return v[k];
  const double hi = v[k];
  const double lo = *std::max_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k));
  return 0.5 * (lo + hi);
}

double max_of(const std::vector<double>& v) { return v.empty() ? 0 : *std::max_element(v.begin(), v.end()); }

}  // namespace nf::haptic
