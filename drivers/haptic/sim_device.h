#pragma once
// Backend "sim": the HapticDevice interface over SimPlant, on a Clock. Each read() advances
// the plant to the clock's time in steps of at most max_step (the command in between held),
// so on a ManualClock the device is exactly repeatable and runs faster than real time.
#include <cstdint>

#include "common/clock.h"
#include "drivers/haptic/haptic_device.h"
#include "drivers/haptic/sim_plant.h"

namespace nf::haptic {

class SimHapticDevice final : public HapticDevice {
 public:
  // clock must outlive the device.
  SimHapticDevice(const PlantSettings& s, Clock& clock);

  void engage() override;
  void disengage() noexcept override;
  DeviceStatus command(const Eigen::Vector3d& force_n) noexcept override;
  DeviceStatus read(DeviceState& out) noexcept override;
  void clear_faults() noexcept override {
    plant_.clear_faults();
    own_faults_ = 0;
  }
  const DeviceInfo& info() const noexcept override { return info_; }
  bool true_contact_force(Eigen::Vector3d& out) const noexcept override {
    out = plant_.contact_force();
    return true;
  }

  // The plant itself: its true contact force for the sim rig, and fault injection.
  SimPlant& plant() noexcept { return plant_; }

 private:
  void advance() noexcept;

  SimPlant plant_;
  Clock& clock_;
  DeviceInfo info_;
  Eigen::Vector3d command_{Eigen::Vector3d::Zero()};
  int64_t t_ns_{};
  uint32_t own_faults_{};
};

}  // namespace nf::haptic
