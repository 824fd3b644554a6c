#pragma once
// The one reader of TOML settings tables: every driver backend, the daemon's configuration
// and the sim rig read their tables through nf::Settings. Every refusal is an nf::Error
//
//     <dotted key> = <value as written>: expected <what was expected>
//
// e.g. "force.netft.rate_hz = 90000: expected 1..7000", "camera.sim.fps = 600.0: expected
// 1..500 1/s", "haptic.controller.kv = [1, 2]: expected a number or an array of 3 numbers,
// each 0..1000". An absent key shows as "(missing)". finish() refuses every key of the table
// that no accessor asked for, so a typo is refused instead of silently falling back to a
// default. Numbers in messages are written by fmt_number ("%.10g"); numbers must be finite
// and inside their range (in_range), everywhere.
#include <array>
#include <cstdint>
#include <initializer_list>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include <Eigen/Core>
#include <toml++/toml.h>

namespace nf {

// "%.10g" of v: the one way a number is written in a message.
std::string fmt_number(double v);
// "[x, y, z]", each by fmt_number.
std::string fmt_number(const Eigen::Vector3d& v);
// A TOML value as it would be written in the file: strings quoted, a float always with a
// decimal point or exponent ("600.0"), arrays element by element, tables as "{...}";
// "(missing)" for nullptr.
std::string shown(const toml::node* n);
// "lo..hi", or "lo..hi unit" when unit is not empty.
std::string range_text(double lo, double hi, std::string_view unit = "");
std::string range_text(int64_t lo, int64_t hi);
// The one range check: v is finite and lo <= v <= hi.
bool in_range(double v, double lo, double hi);
bool in_range(int64_t v, int64_t lo, int64_t hi);

// Throws nf::Error "<path> = <value>: expected <expected>".
[[noreturn]] void refuse_value(std::string_view path, std::string_view value, std::string_view expected);
// For a value already read (a settings struct built in code): throws
// "<path> = <v>: expected lo..hi" (a vector: "<path> = [x, y, z]: expected each lo..hi")
// unless in_range.
void check_range(std::string_view path, double v, double lo, double hi);
void check_range(std::string_view path, const Eigen::Vector3d& v, double lo, double hi);

// A number (T = double) or 3-vector (T = Eigen::Vector3d) member of a settings struct S,
// with its key and range. One list of them serves the parser (Settings::read) and the check
// of a struct built in code (check_ranges), so each range is written once.
template <class S, class T>
struct Field {
  const char* key;
  T S::*member;
  double lo, hi;
};

class Settings {
 public:
  // prefix: the table's dotted path, e.g. "force.netft"; "" for a file's top level.
  Settings(const toml::table& table, std::string prefix);

  const std::string& prefix() const { return prefix_; }
  bool has(std::string_view key) const;

  // Scalars: def when absent. unit, when given, follows the range in messages.
  int64_t integer(std::string_view key, int64_t def, int64_t lo, int64_t hi);
  double number(std::string_view key, double def, double lo, double hi, std::string_view unit = "");
  bool boolean(std::string_view key, bool def);
  std::string string(std::string_view key, std::string_view def);
  // One of `allowed` (a string).
  std::string choice(std::string_view key, std::string_view def, std::initializer_list<std::string_view> allowed);

  // Required: refused as "(missing): expected ... (required)" when absent; a required
  // string must not be empty.
  int64_t required_integer(std::string_view key, int64_t lo, int64_t hi);
  double required_number(std::string_view key, double lo, double hi, std::string_view unit = "");
  std::string required_string(std::string_view key);

  // Optional: nullopt when absent.
  std::optional<int64_t> optional_integer(std::string_view key, int64_t lo, int64_t hi);
  std::optional<double> optional_number(std::string_view key, double lo, double hi, std::string_view unit = "");
  std::optional<std::string> optional_string(std::string_view key);

  // Arrays of exactly n values, each in lo..hi; empty when absent.
  std::vector<double> numbers(std::string_view key, size_t n, double lo, double hi);
  std::vector<int64_t> int_array(std::string_view key, size_t n, int64_t lo, int64_t hi);
  // A non-empty array of strings, each one of allowed; def when absent.
  std::vector<std::string> string_array(std::string_view key, const std::vector<std::string>& def,
                                        std::initializer_list<std::string_view> allowed);
  // Six numbers (a wrench), def when absent.
  std::array<double, 6> six(std::string_view key, const std::array<double, 6>& def, double lo, double hi);
  // A number (the same for x, y, z) or an array of three, each in lo..hi; def when absent.
  Eigen::Vector3d vec3(std::string_view key, const Eigen::Vector3d& def, double lo, double hi);

  // For each field: s.*member = number(key, s.*member, lo, hi) (vec3 for a vector).
  template <class S, class T, size_t N>
  void read(S& s, const std::array<Field<S, T>, N>& fields) {
    for (const Field<S, T>& f : fields) {
      if constexpr (std::is_same_v<T, Eigen::Vector3d>)
        s.*f.member = vec3(f.key, s.*f.member, f.lo, f.hi);
      else
        s.*f.member = number(f.key, s.*f.member, f.lo, f.hi);
    }
  }

  // The node itself (nullptr if absent), marked as read, for values parsed by hand.
  const toml::node* raw(std::string_view key);
  // A sub-table (an empty one if absent); refused if the key is not a table. Read it with
  // Settings(t, path(key)).
  const toml::table& table(std::string_view key);
  // Marks a key as one this table accepts without reading it (listed by finish()).
  void known(std::string_view key) { read_.emplace(key); }

  // "<prefix>.<key>" ("<key>" when the prefix is empty).
  std::string path(std::string_view key) const;
  // Throws nf::Error "<path> = <value as written>: expected <expected>"; for a value that
  // parsed but breaks a rule of its own or across keys.
  [[noreturn]] void refuse(std::string_view key, std::string_view expected) const;
  // Throws nf::Error "<path of the first unread key>: unknown key (known: a, b, ...)".
  void finish() const;

 private:
  const toml::node* get(std::string_view key);

  const toml::table& t_;
  std::string prefix_;
  std::set<std::string, std::less<>> read_;
};

// check_range("<prefix>.<key>", s.*member, lo, hi) for each field.
template <class S, class T, size_t N>
void check_ranges(std::string_view prefix, const S& s, const std::array<Field<S, T>, N>& fields) {
  for (const Field<S, T>& f : fields) check_range(std::string(prefix) + "." + f.key, s.*f.member, f.lo, f.hi);
}

}  // namespace nf
