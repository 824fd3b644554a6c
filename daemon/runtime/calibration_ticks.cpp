// Flying a calibration run (docs/calibration.md "Procedure", "What is recorded", "Safety
// behaviour"): the program handed to the control thread, then its ticks drained on the
// worker until the device has landed — the tick log, each completed hold's calib_setpoint
// event and the run state, progress for status, the camera and recording watches, and a
// supervisor stop's trace.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <utility>
#include <vector>

#include "daemon/runtime/calibration_run.h"
#include "daemon/runtime/log.h"
#include "session/tick_log.h"
#include "common/error.h"

namespace nf::rt::calib {

using haptic::Supervisor;
using haptic::Trajectory;

namespace {

// <stem>.ticks.csv: every control tick, appended (a resume continues the file).
class TickLog {
 public:
  TickLog(const std::filesystem::path& path, const std::string& subject) : path_(path), subject_(subject) {
    out_.open(path, std::ios::app);
    if (!out_) NF_LOG_WARN("calibrate %s: %s: cannot write the tick log", subject.c_str(), path.c_str());
    if (out_.tellp() == 0)
      session::write_tick_log_header(out_);
  }
  void write(const CalTick& tk) {
    session::TickRecord row{tk.t_ns, to_string(tk.phase), tk.index, int(tk.sp_phase), {}, {}, {}, {},
                            haptic::to_string(Supervisor::State(tk.sup_state)), tk.engaged};
    for (int k = 0; k < 3; ++k)
      row.desired[k] = tk.desired[k], row.command[k] = tk.command[k], row.measured[k] = tk.measured[k],
      row.contact[k] = tk.contact[k];
    session::write_tick_row(out_, row);
  }
  void finish() {
    out_.flush();
    if (!out_) NF_LOG_WARN("calibrate %s: %s: the tick log is incomplete (disk full?)", subject_.c_str(), path_.c_str());
  }

 private:
  std::filesystem::path path_;
  std::string subject_;
  std::ofstream out_;
};

// What the ticks tell: the setpoint in flight and its hold, the tracking errors, and a
// supervisor stop (the ticks from shortly before the latch to the landing).
class TickMonitor {
 public:
  explicit TickMonitor(RunContext& ctx) : ctx_(ctx) {}

  // One tick, in order. Returns true on the landing tick.
  bool on_tick(const CalTick& tk) {
    const bool running = tk.sup_state == uint8_t(Supervisor::State::running);
    if (!running && !latched) {
      latched = true;
      latch_t = tk.t_ns;
      trace_ = pre_;
    }
    if (latched) {
      if (trace_.size() < 4000) trace_.push_back(tk);
      const double un = std::sqrt(tk.command[0] * tk.command[0] + tk.command[1] * tk.command[1] +
                                  tk.command[2] * tk.command[2]);
      if (zero_t == 0 && un == 0) zero_t = tk.t_ns;
    } else {
      pre_.push_back(tk);
      if (pre_.size() > 10) pre_.erase(pre_.begin());
    }
    if (tk.phase == CalPhase::done) {
      landed_t = tk.t_ns;
      if (!latched) complete_hold();
      return true;
    }
    if (tk.phase != phase || tk.index != index) {  // the next setpoint
      complete_hold();
      phase = tk.phase;
      index = tk.index;
      hold_start_ = 0;
      hold_clean_ = true;
      hold_err2_ = 0;
      hold_n_ = 0;
    }
    if (!running) hold_clean_ = false;
    if (tk.sp_phase == uint8_t(Trajectory::Phase::hold) &&
        (tk.phase == CalPhase::calibration || tk.phase == CalPhase::validation) && running) {
      if (hold_start_ == 0) hold_start_ = tk.t_ns;
      hold_last_ = tk.t_ns;
      double e2 = 0, t2 = 0;
      for (int k = 0; k < 3; ++k) {
        e2 += (tk.desired[k] - tk.measured[k]) * (tk.desired[k] - tk.measured[k]);
        t2 += (tk.desired[k] - tk.contact[k]) * (tk.desired[k] - tk.contact[k]);
      }
      hold_err2_ += e2, ++hold_n_;
      all_err2_ += e2, ++all_n_;
      if (std::isfinite(t2)) truth_err2_ += t2, ++truth_n_;
      if (recent_.size() < 500) recent_.emplace_back(tk.t_ns, e2);
      else recent_[recent_head_] = {tk.t_ns, e2}, recent_head_ = (recent_head_ + 1) % recent_.size();
    }
    return false;
  }

  // Progress into status at `now`.
  void publish(int64_t now, int64_t t_start) {
    double rr = 0;
    size_t rn = 0;
    for (const auto& [t, e2] : recent_)
      if (now - t < 1'000'000'000) rr += e2, ++rn;
    Run& r = ctx_.r;
    ctx_.set([&] {
      r.phase = phase;
      r.index = index;
      r.elapsed_s = 1e-9 * double(now - t_start);
      r.tracking_rms_n = rn ? std::sqrt(rr / double(rn)) : 0;
      r.hold_rms_n = all_n_ ? std::sqrt(all_err2_ / double(all_n_)) : 0;
      r.truth_rms_n = truth_n_ ? std::sqrt(truth_err2_ / double(truth_n_)) : NAN;
    });
  }

  // The supervisor stop into last_stop, the session and the log.
  void record_stop() {
    HapticPath& path = ctx_.path;
    nlohmann::json tr = nlohmann::json::array();
    for (const CalTick& t : trace_) tr.push_back({1e-6 * double(t.t_ns - latch_t), t.command[0], t.command[1], t.command[2]});
    const nlohmann::json stop_info = {
        {"reason", haptic::to_string(path.reason())},
        {"text", path.reason_text()},
        {"latched_t_ns", latch_t},
        {"zero_t_ns", zero_t},
        {"landed_t_ns", landed_t},
        {"ramp_ms", zero_t ? nlohmann::json(1e-6 * double(zero_t - latch_t)) : nlohmann::json(nullptr)},
        {"landed_ms", 1e-6 * double(landed_t - latch_t)},
        {"trace_columns", "t_ms_from_latch,u_x,u_y,u_z"},
        {"trace", tr}};
    ctx_.set_last_stop(stop_info);
    ctx_.env.event(latch_t, {{"event", "calib_safety_stop"}, {"reason", stop_info["reason"]}, {"text", stop_info["text"]},
                             {"ramp_ms", stop_info["ramp_ms"]}, {"landed_ms", stop_info["landed_ms"]}});
    NF_LOG_WARN("calibrate %s: supervisor stop: %s (force zero after %.1f ms, landed after %.1f ms)",
                ctx_.r.subject.c_str(), path.reason_text(), zero_t ? 1e-6 * double(zero_t - latch_t) : -1.0,
                1e-6 * double(landed_t - latch_t));
  }

  CalPhase phase = CalPhase::none;  // the setpoint in flight
  int index = -1;
  bool latched = false;
  int64_t latch_t = 0, zero_t = 0, landed_t = 0;

 private:
  // The setpoint just left: a clean hold of >= 90 % of hold_s is a calib_setpoint event and
  // one more setpoint done.
  void complete_hold() {
    Run& r = ctx_.r;
    if (index < 0 || hold_start_ == 0 || !hold_clean_) return;
    if (phase != CalPhase::calibration && phase != CalPhase::validation) return;
    const double held = 1e-9 * double(hold_last_ - hold_start_);
    if (held < 0.9 * r.traj.hold_s) return;
    const auto& pts = phase == CalPhase::calibration ? r.cal_points : r.val_points;
    const double rms = hold_n_ ? std::sqrt(hold_err2_ / double(hold_n_)) : 0;
    ctx_.env.event(hold_last_, {{"event", "calib_setpoint"}, {"phase", to_string(phase)}, {"index", index},
                                {"force", vec(pts[size_t(index)])}, {"hold_start_t_ns", hold_start_},
                                {"hold_end_t_ns", hold_last_}, {"hold_rms_n", rms}});
    ctx_.set([&] {
      if (phase == CalPhase::calibration) r.cal_done = index + 1;
      else r.val_done = index + 1;
    });
    // Mid-flight the state is a resume hint (resume takes the smaller of it and the
    // session's setpoint events): a write that fails (disk full; the previous state
    // stays whole) must not abort the flight. The recording watch stops the run.
    try {
      write_run_state(r, false);
    } catch (const Error& e) {
      NF_LOG_WARN("calibrate %s: run state not saved: %s", r.subject.c_str(), e.what());
    }
  }

  RunContext& ctx_;
  int64_t hold_start_ = 0, hold_last_ = 0;
  bool hold_clean_ = true;
  double hold_err2_ = 0;
  size_t hold_n_ = 0;
  double all_err2_ = 0, truth_err2_ = 0;
  size_t all_n_ = 0, truth_n_ = 0;
  std::vector<std::pair<int64_t, double>> recent_;  // (t, |e|²) of recent hold ticks
  size_t recent_head_ = 0;
  std::vector<CalTick> pre_;  // the last ticks before a latch
  std::vector<CalTick> trace_;
};

}  // namespace

Program make_run_program(const RunContext& ctx) {
  const CalibrationConfig& cfg = ctx.cfg;
  const Run& r = ctx.r;
  ProgramPlan plan;
  plan.preload = Eigen::Vector3d(0, 0, cfg.preload_n > 0 ? cfg.preload_n : r.traj.fz_min_n);
  plan.engage_s = cfg.engage_s;
  plan.cal_points = r.cal_points;
  plan.val_points = r.val_points;
  plan.cal_from = r.cal_done0;
  plan.val_from = r.val_done0;
  plan.ramp_s = r.traj.ramp_s;
  plan.hold_s = r.traj.hold_s;
  plan.rate_n_per_s = r.traj.ramp_rate_max_n_per_s > 0 ? r.traj.ramp_rate_max_n_per_s : cfg.controller.setpoint_rate_n_per_s;
  plan.break_every = r.break_every;
  plan.break_s = r.break_s;
  return make_program(plan);
}

int64_t engage(RunContext& ctx, const Program& prog) {
  const Run& r = ctx.r;
  ctx.stage(CalStage::engaging, haptic::to_string(Supervisor::State::running));
  if (ctx.aborted()) throw Error("stopped before engaging");
  ctx.path.ticks().clear();
  ctx.path.device().clear_faults();
  ctx.path.device().engage();  // throws nf::Error naming the device and cause
  const int64_t t_start = ctx.clock.now_ns();
  ctx.env.event(t_start, {{"event", "calib_start"}, {"subject", r.subject}, {"resume", r.resume},
                          {"done", {{"calibration", r.cal_done0}, {"validation", r.val_done0}}},
                          {"trajectory", to_json(r.traj)}, {"preload_n", prog.preload[2]}});
  ctx.path.start(&prog, t_start);
  ctx.stage(CalStage::running, r.estimate);
  return t_start;
}

Flight fly(RunContext& ctx, int64_t t_start) {
  const CalibrationEnv& env = ctx.env;
  HapticPath& path = ctx.path;
  Run& r = ctx.r;
  TickLog log(r.tick_log, r.subject);
  TickMonitor mon(ctx);
  Flight out;
  bool landed = false;
  int64_t last_broadcast = 0;
  // Camera watch: the run needs its frames; a camera that stops delivering stops the run.
  uint64_t frames_seen = env.frames_processed();
  int64_t frames_changed_t = ctx.clock.now_ns();
  CalTick tk;
  while (!landed) {
    bool any = false;
    // The landing tick is pushed before the state leaves running: seen now, it is in the ring.
    const bool not_running = path.state() != HapticPath::State::running;
    while (path.ticks().pop(tk)) {
      any = true;
      log.write(tk);
      if (mon.on_tick(tk)) {
        landed = true;
        break;
      }
    }
    if (!any) ctx.wait_ms(10);
    const int64_t now = ctx.clock.now_ns();
    mon.publish(now, t_start);
    if (env.broadcast && now - last_broadcast > 250'000'000) {
      last_broadcast = now;
      nlohmann::json s = ctx.status();
      s["type"] = "calibration";
      env.broadcast(s);
    }
    if (ctx.abort_requested() && now - t_start > 0) path.request_stop();
    if (const uint64_t fp = env.frames_processed(); fp != frames_seen) {
      frames_seen = fp;
      frames_changed_t = now;
    } else if (ctx.cfg.camera_timeout_ms > 0 && out.lost.empty() && !mon.latched &&
               double(now - frames_changed_t) > 1e6 * ctx.cfg.camera_timeout_ms) {
      char d[200];
      std::snprintf(d, sizeof d, "camera lost: no frame for %.0f ms during %s setpoint %d",
                    1e-6 * double(now - frames_changed_t), to_string(mon.phase), mon.index);
      out.lost = d;
      NF_LOG_WARN("calibrate %s: %s; stopping the run", r.subject.c_str(), d);
      env.event(now, {{"event", "calib_camera_lost"}, {"text", out.lost}});
      path.request_stop();
    }
    // Recording watch: a run whose session stopped recording (disk full) is wasted.
    if (out.lost.empty() && !mon.latched && env.recording_lost) {
      if (std::string why = env.recording_lost(); !why.empty()) {
        out.lost = "recording stopped: " + why;
        ctx.recording = false;  // the recorder closed the file (cut back to its last flush)
        NF_LOG_WARN("calibrate %s: %s; stopping the run", r.subject.c_str(), out.lost.c_str());
        path.request_stop();
      }
    }
    if (!landed && not_running) {  // landed, its tick lost to a full ring
      landed = true;
      mon.landed_t = now;
    }
  }
  log.finish();
  out.latched = mon.latched;
  if (mon.latched) mon.record_stop();
  return out;
}

}  // namespace nf::rt::calib
