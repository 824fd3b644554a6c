#!/usr/bin/env python3
"""The Python client package (clients/python, nailforce_client; issue 20) against the real
sim daemon, started by tests/daemon/runtime/nftest.py's Daemon, and against a scripted
fake daemon for what the real one never sends (another protocol, malformed lines, chosen
seq gaps). python3 stdlib unittest; one CTest entry per class.

    test_python_client.py NAILFORCED MODEL.h5 SOURCE_DIR [unittest args]
"""
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest
import warnings

warnings.simplefilter("ignore", ResourceWarning)

NAILFORCED, MODEL, SRC = sys.argv[1:4]
del sys.argv[1:4]
sys.path.insert(0, os.path.join(SRC, "tests", "daemon", "runtime"))
sys.path.insert(0, os.path.join(SRC, "clients", "python"))
import nftest  # noqa: E402
import nailforce_client as nf  # noqa: E402

# Debian's interpreter: its python3-pip, python3-setuptools and python3-numpy (the PATH's
# python3 may be another one without them).
DEBIAN_PY = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else sys.executable


def start_daemon(d, model=MODEL, replace=(), fifo=False):
    dm = nftest.Daemon(NAILFORCED, d, nftest.sim_config(SRC, d, model=model, replace=replace, fifo=fifo))
    try:
        dm.wait_streaming(predicted=bool(model))
    except BaseException:
        dm.kill()
        raise
    return dm


class DaemonCase(unittest.TestCase):
    """One sim daemon (the fixture model loaded) for the class."""
    replace = ()
    fifo = False

    @classmethod
    def setUpClass(cls):
        cls.d = tempfile.mkdtemp(prefix="nfpy-", dir="/tmp")
        cls.dm = start_daemon(cls.d, replace=cls.replace, fifo=cls.fifo)
        cls.run_dir = cls.dm.run_dir

    @classmethod
    def tearDownClass(cls):
        try:
            cls.dm.kill()
            cls.dm.log.close()
        finally:
            shutil.rmtree(cls.d, ignore_errors=True)


# ---- a scripted fake daemon ----

HELLO = (b'{"type":"hello","protocol":1,"daemon":"nailforced","version":"0.1.0","socket":"data","client":1,'
         b'"max_line_bytes":65536,"queue_messages":64,"model":null,'
         b'"commands":["subscribe","unsubscribe","status","ping"]}\n')


class FakeDaemon:
    """Listens on D/fake.sock; to its one client sends HELLO, then, on each request line,
    `respond(request_bytes)`'s bytes (default: nothing), and first `after_hello`."""

    def __init__(self, d, hello=HELLO, after_hello=b"", respond=None):
        self.path = os.path.join(d, "fake.sock")
        self.srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.srv.bind(self.path)
        self.srv.listen(1)
        self.hello, self.after_hello, self.respond = hello, after_hello, respond
        self.requests = []
        self.t = threading.Thread(target=self.serve, daemon=True)
        self.t.start()

    def serve(self):
        conn, _ = self.srv.accept()
        with conn:
            conn.sendall(self.hello + self.after_hello)
            buf = b""
            while True:
                chunk = conn.recv(65536)
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    self.requests.append(line)
                    if self.respond:
                        conn.sendall(self.respond(line))

    def close(self):
        self.srv.close()
        self.t.join(5)


def prediction_line(seq, force=(0.1, -0.2, 3.0)):
    f = "null" if force is None else "[%r,%r,%r]" % force
    return (b'{"type":"prediction","seq":%d,"frame_id":%d,"frame_t_ns":%d,"force":%s,"cov":null,"quality":null,'
            b'"flags":{"usable":%s},"measured":{"force":[0.0,0.0,3.1],"n_samples":4,"covered":true}}\n'
            % (seq, seq - 1, 1000 * seq, f.encode(), b"false" if force is None else b"true"))


class OfflineTest(unittest.TestCase):
    """The client's own logic, on scripted lines: no daemon."""

    def setUp(self):
        self.d = tempfile.mkdtemp(prefix="nfpy-", dir="/tmp")
        self.fakes = []

    def tearDown(self):
        for f in self.fakes:
            f.close()
        shutil.rmtree(self.d, ignore_errors=True)

    def fake(self, **kw):
        f = FakeDaemon(self.d, **kw)
        self.fakes.append(f)
        return f.path

    def test_another_protocol_version_is_refused_clearly(self):
        path = self.fake(hello=HELLO.replace(b'"protocol":1', b'"protocol":2'))
        with self.assertRaises(nf.ProtocolVersionError) as cm:
            nf.connect(path)
        self.assertEqual((cm.exception.expected, cm.exception.got), (1, 2))
        self.assertIn("protocol 2", str(cm.exception))
        self.assertIn("this client speaks protocol 1", str(cm.exception))

    def test_an_error_line_instead_of_the_hello_raises_its_class(self):
        path = self.fake(hello=b'{"type":"error","id":null,"code":"too_many_clients","message":"64 clients"}\n')
        with self.assertRaises(nf.TooManyClients) as cm:
            nf.connect(path)
        self.assertEqual(cm.exception.code, "too_many_clients")
        self.assertIn("64 clients", str(cm.exception))

    def test_no_daemon_is_not_running(self):
        with self.assertRaises(nf.NotRunning) as cm:
            nf.connect(os.path.join(self.d, "nothing.sock"))
        self.assertIn("not running", str(cm.exception))

    def test_seq_gaps_and_dropped_counts_on_synthetic_lines(self):
        lines = (prediction_line(1) + prediction_line(2) + prediction_line(3)
                 + b'{"type":"dropped","count":2,"total":2}\n' + prediction_line(6)  # lost here: 2 = notified
                 + prediction_line(7) + prediction_line(10)                          # lost upstream: 2, none notified
                 + b'{"type":"status","state":"streaming"}\n'
                 + b'{"type":"dropped","count":1,"total":3}\n' + prediction_line(13))  # 2 missing, 1 notified
        seen = []
        with nf.connect(self.fake(after_hello=lines), on_gap=seen.append) as c:
            seqs = [p["seq"] for p in c.predictions(count=7, timeout=5)]
            self.assertEqual(seqs, [1, 2, 3, 6, 7, 10, 13])
            self.assertEqual(c.gaps, [nf.Gap(3, 6, 2, 2), nf.Gap(7, 10, 2, 0), nf.Gap(10, 13, 2, 1)])
            self.assertEqual(seen, c.gaps)
            self.assertEqual(c.missing_total, 6)
            self.assertEqual(c.dropped_total, 3)
            self.assertEqual(c.tracker.daemon_dropped_total, 3)
        # A seq that goes back is not protocol 1.
        t = nf.SeqTracker()
        t.feed({"type": "prediction", "seq": 5})
        with self.assertRaises(nf.ProtocolError):
            t.feed({"type": "prediction", "seq": 5})

    def test_malformed_lines_raise_and_the_connection_reads_on(self):
        after = (b'{"type":"prediction", "seq": 1\n'  # cut short
                 + b'\xff\xfe{"type":"status"}\n'      # not UTF-8
                 + b'[1,2,3]\n'                        # JSON, not an object
                 + b'\n'                               # blank: ignored
                 + prediction_line(2))
        with nf.connect(self.fake(after_hello=after)) as c:
            for what in ("not JSON", "not UTF-8", "not an object"):
                with self.assertRaises(nf.MalformedLine) as cm:
                    c.next_message(timeout=5)
                self.assertIn(what, str(cm.exception))
            self.assertEqual(c.next_message(timeout=5)["seq"], 2)

    def test_replies_errors_and_interleaved_messages(self):
        statuses = []

        def respond(line):
            import json
            r = json.loads(line)
            if r["cmd"] == "tare":
                error = b'{"type":"error","id":%d,"code":"busy","message":"a run is in progress"}\n' % r["id"]
                return prediction_line(1) + error
            if r["cmd"] == "frobnicate":
                return b'{"type":"error","id":%d,"code":"some_future_code","message":"new"}\n' % r["id"]
            if r["cmd"] == "status":
                statuses.append(r["id"])
                reply = b'{"type":"reply","id":%d,"cmd":"status","ok":true,"status":{"state":"streaming"}}\n' % r["id"]
                return (b"garbage\n" if len(statuses) == 1 else b"") + reply
            reply = b'{"type":"reply","id":%d,"cmd":"%s","ok":true}\n' % (r["id"], r["cmd"].encode())
            return prediction_line(2) + reply
        with nf.connect(self.fake(respond=respond), timeout=5) as c:
            with self.assertRaises(nf.Busy) as cm:
                c.tare(samples=10)
            self.assertEqual((cm.exception.code, cm.exception.cmd), ("busy", "tare"))
            with self.assertRaises(nf.DaemonError) as cm:
                c.request("frobnicate")
            self.assertIs(type(cm.exception), nf.DaemonError)
            self.assertEqual(cm.exception.code, "some_future_code")
            c.ping()
            # The predictions that came before the replies are kept, in order.
            self.assertEqual([p["seq"] for p in c.predictions(count=2, timeout=5)], [1, 2])
            # A malformed line while waiting for a reply raises; the reply is still read after it.
            with self.assertRaises(nf.MalformedLine):
                c.status()
            with self.assertRaises(nf.Timeout):
                c.next_message(timeout=0.2)  # the late reply is not a message
            self.assertEqual(c.status(timeout=5)["state"], "streaming")

    def test_every_protocol_code_has_its_class(self):
        codes = ["malformed", "invalid_request", "oversize", "unknown_command", "invalid_value", "not_permitted",
                 "busy", "no_atlas", "exists", "not_recording", "io_error", "failed", "timeout", "too_many_clients",
                 "latched", "not_found", "not_latched", "condition_persists", "not_available"]
        for code in codes:
            e = nf.error_from_line({"type": "error", "id": 3, "code": code, "message": "m"})
            self.assertIsNot(type(e), nf.DaemonError, code)
            self.assertEqual(e.code, code)
            self.assertIsInstance(e, nf.NailforceError)

    def test_to_arrays(self):
        try:
            import numpy as np
        except ImportError:
            self.skipTest("NumPy is not installed for " + sys.executable + " (test_pip_install_offline covers it)")
        import json
        ps = [json.loads(prediction_line(i, None if i == 2 else (0.5 * i, 0.0, 1.0))) for i in (1, 2, 3)]
        a = nf.to_arrays(ps)
        self.assertEqual(a["seq"].tolist(), [1, 2, 3])
        self.assertEqual(a["force"].shape, (3, 3))
        self.assertTrue(np.isnan(a["force"][1]).all())
        self.assertEqual(a["force"][2].tolist(), [1.5, 0.0, 1.0])
        self.assertEqual(a["usable"].tolist(), [True, False, True])
        self.assertEqual(a["cov"].shape, (3, 3, 3))

    def test_pip_install_offline_into_a_target_and_import_from_there(self):
        for mod in ("pip", "setuptools"):
            r = subprocess.run([DEBIAN_PY, "-c", f"import {mod}"], capture_output=True)
            if r.returncode != 0:
                self.skipTest(f"{DEBIAN_PY} has no {mod} (scripts/deps.txt: python3-pip, python3-setuptools)")
        # From a copy: pip builds in the source tree (build/, *.egg-info), never in the checkout.
        src = os.path.join(self.d, "src")
        shutil.copytree(os.path.join(SRC, "clients", "python"), src,
                        ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"))
        target = os.path.join(self.d, "target")
        env = dict(os.environ, PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1", PYTHONDONTWRITEBYTECODE="1")
        env.pop("PYTHONPATH", None)
        r = subprocess.run([DEBIAN_PY, "-m", "pip", "install", "--no-index", "--no-build-isolation", "--no-deps",
                            "--target", target, src], capture_output=True, text=True, timeout=120, env=env, cwd=self.d)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        self.assertTrue(os.path.exists(os.path.join(target, "nailforce_client", "client.py")), os.listdir(target))
        # Imported from the target (cwd elsewhere, no source tree on the path): the API works.
        code = ("import nailforce_client as nf, sys; print(nf.__file__); print(nf.PROTOCOL, nf.__version__); "
                "print(nf.have_numpy()); "
                "a = nf.to_arrays([{'seq': 1, 'frame_t_ns': 5, 'force': [1, 2, 3]}]) if nf.have_numpy() else None; "
                "print(None if a is None else a['force'].tolist())")
        r = subprocess.run([DEBIAN_PY, "-c", code], capture_output=True, text=True, timeout=60, cwd=self.d,
                           env=dict(env, PYTHONPATH=target))
        self.assertEqual(r.returncode, 0, r.stderr)
        out = r.stdout.splitlines()
        self.assertTrue(out[0].startswith(os.path.join(target, "nailforce_client")), out)
        self.assertEqual(out[1], "1 0.1.0")
        if out[2] == "True":
            self.assertEqual(out[3], "[[1.0, 2.0, 3.0]]")
        print(f"\npip install --target into {target}: ok; NumPy there: {out[2]}", file=sys.stderr)


class DaemonTest(DaemonCase):
    """The fixture model loaded, default queue."""

    def test_hello_version_and_sockets(self):
        with nf.connect(self.run_dir) as c:
            self.assertEqual(c.socket_kind, "data")
            self.assertEqual(c.hello["protocol"], nf.PROTOCOL)
            self.assertIsNotNone(c.model)
            self.assertNotIn("record_start", c.commands)
        with nf.connect(self.run_dir, control=True) as c:
            self.assertEqual(c.socket_kind, "control")
            self.assertIn("record_start", c.commands)
        # The runtime directory from the environment, as the CLI.
        old = os.environ.get("NAILFORCE_RUNTIME_DIR")
        os.environ["NAILFORCE_RUNTIME_DIR"] = self.run_dir
        try:
            with nf.connect() as c:
                c.ping()
        finally:
            if old is None:
                del os.environ["NAILFORCE_RUNTIME_DIR"]
            else:
                os.environ["NAILFORCE_RUNTIME_DIR"] = old
        # A client expecting another protocol than the daemon's refuses it.
        with self.assertRaises(nf.ProtocolVersionError) as cm:
            nf.connect(self.run_dir, expect_protocol=2)
        self.assertEqual(cm.exception.got, 1)

    def test_subscribe_and_receive_predictions_with_increasing_seq(self):
        n = 40
        with nf.connect(self.dm.data) as c:
            on = c.subscribe(["predictions"])
            self.assertEqual(on, {"predictions": True, "status": False, "frames": False})
            ps = list(c.predictions(count=n))
            seqs = [p["seq"] for p in ps]
            self.assertEqual(len(ps), n)
            self.assertTrue(all(b > a for a, b in zip(seqs, seqs[1:])), seqs)
            # Every step is +1 or a gap the client reported.
            self.assertEqual(seqs[-1] - seqs[0] - (n - 1), c.missing_total)
            self.assertEqual(len(c.gaps), sum(1 for a, b in zip(seqs, seqs[1:]) if b != a + 1))
            self.assertTrue(any(p["force"] is not None for p in ps))
            # A status reply between predictions does not lose any.
            self.assertEqual(c.status()["state"], "streaming")
            more = list(c.predictions(count=5))
            self.assertGreater(more[0]["seq"], seqs[-1])
            self.assertEqual(more[0]["seq"] - seqs[-1] - 1, c.gaps[-1].missing if c.gaps and
                             c.gaps[-1].seq == more[0]["seq"] else 0)
            if not nf.have_numpy():
                return
            a = c.read_arrays(10)
            self.assertEqual(a["force"].shape, (10, 3))
            self.assertTrue((a["seq"][1:] > a["seq"][:-1]).all())

    def test_refused_commands_map_to_their_classes_and_the_connection_lives(self):
        with nf.connect(self.run_dir) as c:
            with self.assertRaises(nf.NotPermitted) as cm:
                c.record_start("nope")
            self.assertIsInstance(cm.exception, PermissionError)
            self.assertEqual(cm.exception.code, "not_permitted")
            self.assertIn("control socket", cm.exception.message)
            with self.assertRaises(nf.NotPermitted):
                c.calibrate_start("S00")
            with self.assertRaises(nf.UnknownCommand):
                c.request("frobnicate")
            with self.assertRaises(nf.InvalidValue):
                c.subscribe(["nonsense"])
            c.ping()
            self.assertIn(c.calibrate_status()["state"], nf.CALIBRATION_FINISHED)  # read-only: allowed here
            # What the daemon says to a line that is not a request (id null: not tied to one).
            c._sock.sendall(b"not json\n")
            with self.assertRaises(nf.Malformed):
                c.next_message(timeout=10)
            c._sock.sendall(b'{"cmd": 5}\n')
            with self.assertRaises(nf.InvalidRequest):
                c.next_message(timeout=10)
            c.ping()
        with nf.connect(self.run_dir, control=True) as c:
            with self.assertRaises(nf.InvalidValue):
                c.tare(samples=0)
            with self.assertRaises(nf.InvalidValue):
                c.record_start("-bad")
            with self.assertRaises(nf.Failed) as cm:
                c.model_load(os.path.join(self.d, "no-such-model.h5"))
            self.assertIn("no-such-model.h5", cm.exception.message)
            c.ping()

    def test_record_start_stop_produces_a_file(self):
        with nf.connect(self.run_dir, control=True) as c:
            rec = c.record_start("pyclient", meta={"subject": "P00", "note": "nailforce_client test"})
            path = rec["path"]
            self.assertEqual(path, os.path.join(self.d, "sessions", "pyclient.h5"))
            self.assertTrue(os.path.exists(path))
            with self.assertRaises(nf.Busy):
                c.record_start("pyclient2")
            c.subscribe(["predictions"])
            list(c.predictions(count=15))
            done = c.record_stop()
            self.assertEqual(done["path"], path)
            self.assertGreater(done["frames"], 0, done)
            self.assertGreater(done["samples"], 0, done)
            with open(path, "rb") as f:
                self.assertEqual(f.read(8), b"\x89HDF\r\n\x1a\n")
            with self.assertRaises(nf.NotRecording):
                c.record_stop()
            with self.assertRaises(nf.Exists):
                c.record_start("pyclient")

    def test_tare_and_model_load(self):
        with nf.connect(self.run_dir, control=True, timeout=30) as c:
            g0 = c.status()["force"]
            r = c.tare(samples=50)
            self.assertEqual(len(r["bias"]), 6)
            r2 = c.tare(samples=50)
            self.assertEqual(r2["tare_generation"], r["tare_generation"] + 1, (g0, r, r2))
            m = c.model_load(MODEL)
            self.assertEqual(m["path"], os.path.abspath(MODEL))
            self.assertEqual(c.status()["model"]["id"], m["id"])


    def test_the_protocol_docs_examples_run(self):
        import contextlib
        import io
        import re
        with open(os.path.join(SRC, "docs", "protocol.md")) as f:
            doc = f.read()
        section = doc[doc.index("\n## Python client\n"):]
        blocks = re.findall(r"```python\n(.*?)```", section, re.S)
        self.assertEqual(len(blocks), 3, "docs/protocol.md \"Python client\": expected 3 python examples")
        for b in blocks:
            compile(b, "docs/protocol.md", "exec")
        model_path = "/var/lib/nailforce/models/P03.h5"
        self.assertIn(model_path, blocks[1])
        old = os.environ.get("NAILFORCE_RUNTIME_DIR")
        os.environ["NAILFORCE_RUNTIME_DIR"] = self.run_dir
        out = io.StringIO()
        try:
            with contextlib.redirect_stdout(out):
                env = {}
                exec(blocks[0], env)
                exec(blocks[1].replace(model_path, MODEL), env)
        finally:
            if old is None:
                del os.environ["NAILFORCE_RUNTIME_DIR"]
            else:
                os.environ["NAILFORCE_RUNTIME_DIR"] = old
        lines = out.getvalue().splitlines()
        self.assertTrue(any(l.startswith("busy ") for l in lines), lines[-5:])
        self.assertTrue(any(l.startswith(os.path.join(self.d, "sessions", "P03-grasp-01.h5")) for l in lines),
                        lines[-5:])
        n_force = sum(1 for l in lines if re.match(r"\d+ \d+ \[", l))
        print(f"\ndocs example: {n_force} of 100 predictions with a force", file=sys.stderr)
        self.assertGreaterEqual(n_force, 90)


class GapTest(DaemonCase):
    """A 4-message client queue: a reader that pauses loses predictions, and the client
    reports both the daemon's dropped counts and the seq gaps."""
    replace = (("client_queue = 64", "client_queue = 4"),)

    def test_slow_reader_sees_dropped_and_gaps(self):
        notices = []
        with nf.connect(self.dm.data, on_dropped=notices.append) as c:
            c._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            c.subscribe(["predictions"])
            first = next(c.predictions())
            # Paused: 30 predictions a second of ~1 kB each overflow the 4-message queue and
            # the socket buffers within seconds. Wait for more to be lost, not for a time.
            for pause in (2, 4, 8):
                time.sleep(pause)
                got = list(c.predictions(count=60))
                if c.dropped_total:
                    break
            self.assertGreater(c.dropped_total, 0, "no dropped notice after pausing 14 s")
            self.assertEqual(c.dropped_total, sum(m["count"] for m in notices))
            self.assertEqual(c.dropped_total, c.tracker.daemon_dropped_total)
            self.assertTrue(c.gaps)
            # Only predictions are subscribed: every dropped message is a missing prediction
            # (frames lost upstream may add more).
            self.assertGreaterEqual(c.missing_total, c.dropped_total)
            for g in c.gaps:
                self.assertLessEqual(g.dropped_notified, g.missing, g)
            self.assertGreater(got[-1]["seq"], first["seq"])
            print(f"\nslow reader: {c.dropped_total} dropped (notices {len(notices)}), {len(c.gaps)} gaps, "
                  f"{c.missing_total} predictions missing", file=sys.stderr)


class CalibrateTest(DaemonCase):
    """calibrate_start → progress → calibrate_stop → the run's end, on the sim rig's haptic
    device (as root the control thread SCHED_FIFO, as tests/daemon/runtime/test_calibrate.py)."""
    fifo = True

    def test_start_progress_stop(self):
        with nf.connect(self.run_dir, control=True, timeout=30) as c:
            start = c.calibrate_start("S00", df=2, hold_s=0.5, validation_points=6)
            self.assertGreater(start["setpoints"], 0, start)
            self.assertTrue(start["session"].endswith(".h5"), start)
            with self.assertRaises(nf.Busy):
                c.calibrate_start("S01")
            items, stop_sent = [], False
            for m in c.calibrate_progress(timeout=90, poll_s=0.5):
                items.append(m)
                # Stop once it is moving through setpoints.
                if not stop_sent and m.get("type") == "calibration" and m.get("state") == "running" \
                        and m.get("setpoint", 0) >= 1:
                    self.assertTrue(c.calibrate_stop())
                    stop_sent = True
            final = items[-1]  # the last item: the finished run's calibrate_status
            progress = [m for m in items[:-1] if m.get("type") == "calibration"]
            events = [m["stage"] for m in items if m.get("type") == "event"]
            self.assertTrue(stop_sent, [m.get("state") for m in items])
            self.assertEqual(final["state"], "stopped", final)
            self.assertNotEqual(final["supervisor"]["device"], "engaged")
            self.assertTrue(any(p.get("state") == "running" for p in progress), [p.get("state") for p in progress])
            self.assertIn("stopped", events)
            setpoints = [p["setpoint"] for p in progress if p.get("state") == "running"]
            self.assertEqual(setpoints, sorted(setpoints))
            print(f"\ncalibration: {len(progress)} progress messages, stages {events}, stopped at setpoint "
                  f"{final['setpoint']}/{final['setpoints']} ({final['last_stop']['reason']})", file=sys.stderr)
            # The stop latched the supervisor: a new run is refused until cleared.
            with self.assertRaises(nf.Latched):
                c.calibrate_start("S00", df=2)
            c.calibrate_clear()
            with self.assertRaises(nf.NotLatched):
                c.calibrate_clear()


if __name__ == "__main__":
    unittest.main(verbosity=2)
