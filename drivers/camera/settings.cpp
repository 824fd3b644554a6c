#include "drivers/camera/settings.h"

#include <cmath>
#include <sstream>

#include "common/error.h"

namespace nf::camera {

namespace {
std::string fmt_num(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}
}  // namespace

void show(std::ostringstream& s, const toml::node& n);

SettingsReader::SettingsReader(const toml::table& table, std::string prefix)
    : table_(table), prefix_(std::move(prefix)) {}

const toml::node* SettingsReader::get(const char* key) {
  read_.insert(key);
  return table_.get(key);
}

// A value as it would be written in the TOML file.
void show(std::ostringstream& s, const toml::node& n) {
  if (n.is_string()) {
    s << '"' << n.as_string()->get() << '"';
  } else if (n.is_integer()) {
    s << n.as_integer()->get();
  } else if (n.is_floating_point()) {
    const double v = n.as_floating_point()->get();
    s << v;
    if (std::isfinite(v) && v == std::floor(v) && std::abs(v) < 1e15) s << ".0";
  } else if (n.is_boolean()) {
    s << (n.as_boolean()->get() ? "true" : "false");
  } else if (n.is_array()) {
    s << '[';
    bool first = true;
    for (const toml::node& e : *n.as_array()) {
      s << (first ? "" : ", ");
      show(s, e);
      first = false;
    }
    s << ']';
  } else if (n.is_table()) {
    s << "(a table)";
  } else {
    s << "(a date/time)";
  }
}

std::string SettingsReader::shown(const char* key) const {
  const toml::node* n = table_.get(key);
  if (n == nullptr) return "(missing)";
  std::ostringstream s;
  show(s, *n);
  return s.str();
}

void SettingsReader::fail(const char* key, const std::string& expectation) const {
  throw Error(prefix_ + "." + key + " = " + shown(key) + ": expected " + expectation);
}

double SettingsReader::number(const char* key, double def, double lo, double hi,
                              const char* unit) {
  const toml::node* n = get(key);
  const std::string range = fmt_num(lo) + ".." + fmt_num(hi) + (*unit ? " " : "") + unit;
  if (n == nullptr) return def;
  if (!n->is_number()) fail(key, "a number " + range);
  const double v = n->value<double>().value_or(NAN);
  if (!std::isfinite(v) || v < lo || v > hi) fail(key, range);
  return v;
}

std::optional<double> SettingsReader::optional_number(const char* key, double lo, double hi) {
  if (!table_.contains(key)) {
    read_.insert(key);
    return std::nullopt;
  }
  return number(key, 0, lo, hi);
}

int64_t SettingsReader::integer(const char* key, int64_t def, int64_t lo, int64_t hi) {
  const toml::node* n = get(key);
  const std::string range = std::to_string(lo) + ".." + std::to_string(hi);
  if (n == nullptr) return def;
  if (!n->is_integer()) fail(key, "an integer " + range);
  const int64_t v = n->as_integer()->get();
  if (v < lo || v > hi) fail(key, range);
  return v;
}

bool SettingsReader::boolean(const char* key, bool def) {
  const toml::node* n = get(key);
  if (n == nullptr) return def;
  if (!n->is_boolean()) fail(key, "true or false");
  return n->as_boolean()->get();
}

std::string SettingsReader::string(const char* key, const std::string& def) {
  const toml::node* n = get(key);
  if (n == nullptr) return def;
  if (!n->is_string()) fail(key, "a string");
  return n->as_string()->get();
}

std::optional<std::string> SettingsReader::optional_string(const char* key) {
  if (!table_.contains(key)) {
    read_.insert(key);
    return std::nullopt;
  }
  return string(key, "");
}

std::string SettingsReader::choice(const char* key, const std::string& def,
                                   std::initializer_list<const char*> allowed) {
  std::string list;
  for (const char* a : allowed) list += std::string(list.empty() ? "" : ", ") + '"' + a + '"';
  const toml::node* n = get(key);
  if (n == nullptr) return def;
  if (!n->is_string()) fail(key, "one of " + list);
  const std::string v = n->as_string()->get();
  for (const char* a : allowed)
    if (v == a) return v;
  fail(key, "one of " + list);
}

std::vector<int64_t> SettingsReader::int_array(const char* key, size_t n, int64_t lo, int64_t hi) {
  const toml::node* node = get(key);
  const std::string what = "an array of " + std::to_string(n) + " integers " +
                           std::to_string(lo) + ".." + std::to_string(hi);
  if (node == nullptr) return {};
  const toml::array* a = node->as_array();
  if (a == nullptr || a->size() != n) fail(key, what);
  std::vector<int64_t> out;
  for (const toml::node& e : *a) {
    if (!e.is_integer()) fail(key, what);
    const int64_t v = e.as_integer()->get();
    if (v < lo || v > hi) fail(key, what);
    out.push_back(v);
  }
  return out;
}

std::vector<double> SettingsReader::number_array(const char* key, size_t n, double lo,
                                                 double hi) {
  const toml::node* node = get(key);
  const std::string what =
      "an array of " + std::to_string(n) + " numbers " + fmt_num(lo) + ".." + fmt_num(hi);
  if (node == nullptr) return {};
  const toml::array* a = node->as_array();
  if (a == nullptr || a->size() != n) fail(key, what);
  std::vector<double> out;
  for (const toml::node& e : *a) {
    if (!e.is_number()) fail(key, what);
    const double v = e.value<double>().value_or(NAN);
    if (!std::isfinite(v) || v < lo || v > hi) fail(key, what);
    out.push_back(v);
  }
  return out;
}

std::vector<std::string> SettingsReader::string_array(
    const char* key, const std::vector<std::string>& def,
    std::initializer_list<const char*> allowed) {
  std::string list;
  for (const char* a : allowed) list += std::string(list.empty() ? "" : ", ") + '"' + a + '"';
  const std::string what = "a non-empty array of " + list;
  const toml::node* node = get(key);
  if (node == nullptr) return def;
  const toml::array* a = node->as_array();
  if (a == nullptr || a->empty()) fail(key, what);
  std::vector<std::string> out;
  for (const toml::node& e : *a) {
    if (!e.is_string()) fail(key, what);
    const std::string v = e.as_string()->get();
    bool ok = false;
    for (const char* al : allowed) ok = ok || v == al;
    if (!ok) fail(key, what);
    out.push_back(v);
  }
  return out;
}

std::optional<int64_t> SettingsReader::optional_integer(const char* key, int64_t lo, int64_t hi) {
  if (!table_.contains(key)) {
    read_.insert(key);
    return std::nullopt;
  }
  return integer(key, 0, lo, hi);
}

void SettingsReader::finish() const {
  for (const auto& [k, v] : table_) {
    const std::string key(k.str());
    if (read_.count(key) == 0) {
      std::string known;
      for (const std::string& r : read_) known += (known.empty() ? "" : ", ") + r;
      throw Error(prefix_ + "." + key + ": unknown key (known: " + known + ")");
    }
  }
}

}  // namespace nf::camera
