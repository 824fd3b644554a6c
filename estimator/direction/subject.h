#pragma once
// One finger ready for classification: its zero-force reference image (000 §III-A: "one
// zero-force image of each subject is selected to be the intrafinger reference image"),
// the intrafinger registrar built on it and the elastic warp from it onto the atlas.
// register_frame() takes any later image of that finger to the atlas canvas:
//   frame --FingerViewer--> working view --H (intrafinger)--> reference --warp--> canvas.
// The two maps are composed and the frame is sampled once (cubic), background 0.
#include <functional>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "estimator/direction/atlas_shape.h"
#include "estimator/direction/finger_view.h"
#include "estimator/direction/interfinger.h"
#include "estimator/direction/intrafinger.h"
#include "estimator/direction/nail_contour.h"

namespace nf::direction {

struct RegistrationConfig {
  ViewSettings view;
  IntrafingerSettings intrafinger;
  NailSettings nail;
  AtlasShape shape;

  void validate() const;  // throws nf::Error naming the field
};

struct FrameRegistration {
  bool ok = false;
  std::string failure;
  IntrafingerResult intrafinger;
};

// Per-thread buffers for register_frame.
struct RegistrationScratch {
  explicit RegistrationScratch(const ViewSettings& v) : viewer(v) {}
  FingerViewer viewer;
  FingerView view;
};

class SubjectRegistration {
 public:
  // Throws nf::Error (with the reason) when the reference shows no usable finger or
  // nail.
  SubjectRegistration(const cv::Mat& reference_frame, const RegistrationConfig& config);

  // The atlas canvas (CV_32F, intensity in [0, 1], 0 outside the atlas) of `frame`.
  // Thread-safe with one scratch per thread.
  FrameRegistration register_frame(const cv::Mat& frame, cv::Mat& canvas, RegistrationScratch& scratch) const;

  const RegistrationConfig& config() const { return config_; }
  const FingerView& reference() const { return ref_; }
  const SubjectWarp& warp() const { return warp_; }
  const cv::Mat& reference_canvas() const { return ref_canvas_; }  // the reference itself

 private:
  RegistrationConfig config_;
  FingerView ref_;
  IntrafingerRegistrar intra_;
  SubjectWarp warp_;
  cv::Mat ref_canvas_;
};

// A zero-force reference among candidate frames (issue 18: a weak reference frame does not
// end the session). `frame(i)` reads candidate i; candidates come in order of preference
// (least force first). The first of the first `edge_tries` whose nail the edges find
// (no shape prior) is taken; failing that, the first that registers with the config's
// fallbacks (nail guided by, or taken from, the prior). `registration` is null when no
// candidate is usable; `rejected` says why each tried candidate was not taken.
struct ChosenReference {
  std::unique_ptr<SubjectRegistration> registration;
  size_t index = 0;  // the chosen candidate
  std::vector<std::pair<size_t, std::string>> rejected;
};
ChosenReference choose_reference(const std::function<cv::Mat(size_t)>& frame, size_t candidates,
                                 const RegistrationConfig& config, size_t edge_tries = 5);

}  // namespace nf::direction
