"""The contact solver against ARGoS's contact probes and against pymunk (Chipmunk 2D, the engine
inside ARGoS's dynamics2d, built with ARGoS's constants). See tests/contact_probes.py.

Nothing here is tuned to the probes: the constants are ARGoS's (mass, moment of inertia, servo
caps, friction 2.5 per robot shape and 0.1 per static shape, 10 physics steps of 10 iterations).
"""
import math

import numpy as np
import pytest

from tests import contact_probes as P

if not P.PROBES.exists():
    pytest.skip("the shared reference data (argos-contact-probes) is not here: it lives in "
                "../shared/reference beside the repository", allow_module_level=True)

SCENARIOS = P.scenarios()
NAMES = [s["name"] for s in SCENARIOS]


@pytest.fixture(scope="module")
def solver_runs():
    return {s["name"]: P.solver_run(s) for s in SCENARIOS}


@pytest.mark.parametrize("name", NAMES)
def test_each_probe_moves_as_in_argos(solver_runs, name):
    """Each robot's body-centre displacement within 1 cm of ARGoS's, its time in robot contact
    within 1 s; in the wheel-bias scenarios the contact ends within 2 s of ARGoS's."""
    s = SCENARIOS[NAMES.index(name)]
    ours = P.metrics(s, solver_runs[name])
    for robot, m in ours.items():
        ref = P.argos_summary()[(name, robot)]
        miss = math.hypot(m["dx_cm"] - ref["dx_cm"], m["dy_cm"] - ref["dy_cm"])
        assert miss < 1.0, f"{robot}: displacement {miss:.2f} cm from ARGoS's"
        assert abs(m["robot_contact_s"] - ref["robot_contact_s"]) <= 1.0 + 1e-9, robot
        if s["group"].startswith("4"):
            ours_sep, argos_sep = m["first_separation_s"], ref["first_separation_s"]
            if math.isnan(argos_sep):
                assert math.isnan(ours_sep), f"{robot} separated at {ours_sep} s; ARGoS's never did"
            else:
                assert abs(ours_sep - argos_sep) <= 2.0 + 1e-9, robot


@pytest.mark.parametrize("name", NAMES)
def test_contact_never_turns_a_robot(solver_runs, name):
    """The angular servo (1 mN m) outweighs every contact torque: each robot's heading follows
    its own drive exactly as it would alone."""
    s = SCENARIOS[NAMES.index(name)]
    traj = solver_runs[name]
    for i, (robot, *_rest) in enumerate(s["robots"]):
        alone = dict(s, robots=[s["robots"][i]], arena=False)
        drive = P.drives(s)
        alone_traj = P.solver_run(alone, drive=lambda k, t, i=i: drive(i, t))
        turned = np.unwrap(traj[robot][:, 2]) - np.unwrap(alone_traj[robot][:, 2])
        assert np.max(np.abs(turned)) < 1e-9, robot


@pytest.mark.parametrize("name", NAMES)
def test_solver_tracks_pymunk(solver_runs, name):
    """Tick by tick within 0.5 mm of pymunk with ARGoS's constants and the authors' 50 wall
    boxes (the argos profile's wall is their 50-gon)."""
    s = SCENARIOS[NAMES.index(name)]
    oracle = P.pymunk_run(s)
    for robot, poses in solver_runs[name].items():
        gap = np.max(np.hypot(*(poses[:, :2] - oracle[robot][:, :2]).T))
        assert gap < 0.0005, f"{robot}: {gap * 1000:.3f} mm from pymunk"


def test_pymunk_itself_meets_the_probes():
    """The oracle is only as good as its agreement with ARGoS: with the authors' 50 wall boxes
    it meets every probe tolerance."""
    for s in SCENARIOS:
        ours = P.metrics(s, P.pymunk_run(s))
        for robot, m in ours.items():
            ref = P.argos_summary()[(s["name"], robot)]
            assert math.hypot(m["dx_cm"] - ref["dx_cm"], m["dy_cm"] - ref["dy_cm"]) < 1.0
            assert abs(m["robot_contact_s"] - ref["robot_contact_s"]) <= 1.0 + 1e-9


def test_probe_metrics_recompute_argos_summary():
    """The metric definitions reproduce every value of argos_probe_summary.csv from ARGoS's own
    logs (to its printed precision), so the comparisons above measure what ARGoS measured."""
    for s in SCENARIOS:
        for robot, m in P.metrics(s, P.argos_log(s["name"])).items():
            ref = P.argos_summary()[(s["name"], robot)]
            for key, value in m.items():
                if math.isnan(ref[key]):
                    assert math.isnan(value), (s["name"], robot, key)
                else:
                    assert abs(value - ref[key]) < 0.0015 + 1e-9, (s["name"], robot, key)


# ---- whole swarms: contact statistics of 20-robot runs ------------------------------------------
def _argos_row(filename, **match):
    import csv

    with open(P.PROBES / filename) as f:
        for row in csv.DictReader(f):
            if all(row[k] == v for k, v in match.items()):
                return {k: (float(v) if k not in ("source", "prefix", "case") else v)
                        for k, v in row.items()}
    raise LookupError(match)


@pytest.mark.slow
def test_lmcrw_swarm_touches_as_in_argos():
    """ARGoS (10 trials of the authors' CRWLEVY(0.75, 1.8), 3000 s): robot contact 0.216 of
    robot-time, wall 0.128, mean pair episode 9.1 s; touching robots keep moving, 0.77 cm/s
    (0.55 touching a robot and the wall). Here: 10 trials of seed 1."""
    from kilobot_controllers.specs import LMCRWSpec
    from kilobot_sim.config import load_profile
    from tests.contact_stats import contact_summary

    argos = _argos_row("argos_lmcrw_contact_summary.csv", prefix="argos_lmcrw")
    mobility = _argos_row("argos_mobility_in_contact.csv", case="ARGoS LMCRW (3 tr)")
    ours = contact_summary(load_profile("argos"), LMCRWSpec(0.75, 1.8), 1, 10)
    assert ours["frac_robot_contact"] == pytest.approx(argos["frac_robot_contact"], abs=0.02)
    assert ours["frac_wall"] == pytest.approx(argos["frac_wall"], abs=0.02)
    assert ours["pair_episode_mean_s"] == pytest.approx(argos["pair_episode_mean_s"], abs=1.5)
    assert ours["speed_robot_contact_cm_s"] == pytest.approx(
        mobility["speed_robot_contact_cm_s"], abs=0.05)
    assert ours["speed_robot_and_wall_cm_s"] == pytest.approx(
        mobility["speed_robot_and_wall_cm_s"], abs=0.07)


@pytest.mark.slow
def test_authors_n30_network_swarm_touches_as_in_argos():
    """ARGoS (3 trials of the authors' N = 30 network 0): robot contact 0.44 of robot-time, and
    touching robots still move at 0.82 cm/s (the force budget). Here: 3 trials of seed 1."""
    from kilobot_controllers.boolean_network import BooleanNetwork
    from kilobot_controllers.specs import BNSpec
    from kilobot_sim.config import load_profile
    from tests.contact_stats import contact_summary

    path = P.PROBES.parent / "argos-authors-rbn30" / "parameters_rbn_net0.txt"
    net = BooleanNetwork.from_authors_text(path.read_text(), source=path.name, min_robots=20)
    mobility = _argos_row("argos_mobility_in_contact.csv", case="ARGoS N30 net0 (3)")
    ours = contact_summary(load_profile("argos"), BNSpec(net), 1, 3,
                           initial_states=net.initial_states)
    assert ours["frac_robot_contact"] == pytest.approx(0.44, abs=0.05)
    assert ours["speed_robot_contact_cm_s"] == pytest.approx(
        mobility["speed_robot_contact_cm_s"], abs=0.07)
