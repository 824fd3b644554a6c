#pragma once
// One frame prepared for direction registration: reduced to a working scale, the
// finger separated from the dark background (000 §III: "background subtraction is
// carried out for all images"), and the finger's pose measured from its silhouette.
//
// Working scale: the frame is area-averaged so its larger side is at most
// work_max_dim pixels (320 by default). Registration then costs the same at any camera
// resolution, and the atlas (at most ~100 px across the nail) never needs more.
// Coordinates in a FingerView are working pixels, pixel centres at integers (OpenCV's
// convention): input = (working + 0.5) / scale − 0.5.
#include <opencv2/core.hpp>
#include <string>

#include "estimator/registration.h"

namespace nf::direction {

struct ViewSettings {
  int work_max_dim = 320;           // working scale: larger image side at most this [px]
  int channel = 1;                  // intensity channel of 3-channel frames: 0 R, 1 G (000 §II), 2 B
  double min_contrast = 20;         // finger minus background, 8-bit levels; less is "no finger"
  double min_area_fraction = 0.05;  // the finger covers at least this share of the image

  void validate() const;  // throws nf::Error naming the field
};

// The finger's in-plane pose from its silhouette, in working pixels.
struct FingerPose {
  cv::Point2d tip;      // distal end of the finger on its axis
  cv::Point2d d;        // unit vector along the axis, toward the tip
  cv::Point2d v;        // unit vector across, toward +fx (image right when the finger points up)
  double width_px = 0;  // finger width across the axis
};

struct FingerView {
  bool ok = false;
  std::string failure;  // why not, when !ok
  cv::Size input_size;
  double scale = 1;   // working px per input px (<= 1)
  cv::Mat intensity;  // CV_32F, the channel scaled to [0, 1], background set to 0
  cv::Mat red;        // CV_32F R/G-ratio source: R scaled to [0, 1] (empty for gray frames)
  cv::Mat green;      // CV_32F green scaled to [0, 1] (empty for gray frames)
  cv::Mat mask;       // CV_8U, 255 on the finger (largest bright component), 0 elsewhere
  FingerPose pose;
};

// Prepares frames (8- or 16-bit, 1 or 3 channels in R,G,B order). Reuses buffers: one per
// thread.
class FingerViewer {
 public:
  explicit FingerViewer(const ViewSettings& s = {});
  const ViewSettings& settings() const { return s_; }
  // keep_colour: also fill `red` and `green` (nail segmentation needs them; per-frame
  // registration does not).
  void prepare(const cv::Mat& frame, FingerView& out, bool keep_colour = false);

 private:
  ViewSettings s_;
  Registrar pose_;
  cv::Mat channel_, small_, small8_, padded_, labels_, stats_, centroids_;
};

}  // namespace nf::direction
