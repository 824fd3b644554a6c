#pragma once
// One time base for replays that play together (docs/drivers-camera.md, docs/drivers-force.md
// "replay"). A camera and a force sensor replaying one session must keep the recorded
// offsets between frames and samples, or pairing averages other samples than the session's
// own. Every member maps recorded time t of pass k (k > 0 only with loop = true) onto its
// Clock as
//   clock(t, k) = anchor + (t − origin + k · pass_ns) / speed        (rounded to 1 ns)
// origin   the earliest recorded time of any member;
// pass_ns  the latest member end (its last time plus its own step) − origin, so a member's
//          next pass starts after every member's previous one;
// anchor   the Clock time of the first start of any member plus the longest start delay,
//          fixed once.
// Members join when they are made, before any of them starts, and must play at one speed.
// The daemon makes one timeline and hands it to both factories (CameraDeps::replay_timeline,
// SensorEnv::replay_timeline); a replay made without one uses one of its own, made again at
// each start. Recorded times must share one recorded clock (a session's frames and forces
// do); the timeline only keeps their offsets.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <mutex>
#include <sstream>
#include <string>
#include <vector>

#include "common/clock.h"
#include "common/error.h"

namespace nf {

class ReplayTimeline {
 public:
  struct Member {
    std::string name;    // the member's config table, for messages ("camera.replay")
    int64_t first_ns{};  // recorded time of its first item. Unit: [ns]
    int64_t last_ns{};   // recorded time of its last item. Unit: [ns]
    int64_t step_ns{};   // recorded time from its last item to the next pass's first. Unit: [ns]
    double speed{1};     // playback rate (0: a camera as fast as possible, alone only)
    int64_t delay_ns{};  // Clock time from the first start to the recording's origin. Unit: [ns]
  };

  // Throws nf::Error naming both members when the speeds differ, when their recorded spans
  // do not overlap (not one recording: the later one would wait out the difference), or
  // when the timeline has already started (members join before anything plays).
  void join(const Member& m) {
    std::lock_guard lock(mu_);
    if (started_) throw Error(m.name + ": joins a replay time base that is already playing");
    for (const Member& o : members_) {
      if (o.speed != m.speed)
        throw Error(m.name + ".speed = " + num(m.speed) + " and " + o.name + ".speed = " + num(o.speed) +
                    ": replays that play together share one time base and need one speed > 0 "
                    "(speed = 0, as fast as possible, is for a camera replay alone)");
      if (m.first_ns > o.last_ns || o.first_ns > m.last_ns)
        throw Error(m.name + " (recorded t_ns " + std::to_string(m.first_ns) + ".." + std::to_string(m.last_ns) +
                    ") and " + o.name + " (recorded t_ns " + std::to_string(o.first_ns) + ".." +
                    std::to_string(o.last_ns) +
                    ") do not overlap: replays that play together share one time base, so they must come "
                    "from one recording (the frames and forces of one session)");
    }
    members_.push_back(m);
  }

  // Anchors the timeline on the first call (Clock now + the longest delay); returns the anchor.
  int64_t start(const Clock& clock) {
    std::lock_guard lock(mu_);
    if (!started_) {
      int64_t origin = std::numeric_limits<int64_t>::max(), end = std::numeric_limits<int64_t>::min();
      int64_t delay = 0;
      for (const Member& m : members_) {
        origin = std::min(origin, m.first_ns);
        end = std::max(end, m.last_ns + std::max<int64_t>(m.step_ns, 1));
        delay = std::max(delay, m.delay_ns);
      }
      if (members_.empty()) origin = 0, end = 1;
      origin_ = origin;
      pass_ns_ = std::max<int64_t>(end - origin, 1);
      speed_ = members_.empty() || members_[0].speed <= 0 ? 1 : members_[0].speed;
      anchor_ = clock.now_ns() + delay;
      started_ = true;
    }
    return anchor_;
  }

  // After start(): the Clock time of recorded time t in pass k. Exact (integer) at speed 1.
  int64_t to_clock(int64_t t_ns, uint64_t pass = 0) const noexcept {
    const int64_t rec = t_ns - origin_ + int64_t(pass) * pass_ns_;
    if (speed_ == 1.0) return anchor_ + rec;
    return anchor_ + int64_t(std::llround(double(rec) / speed_));
  }

  // After start(): where the timeline is at Clock time `now` (pass, recorded time), for a
  // member that starts again while the others play on: it rejoins here.
  struct Position {
    uint64_t pass{};
    int64_t t_ns{};
  };
  Position at(int64_t now_ns) const noexcept {
    const double rec = std::max(0.0, double(now_ns - anchor_) * speed_);
    const int64_t r = int64_t(rec);
    return {uint64_t(r / pass_ns_), origin_ + r % pass_ns_};
  }

  int64_t origin_ns() const noexcept { return origin_; }
  int64_t pass_ns() const noexcept { return pass_ns_; }
  size_t members() const {
    std::lock_guard lock(mu_);
    return members_.size();
  }

 private:
  static std::string num(double v) {
    std::ostringstream o;
    o << v;
    return o.str();
  }

  mutable std::mutex mu_;
  std::vector<Member> members_;
  bool started_ = false;
  // Written once under mu_ by the first start(); a member reads them only after its own
  // start() (which takes mu_), so every reader sees them.
  int64_t anchor_ = 0, origin_ = 0, pass_ns_ = 1;
  double speed_ = 1;
};

}  // namespace nf
