#include "daemon/runtime/daemon.h"

#include "daemon/runtime/file_probe.h"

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
#include "daemon/sim/plant_contact.h"
#include "daemon/sim/sim_rig.h"
#include "drivers/haptic/haptic_device.h"
#include "drivers/haptic/sim_device.h"
#include "drivers/camera/camera.h"
#include "drivers/force/force_sensor.h"
#include "drivers/replay_timeline.h"
#include "estimator/direction/atlas_file.h"
#include "common/error.h"
#include "common/unique_fd.h"
#include "nailforce/version.h"

namespace nf::rt {

namespace {

nlohmann::json num_or_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); }

// docs/protocol.md "prediction": `direction`.
nlohmann::json direction_json(const DirectionOutput& d) {
  nlohmann::json o = {{"ok", d.ok},
                      {"label", d.ok ? nlohmann::json(direction::class_name(d.label)) : nlohmann::json(nullptr)},
                      {"decided", d.decided >= 0 ? nlohmann::json(direction::class_name(d.decided))
                                                 : nlohmann::json(nullptr)}};
  if (d.ok) {
    nlohmann::json p = nlohmann::json::object();
    for (int k = 0; k < direction::kClasses; ++k) p[direction::class_name(k)] = d.probabilities[size_t(k)];
    o["probabilities"] = p;
  } else {
    o["probabilities"] = nullptr;
    o["reason"] = d.failure;
  }
  return o;
}

nlohmann::json prediction_json(const FrameResult& r) {
  nlohmann::json j = {{"type", "prediction"},
                      {"seq", r.seq},
                      {"frame_id", r.frame_id},
                      {"frame_t_ns", r.frame_t_ns},
                      {"delivered_t_ns", r.delivered_t_ns},
                      {"publish_t_ns", r.publish_t_ns},
                      {"exposure_us", r.exposure_us},
                      {"model_id", r.model_id.empty() ? nlohmann::json(nullptr) : nlohmann::json(r.model_id)}};
  if (r.predicted()) {
    j["force"] = {r.force[0], r.force[1], r.force[2]};
    nlohmann::json cov = nlohmann::json::array();
    for (int i = 0; i < 3; ++i)
      for (int k = 0; k < 3; ++k) cov.push_back(num_or_null(r.cov(i, k)));
    j["cov"] = cov;
    j["quality"] = num_or_null(r.quality);
    j["lag_compensated"] = r.lag_compensated;
    j["force_raw"] = r.lag_compensated ? nlohmann::json{r.force_raw[0], r.force_raw[1], r.force_raw[2]}
                                       : nlohmann::json(nullptr);
  } else {
    j["force"] = nullptr;
    j["cov"] = nullptr;
    j["quality"] = nullptr;
    j["failure"] = r.failure;
  }
  j["flags"] = {{"frame_ok", bool(r.flags & kFlagFrameOk)},       {"covered", bool(r.flags & kFlagCovered)},
                {"model", bool(r.flags & kFlagModel)},            {"registered", bool(r.flags & kFlagRegistered)},
                {"in_range", bool(r.flags & kFlagInRange)},       {"residual_ok", bool(r.flags & kFlagResidualOk)},
                {"usable", bool(r.flags & kFlagUsable)}};
  if (r.direction.present) j["direction"] = direction_json(r.direction);
  const auto& w = r.paired.mean.w;
  j["measured"] = {{"force", {w[0], w[1], w[2]}},
                   {"torque", {w[3], w[4], w[5]}},
                   {"n_samples", r.paired.n_samples},
                   {"covered", r.paired.covered}};
  return j;
}

long rss_kb() {
  std::ifstream f("/proc/self/statm");
  long pages_total = 0, pages_rss = 0;
  f >> pages_total >> pages_rss;
  return pages_rss * (sysconf(_SC_PAGESIZE) / 1024);
}

double cpu_s() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_utime.tv_sec + u.ru_stime.tv_sec) + 1e-6 * double(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

Level parse_level(const std::string& s) {
  if (s == "debug") return Level::debug;
  if (s == "notice") return Level::notice;
  if (s == "warning") return Level::warning;
  if (s == "err") return Level::err;
  return Level::info;
}

std::string compact_utc() {
  std::string s = utc_timestamp();  // 2026-12-13T06:44:05Z
  std::string o;
  for (char ch : s)
    if (ch != ':' && ch != '-') o.push_back(ch);
  return o;
}

// Dotted keys whose values differ between two parsed configuration files (added,
// removed or changed), in file order.
void diff_tables(const toml::table& a, const toml::table& b, const std::string& prefix,
                 std::vector<std::string>& out) {
  for (const auto& [k, v] : a) {
    const std::string key = prefix + std::string(k.str());
    const toml::node* o = b.get(k.str());
    if (o == nullptr) {
      out.push_back(key);
    } else if (v.is_table() && o->is_table()) {
      diff_tables(*v.as_table(), *o->as_table(), key + ".", out);
    } else if (!(toml::node_view<const toml::node>(&v) == toml::node_view<const toml::node>(o))) {
      out.push_back(key);
    }
  }
  for (const auto& [k, v] : b) {
    (void)v;
    if (!a.contains(k.str())) out.push_back(prefix + std::string(k.str()));
  }
}

// The value at a dotted key, as TOML ("(unset)" when absent), for log lines.
std::string shown(const toml::table& t, const std::string& dotted) {
  const toml::node_view<const toml::node> v = toml::node_view<const toml::node>(&t).at_path(dotted);
  if (!v) return "(unset)";
  std::ostringstream o;
  o << v;
  return o.str();
}

// What SIGHUP applies while running (docs/daemon.md "Configuration"); every other key
// takes effect only at restart.
const std::set<std::string>& reloadable_keys() {
  static const std::set<std::string> k = {
      "daemon.log_level",          "estimator.model",         "estimator.max_quality",
      "estimator.max_gap_ms",      "estimator.half_window_ms", "estimator.coverage_wait_ms",
      "estimator.lag_compensation",
      "server.client_queue",       "server.max_line_bytes",   "server.status_interval_ms",
      "server.max_clients",        "recorder.flush_interval_ms", "recorder.deflate",
      "recorder.session_dir"};
  return k;
}

nlohmann::json sparse_bins(const uint64_t* bins, size_t n, int offset) {
  nlohmann::json a = nlohmann::json::array();
  for (size_t i = 0; i < n; ++i)
    if (bins[i] != 0) a.push_back({int(i) + offset, bins[i]});
  return a;
}

}  // namespace

struct PendingTare {
  uint64_t client;
  nlohmann::json id;
  uint64_t generation_before;
  int64_t deadline_ns;
};

struct Daemon::Impl {
  explicit Impl(DaemonConfig c, Daemon& owner) : cfg(std::move(c)), self(owner) {}

  DaemonConfig cfg;
  Daemon& self;
  MonotonicClock clock;
  int64_t start_ns = clock.now_ns();
  EventLoop loop;
  MainQueue mainq;
  std::shared_ptr<sim::ScriptedProfile> profile;
  std::shared_ptr<sim::SwitchedContact> contact;  // the script, or the haptic plant during a run
  std::unique_ptr<haptic::HapticDevice> haptic_dev;
  std::unique_ptr<HapticPath> haptic_path;
  std::unique_ptr<Calibrator> calibrator;
  std::unique_ptr<sim::SimRig> rig;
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
  template <class T, class Load, class Use>
  void load_async(const Request& r, const char* cmd, const std::string& path, bool& busy, std::jthread& thread,
                  Load load, Use use);
  void load_model_async(const Request& r, const std::string& path);
  void load_atlas_async(const Request& r, const std::string& path);
};

void Daemon::Impl::setup() {
  set_log_level(parse_level(cfg.log_level));
  NF_LOG_INFO("nailforced %s starting (config %s)", NF_VERSION, cfg.source.string().c_str());
  start_raw = last_raw = cfg.raw;
  memory_lock = lock_memory(cfg.control.lock_memory);
  if (memory_lock.mode != "off" && !memory_lock.ok)
    NF_LOG_WARN("control.lock_memory = \"%s\": mlockall failed (%s): memory stays pageable; raise "
                "LimitMEMLOCK for real-time use", memory_lock.mode.c_str(), memory_lock.error.c_str());
  else
    NF_LOG_INFO("memory lock: %s", memory_lock.describe().c_str());
  force::ForceTruth* truth = nullptr;
  camera::CameraDeps deps;
  deps.clock = &clock;
  deps.replay_timeline = &replay_timeline;
  if (cfg.sim) {
    profile = std::make_shared<sim::ScriptedProfile>(cfg.rig, clock.now_ns());
    contact = std::make_shared<sim::SwitchedContact>(profile);
    rig = std::make_unique<sim::SimRig>(cfg.rig, contact);
    truth = rig.get();
    deps.renderer = [r = rig.get()](int64_t t_ns, cv::Mat& img) { r->render(t_ns, img); };
    NF_LOG_INFO("sim rig: subject %s, %d setpoints, script period %.1f s, tau %.3f s", rig->subject().id.c_str(),
                cfg.rig.setpoints, profile->duration_s(), rig->tau_s());
  }
  sensor = force::make_force_sensor(cfg.force_backend, cfg.force, force::SensorEnv{&clock, truth, &replay_timeline});
  try {  // the rate as the opened sensor reports it (--check compared the configured one)
    force::require_rate(*sensor, cfg.control.rate_hz, "control.rate_hz");
  } catch (const Error& e) {
    throw ConfigError(cfg.source.string() + ": " + e.what());
  }
  camera = camera::make_camera_from_config(cfg.camera, deps);
  ring_est = std::make_unique<SpscRing<ForceSample>>(size_t(cfg.control.ring_samples));
  ring_rec = std::make_unique<SpscRing<ForceSample>>(size_t(cfg.control.ring_samples));
  frames = std::make_unique<FrameQueue>(size_t(cfg.estimator.frame_queue));
  if (!cfg.estimator.model.empty()) {
    model.set(load_model(cfg.estimator.model));
    NF_LOG_INFO("model %s loaded from %s", model.get()->id.c_str(), cfg.estimator.model.c_str());
  } else {
    NF_LOG_NOTICE("no model configured (estimator.model): frames are paired and published without force");
  }
  recorder = std::make_unique<Recorder>(clock, *ring_rec, cfg.recorder, [this](const std::string& msg) {
    mainq.post([this, msg] {
      server->broadcast(Topic::status, make_line({{"type", "event"}, {"event", "recording_failed"}, {"message", msg}}));
      notify_status();
    });
  });
  preview = std::make_unique<Preview>(cfg.server.preview_fps, 320, [this](std::string s) {
    Line l = std::make_shared<const std::string>(std::move(s));
    mainq.post([this, l] { server->broadcast(Topic::frames, l); });
  });
  estimator = std::make_unique<EstimatorThread>(
      clock, *frames, *ring_est, model, cfg.estimator, [this](const FrameResult& r, const camera::Frame& f) {
        preview->offer(r, f);
        nlohmann::json pj = prediction_json(r);
        if (contact) {  // the sim rig's true contact force at mid-exposure (docs/protocol.md)
          const Eigen::Vector3d t = contact->at(r.frame_t_ns);
          pj["sim_truth"] = {t[0], t[1], t[2]};
        }
        Line line = make_line(pj);
        if (recorder->recording()) recorder->offer_frame(r, f.image);
        mainq.post([this, line] {
          ++published;
          server->broadcast(Topic::predictions, line);
        });
        if (r.direction.changed) {  // docs/protocol.md "direction" event
          Line ev = make_line({{"type", "event"},
                               {"event", "direction"},
                               {"label", direction::class_name(r.direction.decided)},
                               {"seq", r.seq},
                               {"frame_t_ns", r.frame_t_ns}});
          mainq.post([this, ev] { server->broadcast(Topic::predictions, ev); });
        }
      });
  if (!cfg.estimator.atlas.empty()) {
    try {
      probe_file("atlas", cfg.estimator.atlas);
      estimator->set_atlas(std::make_shared<const direction::Atlas>(direction::read_atlas(cfg.estimator.atlas)));
    } catch (const std::exception& e) {
      throw Error(std::string("estimator.atlas: ") + e.what());
    }
    atlas_path = cfg.estimator.atlas;
    NF_LOG_INFO("direction atlas loaded from %s (atlas_reference to take the user's rest frame)",
                cfg.estimator.atlas.c_str());
  }
  control = std::make_unique<ControlLoop>(*sensor, clock, cfg.control, *ring_est, *ring_rec);
  if (cfg.calibration.enabled) setup_calibration();
  server = std::make_unique<Server>(loop, cfg.server, self);
}

void Daemon::Impl::setup_calibration() {
  const CalibrationConfig& cc = cfg.calibration;
  haptic_dev = haptic::make_haptic_device(cc.haptic, haptic::HapticEnv{&clock});
  auto* sim_dev = dynamic_cast<haptic::SimHapticDevice*>(haptic_dev.get());
  haptic_path = std::make_unique<HapticPath>(*haptic_dev, cc.controller, cc.supervisor, sim_dev,
                                             contact ? &contact->history() : nullptr);
  control->set_haptic(haptic_path.get());
  CalibrationEnv env;
  env.clock = &clock;
  env.session_dir = cfg.recorder.session_dir;
  env.camera_streaming = [this] { return camera->status().state == camera::LinkState::kStreaming; };
  env.last_sample_t_ns = [this] { return control->last_sample_t_ns(); };
  env.request_tare = [this](int n) { sensor->request_tare(n); };
  env.tare_generation = [this] { return sensor->tare_generation(); };
  env.frames_processed = [this] { return estimator->frames(); };
  env.frames_unregistered = [this] { return estimator->unregistered(); };
  env.record_start = [this](const std::filesystem::path& p, const nlohmann::json& meta, bool append,
                            std::function<void(bool, const nlohmann::json&)> done) {
    nlohmann::json m = meta;
    if (rig) m["sim_subject"] = rig->subject().id;
    recorder->request_start(p, m, [done](bool ok, const nlohmann::json& r) { done(ok, r); }, append);
  };
  env.record_stop = [this](std::function<void(bool, const nlohmann::json&)> done) {
    recorder->request_stop([done](bool ok, const nlohmann::json& r) { done(ok, r); });
  };
  env.recording_lost = [this]() -> std::string {
    if (recorder->recording()) return "";
    const std::string e = recorder->info().last_error;
    return e.empty() ? "the recording ended" : e;
  };
  env.event = [this](int64_t t, const nlohmann::json& e) { recorder->event(t, e); };
  env.broadcast = [this](const nlohmann::json& j) {
    Line l = make_line(j);
    mainq.post([this, l] { server->broadcast(Topic::status, l); });
  };
  env.load_model = [this](const std::filesystem::path& p) {
    std::shared_ptr<const LoadedModel> m = nf::rt::load_model(p.string());
    model.set(m);
    NF_LOG_INFO("calibrate: model %s loaded from %s", m->id.c_str(), p.string().c_str());
    recorder->event(clock.now_ns(), {{"event", "model_load"}, {"model", m->info()}});
    mainq.post([this] { notify_status(); });
    return m->id;
  };
  {
    const std::string backend = cfg.camera["backend"].value_or(std::string());
    env.exposure_ns = int64_t(cfg.camera[backend]["exposure_us"].value_or(8000)) * 1000;
  }
  env.contact = contact.get();
  calibrator = std::make_unique<Calibrator>(cc, std::move(env), *haptic_path);
  NF_LOG_INFO("haptic: %s device (%s); calibration on the control socket", haptic_dev->info().backend.c_str(),
              haptic_dev->info().device.c_str());
}

void Daemon::Impl::setup_signals_and_timer() {
  sigset_t mask;
  sigemptyset(&mask);
  sigaddset(&mask, SIGTERM);
  sigaddset(&mask, SIGINT);
  sigaddset(&mask, SIGHUP);
  sigaddset(&mask, SIGPIPE);
  // Blocked in every thread (threads inherit the mask): only the signalfd sees them.
  pthread_sigmask(SIG_BLOCK, &mask, nullptr);
  sfd.reset(signalfd(-1, &mask, SFD_NONBLOCK | SFD_CLOEXEC));
  if (!sfd) throw Error(std::string("signalfd: ") + std::strerror(errno));
  loop.add(sfd.get(), EPOLLIN, [this](uint32_t) { on_signal(); });
  tfd.reset(timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC));
  if (!tfd) throw Error(std::string("timerfd_create: ") + std::strerror(errno));
  // 20 ms ticks: watchdog decisions, status, tare completion.
  itimerspec its{};
  its.it_interval.tv_nsec = 20'000'000;
  its.it_value.tv_nsec = 20'000'000;
  timerfd_settime(tfd.get(), 0, &its, nullptr);
  loop.add(tfd.get(), EPOLLIN, [this](uint32_t) { on_timer(); });
  loop.add(mainq.fd(), EPOLLIN, [this](uint32_t) { mainq.run_pending(); });
  if (sd_watchdog_enabled(0, &watchdog_usec) <= 0) watchdog_usec = 0;
  if (watchdog_usec) NF_LOG_INFO("watchdog: %llu us", (unsigned long long)watchdog_usec);
}

void Daemon::Impl::on_signal() {
  signalfd_siginfo si{};
  while (::read(sfd.get(), &si, sizeof si) == ssize_t(sizeof si)) {
    if (si.ssi_signo == SIGTERM || si.ssi_signo == SIGINT) {
      NF_LOG_INFO("%s from pid %u: stopping", si.ssi_signo == SIGTERM ? "SIGTERM" : "SIGINT", si.ssi_pid);
      running = false;
    } else if (si.ssi_signo == SIGHUP) {
      reload();
    }
  }
}

void Daemon::Impl::reload() {
  NF_LOG_INFO("SIGHUP: reloading %s", cfg.source.string().c_str());
  const int64_t now = clock.now_ns();
  if (ready) {
    char buf[96];
    snprintf(buf, sizeof buf, "RELOADING=1\nMONOTONIC_USEC=%lld", (long long)(now / 1000));
    sd_notify(0, buf);
  }
  auto done = [&](const char* event, nlohmann::json extra) {
    last_reload_t_ns = now;
    if (ready) sd_notify(0, "READY=1");
    extra["type"] = "event";
    extra["event"] = event;
    server->broadcast(Topic::status, make_line(extra));
    recorder->event(now, extra);
    notify_status();
  };
  DaemonConfig n;
  try {
    n = load_config(cfg.source);
  } catch (const Error& e) {
    ++reloads_refused;
    last_reload_error = e.what();
    NF_LOG_ERR("reload refused, configuration unchanged: %s", e.what());
    return done("reload_refused", {{"message", last_reload_error}});
  }
  ++reloads;
  last_reload_error.clear();
  std::vector<std::string> changed, since_start;
  diff_tables(last_raw, n.raw, "", changed);
  diff_tables(start_raw, n.raw, "", since_start);
  const auto& live = reloadable_keys();

  // Applied now. Every reloadable setting is (re)applied; the log names what changed.
  if (n.estimator.model != cfg.estimator.model) {
    if (n.estimator.model.empty()) {
      model.set(nullptr);
      NF_LOG_INFO("reload: estimator.model = \"\": model unloaded");
    } else {
      try {
        model.set(load_model(n.estimator.model));
        NF_LOG_INFO("reload: estimator.model: model %s loaded", model.get()->id.c_str());
        recorder->event(now, {{"event", "model_load"}, {"model", model.get()->info()}});
      } catch (const Error& e) {
        NF_LOG_ERR("reload: estimator.model: %s (previous model kept)", e.what());
        last_reload_error = std::string("estimator.model: ") + e.what();
        n.estimator.model = cfg.estimator.model;
      }
    }
  }
  set_log_level(parse_level(n.log_level));
  estimator->set_tuning(n.estimator);
  server->set_limits(n.server.client_queue, n.server.max_line_bytes, n.server.max_clients);
  recorder->set_tuning(n.recorder.flush_interval_ms, n.recorder.deflate);
  cfg.log_level = n.log_level;
  cfg.estimator.model = n.estimator.model;
  cfg.estimator.max_quality = n.estimator.max_quality;
  cfg.estimator.max_gap_ms = n.estimator.max_gap_ms;
  cfg.estimator.half_window_ms = n.estimator.half_window_ms;
  cfg.estimator.coverage_wait_ms = n.estimator.coverage_wait_ms;
  cfg.estimator.lag_compensation = n.estimator.lag_compensation;
  cfg.server.client_queue = n.server.client_queue;
  cfg.server.max_line_bytes = n.server.max_line_bytes;
  cfg.server.status_interval_ms = n.server.status_interval_ms;
  cfg.server.max_clients = n.server.max_clients;
  cfg.recorder.flush_interval_ms = n.recorder.flush_interval_ms;
  cfg.recorder.deflate = n.recorder.deflate;
  cfg.recorder.session_dir = n.recorder.session_dir;

  last_applied.clear();
  for (const auto& k : changed) {
    const std::string was = shown(last_raw, k), now_is = shown(n.raw, k);
    if (live.count(k)) {
      last_applied.push_back(k);
      NF_LOG_INFO("reload: %s = %s (was %s): applied%s", k.c_str(), now_is.c_str(), was.c_str(),
                  k == "recorder.deflate" || k == "recorder.session_dir" ? " from the next recording" : "");
    } else if (shown(start_raw, k) == now_is) {
      NF_LOG_INFO("reload: %s = %s: back to the value in use", k.c_str(), now_is.c_str());
    } else {
      NF_LOG_NOTICE("reload: %s = %s (in use: %s): cannot change while running; takes effect at restart",
                    k.c_str(), now_is.c_str(), shown(start_raw, k).c_str());
    }
  }
  restart_pending.clear();
  for (const auto& k : since_start)
    if (!live.count(k)) restart_pending.push_back(k);
  if (changed.empty()) NF_LOG_INFO("reload: no setting changed");
  last_raw = n.raw;
  done("reloaded", {{"applied", last_applied}, {"restart_pending", restart_pending},
                    {"error", last_reload_error.empty() ? nlohmann::json(nullptr) : nlohmann::json(last_reload_error)}});
}

nlohmann::json Daemon::Impl::status() {
  const auto cs = camera->status();
  const auto fc = sensor->counters();
  const auto m = model.get();
  const int64_t now = clock.now_ns();
  return {{"type", "status"},
          {"state", state},
          {"t_ns", now},
          {"uptime_s", double(now - start_ns) * 1e-9},
          {"model", m ? m->info() : nlohmann::json(nullptr)},
          {"direction", {{"atlas", atlas_path.empty() ? nlohmann::json(nullptr) : nlohmann::json(atlas_path)},
                         {"reference", atlas_reference}}},
          {"recording", recorder->info().to_json()},
          {"session_dir", cfg.recorder.session_dir.string()},
          {"camera",
           {{"backend", camera->backend()},
            {"link", camera::to_string(cs.state)},
            {"delivered", cs.counters.delivered},
            {"incomplete", cs.counters.incomplete},
            {"pool_drops", cs.counters.pool_drops},
            {"queue_drops", frames->drops()},
            {"disconnects", cs.counters.disconnects},
            {"last_error", cs.last_error}}},
          {"force",
           {{"backend", sensor->info().backend},
            {"samples", control->samples()},
            {"timeouts", control->timeouts()},
            {"stale_reads", control->stale_reads()},
            {"lost", fc.lost},
            {"stale_episodes", fc.stale},
            {"ring_drops", ring_est->drops()},
            {"tare_generation", sensor->tare_generation()},
            {"scheduling", control->scheduling()},
            {"period_jitter_us", [&] {
               const PeriodHistogram h = control->histogram();
               return nlohmann::json{{"n", h.count}, {"median", h.abs_quantile_us(0.5)},
                                     {"p99", h.abs_quantile_us(0.99)}, {"max", double(h.max_abs_ns) / 1000.0}};
             }()},
            {"wake_latency_us", [&] {
               const LatencyHistogram h = control->latency_histogram();
               return nlohmann::json{{"n", h.count}, {"median", h.quantile_us(0.5)},
                                     {"p99", h.quantile_us(0.99)}, {"max", double(h.max_ns) / 1000.0}};
             }()},
            {"memory_locked", memory_lock.ok},
            {"memory_lock", memory_lock.describe()}}},
          {"estimator",
           {{"frames", estimator->frames()},
            {"predicted", estimator->predicted()},
            {"uncovered", estimator->uncovered()},
            {"unregistered", estimator->unregistered()},
            {"published", published}}},
          {"clients",
           {{"data", server->clients(SocketKind::data)},
            {"control", server->clients(SocketKind::control)},
            {"dropped_messages", server->dropped_total()},
            {"socket_activated", server->socket_activated()}}},
          {"config",
           {{"source", cfg.source.string()},
            {"reloads", reloads},
            {"reloads_refused", reloads_refused},
            {"last_reload_t_ns", last_reload_t_ns},
            {"last_reload_error", last_reload_error},
            {"last_applied", last_applied},
            {"restart_pending", restart_pending}}},
          {"process", {{"rss_kb", rss_kb()}, {"cpu_s", cpu_s()}}},
          {"calibration", calibrator ? calibrator->status() : nlohmann::json(nullptr)}};
}

void Daemon::Impl::notify_status() {
  const auto m = model.get();
  const auto ri = recorder->info();
  char buf[512];
  snprintf(buf, sizeof buf, "STATUS=%s; model %s; %s; %llu frames; %d clients", state.c_str(),
           m ? m->id.c_str() : "none", ri.active ? ("recording " + ri.path).c_str() : "not recording",
           (unsigned long long)estimator->frames(), int(server->clients(SocketKind::data) + server->clients(SocketKind::control)));
  // Update STATUS= only when the line's content changes (frame count excluded).
  std::string key = state + (m ? m->id : "") + (ri.active ? ri.path : "");
  if (key != last_status_line) {
    last_status_line = key;
    sd_notify(0, buf);
  }
}

void Daemon::Impl::on_timer() {
  uint64_t ticks;
  ssize_t r = ::read(tfd.get(), &ticks, sizeof ticks);
  (void)r;
  const int64_t now = clock.now_ns();
  if (calibrator) calibrator->on_timer(now);  // the supervisor's main-thread heartbeat
  if (preview) preview->set_wanted(server->subscribers(Topic::frames) > 0);
  // READY=1 once streaming: force samples flowing and the first frame published.
  if (!ready && control->samples() > 0 && published > 0) {
    ready = true;
    state = "streaming";
    notify_status();  // STATUS=streaming before READY=1: whoever sees READY sees the state
    sd_notify(0, "READY=1");
    NF_LOG_INFO("streaming: READY (control %s)", control->scheduling().c_str());
  }
  // Watchdog: ping only while the control thread's heartbeat advances.
  const uint64_t hb = control->heartbeat();
  if (hb != last_heartbeat) {
    last_heartbeat = hb;
    last_heartbeat_change_ns = now;
    if (stalled) {
      stalled = false;
      NF_LOG_NOTICE("control thread heartbeat resumed");
      state = ready ? "streaming" : "starting";
      notify_status();
    }
  } else if (!stalled && now - last_heartbeat_change_ns > 100'000'000) {
    stalled = true;
    NF_LOG_ERR("control thread heartbeat stalled for %lld ms: watchdog pings withheld",
               (long long)((now - last_heartbeat_change_ns) / 1'000'000));
    state = "stalled";
    notify_status();
  }
  if (watchdog_usec && !stalled && now - last_ping_ns >= int64_t(watchdog_usec) * 1000 / 4) {
    sd_notify(0, "WATCHDOG=1");
    last_ping_ns = now;
  }
  // Tare completion.
  for (auto it = tares.begin(); it != tares.end();) {
    const uint64_t g = sensor->tare_generation();
    if (g > it->generation_before) {
      const auto b = sensor->bias();
      server->reply(it->client, it->id, "tare", {{"tare_generation", g}, {"bias", b}});
      recorder->event(now, {{"event", "tare"}, {"generation", g}, {"bias", b}});
      it = tares.erase(it);
    } else if (now > it->deadline_ns) {
      server->error(it->client, it->id, "timeout", "tare did not complete within 5 s (is the sensor delivering samples?)");
      it = tares.erase(it);
    } else {
      ++it;
    }
  }
  if (now - last_status_ns >= int64_t(cfg.server.status_interval_ms) * 1'000'000) {
    last_status_ns = now;
    if (server->subscribers(Topic::status) > 0) server->broadcast(Topic::status, make_line(status()));
    notify_status();
  }
}

// A file loaded off the main thread (HDF5 and matrices are slow), one at a time per kind:
// `load` runs on the loader thread and throws nf::Error naming the file; `use` runs on the
// main thread with the result and returns the reply's body.
template <class T, class Load, class Use>
void Daemon::Impl::load_async(const Request& r, const char* cmd, const std::string& path, bool& busy,
                              std::jthread& thread, Load load, Use use) {
  if (busy) return server->error(r.client, r.id, "busy", std::string(cmd) + ": one is already being loaded");
  busy = true;
  if (thread.joinable()) thread.join();
  const uint64_t client = r.client;
  const nlohmann::json id = r.id;
  thread = std::jthread([this, client, id, path, cmd, &busy, load, use] {
    std::shared_ptr<const T> v;
    std::string err;
    try {
      v = load(path);
    } catch (const std::exception& e) {
      err = e.what();
      if (err.find(path) == std::string::npos) err = path + ": " + err;
    }
    mainq.post([this, client, id, v, err, path, cmd, &busy, use] {
      busy = false;
      if (!v) {
        NF_LOG_ERR("%s %s: %s", cmd, path.c_str(), err.c_str());
        return server->error(client, id, "failed", err);
      }
      server->reply(client, id, cmd, use(v));
    });
  });
}

void Daemon::Impl::load_model_async(const Request& r, const std::string& path) {
  load_async<LoadedModel>(
      r, "model_load", path, loader_busy, loader, [](const std::string& p) { return load_model(p); },
      [this, path](const std::shared_ptr<const LoadedModel>& m) {
        model.set(m);
        NF_LOG_INFO("model %s loaded from %s", m->id.c_str(), path.c_str());
        recorder->event(clock.now_ns(), {{"event", "model_load"}, {"model", m->info()}});
        notify_status();
        return nlohmann::json{{"model", m->info()}};
      });
}

void Daemon::Impl::load_atlas_async(const Request& r, const std::string& path) {
  load_async<direction::Atlas>(
      r, "atlas_load", path, atlas_loader_busy, atlas_loader,
      [](const std::string& p) {
        probe_file("atlas", p);
        return std::make_shared<const direction::Atlas>(direction::read_atlas(p));
      },
      [this, path](const std::shared_ptr<const direction::Atlas>& a) {
        estimator->set_atlas(a);
        atlas_path = path;
        nlohmann::json info = {{"path", path},
                               {"resolution", a->resolution()},
                               {"training_subjects", a->training_subjects},
                               {"classes", direction::kClassNames}};
        NF_LOG_INFO("direction atlas loaded from %s (N = %d)", path.c_str(), a->resolution());
        recorder->event(clock.now_ns(), {{"event", "atlas_load"}, {"atlas", info}});
        return nlohmann::json{{"atlas", info}};
      });
}

void Daemon::Impl::command(const Request& r) {
  static const std::set<std::string> kControl = {"record_start", "record_stop", "tare", "model_load",
                                                 "atlas_load", "atlas_reference",
                                                 "debug_stall_control", "calibrate_start", "calibrate_stop",
                                                 "calibrate_clear", "debug_calibrate_fault"};
  const bool is_control = kControl.count(r.cmd) > 0;
  if (r.cmd == "status") {
    nlohmann::json st = status();
    if (r.body.contains("histograms")) {
      if (!r.body["histograms"].is_boolean())
        return server->error(r.client, r.id, "invalid_value", "\"histograms\" must be true or false");
      if (r.body["histograms"].get<bool>()) {
        const PeriodHistogram ph = control->histogram();
        const LatencyHistogram lh = control->latency_histogram();
        st["force"]["period_hist_us"] = sparse_bins(ph.bins.data(), ph.bins.size(), -PeriodHistogram::kHalfRange_us);
        st["force"]["wake_latency_hist_us"] = sparse_bins(lh.bins.data(), lh.bins.size(), 0);
      }
    }
    return server->reply(r.client, r.id, r.cmd, {{"status", st}});
  }
  if (r.cmd == "calibrate_status") {
    if (!calibrator)
      return server->reply(r.client, r.id, r.cmd, {{"calibration", {{"enabled", false}, {"state", "idle"}}}});
    return server->reply(r.client, r.id, r.cmd, {{"calibration", calibrator->status()}});
  }
  if (!is_control) return server->error(r.client, r.id, "unknown_command", "unknown command \"" + r.cmd + "\"");
  if (r.socket != SocketKind::control)
    return server->error(r.client, r.id, "not_permitted",
                         "\"" + r.cmd + "\" is a control command: send it on the control socket");
  NF_LOG_INFO("control: %s (id %s) from pid %d uid %u gid %u", r.cmd.c_str(), r.id.dump().c_str(), int(r.cred.pid),
              unsigned(r.cred.uid), unsigned(r.cred.gid));
  const auto& b = r.body;
  auto bad = [&](const std::string& msg) { server->error(r.client, r.id, "invalid_value", msg); };
  const uint64_t client = r.client;
  const nlohmann::json id = r.id;
  const std::string cmd = r.cmd;
  auto done = [this, client, id, cmd](bool ok, const nlohmann::json& res) {
    mainq.post([this, client, id, cmd, ok, res] {
      if (ok) server->reply(client, id, cmd, {{"recording", res}});
      else server->error(client, id, res.value("code", "failed"), res.value("message", "failed"));
      notify_status();
    });
  };
  if (r.cmd == "record_start") {
    // A name the daemon makes up never collides ("-2", ...); a name given that exists is
    // refused below.
    std::string name = free_stem(cfg.recorder.session_dir, "session-" + compact_utc(), {".h5"}) + ".h5";
    if (b.contains("name")) {
      const SessionName n = session_file_name(b["name"]);
      if (!n.ok) return bad(n.message);
      name = n.file;
    }
    nlohmann::json meta = nlohmann::json::object();
    if (b.contains("meta")) {
      if (!b["meta"].is_object()) return bad("\"meta\" must be a JSON object");
      meta = b["meta"];
    }
    if (!meta.contains("source")) meta["source"] = "nailforced";
    meta["recorded_by"] = {{"pid", r.cred.pid}, {"uid", r.cred.uid}};
    if (rig) meta["subject"] = rig->subject().id;
    std::error_code ec;
    std::filesystem::create_directories(cfg.recorder.session_dir, ec);
    if (ec)
      return server->error(r.client, r.id, "io_error",
                           cfg.recorder.session_dir.string() + ": cannot create the session directory: " + ec.message());
    const auto path = cfg.recorder.session_dir / name;
    if (std::filesystem::exists(path))
      return server->error(r.client, r.id, "exists",
                           path.string() + " already exists: a recording never overwrites a file (choose another name)");
    recorder->request_start(path, meta, done);
    return;
  }
  if (r.cmd.rfind("calibrate_", 0) == 0 || r.cmd == "debug_calibrate_fault") return calibrate_command(r);
  if (calibrator && calibrator->active() && (r.cmd == "record_stop" || r.cmd == "tare"))
    return server->error(r.client, r.id, "busy", "a calibration run is in progress: `nailforce calibrate stop` first");
  if (r.cmd == "record_stop") return recorder->request_stop(done);
  if (r.cmd == "tare") {
    int n = 0;  // the sensor's default count
    if (b.contains("samples")) {
      if (!b["samples"].is_number_integer() || b["samples"] < 1 || b["samples"] > 100000)
        return bad("\"samples\" must be an integer 1..100000");
      n = b["samples"];
    }
    tares.push_back({r.client, r.id, sensor->tare_generation(), clock.now_ns() + 5'000'000'000});
    sensor->request_tare(n);
    return;
  }
  if (r.cmd == "model_load") {
    if (!b.contains("path") || !b["path"].is_string() || b["path"].get_ref<const std::string&>().empty())
      return bad("\"path\" must be the model file's path");
    return load_model_async(r, b["path"]);
  }
  if (r.cmd == "atlas_load") {
    if (!b.contains("path") || !b["path"].is_string() || b["path"].get_ref<const std::string&>().empty())
      return bad("\"path\" must be the direction atlas file's path (`nailforce atlas build`)");
    return load_atlas_async(r, b["path"]);
  }
  if (r.cmd == "atlas_reference") {
    std::string subject;
    if (b.contains("subject")) {
      if (!b["subject"].is_string()) return bad("\"subject\" must be a string (the user's id in the atlas, or \"\")");
      subject = b["subject"];
    }
    if (atlas_path.empty())
      return server->error(r.client, r.id, "no_atlas",
                           "no direction atlas loaded: atlas_load or estimator.atlas first");
    const bool queued = estimator->request_reference(
        subject, [this, client, id](const std::string& err, const nlohmann::json& info) {
          mainq.post([this, client, id, err, info] {
            if (!err.empty()) {
              NF_LOG_WARN("atlas_reference: %s", err.c_str());
              return server->error(client, id, "failed", err);
            }
            atlas_reference = info;
            NF_LOG_INFO("atlas_reference: frame %s taken as the rest reference",
                        info.value("frame_id", nlohmann::json()).dump().c_str());
            recorder->event(clock.now_ns(), {{"event", "atlas_reference"}, {"reference", info}});
            server->reply(client, id, "atlas_reference", {{"reference", info}});
          });
        });
    if (!queued) return server->error(r.client, r.id, "busy", "a reference is already being taken");
    return;
  }
  if (r.cmd == "debug_stall_control") {
    if (!cfg.control.test_hooks)
      return server->error(r.client, r.id, "not_permitted", "test hooks are off (control.test_hooks = false)");
    if (!b.contains("ms") || !b["ms"].is_number_integer() || b["ms"] < 1 || b["ms"] > 60000)
      return bad("\"ms\" must be an integer 1..60000");
    control->stall_for(int64_t(b["ms"].get<int>()) * 1'000'000);
    return server->reply(r.client, r.id, r.cmd, {{"stalled_ms", b["ms"]}});
  }
}

void Daemon::Impl::calibrate_command(const Request& r) {
  if (!calibrator)
    return server->error(r.client, r.id, "not_available",
                         "no haptic device is configured ([haptic] in the daemon's file): calibration is off");
  const auto& b = r.body;
  if (r.cmd == "calibrate_start") {
    try {
      nlohmann::json res = calibrator->start(b);
      NF_LOG_INFO("calibrate_start: subject %s, %s", res.value("subject", "").c_str(), res.value("estimate", "").c_str());
      return server->reply(r.client, r.id, r.cmd, res);
    } catch (const CalError& e) {
      return server->error(r.client, r.id, e.code, e.message);
    } catch (const std::exception& e) {
      return server->error(r.client, r.id, "failed", e.what());
    }
  }
  if (r.cmd == "calibrate_stop") return server->reply(r.client, r.id, r.cmd, calibrator->stop());
  if (r.cmd == "calibrate_clear") {
    const uint64_t client = r.client;
    const nlohmann::json id = r.id;
    return calibrator->clear([this, client, id](bool ok, const nlohmann::json& res) {
      if (ok) server->reply(client, id, "calibrate_clear", res);
      else server->error(client, id, res.value("code", "failed"), res.value("message", "failed"));
    });
  }
  if (r.cmd == "debug_calibrate_fault") {
    if (!cfg.control.test_hooks)
      return server->error(r.client, r.id, "not_permitted", "test hooks are off (control.test_hooks = false)");
    const std::string f = b.contains("fault") && b["fault"].is_string() ? b["fault"].get<std::string>() : "";
    if (f == "exception") {
      calibrator->inject_exception();
      return server->reply(r.client, r.id, r.cmd, {{"fault", f}});
    }
    if (f == "sensor_dropout") {
      if (!b.contains("ms") || !b["ms"].is_number_integer() || b["ms"] < 1 || b["ms"] > 60000)
        return server->error(r.client, r.id, "invalid_value", "\"ms\" must be an integer 1..60000");
      control->drop_samples_for(int64_t(b["ms"].get<int>()) * 1'000'000);
      return server->reply(r.client, r.id, r.cmd, {{"fault", f}, {"ms", b["ms"]}});
    }
    if (f == "camera_stall") {  // every camera frame of the next N ms is dropped before the estimator
      if (!b.contains("ms") || !b["ms"].is_number_integer() || b["ms"] < 1 || b["ms"] > 60000)
        return server->error(r.client, r.id, "invalid_value", "\"ms\" must be an integer 1..60000");
      camera_mute_until_ns.store(clock.now_ns() + int64_t(b["ms"].get<int>()) * 1'000'000);
      return server->reply(r.client, r.id, r.cmd, {{"fault", f}, {"ms", b["ms"]}});
    }
    return server->error(r.client, r.id, "invalid_value",
                         "\"fault\" must be \"exception\", \"sensor_dropout\" or \"camera_stall\"");
  }
  return server->error(r.client, r.id, "unknown_command", "unknown command \"" + r.cmd + "\"");
}

void Daemon::Impl::stop_all() {
  sd_notify(0, "STOPPING=1");
  state = "stopping";
  // A run in progress stops safely first (ramp to zero, land), while everything still runs.
  calibrator.reset();
  // Inputs first, then the consumers, then what they write to.
  if (camera) camera->stop();
  if (frames) frames->close();
  if (estimator) estimator->stop();
  preview.reset();
  if (frames) frames->clear();
  if (recorder) recorder->stop();  // flushes and closes a recording in progress
  if (control) control->stop();
  if (haptic_dev) haptic_dev->disengage();
  if (sensor) sensor->stop();
  if (loader.joinable()) loader.join();
  if (atlas_loader.joinable()) atlas_loader.join();
  mainq.run_pending();
  if (server) server->close_all();
  NF_LOG_INFO("stopped");
}

Daemon::Daemon(DaemonConfig cfg) : d_(std::make_unique<Impl>(std::move(cfg), *this)) {}

Daemon::~Daemon() {
  if (d_) d_->stop_all();
}

nlohmann::json Daemon::hello(SocketKind k) {
  auto m = d_->model.get();
  nlohmann::json h = {{"daemon", "nailforced"},
                      {"version", NF_VERSION},
                      {"model", m ? m->info() : nlohmann::json(nullptr)},
                      {"state", d_->state},
                      {"clock", "CLOCK_MONOTONIC"}};
  if (k == SocketKind::data)
    h["commands"] = {"subscribe", "unsubscribe", "status", "ping", "calibrate_status"};
  else
    h["commands"] = {"subscribe", "unsubscribe", "status", "ping", "record_start", "record_stop", "tare", "model_load",
                     "atlas_load", "atlas_reference",
                     "calibrate_start", "calibrate_stop", "calibrate_status", "calibrate_clear"};
  return h;
}

void Daemon::command(const Request& r) { d_->command(r); }

int Daemon::run() {
  Impl& d = *d_;
  d.setup_signals_and_timer();
  d.setup();
  d.server->listen();
  d.sensor->start();
  d.control->start();
  d.recorder->start();
  d.estimator->start();
  d.camera->start([&d](camera::FrameHandle h) {
                    if (d.camera_mute_until_ns.load(std::memory_order_relaxed) > d.clock.now_ns()) return;  // test hook
                    d.frames->push(std::move(h));
                  },
                  [&d](const camera::Event& e) {
                    log_limited("camera_event", e.kind == camera::EventKind::kReconnected ? Level::notice : Level::warning,
                                "camera: %s: %s", camera::to_string(e.kind), e.message.c_str());
                  });
  d.last_heartbeat_change_ns = d.clock.now_ns();
  while (d.running) {
    if (!d.loop.run_once(100)) {
      NF_LOG_ERR("epoll_wait: %s", std::strerror(errno));
      break;
    }
  }
  d.stop_all();
  d_.reset();
  return 0;
}

}  // namespace nf::rt
