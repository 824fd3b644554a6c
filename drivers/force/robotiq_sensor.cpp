#include "drivers/force/robotiq_sensor.h"

#include <algorithm>
#include <cstring>

#include <arpa/inet.h>
#include <fcntl.h>
#include <modbus.h>
#include <termios.h>

#include "drivers/force/posix_io.h"
#include "common/error.h"

namespace nf::force {

namespace {

SerialSettings read_serial(Settings& s) {
  SerialSettings x;
  x.device = s.required_string("device");
  x.baud = static_cast<int>(s.integer("baud", 19200, 1200, 115200));
  if (x.baud != 9600 && x.baud != 19200 && x.baud != 38400 && x.baud != 57600 && x.baud != 115200)
    s.refuse("baud", "one of 9600, 19200, 38400, 57600, 115200");
  x.parity = s.choice("parity", "N", {"N", "E", "O"})[0];
  x.stop_bits = static_cast<int>(s.integer("stop_bits", 1, 1, 2));
  return x;
}

speed_t speed_of(int baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    default: return B115200;
  }
}

int64_t char_ns(int baud, char parity, int stop_bits) {
  const int bits = 1 + 8 + (parity == 'N' ? 0 : 1) + stop_bits;
  return static_cast<int64_t>(1e9 * bits / baud);
}

void sleep_until_mono(int64_t t_ns) noexcept {
  timespec ts{t_ns / 1'000'000'000, t_ns % 1'000'000'000};
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

}  // namespace

// The register block and response timeout, shared by Modbus RTU and Modbus TCP.
static void read_registers(Settings& s, RobotiqModbusSettings& r) {
  r.first_register = static_cast<int>(s.integer("first_register", robotiq::kFirstRegister, 0, 65530));
  r.input_registers = s.choice("register_type", "holding", {"holding", "input"}) == "input";
  r.response_timeout_ns = s.integer("response_timeout_ms", 50, 1, 1000) * 1'000'000;
}

double modbus_rtu_max_rate_hz(int baud, char parity, int stop_bits) {
  return 1e9 / (static_cast<double>(char_ns(baud, parity, stop_bits)) * (8 + 17 + 7));
}

RobotiqModbusSettings parse_robotiq_rtu_settings(const toml::table& t, const std::string& prefix) {
  Settings s(t, prefix);
  RobotiqModbusSettings r;
  r.serial = read_serial(s);
  const double max_hz = std::floor(modbus_rtu_max_rate_hz(r.serial.baud, r.serial.parity, r.serial.stop_bits));
  r.common = read_common(s, std::min(50.0, max_hz), 1, max_hz);
  r.slave = static_cast<int>(s.integer("slave", robotiq::kSlave, 1, 247));
  read_registers(s, r);
  s.finish();
  return r;
}

RobotiqModbusSettings parse_robotiq_tcp_settings(const toml::table& t, const std::string& prefix) {
  Settings s(t, prefix);
  RobotiqModbusSettings r;
  r.tcp = true;
  r.common = read_common(s, 100, 1, 1000);
  r.address = s.required_string("address");
  in_addr a{};
  if (inet_pton(AF_INET, r.address.c_str(), &a) != 1) s.refuse("address", "an IPv4 address");
  r.port = static_cast<uint16_t>(s.integer("port", 502, 1, 65535));
  r.slave = static_cast<int>(s.integer("unit_id", robotiq::kSlave, 0, 255));
  read_registers(s, r);
  r.reconnect_interval_ns = s.integer("reconnect_interval_ms", 1000, 10, 60000) * 1'000'000;
  s.finish();
  return r;
}

RobotiqStreamSettings parse_robotiq_stream_settings(const toml::table& t, const std::string& prefix) {
  Settings s(t, prefix);
  RobotiqStreamSettings r;
  r.serial = read_serial(s);
  r.common = read_common(s, robotiq::kStreamRateHz, 0, 0, /*rate_fixed=*/true);
  r.start_stream = s.boolean("start_stream", true);
  r.slave = static_cast<int>(s.integer("slave", robotiq::kSlave, 1, 247));
  r.stop_ns = s.integer("stop_ms", 500, 0, 5000) * 1'000'000;
  s.finish();
  return r;
}

int open_serial(const SerialSettings& s) {
  const int fd = ::open(s.device.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) throw Error("serial device " + s.device + ": open: " + errno_text(errno));
  termios tio{};
  if (tcgetattr(fd, &tio) < 0) {
    const int e = errno;
    ::close(fd);
    throw Error("serial device " + s.device + ": not a terminal: " + errno_text(e));
  }
  cfmakeraw(&tio);
  tio.c_cflag |= CLOCAL | CREAD;
  tio.c_cflag &= ~(CSTOPB | PARENB | PARODD | CRTSCTS);
  if (s.stop_bits == 2) tio.c_cflag |= CSTOPB;
  if (s.parity != 'N') tio.c_cflag |= PARENB;
  if (s.parity == 'O') tio.c_cflag |= PARODD;
  cfsetispeed(&tio, speed_of(s.baud));
  cfsetospeed(&tio, speed_of(s.baud));
  tio.c_cc[VMIN] = 0;
  tio.c_cc[VTIME] = 0;
  if (tcsetattr(fd, TCSANOW, &tio) < 0) {
    const int e = errno;
    ::close(fd);
    throw Error("serial device " + s.device + ": tcsetattr: " + errno_text(e));
  }
  tcflush(fd, TCIOFLUSH);
  return fd;
}

// ---------------------------------------------------------------- Modbus (RTU and TCP)

RobotiqModbusSensor::RobotiqModbusSensor(const RobotiqModbusSettings& s)
    : SensorBase(SensorInfo{s.tcp ? "robotiq_tcp" : "robotiq_rtu",
                            s.tcp ? s.address + ":" + std::to_string(s.port) : s.serial.device, 0, false},
                 s.common),
      s_(s) {}

RobotiqModbusSensor::~RobotiqModbusSensor() { stop(); }

void RobotiqModbusSensor::start() {
  stop();
  const std::string where = "Robotiq FT 300 at " + info_.device;
  ctx_ = s_.tcp ? modbus_new_tcp(s_.address.c_str(), s_.port)
                : modbus_new_rtu(s_.serial.device.c_str(), s_.serial.baud, s_.serial.parity, 8, s_.serial.stop_bits);
  if (!ctx_) throw Error(where + ": modbus context: " + std::string(modbus_strerror(errno)));
  modbus_set_slave(ctx_, s_.slave);
  const uint32_t to_us = static_cast<uint32_t>(s_.response_timeout_ns / 1000);
  modbus_set_response_timeout(ctx_, to_us / 1'000'000, to_us % 1'000'000);
  if (modbus_connect(ctx_) < 0) {
    const std::string why = modbus_strerror(errno);
    stop();
    throw Error(where + ": connect: " + why);
  }
  connected_ = true;
  // One read proves the sensor answers and the registers exist.
  uint16_t regs[6];
  const int n = s_.input_registers ? modbus_read_input_registers(ctx_, s_.first_register, 6, regs)
                                   : modbus_read_registers(ctx_, s_.first_register, 6, regs);
  if (n != 6) {
    const std::string why = modbus_strerror(errno);
    stop();
    throw Error(where + ": reading registers " + std::to_string(s_.first_register) + ".." +
                std::to_string(s_.first_register + 5) + " from slave " + std::to_string(s_.slave) + ": " + why);
  }
  const int64_t now = monotonic_now_ns();
  begin(now);
  next_poll_ns_ = now;
  count_ = 0;
}

void RobotiqModbusSensor::stop() noexcept {
  if (!ctx_) return;
  if (connected_) modbus_close(ctx_);
  modbus_free(ctx_);
  ctx_ = nullptr;
  connected_ = false;
}

bool RobotiqModbusSensor::reconnect(int64_t budget_ns) noexcept {
  const int64_t now = monotonic_now_ns();
  if (now < next_reconnect_ns_ || budget_ns < 1'000'000) return false;
  next_reconnect_ns_ = now + s_.reconnect_interval_ns;
  modbus_close(ctx_);
  const int64_t to = std::min(budget_ns, s_.response_timeout_ns) / 1000;
  modbus_set_response_timeout(ctx_, static_cast<uint32_t>(to / 1'000'000), static_cast<uint32_t>(to % 1'000'000));
  connected_ = modbus_connect(ctx_) == 0;
  return connected_;
}

ReadStatus RobotiqModbusSensor::read(int64_t deadline_ns, Reading& out) noexcept {
  if (!ctx_) return ReadStatus::stopped;
  for (;;) {
    const int64_t until = wait_until(deadline_ns);
    int64_t now = monotonic_now_ns();
    if (now < next_poll_ns_) {
      if (next_poll_ns_ >= until) {
        sleep_until_mono(until);
        return idle(monotonic_now_ns());
      }
      sleep_until_mono(next_poll_ns_);
      now = monotonic_now_ns();
    }
    const int64_t budget = until - now;
    if (budget < 100'000) return idle(now);  // too little time left for a round trip
    next_poll_ns_ += period_ns_;
    if (next_poll_ns_ <= now) next_poll_ns_ = now + period_ns_;
    if (!connected_ && !reconnect(budget)) continue;  // TCP only: a serial line stays "connected"
    const int64_t to_us = std::min(budget, s_.response_timeout_ns) / 1000;
    modbus_set_response_timeout(ctx_, static_cast<uint32_t>(to_us / 1'000'000), static_cast<uint32_t>(to_us % 1'000'000));
    uint16_t regs[6];
    const int n = s_.input_registers ? modbus_read_input_registers(ctx_, s_.first_register, 6, regs)
                                     : modbus_read_registers(ctx_, s_.first_register, 6, regs);
    const int64_t t = monotonic_now_ns();
    if (n == 6) {
      std::array<int16_t, 6> v{};
      for (size_t i = 0; i < 6; ++i) v[i] = static_cast<int16_t>(regs[i]);
      return emit(out, robotiq::to_wrench(v), t, count_++, 0, false);
    }
    count_io_error();
    const int e = errno;
    if (s_.tcp && e != ETIMEDOUT && e < MODBUS_ENOBASE) connected_ = false;  // reset, refused, broken pipe
    if (!s_.tcp) modbus_flush(ctx_);
  }
}

// ---------------------------------------------------------------- stream mode

RobotiqStreamSensor::RobotiqStreamSensor(const RobotiqStreamSettings& s)
    : SensorBase(SensorInfo{"robotiq_stream", s.serial.device, 0, false}, s.common),
      s_(s),
      byte_ns_(char_ns(s.serial.baud, s.serial.parity, s.serial.stop_bits)) {}

RobotiqStreamSensor::~RobotiqStreamSensor() { stop(); }

void RobotiqStreamSensor::start() {
  stop();
  fd_ = open_serial(s_.serial);
  if (s_.start_stream) {
    const std::vector<uint8_t> cmd =
        robotiq::write_register_frame(static_cast<uint8_t>(s_.slave), robotiq::kStreamRegister, robotiq::kStreamStart);
    if (::write(fd_, cmd.data(), cmd.size()) != static_cast<ssize_t>(cmd.size())) {
      const int e = errno;
      ::close(fd_);
      fd_ = -1;
      throw Error("Robotiq FT 300 at " + s_.serial.device + ": writing the stream-start command: " + errno_text(e));
    }
  }
  parser_.reset();
  in_pos_ = in_len_ = 0;
  bad_seen_ = parser_.bad_crc();
  count_ = 0;
  begin(monotonic_now_ns());
}

void RobotiqStreamSensor::stop() noexcept {
  if (fd_ < 0) return;
  // Leave stream mode: the sensor wants 0xFF bytes for about half a second.
  if (s_.stop_ns > 0) {
    uint8_t ff[64];
    std::memset(ff, 0xFF, sizeof ff);
    const int64_t chunk_ns = byte_ns_ * static_cast<int64_t>(sizeof ff);
    const int64_t end = monotonic_now_ns() + s_.stop_ns;
    for (int64_t t = monotonic_now_ns(); t < end; t += chunk_ns) {
      if (::write(fd_, ff, sizeof ff) < 0 && errno != EAGAIN) break;
      sleep_until_mono(std::min(t + chunk_ns, end));
    }
  }
  ::close(fd_);
  fd_ = -1;
}

ReadStatus RobotiqStreamSensor::read(int64_t deadline_ns, Reading& out) noexcept {
  if (fd_ < 0) return ReadStatus::stopped;
  for (;;) {
    while (in_pos_ < in_len_) {
      const bool done = parser_.push(in_[in_pos_++]);
      if (parser_.bad_crc() != bad_seen_) {
        for (; bad_seen_ < parser_.bad_crc(); ++bad_seen_) count_bad_frame();
      }
      if (done) {
        const int64_t t = in_t_ns_ - static_cast<int64_t>(in_len_ - in_pos_) * byte_ns_;
        return emit(out, robotiq::to_wrench(parser_.values()), t, count_++, 0, false);
      }
    }
    const ssize_t n = ::read(fd_, in_.data(), in_.size());
    if (n > 0) {
      in_t_ns_ = monotonic_now_ns();
      in_pos_ = 0;
      in_len_ = static_cast<size_t>(n);
      continue;
    }
    const bool hangup = n == 0 || (n < 0 && errno != EAGAIN && errno != EINTR);
    const int64_t until = wait_until(deadline_ns);
    const int64_t now = monotonic_now_ns();
    if (now >= until) return idle(now);
    if (hangup) {
      // The other end is gone (EIO on a pty, unplugged adapter): wait out the time, count it.
      count_io_error();
      sleep_until_mono(until);
      continue;
    }
    wait_fd(fd_, POLLIN, until);
  }
}

}  // namespace nf::force
