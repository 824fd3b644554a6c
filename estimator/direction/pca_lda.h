#pragma once
// PCA-LDA feature extraction (000 §IV-A).
//
// With M training vectors I (rows of X, M×D) in C classes, S_B = Σ_i M_i (m_i − m)(m_i − m)ᵀ
// and S_T = Σ (I − m)(I − m)ᵀ (000 eqs. 1–4), the discriminants are the C − 1 leading
// generalised eigenvectors of S_B w = λ S_T w (000 eq. 7). S_T is singular when D > M, so
// the problem is solved in a subspace of principal components of S_T; which PCs enter it
// decides the result (000 [27]). Three schemes:
//   correlation  (000 [27]) PCs in order of variance, as many as it takes for their span to
//                hold `sb_fraction` of the S_B subspace: with u_k the C − 1 eigenvectors of
//                S_B, PC j contributes its squared correlation c_j = Σ_k (v_jᵀ u_k)², and
//                Σ_j c_j over all PCs is C − 1;
//   ranked       the PCs of highest c_j first, until the same share;
//   variance     the classic choice: leading PCs until `variance_fraction` of tr S_T.
// On the phantom the S_B subspace is held by a few dozen PCs, while telling −Fy from −Fz
// across fingers needs the low-variance PCs that whiten the fingers' differences:
// `variance` at 0.999 is our default (docs/direction.md has the comparison).
//
// In the kept PCs S_T is diagonal (their eigenvalues); a ridge of `ridge` × their mean
// eigenvalue is added before solving, so that a PC chosen for its between-class share but
// with little variance cannot dominate on noise. The discriminants are scaled to unit
// variance over the training set.
//
// Cost: PCA through the M×M Gram matrix when M < D (one symmetric eigenproblem of size
// min(M, D)); the D×D covariance otherwise.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace nf::direction {

enum class PcSelection { correlation, ranked, variance };
const char* to_string(PcSelection);
PcSelection parse_pc_selection(const std::string& s);  // throws nf::Error

struct PcaLdaSettings {
  PcSelection selection = PcSelection::variance;  // docs/direction.md compares the three
  double sb_fraction = 0.99;                      // correlation, ranked: share of the S_B subspace to cover
  double variance_fraction = 0.999;               // variance: share of tr S_T to cover
  int max_pcs = 0;                                // 0: M − C
  double ridge = 1e-3;                            // S_T ridge, relative to the kept PCs' mean eigenvalue

  void validate() const;  // throws nf::Error naming the field
};

struct PcaLda {
  Eigen::VectorXd mean;       // m, D
  Eigen::MatrixXd W;          // D × k, k = C − 1 (fewer if the data span fewer dimensions):
                              // feature = Wᵀ (I − m)
  Eigen::VectorXd criterion;  // generalised eigenvalue λ of each discriminant (0..1)
  int pcs = 0;                // PCs kept
  int rank = 0;               // non-null PCs of S_T
  double sb_covered = 0;      // share of tr S_B in the kept PCs

  int dim() const { return int(W.cols()); }
  Eigen::VectorXd project(const Eigen::Ref<const Eigen::VectorXd>& x) const { return W.transpose() * (x - mean); }
};

// X: M×D training vectors (rows); labels in 0..classes−1, every class present at least
// twice. Returns the C − 1 discriminants (fewer when the vectors span fewer dimensions,
// e.g. 2×2 images). `features`, when given, receives the training set's features (M × k).
// Throws nf::Error on bad input.
PcaLda fit_pca_lda(const Eigen::Ref<const Eigen::MatrixXd>& X, const std::vector<int>& labels, int classes,
                   const PcaLdaSettings& s = {}, Eigen::MatrixXd* features = nullptr);

}  // namespace nf::direction
