// The effective-delay estimator (estimator/effective_delay.h) on synthetic signals whose
// delay is known: smooth forces (sums of sines, 0.2–1.5 Hz, like a grasp), a "prediction"
// that is the force shifted by a known lag plus noise, sampled at 30 fps.
#include <cmath>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "common/error.h"
#include "estimator/effective_delay.h"

namespace nf {
namespace {

double force(int axis, double t) {
  static const double f[3][3] = {{0.23, 0.61, 1.37}, {0.31, 0.83, 1.12}, {0.19, 0.47, 1.49}};
  static const double ph[3][3] = {{0.1, 1.3, 2.2}, {0.7, 2.9, 0.4}, {1.9, 0.2, 3.1}};
  double y = 0;
  for (int k = 0; k < 3; ++k) y += std::sin(2 * M_PI * f[axis][k] * t + ph[axis][k]) / (1 + k);
  return y;
}

struct Signals {
  std::vector<double> t, t_ref;
  Eigen::MatrixXd pred, ref;
};

// 20 s: the force at 500 Hz, the prediction at 30 fps (with a little frame jitter) lagging
// axis a by delay_s[a], with noise of sd `noise`.
Signals make(const double delay_s[3], double noise, uint64_t seed) {
  std::mt19937_64 g(seed);
  std::normal_distribution<double> z;
  Signals s;
  for (int i = 0; i <= 10000; ++i) s.t_ref.push_back(i * 0.002);
  s.ref.resize(Eigen::Index(s.t_ref.size()), 3);
  for (size_t i = 0; i < s.t_ref.size(); ++i) {
    for (int a = 0; a < 3; ++a) s.ref(Eigen::Index(i), a) = force(a, s.t_ref[i]);
  }
  for (int i = 0; i < 600; ++i) s.t.push_back(i / 30.0 + 0.002 * z(g) * 0.1);
  s.pred.resize(Eigen::Index(s.t.size()), 3);
  for (size_t i = 0; i < s.t.size(); ++i) {
    for (int a = 0; a < 3; ++a) s.pred(Eigen::Index(i), a) = force(a, s.t[i] - delay_s[a]) + noise * z(g);
  }
  return s;
}

TEST(EffectiveDelay, FindsAKnownDelayPerAxisAgainstThe500HzForce) {
  const double d[3] = {0.137, 0.0, 0.2215};
  const Signals s = make(d, 0.05, 1);
  const std::vector<DelayEstimate> e = effective_delay(s.t, s.pred, s.t_ref, s.ref);
  ASSERT_EQ(e.size(), 3u);
  for (int a = 0; a < 3; ++a) {
    ASSERT_TRUE(e[size_t(a)].ok) << a;
    EXPECT_NEAR(e[size_t(a)].delay_s, d[a], 0.002) << a;  // below the 33 ms frame interval
    EXPECT_GT(e[size_t(a)].corr, 0.95) << a;
    EXPECT_GT(e[size_t(a)].frames, 500);
  }
}

TEST(EffectiveDelay, APredictionAheadOfTheForceHasANegativeDelay) {
  const double d[3] = {-0.08, 0.31, 0.05};
  const Signals s = make(d, 0.02, 2);
  const std::vector<DelayEstimate> e = effective_delay(s.t, s.pred, s.t_ref, s.ref);
  for (int a = 0; a < 3; ++a) {
    ASSERT_TRUE(e[size_t(a)].ok) << a;
    EXPECT_NEAR(e[size_t(a)].delay_s, d[a], 0.002) << a;
  }
}

TEST(EffectiveDelay, WithOnlyTheFramesForceTheInterpolatedPeakStaysBelowAFrame) {
  // The reference is the force at the frames themselves (30 fps): the parabolic peak of
  // the interpolated correlation still resolves a fraction of the 33 ms interval.
  const double d[3] = {0.150, 0.0833, 0.010};
  Signals s = make(d, 0.02, 3);
  Eigen::MatrixXd at_frames(Eigen::Index(s.t.size()), 3);
  for (size_t i = 0; i < s.t.size(); ++i) {
    for (int a = 0; a < 3; ++a) at_frames(Eigen::Index(i), a) = force(a, s.t[i]);
  }
  const std::vector<DelayEstimate> e = effective_delay(s.t, s.pred, s.t, at_frames);
  for (int a = 0; a < 3; ++a) {
    ASSERT_TRUE(e[size_t(a)].ok) << a;
    EXPECT_NEAR(e[size_t(a)].delay_s, d[a], 0.010) << a;
  }
}

TEST(EffectiveDelay, NoEstimateForAPeakOutsideTheRangeOrAConstantSignal) {
  const double d[3] = {0.9, 0.0, 0.0};
  Signals s = make(d, 0.01, 4);
  s.pred.col(1).setConstant(2.0);  // a prediction that never moves
  DelaySettings narrow;
  narrow.min_s = -0.2, narrow.max_s = 0.4;
  const std::vector<DelayEstimate> e = effective_delay(s.t, s.pred, s.t_ref, s.ref, narrow);
  EXPECT_FALSE(e[0].ok);  // 0.9 s lies beyond max_s: the peak is the grid's edge
  EXPECT_FALSE(e[1].ok);
  EXPECT_TRUE(e[2].ok);
  EXPECT_NEAR(e[2].delay_s, 0.0, 0.002);
  // Too few frames inside the reference for the whole lag range.
  const std::vector<double> t_few(s.t.begin(), s.t.begin() + 40);
  const std::vector<DelayEstimate> few = effective_delay(t_few, s.pred.topRows(40), s.t_ref, s.ref);
  EXPECT_FALSE(few[0].ok);
}

TEST(EffectiveDelay, RejectsMismatchedSizesAndTimesOutOfOrder) {
  const double d[3] = {0, 0, 0};
  Signals s = make(d, 0.0, 5);
  EXPECT_THROW(effective_delay(s.t, s.pred.topRows(10), s.t_ref, s.ref), Error);
  std::swap(s.t[3], s.t[4]);
  EXPECT_THROW(effective_delay(s.t, s.pred, s.t_ref, s.ref), Error);
}

}  // namespace
}  // namespace nf
