#pragma once
// A phantom population for direction studies and benchmarks: per subject a training and a
// test recording in the phantom's direction mode (000 §II), rendered in memory, each
// registered against its own zero-force reference (the frame of least force), with the
// ground truth the phantom knows (poses, nail masks) kept for registration figures.
#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "estimator/direction/subject.h"
#include "tools/phantom/phantom.h"

namespace nf::direction::study {

struct PopulationOptions {
  int subjects = 15;
  uint64_t population_seed = 0;                    // phantom --subject-seed
  int train_recordings = 10, train_per_class = 2;  // 20 images per class
  int test_recordings = 17, test_per_class = 1;    // 17 images per class, a new pose each
  cv::Size size{320, 240};
  int threads = 2;
  // Degraded fingers (issue 18), made from the phantom's subjects without changing the
  // phantom: "phantom" (as rendered), "textureless" (every frame blurred, σ 5 px at
  // 320 px width: the texture gone, as in defocus), "no-free-edge" (free_edge_width 0),
  // "faint" (nail, lunula and free-edge colours at 15 % of their contrast to the skin).
  // Webcam resolution is --size 160x120.
  std::string family = "phantom";
  // Off: as before issue 18 (no intrafinger or nail fallbacks, the least-force frame is
  // the reference).
  bool fallbacks = true;
};

struct Frame {
  int label = -1;
  cv::Mat canvas;  // atlas canvas (empty: registration failed)
  std::string failure;
  double coarse_err_px = 0, fine_err_px = 0;         // intrafinger alignment error vs truth [working px]
  double nail_dice_before = 0, nail_dice_after = 0;  // true nail, frame vs reference
  RegistrationPath path = RegistrationPath::none;
};

struct Recording {
  std::string subject;
  int reference = -1;  // frame index
  cv::Mat reference_canvas;
  std::string failure;  // the reference could not be used
  // Reference registration figures (truth from the phantom).
  double nail_dice = 0;                                // our nail contour vs the true nail
  double atlas_dice_before = 0, atlas_dice_after = 0;  // true nail warped vs atlas disk
  int folds = 0;
  NailSource nail_source = NailSource::none;
  NailPrior nail_prior;  // the reference's nail in finger units (found by its edges)
  int rejected_references = 0;  // rest frames passed over before the reference
  std::vector<Frame> frames;
};

struct Population {
  std::vector<Recording> train, test;  // one per subject
};

// Renders and registers everything (parallel over frames). Like `atlas build`, the nail
// prior is the mean of the training references' nails found by their edges; recordings
// whose reference needed the prior are registered again with it.
Population make_population(const PopulationOptions& o, const RegistrationConfig& config);

// The session options of subject i's training (test = false) or test recording.
phantom::SessionOptions session_options(const PopulationOptions& o, int subject, bool test);

}  // namespace nf::direction::study
