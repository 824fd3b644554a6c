#include "drivers/camera/camera.h"

#include <algorithm>
#include <map>
#include <mutex>

#include "common/error.h"

namespace nf::camera {

// Link anchors: referencing them keeps each backend's object file (and its registration)
// in a binary linked against the static library.
extern const bool kCameraAnchor_aravis;
extern const bool kCameraAnchor_v4l2;
extern const bool kCameraAnchor_sim;
extern const bool kCameraAnchor_replay;

namespace {
struct Registered {
  CameraFactory make = nullptr;
  CameraSettingsCheck check = nullptr;
};
std::map<std::string, Registered, std::less<>>& registry() {
  static std::map<std::string, Registered, std::less<>> r;
  return r;
}
std::mutex& registry_mu() {
  static std::mutex m;
  return m;
}
void touch_anchors() {
  static volatile bool sink = kCameraAnchor_aravis && kCameraAnchor_v4l2 && kCameraAnchor_sim && kCameraAnchor_replay;
  (void)sink;
}
}  // namespace

bool register_camera(const char* name, CameraFactory factory, CameraSettingsCheck check) {
  std::lock_guard lock(registry_mu());
  registry()[name] = Registered{factory, check};
  return true;
}

std::vector<std::string> camera_backends() {
  touch_anchors();
  std::lock_guard lock(registry_mu());
  std::vector<std::string> names;
  for (const auto& [k, v] : registry()) names.push_back(k);
  return names;
}

namespace {
const Registered* lookup(std::string_view name) {
  touch_anchors();
  std::lock_guard lock(registry_mu());
  auto it = registry().find(name);
  return it != registry().end() ? &it->second : nullptr;
}
std::string backend_list() {
  std::string known;
  for (const std::string& n : camera_backends()) known += (known.empty() ? "" : ", ") + n;
  return known;
}
const Registered& find_backend(std::string_view name) {
  const Registered* r = lookup(name);
  if (r == nullptr)
    throw Error("camera.backend = \"" + std::string(name) + "\": expected one of " + backend_list());
  return *r;
}
}  // namespace

std::unique_ptr<Camera> make_camera(std::string_view name, const toml::table& settings,
                                    const CameraDeps& deps) {
  return find_backend(name).make(settings, deps);
}

void check_camera_settings(std::string_view name, const toml::table& settings) {
  find_backend(name).check(settings);
}

void check_camera_config(const toml::table& camera_table) {
  const toml::node* b = camera_table.get("backend");
  if (b == nullptr || !b->is_string())
    throw Error("camera.backend: expected a backend name (one of the [camera.<name>] tables)");
  const std::string selected = b->as_string()->get();
  if (!camera_table.contains(selected)) check_camera_settings(selected, toml::table{});  // all defaults
  for (const auto& [k, v] : camera_table) {
    const std::string key(k.str());
    if (key == "backend") continue;
    if (lookup(key) == nullptr)
      throw Error("camera." + key + ": unknown key (expected backend and [camera.<backend>] tables for " +
                  backend_list() + ")");
    if (!v.is_table()) throw Error("camera." + key + ": expected a table of settings");
    check_camera_settings(key, *v.as_table());
  }
}

std::unique_ptr<Camera> make_camera_from_config(const toml::table& camera_table,
                                                const CameraDeps& deps) {
  const toml::node* b = camera_table.get("backend");
  if (b == nullptr || !b->is_string())
    throw Error("camera.backend: expected a backend name (one of the [camera.<name>] tables)");
  const std::string name = b->as_string()->get();
  static const toml::table kEmpty;
  const toml::node* t = camera_table.get(name);
  if (t != nullptr && !t->is_table())
    throw Error("camera." + name + ": expected a table of settings");
  return make_camera(name, t != nullptr ? *t->as_table() : kEmpty, deps);
}

}  // namespace nf::camera
