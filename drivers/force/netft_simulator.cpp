#include "drivers/force/netft_simulator.h"

#include <cmath>
#include <cstring>

#include <arpa/inet.h>
#include <fcntl.h>
#include <sys/socket.h>

#include "common/clock.h"
#include "drivers/force/posix_io.h"
#include "common/error.h"

namespace nf::force {

namespace {

int bind_loopback(int type, uint16_t& port_out) {
  const int fd = socket(AF_INET, type | SOCK_CLOEXEC, 0);
  if (fd < 0) throw Error("Net F/T simulator: socket: " + errno_text(errno));
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  if (bind(fd, reinterpret_cast<const sockaddr*>(&a), sizeof a) < 0) {
    ::close(fd);
    throw Error("Net F/T simulator: bind 127.0.0.1: " + errno_text(errno));
  }
  socklen_t len = sizeof a;
  getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  port_out = ntohs(a.sin_port);
  return fd;
}

}  // namespace

std::array<int32_t, 6> NetFtSimulator::pattern_counts(uint32_t seq) {
  std::array<int32_t, 6> c{};
  for (uint32_t i = 0; i < 6; ++i)
    c[i] = static_cast<int32_t>((uint64_t{seq} * (2 * i + 3) * 7919u) % 2'000'001u) - 1'000'000;
  return c;
}

NetFtSimulator::NetFtSimulator(NetFtSimOptions o) : o_(std::move(o)) {
  if (!o_.counts) o_.counts = pattern_counts;
  fd_ = bind_loopback(SOCK_DGRAM, port_);
  if (o_.serve_xml) {
    http_fd_ = bind_loopback(SOCK_STREAM, http_port_);
    listen(http_fd_, 4);
  }
  if (pipe2(wake_, O_CLOEXEC | O_NONBLOCK) < 0) throw Error("Net F/T simulator: pipe: " + errno_text(errno));
  thread_ = std::thread([this] { run(); });
}

NetFtSimulator::~NetFtSimulator() {
  const char c = 'q';
  [[maybe_unused]] ssize_t r = write(wake_[1], &c, 1);
  thread_.join();
  for (int f : {fd_, http_fd_, wake_[0], wake_[1]})
    if (f >= 0) ::close(f);
}

void NetFtSimulator::send_seq(uint32_t seq) {
  netft::Record r;
  r.rdt_sequence = seq;
  r.ft_sequence = seq * 2;  // the device's internal sample counter runs faster
  auto it = o_.status.find(seq);
  r.status = it == o_.status.end() ? 0 : it->second;
  last_counts_ = o_.counts(seq);
  for (size_t i = 0; i < 6; ++i) r.counts[i] = last_counts_[i] - bias_[i];
  uint8_t b[netft::kRecordSize];
  netft::encode_record(r, b);
  if (o_.send_times) {
    const uint64_t idx = seq - o_.first_sequence;
    if (idx < o_.send_times->size()) (*o_.send_times)[idx] = monotonic_now_ns();
  }
  if (send(fd_, b, sizeof b, MSG_NOSIGNAL) == static_cast<ssize_t>(sizeof b)) records_sent_.fetch_add(1);
}

void NetFtSimulator::handle_request() {
  uint8_t b[64];
  sockaddr_in from{};
  socklen_t len = sizeof from;
  const ssize_t n = recvfrom(fd_, b, sizeof b, MSG_DONTWAIT, reinterpret_cast<sockaddr*>(&from), &len);
  if (n < 0) return;
  const auto req = netft::decode_request(b, static_cast<size_t>(n));
  if (!req) {
    bad_requests_.fetch_add(1);
    return;
  }
  switch (req->command) {
    case netft::Command::start_realtime: {
      const uint64_t k = start_requests_.fetch_add(1) + 1;
      if (static_cast<int64_t>(k) <= o_.ignore_start_requests) return;
      // Reply to whoever asked: connect so send() goes there.
      connect(fd_, reinterpret_cast<const sockaddr*>(&from), len);
      if (!streaming_.load() && !finished_.load()) {
        if (streamed_ == 0) next_seq_ = o_.first_sequence;
        limit_ = req->sample_count;
        stream_base_ = streamed_;
        next_send_ns_ = monotonic_now_ns();
        streaming_.store(true);
      }
      break;
    }
    case netft::Command::stop:
      stop_requests_.fetch_add(1);
      streaming_.store(false);
      break;
    case netft::Command::set_software_bias:
      bias_requests_.fetch_add(1);
      bias_ = last_counts_;
      break;
    default:
      bad_requests_.fetch_add(1);
      break;
  }
}

void NetFtSimulator::handle_http() {
  UniqueFd c(accept4(http_fd_, nullptr, nullptr, SOCK_CLOEXEC));
  if (c.get() < 0) return;
  std::string req;
  char buf[1024];
  const int64_t deadline = monotonic_now_ns() + 1'000'000'000;
  while (req.find("\r\n\r\n") == std::string::npos) {
    if (!(wait_fd(c.get(), POLLIN, deadline) & POLLIN)) return;
    const ssize_t n = recv(c.get(), buf, sizeof buf, 0);
    if (n <= 0) return;
    req.append(buf, static_cast<size_t>(n));
  }
  std::string out;
  if (req.rfind("GET /netftapi2.xml ", 0) == 0) {
    char body[512];
    std::snprintf(body, sizeof body,
                  "<?xml version=\"1.0\"?>\n<netft>\n<cfgcpf>%.0f</cfgcpf>\n<cfgcpt>%.0f</cfgcpt>\n"
                  "<cfgfu>%s</cfgfu>\n<cfgtu>%s</cfgtu>\n<comrdte>1</comrdte>\n</netft>\n",
                  o_.counts_per_force, o_.counts_per_torque, o_.force_unit.c_str(), o_.torque_unit.c_str());
    out = "HTTP/1.0 200 OK\r\nContent-Type: text/xml\r\nContent-Length: " + std::to_string(std::strlen(body)) +
          "\r\n\r\n" + body;
  } else {
    out = "HTTP/1.0 404 Not Found\r\nContent-Length: 0\r\n\r\n";
  }
  [[maybe_unused]] ssize_t w = send(c.get(), out.data(), out.size(), MSG_NOSIGNAL);
}

void NetFtSimulator::run() {
  const int64_t period = static_cast<int64_t>(std::llround(1e9 / o_.rate_hz));
  for (;;) {
    pollfd p[3] = {{wake_[0], POLLIN, 0}, {fd_, POLLIN, 0}, {http_fd_, POLLIN, 0}};
    const nfds_t np = http_fd_ >= 0 ? 3 : 2;
    timespec ts{};
    timespec* tsp = nullptr;
    if (streaming_.load()) {
      const int64_t left = next_send_ns_ - monotonic_now_ns();
      if (left > 0) {
        ts.tv_sec = left / 1'000'000'000;
        ts.tv_nsec = left % 1'000'000'000;
      }
      tsp = &ts;
    }
    ppoll(p, np, tsp, nullptr);
    if (p[0].revents) return;
    if (p[1].revents & POLLIN) handle_request();
    if (np == 3 && (p[2].revents & POLLIN)) handle_http();
    // Send every record that is due (catching up after a late wake-up).
    while (streaming_.load() && monotonic_now_ns() >= next_send_ns_) {
      const uint32_t seq = next_seq_++;
      next_send_ns_ += period;
      ++streamed_;
      if (o_.delay.contains(seq)) {
        held_ = seq;
        holding_ = true;
      } else if (!o_.drop.contains(seq)) {
        send_seq(seq);
        if (holding_) {
          send_seq(held_);
          holding_ = false;
        }
      }
      if ((o_.max_records && streamed_ >= o_.max_records) || (limit_ && streamed_ - stream_base_ >= limit_)) {
        if (holding_) {
          send_seq(held_);
          holding_ = false;
        }
        streaming_.store(false);
        if (o_.max_records && streamed_ >= o_.max_records) finished_.store(true);
      }
    }
  }
}

}  // namespace nf::force
