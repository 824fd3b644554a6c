#pragma once
// `nailforce view` (docs/view.md): the technician's live view, a local web page served by
// this process from nailforced's data socket (daemon/view/view_server.h).
//
// Exit codes: 0 stopped (SIGINT/SIGTERM); 1 cannot listen; 2 usage, or a non-loopback
// --listen without --allow-remote.
#include <memory>

#include <CLI/CLI.hpp>

namespace nf::cli {

class ViewCommand {
 public:
  explicit ViewCommand(CLI::App& app);
  ~ViewCommand();
  // After app.parse(): true when `view` was chosen; rc is its exit code.
  bool dispatch(int& rc);

 private:
  struct Impl;
  std::unique_ptr<Impl> d_;
};

}  // namespace nf::cli
