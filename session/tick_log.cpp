#include "session/tick_log.h"

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>

#include "common/error.h"

namespace nf::session {

namespace {

TickRow::Phase parse_phase(const std::string& s, bool& ok) {
  ok = true;
  if (s == "calibration") return TickRow::Phase::calibration;
  if (s == "validation") return TickRow::Phase::validation;
  if (s == "rest") return TickRow::Phase::rest;
  for (const char* p : kTickPhases)
    if (s == p) return TickRow::Phase::other;
  ok = false;
  return TickRow::Phase::other;
}

std::string phase_list() {
  std::string s;
  for (const char* p : kTickPhases) s += (s.empty() ? "" : "|") + std::string(p);
  return s;
}

}  // namespace

void write_tick_log_header(std::ostream& out) { out << kTickLogHeader << '\n'; }

void write_tick_row(std::ostream& out, const TickRecord& r) {
  out << r.t_ns << ',' << r.phase << ',' << r.index << ',' << r.sp_phase;
  for (const double* v : {r.desired, r.command, r.measured, r.contact})
    for (int k = 0; k < 3; ++k) out << ',' << v[k];
  out << ',' << r.supervisor << ',' << int(r.engaged) << '\n';
}

std::vector<TickRow> read_tick_log(const std::filesystem::path& file) {
  std::ifstream in(file);
  if (!in) throw Error(file.string() + ": cannot open the tick log");
  std::string line;
  if (!std::getline(in, line) || line != kTickLogHeader)
    throw Error(file.string() + ":1: header '" + line.substr(0, 80) + "', expected '" + kTickLogHeader + "'");
  std::vector<TickRow> rows;
  std::vector<std::string> f;
  f.reserve(kTickColumnCount);
  size_t lineno = 1;
  while (std::getline(in, line)) {
    ++lineno;
    if (line.empty()) continue;
    f.clear();
    size_t start = 0;
    for (;;) {
      const size_t comma = line.find(',', start);
      f.push_back(line.substr(start, comma == std::string::npos ? std::string::npos : comma - start));
      if (comma == std::string::npos) break;
      start = comma + 1;
    }
    auto fail = [&](size_t col, const std::string& what) -> void {
      throw Error(file.string() + ":" + std::to_string(lineno) + ": column '" + kTickColumns[col] + "': value '" +
                  f[col].substr(0, 40) + "': expected " + what);
    };
    if (f.size() != size_t(kTickColumnCount))
      throw Error(file.string() + ":" + std::to_string(lineno) + ": " + std::to_string(f.size()) + " fields, expected " +
                  std::to_string(kTickColumnCount) + " (" + kTickLogHeader + ")");
    TickRow r;
    char* end = nullptr;
    r.t_ns = std::strtoll(f[0].c_str(), &end, 10);
    if (f[0].empty() || *end) fail(0, "an integer time in ns");
    bool ok = false;
    r.phase = parse_phase(f[1], ok);
    if (!ok) fail(1, phase_list());
    r.index = int32_t(std::strtol(f[2].c_str(), &end, 10));
    if (f[2].empty() || *end) fail(2, "an integer setpoint index");
    const long sp = std::strtol(f[3].c_str(), &end, 10);
    if (f[3].empty() || *end || sp < 0 || sp > 2) fail(3, "0 (ramp), 1 (hold) or 2 (done)");
    r.hold = sp == 1;
    float* dst[3] = {r.desired, nullptr, r.measured};
    for (int g = 0; g < 4; ++g) {
      for (int k = 0; k < 3; ++k) {
        const size_t col = size_t(4 + 3 * g + k);
        const double v = std::strtod(f[col].c_str(), &end);
        if (f[col].empty() || *end) fail(col, "a number in N");
        if (g == 3) {
          r.truth[k] = float(v);  // NaN on a real device
        } else if (dst[g]) {
          if (!std::isfinite(v)) fail(col, "a finite force in N");
          dst[g][k] = float(v);
        }
      }
    }
    r.running = f[16] == "running";
    rows.push_back(r);
  }
  return rows;
}

}  // namespace nf::session
