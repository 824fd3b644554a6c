// Registration on phantom images, scored against the phantom's truth: the nail contour,
// the elastic warp onto the atlas disk (overlap before and after), and the intrafinger
// alignment of frames put down in other poses and pressed in other directions.
#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

#include "estimator/direction/interfinger.h"
#include "estimator/direction/subject.h"
#include "common/error.h"
#include "tests/estimator/direction/phantom_frames.h"

namespace nf::direction {
namespace {

using testing::class_force;
using testing::random_pose;
using testing::render;
using testing::true_nail;

const cv::Size kSize(320, 240);


TEST(NailContour, MatchesThePhantomsNail) {
  std::mt19937_64 g(21);
  for (int subject : {0, 5, 11}) {
    const phantom::Renderer ren(phantom::make_subject(subject), kSize);
    const phantom::Pose pose = random_pose(g);
    FingerViewer viewer;
    FingerView v;
    viewer.prepare(render(ren, {0, 0, 0.2}, pose, 100 + subject), v, true);
    ASSERT_TRUE(v.ok) << v.failure;
    const NailContour c = find_nail(v);
    ASSERT_TRUE(c.ok) << c.failure;
    const double d = dice(nail_mask(c, kSize), true_nail(ren, pose));
    EXPECT_GT(d, 0.95) << "subject " << subject;
    EXPECT_LT(c.rms_px, 1.5);
  }
}

TEST(InterfingerRegistration, ElasticWarpPutsTheNailOnTheAtlasDisk) {
  // The true nail of each subject, warped to the atlas, against the atlas's disk: the
  // elastic warp must beat the scaled rigid-body (similarity) baseline clearly.
  std::mt19937_64 g(22);
  const AtlasShape shape;
  const cv::Mat disk = shape.nail_mask();
  for (int subject : {1, 6, 13}) {
    const phantom::Renderer ren(phantom::make_subject(subject), kSize);
    const phantom::Pose pose = random_pose(g);
    const SubjectRegistration sr(render(ren, {0, 0, 0.2}, pose, 200 + subject), RegistrationConfig{});
    cv::Mat nail;
    true_nail(ren, pose).convertTo(nail, CV_32F, 1.0 / 255);
    const double after = dice(sample(nail, sr.warp().map, cv::INTER_LINEAR) > 0.5f, disk);
    const double before = dice(sample(nail, similarity_map(sr.reference().pose, shape), cv::INTER_LINEAR) > 0.5f, disk);
    EXPECT_GT(after, 0.97) << "subject " << subject;
    EXPECT_GT(after, before + 0.05) << "subject " << subject << ": before " << before;
    EXPECT_EQ(sr.warp().folds, 0);
    // The disk's rim maps onto the fitted nail contour (map interpolated just inside the
    // rim, where it is the nail's: outside, the skin ring is stretched ~3×).
    const cv::Point2d c = shape.centre();
    const std::vector<cv::Point2d> contour = sr.warp().nail.curve.sample(720);
    double worst = 0;
    for (int k = 0; k < 36; ++k) {
      const double th = 2 * CV_PI * k / 36;
      const cv::Point2d a = c + (shape.nail_radius - 1) * cv::Point2d(std::cos(th), -std::sin(th));
      const cv::Mat one =
          (cv::Mat_<cv::Vec2f>(1, 1) << cv::Vec2f(float(a.x * shape.scale - 0.5), float(a.y * shape.scale - 0.5)));
      cv::Mat at;
      cv::remap(sr.warp().map, at, one, cv::noArray(), cv::INTER_LINEAR);
      const cv::Point2d q(at.at<cv::Vec2f>(0)[0], at.at<cv::Vec2f>(0)[1]);
      double best = 1e9;
      for (const cv::Point2d& b : contour) best = std::min(best, cv::norm(b - q));
      worst = std::max(worst, best);
    }
    EXPECT_LT(worst, 1.5) << "subject " << subject;
  }
}

TEST(IntrafingerRegistration, AlignsFramesInOtherPosesAndDirections) {
  // A reference at rest and frames of every class in new poses: after registration the
  // true nails overlap (Dice) far better than before, and the true mapping between the
  // poses is recovered to within a pixel over the nail.
  const phantom::Subject subj = phantom::make_subject(4);
  const phantom::Renderer ren(subj, kSize);
  const phantom::Geometry geo = phantom::nominal_geometry(subj, kSize);
  std::mt19937_64 g(23);
  const phantom::Pose ref_pose = random_pose(g);
  const SubjectRegistration sr(render(ren, {0, 0, 0.2}, ref_pose, 300), RegistrationConfig{});
  const cv::Mat ref_nail = true_nail(ren, ref_pose);
  RegistrationScratch scratch(sr.config().view);
  double before = 0, after = 0, err = 0;
  int n = 0, points = 0;
  for (int c = 0; c < 6; ++c) {
    for (int rep = 0; rep < 2; ++rep) {
      const phantom::Pose pose = random_pose(g, 1.5);
      cv::Mat canvas;
      const FrameRegistration r =
          sr.register_frame(render(ren, class_force(c, g), pose, 400 + 10 * c + rep), canvas, scratch);
      ASSERT_TRUE(r.ok) << r.failure;
      EXPECT_EQ(canvas.size(), sr.config().shape.canvas());
      const cv::Mat nail = true_nail(ren, pose);
      cv::Mat moved;
      cv::warpPerspective(nail, moved, r.intrafinger.H, kSize, cv::INTER_NEAREST);
      before += dice(nail, ref_nail), after += dice(moved, ref_nail), ++n;
      for (double ox : {-0.4, 0.0, 0.4})
        for (double oy : {-0.7, 0.0, 0.7}) {
          const cv::Point2d q = geo.nail_center_px + cv::Point2d(ox, oy) * geo.half_width_px;
          const cv::Point2d pf = phantom::apply_pose(geo, pose, q), pr = phantom::apply_pose(geo, ref_pose, q);
          const cv::Vec3d h = r.intrafinger.H * cv::Vec3d(pf.x, pf.y, 1);
          err += cv::norm(cv::Point2d(h[0] / h[2], h[1] / h[2]) - pr), ++points;
        }
    }
  }
  EXPECT_GT(after / n, 0.98);
  EXPECT_GT(after / n, before / n + 0.1) << "before " << before / n;
  EXPECT_LT(err / points, 0.8);
}

TEST(IntrafingerRegistration, ReportsFramesItCannotRegister) {
  const phantom::Renderer ren(phantom::make_subject(2), kSize);
  const SubjectRegistration sr(render(ren, {0, 0, 0.2}, {}, 500), RegistrationConfig{});
  RegistrationScratch scratch(sr.config().view);
  cv::Mat canvas;
  FrameRegistration r = sr.register_frame(cv::Mat(kSize, CV_8UC3, cv::Scalar(15, 15, 15)), canvas, scratch);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.failure.find("no finger"), std::string::npos) << r.failure;
  r = sr.register_frame(cv::Mat(120, 160, CV_8UC3, cv::Scalar(15, 15, 15)), canvas, scratch);
  EXPECT_FALSE(r.ok);
  EXPECT_THROW(SubjectRegistration(cv::Mat(kSize, CV_8UC3, cv::Scalar(0, 0, 0)), RegistrationConfig{}), Error);
}

}  // namespace
}  // namespace nf::direction
