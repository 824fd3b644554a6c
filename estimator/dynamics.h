#pragma once
// Coloration dynamics (001 §VIII): the tissue the camera sees follows the force through a
// first-order lag,
//
//   τ ds/dt = f − s,                                           (001 §VIII, τ ≈ 0.2 s)
//
// so a model fitted against the measured force f mixes the response with the lag, and an
// image taken during or just after a force change shows s, not f. This file holds the
// pure pieces that undo it:
//   lag_first_order      s from a sampled f (the regression target of a lag-aware fit);
//   estimate_tau         τ by minimising a fit score over a grid of τ (parabolic refine);
//   random_walk_intensity  how fast the force wanders, the Kalman model's process noise;
//   LagCompensator       causal (live) inversion of the lag on a stream of predictions;
//   smooth_lag           the same model run forward and backward (RTS) for offline use.
//
// The inversion model, per axis, between frames t and t+1 (h seconds apart, α = e^(−h/τ)):
//   f₊ = f + w,            w ~ N(0, q h)      force: a random walk (steps and ramps)
//   s₊ = α s + (1 − α) f₊                     exact lag for force held over the interval
//   z  = s + v,            v ~ N(0, r)        the image prediction estimates s
// Its Kalman filter is f ≈ s + τ ds/dt with the smoothing chosen by q against r; the
// posterior variance of f is the compensated prediction's variance.
#include <functional>
#include <vector>

#include <Eigen/Core>

#include "common/force.h"

namespace nf {

// s(t) for input x sampled at strictly increasing times t_s [s] (x: k×m, one column per
// signal), x linear between samples and s(t₀) = x(t₀). Exact for piecewise-linear x.
// τ = 0 returns x. Throws nf::Error for mismatched sizes, τ < 0 or non-increasing times.
Eigen::MatrixXd lag_first_order(const std::vector<double>& t_s,
                                const Eigen::Ref<const Eigen::MatrixXd>& x, double tau_s);

// The force the tissue shows at t_query: x (sampled at t_s) through the lag τ, then
// interpolated (lag_first_order, interpolate_rows). The regression target of every lag fit.
Eigen::MatrixXd lagged_at(const std::vector<double>& t_s, const Eigen::Ref<const Eigen::MatrixXd>& x, double tau_s,
                          const std::vector<double>& t_query);

// Y (k×m, sampled at increasing t_s) linearly interpolated at t_query (clamped at the
// ends). Returns t_query.size()×m.
Eigen::MatrixXd interpolate_rows(const std::vector<double>& t_s,
                                 const Eigen::Ref<const Eigen::MatrixXd>& Y,
                                 const std::vector<double>& t_query);

struct TauEstimate {
  double tau_s = 0;            // the minimiser [s]
  std::vector<double> grid;    // τ values tried [s]
  std::vector<double> score;   // score at each
};

// Evaluates score(τ) on an increasing grid, then refines by the vertex of the parabola
// through the best grid point and its neighbours (kept inside them). Throws nf::Error
// for a grid of fewer than 3 points or a non-finite score.
TauEstimate estimate_tau(const std::vector<double>& grid, const std::function<double(double)>& score);

// Per-axis random-walk intensity q [N²/s] of force F (k×3) sampled at times t_s:
// Σ (Δf)² / (t_end − t_0). A step process with steps δ every T seconds gives δ²/T.
Eigen::Vector3d random_walk_intensity(const std::vector<double>& t_s,
                                      const Eigen::Ref<const Eigen::MatrixXd>& F);

struct LagSettings {
  double tau_s = 0;                                   // coloration lag [s]
  Eigen::Vector3d q_n2_per_s = Eigen::Vector3d::Ones();  // force random-walk intensity [N²/s]
  // Frames further apart than this start a new stream. 2 s is 8τ at τ = 0.25 s: past it
  // α < 4·10⁻⁴ and a frame carries nothing of the one before. Hold-end sequences (one
  // frame per setpoint, ~0.5 s apart) are inside it and compensated too.
  double max_gap_s = 2.0;
};

// Causal lag inversion for the live path: update() does not allocate.
class LagCompensator {
 public:
  explicit LagCompensator(const LagSettings& s);
  void reset() { started_ = false; }
  // A new random-walk intensity from here on (the filter's state is kept).
  void set_intensity(const Eigen::Vector3d& q_n2_per_s);
  const LagSettings& settings() const { return s_; }
  // z: the model's (tissue-state) prediction at time t_s with per-axis variance z_var [N²].
  // Writes the compensated force and its per-axis variance. The first frame of a stream
  // (or after a gap > max_gap_s) passes through with f = z.
  void update(double t_s, const Force3& z, const Eigen::Vector3d& z_var, Force3& f,
              Eigen::Vector3d& f_var);

 private:
  LagSettings s_;
  bool started_ = false;
  double t_last_ = 0;
  Eigen::Matrix<double, 2, 3> x_;   // per axis: [f, s]
  Eigen::Matrix<double, 3, 3> P_;   // per axis: P00, P01, P11
};

// The sliding window and refit schedule the adaptive filters share (AdaptiveLagCompensator
// here, AdaptiveMultiLagFilter in pixel_lag.h): the last `window` (time, sample) pairs, and a
// refit due every `refit_every` of them once that many are held. Slots are allocated once
// (`blank` gives their shape), so push() copies into them and does not allocate.
template <class Sample>
class RefitWindow {
 public:
  RefitWindow(int window, int refit_every, const Sample& blank)
      : window_(window), refit_every_(refit_every), t_(static_cast<size_t>(window > 0 ? window : 0), 0.0),
        s_(static_cast<size_t>(window > 0 ? window : 0), blank) {}
  // Empties the window (a new stream).
  void clear() { head_ = count_ = since_refit_ = 0; }
  // The time of the newest sample; only meaningful when count() > 0.
  double last_t() const { return t_[static_cast<size_t>((head_ + window_ - 1) % window_)]; }
  int count() const { return count_; }
  // Adds a sample; returns true when a refit is due now.
  bool push(double t, const Sample& s) {
    t_[static_cast<size_t>(head_)] = t;
    s_[static_cast<size_t>(head_)] = s;
    head_ = (head_ + 1) % window_;
    count_ = count_ + 1 < window_ ? count_ + 1 : window_;
    if (++since_refit_ >= refit_every_ && count_ >= refit_every_) {
      since_refit_ = 0;
      return true;
    }
    return false;
  }
  // Calls fn(t, sample) for the samples held, oldest first.
  template <class Fn>
  void each(Fn&& fn) const {
    const int first = (head_ + window_ - count_) % window_;
    for (int i = 0; i < count_; ++i) {
      const size_t j = static_cast<size_t>((first + i) % window_);
      fn(t_[j], s_[j]);
    }
  }

 private:
  int window_, refit_every_;
  std::vector<double> t_;
  std::vector<Sample> s_;
  int head_ = 0, count_ = 0, since_refit_ = 0;
};

// The live path's compensation: LagCompensator with its random-walk intensity re-fitted
// (fit_lag_noise) to the last `window` predictions every `refit_every` of them, so it
// follows how fast this session's force actually changes rather than the calibration
// trajectory's. Until the first refit it uses the settings' q. update() allocates only
// in a refit (every refit_every frames: ~1–2 ms at window 300).
class AdaptiveLagCompensator {
 public:
  explicit AdaptiveLagCompensator(const LagSettings& s, int window = 300, int refit_every = 150);
  void reset();
  void update(double t_s, const Force3& z, const Eigen::Vector3d& z_var, Force3& f, Eigen::Vector3d& f_var);
  const Eigen::Vector3d& intensity() const { return kf_.settings().q_n2_per_s; }
  int refits() const { return refits_; }

 private:
  struct Sample {
    Force3 z;
    Eigen::Vector3d v;
  };
  void refit();
  LagCompensator kf_;
  RefitWindow<Sample> window_;
  int refits_ = 0;
};

// Offline: forward filter and Rauch–Tung–Striebel smoother per stream segment (split at
// gaps > max_gap_s). Z, Zvar: k×3 predictions and their variances at times t_s. Returns
// F (k×3) and Fvar (k×3). τ = 0 returns Z, Zvar unchanged.
void smooth_lag(const std::vector<double>& t_s, const Eigen::Ref<const Eigen::MatrixXd>& Z,
                const Eigen::Ref<const Eigen::MatrixXd>& Zvar, const LagSettings& s,
                Eigen::MatrixXd& F, Eigen::MatrixXd& Fvar);

// The force random-walk intensity q per axis fitted to the predictions themselves, by
// maximum likelihood of the Kalman innovations (no measured force needed), with r the
// predictions' own variance Zvar. The calibration trajectory's q does not transfer to
// other trajectories (a 0.75 N serpentine grid against random points: ~30× in step
// variance). r is not fitted with it: on hold-end sequences (frames ~2τ apart, nearly
// independent) measurement noise and force steps are not separately identifiable and the
// likelihood drives r to 0.
struct LagNoise {
  Eigen::Vector3d q_n2_per_s = Eigen::Vector3d::Ones();  // force random-walk intensity [N²/s]
  Eigen::Vector3d nll = Eigen::Vector3d::Zero();         // −2 log-likelihood at the optimum
  int innovations = 0;                                   // terms in the likelihood (per axis)
};

// Grid search in log₁₀ q ∈ [−2, 3] (q in N²/s, steps of 1/6), then 9 steps of 1/24 around
// the best. Non-finite rows of Z or Zvar are no measurement. Segments split at gaps >
// s.max_gap_s. With fewer than 8 innovations the axis keeps s.q_n2_per_s. Throws
// nf::Error for mismatched sizes, non-increasing times or τ <= 0.
LagNoise fit_lag_noise(const std::vector<double>& t_s, const Eigen::Ref<const Eigen::MatrixXd>& Z,
                       const Eigen::Ref<const Eigen::MatrixXd>& Zvar, const LagSettings& s);

// True when the times form a stream the compensation can use: a median spacing
// <= max_gap_s.
bool is_stream(const std::vector<double>& t_s, double max_gap_s);

}  // namespace nf
