// nailforced: the status JSON, sd_notify and the 20 ms timer (daemon_impl.h).
#include "daemon/runtime/daemon_impl.h"

#include <sys/resource.h>
#include <systemd/sd-daemon.h>
#include <unistd.h>

#include <cmath>
#include <fstream>

namespace nf::rt {

namespace {

nlohmann::json num_or_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); }

// docs/protocol.md "prediction": `direction`.
nlohmann::json direction_json(const DirectionOutput& d) {
  nlohmann::json o = {{"ok", d.ok},
                      {"label", d.ok ? nlohmann::json(direction::class_name(d.label)) : nlohmann::json(nullptr)},
                      {"decided", d.decided >= 0 ? nlohmann::json(direction::class_name(d.decided))
                                                 : nlohmann::json(nullptr)}};
  if (d.ok) {
    nlohmann::json p = nlohmann::json::object();
    for (int k = 0; k < direction::kClasses; ++k) p[direction::class_name(k)] = d.probabilities[size_t(k)];
    o["probabilities"] = p;
  } else {
    o["probabilities"] = nullptr;
    o["reason"] = d.failure;
  }
  return o;
}

long rss_kb() {
  std::ifstream f("/proc/self/statm");
  long pages_total = 0, pages_rss = 0;
  f >> pages_total >> pages_rss;
  return pages_rss * (sysconf(_SC_PAGESIZE) / 1024);
}

double cpu_s() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_utime.tv_sec + u.ru_stime.tv_sec) + 1e-6 * double(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

}  // namespace

nlohmann::json prediction_json(const FrameResult& r) {
  nlohmann::json j = {{"type", "prediction"},
                      {"seq", r.seq},
                      {"frame_id", r.frame_id},
                      {"frame_t_ns", r.frame_t_ns},
                      {"delivered_t_ns", r.delivered_t_ns},
                      {"publish_t_ns", r.publish_t_ns},
                      {"exposure_us", r.exposure_us},
                      {"model_id", r.model_id.empty() ? nlohmann::json(nullptr) : nlohmann::json(r.model_id)}};
  if (r.predicted()) {
    j["force"] = {r.force[0], r.force[1], r.force[2]};
    nlohmann::json cov = nlohmann::json::array();
    for (int i = 0; i < 3; ++i)
      for (int k = 0; k < 3; ++k) cov.push_back(num_or_null(r.cov(i, k)));
    j["cov"] = cov;
    j["quality"] = num_or_null(r.quality);
    j["lag_compensated"] = r.lag_compensated;
    j["force_raw"] = r.lag_compensated ? nlohmann::json{r.force_raw[0], r.force_raw[1], r.force_raw[2]}
                                       : nlohmann::json(nullptr);
  } else {
    j["force"] = nullptr;
    j["cov"] = nullptr;
    j["quality"] = nullptr;
    j["failure"] = r.failure;
  }
  j["flags"] = {{"frame_ok", bool(r.flags & kFlagFrameOk)},       {"covered", bool(r.flags & kFlagCovered)},
                {"model", bool(r.flags & kFlagModel)},            {"registered", bool(r.flags & kFlagRegistered)},
                {"in_range", bool(r.flags & kFlagInRange)},       {"residual_ok", bool(r.flags & kFlagResidualOk)},
                {"usable", bool(r.flags & kFlagUsable)}};
  if (r.direction.present) j["direction"] = direction_json(r.direction);
  const auto& w = r.paired.mean.w;
  j["measured"] = {{"force", {w[0], w[1], w[2]}},
                   {"torque", {w[3], w[4], w[5]}},
                   {"n_samples", r.paired.n_samples},
                   {"covered", r.paired.covered}};
  return j;
}

nlohmann::json sparse_bins(const uint64_t* bins, size_t n, int offset) {
  nlohmann::json a = nlohmann::json::array();
  for (size_t i = 0; i < n; ++i)
    if (bins[i] != 0) a.push_back({int(i) + offset, bins[i]});
  return a;
}

nlohmann::json Daemon::Impl::status() {
  const auto cs = camera->status();
  const auto fc = sensor->counters();
  const auto m = model.get();
  const int64_t now = clock.now_ns();
  return {{"type", "status"},
          {"state", state},
          {"t_ns", now},
          {"uptime_s", double(now - start_ns) * 1e-9},
          {"model", m ? m->info() : nlohmann::json(nullptr)},
          {"direction", {{"atlas", atlas_path.empty() ? nlohmann::json(nullptr) : nlohmann::json(atlas_path)},
                         {"reference", atlas_reference}}},
          {"recording", recorder->info().to_json()},
          {"session_dir", cfg.recorder.session_dir.string()},
          {"camera",
           {{"backend", camera->backend()},
            {"link", camera::to_string(cs.state)},
            {"delivered", cs.counters.delivered},
            {"incomplete", cs.counters.incomplete},
            {"pool_drops", cs.counters.pool_drops},
            {"queue_drops", frames->drops()},
            {"disconnects", cs.counters.disconnects},
            {"last_error", cs.last_error}}},
          {"force",
           {{"backend", sensor->info().backend},
            {"samples", control->samples()},
            {"timeouts", control->timeouts()},
            {"stale_reads", control->stale_reads()},
            {"lost", fc.lost},
            {"stale_episodes", fc.stale},
            {"ring_drops", ring_est->drops()},
            {"tare_generation", sensor->tare_generation()},
            {"scheduling", control->scheduling()},
            {"period_jitter_us", [&] {
               const PeriodHistogram h = control->histogram();
               return nlohmann::json{{"n", h.count}, {"median", h.abs_quantile_us(0.5)},
                                     {"p99", h.abs_quantile_us(0.99)}, {"max", double(h.max_abs_ns) / 1000.0}};
             }()},
            {"wake_latency_us", [&] {
               const LatencyHistogram h = control->latency_histogram();
               return nlohmann::json{{"n", h.count}, {"median", h.quantile_us(0.5)},
                                     {"p99", h.quantile_us(0.99)}, {"max", double(h.max_ns) / 1000.0}};
             }()},
            {"memory_locked", memory_lock.ok},
            {"memory_lock", memory_lock.describe()}}},
          {"estimator",
           {{"frames", estimator->frames()},
            {"predicted", estimator->predicted()},
            {"uncovered", estimator->uncovered()},
            {"unregistered", estimator->unregistered()},
            {"published", published}}},
          {"clients",
           {{"data", server->clients(SocketKind::data)},
            {"control", server->clients(SocketKind::control)},
            {"dropped_messages", server->dropped_total()},
            {"socket_activated", server->socket_activated()}}},
          {"config",
           {{"source", cfg.source.string()},
            {"reloads", reloads},
            {"reloads_refused", reloads_refused},
            {"last_reload_t_ns", last_reload_t_ns},
            {"last_reload_error", last_reload_error},
            {"last_applied", last_applied},
            {"restart_pending", restart_pending}}},
          {"process", {{"rss_kb", rss_kb()}, {"cpu_s", cpu_s()}}},
          {"calibration", calibrator ? calibrator->status() : nlohmann::json(nullptr)}};
}

void Daemon::Impl::notify_status() {
  const auto m = model.get();
  const auto ri = recorder->info();
  char buf[512];
  snprintf(buf, sizeof buf, "STATUS=%s; model %s; %s; %llu frames; %d clients", state.c_str(),
           m ? m->id.c_str() : "none", ri.active ? ("recording " + ri.path).c_str() : "not recording",
           (unsigned long long)estimator->frames(), int(server->clients(SocketKind::data) + server->clients(SocketKind::control)));
  // Update STATUS= only when the line's content changes (frame count excluded).
  std::string key = state + (m ? m->id : "") + (ri.active ? ri.path : "");
  if (key != last_status_line) {
    last_status_line = key;
    sd_notify(0, buf);
  }
}

void Daemon::Impl::on_timer() {
  uint64_t ticks;
  ssize_t r = ::read(tfd.get(), &ticks, sizeof ticks);
  (void)r;
  const int64_t now = clock.now_ns();
  if (calibrator) calibrator->on_timer(now);  // the supervisor's main-thread heartbeat
  if (preview) preview->set_wanted(server->subscribers(Topic::frames) > 0);
  // READY=1 once streaming: force samples flowing and the first frame published.
  if (!ready && control->samples() > 0 && published > 0) {
    ready = true;
    state = "streaming";
    notify_status();  // STATUS=streaming before READY=1: whoever sees READY sees the state
    sd_notify(0, "READY=1");
    NF_LOG_INFO("streaming: READY (control %s)", control->scheduling().c_str());
  }
  // Watchdog: ping only while the control thread's heartbeat advances.
  const uint64_t hb = control->heartbeat();
  if (hb != last_heartbeat) {
    last_heartbeat = hb;
    last_heartbeat_change_ns = now;
    if (stalled) {
      stalled = false;
      NF_LOG_NOTICE("control thread heartbeat resumed");
      state = ready ? "streaming" : "starting";
      notify_status();
    }
  } else if (!stalled && now - last_heartbeat_change_ns > 100'000'000) {
    stalled = true;
    NF_LOG_ERR("control thread heartbeat stalled for %lld ms: watchdog pings withheld",
               (long long)((now - last_heartbeat_change_ns) / 1'000'000));
    state = "stalled";
    notify_status();
  }
  if (watchdog_usec && !stalled && now - last_ping_ns >= int64_t(watchdog_usec) * 1000 / 4) {
    sd_notify(0, "WATCHDOG=1");
    last_ping_ns = now;
  }
  // Tare completion.
  for (auto it = tares.begin(); it != tares.end();) {
    const uint64_t g = sensor->tare_generation();
    if (g > it->generation_before) {
      const auto b = sensor->bias();
      server->reply(it->client, it->id, "tare", {{"tare_generation", g}, {"bias", b}});
      recorder->event(now, {{"event", "tare"}, {"generation", g}, {"bias", b}});
      it = tares.erase(it);
    } else if (now > it->deadline_ns) {
      server->error(it->client, it->id, "timeout", "tare did not complete within 5 s (is the sensor delivering samples?)");
      it = tares.erase(it);
    } else {
      ++it;
    }
  }
  if (now - last_status_ns >= int64_t(cfg.server.status_interval_ms) * 1'000'000) {
    last_status_ns = now;
    if (server->subscribers(Topic::status) > 0) server->broadcast(Topic::status, make_line(status()));
    notify_status();
  }
}

}  // namespace nf::rt
