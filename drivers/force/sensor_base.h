#pragma once
// What every backend shares: counters, tare, fault latch, staleness, and sequence-number
// accounting. Backends derive from SensorBase and, on the real-time path, call emit() for
// each sample and idle() when none came. Nothing here allocates or locks.
#include <array>
#include <atomic>
#include <cstdint>

#include "common/settings.h"
#include "drivers/force/force_sensor.h"

namespace nf::force {

// Settings every backend has. Read from the backend's table by read_common().
struct CommonSettings {
  double rate_hz{500};              // nominal sample rate. Unit: [Hz]
  double stale_after_periods{2.5};  // no sample for this many periods: stale
  int tare_samples{100};            // samples averaged by request_tare(0)
  // Sensor axes to the force frame (docs/force-frame.md): w_frame = R · w_sensor, applied to
  // forces and to torques (about the sensor origin). Row-major; identity by default.
  std::array<double, 9> mount_rotation{1, 0, 0, 0, 1, 0, 0, 0, 1};
};
// rate_lo..rate_hi: the backend's physically possible rates. rate_fixed: the rate is the
// device's own (not configurable); then `rate_hz` is not a key.
CommonSettings read_common(Settings& s, double rate_def, double rate_lo, double rate_hi,
                           bool rate_fixed = false);

// Counts lost, late and duplicate samples from a device sequence number of `bits` bits
// (wrapping). A late sample inside the last 64 is "out of order" and un-counts its loss;
// anything older is counted as out of order only.
class SequenceTracker {
 public:
  enum class Verdict : uint8_t { in_order, late, duplicate };
  explicit SequenceTracker(int bits = 32) : mask_(bits >= 32 ? 0xffffffffu : (1u << bits) - 1) {}
  void reset() noexcept { started_ = false; }
  // lost_delta: change of the lost count (may be negative for a late arrival).
  Verdict observe(uint32_t seq, int64_t& lost_delta) noexcept;

 private:
  uint32_t mask_;
  bool started_{false};
  uint32_t last_{};     // highest sequence seen
  uint64_t window_{};   // bit i: last_ - i was received
};

class SensorBase : public ForceSensor {
 public:
  void request_tare(int n_samples) noexcept override;
  uint64_t tare_generation() const noexcept override { return tare_gen_.load(std::memory_order_acquire); }
  Wrench bias() const noexcept override { return bias_; }
  void set_bias(const Wrench& b) noexcept override { bias_ = b; }
  Counters counters() const noexcept override;
  uint32_t latched_status() const noexcept override { return latched_.load(std::memory_order_acquire); }
  void clear_fault() noexcept override { latched_.store(0, std::memory_order_release); }
  const SensorInfo& info() const noexcept override { return info_; }
  int64_t stale_after_ns() const noexcept override { return stale_after_ns_; }

 protected:
  SensorBase(SensorInfo info, const CommonSettings& c);

  // Call at the end of a successful start(): counters are zeroed, staleness runs from now_ns.
  void begin(int64_t now_ns) noexcept;
  // The time a read may wait until: the deadline, or the moment the sensor turns stale.
  int64_t wait_until(int64_t deadline_ns) const noexcept;
  // One sample. `raw` is calibrated and scaled but not tared; fault: this sample's own
  // status reports a device fault (status is latched). Returns ok or fault.
  ReadStatus emit(Reading& out, const Wrench& raw, int64_t t_ns, uint32_t seq, uint32_t status,
                  bool fault, bool kernel_stamp = false) noexcept;
  // No sample by now_ns: timeout, or stale (counted once per episode).
  ReadStatus idle(int64_t now_ns) noexcept;
  // Sequence accounting; returns false when the sample must be discarded (late/duplicate).
  bool accept_sequence(uint32_t seq) noexcept;

  void count_bad_frame() noexcept { bump(bad_frames_); }
  void count_io_error() noexcept { bump(io_errors_); }
  // A backend whose device can tare itself overrides this; return true when done.
  virtual bool tare_in_device() noexcept { return false; }

  SensorInfo info_;
  CommonSettings common_;
  int64_t period_ns_;
  SequenceTracker seq_;

 private:
  static void bump(std::atomic<uint64_t>& c, uint64_t by = 1) noexcept {
    c.store(c.load(std::memory_order_relaxed) + by, std::memory_order_relaxed);  // one writer
  }

  int64_t stale_after_ns_;
  bool identity_{true};
  int64_t last_sample_ns_{};
  int64_t last_emitted_ns_{INT64_MIN};
  bool is_stale_{false};
  Wrench bias_{};
  // Tare in progress (reading thread only).
  int tare_left_{0};
  int tare_n_{0};
  Wrench tare_sum_{};

  std::atomic<int> tare_request_{-1};  // -1: none; 0: default count; n: n samples
  std::atomic<uint64_t> tare_gen_{0};
  std::atomic<uint32_t> latched_{0};
  std::atomic<uint64_t> samples_{0}, lost_{0}, ooo_{0}, dup_{0}, stale_{0}, faults_{0},
      bad_frames_{0}, io_errors_{0};
};

}  // namespace nf::force
