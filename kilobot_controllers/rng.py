"""Counter-based random streams shared by the batch engine and the ROS nodes.

Every draw comes from a SplitMix64 stream whose seed is a hash of (experiment seed, evaluation,
trial, robot, purpose). A stream is one uint64 word held in an array, so the same numba function
advances it inside the parallel batch kernel and inside a single controller node, and trial k of
seed s sees the same numbers whatever batch, thread or process it runs in.
"""
import statistics

import numpy as np

from kilobot_controllers.base import kernel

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


def _quantile_table(bits: int = 12) -> np.ndarray:
    """The 2^bits quantiles of N(0, 1) at probabilities (k + 1/2) / 2^bits, scaled so that a
    uniformly chosen entry has variance exactly 1 (its mean is 0 by symmetry)."""
    size = 1 << bits
    inv = statistics.NormalDist().inv_cdf
    q = np.array([inv((k + 0.5) / size) for k in range(size)])
    return q / np.sqrt(np.mean(q * q))


#: normal_pairs' table: 4096 normal quantiles, 32 KiB, so it stays in the first-level cache
QUANTILES = _quantile_table()
QUANTILE_MASK = np.uint64(len(QUANTILES) - 1)
#: the largest |normal_pairs()| value, 3.67 (the quantile at 1 - 1/8192, rescaled)
QUANTILE_MAX = float(QUANTILES[-1])
TWELVE = np.uint64(12)


@kernel(borrows=True)
def normal_pairs(state, i, out):
    """Fill the 1-D array out (2n values: the left wheels', then the right's) with independent
    draws of a discretised standard normal: a uniformly chosen entry of QUANTILES, the 4096
    quantiles of N(0, 1) at (k + 1/2) / 4096 scaled to variance 1 (mean 0 and variance 1
    exactly, every quantile of N(0, 1) to within 1/8192 in probability, nothing beyond +-3.67).
    Five 12-bit indices come from each 64-bit draw, in the order of out's entries, so 2n values
    cost (2n + 4) // 5 draws and no branch. out is 1-D because a reshape in here would be a
    library call on every step.

    It feeds only the wheel-speed jitter (argos: sd 1e-4 of the wheel speed, redrawn for every
    wheel and step), where a grid of 4096 levels is far finer than anything the motion can
    show; the ziggurat it replaced cost about twice as much. All left values, then all right
    ones, not n pairs, so that the jittered motion constants read them as contiguous vectors."""
    m = out.shape[0]
    z = state[i]
    full = m // 5
    for w in range(full):
        z = z + GOLDEN
        x = mix64(z)
        out[5 * w] = QUANTILES[x & QUANTILE_MASK]
        out[5 * w + 1] = QUANTILES[(x >> TWELVE) & QUANTILE_MASK]
        out[5 * w + 2] = QUANTILES[(x >> np.uint64(24)) & QUANTILE_MASK]
        out[5 * w + 3] = QUANTILES[(x >> np.uint64(36)) & QUANTILE_MASK]
        out[5 * w + 4] = QUANTILES[(x >> np.uint64(48)) & QUANTILE_MASK]
    if 5 * full < m:
        z = z + GOLDEN
        x = mix64(z)
        for k in range(5 * full, m):
            out[k] = QUANTILES[x & QUANTILE_MASK]
            x = x >> TWELVE
    state[i] = z


@kernel()
def exponential(state, i):
    return -np.log(uniform_open(state, i))


def new_stream(seed: int, evaluation: int, trial: int, robot: int, purpose: int) -> np.ndarray:
    """A one-word stream state array, ready for the draw functions."""
    return np.array([stream_seed(seed, evaluation, trial, robot, purpose)], dtype=np.uint64)
