// The daemon's hand-offs between threads (daemon/runtime/): the control thread's SPSC
// force rings, the camera → estimator FrameQueue, and the MainQueue to the epoll thread.
// Behaviour, not timing: every assertion holds however the threads are scheduled.
#include <poll.h>

#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "daemon/runtime/frame_queue.h"
#include "daemon/runtime/main_queue.h"
#include "daemon/runtime/spsc_ring.h"
#include "drivers/camera/frame_pool.h"
#include "common/force.h"

namespace nf::rt {
namespace {

// ---------------------------------------------------------------- SpscRing

TEST(SpscRing, CapacityIsRoundedUpToAPowerOfTwo) {
  EXPECT_EQ(SpscRing<int>(0).capacity(), 2u);
  EXPECT_EQ(SpscRing<int>(1).capacity(), 2u);
  EXPECT_EQ(SpscRing<int>(3).capacity(), 4u);
  EXPECT_EQ(SpscRing<int>(8).capacity(), 8u);
  EXPECT_EQ(SpscRing<int>(8193).capacity(), 16384u);
}

TEST(SpscRing, FifoOrderAndEmpty) {
  SpscRing<int> r(8);
  int v = -1;
  EXPECT_FALSE(r.pop(v));
  for (int i = 0; i < 5; ++i) EXPECT_TRUE(r.push(i));
  for (int i = 0; i < 5; ++i) {
    ASSERT_TRUE(r.pop(v));
    EXPECT_EQ(v, i);
  }
  EXPECT_FALSE(r.pop(v));
  EXPECT_EQ(v, 4);  // a failed pop leaves the output alone
  EXPECT_EQ(r.pushed(), 5u);
  EXPECT_EQ(r.drops(), 0u);
}

TEST(SpscRing, FullRingRefusesTheNewSampleAndCountsIt) {
  // The producer (the real-time control thread) never waits and never overwrites what
  // the consumer may be reading: when full, the *new* sample is dropped and counted.
  SpscRing<int> r(4);
  for (int i = 0; i < 4; ++i) EXPECT_TRUE(r.push(i));
  EXPECT_FALSE(r.push(100));
  EXPECT_FALSE(r.push(101));
  EXPECT_EQ(r.drops(), 2u);
  EXPECT_EQ(r.pushed(), 4u);
  int v = -1;
  for (int i = 0; i < 4; ++i) {
    ASSERT_TRUE(r.pop(v));
    EXPECT_EQ(v, i);  // what was stored is intact and in order
  }
  EXPECT_FALSE(r.pop(v));
  // Room again: pushes succeed, the drop count stays.
  EXPECT_TRUE(r.push(5));
  ASSERT_TRUE(r.pop(v));
  EXPECT_EQ(v, 5);
  EXPECT_EQ(r.drops(), 2u);
}

TEST(SpscRing, WrapsAroundManyTimesWithoutLossOrReorder) {
  SpscRing<uint64_t> r(8);
  uint64_t next_in = 0, next_out = 0;
  // Fill levels from 1 to the capacity, for 1000 laps of the 8-slot buffer.
  for (int round = 0; round < 1000; ++round) {
    const int burst = 1 + round % 8;
    for (int i = 0; i < burst; ++i) ASSERT_TRUE(r.push(next_in++));
    for (int i = 0; i < burst; ++i) {
      uint64_t v = 0;
      ASSERT_TRUE(r.pop(v));
      ASSERT_EQ(v, next_out++);
    }
  }
  EXPECT_EQ(next_out, next_in);
  EXPECT_GT(next_in, 8u * 500);
  EXPECT_EQ(r.drops(), 0u);
}

TEST(SpscRing, ClearDiscardsWhatIsStored) {
  SpscRing<int> r(8);
  for (int i = 0; i < 6; ++i) r.push(i);
  r.clear();
  int v = -1;
  EXPECT_FALSE(r.pop(v));
  r.push(7);
  ASSERT_TRUE(r.pop(v));
  EXPECT_EQ(v, 7);
}

ForceSample sample(uint64_t i) {
  ForceSample s;
  s.t_ns = int64_t(i);
  for (size_t k = 0; k < 6; ++k) s.w[k] = double(i) * 10 + double(k);
  return s;
}

bool intact(const ForceSample& s) {
  for (size_t k = 0; k < 6; ++k)
    if (s.w[k] != double(s.t_ns) * 10 + double(k)) return false;
  return true;
}

TEST(SpscRing, TwoThreadsRetryingProducerDeliversEverySampleOnceInOrder) {
  // A producer that retries a refused push: every sample arrives exactly once, in order,
  // whole (no torn 56-byte sample), and every refusal was counted as a drop.
  constexpr uint64_t kItems = 200'000;
  SpscRing<ForceSample> r(256);
  uint64_t refused = 0;
  std::thread producer([&] {
    for (uint64_t i = 0; i < kItems; ++i) {
      const ForceSample s = sample(i);
      while (!r.push(s)) {
        ++refused;
        std::this_thread::yield();
      }
    }
  });
  uint64_t expect = 0, bad = 0;
  ForceSample s;
  while (expect < kItems) {
    if (!r.pop(s)) {
      std::this_thread::yield();  // on a loaded machine both threads may share one core
      continue;
    }
    if (uint64_t(s.t_ns) != expect || !intact(s)) ++bad;
    expect = uint64_t(s.t_ns) + 1;
  }
  producer.join();
  EXPECT_EQ(bad, 0u);
  EXPECT_FALSE(r.pop(s));
  EXPECT_EQ(r.pushed(), kItems);
  EXPECT_EQ(r.drops(), refused);
}

TEST(SpscRing, TwoThreadsOverflowingProducerLosesOnlyWhatItCounted) {
  // A producer that never waits (the control thread) and a slow consumer: what arrives
  // is in order and whole, and arrivals + drops = pushes attempted.
  constexpr uint64_t kItems = 300'000;
  SpscRing<ForceSample> r(16);
  std::atomic<bool> done{false};
  std::thread producer([&] {
    for (uint64_t i = 0; i < kItems; ++i) r.push(sample(i));
    done = true;
  });
  uint64_t received = 0, bad = 0;
  int64_t last = -1;
  ForceSample s;
  for (;;) {
    if (r.pop(s)) {
      if (s.t_ns <= last || !intact(s)) ++bad;
      last = s.t_ns;
      ++received;
      if (received % 64 == 0) std::this_thread::yield();  // fall behind now and then
    } else if (done.load()) {
      if (!r.pop(s)) break;
      if (s.t_ns <= last || !intact(s)) ++bad;
      last = s.t_ns;
      ++received;
    } else {
      std::this_thread::yield();
    }
  }
  producer.join();
  EXPECT_EQ(bad, 0u);
  EXPECT_EQ(received + r.drops(), kItems);
  EXPECT_EQ(r.pushed(), received);
}

// ---------------------------------------------------------------- FrameQueue

camera::FrameHandle frame(camera::FramePool& pool, uint64_t id) {
  camera::FrameHandle h = pool.acquire();
  if (h) h->frame_id = id;
  return h;
}

TEST(FrameQueue, FifoAndPopTimesOutEmpty) {
  auto pool = camera::FramePool::create(8, 64);
  FrameQueue q(4);
  EXPECT_FALSE(q.pop(0));
  for (uint64_t i = 0; i < 3; ++i) q.push(frame(*pool, i));
  for (uint64_t i = 0; i < 3; ++i) {
    camera::FrameHandle h = q.pop(0);
    ASSERT_TRUE(h);
    EXPECT_EQ(h->frame_id, i);
  }
  EXPECT_FALSE(q.pop(0));
  EXPECT_EQ(q.pushed(), 3u);
  EXPECT_EQ(q.drops(), 0u);
}

TEST(FrameQueue, OverflowDropsTheOldestCountsItAndReturnsItsBuffer) {
  auto pool = camera::FramePool::create(8, 64);
  FrameQueue q(3);
  for (uint64_t i = 0; i < 7; ++i) q.push(frame(*pool, i));
  EXPECT_EQ(q.drops(), 4u);
  EXPECT_EQ(q.pushed(), 7u);
  // The four oldest went back to the camera's pool at once, not when the consumer came.
  EXPECT_EQ(pool->free_count(), 8u - 3u);
  for (uint64_t i = 4; i < 7; ++i) {
    camera::FrameHandle h = q.pop(0);
    ASSERT_TRUE(h);
    EXPECT_EQ(h->frame_id, i);  // the newest three, in order
  }
  EXPECT_FALSE(q.pop(0));
  EXPECT_EQ(pool->free_count(), 8u);
}

TEST(FrameQueue, ClearReturnsEveryBufferAndCloseWakesAWaitingConsumer) {
  auto pool = camera::FramePool::create(4, 64);
  FrameQueue q(4);
  for (uint64_t i = 0; i < 4; ++i) q.push(frame(*pool, i));
  EXPECT_EQ(pool->free_count(), 0u);
  q.clear();
  EXPECT_EQ(pool->free_count(), 4u);
  EXPECT_FALSE(q.pop(0));

  std::atomic<bool> returned{false};
  std::thread consumer([&] {
    camera::FrameHandle h = q.pop(600'000);  // would wait 10 minutes without close()
    EXPECT_FALSE(h);
    returned = true;
  });
  q.close();
  consumer.join();
  EXPECT_TRUE(returned);
}

TEST(FrameQueue, TwoThreadsWithPoolBackpressureLoseNothing) {
  // The camera's pool bounds the frames in flight: with a queue as deep as the pool the
  // queue never overflows, and every frame reaches the consumer once, in order.
  constexpr uint64_t kFrames = 20'000;
  auto pool = camera::FramePool::create(4, 64);
  FrameQueue q(4);
  std::thread producer([&] {
    for (uint64_t i = 0; i < kFrames; ++i) {
      camera::FrameHandle h;
      while (!(h = frame(*pool, i))) std::this_thread::yield();  // pool empty: the camera waits
      q.push(std::move(h));
    }
  });
  uint64_t expect = 0, bad = 0;
  while (expect < kFrames) {
    camera::FrameHandle h = q.pop(1000);
    if (!h) continue;
    if (h->frame_id != expect) ++bad;
    expect = h->frame_id + 1;
  }
  producer.join();
  EXPECT_EQ(bad, 0u);
  EXPECT_EQ(q.drops(), 0u);
  EXPECT_EQ(q.pushed(), kFrames);
  EXPECT_EQ(pool->free_count(), 4u);
}

TEST(FrameQueue, TwoThreadsOverflowingDropsOnlyWhatItCountsAndLeaksNoBuffer) {
  constexpr uint64_t kFrames = 20'000;
  auto pool = camera::FramePool::create(8, 64);
  FrameQueue q(2);
  std::atomic<uint64_t> pool_empty{0};
  std::atomic<bool> done{false};
  std::thread producer([&] {
    for (uint64_t i = 0; i < kFrames; ++i) {
      camera::FrameHandle h = frame(*pool, i);
      if (!h) {
        ++pool_empty;  // the camera's own counted drop
        continue;
      }
      q.push(std::move(h));
    }
    done = true;
  });
  uint64_t received = 0, bad = 0;
  int64_t last = -1;
  for (;;) {
    camera::FrameHandle h = q.pop(1);
    if (!h) {
      if (done.load()) {
        h = q.pop(0);
        if (!h) break;
      } else {
        continue;
      }
    }
    if (int64_t(h->frame_id) <= last) ++bad;
    last = int64_t(h->frame_id);
    ++received;
    if (received % 16 == 0) std::this_thread::yield();
  }
  producer.join();
  EXPECT_EQ(bad, 0u);
  EXPECT_EQ(received + q.drops() + pool_empty.load(), kFrames);
  EXPECT_EQ(q.pushed(), received + q.drops());
  EXPECT_EQ(pool->free_count(), 8u);
}

// ---------------------------------------------------------------- MainQueue

bool readable(int fd) {
  pollfd p{fd, POLLIN, 0};
  return poll(&p, 1, 0) == 1 && (p.revents & POLLIN);
}

TEST(MainQueue, PostMakesTheFdReadableAndRunPendingRunsInOrder) {
  MainQueue q;
  EXPECT_FALSE(readable(q.fd()));
  std::vector<int> ran;
  for (int i = 0; i < 5; ++i) q.post([&ran, i] { ran.push_back(i); });
  EXPECT_TRUE(readable(q.fd()));
  EXPECT_TRUE(ran.empty());  // nothing runs on the posting thread
  q.run_pending();
  EXPECT_EQ(ran, (std::vector<int>{0, 1, 2, 3, 4}));
  EXPECT_FALSE(readable(q.fd()));
}

TEST(MainQueue, ATaskPostedByATaskRunsOnTheNextRound) {
  MainQueue q;
  std::vector<int> ran;
  q.post([&] {
    ran.push_back(1);
    q.post([&] { ran.push_back(2); });
  });
  q.run_pending();
  EXPECT_EQ(ran, (std::vector<int>{1}));
  EXPECT_TRUE(readable(q.fd()));  // the wake-up for the second task is not lost
  q.run_pending();
  EXPECT_EQ(ran, (std::vector<int>{1, 2}));
}

TEST(MainQueue, ManyPostersEveryTaskRunsOnceInEachPostersOrder) {
  constexpr int kThreads = 4, kEach = 20'000;
  MainQueue q;
  std::vector<std::vector<int>> seen(kThreads);
  std::vector<std::thread> posters;
  for (int t = 0; t < kThreads; ++t)
    posters.emplace_back([&, t] {
      for (int i = 0; i < kEach; ++i) q.post([&seen, t, i] { seen[size_t(t)].push_back(i); });
    });
  size_t total = 0;
  while (total < size_t(kThreads) * kEach) {
    pollfd p{q.fd(), POLLIN, 0};
    ASSERT_GE(poll(&p, 1, 5000), 0);  // as the epoll thread waits for it
    q.run_pending();
    total = 0;
    for (const auto& s : seen) total += s.size();
  }
  for (auto& t : posters) t.join();
  q.run_pending();
  for (int t = 0; t < kThreads; ++t) {
    ASSERT_EQ(seen[size_t(t)].size(), size_t(kEach));
    for (int i = 0; i < kEach; ++i) ASSERT_EQ(seen[size_t(t)][size_t(i)], i);
  }
}

}  // namespace
}  // namespace nf::rt
