#pragma once
// The Gaussian Bayes classifier of 000 §V-A: per class a multivariate normal N(μ_i, Σ_i)
// with the maximum-likelihood mean and covariance (Σ_i = (1/n_i) Σ (x − μ_i)(x − μ_i)ᵀ),
// equal priors, and
//   g_i(x) = −½ (x − μ_i)ᵀ Σ_i⁻¹ (x − μ_i) − (d/2) ln 2π − ½ ln|Σ_i|,
// the class of largest g_i. Posteriors are exp(g_i) normalised over the classes.
//
// Regularisation (ours; 000 uses the plain ML estimate, shrinkage = 0): each Σ_i is
// shrunk toward the pooled within-class covariance, Σ_i ← (1 − α) Σ_i + α Σ_pooled, and a
// ridge of `ridge` × tr(Σ_pooled)/d keeps it invertible. With ~20 images per class and
// subject a class covariance estimated from 15 subjects describes those subjects; the
// shrinkage hedges for the next one.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace nf::direction {

struct BayesSettings {
  double shrinkage = 0.0;  // α toward the pooled covariance, 0..1
  double ridge = 1e-6;     // relative to the pooled covariance's mean variance

  void validate() const;  // throws nf::Error naming the field
};

class GaussianBayes {
 public:
  GaussianBayes() = default;
  // Validates: equal dimensions, symmetric positive-definite covariances, finite values.
  GaussianBayes(std::vector<Eigen::VectorXd> means, std::vector<Eigen::MatrixXd> covariances);

  // F: n × d features (rows), labels in 0..classes−1, every class at least twice.
  static GaussianBayes fit(const Eigen::Ref<const Eigen::MatrixXd>& F, const std::vector<int>& labels, int classes,
                           const BayesSettings& s = {});

  int classes() const { return int(mean_.size()); }
  int dim() const { return mean_.empty() ? 0 : int(mean_[0].size()); }
  const Eigen::VectorXd& mean(int c) const { return mean_.at(size_t(c)); }
  const Eigen::MatrixXd& covariance(int c) const { return cov_.at(size_t(c)); }

  // g_i(x) for every class (000 §V-A, equal priors dropped).
  Eigen::VectorXd discriminants(const Eigen::Ref<const Eigen::VectorXd>& x) const;
  // P(ω_i | x) with equal priors.
  Eigen::VectorXd posterior(const Eigen::Ref<const Eigen::VectorXd>& x) const;
  int classify(const Eigen::Ref<const Eigen::VectorXd>& x) const;

 private:
  std::vector<Eigen::VectorXd> mean_;
  std::vector<Eigen::MatrixXd> cov_;
  std::vector<Eigen::MatrixXd> inv_chol_;  // L⁻¹ with Σ = L Lᵀ
  std::vector<double> log_norm_;           // −(d/2) ln 2π − ½ ln|Σ|
};

}  // namespace nf::direction
