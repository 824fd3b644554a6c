#pragma once
// The simulated rig for nailforced: a finger pressing on a six-axis sensor under a camera,
// with no hardware. Three parts:
//   ContactForce   the true contact force over time. Today: ScriptedProfile, a seeded
//                  script of ramps and holds inside the friction cone. Issue 8 replaces it
//                  with the haptic plant (device + controller) behind the same interface.
//   SimRig::at     the sim force sensor's truth (drivers/force/sim_sensor.h ForceTruth):
//                  the contact force; the sensor adds its own noise, bias and dropouts.
//   SimRig::render the sim camera's renderer (drivers/camera CameraDeps::renderer): the
//                  phantom finger (tools/phantom) in the coloration state of the tissue:
//                  phantom::TissueState, a first-order lag of the contact force with the
//                  subject's tau for the classic family, per-pixel lags for the others
//                  ([sim] family, docs/phantom.md "Population families").
// Everything is a function of time and seeds: the same times give the same frames.
#include <cstdint>
#include <memory>
#include <mutex>
#include <random>
#include <string>

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <toml++/toml.h>

#include "drivers/force/sim_sensor.h"
#include "tools/phantom/phantom.h"

namespace nf::sim {

struct RigSettings {
  std::string family;            // phantom family ("" or "classic": the original population)
  int subject = 0;               // phantom subject index (of the family)
  uint64_t population_seed = 0;  // phantom population seed
  uint64_t seed = 1;             // script, pose wander and camera noise
  int setpoints = 40;            // setpoints in one pass of the script (then it repeats)
  double hold_s = 1.0;           // hold at each setpoint. Unit: [s]
  double ramp_s = 0.5;           // ramp between setpoints. Unit: [s]
  double rest_s = 1.0;           // zero force before and after each pass. Unit: [s]
  double fz_max_n = 8;           // friction cone: 0 <= fz <= fz_max,  Unit: [N]
  double fs_max_n = 3;           //   |fs| <= min(mu fz, fs_max).       Unit: [N]
  double mu = 0.8;
  double tau_s = -1;             // coloration lag; < 0: the subject's own (classic only). Unit: [s]
  double pose_wander_deg = 1.0;  // slow in-plane rotation amplitude. Unit: [deg]
  bool camera_noise = true;
};

// Throws nf::Error naming "sim.<key>".
RigSettings parse_rig_settings(const toml::table& t);

// The true contact force [fx, fy, fz] at host time t_ns. Must be thread-safe (the sensor
// thread and the camera thread both ask).
class ContactForce {
 public:
  virtual ~ContactForce() = default;
  virtual Eigen::Vector3d at(int64_t t_ns) const = 0;
};

// Random setpoints inside the friction cone, visited by linear ramps and holds, starting
// at t0_ns and repeating every duration_s().
class ScriptedProfile final : public ContactForce {
 public:
  ScriptedProfile(const RigSettings& s, int64_t t0_ns);
  Eigen::Vector3d at(int64_t t_ns) const override;
  double duration_s() const { return schedule_.duration_s(); }

 private:
  phantom::Schedule schedule_;
  int64_t t0_ns_;
};

class SimRig final : public force::ForceTruth {
 public:
  SimRig(const RigSettings& s, std::shared_ptr<const ContactForce> source);

  // Sensor thread: the wrench at the sensor (torques zero: the contact is at its origin).
  force::Wrench at(int64_t t_ns) override;
  // Camera thread: draws the finger at mid-exposure time t_ns into image (RGB8 or Mono8
  // green, any size; the phantom renderer is built for the first size seen).
  void render(int64_t t_ns, cv::Mat& image);
  // The tissue coloration state after the last render(). Unit: [N]
  Eigen::Vector3d tissue() const;
  const phantom::Subject& subject() const { return subject_; }
  double tau_s() const { return tau_s_; }

 private:
  RigSettings s_;
  std::shared_ptr<const ContactForce> source_;
  phantom::Subject subject_;
  double tau_s_;
  std::unique_ptr<phantom::Renderer> renderer_;
  mutable std::mutex mu_;          // guards tissue_ for tissue() readers
  phantom::TissueState state_;     // the tissue's lag elements (guarded by mu_)
  Eigen::Vector3d tissue_{0, 0, 0};  // the reference element, for tissue()
  int64_t tissue_t_ns_ = INT64_MIN;
  uint64_t frames_ = 0;
};

}  // namespace nf::sim
