#include "drivers/force/settings.h"

#include <cmath>
#include <cstdio>
#include <sstream>

#include "common/error.h"

namespace nf::force {

namespace {

std::string fmt_number(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.10g", v);
  return buf;
}

std::string range(int64_t lo, int64_t hi) { return std::to_string(lo) + ".." + std::to_string(hi); }
std::string range(double lo, double hi) { return fmt_number(lo) + ".." + fmt_number(hi); }

}  // namespace

Settings::Settings(const toml::table& table, std::string prefix)
    : t_(table), prefix_(std::move(prefix)) {}

bool Settings::has(std::string_view key) const { return t_.contains(key); }

std::string Settings::path(std::string_view key) const {
  return prefix_.empty() ? std::string(key) : prefix_ + "." + std::string(key);
}

std::string Settings::shown(std::string_view key) const {
  const toml::node* n = t_.get(key);
  if (!n) return "(missing)";
  std::ostringstream os;
  if (n->is_string())
    os << '"' << n->value_or(std::string_view{}) << '"';
  else if (n->is_floating_point())
    os << fmt_number(n->value_or(0.0));
  else if (n->is_table())
    os << "{...}";
  else if (n->is_array())
    os << "[...]";
  else
    n->visit([&](const auto& v) { os << v; });
  return os.str();
}

void Settings::refuse(std::string_view key, std::string_view expected) const {
  throw Error(path(key) + " = " + shown(key) + ": expected " + std::string(expected));
}

const toml::node* Settings::get(std::string_view key) {
  used_.emplace(key);
  return t_.get(key);
}

int64_t Settings::integer(std::string_view key, int64_t def, int64_t lo, int64_t hi) {
  const toml::node* n = get(key);
  if (!n) return def;
  const auto v = n->value_exact<int64_t>();
  if (!v) refuse(key, "an integer " + range(lo, hi));
  if (*v < lo || *v > hi) refuse(key, range(lo, hi));
  return *v;
}

int64_t Settings::required_integer(std::string_view key, int64_t lo, int64_t hi) {
  if (!has(key)) refuse(key, "an integer " + range(lo, hi) + " (required)");
  return integer(key, 0, lo, hi);
}

double Settings::number(std::string_view key, double def, double lo, double hi) {
  const toml::node* n = get(key);
  if (!n) return def;
  double v = 0;
  if (auto i = n->value_exact<int64_t>())
    v = static_cast<double>(*i);
  else if (auto d = n->value_exact<double>())
    v = *d;
  else
    refuse(key, "a number " + range(lo, hi));
  if (!std::isfinite(v) || v < lo || v > hi) refuse(key, range(lo, hi));
  return v;
}

double Settings::required_number(std::string_view key, double lo, double hi) {
  if (!has(key)) refuse(key, "a number " + range(lo, hi) + " (required)");
  return number(key, 0, lo, hi);
}

bool Settings::boolean(std::string_view key, bool def) {
  const toml::node* n = get(key);
  if (!n) return def;
  const auto v = n->value_exact<bool>();
  if (!v) refuse(key, "true or false");
  return *v;
}

std::string Settings::string(std::string_view key, std::string_view def) {
  const toml::node* n = get(key);
  if (!n) return std::string(def);
  const auto v = n->value_exact<std::string>();
  if (!v) refuse(key, "a string");
  return *v;
}

std::string Settings::required_string(std::string_view key) {
  if (!has(key)) refuse(key, "a string (required)");
  std::string s = string(key, "");
  if (s.empty()) refuse(key, "a non-empty string");
  return s;
}

std::string Settings::choice(std::string_view key, std::string_view def,
                             std::initializer_list<std::string_view> allowed) {
  std::string v = string(key, def);
  std::string list;
  for (std::string_view a : allowed) {
    if (a == v) return v;
    list += (list.empty() ? "" : ", ") + std::string("\"") + std::string(a) + "\"";
  }
  refuse(key, "one of " + list);
}

std::vector<double> Settings::numbers(std::string_view key, size_t n, double lo, double hi) {
  const toml::node* node = get(key);
  const std::string what = "an array of " + std::to_string(n) + " numbers, each " + range(lo, hi);
  if (!node || !node->is_array()) refuse(key, what);
  const toml::array& a = *node->as_array();
  if (a.size() != n) refuse(key, what);
  std::vector<double> out;
  out.reserve(n);
  for (const toml::node& e : a) {
    double v = 0;
    if (auto i = e.value_exact<int64_t>())
      v = static_cast<double>(*i);
    else if (auto d = e.value_exact<double>())
      v = *d;
    else
      refuse(key, what);
    if (!std::isfinite(v) || v < lo || v > hi) refuse(key, what);
    out.push_back(v);
  }
  return out;
}

std::array<double, 6> Settings::six(std::string_view key, const std::array<double, 6>& def,
                                    double lo, double hi) {
  if (!has(key)) {
    used_.emplace(key);
    return def;
  }
  const std::vector<double> v = numbers(key, 6, lo, hi);
  std::array<double, 6> out{};
  for (size_t i = 0; i < 6; ++i) out[i] = v[i];
  return out;
}

void Settings::finish() const {
  for (const auto& [k, v] : t_) {
    if (!used_.contains(k.str())) {
      std::string known;
      for (const std::string& u : used_) known += (known.empty() ? "" : ", ") + u;
      throw Error(path(k.str()) + ": unknown key (known: " + known + ")");
    }
  }
}

}  // namespace nf::force
