#include "daemon/offline/resolution.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <sstream>

#include "daemon/offline/plot.h"
#include "common/error.h"
#include "estimator/linear_model.h"

namespace nf::offline {

namespace {

double median_predict_us(const ModelFile& model, const FrameSet& fs) {
  Predictor pred(model.model);
  std::vector<double> us;
  volatile double sink = 0;  // keeps the predictions
  const Eigen::Index n = std::min<Eigen::Index>(fs.P.rows(), 200);
  for (Eigen::Index i = 0; i < n; ++i) {
    const Eigen::VectorXd p = fs.P.row(i).transpose();
    const auto t0 = std::chrono::steady_clock::now();
    const Prediction r = pred.predict(p);
    const auto t1 = std::chrono::steady_clock::now();
    sink = sink + r.f(0);
    us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
  }
  if (us.empty()) return 0;
  std::nth_element(us.begin(), us.begin() + long(us.size() / 2), us.end());
  return us[us.size() / 2];
}

}  // namespace

std::vector<int> default_study_sizes() { return {5, 10, 15, 20, 30, 40, 50}; }

std::vector<int> parse_study_sizes(const std::string& text) {
  std::vector<int> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    char* end = nullptr;
    const long v = std::strtol(item.c_str(), &end, 10);
    if (item.empty() || *end != '\0' || v < 2 || v > 200) {
      throw Error("--resolutions: '" + item + "' in '" + text + "': expected sizes N (2..200) separated by commas");
    }
    out.push_back(int(v));
  }
  if (out.empty()) throw Error("--resolutions: '" + text + "': expected at least one size");
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

ResolutionStudy resolution_study(const session::Session& calibration, const session::Session& validation,
                                 const Method& method, const RegistrationSettings& reg,
                                 const PairingSettings& pairing, const std::vector<int>& sizes, int threads,
                                 const session::Progress& progress) {
  ResolutionStudy st;
  st.method = method.name;
  for (size_t k = 0; k < sizes.size(); ++k) {
    const int n = sizes[k];
    try {
      RegistrationSettings r = reg;
      r.rows = r.cols = n;
      const FrameSet cal = register_session(calibration, r, pairing, {}, threads);
      const FrameSet val = register_session(validation, r, pairing, {}, threads);
      FitReport fr;
      const ModelFile mf = fit(cal, r, method, calibration, &fr);
      const Validation v = validate(mf, val);
      ResolutionPoint p;
      p.size = n;
      p.rms = v.rms;
      p.within_1sigma = v.within_1sigma;
      p.frames_fitted = size_t(cal.P.rows());
      p.frames_validated = v.n;
      p.fit_s = fr.seconds;
      p.predict_us_median = median_predict_us(mf, val);
      p.method = fr.chosen.empty() ? method.name : fr.chosen;
      st.points.push_back(p);
    } catch (const Error& e) {
      st.problems.push_back(std::to_string(n) + "x" + std::to_string(n) + ": " + e.what());
    }
    if (progress) progress(k + 1, sizes.size());
  }
  return st;
}

nlohmann::json to_json(const ResolutionStudy& study) {
  nlohmann::json pts = nlohmann::json::array();
  for (const auto& p : study.points) {
    pts.push_back({{"size", p.size},
                   {"rms_fx", p.rms[0]}, {"rms_fy", p.rms[1]}, {"rms_fz", p.rms[2]},
                   {"within_1sigma", p.within_1sigma},
                   {"frames_fitted", p.frames_fitted}, {"frames_validated", p.frames_validated},
                   {"fit_s", p.fit_s}, {"predict_us_median", p.predict_us_median}, {"method", p.method}});
  }
  return {{"method", study.method}, {"points", pts}, {"problems", study.problems}};
}

std::string resolution_table(const ResolutionStudy& study) {
  std::string s = "| size | method | RMS fx [N] | fy | fz | fit [s] | prediction [µs/frame] |\n"
                  "|------|--------|------------|----|----|---------|-----------------------|\n";
  char line[256];
  for (const auto& p : study.points) {
    std::snprintf(line, sizeof line, "| %dx%d | %s | %.3f | %.3f | %.3f | %.2f | %.1f |\n", p.size, p.size,
                  p.method.c_str(), p.rms[0], p.rms[1], p.rms[2], p.fit_s, p.predict_us_median);
    s += line;
  }
  for (const auto& pr : study.problems) s += "\nnot fitted: " + pr + "\n";
  return s;
}

void plot_resolution(const ResolutionStudy& study, const std::filesystem::path& png) {
  static const cv::Scalar kColor[3] = {{200, 90, 20}, {40, 160, 40}, {30, 30, 200}};
  static const char* kAxis[3] = {"fx", "fy", "fz"};
  Axes acc, cost;
  acc.title = "Validation RMS error against registered size (" + study.method + ")";
  acc.xlabel = "N (N x N pixels)";
  acc.ylabel = "RMS error [N]";
  cost.title = "Prediction cost per frame";
  cost.xlabel = "N (N x N pixels)";
  cost.ylabel = "median [us]";
  for (int a = 0; a < 3; ++a) {
    Series s{kAxis[a], {}, {}, kColor[a], true, 3, {}};
    for (const auto& p : study.points) s.x.push_back(p.size), s.y.push_back(p.rms[size_t(a)]);
    acc.series.push_back(s);
  }
  Series c{"predict", {}, {}, {90, 90, 90}, true, 3, {}};
  for (const auto& p : study.points) c.x.push_back(p.size), c.y.push_back(p.predict_us_median);
  cost.series.push_back(c);
  double top = 0;
  for (const auto& p : study.points) top = std::max({top, p.rms[0], p.rms[1], p.rms[2]});
  acc.ylim = std::make_pair(0.0, top > 0 ? 1.1 * top : 1.0);
  save_png(png, render_plots({acc, cost}, 2, 640, 400));
}

}  // namespace nf::offline
