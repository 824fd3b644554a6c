#pragma once
// One clock for everything: host CLOCK_MONOTONIC nanoseconds (docs/architecture.md, "Time").
// Code that waits or stamps takes a Clock so tests and the simulated rig can run on a
// ManualClock, faster than real time and exactly repeatable.
//
// Two ways to wait. sleep_until() is for a thread that owns its time line (a sim sensor or
// camera on a ManualClock jumps the clock to its next sample). wait_until() is for a thread
// whose time another thread drives (the calibration worker while a test ticks the control
// path): on a ManualClock it blocks until advance()/set()/sleep_until() reach the deadline.
// On the real clock both sleep.
#include <atomic>
#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <ctime>
#include <mutex>
#include <set>

namespace nf {

class Clock {
 public:
  virtual ~Clock() = default;
  // Current time. Unit: [ns] of CLOCK_MONOTONIC (or of the manual clock).
  virtual int64_t now_ns() const = 0;
  // Block until now_ns() >= deadline_ns (absolute deadline, no drift accumulation).
  virtual void sleep_until(int64_t deadline_ns) = 0;
  // Block until now_ns() >= deadline_ns without moving the time (someone else does).
  virtual void wait_until(int64_t deadline_ns) { sleep_until(deadline_ns); }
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
// wait_until() parks the calling thread until the time reaches the deadline; a test that
// drives the time steps only while the threads it drives are parked (await_waiting()), so
// what they see at each step does not depend on the scheduler.
class ManualClock final : public Clock {
 public:
  explicit ManualClock(int64_t start_ns = 0) : t_ns_(start_ns) {}
  int64_t now_ns() const override { return t_ns_.load(std::memory_order_seq_cst); }
  void sleep_until(int64_t deadline_ns) override {
    int64_t cur = t_ns_.load(std::memory_order_seq_cst);
    while (cur < deadline_ns && !t_ns_.compare_exchange_weak(cur, deadline_ns, std::memory_order_seq_cst)) {
    }
    moved();
  }
  void wait_until(int64_t deadline_ns) override {
    std::unique_lock lock(mu_);
    if (now_ns() >= deadline_ns) return;
    const auto it = deadlines_.insert(deadline_ns);
    n_waiting_.fetch_add(1, std::memory_order_seq_cst);
    parked_cv_.notify_all();  // await_waiting()
    cv_.wait(lock, [&] { return now_ns() >= deadline_ns; });
    n_waiting_.fetch_sub(1, std::memory_order_seq_cst);
    deadlines_.erase(it);
  }
  void advance(int64_t dt_ns) {
    t_ns_.fetch_add(dt_ns, std::memory_order_seq_cst);
    moved();
  }
  void set(int64_t t_ns) {
    t_ns_.store(t_ns, std::memory_order_seq_cst);
    moved();
  }

  // Threads parked in wait_until() whose deadline the time has not reached.
  int waiting() const {
    std::lock_guard lock(mu_);
    return parked_locked();
  }
  // Blocks until at least n threads are parked in wait_until() (true), or for at most
  // `timeout` of real time (false: e.g. the thread finished and will not wait again).
  bool await_waiting(int n, std::chrono::nanoseconds timeout) {
    std::unique_lock lock(mu_);
    return parked_cv_.wait_for(lock, timeout, [&] { return parked_locked() >= n; });
  }

 private:
  // Wakes the parked threads whose deadline has come. A waiter registers (n_waiting_)
  // before it reads the time, and this reads n_waiting_ after it wrote the time, both
  // sequentially consistent: either it sees the waiter or the waiter sees the new time.
  void moved() {
    if (n_waiting_.load(std::memory_order_seq_cst) == 0) return;
    { std::lock_guard lock(mu_); }
    cv_.notify_all();
  }
  int parked_locked() const {
    const int64_t now = now_ns();
    int n = 0;
    for (auto it = deadlines_.upper_bound(now); it != deadlines_.end(); ++it) ++n;
    return n;
  }

  std::atomic<int64_t> t_ns_;
  mutable std::mutex mu_;
  std::condition_variable cv_, parked_cv_;
  std::multiset<int64_t> deadlines_;  // of the threads in wait_until() (mu_)
  std::atomic<int> n_waiting_{0};
};

}  // namespace nf
