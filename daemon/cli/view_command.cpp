#include "daemon/cli/view_command.h"

#include <filesystem>
#include <iostream>

#include "daemon/client/connection.h"
#include "daemon/view/view_server.h"

namespace nf::cli {

using client::default_runtime_dir;

struct ViewCommand::Impl {
  CLI::App* cmd = nullptr;
  std::string listen = "127.0.0.1:8470";
  std::string runtime_dir = default_runtime_dir();
  std::string data_socket, control_socket, sessions_dir, chartjs;
  bool allow_remote = false;
  int max_hz = 30;
};

ViewCommand::ViewCommand(CLI::App& app) : d_(std::make_unique<Impl>()) {
  Impl& d = *d_;
  d.cmd = app.add_subcommand("view", "The technician's live view: a local web page (camera, force, status, calibration)");
  d.cmd->add_option("--listen", d.listen, "HOST:PORT to serve on (loopback only unless --allow-remote; port 0: any)")
      ->capture_default_str();
  d.cmd->add_flag("--allow-remote", d.allow_remote, "Serve on a non-loopback address (the page has no login)");
  d.cmd->add_option("--runtime-dir", d.runtime_dir, "nailforced's socket directory")->capture_default_str();
  d.cmd->add_option("--socket", d.data_socket, "The data socket (default RUNTIME_DIR/data.sock)");
  d.cmd->add_option("--control-socket", d.control_socket, "The control socket (default RUNTIME_DIR/control.sock)");
  d.cmd->add_option("--sessions-dir", d.sessions_dir, "Where reports are served from (default: the daemon's)");
  d.cmd->add_option("--chartjs", d.chartjs, "Chart.js file (default Debian's libjs-chart.js)");
  d.cmd->add_option("--max-hz", d.max_hz, "Event-stream writes per second per browser")
      ->check(CLI::Range(1, 30))
      ->capture_default_str();
}

ViewCommand::~ViewCommand() = default;

bool ViewCommand::dispatch(int& rc) {
  Impl& d = *d_;
  if (!*d.cmd) return false;
  view::Options o;
  std::string why;
  if (!view::parse_listen(d.listen, o.host, o.port, why)) {
    std::cerr << "nailforce view: --listen " << d.listen << ": " << why << "\n";
    rc = 2;
    return true;
  }
  const std::filesystem::path rt(d.runtime_dir);
  o.allow_remote = d.allow_remote;
  o.data_socket = d.data_socket.empty() ? (rt / "data.sock").string() : d.data_socket;
  o.control_socket = d.control_socket.empty() ? (rt / "control.sock").string() : d.control_socket;
  o.sessions_dir = d.sessions_dir;
  if (!d.chartjs.empty()) o.chartjs = d.chartjs;
  o.max_hz = d.max_hz;
  rc = view::run(o, std::cout, std::cerr);
  return true;
}

}  // namespace nf::cli
