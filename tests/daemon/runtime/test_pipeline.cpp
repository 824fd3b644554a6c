// The daemon's pipeline logic on a ManualClock: the estimator thread's pairing of a frame
// with the force ring (and its bounded wait for coverage), the control loop feeding the
// rings, and the server's per-client drop-oldest queue. Deterministic: time moves only
// when the code under test sleeps on the ManualClock.
// Over 500 lines: three components' hand-offs that share one ManualClock harness.
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "daemon/runtime/control_loop.h"
#include "daemon/runtime/estimator_thread.h"
#include "daemon/runtime/event_loop.h"
#include "daemon/runtime/server.h"
#include "common/clock.h"
#include "drivers/force/force_sensor.h"
#include "estimator/direction/classifier.h"
#include "estimator/linear_model.h"
#include "tools/phantom/phantom.h"

namespace nf::rt {
namespace {

constexpr int64_t kMs = 1'000'000;
constexpr int64_t kSec = 1'000'000'000;

// ---------------------------------------------------------------- estimator pairing

struct EstimatorRig {
  explicit EstimatorRig(EstimatorConfig c = config()) : cfg(c) {}
  static EstimatorConfig config() {
    EstimatorConfig c;
    c.half_window_ms = -1;  // half the exposure
    c.max_gap_ms = 6;
    c.coverage_wait_ms = 0;
    return c;
  }
  // A sample every 2 ms on [from, to], fz = its time in ms (the mean is then the window's centre).
  void samples(int64_t from, int64_t to, int64_t step = 2 * kMs) {
    for (int64_t t = from; t <= to; t += step) {
      ForceSample s;
      s.t_ns = t;
      s.w = {1.0, -2.0, double(t) / kMs, 0, 0, 0};
      ASSERT_TRUE(ring.push(s));
    }
  }
  FrameResult frame(int64_t mid, double exposure_us = 8000) {
    camera::Frame f;
    f.frame_id = ++id;
    f.seq = id;
    f.mid_exposure_t_ns = mid;
    f.host_t_ns = mid + 5 * kMs;
    f.exposure_us = exposure_us;
    f.status = camera::FrameStatus::kOk;
    f.image = cv::Mat(8, 8, CV_8UC3, cv::Scalar(10, 20, 30));
    return est.process(f);
  }

  ManualClock clock{10 * kSec};
  FrameQueue queue{4};
  SpscRing<ForceSample> ring{8192};
  ModelSlot model;
  EstimatorConfig cfg;
  EstimatorThread est{clock, queue, ring, model, cfg, nullptr};
  uint64_t id = 0;
};

TEST(EstimatorPairing, MeanOverTheExposureWindowAndFlags) {
  EstimatorRig r;
  r.samples(9 * kSec, 11 * kSec);
  const FrameResult f = r.frame(10 * kSec);  // window 10 s ± 4 ms: samples at -4, -2, 0, 2, 4 ms
  EXPECT_EQ(f.seq, 1u);
  EXPECT_EQ(f.frame_t_ns, 10 * kSec);
  EXPECT_EQ(f.paired.n_samples, 5);
  EXPECT_TRUE(f.paired.covered);
  EXPECT_DOUBLE_EQ(f.paired.mean.w[0], 1.0);
  EXPECT_DOUBLE_EQ(f.paired.mean.w[1], -2.0);
  EXPECT_DOUBLE_EQ(f.paired.mean.w[2], 10'000.0);
  EXPECT_EQ(f.flags, uint32_t(kFlagFrameOk | kFlagCovered));
  EXPECT_EQ(f.failure, "no model loaded");
  EXPECT_FALSE(f.predicted());
  EXPECT_EQ(f.publish_t_ns, r.clock.now_ns());
  EXPECT_EQ(r.clock.now_ns(), 10 * kSec);  // covered: no wait
  // A configured half-window overrides the exposure's: ± 1 ms holds 10 s - 0 and ± nothing else.
  EstimatorConfig c = EstimatorRig::config();
  c.half_window_ms = 1;
  r.est.set_tuning(c);
  const FrameResult g = r.frame(10 * kSec + 33 * kMs);  // samples at 10.032, 10.034
  EXPECT_EQ(g.seq, 2u);
  EXPECT_EQ(g.paired.n_samples, 2);
  EXPECT_DOUBLE_EQ(g.paired.mean.w[2], 10'033.0);
  EXPECT_EQ(r.est.frames(), 2u);
  EXPECT_EQ(r.est.uncovered(), 0u);
}

TEST(EstimatorPairing, ASensorGapInTheWindowIsFlaggedUncovered) {
  EstimatorRig r;
  r.samples(9 * kSec, 10 * kSec - 4 * kMs);
  r.samples(10 * kSec + 4 * kMs, 11 * kSec);  // 8 ms without samples > max_gap 6 ms
  const FrameResult f = r.frame(10 * kSec);
  EXPECT_FALSE(f.paired.covered);
  EXPECT_EQ(f.flags & kFlagCovered, 0u);
  EXPECT_EQ(r.est.uncovered(), 1u);
  // A wider max_gap_ms (reload) accepts the same gap.
  EstimatorConfig c = EstimatorRig::config();
  c.max_gap_ms = 10;
  r.est.set_tuning(c);
  EXPECT_TRUE(r.frame(10 * kSec).paired.covered);
  EXPECT_EQ(r.est.uncovered(), 1u);
}

TEST(EstimatorPairing, WaitsOnTheClockForCoverageThenGivesUpExactly) {
  EstimatorConfig c = EstimatorRig::config();
  c.coverage_wait_ms = 40;
  EstimatorRig r(c);
  r.samples(9 * kSec, 10 * kSec - 4 * kMs);  // the window 10 s ± 4 ms has only its first sample
  const int64_t t0 = r.clock.now_ns();
  const FrameResult f = r.frame(10 * kSec);
  EXPECT_EQ(r.clock.now_ns(), t0 + 40 * kMs);  // waited coverage_wait_ms on the clock, no longer
  EXPECT_EQ(f.publish_t_ns, t0 + 40 * kMs);
  EXPECT_FALSE(f.paired.covered);
  EXPECT_EQ(f.paired.n_samples, 1);
  // The samples that come later are used by the next frame.
  r.samples(10 * kSec + 4 * kMs, 11 * kSec);
  const FrameResult g = r.frame(10 * kSec + 34 * kMs);
  EXPECT_TRUE(g.paired.covered);
  EXPECT_EQ(r.clock.now_ns(), t0 + 40 * kMs);  // covered at once: no wait
}

TEST(EstimatorPairing, KeepsTwoSecondsOfHistory) {
  EstimatorRig r;
  r.samples(5 * kSec, 9 * kSec);
  EXPECT_TRUE(r.frame(8 * kSec + 500 * kMs).paired.covered);
  // Samples older than 2 s before the last frame are gone.
  EXPECT_TRUE(r.frame(6 * kSec + 600 * kMs).paired.covered);
  const FrameResult old = r.frame(6 * kSec + 400 * kMs);
  EXPECT_EQ(old.paired.n_samples, 0);
  EXPECT_FALSE(old.paired.covered);
}

TEST(EstimatorPairing, ASensorThatGoesBackInTimeRestartsTheHistory) {
  EstimatorRig r;
  r.samples(9 * kSec, 10 * kSec);
  EXPECT_TRUE(r.frame(9 * kSec + 500 * kMs).paired.covered);
  r.samples(2 * kSec, 3 * kSec);  // a restarted (sim) sensor
  const FrameResult f = r.frame(2 * kSec + 500 * kMs);
  EXPECT_TRUE(f.paired.covered);
  EXPECT_DOUBLE_EQ(f.paired.mean.w[2], 2'500.0);
  EXPECT_EQ(r.frame(9 * kSec + 500 * kMs).paired.n_samples, 0);
}

TEST(EstimatorPairing, AnIncompleteFrameIsPairedButNotPredicted) {
  EstimatorRig r;
  r.samples(9 * kSec, 11 * kSec);
  camera::Frame f;
  f.frame_id = 7;
  f.mid_exposure_t_ns = 10 * kSec;
  f.exposure_us = 8000;
  f.status = camera::FrameStatus::kIncomplete;
  const FrameResult res = r.est.process(f);
  EXPECT_TRUE(res.paired.covered);
  EXPECT_EQ(res.flags & kFlagFrameOk, 0u);
  EXPECT_EQ(res.frame_id, 7u);
}

// A model fitted on registered phantom frames (P04, random forces), with or without an
// impossible intensity gate (every pixel outside its calibrated range).
std::shared_ptr<const LoadedModel> phantom_model(bool gated, cv::Mat& frame) {
  const phantom::Renderer ren(phantom::make_subject(4), cv::Size(320, 240));
  std::mt19937_64 g(7);
  std::uniform_real_distribution<double> u(0, 1);
  auto m = std::make_shared<LoadedModel>();
  Registrar reg(m->file.registration);
  const int n = m->file.registration.rows * m->file.registration.cols, k = 60;
  Eigen::MatrixXd P(k, n), F(k, 3);
  Eigen::VectorXd x(n);
  for (int i = 0; i < k; ++i) {
    const Eigen::Vector3d f(2 * u(g) - 1, 2 * u(g) - 1, 1 + 5 * u(g));
    const cv::Mat img = ren.render(f, {}, 0.1 * i, 1.0, g);
    EXPECT_TRUE(reg.run(img, x).ok);
    P.row(i) = x.transpose();
    F.row(i) = f.transpose();
  }
  frame = ren.render({0, 0, 3}, {}, 9.0, 1.0, g);
  m->file.model = fit_linear(P, F, m->file.registration.rows, m->file.registration.cols, FitOptions{});
  if (gated) m->file.model.gate = Eigen::MatrixXd::Constant(n, 2, 2.0);  // intensities are in [0, 1]
  m->file.method = "test";
  m->id = gated ? "gated" : "plain";
  m->fz_lo_n = 1, m->fz_hi_n = 6;
  m->predictor = std::make_unique<Predictor>(m->file.model);
  return m;
}

TEST(EstimatorModel, ARangeGatedFrameHasNoForceAndSaysWhy) {
  cv::Mat image;
  for (bool gated : {false, true}) {
    EstimatorRig r;
    r.model.set(phantom_model(gated, image));
    r.samples(9 * kSec, 11 * kSec);
    camera::Frame f;
    f.frame_id = 1;
    f.mid_exposure_t_ns = 10 * kSec;
    f.exposure_us = 8000;
    f.status = camera::FrameStatus::kOk;
    f.image = image;
    const FrameResult res = r.est.process(f);
    EXPECT_NE(res.flags & kFlagRegistered, 0u) << res.failure;
    EXPECT_EQ(res.model_id, gated ? "gated" : "plain");
    if (gated) {
      EXPECT_EQ(res.flags & kFlagUsable, 0u);
      EXPECT_FALSE(res.predicted());
      EXPECT_NE(res.failure.find("outside the model's calibrated range"), std::string::npos) << res.failure;
      EXPECT_TRUE(std::isnan(res.force[2]));
      EXPECT_EQ(r.est.predicted(), 0u);
    } else {
      EXPECT_NE(res.flags & kFlagUsable, 0u);
      EXPECT_TRUE(res.predicted());
      EXPECT_EQ(res.failure, "");
      EXPECT_TRUE(std::isfinite(res.force[2]));
      EXPECT_EQ(r.est.predicted(), 1u);
    }
    EXPECT_FALSE(res.direction.present);  // no atlas
  }
}

// A direction atlas (N = 20) trained on one phantom subject's registered frames of the six
// classes, its rest frame and one frame of each class in a new pose.
struct DirectionFixture {
  cv::Mat rest, press;
  std::shared_ptr<const direction::Atlas> atlas;
};
const DirectionFixture& direction_fixture() {
  static const DirectionFixture fx = [] {
    DirectionFixture d;
    const phantom::Renderer ren(phantom::make_subject(4), cv::Size(320, 240));
    std::mt19937_64 g(41);
    std::normal_distribution<double> z;
    auto force = [&](int c) -> Eigen::Vector3d {
      const double a = 2.5 + 0.3 * z(g), b = 2.5 + 0.3 * z(g);
      switch (c) {
        case 0: return {a, 0, b};
        case 1: return {-a, 0, b};
        case 2: return {0, a, b};
        case 3: return {0, -a, b};
        case 4: return {0, 0, a + 1.5};
        default: return {0, 0, 0.1};
      }
    };
    d.rest = ren.render({0, 0, 0.1}, {}, 0, 1.0, g);
    direction::FeatureSettings fs;
    fs.resolution = 20;
    const direction::RegistrationConfig rc;
    const direction::SubjectRegistration sr(d.rest, rc);
    direction::RegistrationScratch scratch(sr.config().view);
    std::vector<Eigen::VectorXd> rows;
    std::vector<int> labels;
    for (int i = 0; i < 72; ++i) {
      phantom::Pose p;
      p.angle_deg = 4 * z(g), p.dx = 0.02 * z(g), p.dy = 0.02 * z(g);
      const cv::Mat img = ren.render(force(i % 6), p, 0.1 * i, 1.0, g);
      cv::Mat canvas;
      if (!sr.register_frame(img, canvas, scratch).ok) continue;
      rows.push_back(direction::features(canvas, sr.reference_canvas(), fs));
      labels.push_back(i % 6);
    }
    Eigen::MatrixXd X(Eigen::Index(rows.size()), rows[0].size());
    for (size_t i = 0; i < rows.size(); ++i) X.row(Eigen::Index(i)) = rows[i].transpose();
    d.atlas = std::make_shared<const direction::Atlas>(
        direction::train_atlas(X, labels, std::vector<std::string>(rows.size(), "P04"), rc, fs));
    d.press = ren.render({0, 0, 4.5}, {}, 20.0, 1.0, g);
    return d;
  }();
  return fx;
}

TEST(EstimatorDirection, TheReferenceIsAFrameAtRestAndTheLabelIsDebounced) {
  const DirectionFixture& fx = direction_fixture();
  EstimatorRig r;
  // Force samples every 2 ms: 3 N pressed until 10.5 s, then 0.1 N.
  for (int64_t t = 9 * kSec; t <= 12 * kSec; t += 2 * kMs) {
    ForceSample s;
    s.t_ns = t;
    s.w = {0, 0, t < 10 * kSec + 500 * kMs ? 3.0 : 0.1, 0, 0, 0};
    ASSERT_TRUE(r.ring.push(s));
  }
  int64_t mid = 10 * kSec;
  auto frame = [&](const cv::Mat& img) {
    camera::Frame f;
    f.frame_id = ++r.id;
    f.mid_exposure_t_ns = mid;
    mid += 33 * kMs;
    f.exposure_us = 8000;
    f.status = camera::FrameStatus::kOk;
    f.image = img;
    return r.est.process(f);
  };
  std::vector<std::string> errors;
  std::vector<nlohmann::json> infos;
  auto done = [&](const std::string& e, const nlohmann::json& i) { errors.push_back(e), infos.push_back(i); };

  // No atlas: the request fails at the next frame.
  ASSERT_TRUE(r.est.request_reference("P04", done));
  EXPECT_FALSE(frame(fx.rest).direction.present);
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_NE(errors[0].find("no direction atlas"), std::string::npos) << errors[0];

  r.est.set_atlas(fx.atlas);
  ASSERT_TRUE(r.est.request_reference("P04", done));
  EXPECT_FALSE(r.est.request_reference("P04", done));  // one at a time
  // Pressed (3 N measured): not taken, even though the frame shows a finger.
  for (int i = 0; i < 5; ++i) EXPECT_FALSE(frame(fx.rest).direction.present);
  EXPECT_EQ(errors.size(), 1u);
  while (mid < 10 * kSec + 520 * kMs) frame(fx.rest);
  ASSERT_EQ(errors.size(), 1u);
  // At rest: the next frame is the reference, and is classified at once.
  const FrameResult first = frame(fx.rest);
  ASSERT_EQ(errors.size(), 2u);
  EXPECT_EQ(errors[1], "");
  EXPECT_EQ(infos[1]["frame_id"], first.frame_id);
  EXPECT_EQ(infos[1]["subject"], "P04");
  EXPECT_TRUE(infos[1]["own_layer"]);
  EXPECT_NEAR(infos[1]["measured_force"][2].get<double>(), 0.1, 1e-9);
  ASSERT_TRUE(first.direction.present);
  ASSERT_TRUE(first.direction.ok) << first.direction.failure;
  EXPECT_EQ(first.direction.label, 5);  // zero
  double sum = 0;
  for (double p : first.direction.probabilities) sum += p;
  EXPECT_NEAR(sum, 1.0, 1e-9);
  EXPECT_FALSE(first.direction.changed);
  EXPECT_EQ(first.direction.decided, -1);
  // Same label on 3 consecutive frames decides it; a change needs 3 again.
  EXPECT_FALSE(frame(fx.rest).direction.changed);
  const FrameResult third = frame(fx.rest);
  EXPECT_TRUE(third.direction.changed);
  EXPECT_EQ(third.direction.decided, 5);
  EXPECT_FALSE(frame(fx.rest).direction.changed);
  std::vector<FrameResult> pressed;
  for (int i = 0; i < 3; ++i) pressed.push_back(frame(fx.press));
  EXPECT_EQ(pressed[0].direction.label, 4);  // -fz
  EXPECT_EQ(pressed[0].direction.decided, 5);
  EXPECT_FALSE(pressed[1].direction.changed);
  EXPECT_TRUE(pressed[2].direction.changed);
  EXPECT_EQ(pressed[2].direction.decided, 4);
  // An incomplete frame is not classified and breaks the run.
  camera::Frame bad;
  bad.frame_id = ++r.id;
  bad.mid_exposure_t_ns = mid;
  bad.status = camera::FrameStatus::kIncomplete;
  const FrameResult b = r.est.process(bad);
  EXPECT_TRUE(b.direction.present);
  EXPECT_FALSE(b.direction.ok);
  EXPECT_EQ(b.direction.failure, "frame incomplete");
  EXPECT_EQ(b.direction.decided, 4);
  // A new atlas keeps the reference taken.
  r.est.set_atlas(fx.atlas);
  EXPECT_TRUE(frame(fx.rest).direction.ok);
  r.est.set_atlas(nullptr);
  EXPECT_FALSE(frame(fx.rest).direction.present);
}

// ---------------------------------------------------------------- control loop

TEST(ControlLoop, OnAManualClockEveryPeriodIsExactAndTheRingsCountTheirDrops) {
  ManualClock clock(1 * kSec);
  toml::table sim{{"rate_hz", 500}};
  auto sensor = force::make_force_sensor("sim", sim, force::SensorEnv{&clock, nullptr});
  ControlConfig cfg;
  cfg.rate_hz = 500;
  cfg.rt_priority = 0;
  SpscRing<ForceSample> to_est(256), to_rec(64);
  ControlLoop loop(*sensor, clock, cfg, to_est, to_rec);
  sensor->start();
  const int64_t t0 = clock.now_ns();
  loop.start();
  // The estimator side drains its ring; the recorder side does not (a stalled consumer).
  std::vector<int64_t> got;
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  ForceSample s;
  while (loop.samples() < 20'000 && std::chrono::steady_clock::now() < give_up)
    while (to_est.pop(s)) got.push_back(s.t_ns);
  loop.stop();
  sensor->stop();
  while (to_est.pop(s)) got.push_back(s.t_ns);
  const uint64_t n = loop.samples();
  ASSERT_GE(n, 20'000u);
  EXPECT_EQ(loop.timeouts(), 0u);
  EXPECT_EQ(loop.overruns(), 0u);
  EXPECT_EQ(loop.heartbeat(), n);
  // Samples on the sensor's 2 ms grid, in order; what the estimator ring did not lose is
  // all there, and what it lost is counted.
  EXPECT_EQ(got.size() + to_est.drops(), n);
  int64_t prev = t0 - 2 * kMs;
  uint64_t bad = 0;
  for (int64_t t : got) {
    if (t <= prev || (t - t0) % (2 * kMs) != 0) ++bad;
    prev = t;
  }
  EXPECT_EQ(bad, 0u);
  EXPECT_EQ(got.back(), t0 + int64_t(n - 1) * 2 * kMs);
  EXPECT_EQ(to_rec.pushed(), 64u);
  EXPECT_EQ(to_rec.drops(), n - 64);
  // The clock is exact: every period is 2 ms and every sample is taken when it is due.
  const PeriodHistogram ph = loop.histogram();
  EXPECT_EQ(ph.count, n - 1);
  EXPECT_EQ(ph.max_abs_ns, 0);
  EXPECT_EQ(ph.bins[PeriodHistogram::kHalfRange_us], n - 1);
  const LatencyHistogram lh = loop.latency_histogram();
  EXPECT_EQ(lh.count, n);
  EXPECT_EQ(lh.max_ns, 0);
  EXPECT_EQ(lh.bins[0], n);
}

TEST(ControlLoop, ACgroupWithoutRealTimeRuntimeIsNamedAsTheCause) {
  // A cgroup v1 tree in a scratch directory: cpu:/init.scope with runtime 0, the root with
  // 950 ms, a "cpu,cpuacct" mount with runtime.
  namespace fs = std::filesystem;
  const fs::path root = fs::temp_directory_path() / ("nf-cgroup-" + std::to_string(::getpid()));
  fs::create_directories(root / "cpu" / "init.scope");
  fs::create_directories(root / "cpu,cpuacct" / "svc");
  auto put = [](const fs::path& p, const char* v) { std::FILE* f = std::fopen(p.c_str(), "w"); std::fputs(v, f); std::fclose(f); };
  put(root / "cpu" / "cpu.rt_runtime_us", "950000\n");
  put(root / "cpu" / "init.scope" / "cpu.rt_runtime_us", "0\n");
  put(root / "cpu,cpuacct" / "svc" / "cpu.rt_runtime_us", "0\n");
  const std::string r = root.string();
  const std::string cause = realtime_cgroup_cause("9:name=systemd:/init.scope\n1:cpu:/init.scope\n0::/init.scope\n", r);
  EXPECT_NE(cause.find("cpu:/init.scope has cpu.rt_runtime_us 0"), std::string::npos) << cause;
  EXPECT_NE(cause.find(r + "/cpu/init.scope/cpu.rt_runtime_us"), std::string::npos) << cause;
  EXPECT_EQ(realtime_cgroup_cause("1:cpu:/\n0::/\n", r), "");  // the root has runtime: not the cause
  EXPECT_NE(realtime_cgroup_cause("4:cpu,cpuacct:/svc\n", r).find("cpu,cpuacct/svc/cpu.rt_runtime_us"), std::string::npos);
  EXPECT_EQ(realtime_cgroup_cause("0::/user.slice\n", r), "");      // cgroup v2 only: no such file
  EXPECT_EQ(realtime_cgroup_cause("1:cpu:/missing\n", r), "");      // unreadable: no guess
  EXPECT_EQ(realtime_cgroup_cause("garbage", r), "");
  fs::remove_all(root);
}

TEST(ControlLoop, HistogramQuantiles) {
  PeriodHistogram h;
  // 90 periods exact, 9 at +40 us, 1 at -3000 us.
  h.bins[PeriodHistogram::kHalfRange_us] = 90;
  h.bins[PeriodHistogram::kHalfRange_us + 40] = 9;
  h.bins[PeriodHistogram::kHalfRange_us - 3000] = 1;
  EXPECT_EQ(h.abs_quantile_us(0.5), 0);
  EXPECT_EQ(h.abs_quantile_us(0.95), 40);
  EXPECT_EQ(h.abs_quantile_us(1.0), 3000);
  LatencyHistogram l;
  l.bins[3] = 50;
  l.bins[7] = 49;
  l.bins[900] = 1;
  EXPECT_EQ(l.quantile_us(0.5), 3);  // the 50th of 100 sorted values is the last 3
  EXPECT_EQ(l.quantile_us(0.51), 7);
  EXPECT_EQ(l.quantile_us(0.25), 3);
  EXPECT_EQ(l.quantile_us(0.99), 7);
  EXPECT_EQ(l.quantile_us(1.0), 900);
  EXPECT_EQ(LatencyHistogram{}.quantile_us(0.5), 0);
}

// ---------------------------------------------------------------- server client queue

struct NoDaemon : Server::Delegate {
  nlohmann::json hello(SocketKind) override { return {{"daemon", "test"}}; }
  void command(const Request&) override {}
};

int connect_to(const std::string& path, int rcvbuf) {
  const int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (rcvbuf > 0) setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::snprintf(a.sun_path, sizeof a.sun_path, "%s", path.c_str());
  if (connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    close(fd);
    return -1;
  }
  return fd;
}

// Reads what is available (non-blocking) and returns the complete lines.
std::vector<nlohmann::json> read_lines(int fd, std::string& buf) {
  char tmp[65536];
  for (;;) {
    const ssize_t n = recv(fd, tmp, sizeof tmp, MSG_DONTWAIT);
    if (n <= 0) break;
    buf.append(tmp, size_t(n));
  }
  std::vector<nlohmann::json> out;
  size_t nl;
  while ((nl = buf.find('\n')) != std::string::npos) {
    out.push_back(nlohmann::json::parse(buf.substr(0, nl)));
    buf.erase(0, nl + 1);
  }
  return out;
}

TEST(ServerQueue, ASlowClientLosesOnlyItsOldestMessagesAndIsToldExactlyHowMany) {
  char tmpl[] = "/tmp/nf-server-XXXXXX";
  ASSERT_NE(mkdtemp(tmpl), nullptr);
  ServerConfig cfg;
  cfg.runtime_dir = tmpl;
  cfg.client_queue = 8;
  EventLoop loop;
  NoDaemon delegate;
  unsetenv("LISTEN_FDS");
  Server server(loop, cfg, delegate);
  server.listen();
  const std::string path = server.data_path();
  const int slow = connect_to(path, 4096), fast = connect_to(path, 0);
  ASSERT_GE(slow, 0);
  ASSERT_GE(fast, 0);
  for (int fd : {slow, fast}) {
    const std::string sub = "{\"id\":1,\"cmd\":\"subscribe\",\"topics\":[\"predictions\"]}\n";
    ASSERT_EQ(send(fd, sub.data(), sub.size(), 0), ssize_t(sub.size()));
  }
  std::string slow_buf, fast_buf;
  std::vector<nlohmann::json> slow_msgs, fast_msgs;
  for (int i = 0; i < 200 && server.subscribers(Topic::predictions) < 2; ++i) loop.run_once(10);
  ASSERT_EQ(server.subscribers(Topic::predictions), 2u);

  // Rounds of 40 messages while the slow client does not read, each followed by a read
  // of a varying number of bytes, so that "dropped" notices get queued at every possible
  // moment — some behind a full kernel buffer, where the next round's drops reach them.
  // Messages of ~6 KB: the kernel reports the socket writable again only when 3/4 of its
  // 64 KiB buffer is free, so a flush can leave a few messages (and then a notice) queued.
  constexpr int kRounds = 150, kPerRound = 40, kMessages = kRounds * kPerRound;
  const std::string pad(6000, 'x');
  std::vector<char> chunk(70000);
  for (int round = 0; round < kRounds; ++round) {
    for (int i = round * kPerRound; i < (round + 1) * kPerRound; ++i) {
      server.broadcast(Topic::predictions, make_line({{"type", "prediction"}, {"seq", i}, {"pad", pad}}));
      loop.run_once(0);
      for (auto& m : read_lines(fast, fast_buf)) fast_msgs.push_back(m);  // the fast client keeps up
    }
    const size_t want = size_t(round) * 7919 % chunk.size() + 1;
    const ssize_t n = recv(slow, chunk.data(), want, MSG_DONTWAIT);
    if (n > 0) slow_buf.append(chunk.data(), size_t(n));
    loop.run_once(0);
  }
  // Until the newest message has arrived and then the queue has been empty for a while
  // (a last "dropped" notice may follow it).
  int quiet = 0;
  bool newest = false;
  for (int i = 0; i < 20000 && quiet < 20; ++i) {
    loop.run_once(1);
    const auto got = read_lines(slow, slow_buf);
    for (const auto& m : got) {
      slow_msgs.push_back(m);
      if (m["type"] == "prediction" && m["seq"] == kMessages - 1) newest = true;
    }
    for (auto& m : read_lines(fast, fast_buf)) fast_msgs.push_back(m);
    quiet = newest && got.empty() ? quiet + 1 : 0;
  }
  ASSERT_TRUE(newest);  // the newest are kept
  auto tally = [](const std::vector<nlohmann::json>& msgs, int& received, uint64_t& told, uint64_t& last_total,
                  int& disorder) {
    int last = -1;
    for (const auto& m : msgs) {
      if (m["type"] == "prediction") {
        if (m["seq"].get<int>() <= last) ++disorder;
        last = m["seq"];
        ++received;
      } else if (m["type"] == "dropped") {
        told += m["count"].get<uint64_t>();
        last_total = m["total"];
      }
    }
  };
  int fast_n = 0, slow_n = 0, fast_bad = 0, slow_bad = 0;
  uint64_t fast_told = 0, slow_told = 0, fast_total = 0, slow_total = 0;
  tally(fast_msgs, fast_n, fast_told, fast_total, fast_bad);
  tally(slow_msgs, slow_n, slow_told, slow_total, slow_bad);
  EXPECT_EQ(fast_n, kMessages);  // the slow client never cost the fast one a message
  EXPECT_EQ(fast_told, 0u);
  EXPECT_EQ(fast_bad, 0);
  EXPECT_EQ(slow_bad, 0);
  EXPECT_GT(slow_told, 0u);
  EXPECT_LT(slow_n, kMessages);
  EXPECT_EQ(uint64_t(slow_n) + slow_told, uint64_t(kMessages));  // every loss was told
  EXPECT_EQ(slow_total, slow_told);
  EXPECT_EQ(server.dropped_total(), slow_told);

  close(slow);
  close(fast);
  server.close_all();
  EXPECT_FALSE(std::filesystem::exists(path));
  std::filesystem::remove_all(tmpl);
}

}  // namespace
}  // namespace nf::rt
