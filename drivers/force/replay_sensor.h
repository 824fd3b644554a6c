#pragma once
// The replay sensor (backend "replay"): forces from a recording, paced on a Clock.
//   format "session"  an import directory (forces.csv) or an HDF5 session (daemon/session)
//   format "candump"  a `candump -L` log of an ATI Net CAN OEM, decoded with
//                     ati_can_protocol.h; calibration from the log's own answers, or config
//   format "auto"     candump for *.log / *.candump, otherwise session
// Sample k is delivered at its time on the replay time base (drivers/replay_timeline.h),
// anchor + (t_k − origin) / speed on the clock, and stamped with that time; the base is
// shared with a camera replay when the factory hands one over (SensorEnv::replay_timeline),
// so frames and samples keep their recorded offsets. Recorded gaps therefore show as
// staleness, recorded device faults (CAN status) as faults. The recording is read when the
// sensor is made (not on the real-time path).
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "drivers/force/ati_can_protocol.h"
#include "drivers/force/sensor_base.h"
#include "drivers/replay_timeline.h"

namespace nf::force {

struct RecordedSample {
  int64_t t_ns{};        // as recorded (session: CLOCK_MONOTONIC; candump: CLOCK_REALTIME)
  Wrench w{};            // N, N·m
  uint32_t status{};     // device status word (CAN), 0 otherwise
};

struct ReplaySettings {
  CommonSettings common;  // rate_hz: the recording's (default: its median rate); the sensor
                          // reports rate_hz * speed, the rate its clock sees
  std::string prefix{"force.replay"};  // the settings table, for messages
  std::string path;
  std::string format{"auto"};
  double speed{1.0};
  bool loop{false};
  double start_delay_s{0};  // playback starts this long after start() (the time base's anchor)
  // candump only:
  uint8_t base_id{};
  std::string interface;  // only frames of this interface ("" = any)
  std::optional<ati_can::Calibration> calibration;
};

ReplaySettings parse_replay_settings(const toml::table& t, const std::string& prefix = "force.replay");

// Decodes a candump -L log. Calibration answers in the log are used unless `given` is set;
// samples before the calibration is complete are an error. Throws nf::Error naming the
// file and line.
std::vector<RecordedSample> read_candump_samples(const std::string& path, uint8_t base_id,
                                                 const std::string& interface,
                                                 const std::optional<ati_can::Calibration>& given,
                                                 uint64_t* bad_frames = nullptr);
// Reads forces of a session (import directory or HDF5 file) through nf_session.
std::vector<RecordedSample> read_session_samples(const std::string& path);

class ReplaySensor final : public SensorBase {
 public:
  // `shared`: the time base shared with a camera replay (joined here; throws nf::Error when
  // the speeds differ); null: one of its own, anchored at each start().
  ReplaySensor(const ReplaySettings& s, std::vector<RecordedSample> data, Clock& clock,
               ReplayTimeline* shared = nullptr);

  void start() override;
  void stop() noexcept override { running_ = false; }
  ReadStatus read(int64_t deadline_ns, Reading& out) noexcept override;

  size_t size() const { return data_.size(); }

 private:
  int64_t due(size_t i) const noexcept;
  ReplayTimeline::Member member() const;

  ReplaySettings s_;
  std::vector<RecordedSample> data_;
  Clock& clock_;
  bool running_{false};
  ReplayTimeline* shared_{nullptr};
  std::unique_ptr<ReplayTimeline> own_;  // made at each start() when there is no shared one
  ReplayTimeline* tl_{nullptr};          // shared_ or own_
  bool started_{false};                  // a later start() rejoins the shared time base
  uint64_t pass_{0};                     // completed loops
  size_t i_{0};
  uint32_t seq_out_{0};
};

// Median sample rate of a recording; 0 for fewer than two samples. Unit: [Hz]
double median_rate_hz(const std::vector<RecordedSample>& d);

}  // namespace nf::force
