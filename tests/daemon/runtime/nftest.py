"""Shared pieces of the nailforced end-to-end tests (python3 standard library only): the
sim-rig config a test runs on, a newline-JSON socket client, and a daemon process.

    from nftest import Client, Daemon, sim_config
"""
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time


def sim_config(src, d, model="", extra="", fifo=False, test_hooks=True, replace=(), edit=None):
    """Writes D/nailforced.toml: SRC/config/sim.toml with the runtime and session
    directories under D, the model, and the control thread SCHED_FIFO only when `fifo`
    and root (CAP_SYS_NICE). `replace`: more (old, new) text replacements, each required;
    `edit`: a function of the text, applied last."""
    with open(os.path.join(src, "config", "sim.toml")) as f:
        base = f.read()
    subs = [('runtime_dir = ""', f'runtime_dir = "{d}/run"'), ('session_dir = ""', f'session_dir = "{d}/sessions"')]
    if model:
        subs.append(('model = ""', f'model = "{model}"'))
    if not (fifo and os.geteuid() == 0):
        subs.append(("rt_priority = 80", "rt_priority = 0"))
    if test_hooks:
        subs.append(("[control]\n", "[control]\ntest_hooks = true\n"))
    for old, new in [*subs, *replace]:
        if old not in base:
            raise AssertionError(f"config/sim.toml has no {old!r} to replace")
        base = base.replace(old, new, 1)
    if edit:
        base = edit(base)
    path = os.path.join(d, "nailforced.toml")
    with open(path, "w") as f:
        f.write(base + extra)
    return path


def stage_for_others(*exes):
    """Copies the executables EXES into a fresh directory under /tmp that every user may
    enter (0755), each copy 0755, for tests that run them as another user: the checkout (and
    so the build tree) may sit below a directory other users cannot enter (CI's folder, a
    0700 mktemp -d, a home directory). Returns (directory, [copies]); the caller removes the
    directory. The binaries need nothing from the source or build tree at run time."""
    base = "/tmp"
    if not os.stat(base).st_mode & 0o001:
        raise AssertionError(f"{base} is not world-traversable: cannot stage files for other users")
    d = tempfile.mkdtemp(prefix="nfstage-", dir=base)
    os.chmod(d, 0o755)
    copies = []
    for exe in exes:
        dst = os.path.join(d, os.path.basename(exe))
        shutil.copyfile(exe, dst)
        os.chmod(dst, 0o755)
        copies.append(dst)
    return d, copies


def stop_process(p, timeout=15, what="the process"):
    """SIGTERM, then wait; SIGKILL after `timeout` s and raise. Returns the exit code."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            return p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            raise AssertionError(f"{what} did not stop on SIGTERM")
    return p.returncode


def small_tmpfs_wrap(mount_dir, size="20m", options=""):
    """A command prefix that mounts a SIZE tmpfs on MOUNT_DIR in a private mount namespace
    (a full disk without touching the machine's; OPTIONS "ro": a read-only directory, even
    for root) and then execs its arguments; None when this machine cannot (no unshare, or
    neither root nor user namespaces). As root `unshare -m`, else `unshare -rm` (a user
    namespace where we are root). What the process wrote there is visible to others as long
    as it runs, under in_namespace()."""
    os.makedirs(mount_dir, exist_ok=True)
    script = 'mount -t tmpfs -o "$1" tmpfs "$2" && shift 2 && exec "$@"'
    opts = f"size={size}" + (f",{options}" if options else "")
    for flags in (["-m"], ["-rm"]) if os.geteuid() == 0 else (["-rm"],):
        prefix = ["unshare", *flags, "--", "sh", "-c", script, "sh", opts, mount_dir]
        try:
            if subprocess.run([*prefix, "true"], capture_output=True, timeout=30).returncode == 0:
                return prefix
        except (FileNotFoundError, subprocess.TimeoutExpired):
            return None
    return None


def in_namespace(p, path):
    """PATH as process P (alive) sees it, for any other process: /proc/PID/root/PATH."""
    return f"/proc/{p.pid}/root" + os.path.abspath(path)


class Client:
    """One connection to a data or control socket; reads the hello on connect. With
    keep_pending, messages read while waiting for a reply are kept in `pending`."""

    def __init__(self, path, timeout=10, keep_pending=False):
        self.keep_pending = keep_pending
        self.pending = []
        self.s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.s.settimeout(timeout)
        self.s.connect(path)
        self.buf = b""
        self.id = 0
        self.hello = self.next()
        assert self.hello["type"] == "hello", self.hello

    def next_raw(self):
        while b"\n" not in self.buf:
            chunk = self.s.recv(65536)
            if not chunk:
                raise EOFError("closed")
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line

    def next(self):
        return json.loads(self.next_raw())

    def send_raw(self, b):
        self.s.sendall(b)

    def request(self, **req):
        self.id += 1
        req["id"] = self.id
        self.send_raw((json.dumps(req) + "\n").encode())
        return self.wait_id(self.id)

    def wait_id(self, id_, types=("reply", "error")):
        while True:
            m = self.next()
            if m.get("type") in types and m.get("id") == id_:
                return m
            if self.keep_pending:
                self.pending.append(m)

    def wait_type(self, t):
        while True:
            m = self.next()
            if m.get("type") == t:
                return m

    def close(self):
        self.s.close()


class Daemon:
    """nailforced on CONFIG, its output in D/daemon<N>.log."""

    def __init__(self, exe, d, config, env=None, log_name="daemon.log", preexec_fn=None, wrap=()):
        self.d = d
        e = dict(os.environ)
        e.update(env or {})
        self.log = open(os.path.join(d, log_name), "w+")
        # wrap: a command prefix that ends by exec'ing its arguments (small_tmpfs_wrap), so
        # that self.p is still nailforced itself.
        self.p = subprocess.Popen([*wrap, exe, "--config", config], env=e, stderr=self.log, stdout=self.log,
                                  preexec_fn=preexec_fn)
        self.run_dir = os.path.join(d, "run")
        self.data = os.path.join(self.run_dir, "data.sock")
        self.control = os.path.join(self.run_dir, "control.sock")

    def wait_streaming(self, timeout=30, predicted=True):
        """Until status says streaming (and, with `predicted`, the model has predicted)."""
        t0 = time.time()
        while time.time() - t0 < timeout:
            if self.p.poll() is not None:
                raise AssertionError("nailforced exited: " + self.logtext())
            try:
                c = Client(self.data)
                st = c.request(cmd="status")["status"]
                c.close()
                if st["state"] == "streaming" and (not predicted or st["estimator"]["predicted"] > 0):
                    return st
            except (FileNotFoundError, ConnectionRefusedError, socket.timeout, EOFError):
                pass
            time.sleep(0.1)
        raise AssertionError("not streaming: " + self.logtext())

    def logtext(self):
        self.log.flush()
        with open(self.log.name) as f:
            return f.read()

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait()

    def stop(self):
        return stop_process(self.p, what="nailforced")
