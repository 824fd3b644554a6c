// Per-pixel coloration lags and the multi-lag state estimator (estimator/pixel_lag.h), on
// synthetic fingers whose pixels follow the force through two time constants, as 001 §VIII
// reports for different parts of the nail: a single τ provably misses there.
#include "estimator/pixel_lag.h"

#include <cmath>
#include <random>

#include <unistd.h>

#include <gtest/gtest.h>

#include "common/error.h"
#include "estimator/dynamics.h"
#include "estimator/fit.h"
#include "estimator/live_predictor.h"
#include "estimator/model_file.h"
#include "session/session.h"

namespace nf {
namespace {

// A 002-style calibration force history at 500 Hz: random setpoints in the friction cone,
// 0.1 s ramps and 0.4 s holds, from rest.
struct History {
  std::vector<double> t;
  Eigen::MatrixXd f;
  std::vector<double> hold_ends;  // [s]
};
History make_history(int setpoints, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<Eigen::Vector3d> sp{Eigen::Vector3d::Zero()};
  for (int i = 0; i < setpoints; ++i) {
    const double fz = 0.5 + 7.5 * u(rng), smax = std::min(0.8 * fz, 3.0);
    sp.emplace_back(smax * (2 * u(rng) - 1) * 0.7, smax * (2 * u(rng) - 1) * 0.7, fz);
  }
  History h;
  const double ramp = 0.1, hold = 0.4, dt = 0.002;
  const double T = 0.5 + setpoints * (ramp + hold);
  for (double t = 0; t <= T; t += dt) h.t.push_back(t);
  h.f.resize(Eigen::Index(h.t.size()), 3);
  for (size_t i = 0; i < h.t.size(); ++i) {
    const double t = h.t[i] - 0.5;
    Eigen::Vector3d f = Eigen::Vector3d::Zero();
    if (t >= 0) {
      const int k = std::min(int(t / (ramp + hold)), setpoints - 1);
      const double w = std::min(1.0, (t - k * (ramp + hold)) / ramp);
      f = sp[size_t(k)] + w * (sp[size_t(k + 1)] - sp[size_t(k)]);
    }
    h.f.row(Eigen::Index(i)) = f.transpose();
  }
  for (int k = 0; k < setpoints; ++k) h.hold_ends.push_back(0.5 + (k + 1) * (ramp + hold) - 0.01);
  return h;
}

// A grasp-like stream at 500 Hz: smooth forces, each axis a sum of sinusoids of 0.1–1.5 Hz
// around a press of 3 N (the validation streams).
History make_grasp(double seconds, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  History h;
  double fr[3][4], ph[3][4];
  for (auto& a : fr)
    for (double& x : a) x = 0.1 + 1.4 * u(rng);
  for (auto& a : ph)
    for (double& x : a) x = 2 * M_PI * u(rng);
  for (double t = 0; t <= seconds; t += 0.002) h.t.push_back(t);
  h.f.resize(Eigen::Index(h.t.size()), 3);
  const double amp[3] = {0.4, 0.4, 0.8}, base[3] = {0, 0, 3};
  for (size_t i = 0; i < h.t.size(); ++i)
    for (int a = 0; a < 3; ++a) {
      double v = base[a];
      for (int k = 0; k < 4; ++k) v += amp[a] * std::sin(2 * M_PI * fr[a][k] * h.t[i] + ph[a][k]);
      h.f(Eigen::Index(i), a) = v;
    }
  return h;
}

Eigen::MatrixXd lagged_at(const History& h, double tau, const std::vector<double>& t) {
  return nf::lagged_at(h.t, h.f, tau, t);
}

// N pixels, pixel j with lag taus[j % taus.size()]: p = a + b·s + c s_z² + noise.
struct Finger {
  Eigen::MatrixXd P;
  std::vector<int> truth;  // index into taus of each pixel
};
// sd: pixel noise. A registered pixel averages hundreds of camera pixels (a 20×20 grid over
// 640×480), so its noise is a fraction of a grey level: 0.0005 ≈ 0.13 DN.
// roles: the fast region carries the normal force and the slow one the shear (as in 001 the
// regions differ in what they respond to as well as in how fast), so no single lag serves
// every axis.
Finger render(const History& h, const std::vector<double>& taus, int N, const std::vector<double>& t, uint64_t seed,
              double sd = 0.002, bool roles = false) {
  // The finger from `seed`; each session's noise from its own engine and distribution (a
  // shared normal_distribution would hand cached values across them).
  std::mt19937_64 rng(seed), noise(seed ^ (0x9E3779B97F4A7C15ull + t.size()));
  std::normal_distribution<double> n(0, 1), nn(0, 1);
  std::vector<Eigen::MatrixXd> S;
  for (double tau : taus) S.push_back(lagged_at(h, tau, t));
  Finger fg;
  fg.P.resize(Eigen::Index(t.size()), N);
  for (int j = 0; j < N; ++j) {
    const int c = j % int(taus.size());
    fg.truth.push_back(c);
    Eigen::Vector3d b(0.004 * n(rng), 0.004 * n(rng), -0.008 + 0.002 * n(rng));
    if (roles) b = c == 0 ? Eigen::Vector3d(0.1 * b(0), 0.1 * b(1), b(2)) : Eigen::Vector3d(1.5 * b(0), 1.5 * b(1), 0.2 * b(2));
    const double a = 0.5 + 0.05 * n(rng), q = 0.0003;
    for (size_t i = 0; i < t.size(); ++i) {
      const Eigen::RowVector3d s = S[size_t(c)].row(Eigen::Index(i));
      fg.P(Eigen::Index(i), j) = a + s.dot(b.transpose()) + q * s(2) * s(2) + sd * nn(noise);
    }
  }
  return fg;
}

std::vector<double> stream_times(double t0, double t1, double fps = 30) {
  std::vector<double> t;
  for (double x = t0; x < t1; x += 1.0 / fps) t.push_back(x);
  return t;
}

TEST(PixelLags, TwoRegionsWithTheirOwnTimeConstantsAreFoundOnA30fpsSession) {
  const History h = make_history(80, 3);
  const std::vector<double> t = stream_times(0.6, h.t.back());
  const Finger fg = render(h, {0.1, 0.4}, 60, t, 4);
  const PixelLags pl = fit_pixel_lags(fg.P, t, h.t, h.f);
  ASSERT_EQ(pl.tau_s.size(), 2u);
  EXPECT_NEAR(pl.tau_s[0], 0.1, 0.02);
  EXPECT_NEAR(pl.tau_s[1], 0.4, 0.04);
  int right = 0;
  for (int j = 0; j < 60; ++j) right += pl.cluster(j) == fg.truth[size_t(j)];
  EXPECT_GE(right, 57);
  EXPECT_LT(pl.heldout_sse, 0.8 * pl.heldout_sse_single);
}

// 002 records one image per hold end: the 500 Hz force history still tells each pixel's τ,
// because a 0.4 s hold leaves a slow pixel short of the setpoint.
TEST(PixelLags, FoundFromOneFramePerHoldEndThroughTheForceHistory) {
  const History h = make_history(300, 5);
  const Finger fg = render(h, {0.1, 0.4}, 40, h.hold_ends, 6);
  const PixelLags pl = fit_pixel_lags(fg.P, h.hold_ends, h.t, h.f);
  ASSERT_EQ(pl.tau_s.size(), 2u);
  EXPECT_NEAR(pl.tau_s[0], 0.1, 0.051);
  EXPECT_NEAR(pl.tau_s[1], 0.4, 0.11);
  int right = 0;
  for (int j = 0; j < 40; ++j) right += pl.cluster(j) == fg.truth[size_t(j)];
  EXPECT_GE(right, 36);
}

TEST(PixelLags, OneTimeConstantStaysOneCluster) {
  const History h = make_history(80, 7);
  const std::vector<double> t = stream_times(0.6, h.t.back());
  const Finger fg = render(h, {0.2}, 60, t, 8);
  const PixelLags pl = fit_pixel_lags(fg.P, t, h.t, h.f);
  ASSERT_EQ(pl.tau_s.size(), 1u) << "clusters " << pl.tau_s.size();
  EXPECT_NEAR(pl.tau_s[0], 0.2, 0.02);
  EXPECT_TRUE((pl.cluster.array() == 0).all());
}

// A saturating response (tanh in the normal force, as real pixels and the phantom's) with one
// τ: the basis cannot follow the curve exactly, and the misfit must not pass for extra lags
// (it once split one τ of 0.2 s into 0.199/0.202/0.224 s, and the filter diverged).
TEST(PixelLags, ASaturatingFingerWithOneTimeConstantStaysOneCluster) {
  const History h = make_history(300, 31);
  std::mt19937_64 rng(32);
  std::normal_distribution<double> n(0, 1), nn(0, 1);
  const Eigen::MatrixXd S = lagged_at(h, 0.2, h.hold_ends);
  const int N = 400;
  Eigen::MatrixXd P(S.rows(), N);
  for (int j = 0; j < N; ++j) {
    const Eigen::Vector2d b(0.004 * n(rng), 0.004 * n(rng));
    const double a = 0.5 + 0.05 * n(rng), amp = 0.06 * (0.5 + std::abs(n(rng))), f0 = 2 + 2 * std::abs(n(rng));
    for (Eigen::Index i = 0; i < S.rows(); ++i)
      P(i, j) = a + b(0) * S(i, 0) + b(1) * S(i, 1) - amp * std::tanh(S(i, 2) / f0) + 0.0005 * nn(rng);
  }
  const PixelLags pl = fit_pixel_lags(P, h.hold_ends, h.t, h.f);
  EXPECT_EQ(pl.tau_s.size(), 1u) << "clusters " << pl.tau_s.size();
  EXPECT_NEAR(pl.tau_s[0], 0.2, 0.03);
}

TEST(PixelLags, BadInputIsNamed) {
  const History h = make_history(5, 1);
  const std::vector<double> t = {1, 2, 3};
  EXPECT_THROW(fit_pixel_lags(Eigen::MatrixXd::Zero(3, 4), t, h.t, h.f), Error);
  PixelLagSettings s;
  s.max_clusters = 9;
  const std::vector<double> t12 = stream_times(0.6, 1.0);
  EXPECT_THROW(fit_pixel_lags(Eigen::MatrixXd::Zero(Eigen::Index(t12.size()), 4), t12, h.t, h.f, s), Error);
}

// Cluster estimates z_c = s_c + noise of a two-τ finger, on a 30 fps grasp-like stream.
struct Stream {
  std::vector<double> t;
  std::vector<Eigen::MatrixXd> z, zv;
  Eigen::MatrixXd truth;
};
Stream cluster_stream(const History& h, const std::vector<double>& taus, double sd, uint64_t seed,
                      std::vector<double> at = {}) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0, sd);
  Stream s;
  s.t = at.empty() ? stream_times(0.6, h.t.back()) : std::move(at);
  s.truth = interpolate_rows(h.t, h.f, s.t);
  std::vector<Eigen::MatrixXd> S;
  for (double tau : taus) S.push_back(lagged_at(h, tau, s.t));
  for (size_t i = 0; i < s.t.size(); ++i) {
    Eigen::MatrixXd z(Eigen::Index(taus.size()), 3);
    for (size_t c = 0; c < taus.size(); ++c)
      for (int a = 0; a < 3; ++a) z(Eigen::Index(c), a) = S[c](Eigen::Index(i), a) + n(rng);
    s.z.push_back(z);
    s.zv.push_back(Eigen::MatrixXd::Constant(Eigen::Index(taus.size()), 3, sd * sd));
  }
  return s;
}

double rms(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return std::sqrt((a - b).squaredNorm() / double(a.size()));
}

// Each model at its best: over a grid of random-walk intensities (and for the single lag,
// of τ), scored against the truth, so the comparison favours neither.
struct Scores {
  double multi = INFINITY, single = INFINITY, smoothed = INFINITY;
};
Scores best_scores(const Stream& s, const std::vector<double>& taus, double sd) {
  Scores out;
  const Eigen::Vector3d q0 = random_walk_intensity(s.t, s.truth).cwiseMax(1e-3);
  const Eigen::Index k = Eigen::Index(s.t.size());
  for (double qm : {0.3, 1.0, 3.0, 10.0, 30.0, 100.0}) {
    const Eigen::Vector3d q = q0 * qm;
    const MultiLagSettings ms{taus, q, 2.0};
    MultiLagFilter kf(ms);
    Eigen::MatrixXd Fm(k, 3), Fs(k, 3), Fo, Fov;
    for (Eigen::Index i = 0; i < k; ++i) {
      Eigen::Vector3d f, v;
      kf.update(s.t[size_t(i)], s.z[size_t(i)], s.zv[size_t(i)], f, v);
      Fm.row(i) = f.transpose();
    }
    out.multi = std::min(out.multi, rms(Fm, s.truth));
    smooth_multi_lag(s.t, s.z, s.zv, ms, Fo, Fov);
    out.smoothed = std::min(out.smoothed, rms(Fo, s.truth));
    // The single-τ model of the same finger: the regions' mean through one lag.
    for (double tau : {0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4}) {
      LagCompensator lc(LagSettings{tau, q, 2.0});
      for (Eigen::Index i = 0; i < k; ++i) {
        const Force3 z = s.z[size_t(i)].colwise().mean().transpose();
        Force3 f;
        Eigen::Vector3d v;
        lc.update(s.t[size_t(i)], z, Eigen::Vector3d::Constant(sd * sd / double(taus.size())), f, v);
        Fs.row(i) = f.transpose();
      }
      out.single = std::min(out.single, rms(Fs, s.truth));
    }
  }
  return out;
}

// 002's calibration sequence, one frame per hold end: the fast region has settled, the
// slow one has not, by an amount its own history sets. Two lags know which is which.
TEST(MultiLagFilter, TwoLagsRecoverHoldEndForcesWhereTheBestSingleLagMisses) {
  const History h = make_history(150, 11);
  const std::vector<double> taus = {0.1, 0.4};
  Stream s = cluster_stream(h, taus, 0.01, 12, h.hold_ends);
  const Scores sc = best_scores(s, taus, 0.01);
  EXPECT_LT(sc.multi, 0.85 * sc.single) << "two lags " << sc.multi << " N, best single lag " << sc.single << " N";
  EXPECT_LE(sc.smoothed, sc.multi * 1.001);
}

// A 30 fps grasp-like stream: smooth forces, where one lag of the regions' mean is already
// close; two lags must not be worse, and the smoother is better than the causal filter.
TEST(MultiLagFilter, OnASmoothStreamTwoLagsAreNoWorseAndTheSmootherBetter) {
  const History h = make_grasp(40, 11);
  const std::vector<double> taus = {0.1, 0.4};
  const Stream s = cluster_stream(h, taus, 0.01, 12);
  const Scores sc = best_scores(s, taus, 0.01);
  EXPECT_LT(sc.multi, 1.05 * sc.single) << "two lags " << sc.multi << " N, best single lag " << sc.single << " N";
  EXPECT_LT(sc.smoothed, 0.9 * sc.multi) << "smoothed " << sc.smoothed << " N, causal " << sc.multi << " N";
}

// One cluster is the single-lag model of dynamics.h, start included.
TEST(MultiLagFilter, OneClusterIsTheLagCompensator) {
  const History h = make_history(20, 13);
  const Stream s = cluster_stream(h, {0.2}, 0.05, 14);
  const Eigen::Vector3d q(2, 3, 5);
  MultiLagFilter kf(MultiLagSettings{{0.2}, q, 2.0});
  LagCompensator lc(LagSettings{0.2, q, 2.0});
  for (size_t i = 0; i < s.t.size(); ++i) {
    Eigen::Vector3d f1, v1, v2;
    Force3 f2;
    kf.update(s.t[i], s.z[i], s.zv[i], f1, v1);
    lc.update(s.t[i], s.z[i].row(0).transpose(), s.zv[i].row(0).transpose(), f2, v2);
    ASSERT_NEAR((f1 - f2).norm(), 0, 1e-6) << i;
    ASSERT_NEAR((v1 - v2).norm(), 0, 1e-6) << i;
  }
}

// A single frame (or a stream's first) is at steady state: the clusters' weighted mean,
// each weighted by its variance plus the spread its lag keeps behind a wandering force.
TEST(MultiLagFilter, AFirstFrameIsTheWeightedMeanAtSteadyState) {
  const Eigen::Vector3d q(1, 1, 1);
  MultiLagFilter kf(MultiLagSettings{{0.1, 0.4}, q, 2.0});
  Eigen::MatrixXd z(2, 3), zv(2, 3);
  z << 1, 2, 3, 3, 4, 5;
  zv << 1, 1, 1, 3, 3, 3;
  zv(1, 2) = INFINITY;  // no measurement of fz from the slow cluster
  Eigen::Vector3d f, v;
  kf.update(10.0, z, zv, f, v);
  const double w0 = 1 / (1 + 0.05), w1 = 1 / (3 + 0.2);
  EXPECT_NEAR(f(0), (w0 * 1 + w1 * 3) / (w0 + w1), 1e-5);
  EXPECT_NEAR(v(0), 1 / (w0 + w1), 1e-5);
  EXPECT_NEAR(f(2), 3, 1e-5);
  // After a gap longer than max_gap_s the filter starts again.
  z.setConstant(7);
  zv.setConstant(0.01);
  kf.update(20.0, z, zv, f, v);
  EXPECT_NEAR(f(1), 7, 1e-4);
  EXPECT_THROW(MultiLagFilter(MultiLagSettings{{}, q, 2.0}), Error);
}

// The whole method, fit to prediction (estimator/fit.h), on a two-τ finger whose fast region
// carries the normal force and whose slow one the shear: `dyn` finds the two regions and
// beats the single-lag model `lag` (which must pick one τ for both) on a held-out grasp
// stream and on held-out hold-end points; it survives the model file.
struct Synth {
  FrameSet fs;
  session::Session s;
  Eigen::MatrixXd truth;  // k×3 force at the frames
};
Synth synth(const History& h, const std::vector<double>& t, uint64_t seed) {
  Synth y;
  const Finger fg = render(h, {0.1, 0.4}, 64, t, seed, 0.0005, true);  // one seed: the same finger
  y.fs.rows = 8, y.fs.cols = 8;
  y.fs.P = fg.P;
  y.truth = interpolate_rows(h.t, h.f, t);
  y.fs.F = y.truth;
  const int64_t t0 = 1'000'000'000;
  for (size_t i = 0; i < t.size(); ++i) {
    y.fs.frame.push_back(i);
    y.fs.t_ns.push_back(t0 + int64_t(std::llround(t[i] * 1e9)));
    y.fs.covered.push_back(1);
  }
  y.fs.n_total = t.size();
  for (size_t i = 0; i < h.t.size(); ++i) {
    ForceSample fsm;
    fsm.t_ns = t0 + int64_t(std::llround(h.t[i] * 1e9));
    for (int a = 0; a < 3; ++a) fsm.w[size_t(a)] = h.f(Eigen::Index(i), a);
    y.s.forces.push_back(fsm);
  }
  y.s.frame_t_ns = y.fs.t_ns;
  return y;
}

TEST(DynMethod, ATwoLagFingerIsPredictedBetterThanByOneLagOnStreamsAndHoldEnds) {
  const History cal = make_history(250, 21);
  const Synth c = synth(cal, stream_times(0.6, cal.t.back()), 22);
  RegistrationSettings reg;
  reg.rows = reg.cols = 8;
  FitReport rl, rd;
  const ModelFile lag = fit(c.fs, reg, parse_method("lag"), c.s, &rl);
  const ModelFile dyn = fit(c.fs, reg, parse_method("dyn"), c.s, &rd);
  ASSERT_EQ(dyn.clusters.clusters(), 2);
  EXPECT_NEAR(dyn.clusters.tau_s[0], 0.1, 0.03);
  EXPECT_NEAR(dyn.clusters.tau_s[1], 0.4, 0.08);
  // Held out: a grasp-like stream and 002-style hold-end points, the same finger (seed 22).
  const History g = make_grasp(30, 23);
  const Synth vs = synth(g, stream_times(0.6, g.t.back()), 22);
  const History hp = make_history(100, 24);
  const Synth vh = synth(hp, hp.hold_ends, 22);
  auto score = [](const ModelFile& m, const Synth& v) {
    Eigen::MatrixXd F, Fv;
    predict_all(m, v.fs, F, Fv);
    return rms(F, v.truth);
  };
  const double lag_stream = score(lag, vs), dyn_stream = score(dyn, vs);
  const double lag_hold = score(lag, vh), dyn_hold = score(dyn, vh);
  // Measured: stream 0.087 against 0.160 N, hold ends 0.105 against 0.257 N.
  EXPECT_LT(dyn_stream, 0.7 * lag_stream) << "stream: dyn " << dyn_stream << " N, lag " << lag_stream << " N";
  EXPECT_LT(dyn_hold, 0.7 * lag_hold) << "hold ends: dyn " << dyn_hold << " N, lag " << lag_hold << " N";
  // Live: the causal path the daemon runs (estimator/live_predictor.h) on the same stream.
  // The causal filter cannot look ahead as the smoother does; dyn keeps its lead over lag.
  auto live_rms = [&](const ModelFile& m) {
    const Predictor pred(m.model);
    LivePredictor live(m, pred);
    Eigen::MatrixXd FL(vs.fs.P.rows(), 3);
    for (Eigen::Index i = 0; i < vs.fs.P.rows(); ++i)
      FL.row(i) = live.process_registered(vs.fs.t_ns[size_t(i)], vs.fs.P.row(i).transpose()).force.transpose();
    return rms(FL, vs.truth);
  };
  const double dyn_live = live_rms(dyn), lag_live = live_rms(lag);
  EXPECT_LT(dyn_live, 0.8 * lag_live) << "live: dyn " << dyn_live << " N, lag " << lag_live << " N";
  // auto sees the two lags (held-out clustering) and takes them.
  FitReport ra;
  const ModelFile au = fit(c.fs, reg, parse_method("auto"), c.s, &ra);
  EXPECT_EQ(au.clusters.clusters(), 2) << ra.chosen;
  EXPECT_TRUE(ra.chosen == "dyn" || ra.chosen == "dyn-poly") << ra.chosen;
  // Through the file: the same predictions.
  const auto path = std::filesystem::temp_directory_path() / ("nf_dyn_model_" + std::to_string(::getpid()) + ".h5");
  write_model(dyn, path);
  const ModelFile back = read_model(path);
  std::filesystem::remove(path);
  ASSERT_EQ(back.clusters.clusters(), 2);
  EXPECT_EQ(back.clusters.pixels, dyn.clusters.pixels);
  Eigen::MatrixXd F1, F2, V;
  predict_all(dyn, vs.fs, F1, V);
  predict_all(back, vs.fs, F2, V);
  EXPECT_LT((F1 - F2).cwiseAbs().maxCoeff(), 1e-9);
}

}  // namespace
}  // namespace nf
