#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "estimator/registration.h"

namespace nf {
namespace {

// A finger on a dark background: a band of width w ending in a semicircular tip, pointing
// along `axis_deg` (CCW from image right), with a texture in finger coordinates so that
// a misregistration shows: a gradient along the finger, and a bright spot right of the
// axis near the tip. Rendered at 4× and area-averaged, like optics would.
cv::Mat finger(cv::Size size, double tip_x, double tip_y, double axis_deg, double width, int depth = CV_8U) {
  const int ss = 4;
  cv::Mat big(size.height * ss, size.width * ss, CV_32FC3);
  const double a = axis_deg * std::numbers::pi / 180;
  const double dx = std::cos(a), dy = -std::sin(a);  // along the finger, image coords
  const double vx = -dy, vy = dx;                     // across, toward +fx
  const double r = width / 2;
  for (int y = 0; y < big.rows; ++y) {
    for (int x = 0; x < big.cols; ++x) {
      const double px = (x + 0.5) / ss - 0.5 - tip_x, py = (y + 0.5) / ss - 0.5 - tip_y;
      const double s = -(px * dx + py * dy);  // distance from the tip toward the base
      const double t = px * vx + py * vy;
      const bool inside = (s >= r) ? std::abs(t) <= r : (t * t + (r - s) * (r - s) <= r * r && s >= 0);
      float g = 15;
      if (inside) {
        g = float(90 + 60 * std::min(1.0, s / (3 * r)));
        if (std::hypot(t - 0.45 * r, s - 0.6 * r) < 0.18 * r) g += 60;
      }
      big.at<cv::Vec3f>(y, x) = cv::Vec3f(g * 1.2f, g, g * 0.8f);
    }
  }
  cv::Mat small, out;
  cv::resize(big, small, size, 0, 0, cv::INTER_AREA);
  small.convertTo(out, depth, depth == CV_16U ? 257.0 : 1.0);
  return out;
}

RegistrationSettings settings() {
  RegistrationSettings s;
  s.rows = 20, s.cols = 20;
  return s;
}

TEST(Registration, UprightFingerIsFoundWithItsAxisAndWidth) {
  Registrar r(settings());
  Eigen::VectorXd out(400);
  const Registration res = r.run(finger({320, 240}, 160, 30, 90, 140), out);
  ASSERT_TRUE(res.ok) << res.failure;
  EXPECT_NEAR(res.axis_deg, 90.0, 0.5);
  EXPECT_NEAR(res.width_px, 140.0, 3.0);
  // The crop starts at the tip (y = 30) and spans the finger's width (x = 90..230).
  EXPECT_NEAR(res.crop_corners[0].y, 30, 1.5);
  EXPECT_NEAR(res.crop_corners[0].x, 90, 2.0);
  EXPECT_NEAR(res.crop_corners[1].x, 230, 2.0);
}

TEST(Registration, PoseShiftsAndRotationsRegisterToTheSameImage) {
  Registrar r(settings());
  Eigen::VectorXd ref(400), out(400);
  ASSERT_TRUE(r.run(finger({320, 240}, 160, 40, 90, 130), ref).ok);
  struct Pose { double x, y, deg; };
  for (const Pose p : {Pose{150, 50, 84}, Pose{172, 36, 97}, Pose{140, 45, 80}, Pose{180, 30, 100}}) {
    const Registration res = r.run(finger({320, 240}, p.x, p.y, p.deg, 130), out);
    ASSERT_TRUE(res.ok) << res.failure;
    EXPECT_NEAR(res.axis_deg, p.deg, 0.7);
    // Registered images agree to a few grey levels everywhere (0..1 scale).
    EXPECT_LT((out - ref).cwiseAbs().maxCoeff(), 0.06) << p.deg;
    EXPECT_LT((out - ref).cwiseAbs().mean(), 0.01) << p.deg;
  }
}

TEST(Registration, OutputIsTipFirstAndLeftToRight) {
  Registrar r(settings());
  Eigen::VectorXd out(400);
  ASSERT_TRUE(r.run(finger({320, 240}, 160, 30, 90, 140), out).ok);
  // The gradient brightens toward the base: the last row is brighter than the first
  // interior row. The spot sits right of the axis near the tip: columns 13..17, rows 2..8.
  const auto at = [&](int row, int col) { return out(row * 20 + col); };
  EXPECT_GT(at(19, 10), at(3, 10));
  EXPECT_GT(at(4, 15), at(4, 5) + 0.1);
}

TEST(Registration, SixteenBitAndGrayGiveTheSameResult) {
  Registrar r(settings());
  Eigen::VectorXd a(400), b(400), c(400);
  const cv::Mat img8 = finger({320, 240}, 160, 30, 95, 140);
  ASSERT_TRUE(r.run(img8, a).ok);
  ASSERT_TRUE(r.run(finger({320, 240}, 160, 30, 95, 140, CV_16U), b).ok);
  cv::Mat g;
  cv::extractChannel(img8, g, 1);
  ASSERT_TRUE(r.run(g, c).ok);
  EXPECT_LT((a - b).cwiseAbs().maxCoeff(), 0.01);
  EXPECT_LT((a - c).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(Registration, NoFingerAndFingerOutOfViewAreFailuresNotGuesses) {
  Registrar r(settings());
  Eigen::VectorXd out(400);
  cv::Mat dark(240, 320, CV_8UC3, cv::Scalar(15, 15, 15));
  Registration res = r.run(dark, out);
  EXPECT_FALSE(res.ok);
  EXPECT_NE(res.failure.find("no finger"), std::string::npos) << res.failure;
  // The tip is cut off by the image's top edge.
  res = r.run(finger({320, 240}, 160, -20, 90, 140), out);
  EXPECT_FALSE(res.ok);
  EXPECT_NE(res.failure.find("not fully in view"), std::string::npos) << res.failure;
}

TEST(Registration, SettingsAreValidated) {
  RegistrationSettings s;
  s.rows = 1;
  EXPECT_THROW(s.validate(), Error);
  s = RegistrationSettings{};
  s.channel = 3;
  EXPECT_THROW(Registrar{s}, Error);
  s = RegistrationSettings{};
  s.crop_aspect = 0;
  try {
    s.validate();
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("registration.crop_aspect"), std::string::npos);
  }
}

}  // namespace
}  // namespace nf
