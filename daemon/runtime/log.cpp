#include "daemon/runtime/log.h"

#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <string>
#include <unordered_map>

#include "common/clock.h"

namespace nf::rt {

namespace {

std::atomic<int> g_max_level{int(Level::info)};

struct Limit {
  int64_t window_start_ns = 0;
  int shown = 0;
  int suppressed = 0;
};
std::mutex g_limit_mu;
std::unordered_map<std::string, Limit> g_limits;

constexpr int kBurst = 5;
constexpr int64_t kInterval_ns = 10'000'000'000;

void vwrite(Level level, const char* suffix, const char* fmt, va_list ap) {
  char body[2048];
  vsnprintf(body, sizeof body, fmt, ap);
  char line[2200];
  int n = snprintf(line, sizeof line, "<%d>%s%s\n", int(level), body, suffix);
  if (n < 0) return;
  if (size_t(n) >= sizeof line) n = int(sizeof line) - 1, line[n - 1] = '\n';
  // One write() per line: lines from different threads do not interleave.
  ssize_t r = ::write(STDERR_FILENO, line, size_t(n));
  (void)r;
}

}  // namespace

void set_log_level(Level max_level) { g_max_level.store(int(max_level)); }

void log(Level level, const char* fmt, ...) {
  if (int(level) > g_max_level.load(std::memory_order_relaxed)) return;
  va_list ap;
  va_start(ap, fmt);
  vwrite(level, "", fmt, ap);
  va_end(ap);
}

void log_limited(const char* key, Level level, const char* fmt, ...) {
  if (int(level) > g_max_level.load(std::memory_order_relaxed)) return;
  int suppressed = 0;
  {
    std::lock_guard lock(g_limit_mu);
    Limit& l = g_limits[key];
    const int64_t now = monotonic_now_ns();
    if (now - l.window_start_ns > kInterval_ns) {
      suppressed = l.suppressed;
      l = Limit{now, 0, 0};
    }
    if (l.shown >= kBurst) {
      ++l.suppressed;
      return;
    }
    ++l.shown;
  }
  char suffix[96] = "";
  if (suppressed > 0) snprintf(suffix, sizeof suffix, " (%d similar messages suppressed)", suppressed);
  va_list ap;
  va_start(ap, fmt);
  vwrite(level, suffix, fmt, ap);
  va_end(ap);
}

}  // namespace nf::rt
