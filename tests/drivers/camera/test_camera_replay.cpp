// Replay backend: a session written with the session writer, played back on a
// ManualClock at recorded timing, as fast as possible, and looped.
#include <unistd.h>

#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <mutex>
#include <thread>

#include "session/session.h"
#include "drivers/camera/camera.h"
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
    for (int i = 0; i < 50; ++i) s.forces.push_back({5'000'000'000 + int64_t(i) * 2'000'000, {0, 0, 1.0, 0, 0, 0}});
    s.frames = std::make_shared<MemoryFrames>(frames);
    file_ = dir_ / "s.h5";
    session::write_session_h5(s, file_);
    times_ = s.frame_t_ns;
  }
  void TearDown() override { fs::remove_all(dir_); }

  toml::table table(const std::string& extra) {
    return toml::parse("path = \"" + file_.string() + "\"\n" + extra);
  }

  fs::path dir_, file_;
  std::vector<int64_t> times_;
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
