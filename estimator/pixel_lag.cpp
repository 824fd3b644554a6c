#include "estimator/pixel_lag.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <string>

#include <Eigen/Dense>

#include "common/error.h"
#include "estimator/dynamics.h"

namespace nf {

namespace {

constexpr int kBasis = 5;  // 1, sx, sy, sz, sz²

Eigen::MatrixXd basis(const Eigen::MatrixXd& S) {
  Eigen::MatrixXd X(S.rows(), kBasis);
  X.col(0).setOnes();
  X.middleCols(1, 3) = S;
  X.col(4) = S.col(2).cwiseAbs2();
  return X;
}

// Least-squares coefficients (kBasis×N) of P on X, by QR (X may be rank-deficient when the
// force does not vary on an axis: the minimum-norm-ish solution of the pivoted QR).
Eigen::MatrixXd solve(const Eigen::MatrixXd& X, const Eigen::MatrixXd& P) {
  return X.colPivHouseholderQr().solve(P);
}

Eigen::VectorXd column_sse(const Eigen::MatrixXd& R) { return R.colwise().squaredNorm().transpose(); }

// The rows of each half of the held-out split: runs of `run` frames, alternating.
void split_rows(Eigen::Index k, int run, std::vector<Eigen::Index>& a, std::vector<Eigen::Index>& b) {
  for (Eigen::Index i = 0; i < k; ++i) ((i / run) % 2 == 0 ? a : b).push_back(i);
}

Eigen::MatrixXd take_rows(const Eigen::MatrixXd& M, const std::vector<Eigen::Index>& rows) {
  Eigen::MatrixXd out(Eigen::Index(rows.size()), M.cols());
  for (size_t i = 0; i < rows.size(); ++i) out.row(Eigen::Index(i)) = M.row(rows[i]);
  return out;
}

// Every increasing subset of {0..G−1} of size K.
void subsets(int G, int K, std::vector<std::vector<int>>& out) {
  std::vector<int> idx(static_cast<size_t>(K));
  for (int i = 0; i < K; ++i) idx[size_t(i)] = i;
  while (true) {
    out.push_back(idx);
    int i = K - 1;
    while (i >= 0 && idx[size_t(i)] == G - K + i) --i;
    if (i < 0) return;
    ++idx[size_t(i)];
    for (int j = i + 1; j < K; ++j) idx[size_t(j)] = idx[size_t(j - 1)] + 1;
  }
}

// Index into `set` of the grid point with the lowest sse(j, ·) among those in the set.
int best_in(const Eigen::MatrixXd& sse, Eigen::Index j, const std::vector<int>& set) {
  int best = 0;
  for (int c = 1; c < int(set.size()); ++c)
    if (sse(j, set[size_t(c)]) < sse(j, set[size_t(best)])) best = c;
  return best;
}

}  // namespace

PixelLags fit_pixel_lags(const Eigen::Ref<const Eigen::MatrixXd>& P, const std::vector<double>& frame_t_s,
                         const std::vector<double>& force_t_s, const Eigen::Ref<const Eigen::MatrixXd>& force,
                         const PixelLagSettings& s) {
  const Eigen::Index k = P.rows(), N = P.cols();
  if (Eigen::Index(frame_t_s.size()) != k)
    throw Error("fit_pixel_lags: " + std::to_string(frame_t_s.size()) + " frame times for " + std::to_string(k) +
                " frames");
  if (k < 12) throw Error("fit_pixel_lags: " + std::to_string(k) + " frames, expected at least 12");
  if (force.cols() != 3 || Eigen::Index(force_t_s.size()) != force.rows() || force.rows() < 2)
    throw Error("fit_pixel_lags: the force history must be m×3 with m >= 2 times");
  const std::vector<double>& grid = s.tau_grid;
  if (grid.empty() || !(grid.front() >= 0) || !std::is_sorted(grid.begin(), grid.end()) ||
      std::adjacent_find(grid.begin(), grid.end()) != grid.end())
    throw Error("fit_pixel_lags: tau_grid must be increasing and start at a value >= 0");
  if (s.max_clusters < 1 || s.max_clusters > kMaxLagClusters)
    throw Error("fit_pixel_lags: max_clusters = " + std::to_string(s.max_clusters) + ": expected 1.." +
                std::to_string(kMaxLagClusters));
  const int G = int(grid.size());
  std::vector<Eigen::Index> ra, rb;
  split_rows(k, std::max(1, s.split_run), ra, rb);
  const Eigen::MatrixXd Pm = P;
  const Eigen::MatrixXd PA = take_rows(Pm, ra), PB = take_rows(Pm, rb);

  PixelLags out;
  out.sse.resize(N, G);
  // Per grid τ: in-sample residual on each half, and the residual of each half's fit on the
  // other half (held out).
  Eigen::MatrixXd inA(N, G), inB(N, G), outAB(N, G), outBA(N, G);
  for (int g = 0; g < G; ++g) {
    const Eigen::MatrixXd S = lagged_at(force_t_s, force, grid[size_t(g)], frame_t_s);
    const Eigen::MatrixXd X = basis(S);
    out.sse.col(g) = column_sse(Pm - X * solve(X, Pm));
    const Eigen::MatrixXd XA = take_rows(X, ra), XB = take_rows(X, rb);
    const Eigen::MatrixXd bA = solve(XA, PA), bB = solve(XB, PB);
    inA.col(g) = column_sse(PA - XA * bA);
    inB.col(g) = column_sse(PB - XB * bB);
    outAB.col(g) = column_sse(PB - XB * bA);
    outBA.col(g) = column_sse(PA - XA * bB);
  }
  out.pixel_tau_s.resize(N);
  for (Eigen::Index j = 0; j < N; ++j) {
    Eigen::Index g = 0;
    out.sse.row(j).minCoeff(&g);
    out.pixel_tau_s(j) = grid[size_t(g)];
  }

  // The clustering. For each K = 1..max, the set of K grid τs whose assignment, made on one
  // half's in-sample residual, leaves the least residual on the other half; every cluster
  // (by the whole-session assignment) keeps at least min_cluster_pixels pixels, and no two
  // τs are neighbours on the grid (lags that close are one lag to a camera, and two nearly
  // equal states make the filter's force the difference of noise). A larger K replaces the
  // one kept only when its per-pixel held-out gain is significant: mean gain > 2 standard
  // errors over the pixels (a paired test; noise alone passes it ~2 % of the time).
  auto heldout = [&](const std::vector<int>& set) {
    Eigen::VectorXd e(N);
    for (Eigen::Index j = 0; j < N; ++j)
      e(j) = outAB(j, set[size_t(best_in(inA, j, set))]) + outBA(j, set[size_t(best_in(inB, j, set))]);
    return e;
  };
  std::vector<int> best_set;
  Eigen::VectorXd best_err;
  double best_single = std::numeric_limits<double>::infinity();
  for (int K = 1; K <= std::min(s.max_clusters, G); ++K) {
    std::vector<std::vector<int>> sets;
    subsets(G, K, sets);
    std::vector<int> k_set;
    Eigen::VectorXd k_err;
    double k_score = std::numeric_limits<double>::infinity();
    for (const std::vector<int>& set : sets) {
      bool spaced = true;
      for (size_t c = 1; c < set.size(); ++c) spaced = spaced && set[c] - set[c - 1] >= 2;
      if (!spaced) continue;
      const Eigen::VectorXd e = heldout(set);
      const double score = e.sum();
      if (K == 1) best_single = std::min(best_single, score);
      if (K > 1) {
        std::vector<int> count(size_t(K), 0);
        for (Eigen::Index j = 0; j < N; ++j) ++count[size_t(best_in(out.sse, j, set))];
        if (*std::min_element(count.begin(), count.end()) < s.min_cluster_pixels) continue;
      }
      if (score < k_score) k_score = score, k_set = set, k_err = e;
    }
    if (k_set.empty()) continue;
    if (best_set.empty()) {
      best_set = k_set, best_err = k_err;
      continue;
    }
    const Eigen::VectorXd gain = best_err - k_err;
    const double mean = gain.mean();
    const double sd = std::sqrt((gain.array() - mean).square().sum() / double(std::max<Eigen::Index>(N - 1, 1)));
    if (mean > 2.0 * sd / std::sqrt(double(N))) best_set = k_set, best_err = k_err;
  }
  const double best_score = best_err.sum();
  out.heldout_sse = best_score;
  out.heldout_sse_no_lag = grid.front() == 0 ? (outAB.col(0).sum() + outBA.col(0).sum()) : NAN;
  out.heldout_sse_single = best_single;
  out.cluster.resize(N);
  for (Eigen::Index j = 0; j < N; ++j) out.cluster(j) = best_in(out.sse, j, best_set);
  // Each cluster's τ refined between grid points: the vertex of the parabola through its
  // pixels' summed residual at its grid τ and the neighbours (estimate_tau).
  for (size_t c = 0; c < best_set.size(); ++c) {
    const TauEstimate e = estimate_tau(grid, [&](double tau) {
      const long g = std::lower_bound(grid.begin(), grid.end(), tau) - grid.begin();
      double sum = 0;
      for (Eigen::Index j = 0; j < N; ++j)
        if (out.cluster(j) == int(c)) sum += out.sse(j, g);
      return sum;
    });
    out.tau_s.push_back(e.tau_s);
  }
  std::sort(out.tau_s.begin(), out.tau_s.end());
  return out;
}

MultiLagFilter::MultiLagFilter(const MultiLagSettings& s) : s_(s), k_(int(s.tau_s.size())) {
  if (k_ < 1 || k_ > kMaxLagClusters)
    throw Error("MultiLagFilter: " + std::to_string(k_) + " lag clusters, expected 1.." +
                std::to_string(kMaxLagClusters));
  for (double t : s_.tau_s)
    if (!(t >= 0)) throw Error("MultiLagFilter: a cluster τ < 0");
  for (int a = 0; a < 3; ++a) x_[a].setZero(k_ + 1), P_[a].setZero(k_ + 1, k_ + 1);
}

void MultiLagFilter::transition(double h, int axis, Cov& A, Cov& Q) const {
  const int n = k_ + 1;
  A.setZero(n, n);
  State g(n);
  A(0, 0) = 1;
  g(0) = 1;
  for (int c = 0; c < k_; ++c) {
    const double tau = s_.tau_s[size_t(c)];
    const double alpha = tau > 0 ? std::exp(-h / tau) : 0.0;
    A(c + 1, 0) = 1 - alpha;
    A(c + 1, c + 1) = alpha;
    g(c + 1) = 1 - alpha;
  }
  Q = (s_.q_n2_per_s(axis) * h) * (g * g.transpose());
}

void MultiLagFilter::start(const Eigen::Ref<const Eigen::MatrixXd>& z, const Eigen::Ref<const Eigen::MatrixXd>& z_var) {
  // Steady state: every s_c equals f, up to the spread a random walk keeps behind a lag τ_c
  // (stationary variance of f − s_c: q τ_c / 2); f itself unknown.
  constexpr double kUnknown = 1e6;  // [N²]
  const int n = k_ + 1;
  for (int a = 0; a < 3; ++a) {
    x_[a].setZero(n);
    P_[a].setConstant(n, n, kUnknown);
    for (int c = 0; c < k_; ++c) P_[a](c + 1, c + 1) += 0.5 * s_.q_n2_per_s(a) * s_.tau_s[size_t(c)];
  }
  measure(z, z_var, false);
}

void MultiLagFilter::measure(const Eigen::Ref<const Eigen::MatrixXd>& z, const Eigen::Ref<const Eigen::MatrixXd>& z_var,
                             bool score) {
  for (int a = 0; a < 3; ++a) {
    State& x = x_[a];
    Cov& P = P_[a];
    for (int c = 0; c < k_; ++c) {
      const double zc = z(c, a), r = z_var(c, a);
      if (!std::isfinite(zc) || !std::isfinite(r) || !(r > 0)) continue;
      const double S = P(c + 1, c + 1) + r, innov = zc - x(c + 1);
      if (score) nll_(a) += std::log(S) + innov * innov / S, ++n_innov_(a);
      const State K = P.col(c + 1) / S;
      x += K * innov;
      P -= K * P.row(c + 1);
      P = 0.5 * (P + P.transpose()).eval();
    }
  }
}

void MultiLagFilter::update(double t_s, const Eigen::Ref<const Eigen::MatrixXd>& z,
                            const Eigen::Ref<const Eigen::MatrixXd>& z_var, Eigen::Vector3d& f,
                            Eigen::Vector3d& f_var) {
  if (!started_ || !(t_s >= t_last_) || t_s - t_last_ > s_.max_gap_s) {
    start(z, z_var);
    started_ = true;
  } else {
    const double h = t_s - t_last_;
    for (int a = 0; a < 3; ++a) {
      Cov A, Q;
      transition(h, a, A, Q);
      x_[a] = A * x_[a];
      P_[a] = A * P_[a] * A.transpose() + Q;
    }
    measure(z, z_var, true);
  }
  t_last_ = t_s;
  for (int a = 0; a < 3; ++a) f(a) = x_[a](0), f_var(a) = P_[a](0, 0);
}

void smooth_multi_lag(const std::vector<double>& t_s, const std::vector<Eigen::MatrixXd>& z,
                      const std::vector<Eigen::MatrixXd>& z_var, const MultiLagSettings& s, Eigen::MatrixXd& F,
                      Eigen::MatrixXd& Fvar) {
  const size_t k = t_s.size();
  if (z.size() != k || z_var.size() != k) throw Error("smooth_multi_lag: times, estimates and variances differ in count");
  F.resize(Eigen::Index(k), 3);
  Fvar.resize(Eigen::Index(k), 3);
  MultiLagFilter kf(s);
  using Cov = MultiLagFilter::Cov;
  using State = MultiLagFilter::State;
  // Forward pass, keeping each frame's filtered state and the prediction that led to it.
  std::vector<std::array<State, 3>> xf(k), xp(k);
  std::vector<std::array<Cov, 3>> Pf(k), Pp(k), A(k);
  std::vector<uint8_t> first(k, 0);
  for (size_t i = 0; i < k; ++i) {
    if (z[i].rows() != kf.k_ || z[i].cols() != 3 || z_var[i].rows() != kf.k_ || z_var[i].cols() != 3)
      throw Error("smooth_multi_lag: frame " + std::to_string(i) + ": estimates must be K×3");
    const bool fresh = !kf.started_ || !(t_s[i] >= kf.t_last_) || t_s[i] - kf.t_last_ > s.max_gap_s;
    first[i] = fresh;
    if (!fresh) {
      const double h = t_s[i] - kf.t_last_;
      for (int a = 0; a < 3; ++a) {
        Cov Q;
        kf.transition(h, a, A[i][size_t(a)], Q);
        xp[i][size_t(a)] = A[i][size_t(a)] * kf.x_[a];
        Pp[i][size_t(a)] = A[i][size_t(a)] * kf.P_[a] * A[i][size_t(a)].transpose() + Q;
        kf.x_[a] = xp[i][size_t(a)];
        kf.P_[a] = Pp[i][size_t(a)];
      }
      kf.measure(z[i], z_var[i], false);
    } else {
      kf.start(z[i], z_var[i]);
      kf.started_ = true;
    }
    kf.t_last_ = t_s[i];
    for (int a = 0; a < 3; ++a) xf[i][size_t(a)] = kf.x_[a], Pf[i][size_t(a)] = kf.P_[a];
  }
  // Backward (Rauch–Tung–Striebel), segment by segment.
  std::vector<std::array<State, 3>> xs = xf;
  std::vector<std::array<Cov, 3>> Ps = Pf;
  for (size_t i = k; i-- > 0;) {
    if (i + 1 < k && !first[i + 1]) {
      for (size_t a = 0; a < 3; ++a) {
        const Cov J = Pf[i][a] * A[i + 1][a].transpose() * Pp[i + 1][a].ldlt().solve(Cov::Identity(kf.k_ + 1, kf.k_ + 1));
        xs[i][a] = xf[i][a] + J * (xs[i + 1][a] - xp[i + 1][a]);
        Ps[i][a] = Pf[i][a] + J * (Ps[i + 1][a] - Pp[i + 1][a]) * J.transpose();
      }
    }
    for (size_t a = 0; a < 3; ++a) F(Eigen::Index(i), Eigen::Index(a)) = xs[i][a](0), Fvar(Eigen::Index(i), Eigen::Index(a)) = Ps[i][a](0, 0);
  }
}

}  // namespace nf

namespace nf {

Eigen::Vector3d fit_multi_lag_noise(const std::vector<double>& t_s, const std::vector<Eigen::MatrixXd>& z,
                                    const std::vector<Eigen::MatrixXd>& z_var, const MultiLagSettings& s) {
  if (z.size() != t_s.size() || z_var.size() != t_s.size())
    throw Error("fit_multi_lag_noise: times, estimates and variances differ in count");
  auto run = [&](const Eigen::Vector3d& q, Eigen::Vector3d& nll, Eigen::Vector3i& n) {
    MultiLagSettings ms = s;
    ms.q_n2_per_s = q;
    MultiLagFilter kf(ms);
    Eigen::Vector3d f, v;
    for (size_t i = 0; i < t_s.size(); ++i) kf.update(t_s[i], z[i], z_var[i], f, v);
    nll = kf.nll(), n = kf.innovations();
  };
  Eigen::Vector3d best_nll = Eigen::Vector3d::Constant(INFINITY), best_lq = Eigen::Vector3d::Zero(), nll;
  Eigen::Vector3i n = Eigen::Vector3i::Zero();
  for (int i = 0; i <= 30; ++i) {
    const double lq = -2.0 + i / 6.0;
    run(Eigen::Vector3d::Constant(std::pow(10.0, lq)), nll, n);
    for (int a = 0; a < 3; ++a)
      if (nll(a) < best_nll(a)) best_nll(a) = nll(a), best_lq(a) = lq;
  }
  const Eigen::Vector3d coarse = best_lq;
  for (int d = -4; d <= 4; ++d) {
    Eigen::Vector3d lq = coarse.array() + d / 24.0;
    Eigen::Vector3d q;
    for (int a = 0; a < 3; ++a) q(a) = std::pow(10.0, lq(a));
    run(q, nll, n);
    for (int a = 0; a < 3; ++a)
      if (nll(a) < best_nll(a)) best_nll(a) = nll(a), best_lq(a) = lq(a);
  }
  Eigen::Vector3d q = s.q_n2_per_s;
  for (int a = 0; a < 3; ++a)
    if (n(a) >= 8) q(a) = std::pow(10.0, best_lq(a));
  return q;
}

}  // namespace nf

namespace nf {

AdaptiveMultiLagFilter::AdaptiveMultiLagFilter(const MultiLagSettings& s, int window, int refit_every)
    : kf_(s),
      window_(window, refit_every,
              Sample{Eigen::MatrixXd::Zero(kf_.clusters(), 3), Eigen::MatrixXd::Zero(kf_.clusters(), 3)}),
      next_{Eigen::MatrixXd::Zero(kf_.clusters(), 3), Eigen::MatrixXd::Zero(kf_.clusters(), 3)} {
  if (window < 16 || refit_every < 1) throw Error("adaptive multi-lag filter: window >= 16 and refit_every >= 1");
}

void AdaptiveMultiLagFilter::reset() {
  kf_.reset();
  window_.clear();
}

void AdaptiveMultiLagFilter::update(double t_s, const Eigen::Ref<const Eigen::MatrixXd>& z,
                                    const Eigen::Ref<const Eigen::MatrixXd>& z_var, Eigen::Vector3d& f,
                                    Eigen::Vector3d& f_var) {
  if (window_.count() > 0 && !(t_s > window_.last_t())) reset();  // a new stream
  next_.z = z;
  next_.v = z_var;
  if (window_.push(t_s, next_)) refit();
  kf_.update(t_s, z, z_var, f, f_var);
}

void AdaptiveMultiLagFilter::refit() {
  std::vector<double> t;
  std::vector<Eigen::MatrixXd> z, v;
  window_.each([&](double ti, const Sample& s) { t.push_back(ti), z.push_back(s.z), v.push_back(s.v); });
  kf_.set_intensity(fit_multi_lag_noise(t, z, v, kf_.settings()));
  ++refits_;
}

}  // namespace nf
