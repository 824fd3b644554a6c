#include "estimator/model_file.h"

#include <algorithm>
#include <cmath>
#include <ctime>
#include <functional>

#include "common/error.h"
#include "common/h5.h"
#include "estimator/poly_model.h"
#include "nailforce/version.h"

namespace nf {

namespace {

// The datasets of a linear model at loc (the file root, or a lag cluster's group).
void write_linear(hid_t loc, const LinearModel& m) {
  h5::write_matrix(loc, "a", m.a);
  h5::write_matrix(loc, "B", m.B);
  h5::write_matrix(loc, "C", m.C);
  h5::write_matrix(loc, "R", m.R);
  h5::write_matrix(loc, "cov_f", m.cov_f);
  h5::write_matrix(loc, "ranges", m.ranges);
  h5::write_matrix(loc, "n_used", m.n_used.cast<double>());
  // Optional fields (issue 3); written only when they differ from a plain linear model,
  // so files of plain methods stay as before.
  if ((m.cov_scale.array() != 1.0).any()) h5::write_matrix(loc, "cov_scale", m.cov_scale);
  if (m.options.min_correlation > 0) {
    h5::set_attr(loc, "min_correlation", m.options.min_correlation);
    h5::write_matrix(loc, "correlation", m.correlation);
  }
  if (m.theta.size()) h5::write_matrix(loc, "poly_theta", m.theta);
  if (m.gate.size()) {
    h5::write_matrix(loc, "gate", m.gate);
    h5::set_attr(loc, "gate_min_usable_fraction", m.min_usable_fraction);
  }
}

void write_clusters(hid_t f, const LagClusterModel& lc) {
  h5::Handle g = h5::create_group(f, "lag_clusters");
  h5::set_attr(g, "clusters", int64_t{lc.clusters()});
  h5::set_attr(g, "max_gap_s", lc.max_gap_s);
  h5::write_matrix(g, "tau_s", Eigen::Map<const Eigen::VectorXd>(lc.tau_s.data(), Eigen::Index(lc.tau_s.size())));
  h5::write_matrix(g, "q", lc.q_n2_per_s);
  h5::write_matrix(g, "cov_scale", lc.cov_scale);
  for (int c = 0; c < lc.clusters(); ++c) {
    h5::Handle cg = h5::create_group(g, "c" + std::to_string(c));
    const LinearModel& m = lc.models[size_t(c)];
    h5::set_attr(cg, "n_samples", int64_t{m.n_samples});
    h5::set_attr(cg, "shrinkage", m.shrinkage);
    const std::vector<int>& px = lc.pixels[size_t(c)];
    h5::write_matrix(cg, "pixels", Eigen::Map<const Eigen::VectorXi>(px.data(), Eigen::Index(px.size())).cast<double>());
    write_linear(cg, m);
  }
}

// The datasets write_linear wrote at loc into m (n pixels); load(name, rows, cols) reads a
// dataset of loc checking its size.
using Loader = std::function<Eigen::MatrixXd(const char*, Eigen::Index, Eigen::Index)>;
void read_linear(hid_t loc, LinearModel& m, Eigen::Index n, const std::string& p, const Loader& load) {
  m.a = load("a", n, 1);
  m.B = load("B", n, 3);
  m.C = load("C", 3, n);
  m.R = load("R", n, n);
  m.cov_f = load("cov_f", 3, 3);
  m.ranges = load("ranges", n, 4);
  m.n_used = load("n_used", n, 1).col(0).cast<int>();
  // Optional, added after format version 1 shipped (docs/model-format.md): absent means
  // unit cov_scale, no correlation selection, a linear response, no gate.
  if (h5::exists(loc, "cov_scale")) {
    m.cov_scale = load("cov_scale", 3, 1).col(0);
    if (!(m.cov_scale.minCoeff() > 0)) throw Error(p + ": dataset 'cov_scale' must be > 0");
  }
  if (h5::has_attr(loc, "min_correlation")) {
    m.options.min_correlation = h5::get_attr_double(loc, "min_correlation");
    m.correlation = load("correlation", n, 1).col(0);
  }
  if (h5::exists(loc, "poly_theta")) {
    // A quadratic θ (before the cubes, N×10) is the same model with zero cube terms.
    const Eigen::MatrixXd raw = h5::read_matrix(loc, "poly_theta");
    if (raw.cols() == kPolyTermsQuadratic && raw.rows() == n) {
      m.theta = Eigen::MatrixXd::Zero(n, kPolyTerms);
      m.theta.leftCols(kPolyTermsQuadratic) = load("poly_theta", n, kPolyTermsQuadratic);
    } else {
      m.theta = load("poly_theta", n, kPolyTerms);
    }
  }
  if (h5::exists(loc, "gate")) {
    m.gate = load("gate", n, 2);
    m.options.gate = true;
    if (h5::has_attr(loc, "gate_min_usable_fraction")) {
      m.min_usable_fraction = h5::get_attr_double(loc, "gate_min_usable_fraction");
    }
    if (!(m.min_usable_fraction >= 0 && m.min_usable_fraction <= 1)) {
      throw Error(p + ": gate_min_usable_fraction must be in [0, 1]");
    }
  }
}

// The lag clusters of a `dyn` model (write_clusters); n: the frame's pixels.
void read_clusters(hid_t f, LagClusterModel& lc, Eigen::Index n, const std::string& p) {
  h5::Handle g = h5::open_group(f, "lag_clusters");
  const int64_t K = h5::get_attr_int(g, "clusters");
  if (K < 1 || K > kMaxLagClusters)
    throw Error(p + ": lag_clusters: " + std::to_string(K) + " clusters, expected 1.." + std::to_string(kMaxLagClusters));
  lc.max_gap_s = h5::get_attr_double(g, "max_gap_s");
  auto load_from = [&](hid_t loc, const std::string& where) {
    return [&, loc, where](const char* name, Eigen::Index rows, Eigen::Index cols) {
      Eigen::MatrixXd x = h5::read_matrix(loc, name);
      if (x.rows() != rows || x.cols() != cols)
        throw Error(p + ": dataset '" + where + name + "' is " + std::to_string(x.rows()) + "×" +
                    std::to_string(x.cols()) + ", expected " + std::to_string(rows) + "×" + std::to_string(cols));
      if (!x.allFinite()) throw Error(p + ": dataset '" + where + name + "' has non-finite values");
      return x;
    };
  };
  const Loader top = load_from(g, "lag_clusters/");
  const Eigen::VectorXd tau = top("tau_s", K, 1).col(0);
  lc.tau_s.assign(tau.data(), tau.data() + K);
  lc.q_n2_per_s = top("q", 3, 1).col(0);
  lc.cov_scale = top("cov_scale", 3, 1).col(0);
  if (!(tau.minCoeff() >= 0) || !(lc.q_n2_per_s.minCoeff() > 0) || !(lc.cov_scale.minCoeff() > 0))
    throw Error(p + ": lag_clusters: tau_s must be >= 0, q and cov_scale > 0");
  std::vector<uint8_t> seen(size_t(n), 0);
  for (int64_t c = 0; c < K; ++c) {
    const std::string name = "c" + std::to_string(c);
    h5::Handle cg = h5::open_group(g, name);
    const Eigen::MatrixXd px = h5::read_matrix(cg, "pixels");
    if (px.cols() != 1 || px.rows() < 1)
      throw Error(p + ": dataset 'lag_clusters/" + name + "/pixels' must be a column of pixel indices");
    std::vector<int> pixels;
    for (Eigen::Index j = 0; j < px.rows(); ++j) {
      const double v = px(j, 0);
      if (!(v >= 0 && v < double(n)) || v != std::floor(v) || seen[size_t(v)])
        throw Error(p + ": dataset 'lag_clusters/" + name + "/pixels': index " + std::to_string(v) +
                    " is not a pixel of the frame or is in two clusters");
      seen[size_t(v)] = 1;
      pixels.push_back(int(v));
    }
    LinearModel m;
    m.rows = 1, m.cols = int(pixels.size());
    m.n_samples = int(h5::get_attr_int(cg, "n_samples"));
    m.shrinkage = h5::get_attr_double(cg, "shrinkage");
    read_linear(cg, m, Eigen::Index(pixels.size()), p, load_from(cg, "lag_clusters/" + name + "/"));
    lc.pixels.push_back(std::move(pixels));
    lc.models.push_back(std::move(m));
  }
  if (std::count(seen.begin(), seen.end(), 1) != n)
    throw Error(p + ": lag_clusters: the clusters do not cover every pixel of the frame");
}

}  // namespace

void write_model(const ModelFile& mf, const std::filesystem::path& path) {
  h5::write_atomically(path, [&](h5::File& f) {
    const LinearModel& m = mf.model;
    h5::set_attr(f, "format", std::string(kModelFormat));
    h5::set_attr(f, "format_version", int64_t{kModelFormatVersion});
    h5::set_attr(f, "software_version", std::string(NF_VERSION));
    h5::set_attr(f, "created_utc", utc_timestamp());
    h5::set_attr(f, "method", mf.method);
    h5::set_attr(f, "provenance_json", mf.provenance.dump());
    h5::set_attr(f, "force_frame",
                 std::string("docs/force-frame.md: +fx lateral toward image right, +fy toward "
                             "the fingertip, +fz normal pressing (fz >= 0); newtons"));
    h5::set_attr(f, "intensity_units", std::string("registered pixel value scaled to [0, 1]"));
    h5::set_attr(f, "rows", int64_t{m.rows});
    h5::set_attr(f, "cols", int64_t{m.cols});
    h5::set_attr(f, "n_samples", int64_t{m.n_samples});
    h5::set_attr(f, "shrinkage", m.shrinkage);
    h5::set_attr(f, "saturation", std::string(to_string(m.options.saturation)));
    h5::set_attr(f, "saturation_fraction", m.options.saturation_fraction);
    h5::set_attr(f, "covariance", std::string(to_string(m.options.covariance)));
    h5::set_attr(f, "min_samples_per_pixel", int64_t{m.options.min_samples_per_pixel});

    h5::Handle reg = h5::create_group(f, "registration");
    const RegistrationSettings& r = mf.registration;
    h5::set_attr(reg, "method", std::string("scaled-rigid-body"));
    h5::set_attr(reg, "rows", int64_t{r.rows});
    h5::set_attr(reg, "cols", int64_t{r.cols});
    h5::set_attr(reg, "channel", int64_t{r.channel});
    h5::set_attr(reg, "threshold", r.threshold);
    h5::set_attr(reg, "nominal_axis_deg", r.nominal_axis_deg);
    h5::set_attr(reg, "crop_aspect", r.crop_aspect);
    h5::set_attr(reg, "min_area_fraction", r.min_area_fraction);
    h5::set_attr(reg, "segment_max_dim", int64_t{r.segment_max_dim});
    h5::set_attr(reg, "min_contrast", r.min_contrast);

    write_linear(f, m);
    if (mf.lag.tau_s > 0) {
      h5::set_attr(f, "lag_tau_s", mf.lag.tau_s);
      h5::set_attr(f, "lag_max_gap_s", mf.lag.max_gap_s);
      h5::write_matrix(f, "lag_q", mf.lag.q_n2_per_s);
      h5::write_matrix(f, "lag_cov_scale", mf.lag_cov_scale);
    }
    if (!mf.clusters.empty()) write_clusters(f, mf.clusters);
  });
}

ModelFile read_model(const std::filesystem::path& path) {
  h5::File f = h5::File::open_read(path);
  const std::string p = path.string();
  if (!h5::has_attr(f, "format") || h5::get_attr_string(f, "format") != kModelFormat) {
    throw Error(p + ": not a nailforce model file (attribute 'format' is not '" +
                kModelFormat + "')");
  }
  const int64_t version = h5::get_attr_int(f, "format_version");
  if (version != kModelFormatVersion) {
    throw Error(p + ": model format_version " + std::to_string(version) + "; this build reads " +
                std::to_string(kModelFormatVersion));
  }
  ModelFile mf;
  mf.method = h5::get_attr_string(f, "method");
  try {
    mf.provenance = nlohmann::json::parse(h5::get_attr_string(f, "provenance_json"));
  } catch (const nlohmann::json::exception& e) {
    throw Error(p + ": attribute 'provenance_json' is not JSON: " + e.what());
  }
  LinearModel& m = mf.model;
  m.rows = int(h5::get_attr_int(f, "rows"));
  m.cols = int(h5::get_attr_int(f, "cols"));
  m.n_samples = int(h5::get_attr_int(f, "n_samples"));
  m.shrinkage = h5::get_attr_double(f, "shrinkage");
  m.options.saturation = parse_saturation_method(h5::get_attr_string(f, "saturation"));
  m.options.saturation_fraction = h5::get_attr_double(f, "saturation_fraction");
  m.options.covariance = parse_covariance_method(h5::get_attr_string(f, "covariance"));
  m.options.min_samples_per_pixel = int(h5::get_attr_int(f, "min_samples_per_pixel"));

  h5::Handle reg = h5::open_group(f, "registration");
  RegistrationSettings& r = mf.registration;
  r.rows = int(h5::get_attr_int(reg, "rows"));
  r.cols = int(h5::get_attr_int(reg, "cols"));
  r.channel = int(h5::get_attr_int(reg, "channel"));
  r.threshold = h5::get_attr_double(reg, "threshold");
  r.nominal_axis_deg = h5::get_attr_double(reg, "nominal_axis_deg");
  r.crop_aspect = h5::get_attr_double(reg, "crop_aspect");
  r.min_area_fraction = h5::get_attr_double(reg, "min_area_fraction");
  r.segment_max_dim = int(h5::get_attr_int(reg, "segment_max_dim"));
  r.min_contrast = h5::get_attr_double(reg, "min_contrast");
  try {
    r.validate();
  } catch (const Error& e) {
    throw Error(p + ": " + e.what());
  }

  const Eigen::Index n = Eigen::Index(m.rows) * m.cols;
  auto load = [&](const char* name, Eigen::Index rows, Eigen::Index cols) {
    Eigen::MatrixXd x = h5::read_matrix(f, name);
    if (x.rows() != rows || x.cols() != cols) {
      throw Error(p + ": dataset '" + name + "' is " + std::to_string(x.rows()) + "×" +
                  std::to_string(x.cols()) + ", expected " + std::to_string(rows) + "×" +
                  std::to_string(cols) + " for a " + std::to_string(m.rows) + "×" +
                  std::to_string(m.cols) + " model");
    }
    if (!x.allFinite()) throw Error(p + ": dataset '" + name + "' has non-finite values");
    return x;
  };
  if (r.rows != m.rows || r.cols != m.cols) {
    throw Error(p + ": registration resolution " + std::to_string(r.rows) + "×" +
                std::to_string(r.cols) + " differs from the model's " + std::to_string(m.rows) +
                "×" + std::to_string(m.cols));
  }
  read_linear(f, m, n, p, load);
  // Optional (added after format version 1 shipped; files without them have no lag model).
  if (h5::has_attr(f, "lag_tau_s")) {
    mf.lag.tau_s = h5::get_attr_double(f, "lag_tau_s");
    if (h5::has_attr(f, "lag_max_gap_s")) mf.lag.max_gap_s = h5::get_attr_double(f, "lag_max_gap_s");
    mf.lag.q_n2_per_s = load("lag_q", 3, 1).col(0);
    if (!(mf.lag.tau_s >= 0) || !(mf.lag.q_n2_per_s.minCoeff() > 0)) {
      throw Error(p + ": lag_tau_s must be >= 0 and lag_q > 0");
    }
    if (h5::exists(f, "lag_cov_scale")) {
      mf.lag_cov_scale = load("lag_cov_scale", 3, 1).col(0);
      if (!(mf.lag_cov_scale.minCoeff() > 0)) throw Error(p + ": dataset 'lag_cov_scale' must be > 0");
    }
  }
  if (h5::exists(f, "lag_clusters")) read_clusters(f, mf.clusters, n, p);
  return mf;
}

}  // namespace nf
