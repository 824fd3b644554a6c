// direction_study: the figures of docs/direction.md on a phantom population.
//
// For every subject a training recording (default 4 recordings × 5 images per class) and a
// test recording (17 × 1: a new pose for every image) are rendered and registered. Then:
//   - registration quality against the phantom's truth (nail contour, intrafinger
//     alignment, overlap of the warped nail with the atlas disk before/after the warp);
//   - leave-subjects-out accuracy: the atlas is built from the other subjects' training
//     recordings and classifies the held-out subject's test recording (no individual
//     training at all);
//   - same-subject accuracy (000 Tables I–IV): the atlas from every training recording,
//     the test recordings classified by layer 1 and by the hierarchical classifier;
//   - variants (feature mode, gain, PC selection, covariance shrinkage) by subject folds;
//   - the resolution sweep (000 Fig. 22) as a PNG.
//
//   direction_study [--subjects 15] [--population 0] [--size 320x240] [--threads 2]
//                   [--folds 5] [--intrafinger similarity|homography] [--out DIR]
//                   [--no-variants] [--no-sweep] [--sweep-resolutions 2,3,...,50]
#include <CLI/CLI.hpp>
#include <array>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "bench/direction/population.h"
#include "daemon/offline/plot.h"
#include "estimator/direction/atlas.h"
#include "estimator/direction/evaluation.h"
#include "estimator/direction/features.h"

namespace {

using namespace nf::direction;
using study::Population;
using study::Recording;

struct Data {
  Eigen::MatrixXd X;
  std::vector<int> labels;
  std::vector<std::string> subjects;
  std::vector<int> owner;  // index of the recording (subject) of each row
};

Data vectors(const std::vector<Recording>& recs, const FeatureSettings& fs) {
  Data d;
  std::vector<Eigen::VectorXd> rows;
  for (size_t r = 0; r < recs.size(); ++r) {
    for (const auto& f : recs[r].frames) {
      if (f.canvas.empty()) continue;
      rows.push_back(features(f.canvas, recs[r].reference_canvas, fs));
      d.labels.push_back(f.label);
      d.subjects.push_back(recs[r].subject);
      d.owner.push_back(int(r));
    }
  }
  d.X.resize(Eigen::Index(rows.size()), rows.empty() ? 0 : rows[0].size());
  for (size_t i = 0; i < rows.size(); ++i) d.X.row(Eigen::Index(i)) = rows[i].transpose();
  return d;
}

Data subset(const Data& d, const std::vector<bool>& keep_owner) {
  Data o;
  std::vector<Eigen::Index> idx;
  for (size_t i = 0; i < d.labels.size(); ++i)
    if (keep_owner[size_t(d.owner[i])]) idx.push_back(Eigen::Index(i));
  o.X.resize(Eigen::Index(idx.size()), d.X.cols());
  for (size_t j = 0; j < idx.size(); ++j) {
    o.X.row(Eigen::Index(j)) = d.X.row(idx[j]);
    o.labels.push_back(d.labels[size_t(idx[j])]);
    o.subjects.push_back(d.subjects[size_t(idx[j])]);
    o.owner.push_back(d.owner[size_t(idx[j])]);
  }
  return o;
}

// Subject folds: subject s is held out in fold s % folds (folds >= subjects: leave one out).
Evaluation cross_subject(const Data& train, const Data& test, int subjects, int folds, const RegistrationConfig& rc,
                         const FeatureSettings& fs, const TrainSettings& ts, bool common_layer = false) {
  Evaluation ev;
  folds = std::min(folds, subjects);
  for (int k = 0; k < folds; ++k) {
    std::vector<bool> in_atlas(static_cast<size_t>(subjects)), held(static_cast<size_t>(subjects));
    for (int s = 0; s < subjects; ++s) in_atlas[size_t(s)] = s % folds != k, held[size_t(s)] = s % folds == k;
    const Data tr = subset(train, in_atlas), te = subset(test, held);
    TrainSettings t = ts;
    t.hierarchical = common_layer;  // the held-out subject has no layer of its own
    const Atlas a = train_atlas(tr.X, tr.labels, tr.subjects, rc, fs, t);
    for (Eigen::Index i = 0; i < te.X.rows(); ++i) {
      const std::string& sid = te.subjects[size_t(i)];
      ev.add(sid, te.labels[size_t(i)], decide(a, te.X.row(i).transpose(), common_layer ? a.layer_for(sid) : nullptr));
    }
  }
  return ev;
}

std::pair<Evaluation, Evaluation> same_subject(const Data& train, const Data& test, const RegistrationConfig& rc,
                                               const FeatureSettings& fs, const TrainSettings& ts) {
  const Atlas a = train_atlas(train.X, train.labels, train.subjects, rc, fs, ts);
  Evaluation common, hier;
  for (Eigen::Index i = 0; i < test.X.rows(); ++i) {
    const std::string& sid = test.subjects[size_t(i)];
    common.add(sid, test.labels[size_t(i)], decide(a, test.X.row(i).transpose()));
    hier.add(sid, test.labels[size_t(i)], decide(a, test.X.row(i).transpose(), a.subject_layer(sid)));
  }
  return {common, hier};
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

std::string pct(double v) {
  char b[16];
  std::snprintf(b, sizeof b, "%.1f%%", 100 * v);
  return b;
}

struct Stats {
  double mean = 0, min = 0, max = 0, median = 0, p95 = 0;
};
Stats stats(std::vector<double> v) {
  Stats s;
  if (v.empty()) return s;
  std::sort(v.begin(), v.end());
  double sum = 0;
  for (double x : v) sum += x;
  s.mean = sum / double(v.size()), s.min = v.front(), s.max = v.back(), s.median = v[v.size() / 2];
  s.p95 = v[std::min(v.size() - 1, v.size() * 95 / 100)];
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  study::PopulationOptions po;
  std::string size = "320x240", out_dir = "out/direction-study";
  int folds = 5;
  bool no_variants = false, no_sweep = false;
  std::string intrafinger = "similarity";
  int resolution = 50;
  CLI::App app{"direction_study: docs/direction.md figures on a phantom population"};
  app.add_option("--subjects", po.subjects)->capture_default_str();
  app.add_option("--population", po.population_seed, "Phantom population seed (--subject-seed)")->capture_default_str();
  app.add_option("--size", size)->capture_default_str();
  app.add_option("--threads", po.threads)->capture_default_str();
  app.add_option("--train-recordings", po.train_recordings)->capture_default_str();
  app.add_option("--train-per-class", po.train_per_class)->capture_default_str();
  app.add_option("--test-recordings", po.test_recordings)->capture_default_str();
  app.add_option("--test-per-class", po.test_per_class)->capture_default_str();
  app.add_option("--folds", folds, "Subject folds for the variants and the sweep")->capture_default_str();
  app.add_option("--out", out_dir)->capture_default_str();
  app.add_option("--intrafinger", intrafinger, "similarity, affine or homography (000)")->capture_default_str();
  app.add_option("--resolution", resolution, "N of the headline figures (variants: 30, sweep: all)")
      ->capture_default_str();
  app.add_option("--family", po.family, "Degraded fingers: phantom, textureless, no-free-edge, faint (issue 18)")
      ->capture_default_str();
  bool no_fallbacks = false;
  app.add_flag("--no-fallbacks", no_fallbacks, "As before issue 18: no registration fallbacks");
  app.add_flag("--no-variants", no_variants);
  app.add_flag("--no-sweep", no_sweep);
  std::vector<int> sweep_ns = {2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50};
  app.add_option("--sweep-resolutions", sweep_ns, "N of the resolution sweep (N = 50 is the slow one)")
      ->delimiter(',')
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  std::sscanf(size.c_str(), "%dx%d", &po.size.width, &po.size.height);
  po.fallbacks = !no_fallbacks;
  std::filesystem::create_directories(out_dir);

  const auto t0 = std::chrono::steady_clock::now();
  RegistrationConfig rc;
  rc.intrafinger.model = intrafinger == "homography" ? IntrafingerModel::homography
                         : intrafinger == "affine"   ? IntrafingerModel::affine
                                                     : IntrafingerModel::similarity;
  const Population pop = study::make_population(po, rc);
  std::string md;
  nlohmann::json js;
  // Written after every section, so a long run leaves what it has.
  auto flush = [&] {
    std::ofstream(std::filesystem::path(out_dir) / "study.md") << md;
    std::ofstream(std::filesystem::path(out_dir) / "study.json") << js.dump(2) << "\n";
  };
  char line[2048];
  std::snprintf(
      line, sizeof line,
      "# Direction study: %d phantom subjects (population %llu), %dx%d\n\n"
      "Training: %d recordings × %d images per class; test: %d × %d; intrafinger model %s; headline figures at "
      "%d×%d. Rendered and registered in %.0f s.\n\n",
      po.subjects, static_cast<unsigned long long>(po.population_seed), po.size.width, po.size.height,
      po.train_recordings, po.train_per_class, po.test_recordings, po.test_per_class, intrafinger.c_str(), resolution,
      resolution, seconds_since(t0));
  md += line;

  // Registration quality.
  {
    std::vector<double> nail, before, after, ec, ef, db, da;
    int folds_px = 0, failed = 0, frames = 0, bad_refs = 0, passed_over = 0;
    std::array<int, kRegistrationPaths> paths{};
    std::map<std::string, int> nail_sources;
    std::array<std::vector<double>, kRegistrationPaths> err_by_path;
    for (const auto* set : {&pop.train, &pop.test}) {
      for (const Recording& r : *set) {
        if (!r.failure.empty()) {
          ++bad_refs;
          std::fprintf(stderr, "%s: reference failed: %s\n", r.subject.c_str(), r.failure.c_str());
          continue;
        }
        nail.push_back(r.nail_dice), before.push_back(r.atlas_dice_before), after.push_back(r.atlas_dice_after);
        folds_px += r.folds;
        ++nail_sources[to_string(r.nail_source)];
        passed_over += r.rejected_references;
        for (const auto& f : r.frames) {
          ++frames;
          if (f.canvas.empty()) {
            ++failed;
            continue;
          }
          ++paths[size_t(f.path)];
          err_by_path[size_t(f.path)].push_back(f.fine_err_px);
          ec.push_back(f.coarse_err_px), ef.push_back(f.fine_err_px), db.push_back(f.nail_dice_before),
              da.push_back(f.nail_dice_after);
        }
      }
    }
    const Stats sn = stats(nail), sb = stats(before), sa = stats(after), sec = stats(ec), sef = stats(ef),
                sdb = stats(db), sda = stats(da);
    std::snprintf(line, sizeof line,
                  "## Registration\n\n"
                  "| measure | mean | min | max |\n|---|---|---|---|\n"
                  "| nail contour vs true nail, Dice (%zu references) | %.3f | %.3f | %.3f |\n"
                  "| true nail warped to the atlas vs disk, Dice — similarity only (before) | %.3f | %.3f | %.3f |\n"
                  "| true nail warped to the atlas vs disk, Dice — elastic warp (after) | %.3f | %.3f | %.3f |\n"
                  "| true nail, frame vs reference, Dice — unregistered (before) | %.3f | %.3f | %.3f |\n"
                  "| true nail, frame vs reference, Dice — intrafinger registered (after) | %.3f | %.3f | %.3f |\n\n",
                  nail.size(), sn.mean, sn.min, sn.max, sb.mean, sb.min, sb.max, sa.mean, sa.min, sa.max, sdb.mean,
                  sdb.min, sdb.max, sda.mean, sda.min, sda.max);
    md += line;
    std::snprintf(
        line, sizeof line,
        "Intrafinger alignment error over the nail (working px; 1 px = 1/%d of the image width): silhouette "
        "similarity alone median %.2f, p95 %.2f; after the correlation pairs and RANSAC median %.2f, p95 %.2f. "
        "Frames not registered: %d of %d; references unusable: %d; folded atlas pixels: %d.\n\n",
        std::min(320, po.size.width), sec.median, sec.p95, sef.median, sef.p95, failed, frames, bad_refs, folds_px);
    md += line;
    const int registered = frames - failed;
    auto share = [&](RegistrationPath q) { return registered ? 100.0 * paths[size_t(q)] / registered : 0.0; };
    std::string sources;
    for (const auto& [k, v] : nail_sources) sources += (sources.empty() ? "" : ", ") + k + " " + std::to_string(v);
    std::snprintf(line, sizeof line,
                  "Registration paths (issue 18) of the %d registered frames: corners %.1f%%, intensity %.1f%%, "
                  "contour %.1f%%. Reference nails: %s; rest frames passed over for a weak reference: %d.\n\n",
                  registered, share(RegistrationPath::corners), share(RegistrationPath::intensity),
                  share(RegistrationPath::contour), sources.c_str(), passed_over);
    md += line;
    md += "| path | frames | alignment error median [px] | p95 [px] |\n|---|---|---|---|\n";
    for (int q = 1; q < kRegistrationPaths; ++q) {
      if (err_by_path[size_t(q)].empty()) continue;
      const Stats e = stats(err_by_path[size_t(q)]);
      std::snprintf(line, sizeof line, "| %s | %zu | %.2f | %.2f |\n", to_string(RegistrationPath(q)),
                    err_by_path[size_t(q)].size(), e.median, e.p95);
      md += line;
    }
    md += "\n";
    js["paths"] = {{"corners", paths[size_t(RegistrationPath::corners)]},
                   {"intensity", paths[size_t(RegistrationPath::intensity)]},
                   {"contour", paths[size_t(RegistrationPath::contour)]}};
    js["nail_sources"] = nail_sources;
    js["family"] = po.family;
    js["registration"] = {{"nail_dice_mean", sn.mean},
                          {"nail_dice_min", sn.min},
                          {"atlas_dice_before_mean", sb.mean},
                          {"atlas_dice_before_min", sb.min},
                          {"atlas_dice_after_mean", sa.mean},
                          {"atlas_dice_after_min", sa.min},
                          {"frame_dice_before_mean", sdb.mean},
                          {"frame_dice_after_mean", sda.mean},
                          {"coarse_err_median_px", sec.median},
                          {"coarse_err_p95_px", sec.p95},
                          {"fine_err_median_px", sef.median},
                          {"fine_err_p95_px", sef.p95},
                          {"failed_frames", failed},
                          {"frames", frames},
                          {"failed_references", bad_refs},
                          {"folds", folds_px}};
    flush();
  }

  FeatureSettings fs;
  fs.resolution = resolution;
  const TrainSettings ts;
  const Data train = vectors(pop.train, fs), test = vectors(pop.test, fs);

  // Leave-subjects-out (one subject out at a time).
  {
    const auto t = std::chrono::steady_clock::now();
    const Evaluation ev = cross_subject(train, test, po.subjects, po.subjects, rc, fs, ts);
    md += ev.tables("Leave one subject out: atlas without the test subject (no individual training), layer 1");
    std::snprintf(line, sizeof line, "\n(%d atlases built and evaluated in %.0f s.)\n\n", po.subjects,
                  seconds_since(t));
    md += line;
    js["leave_one_subject_out"] = ev.to_json();
    const Evaluation evc = cross_subject(train, test, po.subjects, po.subjects, rc, fs, ts, true);
    std::snprintf(
        line, sizeof line,
        "With the common -fy/-fz layer (trained on the atlas subjects only): %s overall, -fy %s, -fz %s, press vs "
        "no press %s.\n\n",
        pct(evc.overall().all.rate()).c_str(), pct(evc.overall().per_class[kMinusFy].rate()).c_str(),
        pct(evc.overall().per_class[kMinusFz].rate()).c_str(), pct(evc.overall().press.rate()).c_str());
    md += line;
    js["leave_one_subject_out_common_layer"] = evc.to_json();
    flush();
  }
  // Same subjects.
  {
    const auto [common, hier] = same_subject(train, test, rc, fs, ts);
    md += common.tables("Same subjects: atlas from every subject's training recording, layer 1 only");
    md += "\n" + hier.tables("Same subjects: hierarchical classifier (per-subject -fy/-fz layer)");
    js["same_subject"] = common.to_json();
    js["same_subject_hierarchical"] = hier.to_json();
    flush();
  }

  if (!no_variants) {
    const int vN = 30;
    md += "\n## Variants (" + std::to_string(std::min(folds, po.subjects)) + "-fold by subject, " + std::to_string(vN) +
          "×" + std::to_string(vN) +
          ", layer 1)\n\n"
          "| variant | features | gain | PC selection | PCs | mirror | shrinkage | accuracy | -fy | -fz | press vs no "
          "press |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|\n";
    struct V {
      const char* name;
      FeatureMode mode;
      bool gain;
      PcSelection sel;
      bool mirror;
      double shrink;
    };
    const std::vector<V> variants = {
        {"000 as written", FeatureMode::raw, false, PcSelection::correlation, false, 0.0},
        {"+ ratio features, gain", FeatureMode::ratio, true, PcSelection::correlation, false, 0.0},
        {"+ variance PCs", FeatureMode::ratio, true, PcSelection::variance, false, 0.0},
        {"+ mirrored images", FeatureMode::ratio, true, PcSelection::variance, true, 0.0},
        {"+ shrinkage 0.3 = **default**", FeatureMode::ratio, true, PcSelection::variance, true, 0.3},
        {"default, correlation PCs", FeatureMode::ratio, true, PcSelection::correlation, true, 0.3},
        {"default, ranked PCs", FeatureMode::ratio, true, PcSelection::ranked, true, 0.3},
        {"default, raw features", FeatureMode::raw, false, PcSelection::variance, true, 0.3},
        {"default, difference features", FeatureMode::difference, true, PcSelection::variance, true, 0.3},
        {"default, no gain", FeatureMode::ratio, false, PcSelection::variance, true, 0.3},
    };
    nlohmann::json jv = nlohmann::json::array();
    for (const V& v : variants) {
      FeatureSettings f;
      f.resolution = vN, f.mode = v.mode, f.gain = v.gain;
      TrainSettings t;
      t.lda.selection = v.sel;
      t.mirror = v.mirror;
      t.bayes.shrinkage = v.shrink;
      const Data trv = vectors(pop.train, f), tev = vectors(pop.test, f);
      const Evaluation ev = cross_subject(trv, tev, po.subjects, folds, rc, f, t);
      const int pcs = train_atlas(trv.X, trv.labels, trv.subjects, rc, f, t).lda.pcs;
      const Scores& o = ev.overall();
      std::snprintf(line, sizeof line, "| %s | %s | %s | %s | %d | %s | %.1f | %s | %s | %s | %s |\n", v.name,
                    to_string(v.mode), v.gain ? "yes" : "no", to_string(v.sel), pcs, v.mirror ? "yes" : "no", v.shrink,
                    pct(o.all.rate()).c_str(), pct(o.per_class[kMinusFy].rate()).c_str(),
                    pct(o.per_class[kMinusFz].rate()).c_str(), pct(o.press.rate()).c_str());
      md += line;
      std::fprintf(stderr, "%s", line);
      jv.push_back({{"variant", v.name},
                    {"features", to_string(v.mode)},
                    {"gain", v.gain},
                    {"pc_selection", to_string(v.sel)},
                    {"mirror", v.mirror},
                    {"shrinkage", v.shrink},
                    {"pcs_all_subjects", pcs},
                    {"accuracy", o.all.rate()},
                    {"press", o.press.rate()}});
    }
    js["variants"] = jv;
    flush();
    md += "\n(PCs: kept by the atlas of all subjects' training images.)\n";
  }

  if (!no_sweep) {
    const std::vector<int>& Ns = sweep_ns;
    nf::offline::Series cross, same;
    cross.label = "leave subjects out (" + std::to_string(std::min(folds, po.subjects)) + "-fold)";
    cross.color = {200, 80, 0};
    same.label = "same subjects, layer 1";
    same.color = {0, 140, 0};
    cross.marker_radius = same.marker_radius = 3;
    md += "\n## Resolution sweep (000 Fig. 22)\n\n| N | leave subjects out | same subjects |\n|---|---|---|\n";
    for (int N : Ns) {
      FeatureSettings f;
      f.resolution = N;
      const Data trn = vectors(pop.train, f), ten = vectors(pop.test, f);
      const double a = cross_subject(trn, ten, po.subjects, folds, rc, f, ts).overall().all.rate();
      const double b = same_subject(trn, ten, rc, f, ts).first.overall().all.rate();
      cross.x.push_back(N), cross.y.push_back(100 * a), same.x.push_back(N), same.y.push_back(100 * b);
      std::snprintf(line, sizeof line, "| %d | %s | %s |\n", N, pct(a).c_str(), pct(b).c_str());
      md += line;
      std::fprintf(stderr, "%s", line);
    }
    nf::offline::Axes ax;
    ax.title = "Direction accuracy vs atlas resolution (phantom, 6 classes)";
    ax.xlabel = "N (atlas image N x N)";
    ax.ylabel = "accuracy [%]";
    ax.series = {cross, same};
    ax.ylim = std::make_pair(0.0, 100.0);
    nf::offline::save_png(std::filesystem::path(out_dir) / "resolution_sweep.png",
                          nf::offline::render_plots({ax}, 1, 720, 420));
    js["sweep"] = {{"N", cross.x}, {"leave_subjects_out", cross.y}, {"same_subject", same.y}};
  }

  std::snprintf(line, sizeof line, "\nTotal %.0f s.\n", seconds_since(t0));
  md += line;
  flush();
  std::printf("%s", md.c_str());
  return 0;
}
