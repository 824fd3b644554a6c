#pragma once
// Polynomial per-pixel response model (issue 3: a nonlinear model with an iterative
// estimator). Each pixel's intensity is a full quadratic in the force plus the shear cubes,
//
//   p_i = θ_iᵀ φ(f),  φ(f) = [1, fx, fy, fz, fx², fy², fz², fx fy, fx fz, fy fz,
//                             fx³/25, fy³/25]ᵀ
//
// The cubes give the odd curvature a quadratic cannot: a shear pattern compresses toward
// both ends of ±5 N alike (tanh-like, 000 §IV), which a quadratic can only fit as a line.
// (An fz³ term was tried too, on the development subject P01: shear the same, fz 0.26 →
// 0.31 N hold-end, so it is not in the basis.)
// fitted by OLS over every calibration sample (the curvature absorbs the onset and
// saturation ends of the sigmoidal response, 001 §IV). Prediction is the nonlinear GLS
// problem
//
//   f̂ = argmin (p − Θ φ(f))ᵀ W (p − Θ φ(f)),   W = Σ⁻¹ (shrunk residual covariance)
//
// solved by Levenberg–Marquardt from the linear estimate C (p − a). With Θᵀ W and
// G = Θᵀ W Θ precomputed, an iteration costs O(12²) and a frame O(12 N), like the linear
// predictor: Jᵀ W r = Jφᵀ (Θᵀ W p − G φ), Jᵀ W J = Jφᵀ G Jφ with Jφ = ∂φ/∂f (12×3).
// The estimate's covariance is the sandwich (JᵀWJ)⁻¹ JᵀWRWJ (JᵀWJ)⁻¹, which is
// (JᵀR⁻¹J)⁻¹ when W = R⁻¹ (the linear model's C R Cᵀ at J = B).
#include <Eigen/Core>

#include "common/force.h"
#include "estimator/linear_model.h"

namespace nf {

inline constexpr int kPolyTerms = 12;
// The pure cubes enter as f³ / kCubicScale2 [N] so their coefficients are on the scale of
// the quadratic ones over a ±5 N range (the fit is better conditioned).
inline constexpr double kCubicScale2 = 25.0;
// Files written before the cubes (format 1 models with a 10-column θ) are read as the same
// model with zero cube coefficients.
inline constexpr int kPolyTermsQuadratic = 10;
using PolyBasis = Eigen::Matrix<double, kPolyTerms, 1>;
using PolyJacobian = Eigen::Matrix<double, kPolyTerms, 3>;

PolyBasis poly_basis(const Force3& f);
PolyJacobian poly_jacobian(const Force3& f);  // ∂φ/∂f

// Fits the linear model (for the initial estimate, ranges and flat pixels: fit_linear
// with `options`), then Θ (N×12) by OLS on all samples, R from the quadratic's residuals,
// and λ (analytic, or options.shrinkage_override). options.gate fills the gate from each
// pixel's calibration intensity span widened by gate_margin_sd residual sd (the quadratic
// is not trusted outside the data it was fitted on). Throws nf::Error as fit_linear does,
// and when the forces do not determine a quadratic (fewer than 30 samples, degenerate).
LinearModel fit_poly(const Eigen::Ref<const Eigen::MatrixXd>& P, const Eigen::Ref<const Eigen::MatrixXd>& F,
                     int rows, int cols, const FitOptions& options);

}  // namespace nf
