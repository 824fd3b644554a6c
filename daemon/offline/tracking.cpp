#include "daemon/offline/tracking.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

#include "daemon/offline/plot.h"
#include "common/error.h"

namespace nf::offline {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

double median(std::vector<double> v) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const double pos = q * double(v.size() - 1);
  const size_t lo = size_t(pos);
  const size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (pos - double(lo)) * (v[hi] - v[lo]);
}

Eigen::Vector3d vec(const float* f) { return {f[0], f[1], f[2]}; }

std::string fmt(int decimals, double v) {
  if (!std::isfinite(v)) return "–";
  char b[48];
  std::snprintf(b, sizeof b, "%.*f", decimals, v);
  return b;
}

}  // namespace

TrackingSummary analyse_tracking(const std::vector<TickRow>& ticks, double measured_floor_n) {
  TrackingSummary s;
  s.truth = !ticks.empty();
  for (const TickRow& t : ticks)
    if (!std::isfinite(t.truth[0]) || !std::isfinite(t.truth[1]) || !std::isfinite(t.truth[2])) {
      s.truth = false;
      break;
    }
  s.floor_n = s.truth ? 0.0 : measured_floor_n;

  size_t i = 0;
  Eigen::Vector3d prev_target = ticks.empty() ? Eigen::Vector3d::Zero() : Eigen::Vector3d(vec(ticks[0].desired));
  while (i < ticks.size()) {
    const TickRow& first = ticks[i];
    size_t j = i;
    while (j < ticks.size() && ticks[j].phase == first.phase && ticks[j].index == first.index &&
           ticks[j].t_ns >= ticks[i].t_ns)
      ++j;
    const bool setpoint = first.phase == TickRow::Phase::calibration || first.phase == TickRow::Phase::validation;
    // The segment's target: its hold's setpoint (the last tick's desired force).
    const Eigen::Vector3d target = vec(ticks[j - 1].desired);
    if (setpoint) {
      SetpointTracking sp;
      sp.phase = first.phase;
      sp.index = first.index;
      sp.from = prev_target;
      sp.target = target;
      sp.step_n = (target - prev_target).norm();
      bool all_running = true, any_hold = false;
      double e2 = 0, t2 = 0;
      size_t nh = 0;
      for (size_t k = i; k < j; ++k) {
        all_running = all_running && ticks[k].running;
        if (!ticks[k].hold) continue;
        any_hold = true;
        e2 += (vec(ticks[k].desired) - vec(ticks[k].measured)).squaredNorm();
        if (s.truth) t2 += (vec(ticks[k].desired) - vec(ticks[k].truth)).squaredNorm();
        ++nh;
      }
      // Complete: flown to its end with the supervisor running and followed by another
      // segment (the run did not stop inside it).
      sp.complete = all_running && any_hold && j < ticks.size() && ticks[j].running;
      sp.hold_rms_n = nh ? std::sqrt(e2 / double(nh)) : kNaN;
      sp.hold_rms_truth_n = s.truth && nh ? std::sqrt(t2 / double(nh)) : kNaN;
      const double band = std::max(0.02 * sp.step_n, s.floor_n);
      // Settled from the first tick after which every tick is inside the band.
      size_t last_out = i;
      bool out_seen = false;
      double peak = -std::numeric_limits<double>::infinity();
      const Eigen::Vector3d dir = sp.step_n > 0 ? Eigen::Vector3d((target - prev_target) / sp.step_n)
                                                : Eigen::Vector3d::Zero();
      for (size_t k = i; k < j; ++k) {
        const Eigen::Vector3d f = s.truth ? vec(ticks[k].truth) : vec(ticks[k].measured);
        if ((f - target).norm() > band) last_out = k, out_seen = true;
        peak = std::max(peak, (f - prev_target).dot(dir));
      }
      if (!out_seen) sp.settling_s = 0;
      else if (last_out + 1 < j) sp.settling_s = 1e-9 * double(ticks[last_out + 1].t_ns - first.t_ns);
      else sp.settling_s = kNaN;
      sp.overshoot = sp.step_n >= 0.1 ? std::max(0.0, peak / sp.step_n - 1.0) : kNaN;
      if (sp.complete) s.setpoints.push_back(sp);
    }
    if (first.phase != TickRow::Phase::other || first.hold) prev_target = target;
    i = j;
  }
  std::vector<double> settle, over, rms;
  for (const auto& sp : s.setpoints) {
    if (std::isnan(sp.settling_s)) ++s.unsettled;
    else settle.push_back(sp.settling_s);
    if (!std::isnan(sp.overshoot)) over.push_back(sp.overshoot);
    if (!std::isnan(sp.hold_rms_n)) rms.push_back(sp.hold_rms_n);
  }
  s.settling_median_s = median(settle);
  s.settling_p95_s = quantile(settle, 0.95);
  s.settling_max_s = settle.empty() ? kNaN : *std::max_element(settle.begin(), settle.end());
  s.overshoot_median = median(over);
  s.overshoot_max = over.empty() ? kNaN : *std::max_element(over.begin(), over.end());
  s.hold_rms_median_n = median(rms);
  s.hold_rms_max_n = rms.empty() ? kNaN : *std::max_element(rms.begin(), rms.end());
  return s;
}

std::string tracking_table(const TrackingSummary& s) {
  std::string t = "Force tracking over " + std::to_string(s.setpoints.size()) + " setpoints (settling and overshoot on the " +
                  (s.truth ? std::string("plant's true force") : "measured force, band floor " + fmt(3, s.floor_n) + " N") +
                  "; docs/calibration.md)\n\n";
  t += "| figure | median | p95 | max | target |\n|---|---|---|---|---|\n";
  t += "| 98 % settling [ms] | " + fmt(0, 1e3 * s.settling_median_s) + " | " + fmt(0, 1e3 * s.settling_p95_s) +
       " | " + fmt(0, 1e3 * s.settling_max_s) + " | ≤ 200 |\n";
  t += "| overshoot [%] | " + fmt(1, 100 * s.overshoot_median) + " | | " + fmt(1, 100 * s.overshoot_max) +
       " | ≤ 10 |\n";
  t += "| hold RMS error vs sensor [mN] | " + fmt(1, 1e3 * s.hold_rms_median_n) + " | | " +
       fmt(1, 1e3 * s.hold_rms_max_n) + " | ≤ 50 |\n";
  if (s.unsettled) t += "\n" + std::to_string(s.unsettled) + " setpoints did not settle within their hold.\n";
  return t;
}

void write_tracking_plots(const std::filesystem::path& dir, const std::vector<TickRow>& ticks, const TrackingSummary& s,
                          double zoom_s) {
  static const char* kAxis[3] = {"fx", "fy", "fz"};
  const cv::Scalar kDesired{40, 40, 220}, kMeasured{60, 60, 60}, kTruth{200, 90, 20};
  if (ticks.empty()) return;
  const int64_t t0 = ticks.front().t_ns;
  auto panels = [&](size_t from, size_t to, size_t stride, const std::string& what) {
    std::vector<Axes> out;
    for (int a = 0; a < 3; ++a) {
      Series d{"desired", {}, {}, kDesired, true, 2, {}};
      Series m{"measured", {}, {}, kMeasured, true, 2, {}};
      Series tr{"true (sim)", {}, {}, kTruth, true, 2, {}};
      for (size_t k = from; k < to; k += stride) {
        const double x = 1e-9 * double(ticks[k].t_ns - t0);
        d.x.push_back(x), d.y.push_back(ticks[k].desired[a]);
        m.x.push_back(x), m.y.push_back(ticks[k].measured[a]);
        if (s.truth) tr.x.push_back(x), tr.y.push_back(ticks[k].truth[a]);
      }
      Axes ax;
      ax.title = std::string(kAxis[a]) + ": " + what;
      ax.xlabel = "time from engage [s]";
      ax.ylabel = std::string(kAxis[a]) + " [N]";
      ax.series = {m, d};
      if (s.truth) ax.series.push_back(tr);
      out.push_back(ax);
    }
    return out;
  };
  const size_t stride = std::max<size_t>(1, ticks.size() / 4000);
  save_png(dir / "tracking.png", render_plots(panels(0, ticks.size(), stride, "desired and measured, whole run"), 1, 1000, 300));
  // Zoom: from the first setpoint's start, zoom_s of ticks at full rate.
  size_t z0 = 0;
  while (z0 < ticks.size() && ticks[z0].phase != TickRow::Phase::calibration && ticks[z0].phase != TickRow::Phase::validation) ++z0;
  if (z0 == ticks.size()) z0 = 0;
  size_t z1 = z0;
  while (z1 < ticks.size() && ticks[z1].t_ns - ticks[z0].t_ns < int64_t(zoom_s * 1e9)) ++z1;
  save_png(dir / "tracking_zoom.png", render_plots(panels(z0, z1, 1, "the first setpoints at 500 Hz"), 1, 1000, 300));

  std::vector<double> n, settle, over, rms;
  for (size_t k = 0; k < s.setpoints.size(); ++k) {
    const auto& sp = s.setpoints[k];
    n.push_back(double(k));
    settle.push_back(std::isnan(sp.settling_s) ? kNaN : 1e3 * sp.settling_s);
    over.push_back(std::isnan(sp.overshoot) ? kNaN : 100 * sp.overshoot);
    rms.push_back(1e3 * sp.hold_rms_n);
  }
  auto panel = [&](const std::string& title, const std::string& ylabel, const std::vector<double>& y, double target) {
    std::vector<double> xs, ys;
    for (size_t k = 0; k < y.size(); ++k)
      if (std::isfinite(y[k])) xs.push_back(n[k]), ys.push_back(y[k]);
    Axes ax;
    ax.title = title;
    ax.xlabel = "setpoint (calibration, then validation)";
    ax.ylabel = ylabel;
    const double xmax = n.empty() ? 1.0 : n.back();
    ax.series = {Series{"per setpoint", xs, ys, kTruth, false, 2, {}},
                 Series{"target", {0.0, xmax}, {target, target}, kDesired, true, 2, {}}};
    return ax;
  };
  save_png(dir / "setpoints.png",
           render_plots({panel("98 % settling", "[ms]", settle, 200), panel("overshoot", "[%]", over, 10),
                         panel("hold RMS error vs sensor", "[mN]", rms, 50)},
                        3, 420, 320));
}

}  // namespace nf::offline
