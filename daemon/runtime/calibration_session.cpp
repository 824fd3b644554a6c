// Reading a calibration run's session file back: its calib_setpoint events (the resume
// count, the fit frames' hold windows), and the probe child's check of a file to resume.
#include <cstring>
#include <string>

#include <nlohmann/json.hpp>

#include "daemon/runtime/calibration_run.h"
#include "common/error.h"
#include "common/h5.h"
#include "session/events.h"
#include "session/session_file.h"

namespace nf::rt {

namespace fs = std::filesystem;

namespace calib {

std::vector<HoldWindow> read_hold_windows(const fs::path& path) {
  std::vector<HoldWindow> out;
  // Read-only, also when the writer was killed (still marked open for SWMR writing).
  for (const session::Event& e : session::read_events(session::open_session_file(path))) {
    auto j = nlohmann::json::parse(e.json, nullptr, false);
    if (j.is_discarded() || j.value("event", "") != "calib_setpoint") continue;
    HoldWindow w;
    const std::string ph = j.value("phase", "");
    w.phase = ph == "validation" ? CalPhase::validation : CalPhase::calibration;
    w.index = j.value("index", 0);
    w.start_ns = j.value("hold_start_t_ns", int64_t{0});
    w.end_ns = j.value("hold_end_t_ns", int64_t{0});
    out.push_back(w);
  }
  return out;
}

}  // namespace calib

void read_calibration_session(const std::filesystem::path& path) {
  // What the recorder's append (session/stream_writer.cpp) reads before it writes.
  session::check_recording(path);
  (void)calib::read_hold_windows(path);
}

}  // namespace nf::rt
