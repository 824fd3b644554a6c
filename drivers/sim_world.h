#pragma once
// The simulated world the sim backends run in, as the daemon sees it (docs/architecture.md
// "The sim rig behind an interface"). The production runtime knows only this interface; the
// world itself (daemon/sim: a phantom finger under a camera on a force sensor, pressed by a
// scripted profile or by the haptic plant) is handed to the daemon by its composition root
// (daemon/runtime/main.cpp) as a SimWorldKind, and chosen by configuration: a [sim] table.
//
//   force sensor "sim"   samples the world's ForceTruth      (SimWorld is one)
//   camera "sim"         draws with render()                (CameraDeps::renderer)
//   haptic "sim"         its plant's true contact force goes to plant_sink() every tick;
//                        use_plant() says from when that force, not the script, presses the
//                        finger (a calibration run, from its prechecks until it has landed)
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <toml++/toml.h>

#include "drivers/force/sim_sensor.h"

namespace nf::drivers {

// Where the haptic path publishes the device's true contact force each tick (a real device
// has none: nothing is published). One writer: the control thread; t_ns never decreases.
class ContactSink {
 public:
  virtual ~ContactSink() = default;
  virtual void publish(int64_t t_ns, const Eigen::Vector3d& f_n) noexcept = 0;
};

class SimWorld : public force::ForceTruth {
 public:
  // Camera thread: the finger at mid-exposure time t_ns drawn into image (RGB8 or Mono8).
  virtual void render(int64_t t_ns, cv::Mat& image) = 0;
  // Any thread: the true contact force at t_ns (a prediction's `sim_truth`). Unit: [N]
  virtual Eigen::Vector3d contact_at(int64_t t_ns) const = 0;
  // The control thread publishes the haptic plant's contact force here.
  virtual ContactSink& plant_sink() noexcept = 0;
  // Any thread. From t_ns on, the plant's force presses the finger (true) or the world's own
  // script again (false).
  virtual void use_plant(bool plant, int64_t t_ns) noexcept = 0;
  // The simulated subject's id (a recording's `subject`, a calibration run's `sim_subject`).
  virtual std::string subject() const = 0;
  // One line for the start-up log.
  virtual std::string describe() const = 0;
};

// A kind of simulated world, handed to the daemon by its composition root. Both throw
// nf::Error naming "sim.<key>" on a bad table.
struct SimWorldKind {
  std::function<void(const toml::table& sim)> check;  // the [sim] table; --check and SIGHUP
  std::function<std::unique_ptr<SimWorld>(const toml::table& sim, int64_t t0_ns)> make;
  explicit operator bool() const { return bool(make); }
};

}  // namespace nf::drivers
