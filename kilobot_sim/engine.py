"""The batch engine: trials x robots simulated at once, parallel over trials.

Trial k of (seed, evaluation) draws only from streams keyed by k, and each trial runs start to end
on one thread, so its records do not depend on the batch it is in or on the thread count.
Compiled code is cached on disk (numba cache=True): only the first run of a fresh install compiles.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Iterable

import numba
import numpy as np
from numba import prange

from kilobot_controllers import kernels as K
from kilobot_sim import kernel
from kilobot_sim import world as W
from kilobot_sim.config import SEED_MAX, ConfigError, WorldConfig, check_int
from kilobot_controllers.rng import STREAM_WORLD, WORLD, stream_seed

MAX_TRIALS = 1_000_000


@kernel()
def run_trial(wp, wi, seed, evaluation, trial, kind, cf, ct, inputs, neg, k, gates, left_fold,
              n_nodes, init_states, use_init, early_end, found, pose, target, segments):
    """Simulate one trial; write first-passage steps (-1 = censored), final poses, target and
    the segment tallies summed over robots (decisions, straight kilo-ticks decided, executed).
    With early_end the trial stops once every robot has found the target: the first passage
    records are the same; the final poses and tallies are those of that step."""
    # thread-local copies: arrays shared between threads would bounce their reference counts
    wp, wi, cf, ct = wp.copy(), wi.copy(), cf.copy(), ct.copy()
    inputs, neg, k, gates = inputs.copy(), neg.copy(), k.copy(), gates.copy()
    wi[W.WI_EARLY_END] = early_end
    n = wi[W.WI_ROBOTS]
    rng = np.empty(1, np.uint64)
    rng[0] = stream_seed(seed, evaluation, trial, WORLD, STREAM_WORLD)
    tgt = np.zeros(2)
    fs = np.zeros((W.F_SIZE, W.ROW))
    ist = np.zeros((W.I_SIZE, W.ROW), np.int64)
    n_pairs = max(n * (n - 1) // 2, 1)
    pairs = np.zeros((n_pairs, 2), np.int64)
    arb = np.zeros((W.A_SIZE, n_pairs))
    tc = np.zeros(W.T_SIZE, np.int64)
    W.init_trial(wp, wi, rng, tgt, fs, ist, arb, tc)

    ctl = K.new_controllers(kind, cf, ct, inputs, neg, k, gates, left_fold != 0, n_nodes,
                            init_states, use_init, seed, evaluation, trial, 0, n)
    W.advance(wp, wi, rng, tgt, fs, ist, pairs, arb, tc, wi[W.WI_STEPS], False, ctl)
    target[:] = tgt
    found[:] = ist[W.I_FOUND, :n]
    W.write_poses(fs, pose)
    K.segment_tallies(ctl.cs, ct, W.kilo_ticks(tc[W.T_STEP], wi[W.WI_KT_NUM], wi[W.WI_KT_DEN]),
                      segments)


# nogil: a simulator worker runs this on a thread of its own while its executor keeps answering
@kernel(parallel=True, nogil=True)
def run_pairs(wp, wi, ct, pair_strategy, pair_seed, pair_evaluation, pair_trial, kinds, cfs,
              inputs, negs, ks, gates, left_folds, n_nodes, init_states, use_inits, early_end,
              found, poses, targets, segments):
    """Many (strategy, trial) pairs in one call, handed out across threads one by one (the
    caller sets the parallel chunk size to 1: trials differ in cost). Strategy s's network
    arrays are inputs[s], negs[s], ks[s], gates[s] (padded to the largest network), its fixed
    initial states init_states[s] (used where use_inits[s])."""
    for b in prange(pair_trial.shape[0]):
        s = pair_strategy[b]
        run_trial(wp, wi, pair_seed[b], pair_evaluation[b], pair_trial[b], kinds[s], cfs[s], ct,
                  inputs[s], negs[s], ks[s], gates[s], left_folds[s] != 0, n_nodes[s],
                  init_states[s], use_inits[s] != 0, early_end, found[b], poses[b], targets[b],
                  segments[b])


@dataclasses.dataclass
class TrialRecords:
    """First passage records of a batch of trials, axis order (trials, robots)."""

    trials: np.ndarray  # (S,) trial indices
    first_passage_steps: np.ndarray  # (S, R) int64, -1 = not found (censored at T)
    final_poses: np.ndarray  # (S, R, 3) x, y, heading
    targets: np.ndarray  # (S, 2)
    step_s: float
    n_steps: int
    kilo_ticks_per_step: tuple[int, int]
    #: (S, 3) int64 per trial, summed over robots: decisions, straight kilo-ticks decided,
    #: straight kilo-ticks executed (None where the records came from elsewhere)
    segments: np.ndarray | None = None

    @property
    def mean_straight_kilo_ticks(self) -> float:
        """D-bar: the mean straight duration the controllers decided in these trials."""
        if self.segments is None:
            raise ValueError("these records carry no segment tallies")
        decisions = int(self.segments[:, 0].sum())
        return float(self.segments[:, 1].sum()) / decisions if decisions else float("nan")

    @property
    def found(self) -> np.ndarray:
        return self.first_passage_steps >= 0

    @property
    def trial_length_s(self) -> float:
        return self.n_steps * self.step_s

    def first_passage_s(self) -> np.ndarray:
        """Simulated seconds; censored entries hold T."""
        steps = np.where(self.found, self.first_passage_steps, self.n_steps)
        return steps * self.step_s

    def first_passage_kilo_ticks(self) -> np.ndarray:
        num, den = self.kilo_ticks_per_step
        steps = np.where(self.found, self.first_passage_steps, self.n_steps)
        return (steps * num) // den

    @staticmethod
    def concatenate(parts: list["TrialRecords"]) -> "TrialRecords":
        first = parts[0]
        return TrialRecords(
            trials=np.concatenate([p.trials for p in parts]),
            first_passage_steps=np.concatenate([p.first_passage_steps for p in parts]),
            final_poses=np.concatenate([p.final_poses for p in parts]),
            targets=np.concatenate([p.targets for p in parts]),
            step_s=first.step_s, n_steps=first.n_steps,
            kilo_ticks_per_step=first.kilo_ticks_per_step,
            segments=None if any(p.segments is None for p in parts)
            else np.concatenate([p.segments for p in parts]))


@dataclasses.dataclass
class Unit:
    """One evaluation to run in a multi-strategy batch: a spec on trials of (seed, evaluation)."""

    spec: object
    seed: int
    trials: np.ndarray | int | Iterable[int]
    evaluation: int = 0
    initial_states: np.ndarray | None = None


def _checked_trials(trials) -> np.ndarray:
    if isinstance(trials, bool):
        raise ConfigError("trials", trials, f"a trial count from 1 to {MAX_TRIALS} or trial indices")
    if isinstance(trials, (int, np.integer)):
        check_int("trials", trials, 1, MAX_TRIALS)
        return np.arange(int(trials), dtype=np.int64)
    trials = np.asarray(list(trials) if not isinstance(trials, np.ndarray) else trials, np.int64)
    if trials.ndim != 1 or trials.size == 0 or (trials < 0).any():
        raise ConfigError("trials", trials.tolist()[:5], "a non-empty list of trial indices >= 0")
    return trials


_COMPILE_NOTICE = "compiling the simulation kernels, first run only, about 20-70 s"
_kernels_checked = False


def _batch_kernel_index() -> str | None:
    """The index file numba itself would load for run_pairs from this checkout's sources (None
    for a numba without these internals)."""
    try:
        return run_pairs._cache._cache_file._index_path
    except AttributeError:
        return None


def kernels_cached() -> bool:
    """Whether numba's on-disk cache already holds this checkout's batch kernel. numba keys its
    cache entries by the source file's path, so another checkout's entries in the same cache
    folder do not count."""
    import glob
    import os

    index = _batch_kernel_index()
    if index is not None:
        return os.path.exists(index)
    from kilobot_sim import KERNEL_CACHE_DIR  # fallback: any entry of the cache folder

    return bool(glob.glob(os.path.join(KERNEL_CACHE_DIR, "**", "engine.run_pairs-*.nbi"),
                          recursive=True))


def _announce_compile() -> None:
    """One line on stderr before the kernels' first compile, so a new user knows why the first
    run waits; nothing once they are cached (checked once per process)."""
    global _kernels_checked
    if _kernels_checked:
        return
    _kernels_checked = True
    if not kernels_cached():
        import sys

        print(_COMPILE_NOTICE, file=sys.stderr, flush=True)


def simulate_many(cfg: WorldConfig, units: list[Unit], early_end: bool = True) -> list[TrialRecords]:
    """Run many evaluations (of one world config) in one kernel call: every (unit, trial) pair
    is handed to the threads one by one, so short trials never leave a thread idle while a long
    one runs. Each unit's records equal simulate() of it alone (trial k of a seed is the same
    trial whatever the batch).

    early_end stops a trial once every robot has found the target (first passage records
    unchanged; final poses and segment tallies are those of the last step run)."""
    from kilobot_controllers.specs import timing_vector

    if not units:
        return []
    n_robots = cfg.robots
    prepared = []
    for u in units:
        seed = check_int("seed", u.seed, 0, SEED_MAX)
        evaluation = check_int("evaluation", u.evaluation, 0, SEED_MAX)
        trials = _checked_trials(u.trials)
        n_nodes = u.spec.n_nodes
        states = u.initial_states
        if states is None:
            states = getattr(u.spec, "initial_states", None)  # a network file's fixed states
        if states is not None:
            states = np.asarray(states, np.uint8)
            expected = (n_robots, n_nodes)
            if states.shape != expected:
                raise ConfigError("initial_states", f"shape {states.shape}",
                                  f"expected shape {expected} (robots, nodes)")
        prepared.append((u.spec, seed, evaluation, trials, n_nodes, states,
                         u.spec.network_arrays()))
    n_units = len(prepared)
    # the network arrays stacked per strategy, padded to the largest (kernels read only the
    # first n_nodes rows and k[i] inputs of a network)
    rows = max(max(p[6][0].shape[0] for p in prepared), 1)
    cols = max(max(p[6][0].shape[1] for p in prepared), 1)
    gcols = max(max(p[6][3].shape[1] for p in prepared), 1)
    nodes_max = max(max(p[4] for p in prepared), 1)
    inputs = np.zeros((n_units, rows, cols), np.int32)
    negs = np.zeros((n_units, rows, cols), np.uint8)
    ks = np.zeros((n_units, rows), np.int32)
    gates = np.zeros((n_units, rows, gcols), np.int8)
    left_folds = np.zeros(n_units, np.uint8)
    kinds = np.zeros(n_units, np.int64)
    cfs = np.zeros((n_units, 2))
    n_nodes = np.zeros(n_units, np.int64)
    init_states = np.zeros((n_units, n_robots, nodes_max), np.uint8)
    use_inits = np.zeros(n_units, np.uint8)
    for s, (spec, _, _, _, nn, states, (inp, neg, k, gate, lf)) in enumerate(prepared):
        inputs[s, :inp.shape[0], :inp.shape[1]] = inp
        negs[s, :neg.shape[0], :neg.shape[1]] = neg
        ks[s, :k.shape[0]] = k
        gates[s, :gate.shape[0], :gate.shape[1]] = gate
        left_folds[s] = bool(lf)
        kinds[s] = spec.kind
        cfs[s, :] = spec.params()
        n_nodes[s] = nn
        if states is not None:
            init_states[s, :, :nn] = states
            use_inits[s] = 1
    pair_strategy = np.concatenate([np.full(p[3].size, s, np.int64) for s, p in enumerate(prepared)])
    pair_seed = np.concatenate([np.full(p[3].size, p[1], np.int64) for p in prepared])
    pair_evaluation = np.concatenate([np.full(p[3].size, p[2], np.int64) for p in prepared])
    pair_trial = np.concatenate([p[3] for p in prepared])
    total = pair_trial.size
    wp, wi = W.pack_world(cfg)
    found = np.empty((total, n_robots), np.int64)
    poses = np.empty((total, n_robots, 3))
    targets = np.empty((total, 2))
    segments = np.zeros((total, 3), np.int64)
    _announce_compile()
    previous = numba.set_parallel_chunksize(1)  # trials differ in cost: hand them out one by one
    try:
        run_pairs(wp, wi, timing_vector(cfg), pair_strategy, pair_seed, pair_evaluation,
                  pair_trial, kinds, cfs, inputs, negs, ks, gates, left_folds, n_nodes,
                  init_states, use_inits, bool(early_end), found, poses, targets, segments)
    finally:
        numba.set_parallel_chunksize(previous)
    f = cfg.kilo_ticks_per_step
    out, start = [], 0
    for p in prepared:
        stop = start + p[3].size
        out.append(TrialRecords(p[3], found[start:stop], poses[start:stop], targets[start:stop],
                                cfg.step_s, cfg.n_steps, (f.numerator, f.denominator),
                                segments[start:stop]))
        start = stop
    return out


def simulate(cfg: WorldConfig, spec, seed: int, trials: Iterable[int] | int, evaluation: int = 0,
             initial_states: np.ndarray | None = None, early_end: bool = True) -> TrialRecords:
    """Run the given trials (indices, or a count meaning 0..n-1) of (seed, evaluation).

    initial_states (robots, N) fixes every robot's initial network state for all trials (the GA
    uses this); by default those the spec's network file carries, else each robot of each trial
    draws its own. early_end: see simulate_many.
    """
    return simulate_many(cfg, [Unit(spec, seed, trials, evaluation, initial_states)], early_end)[0]


def simulate_chunked(cfg: WorldConfig, spec, seed: int, trials: int, evaluation: int = 0,
                     chunk: int | None = None, progress=None, initial_states=None) -> TrialRecords:
    """simulate() in chunks of trials, calling progress(n_done) after each (same records)."""
    chunk = chunk or max(4 * numba.get_num_threads(), 8)
    parts = []
    for start in range(0, trials, chunk):
        idx = np.arange(start, min(start + chunk, trials), dtype=np.int64)
        parts.append(simulate(cfg, spec, seed, idx, evaluation, initial_states))
        if progress is not None:
            progress(idx.size)
    return TrialRecords.concatenate(parts)


def warm_up(cfg: WorldConfig, spec) -> float:
    """Compile (or load from cache) the kernels on a one-step world; return the seconds it took."""
    t0 = time.perf_counter()
    simulate(cfg.replace(trial_length_s=cfg.step_s), spec, 0, 1)
    return time.perf_counter() - t0


__all__ = ["TrialRecords", "Unit", "simulate", "simulate_many", "simulate_chunked", "warm_up"]
