#include "daemon/offline/report.h"

#include <cmath>
#include <cstdio>
#include <set>
#include <sstream>

#include "daemon/offline/plot.h"
#include "daemon/offline/tracking.h"
#include "common/error.h"
#include "common/output_files.h"
#include "nailforce/version.h"

namespace nf::offline {

namespace {

constexpr const char* kAxis[3] = {"fx", "fy", "fz"};
const cv::Scalar kMeasured{60, 60, 60}, kPredicted{200, 90, 20};

std::string f3(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3f", v);
  return b;
}
std::string pct(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.0f%%", 100 * v);
  return b;
}

}  // namespace

std::string rms_table(const Validation& v, const std::string& title) {
  std::string s = title + "\n";
  s += "| axis | RMS error [N] | bias [N] | max abs [N] | within 1σ | within 2σ |\n";
  s += "|------|---------------|----------|-------------|-----------|-----------|\n";
  for (size_t a = 0; a < 3; ++a) {
    s += "| " + std::string(kAxis[a]) + "   | " + f3(v.rms[a]) + "         | " + f3(v.bias[a]) +
         "   | " + f3(v.max_abs[a]) + "       | " + pct(v.within_1sigma[a]) + "       | " +
         pct(v.within_2sigma[a]) + "       |\n";
  }
  s += std::to_string(v.n) + " frames predicted of " + std::to_string(v.n_total);
  if (v.n_unregistered) s += ", " + std::to_string(v.n_unregistered) + " not registrable";
  if (v.n_uncovered) s += ", " + std::to_string(v.n_uncovered) + " without force coverage";
  s += "; median fit quality " + f3(v.median_quality) + " (about 1 for frames like the calibration set)\n";
  return s;
}

const out::DirKind& report_dir_kind() {
  static const out::DirKind kind{
      "report", ".nailforce-report",
      nlohmann::json{{"format", "nailforce-report"},
                     {"format_version", 1},
                     {"software_version", NF_VERSION},
                     {"note", "written by nailforce report (or a calibration run); replaced only while this "
                              "directory holds nothing but the report's own files"}}
              .dump(2) +
          "\n",
      [](const std::filesystem::path& rel, bool is_dir) {
        static const std::set<std::string> files = {
            "index.html",   "report.md",    "rms.json",          "fx.png",        "fy.png",
            "fz.png",       "scatter.png",  "tracking.json",     "tracking.png",  "tracking_zoom.png",
            "setpoints.png", "resolution.json", "resolution.png"};
        return !is_dir && !rel.has_parent_path() && files.count(rel.string()) > 0;
      }};
  return kind;
}

void check_report_dir(const std::filesystem::path& dir) { out::check_replaceable_dir(dir, report_dir_kind()); }

void write_report(const std::filesystem::path& dir, const ModelFile& model, const Validation& v,
                  const std::string& session_path, const std::string& model_path,
                  const std::filesystem::path& tick_log, const ResolutionStudy* resolution) {
  out::write_dir_atomically(dir, report_dir_kind(), [&](const std::filesystem::path& tmp) {
    const Eigen::Index n = Eigen::Index(v.n);
    std::vector<double> idx(static_cast<size_t>(n));
    for (Eigen::Index i = 0; i < n; ++i) idx[size_t(i)] = double(i);
    std::vector<Axes> scatter;
    for (int a = 0; a < 3; ++a) {
      Series meas{"measured", idx, {}, kMeasured, true, 2, {}};
      Series pred{"predicted, band 2 sd", idx, {}, kPredicted, true, 2, {}};
      Series sc{"", {}, {}, kPredicted, false, 2, {}};
      for (Eigen::Index i = 0; i < n; ++i) {
        meas.y.push_back(v.measured(i, a));
        pred.y.push_back(v.predicted(i, a));
        pred.band.push_back(2 * v.sigma(i, a));
        sc.x.push_back(v.measured(i, a));
        sc.y.push_back(v.predicted(i, a));
      }
      Axes ax;
      ax.title = std::string(kAxis[a]) + ": measured and predicted, RMS error " + f3(v.rms[size_t(a)]) + " N";
      ax.xlabel = "validation image";
      ax.ylabel = std::string(kAxis[a]) + " [N]";
      ax.series = {pred, meas};
      save_png(tmp / (std::string(kAxis[a]) + ".png"), render_plots({ax}, 1, 900, 360));
      Axes s;
      s.title = std::string(kAxis[a]) + " (RMS " + f3(v.rms[size_t(a)]) + " N)";
      s.xlabel = "measured [N]";
      s.ylabel = "predicted [N]";
      s.identity_line = true;
      s.series = {sc};
      scatter.push_back(s);
    }
    save_png(tmp / "scatter.png", render_plots(scatter, 3, 420, 400));

    nlohmann::json j = v.to_json();
    j["model"] = model_path;
    j["session"] = session_path;
    j["method"] = model.method;
    j["resolution"] = std::to_string(model.model.rows) + "x" + std::to_string(model.model.cols);
    out::write_text_file(tmp / "rms.json", j.dump(2) + "\n");

    // Force tracking of the calibration run that recorded the session.
    std::string tracking_md, tracking_html;
    if (!tick_log.empty()) {
      // A tick log that cannot be read or analysed is reported in the report; a failure to
      // write (a full disk) fails the report.
      std::vector<TickRow> ticks;
      TrackingSummary ts;
      std::string unavailable;
      try {
        ticks = read_tick_log(tick_log);
        ts = analyse_tracking(ticks);
      } catch (const std::exception& e) {
        unavailable = e.what();
      }
      if (unavailable.empty()) {
        write_tracking_plots(tmp, ticks, ts);
        nlohmann::json tj = {{"tick_log", tick_log.string()},
                             {"setpoints", ts.setpoints.size()},
                             {"on_true_force", ts.truth},
                             {"settling_median_s", ts.settling_median_s},
                             {"settling_p95_s", ts.settling_p95_s},
                             {"settling_max_s", ts.settling_max_s},
                             {"overshoot_median", ts.overshoot_median},
                             {"overshoot_max", ts.overshoot_max},
                             {"hold_rms_median_n", ts.hold_rms_median_n},
                             {"hold_rms_max_n", ts.hold_rms_max_n},
                             {"unsettled", ts.unsettled}};
        for (auto it = tj.begin(); it != tj.end(); ++it)
          if (it->is_number_float() && !std::isfinite(it->get<double>())) *it = nullptr;
        out::write_text_file(tmp / "tracking.json", tj.dump(2) + "\n");
        tracking_md = "\n## Force tracking\n\n" + tracking_table(ts) +
                      "\n![tracking](tracking.png)\n![first setpoints](tracking_zoom.png)\n![per setpoint](setpoints.png)\n";
        tracking_html = "<h2>Force tracking</h2><pre>" + tracking_table(ts) +
                        "</pre><img src=tracking.png><br><img src=tracking_zoom.png><br><img src=setpoints.png>\n";
      } else {
        tracking_md = "\n## Force tracking\n\nnot available: " + unavailable + "\n";
        tracking_html = "<h2>Force tracking</h2><p>not available: " + unavailable + "</p>\n";
      }
    }
    // Accuracy against the registered size, refitted on the calibration session.
    std::string resolution_md, resolution_html;
    if (resolution) {
      out::write_text_file(tmp / "resolution.json", to_json(*resolution).dump(2) + "\n");
      const std::string rt = resolution_table(*resolution);
      if (!resolution->points.empty()) plot_resolution(*resolution, tmp / "resolution.png");
      const std::string img = resolution->points.empty() ? "" : "resolution.png";
      resolution_md = "\n## Resolution study\n\nThe calibration session refitted with " + resolution->method +
                      " at each size and validated on this session.\n\n" + rt +
                      (img.empty() ? "" : "\n![resolution](resolution.png)\n");
      resolution_html = "<h2>Resolution study</h2><p>The calibration session refitted with " + resolution->method +
                        " at each size and validated on this session.</p><pre>" + rt + "</pre>" +
                        (img.empty() ? "" : "<img src=resolution.png>") + "\n";
    }
    const std::string table = rms_table(v, "Validation of " + model_path + " on " + session_path);
    std::ostringstream md;
    md << "# nailforce validation report\n\n"
       << "- model: `" << model_path << "` (method " << model.method << ", " << model.model.rows << "x"
       << model.model.cols << ", fitted on " << model.model.n_samples << " frames)\n"
       << "- session: `" << session_path << "`\n"
       << "- subject: " << model.provenance.value("subject", std::string("?")) << "\n"
       << "- force frame and units: docs/force-frame.md (newtons)\n\n"
       << table << "\n"
       << "![fx](fx.png)\n![fy](fy.png)\n![fz](fz.png)\n![scatter](scatter.png)\n" << tracking_md
       << resolution_md;
    out::write_text_file(tmp / "report.md", md.str());
    std::ostringstream html;
    html << "<!doctype html><meta charset=utf-8><title>nailforce report</title>"
            "<style>body{font-family:sans-serif;margin:2em}td,th{padding:2px 10px;text-align:right}"
            "</style><h1>nailforce validation report</h1><p>model <code>" << model_path
         << "</code> (" << model.method << ", " << model.model.rows << "x" << model.model.cols
         << ") on session <code>" << session_path << "</code>, " << v.n << " frames</p>"
         << "<table><tr><th>axis</th><th>RMS [N]</th><th>bias [N]</th><th>max [N]</th>"
            "<th>within 1σ</th><th>within 2σ</th></tr>";
    for (size_t a = 0; a < 3; ++a) {
      html << "<tr><td>" << kAxis[a] << "</td><td>" << f3(v.rms[a]) << "</td><td>" << f3(v.bias[a])
           << "</td><td>" << f3(v.max_abs[a]) << "</td><td>" << pct(v.within_1sigma[a]) << "</td><td>"
           << pct(v.within_2sigma[a]) << "</td></tr>";
    }
    html << "</table><img src=fx.png><br><img src=fy.png><br><img src=fz.png><br><img src=scatter.png>\n"
         << tracking_html << resolution_html;
    out::write_text_file(tmp / "index.html", html.str());
  });
}

}  // namespace nf::offline
