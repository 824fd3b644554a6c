// nailforced's object: its life from run() to the stop (daemon_impl.h lists the other parts).
#include "daemon/runtime/daemon_impl.h"

#include <systemd/sd-daemon.h>

#include <cerrno>
#include <cstring>

namespace nf::rt {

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

Daemon::Daemon(DaemonConfig cfg, drivers::SimWorldKind sim)
    : d_(std::make_unique<Impl>(std::move(cfg), std::move(sim), *this)) {}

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
  nlohmann::json cmds = nlohmann::json::array();
  for (const Command& c : command_table())
    if (c.listed && (!c.control_only || k == SocketKind::control)) cmds.push_back(c.name);
  h["commands"] = std::move(cmds);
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
