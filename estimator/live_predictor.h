#pragma once
// The causal per-frame force path, the one the daemon's estimator thread runs on every
// camera frame and `nailforce validate --live` replays over a session's frames in order:
//
//   register (the model's RegistrationSettings) → predict (Predictor) → for a lag model
//   (001 §VIII), compensate the lag causally (AdaptiveLagCompensator, estimator/dynamics.h);
//   for a `dyn` model, the lag clusters' estimates through the multi-lag state estimator
//   (AdaptiveMultiLagFilter, estimator/pixel_lag.h) instead
//
// Frames must come in time order. A frame that does not register, or that the model
// flags (too few pixels inside their range), leaves the lag filter untouched, as in the
// daemon. The offline path (fit.h predict_all) uses the smoother instead; the difference
// is the price of causality (docs/accuracy.md "Live vs offline").
#include <cstdint>
#include <limits>
#include <memory>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "estimator/dynamics.h"
#include "estimator/lag_clusters.h"
#include "estimator/linear_model.h"
#include "estimator/model_file.h"
#include "estimator/registration.h"

namespace nf {

struct LiveResult {
  Registration registration;  // process(): the registration (ok, failure, geometry)
  Prediction raw;             // the model's own prediction (the tissue state for a lag model)
  // What is published: raw.f and raw.cov, or, compensated, the filter's force and its
  // per-axis posterior variance × lag_cov_scale² (diagonal cov). NaN when !raw.usable.
  Force3 force = Force3::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Constant(std::numeric_limits<double>::quiet_NaN());
  bool lag_compensated = false;
  // Registered and usable by the model: force holds a prediction.
  bool predicted() const { return registration.ok && raw.usable; }
};

class LivePredictor {
 public:
  // model and predictor (built on model.model) must outlive this one; the daemon's
  // LoadedModel owns both. The lag filter exists when model.lag.tau_s > 0.
  LivePredictor(const ModelFile& model, const Predictor& predictor);

  // One camera frame at mid-exposure time t_ns: registers it, then process_registered.
  // lag_compensation = false (daemon estimator.lag_compensation) publishes the raw
  // prediction and does not advance the filter.
  LiveResult process(int64_t t_ns, const cv::Mat& image, bool lag_compensation = true);
  // A frame already registered with the model's settings (x: rows·cols intensities).
  // The returned registration is ok with no geometry.
  LiveResult process_registered(int64_t t_ns, const Eigen::Ref<const Eigen::VectorXd>& x,
                                bool lag_compensation = true);

  bool has_lag() const { return lag_ != nullptr || multi_ != nullptr; }
  const ModelFile& model() const { return m_; }

 private:
  void predict(int64_t t_ns, const Eigen::Ref<const Eigen::VectorXd>& x, bool lag_compensation, LiveResult& r);

  const ModelFile& m_;
  const Predictor& pred_;
  Registrar registrar_;
  Eigen::VectorXd registered_;
  std::unique_ptr<AdaptiveLagCompensator> lag_;
  // dyn models: the clusters' predictors and the multi-lag filter (then lag_ is null).
  std::unique_ptr<LagClusterPredictor> clusters_;
  std::unique_ptr<AdaptiveMultiLagFilter> multi_;
  Eigen::MatrixXd z_, zv_;
};

}  // namespace nf
