// The daemon's haptic path (daemon/runtime/haptic_path.h) on the sim plant and a ManualClock:
// the control thread's tick as the daemon runs it, with the supervisor's stops injected.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <thread>

#include "daemon/runtime/haptic_path.h"
#include "daemon/sim/plant_contact.h"
#include "common/clock.h"
#include "drivers/haptic/sim_device.h"

namespace nf::rt {
namespace {

using haptic::StopReason;
using haptic::Supervisor;

// The daemon's control loop, reduced: the sensor samples the published contact force, then
// the path ticks. dropout: no sample reaches the path.
struct Rig {
  ManualClock clock{1'000'000'000};
  haptic::PlantSettings ps;
  haptic::SimHapticDevice dev{ps, clock};
  sim::ContactHistory history;
  haptic::ControllerSettings cs;
  haptic::SupervisorSettings ss;
  HapticPath path{dev, cs, ss, &history};
  Program prog;
  std::vector<CalTick> ticks;
  bool dropout = false;
  static constexpr int64_t kDt = 2'000'000;

  Rig() {
    prog.preload = {0, 0, 1};
    prog.engage_s = 2.5;
    haptic::TrajectorySettings t;
    t.df_n = 2;
    t.validation_points = 4;
    prog.add(haptic::make_calibration_trajectory(t), CalPhase::calibration, 0);
    prog.add(haptic::Trajectory({{0, 0, 1}}, 0.5, 0.3, prog.segments.back().traj.points().back(), 20), CalPhase::unload, 0);
  }
  void start() {
    dev.engage();
    path.start(&prog, clock.now_ns());
  }
  // n ticks; the main thread's heartbeat every 10 ticks.
  void run(int n) {
    for (int i = 0; i < n; ++i) {
      clock.advance(kDt);
      const int64_t t = clock.now_ns();
      ForceSample s;
      s.t_ns = t;
      const Eigen::Vector3d f = history.at(t);
      for (int k = 0; k < 3; ++k) s.w[size_t(k)] = f[k];
      if (i % 10 == 0) path.heartbeat(t);
      path.tick(t, dropout ? nullptr : &s);
      CalTick tk;
      while (path.ticks().pop(tk)) ticks.push_back(tk);
    }
  }
  // From the first latched tick: ms until the command is zero, and until landed.
  std::pair<double, double> stop_times() const {
    int64_t latch = 0, zero = 0, landed = 0;
    for (const CalTick& t : ticks) {
      if (!latch && t.sup_state != uint8_t(Supervisor::State::running)) latch = t.t_ns;
      const double u = std::sqrt(t.command[0] * t.command[0] + t.command[1] * t.command[1] + t.command[2] * t.command[2]);
      if (latch && !zero && u == 0) zero = t.t_ns;
      if (latch && !landed && t.phase == CalPhase::done) landed = t.t_ns;
    }
    EXPECT_NE(latch, 0);
    return {1e-6 * double(zero - latch), 1e-6 * double(landed - latch)};
  }
  double max_command_norm_after(int64_t t0) const {
    double m = 0;
    for (const CalTick& t : ticks)
      if (t.t_ns > t0) m = std::max(m, std::hypot(t.command[0], t.command[1], t.command[2]));
    return m;
  }
};

// The break schedule (002: "a few short breaks"): a hold at the preload after every N
// calibration setpoints, counted from setpoint 0 so a resumed run keeps it; none after the
// last calibration setpoint and none among the validation points.
TEST(CalibrationProgram, BreaksAfterEveryNCalibrationSetpointsAndResumeKeepsTheSchedule) {
  ProgramPlan plan;
  plan.preload = {0, 0, 1.0};
  plan.engage_s = 1.0;
  for (int i = 0; i < 10; ++i) plan.cal_points.push_back({0.1 * i, 0, 2.0 + 0.1 * i});
  for (int i = 0; i < 3; ++i) plan.val_points.push_back({0, 0.2 * i, 3.0});
  plan.ramp_s = 0.1;
  plan.hold_s = 0.4;
  plan.rate_n_per_s = 20;
  plan.break_every = 4;
  plan.break_s = 2.0;

  auto phases = [](const Program& p) {
    std::vector<std::pair<CalPhase, int>> v;  // (phase, index_base) of each segment
    for (const auto& s : p.segments) v.emplace_back(s.phase, s.index_base);
    return v;
  };
  using P = std::vector<std::pair<CalPhase, int>>;
  const Program full = make_program(plan);
  EXPECT_EQ(phases(full), (P{{CalPhase::calibration, 0}, {CalPhase::rest, 0}, {CalPhase::calibration, 4},
                             {CalPhase::rest, 0}, {CalPhase::calibration, 8}, {CalPhase::validation, 0},
                             {CalPhase::unload, 0}}));
  // Each break holds the preload for break_s after its ramp; the setpoint after it is the
  // next calibration index.
  const auto& brk = full.segments[1];
  const double mid = brk.start_s + brk.traj.duration_s() - 0.5 * plan.break_s;
  const Program::At a = full.at(mid);
  EXPECT_EQ(a.phase, CalPhase::rest);
  EXPECT_EQ(a.sp, haptic::Trajectory::Phase::hold);
  EXPECT_NEAR((a.force - plan.preload).norm(), 0.0, 1e-12);
  EXPECT_GE(brk.traj.duration_s(), plan.break_s);
  const Program::At after = full.at(full.segments[2].start_s + 1e-6);
  EXPECT_EQ(after.phase, CalPhase::calibration);
  EXPECT_EQ(after.index, 4);
  // Without breaks: 2 s × 2 shorter.
  ProgramPlan none = plan;
  none.break_every = 0;
  const Program nb = make_program(none);
  EXPECT_EQ(phases(nb), (P{{CalPhase::calibration, 0}, {CalPhase::validation, 0}, {CalPhase::unload, 0}}));
  EXPECT_GT(full.duration_s() - nb.duration_s(), 2 * plan.break_s);
  // Resumed after setpoint 5 (done: 0..5): 6, 7, break, 8, 9 — the break still falls after 7.
  ProgramPlan resumed = plan;
  resumed.cal_from = 6;
  EXPECT_EQ(phases(make_program(resumed)), (P{{CalPhase::calibration, 6}, {CalPhase::rest, 0}, {CalPhase::calibration, 8},
                                              {CalPhase::validation, 0}, {CalPhase::unload, 0}}));
  // Resumed exactly at a break boundary: no break first.
  resumed.cal_from = 8;
  EXPECT_EQ(phases(make_program(resumed)),
            (P{{CalPhase::calibration, 8}, {CalPhase::validation, 0}, {CalPhase::unload, 0}}));
  // Every calibration index is flown exactly once, in order.
  std::vector<int> seen;
  for (double t = 0; t < full.duration_s(); t += 0.01) {
    const Program::At x = full.at(t);
    if (x.phase == CalPhase::calibration && (seen.empty() || seen.back() != x.index)) seen.push_back(x.index);
  }
  EXPECT_EQ(seen, (std::vector<int>{0, 1, 2, 3, 4, 5, 6, 7, 8, 9}));
}

TEST(HapticPath, NominalProgramTracksAndLandsWithoutATrip) {
  Rig r;
  r.start();
  const int n = int(std::ceil((r.prog.duration_s() + r.cs.gain_ramp_s + 0.5) * 500));
  r.run(n);
  EXPECT_EQ(r.path.state(), HapticPath::State::landed);
  EXPECT_FALSE(r.path.latched());
  ASSERT_FALSE(r.ticks.empty());
  EXPECT_EQ(r.ticks.back().phase, CalPhase::done);
  // Hold tracking against the plant's true force over the last 100 ms of each hold.
  double e2 = 0;
  size_t k = 0;
  for (const CalTick& t : r.ticks)
    if (t.phase == CalPhase::calibration && t.sp_phase == uint8_t(haptic::Trajectory::Phase::hold)) {
      for (int a = 0; a < 3; ++a) e2 += (t.desired[a] - t.contact[a]) * (t.desired[a] - t.contact[a]);
      ++k;
    }
  ASSERT_GT(k, 100u);
  EXPECT_LT(std::sqrt(e2 / double(k)), 0.1);
  EXPECT_FALSE(r.dev.plant().engaged());
}

TEST(HapticPath, OperatorStopRampsToZeroWithin100msThenLands) {
  Rig r;
  r.start();
  r.run(2500);  // 5 s: inside the grid
  r.path.request_stop();
  const int64_t t_req = r.clock.now_ns();
  r.run(200);
  EXPECT_EQ(r.path.state(), HapticPath::State::landed);
  EXPECT_EQ(r.path.reason(), StopReason::operator_stop);
  const auto [zero_ms, landed_ms] = r.stop_times();
  EXPECT_LE(zero_ms, 100.0 + 2.0);
  EXPECT_LE(landed_ms, 100.0 + 2.0);
  EXPECT_EQ(r.max_command_norm_after(t_req + 104'000'000), 0.0);
  EXPECT_FALSE(r.dev.plant().engaged());
}

TEST(HapticPath, SensorDropoutStopsSafelyAndClearWaitsForTheSensor) {
  Rig r;
  r.start();
  r.run(2500);
  r.dropout = true;
  r.run(200);
  EXPECT_EQ(r.path.reason(), StopReason::sensor_stale);
  EXPECT_TRUE(r.path.latched());
  const auto [zero_ms, landed_ms] = r.stop_times();
  EXPECT_LE(zero_ms, 102.0);
  EXPECT_LE(landed_ms, 102.0);
  // Clear is refused while the sensor is still silent...
  uint64_t g = r.path.clear_generation();
  r.path.request_clear();
  r.run(2);
  ASSERT_NE(r.path.clear_generation(), g);
  EXPECT_EQ(r.path.clear_result(), Supervisor::ClearResult::condition_persists);
  EXPECT_TRUE(r.path.latched());
  // ...and granted once samples flow again.
  r.dropout = false;
  r.run(5);
  g = r.path.clear_generation();
  r.path.request_clear();
  r.run(2);
  ASSERT_NE(r.path.clear_generation(), g);
  EXPECT_EQ(r.path.clear_result(), Supervisor::ClearResult::cleared);
  EXPECT_FALSE(r.path.latched());
  r.path.request_release();
  r.run(2);
  EXPECT_EQ(r.path.state(), HapticPath::State::idle);
}

TEST(HapticPath, ExceptionInTheControlPathStopsSafely) {
  Rig r;
  r.start();
  r.run(3000);
  r.path.inject_exception();
  r.run(200);
  EXPECT_EQ(r.path.reason(), StopReason::exception);
  EXPECT_NE(std::string(r.path.reason_text()).find("injected exception"), std::string::npos);
  const auto [zero_ms, landed_ms] = r.stop_times();
  EXPECT_LE(zero_ms, 102.0);
  EXPECT_LE(landed_ms, 102.0);
  EXPECT_FALSE(r.dev.plant().engaged());
}

TEST(HapticPath, MainThreadSilenceTripsTheHeartbeatRule) {
  Rig r;
  r.start();
  r.run(2500);
  // No heartbeat: tick by hand.
  for (int i = 0; i < 400; ++i) {
    r.clock.advance(Rig::kDt);
    ForceSample s;
    s.t_ns = r.clock.now_ns();
    const Eigen::Vector3d f = r.history.at(s.t_ns);
    for (int k = 0; k < 3; ++k) s.w[size_t(k)] = f[k];
    r.path.tick(s.t_ns, &s);
    CalTick tk;
    while (r.path.ticks().pop(tk)) r.ticks.push_back(tk);
  }
  EXPECT_EQ(r.path.reason(), StopReason::heartbeat);
  EXPECT_EQ(r.path.state(), HapticPath::State::landed);
}

}  // namespace
}  // namespace nf::rt
