#pragma once
// Small POSIX helpers shared by the backends: waiting on a descriptor until an absolute
// CLOCK_MONOTONIC deadline, reading a datagram with its kernel receive stamp, and mapping
// those stamps onto CLOCK_MONOTONIC.
#include <cerrno>
#include <cstdint>
#include <ctime>
#include <string>

#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstring>

#include "common/clock.h"
#include "common/unique_fd.h"

namespace nf::force {

inline int64_t realtime_now_ns() noexcept {
  timespec ts{};
  clock_gettime(CLOCK_REALTIME, &ts);
  return int64_t{ts.tv_sec} * 1'000'000'000 + ts.tv_nsec;
}

// Kernel socket timestamps (SO_TIMESTAMPNS, SO_TIMESTAMP, SIOCGSTAMP) are CLOCK_REALTIME.
// map() shifts one onto CLOCK_MONOTONIC by the current offset between the clocks, so the
// result is the receive instant free of the delay until our thread ran. The offset is
// measured by reading realtime, monotonic, realtime: only a narrow sandwich (< 20 µs, no
// preemption in between) updates it, so a descheduled reader cannot jitter the stamps.
// A result outside [mono_now - 1 s, mono_now] (a realtime step) falls back to mono_now.
class KernelStampMapper {
 public:
  int64_t map(int64_t t_real_ns, int64_t mono_now_ns) noexcept {
    const int64_t r0 = realtime_now_ns();
    const int64_t m = monotonic_now_ns();
    const int64_t r1 = realtime_now_ns();
    if (r1 - r0 < 20'000) {
      offset_ns_ = r0 + (r1 - r0) / 2 - m;
      have_ = true;
    }
    if (!have_) return mono_now_ns;
    const int64_t t = t_real_ns - offset_ns_;
    if (t > mono_now_ns || t < mono_now_ns - 1'000'000'000) return mono_now_ns;
    return t;
  }

 private:
  int64_t offset_ns_{};
  bool have_{false};
};

// Waits until fd has `events` or the monotonic deadline passes. Returns the poll revents
// (0 on timeout). Never blocks past the deadline.
inline short wait_fd(int fd, short events, int64_t deadline_ns) noexcept {
  for (;;) {
    const int64_t left = deadline_ns - monotonic_now_ns();
    timespec ts{};
    if (left > 0) {
      ts.tv_sec = left / 1'000'000'000;
      ts.tv_nsec = left % 1'000'000'000;
    }
    pollfd p{fd, events, 0};
    const int r = ppoll(&p, 1, &ts, nullptr);
    if (r > 0) return p.revents;
    if (r == 0) return 0;
    if (errno != EINTR) return POLLERR;
  }
}

// One datagram or CAN frame from a non-blocking socket with its receive stamps: the
// monotonic time it was read, and the kernel's CLOCK_REALTIME receive stamp when the socket
// has SO_TIMESTAMPNS (SCM_TIMESTAMPNS) or SO_TIMESTAMP (SCM_TIMESTAMP) on. The two socket
// backends (Net F/T over UDP, ATI over SocketCAN) share it, so both read and stamp alike.
struct Received {
  size_t size = 0;           // bytes read into the buffer
  bool truncated = false;    // the datagram was longer than the buffer (MSG_TRUNC)
  int64_t mono_ns = 0;       // CLOCK_MONOTONIC right after the read
  bool has_kernel_stamp = false;
  int64_t kernel_real_ns = 0;  // the kernel's receive stamp, CLOCK_REALTIME
};
enum class RecvStatus { data, again, error };

// Retries EINTR; `again` when nothing is queued; `error` with errno set on a socket error.
inline RecvStatus recv_stamped(int fd, void* buf, size_t len, Received& out) noexcept {
  for (;;) {
    alignas(cmsghdr) char ctrl[CMSG_SPACE(sizeof(timespec)) + CMSG_SPACE(sizeof(timeval))];
    iovec iov{buf, len};
    msghdr msg{};
    msg.msg_iov = &iov;
    msg.msg_iovlen = 1;
    msg.msg_control = ctrl;
    msg.msg_controllen = sizeof ctrl;
    const ssize_t n = recvmsg(fd, &msg, MSG_DONTWAIT);
    if (n < 0) {
      if (errno == EINTR) continue;
      return errno == EAGAIN || errno == EWOULDBLOCK ? RecvStatus::again : RecvStatus::error;
    }
    out = Received{};
    out.mono_ns = monotonic_now_ns();
    out.size = static_cast<size_t>(n);
    out.truncated = (msg.msg_flags & MSG_TRUNC) != 0;
    for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c; c = CMSG_NXTHDR(&msg, c)) {
      if (c->cmsg_level != SOL_SOCKET) continue;
      if (c->cmsg_type == SCM_TIMESTAMPNS) {
        timespec ts{};
        std::memcpy(&ts, CMSG_DATA(c), sizeof ts);
        out.kernel_real_ns = int64_t{ts.tv_sec} * 1'000'000'000 + ts.tv_nsec;
        out.has_kernel_stamp = true;
      } else if (c->cmsg_type == SCM_TIMESTAMP) {
        timeval tv{};
        std::memcpy(&tv, CMSG_DATA(c), sizeof tv);
        out.kernel_real_ns = int64_t{tv.tv_sec} * 1'000'000'000 + int64_t{tv.tv_usec} * 1000;
        out.has_kernel_stamp = true;
      }
    }
    return RecvStatus::data;
  }
}

std::string errno_text(int err);

}  // namespace nf::force
