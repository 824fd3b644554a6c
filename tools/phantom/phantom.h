#pragma once
// nf::phantom — a synthetic "phantom finger" for tests and demos.
//
// It simulates a restrained fingertip pressing on a six-axis force sensor while a
// camera looks down on the fingernail (finger pointing up in the image), following the
// physiology of seeds 000/001/002: per-pixel sigmoidal coloration response of a
// regional force "drive", shear patterns, first-order coloration lag, pulse, lighting
// drift, camera and force-sensor noise, per-frame pose jitter.
//
// This is test/demo tooling. The estimator must never include it.
//
// Force frame (docs/force-frame.md): +fx lateral toward image right, +fy toward the
// fingertip, fz >= 0 pressing on the fingerpad. Forces in N, torques in N*m.
#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "common/force.h"

namespace nf::phantom {

inline constexpr const char* kGeneratorName = "nailforce-phantom";

// ---------------------------------------------------------------------------------
// Subject: everything that makes one finger differ from another. Depends only on
// (index, population seed), never on the session seed, so calibration and validation
// sessions of the same subject show the same finger.

// One regional sigmoid (001 eq. 3). Onset/saturation are the forces where the slope
// is 1/5 of its maximum (001 §IV-B), for the regional drive (mostly fz) in N.
struct RegionResponse {
  double onset_n = 0;        // regional mean onset force [N]
  double saturation_n = 0;   // regional mean saturation force [N]
  double spread_n = 0;       // per-pixel smooth variation of onset/saturation (+-) [N]
  double amplitude_dn = 0;   // full-range green change at the region's core [8-bit DN];
                             // > 0 whitening, < 0 reddening (green down)
  double pull_gain = 0;      // weight of sp(-fy) (pull toward palm) in the drive
  double push_gain = 0;      // weight of sp(+fy) in the drive
  double lateral_gain = 0;   // weight of -side(u)*fx in the drive
};

// Tissue coloration dynamics (001 §VIII). Classic subjects (`elements` empty) have one
// first-order lag with Subject::tau_s everywhere. Family subjects have K lag elements
// whose loading time constants are `elements`; each pixel's coloration follows its own
// lagged force, a log-τ interpolation of the two elements that bracket the pixel's τ.
// The pixel τ is the region's τ (tau_*_s; mixed by regional weight at boundaries) times a
// smooth field exp(tau_spread * F(u,v)) and, in slow patches, slow_patch_factor.
struct Dynamics {
  std::vector<double> elements;    // loading τ of the lag elements, ascending [s]
  double unload_ratio = 1.0;       // τ when the axis relaxes toward zero / τ loading
  double level_slope_per_n = 0.0;  // fractional change of τ per N of the element's fz state
  double level_ref_n = 3.0;        //   around this level; the factor is clamped to [0.5, 2]
  double slow_weight = 0.0;        // share of a slow second term (001: 0.07 s and 1.4 s terms)
  double slow_tau_s = 1.4;         // its time constant [s]
  double tau_distal_s = 0.2, tau_middle_s = 0.2, tau_skin_s = 0.2, tau_proximal_s = 0.2;
  double tau_spread = 0.0;         // per-pixel log-τ field amplitude
  double slow_patch_share = 0.0;   // approximate share of finger pixels in slow patches
  double slow_patch_factor = 3.0;  // τ multiplier in the slow patches
};

struct Subject {
  int index = 0;
  uint64_t population_seed = 0;
  std::string id = "P00";      // "P03"
  std::string finger = "index";

  // Geometry. Finger coordinates: u lateral (+ toward image right), v longitudinal
  // (+ toward the tip), both in finger half-widths; v = 0 at the centre of the
  // rounded distal cap.
  double finger_width_frac = 0.45;  // finger width / min(W, 4H/3)
  double cap_elongation = 1.1;      // cap semi-axis along v, in half-widths
  double tip_margin_frac = 0.17;    // image-top to fingertip / H (nominal pose)
  double nail_half_width = 0.64;    // nail semi-axis along u
  double nail_half_length = 0.85;   // nail semi-axis along v
  double nail_center_v = -0.12;     // nail centre
  double nail_exponent = 2.6;       // superellipse exponent of the nail outline
  double lunula_depth = 0.35;       // lunula semi-axis along v, in nail half-lengths
  double free_edge_width = 0.10;    // white free margin, in nail half-lengths

  // Colour (8-bit RGB before shading).
  std::array<double, 3> skin_rgb{200, 148, 126};
  std::array<double, 3> nail_rgb{204, 132, 124};
  std::array<double, 3> lunula_rgb{226, 200, 190};
  std::array<double, 3> free_edge_rgb{232, 220, 206};
  double background_dn = 16;        // dark dome background level
  std::array<double, 3> channel_gain{0.35, 1.0, 0.5};  // R,G,B share of the green change

  // Coloration response.
  RegionResponse distal;         // distal nail band: whitening, 2-3 N -> 5-6 N
  RegionResponse middle;         // middle nail: reddening, 0-1 N -> 1-3 N
  RegionResponse skin;           // surrounding skin: whitening, 3-5 N -> 8-10 N
  RegionResponse proximal_skin;  // skin proximal to the nail: mild reddening
  double shear_x_amp_dn = 12;    // lateral shear pattern amplitude [DN]
  double shear_y_amp_dn = 10;    // longitudinal shear pattern amplitude [DN]
  double shear_x_scale_n = 6.5;  // tanh saturation scale of the lateral pattern [N]
  double shear_y_scale_n = 6.5;  // tanh saturation scale of the longitudinal pattern [N]
  double tau_s = 0.2;            // coloration first-order time constant [s]; family
                                 // subjects: the reference element's (FrameTruth::tissue)
  double heart_rate_hz = 1.2;
  double pulse_amp = 0.007;      // pulsatile modulation, fraction of base intensity
  uint64_t texture_seed = 0;     // fixed skin/nail texture and per-pixel fields

  // Population families (issue 17). The defaults are the classic finger and camera.
  std::string family;              // "" (classic) or a name from families()
  Dynamics dynamics;
  bool lunula_visible = true;
  bool free_edge_visible = true;
  double nail_contrast = 1.0;      // nail-skin tint at rest relative to classic (recorded;
                                   // make_family_subject applies it to nail_rgb)
  double texture_gain = 1.0;       // skin grain and creases, nail ridges
  double axis_offset_frac = 0.0;   // finger axis offset from the image centre, fraction of W
  double light_tilt = 0.0;         // directional share of the lighting (0: dome only)
  double light_azimuth_deg = 0.0;  // its direction in the image (0: from image right)
  double exposure_gain = 1.0;      // camera gain on the whole image (times the drift)
  double noise_gain = 1.0;         // camera noise sd multiplier
  double defocus_px = 0.0;         // Gaussian blur sd at the rendered size [px]
  cv::Size camera_size{0, 0};      // the family's camera; {0, 0}: the session's size
};

// Subject `index` (>= 0) of the population drawn from `seed`.
Subject make_subject(int index, uint64_t seed = 0);

// ---------------------------------------------------------------------------------
// Families: named distributions over subjects (docs/phantom.md "Population families").
// `classic` is make_subject. Exactly one family is held back: no default, threshold or
// method choice may be made on it; it is for reporting only.
struct FamilyInfo {
  std::string name;
  std::string description;
  bool held_back = false;
};
const std::vector<FamilyInfo>& families();
const FamilyInfo& family_info(const std::string& name);  // throws nf::Error on unknown names
// Subject `index` of family `family` ("" or "classic": make_subject). Deterministic in
// (family, index, seed); the families draw from separate streams.
Subject make_family_subject(const std::string& family, int index, uint64_t seed = 0);

// ---------------------------------------------------------------------------------
// Tissue state: the K lag elements of a subject, integrated from the force history.
// Per element and axis: a first-order lag whose τ is the element's loading τ, times
// unload_ratio when the axis relaxes (|input| < |state|), times the force-level factor
// clamp(1 + level_slope * (state_z - level_ref), 0.5, 2); plus, if slow_weight > 0, a slow
// lag with slow_tau_s mixed in: state = (1 - w) fast + w slow. Each step is exact for the
// input held over it (exponential decay with the τ at the step start).
// For the daemon's sim rig: TissueState t(subject); per time, t.advance(t_ns, force);
// renderer.render_lagged(t.states(), ...). A classic subject has one element: render_lagged
// then draws exactly what render(t.reference(), ...) draws.
class TissueState {
 public:
  explicit TissueState(const Subject& subject);
  size_t size() const { return out_.size(); }
  // All elements at rest at `force`.
  void reset(const Eigen::Vector3d& force);
  // One step of dt_s with `force` as the input over it.
  void step(double dt_s, const Eigen::Vector3d& force);
  // To host time t_ns in steps of at most 1 ms with `force` over the interval; the first
  // call resets the state to `force`. Earlier times than the last are ignored.
  void advance(int64_t t_ns, const Eigen::Vector3d& force);
  // The element states (K), the argument of Renderer::render_lagged(states, ...).
  const std::vector<Eigen::Vector3d>& states() const { return out_; }
  // The element whose τ is nearest Subject::tau_s (the classic single state).
  const Eigen::Vector3d& reference() const { return out_[ref_]; }
  size_t reference_index() const { return ref_; }
  const std::vector<double>& element_tau_s() const { return tau_; }

 private:
  std::vector<double> tau_;
  Dynamics d_;
  bool simple_;  // one τ for every axis and level, no slow term: the classic update
  size_t ref_ = 0;
  std::vector<Eigen::Vector3d> fast_, slow_, out_;
  int64_t t_ns_ = 0;
  bool started_ = false;
};

// ---------------------------------------------------------------------------------
// Rendering.

// In-plane pose of the finger relative to its nominal position: rotation about the
// nominal nail centre, isotropic scale, then translation. dx, dy are fractions of the
// image width (+dy moves the finger down in the image).
struct Pose {
  double angle_deg = 0;  // + is counter-clockwise on screen
  double dx = 0;
  double dy = 0;
  double scale = 1;
};

struct RenderOptions {
  bool noise = true;   // camera noise (Gaussian-like, ~1-1.5 DN) before quantisation
  bool pulse = true;   // pulsatile blood volume modulation
};

// Labels of the ground-truth region map.
enum class Region : uint8_t {
  Background = 0,
  Skin = 1,          // surrounding skin ring / sides (whitening)
  ProximalSkin = 2,  // skin proximal to the nail (mild reddening)
  NailMiddle = 3,    // middle nail (reddening)
  NailDistal = 4,    // distal nail band (whitening)
  Lunula = 5,        // no response
  FreeEdge = 6,      // white free margin, no response
  NailOther = 7,     // nail transition zones
  FingerOther = 8,   // finger pixels far from the nail, edges
};

// A subject prepared for one image size: holds the precomputed canonical maps.
// Thread-safe for concurrent const use.
class Renderer {
 public:
  Renderer(const Subject& subject, cv::Size size);
  ~Renderer();
  Renderer(Renderer&&) noexcept;
  Renderer& operator=(Renderer&&) noexcept;

  // 8-bit RGB image (channel order R,G,B) of the finger in `pose` whose tissue is in
  // the coloration state of `tissue_force_n` [fx,fy,fz] (already low-pass filtered),
  // at session time t_s (pulse phase) under global light gain `light_gain` (~1).
  // Draws exactly one value from `rng`.
  cv::Mat render(const Eigen::Vector3d& tissue_force_n, const Pose& pose, double t_s,
                 double light_gain, std::mt19937_64& rng, const RenderOptions& opt = {}) const;
  // The same with one state per lag element (TissueState::states(), size lag_elements()):
  // every pixel's coloration follows its own mix of the element states. With all states
  // equal it draws what render(state) draws (up to float rounding).
  cv::Mat render_lagged(const std::vector<Eigen::Vector3d>& element_states, const Pose& pose,
                        double t_s, double light_gain, std::mt19937_64& rng,
                        const RenderOptions& opt = {}) const;
  size_t lag_elements() const;
  // The loading τ of each pixel [s] at the identity pose (CV_32F, 0 off the finger).
  cv::Mat tau_map() const;

  // Ground-truth region labels (CV_8U, values of Region) in image coordinates.
  cv::Mat region_map(const Pose& pose = {}) const;
  // Image position [px] of the nominal nail centre and the fingertip under `pose`.
  cv::Point2d nail_center_px(const Pose& pose = {}) const;
  cv::Point2d tip_px(const Pose& pose = {}) const;
  // Finger half-width in pixels at scale 1.
  double half_width_px() const;

  const Subject& subject() const;
  cv::Size size() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Convenience form; caches the Renderer of the last subjects/sizes per thread.
cv::Mat render(const Subject& subject, const Eigen::Vector3d& tissue_force_n, const Pose& pose,
               double t_s, double light_gain, std::mt19937_64& rng, cv::Size size);

// ---------------------------------------------------------------------------------
// Trajectories (002 §2): setpoints inside the friction cone
//   fz_min <= fz <= fz_max,  |fs| = sqrt(fx^2+fy^2) <= min(mu*fz, fs_max).

// Smooth: a grasp-like continuous force (no setpoints): fz and shear as sums of
// sinusoids of 0.1-1.5 Hz kept inside the cone, faded in and out; --frames all only.
enum class TrajectoryKind { Cartesian, Cylindrical, Random, Smooth };
enum class Order { Serpentine, Shuffled };
enum class FrameMode { HoldEnd, All };

struct TrajectoryOptions {
  TrajectoryKind kind = TrajectoryKind::Cartesian;
  Order order = Order::Serpentine;
  double df = 0.75;     // grid spacing [N]
  double mu = 0.8;      // cone slope
  double fz_min = 0;    // [N]
  double fz_max = 10;   // [N]
  double fs_max = 5;    // max shear magnitude [N]
  int points = 0;       // grid: subsample (refining df if needed) to exactly this many;
                        // random: number of points (0 -> 200)
  double hold_s = 0.4;  // hold of each setpoint
  double ramp_s = 0.1;  // linear ramp between setpoints
  double lead_in_s = 0.5;  // zero force before the first ramp
  double tail_s = 0.5;     // zero force after the last ramp back to zero
  double duration_s = 60;  // smooth: length of the grasp signal [s]
  double f_lo_hz = 0.1, f_hi_hz = 1.5;  // smooth: frequency band
};

bool inside_cone(const Eigen::Vector3d& f, const TrajectoryOptions& opt, double tol = 1e-9);
// The grid (all points, or subsampled when opt.points > 0), or random points.
// `seed` drives shuffling and random points.
std::vector<Eigen::Vector3d> make_setpoints(const TrajectoryOptions& opt, uint64_t seed);
std::string to_string(TrajectoryKind);
std::string to_string(Order);
std::string to_string(FrameMode);

// The grid spacing actually used and the grid size before subsampling.
struct SetpointPlan {
  std::vector<Eigen::Vector3d> points;
  double df_used = 0;     // grid spacing after refinement for `points` (0 for random)
  size_t grid_size = 0;   // points in the full grid at df_used
};
SetpointPlan plan_setpoints(const TrajectoryOptions& opt, uint64_t seed);

class Schedule;
// The smooth grasp-like schedule (TrajectoryKind::Smooth): knots every 10 ms.
Schedule smooth_schedule(const TrajectoryOptions& opt, uint64_t seed);

// Piecewise-linear desired-force schedule. The standard form: lead-in at zero, then
// per setpoint k a ramp of ramp_s from the previous setpoint and a hold of hold_s,
// then a ramp to zero and a tail at zero. Zero-length ramps are steps.
class Schedule {
 public:
  struct Knot {
    double t_s;
    Eigen::Vector3d f;
  };
  struct Hold {
    double start_s, end_s;
  };
  Schedule(const std::vector<Eigen::Vector3d>& setpoints, double lead_in_s, double ramp_s,
           double hold_s, double tail_s);
  // General form: knots in non-decreasing time; holds[k] is the hold of setpoints[k].
  Schedule(std::vector<Knot> knots, std::vector<Eigen::Vector3d> setpoints,
           std::vector<Hold> holds);

  double duration_s() const;
  double hold_start_s(size_t k) const { return holds_.at(k).start_s; }
  double hold_end_s(size_t k) const { return holds_.at(k).end_s; }
  Eigen::Vector3d at(double t_s) const;  // desired force at time t (constant beyond ends)
  const std::vector<Eigen::Vector3d>& setpoints() const { return setpoints_; }
  const std::vector<Knot>& knots() const { return knots_; }

 private:
  std::vector<Knot> knots_;
  std::vector<Eigen::Vector3d> setpoints_;
  std::vector<Hold> holds_;
};

// Nominal image geometry of a subject (identity pose) and its pose mapping.
struct Geometry {
  cv::Size size;
  double half_width_px = 0;  // finger half-width at scale 1
  cv::Point2d tip_px;        // distal end of the finger on its axis
  cv::Point2d nail_center_px;
};
Geometry nominal_geometry(const Subject& subject, cv::Size size);  // throws on bad size
cv::Point2d apply_pose(const Geometry& g, const Pose& pose, cv::Point2d nominal_px);

// ---------------------------------------------------------------------------------
// Sessions.

struct SessionOptions {
  std::string family;         // "" (classic) or a name from families()
  int subject = 0;
  uint64_t subject_seed = 0;  // population seed for make_subject
  uint64_t seed = 1;          // session seed: noise, pose, lighting, shuffles
  std::string finger = "index";
  TrajectoryOptions trajectory;
  std::vector<Eigen::Vector3d> custom_setpoints;  // if non-empty, replaces the generated ones
  FrameMode frames = FrameMode::HoldEnd;
  cv::Size size{320, 240};
  double exposure_us = 8000;
  double fps = 30;            // camera rate in FrameMode::All (and direction mode)
  double force_hz = 500;
  int64_t t0_ns = 1'000'000'000;  // session start on the shared clock

  bool pose_jitter = true;
  double rot_sd_deg = 3, rot_clamp_deg = 8;
  double trans_sd_frac = 0.04, trans_clamp_frac = 0.08;  // fractions of image width
  double pose_tau_s = 0.25;   // correlation time of the pose wander

  bool light_drift = true;     // +-1.5 % smooth global gain drift
  bool pulse = true;
  bool camera_noise = true;
  double sensor_noise_n = 0.007;  // force sensor noise sd [N]
  double ripple_n = 0.015;        // controller tracking ripple (rms per axis) [N]
  double controller_tau_s = 0.02; // controller tracking lag [s]

  // Direction mode (000): R recordings of the six classes, pose re-drawn per recording.
  bool directions = false;
  int recordings = 4;
  int frames_per_class = 5;

  int png_compression = 1;
  int threads = 2;
};

inline constexpr const char* kDirectionLabels[6] = {"+fx", "-fx", "+fy", "-fy", "-fz", "zero"};

struct FrameTruth {
  int64_t t_ns = 0;               // mid-exposure
  Eigen::Vector3d force{0, 0, 0};   // true applied force at t
  Eigen::Vector3d tissue{0, 0, 0};  // coloration state (force low-passed with tau); family
                                    // subjects: the reference element (TissueState)
  std::vector<Eigen::Vector3d> lag_states;  // family subjects: every element's state
  Eigen::Vector3d setpoint{0, 0, 0};
  Pose pose;
  double light_gain = 1;
  int setpoint_index = -1;        // -1: not at a setpoint (ramps in FrameMode::All)
  int label = -1;                 // direction mode: index into kDirectionLabels
  int recording = 0;
  uint64_t noise_seed = 0;        // seed of the camera-noise rng of this frame
};

struct Session {
  Subject subject;
  std::vector<Eigen::Vector3d> setpoints;
  double df_used = 0;
  size_t grid_size = 0;
  double duration_s = 0;
  std::vector<nf::ForceSample> forces;  // sensor stream (true force + noise)
  std::vector<FrameTruth> frames;
};

// Everything but the images; cheap. Throws nf::Error on invalid options.
void validate(const SessionOptions& opt);
Session simulate(const SessionOptions& opt);
// The subject of a session: make_family_subject(opt.family, opt.subject, opt.subject_seed).
Subject session_subject(const SessionOptions& opt);

// Render frame i of a simulated session (uses FrameTruth::noise_seed).
cv::Mat render_frame(const Renderer& renderer, const Session& s, size_t i,
                     const SessionOptions& opt);

// Write the import directory (frames/NNNNNN.png, frames.csv, forces.csv, meta.json,
// labels.csv in direction mode, phantom_truth.csv). Writes DIR.tmp-<pid> then renames.
// Refuses an existing DIR unless `overwrite`, and then replaces it only if it holds nothing
// but an earlier phantom session (common/output_files.h).
using Progress = std::function<void(size_t done, size_t total)>;
void write_import_dir(const SessionOptions& opt, const std::filesystem::path& dir,
                      const Progress& progress = {}, bool overwrite = false);

}  // namespace nf::phantom
