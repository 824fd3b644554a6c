#!/usr/bin/env python3
"""Minimal nailforced client on the nailforce_client package (clients/python;
docs/protocol.md "Python client").

    watch.py [--socket PATH] [--count N] [--latency]

Connects to the data socket, checks the hello, subscribes to predictions and prints one
line per prediction: seq, frame time, force [N] (or why there is none), and a `#` line for
each gap in seq (with what the daemon said it dropped for this client). With --latency,
prints the median and p99 of (receive time - frame mid-exposure time) at the end; both
clocks are the host's CLOCK_MONOTONIC, so the difference is the end-to-end latency.

Uses the installed package (pip install clients/python), else the one in this source tree.
"""
import argparse
import os
import sys
import time

try:
    import nailforce_client as nf
except ImportError:
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "clients", "python"))
    import nailforce_client as nf


def on_gap(g):
    print(f"# {g.missing} predictions missing after seq {g.after_seq} "
          f"({g.dropped_notified} messages dropped for this client: reading too slowly)", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--socket", default=os.path.join(nf.default_runtime_dir(), "data.sock"),
                    help="the data socket, or the runtime directory")
    ap.add_argument("--count", type=int, default=0, help="stop after N predictions (0: run until interrupted)")
    ap.add_argument("--latency", action="store_true")
    a = ap.parse_args()
    try:
        c = nf.connect(a.socket, on_gap=on_gap)
    except (nf.NotRunning, PermissionError, nf.ProtocolError) as e:
        sys.exit(str(e))
    with c:
        model = c.model or {}
        print(f"# nailforced {c.hello['version']}, protocol {c.hello['protocol']}, model {model.get('id', 'none')}",
              flush=True)
        c.subscribe(["predictions"])
        lat = []
        try:
            for p in c.predictions(count=a.count or None, timeout=None):
                lat.append(time.clock_gettime_ns(time.CLOCK_MONOTONIC) - p["frame_t_ns"])
                f = p["force"]
                if f is None:
                    print(f"{p['seq']} {p['frame_t_ns']} none ({p.get('failure', '')})", flush=True)
                else:
                    print(f"{p['seq']} {p['frame_t_ns']} {f[0]:+.3f} {f[1]:+.3f} {f[2]:+.3f}", flush=True)
        except KeyboardInterrupt:
            pass
        except nf.NailforceError as e:
            sys.exit(f"nailforced: {e}")
    if a.latency and lat:
        lat.sort()
        med = lat[len(lat) // 2] / 1e6
        p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))] / 1e6
        print(f"# latency median {med:.2f} ms p99 {p99:.2f} ms over {len(lat)}", flush=True)


if __name__ == "__main__":
    main()
