#pragma once
// Saturation detection for one pixel (002 §3.2, Fig. 7).
//
// 002: sort the pixel's samples by force, fit a 4th-order polynomial intensity(force),
// find the force of maximum |gradient|, walk up and down from it to where |gradient|
// falls to 20% of that maximum; the intensities there are the lower and upper saturation
// thresholds (the pixel's minimum or maximum intensity where no limit is found), and the
// samples whose intensity lies between them are fitted by the linear model.
//
// Selecting samples by their intensity (the dependent variable) truncates the noise
// distribution at both ends and biases OLS slopes toward zero; near a flat end it can
// keep a handful of noise-selected samples and wreck the fit. `force_range` keeps the
// same transducing range but selects samples by their force (the regressor), which
// leaves OLS unbiased. See docs/accuracy.md for the measured comparison.
#include <cstdint>
#include <span>
#include <string>
#include <vector>

namespace nf {

enum class SaturationMethod {
  none,         // every sample is used
  literal,      // 002 as written: select by intensity between the thresholds
  force_range,  // select by force inside the transducing range (default)
};

SaturationMethod parse_saturation_method(const std::string& name);  // throws nf::Error
const char* to_string(SaturationMethod m);

struct SaturationRange {
  double f_lo = 0, f_hi = 0;  // transducing range (force). Unit: [N]
  double p_lo = 0, p_hi = 0;  // intensity at f_lo and at f_hi (response range)
  bool lower_found = false, upper_found = false;
};

// `force` is the swept force component (fz for a cone grid), `intensity` the pixel's
// value in each sample; both of the same length >= 6. `fraction` is 0.2 in 002. The curve
// is 002's polynomial; estimator/response_curve.h selects on 001's sigmoid or LWLS curve.
SaturationRange detect_saturation(std::span<const double> force, std::span<const double> intensity,
                                  double fraction = 0.2);

// The segment selection of detect_saturation on any fitted curve (001 §IV-B, 002 §3.2):
// `grid` ascending forces [N], `value` and `gradient` the curve and its derivative there
// (intensity; intensity per N, or any fixed positive multiple of it). Walks down and up
// from the grid point of maximum |gradient| to the first point where |gradient| falls
// below fraction · maximum; p_min, p_max (the pixel's extreme intensities) stand in where
// no limit is found. A curve whose gradient is zero everywhere finds neither limit.
SaturationRange select_segment(std::span<const double> grid, std::span<const double> value,
                               std::span<const double> gradient, double fraction, double p_min,
                               double p_max);

// Marks the samples the linear fit of this pixel uses (keep[i] = 1). Returns the count.
int select_samples(SaturationMethod method, const SaturationRange& range,
                   std::span<const double> force, std::span<const double> intensity,
                   std::vector<uint8_t>& keep);

}  // namespace nf
