#pragma once
// Effective delay (001 Fig. 10): the lag d that maximises the cross-correlation of the
// predicted force with the true force, per axis,
//
//   d* = argmax_d  corr( ŷ(tᵢ), y(tᵢ − d) )   over the frames i,
//
// so d > 0 when the prediction lags the force (an uncompensated lag model: ~τ). The true
// force y is a reference signal sampled at its own times (the session's 500 Hz force
// history, or the frame-paired force when that is all there is), linearly interpolated
// at tᵢ − d; d runs over a grid of `step_s` (≤ the reference's and the frames' spacing)
// and the peak is refined by the vertex of the parabola through it and its neighbours.
// corr is Pearson's over one fixed set of frames (those whose tᵢ − d stays inside the
// reference for every d of the grid), so the scores are comparable across d.
#include <vector>

#include <Eigen/Core>

namespace nf {

struct DelaySettings {
  double min_s = -0.5, max_s = 1.0;  // lags searched [s]
  double step_s = 0.002;             // grid spacing [s] (500 Hz)
  int min_frames = 30;               // fewer usable frames: no estimate
};

struct DelayEstimate {
  bool ok = false;       // a peak inside the searched range, on enough frames
  double delay_s = 0;    // the refined peak [s]
  double corr = 0;       // the correlation at the grid peak
  int frames = 0;        // frames in the correlation
};

// Per column of predicted (k×m at increasing t_s) against reference (n×m at increasing
// t_ref_s). Not ok (with the reason a caller can state: no peak inside the range, too
// few frames, a constant signal) rather than a guess. Throws nf::Error on mismatched
// sizes or non-increasing times.
std::vector<DelayEstimate> effective_delay(const std::vector<double>& t_s,
                                           const Eigen::Ref<const Eigen::MatrixXd>& predicted,
                                           const std::vector<double>& t_ref_s,
                                           const Eigen::Ref<const Eigen::MatrixXd>& reference,
                                           const DelaySettings& settings = {});

}  // namespace nf
