// nailforced: start-up (daemon_impl.h): devices, threads, calibration, signals, timer.
#include "daemon/runtime/daemon_impl.h"

#include <signal.h>
#include <sys/signalfd.h>
#include <sys/timerfd.h>
#include <systemd/sd-daemon.h>

#include <cerrno>
#include <cstring>

namespace nf::rt {

Level parse_level(const std::string& s) {
  if (s == "debug") return Level::debug;
  if (s == "notice") return Level::notice;
  if (s == "warning") return Level::warning;
  if (s == "err") return Level::err;
  return Level::info;
}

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
    if (!sim_kind) throw ConfigError(cfg.source.string() + ": sim: this nailforced has no simulated rig built in");
    world = sim_kind.make(cfg.sim_table, clock.now_ns());
    truth = world.get();
    deps.renderer = [w = world.get()](int64_t t_ns, cv::Mat& img) { w->render(t_ns, img); };
    NF_LOG_INFO("%s", world->describe().c_str());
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
        if (world) {  // the sim rig's true contact force at mid-exposure (docs/protocol.md)
          const Eigen::Vector3d t = world->contact_at(r.frame_t_ns);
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
  haptic_path = std::make_unique<HapticPath>(*haptic_dev, cc.controller, cc.supervisor,
                                             world ? &world->plant_sink() : nullptr);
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
    if (world) m["sim_subject"] = world->subject();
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
  env.sim = world.get();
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

}  // namespace nf::rt
