// Friction-cone calibration trajectories (002 §2) and the desired-force schedule.
#include <algorithm>
#include <cmath>
#include <string>

#include "common/error.h"
#include "tools/phantom/phantom.h"
#include "tools/phantom/rng.h"

namespace nf::phantom {
namespace {

constexpr double kPi = 3.14159265358979323846;

double shear_limit(double fz, const TrajectoryOptions& o) {
  return std::min(o.mu * std::max(fz, 0.0), o.fs_max);
}

void shuffle(std::vector<Eigen::Vector3d>& v, std::mt19937_64& g) {
  for (size_t i = v.size(); i > 1; --i) std::swap(v[i - 1], v[detail::below(g, i)]);
}

// The full grid in serpentine order.
std::vector<Eigen::Vector3d> grid(const TrajectoryOptions& o, double df) {
  std::vector<Eigen::Vector3d> out;
  const double eps = 1e-9;
  const int levels = static_cast<int>(std::floor((o.fz_max - o.fz_min) / df + eps)) + 1;
  for (int li = 0; li < levels; ++li) {
    const double fz = o.fz_min + li * df;
    const double rmax = shear_limit(fz, o) + eps;
    const bool reverse_level = li % 2 == 1;
    std::vector<Eigen::Vector3d> level;
    if (o.kind == TrajectoryKind::Cartesian) {
      const int n = static_cast<int>(std::floor(rmax / df));
      int row = 0;
      for (int iy = -n; iy <= n; ++iy) {
        std::vector<Eigen::Vector3d> r;
        for (int ix = -n; ix <= n; ++ix) {
          const double fx = ix * df, fy = iy * df;
          if (std::hypot(fx, fy) <= rmax) r.emplace_back(fx, fy, fz);
        }
        if (r.empty()) continue;
        if (row++ % 2 == 1) std::reverse(r.begin(), r.end());
        level.insert(level.end(), r.begin(), r.end());
      }
    } else {
      const int rings = static_cast<int>(std::floor(rmax / df));
      for (int j = 0; j <= rings; ++j) {
        const double r = j * df;
        const int n_theta = j == 0 ? 1 : std::max(1, static_cast<int>(std::lround(2 * kPi * r / df)));
        for (int m = 0; m < n_theta; ++m) {
          const double th = 2 * kPi * m / n_theta;
          level.emplace_back(r * std::cos(th), r * std::sin(th), fz);
        }
      }
    }
    if (reverse_level) std::reverse(level.begin(), level.end());
    out.insert(out.end(), level.begin(), level.end());
  }
  return out;
}

// Greedy nearest-neighbour path from the lowest-fz point: small steps between
// random setpoints (the "serpentine" order of a random set).
std::vector<Eigen::Vector3d> nearest_neighbour_tour(std::vector<Eigen::Vector3d> pts) {
  std::vector<Eigen::Vector3d> out;
  if (pts.empty()) return out;
  out.reserve(pts.size());
  size_t cur = 0;
  for (size_t i = 1; i < pts.size(); ++i)
    if (pts[i].z() < pts[cur].z()) cur = i;
  while (true) {
    out.push_back(pts[cur]);
    pts[cur] = pts.back();
    pts.pop_back();
    if (pts.empty()) break;
    const Eigen::Vector3d& last = out.back();
    size_t best = 0;
    for (size_t i = 1; i < pts.size(); ++i)
      if ((pts[i] - last).squaredNorm() < (pts[best] - last).squaredNorm()) best = i;
    cur = best;
  }
  return out;
}

void check(const TrajectoryOptions& o) {
  auto bad = [](const std::string& m) { throw nf::Error("phantom: " + m); };
  if (!(o.df >= 0.05 && o.df <= 20)) bad("--df must be within [0.05, 20] N");
  if (!(o.mu > 0 && o.mu <= 5)) bad("--mu must be within (0, 5]");
  if (!(o.fz_min >= 0)) bad("--fz-min must be >= 0 N");
  if (!(o.fz_max > o.fz_min && o.fz_max <= 100)) bad("--fz-max must be > --fz-min and <= 100 N");
  if (!(o.fs_max >= 0 && o.fs_max <= 100)) bad("--fs-max must be within [0, 100] N");
  if (o.points < 0 || o.points > 1'000'000) bad("--points must be within [0, 1000000]");
  if (!(o.hold_s > 0 && o.hold_s <= 60)) bad("--hold must be within (0, 60] s");
  if (!(o.ramp_s >= 0 && o.ramp_s <= 60)) bad("--ramp must be within [0, 60] s");
  if (!(o.lead_in_s >= 0 && o.tail_s >= 0)) bad("lead-in and tail must be >= 0 s");
}

// A band-limited signal in (-1, 1): four sinusoids with log-uniform frequencies in
// [lo, hi], amplitudes falling as 1/sqrt(f), softly bounded by tanh.
struct Band {
  std::array<double, 4> amp{}, freq{}, phase{};
  double scale = 1;
  Band(std::mt19937_64& g, double lo, double hi) {
    double ss = 0;
    for (size_t j = 0; j < 4; ++j) {
      freq[j] = std::exp(detail::uniform(g, std::log(lo), std::log(hi)));
      amp[j] = detail::uniform(g, 0.6, 1.0) / std::sqrt(freq[j]);
      phase[j] = detail::uniform(g, 0, 2 * kPi);
      ss += amp[j] * amp[j] / 2;
    }
    scale = 1.0 / (1.3 * std::sqrt(ss));
  }
  double at(double t) const {
    double v = 0;
    for (size_t j = 0; j < 4; ++j) v += amp[j] * std::sin(2 * kPi * freq[j] * t + phase[j]);
    return std::tanh(v * scale);
  }
};

}  // namespace

Schedule smooth_schedule(const TrajectoryOptions& o, uint64_t seed) {
  check(o);
  if (!(o.duration_s >= 2 && o.duration_s <= 3600))
    throw nf::Error("phantom: --duration must be within [2, 3600] s, got " + std::to_string(o.duration_s));
  if (!(o.f_lo_hz > 0 && o.f_hi_hz > o.f_lo_hz && o.f_hi_hz <= 20))
    throw nf::Error("phantom: --band " + std::to_string(o.f_lo_hz) + ":" + std::to_string(o.f_hi_hz) +
                    " Hz, expected 0 < LO < HI <= 20 Hz");
  std::mt19937_64 g(detail::derive_seed(seed, 0x5300ULL));
  const Band bz(g, o.f_lo_hz, o.f_hi_hz), bx(g, o.f_lo_hz, o.f_hi_hz), by(g, o.f_lo_hz, o.f_hi_hz);
  const double range = o.fz_max - o.fz_min;
  const double fz_lo = o.fz_min + 0.08 * range, fz_hi = o.fz_min + 0.80 * range;
  const double fade = 1.0;  // contact made and released over 1 s
  const double t0 = o.lead_in_s, t1 = t0 + o.duration_s, end = t1 + o.tail_s;
  std::vector<Schedule::Knot> knots;
  const double dt = 0.01;
  const auto n = static_cast<int64_t>(std::ceil((t1 - t0) / dt));
  knots.push_back({0.0, Eigen::Vector3d::Zero()});
  for (int64_t i = 0; i <= n; ++i) {
    const double t = std::min(t1, t0 + static_cast<double>(i) * dt), u = t - t0;
    const double env = std::min({1.0, u / fade, (t1 - t) / fade});
    const double e = env * env * (3 - 2 * env);
    const double fz = e * (fz_lo + (fz_hi - fz_lo) * (0.5 + 0.5 * bz.at(u)));
    const double lim = 0.9 * shear_limit(fz, o);
    Eigen::Vector3d f(0.8 * lim * bx.at(u), 0.8 * lim * by.at(u), fz);
    const double fs = std::hypot(f.x(), f.y());
    if (fs > lim && fs > 0) f.head<2>() *= lim / fs;
    knots.push_back({t, f});
  }
  knots.push_back({end, Eigen::Vector3d::Zero()});
  return Schedule(std::move(knots), {}, {});
}

bool inside_cone(const Eigen::Vector3d& f, const TrajectoryOptions& o, double tol) {
  if (f.z() < o.fz_min - tol || f.z() > o.fz_max + tol) return false;
  return std::hypot(f.x(), f.y()) <= shear_limit(f.z(), o) + tol;
}

SetpointPlan plan_setpoints(const TrajectoryOptions& o, uint64_t seed) {
  check(o);
  if (o.kind == TrajectoryKind::Smooth) return {};  // no setpoints: smooth_schedule
  std::mt19937_64 g(detail::derive_seed(seed, 0x7a0ULL));
  SetpointPlan plan;
  if (o.kind == TrajectoryKind::Random) {
    const int n = o.points > 0 ? o.points : 200;
    const double smax = shear_limit(o.fz_max, o);
    while (static_cast<int>(plan.points.size()) < n) {
      const Eigen::Vector3d f(detail::uniform(g, -smax, smax), detail::uniform(g, -smax, smax),
                              detail::uniform(g, o.fz_min, o.fz_max));
      if (inside_cone(f, o, 0)) plan.points.push_back(f);
    }
    if (o.order == Order::Serpentine) plan.points = nearest_neighbour_tour(plan.points);
    plan.grid_size = plan.points.size();
    return plan;
  }
  double df = o.df;
  std::vector<Eigen::Vector3d> full = grid(o, df);
  if (o.points > 0) {
    const auto want = static_cast<size_t>(o.points);
    while (full.size() < want) {
      df *= 0.97;
      if (df < 0.01) throw nf::Error("phantom: cannot fit --points in this cone");
      full = grid(o, df);
    }
    std::vector<Eigen::Vector3d> sub;
    sub.reserve(want);
    for (size_t i = 0; i < want; ++i) sub.push_back(full[i * full.size() / want]);
    plan.points = std::move(sub);
  } else {
    plan.points = full;
  }
  plan.df_used = df;
  plan.grid_size = full.size();
  if (o.order == Order::Shuffled) shuffle(plan.points, g);
  return plan;
}

std::vector<Eigen::Vector3d> make_setpoints(const TrajectoryOptions& opt, uint64_t seed) {
  return plan_setpoints(opt, seed).points;
}

std::string to_string(TrajectoryKind k) {
  switch (k) {
    case TrajectoryKind::Cartesian: return "cartesian";
    case TrajectoryKind::Cylindrical: return "cylindrical";
    case TrajectoryKind::Random: return "random";
    case TrajectoryKind::Smooth: return "smooth";
  }
  return "?";
}
std::string to_string(Order o) { return o == Order::Serpentine ? "serpentine" : "shuffled"; }
std::string to_string(FrameMode m) { return m == FrameMode::HoldEnd ? "hold-end" : "all"; }

// ---------------------------------------------------------------------------------

Schedule::Schedule(const std::vector<Eigen::Vector3d>& setpoints, double lead_in_s, double ramp_s,
                   double hold_s, double tail_s)
    : setpoints_(setpoints) {
  Eigen::Vector3d prev = Eigen::Vector3d::Zero();
  double t = lead_in_s;
  knots_.push_back({0.0, prev});
  knots_.push_back({t, prev});
  for (const auto& f : setpoints_) {
    t += ramp_s;
    knots_.push_back({t, f});
    holds_.push_back({t, t + hold_s});
    t += hold_s;
    knots_.push_back({t, f});
    prev = f;
  }
  t += ramp_s;
  knots_.push_back({t, Eigen::Vector3d::Zero()});
  knots_.push_back({t + tail_s, Eigen::Vector3d::Zero()});
}

Schedule::Schedule(std::vector<Knot> knots, std::vector<Eigen::Vector3d> setpoints,
                   std::vector<Hold> holds)
    : knots_(std::move(knots)), setpoints_(std::move(setpoints)), holds_(std::move(holds)) {
  if (knots_.empty()) throw nf::Error("phantom: schedule without knots");
  if (holds_.size() != setpoints_.size()) throw nf::Error("phantom: one hold per setpoint");
  for (size_t i = 1; i < knots_.size(); ++i)
    if (knots_[i].t_s < knots_[i - 1].t_s) throw nf::Error("phantom: schedule knots out of order");
}

double Schedule::duration_s() const { return knots_.back().t_s; }

Eigen::Vector3d Schedule::at(double t) const {
  // First knot strictly after t.
  auto it = std::upper_bound(knots_.begin(), knots_.end(), t,
                             [](double v, const Knot& k) { return v < k.t_s; });
  if (it == knots_.begin()) return knots_.front().f;
  if (it == knots_.end()) return knots_.back().f;
  const Knot& b = *it;
  const Knot& a = *(it - 1);
  const double span = b.t_s - a.t_s;
  if (span <= 0) return b.f;
  const double w = (t - a.t_s) / span;
  return a.f + w * (b.f - a.f);
}

}  // namespace nf::phantom
