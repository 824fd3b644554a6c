// The import format's CSV reader (frames.csv / forces.csv) on arbitrary file contents.
// It reads from a path, so each input is written to one scratch file first.
#include <unistd.h>

#include <cstdio>
#include <fstream>
#include <string>

#include "session/csv.h"
#include "common/error.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string path = "/tmp/nf-fuzz-csv-" + std::to_string(getpid()) + ".csv";
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data), std::streamsize(size));
  }
  const bool forces = size > 0 && data[0] == 't';  // "t_ns,...": a forces.csv
  const std::vector<std::string> header =
      forces ? std::vector<std::string>{"t_ns", "fx", "fy", "fz", "tx", "ty", "tz"}
             : std::vector<std::string>{"frame", "t_ns"};
  try {
    const nf::session::CsvTable t = nf::session::read_csv(path, header);
    for (size_t r = 0; r < t.rows.size(); ++r) {
      if (t.rows[r].size() != header.size()) __builtin_trap();  // the reader promised this
      try {
        (void)t.integer(r, 0, "an integer");
        for (size_t c = 1; c < header.size(); ++c) (void)t.number(r, c, "a number");
      } catch (const nf::Error&) {
      }
    }
  } catch (const nf::Error&) {
  }
  return 0;
}
