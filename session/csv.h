#pragma once
// A strict reader for the import format's small CSV files: comma-separated, one header
// line that must match exactly, no quoting (no field of the format needs it). Errors name
// the file, the line and the value.
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace nf::session {

struct CsvTable {
  std::string path;                              // as given, for messages
  std::vector<std::vector<std::string>> rows;    // without the header
  std::vector<int> line;                         // 1-based line number of each row
  std::vector<std::string> header;

  // Field `col` of row `r` as an integer / a finite number; throws nf::Error
  // "path:line: column 'name': value 'x' is not ... (expected ...)".
  int64_t integer(size_t r, size_t col, const char* expected) const;
  double number(size_t r, size_t col, const char* expected) const;
  [[noreturn]] void fail(size_t r, size_t col, const std::string& problem) const;
};

// Reads `path`, requiring exactly `header`. Blank trailing lines are ignored; every other
// line must have header.size() fields.
CsvTable read_csv(const std::filesystem::path& path, const std::vector<std::string>& header);

}  // namespace nf::session
