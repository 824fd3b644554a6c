#pragma once
// The daemon's configuration: one TOML file (/etc/nailforce/nailforced.toml, or --config),
// validated on load. Every refusal is an nf::Error naming the dotted key, the value and
// what was expected ("control.rate_hz = 0: expected 1..5000"); unknown keys and tables
// are refused, so a typo is an error, not a default. docs/daemon.md lists every key.
#include <sys/types.h>

#include <cstdint>
#include <filesystem>
#include <string>

#include <toml++/toml.h>

#include "daemon/runtime/calibration.h"
#include "drivers/sim_world.h"
#include "common/error.h"

namespace nf::rt {

struct ControlConfig {
  double rate_hz = 500;        // control loop / force read rate. Unit: [Hz]
  int rt_priority = 80;        // SCHED_FIFO priority; 0: do not ask for SCHED_FIFO
  std::string lock_memory = "touched";  // "touched" | "all" | "off" (true = "touched"); memory_lock.h
  int ring_samples = 8192;     // force ring capacity (each consumer). [samples]
  bool test_hooks = false;     // allow the control command debug_stall_control (tests)
};

struct EstimatorConfig {
  std::string model;              // model file; "" = run without a model (no force)
  std::string atlas;              // direction atlas (docs/direction.md); "" = no direction
  double half_window_ms = 5;      // pairing half-window, as `nailforce --window-ms`; < 0: half the frame's exposure
  double max_gap_ms = 6;          // pairing coverage gap limit. Unit: [ms]
  double max_quality = 4;         // residual quality above this is flagged residual_ok=false
  int frame_queue = 4;            // frames waiting for the estimator (drop-oldest)
  int coverage_wait_ms = 40;      // wait at most this for force samples to cover a window
  bool lag_compensation = true;   // lag models: publish the lag-compensated force
};

struct SocketConfig {
  std::string name;      // file name under runtime_dir
  mode_t mode = 0660;
  std::string group;     // "" = the daemon's own group
  gid_t gid = gid_t(-1);
};

struct ServerConfig {
  std::filesystem::path runtime_dir;  // resolved: config, $RUNTIME_DIRECTORY, /run/nailforce
  SocketConfig data{"data.sock", 0666, "", gid_t(-1)};
  SocketConfig control{"control.sock", 0660, "", gid_t(-1)};
  int max_clients = 64;         // per socket
  int client_queue = 64;        // messages queued per client before the oldest is dropped
  int max_line_bytes = 65536;   // request line limit
  int status_interval_ms = 1000;
  int preview_fps = 5;          // `frames` topic: at most this many JPEG previews per second (0 = off)
};

struct RecorderConfig {
  std::filesystem::path session_dir;  // resolved: config, $STATE_DIRECTORY/sessions, /var/lib/nailforce/sessions
  int flush_interval_ms = 1000;       // H5Fflush at least this often
  int frame_queue = 90;               // frames waiting for the disk (3 s at 30 fps)
  int deflate = 1;                    // image compression level 0..9
};

struct DaemonConfig {
  std::filesystem::path source;  // file it was read from
  toml::table raw;               // the file as parsed (SIGHUP reload compares it key by key)
  std::string log_level = "info";
  ControlConfig control;
  EstimatorConfig estimator;
  ServerConfig server;
  RecorderConfig recorder;
  toml::table camera;            // the [camera] table (validated by camera::check_camera_config)
  std::string force_backend;     // force.backend
  toml::table force;             // [force.<backend>] (validated by force::check_force_settings)
  bool sim = false;              // a [sim] table is present: the simulated world drives sim devices
  toml::table sim_table;         // [sim] (validated by the SimWorldKind given to load_config)
  CalibrationConfig calibration;  // [haptic], [estop], [calibrate] (docs/calibration.md)
};

// A configuration error found only at start, once a device is open (the force sensor, as
// opened, slower than control.rate_hz). main() exits 78 on it, as on every refusal of
// load_config; any other nf::Error at start is a start-up failure (exit 1).
class ConfigError : public Error {
 public:
  using Error::Error;
};

// Throws nf::Error naming the file and key. Validates everything that can be validated
// without opening a device: every key of every table, the settings of the selected camera,
// force and haptic backends (and of every other [camera.<name>] table present) through the
// drivers' own parsers, files named by estimator.model and estimator.atlas, the force
// sensor's rate against control.rate_hz, the socket paths' length. `nailforced --check`
// runs exactly this; so does every start and SIGHUP reload. sim: the simulated world this
// daemon was built with (drivers/sim_world.h; empty: none, and a [sim] table is refused).
DaemonConfig load_config(const std::filesystem::path& path, const drivers::SimWorldKind& sim);
DaemonConfig parse_config(const toml::table& t, const std::filesystem::path& source,
                          const drivers::SimWorldKind& sim);

}  // namespace nf::rt
