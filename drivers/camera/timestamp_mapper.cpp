#include "drivers/camera/timestamp_mapper.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "common/error.h"

namespace nf::camera {

namespace {
double median_inplace(double* first, size_t n) {
  double* mid = first + n / 2;
  std::nth_element(first, mid, first + n);
  double m = *mid;
  if (n % 2 == 0) m = 0.5 * (m + *std::max_element(first, mid));
  return m;
}
}  // namespace

TimestampMapper::TimestampMapper(TimestampMapperConfig cfg) : cfg_(cfg) {
  if (cfg_.block_frames < 1 || cfg_.blocks < 2 || cfg_.min_slope_blocks < 2 ||
      cfg_.min_slope_blocks > cfg_.blocks || !(cfg_.max_drift_ppm >= 0) ||
      cfg_.max_drift_ppm > 1e5 || cfg_.jump_ns <= 0)
    throw Error("timestamp mapper: need block_frames >= 1, blocks >= 2, 2 <= min_slope_blocks <= "
                "blocks, 0 <= max_drift_ppm <= 1e5, jump_ns > 0 (got " +
                std::to_string(cfg_.block_frames) + ", " + std::to_string(cfg_.blocks) + ", " +
                std::to_string(cfg_.min_slope_blocks) + ", " + std::to_string(cfg_.max_drift_ppm) +
                ", " + std::to_string(cfg_.jump_ns) + ")");
  const size_t k = size_t(cfg_.blocks);
  px_.resize(k);
  py_.resize(k);
  delay_.resize(k * size_t(cfg_.block_frames));
  scratch_.resize(std::max(k * (k - 1) / 2, delay_.size()));
}

void TimestampMapper::reset() {
  if (have_ref_) ++resets_;
  have_ref_ = false;
  slope_ = 1.0;
  intercept_ = 0.0;
  fitted_ = false;
  samples_ = 0;
  far_above_ = 0;
  block_n_ = 0;
  p_head_ = p_n_ = 0;
  d_head_ = d_n_ = 0;
  residual_rms_ = jitter_p50_ = 0;
}

int64_t TimestampMapper::map(int64_t device_ns) const {
  if (!have_ref_) return device_ns;
  const double x = double(device_ns - d_ref_);
  return h_ref_ + int64_t(std::llround(intercept_ + slope_ * x));
}

int64_t TimestampMapper::update(int64_t device_ns, int64_t host_ns) {
  if (have_ref_) {
    const double r = double(host_ns - map(device_ns));
    const bool backwards = device_ns <= last_d_;
    const bool below = r < -double(cfg_.jump_ns);
    far_above_ = r > double(cfg_.jump_ns) ? far_above_ + 1 : 0;
    if (backwards || below || far_above_ >= cfg_.block_frames) reset();
  }
  if (!have_ref_) {
    have_ref_ = true;
    d_ref_ = device_ns;
    h_ref_ = host_ns;
    intercept_ = 0.0;
  }
  last_d_ = device_ns;
  ++samples_;

  const double x = double(device_ns - d_ref_);
  const double y = double(host_ns - h_ref_);
  const double r = y - slope_ * x;  // intercept of this point under the current slope
  if (block_n_ == 0 || r < block_r_) {
    block_x_ = x;
    block_y_ = y;
    block_r_ = r;
  }
  ++block_n_;
  // Until a slope exists, the envelope is the lowest point so far at slope 1.
  if (!fitted_ && (samples_ == 1 || r < intercept_)) intercept_ = r;

  delay_[d_head_] = y - (intercept_ + slope_ * x);
  d_head_ = (d_head_ + 1) % delay_.size();
  d_n_ = std::min(d_n_ + 1, delay_.size());

  if (block_n_ >= cfg_.block_frames) close_block();
  return map(device_ns);
}

void TimestampMapper::close_block() {
  px_[p_head_] = block_x_;
  py_[p_head_] = block_y_;
  p_head_ = (p_head_ + 1) % px_.size();
  p_n_ = std::min(p_n_ + 1, px_.size());
  block_n_ = 0;
  refit();
}

void TimestampMapper::refit() {
  if (p_n_ >= size_t(cfg_.min_slope_blocks)) {
    size_t m = 0;
    for (size_t i = 0; i < p_n_; ++i)
      for (size_t j = i + 1; j < p_n_; ++j) {
        const double dx = px_[j] - px_[i];
        if (dx != 0.0) scratch_[m++] = (py_[j] - py_[i]) / dx;
      }
    if (m > 0) {
      const double bound = cfg_.max_drift_ppm * 1e-6;
      slope_ = std::clamp(median_inplace(scratch_.data(), m), 1.0 - bound, 1.0 + bound);
      fitted_ = true;
    }
  }
  for (size_t i = 0; i < p_n_; ++i) scratch_[i] = py_[i] - slope_ * px_[i];
  intercept_ = median_inplace(scratch_.data(), p_n_);

  double ss = 0;
  for (size_t i = 0; i < p_n_; ++i) {
    const double e = py_[i] - (intercept_ + slope_ * px_[i]);
    ss += e * e;
  }
  residual_rms_ = std::sqrt(ss / double(p_n_));
  std::copy_n(delay_.begin(), d_n_, scratch_.begin());
  jitter_p50_ = d_n_ > 0 ? median_inplace(scratch_.data(), d_n_) : 0.0;
}

TimestampFit TimestampMapper::fit() const {
  TimestampFit f;
  f.ready = fitted_;
  f.drift_ppm = (slope_ - 1.0) * 1e6;
  f.residual_ns = int64_t(std::llround(residual_rms_));
  f.jitter_p50_ns = int64_t(std::llround(jitter_p50_));
  f.resets = resets_;
  return f;
}

}  // namespace nf::camera
