#include "estimator/direction/bayes.h"

#include <Eigen/Cholesky>
#include <cmath>
#include <numbers>

#include "common/error.h"

namespace nf::direction {

void BayesSettings::validate() const {
  if (!(shrinkage >= 0 && shrinkage <= 1))
    throw Error("bayes.shrinkage = " + std::to_string(shrinkage) + ": expected 0..1");
  if (!(ridge >= 0 && ridge < 1)) throw Error("bayes.ridge = " + std::to_string(ridge) + ": expected 0..1");
}

GaussianBayes::GaussianBayes(std::vector<Eigen::VectorXd> means, std::vector<Eigen::MatrixXd> covs)
    : mean_(std::move(means)), cov_(std::move(covs)) {
  if (mean_.empty() || mean_.size() != cov_.size())
    throw Error("Bayes classifier: " + std::to_string(mean_.size()) + " means and " + std::to_string(cov_.size()) +
                " covariances");
  const Eigen::Index d = mean_[0].size();
  for (size_t c = 0; c < mean_.size(); ++c) {
    const std::string cls = "class " + std::to_string(c);
    if (mean_[c].size() != d || cov_[c].rows() != d || cov_[c].cols() != d)
      throw Error("Bayes classifier: " + cls + " has dimension " + std::to_string(mean_[c].size()) + " / " +
                  std::to_string(cov_[c].rows()) + "x" + std::to_string(cov_[c].cols()) + ", expected " +
                  std::to_string(d));
    if (!mean_[c].allFinite() || !cov_[c].allFinite()) throw Error("Bayes classifier: " + cls + " is not finite");
    if (!cov_[c].isApprox(cov_[c].transpose(), 1e-9))
      throw Error("Bayes classifier: " + cls + " covariance is not symmetric");
    Eigen::LLT<Eigen::MatrixXd> llt(cov_[c]);
    if (llt.info() != Eigen::Success) throw Error("Bayes classifier: " + cls + " covariance is not positive definite");
    const Eigen::MatrixXd L = llt.matrixL();
    inv_chol_.push_back(L.triangularView<Eigen::Lower>().solve(Eigen::MatrixXd::Identity(d, d)));
    const double logdet = 2 * L.diagonal().array().log().sum();
    log_norm_.push_back(-0.5 * double(d) * std::log(2 * std::numbers::pi) - 0.5 * logdet);
  }
}

GaussianBayes GaussianBayes::fit(const Eigen::Ref<const Eigen::MatrixXd>& F, const std::vector<int>& labels, int C,
                                 const BayesSettings& s) {
  s.validate();
  const Eigen::Index n = F.rows(), d = F.cols();
  if (Eigen::Index(labels.size()) != n) throw Error("Bayes fit: labels and features differ in number");
  if (C < 1 || d < 1) throw Error("Bayes fit: no classes or no features");
  std::vector<Eigen::VectorXd> mean(size_t(C), Eigen::VectorXd::Zero(d));
  std::vector<Eigen::MatrixXd> cov(size_t(C), Eigen::MatrixXd::Zero(d, d));
  std::vector<int> count(size_t(C), 0);
  for (Eigen::Index i = 0; i < n; ++i) {
    const int l = labels[size_t(i)];
    if (l < 0 || l >= C) throw Error("Bayes fit: label " + std::to_string(l) + " outside 0.." + std::to_string(C - 1));
    mean[size_t(l)] += F.row(i).transpose();
    ++count[size_t(l)];
  }
  for (int c = 0; c < C; ++c) {
    if (count[size_t(c)] < 2)
      throw Error("Bayes fit: class " + std::to_string(c) + " has " + std::to_string(count[size_t(c)]) +
                  " samples, expected >= 2");
    mean[size_t(c)] /= count[size_t(c)];
  }
  Eigen::MatrixXd pooled = Eigen::MatrixXd::Zero(d, d);
  for (Eigen::Index i = 0; i < n; ++i) {
    const int l = labels[size_t(i)];
    const Eigen::VectorXd e = F.row(i).transpose() - mean[size_t(l)];
    cov[size_t(l)] += e * e.transpose();
    pooled += e * e.transpose();
  }
  pooled /= double(n);
  const double ridge = s.ridge * std::max(pooled.trace() / double(d), 1e-300);
  for (int c = 0; c < C; ++c) {
    cov[size_t(c)] /= double(count[size_t(c)]);  // maximum likelihood (000 §V)
    cov[size_t(c)] = (1 - s.shrinkage) * cov[size_t(c)] + s.shrinkage * pooled;
    cov[size_t(c)].diagonal().array() += ridge;
    cov[size_t(c)] = 0.5 * (cov[size_t(c)] + cov[size_t(c)].transpose()).eval();
  }
  return GaussianBayes(std::move(mean), std::move(cov));
}

Eigen::VectorXd GaussianBayes::discriminants(const Eigen::Ref<const Eigen::VectorXd>& x) const {
  Eigen::VectorXd g(classes());
  for (int c = 0; c < classes(); ++c) {
    const Eigen::VectorXd z = inv_chol_[size_t(c)] * (x - mean_[size_t(c)]);
    g[c] = -0.5 * z.squaredNorm() + log_norm_[size_t(c)];
  }
  return g;
}

Eigen::VectorXd GaussianBayes::posterior(const Eigen::Ref<const Eigen::VectorXd>& x) const {
  const Eigen::VectorXd g = discriminants(x);
  const double m = g.maxCoeff();
  Eigen::VectorXd p = (g.array() - m).exp();
  return p / p.sum();
}

int GaussianBayes::classify(const Eigen::Ref<const Eigen::VectorXd>& x) const {
  Eigen::Index i = 0;
  discriminants(x).maxCoeff(&i);
  return int(i);
}

}  // namespace nf::direction
