// The tick log (session/tick_log.h): what the calibration run writes, the reader reads.
#include <cmath>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "session/tick_log.h"
#include "session_fixture.h"

namespace nf::session {
namespace {

using testing::error_of;
using testing::TempDir;
using testing::write_file;

TickRecord tick(int64_t t, const char* phase, int index, int sp, double fz, const char* sup = "running") {
  TickRecord r;
  r.t_ns = t;
  r.phase = phase;
  r.index = index;
  r.sp_phase = sp;
  for (int k = 0; k < 3; ++k) {
    r.desired[k] = k == 2 ? fz : 0.125 * k;
    r.command[k] = 0.5 * r.desired[k];
    r.measured[k] = r.desired[k] - 0.003;
    r.contact[k] = std::numeric_limits<double>::quiet_NaN();  // a real device
  }
  r.supervisor = sup;
  r.engaged = true;
  return r;
}

TEST(TickLog, TheHeaderIsTheColumns) {
  std::string joined;
  for (const char* c : kTickColumns) joined += (joined.empty() ? "" : ",") + std::string(c);
  EXPECT_EQ(joined, kTickLogHeader);
}

TEST(TickLog, WhatTheWriterWritesTheReaderReads) {
  TempDir d("ticks");
  const auto file = d.p / "run.ticks.csv";
  std::vector<TickRecord> written = {tick(1'000'000'000, "engage", -1, 0, 0.0),
                                     tick(1'002'000'000, "calibration", 0, 0, 1.5),
                                     tick(1'004'000'000, "calibration", 0, 1, 1.5),
                                     tick(1'006'000'000, "rest", 1, 1, 0.2),
                                     tick(1'008'000'000, "validation", 2, 1, 3.25, "ramping_down"),
                                     tick(1'010'000'000, "done", -1, 2, 0.0, "stopped")};
  written[2].contact[0] = 0.01, written[2].contact[1] = -0.02, written[2].contact[2] = 1.499;  // sim truth
  {
    std::ofstream out(file);
    write_tick_log_header(out);
    for (const TickRecord& r : written) write_tick_row(out, r);
  }
  const std::vector<TickRow> rows = read_tick_log(file);
  ASSERT_EQ(rows.size(), written.size());
  const TickRow::Phase phases[] = {TickRow::Phase::other, TickRow::Phase::calibration, TickRow::Phase::calibration,
                                   TickRow::Phase::rest,  TickRow::Phase::validation,  TickRow::Phase::other};
  for (size_t i = 0; i < rows.size(); ++i) {
    const TickRecord& w = written[i];
    const TickRow& r = rows[i];
    EXPECT_EQ(r.t_ns, w.t_ns) << i;
    EXPECT_EQ(r.phase, phases[i]) << i;
    EXPECT_EQ(r.index, w.index) << i;
    EXPECT_EQ(r.hold, w.sp_phase == 1) << i;
    EXPECT_EQ(r.running, std::string(w.supervisor) == "running") << i;
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(r.desired[k], w.desired[k], 1e-6) << i;
      EXPECT_NEAR(r.measured[k], w.measured[k], 1e-6) << i;
      if (std::isnan(w.contact[k])) {
        EXPECT_TRUE(std::isnan(r.truth[k])) << i;
      } else {
        EXPECT_NEAR(r.truth[k], w.contact[k], 1e-6) << i;
      }
    }
  }
  // The row as text: the columns in order, the stream's default number format.
  std::ostringstream one;
  write_tick_row(one, written[1]);
  EXPECT_EQ(one.str(), "1002000000,calibration,0,0,0,0.125,1.5,0,0.0625,0.75,-0.003,0.122,1.497,nan,nan,nan,running,1\n");
}

TEST(TickLog, AWrongHeaderOrValueIsRefusedNamingFileAndLine) {
  TempDir d("ticks");
  const auto old = d.p / "old.ticks.csv";
  write_file(old, "t_ns,phase,index,fd_x,fd_y,fd_z\n1,calibration,0,0,0,1\n");
  EXPECT_EQ(error_of([&] { (void)read_tick_log(old); }),
            old.string() + ":1: header 't_ns,phase,index,fd_x,fd_y,fd_z', expected '" + kTickLogHeader + "'");
  const auto bad = d.p / "bad.ticks.csv";
  std::ostringstream text;
  write_tick_log_header(text);
  write_tick_row(text, tick(1, "calibration", 0, 1, 1.0));
  text << "2,takeoff,0,1,0,0,1,0,0,0,0,0,1,nan,nan,nan,running,1\n";
  write_file(bad, text.str());
  EXPECT_EQ(error_of([&] { (void)read_tick_log(bad); }),
            bad.string() + ":3: column 'phase': value 'takeoff': expected "
                           "none|engage|calibration|validation|rest|unload|landing|done");
  EXPECT_NE(error_of([&] { (void)read_tick_log(d.p / "none.ticks.csv"); }).find("none.ticks.csv: cannot open"),
            std::string::npos);
}

}  // namespace
}  // namespace nf::session
