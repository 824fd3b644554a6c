// The Aravis backend against real peers on loopback: the fake GigE Vision camera as a
// separate process (arv-fake-gv-camera-0.8 -i 127.0.0.1) and in-process (ArvGvFakeCamera).
// Only 127.0.0.1 is ever used; the driver opens the camera by address (no discovery).
#include <arv.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <mutex>
#include <random>
#include <thread>
#include <vector>

#include "drivers/camera/aravis_camera.h"
#include "drivers/camera/camera.h"
#include "common/error.h"
#include "tests/drivers/camera/fake_gv_camera.h"

namespace nf::camera {
namespace {

using testing::FakeGvCameraProcess;
using namespace std::chrono_literals;

std::unique_ptr<Camera> open_fake(const std::string& extra = "") {
  const toml::table t = toml::parse(
      "address = \"127.0.0.1\"\nfps = 30.0\nexposure_us = 10000.0\ngain_db = 0.0\n" +
      std::string(extra.find("roi") == std::string::npos ? "roi = [0, 0, 640, 480]\n" : "") + extra);
  return make_camera("aravis", t);
}

// The fake camera's Mono8 test image (exposure 10 ms, gain 0): pixel (x, y) =
// (x + y + k) % 255 with one k for the whole frame. Stale bytes from another frame, or
// zeros, break it.
bool ramp_intact(const cv::Mat& img) {
  if (img.empty() || img.type() != CV_8UC1) return false;
  const int k = img.at<uint8_t>(0, 0);
  for (int y = 0; y < img.rows; ++y) {
    const uint8_t* row = img.ptr<uint8_t>(y);
    for (int x = 0; x < img.cols; ++x)
      if (row[x] != uint8_t((x + y + k) % 255)) return false;
  }
  return true;
}

struct Record {
  uint64_t frame_id;
  FrameStatus status;
  int64_t device_ns, host_ns, mid_ns;
  bool ramp_ok;
  bool has_image;
};

// Collects frames and events; frames are checked in the sink and released at once.
struct Collector {
  std::mutex mu;
  std::condition_variable cv;
  std::vector<Record> frames;
  std::vector<Event> events;
  bool check_ramp = true;
  std::function<void(const Frame&)> extra;  // runs in the sink (e.g. injected sleeps)

  Sink sink() {
    return [this](FrameHandle h) {
      Record r{h->frame_id, h->status, h->device_t_ns, h->host_t_ns, h->mid_exposure_t_ns,
               h->status == FrameStatus::kOk && (!check_ramp || ramp_intact(h->image)),
               !h->image.empty()};
      if (extra) extra(*h);
      h.reset();
      std::lock_guard l(mu);
      frames.push_back(r);
      cv.notify_all();
    };
  }
  EventSink event_sink() {
    return [this](const Event& e) {
      std::lock_guard l(mu);
      events.push_back(e);
      cv.notify_all();
    };
  }
  size_t count() {
    std::lock_guard l(mu);
    return frames.size();
  }
  // Waits for an event of kind k; returns its time or -1 on timeout.
  int64_t wait_event(EventKind k, std::chrono::milliseconds timeout, size_t from = 0) {
    std::unique_lock l(mu);
    int64_t t = -1;
    cv.wait_for(l, timeout, [&] {
      for (size_t i = from; i < events.size(); ++i)
        if (events[i].kind == k) {
          t = events[i].t_ns;
          return true;
        }
      return false;
    });
    return t;
  }
  // Waits for a kOk frame received at or after t_ns; returns its host time or -1.
  int64_t wait_ok_frame_after(int64_t t_ns, std::chrono::milliseconds timeout) {
    std::unique_lock l(mu);
    int64_t t = -1;
    cv.wait_for(l, timeout, [&] {
      for (auto it = frames.rbegin(); it != frames.rend() && it->host_ns >= t_ns; ++it)
        if (it->status == FrameStatus::kOk) t = it->host_ns;
      return t >= 0;
    });
    return t;
  }
};

// GigE Vision block ids are 16 bit and skip 0 when they wrap.
bool consecutive(uint64_t prev, uint64_t next) {
  return next == prev + 1 || (prev == 65535 && (next == 1 || next == 0));
}

class FakeGvProcess : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!testing::fake_camera_available()) GTEST_SKIP() << "arv-fake-gv-camera-0.8 not installed";
    if (testing::gvcp_port_bound())
      GTEST_SKIP() << "another GVCP peer already listens on 127.0.0.1:3956";
  }
};

TEST_F(FakeGvProcess, Streams60sAt30FpsWithoutLoss) {
  FakeGvCameraProcess fake;
  ASSERT_TRUE(fake.start());
  auto cam = open_fake();
  auto* arv = dynamic_cast<AravisCamera*>(cam.get());
  ASSERT_NE(arv, nullptr);
  EXPECT_EQ(arv->actual().model, "Fake");
  EXPECT_NEAR(arv->actual().fps, 30.0, 0.01);
  Collector c;
  const int64_t t0 = monotonic_now_ns();
  cam->start(c.sink(), c.event_sink());
  std::this_thread::sleep_for(60s);
  cam->stop();
  const double secs = double(monotonic_now_ns() - t0) * 1e-9;
  const CameraStatus st = cam->status();

  size_t ok = 0, bad_ramp = 0, gaps = 0;
  for (size_t i = 0; i < c.frames.size(); ++i) {
    const Record& r = c.frames[i];
    ok += r.status == FrameStatus::kOk;
    bad_ramp += r.status == FrameStatus::kOk && !r.ramp_ok;
    if (i > 0 && !consecutive(c.frames[i - 1].frame_id, r.frame_id)) ++gaps;
  }
  std::printf("[ measure  ] %.1f s: delivered %zu (ok %zu), completed %llu, incomplete %llu, "
              "failed %llu, missing frames %llu, missing packets %llu, underruns %llu, pool "
              "drops %llu, id gaps %zu, drift %.2f ppm, envelope residual %lld ns, jitter p50 %lld ns\n",
              secs, c.frames.size(), ok, (unsigned long long)st.counters.completed,
              (unsigned long long)st.counters.incomplete, (unsigned long long)st.counters.failed,
              (unsigned long long)st.counters.missing_frames,
              (unsigned long long)st.counters.missing_packets,
              (unsigned long long)st.counters.underruns, (unsigned long long)st.counters.pool_drops,
              gaps, st.fit.drift_ppm, (long long)st.fit.residual_ns, (long long)st.fit.jitter_p50_ns);
  // "No lost frames": every frame the fake sent arrived complete — its frame ids (one
  // per frame sent) are consecutive and Aravis saw no gap. The fake schedules frames on
  // a 33.3 ms grid but on a loaded machine sometimes misses a grid slot itself, without
  // spending an id; those slots are counted here for the report, not as losses.
  const double period = 1e9 / arv->actual().fps;
  const int64_t slots = std::llround(double(c.frames.back().device_ns - c.frames[1].device_ns) / period) + 2;
  std::printf("[ measure  ] the fake filled %zu of %lld grid slots (%lld skipped at the source)\n",
              c.frames.size(), (long long)slots, (long long)(slots - int64_t(c.frames.size())));
  // The loss-free claim is the id check below; the count only guards against a stream
  // that stalled (the fake's own skipped slots, printed above, grow with machine load).
  EXPECT_GE(double(c.frames.size()), 0.9 * secs * 30.0);
  EXPECT_LE(double(c.frames.size()), secs * 30.0 + 3);
  EXPECT_EQ(ok, c.frames.size());
  EXPECT_EQ(bad_ramp, 0u);
  EXPECT_EQ(gaps, 0u);
  EXPECT_EQ(st.counters.missing_frames, 0u);
  EXPECT_EQ(st.counters.failed, 0u);
  EXPECT_EQ(st.counters.underruns, 0u);
  EXPECT_EQ(st.counters.pool_drops, 0u);
  EXPECT_EQ(st.counters.disconnects, 0u);
  EXPECT_TRUE(st.fit.ready);
  EXPECT_TRUE(c.events.empty());
}

TEST_F(FakeGvProcess, PacketLossIsCountedAndNeverDeliveredAsGood) {
  FakeGvCameraProcess fake(50);  // 50 per thousand = 5 % of GVSP packets dropped
  ASSERT_TRUE(fake.start());
  // 640x480 is ~220 packets a frame: almost none survive 5 % loss when the peer does not
  // resend. 128x64 is 6 data packets: most frames complete, so good and marked frames
  // interleave and the check that no damaged frame passes as good has teeth.
  for (const char* roi : {"[0, 0, 640, 480]", "[0, 0, 128, 64]"}) {
    const toml::table t = toml::parse(std::string("address = \"127.0.0.1\"\nfps = 30.0\nroi = ") + roi);
    auto cam = make_camera("aravis", t);
    Collector c;
    cam->start(c.sink(), c.event_sink());
    std::this_thread::sleep_for(5s);
    cam->stop();
    const CameraStatus st = cam->status();
    size_t ok = 0, bad = 0, marked = 0, marked_with_image = 0;
    for (const Record& r : c.frames) {
      ok += r.status == FrameStatus::kOk;
      bad += r.status == FrameStatus::kOk && !r.ramp_ok;
      marked += r.status != FrameStatus::kOk;
      marked_with_image += r.status != FrameStatus::kOk && r.has_image;
    }
    std::printf("[ measure  ] 5%% loss, roi %s, 5 s: delivered %zu, ok %zu, marked %zu, missing "
                "frames %llu, missing packets %llu, resend requests %llu, resent packets %llu, "
                "failed %llu\n",
                roi, c.frames.size(), ok, marked, (unsigned long long)st.counters.missing_frames,
                (unsigned long long)st.counters.missing_packets,
                (unsigned long long)st.counters.resend_requests,
                (unsigned long long)st.counters.resent_packets,
                (unsigned long long)st.counters.failed);
    EXPECT_GT(st.counters.resend_requests + st.counters.missing_packets, 0u) << "loss not visible";
    EXPECT_GT(marked, 0u);
    EXPECT_EQ(bad, 0u) << "a damaged frame was delivered as good";
    EXPECT_EQ(marked, st.counters.incomplete);
    EXPECT_EQ(marked_with_image, 0u);
    EXPECT_GT(c.frames.size() + st.counters.missing_frames, 130u);
    if (std::string(roi) == "[0, 0, 128, 64]") {
      EXPECT_GT(ok, 50u);
    }
  }
}

TEST_F(FakeGvProcess, KillAndRestartIsReportedAndRecovered) {
  auto fake = std::make_unique<FakeGvCameraProcess>();
  ASSERT_TRUE(fake->start());
  auto cam = open_fake("reconnect_interval_ms = 200\n");
  Collector c;
  c.check_ramp = false;
  cam->start(c.sink(), c.event_sink());
  std::this_thread::sleep_for(2s);
  ASSERT_GT(c.count(), 50u);

  const int64_t t_kill = monotonic_now_ns();
  fake->kill();
  const int64_t t_lost = c.wait_event(EventKind::kLost, 3000ms);
  ASSERT_GT(t_lost, 0) << "loss never reported";
  EXPECT_EQ(cam->status().state, LinkState::kLost);
  std::this_thread::sleep_for(2500ms);  // the camera stays away for a while

  fake = std::make_unique<FakeGvCameraProcess>();
  ASSERT_TRUE(fake->start());
  const int64_t t_back = monotonic_now_ns();
  const int64_t t_resumed = c.wait_ok_frame_after(t_back, 10000ms);
  ASSERT_GT(t_resumed, 0) << "streaming never resumed";
  const int64_t t_reconnected = c.wait_event(EventKind::kReconnected, 100ms);
  std::this_thread::sleep_for(1s);
  const size_t before_stop = c.count();
  cam->stop();
  const CameraStatus st = cam->status();
  std::printf("[ measure  ] loss reported %.0f ms after the kill; first frame %.0f ms after the "
              "camera returned (reconnected event at %.0f ms); %zu frames in total\n",
              (t_lost - t_kill) * 1e-6, (t_resumed - t_back) * 1e-6,
              (t_reconnected - t_back) * 1e-6, before_stop);
  EXPECT_LT(t_lost - t_kill, 1'000'000'000);
  EXPECT_LT(t_resumed - t_back, 5'000'000'000);
  EXPECT_EQ(st.counters.disconnects, 1u);
  EXPECT_EQ(st.counters.reconnects, 1u);
  EXPECT_NE(st.last_error.find("camera lost"), std::string::npos) << st.last_error;
}

TEST_F(FakeGvProcess, RefusesSettingsTheDeviceCannotDo) {
  FakeGvCameraProcess fake;
  ASSERT_TRUE(fake.start());
  const auto message = [](const std::string& extra) {
    try {
      const toml::table t = toml::parse("address = \"127.0.0.1\"\n" + extra);
      make_camera("aravis", t);
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  EXPECT_EQ(message("roi = [0, 0, 4096, 4096]").rfind("camera.aravis.roi = [0, 0, 4096, 4096]: expected width", 0), 0u)
      << message("roi = [0, 0, 4096, 4096]");
  EXPECT_EQ(message("exposure_us = 5.0").rfind("camera.aravis.exposure_us = 5", 0), 0u)
      << message("exposure_us = 5.0");
  EXPECT_NE(message("exposure_us = 5.0").find("expected the device range 10"), std::string::npos);
  EXPECT_EQ(message("gain_db = 20.0").rfind("camera.aravis.gain_db = 20", 0), 0u);
}

TEST(AravisOpen, MissingCameraIsAClearError) {
  if (testing::gvcp_port_bound()) GTEST_SKIP() << "a GVCP peer listens on 127.0.0.1:3956";
  const toml::table t = toml::parse("address = \"127.0.0.1\"\n");
  try {
    make_camera("aravis", t);
    FAIL() << "opened a camera that is not there";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("camera.aravis.address = \"127.0.0.1\": cannot open"),
              std::string::npos)
        << e.what();
  }
}

// --- In-process peer: ArvGvFakeCamera with our own fill pattern (a Bayer mosaic) ---

struct Quadrants {
  int width, height;
};
// Quadrant colours (R, G, B): top-left, top-right, bottom-left, bottom-right.
constexpr uint8_t kColours[4][3] = {{200, 40, 30}, {30, 180, 60}, {20, 50, 220}, {120, 120, 120}};

void fill_bayer_rg(ArvBuffer* buffer, void* data, guint32, guint32, ArvPixelFormat format) {
  const auto* q = static_cast<const Quadrants*>(data);
  size_t size = 0;
  auto* px = static_cast<uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, &size)));
  // The fake allocates the payload (width x height for 8-bit formats) but reports no
  // received size yet while filling, so the image geometry is checked instead.
  if (format != ARV_PIXEL_FORMAT_BAYER_RG_8 || px == nullptr ||
      arv_buffer_get_image_width(buffer) != q->width || arv_buffer_get_image_height(buffer) != q->height)
    return;
  for (int y = 0; y < q->height; ++y)
    for (int x = 0; x < q->width; ++x) {
      const int quad = (y >= q->height / 2 ? 2 : 0) + (x >= q->width / 2 ? 1 : 0);
      // RG mosaic: R at (even, even), B at (odd, odd), G elsewhere.
      const int ch = (y % 2 == 0) ? (x % 2 == 0 ? 0 : 1) : (x % 2 == 0 ? 1 : 2);
      px[size_t(y) * size_t(q->width) + size_t(x)] = kColours[quad][ch];
    }
}

TEST(FakeGvInProcess, BayerMosaicArrivesDemosaicedOrAsGreenPlane) {
  if (testing::gvcp_port_bound()) GTEST_SKIP() << "a GVCP peer listens on 127.0.0.1:3956";
  ArvGvFakeCamera* fake = arv_gv_fake_camera_new("127.0.0.1", "GVTEST");
  ASSERT_NE(fake, nullptr);
  ASSERT_TRUE(arv_gv_fake_camera_is_running(fake));
  static Quadrants q{640, 480};
  arv_fake_camera_set_fill_pattern(arv_gv_fake_camera_get_fake_camera(fake), fill_bayer_rg, &q);

  for (const char* output : {"rgb", "green"}) {
    auto cam = open_fake(std::string("pixel_format = \"BayerRG8\"\noutput = \"") + output + "\"\n");
    std::mutex mu;
    std::vector<cv::Mat> got;
    std::atomic<int> n{0};
    cam->start([&](FrameHandle h) {
      if (h->status == FrameStatus::kOk) {
        std::lock_guard l(mu);
        if (got.size() < 5) got.push_back(h->image.clone());
      }
      ++n;
    });
    std::this_thread::sleep_for(1500ms);
    cam->stop();
    ASSERT_GE(got.size(), 5u) << output;
    for (const cv::Mat& m : got) {
      const bool rgb = std::string(output) == "rgb";
      ASSERT_EQ(m.cols, rgb ? 640 : 320);
      ASSERT_EQ(m.rows, rgb ? 480 : 240);
      for (int quad = 0; quad < 4; ++quad) {
        // Centre of the quadrant, away from the colour edges.
        const int x = (quad % 2 == 0 ? 1 : 3) * m.cols / 4, y = (quad < 2 ? 1 : 3) * m.rows / 4;
        if (rgb) {
          const cv::Vec3b v = m.at<cv::Vec3b>(y, x);
          for (int ch = 0; ch < 3; ++ch) EXPECT_NEAR(v[ch], kColours[quad][ch], 2) << quad << ch;
        } else {
          EXPECT_EQ(m.at<uint8_t>(y, x), kColours[quad][1]) << quad;
        }
      }
    }
    std::printf("[ measure  ] in-process fake, BayerRG8 -> %s: %d frames in 1.5 s\n", output, n.load());
  }
  g_object_unref(fake);
}


// Timestamp truth for the mapping test: the fake's own stamp is taken before it spends
// 1-3 ms (load dependent) computing the test image, so this fill pattern draws the
// same ramp and then restamps the buffer with CLOCK_MONOTONIC just before it is sent.
void fill_ramp_then_stamp(ArvBuffer* buffer, void*, guint32, guint32, ArvPixelFormat format) {
  size_t size = 0;
  auto* px = static_cast<uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, &size)));
  const int w = arv_buffer_get_image_width(buffer), h = arv_buffer_get_image_height(buffer);
  if (format != ARV_PIXEL_FORMAT_MONO_8 || px == nullptr || w <= 0 || h <= 0) return;
  const int k = int(arv_buffer_get_frame_id(buffer) % 255);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) px[size_t(y) * size_t(w) + size_t(x)] = uint8_t((x + y + k) % 255);
  arv_buffer_set_timestamp(buffer, guint64(monotonic_now_ns()));
}

TEST(FakeGvInProcess, InjectedHostJitterIsTakenOutOfMappedTimes) {
  if (testing::gvcp_port_bound()) GTEST_SKIP() << "a GVCP peer listens on 127.0.0.1:3956";
  ArvGvFakeCamera* fake = arv_gv_fake_camera_new("127.0.0.1", "GVTEST");
  ASSERT_NE(fake, nullptr);
  arv_fake_camera_set_fill_pattern(arv_gv_fake_camera_get_fake_camera(fake), fill_ramp_then_stamp, nullptr);

  auto cam = open_fake("roi = [0, 0, 320, 240]\n");
  Collector c;
  auto rng = std::make_shared<std::mt19937>(7);
  c.extra = [rng](const Frame& f) {
    // Host scheduling jitter in the delivery path (the sink runs on the driver thread):
    // 0-3 ms on every frame, 15 ms on every 7th, 60 ms (two periods: frames queue up
    // inside Aravis meanwhile) on every 50th.
    std::uniform_int_distribution<int> us(0, 3000);
    int d = us(*rng);
    if (f.frame_id % 7 == 0) d = 15000;
    if (f.frame_id % 50 == 0) d = 60000;
    std::this_thread::sleep_for(std::chrono::microseconds(d));
  };
  cam->start(c.sink(), c.event_sink());
  std::this_thread::sleep_for(20s);
  cam->stop();
  const CameraStatus st = cam->status();
  g_object_unref(fake);

  std::vector<double> e, hs;  // mapped - truth, host stamp - truth [ms]
  size_t bad_ramp = 0;
  for (const Record& r : c.frames) {
    bad_ramp += r.status == FrameStatus::kOk && !r.ramp_ok;
    if (r.status != FrameStatus::kOk || r.host_ns - c.frames.front().host_ns < 4'000'000'000)
      continue;  // warm-up: the slope is estimated from 6 envelope points (3 s)
    const int64_t mapped = r.mid_ns - 5'000'000;  // exposure_start latch: mid = t + 5 ms
    e.push_back(double(mapped - r.device_ns) * 1e-6);
    hs.push_back(double(r.host_ns - r.device_ns) * 1e-6);
  }
  ASSERT_GT(e.size(), 400u);
  std::vector<double> sorted = e;
  std::sort(sorted.begin(), sorted.end());
  std::sort(hs.begin(), hs.end());
  const double med = sorted[sorted.size() / 2];
  double worst = 0;
  for (double v : e) worst = std::max(worst, std::abs(v - med));
  const double mapped_spread = sorted.back() - sorted.front(), host_spread = hs.back() - hs.front();
  std::printf("[ measure  ] in-process fake, injected jitter, %zu frames: mapped - truth "
              "%.3f..%.3f ms (median %.3f ms = transfer latency, max deviation %.3f ms); raw host "
              "stamp - truth %.3f..%.3f ms; fit drift %.2f ppm, residual %lld ns, jitter p50 %lld us\n",
              e.size(), sorted.front(), sorted.back(), med, worst, hs.front(), hs.back(),
              st.fit.drift_ppm, (long long)st.fit.residual_ns, (long long)st.fit.jitter_p50_ns / 1000);
  // What this test proves is the wiring: device stamps reach the mapper, the mapped time
  // lands in Frame::mid_ns, and the injected host jitter is taken out. How close the mapped
  // times come to the truth depends on how loaded this machine is (the fake camera runs in
  // this process and its own send latency is part of the "truth" error); that accuracy is
  // asserted on synthetic stamps in test_timestamp_mapper.cpp and measured here, not
  // asserted: a 2-core CI box under ctest -j once moved the envelope by 1.7 ms.
  EXPECT_EQ(bad_ramp, 0u);
  EXPECT_TRUE(st.fit.ready);
  EXPECT_GT(host_spread, 20.0) << "the injected jitter did not reach the host stamps";
  EXPECT_LT(mapped_spread, host_spread / 5) << "the mapper did not remove the injected jitter";
  // The slope is bounded to +-200 ppm, so over the 10 s fit window the line can sit at
  // most ~1 ms off the envelope; more than that below the device stamp is a wiring error.
  EXPECT_GE(sorted.front(), -1.0) << "mapped before the device stamped the frame";
}

}  // namespace
}  // namespace nf::camera
