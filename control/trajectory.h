#pragma once
// Calibration trajectories (002 §2): force setpoints filling the friction cone
//   fz_min <= fz <= fz_max,   |fs| <= min(mu·fz, fs_max)
// on a Cartesian (x-y-z) or cylindrical (r-θ-z) grid of spacing ΔF, visited by linear
// ramps and holds (002: 0.1 s ramp, 0.4 s hold), plus a held-out validation trajectory of
// random points inside the same cone. Forces in the force frame (docs/force-frame.md), [N].
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <toml++/toml.h>

namespace nf::haptic {

struct TrajectorySettings {
  std::string grid = "cartesian";    // "cartesian" (x-y-z) | "cylindrical" (r-θ-z)
  double df_n = 0.75;                // grid spacing ΔF (and ring spacing). Unit: [N]
  double theta_step_deg = 45;        // cylindrical: angle between points on a ring. Unit: [deg]
  double mu = 0.8;                   // cone slope
  double fz_min_n = 1.0;             // lowest normal-force level. Unit: [N]
  double fz_max_n = 8.0;             // highest normal-force level. Unit: [N]
  double fs_max_n = 3.0;             // shear limit. Unit: [N]
  std::string order = "serpentine";  // "serpentine" (by level, small steps) | "shuffled"
  uint64_t seed = 1;                 // shuffled order
  double ramp_s = 0.1;               // between setpoints. Unit: [s]
  double hold_s = 0.4;               // at each setpoint. Unit: [s]
  double ramp_rate_max_n_per_s = 0;  // > 0: ramps lengthened so no axis changes faster. Unit: [N/s]
  int validation_points = 50;        // held-out random points inside the cone
  uint64_t validation_seed = 2;
};

// Reads and validates a [calibrate.trajectory]-style table. Throws nf::Error naming
// "<prefix>.<key>", the value and what was expected.
TrajectorySettings parse_trajectory_settings(const toml::table& t, const std::string& prefix = "trajectory");
// The same checks on settings made in code (also: the grid must not be empty).
void validate(const TrajectorySettings& s, const std::string& prefix = "trajectory");

// The cone's shear radius at normal force fz: min(mu·fz, fs_max). Unit: [N]
double cone_radius(const TrajectorySettings& s, double fz_n) noexcept;
// Whether f is inside the cone of s (within tol [N]).
bool inside_cone(const TrajectorySettings& s, const Eigen::Vector3d& f_n, double tol_n = 1e-9) noexcept;

// The grid points in visiting order.
std::vector<Eigen::Vector3d> cone_grid(const TrajectorySettings& s);
// validation_points random points, uniform in the cone's volume (validation_seed).
std::vector<Eigen::Vector3d> validation_points(const TrajectorySettings& s);

class Trajectory {
 public:
  enum class Phase : uint8_t { ramp, hold, done };
  struct Setpoint {
    Eigen::Vector3d force_n{Eigen::Vector3d::Zero()};  // desired force. Unit: [N]
    Phase phase{Phase::done};
    int index{};              // the setpoint being ramped to or held; size() when done
    double phase_elapsed_s{}; // time since this phase began. Unit: [s]
  };

  // Ramps from `start` to points[0], holds, ramps to points[1], ... Each ramp takes ramp_s,
  // or longer where ramp_rate_max_n_per_s > 0 and the step would change an axis faster;
  // each hold takes hold_s. Throws nf::Error for empty points or bad durations.
  Trajectory(std::vector<Eigen::Vector3d> points, double ramp_s, double hold_s,
             const Eigen::Vector3d& start_n = Eigen::Vector3d::Zero(), double ramp_rate_max_n_per_s = 0);

  // The setpoint t [s] after the start. Before 0: the start force, ramping; from
  // duration_s(): the last point, done. Real-time safe (a binary search, no allocation).
  Setpoint setpoint_at(double t_s) const noexcept;

  double duration_s() const noexcept { return begin_s_.back(); }
  size_t size() const noexcept { return points_.size(); }
  const std::vector<Eigen::Vector3d>& points() const noexcept { return points_; }
  double ramp_s() const noexcept { return ramp_s_; }       // the shortest ramp
  double hold_s() const noexcept { return hold_s_; }
  double ramp_s(size_t i) const noexcept { return ramps_[i]; }  // setpoint i's ramp. Unit: [s]
  // When setpoint i's hold begins. Unit: [s]
  double hold_start_s(size_t i) const noexcept { return begin_s_[i] + ramps_[i]; }
  // The steepest ramp on any one axis: max over i, a of |p_i,a − p_i−1,a| / ramp_i (p_−1 the
  // start). A controller whose per-axis setpoint rate limit is below this lags on those
  // ramps. Unit: [N/s]
  double max_rate_n_per_s() const noexcept;

 private:
  std::vector<Eigen::Vector3d> points_;
  std::vector<double> ramps_;    // per setpoint. Unit: [s]
  std::vector<double> begin_s_;  // when setpoint i's ramp begins; begin_s_[n] = duration. Unit: [s]
  double ramp_s_;
  double hold_s_;
  Eigen::Vector3d start_;
};

// The calibration trajectory (cone_grid), starting from (0, 0, fz_min): the contact preload.
Trajectory make_calibration_trajectory(const TrajectorySettings& s);
// The held-out validation trajectory (validation_points), same ramp and hold.
Trajectory make_validation_trajectory(const TrajectorySettings& s);

// "366 setpoints, 3 min 3 s (0.1 s ramp + 0.4 s hold each)", shown before a run starts.
std::string describe(const Trajectory& t);

}  // namespace nf::haptic
