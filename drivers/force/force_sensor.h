#pragma once
// The force/torque sensor role: one interface every backend implements (docs/drivers-force.md).
//
// Lifecycle calls (make_force_sensor, start, stop) may block and may throw nf::Error.
// read() is the real-time path: it blocks at most until its deadline, returns a status
// value, and never throws, allocates, locks against slow code or logs.
//
// One thread reads (the control thread). counters(), latched_status(), request_tare()
// and clear_fault() may be called from any thread.
#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <toml++/toml.h>

#include "common/clock.h"
#include "common/force.h"

namespace nf {
class ReplayTimeline;  // drivers/replay_timeline.h
}

namespace nf::force {

// fx, fy, fz [N]; tx, ty, tz [N·m].
using Wrench = std::array<double, 6>;

enum class ReadStatus : uint8_t {
  ok,           // a new sample is in `out`
  fault,        // a new sample is in `out`, but a device fault is latched (see latched_status())
  timeout,      // the deadline passed with no new sample; the sensor is not (yet) stale
  stale,        // no sample for longer than stale_after_ns(); `out` untouched
  stopped,      // not started, or stopped
  end_of_data,  // replay only: the recording is exhausted
};
const char* to_string(ReadStatus s) noexcept;

// One stamped sample as read.
struct Reading {
  ForceSample sample;       // t_ns: host CLOCK_MONOTONIC (kernel receive time where the
                            // transport gives one). w: calibrated, scaled, rotated into
                            // the force frame (mount_rotation), bias removed.
  uint32_t seq{};           // device sequence number (Net F/T rdt_sequence), else a host count
  uint32_t device_status{}; // the device's status word for this sample; 0 = healthy
  bool kernel_stamp{};      // t_ns came from the kernel's receive timestamp
};

// Monotonic counts since start(). Exact, never estimated.
struct Counters {
  uint64_t samples{};       // samples delivered by read()
  uint64_t lost{};          // device sequence numbers that never arrived
  uint64_t out_of_order{};  // samples that arrived after a later one (discarded, not delivered)
  uint64_t duplicates{};    // samples whose sequence number was already delivered (discarded)
  uint64_t stale{};         // times the sensor went stale (episodes, not reads)
  uint64_t faults{};        // delivered samples whose own device status reported a fault
  uint64_t bad_frames{};    // frames rejected by the protocol layer (bad CRC, bad length, orphan)
  uint64_t io_errors{};     // transport errors (connection reset, hang-up, Modbus exception)
};

// What the daemon reports about a sensor, and what the controller checks its loop against.
struct SensorInfo {
  std::string backend;  // "netft", "ati_can", "robotiq_rtu", "robotiq_tcp", "robotiq_stream", "sim", "replay"
  std::string device;   // address, interface or path, for messages
  double rate_hz{};     // nominal sample rate. Unit: [Hz]
  bool hardware_tare{}; // tare is done by the device, not in software
};

class ForceSensor {
 public:
  ForceSensor() = default;
  ForceSensor(const ForceSensor&) = delete;
  ForceSensor& operator=(const ForceSensor&) = delete;
  virtual ~ForceSensor() = default;

  // Opens the transport and starts the data stream. Blocks (bounded by the backend's
  // start timeout); throws nf::Error naming the device and the cause.
  virtual void start() = 0;
  // Stops the stream and closes the transport. Safe to call twice and from the destructor.
  virtual void stop() noexcept = 0;

  // Real-time. Waits until a sample arrives or deadline_ns (host CLOCK_MONOTONIC, or the
  // sensor's Clock for sim and replay) passes, whichever comes first. A sensor that has
  // been fresh returns `stale` as soon as stale_after_ns() has passed since its last
  // sample, even before the deadline.
  virtual ReadStatus read(int64_t deadline_ns, Reading& out) noexcept = 0;

  // Tare: the mean of the next n_samples read becomes the bias subtracted from every later
  // sample (or the device is told to bias itself, where it can). Real-time safe; applied
  // inside read(). tare_generation() increases by one when a tare completes.
  virtual void request_tare(int n_samples) noexcept = 0;
  virtual uint64_t tare_generation() const noexcept = 0;
  // The software bias in use. Call from the reading thread or while stopped.
  virtual Wrench bias() const noexcept = 0;
  virtual void set_bias(const Wrench& b) noexcept = 0;

  virtual Counters counters() const noexcept = 0;
  // OR of every device status word that reported a fault since start() or clear_fault().
  // While non-zero, read() returns `fault` with each new sample.
  virtual uint32_t latched_status() const noexcept = 0;
  virtual void clear_fault() noexcept = 0;

  virtual const SensorInfo& info() const noexcept = 0;
  virtual int64_t stale_after_ns() const noexcept = 0;
};

// Everything a backend may need from the process that is not in its config table.
class ForceTruth;
struct SensorEnv {
  Clock* clock{};         // sim and replay run on it; null: the host monotonic clock
  ForceTruth* truth{};    // sim: the simulated rig's contact force; null: config `constant`
  ReplayTimeline* replay_timeline{};  // replay: the time base shared with a camera replay; null: its own
};

// The backend names make_force_sensor() knows, in a stable order.
const std::vector<std::string>& force_backends();

// Creates (does not start) the backend `name` from its settings table, e.g. the
// [force.netft] table of the daemon config. Settings are validated here: anything
// outside physical sense is refused with nf::Error naming "force.<name>.<key>", the
// value and the accepted range. An unknown name or key is refused too.
std::unique_ptr<ForceSensor> make_force_sensor(std::string_view name, const toml::table& settings,
                                               const SensorEnv& env = {});

// Parses and range-checks [force.<name>] exactly as make_force_sensor does, opening
// nothing and reading no recording (nailforced --check and every configuration load).
// Returns the sensor's nominal rate in Hz as far as the settings fix it (what info().rate_hz
// will say), or 0 when only the device or the recording tells (replay without rate_hz).
// Throws nf::Error like make_force_sensor.
double check_force_settings(std::string_view name, const toml::table& settings);

// The controller calls this at load: a sensor slower than the loop it would feed is
// refused. Throws nf::Error naming both rates and `loop_key`.
void require_rate(const ForceSensor& sensor, double loop_hz, std::string_view loop_key);

}  // namespace nf::force
