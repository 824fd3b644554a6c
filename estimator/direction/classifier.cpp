#include "estimator/direction/classifier.h"

#include "common/error.h"

namespace nf::direction {

DirectionClassifier::DirectionClassifier(std::shared_ptr<const Atlas> atlas)
    : atlas_(std::move(atlas)), scratch_((atlas_ ? atlas_->registration.view : ViewSettings{})) {
  if (!atlas_) throw Error("direction classifier: no atlas");
}

void DirectionClassifier::set_reference(const cv::Mat& zero_force_frame, const std::string& subject, Layer2 layer2) {
  auto s = std::make_unique<SubjectRegistration>(zero_force_frame, atlas_->registration);
  subject_ = std::move(s);
  layer_ = layer2 == Layer2::none  ? nullptr
           : layer2 == Layer2::own ? atlas_->subject_layer(subject)
                                   : atlas_->layer_for(subject);
}

DirectionResult DirectionClassifier::classify(const cv::Mat& frame) {
  DirectionResult r;
  if (!subject_) {
    r.failure = "no reference frame set";
    return r;
  }
  try {
    const FrameRegistration fr = subject_->register_frame(frame, canvas_, scratch_);
    r.intrafinger = fr.intrafinger;
    if (!fr.ok) {
      r.failure = fr.failure;
      return r;
    }
    x_ = features(canvas_, subject_->reference_canvas(), atlas_->features);
    const Decision d = decide(*atlas_, x_, layer_);
    r.label = d.label;
    r.probabilities = d.probabilities;
    r.layer2 = d.layer2;
    r.ok = true;
  } catch (const std::exception& e) {  // OpenCV or allocation failures: report, never throw
    r.failure = e.what();
  }
  return r;
}

}  // namespace nf::direction
