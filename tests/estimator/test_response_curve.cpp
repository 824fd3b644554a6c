#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "common/error.h"
#include "estimator/linear_model.h"
#include "estimator/response_curve.h"

namespace nf {
namespace {

// 001 eq. 3 with the parameters of the sweep.
struct Sigmoid {
  double a, b, c, x0;
  double operator()(double x) const { return a + b / (1 + std::exp(c * (x - x0))); }
};

// 1000 samples at uniform random forces in [0, 10] N with Gaussian intensity noise.
struct Sweep {
  std::vector<double> f, p;
};
Sweep sweep(const Sigmoid& h, double noise, uint64_t seed, int k = 1000) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 10);
  std::normal_distribution<double> n(0, noise);
  Sweep s;
  for (int i = 0; i < k; ++i) {
    const double f = i == 0 ? 0.0 : i == 1 ? 10.0 : u(rng);  // the sweep spans 0–10 N
    s.f.push_back(f);
    s.p.push_back(h(f) + (noise > 0 ? n(rng) : 0.0));
  }
  return s;
}

// |h'| = |b c| e / (1 + e)², e = e^{c (x − x0)}, peaks at |b c| / 4 (e = 1). It is 1/5 of
// that where e / (1 + e)² = 1/20, i.e. e² − 18 e + 1 = 0, e = 9 ± 4√5 = (2 ± √5)²:
// x = x0 ± ln(9 + 4√5) / c = x0 ± 2 ln(2 + √5) / c ≈ x0 ± 2.887 / c.
double fifth_offset(double c) { return std::log(9 + 4 * std::sqrt(5.0)) / c; }

TEST(ResponseCurve, SigmoidFitRecoversARisingResponse) {
  const Sigmoid truth{0.72, -0.35, 1.6, 4.2};  // b < 0: whitening, intensity rises
  const Sweep s = sweep(truth, 0.01, 101);
  const SigmoidFit fit = fit_sigmoid(s.f, s.p);
  ASSERT_TRUE(fit.converged);
  EXPECT_FALSE(fit.flat);
  EXPECT_NEAR(fit.a, truth.a, 0.005);
  EXPECT_NEAR(fit.b, truth.b, 0.008);
  EXPECT_NEAR(fit.c, truth.c, 0.05 * truth.c);
  EXPECT_NEAR(fit.x0, truth.x0, 0.03);
  EXPECT_NEAR(fit.rms, 0.01, 0.001);  // the noise, nothing left over
  EXPECT_GT(fit.gradient(truth.x0), 0);
}

TEST(ResponseCurve, SigmoidFitRecoversAFallingResponse) {
  const Sigmoid truth{0.30, 0.45, 2.5, 6.1};  // b > 0: reddening, intensity falls
  const Sweep s = sweep(truth, 0.01, 202);
  const SigmoidFit fit = fit_sigmoid(s.f, s.p);
  ASSERT_TRUE(fit.converged);
  EXPECT_NEAR(fit.a, truth.a, 0.005);
  EXPECT_NEAR(fit.b, truth.b, 0.008);
  EXPECT_NEAR(fit.c, truth.c, 0.05 * truth.c);
  EXPECT_NEAR(fit.x0, truth.x0, 0.03);
  EXPECT_LT(fit.gradient(truth.x0), 0);
}

TEST(ResponseCurve, SigmoidFitReportsCPositive) {
  // c < 0 is the same family: (a, b, c, x0) ≡ (a + b, −b, −c, x0).
  const Sigmoid truth{0.3, 0.4, -2.0, 5.0};
  const Sweep s = sweep(truth, 0.005, 303);
  const SigmoidFit fit = fit_sigmoid(s.f, s.p);
  ASSERT_TRUE(fit.converged);
  EXPECT_NEAR(fit.c, 2.0, 0.1);
  EXPECT_NEAR(fit.a, 0.7, 0.005);
  EXPECT_NEAR(fit.b, -0.4, 0.008);
}

TEST(ResponseCurve, SigmoidRangeIsTheAnalyticFifthGradientRange) {
  for (const Sigmoid& truth : {Sigmoid{0.72, -0.35, 1.6, 4.2}, Sigmoid{0.30, 0.45, 2.5, 6.1}}) {
    const Sweep s = sweep(truth, 0.01, 404);
    const SaturationRange r = detect_saturation(ResponseCurve::sigmoid, s.f, s.p, 0.2);
    const double lo = truth.x0 - fifth_offset(truth.c), hi = truth.x0 + fifth_offset(truth.c);
    EXPECT_TRUE(r.lower_found);
    EXPECT_TRUE(r.upper_found);
    // Fit error plus the 0.025 N grid.
    EXPECT_NEAR(r.f_lo, lo, 0.08) << truth.c;
    EXPECT_NEAR(r.f_hi, hi, 0.08) << truth.c;
    EXPECT_NEAR(r.p_lo, truth(lo), 0.01);
    EXPECT_NEAR(r.p_hi, truth(hi), 0.01);
  }
}

TEST(ResponseCurve, LwlsRangeMatchesTheSigmoidRange) {
  // On the sigmoid test's data. The LWLS slope is, inside the sweep, the sigmoid's
  // gradient convolved with the kernel, a Gaussian of σ² = K_w² / 2D: that multiplies the
  // gradient's exponential tails by e^{c²σ²/2} and lowers its peak, so the 1/5 points move
  // outward by about cσ²/2 (0.22 N at c = 1.6, 0.35 N at c = 2.5) plus a little for the
  // peak; the walk on the 0.1 N query grid adds up to one step.
  const double sigma2 = kLwlsKernelWidth * kLwlsKernelWidth / (2 * kLwlsD);
  for (const Sigmoid& truth : {Sigmoid{0.72, -0.35, 1.6, 4.2}, Sigmoid{0.30, 0.45, 2.5, 6.1}}) {
    const Sweep s = sweep(truth, 0.01, 404);
    const SaturationRange r = detect_saturation(ResponseCurve::lwls, s.f, s.p, 0.2);
    const SaturationRange rs = detect_saturation(ResponseCurve::sigmoid, s.f, s.p, 0.2);
    const double widen = 0.5 * truth.c * sigma2;
    const double lo = truth.x0 - fifth_offset(truth.c) - widen, hi = truth.x0 + fifth_offset(truth.c) + widen;
    EXPECT_TRUE(r.lower_found);
    EXPECT_TRUE(r.upper_found);
    EXPECT_NEAR(r.f_lo, lo, 0.2) << truth.c;
    EXPECT_NEAR(r.f_hi, hi, 0.2) << truth.c;
    // The same range as the sigmoid's within the smoothing and the grid.
    EXPECT_NEAR(r.f_lo, rs.f_lo, widen + 0.25) << truth.c;
    EXPECT_NEAR(r.f_hi, rs.f_hi, widen + 0.25) << truth.c;
    EXPECT_NEAR(r.p_lo, rs.p_lo, 0.04);
    EXPECT_NEAR(r.p_hi, rs.p_hi, 0.04);
  }
}

TEST(ResponseCurve, LwlsFollowsALineExactly) {
  // A local linear fit reproduces a line at every query, interior or edge.
  std::vector<double> f, p;
  for (int i = 0; i < 200; ++i) f.push_back(0.05 * i), p.push_back(0.2 + 0.03 * 0.05 * i);
  const LwlsCurve c = lwls_curve(f, p);
  ASSERT_EQ(c.f.size(), size_t(kLwlsQueries));
  EXPECT_DOUBLE_EQ(c.f.front(), 0.0);
  EXPECT_NEAR(c.f.back(), 9.95, 1e-12);
  for (size_t q = 0; q < c.f.size(); ++q) {
    EXPECT_NEAR(c.gradient[q], 0.03, 1e-9) << q;
    EXPECT_NEAR(c.value[q], 0.2 + 0.03 * c.f[q], 1e-9) << q;
  }
}

TEST(ResponseCurve, LwlsSmootherMatchesTheOneOffCurve) {
  const Sweep s = sweep(Sigmoid{0.5, 0.3, 2.0, 5.0}, 0.02, 606);
  const LwlsSmoother sm(s.f, {1.0, 2.5, 5.0, 7.5}, 0.5, 2.0);
  const LwlsCurve a = sm.apply(s.p), b = lwls_curve(s.f, s.p, {1.0, 2.5, 5.0, 7.5}, 0.5, 2.0);
  for (size_t q = 0; q < 4; ++q) {
    EXPECT_DOUBLE_EQ(a.value[q], b.value[q]);
    EXPECT_DOUBLE_EQ(a.gradient[q], b.gradient[q]);
  }
  EXPECT_THROW(LwlsSmoother(s.f, {1.0}, 0.0), Error);
  EXPECT_THROW(sm.apply(std::vector<double>(10, 0.5)), Error);
}

TEST(ResponseCurve, FlatPixelHasNoRange) {
  const std::vector<double> p(300, 0.5);
  std::vector<double> f;
  for (int i = 0; i < 300; ++i) f.push_back(10.0 * i / 299);
  const SigmoidFit fit = fit_sigmoid(f, p);
  EXPECT_TRUE(fit.flat);
  EXPECT_DOUBLE_EQ(fit.a, 0.5);
  EXPECT_EQ(fit.gradient(5.0), 0.0);
  // (poly4 is left as it was: its least-squares polynomial of a constant has gradients of
  // rounding size, whose maximum it walks from, so it can report a spurious range; fit_linear
  // gives such a pixel no weight anyway.)
  for (ResponseCurve curve : {ResponseCurve::sigmoid, ResponseCurve::lwls}) {
    const SaturationRange r = detect_saturation(curve, f, p, 0.2);
    EXPECT_FALSE(r.lower_found) << to_string(curve);
    EXPECT_FALSE(r.upper_found) << to_string(curve);
    EXPECT_DOUBLE_EQ(r.f_lo, 0.0) << to_string(curve);
    EXPECT_NEAR(r.f_hi, 10.0, 1e-12) << to_string(curve);
    EXPECT_DOUBLE_EQ(r.p_lo, 0.5) << to_string(curve);
    EXPECT_DOUBLE_EQ(r.p_hi, 0.5) << to_string(curve);
  }
}

TEST(ResponseCurve, DegenerateResponsesDoNotBreakTheFit) {
  // Pure noise, a step sharper than the sampling, and a response that has not begun to
  // saturate: whatever the sigmoid does, each gives a finite range inside the sweep.
  Sweep noise = sweep(Sigmoid{0.5, 0, 1, 5}, 0.01, 708);
  Sweep step = sweep(Sigmoid{0.5, 0.3, 1e4, 5.0}, 0.0, 709);
  Sweep tail = sweep(Sigmoid{0.3, -0.6, 0.8, 12.0}, 0.005, 710);
  for (const Sweep* s : {&noise, &step, &tail}) {
    const SigmoidFit fit = fit_sigmoid(s->f, s->p);
    EXPECT_TRUE(std::isfinite(fit.rms));
    for (ResponseCurve curve : {ResponseCurve::sigmoid, ResponseCurve::lwls}) {
      const SaturationRange r = detect_saturation(curve, s->f, s->p, 0.2);
      EXPECT_GE(r.f_lo, 0.0);
      EXPECT_LE(r.f_hi, 10.0);
      EXPECT_LE(r.f_lo, r.f_hi);
      EXPECT_TRUE(std::isfinite(r.p_lo) && std::isfinite(r.p_hi));
    }
  }
  // The tail rises to the end of the sweep: no upper limit.
  EXPECT_FALSE(detect_saturation(ResponseCurve::sigmoid, tail.f, tail.p, 0.2).upper_found);
}

TEST(ResponseCurve, Poly4IsTheExistingDetection) {
  const Sweep s = sweep(Sigmoid{0.72, -0.35, 1.6, 4.2}, 0.01, 808);
  const SaturationRange a = detect_saturation(s.f, s.p, 0.2);
  const SaturationRange b = detect_saturation(ResponseCurve::poly4, s.f, s.p, 0.2);
  const SaturationRange c = SaturationDetector(ResponseCurve::poly4, s.f, 0.2).detect(s.p);
  for (const SaturationRange& r : {b, c}) {
    EXPECT_EQ(r.f_lo, a.f_lo);
    EXPECT_EQ(r.f_hi, a.f_hi);
    EXPECT_EQ(r.p_lo, a.p_lo);
    EXPECT_EQ(r.p_hi, a.p_hi);
  }
}

TEST(ResponseCurve, FitLinearTakesTheRangesFromTheChosenCurve) {
  // 2×2 pixels of sigmoid responses along fz with a little fx, fy; each pixel's recorded
  // range is the one the chosen curve gives on its own.
  std::mt19937_64 rng(909);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> n(0, 0.005);
  const std::vector<Sigmoid> px{
      {0.72, -0.35, 1.6, 4.2}, {0.30, 0.45, 2.5, 6.1}, {0.5, -0.2, 1.0, 3.0}, {0.4, 0.3, 3.0, 5.0}};
  const int k = 400;
  Eigen::MatrixXd P(k, 4), F(k, 3);
  for (int t = 0; t < k; ++t) {
    F.row(t) << 4 * u(rng) - 2, 4 * u(rng) - 2, 10 * u(rng);
    for (int i = 0; i < 4; ++i) P(t, i) = px[size_t(i)](F(t, 2)) + 0.01 * F(t, 0) - 0.01 * F(t, 1) + n(rng);
  }
  EXPECT_EQ(FitOptions{}.curve, ResponseCurve::poly4);
  const std::vector<double> fz(F.col(2).data(), F.col(2).data() + k);
  for (ResponseCurve curve : {ResponseCurve::poly4, ResponseCurve::sigmoid, ResponseCurve::lwls}) {
    FitOptions o;
    o.curve = curve;
    const LinearModel m = fit_linear(P, F, 2, 2, o);
    for (int i = 0; i < 4; ++i) {
      const std::vector<double> p(P.col(i).data(), P.col(i).data() + k);
      const SaturationRange r = detect_saturation(curve, fz, p, o.saturation_fraction);
      EXPECT_EQ(m.ranges(i, 0), r.f_lo) << to_string(curve) << " pixel " << i;
      EXPECT_EQ(m.ranges(i, 1), r.f_hi) << to_string(curve) << " pixel " << i;
      if (curve == ResponseCurve::sigmoid) {
        // Loose: fx, fy act as 0.017 noise on 400 samples, and pixel 2's lower asymptote
        // lies before the sweep (its 1/5 point is at 0.11 N), so its c is less certain.
        EXPECT_NEAR(r.f_lo, px[size_t(i)].x0 - fifth_offset(px[size_t(i)].c), 0.3) << i;
        EXPECT_NEAR(r.f_hi, px[size_t(i)].x0 + fifth_offset(px[size_t(i)].c), 0.3) << i;
      }
    }
  }
}

TEST(ResponseCurve, NamesRoundTripAndABadNameSaysWhatIsAccepted) {
  for (ResponseCurve c : {ResponseCurve::poly4, ResponseCurve::sigmoid, ResponseCurve::lwls}) {
    EXPECT_EQ(parse_response_curve(to_string(c)), c);
  }
  try {
    parse_response_curve("spline");
    FAIL() << "no throw";
  } catch (const Error& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("'spline'"), std::string::npos) << msg;
    EXPECT_NE(msg.find("poly4, sigmoid or lwls"), std::string::npos) << msg;
  }
  std::vector<double> f{1, 2, 3}, p{1, 2, 3};
  EXPECT_THROW(fit_sigmoid(f, p), Error);
  EXPECT_THROW(detect_saturation(ResponseCurve::lwls, f, p), Error);
}

}  // namespace
}  // namespace nf
