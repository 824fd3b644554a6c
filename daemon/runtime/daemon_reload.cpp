// nailforced: SIGHUP reload (daemon_impl.h, docs/daemon.md "Configuration").
#include "daemon/runtime/daemon_impl.h"

#include <sstream>

namespace nf::rt {

namespace {

// Dotted keys whose values differ between two parsed configuration files (added,
// removed or changed), in file order.
void diff_tables(const toml::table& a, const toml::table& b, const std::string& prefix,
                 std::vector<std::string>& out) {
  for (const auto& [k, v] : a) {
    const std::string key = prefix + std::string(k.str());
    const toml::node* o = b.get(k.str());
    if (o == nullptr) {
      out.push_back(key);
    } else if (v.is_table() && o->is_table()) {
      diff_tables(*v.as_table(), *o->as_table(), key + ".", out);
    } else if (!(toml::node_view<const toml::node>(&v) == toml::node_view<const toml::node>(o))) {
      out.push_back(key);
    }
  }
  for (const auto& [k, v] : b) {
    (void)v;
    if (!a.contains(k.str())) out.push_back(prefix + std::string(k.str()));
  }
}

// The value at a dotted key, as TOML ("(unset)" when absent), for log lines.
std::string shown(const toml::table& t, const std::string& dotted) {
  const toml::node_view<const toml::node> v = toml::node_view<const toml::node>(&t).at_path(dotted);
  if (!v) return "(unset)";
  std::ostringstream o;
  o << v;
  return o.str();
}

// What SIGHUP applies while running (docs/daemon.md "Configuration"), each key with how its
// value is taken into the configuration in use; every other key takes effect only at
// restart. One list: the keys reported as applied are the ones copied.
struct Reloadable {
  const char* key;
  void (*take)(DaemonConfig& in_use, const DaemonConfig& read);
};
#define NF_RELOADABLE(key, member) \
  Reloadable { key, [](DaemonConfig& a, const DaemonConfig& b) { a.member = b.member; } }
const std::vector<Reloadable>& reloadables() {
  static const std::vector<Reloadable> r = {
      NF_RELOADABLE("daemon.log_level", log_level),
      NF_RELOADABLE("estimator.model", estimator.model),
      NF_RELOADABLE("estimator.max_quality", estimator.max_quality),
      NF_RELOADABLE("estimator.max_gap_ms", estimator.max_gap_ms),
      NF_RELOADABLE("estimator.half_window_ms", estimator.half_window_ms),
      NF_RELOADABLE("estimator.coverage_wait_ms", estimator.coverage_wait_ms),
      NF_RELOADABLE("estimator.lag_compensation", estimator.lag_compensation),
      NF_RELOADABLE("server.client_queue", server.client_queue),
      NF_RELOADABLE("server.max_line_bytes", server.max_line_bytes),
      NF_RELOADABLE("server.status_interval_ms", server.status_interval_ms),
      NF_RELOADABLE("server.max_clients", server.max_clients),
      NF_RELOADABLE("recorder.flush_interval_ms", recorder.flush_interval_ms),
      NF_RELOADABLE("recorder.deflate", recorder.deflate),
      NF_RELOADABLE("recorder.session_dir", recorder.session_dir),
  };
  return r;
}
#undef NF_RELOADABLE

const std::set<std::string>& reloadable_keys() {
  static const std::set<std::string> k = [] {
    std::set<std::string> s;
    for (const Reloadable& r : reloadables()) s.insert(r.key);
    return s;
  }();
  return k;
}

}  // namespace

void Daemon::Impl::reload() {
  NF_LOG_INFO("SIGHUP: reloading %s", cfg.source.string().c_str());
  const int64_t now = clock.now_ns();
  if (ready) {
    char buf[96];
    snprintf(buf, sizeof buf, "RELOADING=1\nMONOTONIC_USEC=%lld", (long long)(now / 1000));
    sd_notify(0, buf);
  }
  auto done = [&](const char* event, nlohmann::json extra) {
    last_reload_t_ns = now;
    if (ready) sd_notify(0, "READY=1");
    extra["type"] = "event";
    extra["event"] = event;
    server->broadcast(Topic::status, make_line(extra));
    recorder->event(now, extra);
    notify_status();
  };
  DaemonConfig n;
  try {
    n = load_config(cfg.source, sim_kind);
  } catch (const Error& e) {
    ++reloads_refused;
    last_reload_error = e.what();
    NF_LOG_ERR("reload refused, configuration unchanged: %s", e.what());
    return done("reload_refused", {{"message", last_reload_error}});
  }
  ++reloads;
  last_reload_error.clear();
  std::vector<std::string> changed, since_start;
  diff_tables(last_raw, n.raw, "", changed);
  diff_tables(start_raw, n.raw, "", since_start);
  const auto& live = reloadable_keys();

  // Applied now. Every reloadable setting is (re)applied; the log names what changed.
  if (n.estimator.model != cfg.estimator.model) {
    if (n.estimator.model.empty()) {
      model.set(nullptr);
      NF_LOG_INFO("reload: estimator.model = \"\": model unloaded");
    } else {
      try {
        model.set(load_model(n.estimator.model));
        NF_LOG_INFO("reload: estimator.model: model %s loaded", model.get()->id.c_str());
        recorder->event(now, {{"event", "model_load"}, {"model", model.get()->info()}});
      } catch (const Error& e) {
        NF_LOG_ERR("reload: estimator.model: %s (previous model kept)", e.what());
        last_reload_error = std::string("estimator.model: ") + e.what();
        n.estimator.model = cfg.estimator.model;
      }
    }
  }
  set_log_level(parse_level(n.log_level));
  estimator->set_tuning(n.estimator);
  server->set_limits(n.server.client_queue, n.server.max_line_bytes, n.server.max_clients);
  recorder->set_tuning(n.recorder.flush_interval_ms, n.recorder.deflate);
  for (const Reloadable& r : reloadables()) r.take(cfg, n);

  last_applied.clear();
  for (const auto& k : changed) {
    const std::string was = shown(last_raw, k), now_is = shown(n.raw, k);
    if (live.count(k)) {
      last_applied.push_back(k);
      NF_LOG_INFO("reload: %s = %s (was %s): applied%s", k.c_str(), now_is.c_str(), was.c_str(),
                  k == "recorder.deflate" || k == "recorder.session_dir" ? " from the next recording" : "");
    } else if (shown(start_raw, k) == now_is) {
      NF_LOG_INFO("reload: %s = %s: back to the value in use", k.c_str(), now_is.c_str());
    } else {
      NF_LOG_NOTICE("reload: %s = %s (in use: %s): cannot change while running; takes effect at restart",
                    k.c_str(), now_is.c_str(), shown(start_raw, k).c_str());
    }
  }
  restart_pending.clear();
  for (const auto& k : since_start)
    if (!live.count(k)) restart_pending.push_back(k);
  if (changed.empty()) NF_LOG_INFO("reload: no setting changed");
  last_raw = n.raw;
  done("reloaded", {{"applied", last_applied}, {"restart_pending", restart_pending},
                    {"error", last_reload_error.empty() ? nlohmann::json(nullptr) : nlohmann::json(last_reload_error)}});
}

}  // namespace nf::rt
