#!/usr/bin/env python3
"""`nailforce calibrate` end to end on the sim rig (issue 8, docs/calibration.md): the real
daemon, its real sockets and the real CLI, the simulated maglev plant pressing the
simulated finger. python3 stdlib unittest.
Over 500 lines: one method per CTest entry (nailforced_calibrate_<name>), one shared rig.

    test_calibrate.py NAILFORCED NAILFORCE SOURCE_DIR [unittest args]

Timing figures are printed, never asserted against the wall clock: the bounds below are in
the control thread's own tick times (the supervisor's ramp is computed on them).
"""
import csv
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import unittest
import warnings

warnings.simplefilter("ignore", ResourceWarning)

NAILFORCED, NAILFORCE, SRC = sys.argv[1:4]
del sys.argv[1:4]
PY = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else sys.executable  # Debian's h5py

# A coarse run: 24 grid points (ΔF 2 N) + 6 validation points, 0.1 s ramp + 0.5 s hold.
COARSE = ["--df", "2", "--hold", "0.5", "--validation-points", "6"]


sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nftest  # noqa: E402


def Client(path, timeout=15):
    return nftest.Client(path, timeout)


def write_config(d, extra=""):
    # The control thread SCHED_FIFO as on the rig (as root): a starved SCHED_OTHER thread's
    # long ticks trip the supervisor under a loaded CI box (docs/calibration.md).
    return nftest.sim_config(SRC, d, extra=extra, fifo=True)


class Base(unittest.TestCase):
    def setUp(self):
        self.d = tempfile.mkdtemp(prefix="nfcal-", dir="/tmp")
        self.procs = []
        self.logs = []

    def tearDown(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        if self._outcome_failed():
            for l in self.logs:
                with open(l) as f:
                    print(f"---- {l}\n" + f.read()[-6000:], file=sys.stderr)
        if os.environ.get("NF_KEEP_TEST_DIR"):
            print(f"kept {self.d}", file=sys.stderr)
        else:
            shutil.rmtree(self.d, ignore_errors=True)

    def _outcome_failed(self):
        res = getattr(self, "_outcome", None)
        if res is None:
            return False
        errs = getattr(res, "errors", None) or getattr(getattr(res, "result", None), "errors", [])
        return any(e[1] for e in errs) if errs else False

    def start(self, extra="", wrap=()):
        # wrap: nftest.small_tmpfs_wrap's prefix (a full or read-only session directory).
        cfg = write_config(self.d, extra)
        log = os.path.join(self.d, f"daemon{len(self.procs)}.log")
        self.logs.append(log)
        p = subprocess.Popen([*wrap, NAILFORCED, "--config", cfg], stdout=open(log, "w"), stderr=subprocess.STDOUT)
        self.procs.append(p)
        self.data = os.path.join(self.d, "run", "data.sock")
        self.control = os.path.join(self.d, "run", "control.sock")
        t0 = time.time()
        while time.time() - t0 < 30:
            self.assertIsNone(p.poll(), "nailforced exited")
            try:
                c = Client(self.data)
                st = c.request(cmd="status")["status"]
                c.close()
                if st["state"] == "streaming":
                    return p
            except (FileNotFoundError, ConnectionRefusedError, socket.timeout):
                pass
            time.sleep(0.1)
        self.fail("not streaming")

    def cli(self, *args, timeout=120):
        return subprocess.run([NAILFORCE, *args, "--runtime-dir", os.path.join(self.d, "run")],
                              capture_output=True, text=True, timeout=timeout)

    def cal_status(self):
        c = Client(self.control)
        st = c.request(cmd="calibrate_status")["calibration"]
        c.close()
        return st

    def wait_for(self, pred, timeout=60, what="condition"):
        t0 = time.time()
        while time.time() - t0 < timeout:
            st = self.cal_status()
            if pred(st):
                return st
            time.sleep(0.1)
        self.fail(f"timed out waiting for {what}: {st}")

    def start_run(self, *args):
        r = self.cli("calibrate", "--subject", "S00", *COARSE, "--no-wait", *args)
        self.assertEqual(r.returncode, 0, r.stderr + r.stdout)
        return r

    def wait_running(self, setpoints=3):
        return self.wait_for(lambda s: s["state"] == "running" and s["setpoint"] >= setpoints,
                             what=f"running past setpoint {setpoints}")

    def wait_finished(self):
        return self.wait_for(lambda s: s["state"] in ("done", "stopped", "failed")
                             and s["supervisor"]["device"] != "engaged", what="the run to finish")

    def ticks(self, st):
        path = os.path.join(os.path.dirname(st["session"]), os.path.basename(st["session"])[:-3] + ".ticks.csv")
        with open(path) as f:
            return list(csv.DictReader(f))

    def assert_safe_stop(self, st, reason):
        s = st["last_stop"]
        self.assertIsNotNone(s, st)
        self.assertEqual(s["reason"], reason, s)
        # In control-tick time: the force is zero within ramp_down_s (0.1 s) + one tick and the
        # device lands on that tick.
        self.assertLessEqual(s["ramp_ms"], 102.5, s)
        self.assertLessEqual(s["landed_ms"], 102.5, s)
        self.assertEqual(st["supervisor"]["device"], "landed")
        self.assertTrue(st["supervisor"]["latched"])
        # The trace: the commanded force's norm never rises after the latch, and is zero from
        # latch + 100 ms on.
        norms = [(t[0], math.sqrt(t[1] ** 2 + t[2] ** 2 + t[3] ** 2)) for t in s["trace"] if t[0] >= 0]
        self.assertTrue(norms)
        for (_, a), (_, b) in zip(norms, norms[1:]):
            self.assertLessEqual(b, a + 1e-9)
        self.assertTrue(all(n == 0 for t, n in norms if t > 102.5), norms[-5:])
        print(f"\n{reason}: force zero {s['ramp_ms']:.1f} ms after the latch, landed {s['landed_ms']:.1f} ms "
              f"(from {norms[0][1]:.2f} N)", file=sys.stderr)


class CalibrateTest(Base):
    def test_coarse_run_end_to_end_model_live_and_predictions_track_truth(self):
        self.start()
        t0 = time.time()
        # With one break (after calibration setpoint 11 of 24): 1 s at the preload.
        r = self.cli("calibrate", "--subject", "S00", *COARSE, *os.environ.get("NF_BREAKS", "--breaks-every 12 --break 1").split(), timeout=150)
        dur = time.time() - t0
        self.assertEqual(r.returncode, 0, r.stderr + r.stdout)
        self.assertIn("model:", r.stdout)
        st = self.cal_status()
        self.assertEqual(st["state"], "done", st)
        self.assertEqual(st["setpoint"], st["setpoints"])
        self.assertEqual(st["setpoints"], 30)
        res = st["result"]
        self.assertTrue(os.path.exists(res["model"]))
        self.assertTrue(os.path.exists(res["report"]))
        self.assertGreaterEqual(res["calibration_frames"], 40, res)
        v = res["validation"]
        self.assertGreater(v["n"], 5)
        # The break: one rest segment, between calibration setpoints 11 and 12, of >= 1 s.
        rows = self.ticks(st)
        segs = []  # (phase, index, first t, last t)
        for row in rows:
            key = [row["phase"], int(row["index"])]
            if not segs or segs[-1][:2] != key:
                segs.append([*key, int(row["t_ns"]), int(row["t_ns"])])
            segs[-1][3] = int(row["t_ns"])
        rest = [i for i, sg in enumerate(segs) if sg[0] == "rest"]
        self.assertEqual(len(rest), 1, [sg[:2] for sg in segs][:60])
        i = rest[0]
        self.assertEqual(segs[i - 1][:2], ["calibration", 11])
        self.assertEqual(segs[i + 1][:2], ["calibration", 12])
        self.assertGreaterEqual((segs[i][3] - segs[i][2]) * 1e-9, 1.0)
        # The report's force tracking, from the same tick log.
        with open(os.path.join(res["report"][:-len("index.html")], "tracking.json")) as f:
            tr = json.load(f)
        self.assertEqual(tr["setpoints"], 30, tr)
        self.assertTrue(tr["on_true_force"])
        for png in ("tracking.png", "tracking_zoom.png", "setpoints.png"):
            self.assertTrue(os.path.exists(os.path.join(os.path.dirname(res["report"]), png)), png)
        # Live: the daemon now predicts with the fitted model.
        c = Client(self.data)
        s = c.request(cmd="status")["status"]
        self.assertEqual(s["model"]["id"], res["model_id"])
        c.request(cmd="subscribe", topics=["predictions"])
        err = [[], [], []]
        while len(err[0]) < 150:
            m = c.next()
            if m.get("type") != "prediction" or m["force"] is None:
                continue
            for k in range(3):
                err[k].append(m["force"][k] - m["sim_truth"][k])
        c.close()
        rms = [math.sqrt(sum(e * e for e in a) / len(a)) for a in err]
        def fig(v, k):
            return "-" if v is None else f"{k * v:.1f}"
        print(f"\ntracking over {tr['setpoints']} setpoints: settling median {fig(tr['settling_median_s'], 1e3)} / max "
              f"{fig(tr['settling_max_s'], 1e3)} ms, overshoot median {fig(tr['overshoot_median'], 100)} / max "
              f"{fig(tr['overshoot_max'], 100)} %, hold RMS median {fig(tr['hold_rms_median_n'], 1e3)} / max "
              f"{fig(tr['hold_rms_max_n'], 1e3)} mN, unsettled {tr['unsettled']}", file=sys.stderr)
        print(f"\ncoarse calibration: {dur:.1f} s wall ({st['setpoints']} setpoints, {res['method']}, hold RMS "
              f"{st['hold_rms_n']:.3f} N vs sensor, {st['truth_rms_n']:.3f} N vs truth); held-out "
              f"rms fx {v['rms_fx']:.3f} fy {v['rms_fy']:.3f} fz {v['rms_fz']:.3f} N; live vs sim truth "
              f"rms fx {rms[0]:.3f} fy {rms[1]:.3f} fz {rms[2]:.3f} N over 150 frames", file=sys.stderr)
        self.assertLess(st["truth_rms_n"], 0.1)
        # 24 calibration setpoints are too few forces for the quadratic response (12
        # coefficients per pixel): auto keeps the linear one (it chose poly on 2 of 4 runs
        # without that rule, and its held-out fy reached 1.4 N).
        self.assertNotIn("poly", res["method"])
        # Live frames include the script's ramps (the coloration lags the force): clear bounds.
        self.assertLess(rms[0], 0.6)
        self.assertLess(rms[1], 0.6)
        self.assertLess(rms[2], 1.0)
        # One session holds everything: frames at 30 fps, forces at 500 Hz, setpoint events.
        chk = subprocess.run([PY, "-c", f"""
import h5py, json
f = h5py.File({st['session']!r}, "r")
t = f["frames/t_ns"][:]
ft = f["forces/t_ns"][:]
span = (t[-1] - t[0]) * 1e-9
fps = (len(t) - 1) / span
hz = (len(ft) - 1) / ((ft[-1] - ft[0]) * 1e-9)
ev = [json.loads(e.decode().rstrip(chr(0))) for e in f["events/json"][:]]
sp = [e for e in ev if e["event"] == "calib_setpoint"]
assert sorted(e["index"] for e in sp if e["phase"] == "calibration") == list(range(24)), sp
assert sorted(e["index"] for e in sp if e["phase"] == "validation") == list(range(6))
assert 28 < fps < 31, fps
assert 490 < hz < 510, hz
print(len(t), len(ft), round(fps, 2), round(hz, 1))
"""], capture_output=True, text=True)
        self.assertEqual(chk.returncode, 0, chk.stderr)

    def test_stop_mid_run_ramps_to_zero_within_100ms_and_lands(self):
        self.start()
        self.start_run()
        self.wait_running(5)
        r = self.cli("calibrate", "stop")
        self.assertEqual(r.returncode, 0, r.stderr)
        st = self.wait_finished()
        self.assertEqual(st["state"], "stopped")
        self.assert_safe_stop(st, "operator_stop")
        # The tick log in the session directory agrees: the commanded force falls from the latch
        # to zero on the landing tick, at most 100 ms (+ one tick) after the latch.
        rows = self.ticks(st)
        latch = st["last_stop"]["latched_t_ns"]
        after = [r for r in rows if int(r["t_ns"]) >= latch]
        self.assertGreater(len(after), 10)
        last = after[-1]
        self.assertEqual(last["phase"], "done")
        self.assertTrue(all(float(last[k]) == 0 for k in ("u_x", "u_y", "u_z")), last)
        self.assertLessEqual(int(last["t_ns"]) - latch, 102_500_000)
        # A new run is refused until the operator clears; then the same run resumes.
        c = Client(self.control)
        e = c.request(cmd="calibrate_start", subject="S00")
        self.assertEqual(e["code"], "latched", e)
        r = self.cli("calibrate", "clear")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertEqual(c.request(cmd="calibrate_clear")["code"], "not_latched")
        c.close()

    def test_sensor_dropout_stops_safely_and_clear_waits_for_the_sensor(self):
        self.start()
        self.start_run()
        self.wait_running(3)
        c = Client(self.control)
        self.assertTrue(c.request(cmd="debug_calibrate_fault", fault="sensor_dropout", ms=3000)["ok"])
        st = self.wait_finished()
        self.assertEqual(st["state"], "stopped")
        self.assertIn("sensor_stale", st["error"])
        self.assert_safe_stop(st, "sensor_stale")
        e = c.request(cmd="calibrate_clear")  # the sensor is still silent
        self.assertEqual(e["type"], "error", e)
        self.assertEqual(e["code"], "condition_persists", e)
        self.assertIn("sensor_stale", e["message"])
        time.sleep(3.2)
        self.assertTrue(c.request(cmd="calibrate_clear")["ok"])
        self.assertFalse(self.cal_status()["supervisor"]["latched"])
        c.close()

    def test_exception_in_the_control_path_stops_safely(self):
        self.start()
        self.start_run()
        self.wait_running(3)
        c = Client(self.control)
        self.assertTrue(c.request(cmd="debug_calibrate_fault", fault="exception")["ok"])
        c.close()
        st = self.wait_finished()
        self.assertEqual(st["state"], "stopped")
        self.assert_safe_stop(st, "exception")
        self.assertIn("injected exception", st["last_stop"]["text"])

    def test_camera_lost_mid_run_stops_safely_tells_clients_and_recovers(self):
        self.start()
        d = Client(self.data)
        d.request(cmd="subscribe", topics=["status"])
        self.start_run()
        self.wait_running(3)
        c = Client(self.control)
        # Every frame of the next 2.5 s is lost before the estimator (calibrate.camera_timeout_ms: 1000).
        self.assertTrue(c.request(cmd="debug_calibrate_fault", fault="camera_stall", ms=2500)["ok"])
        st = self.wait_finished()
        self.assertEqual(st["state"], "stopped", st)
        self.assertIn("camera lost", st["error"])
        self.assert_safe_stop(st, "operator_stop")
        # A live client was told: the stage event on the status topic names the cause.
        told = None
        t0 = time.time()
        while told is None and time.time() - t0 < 20:
            m = d.next()
            if m.get("event") == "calibrate" and m.get("stage") == "stopped":
                told = m
        self.assertIsNotNone(told)
        self.assertIn("camera lost", told["message"])
        self.assertIn("--resume", told["message"])
        # The camera returns: frames flow again and the operator can clear.
        time.sleep(2.6)
        f0 = Client(self.data).request(cmd="status")["status"]["estimator"]["frames"]
        time.sleep(0.5)
        f1 = Client(self.data).request(cmd="status")["status"]["estimator"]["frames"]
        self.assertGreater(f1, f0 + 5)
        self.assertTrue(c.request(cmd="calibrate_clear")["ok"])
        self.assertEqual(c.request(cmd="debug_calibrate_fault", fault="camera_stall", ms=0)["code"], "invalid_value")
        c.close()
        d.close()

    def test_kill9_mid_run_then_resume_appends_to_the_same_session(self):
        self.start()
        self.start_run()
        st = self.wait_running(10)
        session = st["session"]
        time.sleep(1.5)  # a flush (1 s) after setpoint 10
        self.procs[-1].send_signal(signal.SIGKILL)
        self.procs[-1].wait()
        with open(session[:-3] + ".calib.json") as f:
            state = json.load(f)
        self.assertFalse(state["completed"])
        done_before = state["done"]["calibration"]
        self.assertGreaterEqual(done_before, 10)
        self.start()
        r = self.cli("calibrate", "--resume", timeout=150)
        self.assertEqual(r.returncode, 0, r.stderr + r.stdout)
        self.assertIn("resuming", r.stdout)
        st = self.cal_status()
        self.assertEqual(st["state"], "done", st)
        self.assertEqual(st["session"], session)
        self.assertTrue(st["resume"])
        with open(session[:-3] + ".calib.json") as f:
            self.assertTrue(json.load(f)["completed"])
        chk = subprocess.run([PY, "-c", f"""
import h5py, json
f = h5py.File({session!r}, "r")
ev = [json.loads(e.decode().rstrip(chr(0))) for e in f["events/json"][:]]
starts = [e for e in ev if e["event"] == "calib_start"]
assert len(starts) == 2 and starts[1]["resume"], starts
sp = sorted(e["index"] for e in ev if e["event"] == "calib_setpoint" and e["phase"] == "calibration")
assert sp == list(range(24)), sp  # every setpoint once: the resumed run began at the next one
t = f["frames/t_ns"][:]
assert (t[1:] > t[:-1]).all()
print(len(t), starts[1]["done"])
"""], capture_output=True, text=True)
        self.assertEqual(chk.returncode, 0, chk.stderr + chk.stdout)
        print(f"\nresume: {done_before} setpoints before kill -9; session {chk.stdout.strip()}", file=sys.stderr)

    def test_resume_of_a_session_that_hangs_libhdf5_is_refused_and_the_daemon_lives(self):
        # Issue 9: fuzz_session_file found files on which Debian's libhdf5 1.10.8 loops for
        # minutes (tests/fuzz/known-libhdf5/session_file/). --resume reads its session in a
        # probe child first (10 s limit), so such a file is refused and the daemon goes on.
        self.start()
        self.start_run()
        st = self.wait_running(3)
        session = st["session"]
        self.procs[-1].send_signal(signal.SIGKILL)
        self.procs[-1].wait()
        hang = os.path.join(SRC, "tests", "fuzz", "known-libhdf5", "session_file")
        shutil.copyfile(os.path.join(hang, sorted(os.listdir(hang))[0]), session)
        self.start()
        t0 = time.time()
        r = self.cli("calibrate", "--resume", "--no-wait", timeout=60)
        took = time.time() - t0
        self.assertNotEqual(r.returncode, 0, r.stdout)
        self.assertIn(session, r.stderr)
        self.assertIn("did not finish within 10 s", r.stderr)
        self.assertIn("refused, not used", r.stderr)
        self.assertLess(took, 30)
        st = self.cal_status()  # the daemon answers
        self.assertNotEqual(st["state"], "running", st)
        print(f"\nresume of a libhdf5-hanging session refused in {took:.1f} s: {r.stderr.strip()}", file=sys.stderr)

    def test_permissions_and_malformed_requests(self):
        self.start()
        d = Client(self.data)
        e = d.request(cmd="calibrate_start", subject="S00")
        self.assertEqual(e["code"], "not_permitted", e)
        for cmd in ("calibrate_stop", "calibrate_clear", "debug_calibrate_fault"):
            self.assertEqual(d.request(cmd=cmd)["code"], "not_permitted")
        self.assertEqual(d.request(cmd="calibrate_status")["calibration"]["state"], "idle")  # read-only: allowed
        d.request(cmd="subscribe", topics=["predictions"])
        c = Client(self.control)
        bad = [dict(subject=5), dict(), dict(subject="a/b"), dict(subject="S00", df=-1),
               dict(subject="S00", df="2"), dict(subject="S00", trajectory="spiral"),
               dict(subject="S00", mu=1.5),  # outside the supervisor's cone: refused before moving
               dict(subject="S00", fz_max=30), dict(subject="S00", bogus=1), dict(subject="S00", resume="yes"),
               dict(resume=True, df=2), dict(subject="S00", breaks_every=1.5), dict(subject="S00", method="nope")]
        for b in bad:
            e = c.request(cmd="calibrate_start", **b)
            self.assertEqual(e["type"], "error", (b, e))
            self.assertEqual(e["code"], "invalid_value", (b, e))
        e = c.request(cmd="calibrate_start", resume=True)
        self.assertEqual(e["code"], "not_found", e)
        self.assertEqual(c.request(cmd="calibrate_clear")["code"], "not_latched")
        e = c.request(cmd="debug_calibrate_fault", fault="sensor_dropout", ms="x")
        self.assertEqual(e["code"], "invalid_value")
        c.send_raw(b'{"cmd": "calibrate_start", "subject": \n')  # not JSON
        self.assertEqual(c.next()["type"], "error")
        self.assertEqual(c.request(cmd="calibrate_stop")["stopping"], False)
        self.assertEqual(self.cal_status()["state"], "idle")
        # The data client kept streaming through all of it.
        n = 0
        while n < 5:
            if d.next().get("type") == "prediction":
                n += 1
        c.close()
        d.close()
        # The CLI: usage errors and a refused start.
        r = self.cli("calibrate", "--trajectory", "spiral")
        self.assertEqual(r.returncode, 2, r.stderr)
        r = self.cli("calibrate")
        self.assertEqual(r.returncode, 2, r.stderr)
        r = self.cli("calibrate", "--subject", "S00", "--mu", "1.5")
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("supervisor", r.stderr)


# The session file as h5py reads it: every per-frame dataset as long as /frames/t_ns, the
# force datasets alike, no black frame. Prints the frame count.
H5_CONSISTENT = """
import h5py, sys
f = h5py.File(sys.argv[1], "r")
n = f["frames/t_ns"].shape[0]
for k in ["frames/images", "frames/frame_id", "pairing/wrench", "pairing/covered", "predictions/force",
          "predictions/flags"]:
    assert f[k].shape[0] == n, (k, f[k].shape, n)
assert f["forces/wrench"].shape[0] == f["forces/t_ns"].shape[0]
assert f["events/json"].shape[0] == f["events/t_ns"].shape[0]
assert all(f["frames/images"][i].max() > 0 for i in range(n)), "a black frame"
print(n)
"""


class CalibrateFilesTest(Base):
    """Issue 15's hostile pass on what a calibration run writes (docs/cli.md "Writing
    files", calibrate): a read-only or full session directory, names already taken,
    Ctrl-C on the CLI and SIGTERM to the daemon."""

    def test_read_only_session_dir_is_refused_before_anything_moves(self):
        sess = os.path.join(self.d, "sessions")
        wrap = nftest.small_tmpfs_wrap(sess, "1m", "ro")
        if wrap is None:
            self.skipTest("cannot mount a tmpfs here (needs unshare -m or -rm, and mount)")
        self.start(wrap=wrap)
        c = Client(self.control)
        e = c.request(cmd="calibrate_start", subject="S00", df=2, hold_s=0.5, validation_points=6)
        self.assertEqual((e["type"], e["code"]), ("error", "io_error"), e)
        self.assertEqual(e["message"], sess + ": cannot write files there: Read-only file system")
        c.close()
        r = self.cli("calibrate", "--subject", "S00", *COARSE)
        self.assertEqual(r.returncode, 1, r.stderr + r.stdout)
        self.assertIn("Read-only file system", r.stderr)
        st = self.cal_status()
        self.assertEqual(st["state"], "idle", st)  # no precheck, no tare, nothing engaged

    def test_full_disk_mid_run_stops_safely_and_leaves_a_readable_session(self):
        sess = os.path.join(self.d, "sessions")
        wrap = nftest.small_tmpfs_wrap(sess, "16m")
        if wrap is None:
            self.skipTest("cannot mount a tmpfs here (needs unshare -m or -rm, and mount)")
        p = self.start(wrap=wrap)
        r = self.cli("calibrate", "--subject", "S00", *COARSE, timeout=150)
        self.assertEqual(r.returncode, 1, r.stderr + r.stdout)
        st = self.cal_status()
        self.assertEqual(st["state"], "stopped", st)
        self.assertIn("recording stopped", st["error"])
        self.assertIn("disk full", st["error"])
        self.assertIn("--resume", st["message"])
        self.assert_safe_stop(st, "operator_stop")
        self.assertIn("recording stopped", r.stderr + r.stdout)
        print(f"\nfull disk mid-run: {st['error']}", file=sys.stderr)
        chk = subprocess.run([PY, "-c", H5_CONSISTENT, nftest.in_namespace(p, st["session"])],
                             capture_output=True, text=True)
        self.assertEqual(chk.returncode, 0, chk.stderr)
        self.assertGreater(int(chk.stdout), 10)
        with open(nftest.in_namespace(p, st["session"][:-3] + ".calib.json")) as f:
            self.assertFalse(json.load(f)["completed"])  # whole JSON: resumable once there is room

    def test_a_run_never_replaces_files_its_name_would_take(self):
        self.start()
        sess = os.path.join(self.d, "sessions")
        os.makedirs(sess, exist_ok=True)
        now = time.time()
        planted = []
        for dt in range(-2, 60):  # every name the run could get in the next minute: taken
            stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(now + dt))
            planted.append(os.path.join(sess, f"calib-S00-{stamp}.model.h5"))
            with open(planted[-1], "w") as f:
                f.write("an older model")
        self.start_run()
        st = self.cal_status()
        session = st["session"]
        self.assertRegex(os.path.basename(session), r"^calib-S00-\d{8}T\d{6}Z-2\.h5$")
        self.assertIn(session[:-5] + ".model.h5", planted)
        self.cli("calibrate", "stop")
        self.wait_finished()
        for p in planted:
            with open(p) as f:
                self.assertEqual(f.read(), "an older model", p)

    def test_ctrl_c_on_the_cli_stops_safely_and_exits_130(self):
        self.start()
        cli = subprocess.Popen([NAILFORCE, "calibrate", "--subject", "S00", *COARSE, "--runtime-dir",
                                os.path.join(self.d, "run")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.procs.append(cli)
        self.wait_running(3)
        cli.send_signal(signal.SIGINT)
        out, err = cli.communicate(timeout=60)
        self.assertEqual(cli.returncode, 130, err + out)
        self.assertIn("interrupted: stopping the run safely", err)
        st = self.cal_status()
        self.assertEqual(st["state"], "stopped", st)
        self.assert_safe_stop(st, "operator_stop")
        chk = subprocess.run([PY, "-c", H5_CONSISTENT, st["session"]], capture_output=True, text=True)
        self.assertEqual(chk.returncode, 0, chk.stderr)

    def test_sigterm_to_the_daemon_mid_run_lands_and_leaves_a_resumable_run(self):
        p = self.start()
        self.start_run()
        st = self.wait_running(5)
        p.send_signal(signal.SIGTERM)
        self.assertEqual(p.wait(30), 0)
        chk = subprocess.run([PY, "-c", H5_CONSISTENT, st["session"]], capture_output=True, text=True)
        self.assertEqual(chk.returncode, 0, chk.stderr)
        with open(st["session"][:-3] + ".calib.json") as f:
            state = json.load(f)
        self.assertFalse(state["completed"])
        self.assertGreaterEqual(state["done"]["calibration"], 4)
        leftovers = [n for n in os.listdir(os.path.dirname(st["session"])) if ".tmp" in n]
        self.assertEqual(leftovers, [])


if __name__ == "__main__":
    unittest.main()
