#pragma once
// The events of a session file (/events/t_ns, /events/json; docs/daemon.md "Recorded
// datasets"): one JSON object per row with its time, e.g. {"event": "tare", ...}. The
// recorder appends them through its streaming writer (StreamWriter::append_event, which
// writes each row with write_event_row); readers take them all with read_events.
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "common/h5.h"

namespace nf::session {

struct Event {
  int64_t t_ns{};    // host CLOCK_MONOTONIC. Unit: [ns]
  std::string json;  // as written: the writer cuts it at format::kEventBytes - 1 bytes
};

// The element type of /events/json: fixed-length, NUL-padded UTF-8 strings.
h5::Handle event_json_type();

// Writes event row ROW: /events/t_ns first, then /events/json (JSON cut to
// format::kEventBytes - 1 bytes). The datasets must already hold ROW + 1 rows or be
// extendible. Throws nf::Error naming the file and dataset.
void write_event_row(hid_t t_ds, hid_t json_ds, hid_t json_type, uint64_t row, int64_t t_ns, std::string_view json);

// Every event of a session file, in file order: the rows both datasets have (a file cut
// off between the two writes of an event has one /events/t_ns row more). None for a file
// without /events (an import). read_events(PATH) opens PATH read-only, also while a
// recorder writes it or after one was killed (session_file.h open_session_file), and
// checks that it is a session file. Throws nf::Error naming the file.
std::vector<Event> read_events(const h5::File& f);
std::vector<Event> read_events(const std::filesystem::path& file);

}  // namespace nf::session
