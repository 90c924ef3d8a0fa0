"""Batch engine: determinism across batches and threads, and equality with the stepped world."""
import numpy as np
import pytest

from kilobot_controllers.specs import BNSpec, LMCRWSpec, RobotController, rbn_spec
from kilobot_controllers.boolean_network import BooleanNetwork
from kilobot_sim.config import ConfigError, load_profile
from kilobot_sim.engine import Unit, simulate, simulate_chunked, simulate_many
from kilobot_sim.world import TrialWorld

SPECS = {"lmcrw": LMCRWSpec(0.75, 1.8), "bn": rbn_spec(20, 3)}


def short(profile, seconds=60.0):
    return load_profile(profile, trial_length_s=seconds)


def same(a, b):
    return (np.array_equal(a.first_passage_steps, b.first_passage_steps)
            and np.array_equal(a.final_poses, b.final_poses)
            and np.array_equal(a.targets, b.targets))


@pytest.mark.parametrize("profile", ["paper", "argos"])
@pytest.mark.parametrize("name", sorted(SPECS))
def test_same_trials_whatever_the_batch_and_threads(profile, name, threads):
    cfg, spec = short(profile), SPECS[name]
    threads(2)
    whole = simulate(cfg, spec, 5, 6, evaluation=1)
    assert same(whole, simulate(cfg, spec, 5, 6, evaluation=1))  # bit for bit
    halves = [simulate(cfg, spec, 5, [0, 1, 2], 1), simulate(cfg, spec, 5, [3, 4, 5], 1)]
    assert np.array_equal(np.concatenate([h.final_poses for h in halves]), whole.final_poses)
    one = simulate(cfg, spec, 5, [4], 1)
    assert np.array_equal(one.first_passage_steps[0], whole.first_passage_steps[4])
    threads(1)
    assert same(whole, simulate(cfg, spec, 5, 6, evaluation=1))
    assert same(whole, simulate_chunked(cfg, spec, 5, 6, evaluation=1, chunk=4))
    # and a different seed or evaluation is a different experiment
    assert not np.array_equal(whole.targets, simulate(cfg, spec, 6, 6, 1).targets)
    assert not np.array_equal(whole.targets, simulate(cfg, spec, 5, 6, 2).targets)


@pytest.mark.parametrize("profile", ["paper", "argos"])
@pytest.mark.parametrize("name", sorted(SPECS))
def test_stepped_world_with_robot_controllers_equals_the_batch(profile, name):
    """The ROS lockstep path (one world stepped with per-robot controllers) is the same model."""
    cfg, spec = short(profile, 90.0), SPECS[name]
    batch = simulate(cfg, spec, 7, [3], evaluation=2, early_end=False)  # the lockstep runs to T
    w = TrialWorld(cfg, 7, 2, 3)
    ctrls = [RobotController(spec, cfg, 7, 2, 3, r) for r in range(cfg.robots)]
    while not w.done:
        w.step([c.mode_at(w.step_index) for c in ctrls])
    assert np.array_equal(w.first_passage_steps, batch.first_passage_steps[0])
    assert np.array_equal(w.poses(), batch.final_poses[0])
    assert np.array_equal(w.target, batch.targets[0])


def test_fixed_initial_states_apply_to_every_trial():
    cfg = short("paper", 30.0)
    net = BooleanNetwork.random(20, 4)
    states = np.random.default_rng(0).integers(0, 2, (cfg.robots, 20))
    a = simulate(cfg, BNSpec(net), 1, [0, 1], initial_states=states)
    b = simulate(cfg, BNSpec(net), 1, [0, 1])
    assert not np.array_equal(a.final_poses, b.final_poses)
    c = simulate(cfg, BNSpec(net), 1, [1], initial_states=states)
    assert np.array_equal(a.final_poses[1], c.final_poses[0])
    with pytest.raises(ConfigError):
        simulate(cfg, BNSpec(net), 1, 2, initial_states=states[:, :10])


def test_records_units():
    cfg = short("argos", 300.0)
    rec = simulate(cfg, LMCRWSpec(0.75, 1.8), 2, 4)
    t = rec.first_passage_s()
    assert np.all(t[~rec.found] == 300.0) and np.all(t[rec.found] < 300.0)
    kt = rec.first_passage_kilo_ticks()
    assert np.array_equal(kt, (np.where(rec.found, rec.first_passage_steps, 3000) * 31) // 10)


@pytest.mark.parametrize("bad", [0, -1, 10**9, True])
def test_bad_trial_counts(bad):
    with pytest.raises(ConfigError):
        simulate(short("paper"), LMCRWSpec(0.5, 1.5), 1, bad)


def test_segment_tallies_give_d_bar_of_a_hand_computed_network():
    """N = 4, every robot in state (0, 1, 1, 1). Nodes 0 and 1 (the turn bits) have no inputs and
    keep their state, so every turn is theta = pi * (2 - 1) / 1 = pi. Nodes 2 and 3 (the straight
    bits) are s1 AND NOT s_self, so with s1 = 1 they flip every step: the straight durations
    decided alternate 3, 0, 3, 0, ... kilo-ticks. In the paper profile (one kilo-tick a step,
    phases end exactly on time) decision 2j is at j(2T + 3) and decision 2j+1 at j(2T + 3) + T + 3,
    with T the turn's kilo-ticks, and the 3-tick segment of decision 2j starts at j(2T + 3) + T."""
    from kilobot_controllers import kernels as K
    from kilobot_controllers.specs import timing_vector

    c = np.zeros((4, 4), np.int8)
    c[2, 1], c[2, 2] = 1, 2
    c[3, 1], c[3, 3] = 1, 2
    net = BooleanNetwork(c, np.zeros((4, 3), np.int8))  # AND gates
    cfg = load_profile("paper", trial_length_s=100.0)
    length = cfg.n_steps  # kilo-ticks (one per step)
    turn = int(K.turn_kilo_ticks(np.pi, timing_vector(cfg)))
    period = 2 * turn + 3
    starts = sorted([j * period for j in range(length)] + [j * period + turn + 3 for j in range(length)])
    decisions = sum(t < length for t in starts)
    decided = 3 * sum(j * period < length for j in range(length))
    executed = sum(min(3, max(0, length - (j * period + turn))) for j in range(length)
                   if j * period < length)
    rec = simulate(cfg, BNSpec(net), 1, 3, initial_states=np.tile([0, 1, 1, 1], (cfg.robots, 1)))
    assert decisions > 10  # the trial holds many cycles
    expected = [cfg.robots * decisions, cfg.robots * decided, cfg.robots * executed]
    assert rec.segments.tolist() == [expected] * 3
    assert rec.mean_straight_kilo_ticks == pytest.approx(decided / decisions)


def test_a_left_fold_file_is_one_network_in_the_node_and_the_engine(tmp_path):
    """The controller node builds its spec from its parameters (spec_from_parameters); for a
    left-fold network file it must keep the file's reduction, as the command line does, so the
    node's robots and the engine give the same first passage times."""
    from kilobot_controllers.specs import network_file_spec
    from kilobot_sim.nodes.controller import spec_from_parameters

    class Parameters:  # the part of rclpy's Node that spec_from_parameters uses
        def __init__(self, **given):
            self.given = given

        def has_parameter(self, name):
            return False  # nothing declared yet: a node's first configure

        def declare_parameter(self, name, default, descriptor=None):
            return type("Parameter", (), {"value": self.given.get(name, default)})

    net = BooleanNetwork.random(20, 3, left_fold=True)
    path = tmp_path / "left.json"
    net.save(path)
    spec = spec_from_parameters(Parameters(controller="bn", network_file=str(path)))
    assert spec.network.left_fold
    cfg = short("argos", 300.0)
    engine = simulate(cfg, network_file_spec(path), 7, [0])
    w = TrialWorld(cfg, 7, 0, 0)
    ctrls = [RobotController(spec, cfg, 7, 0, 0, r) for r in range(cfg.robots)]
    while not w.done:
        w.step([c.mode_at(w.step_index) for c in ctrls])
    assert np.array_equal(w.first_passage_steps, engine.first_passage_steps[0])
    assert np.array_equal(w.poses(), engine.final_poses[0])
    # the reduction matters for this network: pairwise is another trajectory
    pairwise = simulate(cfg, network_file_spec(path, "pairwise"), 7, [0])
    assert not np.array_equal(pairwise.final_poses, engine.final_poses)
    forced = spec_from_parameters(Parameters(controller="bn", network_file=str(path), fold="pairwise"))
    assert not forced.network.left_fold


@pytest.mark.parametrize("profile", ["paper", "argos"])
def test_early_end_leaves_first_passage_records_unchanged(profile, threads):
    """A trial ends once every robot has found the target; before that the trial is the same,
    so every first passage step equals the full-length run's (and the trials did end early:
    fewer controller decisions were tallied)."""
    cfg = load_profile(profile, trial_length_s=600.0, detection_range_m=0.4)
    threads(2)
    for spec in SPECS.values():
        early = simulate(cfg, spec, 3, 8)
        full = simulate(cfg, spec, 3, 8, early_end=False)
        assert np.array_equal(early.first_passage_steps, full.first_passage_steps)
        all_found = early.found.all(axis=1)
        assert all_found.sum() >= 4  # the test exercises the early end
        assert (early.segments[all_found, 0] < full.segments[all_found, 0]).all()
        assert np.array_equal(early.segments[~all_found], full.segments[~all_found])
        assert np.array_equal(early.final_poses[~all_found], full.final_poses[~all_found])


@pytest.mark.parametrize("profile", ["paper", "argos"])
def test_a_multi_strategy_batch_equals_each_unit_alone(profile, threads):
    """One kernel call over (strategy, trial) pairs of different controllers, network sizes,
    seeds, evaluations and initial states gives every unit the records it gets alone."""
    cfg = short(profile, 120.0)
    states = np.random.default_rng(1).integers(0, 2, (cfg.robots, 18))
    units = [Unit(LMCRWSpec(0.75, 1.8), 5, 3, 1), Unit(rbn_spec(20, 3), 5, [2, 0], 1),
             Unit(BNSpec(BooleanNetwork.random(18, 4)), 9, [1, 4], 2, states),
             Unit(LMCRWSpec(0.3, 1.2), 2, [7], 0), Unit(rbn_spec(24, 1), 5, 2, 0)]
    threads(2)
    together = simulate_many(cfg, units)
    threads(1)
    for u, rec in zip(units, together):
        alone = simulate(cfg, u.spec, u.seed, u.trials, u.evaluation, u.initial_states)
        assert same(rec, alone) and np.array_equal(rec.segments, alone.segments)
        assert np.array_equal(rec.trials, alone.trials)


def test_another_checkouts_cached_kernels_do_not_hide_the_compile_notice(tmp_path):
    """numba keys its cache entries by the source file's path: a kernel cached by another
    checkout (same sources, same cache folder) is compiled again here, so the notice must show.
    Before, any engine.run_pairs entry in the cache folder silenced it."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = ("import pathlib\n"
            "from kilobot_sim import KERNEL_CACHE_DIR, engine\n"
            "print(engine.kernels_cached())\n"
            "other = pathlib.Path(KERNEL_CACHE_DIR) / 'kilobot_sim_0123456789abcdef0123'\n"
            "other.mkdir(parents=True)\n"
            "(other / 'engine.run_pairs-60.py311.nbi').write_bytes(b'x')\n"
            "print(engine.kernels_cached())\n")
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "PYTHONPATH": str(root)})
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "False"]
