#include "estimator/dynamics.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "common/error.h"
#include "estimator/linear_model.h"

namespace nf {
namespace {

std::vector<double> times(int n, double dt, double t0 = 0) {
  std::vector<double> t(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) t[size_t(i)] = t0 + dt * i;
  return t;
}

TEST(Dynamics, LagOfARampMatchesTheAnalyticSolution) {
  // x = m t, s(0) = 0:  s(t) = m (t − τ (1 − e^(−t/τ))), exact for any sample spacing.
  const double tau = 0.2, m = 3.0;
  std::vector<double> t = {0, 0.01, 0.05, 0.06, 0.2, 0.5, 0.51, 1.3};
  Eigen::MatrixXd x(Eigen::Index(t.size()), 1);
  for (size_t i = 0; i < t.size(); ++i) x(Eigen::Index(i), 0) = m * t[i];
  const Eigen::MatrixXd s = lag_first_order(t, x, tau);
  for (size_t i = 0; i < t.size(); ++i) {
    EXPECT_NEAR(s(Eigen::Index(i), 0), m * (t[i] - tau * (1 - std::exp(-t[i] / tau))), 1e-12) << t[i];
  }
  EXPECT_EQ(lag_first_order(t, x, 0.0), x);
  EXPECT_THROW(lag_first_order(t, x, -1.0), Error);
  EXPECT_THROW(lag_first_order({0, 0, 1, 2, 3, 4, 5, 6}, x, tau), Error);
}

TEST(Dynamics, InterpolateRowsIsLinearAndClamped) {
  Eigen::MatrixXd y(3, 2);
  y << 0, 10, 1, 20, 3, 40;
  const Eigen::MatrixXd out = interpolate_rows({0, 1, 2}, y, {-1, 0.25, 1.5, 5});
  EXPECT_NEAR(out(0, 0), 0, 1e-15);
  EXPECT_NEAR(out(1, 0), 0.25, 1e-15);
  EXPECT_NEAR(out(1, 1), 12.5, 1e-12);
  EXPECT_NEAR(out(2, 0), 2.0, 1e-15);
  EXPECT_NEAR(out(3, 1), 40, 1e-15);
}

TEST(Dynamics, EstimateTauFindsTheVertexOfAQuadraticScore) {
  std::vector<double> grid;
  for (double t = 0; t <= 0.41; t += 0.05) grid.push_back(t);
  const TauEstimate e = estimate_tau(grid, [](double t) { return 1 + 4 * (t - 0.23) * (t - 0.23); });
  EXPECT_NEAR(e.tau_s, 0.23, 1e-9);
  EXPECT_EQ(e.score.size(), grid.size());
  // A minimum at the grid's edge is returned as is.
  EXPECT_DOUBLE_EQ(estimate_tau(grid, [](double t) { return t; }).tau_s, 0.0);
  EXPECT_THROW(estimate_tau({0, 1}, [](double t) { return t; }), Error);
}

TEST(Dynamics, RandomWalkIntensityOfAStepProcess) {
  // Steps of 0.5 N every 0.5 s on fx, 1 N on fz: q = δ² / T.
  const int n = 201;
  const auto t = times(n, 0.05);
  Eigen::MatrixXd F = Eigen::MatrixXd::Zero(n, 3);
  for (int i = 0; i < n; ++i) F(i, 0) = 0.5 * (i / 10), F(i, 2) = ((i / 10) % 2) * 1.0;
  const Eigen::Vector3d q = random_walk_intensity(t, F);
  EXPECT_NEAR(q(0), 0.25 * 20 / 10.0, 1e-12);
  EXPECT_NEAR(q(1), 0, 1e-15);
  EXPECT_NEAR(q(2), 1.0 * 20 / 10.0, 1e-12);
}

// Lagged tissue state with the force held over each frame interval (the filter's model).
Eigen::MatrixXd zoh_lag(const Eigen::MatrixXd& F, double dt, double tau) {
  Eigen::MatrixXd S = F;
  const double alpha = std::exp(-dt / tau);
  for (Eigen::Index i = 1; i < F.rows(); ++i) S.row(i) = alpha * S.row(i - 1) + (1 - alpha) * F.row(i);
  return S;
}

TEST(Dynamics, CompensatorInvertsANoiseFreeLagExactly) {
  const double dt = 1.0 / 30, tau = 0.2;
  const int n = 120;
  Eigen::MatrixXd F(n, 3);
  for (int i = 0; i < n; ++i) F.row(i) << (i / 15) % 3 - 1.0, 0.1 * i, 2.0 + ((i / 7) % 2) * 3;
  F.row(0) = F.row(1);  // the stream starts in steady state
  const Eigen::MatrixXd S = zoh_lag(F, dt, tau);
  LagSettings ls;
  ls.tau_s = tau;
  ls.q_n2_per_s = Eigen::Vector3d::Constant(10.0);
  LagCompensator c(ls);
  const Eigen::Vector3d r = Eigen::Vector3d::Constant(1e-12);
  for (int i = 0; i < n; ++i) {
    Force3 f;
    Eigen::Vector3d v;
    c.update(dt * i, S.row(i).transpose(), r, f, v);
    for (int a = 0; a < 3; ++a) EXPECT_NEAR(f(a), F(i, a), 1e-4) << "frame " << i << " axis " << a;
  }
  // The offline smoother agrees on noise-free data.
  Eigen::MatrixXd Fs, Fv;
  smooth_lag(times(n, dt), S, Eigen::MatrixXd::Constant(n, 3, 1e-12), ls, Fs, Fv);
  EXPECT_LT((Fs - F).cwiseAbs().maxCoeff(), 1e-4);
}

TEST(Dynamics, CompensationRemovesTheLagOfStepsAndReportsCalibratedVariance) {
  // The phantom's trajectory: a random step every 0.5 s, reached by a 0.1 s ramp, through
  // τ = 0.25 s; predictions with noise sd 0.1 N at 30 fps.
  const double dt = 1.0 / 30, tau = 0.25, sd = 0.1;
  const int n = 3000;
  const auto t = times(n, dt);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-2, 2);
  std::vector<double> level(size_t(t.back() / 0.5) + 2);
  for (double& l : level) l = u(rng);
  Eigen::MatrixXd F(n, 3);
  for (int i = 0; i < n; ++i) {
    const size_t s = size_t(t[size_t(i)] / 0.5);
    const double w = std::min(1.0, (t[size_t(i)] - 0.5 * double(s)) / 0.1);
    F.row(i).setConstant((1 - w) * level[s] + w * level[s + 1]);
  }
  const Eigen::MatrixXd S = lag_first_order(t, F, tau);
  std::normal_distribution<double> noise(0, sd);
  Eigen::MatrixXd Z = S;
  for (Eigen::Index i = 0; i < Z.size(); ++i) Z.data()[i] += noise(rng);
  LagSettings ls;
  ls.tau_s = tau;
  ls.q_n2_per_s = random_walk_intensity(t, F);
  Eigen::MatrixXd Fs, Fv;
  smooth_lag(t, Z, Eigen::MatrixXd::Constant(n, 3, sd * sd), ls, Fs, Fv);
  auto rms = [&](const Eigen::MatrixXd& X) { return std::sqrt((X - F).squaredNorm() / double(X.size())); };
  // Uncompensated, the lag dominates (steps of ~1.6 N rms); the smoother removes most of
  // it (what remains is in the 0.1 s ramps, which a random walk does not follow exactly).
  EXPECT_GT(rms(Z), 0.5);
  EXPECT_LT(rms(Fs), 0.35 * rms(Z));
  // At hold ends (the last frame before each step) the lag leaves e^(−0.4/0.25) ≈ 20 % of
  // the step; compensated, about half of that error is left.
  double se_raw = 0, se_comp = 0;
  int n_end = 0;
  for (int i = 0; i + 1 < n; ++i) {
    if (size_t(t[size_t(i + 1)] / 0.5) == size_t(t[size_t(i)] / 0.5)) continue;
    se_raw += (Z.row(i) - F.row(i)).squaredNorm(), se_comp += (Fs.row(i) - F.row(i)).squaredNorm();
    n_end += 3;
  }
  EXPECT_GT(std::sqrt(se_raw / n_end), 0.2);
  EXPECT_LT(std::sqrt(se_comp / n_end), 0.6 * std::sqrt(se_raw / n_end));
  // The causal filter (live path) does less well but still far better than nothing.
  LagCompensator c(ls);
  Eigen::MatrixXd Fc(n, 3), Vc(n, 3);
  for (int i = 0; i < n; ++i) {
    Force3 f;
    Eigen::Vector3d v;
    c.update(t[size_t(i)], Z.row(i).transpose(), Eigen::Vector3d::Constant(sd * sd), f, v);
    Fc.row(i) = f.transpose(), Vc.row(i) = v.transpose();
  }
  EXPECT_LT(rms(Fc), 0.75 * rms(Z));
  // The smoother's variance is calibrated: about 68 % of errors inside 1σ, 95 % inside 2σ
  // (a step process is not a random walk, so allow a band).
  int in1 = 0, in2 = 0;
  for (int i = 0; i < n; ++i) {
    const double zz = std::abs(Fs(i, 0) - F(i, 0)) / std::sqrt(Fv(i, 0));
    in1 += zz <= 1, in2 += zz <= 2;
  }
  EXPECT_NEAR(double(in1) / n, 0.68, 0.12);
  EXPECT_NEAR(double(in2) / n, 0.95, 0.06);
}

TEST(Dynamics, SmootherRestartsAtGapsAndIsStreamDetectsHoldEndSessions) {
  std::vector<double> hold_end = times(50, 0.5);
  EXPECT_FALSE(is_stream(hold_end, 0.2));
  EXPECT_TRUE(is_stream(times(50, 1.0 / 30), 0.2));
  // Every frame its own segment: the smoother passes predictions through.
  Eigen::MatrixXd Z = Eigen::MatrixXd::Random(50, 3), V = Eigen::MatrixXd::Constant(50, 3, 0.01);
  LagSettings ls;
  ls.tau_s = 0.2;
  ls.max_gap_s = 0.2;
  Eigen::MatrixXd Fs, Fv;
  smooth_lag(hold_end, Z, V, ls, Fs, Fv);
  EXPECT_LT((Fs - Z).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(Dynamics, RandomWalkIntensityIsRecoveredFromThePredictionsAlone) {
  // Simulated from the filter's own model at 30 fps: f a random walk of intensity q per
  // axis, s its lag (force held over each frame interval), z = s + noise of variance r.
  const double tau = 0.2, h = 1.0 / 30, alpha = std::exp(-h / tau);
  const Eigen::Vector3d q_true(0.3, 3.0, 30.0);
  const double r = 0.01;
  const int n = 4000;
  std::mt19937 rng(11);
  std::normal_distribution<double> g(0, 1);
  Eigen::MatrixXd Z(n, 3), V = Eigen::MatrixXd::Constant(n, 3, r);
  Eigen::Vector3d f = Eigen::Vector3d::Zero(), st = Eigen::Vector3d::Zero();
  for (int i = 0; i < n; ++i) {
    for (int a = 0; a < 3; ++a) {
      f(a) += std::sqrt(q_true(a) * h) * g(rng);
      st(a) = alpha * st(a) + (1 - alpha) * f(a);
      Z(i, a) = st(a) + std::sqrt(r) * g(rng);
    }
  }
  Z(100, 1) = NAN;  // a flagged frame is no measurement
  LagSettings ls;
  ls.tau_s = tau;
  const LagNoise nz = fit_lag_noise(times(n, h), Z, V, ls);
  EXPECT_GE(nz.innovations, n - 3);
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(std::log10(nz.q_n2_per_s(a)), std::log10(q_true(a)), 0.1) << "axis " << a;
    EXPECT_TRUE(std::isfinite(nz.nll(a)));
  }
  // Too few frames: the axis keeps the settings' q.
  ls.q_n2_per_s << 7, 8, 9;
  EXPECT_EQ(fit_lag_noise(times(5, h), Z.topRows(5), V.topRows(5), ls).q_n2_per_s, ls.q_n2_per_s);
  EXPECT_THROW(fit_lag_noise(times(n, h), Z, V.topRows(10), ls), Error);
  ls.tau_s = 0;
  EXPECT_THROW(fit_lag_noise(times(n, h), Z, V, ls), Error);
}

TEST(Dynamics, HoldEndSequencesAreCompensatedWithTheFittedIntensity) {
  // One frame at the end of each 0.4 s hold after a 0.1 s ramp (the 002 protocol), random
  // setpoints: a frame still shows e^(−0.4/τ)·(τ/0.1)(e^(0.1/τ) − 1) ≈ 18 % of the last
  // step at τ = 0.25 s. The filter's model (force held over the interval) is close enough
  // to remove most of it.
  const double tau = 0.25, hold = 0.4, ramp = 0.1;
  const int points = 300;
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-4, 4);
  std::normal_distribution<double> g(0, 1);
  // The force at 1 kHz through the lag, sampled at the hold ends.
  std::vector<double> ft;
  std::vector<Eigen::Vector3d> fv;
  Eigen::Vector3d prev = Eigen::Vector3d::Zero();
  for (int p = 0; p < points; ++p) {
    Eigen::Vector3d next(u(rng), u(rng), 5 + u(rng));
    for (int j = 0; j < 500; ++j) {
      const double tj = p * (hold + ramp) + j * 1e-3, w = std::min(1.0, j * 1e-3 / ramp);
      ft.push_back(tj);
      fv.push_back(prev + w * (next - prev));
    }
    prev = next;
  }
  Eigen::MatrixXd F(Eigen::Index(fv.size()), 3);
  for (size_t i = 0; i < fv.size(); ++i) F.row(Eigen::Index(i)) = fv[i].transpose();
  const Eigen::MatrixXd S = lag_first_order(ft, F, tau);
  std::vector<double> t;
  Eigen::MatrixXd Z(points, 3), Ftrue(points, 3);
  for (int p = 0; p < points; ++p) {
    const Eigen::Index i = Eigen::Index(p) * 500 + 499;
    t.push_back(ft[size_t(i)]);
    Ftrue.row(p) = F.row(i);
    for (int a = 0; a < 3; ++a) Z(p, a) = S(i, a) + 0.05 * g(rng);
  }
  const Eigen::MatrixXd V = Eigen::MatrixXd::Constant(points, 3, 0.05 * 0.05);
  LagSettings ls;
  ls.tau_s = tau;
  ls.q_n2_per_s.setConstant(0.05);  // a calibration grid's small steps: far too small here
  ASSERT_TRUE(is_stream(t, ls.max_gap_s));
  Eigen::MatrixXd Fs, Fv, Fc, Fcv;
  smooth_lag(t, Z, V, ls, Fs, Fv);  // with the calibration's q
  ls.q_n2_per_s = fit_lag_noise(t, Z, V, ls).q_n2_per_s;
  smooth_lag(t, Z, V, ls, Fc, Fcv);
  auto rms = [&](const Eigen::MatrixXd& X) { return std::sqrt((X - Ftrue).squaredNorm() / (3.0 * points)); };
  const double raw = rms(Z), fitted = rms(Fc), calibration_q = rms(Fs);
  EXPECT_GT(raw, 0.4);               // the lag residue dominates the 0.05 N noise
  EXPECT_LT(fitted, 0.45 * raw);     // most of it removed
  EXPECT_LT(fitted, 0.5 * calibration_q);  // the small q smooths the steps away
  EXPECT_GT(ls.q_n2_per_s.minCoeff(), 1.0);
}

TEST(Dynamics, AdaptiveCompensatorLearnsTheSessionsIntensityAndTracksBetter) {
  // A live stream whose force wanders 100× faster than the calibration's q says.
  const double tau = 0.25, h = 1.0 / 30, alpha = std::exp(-h / tau), r = 0.004;
  const int n = 3000;
  std::mt19937 rng(21);
  std::normal_distribution<double> g(0, 1);
  LagSettings ls;
  ls.tau_s = tau;
  ls.q_n2_per_s.setConstant(0.05);
  LagCompensator fixed(ls);
  AdaptiveLagCompensator adaptive(ls, 300, 150);
  Eigen::Vector3d f = Eigen::Vector3d::Zero(), st = Eigen::Vector3d::Zero();
  double se_fixed = 0, se_adaptive = 0, se_raw = 0;
  int scored = 0;
  for (int i = 0; i < n; ++i) {
    Force3 z;
    for (int a = 0; a < 3; ++a) {
      f(a) += std::sqrt(5.0 * h) * g(rng);
      st(a) = alpha * st(a) + (1 - alpha) * f(a);
      z(a) = st(a) + std::sqrt(r) * g(rng);
    }
    const Eigen::Vector3d zv = Eigen::Vector3d::Constant(r);
    Force3 f1, f2;
    Eigen::Vector3d v1, v2;
    fixed.update(i * h, z, zv, f1, v1);
    adaptive.update(i * h, z, zv, f2, v2);
    if (i >= 600) {  // after the first refits
      se_fixed += (f1 - f).squaredNorm(), se_adaptive += (f2 - f).squaredNorm(), se_raw += (z - f).squaredNorm();
      ++scored;
    }
  }
  EXPECT_GE(adaptive.refits(), 10);
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(std::log10(adaptive.intensity()(a)), std::log10(5.0), 0.3) << a;
  EXPECT_LT(se_adaptive, 0.6 * se_fixed);
  EXPECT_LT(se_adaptive, 0.6 * se_raw);
  // Time going backwards starts a new stream instead of throwing.
  Force3 fo;
  Eigen::Vector3d vo;
  EXPECT_NO_THROW(adaptive.update(0.0, Force3::Zero(), Eigen::Vector3d::Constant(r), fo, vo));
  EXPECT_NEAR(fo.norm(), 0.0, 1e-12);
}

TEST(Dynamics, TauIsRecoveredFromHoldEndFramesByFitQuality) {
  // Pixels respond linearly to the lagged force (τ = 0.2 s); one frame at each hold end
  // (0.1 s ramp + 0.4 s hold), the force stream at 500 Hz as the phantom records it.
  const double tau = 0.2;
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  const int steps = 400, npx = 40;
  std::vector<double> ts;
  Eigen::MatrixXd fstream(steps * 250, 3);
  Eigen::Vector3d prev(0, 0, 2), next;
  std::vector<double> frame_t;
  for (int s = 0; s < steps; ++s) {
    next << 2 * u(rng), 2 * u(rng), 5 + 4 * u(rng);
    for (int j = 0; j < 250; ++j) {
      const double tt = 0.5 * s + j * 0.002, w = std::min(1.0, j * 0.002 / 0.1);
      ts.push_back(tt);
      fstream.row(s * 250 + j) = ((1 - w) * prev + w * next).transpose();
    }
    frame_t.push_back(0.5 * s + 0.498);
    prev = next;
  }
  const Eigen::MatrixXd S = interpolate_rows(ts, lag_first_order(ts, fstream, tau), frame_t);
  const Eigen::MatrixXd Fm = interpolate_rows(ts, fstream, frame_t);
  Eigen::MatrixXd B = Eigen::MatrixXd::Random(npx, 3) * 0.02;
  std::normal_distribution<double> noise(0, 0.002);
  Eigen::MatrixXd P = (S * B.transpose()).array() + 0.5;
  for (Eigen::Index i = 0; i < P.size(); ++i) P.data()[i] += noise(rng);
  FitOptions opt;
  opt.saturation = SaturationMethod::none;
  auto score = [&](double t) {
    const Eigen::MatrixXd target = interpolate_rows(ts, lag_first_order(ts, fstream, t), frame_t);
    const LinearModel m = fit_linear(P, target, 8, 5, opt);
    const Eigen::MatrixXd pred = ((P.rowwise() - m.a.transpose()) * m.C.transpose());
    return (pred - target).squaredNorm();
  };
  const TauEstimate e = estimate_tau({0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4}, score);
  EXPECT_NEAR(e.tau_s, tau, 0.02);
  EXPECT_GT((Fm - S).cwiseAbs().maxCoeff(), 0.1);  // the lag is really there
}

}  // namespace
}  // namespace nf
