// The Calibrator (docs/calibration.md): the control socket's calibrate_* calls and the
// worker thread that sequences a run's stages (calibration_run.h):
//   prechecks → recording → engaging → running (fly) → landed → fitting → done
// A failure anywhere lands the device and ends the run failed; a supervisor or operator
// stop ends it stopped (resumable).
#include "daemon/runtime/calibration.h"

#include <pthread.h>

#include <cmath>
#include <future>
#include <string>

#include "daemon/runtime/calibration_run.h"
#include "daemon/runtime/log.h"
#include "drivers/sim_world.h"
#include "common/error.h"

namespace nf::rt {

namespace fs = std::filesystem;
using haptic::Supervisor;

const char* to_string(CalStage s) noexcept {
  switch (s) {
    case CalStage::idle: return "idle";
    case CalStage::starting: return "starting";
    case CalStage::prechecks: return "prechecks";
    case CalStage::engaging: return "engaging";
    case CalStage::running: return "running";
    case CalStage::fitting: return "fitting";
    case CalStage::done: return "done";
    case CalStage::stopped: return "stopped";
    case CalStage::failed: return "failed";
  }
  return "?";
}

bool finished(CalStage s) noexcept {
  return s == CalStage::idle || s == CalStage::done || s == CalStage::stopped || s == CalStage::failed;
}

namespace {

// calibrate_status.supervisor.device
const char* device_state(HapticPath::State s) {
  return s == HapticPath::State::running ? "engaged" : s == HapticPath::State::landed ? "landed" : "idle";
}

}  // namespace

// ---------------------------------------------------------------------------------------
// The worker's context and the recorder hand-shake

namespace calib {

void RunContext::stage(CalStage s, const std::string& msg) {
  set([&] {
    r.stage = s;
    r.message = msg;
  });
  NF_LOG_INFO("calibrate %s: %s%s%s", r.subject.c_str(), to_string(s), msg.empty() ? "" : ": ", msg.c_str());
  if (env.broadcast) env.broadcast({{"type", "event"}, {"event", "calibrate"}, {"stage", to_string(s)}, {"message", msg}});
}

void RunContext::fail(const std::string& why) {
  set([&] { r.error = why; });
  stage(CalStage::failed, why);
  NF_LOG_ERR("calibrate %s failed: %s", r.subject.c_str(), why.c_str());
}

void RunContext::set_last_stop(const nlohmann::json& j) {
  set([&] { last_stop_ = j; });
}

void RunContext::wait_ms(double ms) {
  clock.wait_until(clock.now_ns() + int64_t(ms * 1e6));
}

void start_recording(RunContext& ctx) {
  const Run& r = ctx.r;
  const nlohmann::json meta = {{"source", "nailforce calibrate"},
                               {"subject", r.subject},
                               {"calibration", {{"trajectory", to_json(r.traj)}, {"method", r.method},
                                                {"fit_frames", ctx.cfg.fit_frames}, {"backend", ctx.cfg.backend}}}};
  // Shared with the callback: a recorder that answers after the 10 s does not write into a
  // promise that is gone.
  auto p = std::make_shared<std::promise<RunContext::Reply>>();
  auto f = p->get_future();
  fs::create_directories(ctx.env.session_dir);
  ctx.env.record_start(r.session, meta, r.resume, [p](bool ok, const nlohmann::json& res) { p->set_value({ok, res}); });
  if (!ctx.wait_reply(f, 10'000)) throw Error("the recorder did not start within 10 s");
  const auto [ok, res] = f.get();
  if (!ok) throw Error("recording " + r.session.string() + ": " + res.value("message", std::string("failed")));
  ctx.recording = true;
  write_run_state(r, false);
}

void stop_recording(RunContext& ctx) {
  if (!ctx.recording) return;
  ctx.recording = false;
  auto p = std::make_shared<std::promise<RunContext::Reply>>();
  auto f = p->get_future();
  ctx.env.record_stop([p](bool ok, const nlohmann::json& res) { p->set_value({ok, res}); });
  if (!ctx.wait_reply(f, 10'000)) throw Error("the recorder did not stop within 10 s");
  const auto [ok, res] = f.get();
  if (!ok) throw Error("recording: " + res.value("message", std::string("failed")));
}

}  // namespace calib

// ---------------------------------------------------------------------------------------
// The calls of the main thread

Calibrator::Calibrator(const CalibrationConfig& cfg, CalibrationEnv env, HapticPath& path)
    : cfg_(cfg), env_(std::move(env)), path_(path) {}

Calibrator::~Calibrator() {
  abort_ = true;
  path_.request_stop();
  if (thread_.joinable()) thread_.join();
  if (estop_) estop_->stop();
}

bool Calibrator::active() const {
  std::lock_guard lock(mu_);
  return run_ && !finished(run_->stage);
}

nlohmann::json Calibrator::start(const nlohmann::json& b) {
  calib::check_start_keys(b);
  if (active()) {
    std::lock_guard lock(mu_);
    throw CalError{"busy", std::string("a calibration run is in progress (") + to_string(run_->stage) +
                               "): `nailforce calibrate stop` ends it"};
  }
  if (path_.latched() || path_.state() != HapticPath::State::idle)
    throw CalError{"latched", std::string("the supervisor stopped the last run (") + haptic::to_string(path_.reason()) +
                                  ": " + path_.reason_text() + "); `nailforce calibrate clear` once it is safe"};
  if (thread_.joinable()) thread_.join();

  std::shared_ptr<calib::Run> run = calib::make_run(b, cfg_, env_, path_);
  {
    std::lock_guard lock(mu_);
    run_ = run;
  }
  abort_ = false;
  thread_ = std::thread([this, run] {
    pthread_setname_np(pthread_self(), "nf-calibrate");
    worker(run);
  });
  return {{"session", run->session.string()},
          {"resume", run->resume},
          {"subject", run->subject},
          {"setpoints", run->cal_points.size()},
          {"validation_points", run->val_points.size()},
          {"done", {{"calibration", run->cal_done0}, {"validation", run->val_done0}}},
          {"estimate", run->estimate},
          {"trajectory", calib::to_json(run->traj)}};
}

nlohmann::json Calibrator::stop() {
  std::shared_ptr<calib::Run> r;
  {
    std::lock_guard lock(mu_);
    r = run_;
  }
  const bool was_active = active();
  if (r) r->stop_requested = true;
  path_.request_stop();  // the supervisor latches operator_stop at its next step
  return {{"stopping", was_active}};
}

void Calibrator::clear(std::function<void(bool, const nlohmann::json&)> done) {
  if (clear_) return done(false, {{"code", "busy"}, {"message", "a clear is already pending"}});
  if (path_.state() == HapticPath::State::running)
    return done(false, {{"code", "busy"}, {"message", "the device is flying: `nailforce calibrate stop` first"}});
  if (!path_.latched()) return done(false, {{"code", "not_latched"}, {"message", "the supervisor has nothing latched"}});
  const uint64_t gen = path_.clear_generation();
  path_.request_clear();
  clear_ = PendingClear{gen, env_.clock->now_ns() + 1'000'000'000, std::move(done)};
}

void Calibrator::on_timer(int64_t now) {
  path_.heartbeat(now);
  if (clear_) {
    if (path_.clear_generation() != clear_->gen) {
      const auto r = path_.clear_result();
      auto done = std::move(clear_->done);
      clear_.reset();
      if (r == Supervisor::ClearResult::cleared) {
        path_.request_release();
        NF_LOG_NOTICE("calibrate: supervisor latch cleared by the operator");
        if (env_.broadcast) env_.broadcast({{"type", "event"}, {"event", "calibrate_cleared"}});
        done(true, {{"cleared", true}});
      } else {
        done(false, {{"code", r == Supervisor::ClearResult::condition_persists ? "condition_persists" : haptic::to_string(r)},
                     {"message", std::string("clear refused: ") + path_.clear_text()}});
      }
    } else if (now > clear_->deadline_ns) {
      auto done = std::move(clear_->done);
      clear_.reset();
      done(false, {{"code", "timeout"}, {"message", "the control thread did not answer within 1 s"}});
    }
  }
}

nlohmann::json Calibrator::status() const {
  std::lock_guard lock(mu_);
  nlohmann::json sup = {{"state", haptic::to_string(path_.latched() ? Supervisor::State::stopped : Supervisor::State::running)},
                        {"latched", path_.latched()},
                        {"device", device_state(path_.state())}};
  if (path_.latched()) {
    sup["reason"] = haptic::to_string(path_.reason());
    sup["text"] = path_.reason_text();
  } else {
    sup["reason"] = nullptr;
  }
  nlohmann::json j = {{"type", "calibration"}, {"enabled", cfg_.enabled}, {"supervisor", sup}};
  j["last_stop"] = last_stop_.is_null() ? nlohmann::json(nullptr) : last_stop_;
  if (!run_) {
    j["state"] = to_string(CalStage::idle);
    return j;
  }
  const calib::Run& r = *run_;
  const int n = int(r.cal_points.size() + r.val_points.size());
  const int i = r.cal_done + r.val_done;
  j["state"] = to_string(r.stage);
  j["message"] = r.message;
  j["error"] = r.error.empty() ? nlohmann::json(nullptr) : nlohmann::json(r.error);
  j["subject"] = r.subject;
  j["session"] = r.session.string();
  j["resume"] = r.resume;
  j["estimate"] = r.estimate;
  j["setpoint"] = i;
  j["setpoints"] = n;
  j["calibration"] = {{"done", r.cal_done}, {"total", r.cal_points.size()}};
  j["validation"] = {{"done", r.val_done}, {"total", r.val_points.size()}};
  j["phase"] = to_string(r.phase);
  j["index"] = r.index;
  {  // the current setpoint and the cone: the view's guided display (docs/view.md)
    const bool sp = (r.phase == CalPhase::calibration || r.phase == CalPhase::validation) && r.index >= 0;
    const auto& pts = r.phase == CalPhase::validation ? r.val_points : r.cal_points;
    j["target"] = sp && r.index < int(pts.size()) ? calib::vec(pts[size_t(r.index)]) : nlohmann::json(nullptr);
    j["cone"] = {{"mu", r.traj.mu}, {"fz_min_n", r.traj.fz_min_n}, {"fz_max_n", r.traj.fz_max_n},
                 {"fs_max_n", r.traj.fs_max_n}};
  }
  j["elapsed_s"] = r.elapsed_s;
  j["eta_s"] = std::max(0.0, r.program_s - r.elapsed_s);
  j["tracking_rms_n"] = r.tracking_rms_n;
  j["hold_rms_n"] = r.hold_rms_n;
  j["truth_rms_n"] = std::isfinite(r.truth_rms_n) ? nlohmann::json(r.truth_rms_n) : nlohmann::json(nullptr);
  j["prechecks"] = r.prechecks;
  j["result"] = r.result.is_null() ? nlohmann::json(nullptr) : r.result;
  j["tick_drops"] = path_.tick_drops();
  return j;
}

// ---------------------------------------------------------------------------------------
// The worker

void Calibrator::sequence(calib::RunContext& ctx, Program& prog) {
  calib::Run& r = ctx.r;
  ctx.stage(CalStage::prechecks, "");
  if (env_.sim) env_.sim->use_plant(true, ctx.clock.now_ns());  // the plate clear of the pad
  calib::run_prechecks(ctx);
  calib::start_recording(ctx);
  prog = calib::make_run_program(ctx);
  ctx.set([&] { r.program_s = prog.duration_s() + cfg_.controller.gain_ramp_s; });
  const int64_t t_start = calib::engage(ctx, prog);
  const calib::Flight flight = calib::fly(ctx, t_start);
  if (!flight.latched) {
    env_.event(ctx.clock.now_ns(), {{"event", "calib_landed"}});
    path_.request_release();
    ctx.wait_for([&] { return path_.state() == HapticPath::State::idle; }, 1000, 5);
  }
  calib::stop_recording(ctx);
  if (env_.sim) env_.sim->use_plant(false, ctx.clock.now_ns());
  if (flight.latched) {
    const std::string why = flight.lost.empty()
                                ? std::string(haptic::to_string(path_.reason())) + ": " + path_.reason_text()
                                : flight.lost + " (force ramped to zero, device landed)";
    ctx.set([&] { r.error = why; });
    ctx.stage(CalStage::stopped, why + (path_.reason() == haptic::StopReason::operator_stop && flight.lost.empty()
                                            ? ""
                                            : "; `nailforce calibrate clear`, then `nailforce calibrate --resume`"));
    return;
  }
  ctx.stage(CalStage::fitting, r.method + " on " + cfg_.fit_frames + " frames");
  const nlohmann::json res = calib::fit_and_publish(ctx);
  calib::write_run_state(r, true);
  ctx.set([&] { r.result = res; });
  ctx.stage(CalStage::done, "model " + res["model_id"].get<std::string>() + " live");
}

void Calibrator::worker(std::shared_ptr<calib::Run> run) {
  calib::RunContext ctx(cfg_, env_, path_, *run, mu_, abort_, estop_, last_stop_, [this] { return status(); });
  Program prog;  // the control thread's while it flies: outlives a failure's landing below
  try {
    sequence(ctx, prog);
  } catch (const std::exception& e) {
    // Whatever failed, the device ends landed (a latched supervisor keeps it so).
    if (path_.state() == HapticPath::State::running) {
      path_.request_stop();
      ctx.wait_for([&] { return path_.state() != HapticPath::State::running; }, 1500, 5);
    }
    if (path_.state() == HapticPath::State::landed && !path_.latched()) path_.request_release();
    if (path_.state() == HapticPath::State::idle) path_.device().disengage();
    try {
      calib::stop_recording(ctx);
    } catch (const std::exception&) {
    }
    if (env_.sim) env_.sim->use_plant(false, ctx.clock.now_ns());
    ctx.fail(e.what());
  }
}

}  // namespace nf::rt
