#!/usr/bin/env python3
"""Issue 15 item 10: a recorded session replayed through nailforced (camera.backend and
force.backend "replay" on one import directory) reproduces the session's own pairing and
`nailforce predict`'s forces, frame by frame. Real programs, real files, a real socket.
Issue 17 item 3: with a lag model, it reproduces `nailforce validate --live`'s causal
forces frame by frame (test_replay_of_a_lag_model_...).

    test_replay.py NAILFORCED NAILFORCE PHANTOM SOURCE_DIR [unittest args]

The session is a small phantom recording (5 s at 30 fps, 160x120, 500 Hz forces, 8 ms
exposure); the model is fitted on it by `nailforce fit` (002-robust: no lag filter, so the
live force is the raw prediction). Per frame, the live prediction must have
  - measured.n_samples and the measured force and torque equal (to float rounding) to the
    mean of forces.csv over frame t_ns ± 5 ms, the pairing `nailforce predict` uses
    (docs/session-format.md "Pairing"), and measured.covered as predict's measured columns;
  - exposure_us = meta.json camera.exposure_us;
  - frame_t_ns − the first frame's = the recorded t_ns offsets, exactly;
  - force = predict's fx, fy, fz (printed to 4 decimals: within 5e-5 N).
Frames are matched by frame_id (the session's frame index); a frame dropped under load
(counted by the camera's pool and the estimator's queue) is reported, and at least 90 %
must come through (on an idle machine all do).
"""
import csv
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import unittest
import warnings

warnings.simplefilter("ignore", ResourceWarning)

NAILFORCED, NAILFORCE, PHANTOM, SRC = sys.argv[1:5]
del sys.argv[1:5]

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nftest  # noqa: E402
from nftest import Client  # noqa: E402

HALF_NS = 5_000_000  # estimator.half_window_ms default = nailforce --window-ms default (5 ms)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def session_pairing(session):
    """Per frame: (n_samples, mean wrench) of forces.csv over t_ns ± 5 ms, summed in file
    order like estimator/pairing.cpp (so the means are the same doubles)."""
    frames = [int(r["t_ns"]) for r in read_csv(os.path.join(session, "frames.csv"))]
    forces = [(int(r["t_ns"]), [float(r[k]) for k in ("fx", "fy", "fz", "tx", "ty", "tz")])
              for r in read_csv(os.path.join(session, "forces.csv"))]
    out, lo_i = [], 0
    for t in frames:
        while lo_i < len(forces) and forces[lo_i][0] < t - HALF_NS:
            lo_i += 1
        s, n, j = [0.0] * 6, 0, lo_i
        while j < len(forces) and forces[j][0] <= t + HALF_NS:
            for k in range(6):
                s[k] += forces[j][1][k]
            n += 1
            j += 1
        out.append((n, [v / n for v in s] if n else s))
    return frames, out


class ReplayTest(unittest.TestCase):
    def setUp(self):
        self.d = tempfile.mkdtemp(prefix="nfr-", dir="/tmp")
        self.daemons = []

    def tearDown(self):
        for dm in self.daemons:
            dm.kill()
            dm.log.close()
        shutil.rmtree(self.d, ignore_errors=True)

    def run_ok(self, *cmd):
        r = subprocess.run(list(cmd), capture_output=True, text=True, timeout=120)
        self.assertEqual(r.returncode, 0, f"{cmd}: {r.stdout}{r.stderr}")

    def config(self, session, model, delay_s):
        # Written from scratch (no [sim]): both devices replay the one import directory.
        # coverage_wait_ms 1000: on a loaded machine the control thread may deliver a
        # window's last sample late; waiting longer changes nothing about which samples a
        # window holds, only that the estimator does not give up before they are in.
        text = f"""
[control]
rate_hz = 500
rt_priority = 0
lock_memory = "off"
[camera]
backend = "replay"
[camera.replay]
path = "{session}"
start_delay_s = {delay_s}
[force]
backend = "replay"
[force.replay]
path = "{session}"
[estimator]
model = "{model}"
coverage_wait_ms = 1000
[server]
runtime_dir = "{self.d}/run"
[recorder]
session_dir = "{self.d}/sessions"
"""
        path = os.path.join(self.d, "nailforced.toml")
        with open(path, "w") as f:
            f.write(text)
        return path

    def subscribe_before_first_frame(self, cfg_for_delay):
        """Starts nailforced and subscribes to predictions before the replay's first frame
        (start_delay_s gives the room; a machine too slow for it gets a longer one)."""
        for delay in (3, 8, 20):
            dm = nftest.Daemon(NAILFORCED, self.d, cfg_for_delay(delay), log_name=f"daemon-{delay}.log")
            self.daemons.append(dm)
            t0 = time.time()
            c = None
            while time.time() - t0 < 30 and c is None:
                if dm.p.poll() is not None:
                    self.fail("nailforced exited: " + dm.logtext())
                try:
                    c = Client(dm.data, timeout=5)
                except (FileNotFoundError, ConnectionRefusedError, socket.timeout, EOFError):
                    time.sleep(0.02)
            self.assertIsNotNone(c, "no data socket: " + dm.logtext())
            self.assertEqual(c.request(cmd="subscribe", topics=["predictions"])["type"], "reply")
            c.keep_pending = True
            st = c.request(cmd="status")["status"]
            if st["camera"]["delivered"] == 0 and st["estimator"]["frames"] == 0:
                return dm, c
            print(f"\nsubscribed after the first frame with start_delay_s = {delay}; again with a longer one",
                  file=sys.stderr)
            c.close()
            dm.stop()
        self.fail("could not subscribe before the first replayed frame")

    def replay(self, session, model, n):
        """Replays the session through nailforced with the model; returns the published
        predictions by frame_id and the final status."""
        dm, c = self.subscribe_before_first_frame(lambda delay: self.config(session, model, delay))
        live = {}
        deadline = time.time() + 60
        c.s.settimeout(10)
        while time.time() < deadline and (n - 1) not in live:
            try:
                m = c.pending.pop(0) if c.pending else c.next()
            except socket.timeout:
                break  # the last frame was dropped: nothing more comes
            if m.get("type") == "prediction":
                self.assertNotIn(m["frame_id"], live, "a frame published twice")
                live[m["frame_id"]] = m
        st = c.request(cmd="status")["status"]
        c.close()
        self.assertEqual(dm.stop(), 0, dm.logtext())
        return live, st

    def phantom_session(self):
        session = os.path.join(self.d, "session")
        self.run_ok(PHANTOM, "-q", "-o", session, "--seed", "3", "--trajectory", "random", "--points", "8",
                    "--fz-max", "6", "--fs-max", "2", "--frames", "all", "--size", "160x120")
        return session

    def test_replay_of_a_lag_model_reproduces_validate_live_frame_for_frame(self):
        """Issue 17 item 3: with a lag model the daemon's force is the causal filter's, each
        frame depending on all before it; `nailforce validate --live --predictions` must
        give the same numbers for every frame, up to the first frame the daemon dropped
        under load (a dropped frame never reaches the filter, so later states differ)."""
        session = self.phantom_session()
        model = os.path.join(self.d, "lag.h5")
        pred_csv = os.path.join(self.d, "live.csv")
        self.run_ok(NAILFORCE, "fit", "-q", session, "-o", model, "--method", "lag")
        self.run_ok(NAILFORCE, "validate", "-q", "--live", model, session, "--predictions", pred_csv)
        offline = {int(r["frame"]): r for r in read_csv(pred_csv)}
        n = len(read_csv(os.path.join(session, "frames.csv")))
        self.assertEqual(len(offline), n, "every frame of the phantom session is covered and predicted")
        live, st = self.replay(session, model, n)
        prefix = 0
        while prefix in live:
            prefix += 1
        print(f"\nlag model: {len(live)} of {n} frames came through, the first {prefix} without a gap "
              f"(camera pool drops {st['camera']['pool_drops']}, queue drops {st['camera']['queue_drops']})",
              file=sys.stderr)
        self.assertGreaterEqual(prefix, 0.5 * n, "too many frames lost before the comparison could run")
        moved = 0.0
        for i in range(prefix):
            m, off = live[i], offline[i]
            self.assertTrue(m["lag_compensated"], i)
            for k, a in enumerate("xyz"):
                self.assertAlmostEqual(m["force"][k], float(off["f" + a]), delta=1e-6, msg=(i, k, m["force"]))
                self.assertAlmostEqual(m["force_raw"][k], float(off["raw_f" + a]), delta=1e-6, msg=(i, k))
                self.assertAlmostEqual(m["cov"][4 * k] ** 0.5, float(off["sd_f" + a]), delta=1e-6, msg=(i, k))
                moved = max(moved, abs(m["force"][k] - m["force_raw"][k]))
        self.assertGreater(moved, 0.01, "the lag filter did not act: the comparison would not test it")

    def test_replay_reproduces_the_session_pairing_and_predictions(self):
        session = self.phantom_session()
        model = os.path.join(self.d, "model.h5")
        pred_csv = os.path.join(self.d, "pred.csv")
        self.run_ok(NAILFORCE, "fit", "-q", session, "-o", model)
        self.run_ok(NAILFORCE, "predict", "-q", model, session, "-o", pred_csv)
        with open(os.path.join(session, "meta.json")) as f:
            exposure_us = json.load(f)["camera"]["exposure_us"]
        frame_t, pairing = session_pairing(session)
        offline = {int(r["frame"]): r for r in read_csv(pred_csv)}
        n = len(frame_t)
        self.assertGreater(n, 100)
        self.assertEqual(len(offline), n, "the phantom session should register everywhere")

        live, st = self.replay(session, model, n)

        drops = (st["camera"]["pool_drops"], st["camera"]["queue_drops"], st["clients"]["dropped_messages"])
        print(f"\n{len(live)} of {n} frames came through (camera pool drops {drops[0]}, estimator queue drops "
              f"{drops[1]}, client messages dropped {drops[2]}; uncovered {st['estimator']['uncovered']})",
              file=sys.stderr)
        self.assertGreaterEqual(len(live), 0.9 * n, f"too many frames lost: {drops}")
        self.assertEqual(len(live) + sum(drops), n, "a frame neither published nor counted as dropped")
        ref = live[min(live)]
        for i, m in sorted(live.items()):
            self.assertLess(i, n)
            meas, (n_s, mean) = m["measured"], pairing[i]
            off = offline[i]
            covered_offline = off["measured_fx"] != ""
            self.assertEqual(meas["covered"], covered_offline, (i, meas))
            self.assertEqual(meas["n_samples"], n_s, (i, meas))
            for k in range(3):
                self.assertAlmostEqual(meas["force"][k], mean[k], delta=1e-12, msg=(i, k, meas))
                self.assertAlmostEqual(meas["torque"][k], mean[3 + k], delta=1e-12, msg=(i, k, meas))
                if covered_offline:  # predict's own measured columns, to its 4 decimals
                    self.assertAlmostEqual(meas["force"][k], float(off["measured_f" + "xyz"[k]]), delta=5.1e-5)
            self.assertEqual(m["exposure_us"], exposure_us, i)
            self.assertEqual(m["frame_t_ns"] - ref["frame_t_ns"], frame_t[i] - frame_t[ref["frame_id"]], i)
            self.assertIsNotNone(m["force"], (i, m))
            self.assertFalse(m["lag_compensated"], i)
            for k in range(3):
                self.assertAlmostEqual(m["force"][k], float(off["f" + "xyz"[k]]), delta=5.1e-5, msg=(i, k, m["force"]))


if __name__ == "__main__":
    unittest.main(verbosity=2, warnings="ignore")  # nftest.Client leaves a refused socket to the GC
