"""Exceptions of nailforce_client.

Two families:

- `DaemonError` and its subclasses: the daemon answered a request (or refused a
  connection) with an error line, `{"type":"error","code":...,"message":...}`. The class
  is chosen by the protocol's error `code` (docs/protocol.md "Requests and replies",
  calibration errors); a code this version does not know gives `DaemonError` itself, with
  `.code` set, so a newer daemon's codes still arrive as errors.
- `ClientError` and its subclasses: what the client itself detected: a hello of the wrong
  protocol, a line that is not JSON, a reply timeout, a closed connection.

Every exception is a `NailforceError`.
"""


class NailforceError(Exception):
    """Base of every exception raised by nailforce_client."""


# ---- the daemon's error lines ----

class DaemonError(NailforceError):
    """An error line from the daemon. Attributes: `code`, `message`, `cmd` (the request's
    command, or None), `id` (the request's id, or None), `reply` (the whole error object)."""

    code = None

    def __init__(self, code, message, cmd=None, id=None, reply=None):
        self.code = code
        self.message = message
        self.cmd = cmd
        self.id = id
        self.reply = reply if reply is not None else {}
        where = f"{cmd}: " if cmd else ""
        super().__init__(f"{where}{code}: {message}")


class Malformed(DaemonError):
    """`malformed`: the request line was not JSON or not UTF-8."""
    code = "malformed"


class InvalidRequest(DaemonError):
    """`invalid_request`: not an object, `cmd` missing or not a string, `id` of the wrong type."""
    code = "invalid_request"


class Oversize(DaemonError):
    """`oversize`: the request line was longer than the hello's `max_line_bytes`."""
    code = "oversize"


class UnknownCommand(DaemonError):
    """`unknown_command`: no such command."""
    code = "unknown_command"


class InvalidValue(DaemonError, ValueError):
    """`invalid_value`: a parameter is missing, of the wrong type or out of range."""
    code = "invalid_value"


class NotPermitted(DaemonError, PermissionError):
    """`not_permitted`: a control command on the data socket, a test hook that is off, or a
    control client outside `server.control_group`."""
    code = "not_permitted"


class Busy(DaemonError):
    """`busy`: already recording, a load in progress, a calibration run in progress..."""
    code = "busy"


class NoAtlas(DaemonError):
    """`no_atlas`: `atlas_reference` with no direction atlas loaded."""
    code = "no_atlas"


class Exists(DaemonError, FileExistsError):
    """`exists`: `record_start` (or a calibration session) would take an existing file."""
    code = "exists"


class NotRecording(DaemonError):
    """`not_recording`: `record_stop` with no recording."""
    code = "not_recording"


class DaemonIOError(DaemonError, OSError):
    """`io_error`: the recorder could not create, write or flush its file."""
    code = "io_error"


class Failed(DaemonError):
    """`failed`: the command failed; the message says why."""
    code = "failed"


class DaemonTimeout(DaemonError):
    """`timeout`: the daemon gave up (e.g. `tare` did not complete within 5 s)."""
    code = "timeout"


class TooManyClients(DaemonError, ConnectionError):
    """`too_many_clients`: the daemon is at `server.max_clients`; it closes the connection."""
    code = "too_many_clients"


class Latched(DaemonError):
    """`latched`: the supervisor stopped the last calibration run: `calibrate_clear` first."""
    code = "latched"


class NotFound(DaemonError):
    """`not_found`: `calibrate_start(resume=True)` with no interrupted run."""
    code = "not_found"


class NotLatched(DaemonError):
    """`not_latched`: `calibrate_clear` with nothing latched."""
    code = "not_latched"


class ConditionPersists(DaemonError):
    """`condition_persists`: the stop's condition still holds (e.g. the sensor is silent)."""
    code = "condition_persists"


class NotAvailable(DaemonError):
    """`not_available`: no `[haptic]` device configured."""
    code = "not_available"


ERROR_CLASSES = {c.code: c for c in (
    Malformed, InvalidRequest, Oversize, UnknownCommand, InvalidValue, NotPermitted, Busy, NoAtlas, Exists,
    NotRecording, DaemonIOError, Failed, DaemonTimeout, TooManyClients, Latched, NotFound, NotLatched,
    ConditionPersists, NotAvailable)}


def error_from_line(m, cmd=None):
    """The exception for the daemon's error object M (a dict with `code`, `message`)."""
    code = m.get("code")
    cls = ERROR_CLASSES.get(code, DaemonError)
    return cls(code, m.get("message", ""), cmd=cmd, id=m.get("id"), reply=m)


# ---- what the client detected ----

class ClientError(NailforceError):
    """Raised by the client itself, not by a daemon's error line."""


class NotRunning(ClientError, ConnectionError):
    """The socket does not exist or nobody listens on it: nailforced is not running there."""


class ProtocolError(ClientError):
    """The daemon's side of the conversation is not what protocol 1 says."""


class ProtocolVersionError(ProtocolError):
    """The hello's `protocol` is not the one this client speaks. Attributes: `expected`,
    `got`, `hello`."""

    def __init__(self, expected, got, hello):
        self.expected = expected
        self.got = got
        self.hello = hello
        super().__init__(f"nailforced speaks protocol {got!r} ({hello.get('daemon', '?')} "
                         f"{hello.get('version', '?')}); this client speaks protocol {expected}")


class MalformedLine(ProtocolError):
    """A line from the daemon that is not a JSON object. `line` holds its bytes. The line
    has been consumed: the connection can be read on."""

    def __init__(self, line, reason):
        self.line = line
        shown = line[:200] + (b"..." if len(line) > 200 else b"")
        super().__init__(f"line from nailforced is not a JSON object ({reason}): {shown!r}")


class Timeout(ClientError, TimeoutError):
    """Nothing (or not the awaited reply) arrived within the timeout."""


class ConnectionClosed(ClientError, ConnectionError):
    """The daemon closed the connection (or it was closed here)."""
