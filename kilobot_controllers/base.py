"""What the model and the controllers both stand on, so that neither imports the other for it:
the numba kernel decorator and its cache folder, the one-line configuration error and the range
checks that raise it. kilobot_sim re-exports all of it (kilobot_sim.kernel; kilobot_sim.config's
ConfigError, check_int, check_number and SEED_MAX)."""
import hashlib
import math
import numbers
import os
from pathlib import Path
from typing import Any

import numba

_HERE = Path(__file__).resolve().parent
_SIM = _HERE.parent / "kilobot_sim"
#: the files whose numba kernels call one another. numba's on-disk cache checks only the file of
#: the function it loads, so a kernel that inlines an edited callee from another file would load
#: stale code; keying the cache folder by all of them makes any edit or upgrade recompile.
KERNEL_FILES = (_HERE / "rng.py", _SIM / "world.py", _SIM / "engine.py", _HERE / "kernels.py",
                _HERE / "boolean_network.py")


def kernel_cache_dir() -> str:
    digest = hashlib.sha256()
    for path in KERNEL_FILES:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "kilobot_swarm")
    return os.path.join(base, f"numba-{numba.__version__}-{digest.hexdigest()[:16]}")


KERNEL_CACHE_DIR = kernel_cache_dir()


def kernel(borrows: bool = False, **options):
    """numba.njit for the project's kernels: cached in KERNEL_CACHE_DIR, numpy error model.

    borrows=True is for a small kernel on the hot path that allocates nothing and only reads
    and writes arrays its caller holds: numba then emits no reference counting for it. Without
    it, every array argument of every call costs an atomic increment and decrement, which made
    up 8% of a trial's time in the controller ticks alone (11 array arguments each).

    numba picks a function's cache folder when it is decorated; the user's own setting is put
    back at once, so other numba code in the process keeps its cache where it was.
    """
    def decorate(function):
        users = numba.config.CACHE_DIR
        numba.config.CACHE_DIR = KERNEL_CACHE_DIR
        try:
            if borrows:
                options["_nrt"] = False
            return numba.njit(cache=True, error_model="numpy", **options)(function)
        finally:
            numba.config.CACHE_DIR = users

    return decorate


def did_you_mean(word, options) -> str:
    """' (did you mean X?)' for the closest of options to a mistyped word, or ''."""
    import difflib

    close = difflib.get_close_matches(str(word), [str(o) for o in options], n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


class ConfigError(ValueError):
    """A configuration value that is missing, unknown or out of its allowed range."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key} = {value!r} is not allowed: {allowed}")


#: the largest seed (of an experiment, an evaluation, a network): seeds are int64 everywhere
SEED_MAX = 2**63 - 1


def _bound(x) -> str:
    return "2^63 - 1" if x == SEED_MAX else f"{x:g}" if isinstance(x, float) else str(x)


def range_text(lo=None, hi=None, lo_open: bool = False, hi_open: bool = False,
               integer: bool = False) -> str:
    """The allowed values in words: 'an integer from 1 to 200', 'a number > 0 and <= 1e+06'."""
    kind = "an integer" if integer else "a number"
    if lo is not None and hi is not None and not (lo_open or hi_open):
        return f"{kind} from {_bound(lo)} to {_bound(hi)}"
    parts = ([f"{'>' if lo_open else '>='} {_bound(lo)}"] if lo is not None else []) + \
        ([f"{'<' if hi_open else '<='} {_bound(hi)}"] if hi is not None else [])
    return " ".join([kind, " and ".join(parts)]) if parts else kind


def check_int(key: str, value, lo=None, hi=None, allowed: str | None = None) -> int:
    """value as an int if it is an integer (numpy's too, never a bool) with lo <= value <= hi
    (either bound may be None); else ConfigError naming key, value and `allowed` (by default
    the range in words)."""
    if (isinstance(value, bool) or not isinstance(value, numbers.Integral)
            or (lo is not None and value < lo) or (hi is not None and value > hi)):
        raise ConfigError(key, value, allowed or range_text(lo, hi, integer=True))
    return int(value)


def check_number(key: str, value, lo=None, hi=None, lo_open: bool = False, hi_open: bool = False,
                 allowed: str | None = None) -> float:
    """value as a float if it is a finite real number (an int counts, a bool does not) within
    the bounds, each inclusive unless lo_open / hi_open; else ConfigError naming key, value and
    `allowed` (by default the range in words)."""
    ok = not isinstance(value, bool) and isinstance(value, numbers.Real)
    if ok:
        try:
            v = float(value)
        except OverflowError:  # an int beyond any float
            v = math.inf
        ok = (math.isfinite(v) and (lo is None or (v > lo if lo_open else v >= lo))
              and (hi is None or (v < hi if hi_open else v <= hi)))
    if not ok:
        raise ConfigError(key, value, allowed or range_text(lo, hi, lo_open, hi_open))
    return v
