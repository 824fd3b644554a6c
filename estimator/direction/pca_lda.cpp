#include "estimator/direction/pca_lda.h"

#include <Eigen/Eigenvalues>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <numeric>

#include "common/error.h"

namespace nf::direction {

const char* to_string(PcSelection s) {
  switch (s) {
    case PcSelection::correlation:
      return "correlation";
    case PcSelection::ranked:
      return "ranked";
    case PcSelection::variance:
      return "variance";
  }
  return "?";
}

PcSelection parse_pc_selection(const std::string& s) {
  if (s == "correlation") return PcSelection::correlation;
  if (s == "ranked") return PcSelection::ranked;
  if (s == "variance") return PcSelection::variance;
  throw Error("PC selection '" + s + "': expected correlation, ranked or variance");
}

void PcaLdaSettings::validate() const {
  auto bad = [](const std::string& field, double v, const char* expected) {
    throw Error("pca_lda." + field + " = " + std::to_string(v) + ": expected " + expected);
  };
  if (!(sb_fraction > 0 && sb_fraction <= 1)) bad("sb_fraction", sb_fraction, "0..1");
  if (!(variance_fraction > 0 && variance_fraction <= 1)) bad("variance_fraction", variance_fraction, "0..1");
  if (max_pcs < 0) bad("max_pcs", max_pcs, ">= 0 (0: M - C)");
  if (!(ridge >= 0 && ridge < 1e3)) bad("ridge", ridge, "0..1000");
}

PcaLda fit_pca_lda(const Eigen::Ref<const Eigen::MatrixXd>& X, const std::vector<int>& labels, int C,
                   const PcaLdaSettings& s, Eigen::MatrixXd* features) {
  s.validate();
  const Eigen::Index M = X.rows(), D = X.cols();
  if (C < 2) throw Error("PCA-LDA: " + std::to_string(C) + " classes, expected >= 2");
  if (Eigen::Index(labels.size()) != M)
    throw Error("PCA-LDA: " + std::to_string(labels.size()) + " labels for " + std::to_string(M) + " vectors");
  if (D < 1) throw Error("PCA-LDA: vectors of dimension 0");
  std::vector<int> count(size_t(C), 0);
  for (int l : labels) {
    if (l < 0 || l >= C) throw Error("PCA-LDA: label " + std::to_string(l) + " outside 0.." + std::to_string(C - 1));
    ++count[size_t(l)];
  }
  for (int c = 0; c < C; ++c)
    if (count[size_t(c)] < 2)
      throw Error("PCA-LDA: class " + std::to_string(c) + " has " + std::to_string(count[size_t(c)]) +
                  " training vectors, expected >= 2");
  if (!X.allFinite()) throw Error("PCA-LDA: training vectors contain non-finite values");

  PcaLda out;
  out.mean = X.colwise().mean().transpose();
  const Eigen::MatrixXd Xc = X.rowwise() - out.mean.transpose();

  // Principal components of S_T: eigenvalues (descending) and scores Y (M × r).
  const bool gram = M <= D;
  Eigen::VectorXd lam;
  Eigen::MatrixXd Y, V, U;
  {
    Eigen::MatrixXd K;
    if (gram) {
      K = Eigen::MatrixXd::Zero(M, M);
      K.selfadjointView<Eigen::Lower>().rankUpdate(Xc);
    } else {
      K = Eigen::MatrixXd::Zero(D, D);
      K.selfadjointView<Eigen::Lower>().rankUpdate(Xc.transpose());
    }
    K.triangularView<Eigen::StrictlyUpper>() = K.transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(K);
    if (es.info() != Eigen::Success) throw Error("PCA-LDA: eigen-decomposition of the scatter failed");
    const Eigen::VectorXd ev = es.eigenvalues().reverse();
    const double tol = std::max(ev.size() ? ev[0] : 0.0, 1e-300) * 1e-10;
    Eigen::Index r = 0;
    while (r < ev.size() && ev[r] > tol && r < M - 1) ++r;
    if (r < 1) throw Error("PCA-LDA: the training vectors are all equal");
    lam = ev.head(r);
    const Eigen::MatrixXd vecs = es.eigenvectors().rowwise().reverse().leftCols(r);
    if (gram) {
      U = vecs;
      Y = U * lam.cwiseSqrt().asDiagonal();
    } else {
      V = vecs;
      Y = Xc * V;
    }
    out.rank = int(r);
  }
  const Eigen::Index r = lam.size();

  // Class means in PC coordinates and each PC's share of S_B.
  Eigen::MatrixXd mu = Eigen::MatrixXd::Zero(C, r);
  for (Eigen::Index i = 0; i < M; ++i) mu.row(labels[size_t(i)]) += Y.row(i);
  for (int c = 0; c < C; ++c) mu.row(c) /= count[size_t(c)];
  // S_B = B Bᵀ with B = [√n_c μ_c] (r × C); its C − 1 eigenvectors are B's left singular
  // vectors. Each PC's correlation with them: c_j = Σ_k (v_jᵀ u_k)² = Σ_k U_jk².
  Eigen::MatrixXd Bpc(r, C);
  for (int c = 0; c < C; ++c) Bpc.col(c) = std::sqrt(double(count[size_t(c)])) * mu.row(c).transpose();
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(Bpc, Eigen::ComputeThinU);
  const Eigen::VectorXd sv = svd.singularValues();
  if (!(sv.size() > 0 && sv[0] > 0)) throw Error("PCA-LDA: the class means coincide (no between-class scatter)");
  Eigen::VectorXd sb = Eigen::VectorXd::Zero(r);
  for (Eigen::Index k = 0; k < sv.size(); ++k)
    if (sv[k] > 1e-9 * sv[0]) sb += svd.matrixU().col(k).cwiseAbs2();
  const double sb_total = sb.sum();

  std::vector<Eigen::Index> order(static_cast<size_t>(r));
  std::iota(order.begin(), order.end(), 0);
  if (s.selection == PcSelection::ranked)
    std::stable_sort(order.begin(), order.end(), [&](Eigen::Index a, Eigen::Index b) { return sb[a] > sb[b]; });
  // Discriminants: C − 1, or fewer when the vectors span fewer dimensions (tiny images).
  const Eigen::Index kmax = std::min<Eigen::Index>(C - 1, r);
  const Eigen::Index pmax = std::max<Eigen::Index>(
      kmax, s.max_pcs > 0 ? std::min<Eigen::Index>(s.max_pcs, r) : std::min<Eigen::Index>(r, M - C));
  const double lam_total = lam.sum();
  Eigen::Index p = 0;
  double covered = 0, var_covered = 0;
  while (p < pmax) {
    const bool enough = s.selection == PcSelection::variance ? var_covered >= s.variance_fraction * lam_total
                                                             : covered >= s.sb_fraction * sb_total;
    if (enough && p >= kmax) break;
    covered += sb[order[size_t(p)]];
    var_covered += lam[order[size_t(p)]];
    ++p;
  }
  out.pcs = int(p);
  out.sb_covered = covered / sb_total;

  // LDA in the kept PCs, where S_T = diag(λ) (+ ridge). With B = [√n_c μ_c] (p × C),
  // D^{-1/2} S_B D^{-1/2} = D^{-1/2} B Bᵀ D^{-1/2} shares its non-zero eigenvalues with the
  // C × C matrix G = Bᵀ D⁻¹ B; an eigenvector q of G gives w = D⁻¹ B q / √γ.
  Eigen::VectorXd dsel(p);
  Eigen::MatrixXd B(p, C);
  for (Eigen::Index j = 0; j < p; ++j) {
    const Eigen::Index k = order[size_t(j)];
    dsel[j] = lam[k];
    for (int c = 0; c < C; ++c) B(j, c) = std::sqrt(double(count[size_t(c)])) * mu(c, k);
  }
  dsel.array() += s.ridge * dsel.mean();
  const Eigen::MatrixXd DinvB = dsel.cwiseInverse().asDiagonal() * B;
  const Eigen::MatrixXd G = B.transpose() * DinvB;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eg(G);
  const int k = int(std::min<Eigen::Index>(kmax, p));
  Eigen::MatrixXd wy(p, k);
  out.criterion.resize(k);
  for (int j = 0; j < k; ++j) {
    const Eigen::Index col = C - 1 - j;  // descending
    const double g = std::max(eg.eigenvalues()[col], 1e-300);
    out.criterion[j] = g;
    wy.col(j) = DinvB * eg.eigenvectors().col(col) / std::sqrt(g);
  }

  // Back to the original space: W = V_sel wy, with V = Xcᵀ U Λ^{-1/2} on the Gram path.
  Eigen::MatrixXd Ysel(M, p);
  for (Eigen::Index j = 0; j < p; ++j) Ysel.col(j) = Y.col(order[size_t(j)]);
  Eigen::MatrixXd F = Ysel * wy;
  if (gram) {
    Eigen::MatrixXd A(M, k);
    A.setZero();
    for (Eigen::Index j = 0; j < p; ++j) {
      const Eigen::Index c = order[size_t(j)];
      A += U.col(c) * (wy.row(j) / std::sqrt(lam[c]));
    }
    out.W = Xc.transpose() * A;
  } else {
    Eigen::MatrixXd Vsel(D, p);
    for (Eigen::Index j = 0; j < p; ++j) Vsel.col(j) = V.col(order[size_t(j)]);
    out.W = Vsel * wy;
  }
  // Unit variance over the training set; sign: the largest weight positive.
  for (int j = 0; j < k; ++j) {
    const double sd = std::sqrt(F.col(j).squaredNorm() / double(std::max<Eigen::Index>(1, M - 1)));
    double scale = sd > 0 ? 1.0 / sd : 1.0;
    Eigen::Index imax = 0;
    out.W.col(j).cwiseAbs().maxCoeff(&imax);
    if (out.W(imax, j) < 0) scale = -scale;
    out.W.col(j) *= scale;
    F.col(j) *= scale;
  }
  if (features) *features = F;
  return out;
}

}  // namespace nf::direction
