#pragma once
// The socket server (docs/protocol.md): two Unix stream listening sockets (data, control),
// non-blocking clients, NDJSON framing with a line limit, per-client bounded output
// queues (a client that stops reading loses its oldest messages, counted and told), and
// dispatch of well-formed requests to the daemon. Runs on the main thread's EventLoop.
#include <sys/socket.h>

#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <string>

#include <nlohmann/json.hpp>

#include "daemon/runtime/config.h"
#include "daemon/runtime/event_loop.h"
#include "daemon/runtime/request_parse.h"

namespace nf::rt {

inline constexpr int kProtocolVersion = 1;

enum class SocketKind : uint8_t { data, control };
const char* to_string(SocketKind k);

enum class Topic : uint8_t { predictions, status, frames };  // frames: JPEG previews (`nailforce view`)

using Line = std::shared_ptr<const std::string>;  // one message, '\n'-terminated
Line make_line(const nlohmann::json& j);

struct Request {
  uint64_t client = 0;      // server-assigned client id (for a later reply)
  SocketKind socket{};
  nlohmann::json id;        // the request's id (null when absent)
  std::string cmd;
  nlohmann::json body;      // the whole request object
  ucred cred{};             // peer credentials (SO_PEERCRED)
};

class Server {
 public:
  struct Delegate {
    virtual ~Delegate() = default;
    virtual nlohmann::json hello(SocketKind k) = 0;
    // A well-formed request the server does not answer itself. Reply with reply()/error(),
    // now or later (the client may be gone by then: the reply is then discarded).
    virtual void command(const Request& r) = 0;
  };

  Server(EventLoop& loop, const ServerConfig& cfg, Delegate& delegate);
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  // Takes the listening sockets systemd passed (LISTEN_FDS, names "data" / "control"),
  // creates whichever was not passed. Throws nf::Error naming the path and cause, or a
  // passed socket that is not a listening Unix stream socket.
  void listen();
  void close_all();

  void reply(uint64_t client, const nlohmann::json& id, const std::string& cmd, nlohmann::json result);
  void error(uint64_t client, const nlohmann::json& id, const std::string& code, const std::string& message);
  // To every client subscribed to `topic`.
  void broadcast(Topic topic, const Line& line);

  // SIGHUP reload: applies to every client from its next message / line / connection.
  // A lower max_clients does not disconnect anyone already connected.
  void set_limits(int client_queue, int max_line_bytes, int max_clients) {
    cfg_.client_queue = client_queue, cfg_.max_line_bytes = max_line_bytes, cfg_.max_clients = max_clients;
  }

  size_t clients(SocketKind k) const;
  size_t subscribers(Topic t) const;
  uint64_t dropped_total() const { return dropped_total_; }
  std::string data_path() const;
  std::string control_path() const;
  bool socket_activated() const { return activated_; }

 private:
  struct Client {
    uint64_t id = 0;
    int fd = -1;
    SocketKind kind{};
    ucred cred{};
    LineSplitter splitter;    // request lines (request_parse.h)
    struct Queued {
      Line line;
      uint64_t told = 0;      // a "dropped" notice: the count it carries
    };
    std::deque<Queued> out;
    size_t out_off = 0;       // bytes of out.front() already sent
    bool want_out = false;
    uint64_t dropped = 0, dropped_untold = 0;
    bool sub_predictions = false, sub_status = false;
    bool sub_frames = false;  // only when named: {"topics":["frames"]}
  };
  void accept_on(int listen_fd, SocketKind kind);
  void on_client(uint64_t id, uint32_t events);
  void handle_line(Client& c, std::string_view line);
  void enqueue(Client& c, const Line& line);
  void flush(Client& c);
  void queue_notice(Client& c);
  void drop(uint64_t id, const char* why);
  void send_error(Client& c, const nlohmann::json& id, const std::string& code, const std::string& message);
  int make_listener(const SocketConfig& s, SocketKind kind);

  EventLoop& loop_;
  ServerConfig cfg_;
  Delegate& delegate_;
  int data_fd_ = -1, control_fd_ = -1;
  bool activated_ = false;
  bool own_data_ = false, own_control_ = false;  // we created (and unlink) the socket file
  uint64_t next_id_ = 1;
  std::map<uint64_t, std::unique_ptr<Client>> clients_;
  uint64_t dropped_total_ = 0;
};

}  // namespace nf::rt
