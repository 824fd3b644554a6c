#pragma once
// The sim rig's contact force from the haptic plant (issue 8). The control thread steps the
// SimHapticDevice's plant and publishes its true contact force here every tick; the sim
// force sensor (also on the control thread) and the sim camera's tissue (camera thread) read
// it by time. ContactHistory is a single-writer ring of stamped forces, each slot its own
// seqlock: publish() and at() never lock, allocate or wait.
//
// SwitchedContact is what the SimRig holds: while a calibration run uses the plate (from its
// prechecks until the device has landed) the force is the plant's; outside a run it is the
// configured fallback (the [sim] script), so the rig behaves as it did before issue 8.
#include <atomic>
#include <cstdint>
#include <memory>

#include <Eigen/Core>

#include "daemon/sim/sim_rig.h"
#include "drivers/sim_world.h"

namespace nf::sim {

class ContactHistory final : public drivers::ContactSink {
 public:
  // capacity: slots kept (rounded up to a power of two); 8192 is 16 s at 500 Hz.
  explicit ContactHistory(size_t capacity = 8192);
  ContactHistory(const ContactHistory&) = delete;
  ContactHistory& operator=(const ContactHistory&) = delete;

  // One writer (the control thread). t_ns must not decrease.
  void publish(int64_t t_ns, const Eigen::Vector3d& f_n) noexcept override;
  // Any thread: the newest force published at or before t_ns; the oldest one kept when t_ns
  // is older than all of them; zero when nothing was published.
  Eigen::Vector3d at(int64_t t_ns) const noexcept;
  uint64_t published() const noexcept { return head_.load(std::memory_order_acquire); }

 private:
  struct Slot {
    std::atomic<uint64_t> seq{0};  // 2i+1 while slot holds write i in progress, 2i+2 when done
    std::atomic<int64_t> t_ns{0};
    std::atomic<double> f[3];
  };
  // Reads write i (false when overwritten or being written).
  bool read(uint64_t i, int64_t& t, Eigen::Vector3d& f) const noexcept;

  std::unique_ptr<Slot[]> slots_;
  uint64_t mask_;
  std::atomic<uint64_t> head_{0};  // writes completed
};

class SwitchedContact final : public ContactForce {
 public:
  // fallback: the force outside a run (may be null: zero).
  explicit SwitchedContact(std::shared_ptr<const ContactForce> fallback);

  Eigen::Vector3d at(int64_t t_ns) const override;

  // Any thread. From t_ns on, the plant's history is the contact force (plant = true), or
  // the fallback again (plant = false). Times before the switch keep the previous source,
  // so the camera's tissue integrates the right force across it.
  void use_plant(bool plant, int64_t t_ns) noexcept;
  bool plant_in_use() const noexcept { return plant_until_.load(std::memory_order_acquire) == INT64_MAX; }

  ContactHistory& history() noexcept { return history_; }
  const ContactHistory& history() const noexcept { return history_; }

 private:
  std::shared_ptr<const ContactForce> fallback_;
  ContactHistory history_;
  std::atomic<int64_t> plant_from_{INT64_MAX};
  std::atomic<int64_t> plant_until_{INT64_MIN};
};

}  // namespace nf::sim
