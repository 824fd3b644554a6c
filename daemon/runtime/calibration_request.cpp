// calibrate_start's request (docs/protocol.md): the parameters checked, a resume's run found
// in the session directory and counted against its session file, the run's file names
// taken; and the run state (<stem>.calib.json) the resume reads.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <set>

#include "daemon/offline/pipeline.h"
#include "daemon/runtime/calibration_run.h"
#include "daemon/runtime/file_probe.h"
#include "daemon/runtime/output_files.h"
#include "common/settings.h"
#include "common/error.h"
#include "common/time.h"

namespace nf::rt::calib {

namespace fs = std::filesystem;
using haptic::Trajectory;
using haptic::TrajectorySettings;

namespace {

// What a run writes beside its session directory's other files: <stem> + each of these.
const std::vector<std::string> kRunOutputs = {".h5", ".calib.json", ".calib.json.tmp", ".ticks.csv", ".model.h5",
                                              ".report"};

bool valid_subject(const std::string& s) {
  if (s.empty() || s.size() > 64) return false;
  for (char ch : s)
    if (!(std::isalnum(static_cast<unsigned char>(ch)) || ch == '-' || ch == '_')) return false;
  return true;
}

CalError bad(const std::string& m) { return CalError{"invalid_value", m}; }

// A number parameter in [lo, hi] into `out` (absent: unchanged).
void number(const nlohmann::json& b, const char* key, double lo, double hi, double& out) {
  if (!b.contains(key)) return;
  if (!b[key].is_number() || !in_range(b[key].get<double>(), lo, hi))
    throw bad(std::string("\"") + key + "\" must be a number " + range_text(lo, hi));
  out = b[key].get<double>();
}

// --resume: the newest unfinished run state in the session directory (of the subject, if
// given), its setpoints done counted against what its session file itself records.
void find_resume(const nlohmann::json& b, const CalibrationConfig& cfg, const CalibrationEnv& env, Run& run) {
  fs::path best;
  fs::file_time_type best_t{};
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(env.session_dir, ec)) {
    const std::string n = e.path().filename().string();
    if (n.size() < 11 || n.substr(n.size() - 11) != ".calib.json") continue;
    std::ifstream in(e.path());
    auto j = nlohmann::json::parse(in, nullptr, false);
    if (j.is_discarded() || j.value("completed", true)) continue;
    if (!run.subject.empty() && j.value("subject", "") != run.subject) continue;
    if (best.empty() || e.last_write_time() > best_t) best = e.path(), best_t = e.last_write_time();
  }
  if (best.empty())
    throw CalError{"not_found", "no interrupted calibration run to resume in " + env.session_dir.string() +
                                    (run.subject.empty() ? "" : " for subject " + run.subject)};
  std::ifstream in(best);
  const auto j = nlohmann::json::parse(in, nullptr, false);
  try {
    run.traj = trajectory_from_json(j.at("trajectory"));
    run.subject = j.at("subject");
    run.session = j.at("session").get<std::string>();
    run.cal_done0 = j.at("done").at("calibration");
    run.val_done0 = j.at("done").at("validation");
    if (!b.contains("method")) run.method = j.value("method", cfg.method);
  } catch (const std::exception& e) {
    throw CalError{"failed", best.string() + ": not a calibration run state (" + e.what() + ")"};
  }
  if (!fs::exists(run.session))
    throw CalError{"not_found", best.string() + ": its session " + run.session.string() + " is gone"};
  // A killed daemon's session holds what its last flush made durable: resume after the
  // setpoints the file itself records (their frames and forces are there too).
  try {
    probe_file("calibration-session", run.session);  // libhdf5 hangs on some damaged files
    std::set<int> cal, val;
    for (const auto& w : read_hold_windows(run.session)) (w.phase == CalPhase::validation ? val : cal).insert(w.index);
    auto contiguous = [](const std::set<int>& s) {
      int n = 0;
      while (s.count(n)) ++n;
      return n;
    };
    run.cal_done0 = std::min(run.cal_done0, contiguous(cal));
    run.val_done0 = run.cal_done0 < int(haptic::cone_grid(run.traj).size()) ? 0 : std::min(run.val_done0, contiguous(val));
  } catch (const Error& e) {
    throw CalError{"failed", run.session.string() + ": cannot read its setpoint events (" + e.what() + ")"};
  }
  run.state_file = best;
  run.resume = true;
}

// A new run: the trajectory from the config and the request, the names never taken.
void new_run(const nlohmann::json& b, const CalibrationConfig& cfg, const CalibrationEnv& env, Run& run) {
  if (run.subject.empty()) throw bad("\"subject\" is required (e.g. \"S05\")");
  TrajectorySettings t = cfg.trajectory;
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
  number(b, "mu", 0, 3, t.mu);
  number(b, "df", 0.05, 10, t.df_n);
  number(b, "fz_min", 0.05, 100, t.fz_min_n);
  number(b, "fz_max", 0.05, 100, t.fz_max_n);
  number(b, "fs_max", 0, 100, t.fs_max_n);
  number(b, "hold_s", 0.01, 60, t.hold_s);
  number(b, "ramp_s", 0, 10, t.ramp_s);
  double vp = t.validation_points, seed = double(t.seed);
  number(b, "validation_points", 0, 100000, vp);
  number(b, "seed", 0, 1e15, seed);
  t.validation_points = int(vp);
  t.seed = uint64_t(seed);
  if (t.ramp_rate_max_n_per_s == 0) t.ramp_rate_max_n_per_s = cfg.controller.setpoint_rate_n_per_s;
  try {
    haptic::validate(t, "calibrate_start");
  } catch (const Error& e) {
    throw bad(e.what());
  }
  run.traj = t;
  // The run's outputs never replace a file: a stem with any of them taken gets "-2", ...
  const std::string base = "calib-" + run.subject + "-" + compact_utc_timestamp();
  const std::string stem = free_stem(env.session_dir, base, kRunOutputs);
  if (stem.empty()) throw CalError{"exists", (env.session_dir / base).string() + "*: every name for the run is taken"};
  run.session = env.session_dir / (stem + ".h5");
  run.state_file = env.session_dir / (stem + ".calib.json");
}

}  // namespace

void check_start_keys(const nlohmann::json& b) {
  static const std::set<std::string> kKeys = {"cmd", "id", "subject", "trajectory", "mu", "df", "fz_min", "fz_max",
                                              "fs_max", "hold_s", "ramp_s", "validation_points", "order", "seed",
                                              "breaks_every", "break_s", "method", "resume"};
  for (const auto& [k, v] : b.items())
    if (!kKeys.count(k)) throw bad("calibrate_start: unknown parameter \"" + k + "\"");
}

std::shared_ptr<Run> make_run(const nlohmann::json& b, const CalibrationConfig& cfg, const CalibrationEnv& env,
                              HapticPath& path) {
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
  run->method = cfg.method;
  if (b.contains("method")) {
    if (!b["method"].is_string()) throw bad("\"method\" must be a fit method name");
    try {
      (void)parse_method(b["method"]);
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
  if (const std::string why = output_dir_problem(env.session_dir); !why.empty()) throw CalError{"io_error", why};
  if (resume) {
    if (has_traj_opts) throw bad("\"resume\": the trajectory is the interrupted run's; give no trajectory options");
    find_resume(b, cfg, env, *run);
  } else {
    new_run(b, cfg, env, *run);
  }
  int breaks_every = cfg.break_every;
  double break_s = cfg.break_s;
  if (b.contains("breaks_every")) {
    if (!b["breaks_every"].is_number_integer() || b["breaks_every"] < 0 || b["breaks_every"] > 100000)
      throw bad("\"breaks_every\" must be an integer 0..100000 (0: no breaks)");
    breaks_every = b["breaks_every"];
  }
  number(b, "break_s", 0.5, 600, break_s);

  run->cal_points = haptic::cone_grid(run->traj);
  run->val_points = haptic::validation_points(run->traj);
  if (run->cal_done0 > int(run->cal_points.size()) || run->val_done0 > int(run->val_points.size()))
    throw CalError{"failed", run->state_file.string() + ": more setpoints done than the trajectory has"};
  // Safety: every setpoint passes the supervisor's limits unchanged.
  for (const auto* pts : {&run->cal_points, &run->val_points})
    for (const auto& p : *pts)
      if (!path.supervisor().admissible(p)) {
        char m[256];
        std::snprintf(m, sizeof m,
                      "setpoint (%.3g, %.3g, %.3g) N is outside the supervisor's limits (haptic.supervisor: fz_max_n "
                      "%.3g, mu %.3g, cone_margin_n %.3g, fs_max_n %.3g): lower mu, fs_max or fz_max",
                      p[0], p[1], p[2], cfg.supervisor.fz_max_n, cfg.supervisor.mu, cfg.supervisor.cone_margin_n,
                      cfg.supervisor.fs_max_n);
        throw bad(m);
      }
  const std::string stem = run->session.stem().string();
  run->tick_log = env.session_dir / (stem + ".ticks.csv");
  run->model_path = env.session_dir / (stem + ".model.h5");
  run->report_dir = env.session_dir / (stem + ".report");
  run->requested_ns = env.clock->now_ns();
  {
    const Trajectory cal = haptic::make_calibration_trajectory(run->traj);
    run->estimate = haptic::describe(cal) + " + " + std::to_string(run->val_points.size()) + " validation points";
  }
  run->cal_done = run->cal_done0;
  run->val_done = run->val_done0;
  run->break_every = breaks_every;
  run->break_s = break_s;
  return run;
}

void write_run_state(const Run& r, bool completed) {
  const nlohmann::json st = {{"version", 1},
                             {"session", r.session.string()},
                             {"subject", r.subject},
                             {"method", r.method},
                             {"trajectory", to_json(r.traj)},
                             {"done", {{"calibration", r.cal_done}, {"validation", r.val_done}}},
                             {"completed", completed},
                             {"updated_utc", utc_timestamp()}};
  // Whole or not at all: a full disk keeps the previous state (output_files.h).
  write_text_atomically(r.state_file, st.dump(2) + "\n");
}

}  // namespace nf::rt::calib
