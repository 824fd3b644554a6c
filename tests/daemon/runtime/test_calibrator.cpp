// A whole `nailforce calibrate` run in one process on a ManualClock (docs/calibration.md):
// the real Calibrator and its worker thread, the real HapticPath flying the sim plant
// (SimHapticDevice), the real Recorder writing the session, the sim rig's phantom finger
// rendered at the plant's true force. This test's thread is the rest of the daemon: the
// control thread (a 2 ms tick: sensor sample, HapticPath::tick), the camera and estimator
// (a frame every 33 ms, paired with the samples), and the main thread's 20 ms timer.
//
// Repeatable: the test steps the clock only while the worker is parked on it
// (ManualClock::await_waiting), so the worker sees the same ticks at the same clock times
// on every run; the recorder's hand-shakes are made synchronous in the CalibrationEnv the
// test gives (the seam the daemon fills with its own recorder). Nothing waits on, or
// asserts against, the wall clock's time.
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <future>
#include <memory>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <toml++/toml.h>

#include "daemon/runtime/calibration.h"
#include "daemon/runtime/haptic_path.h"
#include "daemon/runtime/model_slot.h"
#include "daemon/runtime/recorder.h"
#include "daemon/sim/rig_world.h"
#include "common/clock.h"
#include "drivers/haptic/haptic_device.h"
#include "drivers/haptic/sim_device.h"
#include "estimator/pairing.h"

namespace nf::rt {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
constexpr int64_t kMs = 1'000'000;
constexpr int64_t kSec = 1'000'000'000;

// The daemon's file, reduced to a small run: 0.1 s ramps, 0.4 s holds, ΔF 2 N up to 5 N.
constexpr const char* kConfig = R"(
[haptic]
backend = "sim"
[haptic.sim]
seed = 1
[haptic.controller]
gain_ramp_s = 2.0
[haptic.supervisor]
fz_max_n = 10.0
abort_fz_n = 12.0
stale_samples = 10
heartbeat_timeout_s = 0.5
ramp_down_s = 0.1
[calibrate]
method = "cv"
resolution = "6x6"
engage_s = 2.0
settle_s = 0.2
tare_samples = 20
[calibrate.trajectory]
df_n = 2.0
fz_min_n = 1.0
fz_max_n = 5.0
fs_max_n = 2.0
ramp_s = 0.1
hold_s = 0.4
validation_points = 4
)";

struct TempDir {
  fs::path p;
  explicit TempDir(const std::string& name) : p(fs::temp_directory_path() / (name + "-" + std::to_string(getpid()))) {
    fs::remove_all(p);
    fs::create_directories(p);
  }
  ~TempDir() {
    if (!getenv("NF_KEEP_TEST_DIR")) fs::remove_all(p);
  }
};

class Bench {
 public:
  explicit Bench(const std::string& name) : dir_(name) {
    cfg = parse_calibration_config(toml::parse(kConfig));
    dev_ = haptic::make_haptic_device(cfg.haptic, haptic::HapticEnv{&clock});
    path = std::make_unique<HapticPath>(*dev_, cfg.controller, cfg.supervisor, &world_->plant_sink());
    RecorderConfig rc;
    rc.session_dir = dir_.p;
    rc.deflate = 0;
    rc.frame_queue = 4000;  // never a drop: the recorder thread keeps its own pace
    rec_ = std::make_unique<Recorder>(clock, rec_ring_, rc, nullptr);
    rec_->start();
    cal = std::make_unique<Calibrator>(cfg, env(), *path);
    // The rig before the run: the sensor and camera alive for a second.
    for (int i = 0; i < 500; ++i) step();
  }
  ~Bench() {
    if (cal && cal->active()) {  // a failed assertion mid-run: stop it and let it land
      cal->stop();
      run_to_end(30 * kSec);
    }
    cal.reset();
    rec_->stop();
    path.reset();
  }

  CalibrationEnv env() {
    CalibrationEnv e;
    e.clock = &clock;
    e.session_dir = dir_.p;
    e.camera_streaming = [] { return true; };
    e.last_sample_t_ns = [this] { return last_sample_t_.load(); };
    e.request_tare = [this](int) { ++tare_gen_; };  // the sim sensor has no bias to take
    e.tare_generation = [this] { return tare_gen_.load(); };
    e.frames_processed = [this] { return frames_.load(); };
    e.frames_unregistered = [] { return uint64_t{0}; };
    // The recorder hand-shake, synchronous: the recorder accepts frames and events before
    // record_start returns, and its file exists (its reply) before the next clock step.
    e.record_start = [this](const fs::path& p, const nlohmann::json& meta, bool append,
                            std::function<void(bool, const nlohmann::json&)> done) {
      auto replied = std::make_shared<std::promise<void>>();
      start_reply_ = replied->get_future();
      rec_->request_start(p, meta, [done, replied](bool ok, const nlohmann::json& r) {
        done(ok, r);  // the worker's reply first: ready when this thread steps on
        replied->set_value();
      }, append);
      while (!rec_->recording() && start_reply_.wait_for(0s) != std::future_status::ready) std::this_thread::yield();
      recording_ = true;
    };
    e.record_stop = [this](std::function<void(bool, const nlohmann::json&)> done) {
      std::promise<std::pair<bool, nlohmann::json>> p;
      auto f = p.get_future();
      rec_->request_stop([&p](bool ok, const nlohmann::json& r) { p.set_value({ok, r}); });
      recording_ = false;
      if (f.wait_for(60s) != std::future_status::ready) return done(false, {{"message", "the recorder did not stop"}});
      const auto [ok, r] = f.get();
      done(ok, r);
    };
    e.recording_lost = [this]() -> std::string { return rec_->recording() ? "" : "the recording ended"; };
    e.event = [this](int64_t t, const nlohmann::json& j) { rec_->event(t, j); };
    e.broadcast = [this](const nlohmann::json& j) {
      std::lock_guard lock(mu_);
      if (j.value("event", "") == "calibrate") stages.push_back(j.value("stage", ""));
      if (j.value("type", "") == "calibration") progress.push_back(j);
    };
    e.load_model = [this](const fs::path& p) {
      loaded_ = load_model(p);
      return loaded_->id;
    };
    e.exposure_ns = 8 * kMs;
    e.sim = world_.get();
    return e;
  }

  // One 2 ms control tick: the sensor samples the contact force (none in a dropout), the
  // path ticks, the main thread's timer every 20 ms, the camera every 33 ms; then the clock
  // moves on. Last: a worker woken by the move sees everything of this tick done.
  void step() {
    const int64_t t = clock.now_ns();
    ForceSample s;
    s.t_ns = t;
    s.w = world_->at(t);
    const bool sample = !dropout;
    if (sample) {
      samples_.push_back(s);
      (void)rec_ring_.push(s);
      last_sample_t_ = t;
    }
    path->tick(t, sample ? &s : nullptr);
    if (++ticks_ % 10 == 0) cal->on_timer(t);
    camera(t);
    clock.advance(2 * kMs);
  }

  // Steps while the worker is parked on the clock, until the run has ended (or `limit` of
  // clock time). While the worker computes (the fit) the clock stands still.
  void run_to_end(int64_t limit) {
    const int64_t t_end = clock.now_ns() + limit;
    while (cal->active() && clock.now_ns() < t_end)
      if (clock.await_waiting(1, 20ms)) step();
  }
  // Steps until pred() or `limit` of clock time. pred() is asked while the worker is parked,
  // so it sees the worker's state at the same clock time on every run.
  template <class Pred>
  bool run_until(Pred pred, int64_t limit) {
    const int64_t t_end = clock.now_ns() + limit;
    while (cal->active() && clock.now_ns() < t_end) {
      if (!clock.await_waiting(1, 20ms)) continue;
      if (pred()) return true;
      step();
    }
    return pred();
  }

  std::vector<std::string> stage_events() {
    std::lock_guard lock(mu_);
    return stages;
  }
  std::vector<nlohmann::json> progress_messages() {
    std::lock_guard lock(mu_);
    return progress;
  }
  const fs::path& dir() const { return dir_.p; }

  ManualClock clock{100 * kSec};
  CalibrationConfig cfg;
  std::unique_ptr<HapticPath> path;
  std::unique_ptr<Calibrator> cal;
  bool dropout = false;

 private:
  // The sim camera and the estimator: the frame at mid-exposure t once the samples cover
  // its pairing window, offered to the recorder while the run records.
  void camera(int64_t now) {
    while (next_frame_t_ + ps_.half_window_ns + 2 * kMs <= now) {
      const int64_t t = next_frame_t_;
      next_frame_t_ += 33'333'333;
      world_->render(t, image_);
      ++frames_;
      if (!recording_) continue;
      FrameResult r;
      r.seq = r.frame_id = r.frame_seq = ++seq_;
      r.frame_t_ns = t;
      r.exposure_us = 8000;
      r.half_window_ns = ps_.half_window_ns;
      r.paired = pair_force(samples_, t, ps_);
      r.flags = kFlagFrameOk | (r.paired.covered ? kFlagCovered : 0u);
      rec_->offer_frame(r, image_);
      if (start_reply_.valid()) {  // the file opens at the run's first frame: wait for it
        EXPECT_EQ(start_reply_.wait_for(60s), std::future_status::ready) << "the recorder did not answer";
        start_reply_ = {};
      }
    }
  }

  TempDir dir_;
  std::unique_ptr<haptic::HapticDevice> dev_;
  // The sim rig as the daemon sees it (drivers/sim_world.h); no script: zero force outside
  // the run.
  std::unique_ptr<drivers::SimWorld> world_ = sim::make_rig_world(sim::RigSettings{}, nullptr);
  SpscRing<ForceSample> rec_ring_{1 << 16};
  std::unique_ptr<Recorder> rec_;
  std::vector<ForceSample> samples_;
  PairingSettings ps_;
  cv::Mat image_ = cv::Mat(120, 160, CV_8UC3);
  int64_t next_frame_t_ = 100 * kSec + 33'333'333;
  uint64_t seq_ = 0;
  uint64_t ticks_ = 0;
  std::atomic<int64_t> last_sample_t_{0};
  std::atomic<uint64_t> tare_gen_{0}, frames_{0};
  std::atomic<bool> recording_{false};
  std::future<void> start_reply_;
  std::shared_ptr<const LoadedModel> loaded_;
  std::mutex mu_;
  std::vector<std::string> stages;
  std::vector<nlohmann::json> progress;
};

std::string slurp(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

nlohmann::json read_json(const fs::path& p) { return nlohmann::json::parse(slurp(p)); }

size_t lines(const std::string& s) { return size_t(std::count(s.begin(), s.end(), '\n')); }

// "N: line of a | line of b", the first line where two texts differ.
std::string first_difference(const std::string& a, const std::string& b) {
  std::istringstream ia(a), ib(b);
  std::string la, lb;
  for (size_t n = 1;; ++n) {
    const bool ga = bool(std::getline(ia, la)), gb = bool(std::getline(ib, lb));
    if (!ga && !gb) return "(none)";
    if (!ga || !gb || la != lb) return std::to_string(n) + ": " + (ga ? la : "(end)") + " | " + (gb ? lb : "(end)");
  }
}

TEST(Calibrator, AWholeRunOnAManualClockFliesEverySetpointFitsValidatesAndPublishesTheModel) {
  Bench b("nf-calibrator-run");
  const nlohmann::json reply = b.cal->start({{"subject", "S01"}});
  const size_t n_cal = reply.at("setpoints"), n_val = reply.at("validation_points");
  ASSERT_GE(n_cal, 5u);
  ASSERT_EQ(n_val, 4u);
  const fs::path session = reply.at("session").get<std::string>();
  EXPECT_EQ(session.parent_path(), b.dir());
  EXPECT_TRUE(b.cal->active());
  b.run_to_end(120 * kSec);

  const nlohmann::json st = b.cal->status();
  ASSERT_EQ(st["state"], "done") << st.dump(1);
  EXPECT_EQ(b.stage_events(), (std::vector<std::string>{"prechecks", "engaging", "running", "fitting", "done"}));
  // Progress: every setpoint flown, the prechecks passed, nothing left.
  EXPECT_EQ(st["setpoints"], n_cal + n_val);
  EXPECT_EQ(st["setpoint"], n_cal + n_val);
  EXPECT_EQ(st["calibration"]["done"], n_cal);
  EXPECT_EQ(st["validation"]["done"], n_val);
  EXPECT_LT(st["eta_s"].get<double>(), 0.5);
  for (const char* c : {"estop", "camera", "sensor", "tare", "finger", "device"})
    EXPECT_TRUE(st["prechecks"][c]["ok"].get<bool>()) << c << ": " << st["prechecks"].dump();
  EXPECT_LT(st["hold_rms_n"].get<double>(), 0.1);
  EXPECT_TRUE(st["error"].is_null());
  EXPECT_EQ(st["supervisor"]["latched"], false);
  EXPECT_EQ(st["supervisor"]["device"], "idle");
  // The status topic's progress while flying: the setpoint count only grows, through the run.
  int last = -1;
  bool mid = false;
  for (const auto& p : b.progress_messages()) {
    EXPECT_GE(p["setpoint"].get<int>(), last);
    last = p["setpoint"];
    if (p["state"] == "running" && last > 0 && last < int(n_cal + n_val)) mid = true;
  }
  EXPECT_TRUE(mid) << "no progress message mid-run";
  // The result: the model live, validated on the held-out frames, the report written.
  const nlohmann::json& res = st["result"];
  EXPECT_FALSE(res.value("model_id", "").empty()) << res.dump(1);
  EXPECT_GT(res["calibration_frames"].get<int>(), 10);
  EXPECT_GT(res["validation_frames"].get<int>(), 0);
  EXPECT_TRUE(res.contains("validation")) << res.dump(1);
  // The files beside the session.
  const std::string stem = (b.dir() / session.stem()).string();
  EXPECT_TRUE(fs::is_regular_file(session));
  EXPECT_TRUE(fs::is_regular_file(stem + ".model.h5"));
  EXPECT_EQ(res["model"], stem + ".model.h5");
  EXPECT_TRUE(fs::is_regular_file(stem + ".report/index.html"));
  const nlohmann::json state = read_json(stem + ".calib.json");
  EXPECT_EQ(state["completed"], true);
  EXPECT_EQ(state["done"]["calibration"], n_cal);
  EXPECT_EQ(state["done"]["validation"], n_val);
  EXPECT_EQ(state["subject"], "S01");
  const std::string ticks = slurp(stem + ".ticks.csv");
  EXPECT_EQ(ticks.rfind("t_ns,phase,index,sp_phase,", 0), 0u);
  EXPECT_GT(lines(ticks), 2000u);  // every 2 ms tick of the flight
  EXPECT_NE(ticks.find(",validation,"), std::string::npos);
  // What --resume's probe reads: the session holds the run's setpoint events.
  EXPECT_NO_THROW(read_calibration_session(session));
}

// A sensor that goes silent mid-run: the supervisor ramps the force to zero within 100 ms
// and lands the device; the run ends `stopped`, resumable, its setpoints kept.
struct DropoutRun {
  nlohmann::json status;
  std::vector<std::string> stages;
  std::string ticks;
  nlohmann::json state;
  bool model_written = false;
};

DropoutRun run_with_a_dropout_after(int setpoints) {
  Bench b("nf-calibrator-dropout");
  const nlohmann::json reply = b.cal->start({{"subject", "S02"}});
  EXPECT_TRUE(b.run_until([&] { return b.cal->status()["calibration"]["done"].get<int>() >= setpoints; }, 60 * kSec));
  b.dropout = true;
  b.run_to_end(60 * kSec);
  DropoutRun out;
  out.status = b.cal->status();
  out.stages = b.stage_events();
  const std::string stem = (b.dir() / fs::path(reply.at("session").get<std::string>()).stem()).string();
  out.ticks = slurp(stem + ".ticks.csv");
  out.state = read_json(stem + ".calib.json");
  out.model_written = fs::exists(stem + ".model.h5");
  return out;
}

TEST(Calibrator, ASensorDropoutMidRunStopsSafelyLandsAndLeavesAResumableRunTheSameEveryTime) {
  const DropoutRun a = run_with_a_dropout_after(2);
  const nlohmann::json& st = a.status;
  ASSERT_EQ(st["state"], "stopped") << st.dump(1);
  EXPECT_EQ(a.stages, (std::vector<std::string>{"prechecks", "engaging", "running", "stopped"}));
  EXPECT_NE(st["error"].get<std::string>().find("sensor_stale"), std::string::npos) << st["error"];
  EXPECT_NE(st["message"].get<std::string>().find("nailforce calibrate --resume"), std::string::npos);
  // The supervisor's stop: latched, force at zero within the ramp, landed.
  EXPECT_EQ(st["supervisor"]["latched"], true);
  EXPECT_EQ(st["supervisor"]["reason"], "sensor_stale");
  EXPECT_EQ(st["supervisor"]["device"], "landed");
  const nlohmann::json& stop = st["last_stop"];
  ASSERT_TRUE(stop.is_object()) << st.dump(1);
  EXPECT_EQ(stop["reason"], "sensor_stale");
  EXPECT_LE(stop["ramp_ms"].get<double>(), 102.0);
  EXPECT_LE(stop["landed_ms"].get<double>(), 102.0);
  // The setpoints held before the dropout are kept; no model.
  const int done = st["calibration"]["done"];
  EXPECT_GE(done, 2);
  EXPECT_LT(done, st["calibration"]["total"].get<int>());
  EXPECT_EQ(a.state["completed"], false);
  EXPECT_EQ(a.state["done"]["calibration"], done);
  EXPECT_FALSE(a.model_written);
  EXPECT_NE(a.ticks.find(",stopped,"), std::string::npos);  // the latched ticks are in the log
  // On the ManualClock the run is exactly repeatable: the same ticks, the same stop.
  const DropoutRun b = run_with_a_dropout_after(2);
  EXPECT_TRUE(a.ticks == b.ticks) << "the tick logs differ from line " << first_difference(a.ticks, b.ticks);
  EXPECT_EQ(a.status["last_stop"], b.status["last_stop"]);
  EXPECT_EQ(a.state["done"], b.state["done"]);
}

TEST(Calibrator, AnOperatorStopMidRunRampsDownAndEndsStopped) {
  Bench b("nf-calibrator-stop");
  b.cal->start({{"subject", "S03"}});
  ASSERT_TRUE(b.run_until([&] { return b.cal->status()["calibration"]["done"].get<int>() >= 1; }, 60 * kSec));
  EXPECT_EQ(b.cal->stop()["stopping"], true);
  b.run_to_end(60 * kSec);
  const nlohmann::json st = b.cal->status();
  ASSERT_EQ(st["state"], "stopped") << st.dump(1);
  EXPECT_EQ(b.stage_events().back(), "stopped");
  EXPECT_EQ(st["last_stop"]["reason"], "operator_stop");
  EXPECT_LE(st["last_stop"]["ramp_ms"].get<double>(), 102.0);
  // An operator's stop needs no resume hint; a new run waits for the clear.
  EXPECT_EQ(st["message"].get<std::string>().find("--resume"), std::string::npos) << st["message"];
  try {
    b.cal->start({{"subject", "S03"}});
    ADD_FAILURE() << "a run started on a latched supervisor";
  } catch (const CalError& e) {
    EXPECT_EQ(e.code, "latched");
  }
}

TEST(Calibrator, AFailedPrecheckEndsTheRunFailedBeforeAnythingMoves) {
  Bench b("nf-calibrator-precheck");
  b.dropout = true;  // the sensor silent from the start: its newest sample ages
  for (int i = 0; i < 100; ++i) b.step();
  b.cal->start({{"subject", "S04"}});
  b.run_to_end(30 * kSec);
  const nlohmann::json st = b.cal->status();
  ASSERT_EQ(st["state"], "failed") << st.dump(1);
  EXPECT_EQ(b.stage_events(), (std::vector<std::string>{"prechecks", "failed"}));
  EXPECT_EQ(st["prechecks"]["sensor"]["ok"], false);
  EXPECT_NE(st["error"].get<std::string>().find("precheck sensor"), std::string::npos) << st["error"];
  EXPECT_FALSE(st["prechecks"].contains("tare"));  // nothing after the failed check
  EXPECT_EQ(st["supervisor"]["device"], "idle");
}

}  // namespace
}  // namespace nf::rt
