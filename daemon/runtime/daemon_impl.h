#pragma once
// nailforced's internals, shared by the files that implement Daemon (not a public header):
//   daemon.cpp           the object's life: run, hello, stop
//   daemon_setup.cpp     start-up: devices, threads, calibration, signals and the timer
//   daemon_reload.cpp    SIGHUP: what changed, what applies now, what waits for a restart
//   daemon_status.cpp    status JSON, sd_notify STATUS/READY/WATCHDOG, the 20 ms timer
//   daemon_commands.cpp  the command table (dispatch and the hello's list) and handlers
#include <signal.h>
#include <sys/resource.h>
#include <sys/signalfd.h>
#include <sys/timerfd.h>
#include <systemd/sd-daemon.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <fstream>
#include <functional>
#include <set>
#include <sstream>

#include "daemon/runtime/calibration.h"
#include "daemon/runtime/control_loop.h"
#include "daemon/runtime/file_probe.h"
#include "daemon/runtime/estimator_thread.h"
#include "daemon/runtime/event_loop.h"
#include "daemon/runtime/frame_queue.h"
#include "daemon/runtime/log.h"
#include "daemon/runtime/main_queue.h"
#include "daemon/runtime/memory_lock.h"
#include "daemon/runtime/model_slot.h"
#include "daemon/runtime/output_files.h"
#include "daemon/runtime/preview.h"
#include "daemon/runtime/recorder.h"
#include "daemon/runtime/request_parse.h"
#include "drivers/haptic/haptic_device.h"
#include "drivers/camera/camera.h"
#include "drivers/force/force_sensor.h"
#include "drivers/replay_timeline.h"
#include "drivers/sim_world.h"
#include "estimator/direction/atlas_file.h"
#include "common/error.h"
#include "common/unique_fd.h"
#include "nailforce/version.h"

#include "daemon/runtime/daemon.h"

namespace nf::rt {

// Helpers used by more than one part.
nlohmann::json prediction_json(const FrameResult& r);
Level parse_level(const std::string& s);
nlohmann::json sparse_bins(const uint64_t* bins, size_t n, int offset);

// One protocol command: its name, where it may be sent, whether the hello lists it, and
// its handler (nullptr: the server answers it itself, e.g. subscribe). The one list both
// dispatches and produces the hello's `commands` (docs/protocol.md).
struct Command {
  const char* name;
  bool control_only;  // refused on the data socket; logged with the peer's credentials
  bool listed;        // named in the hello (test hooks are not)
  void (Daemon::Impl::*run)(const Request&);
};
const std::vector<Command>& command_table();

struct PendingTare {
  uint64_t client;
  nlohmann::json id;
  uint64_t generation_before;
  int64_t deadline_ns;
};

struct Daemon::Impl {
  Impl(DaemonConfig c, drivers::SimWorldKind sim, Daemon& owner)
      : cfg(std::move(c)), sim_kind(std::move(sim)), self(owner) {}

  DaemonConfig cfg;
  drivers::SimWorldKind sim_kind;  // what a [sim] table builds (daemon/runtime/main.cpp)
  Daemon& self;
  MonotonicClock clock;
  int64_t start_ns = clock.now_ns();
  EventLoop loop;
  MainQueue mainq;
  // The simulated world when [sim] is configured (else null); declared before every device
  // and path that holds a part of it, so it outlives them.
  std::unique_ptr<drivers::SimWorld> world;
  std::unique_ptr<haptic::HapticDevice> haptic_dev;
  std::unique_ptr<HapticPath> haptic_path;
  std::unique_ptr<Calibrator> calibrator;
  ReplayTimeline replay_timeline;  // camera and force replays of one session: one time base
  std::unique_ptr<force::ForceSensor> sensor;
  std::unique_ptr<camera::Camera> camera;
  std::unique_ptr<SpscRing<ForceSample>> ring_est, ring_rec;
  std::unique_ptr<FrameQueue> frames;
  ModelSlot model;
  std::unique_ptr<ControlLoop> control;
  std::unique_ptr<EstimatorThread> estimator;
  std::unique_ptr<Recorder> recorder;
  std::unique_ptr<Server> server;
  std::unique_ptr<Preview> preview;  // the `frames` topic (server.preview_fps)
  std::jthread loader;
  bool loader_busy = false;  // main thread only
  std::atomic<int64_t> camera_mute_until_ns{0};  // test hook camera_stall: frames dropped until then
  std::jthread atlas_loader;  // atlas_load (main thread starts and joins it)
  bool atlas_loader_busy = false;
  std::string atlas_path;     // the direction atlas set on the estimator ("" = none)
  nlohmann::json atlas_reference = nullptr;  // the last reference taken, for status
  MemoryLock memory_lock;
  // SIGHUP reload (main thread only).
  toml::table start_raw, last_raw;   // the file at start / as last loaded
  uint64_t reloads = 0, reloads_refused = 0;
  int64_t last_reload_t_ns = 0;
  std::string last_reload_error;
  std::vector<std::string> last_applied, restart_pending;

  UniqueFd sfd, tfd;
  bool running = true;
  bool ready = false;
  uint64_t published = 0;
  uint64_t watchdog_usec = 0;
  uint64_t last_heartbeat = 0;
  int64_t last_heartbeat_change_ns = 0;
  int64_t last_ping_ns = 0;
  bool stalled = false;
  int64_t last_status_ns = 0;
  std::string last_status_line;
  std::vector<PendingTare> tares;
  std::string state = "starting";

  // ---- start-up ----
  void setup();
  void setup_signals_and_timer();
  void setup_calibration();
  void calibrate_command(const Request& r);
  // ---- main thread ----
  void on_signal();
  void on_timer();
  void reload();
  void stop_all();
  void notify_status();
  nlohmann::json status();
  void command(const Request& r);
  // The commands' handlers (daemon_commands.cpp; the table there dispatches to them).
  void cmd_status(const Request& r);
  void cmd_calibrate_status(const Request& r);
  void cmd_record_start(const Request& r);
  void cmd_record_stop(const Request& r);
  void cmd_tare(const Request& r);
  void cmd_model_load(const Request& r);
  void cmd_atlas_load(const Request& r);
  void cmd_atlas_reference(const Request& r);
  void cmd_debug_stall_control(const Request& r);
  std::function<void(bool, const nlohmann::json&)> recording_reply(const Request& r);
  bool busy_calibrating(const Request& r);
  template <class T, class Load, class Use>
  void load_async(const Request& r, const char* cmd, const std::string& path, bool& busy, std::jthread& thread,
                  Load load, Use use);
  void load_model_async(const Request& r, const std::string& path);
  void load_atlas_async(const Request& r, const std::string& path);
};

}  // namespace nf::rt
