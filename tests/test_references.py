"""The model against outside references: ARGoS runs of the same setups (../shared/reference in
the project workspace) and a closed-form trajectory. These check scientific results, which the
self-consistency tests (batch = stepped world = ROS) cannot: a modelling error shared by every
path passes those.

The reference folders are read only when present; otherwise each test skips saying so.
"""
import csv
import math
from pathlib import Path

import numpy as np
import pytest

from kilobot_controllers.boolean_network import BooleanNetwork
from kilobot_controllers.specs import BNSpec, LMCRWSpec
from kilobot_sim import world as W
from kilobot_sim.config import load_profile
from kilobot_sim.engine import TrialRecords, simulate
from kilobot_sim.survival import fit_records

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference"


def reference(*parts) -> Path:
    path = REFERENCE.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"the shared reference data ({'/'.join(parts)}) is not here: it lives in "
                    "../shared/reference beside the repository")
    return path


def logrank_p(t1, e1, t2, e2) -> float:
    from lifelines.statistics import logrank_test

    return float(logrank_test(t1, t2, e1, e2).p_value)


def straight_driving(robots: int, n_nodes: int = 40):
    """A controller that never turns: a network whose nodes have no inputs (so keep their state)
    and whose fixed state decodes to a turn of 0 and a straight segment of 2^(N/2) - 1
    kilo-ticks (9.4 h at N = 40), longer than any trial. It only "drives straight": with the
    wheel bias, that is a circle of about 10 cm."""
    half = n_nodes // 2
    state = np.zeros(n_nodes, np.uint8)
    state[: half - 1] = 1  # a = 2^(n-1) - 1: theta = 0
    state[half:] = 1
    net = BooleanNetwork(np.zeros((n_nodes, n_nodes), np.int64),
                         np.zeros((n_nodes, n_nodes - 1), np.int64))
    theta, straight = net.decode(state)
    assert theta == 0.0 and straight == 2**half - 1
    return BNSpec(net, source="straight driving"), np.tile(state, (robots, 1))


# ---- ARGoS, the authors' pipeline: straight driving and three N = 30 networks -------------------
@pytest.mark.slow
def test_twenty_straight_driving_robots_find_the_target_as_in_argos():
    """ARGoS: 0.68 (24 trials). The frictionless contact model gave 0.35: robots that only
    circle reach new ground only when contacts carry them."""
    reference("argos-authors-rbn30")
    cfg = load_profile("argos")
    spec, states = straight_driving(cfg.robots)
    rec = simulate(cfg, spec, 1, 30, initial_states=states)
    assert rec.found.mean() == pytest.approx(0.68, abs=0.07)


@pytest.mark.slow
def test_one_straight_driving_robot_finds_the_target_as_in_argos():
    """ARGoS: 0.25 over 36 trials (9 of 36, binomial standard error 0.072). The model gives
    about 0.20 (0.197 and 0.201 over 1000 trials on two seeds), so the tolerance is the
    reference's own sampling error, and an exact test must not reject the difference."""
    from scipy.stats import fisher_exact

    reference("argos-authors-rbn30")
    cfg = load_profile("argos", robots=1)
    spec, states = straight_driving(1)
    trials = 1000
    found = int(simulate(cfg, spec, 1, trials, initial_states=states).found.sum())
    assert found / trials == pytest.approx(0.25, abs=0.072)
    assert fisher_exact([[found, trials - found], [9, 27]]).pvalue > 0.01


def authors_network(k: int) -> BooleanNetwork:
    path = reference("argos-authors-rbn30", f"parameters_rbn_net{k}.txt")
    return BooleanNetwork.from_authors_text(path.read_text(), source=path.name, min_robots=20)


@pytest.mark.slow
@pytest.mark.parametrize("k", [0, 1, 2])
def test_authors_n30_networks_find_the_target_as_in_their_pipeline(k):
    """The authors' first three N = 30 RBNs with their fixed initial states, 300 trials here
    (seeds 1-3, as the peer-simulator test below) against their 30 ARGoS trials
    (fpt_n30_raw.csv, kilo-ticks; 0 = not found).

    It took 100 trials of seed 1 until the jitter's normals changed (ziggurat to quantile
    table), which moved network 0's log-rank p from 0.016 to 0.005. Over seeds 1-10 the 30 p
    values of the three networks spread evenly (one below 0.01, under either draw), and the
    networks' tests move together, because one seed gives them the same placements and biases.
    So one seed's 100 trials was a weak test; three seeds' 300 test the same claim with more
    of our side's data (p 0.04, 0.98, 0.21; before the change 0.04, 0.79, 0.21). On the contact
    solver: found 0.728, 0.745, 0.731 (ARGoS 0.747, 0.720, 0.748), p 0.04, 0.68, 0.17."""
    net = authors_network(k)
    rows = [r for r in csv.DictReader(reference("argos-authors-rbn30", "fpt_n30_raw.csv").open())
            if int(r["network"]) == k]
    cfg = load_profile("argos")
    horizon = cfg.kilo_ticks_at(cfg.n_steps)
    ref = np.array([float(r["ticks"]) for r in rows])
    ref_found = ref > 0
    rec = TrialRecords.concatenate([simulate(cfg, BNSpec(net), seed, 100,
                                             initial_states=net.initial_states)
                                    for seed in (1, 2, 3)])
    assert rec.found.mean() == pytest.approx(ref_found.mean(), abs=0.03)
    p = logrank_p(rec.first_passage_kilo_ticks().ravel(), rec.found.ravel(),
                  np.where(ref_found, ref, horizon), ref_found)
    assert p > 0.01


# ---- ARGoS, the paper-text setup (an independent peer run) --------------------------------------
@pytest.mark.slow
def test_lmcrw_agrees_with_the_peer_simulator():
    """fpt_cpp.csv: ARGoS + the Kilobot plugin, LMCRW(0.75, 1.8), 100 trials; its table: found
    0.743, t_f 2261 s. Our `paper` profile with the kilolib speed 1.129 cm/s and the target
    uniform over the disk of radius 0.435 m, as that run placed it. Each of three seeds of
    S = 100 must pass a log-rank test against it (the axle-point column, our reference point);
    the fraction and t_f of the 300 trials together must sit within 0.02 and 5%."""
    rows = list(csv.DictReader(reference("argos-paper-setup", "fpt_cpp.csv").open()))
    ref_found = np.array([bool(r["fpt_origin_anchor_s"]) for r in rows])
    ref_t = np.array([float(r["fpt_origin_anchor_s"] or 3000.0) for r in rows])
    cfg = load_profile("paper", straight_speed_m_per_s=0.01129, target_wall_margin_m=0.015)
    spec = LMCRWSpec(0.75, 1.8)
    parts = []
    for seed in (1, 2, 3):
        rec = simulate(cfg, spec, seed, 100)
        parts.append(rec)
        assert logrank_p(rec.first_passage_s().ravel(), rec.found.ravel(), ref_t, ref_found) > 0.01
    fit = fit_records(TrialRecords.concatenate(parts), "s", mle=False)
    # the contact solver's run: found 0.733, t_f 2309 s (the position projection gave 0.721 and
    # 2445 s, 8% high)
    assert fit.fraction_found_ == pytest.approx(0.743, abs=0.02)
    assert fit.t_f_ == pytest.approx(2261.0, rel=0.05)


# ---- physical sanity: the closed-form bias circle ----------------------------------------------
def circle_first_passages(cfg, worlds):
    """From the closed form alone: a robot with wheel speeds v + b_l, v + b_r traces a circle
    (radius v_mean L / (v_r - v_l)) about a fixed centre. Per trial, the step at which its
    reference point first comes within detection range of the target (-1: never), and whether
    its body stays clear of the wall for the whole trial (only then is the circle exact)."""
    n = cfg.n_steps
    t = np.arange(1, n + 1) * cfg.step_s
    out, clear = [], []
    for w in worlds:
        x0, y0, h0 = w.poses()[0]
        bl, br = w.fs[W.F_BIAS_L, 0], w.fs[W.F_BIAS_R, 0]
        vl, vr = cfg.straight_speed_m_per_s + bl, cfg.straight_speed_m_per_s + br
        omega = (vr - vl) / cfg.wheel_base_m
        radius = 0.5 * (vl + vr) / omega
        cx, cy = x0 - radius * math.sin(h0), y0 + radius * math.cos(h0)
        h = h0 + omega * t
        x, y = cx + radius * np.sin(h), cy - radius * np.cos(h)
        bx, by = x + cfg.body_offset_m * np.cos(h), y + cfg.body_offset_m * np.sin(h)
        clear.append(bool(np.hypot(bx, by).max() < cfg.arena_radius_m - cfg.body_radius_m - 1e-9))
        hit = np.nonzero(np.hypot(x - w.target[0], y - w.target[1]) <= cfg.detection_range_m)[0]
        out.append(int(hit[0]) + 1 if hit.size else -1)
    return np.array(out), np.array(clear)


def test_one_robot_circles_and_finds_the_target_as_the_closed_form_says():
    cfg = load_profile("paper", robots=1, trial_length_s=600.0)
    spec, states = straight_driving(1)
    trials = 60
    rec = simulate(cfg, spec, 4, trials, initial_states=states)
    expected, clear = circle_first_passages(cfg, [W.TrialWorld(cfg, 4, 0, t) for t in range(trials)])
    assert clear.sum() >= 20 and (expected[clear] >= 0).sum() >= 2
    got = rec.first_passage_steps[clear, 0]
    # the same step, up to one step where the circle grazes the detection radius
    assert np.all((got >= 0) == (expected[clear] >= 0))
    assert np.abs(got - expected[clear]).max() <= 1
