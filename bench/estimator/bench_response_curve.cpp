// Per-pixel transducing-range detection (estimator/response_curve.h) on one 1000-sample
// pixel with a noisy sigmoid response (001 eq. 3) over a 0–10 N sweep:
//   BM_DetectOneOff  detect_saturation(curve, ...): everything per call (LWLS builds its
//                    101×1000 weight matrices each time)
//   BM_DetectShared  SaturationDetector::detect, the per-pixel cost inside fit_linear,
//                    where the forces (and so the LWLS weights) are shared by every pixel
//   BM_FitSigmoid    the Levenberg–Marquardt fit alone
// Curves: 0 poly4 (002), 1 sigmoid, 2 lwls.
#include <benchmark/benchmark.h>

#include <cmath>
#include <random>
#include <vector>

#include "estimator/response_curve.h"

namespace {

using namespace nf;

struct Pixel {
  std::vector<double> f, p;
};
const Pixel& pixel() {
  static const Pixel px = [] {
    Pixel s;
    std::mt19937_64 rng(1234);
    std::uniform_real_distribution<double> u(0, 10);
    std::normal_distribution<double> n(0, 0.01);
    for (int i = 0; i < 1000; ++i) {
      const double f = u(rng);
      s.f.push_back(f);
      s.p.push_back(0.72 - 0.35 / (1 + std::exp(1.6 * (f - 4.2))) + n(rng));
    }
    return s;
  }();
  return px;
}

ResponseCurve curve_of(int64_t i) {
  return i == 0 ? ResponseCurve::poly4 : i == 1 ? ResponseCurve::sigmoid : ResponseCurve::lwls;
}

void BM_DetectOneOff(benchmark::State& state) {
  const Pixel& px = pixel();
  const ResponseCurve c = curve_of(state.range(0));
  for (auto _ : state) {
    SaturationRange r = detect_saturation(c, px.f, px.p, 0.2);
    benchmark::DoNotOptimize(r);
  }
  state.SetLabel(std::string(to_string(c)) + ", 1000 samples");
}
BENCHMARK(BM_DetectOneOff)->Arg(0)->Arg(1)->Arg(2)->Unit(benchmark::kMicrosecond);

void BM_DetectShared(benchmark::State& state) {
  const Pixel& px = pixel();
  const ResponseCurve c = curve_of(state.range(0));
  const SaturationDetector det(c, px.f, 0.2);
  for (auto _ : state) {
    SaturationRange r = det.detect(px.p);
    benchmark::DoNotOptimize(r);
  }
  state.SetLabel(std::string(to_string(c)) + ", 1000 samples, shared forces");
}
BENCHMARK(BM_DetectShared)->Arg(0)->Arg(1)->Arg(2)->Unit(benchmark::kMicrosecond);

void BM_FitSigmoid(benchmark::State& state) {
  const Pixel& px = pixel();
  int iterations = 0;
  for (auto _ : state) {
    SigmoidFit s = fit_sigmoid(px.f, px.p);
    iterations = s.iterations;
    benchmark::DoNotOptimize(s);
  }
  state.counters["lm_iterations"] = iterations;
}
BENCHMARK(BM_FitSigmoid)->Unit(benchmark::kMicrosecond);

}  // namespace

BENCHMARK_MAIN();
