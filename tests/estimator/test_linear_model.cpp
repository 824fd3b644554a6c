#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include <Eigen/Dense>

#include "common/error.h"
#include "estimator/linear_model.h"
#include "estimator/poly_model.h"

namespace nf {
namespace {

// Synthetic calibration data from a known linear model: P = 1·aᵀ + F·Bᵀ + E, where E has
// a known correlated covariance R = L Lᵀ (neighbouring pixels share noise, like a camera).
struct Synthetic {
  Eigen::VectorXd a;
  Eigen::MatrixXd B, L;
  std::mt19937_64 rng;
  std::normal_distribution<double> n{0, 1};
  std::uniform_real_distribution<double> u{0, 1};

  Synthetic(int pixels, uint64_t seed) : rng(seed) {
    a.resize(pixels), B.resize(pixels, 3);
    for (int i = 0; i < pixels; ++i) {
      a(i) = 0.3 + 0.2 * u(rng);
      for (int j = 0; j < 3; ++j) B(i, j) = 0.01 * n(rng);
    }
    // Noise: independent 0.004 plus a shared component along neighbours.
    L = Eigen::MatrixXd::Zero(pixels, pixels);
    for (int i = 0; i < pixels; ++i) {
      L(i, i) = 0.004;
      if (i > 0) L(i, i - 1) = 0.003;
    }
  }
  Eigen::Vector3d force() {
    // Inside the friction cone |fs| <= 0.8 fz, fz in [0, 10].
    const double fz = 10 * u(rng), r = 0.8 * fz * std::sqrt(u(rng)), th = 6.283185307 * u(rng);
    return {r * std::cos(th), r * std::sin(th), fz};
  }
  Eigen::VectorXd image(const Eigen::Vector3d& f) {
    Eigen::VectorXd e(a.size());
    for (Eigen::Index i = 0; i < e.size(); ++i) e(i) = n(rng);
    return a + B * f + L * e;
  }
  void make(int k, Eigen::MatrixXd& P, Eigen::MatrixXd& F) {
    P.resize(k, a.size()), F.resize(k, 3);
    for (int t = 0; t < k; ++t) {
      const Eigen::Vector3d f = force();
      F.row(t) = f.transpose();
      P.row(t) = image(f).transpose();
    }
  }
};

FitOptions plain(CovarianceMethod c) {
  FitOptions o;
  o.saturation = SaturationMethod::none;
  o.covariance = c;
  return o;
}

TEST(LinearModel, RecoversAKnownModelAndPredictsUnbiased) {
  Synthetic syn(36, 1);
  Eigen::MatrixXd P, F;
  syn.make(1500, P, F);
  const LinearModel m = fit_linear(P, F, 6, 6, plain(CovarianceMethod::residual));
  EXPECT_LT((m.B - syn.B).cwiseAbs().maxCoeff(), 5e-4);
  EXPECT_LT((m.a - syn.a).cwiseAbs().maxCoeff(), 3e-3);
  EXPECT_LT((m.C * m.B - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff(), 1e-9);  // C B = I

  // On fresh frames the errors match the reported covariance C R Cᵀ.
  Predictor pred(m);
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  const int n = 4000;
  double q = 0;
  for (int t = 0; t < n; ++t) {
    const Eigen::Vector3d f = syn.force();
    const Prediction p = pred.predict(syn.image(f));
    const Eigen::Vector3d e = p.f - f;
    mean += e / n;
    cov += e * e.transpose() / n;
    q += p.quality / n;
  }
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(mean(i), 0.0, 4 * std::sqrt(m.cov_f(i, i) / n)) << i;
    EXPECT_NEAR(std::sqrt(cov(i, i)), std::sqrt(m.cov_f(i, i)), 0.1 * std::sqrt(m.cov_f(i, i))) << i;
  }
  EXPECT_NEAR(q, 1.0, 0.15);  // a frame like the calibration frames scores about 1
}

TEST(LinearModel, WeightingByImageCovarianceGivesTheSameEstimator) {
  // 002 weights with Σ = cov(P) = BΦBᵀ + R; the GLS estimator ignores the BΦBᵀ term.
  Synthetic syn(25, 2);
  Eigen::MatrixXd P, F;
  syn.make(2000, P, F);
  const LinearModel r = fit_linear(P, F, 5, 5, plain(CovarianceMethod::residual));
  const LinearModel i = fit_linear(P, F, 5, 5, plain(CovarianceMethod::images));
  EXPECT_LT((r.C - i.C).cwiseAbs().maxCoeff() / r.C.cwiseAbs().maxCoeff(), 0.02);
}

TEST(LinearModel, MorePixelsThanFramesNeedsShrinkage) {
  Synthetic syn(400, 3);
  Eigen::MatrixXd P, F;
  syn.make(300, P, F);
  EXPECT_THROW(fit_linear(P, F, 20, 20, plain(CovarianceMethod::residual)), Error);
  EXPECT_THROW(fit_linear(P, F, 20, 20, plain(CovarianceMethod::images)), Error);
  const LinearModel m = fit_linear(P, F, 20, 20, plain(CovarianceMethod::shrunk));
  EXPECT_GT(m.shrinkage, 0.0);
  EXPECT_LT(m.shrinkage, 1.0);
  Predictor pred(m);
  double se = 0;
  for (int t = 0; t < 200; ++t) {
    const Eigen::Vector3d f = syn.force();
    se += (pred.predict(syn.image(f)).f - f).squaredNorm() / 200;
  }
  EXPECT_LT(std::sqrt(se), 0.2);
}

TEST(LinearModel, QualityFlagsAFrameUnlikeTheCalibration) {
  Synthetic syn(36, 4);
  Eigen::MatrixXd P, F;
  syn.make(800, P, F);
  const LinearModel m = fit_linear(P, F, 6, 6, plain(CovarianceMethod::shrunk));
  Predictor pred(m);
  Eigen::VectorXd p = syn.image({0.5, -0.5, 4.0});
  EXPECT_LT(pred.predict(p).quality, 3.0);
  p.head(12).array() += 0.1;  // part of the image changed: finger moved, glare, ...
  EXPECT_GT(pred.predict(p).quality, 20.0);
}

TEST(LinearModel, ShrinkageIntensityTracksCorrelation) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n(0, 1);
  Eigen::MatrixXd indep(500, 30), shared(500, 30);
  for (int t = 0; t < 500; ++t) {
    const double common = n(rng);
    for (int j = 0; j < 30; ++j) indep(t, j) = n(rng), shared(t, j) = common + 0.1 * n(rng);
  }
  EXPECT_GT(shrinkage_intensity(indep), 0.8);   // nothing to keep: shrink almost fully
  EXPECT_LT(shrinkage_intensity(shared), 0.01);  // strong real correlation: keep it
}

TEST(LinearModel, SaturationRangesAreRecordedPerPixel) {
  Synthetic syn(16, 6);
  Eigen::MatrixXd P, F;
  syn.make(600, P, F);
  FitOptions o;
  o.saturation = SaturationMethod::force_range;
  const LinearModel m = fit_linear(P, F, 4, 4, o);
  ASSERT_EQ(m.ranges.rows(), 16);
  for (int i = 0; i < 16; ++i) {
    EXPECT_LE(m.ranges(i, 0), m.ranges(i, 1));
    EXPECT_GE(m.n_used(i), o.min_samples_per_pixel);
    EXPECT_LE(m.n_used(i), 600);
  }
}

TEST(LinearModel, PixelsThatNeverChangeGetNoWeight) {
  Synthetic syn(36, 8);
  Eigen::MatrixXd P, F;
  syn.make(800, P, F);
  P.col(0).setConstant(0.0);    // clipped to black
  P.col(35).setConstant(1.0);   // saturated white
  for (CovarianceMethod c : {CovarianceMethod::images, CovarianceMethod::residual, CovarianceMethod::shrunk}) {
    const LinearModel m = fit_linear(P, F, 6, 6, plain(c));
    EXPECT_EQ(m.n_used(0), 0);
    EXPECT_EQ(m.n_used(35), 0);
    EXPECT_EQ(m.C.col(0).norm(), 0.0);
    EXPECT_EQ(m.C.col(35).norm(), 0.0);
    Predictor pred(m);
    const Eigen::Vector3d f(1.0, -1.0, 5.0);
    Eigen::VectorXd p = syn.image(f);
    p(0) = 0.7;  // whatever a dead pixel reads, the prediction does not move
    const Eigen::Vector3d a = pred.predict(p).f;
    p(0) = 0.1;
    EXPECT_EQ((pred.predict(p).f - a).norm(), 0.0);
    EXPECT_LT((a - f).norm(), 0.3);
  }
}

TEST(LinearModel, RejectsBadInput) {
  Eigen::MatrixXd P = Eigen::MatrixXd::Random(50, 4), F = Eigen::MatrixXd::Random(50, 3);
  EXPECT_THROW(fit_linear(P, F, 3, 3, FitOptions{}), Error);                // 4 ≠ 3×3
  EXPECT_THROW(fit_linear(P, F.topRows(40), 2, 2, FitOptions{}), Error);    // row mismatch
  Eigen::MatrixXd Fz = F;
  Fz.col(0).setZero();                                                      // fx never excited
  EXPECT_THROW(fit_linear(P, Fz, 2, 2, FitOptions{}), Error);
  P(3, 1) = std::nan("");
  EXPECT_THROW(fit_linear(P, F, 2, 2, FitOptions{}), Error);
}


// A known quadratic response: the linear part of Synthetic plus curvature in every term.
struct Quadratic {
  Eigen::MatrixXd theta;  // N×10
  Synthetic syn;
  std::normal_distribution<double> n{0, 1};
  Quadratic(int pixels, uint64_t seed) : syn(pixels, seed) {
    theta = Eigen::MatrixXd::Zero(pixels, kPolyTerms);
    theta.col(0) = syn.a;
    theta.middleCols(1, 3) = syn.B;
    for (int i = 0; i < pixels; ++i) {
      for (int j = 4; j < kPolyTerms; ++j) theta(i, j) = 0.0015 * n(syn.rng);
    }
  }
  Eigen::VectorXd image(const Eigen::Vector3d& f, double noise_sd) {
    Eigen::VectorXd p = theta * poly_basis(f);
    for (Eigen::Index i = 0; i < p.size(); ++i) p(i) += noise_sd * n(syn.rng);
    return p;
  }
  void make(int k, double noise_sd, Eigen::MatrixXd& P, Eigen::MatrixXd& F) {
    P.resize(k, theta.rows()), F.resize(k, 3);
    for (int t = 0; t < k; ++t) {
      const Eigen::Vector3d f = syn.force();
      F.row(t) = f.transpose();
      P.row(t) = image(f, noise_sd).transpose();
    }
  }
};

TEST(PolyModel, ShearCubesFollowATanhShearPattern) {
  // Shear patterns that compress toward both ends (tanh(f/6 N), the phantom's and 000's
  // shape): odd curvature, which a quadratic could only fit as a line.
  Synthetic syn(64, 33);
  std::normal_distribution<double> nd(0, 1);
  Eigen::VectorXd cx(64), cy(64);
  for (int i = 0; i < 64; ++i) cx(i) = 0.02 * nd(syn.rng), cy(i) = 0.02 * nd(syn.rng);
  auto image = [&](const Eigen::Vector3d& f) {
    Eigen::VectorXd p = syn.a + syn.B.col(2) * f(2);
    p += cx * std::tanh(f(0) / 6.0) + cy * std::tanh(f(1) / 6.0);
    return p;
  };
  Eigen::MatrixXd P(1000, 64), F(1000, 3);
  for (int t = 0; t < 1000; ++t) {
    const Eigen::Vector3d f = syn.force();
    F.row(t) = f.transpose();
    P.row(t) = image(f).transpose();
    for (int i = 0; i < 64; ++i) P(t, i) += 0.0003 * nd(syn.rng);
  }
  const Predictor poly(fit_poly(P, F, 8, 8, plain(CovarianceMethod::shrunk)));
  const LinearModel lm = fit_linear(P, F, 8, 8, plain(CovarianceMethod::shrunk));
  const Predictor lin(lm);
  double se_p = 0, se_l = 0;
  for (double fs : {-4.5, -3.0, 3.0, 4.5}) {
    for (const Eigen::Vector3d& f : {Eigen::Vector3d(fs, 0, 7), Eigen::Vector3d(0, fs, 7)}) {
      se_p += (poly.predict(image(f)).f - f).head<2>().squaredNorm();
      se_l += (lin.predict(image(f)).f - f).head<2>().squaredNorm();
    }
  }
  EXPECT_LT(std::sqrt(se_p / 8), 0.08);  // measured 0.055 N; the linear model 0.16 N
  EXPECT_LT(se_p, 0.2 * se_l);  // a quadratic has no odd term beyond the line to offer
}

TEST(PolyModel, JacobianMatchesFiniteDifferences) {
  const Force3 f(0.7, -1.3, 4.2);
  const PolyJacobian J = poly_jacobian(f);
  for (int a = 0; a < 3; ++a) {
    Force3 d = Force3::Zero();
    d(a) = 1e-6;
    const PolyBasis fd = (poly_basis(f + d) - poly_basis(f - d)) / 2e-6;
    EXPECT_LT((fd - J.col(a)).cwiseAbs().maxCoeff(), 1e-8) << a;
  }
}

TEST(PolyModel, LevenbergMarquardtRecoversTheForceOfAKnownQuadraticResponse) {
  Quadratic q(64, 21);
  Eigen::MatrixXd P, F;
  q.make(800, 0.0005, P, F);
  const LinearModel m = fit_poly(P, F, 8, 8, plain(CovarianceMethod::shrunk));
  EXPECT_LT((m.theta - q.theta).cwiseAbs().maxCoeff(), 2e-3);
  const Predictor pred(m);
  // Noise-free images of the fitted response: the solver must land on the force exactly.
  for (int t = 0; t < 25; ++t) {
    const Eigen::Vector3d f = q.syn.force();
    const Prediction p = pred.predict(m.theta * poly_basis(f));
    ASSERT_TRUE(p.usable);
    EXPECT_LT((p.f - f).norm(), 1e-6) << f.transpose();
  }
  // Noise-free images of the true response: the quadratic predicts far better than the
  // linear model fitted to the same data, whose error is the curvature it cannot follow
  // (small, because GLS with the residual covariance down-weights the misfit's directions).
  const LinearModel lin = fit_linear(P, F, 8, 8, plain(CovarianceMethod::shrunk));
  const Predictor lpred(lin);
  double se_q = 0, se_l = 0;
  for (int t = 0; t < 200; ++t) {
    const Eigen::Vector3d f = q.syn.force();
    const Eigen::VectorXd img = q.image(f, 0);
    se_q += (pred.predict(img).f - f).squaredNorm();
    se_l += (lpred.predict(img).f - f).squaredNorm();
  }
  EXPECT_LT(std::sqrt(se_q / 200), 0.02);
  EXPECT_LT(se_q, 0.1 * se_l) << std::sqrt(se_q / 200) << " N against " << std::sqrt(se_l / 200) << " N";
}

TEST(PolyModel, PredictedCovarianceMatchesTheScatterOfTheEstimates) {
  Quadratic q(49, 22);
  Eigen::MatrixXd P, F;
  q.make(1500, 0.004, P, F);
  const LinearModel m = fit_poly(P, F, 7, 7, plain(CovarianceMethod::shrunk));
  const Predictor pred(m);
  const Force3 f(1.0, -0.5, 5.0);
  Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
  const int n = 1500;
  for (int t = 0; t < n; ++t) {
    const Eigen::Vector3d e = pred.predict(q.image(f, 0.004)).f - f;
    scatter += e * e.transpose() / n;
  }
  const Eigen::Matrix3d cov = pred.predict(q.image(f, 0)).cov;
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(std::sqrt(scatter(a, a) / cov(a, a)), 1.0, 0.12) << a;
}

TEST(PolyModel, GatedPixelsAreWeightedOutAndTooFewUsableFlagTheFrame) {
  Quadratic q(64, 23);
  Eigen::MatrixXd P, F;
  q.make(800, 0.002, P, F);
  FitOptions o = plain(CovarianceMethod::shrunk);
  o.gate = true;
  const LinearModel gated = fit_poly(P, F, 8, 8, o);
  ASSERT_EQ(gated.gate.rows(), 64);
  LinearModel open = gated;
  open.gate.resize(0, 0);
  const Predictor pg(gated), po(open);
  const Force3 f(-0.8, 1.2, 6.0);
  Eigen::VectorXd img = q.image(f, 0.002);
  for (int i = 0; i < 10; ++i) img(6 * i + 3) = 1.5;  // ten pixels far above their range
  const Prediction a = pg.predict(img), b = po.predict(img);
  ASSERT_TRUE(a.usable);
  EXPECT_EQ(a.gated, 10);
  EXPECT_LT((a.f - f).norm(), 0.05);
  EXPECT_GT((b.f - f).norm(), 0.5);  // without the gate the bad pixels pull the estimate
  // 40 of 64 out of range: fewer than half usable, the frame is flagged, not predicted.
  for (int i = 0; i < 40; ++i) img(i) = -1.0;
  const Prediction c = pg.predict(img);
  EXPECT_FALSE(c.usable);
  EXPECT_TRUE(std::isnan(c.f(0)));
  EXPECT_TRUE(std::isinf(c.quality));
}

TEST(LinearModel, LinearGateImputesOutOfRangePixels) {
  Synthetic syn(36, 24);
  Eigen::MatrixXd P, F;
  syn.make(1000, P, F);
  LinearModel m = fit_linear(P, F, 6, 6, plain(CovarianceMethod::shrunk));
  const Force3 f(0.5, 0.5, 5.0);
  Eigen::VectorXd img = syn.image(f);
  const Force3 clean = Predictor(m).predict(img).f;
  m.gate.resize(36, 2);
  m.gate.col(0).setConstant(-10), m.gate.col(1).setConstant(10);
  for (int i = 0; i < 5; ++i) img(7 * i) = 50;  // outside the gate
  const Prediction p = Predictor(m).predict(img);
  EXPECT_EQ(p.gated, 5);
  EXPECT_LT((p.f - clean).norm(), 0.3);  // five of 36 pixels' evidence lost, none corrupted
}

TEST(LinearModel, CorrelationThresholdExcludesPixelsThatDoNotRespond) {
  // 001 §V: half the pixels respond linearly, half are noise only (not flat): the noisy
  // ones have r near 0 and get no weight; the responsive ones r near 1.
  Synthetic syn(36, 25);
  for (int i = 18; i < 36; ++i) syn.B.row(i).setZero();
  Eigen::MatrixXd P, F;
  syn.make(800, P, F);
  FitOptions o = plain(CovarianceMethod::shrunk);
  o.min_correlation = 0.8;
  const LinearModel m = fit_linear(P, F, 6, 6, o);
  for (int i = 0; i < 36; ++i) {
    if (i < 18) {
      EXPECT_GT(m.correlation(i), 0.8) << i;
      EXPECT_GT(m.C.col(i).norm(), 0) << i;
    } else {
      EXPECT_LT(m.correlation(i), 0.3) << i;
      EXPECT_EQ(m.C.col(i).norm(), 0) << i;
    }
  }
  EXPECT_LT((m.C * m.B - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff(), 1e-9);
}

}  // namespace
}  // namespace nf
