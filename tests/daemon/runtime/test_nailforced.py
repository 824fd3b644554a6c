#!/usr/bin/env python3
"""End-to-end tests of nailforced on the simulated rig, through real Unix sockets, a real
NOTIFY_SOCKET, real signals and the real CLI (python3 stdlib unittest).
Over 500 lines: one test class per CTest entry (nailforced_<Class>) sharing one fixture;
the classes are the split, and each runs alone.

    test_nailforced.py NAILFORCED NAILFORCE MODEL.h5 C_CLIENT SOURCE_DIR [unittest args]
"""
import json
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

NAILFORCED, NAILFORCE, MODEL, C_CLIENT, SRC = sys.argv[1:6]
del sys.argv[1:6]


sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nftest  # noqa: E402
from nftest import Client  # noqa: E402,F401


def write_config(d, model=MODEL, extra=""):
    return nftest.sim_config(SRC, d, model=model, extra=extra)


class Daemon(nftest.Daemon):
    def __init__(self, d, config, env=None, preexec_fn=None):
        super().__init__(NAILFORCED, d, config, env, preexec_fn=preexec_fn)


class Base(unittest.TestCase):
    def setUp(self):
        self.d = tempfile.mkdtemp(prefix="nfd-", dir="/tmp")
        self.daemons = []

    def tearDown(self):
        for dm in self.daemons:
            if dm.p.poll() is None:
                dm.p.kill()
                dm.p.wait()
        shutil.rmtree(self.d, ignore_errors=True)

    def start(self, env=None, extra="", model=MODEL):
        dm = Daemon(self.d, write_config(self.d, model=model, extra=extra), env)
        self.daemons.append(dm)
        return dm

    def start_wrapped(self, wrap):
        """A streaming daemon started through `wrap` (e.g. nftest.small_tmpfs_wrap)."""
        dm = Daemon.__new__(Daemon)
        nftest.Daemon.__init__(dm, NAILFORCED, self.d, write_config(self.d), wrap=wrap)
        self.daemons.append(dm)
        dm.wait_streaming()
        return dm


class ConfigTest(Base):
    def test_bad_values_name_the_key(self):
        cases = [("rate_hz = 500", "rate_hz = 0", "control.rate_hz"),
                 ("client_queue = 64", "client_queue = 1", "server.client_queue"),
                 ("fps = 30", "fps = 0", "camera.sim.fps"),
                 ("[estimator]\n", "[estimator]\nbogus_key = 1\n", "estimator.bogus_key"),
                 ("seed = 1\nsetpoints", "seed = -4\nsetpoints", "sim.seed")]
        for old, new, key in cases:
            path = self.edited_config(old, new)
            # A start refuses each (so does --check: test_bad_driver_settings_...).
            r = subprocess.run([NAILFORCED, "--config", path], capture_output=True, text=True, timeout=20,
                               env=dict(os.environ, NOTIFY_SOCKET=""))
            self.assertNotEqual(r.returncode, 0, key)
            self.assertIn(key, r.stderr, r.stderr)
            line = [l for l in r.stderr.splitlines() if key in l][0]
            self.assertTrue(line.startswith("<3>"), r.stderr)  # journald priority: error

    def test_check_accepts_sim_toml(self):
        r = subprocess.run([NAILFORCED, "--check", "--config", write_config(self.d)], capture_output=True, text=True)
        self.assertEqual(r.returncode, 0, r.stderr)

    def edited_config(self, old, new):
        path = write_config(self.d)
        with open(path) as f:
            text = f.read()
        self.assertIn(old, text)
        with open(path, "w") as f:
            f.write(text.replace(old, new, 1))
        return path

    def start_exit(self, path):
        """A real start on PATH: (exit code, stderr); None if it was still running after 20 s."""
        with open(os.path.join(self.d, "start.log"), "w+") as log:
            p = subprocess.Popen([NAILFORCED, "--config", path], stdout=log, stderr=log,
                                 env=dict(os.environ, NOTIFY_SOCKET=""))
            try:
                code = p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                code = None
            log.seek(0)
            return code, log.read()

    def test_bad_driver_settings_are_refused_by_check_and_start_with_78(self):
        # Issue 15 item 5: --check said OK to settings the start refused (exit 1, which
        # systemd's Restart=on-failure restarts forever). Every backend's settings go
        # through its own parser at load: --check and the start both refuse with 78 (EX_CONFIG,
        # RestartPreventExitStatus), naming the key and the value.
        long_dir = "/tmp/" + "d" * 100
        cases = [  # (old text, new text, what the refusal must say)
            ("width = 320", "width = 0", "camera.sim.width = 0"),
            ("width = 320", "width = 100000", "camera.sim.width = 100000"),
            ("noise_force_n = 0.007", "noise_force_n = inf", "force.sim.noise_force_n = inf"),
            ("noise_force_n = 0.007", "noise_force_n = -1", "force.sim.noise_force_n = -1"),
            ("fps = 30", "fps = nan", "camera.sim.fps = nan"),
            ("noise_force_n = 0.007", "noise_force_n = 0.007\ndropout_ms = -5", "force.sim.dropout_ms = -5"),
            ("height = 240", "heigth = 240", "camera.sim.heigth: unknown key"),
            # a table for a backend that is not selected is still checked
            ("[camera.sim]", "[camera.v4l2]\ndevice = \"/dev/video0\"\nfps = 0\n[camera.sim]", "camera.v4l2.fps = 0"),
            ("[camera.sim]", "[camera.nosuch]\n[camera.sim]", "camera.nosuch: unknown key"),
            ("[haptic.sim]\n", "[haptic.sim]\nmass_kg = -inf\n", "haptic.sim.mass_kg = -inf"),
            ("fz_max_n = 8.0\nfs_max_n = 3.0\n\n", "fz_max_n = 8.0\nfs_max_n = 3.0\nmu = 0\n\n", "sim.mu = 0"),
            # the sim sensor is slower than the control loop (500 Hz)
            ("rate_hz = 500\nnoise", "rate_hz = 400\nnoise", "control.rate_hz = 500: the force sensor (force.sim) "
                                                              "delivers only 400 Hz"),
            (f'model = "{MODEL}"', f'model = "{self.d}/no-such-model.h5"',
             f'estimator.model: "{self.d}/no-such-model.h5" does not exist'),
            ('runtime_dir = "', f'runtime_dir = "{long_dir}', f'server.runtime_dir = "{long_dir}{self.d}/run": '
                                                                "expected a directory short enough for its sockets"),
            ("[force.sim]", "[force.sim", "nailforced.toml:"),  # not TOML
        ]
        for old, new, said in cases:
            with self.subTest(new=new):
                path = self.edited_config(old, new)
                r = subprocess.run([NAILFORCED, "--check", "--config", path], capture_output=True, text=True,
                                   timeout=20)
                self.assertEqual(r.returncode, 78, f"--check: {r.stdout}{r.stderr}")
                self.assertIn(said, r.stderr)
                self.assertIn(path, r.stderr)  # the file the user gave
                self.assertTrue(r.stderr.startswith("<3>configuration refused: "), r.stderr)
                code, log = self.start_exit(path)
                self.assertEqual(code, 78, f"start: {log}")
                self.assertIn(said, log)
        self.assertFalse(os.path.exists(long_dir))
        missing = os.path.join(self.d, "no-such.toml")
        r = subprocess.run([NAILFORCED, "--check", "--config", missing], capture_output=True, text=True, timeout=20)
        self.assertEqual(r.returncode, 78, r.stderr)
        self.assertIn(missing, r.stderr)
        self.assertEqual(self.start_exit(missing)[0], 78)

    def test_a_sensor_slower_than_the_loop_found_at_start_is_a_configuration_error(self):
        # A replayed recording's rate is known only once the file is read (force.replay
        # without rate_hz): --check cannot tell; the start refuses with 78, not 1.
        session = os.path.join(os.path.dirname(MODEL), "calib.h5")
        path = self.edited_config("[force]\nbackend = \"sim\"\n[force.sim]\nrate_hz = 500\nnoise_force_n = 0.007\nseed = 1\n",
                                  f'[force]\nbackend = "replay"\n[force.replay]\npath = "{session}"\n')
        with open(path) as f:
            text = f.read()
        with open(path, "w") as f:
            f.write(text.replace("rate_hz = 500", "rate_hz = 5000", 1))
        r = subprocess.run([NAILFORCED, "--check", "--config", path], capture_output=True, text=True, timeout=20)
        self.assertEqual(r.returncode, 0, r.stderr)
        code, log = self.start_exit(path)
        self.assertEqual(code, 78, log)
        self.assertIn("<3>configuration refused: " + path + ": control.rate_hz = 5000: the force sensor (replay", log)

    def test_a_device_that_cannot_be_opened_is_a_start_failure_not_a_configuration_error(self):
        # Valid settings, missing hardware: exit 1, so systemd's Restart=on-failure retries
        # (the camera may be plugged in by then); --check, which opens nothing, says OK.
        path = self.edited_config("[camera]\nbackend = \"sim\"",
                                  f'[camera]\nbackend = "v4l2"\n[camera.v4l2]\ndevice = "{self.d}/video-absent"')
        r = subprocess.run([NAILFORCED, "--check", "--config", path], capture_output=True, text=True, timeout=20)
        self.assertEqual(r.returncode, 0, r.stderr)
        code, log = self.start_exit(path)
        self.assertEqual(code, 1, log)
        self.assertIn("<3>start-up failed: camera.v4l2.device = \"" + self.d + "/video-absent\": cannot open", log)


class NotifyTest(Base):
    def test_ready_watchdog_stall_stopping(self):
        ns = os.path.join(self.d, "notify.sock")
        n = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        n.bind(ns)
        n.settimeout(0.05)
        msgs = []  # (time, text)

        def pump(duration):
            t_end = time.time() + duration
            while time.time() < t_end:
                try:
                    msgs.append((time.time(), n.recv(4096).decode()))
                except socket.timeout:
                    pass

        dm = self.start(env={"NOTIFY_SOCKET": ns, "WATCHDOG_USEC": "200000"})
        t0 = time.time()
        while not any("READY=1" in m for _, m in msgs):
            self.assertLess(time.time() - t0, 20, dm.logtext())
            pump(0.2)
        self.assertTrue(any(m.startswith("STATUS=streaming") for _, m in msgs), msgs)
        msgs.clear()
        pump(1.0)
        pings = [t for t, m in msgs if "WATCHDOG=1" in m]
        self.assertGreaterEqual(len(pings), 5, msgs)  # every 50 ms .. 100 ms for a 200 ms watchdog
        # Stall the control thread: the pings must stop while it is stalled.
        c = Client(dm.control)
        r = c.request(cmd="debug_stall_control", ms=1500)
        self.assertEqual(r["type"], "reply", r)
        t_stall = time.time()
        msgs.clear()
        pump(1.5)
        late = [t - t_stall for t, m in msgs if "WATCHDOG=1" in m and t - t_stall > 0.25]
        self.assertEqual(late, [], "watchdog pings while the control thread was stalled")
        self.assertTrue(any("STATUS=stalled" in m for _, m in msgs), msgs)
        msgs.clear()
        pump(1.0)
        self.assertGreaterEqual(len([1 for _, m in msgs if "WATCHDOG=1" in m]), 5, "pings did not resume")
        c.close()
        msgs.clear()
        dm.p.send_signal(signal.SIGTERM)
        self.assertEqual(dm.p.wait(15), 0, dm.logtext())
        pump(0.3)
        self.assertTrue(any("STOPPING=1" in m for _, m in msgs), msgs)
        self.assertFalse(os.path.exists(dm.data), "socket left behind")
        self.assertFalse(os.path.exists(dm.control), "socket left behind")


class ClientsTest(Base):
    def test_32_clients_and_a_non_reader(self):
        dm = self.start()
        dm.wait_streaming()
        stalled = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.connect(dm.data)
        stalled.sendall(b'{"id":1,"cmd":"subscribe"}\n')
        clients = [Client(dm.data) for _ in range(32)]
        for c in clients:
            self.assertEqual(c.request(cmd="subscribe", topics=["predictions"])["type"], "reply")
        seqs = [[] for _ in clients]
        lat = []
        t_end = time.time() + 4.0
        while time.time() < t_end:
            for i, c in enumerate(clients):
                while True:
                    c.s.setblocking(False)
                    try:
                        m = json.loads(c.next_raw())
                    except (BlockingIOError, socket.timeout):
                        break
                    finally:
                        c.s.setblocking(True)
                    if m["type"] == "prediction":
                        seqs[i].append(m["seq"])
                        lat.append(time.clock_gettime_ns(time.CLOCK_MONOTONIC) - m["frame_t_ns"])
                    self.assertNotEqual(m["type"], "dropped", "a reading client lost messages")
            time.sleep(0.005)
        for s in seqs:
            self.assertGreaterEqual(len(s), 90, "fewer than 90 of ~120 frames in 4 s")
            self.assertEqual(s, list(range(s[0], s[0] + len(s))), "gap in seq for a reading client")
        lat.sort()
        print(f"\n32 clients: latency median {lat[len(lat)//2]/1e6:.2f} ms p99 {lat[int(.99*len(lat))]/1e6:.2f} ms "
              f"over {len(lat)} receipts", file=sys.stderr)
        # The non-reader lost its oldest messages and is told so when it reads again.
        st = clients[0].request(cmd="status")["status"]
        self.assertGreater(st["clients"]["dropped_messages"], 0, st)
        self.assertEqual(st["clients"]["data"], 33)
        stalled.settimeout(5)
        buf = b""
        dropped = None
        t0 = time.time()
        while dropped is None and time.time() - t0 < 5:
            buf += stalled.recv(65536)
            for line in buf.split(b"\n")[:-1]:
                m = json.loads(line)
                if m["type"] == "dropped":
                    dropped = m
        self.assertIsNotNone(dropped, "non-reading client was never told of its drops")
        self.assertGreater(dropped["count"], 0)
        for c in clients:
            c.close()
        stalled.close()
        self.assertEqual(dm.stop(), 0)

    def test_64_clients_at_30fps_no_gaps(self):
        # max_clients (64) readers on the data socket, read through one selector; the
        # status comes from the control socket (the data socket is full).
        import selectors
        dm = self.start()
        dm.wait_streaming()
        clients = [Client(dm.data) for _ in range(64)]
        for c in clients:
            self.assertEqual(c.request(cmd="subscribe", topics=["predictions"])["type"], "reply")
        extra = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        extra.settimeout(5)
        extra.connect(dm.data)  # the 65th: refused with a reason
        self.assertEqual(json.loads(extra.recv(4096).split(b"\n")[0])["code"], "too_many_clients")
        extra.close()
        sel = selectors.DefaultSelector()
        for i, c in enumerate(clients):
            c.s.setblocking(False)
            sel.register(c.s, selectors.EVENT_READ, i)
        seqs = [[] for _ in clients]
        lat = []
        t_end = time.time() + 4.0
        while time.time() < t_end:
            for key, _ in sel.select(0.1):
                c = clients[key.data]
                try:
                    c.buf += c.s.recv(1 << 20)
                except BlockingIOError:
                    continue
                *lines, c.buf = c.buf.split(b"\n")
                for line in lines:
                    m = json.loads(line)
                    self.assertNotEqual(m["type"], "dropped", "a reading client lost messages")
                    if m["type"] == "prediction":
                        seqs[key.data].append(m["seq"])
                        lat.append(time.clock_gettime_ns(time.CLOCK_MONOTONIC) - m["frame_t_ns"])
        for s in seqs:
            self.assertGreaterEqual(len(s), 90, "fewer than 90 of ~120 frames in 4 s")
            self.assertEqual(s, list(range(s[0], s[0] + len(s))), "gap in seq for a reading client")
        ctl = Client(dm.control)
        st = ctl.request(cmd="status")["status"]
        self.assertEqual(st["clients"]["data"], 64, st["clients"])
        self.assertEqual(st["clients"]["dropped_messages"], 0, st["clients"])
        lat.sort()
        print(f"\n64 clients: {len(lat)} predictions received, none lost; latency (Python reader included) "
              f"median {lat[len(lat)//2]/1e6:.2f} ms p99 {lat[int(.99*len(lat))]/1e6:.2f} ms", file=sys.stderr)
        for c in clients:
            c.close()
        ctl.close()
        self.assertEqual(dm.stop(), 0)

    def test_malformed_input_every_kind(self):
        dm = self.start()
        dm.wait_streaming()
        watcher = Client(dm.data)
        watcher.request(cmd="subscribe", topics=["predictions"])
        c = Client(dm.control)
        d = Client(dm.data)
        cases = [
            (c, b"this is not json\n", "malformed"),
            (c, b'{"cmd": "status"\n', "malformed"),
            (c, b'\xff\xfe{"cmd":"\xc3\x28"}\n', "malformed"),
            (c, b"[1, 2, 3]\n", "invalid_request"),
            (c, b'"just a string"\n', "invalid_request"),
            (c, b'{"id": 5}\n', "invalid_request"),
            (c, b'{"id": {"x": 1}, "cmd": "status"}\n', "invalid_request"),
            (c, b'{"id": 6, "cmd": 42}\n', "invalid_request"),
            (c, b'{"id": 7, "cmd": "launch_rockets"}\n', "unknown_command"),
            (c, b'{"id": 8, "cmd": "tare", "samples": "many"}\n', "invalid_value"),
            (c, b'{"id": 9, "cmd": "tare", "samples": -3}\n', "invalid_value"),
            (c, b'{"id": 10, "cmd": "record_start", "name": "../../etc/passwd"}\n', "invalid_value"),
            (c, b'{"id": 11, "cmd": "record_start", "meta": [1]}\n', "invalid_value"),
            (c, b'{"id": 12, "cmd": "model_load"}\n', "invalid_value"),
            (c, b'{"id": 13, "cmd": "model_load", "path": "/nonexistent/model.h5"}\n', "failed"),
            (c, b'{"id": 14, "cmd": "subscribe", "topics": ["gossip"]}\n', "invalid_value"),
            (c, b'{"id": 15, "cmd": "record_stop"}\n', "not_recording"),
            (c, b'{"id": 16, "cmd": "debug_stall_control", "ms": 0}\n', "invalid_value"),
            (d, b'{"id": 17, "cmd": "record_start"}\n', "not_permitted"),
            (d, b'{"id": 18, "cmd": "tare"}\n', "not_permitted"),
            (c, b"x" * 70000 + b"\n", "oversize"),
            (c, b'{"id": 19, "cmd": "status", "pad": "' + b"y" * 66000 + b'"}\n', "oversize"),
        ]
        for cl, raw, code in cases:
            cl.send_raw(raw)
            m = cl.wait_type("error")
            self.assertEqual(m["code"], code, (raw[:60], m))
            self.assertIn("message", m)
            self.assertIn("id", m)
            # The connection stays usable.
            self.assertEqual(cl.request(cmd="ping")["type"], "reply", raw[:60])
        # Blank lines are ignored; a request split across writes is fine.
        c.send_raw(b"\n\n")
        c.send_raw(b'{"id": 99, "cm')
        time.sleep(0.05)
        c.send_raw(b'd": "ping"}\n')
        self.assertEqual(c.wait_id(99)["type"], "reply")
        # Other clients were not affected: the watcher saw no gap.
        seq = [m["seq"] for m in (watcher.wait_type("prediction") for _ in range(10))]
        self.assertEqual(seq, list(range(seq[0], seq[0] + 10)))
        self.assertEqual(dm.stop(), 0)


class ClientExamplesTest(Base):
    def test_python_and_c_examples(self):
        dm = self.start()
        dm.wait_streaming()
        r = subprocess.run([sys.executable, os.path.join(SRC, "docs/client-examples/watch.py"), "--socket", dm.data,
                            "--count", "20", "--latency"], capture_output=True, text=True, timeout=30)
        self.assertEqual(r.returncode, 0, r.stderr)
        lines = [l for l in r.stdout.splitlines() if not l.startswith("#")]
        self.assertEqual(len(lines), 20, r.stdout)
        for l in lines:
            seq, t, fx, fy, fz = l.split()
            float(fz)  # the fixture model is loaded: every line carries a force
        self.assertIn("# latency median", r.stdout)
        print("\n" + r.stdout.splitlines()[-1], file=sys.stderr)
        r = subprocess.run([C_CLIENT, dm.data, "5"], capture_output=True, text=True, timeout=30)
        self.assertEqual(r.returncode, 0, r.stderr)
        out = [json.loads(l) for l in r.stdout.splitlines()]
        self.assertEqual(out[0]["type"], "hello")
        self.assertEqual([m["type"] for m in out[1:]], ["prediction"] * 5)
        # And against no daemon: a clear message.
        self.assertEqual(dm.stop(), 0)
        r = subprocess.run([C_CLIENT, dm.data, "1"], capture_output=True, text=True)
        self.assertEqual(r.returncode, 1)
        self.assertIn("not running", r.stderr)
        r = subprocess.run([sys.executable, os.path.join(SRC, "docs/client-examples/watch.py"), "--socket", dm.data],
                           capture_output=True, text=True)
        self.assertIn("not running", r.stderr)


class RecordingTest(Base):
    def cli(self, *args, env=None):
        e = dict(os.environ, NAILFORCE_RUNTIME_DIR=os.path.join(self.d, "run"))
        e.update(env or {})
        return subprocess.run([NAILFORCE, *args], capture_output=True, text=True, timeout=60, env=e)

    def test_record_via_cli_validates_and_predictions_track_force(self):
        dm = self.start()
        dm.wait_streaming()
        r = self.cli("status")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("state:      streaming", r.stdout)
        r = self.cli("tare", "--samples", "50")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("tared (#1)", r.stdout)
        r = self.cli("record", "start", "--name", "take1", "--meta", '{"subject": "P00", "finger": "index"}')
        self.assertEqual(r.returncode, 0, r.stderr)
        path = os.path.join(self.d, "sessions", "take1.h5")
        self.assertIn(path, r.stdout)
        r = self.cli("record", "start", "--name", "take2")
        self.assertEqual(r.returncode, 1)
        self.assertIn("busy", r.stderr)
        r = self.cli("watch", "-n", "60")
        self.assertEqual(r.returncode, 0, r.stderr)
        rows = [l.split() for l in r.stdout.splitlines() if not l.startswith("#")]
        self.assertEqual(len(rows), 60)
        r = self.cli("record", "stop")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("stopped: " + path, r.stdout)
        frames = int(r.stdout.split("(")[1].split()[0])
        self.assertGreaterEqual(frames, 55)
        # The file is a session `nailforce validate` reads; predictions follow the force.
        r = self.cli("validate", MODEL, path, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        v = json.loads(r.stdout)
        self.assertGreaterEqual(v["n"], 50, v)
        print(f"\nrecorded session: validate rms fx {v['rms_fx']:.3f} fy {v['rms_fy']:.3f} fz {v['rms_fz']:.3f} N "
              f"over {v['n']} frames", file=sys.stderr)
        self.assertLess(v["rms_fz"], 1.5, v)  # live frames include ramps: coloration lags force
        py = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else sys.executable  # Debian's h5py
        chk = subprocess.run([py, "-c", f"""
import h5py, json
f = h5py.File({path!r}, "r")
n = f["frames/t_ns"].shape[0]
assert f["frames/images"].shape[0] == n
for k in ["frames/frame_id", "pairing/wrench", "pairing/covered", "predictions/force", "predictions/cov",
          "predictions/quality", "predictions/flags", "predictions/seq"]:
    assert f[k].shape[0] == n, (k, f[k].shape, n)
assert f["forces/t_ns"].shape[0] > 10 * n
assert json.loads(f.attrs["meta_json"])["finger"] == "index"
assert (f["predictions/flags"][:] & 8).all(), "a frame without prediction"
print(n)
"""], capture_output=True, text=True)
        self.assertEqual(chk.returncode, 0, chk.stderr)
        self.assertEqual(dm.stop(), 0)
        # Not running / denied: clear messages and exit codes.
        r = self.cli("status")
        self.assertEqual(r.returncode, 4)
        self.assertIn("not running", r.stderr)

    def test_sigterm_while_recording_leaves_a_valid_file(self):
        # SIGTERM (systemd's stop) and SIGINT (Ctrl-C on a daemon in a terminal) alike:
        # the recording is flushed and closed, the daemon exits 0, the file is whole.
        for sig in (signal.SIGTERM, signal.SIGINT):
            dm = self.start()
            dm.wait_streaming()
            c = Client(dm.control)
            name = f"cut-{sig.name}"
            self.assertEqual(c.request(cmd="record_start", name=name)["type"], "reply")
            time.sleep(1.5)
            dm.p.send_signal(sig)
            self.assertEqual(dm.p.wait(15), 0, dm.logtext())
            r = self.cli("validate", MODEL, os.path.join(self.d, "sessions", name + ".h5"), "--json")
            self.assertEqual(r.returncode, 0, r.stderr)
            self.assertNotIn("warning", r.stderr)
            self.assertGreater(json.loads(r.stdout)["n"], 20)

    def test_record_start_refusals_say_what_is_wrong_and_never_overwrite(self):
        # Issue 15 item 9 and the hostile pass: a long name gets a length message, a name
        # starting with '-' is refused, the topic error lists every topic, and an existing
        # file is refused and left as it was.
        dm = self.start()
        dm.wait_streaming()
        c = Client(dm.control)
        sess = os.path.join(self.d, "sessions")
        e = c.request(cmd="record_start", name="a" * 300)
        self.assertEqual((e["type"], e["code"]), ("error", "invalid_value"), e)
        self.assertEqual(e["message"], '"name" is 300 characters; at most 255 (a file name, ".h5" included)')
        e = c.request(cmd="record_start", name="-rf")
        self.assertEqual((e["type"], e["code"]), ("error", "invalid_value"), e)
        self.assertIn("starts with '-'", e["message"])
        e = c.request(cmd="subscribe", topics=["gossip"])
        self.assertEqual(e["message"], 'unknown topic "gossip" (expected "predictions", "status" or "frames")')
        r = c.request(cmd="subscribe", topics=["frames"])
        self.assertEqual((r["frames"], r["predictions"]), (True, False), r)
        os.makedirs(sess, exist_ok=True)
        keep = os.path.join(sess, "keep.h5")
        with open(keep, "wb") as f:
            f.write(b"someone's data")
        e = c.request(cmd="record_start", name="keep")
        self.assertEqual((e["type"], e["code"]), ("error", "exists"), e)
        self.assertEqual(e["message"], keep + " already exists: a recording never overwrites a file (choose another name)")
        r = self.cli("record", "start", "--name", "keep.h5")
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("already exists", r.stderr)
        with open(keep, "rb") as f:
            self.assertEqual(f.read(), b"someone's data")
        self.assertEqual(sorted(os.listdir(sess)), ["keep.h5"])
        self.assertEqual(c.request(cmd="status")["status"]["recording"]["active"], False)
        self.assertEqual(dm.stop(), 0)

    def test_read_only_session_directory_is_refused_with_the_reason(self):
        sess = os.path.join(self.d, "sessions")
        wrap = nftest.small_tmpfs_wrap(sess, "1m", "ro")
        if wrap is None:
            self.skipTest("cannot mount a tmpfs here (needs unshare -m or -rm, and mount)")
        dm = self.start_wrapped(wrap)
        c = Client(dm.control)
        e = c.request(cmd="record_start", name="ro")
        self.assertEqual((e["type"], e["code"]), ("error", "io_error"), e)
        self.assertEqual(e["message"], os.path.join(sess, "ro.h5") + ": cannot create: Read-only file system")
        r = self.cli("record", "start", "--name", "ro2")
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("Read-only file system", r.stderr)
        st = c.request(cmd="status")["status"]
        self.assertEqual((st["state"], st["recording"]["active"]), ("streaming", False), st)
        self.assertEqual(dm.stop(), 0)

    def test_model_load_and_no_model(self):
        dm = self.start(model="")
        dm.wait_streaming_nomodel = None
        t0 = time.time()
        while True:
            try:
                c = Client(dm.control)
                break
            except (FileNotFoundError, ConnectionRefusedError):
                self.assertLess(time.time() - t0, 20)
                time.sleep(0.1)
        self.assertIsNone(c.hello["model"])
        c.request(cmd="subscribe", topics=["predictions"])
        m = c.wait_type("prediction")
        self.assertIsNone(m["force"])
        self.assertEqual(m["failure"], "no model loaded")
        self.assertTrue(m["flags"]["covered"])
        r = self.cli("model", "load", MODEL)
        self.assertEqual(r.returncode, 0, r.stderr)
        t0 = time.time()
        while True:
            m = c.wait_type("prediction")
            if m["force"] is not None:
                break
            self.assertLess(time.time() - t0, 5)
        self.assertEqual(len(m["cov"]), 9)
        self.assertIsNotNone(m["model_id"])
        self.assertEqual(dm.stop(), 0)

    def test_a_model_file_that_crashes_libhdf5_is_refused_and_the_daemon_lives(self):
        # tests/fuzz/known-libhdf5: a damaged file on which libhdf5 1.10.8 itself segfaults.
        crash_dir = os.path.join(SRC, "tests", "fuzz", "known-libhdf5", "model_file")
        bad = os.path.join(crash_dir, sorted(os.listdir(crash_dir))[0])
        dm = self.start()
        dm.wait_streaming()
        c = Client(dm.control)
        before = c.hello["model"]["id"]
        e = c.request(cmd="model_load", path=bad)
        self.assertEqual(e["type"], "error", e)
        self.assertIn(bad, e["message"])
        self.assertIn("crashed", e["message"])
        # The daemon is alive, streams, and predicts with the model it had.
        st = c.request(cmd="status")["status"]
        self.assertEqual(st["state"], "streaming")
        self.assertEqual(st["model"]["id"], before)
        c.request(cmd="subscribe", topics=["predictions"])
        m = c.wait_type("prediction")
        self.assertEqual(m["model_id"], before)
        # A truncated copy of a good model: refused by our reader, message relayed.
        trunc = os.path.join(self.d, "truncated.h5")
        with open(MODEL, "rb") as f, open(trunc, "wb") as g:
            g.write(f.read()[:4096])
        e = c.request(cmd="model_load", path=trunc)
        self.assertEqual(e["type"], "error", e)
        self.assertIn(trunc, e["message"])
        self.assertIsNone(dm.p.poll())
        c.close()
        self.assertEqual(dm.stop(), 0)

    def test_disk_full_stops_recording_not_prediction(self):
        # A 3 MB tmpfs as the session directory, in a private mount namespace: the disk
        # fills within a second or two of recording.
        sess = os.path.join(self.d, "sessions")
        os.makedirs(sess)
        probe = subprocess.run(["unshare", "-m", "sh", "-c", f"mount -t tmpfs -o size=3m tmpfs {sess}"],
                               capture_output=True)
        if probe.returncode != 0:
            self.skipTest("cannot mount a small tmpfs here (needs unshare -m and mount)")
        cfg = write_config(self.d)
        dm = Daemon.__new__(Daemon)
        dm.d = self.d
        dm.log = open(os.path.join(self.d, "daemon.log"), "w+")
        dm.p = subprocess.Popen(["unshare", "-m", "sh", "-c",
                                 f"mount -t tmpfs -o size=3m tmpfs {sess} && exec {NAILFORCED} --config {cfg}"],
                                stderr=dm.log, stdout=dm.log)
        dm.data = os.path.join(self.d, "run", "data.sock")
        dm.control = os.path.join(self.d, "run", "control.sock")
        self.daemons.append(dm)
        dm.wait_streaming()
        c = Client(dm.control)
        c.request(cmd="subscribe", topics=["predictions", "status"])
        r = c.request(cmd="record_start", name="nospace")
        self.assertEqual(r["type"], "reply", r)
        ev = None
        t0 = time.time()
        while ev is None:
            self.assertLess(time.time() - t0, 20, "recording never failed on a full disk")
            m = c.next()
            if m["type"] == "event" and m["event"] == "recording_failed":
                ev = m
        self.assertIn("disk full", ev["message"])
        # Prediction goes on, without gaps, and status says why recording stopped.
        seq = [c.wait_type("prediction")["seq"] for _ in range(10)]
        self.assertEqual(seq, list(range(seq[0], seq[0] + 10)))
        st = c.request(cmd="status")["status"]
        self.assertFalse(st["recording"]["active"])
        self.assertIn("disk full", st["recording"]["last_error"])
        self.assertEqual(c.request(cmd="record_stop")["code"], "not_recording")
        self.assertEqual(dm.stop(), 0)

    def test_disk_full_leaves_a_file_our_tools_and_h5py_read(self):
        # Issue 15 item 2: a 20 MB tmpfs as the session directory, recorded into until
        # full. The file the failed recording leaves is readable up to its last flush by
        # `nailforce validate` and by h5py: every per-frame dataset has the same length, the
        # force datasets too, and no frame in it is black (a row extended but never written).
        sess = os.path.join(self.d, "sessions")
        wrap = nftest.small_tmpfs_wrap(sess, "20m")
        if wrap is None:
            self.skipTest("cannot mount a small tmpfs here (needs unshare -m or -rm, and mount)")
        dm = self.start_wrapped(wrap)
        c = Client(dm.control)
        c.request(cmd="subscribe", topics=["status"])
        self.assertEqual(c.request(cmd="record_start", name="full")["type"], "reply")
        t0 = time.time()
        while True:
            self.assertLess(time.time() - t0, 60, "recording never failed on a full disk")
            m = c.next()
            if m["type"] == "event" and m["event"] == "recording_failed":
                break
        st = c.request(cmd="status")["status"]["recording"]
        self.assertGreater(st["flushed_frames"], 0, st)
        path = nftest.in_namespace(dm.p, os.path.join(sess, "full.h5"))
        r = self.cli("validate", MODEL, path, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        v = json.loads(r.stdout)
        self.assertGreaterEqual(v["n_total"], st["flushed_frames"], (v, st))
        py = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else sys.executable  # Debian's h5py
        chk = subprocess.run([py, "-c", f"""
import h5py, json
f = h5py.File({path!r}, "r")
n = f["frames/t_ns"].shape[0]
for k in ["frames/images", "frames/frame_id", "pairing/wrench", "pairing/n_samples", "pairing/covered",
          "predictions/seq", "predictions/publish_t_ns", "predictions/force", "predictions/cov",
          "predictions/quality", "predictions/flags"]:
    assert f[k].shape[0] == n, (k, f[k].shape, n)
assert f["forces/wrench"].shape[0] == f["forces/t_ns"].shape[0]
assert f["events/json"].shape[0] == f["events/t_ns"].shape[0]
black = [i for i in range(n) if f["frames/images"][i].max() == 0]
assert not black, ("black frames", black, n)
t = f["frames/t_ns"][:]
assert (t[1:] > t[:-1]).all() and t[0] > 0
print(json.dumps({{"n": n, "samples": int(f["forces/t_ns"].shape[0])}}))
"""], capture_output=True, text=True)
        self.assertEqual(chk.returncode, 0, chk.stderr)
        got = json.loads(chk.stdout)
        self.assertEqual(got["n"], v["n_total"])
        print(f"\nfull disk: {got['n']} frames readable ({st['flushed_frames']} flushed, "
              f"{st['frames']} written), {got['samples']} force samples", file=sys.stderr)
        self.assertEqual(dm.stop(), 0)


class LiveLagTest(Base):
    """Issue 3: a lag model's live predictions are lag-compensated (001 §VIII) by the
    adaptive compensator (estimator/dynamics.h), and the compensated force follows the
    measured force better than the model's own (tissue-state) estimate on the sim rig,
    whose images lag the force like a finger's."""

    def lag_model(self):
        path = os.path.join(self.d, "lag.h5")
        calib = os.path.join(os.path.dirname(MODEL), "calib.h5")
        r = subprocess.run([NAILFORCE, "fit", "-q", calib, "-o", path, "--method", "lag"],
                           capture_output=True, text=True, timeout=120)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("lag tau", r.stdout)
        return path

    def collect(self, dm, n):
        dm.wait_streaming()
        c = Client(dm.control)
        c.request(cmd="subscribe", topics=["predictions"])
        out = []
        while len(out) < n:
            m = c.wait_type("prediction")
            if m["force"] is not None and m["flags"]["covered"]:
                out.append(m)
        return out

    def test_lag_model_predictions_are_compensated_and_track_better(self):
        model = self.lag_model()
        dm = self.start(model=model)
        preds = self.collect(dm, 450)  # 15 s: refits of q every 150 frames
        self.assertEqual(dm.stop(), 0)
        self.assertTrue(all(m["lag_compensated"] for m in preds))
        self.assertTrue(all(len(m["force_raw"]) == 3 for m in preds))
        scored = preds[150:]  # after the first refit
        def rms(key):
            se = [0.0, 0.0, 0.0]
            for m in scored:
                for a in range(3):
                    se[a] += (m[key][a] - m["measured"]["force"][a]) ** 2
            return [(x / len(scored)) ** 0.5 for x in se]
        comp, raw = rms("force"), rms("force_raw")
        print(f"\nlive lag compensation over {len(scored)} frames: rms raw {raw[0]:.3f}/{raw[1]:.3f}/{raw[2]:.3f} "
              f"-> compensated {comp[0]:.3f}/{comp[1]:.3f}/{comp[2]:.3f} N", file=sys.stderr)
        for a in range(3):
            self.assertLess(comp[a], raw[a], a)
        # (measured here: 0.53 of the raw squared error, 0.163/0.175/0.220 -> 0.083/0.110/0.193 N)
        self.assertLess(sum(c * c for c in comp), 0.75 * sum(r * r for r in raw))
        # A compensated prediction's covariance is the filter's per-axis posterior.
        cov = preds[-1]["cov"]
        self.assertEqual([cov[1], cov[2], cov[3], cov[5], cov[6], cov[7]], [0.0] * 6)

    def test_compensation_can_be_switched_off(self):
        model = self.lag_model()
        cfg = nftest.sim_config(SRC, self.d, model=model,
                                replace=(("max_quality = 4.0", "max_quality = 4.0\nlag_compensation = false"),))
        dm = Daemon(self.d, cfg)
        self.daemons.append(dm)
        preds = self.collect(dm, 30)
        self.assertEqual(dm.stop(), 0)
        self.assertFalse(any(m["lag_compensated"] for m in preds))
        self.assertTrue(all(m["force_raw"] is None for m in preds))


class CrashTest(Base):
    def test_kill9_while_recording_leaves_the_file_readable_up_to_the_last_flush(self):
        dm = self.start()
        dm.wait_streaming()
        c = Client(dm.control)
        self.assertEqual(c.request(cmd="record_start", name="crash")["type"], "reply")
        # Wait for two flushes with at least 30 frames on disk: the recorder reports what
        # its last flush (H5Fflush + fsync) made durable.
        t0 = time.time()
        while True:
            rec = c.request(cmd="status")["status"]["recording"]
            if rec["flushes"] >= 2 and rec["flushed_frames"] >= 30:
                break
            self.assertLess(time.time() - t0, 30, rec)
            time.sleep(0.1)
        self.assertTrue(rec["active"], rec)
        self.assertGreater(rec["last_flush_t_ns"], 0)
        dm.p.send_signal(signal.SIGKILL)
        dm.p.wait(10)
        path = os.path.join(self.d, "sessions", "crash.h5")
        py = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else sys.executable  # Debian's h5py
        check = r"""
import sys, h5py, numpy as np
path, F, S, swmr = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "swmr"
f = h5py.File(path, "r", swmr=True) if swmr else h5py.File(path, "r")
t = f["frames/t_ns"]
per_frame = ["frames/images", "frames/frame_id", "pairing/wrench", "pairing/n_samples", "pairing/covered",
             "predictions/seq", "predictions/publish_t_ns", "predictions/force", "predictions/cov",
             "predictions/quality", "predictions/flags"]
assert t.shape[0] >= F, (t.shape, F)
for k in per_frame:
    assert f[k].shape[0] >= F, (k, f[k].shape, F)
t = t[:F]
assert (t > 0).all() and (np.diff(t) > 0).all(), "frame times not increasing"
assert (np.diff(f["frames/frame_id"][:F]) > 0).all()
seq = f["predictions/seq"][:F]
assert (np.diff(seq) == 1).all(), "prediction seq not consecutive"
imgs = f["frames/images"][:F]
assert (imgs.reshape(F, -1).max(axis=1) > 0).all(), "an empty image"
assert (f["predictions/flags"][:F] & 8).all(), "a frame without prediction"
assert np.isfinite(f["predictions/force"][:F]).all()
ft = f["forces/t_ns"]
assert ft.shape[0] >= S and f["forces/wrench"].shape[0] >= S, (ft.shape, S)
ft = ft[:S]
w = f["forces/wrench"][:S]
assert (np.diff(ft) == 2_000_000).all(), "force samples not every 2 ms"
# The pairing in the file is the mean of the file's own force samples over each window.
half = 5_000_000  # estimator.half_window_ms, default 5 (as `nailforce --window-ms`)
pw, pn = f["pairing/wrench"][:F], f["pairing/n_samples"][:F]
inside = 0
for i in range(F):
    lo, hi = t[i] - half, t[i] + half
    if lo < ft[0]:  # paired before the recording's first sample: only the first few frames
        assert inside == 0, ("a frame before the first sample after frame", i)
        continue
    assert hi <= ft[-1], ("a flushed frame whose window is not in the file", i)
    m = (ft >= lo) & (ft <= hi)
    assert m.sum() == pn[i], (i, m.sum(), pn[i])
    assert np.allclose(w[m].mean(axis=0), pw[i], atol=1e-9), i
    inside += 1
assert inside >= F - 10, (inside, F)
print(F, S, inside)
"""
        # 1. As it is after the crash: an SWMR reader opens it without any repair.
        r = subprocess.run([py, "-c", check, path, str(rec["flushed_frames"]), str(rec["flushed_samples"]), "swmr"],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 0, r.stderr)
        print(f"\nkill -9: flushed {rec['flushed_frames']} frames / {rec['flushed_samples']} samples, "
              f"all readable (frames, samples, windows checked: {r.stdout.strip()})", file=sys.stderr)
        # 2. After `h5clear -s` (docs/daemon.md), non-SWMR readers: h5py and `nailforce validate`.
        if shutil.which("h5clear") is None:
            return
        subprocess.run(["h5clear", "-s", path], check=True)
        r = subprocess.run([py, "-c", check, path, str(rec["flushed_frames"]), str(rec["flushed_samples"]), "plain"],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 0, r.stderr)
        r = subprocess.run([NAILFORCE, "validate", MODEL, path, "--json"], capture_output=True, text=True, timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertGreaterEqual(json.loads(r.stdout)["n"], rec["flushed_frames"] - 3)


class ReloadTest(Base):
    def edit(self, path, *pairs):
        with open(path) as f:
            text = f.read()
        for old, new in pairs:
            self.assertIn(old, text)
            text = text.replace(old, new, 1)
        with open(path, "w") as f:
            f.write(text)

    def sighup(self, dm, watcher):
        dm.p.send_signal(signal.SIGHUP)
        while True:
            m = watcher.next()
            if m["type"] == "event" and m["event"] in ("reloaded", "reload_refused"):
                return m

    def test_sighup_applies_what_is_safe_and_names_what_needs_a_restart(self):
        dm = self.start()
        dm.wait_streaming()
        cfg = os.path.join(self.d, "nailforced.toml")
        w = Client(dm.data)
        w.request(cmd="subscribe")
        self.assertNotIn("<7>", dm.logtext())  # log_level info: no debug lines yet
        self.edit(cfg, ('log_level = "info"', 'log_level = "debug"'),
                  ("max_quality = 4.0", "max_quality = 1000.0"),
                  ("client_queue = 64", "client_queue = 16\nmax_clients = 3"),
                  ("fps = 30", "fps = 15"),
                  ("rate_hz = 500          #", "rate_hz = 250          #"))
        ev = self.sighup(dm, w)
        self.assertEqual(ev["event"], "reloaded", ev)
        self.assertEqual(sorted(ev["applied"]), ["daemon.log_level", "estimator.max_quality", "server.client_queue",
                                                 "server.max_clients"], ev)
        self.assertEqual(sorted(ev["restart_pending"]), ["camera.sim.fps", "control.rate_hz"], ev)
        log = dm.logtext()
        self.assertIn('<6>reload: estimator.max_quality = 1000.0 (was 4.0): applied', log)
        self.assertIn('<5>reload: camera.sim.fps = 15 (in use: 30): cannot change while running; takes effect at '
                      'restart', log)
        self.assertIn('<5>reload: control.rate_hz = 250 (in use: 500)', log)
        # Applied: every later prediction is within the new quality limit. "Later": frames
        # exposed after the reload was confirmed (a frame already in the estimator when it
        # came was judged with the settings it started with, and may publish after it).
        t_reload = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        later = []
        while len(later) < 10:
            m = w.wait_type("prediction")
            if m["frame_t_ns"] > t_reload:
                later.append(m)
        self.assertTrue(all(m["flags"]["residual_ok"] for m in later), later)
        self.assertTrue(all(m["flags"]["registered"] for m in later))
        # Not applied: the camera still runs at 30 fps.
        dt = [b["frame_t_ns"] - a["frame_t_ns"] for a, b in zip(later, later[1:]) if b["seq"] == a["seq"] + 1]
        self.assertTrue(dt and all(abs(d - 33_333_333) <= 1 for d in dt), dt)
        st = w.request(cmd="status")["status"]
        self.assertEqual(st["config"]["reloads"], 1)
        self.assertEqual(sorted(st["config"]["restart_pending"]), ["camera.sim.fps", "control.rate_hz"])
        # Server limits: new clients see the new queue; a fourth data client is refused.
        c2, c3 = Client(dm.data), Client(dm.data)
        self.assertEqual(c2.hello["queue_messages"], 16)
        s4 = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s4.settimeout(10)
        s4.connect(dm.data)
        self.assertEqual(json.loads(s4.makefile().readline())["code"], "too_many_clients")
        s4.close()
        c3.close()
        log = dm.logtext()
        self.assertIn("<6>reload: daemon.log_level = 'debug' (was 'info'): applied", log)
        self.assertIn(f"<7>server: data client {c2.hello['client']} connected", log)  # debug lines now shown
        # A file that does not validate changes nothing and says why.
        self.edit(cfg, ("rate_hz = 250          #", "rate_hz = 0          #"))
        ev = self.sighup(dm, w)
        self.assertEqual(ev["event"], "reload_refused")
        self.assertIn("control.rate_hz", ev["message"])
        st = w.request(cmd="status")["status"]
        self.assertEqual((st["config"]["reloads"], st["config"]["reloads_refused"]), (1, 1))
        m = w.wait_type("prediction")
        self.assertTrue(m["flags"]["residual_ok"], m)
        # Model: unloading it through the file.
        self.edit(cfg, ("rate_hz = 0          #", "rate_hz = 500          #"), (f'model = "{MODEL}"', 'model = ""'))
        ev = self.sighup(dm, w)
        self.assertEqual(ev["applied"], ["estimator.model"], ev)
        self.assertIn("<6>reload: control.rate_hz = 500: back to the value in use", dm.logtext())
        self.assertEqual(sorted(ev["restart_pending"]), ["camera.sim.fps"], ev)
        t0 = time.time()
        while True:
            m = w.wait_type("prediction")
            if m["force"] is None:
                break
            self.assertLess(time.time() - t0, 5, "model still in use after the reload")
        self.assertEqual(m["failure"], "no model loaded")
        c2.close()
        w.close()
        self.assertEqual(dm.stop(), 0)


class SocketActivationTest(Base):
    def activated_config(self):
        cfg = write_config(self.d)
        os.makedirs(os.path.join(self.d, "run"), exist_ok=True)
        return cfg

    def finish(self, dm, passed, created):
        c = Client(dm.control)
        st = c.request(cmd="status")["status"]
        self.assertTrue(st["clients"]["socket_activated"], st["clients"])
        self.assertEqual(c.request(cmd="record_stop")["code"], "not_recording")  # the control socket's commands
        c.close()
        self.assertEqual(dm.stop(), 0, dm.logtext())
        for p in passed:  # systemd's sockets stay; they are not the daemon's to remove
            self.assertTrue(os.path.exists(p), p)
        for p in created:
            self.assertFalse(os.path.exists(p), p)

    def test_systemd_socket_activate(self):
        exe = shutil.which("systemd-socket-activate")
        if exe is None:
            self.skipTest("systemd-socket-activate not installed")
        cfg = self.activated_config()
        dm = Daemon.__new__(Daemon)
        dm.d = self.d
        dm.log = open(os.path.join(self.d, "daemon.log"), "w+")
        dm.data = os.path.join(self.d, "run", "data.sock")
        dm.control = os.path.join(self.d, "run", "control.sock")
        dm.p = subprocess.Popen([exe, "-l", dm.data, "-l", dm.control, "--fdname=data:control",
                                 NAILFORCED, "--config", cfg], stdout=dm.log, stderr=dm.log)
        self.daemons.append(dm)
        t0 = time.time()
        while not (os.path.exists(dm.data) and os.path.exists(dm.control)):
            self.assertLess(time.time() - t0, 10, dm.logtext())
            time.sleep(0.05)
        # The first connection starts the daemon (systemd-socket-activate execs it); it is
        # served, though it was made before the daemon existed.
        c = Client(dm.data, timeout=30)
        self.assertEqual(c.hello["socket"], "data")
        c.request(cmd="subscribe", topics=["predictions"])
        self.assertEqual(c.wait_type("prediction")["type"], "prediction")
        c.close()
        log = dm.logtext()
        self.assertIn(f"<6>server: data socket {dm.data} from systemd (fd 3)", log)
        self.assertIn(f"<6>server: control socket {dm.control} from systemd (fd 4)", log)
        self.finish(dm, [dm.data, dm.control], [])

    def test_fds_passed_by_hand_one_named_socket_and_a_stray(self):
        cfg = self.activated_config()
        data_path = os.path.join(self.d, "run", "data.sock")
        lst = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        lst.bind(data_path)
        lst.listen(16)
        stray = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        stray.bind(os.path.join(self.d, "stray.sock"))
        stray.listen(1)
        import fcntl
        hi = [fcntl.fcntl(s.fileno(), fcntl.F_DUPFD, 20) for s in (lst, stray)]
        # LISTEN_PID must be the daemon's own pid: bash sets it and execs in place (dash cannot
        # redirect fds above 9).
        sh = f'LISTEN_PID=$$ LISTEN_FDS=2 LISTEN_FDNAMES=data:junk exec "$0" "$@" 3<&{hi[0]} 4<&{hi[1]} {hi[0]}<&- {hi[1]}<&-'
        dm = Daemon.__new__(Daemon)
        dm.d = self.d
        dm.log = open(os.path.join(self.d, "daemon.log"), "w+")
        dm.data = data_path
        dm.control = os.path.join(self.d, "run", "control.sock")
        dm.p = subprocess.Popen(["bash", "-c", sh, NAILFORCED, "--config", cfg], pass_fds=hi, stdout=dm.log,
                                stderr=dm.log)
        self.daemons.append(dm)
        for fd in hi:
            os.close(fd)
        lst.close()  # the daemon holds its own copy now
        stray.close()
        dm.wait_streaming()
        log = dm.logtext()
        self.assertIn(f"<6>server: data socket {data_path} from systemd (fd 3)", log)
        self.assertIn("<4>server: closing passed socket 4 named 'junk'", log)
        self.assertIn(f"<6>server: control socket {dm.control} (mode 0660)", log)  # made by the daemon
        self.finish(dm, [data_path], [dm.control])


class RealtimeCgroupTest(Base):
    """SCHED_FIFO refused by a cgroup (cgroup v1 cpu.rt_runtime_us 0): the daemon names the
    cgroup and the file, and with runtime granted the same daemon gets SCHED_FIFO."""

    CPU = "/sys/fs/cgroup/cpu"

    def own_cpu_cgroup(self):
        with open("/proc/self/cgroup") as f:
            for line in f:
                _, ctrl, path = line.rstrip("\n").split(":", 2)
                if "cpu" in ctrl.split(","):
                    return path
        return None

    @staticmethod
    def read(path):
        with open(path) as f:
            return f.read().strip()

    def test_a_cgroup_without_realtime_runtime_is_named_and_runtime_grants_fifo(self):
        if os.geteuid() != 0 or not os.path.exists(os.path.join(self.CPU, "cpu.rt_runtime_us")):
            self.skipTest("needs root and the cgroup v1 cpu controller at " + self.CPU)
        parent = os.path.join(self.CPU, (self.own_cpu_cgroup() or "/").lstrip("/"))
        if int(self.read(os.path.join(parent, "cpu.rt_runtime_us"))) < 20000:
            self.skipTest(f"this test's own cgroup {parent} has no real-time runtime to give")
        cg = os.path.join(parent, f"nailforce-rt-test-{os.getpid()}")
        os.mkdir(cg)
        try:
            knob = os.path.join(cg, "cpu.rt_runtime_us")
            self.assertEqual(self.read(knob), "0")  # the kernel's default for a new cgroup

            def enter():
                with open(os.path.join(cg, "cgroup.procs"), "w") as f:
                    f.write(str(os.getpid()))

            def scheduling():
                dm = Daemon(self.d, nftest.sim_config(SRC, self.d, model=MODEL, fifo=True), preexec_fn=enter)
                self.daemons.append(dm)
                st = dm.wait_streaming()
                dm.stop()
                return st["force"]["scheduling"], dm.logtext()

            s0, log0 = scheduling()
            print(f"\nin a cgroup with cpu.rt_runtime_us 0: {s0}", file=sys.stderr)
            self.assertIn("SCHED_FIFO refused: Operation not permitted", s0)
            self.assertIn(f"has cpu.rt_runtime_us 0 ({knob})", s0)
            self.assertIn(f"has cpu.rt_runtime_us 0 ({knob})", log0)  # the warning names it too
            with open(knob, "w") as f:
                f.write("20000")  # 20 ms per 1 s period: ample for a 500 Hz loop of ~10 us ticks
            s1, _ = scheduling()
            print(f"with 20 ms of real-time runtime: {s1}", file=sys.stderr)
            self.assertEqual(s1, "SCHED_FIFO 80")
        finally:
            for _ in range(50):
                try:
                    os.rmdir(cg)
                    break
                except OSError:
                    time.sleep(0.1)


class SoakTest(Base):
    def test_short_soak_memory_flat_no_lost_frames_no_fd_growth(self):
        # CI's cut of scripts/soak (the 30-minute run is in docs/performance.md).
        r = subprocess.run([sys.executable, os.path.join(SRC, "scripts", "soak"), "--nailforced", NAILFORCED,
                            "--model", MODEL, "--seconds", "40", "--interval", "5", "--warmup", "10",
                            "--rt-priority", "0", "--record-seconds", "4", "--check"],
                           capture_output=True, text=True, timeout=120)
        print("\n" + r.stdout, file=sys.stderr)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)


if __name__ == "__main__":
    unittest.main(verbosity=2)
