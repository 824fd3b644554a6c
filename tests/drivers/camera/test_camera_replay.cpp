// Replay backend: a session written with the session writer, played back on a
// ManualClock at recorded timing, as fast as possible, and looped; with a force replay of
// the same session on one time base (drivers/replay_timeline.h); exposure from meta.json.
#include <unistd.h>

#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <mutex>
#include <thread>

#include "session/session.h"
#include "drivers/camera/camera.h"
#include "drivers/force/force_sensor.h"
#include "drivers/replay_timeline.h"
#include "common/error.h"

namespace nf::camera {
namespace {

namespace fs = std::filesystem;

class MemoryFrames : public session::FrameStore {
 public:
  explicit MemoryFrames(std::vector<cv::Mat> f) : f_(std::move(f)) {}
  size_t size() const override { return f_.size(); }
  cv::Mat read(size_t i) const override { return f_.at(i).clone(); }

 private:
  std::vector<cv::Mat> f_;
};

class Replay : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("nf_camera_replay_" + std::to_string(getpid()));
    fs::create_directories(dir_);
    session::Session s;
    s.width = 32;
    s.height = 24;
    s.channels = 3;
    s.depth_bits = 8;
    std::vector<cv::Mat> frames;
    int64_t t = 5'000'000'000;
    for (int i = 0; i < 12; ++i) {
      frames.emplace_back(24, 32, CV_8UC3, cv::Scalar(i * 10, 100, 255 - i * 10));
      s.frame_t_ns.push_back(t);
      t += 33'333'333 + (i % 3) * 1'000'000;  // irregular, as recorded
    }
    // Forces from 10 ms before the first frame to past the last one, fz = sample index.
    for (int i = 0; i < 220; ++i)
      s.forces.push_back({4'990'000'000 + int64_t(i) * 2'000'000, {0, 0, double(i), 0, 0, 0}});
    s.meta = {{"subject", "s01"}, {"camera", {{"exposure_us", 7000}}}};
    s.frames = std::make_shared<MemoryFrames>(frames);
    file_ = dir_ / "s.h5";
    session::write_session_h5(s, file_);
    times_ = s.frame_t_ns;
    forces_ = s.forces;
    session_ = s;
  }
  void TearDown() override { fs::remove_all(dir_); }

  toml::table table(const std::string& extra) {
    return toml::parse("path = \"" + file_.string() + "\"\n" + extra);
  }

  fs::path dir_, file_;
  std::vector<int64_t> times_;
  std::vector<ForceSample> forces_;
  session::Session session_;  // as written, frames in memory
};

struct Got {
  std::mutex mu;
  std::vector<Frame> frames;
  std::atomic<bool> ended{false};
};

TEST_F(Replay, RecordedTimingOnTheInjectedClock) {
  ManualClock clock(100'000'000'000);
  CameraDeps deps;
  deps.clock = &clock;
  auto cam = make_camera("replay", table("speed = 1.0"), deps);
  Got g;
  cam->start(
      [&](FrameHandle h) {
        Frame f = *h;
        f.image = h->image.clone();
        std::lock_guard l(g.mu);
        g.frames.push_back(f);
      },
      [&](const Event& e) {
        if (e.kind == EventKind::kEndOfStream) g.ended = true;
      });
  while (!g.ended) std::this_thread::yield();
  cam->stop();
  ASSERT_EQ(g.frames.size(), times_.size());
  for (size_t i = 0; i < times_.size(); ++i) {
    EXPECT_EQ(g.frames[i].device_t_ns, times_[i]);
    EXPECT_EQ(g.frames[i].mid_exposure_t_ns, 100'000'000'000 + (times_[i] - times_[0]));
    EXPECT_EQ(g.frames[i].status, FrameStatus::kOk);
    EXPECT_EQ(g.frames[i].image.at<cv::Vec3b>(3, 3), cv::Vec3b(uchar(i * 10), 100, uchar(255 - i * 10)));
  }
}

TEST_F(Replay, AsFastAsPossibleWaitsForBuffersInsteadOfDropping) {
  auto cam = make_camera("replay", table("speed = 0.0\npool_frames = 2\nloop = true"));
  std::mutex mu;
  std::vector<FrameHandle> held;
  std::vector<uint64_t> ids;
  cam->start([&](FrameHandle h) {
    std::lock_guard l(mu);
    ids.push_back(h->frame_id);
    held.push_back(std::move(h));
    if (held.size() == 2) held.clear();  // a consumer that releases in pairs
  });
  while (true) {
    std::lock_guard l(mu);
    if (ids.size() >= 30) break;
  }
  cam->stop();
  EXPECT_EQ(cam->status().counters.pool_drops, 0u);
  for (size_t i = 0; i < 30; ++i) EXPECT_EQ(ids[i], i);  // looped past 12 without a gap
}

TEST_F(Replay, FramesAndForcesOfOneSessionShareOneTimeBase) {
  // The daemon's wiring: one timeline handed to both factories; the sensor starts first,
  // the camera later, and every frame-to-sample offset is the recorded one.
  ManualClock clock(100'000'000'000);
  ReplayTimeline tl;
  auto sensor = force::make_force_sensor("replay", toml::parse("path = \"" + file_.string() + "\""),
                                         force::SensorEnv{&clock, nullptr, &tl});
  CameraDeps deps;
  deps.clock = &clock;
  deps.replay_timeline = &tl;
  auto cam = make_camera("replay", table("speed = 1.0"), deps);
  sensor->start();  // anchors the time base at 100 s
  clock.advance(7'000'000);
  Got g;
  cam->start(
      [&](FrameHandle h) {
        std::lock_guard l(g.mu);
        g.frames.push_back(*h);
      },
      [&](const Event& e) {
        if (e.kind == EventKind::kEndOfStream) g.ended = true;
      });
  std::vector<ForceSample> samples;
  force::Reading rd;
  force::ReadStatus r;
  while ((r = sensor->read(clock.now_ns() + 1'000'000'000, rd)) != force::ReadStatus::end_of_data)
    if (r == force::ReadStatus::ok) samples.push_back(rd.sample);
  while (!g.ended) std::this_thread::yield();
  cam->stop();
  ASSERT_EQ(g.frames.size(), times_.size());
  ASSERT_EQ(samples.size(), forces_.size());
  const int64_t origin = forces_[0].t_ns;  // the earlier of the two recordings
  for (size_t k = 0; k < samples.size(); ++k) {
    EXPECT_EQ(samples[k].t_ns, 100'000'000'000 + (forces_[k].t_ns - origin));
    EXPECT_EQ(samples[k].w[2], double(k));
  }
  for (size_t i = 0; i < times_.size(); ++i) {
    EXPECT_EQ(g.frames[i].frame_id, i);
    EXPECT_EQ(g.frames[i].device_t_ns, times_[i]);
    // On the sensor's time base: frame 0 is the recorded 10 ms after sample 0, although the
    // camera started 7 ms after the sensor.
    EXPECT_EQ(g.frames[i].mid_exposure_t_ns, 100'000'000'000 + (times_[i] - origin));
    EXPECT_EQ(g.frames[i].exposure_us, 7000.0);  // meta.json camera.exposure_us
  }
}

TEST_F(Replay, ExposureFromConfigOrMetaAndSpeedsMustAgree) {
  ManualClock clock;
  CameraDeps deps;
  deps.clock = &clock;
  auto cam = make_camera("replay", table("speed = 1.0\nexposure_us = 9000"), deps);
  Got g;
  cam->start([&](FrameHandle h) {
    std::lock_guard l(g.mu);
    g.frames.push_back(*h);
  }, [&](const Event& e) {
    if (e.kind == EventKind::kEndOfStream) g.ended = true;
  });
  while (!g.ended) std::this_thread::yield();
  cam->stop();
  ASSERT_FALSE(g.frames.empty());
  EXPECT_EQ(g.frames[0].exposure_us, 9000.0);  // the config's, over meta.json's 7000

  ReplayTimeline tl;
  deps.replay_timeline = &tl;
  auto sensor = force::make_force_sensor("replay", toml::parse("path = \"" + file_.string() + "\""),
                                         force::SensorEnv{&clock, nullptr, &tl});
  try {
    make_camera("replay", table("speed = 0.0"), deps);
    FAIL() << "speed 0 beside a force replay";
  } catch (const Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "camera.replay.speed = 0 and force.replay.speed = 1: replays that play together share one time base "
              "and need one speed > 0 (speed = 0, as fast as possible, is for a camera replay alone)");
  }
}

TEST_F(Replay, ABadExposureInMetaJsonNamesTheFileAndField) {
  session::Session s = session_;
  s.meta["camera"]["exposure_us"] = "8 ms";
  const fs::path bad = dir_ / "bad.h5";
  session::write_session_h5(s, bad);
  try {
    make_camera("replay", toml::parse("path = \"" + bad.string() + "\""));
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(std::string(e.what()), "camera.replay.path = \"" + bad.string() +
                                         "\": meta.json camera.exposure_us = \"8 ms\": expected microseconds in "
                                         "(0, 1e6] (or set camera.replay.exposure_us)");
  }
  EXPECT_NO_THROW(make_camera("replay", toml::parse("path = \"" + bad.string() + "\"\nexposure_us = 8000")));
}

TEST_F(Replay, MissingSessionIsAClearError) {
  try {
    make_camera("replay", toml::parse("path = \"/nonexistent/s.h5\""));
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/s.h5"), std::string::npos) << e.what();
  }
  EXPECT_THROW(make_camera("replay", toml::parse("speed = 1.0")), Error);
}

}  // namespace
}  // namespace nf::camera
