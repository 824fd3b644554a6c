// Haptic closed loop on the sim plant (500 Hz, explicit dt; simulated time, so the figures
// do not depend on the machine), and the real cost of the control path per tick.
//
//   BM_StepResponse    1 N steps along ±x, ±y, ±z across the friction cone (cone_step_cases):
//                      98% settling time and overshoot of the true contact force, median and
//                      max over the steps, per axis and overall. Issue 8: ≤ 200 ms, ≤ 10%.
//   BM_HoldTracking    the 002 trajectory (0.1 s ramp, 0.4 s hold) on 1 N grids: RMS of
//                      |f_true − f_d| over each hold, median and max. Issue 8: ≤ 50 mN.
//   BM_ControlPath     Controller::step + Supervisor::step, one tick: wall ns.
//   BM_PlantStep       SimPlant::step of 2 ms (20 substeps of 0.1 ms): wall ns.
#include <cstdio>
#include <vector>

#include <benchmark/benchmark.h>

#include "control/sim_loop.h"

namespace nf::haptic {
namespace {

void BM_StepResponse(benchmark::State& state) {
  const SimLoopSettings s;
  const TrajectorySettings cone;  // mu 0.8, fz 1..8 N, fs_max 3 N
  const auto cases = cone_step_cases(cone);
  std::vector<StepResponse> r;
  for (auto _ : state) {
    r = measure_steps(s, cases);
    benchmark::DoNotOptimize(r.data());
  }
  std::vector<double> settle, over, settle_axis[3], over_axis[3];
  int unsettled = 0;
  for (const StepResponse& x : r) {
    settle.push_back(1e3 * x.settling_s);
    over.push_back(100 * x.overshoot);
    settle_axis[x.axis].push_back(1e3 * x.settling_s);
    over_axis[x.axis].push_back(100 * x.overshoot);
    unsettled += !x.settled;
  }
  state.counters["steps"] = static_cast<double>(r.size());
  state.counters["unsettled"] = unsettled;
  state.counters["settle_med_ms"] = median(settle);
  state.counters["settle_max_ms"] = max_of(settle);
  state.counters["over_med_pct"] = median(over);
  state.counters["over_max_pct"] = max_of(over);
  for (int a = 0; a < 3; ++a) {
    const std::string ax(1, "xyz"[a]);
    state.counters["settle_max_ms_" + ax] = max_of(settle_axis[a]);
    state.counters["over_max_pct_" + ax] = max_of(over_axis[a]);
  }
}
BENCHMARK(BM_StepResponse)->Unit(benchmark::kMillisecond)->Iterations(1);

void BM_HoldTracking(benchmark::State& state) {
  const SimLoopSettings s;
  TrajectorySettings t;
  t.grid = state.range(0) == 0 ? "cartesian" : "cylindrical";
  t.df_n = 1.0;
  t.theta_step_deg = 60;
  t.ramp_rate_max_n_per_s = s.controller.setpoint_rate_n_per_s;
  const Trajectory traj = make_calibration_trajectory(t);
  HoldTracking h;
  for (auto _ : state) {
    h = measure_holds(s, traj);
    benchmark::DoNotOptimize(h.rms_n.data());
  }
  std::vector<double> rms, peak;
  for (double v : h.rms_n) rms.push_back(1e3 * v);
  for (double v : h.max_abs_n) peak.push_back(1e3 * v);
  state.SetLabel(t.grid);
  state.counters["holds"] = static_cast<double>(rms.size());
  state.counters["rms_med_mN"] = median(rms);
  state.counters["rms_max_mN"] = max_of(rms);
  state.counters["peak_med_mN"] = median(peak);
}
BENCHMARK(BM_HoldTracking)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->Iterations(1);

void BM_ControlPath(benchmark::State& state) {
  const SimLoopSettings s;
  // Velocities, positions and sensor noise recorded from the closed loop holding a force;
  // the force itself is closed through a one-line first-order plant (a few ns), so the
  // controller and supervisor see a live loop and no rule trips.
  SimLoop loop(s);
  loop.engage(false);
  approach(loop, Eigen::Vector3d(1, 0.5, 4));
  struct In {
    Eigen::Vector3d noise, velocity, position;
  };
  std::vector<In> ins;
  for (int i = 0; i < 1024; ++i) {
    const LoopTick& t = loop.step(Eigen::Vector3d(1, 0.5, 4));
    ins.push_back({t.measured - t.contact, loop.plant().reading().velocity_mps, loop.plant().reading().position_m});
  }
  Controller c(s.controller);
  Supervisor sup(s.supervisor);
  c.engage(false);
  sup.reset(0);
  Eigen::Vector3d force(0, 0, 0);
  int64_t t_ns = 0;
  size_t k = 0;
  auto tick = [&](const Eigen::Vector3d& desired) {
    const In& in = ins[k++ & 1023];
    t_ns += 2'000'000;
    SupervisorInput si;
    si.t_ns = t_ns;
    si.measured_n = force + in.noise;
    si.command_n = c.step(0.002, desired, si.measured_n, in.velocity);
    si.measured_t_ns = t_ns;
    si.position_m = in.position;
    sup.heartbeat(t_ns);
    const SupervisorOutput out = sup.step(si);
    force += 0.2 * (out.command_n - force);
    return out;
  };
  for (int i = 0; i < 500; ++i) tick({0, 0, 4});  // press first, then shear
  for (int i = 0; i < 500; ++i) tick({1, 0.5, 4});
  for (auto _ : state) {
    const SupervisorOutput out = tick({1 + 0.5 * static_cast<double>((k >> 8) & 1), 0.5, 4});  // 0.5 N square wave
    benchmark::DoNotOptimize(out);
  }
  if (sup.state() != Supervisor::State::running) state.SkipWithError(sup.reason_text());
}
BENCHMARK(BM_ControlPath);

void BM_PlantStep(benchmark::State& state) {
  SimPlant p{PlantSettings{}};
  p.engage();
  double k = 0;
  for (auto _ : state) {
    const PlantReading& r = p.step(0.002, Eigen::Vector3d(0.5, 0.2, 3 + 0.5 * std::sin(k += 0.01)));
    benchmark::DoNotOptimize(r.force_n.data());
  }
}
BENCHMARK(BM_PlantStep);

}  // namespace
}  // namespace nf::haptic

BENCHMARK_MAIN();
