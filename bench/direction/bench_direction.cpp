// Direction classification benchmarks (docs/direction.md, docs/performance.md):
//   BM_ClassifyFrame   per-frame classification of a 640×480 (and 320×240) phantom frame by
//                      DirectionClassifier: view, intrafinger registration, warp, features,
//                      PCA-LDA projection, Bayes (+ layer 2); p50/p99 of single calls
//   BM_Stage           the stages alone at 640×480
//   BM_ClassifyFallback the same on defocused frames (texture blurred away, σ 5 px at 320
//                      px), where the corner pairs fail and the intensity (ECC) or contour
//                      fallback registers (issue 18); CPU time per path
//   BM_SetReference    the once-per-user step: nail contour, elastic warp (a new finger)
//   BM_BuildAtlas      training from 1680 registered images at N = 20 and 50
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <ctime>
#include <map>
#include <opencv2/imgproc.hpp>
#include <random>
#include <vector>

#include "estimator/direction/classifier.h"
#include "tools/phantom/phantom.h"

namespace {

using namespace nf;
using namespace nf::direction;

void percentiles(benchmark::State& state, std::vector<double>& us) {
  std::sort(us.begin(), us.end());
  state.counters["p50_us"] = us[us.size() / 2];
  state.counters["p99_us"] = us[std::min(us.size() - 1, us.size() * 99 / 100)];
}

Eigen::Vector3d force_of(int c, std::mt19937_64& g) {
  std::uniform_real_distribution<double> u(2, 3);
  switch (c) {
    case 0:
      return {u(g), 0, u(g)};
    case 1:
      return {-u(g), 0, u(g)};
    case 2:
      return {0, u(g), u(g)};
    case 3:
      return {0, -u(g), u(g)};
    case 4:
      return {0, 0, u(g) + 1.5};
    default:
      return {0, 0, 0.2};
  }
}

// A phantom subject at `size`: reference frame, 60 frames of every class in new poses,
// and an atlas of that many random images (the atlas's content does not change the cost).
struct Fixture {
  cv::Mat reference;
  std::vector<cv::Mat> frames;
  std::shared_ptr<const Atlas> atlas;
};

const Fixture& fixture(cv::Size size, int N) {
  static std::map<std::pair<int, int>, Fixture> cache;
  auto it = cache.find({size.width, N});
  if (it != cache.end()) return it->second;
  Fixture f;
  const phantom::Renderer ren(phantom::make_subject(4), size);
  std::mt19937_64 g(41);
  std::normal_distribution<double> z;
  f.reference = ren.render({0, 0, 0.2}, {}, 0, 1.0, g);
  for (int i = 0; i < 60; ++i) {
    phantom::Pose p;
    p.angle_deg = 5 * z(g), p.dx = 0.03 * z(g), p.dy = 0.02 * z(g);
    f.frames.push_back(ren.render(force_of(i % 6, g), p, 0.1 * i, 1.0, g));
  }
  // Train on real registered frames of this subject so the projection is realistic.
  FeatureSettings fs;
  fs.resolution = N;
  const SubjectRegistration sr(f.reference, RegistrationConfig{});
  RegistrationScratch scratch(sr.config().view);
  std::vector<Eigen::VectorXd> rows;
  std::vector<int> labels;
  for (int rep = 0; rep < 4; ++rep) {
    for (size_t i = 0; i < f.frames.size(); ++i) {
      cv::Mat canvas;
      if (!sr.register_frame(f.frames[i], canvas, scratch).ok) continue;
      Eigen::VectorXd x = features(canvas, sr.reference_canvas(), fs);
      for (Eigen::Index k = 0; k < x.size(); ++k) x[k] += 0.002 * z(g);  // four noisy copies
      rows.push_back(x);
      labels.push_back(int(i % 6));
    }
  }
  Eigen::MatrixXd X(Eigen::Index(rows.size()), rows[0].size());
  for (size_t i = 0; i < rows.size(); ++i) X.row(Eigen::Index(i)) = rows[i].transpose();
  std::vector<std::string> subjects(rows.size(), "P04");
  f.atlas = std::make_shared<const Atlas>(train_atlas(X, labels, subjects, RegistrationConfig{}, fs));
  return cache.emplace(std::make_pair(size.width, N), std::move(f)).first->second;
}

void BM_ClassifyFrame(benchmark::State& state) {
  const cv::Size size(int(state.range(0)), int(state.range(0)) * 3 / 4);
  const Fixture& f = fixture(size, int(state.range(1)));
  DirectionClassifier c(f.atlas);
  c.set_reference(f.reference, "P04");
  std::vector<double> us;
  size_t i = 0, failed = 0;
  for (auto _ : state) {
    const cv::Mat& img = f.frames[i++ % f.frames.size()];
    const auto t0 = std::chrono::steady_clock::now();
    const DirectionResult r = c.classify(img);
    us.push_back(std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
    failed += !r.ok;
    benchmark::DoNotOptimize(r.label);
  }
  percentiles(state, us);
  state.counters["failed"] = double(failed);
  state.SetLabel(std::to_string(size.width) + "x" + std::to_string(size.height) + " RGB -> " +
                 std::to_string(state.range(1)) + "x" + std::to_string(state.range(1)) + ", 6 classes");
}
BENCHMARK(BM_ClassifyFrame)->Args({640, 50})->Args({640, 20})->Args({320, 50})->Unit(benchmark::kMicrosecond);

void BM_ClassifyFallback(benchmark::State& state) {
  const cv::Size size(640, 480);
  const Fixture& f = fixture(size, 50);
  auto blur = [&](const cv::Mat& img) {
    cv::Mat out;
    cv::GaussianBlur(img, out, cv::Size(0, 0), 5.0 * img.cols / 320.0);
    return out;
  };
  static std::vector<cv::Mat> frames;
  static cv::Mat reference;
  if (frames.empty()) {
    reference = blur(f.reference);
    for (const cv::Mat& img : f.frames) frames.push_back(blur(img));
  }
  DirectionClassifier c(f.atlas);
  c.set_reference(reference, "P04");
  std::map<RegistrationPath, std::vector<double>> cpu_us;
  size_t i = 0, failed = 0;
  for (auto _ : state) {
    const cv::Mat& img = frames[i++ % frames.size()];
    const std::clock_t t0 = std::clock();
    const DirectionResult r = c.classify(img);
    cpu_us[r.intrafinger.path].push_back(1e6 * double(std::clock() - t0) / CLOCKS_PER_SEC);
    failed += !r.ok;
    benchmark::DoNotOptimize(r.label);
  }
  for (auto& [path, v] : cpu_us) {
    std::sort(v.begin(), v.end());
    state.counters[std::string(to_string(path)) + "_n"] = double(v.size());
    state.counters[std::string(to_string(path)) + "_cpu_p50_us"] = v[v.size() / 2];
  }
  state.counters["failed"] = double(failed);
  state.SetLabel("640x480 RGB defocused -> 50x50");
}
BENCHMARK(BM_ClassifyFallback)->Unit(benchmark::kMicrosecond);

void BM_Stage(benchmark::State& state) {
  const Fixture& f = fixture({640, 480}, 50);
  const SubjectRegistration sr(f.reference, f.atlas->registration);
  RegistrationScratch scratch(sr.config().view);
  FingerViewer viewer(sr.config().view);
  FingerView view;
  IntrafingerRegistrar intra(sr.reference(), sr.config().intrafinger);
  cv::Mat canvas;
  Eigen::VectorXd x;
  size_t i = 0;
  const int stage = int(state.range(0));
  viewer.prepare(f.frames[0], view);
  for (auto _ : state) {
    const cv::Mat& img = f.frames[i++ % f.frames.size()];
    switch (stage) {
      case 0:
        viewer.prepare(img, view);
        break;  // reduce, background, pose
      case 1:
        benchmark::DoNotOptimize(intra.run(view).ok);
        break;  // corners, pairs, RANSAC
      case 2:
        canvas = sample(view.intensity, compose(sr.warp().map, cv::Matx33d::eye()), cv::INTER_CUBIC);
        break;
      default:
        x = features(sr.reference_canvas(), sr.reference_canvas(), f.atlas->features);
        benchmark::DoNotOptimize(decide(*f.atlas, x).label);
        break;
    }
  }
  static const char* names[] = {"view (reduce, background, pose)", "intrafinger (pairs, RANSAC)",
                                "warp to the atlas canvas", "features + PCA-LDA + Bayes"};
  state.SetLabel(names[std::clamp(stage, 0, 3)]);
}
BENCHMARK(BM_Stage)->DenseRange(0, 3)->Unit(benchmark::kMicrosecond);

void BM_SetReference(benchmark::State& state) {
  const cv::Size size(int(state.range(0)), int(state.range(0)) * 3 / 4);
  const Fixture& f = fixture(size, 50);
  DirectionClassifier c(f.atlas);
  for (auto _ : state) c.set_reference(f.reference);
  state.SetLabel(std::to_string(size.width) + "x" + std::to_string(size.height));
}
BENCHMARK(BM_SetReference)->Arg(640)->Arg(320)->Unit(benchmark::kMillisecond);

void BM_BuildAtlas(benchmark::State& state) {
  const int N = int(state.range(0));
  std::mt19937_64 g(43);
  std::normal_distribution<double> z;
  const Eigen::Index M = 1680, D = Eigen::Index(N) * N;  // 14 subjects × 6 classes × 20 images
  Eigen::MatrixXd X(M, D);
  std::vector<int> labels;
  std::vector<std::string> subjects;
  for (Eigen::Index i = 0; i < M; ++i) {
    for (Eigen::Index k = 0; k < D; ++k) X(i, k) = z(g) + (k % 6 == i % 6 ? 1.0 : 0.0);
    labels.push_back(int(i % 6));
    subjects.push_back("S" + std::to_string(i / 120));
  }
  FeatureSettings fs;
  fs.resolution = N;
  for (auto _ : state) benchmark::DoNotOptimize(train_atlas(X, labels, subjects, RegistrationConfig{}, fs).lda.pcs);
  state.SetLabel("1680 images (x2 mirrored), " + std::to_string(N) + "x" + std::to_string(N));
}
BENCHMARK(BM_BuildAtlas)->Arg(20)->Arg(50)->Unit(benchmark::kMillisecond)->Iterations(1);

}  // namespace

BENCHMARK_MAIN();
