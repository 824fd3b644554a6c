#include "estimator/response_curve.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include <Eigen/Dense>

#include "common/error.h"

namespace nf {

namespace {

// 1 / (1 + e^t) without overflow for large |t|.
double logistic_neg(double t) {
  if (t > 0) {
    const double e = std::exp(-t);
    return e / (1 + e);
  }
  return 1 / (1 + std::exp(t));
}

void check_samples(const char* what, std::span<const double> force, std::span<const double> intensity) {
  if (force.size() < 6 || intensity.size() != force.size()) {
    throw Error(std::string(what) + ": need >= 6 samples of force and intensity, got " +
                std::to_string(force.size()) + " and " + std::to_string(intensity.size()));
  }
}

// Sigmoid on z = (f − mid) / half in [−1, 1]: θ = (a, b, c_z, x0_z).
using Theta = Eigen::Vector4d;

double sigmoid_sse(const Theta& th, const std::vector<double>& z, std::span<const double> y) {
  double sse = 0;
  for (size_t i = 0; i < z.size(); ++i) {
    const double e = y[i] - (th(0) + th(1) * logistic_neg(th(2) * (z[i] - th(3))));
    sse += e * e;
  }
  return sse;
}

// Start values from the binned, smoothed curve: x0 at its steepest step, b its span with
// the sign of the response (b < 0 rising, c > 0), c from the steepest slope (the sigmoid's
// maximum slope is |b| c / 4), a so that the curve passes through the smoothed value at x0.
Theta sigmoid_start(const std::vector<double>& z, std::span<const double> y) {
  const int nb = std::clamp(int(z.size()) / 20, 5, 40);
  std::vector<double> sz(size_t(nb), 0), sy(size_t(nb), 0), cnt(size_t(nb), 0);
  for (size_t i = 0; i < z.size(); ++i) {
    const int j = std::clamp(int((z[i] + 1) * 0.5 * nb), 0, nb - 1);
    sz[size_t(j)] += z[i], sy[size_t(j)] += y[i], cnt[size_t(j)] += 1;
  }
  std::vector<double> zc, ym;
  for (int j = 0; j < nb; ++j) {
    if (cnt[size_t(j)] == 0) continue;
    zc.push_back(sz[size_t(j)] / cnt[size_t(j)]);
    ym.push_back(sy[size_t(j)] / cnt[size_t(j)]);
  }
  // 3-point moving average over the occupied bins (2-point at the ends).
  const size_t m = ym.size();
  std::vector<double> ys(m);
  for (size_t j = 0; j < m; ++j) {
    const size_t lo = j == 0 ? 0 : j - 1, hi = std::min(m - 1, j + 1);
    double s = 0;
    for (size_t t = lo; t <= hi; ++t) s += ym[t];
    ys[j] = s / double(hi - lo + 1);
  }
  Theta th(ys.empty() ? 0.0 : ys[0], 0, 1, 0);
  if (m < 2) return th;
  size_t j_best = 0;
  double s_best = 0;
  for (size_t j = 0; j + 1 < m; ++j) {
    const double s = (ys[j + 1] - ys[j]) / (zc[j + 1] - zc[j]);
    if (std::abs(s) > std::abs(s_best)) s_best = s, j_best = j;
  }
  const auto [lo_it, hi_it] = std::minmax_element(ys.begin(), ys.end());
  const double span = std::max(*hi_it - *lo_it, 1e-12);
  const double b = s_best > 0 ? -span : span;
  const double x0 = 0.5 * (zc[j_best] + zc[j_best + 1]);
  const double y0 = 0.5 * (ys[j_best] + ys[j_best + 1]);
  th << y0 - 0.5 * b, b, std::clamp(4 * std::abs(s_best) / span, 0.5, 500.0), x0;
  return th;
}

// (a, b, c, x0) and (a + b, −b, −c, x0) are the same curve; keep c >= 0.
void canonical(Theta& th) {
  if (th(2) < 0) th(0) += th(1), th(1) = -th(1), th(2) = -th(2);
}

}  // namespace

ResponseCurve parse_response_curve(const std::string& name) {
  if (name == "poly4") return ResponseCurve::poly4;
  if (name == "sigmoid") return ResponseCurve::sigmoid;
  if (name == "lwls") return ResponseCurve::lwls;
  throw Error("response curve '" + name + "': expected poly4, sigmoid or lwls");
}

const char* to_string(ResponseCurve c) {
  switch (c) {
    case ResponseCurve::poly4: return "poly4";
    case ResponseCurve::sigmoid: return "sigmoid";
    case ResponseCurve::lwls: return "lwls";
  }
  return "?";
}

double SigmoidFit::value(double x) const { return a + b * logistic_neg(c * (x - x0)); }

double SigmoidFit::gradient(double x) const {
  const double s = logistic_neg(c * (x - x0));
  return -b * c * s * (1 - s);
}

SigmoidFit fit_sigmoid(std::span<const double> force, std::span<const double> intensity) {
  check_samples("fit_sigmoid", force, intensity);
  const size_t k = force.size();
  SigmoidFit out;
  const auto [pmin_it, pmax_it] = std::minmax_element(intensity.begin(), intensity.end());
  const auto [fmin_it, fmax_it] = std::minmax_element(force.begin(), force.end());
  double mean = 0;
  for (double v : intensity) mean += v;
  mean /= double(k);
  auto rms_of = [&](double sse) { return std::sqrt(sse / double(k)); };
  if (*pmax_it - *pmin_it <= kFlatChange) {
    out.flat = out.converged = true;
    out.a = mean, out.x0 = 0.5 * (*fmin_it + *fmax_it);
    double sse = 0;
    for (double v : intensity) sse += (v - mean) * (v - mean);
    out.rms = rms_of(sse);
    return out;
  }
  if (!(*fmax_it > *fmin_it)) {  // one force: no curve to fit
    out.a = mean;
    return out;
  }
  // Fit in z = (f − mid) / half, so c and x0 are O(1) and the 4×4 system well scaled.
  const double mid = 0.5 * (*fmax_it + *fmin_it), half = 0.5 * (*fmax_it - *fmin_it);
  std::vector<double> z(k);
  for (size_t i = 0; i < k; ++i) z[i] = (force[i] - mid) / half;

  Theta th = sigmoid_start(z, intensity);
  double sse = sigmoid_sse(th, z, intensity);
  double lambda = 1e-3;
  constexpr int kMaxIterations = 200;
  Eigen::Matrix4d jtj;
  Eigen::Vector4d jtr;
  int it = 0;
  for (; it < kMaxIterations && !out.converged; ++it) {
    // Jacobian of h: [1, s, −b s(1−s)(z−x0), b c s(1−s)].
    jtj.setZero(), jtr.setZero();
    for (size_t i = 0; i < k; ++i) {
      const double dz = z[i] - th(3), s = logistic_neg(th(2) * dz), q = th(1) * s * (1 - s);
      const Eigen::Vector4d j(1, s, -q * dz, q * th(2));
      jtj.selfadjointView<Eigen::Lower>().rankUpdate(j);
      jtr += j * (intensity[i] - th(0) - th(1) * s);
    }
    jtj.triangularView<Eigen::StrictlyUpper>() = jtj.transpose();
    const double diag_max = jtj.diagonal().maxCoeff();
    bool accepted = false;
    while (!accepted) {
      Eigen::Matrix4d a = jtj;
      a.diagonal() += lambda * jtj.diagonal() + Eigen::Vector4d::Constant(1e-15 * diag_max);
      const Theta step = a.ldlt().solve(jtr);
      Theta next = th + step;
      const double sse_next = step.allFinite() ? sigmoid_sse(next, z, intensity) : HUGE_VAL;
      if (sse_next < sse) {
        accepted = true;
        canonical(next);
        const bool small = sse - sse_next <= 1e-10 * sse ||
                           step.norm() <= 1e-10 * (1 + th.norm());
        th = next, sse = sse_next;
        lambda = std::max(lambda / 3, 1e-12);
        out.converged = small;
      } else if ((lambda *= 8) > 1e10) {
        // No step lowers the SSE: at a minimum to rounding when the residual is at the
        // rounding floor or the gradient is orthogonal to every Jacobian column.
        bool flat_gradient = true;
        for (int p = 0; p < 4; ++p) {
          flat_gradient &= std::abs(jtr(p)) <= 1e-4 * std::sqrt(jtj(p, p) * sse);
        }
        out.converged = sse <= 1e-24 * double(k) || flat_gradient;
        break;
      }
    }
    if (!accepted) break;
  }
  canonical(th);
  out.iterations = it;
  out.a = th(0), out.b = th(1), out.c = th(2) / half, out.x0 = mid + half * th(3);
  out.rms = rms_of(sse);
  // Degenerate fits: the steepest point far outside the sweep (a, b then trade off
  // without bound), a step sharper than 1/1000 of the half-span, or a curve spanning
  // 100 times the data.
  if (!th.allFinite() || std::abs(th(3)) > 4 || th(2) > 1e3 ||
      std::abs(th(1)) > 100 * (*pmax_it - *pmin_it)) {
    out.converged = false;
  }
  return out;
}

LwlsSmoother::LwlsSmoother(std::span<const double> force, std::vector<double> query,
                           double kernel_width, double d)
    : query_(std::move(query)) {
  if (force.empty() || query_.empty()) throw Error("LWLS: need at least one force and one query point");
  if (!(kernel_width > 0) || !(d > 0)) {
    throw Error("LWLS: kernel width " + std::to_string(kernel_width) + " N and D " +
                std::to_string(d) + ": both must be > 0");
  }
  const Eigen::Index k = Eigen::Index(force.size()), nq = Eigen::Index(query_.size());
  const double scale = d / (kernel_width * kernel_width);
  w_.resize(nq, k), wd_.resize(nq, k);
  for (Eigen::Index t = 0; t < k; ++t) {
    for (Eigen::Index q = 0; q < nq; ++q) {
      const double dist = force[size_t(t)] - query_[size_t(q)];
      w_(q, t) = std::exp(-scale * dist * dist);
      wd_(q, t) = w_(q, t) * dist;
    }
  }
  s0_ = w_.rowwise().sum();
  s1_ = wd_.rowwise().sum();
  s2_.resize(nq);
  ok_.resize(size_t(nq));
  for (Eigen::Index q = 0; q < nq; ++q) {
    double s2 = 0;
    for (Eigen::Index t = 0; t < k; ++t) {
      const double dist = force[size_t(t)] - query_[size_t(q)];
      s2 += wd_(q, t) * dist;
    }
    s2_(q) = s2;
    // A line needs weighted forces that spread: weighted variance above (1e-6 K_w)².
    const double var = s0_(q) > 0 ? s2 / s0_(q) - (s1_(q) / s0_(q)) * (s1_(q) / s0_(q)) : 0;
    ok_[size_t(q)] = s0_(q) > 1e-300 && var > 1e-12 * kernel_width * kernel_width;
  }
}

LwlsCurve LwlsSmoother::apply(std::span<const double> intensity) const {
  if (Eigen::Index(intensity.size()) != w_.cols()) {
    throw Error("LWLS: " + std::to_string(intensity.size()) + " intensities for " +
                std::to_string(w_.cols()) + " forces");
  }
  const Eigen::Map<const Eigen::VectorXd> y(intensity.data(), Eigen::Index(intensity.size()));
  const Eigen::VectorXd t0 = w_ * y, t1 = wd_ * y;
  LwlsCurve c;
  c.f = query_;
  c.value.resize(query_.size()), c.gradient.resize(query_.size());
  // Weighted least squares of y = α + β (f − q) at each query q: α the curve, β its slope.
  for (size_t q = 0; q < query_.size(); ++q) {
    const Eigen::Index i = Eigen::Index(q);
    if (ok_[q]) {
      const double det = s0_(i) * s2_(i) - s1_(i) * s1_(i);
      c.gradient[q] = (s0_(i) * t1(i) - s1_(i) * t0(i)) / det;
      c.value[q] = (s2_(i) * t0(i) - s1_(i) * t1(i)) / det;
    } else {
      // No local line (a gap in the forces several K_w wide): the weighted mean, no slope.
      c.gradient[q] = 0;
      c.value[q] = s0_(i) > 0 ? t0(i) / s0_(i) : y.mean();
    }
  }
  return c;
}

namespace {
std::vector<double> even_grid(double lo, double hi, int n) {
  std::vector<double> g(static_cast<size_t>(n));
  for (int j = 0; j < n; ++j) g[size_t(j)] = lo + (hi - lo) * j / (n - 1);
  return g;
}

// Zeroes the gradient of a curve that does not change over the sweep (no limit found).
void flatten_if_flat(std::vector<double>& gradient, double f_span) {
  double g_max = 0;
  for (double g : gradient) g_max = std::max(g_max, std::abs(g));
  if (g_max * f_span <= kFlatChange) std::fill(gradient.begin(), gradient.end(), 0.0);
}
}  // namespace

LwlsCurve lwls_curve(std::span<const double> force, std::span<const double> intensity,
                     std::vector<double> query, double kernel_width, double d) {
  if (query.empty() && !force.empty()) {
    const auto [lo, hi] = std::minmax_element(force.begin(), force.end());
    query = even_grid(*lo, *hi, kLwlsQueries);
  }
  return LwlsSmoother(force, std::move(query), kernel_width, d).apply(intensity);
}

SaturationDetector::SaturationDetector(ResponseCurve curve, std::span<const double> force,
                                       double fraction)
    : curve_(curve), force_(force.begin(), force.end()), fraction_(fraction) {
  if (force.size() < 6) {
    throw Error("detect_saturation: need >= 6 samples of force, got " + std::to_string(force.size()));
  }
  const auto [lo, hi] = std::minmax_element(force_.begin(), force_.end());
  if (curve_ == ResponseCurve::lwls && *hi > *lo) {
    lwls_ = std::make_unique<LwlsSmoother>(force_, even_grid(*lo, *hi, kLwlsQueries));
  }
}

SaturationRange SaturationDetector::detect(std::span<const double> intensity) const {
  check_samples("detect_saturation", force_, intensity);
  const auto [flo, fhi] = std::minmax_element(force_.begin(), force_.end());
  // poly4, and one force only (nothing to fit; detect_saturation returns the full range).
  if (curve_ == ResponseCurve::poly4 || !(*fhi > *flo)) {
    return detect_saturation(force_, intensity, fraction_);
  }
  const auto [pmin, pmax] = std::minmax_element(intensity.begin(), intensity.end());
  const double f_span = *fhi - *flo;
  if (curve_ == ResponseCurve::lwls) {
    LwlsCurve c = lwls_->apply(intensity);
    flatten_if_flat(c.gradient, f_span);
    return select_segment(c.f, c.value, c.gradient, fraction_, *pmin, *pmax);
  }
  const SigmoidFit s = fit_sigmoid(force_, intensity);
  if (!s.converged) {
    ++fallbacks_;
    return detect_saturation(force_, intensity, fraction_);
  }
  // The same 401-point grid as poly4, the sigmoid's analytic gradient on it.
  constexpr int kGrid = 401;
  const std::vector<double> grid = even_grid(*flo, *fhi, kGrid);
  std::vector<double> value(kGrid), gradient(kGrid);
  for (size_t j = 0; j < grid.size(); ++j) value[j] = s.value(grid[j]), gradient[j] = s.gradient(grid[j]);
  flatten_if_flat(gradient, f_span);
  return select_segment(grid, value, gradient, fraction_, *pmin, *pmax);
}

SaturationRange detect_saturation(ResponseCurve curve, std::span<const double> force,
                                  std::span<const double> intensity, double fraction) {
  if (curve == ResponseCurve::poly4) return detect_saturation(force, intensity, fraction);
  return SaturationDetector(curve, force, fraction).detect(intensity);
}

}  // namespace nf
