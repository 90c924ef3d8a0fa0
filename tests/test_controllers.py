"""Controllers: sampler distributions, LMCRW decisions, the segment clock in both profiles."""
import math

import numpy as np
import pytest
from numba import njit
from scipy import stats

from kilobot_controllers import kernels as K
from kilobot_controllers.boolean_network import BooleanNetwork
from kilobot_controllers.specs import (BNSpec, LMCRWSpec, RobotController,
                                       initial_bn_state, timing_vector)
from kilobot_sim.config import ConfigError, load_profile
from kilobot_controllers.rng import exponential, new_stream, uniform_open


@njit(cache=True)
def draw_theta(rho, n, st):
    out = np.empty(n)
    for i in range(n):
        out[i] = K.wrapped_cauchy_abs(rho, uniform_open(st, 0))
    return out


@njit(cache=True)
def draw_stable(alpha, n, st):
    out = np.empty(n)
    for i in range(n):
        v = np.pi * (uniform_open(st, 0) - 0.5)
        out[i] = K.symmetric_stable(alpha, v, exponential(st, 0))
    return out


def folded_wrapcauchy_cdf(rho):
    if rho == 0:
        return lambda x: x / np.pi
    dist = stats.wrapcauchy(rho)
    # P(|theta| <= x) for theta wrapped to (-pi, pi]
    return lambda x: dist.cdf(x) + 1.0 - dist.cdf(2 * np.pi - x)


@pytest.mark.parametrize("rho", [0.0, 0.3, 0.75, 0.9])
def test_turn_angle_is_folded_wrapped_cauchy(rho):
    sample = draw_theta(rho, 4000, new_stream(1, 0, 0, 0, 9))
    assert sample.min() >= 0 and sample.max() <= np.pi
    assert stats.kstest(sample, folded_wrapcauchy_cdf(rho)).pvalue > 1e-3


@pytest.mark.parametrize("alpha", [1.2, 1.8])
def test_step_is_symmetric_alpha_stable(alpha):
    sample = draw_stable(alpha, 1500, new_stream(2, 0, 0, 0, 9))
    assert stats.kstest(sample, stats.levy_stable(alpha, 0.0).cdf).pvalue > 1e-3


def test_alpha_two_is_gaussian_of_variance_two():
    sample = draw_stable(2.0, 4000, new_stream(3, 0, 0, 0, 9))
    assert stats.kstest(sample, stats.norm(scale=math.sqrt(2)).cdf).pvalue > 1e-3


def test_lmcrw_decision_uses_side_angle_then_stable_step():
    cfg = load_profile("paper")
    ct, cf = timing_vector(cfg), LMCRWSpec(0.6, 1.4).params()
    st = new_stream(4, 0, 0, 0, 9)
    replay = st.copy()
    lefts = 0
    for _ in range(2000):
        theta, straight = K.lmcrw_decide(cf, ct, st, 0)
        # the same draws by hand: side, |theta|, V, W
        left = K.uniform(replay, 0) < 0.5
        t = K.wrapped_cauchy_abs(0.6, uniform_open(replay, 0))
        v = np.pi * (uniform_open(replay, 0) - 0.5)
        x = abs(K.symmetric_stable(1.4, v, exponential(replay, 0))) * 80
        assert theta == (-t if left else t)
        assert straight == int(x)
        lefts += theta < 0
    assert stats.binomtest(lefts, 2000, 0.5).pvalue > 1e-3


@pytest.mark.parametrize("rho, alpha", [(1.0, 1.8), (-0.1, 1.8), (0.5, 0.0), (0.5, 2.1)])
def test_lmcrw_parameters_validated(rho, alpha):
    with pytest.raises(ConfigError):
        LMCRWSpec(rho, alpha)


def bn_controller_modes(profile, state, steps, **over):
    """A BN whose state never changes (all K = 0): the same decision every time."""
    n = len(state)
    net = BooleanNetwork(np.zeros((n, n), int), np.zeros((n, n - 1), int))
    cfg = load_profile(profile, **over)
    ctrl = RobotController(BNSpec(net), cfg, 0, 0, 0, 0, initial_state=np.array(state, np.uint8))
    return [ctrl.mode_at(s) for s in range(steps)]


def test_paper_clock_turns_exactly_then_goes_straight():
    # N = 8: a = 0b0111 = 7, half = 7 -> theta = 0; use a = 0b1011 = 11 -> theta = pi*4/7 (right)
    state = [1, 1, 0, 1, 1, 0, 1, 0]  # straight = s4 + 2 s5 + 4 s6 + 8 s7 = 1 + 4 = 5
    theta = np.pi * 4 / 7
    turn_ticks = round(theta / (np.pi / 4) * 32)  # |theta| / 45 deg/s at 32 ticks/s
    modes = bn_controller_modes("paper", state, 2 * (turn_ticks + 5))
    cycle = [K.RIGHT] * turn_ticks + [K.STRAIGHT] * 5
    assert modes == cycle * 2


def test_argos_clock_ends_segments_after_the_duration():
    state = [1, 1, 0, 1, 1, 0, 1, 0]
    theta = np.pi * 4 / 7
    turn_kt = int(theta / np.pi * 160)  # 91 kilo-ticks
    cfg = load_profile("argos")
    modes = bn_controller_modes("argos", state, 60)
    # a segment started at step n0 ends at the first step n with kt(n) > kt(n0) + D
    expected, n0, phase = [], 0, "turn"
    for n in range(60):
        kt, kt0 = cfg.kilo_ticks_at(n), cfg.kilo_ticks_at(n0)
        if phase == "turn" and kt > kt0 + turn_kt:
            phase, n0 = "straight", n
        elif phase == "straight" and kt > cfg.kilo_ticks_at(n0) + 5:
            phase, n0 = "turn", n
        expected.append(K.RIGHT if phase == "turn" else K.STRAIGHT)
    assert modes == expected
    assert modes.count(K.RIGHT) > 0 and modes[:30].count(K.RIGHT) == 30


def test_empty_decisions_stop_for_one_step_each():
    # a = 0b011 = 3 = half -> theta = 0 and straight = 0: the robot stops, one decision a step
    state = [1, 1, 0, 0, 0, 0]
    assert bn_controller_modes("paper", state, 5) == [K.STOP] * 5
    # in argos every segment lasts at least one step: turn 0, straight 0 -> alternate
    assert bn_controller_modes("argos", state, 4) == [K.RIGHT, K.STRAIGHT, K.RIGHT, K.STRAIGHT]


@pytest.mark.parametrize("profile", ["paper", "argos"])
def test_compat_original_code_zeroes_left_turns_but_the_extreme_one(profile):
    """The authors' controller took C's integer abs() of the left angle (a fraction of pi)."""
    compat = {"compat": "original-code"}
    left = [1, 0, 0, 0, 1, 0, 1, 0]  # a = 1, half = 7: theta = -6 pi / 7; straight 5
    normal = bn_controller_modes(profile, left, 120)
    zeroed = bn_controller_modes(profile, left, 120, **compat)
    assert normal.count(K.LEFT) > 60
    # argos: a zero-length turn still lasts one step; paper: none
    assert zeroed.count(K.LEFT) == (0 if profile == "paper" else zeroed.count(K.STRAIGHT) // 2)
    extreme = [0, 0, 0, 0, 1, 0, 1, 0]  # a = 0: theta = -pi, integer abs 1: a full pi turn
    assert bn_controller_modes(profile, extreme, 300, **compat) == \
        bn_controller_modes(profile, extreme, 300)
    right = [1, 1, 0, 1, 1, 0, 1, 0]
    assert bn_controller_modes(profile, right, 300, **compat) == \
        bn_controller_modes(profile, right, 300)


def test_argos_turn_is_160_ticks_per_pi():
    ct = timing_vector(load_profile("argos"))
    assert K.turn_kilo_ticks(np.pi, ct) == 160
    assert K.turn_kilo_ticks(np.pi / 2, ct) == 80
    ct = timing_vector(load_profile("paper"))
    assert K.turn_kilo_ticks(np.pi / 4, ct) == 32  # one second at 45 deg/s


def test_initial_states_differ_per_robot_and_are_reproducible():
    a = initial_bn_state(20, 1, 0, 0, 0)
    assert np.array_equal(a, initial_bn_state(20, 1, 0, 0, 0))
    others = [initial_bn_state(20, 1, 0, 0, r) for r in range(1, 6)]
    assert all(not np.array_equal(a, o) for o in others)
