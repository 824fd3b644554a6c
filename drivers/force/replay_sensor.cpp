#include "drivers/force/replay_sensor.h"

#include <algorithm>
#include <cmath>
#include <fstream>

#include "drivers/force/ati_can_sensor.h"
#include "common/error.h"

#include "session/session.h"

namespace nf::force {

ReplaySettings parse_replay_settings(const toml::table& t, const std::string& prefix) {
  Settings s(t, prefix);
  ReplaySettings r;
  r.common = read_common(s, 0 /* from the recording */, 1, 100000);
  r.path = s.required_string("path");
  r.format = s.choice("format", "auto", {"auto", "session", "candump"});
  if (r.format == "auto") {
    const auto ends = [&](std::string_view suf) {
      return r.path.size() >= suf.size() && r.path.compare(r.path.size() - suf.size(), suf.size(), suf) == 0;
    };
    r.format = ends(".log") || ends(".candump") ? "candump" : "session";
  }
  r.speed = s.number("speed", 1.0, 0.01, 1000);
  r.loop = s.boolean("loop", false);
  r.start_delay_s = s.number("start_delay_s", 0, 0, 3600);
  r.prefix = prefix;
  if (r.format == "candump") {
    r.base_id = static_cast<uint8_t>(s.required_integer("base_id", 0, 127));
    r.interface = s.string("interface", "");
    r.calibration = parse_ati_can_calibration(s);
  }
  s.finish();
  return r;
}

std::vector<RecordedSample> read_candump_samples(const std::string& path, uint8_t base_id,
                                                 const std::string& interface,
                                                 const std::optional<ati_can::Calibration>& given,
                                                 uint64_t* bad_frames) {
  std::ifstream in(path);
  if (!in) throw Error("candump log " + path + ": cannot open");
  ati_can::Decoder dec(base_id);
  std::vector<RecordedSample> out;
  std::string line;
  size_t lineno = 0;
  uint64_t bad = 0;
  while (std::getline(in, line)) {
    ++lineno;
    if (line.empty() || line[0] == '#') continue;
    std::string why;
    const auto l = ati_can::parse_candump_line(line, &why);
    if (!l) throw Error("candump log " + path + ":" + std::to_string(lineno) + ": " + why + ": \"" + line + "\"");
    if (!interface.empty() && l->iface != interface) continue;
    switch (dec.feed(l->frame)) {
      case ati_can::Decoder::Event::sample: {
        if (!given && !dec.calibration_complete())
          throw Error("candump log " + path + ":" + std::to_string(lineno) +
                      ": gauge data before the calibration (matrix rows and counts per unit) was read; "
                      "record the sensor's start-up or give `matrix` and counts in config");
        const ati_can::Calibration& cal = given ? *given : dec.calibration();
        if (!out.empty() && l->t_real_ns <= out.back().t_ns)
          throw Error("candump log " + path + ":" + std::to_string(lineno) + ": time goes backwards");
        out.push_back({l->t_real_ns, ati_can::compute_wrench(cal, dec.sg(), {}), dec.status()});
        break;
      }
      case ati_can::Decoder::Event::bad_frame:
        ++bad;
        break;
      default:
        break;
    }
  }
  if (bad_frames) *bad_frames = bad;
  if (out.empty()) throw Error("candump log " + path + ": no gauge samples for base id " + std::to_string(base_id));
  return out;
}

std::vector<RecordedSample> read_session_samples(const std::string& path) {
  const session::Session s = session::open_session(path);
  std::vector<RecordedSample> out;
  out.reserve(s.forces.size());
  for (const ForceSample& f : s.forces) out.push_back({f.t_ns, f.w, 0});
  if (out.empty()) throw Error("session " + path + ": no force samples");
  return out;
}

double median_rate_hz(const std::vector<RecordedSample>& d) {
  if (d.size() < 2) return 0;
  std::vector<int64_t> dt;
  dt.reserve(d.size() - 1);
  for (size_t i = 1; i < d.size(); ++i) dt.push_back(d[i].t_ns - d[i - 1].t_ns);
  std::nth_element(dt.begin(), dt.begin() + static_cast<ptrdiff_t>(dt.size() / 2), dt.end());
  const int64_t m = dt[dt.size() / 2];
  return m > 0 ? 1e9 / static_cast<double>(m) : 0;
}

ReplaySensor::ReplaySensor(const ReplaySettings& s, std::vector<RecordedSample> data, Clock& clock,
                           ReplayTimeline* shared)
    : SensorBase(SensorInfo{"replay", s.path, 0, false}, s.common), s_(s), data_(std::move(data)), clock_(clock),
      shared_(shared) {
  if (data_.empty()) throw Error(s_.prefix + ".path = \"" + s_.path + "\": no samples");
  if (shared_ != nullptr) shared_->join(member());
}

ReplayTimeline::Member ReplaySensor::member() const {
  // The next pass starts one recorded period (1 / the recording's rate) after the last sample.
  const int64_t step =
      s_.common.rate_hz > 0 ? static_cast<int64_t>(std::llround(1e9 * s_.speed / s_.common.rate_hz)) : 1;
  return {s_.prefix, data_.front().t_ns, data_.back().t_ns, step, s_.speed,
          static_cast<int64_t>(std::llround(s_.start_delay_s * 1e9))};
}

void ReplaySensor::start() {
  tl_ = shared_;
  if (tl_ == nullptr) {  // alone: a time base of its own, anchored at this start
    own_ = std::make_unique<ReplayTimeline>();
    own_->join(member());
    tl_ = own_.get();
  }
  tl_->start(clock_);
  pass_ = 0;
  i_ = 0;
  if (started_ && tl_ == shared_) {
    // Started again while the other replay plays on: rejoin where the time base is now.
    const ReplayTimeline::Position p = tl_->at(clock_.now_ns());
    pass_ = p.pass;
    i_ = static_cast<size_t>(std::lower_bound(data_.begin(), data_.end(), p.t_ns,
                                              [](const RecordedSample& r, int64_t t) { return r.t_ns < t; }) -
                             data_.begin());
    if (pass_ > 0 && !s_.loop) i_ = data_.size(), pass_ = 0;
  }
  started_ = true;
  seq_out_ = 0;
  running_ = true;
  // Not stale before the first sample is due (a start delay, or forces that begin after frames).
  begin(std::max(clock_.now_ns(), i_ < data_.size() ? due(i_) : clock_.now_ns()));
}

int64_t ReplaySensor::due(size_t i) const noexcept { return tl_->to_clock(data_[i].t_ns, pass_); }

ReadStatus ReplaySensor::read(int64_t deadline_ns, Reading& out) noexcept {
  if (!running_) return ReadStatus::stopped;
  if (i_ >= data_.size()) {
    if (!s_.loop) return ReadStatus::end_of_data;
    // The next pass of the time base (it starts one recorded period after the last sample).
    ++pass_;
    i_ = 0;
  }
  const int64_t t = due(i_);
  const int64_t until = wait_until(deadline_ns);
  if (t > until) {
    clock_.sleep_until(until);
    return idle(clock_.now_ns());
  }
  clock_.sleep_until(t);
  const RecordedSample& r = data_[i_++];
  return emit(out, r.w, t, seq_out_++, r.status, r.status != 0);
}

}  // namespace nf::force
