// ATI Net CAN OEM: frame decoding (every status bit), calibration math and unit scaling
// against hand-computed values, candump -L parsing, replay of a candump -L log, and the
// clear failure to open SocketCAN on a kernel without PF_CAN.
#include <cerrno>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include <linux/can.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include "drivers/force/ati_can_protocol.h"
#include "drivers/force/ati_can_sensor.h"
#include "drivers/force/force_sensor.h"
#include "drivers/force/replay_sensor.h"
#include "common/error.h"

namespace nf::force {
namespace {

using ati_can::CanFrame;
using ati_can::Decoder;
using Ev = ati_can::Decoder::Event;

constexpr uint8_t kBase = 0x12;

TEST(AtiCanProtocol, IdentifiersAreBaseShiftedFourPlusOpcode) {
  EXPECT_EQ(ati_can::can_id(0x12, 0), 0x120u);
  EXPECT_EQ(ati_can::can_id(0x7f, 7), 0x7f7u);
  const CanFrame r = ati_can::request_matrix_row(kBase, 4);
  EXPECT_EQ(r.id, 0x122u);
  EXPECT_EQ(r.len, 1);
  EXPECT_EQ(r.data[0], 4);
}

TEST(AtiCanProtocol, GaugeFramesAssembleOneSampleWithStatus) {
  Decoder d(kBase);
  const ati_can::Gauges sg = {100, -200, 300, -400, 32767, -32768};
  EXPECT_EQ(d.feed(ati_can::request(kBase, ati_can::op_sg_first)), Ev::none);  // the host's request
  const CanFrame a = ati_can::answer_sg_first(kBase, 0x0000, sg);
  // Byte layout: status, SG0, SG2, SG4, big-endian.
  const std::array<uint8_t, 8> bytes = {0x00, 0x00, 0x00, 0x64, 0x01, 0x2C, 0x7F, 0xFF};
  EXPECT_EQ(a.data, bytes);
  EXPECT_EQ(d.feed(a), Ev::none);
  EXPECT_EQ(d.feed(ati_can::answer_sg_second(kBase, sg)), Ev::sample);
  EXPECT_EQ(d.sg(), sg);
  EXPECT_EQ(d.status(), 0);
}

TEST(AtiCanProtocol, EveryStatusBitIsDecodedAndNamed) {
  Decoder d(kBase);
  const ati_can::Gauges sg = {1, 2, 3, 4, 5, 6};
  for (int bit = 0; bit < 16; ++bit) {
    const uint16_t st = static_cast<uint16_t>(1u << bit);
    ASSERT_EQ(d.feed(ati_can::answer_sg_first(kBase, st, sg)), Ev::none);
    ASSERT_EQ(d.feed(ati_can::answer_sg_second(kBase, sg)), Ev::sample);
    EXPECT_EQ(d.status(), st) << bit;
    EXPECT_EQ(ati_can::describe_status(st), ati_can::kStatusBits[bit].name);
  }
  EXPECT_EQ(ati_can::describe_status(0), "ok");
  EXPECT_EQ(ati_can::describe_status(0x8041), "watchdog reset, bad active calibration, any error");
  EXPECT_EQ(ati_can::describe_status(0x1820), "power supply too low, sensor temperature too high, sensor temperature too low");
}

TEST(AtiCanProtocol, MalformedSequencesAreBadFrames) {
  Decoder d(kBase);
  const ati_can::Gauges sg{};
  EXPECT_EQ(d.feed(ati_can::answer_sg_second(kBase, sg)), Ev::bad_frame);  // orphan second half
  EXPECT_EQ(d.feed(ati_can::answer_sg_first(kBase, 0, sg)), Ev::none);
  EXPECT_EQ(d.feed(ati_can::answer_sg_first(kBase, 0, sg)), Ev::bad_frame);  // first sample interrupted
  EXPECT_EQ(d.feed(ati_can::answer_sg_second(kBase, sg)), Ev::sample);      // the second one completes
  CanFrame short_first = ati_can::answer_sg_first(kBase, 0, sg);
  short_first.len = 7;
  EXPECT_EQ(d.feed(short_first), Ev::bad_frame);
  EXPECT_EQ(d.feed(ati_can::answer_matrix(kBase, 0, 1.f, 2.f)), Ev::bad_frame);  // answer to no row request
  EXPECT_EQ(d.feed(ati_can::answer_sg_first(0x13, 0, sg)), Ev::ignored);         // another node
  CanFrame ext = ati_can::answer_sg_first(kBase, 0, sg);
  ext.extended = true;
  EXPECT_EQ(d.feed(ext), Ev::ignored);
  CanFrame rtr = ati_can::request(kBase, ati_can::op_serial);
  rtr.rtr = true;
  EXPECT_EQ(d.feed(rtr), Ev::bad_frame);
  EXPECT_EQ(d.feed(ati_can::answer_counts(kBase, 0, 1)), Ev::bad_frame);  // zero counts per unit
}

// A calibration with hand-checkable numbers.
ati_can::Calibration hand_calibration() {
  ati_can::Calibration c;
  c.matrix.setZero();
  c.matrix.diagonal() << 2, 4, 8, 1, 0.5, 0.25;
  c.matrix(0, 1) = 1;
  c.counts_per_force = 10;
  c.counts_per_torque = 100;
  return c;
}

TEST(AtiCanProtocol, CalibrationMathMatchesHandComputation) {
  const ati_can::Calibration c = hand_calibration();
  const ati_can::Gauges sg = {100, 200, -300, 400, 500, -600};
  const std::array<double, 6> bias = {10, 20, 30, 40, 50, 60};
  // SG - bias = [90, 180, -330, 360, 450, -660]
  // Fx = (2*90 + 1*180)/10 = 36; Fy = 4*180/10 = 72; Fz = 8*(-330)/10 = -264
  // Tx = 360/100 = 3.6; Ty = 0.5*450/100 = 2.25; Tz = 0.25*(-660)/100 = -1.65
  const Wrench w = ati_can::compute_wrench(c, sg, bias);
  EXPECT_DOUBLE_EQ(w[0], 36);
  EXPECT_DOUBLE_EQ(w[1], 72);
  EXPECT_DOUBLE_EQ(w[2], -264);
  EXPECT_DOUBLE_EQ(w[3], 3.6);
  EXPECT_DOUBLE_EQ(w[4], 2.25);
  EXPECT_DOUBLE_EQ(w[5], -1.65);
  // Unit codes: lbf and lbf·in are converted to N and N·m.
  ati_can::Calibration imp = c;
  imp.force_unit = 1;
  imp.torque_unit = 1;
  const Wrench wi = ati_can::compute_wrench(imp, sg, bias);
  EXPECT_DOUBLE_EQ(wi[0], 36 * 4.4482216152605);
  EXPECT_DOUBLE_EQ(wi[3], 3.6 * 0.1129848290276167);
  EXPECT_FALSE(ati_can::force_unit_to_n(7));
  EXPECT_FALSE(ati_can::torque_unit_to_nm(0));
}

// The frames of a sensor's start-up as the host sees them: requests and answers.
std::vector<CanFrame> startup_frames(const ati_can::Calibration& c) {
  std::vector<CanFrame> f;
  f.push_back(ati_can::request_active_calibration(kBase, 0));
  f.push_back(ati_can::request_active_calibration(kBase, 0));  // the echo
  f.push_back(ati_can::request(kBase, ati_can::op_serial));
  f.push_back(ati_can::answer_serial(kBase, "FT12345"));
  f.push_back(ati_can::request(kBase, ati_can::op_unit_codes));
  f.push_back(ati_can::answer_units(kBase, c.force_unit, c.torque_unit));
  f.push_back(ati_can::request(kBase, ati_can::op_counts_per_unit));
  f.push_back(ati_can::answer_counts(kBase, static_cast<uint32_t>(c.counts_per_force),
                                     static_cast<uint32_t>(c.counts_per_torque)));
  for (uint8_t row = 0; row < 6; ++row) {
    f.push_back(ati_can::request_matrix_row(kBase, row));
    for (int part = 0; part < 3; ++part)
      f.push_back(ati_can::answer_matrix(kBase, part, static_cast<float>(c.matrix(row, 2 * part)),
                                         static_cast<float>(c.matrix(row, 2 * part + 1))));
  }
  return f;
}

TEST(AtiCanProtocol, CalibrationIsReadFromFrames) {
  Decoder d(kBase);
  const ati_can::Calibration c = hand_calibration();
  const auto frames = startup_frames(c);
  for (size_t i = 0; i < frames.size(); ++i) {
    EXPECT_FALSE(d.calibration_complete());
    d.feed(frames[i]);
  }
  ASSERT_TRUE(d.calibration_complete());
  EXPECT_EQ(d.calibration().matrix, c.matrix);
  EXPECT_EQ(d.calibration().counts_per_force, 10);
  EXPECT_EQ(d.calibration().counts_per_torque, 100);
  EXPECT_STREQ(d.serial().data(), "FT12345");
  EXPECT_EQ(d.active_calibration(), 0);
}

TEST(AtiCanProtocol, CandumpLines) {
  const auto l = ati_can::parse_candump_line("(1436509052.249713) vcan0 044#2A366C2BBA\n");
  ASSERT_TRUE(l);
  EXPECT_EQ(l->t_real_ns, 1436509052249713000);
  EXPECT_EQ(l->iface, "vcan0");
  EXPECT_EQ(l->frame.id, 0x44u);
  EXPECT_EQ(l->frame.len, 5);
  EXPECT_EQ(l->frame.data[0], 0x2A);
  EXPECT_EQ(l->frame.data[4], 0xBA);
  EXPECT_FALSE(l->frame.extended);
  const auto e = ati_can::parse_candump_line("(0000000001.000001) can1 1F334455#");
  ASSERT_TRUE(e);
  EXPECT_TRUE(e->frame.extended);
  EXPECT_EQ(e->frame.id, 0x1F334455u);
  EXPECT_EQ(e->frame.len, 0);
  EXPECT_TRUE(ati_can::parse_candump_line("(1.000000) can0 123#R")->frame.rtr);
  std::string why;
  EXPECT_FALSE(ati_can::parse_candump_line("(1.000000) can0 123##1AA", &why));
  EXPECT_EQ(why, "CAN FD frame (ID##...): not supported");
  EXPECT_FALSE(ati_can::parse_candump_line("(1.0) can0 123#00", &why));
  EXPECT_EQ(why, "timestamp is not seconds.micros");
  // Seconds whose nanoseconds overflow int64 (found by fuzz_ati_can), and negative ones.
  EXPECT_FALSE(ati_can::parse_candump_line("(14362509052.249713) vcan0 044#2A", &why));
  EXPECT_EQ(why, "timestamp out of range (expected 0 .. 9223372035 seconds)");
  EXPECT_FALSE(ati_can::parse_candump_line("(-1.000000) vcan0 044#2A", &why));
  EXPECT_TRUE(ati_can::parse_candump_line("(9223372035.999999) vcan0 044#2A"));
  EXPECT_FALSE(ati_can::parse_candump_line("(1.000000) can0 123#0", &why));
  EXPECT_FALSE(ati_can::parse_candump_line("(1.000000) can0 12#00", &why));
  EXPECT_FALSE(ati_can::parse_candump_line("(1.000000) can0 800#00", &why));
  EXPECT_FALSE(ati_can::parse_candump_line("1.000000 can0 123#00", &why));
  // Round trip.
  const CanFrame f = ati_can::answer_sg_first(kBase, 0x8001, {1, 2, 3, 4, 5, 6});
  const std::string s = ati_can::format_candump_line(1700000000123456000, "can0", f);
  EXPECT_EQ(s, "(1700000000.123456) can0 120#8001000100030005");
  const auto back = ati_can::parse_candump_line(s);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->frame.data, f.data);
  EXPECT_EQ(back->frame.len, 8);
}

class TempDir {
 public:
  TempDir() {
    char tmpl[] = "/tmp/nf_force_test_XXXXXX";
    path_ = mkdtemp(tmpl);
  }
  ~TempDir() { std::filesystem::remove_all(path_); }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

TEST(AtiCanReplay, CandumpLogReplaysWithCalibrationFaultsGapsAndBadFrames) {
  TempDir dir;
  const auto log = dir.path() / "ati.log";
  const ati_can::Calibration cal = hand_calibration();
  const int64_t t0 = 1700000000000000000;
  const int64_t period = 2'000'000;  // 500 Hz
  {
    std::ofstream out(log);
    int64_t t = t0;
    for (const CanFrame& f : startup_frames(cal)) out << ati_can::format_candump_line(t += 1000, "can0", f) << "\n";
    out << ati_can::format_candump_line(t, "can1", ati_can::answer_sg_first(kBase, 0, {})) << "\n";  // other bus
    t = t0 + 10'000'000;
    for (int k = 0; k < 200; ++k) {
      if (k == 150) t += 20'000'000;  // a 20 ms gap in the recording
      const ati_can::Gauges sg = {static_cast<int16_t>(k), static_cast<int16_t>(2 * k), static_cast<int16_t>(-k), 10,
                                  20, static_cast<int16_t>(-4 * k)};
      const uint16_t st = k == 100 ? 0x8010 : 0;  // power supply too high, any error
      out << ati_can::format_candump_line(t, "can0", ati_can::request(kBase, ati_can::op_sg_first)) << "\n";
      out << ati_can::format_candump_line(t + 200'000, "can0", ati_can::answer_sg_first(kBase, st, sg)) << "\n";
      if (k == 50) {  // this sample loses its second half
        t += period;
        continue;
      }
      out << ati_can::format_candump_line(t + 300'000, "can0", ati_can::answer_sg_second(kBase, sg)) << "\n";
      t += period;
    }
  }
  uint64_t bad = 0;
  const auto samples = read_candump_samples(log.string(), kBase, "can0", std::nullopt, &bad);
  EXPECT_EQ(samples.size(), 199u);
  EXPECT_EQ(bad, 1u);  // the interrupted sample 50

  ManualClock clock(5'000'000'000);
  const toml::table t = toml::parse("path = \"" + log.string() + "\"\nbase_id = " + std::to_string(kBase) +
                                    "\ninterface = \"can0\"\nspeed = 1.0\n");
  auto s = make_force_sensor("replay", t, SensorEnv{&clock, nullptr});
  EXPECT_DOUBLE_EQ(s->info().rate_hz, 500.0);  // the recording's median rate
  s->start();
  std::vector<Reading> got;
  std::vector<ReadStatus> st;
  for (;;) {
    Reading rd;
    const ReadStatus r = s->read(clock.now_ns() + 1'000'000'000, rd);
    if (r == ReadStatus::end_of_data) break;
    st.push_back(r);
    if (r == ReadStatus::ok || r == ReadStatus::fault) got.push_back(rd);
  }
  ASSERT_EQ(got.size(), 199u);
  // Sample k (k < 50) by hand: SG = [k, 2k, -k, 10, 20, -4k]:
  // Fx = (2k + 2k)/10, Fy = 4*2k/10, Fz = 8*(-k)/10, Tx = 10/100, Ty = 0.5*20/100, Tz = 0.25*(-4k)/100.
  for (int k : {0, 7, 49}) {
    const Wrench& w = got[static_cast<size_t>(k)].sample.w;
    EXPECT_DOUBLE_EQ(w[0], 4.0 * k / 10) << k;
    EXPECT_DOUBLE_EQ(w[1], 8.0 * k / 10) << k;
    EXPECT_DOUBLE_EQ(w[2], -8.0 * k / 10) << k;
    EXPECT_DOUBLE_EQ(w[3], 0.1) << k;
    EXPECT_DOUBLE_EQ(w[4], 0.1) << k;
    EXPECT_DOUBLE_EQ(w[5], -1.0 * k / 100) << k;
  }
  // Stamps follow the recording on the replay clock: 2 ms apart.
  EXPECT_EQ(got[1].sample.t_ns - got[0].sample.t_ns, period);
  EXPECT_EQ(got[0].sample.t_ns, 5'000'000'000);
  const Counters c = s->counters();
  EXPECT_EQ(c.samples, 199u);
  EXPECT_EQ(c.faults, 1u);
  EXPECT_EQ(c.stale, 1u);  // the 20 ms gap
  EXPECT_EQ(s->latched_status(), 0x8010u);
  // Everything from the faulty sample 100 (got[99]) on returns `fault`: the fault is latched.
  size_t faults = 0;
  for (ReadStatus r : st) faults += r == ReadStatus::fault;
  EXPECT_EQ(faults, 199u - 99u);
}

TEST(AtiCanReplay, SamplesBeforeCalibrationAreRefused) {
  TempDir dir;
  const auto log = dir.path() / "nocal.log";
  {
    std::ofstream out(log);
    out << ati_can::format_candump_line(1'000'000, "can0", ati_can::answer_sg_first(kBase, 0, {})) << "\n";
    out << ati_can::format_candump_line(2'000'000, "can0", ati_can::answer_sg_second(kBase, {})) << "\n";
  }
  try {
    read_candump_samples(log.string(), kBase, "", std::nullopt);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(log.string() + ":2: gauge data before the calibration"), std::string::npos)
        << e.what();
  }
  // With the calibration given in config it replays.
  EXPECT_EQ(read_candump_samples(log.string(), kBase, "", hand_calibration()).size(), 1u);
  std::ofstream(log, std::ios::app) << "garbage\n";
  EXPECT_THROW(read_candump_samples(log.string(), kBase, "", hand_calibration()), Error);
}

TEST(AtiCanSensor, OpeningSocketCanFailsClearly) {
  const toml::table t = toml::parse("interface = \"nfnosuch0\"\nbase_id = 18\n");
  auto s = make_force_sensor("ati_can", t);
  const int probe = socket(PF_CAN, SOCK_RAW, CAN_RAW);
  const int probe_errno = errno;
  if (probe >= 0) ::close(probe);
  try {
    s->start();
    FAIL() << "start() must not succeed without a CAN interface";
  } catch (const Error& e) {
    if (probe < 0) {
      ASSERT_EQ(probe_errno, EAFNOSUPPORT);
      EXPECT_EQ(std::string(e.what()),
                "CAN interface nfnosuch0: socket(PF_CAN) failed: Address family not supported by protocol — this "
                "kernel has no SocketCAN (modprobe can can_raw, or use backend \"replay\" with a candump -L log)");
    } else {
      EXPECT_NE(std::string(e.what()).find("CAN interface nfnosuch0: no such interface"), std::string::npos);
    }
  }
  Reading rd;
  EXPECT_EQ(s->read(0, rd), ReadStatus::stopped);
}

TEST(AtiCanSensor, SettingsBoundRateByBitrate) {
  EXPECT_DOUBLE_EQ(ati_can_max_rate_hz(1'000'000), 3125.0);
  try {
    make_force_sensor("ati_can", toml::parse("base_id = 1\nbitrate_bps = 125000\nrate_hz = 1000\n"));
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "force.ati_can.rate_hz = 1000: expected 1..390.625");
  }
  try {
    make_force_sensor("ati_can", toml::parse("base_id = 128\n"));
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "force.ati_can.base_id = 128: expected 0..127");
  }
  try {
    make_force_sensor("ati_can", toml::parse("base_id = 1\nmatrix = [1, 2]\n"));
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "force.ati_can.matrix = [1, 2]: expected an array of 36 numbers, each -1000000000..1000000000");
  }
}

}  // namespace
}  // namespace nf::force
