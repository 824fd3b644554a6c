// The simulated sensor on a ManualClock (exact and repeatable), tare against hand-computed
// values, sequence accounting, and settings validation through the factory.
#include <cmath>

#include <gtest/gtest.h>

#include "drivers/force/force_sensor.h"
#include "drivers/force/sensor_base.h"
#include "drivers/force/sim_sensor.h"
#include "common/error.h"

namespace nf::force {
namespace {

std::unique_ptr<ForceSensor> sim(const std::string& toml_text, Clock& clock, ForceTruth* truth = nullptr) {
  return make_force_sensor("sim", toml::parse(toml_text), SensorEnv{&clock, truth});
}

std::string error_of(std::string_view backend, const std::string& toml_text) {
  try {
    make_force_sensor(backend, toml::parse(toml_text));
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(SequenceTracker, CountsGapsLateArrivalsDuplicatesAndWraps) {
  SequenceTracker t;
  int64_t d = 0;
  using V = SequenceTracker::Verdict;
  EXPECT_EQ(t.observe(0xFFFFFFFEu, d), V::in_order);
  EXPECT_EQ(t.observe(0xFFFFFFFFu, d), V::in_order);
  EXPECT_EQ(d, 0);
  EXPECT_EQ(t.observe(0u, d), V::in_order);  // wraps without loss
  EXPECT_EQ(d, 0);
  EXPECT_EQ(t.observe(3u, d), V::in_order);  // 1 and 2 missing
  EXPECT_EQ(d, 2);
  EXPECT_EQ(t.observe(2u, d), V::late);  // 2 arrives after all
  EXPECT_EQ(d, -1);
  EXPECT_EQ(t.observe(2u, d), V::duplicate);
  EXPECT_EQ(d, 0);
  EXPECT_EQ(t.observe(3u, d), V::duplicate);
  EXPECT_EQ(t.observe(1000u, d), V::in_order);
  EXPECT_EQ(d, 996);
  EXPECT_EQ(t.observe(1u, d), V::late);  // older than the 64-sample window: its loss stays counted
  EXPECT_EQ(d, 0);
  SequenceTracker small(16);
  small.observe(0xFFFF, d);
  EXPECT_EQ(small.observe(0x0001, d), V::in_order);
  EXPECT_EQ(d, 1);
}

TEST(SimSensor, NoiselessSamplesAreTruthPlusBiasPlusDriftOnTheClock) {
  ManualClock clock(1'000'000'000);
  auto s = sim("rate_hz = 500\nconstant = [1, 2, 3, 0.1, 0.2, 0.3]\nbias = [0.5, 0, 0, 0, 0, 0]\n"
               "drift_per_s = [1, 0, 0, 0, 0, -0.1]\n",
               clock);
  EXPECT_EQ(s->info().rate_hz, 500.0);
  s->start();
  Reading rd;
  for (int k = 0; k < 5; ++k) {
    ASSERT_EQ(s->read(clock.now_ns() + 1'000'000'000, rd), ReadStatus::ok);
    EXPECT_EQ(rd.sample.t_ns, 1'000'000'000 + k * 2'000'000);
    EXPECT_EQ(rd.seq, static_cast<uint32_t>(k));
    EXPECT_DOUBLE_EQ(rd.sample.w[0], 1 + 0.5 + 1.0 * (k * 0.002));
    EXPECT_DOUBLE_EQ(rd.sample.w[2], 3);
    EXPECT_DOUBLE_EQ(rd.sample.w[5], 0.3 - 0.1 * (k * 0.002));
  }
  // A deadline before the next sample: timeout, and the clock stops at the deadline.
  const int64_t next = 1'000'000'000 + 5 * 2'000'000;
  EXPECT_EQ(s->read(next - 1'000'000, rd), ReadStatus::timeout);
  EXPECT_EQ(clock.now_ns(), next - 1'000'000);
}

TEST(SimSensor, TareMatchesHandComputation) {
  ManualClock clock;
  auto s = sim("rate_hz = 500\nconstant = [1, 2, 3, 0.1, 0.2, 0.3]\nbias = [0.5, 0, 0, 0, 0, 0]\n"
               "drift_per_s = [1, 0, 0, 0, 0, 0]\n",
               clock);
  s->start();
  Reading rd;
  ASSERT_EQ(s->read(clock.now_ns() + 1'000'000'000, rd), ReadStatus::ok);  // k = 0
  s->request_tare(4);
  for (int i = 0; i < 4; ++i) ASSERT_EQ(s->read(clock.now_ns() + 1'000'000'000, rd), ReadStatus::ok);
  EXPECT_EQ(s->tare_generation(), 1u);
  // Bias = mean over k = 1..4 of (1 + 0.5 + 0.002 k) = 1.5 + 0.002 * 2.5 = 1.505.
  EXPECT_NEAR(s->bias()[0], 1.505, 1e-12);
  EXPECT_DOUBLE_EQ(s->bias()[1], 2);
  EXPECT_DOUBLE_EQ(s->bias()[4], 0.2);
  ASSERT_EQ(s->read(clock.now_ns() + 1'000'000'000, rd), ReadStatus::ok);  // k = 5
  EXPECT_NEAR(rd.sample.w[0], 1.5 + 0.010 - 1.505, 1e-12);
  EXPECT_DOUBLE_EQ(rd.sample.w[1], 0);
  EXPECT_DOUBLE_EQ(rd.sample.w[5], 0);
  s->set_bias({});
  ASSERT_EQ(s->read(clock.now_ns() + 1'000'000'000, rd), ReadStatus::ok);
  EXPECT_DOUBLE_EQ(rd.sample.w[1], 2);
}

TEST(SimSensor, MountRotationTakesSensorAxesIntoTheForceFrame) {
  ManualClock clock;
  // 000's sensor: z points away from the pad. 180 degrees about x: y and z flip.
  auto flip = sim("constant = [1, 2, 3, 0.1, 0.2, 0.3]\nmount_rotation = [1, 0, 0, 0, -1, 0, 0, 0, -1]\n", clock);
  flip->start();
  Reading rd;
  ASSERT_EQ(flip->read(clock.now_ns() + 10'000'000, rd), ReadStatus::ok);
  const Wrench want = {1, -2, -3, 0.1, -0.2, -0.3};
  for (size_t i = 0; i < 6; ++i) EXPECT_DOUBLE_EQ(rd.sample.w[i], want[i]) << i;
  // 90 degrees about z: sensor x is frame y, sensor y is frame -x.
  auto turn = sim("constant = [1, 2, 3, 0.1, 0.2, 0.3]\nmount_rotation = [0, -1, 0, 1, 0, 0, 0, 0, 1]\n", clock);
  turn->start();
  ASSERT_EQ(turn->read(clock.now_ns() + 10'000'000, rd), ReadStatus::ok);
  const Wrench want2 = {-2, 1, 3, -0.2, 0.1, 0.3};
  for (size_t i = 0; i < 6; ++i) EXPECT_DOUBLE_EQ(rd.sample.w[i], want2[i]) << i;
  // Tare happens in the force frame: afterwards the rotated reading is zero.
  turn->request_tare(2);
  turn->read(clock.now_ns() + 10'000'000, rd);
  turn->read(clock.now_ns() + 10'000'000, rd);
  EXPECT_DOUBLE_EQ(turn->bias()[0], -2);
  ASSERT_EQ(turn->read(clock.now_ns() + 10'000'000, rd), ReadStatus::ok);
  for (double v : rd.sample.w) EXPECT_DOUBLE_EQ(v, 0);
  // Not a rotation: a mirror (det -1) and a scaling are refused.
  const char* expected =
      ": expected a rotation matrix (9 numbers, row-major, orthonormal with determinant +1)";
  EXPECT_EQ(error_of("sim", "mount_rotation = [1, 0, 0, 0, 1, 0, 0, 0, -1]\n"),
            std::string("force.sim.mount_rotation = [1, 0, 0, 0, 1, 0, 0, 0, -1]") + expected);
  EXPECT_EQ(error_of("netft", "counts_per_force = 1\ncounts_per_torque = 1\nmount_rotation = [0.5, 0, 0, 0, 1, 0, 0, 0, 1]\n"),
            std::string("force.netft.mount_rotation = [0.5, 0, 0, 0, 1, 0, 0, 0, 1]") + expected);
}

class Ramp final : public ForceTruth {
 public:
  Wrench at(int64_t t_ns) override { return {0, 0, t_ns * 1e-9, 0, 0, 0}; }
};

TEST(SimSensor, ReadsTheRigsTruth) {
  ManualClock clock(3'000'000'000);
  Ramp ramp;
  auto s = sim("rate_hz = 1000\n", clock, &ramp);
  s->start();
  Reading rd;
  ASSERT_EQ(s->read(clock.now_ns() + 10'000'000, rd), ReadStatus::ok);
  EXPECT_DOUBLE_EQ(rd.sample.w[2], 3.0);
  ASSERT_EQ(s->read(clock.now_ns() + 10'000'000, rd), ReadStatus::ok);
  EXPECT_DOUBLE_EQ(rd.sample.w[2], 3.001);
}

TEST(SimSensor, SeededNoiseIsRepeatableAndHasTheConfiguredSpread) {
  auto run = [](int seed) {
    ManualClock clock;
    auto s = sim("rate_hz = 500\nnoise_force_n = 0.05\nnoise_torque_nm = 0.001\nseed = " + std::to_string(seed) + "\n",
                 clock);
    s->start();
    std::vector<double> fx, tz;
    Reading rd;
    for (int k = 0; k < 20000; ++k) {
      s->read(clock.now_ns() + 1'000'000'000, rd);
      fx.push_back(rd.sample.w[0]);
      tz.push_back(rd.sample.w[5]);
    }
    return std::pair{fx, tz};
  };
  const auto a = run(7), b = run(7), c = run(8);
  EXPECT_EQ(a, b);
  EXPECT_NE(a, c);
  auto sd = [](const std::vector<double>& v) {
    double m = 0, q = 0;
    for (double x : v) m += x;
    m /= static_cast<double>(v.size());
    for (double x : v) q += (x - m) * (x - m);
    return std::sqrt(q / static_cast<double>(v.size() - 1));
  };
  EXPECT_NEAR(sd(a.first), 0.05, 0.05 * 0.03);  // 20000 samples: sd within 3 %
  EXPECT_NEAR(sd(a.second), 0.001, 0.001 * 0.03);
}

TEST(SimSensor, DropoutsAreLostSamplesAndStaleEpisodes) {
  auto run = [] {
    ManualClock clock;
    auto s = sim("rate_hz = 500\ndropout_rate_hz = 2\ndropout_ms = 20\nseed = 3\n", clock);
    s->start();
    Reading rd;
    const int64_t end = 10'000'000'000;  // 10 s = 5000 sample times
    uint64_t stale_reads = 0;
    uint32_t last_seq = 0;
    while (clock.now_ns() < end - 2'000'000) {
      const ReadStatus st = s->read(std::min(end - 2'000'000, clock.now_ns() + 100'000'000), rd);
      stale_reads += st == ReadStatus::stale;
      if (st == ReadStatus::ok) last_seq = rd.seq;
    }
    return std::tuple{s->counters(), stale_reads, last_seq};
  };
  const auto [c, stale_reads, last_seq] = run();
  // Lost is known once a later sample arrives: everything up to the last delivered one.
  EXPECT_EQ(c.samples + c.lost, last_seq + 1u);
  EXPECT_GE(last_seq, 4950u);
  EXPECT_GT(c.lost, 0u);
  EXPECT_EQ(c.lost % 10, 0u);  // each dropout is 20 ms = 10 samples
  EXPECT_GE(c.stale, 1u);
  EXPECT_LE(c.stale, c.lost / 10);  // back-to-back dropouts merge into one episode
  EXPECT_EQ(stale_reads, c.stale);  // read returns stale once per episode here (next read waits it out)
  const auto [c2, stale_reads2, last_seq2] = run();
  EXPECT_EQ(last_seq2, last_seq);
  EXPECT_EQ(c2.lost, c.lost);
  EXPECT_EQ(c2.stale, c.stale);
  EXPECT_EQ(stale_reads2, stale_reads);
}

TEST(ForceSettings, RefusalsNameTheKeyTheValueAndTheRange) {
  EXPECT_EQ(error_of("netft", "rate_hz = 90000\ncounts_per_force = 1\ncounts_per_torque = 1\n"),
            "force.netft.rate_hz = 90000: expected 1..7000");
  EXPECT_EQ(error_of("netft", "rate_hz = \"fast\"\n"), "force.netft.rate_hz = \"fast\": expected a number 1..7000");
  EXPECT_EQ(error_of("netft", "rate_hz = 500\n"),
            "force.netft.counts_per_force = (missing): expected a number 1..1000000000 (required)");
  EXPECT_EQ(error_of("netft", "address = \"10.0.0.300\"\n"),
            "force.netft.address = \"10.0.0.300\": expected an IPv4 address such as \"192.168.1.1\"");
  EXPECT_EQ(error_of("netft", "counts_per_force = 1\ncounts_per_torque = 1\nstale_after_periods = 1\n"),
            "force.netft.stale_after_periods = 1: expected 1.5..1000");
  EXPECT_EQ(error_of("netft", "counts_per_force = 1\ncounts_per_torque = 1\ntare = \"magic\"\n"),
            "force.netft.tare = \"magic\": expected one of \"software\", \"hardware\"");
  EXPECT_EQ(error_of("netft", "counts_from_device = true\ncounts_per_force = 1\n"),
            "force.netft.counts_per_force = 1: expected no value when counts_from_device = true");
  EXPECT_EQ(error_of("sim", "noise_force_n = -1\n"), "force.sim.noise_force_n = -1: expected 0..100");
  EXPECT_EQ(error_of("sim", "bias = [1, 2, 3]\n"),
            "force.sim.bias = [1, 2, 3]: expected an array of 6 numbers, each -1000..1000");
  EXPECT_EQ(error_of("sim", "rate_hz = 500\ndropout_rate_hz = 300\n"),
            "force.sim.dropout_rate_hz = 300: expected 0..250");
  const std::string typo = error_of("sim", "rate_hz = 500\nnoise_n = 0.1\n");
  EXPECT_EQ(typo.rfind("force.sim.noise_n: unknown key (known: ", 0), 0u) << typo;
  EXPECT_NE(typo.find("noise_force_n"), std::string::npos) << typo;
  EXPECT_EQ(error_of("jr3", ""),
            "force.backend = \"jr3\": expected one of \"netft\", \"ati_can\", \"robotiq_rtu\", \"robotiq_tcp\", "
            "\"robotiq_stream\", \"sim\", \"replay\"");
  EXPECT_EQ(error_of("replay", "speed = 2\n"), "force.replay.path = (missing): expected a string (required)");
  EXPECT_EQ(force_backends().size(), 7u);
}

TEST(ForceSettings, RequireRateAcceptsFastEnoughSensors) {
  ManualClock clock;
  auto s = sim("rate_hz = 500\n", clock);
  EXPECT_NO_THROW(require_rate(*s, 500, "control.loop_hz"));
  EXPECT_THROW(require_rate(*s, 1000, "control.loop_hz"), Error);
}

TEST(ForceSensorLifecycle, ReadBeforeStartAndAfterStopIsStopped) {
  ManualClock clock;
  auto s = sim("", clock);
  Reading rd;
  EXPECT_EQ(s->read(clock.now_ns() + 1'000'000, rd), ReadStatus::stopped);
  s->start();
  EXPECT_EQ(s->read(clock.now_ns() + 1'000'000, rd), ReadStatus::ok);
  s->stop();
  s->stop();
  EXPECT_EQ(s->read(clock.now_ns() + 1'000'000, rd), ReadStatus::stopped);
  EXPECT_STREQ(to_string(ReadStatus::stale), "stale");
}

}  // namespace
}  // namespace nf::force
