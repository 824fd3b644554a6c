#include "daemon/runtime/event_loop.h"

#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <string>

#include "common/error.h"

namespace nf::rt {

EventLoop::EventLoop() : ep_(epoll_create1(EPOLL_CLOEXEC)) {
  if (ep_ < 0) throw Error(std::string("epoll_create1: ") + std::strerror(errno));
}

EventLoop::~EventLoop() { ::close(ep_); }

void EventLoop::add(int fd, uint32_t events, Callback cb) {
  epoll_event ev{};
  ev.events = events;
  ev.data.fd = fd;
  if (epoll_ctl(ep_, EPOLL_CTL_ADD, fd, &ev) < 0)
    throw Error("epoll_ctl(ADD, fd " + std::to_string(fd) + "): " + std::strerror(errno));
  cbs_[fd] = std::make_shared<Callback>(std::move(cb));
}

void EventLoop::modify(int fd, uint32_t events) {
  epoll_event ev{};
  ev.events = events;
  ev.data.fd = fd;
  epoll_ctl(ep_, EPOLL_CTL_MOD, fd, &ev);
}

void EventLoop::remove(int fd) {
  epoll_ctl(ep_, EPOLL_CTL_DEL, fd, nullptr);
  cbs_.erase(fd);
}

bool EventLoop::run_once(int timeout_ms) {
  epoll_event evs[64];
  const int n = epoll_wait(ep_, evs, 64, timeout_ms);
  if (n < 0) return errno == EINTR;
  for (int i = 0; i < n; ++i) {
    auto it = cbs_.find(evs[i].data.fd);
    if (it == cbs_.end()) continue;  // removed by an earlier callback of this batch
    std::shared_ptr<Callback> cb = it->second;
    (*cb)(evs[i].events);
  }
  return true;
}

}  // namespace nf::rt
