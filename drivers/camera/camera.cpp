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
#ifdef NF_CAMERA_HAVE_REPLAY
extern const bool kCameraAnchor_replay;
#endif

namespace {
std::map<std::string, CameraFactory, std::less<>>& registry() {
  static std::map<std::string, CameraFactory, std::less<>> r;
  return r;
}
std::mutex& registry_mu() {
  static std::mutex m;
  return m;
}
void touch_anchors() {
  static volatile bool sink = kCameraAnchor_aravis && kCameraAnchor_v4l2 && kCameraAnchor_sim
#ifdef NF_CAMERA_HAVE_REPLAY
                              && kCameraAnchor_replay
#endif
      ;
  (void)sink;
}
}  // namespace

bool register_camera(const char* name, CameraFactory factory) {
  std::lock_guard lock(registry_mu());
  registry()[name] = factory;
  return true;
}

std::vector<std::string> camera_backends() {
  touch_anchors();
  std::lock_guard lock(registry_mu());
  std::vector<std::string> names;
  for (const auto& [k, v] : registry()) names.push_back(k);
  return names;
}

std::unique_ptr<Camera> make_camera(std::string_view name, const toml::table& settings,
                                    const CameraDeps& deps) {
  touch_anchors();
  CameraFactory f = nullptr;
  {
    std::lock_guard lock(registry_mu());
    auto it = registry().find(name);
    if (it != registry().end()) f = it->second;
  }
  if (f == nullptr) {
    std::string known;
    for (const std::string& n : camera_backends()) known += (known.empty() ? "" : ", ") + n;
    throw Error("camera.backend = \"" + std::string(name) + "\": expected one of " + known);
  }
  return f(settings, deps);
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
