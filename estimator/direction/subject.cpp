#include "estimator/direction/subject.h"

#include <algorithm>
#include <opencv2/imgproc.hpp>

#include "common/error.h"

namespace nf::direction {

void RegistrationConfig::validate() const {
  view.validate();
  intrafinger.validate();
  nail.validate();
  shape.validate();
}

SubjectRegistration::SubjectRegistration(const cv::Mat& reference_frame, const RegistrationConfig& config)
    : config_(config) {
  config_.validate();
  FingerViewer viewer(config_.view);
  viewer.prepare(reference_frame, ref_, true);
  if (!ref_.ok) throw Error("reference image: " + ref_.failure);
  intra_ = IntrafingerRegistrar(ref_, config_.intrafinger);
  warp_ = build_subject_warp(ref_, config_.shape, config_.nail);
  if (!warp_.ok) throw Error("reference image: " + warp_.failure);
  ref_canvas_ = sample(ref_.intensity, warp_.map, cv::INTER_CUBIC);
}

FrameRegistration SubjectRegistration::register_frame(const cv::Mat& frame, cv::Mat& canvas,
                                                      RegistrationScratch& scratch) const {
  FrameRegistration r;
  scratch.viewer.prepare(frame, scratch.view, false);
  if (!scratch.view.ok) {
    r.failure = scratch.view.failure;
    return r;
  }
  if (scratch.view.intensity.size() != ref_.intensity.size()) {
    r.failure = "frame size differs from the reference image's";
    return r;
  }
  r.intrafinger = intra_.run(scratch.view);
  if (!r.intrafinger.ok) {
    r.failure = "intrafinger registration: " + r.intrafinger.failure;
    return r;
  }
  canvas = sample(scratch.view.intensity, compose(warp_.map, r.intrafinger.H), cv::INTER_CUBIC);
  r.ok = true;
  return r;
}

ChosenReference choose_reference(const std::function<cv::Mat(size_t)>& frame, size_t candidates,
                                 const RegistrationConfig& config, size_t edge_tries) {
  ChosenReference c;
  RegistrationConfig strict = config;
  strict.nail.prior_fallback = false;
  const size_t tries = std::min(candidates, edge_tries);
  std::vector<cv::Mat> read(tries);
  for (size_t i = 0; i < tries; ++i) {
    read[i] = frame(i);
    try {
      SubjectRegistration probe(read[i], strict);
      c.registration = std::make_unique<SubjectRegistration>(read[i], config);
      c.index = i;
      return c;
    } catch (const Error& e) {
      c.rejected.emplace_back(i, e.what());
    }
  }
  if (!config.nail.prior_fallback) return c;
  for (size_t i = 0; i < candidates; ++i) {
    try {
      c.registration = std::make_unique<SubjectRegistration>(i < tries ? read[i] : frame(i), config);
      c.index = i;
      return c;
    } catch (const Error& e) {
      if (i >= tries) c.rejected.emplace_back(i, e.what());
      if (i + 1 >= tries + 5) break;  // ten frames tried: the session shows no usable finger
    }
  }
  return c;
}

}  // namespace nf::direction
