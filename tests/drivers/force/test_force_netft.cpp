// Net F/T: RDT codec on bytes, netftapi2.xml parsing, and the UDP backend against a real
// RDT peer on 127.0.0.1 (NetFtSimulator) with drops, reordering and status faults.
#include <algorithm>
#include <cmath>
#include <chrono>
#include <thread>

#include <gtest/gtest.h>

#include "tests/drivers/force/read_fresh.h"
#include "drivers/force/force_sensor.h"
#include "drivers/force/netft_rdt.h"
#include "drivers/force/netft_sensor.h"
#include "drivers/force/netft_simulator.h"
#include "drivers/force/posix_io.h"
#include "common/error.h"

namespace nf::force {
namespace {

using namespace std::chrono_literals;
using test::read_fresh;

TEST(NetFtRdt, RequestBytesAreBigEndian) {
  const auto b = netft::encode_request({netft::kRequestHeader, netft::Command::start_realtime, 0x01020304});
  const std::array<uint8_t, 8> want = {0x12, 0x34, 0x00, 0x02, 0x01, 0x02, 0x03, 0x04};
  EXPECT_EQ(b, want);
  const auto r = netft::decode_request(b.data(), b.size());
  ASSERT_TRUE(r);
  EXPECT_EQ(r->command, netft::Command::start_realtime);
  EXPECT_EQ(r->sample_count, 0x01020304u);
  const uint8_t bad_header[8] = {0x12, 0x35, 0, 2, 0, 0, 0, 0};
  EXPECT_FALSE(netft::decode_request(bad_header, 8));
  EXPECT_FALSE(netft::decode_request(b.data(), 7));
}

TEST(NetFtRdt, RecordDecodesHandWrittenBytes) {
  // rdt 0x00000102, ft 0x0A0B0C0D, status 0x80000001, Fx=1000000, Fy=-2500000, Fz=123456,
  // Tx=1000, Ty=-1, Tz=0.
  const uint8_t b[36] = {0x00, 0x00, 0x01, 0x02, 0x0A, 0x0B, 0x0C, 0x0D, 0x80, 0x00, 0x00, 0x01,
                         0x00, 0x0F, 0x42, 0x40, 0xFF, 0xD9, 0xDA, 0x60, 0x00, 0x01, 0xE2, 0x40,
                         0x00, 0x00, 0x03, 0xE8, 0xFF, 0xFF, 0xFF, 0xFF, 0x00, 0x00, 0x00, 0x00};
  const auto r = netft::decode_record(b, sizeof b);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->rdt_sequence, 0x102u);
  EXPECT_EQ(r->ft_sequence, 0x0A0B0C0Du);
  EXPECT_EQ(r->status, 0x80000001u);
  const std::array<int32_t, 6> want = {1000000, -2500000, 123456, 1000, -1, 0};
  EXPECT_EQ(r->counts, want);
  // Scaling: counts per unit are configuration (here 1e6 per N, 1e3 per N·m).
  const Wrench w = netft::to_wrench(*r, {1e6, 1e3, 1.0, 1.0});
  EXPECT_DOUBLE_EQ(w[0], 1.0);
  EXPECT_DOUBLE_EQ(w[1], -2.5);
  EXPECT_DOUBLE_EQ(w[2], 0.123456);
  EXPECT_DOUBLE_EQ(w[3], 1.0);
  EXPECT_DOUBLE_EQ(w[4], -0.001);
  EXPECT_DOUBLE_EQ(w[5], 0.0);
  // Device configured in lbf: 1e6 counts = 1 lbf = 4.4482216152605 N.
  EXPECT_DOUBLE_EQ(netft::to_wrench(*r, {1e6, 1e3, 4.4482216152605, 1.0})[0], 4.4482216152605);
  uint8_t again[36];
  netft::encode_record(*r, again);
  EXPECT_TRUE(std::equal(b, b + 36, again));
  EXPECT_FALSE(netft::decode_record(b, 35));
}

TEST(NetFtRdt, Netftapi2XmlCountsAndUnits) {
  const auto s = netft::parse_netftapi2_xml(
      "<netft><cfgcpf>1000000</cfgcpf><cfgcpt> 1000 </cfgcpt><cfgfu>lbf</cfgfu><cfgtu>Nmm</cfgtu></netft>");
  EXPECT_EQ(s.counts_per_force, 1e6);
  EXPECT_EQ(s.counts_per_torque, 1e3);
  EXPECT_DOUBLE_EQ(s.force_to_n, 4.4482216152605);
  EXPECT_DOUBLE_EQ(s.torque_to_nm, 1e-3);
  try {
    netft::parse_netftapi2_xml("<netft><cfgcpf>1000000</cfgcpf></netft>");
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "netftapi2.xml: no <cfgcpt> element");
  }
  try {
    netft::parse_netftapi2_xml("<cfgcpf>-5</cfgcpf><cfgcpt>1</cfgcpt>");
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "netftapi2.xml: <cfgcpf> = \"-5\": expected a positive number of counts per unit");
  }
  EXPECT_THROW(netft::parse_netftapi2_xml("<cfgcpf>1</cfgcpf><cfgcpt>1</cfgcpt><cfgfu>furlong</cfgfu>"), Error);
}

TEST(KernelStamps, RealtimeStampsMapOntoTheMonotonicClock) {
  KernelStampMapper m;
  const int64_t real = realtime_now_ns();
  const int64_t mono = monotonic_now_ns();
  // A datagram that arrived 1 ms ago (realtime) maps to 1 ms ago (monotonic), to within
  // the few microseconds between the clock reads here.
  const int64_t t = m.map(real - 1'000'000, mono + 5'000);
  EXPECT_NEAR(static_cast<double>(t), static_cast<double>(mono - 1'000'000), 50'000.0);
  // A stamp from the future, or older than a second (a realtime step), is not trusted.
  EXPECT_EQ(m.map(realtime_now_ns() + 10'000'000, mono), mono);
  EXPECT_EQ(m.map(realtime_now_ns() - 5'000'000'000, mono), mono);
}


NetFtSettings settings_for(const NetFtSimulator& sim, double rate_hz) {
  NetFtSettings s;
  s.common.rate_hz = rate_hz;
  s.address = "127.0.0.1";
  s.port = sim.port();
  s.scaling = {1e6, 1e6, 1, 1};
  s.start_timeout_ns = 50'000'000;
  return s;
}

struct RunResult {
  std::vector<uint32_t> seqs;
  std::vector<ReadStatus> statuses;
  std::vector<int64_t> t_ns;
  size_t bad_values{0};
  size_t not_kernel{0};
};

// Reads until the simulator has streamed everything and the line has been quiet for 50 ms.
// on_sample may act on the sensor between reads.
template <class F>
RunResult drain(NetFtSensor& s, const NetFtSimulator& sim, double cpf, F on_sample) {
  RunResult r;
  int64_t quiet_since = 0;
  for (;;) {
    Reading rd;
    const ReadStatus st = s.read(monotonic_now_ns() + 20'000'000, rd);
    if (st == ReadStatus::ok || st == ReadStatus::fault) {
      quiet_since = 0;
      r.seqs.push_back(rd.seq);
      r.statuses.push_back(st);
      r.t_ns.push_back(rd.sample.t_ns);
      if (!rd.kernel_stamp) ++r.not_kernel;
      const auto c = NetFtSimulator::pattern_counts(rd.seq);
      for (size_t i = 0; i < 6; ++i) {
        const double want = c[i] / cpf;
        if (std::abs(rd.sample.w[i] - want) > 1e-12 * std::max(1.0, std::abs(want))) ++r.bad_values;
      }
      on_sample(rd);
      continue;
    }
    if (sim.finished()) {
      if (quiet_since == 0) quiet_since = monotonic_now_ns();
      if (monotonic_now_ns() - quiet_since > 50'000'000) break;
    }
  }
  return r;
}

TEST(NetFtSensor, FiveHundredHertzForSixtySecondsLosesNothing) {
  NetFtSimOptions o;
  o.rate_hz = 500;
  o.max_records = 30000;
  NetFtSimulator sim(o);
  NetFtSensor s(settings_for(sim, 500));
  s.start();
  const RunResult r = drain(s, sim, 1e6, [](const Reading&) {});
  s.stop();
  const Counters c = s.counters();
  EXPECT_EQ(sim.records_sent(), 30000u);
  EXPECT_EQ(c.samples, 30000u);
  EXPECT_EQ(c.lost, 0u);
  EXPECT_EQ(c.out_of_order, 0u);
  EXPECT_EQ(c.duplicates, 0u);
  EXPECT_EQ(c.faults, 0u);
  EXPECT_EQ(c.bad_frames, 0u);
  EXPECT_EQ(c.io_errors, 0u);
  EXPECT_EQ(s.latched_status(), 0u);
  ASSERT_EQ(r.seqs.size(), 30000u);
  for (size_t i = 0; i < r.seqs.size(); ++i) ASSERT_EQ(r.seqs[i], i + 1) << "at " << i;
  EXPECT_EQ(r.bad_values, 0u);
  EXPECT_EQ(r.not_kernel, 0u);  // every sample carries the kernel receive time
  EXPECT_TRUE(std::is_sorted(r.t_ns.begin(), r.t_ns.end()));
  // The stamps show the device's pacing: median interval 2 ms.
  std::vector<int64_t> dt;
  for (size_t i = 1; i < r.t_ns.size(); ++i) dt.push_back(r.t_ns[i] - r.t_ns[i - 1]);
  std::nth_element(dt.begin(), dt.begin() + static_cast<ptrdiff_t>(dt.size() / 2), dt.end());
  EXPECT_NEAR(static_cast<double>(dt[dt.size() / 2]), 2e6, 0.1e6);
  // stop() told the device (the simulator's thread counts it a moment later).
  for (int i = 0; i < 1000 && sim.stop_requests() == 0; ++i) std::this_thread::sleep_for(1ms);
  EXPECT_EQ(sim.stop_requests(), 1u);
}

TEST(NetFtSensor, DropsReorderingAndStatusFaultsCountedExactly) {
  NetFtSimOptions o;
  o.rate_hz = 2000;
  o.max_records = 4000;
  o.drop = {100, 200, 201, 202};
  o.delay = {300, 400, 1000};  // each sent right after its successor
  o.status = {{500, 0x80000001u}, {501, 0x00010000u}, {502, 0x80000001u}};
  NetFtSimulator sim(o);
  NetFtSensor s(settings_for(sim, 2000));
  s.start();
  size_t faults_before_clear = 0, ok_after_clear = 0, fault_after_clear = 0;
  bool cleared = false;
  const RunResult r = drain(s, sim, 1e6, [&](const Reading& rd) {
    if (rd.seq == 600 && !cleared) {
      EXPECT_EQ(s.latched_status(), 0x80010001u);  // OR of every faulty status word
      s.clear_fault();
      cleared = true;
    }
  });
  for (size_t i = 0; i < r.seqs.size(); ++i) {
    if (r.seqs[i] >= 500 && r.seqs[i] <= 600) faults_before_clear += r.statuses[i] == ReadStatus::fault;
    if (r.seqs[i] > 600) {
      ok_after_clear += r.statuses[i] == ReadStatus::ok;
      fault_after_clear += r.statuses[i] == ReadStatus::fault;
    }
    if (r.seqs[i] < 500) {
      ASSERT_EQ(r.statuses[i], ReadStatus::ok) << r.seqs[i];
    }
  }
  const Counters c = s.counters();
  EXPECT_EQ(sim.records_sent(), 4000u - 4u);
  EXPECT_EQ(c.lost, 4u);
  EXPECT_EQ(c.out_of_order, 3u);
  EXPECT_EQ(c.duplicates, 0u);
  EXPECT_EQ(c.samples, 4000u - 4u - 3u);  // late records are discarded, not delivered
  EXPECT_EQ(c.faults, 3u);
  EXPECT_EQ(faults_before_clear, 101u);  // latched from 500 through 600
  EXPECT_EQ(fault_after_clear, 0u);
  EXPECT_EQ(ok_after_clear, 3400u - 1u);  // 601..4000 minus the late 1000
  EXPECT_TRUE(std::is_sorted(r.seqs.begin(), r.seqs.end()));
  EXPECT_EQ(r.bad_values, 0u);
}

TEST(NetFtSensor, StartRetriesWhenStartRequestsAreLost) {
  NetFtSimOptions o;
  o.ignore_start_requests = 2;
  NetFtSimulator sim(o);
  NetFtSensor s(settings_for(sim, 500));
  s.start();
  EXPECT_EQ(s.start_attempts(), 3);
  EXPECT_EQ(sim.start_requests(), 3u);
  Reading rd;
  EXPECT_EQ(read_fresh(s, rd), ReadStatus::ok);
  EXPECT_EQ(rd.seq, 1u);  // the record that answered start() is delivered first
}

TEST(NetFtSensor, StartFailsClearlyWhenTheDeviceNeverAnswers) {
  NetFtSimOptions o;
  o.ignore_start_requests = 100;
  NetFtSimulator sim(o);
  NetFtSettings st = settings_for(sim, 500);
  st.start_retries = 3;
  st.start_timeout_ns = 20'000'000;
  NetFtSensor s(st);
  try {
    s.start();
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(std::string(e.what()), "Net F/T 127.0.0.1:" + std::to_string(sim.port()) +
                                         ": no RDT record after 3 start requests (20 ms each); check the "
                                         "address, cabling and that RDT is enabled");
  }
  // All three datagrams reach the simulator (its thread may run a moment later).
  for (int i = 0; i < 1000 && sim.start_requests() < 3; ++i) std::this_thread::sleep_for(1ms);
  EXPECT_EQ(sim.start_requests(), 3u);
  Reading rd;
  EXPECT_EQ(s.read(0, rd), ReadStatus::stopped);
}

TEST(NetFtSensor, CountsPerUnitFromTheDeviceXml) {
  NetFtSimOptions o;
  o.serve_xml = true;
  o.counts_per_force = 1e6;
  o.counts_per_torque = 1e3;
  o.force_unit = "lbf";
  o.torque_unit = "Nm";
  o.max_records = 10;
  NetFtSimulator sim(o);
  NetFtSettings st = settings_for(sim, 500);
  st.counts_from_device = true;
  st.http_port = sim.http_port();
  st.scaling = {};
  NetFtSensor s(st);
  s.start();
  EXPECT_EQ(s.scaling().counts_per_force, 1e6);
  EXPECT_EQ(s.scaling().counts_per_torque, 1e3);
  Reading rd;
  ASSERT_EQ(read_fresh(s, rd), ReadStatus::ok);
  const auto c = NetFtSimulator::pattern_counts(rd.seq);
  EXPECT_DOUBLE_EQ(rd.sample.w[0], c[0] * (4.4482216152605 / 1e6));
  EXPECT_DOUBLE_EQ(rd.sample.w[3], c[3] / 1e3);
}

TEST(NetFtSensor, SoftwareTareAveragesTheNextSamples) {
  // Constant counts: after a tare of 5 samples the bias equals the reading.
  NetFtSimOptions o;
  o.counts = [](uint32_t) { return std::array<int32_t, 6>{1500000, -200000, 3000000, 1000, 2000, -3000}; };
  o.max_records = 50;
  NetFtSimulator sim(o);
  NetFtSensor s(settings_for(sim, 500));
  s.start();
  Reading rd;
  ASSERT_EQ(read_fresh(s, rd), ReadStatus::ok);
  EXPECT_DOUBLE_EQ(rd.sample.w[0], 1.5);
  s.request_tare(5);
  for (int i = 0; i < 5; ++i) ASSERT_EQ(read_fresh(s, rd), ReadStatus::ok);
  EXPECT_EQ(s.tare_generation(), 1u);
  const Wrench b = s.bias();
  EXPECT_DOUBLE_EQ(b[0], 1.5);
  EXPECT_DOUBLE_EQ(b[1], -0.2);
  EXPECT_DOUBLE_EQ(b[2], 3.0);
  EXPECT_DOUBLE_EQ(b[5], -0.003);
  ASSERT_EQ(read_fresh(s, rd), ReadStatus::ok);
  for (double v : rd.sample.w) EXPECT_DOUBLE_EQ(v, 0.0);
}

TEST(NetFtSensor, HardwareTareSendsTheBiasCommand) {
  NetFtSimOptions o;
  o.counts = [](uint32_t) { return std::array<int32_t, 6>{1500000, 0, 0, 0, 0, 0}; };
  NetFtSimulator sim(o);
  NetFtSettings st = settings_for(sim, 500);
  st.hardware_tare = true;
  NetFtSensor s(st);
  EXPECT_TRUE(s.info().hardware_tare);
  s.start();
  Reading rd;
  ASSERT_EQ(read_fresh(s, rd), ReadStatus::ok);
  EXPECT_DOUBLE_EQ(rd.sample.w[0], 1.5);
  s.request_tare(0);
  ASSERT_EQ(read_fresh(s, rd), ReadStatus::ok);
  EXPECT_EQ(s.tare_generation(), 1u);
  // The device now subtracts its own reading: records a few periods later read zero.
  const int64_t until = monotonic_now_ns() + 200'000'000;
  while (monotonic_now_ns() < until && rd.sample.w[0] != 0.0) read_fresh(s, rd);
  EXPECT_EQ(rd.sample.w[0], 0.0);
  EXPECT_EQ(sim.bias_requests(), 1u);
}

TEST(NetFtSensor, StaleWithinThreePeriodsWhenTheStreamStops) {
  // 100 Hz: the half period between the stale threshold (2.5 periods) and the limit
  // (3 periods) is 5 ms of room for wake-up latency on a busy, non-real-time host. A
  // wall-clock bound on a shared machine gets three attempts; a driver that waits for the
  // deadline (1 s) instead fails all three.
  int64_t best = INT64_MAX;
  for (int attempt = 0; attempt < 3 && best >= 3 * 10'000'000; ++attempt) {
    NetFtSimOptions o;
    o.rate_hz = 100;
    o.max_records = 20;
    NetFtSimulator sim(o);
    NetFtSensor s(settings_for(sim, 100));
    s.start();
    int64_t last_ok = 0;
    Reading rd;
    ReadStatus st;
    while ((st = s.read(monotonic_now_ns() + 1'000'000'000, rd)) == ReadStatus::ok || s.counters().samples < 20) {
      if (st == ReadStatus::ok) last_ok = monotonic_now_ns();
    }
    const int64_t t_stale = monotonic_now_ns();
    ASSERT_EQ(st, ReadStatus::stale);
    EXPECT_EQ(s.counters().samples, 20u);
    EXPECT_EQ(s.stale_after_ns(), 25'000'000);
    EXPECT_GE(t_stale - rd.sample.t_ns, s.stale_after_ns());  // not before the threshold
    best = std::min(best, t_stale - last_ok);
  }
  EXPECT_LT(best, 3 * 10'000'000);  // long before the 1 s deadline
}

TEST(NetFtSensor, FactoryBuildsItFromToml) {
  NetFtSimulator sim(NetFtSimOptions{});
  const toml::table t = toml::parse("address = \"127.0.0.1\"\nport = " + std::to_string(sim.port()) +
                                    "\nrate_hz = 500\ncounts_per_force = 1000000\ncounts_per_torque = 1000000\n");
  auto s = make_force_sensor("netft", t);
  EXPECT_EQ(s->info().backend, "netft");
  EXPECT_EQ(s->info().rate_hz, 500.0);
  s->start();
  Reading rd;
  EXPECT_EQ(read_fresh(*s, rd), ReadStatus::ok);
}

}  // namespace
}  // namespace nf::force
