#include "estimator/model_selection.h"

#include <algorithm>
#include <cmath>
#include <string>

#include <Eigen/Dense>

#include "common/error.h"

namespace nf {

Eigen::Vector3d cv_rms(const Eigen::Ref<const Eigen::MatrixXd>& P,
                       const Eigen::Ref<const Eigen::MatrixXd>& F, int folds,
                       const FitAndPredict& fit) {
  const Eigen::Index k = P.rows();
  if (folds < 2 || k < 2 * folds) {
    throw Error("cross-validation: " + std::to_string(k) + " samples cannot make " +
                std::to_string(folds) + " folds (need >= 2 folds of >= 2 samples)");
  }
  if (F.rows() != k || F.cols() != 3) throw Error("cross-validation: force must be k×3");
  Eigen::Vector3d se = Eigen::Vector3d::Zero();
  for (int f = 0; f < folds; ++f) {
    const Eigen::Index lo = k * f / folds, hi = k * (f + 1) / folds, m = hi - lo;
    Eigen::MatrixXd Ptr(k - m, P.cols()), Ftr(k - m, 3);
    Ptr << P.topRows(lo), P.bottomRows(k - hi);
    Ftr << F.topRows(lo), F.bottomRows(k - hi);
    const Eigen::MatrixXd pred = fit(Ptr, Ftr, P.middleRows(lo, m));
    se += (pred - F.middleRows(lo, m)).colwise().squaredNorm().transpose();
  }
  return (se / double(k)).cwiseSqrt();
}

FitAndPredict linear_fit_and_predict(int rows, int cols, const FitOptions& options) {
  return [=](const Eigen::MatrixXd& Ptr, const Eigen::MatrixXd& Ftr, const Eigen::MatrixXd& Pte) {
    const LinearModel m = fit_linear(Ptr, Ftr, rows, cols, options);
    return Eigen::MatrixXd((Pte.rowwise() - m.a.transpose()) * m.C.transpose());
  };
}

CvPredictions cv_predict(const Eigen::Ref<const Eigen::MatrixXd>& P, const Eigen::Ref<const Eigen::MatrixXd>& F,
                         int folds, const FitModel& fit, int block) {
  const Eigen::Index k = P.rows();
  if (folds < 2 || k < 2 * folds) {
    throw Error("cross-validation: " + std::to_string(k) + " samples cannot make " + std::to_string(folds) +
                " folds (need >= 2 folds of >= 2 samples)");
  }
  if (F.rows() != k || F.cols() != 3) throw Error("cross-validation: force must be k×3");
  CvPredictions out;
  out.F.resize(k, 3);
  out.cov.resize(size_t(k));
  auto fold_of = [&](Eigen::Index i) { return block > 0 ? int((i / block) % folds) : int(i * folds / k); };
  for (int f = 0; f < folds; ++f) {
    std::vector<Eigen::Index> train, test;
    for (Eigen::Index i = 0; i < k; ++i) (fold_of(i) == f ? test : train).push_back(i);
    if (test.empty() || train.size() < 2) throw Error("cross-validation: an empty fold (block too large)");
    const LinearModel model = fit(P(train, Eigen::all), F(train, Eigen::all));
    const Predictor pred(model);
    for (Eigen::Index i : test) {
      const Prediction p = pred.predict(P.row(i).transpose());
      out.F.row(i) = p.f.transpose();
      out.cov[size_t(i)] = p.cov;
    }
  }
  return out;
}

Coverage coverage(const Eigen::Ref<const Eigen::MatrixXd>& err, const std::vector<Eigen::Matrix3d>& cov) {
  if (err.cols() != 3 || size_t(err.rows()) != cov.size()) throw Error("coverage: need k×3 errors and k covariances");
  Coverage c;
  for (Eigen::Index i = 0; i < err.rows(); ++i) {
    const Eigen::Vector3d e = err.row(i).transpose();
    const Eigen::Matrix3d& C = cov[size_t(i)];
    if (!e.allFinite() || !C.allFinite()) continue;
    ++c.n;
    for (int a = 0; a < 3; ++a) {
      const double z = std::abs(e(a)) / std::sqrt(C(a, a));
      c.within_1sigma(a) += z <= 1.0;
      c.within_2sigma(a) += z <= 2.0;
    }
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(C);
    const double d2 = e.dot(ldlt.solve(e));
    c.ellipsoid_1sigma += d2 <= kChi2_3_68;
    c.ellipsoid_2sigma += d2 <= kChi2_3_95;
  }
  if (c.n > 0) {
    const double n = double(c.n);
    c.within_1sigma /= n, c.within_2sigma /= n, c.ellipsoid_1sigma /= n, c.ellipsoid_2sigma /= n;
  }
  return c;
}

Eigen::Vector3d coverage_scale(const Eigen::Ref<const Eigen::MatrixXd>& err, const Eigen::Ref<const Eigen::MatrixXd>& sd,
                               double fraction) {
  if (err.cols() != 3 || sd.cols() != 3 || sd.rows() != err.rows()) throw Error("coverage_scale: need k×3 err and sd");
  if (!(fraction > 0 && fraction < 1)) throw Error("coverage_scale: fraction must be in (0, 1)");
  Eigen::Vector3d s = Eigen::Vector3d::Ones();
  for (int a = 0; a < 3; ++a) {
    std::vector<double> z;
    for (Eigen::Index i = 0; i < err.rows(); ++i) {
      const double v = std::abs(err(i, a)) / sd(i, a);
      if (std::isfinite(v)) z.push_back(v);
    }
    if (z.size() < 10) continue;
    const size_t q = std::min(z.size() - 1, size_t(std::ceil(fraction * double(z.size()))) - 1);
    std::nth_element(z.begin(), z.begin() + std::ptrdiff_t(q), z.end());
    if (z[q] > 0) s(a) = z[q];
  }
  return s;
}

ShrinkageChoice choose_shrinkage_cv(const Eigen::Ref<const Eigen::MatrixXd>& P,
                                    const Eigen::Ref<const Eigen::MatrixXd>& F, int rows, int cols,
                                    FitOptions options, const std::vector<double>& grid, int folds) {
  if (grid.empty()) throw Error("choose_shrinkage_cv: empty λ grid");
  ShrinkageChoice c;
  c.grid = grid;
  options.covariance = CovarianceMethod::shrunk;
  double best = INFINITY;
  for (double lambda : grid) {
    if (!(lambda >= 0 && lambda <= 1)) throw Error("choose_shrinkage_cv: λ must be in [0, 1]");
    options.shrinkage_override = lambda;
    double score = INFINITY;
    try {
      score = std::sqrt(cv_rms(P, F, folds, linear_fit_and_predict(rows, cols, options)).squaredNorm() / 3.0);
    } catch (const Error&) {
      // A λ too small for Σ to be invertible on a fold is simply not a candidate.
    }
    c.cv_rms.push_back(score);
    if (score < best) best = score, c.lambda = lambda;
  }
  if (!std::isfinite(best)) throw Error("choose_shrinkage_cv: no λ on the grid gave an invertible Σ");
  return c;
}

int count_force_levels(const Eigen::Ref<const Eigen::MatrixXd>& F, double tolerance_n, int cap) {
  if (F.cols() != 3) throw Error("count_force_levels: F must have 3 columns, has " + std::to_string(F.cols()));
  if (!(tolerance_n > 0)) throw Error("count_force_levels: the tolerance must be > 0 N");
  const double tol2 = tolerance_n * tolerance_n;
  std::vector<Eigen::Vector3d> levels;
  for (Eigen::Index i = 0; i < F.rows(); ++i) {
    const Eigen::Vector3d f = F.row(i).transpose();
    if (!f.allFinite()) continue;
    bool known = false;
    // Newest first: consecutive rows are usually at the same level.
    for (auto it = levels.rbegin(); it != levels.rend() && !known; ++it) known = (f - *it).squaredNorm() <= tol2;
    if (known) continue;
    levels.push_back(f);
    if (cap > 0 && int(levels.size()) >= cap) break;
  }
  return int(levels.size());
}

}  // namespace nf
