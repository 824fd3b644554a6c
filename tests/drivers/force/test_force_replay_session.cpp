// Replay of recorded sessions: an import directory (forces.csv) and the HDF5 session file
// written from it, paced on a ManualClock; the replay time base a force replay shares with
// a camera replay (drivers/replay_timeline.h). Needs the session reader (nf_session).
#include <filesystem>
#include <functional>
#include <fstream>

#include <opencv2/imgcodecs.hpp>

#include <gtest/gtest.h>

#include "session/session.h"
#include "drivers/force/force_sensor.h"
#include "drivers/force/replay_sensor.h"
#include "drivers/replay_timeline.h"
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

// ---------------------------------------------------------------- the shared time base

std::string what_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(ReplayTimeline, EveryMemberOnOneTimeBaseAnchoredOnce) {
  ReplayTimeline tl;
  // A camera from 1.004 s (33.3 ms frames) and forces from 1.000 s (2 ms), one recording.
  tl.join({"camera.replay", 1'004'000'000, 2'004'000'000, 33'333'333, 1.0, 0});
  tl.join({"force.replay", 1'000'000'000, 2'010'000'000, 2'000'000, 1.0, 500'000'000});
  ManualClock clock(7'000'000'000);
  EXPECT_EQ(tl.start(clock), 7'500'000'000);  // now + the longer start delay
  clock.advance(123'456);
  EXPECT_EQ(tl.start(clock), 7'500'000'000);  // the second member's start keeps it
  EXPECT_EQ(tl.origin_ns(), 1'000'000'000);   // the earlier of the two
  // A pass ends one step after the member that ends last (the camera: 2.004 s + 33.3 ms).
  const int64_t pass = 2'037'333'333 - 1'000'000'000;
  EXPECT_EQ(tl.pass_ns(), pass);
  EXPECT_EQ(tl.to_clock(1'000'000'000), 7'500'000'000);
  EXPECT_EQ(tl.to_clock(1'004'000'000), 7'504'000'000);  // the recorded 4 ms, exactly
  EXPECT_EQ(tl.to_clock(1'004'000'000, 2), 7'504'000'000 + 2 * pass);
  const ReplayTimeline::Position p = tl.at(7'500'000'000 + pass + 4'000'000);
  EXPECT_EQ(p.pass, 1u);
  EXPECT_EQ(p.t_ns, 1'004'000'000);
  EXPECT_EQ(tl.at(0).pass, 0u);  // before the anchor: the start
  EXPECT_EQ(tl.at(0).t_ns, 1'000'000'000);
  EXPECT_NE(what_of([&] { tl.join({"force.replay", 1'000'000'000, 2'000'000'000, 2'000'000, 1.0, 0}); })
                .find("force.replay: joins a replay time base that is already playing"),
            std::string::npos);
}

TEST(ReplayTimeline, SpeedScalesTheTimeBaseAndMembersMustAgree) {
  ReplayTimeline tl;
  tl.join({"force.replay", 1'000'000'000, 3'000'000'000, 2'000'000, 2.0, 0});
  EXPECT_EQ(what_of([&] { tl.join({"camera.replay", 1'000'000'000, 3'000'000'000, 33'333'333, 1.0, 0}); }),
            "camera.replay.speed = 1 and force.replay.speed = 2: replays that play together share one time "
            "base and need one speed > 0 (speed = 0, as fast as possible, is for a camera replay alone)");
  EXPECT_NE(what_of([&] { tl.join({"camera.replay", 5'000'000'000, 6'000'000'000, 33'333'333, 2.0, 0}); })
                .find("camera.replay (recorded t_ns 5000000000..6000000000) and force.replay (recorded t_ns "
                      "1000000000..3000000000) do not overlap"),
            std::string::npos);
  EXPECT_EQ(tl.members(), 1u);
  ManualClock clock(10'000'000'000);
  tl.start(clock);
  EXPECT_EQ(tl.to_clock(1'000'000'003), 10'000'000'002);  // 3 ns at speed 2: 1.5, rounded
  EXPECT_EQ(tl.to_clock(2'000'000'000), 10'500'000'000);
}

TEST(ReplaySession, ASharedTimeBaseKeepsTheOffsetToTheCamerasFrames) {
  TempDir tmp;
  const auto dir = write_import_dir(tmp.path());
  ReplayTimeline tl;
  // A camera whose first frame was 10 ms before the first force sample (7 s).
  tl.join({"camera.replay", 6'990'000'000, 7'500'000'000, 33'333'333, 1.0, 0});
  ManualClock clock(1'000'000'000);
  auto s = make_force_sensor("replay", toml::parse("path = \"" + dir.string() + "\"\n"),
                             SensorEnv{&clock, nullptr, &tl});
  EXPECT_EQ(tl.members(), 2u);
  s->start();
  Reading rd;
  ReadStatus r;
  std::vector<Reading> got;
  while ((r = s->read(clock.now_ns() + 1'000'000'000, rd)) != ReadStatus::end_of_data) {
    if (r == ReadStatus::ok) got.push_back(rd);
  }
  ASSERT_EQ(got.size(), 120u);
  EXPECT_EQ(got[0].sample.t_ns, 1'010'000'000);  // the recorded 10 ms after the camera's origin
  EXPECT_EQ(got[100].sample.t_ns, 1'010'000'000 + 200'000'000 + 30'000'000);
  EXPECT_EQ(s->counters().stale, 1u);  // only the recorded gap: not stale before the first sample
  s->stop();

  // Started again while the time base plays on: it rejoins where the base is (sample 50).
  clock.set(tl.to_clock(7'100'000'000) - 1);
  s->start();
  while ((r = s->read(clock.now_ns() + 1'000'000'000, rd)) != ReadStatus::ok)
    ASSERT_NE(r, ReadStatus::end_of_data);
  EXPECT_EQ(rd.sample.t_ns, tl.to_clock(7'100'000'000));
  EXPECT_DOUBLE_EQ(rd.sample.w[0], 0.50);
  clock.set(tl.to_clock(8'000'000'000));  // past the end, no loop: nothing more
  s->stop();
  s->start();
  EXPECT_EQ(s->read(clock.now_ns() + 1'000'000'000, rd), ReadStatus::end_of_data);
}

TEST(ReplaySession, StartDelayHoldsTheFirstSampleBackWithoutStaleness) {
  TempDir tmp;
  const auto dir = write_import_dir(tmp.path());
  ManualClock clock(1'000'000'000);
  auto s = make_force_sensor("replay", toml::parse("path = \"" + dir.string() + "\"\nstart_delay_s = 0.5\n"),
                             SensorEnv{&clock, nullptr});
  s->start();
  Reading rd;
  ReadStatus r;
  int timeouts = 0;
  while ((r = s->read(clock.now_ns() + 100'000'000, rd)) != ReadStatus::ok) {
    EXPECT_EQ(r, ReadStatus::timeout);
    ++timeouts;
  }
  EXPECT_EQ(rd.sample.t_ns, 1'500'000'000);
  EXPECT_EQ(timeouts, 4);  // deadlines 1.1 .. 1.4 s
  EXPECT_EQ(s->counters().stale, 0u);
  EXPECT_NE(what_of([&] {
              make_force_sensor("replay", toml::parse("path = \"" + dir.string() + "\"\nstart_delay_s = -1\n"),
                                SensorEnv{&clock, nullptr});
            }).find("force.replay.start_delay_s"),
            std::string::npos);
}

TEST(ReplaySession, MissingPathIsAClearError) {
  ManualClock clock;
  EXPECT_THROW(make_force_sensor("replay", toml::parse("path = \"/nonexistent/session\"\n"), SensorEnv{&clock, nullptr}),
               Error);
}

}  // namespace
}  // namespace nf::force
