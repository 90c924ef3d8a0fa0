"""Counter-based random streams shared by the batch engine and the ROS nodes.

Every draw comes from a SplitMix64 stream whose seed is a hash of (experiment seed, evaluation,
trial, robot, purpose). A stream is one uint64 word held in an array, so the same numba function
advances it inside the parallel batch kernel and inside a single controller node, and trial k of
seed s sees the same numbers whatever batch, thread or process it runs in.
"""
import numpy as np

from kilobot_sim import kernel

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
MIX1 = np.uint64(0xBF58476D1CE4E5B9)
MIX2 = np.uint64(0x94D049BB133111EB)
TWO_POW_M53 = 1.0 / 9007199254740992.0

#: robot index used for the per-trial world stream (placement, biases, motion and beacon noise)
WORLD = -1
#: stream purposes
STREAM_WORLD = 0
STREAM_CONTROLLER = 1
STREAM_BN_INIT = 2


@kernel()
def mix64(z):
    z = (z ^ (z >> np.uint64(30))) * MIX1
    z = (z ^ (z >> np.uint64(27))) * MIX2
    return z ^ (z >> np.uint64(31))


@kernel()
def stream_seed(seed, evaluation, trial, robot, purpose):
    """Seed of the stream for (seed, evaluation, trial, robot, purpose); robot -1 is the world."""
    z = mix64(np.uint64(seed) + GOLDEN)
    z = mix64(z ^ mix64(np.uint64(evaluation) + MIX1))
    z = mix64(z ^ mix64(np.uint64(trial) + MIX2))
    z = mix64(z ^ mix64(np.uint64(robot + 1) + GOLDEN + GOLDEN))
    z = mix64(z ^ mix64(np.uint64(purpose) + MIX1 + MIX2))
    return z


@kernel()
def next_u64(state, i):
    s = state[i] + GOLDEN
    state[i] = s
    return mix64(s)


@kernel()
def uniform(state, i):
    """U[0, 1) with 53 random bits."""
    return np.float64(next_u64(state, i) >> np.uint64(11)) * TWO_POW_M53


@kernel()
def uniform_open(state, i):
    """U(0, 1), never 0 or 1."""
    return (np.float64(next_u64(state, i) >> np.uint64(11)) + 0.5) * TWO_POW_M53


@kernel()
def normal(state, i):
    """Standard normal by Box-Muller (one value per two uniforms; skip_normal skips them)."""
    u1 = uniform_open(state, i)
    u2 = uniform(state, i)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


#: the largest |normal()| can be: sqrt(-2 log u1) with u1 >= 2^-54 (uniform_open's least value),
#: times |cos| <= 1, is sqrt(108 log 2) = 8.6524...; rounded up
NORMAL_MAX = 8.66


@kernel()
def skip_normal(state, i):
    """Move the stream past the draws of one normal() without computing it."""
    state[i] += GOLDEN + GOLDEN


@kernel()
def normal_pair(state, i):
    """Two independent standard normals by Marsaglia's polar method (no trigonometry)."""
    while True:
        u = 2.0 * uniform(state, i) - 1.0
        v = 2.0 * uniform(state, i) - 1.0
        s = u * u + v * v
        if 0.0 < s < 1.0:
            f = np.sqrt(-2.0 * np.log(s) / s)
            return u * f, v * f


def _ziggurat_tables(layers: int = 128, r: float = 3.442619855899,
                     v: float = 9.91256303526217e-3):
    """Marsaglia and Tsang's ziggurat for the standard normal, 128 layers of area v: x[0] = v / f(r)
    (the base strip's width), x[1] = r, ..., x[128] = 0, and f(x) = exp(-x^2 / 2) at each."""
    x = np.zeros(layers + 1)
    x[0], x[1] = v / np.exp(-0.5 * r * r), r
    for i in range(1, layers - 1):
        x[i + 1] = np.sqrt(-2.0 * np.log(v / x[i] + np.exp(-0.5 * x[i] * x[i])))
    return x, np.exp(-0.5 * x * x)


ZIG_X, ZIG_F = _ziggurat_tables()
ZIG_R = 3.442619855899
TWO_POW_M24 = 1.0 / 16777216.0


@kernel()
def _u53(z):
    z = z + GOLDEN
    return z, np.float64(mix64(z) >> np.uint64(11)) * TWO_POW_M53


@kernel()
def _ziggurat_rest(z, layer, u):
    """The ziggurat's rare branch (about 2.7% of draws): layer `layer` rejected the quick test
    at position u; finish this normal's magnitude from the stream held in z."""
    while True:
        x = u * ZIG_X[layer]
        if x < ZIG_X[layer + 1]:
            return z, x
        if layer == 0:  # the tail beyond r (Marsaglia 1964)
            while True:
                z, a = _u53(z)
                z, b = _u53(z)
                a = -np.log(1.0 - a) / ZIG_R
                b = -np.log(1.0 - b)
                if 2.0 * b > a * a:
                    return z, ZIG_R + a
        z, c = _u53(z)
        if ZIG_F[layer] + c * (ZIG_F[layer + 1] - ZIG_F[layer]) < np.exp(-0.5 * x * x):
            return z, x
        z = z + GOLDEN
        w = mix64(z)
        layer = np.int64(w & np.uint64(127))
        u = np.float64(w >> np.uint64(11)) * TWO_POW_M53


@kernel(borrows=True)
def normal_pairs(state, i, out):
    """Fill out (2, n) with independent standard normals by the ziggurat, one 64-bit draw per
    column in the common case: row r of the stream's draws gives out[0, r] from its low 32-bit
    half and out[1, r] from its high one; each half gives a layer (7 bits), a sign (1) and a
    position (24 bits, ample for the 1e-4 wheel-speed jitter these feed). The rare rejected
    halves are finished in a second pass, in column order after every column's first draw, so
    the hot loop makes no calls; that pass recomputes only the columns it needs (column r's word
    is mix64(state + (r + 1) * GOLDEN)). Two rows of n, not n pairs, so that the jittered
    motion constants read each robot's two normals as contiguous vectors."""
    z0 = state[i]
    z = z0
    n = out.shape[1]
    rejected = 0
    first = n
    for r in range(n):
        z = z + GOLDEN
        w = mix64(z)
        for h in range(2):
            bits = (w >> np.uint64(32 * h)) & np.uint64(0xFFFFFFFF)
            layer = np.int64(bits & np.uint64(127))
            sign = np.float64((bits >> np.uint64(7)) & np.uint64(1)) * 2.0 - 1.0
            x = np.float64(bits >> np.uint64(8)) * TWO_POW_M24 * ZIG_X[layer]
            if x < ZIG_X[layer + 1]:
                out[h, r] = sign * x
            else:
                out[h, r] = np.nan
                rejected += 1
                first = min(first, r)
    r = first
    while rejected > 0:
        if np.isnan(out[0, r]) or np.isnan(out[1, r]):
            w = mix64(z0 + np.uint64(r + 1) * GOLDEN)
            for h in range(2):
                if np.isnan(out[h, r]):
                    bits = (w >> np.uint64(32 * h)) & np.uint64(0xFFFFFFFF)
                    layer = np.int64(bits & np.uint64(127))
                    sign = np.float64((bits >> np.uint64(7)) & np.uint64(1)) * 2.0 - 1.0
                    u = np.float64(bits >> np.uint64(8)) * TWO_POW_M24
                    z, x = _ziggurat_rest(z, layer, u)
                    out[h, r] = sign * x
                    rejected -= 1
        r += 1
    state[i] = z


@kernel()
def exponential(state, i):
    return -np.log(uniform_open(state, i))


def new_stream(seed: int, evaluation: int, trial: int, robot: int, purpose: int) -> np.ndarray:
    """A one-word stream state array, ready for the draw functions."""
    return np.array([stream_seed(seed, evaluation, trial, robot, purpose)], dtype=np.uint64)
