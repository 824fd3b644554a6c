#pragma once
// The haptic device role (issue 8): a magnetic-levitation device that presses a plate on the
// fingerpad under force control (002 §2). One interface every backend implements
// (docs/haptic.md); the force frame and units are docs/force-frame.md's: the device's
// axes are rotated into that frame by the backend, so +z presses on the fingerpad.
//
// Lifecycle calls (make_haptic_device, engage, disengage) may block; engage may throw
// nf::Error. command() and read() are the real-time path: they return a status value and
// never throw, allocate, lock against slow code or log. One thread (the control thread)
// calls command() and read().
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <toml++/toml.h>

#include "common/clock.h"
#include "drivers/haptic/faults.h"

namespace nf::haptic {

enum class DeviceStatus : uint8_t {
  ok,           // done
  fault,        // done, but a device fault is latched (DeviceState::faults)
  not_engaged,  // landed: the force was not applied
  io_error,     // the call to the device failed (kFaultCommunication is latched)
};
const char* to_string(DeviceStatus s) noexcept;

// One reading of the device, in the force frame.
struct DeviceState {
  int64_t t_ns{};                                     // when read. Unit: [ns] (the device's Clock)
  Eigen::Vector3d position_m{Eigen::Vector3d::Zero()};    // flotor position from its home. Unit: [m]
  Eigen::Vector3d velocity_mps{Eigen::Vector3d::Zero()};  // flotor velocity. Unit: [m/s]
  Eigen::Vector3d commanded_n{Eigen::Vector3d::Zero()};   // force command in effect (after the
                                                          // device's own saturation). Unit: [N]
  Eigen::Vector3d actuator_n{Eigen::Vector3d::Zero()};    // actuator force the device reports
                                                          // (from its coil currents). Unit: [N]
  uint32_t faults{};                                  // FaultBit mask, latched since clear_faults()
  bool engaged{};                                     // floating under force control
};

struct DeviceInfo {
  std::string backend;  // "sim", "mlhi"
  std::string device;   // address or "simulated", for messages
  Eigen::Vector3d force_limit_n{Eigen::Vector3d::Zero()};  // per-axis actuator limit. Unit: [N]
};

class HapticDevice {
 public:
  HapticDevice() = default;
  HapticDevice(const HapticDevice&) = delete;
  HapticDevice& operator=(const HapticDevice&) = delete;
  virtual ~HapticDevice() = default;

  // Take off: levitate the flotor at its home position with its own gravity bias and hand
  // the translational axes to force control, commanding zero force. Throws nf::Error naming
  // the device and the cause (a latched fault refuses take-off).
  virtual void engage() = 0;
  // Land: command zero force, give the axes back to the device's position control and land
  // the flotor. Safe to call twice, while landed and from the destructor.
  virtual void disengage() noexcept = 0;

  // Real-time. The force the plate applies to the fingerpad [fx, fy, fz] [N]; torques are
  // commanded zero. Saturated by the device at info().force_limit_n.
  virtual DeviceStatus command(const Eigen::Vector3d& force_n) noexcept = 0;
  // Real-time. The latest state.
  virtual DeviceStatus read(DeviceState& out) noexcept = 0;

  // Clears latched fault bits whose condition has gone (the device decides). Not real-time.
  virtual void clear_faults() noexcept = 0;
  virtual const DeviceInfo& info() const noexcept = 0;
  // Real-time. The true force between plate and fingerpad [N] where the device knows it (a
  // simulated plant); false for a real device, which only knows what the sensor measures.
  virtual bool true_contact_force(Eigen::Vector3d& /*out*/) const noexcept { return false; }
};

struct HapticEnv {
  Clock* clock{};  // sim: the plant advances to this clock's time on each read(); null: monotonic
};

// The backend names this build knows, in a stable order ("sim", and "mlhi" when built).
const std::vector<std::string>& haptic_backends();
// Whether backend `name` was compiled into this build.
bool haptic_backend_built(std::string_view name);

// Creates (does not engage) the backend `name` from its settings table, e.g. the
// [haptic.sim] table. Settings are validated here (nf::Error naming "haptic.<name>.<key>",
// the value and the accepted range). "mlhi" in a build without the SDK is refused with an
// nf::Error that says how to build it; an unknown name is refused naming the known ones.
std::unique_ptr<HapticDevice> make_haptic_device(std::string_view name, const toml::table& settings,
                                                 const HapticEnv& env = {});

// Parses and range-checks [haptic.<name>] as make_haptic_device does, opening nothing
// (nailforced --check and every configuration load); "mlhi" in a build without the SDK is
// refused after its table is checked. Throws nf::Error like make_haptic_device.
void check_haptic_settings(std::string_view name, const toml::table& settings);

// Reads [haptic] { backend = "...", [haptic.<backend>] ... } and makes that backend.
std::unique_ptr<HapticDevice> make_haptic_device(const toml::table& haptic_table, const HapticEnv& env = {});

}  // namespace nf::haptic
