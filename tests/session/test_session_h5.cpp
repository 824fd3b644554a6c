#include <gtest/gtest.h>

#include <functional>

#include "session/session.h"
#include "common/error.h"
#include "common/h5.h"
#include "session_fixture.h"

namespace nf::session {
namespace {

using testing::TempDir;
using testing::write_file;
using testing::write_import_dir;

TEST(SessionH5, ImportRoundTripsFramesForcesLabelsAndMeta) {
  TempDir d("h5");
  write_import_dir(d.p / "in", 6);
  write_file(d.p / "in" / "labels.csv", "frame,subject,direction\n1,T01,+fx\n");
  const Session a = open_session(d.p / "in");
  size_t calls = 0;
  write_session_h5(a, d.p / "s.h5", [&](size_t done, size_t total) {
    ++calls;
    EXPECT_LE(done, total);
  });
  EXPECT_EQ(calls, 6u);
  const Session b = open_session(d.p / "s.h5");
  EXPECT_EQ(b.frame_t_ns, a.frame_t_ns);
  ASSERT_EQ(b.forces.size(), a.forces.size());
  for (size_t i = 0; i < a.forces.size(); ++i) {
    EXPECT_EQ(b.forces[i].t_ns, a.forces[i].t_ns);
    EXPECT_EQ(b.forces[i].w, a.forces[i].w);
  }
  EXPECT_EQ(b.meta, a.meta);
  ASSERT_EQ(b.labels.size(), 1u);
  EXPECT_EQ(b.labels[0].direction, "+fx");
  for (size_t i = 0; i < 6; ++i) {
    const cv::Mat x = a.frames->read(i), y = b.frames->read(i);
    EXPECT_EQ(cv::norm(x, y, cv::NORM_INF), 0.0) << i;
  }
}

TEST(SessionH5, SixteenBitGrayRoundTrips) {
  TempDir d("h5");
  write_import_dir(d.p / "in", 3, CV_16UC1);
  const Session a = open_session(d.p / "in");
  write_session_h5(a, d.p / "s.h5");
  const Session b = open_session(d.p / "s.h5");
  EXPECT_EQ(b.depth_bits, 16);
  EXPECT_EQ(b.channels, 1);
  EXPECT_EQ(cv::norm(a.frames->read(2), b.frames->read(2), cv::NORM_INF), 0.0);
}

TEST(SessionH5, AFailedImportLeavesNothingBehind) {
  TempDir d("h5");
  write_import_dir(d.p / "in", 4);
  write_file(d.p / "in" / "frames" / "000003.png", "garbage");
  const Session a = open_session(d.p / "in");
  EXPECT_THROW(write_session_h5(a, d.p / "s.h5"), Error);
  EXPECT_FALSE(std::filesystem::exists(d.p / "s.h5"));
  for (const auto& e : std::filesystem::directory_iterator(d.p)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << e.path();
  }
}

TEST(SessionH5, ForeignOrDamagedFilesAreNamed) {
  TempDir d("h5");
  write_import_dir(d.p / "in", 3);
  write_session_h5(open_session(d.p / "in"), d.p / "s.h5");
  auto error_of = [](const std::filesystem::path& p) {
    try {
      open_session(p);
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  write_file(d.p / "x.h5", "hello");
  EXPECT_NE(error_of(d.p / "x.h5").find("not an HDF5 file"), std::string::npos);
  {
    hid_t f = H5Fcreate((d.p / "other.h5").c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    h5::set_attr(f, "format", std::string("something-else"));
    H5Fclose(f);
  }
  EXPECT_NE(error_of(d.p / "other.h5").find("not a nailforce session file"), std::string::npos);
  std::filesystem::copy_file(d.p / "s.h5", d.p / "t.h5");
  std::filesystem::resize_file(d.p / "t.h5", std::filesystem::file_size(d.p / "s.h5") / 3);
  EXPECT_FALSE(error_of(d.p / "t.h5").empty());
}

}  // namespace
}  // namespace nf::session
