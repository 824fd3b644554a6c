// nailforced: the protocol's commands (docs/protocol.md). One table names each command,
// the socket it may come on and whether the hello lists it; it dispatches requests and
// produces the hello's command list, so the two cannot disagree.
#include "daemon/runtime/daemon_impl.h"

#include <algorithm>
#include <filesystem>

#include "common/time.h"

namespace nf::rt {

const std::vector<Command>& command_table() {
  using I = Daemon::Impl;
  // In the hello's order. subscribe, unsubscribe and ping are answered by the server.
  static const std::vector<Command> t = {
      {"subscribe", false, true, nullptr},
      {"unsubscribe", false, true, nullptr},
      {"status", false, true, &I::cmd_status},
      {"ping", false, true, nullptr},
      {"record_start", true, true, &I::cmd_record_start},
      {"record_stop", true, true, &I::cmd_record_stop},
      {"tare", true, true, &I::cmd_tare},
      {"model_load", true, true, &I::cmd_model_load},
      {"atlas_load", true, true, &I::cmd_atlas_load},
      {"atlas_reference", true, true, &I::cmd_atlas_reference},
      {"calibrate_start", true, true, &I::calibrate_command},
      {"calibrate_stop", true, true, &I::calibrate_command},
      {"calibrate_status", false, true, &I::cmd_calibrate_status},
      {"calibrate_clear", true, true, &I::calibrate_command},
      // Test hooks (refused unless control.test_hooks).
      {"debug_stall_control", true, false, &I::cmd_debug_stall_control},
      {"debug_calibrate_fault", true, false, &I::calibrate_command},
  };
  return t;
}

void Daemon::Impl::command(const Request& r) {
  const auto& table = command_table();
  const auto it = std::find_if(table.begin(), table.end(), [&](const Command& c) { return r.cmd == c.name; });
  if (it == table.end() || it->run == nullptr)
    return server->error(r.client, r.id, "unknown_command", "unknown command \"" + r.cmd + "\"");
  if (it->control_only) {
    if (r.socket != SocketKind::control)
      return server->error(r.client, r.id, "not_permitted",
                           "\"" + r.cmd + "\" is a control command: send it on the control socket");
    NF_LOG_INFO("control: %s (id %s) from pid %d uid %u gid %u", r.cmd.c_str(), r.id.dump().c_str(), int(r.cred.pid),
                unsigned(r.cred.uid), unsigned(r.cred.gid));
  }
  (this->*(it->run))(r);
}

void Daemon::Impl::cmd_status(const Request& r) {
    nlohmann::json st = status();
    if (r.body.contains("histograms")) {
      if (!r.body["histograms"].is_boolean())
        return server->error(r.client, r.id, "invalid_value", "\"histograms\" must be true or false");
      if (r.body["histograms"].get<bool>()) {
        const PeriodHistogram ph = control->histogram();
        const LatencyHistogram lh = control->latency_histogram();
        st["force"]["period_hist_us"] = sparse_bins(ph.bins.data(), ph.bins.size(), -PeriodHistogram::kHalfRange_us);
        st["force"]["wake_latency_hist_us"] = sparse_bins(lh.bins.data(), lh.bins.size(), 0);
      }
    }
    return server->reply(r.client, r.id, r.cmd, {{"status", st}});
}

void Daemon::Impl::cmd_calibrate_status(const Request& r) {
    if (!calibrator)
      return server->reply(r.client, r.id, r.cmd, {{"calibration", {{"enabled", false}, {"state", "idle"}}}});
    return server->reply(r.client, r.id, r.cmd, {{"calibration", calibrator->status()}});
}

// The reply to record_start / record_stop, sent from the main thread when the recorder
// has done it.
std::function<void(bool, const nlohmann::json&)> Daemon::Impl::recording_reply(const Request& r) {
  const uint64_t client = r.client;
  const nlohmann::json id = r.id;
  const std::string cmd = r.cmd;
  return [this, client, id, cmd](bool ok, const nlohmann::json& res) {
    mainq.post([this, client, id, cmd, ok, res] {
      if (ok) server->reply(client, id, cmd, {{"recording", res}});
      else server->error(client, id, res.value("code", "failed"), res.value("message", "failed"));
      notify_status();
    });
  };
}

void Daemon::Impl::cmd_record_start(const Request& r) {
  const auto& b = r.body;
  auto bad = [&](const std::string& msg) { server->error(r.client, r.id, "invalid_value", msg); };
    // A name the daemon makes up never collides ("-2", ...); a name given that exists is
    // refused below.
    std::string name = free_stem(cfg.recorder.session_dir, "session-" + compact_utc_timestamp(), {".h5"}) + ".h5";
    if (b.contains("name")) {
      const SessionName n = session_file_name(b["name"]);
      if (!n.ok) return bad(n.message);
      name = n.file;
    }
    nlohmann::json meta = nlohmann::json::object();
    if (b.contains("meta")) {
      if (!b["meta"].is_object()) return bad("\"meta\" must be a JSON object");
      meta = b["meta"];
    }
    if (!meta.contains("source")) meta["source"] = "nailforced";
    meta["recorded_by"] = {{"pid", r.cred.pid}, {"uid", r.cred.uid}};
    if (world) meta["subject"] = world->subject();
    std::error_code ec;
    std::filesystem::create_directories(cfg.recorder.session_dir, ec);
    if (ec)
      return server->error(r.client, r.id, "io_error",
                           cfg.recorder.session_dir.string() + ": cannot create the session directory: " + ec.message());
    const auto path = cfg.recorder.session_dir / name;
    if (std::filesystem::exists(path))
      return server->error(r.client, r.id, "exists",
                           path.string() + " already exists: a recording never overwrites a file (choose another name)");
    recorder->request_start(path, meta, recording_reply(r));
    return;
}

// A run in progress owns the recording and the sensor's bias: true, and the refusal sent.
bool Daemon::Impl::busy_calibrating(const Request& r) {
  if (!calibrator || !calibrator->active()) return false;
  server->error(r.client, r.id, "busy", "a calibration run is in progress: `nailforce calibrate stop` first");
  return true;
}

void Daemon::Impl::cmd_record_stop(const Request& r) {
  if (busy_calibrating(r)) return;
  recorder->request_stop(recording_reply(r));
}

void Daemon::Impl::cmd_tare(const Request& r) {
  if (busy_calibrating(r)) return;
  const auto& b = r.body;
  auto bad = [&](const std::string& msg) { server->error(r.client, r.id, "invalid_value", msg); };
    int n = 0;  // the sensor's default count
    if (b.contains("samples")) {
      if (!b["samples"].is_number_integer() || b["samples"] < 1 || b["samples"] > 100000)
        return bad("\"samples\" must be an integer 1..100000");
      n = b["samples"];
    }
    tares.push_back({r.client, r.id, sensor->tare_generation(), clock.now_ns() + 5'000'000'000});
    sensor->request_tare(n);
    return;
}

void Daemon::Impl::cmd_model_load(const Request& r) {
  const auto& b = r.body;
  auto bad = [&](const std::string& msg) { server->error(r.client, r.id, "invalid_value", msg); };
    if (!b.contains("path") || !b["path"].is_string() || b["path"].get_ref<const std::string&>().empty())
      return bad("\"path\" must be the model file's path");
    return load_model_async(r, b["path"]);
}

void Daemon::Impl::cmd_atlas_load(const Request& r) {
  const auto& b = r.body;
  auto bad = [&](const std::string& msg) { server->error(r.client, r.id, "invalid_value", msg); };
    if (!b.contains("path") || !b["path"].is_string() || b["path"].get_ref<const std::string&>().empty())
      return bad("\"path\" must be the direction atlas file's path (`nailforce atlas build`)");
    return load_atlas_async(r, b["path"]);
}

void Daemon::Impl::cmd_atlas_reference(const Request& r) {
  const auto& b = r.body;
  auto bad = [&](const std::string& msg) { server->error(r.client, r.id, "invalid_value", msg); };
  const uint64_t client = r.client;
  const nlohmann::json id = r.id;
    std::string subject;
    if (b.contains("subject")) {
      if (!b["subject"].is_string()) return bad("\"subject\" must be a string (the user's id in the atlas, or \"\")");
      subject = b["subject"];
    }
    if (atlas_path.empty())
      return server->error(r.client, r.id, "no_atlas",
                           "no direction atlas loaded: atlas_load or estimator.atlas first");
    const bool queued = estimator->request_reference(
        subject, [this, client, id](const std::string& err, const nlohmann::json& info) {
          mainq.post([this, client, id, err, info] {
            if (!err.empty()) {
              NF_LOG_WARN("atlas_reference: %s", err.c_str());
              return server->error(client, id, "failed", err);
            }
            atlas_reference = info;
            NF_LOG_INFO("atlas_reference: frame %s taken as the rest reference",
                        info.value("frame_id", nlohmann::json()).dump().c_str());
            recorder->event(clock.now_ns(), {{"event", "atlas_reference"}, {"reference", info}});
            server->reply(client, id, "atlas_reference", {{"reference", info}});
          });
        });
    if (!queued) return server->error(r.client, r.id, "busy", "a reference is already being taken");
    return;
}

void Daemon::Impl::cmd_debug_stall_control(const Request& r) {
  const auto& b = r.body;
  auto bad = [&](const std::string& msg) { server->error(r.client, r.id, "invalid_value", msg); };
    if (!cfg.control.test_hooks)
      return server->error(r.client, r.id, "not_permitted", "test hooks are off (control.test_hooks = false)");
    if (!b.contains("ms") || !b["ms"].is_number_integer() || b["ms"] < 1 || b["ms"] > 60000)
      return bad("\"ms\" must be an integer 1..60000");
    control->stall_for(int64_t(b["ms"].get<int>()) * 1'000'000);
    return server->reply(r.client, r.id, r.cmd, {{"stalled_ms", b["ms"]}});
}

// A file loaded off the main thread (HDF5 and matrices are slow), one at a time per kind:
// `load` runs on the loader thread and throws nf::Error naming the file; `use` runs on the
// main thread with the result and returns the reply's body.
template <class T, class Load, class Use>
void Daemon::Impl::load_async(const Request& r, const char* cmd, const std::string& path, bool& busy,
                              std::jthread& thread, Load load, Use use) {
  if (busy) return server->error(r.client, r.id, "busy", std::string(cmd) + ": one is already being loaded");
  busy = true;
  if (thread.joinable()) thread.join();
  const uint64_t client = r.client;
  const nlohmann::json id = r.id;
  thread = std::jthread([this, client, id, path, cmd, &busy, load, use] {
    std::shared_ptr<const T> v;
    std::string err;
    try {
      v = load(path);
    } catch (const std::exception& e) {
      err = e.what();
      if (err.find(path) == std::string::npos) err = path + ": " + err;
    }
    mainq.post([this, client, id, v, err, path, cmd, &busy, use] {
      busy = false;
      if (!v) {
        NF_LOG_ERR("%s %s: %s", cmd, path.c_str(), err.c_str());
        return server->error(client, id, "failed", err);
      }
      server->reply(client, id, cmd, use(v));
    });
  });
}

void Daemon::Impl::load_model_async(const Request& r, const std::string& path) {
  load_async<LoadedModel>(
      r, "model_load", path, loader_busy, loader, [](const std::string& p) { return load_model(p); },
      [this, path](const std::shared_ptr<const LoadedModel>& m) {
        model.set(m);
        NF_LOG_INFO("model %s loaded from %s", m->id.c_str(), path.c_str());
        recorder->event(clock.now_ns(), {{"event", "model_load"}, {"model", m->info()}});
        notify_status();
        return nlohmann::json{{"model", m->info()}};
      });
}

void Daemon::Impl::load_atlas_async(const Request& r, const std::string& path) {
  load_async<direction::Atlas>(
      r, "atlas_load", path, atlas_loader_busy, atlas_loader,
      [](const std::string& p) {
        probe_file("atlas", p);
        return std::make_shared<const direction::Atlas>(direction::read_atlas(p));
      },
      [this, path](const std::shared_ptr<const direction::Atlas>& a) {
        estimator->set_atlas(a);
        atlas_path = path;
        nlohmann::json info = {{"path", path},
                               {"resolution", a->resolution()},
                               {"training_subjects", a->training_subjects},
                               {"classes", direction::kClassNames}};
        NF_LOG_INFO("direction atlas loaded from %s (N = %d)", path.c_str(), a->resolution());
        recorder->event(clock.now_ns(), {{"event", "atlas_load"}, {"atlas", info}});
        return nlohmann::json{{"atlas", info}};
      });
}

void Daemon::Impl::calibrate_command(const Request& r) {
  if (!calibrator)
    return server->error(r.client, r.id, "not_available",
                         "no haptic device is configured ([haptic] in the daemon's file): calibration is off");
  const auto& b = r.body;
  if (r.cmd == "calibrate_start") {
    try {
      nlohmann::json res = calibrator->start(b);
      NF_LOG_INFO("calibrate_start: subject %s, %s", res.value("subject", "").c_str(), res.value("estimate", "").c_str());
      return server->reply(r.client, r.id, r.cmd, res);
    } catch (const CalError& e) {
      return server->error(r.client, r.id, e.code, e.message);
    } catch (const std::exception& e) {
      return server->error(r.client, r.id, "failed", e.what());
    }
  }
  if (r.cmd == "calibrate_stop") return server->reply(r.client, r.id, r.cmd, calibrator->stop());
  if (r.cmd == "calibrate_clear") {
    const uint64_t client = r.client;
    const nlohmann::json id = r.id;
    return calibrator->clear([this, client, id](bool ok, const nlohmann::json& res) {
      if (ok) server->reply(client, id, "calibrate_clear", res);
      else server->error(client, id, res.value("code", "failed"), res.value("message", "failed"));
    });
  }
  if (r.cmd == "debug_calibrate_fault") {
    if (!cfg.control.test_hooks)
      return server->error(r.client, r.id, "not_permitted", "test hooks are off (control.test_hooks = false)");
    const std::string f = b.contains("fault") && b["fault"].is_string() ? b["fault"].get<std::string>() : "";
    if (f == "exception") {
      calibrator->inject_exception();
      return server->reply(r.client, r.id, r.cmd, {{"fault", f}});
    }
    if (f == "sensor_dropout") {
      if (!b.contains("ms") || !b["ms"].is_number_integer() || b["ms"] < 1 || b["ms"] > 60000)
        return server->error(r.client, r.id, "invalid_value", "\"ms\" must be an integer 1..60000");
      control->drop_samples_for(int64_t(b["ms"].get<int>()) * 1'000'000);
      return server->reply(r.client, r.id, r.cmd, {{"fault", f}, {"ms", b["ms"]}});
    }
    if (f == "camera_stall") {  // every camera frame of the next N ms is dropped before the estimator
      if (!b.contains("ms") || !b["ms"].is_number_integer() || b["ms"] < 1 || b["ms"] > 60000)
        return server->error(r.client, r.id, "invalid_value", "\"ms\" must be an integer 1..60000");
      camera_mute_until_ns.store(clock.now_ns() + int64_t(b["ms"].get<int>()) * 1'000'000);
      return server->reply(r.client, r.id, r.cmd, {{"fault", f}, {"ms", b["ms"]}});
    }
    return server->error(r.client, r.id, "invalid_value",
                         "\"fault\" must be \"exception\", \"sensor_dropout\" or \"camera_stall\"");
  }
  return server->error(r.client, r.id, "unknown_command", "unknown command \"" + r.cmd + "\"");
}

}  // namespace nf::rt
