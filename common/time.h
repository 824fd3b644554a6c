#pragma once
// Wall-clock text for provenance (files' created_utc, events). Measurements never use it:
// their times are CLOCK_MONOTONIC nanoseconds (common/clock.h).
#include <string>

namespace nf {

// "2026-12-13T06:44:05Z"
std::string utc_timestamp();
// The same without separators, for file names: "20261213T064405Z"
std::string compact_utc_timestamp();

}  // namespace nf
