"""The connection to nailforced (docs/protocol.md): newline-delimited JSON over a Unix
stream socket, the hello and its protocol check, requests and their replies, the
subscribed messages, `seq` gaps and `dropped` notices."""
import collections
import json
import os
import socket
import time

from . import errors

PROTOCOL = 1
DEFAULT_RUNTIME_DIR = "/run/nailforce"
TOPICS = ("predictions", "status", "frames")
# calibrate_status.state values of no run in progress (daemon/runtime/calibration.h).
CALIBRATION_FINISHED = ("done", "stopped", "failed", "idle")

_DEFAULT = object()  # "the connection's timeout" (None: wait for ever)


def default_runtime_dir():
    """$NAILFORCE_RUNTIME_DIR, else $RUNTIME_DIRECTORY (its first entry), else /run/nailforce."""
    d = os.environ.get("NAILFORCE_RUNTIME_DIR") or os.environ.get("RUNTIME_DIRECTORY") or DEFAULT_RUNTIME_DIR
    return d.split(":")[0]


def socket_path(where=None, control=False):
    """The socket to connect to: WHERE itself when it is not a directory, else
    WHERE/control.sock (CONTROL) or WHERE/data.sock; WHERE None: default_runtime_dir()."""
    where = os.fspath(where) if where is not None else default_runtime_dir()
    if os.path.isdir(where):
        return os.path.join(where, "control.sock" if control else "data.sock")
    return where


Gap = collections.namedtuple("Gap", "after_seq seq missing dropped_notified")
Gap.__doc__ = """A jump in the predictions' `seq`: `missing` = seq - after_seq - 1 predictions
never reached this client. `dropped_notified`: the messages (of any topic) the daemon said it
dropped for this client between the two predictions; missing > dropped_notified means at
least the difference was lost upstream (camera or estimator), not in this client's queue."""


class SeqTracker:
    """Follows the predictions' `seq` and the daemon's `dropped` notices of one connection.
    feed(message) returns a Gap when the message is a prediction after a gap, else None.

    gaps: every Gap seen; missing_total: the predictions they lack; dropped_total: the sum
    of the `dropped` counts received; daemon_dropped_total: the last notice's `total`
    (the daemon's own running count for this client: equals dropped_total)."""

    def __init__(self):
        self.last_seq = None
        self.received = 0
        self.gaps = []
        self.missing_total = 0
        self.dropped_total = 0
        self.daemon_dropped_total = None
        self._dropped_since = 0

    def feed(self, m):
        t = m.get("type")
        if t == "dropped":
            n = m.get("count")
            if isinstance(n, int):
                self.dropped_total += n
                self._dropped_since += n
            if isinstance(m.get("total"), int):
                self.daemon_dropped_total = m["total"]
            return None
        if t != "prediction":
            return None
        seq = m.get("seq")
        if not isinstance(seq, int) or isinstance(seq, bool):
            raise errors.ProtocolError(f"prediction without an integer seq: seq = {seq!r}")
        gap = None
        if self.last_seq is not None:
            if seq <= self.last_seq:
                raise errors.ProtocolError(f"prediction seq went from {self.last_seq} to {seq}: "
                                           f"protocol 1 says it increases by one per frame")
            if seq > self.last_seq + 1:
                gap = Gap(self.last_seq, seq, seq - self.last_seq - 1, self._dropped_since)
                self.gaps.append(gap)
                self.missing_total += gap.missing
        self.last_seq = seq
        self.received += 1
        self._dropped_since = 0
        return gap


def connect(where=None, control=False, timeout=10.0, expect_protocol=PROTOCOL, on_gap=None, on_dropped=None):
    """Connects to nailforced and reads its hello. WHERE: a socket path, or a runtime
    directory (data.sock, or control.sock with CONTROL), default default_runtime_dir().
    Raises NotRunning (no daemon there), PermissionError (the socket's mode or group),
    ProtocolVersionError (the hello's protocol is not EXPECT_PROTOCOL), the DaemonError of
    an error line sent instead of the hello (NotPermitted, TooManyClients). See Client."""
    return Client(socket_path(where, control), timeout=timeout, expect_protocol=expect_protocol,
                  on_gap=on_gap, on_dropped=on_dropped, expect_socket="control" if control else None)


class Client:
    """One connection. `hello` holds the daemon's hello; `timeout` [s] bounds each wait for
    a reply or a message (None: wait for ever); every method takes its own `timeout` too.

    Messages that arrive while a request waits for its reply are kept, in order, for
    messages() / predictions(). Gaps in the predictions' seq and the daemon's `dropped`
    notices are counted as the caller reads them (`gaps`, `missing_total`,
    `dropped_total`) and passed to `on_gap(Gap)` / `on_dropped(notice)` when given.
    Usable as a context manager (closes on exit). Not thread-safe: one thread per Client."""

    def __init__(self, path, timeout=10.0, expect_protocol=PROTOCOL, on_gap=None, on_dropped=None, expect_socket=None):
        self.path = os.fspath(path)
        self.timeout = timeout
        self.on_gap = on_gap
        self.on_dropped = on_dropped
        self.tracker = SeqTracker()
        self._pending = collections.deque()
        self._buf = bytearray()
        self._id = 0
        self._closed = False
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            try:
                self._sock.settimeout(timeout)
                self._sock.connect(self.path)
            except (FileNotFoundError, ConnectionRefusedError) as e:
                raise errors.NotRunning(f"{self.path}: nailforced is not running ({e.strerror})") from None
            except PermissionError:
                raise PermissionError(f"{self.path}: permission denied (is this user in the socket's group?)") from None
            except socket.timeout:
                raise errors.Timeout(f"{self.path}: connect timed out after {timeout} s") from None
            hello = self._read_message(self._deadline(timeout), "the hello")
            if hello.get("type") == "error":
                raise errors.error_from_line(hello)
            if hello.get("type") != "hello":
                raise errors.ProtocolError(f"{self.path}: first line is not a hello: {hello!r:.300}")
            if hello.get("protocol") != expect_protocol:
                raise errors.ProtocolVersionError(expect_protocol, hello.get("protocol"), hello)
            if expect_socket and hello.get("socket") not in (None, expect_socket):
                raise errors.ProtocolError(f"{self.path}: asked for the {expect_socket} socket, "
                                           f"the hello says {hello.get('socket')!r}")
            self.hello = hello
        except BaseException:
            self.close()
            raise

    # ---- context manager, close ----
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        """Closes the connection (idempotent). The daemon forgets this client's subscriptions."""
        if not self._closed:
            self._closed = True
            try:
                self._sock.close()
            except OSError:
                pass

    @property
    def closed(self):
        return self._closed

    def fileno(self):
        """The socket's descriptor, for select()/poll() by a caller with its own loop."""
        return self._sock.fileno()

    # ---- what the hello says ----
    @property
    def socket_kind(self):
        """"data" or "control"."""
        return self.hello.get("socket")

    @property
    def commands(self):
        return list(self.hello.get("commands", []))

    @property
    def model(self):
        """The hello's model object (None: no model loaded at connect)."""
        return self.hello.get("model")

    @property
    def max_line_bytes(self):
        return int(self.hello.get("max_line_bytes", 65536))

    # ---- counters ----
    @property
    def gaps(self):
        return self.tracker.gaps

    @property
    def missing_total(self):
        return self.tracker.missing_total

    @property
    def dropped_total(self):
        return self.tracker.dropped_total

    # ---- reading ----
    @staticmethod
    def _deadline(timeout):
        return None if timeout is None else time.monotonic() + timeout

    def _timeout(self, timeout):
        return self.timeout if timeout is _DEFAULT else timeout

    def _read_line(self, deadline, what):
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                line = bytes(self._buf[:i])
                del self._buf[:i + 1]
                return line
            if self._closed:
                raise errors.ConnectionClosed(f"{self.path}: the connection is closed")
            if deadline is None:
                self._sock.settimeout(None)
            else:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise errors.Timeout(f"{self.path}: no {what} within the timeout")
                self._sock.settimeout(left)
            try:
                chunk = self._sock.recv(1 << 16)
            except socket.timeout:
                raise errors.Timeout(f"{self.path}: no {what} within the timeout") from None
            except ConnectionResetError:
                chunk = b""
            if not chunk:
                self.close()
                raise errors.ConnectionClosed(f"{self.path}: nailforced closed the connection")
            self._buf += chunk

    def _read_message(self, deadline, what="message"):
        """The next line from the socket as a dict (blank lines skipped). A line that is not
        a JSON object raises MalformedLine; it is consumed, so the next call reads on."""
        while True:
            line = self._read_line(deadline, what)
            if not line.strip():
                continue
            try:
                m = json.loads(line.decode("utf-8"))
            except UnicodeDecodeError as e:
                raise errors.MalformedLine(line, f"not UTF-8: {e.reason}") from None
            except ValueError as e:
                raise errors.MalformedLine(line, f"not JSON: {e}") from None
            if not isinstance(m, dict):
                raise errors.MalformedLine(line, f"a JSON {type(m).__name__}, not an object")
            return m

    def next_message(self, timeout=_DEFAULT):
        """The next subscribed message (prediction, status, event, dropped, frame,
        calibration progress...) as a dict; replies to earlier requests are not among them.
        Raises Timeout, ConnectionClosed, MalformedLine, or the DaemonError of an error line
        not tied to a request (e.g. too_many_clients)."""
        deadline = self._deadline(self._timeout(timeout))
        while True:
            m = self._pending.popleft() if self._pending else self._read_message(deadline)
            t = m.get("type")
            if t == "reply":
                continue  # a reply whose request gave up waiting (timeout)
            if t == "error":
                if m.get("id") is None:
                    raise errors.error_from_line(m)
                continue
            gap = self.tracker.feed(m)
            if t == "dropped" and self.on_dropped:
                self.on_dropped(m)
            if gap is not None and self.on_gap:
                self.on_gap(gap)
            return m

    def messages(self, count=None, timeout=_DEFAULT):
        """Iterates over the subscribed messages (next_message), COUNT of them or for ever."""
        n = 0
        while count is None or n < count:
            yield self.next_message(timeout)
            n += 1

    def predictions(self, count=None, timeout=_DEFAULT):
        """Iterates over the predictions (dicts as docs/protocol.md "prediction"), COUNT of
        them or for ever; other messages are read past (dropped notices still counted).
        TIMEOUT bounds the wait for each prediction."""
        n = 0
        while count is None or n < count:
            deadline = self._deadline(self._timeout(timeout))
            while True:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                m = self.next_message(left)
                if m.get("type") == "prediction":
                    break
            yield m
            n += 1

    def read_arrays(self, count, timeout=_DEFAULT):
        """The next COUNT predictions as NumPy arrays (see nailforce_client.to_arrays)."""
        from .arrays import to_arrays
        return to_arrays(list(self.predictions(count, timeout)))

    # ---- requests ----
    def request(self, cmd, timeout=_DEFAULT, **params):
        """Sends {"id", "cmd", **params} and returns the reply object. An error line for it
        raises its DaemonError subclass (errors.ERROR_CLASSES); the connection stays usable."""
        if self._closed:
            raise errors.ConnectionClosed(f"{self.path}: the connection is closed")
        self._id += 1
        rid = self._id
        line = json.dumps({"id": rid, "cmd": cmd, **params}, separators=(",", ":")).encode() + b"\n"
        if len(line) - 1 > self.max_line_bytes:
            raise ValueError(f"{cmd}: request of {len(line) - 1} bytes exceeds the daemon's max_line_bytes "
                             f"({self.max_line_bytes})")
        try:
            self._sock.settimeout(self._timeout(timeout))
            self._sock.sendall(line)
        except socket.timeout:
            raise errors.Timeout(f"{self.path}: {cmd}: could not send within the timeout") from None
        except (BrokenPipeError, ConnectionResetError):
            self.close()
            raise errors.ConnectionClosed(f"{self.path}: nailforced closed the connection") from None
        deadline = self._deadline(self._timeout(timeout))
        while True:
            m = self._read_message(deadline, f"reply to {cmd}")
            t = m.get("type")
            if t in ("reply", "error") and m.get("id") == rid:
                if t == "error":
                    raise errors.error_from_line(m, cmd)
                return m
            if t == "error" and m.get("id") is None:
                raise errors.error_from_line(m, cmd)
            if t in ("reply", "error"):
                continue  # for an earlier request that gave up
            self._pending.append(m)

    def ping(self, timeout=_DEFAULT):
        self.request("ping", timeout)

    def status(self, histograms=False, timeout=_DEFAULT):
        """The status object (docs/protocol.md "status")."""
        params = {"histograms": True} if histograms else {}
        return self.request("status", timeout, **params)["status"]

    def subscribe(self, topics=None, timeout=_DEFAULT):
        """Adds TOPICS (of "predictions", "status", "frames"; None: predictions and status).
        Returns {"predictions": bool, "status": bool, "frames": bool}: what is now on."""
        return self._topics("subscribe", topics, timeout)

    def unsubscribe(self, topics=None, timeout=_DEFAULT):
        return self._topics("unsubscribe", topics, timeout)

    def _topics(self, cmd, topics, timeout):
        params = {}
        if topics is not None:
            if isinstance(topics, str):
                topics = [topics]
            params["topics"] = list(topics)
        r = self.request(cmd, timeout, **params)
        return {t: r.get(t) for t in TOPICS}

    # control socket
    def record_start(self, name, meta=None, timeout=_DEFAULT):
        """Starts a recording to NAME(.h5) in the daemon's session directory; returns the
        reply's `recording` (path, counts) once the file exists. Exists, Busy, DaemonIOError."""
        params = {"name": name}
        if meta is not None:
            params["meta"] = meta
        return self.request("record_start", timeout, **params)["recording"]

    def record_stop(self, timeout=_DEFAULT):
        """Stops the recording; returns `recording`: path, frames, samples, events,
        dropped_frames, dropped_samples. NotRecording without one."""
        return self.request("record_stop", timeout)["recording"]

    def tare(self, samples=None, timeout=_DEFAULT):
        """Tares the force sensor; returns the reply (tare_generation, bias [6]) when done."""
        params = {} if samples is None else {"samples": samples}
        return self.request("tare", timeout, **params)

    def model_load(self, path, timeout=_DEFAULT):
        """Loads the model file PATH (read by the daemon); returns `model` as in the hello."""
        return self.request("model_load", timeout, path=os.fspath(path))["model"]

    def atlas_load(self, path, timeout=_DEFAULT):
        return self.request("atlas_load", timeout, path=os.fspath(path))["atlas"]

    def atlas_reference(self, subject=None, timeout=_DEFAULT):
        params = {} if subject is None else {"subject": subject}
        return self.request("atlas_reference", timeout, **params)["reference"]

    # calibration (docs/calibration.md)
    def calibrate_start(self, subject=None, timeout=_DEFAULT, **params):
        """Starts a calibration run (params as docs/protocol.md: trajectory, order, mu, df,
        fz_min, fz_max, fs_max, hold_s, ramp_s, validation_points, seed, breaks_every,
        break_s, method, resume). Returns the reply (session, setpoints, ...) once started."""
        if subject is not None:
            params["subject"] = subject
        return self.request("calibrate_start", timeout, **params)

    def calibrate_status(self, timeout=_DEFAULT):
        """The `calibration` object: state, setpoint/setpoints, phase, supervisor, result..."""
        return self.request("calibrate_status", timeout)["calibration"]

    def calibrate_stop(self, timeout=_DEFAULT):
        """Stops the run safely; returns True when a run was in progress. The supervisor's
        operator stop is latched either way: calibrate_clear() before the next run."""
        return bool(self.request("calibrate_stop", timeout).get("stopping"))

    def calibrate_clear(self, timeout=_DEFAULT):
        return self.request("calibrate_clear", timeout)

    def calibrate_progress(self, timeout=None, poll_s=1.0):
        """Iterates over a calibration run's progress until it has finished: the status
        topic's `"type": "calibration"` messages (every 250 ms of a run) and
        `"event": "calibrate"` stage events, as dicts, and last the calibrate_status object
        of the finished run (state done, stopped or failed, the device no longer engaged).
        Subscribes to the status topic. Other messages read meanwhile are passed over
        (predictions still count for `gaps`). TIMEOUT [s] bounds the whole run (None: no
        bound); calibrate_status is polled every POLL_S s so the end is never missed."""
        self.subscribe(["status"])
        deadline = self._deadline(timeout)
        last_poll = None
        while True:
            now = time.monotonic()
            if deadline is not None and now > deadline:
                raise errors.Timeout(f"{self.path}: the calibration run did not finish within {timeout} s")
            m = None
            try:
                wait = poll_s if deadline is None else max(0.0, min(poll_s, deadline - now))
                m = self.next_message(wait)
            except errors.Timeout:
                pass
            check = m is None or last_poll is None or time.monotonic() - last_poll >= poll_s
            if m is not None and m.get("type") == "calibration":
                yield m
            elif m is not None and m.get("type") == "event" and m.get("event") == "calibrate":
                yield m
                check = check or m.get("stage") in CALIBRATION_FINISHED
            if check:
                last_poll = time.monotonic()
                st = self.calibrate_status()
                if st.get("state") in CALIBRATION_FINISHED and \
                        (st.get("supervisor") or {}).get("device") != "engaged":
                    yield st
                    return
