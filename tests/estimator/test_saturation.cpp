#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "common/error.h"
#include "estimator/saturation.h"

namespace nf {
namespace {

// A sigmoid response (001 eq. 3) sampled on a force sweep.
struct Sweep {
  std::vector<double> f, p;
};
Sweep sigmoid_sweep(double x0, double c, double noise, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0, noise);
  Sweep s;
  for (int i = 0; i <= 400; ++i) {
    const double f = 10.0 * i / 400;
    s.f.push_back(f);
    s.p.push_back(0.3 + 0.4 / (1 + std::exp(-c * (f - x0))) + n(rng));
  }
  return s;
}

TEST(Saturation, FindsTheTransducingRangeOfASigmoid) {
  const Sweep s = sigmoid_sweep(5.0, 1.5, 0.0, 1);
  const SaturationRange r = detect_saturation(s.f, s.p, 0.2);
  // The 4th-order fit is symmetric about the centre here; the 20% limits of the true
  // sigmoid's gradient sit at x0 ± 2.33 / c·... — check they bracket x0 symmetrically
  // and fall inside the sweep.
  EXPECT_TRUE(r.lower_found);
  EXPECT_TRUE(r.upper_found);
  EXPECT_NEAR(0.5 * (r.f_lo + r.f_hi), 5.0, 0.1);
  EXPECT_GT(r.f_lo, 0.5);
  EXPECT_LT(r.f_hi, 9.5);
  EXPECT_LT(r.p_lo, r.p_hi);  // a rising response
}

TEST(Saturation, NoLimitFoundFallsBackToTheExtremeIntensity) {
  // A straight line: the gradient never falls, so neither limit exists.
  std::vector<double> f, p;
  for (int i = 0; i < 50; ++i) f.push_back(i * 0.2), p.push_back(0.1 + 0.05 * i * 0.2);
  const SaturationRange r = detect_saturation(f, p, 0.2);
  EXPECT_FALSE(r.lower_found);
  EXPECT_FALSE(r.upper_found);
  EXPECT_DOUBLE_EQ(r.p_lo, p.front());
  EXPECT_DOUBLE_EQ(r.p_hi, p.back());
  EXPECT_DOUBLE_EQ(r.f_lo, 0.0);
  EXPECT_NEAR(r.f_hi, 9.8, 1e-12);
}

TEST(Saturation, FallingResponseKeepsItsOrientation) {
  Sweep s = sigmoid_sweep(2.0, 3.0, 0.0, 1);
  for (double& v : s.p) v = 1.0 - v;  // reddening: intensity falls with force
  const SaturationRange r = detect_saturation(s.f, s.p, 0.2);
  EXPECT_TRUE(r.upper_found);
  EXPECT_GT(r.p_lo, r.p_hi);
}

TEST(Saturation, LiteralSelectsByIntensityForceRangeByForce) {
  const Sweep s = sigmoid_sweep(5.0, 1.5, 0.01, 7);
  const SaturationRange r = detect_saturation(s.f, s.p, 0.2);
  std::vector<uint8_t> keep;
  const int n_force = select_samples(SaturationMethod::force_range, r, s.f, s.p, keep);
  for (size_t i = 0; i < s.f.size(); ++i) {
    EXPECT_EQ(keep[i] != 0, s.f[i] >= r.f_lo && s.f[i] <= r.f_hi) << i;
  }
  const int n_lit = select_samples(SaturationMethod::literal, r, s.f, s.p, keep);
  for (size_t i = 0; i < s.f.size(); ++i) {
    EXPECT_EQ(keep[i] != 0, s.p[i] >= std::min(r.p_lo, r.p_hi) && s.p[i] <= std::max(r.p_lo, r.p_hi)) << i;
  }
  EXPECT_GT(n_force, 30);
  EXPECT_GT(n_lit, 30);
  EXPECT_LT(n_force, int(s.f.size()));
  EXPECT_EQ(select_samples(SaturationMethod::none, r, s.f, s.p, keep), int(s.f.size()));
}

TEST(Saturation, LiteralSelectionBiasesTheSlopeForceRangeDoesNot) {
  // The reason for force_range (estimator/saturation.h): on a linear response with
  // noise, selecting samples by intensity truncates the noise and flattens the slope.
  std::mt19937_64 rng(11);
  std::normal_distribution<double> n(0, 0.05);
  std::vector<double> f, p;
  for (int i = 0; i < 4000; ++i) {
    const double x = 10.0 * (i % 400) / 400;
    f.push_back(x);
    p.push_back(0.2 + 0.05 * x + n(rng));
  }
  SaturationRange r;
  r.f_lo = 2, r.f_hi = 8, r.p_lo = 0.2 + 0.05 * 2, r.p_hi = 0.2 + 0.05 * 8;
  auto slope = [&](SaturationMethod m) {
    std::vector<uint8_t> keep;
    select_samples(m, r, f, p, keep);
    double sx = 0, sy = 0, sxx = 0, sxy = 0, k = 0;
    for (size_t i = 0; i < f.size(); ++i) {
      if (!keep[i]) continue;
      sx += f[i], sy += p[i], sxx += f[i] * f[i], sxy += f[i] * p[i], ++k;
    }
    return (k * sxy - sx * sy) / (k * sxx - sx * sx);
  };
  EXPECT_NEAR(slope(SaturationMethod::force_range), 0.05, 0.002);
  EXPECT_LT(slope(SaturationMethod::literal), 0.045);
}

TEST(Saturation, RejectsTooFewSamples) {
  std::vector<double> f{1, 2, 3}, p{1, 2, 3};
  EXPECT_THROW(detect_saturation(f, p), Error);
  EXPECT_THROW(parse_saturation_method("sigmoid"), Error);
  EXPECT_EQ(parse_saturation_method("002"), SaturationMethod::literal);
}

}  // namespace
}  // namespace nf
