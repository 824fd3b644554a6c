// Issue 18: registration that degrades gracefully. One small seeded case per fallback,
// each on a finger the phantom's defaults do not give (made here by changing a subject's
// fields or post-processing its images), each checked to fail with the fallback off:
//  - a textureless finger (texture blurred away): few corner pairs -> intensity / contour;
//  - a finger without a free edge;
//  - a faint nail boundary at rest (nail–skin contrast scaled down): edges -> shape prior;
//  - a weak reference frame is passed over for the next frame at rest.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>

#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "estimator/direction/atlas_file.h"
#include "estimator/direction/classifier.h"
#include "estimator/direction/interfinger.h"
#include "estimator/direction/subject.h"
#include "tests/estimator/direction/phantom_frames.h"

namespace nf::direction {
namespace {

using testing::class_force;
using testing::random_pose;
using testing::render;
using testing::true_nail;

const cv::Size kSize(320, 240);


// Defocus: the skin's and nail's texture (a few DN over 1–3 px) blurred away.
cv::Mat textureless(const cv::Mat& img) {
  cv::Mat out;
  cv::GaussianBlur(img, out, cv::Size(0, 0), 5.0);
  return out;
}

// The nail's colours pulled toward the skin's: contrast × k.
phantom::Subject faint(phantom::Subject s, double k) {
  for (auto* c : {&s.nail_rgb, &s.lunula_rgb, &s.free_edge_rgb})
    for (int i = 0; i < 3; ++i) (*c)[size_t(i)] = s.skin_rgb[size_t(i)] + k * ((*c)[size_t(i)] - s.skin_rgb[size_t(i)]);
  return s;
}

phantom::Subject no_free_edge(phantom::Subject s) {
  s.free_edge_width = 0;
  return s;
}

FingerView view_of(const cv::Mat& img) {
  FingerViewer viewer;
  FingerView v;
  viewer.prepare(img, v, true);
  return v;
}

// Registers 12 frames of every class in new poses against a reference; returns how many
// registered, and the mean Dice of the true nails (frame moved by H, vs the reference's).
struct Registered {
  int ok = 0, off_corners = 0;
  double dice = 0;
};
Registered register_frames(const phantom::Renderer& ren, bool blur, const RegistrationConfig& rc, uint64_t seed) {
  std::mt19937_64 g(seed);
  const phantom::Pose ref_pose = random_pose(g);
  cv::Mat ref = render(ren, {0, 0, 0.2}, ref_pose, seed + 1);
  if (blur) ref = textureless(ref);
  const SubjectRegistration sr(ref, rc);
  const cv::Mat ref_nail = true_nail(ren, ref_pose);
  RegistrationScratch scratch(rc.view);
  Registered out;
  for (int k = 0; k < 12; ++k) {
    const phantom::Pose pose = random_pose(g, 1.5);
    cv::Mat f = render(ren, class_force(k % 6, g), pose, seed + 10 + uint64_t(k));
    if (blur) f = textureless(f);
    cv::Mat canvas;
    const FrameRegistration r = sr.register_frame(f, canvas, scratch);
    if (!r.ok) continue;
    ++out.ok;
    out.off_corners += r.intrafinger.path != RegistrationPath::corners;
    cv::Mat moved;
    cv::warpPerspective(true_nail(ren, pose), moved, r.intrafinger.H, kSize, cv::INTER_NEAREST);
    out.dice += dice(moved, ref_nail) / 12;
  }
  return out;
}

// A view whose colour planes carry no nail (red = green): only the prior can place it.
FingerView faint_view(FingerView v) {
  v.red = v.green.clone();
  return v;
}

TEST(DirectionFallbacks, TexturelessFingerRegistersByIntensityOrContour) {
  // Defocused so the corners' texture is gone: the corner pairs fail on many frames.
  // With the fallbacks every frame registers, and the nails still overlap.
  const phantom::Renderer ren(no_free_edge(phantom::make_subject(0)), kSize);
  RegistrationConfig off;
  off.intrafinger.fallbacks = false;
  const Registered without = register_frames(ren, true, off, 31);
  EXPECT_LE(without.ok, 9) << "the corners alone should fail on a textureless finger";
  const Registered with = register_frames(ren, true, RegistrationConfig{}, 31);
  EXPECT_EQ(with.ok, 12);
  EXPECT_GE(with.off_corners, 12 - without.ok);
  EXPECT_GT(with.dice, 0.97);
  // The textured finger still takes the corners.
  const Registered sharp = register_frames(ren, false, RegistrationConfig{}, 31);
  EXPECT_EQ(sharp.ok, 12);
  EXPECT_EQ(sharp.off_corners, 0);
}

// The nail of one rendered reference, with and without the fallbacks, and its Dice.
struct Nails {
  NailContour strict, fallback;
  double dice = 0;
};
Nails nails(const phantom::Subject& s, double blur_sigma, uint64_t seed, const NailSettings& ns = {}) {
  std::mt19937_64 g(seed);
  const phantom::Renderer ren(s, kSize);
  const phantom::Pose pose = random_pose(g);
  cv::Mat img = render(ren, {0, 0, 0.2}, pose, seed + 1);
  if (blur_sigma > 0) cv::GaussianBlur(img, img, cv::Size(0, 0), blur_sigma);
  const FingerView v = view_of(img);
  EXPECT_TRUE(v.ok) << v.failure;
  Nails n;
  NailSettings strict = ns;
  strict.prior_fallback = false;
  n.strict = find_nail(v, strict);
  n.fallback = find_nail(v, ns);
  if (n.fallback.ok) n.dice = dice(nail_mask(n.fallback, kSize), true_nail(ren, pose));
  return n;
}

TEST(DirectionFallbacks, FingerWithoutFreeEdge) {
  // No white free edge, a nail half as distinct from the skin, slight defocus: the
  // edges do not close a nail; guided by the shape prior they do.
  for (int subject : {0, 3}) {
    phantom::Subject s = no_free_edge(faint(phantom::make_subject(subject), 0.4));
    const Nails n = nails(s, 3.0, 40 + uint64_t(subject));
    EXPECT_FALSE(n.strict.ok) << "subject " << subject;
    ASSERT_TRUE(n.fallback.ok) << n.fallback.failure;
    EXPECT_EQ(n.fallback.source, NailSource::guided);
    EXPECT_FALSE(n.fallback.edges_failure.empty());
    EXPECT_GT(n.dice, 0.9) << "subject " << subject;
  }
}

TEST(DirectionFallbacks, FaintRestBoundary) {
  // The nail's colours 12 % as far from the skin's as the phantom's: Canny on the
  // chromaticity finds too few edges; the guided detector finds the nail.
  for (int subject : {0, 7}) {
    const Nails n = nails(faint(phantom::make_subject(subject), 0.12), 0, 50 + uint64_t(subject));
    EXPECT_FALSE(n.strict.ok) << "subject " << subject;
    EXPECT_NE(n.strict.failure.find("rays found an edge"), std::string::npos) << n.strict.failure;
    ASSERT_TRUE(n.fallback.ok) << n.fallback.failure;
    EXPECT_EQ(n.fallback.source, NailSource::guided);
    EXPECT_GT(n.dice, 0.95) << "subject " << subject;
  }
  // Too few edges even for the guided detector: the prior shape alone, said so, and
  // still on the nail (the built-in prior is not the phantom's nail).
  NailSettings ns;
  ns.min_guided_share = 0.999;
  const Nails p = nails(faint(phantom::make_subject(0), 0.12), 0, 50, ns);
  ASSERT_TRUE(p.fallback.ok) << p.fallback.failure;
  EXPECT_EQ(p.fallback.source, NailSource::prior);
  EXPECT_GT(p.dice, 0.7);
}

TEST(DirectionFallbacks, MeanPriorOfFoundNailsReproducesThem) {
  // The atlas's prior is the mean outline of the nails found: on one finger it is that
  // finger's nail again.
  std::mt19937_64 g(60);
  const phantom::Renderer ren(phantom::make_subject(2), kSize);
  const phantom::Pose pose = random_pose(g);
  const FingerView v = view_of(render(ren, {0, 0, 0.2}, pose, 61));
  const NailContour c = find_nail(v);
  ASSERT_TRUE(c.ok && c.source == NailSource::edges) << c.failure;
  NailSettings ns;
  ns.prior = mean_prior({prior_of(c, v.pose), prior_of(c, v.pose)});
  ns.min_guided_share = 0.999;  // the prior alone
  const NailContour p = find_nail(faint_view(v), ns);
  ASSERT_TRUE(p.ok) << p.failure;
  EXPECT_EQ(p.source, NailSource::prior);
  EXPECT_GT(dice(nail_mask(p, kSize), nail_mask(c, kSize)), 0.95);
}

TEST(DirectionFallbacks, WeakReferenceGivesWayToTheNextRestFrame) {
  // Candidate 0 (least force) is defocused with a faint nail: its edges fail. Candidate
  // 1, a sharp frame at rest, is taken; with one try only, candidate 0 would be (via the
  // prior).
  std::mt19937_64 g(70);
  const phantom::Renderer weak(faint(phantom::make_subject(0), 0.12), kSize);
  const phantom::Renderer good(phantom::make_subject(0), kSize);
  const std::vector<cv::Mat> frames = {render(weak, {0, 0, 0.1}, random_pose(g), 71),
                                       render(good, {0, 0, 0.2}, random_pose(g), 72)};
  const auto read = [&](size_t i) { return frames[i]; };
  const ChosenReference c = choose_reference(read, 2, RegistrationConfig{});
  ASSERT_TRUE(c.registration);
  EXPECT_EQ(c.index, 1u);
  ASSERT_EQ(c.rejected.size(), 1u);
  EXPECT_NE(c.rejected[0].second.find("nail boundary"), std::string::npos) << c.rejected[0].second;
  EXPECT_EQ(c.registration->warp().nail.source, NailSource::edges);
  const ChosenReference one = choose_reference(read, 2, RegistrationConfig{}, 1);
  ASSERT_TRUE(one.registration);
  EXPECT_EQ(one.index, 0u);
  EXPECT_EQ(one.registration->warp().nail.source, NailSource::guided);
  // No finger at all: none usable, each candidate's reason kept.
  const std::vector<cv::Mat> dark(2, cv::Mat(kSize, CV_8UC3, cv::Scalar(12, 12, 12)));
  const ChosenReference none = choose_reference([&](size_t i) { return dark[i]; }, 2, RegistrationConfig{});
  EXPECT_FALSE(none.registration);
  EXPECT_EQ(none.rejected.size(), 2u);
}

TEST(DirectionFallbacks, LiveReferenceOnAFaintFingerThroughTheAtlasFile) {
  // The daemon's path: an atlas file (its nail prior and fallback settings written and read
  // back), a classifier, set_reference on a faint finger at rest (atlas_reference), then
  // frames. Random training vectors: the classes do not matter here, the registration does.
  std::mt19937_64 g(80);
  std::normal_distribution<double> z;
  FeatureSettings fs;
  fs.resolution = 8;
  Eigen::MatrixXd X(60, 64);
  std::vector<int> labels;
  for (Eigen::Index i = 0; i < X.rows(); ++i) {
    for (Eigen::Index k = 0; k < X.cols(); ++k) X(i, k) = z(g) + (k % 6 == i % 6 ? 1.0 : 0.0);
    labels.push_back(int(i % 6));
  }
  RegistrationConfig rc;
  rc.nail.prior = NailPrior::builtin(24);
  rc.nail.prior.centre_d = -0.6;
  Atlas a = train_atlas(X, labels, std::vector<std::string>(60, "S"), rc, fs);
  const std::filesystem::path file =
      std::filesystem::temp_directory_path() / ("nf-fallback-atlas-" + std::to_string(getpid()) + ".h5");
  write_atlas(a, file);
  const Atlas back = read_atlas(file);
  std::filesystem::remove(file);
  EXPECT_EQ(back.registration.nail.prior, rc.nail.prior);
  EXPECT_TRUE(back.registration.nail.prior_fallback);
  EXPECT_TRUE(back.registration.intrafinger.fallbacks);

  const phantom::Renderer ren(faint(phantom::make_subject(7), 0.12), kSize);
  const cv::Mat rest = render(ren, {0, 0, 0.2}, random_pose(g), 81);
  DirectionClassifier live(std::make_shared<const Atlas>(back));
  live.set_reference(rest);  // throws without the nail fallback
  ASSERT_TRUE(live.has_reference());
  EXPECT_NE(live.subject()->warp().nail.source, NailSource::edges);
  const DirectionResult r = live.classify(textureless(render(ren, {0, 0, 4}, random_pose(g), 82)));
  EXPECT_TRUE(r.ok) << r.failure;
  EXPECT_NE(r.intrafinger.path, RegistrationPath::none);

  Atlas strict = back;
  strict.registration.nail.prior_fallback = false;
  DirectionClassifier old(std::make_shared<const Atlas>(strict));
  EXPECT_THROW(old.set_reference(rest), Error);
}

}  // namespace
}  // namespace nf::direction
