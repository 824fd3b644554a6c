#include <gtest/gtest.h>

#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "common/error.h"
#include "common/h5.h"
#include "estimator/model_file.h"
#include "estimator/poly_model.h"

namespace nf {
namespace {

namespace fs = std::filesystem;

struct TempDir {
  fs::path p = fs::temp_directory_path() / ("nf-model-" + std::to_string(getpid()));
  TempDir() { fs::create_directories(p); }
  ~TempDir() { fs::remove_all(p); }
};

ModelFile sample() {
  ModelFile mf;
  LinearModel& m = mf.model;
  m.rows = 3, m.cols = 2, m.n_samples = 100, m.shrinkage = 0.25;
  m.a = Eigen::VectorXd::LinSpaced(6, 0.1, 0.6);
  m.B = Eigen::MatrixXd::Random(6, 3);
  m.C = Eigen::MatrixXd::Random(3, 6);
  m.R = Eigen::MatrixXd::Identity(6, 6) * 1e-4;
  m.cov_f = Eigen::Matrix3d::Identity() * 0.01;
  m.ranges = Eigen::MatrixXd::Random(6, 4);
  m.n_used = Eigen::VectorXi::Constant(6, 80);
  m.options.covariance = CovarianceMethod::images;
  mf.registration.rows = 3, mf.registration.cols = 2, mf.registration.crop_aspect = 1.5;
  mf.method = "002";
  mf.provenance = {{"subject", "P05"}};
  return mf;
}

// Issue 15: -o naming a directory left "<name>.tmp-PID" behind with a message about the
// temporary; a model is built in memory and written whole, readable by plain libhdf5.
TEST(ModelFile, AnUnwritableTargetIsNamedAndLeavesNoTemporary) {
  TempDir d;
  fs::create_directories(d.p / "dir");
  std::string e;
  try {
    write_model(sample(), d.p / "dir");
  } catch (const Error& x) {
    e = x.what();
  }
  EXPECT_NE(e.find((d.p / "dir").string() + ": is a directory"), std::string::npos) << e;
  for (const auto& entry : fs::directory_iterator(d.p)) {
    EXPECT_EQ(entry.path().filename().string().find(".tmp"), std::string::npos) << entry.path();
  }
  const ModelFile mf = sample();
  write_model(mf, d.p / "m.h5");
  EXPECT_FALSE(h5::left_open_for_writing(d.p / "m.h5"));
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  const hid_t f = H5Fopen((d.p / "m.h5").c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);  // checksums valid
  EXPECT_GE(f, 0);
  if (f >= 0) H5Fclose(f);
  EXPECT_EQ(read_model(d.p / "m.h5").model.B, mf.model.B);
}

TEST(ModelFile, LagModelIsOptionalAndRoundTrips) {
  TempDir d;
  // A file written without a lag model (as every file before issue 3) reads as τ = 0.
  write_model(sample(), d.p / "plain.h5");
  EXPECT_EQ(read_model(d.p / "plain.h5").lag.tau_s, 0.0);
  ModelFile in = sample();
  in.lag.tau_s = 0.21;
  in.lag.q_n2_per_s << 1.5, 2.5, 4.0;
  in.lag_cov_scale << 1.25, 1.5, 2.0;
  write_model(in, d.p / "lag.h5");
  const ModelFile out = read_model(d.p / "lag.h5");
  EXPECT_EQ(out.lag_cov_scale, in.lag_cov_scale);
  EXPECT_EQ(read_model(d.p / "plain.h5").lag_cov_scale, Eigen::Vector3d::Ones());
  EXPECT_DOUBLE_EQ(out.lag.tau_s, 0.21);
  EXPECT_EQ(out.lag.q_n2_per_s, in.lag.q_n2_per_s);
  EXPECT_DOUBLE_EQ(out.lag.max_gap_s, 2.0);
}

TEST(ModelFile, RoundTripsEveryField) {
  TempDir d;
  const ModelFile in = sample();
  write_model(in, d.p / "m.h5");
  const ModelFile out = read_model(d.p / "m.h5");
  EXPECT_EQ(out.method, "002");
  EXPECT_EQ(out.provenance["subject"], "P05");
  EXPECT_EQ(out.model.rows, 3);
  EXPECT_EQ(out.model.cols, 2);
  EXPECT_EQ(out.model.options.covariance, CovarianceMethod::images);
  EXPECT_DOUBLE_EQ(out.model.shrinkage, 0.25);
  EXPECT_EQ(out.model.a, in.model.a);
  EXPECT_EQ(out.model.B, in.model.B);
  EXPECT_EQ(out.model.C, in.model.C);
  EXPECT_EQ(out.model.R, in.model.R);
  EXPECT_EQ(out.model.n_used, in.model.n_used);
  EXPECT_DOUBLE_EQ(out.registration.crop_aspect, 1.5);
  EXPECT_FALSE(fs::exists(d.p / ("m.h5.tmp-" + std::to_string(getpid()))));
}

std::string error_of(const fs::path& p) {
  try {
    read_model(p);
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

TEST(ModelFile, BadFilesAreNamedWithTheProblem) {
  TempDir d;
  EXPECT_NE(error_of(d.p / "missing.h5").find("no such file"), std::string::npos);
  std::ofstream(d.p / "text.h5") << "not hdf5";
  EXPECT_NE(error_of(d.p / "text.h5").find("not an HDF5 file"), std::string::npos);

  write_model(sample(), d.p / "m.h5");
  // Truncated: the first half of a valid file.
  const auto size = fs::file_size(d.p / "m.h5");
  fs::copy_file(d.p / "m.h5", d.p / "trunc.h5");
  fs::resize_file(d.p / "trunc.h5", size / 2);
  EXPECT_FALSE(error_of(d.p / "trunc.h5").empty());

  // Another format version.
  fs::copy_file(d.p / "m.h5", d.p / "v9.h5");
  {
    hid_t f = H5Fopen((d.p / "v9.h5").c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    ASSERT_GE(f, 0);
    h5::set_attr(f, "format_version", int64_t{9});
    H5Fclose(f);
  }
  const std::string v9 = error_of(d.p / "v9.h5");
  EXPECT_NE(v9.find("format_version 9"), std::string::npos) << v9;

  // Matrices that disagree with the stated resolution.
  fs::copy_file(d.p / "m.h5", d.p / "res.h5");
  {
    hid_t f = H5Fopen((d.p / "res.h5").c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    h5::set_attr(f, "rows", int64_t{4});
    hid_t g = H5Gopen2(f, "registration", H5P_DEFAULT);
    h5::set_attr(g, "rows", int64_t{4});
    H5Gclose(g);
    H5Fclose(f);
  }
  const std::string res = error_of(d.p / "res.h5");
  EXPECT_NE(res.find("expected 8×1"), std::string::npos) << res;
}


TEST(ModelFile, Issue3FieldsAreOptionalAndRoundTrip) {
  TempDir d;
  // A plain model writes none of them, and reads as unit scale, linear, ungated.
  write_model(sample(), d.p / "plain.h5");
  {
    h5::File f = h5::File::open_read(d.p / "plain.h5");
    EXPECT_FALSE(h5::exists(f, "cov_scale"));
    EXPECT_FALSE(h5::exists(f, "poly_theta"));
    EXPECT_FALSE(h5::exists(f, "gate"));
  }
  const ModelFile plain = read_model(d.p / "plain.h5");
  EXPECT_EQ(plain.model.cov_scale, Eigen::Vector3d::Ones());
  EXPECT_EQ(plain.model.theta.size(), 0);
  EXPECT_EQ(plain.model.gate.size(), 0);
  EXPECT_EQ(plain.model.options.min_correlation, 0.0);

  ModelFile in = sample();
  in.model.cov_scale << 1.5, 2.0, 1.25;
  in.model.theta = Eigen::MatrixXd::Random(6, kPolyTerms);
  in.model.gate = Eigen::MatrixXd::Random(6, 2);
  in.model.min_usable_fraction = 0.4;
  in.model.options.min_correlation = 0.8;
  in.model.correlation = Eigen::VectorXd::LinSpaced(6, 0.5, 1.0);
  write_model(in, d.p / "full.h5");
  const ModelFile out = read_model(d.p / "full.h5");
  EXPECT_EQ(out.model.cov_scale, in.model.cov_scale);
  EXPECT_EQ(out.model.theta, in.model.theta);
  EXPECT_EQ(out.model.gate, in.model.gate);
  EXPECT_DOUBLE_EQ(out.model.min_usable_fraction, 0.4);
  EXPECT_DOUBLE_EQ(out.model.options.min_correlation, 0.8);
  EXPECT_EQ(out.model.correlation, in.model.correlation);

  // A quadratic θ (N×10, written before the shear cubes) reads as the same model with
  // zero cube coefficients.
  ModelFile quad = in;
  quad.model.theta = Eigen::MatrixXd::Random(6, kPolyTermsQuadratic);
  write_model(quad, d.p / "quad.h5");
  const ModelFile q = read_model(d.p / "quad.h5");
  ASSERT_EQ(q.model.theta.cols(), kPolyTerms);
  EXPECT_EQ(Eigen::MatrixXd(q.model.theta.leftCols(kPolyTermsQuadratic)), quad.model.theta);
  EXPECT_EQ(q.model.theta.rightCols(kPolyTerms - kPolyTermsQuadratic).cwiseAbs().maxCoeff(), 0.0);
  in.model.theta = Eigen::MatrixXd::Random(6, 7);  // neither
  write_model(in, d.p / "seven.h5");
  EXPECT_THROW(read_model(d.p / "seven.h5"), Error);

  // A θ of the wrong size is named.
  in.model.theta = Eigen::MatrixXd::Random(5, 10);
  write_model(in, d.p / "bad.h5");
  try {
    read_model(d.p / "bad.h5");
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("poly_theta"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace nf
