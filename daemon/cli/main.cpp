// nailforce: the command-line tool for technicians and scripts (docs/cli.md).
//
// Exit codes: 0 success; 1 bad input or a failed operation (the message names the file,
// field and value); 2 usage error; 3 validation ran but exceeded a --max-rms limit;
// 70 internal error (a bug: please report it with the message).
#include <cmath>
#include <cstdio>
#include <iostream>
#include <optional>
#include <regex>
#include <thread>

#include <CLI/CLI.hpp>

#include "daemon/cli/calibrate_command.h"
#include "daemon/cli/atlas_commands.h"
#include "daemon/cli/daemon_commands.h"
#include "daemon/cli/view_command.h"
#include "daemon/cli/progress.h"
#include "daemon/offline/pipeline.h"
#include "daemon/offline/report.h"
#include "session/session.h"
#include "common/error.h"
#include "estimator/model_file.h"
#include "common/output_files.h"
#include "nailforce/version.h"

namespace {

using namespace nf;

constexpr int kExitBadInput = 1;
constexpr int kExitUsage = 2;
constexpr int kExitOverLimit = 3;
constexpr int kExitInternal = 70;

struct Common {
  bool quiet = false;
  int threads = int(std::max(1u, std::thread::hardware_concurrency()));
  double window_ms = 5.0;

  PairingSettings pairing() const {
    PairingSettings p;
    p.half_window_ns = int64_t(window_ms * 1e6);
    p.max_gap_ns = std::max<int64_t>(p.max_gap_ns, p.half_window_ns + 1'000'000);
    return p;
  }
};

void add_common(CLI::App* app, Common& c, bool pairing) {
  app->add_flag("-q,--quiet", c.quiet, "No progress display");
  app->add_option("--threads", c.threads, "Worker threads for registration")->check(CLI::Range(1, 64));
  if (pairing) {
    app->add_option("--window-ms", c.window_ms,
                    "Half-width of the exposure window whose mean force pairs with a frame [ms]")
        ->check(CLI::Range(0.1, 100.0));
  }
}

std::pair<int, int> parse_resolution(const std::string& s) {
  static const std::regex re(R"((\d+)x(\d+))");
  std::smatch m;
  if (!std::regex_match(s, m, re)) throw Error("--resolution '" + s + "': expected ROWSxCOLS, e.g. 20x20");
  const int r = std::stoi(m[1]), c = std::stoi(m[2]);
  if (r < 2 || c < 2 || r > 512 || c > 512) throw Error("--resolution '" + s + "': rows and cols must be 2..512");
  return {r, c};
}

int channel_index(const std::string& s) {
  if (s == "red" || s == "r") return 0;
  if (s == "green" || s == "g") return 1;
  if (s == "blue" || s == "b") return 2;
  throw Error("--channel '" + s + "': expected red, green or blue");
}

void describe_session(const session::Session& s, const std::string& path) {
  std::fprintf(stderr, "%s: %zu frames %dx%d, %zu force samples%s%s\n", path.c_str(), s.frame_count(), s.width,
               s.height, s.forces.size(), s.subject().empty() ? "" : ", subject ", s.subject().c_str());
}

session::Session open_verbose(const std::string& path, bool quiet) {
  session::Session s = session::open_session(path);
  if (!quiet) describe_session(s, path);
  return s;
}

FrameSet register_verbose(const session::Session& s, const RegistrationSettings& reg,
                                   const Common& c, bool keep_uncovered = false) {
  cli::TerminalProgress bar("registering", !c.quiet);
  FrameSet fs = offline::register_session(
      s, reg, c.pairing(), [&](size_t d, size_t t) { bar(d, t); }, c.threads, keep_uncovered);
  bar.finish();
  if (!c.quiet) {
    std::fprintf(stderr, "%s\n", describe(fs).c_str());
    for (const auto& p : fs.problems) std::fprintf(stderr, "  %s\n", p.c_str());
  }
  return fs;
}

// An HDF5 session being copied: the same force range as an import directory's forces.csv.
void check_force_range(const session::Session& s, const std::string& path, double max_force_n) {
  static const char* axis[3] = {"fx", "fy", "fz"};
  for (size_t i = 0; i < s.forces.size(); ++i) {
    for (size_t k = 0; k < 3; ++k) {
      if (std::abs(s.forces[i].w[k]) <= max_force_n) continue;
      char b[160];
      std::snprintf(b, sizeof b, "%s = %g N at t_ns %lld is outside the force sensor's range (|%s| <= %g N)",
                    axis[k], s.forces[i].w[k], static_cast<long long>(s.forces[i].t_ns), axis[k], max_force_n);
      throw Error(path + ": /forces/wrench row " + std::to_string(i) + ": " + b +
                  "; --max-force raises the limit");
    }
  }
}

int cmd_import(const std::string& in, const std::string& out_path, bool allow_uncovered, double max_force_n,
               const Common& c) {
  out::check_output_file(out_path, {in});
  session::Session s;
  if (std::filesystem::is_directory(in)) {
    s = session::read_import_dir(in, max_force_n);
    if (!c.quiet) describe_session(s, in);
  } else {
    s = open_verbose(in, c.quiet);
    check_force_range(s, in, max_force_n);
  }
  const PairingSettings pairing = c.pairing();
  size_t uncovered = 0;
  for (size_t i = 0; i < s.frame_count(); ++i) {
    if (pair_force(s.forces, s.frame_t_ns[i], pairing).covered) continue;
    if (!allow_uncovered) {
      throw Error(in + ": frame " + std::to_string(i) + " (t_ns " + std::to_string(s.frame_t_ns[i]) +
                  ") has no force coverage within ±" + std::to_string(c.window_ms) +
                  " ms (forces cover t_ns " + std::to_string(s.forces.front().t_ns) + ".." +
                  std::to_string(s.forces.back().t_ns) +
                  "); fix the recording or pass --allow-uncovered to import it flagged");
    }
    ++uncovered;
  }
  cli::TerminalProgress bar("importing", !c.quiet);
  session::write_session_h5(s, out_path, [&](size_t d, size_t t) { bar(d, t); });
  bar.finish();
  std::printf("wrote %s: %zu frames, %zu force samples, %zu labels%s\n", out_path.c_str(), s.frame_count(),
              s.forces.size(), s.labels.size(),
              uncovered ? (", " + std::to_string(uncovered) + " frames without force coverage").c_str() : "");
  return 0;
}

// "effective delay (...): fx 182 ms, ..." or why there is none.
std::string delay_line(const offline::Validation& v) {
  if (!v.stream) return "effective delay: none (not a stream: frames more than 0.2 s apart, e.g. hold ends)\n";
  std::string s = "effective delay (prediction behind the force, cross-correlation peak vs " +
                  std::string(v.delay_reference == "force_history" ? "the 500 Hz force" : "the frames' force") + "):";
  static const char* axis[3] = {"fx", "fy", "fz"};
  for (size_t a = 0; a < 3; ++a) {
    char b[64];
    if (std::isfinite(v.delay_ms[a])) {
      std::snprintf(b, sizeof b, " %s %.0f ms (r %.2f)", axis[a], v.delay_ms[a], v.delay_corr[a]);
    }
    else {
      std::snprintf(b, sizeof b, " %s none (no peak in -500..1000 ms)", axis[a]);
    }
    s += b;
    if (a < 2) s += ",";
  }
  return s + "\n";
}

// The scored frames' predictions, to 9 significant digits (docs/cli.md "validate").
void write_validation_predictions(const offline::Validation& v, const std::string& path) {
  std::string csv =
      "frame,t_ns,fx,fy,fz,sd_fx,sd_fy,sd_fz,raw_fx,raw_fy,raw_fz,measured_fx,measured_fy,measured_fz,quality\n";
  char line[512];
  for (Eigen::Index i = 0; i < Eigen::Index(v.n); ++i) {
    std::snprintf(line, sizeof line, "%zu,%lld,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.6g\n",
                  v.frame[size_t(i)], static_cast<long long>(v.t_ns[size_t(i)]), v.predicted(i, 0), v.predicted(i, 1),
                  v.predicted(i, 2), v.sigma(i, 0), v.sigma(i, 1), v.sigma(i, 2), v.predicted_raw(i, 0),
                  v.predicted_raw(i, 1), v.predicted_raw(i, 2), v.measured(i, 0), v.measured(i, 1), v.measured(i, 2),
                  v.quality(i));
    csv += line;
  }
  out::write_text_atomically(path, csv);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"nailforce " NF_VERSION
               ": fingertip force from fingernail images.\n"
               "Offline: import, fit, validate, predict, report. Force frame and units: docs/force-frame.md."};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string(NF_VERSION));
  Common c;

  // import
  std::string imp_in, imp_out;
  bool allow_uncovered = false;
  auto* imp = app.add_subcommand("import", "Import a directory (PNG frames + CSV) into an HDF5 session file");
  imp->add_option("DIR", imp_in, "Import directory (or an HDF5 session to copy)")->required();
  imp->add_option("-o,--output", imp_out, "Session file to write (SESSION.h5)")->required();
  imp->add_flag("--allow-uncovered", allow_uncovered, "Keep frames whose exposure window has no force samples");
  double max_force = session::kDefaultMaxForceN;
  imp->add_option("--max-force", max_force,
                  "Refuse force samples with |fx|, |fy| or |fz| above this (the sensor's range) [N]")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  add_common(imp, c, true);

  // fit
  std::string fit_in, fit_out, resolution = "20x20", method_name = "002-robust", channel = "green";
  std::optional<std::string> saturation, covariance;
  double sat_fraction = 0.2, crop_aspect = 1.0;
  auto* fit = app.add_subcommand("fit", "Fit a subject's force model from a calibration session");
  fit->add_option("SESSION", fit_in, "HDF5 session file or import directory")->required();
  fit->add_option("-o,--output", fit_out, "Model file to write (MODEL.h5)")->required();
  fit->add_option("--resolution", resolution, "Registered image size ROWSxCOLS")->capture_default_str();
  fit->add_option("--method", method_name, "Fit method: 002 (the maglev paper as written), 002-robust, lag, cv, lag-cv, 001-sigmoid, 001-lwls or auto (docs/accuracy.md)")
      ->capture_default_str();
  fit->add_option("--saturation", saturation, "Override the method's saturation handling: none, 002, force-range");
  fit->add_option("--covariance", covariance, "Override the method's weight matrix: images, residual, shrunk");
  fit->add_option("--saturation-fraction", sat_fraction, "Gradient fraction bounding the response range")
      ->check(CLI::Range(0.01, 0.99))->capture_default_str();
  fit->add_option("--channel", channel, "Colour channel to model: red, green, blue")->capture_default_str();
  fit->add_option("--crop-aspect", crop_aspect, "Registration crop length / finger width")
      ->check(CLI::Range(0.2, 5.0))->capture_default_str();
  add_common(fit, c, true);

  // validate
  std::string val_model, val_session;
  bool json = false;
  std::optional<double> max_shear, max_normal;
  auto* val = app.add_subcommand("validate", "RMS error of a model's predictions on a session");
  val->add_option("MODEL", val_model, "Model file")->required();
  val->add_option("SESSION", val_session, "HDF5 session file or import directory")->required();
  val->add_flag("--json", json, "Print one JSON object (rms_fx, rms_fy, rms_fz [N], n, ...) on stdout");
  val->add_option("--max-rms-shear", max_shear, "Exit 3 if fx or fy RMS exceeds this [N]");
  val->add_option("--max-rms-normal", max_normal, "Exit 3 if fz RMS exceeds this [N]");
  bool val_live = false;
  std::string val_predictions;
  val->add_flag("--live", val_live,
                "Also run the daemon's causal per-frame path over the frames in order and report it beside "
                "the offline figures (JSON: the object \"live\")");
  val->add_option("--predictions", val_predictions,
                  "Write the scored frames' predictions as CSV (the live ones with --live)");
  add_common(val, c, true);

  // predict
  std::string pr_model, pr_session, pr_out;
  auto* pr = app.add_subcommand("predict", "Predict force for every frame of a session, as CSV");
  pr->add_option("MODEL", pr_model, "Model file")->required();
  pr->add_option("SESSION", pr_session, "HDF5 session file or import directory")->required();
  pr->add_option("-o,--output", pr_out, "CSV file to write (predictions.csv)")->required();
  add_common(pr, c, true);

  // report
  std::string rep_model, rep_session, rep_out, rep_ticks;
  auto* rep = app.add_subcommand("report", "Validation report: plots of measured against predicted force, RMS table");
  rep->add_option("MODEL", rep_model, "Model file")->required();
  rep->add_option("SESSION", rep_session, "HDF5 session file or import directory")->required();
  rep->add_option("-o,--output", rep_out, "Report directory to write")->required();
  rep->add_option("--ticks", rep_ticks,
                  "A calibration run's tick log (SESSION.ticks.csv): adds the force-tracking section")
      ->check(CLI::ExistingFile);
  std::string rep_study, rep_sizes;
  rep->add_option("--resolution-study", rep_study,
                  "Calibration session to refit at each size (the model's method) for the resolution study section")
      ->check(CLI::ExistingPath);
  rep->add_option("--resolutions", rep_sizes, "Sizes N of the study's N×N images (default 5,10,15,20,30,40,50)");
  add_common(rep, c, true);

  nf::cli::DaemonCommands daemon_commands(app);
  nf::cli::AtlasCommands atlas_commands(app);
  nf::cli::CalibrateCommand calibrate_command(app);
  nf::cli::ViewCommand view_command(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    return rc == 0 ? 0 : kExitUsage;
  }

  try {
    if (int rc = 0; daemon_commands.dispatch(rc)) return rc;
    if (int rc = 0; calibrate_command.dispatch(rc)) return rc;  // has its own Ctrl-C handling
    if (int rc = 0; view_command.dispatch(rc)) return rc;
    // The offline commands write files: Ctrl-C or SIGTERM removes their temporaries first.
    out::remove_temporaries_on_signals();
    if (int rc = 0; atlas_commands.dispatch(rc)) return rc;
    if (*imp) return cmd_import(imp_in, imp_out, allow_uncovered, max_force, c);

    if (*fit) {
      RegistrationSettings reg;
      std::tie(reg.rows, reg.cols) = parse_resolution(resolution);
      reg.channel = channel_index(channel);
      reg.crop_aspect = crop_aspect;
      Method m = parse_method(method_name);
      if (saturation) m.options.saturation = parse_saturation_method(*saturation), m.name += "+sat=" + *saturation;
      if (covariance) m.options.covariance = parse_covariance_method(*covariance), m.name += "+cov=" + *covariance;
      m.options.saturation_fraction = sat_fraction;
      out::check_output_file(fit_out, {fit_in});  // before the long work, not after it
      session::Session s = open_verbose(fit_in, c.quiet);
      FrameSet fs = register_verbose(s, reg, c);
      FitReport fr;
      ModelFile mf = nf::fit(fs, reg, m, s, &fr);
      mf.provenance["sessions"] = {fit_in};
      write_model(mf, fit_out);
      std::printf("wrote %s: method %s, %dx%d, %lld frames, fit %.2f s, lag tau %.3f s, shrinkage %.3f\n",
                  fit_out.c_str(), (m.select ? m.name + " -> " + fr.chosen : m.name).c_str(), reg.rows, reg.cols,
                  static_cast<long long>(fs.P.rows()), fr.seconds, fr.tau_s, fr.shrinkage);
      return 0;
    }

    if (*val || *rep) {
      const std::string& mp = *val ? val_model : rep_model;
      const std::string& sp = *val ? val_session : rep_session;
      if (*rep && !rep_sizes.empty() && rep_study.empty()) {
        throw Error("--resolutions needs --resolution-study CALIBRATION_SESSION");
      }
      const std::vector<int> study_sizes =
          rep_sizes.empty() ? offline::default_study_sizes() : offline::parse_study_sizes(rep_sizes);
      if (*rep) offline::check_report_dir(rep_out);  // before the long work, not after it
      const bool live = *val && val_live;
      if (*val && !val_predictions.empty()) out::check_output_file(val_predictions, {mp, sp});
      const ModelFile mf = read_model(mp);
      session::Session s = open_verbose(sp, c.quiet);
      // The live path sees every registered frame, with a measured force or not, as the
      // daemon would; the offline figures are of the covered ones, as without --live.
      const FrameSet fs_all = register_verbose(s, mf.registration, c, live);
      const FrameSet fs = live ? offline::covered_only(fs_all) : fs_all;
      const offline::Validation v = offline::validate(mf, fs, &s.forces);
      std::optional<offline::Validation> lv;
      if (live) lv = offline::validate_live(mf, fs_all, &s.forces);
      if (*rep) {
        std::optional<offline::ResolutionStudy> study;
        if (!rep_study.empty()) {
          // The method the model was fitted with; for auto, what auto chose at its size.
          std::string name = mf.provenance.value("chosen_method", mf.method);
          Method m = parse_method(name);
          const session::Session cal = open_verbose(rep_study, c.quiet);
          cli::TerminalProgress bar("resolution study", !c.quiet);
          study = offline::resolution_study(cal, s, m, mf.registration, c.pairing(), study_sizes, c.threads,
                                            [&](size_t d, size_t t) { bar(d, t); });
          bar.finish();
        }
        offline::write_report(rep_out, mf, v, sp, mp, rep_ticks, study ? &*study : nullptr);
        if (study) std::printf("%s", offline::resolution_table(*study).c_str());
        std::printf("%s", offline::rms_table(v, "Validation of " + mp + " on " + sp).c_str());
        std::printf("wrote %s/index.html\n", rep_out.c_str());
        return 0;
      }
      if (!val_predictions.empty()) write_validation_predictions(lv ? *lv : v, val_predictions);
      if (json) {
        nlohmann::json j = v.to_json();
        if (lv) j["live"] = lv->to_json();
        std::printf("%s\n", j.dump().c_str());
      } else {
        std::printf("%s", offline::rms_table(v, "Validation of " + mp + " on " + sp + " (offline)").c_str());
        std::printf("%s", delay_line(v).c_str());
        if (lv) {
          std::printf("\n%s", offline::rms_table(*lv, "Live: the daemon's causal path over the same frames").c_str());
          std::printf("%s", delay_line(*lv).c_str());
          std::printf("live / offline RMS: fx %.2f, fy %.2f, fz %.2f\n", lv->rms[0] / v.rms[0], lv->rms[1] / v.rms[1],
                      lv->rms[2] / v.rms[2]);
        }
        if (!val_predictions.empty()) {
          std::printf("wrote %s: %zu %s predictions\n", val_predictions.c_str(), (lv ? *lv : v).n,
                      lv ? "live" : "offline");
        }
      }
      bool over = false;
      if (max_shear && (v.rms[0] > *max_shear || v.rms[1] > *max_shear)) over = true;
      if (max_normal && v.rms[2] > *max_normal) over = true;
      if (over) {
        std::fprintf(stderr, "validate: RMS error above the limit (shear %.3f/%.3f N, normal %.3f N)\n",
                     v.rms[0], v.rms[1], v.rms[2]);
        return kExitOverLimit;
      }
      return 0;
    }

    if (*pr) {
      out::check_output_file(pr_out, {pr_model, pr_session});  // before the long work
      const ModelFile mf = read_model(pr_model);
      session::Session s = open_verbose(pr_session, c.quiet);
      FrameSet fs = register_verbose(s, mf.registration, c, true);
      Eigen::MatrixXd pf, pvar;
      Eigen::VectorXd pq;
      predict_all(mf, fs, pf, pvar, nullptr, &pq);  // lag-compensated on frame streams
      std::string csv = "frame,t_ns,fx,fy,fz,sd_fx,sd_fy,sd_fz,quality,measured_fx,measured_fy,measured_fz\n";
      char line[512];
      for (Eigen::Index i = 0; i < fs.P.rows(); ++i) {
        const Eigen::RowVector3d sd = pvar.row(i).cwiseSqrt();
        int n = std::snprintf(line, sizeof line, "%zu,%lld,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.3f", fs.frame[size_t(i)],
                              static_cast<long long>(fs.t_ns[size_t(i)]), pf(i, 0), pf(i, 1), pf(i, 2), sd[0], sd[1],
                              sd[2], pq(i));
        if (fs.covered[size_t(i)]) {
          std::snprintf(line + n, sizeof line - size_t(n), ",%.4f,%.4f,%.4f", fs.F(i, 0), fs.F(i, 1), fs.F(i, 2));
        } else {
          std::snprintf(line + n, sizeof line - size_t(n), ",,,");
        }
        csv += line;
        csv += "\n";
      }
      out::write_text_atomically(pr_out, csv);
      std::printf("wrote %s: %lld predictions (%zu frames not registrable)\n", pr_out.c_str(),
                  static_cast<long long>(fs.P.rows()), fs.n_unregistered);
      return 0;
    }
  } catch (const Error& e) {
    std::fprintf(stderr, "nailforce: %s\n", e.what());
    return kExitBadInput;
  } catch (const std::filesystem::filesystem_error& e) {
    std::fprintf(stderr, "nailforce: %s\n", e.what());
    return kExitBadInput;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nailforce: internal error: %s\n", e.what());
    return kExitInternal;
  }
  return kExitUsage;
}
