// The factory: backend name -> settings parser + constructor. One line per backend.
#include "drivers/force/force_sensor.h"

#include <cstdio>

#include "drivers/force/ati_can_sensor.h"
#include "drivers/force/netft_sensor.h"
#include "drivers/force/replay_sensor.h"
#include "drivers/force/robotiq_sensor.h"
#include "drivers/force/sim_sensor.h"
#include "common/error.h"

namespace nf::force {

const char* to_string(ReadStatus s) noexcept {
  switch (s) {
    case ReadStatus::ok: return "ok";
    case ReadStatus::fault: return "fault";
    case ReadStatus::timeout: return "timeout";
    case ReadStatus::stale: return "stale";
    case ReadStatus::stopped: return "stopped";
    case ReadStatus::end_of_data: return "end_of_data";
  }
  return "?";
}

namespace {

Clock& clock_of(const SensorEnv& env) {
  static MonotonicClock mono;
  return env.clock ? *env.clock : mono;
}

std::unique_ptr<ForceSensor> make_replay(const toml::table& t, const std::string& prefix, const SensorEnv& env) {
  ReplaySettings s = parse_replay_settings(t, prefix);
  std::vector<RecordedSample> data = s.format == "candump"
                                         ? read_candump_samples(s.path, s.base_id, s.interface, s.calibration)
                                         : read_session_samples(s.path);
  if (s.common.rate_hz <= 0) {
    s.common.rate_hz = median_rate_hz(data);
    if (s.common.rate_hz <= 0)
      throw Error(prefix + ".path = \"" + s.path + "\": cannot tell the sample rate (give rate_hz)");
  }
  s.common.rate_hz *= s.speed;  // what the clock sees: the recording's rate, sped up
  // A session's forces share the recorded clock of its frames, so they join the time base
  // of a camera replay; a candump log's times are CLOCK_REALTIME and play on their own.
  ReplayTimeline* shared = s.format == "session" ? env.replay_timeline : nullptr;
  return std::make_unique<ReplaySensor>(s, std::move(data), clock_of(env), shared);
}

// One line per backend: the factory and the settings check (parse, open nothing; returns
// the nominal rate, 0 when the settings do not fix it).
struct Backend {
  const char* name;
  std::unique_ptr<ForceSensor> (*make)(const toml::table&, const std::string& prefix, const SensorEnv&);
  double (*check)(const toml::table&, const std::string& prefix);
};

const Backend kBackends[] = {
    {"netft",
     [](const toml::table& t, const std::string& p, const SensorEnv&) -> std::unique_ptr<ForceSensor> {
       return std::make_unique<NetFtSensor>(parse_netft_settings(t, p));
     },
     [](const toml::table& t, const std::string& p) { return parse_netft_settings(t, p).common.rate_hz; }},
    {"ati_can",
     [](const toml::table& t, const std::string& p, const SensorEnv&) -> std::unique_ptr<ForceSensor> {
       return std::make_unique<AtiCanSensor>(parse_ati_can_settings(t, p));
     },
     [](const toml::table& t, const std::string& p) { return parse_ati_can_settings(t, p).common.rate_hz; }},
    {"robotiq_rtu",
     [](const toml::table& t, const std::string& p, const SensorEnv&) -> std::unique_ptr<ForceSensor> {
       return std::make_unique<RobotiqModbusSensor>(parse_robotiq_rtu_settings(t, p));
     },
     [](const toml::table& t, const std::string& p) { return parse_robotiq_rtu_settings(t, p).common.rate_hz; }},
    {"robotiq_tcp",
     [](const toml::table& t, const std::string& p, const SensorEnv&) -> std::unique_ptr<ForceSensor> {
       return std::make_unique<RobotiqModbusSensor>(parse_robotiq_tcp_settings(t, p));
     },
     [](const toml::table& t, const std::string& p) { return parse_robotiq_tcp_settings(t, p).common.rate_hz; }},
    {"robotiq_stream",
     [](const toml::table& t, const std::string& p, const SensorEnv&) -> std::unique_ptr<ForceSensor> {
       return std::make_unique<RobotiqStreamSensor>(parse_robotiq_stream_settings(t, p));
     },
     [](const toml::table& t, const std::string& p) { return parse_robotiq_stream_settings(t, p).common.rate_hz; }},
    {"sim",
     [](const toml::table& t, const std::string& p, const SensorEnv& e) -> std::unique_ptr<ForceSensor> {
       return std::make_unique<SimSensor>(parse_sim_settings(t, p), clock_of(e), e.truth);
     },
     [](const toml::table& t, const std::string& p) { return parse_sim_settings(t, p).common.rate_hz; }},
    {"replay", make_replay,
     [](const toml::table& t, const std::string& p) {
       const ReplaySettings s = parse_replay_settings(t, p);
       return s.common.rate_hz > 0 ? s.common.rate_hz * s.speed : 0.0;  // as make_replay
     }},
};

const Backend& find_backend(std::string_view name) {
  for (const Backend& b : kBackends)
    if (name == b.name) return b;
  std::string known;
  for (const Backend& b : kBackends) known += (known.empty() ? "" : ", ") + std::string("\"") + b.name + "\"";
  throw Error("force.backend = \"" + std::string(name) + "\": expected one of " + known);
}

}  // namespace

const std::vector<std::string>& force_backends() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> v;
    for (const Backend& b : kBackends) v.emplace_back(b.name);
    return v;
  }();
  return names;
}

std::unique_ptr<ForceSensor> make_force_sensor(std::string_view name, const toml::table& settings,
                                               const SensorEnv& env) {
  return find_backend(name).make(settings, "force." + std::string(name), env);
}

double check_force_settings(std::string_view name, const toml::table& settings) {
  return find_backend(name).check(settings, "force." + std::string(name));
}

void require_rate(const ForceSensor& sensor, double loop_hz, std::string_view loop_key) {
  const SensorInfo& i = sensor.info();
  if (i.rate_hz + 1e-9 < loop_hz) {
    char buf[256];
    std::snprintf(buf, sizeof buf,
                  "%.*s = %g: the force sensor (%s, %s) delivers only %g Hz; the loop needs a sensor at least as "
                  "fast as the loop (lower %.*s to at most %g or use a faster sensor)",
                  static_cast<int>(loop_key.size()), loop_key.data(), loop_hz, i.backend.c_str(), i.device.c_str(),
                  i.rate_hz, static_cast<int>(loop_key.size()), loop_key.data(), i.rate_hz);
    throw Error(buf);
  }
}

}  // namespace nf::force
