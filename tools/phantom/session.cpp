// Over 500 lines for now: the session simulator and the import-dir writer it feeds
// (trajectories are in trajectory.cpp, the tissue dynamics in tissue.cpp).
// Session simulation (forces, tissue state, poses, lighting) and the import-dir writer.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <exception>
#include <mutex>
#include <thread>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "common/output_files.h"
#include "nailforce/version.h"
#include "tools/phantom/phantom.h"
#include "tools/phantom/rng.h"

namespace nf::phantom {
namespace {

namespace fs = std::filesystem;
using detail::derive_seed;
using detail::gauss;
using detail::uniform;

constexpr double kPi = 3.14159265358979323846;

// Seed streams of a session.
enum Stream : uint64_t {
  kTrajectory = 1,
  kForce = 2,
  kPose = 3,
  kLight = 4,
  kCamera = 5,
  kDirections = 6,
};

[[noreturn]] void bad(const std::string& m) { throw nf::Error("phantom: " + m); }

struct Ripple {
  std::array<std::array<double, 3>, 3> amp{}, freq{}, phase{};  // [axis][component]
  Ripple(std::mt19937_64& g, double rms) {
    for (int a = 0; a < 3; ++a)
      for (int j = 0; j < 3; ++j) {
        amp[a][j] = rms * std::sqrt(2.0 / 3.0);
        freq[a][j] = uniform(g, 2.0, 12.0);
        phase[a][j] = uniform(g, 0, 2 * kPi);
      }
  }
  Eigen::Vector3d at(double t) const {
    Eigen::Vector3d r;
    for (int a = 0; a < 3; ++a) {
      double s = 0;
      for (int j = 0; j < 3; ++j) s += amp[a][j] * std::sin(2 * kPi * freq[a][j] * t + phase[a][j]);
      r[a] = s;
    }
    return r;
  }
};

// Smooth global light gain: 1 +- 1.5 % from three slow sinusoids.
struct LightDrift {
  std::array<double, 3> amp{}, period{}, phase{};
  bool on = true;
  LightDrift(std::mt19937_64& g, bool enabled) : on(enabled) {
    double sum = 0;
    for (int j = 0; j < 3; ++j) {
      amp[j] = uniform(g, 0.3, 1.0);
      period[j] = uniform(g, 60.0, 400.0);
      phase[j] = uniform(g, 0, 2 * kPi);
      sum += amp[j];
    }
    for (auto& a : amp) a *= 0.015 / sum;
  }
  double at(double t) const {
    if (!on) return 1.0;
    double s = 1.0;
    for (int j = 0; j < 3; ++j) s += amp[j] * std::sin(2 * kPi * t / period[j] + phase[j]);
    return s;
  }
};

double smoothstep01(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3 - 2 * x);
}

// Ornstein-Uhlenbeck wander of one pose coordinate, clamped.
struct Wander {
  double sd, clamp, value = 0;
  bool started = false;
  double step(std::mt19937_64& g, double dt, double tau) {
    if (!started || tau <= 0) {
      value = sd * gauss(g);
      started = true;
    } else {
      const double rho = std::exp(-dt / tau);
      value = rho * value + std::sqrt(1 - rho * rho) * sd * gauss(g);
    }
    return std::clamp(value, -clamp, clamp);
  }
};

// A frame request before the simulation fills in its state.
struct FrameRequest {
  double t_s;
  int setpoint;
  int label;
  int recording;
};

struct Plan {
  Schedule schedule;
  std::vector<FrameRequest> frames;
};

Plan standard_plan(const SessionOptions& o, const std::vector<Eigen::Vector3d>& sp) {
  const auto& t = o.trajectory;
  Plan p{Schedule(sp, t.lead_in_s, t.ramp_s, t.hold_s, t.tail_s), {}};
  const double half_exp = o.exposure_us * 1e-6 / 2;
  if (o.frames == FrameMode::HoldEnd) {
    for (size_t k = 0; k < sp.size(); ++k)
      p.frames.push_back({p.schedule.hold_end_s(k) - half_exp, static_cast<int>(k), -1, 0});
  } else {
    const double dur = p.schedule.duration_s();
    size_t k = 0;
    for (int64_t i = 0;; ++i) {
      const double tm = half_exp + static_cast<double>(i) / o.fps;
      if (tm + half_exp > dur) break;
      while (k < sp.size() && p.schedule.hold_end_s(k) < tm) ++k;
      const bool held = k < sp.size() && tm >= p.schedule.hold_start_s(k) && tm <= p.schedule.hold_end_s(k);
      p.frames.push_back({tm, held ? static_cast<int>(k) : -1, -1, 0});
    }
  }
  return p;
}

// Direction mode (000 §II): R recordings of the six classes in shuffled order; the
// finger is lifted (zero force) between recordings.
Plan direction_plan(const SessionOptions& o, std::mt19937_64& g) {
  const double ramp = std::max(o.trajectory.ramp_s, 0.3);
  const double capture = (o.frames_per_class - 1) / o.fps;
  const double hold = std::max(o.trajectory.hold_s, capture + 0.9);
  const double rest = 0.4, lift = 1.0;
  const double half_exp = o.exposure_us * 1e-6 / 2;
  std::vector<Schedule::Knot> knots;
  std::vector<Eigen::Vector3d> sp;
  std::vector<Schedule::Hold> holds;
  std::vector<FrameRequest> frames;
  double t = o.trajectory.lead_in_s;
  const Eigen::Vector3d zero = Eigen::Vector3d::Zero();
  knots.push_back({0.0, zero});
  for (int r = 0; r < o.recordings; ++r) {
    std::array<int, 6> order{0, 1, 2, 3, 4, 5};
    for (size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[detail::below(g, i)]);
    for (int c : order) {
      Eigen::Vector3d f;
      const double mag = uniform(g, 2.0, 3.0), fz = uniform(g, 2.0, 3.0);
      switch (c) {
        case 0: f = {mag, 0.2 * gauss(g), fz}; break;    // +fx
        case 1: f = {-mag, 0.2 * gauss(g), fz}; break;   // -fx
        case 2: f = {0.2 * gauss(g), mag, fz}; break;    // +fy
        case 3: f = {0.2 * gauss(g), -mag, fz}; break;   // -fy
        case 4: f = {0.15 * gauss(g), 0.15 * gauss(g), uniform(g, 3.0, 5.0)}; break;  // -fz
        default: f = {0.05 * gauss(g), 0.05 * gauss(g), uniform(g, 0.05, 0.45)}; break;  // zero
      }
      knots.push_back({t, zero});
      t += ramp;
      knots.push_back({t, f});
      holds.push_back({t, t + hold});
      const int k = static_cast<int>(sp.size());
      sp.push_back(f);
      for (int j = 0; j < o.frames_per_class; ++j)
        frames.push_back({t + hold - half_exp - (o.frames_per_class - 1 - j) / o.fps, k, c, r});
      t += hold;
      knots.push_back({t, f});
      t += ramp;
      knots.push_back({t, zero});
      t += rest;
    }
    t += lift;
  }
  knots.push_back({t + o.trajectory.tail_s, zero});
  return {Schedule(std::move(knots), std::move(sp), std::move(holds)), std::move(frames)};
}

void write_text(const fs::path& p, const std::string& s) { out::write_text_file(p, s); }

// What nailforce-phantom writes: the only things `--force` may replace (issue 15).
bool phantom_entry(const fs::path& rel, bool is_dir) {
  static const char* files[] = {"frames.csv", "forces.csv", "labels.csv", "phantom_truth.csv", "meta.json"};
  const std::string r = rel.string();
  if (is_dir) return r == "frames";
  for (const char* f : files)
    if (r == f) return true;
  // frames/NNNNNN.png
  const std::string name = rel.filename().string();
  return rel.parent_path() == "frames" && name.size() == 10 && name.compare(6, 4, ".png") == 0 &&
         std::all_of(name.begin(), name.begin() + 6, [](char c) { return c >= '0' && c <= '9'; });
}

const out::DirKind& phantom_dir_kind() {
  static const out::DirKind kind{
      "phantom session", ".nailforce-phantom",
      std::string("{\"format\": \"nailforce-phantom\", \"software_version\": \"") + NF_VERSION +
          "\", \"note\": \"nailforce-phantom --force replaces this directory only while it holds nothing "
          "but the phantom's own files\"}\n",
      phantom_entry,
      false};  // outputs from before the marker: recognised by their files alone
  return kind;
}

nlohmann::json region_json(const RegionResponse& r) {
  return {{"onset_n", r.onset_n},         {"saturation_n", r.saturation_n},
          {"spread_n", r.spread_n},       {"amplitude_dn", r.amplitude_dn},
          {"pull_gain", r.pull_gain},     {"push_gain", r.push_gain},
          {"lateral_gain", r.lateral_gain}};
}

}  // namespace

void validate(const SessionOptions& o) {
  if (o.subject < 0 || o.subject > 999) bad("--subject must be within [0, 999]");
  if (o.finger.empty()) bad("--finger must not be empty");
  if (!(o.exposure_us > 0 && o.exposure_us <= 1e6)) bad("exposure must be within (0, 1e6] us");
  if (!(o.fps > 0 && o.fps <= 1000)) bad("fps must be within (0, 1000]");
  if (!(o.force_hz >= 10 && o.force_hz <= 100000)) bad("force rate must be within [10, 100000] Hz");
  if (o.frames == FrameMode::All && o.exposure_us * 1e-6 > 1.0 / o.fps)
    bad("exposure is longer than the frame period");
  if (!o.directions && o.exposure_us * 1e-6 > o.trajectory.hold_s)
    bad("exposure is longer than the hold");
  if (o.png_compression < 0 || o.png_compression > 9) bad("PNG compression must be within [0, 9]");
  if (o.threads < 1 || o.threads > 64) bad("threads must be within [1, 64]");
  if (o.recordings < 1 || o.recordings > 1000) bad("--recordings must be within [1, 1000]");
  if (o.frames_per_class < 1 || o.frames_per_class > 1000) bad("--per-class must be within [1, 1000]");
  for (double v : {o.rot_sd_deg, o.rot_clamp_deg, o.trans_sd_frac, o.trans_clamp_frac, o.pose_tau_s,
                   o.sensor_noise_n, o.ripple_n, o.controller_tau_s})
    if (!(v >= 0 && std::isfinite(v))) bad("noise and pose settings must be finite and >= 0");
  if (o.rot_clamp_deg > 45 || o.trans_clamp_frac > 0.3) bad("pose clamps too large");
  const Subject s = session_subject(o);
  (void)nominal_geometry(s, o.size);
  const bool smooth = o.trajectory.kind == TrajectoryKind::Smooth && o.custom_setpoints.empty() && !o.directions;
  if (smooth && o.frames != FrameMode::All)
    bad("--trajectory smooth has no holds: it needs --frames all");
  if (smooth) (void)smooth_schedule(o.trajectory, o.seed);
  else if (o.custom_setpoints.empty() && !o.directions) (void)plan_setpoints(o.trajectory, o.seed);
}

Subject session_subject(const SessionOptions& o) {
  return make_family_subject(o.family, o.subject, o.subject_seed);
}

Session simulate(const SessionOptions& o) {
  validate(o);
  Session s;
  s.subject = session_subject(o);
  s.subject.finger = o.finger;
  const Subject& S = s.subject;

  Plan plan = [&] {
    if (o.directions) {
      std::mt19937_64 g(derive_seed(o.seed, kDirections));
      return direction_plan(o, g);
    }
    if (!o.custom_setpoints.empty()) {
      s.df_used = 0;
      s.grid_size = o.custom_setpoints.size();
      return standard_plan(o, o.custom_setpoints);
    }
    if (o.trajectory.kind == TrajectoryKind::Smooth) {
      Plan p{smooth_schedule(o.trajectory, derive_seed(o.seed, kTrajectory)), {}};
      const double half_exp = o.exposure_us * 1e-6 / 2, dur = p.schedule.duration_s();
      for (int64_t i = 0;; ++i) {
        const double tm = half_exp + static_cast<double>(i) / o.fps;
        if (tm + half_exp > dur) break;
        p.frames.push_back({tm, -1, -1, 0});
      }
      return p;
    }
    SetpointPlan sp = plan_setpoints(o.trajectory, derive_seed(o.seed, kTrajectory));
    s.df_used = sp.df_used;
    s.grid_size = sp.grid_size;
    return standard_plan(o, sp.points);
  }();
  s.setpoints = plan.schedule.setpoints();
  s.duration_s = plan.schedule.duration_s();
  if (o.directions) s.grid_size = s.setpoints.size();

  // Forces: integrate controller lag and coloration lag on a fine grid.
  std::mt19937_64 gf(derive_seed(o.seed, kForce));
  const Ripple ripple(gf, o.ripple_n);
  const double lever_h = 0.010;  // contact plane above the sensor origin [m]
  const double cx_amp = uniform(gf, 0.0005, 0.002), cy_amp = uniform(gf, 0.0005, 0.002);
  const double cx_f = uniform(gf, 0.02, 0.08), cy_f = uniform(gf, 0.02, 0.08);
  const double cx_ph = uniform(gf, 0, 2 * kPi), cy_ph = uniform(gf, 0, 2 * kPi);

  const auto period_ns = static_cast<int64_t>(std::llround(1e9 / o.force_hz));
  const double period_s = static_cast<double>(period_ns) * 1e-9;
  const int sub = std::max(1, static_cast<int>(std::ceil(2000.0 / o.force_hz)));
  const double h = period_s / sub;
  const double a_ctrl = o.controller_tau_s > 0 ? 1 - std::exp(-h / o.controller_tau_s) : 1.0;
  TissueState tis(S);
  const bool per_pixel = !S.dynamics.elements.empty();
  const auto n_samples = static_cast<int64_t>(std::ceil(s.duration_s / period_s)) + 1;
  s.forces.reserve(static_cast<size_t>(n_samples));

  std::sort(plan.frames.begin(), plan.frames.end(),
            [](const FrameRequest& a, const FrameRequest& b) { return a.t_s < b.t_s; });
  s.frames.resize(plan.frames.size());
  size_t next_frame = 0;

  Eigen::Vector3d applied = Eigen::Vector3d::Zero(), tissue = applied, truth = applied;
  Eigen::Vector3d prev_truth = truth, prev_tissue = tissue, prev_desired = truth;
  std::vector<Eigen::Vector3d> prev_states(tis.size(), Eigen::Vector3d::Zero());
  double prev_t = 0;
  auto true_force = [&](double t, const Eigen::Vector3d& base) {
    const double contact = smoothstep01(base.z() / 0.3);
    Eigen::Vector3d f = base + contact * ripple.at(t);
    f.z() = std::max(0.0, f.z());
    return f;
  };
  const int64_t total_steps = (n_samples - 1) * sub;
  for (int64_t step = 0; step <= total_steps; ++step) {
    const double t = static_cast<double>(step) * h;
    const Eigen::Vector3d desired = plan.schedule.at(t);
    if (step == 0) {
      applied = desired;
    } else {
      applied += a_ctrl * (desired - applied);
    }
    truth = true_force(t, applied);
    if (step == 0) tis.reset(truth);
    else tis.step(h, truth);
    tissue = tis.reference();

    // Frames between the previous and this step.
    while (next_frame < plan.frames.size() && plan.frames[next_frame].t_s <= t) {
      const FrameRequest& fr = plan.frames[next_frame];
      const double w = step == 0 ? 1.0 : (fr.t_s - prev_t) / h;
      FrameTruth& ft = s.frames[next_frame];
      ft.t_ns = o.t0_ns + std::llround(fr.t_s * 1e9);
      ft.force = prev_truth + w * (truth - prev_truth);
      ft.tissue = prev_tissue + w * (tissue - prev_tissue);
      if (per_pixel) {
        ft.lag_states.resize(tis.size());
        for (size_t k = 0; k < tis.size(); ++k)
          ft.lag_states[k] = prev_states[k] + w * (tis.states()[k] - prev_states[k]);
      }
      ft.setpoint = prev_desired + w * (desired - prev_desired);
      ft.setpoint_index = fr.setpoint;
      ft.label = fr.label;
      ft.recording = fr.recording;
      ++next_frame;
    }
    if (step % sub == 0) {
      nf::ForceSample fsample;
      fsample.t_ns = o.t0_ns + (step / sub) * period_ns;
      Eigen::Vector3d m;
      for (int a = 0; a < 3; ++a) m[a] = truth[a] + o.sensor_noise_n * gauss(gf);
      const double xc = cx_amp * std::sin(2 * kPi * cx_f * t + cx_ph);
      const double yc = cy_amp * std::sin(2 * kPi * cy_f * t + cy_ph);
      fsample.w = {m.x(), m.y(), m.z(),
                   yc * truth.z() - lever_h * truth.y() + 2e-4 * gauss(gf),
                   lever_h * truth.x() - xc * truth.z() + 2e-4 * gauss(gf),
                   xc * truth.y() - yc * truth.x() + 5e-5 * gauss(gf)};
      s.forces.push_back(fsample);
    }
    prev_t = t;
    prev_truth = truth;
    prev_tissue = tissue;
    prev_desired = desired;
    if (per_pixel) prev_states = tis.states();
  }
  if (next_frame != s.frames.size()) bad("internal: frames beyond the session end");

  // Poses, light gain and camera-noise seeds in frame order.
  std::mt19937_64 gp(derive_seed(o.seed, kPose));
  std::mt19937_64 gl(derive_seed(o.seed, kLight));
  std::mt19937_64 gc(derive_seed(o.seed, kCamera));
  const LightDrift light(gl, o.light_drift);
  const Geometry geo = nominal_geometry(S, o.size);
  const double jitter = o.directions ? 0.35 : 1.0;  // within-recording wander is small
  Wander wa{o.rot_sd_deg * jitter, o.rot_clamp_deg}, wx{o.trans_sd_frac * jitter, o.trans_clamp_frac},
      wy{o.trans_sd_frac * jitter, o.trans_clamp_frac};
  Pose rec_pose;
  int current_rec = -1;
  double prev_frame_t = 0;
  auto in_view = [&](const Pose& p) {
    const cv::Point2d tip = apply_pose(geo, p, geo.tip_px);
    const cv::Point2d nc = apply_pose(geo, p, geo.nail_center_px);
    const double W = o.size.width, Hh = o.size.height;
    const double m = geo.half_width_px * 0.3;
    return tip.y >= 0.03 * Hh && tip.x >= m && tip.x <= W - m && nc.x >= 1.2 * geo.half_width_px &&
           nc.x <= W - 1.2 * geo.half_width_px && nc.y <= Hh - geo.half_width_px;
  };
  for (size_t i = 0; i < s.frames.size(); ++i) {
    FrameTruth& ft = s.frames[i];
    const double t = static_cast<double>(ft.t_ns - o.t0_ns) * 1e-9;
    Pose pose;
    if (o.pose_jitter) {
      if (o.directions && ft.recording != current_rec) {
        // Finger lifted and put back: a new, larger pose per recording.
        current_rec = ft.recording;
        for (int attempt = 0; attempt < 50; ++attempt) {
          rec_pose.angle_deg = std::clamp(6.0 * gauss(gp), -15.0, 15.0);
          rec_pose.dx = std::clamp(0.06 * gauss(gp), -0.15, 0.15);
          rec_pose.dy = std::clamp(0.05 * gauss(gp), -0.12, 0.12);
          rec_pose.scale = std::clamp(1.0 + 0.03 * gauss(gp), 0.92, 1.08);
          if (in_view(rec_pose)) break;
          rec_pose = Pose{};
        }
      }
      const double dt = i == 0 ? 0 : t - prev_frame_t;
      const double a = wa.step(gp, dt, o.pose_tau_s), x = wx.step(gp, dt, o.pose_tau_s),
                   y = wy.step(gp, dt, o.pose_tau_s);
      pose = Pose{rec_pose.angle_deg + a, rec_pose.dx + x, rec_pose.dy + y, rec_pose.scale};
      for (int shrink = 0; shrink < 10 && !in_view(pose); ++shrink) {
        pose.angle_deg = rec_pose.angle_deg + (pose.angle_deg - rec_pose.angle_deg) * 0.7;
        pose.dx = rec_pose.dx + (pose.dx - rec_pose.dx) * 0.7;
        pose.dy = rec_pose.dy + (pose.dy - rec_pose.dy) * 0.7;
      }
    }
    ft.pose = pose;
    ft.light_gain = light.at(t) * S.exposure_gain;
    ft.noise_seed = gc();
    prev_frame_t = t;
  }
  return s;
}

cv::Mat render_frame(const Renderer& renderer, const Session& s, size_t i, const SessionOptions& o) {
  const FrameTruth& ft = s.frames.at(i);
  std::mt19937_64 rng(ft.noise_seed);
  RenderOptions ro;
  ro.noise = o.camera_noise;
  ro.pulse = o.pulse;
  const double t_s = static_cast<double>(ft.t_ns - o.t0_ns) * 1e-9;
  if (!ft.lag_states.empty()) return renderer.render_lagged(ft.lag_states, ft.pose, t_s, ft.light_gain, rng, ro);
  return renderer.render(ft.tissue, ft.pose, t_s, ft.light_gain, rng, ro);
}

void write_import_dir(const SessionOptions& o, const fs::path& dir, const Progress& progress,
                      bool overwrite) {
  if (dir.empty()) bad("output directory not given");
  std::error_code ec;
  if (fs::exists(fs::symlink_status(dir, ec)) && !overwrite)
    bad("output directory " + dir.string() + " already exists (use --force to replace it)");
  out::check_replaceable_dir(dir, phantom_dir_kind());  // before the simulation, not after it
  const Session s = simulate(o);
  out::write_dir_atomically(dir, phantom_dir_kind(), [&](const fs::path& tmp) {
    if (!fs::create_directory(tmp / "frames", ec))
      bad("cannot create " + (tmp / "frames").string() + ": " + ec.message());

    // frames.csv
    {
      std::string out = "frame,t_ns\n";
      char line[64];
      for (size_t i = 0; i < s.frames.size(); ++i) {
        std::snprintf(line, sizeof line, "%zu,%lld\n", i, static_cast<long long>(s.frames[i].t_ns));
        out += line;
      }
      write_text(tmp / "frames.csv", out);
    }
    // forces.csv
    {
      std::string out = "t_ns,fx,fy,fz,tx,ty,tz\n";
      out.reserve(s.forces.size() * 72);
      char line[192];
      for (const auto& f : s.forces) {
        std::snprintf(line, sizeof line, "%lld,%.5f,%.5f,%.5f,%.6f,%.6f,%.6f\n",
                      static_cast<long long>(f.t_ns), f.w[0], f.w[1], f.w[2], f.w[3], f.w[4], f.w[5]);
        out += line;
      }
      write_text(tmp / "forces.csv", out);
    }
    // labels.csv (direction mode)
    if (o.directions) {
      std::string out = "frame,subject,direction\n";
      for (size_t i = 0; i < s.frames.size(); ++i)
        out += std::to_string(i) + "," + s.subject.id + "," +
               kDirectionLabels[static_cast<size_t>(s.frames[i].label)] + "\n";
      write_text(tmp / "labels.csv", out);
    }
    // phantom_truth.csv: per-frame ground truth for tests.
    {
      std::string out =
          "frame,t_ns,setpoint,recording,fx,fy,fz,tissue_fx,tissue_fy,tissue_fz,sp_fx,sp_fy,sp_fz,"
          "angle_deg,dx,dy,scale,light_gain\n";
      char line[512];
      for (size_t i = 0; i < s.frames.size(); ++i) {
        const FrameTruth& f = s.frames[i];
        std::snprintf(line, sizeof line,
                      "%zu,%lld,%d,%d,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.4f,%.6f,%.6f,%.6f,%.6f\n",
                      i, static_cast<long long>(f.t_ns), f.setpoint_index, f.recording, f.force.x(),
                      f.force.y(), f.force.z(), f.tissue.x(), f.tissue.y(), f.tissue.z(), f.setpoint.x(),
                      f.setpoint.y(), f.setpoint.z(), f.pose.angle_deg, f.pose.dx, f.pose.dy,
                      f.pose.scale, f.light_gain);
        out += line;
      }
      write_text(tmp / "phantom_truth.csv", out);
    }
    // meta.json
    {
      const Subject& S = s.subject;
      const Geometry geo = nominal_geometry(S, o.size);
      const auto& t = o.trajectory;
      nlohmann::json m;
      m["generator"] = kGeneratorName;
      m["generator_version"] = NF_VERSION;
      m["subject"] = S.id;
      m["subject_index"] = S.index;
      m["subject_seed"] = S.population_seed;
      m["finger"] = S.finger;
      m["seed"] = o.seed;
      m["camera"] = {{"width", o.size.width}, {"height", o.size.height},
                     {"exposure_us", o.exposure_us}, {"fps", o.fps}, {"channel_order", "RGB"}};
      m["frames"] = o.directions ? "directions" : to_string(o.frames);
      m["frame_count"] = s.frames.size();
      m["force_hz"] = o.force_hz;
      m["force_count"] = s.forces.size();
      m["t0_ns"] = o.t0_ns;
      m["duration_s"] = s.duration_s;
      m["trajectory"] = {{"kind", o.custom_setpoints.empty() ? to_string(t.kind) : "custom"},
                         {"order", to_string(t.order)}, {"df", t.df}, {"df_used", s.df_used},
                         {"mu", t.mu}, {"fz_min", t.fz_min}, {"fz_max", t.fz_max},
                         {"fs_max", t.fs_max}, {"points", t.points}, {"grid_size", s.grid_size},
                         {"setpoints", s.setpoints.size()}, {"hold_s", t.hold_s},
                         {"ramp_s", t.ramp_s}, {"lead_in_s", t.lead_in_s}, {"tail_s", t.tail_s}};
      if (o.directions)
        m["directions"] = {{"recordings", o.recordings}, {"frames_per_class", o.frames_per_class},
                           {"labels", kDirectionLabels}};
      m["pose_jitter"] = {{"enabled", o.pose_jitter}, {"rot_sd_deg", o.rot_sd_deg},
                          {"rot_clamp_deg", o.rot_clamp_deg}, {"trans_sd_frac_width", o.trans_sd_frac},
                          {"trans_clamp_frac_width", o.trans_clamp_frac}, {"tau_s", o.pose_tau_s}};
      m["noise"] = {{"camera", o.camera_noise ? "sd = sqrt(0.9 + 0.006*I) DN" : "off"},
                    {"sensor_noise_n", o.sensor_noise_n}, {"ripple_n", o.ripple_n},
                    {"controller_tau_s", o.controller_tau_s}, {"light_drift", o.light_drift},
                    {"pulse", o.pulse}};
      m["truth"] = {
          {"tau_s", S.tau_s},
          {"heart_rate_hz", S.heart_rate_hz},
          {"pulse_amp", S.pulse_amp},
          {"half_width_px", geo.half_width_px},
          {"tip_px", {geo.tip_px.x, geo.tip_px.y}},
          {"nail_center_px", {geo.nail_center_px.x, geo.nail_center_px.y}},
          {"finger_width_frac", S.finger_width_frac},
          {"nail_half_width", S.nail_half_width},
          {"nail_half_length", S.nail_half_length},
          {"nail_center_v", S.nail_center_v},
          {"skin_rgb", S.skin_rgb},
          {"background_dn", S.background_dn},
          {"channel_gain", S.channel_gain},
          {"distal", region_json(S.distal)},
          {"middle", region_json(S.middle)},
          {"skin", region_json(S.skin)},
          {"proximal_skin", region_json(S.proximal_skin)},
          {"shear_x_amp_dn", S.shear_x_amp_dn},
          {"shear_y_amp_dn", S.shear_y_amp_dn},
          {"shear_x_scale_n", S.shear_x_scale_n},
          {"shear_y_scale_n", S.shear_y_scale_n},
      };
      if (!S.family.empty()) {
        const Dynamics& d = S.dynamics;
        m["family"] = S.family;
        m["family_held_back"] = family_info(S.family).held_back;
        m["truth"]["dynamics"] = {
            {"elements_tau_s", d.elements},        {"reference_element_tau_s", S.tau_s},
            {"tau_distal_s", d.tau_distal_s},      {"tau_middle_s", d.tau_middle_s},
            {"tau_skin_s", d.tau_skin_s},          {"tau_proximal_s", d.tau_proximal_s},
            {"tau_spread", d.tau_spread},          {"slow_patch_share", d.slow_patch_share},
            {"slow_patch_factor", d.slow_patch_factor}, {"unload_ratio", d.unload_ratio},
            {"level_slope_per_n", d.level_slope_per_n}, {"level_ref_n", d.level_ref_n},
            {"slow_weight", d.slow_weight},        {"slow_tau_s", d.slow_tau_s}};
        m["truth"]["appearance"] = {
            {"lunula_visible", S.lunula_visible},   {"free_edge_visible", S.free_edge_visible},
            {"nail_contrast", S.nail_contrast},     {"nail_rgb", S.nail_rgb},
            {"texture_gain", S.texture_gain},       {"axis_offset_frac", S.axis_offset_frac},
            {"tip_margin_frac", S.tip_margin_frac}, {"light_tilt", S.light_tilt},
            {"light_azimuth_deg", S.light_azimuth_deg}, {"exposure_gain", S.exposure_gain},
            {"noise_gain", S.noise_gain},           {"defocus_px", S.defocus_px}};
      }
      write_text(tmp / "meta.json", m.dump(2) + "\n");
    }

    // Frames, rendered in parallel (each frame has its own noise seed: deterministic).
    const Renderer renderer(s.subject, o.size);
    const std::vector<int> png{cv::IMWRITE_PNG_COMPRESSION, o.png_compression};
    std::atomic<size_t> next{0}, done{0};
    std::atomic<bool> failed{false};
    std::exception_ptr error;
    std::mutex mu;
    auto worker = [&] {
      try {
        for (size_t i = next++; i < s.frames.size() && !failed; i = next++) {
          const cv::Mat rgb = render_frame(renderer, s, i, o);
          cv::Mat bgr;
          cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
          char name[32];
          std::snprintf(name, sizeof name, "%06zu.png", i);
          const fs::path p = tmp / "frames" / name;
          std::vector<uchar> bytes;
          if (!cv::imencode(".png", bgr, bytes, png)) bad("cannot encode " + p.string());
          out::write_text_file(p, std::string(bytes.begin(), bytes.end()));  // every write checked
          const size_t d = ++done;
          if (progress) {
            std::lock_guard lock(mu);
            progress(d, s.frames.size());
          }
        }
      } catch (...) {
        std::lock_guard lock(mu);
        if (!error) error = std::current_exception();
        failed = true;
      }
    };
    const int n_threads = std::min<int>(o.threads, static_cast<int>(std::max<size_t>(1, s.frames.size())));
    std::vector<std::thread> pool;
    for (int i = 1; i < n_threads; ++i) pool.emplace_back(worker);
    worker();
    for (auto& th : pool) th.join();
    if (error) std::rethrow_exception(error);
  });
}

}  // namespace nf::phantom
