#pragma once
// nailforced: wires the devices, threads and sockets together and runs the main loop
// (DESIGN "Threads"): control thread (control_loop.h), the camera's own thread, the
// estimator thread, the recorder thread, and this main thread's epoll over the sockets,
// a signalfd (SIGTERM/SIGINT: clean stop; SIGHUP: reload) and a timerfd (watchdog,
// status, tare completion). sd_notify: READY=1 once predictions stream, STATUS=,
// WATCHDOG=1 only while the control thread's heartbeat advances, STOPPING=1.
#include <atomic>
#include <memory>
#include <thread>
#include <vector>

#include "daemon/runtime/config.h"
#include "daemon/runtime/server.h"

namespace nf::rt {

class Daemon final : public Server::Delegate {
 public:
  // sim: the simulated world a [sim] table builds (drivers/sim_world.h); empty: none.
  explicit Daemon(DaemonConfig cfg, drivers::SimWorldKind sim = {});
  ~Daemon() override;
  // Starts everything, serves until SIGTERM/SIGINT, stops cleanly. Returns the exit
  // code. Throws nf::Error for start-up failures (config, devices, sockets).
  int run();

  nlohmann::json hello(SocketKind k) override;
  void command(const Request& r) override;

  // Opaque here; defined in daemon_impl.h for the files that implement the daemon.
  struct Impl;

 private:
  std::unique_ptr<Impl> d_;
};

}  // namespace nf::rt
