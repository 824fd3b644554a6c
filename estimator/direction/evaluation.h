#pragma once
// Accuracy of direction decisions, laid out as 000's Tables I–IV: overall, per class and
// per subject, with −fy and −fz merged ("−Fz,y"), without −fy ("No −Fy": frames of the
// other five classes, decided among those five), press vs no press, and the confusion
// matrix.
#include <array>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

#include "estimator/direction/atlas.h"

namespace nf::direction {

struct Tally {
  int64_t n = 0, correct = 0;
  double rate() const { return n ? double(correct) / double(n) : 0.0; }
  void add(bool ok) { ++n, correct += ok; }
};

struct Scores {
  std::array<std::array<int64_t, kClasses>, kClasses> confusion{};  // [truth][decided]
  Tally all, merged_yz, no_fy;
  std::array<Tally, kClasses> per_class{}, per_class_merged{}, per_class_no_fy{};
  Tally press;         // zero vs any other class, on every frame
  Tally fz_zero;       // −fz vs zero, on frames of those two classes (000 Table II, col. 4)
  int64_t layer2 = 0;  // decisions the subject layer made

  void add(int truth, const Decision& d);
};

class Evaluation {
 public:
  void add(const std::string& subject, int truth, const Decision& d);
  const Scores& overall() const { return all_; }
  const std::map<std::string, Scores>& per_subject() const { return subjects_; }

  // Markdown tables: per subject (Table I/III), per class (Table II/IV), confusion.
  std::string tables(const std::string& title) const;
  // {"accuracy", "n", "per_class": {name: {"accuracy","n"}}, "per_subject": {...},
  //  "confusion": {"labels": [...], "counts": [[...]]}, "merged_fy_fz", "no_fy",
  //  "press_vs_no_press", "fz_vs_zero", "layer2_decisions"}
  nlohmann::json to_json() const;

 private:
  Scores all_;
  std::map<std::string, Scores> subjects_;
};

}  // namespace nf::direction
