// Behaviour of the phantom finger: determinism, trajectories, timing, file format and
// the coloration physiology it promises (seeds 000 §IV, 001 §IV/VIII, 002 §2).
// Over 500 lines: one test per promise of docs/phantom.md; the force-model issue's
// population splits it by family.
#include <gtest/gtest.h>

#include <unistd.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "tools/phantom/phantom.h"

namespace fs = std::filesystem;
using namespace nf::phantom;
using Eigen::Vector3d;

namespace {

const cv::Size kSmall{160, 120};
const RenderOptions kClean{false, false};

// Noise-free identity-pose render.
cv::Mat clean(const Renderer& r, const Vector3d& f, const Pose& pose = {}) {
  std::mt19937_64 rng(1);
  return r.render(f, pose, 0.0, 1.0, rng, kClean);
}

// Mean of channel c over pixels where `mask` is set.
double mean_in(const cv::Mat& rgb, const cv::Mat& mask, int c = 1) {
  std::vector<cv::Mat> ch;
  cv::split(rgb, ch);
  return cv::mean(ch[static_cast<size_t>(c)], mask)[0];
}

cv::Mat label_mask(const Renderer& r, Region reg) {
  cv::Mat m = r.region_map() == static_cast<int>(reg);
  return m;
}

// Erode a mask so only pixels well inside a region remain.
cv::Mat core(const cv::Mat& m, int px = 2) {
  cv::Mat out;
  cv::erode(m, out, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * px + 1, 2 * px + 1)));
  return out;
}

std::string slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::vector<std::string> lines(const fs::path& p) {
  std::vector<std::string> out;
  std::ifstream in(p);
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

fs::path temp_dir(const std::string& name) {
  const fs::path d = fs::temp_directory_path() / ("nf_phantom_test_" + std::to_string(getpid()) + "_" + name);
  fs::remove_all(d);
  return d;
}

SessionOptions quiet_session() {
  SessionOptions o;
  o.size = kSmall;
  o.pose_jitter = false;
  o.light_drift = false;
  o.pulse = false;
  o.camera_noise = false;
  o.sensor_noise_n = 0;
  o.ripple_n = 0;
  o.controller_tau_s = 0;
  return o;
}

}  // namespace

// --------------------------------------------------------------------------------- subject

TEST(PhantomSubject, DeterministicAndVaried) {
  const Subject a = make_subject(3, 0), b = make_subject(3, 0), c = make_subject(4, 0);
  EXPECT_EQ(a.id, "P03");
  EXPECT_EQ(a.tau_s, b.tau_s);
  EXPECT_EQ(a.texture_seed, b.texture_seed);
  EXPECT_NE(a.tau_s, c.tau_s);
  EXPECT_NE(make_subject(3, 1).tau_s, a.tau_s);
  for (int i = 0; i < 20; ++i) {
    const Subject s = make_subject(i, 0);
    EXPECT_GE(s.tau_s, 0.15);
    EXPECT_LE(s.tau_s, 0.30);
    EXPECT_GE(s.heart_rate_hz, 1.0);
    EXPECT_LE(s.heart_rate_hz, 1.4);
    EXPECT_GT(s.skin_rgb[0], s.skin_rgb[1]);
    EXPECT_GT(s.skin_rgb[1], s.skin_rgb[2]);
    EXPECT_GT(s.distal.amplitude_dn, 0);
    EXPECT_LT(s.middle.amplitude_dn, 0);
    EXPECT_GT(s.skin.amplitude_dn, 0);
  }
  EXPECT_THROW(make_subject(-1, 0), nf::Error);
}

// --------------------------------------------------------------------------------- render

TEST(PhantomRender, DeterministicPerRngSeed) {
  const Renderer r(make_subject(1, 0), kSmall);
  std::mt19937_64 g1(7), g2(7), g3(8);
  const Vector3d f(0.5, -0.3, 3);
  const Pose p{2.0, 0.01, -0.02, 1.0};
  const cv::Mat a = r.render(f, p, 1.0, 1.0, g1), b = r.render(f, p, 1.0, 1.0, g2),
                c = r.render(f, p, 1.0, 1.0, g3);
  ASSERT_EQ(a.type(), CV_8UC3);
  ASSERT_EQ(a.size(), kSmall);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0);
  EXPECT_GT(cv::norm(a, c, cv::NORM_INF), 0);
  // The free function gives the same image as the renderer.
  std::mt19937_64 g4(7);
  EXPECT_EQ(cv::norm(a, render(make_subject(1, 0), f, p, 1.0, 1.0, g4, kSmall), cv::NORM_INF), 0);
}

TEST(PhantomRender, SceneLooksLikeAFinger) {
  const Renderer r(make_subject(0, 0), {320, 240});
  std::mt19937_64 g(3);
  const cv::Mat img = r.render(Vector3d::Zero(), {}, 0, 1, g);
  const cv::Mat labels = r.region_map();
  const cv::Mat bg = core(labels == 0, 3);
  const cv::Mat finger = labels != 0;
  // Dark background with ~1 DN noise; skin-like finger (R > G > B).
  cv::Scalar m, sd;
  cv::meanStdDev(img, m, sd, bg);
  EXPECT_GT(m[1], 8);
  EXPECT_LT(m[1], 27);
  EXPECT_GT(sd[1], 0.5);
  EXPECT_LT(sd[1], 3);
  const cv::Scalar fm = cv::mean(img, core(label_mask(r, Region::Skin)));
  EXPECT_GT(fm[0], fm[1]);
  EXPECT_GT(fm[1], fm[2]);
  // Finger ~45 % of the width, tip in view at the top, finger runs off the bottom.
  const cv::Mat row = finger.row(200);
  const double width = cv::countNonZero(row) / 320.0;
  EXPECT_NEAR(width, 0.45, 0.06);
  EXPECT_GT(cv::countNonZero(finger.row(239)), 100);
  EXPECT_EQ(cv::countNonZero(finger.row(5)), 0);
  EXPECT_GT(r.tip_px().y, 20);
  // All regions present.
  for (Region reg : {Region::Skin, Region::ProximalSkin, Region::NailMiddle, Region::NailDistal,
                     Region::Lunula, Region::FreeEdge})
    EXPECT_GT(cv::countNonZero(label_mask(r, reg)), 30) << static_cast<int>(reg);
}

TEST(PhantomRender, RegionResponsesToNormalForce) {
  for (int subject : {0, 5, 11}) {
    const Renderer r(make_subject(subject, 0), {320, 240});
    const cv::Mat i0 = clean(r, Vector3d::Zero()), i8 = clean(r, Vector3d(0, 0, 8));
    const cv::Mat lun = core(label_mask(r, Region::Lunula)), dist = core(label_mask(r, Region::NailDistal)),
                  mid = core(label_mask(r, Region::NailMiddle)), skin = core(label_mask(r, Region::Skin));
    ASSERT_GT(cv::countNonZero(lun), 10);
    // Lunula: no response in any channel.
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(mean_in(i8, lun, c), mean_in(i0, lun, c), 0.3) << subject;
    // Distal band whitens, middle nail reddens (green down), skin whitens.
    const double d_dist = mean_in(i8, dist) - mean_in(i0, dist);
    const double d_mid = mean_in(i8, mid) - mean_in(i0, mid);
    EXPECT_GT(d_dist, 10) << subject;
    EXPECT_LT(d_mid, -6) << subject;
    EXPECT_GT(mean_in(i8, skin) - mean_in(i0, skin), 4) << subject;
    // Green has the strongest response; red and blue respond less, same sign.
    const double d_red = mean_in(i8, dist, 0) - mean_in(i0, dist, 0);
    const double d_blue = mean_in(i8, dist, 2) - mean_in(i0, dist, 2);
    EXPECT_GT(d_red, 0.2 * d_dist);
    EXPECT_LT(d_red, 0.5 * d_dist);
    EXPECT_GT(d_blue, 0.3 * d_dist);
    EXPECT_LT(d_blue, 0.7 * d_dist);
  }
}

// Onset and saturation of the regional mean response: where its slope is 1/5 of the
// maximum (001 §IV-B).
TEST(PhantomRender, OnsetAndSaturationLevels) {
  const Subject s = make_subject(2, 0);
  const Renderer r(s, {320, 240});
  const cv::Mat dist = core(label_mask(r, Region::NailDistal)), mid = core(label_mask(r, Region::NailMiddle)),
                skin = core(label_mask(r, Region::Skin));
  const double step = 0.1;
  std::vector<double> fz, gd, gm, gs;
  for (double f = 0; f <= 12.0 + 1e-9; f += step) {
    const cv::Mat img = clean(r, Vector3d(0, 0, f));
    fz.push_back(f);
    gd.push_back(mean_in(img, dist));
    gm.push_back(mean_in(img, mid));
    gs.push_back(mean_in(img, skin));
  }
  auto range = [&](const std::vector<double>& g) {
    std::vector<double> slope(g.size(), 0);
    for (size_t i = 1; i + 1 < g.size(); ++i) slope[i] = std::abs(g[i + 1] - g[i - 1]) / (2 * step);
    const size_t imax = static_cast<size_t>(std::max_element(slope.begin(), slope.end()) - slope.begin());
    size_t lo = imax, hi = imax;
    while (lo > 0 && slope[lo] > slope[imax] / 5) --lo;
    while (hi + 1 < slope.size() && slope[hi] > slope[imax] / 5) ++hi;
    return std::pair<double, double>{fz[lo], fz[hi]};
  };
  const auto [d_on, d_sat] = range(gd);
  EXPECT_NEAR(d_on, s.distal.onset_n, 0.6);
  EXPECT_NEAR(d_sat, s.distal.saturation_n, 0.6);
  EXPECT_GE(d_on, 1.4);
  EXPECT_LE(d_sat, 6.6);
  const auto [m_on, m_sat] = range(gm);
  EXPECT_LE(m_on, 1.2);
  EXPECT_GE(m_sat, 1.0);
  EXPECT_LE(m_sat, 3.6);
  EXPECT_LT(gm.back(), gm.front());
  const auto [s_on, s_sat] = range(gs);
  EXPECT_GE(s_on, 2.5);
  EXPECT_LE(s_on, 5.5);
  EXPECT_GE(s_sat, 7.0);  // still rising past 6 N
}

TEST(PhantomRender, LateralShearPatternsMirror) {
  const Renderer r(make_subject(4, 0), {320, 240});
  const Vector3d base(0, 0, 3);
  cv::Mat i0, ip, im;
  clean(r, base).convertTo(i0, CV_32F);
  clean(r, base + Vector3d(2, 0, 0)).convertTo(ip, CV_32F);
  clean(r, base + Vector3d(-2, 0, 0)).convertTo(im, CV_32F);
  cv::Mat dp = ip - i0, dm = im - i0, dm_flip;
  cv::flip(dm, dm_flip, 1);
  auto corr = [](const cv::Mat& a, const cv::Mat& b) {
    const cv::Mat av = a.reshape(1, 1), bv = b.reshape(1, 1);
    const double ma = cv::mean(av)[0], mb = cv::mean(bv)[0];
    const cv::Mat ac = av - ma, bc = bv - mb;
    return ac.dot(bc) / std::sqrt(ac.dot(ac) * bc.dot(bc));
  };
  EXPECT_GT(corr(dp, dm_flip), 0.85);  // -fx is the mirror image of +fx
  EXPECT_LT(corr(dp, dm), -0.5);       // and roughly the opposite in place
  // +fx whitens one side of the nail/skin and darkens the other.
  cv::Mat g;
  cv::extractChannel(dp, g, 1);
  const cv::Mat finger = r.region_map() != 0;
  const cv::Mat left = finger.clone(), right = finger.clone();
  left(cv::Rect(160, 0, 160, 240)).setTo(0);
  right(cv::Rect(0, 0, 160, 240)).setTo(0);
  double mn, mx;
  cv::minMaxLoc(g, &mn, &mx, nullptr, nullptr, finger);
  EXPECT_GT(mx, 3);
  EXPECT_LT(mn, -3);
  EXPECT_GT(cv::mean(g, left)[0] - cv::mean(g, right)[0], 0.5);
}

TEST(PhantomRender, LongitudinalShearPatterns) {
  const Renderer r(make_subject(6, 0), {320, 240});
  cv::Mat i0, ipy, imy, imz;
  clean(r, Vector3d(0, 0, 2.5)).convertTo(i0, CV_32F);
  clean(r, Vector3d(0, 2.5, 2.5)).convertTo(ipy, CV_32F);
  clean(r, Vector3d(0, -2.5, 2.5)).convertTo(imy, CV_32F);
  clean(r, Vector3d(0, 0, 5.0)).convertTo(imz, CV_32F);
  const cv::Mat dpy = ipy - i0, dmy = imy - i0, dmz = imz - i0;
  auto corr = [](const cv::Mat& a, const cv::Mat& b) {
    const cv::Mat av = a.reshape(1, 1), bv = b.reshape(1, 1);
    return av.dot(bv) / std::sqrt(av.dot(av) * bv.dot(bv));
  };
  // -fy (pull toward the palm) looks like pressing harder; +fy has its own pattern.
  EXPECT_GT(corr(dmy, dmz), 0.3);
  EXPECT_GT(corr(dmy, dmz), corr(dpy, dmz) + 0.3);
  EXPECT_GT(cv::norm(dpy), 200);
  // The odd part of small shear is nearly linear: half the force, half the change.
  auto odd = [&](double fy) {
    cv::Mat p, m;
    clean(r, Vector3d(0, fy, 2.5)).convertTo(p, CV_32F);
    clean(r, Vector3d(0, -fy, 2.5)).convertTo(m, CV_32F);
    return cv::Mat((p - m) * 0.5);
  };
  EXPECT_NEAR(cv::norm(odd(0.5)) / cv::norm(odd(1.0)), 0.5, 0.1);
}

TEST(PhantomRender, PoseMovesTheFinger) {
  const Renderer r(make_subject(0, 0), {320, 240});
  const Pose p{5.0, 0.05, -0.03, 1.0};
  const cv::Point2d c0 = r.nail_center_px(), c1 = r.nail_center_px(p);
  EXPECT_NEAR(c1.x - c0.x, 0.05 * 320, 1e-9);
  EXPECT_NEAR(c1.y - c0.y, -0.03 * 320, 1e-9);
  // The region map follows the pose: its nail centroid moves with the nail centre.
  auto centroid = [](const cv::Mat& m) {
    const cv::Moments mo = cv::moments(m, true);
    return cv::Point2d(mo.m10 / mo.m00, mo.m01 / mo.m00);
  };
  const cv::Mat n0 = (r.region_map() >= 3) & (r.region_map() <= 7);
  const cv::Mat n1 = (r.region_map(p) >= 3) & (r.region_map(p) <= 7);
  const cv::Point2d d = centroid(n1) - centroid(n0);
  EXPECT_NEAR(d.x, c1.x - c0.x, 2.0);
  EXPECT_NEAR(d.y, c1.y - c0.y, 2.0);
  // The rendered finger moves too.
  const cv::Mat g0 = clean(r, Vector3d::Zero()), g1 = clean(r, Vector3d::Zero(), p);
  cv::Mat m0, m1;
  cv::extractChannel(g0, m0, 1);
  cv::extractChannel(g1, m1, 1);
  const Pose shift{0, 0.05, -0.03, 1.0};
  cv::extractChannel(clean(r, Vector3d::Zero(), shift), m1, 1);
  const cv::Point2d dg = centroid(m1 > 60) - centroid(m0 > 60);
  EXPECT_NEAR(dg.x, 0.05 * 320, 1.0);
}

// --------------------------------------------------------------------------------- trajectories

TEST(PhantomTrajectory, GridsInsideTheFrictionCone) {
  for (auto kind : {TrajectoryKind::Cartesian, TrajectoryKind::Cylindrical, TrajectoryKind::Random})
    for (auto order : {Order::Serpentine, Order::Shuffled}) {
      TrajectoryOptions t;
      t.kind = kind;
      t.order = order;
      const auto pts = make_setpoints(t, 9);
      ASSERT_GT(pts.size(), 100u);
      std::set<std::tuple<double, double, double>> unique;
      for (const auto& p : pts) {
        EXPECT_TRUE(inside_cone(p, t)) << p.transpose();
        EXPECT_LE(std::hypot(p.x(), p.y()), std::min(t.mu * p.z(), t.fs_max) + 1e-9);
        unique.insert({p.x(), p.y(), p.z()});
      }
      if (kind != TrajectoryKind::Random) {
        EXPECT_EQ(unique.size(), pts.size());
      } else {
        EXPECT_EQ(pts.size(), 200u);
      }
      if (order == Order::Serpentine && kind != TrajectoryKind::Random) {
        std::vector<double> steps;
        for (size_t i = 1; i < pts.size(); ++i) steps.push_back((pts[i] - pts[i - 1]).norm());
        std::nth_element(steps.begin(), steps.begin() + static_cast<long>(steps.size() / 2), steps.end());
        EXPECT_LE(steps[steps.size() / 2], 1.01 * t.df) << to_string(kind);
      }
    }
  // Cartesian grid values lie on the df lattice, covering the whole cone.
  TrajectoryOptions t;
  const auto pts = make_setpoints(t, 1);
  double max_fz = 0, max_fs = 0;
  for (const auto& p : pts) {
    EXPECT_NEAR(std::remainder(p.x(), t.df), 0, 1e-9);
    EXPECT_NEAR(std::remainder(p.z(), t.df), 0, 1e-9);
    max_fz = std::max(max_fz, p.z());
    max_fs = std::max(max_fs, std::hypot(p.x(), p.y()));
  }
  EXPECT_GT(max_fz, 9.0);
  EXPECT_GT(max_fs, 4.2);
}

TEST(PhantomTrajectory, PointsSubsamplesExactly) {
  TrajectoryOptions t;
  for (int n : {10, 300, 1000, 2500}) {
    t.points = n;
    const SetpointPlan p = plan_setpoints(t, 2);
    EXPECT_EQ(p.points.size(), static_cast<size_t>(n));
    EXPECT_GE(p.grid_size, static_cast<size_t>(n));
    EXPECT_LE(p.df_used, t.df + 1e-12);
    for (const auto& f : p.points) EXPECT_TRUE(inside_cone(f, t));
  }
  // Shuffling is seeded.
  t.order = Order::Shuffled;
  t.points = 0;
  EXPECT_EQ(make_setpoints(t, 5), make_setpoints(t, 5));
  EXPECT_NE(make_setpoints(t, 5), make_setpoints(t, 6));
}

TEST(PhantomTrajectory, RejectsBadOptions) {
  TrajectoryOptions t;
  t.df = 0;
  EXPECT_THROW(make_setpoints(t, 0), nf::Error);
  t = {};
  t.fz_max = -1;
  EXPECT_THROW(make_setpoints(t, 0), nf::Error);
  t = {};
  t.mu = 0;
  EXPECT_THROW(make_setpoints(t, 0), nf::Error);
  SessionOptions o;
  o.size = {10, 10};
  EXPECT_THROW(validate(o), nf::Error);
  o = {};
  o.exposure_us = 500000;
  EXPECT_THROW(validate(o), nf::Error);
}

TEST(PhantomTrajectory, ScheduleHoldAndRampTiming) {
  const std::vector<Vector3d> sp{{0, 0, 1}, {1, 0, 2}, {0, 1, 3}};
  const Schedule s(sp, 0.5, 0.1, 0.4, 0.5);
  for (size_t k = 0; k < sp.size(); ++k) {
    EXPECT_NEAR(s.hold_start_s(k), 0.5 + 0.1 + 0.5 * static_cast<double>(k), 1e-12);
    EXPECT_NEAR(s.hold_end_s(k), s.hold_start_s(k) + 0.4, 1e-12);
    EXPECT_TRUE(s.at(s.hold_start_s(k) + 0.2).isApprox(sp[k]));
  }
  EXPECT_TRUE(s.at(0.25).isZero());
  EXPECT_TRUE(s.at(0.55).isApprox(0.5 * sp[0]));                      // mid first ramp
  EXPECT_TRUE(s.at(s.hold_end_s(0) + 0.05).isApprox(0.5 * (sp[0] + sp[1])));
  EXPECT_NEAR(s.duration_s(), 0.5 + 3 * 0.5 + 0.1 + 0.5, 1e-12);
  EXPECT_TRUE(s.at(s.duration_s() - 0.1).isZero());
}

// --------------------------------------------------------------------------------- sessions

TEST(PhantomSession, HoldEndFramesAndForceStream) {
  SessionOptions o;
  o.size = kSmall;
  o.trajectory.points = 40;
  const Session s = simulate(o);
  ASSERT_EQ(s.frames.size(), 40u);
  const auto& t = o.trajectory;
  for (size_t k = 0; k < s.frames.size(); ++k) {
    const double hold_end = t.lead_in_s + static_cast<double>(k + 1) * (t.ramp_s + t.hold_s);
    const int64_t expect = o.t0_ns + std::llround((hold_end - o.exposure_us * 1e-6 / 2) * 1e9);
    EXPECT_EQ(s.frames[k].t_ns, expect);
    EXPECT_EQ(s.frames[k].setpoint_index, static_cast<int>(k));
    // Applied force tracks the setpoint with a small ripple.
    EXPECT_LT((s.frames[k].force - s.setpoints[k]).norm(), 0.1);
    EXPECT_GE(s.frames[k].force.z(), 0);
  }
  // 500 Hz, strictly increasing, covering the session.
  ASSERT_GT(s.forces.size(), 100u);
  for (size_t i = 1; i < s.forces.size(); ++i) ASSERT_EQ(s.forces[i].t_ns - s.forces[i - 1].t_ns, 2'000'000);
  EXPECT_EQ(s.forces.front().t_ns, o.t0_ns);
  EXPECT_GE(s.forces.back().t_ns, s.frames.back().t_ns);
  // Sensor noise during the zero-force lead-in (~0.007 N).
  double ss = 0;
  int n = 0;
  for (const auto& f : s.forces)
    if (f.t_ns < o.t0_ns + 450'000'000) {
      ss += f.w[0] * f.w[0];
      ++n;
    }
  EXPECT_NEAR(std::sqrt(ss / n), o.sensor_noise_n, 0.003);
}

TEST(PhantomSession, AllFramesAt30Fps) {
  SessionOptions o;
  o.size = kSmall;
  o.trajectory.points = 10;
  o.frames = FrameMode::All;
  const Session s = simulate(o);
  const double dur = o.trajectory.lead_in_s + 10 * 0.5 + o.trajectory.ramp_s + o.trajectory.tail_s;
  EXPECT_NEAR(static_cast<double>(s.frames.size()), dur * 30, 2);
  int held = 0;
  for (size_t i = 1; i < s.frames.size(); ++i) {
    const int64_t d = s.frames[i].t_ns - s.frames[i - 1].t_ns;
    EXPECT_NEAR(static_cast<double>(d), 1e9 / 30, 1.0);
    held += s.frames[i].setpoint_index >= 0;
  }
  EXPECT_NEAR(held, 10 * 0.4 * 30, 12);
}

// The coloration follows the force with a first-order lag (001 §VIII).
TEST(PhantomSession, ColorationLagsWithTau) {
  SessionOptions o = quiet_session();
  o.size = {320, 240};
  o.frames = FrameMode::All;
  o.trajectory.ramp_s = 0;
  o.trajectory.hold_s = 1.5;
  o.custom_setpoints = {Vector3d(1.0, 0, 0)};  // step in lateral shear at t = 0.5 s
  const Session s = simulate(o);
  const double tau = s.subject.tau_s;
  const Renderer r(s.subject, o.size);
  // Odd lateral-shear signal: left minus right distal nail.
  cv::Mat dist = core(label_mask(r, Region::NailDistal)), left = dist.clone(), right = dist.clone();
  left(cv::Rect(160, 0, 160, 240)).setTo(0);
  right(cv::Rect(0, 0, 160, 240)).setTo(0);
  auto signal = [&](const cv::Mat& img) { return mean_in(img, left) - mean_in(img, right); };
  const double s0 = signal(clean(r, Vector3d::Zero()));
  const double s1 = signal(clean(r, Vector3d(1.0, 0, 0)));
  ASSERT_GT(std::abs(s1 - s0), 2.0);
  int checked = 0;
  for (size_t i = 0; i < s.frames.size(); ++i) {
    const double t = static_cast<double>(s.frames[i].t_ns - o.t0_ns) * 1e-9 - 0.5;
    if (t < 0 || t > 1.4) continue;
    EXPECT_NEAR(s.frames[i].tissue.x(), 1 - std::exp(-t / tau), 5e-3);
    const double y = (signal(render_frame(r, s, i, o)) - s0) / (s1 - s0);
    EXPECT_NEAR(y, 1 - std::exp(-t / tau), 0.04) << "t=" << t;
    ++checked;
  }
  EXPECT_GT(checked, 35);
  // The sensor reports the true (undelayed) force.
  for (const auto& f : s.forces)
    if (f.t_ns > o.t0_ns + 520'000'000 && f.t_ns < o.t0_ns + 1'900'000'000) {
      ASSERT_NEAR(f.w[0], 1.0, 1e-9);
    }
}

TEST(PhantomSession, PoseJitterKeepsTipInView) {
  SessionOptions o;
  o.size = {320, 240};
  o.trajectory.points = 300;
  const Session s = simulate(o);
  const Geometry g = nominal_geometry(s.subject, o.size);
  double sum2 = 0, max_angle = 0;
  for (const auto& f : s.frames) {
    const cv::Point2d tip = apply_pose(g, f.pose, g.tip_px);
    EXPECT_GT(tip.y, 0.03 * 240);
    EXPECT_GT(tip.x, 20);
    EXPECT_LT(tip.x, 300);
    sum2 += f.pose.angle_deg * f.pose.angle_deg;
    max_angle = std::max(max_angle, std::abs(f.pose.angle_deg));
    EXPECT_NEAR(f.light_gain, 1.0, 0.0151);
  }
  EXPECT_NEAR(std::sqrt(sum2 / static_cast<double>(s.frames.size())), 3.0, 1.0);
  EXPECT_LE(max_angle, 8.0);
}

TEST(PhantomSession, ImportDirIsDeterministicAndWellFormed) {
  SessionOptions o;
  o.size = kSmall;
  o.trajectory.points = 12;
  o.seed = 5;
  const fs::path a = temp_dir("a"), b = temp_dir("b"), c = temp_dir("c");
  write_import_dir(o, a);
  write_import_dir(o, b);
  o.seed = 6;
  write_import_dir(o, c);
  EXPECT_FALSE(fs::exists(a.string() + ".tmp"));

  for (const char* f : {"frames.csv", "forces.csv", "meta.json", "phantom_truth.csv", "frames/000000.png",
                        "frames/000011.png"})
    EXPECT_EQ(slurp(a / f), slurp(b / f)) << f;
  EXPECT_NE(slurp(a / "frames/000003.png"), slurp(c / "frames/000003.png"));
  EXPECT_NE(slurp(a / "forces.csv"), slurp(c / "forces.csv"));
  EXPECT_FALSE(fs::exists(a / "frames/000012.png"));
  EXPECT_FALSE(fs::exists(a / "labels.csv"));

  const auto fl = lines(a / "frames.csv");
  ASSERT_EQ(fl.size(), 13u);
  EXPECT_EQ(fl[0], "frame,t_ns");
  long long prev = -1;
  for (size_t i = 1; i < fl.size(); ++i) {
    long long frame = 0, t = 0;
    ASSERT_EQ(std::sscanf(fl[i].c_str(), "%lld,%lld", &frame, &t), 2);
    EXPECT_EQ(frame, static_cast<long long>(i - 1));
    EXPECT_GT(t, prev);
    prev = t;
  }
  const auto force_lines = lines(a / "forces.csv");
  EXPECT_EQ(force_lines[0], "t_ns,fx,fy,fz,tx,ty,tz");
  prev = -1;
  for (size_t i = 1; i < force_lines.size(); ++i) {
    long long t = 0;
    double w[6];
    ASSERT_EQ(std::sscanf(force_lines[i].c_str(), "%lld,%lf,%lf,%lf,%lf,%lf,%lf", &t, &w[0], &w[1], &w[2],
                          &w[3], &w[4], &w[5]),
              7);
    EXPECT_GT(t, prev);
    prev = t;
  }

  const auto meta = nlohmann::json::parse(slurp(a / "meta.json"));
  EXPECT_EQ(meta["generator"], "nailforce-phantom");
  EXPECT_EQ(meta["subject"], "P00");
  EXPECT_EQ(meta["seed"], 5);
  EXPECT_EQ(meta["camera"]["width"], 160);
  EXPECT_EQ(meta["camera"]["height"], 120);
  EXPECT_EQ(meta["camera"]["exposure_us"], 8000.0);
  EXPECT_TRUE(meta["truth"]["tau_s"].is_number());
  EXPECT_EQ(meta["trajectory"]["setpoints"], 12);

  // PNGs are RGB on disk: the finger is redder than it is blue.
  const cv::Mat bgr = cv::imread((a / "frames/000000.png").string(), cv::IMREAD_UNCHANGED);
  ASSERT_EQ(bgr.type(), CV_8UC3);
  const cv::Scalar m = cv::mean(bgr(cv::Rect(70, 70, 20, 20)));
  EXPECT_GT(m[2], m[0] + 20);  // imread gives BGR: red (index 2) > blue (index 0)

  // Existing directories are refused unless overwriting.
  EXPECT_THROW(write_import_dir(o, a), nf::Error);
  EXPECT_NO_THROW(write_import_dir(o, a, {}, true));
  for (const auto& d : {a, b, c}) fs::remove_all(d);
}

TEST(PhantomSession, DirectionMode) {
  SessionOptions o;
  o.size = kSmall;
  o.directions = true;
  o.recordings = 3;
  o.frames_per_class = 4;
  const Session s = simulate(o);
  ASSERT_EQ(s.frames.size(), 6u * 3 * 4);
  std::map<int, int> count;
  std::set<std::tuple<double, double, double>> rec_poses;
  for (size_t i = 0; i < s.frames.size(); ++i) {
    const FrameTruth& f = s.frames[i];
    if (i > 0) {
      EXPECT_GT(f.t_ns, s.frames[i - 1].t_ns);
    }
    ++count[f.label];
    const Vector3d& sp = s.setpoints[static_cast<size_t>(f.setpoint_index)];
    switch (f.label) {
      case 0: EXPECT_GE(sp.x(), 2.0); break;
      case 1: EXPECT_LE(sp.x(), -2.0); break;
      case 2: EXPECT_GE(sp.y(), 2.0); break;
      case 3: EXPECT_LE(sp.y(), -2.0); break;
      case 4:
        EXPECT_GE(sp.z(), 3.0);
        EXPECT_LT(std::hypot(sp.x(), sp.y()), 1.0);
        break;
      case 5: EXPECT_LT(sp.z(), 0.5); break;
      default: ADD_FAILURE();
    }
    if (f.label <= 3) {
      EXPECT_GE(sp.z(), 2.0);
    }
    rec_poses.insert({std::round(f.pose.scale * 1e6), static_cast<double>(f.recording), 0});
  }
  for (int c = 0; c < 6; ++c) EXPECT_EQ(count[c], 12);
  EXPECT_EQ(rec_poses.size(), 3u);  // one scale per recording

  const fs::path d = temp_dir("dir");
  write_import_dir(o, d);
  const auto l = lines(d / "labels.csv");
  ASSERT_EQ(l.size(), 73u);
  EXPECT_EQ(l[0], "frame,subject,direction");
  std::set<std::string> seen;
  for (size_t i = 1; i < l.size(); ++i) {
    const auto p = l[i].rfind(',');
    seen.insert(l[i].substr(p + 1));
    EXPECT_EQ(l[i].substr(0, l[i].find(',')), std::to_string(i - 1));
  }
  EXPECT_EQ(seen, (std::set<std::string>{"+fx", "-fx", "+fy", "-fy", "-fz", "zero"}));
  fs::remove_all(d);
}

// A linear model on 20x20 green images predicts force well (the premise of 001/002).
TEST(PhantomSession, LinearModelPredictsForce) {
  SessionOptions cal;
  cal.size = kSmall;
  cal.pose_jitter = false;  // registration is the estimator's job, not this test's
  cal.trajectory.points = 500;
  cal.seed = 11;
  SessionOptions val = cal;
  val.trajectory.kind = TrajectoryKind::Random;
  val.trajectory.points = 120;
  val.seed = 12;
  auto features = [](const SessionOptions& o, const Session& s) {
    const Renderer r(s.subject, o.size);
    Eigen::MatrixXd X(static_cast<Eigen::Index>(s.frames.size()), 401);
    for (size_t i = 0; i < s.frames.size(); ++i) {
      cv::Mat g, small;
      cv::extractChannel(render_frame(r, s, i, o), g, 1);
      cv::resize(g, small, {20, 20}, 0, 0, cv::INTER_AREA);
      for (int p = 0; p < 400; ++p) X(static_cast<Eigen::Index>(i), p) = small.at<uint8_t>(p / 20, p % 20);
      X(static_cast<Eigen::Index>(i), 400) = 1;
    }
    return X;
  };
  auto targets = [](const Session& s) {
    // Sensor force at the frame time (nearest sample), as an estimator would pair it.
    Eigen::MatrixXd Y(static_cast<Eigen::Index>(s.frames.size()), 3);
    for (size_t i = 0; i < s.frames.size(); ++i) {
      auto it = std::lower_bound(s.forces.begin(), s.forces.end(), s.frames[i].t_ns,
                                 [](const nf::ForceSample& f, int64_t t) { return f.t_ns < t; });
      for (int a = 0; a < 3; ++a) Y(static_cast<Eigen::Index>(i), a) = it->w[static_cast<size_t>(a)];
    }
    return Y;
  };
  const Session sc = simulate(cal), sv = simulate(val);
  const Eigen::MatrixXd Xc = features(cal, sc), Yc = targets(sc), Xv = features(val, sv), Yv = targets(sv);
  const double lambda = 100;  // ridge
  Eigen::MatrixXd A = Xc.transpose() * Xc;
  A.diagonal().array() += lambda;
  const Eigen::MatrixXd B = A.ldlt().solve(Xc.transpose() * Yc);
  const Eigen::MatrixXd E = Xv * B - Yv;
  const Eigen::Vector3d rms = (E.array().square().colwise().mean()).sqrt();
  std::printf("linear-model RMS fx %.3f fy %.3f fz %.3f N\n", rms.x(), rms.y(), rms.z());
  EXPECT_LT(rms.x(), 0.3);
  EXPECT_LT(rms.y(), 0.3);
  EXPECT_LT(rms.z(), 0.8);
}
