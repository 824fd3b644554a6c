#include "estimator/model_selection.h"

#include <cmath>
#include <random>

#include <Eigen/Dense>

#include <gtest/gtest.h>

#include "common/error.h"

namespace nf {
namespace {

TEST(ModelSelection, CvRmsOfAnExactPredictorIsZeroAndOfTheMeanIsTheSpread) {
  const int k = 100;
  Eigen::MatrixXd P = Eigen::MatrixXd::Random(k, 3), F = 2.0 * P;
  auto exact = [](const Eigen::MatrixXd&, const Eigen::MatrixXd&, const Eigen::MatrixXd& Pte) {
    return Eigen::MatrixXd(2.0 * Pte);
  };
  EXPECT_LT(cv_rms(P, F, 5, exact).maxCoeff(), 1e-15);
  // Predicting 0 everywhere gives the RMS of F itself, whatever the folds.
  auto zero = [](const Eigen::MatrixXd&, const Eigen::MatrixXd&, const Eigen::MatrixXd& Pte) {
    return Eigen::MatrixXd(Eigen::MatrixXd::Zero(Pte.rows(), 3));
  };
  const Eigen::Vector3d r = cv_rms(P, F, 4, zero);
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(r(a), std::sqrt(F.col(a).squaredNorm() / k), 1e-12);
  EXPECT_THROW(cv_rms(P, F, 1, zero), Error);
}

TEST(ModelSelection, CvShrinkagePrefersHeavyShrinkageForIndependentPixelNoise) {
  // Linear pixels with independent noise: the true residual correlations are 0, so CV
  // should prefer heavy shrinkage (λ near 1), and its CV RMS at the chosen λ is no worse
  // than at the smallest λ.
  std::mt19937 rng(11);
  std::normal_distribution<double> g(0, 1);
  const int k = 300, n = 60;
  Eigen::MatrixXd F(k, 3), B(n, 3), P(k, n);
  for (int i = 0; i < k; ++i) F.row(i) << 2 * g(rng), 2 * g(rng), 5 + 2 * g(rng);
  for (int i = 0; i < n; ++i) B.row(i) << 0.01 * g(rng), 0.01 * g(rng), 0.02 * g(rng);
  P = ((F * B.transpose()).array() + 0.5).matrix();
  for (Eigen::Index i = 0; i < P.size(); ++i) P.data()[i] += 0.003 * g(rng);
  FitOptions o;
  o.saturation = SaturationMethod::none;
  const ShrinkageChoice c = choose_shrinkage_cv(P, F, 6, 10, o, {0.05, 0.2, 0.5, 1.0}, 5);
  EXPECT_GE(c.lambda, 0.5);
  EXPECT_LE(c.cv_rms.back(), c.cv_rms.front());
  EXPECT_THROW(choose_shrinkage_cv(P, F, 6, 10, o, {}, 5), Error);
}


TEST(ModelSelection, CoverageOfGaussianErrorsIsTheGaussianFractions) {
  std::mt19937 rng(31);
  std::normal_distribution<double> g(0, 1);
  const int k = 20000;
  Eigen::Matrix3d C;
  C << 4, 1, 0, 1, 2, 0.5, 0, 0.5, 1;
  const Eigen::Matrix3d L = C.llt().matrixL();
  Eigen::MatrixXd err(k, 3);
  for (int i = 0; i < k; ++i) err.row(i) = (L * Eigen::Vector3d(g(rng), g(rng), g(rng))).transpose();
  const Coverage c = coverage(err, std::vector<Eigen::Matrix3d>(k, C));
  EXPECT_EQ(c.n, size_t(k));
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(c.within_1sigma(a), 0.6827, 0.015) << a;
    EXPECT_NEAR(c.within_2sigma(a), 0.9545, 0.01) << a;
  }
  EXPECT_NEAR(c.ellipsoid_1sigma, 0.6827, 0.015);
  EXPECT_NEAR(c.ellipsoid_2sigma, 0.9545, 0.01);
  // Errors twice the stated σ: the scale that calibrates them is 2.
  const Eigen::Vector3d s = coverage_scale(2 * err, err.cwiseAbs().cwiseMax(0).array() * 0 + 1.0);
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(s(a), 2 * std::sqrt(C(a, a)) * 1.0, 0.06 * std::sqrt(C(a, a))) << a;
}

TEST(ModelSelection, CrossValidatedScaleCalibratesAnOverconfidentModel) {
  // GLS with an estimated covariance is optimistic: C is tuned to the sampling noise of
  // R̂ (120 correlated pixels from 600 frames, no shrinkage), so C R̂ Cᵀ understates the
  // error on new frames. The scale from 10-fold CV on the calibration set alone brings a
  // fresh set's coverage to 68 % ± 5 % per axis (and 95 % ± 4 % at 2σ). (With 5 folds the
  // fold models, fitted on 480 frames, are more optimistic than the final one and the
  // scale overshoots: 74–75 % inside 1σ here.)
  std::mt19937_64 rng(32);
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(0, 1);
  const int n = 120;
  Eigen::VectorXd a(n);
  Eigen::MatrixXd B(n, 3), L = Eigen::MatrixXd::Zero(n, n);
  for (int i = 0; i < n; ++i) {
    a(i) = 0.4 + 0.1 * u(rng), B.row(i) << 0.01 * g(rng), 0.01 * g(rng), 0.02 * g(rng);
    L(i, i) = 0.004;
    for (int j = std::max(0, i - 3); j < i; ++j) L(i, j) = 0.003;
  }
  auto make = [&](int k, Eigen::MatrixXd& P, Eigen::MatrixXd& F) {
    P.resize(k, n), F.resize(k, 3);
    Eigen::VectorXd e(n);
    for (int t = 0; t < k; ++t) {
      const double fz = 10 * u(rng), r = 0.8 * fz * std::sqrt(u(rng)), th = 6.283185307 * u(rng);
      const Eigen::Vector3d f(r * std::cos(th), r * std::sin(th), fz);
      F.row(t) = f.transpose();
      for (int i = 0; i < n; ++i) e(i) = g(rng);
      P.row(t) = (a + B * f + L * e).transpose();
    }
  };
  Eigen::MatrixXd P, F, Pv, Fv;
  make(600, P, F);
  make(3000, Pv, Fv);
  FitOptions o;
  o.saturation = SaturationMethod::none;
  o.covariance = CovarianceMethod::residual;
  const FitModel fit = [&](const Eigen::MatrixXd& Pt, const Eigen::MatrixXd& Ft) { return fit_linear(Pt, Ft, 10, 12, o); };
  const CvPredictions cvp = cv_predict(P, F, 10, fit, 10);
  Eigen::MatrixXd sd(P.rows(), 3);
  for (Eigen::Index t = 0; t < P.rows(); ++t) sd.row(t) = cvp.cov[size_t(t)].diagonal().cwiseSqrt().transpose();
  LinearModel m = fit(P, F);
  auto cover = [&](const LinearModel& model) {
    const Predictor pred(model);
    Eigen::MatrixXd err(Pv.rows(), 3);
    std::vector<Eigen::Matrix3d> cov;
    for (Eigen::Index t = 0; t < Pv.rows(); ++t) {
      const Prediction p = pred.predict(Pv.row(t).transpose());
      err.row(t) = p.f.transpose() - Fv.row(t);
      cov.push_back(p.cov);
    }
    return coverage(err, cov);
  };
  const Coverage before = cover(m);
  m.cov_scale = coverage_scale(cvp.F - F, sd);
  const Coverage after = cover(m);
  for (int ax = 0; ax < 3; ++ax) {
    EXPECT_LT(before.within_1sigma(ax), 0.62) << ax;
    EXPECT_GT(m.cov_scale(ax), 1.1) << ax;
    EXPECT_NEAR(after.within_1sigma(ax), 0.6827, 0.05) << ax;
    EXPECT_NEAR(after.within_2sigma(ax), 0.9545, 0.04) << ax;
  }
  EXPECT_GT(after.ellipsoid_1sigma, before.ellipsoid_1sigma + 0.1);
  EXPECT_EQ(cv_predict(P, F, 5, fit).F.rows(), 600);  // contiguous folds
  EXPECT_THROW(cv_predict(P, F, 5, fit, 200), Error);  // 600 / 200 = 3 runs for 5 folds
}

TEST(ModelSelection, ForceLevelsCountSetpointsNotFrames) {
  // 24 setpoints on a 4×3×2 grid 0.5 N apart, three hold-end frames each with 30 mN of
  // sensor noise (the coarse calibration's hold RMS): 24 levels, whatever the frame count.
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0, 0.03);
  Eigen::MatrixXd F(72, 3);
  int r = 0;
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 2; ++k)
        for (int rep = 0; rep < 3; ++rep, ++r)
          F.row(r) << 0.5 * i + noise(rng), 0.5 * j + noise(rng), 2.0 + 0.5 * k + noise(rng);
  EXPECT_EQ(count_force_levels(F, 0.15), 24);
  EXPECT_EQ(count_force_levels(F, 0.15, 10), 10);  // capped
  // A tolerance wider than the grid spacing merges setpoints.
  EXPECT_LT(count_force_levels(F, 0.8), 24);
  // A 1 N ramp sampled every 10 mN: one level per 0.15 N of path, not 101.
  Eigen::MatrixXd ramp(101, 3);
  for (int t = 0; t < 101; ++t) ramp.row(t) << 0.01 * t, 0, 3;
  EXPECT_EQ(count_force_levels(ramp, 0.15), 7);
  ramp(5, 0) = NAN;  // skipped
  EXPECT_EQ(count_force_levels(ramp, 0.15), 7);
  EXPECT_THROW(count_force_levels(F.leftCols(2), 0.15), Error);
  EXPECT_THROW(count_force_levels(F, 0), Error);
}

}  // namespace
}  // namespace nf
