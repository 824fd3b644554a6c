#pragma once
// Coloration dynamics per pixel (issue 17; 001 §VIII): "time constants ... 0.1–0.4 s,
// depending on which part of the fingernail is observed". Each pixel sees the force through
// its own first-order lag,
//
//   τ_j ds_j/dt = f − s_j,      p_j = g_j(s_j) + noise,
//
// so one τ per subject (estimator/dynamics.h) mixes fast and slow regions: during a force
// change the fast pixels tell the present and the slow ones the past. This file holds the
// two pure pieces that use it:
//
//   fit_pixel_lags   each pixel's τ from the session's force history (the 500 Hz stream
//                    every session carries, so it works with one frame per hold): the
//                    residual of the pixel's response fitted against the force lagged by
//                    each τ of a grid; then the pixels grouped into K lag clusters, K and
//                    the cluster τs chosen by their residual on frames the fit did not see
//                    (alternate runs of frames), never by a threshold on the residual;
//   MultiLagFilter   the state estimator over the frame sequence: per axis the state
//                    [f, s_1 … s_K]; each cluster's image estimate z_c measures s_c. Causal
//                    (live) by update(); smooth_multi_lag runs the same model forward and
//                    backward (RTS) for offline use. A single frame, or the first of a
//                    stream, is taken at steady state (s_c = f): the weighted mean of the z_c.
//
// The model between frames t and t+1 (h seconds apart, α_c = e^(−h/τ_c); τ_c = 0: α_c = 0),
// per axis:
//   f₊   = f + w,                      w ~ N(0, q h)     force: a random walk
//   s_c₊ = α_c s_c + (1 − α_c) f₊                       exact for the force held over h
//   z_c  = s_c + v_c,                  v_c ~ N(0, r_c)   cluster c's image estimate
// With K = 1 it is LagCompensator's model (dynamics.h).
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "estimator/dynamics.h"

namespace nf {

inline constexpr int kMaxLagClusters = 4;

struct PixelLagSettings {
  // τ values tried per pixel [s]; 0 is "no lag".
  std::vector<double> tau_grid = {0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7, 1.0};
  int max_clusters = kMaxLagClusters;  // 1..kMaxLagClusters
  // A cluster needs this many pixels; below it its pixels join the nearest kept cluster
  // (a cluster's image estimate needs a few pixels per force axis).
  int min_cluster_pixels = 12;
  // Runs of this many consecutive frames alternate between the two halves of the
  // held-out split (runs, so each half sees whole force changes).
  int split_run = 10;
};

struct PixelLags {
  std::vector<double> tau_s;    // K cluster time constants, increasing [s]
  Eigen::VectorXi cluster;      // N: each pixel's cluster, 0..K−1
  Eigen::VectorXd pixel_tau_s;  // N: each pixel's own best τ on the whole session [s]
  Eigen::MatrixXd sse;          // N×G: each pixel's residual sum of squares per grid τ
  // Held-out residual (summed over pixels) of the chosen clustering and of the best
  // single τ: how much the clusters earn on frames their fit did not see.
  double heldout_sse = 0, heldout_sse_single = 0;
  // The same residual with no lag (the grid's τ = 0; NaN when the grid has none): whether
  // the tissue's dynamics show at all, on frames the fit did not see.
  double heldout_sse_no_lag = 0;
};

// P: k×N registered intensities at frame times frame_t_s [s]; force_t_s (strictly
// increasing) and force (m×3 [N]): the session's force history, on the same time base.
// Each pixel's response is fitted as p = a + b·s + c·s_z² (the square: saturation in the
// normal force). Throws nf::Error for mismatched sizes, fewer than 12 frames, or a grid
// not starting at a τ >= 0 and increasing.
PixelLags fit_pixel_lags(const Eigen::Ref<const Eigen::MatrixXd>& P, const std::vector<double>& frame_t_s,
                         const std::vector<double>& force_t_s, const Eigen::Ref<const Eigen::MatrixXd>& force,
                         const PixelLagSettings& s = {});

struct MultiLagSettings {
  std::vector<double> tau_s;                              // K cluster time constants [s]
  Eigen::Vector3d q_n2_per_s = Eigen::Vector3d::Ones();   // force random-walk intensity [N²/s]
  double max_gap_s = 2.0;                                 // a longer gap starts a new stream
};

// Causal state estimator over one stream; update() does not allocate.
class MultiLagFilter {
 public:
  explicit MultiLagFilter(const MultiLagSettings& s);  // throws nf::Error for K outside 1..4
  void reset() { started_ = false, nll_.setZero(), n_innov_.setZero(); }
  // A new random-walk intensity from here on (the state is kept).
  void set_intensity(const Eigen::Vector3d& q_n2_per_s) { s_.q_n2_per_s = q_n2_per_s; }
  const MultiLagSettings& settings() const { return s_; }
  int clusters() const { return k_; }
  // z: K×3 cluster estimates at time t_s [s], z_var: K×3 their variances [N²] (a
  // non-finite or infinite entry: no measurement from that cluster on that axis). Writes
  // the force and its per-axis variance.
  void update(double t_s, const Eigen::Ref<const Eigen::MatrixXd>& z, const Eigen::Ref<const Eigen::MatrixXd>& z_var,
              Eigen::Vector3d& f, Eigen::Vector3d& f_var);
  // −2 log-likelihood of the innovations since construction or reset() (a stream's first
  // frame is not scored), per axis, and the number of terms.
  const Eigen::Vector3d& nll() const { return nll_; }
  const Eigen::Vector3i& innovations() const { return n_innov_; }

 private:
  using State = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxLagClusters + 1, 1>;
  using Cov = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxLagClusters + 1, kMaxLagClusters + 1>;
  friend void smooth_multi_lag(const std::vector<double>&, const std::vector<Eigen::MatrixXd>&,
                               const std::vector<Eigen::MatrixXd>&, const MultiLagSettings&, Eigen::MatrixXd&,
                               Eigen::MatrixXd&);
  // The transition over h for axis a: x₊ = A x + noise of covariance Q.
  void transition(double h, int axis, Cov& A, Cov& Q) const;
  void start(const Eigen::Ref<const Eigen::MatrixXd>& z, const Eigen::Ref<const Eigen::MatrixXd>& z_var);
  void measure(const Eigen::Ref<const Eigen::MatrixXd>& z, const Eigen::Ref<const Eigen::MatrixXd>& z_var,
               bool score);

  MultiLagSettings s_;
  Eigen::Vector3d nll_ = Eigen::Vector3d::Zero();
  Eigen::Vector3i n_innov_ = Eigen::Vector3i::Zero();
  int k_;
  bool started_ = false;
  double t_last_ = 0;
  State x_[3];
  Cov P_[3];
};

// The live path's filter: MultiLagFilter with its random-walk intensity refitted
// (fit_multi_lag_noise) to the last `window` frames' estimates every `refit_every` frames, as
// AdaptiveLagCompensator (dynamics.h) does for one lag: the calibration trajectory's q does
// not transfer to a grasp. update() allocates only in a refit.
class AdaptiveMultiLagFilter {
 public:
  explicit AdaptiveMultiLagFilter(const MultiLagSettings& s, int window = 300, int refit_every = 150);
  void reset();
  void update(double t_s, const Eigen::Ref<const Eigen::MatrixXd>& z, const Eigen::Ref<const Eigen::MatrixXd>& z_var,
              Eigen::Vector3d& f, Eigen::Vector3d& f_var);
  const Eigen::Vector3d& intensity() const { return kf_.settings().q_n2_per_s; }
  int refits() const { return refits_; }

 private:
  struct Sample {
    Eigen::MatrixXd z, v;  // K×3
  };
  void refit();
  MultiLagFilter kf_;
  RefitWindow<Sample> window_;
  Sample next_;  // the sample being pushed (its storage reused)
  int refits_ = 0;
};

// Offline: forward filter and RTS smoother per stream segment (split at gaps >
// max_gap_s). z[i], z_var[i]: frame i's K×3 cluster estimates and variances at t_s[i]
// (increasing). Returns F (k×3) and Fvar (k×3).
void smooth_multi_lag(const std::vector<double>& t_s, const std::vector<Eigen::MatrixXd>& z,
                      const std::vector<Eigen::MatrixXd>& z_var, const MultiLagSettings& s, Eigen::MatrixXd& F,
                      Eigen::MatrixXd& Fvar);

// The force random-walk intensity q per axis by maximum likelihood of the filter's
// innovations on the estimates themselves (no measured force), as fit_lag_noise
// (dynamics.h) does for one lag: log₁₀ q on [−2, 3] in steps of 1/6, then 9 steps of 1/24
// around each axis's best. An axis with fewer than 8 innovations keeps s.q_n2_per_s.
Eigen::Vector3d fit_multi_lag_noise(const std::vector<double>& t_s, const std::vector<Eigen::MatrixXd>& z,
                                    const std::vector<Eigen::MatrixXd>& z_var, const MultiLagSettings& s);

}  // namespace nf
