#include "estimator/effective_delay.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "common/error.h"

namespace nf {

namespace {

void check_increasing(const std::vector<double>& t, const char* what) {
  for (size_t i = 1; i < t.size(); ++i) {
    if (!(t[i] > t[i - 1])) {
      throw Error(std::string("effective_delay: ") + what + " times must be strictly increasing (sample " +
                  std::to_string(i) + ": " + std::to_string(t[i]) + " s after " + std::to_string(t[i - 1]) + " s)");
    }
  }
}

double pearson(const Eigen::VectorXd& a, const Eigen::VectorXd& b) {
  const Eigen::VectorXd da = a.array() - a.mean(), db = b.array() - b.mean();
  const double den = std::sqrt(da.squaredNorm() * db.squaredNorm());
  return den > 0 ? da.dot(db) / den : std::numeric_limits<double>::quiet_NaN();
}

}  // namespace

std::vector<DelayEstimate> effective_delay(const std::vector<double>& t_s,
                                           const Eigen::Ref<const Eigen::MatrixXd>& predicted,
                                           const std::vector<double>& t_ref_s,
                                           const Eigen::Ref<const Eigen::MatrixXd>& reference,
                                           const DelaySettings& s) {
  if (predicted.rows() != Eigen::Index(t_s.size()) || reference.rows() != Eigen::Index(t_ref_s.size()) ||
      predicted.cols() != reference.cols()) {
    throw Error("effective_delay: predicted is " + std::to_string(predicted.rows()) + "x" +
                std::to_string(predicted.cols()) + " for " + std::to_string(t_s.size()) + " times, reference " +
                std::to_string(reference.rows()) + "x" + std::to_string(reference.cols()) + " for " +
                std::to_string(t_ref_s.size()) + " times (expected one row per time, the same columns)");
  }
  if (!(s.step_s > 0) || !(s.max_s > s.min_s)) {
    throw Error("effective_delay: the lag grid needs step_s > 0 and max_s > min_s (got step " +
                std::to_string(s.step_s) + ", range " + std::to_string(s.min_s) + ".." + std::to_string(s.max_s) + ")");
  }
  check_increasing(t_s, "frame");
  check_increasing(t_ref_s, "reference");
  const Eigen::Index m = predicted.cols();
  std::vector<DelayEstimate> out(static_cast<size_t>(m));
  if (t_ref_s.size() < 2) return out;
  // Frames whose t − d lies inside the reference for every d of the grid.
  std::vector<Eigen::Index> use;
  for (size_t i = 0; i < t_s.size(); ++i) {
    if (t_s[i] - s.max_s >= t_ref_s.front() && t_s[i] - s.min_s <= t_ref_s.back() &&
        predicted.row(Eigen::Index(i)).allFinite()) {
      use.push_back(Eigen::Index(i));
    }
  }
  for (auto& e : out) e.frames = int(use.size());
  if (int(use.size()) < s.min_frames) return out;
  const int n_lags = int(std::floor((s.max_s - s.min_s) / s.step_s + 1e-9)) + 1;
  const Eigen::Index k = Eigen::Index(use.size());
  Eigen::MatrixXd P(k, m);
  for (Eigen::Index j = 0; j < k; ++j) P.row(j) = predicted.row(use[size_t(j)]);
  Eigen::MatrixXd score(n_lags, m);
  Eigen::MatrixXd Y(k, m);
  for (int l = 0; l < n_lags; ++l) {
    const double d = s.min_s + l * s.step_s;
    for (Eigen::Index j = 0; j < k; ++j) {
      const double tq = t_s[size_t(use[size_t(j)])] - d;
      // Last reference sample at or before tq (tq is inside the reference).
      size_t b = size_t(std::upper_bound(t_ref_s.begin(), t_ref_s.end(), tq) - t_ref_s.begin());
      b = std::clamp<size_t>(b, 1, t_ref_s.size() - 1);
      const double w = (tq - t_ref_s[b - 1]) / (t_ref_s[b] - t_ref_s[b - 1]);
      Y.row(j) = (1 - w) * reference.row(Eigen::Index(b - 1)) + w * reference.row(Eigen::Index(b));
    }
    for (Eigen::Index a = 0; a < m; ++a) score(l, a) = pearson(P.col(a), Y.col(a));
  }
  for (Eigen::Index a = 0; a < m; ++a) {
    DelayEstimate& e = out[size_t(a)];
    if (!score.col(a).allFinite()) continue;  // a constant signal has no correlation
    Eigen::Index best = 0;
    score.col(a).maxCoeff(&best);
    e.corr = score(best, a);
    if (best == 0 || best == n_lags - 1) continue;  // the peak is not inside the range
    const double y0 = score(best - 1, a), y1 = score(best, a), y2 = score(best + 1, a);
    const double den = y0 - 2 * y1 + y2;
    const double off = den < 0 ? std::clamp(0.5 * (y0 - y2) / den, -0.5, 0.5) : 0.0;
    e.delay_s = s.min_s + (double(best) + off) * s.step_s;
    e.ok = true;
  }
  return out;
}

}  // namespace nf
