#include "common/settings.h"

#include <cmath>
#include <cstdio>
#include <sstream>
#include <type_traits>

#include "common/error.h"

namespace nf {

namespace {

bool as_number(const toml::node& n, double& v) {
  if (const auto i = n.value_exact<int64_t>()) {
    v = static_cast<double>(*i);
    return true;
  }
  if (const auto d = n.value_exact<double>()) {
    v = *d;
    return true;
  }
  return false;
}

std::optional<double> number_in(const toml::node& n, double lo, double hi) {
  double v = 0;
  if (!as_number(n, v) || !in_range(v, lo, hi)) return std::nullopt;
  return v;
}

std::optional<int64_t> integer_in(const toml::node& n, int64_t lo, int64_t hi) {
  const auto v = n.value_exact<int64_t>();
  if (!v || !in_range(*v, lo, hi)) return std::nullopt;
  return v;
}

// "\"a\", \"b\", \"c\""
std::string quoted_list(std::initializer_list<std::string_view> allowed) {
  std::string list;
  for (std::string_view a : allowed) list += (list.empty() ? "\"" : ", \"") + std::string(a) + "\"";
  return list;
}

std::optional<std::string> string_in(const toml::node& n, std::initializer_list<std::string_view> allowed) {
  auto v = n.value_exact<std::string>();
  if (!v) return std::nullopt;
  for (std::string_view a : allowed)
    if (*v == a) return v;
  return std::nullopt;
}

// The elements of the array `node` (nullopt when absent), each converted by take (nullopt:
// refused with `what`): exactly n of them, or at least one when n is 0.
template <class Take, class V = typename std::invoke_result_t<Take, const toml::node&>::value_type>
std::optional<std::vector<V>> elements(const Settings& s, const toml::node* node, std::string_view key, size_t n,
                                       const std::string& what, Take take) {
  if (node == nullptr) return std::nullopt;
  const toml::array* a = node->as_array();
  if (a == nullptr || (n > 0 ? a->size() != n : a->empty())) s.refuse(key, what);
  std::vector<V> out;
  out.reserve(a->size());
  for (const toml::node& e : *a) {
    auto v = take(e);
    if (!v) s.refuse(key, what);
    out.push_back(std::move(*v));
  }
  return out;
}

const toml::table& empty_table() {
  static const toml::table t;
  return t;
}

void show(std::ostringstream& os, const toml::node& n) {
  if (const auto* s = n.as_string()) {
    os << '"' << s->get() << '"';
  } else if (const auto* i = n.as_integer()) {
    os << i->get();
  } else if (const auto* f = n.as_floating_point()) {
    const std::string text = fmt_number(f->get());
    os << text;
    // 600.0 was written as a float: say so (an integer key refuses it for that reason).
    if (text.find_first_not_of("-0123456789") == std::string::npos) os << ".0";
  } else if (const auto* b = n.as_boolean()) {
    os << (b->get() ? "true" : "false");
  } else if (const auto* a = n.as_array()) {
    os << '[';
    for (size_t k = 0; k < a->size(); ++k) {
      if (k > 0) os << ", ";
      show(os, (*a)[k]);
    }
    os << ']';
  } else if (n.is_table()) {
    os << "{...}";
  } else {
    n.visit([&](const auto& v) { os << v; });  // a date, time or date-time, as TOML writes it
  }
}

}  // namespace

std::string fmt_number(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.10g", v);
  return buf;
}

std::string fmt_number(const Eigen::Vector3d& v) {
  return "[" + fmt_number(v.x()) + ", " + fmt_number(v.y()) + ", " + fmt_number(v.z()) + "]";
}

std::string shown(const toml::node* n) {
  if (n == nullptr) return "(missing)";
  std::ostringstream os;
  show(os, *n);
  return os.str();
}

std::string range_text(double lo, double hi, std::string_view unit) {
  std::string r = fmt_number(lo) + ".." + fmt_number(hi);
  if (!unit.empty()) r += " " + std::string(unit);
  return r;
}

std::string range_text(int64_t lo, int64_t hi) { return std::to_string(lo) + ".." + std::to_string(hi); }

bool in_range(double v, double lo, double hi) { return std::isfinite(v) && v >= lo && v <= hi; }

bool in_range(int64_t v, int64_t lo, int64_t hi) { return v >= lo && v <= hi; }

void refuse_value(std::string_view path, std::string_view value, std::string_view expected) {
  throw Error(std::string(path) + " = " + std::string(value) + ": expected " + std::string(expected));
}

void check_range(std::string_view path, double v, double lo, double hi) {
  if (!in_range(v, lo, hi)) refuse_value(path, fmt_number(v), range_text(lo, hi));
}

void check_range(std::string_view path, const Eigen::Vector3d& v, double lo, double hi) {
  for (int k = 0; k < 3; ++k)
    if (!in_range(v[k], lo, hi)) refuse_value(path, fmt_number(v), "each " + range_text(lo, hi));
}

// --- Settings -----------------------------------------------------------------------------

Settings::Settings(const toml::table& table, std::string prefix) : t_(table), prefix_(std::move(prefix)) {}

bool Settings::has(std::string_view key) const { return t_.contains(key); }

std::string Settings::path(std::string_view key) const {
  return prefix_.empty() ? std::string(key) : prefix_ + "." + std::string(key);
}

void Settings::refuse(std::string_view key, std::string_view expected) const {
  refuse_value(path(key), shown(t_.get(key)), expected);
}

const toml::node* Settings::get(std::string_view key) {
  read_.emplace(key);
  return t_.get(key);
}

const toml::node* Settings::raw(std::string_view key) { return get(key); }

int64_t Settings::integer(std::string_view key, int64_t def, int64_t lo, int64_t hi) {
  const toml::node* n = get(key);
  if (n == nullptr) return def;
  const auto v = n->value_exact<int64_t>();
  if (!v) refuse(key, "an integer " + range_text(lo, hi));
  if (!in_range(*v, lo, hi)) refuse(key, range_text(lo, hi));
  return *v;
}

double Settings::number(std::string_view key, double def, double lo, double hi, std::string_view unit) {
  const toml::node* n = get(key);
  if (n == nullptr) return def;
  double v = 0;
  if (!as_number(*n, v)) refuse(key, "a number " + range_text(lo, hi, unit));
  if (!in_range(v, lo, hi)) refuse(key, range_text(lo, hi, unit));
  return v;
}

bool Settings::boolean(std::string_view key, bool def) {
  const toml::node* n = get(key);
  if (n == nullptr) return def;
  const auto v = n->value_exact<bool>();
  if (!v) refuse(key, "true or false");
  return *v;
}

std::string Settings::string(std::string_view key, std::string_view def) {
  const toml::node* n = get(key);
  if (n == nullptr) return std::string(def);
  const auto v = n->value_exact<std::string>();
  if (!v) refuse(key, "a string");
  return *v;
}

std::string Settings::choice(std::string_view key, std::string_view def,
                             std::initializer_list<std::string_view> allowed) {
  const toml::node* n = get(key);
  if (n == nullptr) return std::string(def);
  auto v = string_in(*n, allowed);
  if (!v) refuse(key, "one of " + quoted_list(allowed));
  return std::move(*v);
}

int64_t Settings::required_integer(std::string_view key, int64_t lo, int64_t hi) {
  if (!has(key)) refuse(key, "an integer " + range_text(lo, hi) + " (required)");
  return integer(key, 0, lo, hi);
}

double Settings::required_number(std::string_view key, double lo, double hi, std::string_view unit) {
  if (!has(key)) refuse(key, "a number " + range_text(lo, hi, unit) + " (required)");
  return number(key, 0, lo, hi, unit);
}

std::string Settings::required_string(std::string_view key) {
  if (!has(key)) refuse(key, "a string (required)");
  std::string s = string(key, "");
  if (s.empty()) refuse(key, "a non-empty string");
  return s;
}

std::optional<int64_t> Settings::optional_integer(std::string_view key, int64_t lo, int64_t hi) {
  if (!has(key)) {
    known(key);
    return std::nullopt;
  }
  return integer(key, 0, lo, hi);
}

std::optional<double> Settings::optional_number(std::string_view key, double lo, double hi, std::string_view unit) {
  if (!has(key)) {
    known(key);
    return std::nullopt;
  }
  return number(key, 0, lo, hi, unit);
}

std::optional<std::string> Settings::optional_string(std::string_view key) {
  if (!has(key)) {
    known(key);
    return std::nullopt;
  }
  return string(key, "");
}

std::vector<double> Settings::numbers(std::string_view key, size_t n, double lo, double hi) {
  const std::string what = "an array of " + std::to_string(n) + " numbers, each " + range_text(lo, hi);
  return elements(*this, get(key), key, n, what, [&](const toml::node& e) { return number_in(e, lo, hi); })
      .value_or(std::vector<double>{});
}

std::vector<int64_t> Settings::int_array(std::string_view key, size_t n, int64_t lo, int64_t hi) {
  const std::string what = "an array of " + std::to_string(n) + " integers, each " + range_text(lo, hi);
  return elements(*this, get(key), key, n, what, [&](const toml::node& e) { return integer_in(e, lo, hi); })
      .value_or(std::vector<int64_t>{});
}

std::vector<std::string> Settings::string_array(std::string_view key, const std::vector<std::string>& def,
                                                std::initializer_list<std::string_view> allowed) {
  const std::string what = "a non-empty array of " + quoted_list(allowed);
  return elements(*this, get(key), key, 0, what, [&](const toml::node& e) { return string_in(e, allowed); })
      .value_or(def);
}

std::array<double, 6> Settings::six(std::string_view key, const std::array<double, 6>& def, double lo, double hi) {
  const std::vector<double> v = numbers(key, 6, lo, hi);
  if (v.empty()) return def;
  std::array<double, 6> out{};
  for (size_t i = 0; i < 6; ++i) out[i] = v[i];
  return out;
}

Eigen::Vector3d Settings::vec3(std::string_view key, const Eigen::Vector3d& def, double lo, double hi) {
  const toml::node* n = get(key);
  if (n == nullptr) return def;
  const std::string what = "a number or an array of 3 numbers, each " + range_text(lo, hi);
  if (!n->is_array()) {
    const auto v = number_in(*n, lo, hi);
    if (!v) refuse(key, what);
    return Eigen::Vector3d::Constant(*v);
  }
  const auto v = elements(*this, n, key, 3, what, [&](const toml::node& e) { return number_in(e, lo, hi); });
  return Eigen::Vector3d((*v)[0], (*v)[1], (*v)[2]);
}

const toml::table& Settings::table(std::string_view key) {
  const toml::node* n = get(key);
  if (n == nullptr) return empty_table();
  if (!n->is_table()) refuse(key, "a table");
  return *n->as_table();
}

void Settings::finish() const {
  for (const auto& [k, v] : t_) {
    (void)v;
    if (read_.contains(k.str())) continue;
    std::string known;
    for (const std::string& r : read_) known += (known.empty() ? "" : ", ") + r;
    throw Error(path(k.str()) + ": unknown key (known: " + known + ")");
  }
}

}  // namespace nf
