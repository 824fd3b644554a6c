// The factory: backend name -> settings parser + constructor.
#include "drivers/haptic/haptic_device.h"

#include "common/settings.h"
#include "drivers/haptic/mlhi_settings.h"
#include "drivers/haptic/sim_device.h"
#include "common/error.h"
#ifdef NF_HAVE_MLHI
#include "drivers/haptic/mlhi_device.h"
#endif

namespace nf::haptic {

const char* to_string(DeviceStatus s) noexcept {
  switch (s) {
    case DeviceStatus::ok: return "ok";
    case DeviceStatus::fault: return "fault";
    case DeviceStatus::not_engaged: return "not_engaged";
    case DeviceStatus::io_error: return "io_error";
  }
  return "?";
}

namespace {

Clock& clock_of(const HapticEnv& env) {
  static MonotonicClock mono;
  return env.clock ? *env.clock : mono;
}

}  // namespace

const std::vector<std::string>& haptic_backends() {
  static const std::vector<std::string> names = {
      "sim",
#ifdef NF_HAVE_MLHI
      "mlhi",
#endif
  };
  return names;
}

bool haptic_backend_built(std::string_view name) {
  for (const std::string& n : haptic_backends())
    if (n == name) return true;
  return false;
}

namespace {

[[noreturn]] void refuse_mlhi_unbuilt() {
  throw Error(
      "haptic.backend = \"mlhi\": this build has no mlhi (Maglev) backend: reconfigure with "
      "-DNF_MLHI_SDK=<path to the Maglev SDK, holding include/ml_api.h and lib/> and rebuild "
      "(docs/haptic.md)");
}

[[noreturn]] void refuse_unknown(std::string_view name) {
  std::string known;
  for (const char* n : {"sim", "mlhi"}) known += (known.empty() ? "\"" : ", \"") + std::string(n) + "\"";
  throw Error("haptic.backend = \"" + std::string(name) + "\": expected one of " + known);
}

}  // namespace

std::unique_ptr<HapticDevice> make_haptic_device(std::string_view name, const toml::table& settings,
                                                 const HapticEnv& env) {
  const std::string prefix = "haptic." + std::string(name);
  if (name == "sim") return std::make_unique<SimHapticDevice>(parse_plant_settings(settings, prefix), clock_of(env));
  if (name == "mlhi") {
#ifdef NF_HAVE_MLHI
    return std::make_unique<MlhiDevice>(parse_mlhi_settings(settings, prefix));
#else
    refuse_mlhi_unbuilt();
#endif
  }
  refuse_unknown(name);
}

void check_haptic_settings(std::string_view name, const toml::table& settings) {
  const std::string prefix = "haptic." + std::string(name);
  if (name == "sim") {
    (void)parse_plant_settings(settings, prefix);
  } else if (name == "mlhi") {
    (void)parse_mlhi_settings(settings, prefix);
    if (!haptic_backend_built(name)) refuse_mlhi_unbuilt();
  } else {
    refuse_unknown(name);
  }
}

std::unique_ptr<HapticDevice> make_haptic_device(const toml::table& haptic, const HapticEnv& env) {
  Settings tb(haptic, "haptic");
  const std::string backend = tb.choice("backend", "sim", {"sim", "mlhi"});
  // [haptic] also holds the controller's and supervisor's tables; only ours is read here.
  return make_haptic_device(backend, tb.table(backend), env);
}

}  // namespace nf::haptic
