#include "daemon/runtime/config.h"

#include <grp.h>

#include <cstdlib>

#include "common/settings.h"
#include "drivers/camera/camera.h"
#include "drivers/force/force_sensor.h"
#include "drivers/haptic/haptic_device.h"
#include "common/error.h"

namespace nf::rt {

namespace {

std::filesystem::path env_dir(const char* var, const char* suffix, const char* fallback) {
  const char* e = std::getenv(var);
  if (e != nullptr && *e != '\0') {
    // $RUNTIME_DIRECTORY may list several directories separated by ':'; take the first.
    std::string s(e);
    s = s.substr(0, s.find(':'));
    return std::filesystem::path(s) / suffix;
  }
  return fallback;
}

// A file the configuration names must exist and be a regular file (a typo is refused here,
// by --check, not found at start). Reading it is the start's job.
void require_file(const char* key, const std::string& path, const char* expected) {
  std::error_code ec;
  const auto st = std::filesystem::status(path, ec);
  if (!std::filesystem::exists(st))
    throw Error(std::string(key) + ": \"" + path + "\" does not exist: expected " + expected);
  if (!std::filesystem::is_regular_file(st))
    throw Error(std::string(key) + ": \"" + path + "\" is not a regular file: expected " + expected);
}

// sockaddr_un::sun_path holds 108 bytes with the terminating NUL.
constexpr size_t kMaxSocketPath = 107;

void read_socket(Settings& s, const char* prefix, SocketConfig& c) {
  const std::string name = std::string(prefix) + "_socket";
  c.name = s.string(name, c.name);
  if (c.name.empty() || c.name.find('/') != std::string::npos || c.name.size() > 64)
    s.refuse(name, "a file name without '/' (at most 64 characters)");
  const std::string mode = std::string(prefix) + "_mode";
  c.mode = mode_t(s.integer(mode, c.mode, 0, 0777));
  const std::string group = std::string(prefix) + "_group";
  c.group = s.string(group, c.group);
  if (!c.group.empty()) {
    const ::group* g = getgrnam(c.group.c_str());
    if (g == nullptr) s.refuse(group, "an existing group name (or \"\" for the daemon's own)");
    c.gid = g->gr_gid;
  }
}

}  // namespace

DaemonConfig parse_config(const toml::table& t, const std::filesystem::path& source, const drivers::SimWorldKind& sim) {
  DaemonConfig c;
  c.source = source;
  c.raw = t;
  for (const auto& [k, v] : t) {
    const std::string_view key = k.str();
    if (key != "daemon" && key != "control" && key != "camera" && key != "force" &&
        key != "estimator" && key != "server" && key != "recorder" && key != "sim" &&
        key != "haptic" && key != "estop" && key != "calibrate") {
      throw Error(std::string(key) + ": unknown table (expected daemon, control, camera, force, "
                  "estimator, server, recorder, sim, haptic, estop, calibrate)");
    }
    (void)v;
  }
  Settings file(t, "");  // the top level: its tables
  {
    Settings s(file.table("daemon"), "daemon");
    c.log_level = s.choice("log_level", "info", {"debug", "info", "notice", "warning", "err"});
    s.finish();
  }
  {
    Settings s(file.table("control"), "control");
    c.control.rate_hz = s.number("rate_hz", 500, 1, 5000);
    c.control.rt_priority = int(s.integer("rt_priority", 80, 0, 99));
    const toml::node* lm = s.raw("lock_memory");
    if (lm != nullptr && lm->is_boolean())
      c.control.lock_memory = s.boolean("lock_memory", true) ? "touched" : "off";
    else
      c.control.lock_memory = s.choice("lock_memory", "touched", {"touched", "all", "off"});
    c.control.ring_samples = int(s.integer("ring_samples", 8192, 64, 1 << 22));
    c.control.test_hooks = s.boolean("test_hooks", false);
    s.finish();
  }
  {
    Settings s(file.table("estimator"), "estimator");
    c.estimator.model = s.string("model", "");
    if (!c.estimator.model.empty())
      require_file("estimator.model", c.estimator.model,
                   "a model file from `nailforce fit` (.h5), or \"\" to run without one");
    c.estimator.atlas = s.string("atlas", "");
    if (!c.estimator.atlas.empty())
      require_file("estimator.atlas", c.estimator.atlas,
                   "a direction atlas from `nailforce atlas build` (.h5), or \"\" for none");
    c.estimator.half_window_ms = s.number("half_window_ms", 5, -1, 1000);
    c.estimator.max_gap_ms = s.number("max_gap_ms", 6, 0.1, 1000);
    c.estimator.max_quality = s.number("max_quality", 4, 0, 1e9);
    c.estimator.frame_queue = int(s.integer("frame_queue", 4, 1, 64));
    c.estimator.coverage_wait_ms = int(s.integer("coverage_wait_ms", 40, 0, 1000));
    c.estimator.lag_compensation = s.boolean("lag_compensation", true);
    s.finish();
  }
  {
    Settings s(file.table("server"), "server");
    const std::string dir = s.string("runtime_dir", "");
    c.server.runtime_dir = dir.empty() ? env_dir("RUNTIME_DIRECTORY", "", "/run/nailforce")
                                       : std::filesystem::path(dir);
    read_socket(s, "data", c.server.data);
    read_socket(s, "control", c.server.control);
    if (c.server.data.name == c.server.control.name)
      s.refuse("control_socket", "a name different from server.data_socket");
    for (const SocketConfig* sock : {&c.server.data, &c.server.control}) {
      const std::string full = (c.server.runtime_dir / sock->name).string();
      if (full.size() <= kMaxSocketPath) continue;
      const std::string why = "a directory short enough for its sockets: " + full + " is " +
                              std::to_string(full.size()) + " bytes, a Unix socket path at most " +
                              std::to_string(kMaxSocketPath);
      if (!dir.empty()) s.refuse("runtime_dir", why);
      throw Error("server.runtime_dir (from $RUNTIME_DIRECTORY) = \"" + c.server.runtime_dir.string() +
                  "\": expected " + why);
    }
    c.server.max_clients = int(s.integer("max_clients", 64, 1, 4096));
    c.server.client_queue = int(s.integer("client_queue", 64, 4, 100000));
    c.server.max_line_bytes = int(s.integer("max_line_bytes", 65536, 256, 1 << 24));
    c.server.status_interval_ms = int(s.integer("status_interval_ms", 1000, 50, 60000));
    c.server.preview_fps = int(s.integer("preview_fps", 5, 0, 30));
    s.finish();
  }
  {
    Settings s(file.table("recorder"), "recorder");
    const std::string dir = s.string("session_dir", "");
    c.recorder.session_dir = dir.empty()
                                 ? env_dir("STATE_DIRECTORY", "sessions", "/var/lib/nailforce/sessions")
                                 : std::filesystem::path(dir);
    c.recorder.flush_interval_ms = int(s.integer("flush_interval_ms", 1000, 10, 1000));
    c.recorder.frame_queue = int(s.integer("frame_queue", 90, 2, 10000));
    c.recorder.deflate = int(s.integer("deflate", 1, 0, 9));
    s.finish();
  }
  // The backends' settings, through the drivers' own parsers: what the start would refuse,
  // refused here (and so by --check), with no device opened.
  c.camera = file.table("camera");
  if (!c.camera.contains("backend")) throw Error("camera.backend: missing (e.g. \"sim\")");
  camera::check_camera_config(c.camera);
  {
    const toml::table& f = file.table("force");
    const toml::node* b = f.get("backend");
    if (b == nullptr || !b->is_string()) throw Error("force.backend: expected a backend name (e.g. \"sim\")");
    c.force_backend = b->as_string()->get();
    for (const auto& [k, v] : f) {
      if (k.str() != "backend" && k.str() != c.force_backend)
        throw Error("force." + std::string(k.str()) + ": not the selected backend '" + c.force_backend +
                    "' (remove it or change force.backend)");
      (void)v;
    }
    c.force = Settings(f, "force").table(c.force_backend);
    const double sensor_hz = force::check_force_settings(c.force_backend, c.force);
    if (sensor_hz > 0 && sensor_hz + 1e-9 < c.control.rate_hz)
      throw Error("control.rate_hz = " + fmt_number(c.control.rate_hz) + ": the force sensor (force." +
                  c.force_backend + ") delivers only " + fmt_number(sensor_hz) + " Hz: expected at most " +
                  fmt_number(sensor_hz) + " (the loop needs a sensor at least as fast as the loop)");
  }
  if (t.contains("sim")) {
    c.sim = true;
    c.sim_table = file.table("sim");
    if (!sim.check) throw Error("sim: this nailforced has no simulated rig built in (remove the [sim] table)");
    sim.check(c.sim_table);
  }
  c.calibration = parse_calibration_config(t);
  if (c.calibration.enabled)
    haptic::check_haptic_settings(c.calibration.backend,
                                  Settings(c.calibration.haptic, "haptic").table(c.calibration.backend));
  if (c.calibration.enabled && c.calibration.backend == "sim" && !c.sim)
    throw Error("haptic.backend = \"sim\": the simulated device presses the simulated finger: it needs the [sim] rig");
  return c;
}

DaemonConfig load_config(const std::filesystem::path& path, const drivers::SimWorldKind& sim) {
  toml::table t;
  try {
    t = toml::parse_file(path.string());
  } catch (const toml::parse_error& e) {
    const auto& b = e.source().begin;
    throw Error(path.string() + ":" + std::to_string(b.line) + ":" + std::to_string(b.column) + ": " +
                std::string(e.description()));
  }
  try {
    return parse_config(t, path, sim);
  } catch (const Error& e) {
    throw Error(path.string() + ": " + e.what());
  }
}

}  // namespace nf::rt
