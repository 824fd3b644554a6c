// PCA-LDA, the Gaussian Bayes classifier, the closed B-spline and the force-label rule,
// against analytic answers on synthetic data (seeded).
#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/QR>
#include <Eigen/SVD>
#include <cmath>
#include <numbers>
#include <random>

#include "estimator/direction/bayes.h"
#include "estimator/direction/bspline.h"
#include "estimator/direction/direction.h"
#include "estimator/direction/pca_lda.h"
#include "common/error.h"

namespace nf::direction {
namespace {

// Samples of classes N(mu_c, L Lᵀ), n per class, rows of X.
void gaussian_classes(const std::vector<Eigen::VectorXd>& mu, const Eigen::MatrixXd& L, int n, uint64_t seed,
                      Eigen::MatrixXd& X, std::vector<int>& labels) {
  std::mt19937_64 g(seed);
  std::normal_distribution<double> z;
  const Eigen::Index d = mu[0].size();
  X.resize(Eigen::Index(mu.size()) * n, d);
  labels.clear();
  for (size_t c = 0; c < mu.size(); ++c) {
    for (int i = 0; i < n; ++i) {
      Eigen::VectorXd e(d);
      for (Eigen::Index k = 0; k < d; ++k) e[k] = z(g);
      X.row(Eigen::Index(labels.size())) = (mu[c] + L * e).transpose();
      labels.push_back(int(c));
    }
  }
}

// Cosines of the principal angles between the column spaces of A and B.
Eigen::VectorXd principal_cosines(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B) {
  const Eigen::MatrixXd Qa =
      Eigen::HouseholderQR<Eigen::MatrixXd>(A).householderQ() * Eigen::MatrixXd::Identity(A.rows(), A.cols());
  const Eigen::MatrixXd Qb =
      Eigen::HouseholderQR<Eigen::MatrixXd>(B).householderQ() * Eigen::MatrixXd::Identity(B.rows(), B.cols());
  return Eigen::JacobiSVD<Eigen::MatrixXd>(Qa.transpose() * Qb).singularValues();
}

TEST(PcaLda, TwoClassesGiveFishersDirection) {
  // Known answer: for two classes with common covariance Σ, the discriminant is
  // w ∝ Σ⁻¹ (μ1 − μ0) (Fisher). Σ is anisotropic and correlated so that w differs
  // clearly from the mean difference.
  const int d = 4;
  Eigen::MatrixXd L(d, d);
  L << 2.0, 0, 0, 0, 1.2, 0.5, 0, 0, 0.3, -0.2, 1.0, 0, 0.1, 0.4, 0.2, 0.7;
  Eigen::VectorXd m0 = Eigen::VectorXd::Zero(d), m1(d);
  m1 << 1.0, 0.5, -0.8, 0.3;
  Eigen::MatrixXd X;
  std::vector<int> y;
  gaussian_classes({m0, m1}, L, 20000, 7, X, y);
  PcaLdaSettings s;
  s.ridge = 0;
  const PcaLda p = fit_pca_lda(X, y, 2, s);
  ASSERT_EQ(p.dim(), 1);
  const Eigen::VectorXd expected = (L * L.transpose()).ldlt().solve(m1 - m0).normalized();
  const double cosine = std::abs(p.W.col(0).normalized().dot(expected));
  EXPECT_GT(cosine, 0.999) << "W = " << p.W.transpose();
  EXPECT_EQ(p.pcs, d);  // full rank, every PC kept
  // Training features have unit variance.
  const Eigen::VectorXd f = (X.rowwise() - p.mean.transpose()) * p.W;
  EXPECT_NEAR(f.squaredNorm() / double(f.size() - 1), 1.0, 1e-9);
}

TEST(PcaLda, SixClassesSpanTheMeanDifferencesInHighDimensionsThroughPca) {
  // C = 6 classes with means in a known 5-D subspace of R^300, isotropic noise, fewer
  // samples than dimensions (S_T singular: the PCA step is required). The C − 1 = 5
  // discriminants must span the subspace of the class means.
  const int D = 300, C = 6, n = 40;
  std::mt19937_64 g(11);
  std::normal_distribution<double> z;
  Eigen::MatrixXd basis(D, C - 1);
  for (Eigen::Index i = 0; i < basis.size(); ++i) basis.data()[i] = z(g);
  std::vector<Eigen::VectorXd> mu;
  for (int c = 0; c < C; ++c) {
    Eigen::VectorXd a = Eigen::VectorXd::Zero(C - 1);
    if (c > 0) a[c - 1] = 2.0;  // class 0 at the origin, the others along one basis vector each
    mu.push_back(basis * a);
  }
  Eigen::MatrixXd X;
  std::vector<int> y;
  gaussian_classes(mu, Eigen::MatrixXd::Identity(D, D), n, 13, X, y);
  ASSERT_LT(X.rows(), D);
  for (PcSelection sel : {PcSelection::variance, PcSelection::correlation, PcSelection::ranked}) {
    PcaLdaSettings s;
    s.selection = sel;
    s.variance_fraction = 0.5;  // the class-mean subspace carries most of the variance here
    const PcaLda p = fit_pca_lda(X, y, C, s);
    ASSERT_EQ(p.dim(), C - 1) << to_string(sel);
    EXPECT_LE(p.rank, int(X.rows()) - 1);
    const Eigen::VectorXd cosines = principal_cosines(p.W, basis);
    EXPECT_GT(cosines.minCoeff(), 0.95) << to_string(sel) << ": cosines " << cosines.transpose();
    // The criterion (generalised eigenvalue of S_B w = λ S_T w) lies in (0, 1], descending.
    for (int k = 0; k < C - 1; ++k) {
      EXPECT_GT(p.criterion[k], 0);
      EXPECT_LE(p.criterion[k], 1 + 1e-9);
      if (k > 0) {
        EXPECT_LE(p.criterion[k], p.criterion[k - 1] + 1e-12);
      }
    }
  }
}

TEST(PcaLda, RejectsBadInput) {
  Eigen::MatrixXd X = Eigen::MatrixXd::Random(10, 3);
  EXPECT_THROW(fit_pca_lda(X, {0, 0, 0, 0, 0, 1, 1, 1, 1}, 2), Error);     // label count
  EXPECT_THROW(fit_pca_lda(X, {0, 0, 0, 0, 0, 0, 0, 0, 0, 1}, 2), Error);  // class with one vector
  EXPECT_THROW(fit_pca_lda(X, {0, 0, 0, 0, 0, 1, 1, 1, 1, 7}, 2), Error);  // label out of range
  X(3, 1) = NAN;
  EXPECT_THROW(fit_pca_lda(X, {0, 0, 0, 0, 0, 1, 1, 1, 1, 1}, 2), Error);  // non-finite
}

TEST(GaussianBayes, DiscriminantIsTheLogDensity) {
  // g_i(x) = −½ (x − μ)ᵀ Σ⁻¹ (x − μ) − (d/2) ln 2π − ½ ln|Σ| (000 §V-A), exactly.
  Eigen::Vector2d mu(1, -2), x(0.3, 0.4);
  Eigen::Matrix2d S;
  S << 2.0, 0.6, 0.6, 1.0;
  const GaussianBayes b({mu, Eigen::Vector2d(0, 0)}, {S, Eigen::Matrix2d::Identity()});
  const double q = (x - mu).dot(S.inverse() * (x - mu));
  const double expected = -0.5 * q - std::log(2 * std::numbers::pi) - 0.5 * std::log(S.determinant());
  EXPECT_NEAR(b.discriminants(x)[0], expected, 1e-12);
  const Eigen::VectorXd p = b.posterior(x);
  EXPECT_NEAR(p.sum(), 1.0, 1e-12);
  const double g1 = -0.5 * x.squaredNorm() - std::log(2 * std::numbers::pi);
  EXPECT_NEAR(p[0], 1.0 / (1.0 + std::exp(g1 - expected)), 1e-12);  // equal priors
}

TEST(GaussianBayes, MaximumLikelihoodFitRecoversTheClassesAndClassifiesLikeTheTruth) {
  // Two 3-D classes with different covariances (a quadratic boundary). The fit must
  // recover means and ML covariances, and agree with the Bayes rule of the true
  // parameters on nearly all fresh points.
  const int d = 3;
  Eigen::MatrixXd L0 = Eigen::MatrixXd::Identity(d, d), L1(d, d);
  L1 << 1.5, 0, 0, 0.8, 0.6, 0, -0.2, 0.3, 0.4;
  Eigen::VectorXd m0 = Eigen::VectorXd::Zero(d), m1(d);
  m1 << 1.5, -1.0, 0.5;
  std::mt19937_64 g(5);
  std::normal_distribution<double> z;
  auto draw = [&](const Eigen::VectorXd& m, const Eigen::MatrixXd& L) {
    Eigen::VectorXd e(d);
    for (int k = 0; k < d; ++k) e[k] = z(g);
    return Eigen::VectorXd(m + L * e);
  };
  const int n = 20000;
  Eigen::MatrixXd F(2 * n, d);
  std::vector<int> y;
  for (int i = 0; i < 2 * n; ++i) {
    const int c = i < n ? 0 : 1;
    F.row(i) = draw(c ? m1 : m0, c ? L1 : L0).transpose();
    y.push_back(c);
  }
  const GaussianBayes fit = GaussianBayes::fit(F, y, 2);
  EXPECT_LT((fit.mean(1) - m1).norm(), 0.05);
  EXPECT_LT((fit.covariance(1) - L1 * L1.transpose()).norm(), 0.08);
  const GaussianBayes truth({m0, m1}, {L0 * L0.transpose(), L1 * L1.transpose()});
  int agree = 0, total = 0;
  for (int i = 0; i < 4000; ++i) {
    const Eigen::VectorXd x = draw(i % 2 ? m1 : m0, i % 2 ? L1 : L0);
    agree += fit.classify(x) == truth.classify(x), ++total;
  }
  EXPECT_GT(double(agree) / total, 0.99);
}

TEST(GaussianBayes, ShrinkageMovesClassCovariancesTowardThePooledOne) {
  Eigen::MatrixXd F(8, 1);
  F << -1, 1, -1, 1, -3, 3, -3, 3;  // class 0: variance 1, class 1: variance 9 (ML)
  const std::vector<int> y = {0, 0, 0, 0, 1, 1, 1, 1};
  BayesSettings s;
  s.ridge = 0;
  EXPECT_NEAR(GaussianBayes::fit(F, y, 2, s).covariance(0)(0, 0), 1.0, 1e-12);
  s.shrinkage = 1.0;
  const GaussianBayes pooled = GaussianBayes::fit(F, y, 2, s);
  EXPECT_NEAR(pooled.covariance(0)(0, 0), 5.0, 1e-12);
  EXPECT_NEAR(pooled.covariance(1)(0, 0), 5.0, 1e-12);
}

TEST(GaussianBayes, RejectsCovariancesThatAreNotPositiveDefinite) {
  Eigen::Matrix2d bad;
  bad << 1, 2, 2, 1;  // eigenvalues 3 and −1
  EXPECT_THROW(GaussianBayes({Eigen::Vector2d(0, 0)}, {bad}), Error);
  EXPECT_THROW(GaussianBayes({Eigen::Vector2d(0, 0)}, {Eigen::Matrix3d::Identity()}), Error);
}

TEST(ClosedBSpline, KernelIsAPartitionOfUnity) {
  for (double t = 0; t < 1; t += 0.05) {
    double s = 0, s1 = 0, s2 = 0;
    for (int k = -2; k <= 2; ++k) s += bspline3(t - k), s1 += bspline3_d1(t - k), s2 += bspline3_d2(t - k);
    EXPECT_NEAR(s, 1.0, 1e-12);
    EXPECT_NEAR(s1, 0.0, 1e-12);
    EXPECT_NEAR(s2, 0.0, 1e-12);
  }
}

TEST(ClosedBSpline, FittedContourIsClosedAndSmoothAcrossTheSeam) {
  // Noisy points on an ellipse, taken around the loop; a K = 16 closed spline fitted to
  // them closes on itself with continuous tangent and curvature at t = 0 ≡ K, and stays
  // within the noise of the true ellipse.
  std::mt19937_64 g(3);
  std::normal_distribution<double> noise(0, 0.3);
  const int K = 16, n = 180;
  std::vector<cv::Point2d> p;
  std::vector<double> t;
  for (int i = 0; i < n; ++i) {
    const double th = 2 * std::numbers::pi * i / n;
    p.emplace_back(100 + 40 * std::cos(th) + noise(g), 80 + 55 * std::sin(th) + noise(g));
    t.push_back(double(i) * K / n);
  }
  const ClosedBSpline c = ClosedBSpline::fit(p, t, K, 0.5);
  ASSERT_EQ(c.size(), K);
  const double eps = 1e-9;
  EXPECT_LT(cv::norm(c.point(0) - c.point(K)), 1e-9);
  EXPECT_LT(cv::norm(c.point(-eps) - c.point(eps)), 1e-6);
  EXPECT_LT(cv::norm(c.derivative(K - eps) - c.derivative(eps)), 1e-6);
  EXPECT_LT(cv::norm(c.second_derivative(K - eps) - c.second_derivative(eps)), 1e-6);
  double worst = 0;
  for (int i = 0; i < 400; ++i) {
    const double th = 2 * std::numbers::pi * i / 400;
    const cv::Point2d q = c.point(th / (2 * std::numbers::pi) * K);
    // Distance to the ellipse, to first order: |(x/a)² + (y/b)² − 1| · (min axis) / 2.
    const double r = std::pow((q.x - 100) / 40, 2) + std::pow((q.y - 80) / 55, 2);
    worst = std::max(worst, std::abs(std::sqrt(r) - 1) * 40);
  }
  EXPECT_LT(worst, 0.6);
  // Too few control points, or too few distinct parameters: refused.
  EXPECT_THROW(ClosedBSpline::fit(p, t, 3, 0.5), Error);
  EXPECT_THROW(ClosedBSpline::fit({{0, 0}, {1, 1}}, {0, 1}, 8, 0.5), Error);
}

TEST(DirectionLabels, ForcesAreNamedBy000sThresholds) {
  EXPECT_EQ(label_from_force({0.0, 0.0, 0.3}), kZero);
  EXPECT_EQ(label_from_force({2.0, 0.1, 0.4}), kZero);  // fz below 0.5 N is no press
  EXPECT_EQ(label_from_force({2.0, 0.2, 2.5}), kPlusFx);
  EXPECT_EQ(label_from_force({-2.0, 0.2, 2.5}), kMinusFx);
  EXPECT_EQ(label_from_force({0.1, 1.6, 2.5}), kPlusFy);
  EXPECT_EQ(label_from_force({0.1, -2.6, 2.5}), kMinusFy);
  EXPECT_EQ(label_from_force({0.2, -0.3, 4.0}), kMinusFz);
  EXPECT_FALSE(label_from_force({0.2, 0.3, 1.0}).has_value());  // a press below 1.5 N
  EXPECT_FALSE(label_from_force({1.8, 1.7, 3.0}).has_value());  // diagonal shear
  EXPECT_FALSE(label_from_force({1.4, 0.0, 3.0}) == kPlusFx);   // shear below 1.5 N
  EXPECT_EQ(parse_class("-fz"), kMinusFz);
  EXPECT_FALSE(parse_class("fz").has_value());
}

}  // namespace
}  // namespace nf::direction
