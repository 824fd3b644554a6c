#pragma once
// Force tracking of a calibration run (issue 8, docs/calibration.md "Run report"), from
// the per-tick log a run writes beside its session (SESSION.ticks.csv): the step response of
// every setpoint (98 % settling, overshoot, hold error) and the report's tracking plots.
// Forces in the sensor frame of docs/force-frame.md, newtons.
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "session/tick_log.h"

namespace nf::offline {

// The tick log's rows and its reader are the session format's (session/tick_log.h).
using session::read_tick_log;
using session::TickRow;

// One calibration or validation setpoint: the step from the previous setpoint to this one.
struct SetpointTracking {
  TickRow::Phase phase{};
  int index{};
  Eigen::Vector3d from{Eigen::Vector3d::Zero()}, target{Eigen::Vector3d::Zero()};  // Unit: [N]
  double step_n{};        // |target − from|. Unit: [N]
  // From the setpoint's first tick (its ramp's start) until the force stays within
  // max(2 % of the step, floor) of the target to the end of the hold; NaN if it never does.
  // Unit: [s]
  double settling_s{};
  // Largest excursion beyond the target along the step, as a fraction of the step (NaN
  // for steps below 0.1 N).
  double overshoot{};
  double hold_rms_n{};        // RMS |f_d − f_measured| over the hold ticks. Unit: [N]
  double hold_rms_truth_n{};  // the same against the plant's true force (NaN: no truth). Unit: [N]
  bool complete{};            // the hold ran to its end with the supervisor running
};

struct TrackingSummary {
  std::vector<SetpointTracking> setpoints;  // complete ones only
  bool truth{};               // settling/overshoot judged on the true force (sim) — else measured
  double floor_n{};           // the settling band's floor. Unit: [N]
  double settling_median_s{}, settling_max_s{}, settling_p95_s{};  // Unit: [s]
  double overshoot_median{}, overshoot_max{};
  double hold_rms_median_n{}, hold_rms_max_n{};                    // Unit: [N]
  int unsettled{};            // setpoints that never settled within their hold
};

// Per-setpoint figures. The settling band: 2 % of the step on the true force when every
// tick carries one (sim), else on the measured force with a floor of `measured_floor_n`
// (sensor noise would otherwise keep any small step "unsettled").
TrackingSummary analyse_tracking(const std::vector<TickRow>& ticks, double measured_floor_n = 0.05);

// The table printed in report.md (markdown) and its targets (issue 8: settling ≤ 0.2 s,
// overshoot ≤ 10 %, hold RMS ≤ 0.05 N).
std::string tracking_table(const TrackingSummary& s);

// Writes DIR/tracking.png (desired and measured per axis over the run), DIR/tracking_zoom.png
// (the first `zoom_s` seconds of setpoints at full rate) and DIR/setpoints.png (settling,
// overshoot and hold RMS of every setpoint against the targets).
void write_tracking_plots(const std::filesystem::path& dir, const std::vector<TickRow>& ticks,
                          const TrackingSummary& s, double zoom_s = 6.0);

}  // namespace nf::offline
