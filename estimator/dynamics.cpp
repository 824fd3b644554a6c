#include "estimator/dynamics.h"

#include <algorithm>
#include <cmath>
#include <string>

#include <Eigen/Dense>

#include "common/error.h"

namespace nf {

namespace {

void check_times(const std::vector<double>& t, Eigen::Index rows, const char* what) {
  if (Eigen::Index(t.size()) != rows) {
    throw Error(std::string(what) + ": " + std::to_string(t.size()) + " times for " +
                std::to_string(rows) + " samples");
  }
  for (size_t i = 1; i < t.size(); ++i) {
    if (!(t[i] > t[i - 1])) throw Error(std::string(what) + ": times are not strictly increasing");
  }
}

using Vec2 = Eigen::Vector2d;
using Mat2 = Eigen::Matrix2d;

// The per-axis transition over h seconds (see dynamics.h).
struct Step {
  Mat2 A, Q;
};
Step transition(double h, double tau, double q) {
  const double alpha = std::exp(-h / tau), b = 1.0 - alpha;
  Step s;
  s.A << 1.0, 0.0, b, alpha;
  s.Q << 1.0, b, b, b * b;
  s.Q *= q * h;
  return s;
}

// Start of a stream: s and f both at the measurement; f − s is unknown with the spread a
// random walk of intensity q keeps behind a lag τ (stationary variance q τ / 2).
void start(double z, double r, double tau, double q, Vec2& x, Mat2& P) {
  x << z, z;
  P << r + 0.5 * q * tau, r, r, r;
}

void kalman_update(double z, double r, Vec2& x, Mat2& P) {
  const double S = P(1, 1) + r;
  const Vec2 K = P.col(1) / S;
  x += K * (z - x(1));
  P -= K * P.row(1);
  P = 0.5 * (P + P.transpose()).eval();
}

}  // namespace

Eigen::MatrixXd lag_first_order(const std::vector<double>& t_s,
                                const Eigen::Ref<const Eigen::MatrixXd>& x, double tau_s) {
  check_times(t_s, x.rows(), "lag_first_order");
  if (!(tau_s >= 0)) throw Error("lag_first_order: τ must be >= 0");
  Eigen::MatrixXd y = x;
  if (tau_s == 0 || x.rows() == 0) return y;
  for (Eigen::Index i = 1; i < x.rows(); ++i) {
    const double h = t_s[size_t(i)] - t_s[size_t(i - 1)];
    const double alpha = std::exp(-h / tau_s);
    // τ y' = x − y with x = x0 + m t:  y(h) = x1 − τ m + (y0 − x0 + τ m) α
    const Eigen::RowVectorXd m = (x.row(i) - x.row(i - 1)) / h;
    y.row(i) = x.row(i) - tau_s * m + (y.row(i - 1) - x.row(i - 1) + tau_s * m) * alpha;
  }
  return y;
}

Eigen::MatrixXd lagged_at(const std::vector<double>& t_s, const Eigen::Ref<const Eigen::MatrixXd>& x, double tau_s,
                          const std::vector<double>& t_query) {
  return interpolate_rows(t_s, lag_first_order(t_s, x, tau_s), t_query);
}

Eigen::MatrixXd interpolate_rows(const std::vector<double>& t_s,
                                 const Eigen::Ref<const Eigen::MatrixXd>& Y,
                                 const std::vector<double>& t_query) {
  check_times(t_s, Y.rows(), "interpolate_rows");
  if (Y.rows() == 0) throw Error("interpolate_rows: no samples");
  Eigen::MatrixXd out(Eigen::Index(t_query.size()), Y.cols());
  for (size_t q = 0; q < t_query.size(); ++q) {
    const double t = t_query[q];
    const auto it = std::upper_bound(t_s.begin(), t_s.end(), t);
    if (it == t_s.begin()) {
      out.row(Eigen::Index(q)) = Y.row(0);
    } else if (it == t_s.end()) {
      out.row(Eigen::Index(q)) = Y.row(Y.rows() - 1);
    } else {
      const Eigen::Index j = Eigen::Index(it - t_s.begin());
      const double w = (t - t_s[size_t(j - 1)]) / (t_s[size_t(j)] - t_s[size_t(j - 1)]);
      out.row(Eigen::Index(q)) = (1.0 - w) * Y.row(j - 1) + w * Y.row(j);
    }
  }
  return out;
}

TauEstimate estimate_tau(const std::vector<double>& grid, const std::function<double(double)>& score) {
  if (grid.size() < 3) throw Error("estimate_tau: the τ grid needs at least 3 points");
  for (size_t i = 1; i < grid.size(); ++i) {
    if (!(grid[i] > grid[i - 1])) throw Error("estimate_tau: the τ grid is not increasing");
  }
  TauEstimate e;
  e.grid = grid;
  for (double tau : grid) {
    const double s = score(tau);
    if (!std::isfinite(s)) throw Error("estimate_tau: score is not finite at τ = " + std::to_string(tau));
    e.score.push_back(s);
  }
  const size_t b = size_t(std::min_element(e.score.begin(), e.score.end()) - e.score.begin());
  e.tau_s = grid[b];
  if (b == 0 || b + 1 == grid.size()) return e;
  // Vertex of the parabola through (x0,y0), (x1,y1), (x2,y2).
  const double x0 = grid[b - 1], x1 = grid[b], x2 = grid[b + 1];
  const double y0 = e.score[b - 1], y1 = e.score[b], y2 = e.score[b + 1];
  const double num = (x1 - x0) * (x1 - x0) * (y1 - y2) - (x1 - x2) * (x1 - x2) * (y1 - y0);
  const double den = (x1 - x0) * (y1 - y2) - (x1 - x2) * (y1 - y0);
  if (den != 0) e.tau_s = std::clamp(x1 - 0.5 * num / den, x0, x2);
  return e;
}

Eigen::Vector3d random_walk_intensity(const std::vector<double>& t_s,
                                      const Eigen::Ref<const Eigen::MatrixXd>& F) {
  check_times(t_s, F.rows(), "random_walk_intensity");
  if (F.cols() != 3 || F.rows() < 2) throw Error("random_walk_intensity: need k×3 force, k >= 2");
  const Eigen::Index k = F.rows();
  const Eigen::MatrixXd d = F.bottomRows(k - 1) - F.topRows(k - 1);
  return d.colwise().squaredNorm().transpose() / (t_s.back() - t_s.front());
}

namespace {

// −2 log-likelihood (less its constant) of one axis's Kalman innovations, the filter of
// LagCompensator with q and r = Zvar. Non-finite measurements are predicted over;
// a gap > max_gap_s restarts the filter (its first measurement is not an innovation).
double innovation_nll(const std::vector<double>& t, const Eigen::Ref<const Eigen::MatrixXd>& Z,
                      const Eigen::Ref<const Eigen::MatrixXd>& Zvar, Eigen::Index a, double tau,
                      double q, double max_gap_s, int& n) {
  Vec2 x = Vec2::Zero();
  Mat2 P = Mat2::Zero();
  bool started = false;
  double t_last = 0, nll = 0;
  n = 0;
  for (Eigen::Index i = 0; i < Z.rows(); ++i) {
    const double z = Z(i, a), r = Zvar(i, a), ti = t[size_t(i)];
    const bool measured = std::isfinite(z) && std::isfinite(r) && r > 0;
    if (!started || ti - t_last > max_gap_s) {
      if (!measured) continue;
      start(z, r, tau, q, x, P);
      started = true;
      t_last = ti;
      continue;
    }
    const Step st = transition(ti - t_last, tau, q);
    x = (st.A * x).eval();
    P = (st.A * P * st.A.transpose() + st.Q).eval();
    t_last = ti;
    if (!measured) continue;
    const double S = P(1, 1) + r, nu = z - x(1);
    nll += std::log(S) + nu * nu / S;
    ++n;
    kalman_update(z, r, x, P);
  }
  return nll;
}

}  // namespace

LagNoise fit_lag_noise(const std::vector<double>& t_s, const Eigen::Ref<const Eigen::MatrixXd>& Z,
                       const Eigen::Ref<const Eigen::MatrixXd>& Zvar, const LagSettings& s) {
  check_times(t_s, Z.rows(), "fit_lag_noise");
  if (Z.cols() != 3 || Zvar.rows() != Z.rows() || Zvar.cols() != 3) {
    throw Error("fit_lag_noise: predictions and variances must both be k×3");
  }
  if (!(s.tau_s > 0)) throw Error("fit_lag_noise: τ must be > 0");
  LagNoise out;
  out.q_n2_per_s = s.q_n2_per_s;
  for (Eigen::Index a = 0; a < 3; ++a) {
    int n = 0;
    double best = INFINITY, lq_best = 0;
    auto consider = [&](double lq) {
      int m = 0;
      const double v = innovation_nll(t_s, Z, Zvar, a, s.tau_s, std::pow(10.0, lq), s.max_gap_s, m);
      if (std::isfinite(v) && v < best) best = v, lq_best = lq, n = m;
    };
    for (int i = 0; i <= 30; ++i) consider(-2.0 + i / 6.0);
    out.innovations = std::max(out.innovations, n);
    if (n < 8) continue;
    const double lq0 = lq_best;
    for (int i = -4; i <= 4; ++i) consider(lq0 + i / 24.0);
    out.q_n2_per_s(a) = std::pow(10.0, lq_best);
    out.nll(a) = best;
  }
  return out;
}

bool is_stream(const std::vector<double>& t_s, double max_gap_s) {
  if (t_s.size() < 3) return false;
  std::vector<double> d;
  for (size_t i = 1; i < t_s.size(); ++i) d.push_back(t_s[i] - t_s[i - 1]);
  std::nth_element(d.begin(), d.begin() + long(d.size() / 2), d.end());
  return d[d.size() / 2] <= max_gap_s;
}

LagCompensator::LagCompensator(const LagSettings& s) : s_(s) {
  if (!(s.tau_s > 0)) throw Error("lag compensator: τ must be > 0");
  if (!(s.q_n2_per_s.minCoeff() > 0)) throw Error("lag compensator: random-walk intensity must be > 0");
  x_.setZero();
  P_.setZero();
}

void LagCompensator::update(double t_s, const Force3& z, const Eigen::Vector3d& z_var, Force3& f,
                            Eigen::Vector3d& f_var) {
  const double h = t_s - t_last_;
  const bool restart = !started_ || !(h > 0) || h > s_.max_gap_s;
  for (int a = 0; a < 3; ++a) {
    Vec2 x = x_.col(a);
    Mat2 P;
    P << P_(0, a), P_(1, a), P_(1, a), P_(2, a);
    if (restart) {
      start(z(a), z_var(a), s_.tau_s, s_.q_n2_per_s(a), x, P);
    } else {
      const Step st = transition(h, s_.tau_s, s_.q_n2_per_s(a));
      x = st.A * x;
      P = st.A * P * st.A.transpose() + st.Q;
      kalman_update(z(a), z_var(a), x, P);
    }
    x_.col(a) = x;
    P_(0, a) = P(0, 0), P_(1, a) = P(0, 1), P_(2, a) = P(1, 1);
    f(a) = x(0);
    f_var(a) = P(0, 0);
  }
  started_ = true;
  t_last_ = t_s;
}

void LagCompensator::set_intensity(const Eigen::Vector3d& q_n2_per_s) {
  if (!(q_n2_per_s.minCoeff() > 0) || !q_n2_per_s.allFinite()) {
    throw Error("lag compensator: random-walk intensity must be > 0");
  }
  s_.q_n2_per_s = q_n2_per_s;
}

AdaptiveLagCompensator::AdaptiveLagCompensator(const LagSettings& s, int window, int refit_every)
    : kf_(s), window_(window, refit_every, Sample{Force3::Zero(), Eigen::Vector3d::Zero()}) {
  if (window < 16 || refit_every < 1) throw Error("adaptive lag compensator: window >= 16 and refit_every >= 1");
}

void AdaptiveLagCompensator::reset() {
  kf_.reset();
  window_.clear();
}

void AdaptiveLagCompensator::update(double t_s, const Force3& z, const Eigen::Vector3d& z_var, Force3& f,
                                    Eigen::Vector3d& f_var) {
  if (window_.count() > 0 && !(t_s > window_.last_t())) reset();  // time went backwards (a new stream): start over
  if (window_.push(t_s, Sample{z, z_var})) refit();
  kf_.update(t_s, z, z_var, f, f_var);
}

void AdaptiveLagCompensator::refit() {
  const int n = window_.count();
  std::vector<double> t;
  Eigen::MatrixXd Z(n, 3), V(n, 3);
  window_.each([&](double ti, const Sample& s) {
    Z.row(Eigen::Index(t.size())) = s.z.transpose();
    V.row(Eigen::Index(t.size())) = s.v.transpose();
    t.push_back(ti);
  });
  const LagNoise ln = fit_lag_noise(t, Z, V, kf_.settings());
  if (ln.innovations >= 8) {
    kf_.set_intensity(ln.q_n2_per_s);
    ++refits_;
  }
}

void smooth_lag(const std::vector<double>& t_s, const Eigen::Ref<const Eigen::MatrixXd>& Z,
                const Eigen::Ref<const Eigen::MatrixXd>& Zvar, const LagSettings& s,
                Eigen::MatrixXd& F, Eigen::MatrixXd& Fvar) {
  check_times(t_s, Z.rows(), "smooth_lag");
  if (Z.cols() != 3 || Zvar.rows() != Z.rows() || Zvar.cols() != 3) {
    throw Error("smooth_lag: predictions and variances must both be k×3");
  }
  F = Z;
  Fvar = Zvar;
  if (s.tau_s == 0 || Z.rows() == 0) return;
  if (!(s.tau_s > 0) || !(s.q_n2_per_s.minCoeff() > 0)) {
    throw Error("smooth_lag: τ must be >= 0 and the random-walk intensity > 0");
  }
  const size_t k = t_s.size();
  std::vector<Vec2> xf(k), xp(k);
  std::vector<Mat2> Pf(k), Pp(k), A(k);
  for (int a = 0; a < 3; ++a) {
    const double q = s.q_n2_per_s(a);
    size_t seg0 = 0;
    for (size_t i = 0; i <= k; ++i) {
      const bool seg_end = i == k || (i > 0 && t_s[i] - t_s[i - 1] > s.max_gap_s);
      if (seg_end && i > seg0) {
        // Backward pass over [seg0, i).
        Vec2 xs = xf[i - 1];
        Mat2 Ps = Pf[i - 1];
        F(Eigen::Index(i - 1), a) = xs(0), Fvar(Eigen::Index(i - 1), a) = Ps(0, 0);
        for (size_t j = i - 1; j-- > seg0;) {
          const Mat2 G = Pf[j] * A[j + 1].transpose() * Pp[j + 1].inverse();
          xs = (xf[j] + G * (xs - xp[j + 1])).eval();
          Ps = (Pf[j] + G * (Ps - Pp[j + 1]) * G.transpose()).eval();
          F(Eigen::Index(j), a) = xs(0), Fvar(Eigen::Index(j), a) = Ps(0, 0);
        }
        seg0 = i;
      }
      if (i == k) break;
      const double z = Z(Eigen::Index(i), a), r = Zvar(Eigen::Index(i), a);
      if (i == seg0) {
        start(z, r, s.tau_s, q, xf[i], Pf[i]);
        A[i].setIdentity();
        xp[i] = xf[i], Pp[i] = Pf[i];
        continue;
      }
      const Step st = transition(t_s[i] - t_s[i - 1], s.tau_s, q);
      A[i] = st.A;
      xp[i] = st.A * xf[i - 1];
      Pp[i] = st.A * Pf[i - 1] * st.A.transpose() + st.Q;
      xf[i] = xp[i], Pf[i] = Pp[i];
      kalman_update(z, r, xf[i], Pf[i]);
    }
  }
}

}  // namespace nf
