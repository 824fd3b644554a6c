#pragma once
// The tick log of a calibration run (SESSION.ticks.csv beside its session file; docs/
// calibration.md "Run report"): one CSV row per 500 Hz control tick, what the program
// asked, what the supervisor sent and what the sensor and (sim) the plant measured.
// Forces in the sensor frame of docs/force-frame.md, newtons. Its one writer and reader.
#include <cstdint>
#include <filesystem>
#include <ostream>
#include <vector>

namespace nf::session {

inline constexpr int kTickColumnCount = 18;
inline constexpr const char* kTickColumns[kTickColumnCount] = {
    "t_ns", "phase", "index", "sp_phase", "fd_x", "fd_y", "fd_z", "u_x", "u_y",
    "u_z",  "fm_x",  "fm_y",  "fm_z",     "ft_x", "ft_y", "ft_z", "supervisor", "engaged"};
// The first line: the columns, comma-separated.
inline constexpr const char* kTickLogHeader =
    "t_ns,phase,index,sp_phase,fd_x,fd_y,fd_z,u_x,u_y,u_z,fm_x,fm_y,fm_z,ft_x,ft_y,ft_z,supervisor,engaged";
// The values of `phase` (the run's program phases, daemon/runtime/haptic_path.h CalPhase).
inline constexpr const char* kTickPhases[] = {"none", "engage", "calibration", "validation",
                                              "rest", "unload", "landing",     "done"};

// One tick as written: every column.
struct TickRecord {
  int64_t t_ns{};              // host CLOCK_MONOTONIC. Unit: [ns]
  const char* phase = "none";  // one of kTickPhases
  int32_t index{-1};           // setpoint index within the phase
  int sp_phase{};              // the setpoint's own phase: 0 ramp, 1 hold, 2 done
  double desired[3]{};         // fd: program setpoint. Unit: [N]
  double command[3]{};         // u: supervisor output sent to the device. Unit: [N]
  double measured[3]{};        // fm: force sensor. Unit: [N]
  double contact[3]{};         // ft: sim plant's true contact force; NaN on a real device. Unit: [N]
  const char* supervisor = ""; // the supervisor's state: running, ramping_down, stopped
  bool engaged{};
};

// Writes kTickLogHeader and a newline (the first line of a new log).
void write_tick_log_header(std::ostream& out);
// Writes one row in the stream's number format (the default: 6 significant digits).
void write_tick_row(std::ostream& out, const TickRecord& r);

// One tick as read: what the tracking analysis needs (daemon/offline/tracking.h), compact
// for a long run's hundreds of thousands of rows.
struct TickRow {
  enum class Phase : uint8_t { other, calibration, validation, rest };
  int64_t t_ns{};
  Phase phase{Phase::other};
  int32_t index{-1};
  bool hold{};          // sp_phase == hold
  bool running{};       // supervisor running (not stopping/latched)
  float desired[3]{};   // program setpoint. Unit: [N]
  float measured[3]{};  // force sensor. Unit: [N]
  float truth[3]{};     // sim plant's contact force; NaN on a real device. Unit: [N]
};

// Reads a tick log. Throws nf::Error naming file:line (the header is line 1), the column
// and the value.
std::vector<TickRow> read_tick_log(const std::filesystem::path& file);

}  // namespace nf::session
