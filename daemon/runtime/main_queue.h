#pragma once
// Work handed to the main (epoll) thread from other threads: a task queue with an eventfd
// the main loop polls. post() takes a short lock and never waits for the main thread.
#include <sys/eventfd.h>
#include <unistd.h>

#include <cstdint>
#include <functional>
#include <mutex>
#include <vector>

#include "common/error.h"

namespace nf::rt {

class MainQueue {
 public:
  MainQueue() : fd_(eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC)) {
    if (fd_ < 0) throw Error("eventfd failed");
  }
  ~MainQueue() { ::close(fd_); }
  MainQueue(const MainQueue&) = delete;
  MainQueue& operator=(const MainQueue&) = delete;

  int fd() const { return fd_; }

  void post(std::function<void()> task) {
    {
      std::lock_guard lock(mu_);
      tasks_.push_back(std::move(task));
    }
    const uint64_t one = 1;
    ssize_t r = ::write(fd_, &one, sizeof one);
    (void)r;
  }

  // Main thread: runs every task posted so far.
  void run_pending() {
    uint64_t v;
    ssize_t r = ::read(fd_, &v, sizeof v);
    (void)r;
    std::vector<std::function<void()>> batch;
    {
      std::lock_guard lock(mu_);
      batch.swap(tasks_);
    }
    for (auto& t : batch) t();
  }

 private:
  int fd_;
  std::mutex mu_;
  std::vector<std::function<void()>> tasks_;
};

}  // namespace nf::rt
