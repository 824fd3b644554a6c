#include "estimator/lag_clusters.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "common/error.h"
#include "estimator/dynamics.h"

namespace nf {

Eigen::MatrixXd columns(const Eigen::Ref<const Eigen::MatrixXd>& P, const std::vector<int>& cols) {
  Eigen::MatrixXd out(P.rows(), Eigen::Index(cols.size()));
  for (size_t j = 0; j < cols.size(); ++j) out.col(Eigen::Index(j)) = P.col(cols[j]);
  return out;
}

double lag_fit_score(const Eigen::Ref<const Eigen::MatrixXd>& P, const Eigen::MatrixXd& target, int rows, int cols,
                     const FitOptions& options) {
  const LinearModel m = fit_linear(P, target, rows, cols, options);
  const Eigen::MatrixXd pred = (P.rowwise() - m.a.transpose()) * m.C.transpose();
  const Eigen::MatrixXd c = target.rowwise() - target.colwise().mean();
  return ((pred - target).colwise().squaredNorm().array() / c.colwise().squaredNorm().array()).sum();
}

LagClusterModel fit_lag_clusters(const Eigen::Ref<const Eigen::MatrixXd>& P, const std::vector<double>& frame_t_s,
                                 const std::vector<double>& force_t_s, const Eigen::Ref<const Eigen::MatrixXd>& force,
                                 int rows, int cols, const FitOptions& options, const std::vector<double>& tau_grid,
                                 const std::function<FitModel(int)>& fitter, PixelLags* lags_out) {
  if (P.cols() != Eigen::Index(rows) * cols)
    throw Error("fit_lag_clusters: " + std::to_string(P.cols()) + " pixels for a " + std::to_string(rows) + "×" +
                std::to_string(cols) + " resolution");
  PixelLags pl = fit_pixel_lags(P, frame_t_s, force_t_s, force);
  std::vector<double> tau = pl.tau_s;
  std::vector<std::vector<int>> members(tau.size());
  for (Eigen::Index j = 0; j < P.cols(); ++j) members[size_t(pl.cluster(j))].push_back(int(j));
  // A cluster whose pixels cannot determine all three axes (its BᵀΣ⁻¹B singular: e.g. a few
  // lunula pixels that do not respond) joins the cluster of the nearest τ, and the fit is
  // tried again; one cluster of every pixel is the plain lag model, which must fit.
  LagClusterModel m;
  while (true) {
    m.models.clear();
    size_t failed = tau.size();
    std::string why;
    for (size_t c = 0; c < tau.size() && failed == tau.size(); ++c) {
      const Eigen::MatrixXd Pc = columns(P, members[c]);
      const int n = int(members[c].size());
      auto lagged = [&](double t) { return lagged_at(force_t_s, force, t, frame_t_s); };
      try {
        const double refined =
            estimate_tau(tau_grid, [&](double t) { return lag_fit_score(Pc, lagged(t), 1, n, options); }).tau_s;
        tau[c] = refined;
        m.models.push_back(fitter(n)(Pc, lagged(refined)));
      } catch (const Error& e) {
        failed = c, why = e.what();
      }
    }
    if (failed == tau.size()) break;
    if (tau.size() == 1) throw Error("fit_lag_clusters: " + why);
    const size_t into = failed == 0 ? 1 : (failed + 1 < tau.size() && tau[failed + 1] - tau[failed] < tau[failed] - tau[failed - 1])
                                               ? failed + 1
                                               : failed - 1;
    members[into].insert(members[into].end(), members[failed].begin(), members[failed].end());
    std::sort(members[into].begin(), members[into].end());
    members.erase(members.begin() + long(failed));
    tau.erase(tau.begin() + long(failed));
  }
  // Refined τs keep their order in practice; sort clusters by τ all the same.
  std::vector<size_t> order(tau.size());
  for (size_t c = 0; c < order.size(); ++c) order[c] = c;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return tau[a] < tau[b]; });
  std::vector<LinearModel> models;
  for (size_t c : order) m.tau_s.push_back(tau[c]), m.pixels.push_back(members[c]), models.push_back(std::move(m.models[c]));
  m.models = std::move(models);
  if (lags_out) *lags_out = std::move(pl);
  // The calibration trajectory's force random walk at the camera rate (the live filter's
  // starting q; offline and live refit it to the predictions themselves).
  std::vector<double> grid;
  for (double t = force_t_s.front(); t <= force_t_s.back(); t += 1.0 / 30) grid.push_back(t);
  m.q_n2_per_s = random_walk_intensity(grid, interpolate_rows(force_t_s, force, grid)).cwiseMax(1e-6);
  return m;
}

LagClusterPredictor::LagClusterPredictor(const LagClusterModel& m) : m_(m) {
  if (m.models.size() != m.pixels.size() || m.models.size() != m.tau_s.size() || m.models.empty())
    throw Error("lag cluster model: " + std::to_string(m.models.size()) + " models, " +
                std::to_string(m.pixels.size()) + " pixel sets, " + std::to_string(m.tau_s.size()) + " lags");
  pred_.reserve(m.models.size());
  for (size_t c = 0; c < m.models.size(); ++c) {
    if (m.models[c].pixels() != int(m.pixels[c].size()))
      throw Error("lag cluster " + std::to_string(c) + ": model of " + std::to_string(m.models[c].pixels()) +
                  " pixels for " + std::to_string(m.pixels[c].size()));
    pred_.emplace_back(m.models[c]);
    sub_.emplace_back(Eigen::Index(m.pixels[c].size()));
    for (int px : m.pixels[c]) {
      if (px < 0) throw Error("lag cluster " + std::to_string(c) + ": a negative pixel index");
      max_pixel_ = std::max(max_pixel_, px);
    }
  }
}

void LagClusterPredictor::estimate(const Eigen::Ref<const Eigen::VectorXd>& p, Eigen::MatrixXd& z,
                                   Eigen::MatrixXd& z_var) const {
  if (max_pixel_ >= p.size()) throw Error("lag cluster: pixel index outside the frame");
  const Eigen::Index K = Eigen::Index(pred_.size());
  if (z.rows() != K || z.cols() != 3) z.resize(K, 3);
  if (z_var.rows() != K || z_var.cols() != 3) z_var.resize(K, 3);
  for (size_t c = 0; c < pred_.size(); ++c) {
    const std::vector<int>& px = m_.pixels[c];
    for (size_t j = 0; j < px.size(); ++j) sub_[c](Eigen::Index(j)) = p(px[j]);
    const Prediction r = pred_[c].predict(sub_[c]);
    if (!r.usable || !r.f.allFinite()) {
      z.row(Eigen::Index(c)).setZero();
      z_var.row(Eigen::Index(c)).setConstant(INFINITY);
      continue;
    }
    z.row(Eigen::Index(c)) = r.f.transpose();
    z_var.row(Eigen::Index(c)) = r.cov.diagonal().transpose();
  }
}

}  // namespace nf
