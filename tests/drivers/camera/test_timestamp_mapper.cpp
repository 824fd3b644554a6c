// TimestampMapper on synthetic data with known truth: device clock with offset and
// drift, host stamps = truth + constant latency + injected one-sided jitter.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "drivers/camera/timestamp_mapper.h"
#include "common/error.h"

namespace nf::camera {
namespace {

struct Synthetic {
  double drift_ppm = 0;
  int64_t offset_ns = 0;      // host = offset + (1 + drift) * device
  int64_t latency_ns = 0;     // constant floor under the jitter
  double p_spike = 0;         // probability of a large delay (a sleep in the delivery path)
  double spike_max_ms = 20;
  double base_jitter_ms = 0;  // exponential mean of small scheduling noise
  unsigned seed = 1;
};

// Returns the worst |mapped - truth| after warm-up frames.
double worst_error_ms(const Synthetic& s, int frames, int warmup, TimestampMapper& m,
                      double* host_worst_ms = nullptr) {
  std::mt19937_64 rng(s.seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::exponential_distribution<double> ex(s.base_jitter_ms > 0 ? 1.0 / s.base_jitter_ms : 1.0);
  const int64_t d0 = 1'700'000'000'000'000'000;  // a wall-clock-like device epoch
  double worst = 0, host_worst = 0;
  for (int i = 0; i < frames; ++i) {
    const int64_t device = d0 + int64_t(i) * 33'333'333;
    const double truth = double(s.offset_ns) + double(device - d0) * (1 + s.drift_ppm * 1e-6);
    double delay_ms = s.base_jitter_ms > 0 ? ex(rng) : 0;
    if (u(rng) < s.p_spike) delay_ms += u(rng) * s.spike_max_ms;
    const int64_t host = int64_t(truth) + s.latency_ns + int64_t(delay_ms * 1e6);
    const int64_t mapped = m.update(device, host) - s.latency_ns;
    if (i >= warmup) {
      worst = std::max(worst, std::abs(double(mapped) - truth) * 1e-6);
      host_worst = std::max(host_worst, std::abs(double(host - s.latency_ns) - truth) * 1e-6);
    }
  }
  if (host_worst_ms) *host_worst_ms = host_worst;
  return worst;
}

TEST(TimestampMapper, ExactDataMapsExactly) {
  TimestampMapper m;
  Synthetic s;
  s.offset_ns = 5'000'000'000;
  EXPECT_LT(worst_error_ms(s, 600, 0, m), 1e-6);
  EXPECT_TRUE(m.fit().ready);
  EXPECT_NEAR(m.fit().drift_ppm, 0, 1e-6);
}

TEST(TimestampMapper, RecoversDriftAndIgnoresHeavyJitter) {
  TimestampMapper m;
  Synthetic s;
  s.drift_ppm = 80;              // a cheap crystal
  s.offset_ns = -123'456'789;
  s.latency_ns = 2'000'000;
  s.base_jitter_ms = 0.3;        // scheduling noise on every frame
  s.p_spike = 0.15;              // 15 % of frames delayed by up to 20 ms
  double host_worst = 0;
  const double worst = worst_error_ms(s, 30 * 120, 60, m, &host_worst);
  std::printf("[ measure  ] synthetic 120 s, 80 ppm drift, 0.3 ms exp + 15%% spikes to 20 ms: "
              "mapped max error %.3f ms (host stamps up to %.3f ms off); drift %.2f ppm, "
              "residual %lld ns, jitter p50 %lld ns\n",
              worst, host_worst, m.fit().drift_ppm, (long long)m.fit().residual_ns,
              (long long)m.fit().jitter_p50_ns);
  EXPECT_LT(worst, 0.5);
  EXPECT_GT(host_worst, 10.0);
  EXPECT_NEAR(m.fit().drift_ppm, 80, 5);
  EXPECT_GT(m.fit().jitter_p50_ns, 100'000);
}

TEST(TimestampMapper, OneBadBlockOfEarlyStampsDoesNotMoveTheFit) {
  // Ten frames whose host stamps are 3 ms too *early* (impossible for arrival stamps,
  // e.g. a glitched device timestamp): the median of block minima ignores them.
  TimestampMapper m;
  const int64_t period = 33'333'333;
  double worst_after = 0;
  for (int i = 0; i < 900; ++i) {
    const int64_t d = int64_t(i) * period;
    int64_t h = d + 1'000'000;
    if (i >= 400 && i < 410) h -= 3'000'000;
    const int64_t mapped = m.update(d, h);
    if (i >= 410) worst_after = std::max(worst_after, std::abs(double(mapped - (d + 1'000'000))));
  }
  EXPECT_LT(worst_after, 0.05e6);
  EXPECT_EQ(m.fit().resets, 0u);
}

TEST(TimestampMapper, DeviceClockJumpResetsTheFit) {
  TimestampMapper m;
  for (int i = 0; i < 300; ++i) m.update(int64_t(i) * 33'333'333, 10'000'000'000 + int64_t(i) * 33'333'333);
  // Camera power-cycled: its clock restarts near zero.
  const int64_t mapped = m.update(1'000, 10'000'000'000 + 300 * 33'333'333LL);
  EXPECT_EQ(m.fit().resets, 1u);
  EXPECT_EQ(mapped, 10'000'000'000 + 300 * 33'333'333LL);
  EXPECT_FALSE(m.fit().ready);
}

TEST(TimestampMapper, SlopeWaitsForABaselineAndIsBounded) {
  TimestampMapperConfig cfg;
  cfg.block_frames = 10;
  cfg.blocks = 8;
  cfg.min_slope_blocks = 3;
  TimestampMapper m(cfg);
  for (int i = 0; i < 29; ++i) m.update(i * 1000, i * 1000);
  EXPECT_FALSE(m.fit().ready);
  m.update(29'000, 29'000);
  EXPECT_TRUE(m.fit().ready);

  // Data that claims 5000 ppm: the slope stops at the physical bound.
  TimestampMapper b;
  for (int i = 0; i < 600; ++i) b.update(int64_t(i) * 33'333'333, int64_t(double(i) * 33'333'333 * 1.005));
  EXPECT_NEAR(b.fit().drift_ppm, 200, 1e-6);
}

TEST(TimestampMapper, RefusesBadConfig) {
  const auto with = [](auto f) {
    TimestampMapperConfig c;
    f(c);
    return c;
  };
  EXPECT_THROW(TimestampMapper(with([](auto& c) { c.block_frames = 0; })), Error);
  EXPECT_THROW(TimestampMapper(with([](auto& c) { c.blocks = 1; })), Error);
  EXPECT_THROW(TimestampMapper(with([](auto& c) { c.min_slope_blocks = 30; })), Error);
  EXPECT_THROW(TimestampMapper(with([](auto& c) { c.max_drift_ppm = -1; })), Error);
  EXPECT_THROW(TimestampMapper(with([](auto& c) { c.jump_ns = 0; })), Error);
}

}  // namespace
}  // namespace nf::camera
