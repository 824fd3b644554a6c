#include "estimator/fit.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "common/error.h"
#include "estimator/dynamics.h"
#include "estimator/lag_clusters.h"
#include "estimator/model_selection.h"
#include "estimator/poly_model.h"
#include "nailforce/version.h"

namespace nf {

std::vector<std::string> method_names() {
  return {"002",        "002-robust",  "lag",      "cv",  "lag-cv",   "poly", "lag-poly",
          "001-linear", "001-sigmoid", "001-lwls", "dyn", "dyn-poly", "auto"};
}

Method parse_method(const std::string& name) {
  Method m;
  m.name = name;
  if (name == "002") {
    m.options.saturation = SaturationMethod::literal;
    m.options.covariance = CovarianceMethod::images;
    return m;
  }
  m.options.saturation = SaturationMethod::force_range;
  m.options.covariance = CovarianceMethod::shrunk;
  if (name == "002-robust") return m;
  if (name == "001-linear" || name == "001-sigmoid" || name == "001-lwls") {
    m.options.min_correlation = 0.8;  // 001 §V
    // 001 §IV-B: the transducing range from the sigmoid (eq. 3) or the LWLS curve instead
    // of 002's polynomial (estimator/response_curve.h).
    if (name == "001-sigmoid") m.options.curve = ResponseCurve::sigmoid;
    if (name == "001-lwls") m.options.curve = ResponseCurve::lwls;
    // No gate: gating each frame's pixels to their fz response range was measured to hurt
    // (P01 fx 0.17 → 0.62 N, docs/accuracy.md); the range restricts the fit only.
    return m;
  }
  if (name == "lag" || name == "lag-cv" || name == "lag-poly") m.lag = true;
  if (name == "cv" || name == "lag-cv") m.cv_shrinkage = true;
  if (name == "poly" || name == "lag-poly" || name == "dyn-poly") m.poly = true, m.options.gate = true;
  if (name == "auto") m.select = true;
  if (name == "dyn" || name == "dyn-poly") m.dyn = m.lag = true;  // `model` stays the whole-frame lag model
  if (m.lag || m.cv_shrinkage || m.poly || m.select) return m;
  std::string all;
  for (const auto& n : method_names()) all += (all.empty() ? "" : ", ") + n;
  throw Error("method '" + name + "': expected one of " + all);
}

namespace {

constexpr int kFolds = 5;
constexpr int kCovBlock = 20;  // covariance calibration folds: runs of 20 frames, interleaved

// Runs of kCovBlock frames dealt round-robin into kFolds folds, shortened for a small
// session so every fold gets frames (a 30-frame session: runs of 3).
int cov_block(Eigen::Index frames) {
  return int(std::clamp<Eigen::Index>(frames / kFolds, 1, kCovBlock));
}
const std::vector<double> kLambdaGrid = {0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0};
const std::vector<double> kTauGrid = {0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45};
constexpr double kStreamRate_hz = 30;  // the camera rate the compensation's q is set for
// auto's lag model must lower the compensated CV RMS by this fraction to be chosen: on a
// calibration session of a few dozen setpoints the CV RMS of one model varies by more than
// that between repeated runs (0.31–0.41 N over four coarse 24-setpoint daemon runs; lag-cv
// chosen there on a 2 % gain validated at fz 0.66 N against 0.25 N), while on full grids
// the lag model wins by 14–27 % (P60–P63).
constexpr double kLagMargin = 0.10;
// The quadratic response (kPolyTerms coefficients per pixel) is a candidate only with at
// least this many distinct forces in the calibration frames (count_force_levels at
// kForceLevelTolerance_n): with fewer, 5-fold CV trains it on barely more forces than
// it has coefficients and cannot tell a good fit from an interpolating one (a coarse
// 24-setpoint daemon run chose it on 2 of 4 runs by a 12 % CV gain, and validated at
// fy 1.4 N against 0.2 N linear).
constexpr int kPolyMinForceLevels = 4 * kPolyTerms;
constexpr double kForceLevelTolerance_n = 0.15;

std::vector<double> seconds(const std::vector<int64_t>& t_ns, int64_t t0) {
  std::vector<double> t(t_ns.size());
  for (size_t i = 0; i < t.size(); ++i) t[i] = double(t_ns[i] - t0) * 1e-9;
  return t;
}

// The session's force stream (500 Hz on the phantom, covering ramps as well as holds).
struct ForceStream {
  std::vector<double> t;  // [s] since the first force sample
  Eigen::MatrixXd f;      // k×3 [N]
  int64_t t0_ns = 0;
};
ForceStream force_stream(const session::Session& s) {
  if (s.forces.size() < 2) throw Error("fit: the lag methods need the session's force stream");
  ForceStream fsm;
  fsm.t0_ns = s.forces.front().t_ns;
  fsm.f.resize(Eigen::Index(s.forces.size()), 3);
  for (size_t i = 0; i < s.forces.size(); ++i) {
    fsm.t.push_back(double(s.forces[i].t_ns - fsm.t0_ns) * 1e-9);
    fsm.f.row(Eigen::Index(i)) = s.forces[i].force().transpose();
  }
  return fsm;
}

// The force the tissue shows at each frame: the stream through the lag τ (001 §VIII).
Eigen::MatrixXd lagged_force(const ForceStream& fsm, const std::vector<double>& frame_t, double tau) {
  return lagged_at(fsm.t, fsm.f, tau, frame_t);
}

struct LagFit {
  double tau_s = 0, score0 = 0, score = 0;
  Eigen::MatrixXd target;
  Eigen::Vector3d q;
};

// τ maximising fit quality (lag_fit_score, estimator/lag_clusters.h).
LagFit fit_lag(const FrameSet& fs, const session::Session& s, const FitOptions& options) {
  const ForceStream fsm = force_stream(s);
  const std::vector<double> ft = seconds(fs.t_ns, fsm.t0_ns);
  auto score = [&](double tau) { return lag_fit_score(fs.P, lagged_force(fsm, ft, tau), fs.rows, fs.cols, options); };
  const TauEstimate e = estimate_tau(kTauGrid, score);
  LagFit lf;
  lf.tau_s = e.tau_s;
  lf.score0 = e.score.front();
  lf.score = *std::min_element(e.score.begin(), e.score.end());
  lf.target = lagged_force(fsm, ft, lf.tau_s);
  std::vector<double> grid;
  for (double t = fsm.t.front(); t <= fsm.t.back(); t += 1.0 / kStreamRate_hz) grid.push_back(t);
  lf.q = random_walk_intensity(grid, interpolate_rows(fsm.t, fsm.f, grid)).cwiseMax(1e-6);
  return lf;
}

// The fit a method stands for, as a function of its training data.
FitModel make_fitter(int rows, int cols, const FitOptions& options, bool poly) {
  if (!poly) return [=](const Eigen::MatrixXd& P, const Eigen::MatrixXd& F) { return fit_linear(P, F, rows, cols, options); };
  FitOptions o = options;
  o.gate = true;
  o.shrinkage_override = -1;  // the quadratic's residuals get their own analytic λ
  return [=](const Eigen::MatrixXd& P, const Eigen::MatrixXd& F) { return fit_poly(P, F, rows, cols, o); };
}

// Per-axis RMS over the rows predicted (flagged rows are NaN), and the flagged fraction.
Eigen::Vector3d rms_finite(const Eigen::MatrixXd& pred, const Eigen::MatrixXd& F, double* flagged = nullptr) {
  Eigen::Vector3d se = Eigen::Vector3d::Zero();
  Eigen::Index n = 0;
  for (Eigen::Index i = 0; i < pred.rows(); ++i) {
    if (!pred.row(i).allFinite()) continue;
    se += (pred.row(i) - F.row(i)).cwiseAbs2().transpose();
    ++n;
  }
  if (flagged) *flagged = pred.rows() ? 1.0 - double(n) / double(pred.rows()) : 0.0;
  return n ? Eigen::Vector3d((se / double(n)).cwiseSqrt()) : Eigen::Vector3d::Constant(INFINITY);
}

// Offline lag compensation of predictions Z (k×3 at times t [s]; NaN rows: flagged, no
// measurement) with their own variances Zvar: the force random-walk intensity fitted to Z
// itself (fit_lag_noise: maximum likelihood, no measured force), then the RTS smoother,
// whose posterior is the compensated variance. Flagged rows stay NaN.
void compensate_lag(const LagSettings& lag, const std::vector<double>& t, const Eigen::MatrixXd& Z,
                    const Eigen::MatrixXd& Zvar, Eigen::MatrixXd& F, Eigen::MatrixXd& Fvar) {
  const Eigen::Index k = Z.rows();
  Eigen::MatrixXd Zs = Z, Zv = Zvar;
  for (Eigen::Index i = 0; i < k; ++i) {
    if (!Z.row(i).allFinite() || !Zvar.row(i).allFinite()) Zs.row(i).setConstant(NAN), Zv.row(i).setConstant(NAN);
  }
  LagSettings ls = lag;
  ls.q_n2_per_s = fit_lag_noise(t, Zs, Zv, lag).q_n2_per_s;
  for (Eigen::Index i = 0; i < k; ++i) {
    if (!Zs.row(i).allFinite()) Zs.row(i).setZero(), Zv.row(i).setConstant(1e12);
  }
  smooth_lag(t, Zs, Zv, ls, F, Fvar);
  for (Eigen::Index i = 0; i < k; ++i) {
    if (!Z.row(i).allFinite()) F.row(i).setConstant(NAN), Fvar.row(i).setConstant(NAN);
  }
}

Eigen::MatrixXd diag_var(const std::vector<Eigen::Matrix3d>& cov) {
  Eigen::MatrixXd v(Eigen::Index(cov.size()), 3);
  for (size_t i = 0; i < cov.size(); ++i) v.row(Eigen::Index(i)) = cov[i].diagonal().transpose();
  return v;
}

Eigen::MatrixXd sd_of(const std::vector<Eigen::Matrix3d>& cov) {
  Eigen::MatrixXd sd(Eigen::Index(cov.size()), 3);
  for (size_t i = 0; i < cov.size(); ++i) sd.row(Eigen::Index(i)) = cov[i].diagonal().cwiseSqrt().transpose();
  return sd;
}

// Method dyn: the lag clusters (estimator/lag_clusters.h) beside the whole-frame lag model,
// their σ calibrated by 5-fold CV as every method's is: out-of-fold cluster estimates (runs
// of frames dealt to the folds), through the smoother, against the measured force.
void fit_dyn(const FrameSet& fs, const session::Session& s, const FitOptions& options, bool poly, bool can_cv,
             ModelFile& mf, nlohmann::json& selection, Eigen::Vector3d& cv_rms_out) {
  const ForceStream fsm = force_stream(s);
  const std::vector<double> ft = seconds(fs.t_ns, fsm.t0_ns);
  PixelLags pl;
  LagClusterModel& lc = mf.clusters;
  lc = fit_lag_clusters(fs.P, ft, fsm.t, fsm.f, fs.rows, fs.cols, options, PixelLagSettings{}.tau_grid,
                        [&](int n) { return make_fitter(1, n, options, poly); }, &pl);
  std::vector<int> sizes;
  for (const auto& px : lc.pixels) sizes.push_back(int(px.size()));
  selection["dyn_tau_s"] = lc.tau_s;
  selection["dyn_cluster_pixels"] = sizes;
  selection["dyn_heldout_sse"] = pl.heldout_sse;
  selection["dyn_heldout_sse_single_tau"] = pl.heldout_sse_single;
  if (!can_cv) return;
  const Eigen::Index k = fs.P.rows();
  const int K = lc.clusters();
  std::vector<Eigen::MatrixXd> z(size_t(k), Eigen::MatrixXd(K, 3)), zv(size_t(k), Eigen::MatrixXd(K, 3));
  for (int c = 0; c < K; ++c) {
    const std::vector<int>& px = lc.pixels[size_t(c)];
    const Eigen::MatrixXd target = lagged_force(fsm, ft, lc.tau_s[size_t(c)]);
    const CvPredictions cvp = cv_predict(columns(fs.P, px), target, kFolds,
                                         make_fitter(1, int(px.size()), options, poly), cov_block(k));
    // Each cluster's σ calibrated against its own lagged force, out of fold: the filter
    // weighs the clusters by how well each really estimates its state.
    const Eigen::Vector3d scale = coverage_scale(cvp.F - target, sd_of(cvp.cov));
    lc.models[size_t(c)].cov_scale = scale;
    const Eigen::RowVector3d s2 = scale.cwiseAbs2().transpose();
    for (Eigen::Index i = 0; i < k; ++i) {
      const bool ok = cvp.F.row(i).allFinite() && cvp.cov[size_t(i)].allFinite();
      z[size_t(i)].row(c) = ok ? Eigen::RowVector3d(cvp.F.row(i)) : Eigen::RowVector3d::Zero();
      zv[size_t(i)].row(c) = ok ? Eigen::RowVector3d(cvp.cov[size_t(i)].diagonal().transpose().cwiseProduct(s2))
                                : Eigen::RowVector3d::Constant(INFINITY);
    }
  }
  const Eigen::Vector3d q = fit_multi_lag_noise(ft, z, zv, lc.filter_settings(lc.q_n2_per_s));
  Eigen::MatrixXd F, Fv;
  smooth_multi_lag(ft, z, zv, lc.filter_settings(q), F, Fv);
  lc.cov_scale = coverage_scale(F - fs.F, Fv.cwiseSqrt());
  cv_rms_out = rms_finite(F, fs.F);
}

}  // namespace

std::string describe(const FrameSet& fs) {
  std::string s = std::to_string(fs.P.rows()) + " of " + std::to_string(fs.n_total) + " frames used";
  if (fs.n_unregistered) s += ", " + std::to_string(fs.n_unregistered) + " not registrable";
  if (fs.n_uncovered) s += ", " + std::to_string(fs.n_uncovered) + " without force coverage";
  return s;
}

ModelFile fit(const FrameSet& fs, const RegistrationSettings& reg, const Method& method,
              const session::Session& s, FitReport* report) {
  const auto t0 = std::chrono::steady_clock::now();
  ModelFile mf;
  FitOptions options = method.options;
  bool lag = method.lag, cv = method.cv_shrinkage, poly = method.poly;
  std::string chosen = method.name;
  nlohmann::json selection = nlohmann::json::object();
  // Frame times [s]; a sequence (hold-end or stream) is what lag compensation needs.
  const std::vector<double> ft = fs.t_ns.empty() ? std::vector<double>{} : seconds(fs.t_ns, fs.t_ns.front());
  const bool sequence = is_stream(ft, mf.lag.max_gap_s);
  if (method.select) {
    // auto: λ by CV when CV beats the analytic λ on the calibration session; the lag model
    // when the lagged force explains the calibration images clearly better (10 %) than the
    // measured force. Never looks at a validation set.
    const ShrinkageChoice sc = choose_shrinkage_cv(fs.P, fs.F, fs.rows, fs.cols, options, kLambdaGrid, kFolds);
    const Eigen::Vector3d an = cv_rms(fs.P, fs.F, kFolds, linear_fit_and_predict(fs.rows, fs.cols, options));
    const double an_total = std::sqrt(an.squaredNorm() / 3.0);
    const double cv_best = *std::min_element(sc.cv_rms.begin(), sc.cv_rms.end());
    cv = cv_best < an_total;
    selection["cv_rms_analytic"] = an_total;
    selection["cv_rms_best_lambda"] = cv_best;
    const LagFit lf = fit_lag(fs, s, options);
    selection["lag_score_tau0"] = lf.score0;
    selection["lag_score"] = lf.score;
    if (fs.P.rows() >= 2 * kFolds && lf.tau_s > 0 && sequence) {
      // The lag model when its lag-compensated out-of-fold predictions (runs of frames
      // dealt to the folds, so each run is a sequence) are closer to the measured force
      // than the plain model's: what validation will score.
      const FitModel lin = make_fitter(fs.rows, fs.cols, options, false);
      const CvPredictions plain = cv_predict(fs.P, fs.F, kFolds, lin, cov_block(fs.P.rows()));
      const CvPredictions lagged = cv_predict(fs.P, lf.target, kFolds, lin, cov_block(fs.P.rows()));
      LagSettings ls = mf.lag;
      ls.tau_s = lf.tau_s, ls.q_n2_per_s = lf.q;
      Eigen::MatrixXd Fc, Fv;
      compensate_lag(ls, ft, lagged.F, diag_var(lagged.cov), Fc, Fv);
      const double r0 = rms_finite(plain.F, fs.F).norm() / std::sqrt(3.0), r1 = rms_finite(Fc, fs.F).norm() / std::sqrt(3.0);
      lag = r1 < (1 - kLagMargin) * r0;
      selection["cv_rms_plain"] = r0;
      selection["cv_rms_lag_compensated"] = r1;
    } else {
      lag = lf.score < (1 - kLagMargin) * lf.score0;  // too few frames to cross-validate, or no sequence
    }
    // The dynamics seen directly: the pixels' responses to the force history, fitted on half
    // the frames, explain the other half better lagged than not (estimator/pixel_lag.h).
    // CV of predictions on hold-end frames cannot see what lag costs a stream; this can, as
    // the lag is identified from the 500 Hz force history, not from frames during ramps.
    if (!lag && fs.P.rows() >= 12) {
      const ForceStream fsm = force_stream(s);
      const PixelLags pl = fit_pixel_lags(fs.P, seconds(fs.t_ns, fsm.t0_ns), fsm.t, fsm.f);
      selection["pixel_heldout_sse"] = pl.heldout_sse;
      selection["pixel_heldout_sse_no_lag"] = pl.heldout_sse_no_lag;
      if (pl.heldout_sse < pl.heldout_sse_no_lag) {
        lag = true;
        selection["lag_by"] = "pixel lags on held-out frames";
      }
    }
  }
  Eigen::MatrixXd target = fs.F;
  if (lag) {
    const LagFit lf = fit_lag(fs, s, options);
    target = lf.target;
    mf.lag.tau_s = lf.tau_s;
    mf.lag.q_n2_per_s = lf.q;
  }
  if (cv) {
    options.shrinkage_override =
        choose_shrinkage_cv(fs.P, target, fs.rows, fs.cols, options, kLambdaGrid, kFolds).lambda;
  }
  // Out-of-fold predictions of the method (and for auto of its quadratic alternative),
  // scored against the measured force: they choose auto's response model and calibrate
  // the covariance (the factor on σ putting 68.27 % of CV errors inside ±1σ per axis).
  CvPredictions cvp;
  Eigen::Vector3d cv_rms_chosen = Eigen::Vector3d::Zero();
  Eigen::MatrixXd cvp_comp, cvp_comp_var;  // cvp lag-compensated (lag models on a sequence)
  // Fewer than two frames per fold: no out-of-fold estimate exists; σ stays uncalibrated
  // (cov_scale 1) and auto keeps the linear model.
  const bool can_cv = fs.P.rows() >= 2 * kFolds;
  if (!can_cv) selection["cv_skipped"] = "fewer than " + std::to_string(2 * kFolds) + " frames";
  if ((method.calibrate_cov || method.select) && can_cv) {
    cvp = cv_predict(fs.P, target, kFolds, make_fitter(fs.rows, fs.cols, options, poly), cov_block(fs.P.rows()));
    cv_rms_chosen = rms_finite(cvp.F, fs.F);
  }
  const int force_levels = method.select ? count_force_levels(fs.F, kForceLevelTolerance_n, kPolyMinForceLevels) : 0;
  if (method.select) {
    selection["force_levels"] = force_levels;  // capped at kPolyMinForceLevels
    if (force_levels < kPolyMinForceLevels)
      selection["poly_skipped"] = std::to_string(force_levels) + " distinct forces (" +
                                  std::to_string(kPolyMinForceLevels) + " needed for the quadratic response)";
  }
  if (method.select && can_cv && force_levels >= kPolyMinForceLevels) {
    CvPredictions cvq = cv_predict(fs.P, target, kFolds, make_fitter(fs.rows, fs.cols, options, true), cov_block(fs.P.rows()));
    double flagged = 0;
    Eigen::Vector3d rq = rms_finite(cvq.F, fs.F, &flagged);
    Eigen::Vector3d rl = cv_rms_chosen;
    Eigen::MatrixXd cvq_comp, cvq_comp_var;
    if (lag && sequence) {
      // Lag models are scored as they will be used: compensated.
      compensate_lag(mf.lag, ft, cvp.F, diag_var(cvp.cov), cvp_comp, cvp_comp_var);
      rl = rms_finite(cvp_comp, fs.F);
      compensate_lag(mf.lag, ft, cvq.F, diag_var(cvq.cov), cvq_comp, cvq_comp_var);
      rq = rms_finite(cvq_comp, fs.F);
    }
    const double lin_total = std::sqrt(rl.squaredNorm() / 3.0), poly_total = std::sqrt(rq.squaredNorm() / 3.0);
    selection["cv_rms_linear"] = lin_total;
    selection["cv_rms_poly"] = poly_total;
    selection["cv_poly_flagged"] = flagged;
    poly = poly_total < lin_total && flagged <= 0.01;
    cv_rms_chosen = poly ? rq : rl;
    if (poly) cvp = std::move(cvq), cvp_comp = std::move(cvq_comp), cvp_comp_var = std::move(cvq_comp_var);
  }
  if (method.select) {
    if (!poly && lag && sequence && can_cv) {
      if (cvp_comp.size() == 0) compensate_lag(mf.lag, ft, cvp.F, diag_var(cvp.cov), cvp_comp, cvp_comp_var);
      cv_rms_chosen = rms_finite(cvp_comp, fs.F);
    }
    chosen = lag ? (poly ? "lag-poly" : cv ? "lag-cv" : "lag") : (poly ? "poly" : cv ? "cv" : "002-robust");
  }
  mf.model = make_fitter(fs.rows, fs.cols, options, poly)(fs.P, target);
  if (method.dyn) {
    fit_dyn(fs, s, options, poly, can_cv, mf, selection, cv_rms_chosen);
  } else if (method.select && lag) {
    // auto chose a lag model: the pixels' own lags when they fall in more than one cluster
    // (a choice made on held-out frames, estimator/pixel_lag.h); one cluster is the lag
    // model already fitted.
    ModelFile d = mf;
    nlohmann::json sel = selection;
    Eigen::Vector3d rms = cv_rms_chosen;
    fit_dyn(fs, s, options, poly, can_cv, d, sel, rms);
    // Taken when the clusters are real (more than one, estimator/pixel_lag.h) and their
    // compensated CV error on the calibration session is not above the lag model's.
    const bool cv_ok = !can_cv || rms.norm() <= cv_rms_chosen.norm();
    selection["dyn_cv_rms"] = {rms(0), rms(1), rms(2)};
    if (d.clusters.clusters() > 1 && cv_ok) {
      mf = std::move(d), selection = std::move(sel), cv_rms_chosen = rms;
      chosen = poly ? "dyn-poly" : "dyn";
    } else {
      selection["dyn_tau_s"] = d.clusters.tau_s;  // one cluster, or no better: the lag model stands
    }
  }
  if ((method.calibrate_cov || method.select) && can_cv) {
    mf.model.cov_scale = coverage_scale(cvp.F - fs.F, sd_of(cvp.cov));
    if (lag && sequence) {
      // The compensated predictions' own factor: the smoother's posterior rests on the
      // model's in-sample variance, which out-of-fold errors exceed.
      if (cvp_comp.size() == 0) compensate_lag(mf.lag, ft, cvp.F, diag_var(cvp.cov), cvp_comp, cvp_comp_var);
      mf.lag_cov_scale = coverage_scale(cvp_comp - fs.F, cvp_comp_var.cwiseSqrt());
    }
  }
  if (report) {
    report->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    report->tau_s = mf.lag.tau_s;
    report->shrinkage = mf.model.shrinkage;
    report->chosen = chosen;
    report->cov_scale = mf.model.cov_scale;
    report->cv_rms = cv_rms_chosen;
  }
  mf.registration = reg;
  mf.method = method.name;
  mf.provenance = {
      {"subject", s.subject()},
      {"sessions", {s.source.string()}},
      {"frames_total", fs.n_total},
      {"frames_used", fs.P.rows()},
      {"frames_unregistered", fs.n_unregistered},
      {"frames_uncovered", fs.n_uncovered},
      {"method", method.name},
      {"saturation", to_string(method.options.saturation)},
      {"response_curve", to_string(method.options.curve)},
      {"covariance", to_string(method.options.covariance)},
      {"shrinkage", mf.model.shrinkage},
      {"shrinkage_by", cv ? "cross-validation" : "analytic"},
      {"lag_tau_s", mf.lag.tau_s},
      {"lag_clusters_tau_s", mf.clusters.tau_s},
      {"response", poly ? "quadratic+shear-cubes" : "linear"},
      {"min_correlation", options.min_correlation},
      {"gated", mf.model.gate.size() > 0},
      {"cov_scale", {mf.model.cov_scale(0), mf.model.cov_scale(1), mf.model.cov_scale(2)}},
      {"lag_cov_scale", {mf.lag_cov_scale(0), mf.lag_cov_scale(1), mf.lag_cov_scale(2)}},
      {"cv_rms", {cv_rms_chosen(0), cv_rms_chosen(1), cv_rms_chosen(2)}},
      {"chosen_method", chosen},
      {"selection", selection},
      {"software_version", NF_VERSION},
      {"created_utc", utc_timestamp()},
      {"session_meta", s.meta},
  };
  return mf;
}

bool predict_all(const ModelFile& model, const FrameSet& fs, Eigen::MatrixXd& F, Eigen::MatrixXd& Fvar,
                 Eigen::MatrixXd* F_raw, Eigen::VectorXd* quality, std::vector<Eigen::Matrix3d>* cov,
                 std::vector<int>* gated) {
  const Eigen::Index k = fs.P.rows();
  Predictor pred(model.model);
  Eigen::MatrixXd Z(k, 3), Zvar(k, 3);
  std::vector<Eigen::Matrix3d> C(static_cast<size_t>(k));
  if (quality) quality->resize(k);
  if (gated) gated->assign(size_t(k), 0);
  for (Eigen::Index i = 0; i < k; ++i) {
    const Prediction p = pred.predict(fs.P.row(i).transpose());
    Z.row(i) = p.f.transpose();
    Zvar.row(i) = p.cov.diagonal().transpose();
    C[size_t(i)] = p.cov;
    if (quality) (*quality)(i) = p.quality;
    if (gated) (*gated)[size_t(i)] = p.gated;
  }
  if (F_raw) *F_raw = Z;
  const std::vector<double> t = k ? seconds(fs.t_ns, fs.t_ns.front()) : std::vector<double>{};
  if (k > 0 && !model.clusters.empty()) {
    // dyn: every frame through the multi-lag estimator, a single frame at steady state.
    const LagClusterModel& lc = model.clusters;
    const LagClusterPredictor cp(lc);
    std::vector<Eigen::MatrixXd> z(static_cast<size_t>(k)), zv(static_cast<size_t>(k));
    for (Eigen::Index i = 0; i < k; ++i) cp.estimate(fs.P.row(i).transpose(), z[size_t(i)], zv[size_t(i)]);
    const Eigen::Vector3d q = fit_multi_lag_noise(t, z, zv, lc.filter_settings(lc.q_n2_per_s));
    smooth_multi_lag(t, z, zv, lc.filter_settings(q), F, Fvar);
    const Eigen::RowVector3d s2 = lc.cov_scale.cwiseAbs2().transpose();
    for (Eigen::Index i = 0; i < k; ++i) {
      Fvar.row(i) = Fvar.row(i).cwiseProduct(s2);
      // No cluster measured this frame and none before it in its stream: flagged.
      if (!Fvar.row(i).allFinite() || Fvar.row(i).maxCoeff() > 1e5) F.row(i).setConstant(NAN), Fvar.row(i).setConstant(NAN);
    }
    if (cov) {
      cov->resize(size_t(k));
      for (Eigen::Index i = 0; i < k; ++i) (*cov)[size_t(i)] = Fvar.row(i).transpose().asDiagonal();
    }
    return true;
  }
  if (k == 0 || !(model.lag.tau_s > 0) || !is_stream(t, model.lag.max_gap_s)) {
    F = Z, Fvar = Zvar;
    if (cov) *cov = std::move(C);
    return false;
  }
  // The smoother runs on the model's own variance (the calibration factor taken out: it
  // was fitted to errors against the measured force, which contain the lag residue the
  // smoother removes).
  const Eigen::RowVector3d s2 = model.model.cov_scale.cwiseAbs2().transpose();
  Eigen::MatrixXd Zv = Zvar;
  for (Eigen::Index i = 0; i < k; ++i) Zv.row(i) = Zvar.row(i).cwiseQuotient(s2);
  compensate_lag(model.lag, t, Z, Zv, F, Fvar);
  const Eigen::RowVector3d l2 = model.lag_cov_scale.cwiseAbs2().transpose();
  for (Eigen::Index i = 0; i < k; ++i) Fvar.row(i) = Fvar.row(i).cwiseProduct(l2);
  if (cov) {
    cov->resize(size_t(k));
    for (Eigen::Index i = 0; i < k; ++i) (*cov)[size_t(i)] = Fvar.row(i).transpose().asDiagonal();
  }
  return true;
}

}  // namespace nf
