// Robotiq FT 300: CRC-16/Modbus and the stream-frame parser on bytes; the Modbus backends
// against real servers on this machine (libmodbus TCP on 127.0.0.1, libmodbus RTU over a
// pty pair, the Debian python3-pymodbus server); stream mode over a pty pair with bad-CRC
// frames; staleness within 3 sample periods when the peer goes away.
#include <atomic>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <thread>

#include <sys/wait.h>

#include <gtest/gtest.h>

#include "tests/drivers/force/read_fresh.h"
#include "drivers/force/force_sensor.h"
#include "drivers/force/robotiq_protocol.h"
#include "drivers/force/robotiq_sensor.h"
#include "common/error.h"
#include "tests/drivers/force/peers.h"

namespace nf::force {
namespace {

using test::ModbusRtuServer;
using test::ModbusTcpServer;
using test::PtyPair;
using test::read_fresh;

const std::array<int16_t, 6> kValues = {1234, -567, 8900, 150, -2500, 32767};
// By hand: forces /100 N, torques /1000 N·m.
const Wrench kWrench = {12.34, -5.67, 89.0, 0.15, -2.5, 32.767};


void expect_wrench(const Wrench& got, const Wrench& want) {
  for (size_t i = 0; i < 6; ++i) EXPECT_DOUBLE_EQ(got[i], want[i]) << "axis " << i;
}

TEST(RobotiqProtocol, Crc16ModbusCheckValueAndStartCommand) {
  const uint8_t check[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  EXPECT_EQ(robotiq::crc16_modbus(check, sizeof check), 0x4B37);  // the CRC-16/MODBUS check value
  // Write 0x0200 to register 410 of slave 9 (function 16), CRC low byte first.
  const std::vector<uint8_t> want = {0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00, 0xCD, 0xCA};
  EXPECT_EQ(robotiq::write_register_frame(9, 410, 0x0200), want);
}

TEST(RobotiqProtocol, RegisterScaling) {
  expect_wrench(robotiq::to_wrench(kValues), kWrench);
  EXPECT_EQ(robotiq::to_counts(kWrench), kValues);
}

TEST(RobotiqProtocol, StreamParserFindsFramesAndRejectsBadCrc) {
  robotiq::StreamParser p;
  std::vector<uint8_t> bytes = {0x00, 0x4E, 0x20, 0x11};  // line noise before the first frame
  auto add = [&](const std::array<uint8_t, 16>& f) { bytes.insert(bytes.end(), f.begin(), f.end()); };
  const auto good = robotiq::encode_frame(kValues);
  EXPECT_EQ(good[0], 0x20);
  EXPECT_EQ(good[1], 0x4E);
  EXPECT_EQ(good[2], 0xD2);  // 1234 = 0x04D2, little-endian
  EXPECT_EQ(good[3], 0x04);
  auto bad_crc = good;
  bad_crc[15] ^= 0x01;
  auto bad_data = good;
  bad_data[5] ^= 0x80;
  add(good);
  add(bad_crc);
  add(good);
  add(bad_data);
  add(bad_crc);
  add(good);
  int frames = 0;
  for (uint8_t b : bytes) {
    if (p.push(b)) {
      ++frames;
      EXPECT_EQ(p.values(), kValues);
    }
  }
  EXPECT_EQ(frames, 3);
  EXPECT_EQ(p.bad_crc(), 3u);
  // The 4 noise bytes, and the 15 bytes after the header of each of the 3 rejected frames.
  EXPECT_EQ(p.skipped_bytes(), 4u + 3u * 15u);
}

TEST(RobotiqRtu, ReadsRegistersFromALibmodbusServerOverAPty) {
  PtyPair pty;
  ModbusRtuServer server(pty, kValues);
  const toml::table t = toml::parse("device = \"" + pty.slave_path() + "\"\nrate_hz = 50\n");
  auto s = make_force_sensor("robotiq_rtu", t);
  EXPECT_EQ(s->info().rate_hz, 50.0);
  s->start();
  Reading rd;
  int64_t last_ok = 0;
  for (int i = 0; i < 10; ++i) {
    ASSERT_EQ(read_fresh(*s, rd), ReadStatus::ok) << i;
    last_ok = monotonic_now_ns();
    expect_wrench(rd.sample.w, kWrench);
  }
  EXPECT_EQ(s->counters().samples, 10u);
  const uint64_t stale0 = s->counters().stale;
  // The sensor falls silent: stale within 3 periods (60 ms) of the last sample.
  server.stop();
  const ReadStatus st = s->read(monotonic_now_ns() + 1'000'000'000, rd);
  const int64_t t_stale = monotonic_now_ns();
  EXPECT_EQ(st, ReadStatus::stale);
  EXPECT_LT(t_stale - last_ok, 3 * 20'000'000);
  EXPECT_EQ(s->counters().stale, stale0 + 1);
  EXPECT_EQ(s->counters().samples, 10u);
}

TEST(RobotiqTcp, ReadsRegistersFromALibmodbusServerAndGoesStaleWhenUnplugged) {
  ModbusTcpServer server(kValues);
  const toml::table t =
      toml::parse("address = \"127.0.0.1\"\nport = " + std::to_string(server.port()) + "\nrate_hz = 50\n");
  auto s = make_force_sensor("robotiq_tcp", t);
  s->start();
  Reading rd;
  int64_t last_ok = 0, prev_t = 0;
  std::vector<int64_t> dt;
  for (int i = 0; i < 50; ++i) {
    ASSERT_EQ(read_fresh(*s, rd), ReadStatus::ok) << i;
    last_ok = monotonic_now_ns();
    expect_wrench(rd.sample.w, kWrench);
    if (i > 0) dt.push_back(rd.sample.t_ns - prev_t);
    prev_t = rd.sample.t_ns;
  }
  // Polled at 50 Hz on absolute deadlines: the median interval is the period (single
  // stamps jitter with the round trip and the host's scheduling).
  std::nth_element(dt.begin(), dt.begin() + static_cast<ptrdiff_t>(dt.size() / 2), dt.end());
  EXPECT_NEAR(static_cast<double>(dt[dt.size() / 2]), 20e6, 1e6);
  EXPECT_EQ(server.replies(), 51u);  // one proof read in start(), then one per sample
  const uint64_t stale0 = s->counters().stale;
  server.stop();
  ReadStatus st = s->read(monotonic_now_ns() + 1'000'000'000, rd);
  const int64_t t_stale = monotonic_now_ns();
  EXPECT_EQ(st, ReadStatus::stale);
  EXPECT_LT(t_stale - last_ok, 3 * 20'000'000);
  const Counters c = s->counters();
  EXPECT_EQ(c.samples, 50u);
  EXPECT_EQ(c.stale, stale0 + 1);
  EXPECT_GE(c.io_errors, 1u);
  // Still stale (and counted once) on later reads.
  EXPECT_EQ(s->read(monotonic_now_ns() + 60'000'000, rd), ReadStatus::stale);
  EXPECT_EQ(s->counters().stale, stale0 + 1);
}

TEST(RobotiqTcp, StartFailsClearlyWithNoServer) {
  uint16_t port = 0;
  {
    ModbusTcpServer server(kValues);
    port = server.port();
  }  // closed again: nothing listens there now
  auto s = make_force_sensor("robotiq_tcp",
                             toml::parse("address = \"127.0.0.1\"\nport = " + std::to_string(port) + "\n"));
  try {
    s->start();
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "Robotiq FT 300 at 127.0.0.1:" + std::to_string(port) + ": connect: Connection refused");
  }
}

// The Debian pymodbus server, started from the test. Skipped (exit 77) only when
// python3-pymodbus is not installed. Polled at 20 Hz: a Python peer on a busy machine can
// take tens of milliseconds to answer, which at 100 Hz would (rightly) read as stale.
TEST(RobotiqTcp, ReadsRegistersFromPymodbus) {
  const char* py = "/usr/bin/python3";
  if (std::system("/usr/bin/python3 -c 'import pymodbus.server' >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "python3-pymodbus (with python3-serial, python3-serial-asyncio) is not installed";
  uint16_t port = 0;
  {
    // A free port: bind to 0, read it, release it for the server.
    const int fd = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
    socklen_t len = sizeof a;
    getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
    port = ntohs(a.sin_port);
    ::close(fd);
  }
  const std::string script = std::string(NF_SOURCE_DIR) + "/tests/drivers/force/pymodbus_ft300.py";
  int out[2];
  ASSERT_EQ(pipe(out), 0);
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    dup2(out[1], 1);
    ::close(out[0]);
    std::vector<std::string> args = {py, script, std::to_string(port)};
    for (int16_t v : kValues) args.push_back(std::to_string(v));
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(py, argv.data());
    _exit(127);
  }
  ::close(out[1]);
  std::string ready;
  char buf[64];
  pollfd p{out[0], POLLIN, 0};
  while (ready.find("READY") == std::string::npos && poll(&p, 1, 10000) > 0) {
    const ssize_t n = ::read(out[0], buf, sizeof buf);
    if (n <= 0) break;
    ready.append(buf, static_cast<size_t>(n));
  }
  // The pipe stays open while the server runs: a closed pipe would kill it with EPIPE.
  auto kill_server = [&] {
    if (pid > 0) {
      kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
      ::close(out[0]);
    }
  };
  if (ready.find("READY") == std::string::npos) {
    kill_server();
    FAIL() << "pymodbus server did not start";
  }
  auto s = make_force_sensor("robotiq_tcp", toml::parse("address = \"127.0.0.1\"\nport = " + std::to_string(port) +
                                                        "\nrate_hz = 20\nresponse_timeout_ms = 200\n"));
  try {
    s->start();
  } catch (...) {
    kill_server();
    throw;
  }
  Reading rd;
  int64_t last_ok = 0;
  for (int i = 0; i < 20; ++i) {
    const ReadStatus st = read_fresh(*s, rd);
    EXPECT_EQ(st, ReadStatus::ok) << i;
    if (st != ReadStatus::ok) break;
    last_ok = monotonic_now_ns();
    expect_wrench(rd.sample.w, kWrench);
  }
  EXPECT_EQ(s->counters().samples, 20u);
  kill_server();  // unplug
  const ReadStatus st = s->read(monotonic_now_ns() + 1'000'000'000, rd);
  EXPECT_EQ(st, ReadStatus::stale);
  EXPECT_LT(monotonic_now_ns() - last_ok, 3 * 50'000'000);
}

TEST(RobotiqStream, FramesOverAPtyWithBadCrcStaleAndStop) {
  PtyPair pty;
  const toml::table t = toml::parse("device = \"" + pty.slave_path() + "\"\n");
  auto s = make_force_sensor("robotiq_stream", t);
  EXPECT_EQ(s->info().rate_hz, 100.0);  // the sensor's own rate, reported
  s->start();
  // The sensor receives the stream-start command.
  const std::vector<uint8_t> cmd = pty.read_some(11, 1000);
  EXPECT_EQ(cmd, robotiq::write_register_frame(9, 410, 0x0200));
  // ... answers it like Modbus does, then streams at 100 Hz; every 10th frame has a bad CRC.
  std::atomic<bool> written{false};
  std::thread writer([&] {
    const std::vector<uint8_t> echo = {0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x00, 0x00};
    pty.write_all(echo.data(), echo.size());
    int64_t next = monotonic_now_ns();
    for (int k = 0; k < 100; ++k) {
      std::array<int16_t, 6> v = kValues;
      v[0] = static_cast<int16_t>(k);
      auto f = robotiq::encode_frame(v);
      if (k % 10 == 9) f[14] ^= 0xFF;
      pty.write_all(f.data(), f.size());
      next += 10'000'000;
      timespec ts{next / 1'000'000'000, next % 1'000'000'000};
      clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
    }
    written = true;
  });
  std::vector<int> got;
  Reading rd;
  int64_t last_ok = 0, t_stale = 0;
  uint64_t starved = 0;  // stale while the writer thread was descheduled (loaded host)
  for (;;) {
    const ReadStatus st = s->read(monotonic_now_ns() + 1'000'000'000, rd);
    if (st == ReadStatus::ok) {
      last_ok = monotonic_now_ns();
      got.push_back(static_cast<int>(std::lround(rd.sample.w[0] * 100)));
      EXPECT_DOUBLE_EQ(rd.sample.w[5], 32.767);
      continue;
    }
    ASSERT_EQ(st, ReadStatus::stale);
    if (!written) {
      ++starved;
      continue;
    }
    t_stale = monotonic_now_ns();
    break;
  }
  writer.join();
  const Counters c = s->counters();
  EXPECT_EQ(c.samples, 90u);
  EXPECT_EQ(c.bad_frames, 10u);
  EXPECT_EQ(c.stale, starved + 1);
  // Stale within 3 periods of the last frame. Wall-clock bounds on a shared host get up to
  // three attempts (one more frame, then silence); a driver that waits for its deadline
  // fails all of them.
  int64_t best = t_stale - last_ok;
  for (int attempt = 0; attempt < 2 && best >= 3 * 10'000'000; ++attempt) {
    const auto f = robotiq::encode_frame(kValues);
    pty.write_all(f.data(), f.size());
    ASSERT_EQ(read_fresh(*s, rd), ReadStatus::ok);
    const int64_t ok_at = monotonic_now_ns();
    ASSERT_EQ(s->read(monotonic_now_ns() + 1'000'000'000, rd), ReadStatus::stale);
    best = std::min(best, monotonic_now_ns() - ok_at);
  }
  EXPECT_LT(best, 3 * 10'000'000);
  ASSERT_EQ(got.size(), 90u);
  for (size_t i = 0; i < got.size(); ++i) EXPECT_EQ(got[i], static_cast<int>(i + i / 9)) << i;
  // stop(): 0xFF for 0.5 s takes the sensor out of stream mode.
  std::vector<uint8_t> ff;
  std::thread reader([&] { ff = pty.read_some(100000, 300); });
  s->stop();
  reader.join();
  EXPECT_GE(ff.size(), 900u);  // 0.5 s at 19200 baud is 960 characters
  EXPECT_EQ(std::count(ff.begin(), ff.end(), 0xFF), static_cast<ptrdiff_t>(ff.size()));
}

TEST(RobotiqStream, UnpluggedAdapterGoesStale) {
  int64_t best = INT64_MAX;
  for (int attempt = 0; attempt < 3 && best >= 3 * 10'000'000; ++attempt) {  // see above
    PtyPair pty;
    auto s = make_force_sensor("robotiq_stream",
                               toml::parse("device = \"" + pty.slave_path() + "\"\nstart_stream = false\nstop_ms = 0\n"));
    s->start();
    const auto f = robotiq::encode_frame(kValues);
    pty.write_all(f.data(), f.size());
    Reading rd;
    ASSERT_EQ(read_fresh(*s, rd), ReadStatus::ok);
    const int64_t last_ok = monotonic_now_ns();
    pty.release_hold();
    pty.close_master();  // the USB adapter is pulled: reads now fail with EIO
    EXPECT_EQ(s->read(monotonic_now_ns() + 1'000'000'000, rd), ReadStatus::stale);
    best = std::min(best, monotonic_now_ns() - last_ok);
    EXPECT_GE(s->counters().io_errors, 1u);
  }
  EXPECT_LT(best, 3 * 10'000'000);
}

TEST(RobotiqSettings, RefusedWithTheKeyNamed) {
  try {
    make_force_sensor("robotiq_rtu", toml::parse("device = \"/dev/ttyUSB0\"\nrate_hz = 100\n"));
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "force.robotiq_rtu.rate_hz = 100: expected 1..60");
  }
  try {
    make_force_sensor("robotiq_rtu", toml::parse("device = \"/dev/ttyUSB0\"\nbaud = 14400\n"));
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "force.robotiq_rtu.baud = 14400: expected one of 9600, 19200, 38400, 57600, 115200");
  }
  try {
    make_force_sensor("robotiq_stream", toml::parse("device = \"/dev/ttyUSB0\"\nrate_hz = 500\n"));
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(std::string(e.what()).rfind("force.robotiq_stream.rate_hz: unknown key", 0), 0u) << e.what();
  }
  try {
    make_force_sensor("robotiq_tcp", toml::parse("address = \"localhost\"\n"));
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "force.robotiq_tcp.address = \"localhost\": expected an IPv4 address");
  }
}

TEST(RobotiqSettings, ControllerRefusesASensorSlowerThanItsLoop) {
  auto s = make_force_sensor("robotiq_stream", toml::parse("device = \"/dev/ttyUSB0\"\n"));
  EXPECT_NO_THROW(require_rate(*s, 100, "control.loop_hz"));
  try {
    require_rate(*s, 500, "control.loop_hz");
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(),
                 "control.loop_hz = 500: the force sensor (robotiq_stream, /dev/ttyUSB0) delivers only 100 Hz; the "
                 "loop needs a sensor at least as fast as the loop (lower control.loop_hz to at most 100 or use a "
                 "faster sensor)");
  }
}

}  // namespace
}  // namespace nf::force
