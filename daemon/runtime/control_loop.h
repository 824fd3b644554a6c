#pragma once
// The control thread: the daemon's only real-time loop (DESIGN "Threads"). At rate_hz it
// reads the force sensor (absolute deadlines, no drift), pushes every sample into two
// single-producer rings (estimator, recorder), advances a heartbeat the main thread's
// watchdog checks, and histograms its own period. When the haptic controller lands
// (issue 8) it runs here, after the read.
//
// Inside the loop: no allocation, no locks, no logging, no exceptions. SCHED_FIFO is
// requested when the thread starts; refusal is logged there (before the loop) and the
// loop runs at normal priority.
#include <array>
#include <atomic>
#include <cstdint>
#include <string>
#include <thread>

#include "daemon/runtime/config.h"
#include "daemon/runtime/haptic_path.h"
#include "daemon/runtime/spsc_ring.h"
#include "common/clock.h"
#include "drivers/force/force_sensor.h"

namespace nf::rt {

// Histogram of loop period deviation from nominal, 1 us bins over ±kHalfRange_us.
struct PeriodHistogram {
  static constexpr int kHalfRange_us = 10000;
  std::array<uint64_t, 2 * kHalfRange_us + 1> bins{};
  uint64_t count = 0;
  int64_t max_abs_ns = 0;
  // Quantile q in [0,1] of |period − nominal|. Unit: [us]
  double abs_quantile_us(double q) const;
};

// Histogram of wake-up latency: when the loop got the sample (after read() returned)
// minus the sample's own time stamp (the sim sensor's schedule; a network sensor's
// kernel receive stamp), 1 us bins over 0..kMax_us. What cyclictest calls latency.
struct LatencyHistogram {
  static constexpr int kMax_us = 10000;
  std::array<uint64_t, kMax_us + 1> bins{};
  uint64_t count = 0;
  int64_t max_ns = 0;
  // Quantile q in [0,1]. Unit: [us]
  double quantile_us(double q) const;
};

class ControlLoop {
 public:
  using Ring = SpscRing<ForceSample>;
  ControlLoop(force::ForceSensor& sensor, Clock& clock, const ControlConfig& cfg, Ring& to_estimator,
              Ring& to_recorder);
  ~ControlLoop();
  ControlLoop(const ControlLoop&) = delete;
  ControlLoop& operator=(const ControlLoop&) = delete;

  // The sensor must be started. Spawns the thread.
  void start();
  void stop();

  uint64_t heartbeat() const { return heartbeat_.load(std::memory_order_acquire); }
  uint64_t samples() const { return samples_.load(std::memory_order_relaxed); }
  uint64_t timeouts() const { return timeouts_.load(std::memory_order_relaxed); }
  uint64_t stale_reads() const { return stale_.load(std::memory_order_relaxed); }
  uint64_t overruns() const { return overruns_.load(std::memory_order_relaxed); }
  int64_t last_sample_t_ns() const { return last_t_ns_.load(std::memory_order_relaxed); }
  // Whether SCHED_FIFO was granted, as one line ("SCHED_FIFO 80" / "SCHED_OTHER (...)").
  std::string scheduling() const;
  bool realtime() const { return realtime_.load(); }

  // A copy of the period histogram (not exact while the loop runs: bins are read one by one).
  PeriodHistogram histogram() const;
  // A copy of the wake-latency histogram (same caveat).
  LatencyHistogram latency_histogram() const;

  // Test hook (control.test_hooks): the loop stops iterating for duration_ns, as a
  // stalled real-time thread would; the heartbeat stops with it.
  void stall_for(int64_t duration_ns);
  // Test hook (control.test_hooks): every sample read in the next duration_ns is lost, as in
  // a sensor dropout (nothing reaches the rings or the haptic path; counted as timeouts).
  void drop_samples_for(int64_t duration_ns);
  // Issue 8: the haptic path ticked after every force read. Set before start().
  void set_haptic(HapticPath* p) { haptic_ = p; }

 private:
  void run();

  force::ForceSensor& sensor_;
  Clock& clock_;
  ControlConfig cfg_;
  Ring& to_estimator_;
  Ring& to_recorder_;
  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::atomic<bool> realtime_{false};
  std::atomic<int> sched_errno_{0};
  std::string sched_cause_;  // written before sched_errno_ (release), read after it (acquire)
  std::atomic<uint64_t> heartbeat_{0}, samples_{0}, timeouts_{0}, stale_{0}, overruns_{0};
  std::atomic<int64_t> last_t_ns_{0};
  std::atomic<int64_t> stall_until_ns_{0};
  std::atomic<int64_t> drop_until_ns_{0};
  HapticPath* haptic_ = nullptr;
  std::array<std::atomic<uint64_t>, 2 * PeriodHistogram::kHalfRange_us + 1> bins_{};
  std::atomic<uint64_t> count_{0};
  std::atomic<int64_t> max_abs_ns_{0};
  std::array<std::atomic<uint64_t>, LatencyHistogram::kMax_us + 1> lat_bins_{};
  std::atomic<uint64_t> lat_count_{0};
  std::atomic<int64_t> lat_max_ns_{0};
};

// Why SCHED_FIFO was refused when a cgroup is the cause: under cgroup v1 no task of a cpu
// cgroup whose cpu.rt_runtime_us is 0 may be real-time (EPERM whatever the capabilities),
// and new cgroups start at 0 (systemd's slices, a manager's init.scope). From
// proc_self_cgroup ("id:controllers:path" lines, /proc/self/cgroup) and the cpu
// hierarchy under cgroup_root: one line naming the cgroup and the file, or "" when that is
// not the cause or cannot be read.
std::string realtime_cgroup_cause(const std::string& proc_self_cgroup,
                                  const std::string& cgroup_root = "/sys/fs/cgroup");

}  // namespace nf::rt
