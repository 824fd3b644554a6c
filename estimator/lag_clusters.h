#pragma once
// The per-pixel-lag force model (method `dyn`, issue 17): the pixels grouped by their own
// coloration lag (estimator/pixel_lag.h), each group a 002 linear model fitted against the
// force lagged by the group's τ, and at prediction the multi-lag state estimator over the
// frame sequence (causal live, smoother offline; a single frame at steady state).
#include <functional>
#include <vector>

#include <Eigen/Core>

#include "estimator/linear_model.h"
#include "estimator/model_selection.h"
#include "estimator/pixel_lag.h"

namespace nf {

struct LagClusterModel {
  std::vector<double> tau_s;               // K cluster lags, increasing [s]
  std::vector<std::vector<int>> pixels;    // per cluster: its pixel indices into the N-vector
  std::vector<LinearModel> models;         // per cluster: 1×n_c linear model of its pixels
  Eigen::Vector3d q_n2_per_s = Eigen::Vector3d::Ones();  // calibration's force random walk
  // Per-axis factor on the σ of the estimator's force (5-fold CV on the calibration set).
  Eigen::Vector3d cov_scale = Eigen::Vector3d::Ones();
  double max_gap_s = 2.0;
  bool empty() const { return models.empty(); }
  int clusters() const { return int(models.size()); }
  MultiLagSettings filter_settings(const Eigen::Vector3d& q) const { return {tau_s, q, max_gap_s}; }
};

// The columns `cols` of P (a lag cluster's pixels of every frame).
Eigen::MatrixXd columns(const Eigen::Ref<const Eigen::MatrixXd>& P, const std::vector<int>& cols);

// How well the force the tissue shows explains the images: the in-sample prediction error of
// a linear model of P fitted against `target` (k×3, the force lagged by a candidate τ), each
// axis relative to the target's variance (so a smoother target is not rewarded for being
// smaller), summed over the axes. The score a lag τ is chosen by, for the whole frame (method
// `lag`) and for each lag cluster.
double lag_fit_score(const Eigen::Ref<const Eigen::MatrixXd>& P, const Eigen::MatrixXd& target, int rows, int cols,
                     const FitOptions& options);

// P: k×N registered frames at frame_t_s [s]; the force history force_t_s, force (m×3) on
// the same time base. rows, cols: the registered resolution (N = rows·cols). The clusters
// come from fit_pixel_lags; each cluster's τ is then refined by lag_fit_score over `tau_grid`
// (estimate_tau), so one cluster is exactly the whole-frame lag model. fitter(n) fits a
// cluster of n pixels (linear, or the quadratic response for `dyn-poly`). lags_out, when
// given, gets the per-pixel lag fit. Throws nf::Error as fit_pixel_lags and fit_linear do.
LagClusterModel fit_lag_clusters(const Eigen::Ref<const Eigen::MatrixXd>& P, const std::vector<double>& frame_t_s,
                                 const std::vector<double>& force_t_s, const Eigen::Ref<const Eigen::MatrixXd>& force,
                                 int rows, int cols, const FitOptions& options, const std::vector<double>& tau_grid,
                                 const std::function<FitModel(int)>& fitter, PixelLags* lags_out = nullptr);

// The clusters' image estimates of one frame: z (K×3, each cluster's estimate of its own
// lagged force) and z_var (K×3, variances; +inf where the cluster's predictor flagged the
// frame). Holds a Predictor per cluster; estimate() does not allocate after the first call.
class LagClusterPredictor {
 public:
  explicit LagClusterPredictor(const LagClusterModel& m);
  void estimate(const Eigen::Ref<const Eigen::VectorXd>& p, Eigen::MatrixXd& z, Eigen::MatrixXd& z_var) const;

 private:
  const LagClusterModel& m_;
  std::vector<Predictor> pred_;
  mutable std::vector<Eigen::VectorXd> sub_;
  int max_pixel_ = -1;  // the largest pixel index of any cluster (checked once per frame)
};

}  // namespace nf
