// The closed loop on the sim plant at 500 Hz, stepped with an explicit dt: the issue's
// figures (98% settling <= 0.2 s for 1 N steps across the cone, overshoot <= 10%, hold-phase
// RMS <= 0.05 N), the bumpless engage, determinism, and that nominal calibration runs never
// trip the supervisor.
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "control/sim_loop.h"

namespace nf::haptic {
namespace {

TEST(HapticClosedLoop, OneNewtonStepsAcrossTheConeSettleIn200msWithin10PercentOvershoot) {
  const SimLoopSettings s;
  const TrajectorySettings cone;  // mu 0.8, fz 1..8 N, fs_max 3 N
  const auto cases = cone_step_cases(cone);
  ASSERT_GE(cases.size(), 150u);
  const auto r = measure_steps(s, cases);
  std::vector<double> settle[3], over[3];
  for (const StepResponse& x : r) {
    EXPECT_TRUE(x.settled) << x.from.transpose() << " -> " << x.to.transpose();
    EXPECT_LE(x.settling_s, 0.2) << x.from.transpose() << " -> " << x.to.transpose();
    EXPECT_LE(x.overshoot, 0.10) << x.from.transpose() << " -> " << x.to.transpose();
    settle[x.axis].push_back(x.settling_s);
    over[x.axis].push_back(x.overshoot);
  }
  for (int a = 0; a < 3; ++a)
    std::printf("axis %c: %zu steps, 98%% settling median %.0f ms max %.0f ms, overshoot median %.1f%% max %.1f%%\n",
                "xyz"[a], settle[a].size(), 1e3 * median(settle[a]), 1e3 * max_of(settle[a]), 100 * median(over[a]),
                100 * max_of(over[a]));
}

TEST(HapticClosedLoop, HoldPhaseRmsTrackingErrorOnOneNewtonGridsIsBelow50mN) {
  const SimLoopSettings s;
  for (const char* grid : {"cartesian", "cylindrical"}) {
    TrajectorySettings t;  // 002: 0.1 s ramp, 0.4 s hold
    t.grid = grid;
    t.df_n = 1.0;
    t.theta_step_deg = 60;  // ring chords up to 2·3 N·sin 30° = 3 N:
    t.ramp_rate_max_n_per_s = s.controller.setpoint_rate_n_per_s;  // those ramps take longer
    const Trajectory traj = make_calibration_trajectory(t);
    const HoldTracking h = measure_holds(s, traj);
    ASSERT_EQ(h.rms_n.size(), traj.size());
    std::printf("%s, %zu holds: RMS median %.1f mN max %.1f mN\n", grid, traj.size(), 1e3 * median(h.rms_n),
                1e3 * max_of(h.rms_n));
    for (size_t i = 0; i < h.rms_n.size(); ++i) EXPECT_LE(h.rms_n[i], 0.05) << grid << " setpoint " << i;
  }
}

TEST(HapticClosedLoop, EngageIsBumplessAndTheLoopTracksAfterTheRamp) {
  SimLoop loop{SimLoopSettings{}};
  loop.engage();  // 2 s gain ramp
  std::vector<LoopTick> tr;
  // Press to 2 N during the ramp, as a run does.
  for (int i = 1; i <= 500; ++i) tr.push_back(loop.step(Eigen::Vector3d(0, 0, 2.0 * i / 500)));
  loop.run(Eigen::Vector3d(0, 0, 2), 3.0, &tr);
  double max_step = 0;
  for (size_t i = 1; i < tr.size(); ++i) max_step = std::max(max_step, (tr[i].command - tr[i - 1].command).norm());
  EXPECT_LE(max_step, 0.1);  // no jump: at most 50 N/s at any tick
  EXPECT_EQ(loop.controller().mode(), Controller::Mode::engaged);
  EXPECT_NEAR(tr.back().contact.z(), 2, 0.05);
  EXPECT_EQ(loop.supervisor().state(), Supervisor::State::running);
  // Bumpless disengage: the force goes to zero smoothly, then the device lands.
  loop.disengage();
  tr.clear();
  loop.run(Eigen::Vector3d(0, 0, 2), 2.2, &tr);
  max_step = 0;
  for (size_t i = 1; i < tr.size(); ++i) max_step = std::max(max_step, (tr[i].command - tr[i - 1].command).norm());
  EXPECT_LE(max_step, 0.1);
  EXPECT_FALSE(tr.back().engaged);
  EXPECT_EQ(tr.back().contact, Eigen::Vector3d::Zero());
}

TEST(HapticClosedLoop, RunsAreExactlyRepeatable) {
  TrajectorySettings t;
  t.fz_max_n = 3;
  const Trajectory traj = make_calibration_trajectory(t);
  std::vector<LoopTick> a, b;
  for (auto* tr : {&a, &b}) {
    SimLoop loop{SimLoopSettings{}};
    loop.engage(false);
    approach(loop, traj.setpoint_at(-1).force_n);
    loop.run(traj, tr);
  }
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].command, b[i].command) << i;
    ASSERT_EQ(a[i].contact, b[i].contact) << i;
  }
}

TEST(HapticClosedLoop, NominalCalibrationRunsNeverTripTheSupervisor) {
  for (const char* grid : {"cartesian", "cylindrical"}) {
    TrajectorySettings t;  // the default 0.75 N grid, 002's 0.1 s ramp + 0.4 s hold
    t.grid = grid;
    const Trajectory traj = make_calibration_trajectory(t);
    SimLoop loop{SimLoopSettings{}};
    for (const auto& p : traj.points()) ASSERT_TRUE(loop.supervisor().admissible(p)) << p.transpose();
    loop.engage();
    approach(loop, traj.setpoint_at(-1).force_n);
    loop.run(traj);
    EXPECT_EQ(loop.supervisor().state(), Supervisor::State::running) << grid << ": " << loop.supervisor().reason_text();
    EXPECT_TRUE(loop.plant().engaged());
  }
}

}  // namespace
}  // namespace nf::haptic
