#include "estimator/poly_model.h"

#include <algorithm>
#include <cmath>
#include <string>

#include <Eigen/Dense>

#include "common/error.h"

namespace nf {

PolyBasis poly_basis(const Force3& f) {
  PolyBasis b;
  b << 1, f(0), f(1), f(2), f(0) * f(0), f(1) * f(1), f(2) * f(2), f(0) * f(1), f(0) * f(2), f(1) * f(2),
      f(0) * f(0) * f(0) / kCubicScale2, f(1) * f(1) * f(1) / kCubicScale2;
  return b;
}

PolyJacobian poly_jacobian(const Force3& f) {
  PolyJacobian j = PolyJacobian::Zero();
  j(1, 0) = 1, j(2, 1) = 1, j(3, 2) = 1;
  j(4, 0) = 2 * f(0), j(5, 1) = 2 * f(1), j(6, 2) = 2 * f(2);
  j(7, 0) = f(1), j(7, 1) = f(0);
  j(8, 0) = f(2), j(8, 2) = f(0);
  j(9, 1) = f(2), j(9, 2) = f(1);
  j(10, 0) = 3 * f(0) * f(0) / kCubicScale2;
  j(11, 1) = 3 * f(1) * f(1) / kCubicScale2;
  return j;
}

LinearModel fit_poly(const Eigen::Ref<const Eigen::MatrixXd>& P, const Eigen::Ref<const Eigen::MatrixXd>& F,
                     int rows, int cols, const FitOptions& options) {
  FitOptions lin = options;
  lin.gate = false;
  LinearModel m = fit_linear(P, F, rows, cols, lin);  // validates sizes and values
  const Eigen::Index k = P.rows(), n = P.cols();
  if (k < 3 * kPolyTerms) {
    throw Error("fit: " + std::to_string(k) + " samples; the quadratic model needs at least " +
                std::to_string(3 * kPolyTerms));
  }
  Eigen::MatrixXd X(k, kPolyTerms);
  for (Eigen::Index t = 0; t < k; ++t) X.row(t) = poly_basis(F.row(t).transpose()).transpose();
  const Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(X);
  if (qr.rank() < kPolyTerms) {
    throw Error("fit: the forces do not determine a quadratic response (design rank " + std::to_string(qr.rank()) +
                " of " + std::to_string(kPolyTerms) + ")");
  }
  m.theta = qr.solve(P).transpose();  // N×kPolyTerms
  const Eigen::MatrixXd E = P - X * m.theta.transpose();
  m.R = Eigen::MatrixXd::Zero(n, n);
  m.R.selfadjointView<Eigen::Lower>().rankUpdate(E.transpose(), 1.0 / double(k - kPolyTerms));
  m.R.triangularView<Eigen::StrictlyUpper>() = m.R.transpose();
  // Pixels fit_linear found flat carry no weight here either: their
  // response is their mean, their residual isolated with unit variance.
  for (Eigen::Index i = 0; i < n; ++i) {
    if (m.n_used(i) > 0) continue;
    m.theta.row(i).setZero();
    m.theta(i, 0) = P.col(i).mean();
    m.R.row(i).setZero(), m.R.col(i).setZero();
    m.R(i, i) = 1.0;
  }
  m.shrinkage = options.shrinkage_override >= 0 ? std::min(options.shrinkage_override, 1.0) : shrinkage_intensity(E);
  m.cov_f = m.C * m.R * m.C.transpose();  // the initial (linear) estimate's; predictions carry their own
  if (options.gate) {
    m.gate.resize(n, 2);
    for (Eigen::Index i = 0; i < n; ++i) {
      const double sd = std::sqrt(m.R(i, i));
      m.gate(i, 0) = P.col(i).minCoeff() - options.gate_margin_sd * sd;
      m.gate(i, 1) = P.col(i).maxCoeff() + options.gate_margin_sd * sd;
    }
  }
  return m;
}

}  // namespace nf
