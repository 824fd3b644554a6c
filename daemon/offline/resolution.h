#pragma once
// Resolution study (000 §VI, 002 §3.3): how accuracy depends on the registered image size.
// The subject's calibration session is registered and fitted again at each size N×N with
// the model's method, and each fit is validated on the same validation session; the
// report plots RMS error per axis (and per-frame prediction cost) against N.
#include <array>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "daemon/offline/pipeline.h"

namespace nf::offline {

struct ResolutionPoint {
  int size = 0;                      // N of N×N
  std::array<double, 3> rms{};       // validation RMS per axis fx, fy, fz [N]
  std::array<double, 3> within_1sigma{};
  size_t frames_fitted = 0, frames_validated = 0;
  double fit_s = 0;                  // wall-clock of the fit [s]
  double predict_us_median = 0;      // one frame's prediction (registered vector → force) [µs]
  std::string method;                // what was fitted (auto: what it chose)
};

struct ResolutionStudy {
  std::string method;                // the method fitted at every size
  std::vector<ResolutionPoint> points;
  std::vector<std::string> problems; // sizes that could not be fitted, and why
};

// The sizes the report uses by default: 5×5 to 50×50.
std::vector<int> default_study_sizes();

// Parses "5,10,20" (each 2..200) or throws nf::Error naming the value.
std::vector<int> parse_study_sizes(const std::string& text);

// Fits `method` on `calibration` at each size (registration otherwise as `reg`) and
// validates on `validation`. A size that fails is recorded in problems, not thrown.
// `progress` is told (done, total) sizes.
ResolutionStudy resolution_study(const session::Session& calibration, const session::Session& validation,
                                 const Method& method, const RegistrationSettings& reg,
                                 const PairingSettings& pairing, const std::vector<int>& sizes, int threads,
                                 const session::Progress& progress = {});

nlohmann::json to_json(const ResolutionStudy& study);
std::string resolution_table(const ResolutionStudy& study);  // markdown
// resolution.png: RMS per axis against N, and the prediction cost against N.
void plot_resolution(const ResolutionStudy& study, const std::filesystem::path& png);

}  // namespace nf::offline
