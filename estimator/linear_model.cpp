#include "estimator/linear_model.h"

#include <algorithm>
#include <cstdio>
#include <cmath>
#include <limits>
#include <vector>

#include <Eigen/Dense>

#include "common/error.h"
#include "estimator/poly_model.h"

namespace nf {

CovarianceMethod parse_covariance_method(const std::string& name) {
  if (name == "images" || name == "002") return CovarianceMethod::images;
  if (name == "residual") return CovarianceMethod::residual;
  if (name == "shrunk") return CovarianceMethod::shrunk;
  throw Error("covariance method '" + name + "': expected images (002), residual or shrunk");
}

const char* to_string(CovarianceMethod m) {
  switch (m) {
    case CovarianceMethod::images: return "images";
    case CovarianceMethod::residual: return "residual";
    case CovarianceMethod::shrunk: return "shrunk";
  }
  return "?";
}

namespace {

// Residual variance below which a pixel counts as never changing. 8-bit quantisation
// alone gives (1/255)²/12 ≈ 1.3e-6 on the [0, 1] scale.
constexpr double kFlatVariance = 1e-10;

// True when a symmetric positive semi-definite matrix is numerically singular: its
// eigenvalue spread exceeds what double precision resolves.
template <typename M>
bool singular(const M& S, double tol) {
  Eigen::SelfAdjointEigenSolver<M> es(S, Eigen::EigenvaluesOnly);
  const auto& ev = es.eigenvalues();
  return !(ev.minCoeff() > tol * std::max(ev.maxCoeff(), 0.0)) || !(ev.maxCoeff() > 0);
}

// Symmetric XᵀX / denom, computed as a rank update (half the work of a full product).
Eigen::MatrixXd gram(const Eigen::Ref<const Eigen::MatrixXd>& X, double denom) {
  Eigen::MatrixXd G = Eigen::MatrixXd::Zero(X.cols(), X.cols());
  G.selfadjointView<Eigen::Lower>().rankUpdate(X.transpose(), 1.0 / denom);
  G.triangularView<Eigen::StrictlyUpper>() = G.transpose();
  return G;
}

std::string fmt_g(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3g", v);
  return b;
}

Eigen::LLT<Eigen::MatrixXd> factor_or_throw(const Eigen::MatrixXd& S, const char* what, int k) {
  Eigen::LLT<Eigen::MatrixXd> llt(S);
  const double rc = llt.info() == Eigen::Success ? llt.rcond() : 0.0;
  if (!(rc > 1e-12)) {
    throw Error(std::string("weight matrix Σ (") + what + ") is singular or nearly so (" +
                std::to_string(S.rows()) + " pixels from " + std::to_string(k) +
                " samples, reciprocal condition " + fmt_g(rc) +
                "): use --covariance shrunk, a lower --resolution, or more frames");
  }
  return llt;
}

}  // namespace

double multiple_correlation(double ss_total, double ss_residual) {
  if (!(ss_total > 0)) return 0.0;
  return std::sqrt(std::clamp(1.0 - ss_residual / ss_total, 0.0, 1.0));
}

Eigen::MatrixXd shrink_correlations(const Eigen::MatrixXd& S, double lambda) {
  Eigen::MatrixXd out = (1.0 - lambda) * S;
  out.diagonal() = S.diagonal();
  return out;
}

Eigen::MatrixXd response_gate(const LinearModel& m, double margin_sd) {
  const Eigen::Index n = m.pixels();
  Eigen::MatrixXd g(n, 2);
  for (Eigen::Index i = 0; i < n; ++i) {
    const double sd = std::sqrt(m.R(i, i));
    g(i, 0) = std::min(m.ranges(i, 2), m.ranges(i, 3)) - margin_sd * sd;
    g(i, 1) = std::max(m.ranges(i, 2), m.ranges(i, 3)) + margin_sd * sd;
  }
  return g;
}

double shrinkage_intensity(const Eigen::Ref<const Eigen::MatrixXd>& X) {
  const Eigen::Index k = X.rows(), n = X.cols();
  if (k < 3 || n < 2) return 1.0;
  Eigen::MatrixXd Z = X.rowwise() - X.colwise().mean();
  Eigen::RowVectorXd sd = (Z.colwise().squaredNorm() / double(k - 1)).cwiseSqrt();
  for (Eigen::Index j = 0; j < n; ++j) Z.col(j) /= sd(j) > 0 ? sd(j) : 1.0;
  // r_ij = Σ_t z_ti z_tj / (k−1); w̄_ij = Σ_t z_ti z_tj / k;
  // Var̂(r_ij) = k / (k−1)³ · Σ_t (z_ti z_tj − w̄_ij)²    (Schäfer & Strimmer 2005)
  const Eigen::MatrixXd S = gram(Z, double(k - 1));
  const Eigen::MatrixXd W2 = gram(Z.cwiseAbs2(), 1.0);  // Σ_t z_ti² z_tj²
  const double kk = double(k);
  double num = 0, den = 0;
  for (Eigen::Index j = 0; j < n; ++j) {
    for (Eigen::Index i = j + 1; i < n; ++i) {
      const double r = S(i, j);
      const double wbar = r * (kk - 1) / kk;
      num += kk / ((kk - 1) * (kk - 1) * (kk - 1)) * (W2(i, j) - kk * wbar * wbar);
      den += r * r;
    }
  }
  if (!(den > 0)) return 1.0;
  return std::clamp(num / den, 0.0, 1.0);
}

LinearModel fit_linear(const Eigen::Ref<const Eigen::MatrixXd>& P,
                       const Eigen::Ref<const Eigen::MatrixXd>& F, int rows, int cols,
                       const FitOptions& options) {
  const Eigen::Index k = P.rows(), n = P.cols();
  if (rows <= 0 || cols <= 0 || n != Eigen::Index(rows) * cols) {
    throw Error("fit: image vectors have " + std::to_string(n) + " pixels, expected " +
                std::to_string(rows) + "×" + std::to_string(cols));
  }
  if (F.rows() != k || F.cols() != 3) {
    throw Error("fit: " + std::to_string(k) + " images but force matrix is " +
                std::to_string(F.rows()) + "×" + std::to_string(F.cols()) + " (expected k×3)");
  }
  if (k < 10) throw Error("fit: " + std::to_string(k) + " samples; at least 10 are needed");
  if (!P.allFinite() || !F.allFinite()) throw Error("fit: non-finite intensity or force");
  if (!(options.saturation_fraction > 0 && options.saturation_fraction < 1)) {
    throw Error("fit: saturation fraction " + std::to_string(options.saturation_fraction) +
                ": expected 0..1");
  }

  LinearModel m;
  m.rows = rows, m.cols = cols, m.options = options, m.n_samples = int(k);
  Eigen::MatrixXd X(k, 4);
  X.col(0).setOnes();
  X.rightCols(3) = F;
  const Eigen::Matrix4d XtX = X.transpose() * X;
  Eigen::LDLT<Eigen::Matrix4d> all(XtX);
  if (all.info() != Eigen::Success || singular(XtX, 1e-12)) {
    throw Error("fit: the forces do not excite all three axes (FᵀF is singular)");
  }

  // 002 eqs. 4–5, pixel by pixel over the samples its saturation range keeps.
  Eigen::MatrixXd A(4, n);
  m.ranges.resize(n, 4);
  m.n_used.resize(n);
  m.correlation.resize(n);
  if (options.saturation == SaturationMethod::none) {
    A = all.solve(X.transpose() * P);
    m.n_used.setConstant(int(k));
    const double fmin = F.col(2).minCoeff(), fmax = F.col(2).maxCoeff();
    for (Eigen::Index i = 0; i < n; ++i) {
      m.ranges.row(i) << fmin, fmax, P.col(i).minCoeff(), P.col(i).maxCoeff();
      const double sse = (P.col(i) - X * A.col(i)).squaredNorm();
      m.correlation(i) = multiple_correlation((P.col(i).array() - P.col(i).mean()).matrix().squaredNorm(), sse);
    }
  } else {
    std::vector<double> fz(F.col(2).data(), F.col(2).data() + k), pix(static_cast<size_t>(k));
    std::vector<uint8_t> keep;
    const int min_n = std::max(options.min_samples_per_pixel, 8);
    // Built once: every pixel shares fz (LWLS precomputes its weights from it).
    const SaturationDetector detector(options.curve, fz, options.saturation_fraction);
    for (Eigen::Index i = 0; i < n; ++i) {
      Eigen::Map<Eigen::VectorXd>(pix.data(), k) = P.col(i);
      const SaturationRange r = detector.detect(pix);
      m.ranges.row(i) << r.f_lo, r.f_hi, r.p_lo, r.p_hi;
      int used = select_samples(options.saturation, r, fz, pix, keep);
      Eigen::Matrix4d N = Eigen::Matrix4d::Zero();
      Eigen::Vector4d b = Eigen::Vector4d::Zero();
      if (used >= min_n) {
        for (Eigen::Index t = 0; t < k; ++t) {
          if (!keep[size_t(t)]) continue;
          const Eigen::Vector4d x = X.row(t).transpose();
          N.selfadjointView<Eigen::Lower>().rankUpdate(x);
          b += x * pix[size_t(t)];
        }
        N.triangularView<Eigen::StrictlyUpper>() = N.transpose();
      }
      Eigen::LDLT<Eigen::Matrix4d> sub(N);
      const bool ranged = used >= min_n && sub.info() == Eigen::Success && !singular(N, 1e-9);
      if (ranged) {
        A.col(i) = sub.solve(b);
      } else {
        A.col(i) = all.solve(X.transpose() * P.col(i));
        used = int(k);
      }
      m.n_used(i) = used;
      // 001 eq. 14 over the samples this pixel's fit used (its response range).
      double s = 0, ss = 0, se = 0;
      for (Eigen::Index t = 0; t < k; ++t) {
        if (ranged && !keep[size_t(t)]) continue;
        const double e = pix[size_t(t)] - X.row(t).dot(A.col(i));
        s += pix[size_t(t)], ss += pix[size_t(t)] * pix[size_t(t)], se += e * e;
      }
      m.correlation(i) = multiple_correlation(ss - s * s / double(used), se);
    }
  }
  m.a = A.row(0).transpose();
  m.B = A.bottomRows(3).transpose();

  // Residuals over every sample (a pixel fitted on its range only carries its
  // out-of-range misfit into its variance, which weights it down).
  const Eigen::MatrixXd E = P - X * A;
  m.R = gram(E, double(k - 4));

  // A pixel that never changes (clipped, or background that the crop includes) carries
  // no information and would make Σ singular: it gets no weight (B row 0, unit variance,
  // no correlation) and n_used 0.
  std::vector<Eigen::Index> flat;
  for (Eigen::Index i = 0; i < n; ++i) {
    if (!(m.R(i, i) > kFlatVariance)) flat.push_back(i);
  }
  auto isolate = [&flat](Eigen::MatrixXd& S) {
    for (Eigen::Index i : flat) {
      S.row(i).setZero();
      S.col(i).setZero();
      S(i, i) = 1.0;
    }
  };
  for (Eigen::Index i : flat) m.B.row(i).setZero(), m.n_used(i) = 0, m.correlation(i) = 0;
  isolate(m.R);
  // 001 §V: pixels whose response is not linear enough get no weight. They keep their B
  // (so the quality score sees a sensible residual) and their variance, lose their
  // correlations, and C is computed from the selected pixels only.
  std::vector<Eigen::Index> selected;
  for (Eigen::Index i = 0; i < n; ++i) {
    if (m.R(i, i) > kFlatVariance && m.correlation(i) >= options.min_correlation) selected.push_back(i);
  }
  if (options.min_correlation > 0) {
    if (selected.size() < 4) {
      throw Error("fit: only " + std::to_string(selected.size()) + " pixels reach the correlation threshold r >= " +
                  fmt_g(options.min_correlation));
    }
    for (Eigen::Index i = 0; i < n; ++i) {
      if (m.correlation(i) >= options.min_correlation) continue;
      const double v = m.R(i, i);
      m.R.row(i).setZero(), m.R.col(i).setZero();
      m.R(i, i) = v;
    }
  }
  m.shrinkage = options.shrinkage_override >= 0 ? std::min(options.shrinkage_override, 1.0)
                                                 : shrinkage_intensity(E);

  Eigen::MatrixXd sigma;
  switch (options.covariance) {
    case CovarianceMethod::images: {
      const Eigen::MatrixXd Pc = P.rowwise() - P.colwise().mean();
      sigma = gram(Pc, double(k - 1));
      break;
    }
    case CovarianceMethod::residual: sigma = m.R; break;
    case CovarianceMethod::shrunk: sigma = shrink_correlations(m.R, m.shrinkage); break;
  }
  isolate(sigma);
  m.C = Eigen::MatrixXd::Zero(3, n);
  if (options.min_correlation > 0) {
    // 001 eq. 18 on the selected pixels.
    const Eigen::MatrixXd Bs = m.B(selected, Eigen::all);
    const auto llt = factor_or_throw(sigma(selected, selected), to_string(options.covariance), int(k));
    const Eigen::MatrixXd SinvB = llt.solve(Bs);
    const Eigen::Matrix3d M = Bs.transpose() * SinvB;
    Eigen::LDLT<Eigen::Matrix3d> Mf(M);
    if (Mf.info() != Eigen::Success || singular(M, 1e-14)) {
      throw Error("fit: BᵀΣ⁻¹B of the selected pixels is singular: they do not respond to all three axes");
    }
    const Eigen::MatrixXd Cs = Mf.solve(SinvB.transpose());
    m.C(Eigen::all, selected) = Cs;
  } else {
    const auto llt = factor_or_throw(sigma, to_string(options.covariance), int(k));
    const Eigen::MatrixXd SinvB = llt.solve(m.B);
    const Eigen::Matrix3d M = m.B.transpose() * SinvB;  // Bᵀ Σ⁻¹ B
    Eigen::LDLT<Eigen::Matrix3d> Mf(M);
    if (Mf.info() != Eigen::Success || singular(M, 1e-14)) {
      throw Error("fit: BᵀΣ⁻¹B is singular: the images do not respond to all three axes");
    }
    m.C = Mf.solve(SinvB.transpose());  // 002 eq. 9
  }
  m.cov_f = m.C * m.R * m.C.transpose();
  if (options.gate) m.gate = response_gate(m, options.gate_margin_sd);
  return m;
}

Predictor::Predictor(const LinearModel& m) : m_(m) {
  const int n = m.pixels();
  if (m.a.size() != n || m.B.rows() != n || m.C.cols() != n || m.R.rows() != n) {
    throw Error("predictor: model matrices do not match its " + std::to_string(m.rows) + "×" +
                std::to_string(m.cols) + " resolution");
  }
  poly_ = m.theta.size() > 0;
  if (poly_ && (m.theta.rows() != n || m.theta.cols() != kPolyTerms)) {
    throw Error("predictor: quadratic response is " + std::to_string(m.theta.rows()) + "×" +
                std::to_string(m.theta.cols()) + ", expected " + std::to_string(n) + "×" + std::to_string(kPolyTerms));
  }
  if (m.gate.size() && (m.gate.rows() != n || m.gate.cols() != 2)) {
    throw Error("predictor: gate is not " + std::to_string(n) + "×2");
  }
  if (!(m.cov_scale.minCoeff() > 0) || !m.cov_scale.allFinite()) throw Error("predictor: cov_scale must be > 0");
  // The quality score (and the quadratic's W) use the shrunk residual covariance: the raw
  // R is singular whenever pixels outnumber calibration frames.
  Eigen::LLT<Eigen::MatrixXd> llt(shrink_correlations(m.R, std::max(m.shrinkage, 1e-3)));
  if (llt.info() != Eigen::Success) throw Error("predictor: residual covariance is not positive definite");
  whiten_ = llt.matrixL().solve(Eigen::MatrixXd::Identity(n, n));
  info_.assign(size_t(n), 0);
  for (int i = 0; i < n; ++i) {
    info_[size_t(i)] = poly_ ? m.theta.row(i).tail(kPolyTerms - 1).squaredNorm() > 0 : m.C.col(i).squaredNorm() > 0;
    informative_ += info_[size_t(i)];
  }
  if (poly_) {
    const Eigen::MatrixXd WT = llt.solve(m.theta);  // N×kPolyTerms: W Θ
    tw_ = WT.transpose();
    g_ = m.theta.transpose() * WT;
    h_ = WT.transpose() * m.R * WT;
  }
  r_.resize(n);
  z_.resize(n);
  gated_.resize(size_t(n));
}

void Predictor::finish(Prediction& out) const {
  const Eigen::DiagonalMatrix<double, 3> S(m_.cov_scale);
  out.cov = S * out.cov * S;
  z_.noalias() = whiten_.triangularView<Eigen::Lower>() * r_;
  out.quality = z_.squaredNorm() / double(std::max(1, m_.pixels() - 3));
}

Prediction Predictor::predict(const Eigen::Ref<const Eigen::VectorXd>& p) const {
  Prediction out;
  int ng = 0;
  if (m_.gate.size()) {
    for (Eigen::Index i = 0; i < p.size(); ++i) {
      if (info_[size_t(i)] && !(p(i) >= m_.gate(i, 0) && p(i) <= m_.gate(i, 1))) gated_[size_t(ng++)] = int(i);
    }
    out.gated = ng;
    const double need = std::max(4.0, m_.min_usable_fraction * informative_);
    if (ng > 0 && double(informative_ - ng) < need) {
      out.usable = false;
      out.f.setConstant(std::numeric_limits<double>::quiet_NaN());
      out.cov.setConstant(std::numeric_limits<double>::quiet_NaN());
      out.quality = std::numeric_limits<double>::infinity();
      return out;
    }
  }
  r_.noalias() = p - m_.a;
  out.f.noalias() = m_.C * r_;
  if (ng > 0) {
    // A gated pixel is imputed with the model's own value a_i + b_iᵀ f (zero residual), so
    // it adds no evidence: f = C (p' − a) has the fixed point (I − C_g B_g) f = C_o (p_o − a_o).
    Eigen::Matrix3d M = Eigen::Matrix3d::Identity();
    Force3 rhs = out.f;
    for (int j = 0; j < ng; ++j) {
      const int i = gated_[size_t(j)];
      M.noalias() -= m_.C.col(i) * m_.B.row(i);
      rhs.noalias() -= m_.C.col(i) * r_(i);
    }
    out.f = M.partialPivLu().solve(rhs);
  }
  if (poly_) return predict_poly(p, out);
  r_.noalias() -= m_.B * out.f;
  for (int j = 0; j < ng; ++j) r_(gated_[size_t(j)]) = 0;
  out.cov = m_.cov_f;
  finish(out);
  return out;
}

Prediction Predictor::predict_poly(const Eigen::Ref<const Eigen::VectorXd>& p, Prediction out) const {
  using Vec = Eigen::Matrix<double, kPolyTerms, 1>;
  const Eigen::Map<const Eigen::Matrix<double, kPolyTerms, kPolyTerms>> G(g_.data());
  const Eigen::Map<const Eigen::Matrix<double, kPolyTerms, kPolyTerms>> H(h_.data());
  const Vec h = tw_ * p;  // Θᵀ W p
  const int ng = out.gated;
  // Θᵀ W p with gated pixels imputed by the model at f (zero residual there).
  auto h_at = [&](const Force3& f) {
    Vec hh = h;
    if (ng == 0) return hh;
    const PolyBasis phi = poly_basis(f);
    for (int j = 0; j < ng; ++j) {
      const int i = gated_[size_t(j)];
      hh.noalias() += tw_.col(i) * (m_.theta.row(i).dot(phi) - p(i));
    }
    return hh;
  };
  // The objective up to the constant pᵀWp.
  auto cost = [&G](const PolyBasis& phi, const Vec& hh) { return phi.dot(G * phi) - 2 * hh.dot(phi); };
  Force3 f = out.f;
  double mu = 1e-4;
  for (int it = 0; it < 50; ++it) {
    const PolyBasis phi = poly_basis(f);
    const PolyJacobian J = poly_jacobian(f);
    const Vec hh = h_at(f);
    const Eigen::Vector3d grad = J.transpose() * (hh - G * phi);
    const Eigen::Matrix3d JGJ = J.transpose() * G * J;
    const double c0 = cost(phi, hh);
    Eigen::Vector3d step = Eigen::Vector3d::Zero();
    bool moved = false;
    for (int tries = 0; tries < 12 && !moved; ++tries) {
      Eigen::Matrix3d A = JGJ;
      A.diagonal() *= 1 + mu;
      step = A.ldlt().solve(grad);
      if (!step.allFinite()) break;
      if (cost(poly_basis(f + step), hh) <= c0 + 1e-14 * std::abs(c0)) {
        f += step;
        mu = std::max(mu * 0.1, 1e-12);
        moved = true;
      } else {
        mu *= 10;
      }
    }
    if (!moved || step.norm() < 1e-12 * (1 + f.norm())) break;
  }
  out.f = f;
  const PolyJacobian J = poly_jacobian(f);
  const Eigen::Matrix3d Ainv = (J.transpose() * G * J).inverse();
  out.cov = Ainv * (J.transpose() * H * J) * Ainv.transpose();
  r_.noalias() = p - m_.theta * poly_basis(f);
  for (int j = 0; j < ng; ++j) r_(gated_[size_t(j)]) = 0;
  finish(out);
  return out;
}

}  // namespace nf
