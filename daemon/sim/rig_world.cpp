#include "daemon/sim/rig_world.h"

#include <cstdio>

#include "daemon/sim/plant_contact.h"

namespace nf::sim {
namespace {

class RigWorld final : public drivers::SimWorld {
 public:
  // script_period_s: how often the script repeats (0: no script), for describe().
  RigWorld(const RigSettings& s, std::shared_ptr<const ContactForce> script, double script_period_s)
      : settings_(s),
        script_period_s_(script_period_s),
        contact_(std::make_shared<SwitchedContact>(std::move(script))),
        rig_(s, contact_) {}

  force::Wrench at(int64_t t_ns) override { return rig_.at(t_ns); }
  void render(int64_t t_ns, cv::Mat& image) override { rig_.render(t_ns, image); }
  Eigen::Vector3d contact_at(int64_t t_ns) const override { return contact_->at(t_ns); }
  drivers::ContactSink& plant_sink() noexcept override { return contact_->history(); }
  void use_plant(bool plant, int64_t t_ns) noexcept override { contact_->use_plant(plant, t_ns); }
  std::string subject() const override { return rig_.subject().id; }
  std::string describe() const override {
    char b[160];
    std::snprintf(b, sizeof b, "sim rig: subject %s, %d setpoints, script period %.1f s, tau %.3f s",
                  rig_.subject().id.c_str(), settings_.setpoints, script_period_s_, rig_.tau_s());
    return b;
  }

 private:
  RigSettings settings_;
  double script_period_s_;
  std::shared_ptr<SwitchedContact> contact_;
  SimRig rig_;
};

}  // namespace

drivers::SimWorldKind rig_world_kind() {
  drivers::SimWorldKind k;
  k.check = [](const toml::table& t) { (void)parse_rig_settings(t); };
  k.make = [](const toml::table& t, int64_t t0_ns) -> std::unique_ptr<drivers::SimWorld> {
    const RigSettings s = parse_rig_settings(t);
    auto script = std::make_shared<ScriptedProfile>(s, t0_ns);
    const double period_s = script->duration_s();
    return std::make_unique<RigWorld>(s, std::move(script), period_s);
  };
  return k;
}

std::unique_ptr<drivers::SimWorld> make_rig_world(const RigSettings& s, std::shared_ptr<const ContactForce> script) {
  return std::make_unique<RigWorld>(s, std::move(script), 0.0);
}

}  // namespace nf::sim
