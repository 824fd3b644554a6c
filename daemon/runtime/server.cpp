#include "daemon/runtime/server.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <systemd/sd-daemon.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "daemon/runtime/log.h"
#include "daemon/runtime/request_parse.h"
#include "common/error.h"

namespace nf::rt {

const char* to_string(SocketKind k) { return k == SocketKind::data ? "data" : "control"; }

Line make_line(const nlohmann::json& j) {
  // Invalid UTF-8 (it can only come from a path or a client) is replaced, never thrown.
  auto s = std::make_shared<std::string>(j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace));
  s->push_back('\n');
  return s;
}

Server::Server(EventLoop& loop, const ServerConfig& cfg, Delegate& delegate)
    : loop_(loop), cfg_(cfg), delegate_(delegate) {}

Server::~Server() { close_all(); }

std::string Server::data_path() const { return (cfg_.runtime_dir / cfg_.data.name).string(); }
std::string Server::control_path() const { return (cfg_.runtime_dir / cfg_.control.name).string(); }

int Server::make_listener(const SocketConfig& s, SocketKind kind) {
  const std::string path = (cfg_.runtime_dir / s.name).string();
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  if (path.size() >= sizeof addr.sun_path) throw Error(path + ": socket path too long");
  std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
  const int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  if (fd < 0) throw Error(path + ": socket: " + std::strerror(errno));
  struct stat st{};
  if (lstat(path.c_str(), &st) == 0) {
    if (!S_ISSOCK(st.st_mode)) {
      ::close(fd);
      throw Error(path + ": exists and is not a socket");
    }
    // A live daemon answers; a stale socket file from a crash does not.
    const int probe = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    const bool live = probe >= 0 && connect(probe, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
    if (probe >= 0) ::close(probe);
    if (live) {
      ::close(fd);
      throw Error(path + ": another nailforced is already listening here");
    }
    unlink(path.c_str());
  }
  // Bind with a restrictive umask so the socket is never briefly wider than its mode.
  const mode_t old = umask(0177);
  const int b = bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr);
  umask(old);
  if (b < 0) {
    const int e = errno;
    ::close(fd);
    throw Error(path + ": bind: " + std::strerror(e));
  }
  if (s.gid != gid_t(-1) && chown(path.c_str(), uid_t(-1), s.gid) < 0) {
    const int e = errno;
    ::close(fd);
    throw Error(path + ": chown to group '" + s.group + "': " + std::strerror(e));
  }
  if (chmod(path.c_str(), s.mode) < 0) {
    const int e = errno;
    ::close(fd);
    throw Error(path + ": chmod: " + std::strerror(e));
  }
  if (::listen(fd, 128) < 0) {
    const int e = errno;
    ::close(fd);
    throw Error(path + ": listen: " + std::strerror(e));
  }
  NF_LOG_INFO("server: %s socket %s (mode %04o%s%s)", to_string(kind), path.c_str(), unsigned(s.mode),
              s.group.empty() ? "" : ", group ", s.group.c_str());
  return fd;
}

namespace {
// The path a listening Unix socket is bound to, for log lines ("?" when unnamed).
std::string bound_path(int fd) {
  sockaddr_un a{};
  socklen_t len = sizeof a;
  if (getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) < 0 || len <= sizeof(sa_family_t) || a.sun_path[0] == 0)
    return "?";
  return std::string(a.sun_path, strnlen(a.sun_path, sizeof a.sun_path));
}
}  // namespace

void Server::listen() {
  // systemd socket activation (systemd/nailforced-*.socket): sockets named "data" and
  // "control" (FileDescriptorName=). sd_listen_fds_with_names() checks LISTEN_PID and
  // unsets the variables, so a child process never inherits them.
  char** names = nullptr;
  const int n = sd_listen_fds_with_names(1, &names);
  if (n < 0) NF_LOG_WARN("server: socket activation: %s (LISTEN_FDS ignored)", std::strerror(-n));
  std::string refused;
  for (int i = 0; i < n; ++i) {
    const int fd = SD_LISTEN_FDS_START + i;
    const std::string name = names && names[i] ? names[i] : "";
    int* slot = name == "data" ? &data_fd_ : name == "control" ? &control_fd_ : nullptr;
    if (slot == nullptr) {
      NF_LOG_WARN("server: closing passed socket %d named '%s' (expected names data, control: "
                  "FileDescriptorName= in the .socket unit)", fd, name.c_str());
      ::close(fd);
      continue;
    }
    if (*slot >= 0) {
      NF_LOG_WARN("server: closing a second passed socket named '%s' (fd %d)", name.c_str(), fd);
      ::close(fd);
      continue;
    }
    if (sd_is_socket_unix(fd, SOCK_STREAM, 1, nullptr, 0) <= 0) {
      refused += (refused.empty() ? "" : "; ") + std::string("passed socket '") + name + "' (fd " +
                 std::to_string(fd) + ") is not a listening Unix stream socket (ListenStream=/path)";
      ::close(fd);
      continue;
    }
    fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK);
    fcntl(fd, F_SETFD, fcntl(fd, F_GETFD) | FD_CLOEXEC);
    *slot = fd;
    NF_LOG_INFO("server: %s socket %s from systemd (fd %d)", name.c_str(), bound_path(fd).c_str(), fd);
  }
  if (names) {
    for (int i = 0; i < n; ++i) free(names[i]);
    free(names);
  }
  if (!refused.empty()) throw Error(refused);
  activated_ = data_fd_ >= 0 || control_fd_ >= 0;
  std::error_code ec;
  if (data_fd_ < 0 || control_fd_ < 0) {
    std::filesystem::create_directories(cfg_.runtime_dir, ec);
    if (ec) throw Error(cfg_.runtime_dir.string() + ": cannot create runtime directory: " + ec.message());
  }
  if (data_fd_ < 0) data_fd_ = make_listener(cfg_.data, SocketKind::data), own_data_ = true;
  if (control_fd_ < 0) control_fd_ = make_listener(cfg_.control, SocketKind::control), own_control_ = true;
  loop_.add(data_fd_, EPOLLIN, [this](uint32_t) { accept_on(data_fd_, SocketKind::data); });
  loop_.add(control_fd_, EPOLLIN, [this](uint32_t) { accept_on(control_fd_, SocketKind::control); });
}

void Server::close_all() {
  std::vector<uint64_t> ids;
  for (auto& [id, c] : clients_) ids.push_back(id);
  for (uint64_t id : ids) drop(id, nullptr);
  for (int* fd : {&data_fd_, &control_fd_}) {
    if (*fd >= 0) {
      loop_.remove(*fd);
      ::close(*fd);
      *fd = -1;
    }
  }
  // Sockets systemd passed stay in place (systemd keeps listening on them).
  if (own_data_) unlink(data_path().c_str());
  if (own_control_) unlink(control_path().c_str());
  own_data_ = own_control_ = false;
}

size_t Server::clients(SocketKind k) const {
  size_t n = 0;
  for (const auto& [id, c] : clients_) n += c->kind == k;
  return n;
}

size_t Server::subscribers(Topic t) const {
  size_t n = 0;
  for (const auto& [id, c] : clients_)
    n += t == Topic::predictions ? c->sub_predictions : t == Topic::frames ? c->sub_frames : c->sub_status;
  return n;
}

namespace {
// Defence in depth behind the socket file's mode: with server.control_group set, a control
// client must be root, the daemon's own user, or have that group (primary or supplementary,
// as the kernel saw them at connect: SO_PEERCRED, SO_PEERGROUPS).
bool in_group(int fd, const ucred& cred, gid_t gid) {
  if (cred.uid == 0 || cred.uid == geteuid() || cred.gid == gid) return true;
  gid_t groups[256];
  socklen_t len = sizeof groups;
  if (getsockopt(fd, SOL_SOCKET, SO_PEERGROUPS, groups, &len) < 0) return false;  // ERANGE: > 256 groups
  for (size_t i = 0; i < len / sizeof(gid_t); ++i)
    if (groups[i] == gid) return true;
  return false;
}
}  // namespace

void Server::accept_on(int listen_fd, SocketKind kind) {
  for (;;) {
    const int fd = accept4(listen_fd, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) {
      if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)
        log_limited("accept", Level::warning, "server: accept on %s socket: %s", to_string(kind), std::strerror(errno));
      return;
    }
    ucred cred{};
    socklen_t len = sizeof cred;
    getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len);
    if (kind == SocketKind::control && cfg_.control.gid != gid_t(-1) && !in_group(fd, cred, cfg_.control.gid)) {
      const Line l = make_line({{"type", "error"}, {"id", nullptr}, {"code", "not_permitted"},
                                {"message", "the control socket is for members of group '" + cfg_.control.group + "'"}});
      ssize_t w = send(fd, l->data(), l->size(), MSG_NOSIGNAL | MSG_DONTWAIT);
      (void)w;
      ::close(fd);
      log_limited("not_in_group", Level::warning, "server: refused a control client (pid %d uid %u gid %u): not in group '%s'",
                  int(cred.pid), unsigned(cred.uid), unsigned(cred.gid), cfg_.control.group.c_str());
      continue;
    }
    if (clients(kind) >= size_t(cfg_.max_clients)) {
      const Line l = make_line({{"type", "error"}, {"id", nullptr}, {"code", "too_many_clients"},
                                {"message", "this socket serves at most " + std::to_string(cfg_.max_clients) + " clients"}});
      ssize_t w = send(fd, l->data(), l->size(), MSG_NOSIGNAL | MSG_DONTWAIT);
      (void)w;
      ::close(fd);
      log_limited("too_many", Level::warning, "server: refused a %s client (pid %d uid %u): %d clients connected",
                  to_string(kind), int(cred.pid), unsigned(cred.uid), cfg_.max_clients);
      continue;
    }
    // A small kernel send buffer: what a slow client has not read waits in our bounded
    // queue (oldest dropped, counted, told), not in the kernel where it would only age.
    const int sndbuf = 32768;
    setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &sndbuf, sizeof sndbuf);
    auto c = std::make_unique<Client>();
    c->id = next_id_++;
    c->fd = fd;
    c->kind = kind;
    c->cred = cred;
    const uint64_t id = c->id;
    Client& ref = *c;
    clients_[id] = std::move(c);
    loop_.add(fd, EPOLLIN | EPOLLRDHUP, [this, id](uint32_t ev) { on_client(id, ev); });
    if (kind == SocketKind::control)
      NF_LOG_INFO("server: control client %llu connected (pid %d uid %u gid %u)", (unsigned long long)id,
                  int(cred.pid), unsigned(cred.uid), unsigned(cred.gid));
    else
      NF_LOG_DEBUG("server: data client %llu connected (pid %d uid %u)", (unsigned long long)id, int(cred.pid),
                   unsigned(cred.uid));
    nlohmann::json h = delegate_.hello(kind);
    h["type"] = "hello";
    h["protocol"] = kProtocolVersion;
    h["socket"] = to_string(kind);
    h["client"] = id;
    h["max_line_bytes"] = cfg_.max_line_bytes;
    h["queue_messages"] = cfg_.client_queue;
    enqueue(ref, make_line(h));
  }
}

void Server::drop(uint64_t id, const char* why) {
  auto it = clients_.find(id);
  if (it == clients_.end()) return;
  Client& c = *it->second;
  if (why && c.kind == SocketKind::control)
    NF_LOG_INFO("server: control client %llu (pid %d) disconnected: %s", (unsigned long long)id, int(c.cred.pid), why);
  loop_.remove(c.fd);
  ::close(c.fd);
  clients_.erase(it);
}

void Server::on_client(uint64_t id, uint32_t events) {
  auto it = clients_.find(id);
  if (it == clients_.end()) return;
  Client& c = *it->second;
  if (events & EPOLLOUT) {
    flush(c);
    if (clients_.find(id) == clients_.end()) return;
  }
  if (events & (EPOLLIN | EPOLLRDHUP | EPOLLHUP | EPOLLERR)) {
    char buf[16384];
    // At most 64 KiB per wakeup, so one chatty client cannot starve the others.
    for (int round = 0; round < 4; ++round) {
      const ssize_t n = recv(c.fd, buf, sizeof buf, MSG_DONTWAIT);
      if (n == 0) return drop(id, "end of stream");
      if (n < 0) {
        if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) break;
        return drop(id, std::strerror(errno));
      }
      const size_t max_line = size_t(cfg_.max_line_bytes);
      const bool alive = c.splitter.feed(std::string_view(buf, size_t(n)), max_line,
                                         [&](LineSplitter::Event e, std::string_view line) {
        if (e == LineSplitter::Event::line) {
          handle_line(c, line);
        } else {
          send_error(c, nullptr, "oversize", oversize_message(e, max_line));
        }
        return clients_.find(id) != clients_.end();
      });
      if (!alive) return;
    }
  }
}

void Server::send_error(Client& c, const nlohmann::json& id, const std::string& code, const std::string& message) {
  enqueue(c, make_line({{"type", "error"}, {"id", id}, {"code", code}, {"message", message}}));
}

void Server::handle_line(Client& c, std::string_view line) {
  ParsedRequest p = parse_request(line);
  if (p.kind == ParsedRequest::Kind::blank) return;  // blank lines are ignored
  if (p.kind == ParsedRequest::Kind::error) return send_error(c, p.id, p.code, p.message);
  const nlohmann::json& id = p.id;
  const std::string& cmd = p.cmd;
  if (cmd == "subscribe" || cmd == "unsubscribe") {
    const bool on = cmd == "subscribe";
    // "frames" (JPEG previews for `nailforce view`) is only ever named, never a default.
    const ParsedTopics t = parse_topics(p.body);
    if (!t.ok) return send_error(c, id, "invalid_value", t.message);
    if (t.predictions) c.sub_predictions = on;
    if (t.status) c.sub_status = on;
    if (t.frames) c.sub_frames = on;
    return enqueue(c, make_line({{"type", "reply"}, {"id", id}, {"cmd", cmd}, {"ok", true},
                                 {"predictions", c.sub_predictions}, {"status", c.sub_status},
                                 {"frames", c.sub_frames}}));
  }
  if (cmd == "ping") return enqueue(c, make_line({{"type", "reply"}, {"id", id}, {"cmd", cmd}, {"ok", true}}));
  Request r;
  r.client = c.id;
  r.socket = c.kind;
  r.id = id;
  r.cmd = cmd;
  r.body = std::move(p.body);
  r.cred = c.cred;
  delegate_.command(r);
}

void Server::reply(uint64_t client, const nlohmann::json& id, const std::string& cmd, nlohmann::json result) {
  auto it = clients_.find(client);
  if (it == clients_.end()) return;
  result["type"] = "reply";
  result["id"] = id;
  result["cmd"] = cmd;
  result["ok"] = true;
  enqueue(*it->second, make_line(result));
}

void Server::error(uint64_t client, const nlohmann::json& id, const std::string& code, const std::string& message) {
  auto it = clients_.find(client);
  if (it == clients_.end()) return;
  send_error(*it->second, id, code, message);
}

void Server::broadcast(Topic topic, const Line& line) {
  std::vector<uint64_t> ids;
  for (auto& [id, c] : clients_)
    if (topic == Topic::predictions ? c->sub_predictions : topic == Topic::frames ? c->sub_frames : c->sub_status)
      ids.push_back(id);
  for (uint64_t id : ids) {
    auto it = clients_.find(id);
    if (it != clients_.end()) enqueue(*it->second, line);
  }
}

void Server::enqueue(Client& c, const Line& line) {
  const size_t limit = size_t(cfg_.client_queue);
  // Drop the oldest messages not already partly sent (more than one only after a reload
  // lowered client_queue).
  const size_t victim = c.out_off > 0 ? 1 : 0;
  while (c.out.size() >= limit && victim < c.out.size()) {
    const auto it = c.out.begin() + std::ptrdiff_t(victim);
    if (it->told > 0) {
      c.dropped_untold += it->told;  // a notice is not lost: its count goes into the next one
    } else {
      ++c.dropped, ++c.dropped_untold, ++dropped_total_;
    }
    c.out.erase(it);
  }
  if (c.dropped_untold > 0 && c.out.size() < limit / 2) queue_notice(c);
  c.out.push_back({line, 0});
  if (!c.want_out) flush(c);
}

void Server::queue_notice(Client& c) {
  c.out.push_back({make_line({{"type", "dropped"}, {"count", c.dropped_untold}, {"total", c.dropped}}), c.dropped_untold});
  c.dropped_untold = 0;
}

void Server::flush(Client& c) {
  while (!c.out.empty()) {
    const std::string& s = *c.out.front().line;
    const ssize_t n = send(c.fd, s.data() + c.out_off, s.size() - c.out_off, MSG_NOSIGNAL | MSG_DONTWAIT);
    if (n < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK) break;
      if (errno == EINTR) continue;
      return drop(c.id, std::strerror(errno));
    }
    c.out_off += size_t(n);
    if (c.out_off == s.size()) {
      c.out.pop_front();
      c.out_off = 0;
      if (c.out.empty() && c.dropped_untold > 0) queue_notice(c);
    }
  }
  const bool want = !c.out.empty();
  if (want != c.want_out) {
    c.want_out = want;
    loop_.modify(c.fd, EPOLLIN | EPOLLRDHUP | (want ? EPOLLOUT : 0u));
  }
}

}  // namespace nf::rt
