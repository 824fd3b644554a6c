// The recorder (daemon/runtime/recorder.h) writing real session files, on a ManualClock:
// what lands in the file for each frame. Behaviour, not timing: the test waits for the
// recorder's own signals (recording(), the done callbacks), never for a duration.
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <future>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "daemon/runtime/recorder.h"
#include "session/session.h"
#include "common/clock.h"
#include "common/h5.h"
#include "estimator/pairing.h"

namespace nf::rt {
namespace {

namespace fs = std::filesystem;
constexpr int64_t kMs = 1'000'000;
constexpr int64_t kSec = 1'000'000'000;

struct TempDir {
  fs::path p = fs::temp_directory_path() / ("nf-recorder-" + std::to_string(getpid()));
  TempDir() {
    fs::remove_all(p);
    fs::create_directories(p);
  }
  ~TempDir() { fs::remove_all(p); }
};

// A Recorder::Done the test waits on.
struct Reply {
  std::promise<std::pair<bool, nlohmann::json>> p;
  std::future<std::pair<bool, nlohmann::json>> f = p.get_future();
  Recorder::Done done() {
    return [this](bool ok, const nlohmann::json& j) { p.set_value({ok, j}); };
  }
  std::pair<bool, nlohmann::json> get() {
    if (f.wait_for(std::chrono::seconds(30)) != std::future_status::ready) return {false, {{"message", "no reply"}}};
    return f.get();
  }
};

bool wait_recording(const Recorder& r) {
  for (int i = 0; i < 30000 && !r.recording(); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  return r.recording();
}

// The simulated sensor: 500 Hz samples into the recorder's ring and a list of all of them.
struct Sensor {
  SpscRing<ForceSample>& ring;
  std::vector<ForceSample> all;
  int64_t next_t = 0;
  void produce_until(int64_t t_end) {
    for (; next_t <= t_end; next_t += 2 * kMs) {
      ForceSample s;
      s.t_ns = next_t;
      s.w = {1e-9 * double(next_t % kSec), 0.5, 2.0 + 1e-9 * double(next_t % (3 * kSec)), 0, 0, 0};
      all.push_back(s);
      ASSERT_TRUE(ring.push(s));
    }
  }
};

TEST(Recorder, EveryFramesPairingWindowIsInTheFileTheFirstFramesToo) {
  // Issue 15 item 3: the first frame of a recording lacked its force samples in the file.
  // Its window began before record_start (the frame was in flight), and the recorder
  // started the file's force rows at the request. Now they start at that window.
  TempDir dir;
  ManualClock clock(100 * kSec);
  SpscRing<ForceSample> ring(8192);
  RecorderConfig cfg;
  cfg.deflate = 0;
  Recorder rec(clock, ring, cfg, nullptr);
  rec.start();
  Sensor sensor{ring, {}, clock.now_ns() - 3 * kSec};
  PairingSettings ps;
  ps.half_window_ns = 4 * kMs;
  ps.max_gap_ns = 6 * kMs;
  cv::Mat image(24, 32, CV_8UC3, cv::Scalar(40, 80, 120));
  for (int k = 0; k < 5; ++k) {
    clock.advance(700 * kMs);  // between recordings: samples flow, nothing records
    sensor.produce_until(clock.now_ns());
    // The frame the estimator offers first: mid-exposure 5..9 ms before the request, its
    // window [t - 4 ms, t + 4 ms] covered by samples that arrived before the request.
    const int64_t t_first = clock.now_ns() - (5 + k) * kMs;
    const fs::path file = dir.p / ("take" + std::to_string(k) + ".h5");
    Reply started;
    rec.request_start(file, {{"take", k}}, started.done());
    ASSERT_TRUE(wait_recording(rec));
    std::vector<FrameResult> offered;
    for (int i = 0; i < 12; ++i) {
      const int64_t t = t_first + i * 33 * kMs;
      sensor.produce_until(t + ps.half_window_ns + 2 * kMs);
      clock.set(std::max(clock.now_ns(), sensor.next_t));
      FrameResult r;
      r.seq = r.frame_id = uint64_t(100 * k + i + 1);
      r.frame_t_ns = t;
      r.half_window_ns = ps.half_window_ns;
      r.paired = pair_force(sensor.all, t, ps);  // what the estimator paired it with live
      ASSERT_TRUE(r.paired.covered);
      r.flags = kFlagFrameOk | kFlagCovered;
      rec.offer_frame(r, image);
      offered.push_back(r);
      if (i == 0) {
        const auto [ok, res] = started.get();
        ASSERT_TRUE(ok) << res.dump();
      }
    }
    Reply stopped;
    rec.request_stop(stopped.done());
    const auto [ok, res] = stopped.get();
    ASSERT_TRUE(ok) << res.dump();
    EXPECT_EQ(res.value("frames", 0), 12) << res.dump();

    // Every frame's window, pairing from the file's own samples: the same samples, the
    // same mean, covered, as the live pairing recorded beside it.
    const session::Session s = session::read_session_h5(file);
    ASSERT_EQ(s.frame_count(), offered.size());
    ASSERT_FALSE(s.forces.empty());
    EXPECT_LE(s.forces.front().t_ns, t_first - ps.half_window_ns) << "recording " << k << ": first frame's window";
    std::vector<int64_t> n_file(offered.size());
    {
      h5::File f = h5::File::open_read(file);
      h5::read_rows(h5::open_dataset(f, "pairing/n_samples"), H5T_NATIVE_INT64, 0, offered.size(), n_file.data());
    }
    for (size_t i = 0; i < offered.size(); ++i) {
      const PairedForce p = pair_force(s.forces, s.frame_t_ns[i], ps);
      EXPECT_TRUE(p.covered) << "recording " << k << " frame " << i;
      EXPECT_EQ(p.n_samples, offered[i].paired.n_samples) << "recording " << k << " frame " << i;
      EXPECT_EQ(n_file[i], offered[i].paired.n_samples) << "recording " << k << " frame " << i;
      for (int c = 0; c < 6; ++c)
        EXPECT_DOUBLE_EQ(p.mean.w[size_t(c)], offered[i].paired.mean.w[size_t(c)]) << "recording " << k << " frame " << i;
    }
    // And no more than that window before it: one bracketing sample at most.
    EXPECT_GT(s.forces.front().t_ns, t_first - ps.half_window_ns - ps.max_gap_ns) << "recording " << k;
  }
  rec.stop();
}

TEST(Recorder, NeverOverwritesAFileNorRemovesOneItDidNotMake) {
  // The daemon refuses an existing name when the request arrives; a file that appears
  // before the recorder creates its own (at the first frame) is refused too, and left as
  // it was (before: truncated by H5Fcreate, or removed by the failure path).
  TempDir dir;
  ManualClock clock(100 * kSec);
  SpscRing<ForceSample> ring(64);
  RecorderConfig cfg;
  Recorder rec(clock, ring, cfg, nullptr);
  rec.start();
  const fs::path file = dir.p / "precious.h5";
  std::ofstream(file) << "a session someone already has";
  Reply started;
  rec.request_start(file, {}, started.done());
  ASSERT_TRUE(wait_recording(rec));
  FrameResult r;
  r.seq = r.frame_id = 1;
  r.frame_t_ns = clock.now_ns();
  rec.offer_frame(r, cv::Mat(24, 32, CV_8UC3, cv::Scalar(1, 2, 3)));
  const auto [ok, res] = started.get();
  EXPECT_FALSE(ok);
  EXPECT_EQ(res.value("code", ""), "exists") << res.dump();
  EXPECT_EQ(res.value("message", ""), file.string() + " already exists: a recording never overwrites a file "
                                                      "(choose another name)");
  std::ifstream in(file);
  std::string text;
  std::getline(in, text);
  EXPECT_EQ(text, "a session someone already has");
  EXPECT_FALSE(rec.recording());
  rec.stop();
}

}  // namespace
}  // namespace nf::rt
