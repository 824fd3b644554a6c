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

TEST(SessionH5, ACutOffRecordingReadsTheRowsEveryDatasetHasAndSaysSo) {
  // Issue 15 item 2: a recording cut off by a full disk left /frames/images one row longer
  // than /frames/t_ns (the row extended, its data never written: black) and was refused.
  TempDir d("h5");
  write_import_dir(d.p / "in", 6);
  const Session a = open_session(d.p / "in");
  const auto file = d.p / "cut.h5";
  write_session_h5(a, file);
  {
    hid_t id = H5Fopen(file.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    ASSERT_GE(id, 0);
    h5::Handle images = h5::open_dataset(id, "frames/images");
    const cv::Mat black = cv::Mat::zeros(a.height, a.width, CV_8UC3);
    h5::write_rows(images, H5T_NATIVE_UINT8, 6, 1, black.data);  // row 6: extended, no time
    images.reset();
    // One force time fewer than wrench rows, as a write cut between the two leaves.
    std::vector<int64_t> t;
    for (const auto& x : a.forces) t.push_back(x.t_ns);
    t.pop_back();
    H5Ldelete(id, "forces/t_ns", H5P_DEFAULT);
    h5::Handle forces = h5::open_group(id, "forces");
    h5::write_vector(forces, "t_ns", t);
    forces.reset();
    H5Fclose(id);
  }
  Session s;
  ASSERT_EQ(testing::error_of([&] { s = open_session(file); }), "");
  EXPECT_EQ(s.frame_t_ns, a.frame_t_ns);
  ASSERT_EQ(s.frames->size(), 6u);
  EXPECT_NE(testing::error_of([&] { (void)s.frames->read(6); }), "");  // never a row beyond the index
  for (size_t i = 0; i < 6; ++i) EXPECT_EQ(cv::norm(s.frames->read(i), a.frames->read(i), cv::NORM_INF), 0.0) << i;
  ASSERT_EQ(s.forces.size(), a.forces.size() - 1);
  EXPECT_EQ(s.forces.back().t_ns, a.forces[a.forces.size() - 2].t_ns);
  ASSERT_EQ(s.warnings.size(), 2u);
  EXPECT_EQ(s.warnings[0], file.string() +
                               ": a cut-off recording: its datasets disagree on how many frames it has "
                               "(/frames/t_ns 6, /frames/images 7); reading the first 6, which all of them have");
  const std::string nf = std::to_string(a.forces.size());
  EXPECT_EQ(s.warnings[1], file.string() + ": a cut-off recording: its datasets disagree on how many force samples it "
                                           "has (/forces/t_ns " + std::to_string(a.forces.size() - 1) +
                                           ", /forces/wrench " + nf + "); reading the first " +
                                           std::to_string(a.forces.size() - 1) + ", which all of them have");
  // A whole file says nothing.
  EXPECT_TRUE(open_session(d.p / "in").warnings.empty());
}

}  // namespace
}  // namespace nf::session
