#pragma once
// Live direction classification of single frames with an atlas, for the daemon's
// estimator thread (beside or instead of a calibrated model) and for offline tools.
//
//   DirectionClassifier c(atlas);
//   c.set_reference(rest_frame, "P07");   // once per user: finger resting, zero force
//   DirectionResult r = c.classify(frame);  // per frame: {label, probabilities[6]}
//
// The reference is 000's intrafinger reference image: the one zero-force image the
// method needs of a new user (no force calibration). A subject whose images are in the
// atlas gets its own −Fy/−Fz layer (000 §V-C); any other subject is classified by layer 1
// alone, or, on request, with the atlas's common layer (measured: no better on the
// phantom, docs/direction.md).
//
// Not thread-safe (it reuses buffers): one classifier per thread. classify() does not
// throw; failures come back in the result. set_reference() throws nf::Error.
#include <array>
#include <memory>
#include <opencv2/core.hpp>
#include <string>

#include "estimator/direction/atlas.h"
#include "estimator/direction/subject.h"

namespace nf::direction {

// Which −Fy/−Fz layer decides between those two classes (000 §V-C).
enum class Layer2 {
  none,           // layer 1 only
  own,            // the subject's own layer when the atlas has one, else none (default)
  own_or_common,  // the subject's own layer, else the atlas's common layer
};

struct DirectionResult {
  bool ok = false;
  std::string failure;                           // why not, when !ok
  int label = -1;                                // 0..5, kClassNames
  std::array<double, kClasses> probabilities{};  // posterior over kClassNames
  bool layer2 = false;                           // the −fy/−fz layer decided
  IntrafingerResult intrafinger;                 // registration details

  const char* name() const { return label >= 0 ? class_name(label) : "none"; }
};

class DirectionClassifier {
 public:
  explicit DirectionClassifier(std::shared_ptr<const Atlas> atlas);

  // Sets the user's zero-force reference frame; `subject` names the user for their own
  // −Fy/−Fz layer, if the atlas has one. Throws nf::Error when the frame shows no usable
  // finger or nail.
  void set_reference(const cv::Mat& zero_force_frame, const std::string& subject = "", Layer2 layer2 = Layer2::own);
  bool has_reference() const { return subject_ != nullptr; }

  // 8- or 16-bit, 1 or 3 channels (R, G, B), the size of the reference frame.
  DirectionResult classify(const cv::Mat& frame);

  // The registered feature vector of the last classified frame (N², features()).
  const Eigen::VectorXd& last_features() const { return x_; }
  const Atlas& atlas() const { return *atlas_; }
  const SubjectRegistration* subject() const { return subject_.get(); }

 private:
  std::shared_ptr<const Atlas> atlas_;
  std::unique_ptr<SubjectRegistration> subject_;
  const SubjectLayer* layer_ = nullptr;
  RegistrationScratch scratch_;
  cv::Mat canvas_;
  Eigen::VectorXd x_;
};

}  // namespace nf::direction
