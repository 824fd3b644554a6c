// The atlas file: a round trip keeps every decision, and damaged or foreign files are
// refused with messages that name the file, the field, the value and the expectation.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "estimator/direction/atlas_file.h"
#include "common/error.h"
#include "common/h5.h"

namespace nf::direction {
namespace {

namespace fs = std::filesystem;

struct TempDir {
  fs::path p = fs::temp_directory_path() / ("nf-atlas-" + std::to_string(getpid()));
  TempDir() { fs::create_directories(p); }
  ~TempDir() { fs::remove_all(p); }
};

// A small atlas from synthetic 6×6 "images": class means apart, three subjects.
Atlas small_atlas() {
  const int N = 6, D = N * N, per = 12;
  std::mt19937_64 g(31);
  std::normal_distribution<double> z;
  Eigen::MatrixXd means(kClasses, D);
  for (Eigen::Index i = 0; i < means.size(); ++i) means.data()[i] = 2 * z(g);
  Eigen::MatrixXd X(3 * kClasses * per, D);
  std::vector<int> labels;
  std::vector<std::string> subjects;
  for (int s = 0; s < 3; ++s)
    for (int c = 0; c < kClasses; ++c)
      for (int i = 0; i < per; ++i) {
        for (int k = 0; k < D; ++k) X(Eigen::Index(labels.size()), k) = means(c, k) + 0.3 * s + z(g);
        labels.push_back(c);
        subjects.push_back("S" + std::to_string(s));
      }
  FeatureSettings fs;
  fs.resolution = N;
  Atlas a = train_atlas(X, labels, subjects, RegistrationConfig{}, fs);
  a.provenance = {{"sessions", {"a.h5", "b.h5"}}, {"note", "test"}};
  return a;
}

// Opens `file` for writing with the C API, for damaging it.
struct Writable {
  h5::Handle f;
  explicit Writable(const fs::path& file) : f(H5Fopen(file.c_str(), H5F_ACC_RDWR, H5P_DEFAULT), H5Fclose) {}
  void replace_matrix(const std::string& name, const Eigen::MatrixXd& m) {
    H5Ldelete(f, name.c_str(), H5P_DEFAULT);
    h5::write_matrix(f, name, m);
  }
};

std::string error_of(const fs::path& file) {
  try {
    (void)read_atlas(file);
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(AtlasFile, RoundTripKeepsEveryDecision) {
  TempDir d;
  const Atlas a = small_atlas();
  ASSERT_TRUE(a.hierarchical());
  ASSERT_EQ(a.subjects.size(), 3u);
  write_atlas(a, d.p / "atlas.h5");
  const Atlas b = read_atlas(d.p / "atlas.h5");
  EXPECT_EQ(b.resolution(), 6);
  EXPECT_EQ(b.features.mode, a.features.mode);
  EXPECT_EQ(b.training.mirror, a.training.mirror);
  EXPECT_EQ(b.training.lda.selection, a.training.lda.selection);
  EXPECT_EQ(b.registration.shape, a.registration.shape);
  EXPECT_EQ(b.registration.intrafinger.model, a.registration.intrafinger.model);
  EXPECT_EQ(b.registration.nail.rays, a.registration.nail.rays);
  EXPECT_EQ(b.training_subjects, a.training_subjects);
  EXPECT_EQ(b.class_counts, a.class_counts);
  EXPECT_EQ(b.lda.pcs, a.lda.pcs);
  EXPECT_EQ(b.lda.W, a.lda.W);
  EXPECT_EQ(b.lda_yz.W, a.lda_yz.W);
  EXPECT_EQ(b.provenance["note"], "test");
  ASSERT_EQ(b.subjects.size(), a.subjects.size());
  std::mt19937_64 g(32);
  std::normal_distribution<double> z;
  for (int t = 0; t < 200; ++t) {
    Eigen::VectorXd x(36);
    for (int k = 0; k < 36; ++k) x[k] = 2 * z(g);
    for (const SubjectLayer* la : {static_cast<const SubjectLayer*>(nullptr), &a.subjects[1], &a.common_layer}) {
      const SubjectLayer* lb = la == nullptr ? nullptr : la == &a.common_layer ? &b.common_layer : &b.subjects[1];
      const Decision da = decide(a, x, la), db = decide(b, x, lb);
      ASSERT_EQ(da.label, db.label);
      for (int c = 0; c < kClasses; ++c) EXPECT_DOUBLE_EQ(da.probabilities[size_t(c)], db.probabilities[size_t(c)]);
    }
  }
}

TEST(AtlasFile, RefusesFilesThatAreNotAtlases) {
  TempDir d;
  const fs::path text = d.p / "notes.h5";
  std::ofstream(text) << "not HDF5\n";
  EXPECT_NE(error_of(text).find("not an HDF5 file"), std::string::npos) << error_of(text);
  EXPECT_NE(error_of(d.p / "missing.h5").find("no such file"), std::string::npos);

  const fs::path other = d.p / "model.h5";
  {
    h5::File f = h5::File::create(other);
    h5::set_attr(f, "format", std::string("nailforce-model"));
  }
  const std::string e = error_of(other);
  EXPECT_NE(e.find(other.string()), std::string::npos) << e;
  EXPECT_NE(e.find("'format'"), std::string::npos) << e;
  EXPECT_NE(e.find("'nailforce-model'"), std::string::npos) << e;
  EXPECT_NE(e.find("nailforce-direction-atlas"), std::string::npos) << e;
}

TEST(AtlasFile, NamesTheFieldValueAndExpectationOfDamage) {
  TempDir d;
  const Atlas a = small_atlas();
  auto damaged = [&](const std::string& name, auto&& damage) {
    const fs::path p = d.p / (name + ".h5");
    write_atlas(a, p);
    {
      Writable w(p);
      damage(w);
    }
    return std::make_pair(p.string(), error_of(p));
  };
  auto expect_all = [](const std::pair<std::string, std::string>& r, std::vector<std::string> parts) {
    parts.push_back(r.first);
    for (const auto& s : parts)
      EXPECT_NE(r.second.find(s), std::string::npos) << "'" << s << "' missing from: " << r.second;
  };
  expect_all(damaged("version", [](Writable& w) { h5::set_attr(w.f, "format_version", int64_t{2}); }),
             {"format_version", "2", "expected 1"});
  expect_all(damaged("resolution_range", [](Writable& w) { h5::set_attr(w.f, "resolution", int64_t{1}); }),
             {"'resolution'", "1", "expected 2..200"});
  // A resolution that disagrees with the projections' size.
  expect_all(damaged("resolution_size", [](Writable& w) { h5::set_attr(w.f, "resolution", int64_t{7}); }),
             {"/layer1/mean", "36×1", "expected 49×1", "resolution 7×7"});
  expect_all(
      damaged("covariance", [](Writable& w) { w.replace_matrix("layer1/covariances", Eigen::MatrixXd::Zero(6, 25)); }),
      {"/layer1/covariances", "positive definite"});
  expect_all(damaged("nan",
                     [](Writable& w) {
                       Eigen::MatrixXd m = Eigen::MatrixXd::Ones(36, 5);
                       m(3, 2) = NAN;
                       w.replace_matrix("layer1/W", m);
                     }),
             {"/layer1/W", "non-finite", "expected finite"});
  expect_all(
      damaged(
          "classes",
          [](Writable& w) {
            H5Ldelete(w.f, "classes", H5P_DEFAULT);
            h5::write_vector(w.f, "classes", std::vector<std::string>{"up", "down", "left", "right", "press", "zero"});
          }),
      {"/classes", "'up down left right press zero'", "'+fx -fx +fy -fy -fz zero'"});
  expect_all(damaged("settings",
                     [](Writable& w) {
                       h5::Handle g(H5Gopen2(w.f, "registration", H5P_DEFAULT), H5Gclose);
                       h5::set_attr(g, "window_px", int64_t{4});
                     }),
             {"/registration", "window_px", "odd, 5..41"});
}

}  // namespace
}  // namespace nf::direction
