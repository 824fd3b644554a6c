// The Maglev API adapter. Every call returns ML_STATUS_OK on success. Each ml_* call is a
// request to the Maglev controller over its network link; the real-time calls make one
// (command) or four (read) of them.
#include "drivers/haptic/mlhi_device.h"

#include <algorithm>
#include <cstdio>

#include "common/error.h"

namespace nf::haptic {

namespace {

std::string call_failed(const MlhiSettings& s, const char* call, int rc) {
  return "haptic.mlhi (" + s.address + "): " + call + " failed with status " + std::to_string(rc);
}

}  // namespace

MlhiDevice::MlhiDevice(const MlhiSettings& s) : s_(s) {
  info_.backend = "mlhi";
  info_.device = s_.address;
  info_.force_limit_n = s_.force_limit_n;
}

MlhiDevice::~MlhiDevice() {
  disengage();
  if (connected_) ml_Disconnect(dev_);
}

void MlhiDevice::connect() {
  if (connected_) return;
  const int rc = ml_Connect(&dev_, s_.address.c_str());
  if (rc != ML_STATUS_OK) throw Error(call_failed(s_, "ml_Connect", rc) + ": is the controller on and reachable?");
  connected_ = true;
}

void MlhiDevice::engage() {
  connect();
  ml_fault_t fault{};
  int rc = ml_GetFault(dev_, &fault);
  if (rc != ML_STATUS_OK) throw Error(call_failed(s_, "ml_GetFault", rc));
  if (fault.value != 0)
    throw Error("haptic.mlhi (" + s_.address + "): take-off refused: device faults " +
                fault_names(fault.value) + " latched; fix the cause, then clear them (ml_ResetFault)");
  if ((rc = ml_GetGainVecAxes(dev_, ML_GAINSET_TYPE_NORMAL, &saved_gains_)) != ML_STATUS_OK)
    throw Error(call_failed(s_, "ml_GetGainVecAxes", rc));
  if ((rc = ml_DefyGravity(dev_)) != ML_STATUS_OK) throw Error(call_failed(s_, "ml_DefyGravity", rc));
  if ((rc = ml_Takeoff(dev_)) != ML_STATUS_OK) throw Error(call_failed(s_, "ml_Takeoff", rc));
  engaged_ = true;
  // Force control: the translational axes' position gains and feed-forward to zero, so the
  // wrench of ml_SetForces is what the flotor applies; the rotational axes keep the device's
  // own gains and hold the plate's orientation.
  ml_gain_vec_t gains = saved_gains_;
  for (int a = 0; a < 3; ++a) gains.values[a] = ml_gain_pid_t{0, 0, 0, 0};
  ml_forces_t zero{};
  if ((rc = ml_SetForces(dev_, zero)) != ML_STATUS_OK ||
      (rc = ml_SetGainVecAxes(dev_, ML_GAINSET_TYPE_NORMAL, gains)) != ML_STATUS_OK) {
    disengage();
    throw Error(call_failed(s_, "ml_SetForces/ml_SetGainVecAxes (entering force control)", rc));
  }
  commanded_.setZero();
  own_faults_ = 0;
}

void MlhiDevice::disengage() noexcept {
  if (!engaged_) return;
  ml_forces_t zero{};
  ml_SetForces(dev_, zero);
  ml_SetGainVecAxes(dev_, ML_GAINSET_TYPE_NORMAL, saved_gains_);  // back to position control
  ml_Land(dev_);
  engaged_ = false;
  commanded_.setZero();
}

DeviceStatus MlhiDevice::command(const Eigen::Vector3d& force_n) noexcept {
  if (!engaged_) return DeviceStatus::not_engaged;
  Eigen::Vector3d f = Eigen::Vector3d::Zero();
  if (force_n.allFinite()) f = force_n.cwiseMax(-s_.force_limit_n).cwiseMin(s_.force_limit_n);
  const Eigen::Vector3d d = s_.axes.to_device(f);
  ml_forces_t w{};
  for (int a = 0; a < 3; ++a) w.values[a] = static_cast<float>(d[a]);  // torques (3..5) stay zero
  if (ml_SetForces(dev_, w) != ML_STATUS_OK) {
    own_faults_ |= kFaultCommunication;
    return DeviceStatus::io_error;
  }
  commanded_ = f;
  return own_faults_ ? DeviceStatus::fault : DeviceStatus::ok;
}

DeviceStatus MlhiDevice::read(DeviceState& out) noexcept {
  out.t_ns = monotonic_now_ns();
  out.engaged = engaged_;
  out.commanded_n = commanded_;
  if (!connected_) {
    out.faults = own_faults_;
    return DeviceStatus::not_engaged;
  }
  ml_position_t pos{};
  ml_velocities_t vel{};
  ml_forces_t applied{};
  ml_fault_t fault{};
  const bool ok = ml_GetActualPosition(dev_, &pos) == ML_STATUS_OK && ml_GetVelocity(dev_, &vel) == ML_STATUS_OK &&
                  ml_GetForces(dev_, &applied) == ML_STATUS_OK && ml_GetFault(dev_, &fault) == ML_STATUS_OK;
  if (!ok) {
    own_faults_ |= kFaultCommunication;
    out.faults = own_faults_;
    return DeviceStatus::io_error;
  }
  Eigen::Vector3d p, v, f;
  for (int a = 0; a < 3; ++a) {
    p[a] = s_.position_unit_m * pos.values[a];
    v[a] = s_.position_unit_m * vel.values[a];
    f[a] = applied.values[a];
  }
  out.position_m = s_.axes.to_frame(p);
  out.velocity_mps = s_.axes.to_frame(v);
  out.actuator_n = s_.axes.to_frame(f);
  out.faults = (fault.value & 0xFu) | own_faults_ | (pos.isOutOfRange ? kFaultBoundary : 0u);
  if (out.faults) return DeviceStatus::fault;
  return engaged_ ? DeviceStatus::ok : DeviceStatus::not_engaged;
}

void MlhiDevice::clear_faults() noexcept {
  if (connected_) ml_ResetFault(dev_);
  own_faults_ = 0;
}

}  // namespace nf::haptic
