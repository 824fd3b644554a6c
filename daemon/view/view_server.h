#pragma once
// `nailforce view` (docs/view.md): a separate process that reads nailforced's data socket
// (predictions, status, calibration progress, `frames` JPEG previews) and serves one page
// over HTTP (cpp-httplib), localhost-only unless allowed otherwise:
//
//   GET  /            the page (embedded; plain JS + Chart.js from Debian's libjs-chart.js)
//   GET  /js/chart.js  Chart.js, read from /usr/share/javascript/chart.js/
//   GET  /events       Server-Sent Events: status, calibration, prediction (batched),
//                      frame (metadata; the image is /frame.jpg), event, link; at most
//                      `max_hz` writes per second per browser
//   GET  /frame.jpg    the latest preview frame
//   GET  /api/state    a snapshot (status, calibration, link, control access, reports)
//   GET  /report/PATH  a file under the sessions directory, read-only, no traversal
//   POST /control/...  forwarded to the control socket, only if this process can open it
#include <iosfwd>
#include <string>

namespace nf::view {

struct Options {
  std::string host = "127.0.0.1";
  int port = 8470;                 // 0: any free port (printed on stdout)
  bool allow_remote = false;       // serve on a non-loopback address
  std::string data_socket;         // the daemon's data socket
  std::string control_socket;      // the daemon's control socket
  std::string sessions_dir;        // "": the daemon's (status.session_dir)
  std::string chartjs = "/usr/share/javascript/chart.js/chart.min.js";
  int max_hz = 30;                 // SSE writes per second per browser
};

// "HOST:PORT", "[V6]:PORT", "PORT" or "HOST". Returns false (and why) when malformed.
bool parse_listen(const std::string& s, std::string& host, int& port, std::string& why);
// 127.0.0.0/8, ::1, "localhost".
bool is_loopback(const std::string& host);

// Runs until SIGINT/SIGTERM. Returns the process exit code (0 clean stop, 1 cannot listen).
int run(const Options& o, std::ostream& out, std::ostream& err);

}  // namespace nf::view
