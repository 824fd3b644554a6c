#include "estimator/live_predictor.h"

namespace nf {

LivePredictor::LivePredictor(const ModelFile& model, const Predictor& predictor)
    : m_(model), pred_(predictor), registrar_(model.registration), registered_(model.model.pixels()) {
  if (!m_.clusters.empty()) {
    clusters_ = std::make_unique<LagClusterPredictor>(m_.clusters);
    multi_ = std::make_unique<AdaptiveMultiLagFilter>(m_.clusters.filter_settings(m_.clusters.q_n2_per_s));
    z_.setZero(m_.clusters.clusters(), 3);
    zv_.setZero(m_.clusters.clusters(), 3);
  } else if (m_.lag.tau_s > 0) {
    lag_ = std::make_unique<AdaptiveLagCompensator>(m_.lag);
  }
}

LiveResult LivePredictor::process(int64_t t_ns, const cv::Mat& image, bool lag_compensation) {
  LiveResult r;
  r.registration = registrar_.run(image, registered_);
  if (!r.registration.ok) return r;
  predict(t_ns, registered_, lag_compensation, r);
  return r;
}

LiveResult LivePredictor::process_registered(int64_t t_ns, const Eigen::Ref<const Eigen::VectorXd>& x,
                                             bool lag_compensation) {
  LiveResult r;
  r.registration.ok = true;
  predict(t_ns, x, lag_compensation, r);
  return r;
}

void LivePredictor::predict(int64_t t_ns, const Eigen::Ref<const Eigen::VectorXd>& x, bool lag_compensation,
                            LiveResult& r) {
  r.raw = pred_.predict(x);
  if (!r.raw.usable) return;  // range-gated: f and cov NaN, the filter untouched
  r.force = r.raw.f;
  r.cov = r.raw.cov;
  if (multi_ && lag_compensation) {
    // dyn: as offline (fit.cpp predict_all), with the causal filter for the smoother.
    clusters_->estimate(x, z_, zv_);
    Eigen::Vector3d fc, fv;
    multi_->update(double(t_ns) * 1e-9, z_, zv_, fc, fv);
    r.force = fc;
    r.cov = fv.cwiseProduct(m_.clusters.cov_scale.cwiseAbs2()).asDiagonal();
    r.lag_compensated = true;
    return;
  }
  if (!lag_ || !lag_compensation) return;
  // The filter runs on the model's own variance, the calibration factor taken out, as
  // offline (fit.cpp predict_all); the compensated σ gets the lag model's own factor.
  const Eigen::Vector3d s2 = m_.model.cov_scale.cwiseAbs2();
  Force3 fc;
  Eigen::Vector3d fv;
  lag_->update(double(t_ns) * 1e-9, r.raw.f, r.raw.cov.diagonal().cwiseQuotient(s2), fc, fv);
  r.force = fc;
  r.cov = fv.cwiseProduct(m_.lag_cov_scale.cwiseAbs2()).asDiagonal();
  r.lag_compensated = true;
}

}  // namespace nf
