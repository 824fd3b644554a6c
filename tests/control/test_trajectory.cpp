// Calibration trajectories: grid geometry against brute-force and hand counts, serpentine
// step sizes, shuffling, validation points, timing of setpoint_at, settings validation.
#include <algorithm>
#include <cmath>
#include <numbers>

#include <gtest/gtest.h>

#include "control/trajectory.h"
#include "common/error.h"

namespace nf::haptic {
namespace {

std::string error_of(const std::string& toml_text) {
  try {
    parse_trajectory_settings(toml::parse(toml_text));
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

bool is_multiple(double v, double step) { return std::abs(v / step - std::round(v / step)) < 1e-9; }

TEST(HapticTrajectory, CartesianPointsAreGridPointsInsideTheConeAndAllOfThem) {
  TrajectorySettings s;  // 0.75 N, mu 0.8, fz 1..8, fs_max 3
  const auto pts = cone_grid(s);
  for (const auto& p : pts) {
    EXPECT_TRUE(inside_cone(s, p, 1e-9)) << p.transpose();
    EXPECT_TRUE(is_multiple(p.x(), s.df_n) && is_multiple(p.y(), s.df_n)) << p.transpose();
    EXPECT_TRUE(is_multiple(p.z() - s.fz_min_n, s.df_n)) << p.transpose();
  }
  // Brute force over the bounding box: every grid point inside the cone is visited once.
  size_t expected = 0;
  for (int k = 0; s.fz_min_n + k * s.df_n <= s.fz_max_n + 1e-9; ++k)
    for (int i = -10; i <= 10; ++i)
      for (int j = -10; j <= 10; ++j)
        if (inside_cone(s, {i * s.df_n, j * s.df_n, s.fz_min_n + k * s.df_n}, 1e-9)) ++expected;
  EXPECT_EQ(pts.size(), expected);
  auto sorted = pts;
  std::sort(sorted.begin(), sorted.end(), [](const auto& a, const auto& b) {
    return std::lexicographical_compare(a.data(), a.data() + 3, b.data(), b.data() + 3);
  });
  EXPECT_EQ(std::adjacent_find(sorted.begin(), sorted.end()), sorted.end()) << "a point visited twice";
}

TEST(HapticTrajectory, CountsMatchHandComputation) {
  TrajectorySettings s;
  s.df_n = 1;
  s.mu = 1;
  s.fz_min_n = 1;
  s.fz_max_n = 2;
  s.fs_max_n = 10;
  // fz = 1: r <= 1 → the centre and 4 neighbours; fz = 2: r <= 2 → 13 points.
  EXPECT_EQ(cone_grid(s).size(), 5u + 13u);
  s.grid = "cylindrical";
  s.theta_step_deg = 90;
  // fz = 1: centre + one ring of 4; fz = 2: centre + two rings of 4.
  EXPECT_EQ(cone_grid(s).size(), 5u + 9u);
  s.fs_max_n = 1;  // the shear limit caps the second level at r = 1
  EXPECT_EQ(cone_grid(s).size(), 5u + 5u);
}

TEST(HapticTrajectory, CylindricalPointsLieOnRingsAndAnglesInsideTheCone) {
  TrajectorySettings s;
  s.grid = "cylindrical";
  s.theta_step_deg = 30;
  const auto pts = cone_grid(s);
  size_t expected = 0;
  for (int k = 0; s.fz_min_n + k * s.df_n <= s.fz_max_n + 1e-9; ++k)
    expected += 1 + 12 * static_cast<size_t>(std::floor(cone_radius(s, s.fz_min_n + k * s.df_n) / s.df_n + 1e-9));
  EXPECT_EQ(pts.size(), expected);
  for (const auto& p : pts) {
    EXPECT_TRUE(inside_cone(s, p, 1e-9)) << p.transpose();
    const double r = p.head<2>().norm();
    EXPECT_TRUE(is_multiple(r, s.df_n)) << p.transpose();
    if (r > 1e-9) {
      EXPECT_TRUE(is_multiple(std::atan2(p.y(), p.x()) * 180 / std::numbers::pi, 30)) << p.transpose();
    }
  }
}

TEST(HapticTrajectory, SerpentineStepsAreSmallAndShuffledOnesAreNot) {
  for (const char* grid : {"cartesian", "cylindrical"}) {
    TrajectorySettings s;
    s.grid = grid;
    s.theta_step_deg = 45;
    const auto pts = cone_grid(s);
    // Within a level: one ΔF along a row or ring is the rule; a row change may add the
    // difference of the rows' extents. Between levels: the nearest of four serpentines.
    size_t unit_steps = 0;
    double max_in_level = 0, max_between = 0, sum = 0;
    for (size_t i = 1; i < pts.size(); ++i) {
      const double d = (pts[i] - pts[i - 1]).norm();
      sum += d;
      if (std::abs(pts[i].z() - pts[i - 1].z()) < 1e-9) {
        max_in_level = std::max(max_in_level, d);
        if (std::abs(d - s.df_n) < 1e-9) ++unit_steps;
      } else {
        max_between = std::max(max_between, d);
      }
    }
    const double mean = sum / static_cast<double>(pts.size() - 1);
    if (std::string(grid) == "cartesian") {
      EXPECT_GT(unit_steps, (pts.size() * 8) / 10) << grid;  // > 80 % of the steps are exactly ΔF
      EXPECT_LE(max_in_level, 2.5 * s.df_n) << grid;
      EXPECT_LE(max_between, 2.5 * s.df_n) << grid;
      EXPECT_LE(mean, 1.15 * s.df_n) << grid;
    } else {
      // Around a ring the step is the chord 2 r sin(θ/2), at most 2·3 N·sin(22.5°) = 2.3 N.
      const double chord = 2 * cone_radius(s, s.fz_max_n) * std::sin(22.5 * std::numbers::pi / 180);
      EXPECT_LE(max_in_level, chord + 1e-9) << grid;
      EXPECT_LE(max_between, chord + 1e-9) << grid;
    }
    s.order = "shuffled";
    const auto sh = cone_grid(s);
    double sum_sh = 0;
    for (size_t i = 1; i < sh.size(); ++i) sum_sh += (sh[i] - sh[i - 1]).norm();
    EXPECT_GT(sum_sh / static_cast<double>(sh.size() - 1), 2 * mean) << grid;
  }
}

TEST(HapticTrajectory, ShuffledIsASeededPermutationOfTheGrid) {
  TrajectorySettings s;
  const auto serp = cone_grid(s);
  s.order = "shuffled";
  const auto a = cone_grid(s);
  const auto b = cone_grid(s);
  s.seed = 7;
  const auto c = cone_grid(s);
  ASSERT_EQ(a.size(), serp.size());
  EXPECT_EQ(a, b);
  EXPECT_NE(a, c);
  auto key = [](const Eigen::Vector3d& p) { return std::array<double, 3>{p.x(), p.y(), p.z()}; };
  std::vector<std::array<double, 3>> ks, ka;
  for (const auto& p : serp) ks.push_back(key(p));
  for (const auto& p : a) ka.push_back(key(p));
  std::sort(ks.begin(), ks.end());
  std::sort(ka.begin(), ka.end());
  EXPECT_EQ(ks, ka);
}

TEST(HapticTrajectory, ValidationPointsAreSeededRandomPointsInsideTheCone) {
  TrajectorySettings s;
  s.validation_points = 4000;
  const auto v = validation_points(s);
  ASSERT_EQ(v.size(), 4000u);
  for (const auto& p : v) EXPECT_TRUE(inside_cone(s, p)) << p.transpose();
  EXPECT_EQ(v, validation_points(s));
  s.validation_seed = 3;
  EXPECT_NE(v, validation_points(s));
  // Uniform in volume. The cone (r = min(0.8 fz, 3)) holds 17.79 units of ∫r² dfz below
  // fz = 4.5 N and 31.5 above, so 63.9 % of the points lie above: 2556 ± 30 (1σ) of 4000.
  int upper = 0;
  for (const auto& p : v) upper += p.z() > 4.5;
  EXPECT_NEAR(upper, 2556, 120);
  s.validation_points = 50;
  EXPECT_EQ(make_validation_trajectory(s).size(), 50u);
}

TEST(HapticTrajectory, SetpointAtRampsThenHoldsAndTheDurationIsTheSum) {
  const std::vector<Eigen::Vector3d> pts = {{0, 0, 2}, {1, 0, 2}, {1, 1, 3}};
  const Trajectory t(pts, 0.1, 0.4, Eigen::Vector3d(0, 0, 1));
  EXPECT_DOUBLE_EQ(t.duration_s(), 1.5);
  auto sp = t.setpoint_at(0.05);  // halfway along the first ramp, from the start force
  EXPECT_EQ(sp.phase, Trajectory::Phase::ramp);
  EXPECT_EQ(sp.index, 0);
  EXPECT_NEAR((sp.force_n - Eigen::Vector3d(0, 0, 1.5)).norm(), 0, 1e-12);
  sp = t.setpoint_at(0.3);
  EXPECT_EQ(sp.phase, Trajectory::Phase::hold);
  EXPECT_NEAR(sp.phase_elapsed_s, 0.2, 1e-12);
  EXPECT_EQ(sp.force_n, pts[0]);
  sp = t.setpoint_at(0.525);  // a quarter of the second ramp
  EXPECT_EQ(sp.index, 1);
  EXPECT_NEAR((sp.force_n - Eigen::Vector3d(0.25, 0, 2)).norm(), 0, 1e-12);
  sp = t.setpoint_at(1.45);
  EXPECT_EQ(sp.phase, Trajectory::Phase::hold);
  EXPECT_EQ(sp.index, 2);
  sp = t.setpoint_at(1.5);
  EXPECT_EQ(sp.phase, Trajectory::Phase::done);
  EXPECT_EQ(sp.index, 3);
  EXPECT_EQ(sp.force_n, pts[2]);
  EXPECT_EQ(t.setpoint_at(-1).force_n, Eigen::Vector3d(0, 0, 1));
  EXPECT_DOUBLE_EQ(t.hold_start_s(2), 1.1);
  EXPECT_NEAR(t.max_rate_n_per_s(), 10.0, 1e-9);  // 1 N on one axis in 0.1 s

  // Ramps lengthened to at most 10 N/s on any axis: the 1 N steps keep 0.1 s, a 3 N step
  // gets 0.3 s.
  const std::vector<Eigen::Vector3d> far = {{0, 0, 2}, {0, 0, 5}};
  const Trajectory slow(far, 0.1, 0.4, Eigen::Vector3d(0, 0, 1), 10);
  EXPECT_DOUBLE_EQ(slow.ramp_s(0), 0.1);
  EXPECT_NEAR(slow.ramp_s(1), 0.3, 1e-12);
  EXPECT_NEAR(slow.duration_s(), 0.5 + 0.7, 1e-12);
  EXPECT_NEAR(slow.hold_start_s(1), 0.8, 1e-12);
  EXPECT_NEAR(slow.setpoint_at(0.65).force_n.z(), 3.5, 1e-12);  // halfway up the 3 N ramp
  EXPECT_EQ(slow.setpoint_at(0.85).phase, Trajectory::Phase::hold);
  EXPECT_NEAR(slow.max_rate_n_per_s(), 10, 1e-9);
  EXPECT_EQ(describe(slow), "2 setpoints, 0 min 1 s (0.1 to 0.3 s ramps + 0.4 s hold each)");

  // 002: 0.4 s hold + 0.1 s ramp; the default grid's estimated duration.
  TrajectorySettings s;
  const Trajectory cal = make_calibration_trajectory(s);
  EXPECT_DOUBLE_EQ(cal.duration_s(), 0.5 * static_cast<double>(cal.size()));
  EXPECT_EQ(cal.size(), 366u);
  EXPECT_EQ(describe(cal), "366 setpoints, 3 min 3 s (0.1 s ramp + 0.4 s hold each)");
}

TEST(HapticTrajectory, SettingsAreReadAndRefusalsNameKeyValueAndExpectation) {
  const TrajectorySettings s = parse_trajectory_settings(toml::parse(
      "grid = \"cylindrical\"\ndf_n = 0.5\ntheta_step_deg = 60\nmu = 0.6\nfz_min_n = 0.5\nfz_max_n = 6\n"
      "fs_max_n = 2\norder = \"shuffled\"\nseed = 9\nramp_s = 0.2\nhold_s = 0.5\nvalidation_points = 10\n"));
  EXPECT_EQ(s.grid, "cylindrical");
  EXPECT_DOUBLE_EQ(s.df_n, 0.5);
  EXPECT_EQ(s.order, "shuffled");
  EXPECT_EQ(s.seed, 9u);
  EXPECT_EQ(s.validation_points, 10);

  EXPECT_EQ(error_of("df_n = -1"), "trajectory.df_n = -1: expected 0.05..10");
  EXPECT_EQ(error_of("grid = \"polar\""), "trajectory.grid = \"polar\": expected one of \"cartesian\", \"cylindrical\"");
  EXPECT_EQ(error_of("order = \"random\""),
            "trajectory.order = \"random\": expected one of \"serpentine\", \"shuffled\"");
  EXPECT_EQ(error_of("fz_min_n = 5\nfz_max_n = 4"), "trajectory.fz_max_n = 4: expected >= fz_min_n (5)");
  EXPECT_EQ(error_of("theta_step_deg = 7"),
            "trajectory.theta_step_deg = 7: expected a divisor of 360 (e.g. 30, 45, 60, 90)");
  EXPECT_EQ(error_of("hold_s = 0"), "trajectory.hold_s = 0: expected 0.01..60");
  EXPECT_EQ(error_of("ramp_rate_max_n_per_s = -1"), "trajectory.ramp_rate_max_n_per_s = -1: expected 0..10000");
  EXPECT_EQ(error_of("mu = \"high\""), "trajectory.mu = \"high\": expected a number 0..3");
  EXPECT_EQ(error_of("df_n = 0.05\nfz_max_n = 100\nfs_max_n = 100\nmu = 3"),
            "trajectory.df_n = 0.05: expected a spacing giving at most 100000 setpoints in the cone");
  EXPECT_NE(error_of("hold = 0.4").find("trajectory.hold: unknown key"), std::string::npos);
  EXPECT_THROW(Trajectory({}, 0.1, 0.4), Error);
}

}  // namespace
}  // namespace nf::haptic
