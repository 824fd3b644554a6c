// The end of a calibration run (docs/calibration.md "Procedure" fitting, "Fit frames"): the
// session's frames registered, the fit and validation frames selected from the completed
// holds, the fit, the validation on the held-out points, the model and report written, the
// model loaded live.
#include <algorithm>
#include <climits>
#include <cstdio>
#include <string>
#include <vector>

#include "daemon/offline/pipeline.h"
#include "daemon/offline/report.h"
#include "daemon/runtime/calibration_run.h"
#include "session/session.h"
#include "common/error.h"
#include "estimator/model_file.h"

namespace nf::rt::calib {

namespace {

FrameSet subset(const FrameSet& a, const std::vector<Eigen::Index>& rows) {
  FrameSet b;
  b.rows = a.rows;
  b.cols = a.cols;
  b.P.resize(Eigen::Index(rows.size()), a.P.cols());
  b.F.resize(Eigen::Index(rows.size()), 3);
  for (size_t k = 0; k < rows.size(); ++k) {
    b.P.row(Eigen::Index(k)) = a.P.row(rows[k]);
    b.F.row(Eigen::Index(k)) = a.F.row(rows[k]);
    b.frame.push_back(a.frame[size_t(rows[k])]);
    b.t_ns.push_back(a.t_ns[size_t(rows[k])]);
    b.covered.push_back(a.covered[size_t(rows[k])]);
  }
  b.n_total = rows.size();
  return b;
}

struct Selection {
  std::vector<Eigen::Index> cal, val;  // rows of the registered frames
};

// fit_frames "hold_end": the frames whose exposure lies within the last hold_end_ms of a
// completed hold; "all": every frame from the first calibration (validation) ramp to the
// last calibration (validation) hold's end.
Selection select_frames(const RunContext& ctx, const FrameSet& all, const std::vector<HoldWindow>& windows) {
  const CalibrationConfig& cfg = ctx.cfg;
  const double exp_ns = double(ctx.env.exposure_ns);
  Selection sel;
  int64_t cal_lo = INT64_MAX, cal_hi = INT64_MIN, val_lo = INT64_MAX, val_hi = INT64_MIN;
  for (const auto& w : windows) {
    auto& lo = w.phase == CalPhase::calibration ? cal_lo : val_lo;
    auto& hi = w.phase == CalPhase::calibration ? cal_hi : val_hi;
    lo = std::min(lo, w.start_ns - int64_t(1e9 * ctx.r.traj.ramp_s));
    hi = std::max(hi, w.end_ns);
  }
  for (Eigen::Index i = 0; i < all.P.rows(); ++i) {
    const int64_t t = all.t_ns[size_t(i)];
    bool in_hold_end = false;
    CalPhase ph = CalPhase::none;
    for (const auto& w : windows) {
      if (double(t) - exp_ns / 2 >= double(w.end_ns) - 1e6 * cfg.hold_end_ms && double(t) + exp_ns / 2 <= double(w.end_ns) &&
          t >= w.start_ns) {
        in_hold_end = true;
        ph = w.phase;
        break;
      }
    }
    if (cfg.fit_frames == "hold_end") {
      if (!in_hold_end) continue;
      (ph == CalPhase::calibration ? sel.cal : sel.val).push_back(i);
    } else {
      if (t >= cal_lo && t <= cal_hi) sel.cal.push_back(i);
      else if (t >= val_lo && t <= val_hi) sel.val.push_back(i);
    }
  }
  return sel;
}

}  // namespace

nlohmann::json fit_and_publish(RunContext& ctx) {
  const CalibrationConfig& cfg = ctx.cfg;
  const Run& r = ctx.r;
  const int64_t t_fit0 = ctx.clock.now_ns();
  session::Session s = session::open_session(r.session);
  RegistrationSettings reg;
  std::sscanf(cfg.resolution.c_str(), "%dx%d", &reg.rows, &reg.cols);
  PairingSettings pairing;
  FrameSet all = offline::register_session(s, reg, pairing, {}, 2);
  const Selection sel = select_frames(ctx, all, read_hold_windows(r.session));
  if (sel.cal.size() < 10)
    throw Error("only " + std::to_string(sel.cal.size()) + " calibration frames usable (" + describe(all) +
                "): too few to fit");
  const FrameSet cal = subset(all, sel.cal), val = subset(all, sel.val);
  const Method method = parse_method(r.method);
  FitReport fr;
  ModelFile mf = nf::fit(cal, reg, method, s, &fr);
  mf.provenance["sessions"] = {r.session.string()};
  mf.provenance["calibration"] = {{"subject", r.subject}, {"fit_frames", cfg.fit_frames},
                                  {"frames", sel.cal.size()}, {"trajectory", to_json(r.traj)}};
  write_model(mf, r.model_path);
  nlohmann::json res = {{"model", r.model_path.string()},
                        {"method", method.select ? method.name + " -> " + fr.chosen : method.name},
                        {"fit_frames", cfg.fit_frames},
                        {"calibration_frames", sel.cal.size()},
                        {"validation_frames", sel.val.size()},
                        {"fit_s", fr.seconds},
                        {"tau_s", fr.tau_s},
                        {"tick_log", r.tick_log.string()}};
  if (val.P.rows() > 0) {
    const offline::Validation v = offline::validate(mf, val);
    res["validation"] = v.to_json();
    if (cfg.report) {
      offline::write_report(r.report_dir, mf, v, r.session.string(), r.model_path.string(), r.tick_log);
      res["report"] = (r.report_dir / "index.html").string();
    }
  }
  res["seconds"] = 1e-9 * double(ctx.clock.now_ns() - t_fit0);
  const std::string id = ctx.env.load_model(r.model_path);
  res["model_id"] = id;
  ctx.env.event(ctx.clock.now_ns(), {{"event", "calib_model"}, {"result", res}});
  return res;
}

}  // namespace nf::rt::calib
