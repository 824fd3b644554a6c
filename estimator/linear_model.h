#pragma once
// Per-pixel linear response model and weighted least-squares force prediction (002 §3.2–3.3).
//
//   p_i = a_i + b_i fx + c_i fy + d_i fz                      (002 eq. 1)
//   P = F A,  A = (FᵀF)⁻¹ FᵀP                                 (002 eqs. 4–5, per pixel over
//                                                              the samples its saturation
//                                                              range keeps)
//   f = (Bᵀ Σ⁻¹ B)⁻¹ Bᵀ Σ⁻¹ (p − a) = C (p − a)               (002 eq. 9; the paper prints
//                                                              Σ⁻¹Bᵀ, a typo for BᵀΣ⁻¹)
//
// Σ, the weight matrix, is one of:
//   images    Σ = cov(P), the covariance of the calibration images, as 002 writes it;
//   residual  Σ = R = cov(P − F A), the residual covariance;
//   shrunk    R with its correlations shrunk toward zero by the Schäfer–Strimmer
//             (Ledoit–Wolf type) analytic intensity λ, so Σ stays invertible when pixels
//             outnumber frames (50×50 = 2500 pixels from 1500 frames).
// If P = F A + E exactly, cov(P) = B Φ Bᵀ + R and the GLS estimator is unchanged by the
// B Φ Bᵀ term; the two differ only through estimation error, which docs/accuracy.md
// measures. Whatever Σ weights with, the covariance of a prediction is the sandwich
// cov(f̂) = C R Cᵀ (C B = I), with R the residual covariance: that is the uncertainty the
// prediction really has.
//
// Optional parts (issue 3), all absent from a plain 002 fit:
//   correlation selection  001 §V: a pixel whose fit on its response range has a multiple
//             correlation r < min_correlation (001 eq. 14 with the three force axes as
//             regressors) gets no weight (its column of C is zero);
//   theta     a quadratic response per pixel (estimator/poly_model.h); Predictor then
//             solves the nonlinear GLS problem by Levenberg–Marquardt from C (p − a);
//   gate      per-pixel intensity bounds: a frame's pixel outside them is weighted out of
//             that frame's estimate, and a frame with too few usable pixels is flagged;
//   cov_scale per-axis factor on the prediction's standard deviation, from
//             cross-validation on the calibration session (calibrated uncertainty).
//
// Sizes: k samples, N = rows·cols pixels. P is k×N intensities in [0, 1]; F is k×3 force
// [fx, fy, fz] in N. Throws nf::Error for mismatched sizes, too few samples, non-finite
// input or a singular Σ.
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Cholesky>

#include "common/force.h"
#include "estimator/response_curve.h"
#include "estimator/saturation.h"

namespace nf {

enum class CovarianceMethod { images, residual, shrunk };
CovarianceMethod parse_covariance_method(const std::string& name);  // throws nf::Error
const char* to_string(CovarianceMethod m);

struct FitOptions {
  SaturationMethod saturation = SaturationMethod::force_range;
  double saturation_fraction = 0.2;  // 002: 20% of the maximum gradient
  // The curve whose gradient sets each pixel's range (estimator/response_curve.h): 002's
  // 4th-order polynomial, or 001's sigmoid (eq. 3) or LWLS curve.
  ResponseCurve curve = ResponseCurve::poly4;
  CovarianceMethod covariance = CovarianceMethod::shrunk;
  // A pixel whose saturation range keeps fewer samples than this (or whose kept samples
  // do not determine all four coefficients) is fitted on all samples instead.
  int min_samples_per_pixel = 40;
  // >= 0: use this shrinkage λ (shrunk Σ) instead of the analytic Schäfer–Strimmer one,
  // e.g. the one cross-validation chose (estimator/model_selection.h).
  double shrinkage_override = -1;
  // > 0: 001 §V linear-region selection, pixels with r below this get no weight (001: 0.8).
  double min_correlation = 0;
  // Fill LinearModel::gate from each pixel's response range (widened by gate_margin_sd
  // residual standard deviations), so out-of-range pixels are weighted out at prediction.
  bool gate = false;
  double gate_margin_sd = 3;
};

inline constexpr double kDefaultMinUsableFraction = 0.5;

struct LinearModel {
  int rows = 0, cols = 0;
  Eigen::VectorXd a;          // N: offset per pixel. Unit: intensity [0..1]
  Eigen::MatrixXd B;          // N×3: sensitivity. Unit: intensity per N
  Eigen::MatrixXd C;          // 3×N: f = C (p − a)
  Eigen::MatrixXd R;          // N×N: residual covariance (for uncertainty and quality)
  Eigen::Matrix3d cov_f;      // C R Cᵀ: covariance of one prediction. Unit: [N²]
  Eigen::MatrixXd ranges;     // N×4: f_lo, f_hi [N] (transducing range), p_lo, p_hi
  Eigen::VectorXi n_used;     // N: samples each pixel's fit used
  double shrinkage = 0;       // λ applied to Σ's correlations (shrunk only)
  Eigen::VectorXd correlation;  // N: multiple correlation r of each pixel's fit (001 eq. 14)
  // Quadratic response (poly_model.h): N×kPolyTerms (12) coefficients of poly_basis(f); empty for a
  // linear model. When present, R is the residual covariance of this response.
  Eigen::MatrixXd theta;
  // N×2 intensity bounds [lo, hi] per pixel; empty: no gating. A frame whose usable
  // pixels (informative and inside the bounds) are fewer than min_usable_fraction of the
  // informative ones is flagged (Prediction::usable = false).
  Eigen::MatrixXd gate;
  double min_usable_fraction = kDefaultMinUsableFraction;
  // Per-axis factor on the predicted standard deviation: cov = S cov S, S = diag(cov_scale).
  Eigen::Vector3d cov_scale = Eigen::Vector3d::Ones();
  FitOptions options;
  int n_samples = 0;          // k

  int pixels() const { return rows * cols; }
};

LinearModel fit_linear(const Eigen::Ref<const Eigen::MatrixXd>& P,
                       const Eigen::Ref<const Eigen::MatrixXd>& F, int rows, int cols,
                       const FitOptions& options);

// Schäfer–Strimmer shrinkage intensity for the correlations of the columns of X (k×N,
// any means). Returns λ in [0, 1]: 0 keeps the sample correlations, 1 makes Σ diagonal.
double shrinkage_intensity(const Eigen::Ref<const Eigen::MatrixXd>& X);

// S with its off-diagonal entries scaled by (1 − λ): the correlations shrunk toward 0,
// every variance kept.
Eigen::MatrixXd shrink_correlations(const Eigen::MatrixXd& S, double lambda);

// Multiple correlation coefficient r = √(1 − SS_res / SS_tot) of a least-squares fit
// (001 eq. 14 for one regressor); 0 when SS_tot is 0.
double multiple_correlation(double ss_total, double ss_residual);

// N×2 intensity gate of a fitted model: each pixel's response range [p_lo, p_hi]
// (ranges columns 2–3, ordered) widened by margin_sd residual standard deviations √R_ii.
Eigen::MatrixXd response_gate(const LinearModel& m, double margin_sd);

struct Prediction {
  Force3 f = Force3::Zero();               // [N]
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();  // [N²]
  // Mahalanobis residual per degree of freedom, rᵀR⁻¹r / (N − 3) with r = p − a − B f:
  // about 1 for a frame like the calibration frames, much larger for one that is not
  // (finger off, misregistered, outside the calibrated range).
  double quality = 0;
  // False when too few pixels were inside their gate: f, cov are NaN, quality +inf.
  bool usable = true;
  int gated = 0;  // pixels weighted out of this frame
};

// Precomputes what prediction needs from a model. predict() does not allocate. A model
// with theta predicts by Levenberg–Marquardt on the quadratic response (poly_model.h);
// with gate, pixels outside their bounds are weighted out of the frame (imputed with the
// model's value, zero residual) and a frame with too few usable pixels is flagged.
class Predictor {
 public:
  explicit Predictor(const LinearModel& m);
  const LinearModel& model() const { return m_; }
  Prediction predict(const Eigen::Ref<const Eigen::VectorXd>& p) const;

 private:
  Prediction predict_poly(const Eigen::Ref<const Eigen::VectorXd>& p, Prediction out) const;
  void finish(Prediction& out) const;

  const LinearModel& m_;
  Eigen::MatrixXd whiten_;  // L⁻¹ with R = L Lᵀ
  std::vector<uint8_t> info_;  // N: 1 for a pixel that carries weight (C column or theta row)
  int informative_ = 0;
  bool poly_ = false;
  // Quadratic response, with W = Σ⁻¹ (the shrunk residual covariance):
  Eigen::MatrixXd tw_;      // 10×N: Θᵀ W
  Eigen::MatrixXd g_, h_;   // kPolyTerms²: Θᵀ W Θ and Θᵀ W R W Θ (sandwich covariance)
  mutable Eigen::VectorXd r_, z_;
  mutable std::vector<int> gated_;
};

}  // namespace nf
