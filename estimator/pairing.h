#pragma once
// The force that belongs to a frame: the mean of the force samples inside the frame's
// exposure window, mid-exposure ± half_window (DESIGN "Time"; not the nearest sample).
#include <cstdint>
#include <span>

#include "common/force.h"

namespace nf {

struct PairingSettings {
  int64_t half_window_ns = 5'000'000;  // ± around mid-exposure. Unit: [ns]
  // The window counts as covered only if no two consecutive samples that bracket or
  // fall inside it are further apart than this. Unit: [ns]
  int64_t max_gap_ns = 6'000'000;
};

struct PairedForce {
  ForceSample mean;      // t_ns = the frame's mid-exposure time; w = mean wrench
  int n_samples = 0;     // samples inside the window
  bool covered = false;  // false: sensor gap or window outside the recorded span
};

// `samples` must be sorted by t_ns (strictly increasing). O(log n + samples in window).
PairedForce pair_force(std::span<const ForceSample> samples, int64_t t_mid_ns,
                       const PairingSettings& settings);

}  // namespace nf
