#include "daemon/offline/pipeline.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <mutex>
#include <thread>

#include "estimator/dynamics.h"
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

Validation validate(const ModelFile& model, const FrameSet& fs) {
  if (fs.rows != model.model.rows || fs.cols != model.model.cols) {
    throw Error("validate: frames registered at " + std::to_string(fs.rows) + "x" + std::to_string(fs.cols) +
                " but the model is " + std::to_string(model.model.rows) + "x" + std::to_string(model.model.cols));
  }
  Validation v;
  v.n_total = fs.n_total, v.n_unregistered = fs.n_unregistered, v.n_uncovered = fs.n_uncovered;
  for (int a = 0; a < 3; ++a) v.cov_scale[size_t(a)] = model.model.cov_scale(a);
  if (fs.P.rows() == 0) throw Error("validate: no usable frames (" + describe(fs) + ")");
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
  const Eigen::Index k = Eigen::Index(rows.size());
  v.n = size_t(k);
  if (k == 0) throw Error("validate: the model flagged every frame (too few pixels inside their response range)");
  v.measured = fs.F(rows, Eigen::all);
  v.predicted = all_pred(rows, Eigen::all);
  v.predicted_raw = all_raw(rows, Eigen::all);
  v.sigma = all_var(rows, Eigen::all).cwiseSqrt();
  v.quality = all_q(rows);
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
  if (is_stream(seconds(v.t_ns, v.t_ns.front()), kCameraStreamGap_s)) {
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
  return v;
}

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
      {"units", "N"},
  };
}

}  // namespace nf::offline
