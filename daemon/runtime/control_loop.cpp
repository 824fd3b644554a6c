#include "daemon/runtime/control_loop.h"

#include <pthread.h>
#include <sched.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>
#include <vector>

#include "daemon/runtime/log.h"

namespace nf::rt {

namespace {
// One writer: a plain load + store is enough and cheaper than fetch_add.
inline void bump(std::atomic<uint64_t>& a) {
  a.store(a.load(std::memory_order_relaxed) + 1, std::memory_order_relaxed);
}

// Touches the first `bytes` of this thread's stack so that, with memory locked, those
// pages are resident before the loop starts (no page fault on a deeper call later).
[[gnu::noinline]] void prefault_stack() {
  volatile unsigned char stack[128 * 1024];
  for (size_t i = 0; i < sizeof stack; i += 4096) stack[i] = 0;
}
}  // namespace

double LatencyHistogram::quantile_us(double q) const {
  uint64_t n = 0;
  for (uint64_t b : bins) n += b;
  if (n == 0) return 0;
  const uint64_t want = uint64_t(q * double(n - 1)) + 1;
  uint64_t acc = 0;
  for (size_t i = 0; i < bins.size(); ++i) {
    acc += bins[i];
    if (acc >= want) return double(i);
  }
  return double(kMax_us);
}

double PeriodHistogram::abs_quantile_us(double q) const {
  // Fold ± deviations into |deviation| bins.
  std::array<uint64_t, kHalfRange_us + 1> folded{};
  uint64_t n = 0;
  for (int i = 0; i < int(bins.size()); ++i) {
    const int d = i - kHalfRange_us;
    folded[size_t(d < 0 ? -d : d)] += bins[size_t(i)];
    n += bins[size_t(i)];
  }
  if (n == 0) return 0;
  const uint64_t want = uint64_t(q * double(n - 1)) + 1;
  uint64_t acc = 0;
  for (size_t i = 0; i < folded.size(); ++i) {
    acc += folded[i];
    if (acc >= want) return double(i);
  }
  return double(kHalfRange_us);
}

ControlLoop::ControlLoop(force::ForceSensor& sensor, Clock& clock, const ControlConfig& cfg,
                         Ring& to_estimator, Ring& to_recorder)
    : sensor_(sensor), clock_(clock), cfg_(cfg), to_estimator_(to_estimator), to_recorder_(to_recorder) {}

ControlLoop::~ControlLoop() { stop(); }

void ControlLoop::start() {
  stop_ = false;
  thread_ = std::thread([this] { run(); });
  pthread_setname_np(thread_.native_handle(), "nf-control");
}

void ControlLoop::stop() {
  stop_ = true;
  if (thread_.joinable()) thread_.join();
}

std::string ControlLoop::scheduling() const {
  if (realtime_) return "SCHED_FIFO " + std::to_string(cfg_.rt_priority);
  const int e = sched_errno_.load(std::memory_order_acquire);
  if (cfg_.rt_priority == 0) return "SCHED_OTHER (control.rt_priority = 0)";
  std::string s = std::string("SCHED_OTHER (SCHED_FIFO refused: ") + std::strerror(e);
  if (e != 0 && !sched_cause_.empty()) s += "; " + sched_cause_;
  return s + ")";
}

void ControlLoop::stall_for(int64_t duration_ns) {
  stall_until_ns_.store(monotonic_now_ns() + duration_ns, std::memory_order_release);
}

void ControlLoop::drop_samples_for(int64_t duration_ns) {
  drop_until_ns_.store(clock_.now_ns() + duration_ns, std::memory_order_release);
}

PeriodHistogram ControlLoop::histogram() const {
  PeriodHistogram h;
  for (size_t i = 0; i < h.bins.size(); ++i) h.bins[i] = bins_[i].load(std::memory_order_relaxed);
  h.count = count_.load(std::memory_order_relaxed);
  h.max_abs_ns = max_abs_ns_.load(std::memory_order_relaxed);
  return h;
}

LatencyHistogram ControlLoop::latency_histogram() const {
  LatencyHistogram h;
  for (size_t i = 0; i < h.bins.size(); ++i) h.bins[i] = lat_bins_[i].load(std::memory_order_relaxed);
  h.count = lat_count_.load(std::memory_order_relaxed);
  h.max_ns = lat_max_ns_.load(std::memory_order_relaxed);
  return h;
}

void ControlLoop::run() {
  // Before the loop: scheduling (may log).
  if (cfg_.rt_priority > 0) {
    sched_param sp{};
    sp.sched_priority = cfg_.rt_priority;
    const int r = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
    if (r == 0) {
      realtime_ = true;
      NF_LOG_INFO("control: SCHED_FIFO priority %d", cfg_.rt_priority);
    } else {
      std::ifstream in("/proc/self/cgroup");
      std::stringstream text;
      text << in.rdbuf();
      sched_cause_ = r == EPERM ? realtime_cgroup_cause(text.str()) : "";
      sched_errno_.store(r, std::memory_order_release);
      NF_LOG_WARN("control: SCHED_FIFO priority %d refused (%s); running at normal priority — %s",
                  cfg_.rt_priority, std::strerror(r),
                  sched_cause_.empty() ? "grant LimitRTPRIO or CAP_SYS_NICE for real-time scheduling"
                                       : sched_cause_.c_str());
    }
  }
  prefault_stack();
  const int64_t period_ns = int64_t(1e9 / cfg_.rate_hz);
  int64_t next = clock_.now_ns() + period_ns;
  int64_t last_wake = 0;

  // ---- real-time loop: no allocation, locks, logging or exceptions below ----
  while (!stop_.load(std::memory_order_relaxed)) {
    if (stall_until_ns_.load(std::memory_order_relaxed) != 0) {
      while (!stop_.load(std::memory_order_relaxed) &&
             monotonic_now_ns() < stall_until_ns_.load(std::memory_order_acquire)) {
        MonotonicClock().sleep_until(monotonic_now_ns() + 5'000'000);
      }
      stall_until_ns_.store(0, std::memory_order_relaxed);
      next = clock_.now_ns() + period_ns;
      last_wake = 0;
    }
    force::Reading r;
    // Wait for the sample due at `next`, tolerating up to half a period of lateness.
    const force::ReadStatus st = sensor_.read(next + period_ns / 2, r);
    const int64_t now = clock_.now_ns();
    const bool got = st == force::ReadStatus::ok || st == force::ReadStatus::fault;
    const bool dropped = got && now < drop_until_ns_.load(std::memory_order_relaxed);
    switch (dropped ? force::ReadStatus::timeout : st) {
      case force::ReadStatus::ok:
      case force::ReadStatus::fault:
        // Recorder first: a sample the estimator has seen is already in the recorder's
        // ring, so a recorded frame's window is in the file no later than the frame.
        to_recorder_.push(r.sample);
        to_estimator_.push(r.sample);
        bump(samples_);
        last_t_ns_.store(r.sample.t_ns, std::memory_order_relaxed);
        {
          const int64_t lat = now - r.sample.t_ns;
          const int64_t us = std::clamp<int64_t>(lat / 1000, 0, LatencyHistogram::kMax_us);
          bump(lat_bins_[size_t(us)]);
          bump(lat_count_);
          if (lat > lat_max_ns_.load(std::memory_order_relaxed)) lat_max_ns_.store(lat, std::memory_order_relaxed);
        }
        break;
      case force::ReadStatus::timeout:
        bump(timeouts_);
        break;
      case force::ReadStatus::stale:
        bump(stale_);
        if (now < next) clock_.sleep_until(next);
        break;
      case force::ReadStatus::stopped:
      case force::ReadStatus::end_of_data:
        if (now < next) clock_.sleep_until(next);
        break;
    }
    // Issue 8: trajectory setpoint → controller → Supervisor → device (haptic_path.h).
    if (haptic_) haptic_->tick(now, got && !dropped ? &r.sample : nullptr);
    heartbeat_.store(heartbeat_.load(std::memory_order_relaxed) + 1, std::memory_order_release);

    if (last_wake != 0) {
      const int64_t dev = (now - last_wake) - period_ns;
      const int64_t dev_us = dev / 1000;
      const int64_t idx = std::clamp<int64_t>(dev_us, -PeriodHistogram::kHalfRange_us,
                                              PeriodHistogram::kHalfRange_us) +
                          PeriodHistogram::kHalfRange_us;
      bump(bins_[size_t(idx)]);
      bump(count_);
      const int64_t a = dev < 0 ? -dev : dev;
      if (a > max_abs_ns_.load(std::memory_order_relaxed)) max_abs_ns_.store(a, std::memory_order_relaxed);
    }
    last_wake = now;
    next += period_ns;
    if (now > next + 10 * period_ns) {  // far behind (suspended, stalled): resynchronise
      bump(overruns_);
      next = now + period_ns;
    }
  }
}

std::string realtime_cgroup_cause(const std::string& proc_self_cgroup, const std::string& cgroup_root) {
  std::istringstream lines(proc_self_cgroup);
  std::string line;
  while (std::getline(lines, line)) {
    // "id:controllers:path"; the v1 cpu controller's line lists "cpu" among its controllers.
    const size_t a = line.find(':'), b = a == std::string::npos ? a : line.find(':', a + 1);
    if (b == std::string::npos) continue;
    const std::string ctrl = line.substr(a + 1, b - a - 1), path = line.substr(b + 1);
    std::vector<std::string> names;
    std::istringstream cs(ctrl);
    for (std::string n; std::getline(cs, n, ',');) names.push_back(n);
    if (std::find(names.begin(), names.end(), "cpu") == names.end()) continue;
    // The hierarchy is mounted under its controllers' names ("cpu", "cpu,cpuacct").
    for (const std::string& dir : {std::string("cpu"), ctrl}) {
      const std::string file = cgroup_root + "/" + dir + (path == "/" ? "" : path) + "/cpu.rt_runtime_us";
      std::ifstream in(file);
      long long runtime = -1;
      if (!(in >> runtime)) continue;
      if (runtime != 0) return "";
      return "the cgroup cpu:" + path + " has cpu.rt_runtime_us 0 (" + file +
             "), so no real-time task may run in it; give it real-time runtime or start nailforced outside it";
    }
  }
  return "";
}

}  // namespace nf::rt
