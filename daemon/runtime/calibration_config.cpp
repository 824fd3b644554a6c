// [haptic], [estop] and [calibrate] of the daemon's file; the trajectory settings as the run
// state and the session's meta write them (docs/calibration.md).
#include <cstdio>
#include <string>

#include "daemon/offline/pipeline.h"
#include "daemon/runtime/calibration_run.h"
#include "common/settings.h"
#include "common/error.h"

namespace nf::rt {

CalibrationConfig parse_calibration_config(const toml::table& root) {
  CalibrationConfig c;
  Settings file(root, "");  // the top level: its tables
  if (file.has("haptic")) {
    c.enabled = true;
    c.haptic = file.table("haptic");
    Settings tb(c.haptic, "haptic");
    c.backend = tb.choice("backend", "sim", {"sim", "mlhi"});
    (void)tb.raw(c.backend);  // the backend's own table: read by the device factory
    c.controller = haptic::parse_controller_settings(tb.table("controller"), "haptic.controller");
    c.supervisor = haptic::parse_supervisor_settings(tb.table("supervisor"), "haptic.supervisor");
    tb.finish();
  }
  if (file.has("estop")) {
    c.estop_configured = true;
    c.estop = haptic::parse_estop_settings(file.table("estop"), "estop");
  }
  const toml::table& cal = file.table("calibrate");
  if (!cal.empty() && !c.enabled) throw Error("calibrate: needs a [haptic] table (the device that presses the plate)");
  Settings tb(cal, "calibrate");
  c.trajectory = haptic::parse_trajectory_settings(tb.table("trajectory"), "calibrate.trajectory");
  c.method = tb.string("method", c.method);
  try {
    (void)parse_method(c.method);
  } catch (const Error& e) {
    tb.refuse("method", std::string("a fit method (") + e.what() + ")");
  }
  c.fit_frames = tb.choice("fit_frames", c.fit_frames, {"hold_end", "all"});
  c.hold_end_ms = tb.number("hold_end_ms", c.hold_end_ms, 10, 10000);
  c.resolution = tb.string("resolution", c.resolution);
  {
    int r = 0, k = 0;
    char x = 0;
    if (std::sscanf(c.resolution.c_str(), "%d%c%d", &r, &x, &k) != 3 || x != 'x' || r < 2 || k < 2 || r > 512 || k > 512)
      tb.refuse("resolution", "RxC with 2..512 each, e.g. \"20x20\"");
  }
  c.engage_s = tb.number("engage_s", c.engage_s, 0, 60);
  if (c.enabled && c.engage_s < c.controller.gain_ramp_s)
    tb.refuse("engage_s", ">= haptic.controller.gain_ramp_s (" + fmt_number(c.controller.gain_ramp_s) + ")");
  c.preload_n = tb.number("preload_n", c.preload_n, 0, 20);
  c.break_every = int(tb.integer("break_every", c.break_every, 0, 100000));
  c.break_s = tb.number("break_s", c.break_s, 0.5, 600);
  c.settle_s = tb.number("settle_s", c.settle_s, 0, 60);
  c.tare_samples = int(tb.integer("tare_samples", c.tare_samples, 1, 100000));
  c.sensor_fresh_ms = tb.number("sensor_fresh_ms", c.sensor_fresh_ms, 1, 10000);
  c.min_registered = tb.number("min_registered", c.min_registered, 0, 1);
  c.camera_timeout_ms = tb.number("camera_timeout_ms", c.camera_timeout_ms, 0, 60000);
  c.report = tb.boolean("report", c.report);
  tb.finish();
  return c;
}

namespace calib {

using haptic::TrajectorySettings;

nlohmann::json to_json(const TrajectorySettings& s) {
  return {{"grid", s.grid},
          {"df_n", s.df_n},
          {"theta_step_deg", s.theta_step_deg},
          {"mu", s.mu},
          {"fz_min_n", s.fz_min_n},
          {"fz_max_n", s.fz_max_n},
          {"fs_max_n", s.fs_max_n},
          {"order", s.order},
          {"seed", s.seed},
          {"ramp_s", s.ramp_s},
          {"hold_s", s.hold_s},
          {"ramp_rate_max_n_per_s", s.ramp_rate_max_n_per_s},
          {"validation_points", s.validation_points},
          {"validation_seed", s.validation_seed}};
}

TrajectorySettings trajectory_from_json(const nlohmann::json& j) {
  TrajectorySettings s;
  s.grid = j.at("grid");
  s.df_n = j.at("df_n");
  s.theta_step_deg = j.at("theta_step_deg");
  s.mu = j.at("mu");
  s.fz_min_n = j.at("fz_min_n");
  s.fz_max_n = j.at("fz_max_n");
  s.fs_max_n = j.at("fs_max_n");
  s.order = j.at("order");
  s.seed = j.at("seed");
  s.ramp_s = j.at("ramp_s");
  s.hold_s = j.at("hold_s");
  s.ramp_rate_max_n_per_s = j.at("ramp_rate_max_n_per_s");
  s.validation_points = j.at("validation_points");
  s.validation_seed = j.at("validation_seed");
  return s;
}

nlohmann::json vec(const Eigen::Vector3d& v) { return {v[0], v[1], v[2]}; }

}  // namespace calib
}  // namespace nf::rt
