#include <gtest/gtest.h>

#include "session/csv.h"
#include "common/error.h"
#include "session_fixture.h"

namespace nf::session {
namespace {

using testing::TempDir;
using testing::error_of;
using testing::write_file;

TEST(Csv, ReadsRowsWithLineNumbersAndToleratesCrLfAndBom) {
  TempDir d("csv");
  write_file(d.p / "a.csv", "\xEF\xBB\xBF" "frame,t_ns\r\n0, 10\r\n1,20\r\n\r\n");
  const CsvTable t = read_csv(d.p / "a.csv", {"frame", "t_ns"});
  ASSERT_EQ(t.rows.size(), 2u);
  EXPECT_EQ(t.line[1], 3);
  EXPECT_EQ(t.integer(0, 1, "ns"), 10);
  EXPECT_EQ(t.integer(1, 1, "ns"), 20);
}

TEST(Csv, ErrorsNameFileLineColumnAndValue) {
  TempDir d("csv");
  const auto f = d.p / "frames.csv";
  write_file(f, "frame,t\n");
  EXPECT_NE(error_of([&] { read_csv(f, {"frame", "t_ns"}); }).find("frames.csv:1: header is 'frame,t', expected 'frame,t_ns'"),
            std::string::npos);
  write_file(f, "frame,t_ns\n0,1\n1\n");
  EXPECT_NE(error_of([&] { read_csv(f, {"frame", "t_ns"}); }).find("frames.csv:3: 1 fields, expected 2"),
            std::string::npos);
  write_file(f, "frame,t_ns\n0,12x\n");
  const CsvTable t = read_csv(f, {"frame", "t_ns"});
  const std::string e = error_of([&] { t.integer(0, 1, "integer nanoseconds"); });
  EXPECT_NE(e.find("frames.csv:2: column 't_ns': value '12x' is not an integer (expected integer nanoseconds)"),
            std::string::npos) << e;
  write_file(f, "frame,t_ns\n0,nan\n");
  const CsvTable t2 = read_csv(f, {"frame", "t_ns"});
  EXPECT_NE(error_of([&] { t2.number(0, 1, "newtons"); }).find("not a finite number"), std::string::npos);
  write_file(f, "frame,t_ns\n0,1\n\n1,2\n");
  EXPECT_NE(error_of([&] { read_csv(f, {"frame", "t_ns"}); }).find("frames.csv:3: blank line"), std::string::npos);
  EXPECT_NE(error_of([&] { read_csv(d.p / "none.csv", {"a"}); }).find("none.csv: cannot open"), std::string::npos);
}

}  // namespace
}  // namespace nf::session
