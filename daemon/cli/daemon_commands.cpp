#include "daemon/cli/daemon_commands.h"

#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "daemon/client/connection.h"

namespace nf::cli {

using client::Connection;
using client::Failure;
using client::default_runtime_dir;

namespace {

std::string fmt_status(const nlohmann::json& s) {
  std::string o;
  char b[512];
  snprintf(b, sizeof b, "state:      %s (up %.0f s)\n", s.value("state", "?").c_str(), s.value("uptime_s", 0.0));
  o += b;
  const auto& m = s["model"];
  o += "model:      " + (m.is_null() ? std::string("none") : m.value("id", "?") + "  (" + m.value("path", "") + ")") + "\n";
  const auto& r = s["recording"];
  if (r.value("active", false))
    snprintf(b, sizeof b, "recording:  %s (%llu frames, %llu samples, %llu frames dropped)\n", r.value("path", "").c_str(),
             (unsigned long long)r.value("frames", 0ull), (unsigned long long)r.value("samples", 0ull),
             (unsigned long long)r.value("dropped_frames", 0ull));
  else
    snprintf(b, sizeof b, "recording:  off%s\n", r.value("last_error", "").empty() ? "" : ("  (last: " + r.value("last_error", "") + ")").c_str());
  o += b;
  const auto& c = s["camera"];
  snprintf(b, sizeof b, "camera:     %s, %s, %llu frames, %llu dropped\n", c.value("backend", "").c_str(),
           c.value("link", "").c_str(), (unsigned long long)c.value("delivered", 0ull),
           (unsigned long long)(c.value("pool_drops", 0ull) + c.value("queue_drops", 0ull)));
  o += b;
  const auto& f = s["force"];
  snprintf(b, sizeof b, "force:      %s, %llu samples, %llu timeouts, tare #%llu, %s\n", f.value("backend", "").c_str(),
           (unsigned long long)f.value("samples", 0ull), (unsigned long long)f.value("timeouts", 0ull),
           (unsigned long long)f.value("tare_generation", 0ull), f.value("scheduling", "").c_str());
  o += b;
  const auto& e = s["estimator"];
  snprintf(b, sizeof b, "estimator:  %llu frames, %llu predicted, %llu uncovered, %llu not registered\n",
           (unsigned long long)e.value("frames", 0ull), (unsigned long long)e.value("predicted", 0ull),
           (unsigned long long)e.value("uncovered", 0ull), (unsigned long long)e.value("unregistered", 0ull));
  o += b;
  const auto& cl = s["clients"];
  snprintf(b, sizeof b, "clients:    %llu data, %llu control\n", (unsigned long long)cl.value("data", 0ull),
           (unsigned long long)cl.value("control", 0ull));
  o += b;
  return o;
}

}  // namespace

struct DaemonCommands::Impl {
  std::string runtime_dir;
  CLI::App *status = nullptr, *watch = nullptr, *record = nullptr, *rec_start = nullptr, *rec_stop = nullptr,
           *tare = nullptr, *model = nullptr, *model_load = nullptr;
  bool json = false;
  int count = 0;
  std::string name, meta, model_path;
  int samples = 0;

  std::string sock(const char* n) const { return (std::filesystem::path(runtime_dir) / n).string(); }
};

DaemonCommands::DaemonCommands(CLI::App& app) : d_(std::make_unique<Impl>()) {
  Impl& d = *d_;
  d.runtime_dir = default_runtime_dir();
  auto add_dir = [&](CLI::App* a) {
    a->add_option("--runtime-dir", d.runtime_dir,
                  "Directory of nailforced's sockets (default $NAILFORCE_RUNTIME_DIR, $RUNTIME_DIRECTORY, /run/nailforce)");
  };
  d.status = app.add_subcommand("status", "nailforced's state: model, recording, devices, clients");
  d.status->add_flag("--json", d.json, "Print the status message as JSON");
  add_dir(d.status);
  d.watch = app.add_subcommand("watch", "Live force predictions from nailforced, one line per frame");
  d.watch->add_option("-n,--count", d.count, "Stop after N predictions (default: until interrupted)");
  d.watch->add_flag("--json", d.json, "Print the prediction messages as received (NDJSON)");
  add_dir(d.watch);
  d.record = app.add_subcommand("record", "Start or stop recording a session file on nailforced");
  d.record->require_subcommand(1);
  d.rec_start = d.record->add_subcommand("start", "Start recording (file under the daemon's session directory)");
  d.rec_start->add_option("--name", d.name, "Session file name (letters, digits, - _ .), default session-<UTC time>.h5");
  d.rec_start->add_option("--meta", d.meta, "JSON object stored as the session's meta_json (subject, finger, ...)");
  add_dir(d.rec_start);
  d.rec_stop = d.record->add_subcommand("stop", "Stop recording; prints what was written");
  add_dir(d.rec_stop);
  d.tare = app.add_subcommand("tare", "Tare the force sensor (finger off the sensor!)");
  d.tare->add_option("--samples", d.samples, "Samples averaged for the bias (default: the sensor's setting)");
  add_dir(d.tare);
  d.model = app.add_subcommand("model", "Model commands on nailforced");
  d.model->require_subcommand(1);
  d.model_load = d.model->add_subcommand("load", "Load a model file into nailforced (replaces the current one)");
  d.model_load->add_option("PATH", d.model_path, "Model file from `nailforce fit` (a path the daemon can read)")->required();
  add_dir(d.model_load);
}

DaemonCommands::~DaemonCommands() = default;

bool DaemonCommands::dispatch(int& rc) {
  Impl& d = *d_;
  if (!*d.status && !*d.watch && !*d.record && !*d.tare && !*d.model) return false;
  try {
    if (*d.status) {
      Connection c(d.sock("data.sock"));
      const auto r = c.request({{"cmd", "status"}});
      if (d.json) std::printf("%s\n", r["status"].dump(2).c_str());
      else std::fputs(fmt_status(r["status"]).c_str(), stdout);
    } else if (*d.watch) {
      Connection c(d.sock("data.sock"));
      c.request({{"cmd", "subscribe"}, {"topics", {"predictions"}}});
      if (!d.json) std::printf("#   seq        fx [N]     fy [N]     fz [N]   quality  flags\n");
      for (int n = 0; d.count == 0 || n < d.count;) {
        const auto m = c.next(-1);
        const std::string type = m.value("type", "");
        if (d.json) {
          if (type == "prediction" || type == "dropped") std::printf("%s\n", m.dump().c_str());
        } else if (type == "dropped") {
          std::printf("# %llu lines dropped: this terminal reads too slowly\n", (unsigned long long)m.value("count", 0ull));
        } else if (type == "prediction") {
          // With a direction atlas (docs/direction.md): "  dir -fz 0.98" after the force.
          std::string dir;
          if (m.contains("direction") && m["direction"].is_object()) {
            const auto& dj = m["direction"];
            char db[64];
            if (dj.value("ok", false) && dj["label"].is_string())
              snprintf(db, sizeof db, "  dir %s %.2f", dj["label"].get<std::string>().c_str(),
                       dj["probabilities"].value(dj["label"].get<std::string>(), 0.0));
            else
              snprintf(db, sizeof db, "  dir ?");
            dir = db;
          }
          if (m["force"].is_null()) {
            std::printf("%7llu   (no force: %s)%s\n", (unsigned long long)m.value("seq", 0ull),
                        m.value("failure", "").c_str(), dir.c_str());
          } else {
            const auto& f = m["force"];
            const auto& fl = m["flags"];
            std::printf("%7llu %10.3f %10.3f %10.3f %9.2f  %s%s%s%s\n", (unsigned long long)m.value("seq", 0ull),
                        f[0].get<double>(), f[1].get<double>(), f[2].get<double>(),
                        m["quality"].is_number() ? m["quality"].get<double>() : NAN,
                        fl.value("covered", false) ? "" : "uncovered ", fl.value("in_range", false) ? "" : "out-of-range ",
                        fl.value("residual_ok", false) ? "" : "poor-fit", dir.c_str());
          }
        } else {
          continue;
        }
        std::fflush(stdout);
        if (type == "prediction") ++n;
      }
    } else if (*d.rec_start) {
      Connection c(d.sock("control.sock"));
      nlohmann::json req = {{"cmd", "record_start"}};
      if (!d.name.empty()) req["name"] = d.name;
      if (!d.meta.empty()) {
        auto m = nlohmann::json::parse(d.meta, nullptr, false);
        if (m.is_discarded() || !m.is_object()) throw Failure{2, "--meta: expected a JSON object, e.g. '{\"subject\":\"P03\"}'"};
        req["meta"] = m;
      }
      const auto r = c.request(req);
      std::printf("recording to %s\n", r["recording"].value("path", "").c_str());
    } else if (*d.rec_stop) {
      Connection c(d.sock("control.sock"));
      const auto r = c.request({{"cmd", "record_stop"}});
      const auto& i = r["recording"];
      std::printf("stopped: %s (%llu frames, %llu force samples, %llu frames dropped)\n", i.value("path", "").c_str(),
                  (unsigned long long)i.value("frames", 0ull), (unsigned long long)i.value("samples", 0ull),
                  (unsigned long long)i.value("dropped_frames", 0ull));
    } else if (*d.tare) {
      Connection c(d.sock("control.sock"));
      nlohmann::json req = {{"cmd", "tare"}};
      if (d.samples > 0) req["samples"] = d.samples;
      const auto r = c.request(req);
      const auto& b = r["bias"];
      std::printf("tared (#%llu): bias fx %.4f fy %.4f fz %.4f N\n", (unsigned long long)r.value("tare_generation", 0ull),
                  b[0].get<double>(), b[1].get<double>(), b[2].get<double>());
    } else if (*d.model_load) {
      Connection c(d.sock("control.sock"));
      const auto p = std::filesystem::absolute(d.model_path).string();
      const auto r = c.request({{"cmd", "model_load"}, {"path", p}}, 60000);
      std::printf("model %s loaded\n", r["model"].value("id", "").c_str());
    }
    rc = 0;
  } catch (const Failure& f) {
    std::fprintf(stderr, "nailforce: %s\n", f.message.c_str());
    rc = f.rc;
  }
  return true;
}

}  // namespace nf::cli
