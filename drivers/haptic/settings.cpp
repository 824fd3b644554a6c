#include "drivers/haptic/settings.h"

#include <cmath>
#include <cstdio>
#include <sstream>

#include "common/error.h"

namespace nf::haptic {

std::string fmt_number(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.10g", v);
  return buf;
}

namespace {

std::string range(int64_t lo, int64_t hi) { return std::to_string(lo) + ".." + std::to_string(hi); }
std::string range(double lo, double hi) { return fmt_number(lo) + ".." + fmt_number(hi); }

bool as_number(const toml::node& n, double& v) {
  if (auto i = n.value_exact<int64_t>()) {
    v = static_cast<double>(*i);
    return true;
  }
  if (auto d = n.value_exact<double>()) {
    v = *d;
    return true;
  }
  return false;
}

const toml::table& empty_table() {
  static const toml::table t;
  return t;
}

}  // namespace

Table::Table(const toml::table& table, std::string prefix) : t_(table), prefix_(std::move(prefix)) {}

bool Table::has(std::string_view key) const { return t_.contains(key); }

std::string Table::path(std::string_view key) const {
  return prefix_.empty() ? std::string(key) : prefix_ + "." + std::string(key);
}

std::string Table::shown(std::string_view key) const {
  const toml::node* n = t_.get(key);
  if (!n) return "(missing)";
  std::ostringstream os;
  if (n->is_string()) {
    os << '"' << n->value_or(std::string_view{}) << '"';
  } else if (n->is_floating_point()) {
    os << fmt_number(n->value_or(0.0));
  } else if (n->is_table()) {
    os << "{...}";
  } else if (n->is_array()) {
    os << '[';
    const toml::array& a = *n->as_array();
    for (size_t i = 0; i < a.size(); ++i) {
      double v = 0;
      os << (i ? ", " : "");
      if (as_number(a[i], v))
        os << fmt_number(v);
      else if (const auto str = a[i].value_exact<std::string>())
        os << '"' << *str << '"';
      else
        os << "...";
    }
    os << ']';
  } else {
    n->visit([&](const auto& v) { os << v; });
  }
  return os.str();
}

void Table::refuse(std::string_view key, std::string_view expected) const {
  throw Error(path(key) + " = " + shown(key) + ": expected " + std::string(expected));
}

const toml::node* Table::get(std::string_view key) {
  used_.emplace(key);
  return t_.get(key);
}

int64_t Table::integer(std::string_view key, int64_t def, int64_t lo, int64_t hi) {
  const toml::node* n = get(key);
  if (!n) return def;
  const auto v = n->value_exact<int64_t>();
  if (!v) refuse(key, "an integer " + range(lo, hi));
  if (*v < lo || *v > hi) refuse(key, range(lo, hi));
  return *v;
}

double Table::number(std::string_view key, double def, double lo, double hi) {
  const toml::node* n = get(key);
  if (!n) return def;
  double v = 0;
  if (!as_number(*n, v)) refuse(key, "a number " + range(lo, hi));
  if (!std::isfinite(v) || v < lo || v > hi) refuse(key, range(lo, hi));
  return v;
}

bool Table::boolean(std::string_view key, bool def) {
  const toml::node* n = get(key);
  if (!n) return def;
  const auto v = n->value_exact<bool>();
  if (!v) refuse(key, "true or false");
  return *v;
}

std::string Table::string(std::string_view key, std::string_view def) {
  const toml::node* n = get(key);
  if (!n) return std::string(def);
  const auto v = n->value_exact<std::string>();
  if (!v) refuse(key, "a string");
  return *v;
}

std::string Table::choice(std::string_view key, std::string_view def,
                          std::initializer_list<std::string_view> allowed) {
  std::string v = string(key, def);
  std::string list;
  for (std::string_view a : allowed) {
    if (a == v) return v;
    list += (list.empty() ? "" : ", ") + std::string("\"") + std::string(a) + "\"";
  }
  refuse(key, "one of " + list);
}

Eigen::Vector3d Table::vec3(std::string_view key, const Eigen::Vector3d& def, double lo, double hi) {
  const toml::node* n = get(key);
  if (!n) return def;
  const std::string what = "a number or an array of 3 numbers, each " + range(lo, hi);
  double v = 0;
  if (as_number(*n, v)) {
    if (!std::isfinite(v) || v < lo || v > hi) refuse(key, what);
    return Eigen::Vector3d::Constant(v);
  }
  if (!n->is_array() || n->as_array()->size() != 3) refuse(key, what);
  Eigen::Vector3d out;
  for (int i = 0; i < 3; ++i) {
    if (!as_number((*n->as_array())[static_cast<size_t>(i)], v) || !std::isfinite(v) || v < lo || v > hi)
      refuse(key, what);
    out[i] = v;
  }
  return out;
}

const toml::table& Table::table(std::string_view key) {
  const toml::node* n = get(key);
  if (!n) return empty_table();
  if (!n->is_table()) refuse(key, "a table");
  return *n->as_table();
}

void Table::finish() const {
  for (const auto& [k, v] : t_) {
    if (!used_.contains(k.str())) {
      std::string known;
      for (const std::string& u : used_) known += (known.empty() ? "" : ", ") + u;
      throw Error(path(k.str()) + ": unknown key (known: " + known + ")");
    }
  }
}

}  // namespace nf::haptic
