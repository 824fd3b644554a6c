#pragma once
// The offline calibration pipeline shared by `nailforce fit / validate / predict / report`
// and the daemon's calibration run: register every frame of a session on a pool of
// threads, pair it with its force, and score predictions against the measured force.
// Fitting and prediction are the estimator's (estimator/fit.h).
#include <array>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "session/session.h"
#include "estimator/fit.h"
#include "estimator/linear_model.h"
#include "estimator/model_file.h"
#include "estimator/pairing.h"
#include "estimator/registration.h"

namespace nf::offline {

// Registers and pairs every frame. `threads` workers (>= 1) register in parallel;
// the result is identical for any thread count. Frames whose exposure window the force
// samples do not cover are dropped (counted in n_uncovered), or with keep_uncovered kept
// with covered = 0 and F = NaN (for prediction, which needs no measured force).
FrameSet register_session(const session::Session& s, const RegistrationSettings& reg,
                          const PairingSettings& pairing, const session::Progress& progress,
                          int threads, bool keep_uncovered = false);

struct Validation {
  size_t n = 0;                        // frames predicted
  size_t n_unregistered = 0, n_uncovered = 0, n_total = 0;
  std::array<double, 3> rms{}, bias{}, max_abs{};  // per axis fx, fy, fz [N]
  std::array<double, 3> within_1sigma{}, within_2sigma{};  // fraction of |error| <= kσ
  // Fraction inside the 3-D χ²₃ ellipsoids of 68.27 % / 95.45 % (estimator/model_selection.h).
  double within_ellipsoid_1sigma = 0, within_ellipsoid_2sigma = 0;
  size_t n_flagged = 0;     // frames the predictor flagged (too few pixels in range): not scored
  double mean_gated = 0;    // pixels weighted out per scored frame
  std::array<double, 3> cov_scale{1, 1, 1};  // the model's σ factor
  double median_quality = 0;
  // Lag compensation (models with a lag and sessions that are frame streams): the
  // figures above are of the compensated predictions; *_raw of the model's own.
  bool lag_compensated = false;
  std::array<double, 3> rms_raw{};
  // Frames during force changes (measured |Δf| > 0.05 N since the previous frame of a
  // stream), compensated and raw; n_ramp = 0 when the session is not a stream.
  size_t n_ramp = 0;
  std::array<double, 3> rms_ramp{}, rms_ramp_raw{};
  // Effective delay (001 Fig. 10, estimator/effective_delay.h) of `predicted` per axis
  // [ms]: the lag maximising its cross-correlation with the measured force, > 0 when the
  // prediction lags. Only for streams (frames <= 0.2 s apart: a hold-end sequence has no
  // continuous force to correlate); NaN (JSON null) otherwise or with no peak in
  // −500..1000 ms. delay_reference: "force_history" (the 500 Hz samples) or "frames"
  // (the frames' paired force, when validate got no history).
  bool stream = false;
  std::array<double, 3> delay_ms{std::numeric_limits<double>::quiet_NaN(),
                                 std::numeric_limits<double>::quiet_NaN(),
                                 std::numeric_limits<double>::quiet_NaN()};
  std::string delay_reference;
  // The correlation at each delay's peak (NaN where there is none): a prediction that
  // hardly follows the force (r ≪ 1) has a delay that means little.
  std::array<double, 3> delay_corr{std::numeric_limits<double>::quiet_NaN(),
                                   std::numeric_limits<double>::quiet_NaN(),
                                   std::numeric_limits<double>::quiet_NaN()};
  std::string path = "offline";  // "offline" (predict_all) or "live" (validate_live)
  Eigen::MatrixXd predicted_raw;        // n×3 [N]
  Eigen::MatrixXd measured, predicted;  // n×3 [N]
  Eigen::MatrixXd sigma;                // n×3 predicted standard deviation per axis [N]
  Eigen::VectorXd quality;              // n
  std::vector<size_t> frame;
  std::vector<int64_t> t_ns;

  nlohmann::json to_json() const;  // rms_fx, rms_fy, rms_fz, n, ...
};

// Offline: predict_all (the smoother for a lag model on a stream). history: the
// session's force samples, for the effective delay (null: the frames' paired force).
Validation validate(const ModelFile& model, const FrameSet& fs,
                    const std::vector<ForceSample>* history = nullptr);

// Live: the daemon's causal path (estimator/live_predictor.h) over fs's frames in time
// order, as nailforced would see them replayed: every frame fs holds passes through the
// filter, those without a measured force (covered = 0: register with keep_uncovered) too;
// the covered, predicted ones are scored like validate's.
Validation validate_live(const ModelFile& model, const FrameSet& fs,
                         const std::vector<ForceSample>* history = nullptr);

// fs without its frames that have no measured force (what validate scores).
FrameSet covered_only(const FrameSet& fs);


}  // namespace nf::offline
