// The Clock (common/clock.h): a ManualClock's sleep_until() jumps; its wait_until() parks the
// thread until another moves the time there, and a driver that steps only while the thread
// is parked (await_waiting) sees it wake at exactly the same times on every run. The real
// clock's wait_until() sleeps. No assertion on real time: only the clocks' own readings.
#include "common/clock.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <thread>
#include <vector>

namespace nf {
namespace {

using namespace std::chrono_literals;

TEST(ManualClock, SleepUntilJumpsToTheDeadlineAndNeverBack) {
  ManualClock c(100);
  c.sleep_until(250);
  EXPECT_EQ(c.now_ns(), 250);
  c.sleep_until(200);  // in the past: no move
  EXPECT_EQ(c.now_ns(), 250);
  c.advance(5);
  EXPECT_EQ(c.now_ns(), 255);
  c.set(1000);
  EXPECT_EQ(c.now_ns(), 1000);
}

TEST(ManualClock, WaitUntilReturnsAtOnceForADeadlineReached) {
  ManualClock c(500);
  c.wait_until(500);
  c.wait_until(10);
  EXPECT_EQ(c.now_ns(), 500);  // nothing moved the time
  EXPECT_EQ(c.waiting(), 0);
  EXPECT_FALSE(c.await_waiting(1, 1ms));  // nobody parked
}

TEST(ManualClock, WaitUntilParksUntilAdvanceReachesTheDeadline) {
  ManualClock c(0);
  std::atomic<int64_t> woke_at{-1};
  std::thread t([&] {
    c.wait_until(100);
    woke_at = c.now_ns();
  });
  ASSERT_TRUE(c.await_waiting(1, 60s));
  EXPECT_EQ(c.waiting(), 1);
  c.advance(60);  // short of the deadline: still parked
  EXPECT_EQ(c.waiting(), 1);
  EXPECT_TRUE(c.await_waiting(1, 60s));
  EXPECT_EQ(woke_at.load(), -1);
  c.advance(60);  // past it: the thread wakes and sees the time that woke it
  t.join();
  EXPECT_EQ(woke_at.load(), 120);
  EXPECT_EQ(c.waiting(), 0);
}

TEST(ManualClock, SetAndAnotherThreadsSleepUntilWakeTheWaiterToo) {
  ManualClock c(0);
  std::thread a([&] { c.wait_until(1000); });
  std::thread b([&] { c.wait_until(3000); });
  ASSERT_TRUE(c.await_waiting(2, 60s));
  c.set(1500);  // wakes a only
  a.join();
  EXPECT_TRUE(c.await_waiting(1, 60s));
  EXPECT_EQ(c.waiting(), 1);
  c.sleep_until(3000);  // a jumping thread's move wakes b
  b.join();
  EXPECT_EQ(c.waiting(), 0);
}

// A worker that polls every 10 ns of clock time, driven in 3 ns steps taken only while it is
// parked: it wakes at the first step at or past each deadline, every run the same.
TEST(ManualClock, ALockstepDriverMakesAWaitingThreadExactlyRepeatable) {
  for (int rep = 0; rep < 20; ++rep) {
    ManualClock c(0);
    std::vector<int64_t> seen;
    std::atomic<bool> done{false};
    std::thread w([&] {
      for (int i = 0; i < 5; ++i) {
        c.wait_until(c.now_ns() + 10);
        seen.push_back(c.now_ns());
      }
      done = true;
    });
    while (!done) {
      if (c.await_waiting(1, 1ms)) c.advance(3);
    }
    w.join();
    EXPECT_EQ(seen, (std::vector<int64_t>{12, 24, 36, 48, 60})) << "repetition " << rep;
  }
}

TEST(MonotonicClock, WaitUntilSleepsUntilTheDeadline) {
  MonotonicClock c;
  const int64_t deadline = c.now_ns() + 2'000'000;
  c.wait_until(deadline);
  EXPECT_GE(c.now_ns(), deadline);
}

}  // namespace
}  // namespace nf
