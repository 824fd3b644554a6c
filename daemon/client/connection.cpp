#include "daemon/client/connection.h"

#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>

namespace nf::client {

std::string default_runtime_dir() {
  for (const char* v : {"NAILFORCE_RUNTIME_DIR", "RUNTIME_DIRECTORY"}) {
    const char* e = std::getenv(v);
    if (e && *e) {
      std::string s(e);
      return s.substr(0, s.find(':'));
    }
  }
  return "/run/nailforce";
}

int connect_unix(const std::string& path) {
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  if (path.size() >= sizeof a.sun_path) throw Failure{kExitFailed, path + ": socket path too long"};
  std::memcpy(a.sun_path, path.c_str(), path.size() + 1);
  const int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) throw Failure{kExitFailed, std::string("socket: ") + std::strerror(errno)};
  if (connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) < 0) {
    const int e = errno;
    ::close(fd);
    if (e == ENOENT || e == ECONNREFUSED)
      throw Failure{kExitNotRunning, "nailforced is not running (nothing listening at " + path +
                                         "; start it with `systemctl start nailforced`, or pass --runtime-dir)"};
    if (e == EACCES || e == EPERM)
      throw Failure{kExitDenied, "access denied to " + path +
                                     " (the socket's group grants access: ask an administrator to add you to it)"};
    throw Failure{kExitFailed, path + ": " + std::strerror(e)};
  }
  return fd;
}

Connection::Connection(const std::string& path) : path_(path), fd_(connect_unix(path)) {
  try {
    hello_ = next(10000);
  } catch (...) {
    ::close(fd_);
    throw;
  }
  auto refuse = [this](int rc, std::string message) {
    ::close(fd_);
    throw Failure{rc, std::move(message)};
  };
  // The daemon's own group check (server.control_group) answers a refused peer with one
  // not_permitted line instead of the hello.
  if (hello_.value("type", "") == "error" && hello_.value("code", "") == "not_permitted")
    refuse(kExitDenied, "access denied to " + path + ": " + hello_.value("message", ""));
  if (hello_.value("type", "") != "hello")
    refuse(kExitFailed, path + ": expected a hello message, got " + hello_.dump());
  if (hello_.value("protocol", 0) != 1)
    refuse(kExitFailed, path + ": protocol " + hello_["protocol"].dump() + ", this nailforce speaks 1");
}

Connection::~Connection() { ::close(fd_); }

void Connection::send(const nlohmann::json& j) {
  const std::string s = j.dump() + "\n";
  size_t off = 0;
  while (off < s.size()) {
    const ssize_t n = ::send(fd_, s.data() + off, s.size() - off, MSG_NOSIGNAL);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) throw Failure{kExitFailed, path_ + ": connection lost"};
    off += size_t(n);
  }
}

nlohmann::json Connection::next(int timeout_ms) {
  for (;;) {
    const auto nl = buf_.find('\n');
    if (nl != std::string::npos) {
      std::string line = buf_.substr(0, nl);
      buf_.erase(0, nl + 1);
      auto j = nlohmann::json::parse(line, nullptr, false);
      if (j.is_discarded()) throw Failure{kExitFailed, path_ + ": daemon sent a line that is not JSON"};
      return j;
    }
    pollfd p{fd_, POLLIN, 0};
    const int r = poll(&p, 1, timeout_ms);
    if (r == 0)
      throw Failure{kExitFailed, path_ + ": no answer from nailforced within " + std::to_string(timeout_ms / 1000) + " s"};
    if (r < 0 && errno == EINTR) continue;
    char b[65536];
    const ssize_t n = recv(fd_, b, sizeof b, 0);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) throw Failure{kExitFailed, path_ + ": nailforced closed the connection"};
    buf_.append(b, size_t(n));
  }
}

nlohmann::json Connection::request(nlohmann::json req, int timeout_ms) {
  req["id"] = ++id_;
  send(req);
  for (;;) {
    nlohmann::json m = next(timeout_ms);
    const std::string type = m.value("type", "");
    if ((type == "reply" || type == "error") && m.contains("id") && m["id"] == id_) {
      if (type == "error") {
        last_error_code_ = m.value("code", "");
        throw Failure{kExitFailed, "nailforced refused " + req.value("cmd", "") + ": " + m.value("message", "") +
                                       " (" + m.value("code", "") + ")"};
      }
      return m;
    }
  }
}

}  // namespace nf::client
