#pragma once
// Model selection by k-fold cross-validation on the calibration set only (issue 3):
// the held-out validation session is never looked at.
//
// Folds are contiguous blocks of samples, not interleaved: neighbouring frames of a
// serpentine grid share pose, lighting and lag, and an interleaved split would let the
// fit see the frames it is scored on.
#include <functional>
#include <vector>

#include <Eigen/Core>

#include "estimator/linear_model.h"

namespace nf {

// fit(P_train, F_train) returns a predictor of F from P rows: given P_test (m×N) it
// returns m×3 force. cv_rms returns the per-axis RMS over all held-out samples [N].
using FitAndPredict = std::function<Eigen::MatrixXd(const Eigen::MatrixXd& P_train,
                                                    const Eigen::MatrixXd& F_train,
                                                    const Eigen::MatrixXd& P_test)>;
Eigen::Vector3d cv_rms(const Eigen::Ref<const Eigen::MatrixXd>& P,
                       const Eigen::Ref<const Eigen::MatrixXd>& F, int folds,
                       const FitAndPredict& fit);

// The linear model's fit-and-predict for cv_rms.
FitAndPredict linear_fit_and_predict(int rows, int cols, const FitOptions& options);

// Fits a model (linear or quadratic, with any options) to P (k×N), F (k×3).
using FitModel = std::function<LinearModel(const Eigen::MatrixXd& P, const Eigen::MatrixXd& F)>;

// Out-of-fold predictions: each fold predicted by Predictor on the model fitted to the
// other folds. block = 0: folds are contiguous (as cv_rms); block > 0: runs of `block`
// consecutive samples dealt round-robin to the folds, so every fold spans the force
// range (a contiguous fold of a serpentine grid is a force region the others never
// saw, and its errors are extrapolation errors, not the prediction's). Rows of a frame
// the predictor flagged are NaN.
struct CvPredictions {
  Eigen::MatrixXd F;                 // k×3 [N]
  std::vector<Eigen::Matrix3d> cov;  // k predicted covariances [N²] (with the model's cov_scale)
};
CvPredictions cv_predict(const Eigen::Ref<const Eigen::MatrixXd>& P, const Eigen::Ref<const Eigen::MatrixXd>& F,
                         int folds, const FitModel& fit, int block = 0);

// How often errors fall inside the predicted uncertainty. Per axis: |e| <= kσ; 3-D: the
// Mahalanobis distance eᵀ C⁻¹ e within the χ²₃ quantiles of 68.27 % and 95.45 % (3.527,
// 8.025), the ellipsoids a calibrated Gaussian error falls in as often as a 1-D error
// falls within ±1σ, ±2σ. Rows with a non-finite error or covariance are skipped.
struct Coverage {
  size_t n = 0;
  Eigen::Vector3d within_1sigma = Eigen::Vector3d::Zero(), within_2sigma = Eigen::Vector3d::Zero();
  double ellipsoid_1sigma = 0, ellipsoid_2sigma = 0;
};
inline constexpr double kChi2_3_68 = 3.5267, kChi2_3_95 = 8.0249;
Coverage coverage(const Eigen::Ref<const Eigen::MatrixXd>& err, const std::vector<Eigen::Matrix3d>& cov);

// Calibrated uncertainty: per axis, the factor s on the predicted σ that puts `fraction`
// of the errors inside ±sσ, i.e. the `fraction` quantile of |e| / σ (0.6827 targets the
// 1σ coverage of a Gaussian). err: k×3, sd: k×3; non-finite rows are skipped. Returns
// ones when fewer than 10 rows are usable.
Eigen::Vector3d coverage_scale(const Eigen::Ref<const Eigen::MatrixXd>& err, const Eigen::Ref<const Eigen::MatrixXd>& sd,
                               double fraction = 0.6827);

struct ShrinkageChoice {
  double lambda = 0;            // the chosen λ
  std::vector<double> grid;     // λ tried
  std::vector<double> cv_rms;   // total CV RMS (√ of the mean over axes of the squared RMS)
};

// λ minimising the k-fold CV prediction RMS of fit_linear with a shrunk Σ over `grid`
// (each in [0, 1]). Throws nf::Error for an empty grid or fewer than 2 folds.
ShrinkageChoice choose_shrinkage_cv(const Eigen::Ref<const Eigen::MatrixXd>& P,
                                    const Eigen::Ref<const Eigen::MatrixXd>& F, int rows, int cols,
                                    FitOptions options, const std::vector<double>& grid, int folds = 5);

// How many distinct forces the rows of F (k×3 [N]) hold: a row farther than `tolerance_n`
// (Euclidean) from every level found so far opens a new level. A calibration grid's
// hold-end frames count one level per setpoint; a stream counts its path in steps of
// `tolerance_n`. Counting stops at `cap` (0: no cap). Non-finite rows are skipped.
int count_force_levels(const Eigen::Ref<const Eigen::MatrixXd>& F, double tolerance_n, int cap = 0);

}  // namespace nf
