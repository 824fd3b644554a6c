#pragma once
// Phantom frames with their truth for the direction tests (seeded, deterministic).
#include <opencv2/imgproc.hpp>
#include <random>

#include "tools/phantom/phantom.h"

namespace nf::direction::testing {

// Forces of 000's six classes (our frame: docs/force-frame.md), like the phantom's
// direction mode draws them.
inline Eigen::Vector3d class_force(int c, std::mt19937_64& g) {
  std::uniform_real_distribution<double> mag(2.0, 3.0), press(3.0, 5.0), rest(0.05, 0.45);
  std::normal_distribution<double> z(0, 0.15);
  switch (c) {
    case 0:
      return {mag(g), z(g), mag(g)};
    case 1:
      return {-mag(g), z(g), mag(g)};
    case 2:
      return {z(g), mag(g), mag(g)};
    case 3:
      return {z(g), -mag(g), mag(g)};
    case 4:
      return {z(g), z(g), press(g)};
    default:
      return {0.3 * z(g), 0.3 * z(g), rest(g)};
  }
}

// A pose like a finger put down anew (the phantom's direction mode: ±15°, ±15 % ...).
inline phantom::Pose random_pose(std::mt19937_64& g, double spread = 1.0) {
  std::normal_distribution<double> z;
  phantom::Pose p;
  p.angle_deg = std::clamp(5.0 * spread * z(g), -12.0, 12.0);
  p.dx = std::clamp(0.04 * spread * z(g), -0.1, 0.1);
  p.dy = std::clamp(0.03 * spread * z(g), -0.06, 0.06);
  p.scale = std::clamp(1.0 + 0.02 * spread * z(g), 0.95, 1.05);
  return p;
}

// The phantom's nail (all nail regions) under `pose`, CV_8U 0/255.
inline cv::Mat true_nail(const phantom::Renderer& r, const phantom::Pose& pose) {
  const cv::Mat m = r.region_map(pose);
  return (m >= uint8_t(phantom::Region::NailMiddle)) & (m <= uint8_t(phantom::Region::NailOther));
}

// A frame of r's finger under force f and pose p, its camera noise seeded by `seed`.
inline cv::Mat render(const phantom::Renderer& r, const Eigen::Vector3d& f, const phantom::Pose& p, uint64_t seed) {
  std::mt19937_64 g(seed);
  return r.render(f, p, 0.3, 1.0, g);
}

}  // namespace nf::direction::testing
