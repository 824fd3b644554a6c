#include "estimator/direction/subject.h"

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

}  // namespace nf::direction
