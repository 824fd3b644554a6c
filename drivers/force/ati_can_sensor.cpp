#include "drivers/force/ati_can_sensor.h"

#include <cstring>

#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/time.h>

#include "drivers/force/posix_io.h"
#include "common/error.h"

namespace nf::force {

double ati_can_max_rate_hz(int bitrate_bps) { return bitrate_bps / 320.0; }

std::optional<ati_can::Calibration> parse_ati_can_calibration(Settings& s) {
  const bool has_matrix = s.has("matrix");
  for (const char* k : {"counts_per_force", "counts_per_torque"})
    if (!has_matrix && s.has(k)) s.refuse(k, "no value unless `matrix` is given too");
  if (!has_matrix) {
    s.integer("force_unit_code", 2, 1, 6);  // accepted (and ignored) for symmetry
    s.integer("torque_unit_code", 3, 1, 6);
    return std::nullopt;
  }
  ati_can::Calibration c;
  const std::vector<double> m = s.numbers("matrix", 36, -1e9, 1e9);
  for (int r = 0; r < 6; ++r)
    for (int k = 0; k < 6; ++k) c.matrix(r, k) = m[static_cast<size_t>(6 * r + k)];
  c.counts_per_force = s.required_number("counts_per_force", 1, 4294967295.0);
  c.counts_per_torque = s.required_number("counts_per_torque", 1, 4294967295.0);
  c.force_unit = static_cast<uint8_t>(s.integer("force_unit_code", 2, 1, 6));
  c.torque_unit = static_cast<uint8_t>(s.integer("torque_unit_code", 3, 1, 6));
  return c;
}

AtiCanSettings parse_ati_can_settings(const toml::table& t, const std::string& prefix) {
  Settings s(t, prefix);
  AtiCanSettings a;
  a.bitrate_bps = static_cast<int>(s.integer("bitrate_bps", 1'000'000, 10'000, 1'000'000));
  const double max_hz = ati_can_max_rate_hz(a.bitrate_bps);
  a.common = read_common(s, std::min(500.0, max_hz), 1, max_hz);
  a.interface = s.string("interface", "can0");
  if (a.interface.empty() || a.interface.size() >= IFNAMSIZ)
    s.refuse("interface", "a network interface name of 1.." + std::to_string(IFNAMSIZ - 1) + " characters");
  a.base_id = static_cast<uint8_t>(s.required_integer("base_id", 0, 127));
  a.calibration_index = static_cast<uint8_t>(s.integer("calibration_index", 0, 0, 15));
  a.calibration = parse_ati_can_calibration(s);
  a.request_timeout_ns = s.integer("request_timeout_ms", 100, 1, 10000) * 1'000'000;
  s.finish();
  return a;
}

AtiCanSensor::AtiCanSensor(const AtiCanSettings& s)
    : SensorBase(SensorInfo{"ati_can", s.interface + " base " + std::to_string(s.base_id), 0, false}, s.common),
      s_(s),
      dec_(s.base_id) {}

AtiCanSensor::~AtiCanSensor() { stop(); }

void AtiCanSensor::start() {
  stop();
  const std::string where = "CAN interface " + s_.interface;
  UniqueFd fd(socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC | SOCK_NONBLOCK, CAN_RAW));
  if (fd.get() < 0) {
    const int e = errno;
    throw Error(where + ": socket(PF_CAN) failed: " + errno_text(e) +
                (e == EAFNOSUPPORT ? " — this kernel has no SocketCAN (modprobe can can_raw, or use "
                                     "backend \"replay\" with a candump -L log)"
                                   : ""));
  }
  ifreq ifr{};
  std::strncpy(ifr.ifr_name, s_.interface.c_str(), IFNAMSIZ - 1);
  if (ioctl(fd.get(), SIOCGIFINDEX, &ifr) < 0) throw Error(where + ": no such interface: " + errno_text(errno));
  // Only the sensor's identifiers: base << 4 with any opcode.
  can_filter filter{static_cast<canid_t>(uint32_t{s_.base_id} << 4), CAN_SFF_MASK & ~0xfu};
  setsockopt(fd.get(), SOL_CAN_RAW, CAN_RAW_FILTER, &filter, sizeof filter);
  const int one = 1;
  setsockopt(fd.get(), SOL_SOCKET, SO_TIMESTAMP, &one, sizeof one);
  sockaddr_can addr{};
  addr.can_family = AF_CAN;
  addr.can_ifindex = ifr.ifr_ifindex;
  if (bind(fd.get(), reinterpret_cast<const sockaddr*>(&addr), sizeof addr) < 0)
    throw Error(where + ": bind: " + errno_text(errno));
  fd_ = fd.release();

  try {
    dec_ = ati_can::Decoder(s_.base_id);
    query(ati_can::request_active_calibration(s_.base_id, s_.calibration_index),
          [&] { return dec_.active_calibration() == s_.calibration_index; }, "active calibration");
    query(ati_can::request(s_.base_id, ati_can::op_serial), [&] { return dec_.serial()[0] != '\0'; }, "serial number");
    if (s_.calibration) {
      cal_ = *s_.calibration;
    } else {
      query(ati_can::request(s_.base_id, ati_can::op_unit_codes), [&] { return dec_.have_units(); }, "unit codes");
      query(ati_can::request(s_.base_id, ati_can::op_counts_per_unit),
            [&] { return dec_.have_counts(); }, "counts per unit");
      for (uint8_t row = 0; row < 6; ++row)
        query(ati_can::request_matrix_row(s_.base_id, row), [&] { return dec_.matrix_row_complete(row); },
              "calibration matrix row");
      cal_ = dec_.calibration();
      if (!ati_can::force_unit_to_n(cal_.force_unit) || !ati_can::torque_unit_to_nm(cal_.torque_unit))
        throw Error(where + ": sensor reports unknown unit codes " + std::to_string(cal_.force_unit) + "/" +
                    std::to_string(cal_.torque_unit));
    }
  } catch (...) {
    stop();
    throw;
  }
  const int64_t now = monotonic_now_ns();
  begin(now);
  next_poll_ns_ = now;
}

template <class Done>
void AtiCanSensor::query(const ati_can::CanFrame& q, Done done, const char* what) {
  if (!send_frame(q))
    throw Error("CAN interface " + s_.interface + ": sending the " + std::string(what) + " request: " + errno_text(errno));
  const int64_t until = monotonic_now_ns() + s_.request_timeout_ns;
  for (;;) {
    ati_can::CanFrame f;
    int64_t t = 0;
    const int r = receive(f, t);
    if (r == 1) {
      dec_.feed(f);
      if (done()) return;
      continue;
    }
    if (monotonic_now_ns() >= until) break;
    wait_fd(fd_, POLLIN, until);
  }
  throw Error("CAN interface " + s_.interface + ": no answer to the " + std::string(what) + " request from base id " +
              std::to_string(s_.base_id) + " within " + std::to_string(s_.request_timeout_ns / 1'000'000) + " ms");
}

void AtiCanSensor::stop() noexcept {
  if (fd_ < 0) return;
  ::close(fd_);
  fd_ = -1;
}

bool AtiCanSensor::send_frame(const ati_can::CanFrame& f) noexcept {
  can_frame c{};
  c.can_id = f.id;
  c.len = f.len;
  std::memcpy(c.data, f.data.data(), 8);
  return ::write(fd_, &c, sizeof c) == static_cast<ssize_t>(sizeof c);
}

int AtiCanSensor::receive(ati_can::CanFrame& f, int64_t& t_ns) noexcept {
  for (;;) {
    can_frame c{};
    Received r;
    const RecvStatus st = recv_stamped(fd_, &c, sizeof c, r);
    if (st == RecvStatus::again) return 0;
    if (st == RecvStatus::error) {
      count_io_error();
      return -1;
    }
    if (r.size != sizeof c || (c.can_id & CAN_ERR_FLAG)) {
      count_bad_frame();
      continue;
    }
    f.extended = (c.can_id & CAN_EFF_FLAG) != 0;
    f.rtr = (c.can_id & CAN_RTR_FLAG) != 0;
    f.id = c.can_id & (f.extended ? CAN_EFF_MASK : CAN_SFF_MASK);
    f.len = c.len > 8 ? 8 : c.len;
    std::memcpy(f.data.data(), c.data, 8);
    t_ns = r.has_kernel_stamp ? stamps_.map(r.kernel_real_ns, r.mono_ns) : r.mono_ns;
    return 1;
  }
}

ReadStatus AtiCanSensor::read(int64_t deadline_ns, Reading& out) noexcept {
  if (fd_ < 0) return ReadStatus::stopped;
  for (;;) {
    int64_t now = monotonic_now_ns();
    if (now >= next_poll_ns_) {
      send_frame(ati_can::request(s_.base_id, ati_can::op_sg_first));
      next_poll_ns_ += period_ns_;
      if (next_poll_ns_ <= now) next_poll_ns_ = now + period_ns_;  // fell behind: do not burst
    }
    ati_can::CanFrame f;
    int64_t t = 0;
    const int r = receive(f, t);
    if (r == 1) {
      switch (dec_.feed(f)) {
        case ati_can::Decoder::Event::sample: {
          const uint16_t st = dec_.status();
          return emit(out, ati_can::compute_wrench(cal_, dec_.sg(), {}), t, count_++, st, st != 0, true);
        }
        case ati_can::Decoder::Event::bad_frame:
          count_bad_frame();
          break;
        default:
          break;
      }
      continue;
    }
    const int64_t until = std::min(wait_until(deadline_ns), next_poll_ns_);
    now = monotonic_now_ns();
    if (now >= wait_until(deadline_ns)) return idle(now);
    if (now < until) wait_fd(fd_, POLLIN, until);
  }
}

}  // namespace nf::force
