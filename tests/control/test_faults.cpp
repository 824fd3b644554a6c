// Fault injection into the closed sim loop, one test per supervisor rule: the fault is
// injected while the loop holds a force, and the commanded-force trace must go to zero
// within 100 ms of the latch (linearly, never rising), the device must then land, the
// reason must be latched with its values, and clear() must be refused while the condition
// persists and accepted once it has gone.
#include <cmath>
#include <cstring>
#include <functional>

#include <gtest/gtest.h>

#include "drivers/haptic/faults.h"
#include "control/sim_loop.h"

namespace nf::haptic {
namespace {

const Eigen::Vector3d kHold(1.0, 0.5, 4.0);  // N

struct Scenario {
  StopReason reason;
  const char* text;          // a substring of the latched reason text
  double detect_within_s;    // from the injection to the latch
  std::function<void(SimLoop&, int tick)> inject;   // called every tick from the injection on
  std::function<void(SimLoop&, int tick)> persist;  // keeps the condition after the stop
                                                    // (null: nothing persists, e.g. an exception)
  std::function<void(SimLoop&)> remove;             // makes it go away
};

void run_scenario(const Scenario& sc, SimLoopSettings s = {}) {
  SimLoop loop(s);
  loop.engage(false);
  approach(loop, kHold);
  ASSERT_EQ(loop.supervisor().state(), Supervisor::State::running) << loop.supervisor().reason_text();
  ASSERT_NEAR((loop.plant().contact_force() - kHold).norm(), 0, 0.05);

  const double t_inject = loop.now_s();
  std::vector<LoopTick> tr;
  for (int i = 0; i < 600 && loop.supervisor().state() == Supervisor::State::running; ++i) {
    sc.inject(loop, i);
    tr.push_back(loop.step(kHold));
  }
  ASSERT_NE(loop.supervisor().state(), Supervisor::State::running) << "never latched";
  const double t_latch = 1e-9 * static_cast<double>(loop.supervisor().latched_t_ns());
  EXPECT_EQ(loop.supervisor().reason(), sc.reason) << loop.supervisor().reason_text();
  EXPECT_NE(std::strstr(loop.supervisor().reason_text(), sc.text), nullptr) << loop.supervisor().reason_text();
  EXPECT_GE(t_latch, t_inject);
  EXPECT_LE(t_latch - t_inject, sc.detect_within_s + 1e-9);
  EXPECT_EQ(loop.supervisor().clear(), Supervisor::ClearResult::still_ramping);

  // 150 ms more with the fault still there.
  for (int i = 0; i < 75; ++i) {
    sc.inject(loop, static_cast<int>(tr.size()));
    tr.push_back(loop.step(kHold));
  }
  const double f0 = tr[static_cast<size_t>(std::lround((t_latch - t_inject) / loop.dt_s()))].command.norm();
  double prev = INFINITY, t_zero = -1, t_land = -1;
  for (const LoopTick& t : tr) {
    if (t.t_s < t_latch - 1e-9) continue;
    const double n = t.command.norm();
    EXPECT_LE(n, prev + 1e-12) << "command rose at t = " << t.t_s;
    EXPECT_LE(n, f0 * std::max(0.0, 1 - (t.t_s - t_latch) / 0.1) + 1e-9) << "not on the linear ramp at " << t.t_s;
    prev = n;
    if (n == 0 && t_zero < 0) t_zero = t.t_s;
    if (!t.engaged && t_land < 0) t_land = t.t_s;
    if (t_land >= 0) {
      EXPECT_FALSE(t.engaged) << "re-engaged at " << t.t_s;
    }
  }
  ASSERT_GE(t_zero, 0) << "command never reached zero";
  EXPECT_LE(t_zero - t_latch, 0.1 + 1e-9);
  ASSERT_GE(t_land, 0) << "never disengaged";
  EXPECT_GE(t_land, t_zero);                     // lands only once the force is zero
  EXPECT_LE(t_land - t_latch, 0.1 + 1e-9);
  EXPECT_EQ(loop.supervisor().state(), Supervisor::State::stopped);

  for (const LoopTick& t : tr) EXPECT_TRUE(loop.supervisor().admissible(t.command)) << "out-of-limit output at " << t.t_s;

  if (sc.persist) {
    for (int i = 0; i < 10; ++i) {
      sc.persist(loop, i);
      loop.step(Eigen::Vector3d::Zero());
    }
    EXPECT_EQ(loop.supervisor().clear(), Supervisor::ClearResult::condition_persists) << loop.supervisor().clear_text();
    EXPECT_NE(std::strstr(loop.supervisor().clear_text(), to_string(sc.reason)), nullptr)
        << loop.supervisor().clear_text();
    EXPECT_EQ(loop.supervisor().state(), Supervisor::State::stopped);
  }
  sc.remove(loop);
  loop.run(Eigen::Vector3d::Zero(), 0.02);
  EXPECT_EQ(loop.supervisor().clear(), Supervisor::ClearResult::cleared) << loop.supervisor().clear_text();
}

void stays(SimLoop&, int) {}  // the injection itself persists

TEST(HapticFaults, CommandedFzAboveTheCeiling) {
  // A drifting bug adding 25 N/s: clamped at fz_max (the output stays legal, checked for
  // every tick) until it is beyond it by more than the tolerance.
  run_scenario({StopReason::command_fz, "> fz_max_n 10 N + tolerance 0.5 N", 1.0,
                [](SimLoop& l, int i) { l.inject_command_offset({0, 0, 0.05 * i}); },
                [](SimLoop& l, int) { l.inject_command_offset({0, 0, 12}); },
                [](SimLoop& l) { l.inject_command_offset(Eigen::Vector3d::Zero()); }});
}

TEST(HapticFaults, CommandedShearOutsideTheCone) {
  run_scenario({StopReason::command_shear, "mu 1 * fz", 1.0,
                [](SimLoop& l, int i) { l.inject_command_offset({0.05 * i, 0, 0}); },
                [](SimLoop& l, int) { l.inject_command_offset({6, 0, 0}); },
                [](SimLoop& l) { l.inject_command_offset(Eigen::Vector3d::Zero()); }});
}

TEST(HapticFaults, CommandChangingTooFast) {
  run_scenario({StopReason::command_rate, "N/s > rate_abort_n_per_s 2000 N/s", 0.002,
                [](SimLoop& l, int) { l.inject_command_offset({0, 0, 5}); },  // 5 N in one tick
                [](SimLoop& l, int i) { l.inject_command_offset({0, 0, (i % 2) ? 5.0 : 0.0}); },  // oscillating
                [](SimLoop& l) { l.inject_command_offset(Eigen::Vector3d::Zero()); }});
}

TEST(HapticFaults, NonFiniteCommand) {
  run_scenario({StopReason::invalid_command, "commanded force is not finite", 0.002,
                [](SimLoop& l, int) { l.inject_command_offset({0, NAN, 0}); }, stays,
                [](SimLoop& l) { l.inject_command_offset(Eigen::Vector3d::Zero()); }});
}

TEST(HapticFaults, MeasuredForceAboveTheAbortThreshold) {
  // The subject pushes the finger 3 mm down onto the plate.
  run_scenario({StopReason::measured_force, "> abort_fz_n 12 N", 0.01,
                [](SimLoop& l, int) { l.plant().set_finger_offset({0, 0, -0.003}); },
                [](SimLoop& l, int) { l.plant().set_finger_offset({0, 0, -0.012}); },  // on the landed plate
                [](SimLoop& l) { l.plant().set_finger_offset(Eigen::Vector3d::Zero()); }});
}

TEST(HapticFaults, StaleForceSensor) {
  // 3 samples of 2 ms: latched on the first tick more than 6 ms after the last sample.
  run_scenario({StopReason::sensor_stale, "(> 3 samples of 2.00 ms)", 0.008,
                [](SimLoop& l, int) { l.freeze_sensor(true); }, stays,
                [](SimLoop& l) { l.freeze_sensor(false); }});
}

TEST(HapticFaults, DeviceFaultBits) {
  run_scenario({StopReason::device_fault, "device faults 0x2 (coil_overtemp)", 0.004,
                [](SimLoop& l, int) { l.plant().inject_faults(kFaultCoilOvertemp); }, stays,
                [](SimLoop& l) { l.plant().clear_faults(); }});
}

TEST(HapticFaults, FlotorLeavesTheWorkspace) {
  // The finger drifts away from the plate at 25 mm/s; the controller follows it, holding the
  // force, until the flotor leaves the workspace box (+6 mm). Landing puts the flotor on its
  // stop inside the box, so here the condition goes with the landing (that clear() is refused
  // while a position stays outside is test_haptic_supervisor's EachRule... workspace case).
  run_scenario({StopReason::workspace, "outside the workspace [-8.00, 6.00] mm", 0.3,
                [](SimLoop& l, int i) { l.plant().set_finger_offset({0, 0, 0.00005 * i}); }, nullptr,
                [](SimLoop& l) { l.plant().set_finger_offset(Eigen::Vector3d::Zero()); }});
}

TEST(HapticFaults, PlateSlipsOnTheFinger) {
  // The skin turns slippery (pad–plate friction 1.0 → 0.15) while 1.1 N of shear is held
  // at fz 4 N: the pad slips, the controller keeps pushing and the plate slides sideways.
  // The slip rule latches at 4 mm, before the workspace box (8 mm) would. Landing ends the
  // contact, so nothing persists.
  run_scenario({StopReason::slip, "sideways since contact (> slip_distance_m 4.00 mm)", 0.3,
                [](SimLoop& l, int) { l.plant().set_friction(0.15); }, nullptr,
                [](SimLoop& l) { l.plant().set_friction(1.0); }});
}

TEST(HapticFaults, MainThreadHeartbeatStops) {
  SimLoopSettings s;
  s.supervisor.heartbeat_timeout_s = 0.2;
  run_scenario({StopReason::heartbeat, "(> 200.0 ms)", 0.2 + 0.002,
                [](SimLoop& l, int) { l.stop_heartbeat(true); }, stays,
                [](SimLoop& l) { l.stop_heartbeat(false); }},
               s);
}

TEST(HapticFaults, ExceptionInTheControlPath) {
  run_scenario({StopReason::exception, "exception in the control path: injected controller failure", 0.0,
                [](SimLoop& l, int i) {
                  if (i == 0) l.throw_in_controller("injected controller failure");
                },
                nullptr,  // nothing persists: clear() is accepted once the ramp is over
                [](SimLoop&) {}});
}

TEST(HapticFaults, EmergencyStopButton) {
  run_scenario({StopReason::emergency_stop, "emergency stop input active", 0.002,
                [](SimLoop& l, int) { l.set_estop(true); }, stays, [](SimLoop& l) { l.set_estop(false); }});
}

TEST(HapticFaults, OperatorStopNeedsOnlyAnExplicitClear) {
  SimLoop loop{SimLoopSettings{}};
  loop.engage(false);
  approach(loop, kHold);
  loop.supervisor().request_stop();
  loop.run(kHold, 0.12);
  EXPECT_EQ(loop.supervisor().reason(), StopReason::operator_stop);
  EXPECT_FALSE(loop.plant().engaged());
  EXPECT_EQ(loop.step(kHold).command, Eigen::Vector3d::Zero());  // stays stopped until cleared
  EXPECT_EQ(loop.supervisor().clear(), Supervisor::ClearResult::cleared);
}

}  // namespace
}  // namespace nf::haptic
