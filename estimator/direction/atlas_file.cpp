#include "estimator/direction/atlas_file.h"

#include "common/error.h"
#include "common/h5.h"
#include "estimator/model_file.h"
#include "nailforce/version.h"

namespace nf::direction {

namespace {

const char* model_name(IntrafingerModel m) {
  switch (m) {
    case IntrafingerModel::homography:
      return "homography";
    case IntrafingerModel::affine:
      return "affine";
    case IntrafingerModel::similarity:
      return "similarity";
  }
  return "?";
}

// Covariances of `b` as a (classes × d²) matrix, means as (classes × d).
void write_bayes(hid_t loc, const std::string& prefix, const GaussianBayes& b) {
  const int C = b.classes(), d = b.dim();
  Eigen::MatrixXd means(C, d), covs(C, d * d);
  for (int c = 0; c < C; ++c) {
    means.row(c) = b.mean(c).transpose();
    const Eigen::MatrixXd& S = b.covariance(c);
    for (int i = 0; i < d; ++i)
      for (int j = 0; j < d; ++j) covs(c, i * d + j) = S(i, j);
  }
  h5::write_matrix(loc, prefix + "means", means);
  h5::write_matrix(loc, prefix + "covariances", covs);
}

void write_lda(hid_t g, const PcaLda& l) {
  h5::write_matrix(g, "mean", l.mean);
  h5::write_matrix(g, "W", l.W);
  h5::write_matrix(g, "criterion", l.criterion);
  h5::set_attr(g, "pcs", int64_t{l.pcs});
  h5::set_attr(g, "rank", int64_t{l.rank});
  h5::set_attr(g, "sb_covered", l.sb_covered);
}

// Reader with the file name for messages.
struct Reader {
  std::string file;

  [[noreturn]] void bad(const std::string& field, const std::string& found, const std::string& expected) const {
    throw Error(file + ": " + field + ": " + found + ", expected " + expected);
  }
  static std::string dims(const Eigen::MatrixXd& m) {
    return std::to_string(m.rows()) + "×" + std::to_string(m.cols());
  }

  Eigen::MatrixXd matrix(hid_t loc, const std::string& where, const std::string& name, Eigen::Index rows,
                         Eigen::Index cols, const std::string& why) const {
    Eigen::MatrixXd m = h5::read_matrix(loc, name);
    if (m.rows() != rows || m.cols() != cols)
      bad(where + name, dims(m), std::to_string(rows) + "×" + std::to_string(cols) + " (" + why + ")");
    if (!m.allFinite()) bad(where + name, "non-finite values", "finite numbers");
    return m;
  }

  // k_max discriminants at most (C − 1); fewer only when D is smaller.
  PcaLda lda(hid_t g, const std::string& where, Eigen::Index D, int k_max, int N) const {
    const Eigen::Index cols = Eigen::Index(h5::dims(h5::open_dataset(g, "W")).back());
    const int k = int(std::min<Eigen::Index>(k_max, D));
    if (cols != k) bad(where + "W", std::to_string(cols) + " columns", std::to_string(k) + " discriminants");
    const std::string why =
        "resolution " + std::to_string(N) + "×" + std::to_string(N) + ", " + std::to_string(k) + " discriminants";
    PcaLda l;
    l.mean = matrix(g, where, "mean", D, 1, why).col(0);
    l.W = matrix(g, where, "W", D, k, why);
    l.criterion = matrix(g, where, "criterion", k, 1, why).col(0);
    l.pcs = int(h5::get_attr_int(g, "pcs"));
    l.rank = int(h5::get_attr_int(g, "rank"));
    l.sb_covered = h5::get_attr_double(g, "sb_covered");
    return l;
  }

  GaussianBayes bayes(hid_t loc, const std::string& where, const std::string& prefix, int C, int d) const {
    const std::string why = std::to_string(C) + " classes in " + std::to_string(d) + " features";
    const Eigen::MatrixXd means = matrix(loc, where, prefix + "means", C, d, why);
    const Eigen::MatrixXd covs = matrix(loc, where, prefix + "covariances", C, Eigen::Index(d) * d, why);
    std::vector<Eigen::VectorXd> mu;
    std::vector<Eigen::MatrixXd> S;
    for (int c = 0; c < C; ++c) {
      mu.push_back(means.row(c).transpose());
      Eigen::MatrixXd s(d, d);
      for (int i = 0; i < d; ++i)
        for (int j = 0; j < d; ++j) s(i, j) = covs(c, i * d + j);
      S.push_back(s);
    }
    try {
      return GaussianBayes(mu, S);
    } catch (const Error& e) {
      bad(where + prefix + "covariances", e.what(), "symmetric positive-definite covariances");
    }
  }

  // Runs a settings validate() and reports its complaint with the file name.
  template <class T>
  void check(const T& settings, const std::string& group) const {
    try {
      settings.validate();
    } catch (const Error& e) {
      throw Error(file + ": /" + group + ": " + e.what());
    }
  }
};

}  // namespace

void write_atlas(const Atlas& a, const std::filesystem::path& path) {
  h5::write_atomically(path, [&](h5::File& f) {
    h5::set_attr(f, "format", std::string(kAtlasFormat));
    h5::set_attr(f, "format_version", int64_t{kAtlasFormatVersion});
    h5::set_attr(f, "software_version", std::string(NF_VERSION));
    h5::set_attr(f, "created_utc", utc_timestamp());
    h5::set_attr(f, "method", std::string("000: intrafinger + elastic atlas registration, PCA-LDA, Gaussian Bayes"));
    h5::set_attr(f, "provenance_json", a.provenance.dump());
    h5::set_attr(f, "resolution", int64_t{a.features.resolution});
    h5::set_attr(f, "feature_mode", std::string(to_string(a.features.mode)));
    h5::set_attr(f, "feature_gain", int64_t{a.features.gain});
    h5::set_attr(f, "intensity_units", std::string("registered pixel value scaled to [0, 1]"));
    h5::write_vector(f, "classes", std::vector<std::string>(kClassNames.begin(), kClassNames.end()));
    h5::write_vector(f, "class_counts", std::vector<int64_t>(a.class_counts.begin(), a.class_counts.end()));
    h5::write_vector(f, "training_subjects", a.training_subjects);

    const RegistrationConfig& r = a.registration;
    {
      h5::Handle g = h5::create_group(f, "registration");
      h5::set_attr(g, "work_max_dim", int64_t{r.view.work_max_dim});
      h5::set_attr(g, "channel", int64_t{r.view.channel});
      h5::set_attr(g, "min_contrast", r.view.min_contrast);
      h5::set_attr(g, "min_area_fraction", r.view.min_area_fraction);
      const IntrafingerSettings& i = r.intrafinger;
      h5::set_attr(g, "intrafinger_model", std::string(model_name(i.model)));
      h5::set_attr(g, "max_features", int64_t{i.max_features});
      h5::set_attr(g, "quality", i.quality);
      h5::set_attr(g, "min_distance_px", i.min_distance_px);
      h5::set_attr(g, "block_size", int64_t{i.block_size});
      h5::set_attr(g, "harris_k", i.harris_k);
      h5::set_attr(g, "edge_margin_px", i.edge_margin_px);
      h5::set_attr(g, "window_px", int64_t{i.window_px});
      h5::set_attr(g, "search_px", i.search_px);
      h5::set_attr(g, "min_correlation", i.min_correlation);
      h5::set_attr(g, "ransac_px", i.ransac_px);
      h5::set_attr(g, "min_inliers", int64_t{i.min_inliers});
      h5::set_attr(g, "max_perspective", i.max_perspective);
      h5::set_attr(g, "intrafinger_fallbacks", int64_t{i.fallbacks});
      h5::set_attr(g, "ecc_min_correlation", i.ecc_min_correlation);
      h5::set_attr(g, "ecc_max_shift_px", i.ecc_max_shift_px);
      const NailSettings& n = r.nail;
      h5::set_attr(g, "nail_blur_px", n.blur_px);
      h5::set_attr(g, "nail_contrast_gain", n.contrast_gain);
      h5::set_attr(g, "nail_canny_low", n.canny_low);
      h5::set_attr(g, "nail_canny_high", n.canny_high);
      h5::set_attr(g, "nail_silhouette_margin_frac", n.silhouette_margin_frac);
      h5::set_attr(g, "nail_rays", int64_t{n.rays});
      h5::set_attr(g, "nail_control_points", int64_t{n.control_points});
      h5::set_attr(g, "nail_smoothness", n.smoothness);
      h5::set_attr(g, "nail_robust_iterations", int64_t{n.robust_iterations});
      h5::set_attr(g, "nail_prior_fallback", int64_t{n.prior_fallback});
      h5::set_attr(g, "nail_guide_band", n.guide_band);
      h5::set_attr(g, "nail_min_edge_snr", n.min_edge_snr);
      h5::set_attr(g, "nail_prior_weight", n.prior_weight);
      h5::set_attr(g, "nail_min_guided_share", n.min_guided_share);
      h5::set_attr(g, "nail_prior_centre_u", n.prior.centre_u);
      h5::set_attr(g, "nail_prior_centre_d", n.prior.centre_d);
      if (!n.prior.radii.empty())
        h5::write_matrix(g, "nail_prior_radii",
                         Eigen::Map<const Eigen::VectorXd>(n.prior.radii.data(), Eigen::Index(n.prior.radii.size())));
      const AtlasShape& s = r.shape;
      h5::set_attr(g, "atlas_nail_radius", s.nail_radius);
      h5::set_attr(g, "atlas_ring_outer", s.ring_outer);
      h5::set_attr(g, "atlas_trapezoid_top", s.trapezoid_top);
      h5::set_attr(g, "atlas_trapezoid_bottom", s.trapezoid_bottom);
      h5::set_attr(g, "atlas_trapezoid_height", s.trapezoid_height);
      h5::set_attr(g, "atlas_scale", s.scale);
    }
    {
      const TrainSettings& t = a.training;
      h5::Handle g = h5::create_group(f, "training");
      h5::set_attr(g, "pc_selection", std::string(to_string(t.lda.selection)));
      h5::set_attr(g, "sb_fraction", t.lda.sb_fraction);
      h5::set_attr(g, "variance_fraction", t.lda.variance_fraction);
      h5::set_attr(g, "max_pcs", int64_t{t.lda.max_pcs});
      h5::set_attr(g, "lda_ridge", t.lda.ridge);
      h5::set_attr(g, "mirror", int64_t{t.mirror});
      h5::set_attr(g, "bayes_shrinkage", t.bayes.shrinkage);
      h5::set_attr(g, "bayes_ridge", t.bayes.ridge);
      h5::set_attr(g, "subject_bayes_shrinkage", t.subject_bayes.shrinkage);
      h5::set_attr(g, "subject_bayes_ridge", t.subject_bayes.ridge);
      h5::set_attr(g, "hierarchical", int64_t{t.hierarchical});
    }
    {
      h5::Handle g = h5::create_group(f, "layer1");
      write_lda(g, a.lda);
      write_bayes(g, "", a.bayes);
    }
    if (a.hierarchical()) {
      h5::Handle g = h5::create_group(f, "layer2");
      write_lda(g, a.lda_yz);
      write_bayes(g, "common_", a.common_layer.bayes);
      std::vector<std::string> ids;
      Eigen::MatrixXd means(Eigen::Index(a.subjects.size()), 4), covs(Eigen::Index(a.subjects.size()), 8);
      for (size_t s = 0; s < a.subjects.size(); ++s) {
        ids.push_back(a.subjects[s].subject);
        const GaussianBayes& b = a.subjects[s].bayes;
        for (int c = 0; c < 2; ++c) {
          means.row(Eigen::Index(s)).segment(2 * c, 2) = b.mean(c).transpose();
          for (int i = 0; i < 2; ++i)
            for (int j = 0; j < 2; ++j) covs(Eigen::Index(s), 4 * c + 2 * i + j) = b.covariance(c)(i, j);
        }
      }
      h5::write_vector(g, "subjects", ids);
      h5::write_matrix(g, "subject_means", means);
      h5::write_matrix(g, "subject_covariances", covs);
    }
  });
}

Atlas read_atlas(const std::filesystem::path& path) {
  h5::File f = h5::File::open_read(path);
  const Reader rd{path.string()};
  if (!h5::has_attr(f, "format")) rd.bad("attribute 'format'", "missing", std::string("'") + kAtlasFormat + "'");
  if (const std::string fmt = h5::get_attr_string(f, "format"); fmt != kAtlasFormat)
    rd.bad("attribute 'format'", "'" + fmt + "'", std::string("'") + kAtlasFormat + "' (not a direction atlas)");
  if (const int64_t v = h5::get_attr_int(f, "format_version"); v != kAtlasFormatVersion)
    rd.bad("attribute 'format_version'", std::to_string(v),
           std::to_string(kAtlasFormatVersion) + " (the version this build reads)");

  Atlas a;
  try {
    a.provenance = nlohmann::json::parse(h5::get_attr_string(f, "provenance_json"));
  } catch (const nlohmann::json::exception& e) {
    rd.bad("attribute 'provenance_json'", std::string("not JSON (") + e.what() + ")", "a JSON object");
  }
  const int64_t N = h5::get_attr_int(f, "resolution");
  if (N < 2 || N > 200) rd.bad("attribute 'resolution'", std::to_string(N), "2..200");
  a.features.resolution = int(N);
  try {
    a.features.mode = parse_feature_mode(h5::get_attr_string(f, "feature_mode"));
  } catch (const Error& e) {
    rd.bad("attribute 'feature_mode'", e.what(), "raw, ratio or difference");
  }
  a.features.gain = h5::get_attr_int(f, "feature_gain") != 0;
  const std::vector<std::string> classes = h5::read_string_vector(f, "classes");
  if (classes != std::vector<std::string>(kClassNames.begin(), kClassNames.end())) {
    std::string found;
    for (const auto& c : classes) found += (found.empty() ? "" : " ") + c;
    rd.bad("/classes", "'" + found + "'", "'+fx -fx +fy -fy -fz zero'");
  }
  for (int64_t n : h5::read_int_vector(f, "class_counts")) a.class_counts.push_back(int(n));
  if (a.class_counts.size() != size_t(kClasses))
    rd.bad("/class_counts", std::to_string(a.class_counts.size()) + " entries", std::to_string(kClasses));
  a.training_subjects = h5::read_string_vector(f, "training_subjects");

  {
    h5::Handle g = h5::open_group(f, "registration");
    RegistrationConfig& r = a.registration;
    r.view.work_max_dim = int(h5::get_attr_int(g, "work_max_dim"));
    r.view.channel = int(h5::get_attr_int(g, "channel"));
    r.view.min_contrast = h5::get_attr_double(g, "min_contrast");
    r.view.min_area_fraction = h5::get_attr_double(g, "min_area_fraction");
    IntrafingerSettings& i = r.intrafinger;
    const std::string m = h5::get_attr_string(g, "intrafinger_model");
    if (m == "homography")
      i.model = IntrafingerModel::homography;
    else if (m == "affine")
      i.model = IntrafingerModel::affine;
    else if (m == "similarity")
      i.model = IntrafingerModel::similarity;
    else
      rd.bad("/registration attribute 'intrafinger_model'", "'" + m + "'", "homography, affine or similarity");
    i.max_features = int(h5::get_attr_int(g, "max_features"));
    i.quality = h5::get_attr_double(g, "quality");
    i.min_distance_px = h5::get_attr_double(g, "min_distance_px");
    i.block_size = int(h5::get_attr_int(g, "block_size"));
    i.harris_k = h5::get_attr_double(g, "harris_k");
    i.edge_margin_px = h5::get_attr_double(g, "edge_margin_px");
    i.window_px = int(h5::get_attr_int(g, "window_px"));
    i.search_px = h5::get_attr_double(g, "search_px");
    i.min_correlation = h5::get_attr_double(g, "min_correlation");
    i.ransac_px = h5::get_attr_double(g, "ransac_px");
    i.min_inliers = int(h5::get_attr_int(g, "min_inliers"));
    i.max_perspective = h5::get_attr_double(g, "max_perspective");
    // Issue 18's fallbacks; absent from older atlases (their defaults apply).
    if (h5::has_attr(g, "intrafinger_fallbacks")) i.fallbacks = h5::get_attr_int(g, "intrafinger_fallbacks") != 0;
    if (h5::has_attr(g, "ecc_min_correlation")) i.ecc_min_correlation = h5::get_attr_double(g, "ecc_min_correlation");
    if (h5::has_attr(g, "ecc_max_shift_px")) i.ecc_max_shift_px = h5::get_attr_double(g, "ecc_max_shift_px");
    NailSettings& n = r.nail;
    n.blur_px = h5::get_attr_double(g, "nail_blur_px");
    n.contrast_gain = h5::get_attr_double(g, "nail_contrast_gain");
    n.canny_low = h5::get_attr_double(g, "nail_canny_low");
    n.canny_high = h5::get_attr_double(g, "nail_canny_high");
    n.silhouette_margin_frac = h5::get_attr_double(g, "nail_silhouette_margin_frac");
    n.rays = int(h5::get_attr_int(g, "nail_rays"));
    n.control_points = int(h5::get_attr_int(g, "nail_control_points"));
    n.smoothness = h5::get_attr_double(g, "nail_smoothness");
    n.robust_iterations = int(h5::get_attr_int(g, "nail_robust_iterations"));
    if (h5::has_attr(g, "nail_prior_fallback")) n.prior_fallback = h5::get_attr_int(g, "nail_prior_fallback") != 0;
    if (h5::has_attr(g, "nail_guide_band")) n.guide_band = h5::get_attr_double(g, "nail_guide_band");
    if (h5::has_attr(g, "nail_min_edge_snr")) n.min_edge_snr = h5::get_attr_double(g, "nail_min_edge_snr");
    if (h5::has_attr(g, "nail_prior_weight")) n.prior_weight = h5::get_attr_double(g, "nail_prior_weight");
    if (h5::has_attr(g, "nail_min_guided_share")) n.min_guided_share = h5::get_attr_double(g, "nail_min_guided_share");
    if (h5::has_attr(g, "nail_prior_centre_u")) n.prior.centre_u = h5::get_attr_double(g, "nail_prior_centre_u");
    if (h5::has_attr(g, "nail_prior_centre_d")) n.prior.centre_d = h5::get_attr_double(g, "nail_prior_centre_d");
    if (h5::exists(g, "nail_prior_radii")) {
      const Eigen::MatrixXd radii = h5::read_matrix(g, "nail_prior_radii");
      if (radii.cols() != 1)
        rd.bad("/registration/nail_prior_radii", std::to_string(radii.rows()) + "×" + std::to_string(radii.cols()),
               "n×1");
      n.prior.radii.assign(radii.data(), radii.data() + radii.size());
    }
    AtlasShape& s = r.shape;
    s.nail_radius = h5::get_attr_double(g, "atlas_nail_radius");
    s.ring_outer = h5::get_attr_double(g, "atlas_ring_outer");
    s.trapezoid_top = h5::get_attr_double(g, "atlas_trapezoid_top");
    s.trapezoid_bottom = h5::get_attr_double(g, "atlas_trapezoid_bottom");
    s.trapezoid_height = h5::get_attr_double(g, "atlas_trapezoid_height");
    s.scale = h5::get_attr_double(g, "atlas_scale");
    rd.check(r, "registration");
  }
  {
    h5::Handle g = h5::open_group(f, "training");
    TrainSettings& t = a.training;
    try {
      t.lda.selection = parse_pc_selection(h5::get_attr_string(g, "pc_selection"));
    } catch (const Error& e) {
      rd.bad("/training attribute 'pc_selection'", e.what(), "correlation, ranked or variance");
    }
    t.lda.sb_fraction = h5::get_attr_double(g, "sb_fraction");
    t.lda.variance_fraction = h5::get_attr_double(g, "variance_fraction");
    t.lda.max_pcs = int(h5::get_attr_int(g, "max_pcs"));
    t.lda.ridge = h5::get_attr_double(g, "lda_ridge");
    t.mirror = h5::get_attr_int(g, "mirror") != 0;
    t.bayes.shrinkage = h5::get_attr_double(g, "bayes_shrinkage");
    t.bayes.ridge = h5::get_attr_double(g, "bayes_ridge");
    t.subject_bayes.shrinkage = h5::get_attr_double(g, "subject_bayes_shrinkage");
    t.subject_bayes.ridge = h5::get_attr_double(g, "subject_bayes_ridge");
    t.hierarchical = h5::get_attr_int(g, "hierarchical") != 0;
    rd.check(t, "training");
  }
  const Eigen::Index D = N * N;
  {
    h5::Handle g = h5::open_group(f, "layer1");
    a.lda = rd.lda(g, "/layer1/", D, kClasses - 1, int(N));
    a.bayes = rd.bayes(g, "/layer1/", "", kClasses, a.lda.dim());
  }
  if (a.training.hierarchical) {
    if (!h5::exists(f, "layer2")) rd.bad("/layer2", "missing", "a group (the atlas was trained hierarchical)");
    h5::Handle g = h5::open_group(f, "layer2");
    a.lda_yz = rd.lda(g, "/layer2/", D, 2, int(N));
    a.common_layer = {"*", rd.bayes(g, "/layer2/", "common_", 2, a.lda_yz.dim())};
    const std::vector<std::string> ids = h5::read_string_vector(g, "subjects");
    const Eigen::Index S = Eigen::Index(ids.size());
    const Eigen::MatrixXd means = rd.matrix(g, "/layer2/", "subject_means", S, 4, std::to_string(S) + " subjects");
    const Eigen::MatrixXd covs = rd.matrix(g, "/layer2/", "subject_covariances", S, 8, std::to_string(S) + " subjects");
    for (Eigen::Index s = 0; s < S; ++s) {
      std::vector<Eigen::VectorXd> mu;
      std::vector<Eigen::MatrixXd> cov;
      for (int c = 0; c < 2; ++c) {
        mu.push_back(means.row(s).segment(2 * c, 2).transpose());
        Eigen::Matrix2d m;
        m << covs(s, 4 * c), covs(s, 4 * c + 1), covs(s, 4 * c + 2), covs(s, 4 * c + 3);
        cov.push_back(m);
      }
      try {
        a.subjects.push_back({ids[size_t(s)], GaussianBayes(mu, cov)});
      } catch (const Error& e) {
        rd.bad("/layer2/subject_covariances (subject " + ids[size_t(s)] + ")", e.what(),
               "positive-definite covariances");
      }
    }
  }
  return a;
}

}  // namespace nf::direction
