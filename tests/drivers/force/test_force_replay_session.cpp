// Replay of recorded sessions: an import directory (forces.csv) and the HDF5 session file
// written from it, paced on a ManualClock. Needs the session reader (nf_session).
#include <filesystem>
#include <fstream>

#include <opencv2/imgcodecs.hpp>

#include <gtest/gtest.h>

#include "session/session.h"
#include "drivers/force/force_sensor.h"
#include "drivers/force/replay_sensor.h"
#include "common/error.h"

namespace nf::force {
namespace {

class TempDir {
 public:
  TempDir() {
    char tmpl[] = "/tmp/nf_force_replay_XXXXXX";
    path_ = mkdtemp(tmpl);
  }
  ~TempDir() { std::filesystem::remove_all(path_); }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

// 100 samples at 500 Hz from t = 7 s, then a 30 ms gap, then 20 more. fx = k / 100 N.
std::filesystem::path write_import_dir(const std::filesystem::path& root) {
  const auto dir = root / "session";
  std::filesystem::create_directories(dir / "frames");
  std::ofstream(dir / "meta.json") << "{\"subject\": \"s01\"}\n";
  std::ofstream(dir / "frames.csv") << "frame,t_ns\n0,7000000000\n";
  cv::imwrite((dir / "frames" / "000000.png").string(), cv::Mat(4, 4, CV_8UC1, cv::Scalar(0)));
  std::ofstream f(dir / "forces.csv");
  f << "t_ns,fx,fy,fz,tx,ty,tz\n";
  int64_t t = 7'000'000'000;
  for (int k = 0; k < 120; ++k) {
    if (k == 100) t += 30'000'000;
    f << t << "," << k / 100.0 << ",0," << 2.5 << ",0,0," << -k / 1000.0 << "\n";
    t += 2'000'000;
  }
  return dir;
}

void replay_and_check(const std::filesystem::path& path) {
  ManualClock clock(1'000'000'000);
  const toml::table t = toml::parse("path = \"" + path.string() + "\"\nspeed = 2.0\n");
  auto s = make_force_sensor("replay", t, SensorEnv{&clock, nullptr});
  EXPECT_DOUBLE_EQ(s->info().rate_hz, 1000.0);  // recorded at 500 Hz, replayed at speed 2
  s->start();
  std::vector<Reading> got;
  for (;;) {
    Reading rd;
    const ReadStatus r = s->read(clock.now_ns() + 1'000'000'000, rd);
    if (r == ReadStatus::end_of_data) break;
    if (r == ReadStatus::ok) got.push_back(rd);
  }
  ASSERT_EQ(got.size(), 120u);
  EXPECT_EQ(got[0].sample.t_ns, 1'000'000'000);
  EXPECT_EQ(got[1].sample.t_ns - got[0].sample.t_ns, 1'000'000);  // 2 ms at speed 2
  EXPECT_EQ(got[100].sample.t_ns - got[99].sample.t_ns, 16'000'000);
  EXPECT_DOUBLE_EQ(got[37].sample.w[0], 0.37);
  EXPECT_DOUBLE_EQ(got[37].sample.w[2], 2.5);
  EXPECT_DOUBLE_EQ(got[37].sample.w[5], -0.037);
  const Counters c = s->counters();
  EXPECT_EQ(c.samples, 120u);
  EXPECT_EQ(c.stale, 1u);  // the gap: 16 ms on the replay clock, stale after 2.5 ms
  EXPECT_EQ(c.faults, 0u);
}

TEST(ReplaySession, ImportDirectory) {
  TempDir tmp;
  replay_and_check(write_import_dir(tmp.path()));
}

TEST(ReplaySession, Hdf5SessionFile) {
  TempDir tmp;
  const auto dir = write_import_dir(tmp.path());
  const auto h5 = tmp.path() / "session.h5";
  session::write_session_h5(session::open_session(dir), h5);
  replay_and_check(h5);
}

TEST(ReplaySession, LoopsWhenAsked) {
  TempDir tmp;
  const auto dir = write_import_dir(tmp.path());
  ManualClock clock;
  auto s = make_force_sensor("replay", toml::parse("path = \"" + dir.string() + "\"\nloop = true\n"),
                             SensorEnv{&clock, nullptr});
  s->start();
  Reading rd;
  int64_t prev = -1;
  for (int i = 0; i < 300; ++i) {
    ReadStatus r;
    while ((r = s->read(clock.now_ns() + 1'000'000'000, rd)) == ReadStatus::stale) {
    }
    ASSERT_EQ(r, ReadStatus::ok) << i;
    EXPECT_GT(rd.sample.t_ns, prev);
    prev = rd.sample.t_ns;
    if (i == 120) {
      EXPECT_DOUBLE_EQ(rd.sample.w[0], 0.0);  // the second pass starts over
    }
  }
}

TEST(ReplaySession, MissingPathIsAClearError) {
  ManualClock clock;
  EXPECT_THROW(make_force_sensor("replay", toml::parse("path = \"/nonexistent/session\"\n"), SensorEnv{&clock, nullptr}),
               Error);
}

}  // namespace
}  // namespace nf::force
