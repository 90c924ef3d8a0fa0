"""World physics and detection: speeds, pivots, bias circles, containment, no overlap, targets."""
import math

import numpy as np
import pytest

from kilobot_controllers.kernels import LEFT, RIGHT, STOP, STRAIGHT
from kilobot_controllers.specs import LMCRWSpec, RobotController
from kilobot_sim import world as W
from kilobot_sim.config import load_profile


def placed_world(cfg, poses, biases=None, target=(5.0, 5.0)):
    """A TrialWorld with hand-placed robots (x, y, heading), wheel biases and target."""
    w = W.TrialWorld(cfg, 0, 0, 0)
    poses = np.asarray(poses, float)
    n = len(poses)
    w.fs[W.F_X, :n], w.fs[W.F_Y, :n] = poses[:, 0], poses[:, 1]
    w.fs[W.F_C, :n], w.fs[W.F_S, :n] = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    b = np.zeros((len(poses), 2)) if biases is None else np.asarray(biases, float)
    w.fs[W.F_BIAS_L, :n], w.fs[W.F_BIAS_R, :n] = b[:, 0], b[:, 1]
    w.target[:] = target
    w.tc[W.T_NPAIRS] = -1  # positions changed: rebuild the contact candidates
    return w


def free_space(profile="paper", robots=1, **over):
    return load_profile(profile, robots=robots, arena_radius_m=5.0, **over)


def servo_path(target, step_pull, n_physics, h):
    """Distance (or angle) covered in n_physics physics steps of length h from rest by a servo
    that pulls the velocity toward `target` by at most step_pull a step; each physics step moves
    with the velocity the one before left (the solver's order, as Chipmunk's)."""
    v, covered = 0.0, 0.0
    for _ in range(n_physics):
        covered += h * v
        v += max(-step_pull, min(step_pull, target - v))
    return covered


def physics_h(cfg):
    return cfg.step_s / cfg.physics_substeps


def test_straight_speed_matches_model():
    """From rest the linear servo (1 mN on 10 g) reaches 1 cm/s in 0.1 s, then holds it."""
    cfg = free_space()
    w = placed_world(cfg, [[0.1, -0.2, 0.7]])
    for _ in range(320):  # 10 s
        w.step([STRAIGHT])
    x, y, h = w.poses()[0]
    pull = cfg.servo_max_force_n / cfg.robot_mass_kg * physics_h(cfg)
    expected = servo_path(0.01, pull, 320 * cfg.physics_substeps, physics_h(cfg))
    assert expected == pytest.approx(0.1 - 0.01 * 0.1 / 2, abs=2e-5)  # the ramp costs 0.5 mm
    assert math.hypot(x - 0.1, y + 0.2) == pytest.approx(expected, rel=1e-9)
    assert math.atan2(y + 0.2, x - 0.1) == pytest.approx(0.7, abs=1e-12)
    assert h == pytest.approx(0.7, abs=1e-12)


def angular_pull(cfg):
    return cfg.servo_max_torque_n_m / cfg.robot_moment_of_inertia_kg_m2 * physics_h(cfg)


def test_left_pivot_turns_at_45_deg_per_s_about_the_left_wheel():
    cfg = free_space()
    h0 = 0.3
    w = placed_world(cfg, [[0.0, 0.0, h0]])
    left_wheel = np.array([-0.0125 * math.sin(h0), 0.0125 * math.cos(h0)])
    for _ in range(64):  # 2 s
        w.step([LEFT])
    x, y, h = w.poses()[0]
    turned = servo_path(math.pi / 4, angular_pull(cfg), 640, physics_h(cfg))
    assert h - h0 == pytest.approx(turned, abs=1e-12)  # anticlockwise
    assert turned == pytest.approx(math.pi / 2, abs=0.01)
    # the linear servo follows the heading of each control step's start: the pivot wheel stays
    # put to within the chords' sagitta
    wheel_now = np.array([x - 0.0125 * math.sin(h), y + 0.0125 * math.cos(h)])
    assert np.linalg.norm(wheel_now - left_wheel) < 5e-4


def test_right_pivot_turns_clockwise():
    cfg = free_space()
    w = placed_world(cfg, [[0.0, 0.0, 0.0]])
    for _ in range(32):
        w.step([RIGHT])
    turned = servo_path(-math.pi / 4, angular_pull(cfg), 320, physics_h(cfg))
    assert w.poses()[0, 2] == pytest.approx(turned, abs=1e-12)
    assert turned == pytest.approx(-math.pi / 4, abs=0.01)


def test_bias_makes_straight_motion_trace_the_predicted_circle():
    cfg = free_space()
    bl, br = -0.002, 0.0035
    w = placed_world(cfg, [[0.0, 0.0, 0.0]], [[bl, br]])
    radius = W.turn_radius_from_bias(cfg, bl, br)
    vl, vr = 0.01 + bl, 0.01 + br
    assert radius == pytest.approx(0.5 * (vl + vr) * 0.025 / (vr - vl))
    centre = np.array([0.0, radius])  # turning left (vr > vl) from heading 0
    for _ in range(500):
        w.step([STRAIGHT])
        # a polygon of chords along each control step's starting heading: within 2% of it
        assert np.linalg.norm(w.poses()[0, :2] - centre) == pytest.approx(radius, rel=0.02)
    omega = (vr - vl) / 0.025
    turned = servo_path(omega, angular_pull(cfg), 5000, physics_h(cfg))
    h = w.poses()[0, 2]
    assert (math.cos(h), math.sin(h)) == pytest.approx((math.cos(turned), math.sin(turned)), abs=1e-9)


def test_bias_acts_when_any_wheel_is_on_and_stop_is_still():
    cfg = free_space()
    w = placed_world(cfg, [[0.0, 0.0, 0.0]], [[0.001, 0.002]])
    for _ in range(10):
        w.step([STOP])
    assert np.array_equal(w.poses()[0], [0.0, 0.0, 0.0])
    for _ in range(32):
        w.step([LEFT])
    # the stopped left wheel creeps at its bias: heading rate (u + br - bl) / L
    rate = (math.pi / 4 * 0.025 + 0.002 - 0.001) / 0.025
    assert w.poses()[0, 2] == pytest.approx(servo_path(rate, angular_pull(cfg), 320,
                                                        physics_h(cfg)), abs=1e-12)


def test_free_closed_form_equals_physics_steps():
    """A free robot whose servo targets are within one pull takes free_motion's closed form;
    one farther takes free_ramp's physics steps. Both are the same servo rule: for robots
    within a pull the two give the same pose, velocity and impulses to rounding."""
    cfg = free_space("argos", robots=20)
    rng = np.random.default_rng(5)
    n, nsub = 20, cfg.physics_substeps
    h = cfg.step_s / nsub
    m, inertia = cfg.robot_mass_kg, cfg.robot_moment_of_inertia_kg_m2
    fs = np.zeros((W.F_SIZE, W.ROW))
    ist = np.zeros((W.I_SIZE, W.ROW), np.int64)
    a = rng.uniform(-np.pi, np.pi, n)
    fs[W.F_X, :n], fs[W.F_Y, :n] = rng.normal(0, 0.1, (2, n))
    fs[W.F_C, :n], fs[W.F_S, :n] = np.cos(a), np.sin(a)
    fs[W.F_VX, :n], fs[W.F_VY, :n] = rng.normal(0, 0.007, (2, n))
    fs[W.F_W, :n] = rng.normal(0, 0.5, n)
    pull, turn = cfg.servo_max_force_n / m * h, cfg.servo_max_torque_n_m / inertia * h
    fs[W.F_TVX, :n] = fs[W.F_VX, :n] + rng.uniform(-0.6, 0.6, n) * pull
    fs[W.F_TVY, :n] = fs[W.F_VY, :n] + rng.uniform(-0.6, 0.6, n) * pull
    fs[W.F_TW, :n] = fs[W.F_W, :n] + rng.uniform(-0.9, 0.9, n) * turn
    closed, stepped = fs.copy(), fs.copy()
    W.free_motion(closed.reshape(-1), ist.reshape(-1), n, h, nsub, pull, turn, m, inertia,
                  cfg.body_offset_m)
    assert (ist[W.I_CLUSTER, :n] == 0).all()  # every one took the closed form
    ist[W.I_CLUSTER, :n] = 8
    W.free_ramp(stepped, ist, n, h, nsub, m, inertia, cfg.servo_max_force_n * h,
                cfg.servo_max_torque_n_m * h, cfg.body_offset_m)
    for field in (W.F_X, W.F_Y, W.F_C, W.F_S, W.F_BX, W.F_BY, W.F_VX, W.F_VY, W.F_W):
        assert np.allclose(closed[field, :n], stepped[field, :n], rtol=0, atol=1e-15), field
    for field in (W.F_JX, W.F_JY):
        assert np.allclose(closed[field, :n], stepped[field, :n], rtol=0, atol=1e-18), field
    assert np.allclose(closed[W.F_JW, :n], stepped[W.F_JW, :n], rtol=0, atol=1e-15)


def test_bias_distribution_per_robot():
    cfg = load_profile("paper")
    b = np.concatenate([W.TrialWorld(cfg, 3, 0, t).fs[[W.F_BIAS_L, W.F_BIAS_R], :cfg.robots].T
                        for t in range(100)])
    assert b.mean() == pytest.approx(0.00015, abs=0.0002)
    assert b.std() == pytest.approx(0.0027, rel=0.08)
    assert (b[:, 1] - b[:, 0]).std() == pytest.approx(0.0038, rel=0.1)


@pytest.mark.parametrize("profile", ["paper", "argos"])
def test_long_random_runs_stay_inside_without_overlap(profile):
    cfg = load_profile(profile, trial_length_s=400.0)
    spec = LMCRWSpec(0.3, 1.4)
    worst_overlap, worst_wall, worst_target = 0.0, -1.0, -1.0
    for trial in range(2):
        w = W.TrialWorld(cfg, 11, 0, trial)
        ctrls = [RobotController(spec, cfg, 11, 0, trial, r) for r in range(cfg.robots)]
        prev = w.body_centres()
        while not w.done:
            w.step([c.mode_at(w.step_index) for c in ctrls])
            b = w.body_centres()
            assert np.abs(b - prev).max() < 0.005  # no jumps, so no tunnelling
            prev = b
            d = np.linalg.norm(b[:, None] - b[None], axis=-1) + 10 * np.eye(cfg.robots)
            worst_overlap = max(worst_overlap, 2 * cfg.body_radius_m - d.min())
            worst_wall = max(worst_wall, W.wall_overreach(cfg, b).max())
            if cfg.target_is_obstacle:
                gap = np.linalg.norm(b - w.target, axis=1).min()
                worst_target = max(worst_target, cfg.body_radius_m + cfg.target_obstacle_radius_m - gap)
    # overlaps are never pushed out (ARGoS's collision slop): what one physics step makes
    # persists, well under 0.5 mm (ARGoS: under 1 mm)
    assert worst_wall <= 5e-4
    assert worst_overlap < 5e-4
    assert worst_target <= 5e-4


def test_start_positions_are_inside_and_apart():
    for profile in ("paper", "argos"):
        cfg = load_profile(profile)
        for trial in range(20):
            w = W.TrialWorld(cfg, 5, 0, trial)
            b = w.body_centres()
            assert np.linalg.norm(b, axis=1).max() <= cfg.arena_radius_m - cfg.body_radius_m
            d = np.linalg.norm(b[:, None] - b[None], axis=-1) + np.eye(cfg.robots)
            assert d.min() >= 2 * cfg.body_radius_m
            assert np.linalg.norm(w.target) <= cfg.arena_radius_m - cfg.target_wall_margin_m


def test_target_placement_rules():
    paper = load_profile("paper")
    r = np.array([np.linalg.norm(W.TrialWorld(paper, 1, 0, t).target) for t in range(400)])
    # area-uniform: P(r <= R/2) = 1/4
    assert np.mean(r <= paper.arena_radius_m / 2) == pytest.approx(0.25, abs=0.07)
    argos = load_profile("argos")
    r = np.array([np.linalg.norm(W.TrialWorld(argos, 1, 0, t).target) for t in range(400)])
    # radius-uniform: P(r <= (R - 0.025)/2) = 1/2
    assert np.mean(r <= (argos.arena_radius_m - 0.025) / 2) == pytest.approx(0.5, abs=0.08)


def test_paper_detection_radius():
    cfg = free_space(robots=2)
    w = placed_world(cfg, [[0.0299, 0.0, 0.0], [0.0, 0.0302, 1.0]], target=(0.0, 0.0))
    w.step([STOP, STOP])
    assert w.first_passage_steps.tolist() == [1, -1]


def test_argos_beacon_range_and_timing():
    cfg = free_space("argos", robots=3, detection_noise_sd_m=0.0, wheel_speed_factor_sd=0.0,
                     target_is_obstacle=False)
    w = placed_world(cfg, [[0.09, 0.0, 0.0], [0.0, 0.3, 0.0], [-0.5, 0.0, 0.0]], target=(0.0, 0.0))
    for _ in range(25):
        w.step([STOP, STOP, STOP])
    # the target transmits at the first step whose kilo-tick passes 32 (floor(3.1 n) > 32: n = 11)
    assert w.first_passage_steps.tolist() == [11, -1, -1]


def test_a_robot_that_has_found_the_target_still_takes_its_beacon_draws():
    """The beacon's noise comes from the world stream robot after robot; a robot that has found
    the target skips the arithmetic but not its draws, so the others hear what they would."""
    cfg = load_profile("argos", detection_noise_sd_m=0.05)
    runs = []
    for pre_found in (False, True):
        w = W.TrialWorld(cfg, 4, 0, 2)
        w.ist[W.I_FOUND] = -1
        if pre_found:
            w.ist[W.I_FOUND, 0] = 0
        for _ in range(3000):
            w.step([STRAIGHT] * cfg.robots)
        runs.append(w.first_passage_steps)
    assert (runs[0][1:] >= 0).sum() >= 3  # others found the target on the way
    assert np.array_equal(runs[0][1:], runs[1][1:])
    assert runs[1][0] == 0


def test_beacon_hearing_equals_the_rule_drawn_robot_by_robot():
    """Stopped robots from 0.05 to 0.75 m off the target, noise sd 0.1 m (a robot beyond
    0.1 + 8.66 * 0.1 = 0.966 m would skip the arithmetic, not its draws): who hears, and when,
    equals the MODEL.md rule read draw by draw from the world stream in Python."""
    from kilobot_controllers.rng import NORMAL_MAX, TWO_POW_M53, normal

    # no value of normal() is out of NORMAL_MAX: its largest is at uniform_open's least value
    assert math.sqrt(-2.0 * math.log(0.5 * TWO_POW_M53)) <= NORMAL_MAX
    sd = 0.1
    cfg = free_space("argos", robots=8, detection_noise_sd_m=sd, wheel_speed_factor_sd=0.0,
                     target_is_obstacle=False)
    dist = np.linspace(0.05, 0.75, 8)
    angle = np.linspace(0.0, 2 * math.pi, 8, endpoint=False)
    w = placed_world(cfg, np.c_[dist * np.cos(angle), dist * np.sin(angle), angle],
                     target=(0.0, 0.0))
    stream = w.rng.copy()
    expected = np.full(8, -1)
    last_kt = 0
    for step in range(1, 3001):
        w.step([STOP] * 8)
        kt = (step * 31) // 10
        if kt > last_kt + 32:
            last_kt = kt
            for i in range(8):
                z = normal(stream, 0)  # every robot takes its draws, found or not
                if expected[i] < 0 and dist[i] + sd * z <= 0.1:
                    expected[i] = step
    assert np.array_equal(w.first_passage_steps, expected)
    assert (expected[dist <= 0.35] > 0).all() and (expected[dist > 0.6] < 0).all()
    assert int(w.rng[0]) == int(stream[0])


def test_argos_target_blocks_robots():
    cfg = free_space("argos", robots=1)
    w = placed_world(cfg, [[-0.2, 0.0, 0.0]], target=(0.0, 0.0))
    for _ in range(400):  # 40 s straight at the target
        w.step([STRAIGHT])
    centre = w.body_centres()[0]
    assert np.linalg.norm(centre) >= cfg.body_radius_m + cfg.target_obstacle_radius_m - 5e-4
    assert w.first_passage_steps[0] > 0


# ---- contacts with friction (MODEL.md "Collisions", measured in ARGoS) ---------------------------
def push_world(profile, offset, gap=0.01, **over):
    """A pusher driving +x toward a stopped robot `gap` ahead of touching it, `offset` to the
    side (the contact probes' setup)."""
    cfg = free_space(profile, robots=2, wheel_speed_factor_sd=0.0, **over)
    off, diam = cfg.body_offset_m, 2 * cfg.body_radius_m
    ahead = math.sqrt(diam * diam - offset * offset)
    return cfg, placed_world(cfg, [[-off - gap, 0.0, 0.0], [ahead - off, offset, 0.0]])


@pytest.mark.parametrize("profile", ["paper", "argos"])
@pytest.mark.parametrize("offset", [0.0, 0.005, 0.01])
def test_a_push_carries_the_stopped_robot_at_half_speed(profile, offset):
    """ARGoS: the pair moves together at half speed, 9.97-9.99 cm in 20 s, with no lateral
    deflection. The servos cancel (each saturated at 1 mN, one forward, one braking), so the
    pair coasts at the speed the impact gave it: momentum shared, half the pusher's."""
    cfg, w = push_world(profile, offset)
    steps_per_s = round(1 / cfg.step_s)
    for _ in range(2 * steps_per_s):  # contact after about 1 s
        w.step([STRAIGHT, STOP])
    start = w.body_centres()
    for second in range(1, 21):
        for _ in range(steps_per_s):
            w.step([STRAIGHT, STOP])
        moved = w.body_centres() - start
        assert moved[:, 0] == pytest.approx([0.005 * second] * 2, abs=5e-4)
    assert moved[1, 0] == pytest.approx(0.10, abs=0.01)
    assert abs(moved[1, 1]) < 0.005  # no lateral deflection
    # no rotation on contact: the angular servo (1 mN m) takes back every contact torque
    assert np.abs(w.poses()[:, 2]).max() < 1e-15
    d = np.linalg.norm(w.body_centres()[0] - w.body_centres()[1])
    assert d >= 2 * cfg.body_radius_m - 5e-4


def test_without_robot_friction_an_off_centre_pusher_slides_past():
    """The mechanism: without friction the contact cannot hold the slip, and the pusher glances
    off (ARGoS-measured defect of a frictionless model: 1.5 cm forward, 1.2 cm sideways)."""
    cfg, w = push_world("argos", 0.01, robot_friction_coefficient=0.0)
    start = w.body_centres()
    for _ in range(220):
        w.step([STRAIGHT, STOP])
    moved = w.body_centres()[1] - start[1]
    assert moved[0] < 0.03 and moved[1] > 0.005


def wall_slide(profile, angle_deg, seconds=10.0, **over):
    """Tangential speed along the wall, as a fraction of v cos(angle), and the robot's heading
    change, for a robot without bias driving at `angle_deg` to the wall from 3 mm away (the
    window starts at contact)."""
    cfg = free_space(profile, wheel_speed_factor_sd=0.0, **over)
    wall = cfg.arena_radius_m - cfg.body_radius_m
    heading = math.pi / 2 - math.radians(angle_deg)  # the wall tangent at (wall, 0) is +y
    off = cfg.body_offset_m
    back = 0.003 / max(math.cos(heading), 1e-9)
    w = placed_world(cfg, [[wall - back * math.cos(heading) - off * math.cos(heading),
                            -back * math.sin(heading) - off * math.sin(heading), heading]])
    while np.linalg.norm(w.body_centres()[0]) < wall - 1e-9:
        w.step([STRAIGHT])
    b0 = w.body_centres()[0]
    for _ in range(round(seconds / cfg.step_s)):
        w.step([STRAIGHT])
    b = w.body_centres()[0]
    along = (math.atan2(b[1], b[0]) - math.atan2(b0[1], b0[0])) * wall
    assert np.linalg.norm(b) <= wall + 5e-4
    expected = cfg.straight_speed_m_per_s * math.cos(math.radians(angle_deg)) * seconds
    return along / expected if angle_deg < 90 else along, w.poses()[0, 2] - heading


@pytest.mark.parametrize("profile", ["paper", "argos"])
@pytest.mark.parametrize("angle, argos_fraction", [(35, 0.83), (45, 0.74), (65, 0.45)])
def test_wall_sliding_follows_the_argos_table(profile, angle, argos_fraction):
    fraction, turned = wall_slide(profile, angle)
    assert fraction == pytest.approx(argos_fraction, abs=0.03)
    assert turned == pytest.approx(0.0, abs=1e-12)  # no rotation on contact with the wall


def test_head_on_to_the_wall_the_robot_stays_pressed():
    along, turned = wall_slide("argos", 90)
    assert abs(along) < 1e-9 and turned == pytest.approx(0.0, abs=1e-12)
    # beyond tan(angle) = 1 / mu the robot sticks: friction holds all the servo can give
    assert abs(wall_slide("argos", 80)[0]) < 0.02


def test_frictionless_wall_keeps_the_whole_tangential_motion():
    fraction, _ = wall_slide("argos", 65, wall_friction_coefficient=0.0)
    assert fraction == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize("profile", ["paper", "argos"])
def test_target_wall_margin_holds_in_both_placements(profile):
    cfg = load_profile(profile, target_wall_margin_m=0.4)
    r = np.array([np.linalg.norm(W.TrialWorld(cfg, 2, 0, t).target) for t in range(200)])
    assert r.max() <= cfg.arena_radius_m - 0.4


def test_quantile_table_is_the_normal_quantiles_with_unit_variance():
    """The jitter's table: the N(0, 1) quantiles at (k + 1/2) / 4096 (scipy's), rescaled by a
    factor within 0.1% of 1 to mean 0 and variance 1 exactly, symmetric, increasing."""
    from scipy import stats

    from kilobot_controllers.rng import QUANTILE_MAX, QUANTILES

    assert QUANTILES.shape == (4096,)
    q = stats.norm.ppf((np.arange(4096) + 0.5) / 4096)
    scale = QUANTILES[-1] / q[-1]
    assert abs(scale - 1) < 1e-3
    assert np.allclose(QUANTILES, scale * q, rtol=1e-12, atol=1e-14)
    assert np.all(np.diff(QUANTILES) > 0)
    assert np.allclose(QUANTILES, -QUANTILES[::-1], atol=1e-15)
    assert abs(QUANTILES.mean()) < 1e-15 and abs(np.mean(QUANTILES ** 2) - 1) < 1e-14
    assert QUANTILE_MAX == QUANTILES[-1] == pytest.approx(3.6689, abs=1e-4)


@pytest.mark.parametrize("n", [500, 7])
def test_normal_pairs_are_standard_normal_and_independent(n):
    """The wheel-speed jitter's normals, also with a partly used last draw (2 * 7 = 14 values):
    every table entry equally likely (chi-square over 64 groups of 64), a Kolmogorov-Smirnov
    test against N(0, 1) (the grid is 1/8192 from it in probability, far below the test's
    resolution), and no correlation within a pair or between successive rows."""
    from scipy import stats

    from kilobot_controllers.rng import QUANTILES, new_stream, normal_pairs

    st = new_stream(11, 0, 0, -1, 0)
    rows = []
    for _ in range(200000 // n):
        out = np.empty(2 * n)
        normal_pairs(st, 0, out)
        rows.append(out.reshape(2, n).T.copy())
    z = np.concatenate(rows)
    flat = z.ravel()
    index = np.searchsorted(QUANTILES, flat)
    assert np.array_equal(QUANTILES[index], flat)  # every value is a table entry
    counts = np.bincount(index // 64, minlength=64)
    assert stats.chisquare(counts).pvalue > 1e-3
    assert stats.kstest(flat, "norm").pvalue > 1e-3
    assert abs(flat.mean()) < 4 / np.sqrt(flat.size) and abs(flat.std() - 1) < 0.006
    assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 0.01
    assert abs(np.corrcoef(z[:-1, 0], z[1:, 0])[0, 1]) < 0.01


@pytest.mark.parametrize("n", [20, 7, 1])
def test_normal_pairs_equal_a_value_by_value_reading(n):
    """normal_pairs gives, and leaves the stream where, a plain value-by-value reading of its
    rule does: value k of out (row 0, then row 1) is table entry number (word >> 12 (k % 5)) &
    4095 of the stream's (k // 5 + 1)-th word, and the stream moves on by the words used."""
    from kilobot_controllers.rng import GOLDEN, QUANTILES, mix64, new_stream, normal_pairs

    st = new_stream(5, 0, 0, -1, 0)
    mask = (1 << 64) - 1
    words = (2 * n + 4) // 5
    for _ in range(50):
        z0 = int(st[0])
        expected = np.empty(2 * n)
        for k in range(2 * n):
            w = int(mix64(np.uint64((z0 + (k // 5 + 1) * int(GOLDEN)) & mask)))
            expected[k] = QUANTILES[(w >> (12 * (k % 5))) & 4095]
        out = np.empty(2 * n)
        normal_pairs(st, 0, out)
        assert np.array_equal(out, expected)
        assert int(st[0]) == (z0 + words * int(GOLDEN)) & mask


def test_a_world_of_max_robots_fills_its_rows_and_a_wrong_row_length_is_refused():
    """Per-robot state lives in rows of ROW = MAX_ROBOTS entries: a world of that many robots
    uses every entry (motion, contacts and detection see them all), and advance refuses
    arrays with rows of another length instead of reading past them."""
    from kilobot_sim.config import MAX_ROBOTS

    cfg = load_profile("paper", robots=MAX_ROBOTS, arena_radius_m=1.5)
    w = W.TrialWorld(cfg, 1, 0, 0)
    start = w.poses()
    for _ in range(64):
        w.step([STRAIGHT] * MAX_ROBOTS)
    moved = np.hypot(*(w.poses() - start)[:, :2].T)
    # 2 s straight is 2 cm free; every robot moved, the last one included (a body held by
    # others still gets pushed some way)
    assert moved.shape == (MAX_ROBOTS,) and (moved > 0.0).all() and np.median(moved) > 0.015
    c = w.body_centres()
    d = np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1))
    # residual overlap of jammed clusters, as in the long random runs
    assert d[np.triu_indices(MAX_ROBOTS, 1)].min() >= 2 * cfg.body_radius_m - 5e-4
    with pytest.raises(ValueError, match="ROW"):
        W.advance(w.wp, w.wi, w.rng, w.target, w.fs[:, :MAX_ROBOTS - 1].copy(), w.ist,
                  w.pairs, w.arb, w.tc, 1, True, w._no_controller)


@pytest.mark.parametrize("extra_mm", [29.0, 30.0, 30.3, 30.6, 31.0, 32.0])
def test_robots_closing_from_beyond_the_verlet_skin_never_pass_into_each_other(extra_mm):
    """Two robots driving at each other from just beyond a diameter plus the Verlet skin: the
    pair list must take them in before they can touch. (Rebuilt only once a body had moved
    half the skin, it let them overlap by up to 1.1 mm, which is never pushed out.)"""
    cfg = free_space("argos", robots=2, wheel_speed_factor_sd=0.0)
    diam, off = 2 * cfg.body_radius_m, cfg.body_offset_m
    d = diam + extra_mm / 1000
    w = placed_world(cfg, [[-d / 2 - off, 0.0, 0.0], [d / 2 + off, 0.0, math.pi]])
    closest = np.inf
    for _ in range(40):
        w.step([STRAIGHT, STRAIGHT])
        b = w.body_centres()
        closest = min(closest, np.linalg.norm(b[1] - b[0]))
    assert closest < diam + 1e-3  # they met
    assert closest > diam - 2.5e-4  # the overlap of one physics step, no more
