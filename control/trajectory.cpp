#include "control/trajectory.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <numbers>

#include "common/settings.h"
#include "drivers/haptic/random.h"
#include "common/error.h"

namespace nf::haptic {

namespace {

constexpr double kEps = 1e-9;
constexpr size_t kMaxPoints = 100000;
constexpr int kMaxValidationPoints = 100000;

using TS = TrajectorySettings;
// Each number setting with its key and range (the parser and validate()).
constexpr auto kNumbers = std::to_array<Field<TS, double>>({
    {"df_n", &TS::df_n, 0.05, 10},
    {"theta_step_deg", &TS::theta_step_deg, 1, 180},
    {"mu", &TS::mu, 0, 3},
    {"fz_min_n", &TS::fz_min_n, 0.05, 100},
    {"fz_max_n", &TS::fz_max_n, 0.05, 100},
    {"fs_max_n", &TS::fs_max_n, 0, 100},
    {"ramp_s", &TS::ramp_s, 0, 10},
    {"hold_s", &TS::hold_s, 0.01, 60},
    {"ramp_rate_max_n_per_s", &TS::ramp_rate_max_n_per_s, 0, 1e4},
});

using Row = std::vector<Eigen::Vector3d>;

int theta_count(double step_deg) { return static_cast<int>(std::lround(360.0 / step_deg)); }

// One force level as rows in their natural order: Cartesian rows of constant fy with fx
// ascending; cylindrical rings of constant r with θ ascending (the centre is a ring of one).
std::vector<Row> level_rows(const TrajectorySettings& s, double fz) {
  const double radius = cone_radius(s, fz);
  std::vector<Row> rows;
  if (s.grid == "cartesian") {
    const int n = static_cast<int>(std::floor(radius / s.df_n + kEps));
    for (int j = -n; j <= n; ++j) {
      Row row;
      const double y = j * s.df_n;
      for (int i = -n; i <= n; ++i) {
        const double x = i * s.df_n;
        if (x * x + y * y <= radius * radius + kEps) row.emplace_back(x, y, fz);
      }
      if (!row.empty()) rows.push_back(std::move(row));
    }
  } else {
    rows.push_back(Row{Eigen::Vector3d(0, 0, fz)});
    const int m = theta_count(s.theta_step_deg);
    for (int k = 1; k * s.df_n <= radius + kEps; ++k) {
      const double r = k * s.df_n;
      Row ring;
      for (int i = 0; i < m; ++i) {
        const double th = i * s.theta_step_deg * std::numbers::pi / 180.0;
        ring.emplace_back(r * std::cos(th), r * std::sin(th), fz);
      }
      rows.push_back(std::move(ring));
    }
  }
  return rows;
}

// A serpentine over the rows: rows in order (or reversed), every other row reversed.
void serpentine(const std::vector<Row>& rows, bool rows_reversed, bool first_reversed, Row& out) {
  const size_t n = rows.size();
  for (size_t k = 0; k < n; ++k) {
    const Row& row = rows[rows_reversed ? n - 1 - k : k];
    const bool rev = (k % 2 == 0) ? first_reversed : !first_reversed;
    if (rev)
      out.insert(out.end(), row.rbegin(), row.rend());
    else
      out.insert(out.end(), row.begin(), row.end());
  }
}

std::vector<double> levels(const TrajectorySettings& s) {
  std::vector<double> z;
  for (int k = 0;; ++k) {
    const double fz = s.fz_min_n + k * s.df_n;
    if (fz > s.fz_max_n + kEps) break;
    z.push_back(fz);
  }
  return z;
}

size_t count_points(const TrajectorySettings& s) {
  size_t n = 0;
  for (double fz : levels(s)) {
    const double radius = cone_radius(s, fz);
    if (s.grid == "cartesian") {
      const double cells = radius / s.df_n;
      n += static_cast<size_t>(std::numbers::pi * (cells + 1.5) * (cells + 1.5)) + 1;  // upper bound
    } else {
      n += 1 + static_cast<size_t>(std::floor(radius / s.df_n + kEps)) * static_cast<size_t>(theta_count(s.theta_step_deg));
    }
    if (n > kMaxPoints) break;
  }
  return n;
}

}  // namespace

double cone_radius(const TrajectorySettings& s, double fz) noexcept {
  return std::max(0.0, std::min(s.mu * fz, s.fs_max_n));
}

bool inside_cone(const TrajectorySettings& s, const Eigen::Vector3d& f, double tol) noexcept {
  return f.allFinite() && f.z() >= s.fz_min_n - tol && f.z() <= s.fz_max_n + tol &&
         f.head<2>().norm() <= cone_radius(s, f.z()) + tol;
}

void validate(const TrajectorySettings& s, const std::string& prefix) {
  const auto at = [&](const char* key) { return prefix + "." + key; };
  if (s.grid != "cartesian" && s.grid != "cylindrical")
    refuse_value(at("grid"), "\"" + s.grid + "\"", "one of \"cartesian\", \"cylindrical\"");
  if (s.order != "serpentine" && s.order != "shuffled")
    refuse_value(at("order"), "\"" + s.order + "\"", "one of \"serpentine\", \"shuffled\"");
  check_ranges(prefix, s, kNumbers);
  check_range(at("validation_points"), s.validation_points, 0, kMaxValidationPoints);
  if (std::abs(theta_count(s.theta_step_deg) * s.theta_step_deg - 360.0) > 1e-6)
    refuse_value(at("theta_step_deg"), fmt_number(s.theta_step_deg), "a divisor of 360 (e.g. 30, 45, 60, 90)");
  if (s.fz_max_n < s.fz_min_n)
    refuse_value(at("fz_max_n"), fmt_number(s.fz_max_n), ">= fz_min_n (" + fmt_number(s.fz_min_n) + ")");
  if (count_points(s) > kMaxPoints)
    refuse_value(at("df_n"), fmt_number(s.df_n),
                 "a spacing giving at most " + std::to_string(kMaxPoints) + " setpoints in the cone");
}

TrajectorySettings parse_trajectory_settings(const toml::table& t, const std::string& prefix) {
  Settings tb(t, prefix);
  TrajectorySettings s;
  s.grid = tb.choice("grid", s.grid, {"cartesian", "cylindrical"});
  s.order = tb.choice("order", s.order, {"serpentine", "shuffled"});
  tb.read(s, kNumbers);
  s.seed = static_cast<uint64_t>(tb.integer("seed", static_cast<int64_t>(s.seed), 0, INT64_MAX));
  s.validation_points = static_cast<int>(tb.integer("validation_points", s.validation_points, 0, kMaxValidationPoints));
  s.validation_seed =
      static_cast<uint64_t>(tb.integer("validation_seed", static_cast<int64_t>(s.validation_seed), 0, INT64_MAX));
  tb.finish();
  validate(s, prefix);
  return s;
}

std::vector<Eigen::Vector3d> cone_grid(const TrajectorySettings& s) {
  validate(s);
  std::vector<Eigen::Vector3d> out;
  for (double fz : levels(s)) {
    const std::vector<Row> rows = level_rows(s, fz);
    if (s.order == "shuffled" || out.empty()) {
      serpentine(rows, false, false, out);
      continue;
    }
    // Of the four serpentines of this level, the one that starts nearest to where the
    // previous level ended (ties: the first), so the step between levels stays small.
    const Eigen::Vector3d last = out.back();
    Row best, cand;
    double best_d = INFINITY;
    for (int v = 0; v < 4; ++v) {
      cand.clear();
      serpentine(rows, (v & 1) != 0, (v & 2) != 0, cand);
      const double d = (cand.front() - last).norm();
      if (d < best_d - kEps) {
        best_d = d;
        best.swap(cand);
      }
    }
    out.insert(out.end(), best.begin(), best.end());
  }
  if (s.order == "shuffled") {
    Rng rng(s.seed);
    for (size_t i = out.size(); i > 1; --i) std::swap(out[i - 1], out[rng.below(i)]);  // Fisher–Yates
  }
  return out;
}

std::vector<Eigen::Vector3d> validation_points(const TrajectorySettings& s) {
  validate(s);
  std::vector<Eigen::Vector3d> out;
  out.reserve(static_cast<size_t>(s.validation_points));
  Rng rng(s.validation_seed);
  const double r_max = cone_radius(s, s.fz_max_n);
  while (out.size() < static_cast<size_t>(s.validation_points)) {
    // Rejection from the bounding box: uniform in the cone's volume.
    const Eigen::Vector3d f(rng.uniform(-r_max, r_max), rng.uniform(-r_max, r_max),
                            rng.uniform(s.fz_min_n, s.fz_max_n));
    if (f.head<2>().norm() <= cone_radius(s, f.z())) out.push_back(f);
  }
  return out;
}

Trajectory::Trajectory(std::vector<Eigen::Vector3d> points, double ramp_s, double hold_s, const Eigen::Vector3d& start,
                       double ramp_rate_max)
    : points_(std::move(points)), ramp_s_(ramp_s), hold_s_(hold_s), start_(start) {
  if (points_.empty()) throw Error("trajectory: no setpoints");
  if (!std::isfinite(ramp_s_) || ramp_s_ < 0) throw Error("trajectory: ramp_s = " + fmt_number(ramp_s_) + ": expected >= 0");
  if (!std::isfinite(hold_s_) || hold_s_ <= 0) throw Error("trajectory: hold_s = " + fmt_number(hold_s_) + ": expected > 0");
  if (!std::isfinite(ramp_rate_max) || ramp_rate_max < 0)
    throw Error("trajectory: ramp_rate_max_n_per_s = " + fmt_number(ramp_rate_max) + ": expected >= 0");
  ramps_.resize(points_.size());
  begin_s_.resize(points_.size() + 1);
  double t = 0;
  for (size_t i = 0; i < points_.size(); ++i) {
    const Eigen::Vector3d& from = i == 0 ? start_ : points_[i - 1];
    double r = ramp_s_;
    if (ramp_rate_max > 0) r = std::max(r, (points_[i] - from).cwiseAbs().maxCoeff() / ramp_rate_max);
    ramps_[i] = r;
    begin_s_[i] = t;
    t += r + hold_s_;
  }
  begin_s_.back() = t;
}

Trajectory::Setpoint Trajectory::setpoint_at(double t) const noexcept {
  Setpoint sp;
  if (!(t >= 0)) {  // before the start (or NaN): the start force
    sp.force_n = start_;
    sp.phase = Phase::ramp;
    sp.index = 0;
    return sp;
  }
  if (t >= duration_s()) {
    sp.force_n = points_.back();
    sp.phase = Phase::done;
    sp.index = static_cast<int>(points_.size());
    sp.phase_elapsed_s = t - duration_s();
    return sp;
  }
  // The last segment that begins at or before t.
  const size_t i = static_cast<size_t>(std::upper_bound(begin_s_.begin(), begin_s_.end() - 1, t) - begin_s_.begin()) - 1;
  const double local = t - begin_s_[i];
  sp.index = static_cast<int>(i);
  if (local < ramps_[i]) {
    const Eigen::Vector3d& from = i == 0 ? start_ : points_[i - 1];
    sp.force_n = from + (local / ramps_[i]) * (points_[i] - from);
    sp.phase = Phase::ramp;
    sp.phase_elapsed_s = local;
  } else {
    sp.force_n = points_[i];
    sp.phase = Phase::hold;
    sp.phase_elapsed_s = local - ramps_[i];
  }
  return sp;
}

double Trajectory::max_rate_n_per_s() const noexcept {
  double rate = 0;
  for (size_t i = 0; i < points_.size(); ++i) {
    const Eigen::Vector3d& from = i == 0 ? start_ : points_[i - 1];
    const double step = (points_[i] - from).cwiseAbs().maxCoeff();
    if (step > 0) rate = std::max(rate, ramps_[i] > 0 ? step / ramps_[i] : INFINITY);
  }
  return rate;
}

Trajectory make_calibration_trajectory(const TrajectorySettings& s) {
  return Trajectory(cone_grid(s), s.ramp_s, s.hold_s, Eigen::Vector3d(0, 0, s.fz_min_n), s.ramp_rate_max_n_per_s);
}

Trajectory make_validation_trajectory(const TrajectorySettings& s) {
  if (s.validation_points <= 0) throw Error("trajectory.validation_points = 0: expected > 0 for a validation run");
  return Trajectory(validation_points(s), s.ramp_s, s.hold_s, Eigen::Vector3d(0, 0, s.fz_min_n),
                    s.ramp_rate_max_n_per_s);
}

std::string describe(const Trajectory& t) {
  const double d = t.duration_s();
  const int min = static_cast<int>(d / 60);
  double longest = 0;
  for (size_t i = 0; i < t.size(); ++i) longest = std::max(longest, t.ramp_s(i));
  char ramps[64];
  if (longest > t.ramp_s() + 1e-9)
    std::snprintf(ramps, sizeof ramps, "%.2g to %.2g s ramps", t.ramp_s(), longest);
  else
    std::snprintf(ramps, sizeof ramps, "%.2g s ramp", t.ramp_s());
  char buf[192];
  std::snprintf(buf, sizeof buf, "%zu setpoints, %d min %.0f s (%s + %.2g s hold each)", t.size(), min, d - 60.0 * min,
                ramps, t.hold_s());
  return buf;
}

}  // namespace nf::haptic
