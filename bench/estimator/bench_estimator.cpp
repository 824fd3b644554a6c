// Estimator benchmarks (docs/performance.md):
//   BM_Fit                 fit time for 1500 frames at 20×20 and 50×50, per method
//   BM_RegisterPredict     per-frame registration + prediction of a 640×480 phantom frame
//   BM_PlainResize         the reference: cv::resize of the same frame to the model size
//   BM_PredictMethod       per-frame prediction (registered vector in, force + covariance out)
//                          per fit method at 20×20 and 50×50: 002-robust (also 002, cv:
//                          the same predictor), 001-linear, lag (predictor + causal lag
//                          compensation, AdaptiveLagCompensator), poly (Levenberg–Marquardt, gated)
//   BM_LagNoiseFit         fit_lag_noise on 300 frames (the live refit) and 3000 (offline)
// Per-frame benchmarks also report p50/p99 of individual iterations as counters.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <random>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "estimator/dynamics.h"
#include "estimator/linear_model.h"
#include "estimator/poly_model.h"
#include "estimator/registration.h"
#include "tools/phantom/phantom.h"

namespace {

using namespace nf;

// Calibration data at a resolution, made by registering phantom frames once (cached).
struct Data {
  Eigen::MatrixXd P, F;
};
const Data& calibration(int side) {
  static std::map<int, Data> cache;
  auto it = cache.find(side);
  if (it != cache.end()) return it->second;
  const phantom::Renderer ren(phantom::make_subject(4), {320, 240});
  RegistrationSettings rs;
  rs.rows = rs.cols = side;
  Registrar reg(rs);
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> u(0, 1), a(-3, 3), d(-0.03, 0.03);
  Data data;
  const int k = 1500;
  data.P.resize(k, side * side);
  data.F.resize(k, 3);
  Eigen::VectorXd out(side * side);
  for (int t = 0; t < k;) {
    const double fz = 10 * u(rng), r = 0.8 * fz * std::sqrt(u(rng)), th = 6.2831853 * u(rng);
    const Eigen::Vector3d f(std::min(5.0, r) * std::cos(th), std::min(5.0, r) * std::sin(th), fz);
    phantom::Pose pose;
    pose.angle_deg = a(rng), pose.dx = d(rng), pose.dy = d(rng);
    if (!reg.run(ren.render(f, pose, t / 2.0, 1.0, rng), out).ok) continue;
    data.P.row(t) = out.transpose();
    data.F.row(t) = f.transpose();
    ++t;
  }
  return cache.emplace(side, std::move(data)).first->second;
}

void BM_Fit(benchmark::State& state) {
  const int side = int(state.range(0));
  const Data& d = calibration(side);
  FitOptions o;
  o.saturation = state.range(1) ? SaturationMethod::force_range : SaturationMethod::none;
  o.covariance = CovarianceMethod::shrunk;
  for (auto _ : state) {
    LinearModel m = fit_linear(d.P, d.F, side, side, o);
    benchmark::DoNotOptimize(m.C.data());
  }
  state.SetLabel(std::to_string(d.P.rows()) + " frames, " + std::to_string(side) + "x" + std::to_string(side) +
                 (state.range(1) ? ", saturation force-range" : ", no saturation") + ", shrunk");
}
BENCHMARK(BM_Fit)->Args({20, 1})->Args({20, 0})->Args({50, 1})->Args({50, 0})->Unit(benchmark::kMillisecond)->Iterations(3);

void percentiles(benchmark::State& state, std::vector<double>& us) {
  std::sort(us.begin(), us.end());
  state.counters["p50_us"] = us[us.size() / 2];
  state.counters["p99_us"] = us[std::min(us.size() - 1, us.size() * 99 / 100)];
}

cv::Mat frame640() {
  static const cv::Mat f = [] {
    const phantom::Renderer ren(phantom::make_subject(4), {640, 480});
    std::mt19937_64 rng(7);
    phantom::Pose pose;
    pose.angle_deg = 4;
    return ren.render({0.5, -1.0, 4.0}, pose, 0.0, 1.0, rng);
  }();
  return f;
}

void BM_RegisterPredict(benchmark::State& state) {
  const int side = int(state.range(0));
  const Data& d = calibration(side);
  FitOptions o;
  const LinearModel m = fit_linear(d.P, d.F, side, side, o);
  const Predictor pred(m);
  RegistrationSettings rs;
  rs.rows = rs.cols = side;
  Registrar reg(rs);
  const cv::Mat img = frame640();
  Eigen::VectorXd p(side * side);
  std::vector<double> us;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    const Registration r = reg.run(img, p);
    const Prediction f = pred.predict(p);
    benchmark::DoNotOptimize(f.f.data());
    benchmark::DoNotOptimize(r.ok);
    us.push_back(std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
  }
  percentiles(state, us);
  state.SetLabel("640x480 RGB -> " + std::to_string(side) + "x" + std::to_string(side));
}
BENCHMARK(BM_RegisterPredict)->Arg(20)->Arg(50)->Unit(benchmark::kMicrosecond);

void BM_RegisterOnly(benchmark::State& state) {
  RegistrationSettings rs;
  rs.rows = rs.cols = int(state.range(0));
  Registrar reg(rs);
  const cv::Mat img = frame640();
  Eigen::VectorXd p(rs.rows * rs.cols);
  for (auto _ : state) benchmark::DoNotOptimize(reg.run(img, p).ok);
}
BENCHMARK(BM_RegisterOnly)->Arg(20)->Unit(benchmark::kMicrosecond);

void BM_PredictOnly(benchmark::State& state) {
  const int side = int(state.range(0));
  const Data& d = calibration(side);
  const LinearModel m = fit_linear(d.P, d.F, side, side, FitOptions{});
  const Predictor pred(m);
  const Eigen::VectorXd p = d.P.row(0).transpose();
  for (auto _ : state) benchmark::DoNotOptimize(pred.predict(p).f.data());
}
BENCHMARK(BM_PredictOnly)->Arg(20)->Arg(50)->Unit(benchmark::kMicrosecond);

// Per-frame prediction cost per method. The frame cycles through 64 calibration rows so
// the iterative solver does not see the same input every time.
void BM_PredictMethod(benchmark::State& state) {
  static const char* kNames[] = {"002-robust", "001-linear", "lag", "poly"};
  const int side = int(state.range(0)), method = int(state.range(1));
  const Data& d = calibration(side);
  FitOptions o;
  if (method == 1) o.min_correlation = 0.8;
  if (method == 3) o.gate = true;
  const LinearModel m = method == 3 ? fit_poly(d.P, d.F, side, side, o) : fit_linear(d.P, d.F, side, side, o);
  const Predictor pred(m);
  // The live path's compensator: refits q every 150 frames (amortised into the figures).
  AdaptiveLagCompensator lag({.tau_s = 0.2, .q_n2_per_s = Eigen::Vector3d::Constant(2.0), .max_gap_s = 2.0});
  std::vector<Eigen::VectorXd> frames;
  for (int i = 0; i < 64; ++i) frames.push_back(d.P.row(i * 17 % d.P.rows()).transpose());
  std::vector<double> us;
  size_t i = 0;
  double t_s = 0;
  Force3 f;
  Eigen::Vector3d f_var;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    const Prediction p = pred.predict(frames[i++ % frames.size()]);
    if (method == 2) lag.update(t_s += 1.0 / 30, p.f, p.cov.diagonal(), f, f_var);
    benchmark::DoNotOptimize(p.f.data());
    benchmark::DoNotOptimize(f.data());
    us.push_back(std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
  }
  percentiles(state, us);
  state.SetLabel(std::string(kNames[method]) + ", " + std::to_string(side) + "x" + std::to_string(side));
}
BENCHMARK(BM_PredictMethod)
    ->ArgsProduct({{20, 50}, {0, 1, 2, 3}})
    ->Unit(benchmark::kMicrosecond)
    ->Repetitions(3)
    ->ReportAggregatesOnly(false);

// fit_lag_noise: the live refit (300 frames, every 150 frames) and an offline 30 fps
// validation stream (3000 frames). Predictions from a random walk through the lag.
void BM_LagNoiseFit(benchmark::State& state) {
  const int n = int(state.range(0));
  const double h = 1.0 / 30, tau = 0.2, alpha = std::exp(-h / tau);
  std::mt19937 rng(3);
  std::normal_distribution<double> g(0, 1);
  Eigen::MatrixXd Z(n, 3), V = Eigen::MatrixXd::Constant(n, 3, 0.01);
  std::vector<double> t(static_cast<size_t>(n));
  Eigen::Vector3d f = Eigen::Vector3d::Zero(), st = Eigen::Vector3d::Zero();
  for (int i = 0; i < n; ++i) {
    t[size_t(i)] = i * h;
    for (int a = 0; a < 3; ++a) {
      f(a) += std::sqrt(2.0 * h) * g(rng);
      st(a) = alpha * st(a) + (1 - alpha) * f(a);
      Z(i, a) = st(a) + 0.1 * g(rng);
    }
  }
  const LagSettings ls{.tau_s = tau, .q_n2_per_s = Eigen::Vector3d::Ones(), .max_gap_s = 2.0};
  for (auto _ : state) {
    const LagNoise r = fit_lag_noise(t, Z, V, ls);
    benchmark::DoNotOptimize(r.q_n2_per_s.data());
  }
  state.SetLabel(std::to_string(n) + " frames");
}
BENCHMARK(BM_LagNoiseFit)->Arg(300)->Arg(3000)->Unit(benchmark::kMillisecond);

// Reference: the cheapest possible "registration", a plain area resize of the whole frame.
void BM_PlainResize(benchmark::State& state) {
  const int side = int(state.range(0));
  const cv::Mat img = frame640();
  cv::Mat out;
  std::vector<double> us;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    cv::resize(img, out, cv::Size(side, side), 0, 0, cv::INTER_AREA);
    benchmark::DoNotOptimize(out.data);
    us.push_back(std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
  }
  percentiles(state, us);
}
BENCHMARK(BM_PlainResize)->Arg(20)->Arg(50)->Unit(benchmark::kMicrosecond);

}  // namespace

BENCHMARK_MAIN();
