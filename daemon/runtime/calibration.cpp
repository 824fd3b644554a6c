#include "daemon/runtime/calibration.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <future>
#include <set>

#include "common/settings.h"
#include "daemon/offline/pipeline.h"
#include "daemon/offline/plot.h"
#include "daemon/offline/report.h"
#include "daemon/runtime/file_probe.h"
#include "daemon/runtime/log.h"
#include "daemon/runtime/output_files.h"
#include "session/events.h"
#include "session/session.h"
#include "session/session_file.h"
#include "session/tick_log.h"
#include "daemon/sim/plant_contact.h"
#include "common/error.h"
#include "common/h5.h"
#include "estimator/model_file.h"

namespace nf::rt {

namespace fs = std::filesystem;
using haptic::Supervisor;
using haptic::Trajectory;
using haptic::TrajectorySettings;

// ---------------------------------------------------------------------------------------
// Configuration

CalibrationConfig parse_calibration_config(const toml::table& root) {
  CalibrationConfig c;
  Settings file(root, "");  // the top level: its tables
  if (file.has("haptic")) {
    c.enabled = true;
    c.haptic = file.table("haptic");
    Settings tb(c.haptic, "haptic");
    c.backend = tb.choice("backend", "sim", {"sim", "mlhi"});
    (void)tb.raw(c.backend);  // the backend's own table: read by the device factory
    c.controller = haptic::parse_controller_settings(tb.table("controller"), "haptic.controller");
    c.supervisor = haptic::parse_supervisor_settings(tb.table("supervisor"), "haptic.supervisor");
    tb.finish();
  }
  if (file.has("estop")) {
    c.estop_configured = true;
    c.estop = haptic::parse_estop_settings(file.table("estop"), "estop");
  }
  const toml::table& cal = file.table("calibrate");
  if (!cal.empty() && !c.enabled) throw Error("calibrate: needs a [haptic] table (the device that presses the plate)");
  Settings tb(cal, "calibrate");
  c.trajectory = haptic::parse_trajectory_settings(tb.table("trajectory"), "calibrate.trajectory");
  c.method = tb.string("method", c.method);
  try {
    (void)offline::parse_method(c.method);
  } catch (const Error& e) {
    tb.refuse("method", std::string("a fit method (") + e.what() + ")");
  }
  c.fit_frames = tb.choice("fit_frames", c.fit_frames, {"hold_end", "all"});
  c.hold_end_ms = tb.number("hold_end_ms", c.hold_end_ms, 10, 10000);
  c.resolution = tb.string("resolution", c.resolution);
  {
    int r = 0, k = 0;
    char x = 0;
    if (std::sscanf(c.resolution.c_str(), "%d%c%d", &r, &x, &k) != 3 || x != 'x' || r < 2 || k < 2 || r > 512 || k > 512)
      tb.refuse("resolution", "RxC with 2..512 each, e.g. \"20x20\"");
  }
  c.engage_s = tb.number("engage_s", c.engage_s, 0, 60);
  if (c.enabled && c.engage_s < c.controller.gain_ramp_s)
    tb.refuse("engage_s", ">= haptic.controller.gain_ramp_s (" + fmt_number(c.controller.gain_ramp_s) + ")");
  c.preload_n = tb.number("preload_n", c.preload_n, 0, 20);
  c.break_every = int(tb.integer("break_every", c.break_every, 0, 100000));
  c.break_s = tb.number("break_s", c.break_s, 0.5, 600);
  c.settle_s = tb.number("settle_s", c.settle_s, 0, 60);
  c.tare_samples = int(tb.integer("tare_samples", c.tare_samples, 1, 100000));
  c.sensor_fresh_ms = tb.number("sensor_fresh_ms", c.sensor_fresh_ms, 1, 10000);
  c.min_registered = tb.number("min_registered", c.min_registered, 0, 1);
  c.camera_timeout_ms = tb.number("camera_timeout_ms", c.camera_timeout_ms, 0, 60000);
  c.report = tb.boolean("report", c.report);
  tb.finish();
  return c;
}

// ---------------------------------------------------------------------------------------
// The run

namespace {

nlohmann::json to_json(const TrajectorySettings& s) {
  return {{"grid", s.grid},
          {"df_n", s.df_n},
          {"theta_step_deg", s.theta_step_deg},
          {"mu", s.mu},
          {"fz_min_n", s.fz_min_n},
          {"fz_max_n", s.fz_max_n},
          {"fs_max_n", s.fs_max_n},
          {"order", s.order},
          {"seed", s.seed},
          {"ramp_s", s.ramp_s},
          {"hold_s", s.hold_s},
          {"ramp_rate_max_n_per_s", s.ramp_rate_max_n_per_s},
          {"validation_points", s.validation_points},
          {"validation_seed", s.validation_seed}};
}

TrajectorySettings trajectory_from_json(const nlohmann::json& j) {
  TrajectorySettings s;
  s.grid = j.at("grid");
  s.df_n = j.at("df_n");
  s.theta_step_deg = j.at("theta_step_deg");
  s.mu = j.at("mu");
  s.fz_min_n = j.at("fz_min_n");
  s.fz_max_n = j.at("fz_max_n");
  s.fs_max_n = j.at("fs_max_n");
  s.order = j.at("order");
  s.seed = j.at("seed");
  s.ramp_s = j.at("ramp_s");
  s.hold_s = j.at("hold_s");
  s.ramp_rate_max_n_per_s = j.at("ramp_rate_max_n_per_s");
  s.validation_points = j.at("validation_points");
  s.validation_seed = j.at("validation_seed");
  return s;
}

nlohmann::json vec(const Eigen::Vector3d& v) { return {v[0], v[1], v[2]}; }

// Whole or not at all: a full disk keeps the previous state (output_files.h).
void write_json_atomic(const fs::path& p, const nlohmann::json& j) { write_text_atomically(p, j.dump(2) + "\n"); }

// What a run writes beside its session directory's other files: <stem> + each of these.
const std::vector<std::string> kRunOutputs = {".h5", ".calib.json", ".calib.json.tmp", ".ticks.csv", ".model.h5",
                                              ".report"};

bool valid_subject(const std::string& s) {
  if (s.empty() || s.size() > 64) return false;
  for (char ch : s)
    if (!(std::isalnum(static_cast<unsigned char>(ch)) || ch == '-' || ch == '_')) return false;
  return true;
}

std::string compact_utc_now() {
  std::string s = utc_timestamp(), o;
  for (char ch : s)
    if (ch != ':' && ch != '-') o.push_back(ch);
  return o;
}

// One setpoint whose hold completed: a row of the session's calibration events.
struct HoldWindow {
  CalPhase phase{};
  int index{};
  int64_t start_ns{}, end_ns{};
};

// Read-only, also when the writer was killed (the file is then still marked open for
// SWMR writing).
h5::File open_session_read(const fs::path& path) { return session::open_session_file(path); }

// The calib_setpoint events of a session file.
std::vector<HoldWindow> read_hold_windows(const fs::path& path) {
  std::vector<HoldWindow> out;
  for (const session::Event& e : session::read_events(open_session_read(path))) {
    auto j = nlohmann::json::parse(e.json, nullptr, false);
    if (j.is_discarded() || j.value("event", "") != "calib_setpoint") continue;
    HoldWindow w;
    const std::string ph = j.value("phase", "");
    w.phase = ph == "validation" ? CalPhase::validation : CalPhase::calibration;
    w.index = j.value("index", 0);
    w.start_ns = j.value("hold_start_t_ns", int64_t{0});
    w.end_ns = j.value("hold_end_t_ns", int64_t{0});
    out.push_back(w);
  }
  return out;
}

offline::FrameSet subset(const offline::FrameSet& a, const std::vector<Eigen::Index>& rows) {
  offline::FrameSet b;
  b.rows = a.rows;
  b.cols = a.cols;
  b.P.resize(Eigen::Index(rows.size()), a.P.cols());
  b.F.resize(Eigen::Index(rows.size()), 3);
  for (size_t k = 0; k < rows.size(); ++k) {
    b.P.row(Eigen::Index(k)) = a.P.row(rows[k]);
    b.F.row(Eigen::Index(k)) = a.F.row(rows[k]);
    b.frame.push_back(a.frame[size_t(rows[k])]);
    b.t_ns.push_back(a.t_ns[size_t(rows[k])]);
    b.covered.push_back(a.covered[size_t(rows[k])]);
  }
  b.n_total = rows.size();
  return b;
}

}  // namespace

struct Calibrator::Run {
  // Fixed at start.
  std::string subject;
  TrajectorySettings traj;
  std::string method;
  bool resume = false;
  fs::path session, state_file, tick_log, model_path, report_dir;
  std::vector<Eigen::Vector3d> cal_points, val_points;
  int cal_done0 = 0, val_done0 = 0;  // completed before this run (resume)
  int break_every = 0;
  double break_s = 10;
  int64_t requested_ns = 0;
  std::string estimate;
  // Shared with status() (under Calibrator::mu_).
  std::string stage = "starting";  // prechecks, engaging, running, landing, fitting, done, stopped, failed
  std::string message;
  std::string error;
  int cal_done = 0, val_done = 0;
  CalPhase phase = CalPhase::none;
  int index = -1;
  double elapsed_s = 0, program_s = 0;
  double tracking_rms_n = 0;   // last second of hold ticks, |f_d − f_meas|
  double hold_rms_n = 0;       // every hold tick of this run
  double truth_rms_n = NAN;    // sim: |f_d − f_true| over every hold tick
  nlohmann::json prechecks = nlohmann::json::object();
  nlohmann::json result;       // fit, validation, model
  std::atomic<bool> stop_requested{false};
};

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
  if (!run_) return false;
  const std::string& s = run_->stage;
  return !(s == "done" || s == "stopped" || s == "failed");
}

nlohmann::json Calibrator::start(const nlohmann::json& b) {
  static const std::set<std::string> kKeys = {"cmd", "id", "subject", "trajectory", "mu", "df", "fz_min", "fz_max",
                                              "fs_max", "hold_s", "ramp_s", "validation_points", "order", "seed",
                                              "breaks_every", "break_s", "method", "resume"};
  auto bad = [](const std::string& m) { return CalError{"invalid_value", m}; };
  for (const auto& [k, v] : b.items())
    if (!kKeys.count(k)) throw bad("calibrate_start: unknown parameter \"" + k + "\"");
  auto num = [&](const char* key, double lo, double hi, double& out) {
    if (!b.contains(key)) return;
    if (!b[key].is_number() || !in_range(b[key].get<double>(), lo, hi))
      throw bad(std::string("\"") + key + "\" must be a number " + range_text(lo, hi));
    out = b[key].get<double>();
  };
  if (active()) {
    std::lock_guard lock(mu_);
    throw CalError{"busy", "a calibration run is in progress (" + run_->stage + "): `nailforce calibrate stop` ends it"};
  }
  if (path_.latched() || path_.state() != HapticPath::State::idle)
    throw CalError{"latched", std::string("the supervisor stopped the last run (") + haptic::to_string(path_.reason()) +
                                  ": " + path_.reason_text() + "); `nailforce calibrate clear` once it is safe"};
  if (thread_.joinable()) thread_.join();

  auto run = std::make_shared<Run>();
  bool resume = false;
  if (b.contains("resume")) {
    if (!b["resume"].is_boolean()) throw bad("\"resume\" must be true or false");
    resume = b["resume"];
  }
  if (b.contains("subject")) {
    if (!b["subject"].is_string() || !valid_subject(b["subject"]))
      throw bad("\"subject\" must be 1..64 letters, digits, '-' or '_' (e.g. \"S05\")");
    run->subject = b["subject"];
  }
  run->method = cfg_.method;
  if (b.contains("method")) {
    if (!b["method"].is_string()) throw bad("\"method\" must be a fit method name");
    try {
      (void)offline::parse_method(b["method"]);
    } catch (const Error& e) {
      throw bad(e.what());
    }
    run->method = b["method"];
  }
  const bool has_traj_opts = b.contains("trajectory") || b.contains("mu") || b.contains("df") || b.contains("fz_min") ||
                             b.contains("fz_max") || b.contains("fs_max") || b.contains("hold_s") ||
                             b.contains("ramp_s") || b.contains("validation_points") || b.contains("order") ||
                             b.contains("seed");
  // Before anything moves: the session, state, tick log, model and report go here.
  if (const std::string why = output_dir_problem(env_.session_dir); !why.empty()) throw CalError{"io_error", why};
  if (resume) {
    if (has_traj_opts) throw bad("\"resume\": the trajectory is the interrupted run's; give no trajectory options");
    // The newest unfinished run state in the session directory (of this subject, if given).
    fs::path best;
    fs::file_time_type best_t{};
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(env_.session_dir, ec)) {
      const std::string n = e.path().filename().string();
      if (n.size() < 11 || n.substr(n.size() - 11) != ".calib.json") continue;
      std::ifstream in(e.path());
      auto j = nlohmann::json::parse(in, nullptr, false);
      if (j.is_discarded() || j.value("completed", true)) continue;
      if (!run->subject.empty() && j.value("subject", "") != run->subject) continue;
      if (best.empty() || e.last_write_time() > best_t) best = e.path(), best_t = e.last_write_time();
    }
    if (best.empty())
      throw CalError{"not_found", "no interrupted calibration run to resume in " + env_.session_dir.string() +
                                      (run->subject.empty() ? "" : " for subject " + run->subject)};
    std::ifstream in(best);
    const auto j = nlohmann::json::parse(in, nullptr, false);
    try {
      run->traj = trajectory_from_json(j.at("trajectory"));
      run->subject = j.at("subject");
      run->session = j.at("session").get<std::string>();
      run->cal_done0 = j.at("done").at("calibration");
      run->val_done0 = j.at("done").at("validation");
      if (!b.contains("method")) run->method = j.value("method", cfg_.method);
    } catch (const std::exception& e) {
      throw CalError{"failed", best.string() + ": not a calibration run state (" + e.what() + ")"};
    }
    if (!fs::exists(run->session))
      throw CalError{"not_found", best.string() + ": its session " + run->session.string() + " is gone"};
    // A killed daemon's session holds what its last flush made durable: resume after the
    // setpoints the file itself records (their frames and forces are there too).
    try {
      probe_file("calibration-session", run->session);  // libhdf5 hangs on some damaged files
      std::set<int> cal, val;
      for (const auto& w : read_hold_windows(run->session)) (w.phase == CalPhase::validation ? val : cal).insert(w.index);
      auto contiguous = [](const std::set<int>& s) {
        int n = 0;
        while (s.count(n)) ++n;
        return n;
      };
      run->cal_done0 = std::min(run->cal_done0, contiguous(cal));
      run->val_done0 = run->cal_done0 < int(haptic::cone_grid(run->traj).size()) ? 0 : std::min(run->val_done0, contiguous(val));
    } catch (const Error& e) {
      throw CalError{"failed", run->session.string() + ": cannot read its setpoint events (" + e.what() + ")"};
    }
    run->state_file = best;
    run->resume = true;
  } else {
    if (run->subject.empty()) throw bad("\"subject\" is required (e.g. \"S05\")");
    TrajectorySettings t = cfg_.trajectory;
    if (b.contains("trajectory")) {
      if (!b["trajectory"].is_string() || (b["trajectory"] != "cartesian" && b["trajectory"] != "cylindrical"))
        throw bad("\"trajectory\" must be \"cartesian\" or \"cylindrical\"");
      t.grid = b["trajectory"];
    }
    if (b.contains("order")) {
      if (!b["order"].is_string() || (b["order"] != "serpentine" && b["order"] != "shuffled"))
        throw bad("\"order\" must be \"serpentine\" or \"shuffled\"");
      t.order = b["order"];
    }
    num("mu", 0, 3, t.mu);
    num("df", 0.05, 10, t.df_n);
    num("fz_min", 0.05, 100, t.fz_min_n);
    num("fz_max", 0.05, 100, t.fz_max_n);
    num("fs_max", 0, 100, t.fs_max_n);
    num("hold_s", 0.01, 60, t.hold_s);
    num("ramp_s", 0, 10, t.ramp_s);
    double vp = t.validation_points, seed = double(t.seed);
    num("validation_points", 0, 100000, vp);
    num("seed", 0, 1e15, seed);
    t.validation_points = int(vp);
    t.seed = uint64_t(seed);
    if (t.ramp_rate_max_n_per_s == 0) t.ramp_rate_max_n_per_s = cfg_.controller.setpoint_rate_n_per_s;
    try {
      haptic::validate(t, "calibrate_start");
    } catch (const Error& e) {
      throw bad(e.what());
    }
    run->traj = t;
    // The run's outputs never replace a file: a stem with any of them taken gets "-2", ...
    const std::string base = "calib-" + run->subject + "-" + compact_utc_now();
    const std::string stem = free_stem(env_.session_dir, base, kRunOutputs);
    if (stem.empty()) throw CalError{"exists", (env_.session_dir / base).string() + "*: every name for the run is taken"};
    run->session = env_.session_dir / (stem + ".h5");
    run->state_file = env_.session_dir / (stem + ".calib.json");
  }
  int breaks_every = cfg_.break_every;
  double break_s = cfg_.break_s;
  if (b.contains("breaks_every")) {
    if (!b["breaks_every"].is_number_integer() || b["breaks_every"] < 0 || b["breaks_every"] > 100000)
      throw bad("\"breaks_every\" must be an integer 0..100000 (0: no breaks)");
    breaks_every = b["breaks_every"];
  }
  num("break_s", 0.5, 600, break_s);

  run->cal_points = haptic::cone_grid(run->traj);
  run->val_points = haptic::validation_points(run->traj);
  if (run->cal_done0 > int(run->cal_points.size()) || run->val_done0 > int(run->val_points.size()))
    throw CalError{"failed", run->state_file.string() + ": more setpoints done than the trajectory has"};
  // Safety: every setpoint passes the supervisor's limits unchanged.
  for (const auto* pts : {&run->cal_points, &run->val_points})
    for (const auto& p : *pts)
      if (!path_.supervisor().admissible(p)) {
        char m[256];
        std::snprintf(m, sizeof m,
                      "setpoint (%.3g, %.3g, %.3g) N is outside the supervisor's limits (haptic.supervisor: fz_max_n "
                      "%.3g, mu %.3g, cone_margin_n %.3g, fs_max_n %.3g): lower mu, fs_max or fz_max",
                      p[0], p[1], p[2], cfg_.supervisor.fz_max_n, cfg_.supervisor.mu, cfg_.supervisor.cone_margin_n,
                      cfg_.supervisor.fs_max_n);
        throw bad(m);
      }
  const std::string stem = run->session.stem().string();
  run->tick_log = env_.session_dir / (stem + ".ticks.csv");
  run->model_path = env_.session_dir / (stem + ".model.h5");
  run->report_dir = env_.session_dir / (stem + ".report");
  run->requested_ns = env_.clock->now_ns();
  {
    const Trajectory cal = haptic::make_calibration_trajectory(run->traj);
    run->estimate = haptic::describe(cal) + " + " + std::to_string(run->val_points.size()) + " validation points";
  }
  run->cal_done = run->cal_done0;
  run->val_done = run->val_done0;
  {
    std::lock_guard lock(mu_);
    run_ = run;
  }
  abort_ = false;
  run->break_every = breaks_every;
  run->break_s = break_s;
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
          {"trajectory", to_json(run->traj)}};
}

nlohmann::json Calibrator::stop() {
  std::shared_ptr<Run> r;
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
                        {"device", path_.state() == HapticPath::State::running ? "engaged"
                                   : path_.state() == HapticPath::State::landed ? "landed" : "idle"}};
  if (path_.latched()) {
    sup["reason"] = haptic::to_string(path_.reason());
    sup["text"] = path_.reason_text();
  } else {
    sup["reason"] = nullptr;
  }
  nlohmann::json j = {{"type", "calibration"}, {"enabled", cfg_.enabled}, {"supervisor", sup}};
  j["last_stop"] = last_stop_.is_null() ? nlohmann::json(nullptr) : last_stop_;
  if (!run_) {
    j["state"] = "idle";
    return j;
  }
  const Run& r = *run_;
  const int n = int(r.cal_points.size() + r.val_points.size());
  const int i = r.cal_done + r.val_done;
  j["state"] = r.stage;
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
    j["target"] = sp && r.index < int(pts.size()) ? vec(pts[size_t(r.index)]) : nlohmann::json(nullptr);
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

void Calibrator::worker(std::shared_ptr<Run> run) {
  Run& r = *run;
  Clock& clock = *env_.clock;
  auto set = [&](auto&& f) {
    std::lock_guard lock(mu_);
    f();
  };
  auto stage = [&](const char* s, const std::string& msg) {
    set([&] {
      r.stage = s;
      r.message = msg;
    });
    NF_LOG_INFO("calibrate %s: %s%s%s", r.subject.c_str(), s, msg.empty() ? "" : ": ", msg.c_str());
    if (env_.broadcast) env_.broadcast({{"type", "event"}, {"event", "calibrate"}, {"stage", s}, {"message", msg}});
  };
  auto sleep_ms = [&](int ms) { std::this_thread::sleep_for(std::chrono::milliseconds(ms)); };
  auto aborted = [&] { return abort_.load() || r.stop_requested.load(); };
  bool recording = false;
  auto stop_recording = [&] {
    if (!recording) return;
    recording = false;
    std::promise<std::pair<bool, nlohmann::json>> p;
    auto f = p.get_future();
    env_.record_stop([&p](bool ok, const nlohmann::json& res) { p.set_value({ok, res}); });
    if (f.wait_for(std::chrono::seconds(10)) != std::future_status::ready)
      throw Error("the recorder did not stop within 10 s");
    const auto [ok, res] = f.get();
    if (!ok) throw Error("recording: " + res.value("message", std::string("failed")));
  };
  auto fail = [&](const std::string& why) {
    set([&] { r.error = why; });
    stage("failed", why);
    NF_LOG_ERR("calibrate %s failed: %s", r.subject.c_str(), why.c_str());
  };
  auto persist = [&](bool completed) {
    nlohmann::json st = {{"version", 1},
                         {"session", r.session.string()},
                         {"subject", r.subject},
                         {"method", r.method},
                         {"trajectory", to_json(r.traj)},
                         {"done", {{"calibration", r.cal_done}, {"validation", r.val_done}}},
                         {"completed", completed},
                         {"updated_utc", utc_timestamp()}};
    write_json_atomic(r.state_file, st);
  };

  try {
    // ---- prechecks ----
    stage("prechecks", "");
    if (env_.contact) env_.contact->use_plant(true, clock.now_ns());  // the plate clear of the pad
    auto check = [&](const char* name, bool ok, const std::string& detail) {
      set([&] { r.prechecks[name] = {{"ok", ok}, {"detail", detail}}; });
      if (!ok) throw Error(std::string("precheck ") + name + ": " + detail);
    };
    if (cfg_.estop_configured) {
      if (!estop_) {
        std::string note;
        estop_ = haptic::open_estop(cfg_.estop, &note);  // throws when required and absent
        path_.set_estop_source(estop_.get());
        check("estop", true, estop_ ? "stop button " + haptic::vid_pid(cfg_.estop) + " connected" : note);
      } else {
        check("estop", !estop_->active(), estop_->active() ? "the stop button is pressed or unplugged" : "connected, released");
      }
    } else {
      check("estop", true, "no [estop] configured: stop with Ctrl-C / `nailforce calibrate stop`");
    }
    check("camera", env_.camera_streaming(), env_.camera_streaming() ? "streaming" : "the camera is not streaming");
    {
      const int64_t age = clock.now_ns() - env_.last_sample_t_ns();
      char d[96];
      std::snprintf(d, sizeof d, "newest sample %.1f ms old (limit %.0f ms)", 1e-6 * double(age), cfg_.sensor_fresh_ms);
      check("sensor", double(age) <= cfg_.sensor_fresh_ms * 1e6, d);
    }
    for (int k = 0; k < int(cfg_.settle_s * 100) && !aborted(); ++k) sleep_ms(10);
    if (aborted()) throw Error("stopped during the prechecks");
    {
      const uint64_t g = env_.tare_generation();
      env_.request_tare(cfg_.tare_samples);
      const int64_t deadline = clock.now_ns() + 5'000'000'000;
      while (env_.tare_generation() == g && clock.now_ns() < deadline) sleep_ms(5);
      check("tare", env_.tare_generation() != g,
            env_.tare_generation() != g ? "tared with the plate clear (" + std::to_string(cfg_.tare_samples) + " samples)"
                                        : "the tare did not complete within 5 s");
    }
    {
      const uint64_t f0 = env_.frames_processed(), u0 = env_.frames_unregistered();
      sleep_ms(700);
      const uint64_t nf = env_.frames_processed() - f0, nu = env_.frames_unregistered() - u0;
      const double frac = nf ? 1.0 - double(nu) / double(nf) : 0.0;
      char d[128];
      std::snprintf(d, sizeof d, "%llu of %llu recent frames registered (need %.0f%%)",
                    (unsigned long long)(nf - nu), (unsigned long long)nf, 100 * cfg_.min_registered);
      check("finger", nf >= 5 && frac >= cfg_.min_registered, d);
    }
    check("device", path_.state() == HapticPath::State::idle, "landed and free");

    // ---- recording ----
    {
      nlohmann::json meta = {{"source", "nailforce calibrate"},
                             {"subject", r.subject},
                             {"calibration", {{"trajectory", to_json(r.traj)}, {"method", r.method},
                                              {"fit_frames", cfg_.fit_frames}, {"backend", cfg_.backend}}}};
      std::promise<std::pair<bool, nlohmann::json>> p;
      auto f = p.get_future();
      fs::create_directories(env_.session_dir);
      env_.record_start(r.session, meta, r.resume, [&p](bool ok, const nlohmann::json& res) { p.set_value({ok, res}); });
      if (f.wait_for(std::chrono::seconds(10)) != std::future_status::ready)
        throw Error("the recorder did not start within 10 s");
      const auto [ok, res] = f.get();
      if (!ok) throw Error("recording " + r.session.string() + ": " + res.value("message", std::string("failed")));
      recording = true;
      persist(false);
    }

    // ---- the program ----
    const Eigen::Vector3d preload(0, 0, cfg_.preload_n > 0 ? cfg_.preload_n : r.traj.fz_min_n);
    ProgramPlan plan;
    plan.preload = preload;
    plan.engage_s = cfg_.engage_s;
    plan.cal_points = r.cal_points;
    plan.val_points = r.val_points;
    plan.cal_from = r.cal_done0;
    plan.val_from = r.val_done0;
    plan.ramp_s = r.traj.ramp_s;
    plan.hold_s = r.traj.hold_s;
    plan.rate_n_per_s = r.traj.ramp_rate_max_n_per_s > 0 ? r.traj.ramp_rate_max_n_per_s
                                                         : cfg_.controller.setpoint_rate_n_per_s;
    plan.break_every = r.break_every;
    plan.break_s = r.break_s;
    const Program prog = make_program(plan);
    const double program_s = prog.duration_s() + cfg_.controller.gain_ramp_s;
    set([&] { r.program_s = program_s; });

    // ---- engage ----
    stage("engaging", haptic::to_string(Supervisor::State::running));
    if (aborted()) throw Error("stopped before engaging");
    path_.ticks().clear();
    path_.device().clear_faults();
    path_.device().engage();  // throws nf::Error naming the device and cause
    const int64_t t_start = clock.now_ns();
    env_.event(t_start, {{"event", "calib_start"}, {"subject", r.subject}, {"resume", r.resume},
                         {"done", {{"calibration", r.cal_done0}, {"validation", r.val_done0}}},
                         {"trajectory", to_json(r.traj)}, {"preload_n", preload[2]}});
    path_.start(&prog, t_start);
    stage("running", r.estimate);

    // ---- fly: drain the ticks until the device has landed ----
    std::ofstream log(r.tick_log, std::ios::app);
    if (!log) NF_LOG_WARN("calibrate %s: %s: cannot write the tick log", r.subject.c_str(), r.tick_log.c_str());
    if (log.tellp() == 0)
      session::write_tick_log_header(log);
    CalTick tk;
    CalPhase cur_phase = CalPhase::none;
    int cur_index = -1;
    int64_t hold_start = 0, hold_last = 0;
    bool hold_clean = true;
    double hold_err2 = 0;
    size_t hold_n = 0;
    double all_err2 = 0, truth_err2 = 0;
    size_t all_n = 0, truth_n = 0;
    std::vector<std::pair<int64_t, double>> recent;  // (t, |e|²) of recent hold ticks
    size_t recent_head = 0;
    bool latched_seen = false;
    nlohmann::json stop_info;
    std::vector<CalTick> pre;  // the last ticks before a latch
    std::vector<CalTick> trace;
    int64_t latch_t = 0, zero_t = 0, landed_t = 0;
    bool landed = false;
    int64_t last_broadcast = 0;
    auto complete_hold = [&] {
      if (cur_index < 0 || hold_start == 0 || !hold_clean) return;
      if (cur_phase != CalPhase::calibration && cur_phase != CalPhase::validation) return;
      const double held = 1e-9 * double(hold_last - hold_start);
      if (held < 0.9 * r.traj.hold_s) return;
      const auto& pts = cur_phase == CalPhase::calibration ? r.cal_points : r.val_points;
      const double rms = hold_n ? std::sqrt(hold_err2 / double(hold_n)) : 0;
      env_.event(hold_last, {{"event", "calib_setpoint"}, {"phase", to_string(cur_phase)}, {"index", cur_index},
                             {"force", vec(pts[size_t(cur_index)])}, {"hold_start_t_ns", hold_start},
                             {"hold_end_t_ns", hold_last}, {"hold_rms_n", rms}});
      set([&] {
        if (cur_phase == CalPhase::calibration) r.cal_done = cur_index + 1;
        else r.val_done = cur_index + 1;
      });
      // Mid-flight the state is a resume hint (resume takes the smaller of it and the
      // session's setpoint events): a write that fails (disk full; the previous state
      // stays whole) must not abort the flight. The recording watch below stops the run.
      try {
        persist(false);
      } catch (const Error& e) {
        NF_LOG_WARN("calibrate %s: run state not saved: %s", r.subject.c_str(), e.what());
      }
    };
    // Camera watch: the run needs its frames; a camera that stops delivering stops the run.
    uint64_t frames_seen = env_.frames_processed();
    int64_t frames_changed_t = clock.now_ns();
    std::string lost;  // why the run stopped itself: camera lost, recording lost
    while (!landed) {
      bool any = false;
      // The landing tick is pushed before the state leaves running: seen now, it is in the ring.
      const bool not_running = path_.state() != HapticPath::State::running;
      while (path_.ticks().pop(tk)) {
        any = true;
        session::TickRecord row{tk.t_ns, to_string(tk.phase), tk.index, int(tk.sp_phase), {}, {}, {}, {},
                                haptic::to_string(Supervisor::State(tk.sup_state)), tk.engaged};
        for (int k = 0; k < 3; ++k)
          row.desired[k] = tk.desired[k], row.command[k] = tk.command[k], row.measured[k] = tk.measured[k],
          row.contact[k] = tk.contact[k];
        session::write_tick_row(log, row);
        const bool running = tk.sup_state == uint8_t(Supervisor::State::running);
        // Safety stop: the trace from shortly before the latch to the landing.
        if (!running && !latched_seen) {
          latched_seen = true;
          latch_t = tk.t_ns;
          trace = pre;
        }
        if (latched_seen) {
          if (trace.size() < 4000) trace.push_back(tk);
          const double un = std::sqrt(tk.command[0] * tk.command[0] + tk.command[1] * tk.command[1] +
                                      tk.command[2] * tk.command[2]);
          if (zero_t == 0 && un == 0) zero_t = tk.t_ns;
        } else {
          pre.push_back(tk);
          if (pre.size() > 10) pre.erase(pre.begin());
        }
        if (tk.phase == CalPhase::done) {
          landed = true;
          landed_t = tk.t_ns;
          if (!latched_seen) complete_hold();
          break;
        }
        // Setpoint bookkeeping.
        if (tk.phase != cur_phase || tk.index != cur_index) {
          complete_hold();
          cur_phase = tk.phase;
          cur_index = tk.index;
          hold_start = 0;
          hold_clean = true;
          hold_err2 = 0;
          hold_n = 0;
        }
        if (!running) hold_clean = false;
        if (tk.sp_phase == uint8_t(Trajectory::Phase::hold) &&
            (tk.phase == CalPhase::calibration || tk.phase == CalPhase::validation) && running) {
          if (hold_start == 0) hold_start = tk.t_ns;
          hold_last = tk.t_ns;
          double e2 = 0, t2 = 0;
          for (int k = 0; k < 3; ++k) {
            e2 += (tk.desired[k] - tk.measured[k]) * (tk.desired[k] - tk.measured[k]);
            t2 += (tk.desired[k] - tk.contact[k]) * (tk.desired[k] - tk.contact[k]);
          }
          hold_err2 += e2, ++hold_n;
          all_err2 += e2, ++all_n;
          if (std::isfinite(t2)) truth_err2 += t2, ++truth_n;
          if (recent.size() < 500) recent.emplace_back(tk.t_ns, e2);
          else recent[recent_head] = {tk.t_ns, e2}, recent_head = (recent_head + 1) % recent.size();
        }
      }
      if (!any) sleep_ms(10);
      const int64_t now = clock.now_ns();
      double rr = 0;
      size_t rn = 0;
      for (const auto& [t, e2] : recent)
        if (now - t < 1'000'000'000) rr += e2, ++rn;
      set([&] {
        r.phase = cur_phase;
        r.index = cur_index;
        r.elapsed_s = 1e-9 * double(now - t_start);
        r.tracking_rms_n = rn ? std::sqrt(rr / double(rn)) : 0;
        r.hold_rms_n = all_n ? std::sqrt(all_err2 / double(all_n)) : 0;
        r.truth_rms_n = truth_n ? std::sqrt(truth_err2 / double(truth_n)) : NAN;
      });
      if (env_.broadcast && now - last_broadcast > 250'000'000) {
        last_broadcast = now;
        nlohmann::json s = status();
        s["type"] = "calibration";
        env_.broadcast(s);
      }
      if (abort_ && now - t_start > 0) path_.request_stop();
      if (const uint64_t fp = env_.frames_processed(); fp != frames_seen) {
        frames_seen = fp;
        frames_changed_t = now;
      } else if (cfg_.camera_timeout_ms > 0 && lost.empty() && !latched_seen &&
                 double(now - frames_changed_t) > 1e6 * cfg_.camera_timeout_ms) {
        char d[200];
        std::snprintf(d, sizeof d, "camera lost: no frame for %.0f ms during %s setpoint %d", 1e-6 * double(now - frames_changed_t),
                      to_string(cur_phase), cur_index);
        lost = d;
        NF_LOG_WARN("calibrate %s: %s; stopping the run", r.subject.c_str(), d);
        env_.event(now, {{"event", "calib_camera_lost"}, {"text", lost}});
        path_.request_stop();
      }
      // Recording watch: a run whose session stopped recording (disk full) is wasted.
      if (lost.empty() && !latched_seen && env_.recording_lost) {
        if (std::string why = env_.recording_lost(); !why.empty()) {
          lost = "recording stopped: " + why;
          recording = false;  // the recorder closed the file (cut back to its last flush)
          NF_LOG_WARN("calibrate %s: %s; stopping the run", r.subject.c_str(), lost.c_str());
          path_.request_stop();
        }
      }
      if (!landed && not_running) {  // landed, its tick lost to a full ring
        landed = true;
        landed_t = now;
      }
    }
    log.flush();
    if (!log) NF_LOG_WARN("calibrate %s: %s: the tick log is incomplete (disk full?)", r.subject.c_str(), r.tick_log.c_str());

    if (latched_seen) {
      nlohmann::json tr = nlohmann::json::array();
      for (const CalTick& t : trace)
        tr.push_back({1e-6 * double(t.t_ns - latch_t), t.command[0], t.command[1], t.command[2]});
      stop_info = {{"reason", haptic::to_string(path_.reason())},
                   {"text", path_.reason_text()},
                   {"latched_t_ns", latch_t},
                   {"zero_t_ns", zero_t},
                   {"landed_t_ns", landed_t},
                   {"ramp_ms", zero_t ? nlohmann::json(1e-6 * double(zero_t - latch_t)) : nlohmann::json(nullptr)},
                   {"landed_ms", 1e-6 * double(landed_t - latch_t)},
                   {"trace_columns", "t_ms_from_latch,u_x,u_y,u_z"},
                   {"trace", tr}};
      set([&] { last_stop_ = stop_info; });
      env_.event(latch_t, {{"event", "calib_safety_stop"}, {"reason", stop_info["reason"]}, {"text", stop_info["text"]},
                           {"ramp_ms", stop_info["ramp_ms"]}, {"landed_ms", stop_info["landed_ms"]}});
      NF_LOG_WARN("calibrate %s: supervisor stop: %s (force zero after %.1f ms, landed after %.1f ms)",
                  r.subject.c_str(), path_.reason_text(), zero_t ? 1e-6 * double(zero_t - latch_t) : -1.0,
                  1e-6 * double(landed_t - latch_t));
    } else {
      env_.event(clock.now_ns(), {{"event", "calib_landed"}});
      path_.request_release();
      for (int k = 0; k < 200 && path_.state() != HapticPath::State::idle; ++k) sleep_ms(5);
    }
    stop_recording();
    if (env_.contact) env_.contact->use_plant(false, clock.now_ns());

    if (latched_seen) {
      const std::string why = lost.empty()
                                  ? std::string(haptic::to_string(path_.reason())) + ": " + path_.reason_text()
                                  : lost + " (force ramped to zero, device landed)";
      set([&] { r.error = why; });
      stage("stopped", why + (path_.reason() == haptic::StopReason::operator_stop && lost.empty()
                                  ? ""
                                  : "; `nailforce calibrate clear`, then `nailforce calibrate --resume`"));
      return;
    }

    // ---- fit, validate, report, load ----
    stage("fitting", r.method + " on " + cfg_.fit_frames + " frames");
    const auto t_fit0 = std::chrono::steady_clock::now();
    session::Session s = session::open_session(r.session);
    RegistrationSettings reg;
    std::sscanf(cfg_.resolution.c_str(), "%dx%d", &reg.rows, &reg.cols);
    PairingSettings pairing;
    offline::FrameSet all = offline::register_session(s, reg, pairing, {}, 2);
    const auto windows = read_hold_windows(r.session);
    const double exp_ns = double(env_.exposure_ns);
    std::vector<Eigen::Index> cal_rows, val_rows;
    int64_t cal_lo = INT64_MAX, cal_hi = INT64_MIN, val_lo = INT64_MAX, val_hi = INT64_MIN;
    for (const auto& w : windows) {
      auto& lo = w.phase == CalPhase::calibration ? cal_lo : val_lo;
      auto& hi = w.phase == CalPhase::calibration ? cal_hi : val_hi;
      lo = std::min(lo, w.start_ns - int64_t(1e9 * r.traj.ramp_s));
      hi = std::max(hi, w.end_ns);
    }
    for (Eigen::Index i = 0; i < all.P.rows(); ++i) {
      const int64_t t = all.t_ns[size_t(i)];
      bool in_hold_end = false;
      CalPhase ph = CalPhase::none;
      for (const auto& w : windows) {
        if (double(t) - exp_ns / 2 >= double(w.end_ns) - 1e6 * cfg_.hold_end_ms && double(t) + exp_ns / 2 <= double(w.end_ns) &&
            t >= w.start_ns) {
          in_hold_end = true;
          ph = w.phase;
          break;
        }
      }
      if (cfg_.fit_frames == "hold_end") {
        if (!in_hold_end) continue;
        (ph == CalPhase::calibration ? cal_rows : val_rows).push_back(i);
      } else {
        if (t >= cal_lo && t <= cal_hi) cal_rows.push_back(i);
        else if (t >= val_lo && t <= val_hi) val_rows.push_back(i);
      }
    }
    if (cal_rows.size() < 10)
      throw Error("only " + std::to_string(cal_rows.size()) + " calibration frames usable (" + offline::describe(all) +
                  "): too few to fit");
    const offline::FrameSet cal = subset(all, cal_rows), val = subset(all, val_rows);
    const offline::Method method = offline::parse_method(r.method);
    offline::FitReport fr;
    ModelFile mf = offline::fit(cal, reg, method, s, &fr);
    mf.provenance["sessions"] = {r.session.string()};
    mf.provenance["calibration"] = {{"subject", r.subject}, {"fit_frames", cfg_.fit_frames},
                                    {"frames", cal_rows.size()}, {"trajectory", to_json(r.traj)}};
    write_model(mf, r.model_path);
    nlohmann::json res = {{"model", r.model_path.string()},
                          {"method", method.select ? method.name + " -> " + fr.chosen : method.name},
                          {"fit_frames", cfg_.fit_frames},
                          {"calibration_frames", cal_rows.size()},
                          {"validation_frames", val_rows.size()},
                          {"fit_s", fr.seconds},
                          {"tau_s", fr.tau_s},
                          {"tick_log", r.tick_log.string()}};
    if (val.P.rows() > 0) {
      const offline::Validation v = offline::validate(mf, val);
      res["validation"] = v.to_json();
      if (cfg_.report) {
        offline::write_report(r.report_dir, mf, v, r.session.string(), r.model_path.string(), r.tick_log);
        res["report"] = (r.report_dir / "index.html").string();
      }
    }
    res["seconds"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_fit0).count();
    const std::string id = env_.load_model(r.model_path);
    res["model_id"] = id;
    env_.event(clock.now_ns(), {{"event", "calib_model"}, {"result", res}});
    persist(true);
    set([&] { r.result = res; });
    stage("done", "model " + id + " live");
  } catch (const std::exception& e) {
    // Whatever failed, the device ends landed (a latched supervisor keeps it so).
    if (path_.state() == HapticPath::State::running) {
      path_.request_stop();
      for (int k = 0; k < 300 && path_.state() == HapticPath::State::running; ++k) sleep_ms(5);
    }
    if (path_.state() == HapticPath::State::landed && !path_.latched()) path_.request_release();
    if (path_.state() == HapticPath::State::idle) path_.device().disengage();
    try {
      stop_recording();
    } catch (const std::exception&) {
    }
    if (env_.contact) env_.contact->use_plant(false, clock.now_ns());
    fail(e.what());
  }
}

void read_calibration_session(const std::filesystem::path& path) {
  // What the recorder's append (session/stream_writer.cpp) reads before it writes.
  session::check_recording(path);
  (void)read_hold_windows(path);
}

}  // namespace nf::rt
