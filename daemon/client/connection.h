#pragma once
// The one client of nailforced's sockets (docs/protocol.md): NDJSON over a Unix stream
// socket, the hello and its protocol check, requests matched to replies by id. The CLI's
// daemon subcommands, `nailforce calibrate`, the atlas commands and `nailforce view` all
// connect through it, so a refused or missing daemon reads the same everywhere.
// Exit codes carried by Failure (docs/cli.md): 1 the daemon refused or the command
// failed; 4 not running; 5 access denied.
#include <string>

#include <nlohmann/json.hpp>

namespace nf::client {

constexpr int kExitFailed = 1;
constexpr int kExitNotRunning = 4;
constexpr int kExitDenied = 5;

struct Failure {
  int rc;
  std::string message;
};

// $NAILFORCE_RUNTIME_DIR, else systemd's $RUNTIME_DIRECTORY (its first entry), else
// /run/nailforce.
std::string default_runtime_dir();

// A connected, blocking, close-on-exec socket to PATH, or throws Failure: kExitNotRunning
// when nothing listens there, kExitDenied when the file's mode refuses us.
int connect_unix(const std::string& path);

class Connection {
 public:
  // Connects and reads the hello (within 10 s); throws Failure when the daemon refuses us
  // (its own group check answers not_permitted), sends no hello, or speaks another protocol.
  explicit Connection(const std::string& path);
  ~Connection();
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;

  const nlohmann::json& hello() const { return hello_; }
  void send(const nlohmann::json& j);
  // The next message; timeout_ms < 0 waits forever.
  nlohmann::json next(int timeout_ms);
  // Sends one request and returns its reply (an error reply becomes Failure, its code kept
  // in last_error_code()); messages that are not its reply are skipped.
  nlohmann::json request(nlohmann::json req, int timeout_ms = 15000);
  const std::string& last_error_code() const { return last_error_code_; }

 private:
  std::string path_;
  int fd_ = -1;
  std::string buf_;
  nlohmann::json hello_;
  int id_ = 0;
  std::string last_error_code_;
};

}  // namespace nf::client
