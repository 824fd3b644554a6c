#include <gtest/gtest.h>

#include "daemon/offline/plot.h"

namespace nf::offline {
namespace {

TEST(Plot, NiceTicksUseOneTwoFiveSteps) {
  EXPECT_EQ(nice_ticks(0, 10, 5), (std::vector<double>{0, 2, 4, 6, 8, 10}));
  EXPECT_EQ(nice_ticks(-0.3, 0.3, 6), (std::vector<double>{-0.3, -0.2, -0.1, 0, 0.1, 0.2, 0.3}));
  EXPECT_TRUE(nice_ticks(1, 1).empty());
}

TEST(Plot, DrawsSeriesInTheirColour) {
  Axes ax;
  ax.series.push_back(Series{"a", {0, 1, 2}, {0, 1, 2}, {0, 0, 255}, true, 2, {}});
  const cv::Mat img = render_plots({ax}, 1, 320, 240);
  ASSERT_EQ(img.cols, 320);
  ASSERT_EQ(img.rows, 240);
  int red = 0;
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      const cv::Vec3b p = img.at<cv::Vec3b>(y, x);
      red += p[2] > 200 && p[1] < 80 && p[0] < 80;
    }
  }
  EXPECT_GT(red, 100);  // the diagonal line is there
}

}  // namespace
}  // namespace nf::offline
