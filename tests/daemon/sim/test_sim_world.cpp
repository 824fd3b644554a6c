// The sim rig as the daemon's simulated world (daemon/sim/rig_world.h, drivers/sim_world.h):
// its contact switch and history, and the [sim] table as configuration chooses it. The
// daemon's config, given the world kind or not (daemon/runtime/config.h).
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <thread>

#include <toml++/toml.h>

#include "common/error.h"
#include "daemon/runtime/config.h"
#include "daemon/sim/plant_contact.h"
#include "daemon/sim/rig_world.h"
#include "daemon/sim/sim_rig.h"

namespace nf::sim {
namespace {

TEST(ContactHistory, NewestAtOrBeforeTheTime) {
  sim::ContactHistory h(16);
  EXPECT_EQ(h.at(5), Eigen::Vector3d::Zero());
  for (int i = 1; i <= 40; ++i) h.publish(i * 10, Eigen::Vector3d(i, 0, 0));
  EXPECT_EQ(h.at(400)[0], 40);
  EXPECT_EQ(h.at(1000)[0], 40);
  EXPECT_EQ(h.at(355)[0], 35);
  EXPECT_EQ(h.at(0)[0], 25);  // older than everything kept: the oldest kept (16 slots)
}

TEST(ContactHistory, ConcurrentReadersSeeWholeSamples) {
  sim::ContactHistory h(64);
  std::atomic<bool> stop{false};
  std::atomic<int> torn{0};
  std::thread reader([&] {
    while (!stop) {
      const Eigen::Vector3d f = h.at(INT64_MAX);
      if (f[0] != f[1] || f[1] != f[2]) ++torn;
    }
  });
  for (int i = 0; i < 200000; ++i) h.publish(i, Eigen::Vector3d::Constant(i));
  stop = true;
  reader.join();
  EXPECT_EQ(torn.load(), 0);
}

TEST(SwitchedContact, ScriptOutsideARunPlantInside) {
  struct Const final : sim::ContactForce {
    Eigen::Vector3d at(int64_t) const override { return {0, 0, 5}; }
  };
  sim::SwitchedContact c(std::make_shared<Const>());
  EXPECT_EQ(c.at(100)[2], 5);
  c.use_plant(true, 1000);
  c.history().publish(1000, Eigen::Vector3d(0, 0, 1));
  EXPECT_EQ(c.at(999)[2], 5);   // before the switch: the script
  EXPECT_EQ(c.at(1500)[2], 1);  // the plant
  c.use_plant(false, 2000);
  EXPECT_EQ(c.at(1500)[2], 1);
  EXPECT_EQ(c.at(2500)[2], 5);
}

TEST(RigWorld, TheScriptOutsideARunThePlantsForceInsideForTheSensorAndTheCamera) {
  struct Const final : ContactForce {
    Eigen::Vector3d at(int64_t) const override { return {0.5, 0, 5}; }
  };
  RigSettings s;
  s.camera_noise = false;
  const std::unique_ptr<drivers::SimWorld> w = make_rig_world(s, std::make_shared<Const>());
  EXPECT_EQ(w->at(100)[2], 5);
  EXPECT_EQ(w->contact_at(100)[0], 0.5);
  w->use_plant(true, 1000);
  w->plant_sink().publish(1000, Eigen::Vector3d(0, 0, 1));
  EXPECT_EQ(w->at(1500)[2], 1);  // the force sensor's truth follows the plant
  EXPECT_EQ(w->contact_at(1500)[2], 1);
  EXPECT_EQ(w->contact_at(999)[2], 5);
  w->use_plant(false, 2000);
  EXPECT_EQ(w->at(2500)[2], 5);
  EXPECT_EQ(w->subject(), "P00");
  // The camera draws the finger whitening under the plant's force: a frame while the plant
  // presses 1 N differs from one pressed by the 5 N script.
  cv::Mat a(120, 160, CV_8UC3), b(120, 160, CV_8UC3);
  w->render(2'500'000'000, a);  // script (5 N) long enough for the tissue to follow
  const std::unique_ptr<drivers::SimWorld> w2 = make_rig_world(s, nullptr);
  w2->render(2'500'000'000, b);  // zero force
  EXPECT_GT(cv::norm(a, b, cv::NORM_L1), 1000.0);
}

TEST(RigWorldKind, ChecksTheSimTableNamingTheKey) {
  const drivers::SimWorldKind k = rig_world_kind();
  ASSERT_TRUE(k);
  EXPECT_NO_THROW(k.check(toml::parse("subject = 3\nhold_s = 0.5\n")));
  try {
    k.check(toml::parse("hold_s = -2\n"));
    FAIL() << "a negative hold was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("sim.hold_s"), std::string::npos) << e.what();
  }
  const std::unique_ptr<drivers::SimWorld> w = k.make(toml::parse("subject = 3\n"), 0);
  EXPECT_EQ(w->subject(), "P03");
  EXPECT_NE(w->describe().find("subject P03"), std::string::npos) << w->describe();
}

// The classic rig's tissue is the first-order lag it always was: after a step the reference
// state follows 1 − e^(−t/τ) with the subject's τ (or sim.tau_s). The force is taken at the
// end of each 1 ms step, so the step at 1 s already acts over the millisecond before it.
TEST(SimRig, TheClassicTissueIsTheSubjectsFirstOrderLag) {
  struct Step final : ContactForce {
    Eigen::Vector3d at(int64_t t) const override { return t >= 1'000'000'000 ? Eigen::Vector3d(0, 0, 4) : Eigen::Vector3d::Zero(); }
  };
  RigSettings s;
  s.camera_noise = false;
  s.tau_s = 0.2;
  SimRig rig(s, std::make_shared<Step>());
  cv::Mat img(60, 80, CV_8UC3);
  rig.render(999'000'000, img);
  for (int64_t dt_ms : {10, 50, 200, 400}) {
    rig.render(1'000'000'000 + dt_ms * 1'000'000, img);
    EXPECT_NEAR(rig.tissue()[2], 4 * (1 - std::exp(-double(dt_ms + 1) * 1e-3 / 0.2)), 1e-9) << dt_ms;
  }
}

// [sim] family draws the rig's finger from a phantom family (per-pixel lags); a family
// with sim.tau_s, or an unknown family, is refused naming the key.
TEST(RigWorldKind, AFamilyIsChosenByConfigurationAndRefusedWhenUnknown) {
  const drivers::SimWorldKind k = rig_world_kind();
  const std::unique_ptr<drivers::SimWorld> classic = k.make(toml::parse("subject = 1\ncamera_noise = false\n"), 0);
  const std::unique_ptr<drivers::SimWorld> regional =
      k.make(toml::parse("family = \"regional-tau\"\nsubject = 1\ncamera_noise = false\n"), 0);
  cv::Mat a(120, 160, CV_8UC3), b(120, 160, CV_8UC3);
  classic->render(3'000'000'000, a);
  regional->render(3'000'000'000, b);
  EXPECT_GT(cv::norm(a, b, cv::NORM_L1), 1000.0);  // another finger
  for (const char* bad : {"family = \"no-such\"\n", "family = \"regional-tau\"\ntau_s = 0.2\n"}) {
    try {
      k.check(toml::parse(bad));
      ADD_FAILURE() << bad << " was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(std::string(bad).find("tau_s") != std::string::npos ? "sim.tau_s" : "sim.family"),
                std::string::npos)
          << e.what();
    }
  }
}

// The runtime knows the sim rig only as the world kind its composition root hands it: the
// same [sim] table is checked through it, and refused by a daemon built without one.
TEST(DaemonConfig, TheSimTableIsCheckedByTheWorldKindAndRefusedWithoutOne) {
  toml::table t = toml::parse_file(std::string(NF_SOURCE_DIR) + "/config/sim.toml");
  t.erase("haptic");  // the sim haptic device needs the rig: keep this test about [sim]
  t.erase("estop");
  t.erase("calibrate");
  const rt::DaemonConfig c = rt::parse_config(t, "sim.toml", rig_world_kind());
  EXPECT_TRUE(c.sim);
  EXPECT_EQ(c.sim_table["setpoints"].value_or(0), 40);
  try {
    (void)rt::parse_config(t, "sim.toml", drivers::SimWorldKind{});
    FAIL() << "a [sim] table was accepted by a daemon without a simulated world";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("no simulated rig"), std::string::npos) << e.what();
  }
  t["sim"].as_table()->insert_or_assign("mu", -1.0);
  try {
    (void)rt::parse_config(t, "sim.toml", rig_world_kind());
    FAIL() << "sim.mu = -1 was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("sim.mu"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace nf::sim
