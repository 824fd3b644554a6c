#pragma once
// Fitting a subject's model and predicting with it, over registered, force-paired frames:
// the named methods (002, 001, lag, cv, poly, auto) and `auto`'s model selection, the lag
// fit from the session's force history, CV calibration of σ, and the predictor with lag
// compensation on frame streams. One entry point for the CLI (`nailforce fit`) and the
// daemon's calibration run; frames are registered by the caller (daemon/offline/pipeline.h).
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "estimator/linear_model.h"
#include "estimator/model_file.h"
#include "estimator/registration.h"
#include "session/session.h"

namespace nf {

// The registered, force-paired frames of one session.
struct FrameSet {
  int rows = 0, cols = 0;
  Eigen::MatrixXd P;                 // k×N registered intensities in [0, 1]
  Eigen::MatrixXd F;                 // k×3 paired force [N]
  std::vector<size_t> frame;         // session frame index of each row
  std::vector<int64_t> t_ns;         // mid-exposure time of each row
  std::vector<uint8_t> covered;      // 1 where F holds a paired force (see keep_uncovered)
  size_t n_total = 0;                // frames in the session
  size_t n_unregistered = 0;         // registration failed
  size_t n_uncovered = 0;            // exposure window not covered by force samples
  std::vector<std::string> problems; // the first few reasons, "frame 17: ..."
};

// A named fit method: the options `nailforce fit --method NAME` stands for.
//   002         the maglev paper as written: saturation selected by intensity (§3.2),
//               Σ = cov(P) (eq. 9)
//   002-robust  002's model with saturation selected by force and a shrunk residual Σ
//               (default; docs/accuracy.md measures both)
//   lag         002-robust fitted against the force low-passed with the coloration lag τ
//               (001 §VIII), τ estimated from the calibration session by fit quality;
//               predictions on frame streams are lag-compensated (estimator/dynamics.h)
//   cv          002-robust with the shrinkage λ chosen by 5-fold CV on the calibration set
//   lag-cv      both
//   poly        quadratic + shear-cube response per pixel (estimator/poly_model.h), predicted by
//               Levenberg–Marquardt from the linear estimate, pixels gated to their
//               calibration intensity span
//   lag-poly    poly fitted against the lagged force, lag-compensated like lag
//   001-linear  001 §V: pixels whose fit on their response range has r < 0.8 get no
//               weight (001 eq. 14), GLS (001 eq. 18) on the rest
//   001-sigmoid 001-linear with each pixel's transducing range from a fitted sigmoid
//               (001 eq. 3, §IV-B) instead of 002's 4th-order polynomial
//   001-lwls    001-linear with the range from the locally weighted least-squares curve
//               (001 §IV-B; Gaussian kernel K_w = 0.75 N, estimator/response_curve.h)
//   dyn         per-pixel coloration lags (issue 17; estimator/lag_clusters.h): each pixel's
//               τ from the force history, the pixels in lag clusters, a 002-robust model
//               per cluster against its lagged force, predictions by the multi-lag state
//               estimator (smoother offline, causal live; single frames at steady state)
//   dyn-poly    dyn with the quadratic + shear-cube response per cluster
//   auto        by 5-fold CV on the calibration session only (runs of frames dealt to the
//               folds): the lag model when its lag-compensated out-of-fold predictions are
//               closer to the measured force than the plain model's; CV λ when it beats
//               the analytic one; then the linear or the polynomial response, whichever
//               has the lower CV RMS (compensated, for a lag model); a lag model becomes
//               dyn / dyn-poly when the pixels' own lags fall in more than one cluster
// Every method's covariance is calibrated: a per-axis factor on σ from 5-fold CV on the
// calibration session (LinearModel::cov_scale).
struct Method {
  std::string name;
  FitOptions options;
  bool lag = false;           // fit against the lagged force; compensate at prediction
  bool cv_shrinkage = false;  // λ by cross-validation instead of the analytic one
  bool poly = false;          // polynomial (quadratic + shear cubes) response
  bool select = false;        // auto: choose among the candidates by CV
  bool dyn = false;           // per-pixel lags and the multi-lag state estimator
  bool calibrate_cov = true;  // cov_scale by CV (5 extra fits)
};
Method parse_method(const std::string& name);  // throws nf::Error
std::vector<std::string> method_names();

struct FitReport {
  double seconds = 0;
  double tau_s = 0;        // lag methods: the estimated τ
  double shrinkage = 0;    // λ used
  std::string chosen;      // auto: the method chosen
  Eigen::Vector3d cov_scale = Eigen::Vector3d::Ones();  // factor on σ per axis
  Eigen::Vector3d cv_rms = Eigen::Vector3d::Zero();     // 5-fold CV RMS of the chosen fit [N]
};

// Fits a model to a frame set and fills provenance.
ModelFile fit(const FrameSet& fs, const RegistrationSettings& reg, const Method& method,
              const session::Session& s, FitReport* report = nullptr);

// Predicts every frame (k×3 force and per-axis variance [N²]) and, for a lag model on a
// frame stream, compensates the lag (offline smoother). Returns true when it did.
// Frames the predictor flags have NaN rows (force and variance). cov, when given, gets
// each frame's 3×3 covariance (diagonal for compensated predictions); gated, the pixels
// weighted out per frame.
bool predict_all(const ModelFile& model, const FrameSet& fs, Eigen::MatrixXd& F, Eigen::MatrixXd& Fvar,
                 Eigen::MatrixXd* F_raw = nullptr, Eigen::VectorXd* quality = nullptr,
                 std::vector<Eigen::Matrix3d>* cov = nullptr, std::vector<int>* gated = nullptr);

// Short summary of a FrameSet's losses for messages ("1000 of 1000 frames used").
std::string describe(const FrameSet& fs);

}  // namespace nf
