#pragma once
// Wall-clock text for provenance (files' created_utc, events). Measurements never use it:
// their times are CLOCK_MONOTONIC nanoseconds (common/clock.h).
#include <string>

namespace nf {

// "2026-12-13T06:44:05Z"
std::string utc_timestamp();

}  // namespace nf
