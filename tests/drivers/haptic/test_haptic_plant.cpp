// The sim plant against its own equations (gravity bias, first-order actuator, nonlinear
// contact, Coulomb slip, noise), its determinism, faults, settings; the "sim" device over it
// on a ManualClock; the factory, and the mlhi settings that are checked in every build.
#include <cmath>
#include <numbers>

#include <gtest/gtest.h>

#include "drivers/haptic/faults.h"
#include "drivers/haptic/haptic_device.h"
#include "drivers/haptic/mlhi_settings.h"
#include "drivers/haptic/sim_device.h"
#include "drivers/haptic/sim_plant.h"
#include "common/error.h"

namespace nf::haptic {
namespace {

PlantSettings quiet() {
  PlantSettings s;
  s.force_noise_n = 0;
  s.position_noise_m = 0;
  s.velocity_noise_mps = 0;
  return s;
}

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(HapticPlant, SameSeedSameRunOtherSeedOtherNoise) {
  PlantSettings s;
  SimPlant a(s), b(s);
  s.seed = 2;
  SimPlant c(s);
  for (SimPlant* p : {&a, &b, &c}) p->engage();
  bool differs = false;
  for (int k = 0; k < 500; ++k) {
    const Eigen::Vector3d u(0.3 * std::sin(0.01 * k), 0, 2);
    const PlantReading ra = a.step(0.002, u), rb = b.step(0.002, u), rc = c.step(0.002, u);
    ASSERT_EQ(ra.force_n, rb.force_n) << k;
    ASSERT_EQ(ra.position_m, rb.position_m) << k;
    ASSERT_EQ(a.contact_force(), b.contact_force()) << k;
    differs |= ra.force_n != rc.force_n;
  }
  EXPECT_TRUE(differs);
}

TEST(HapticPlant, TheLevitationBiasLeavesOnlyItsErrorOfTheWeight) {
  PlantSettings s = quiet();
  s.flotor_damping_nspm = 0;
  s.contact_gap_m = 0.01;  // no contact within the test
  for (double err : {0.0, 0.02}) {
    s.levitation_error = err;
    SimPlant p(s);
    ASSERT_TRUE(p.engage());
    for (int k = 0; k < 50; ++k) p.step(0.002, Eigen::Vector3d::Zero());  // 0.1 s
    // z = ½ a t², a = e·g (gravity −9.81 along z); semi-implicit Euler in 0.1 ms steps is
    // off by a·h·t/2 ≈ 1e-6 m.
    EXPECT_NEAR(p.position().z(), 0.5 * err * -9.81 * 0.01, 2e-6) << err;
    EXPECT_NEAR(p.position().head<2>().norm(), 0, 1e-12);
  }
}

TEST(HapticPlant, ActuatorForceIsAFirstOrderLagOfTheCommand) {
  PlantSettings s = quiet();
  s.actuator_bandwidth_hz = 50;
  SimPlant p(s);
  p.engage();
  for (int k = 1; k <= 5; ++k) {
    const PlantReading& r = p.step(0.002, Eigen::Vector3d(1, 0, 0));
    EXPECT_NEAR(r.actuator_n.x(), 1 - std::exp(-2 * std::numbers::pi * 50 * 0.002 * k), 1e-9) << k;
  }
  // Saturation at the device's limit.
  EXPECT_DOUBLE_EQ(p.step(0.002, Eigen::Vector3d(0, 0, 100)).commanded_n.z(), s.force_limit_n.z());
}

TEST(HapticPlant, PadStiffnessRisesWithCompression) {
  PlantSettings s = quiet();
  s.levitation_error = 0;
  double prev_k = 0;
  for (double f : {1.0, 3.0, 6.0, 9.0}) {
    SimPlant p(s);
    p.engage();
    for (int k = 0; k < 2000; ++k) p.step(0.002, Eigen::Vector3d(0, 0, f));  // no damping from us:
    // the pad's own damping settles it in 4 s
    EXPECT_NEAR(p.contact_force().z(), f, 1e-3) << f;
    const double d = p.position().z() - s.contact_gap_m;
    EXPECT_NEAR(s.k0_npm * d + 0.5 * s.k1_npm2 * d * d, f, 1e-3) << f;
    const double k = s.k0_npm + s.k1_npm2 * d;  // dF/dδ
    EXPECT_GT(k, prev_k);
    prev_k = k;
  }
}

TEST(HapticPlant, PadSticksBelowMuFzAndSlipsAbove) {
  PlantSettings s = quiet();
  s.levitation_error = 0;
  s.mu = 1.0;
  SimPlant p(s);
  p.engage();
  for (int k = 0; k < 1500; ++k) p.step(0.002, Eigen::Vector3d(0, 0, 2));
  // 1.5 N of shear at 2 N normal: stuck; the pad's shear spring carries it.
  for (int k = 0; k < 1500; ++k) p.step(0.002, Eigen::Vector3d(1.5, 0, 2));
  EXPECT_NEAR(p.contact_force().x(), 1.5, 1e-3);
  EXPECT_FALSE(p.slipping());
  // 2.5 N > mu·fz = 2 N: the pad slips, the shear stays on the cone and the plate moves on.
  const double x0 = p.position().x();
  double max_ratio = 0;
  bool slipped = false;
  for (int k = 0; k < 100; ++k) {
    p.step(0.002, Eigen::Vector3d(2.5, 0, 2));
    slipped |= p.slipping();
    max_ratio = std::max(max_ratio, std::abs(p.contact_force().x()) / p.contact_force().z());
  }
  EXPECT_TRUE(slipped);
  EXPECT_LE(max_ratio, s.mu + 1e-9);
  EXPECT_GT(p.position().x() - x0, 0.005);  // sliding, not holding
}

TEST(HapticPlant, SensorNoiseHasTheConfiguredSpread) {
  PlantSettings s;
  s.force_noise_n = 0.01;
  SimPlant p(s);
  p.engage();
  double sum2 = 0;
  const int n = 20000;
  for (int k = 0; k < n; ++k) {
    const PlantReading& r = p.step(0.002, Eigen::Vector3d(0, 0, 3));
    sum2 += (r.force_n - p.contact_force()).squaredNorm();
  }
  EXPECT_NEAR(std::sqrt(sum2 / (3.0 * n)), 0.01, 0.0003);
}

TEST(HapticPlant, FaultsLatchRefuseTakeOffAndClearWhenTheirCauseHasGone) {
  PlantSettings s = quiet();
  SimPlant p(s);
  p.engage();
  p.inject_faults(kFaultCoilOvertemp);
  EXPECT_EQ(p.step(0.002, Eigen::Vector3d::Zero()).faults, kFaultCoilOvertemp);
  p.disengage();
  EXPECT_FALSE(p.engage());
  p.clear_faults();
  EXPECT_TRUE(p.engage());
  // Finger withdrawn, 20 N commanded: the flotor runs into its stop at 12 mm at ~0.9 m/s.
  p.set_finger_present(false);
  for (int k = 0; k < 100; ++k) p.step(0.002, Eigen::Vector3d(0, 0, 20));
  EXPECT_TRUE(p.faults() & kFaultBoundary);
  EXPECT_TRUE(p.faults() & kFaultFlotorOverspeed);
  p.clear_faults();  // still there
  EXPECT_TRUE(p.faults() & kFaultBoundary);
  p.disengage();
  p.clear_faults();
  EXPECT_EQ(p.faults(), 0u);
  // Landed: commands do nothing.
  EXPECT_EQ(p.step(0.002, Eigen::Vector3d(0, 0, 5)).commanded_n, Eigen::Vector3d::Zero());
  EXPECT_DOUBLE_EQ(p.position().z(), s.landed_z_m);
}

TEST(HapticPlant, FaultNames) {
  EXPECT_EQ(fault_names(0), "none");
  EXPECT_EQ(fault_names(kFaultCoilOvertemp | kFaultFlotorOverspeed), "coil_overtemp|flotor_overspeed");
  EXPECT_EQ(fault_names(1u << 20), "bit20");
  char small[8];
  fault_names(kFaultSensorOutOfRange, small, sizeof small);
  EXPECT_STREQ(small, "sensor_");
}

TEST(HapticPlant, SettingsRefusalsNameKeyValueAndExpectation) {
  EXPECT_EQ(error_of([] { parse_plant_settings(toml::parse("mass_kg = 0")); }),
            "haptic.sim.mass_kg = 0: expected 0.05..10");
  EXPECT_EQ(error_of([] { parse_plant_settings(toml::parse("gravity_mps2 = [0, 0]")); }),
            "haptic.sim.gravity_mps2 = [0, 0]: expected a number or an array of 3 numbers, each -20..20");
  EXPECT_NE(error_of([] { parse_plant_settings(toml::parse("mass = 1")); }).find("haptic.sim.mass: unknown key"),
            std::string::npos);
  const PlantSettings s = parse_plant_settings(toml::parse("mass_kg = 0.6\nmu = 0.9\nseed = 5\nk1_npm2 = 3e6"));
  EXPECT_DOUBLE_EQ(s.mass_kg, 0.6);
  EXPECT_DOUBLE_EQ(s.k1_npm2, 3e6);
  EXPECT_EQ(s.seed, 5u);
}

TEST(HapticDevice, SimBackendRunsOnTheManualClock) {
  ManualClock clock(1'000'000'000);
  auto dev = make_haptic_device("sim", toml::parse("force_noise_n = 0\nlevitation_error = 0"), HapticEnv{&clock});
  EXPECT_EQ(dev->info().backend, "sim");
  DeviceState st;
  EXPECT_EQ(dev->read(st), DeviceStatus::not_engaged);
  EXPECT_EQ(dev->command(Eigen::Vector3d(0, 0, 1)), DeviceStatus::not_engaged);
  dev->clear_faults();
  dev->engage();
  EXPECT_EQ(dev->command(Eigen::Vector3d(0, 0, 2)), DeviceStatus::ok);
  for (int k = 0; k < 2000; ++k) {
    clock.advance(2'000'000);
    dev->read(st);
  }
  EXPECT_EQ(st.t_ns, 1'000'000'000 + 2000 * 2'000'000LL);
  EXPECT_TRUE(st.engaged);
  EXPECT_NEAR(st.commanded_n.z(), 2, 1e-12);
  auto* sim = dynamic_cast<SimHapticDevice*>(dev.get());
  ASSERT_NE(sim, nullptr);
  EXPECT_NEAR(sim->plant().contact_force().z(), 2, 1e-3);
  sim->plant().inject_faults(kFaultCoilOvercurrent);
  EXPECT_EQ(dev->read(st), DeviceStatus::fault);
  EXPECT_EQ(st.faults, kFaultCoilOvercurrent);
  dev->disengage();
  dev->clear_faults();
  dev->read(st);
  EXPECT_FALSE(st.engaged);
  EXPECT_EQ(st.faults, 0u);
}

TEST(HapticDevice, FactoryRefusesUnknownAndUnbuiltBackendsClearly) {
  EXPECT_EQ(error_of([] { make_haptic_device("phantom", toml::table{}); }),
            "haptic.backend = \"phantom\": expected one of \"sim\", \"mlhi\"");
  auto via_table = make_haptic_device(toml::parse("backend = \"sim\"\n[sim]\nmass_kg = 0.5\n[controller]\nkp = 1\n"));
  EXPECT_EQ(via_table->info().backend, "sim");
  EXPECT_EQ(haptic_backends().front(), "sim");
  if (haptic_backend_built("mlhi")) GTEST_SKIP() << "this build has the Maglev SDK";
  const std::string e = error_of([] { make_haptic_device("mlhi", toml::parse("address = \"10.0.0.2\"")); });
  EXPECT_NE(e.find("haptic.backend = \"mlhi\": this build has no mlhi (Maglev) backend"), std::string::npos) << e;
  EXPECT_NE(e.find("-DNF_MLHI_SDK="), std::string::npos) << e;
}

TEST(HapticDevice, MlhiSettingsAndAxisMapAreCheckedInEveryBuild) {
  const MlhiSettings s =
      parse_mlhi_settings(toml::parse("address = \"10.0.0.2\"\naxes = [\"+y\", \"-x\", \"-z\"]\nposition_unit_m = 0.001"));
  EXPECT_EQ(s.address, "10.0.0.2");
  const Eigen::Vector3d dev(1, 2, 3);
  EXPECT_EQ(s.axes.to_frame(dev), Eigen::Vector3d(2, -1, -3));
  EXPECT_EQ(s.axes.to_device(s.axes.to_frame(dev)), dev);
  EXPECT_EQ(error_of([] { parse_mlhi_settings(toml::parse("address = \"a\"\naxes = [\"+x\", \"+x\", \"+z\"]\nposition_unit_m = 1")); }),
            "haptic.mlhi.axes = [\"+x\", \"+x\", \"+z\"]: expected an array of 3 distinct axes with signs, e.g. [\"+x\", \"-y\", \"-z\"]");
  EXPECT_NE(error_of([] { parse_mlhi_settings(toml::parse("address = \"a\"")); })
                .find("haptic.mlhi.position_unit_m = (missing): expected metres per position unit"),
            std::string::npos);
  EXPECT_NE(error_of([] { parse_mlhi_settings(toml::table{}); }).find("haptic.mlhi.address = (missing)"),
            std::string::npos);
}

}  // namespace
}  // namespace nf::haptic
