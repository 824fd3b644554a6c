#pragma once
// Shared by the force tests whose peers run in threads of a loaded host.
#include "common/clock.h"
#include "drivers/force/force_sensor.h"

namespace nf::force::test {

// The next sample, waiting out stale and timeout for up to 2 s (a starved peer thread on
// a loaded host is stale for a moment; the tests using this are not about staleness).
inline ReadStatus read_fresh(ForceSensor& s, Reading& rd) {
  const int64_t until = monotonic_now_ns() + 2'000'000'000;
  ReadStatus st;
  do {
    st = s.read(until, rd);
  } while ((st == ReadStatus::stale || st == ReadStatus::timeout) && monotonic_now_ns() < until);
  return st;
}

}  // namespace nf::force::test
