// Over 500 lines for now: the `atlas` command group (build, classify, sweep, load,
// reference) shares one option set and progress output; build is the part to split out.
#include "daemon/cli/atlas_commands.h"

#include <algorithm>
#include <array>
#include <map>
#include <atomic>
#include <chrono>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <thread>

#include "daemon/client/connection.h"
#include "daemon/cli/progress.h"
#include "daemon/offline/plot.h"
#include "session/session.h"
#include "estimator/direction/atlas.h"
#include "estimator/direction/atlas_file.h"
#include "estimator/direction/evaluation.h"
#include "common/error.h"
#include "estimator/model_file.h"
#include "common/output_files.h"
#include "estimator/pairing.h"
#include "nailforce/version.h"

namespace nf::cli {

using client::Connection;
using client::Failure;
using client::default_runtime_dir;

namespace {

using namespace nf::direction;

constexpr int kExitBelowMinimum = 3;

struct Common {
  bool quiet = false;
  int threads = int(std::max(1u, std::min(4u, std::thread::hardware_concurrency())));
  std::string reference = "auto";
  double window_ms = 5.0;
};

void add_common(CLI::App* app, Common& c) {
  app->add_flag("-q,--quiet", c.quiet, "No progress display");
  app->add_option("--threads", c.threads, "Worker threads for registration")->check(CLI::Range(1, 64));
  app->add_option("--reference", c.reference,
                  "Zero-force reference frame of each session: auto (the frame of least measured force) or a "
                  "frame number")
      ->capture_default_str();
  app->add_option("--window-ms", c.window_ms, "Half-width of the exposure window pairing a frame with its force [ms]")
      ->check(CLI::Range(0.1, 100.0))
      ->capture_default_str();
}

// One session registered to the atlas canvas, with the label of every frame that has one.
struct Prepared {
  std::string path, subject;
  int64_t reference = -1;
  double reference_force_n = 0;
  std::string label_source;
  cv::Mat reference_canvas;
  std::vector<int64_t> frames;  // registered, labelled frames
  std::vector<int> labels;
  std::vector<cv::Mat> canvases;
  size_t total = 0, unlabelled = 0, unregistered = 0;
  std::vector<std::string> problems;  // the first registration failures
  // Issue 18: how the session was registered.
  NailSource nail_source = NailSource::none;
  NailPrior nail_prior;                              // the reference's nail in finger units (edges only)
  std::vector<std::string> rejected_references;      // reference candidates not taken, with why
  std::array<size_t, kRegistrationPaths> paths{};    // registered frames per path
  std::map<std::string, size_t> unregistered_why;    // unregistered frames per reason
  double registered_share() const {
    const size_t labelled = total - unlabelled;
    return labelled ? double(frames.size()) / double(labelled) : 0.0;
  }
  nlohmann::json registration_json() const {
    nlohmann::json j = {{"labelled", total - unlabelled},
                        {"registered", frames.size()},
                        {"registered_share", registered_share()},
                        {"unregistered", unregistered},
                        {"nail", to_string(nail_source)},
                        {"reference_frame", reference},
                        {"rejected_references", rejected_references}};
    for (int k = 1; k < kRegistrationPaths; ++k) j[to_string(RegistrationPath(k))] = paths[size_t(k)];
    j["unregistered_reasons"] = unregistered_why;
    return j;
  }
};

// A failure without its figures, to count frames by reason:
// "view: finger covers 2.1 % of the image (need 5 %)" -> "view: finger covers N.N % of the image".
std::string reason_kind(const std::string& failure) {
  std::string r;
  for (char ch : failure.substr(0, failure.find(" ("))) {
    if (std::isdigit(static_cast<unsigned char>(ch))) {
      if (r.empty() || r.back() != 'N') r += 'N';
    } else {
      r += ch;
    }
  }
  return r;
}

std::string path_counts(const Prepared& p) {
  std::string s;
  for (int k = 1; k < kRegistrationPaths; ++k)
    s += std::string(k > 1 ? ", " : "") + to_string(RegistrationPath(k)) + " " + std::to_string(p.paths[size_t(k)]);
  return s;
}

Prepared prepare(const std::string& path, const RegistrationConfig& config, const Common& c) {
  Prepared p;
  p.path = path;
  const session::Session s = session::open_session(path);
  p.total = s.frame_count();
  PairingSettings pairing;
  pairing.half_window_ns = int64_t(c.window_ms * 1e6);
  pairing.max_gap_ns = std::max<int64_t>(pairing.max_gap_ns, pairing.half_window_ns + 1'000'000);

  std::vector<std::optional<Eigen::Vector3d>> force(s.frame_count());
  for (size_t i = 0; i < s.frame_count(); ++i) {
    const PairedForce pf = pair_force(s.forces, s.frame_t_ns[i], pairing);
    if (pf.covered) force[i] = pf.mean.force();
  }
  // Labels: labels.csv when the session has it, else 000's thresholds on the force.
  std::vector<int> label(s.frame_count(), -1);
  if (!s.labels.empty()) {
    p.label_source = "labels.csv";
    for (const session::Label& l : s.labels) {
      label[size_t(l.frame)] = *parse_class(l.direction);  // validated by the reader
      if (p.subject.empty()) p.subject = l.subject;
    }
  } else {
    p.label_source = "forces (000 thresholds: 1.5 N, zero below fz 0.5 N)";
    for (size_t i = 0; i < s.frame_count(); ++i)
      if (force[i]) label[i] = label_from_force(*force[i]).value_or(-1);
  }
  if (p.subject.empty()) p.subject = s.subject();
  if (p.subject.empty()) p.subject = std::filesystem::path(path).stem().string();

  // The zero-force reference image (000 §III-A): candidates least force first; a weak one
  // (no nail boundary) gives way to the next (issue 18).
  std::vector<size_t> candidates;
  if (c.reference == "auto") {
    for (size_t i = 0; i < s.frame_count(); ++i)
      if (force[i]) candidates.push_back(i);
    if (candidates.empty())
      throw Error(path +
                  ": no frame has force coverage, so no zero-force reference can be chosen (give --reference FRAME)");
    std::stable_sort(candidates.begin(), candidates.end(),
                     [&](size_t a, size_t b) { return force[a]->norm() < force[b]->norm(); });
    // Frames at rest only (|f| < 0.5 N, 000's zero), unless none is.
    size_t rest = 0;
    while (rest < candidates.size() && force[candidates[rest]]->norm() < 0.5) ++rest;
    if (rest > 0) candidates.resize(rest);
  } else {
    int64_t f = -1;
    try {
      size_t used = 0;
      f = std::stoll(c.reference, &used);
      if (used != c.reference.size()) throw std::invalid_argument("trailing");
    } catch (const std::exception&) {
      throw Error("--reference '" + c.reference + "': expected auto or a frame number");
    }
    if (f < 0 || f >= int64_t(s.frame_count()))
      throw Error(path + ": --reference " + c.reference + " is not a frame (0.." + std::to_string(s.frame_count() - 1) +
                  ")");
    candidates = {size_t(f)};
  }
  ChosenReference chosen = choose_reference([&](size_t k) { return s.frames->read(candidates[k]); },
                                            candidates.size(), config);
  for (const auto& [k, why] : chosen.rejected)
    p.rejected_references.push_back("frame " + std::to_string(candidates[k]) + ": " + why);
  if (!chosen.registration) {
    std::string why = chosen.rejected.empty() ? "no candidate" : chosen.rejected.front().second;
    throw Error(path + ": no usable reference frame among " + std::to_string(candidates.size()) +
                " at rest (" + std::to_string(chosen.rejected.size()) + " tried; frame " +
                std::to_string(candidates[chosen.rejected.empty() ? 0 : chosen.rejected.front().first]) + ": " + why +
                ")");
  }
  p.reference = int64_t(candidates[chosen.index]);
  p.reference_force_n = force[size_t(p.reference)] ? force[size_t(p.reference)]->norm() : NAN;
  std::unique_ptr<SubjectRegistration> sr = std::move(chosen.registration);
  p.nail_source = sr->warp().nail.source;
  if (p.nail_source == NailSource::edges) p.nail_prior = prior_of(sr->warp().nail, sr->reference().pose);
  p.reference_canvas = sr->reference_canvas();

  std::vector<size_t> pending;
  for (size_t i = 0; i < s.frame_count(); ++i) {
    if (label[i] >= 0) {
      pending.push_back(i);
    } else {
      ++p.unlabelled;
    }
  }
  std::vector<cv::Mat> canvas(pending.size());
  std::vector<std::string> failure(pending.size());
  std::vector<RegistrationPath> path_of(pending.size(), RegistrationPath::none);
  TerminalProgress bar("registering", !c.quiet);
  std::atomic<size_t> next{0}, done{0};
  std::mutex mu;
  std::exception_ptr error;
  auto worker = [&] {
    RegistrationScratch scratch(config.view);
    try {
      for (size_t k = next++; k < pending.size(); k = next++) {
        const FrameRegistration r = sr->register_frame(s.frames->read(pending[k]), canvas[k], scratch);
        if (!r.ok) failure[k] = r.failure, canvas[k].release();
        path_of[k] = r.ok ? r.intrafinger.path : RegistrationPath::none;
        const size_t d = ++done;
        std::lock_guard lock(mu);
        bar(d, pending.size());
      }
    } catch (...) {
      std::lock_guard lock(mu);
      if (!error) error = std::current_exception();
      next = pending.size();
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < std::min<int>(c.threads, int(std::max<size_t>(1, pending.size()))); ++t) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  bar.finish();
  if (error) std::rethrow_exception(error);
  for (size_t k = 0; k < pending.size(); ++k) {
    if (canvas[k].empty()) {
      ++p.unregistered;
      ++p.unregistered_why[reason_kind(failure[k])];
      if (p.problems.size() < 5) p.problems.push_back("frame " + std::to_string(pending[k]) + ": " + failure[k]);
      continue;
    }
    ++p.paths[size_t(path_of[k])];
    p.frames.push_back(int64_t(pending[k]));
    p.labels.push_back(label[pending[k]]);
    p.canvases.push_back(std::move(canvas[k]));
  }
  if (!c.quiet) {
    std::fprintf(stderr,
                 "%s: subject %s, %zu frames, %zu labelled (%s), %zu registered, reference frame %lld (%.2f N)\n",
                 path.c_str(), p.subject.c_str(), p.total, p.total - p.unlabelled, p.label_source.c_str(),
                 p.frames.size(), static_cast<long long>(p.reference), p.reference_force_n);
    std::fprintf(stderr, "  registered %.1f%% of labelled frames (%s); nail from %s\n", 100 * p.registered_share(),
                 path_counts(p).c_str(), to_string(p.nail_source));
    for (const auto& m : p.rejected_references) std::fprintf(stderr, "  reference not taken: %s\n", m.c_str());
    for (const auto& m : p.problems) std::fprintf(stderr, "  not registered: %s\n", m.c_str());
  }
  return p;
}

// Feature rows of prepared sessions at `fs`.
struct Rows {
  Eigen::MatrixXd X;
  std::vector<int> labels;
  std::vector<std::string> subjects;
};

Rows rows(const std::vector<Prepared>& ps, const FeatureSettings& fs) {
  Rows r;
  size_t n = 0;
  for (const auto& p : ps) n += p.canvases.size();
  r.X.resize(Eigen::Index(n), Eigen::Index(fs.resolution) * fs.resolution);
  Eigen::Index i = 0;
  for (const auto& p : ps) {
    for (size_t k = 0; k < p.canvases.size(); ++k, ++i) {
      r.X.row(i) = features(p.canvases[k], p.reference_canvas, fs).transpose();
      r.labels.push_back(p.labels[k]);
      r.subjects.push_back(p.subject);
    }
  }
  return r;
}

IntrafingerModel parse_model(const std::string& s) {
  if (s == "homography") return IntrafingerModel::homography;
  if (s == "affine") return IntrafingerModel::affine;
  if (s == "similarity") return IntrafingerModel::similarity;
  throw Error("--intrafinger '" + s + "': expected similarity, affine or homography");
}

std::vector<int> parse_list(const std::string& s) {
  std::vector<int> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) {
    try {
      size_t used = 0;
      const int n = std::stoi(item, &used);
      if (used != item.size() || n < 2 || n > 200) throw std::invalid_argument("range");
      v.push_back(n);
    } catch (const std::exception&) {
      throw Error("--resolutions '" + s + "': expected comma-separated sizes 2..200, e.g. 2,5,10,20,50");
    }
  }
  if (v.empty()) throw Error("--resolutions: empty list");
  return v;
}

}  // namespace

struct AtlasCommands::Impl {
  Common c;
  CLI::App* atlas = nullptr;
  CLI::App* build = nullptr;
  CLI::App* sweep = nullptr;
  CLI::App* classify = nullptr;
  CLI::App* load = nullptr;       // atlas load PATH (nailforced)
  CLI::App* reference = nullptr;  // atlas reference [--subject ID] (nailforced)
  std::string runtime_dir = default_runtime_dir(), load_path, subject;

  std::string sock() const { return (std::filesystem::path(runtime_dir) / "control.sock").string(); }
  int run_daemon() {
    try {
      Connection conn(sock());
      if (*load) {
        const auto p = std::filesystem::absolute(load_path).string();
        const auto r = conn.request({{"cmd", "atlas_load"}, {"path", p}}, 60000);
        std::printf("atlas %s loaded (N = %d); `nailforce atlas reference` with the finger resting\n",
                    r["atlas"].value("path", "").c_str(), r["atlas"].value("resolution", 0));
      } else {
        nlohmann::json req = {{"cmd", "atlas_reference"}};
        if (!subject.empty()) req["subject"] = subject;
        const auto r = conn.request(req, 30000);
        const auto& i = r["reference"];
        std::printf("reference: frame %llu%s%s\n", (unsigned long long)i.value("frame_id", 0ull),
                    subject.empty() ? "" : (", subject " + subject).c_str(),
                    i.value("own_layer", false) ? " (the atlas's own -fy/-fz layer)" : "");
      }
      return 0;
    } catch (const Failure& f) {
      std::fprintf(stderr, "nailforce: %s\n", f.message.c_str());
      return f.rc;
    }
  }

  // build / sweep
  std::vector<std::string> sessions, test_sessions;
  std::string output;
  int resolution = 50;
  std::string feature_mode = "ratio", pc_selection = "variance", intrafinger = "similarity";
  std::string resolutions = "2,3,4,5,6,8,10,12,15,20,25,30,40,50";
  bool no_gain = false, no_mirror = false, no_hierarchical = false;
  double variance_fraction = 0.999, sb_fraction = 0.99, shrinkage = 0.3;
  int max_pcs = 0;
  int min_per_class = 2;

  // classify
  std::string atlas_path, hierarchical = "subject", predictions;
  std::vector<std::string> classify_sessions;
  bool json = false;
  std::optional<double> min_accuracy;

  void add_training_options(CLI::App* app) {
    app->add_option("--features", feature_mode, "Image features: ratio (to the reference), difference, raw (000)")
        ->capture_default_str();
    app->add_flag("--no-gain", no_gain, "Do not normalise each image's global gain");
    app->add_option("--pc-selection", pc_selection, "PCs before LDA: variance, correlation (000), ranked")
        ->capture_default_str();
    app->add_option("--variance-fraction", variance_fraction, "variance: share of the total scatter the PCs keep")
        ->check(CLI::Range(0.5, 1.0))
        ->capture_default_str();
    app->add_option("--sb-fraction", sb_fraction, "correlation, ranked: share of the S_B subspace the PCs keep")
        ->check(CLI::Range(0.5, 1.0))
        ->capture_default_str();
    app->add_option("--max-pcs", max_pcs, "At most this many PCs (0: M - C)")->check(CLI::Range(0, 100000));
    app->add_option("--shrinkage", shrinkage, "Class covariances shrunk toward the pooled one (000: 0)")
        ->check(CLI::Range(0.0, 1.0))
        ->capture_default_str();
    app->add_flag("--no-mirror", no_mirror, "Do not add mirrored (other-hand) copies of the training images");
    app->add_option("--intrafinger", intrafinger, "Intrafinger transform: similarity, affine, homography (000)")
        ->capture_default_str();
    add_common(app, c);
  }

  RegistrationConfig registration() const {
    RegistrationConfig r;
    r.intrafinger.model = parse_model(intrafinger);
    r.validate();
    return r;
  }
  FeatureSettings feature_settings(int n) const {
    FeatureSettings f;
    f.resolution = n;
    f.mode = parse_feature_mode(feature_mode);
    f.gain = !no_gain;
    f.validate();
    return f;
  }
  TrainSettings train_settings() const {
    TrainSettings t;
    t.lda.selection = parse_pc_selection(pc_selection);
    t.lda.variance_fraction = variance_fraction;
    t.lda.sb_fraction = sb_fraction;
    t.lda.max_pcs = max_pcs;
    t.bayes.shrinkage = shrinkage;
    t.mirror = !no_mirror;
    t.hierarchical = !no_hierarchical;
    t.validate();
    return t;
  }

  std::vector<Prepared> prepare_all(const std::vector<std::string>& paths, const RegistrationConfig& rc) const {
    std::vector<Prepared> out;
    for (const auto& p : paths) out.push_back(prepare(p, rc, c));
    return out;
  }

  // Sessions that could not be used at all (no reference, unreadable): path and why.
  struct Skipped {
    std::string path, why;
  };

  // Prepares each session; one that fails is skipped with a warning (issue 18).
  std::vector<Prepared> prepare_usable(const std::vector<std::string>& paths, const RegistrationConfig& rc,
                                       std::vector<Skipped>& skipped) const {
    std::vector<Prepared> out;
    for (const auto& p : paths) {
      try {
        out.push_back(prepare(p, rc, c));
      } catch (const Error& e) {
        skipped.push_back({p, e.what()});
        std::fprintf(stderr, "warning: left out: %s\n", e.what());
      }
    }
    return out;
  }

  int run_build() {
    out::check_output_file(output, {sessions.begin(), sessions.end()});  // before the long work
    RegistrationConfig rc = registration();
    const FeatureSettings fs = feature_settings(resolution);
    const TrainSettings ts = train_settings();
    std::vector<Skipped> skipped;
    std::vector<Prepared> ps = prepare_usable(sessions, rc, skipped);
    // The atlas's nail prior: the mean outline of the nails the edges found. Sessions whose
    // reference nail needed the prior are registered again with it.
    {
      std::vector<NailPrior> found;
      for (const Prepared& p : ps)
        if (p.nail_source == NailSource::edges) found.push_back(p.nail_prior);
      if (!found.empty()) {
        rc.nail.prior = mean_prior(found);
        for (Prepared& p : ps)
          if (p.nail_source != NailSource::edges) {
            try {
              p = prepare(p.path, rc, c);
            } catch (const Error& e) {
              std::fprintf(stderr, "warning: %s: with the atlas's mean nail: %s (kept as registered before)\n",
                           p.path.c_str(), e.what());
            }
          }
      }
      if (!c.quiet)
        std::fprintf(stderr, "nail prior: mean of %zu subjects' nails found by their edges%s\n", found.size(),
                     found.empty() ? " (none: the built-in ellipse)" : "");
    }
    // A subject with too few registered frames of some class is left out, named.
    std::vector<Prepared> kept;
    for (Prepared& p : ps) {
      std::array<int, kClasses> n{};
      for (int l : p.labels) ++n[size_t(l)];
      std::string why;
      for (int k = 0; k < kClasses && why.empty(); ++k)
        if (n[size_t(k)] < min_per_class)
          why = "class " + std::string(class_name(k)) + " has " + std::to_string(n[size_t(k)]) +
                " registered frames, need " + std::to_string(min_per_class) + " (" +
                std::to_string(p.frames.size()) + " of " + std::to_string(p.total - p.unlabelled) +
                " labelled frames registered)";
      if (!why.empty()) {
        std::fprintf(stderr, "warning: subject %s (%s) left out: %s\n", p.subject.c_str(), p.path.c_str(), why.c_str());
        skipped.push_back({p.path, p.path + ": subject " + p.subject + ": " + why});
      } else {
        kept.push_back(std::move(p));
      }
    }
    if (kept.empty()) {
      std::string why;
      for (const Skipped& k : skipped) why += "\n  " + k.why;
      throw Error("atlas build: no usable subject among " + std::to_string(sessions.size()) + " sessions:" + why);
    }
    const Rows r = rows(kept, fs);
    const auto t0 = std::chrono::steady_clock::now();
    Atlas a = train_atlas(r.X, r.labels, r.subjects, rc, fs, ts);
    const double fit_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    nlohmann::json prov;
    prov["software_version"] = NF_VERSION;
    prov["created_utc"] = utc_timestamp();
    nlohmann::json js = nlohmann::json::array();
    std::array<size_t, kRegistrationPaths> total_paths{};
    size_t labelled = 0, registered = 0;
    for (const auto& p : kept) {
      js.push_back({{"path", p.path},
                    {"subject", p.subject},
                    {"frames", p.total},
                    {"used", p.frames.size()},
                    {"unlabelled", p.unlabelled},
                    {"unregistered", p.unregistered},
                    {"reference_frame", p.reference},
                    {"labels", p.label_source},
                    {"registration", p.registration_json()}});
      for (int k = 0; k < kRegistrationPaths; ++k) total_paths[size_t(k)] += p.paths[size_t(k)];
      labelled += p.total - p.unlabelled, registered += p.frames.size();
    }
    nlohmann::json left_out = nlohmann::json::array();
    for (const Skipped& k : skipped) left_out.push_back({{"path", k.path}, {"why", k.why}});
    nlohmann::json paths_json = {{"labelled", labelled}, {"registered", registered}};
    for (int k = 1; k < kRegistrationPaths; ++k) paths_json[to_string(RegistrationPath(k))] = total_paths[size_t(k)];
    prov["sessions"] = js;
    prov["left_out"] = left_out;
    prov["registration"] = paths_json;
    prov["subjects"] = a.training_subjects;
    prov["images"] = r.X.rows();
    prov["pcs"] = a.lda.pcs;
    prov["fit_s"] = fit_s;
    a.provenance = prov;
    write_atlas(a, output);
    if (json) {
      nlohmann::json j = prov;
      j["atlas"] = output;
      std::printf("%s\n", j.dump().c_str());
      return 0;
    }
    std::printf(
        "wrote %s: %lld images of %zu subjects, %dx%d, %d PCs -> 5 discriminants, %zu subject layers, fit %.1f s\n",
        output.c_str(), static_cast<long long>(r.X.rows()), a.training_subjects.size(), fs.resolution, fs.resolution,
        a.lda.pcs, a.subjects.size(), fit_s);
    std::printf("registration paths: ");
    for (int k = 1; k < kRegistrationPaths; ++k)
      std::printf("%s%s %zu (%.1f%%)", k > 1 ? ", " : "", to_string(RegistrationPath(k)), total_paths[size_t(k)],
                  registered ? 100.0 * double(total_paths[size_t(k)]) / double(registered) : 0.0);
    std::printf("; %zu of %zu labelled frames registered\n", registered, labelled);
    for (const auto& p : kept)
      std::printf("subject %s: registered %.1f%% (%zu of %zu; %s), nail from %s\n", p.subject.c_str(),
                  100 * p.registered_share(), p.frames.size(), p.total - p.unlabelled, path_counts(p).c_str(),
                  to_string(p.nail_source));
    for (const Skipped& k : skipped) std::printf("left out: %s\n", k.why.c_str());
    return 0;
  }

  int run_sweep() {
    const RegistrationConfig rc = registration();
    const TrainSettings ts = train_settings();
    const std::vector<int> Ns = parse_list(resolutions);
    const std::vector<Prepared> train = prepare_all(sessions, rc), test = prepare_all(test_sessions, rc);
    std::filesystem::create_directories(output);
    offline::Series acc;
    acc.label = "test accuracy (6 classes)";
    acc.marker_radius = 3;
    std::string csv = "resolution,accuracy,n,press_vs_no_press\n";
    std::printf("| N | accuracy | press vs no press |\n|---|---|---|\n");
    for (int N : Ns) {
      const FeatureSettings fs = feature_settings(N);
      const Rows tr = rows(train, fs), te = rows(test, fs);
      TrainSettings t = ts;
      t.hierarchical = false;
      const Atlas a = train_atlas(tr.X, tr.labels, tr.subjects, rc, fs, t);
      Evaluation ev;
      for (Eigen::Index i = 0; i < te.X.rows(); ++i)
        ev.add(te.subjects[size_t(i)], te.labels[size_t(i)], decide(a, te.X.row(i).transpose()));
      const Scores& s = ev.overall();
      acc.x.push_back(N);
      acc.y.push_back(100 * s.all.rate());
      char line[128];
      std::snprintf(line, sizeof line, "%d,%.5f,%lld,%.5f\n", N, s.all.rate(), static_cast<long long>(s.all.n),
                    s.press.rate());
      csv += line;
      std::printf("| %d | %.1f%% | %.1f%% |\n", N, 100 * s.all.rate(), 100 * s.press.rate());
      std::fflush(stdout);
    }
    offline::Axes ax;
    ax.title = "Direction accuracy against atlas resolution (000 Fig. 22)";
    ax.xlabel = "N (registered image N x N)";
    ax.ylabel = "accuracy [%]";
    ax.ylim = std::make_pair(0.0, 100.0);
    ax.series = {acc};
    offline::save_png(std::filesystem::path(output) / "resolution_sweep.png", offline::render_plots({ax}, 1, 720, 420));
    out::write_text_atomically(std::filesystem::path(output) / "resolution_sweep.csv", csv);
    std::printf("wrote %s/resolution_sweep.png and resolution_sweep.csv\n", output.c_str());
    return 0;
  }

  int run_classify() {
    if (hierarchical != "auto" && hierarchical != "subject" && hierarchical != "off")
      throw Error("--hierarchical '" + hierarchical + "': expected auto, subject or off");
    const Atlas a = read_atlas(atlas_path);
    std::vector<Skipped> skipped;
    const std::vector<Prepared> ps = prepare_usable(classify_sessions, a.registration, skipped);
    std::array<size_t, kRegistrationPaths> total_paths{};
    Evaluation ev;
    nlohmann::json subjects = nlohmann::json::object();
    std::string csv = "session,frame,subject,truth,decided";
    for (const char* n : kClassNames) csv += std::string(",p") + n;
    csv += "\n";
    size_t unlabelled = 0, unregistered = 0, total = 0;
    for (const Prepared& p : ps) {
      const SubjectLayer* layer = nullptr;
      std::string kind = "none";
      if (hierarchical != "off" && a.hierarchical()) {
        layer = a.subject_layer(p.subject);
        if (layer) {
          kind = "subject";
        } else if (hierarchical == "auto") {
          layer = &a.common_layer, kind = "common";
        }
      }
      const bool in_atlas =
          std::find(a.training_subjects.begin(), a.training_subjects.end(), p.subject) != a.training_subjects.end();
      subjects[p.subject] = {{"in_atlas", in_atlas},
                             {"layer2", kind},
                             {"session", p.path},
                             {"reference_frame", p.reference},
                             {"registration", p.registration_json()}};
      for (int k = 0; k < kRegistrationPaths; ++k) total_paths[size_t(k)] += p.paths[size_t(k)];
      unlabelled += p.unlabelled, unregistered += p.unregistered, total += p.total;
      for (size_t k = 0; k < p.canvases.size(); ++k) {
        const Decision d = decide(a, features(p.canvases[k], p.reference_canvas, a.features), layer);
        ev.add(p.subject, p.labels[k], d);
        if (!predictions.empty()) {
          char b[64];
          csv += p.path + "," + std::to_string(p.frames[k]) + "," + p.subject + "," + class_name(p.labels[k]) + "," +
                 class_name(d.label);
          for (double q : d.probabilities) std::snprintf(b, sizeof b, ",%.5f", q), csv += b;
          csv += "\n";
        }
      }
    }
    if (!predictions.empty()) out::write_text_atomically(predictions, csv);
    const double accuracy = ev.overall().all.rate();
    if (json) {
      nlohmann::json j = ev.to_json();
      j["atlas"] = atlas_path;
      j["subjects"] = subjects;
      j["frames"] = total;
      j["unlabelled"] = unlabelled;
      j["unregistered"] = unregistered;
      j["hierarchical"] = hierarchical;
      nlohmann::json reg = nlohmann::json::object();
      for (int k = 1; k < kRegistrationPaths; ++k) reg[to_string(RegistrationPath(k))] = total_paths[size_t(k)];
      j["registration"] = reg;
      nlohmann::json left_out = nlohmann::json::array();
      for (const Skipped& k : skipped) left_out.push_back({{"path", k.path}, {"why", k.why}});
      j["left_out"] = left_out;
      std::printf("%s\n", j.dump().c_str());
    } else {
      std::string title = "Direction accuracy of " + atlas_path;
      std::printf("%s", ev.tables(title).c_str());
      for (const auto& [id, info] : subjects.items())
        std::printf("subject %s: %s the atlas, -fy/-fz layer: %s; registered %.1f%% (corners %zu, intensity %zu, "
                    "contour %zu), nail from %s\n",
                    id.c_str(), info["in_atlas"].get<bool>() ? "in" : "not in",
                    info["layer2"].get<std::string>().c_str(),
                    100 * info["registration"]["registered_share"].get<double>(),
                    info["registration"]["corners"].get<size_t>(), info["registration"]["intensity"].get<size_t>(),
                    info["registration"]["contour"].get<size_t>(),
                    info["registration"]["nail"].get<std::string>().c_str());
      for (const Skipped& k : skipped) std::printf("left out: %s\n", k.why.c_str());
      if (unregistered) std::printf("%zu labelled frames could not be registered and are not counted\n", unregistered);
    }
    if (ev.overall().all.n == 0) throw Error("classify: no labelled, registered frame to score");
    if (min_accuracy && accuracy < *min_accuracy) {
      std::fprintf(stderr, "classify: accuracy %.4f below --min-accuracy %.4f\n", accuracy, *min_accuracy);
      return kExitBelowMinimum;
    }
    return 0;
  }
};

AtlasCommands::AtlasCommands(CLI::App& app) : d_(std::make_unique<Impl>()) {
  Impl& d = *d_;
  d.atlas = app.add_subcommand("atlas", "Direction atlas (000): build from labelled sessions, resolution sweep");
  d.atlas->require_subcommand(1);
  d.build = d.atlas->add_subcommand("build", "Build a direction atlas from labelled sessions (labels.csv or forces)");
  d.build->add_option("SESSION", d.sessions, "Sessions (HDF5 files or import directories), one finger each")
      ->required()
      ->check(CLI::ExistingPath);
  d.build->add_option("-o,--output", d.output, "Atlas file to write (ATLAS.h5)")->required();
  d.build->add_option("--resolution", d.resolution, "Registered image N×N (000: 50)")
      ->check(CLI::Range(2, 200))
      ->capture_default_str();
  d.build->add_flag("--no-hierarchical", d.no_hierarchical, "No -fy/-fz second layer");
  d.build->add_option("--min-per-class", d.min_per_class,
                      "A subject with fewer registered frames of some class is left out (with a warning)")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  d.build->add_flag("--json", d.json, "Print one JSON object (sessions, registration paths, left-out subjects)");
  d.add_training_options(d.build);

  d.sweep = d.atlas->add_subcommand("sweep", "Accuracy against resolution N (000 Fig. 22): a plot and a CSV");
  d.sweep->add_option("--train", d.sessions, "Sessions that build the atlas")->required()->check(CLI::ExistingPath);
  d.sweep->add_option("--test", d.test_sessions, "Sessions to classify")->required()->check(CLI::ExistingPath);
  d.sweep->add_option("-o,--output", d.output, "Directory for resolution_sweep.png and .csv")->required();
  d.sweep->add_option("--resolutions", d.resolutions, "Comma-separated N")->capture_default_str();
  d.add_training_options(d.sweep);

  auto add_dir = [&](CLI::App* a) {
    a->add_option("--runtime-dir", d.runtime_dir,
                  "Directory of nailforced's sockets (default $NAILFORCE_RUNTIME_DIR, $RUNTIME_DIRECTORY, /run/nailforce)");
  };
  d.load = d.atlas->add_subcommand("load", "Load a direction atlas into nailforced (live direction, no calibration)");
  d.load->add_option("PATH", d.load_path, "Atlas file (nailforce atlas build; a path the daemon can read)")->required();
  add_dir(d.load);
  d.reference = d.atlas->add_subcommand(
      "reference", "Take nailforced's next frame at rest (|f| < 0.5 N) as the user's zero-force reference");
  d.reference->add_option("--subject", d.subject, "The user's subject id in the atlas (their own -fy/-fz layer)");
  add_dir(d.reference);

  d.classify = app.add_subcommand("classify",
                                  "Classify the force direction of every frame with an atlas; score labelled sessions");
  d.classify->add_option("ATLAS", d.atlas_path, "Atlas file (nailforce atlas build)")->required();
  d.classify->add_option("SESSION", d.classify_sessions, "Sessions (HDF5 files or import directories), one finger each")
      ->required()
      ->check(CLI::ExistingPath);
  d.classify->add_flag("--json", d.json, "Print one JSON object (accuracy, per_class, per_subject, confusion, ...)");
  d.classify
      ->add_option("--hierarchical", d.hierarchical,
                   "-fy/-fz layer: subject (the subject's own, if in the atlas), auto (else the atlas's common "
                   "one), off")
      ->capture_default_str();
  d.classify->add_option("--predictions", d.predictions, "Also write per-frame decisions and posteriors to this CSV");
  d.classify->add_option("--min-accuracy", d.min_accuracy, "Exit 3 if the overall accuracy is below this (0..1)")
      ->check(CLI::Range(0.0, 1.0));
  add_common(d.classify, d.c);
}

AtlasCommands::~AtlasCommands() = default;

bool AtlasCommands::dispatch(int& rc) {
  Impl& d = *d_;
  if (*d.build) return rc = d.run_build(), true;
  if (*d.sweep) return rc = d.run_sweep(), true;
  if (*d.classify) return rc = d.run_classify(), true;
  if (*d.load || *d.reference) return rc = d.run_daemon(), true;
  return false;
}

}  // namespace nf::cli
