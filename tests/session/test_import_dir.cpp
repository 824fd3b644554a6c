#include <gtest/gtest.h>

#include <functional>

#include "session/session.h"
#include "common/error.h"
#include "session_fixture.h"

namespace nf::session {
namespace {

using testing::TempDir;
using testing::error_of;
using testing::write_file;
using testing::write_import_dir;

TEST(ImportDir, ReadsAWellFormedDirectory) {
  TempDir d("imp");
  write_import_dir(d.p, 5);
  const Session s = open_session(d.p);
  EXPECT_EQ(s.frame_count(), 5u);
  EXPECT_EQ(s.width, 32);
  EXPECT_EQ(s.height, 24);
  EXPECT_EQ(s.channels, 3);
  EXPECT_EQ(s.depth_bits, 8);
  EXPECT_EQ(s.subject(), "T01");
  EXPECT_EQ(s.frame_t_ns[1] - s.frame_t_ns[0], 33'333'333);
  ASSERT_FALSE(s.forces.empty());
  EXPECT_DOUBLE_EQ(s.forces[0].w[1], -0.2);
  // Channel order is R, G, B: the fixture writes G = R + 40.
  const cv::Mat f = s.frames->read(2);
  EXPECT_EQ(f.at<cv::Vec3b>(0, 0)[0], 20);
  EXPECT_EQ(f.at<cv::Vec3b>(0, 0)[1], 60);
}

TEST(ImportDir, AcceptsGrayAndSixteenBitFrames) {
  TempDir d("imp");
  write_import_dir(d.p / "gray", 3, CV_8UC1);
  write_import_dir(d.p / "deep", 3, CV_16UC3);
  const Session g = open_session(d.p / "gray");
  EXPECT_EQ(g.channels, 1);
  EXPECT_EQ(g.frames->read(1).type(), CV_8UC1);
  const Session h = open_session(d.p / "deep");
  EXPECT_EQ(h.depth_bits, 16);
  const auto px = h.frames->read(1).at<cv::Vec<uint16_t, 3>>(0, 1);
  EXPECT_EQ(px[0], uint16_t(11 * 257));
}

TEST(ImportDir, LabelsAreReadAndChecked) {
  TempDir d("imp");
  write_import_dir(d.p, 3);
  write_file(d.p / "labels.csv", "frame,subject,direction\n0,T01,zero\n2,T01,-fy\n");
  const Session s = open_session(d.p);
  ASSERT_EQ(s.labels.size(), 2u);
  EXPECT_EQ(s.labels[1].direction, "-fy");
  write_file(d.p / "labels.csv", "frame,subject,direction\n0,T01,up\n");
  EXPECT_NE(error_of([&] { open_session(d.p); }).find("labels.csv:2: column 'direction': direction 'up' is not one of"),
            std::string::npos);
  write_file(d.p / "labels.csv", "frame,subject,direction\n7,T01,zero\n");
  EXPECT_NE(error_of([&] { open_session(d.p); }).find("frame 7 is not in frames.csv"), std::string::npos);
}

struct BadCase {
  const char* name;
  std::function<void(const std::filesystem::path&)> damage;
  const char* expected;  // a part of the message
};

TEST(ImportDir, EveryKindOfBadInputIsNamed) {
  const std::vector<BadCase> cases = {
      {"missing meta", [](auto& d) { std::filesystem::remove(d / "meta.json"); }, "meta.json: missing"},
      {"meta not json", [](auto& d) { write_file(d / "meta.json", "{\"subject\": }"); }, "meta.json: not valid JSON at byte"},
      {"meta not object", [](auto& d) { write_file(d / "meta.json", "[1]"); }, "meta.json: expected a JSON object"},
      {"missing frames.csv", [](auto& d) { std::filesystem::remove(d / "frames.csv"); }, "frames.csv: cannot open"},
      {"wrong frames header", [](auto& d) { write_file(d / "frames.csv", "frame,time\n0,1\n"); },
       "frames.csv:1: header is 'frame,time', expected 'frame,t_ns'"},
      {"gap in frame numbers", [](auto& d) { write_file(d / "frames.csv", "frame,t_ns\n0,1000000000\n2,1033333333\n"); },
       "frames.csv:3: column 'frame': frame 2 where frame 1 was expected"},
      {"time going back", [](auto& d) { write_file(d / "frames.csv", "frame,t_ns\n0,1000000000\n1,999\n"); },
       "frames.csv:3: column 't_ns': t_ns 999 is not after the previous frame's 1000000000"},
      {"time not integer", [](auto& d) { write_file(d / "frames.csv", "frame,t_ns\n0,1.5e9\n"); },
       "frames.csv:2: column 't_ns': value '1.5e9' is not an integer"},
      {"wrong forces header", [](auto& d) { write_file(d / "forces.csv", "t_ns,fx,fy,fz\n"); },
       "forces.csv:1: header is 't_ns,fx,fy,fz', expected 't_ns,fx,fy,fz,tx,ty,tz'"},
      {"force not a number", [](auto& d) { write_file(d / "forces.csv", "t_ns,fx,fy,fz,tx,ty,tz\n5,0,0,abc,0,0,0\n"); },
       "forces.csv:2: column 'fz': value 'abc' is not a finite number (expected newtons)"},
      {"force time repeats", [](auto& d) { write_file(d / "forces.csv", "t_ns,fx,fy,fz,tx,ty,tz\n5,0,0,0,0,0,0\n5,0,0,0,0,0,0\n"); },
       "forces.csv:3: column 't_ns': t_ns 5 is not after the previous sample's 5"},
      {"no force samples", [](auto& d) { write_file(d / "forces.csv", "t_ns,fx,fy,fz,tx,ty,tz\n"); }, "forces.csv: no force samples"},
      {"missing png", [](auto& d) { std::filesystem::remove(d / "frames" / "000003.png"); }, "000003.png: missing (frames.csv line 5"},
  };
  for (const BadCase& c : cases) {
    TempDir d("bad");
    write_import_dir(d.p, 5);
    c.damage(d.p);
    const std::string e = error_of([&] { open_session(d.p); });
    EXPECT_NE(e.find(c.expected), std::string::npos) << c.name << ": got '" << e << "'";
  }
}

TEST(ImportDir, UnreadableAndMismatchedFramesAreNamedWhenRead) {
  TempDir d("bad");
  write_import_dir(d.p, 5);
  write_file(d.p / "frames" / "000002.png", "not a png");
  cv::Mat small(10, 10, CV_8UC3, cv::Scalar(1, 2, 3));
  write_png(d.p / "frames" / "000004.png", small);
  const Session s = open_session(d.p);
  EXPECT_NE(error_of([&] { s.frames->read(2); }).find("000002.png: cannot be decoded"), std::string::npos);
  const std::string e = error_of([&] { s.frames->read(4); });
  EXPECT_NE(e.find("000004.png: 10x10 8-bit RGB, expected 32x24 8-bit RGB like 000000.png"), std::string::npos) << e;
}

TEST(ImportDir, NotADirectoryOrFile) {
  EXPECT_NE(error_of([] { open_session("/nonexistent/session"); }).find("no such file or directory"), std::string::npos);
}

}  // namespace
}  // namespace nf::session
