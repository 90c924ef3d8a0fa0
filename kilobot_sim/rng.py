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
    """Standard normal by Box-Muller (one value per two uniforms)."""
    u1 = uniform_open(state, i)
    u2 = uniform(state, i)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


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


@kernel()
def exponential(state, i):
    return -np.log(uniform_open(state, i))


def new_stream(seed: int, evaluation: int, trial: int, robot: int, purpose: int) -> np.ndarray:
    """A one-word stream state array, ready for the draw functions."""
    return np.array([stream_seed(seed, evaluation, trial, robot, purpose)], dtype=np.uint64)
