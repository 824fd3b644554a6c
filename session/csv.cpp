#include "session/csv.h"

#include <charconv>
#include <cmath>
#include <fstream>
#include <sstream>

#include "common/error.h"

namespace nf::session {

namespace {

std::vector<std::string> split(const std::string& line) {
  std::vector<std::string> out;
  size_t start = 0;
  while (true) {
    const size_t comma = line.find(',', start);
    std::string field = line.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    const size_t b = field.find_first_not_of(" \t");
    const size_t e = field.find_last_not_of(" \t");
    out.push_back(b == std::string::npos ? std::string() : field.substr(b, e - b + 1));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (size_t i = 0; i < v.size(); ++i) s += (i ? "," : "") + v[i];
  return s;
}

}  // namespace

void CsvTable::fail(size_t r, size_t col, const std::string& problem) const {
  throw Error(path + ":" + std::to_string(line[r]) + ": column '" + header[col] + "': " + problem);
}

int64_t CsvTable::integer(size_t r, size_t col, const char* expected) const {
  const std::string& s = rows[r][col];
  int64_t v = 0;
  const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ec != std::errc() || p != s.data() + s.size()) {
    fail(r, col, "value '" + s + "' is not an integer (expected " + expected + ")");
  }
  return v;
}

double CsvTable::number(size_t r, size_t col, const char* expected) const {
  const std::string& s = rows[r][col];
  double v = 0;
  const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ec != std::errc() || p != s.data() + s.size() || !std::isfinite(v)) {
    fail(r, col, "value '" + s + "' is not a finite number (expected " + expected + ")");
  }
  return v;
}

CsvTable read_csv(const std::filesystem::path& path, const std::vector<std::string>& header) {
  CsvTable t;
  t.path = path.string();
  t.header = header;
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(t.path + ": cannot open (missing file?)");
  std::string line;
  int n = 0;
  bool have_header = false;
  std::vector<int> blank_lines;
  while (std::getline(in, line)) {
    ++n;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (!have_header) {
      if (n == 1 && line.size() >= 3 && line.compare(0, 3, "\xEF\xBB\xBF") == 0) line.erase(0, 3);
      const auto got = split(line);
      if (got != header) {
        throw Error(t.path + ":1: header is '" + line + "', expected '" + join(header) + "'");
      }
      have_header = true;
      continue;
    }
    if (line.find_first_not_of(" \t") == std::string::npos) {
      blank_lines.push_back(n);
      continue;
    }
    if (!blank_lines.empty()) {
      throw Error(t.path + ":" + std::to_string(blank_lines.front()) + ": blank line inside the table");
    }
    auto fields = split(line);
    if (fields.size() != header.size()) {
      throw Error(t.path + ":" + std::to_string(n) + ": " + std::to_string(fields.size()) +
                  " fields, expected " + std::to_string(header.size()) + " (" + join(header) + ")");
    }
    t.rows.push_back(std::move(fields));
    t.line.push_back(n);
  }
  if (!have_header) throw Error(t.path + ": empty file, expected header '" + join(header) + "'");
  return t;
}

}  // namespace nf::session
