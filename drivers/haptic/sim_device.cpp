#include "drivers/haptic/sim_device.h"

#include <algorithm>

#include "common/error.h"

namespace nf::haptic {

namespace {
constexpr int64_t kMaxStepNs = 2'000'000;  // plant steps of at most 2 ms between reads
}

SimHapticDevice::SimHapticDevice(const PlantSettings& s, Clock& clock) : plant_(s), clock_(clock) {
  info_.backend = "sim";
  info_.device = "simulated";
  info_.force_limit_n = s.force_limit_n;
  t_ns_ = clock_.now_ns();
}

void SimHapticDevice::advance() noexcept {
  const int64_t now = clock_.now_ns();
  while (t_ns_ < now) {
    const int64_t h = std::min(kMaxStepNs, now - t_ns_);
    plant_.step(1e-9 * static_cast<double>(h), command_);
    t_ns_ += h;
  }
}

void SimHapticDevice::engage() {
  advance();
  if (!plant_.engage())
    throw Error("haptic sim: take-off refused: faults latched (" + fault_names(plant_.faults()) + ")");
  command_.setZero();
  own_faults_ = 0;
}

void SimHapticDevice::disengage() noexcept {
  advance();
  command_.setZero();
  plant_.disengage();
}

DeviceStatus SimHapticDevice::command(const Eigen::Vector3d& force_n) noexcept {
  advance();  // the old command held up to now
  if (!plant_.engaged()) {
    command_.setZero();
    if (force_n.squaredNorm() > 0) own_faults_ |= kFaultNotEngaged;
    return DeviceStatus::not_engaged;
  }
  command_ = force_n.allFinite() ? force_n : Eigen::Vector3d::Zero();
  return plant_.faults() ? DeviceStatus::fault : DeviceStatus::ok;
}

DeviceStatus SimHapticDevice::read(DeviceState& out) noexcept {
  advance();
  const PlantReading& r = plant_.reading();
  out.t_ns = t_ns_;
  out.position_m = r.position_m;
  out.velocity_mps = r.velocity_mps;
  out.commanded_n = r.commanded_n;
  out.actuator_n = r.actuator_n;
  out.faults = plant_.faults() | own_faults_;  // now, not as of the last step
  out.engaged = r.engaged;
  if (out.faults) return DeviceStatus::fault;
  return r.engaged ? DeviceStatus::ok : DeviceStatus::not_engaged;
}

}  // namespace nf::haptic
