#pragma once
// A subject's fitted force model on disk: HDF5, documented in docs/model-format.md.
// Carries the model matrices, the registration settings the model was fitted with
// (prediction must register frames the same way), the method and provenance.
#include <filesystem>
#include <string>

#include <nlohmann/json.hpp>

#include "common/time.h"
#include "estimator/dynamics.h"
#include "estimator/lag_clusters.h"
#include "estimator/linear_model.h"
#include "estimator/registration.h"

namespace nf {

inline constexpr int kModelFormatVersion = 1;
inline constexpr const char* kModelFormat = "nailforce-model";

struct ModelFile {
  LinearModel model;
  RegistrationSettings registration;
  std::string method;  // the fit method's name, e.g. "002" or "002-robust"
  // Coloration lag (001 §VIII): tau_s > 0 when the model was fitted against the lagged
  // force, so its predictions are tissue states to be compensated on a frame stream.
  // Optional in the file (attributes lag_tau_s, dataset lag_q); absent means no lag model.
  LagSettings lag{.tau_s = 0, .q_n2_per_s = Eigen::Vector3d::Ones(), .max_gap_s = 2.0};
  // Per-axis factor on the σ of lag-compensated predictions (the smoother's posterior),
  // from 5-fold CV of compensated predictions on the calibration session, as
  // model.cov_scale is for raw ones. Dataset lag_cov_scale; absent: 1.
  Eigen::Vector3d lag_cov_scale = Eigen::Vector3d::Ones();
  // Method `dyn` (issue 17): the pixels' own lags, a model per lag cluster; predictions go
  // through the multi-lag state estimator. Optional in the file (group lag_clusters);
  // absent or empty: not a `dyn` model. `model` then stays the whole-frame lag model.
  LagClusterModel clusters;
  // subject, sessions, frame counts, settings, software version, creation time
  nlohmann::json provenance = nlohmann::json::object();
};

// Writes "<path>.tmp-<pid>" and renames it into place, so a reader never sees half a file.
void write_model(const ModelFile& m, const std::filesystem::path& path);

// Throws nf::Error naming the file and field: not HDF5, not a model file, a format
// version this build does not read, matrices whose sizes disagree with the resolution.
ModelFile read_model(const std::filesystem::path& path);

}  // namespace nf
