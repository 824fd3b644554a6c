// A calibration run's force tracking (daemon/offline/tracking.h) on synthesized tick logs
// whose settling, overshoot and hold error are known exactly.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "daemon/offline/tracking.h"
#include "common/error.h"

namespace nf::offline {
namespace {

namespace fs = std::filesystem;
constexpr int64_t kTick = 2'000'000;  // 500 Hz

struct LogWriter {
  std::vector<TickRow> rows;
  int64_t t = 1'000'000'000;
  // n ticks of (phase, index, hold?) with desired d and force f(k) (truth and measured).
  template <class F>
  void add(TickRow::Phase ph, int idx, bool hold, Eigen::Vector3d d, int n, F f, bool running = true) {
    for (int k = 0; k < n; ++k, t += kTick) {
      TickRow r;
      r.t_ns = t;
      r.phase = ph;
      r.index = idx;
      r.hold = hold;
      r.running = running;
      const Eigen::Vector3d v = f(k);
      for (int a = 0; a < 3; ++a) r.desired[a] = float(d[a]), r.truth[a] = float(v[a]), r.measured[a] = float(v[a]);
      rows.push_back(r);
    }
  }
};

using P = TickRow::Phase;

// Engage at (0,0,1); setpoint 0 → (0,0,2): first-order approach, τ = 30 ms;
// setpoint 1 → (1,0,2): at `from` for 20 ms, 5 % beyond the target for 40 ms, then on it,
// with the measured force 10 mN off in x during the hold; then unload.
LogWriter standard_run() {
  LogWriter w;
  const Eigen::Vector3d pre(0, 0, 1), a(0, 0, 2), b(1, 0, 2);
  w.add(P::other, 0, true, pre, 100, [&](int) { return pre; });
  const double tau = 0.030;
  w.add(P::calibration, 0, false, a, 50, [&](int k) { return Eigen::Vector3d(a - (a - pre) * std::exp(-k * 0.002 / tau)); });
  w.add(P::calibration, 0, true, a, 200, [&](int k) { return Eigen::Vector3d(a - (a - pre) * std::exp(-(k + 50) * 0.002 / tau)); });
  w.add(P::calibration, 1, false, b, 50, [&](int k) {
    if (k < 10) return a;
    if (k < 30) return Eigen::Vector3d(a + 1.05 * (b - a));
    return b;
  });
  w.add(P::calibration, 1, true, b, 200, [&](int) { return b; });
  for (size_t k = w.rows.size() - 200; k < w.rows.size(); ++k) w.rows[k].measured[0] += 0.010f;
  w.add(P::other, 0, false, pre, 100, [&](int) { return pre; });
  return w;
}

TEST(Tracking, SettlingOvershootAndHoldErrorOfKnownResponses) {
  const LogWriter w = standard_run();
  const TrackingSummary s = analyse_tracking(w.rows);
  ASSERT_TRUE(s.truth);
  ASSERT_EQ(s.setpoints.size(), 2u);
  const SetpointTracking& s0 = s.setpoints[0];
  EXPECT_EQ(s0.index, 0);
  EXPECT_NEAR(s0.step_n, 1.0, 1e-6);
  // |e| = exp(−t/τ) ≤ 0.02 from t = τ ln 50 = 117.4 ms: the first tick at or after it, 118 ms.
  EXPECT_NEAR(s0.settling_s, 0.118, 1e-9);
  EXPECT_NEAR(s0.overshoot, 0.0, 1e-6);
  EXPECT_LT(s0.hold_rms_n, 0.02);
  const SetpointTracking& s1 = s.setpoints[1];
  EXPECT_NEAR((s1.from - Eigen::Vector3d(0, 0, 2)).norm(), 0, 1e-6);
  EXPECT_NEAR(s1.settling_s, 0.060, 1e-9);  // in the band from tick 30 on
  EXPECT_NEAR(s1.overshoot, 0.05, 1e-6);
  EXPECT_NEAR(s1.hold_rms_n, 0.010, 1e-6);
  EXPECT_NEAR(s1.hold_rms_truth_n, 0.0, 1e-6);
  EXPECT_NEAR(s.settling_max_s, 0.118, 1e-9);
  EXPECT_NEAR(s.overshoot_max, 0.05, 1e-6);
  EXPECT_EQ(s.unsettled, 0);
  const std::string t = tracking_table(s);
  EXPECT_NE(t.find("| 98 % settling [ms] | 89 |"), std::string::npos) << t;  // median of 118 and 60
  EXPECT_NE(t.find("2 setpoints"), std::string::npos) << t;
}

TEST(Tracking, WithoutTruthTheMeasuredForceIsJudgedWithAFloor) {
  LogWriter w = standard_run();
  for (auto& r : w.rows) r.truth[0] = r.truth[1] = r.truth[2] = NAN;
  // 25 mN of alternating "sensor noise" on fz: inside a 50 mN floor, outside 2 % of 1 N.
  for (size_t k = 0; k < w.rows.size(); ++k) w.rows[k].measured[2] += (k % 2 ? 0.025f : -0.025f);
  const TrackingSummary s = analyse_tracking(w.rows, 0.05);
  EXPECT_FALSE(s.truth);
  ASSERT_EQ(s.setpoints.size(), 2u);
  EXPECT_EQ(s.unsettled, 0);
  // In the 50 mN band once exp(−t/τ) + 25 mN ≤ 50 mN: t ≥ τ ln 40 = 110.7 ms (vs 117.4 ms
  // for 2 % on the truth).
  EXPECT_GE(s.setpoints[0].settling_s, 0.108);  // the tick after the last +25 mN tick before 110.7 ms
  EXPECT_LE(s.setpoints[0].settling_s, 0.1145);
  const TrackingSummary tight = analyse_tracking(w.rows, 0.0);
  EXPECT_EQ(tight.unsettled, 2);  // 25 mN of noise never stays within 20 mN
}

TEST(Tracking, ASetpointTheSupervisorStoppedIsNotCounted) {
  LogWriter w;
  const Eigen::Vector3d pre(0, 0, 1), a(0, 0, 2);
  w.add(P::other, 0, true, pre, 50, [&](int) { return pre; });
  w.add(P::calibration, 0, true, a, 100, [&](int) { return a; });
  w.add(P::calibration, 1, true, a, 20, [&](int) { return a; });
  w.add(P::calibration, 1, true, a, 20, [&](int) { return a; }, /*running=*/false);
  w.add(P::other, 0, false, Eigen::Vector3d::Zero(), 10, [&](int) { return Eigen::Vector3d::Zero(); }, false);
  const TrackingSummary s = analyse_tracking(w.rows);
  ASSERT_EQ(s.setpoints.size(), 1u);
  EXPECT_EQ(s.setpoints[0].index, 0);
}

fs::path temp_dir() {
  fs::path d = fs::temp_directory_path() / ("nf-tracking-" + std::to_string(getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

TEST(Tracking, ReadsTheTickLogAndNamesABadValue) {
  const fs::path d = temp_dir();
  const std::string header =
      "t_ns,phase,index,sp_phase,fd_x,fd_y,fd_z,u_x,u_y,u_z,fm_x,fm_y,fm_z,ft_x,ft_y,ft_z,supervisor,engaged\n";
  {
    std::ofstream f(d / "ok.ticks.csv");
    f << header << "100,engage,0,1,0,0,1,0,0,1.1,0.01,0,0.99,nan,nan,nan,running,1\n"
      << "102,calibration,3,0,0.5,0,2,0.4,0,2,0.5,0,1.9,0.5,0,1.95,running,1\n"
      << "104,done,-1,2,0,0,0,0,0,0,0,0,0,0,0,0,landed,0\n";
  }
  const auto rows = read_tick_log(d / "ok.ticks.csv");
  ASSERT_EQ(rows.size(), 3u);
  EXPECT_EQ(rows[1].phase, TickRow::Phase::calibration);
  EXPECT_EQ(rows[1].index, 3);
  EXPECT_FALSE(rows[1].hold);
  EXPECT_TRUE(rows[0].hold);
  EXPECT_FLOAT_EQ(rows[1].measured[2], 1.9f);
  EXPECT_TRUE(std::isnan(rows[0].truth[0]));
  EXPECT_FALSE(rows[2].running);
  {
    std::ofstream f(d / "bad.ticks.csv");
    f << header << "100,engage,0,1,0,0,1,0,0,1.1,0.01,0,0.99,nan,nan,nan,running,1\n"
      << "102,calibration,3,0,0.5,0,2,0.4,0,2,0.5,0,x1.9,0.5,0,1.95,running,1\n";
  }
  try {
    read_tick_log(d / "bad.ticks.csv");
    FAIL() << "no error";
  } catch (const Error& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("bad.ticks.csv:3"), std::string::npos) << m;
    EXPECT_NE(m.find("'fm_z'"), std::string::npos) << m;
    EXPECT_NE(m.find("'x1.9'"), std::string::npos) << m;
  }
  {
    std::ofstream f(d / "hdr.ticks.csv");
    f << "t,phase\n";
  }
  EXPECT_THROW(read_tick_log(d / "hdr.ticks.csv"), Error);
  EXPECT_THROW(read_tick_log(d / "missing.ticks.csv"), Error);
  fs::remove_all(d);
}

TEST(Tracking, WritesThePlots) {
  const fs::path d = temp_dir();
  const LogWriter w = standard_run();
  write_tracking_plots(d, w.rows, analyse_tracking(w.rows), 1.0);
  for (const char* f : {"tracking.png", "tracking_zoom.png", "setpoints.png"}) {
    const cv::Mat img = cv::imread((d / f).string());
    ASSERT_FALSE(img.empty()) << f;
    EXPECT_GT(img.cols, 400) << f;
  }
  fs::remove_all(d);
}

}  // namespace
}  // namespace nf::offline
