// Issue 17 item 3: `nailforce validate --live` (offline::validate_live) runs exactly the
// daemon's per-frame path. The same phantom frames go through EstimatorThread::process
// (with the force ring, as nailforced) and through validate_live (registered by
// register-style Registrar calls, as the CLI does): the published force, its covariance
// and the raw prediction must be the same doubles, frame for frame, for a lag model whose
// causal filter (with its refits of q) makes every frame depend on the ones before.
#include <cmath>
#include <memory>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "common/clock.h"
#include "daemon/offline/pipeline.h"
#include "daemon/runtime/estimator_thread.h"
#include "estimator/dynamics.h"
#include "estimator/linear_model.h"
#include "tools/phantom/phantom.h"

namespace nf::rt {
namespace {

constexpr int64_t kMs = 1'000'000;
constexpr int64_t kSec = 1'000'000'000;

Eigen::Vector3d stream_force(double t) {
  return {0.8 * std::sin(2 * M_PI * 0.4 * t), 0.6 * std::sin(2 * M_PI * 0.7 * t + 1.0),
          3.5 + 1.8 * std::sin(2 * M_PI * 0.3 * t + 0.5)};
}

TEST(LivePath, ValidateLiveEqualsTheEstimatorThreadFrameForFrame) {
  const phantom::Renderer ren(phantom::make_subject(4), cv::Size(240, 180));
  std::mt19937_64 g(11);
  std::uniform_real_distribution<double> u(0, 1);
  // A linear model on 60 held phantom frames, with a coloration lag τ = 0.2 s.
  auto m = std::make_shared<LoadedModel>();
  m->file.registration.rows = m->file.registration.cols = 12;
  Registrar reg(m->file.registration);
  const int n = m->file.registration.rows * m->file.registration.cols, k = 60;
  Eigen::MatrixXd P(k, n), F(k, 3);
  Eigen::VectorXd x(n);
  for (int i = 0; i < k; ++i) {
    const Eigen::Vector3d f(2 * u(g) - 1, 2 * u(g) - 1, 1 + 5 * u(g));
    ASSERT_TRUE(reg.run(ren.render(f, {}, 0.1 * i, 1.0, g), x).ok);
    P.row(i) = x.transpose();
    F.row(i) = f.transpose();
  }
  m->file.model = fit_linear(P, F, m->file.registration.rows, m->file.registration.cols, FitOptions{});
  m->file.method = "test-lag";
  m->file.lag.tau_s = 0.2;
  m->file.lag.q_n2_per_s = Eigen::Vector3d(0.5, 0.5, 2.0);
  m->file.lag_cov_scale = Eigen::Vector3d(1.1, 0.9, 1.3);
  m->file.model.cov_scale = Eigen::Vector3d(1.2, 1.4, 0.8);
  m->id = "lag";
  m->fz_lo_n = 1, m->fz_hi_n = 6;
  m->predictor = std::make_unique<Predictor>(m->file.model);

  // A 30 fps stream of 220 frames (past the compensator's first refit at 150), the
  // tissue lagging the force by τ, forces at 500 Hz.
  const int frames = 220;
  const int64_t t0 = 20 * kSec, dt = 33'333'333;
  ManualClock clock{t0};
  FrameQueue queue{4};
  SpscRing<ForceSample> ring{16384};
  ModelSlot slot;
  slot.set(m);
  EstimatorConfig cfg;
  cfg.coverage_wait_ms = 0;
  EstimatorThread est{clock, queue, ring, slot, cfg, nullptr};
  for (int64_t t = t0 - kSec; t <= t0 + frames * dt + kSec; t += 2 * kMs) {
    ForceSample s;
    s.t_ns = t;
    const Eigen::Vector3d f = stream_force(double(t - t0) * 1e-9);
    s.w = {f[0], f[1], f[2], 0, 0, 0};
    ASSERT_TRUE(ring.push(s));
  }
  std::vector<double> ts;
  for (int i = 0; i < frames; ++i) ts.push_back(i * double(dt) * 1e-9);
  Eigen::MatrixXd truth(frames, 3);
  for (int i = 0; i < frames; ++i) truth.row(i) = stream_force(ts[size_t(i)]).transpose();
  const Eigen::MatrixXd tissue = lag_first_order(ts, truth, 0.2);

  FrameSet fs;
  fs.rows = fs.cols = 12;
  fs.n_total = size_t(frames);
  fs.P.resize(frames, n);
  fs.F.resize(frames, 3);
  std::vector<FrameResult> daemon;
  for (int i = 0; i < frames; ++i) {
    camera::Frame f;
    f.frame_id = uint64_t(i);
    f.seq = uint64_t(i + 1);
    f.mid_exposure_t_ns = t0 + i * dt;
    f.host_t_ns = f.mid_exposure_t_ns + 5 * kMs;
    f.exposure_us = 8000;
    f.status = camera::FrameStatus::kOk;
    f.image = ren.render(tissue.row(i).transpose(), {}, ts[size_t(i)], 1.0, g);
    daemon.push_back(est.process(f));
    ASSERT_TRUE(daemon.back().predicted()) << i << ": " << daemon.back().failure;
    ASSERT_TRUE(reg.run(f.image, x).ok);
    fs.P.row(i) = x.transpose();
    fs.F.row(i) = daemon.back().paired.mean.force().transpose();
    fs.frame.push_back(size_t(i));
    fs.t_ns.push_back(f.mid_exposure_t_ns);
    fs.covered.push_back(1);
  }
  const offline::Validation live = offline::validate_live(m->file, fs);
  ASSERT_EQ(live.n, size_t(frames));
  EXPECT_TRUE(live.lag_compensated);
  EXPECT_EQ(live.path, "live");
  double moved = 0;
  for (int i = 0; i < frames; ++i) {
    const FrameResult& d = daemon[size_t(i)];
    ASSERT_TRUE(d.lag_compensated);
    EXPECT_EQ(live.frame[size_t(i)], d.frame_id);
    for (int a = 0; a < 3; ++a) {
      EXPECT_EQ(live.predicted(i, a), d.force[a]) << "frame " << i << " axis " << a;
      EXPECT_EQ(live.predicted_raw(i, a), d.force_raw[a]) << "frame " << i << " axis " << a;
      EXPECT_EQ(live.sigma(i, a), std::sqrt(d.cov(a, a))) << "frame " << i << " axis " << a;
      moved = std::max(moved, std::abs(d.force[a] - d.force_raw[a]));
    }
  }
  EXPECT_GT(moved, 0.05);  // the filter acted: equality is not just of raw predictions
  // The offline smoother is not the live path: its predictions differ.
  const offline::Validation off = offline::validate(m->file, fs);
  EXPECT_TRUE(off.lag_compensated);
  EXPECT_GT((off.predicted - live.predicted).cwiseAbs().maxCoeff(), 1e-3);
  // Both are streams with an effective delay against the frames' force.
  EXPECT_TRUE(live.stream);
  EXPECT_EQ(live.delay_reference, "frames");
}

TEST(LivePath, ValidateLiveRefusesFramesOutOfTimeOrder) {
  FrameSet fs;
  fs.rows = fs.cols = 2;
  fs.n_total = 2;
  fs.P = Eigen::MatrixXd::Constant(2, 4, 0.5);
  fs.F = Eigen::MatrixXd::Zero(2, 3);
  fs.frame = {0, 1};
  fs.t_ns = {2 * kSec, kSec};
  fs.covered = {1, 1};
  ModelFile mf;
  mf.model.rows = mf.model.cols = 2;
  EXPECT_THROW(offline::validate_live(mf, fs), Error);
}

}  // namespace
}  // namespace nf::rt
