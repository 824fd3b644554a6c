// The prechecks of a calibration run (docs/calibration.md "Procedure"): each one's result
// into status.prechecks, in order; the first that fails ends the run `failed`.
#include <cstdio>
#include <string>

#include "daemon/runtime/calibration_run.h"
#include "common/error.h"

namespace nf::rt::calib {

namespace {

void check(RunContext& ctx, const char* name, bool ok, const std::string& detail) {
  ctx.set([&] { ctx.r.prechecks[name] = {{"ok", ok}, {"detail", detail}}; });
  if (!ok) throw Error(std::string("precheck ") + name + ": " + detail);
}

void check_estop(RunContext& ctx) {
  const CalibrationConfig& cfg = ctx.cfg;
  if (!cfg.estop_configured) {
    check(ctx, "estop", true, "no [estop] configured: stop with Ctrl-C / `nailforce calibrate stop`");
    return;
  }
  if (!ctx.estop) {
    std::string note;
    ctx.estop = haptic::open_estop(cfg.estop, &note);  // throws when required and absent
    ctx.path.set_estop_source(ctx.estop.get());
    check(ctx, "estop", true, ctx.estop ? "stop button " + haptic::vid_pid(cfg.estop) + " connected" : note);
  } else {
    check(ctx, "estop", !ctx.estop->active(),
          ctx.estop->active() ? "the stop button is pressed or unplugged" : "connected, released");
  }
}

void check_sensor(RunContext& ctx) {
  const int64_t age = ctx.clock.now_ns() - ctx.env.last_sample_t_ns();
  char d[96];
  std::snprintf(d, sizeof d, "newest sample %.1f ms old (limit %.0f ms)", 1e-6 * double(age), ctx.cfg.sensor_fresh_ms);
  check(ctx, "sensor", double(age) <= ctx.cfg.sensor_fresh_ms * 1e6, d);
}

// With the plate clear of the pad: settle_s for the tissue to relax, then the tare.
void settle_and_tare(RunContext& ctx) {
  const CalibrationConfig& cfg = ctx.cfg;
  ctx.wait_for([&] { return ctx.aborted(); }, 1e3 * cfg.settle_s, 10);
  if (ctx.aborted()) throw Error("stopped during the prechecks");
  const uint64_t g = ctx.env.tare_generation();
  ctx.env.request_tare(cfg.tare_samples);
  const bool tared = ctx.wait_for([&] { return ctx.env.tare_generation() != g; }, 5000, 5);
  check(ctx, "tare", tared,
        tared ? "tared with the plate clear (" + std::to_string(cfg.tare_samples) + " samples)"
              : "the tare did not complete within 5 s");
}

// The finger visible and registrable: >= 5 frames in 0.7 s, >= min_registered of them.
void check_finger(RunContext& ctx) {
  const uint64_t f0 = ctx.env.frames_processed(), u0 = ctx.env.frames_unregistered();
  ctx.wait_ms(700);
  const uint64_t nf = ctx.env.frames_processed() - f0, nu = ctx.env.frames_unregistered() - u0;
  const double frac = nf ? 1.0 - double(nu) / double(nf) : 0.0;
  char d[128];
  std::snprintf(d, sizeof d, "%llu of %llu recent frames registered (need %.0f%%)", (unsigned long long)(nf - nu),
                (unsigned long long)nf, 100 * ctx.cfg.min_registered);
  check(ctx, "finger", nf >= 5 && frac >= ctx.cfg.min_registered, d);
}

}  // namespace

void run_prechecks(RunContext& ctx) {
  check_estop(ctx);
  const bool streaming = ctx.env.camera_streaming();
  check(ctx, "camera", streaming, streaming ? "streaming" : "the camera is not streaming");
  check_sensor(ctx);
  settle_and_tare(ctx);
  check_finger(ctx);
  check(ctx, "device", ctx.path.state() == HapticPath::State::idle, "landed and free");
}

}  // namespace nf::rt::calib
