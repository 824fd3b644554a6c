// V4L2 decisions on device descriptions as real webcams report them (a UVC webcam
// offering YUYV up to 640x480@30 and 1280x960 only at 7.5 fps, MJPEG to 1280x960@30).
#include <linux/videodev2.h>

#include <gtest/gtest.h>

#include "drivers/camera/v4l2_logic.h"
#include "common/error.h"

namespace nf::camera {
namespace {

V4l2SizeOffer discrete(uint32_t fourcc, uint32_t w, uint32_t h, std::vector<double> fps) {
  V4l2SizeOffer o;
  o.fourcc = fourcc;
  o.min_width = o.max_width = w;
  o.min_height = o.max_height = h;
  o.fps = std::move(fps);
  return o;
}

std::vector<V4l2SizeOffer> webcam() {
  return {discrete(V4L2_PIX_FMT_YUYV, 640, 480, {30, 15}),
          discrete(V4L2_PIX_FMT_YUYV, 1280, 960, {7.5}),
          discrete(V4L2_PIX_FMT_MJPEG, 640, 480, {30}),
          discrete(V4L2_PIX_FMT_MJPEG, 1280, 960, {30, 15})};
}

const std::vector<uint32_t> kPref{V4L2_PIX_FMT_RGB24, V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_MJPEG};

TEST(V4l2Format, FourccNames) {
  EXPECT_EQ(fourcc_name(V4L2_PIX_FMT_YUYV), "YUYV");
  EXPECT_EQ(fourcc_from_name("MJPG"), uint32_t(V4L2_PIX_FMT_MJPEG));
  EXPECT_EQ(fourcc_from_name("RGB3"), uint32_t(V4L2_PIX_FMT_RGB24));
  EXPECT_EQ(fourcc_from_name("toolong"), 0u);
}

TEST(V4l2Format, PrefersUncompressedWhenItKeepsTheRate) {
  const V4l2FormatChoice c = choose_v4l2_format(webcam(), {640, 480, 30, kPref}, "/dev/video0");
  EXPECT_EQ(c.fourcc, uint32_t(V4L2_PIX_FMT_YUYV));
  EXPECT_DOUBLE_EQ(c.fps, 30);
}

TEST(V4l2Format, FallsBackToMjpegWhenYuyvCannotDoTheRate) {
  const V4l2FormatChoice c = choose_v4l2_format(webcam(), {1280, 960, 30, kPref}, "/dev/video0");
  EXPECT_EQ(c.fourcc, uint32_t(V4L2_PIX_FMT_MJPEG));
  EXPECT_EQ(c.width, 1280);
}

TEST(V4l2Format, AcceptsNtscStyleRates) {
  // 30000/1001 = 29.97 fps is "30 fps" to a user (within 0.5 %).
  const auto offers = std::vector<V4l2SizeOffer>{discrete(V4L2_PIX_FMT_YUYV, 640, 480, {30000.0 / 1001})};
  EXPECT_NEAR(choose_v4l2_format(offers, {640, 480, 30, kPref}, "/dev/video0").fps, 29.97, 0.01);
}

TEST(V4l2Format, StepwiseSizesMustLandOnTheGrid) {
  V4l2SizeOffer o;
  o.fourcc = V4L2_PIX_FMT_YUYV;
  o.min_width = 160; o.max_width = 1280; o.step_width = 16;
  o.min_height = 120; o.max_height = 960; o.step_height = 8;
  o.min_fps = 1; o.max_fps = 60;
  EXPECT_EQ(choose_v4l2_format({o}, {640, 480, 30, kPref}, "/dev/video0").width, 640);
  EXPECT_THROW(choose_v4l2_format({o}, {650, 480, 30, kPref}, "/dev/video0"), Error);
}

TEST(V4l2Format, NoMatchNamesDeviceAndListsOffers) {
  try {
    choose_v4l2_format(webcam(), {800, 600, 30, kPref}, "/dev/video2");
    FAIL();
  } catch (const Error& e) {
    const std::string m = e.what();
    EXPECT_EQ(m.rfind("camera.v4l2.device = \"/dev/video2\": no RGB3/YUYV/MJPG mode at 800x600 and 30 fps", 0), 0u) << m;
    EXPECT_NE(m.find("YUYV 640x480@30,15"), std::string::npos) << m;
    EXPECT_NE(m.find("MJPG 1280x960@30,15"), std::string::npos) << m;
  }
  // The size is never changed silently, even when only the rate is off.
  EXPECT_THROW(choose_v4l2_format(webcam(), {1280, 960, 60, kPref}, "/dev/video0"), Error);
}

V4l2ControlInfo ctrl(uint32_t id, int32_t lo, int32_t hi, int32_t step, int32_t def,
                     std::vector<int32_t> menu = {}) {
  V4l2ControlInfo c;
  c.id = id;
  c.minimum = lo;
  c.maximum = hi;
  c.step = step;
  c.default_value = def;
  c.menu = !menu.empty();
  c.menu_items = std::move(menu);
  return c;
}

// As a typical UVC webcam reports them (exposure_auto menu offers manual=1 and
// aperture priority=3 only).
std::vector<V4l2ControlInfo> uvc_controls() {
  return {ctrl(V4L2_CID_EXPOSURE_AUTO, 0, 3, 1, 3, {1, 3}),
          ctrl(V4L2_CID_EXPOSURE_ABSOLUTE, 3, 2047, 1, 250),
          ctrl(V4L2_CID_EXPOSURE_AUTO_PRIORITY, 0, 1, 1, 0),
          ctrl(V4L2_CID_AUTO_WHITE_BALANCE, 0, 1, 1, 1),
          ctrl(V4L2_CID_WHITE_BALANCE_TEMPERATURE, 2000, 6500, 1, 4000),
          ctrl(V4L2_CID_GAIN, 0, 255, 1, 0)};
}

TEST(V4l2Controls, AutoOffFirstThenValues) {
  V4l2ControlRequest r;
  r.exposure_us = 10'000;
  r.white_balance_k = 5000;
  r.gain = 12;
  const V4l2ControlPlan p = plan_v4l2_controls(uvc_controls(), r);
  ASSERT_EQ(p.sets.size(), 6u);
  EXPECT_EQ(p.sets[0].id, uint32_t(V4L2_CID_EXPOSURE_AUTO));
  EXPECT_EQ(p.sets[0].value, V4L2_EXPOSURE_MANUAL);
  EXPECT_EQ(p.sets[1].id, uint32_t(V4L2_CID_EXPOSURE_AUTO_PRIORITY));
  EXPECT_EQ(p.sets[1].value, 0);
  EXPECT_EQ(p.sets[2].id, uint32_t(V4L2_CID_AUTO_WHITE_BALANCE));
  EXPECT_EQ(p.sets[2].value, 0);
  EXPECT_EQ(p.sets[3].id, uint32_t(V4L2_CID_EXPOSURE_ABSOLUTE));
  EXPECT_EQ(p.sets[3].value, 100);  // 100 x 100 us
  EXPECT_EQ(p.sets[4].value, 5000);
  EXPECT_EQ(p.sets[5].value, 12);
  EXPECT_DOUBLE_EQ(p.exposure_us, 10'000);
  EXPECT_TRUE(p.notes.empty());
}

TEST(V4l2Controls, SnapsToTheStepAndRefusesOutOfRange) {
  auto c = uvc_controls();
  c[1] = ctrl(V4L2_CID_EXPOSURE_ABSOLUTE, 1, 5000, 4, 100);
  V4l2ControlRequest r;
  r.exposure_us = 3'300;  // 33 units -> grid 1, 5, ..., 33
  EXPECT_EQ(plan_v4l2_controls(c, r).sets[3].value, 33);
  r.exposure_us = 3'500;  // 35 -> 37 or 33: nearest grid point 33 or 37 (tie: round half away)
  EXPECT_EQ(plan_v4l2_controls(c, r).sets[3].value, 37);
  r.exposure_us = 1e6;    // 10000 units > 5000
  try {
    plan_v4l2_controls(c, r);
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "camera.v4l2.exposure_us = 1e+06: expected the device range 100..500000 us");
  }
}

TEST(V4l2Controls, MissingControlsBecomeNotes) {
  // A webcam with only aperture-priority auto exposure and no white balance controls.
  std::vector<V4l2ControlInfo> c{ctrl(V4L2_CID_EXPOSURE_AUTO, 0, 3, 1, 3, {3})};
  V4l2ControlRequest r;
  r.exposure_us = 10'000;
  r.white_balance_k = 5000;
  const V4l2ControlPlan p = plan_v4l2_controls(c, r);
  EXPECT_TRUE(p.sets.empty());
  EXPECT_EQ(p.notes.size(), 3u);
  EXPECT_DOUBLE_EQ(p.exposure_us, 0);  // unknown
}

TEST(V4l2Controls, ShutterPriorityCountsAsFixedExposure) {
  std::vector<V4l2ControlInfo> c{ctrl(V4L2_CID_EXPOSURE_AUTO, 0, 3, 1, 3, {2, 3}),
                                 ctrl(V4L2_CID_EXPOSURE_ABSOLUTE, 1, 1000, 1, 10)};
  V4l2ControlRequest r;
  r.exposure_us = 2'000;
  const V4l2ControlPlan p = plan_v4l2_controls(c, r);
  ASSERT_EQ(p.sets.size(), 2u);
  EXPECT_EQ(p.sets[0].value, V4L2_EXPOSURE_SHUTTER_PRIORITY);
  EXPECT_EQ(p.sets[1].value, 20);
}

TEST(V4l2Stamps, StartOfExposureAndEndOfFrame) {
  const uint32_t mono = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
  // SOE: mid = t + exposure/2
  auto s = v4l2_mid_exposure(mono | V4L2_BUF_FLAG_TSTAMP_SRC_SOE, 1'000'000'000, 1'050'000'000, 10'000, 0);
  EXPECT_TRUE(s.kernel_monotonic);
  EXPECT_EQ(s.mid_exposure_ns, 1'005'000'000);
  // EOF (the default, uvcvideo): mid = t - readout - exposure/2
  s = v4l2_mid_exposure(mono | V4L2_BUF_FLAG_TSTAMP_SRC_EOF, 1'000'000'000, 1'050'000'000, 10'000, 8'000);
  EXPECT_EQ(s.mid_exposure_ns, 1'000'000'000 - 8'000'000 - 5'000'000);
  // No monotonic stamp: fall back to the dequeue time, and say so.
  s = v4l2_mid_exposure(V4L2_BUF_FLAG_TIMESTAMP_COPY, 123, 1'050'000'000, 10'000, 0);
  EXPECT_FALSE(s.kernel_monotonic);
  EXPECT_EQ(s.mid_exposure_ns, 1'045'000'000);
}

}  // namespace
}  // namespace nf::camera
