#include "bench/direction/population.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <mutex>
#include <opencv2/imgproc.hpp>
#include <thread>

#include "common/error.h"
#include "estimator/direction/interfinger.h"

namespace nf::direction::study {

namespace {

cv::Mat true_nail(const phantom::Renderer& ren, const phantom::Pose& pose, cv::Size working) {
  const cv::Mat regions = ren.region_map(pose);
  cv::Mat nail = (regions >= uint8_t(phantom::Region::NailMiddle)) & (regions <= uint8_t(phantom::Region::NailOther));
  if (nail.size() != working) cv::resize(nail, nail, working, 0, 0, cv::INTER_NEAREST);
  return nail;
}

cv::Point2d to_working(cv::Point2d p, double scale) { return {(p.x + 0.5) * scale - 0.5, (p.y + 0.5) * scale - 0.5}; }

cv::Point2d apply(const cv::Matx33d& H, cv::Point2d p) {
  const cv::Vec3d q = H * cv::Vec3d(p.x, p.y, 1);
  return {q[0] / q[2], q[1] / q[2]};
}

phantom::Subject degrade(phantom::Subject s, const std::string& family) {
  if (family == "no-free-edge") s.free_edge_width = 0;
  if (family == "faint")
    for (auto* c : {&s.nail_rgb, &s.lunula_rgb, &s.free_edge_rgb})
      for (size_t i = 0; i < 3; ++i) (*c)[i] = s.skin_rgb[i] + 0.15 * ((*c)[i] - s.skin_rgb[i]);
  return s;
}

cv::Mat degrade(cv::Mat img, const std::string& family) {
  if (family == "textureless") cv::GaussianBlur(img, img, cv::Size(0, 0), 5.0 * img.cols / 320.0);
  return img;
}

Recording make_recording(const PopulationOptions& o, int subject, bool test, const RegistrationConfig& config) {
  if (o.family != "phantom" && o.family != "textureless" && o.family != "no-free-edge" && o.family != "faint")
    throw Error("--family '" + o.family + "': expected phantom, textureless, no-free-edge or faint");
  const phantom::SessionOptions so = session_options(o, subject, test);
  const phantom::Session s = phantom::simulate(so);
  const phantom::Renderer ren(degrade(s.subject, o.family), so.size);
  const phantom::Geometry geo = phantom::nominal_geometry(s.subject, so.size);
  Recording rec;
  rec.subject = s.subject.id;
  // The reference: rest frames least force first, a weak one passed over (as atlas build).
  std::vector<size_t> rest;
  for (size_t k = 0; k < s.frames.size(); ++k)
    if (s.frames[k].force.norm() < 0.5) rest.push_back(k);
  std::stable_sort(rest.begin(), rest.end(),
                   [&](size_t a, size_t b) { return s.frames[a].force.norm() < s.frames[b].force.norm(); });
  ChosenReference chosen = choose_reference(
      [&](size_t i) { return degrade(phantom::render_frame(ren, s, rest[i], so), o.family); },
      o.fallbacks ? rest.size() : std::min<size_t>(1, rest.size()), config, o.fallbacks ? 5 : 1);
  rec.rejected_references = int(chosen.rejected.size());
  if (!chosen.registration) {
    rec.failure = chosen.rejected.empty() ? "no frame at rest" : chosen.rejected.front().second;
    return rec;
  }
  rec.reference = int(rest[chosen.index]);
  const phantom::Pose ref_pose = s.frames[size_t(rec.reference)].pose;
  const std::unique_ptr<SubjectRegistration> sr = std::move(chosen.registration);
  rec.nail_source = sr->warp().nail.source;
  if (rec.nail_source == NailSource::edges) rec.nail_prior = prior_of(sr->warp().nail, sr->reference().pose);
  rec.reference_canvas = sr->reference_canvas();
  const cv::Size working = sr->reference().intensity.size();
  const double scale = sr->reference().scale;
  const cv::Mat ref_nail = true_nail(ren, ref_pose, working);
  rec.nail_dice = dice(nail_mask(sr->warp().nail, working), ref_nail);
  cv::Mat ref_nail_f;
  ref_nail.convertTo(ref_nail_f, CV_32F, 1.0 / 255);
  const cv::Mat disk = config.shape.nail_mask();
  auto atlas_dice = [&](const cv::Mat& map) {
    const cv::Mat w = sample(ref_nail_f, map, cv::INTER_LINEAR) > 0.5f;
    return dice(w, disk);
  };
  rec.atlas_dice_after = atlas_dice(sr->warp().map);
  rec.atlas_dice_before = atlas_dice(similarity_map(sr->reference().pose, config.shape));
  rec.folds = sr->warp().folds;

  rec.frames.resize(s.frames.size());
  std::atomic<size_t> next{0};
  auto worker = [&] {
    RegistrationScratch scratch(config.view);
    for (size_t k = next++; k < s.frames.size(); k = next++) {
      Frame& f = rec.frames[k];
      f.label = s.frames[k].label;
      const cv::Mat img = degrade(phantom::render_frame(ren, s, k, so), o.family);
      cv::Mat canvas;
      const FrameRegistration r = sr->register_frame(img, canvas, scratch);
      if (!r.ok) {
        f.failure = r.failure;
        continue;
      }
      f.canvas = canvas;
      f.path = r.intrafinger.path;
      // Alignment error against the phantom's poses, over points spread across the nail.
      const phantom::Pose& pose = s.frames[k].pose;
      double ec = 0, ef = 0;
      int n = 0;
      for (double ox : {-0.5, 0.0, 0.5})
        for (double oy : {-0.8, 0.0, 0.8}) {
          const cv::Point2d nominal = geo.nail_center_px + cv::Point2d(ox, oy) * geo.half_width_px;
          const cv::Point2d pf = to_working(phantom::apply_pose(geo, pose, nominal), scale);
          const cv::Point2d pr = to_working(phantom::apply_pose(geo, ref_pose, nominal), scale);
          const cv::Point2d c = apply(r.intrafinger.coarse, pf) - pr, h = apply(r.intrafinger.H, pf) - pr;
          ec += std::hypot(c.x, c.y), ef += std::hypot(h.x, h.y), ++n;
        }
      f.coarse_err_px = ec / n, f.fine_err_px = ef / n;
      const cv::Mat nail = true_nail(ren, pose, working);
      f.nail_dice_before = dice(nail, ref_nail);
      cv::Mat moved;
      cv::warpPerspective(nail, moved, r.intrafinger.H, working, cv::INTER_NEAREST);
      f.nail_dice_after = dice(moved, ref_nail);
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < o.threads; ++t) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  return rec;
}

}  // namespace

phantom::SessionOptions session_options(const PopulationOptions& o, int subject, bool test) {
  phantom::SessionOptions so;
  so.directions = true;
  so.subject = subject;
  so.subject_seed = o.population_seed;
  so.seed = 100000 * (o.population_seed + 1) + 100 * uint64_t(subject) + (test ? 2 : 1);
  so.recordings = test ? o.test_recordings : o.train_recordings;
  so.frames_per_class = test ? o.test_per_class : o.train_per_class;
  so.size = o.size;
  return so;
}

Population make_population(const PopulationOptions& o, const RegistrationConfig& config_in) {
  RegistrationConfig config = config_in;
  if (!o.fallbacks) config.intrafinger.fallbacks = false, config.nail.prior_fallback = false;
  Population p;
  for (int i = 0; i < o.subjects; ++i) {
    p.train.push_back(make_recording(o, i, false, config));
    p.test.push_back(make_recording(o, i, true, config));
  }
  std::vector<NailPrior> found;
  for (const Recording& r : p.train)
    if (r.nail_source == NailSource::edges) found.push_back(r.nail_prior);
  if (!o.fallbacks || found.empty()) return p;
  config.nail.prior = mean_prior(found);
  for (int i = 0; i < o.subjects; ++i) {
    if (p.train[size_t(i)].nail_source != NailSource::edges) p.train[size_t(i)] = make_recording(o, i, false, config);
    if (p.test[size_t(i)].nail_source != NailSource::edges) p.test[size_t(i)] = make_recording(o, i, true, config);
  }
  return p;
}

}  // namespace nf::direction::study
