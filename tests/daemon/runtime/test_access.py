#!/usr/bin/env python3
"""Access control with real users and groups (docs/reliability.md "Access", issue 9).

    test_access.py NAILFORCED MODEL.h5 SOURCE_DIR NAILFORCE [unittest args]

As root, creates system groups nf-test-data, nf-test-control and users nf-test-ro (group
nf-test-data), nf-test-ctl (group nf-test-control), nf-test-out (neither), starts
nailforced on config/sim.toml with the data socket root:nf-test-data 0660 and the control
socket root:nf-test-control 0660, and acts as each user (a forked child with its uid, gid
and no other groups):
  - nf-test-ro subscribes and receives predictions on the data socket, is refused control
    commands there (not_permitted), and cannot connect to the control socket (EACCES);
  - nf-test-ctl sends calibrate_status, record_start and record_stop on the control
    socket; the daemon logs each control command with the peer's uid (SO_PEERCRED);
  - nf-test-out can connect to neither;
  - with the control socket's file mode opened to everyone (0666), the daemon itself still
    refuses control clients outside nf-test-control (not_permitted, logged with the uid).
The users and groups are removed in teardown, whatever happened. Not root: exit 77 (skip).
Everything the test users run or reach lives under /tmp, not in the checkout: the sockets
in the test's 0755 directory, the CLI as a copy staged there (nftest.stage_for_others), so the
test passes wherever the checkout sits, even below a directory they cannot enter (0700).
The daemon, its config and the model are root's.
"""
import errno
import grp
import json
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import unittest

NAILFORCED, MODEL, SRC, BUILT_NAILFORCE = sys.argv[1:5]
del sys.argv[1:5]
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nftest  # noqa: E402

NAILFORCE = STAGE = None  # the CLI as the test users run it: a copy staged in STAGE (setUpModule)


def setUpModule():
    global NAILFORCE, STAGE
    STAGE, (NAILFORCE,) = nftest.stage_for_others(BUILT_NAILFORCE)


def tearDownModule():
    shutil.rmtree(STAGE, ignore_errors=True)

GROUPS = ["nf-test-data", "nf-test-control"]
USERS = {"nf-test-ro": "nf-test-data", "nf-test-ctl": "nf-test-control", "nf-test-out": None}

def child(path, actions):
    """Runs as the test user (in a forked child): connects, performs the actions, returns
    what happened."""
    out = {"uid": os.getuid(), "gid": os.getgid(), "groups": os.getgroups()}
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(10)
    try:
        s.connect(path)
    except OSError as e:
        out["connect"] = errno.errorcode.get(e.errno, str(e.errno))
        return out
    out["connect"] = "ok"
    if actions == "cli":  # the CLI's view of the same socket
        s.close()
        r = subprocess.run([NAILFORCE, "record", "stop", "--runtime-dir", os.path.dirname(path)],
                           capture_output=True, text=True, timeout=30)
        out["cli"] = [r.returncode, r.stderr]
        return out
    buf = b""

    def nxt():
        nonlocal buf
        while b"\n" not in buf:
            c = s.recv(65536)
            if not c:
                raise EOFError("closed by the daemon")
            buf += c
        line, buf = buf.split(b"\n", 1)
        return json.loads(line)

    out["hello"] = nxt()
    out["replies"] = []
    for i, a in enumerate(actions):
        if a == "predictions":
            got = []
            while len(got) < 5:
                m = nxt()
                if m["type"] == "prediction":
                    got.append(m["seq"])
            out["replies"].append({"predictions": got})
            continue
        s.sendall((json.dumps(dict(a, id=i + 1)) + "\n").encode())
        while True:
            m = nxt()
            if m.get("type") in ("reply", "error") and m.get("id") == i + 1:
                out["replies"].append(m)
                break
    s.close()
    return out


def run(cmd, check=True):
    return subprocess.run(cmd, capture_output=True, text=True, check=check)


def remove_accounts():
    for u in USERS:
        run(["userdel", u], check=False)
    for g in GROUPS:
        run(["groupdel", g], check=False)


class AccessTest(unittest.TestCase):
    def setUp(self):
        remove_accounts()  # leftovers of an interrupted run
        self.addCleanup(remove_accounts)
        for g in GROUPS:
            run(["groupadd", "--system", g])
        for u, g in USERS.items():
            cmd = ["useradd", "--system", "--no-create-home", "--home-dir", "/nonexistent", "--shell",
                   "/usr/sbin/nologin"]
            cmd += ["--gid", g] if g else ["--gid", "nogroup"]
            run(cmd + [u])
        self.d = tempfile.mkdtemp(prefix="nfacc-", dir="/tmp")
        self.addCleanup(shutil.rmtree, self.d, True)
        os.chmod(self.d, 0o755)  # the users must reach the sockets; the sockets' modes decide
        os.makedirs(os.path.join(self.d, "run"), mode=0o755)
        os.makedirs(os.path.join(self.d, "sessions"), mode=0o755)

    def start(self, control_mode="0o660"):
        conf = nftest.sim_config(SRC, self.d, model=MODEL, test_hooks=False, replace=[
            ("data_mode = 0o666", 'data_mode = 0o660\ndata_group = "nf-test-data"'),
            ("control_mode = 0o660", f'control_mode = {control_mode}\ncontrol_group = "nf-test-control"')])
        self.log = open(os.path.join(self.d, "daemon.log"), "w+")
        self.p = subprocess.Popen([NAILFORCED, "--config", conf], stdout=self.log, stderr=self.log,
                                  env=dict(os.environ, NOTIFY_SOCKET=""))
        self.addCleanup(self.kill)
        self.data = os.path.join(self.d, "run", "data.sock")
        self.control = os.path.join(self.d, "run", "control.sock")
        t0 = time.time()
        while not (os.path.exists(self.data) and os.path.exists(self.control)):
            if self.p.poll() is not None or time.time() - t0 > 20:
                self.fail("nailforced did not start: " + self.logtext())
            time.sleep(0.1)

    def kill(self):
        nftest.stop_process(self.p, what="nailforced")

    def logtext(self):
        self.log.flush()
        with open(self.log.name) as f:
            return f.read()

    def as_user(self, user, path, actions):
        """fork; the child drops to the user's uid and gid with no other groups, runs child()
        and sends its result back through a pipe."""
        pw = pwd.getpwnam(user)
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                os.close(r)
                os.chdir("/")  # not the build directory, which the user may not enter
                os.setgroups([])
                os.setgid(pw.pw_gid)
                os.setuid(pw.pw_uid)
                res = child(path, actions)
            except BaseException as e:  # reported to the parent, never raised in the child
                res, code = {"exception": repr(e)}, 1
            with os.fdopen(w, "w") as f:
                f.write(json.dumps(res))
            os._exit(code)
        os.close(w)
        with os.fdopen(r) as f:
            text = f.read()
        _, status = os.waitpid(pid, 0)
        out = json.loads(text)
        self.assertEqual(os.waitstatus_to_exitcode(status), 0, f"{user}: {out}")
        self.assertEqual((out["uid"], out["gid"], out["groups"]), (pw.pw_uid, pw.pw_gid, []), out)
        return out

    def test_data_group_reads_control_group_commands_others_nothing(self):
        self.start()
        for path, g in ((self.data, "nf-test-data"), (self.control, "nf-test-control")):
            st = os.stat(path)
            self.assertEqual((st.st_uid, st.st_gid, st.st_mode & 0o777), (0, grp.getgrnam(g).gr_gid, 0o660), path)

        # The data group: predictions and status, nothing that changes anything.
        ro = self.as_user("nf-test-ro", self.data, [{"cmd": "subscribe", "topics": ["predictions"]}, "predictions",
                                                    {"cmd": "status"}, {"cmd": "calibrate_status"},
                                                    {"cmd": "record_start", "name": "ro"}, {"cmd": "tare"},
                                                    {"cmd": "calibrate_start", "subject": "S01"}])
        self.assertEqual(ro["connect"], "ok")
        sub, preds, status, cal, rec, tare, calstart = ro["replies"]
        self.assertEqual(sub["type"], "reply", sub)
        seq = preds["predictions"]
        self.assertEqual(seq, list(range(seq[0], seq[0] + 5)))
        self.assertEqual(status["type"], "reply", status)
        self.assertEqual(cal["type"], "reply", cal)  # read-only: allowed on the data socket
        for m in (rec, tare, calstart):
            self.assertEqual((m["type"], m["code"]), ("error", "not_permitted"), m)
        self.assertEqual(self.as_user("nf-test-ro", self.control, [])["connect"], "EACCES")

        # The control group: control commands, each logged with the peer's uid.
        ctl = self.as_user("nf-test-ctl", self.control, [{"cmd": "calibrate_status"},
                                                         {"cmd": "record_start", "name": "by-ctl"},
                                                         {"cmd": "record_stop"}])
        self.assertEqual(ctl["connect"], "ok")
        cal, start, stop = ctl["replies"]
        self.assertEqual(cal["type"], "reply", cal)
        self.assertIn("calibration", cal)
        self.assertEqual(start["type"], "reply", start)
        self.assertEqual(stop["type"], "reply", stop)
        self.assertTrue(os.path.exists(os.path.join(self.d, "sessions", "by-ctl.h5")))
        self.assertEqual(self.as_user("nf-test-ctl", self.data, [])["connect"], "EACCES")

        # Neither group: nothing.
        for path in (self.data, self.control):
            self.assertEqual(self.as_user("nf-test-out", path, [])["connect"], "EACCES")

        uid = pwd.getpwnam("nf-test-ctl").pw_uid
        gid = grp.getgrnam("nf-test-control").gr_gid
        log = self.logtext()
        for i, cmd in ((2, "record_start"), (3, "record_stop")):
            self.assertRegex(log, rf"control: {cmd} \(id {i}\) from pid \d+ uid {uid} gid {gid}\n", log)
        self.assertRegex(log, rf"control client \d+ connected \(pid \d+ uid {uid} gid {gid}\)")
        self.kill()
        self.assertEqual(self.p.returncode, 0, self.logtext())

    def test_the_daemon_checks_the_group_even_if_the_socket_file_is_open_to_all(self):
        # A control socket left world-writable by mistake: the file lets anyone connect,
        # the daemon's own check (SO_PEERCRED / SO_PEERGROUPS against control_group) does not.
        self.start(control_mode="0o666")
        for user in ("nf-test-out", "nf-test-ro"):
            out = self.as_user(user, self.control, [])
            self.assertEqual(out["connect"], "ok", out)  # the file allowed it
            m = out["hello"]  # the first and only line: a refusal, then the connection is closed
            self.assertEqual((m["type"], m["code"]), ("error", "not_permitted"), m)
            self.assertIn("nf-test-control", m["message"])
        # The CLI says so: exit 5 (access denied) with the daemon's reason.
        code, err = self.as_user("nf-test-out", self.control, "cli")["cli"]
        self.assertEqual(code, 5, err)
        self.assertIn("access denied", err)
        self.assertIn("nf-test-control", err)
        uid = pwd.getpwnam("nf-test-out").pw_uid
        self.assertRegex(self.logtext(), rf"<4>server: refused a control client \(pid \d+ uid {uid} gid \d+\): "
                                         r"not in group 'nf-test-control'")
        ctl = self.as_user("nf-test-ctl", self.control, [{"cmd": "record_start", "name": "ok"}, {"cmd": "record_stop"}])
        self.assertEqual([m["type"] for m in ctl["replies"]], ["reply", "reply"], ctl)
        self.kill()
        self.assertEqual(self.p.returncode, 0, self.logtext())


if __name__ == "__main__":
    if os.geteuid() != 0:
        print("skipped: test_access.py creates users and groups (useradd/groupadd) and must run as root",
              file=sys.stderr)
        sys.exit(77)
    if not all(shutil.which(t) for t in ("useradd", "userdel", "groupadd", "groupdel")):
        print("skipped: useradd/userdel/groupadd/groupdel (passwd package) not installed", file=sys.stderr)
        sys.exit(77)
    unittest.main(verbosity=2)
