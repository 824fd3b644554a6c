// The PIV + feed-forward controller on its own: the law against hand computation,
// back-calculation anti-windup under saturation, the bumpless gain ramp, the setpoint rate
// limit, and settings validation.
#include <cmath>

#include <gtest/gtest.h>

#include "control/controller.h"
#include "common/error.h"

namespace nf::haptic {
namespace {

constexpr double kDt = 0.002;  // 500 Hz

std::string error_of(const std::string& toml_text) {
  try {
    parse_controller_settings(toml::parse(toml_text));
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(HapticController, TheLawMatchesHandComputation) {
  ControllerSettings s;
  s.kff = {1, 1, 0.5};
  s.kp = {2, 2, 1.5};
  s.ki = {10, 10, 10};
  s.kv = {50, 50, 60};
  s.setpoint_rate_n_per_s = 1e4;  // 20 N per tick: the reference is the setpoint at once
  Controller c(s);
  c.engage(false);
  const Eigen::Vector3d fd(0.5, -0.2, 3), fm(0.4, -0.1, 2.5), v(0.001, 0, -0.002);
  const Eigen::Vector3d u1 = c.step(kDt, fd, fm, v);
  // First tick: I = 0 in the output; then I += dt·Ki·e.
  const Eigen::Vector3d e = fd - fm;
  const Eigen::Vector3d expect1 = s.kff.cwiseProduct(fd) + s.kp.cwiseProduct(e) - s.kv.cwiseProduct(v);
  EXPECT_NEAR((u1 - expect1).norm(), 0, 1e-12);
  EXPECT_NEAR((c.integrator() - kDt * s.ki.cwiseProduct(e)).norm(), 0, 1e-12);
  const Eigen::Vector3d u2 = c.step(kDt, fd, fm, v);
  EXPECT_NEAR((u2 - (expect1 + kDt * s.ki.cwiseProduct(e))).norm(), 0, 1e-12);
}

TEST(HapticController, BackCalculationBoundsTheIntegratorUnderSaturation) {
  ControllerSettings s;
  s.u_max_n = {15, 15, 30};
  s.setpoint_rate_n_per_s = 1e4;
  Controller c(s);
  c.engage(false);
  // Ask for 100 N against a plant that gives nothing: the output saturates at 30 N.
  const Eigen::Vector3d fd(0, 0, 100), fm = Eigen::Vector3d::Zero(), v = Eigen::Vector3d::Zero();
  double u = 0;
  for (int k = 0; k < 5000; ++k) u = c.step(kDt, fd, fm, v).z();  // 10 s
  EXPECT_DOUBLE_EQ(u, 30);
  // Steady state of dI/dt = Ki e + Kt (u_max − u_raw): u_raw = u_max + Ki e / Kt, so
  // I = u_max + Ki e / Kt − kff r − Kp e. Without back-calculation I would be Ki·e·t = 2000 N.
  const double e = 100, kp = s.kp.z(), ki = s.ki.z(), kt = s.kt.z();
  const double i_ss = 30 + ki * e / kt - 100 - kp * e;
  EXPECT_NEAR(c.integrator().z(), i_ss, 1e-6);
  EXPECT_NEAR(c.unsaturated().z(), 30 + ki * e / kt, 1e-6);
  // The bound holds from the start: |I| never exceeds its steady magnitude.
  Controller c2(s);
  c2.engage(false);
  for (int k = 0; k < 5000; ++k) {
    c2.step(kDt, fd, fm, v);
    ASSERT_LE(std::abs(c2.integrator().z()), std::abs(i_ss) + 1e-9) << k;
  }
  // Recovery: once the force is reachable the output leaves saturation at once (a wound-up
  // integrator of 2000 N would hold it at the limit for ~1000 s at this Ki).
  const Eigen::Vector3d reachable(0, 0, 10);
  int ticks = 0;
  while (c.step(kDt, reachable, reachable, v).z() >= 30 && ticks < 1000) ++ticks;
  EXPECT_LE(ticks, 1);
}

TEST(HapticController, GainRampIsBumplessOnEngageAndDisengage) {
  ControllerSettings s;  // gain_ramp_s = 2
  s.setpoint_rate_n_per_s = 1e4;  // the reference at the setpoint at once: only α moves u
  Controller c(s);
  const Eigen::Vector3d f(0.5, 0.2, 4), v = Eigen::Vector3d::Zero();
  c.engage();
  EXPECT_EQ(c.mode(), Controller::Mode::engaging);
  double prev = 0, max_step = 0;
  int k = 0;
  for (; c.mode() != Controller::Mode::engaged && k < 2000; ++k) {
    const Eigen::Vector3d u = c.step(kDt, f, f, v);
    max_step = std::max(max_step, std::abs(u.z() - prev));
    prev = u.z();
  }
  EXPECT_EQ(k, 1000);  // 2 s at 500 Hz
  // α rises by dt / 2 s per tick, so the output by f·dt / 2 s: no jump anywhere.
  EXPECT_LE(max_step, 4 * kDt / 2 + 1e-9);
  EXPECT_NEAR(prev, 4, 1e-9);
  c.disengage();
  max_step = 0;
  for (k = 0; c.mode() != Controller::Mode::idle && k < 2000; ++k) {
    const Eigen::Vector3d u = c.step(kDt, f, f, v);
    max_step = std::max(max_step, std::abs(u.z() - prev));
    prev = u.z();
  }
  EXPECT_EQ(k, 1000);
  EXPECT_LE(max_step, 4 * kDt / 2 + 1e-9);
  EXPECT_DOUBLE_EQ(prev, 0);
  EXPECT_DOUBLE_EQ(c.step(kDt, f, Eigen::Vector3d::Zero(), v).norm(), 0);  // idle: no output
}

TEST(HapticController, SetpointIsRateLimitedPerAxis) {
  ControllerSettings s;
  s.setpoint_rate_n_per_s = 20;
  Controller c(s);
  c.engage(false);
  const Eigen::Vector3d v = Eigen::Vector3d::Zero();
  for (int k = 1; k <= 250; ++k) {
    c.step(kDt, Eigen::Vector3d(-10, 2, 10), Eigen::Vector3d::Zero(), v);
    EXPECT_NEAR(c.reference().z(), std::min(10.0, 20 * kDt * k), 1e-9);
    EXPECT_NEAR(c.reference().x(), std::max(-10.0, -20 * kDt * k), 1e-9);
    EXPECT_NEAR(c.reference().y(), std::min(2.0, 20 * kDt * k), 1e-9);
  }
  EXPECT_NEAR(c.reference().z(), 10, 1e-12);  // 10 N at 20 N/s: 0.5 s
}

TEST(HapticController, NonFiniteInputsLeaveTheStateAndCommandNothing) {
  Controller c{ControllerSettings{}};
  c.engage(false);
  c.step(kDt, Eigen::Vector3d(0, 0, 2), Eigen::Vector3d(0, 0, 1), Eigen::Vector3d::Zero());
  const Eigen::Vector3d i = c.integrator(), r = c.reference();
  const Eigen::Vector3d u = c.step(kDt, Eigen::Vector3d(0, 0, NAN), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero());
  EXPECT_EQ(u, Eigen::Vector3d::Zero());
  EXPECT_EQ(c.integrator(), i);
  EXPECT_EQ(c.reference(), r);
  EXPECT_EQ(c.step(0, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()), Eigen::Vector3d::Zero());
}

TEST(HapticController, GainsComeFromTomlAndRefusalsNameKeyValueAndExpectation) {
  const ControllerSettings s = parse_controller_settings(
      toml::parse("kp = [2, 2, 1]\nki = 3\nkv = [40, 40, 70]\nkt = 50\nu_max_n = [10, 10, 20]\n"
                  "setpoint_rate_n_per_s = 30\ngain_ramp_s = 1.5\nloop_hz = 1000\n"));
  EXPECT_EQ(s.kp, Eigen::Vector3d(2, 2, 1));
  EXPECT_EQ(s.ki, Eigen::Vector3d(3, 3, 3));
  EXPECT_EQ(s.kv, Eigen::Vector3d(40, 40, 70));
  EXPECT_DOUBLE_EQ(s.gain_ramp_s, 1.5);

  EXPECT_EQ(error_of("kp = -1"),
            "haptic.controller.kp = -1: expected a number or an array of 3 numbers, each 0..50");
  EXPECT_EQ(error_of("kv = [1, 2]"),
            "haptic.controller.kv = [1, 2]: expected a number or an array of 3 numbers, each 0..1000");
  EXPECT_EQ(error_of("ki = 5\nkt = 0"),
            "haptic.controller.kt = [0, 0, 0]: expected > 0 on every axis with ki > 0 (back-calculation anti-windup)");
  EXPECT_EQ(error_of("kt = 600"),
            "haptic.controller.kt = [600, 600, 600]: expected each < loop_hz (500) for a stable discrete integrator");
  EXPECT_EQ(error_of("gain_ramp_s = 100"), "haptic.controller.gain_ramp_s = 100: expected 0..60");
  EXPECT_NE(error_of("kd = 1").find("haptic.controller.kd: unknown key (known: "), std::string::npos);
  ControllerSettings bad;
  bad.u_max_n.x() = 0;
  EXPECT_THROW(Controller{bad}, Error);
}

}  // namespace
}  // namespace nf::haptic
