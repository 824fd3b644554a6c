// Issue 15's hostile inputs to the session readers: absurd and non-finite forces (item 7),
// a JPEG named .png (item 8), libhdf5's own error printing and a recording a killed writer
// left open (item 9).
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <opencv2/imgcodecs.hpp>
#include <fstream>
#include <thread>

#include "session/session.h"
#include "common/error.h"
#include "common/h5.h"
#include "session_fixture.h"

namespace nf::session {
namespace {

using testing::error_of;
using testing::TempDir;
using testing::write_file;
using testing::write_import_dir;
namespace fs = std::filesystem;

// forces.csv with one bad line (line 3) between good ones spanning the frames.
void forces_with(const fs::path& d, const std::string& bad_line) {
  std::string s = "t_ns,fx,fy,fz,tx,ty,tz\n980000000,0,0,1,0,0,0\n" + bad_line + "\n";
  for (int64_t t = 982'000'000; t <= 1'200'000'000; t += 2'000'000) s += std::to_string(t) + ",0.1,-0.2,1,0,0,0\n";
  write_file(d / "forces.csv", s);
}

TEST(ImportForces, ForcesOutsideTheSensorsRangeAreRefusedNamingTheLine) {
  TempDir d("forces");
  write_import_dir(d.p, 3);
  forces_with(d.p, "981000000,0.5,0,1e300,0,0,0");
  const std::string e = error_of([&] { read_import_dir(d.p); });
  EXPECT_NE(e.find("forces.csv:3: column 'fz': value '1e300' is outside the force sensor's range (|fz| <= 1000 N"),
            std::string::npos) << e;
  EXPECT_NE(e.find("--max-force"), std::string::npos) << e;
  forces_with(d.p, "981000000,-1500,0,1,0,0,0");
  EXPECT_NE(error_of([&] { read_import_dir(d.p); }).find("forces.csv:3: column 'fx': value '-1500'"), std::string::npos);
  EXPECT_EQ(error_of([&] { read_import_dir(d.p, 2000.0); }), "");  // a larger sensor: --max-force 2000
}

TEST(ImportForces, NonFiniteValuesAreRefusedNamingFileLineAndColumn) {
  for (const char* v : {"nan", "inf", "-inf", "NaN", "1e400"}) {
    TempDir d("forces");
    write_import_dir(d.p, 3);
    forces_with(d.p, std::string("981000000,0,") + v + ",1,0,0,0");
    const std::string e = error_of([&] { read_import_dir(d.p); });
    EXPECT_NE(e.find("forces.csv:3: column 'fy': value '" + std::string(v) + "' is not a finite number"),
              std::string::npos) << v << ": " << e;
  }
}

void write_jpeg(const fs::path& p) {
  std::vector<uchar> jpg;
  cv::imencode(".jpg", cv::Mat(24, 32, CV_8UC3, cv::Scalar(30, 60, 90)), jpg);
  write_file(p, std::string(jpg.begin(), jpg.end()));
}

TEST(ImportFrames, AJpegNamedPngIsRefusedNamingTheFrameAndWhatItIs) {
  TempDir d("jpeg");
  write_import_dir(d.p, 4);
  write_jpeg(d.p / "frames" / "000002.png");
  const Session s = read_import_dir(d.p);  // frames are read on demand
  const std::string e = error_of([&] { s.frames->read(2); });
  EXPECT_NE(e.find("frames/000002.png: is a JPEG image, not a PNG: frames must be lossless"), std::string::npos) << e;
  EXPECT_NO_THROW(s.frames->read(1));
  write_jpeg(d.p / "frames" / "000000.png");  // the first frame is read on opening
  EXPECT_NE(error_of([&] { read_import_dir(d.p); }).find("000000.png: is a JPEG image"), std::string::npos);
  write_file(d.p / "frames" / "000000.png", "GIF89a....");
  EXPECT_NE(error_of([&] { read_import_dir(d.p); }).find("000000.png: is a GIF image, not a PNG"), std::string::npos);
}

// Overwrites the stored bytes of frame `i` in a session file's /frames/images.
void damage_frame_chunk(const fs::path& file, hsize_t i) {
  haddr_t addr = 0;
  hsize_t size = 0;
  {
    h5::File f = h5::File::open_read(file);
    h5::Handle ds = h5::open_dataset(f, "frames/images");
    hsize_t offset[4] = {i, 0, 0, 0};
    unsigned mask = 0;
    ASSERT_GE(H5Dget_chunk_info_by_coord(ds, offset, &mask, &addr, &size), 0);
  }
  std::fstream io(file, std::ios::in | std::ios::out | std::ios::binary);
  io.seekp(std::streamoff(addr));
  const std::string junk(size, '\xAB');
  io.write(junk.data(), std::streamsize(junk.size()));
}

TEST(SessionH5Errors, LibHdf5PrintsNothingOnAnyThreadOurMessageNamesTheFile) {
  TempDir d("diag");
  write_import_dir(d.p / "in", 4);
  write_session_h5(open_session(d.p / "in"), d.p / "s.h5");
  damage_frame_chunk(d.p / "s.h5", 2);
  const Session s = open_session(d.p / "s.h5");
  std::string e;
  ::testing::internal::CaptureStderr();
  std::thread worker([&] { e = error_of([&] { s.frames->read(2); }); });  // as registration's workers do
  worker.join();
  const std::string printed = ::testing::internal::GetCapturedStderr();
  EXPECT_EQ(printed.find("HDF5-DIAG"), std::string::npos) << printed.substr(0, 400);
  EXPECT_NE(e.find("s.h5:/frames/images: cannot read rows 2..3"), std::string::npos) << e;
}

// What a recorder killed with SIGKILL leaves: a session file whose superblock still says
// "open for writing" (for SWMR writing, as the recorder writes, or plainly).
void leave_open_for_writing(const fs::path& file, bool swmr) {
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    hid_t fapl = H5Pcreate(H5P_FILE_ACCESS);
    H5Pset_libver_bounds(fapl, H5F_LIBVER_LATEST, H5F_LIBVER_LATEST);
    const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDWR | (swmr ? H5F_ACC_SWMR_WRITE : 0u), fapl);
    if (f < 0 || H5Fflush(f, H5F_SCOPE_GLOBAL) < 0) _exit(2);
    _exit(0);  // never closed, as after SIGKILL
  }
  int status = 0;
  ASSERT_EQ(waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  ASSERT_TRUE(h5::left_open_for_writing(file));
}

TEST(SessionH5Errors, ARecordingLeftOpenByAKilledRecorderIsReadAsItIs) {
  TempDir d("killed");
  write_import_dir(d.p / "in", 4);
  const Session a = open_session(d.p / "in");
  write_session_h5(a, d.p / "s.h5");
  EXPECT_FALSE(h5::left_open_for_writing(d.p / "s.h5"));
  leave_open_for_writing(d.p / "s.h5", true);
  Session b;
  const std::string e = error_of([&] { b = open_session(d.p / "s.h5"); });
  ASSERT_EQ(e, "");
  EXPECT_EQ(b.frame_t_ns, a.frame_t_ns);
  EXPECT_EQ(cv::norm(a.frames->read(3), b.frames->read(3), cv::NORM_INF), 0.0);
}

TEST(SessionH5Errors, AFileLeftOpenThatCannotBeReadNamesH5clear) {
  TempDir d("killed");
  write_import_dir(d.p / "in", 3);
  write_session_h5(open_session(d.p / "in"), d.p / "s.h5");
  leave_open_for_writing(d.p / "s.h5", false);
  const std::string e = error_of([&] { open_session(d.p / "s.h5"); });
  EXPECT_NE(e.find("s.h5: was not closed by the program that wrote it (the recorder was killed?)"), std::string::npos)
      << e;
  EXPECT_NE(e.find("run `h5clear -s " + (d.p / "s.h5").string() + "`"), std::string::npos) << e;
}

}  // namespace
}  // namespace nf::session
