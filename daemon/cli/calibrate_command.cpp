#include "daemon/cli/calibrate_command.h"

#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <string>
#include <thread>

#include <nlohmann/json.hpp>

#include "daemon/client/connection.h"

namespace nf::cli {

using client::Connection;
using client::Failure;
using client::default_runtime_dir;
using client::kExitFailed;

namespace {

constexpr int kExitInterrupted = 130;

volatile sig_atomic_t g_interrupted = 0;
void on_sigint(int) { g_interrupted = 1; }

bool finished(const std::string& state) { return state == "done" || state == "stopped" || state == "failed" || state == "idle"; }

std::string fmt_eta(double s) {
  char b[32];
  if (s >= 60) std::snprintf(b, sizeof b, "%d min %02d s", int(s) / 60, int(s) % 60);
  else std::snprintf(b, sizeof b, "%.0f s", s);
  return b;
}

std::string progress_line(const nlohmann::json& c) {
  const int i = c.value("setpoint", 0), n = c.value("setpoints", 0);
  const int w = 30;
  const int fill = n ? int(double(w) * double(i) / double(n)) : 0;
  std::string bar(size_t(fill), '#');
  bar.resize(size_t(w), '.');
  char b[256];
  std::snprintf(b, sizeof b, "[%s] %4d/%-4d %-11s eta %-10s tracking %.3f N", bar.c_str(), i, n,
                c.value("phase", "").c_str(), fmt_eta(c.value("eta_s", 0.0)).c_str(), c.value("tracking_rms_n", 0.0));
  return b;
}

void print_stop(const nlohmann::json& st) {
  const auto& s = st["last_stop"];
  if (s.is_null()) return;
  std::printf("safety stop: %s\n", s.value("text", "").c_str());
  if (s["ramp_ms"].is_number())
    std::printf("  force at zero %.1f ms after the stop, device landed after %.1f ms\n", s["ramp_ms"].get<double>(),
                s.value("landed_ms", 0.0));
}

void print_status(const nlohmann::json& c) {
  std::printf("calibration: %s%s\n", c.value("state", "?").c_str(),
              c.value("message", "").empty() ? "" : ("  (" + c.value("message", "") + ")").c_str());
  if (c.contains("subject")) {
    std::printf("subject:     %s\nsession:     %s\n", c.value("subject", "").c_str(), c.value("session", "").c_str());
    std::printf("progress:    %s\n", progress_line(c).c_str());
  }
  const auto& sup = c["supervisor"];
  std::printf("supervisor:  %s, device %s%s\n", sup.value("latched", false) ? "latched" : "armed",
              sup.value("device", "").c_str(),
              sup.value("latched", false) ? (": " + sup.value("text", "")).c_str() : "");
  if (!c["error"].is_null() && c.contains("error")) std::printf("error:       %s\n", c["error"].get<std::string>().c_str());
  const auto& r = c["result"];
  if (r.is_object()) {
    std::printf("model:       %s (%s) live, %s\n", r.value("model_id", "").c_str(), r.value("model", "").c_str(),
                r.value("method", "").c_str());
    if (r.contains("validation")) {
      const auto& v = r["validation"];
      std::printf("validation:  rms fx %.3f fy %.3f fz %.3f N over %d held-out frames\n", v.value("rms_fx", 0.0),
                  v.value("rms_fy", 0.0), v.value("rms_fz", 0.0), v.value("n", 0));
    }
    if (r.contains("report")) std::printf("report:      %s\n", r.value("report", "").c_str());
  }
}

}  // namespace

struct CalibrateCommand::Impl {
  CLI::App *cmd = nullptr, *stop = nullptr, *status = nullptr, *clear = nullptr;
  std::string runtime_dir = default_runtime_dir();
  std::string subject, trajectory, order, method;
  std::optional<double> mu, df, fz_min, fz_max, fs_max, hold_s, ramp_s, break_s;
  std::optional<int> validation_points, breaks_every;
  bool resume = false, no_wait = false, json = false, quiet = false;

  std::string sock() const { return (std::filesystem::path(runtime_dir) / "control.sock").string(); }

  // Follows the run until it has finished; Ctrl-C stops it safely. Returns the exit code.
  int follow(Connection& c) {
    struct sigaction sa {};
    sa.sa_handler = on_sigint;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, nullptr);
    sigaction(SIGTERM, &sa, nullptr);
    const bool tty = isatty(STDERR_FILENO) && !quiet;
    bool stop_sent = false;
    int last_pct = -1;
    std::string last_state;
    nlohmann::json st;
    for (;;) {
      if (g_interrupted && !stop_sent) {
        if (tty) std::fputc('\n', stderr);
        std::fprintf(stderr, "nailforce: interrupted: stopping the run safely (force ramps to zero, device lands)\n");
        c.request({{"cmd", "calibrate_stop"}});
        stop_sent = true;
      }
      st = c.request({{"cmd", "calibrate_status"}})["calibration"];
      const std::string state = st.value("state", "");
      if (state != last_state && !quiet) {
        if (tty && last_pct >= 0) std::fputc('\n', stderr);
        std::fprintf(stderr, "calibrate: %s%s\n", state.c_str(),
                     st.value("message", "").empty() ? "" : (": " + st.value("message", "")).c_str());
        last_state = state;
        last_pct = -1;
      }
      if (state == "running") {
        if (tty) {
          std::fprintf(stderr, "\r%s ", progress_line(st).c_str());
          last_pct = 0;
        } else if (!quiet) {
          const int n = st.value("setpoints", 0), i = st.value("setpoint", 0);
          const int pct = n ? 100 * i / n : 0;
          if (pct / 25 != last_pct / 25) std::fprintf(stderr, "%s\n", progress_line(st).c_str());
          last_pct = pct;
        }
      }
      if (finished(state) && st["supervisor"].value("device", "") != "engaged") break;
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
    if (tty && last_pct >= 0) std::fputc('\n', stderr);
    if (json) std::printf("%s\n", st.dump(2).c_str());
    else print_status(st), print_stop(st);
    if (g_interrupted) return kExitInterrupted;
    return st.value("state", "") == "done" ? 0 : kExitFailed;
  }
};

CalibrateCommand::CalibrateCommand(CLI::App& app) : d_(std::make_unique<Impl>()) {
  Impl& d = *d_;
  d.cmd = app.add_subcommand("calibrate", "Automated calibration on the haptic device: prechecks, grid, validation, fit, model live");
  d.cmd->require_subcommand(0, 1);
  auto dir = [&](CLI::App* a) {
    a->add_option("--runtime-dir", d.runtime_dir,
                  "Directory of nailforced's sockets (default $NAILFORCE_RUNTIME_DIR, $RUNTIME_DIRECTORY, /run/nailforce)");
  };
  d.cmd->add_option("--subject", d.subject, "Subject id (letters, digits, - _), e.g. S05; required unless --resume");
  d.cmd->add_option("--trajectory", d.trajectory, "Grid: cartesian (x-y-z) or cylindrical (r-θ-z)")
      ->check(CLI::IsMember({"cartesian", "cylindrical"}));
  d.cmd->add_option("--order", d.order, "serpentine (small steps) or shuffled")->check(CLI::IsMember({"serpentine", "shuffled"}));
  d.cmd->add_option("--mu", d.mu, "Friction-cone slope of the grid (default: the daemon's calibrate.trajectory.mu)");
  d.cmd->add_option("--df", d.df, "Grid spacing ΔF [N]");
  d.cmd->add_option("--fz-min", d.fz_min, "Lowest normal force [N]");
  d.cmd->add_option("--fz-max", d.fz_max, "Highest normal force [N]");
  d.cmd->add_option("--fs-max", d.fs_max, "Shear limit [N]");
  d.cmd->add_option("--hold", d.hold_s, "Hold at each setpoint [s]");
  d.cmd->add_option("--ramp", d.ramp_s, "Ramp between setpoints [s]");
  d.cmd->add_option("--validation-points", d.validation_points, "Held-out random points inside the cone");
  d.cmd->add_option("--breaks-every", d.breaks_every, "A short break after every N calibration setpoints (0: none)");
  d.cmd->add_option("--break", d.break_s, "Length of each break [s]");
  d.cmd->add_option("--method", d.method, "Fit method (default: the daemon's calibrate.method)");
  d.cmd->add_flag("--resume", d.resume, "Resume the newest interrupted run (of --subject, if given), appending to its session");
  d.cmd->add_flag("--no-wait", d.no_wait, "Return once the run has started");
  d.cmd->add_flag("--json", d.json, "Print the final calibration status as JSON");
  d.cmd->add_flag("-q,--quiet", d.quiet, "No progress output");
  dir(d.cmd);
  d.stop = d.cmd->add_subcommand("stop", "Stop the run safely (force to zero within 100 ms, then land) and wait");
  d.stop->add_flag("--no-wait", d.no_wait, "Return once the stop is requested");
  dir(d.stop);
  d.status = d.cmd->add_subcommand("status", "The run's progress, the supervisor, the last safety stop");
  d.status->add_flag("--json", d.json, "Print calibrate_status's result as JSON");
  dir(d.status);
  d.clear = d.cmd->add_subcommand("clear", "Clear the supervisor's latched stop (refused while its condition persists)");
  dir(d.clear);
}

CalibrateCommand::~CalibrateCommand() = default;

bool CalibrateCommand::dispatch(int& rc) {
  Impl& d = *d_;
  if (!*d.cmd) return false;
  try {
    Connection c(d.sock());
    if (*d.status) {
      const auto st = c.request({{"cmd", "calibrate_status"}})["calibration"];
      if (d.json) std::printf("%s\n", st.dump(2).c_str());
      else print_status(st), print_stop(st);
    } else if (*d.stop) {
      const auto r = c.request({{"cmd", "calibrate_stop"}});
      std::printf("%s\n", r.value("stopping", false) ? "stopping" : "no run in progress (stop latched anyway)");
      if (!d.no_wait) {
        nlohmann::json st;
        for (int k = 0; k < 300; ++k) {
          st = c.request({{"cmd", "calibrate_status"}})["calibration"];
          if (finished(st.value("state", "")) && st["supervisor"].value("device", "") != "engaged") break;
          std::this_thread::sleep_for(std::chrono::milliseconds(100));
        }
        print_status(st);
        print_stop(st);
      }
    } else if (*d.clear) {
      c.request({{"cmd", "calibrate_clear"}});
      std::printf("cleared: the supervisor is armed again\n");
    } else {
      nlohmann::json req = {{"cmd", "calibrate_start"}};
      if (!d.subject.empty()) req["subject"] = d.subject;
      if (!d.trajectory.empty()) req["trajectory"] = d.trajectory;
      if (!d.order.empty()) req["order"] = d.order;
      if (!d.method.empty()) req["method"] = d.method;
      if (d.mu) req["mu"] = *d.mu;
      if (d.df) req["df"] = *d.df;
      if (d.fz_min) req["fz_min"] = *d.fz_min;
      if (d.fz_max) req["fz_max"] = *d.fz_max;
      if (d.fs_max) req["fs_max"] = *d.fs_max;
      if (d.hold_s) req["hold_s"] = *d.hold_s;
      if (d.ramp_s) req["ramp_s"] = *d.ramp_s;
      if (d.validation_points) req["validation_points"] = *d.validation_points;
      if (d.breaks_every) req["breaks_every"] = *d.breaks_every;
      if (d.break_s) req["break_s"] = *d.break_s;
      if (d.resume) req["resume"] = true;
      else if (d.subject.empty()) throw Failure{2, "calibrate: --subject is required (or --resume)"};
      const auto r = c.request(req);
      std::printf("%s %s: %s\nsession: %s\n", r.value("resume", false) ? "resuming" : "calibrating",
                  r.value("subject", "").c_str(), r.value("estimate", "").c_str(), r.value("session", "").c_str());
      if (r.value("resume", false))
        std::printf("resuming after %d calibration and %d validation setpoints\n",
                    r["done"].value("calibration", 0), r["done"].value("validation", 0));
      std::fflush(stdout);
      rc = d.no_wait ? 0 : d.follow(c);
      return true;
    }
    rc = 0;
  } catch (const Failure& f) {
    std::fprintf(stderr, "nailforce: %s\n", f.message.c_str());
    rc = f.rc;
  }
  return true;
}

}  // namespace nf::cli
