// Phantom population families (issue 17): per-pixel tissue dynamics, appearance
// variation, the smooth trajectory, and that the classic population is unchanged.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <string>

#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "tools/phantom/phantom.h"

using namespace nf::phantom;
using Eigen::Vector3d;

namespace {

// FNV-1a over bytes.
struct Hash {
  uint64_t h = 1469598103934665603ULL;
  void add(const void* p, size_t n) {
    const auto* b = static_cast<const unsigned char*>(p);
    for (size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ULL;
  }
  void add(double v) {
    char buf[40];
    const int n = std::snprintf(buf, sizeof buf, "%.9g;", v);
    add(buf, static_cast<size_t>(n));
  }
};

uint64_t session_hash(const SessionOptions& o, size_t frames_to_render) {
  const Session s = simulate(o);
  Hash h;
  for (const auto& f : s.forces)
    for (double w : f.w) h.add(w);
  for (const auto& f : s.frames) {
    h.add(static_cast<double>(f.t_ns));
    for (int a = 0; a < 3; ++a) h.add(f.tissue[a]);
    h.add(f.pose.angle_deg);
    h.add(f.light_gain);
  }
  const Renderer r(s.subject, o.size);
  for (size_t i = 0; i < std::min(frames_to_render, s.frames.size()); ++i) {
    const cv::Mat img = render_frame(r, s, i * (s.frames.size() / frames_to_render), o);
    h.add(img.data, img.total() * img.elemSize());
  }
  return h.h;
}

const RenderOptions kClean{false, false};

cv::Mat clean(const Renderer& r, const Vector3d& f) {
  std::mt19937_64 rng(1);
  return r.render(f, {}, 0.0, 1.0, rng, kClean);
}
cv::Mat clean(const Renderer& r, const std::vector<Vector3d>& states) {
  std::mt19937_64 rng(1);
  return r.render_lagged(states, {}, 0.0, 1.0, rng, kClean);
}

double mean_in(const cv::Mat& rgb, const cv::Mat& mask, int c = 1) {
  std::vector<cv::Mat> ch;
  cv::split(rgb, ch);
  return cv::mean(ch[static_cast<size_t>(c)], mask)[0];
}

cv::Mat region(const Renderer& r, Region reg, int erode_px = 2) {
  cv::Mat m = r.region_map() == static_cast<int>(reg), out;
  cv::erode(m, out, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * erode_px + 1, 2 * erode_px + 1)));
  return out;
}

// A regional-tau subject with exactly one τ per region: no pixel spread, no slow patches.
Subject pure_regions(double distal, double middle, double skin, double unload = 1.0) {
  Subject s = make_family_subject("regional-tau", 1, 0);
  auto& d = s.dynamics;
  d.tau_distal_s = distal;
  d.tau_middle_s = middle;
  d.tau_skin_s = skin;
  d.tau_proximal_s = middle;
  d.tau_spread = 0;
  d.slow_patch_share = 0;
  d.unload_ratio = unload;
  d.level_slope_per_n = 0;
  d.slow_weight = 0;
  return s;
}

// First time [s] at which y(t) (sampled every dt from 0) crosses `level`, linearly
// interpolated; -1 if never.
double crossing(const std::vector<double>& y, double dt, double level) {
  for (size_t i = 1; i < y.size(); ++i)
    if ((y[i - 1] - level) * (y[i] - level) <= 0 && y[i] != y[i - 1])
      return dt * (static_cast<double>(i - 1) + (level - y[i - 1]) / (y[i] - y[i - 1]));
  return -1;
}

}  // namespace

// The classic population (no family) is what it was before the families existed: these
// hashes were taken from the phantom before issue 17's changes. Rounding of libm's exp/pow
// enters them; a toolchain change that moves them must be checked, not just re-recorded.
TEST(PhantomClassic, SessionsUnchanged) {
  SessionOptions a;
  a.size = {160, 120};
  a.trajectory.points = 30;
  a.seed = 3;
  a.subject = 2;
  SessionOptions b = a;
  b.frames = FrameMode::All;
  b.trajectory.points = 6;
  b.subject = 5;
  SessionOptions c = a;
  c.trajectory.kind = TrajectoryKind::Random;
  c.trajectory.points = 20;
  c.size = {320, 240};
  const uint64_t ha = session_hash(a, 5), hb = session_hash(b, 6), hc = session_hash(c, 4);
  std::printf("classic hashes %016llx %016llx %016llx\n", static_cast<unsigned long long>(ha),
              static_cast<unsigned long long>(hb), static_cast<unsigned long long>(hc));
  EXPECT_EQ(ha, 0xc130c0a680ab3fd9ULL);
  EXPECT_EQ(hb, 0xb876c4c29c0cc9d8ULL);
  EXPECT_EQ(hc, 0x8f882f00d8f0da50ULL);
}

// ------------------------------------------------------------------------------ families

TEST(PhantomFamilies, NamedSeededAndOneHeldBack) {
  std::set<std::string> names;
  int held_back = 0;
  for (const auto& f : families()) {
    names.insert(f.name);
    held_back += f.held_back;
    EXPECT_FALSE(f.description.empty());
  }
  EXPECT_EQ(held_back, 1);
  EXPECT_TRUE(family_info("mixed").held_back);
  for (const char* n : {"classic", "regional-tau", "two-term", "faint", "dark-smooth", "geometry", "webcam"})
    EXPECT_TRUE(names.count(n)) << n;
  EXPECT_THROW(family_info("nope"), nf::Error);
  EXPECT_THROW(make_family_subject("nope", 0, 0), nf::Error);
  // classic is make_subject; the others are seeded, differ by index, and carry their family.
  EXPECT_EQ(make_family_subject("classic", 3, 0).texture_seed, make_subject(3, 0).texture_seed);
  EXPECT_TRUE(make_family_subject("", 3, 0).dynamics.elements.empty());
  for (const auto& f : families()) {
    if (f.name == "classic") continue;
    const Subject a = make_family_subject(f.name, 2, 7), b = make_family_subject(f.name, 2, 7),
                  c = make_family_subject(f.name, 3, 7);
    EXPECT_EQ(a.family, f.name);
    EXPECT_EQ(a.texture_seed, b.texture_seed);
    EXPECT_EQ(a.dynamics.tau_distal_s, b.dynamics.tau_distal_s);
    EXPECT_NE(a.dynamics.tau_distal_s, c.dynamics.tau_distal_s);
    EXPECT_NE(a.texture_seed, make_subject(2, 7).texture_seed);  // not the classic subject
    ASSERT_GE(a.dynamics.elements.size(), 2u) << f.name;
    for (double t : {a.dynamics.tau_distal_s, a.dynamics.tau_middle_s, a.dynamics.tau_skin_s,
                     a.dynamics.tau_proximal_s}) {
      EXPECT_GE(t, 0.1);
      EXPECT_LE(t, 0.4);
    }
  }
  EXPECT_GT(make_family_subject("two-term", 0, 0).dynamics.slow_weight, 0.1);
  EXPECT_EQ(make_family_subject("regional-tau", 0, 0).dynamics.slow_weight, 0.0);
}

// ------------------------------------------------------------------------------ tissue

TEST(PhantomTissue, ClassicIsOneFirstOrderLag) {
  const Subject s = make_subject(4, 0);
  TissueState t(s);
  ASSERT_EQ(t.size(), 1u);
  t.reset(Vector3d::Zero());
  for (int i = 1; i <= 600; ++i) {
    t.step(0.001, Vector3d(1, -2, 3));
    const double y = 1 - std::exp(-i * 0.001 / s.tau_s);
    ASSERT_NEAR(t.reference().x(), y, 1e-9);
    ASSERT_NEAR(t.reference().z(), 3 * y, 1e-9);
  }
}

TEST(PhantomTissue, LoadingUnloadingLevelAndSlowTerm) {
  Subject s = pure_regions(0.2, 0.2, 0.2, 1.6);
  TissueState t(s);
  const size_t k = t.reference_index();
  const double tau = t.element_tau_s()[k];
  // Loading 0 -> 1 N, then unloading 1 -> 0 N: 63 % at tau, then at 1.6 tau.
  auto run = [&](Vector3d from, Vector3d to, int axis) {
    t.reset(from);
    std::vector<double> y;
    for (int i = 0; i < 3000; ++i) {
      y.push_back((t.states()[k][axis] - from[axis]) / (to[axis] - from[axis]));
      t.step(0.001, to);
    }
    return crossing(y, 0.001, 1 - std::exp(-1.0));
  };
  EXPECT_NEAR(run(Vector3d::Zero(), Vector3d(1, 0, 0), 0), tau, 0.002);
  EXPECT_NEAR(run(Vector3d(1, 0, 0), Vector3d::Zero(), 0), 1.6 * tau, 0.003);
  EXPECT_NEAR(run(Vector3d(0, 0, 2), Vector3d::Zero(), 2), 1.6 * tau, 0.003);
  // Force level: tau x (1 + slope (fz - ref)) -> a small step near 7 N is slower than near 1 N.
  s.dynamics.unload_ratio = 1;
  s.dynamics.level_slope_per_n = 0.05;
  t = TissueState(s);
  const double lo = run(Vector3d(0, 0, 1.0), Vector3d(0, 0, 1.1), 2);
  const double hi = run(Vector3d(0, 0, 7.0), Vector3d(0, 0, 7.1), 2);
  EXPECT_NEAR(lo, tau * (1 + 0.05 * (1.0 - 3.0)), 0.004);
  EXPECT_NEAR(hi, tau * (1 + 0.05 * (7.0 - 3.0)), 0.004);
  // A slow second term: after 1 s (5 fast tau) the state still lacks w * exp(-1 / slow_tau).
  s.dynamics.level_slope_per_n = 0;
  s.dynamics.slow_weight = 0.25;
  s.dynamics.slow_tau_s = 1.4;
  t = TissueState(s);
  t.reset(Vector3d::Zero());
  for (int i = 0; i < 1000; ++i) t.step(0.001, Vector3d(0, 0, 1));
  const double expect = 0.75 * (1 - std::exp(-1.0 / tau)) + 0.25 * (1 - std::exp(-1.0 / 1.4));
  EXPECT_NEAR(t.states()[k].z(), expect, 1e-6);
  EXPECT_LT(t.states()[k].z(), 0.9);
  // advance(): 1 ms steps to the given time, first call resets.
  TissueState a(s), b(s);
  a.advance(5'000'000, Vector3d::Zero());
  a.advance(105'000'000, Vector3d(0, 0, 1));
  b.reset(Vector3d::Zero());
  for (int i = 0; i < 100; ++i) b.step(0.001, Vector3d(0, 0, 1));
  EXPECT_NEAR(a.states()[k].z(), b.states()[k].z(), 1e-12);
}

// Each region's coloration reaches 63 % of a step at its own time constant (001 §VIII), in
// the rendered image; unloading at unload_ratio times it.
TEST(PhantomTissue, RegionsFollowTheirOwnTau) {
  const double tau_d = 0.12, tau_m = 0.36, tau_s = 0.22, unload = 1.5;
  const Subject s = pure_regions(tau_d, tau_m, tau_s, unload);
  const Renderer r(s, {320, 240});
  ASSERT_EQ(r.lag_elements(), s.dynamics.elements.size());
  const cv::Mat finger = r.region_map() != 0;
  auto side = [&](const cv::Mat& m, bool left) {
    cv::Mat out = m.clone();
    const int cx = static_cast<int>(std::lround(r.nail_center_px().x));
    if (left) out(cv::Rect(cx, 0, 320 - cx, 240)).setTo(0);
    else out(cv::Rect(0, 0, cx, 240)).setTo(0);
    return out;
  };
  struct Probe {
    const char* name;
    cv::Mat left, right;
    double tau;
    std::vector<double> up, down;
  };
  std::vector<Probe> probes;
  for (auto [reg, tau, name] : {std::tuple{Region::NailDistal, tau_d, "distal"},
                                std::tuple{Region::NailMiddle, tau_m, "middle"},
                                std::tuple{Region::Skin, tau_s, "skin"}}) {
    const cv::Mat m = region(r, reg, 3);
    probes.push_back({name, side(m, true), side(m, false), tau, {}, {}});
  }
  const Vector3d f1(1.0, 0, 0);
  auto signal = [&](const cv::Mat& img, const Probe& p) { return mean_in(img, p.left) - mean_in(img, p.right); };
  const cv::Mat i0 = clean(r, Vector3d::Zero()), i1 = clean(r, f1);
  for (auto& p : probes) ASSERT_GT(std::abs(signal(i1, p) - signal(i0, p)), 1.0) << p.name;
  TissueState t(s);
  const double dt = 0.01;
  for (int phase = 0; phase < 2; ++phase) {
    t.reset(phase == 0 ? Vector3d::Zero() : f1);
    const Vector3d target = phase == 0 ? f1 : Vector3d::Zero();
    for (int i = 0; i <= 150; ++i) {
      const cv::Mat img = clean(r, t.states());
      for (auto& p : probes) {
        const double y = (signal(img, p) - signal(i0, p)) / (signal(i1, p) - signal(i0, p));
        (phase == 0 ? p.up : p.down).push_back(phase == 0 ? y : 1 - y);
      }
      for (int j = 0; j < 10; ++j) t.step(0.001, target);
    }
  }
  const double level = 1 - std::exp(-1.0);
  for (const auto& p : probes) {
    const double up = crossing(p.up, dt, level), down = crossing(p.down, dt, level);
    std::printf("%s: tau %.3f  63 %% loading %.3f s, unloading %.3f s\n", p.name, p.tau, up, down);
    EXPECT_NEAR(up, p.tau, 0.12 * p.tau) << p.name;
    EXPECT_NEAR(down, unload * p.tau, 0.12 * unload * p.tau) << p.name;
  }
}

TEST(PhantomTissue, EqualStatesRenderTheClassicImage) {
  const Subject s = make_family_subject("regional-tau", 0, 0);
  const Renderer r(s, {160, 120});
  const Vector3d f(0.7, -1.2, 4.0);
  const std::vector<Vector3d> states(r.lag_elements(), f);
  EXPECT_LE(cv::norm(clean(r, f), clean(r, states), cv::NORM_INF), 1.0);
  // A classic subject has one element: render_lagged is render, exactly.
  const Renderer rc(make_subject(3, 0), {160, 120});
  ASSERT_EQ(rc.lag_elements(), 1u);
  EXPECT_EQ(cv::norm(clean(rc, f), clean(rc, std::vector<Vector3d>{f}), cv::NORM_INF), 0.0);
  EXPECT_THROW(clean(r, std::vector<Vector3d>(2, f)), nf::Error);
  // Different states: a different image.
  std::vector<Vector3d> mixed = states;
  for (size_t k = 0; k < mixed.size() / 2; ++k) mixed[k] = Vector3d::Zero();
  EXPECT_GT(cv::norm(clean(r, f), clean(r, mixed), cv::NORM_INF), 5.0);
}

// The per-pixel τ map: regions at their τ, pixel spread, and a few slow patches.
TEST(PhantomTissue, TauMapHasRegionsSpreadAndSlowPatches) {
  const Subject s = make_family_subject("regional-tau", 2, 0);
  const Renderer r(s, {320, 240});
  const cv::Mat tau = r.tau_map();
  const cv::Mat finger = r.region_map() != 0;
  std::vector<float> v;
  for (int y = 0; y < tau.rows; ++y)
    for (int x = 0; x < tau.cols; ++x)
      if (finger.at<uint8_t>(y, x)) v.push_back(tau.at<float>(y, x));
  ASSERT_GT(v.size(), 5000u);
  std::sort(v.begin(), v.end());
  const double rmax = std::max({s.dynamics.tau_distal_s, s.dynamics.tau_middle_s, s.dynamics.tau_skin_s,
                                s.dynamics.tau_proximal_s});
  size_t slow = 0;
  for (float x : v) slow += x > 1.9 * rmax;
  const double share = double(slow) / double(v.size());
  EXPECT_GT(share, 0.3 * s.dynamics.slow_patch_share);
  EXPECT_LT(share, 1.5 * s.dynamics.slow_patch_share);
  EXPECT_GT(v[v.size() / 2], 0.09);
  EXPECT_LT(v[v.size() / 2], 0.45);
  // Median τ of the distal band is near its region τ (the spread is smooth, +-tau_spread in log).
  std::vector<float> d;
  const cv::Mat dm = region(r, Region::NailDistal, 3);
  for (int y = 0; y < tau.rows; ++y)
    for (int x = 0; x < tau.cols; ++x)
      if (dm.at<uint8_t>(y, x)) d.push_back(tau.at<float>(y, x));
  ASSERT_GT(d.size(), 50u);
  std::nth_element(d.begin(), d.begin() + static_cast<long>(d.size() / 2), d.end());
  EXPECT_NEAR(std::log(d[d.size() / 2] / s.dynamics.tau_distal_s), 0.0, 0.25);
}

// ------------------------------------------------------------------------------ appearance

TEST(PhantomAppearance, DarkSkinFaintContrastAndTexture) {
  auto skin_g = [](const Subject& s) {
    const Renderer r(s, {320, 240});
    return mean_in(clean(r, Vector3d::Zero()), region(r, Region::Skin));
  };
  // Rest contrast: how far the nail is from a nail of the skin's own colour, as a
  // fraction of the image level (same shading on both sides of the comparison).
  auto contrast = [](const Subject& s) {
    Subject flat = s;
    flat.nail_rgb = s.skin_rgb;
    const Renderer r(s, {320, 240}), rf(flat, {320, 240});
    const cv::Mat mid = region(r, Region::NailMiddle);
    const double a = mean_in(clean(r, Vector3d::Zero()), mid), b = mean_in(clean(rf, Vector3d::Zero()), mid);
    return std::abs(a - b) / b;
  };
  // Texture: green's deviation from the same finger without texture, relative, over the
  // finger away from the nail.
  auto texture = [](const Subject& s) {
    Subject plain = s;
    plain.texture_gain = 0;
    const Renderer r(s, {320, 240}), rp(plain, {320, 240});
    cv::Mat a, b;
    cv::extractChannel(clean(r, Vector3d::Zero()), a, 1);
    cv::extractChannel(clean(rp, Vector3d::Zero()), b, 1);
    a.convertTo(a, CV_32F);
    b.convertTo(b, CV_32F);
    const cv::Mat skin = (r.region_map() == static_cast<int>(Region::Skin)) |
                         (r.region_map() == static_cast<int>(Region::FingerOther));
    cv::Scalar m, sd;
    cv::meanStdDev((a - b) / (b + 1), m, sd, skin);
    return sd[0];
  };
  for (int i = 0; i < 3; ++i) {
    const Subject classic = make_subject(i, 0), dark = make_family_subject("dark-smooth", i, 0);
    EXPECT_LT(skin_g(dark), 95) << i;
    EXPECT_LT(skin_g(dark), 0.75 * skin_g(classic)) << i;
    EXPECT_LT(contrast(make_family_subject("faint", i + 4, 0)), 0.5 * contrast(classic)) << i;
    EXPECT_GT(contrast(make_family_subject("strong-textured", i, 0)), 1.3 * contrast(classic)) << i;
    EXPECT_GT(texture(make_family_subject("strong-textured", i, 0)),
              2.0 * texture(make_family_subject("faint", i + 4, 0)))
        << i;
  }
}

TEST(PhantomAppearance, FreeEdgeAndLunulaByFaintSubject) {
  for (int i = 0; i < 4; ++i) {
    const Subject s = make_family_subject("faint", i, 0);
    const Renderer r(s, {320, 240});
    const int edge = cv::countNonZero(r.region_map() == static_cast<int>(Region::FreeEdge));
    const int lunula = cv::countNonZero(r.region_map() == static_cast<int>(Region::Lunula));
    EXPECT_EQ(s.free_edge_visible, (i & 1) != 0);
    EXPECT_EQ(s.lunula_visible, (i & 2) != 0);
    if (s.free_edge_visible) EXPECT_GT(edge, 30) << i;
    else EXPECT_EQ(edge, 0) << i;
    if (s.lunula_visible) EXPECT_GT(lunula, 30) << i;
    else EXPECT_EQ(lunula, 0) << i;
    // Without a free edge the distal band reaches the tip and still whitens under force.
    const cv::Mat dist = region(r, Region::NailDistal);
    EXPECT_GT(mean_in(clean(r, Vector3d(0, 0, 8)), dist) - mean_in(clean(r, Vector3d::Zero()), dist), 8) << i;
  }
}

TEST(PhantomAppearance, GeometryAndWebcam) {
  for (int i = 0; i < 3; ++i) {
    const Subject s = make_family_subject("geometry", i, 0);
    const Renderer r(s, {320, 240});
    const cv::Mat finger = r.region_map() != 0;
    const cv::Mat row = finger.row(230);
    EXPECT_NEAR(cv::countNonZero(row) / 320.0, s.finger_width_frac, 0.04) << i;
    EXPECT_NEAR(r.tip_px().x, 159.5 + s.axis_offset_frac * 320, 1e-6);
    EXPECT_GT(s.light_tilt, 0.05);
  }
  double wmin = 1, wmax = 0;
  for (int i = 0; i < 12; ++i) {
    const double w = make_family_subject("geometry", i, 0).finger_width_frac;
    wmin = std::min(wmin, w);
    wmax = std::max(wmax, w);
  }
  EXPECT_LT(wmin, 0.38);  // beyond the classic 0.41-0.49 on both sides
  EXPECT_GT(wmax, 0.51);

  const Subject w0 = make_family_subject("webcam", 0, 0), w1 = make_family_subject("webcam", 1, 0);
  EXPECT_EQ(w0.camera_size, cv::Size(160, 120));
  EXPECT_EQ(w1.camera_size, cv::Size(320, 240));
  // Camera noise scales with noise_gain: two noisy renders of the same state, background.
  auto noise_sd = [](const Subject& s) {
    const Renderer r(s, {160, 120});
    std::mt19937_64 g1(1), g2(2);
    cv::Mat a, b;
    r.render(Vector3d::Zero(), {}, 0, 1, g1, {true, false}).convertTo(a, CV_32F);
    r.render(Vector3d::Zero(), {}, 0, 1, g2, {true, false}).convertTo(b, CV_32F);
    cv::Scalar m, sd;
    cv::Mat bg;
    cv::erode(r.region_map() == 0, bg, cv::Mat::ones(5, 5, CV_8U));
    cv::meanStdDev(a - b, m, sd, bg);
    return sd[1] / std::sqrt(2.0);
  };
  Subject plain = w0;
  plain.noise_gain = 1;
  EXPECT_NEAR(noise_sd(w0) / noise_sd(plain), w0.noise_gain, 0.15 * w0.noise_gain);
  plain.defocus_px = 0;
  // Defocus: edges are softer than without it.
  auto edge = [](const Subject& s) {
    const Renderer r(s, {160, 120});
    cv::Mat g, gx;
    cv::extractChannel(clean(r, Vector3d::Zero()), g, 1);
    cv::Sobel(g, gx, CV_32F, 1, 0);
    return gx.dot(gx);  // gradient energy: blur lowers it
  };
  EXPECT_LT(edge(w0), 0.92 * edge(plain));  // defocus_px >= 0.5 at 160x120
}

TEST(PhantomAppearance, EveryFamilyDrawsAWholeFingerInView) {
  for (const auto& fam : families())
    for (int i = 0; i < 4; ++i) {
      const Subject s = make_family_subject(fam.name, i, 0);
      const cv::Size size = s.camera_size.width > 0 ? s.camera_size : cv::Size(320, 240);
      const Renderer r(s, size);
      const cv::Mat labels = r.region_map();
      const double px = size.area() / 76800.0;  // pixels per 320x240 pixel
      for (Region reg : {Region::NailDistal, Region::NailMiddle, Region::Skin})
        EXPECT_GT(cv::countNonZero(labels == static_cast<int>(reg)), 40 * px) << fam.name << " " << i;
      EXPECT_EQ(cv::countNonZero(labels.row(0) != 0), 0) << fam.name << " " << i;  // tip in view
      EXPECT_GT(cv::countNonZero(labels.row(size.height - 1) != 0), 0) << fam.name << " " << i;
      // Skin is skin-coloured (R > G > B) and not clipped.
      const cv::Scalar m = cv::mean(clean(r, Vector3d::Zero()), region(r, Region::Skin, 1));
      EXPECT_GT(m[0], m[1]) << fam.name << " " << i;
      EXPECT_GT(m[1], m[2]) << fam.name << " " << i;
      EXPECT_LT(m[0], 250) << fam.name << " " << i;
    }
}

// ------------------------------------------------------------------------------ sessions

TEST(PhantomFamilySession, SmoothGraspTrajectory) {
  SessionOptions o;
  o.size = {160, 120};
  o.frames = FrameMode::All;
  o.trajectory.kind = TrajectoryKind::Smooth;
  o.trajectory.duration_s = 40;
  const Session s = simulate(o);
  EXPECT_TRUE(s.setpoints.empty());
  EXPECT_NEAR(s.duration_s, 0.5 + 40 + 0.5, 1e-9);
  EXPECT_NEAR(static_cast<double>(s.frames.size()), 41 * 30, 2);
  for (size_t i = 1; i < s.forces.size(); ++i) ASSERT_EQ(s.forces[i].t_ns - s.forces[i - 1].t_ns, 2'000'000);
  // Inside the cone (up to ripple and sensor noise); fz moves over a good part of its range.
  double fz_min = 1e9, fz_max = -1e9;
  int crossings = 0;
  double mean = 0;
  int n = 0;
  for (const auto& f : s.forces) {
    const double t = static_cast<double>(f.t_ns - o.t0_ns) * 1e-9;
    if (t < 2 || t > 39) continue;
    EXPECT_LE(std::hypot(f.w[0], f.w[1]), 0.8 * f.w[2] + 0.1);
    fz_min = std::min(fz_min, f.w[2]);
    fz_max = std::max(fz_max, f.w[2]);
    mean += f.w[2];
    ++n;
  }
  mean /= n;
  EXPECT_GT(fz_max - fz_min, 3.0);
  EXPECT_LE(fz_max, 10.0);
  // Its dominant frequencies are in the band: mean crossings of the desired fz at 0.1-1.5 Hz.
  const Schedule sched = smooth_schedule(o.trajectory, 0);
  double prev = sched.at(2.0).z() - mean;
  for (double t = 2.01; t < 39; t += 0.01) {
    const double v = sched.at(t).z() - mean;
    crossings += (v > 0) != (prev > 0);
    prev = v;
  }
  const double rate = crossings / 2.0 / 37.0;
  EXPECT_GT(rate, 0.1);
  EXPECT_LT(rate, 1.5);
  // Hold-end frames make no sense without holds.
  o.frames = FrameMode::HoldEnd;
  EXPECT_THROW(validate(o), nf::Error);
}

TEST(PhantomFamilySession, FamilySessionsCarryLagStatesAndAreDeterministic) {
  SessionOptions o;
  o.family = "two-term";
  o.subject = 1;
  o.size = {160, 120};
  o.trajectory.points = 8;
  const Session s = simulate(o);
  ASSERT_EQ(s.frames.size(), 8u);
  EXPECT_EQ(s.subject.family, "two-term");
  double spread = 0;
  for (const auto& f : s.frames) {
    ASSERT_EQ(f.lag_states.size(), s.subject.dynamics.elements.size());
    // Slow elements lag the fast ones.
    spread = std::max(spread, (f.lag_states.front() - f.lag_states.back()).norm());
  }
  EXPECT_GT(spread, 0.1);
  // The 500 Hz force history covers the session in hold-end mode too.
  ASSERT_GT(s.forces.size(), 1000u);
  for (size_t i = 1; i < s.forces.size(); ++i) ASSERT_EQ(s.forces[i].t_ns - s.forces[i - 1].t_ns, 2'000'000);
  EXPECT_GE(s.forces.back().t_ns, s.frames.back().t_ns);
  o.frames = FrameMode::All;
  o.trajectory.points = 3;
  const Session all = simulate(o);
  EXPECT_GT(all.frames.size(), 50u);
  EXPECT_EQ(all.frames[10].lag_states.size(), s.subject.dynamics.elements.size());

  const auto dir = std::filesystem::temp_directory_path() / ("nf_phantom_fam_" + std::to_string(getpid()));
  std::filesystem::remove_all(dir);
  o.frames = FrameMode::HoldEnd;
  write_import_dir(o, dir / "a");
  write_import_dir(o, dir / "b");
  auto slurp = [](const std::filesystem::path& p) {
    std::ifstream in(p, std::ios::binary);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  };
  for (const char* f : {"frames.csv", "forces.csv", "meta.json", "phantom_truth.csv", "frames/000002.png"})
    EXPECT_EQ(slurp(dir / "a" / f), slurp(dir / "b" / f)) << f;
  const auto meta = nlohmann::json::parse(slurp(dir / "a" / "meta.json"));
  EXPECT_EQ(meta["family"], "two-term");
  EXPECT_EQ(meta["family_held_back"], false);
  EXPECT_GT(meta["truth"]["dynamics"]["slow_weight"].get<double>(), 0.1);
  std::filesystem::remove_all(dir);
}
