#include "estimator/saturation.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

#include "common/error.h"

namespace nf {

SaturationMethod parse_saturation_method(const std::string& name) {
  if (name == "none") return SaturationMethod::none;
  if (name == "002" || name == "literal") return SaturationMethod::literal;
  if (name == "force-range") return SaturationMethod::force_range;
  throw Error("saturation method '" + name + "': expected none, 002 or force-range");
}

const char* to_string(SaturationMethod m) {
  switch (m) {
    case SaturationMethod::none: return "none";
    case SaturationMethod::literal: return "002";
    case SaturationMethod::force_range: return "force-range";
  }
  return "?";
}

SaturationRange detect_saturation(std::span<const double> force, std::span<const double> intensity,
                                  double fraction) {
  const Eigen::Index k = Eigen::Index(force.size());
  if (k < 6 || intensity.size() != force.size()) {
    throw Error("detect_saturation: need >= 6 samples of force and intensity, got " +
                std::to_string(force.size()) + " and " + std::to_string(intensity.size()));
  }
  const auto [fmin_it, fmax_it] = std::minmax_element(force.begin(), force.end());
  const double f_min = *fmin_it, f_max = *fmax_it;
  SaturationRange r;
  r.f_lo = f_min, r.f_hi = f_max;
  const auto [pmin_it, pmax_it] = std::minmax_element(intensity.begin(), intensity.end());
  if (!(f_max > f_min)) {
    r.p_lo = *pmin_it, r.p_hi = *pmax_it;
    return r;
  }
  // Fit on z in [-1, 1] so the 5×5 normal equations stay well conditioned.
  const double mid = 0.5 * (f_max + f_min), half = 0.5 * (f_max - f_min);
  Eigen::MatrixXd V(k, 5);
  Eigen::VectorXd y(k);
  for (Eigen::Index i = 0; i < k; ++i) {
    const double z = (force[size_t(i)] - mid) / half;
    V(i, 0) = 1, V(i, 1) = z, V(i, 2) = z * z, V(i, 3) = z * z * z, V(i, 4) = z * z * z * z;
    y(i) = intensity[size_t(i)];
  }
  const Eigen::VectorXd c = V.colPivHouseholderQr().solve(y);
  auto poly = [&c](double z) { return c(0) + z * (c(1) + z * (c(2) + z * (c(3) + z * c(4)))); };
  auto grad = [&c](double z) { return c(1) + z * (2 * c(2) + z * (3 * c(3) + z * 4 * c(4))); };

  constexpr int kGrid = 401;
  std::vector<double> grid(kGrid), value(kGrid), g(kGrid);
  for (int j = 0; j < kGrid; ++j) {
    const double z = -1.0 + 2.0 * j / (kGrid - 1);
    grid[size_t(j)] = mid + half * z;
    value[size_t(j)] = poly(z);
    g[size_t(j)] = grad(z);
  }
  return select_segment(grid, value, g, fraction, *pmin_it, *pmax_it);
}

SaturationRange select_segment(std::span<const double> grid, std::span<const double> value,
                               std::span<const double> gradient, double fraction, double p_min,
                               double p_max) {
  const int n = int(grid.size());
  if (n < 2 || value.size() != grid.size() || gradient.size() != grid.size()) {
    throw Error("select_segment: need >= 2 grid points with a value and a gradient each, got " +
                std::to_string(grid.size()) + ", " + std::to_string(value.size()) + " and " +
                std::to_string(gradient.size()));
  }
  std::vector<double> g(static_cast<size_t>(n));
  int j_max = 0;
  for (int j = 0; j < n; ++j) {
    g[size_t(j)] = std::abs(gradient[size_t(j)]);
    if (g[size_t(j)] > g[size_t(j_max)]) j_max = j;
  }
  SaturationRange r;
  const double limit = fraction * g[size_t(j_max)];
  int j_hi = n - 1, j_lo = 0;
  for (int j = j_max; j < n; ++j) {
    if (g[size_t(j)] < limit) { j_hi = j, r.upper_found = true; break; }
  }
  for (int j = j_max; j >= 0; --j) {
    if (g[size_t(j)] < limit) { j_lo = j, r.lower_found = true; break; }
  }
  r.f_lo = grid[size_t(j_lo)];
  r.f_hi = grid[size_t(j_hi)];
  // Where no limit is found, the pixel's extreme intensity on that side stands in.
  const bool rising = value[size_t(j_hi)] >= value[size_t(j_lo)];
  r.p_lo = r.lower_found ? value[size_t(j_lo)] : (rising ? p_min : p_max);
  r.p_hi = r.upper_found ? value[size_t(j_hi)] : (rising ? p_max : p_min);
  return r;
}

int select_samples(SaturationMethod method, const SaturationRange& range,
                   std::span<const double> force, std::span<const double> intensity,
                   std::vector<uint8_t>& keep) {
  keep.assign(force.size(), 1);
  if (method == SaturationMethod::none) return int(force.size());
  int n = 0;
  const double p_min = std::min(range.p_lo, range.p_hi), p_max = std::max(range.p_lo, range.p_hi);
  for (size_t i = 0; i < force.size(); ++i) {
    const bool in = method == SaturationMethod::literal
                        ? (intensity[i] >= p_min && intensity[i] <= p_max)
                        : (force[i] >= range.f_lo && force[i] <= range.f_hi);
    keep[i] = in ? 1 : 0;
    n += in;
  }
  return n;
}

}  // namespace nf
