#include "drivers/force/netft_sensor.h"

#include <cstring>

#include <arpa/inet.h>
#include <sys/socket.h>

#include "drivers/force/posix_io.h"
#include "common/error.h"

namespace nf::force {

NetFtSettings parse_netft_settings(const toml::table& t, const std::string& prefix) {
  Settings s(t, prefix);
  NetFtSettings n;
  n.common = read_common(s, 500, 1, 7000);
  n.address = s.string("address", n.address);
  in_addr a{};
  if (inet_pton(AF_INET, n.address.c_str(), &a) != 1) s.refuse("address", "an IPv4 address such as \"192.168.1.1\"");
  n.port = static_cast<uint16_t>(s.integer("port", netft::kPort, 1, 65535));
  n.local_port = static_cast<uint16_t>(s.integer("local_port", 0, 0, 65535));
  n.counts_from_device = s.boolean("counts_from_device", false);
  n.http_port = static_cast<uint16_t>(s.integer("http_port", 80, 1, 65535));
  if (n.counts_from_device) {
    if (s.has("counts_per_force")) s.refuse("counts_per_force", "no value when counts_from_device = true");
    if (s.has("counts_per_torque")) s.refuse("counts_per_torque", "no value when counts_from_device = true");
  } else {
    n.scaling.counts_per_force = s.required_number("counts_per_force", 1, 1e9);
    n.scaling.counts_per_torque = s.required_number("counts_per_torque", 1, 1e9);
  }
  n.start_retries = static_cast<int>(s.integer("start_retries", 5, 1, 100));
  n.start_timeout_ns = s.integer("start_timeout_ms", 100, 1, 10000) * 1'000'000;
  n.hardware_tare = s.choice("tare", "software", {"software", "hardware"}) == "hardware";
  n.fault_mask = static_cast<uint32_t>(s.integer("fault_mask", 0xffffffff, 0, 0xffffffff));
  s.finish();
  return n;
}

NetFtSensor::NetFtSensor(const NetFtSettings& s)
    : SensorBase(SensorInfo{"netft", s.address + ":" + std::to_string(s.port), 0, s.hardware_tare},
                 s.common),
      s_(s) {
  peer_.sin_family = AF_INET;
  peer_.sin_port = htons(s.port);
  inet_pton(AF_INET, s.address.c_str(), &peer_.sin_addr);
}

NetFtSensor::~NetFtSensor() { stop(); }

netft::Scaling NetFtSensor::fetch_scaling() const {
  const std::string where = "Net F/T " + s_.address + ":" + std::to_string(s_.http_port) + "/netftapi2.xml";
  UniqueFd fd(socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0));
  if (fd.get() < 0) throw Error(where + ": socket: " + errno_text(errno));
  sockaddr_in a = peer_;
  a.sin_port = htons(s_.http_port);
  const int64_t deadline = monotonic_now_ns() + 2'000'000'000;
  if (connect(fd.get(), reinterpret_cast<const sockaddr*>(&a), sizeof a) < 0 && errno != EINPROGRESS)
    throw Error(where + ": connect: " + errno_text(errno));
  if (!(wait_fd(fd.get(), POLLOUT, deadline) & POLLOUT)) throw Error(where + ": connect timed out");
  int err = 0;
  socklen_t len = sizeof err;
  getsockopt(fd.get(), SOL_SOCKET, SO_ERROR, &err, &len);
  if (err) throw Error(where + ": connect: " + errno_text(err));
  const std::string req = "GET /netftapi2.xml HTTP/1.0\r\nHost: " + s_.address + "\r\n\r\n";
  if (send(fd.get(), req.data(), req.size(), MSG_NOSIGNAL) != static_cast<ssize_t>(req.size()))
    throw Error(where + ": send: " + errno_text(errno));
  std::string body;
  char buf[4096];
  for (;;) {
    if (!(wait_fd(fd.get(), POLLIN, deadline) & (POLLIN | POLLHUP))) throw Error(where + ": no answer in 2 s");
    const ssize_t n = recv(fd.get(), buf, sizeof buf, 0);
    if (n < 0 && (errno == EAGAIN || errno == EINTR)) continue;
    if (n < 0) throw Error(where + ": recv: " + errno_text(errno));
    if (n == 0) break;
    body.append(buf, static_cast<size_t>(n));
    if (body.size() > (1u << 20)) throw Error(where + ": answer larger than 1 MiB");
  }
  const size_t head_end = body.find("\r\n\r\n");
  if (body.compare(0, 9, "HTTP/1.0 ") != 0 && body.compare(0, 9, "HTTP/1.1 ") != 0)
    throw Error(where + ": not an HTTP answer");
  if (body.compare(9, 3, "200") != 0) throw Error(where + ": HTTP status " + body.substr(9, 3));
  if (head_end == std::string::npos) throw Error(where + ": truncated HTTP answer");
  try {
    return netft::parse_netftapi2_xml(std::string_view(body).substr(head_end + 4));
  } catch (const Error& e) {
    throw Error(where + ": " + e.what());
  }
}

bool NetFtSensor::send_command(netft::Command c, uint32_t count) noexcept {
  const auto b = netft::encode_request({netft::kRequestHeader, c, count});
  return ::send(fd_, b.data(), b.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(b.size());
}

void NetFtSensor::start() {
  stop();
  const std::string where = "Net F/T " + info_.device;
  if (s_.counts_from_device) s_.scaling = fetch_scaling();

  UniqueFd fd(socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0));
  if (fd.get() < 0) throw Error(where + ": socket: " + errno_text(errno));
  const int one = 1;
  if (setsockopt(fd.get(), SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one) < 0)
    throw Error(where + ": SO_TIMESTAMPNS: " + errno_text(errno));
  const int rcvbuf = 1 << 20;  // ~29000 records: seconds of slack at 7 kHz
  setsockopt(fd.get(), SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
  if (s_.local_port != 0) {
    sockaddr_in local{};
    local.sin_family = AF_INET;
    local.sin_port = htons(s_.local_port);
    if (bind(fd.get(), reinterpret_cast<const sockaddr*>(&local), sizeof local) < 0)
      throw Error(where + ": bind to local port " + std::to_string(s_.local_port) + ": " + errno_text(errno));
  }
  // Connected: only datagrams from the device are received, and sends need no address.
  if (connect(fd.get(), reinterpret_cast<const sockaddr*>(&peer_), sizeof peer_) < 0)
    throw Error(where + ": connect: " + errno_text(errno));
  fd_ = fd.release();

  start_attempts_ = 0;
  for (int attempt = 0; attempt < s_.start_retries; ++attempt) {
    ++start_attempts_;
    if (!send_command(netft::Command::start_realtime)) {
      const int e = errno;
      stop();
      throw Error(where + ": sending the start request: " + errno_text(e));
    }
    const int64_t until = monotonic_now_ns() + s_.start_timeout_ns;
    for (;;) {
      netft::Record rec;
      int64_t t = 0;
      bool kernel = false;
      const int r = receive(rec, t, kernel);
      if (r == 1) {
        begin(t);
        accept_sequence(rec.rdt_sequence);
        pending_ = rec;
        pending_t_ns_ = t;
        pending_kernel_ = kernel;
        return;
      }
      if (monotonic_now_ns() >= until) break;
      wait_fd(fd_, POLLIN, until);
    }
  }
  stop();
  throw Error(where + ": no RDT record after " + std::to_string(s_.start_retries) +
              " start requests (" + std::to_string(s_.start_timeout_ns / 1'000'000) +
              " ms each); check the address, cabling and that RDT is enabled");
}

void NetFtSensor::stop() noexcept {
  if (fd_ < 0) return;
  send_command(netft::Command::stop);
  ::close(fd_);
  fd_ = -1;
  pending_.reset();
}

bool NetFtSensor::tare_in_device() noexcept {
  if (!s_.hardware_tare) return false;
  send_command(netft::Command::set_software_bias);
  return true;
}

int NetFtSensor::receive(netft::Record& rec, int64_t& t_ns, bool& kernel) noexcept {
  for (;;) {
    uint8_t buf[netft::kRecordSize + 1];  // one more: longer datagrams are refused, not truncated
    Received r;
    const RecvStatus st = recv_stamped(fd_, buf, sizeof buf, r);
    if (st == RecvStatus::again) return 0;
    if (st == RecvStatus::error) {
      count_io_error();  // e.g. ECONNREFUSED: nothing listens at the device address
      return -1;
    }
    const auto d = netft::decode_record(buf, r.size);
    if (!d || r.truncated) {
      count_bad_frame();
      continue;
    }
    rec = *d;
    kernel = r.has_kernel_stamp;
    t_ns = kernel ? stamps_.map(r.kernel_real_ns, r.mono_ns) : r.mono_ns;
    return 1;
  }
}

ReadStatus NetFtSensor::read(int64_t deadline_ns, Reading& out) noexcept {
  if (fd_ < 0) return ReadStatus::stopped;
  if (pending_) {
    const netft::Record rec = *pending_;
    pending_.reset();
    return emit(out, netft::to_wrench(rec, s_.scaling), pending_t_ns_, rec.rdt_sequence, rec.status,
                (rec.status & s_.fault_mask) != 0, pending_kernel_);
  }
  for (;;) {
    netft::Record rec;
    int64_t t = 0;
    bool kernel = false;
    const int r = receive(rec, t, kernel);
    if (r == 1) {
      if (!accept_sequence(rec.rdt_sequence)) continue;  // late or duplicate: discarded
      return emit(out, netft::to_wrench(rec, s_.scaling), t, rec.rdt_sequence, rec.status,
                  (rec.status & s_.fault_mask) != 0, kernel);
    }
    const int64_t until = wait_until(deadline_ns);
    const int64_t now = monotonic_now_ns();
    if (now >= until) return idle(now);
    wait_fd(fd_, POLLIN, until);
  }
}

}  // namespace nf::force
