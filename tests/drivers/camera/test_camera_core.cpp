// The camera interface pieces that need no device: frame pool, settings validation,
// the factory, the sim backend on a ManualClock, and V4L2 open errors.
#include <gtest/gtest.h>

#include <atomic>
#include <thread>

#include "drivers/camera/aravis_camera.h"
#include "drivers/camera/camera.h"
#include "drivers/camera/sim_camera.h"
#include "drivers/camera/v4l2_camera.h"
#include "common/error.h"

namespace nf::camera {
namespace {

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(FramePool, HandsOutEachBufferOnceAndTakesItBack) {
  auto pool = FramePool::create(2, 64 * 48 * 3);
  FrameHandle a = pool->acquire();
  FrameHandle b = pool->acquire();
  ASSERT_TRUE(a && b);
  EXPECT_NE(a.get(), b.get());
  EXPECT_FALSE(pool->acquire());  // empty: no wait, no allocation
  EXPECT_EQ(pool->free_count(), 0u);
  a.reset();
  EXPECT_EQ(pool->free_count(), 1u);
  FrameHandle c = std::move(b);
  EXPECT_FALSE(b);
  EXPECT_TRUE(c);
  c = FrameHandle();
  EXPECT_EQ(pool->free_count(), 2u);
}

TEST(FramePool, ShapePointsIntoTheBufferAndRefusesOversize) {
  auto pool = FramePool::create(1, 64 * 48 * 3);
  FrameHandle h = pool->acquire();
  ASSERT_TRUE(h.shape(64, 48, PixelFormat::kRgb8));
  EXPECT_EQ(h->image.type(), CV_8UC3);
  EXPECT_EQ(h->width, 64);
  const uint8_t* p = h->image.data;
  h->image.setTo(cv::Scalar(1, 2, 3));
  EXPECT_EQ(h->image.data, p);
  EXPECT_FALSE(h.shape(65, 48, PixelFormat::kRgb8));
  EXPECT_TRUE(h->image.empty());
  h.reset();
  // A reacquired buffer starts from a clean Frame.
  FrameHandle again = pool->acquire();
  EXPECT_EQ(again->width, 0);
  EXPECT_TRUE(again->image.empty());
}

TEST(FramePool, HandlesOutliveThePoolOwnerAndReleaseFromAnyThread) {
  FrameHandle h;
  {
    auto pool = FramePool::create(1, 16);
    h = pool->acquire();
  }  // the owner's reference is gone; the handle keeps the pool alive
  ASSERT_TRUE(h);
  std::thread([h = std::move(h)]() mutable { h.reset(); }).join();
  EXPECT_THROW(FramePool::create(0, 16), Error);
}

TEST(CameraFactory, ListsBackendsAndRefusesUnknownOnes) {
  const auto names = camera_backends();
  for (const char* n : {"aravis", "sim", "v4l2"})
    EXPECT_NE(std::find(names.begin(), names.end(), n), names.end()) << n;
  EXPECT_EQ(error_of([] { make_camera("gige", toml::table{}); }).rfind("camera.backend = \"gige\": expected one of ", 0), 0u);
  EXPECT_EQ(error_of([] { make_camera_from_config(toml::table{}); }),
            "camera.backend: expected a backend name (one of the [camera.<name>] tables)");
}

TEST(CameraSettings, AravisValuesAreValidatedWithKeyValueAndExpectation) {
  const auto err = [](const std::string& s) {
    return error_of([&] { parse_aravis_settings(toml::parse(s)); });
  };
  const std::string a = "address = \"127.0.0.1\"\n";
  EXPECT_EQ(err(a + "fps = 0"), "camera.aravis.fps = 0: expected 1..500 1/s");
  EXPECT_EQ(err(a + "fps = \"fast\""), "camera.aravis.fps = \"fast\": expected a number 1..500 1/s");
  EXPECT_EQ(err(a + "exposure_us = 0.5"), "camera.aravis.exposure_us = 0.5: expected 1..1000000 us");
  EXPECT_EQ(err(a + "pixel_format = \"YUV422\""),
            "camera.aravis.pixel_format = \"YUV422\": expected one of \"Mono8\", \"Mono16\", \"RGB8\", "
            "\"BayerRG8\", \"BayerGR8\", \"BayerGB8\", \"BayerBG8\"");
  EXPECT_EQ(err(a + "output = \"rgb\""),
            "camera.aravis.output = \"rgb\": expected \"native\" or \"green\" for a Mono8 camera");
  EXPECT_EQ(err(a + "roi = [0, 0, 640]"),
            "camera.aravis.roi = [0, 0, 640]: expected an array of 4 integers, each 0..16384");
  EXPECT_EQ(err(a + "packet_size = 100"), "camera.aravis.packet_size = 100: expected 0 (negotiate) or 576..16384 B");
  EXPECT_EQ(err(a + "exposre_us = 100.0").rfind("camera.aravis.exposre_us: unknown key (known: ", 0), 0u);
  EXPECT_EQ(err(""), "camera.aravis.address = (missing): expected exactly one of address (GigE IPv4) or device_id (Aravis id or serial)");
  EXPECT_EQ(err("address = \"cam.local\""), "camera.aravis.address = \"cam.local\": expected an IPv4 address");
  EXPECT_EQ(err("address = \"192.0.2.10\"").rfind("camera.aravis.interface_address = (missing): expected the IPv4 address of the local interface", 0), 0u);
  const AravisSettings s = parse_aravis_settings(toml::parse(a + "pixel_format = \"BayerGB8\"\noutput = \"green\""));
  EXPECT_EQ(s.interface_address, "127.0.0.1");
  EXPECT_EQ(s.output, "green");
  EXPECT_DOUBLE_EQ(s.fps, 30);
}

TEST(CameraSettings, SimAndV4l2Validate) {
  EXPECT_EQ(error_of([] { parse_sim_settings(toml::parse("fps = 600.0")); }), "camera.sim.fps = 600.0: expected 1..500 1/s");
  EXPECT_EQ(error_of([] { parse_sim_settings(toml::parse("exposure_us = 50000.0")); }),
            "camera.sim.exposure_us = 50000.0: expected at most one frame period (33333.333333 us)");
  EXPECT_EQ(error_of([] { parse_v4l2_settings(toml::parse("formats = [\"H264\"]")); }),
            "camera.v4l2.formats = [\"H264\"]: expected a non-empty array of \"RGB3\", \"YUYV\", \"MJPG\"");
  const V4l2Settings v = parse_v4l2_settings(toml::parse("exposure_us = 8000.0\ngain = 3\nformats = [\"MJPG\"]"));
  EXPECT_EQ(v.formats, std::vector<std::string>{"MJPG"});
  EXPECT_DOUBLE_EQ(*v.controls.exposure_us, 8000);
  EXPECT_EQ(*v.controls.gain, 3);
}

TEST(V4l2Open, MissingDeviceNamesDeviceAndErrno) {
  const toml::table t = toml::parse("device = \"/dev/video97\"");
  EXPECT_EQ(error_of([&] { make_camera("v4l2", t); }),
            "camera.v4l2.device = \"/dev/video97\": cannot open: No such file or directory");
}

TEST(V4l2Open, NonV4l2DeviceIsRefused) {
  const toml::table t = toml::parse("device = \"/dev/null\"");
  EXPECT_EQ(error_of([&] { make_camera("v4l2", t); }),
            "camera.v4l2.device = \"/dev/null\": not a V4L2 device (VIDIOC_QUERYCAP: Inappropriate ioctl for device)");
}

TEST(SimCamera, DeliversExactTimesOnAManualClockWithTheRenderer) {
  ManualClock clock(1'000'000'000);
  std::atomic<int> rendered{0};
  CameraDeps deps;
  deps.clock = &clock;
  deps.renderer = [&](int64_t t_ns, cv::Mat& img) {
    ++rendered;
    img.setTo(cv::Scalar(double((t_ns / 1'000'000) % 251), 7, 9));
  };
  auto cam = make_camera("sim", toml::parse("fps = 30.0\nwidth = 64\nheight = 48"), deps);
  std::mutex mu;
  std::vector<Frame> got;
  std::atomic<bool> done{false};
  cam->start([&](FrameHandle h) {
    std::lock_guard l(mu);
    if (got.size() < 90) {
      Frame f = *h;
      f.image = h->image.clone();
      got.push_back(f);
    } else {
      done = true;
    }
  });
  while (!done) std::this_thread::yield();
  cam->stop();
  ASSERT_EQ(got.size(), 90u);
  for (size_t i = 0; i < got.size(); ++i) {
    const int64_t t = 1'000'000'000 + int64_t(std::llround(double(i) * 1e9 / 30));
    ASSERT_EQ(got[i].frame_id, i);
    ASSERT_EQ(got[i].seq, i);
    ASSERT_EQ(got[i].mid_exposure_t_ns, t);
    ASSERT_EQ(got[i].device_t_ns, t);
    ASSERT_EQ(got[i].status, FrameStatus::kOk);
    ASSERT_EQ(got[i].format, PixelFormat::kRgb8);
    ASSERT_EQ(got[i].image.at<cv::Vec3b>(5, 5), cv::Vec3b(uchar((t / 1'000'000) % 251), 7, 9));
  }
  EXPECT_GE(rendered.load(), 90);
  EXPECT_EQ(cam->status().state, LinkState::kStopped);
  EXPECT_THROW(cam->start({}), Error);
}

TEST(SimCamera, HeldFramesCostPoolDropsNotWaits) {
  ManualClock clock(0);
  CameraDeps deps;
  deps.clock = &clock;
  auto cam = make_camera("sim", toml::parse("fps = 100.0\nwidth = 32\nheight = 32\npool_frames = 3\noutput = \"green\""), deps);
  std::mutex mu;
  std::vector<FrameHandle> held;  // a consumer that never lets go
  cam->start([&](FrameHandle h) {
    std::lock_guard l(mu);
    held.push_back(std::move(h));
  });
  while (cam->status().counters.pool_drops < 50) std::this_thread::yield();
  cam->stop();
  const CameraStatus st = cam->status();
  EXPECT_EQ(st.counters.delivered, 3u);
  EXPECT_GE(st.counters.pool_drops, 50u);
  EXPECT_EQ(held.front()->format, PixelFormat::kMono8);
  held.clear();
  // Started again after stop, frames flow again.
  std::atomic<int> n{0};
  cam->start([&](FrameHandle) { ++n; });
  while (n < 10) std::this_thread::yield();
  cam->stop();
  EXPECT_THROW(cam->start(Sink{}), Error);
}

}  // namespace
}  // namespace nf::camera
