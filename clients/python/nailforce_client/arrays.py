"""Predictions as NumPy arrays (NumPy is optional: only this module imports it)."""
import importlib.util


def have_numpy():
    """Whether NumPy can be imported (to_arrays, Client.read_arrays)."""
    return importlib.util.find_spec("numpy") is not None


def to_arrays(predictions):
    """A dict of NumPy arrays, one row per prediction (in the order given):
    seq, frame_id, frame_t_ns (int64); force, force_raw, measured_force (n, 3) [N];
    cov (n, 3, 3) [N²]; quality (n,); usable (bool, flags.usable). A prediction without a
    force (force null: no model, frame incomplete, out of the model's range) has NaN rows,
    as has force_raw without lag compensation and measured_force without sensor samples.
    Raises ImportError when NumPy is not installed."""
    try:
        import numpy as np
    except ImportError:
        raise ImportError("nailforce_client.to_arrays needs NumPy (Debian: apt install python3-numpy); "
                          "the rest of nailforce_client works without it") from None
    ps = list(predictions)
    n = len(ps)
    nan = float("nan")

    def vec(p, key, size, sub=None):
        v = p.get(key)
        if sub is not None:
            v = v.get(sub) if isinstance(v, dict) else None
        return v if v is not None and len(v) == size else [nan] * size

    out = {
        "seq": np.array([p["seq"] for p in ps], dtype=np.int64),
        "frame_id": np.array([p.get("frame_id", -1) for p in ps], dtype=np.int64),
        "frame_t_ns": np.array([p["frame_t_ns"] for p in ps], dtype=np.int64),
        "force": np.array([vec(p, "force", 3) for p in ps], dtype=np.float64).reshape(n, 3),
        "force_raw": np.array([vec(p, "force_raw", 3) for p in ps], dtype=np.float64).reshape(n, 3),
        "cov": np.array([vec(p, "cov", 9) for p in ps], dtype=np.float64).reshape(n, 3, 3),
        "quality": np.array([nan if p.get("quality") is None else p["quality"] for p in ps], dtype=np.float64),
        "measured_force": np.array([vec(p, "measured", 3, "force") for p in ps], dtype=np.float64).reshape(n, 3),
        "usable": np.array([bool((p.get("flags") or {}).get("usable")) for p in ps], dtype=bool),
    }
    return out
