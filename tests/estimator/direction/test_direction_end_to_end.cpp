// End to end on a small phantom population: direction-mode recordings (000 §II: six
// classes, the finger lifted and put down between recordings), each registered against its
// own zero-force reference, atlases built without the test subject (leave one subject out),
// and the held-out subject classified frame by frame through the live classifier.
#include <gtest/gtest.h>

#include <atomic>
#include <memory>
#include <thread>

#include "estimator/direction/classifier.h"
#include "estimator/direction/evaluation.h"
#include "tests/estimator/direction/phantom_frames.h"

namespace nf::direction {
namespace {

constexpr int kSubjects = 8;
constexpr uint64_t kPopulation = 7;  // not the populations docs/direction.md tuned or reports on

struct Recording {
  std::string subject;
  cv::Mat reference_frame, reference_canvas;
  std::vector<cv::Mat> frames, canvases;
  std::vector<int> labels;
  size_t total = 0;  // frames recorded (registered or not)
};

Recording record(int subject, bool test, std::unique_ptr<phantom::Renderer>& ren) {
  phantom::SessionOptions o;
  o.directions = true;
  o.subject = subject;
  o.subject_seed = kPopulation;
  o.seed = 9000 + 10 * uint64_t(subject) + (test ? 2 : 1);
  o.recordings = test ? 5 : 4;
  o.frames_per_class = test ? 1 : 2;
  const phantom::Session s = phantom::simulate(o);
  if (!ren) ren = std::make_unique<phantom::Renderer>(s.subject, o.size);  // one per subject
  Recording r;
  r.subject = s.subject.id;
  size_t ref = 0;
  for (size_t k = 0; k < s.frames.size(); ++k)
    if (s.frames[k].force.norm() < s.frames[ref].force.norm()) ref = k;
  r.reference_frame = phantom::render_frame(*ren, s, ref, o);
  const SubjectRegistration sr(r.reference_frame, RegistrationConfig{});
  r.reference_canvas = sr.reference_canvas();
  r.total = s.frames.size();
  // Two threads; every frame's result is independent of the others (deterministic).
  std::vector<cv::Mat> img(s.frames.size()), canvas(s.frames.size());
  std::atomic<size_t> next{0};
  auto work = [&] {
    RegistrationScratch scratch(sr.config().view);
    for (size_t k = next++; k < s.frames.size(); k = next++) {
      img[k] = phantom::render_frame(*ren, s, k, o);
      if (!sr.register_frame(img[k], canvas[k], scratch).ok) canvas[k].release();
    }
  };
  std::thread helper(work);
  work();
  helper.join();
  for (size_t k = 0; k < s.frames.size(); ++k) {
    if (canvas[k].empty()) continue;
    r.frames.push_back(img[k]);
    r.canvases.push_back(canvas[k]);
    r.labels.push_back(s.frames[k].label);
  }
  return r;
}

class DirectionEndToEnd : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    for (int i = 0; i < kSubjects; ++i) {
      std::unique_ptr<phantom::Renderer> ren;
      train_.push_back(record(i, false, ren));
      test_.push_back(record(i, true, ren));
    }
  }
  static void TearDownTestSuite() { train_.clear(), test_.clear(); }

  static Atlas atlas_without(int held, const FeatureSettings& fs) {
    std::vector<Eigen::VectorXd> rows;
    std::vector<int> labels;
    std::vector<std::string> subjects;
    for (int i = 0; i < kSubjects; ++i) {
      if (i == held) continue;
      const Recording& r = train_[size_t(i)];
      for (size_t k = 0; k < r.canvases.size(); ++k) {
        rows.push_back(features(r.canvases[k], r.reference_canvas, fs));
        labels.push_back(r.labels[k]);
        subjects.push_back(r.subject);
      }
    }
    Eigen::MatrixXd X(Eigen::Index(rows.size()), rows.front().size());
    for (size_t i = 0; i < rows.size(); ++i) X.row(Eigen::Index(i)) = rows[i].transpose();
    return train_atlas(X, labels, subjects, RegistrationConfig{}, fs);
  }

  static std::vector<Recording> train_, test_;
};
std::vector<Recording> DirectionEndToEnd::train_, DirectionEndToEnd::test_;

// One test (the population is rendered and registered once per process).
TEST_F(DirectionEndToEnd, LeaveOneSubjectOutAndLiveClassification) {
  {
    SCOPED_TRACE("leave one subject out");
    // Seven subjects in each atlas (the goal's 15 does better: docs/direction.md); the
    // floor is far above chance (1/6) and below what the method reaches (90 %), so it
    // fails when a stage breaks, not when a figure moves.
    for (const auto* set : {&train_, &test_}) {
      for (const Recording& r : *set) {
        EXPECT_EQ(r.total, set == &train_ ? 48u : 30u);
        EXPECT_GE(double(r.canvases.size()), 0.95 * double(r.total)) << r.subject << " frames not registered";
      }
    }
    FeatureSettings fs;
    fs.resolution = 20;
    Evaluation ev;
    for (int held = 0; held < kSubjects; ++held) {
      const Atlas a = atlas_without(held, fs);
      const Recording& r = test_[size_t(held)];
      for (size_t k = 0; k < r.canvases.size(); ++k)
        ev.add(r.subject, r.labels[k], decide(a, features(r.canvases[k], r.reference_canvas, fs)));
    }
    const Scores& s = ev.overall();
    EXPECT_GE(s.all.n, int64_t(0.95 * kSubjects * 30));
    EXPECT_GE(s.all.rate(), 0.80) << ev.tables("leave one subject out");
    EXPECT_GE(s.press.rate(), 0.97);
    EXPECT_GE(s.per_class[kZero].rate(), 0.95);
  }
  {
    // The live classifier on the held-out subject's camera frames, one at a time, agrees
    // with the offline path.
    SCOPED_TRACE("live classifier");
    FeatureSettings fs;
    fs.resolution = 20;
    const int held = 3;
    auto atlas = std::make_shared<const Atlas>(atlas_without(held, fs));
    DirectionClassifier live(atlas);
    EXPECT_FALSE(live.classify(test_[held].frames[0]).ok);  // no reference yet
    live.set_reference(test_[held].reference_frame, test_[held].subject, Layer2::own_or_common);
    const Recording& r = test_[size_t(held)];
    int correct = 0;
    for (size_t k = 0; k < r.frames.size(); ++k) {
      const DirectionResult res = live.classify(r.frames[k]);
      ASSERT_TRUE(res.ok) << res.failure;
      double sum = 0;
      for (double p : res.probabilities) sum += p;
      EXPECT_NEAR(sum, 1.0, 1e-9);
      EXPECT_EQ(res.label,
                int(std::max_element(res.probabilities.begin(), res.probabilities.end()) - res.probabilities.begin()));
      // The same frame through the offline path (features of the stored canvas).
      const Decision d = decide(*atlas, features(r.canvases[k], r.reference_canvas, fs), atlas->layer_for(r.subject));
      EXPECT_EQ(res.label, d.label);
      correct += res.label == r.labels[k];
    }
    EXPECT_GE(correct, int(0.75 * double(r.frames.size())));
    const DirectionResult bad = live.classify(cv::Mat(240, 320, CV_8UC3, cv::Scalar(10, 10, 10)));
    EXPECT_FALSE(bad.ok);
    EXPECT_FALSE(bad.failure.empty());
  }
}

}  // namespace
}  // namespace nf::direction
