#!/usr/bin/env python3
"""`nailforce view` end to end (issue 10, docs/view.md): nailforced on the sim rig, the view
process on 127.0.0.1:0, checked with urllib / http.client (python3 stdlib unittest).
Over 500 lines: the page's endpoints and their access rules, one method each, one daemon.

    test_view.py NAILFORCED NAILFORCE MODEL.h5 SOURCE_DIR [unittest args]

Waits are bounded; nothing asserts on wall-clock durations.
"""
import base64
import http.client
import json
import os
import re
import select
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import unittest
import urllib.error
import urllib.request
import warnings

warnings.simplefilter("ignore", ResourceWarning)

NAILFORCED, NAILFORCE, MODEL, SRC = sys.argv[1:5]
del sys.argv[1:5]


sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nftest  # noqa: E402


def write_config(d, extra_server=""):
    return nftest.sim_config(SRC, d, model=MODEL if os.path.exists(MODEL) else "", test_hooks=False,
                             replace=[("[server]\n", "[server]\n" + extra_server)])


def jpeg_size(b):
    """(width, height) from a JPEG's SOF marker."""
    assert b[:2] == b"\xff\xd8", "not a JPEG (no SOI)"
    i = 2
    while i < len(b):
        assert b[i] == 0xFF, "bad marker at %d" % i
        m = b[i + 1]
        seglen = struct.unpack(">H", b[i + 2:i + 4])[0]
        if m in (0xC0, 0xC1, 0xC2):
            h, w = struct.unpack(">HH", b[i + 5:i + 9])
            return w, h
        i += 2 + seglen
    raise AssertionError("no SOF marker")


class Lines:
    """NDJSON over a Unix socket."""

    def __init__(self, path):
        self.s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.s.settimeout(10)
        self.s.connect(path)
        self.buf = b""
        self.hello = self.next()

    def next(self):
        while b"\n" not in self.buf:
            c = self.s.recv(1 << 20)
            if not c:
                raise EOFError
            self.buf += c
        line, self.buf = self.buf.split(b"\n", 1)
        return json.loads(line)

    def send(self, **j):
        self.s.sendall((json.dumps(j) + "\n").encode())

    def wait(self, pred, limit=2000):
        for _ in range(limit):
            m = self.next()
            if pred(m):
                return m
        raise AssertionError("message not seen in %d" % limit)


class View:
    def __init__(self, args, user=None, exe=None):
        cmd = [exe or NAILFORCE, "view", "--listen", "127.0.0.1:0"] + args
        if user:
            cmd = ["setpriv", "--reuid", str(user), "--regid", str(user), "--clear-groups"] + cmd
        # Another user may not enter the build directory (the checkout below a 0700 parent).
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  cwd="/" if user else None)
        line = self.p.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        if not m:
            self.p.kill()
            raise AssertionError("no address printed: %r %s" % (line, self.p.stderr.read()))
        self.port = int(m.group(1))
        self.base = "http://127.0.0.1:%d" % self.port

    def get(self, path, timeout=10):
        try:
            with urllib.request.urlopen(self.base + path, timeout=timeout) as r:
                return r.status, r.headers, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.headers, e.read()

    def raw(self, method, path, headers=None, body=None):
        """Without any client-side path normalisation."""
        c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
        c.putrequest(method, path, skip_accept_encoding=True)
        for k, v in (headers or {}).items():
            c.putheader(k, v)
        if body is not None:
            c.putheader("Content-Length", str(len(body)))
        c.endheaders(body.encode() if body is not None else None)
        r = c.getresponse()
        data = r.read()
        c.close()
        return r.status, data

    def post(self, path, body="{}", header=True):
        h = {"Content-Type": "application/json"}
        if header:
            h["X-Nailforce-View"] = "1"
        s, data = self.raw("POST", path, h, body)
        return s, json.loads(data) if data else None

    def stop(self):
        return nftest.stop_process(self.p, what="nailforce view")


def sse_events(view, want, deadline_s=20, until=None):
    """Reads /events until every type in `want` was seen, or until(type, data) is true
    (bounded by deadline_s); returns {type: [data...]}."""
    seen = {}
    r = urllib.request.urlopen(view.base + "/events", timeout=deadline_s)
    assert r.headers.get("Content-Type", "").startswith("text/event-stream"), r.headers
    t_end = time.time() + deadline_s
    ev = None
    done = False
    while time.time() < t_end and not done and not (want and all(w in seen for w in want)):
        line = r.readline().decode()
        if not line:
            break
        line = line.rstrip("\n")
        if line.startswith("event: "):
            ev = line[7:]
        elif line.startswith("data: ") and ev:
            seen.setdefault(ev, []).append(json.loads(line[6:]))
            done = until is not None and until(ev, seen[ev][-1])
        elif line == "":
            ev = None
    r.close()
    return seen


ARTIFACTS = os.environ.get("NF_TEST_ARTIFACTS", "")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class Browser:
    """Debian's headless Chromium driven over the DevTools protocol on a pipe
    (--remote-debugging-pipe: NUL-separated JSON on fds 3 and 4; no extra packages), in
    real time: timers, images and the event stream run as in a user's browser."""

    def __init__(self, url):
        self.prof = tempfile.mkdtemp(prefix="nfview-chromium-", dir="/tmp")
        r_cmd, self.w = os.pipe()
        self.r, w_res = os.pipe()

        def fds():
            os.dup2(r_cmd, 3)
            os.dup2(w_res, 4)

        self.p = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
             "--user-data-dir=" + self.prof, "--window-size=1400,1000", "--remote-debugging-pipe", "about:blank"],
            pass_fds=(3, 4), preexec_fn=fds, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(r_cmd)
        os.close(w_res)
        self.buf, self.n = b"", 0
        target = self.call("Target.createTarget", {"url": url})["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]

    def call(self, method, params=None, session=None, timeout=60):
        self.n += 1
        m = {"id": self.n, "method": method, "params": params or {}}
        if session:
            m["sessionId"] = session
        os.write(self.w, json.dumps(m).encode() + b"\0")
        t_end = time.time() + timeout
        while True:
            while b"\0" in self.buf:
                msg, self.buf = self.buf.split(b"\0", 1)
                j = json.loads(msg)
                if j.get("id") == self.n:
                    if "error" in j:
                        raise AssertionError("%s: %s" % (method, j["error"]))
                    return j["result"]
            rem = t_end - time.time()
            if rem <= 0:
                raise AssertionError("chromium: no answer to " + method)
            if select.select([self.r], [], [], rem)[0]:
                c = os.read(self.r, 1 << 20)
                if not c:
                    raise AssertionError("chromium exited")
                self.buf += c

    def eval(self, expr):
        r = self.call("Runtime.evaluate", {"expression": expr, "returnByValue": True}, self.session)
        return r["result"].get("value")

    def wait(self, expr, limit_s=60):
        """Polls a JS expression until it is truthy (bounded); returns its value."""
        t_end = time.time() + limit_s
        while time.time() < t_end:
            v = self.eval(expr)
            if v:
                return v
            time.sleep(0.25)
        raise AssertionError("page: %s never true; counters %s, errors %s" % (
            expr, self.eval("JSON.stringify(document.getElementById('counters').dataset)"),
            self.eval("document.getElementById('errors').textContent")))

    def screenshot(self, path):
        png = self.call("Page.captureScreenshot", {"format": "png"}, self.session)["data"]
        with open(path, "wb") as f:
            f.write(base64.b64decode(png))
        return path

    def close(self):
        try:
            self.call("Browser.close", timeout=10)
            self.p.wait(10)
        except Exception:
            self.p.kill()
            self.p.wait()
        os.close(self.w)
        os.close(self.r)
        shutil.rmtree(self.prof, ignore_errors=True)


def artifact(name):
    d = ARTIFACTS or tempfile.gettempdir()
    os.makedirs(d, exist_ok=True)
    return os.path.join(d, name)


class ViewTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.d = tempfile.mkdtemp(prefix="nfview-", dir="/tmp")
        os.chmod(cls.d, 0o755)  # another user's view must reach the data socket (0666)
        cls.log = open(os.path.join(cls.d, "daemon.log"), "w+")
        cls.daemon = subprocess.Popen([NAILFORCED, "--config", write_config(cls.d)], stdout=cls.log, stderr=cls.log)
        cls.data = os.path.join(cls.d, "run", "data.sock")
        cls.control = os.path.join(cls.d, "run", "control.sock")
        t_end = time.time() + 30
        while True:
            assert cls.daemon.poll() is None, "nailforced exited"
            try:
                c = Lines(cls.data)
                c.send(id=1, cmd="status")
                st = c.wait(lambda m: m.get("id") == 1)["status"]
                c.s.close()
                if st["state"] == "streaming" and st["estimator"]["frames"] > 0:
                    break
            except (FileNotFoundError, ConnectionRefusedError, socket.timeout, EOFError):
                pass
            assert time.time() < t_end, "nailforced not streaming"
            time.sleep(0.1)
        os.chmod(os.path.join(cls.d, "run"), 0o755)
        # A report, as a calibration run writes it, and a symlink out of the sessions directory.
        rep = os.path.join(cls.d, "sessions", "S00-report")
        os.makedirs(rep, exist_ok=True)
        with open(os.path.join(rep, "index.html"), "w") as f:
            f.write("<html><body>validation report S00</body></html>")
        os.symlink("/etc", os.path.join(cls.d, "sessions", "escape"))
        cls.view = View(["--runtime-dir", os.path.join(cls.d, "run")])

    @classmethod
    def tearDownClass(cls):
        rc = cls.view.stop()
        try:
            nftest.stop_process(cls.daemon, timeout=20, what="nailforced")
        finally:
            shutil.rmtree(cls.d, ignore_errors=True)
        assert rc == 0, "view exit code %s" % rc

    def test_page(self):
        s, h, body = self.view.get("/")
        self.assertEqual(s, 200)
        self.assertTrue(h["Content-Type"].startswith("text/html"), h)
        page = body.decode()
        for needle in ("nailforce live view", 'new EventSource("/events")', "/js/chart.js", "/frame.jpg", "Guided display"):
            self.assertIn(needle, page)
        s, h, js = self.view.get("/js/chart.js")
        if os.path.exists("/usr/share/javascript/chart.js/chart.min.js"):
            self.assertEqual(s, 200)
            self.assertIn(b"Chart", js[:4000] + js[-4000:])

    def test_events_status_and_predictions(self):
        ev = sse_events(self.view, ["status", "prediction", "link", "frame"])
        self.assertIn("status", ev, ev.keys())
        self.assertIn("prediction", ev, ev.keys())
        self.assertTrue(ev["link"][-1]["connected"], ev["link"])
        self.assertIn(ev["status"][-1]["state"], ("streaming", "starting"))
        for batch in ev["prediction"]:
            self.assertIsInstance(batch, list)
            for p in batch:
                self.assertEqual(p["type"], "prediction")
                self.assertIn("measured", p)
        seqs = [p["seq"] for b in ev["prediction"] for p in b]
        self.assertEqual(seqs, sorted(seqs))
        f = ev["frame"][-1]
        self.assertNotIn("jpeg_b64", f)  # the image itself is /frame.jpg
        self.assertEqual((f["width"], f["height"]), (320, 240))

    def test_rate_limit_batches_and_keeps_every_prediction(self):
        # --max-hz 2: at most two writes a second to this browser; the predictions that
        # arrive in between are batched into the next write, none is left out.
        v = View(["--runtime-dir", os.path.join(self.d, "run"), "--max-hz", "2"])
        try:
            n = [0]

            def enough(ev, data):
                n[0] += ev == "prediction"
                return n[0] >= 5

            ev = sse_events(v, [], deadline_s=60, until=enough)
        finally:
            self.assertEqual(v.stop(), 0)
        batches = ev["prediction"][1:]  # the first is the backlog
        self.assertGreaterEqual(len(batches), 4)
        seqs = [p["seq"] for b in batches for p in b]
        self.assertEqual(seqs, list(range(seqs[0], seqs[0] + len(seqs))))  # contiguous: nothing dropped
        self.assertGreater(max(len(b) for b in batches), 1)  # 30 fps into 2 writes/s: batched

    def test_frame_jpg(self):
        t_end = time.time() + 15
        while True:
            s, h, b = self.view.get("/frame.jpg")
            if s == 200 or time.time() > t_end:
                break
            time.sleep(0.2)
        self.assertEqual(s, 200)
        self.assertEqual(h["Content-Type"], "image/jpeg")
        self.assertEqual(b[-2:], b"\xff\xd9")
        self.assertEqual(jpeg_size(b), (320, 240))  # the sim camera is 320x240: not scaled

    def test_frames_topic_on_the_daemon(self):
        c = Lines(self.data)
        c.send(id=1, cmd="subscribe", topics=["frames"])
        r = c.wait(lambda m: m.get("id") == 1)
        self.assertEqual((r["frames"], r["predictions"], r["status"]), (True, False, False), r)
        frames = [c.wait(lambda m: m.get("type") == "frame") for _ in range(3)]
        c.s.close()
        for f in frames:
            for k in ("seq", "frame_id", "t_ns", "width", "height", "jpeg_b64", "roi"):
                self.assertIn(k, f)
            self.assertLessEqual(f["width"], 320)
            self.assertEqual(jpeg_size(base64.b64decode(f["jpeg_b64"])), (f["width"], f["height"]))
        self.assertLess(frames[0]["seq"], frames[1]["seq"])
        if os.path.exists(MODEL):  # registered: the crop box is there
            roi = [f["roi"] for f in frames if f["roi"]]
            self.assertTrue(roi, frames[0])
            self.assertEqual(len(roi[0]["corners"]), 4)
        # The reply to an unknown topic still names the known ones.
        c = Lines(self.data)
        c.send(id=2, cmd="subscribe", topics=["frames", "bogus"])
        e = c.wait(lambda m: m.get("id") == 2)
        self.assertEqual(e["type"], "error")
        self.assertEqual(e["code"], "invalid_value")
        c.s.close()

    def test_preview_fps_is_validated(self):
        for bad in ("preview_fps = -1\n", "preview_fps = 31\n", 'preview_fps = "5"\n'):
            d = tempfile.mkdtemp(prefix="nfview-cfg-", dir="/tmp")
            try:
                r = subprocess.run([NAILFORCED, "--check", "--config", write_config(d, bad)],
                                   capture_output=True, text=True, timeout=20)
                self.assertNotEqual(r.returncode, 0, bad)
                self.assertIn("server.preview_fps", r.stderr)
            finally:
                shutil.rmtree(d, ignore_errors=True)

    def test_report_served_read_only(self):
        s, h, b = self.view.get("/report/S00-report/")
        self.assertEqual(s, 200, b)
        self.assertIn(b"validation report S00", b)
        s, h, b = self.view.get("/api/state")
        st = json.loads(b)
        self.assertIn("S00-report/", st["reports"])
        s, _ = self.view.raw("POST", "/report/S00-report/index.html", {}, "x")
        self.assertIn(s, (404, 405))

    def test_report_path_traversal_refused(self):
        for path in ("/report/../../etc/passwd", "/report/%2e%2e/%2e%2e/etc/passwd",
                     "/report/S00-report/../../../../etc/passwd", "/report/..%2f..%2f..%2fetc%2fpasswd",
                     "/report/escape/passwd", "/report//etc/passwd"):
            s, body = self.view.raw("GET", path)
            self.assertIn(s, (400, 403, 404), path)
            self.assertNotIn(b"root:", body, path)

    def test_non_loopback_listen_refused(self):
        for addr in ("0.0.0.0:0", "192.0.2.1:8470", "[::]:0"):
            r = subprocess.run([NAILFORCE, "view", "--listen", addr, "--runtime-dir", os.path.join(self.d, "run")],
                               capture_output=True, text=True, timeout=20)
            self.assertEqual(r.returncode, 2, addr)
            self.assertIn("not a loopback address", r.stderr)
            self.assertIn("--allow-remote", r.stderr)
            self.assertIn("ssh -L", r.stderr)

    def test_control_forwarded_when_the_socket_opens(self):
        s, j = self.view.post("/control/tare", header=False)
        self.assertEqual(s, 400)  # no X-Nailforce-View: a cross-site form cannot post here
        st = json.loads(self.view.get("/api/state")[2])
        self.assertTrue(st["control"]["available"], st["control"])
        s, j = self.view.post("/control/tare")
        self.assertEqual(s, 200, j)
        self.assertEqual(j["cmd"], "tare")
        self.assertIn("tare_generation", j)
        s, j = self.view.post("/control/calibrate/clear")  # nothing latched: the daemon's refusal comes back
        self.assertEqual(s, 409, j)
        self.assertIn("not_latched", j["message"])

    def test_control_refused_when_the_socket_does_not_open(self):
        v = View(["--runtime-dir", os.path.join(self.d, "run"), "--control-socket", os.path.join(self.d, "none.sock")])
        try:
            st = json.loads(v.get("/api/state")[2])
            self.assertFalse(st["control"]["available"])
            s, j = v.post("/control/calibrate/stop")
            self.assertEqual(s, 403, j)
            self.assertEqual(j["error"], "read_only")
        finally:
            self.assertEqual(v.stop(), 0)

    @unittest.skipUnless(os.geteuid() == 0 and shutil.which("setpriv"), "needs root to run the view as another user")
    def test_control_refused_by_the_socket_mode(self):
        # The view as user nobody: the data socket (0666) opens, the control socket (0660,
        # root's group) does not, so the page is read-only and control posts are refused.
        # nobody runs a copy staged under /tmp: the build tree may be out of its reach.
        stage, (exe,) = nftest.stage_for_others(NAILFORCE)
        self.addCleanup(shutil.rmtree, stage, True)
        if subprocess.run(["setpriv", "--reuid", "65534", "--regid", "65534", "--clear-groups", "test", "-x", exe]).returncode:
            self.skipTest(f"{exe} is not executable by user nobody (/tmp mounted noexec?)")
        v = View(["--runtime-dir", os.path.join(self.d, "run")], user=65534, exe=exe)
        try:
            ev = sse_events(v, ["status"])
            self.assertIn("status", ev)
            st = json.loads(v.get("/api/state")[2])
            self.assertFalse(st["control"]["available"])
            self.assertIn("access denied", st["control"]["message"])
            s, j = v.post("/control/calibrate/stop")
            self.assertEqual(s, 403, j)
            self.assertEqual(j["error"], "read_only")
        finally:
            self.assertEqual(v.stop(), 0)

    @unittest.skipUnless(CHROMIUM, "Debian's chromium is not installed")
    def test_browser_live_page(self):
        # The real page in headless Chromium: the event stream feeds the plots (every
        # prediction, none missing: the camera's rate), the camera image loads, status fills.
        b = Browser(self.view.base + "/")
        try:
            counters = "document.getElementById('counters').dataset"
            # Every prediction reaches the plots (no gap in seq: the camera's rate), camera
            # images load and are drawn with the overlay, the link and status fill in.
            b.wait(counters + ".predictions > 60")
            b.wait(counters + ".frames > 2")
            self.assertEqual(b.eval(counters + ".gaps"), "0")
            self.assertEqual(b.eval("document.getElementById('errors').textContent"), "")
            self.assertEqual(b.eval("document.getElementById('link').textContent"), "connected")
            self.assertIn("320×240", b.eval("document.getElementById('camsub').textContent"))
            self.assertIn(" fps", b.eval("document.getElementById('rig').textContent"))
            self.assertEqual(b.eval("document.getElementById('access').textContent"), "control")
            n0 = int(b.eval(counters + ".predictions"))
            b.wait(counters + ".predictions > %d" % (n0 + 30))  # still flowing
            self.assertEqual(b.eval(counters + ".gaps"), "0")
            with open(b.screenshot(artifact("view.png")), "rb") as f:
                self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")
        finally:
            b.close()

    def test_z_calibration_progress_and_target(self):
        # A run started from the CLI shows on the view: progress, the cone and the current target.
        r = subprocess.run([NAILFORCE, "calibrate", "--runtime-dir", os.path.join(self.d, "run"), "--subject", "S00",
                            "--df", "2", "--hold", "0.5", "--validation-points", "6", "--no-wait"],
                           capture_output=True, text=True, timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        try:
            ev = sse_events(self.view, [], deadline_s=90, until=lambda e, d: e == "calibration" and d.get("target"))
            targets = [c for c in ev.get("calibration", []) if c.get("target")]
            cal = targets[-1] if targets else None
            self.assertIsNotNone(cal, "no calibration message with a target")
            self.assertGreater(cal["setpoints"], 0)
            self.assertEqual(len(cal["target"]), 3)
            self.assertIn("mu", cal["cone"])
            self.assertIn(cal["phase"], ("calibration", "validation"))
            if CHROMIUM:  # the page shows the run: setpoint i/n and the guided display's target
                b = Browser(self.view.base + "/")
                try:
                    b.wait("/\\d+ \\/ %d \\((calibration|validation)/.test(document.getElementById('cal').textContent)"
                           % cal["setpoints"])
                    b.wait("document.getElementById('guidednote').textContent.startsWith('target [')")
                    b.screenshot(artifact("view-calibration.png"))
                finally:
                    b.close()
        finally:
            s, j = self.view.post("/control/calibrate/stop")
            self.assertEqual(s, 200, j)
            subprocess.run([NAILFORCE, "calibrate", "stop", "--runtime-dir", os.path.join(self.d, "run")],
                           capture_output=True, timeout=60)
            for _ in range(50):
                s, j = self.view.post("/control/calibrate/clear")
                if s == 200 or "not_latched" in str(j):
                    break
                time.sleep(0.2)


if __name__ == "__main__":
    unittest.main()
