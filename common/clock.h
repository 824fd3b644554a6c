#pragma once
// One clock for everything: host CLOCK_MONOTONIC nanoseconds (docs/architecture.md, "Time").
// Code that waits or stamps takes a Clock so tests and the simulated rig can run on a
// ManualClock, faster than real time and exactly repeatable.
#include <atomic>
#include <cerrno>
#include <cstdint>
#include <ctime>

namespace nf {

class Clock {
 public:
  virtual ~Clock() = default;
  // Current time. Unit: [ns] of CLOCK_MONOTONIC (or of the manual clock).
  virtual int64_t now_ns() const = 0;
  // Block until now_ns() >= deadline_ns (absolute deadline, no drift accumulation).
  virtual void sleep_until(int64_t deadline_ns) = 0;
};

inline int64_t monotonic_now_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return int64_t{ts.tv_sec} * 1'000'000'000 + ts.tv_nsec;
}

class MonotonicClock final : public Clock {
 public:
  int64_t now_ns() const override { return monotonic_now_ns(); }
  void sleep_until(int64_t deadline_ns) override {
    timespec ts{};
    ts.tv_sec = deadline_ns / 1'000'000'000;
    ts.tv_nsec = deadline_ns % 1'000'000'000;
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
    }
  }
};

// A clock that only moves when told to. sleep_until() jumps straight to the deadline,
// so a loop driven by it runs as fast as the CPU allows and is exactly repeatable.
class ManualClock final : public Clock {
 public:
  explicit ManualClock(int64_t start_ns = 0) : t_ns_(start_ns) {}
  int64_t now_ns() const override { return t_ns_.load(std::memory_order_acquire); }
  void sleep_until(int64_t deadline_ns) override {
    int64_t cur = t_ns_.load(std::memory_order_acquire);
    while (cur < deadline_ns &&
           !t_ns_.compare_exchange_weak(cur, deadline_ns, std::memory_order_acq_rel)) {
    }
  }
  void advance(int64_t dt_ns) { t_ns_.fetch_add(dt_ns, std::memory_order_acq_rel); }
  void set(int64_t t_ns) { t_ns_.store(t_ns, std::memory_order_release); }

 private:
  std::atomic<int64_t> t_ns_;
};

}  // namespace nf
