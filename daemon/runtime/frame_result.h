#pragma once
// What the estimator thread makes of one camera frame: the paired force, the prediction
// and its quality flags. Published to clients (docs/protocol.md "prediction") and
// recorded (docs/daemon.md "Recorded datasets").
#include <array>
#include <cstdint>
#include <string>

#include <Eigen/Core>

#include "estimator/pairing.h"

namespace nf::rt {

// Bits of FrameResult::flags and of /predictions/flags in recorded sessions.
enum FrameFlag : uint32_t {
  kFlagFrameOk = 1u << 0,     // the camera delivered the frame complete
  kFlagCovered = 1u << 1,     // force samples cover the exposure window
  kFlagModel = 1u << 2,       // a model was loaded
  kFlagRegistered = 1u << 3,  // registration found the finger
  kFlagInRange = 1u << 4,     // predicted fz inside the model's calibrated range
  kFlagResidualOk = 1u << 5,  // quality <= estimator.max_quality
  kFlagUsable = 1u << 6,      // the model could use the frame (not range-gated out)
};

// Direction classification of the frame (docs/direction.md "Live use"), when an atlas and
// the user's rest reference are set.
struct DirectionOutput {
  bool present = false;              // an atlas and a reference were set
  bool ok = false;                   // the frame was registered and classified
  int label = -1;                    // 0..5 (nf::direction::kClassNames), when ok
  std::array<double, 6> probabilities{};
  std::string failure;               // why not, when present && !ok
  int decided = -1;                  // debounced label: the same label on 3 consecutive ok frames
  bool changed = false;              // `decided` changed on this frame (a direction event)
};

struct FrameResult {
  uint64_t seq = 0;             // prediction sequence number, +1 per frame, from 1
  uint64_t frame_id = 0;        // the device's frame counter
  uint64_t frame_seq = 0;       // the driver's delivered-frame counter
  int64_t frame_t_ns = 0;       // mid-exposure time, host CLOCK_MONOTONIC. Unit: [ns]
  int64_t publish_t_ns = 0;     // when the estimator published it. Unit: [ns]
  int64_t delivered_t_ns = 0;   // when the camera driver delivered the frame (host_t_ns). Unit: [ns]
  double exposure_us = 0;
  uint32_t flags = 0;           // FrameFlag bits
  PairedForce paired;           // mean measured wrench over the exposure window
  int64_t half_window_ns = 0;   // that window: frame_t_ns ± this (the recorder keeps its samples). Unit: [ns]
  Eigen::Vector3d force = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());  // [N]
  Eigen::Matrix3d cov = Eigen::Matrix3d::Constant(std::numeric_limits<double>::quiet_NaN());    // [N²]
  double quality = std::numeric_limits<double>::quiet_NaN();
  // Lag models (001 §VIII): `force` is lag-compensated (estimator/dynamics.h,
  // AdaptiveLagCompensator; cov its per-axis posterior) and force_raw the model's own
  // estimate, the tissue state the image shows. Otherwise force_raw is NaN.
  bool lag_compensated = false;
  Eigen::Vector3d force_raw = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());  // [N]
  std::string failure;          // why there is no prediction ("" when there is)
  std::string model_id;         // "" without a model
  DirectionOutput direction;
  // Registration geometry when registered (the `frames` topic's overlay). Unit: [px] of the frame.
  bool has_roi = false;
  float roi_corners[8] = {};    // crop box x,y: tip-left, tip-right, base-right, base-left
  double roi_cx = 0, roi_cy = 0, roi_axis_deg = 0, roi_width_px = 0;

  // A force was predicted (registered, and the model could use the frame).
  bool predicted() const { return (flags & kFlagRegistered) != 0 && (flags & kFlagUsable) != 0; }
};

}  // namespace nf::rt
