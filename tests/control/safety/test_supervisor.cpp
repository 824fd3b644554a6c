// The supervisor on its own (this binary links nf_safety only: no controller): the
// clamps that apply without a violation, each rule's latch and text on synthetic inputs,
// the ramp to zero and disengage, clear() semantics, and settings validation. The same
// rules injected into the closed sim loop are in test_haptic_faults.cpp.
#include <cmath>
#include <cstring>
#include <thread>

#include <gtest/gtest.h>

#include "control/safety/supervisor.h"
#include "common/error.h"

namespace nf::haptic {
namespace {

constexpr int64_t kTick = 2'000'000;  // 500 Hz

std::string error_of(const std::string& toml_text) {
  try {
    parse_supervisor_settings(toml::parse(toml_text));
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

// A healthy tick at k·2 ms with command u.
SupervisorInput healthy(int64_t k, const Eigen::Vector3d& u) {
  SupervisorInput in;
  in.t_ns = k * kTick;
  in.command_n = u;
  in.measured_n = u;
  in.measured_t_ns = in.t_ns;
  return in;
}

// Runs the supervisor to a steady output u from k = 0; returns the next k.
int64_t settle(Supervisor& s, const Eigen::Vector3d& u) {
  s.reset(0);
  int64_t k = 0;
  for (; k < 200; ++k) {
    s.heartbeat(k * kTick);
    s.step(healthy(k, u));
  }
  return k;
}

TEST(HapticSupervisor, ClampsApplyWithoutAViolation) {
  SupervisorSettings cfg;  // fz_max 10, mu 1, margin 0.2, fs_max 4, slew 200 N/s, tolerance 0.5
  Supervisor s(cfg);
  s.reset(0);
  // Slew: from zero, 200 N/s · 2 ms = 0.4 N per tick.
  SupervisorOutput out = s.step(healthy(0, {0, 0, 5}));
  EXPECT_NEAR(out.command_n.z(), 0.4, 1e-12);
  out = s.step(healthy(1, {0, 0, 5}));
  EXPECT_NEAR(out.command_n.z(), 0.8, 1e-12);
  int64_t k = settle(s, {0, 0, 5});
  // fz within tolerance above fz_max: clamped to fz_max, no latch (raised at 50 N/s, well
  // below the rate abort).
  for (double fz = 5.1; fz <= 10.4 + 1e-9; fz += 0.1) out = s.step(healthy(k++, {0, 0, fz}));
  for (int i = 0; i < 20; ++i) out = s.step(healthy(k++, {0, 0, 10.4}));
  EXPECT_DOUBLE_EQ(out.command_n.z(), 10);
  EXPECT_EQ(s.state(), Supervisor::State::running);
  // Pulling (fz < 0) is clamped to zero.
  k = settle(s, {0, 0, 0.2});
  for (int i = 0; i < 10; ++i, ++k) out = s.step(healthy(k, {0, 0, -0.3}));
  EXPECT_DOUBLE_EQ(out.command_n.z(), 0);
  EXPECT_EQ(s.state(), Supervisor::State::running);
  // Shear beyond mu·fz − margin (within tolerance): scaled back onto the cone.
  k = settle(s, {0, 0, 2});
  for (int i = 0; i < 50; ++i, ++k) out = s.step(healthy(k, {1.6, 1.2, 2}));  // |fs| 2.0 > 1.8
  EXPECT_NEAR(out.command_n.head<2>().norm(), 1.8, 1e-9);
  EXPECT_NEAR(out.command_n.x() / out.command_n.y(), 1.6 / 1.2, 1e-9);
  EXPECT_EQ(s.state(), Supervisor::State::running);
  EXPECT_GT(s.clamped_ticks(), 0u);
  EXPECT_TRUE(s.admissible({1.0, 0, 2}));
  EXPECT_FALSE(s.admissible({1.9, 0, 2}));
  EXPECT_FALSE(s.admissible({0, 0, 10.1}));
  EXPECT_FALSE(s.admissible({NAN, 0, 1}));
  EXPECT_EQ(s.clamp_limits({5, 0, 20}), Eigen::Vector3d(4, 0, 10));  // fs_max, fz_max
}

struct RuleCase {
  const char* name;
  StopReason reason;
  const char* text;                    // a substring of reason_text()
  void (*inject)(SupervisorInput&);    // makes the input violate the rule
};

const RuleCase kRules[] = {
    {"command_fz", StopReason::command_fz, "commanded fz = 11.000 N > fz_max_n 10 N + tolerance 0.5 N",
     [](SupervisorInput& in) { in.command_n.z() = 11; }},
    {"command_shear", StopReason::command_shear, "commanded |fs| = 3.500 N > limit 2.800 N",
     [](SupervisorInput& in) { in.command_n.x() = 3.5; }},
    {"invalid_command", StopReason::invalid_command, "not finite", [](SupervisorInput& in) { in.command_n.y() = NAN; }},
    {"measured_force", StopReason::measured_force, "measured |fz| = 12.500 N > abort_fz_n 12 N",
     [](SupervisorInput& in) { in.measured_n.z() = 12.5; }},
    {"measured_shear", StopReason::measured_force, "measured |fs| = 5.100 N > abort_fs_n 5 N",
     [](SupervisorInput& in) { in.measured_n.y() = -5.1; }},
    {"sensor_stale", StopReason::sensor_stale, "no force sample for 8.0 ms (> 3 samples of 2.00 ms)",
     [](SupervisorInput& in) { in.measured_t_ns = in.t_ns - 4 * kTick; }},
    {"device_fault", StopReason::device_fault, "device faults 0x2 (coil_overtemp)",
     [](SupervisorInput& in) { in.device_faults = kFaultCoilOvertemp; }},
    {"workspace", StopReason::workspace, "flotor z = 6.50 mm outside the workspace [-8.00, 6.00] mm",
     [](SupervisorInput& in) { in.position_m.z() = 0.0065; }},
    {"estop", StopReason::emergency_stop, "emergency stop input active", [](SupervisorInput& in) { in.estop = true; }},
    // In contact since settle() at x = 0; the plate is now 4.5 mm to the side.
    {"slip", StopReason::slip, "plate slid 4.50 mm sideways since contact (> slip_distance_m 4.00 mm)",
     [](SupervisorInput& in) { in.position_m.x() = 0.0045; }},
};

TEST(HapticSupervisor, SlipCountsFromWhereContactBeganNotFromHome) {
  Supervisor s{SupervisorSettings{}};
  int64_t k = 0;
  // Out of contact the plate may be anywhere in the box.
  for (; k < 20; ++k) {
    SupervisorInput in = healthy(k, {0, 0, 0.1});
    in.measured_n.z() = 0.05;
    in.position_m.x() = 0.006;
    s.heartbeat(in.t_ns);
    s.step(in);
  }
  EXPECT_EQ(s.state(), Supervisor::State::running);
  // Contact begins at x = 6 mm; the pad's shear deflection moves the plate 3 mm: no slip.
  for (int i = 0; i < 50; ++i, ++k) {
    SupervisorInput in = healthy(k, {1, 0, 3});
    in.position_m.x() = 0.006 - 0.00006 * i;
    s.heartbeat(in.t_ns);
    s.step(in);
  }
  EXPECT_EQ(s.state(), Supervisor::State::running) << s.reason_text();
  // 4.2 mm from the anchor: slip.
  SupervisorInput in = healthy(k, {1, 0, 3});
  in.position_m.x() = 0.0018;
  s.heartbeat(in.t_ns);
  s.step(in);
  EXPECT_EQ(s.reason(), StopReason::slip) << s.reason_text();
  // Off (slip_distance_m = 0): the workspace box is then the only bound.
  SupervisorSettings off;
  off.slip_distance_m = 0;
  Supervisor s2{off};
  k = settle(s2, {0, 0, 3});
  in = healthy(k, {0, 0, 3});
  in.position_m.x() = 0.0075;
  s2.step(in);
  EXPECT_EQ(s2.state(), Supervisor::State::running);
}

TEST(HapticSupervisor, EachRuleLatchesRampsToZeroInTimeAndDisengages) {
  for (const RuleCase& rc : kRules) {
    SCOPED_TRACE(rc.name);
    Supervisor s{SupervisorSettings{}};
    const Eigen::Vector3d u(0, 0, 3);
    int64_t k = settle(s, u);
    SupervisorInput bad = healthy(k, u);
    rc.inject(bad);
    SupervisorOutput out = s.step(bad);
    const int64_t t_latch = k * kTick;
    ASSERT_EQ(s.reason(), rc.reason);
    EXPECT_EQ(s.latched_t_ns(), t_latch);
    EXPECT_NE(std::strstr(s.reason_text(), rc.text), nullptr) << s.reason_text();
    EXPECT_EQ(std::strncmp(s.reason_text(), to_string(rc.reason), std::strlen(to_string(rc.reason))), 0);
    EXPECT_EQ(s.state(), Supervisor::State::ramping_down);
    // While ramping: clear refused. The command keeps violating (or not: it is ignored).
    EXPECT_EQ(s.clear(), Supervisor::ClearResult::still_ramping);
    double prev = out.command_n.norm();
    int64_t zero_at = -1;
    for (++k; k * kTick <= t_latch + 200'000'000; ++k) {
      SupervisorInput in = healthy(k, u);
      rc.inject(in);
      s.heartbeat(in.t_ns);
      out = s.step(in);
      const double n = out.command_n.norm();
      EXPECT_LE(n, prev + 1e-12);  // monotone down
      // Linear: at most what a 100 ms ramp from 3 N allows.
      EXPECT_LE(n, 3 * std::max(0.0, 1 - 1e-9 * static_cast<double>(in.t_ns - t_latch) / 0.1) + 1e-9);
      if (n == 0 && zero_at < 0) zero_at = in.t_ns;
      if (zero_at >= 0) {
        EXPECT_TRUE(out.disengage);
      }
      prev = n;
    }
    ASSERT_GE(zero_at, 0);
    EXPECT_LE(zero_at - t_latch, 100'000'000);
    EXPECT_EQ(s.state(), Supervisor::State::stopped);
    // The condition persists: refused, naming it.
    EXPECT_EQ(s.clear(), Supervisor::ClearResult::condition_persists);
    EXPECT_NE(std::strstr(s.clear_text(), "refused"), nullptr);
    // It has gone: healthy ticks (two: the jump back to zero is itself a fast change), then
    // clear() is accepted.
    for (int i = 0; i < 2; ++i, ++k) {
      s.heartbeat(k * kTick);
      s.step(healthy(k, Eigen::Vector3d::Zero()));
    }
    EXPECT_EQ(s.clear(), Supervisor::ClearResult::cleared) << s.clear_text();
    EXPECT_EQ(s.state(), Supervisor::State::running);
    EXPECT_EQ(s.reason(), StopReason::none);
  }
}

TEST(HapticSupervisor, CommandRateAbortsAndAPersistingOscillationKeepsItLatched) {
  Supervisor s{SupervisorSettings{}};  // rate_abort 2000 N/s: 4 N per 2 ms tick
  int64_t k = settle(s, {0, 0, 6});
  s.step(healthy(k++, {0, 0, 1}));  // 5 N in one tick: 2500 N/s
  EXPECT_EQ(s.reason(), StopReason::command_rate);
  EXPECT_NE(std::strstr(s.reason_text(), "command changing at 2500.0 N/s > rate_abort_n_per_s 2000 N/s"), nullptr)
      << s.reason_text();
  for (int i = 0; i < 60; ++i, ++k) {
    s.heartbeat(k * kTick);
    s.step(healthy(k, {0, 0, (k % 2) ? 6.0 : 1.0}));
  }
  EXPECT_EQ(s.state(), Supervisor::State::stopped);
  EXPECT_EQ(s.clear(), Supervisor::ClearResult::condition_persists);
  // The oscillation stops: a steady command (after the last 5 N jump back to 1 N).
  s.heartbeat(k * kTick);
  s.step(healthy(k++, {0, 0, 1}));
  s.step(healthy(k++, {0, 0, 1}));
  EXPECT_EQ(s.clear(), Supervisor::ClearResult::cleared) << s.clear_text();
}

TEST(HapticSupervisor, HeartbeatExceptionAndOperatorStop) {
  SupervisorSettings cfg;
  cfg.heartbeat_timeout_s = 0.1;
  {
    Supervisor s(cfg);
    int64_t k = settle(s, {0, 0, 2});
    const int64_t last_beat = (k - 1) * kTick;
    // The main thread stops beating; the control ticks go on.
    while (s.state() == Supervisor::State::running && k < 1000) s.step(healthy(k++, {0, 0, 2}));
    EXPECT_EQ(s.reason(), StopReason::heartbeat);
    EXPECT_GT(s.latched_t_ns() - last_beat, 100'000'000);
    EXPECT_LE(s.latched_t_ns() - last_beat, 100'000'000 + kTick);
    EXPECT_NE(std::strstr(s.reason_text(), "heartbeat silent for 102.0 ms (> 100.0 ms)"), nullptr) << s.reason_text();
    for (int i = 0; i < 60; ++i) s.step(healthy(k++, {0, 0, 2}));
    EXPECT_EQ(s.clear(), Supervisor::ClearResult::condition_persists);
    std::thread main_thread([&] { s.heartbeat(k * kTick); });  // beats come from another thread
    main_thread.join();
    s.step(healthy(k, {0, 0, 0}));
    EXPECT_EQ(s.clear(), Supervisor::ClearResult::cleared);
  }
  {
    Supervisor s(cfg);
    int64_t k = settle(s, {0, 0, 2});
    s.on_exception("controller: index out of range");
    s.heartbeat(k * kTick);
    s.step(healthy(k, {0, 0, 2}));
    EXPECT_EQ(s.reason(), StopReason::exception);
    EXPECT_STREQ(s.reason_text(), "exception: exception in the control path: controller: index out of range");
  }
  {
    Supervisor s(cfg);
    int64_t k = settle(s, {0, 0, 2});
    std::thread other([&] { s.request_stop(); });
    other.join();
    s.heartbeat(k * kTick);
    s.step(healthy(k, {0, 0, 2}));
    EXPECT_EQ(s.reason(), StopReason::operator_stop);
    EXPECT_EQ(s.clear(), Supervisor::ClearResult::still_ramping);
  }
  Supervisor idle(cfg);
  EXPECT_EQ(idle.clear(), Supervisor::ClearResult::not_latched);
}

TEST(HapticSupervisor, RampDownTimeIsConfigurableAndBounded) {
  SupervisorSettings cfg;
  cfg.ramp_down_s = 0.04;
  Supervisor s(cfg);
  int64_t k = settle(s, {0, 0, 4});
  SupervisorInput bad = healthy(k, {0, 0, 4});
  bad.estop = true;
  s.step(bad);
  const int64_t t0 = s.latched_t_ns();
  SupervisorOutput out;
  for (++k; out.command_n.norm() > 0 || !out.disengage; ++k) out = s.step(healthy(k, {0, 0, 4}));
  EXPECT_LE((k - 1) * kTick - t0, 40'000'000);
  EXPECT_EQ(error_of("ramp_down_s = 0.2"), "haptic.supervisor.ramp_down_s = 0.2: expected 0.001..0.1");
}

TEST(HapticSupervisor, SettingsRefusalsNameKeyValueAndExpectation) {
  const SupervisorSettings s = parse_supervisor_settings(toml::parse(
      "fz_max_n = 8\nmu = 0.9\nabort_fz_n = 9\nstale_samples = 5\nworkspace_max_m = [0.01, 0.01, 0.005]\n"
      "fault_mask = 3\n"));
  EXPECT_DOUBLE_EQ(s.fz_max_n, 8);
  EXPECT_EQ(s.stale_samples, 5);
  EXPECT_EQ(s.fault_mask, 3u);
  EXPECT_DOUBLE_EQ(s.workspace_max_m.z(), 0.005);
  EXPECT_EQ(error_of("fz_max_n = 12"), "haptic.supervisor.abort_fz_n = 12: expected > fz_max_n (12)");
  EXPECT_EQ(error_of("stale_samples = 0"), "haptic.supervisor.stale_samples = 0: expected 1..100");
  EXPECT_EQ(error_of("rate_max_n_per_s = 5000"),
            "haptic.supervisor.rate_abort_n_per_s = 2000: expected > rate_max_n_per_s (5000)");
  EXPECT_EQ(error_of("workspace_min_m = [0, 0, 0.007]"),
            "haptic.supervisor.workspace_min_m: expected below workspace_max_m on every axis (axis 2: 0.007 vs 0.006)");
  EXPECT_NE(error_of("fz_max = 1").find("haptic.supervisor.fz_max: unknown key"), std::string::npos);
  SupervisorSettings bad;
  bad.ramp_down_s = 0;
  EXPECT_THROW(Supervisor{bad}, Error);
}

}  // namespace
}  // namespace nf::haptic
