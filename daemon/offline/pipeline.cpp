#include "daemon/offline/pipeline.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <mutex>
#include <thread>

#include "estimator/dynamics.h"
#include "estimator/effective_delay.h"
#include "estimator/live_predictor.h"
#include "common/error.h"
#include "estimator/model_selection.h"

namespace nf::offline {

FrameSet register_session(const session::Session& s, const RegistrationSettings& reg,
                          const PairingSettings& pairing, const session::Progress& progress,
                          int threads, bool keep_uncovered) {
  reg.validate();
  const size_t n = s.frame_count();
  const int npx = reg.rows * reg.cols;
  Eigen::MatrixXd P(Eigen::Index(n), npx);
  std::vector<Force3> force(n);
  enum class State : uint8_t { ok, unregistered, uncovered, kept_uncovered };
  std::vector<State> state(n, State::ok);
  std::vector<std::string> why(n);

  std::atomic<size_t> next{0}, done{0};
  std::mutex progress_mutex, error_mutex;
  std::exception_ptr error;
  auto worker = [&] {
    Registrar r(reg);
    Eigen::VectorXd out(npx);
    try {
      for (size_t i = next++; i < n; i = next++) {
        const PairedForce pf = pair_force(s.forces, s.frame_t_ns[i], pairing);
        if (!pf.covered) {
          state[i] = State::uncovered;
          why[i] = "frame " + std::to_string(i) + ": force samples do not cover its exposure window (" +
                   std::to_string(pf.n_samples) + " samples within ±" +
                   std::to_string(pairing.half_window_ns / 1e6) + " ms)";
          force[i].setConstant(std::numeric_limits<double>::quiet_NaN());
        } else {
          force[i] = pf.mean.force();
        }
        if (pf.covered || keep_uncovered) {
          const Registration res = r.run(s.frames->read(i), out);
          if (!res.ok) {
            state[i] = State::unregistered;
            why[i] = "frame " + std::to_string(i) + ": " + res.failure;
          } else {
            P.row(Eigen::Index(i)) = out.transpose();
            if (!pf.covered) state[i] = State::kept_uncovered;
          }
        }
        const size_t d = ++done;
        if (progress) {
          std::lock_guard lock(progress_mutex);
          progress(d, n);
        }
      }
    } catch (...) {
      std::lock_guard lock(error_mutex);
      if (!error) error = std::current_exception();
      next = n;
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < std::max(1, threads); ++t) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  if (error) std::rethrow_exception(error);

  FrameSet fs;
  fs.rows = reg.rows, fs.cols = reg.cols, fs.n_total = n;
  std::vector<Eigen::Index> keep;
  for (size_t i = 0; i < n; ++i) {
    if (state[i] == State::kept_uncovered) {
      keep.push_back(Eigen::Index(i));
      ++fs.n_uncovered;
    } else if (state[i] == State::ok) {
      keep.push_back(Eigen::Index(i));
    } else {
      (state[i] == State::uncovered ? fs.n_uncovered : fs.n_unregistered)++;
      if (fs.problems.size() < 5) fs.problems.push_back(why[i]);
    }
  }
  fs.P.resize(Eigen::Index(keep.size()), npx);
  fs.F.resize(Eigen::Index(keep.size()), 3);
  for (size_t j = 0; j < keep.size(); ++j) {
    fs.P.row(Eigen::Index(j)) = P.row(keep[j]);
    fs.F.row(Eigen::Index(j)) = force[size_t(keep[j])].transpose();
    fs.frame.push_back(size_t(keep[j]));
    fs.t_ns.push_back(s.frame_t_ns[size_t(keep[j])]);
    fs.covered.push_back(state[size_t(keep[j])] == State::ok ? 1 : 0);
  }
  return fs;
}

namespace {

// Frames at most this far apart are a camera stream (30 fps, with a few dropped frames)
// for the "during ramps" figures; hold-end sequences (~0.5 s) are not.
constexpr double kCameraStreamGap_s = 0.2;

std::vector<double> seconds(const std::vector<int64_t>& t_ns, int64_t t0) {
  std::vector<double> t(t_ns.size());
  for (size_t i = 0; i < t.size(); ++i) t[i] = double(t_ns[i] - t0) * 1e-9;
  return t;
}

}  // namespace

namespace {

void check_resolution(const ModelFile& model, const FrameSet& fs, const char* what) {
  if (fs.rows != model.model.rows || fs.cols != model.model.cols) {
    throw Error(std::string(what) + ": frames registered at " + std::to_string(fs.rows) + "x" +
                std::to_string(fs.cols) + " but the model is " + std::to_string(model.model.rows) + "x" +
                std::to_string(model.model.cols));
  }
  if (fs.P.rows() == 0) throw Error(std::string(what) + ": no usable frames (" + describe(fs) + ")");
}

// Everything a Validation reports, from the per-frame predictions of fs's frames (one
// row each); rows: the frames scored (covered by force and predicted).
void score(Validation& v, const FrameSet& fs, const std::vector<Eigen::Index>& rows, const Eigen::MatrixXd& pred,
           const Eigen::MatrixXd& var, const Eigen::MatrixXd& raw, const Eigen::VectorXd& quality,
           const std::vector<Eigen::Matrix3d>& all_cov, const std::vector<int>& gated,
           const std::vector<ForceSample>* history) {
  const Eigen::Index k = Eigen::Index(rows.size());
  v.n = size_t(k);
  if (k == 0) throw Error("validate: the model flagged every frame (too few pixels inside their response range)");
  v.measured = fs.F(rows, Eigen::all);
  v.predicted = pred(rows, Eigen::all);
  v.predicted_raw = raw(rows, Eigen::all);
  v.sigma = var(rows, Eigen::all).cwiseSqrt();
  v.quality = quality(rows);
  std::vector<Eigen::Matrix3d> cov;
  for (Eigen::Index i : rows) {
    v.frame.push_back(fs.frame[size_t(i)]);
    v.t_ns.push_back(fs.t_ns[size_t(i)]);
    cov.push_back(all_cov[size_t(i)]);
    v.mean_gated += gated[size_t(i)];
  }
  v.mean_gated /= double(k);
  const Eigen::MatrixXd err = v.predicted - v.measured;
  const Eigen::MatrixXd err_raw = v.predicted_raw - v.measured;
  const std::vector<double> t = seconds(v.t_ns, v.t_ns.front());
  v.stream = is_stream(t, kCameraStreamGap_s);
  if (v.stream) {
    std::vector<Eigen::Index> ramp;
    for (Eigen::Index i = 1; i < k; ++i) {
      const double gap = double(v.t_ns[size_t(i)] - v.t_ns[size_t(i - 1)]) * 1e-9;
      if (gap <= kCameraStreamGap_s && (v.measured.row(i) - v.measured.row(i - 1)).norm() > 0.05) ramp.push_back(i);
    }
    v.n_ramp = ramp.size();
    for (int a = 0; a < 3 && !ramp.empty(); ++a) {
      double se = 0, se_raw = 0;
      for (Eigen::Index i : ramp) se += err(i, a) * err(i, a), se_raw += err_raw(i, a) * err_raw(i, a);
      v.rms_ramp[size_t(a)] = std::sqrt(se / double(ramp.size()));
      v.rms_ramp_raw[size_t(a)] = std::sqrt(se_raw / double(ramp.size()));
    }
    // Effective delay against the 500 Hz force history when there is one, else against
    // the frames' own paired force.
    std::vector<DelayEstimate> d;
    if (history && history->size() >= 2) {
      std::vector<double> tr;
      Eigen::MatrixXd Fr(Eigen::Index(history->size()), 3);
      tr.reserve(history->size());
      for (size_t j = 0; j < history->size(); ++j) {
        tr.push_back(double((*history)[j].t_ns - v.t_ns.front()) * 1e-9);
        Fr.row(Eigen::Index(j)) = (*history)[j].force().transpose();
      }
      d = effective_delay(t, v.predicted, tr, Fr);
      v.delay_reference = "force_history";
    } else {
      d = effective_delay(t, v.predicted, t, v.measured);
      v.delay_reference = "frames";
    }
    for (int a = 0; a < 3; ++a) {
      if (d[size_t(a)].ok) v.delay_ms[size_t(a)] = 1e3 * d[size_t(a)].delay_s, v.delay_corr[size_t(a)] = d[size_t(a)].corr;
    }
  }
  const Coverage c = coverage(err, cov);
  v.within_ellipsoid_1sigma = c.ellipsoid_1sigma;
  v.within_ellipsoid_2sigma = c.ellipsoid_2sigma;
  for (int a = 0; a < 3; ++a) {
    v.rms[size_t(a)] = std::sqrt(err.col(a).squaredNorm() / double(k));
    v.rms_raw[size_t(a)] = std::sqrt(err_raw.col(a).squaredNorm() / double(k));
    v.bias[size_t(a)] = err.col(a).mean();
    v.max_abs[size_t(a)] = err.col(a).cwiseAbs().maxCoeff();
    v.within_1sigma[size_t(a)] = c.within_1sigma(a);
    v.within_2sigma[size_t(a)] = c.within_2sigma(a);
  }
  std::vector<double> q(v.quality.data(), v.quality.data() + k);
  std::nth_element(q.begin(), q.begin() + k / 2, q.end());
  v.median_quality = q[size_t(k / 2)];
}

}  // namespace

Validation validate(const ModelFile& model, const FrameSet& fs, const std::vector<ForceSample>* history) {
  check_resolution(model, fs, "validate");
  Validation v;
  v.n_total = fs.n_total, v.n_unregistered = fs.n_unregistered, v.n_uncovered = fs.n_uncovered;
  for (int a = 0; a < 3; ++a) v.cov_scale[size_t(a)] = model.model.cov_scale(a);
  if (std::find(fs.covered.begin(), fs.covered.end(), 0) != fs.covered.end()) {
    throw Error("validate: frames without a measured force cannot be scored (register with "
                "keep_uncovered = false)");
  }
  Eigen::MatrixXd all_pred, all_var, all_raw;
  Eigen::VectorXd all_q;
  std::vector<Eigen::Matrix3d> all_cov;
  std::vector<int> gated;
  v.lag_compensated = predict_all(model, fs, all_pred, all_var, &all_raw, &all_q, &all_cov, &gated);
  // Flagged frames (too few pixels inside their range) are counted, not scored.
  std::vector<Eigen::Index> rows;
  for (Eigen::Index i = 0; i < fs.P.rows(); ++i) {
    if (all_pred.row(i).allFinite()) rows.push_back(i);
  }
  v.n_flagged = size_t(fs.P.rows()) - rows.size();
  score(v, fs, rows, all_pred, all_var, all_raw, all_q, all_cov, gated, history);
  return v;
}

Validation validate_live(const ModelFile& model, const FrameSet& fs, const std::vector<ForceSample>* history) {
  check_resolution(model, fs, "validate --live");
  for (size_t i = 1; i < fs.t_ns.size(); ++i) {
    if (fs.t_ns[i] <= fs.t_ns[i - 1]) {
      throw Error("validate --live: frame " + std::to_string(fs.frame[i]) + " (t_ns " + std::to_string(fs.t_ns[i]) +
                  ") is not after frame " + std::to_string(fs.frame[i - 1]) + " (t_ns " +
                  std::to_string(fs.t_ns[i - 1]) + "): the live path needs frames in time order");
    }
  }
  Validation v;
  v.path = "live";
  v.n_total = fs.n_total, v.n_unregistered = fs.n_unregistered, v.n_uncovered = fs.n_uncovered;
  for (int a = 0; a < 3; ++a) v.cov_scale[size_t(a)] = model.model.cov_scale(a);
  const Eigen::Index k = fs.P.rows();
  const Predictor predictor(model.model);
  LivePredictor live(model, predictor);
  Eigen::MatrixXd pred(k, 3), var(k, 3), raw(k, 3);
  Eigen::VectorXd q(k);
  std::vector<Eigen::Matrix3d> cov(static_cast<size_t>(k));
  std::vector<int> gated(static_cast<size_t>(k), 0);
  std::vector<Eigen::Index> rows;
  size_t flagged = 0;
  for (Eigen::Index i = 0; i < k; ++i) {
    // Every registered frame goes through the filter in order, covered by force or not,
    // as in the daemon; only covered ones are scored.
    const LiveResult r = live.process_registered(fs.t_ns[size_t(i)], fs.P.row(i).transpose());
    pred.row(i) = r.force.transpose();
    var.row(i) = r.cov.diagonal().transpose();
    raw.row(i) = r.raw.f.transpose();
    q(i) = r.raw.quality;
    cov[size_t(i)] = r.cov;
    gated[size_t(i)] = r.raw.gated;
    v.lag_compensated = v.lag_compensated || r.lag_compensated;
    if (!fs.covered[size_t(i)]) continue;
    if (r.predicted()) rows.push_back(i);
    else ++flagged;
  }
  v.n_flagged = flagged;
  score(v, fs, rows, pred, var, raw, q, cov, gated, history);
  return v;
}

FrameSet covered_only(const FrameSet& fs) {
  std::vector<Eigen::Index> keep;
  for (size_t i = 0; i < fs.covered.size(); ++i) {
    if (fs.covered[i]) keep.push_back(Eigen::Index(i));
  }
  FrameSet out;
  out.rows = fs.rows, out.cols = fs.cols;
  out.n_total = fs.n_total, out.n_unregistered = fs.n_unregistered, out.n_uncovered = fs.n_uncovered;
  out.problems = fs.problems;
  out.P = fs.P(keep, Eigen::all);
  out.F = fs.F(keep, Eigen::all);
  for (Eigen::Index i : keep) {
    out.frame.push_back(fs.frame[size_t(i)]);
    out.t_ns.push_back(fs.t_ns[size_t(i)]);
    out.covered.push_back(1);
  }
  return out;
}

namespace {
nlohmann::json delay_json(double ms) { return std::isfinite(ms) ? nlohmann::json(ms) : nlohmann::json(nullptr); }
}  // namespace

nlohmann::json Validation::to_json() const {
  return {
      {"lag_compensated", lag_compensated},
      {"rms_raw_fx", rms_raw[0]}, {"rms_raw_fy", rms_raw[1]}, {"rms_raw_fz", rms_raw[2]},
      {"n_ramp", n_ramp},
      {"rms_ramp_fx", rms_ramp[0]}, {"rms_ramp_fy", rms_ramp[1]}, {"rms_ramp_fz", rms_ramp[2]},
      {"rms_ramp_raw_fx", rms_ramp_raw[0]}, {"rms_ramp_raw_fy", rms_ramp_raw[1]}, {"rms_ramp_raw_fz", rms_ramp_raw[2]},
      {"n", n},
      {"n_total", n_total},
      {"n_unregistered", n_unregistered},
      {"n_uncovered", n_uncovered},
      {"rms_fx", rms[0]}, {"rms_fy", rms[1]}, {"rms_fz", rms[2]},
      {"bias_fx", bias[0]}, {"bias_fy", bias[1]}, {"bias_fz", bias[2]},
      {"max_abs_fx", max_abs[0]}, {"max_abs_fy", max_abs[1]}, {"max_abs_fz", max_abs[2]},
      {"within_1sigma", {within_1sigma[0], within_1sigma[1], within_1sigma[2]}},
      {"within_2sigma", {within_2sigma[0], within_2sigma[1], within_2sigma[2]}},
      {"within_ellipsoid_1sigma", within_ellipsoid_1sigma},
      {"within_ellipsoid_2sigma", within_ellipsoid_2sigma},
      {"n_flagged", n_flagged},
      {"mean_gated", mean_gated},
      {"cov_scale", {cov_scale[0], cov_scale[1], cov_scale[2]}},
      {"median_quality", median_quality},
      {"stream", stream},
      {"delay_ms_fx", delay_json(delay_ms[0])}, {"delay_ms_fy", delay_json(delay_ms[1])},
      {"delay_ms_fz", delay_json(delay_ms[2])},
      {"delay_corr", {delay_json(delay_corr[0]), delay_json(delay_corr[1]), delay_json(delay_corr[2])}},
      {"delay_reference", stream ? nlohmann::json(delay_reference) : nlohmann::json(nullptr)},
      {"units", "N"},
  };
}

}  // namespace nf::offline
