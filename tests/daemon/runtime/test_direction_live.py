#!/usr/bin/env python3
"""Live direction classification in nailforced (issue 4, docs/direction.md "Live use",
docs/protocol.md `atlas_load`, `atlas_reference`, `direction`): the real daemon on the sim
rig with a small atlas built by the real tools (make_atlas.sh), no force model, real
sockets and the real CLI. python3 stdlib unittest.

    test_direction_live.py NAILFORCED NAILFORCE ATLAS.h5 SOURCE_DIR [unittest args]

The sim rig presses the phantom finger of subject 0 (in the atlas) along a seeded script;
with sim.fs_max_n = 0 every setpoint is a pure normal press, so the true direction of a
frame is `-fz` (fz >= 1.5 N) or `zero` (fz < 0.5 N) by 000's thresholds. The assertions
are on frames whose true force (sim_truth) has been steady for a second, so the tissue's
coloration lag does not enter. Nothing is timed against the wall clock.
"""
import os
import shutil
import subprocess
import sys
import tempfile
import unittest
import warnings

warnings.simplefilter("ignore", ResourceWarning)

NAILFORCED, NAILFORCE, ATLAS, SRC = sys.argv[1:5]
del sys.argv[1:5]
CLASSES = ["+fx", "-fx", "+fy", "-fy", "-fz", "zero"]

# Pure presses (no shear), long holds, and a long rest at the start so the reference is
# taken with the finger resting: 6 s rest, then 8 setpoints of 0.4 s ramp + 2.5 s hold.
SIM = """
[sim]
subject = 0
seed = 3
setpoints = 8
hold_s = 2.5
ramp_s = 0.4
rest_s = 6.0
fz_max_n = 8.0
fs_max_n = 0.0
"""


sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nftest  # noqa: E402


def write_config(d, atlas=""):
    def sim_section(base):
        start = base.index("[sim]")
        end = base.index("\n[", start + 1)
        return base[:start] + SIM.strip() + "\n" + base[end:]
    return nftest.sim_config(SRC, d, test_hooks=False, replace=[('model = ""', f'model = ""\natlas = "{atlas}"')],
                             edit=sim_section)


def Client(path, timeout=20):
    return nftest.Client(path, timeout, keep_pending=True)


class Daemon(nftest.Daemon):
    def __init__(self, d, config):
        super().__init__(NAILFORCED, d, config, env={"NOTIFY_SOCKET": ""})

    def wait_streaming(self, timeout=30):
        return super().wait_streaming(timeout, predicted=False)


class Base(unittest.TestCase):
    def setUp(self):
        self.d = tempfile.mkdtemp(prefix="nfdir-", dir="/tmp")
        self.dm = None

    def tearDown(self):
        if self.dm and self.dm.p.poll() is None:
            self.dm.p.kill()
            self.dm.p.wait()
        shutil.rmtree(self.d, ignore_errors=True)

    def start(self, atlas=""):
        self.dm = Daemon(self.d, write_config(self.d, atlas))
        self.dm.wait_streaming()
        return self.dm


def steady(preds, i, pred, frames=30):
    """True when the true force of the `frames` predictions up to i all satisfy pred."""
    if i < frames:
        return False
    return all(pred(p["sim_truth"]) for p in preds[i - frames:i + 1])


class LiveDirectionTest(Base):
    def test_direction_without_a_model(self):
        dm = self.start(atlas=ATLAS)
        ctl = Client(dm.control)
        self.assertIn("atlas_load", ctl.hello["commands"])
        self.assertIn("atlas_reference", ctl.hello["commands"])
        sub = Client(dm.data)
        self.assertTrue(sub.request(cmd="subscribe", topics=["predictions"])["ok"])
        # No reference yet: predictions carry no direction.
        before = []
        while len(before) < 5:
            m = sub.next()
            if m["type"] == "prediction":
                before.append(m)
        self.assertTrue(all("direction" not in m for m in before), before[-1])
        self.assertTrue(all(m["force"] is None and m["failure"] == "no model loaded" for m in before))

        # The sim's first 6 s are at rest: the next frame with |f| < 0.5 N is the reference.
        r = ctl.request(cmd="atlas_reference", subject="P00")
        self.assertEqual(r["type"], "reply", r)
        ref = r["reference"]
        self.assertEqual(ref["subject"], "P00")
        self.assertEqual((ref["width"], ref["height"]), (320, 240))
        self.assertLess(sum(x * x for x in ref["measured_force"]) ** 0.5, 0.5, ref)
        st = ctl.request(cmd="status")["status"]
        self.assertEqual(st["direction"]["atlas"], ATLAS)
        self.assertEqual(st["direction"]["reference"]["frame_id"], ref["frame_id"])

        # One pass of the script is 6 + 8 × 2.9 + 6 s ≈ 35 s of frames at 30 fps: read until
        # it has shown a sustained press and a sustained rest after the reference (at most
        # two passes' frames).
        preds, events = [], []
        n_press = n_rest = 0
        while len(preds) < 30 * 70 and (len(preds) < 30 * 34 or n_press < 60 or n_rest < 60):
            m = sub.next()
            if m["type"] == "prediction" and m["frame_id"] > ref["frame_id"]:
                preds.append(m)
                i = len(preds) - 1
                n_press += steady(preds, i, lambda t: t[2] > 3.0)
                n_rest += steady(preds, i, lambda t: abs(t[2]) < 0.2)
            elif m.get("type") == "event" and m.get("event") == "direction":
                events.append(m)
        self.assertTrue(all("direction" in p for p in preds), [p for p in preds if "direction" not in p][:1])
        ok = [p for p in preds if p["direction"]["ok"]]
        self.assertGreater(len(ok), 0.95 * len(preds), [p["direction"] for p in preds if not p["direction"]["ok"]][:3])
        for p in ok:
            d = p["direction"]
            self.assertEqual(sorted(d["probabilities"]), sorted(CLASSES), d)
            self.assertAlmostEqual(sum(d["probabilities"].values()), 1.0, places=6)
            self.assertEqual(d["label"], max(d["probabilities"], key=d["probabilities"].get), d)
            self.assertIsNone(p["force"])  # uncalibrated: direction, no force
        for p in preds:
            if not p["direction"]["ok"]:
                self.assertTrue(p["direction"]["reason"], p["direction"])
                self.assertIsNone(p["direction"]["probabilities"])

        # Sustained press (true fz > 3 N for a second) reads -fz; sustained rest reads zero.
        press = [p for i, p in enumerate(preds) if steady(preds, i, lambda t: t[2] > 3.0)]
        rest = [p for i, p in enumerate(preds) if steady(preds, i, lambda t: abs(t[2]) < 0.2)]
        self.assertGreater(len(press), 30, f"no sustained press above 3 N in {len(preds)} frames")
        self.assertGreater(len(rest), 30, f"no sustained rest in {len(preds)} frames")
        frac = lambda ps, label: sum(p["direction"]["label"] == label for p in ps) / len(ps)
        print(f"sustained press: {len(press)} frames, {100 * frac(press, '-fz'):.1f}% -fz; "
              f"rest: {len(rest)} frames, {100 * frac(rest, 'zero'):.1f}% zero; events "
              f"{[e['label'] for e in events]}", file=sys.stderr)
        self.assertGreaterEqual(frac(press, "-fz"), 0.9)
        self.assertGreaterEqual(frac(rest, "zero"), 0.9)
        # Direction events: only on a change of the debounced label, and it both ways.
        labels = [e["label"] for e in events]
        self.assertIn("zero", labels)
        self.assertIn("-fz", labels)
        self.assertTrue(all(a != b for a, b in zip(labels, labels[1:])), labels)
        by_seq = {p["seq"]: p for p in preds}
        for e in events:
            if e["seq"] in by_seq:
                self.assertEqual(by_seq[e["seq"]]["direction"]["decided"], e["label"])
        ctl.close()
        sub.close()
        self.assertEqual(dm.stop(), 0)


class AtlasCommandsTest(Base):
    def test_bad_atlas_is_refused_and_the_daemon_keeps_running(self):
        dm = self.start()
        ctl = Client(dm.control)
        r = ctl.request(cmd="atlas_reference")
        self.assertEqual((r["type"], r["code"]), ("error", "no_atlas"), r)
        missing = os.path.join(self.d, "no-such-atlas.h5")
        r = ctl.request(cmd="atlas_load", path=missing)
        self.assertEqual((r["type"], r["code"]), ("error", "failed"), r)
        self.assertIn(missing, r["message"])
        junk = os.path.join(self.d, "junk.h5")
        with open(junk, "w") as f:
            f.write("not an atlas\n")
        r = ctl.request(cmd="atlas_load", path=junk)
        self.assertEqual((r["type"], r["code"]), ("error", "failed"), r)
        self.assertIn(junk, r["message"])
        r = ctl.request(cmd="atlas_load")
        self.assertEqual((r["type"], r["code"]), ("error", "invalid_value"), r)
        self.assertIn("path", r["message"])
        # On the data socket: not permitted.
        data = Client(dm.data)
        self.assertEqual(data.request(cmd="atlas_load", path=ATLAS)["code"], "not_permitted")
        data.close()
        self.assertIsNone(dm.p.poll())
        st = ctl.request(cmd="status")["status"]
        self.assertIsNone(st["direction"]["atlas"])

        # The CLI: a good atlas, then the reference (the sim's first seconds are at rest).
        env = dict(os.environ, NAILFORCE_RUNTIME_DIR=dm.run_dir)
        r = subprocess.run([NAILFORCE, "atlas", "load", ATLAS], capture_output=True, text=True, env=env, timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("loaded (N = 20)", r.stdout)
        r = subprocess.run([NAILFORCE, "atlas", "reference", "--subject", "P00"], capture_output=True, text=True,
                           env=env, timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("reference: frame", r.stdout)
        r = subprocess.run([NAILFORCE, "watch", "-n", "3"], capture_output=True, text=True, env=env, timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        lines = [l for l in r.stdout.splitlines() if not l.startswith("#")]
        self.assertEqual(len(lines), 3, r.stdout)
        self.assertTrue(all("dir " in l for l in lines), r.stdout)
        r = subprocess.run([NAILFORCE, "atlas", "load", junk], capture_output=True, text=True, env=env, timeout=60)
        self.assertNotEqual(r.returncode, 0)
        self.assertIn(junk, r.stderr)
        sub = Client(dm.data)
        sub.request(cmd="subscribe", topics=["predictions"])
        while True:
            m = sub.next()
            if m["type"] == "prediction":
                break
        self.assertIn("direction", m)  # the good atlas is still the one loaded
        sub.close()
        ctl.close()
        self.assertEqual(dm.stop(), 0)

    def test_missing_atlas_in_config_names_the_key(self):
        path = write_config(self.d, atlas=os.path.join(self.d, "missing.h5"))
        r = subprocess.run([NAILFORCED, "--config", path], capture_output=True, text=True, timeout=20,
                           env=dict(os.environ, NOTIFY_SOCKET=""))
        self.assertNotEqual(r.returncode, 0)
        self.assertIn("estimator.atlas", r.stderr)
        self.assertIn("missing.h5", r.stderr)


if __name__ == "__main__":
    unittest.main(verbosity=2)
