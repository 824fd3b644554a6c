#pragma once
// Force frame and units: docs/force-frame.md is the one statement of them.
//   +fx  lateral, toward image right when the finger points up in the image  [N]
//   +fy  longitudinal, toward the fingertip                                 [N]
//   +fz  normal, pressing on the fingerpad; fz >= 0 in contact              [N]
//   tx, ty, tz  torques about those axes                                    [N·m]
// Times are integer nanoseconds of the host CLOCK_MONOTONIC.
#include <array>
#include <cstdint>

#include <Eigen/Core>

namespace nf {

using Force3 = Eigen::Vector3d;  // [fx, fy, fz]. Unit: [N]

// One six-axis sample from a force/torque sensor.
struct ForceSample {
  int64_t t_ns{};                // host CLOCK_MONOTONIC at read. Unit: [ns]
  std::array<double, 6> w{};     // fx, fy, fz [N]; tx, ty, tz [N·m]

  Force3 force() const { return {w[0], w[1], w[2]}; }
};

inline constexpr const char* kWrenchColumns[6] = {"fx", "fy", "fz", "tx", "ty", "tz"};
inline constexpr const char* kWrenchUnits[6] = {"N", "N", "N", "N*m", "N*m", "N*m"};

}  // namespace nf
