#pragma once
// The six force directions of 000 (calibration-free direction classification) and the
// rule that derives a direction from a measured force when a recording has no labels.
//
// Force frame: docs/force-frame.md. The names are 000's, as written in labels.csv
// (docs/session-format.md): "-fz" is the pressing class (fz > 0 in our frame), "-fy" a
// pull toward the palm.
#include <Eigen/Core>
#include <array>
#include <optional>
#include <string>
#include <string_view>

namespace nf::direction {

inline constexpr int kClasses = 6;  // C in 000 §IV-A; C − 1 = 5 discriminants

enum Class : int { kPlusFx = 0, kMinusFx = 1, kPlusFy = 2, kMinusFy = 3, kMinusFz = 4, kZero = 5 };

inline constexpr std::array<const char*, kClasses> kClassNames = {"+fx", "-fx", "+fy", "-fy", "-fz", "zero"};

// Index of a direction name ("+fx" ... "zero"), or nullopt.
std::optional<int> parse_class(std::string_view name);
inline const char* class_name(int c) { return kClassNames.at(size_t(c)); }

// 000 §II: "The lower boundary of the force in each direction is specified as 1.5 N.
// When the normal force is between 0 and −0.5 N [|fz| < 0.5 N here], we view it as zero
// force." 000 does not say how a force with both shear and normal components above the
// bound is named; we name it by its dominant shear component when that component is at
// least min_n and at least `dominance` times the other shear component, "-fz" when both
// shear components are below min_n and fz >= min_n, and leave anything else unlabelled
// (a diagonal shear, or a press between 0.5 and 1.5 N).
struct LabelRule {
  double min_n = 1.5;      // lower bound of a directional force [N]
  double zero_fz_n = 0.5;  // fz below this is the zero class [N]
  double dominance = 2.0;  // dominant shear / other shear, at least
};

// The direction of force `f` = [fx, fy, fz] [N] by `rule`, or nullopt when none applies.
std::optional<int> label_from_force(const Eigen::Vector3d& f, const LabelRule& rule = {});

}  // namespace nf::direction
