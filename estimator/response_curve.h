#pragma once
// Per-pixel response curves for segment selection (001 §IV, issue 3).
//
// The transducing range of a pixel is where the gradient of its intensity-vs-force curve
// (force along the swept axis, fz for a cone grid) is at least 1/5 of its maximum
// (select_segment in estimator/saturation.h). Which curve is fitted:
//   poly4    002 §3.2: a 4th-order polynomial (detect_saturation, the default);
//   sigmoid  001 eq. 3, h(x; a,b,c,x0) = a + b / (1 + e^{c (x − x0)}), fitted by
//            Levenberg–Marquardt from a start read off a binned, smoothed curve;
//   lwls     001 §IV-B: locally weighted linear regression at query points along the
//            force axis with Gaussian weights w_k = e^{−D (f_k − f_i)² / K_w²}; its
//            slope is the local gradient. The weights depend on the forces only, so
//            LwlsSmoother computes them once and each pixel costs two matrix–vector
//            products.
// A sigmoid fit that does not converge falls back to poly4 for that pixel. A pixel whose
// curve does not change (|gradient| · force span below kFlatChange) finds no limit, as
// poly4 does for a constant pixel.
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "estimator/saturation.h"

namespace nf {

enum class ResponseCurve { poly4, sigmoid, lwls };

ResponseCurve parse_response_curve(const std::string& name);  // throws nf::Error
const char* to_string(ResponseCurve c);

// A change of the fitted curve across the sweep below this counts as none. Unit: intensity
// (the images are in [0, 1]; 8-bit quantisation is 4e-3).
inline constexpr double kFlatChange = 1e-9;

// 001 eq. 3, reported with c >= 0 (b < 0: intensity rises with force; b > 0: it falls).
// a + b is the intensity at low force, a at high force, x0 [N] the force of the steepest
// response, c [1/N] the rate.
struct SigmoidFit {
  double a = 0, b = 0, c = 0, x0 = 0;
  bool converged = false;  // false: iteration limit or a degenerate fit (x0 far outside the
                           // sweep, a step sharper than the sampling); do not use
  bool flat = false;       // constant intensity: a is its value, b = c = 0
  int iterations = 0;
  double rms = 0;          // residual RMS over the samples. Unit: intensity

  double value(double x) const;
  double gradient(double x) const;  // dh/dx. Unit: intensity per N
};

// Needs >= 6 samples of force [N] and intensity (any order; throws nf::Error otherwise).
SigmoidFit fit_sigmoid(std::span<const double> force, std::span<const double> intensity);

// LWLS kernel: w = e^{−D d² / K_w²}, d the force distance. K_w = 0.75 N with D = 1 is a
// Gaussian of σ = 0.53 N: narrow enough to follow a response that saturates within
// 1–2 N (001 Fig. 3(c)), wide enough to average ~100 samples of a 1000-sample 0–10 N
// sweep at each query.
inline constexpr double kLwlsKernelWidth = 0.75;  // K_w [N]
inline constexpr double kLwlsD = 1.0;
inline constexpr int kLwlsQueries = 101;  // query points across the sweep (0.1 N for 10 N)

struct LwlsCurve {
  std::vector<double> f;         // query forces [N], ascending
  std::vector<double> value;     // fitted intensity at each
  std::vector<double> gradient;  // local slope. Unit: intensity per N (0 where the
                                 // neighbourhood does not determine a line)
};

// The pixel-independent part of LWLS for one set of forces and query points.
class LwlsSmoother {
 public:
  // query: ascending forces [N]; kernel_width > 0 [N], d > 0. Throws nf::Error on bad input.
  LwlsSmoother(std::span<const double> force, std::vector<double> query,
               double kernel_width = kLwlsKernelWidth, double d = kLwlsD);
  // intensity: one per force given to the constructor.
  LwlsCurve apply(std::span<const double> intensity) const;
  const std::vector<double>& query() const { return query_; }

 private:
  std::vector<double> query_;
  Eigen::MatrixXd w_, wd_;     // Q×k: w_qk and w_qk (f_k − q)
  Eigen::VectorXd s0_, s1_, s2_;  // Q: Σ w, Σ w d, Σ w d²
  std::vector<uint8_t> ok_;       // Q: the weighted forces determine a line
};

// One-off LWLS curve (builds an LwlsSmoother). query empty: kLwlsQueries points evenly
// across [min force, max force].
LwlsCurve lwls_curve(std::span<const double> force, std::span<const double> intensity,
                     std::vector<double> query = {}, double kernel_width = kLwlsKernelWidth,
                     double d = kLwlsD);

// Segment selection on the chosen curve. For many pixels sharing one force vector use
// SaturationDetector, which precomputes what the curve allows.
SaturationRange detect_saturation(ResponseCurve curve, std::span<const double> force,
                                  std::span<const double> intensity, double fraction = 0.2);

// detect() counts sigmoid fallbacks, so one detector is not for concurrent use.
class SaturationDetector {
 public:
  SaturationDetector(ResponseCurve curve, std::span<const double> force, double fraction = 0.2);
  SaturationRange detect(std::span<const double> intensity) const;
  int sigmoid_fallbacks() const { return fallbacks_; }  // pixels that fell back to poly4

 private:
  ResponseCurve curve_;
  std::vector<double> force_;
  double fraction_;
  std::unique_ptr<LwlsSmoother> lwls_;
  mutable int fallbacks_ = 0;
};

}  // namespace nf
