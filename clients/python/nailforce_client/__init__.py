"""nailforce_client: the Python client of nailforced (docs/protocol.md, "Python client").

    import nailforce_client as nf
    with nf.connect() as c:                 # $NAILFORCE_RUNTIME_DIR or /run/nailforce, data.sock
        c.subscribe(["predictions"])
        for p in c.predictions(count=100):
            print(p["seq"], p["force"])

Standard library only; `to_arrays` / `Client.read_arrays` need NumPy.
"""
from .client import (CALIBRATION_FINISHED, DEFAULT_RUNTIME_DIR, PROTOCOL, TOPICS, Client, Gap, SeqTracker, connect,
                     default_runtime_dir, socket_path)
from .arrays import have_numpy, to_arrays
from .errors import (NailforceError, DaemonError, Malformed, InvalidRequest, Oversize, UnknownCommand, InvalidValue,
                     NotPermitted, Busy, NoAtlas, Exists, NotRecording, DaemonIOError, Failed, DaemonTimeout,
                     TooManyClients, Latched, NotFound, NotLatched, ConditionPersists, NotAvailable, ClientError,
                     NotRunning, ProtocolError, ProtocolVersionError, MalformedLine, Timeout, ConnectionClosed,
                     ERROR_CLASSES, error_from_line)

__version__ = "0.1.0"

__all__ = ["CALIBRATION_FINISHED", "DEFAULT_RUNTIME_DIR", "PROTOCOL", "TOPICS", "Client", "Gap", "SeqTracker",
           "connect", "default_runtime_dir", "socket_path", "have_numpy", "to_arrays", "NailforceError",
           "DaemonError", "Malformed", "InvalidRequest", "Oversize", "UnknownCommand", "InvalidValue", "NotPermitted",
           "Busy", "NoAtlas", "Exists", "NotRecording", "DaemonIOError", "Failed", "DaemonTimeout", "TooManyClients",
           "Latched", "NotFound", "NotLatched", "ConditionPersists", "NotAvailable", "ClientError", "NotRunning",
           "ProtocolError", "ProtocolVersionError", "MalformedLine", "Timeout", "ConnectionClosed", "ERROR_CLASSES",
           "error_from_line"]
