#include "daemon/sim/sim_rig.h"

#include <cmath>

#include <opencv2/core.hpp>

#include "common/settings.h"
#include "common/error.h"

namespace nf::sim {

RigSettings parse_rig_settings(const toml::table& t) {
  Settings s(t, "sim");
  RigSettings r;
  r.family = s.string("family", "");
  if (r.family == "classic") r.family.clear();
  if (!r.family.empty()) {
    try {
      (void)phantom::family_info(r.family);
    } catch (const Error& e) {
      s.refuse("family", e.what());
    }
  }
  r.subject = int(s.integer("subject", r.subject, 0, 10000));
  r.population_seed = uint64_t(s.integer("population_seed", 0, 0, INT64_MAX));
  r.seed = uint64_t(s.integer("seed", 1, 0, INT64_MAX));
  r.setpoints = int(s.integer("setpoints", r.setpoints, 1, 100000));
  r.hold_s = s.number("hold_s", r.hold_s, 0, 3600);
  r.ramp_s = s.number("ramp_s", r.ramp_s, 0, 3600);
  r.rest_s = s.number("rest_s", r.rest_s, 0, 3600);
  if (r.hold_s + r.ramp_s <= 0) s.refuse("hold_s", "hold_s + ramp_s > 0");
  r.fz_max_n = s.number("fz_max_n", r.fz_max_n, 0.1, 50);
  r.fs_max_n = s.number("fs_max_n", r.fs_max_n, 0, 20);
  r.mu = s.number("mu", r.mu, 0, 3);
  if (!(r.mu > 0)) s.refuse("mu", "0 < mu <= 3 (the scripted setpoints need a friction cone)");
  r.tau_s = s.number("tau_s", r.tau_s, -1, 10);
  if (r.tau_s >= 0 && !r.family.empty())
    s.refuse("tau_s", "unset (-1) with a family: its subjects have per-pixel lags; tau_s overrides the classic one");
  r.pose_wander_deg = s.number("pose_wander_deg", r.pose_wander_deg, 0, 10);
  r.camera_noise = s.boolean("camera_noise", r.camera_noise);
  s.finish();
  return r;
}

ScriptedProfile::ScriptedProfile(const RigSettings& s, int64_t t0_ns)
    : schedule_([&] {
        phantom::TrajectoryOptions o;
        o.kind = phantom::TrajectoryKind::Random;
        o.points = s.setpoints;
        o.mu = s.mu;
        o.fz_min = 0;
        o.fz_max = s.fz_max_n;
        o.fs_max = s.fs_max_n;
        return phantom::Schedule(phantom::make_setpoints(o, s.seed), s.rest_s, s.ramp_s, s.hold_s,
                                 s.rest_s);
      }()),
      t0_ns_(t0_ns) {}

Eigen::Vector3d ScriptedProfile::at(int64_t t_ns) const {
  if (t_ns <= t0_ns_) return Eigen::Vector3d::Zero();
  const double d = schedule_.duration_s();
  const double t_s = std::fmod(double(t_ns - t0_ns_) * 1e-9, d);
  return schedule_.at(t_s);
}

namespace {
phantom::Subject rig_subject(const RigSettings& s) {
  phantom::Subject sub = phantom::make_family_subject(s.family, s.subject, s.population_seed);
  if (s.tau_s >= 0) sub.tau_s = s.tau_s;  // classic only (parse_rig_settings)
  return sub;
}
}  // namespace

SimRig::SimRig(const RigSettings& s, std::shared_ptr<const ContactForce> source)
    : s_(s), source_(std::move(source)), subject_(rig_subject(s)), tau_s_(subject_.tau_s), state_(subject_) {
  if (!source_) throw Error("SimRig: no contact force source");
}

force::Wrench SimRig::at(int64_t t_ns) {
  const Eigen::Vector3d f = source_->at(t_ns);
  return {f[0], f[1], f[2], 0, 0, 0};
}

Eigen::Vector3d SimRig::tissue() const {
  std::lock_guard lock(mu_);
  return tissue_;
}

void SimRig::render(int64_t t_ns, cv::Mat& image) {
  // Tissue: the lag elements of the subject (001 §VIII; phantom::TissueState), integrated
  // exactly per 1 ms step with the force at the step's end held over it.
  std::vector<Eigen::Vector3d> states;
  {
    std::lock_guard lock(mu_);
    if (tissue_t_ns_ == INT64_MIN) {
      state_.advance(t_ns, source_->at(t_ns));
      tissue_t_ns_ = t_ns;
    }
    constexpr int64_t kStep_ns = 1'000'000;
    while (tissue_t_ns_ < t_ns) {
      tissue_t_ns_ += std::min(kStep_ns, t_ns - tissue_t_ns_);
      state_.advance(tissue_t_ns_, source_->at(tissue_t_ns_));
    }
    states = state_.states();
    tissue_ = state_.reference();
  }
  const cv::Size size(image.cols, image.rows);
  if (!renderer_ || renderer_->size() != size) renderer_ = std::make_unique<phantom::Renderer>(subject_, size);
  const double t_s = double(t_ns) * 1e-9;
  phantom::Pose pose;
  pose.angle_deg = s_.pose_wander_deg * std::sin(2 * M_PI * t_s / 17.0);
  pose.dx = 0.005 * std::sin(2 * M_PI * t_s / 23.0);
  std::mt19937_64 rng(s_.seed * 0x9E3779B97F4A7C15ull + uint64_t(t_ns));
  phantom::RenderOptions opt;
  opt.noise = s_.camera_noise;
  // One element (the classic family): the classic call, so its frames stay as they were.
  const cv::Mat rgb = states.size() == 1 ? renderer_->render(states[0], pose, t_s, 1.0, rng, opt)
                                         : renderer_->render_lagged(states, pose, t_s, 1.0, rng, opt);
  if (image.channels() == 3) {
    rgb.copyTo(image);
  } else {
    cv::extractChannel(rgb, image, 1);  // green: the channel that responds most (002)
  }
  ++frames_;
}

}  // namespace nf::sim
