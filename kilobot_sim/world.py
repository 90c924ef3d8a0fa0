"""The Kilobot world for one trial: placement, differential drive, collisions, target detection.

All arrays of one trial have the robot axis first. A robot's pose is its reference point (the
midpoint of the wheel axle) `x, y` and its heading as a unit vector `c, s`; the body is a disk of
radius body_radius_m whose centre sits body_offset_m ahead of the reference point.

The scalar parameters travel in two vectors, `wp` (float64) and `wi` (int64), built by
`pack_world` from a WorldConfig, so the numba kernels take plain arrays.
"""
import math

import numpy as np

from kilobot_controllers.kernels import (
    CS_DUE,
    LEFT,
    RIGHT,
    STOP,
    STRAIGHT,
    controller_tick,
)
from kilobot_sim import kernel
from kilobot_sim.config import MAX_ROBOTS, WorldConfig
from kilobot_controllers.rng import NORMAL_MAX, normal, normal_pairs, skip_normal, uniform

(WP_DT, WP_ARENA_R, WP_BODY_R, WP_BODY_OFF, WP_WHEEL_BASE, WP_V, WP_TURN_V, WP_BIAS_MEAN,
 WP_BIAS_SD, WP_FACTOR_SD, WP_OBST_R, WP_TARGET_MARGIN, WP_DET_RANGE, WP_DET_NOISE,
 WP_SPACING_MIN, WP_SPACING_MAX, WP_WALL_MU, WP_ROBOT_MU, WP_RING_MU, WP_MASS, WP_MOMENT,
 WP_FMAX, WP_TMAX, WP_WALL_SEGMENTS, WP_SIZE) = range(25)
(WI_ROBOTS, WI_STEPS, WI_KT_NUM, WI_KT_DEN, WI_TARGET_OBST, WI_TARGET_PLACE, WI_DETECT,
 WI_BEACON_PERIOD, WI_START_PLACE, WI_COLL_ITERS, WI_SUBSTEPS, WI_EARLY_END, WI_SIZE) = range(13)


MAX_PLACEMENT_TRIES = 100_000


def pack_world(cfg: WorldConfig):
    wp = np.zeros(WP_SIZE)
    wp[WP_DT] = cfg.step_s
    wp[WP_ARENA_R] = cfg.arena_radius_m
    wp[WP_BODY_R] = cfg.body_radius_m
    wp[WP_BODY_OFF] = cfg.body_offset_m
    wp[WP_WHEEL_BASE] = cfg.wheel_base_m
    wp[WP_V] = cfg.straight_speed_m_per_s
    wp[WP_TURN_V] = cfg.turn_rate_rad_per_s * cfg.wheel_base_m
    wp[WP_BIAS_MEAN] = cfg.wheel_bias_mean_m_per_s
    wp[WP_BIAS_SD] = cfg.wheel_bias_sd_m_per_s
    wp[WP_FACTOR_SD] = cfg.wheel_speed_factor_sd
    wp[WP_OBST_R] = cfg.target_obstacle_radius_m or 0
    wp[WP_TARGET_MARGIN] = cfg.target_wall_margin_m
    wp[WP_DET_RANGE] = cfg.detection_range_m
    wp[WP_DET_NOISE] = cfg.detection_noise_sd_m or 0
    wp[WP_SPACING_MIN] = cfg.start_spacing_min_m or 0
    wp[WP_SPACING_MAX] = cfg.start_spacing_max_m or 0
    wp[WP_WALL_MU] = cfg.wall_friction_coefficient
    wp[WP_ROBOT_MU] = cfg.robot_friction_coefficient
    wp[WP_RING_MU] = cfg.target_friction_coefficient or 0
    wp[WP_MASS] = cfg.robot_mass_kg
    wp[WP_MOMENT] = cfg.robot_moment_of_inertia_kg_m2
    wp[WP_FMAX] = cfg.servo_max_force_n
    wp[WP_TMAX] = cfg.servo_max_torque_n_m
    wp[WP_WALL_SEGMENTS] = cfg.wall_segments
    wi = np.zeros(WI_SIZE, np.int64)
    wi[WI_ROBOTS] = cfg.robots
    wi[WI_STEPS] = cfg.n_steps
    f = cfg.kilo_ticks_per_step
    wi[WI_KT_NUM], wi[WI_KT_DEN] = f.numerator, f.denominator
    wi[WI_TARGET_OBST] = cfg.target_is_obstacle
    wi[WI_TARGET_PLACE] = cfg.target_placement == "radius_uniform"
    wi[WI_DETECT] = cfg.detection == "beacon"
    wi[WI_BEACON_PERIOD] = cfg.beacon_period_kilo_ticks or 0
    wi[WI_START_PLACE] = cfg.start_placement == "argos_spacing"
    wi[WI_COLL_ITERS] = cfg.collision_iterations
    wi[WI_SUBSTEPS] = cfg.physics_substeps
    wi[WI_EARLY_END] = 0  # the batch engine sets it per run (TrialWorld always runs to the end)
    return wp, wi


@kernel()
def kilo_ticks(step, num, den):
    """Kilo-tick counter after `step` steps of num/den kilo-ticks each (fraction carried)."""
    return (step * num) // den


# ---- placement ----------------------------------------------------------------------------------
@kernel()
def _fits(wp, wi, i, bx, by, x, y, c, s, target):
    """Body centre (bx, by) inside the wall and clear of robots 0..i-1 (and an obstacle target)."""
    rb = wp[WP_BODY_R]
    wall = wp[WP_ARENA_R] - rb
    if bx * bx + by * by > wall * wall:
        return False
    if wi[WI_TARGET_OBST]:
        dx, dy = bx - target[0], by - target[1]
        if dx * dx + dy * dy < (rb + wp[WP_OBST_R]) ** 2:
            return False
    off = wp[WP_BODY_OFF]
    for j in range(i):
        dx = bx - (x[j] + off * c[j])
        dy = by - (y[j] + off * s[j])
        if dx * dx + dy * dy < 4.0 * rb * rb:
            return False
    return True


@kernel()
def place_trial(wp, wi, rng, x, y, c, s, target):
    """Draw the target, then every robot's start pose, from the trial's world stream."""
    arena = wp[WP_ARENA_R]
    # the target's centre at least target_wall_margin_m inside the wall, in both placements
    if wi[WI_TARGET_PLACE] == 0:
        rt = (arena - wp[WP_TARGET_MARGIN]) * np.sqrt(uniform(rng, 0))
    else:
        rt = (arena - wp[WP_TARGET_MARGIN]) * uniform(rng, 0)
    at = np.pi * (2.0 * uniform(rng, 0) - 1.0)
    target[0], target[1] = rt * np.cos(at), rt * np.sin(at)
    off = wp[WP_BODY_OFF]
    rb = wp[WP_BODY_R]
    n = x.shape[0]
    for i in range(n):
        tries = 0
        while True:
            tries += 1
            heading = np.pi * (2.0 * uniform(rng, 0) - 1.0)
            ch, sh = np.cos(heading), np.sin(heading)
            if wi[WI_START_PLACE] == 0:
                # body centre uniform over the disk where the body fits
                rr = (arena - rb) * np.sqrt(uniform(rng, 0))
                ar = np.pi * (2.0 * uniform(rng, 0) - 1.0)
                bx, by = rr * np.cos(ar), rr * np.sin(ar)
                px, py = bx - off * ch, by - off * sh
                ok = _fits(wp, wi, i, bx, by, x, y, c, s, target)
            else:
                # reference point at radius U(0, R); nearest robot or target beyond U(min, max)
                rr = arena * uniform(rng, 0)
                ar = np.pi * (2.0 * uniform(rng, 0) - 1.0)
                px, py = rr * np.cos(ar), rr * np.sin(ar)
                bx, by = px + off * ch, py + off * sh
                spacing = wp[WP_SPACING_MIN] + (wp[WP_SPACING_MAX] - wp[WP_SPACING_MIN]) * uniform(rng, 0)
                ok = _fits(wp, wi, i, bx, by, x, y, c, s, target)
                if ok and tries <= MAX_PLACEMENT_TRIES:
                    nearest = (px - target[0]) ** 2 + (py - target[1]) ** 2
                    for j in range(i):
                        d2 = (px - x[j]) ** 2 + (py - y[j]) ** 2
                        nearest = min(nearest, d2)
                    ok = nearest >= spacing * spacing
            if ok:
                x[i], y[i], c[i], s[i] = px, py, ch, sh
                break


@kernel()
def draw_biases(wp, rng, bias):
    """Per-wheel speed bias (left, right) of each robot for this trial."""
    for i in range(bias.shape[0]):
        bias[i, 0] = wp[WP_BIAS_MEAN] + wp[WP_BIAS_SD] * normal(rng, 0)
        bias[i, 1] = wp[WP_BIAS_MEAN] + wp[WP_BIAS_SD] * normal(rng, 0)


# ---- motion -------------------------------------------------------------------------------------
@kernel()
def wheel_speeds(mode, bl, br, v, turn_v):
    """Commanded wheel speeds plus the bias, which acts whenever any wheel is on."""
    if mode == STRAIGHT:
        return v + bl, v + br
    if mode == LEFT:  # anticlockwise: the right wheel drives, the left one is off
        return bl, turn_v + br
    if mode == RIGHT:
        return turn_v + bl, br
    return 0.0, 0.0


# ---- the trial state and its step ---------------------------------------------------------------
# A trial's state lives in a few arrays so the step loop runs inside one kernel call (numba
# reference-counts every array argument of a call; few arrays and few calls keep that off the
# hot path). Per-robot arrays are laid out field-major in rows of ROW entries, robot r at entry r
# (entries from the robot count on are unused). The rows' fixed length lets the loops over
# robots index one flat array at constant distances, which the compiler vectorises with no
# run-time overlap checks:
#   fs[F_*, r]  float64 per robot: pose (reference point = centre of gravity, heading as a unit
#               vector), body centre, velocity, the servos' accumulated impulses and targets,
#               wheel bias, Verlet anchor, the wall's and the target ring's contact impulses
#   ist[I_*, r] int64 per robot: motor mode, last mode, first passage step, contact-cluster
#               marks of the current step, last physics step in contact with the wall (two
#               slots: a robot in a corner touches two faces) and which face, and with the ring
#   arb[A_*, q] float64 per candidate pair q (aligned with `pairs`): accumulated normal and
#               tangent impulse of its contact, last physics step in contact
#   tc[T_*]     int64 per trial: steps done, candidate-pair count, last beacon kilo-tick, robots
#               found, physics steps done
(F_X, F_Y, F_C, F_S, F_BX, F_BY, F_VX, F_VY, F_W, F_JX, F_JY, F_JW, F_TVX, F_TVY, F_TW,
 F_BIAS_L, F_BIAS_R, F_ANCHOR_X, F_ANCHOR_Y, F_WALL_JN, F_WALL_JT, F_WALL2_JN, F_WALL2_JT,
 F_RING_JN, F_RING_JT, F_SIZE) = range(26)
(I_MODE, I_LAST_MODE, I_FOUND, I_CLUSTER, I_WALL_STAMP, I_WALL2_STAMP, I_WALL_FACE,
 I_WALL2_FACE, I_RING_STAMP, I_SIZE) = range(10)
A_JN, A_JT, A_STAMP, A_SIZE = range(4)
#: the length of a per-robot row of fs, ist and advance's own per-robot arrays
ROW = MAX_ROBOTS
T_STEP, T_NPAIRS, T_BEACON_KT, T_NFOUND, T_SUBSTEP, T_SIZE = range(6)
#: I_CLUSTER bits: near another robot, near the wall, near the target ring this step
NEAR_ROBOT, NEAR_WALL, NEAR_RING = 1, 2, 4
#: a contact absent for more physics steps than this starts afresh (Chipmunk's collision
#: persistence: an arbiter keeps its impulses 3 steps, and is warm-started only when it was in
#: contact the step before)
PERSISTENCE = 3
#: stamps of "never in contact" (gap > PERSISTENCE at any step)
NEVER = -(1 << 40)

#: Verlet skin: the candidate pair list holds every pair closer than a diameter plus this margin,
#: and is rebuilt as soon as any body may have moved half of it since the last build (by the
#: step's end). The skin sets only the speed, never the result: every pair that can touch
#: during a step is on the list, in the same (i, j) order, with its contact state.
SKIN_M = 0.03
#: margin on the bound of how far any body can travel in one control step; a pair or wall
#: farther than the bound cannot come into contact during the step (contacts only slow bodies
#: down: restitution 0, no position correction)
REACH_SAFETY = 1.5
#: the sequential impulses stop once an iteration changes no accumulated impulse by more than
#: this fraction of its cap (a servo's, for the contacts too): the last iteration changed no
#: velocity by more than 1e-6 m/s (1e-4 of the drive speed). Chipmunk always runs all of them;
#: the probes track pymunk within 0.38 mm with it (0.35 mm without)
CONVERGED = 1e-3


@kernel()
def init_trial(wp, wi, rng, target, fs, ist, arb, tc):
    """Place target and robots and draw the wheel biases from the trial's world stream."""
    n = wi[WI_ROBOTS]
    x, y, c, s = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    place_trial(wp, wi, rng, x, y, c, s, target)
    bias = np.empty((n, 2))
    draw_biases(wp, rng, bias)
    fs[:, :] = 0.0
    off = wp[WP_BODY_OFF]
    for i in range(n):
        fs[F_X, i], fs[F_Y, i], fs[F_C, i], fs[F_S, i] = x[i], y[i], c[i], s[i]
        fs[F_BX, i], fs[F_BY, i] = x[i] + off * c[i], y[i] + off * s[i]
        fs[F_BIAS_L, i], fs[F_BIAS_R, i] = bias[i, 0], bias[i, 1]
        ist[I_MODE, i] = STOP
        ist[I_LAST_MODE, i] = -1
        ist[I_FOUND, i] = -1
        ist[I_CLUSTER, i] = 0
        ist[I_WALL_STAMP, i] = NEVER
        ist[I_WALL2_STAMP, i] = NEVER
        ist[I_WALL_FACE, i] = -1
        ist[I_WALL2_FACE, i] = -1
        ist[I_RING_STAMP, i] = NEVER
    arb[:, :] = 0.0
    arb[A_STAMP, :] = NEVER
    tc[T_STEP] = 0
    tc[T_NPAIRS] = -1
    tc[T_BEACON_KT] = 0
    tc[T_NFOUND] = 0
    tc[T_SUBSTEP] = 0


@kernel()
def _half_angle_series(h2):
    """sin(h) / h and cos(h) from h2 = h^2 by their Taylor series, exact to rounding for
    |h| < 0.25 (the next term is below 1e-17)."""
    sinc = 1.0 - h2 * (1 / 6) * (1.0 - h2 * (1 / 20) * (1.0 - h2 * (1 / 42) * (
        1.0 - h2 * (1 / 72) * (1.0 - h2 * (1 / 110)))))
    ch = 1.0 - h2 * 0.5 * (1.0 - h2 * (1 / 12) * (1.0 - h2 * (1 / 30) * (
        1.0 - h2 * (1 / 56) * (1.0 - h2 * (1 / 90)))))
    return sinc, ch


@kernel()
def rotate(c, s, theta):
    """The unit vector (c, s) turned by theta, renormalised (rounding drift over 10^6 turns)."""
    if abs(theta) < 0.25:
        sinc, ct = _half_angle_series(theta * theta)
        st = theta * sinc
    else:
        ct, st = np.cos(theta), np.sin(theta)
    nc, ns = c * ct - s * st, s * ct + c * st
    norm = 1.5 - 0.5 * (nc * nc + ns * ns)
    return nc * norm, ns * norm


# ---- (2) the servos' targets --------------------------------------------------------------------
@kernel(borrows=True)
def servo_targets(f, w, jz, jitter, base, n):
    """Each robot's drive for this control step, as ARGoS sets its control body: a linear
    velocity of (v_l + v_r) / 2 along the heading at the step's start and an angular velocity of
    (v_r - v_l) / base, from wheel speeds w[i] (left), w[ROW + i] (right) times the step's factors
    1 + jitter * jz[i], jz[n + i]. f and w are flat views of fs and of advance's wheel speeds."""
    for i in range(n):
        vl = w[i] * (1.0 + jitter * jz[i])
        vr = w[ROW + i] * (1.0 + jitter * jz[n + i])
        lin = 0.5 * (vl + vr)
        f[F_TVX * ROW + i] = lin * f[F_C * ROW + i]
        f[F_TVY * ROW + i] = lin * f[F_S * ROW + i]
        f[F_TW * ROW + i] = (vr - vl) / base


# ---- (3a) who may touch what this step ----------------------------------------------------------
@kernel(borrows=True)
def _rebuild_pairs(fs, n, reach, pairs, arb, m_old, old, old_arb):
    """The Verlet list of pairs closer than `reach`, in (i, j) order, carrying over the contact
    state of pairs that stay on it (both lists are sorted, so one merge pass finds them); old,
    old_arb: room for the last list."""
    for i in range(n):
        fs[F_ANCHOR_X, i], fs[F_ANCHOR_Y, i] = fs[F_BX, i], fs[F_BY, i]
    m_old = max(m_old, 0)
    for q in range(m_old):
        old[q, 0], old[q, 1] = pairs[q, 0], pairs[q, 1]
        old_arb[A_JN, q], old_arb[A_JT, q] = arb[A_JN, q], arb[A_JT, q]
        old_arb[A_STAMP, q] = arb[A_STAMP, q]
    count = 0
    o = 0
    for i in range(n - 1):
        for j in range(i + 1, n):
            dx, dy = fs[F_BX, j] - fs[F_BX, i], fs[F_BY, j] - fs[F_BY, i]
            if dx * dx + dy * dy < reach * reach:
                pairs[count, 0], pairs[count, 1] = i, j
                while o < m_old and (old[o, 0] < i or (old[o, 0] == i and old[o, 1] < j)):
                    o += 1
                if o < m_old and old[o, 0] == i and old[o, 1] == j:
                    arb[A_JN, count], arb[A_JT, count] = old_arb[A_JN, o], old_arb[A_JT, o]
                    arb[A_STAMP, count] = old_arb[A_STAMP, o]
                else:
                    arb[A_JN, count], arb[A_JT, count], arb[A_STAMP, count] = 0.0, 0.0, NEVER
                count += 1
    return count


@kernel(borrows=True)
def mark_clusters(wp, wi, target, fs, ist, pairs, arb, tc, cand, old, old_arb):
    """Mark each robot that may touch another robot, the wall or the target ring during this
    control step (ist[I_CLUSTER] bits), and list the candidate pairs in `cand`; returns their
    count. A body moves at most REACH_SAFETY * step * the fastest speed any body has or is
    driven toward, so a pair or wall beyond twice (once) that cannot come into contact."""
    n = wi[WI_ROBOTS]
    rb, off = wp[WP_BODY_R], wp[WP_BODY_OFF]
    diam = 2.0 * rb
    vmax = 0.0
    for i in range(n):  # the body centres, from the poses (which a caller may have set)
        fs[F_BX, i] = fs[F_X, i] + off * fs[F_C, i]
        fs[F_BY, i] = fs[F_Y, i] + off * fs[F_S, i]
    for i in range(n):
        v2 = max(fs[F_VX, i] ** 2 + fs[F_VY, i] ** 2, fs[F_TVX, i] ** 2 + fs[F_TVY, i] ** 2)
        vmax = max(vmax, np.sqrt(v2) + off * max(abs(fs[F_W, i]), abs(fs[F_TW, i])))
    reach = REACH_SAFETY * wp[WP_DT] * vmax + 1e-9
    # the Verlet list: rebuilt when any body has moved half the skin, less what it may move in
    # this step, since it was built (an or of comparisons: it vectorises). A pair off the list
    # was then farther apart than a diameter plus the skin, so it is still farther than a
    # diameter at the step's end
    half_skin = max(0.5 * SKIN_M - reach, 0.0)
    half_skin2 = half_skin * half_skin
    stale = tc[T_NPAIRS] < 0
    if not stale:
        for i in range(n):
            dx = fs[F_BX, i] - fs[F_ANCHOR_X, i]
            dy = fs[F_BY, i] - fs[F_ANCHOR_Y, i]
            stale |= dx * dx + dy * dy > half_skin2
    if stale:
        tc[T_NPAIRS] = _rebuild_pairs(fs, n, diam + SKIN_M, pairs, arb, tc[T_NPAIRS], old,
                                      old_arb)
    wall = wp[WP_ARENA_R] - rb - reach
    wall2 = wall * wall
    obstacle = wi[WI_TARGET_OBST] != 0
    ring = rb + wp[WP_OBST_R] + reach
    ring2 = ring * ring
    tx, ty = target[0], target[1]
    for i in range(n):
        bx, by = fs[F_BX, i], fs[F_BY, i]
        ox, oy = bx - tx, by - ty
        near_wall = bx * bx + by * by > wall2
        near_ring = obstacle & (ox * ox + oy * oy < ring2)
        ist[I_CLUSTER, i] = NEAR_WALL * near_wall + NEAR_RING * near_ring
    near = diam + 2.0 * reach
    near2 = near * near
    count = 0
    for q in range(tc[T_NPAIRS]):
        i, j = pairs[q, 0], pairs[q, 1]
        dx, dy = fs[F_BX, j] - fs[F_BX, i], fs[F_BY, j] - fs[F_BY, i]
        if dx * dx + dy * dy < near2:
            cand[count] = q
            count += 1
            ist[I_CLUSTER, i] |= NEAR_ROBOT
            ist[I_CLUSTER, j] |= NEAR_ROBOT
    return count


# ---- (3b) robots in no contact: the servos' closed form -----------------------------------------
@kernel(borrows=True)
def free_motion(f, g, n, h, nsub, dv_max, dw_max, mass, moment, off):
    """A control step of the robots outside every contact cluster (I_CLUSTER == 0), in closed
    form. Each physics step first moves a body with the velocity the last one left it (semi-
    implicit Euler, as Chipmunk integrates), then the servos pull its velocity toward their
    targets by at most dv_max (linear, a vector) and dw_max (angular). A robot whose targets are
    within one pull of its velocity therefore moves one physics step with its old velocity and
    nsub - 1 with the targets, and its servos then hold no impulse (they had nothing left to do
    in the last physics step). Selects on flat views, vectorised across robots; a free robot
    farther from its targets (starting, stopping) is marked 8 and stepped by free_ramp."""
    k = nsub - 1.0
    for i in range(n):
        free = g[I_CLUSTER * ROW + i] == 0
        vx, vy, w = f[F_VX * ROW + i], f[F_VY * ROW + i], f[F_W * ROW + i]
        tvx, tvy, tw = f[F_TVX * ROW + i], f[F_TVY * ROW + i], f[F_TW * ROW + i]
        dvx, dvy, dw = tvx - vx, tvy - vy, tw - w
        theta = h * w + k * h * tw
        quick = ((dvx * dvx + dvy * dvy <= dv_max * dv_max) & (abs(dw) <= dw_max)
                 & (abs(theta) < 0.25))
        ok = free & quick
        x = f[F_X * ROW + i] + h * vx + k * h * tvx
        y = f[F_Y * ROW + i] + h * vy + k * h * tvy
        sinc, ct = _half_angle_series(theta * theta)
        st = theta * sinc
        ci, si = f[F_C * ROW + i], f[F_S * ROW + i]
        nc, ns = ci * ct - si * st, si * ct + ci * st
        norm = 1.5 - 0.5 * (nc * nc + ns * ns)
        nc, ns = nc * norm, ns * norm
        last = nsub == 1
        jx = mass * dvx if last else 0.0
        jy = mass * dvy if last else 0.0
        jw = moment * dw if last else 0.0
        f[F_X * ROW + i] = x if ok else f[F_X * ROW + i]
        f[F_Y * ROW + i] = y if ok else f[F_Y * ROW + i]
        f[F_C * ROW + i] = nc if ok else ci
        f[F_S * ROW + i] = ns if ok else si
        f[F_VX * ROW + i] = tvx if ok else vx
        f[F_VY * ROW + i] = tvy if ok else vy
        f[F_W * ROW + i] = tw if ok else w
        f[F_JX * ROW + i] = jx if ok else f[F_JX * ROW + i]
        f[F_JY * ROW + i] = jy if ok else f[F_JY * ROW + i]
        f[F_JW * ROW + i] = jw if ok else f[F_JW * ROW + i]
        f[F_BX * ROW + i] = f[F_X * ROW + i] + off * f[F_C * ROW + i]
        f[F_BY * ROW + i] = f[F_Y * ROW + i] + off * f[F_S * ROW + i]
        g[I_CLUSTER * ROW + i] = 8 if free & (not quick) else g[I_CLUSTER * ROW + i]


@kernel(borrows=True)
def free_ramp(fs, ist, n, h, nsub, mass, moment, f_max, t_max, off):
    """The free robots free_motion left (marked 8), physics step by physics step: the same
    servo rule, with the pull clamped to f_max (a vector) and t_max. Warm starting cancels in
    a body with no contact (it applies the last accumulated impulse, which the first pass takes
    back), so each physics step's impulse is the clamped pull from the velocity it starts
    with."""
    for i in range(n):
        if ist[I_CLUSTER, i] != 8:
            continue
        ist[I_CLUSTER, i] = 0
        for _ in range(nsub):
            fs[F_X, i] += h * fs[F_VX, i]
            fs[F_Y, i] += h * fs[F_VY, i]
            fs[F_C, i], fs[F_S, i] = rotate(fs[F_C, i], fs[F_S, i], h * fs[F_W, i])
            jx = mass * (fs[F_TVX, i] - fs[F_VX, i])
            jy = mass * (fs[F_TVY, i] - fs[F_VY, i])
            l2 = jx * jx + jy * jy
            if l2 > f_max * f_max:
                scale = f_max / np.sqrt(l2)
                jx, jy = jx * scale, jy * scale
            fs[F_VX, i] += jx / mass
            fs[F_VY, i] += jy / mass
            jw = min(max(moment * (fs[F_TW, i] - fs[F_W, i]), -t_max), t_max)
            fs[F_W, i] += jw / moment
            fs[F_JX, i], fs[F_JY, i], fs[F_JW, i] = jx, jy, jw
        fs[F_BX, i] = fs[F_X, i] + off * fs[F_C, i]
        fs[F_BY, i] = fs[F_Y, i] + off * fs[F_S, i]


# ---- (3c) contact clusters: sequential impulses -------------------------------------------------
# The cluster's robots are solved on local copies of their state, field-major in `loc`
# (L_*, u) for the u-th member: pose, velocity, the servos' impulses and targets.
(L_X, L_Y, L_C, L_S, L_VX, L_VY, L_W, L_JX, L_JY, L_JW, L_TVX, L_TVY, L_TW, L_SIZE) = range(14)
_GATHER = (F_X, F_Y, F_C, F_S, F_VX, F_VY, F_W, F_JX, F_JY, F_JW, F_TVX, F_TVY, F_TW)
# a contact of the current physics step: its bodies (local member indices; b = -1: the wall,
# -2: the target ring), where its impulses live, whether it is warm started; its normal, the
# cross products of the contact point's offsets from each centre of gravity with the normal
# and the tangent, effective masses along both, friction, accumulated impulses
(C_NX, C_NY, C_CN1, C_CT1, C_CN2, C_CT2, C_NMASS, C_TMASS, C_MU, C_JN, C_JT, C_SIZE) = range(12)
WALL, RING = -1, -2


@kernel(borrows=True)
def _contact(cr, c, loc, a, b, px, py, nx, ny, mu, jn, jt, inv_m, inv_i):
    """Contact c between members a and b (b < 0: a static body) at point (px, py), normal
    (nx, ny) from a to b, with its accumulated impulses."""
    r1x, r1y = px - loc[L_X, a], py - loc[L_Y, a]
    cn1, ct1 = r1x * ny - r1y * nx, r1x * nx + r1y * ny
    kn = inv_m + inv_i * cn1 * cn1
    kt = inv_m + inv_i * ct1 * ct1
    cn2, ct2 = 0.0, 0.0
    if b >= 0:
        r2x, r2y = px - loc[L_X, b], py - loc[L_Y, b]
        cn2, ct2 = r2x * ny - r2y * nx, r2x * nx + r2y * ny
        kn += inv_m + inv_i * cn2 * cn2
        kt += inv_m + inv_i * ct2 * ct2
    cr[C_NX, c], cr[C_NY, c] = nx, ny
    cr[C_CN1, c], cr[C_CT1, c], cr[C_CN2, c], cr[C_CT2, c] = cn1, ct1, cn2, ct2
    cr[C_NMASS, c], cr[C_TMASS, c] = 1.0 / kn, 1.0 / kt
    cr[C_MU, c], cr[C_JN, c], cr[C_JT, c] = mu, jn, jt


@kernel(borrows=True)
def _impulse(loc, a, b, cr, c, jn, jt, inv_m, inv_i):
    """Impulse jn along the normal and jt along the tangent on b at the contact point, and its
    opposite on a."""
    nx, ny = cr[C_NX, c], cr[C_NY, c]
    px, py = nx * jn - ny * jt, ny * jn + nx * jt
    loc[L_VX, a] -= px * inv_m
    loc[L_VY, a] -= py * inv_m
    loc[L_W, a] -= inv_i * (jn * cr[C_CN1, c] + jt * cr[C_CT1, c])
    if b >= 0:
        loc[L_VX, b] += px * inv_m
        loc[L_VY, b] += py * inv_m
        loc[L_W, b] += inv_i * (jn * cr[C_CN2, c] + jt * cr[C_CT2, c])


@kernel(borrows=True)
def servo_pull(loc, u, inv_m, inv_i, mass, moment, f_max, t_max):
    """One sequential-impulse pass of member u's two servos (Chipmunk's pivot joint to a
    kinematic control body with no position correction, and its gear joint): each adds the
    impulse that would bring the velocity to its target, its accumulated impulse over the
    physics step clamped to f_max (as a vector) and t_max. Returns the pass's change of the
    accumulated impulses as a fraction of the caps."""
    jx = loc[L_JX, u] + mass * (loc[L_TVX, u] - loc[L_VX, u])
    jy = loc[L_JY, u] + mass * (loc[L_TVY, u] - loc[L_VY, u])
    l2 = jx * jx + jy * jy
    if l2 > f_max * f_max:
        scale = f_max / np.sqrt(l2)
        jx, jy = jx * scale, jy * scale
    dx, dy = jx - loc[L_JX, u], jy - loc[L_JY, u]
    loc[L_VX, u] += dx * inv_m
    loc[L_VY, u] += dy * inv_m
    loc[L_JX, u], loc[L_JY, u] = jx, jy
    jw = loc[L_JW, u] + moment * (loc[L_TW, u] - loc[L_W, u])
    jw = min(max(jw, -t_max), t_max)
    dw = jw - loc[L_JW, u]
    loc[L_W, u] += dw * inv_i
    loc[L_JW, u] = jw
    return max(abs(dx), abs(dy)) / f_max + abs(dw) / t_max


@kernel(borrows=True)
def _wall_slot(ist, i, k, stamp):
    """Which of robot i's two wall slots holds its contact with face k (-1: the circle): the
    one that last touched that face, else the one idle longest (its impulses start afresh).
    Returns (second slot?, physics steps since that slot was last in contact)."""
    if ist[I_WALL_FACE, i] == k:
        second = False
    elif ist[I_WALL2_FACE, i] == k:
        second = True
    else:
        second = ist[I_WALL2_STAMP, i] < ist[I_WALL_STAMP, i]
        if second:
            ist[I_WALL2_FACE, i], ist[I_WALL2_STAMP, i] = k, NEVER
        else:
            ist[I_WALL_FACE, i], ist[I_WALL_STAMP, i] = k, NEVER
    st = I_WALL2_STAMP if second else I_WALL_STAMP
    gap = stamp - ist[st, i]
    ist[st, i] = stamp
    return second, gap


@kernel(borrows=True)
def _wall_contact(fs, ist, loc, cr, ci, nc, u, i, k, nx, ny, dist, stamp, rb, off, mu, inv_m,
                  inv_i):
    """Contact nc of member u (robot i) with wall face k (-1: the circle), normal (nx, ny)
    toward the wall, separation dist < 0. Returns nc + 1."""
    bx = loc[L_X, u] + off * loc[L_C, u]
    by = loc[L_Y, u] + off * loc[L_S, u]
    second, gap = _wall_slot(ist, i, k, stamp)
    keep = gap <= PERSISTENCE
    jn = fs[F_WALL2_JN if second else F_WALL_JN, i] if keep else 0.0
    jt = fs[F_WALL2_JT if second else F_WALL_JT, i] if keep else 0.0
    _contact(cr, nc, loc, u, WALL, bx + nx * (rb + 0.5 * dist), by + ny * (rb + 0.5 * dist),
             nx, ny, mu, jn, jt, inv_m, inv_i)
    ci[0, nc], ci[1, nc], ci[2, nc], ci[3, nc] = u, WALL, 2 * i + second, gap == 1
    return nc + 1


@kernel(borrows=True)
def solve_clusters(wp, wi, target, fs, ist, pairs, arb, tc, cand, n_cand, members, cr, ci,
                   faces, active, touched, loc, local):
    """A control step of the robots in contact clusters, as Chipmunk steps them: per physics step
    (1) move every body with its velocity, (2) find the contacts (overlapping discs; the wall,
    a circle or the faces of a regular polygon, faces[:, k] their normals; the target ring),
    (3) warm-start the contacts that were in contact the step before and every servo with last
    step's accumulated impulses, (4) iterate sequential impulses over the contacts, then the
    servos. A contact acts on the velocities of the material contact points (v + w x r),
    restitution 0: the normal impulse stops the approach, never pushes out; friction holds the
    tangential slip within mu times the normal impulse. Overlaps are never corrected (ARGoS's
    collision slop of 0.1 m is far above any overlap), so they persist at the size one physics
    step makes (a tenth of a millimetre). A robot of the cluster with no contact in a physics
    step takes its servos' one clamped pull, what warm start and iterations come to for a body
    alone. The members' state is copied into `loc` for the step (local[i]: robot i's member
    index) and back."""
    n = wi[WI_ROBOTS]
    nsub = wi[WI_SUBSTEPS]
    m = 0
    for i in range(n):
        if ist[I_CLUSTER, i] != 0:
            members[m] = i
            local[i] = m
            m += 1
    if m == 0:
        tc[T_SUBSTEP] += nsub  # the physics steps' clock runs on (contact gaps are timed by it)
        return
    iters = wi[WI_COLL_ITERS]
    h = wp[WP_DT] / nsub
    rb, off = wp[WP_BODY_R], wp[WP_BODY_OFF]
    diam = 2.0 * rb
    mass, moment = wp[WP_MASS], wp[WP_MOMENT]
    inv_m, inv_i = 1.0 / mass, 1.0 / moment
    f_max, t_max = wp[WP_FMAX] * h, wp[WP_TMAX] * h
    mu_robot, mu_wall, mu_ring = wp[WP_ROBOT_MU], wp[WP_WALL_MU], wp[WP_RING_MU]
    face = wp[WP_ARENA_R]
    n_faces = np.int64(wp[WP_WALL_SEGMENTS])
    face_angle = 2.0 * np.pi / max(n_faces, 1)
    half_face = face * np.tan(np.pi / max(n_faces, 3))
    reach = rb + wp[WP_OBST_R]
    tx, ty = target[0], target[1]
    for f in range(L_SIZE):
        for u in range(m):
            loc[f, u] = fs[_GATHER[f], members[u]]
    for _ in range(nsub):
        stamp = tc[T_SUBSTEP] + 1
        tc[T_SUBSTEP] = stamp
        # (1) positions
        for u in range(m):
            loc[L_X, u] += h * loc[L_VX, u]
            loc[L_Y, u] += h * loc[L_VY, u]
            loc[L_C, u], loc[L_S, u] = rotate(loc[L_C, u], loc[L_S, u], h * loc[L_W, u])
        # (2) contacts, each with its accumulated impulses: kept from the step before (warm
        # started, ci[3] = 1), kept but not warm started after a gap of up to PERSISTENCE steps,
        # or new
        nc = 0
        for v in range(n_cand):
            q = cand[v]
            a, b = local[pairs[q, 0]], local[pairs[q, 1]]
            bxa, bya = loc[L_X, a] + off * loc[L_C, a], loc[L_Y, a] + off * loc[L_S, a]
            dx = loc[L_X, b] + off * loc[L_C, b] - bxa
            dy = loc[L_Y, b] + off * loc[L_S, b] - bya
            d2 = dx * dx + dy * dy
            if d2 >= diam * diam:
                continue
            d = np.sqrt(d2)
            nx, ny = (dx / d, dy / d) if d > 0.0 else (1.0, 0.0)
            gap = stamp - arb[A_STAMP, q]
            keep = gap <= PERSISTENCE
            _contact(cr, nc, loc, a, b, bxa + 0.5 * dx, bya + 0.5 * dy, nx, ny, mu_robot,
                     arb[A_JN, q] if keep else 0.0, arb[A_JT, q] if keep else 0.0, inv_m, inv_i)
            arb[A_STAMP, q] = stamp
            ci[0, nc], ci[1, nc], ci[2, nc], ci[3, nc] = a, b, q, gap == 1
            nc += 1
        for u in range(m):
            i = members[u]
            flags = ist[I_CLUSTER, i]
            bx, by = loc[L_X, u] + off * loc[L_C, u], loc[L_Y, u] + off * loc[L_S, u]
            if flags & NEAR_WALL:
                if n_faces == 0:  # a circle
                    rho = np.sqrt(bx * bx + by * by)
                    dist = face - rho - rb
                    if dist < 0.0:
                        nc = _wall_contact(fs, ist, loc, cr, ci, nc, u, i, -1, bx / rho,
                                           by / rho, dist, stamp, rb, off, mu_wall, inv_m, inv_i)
                else:  # the faces of a regular polygon: the one the body is in front of and
                    # its two neighbours (a body near a corner touches two, or a corner)
                    k0 = int(np.floor(np.arctan2(by, bx) / face_angle + 0.5))
                    for dk in range(-1, 2):
                        kk = (k0 + dk) % n_faces
                        ux, uy = faces[0, kk], faces[1, kk]
                        along = min(max(-bx * uy + by * ux, -half_face), half_face)
                        dx = face * ux - along * uy - bx
                        dy = face * uy + along * ux - by
                        d2 = dx * dx + dy * dy
                        if d2 < rb * rb:
                            d = np.sqrt(d2)
                            nc = _wall_contact(fs, ist, loc, cr, ci, nc, u, i, kk, dx / d,
                                               dy / d, d - rb, stamp, rb, off, mu_wall, inv_m,
                                               inv_i)
            if flags & NEAR_RING:
                dx, dy = tx - bx, ty - by
                d2 = dx * dx + dy * dy
                if d2 < reach * reach:
                    d = np.sqrt(d2)
                    nx, ny = (dx / d, dy / d) if d > 0.0 else (1.0, 0.0)
                    t = 0.5 + (rb - 0.5 * reach) / d if d > 0.0 else 0.5
                    gap = stamp - ist[I_RING_STAMP, i]
                    keep = gap <= PERSISTENCE
                    _contact(cr, nc, loc, u, RING, bx + dx * t, by + dy * t, nx, ny, mu_ring,
                             fs[F_RING_JN, i] if keep else 0.0,
                             fs[F_RING_JT, i] if keep else 0.0, inv_m, inv_i)
                    ist[I_RING_STAMP, i] = stamp
                    ci[0, nc], ci[1, nc], ci[2, nc], ci[3, nc] = u, RING, i, gap == 1
                    nc += 1
        # members with no contact in this physics step: their servos' one clamped pull; the
        # others iterate together
        for u in range(m):
            touched[u] = False
        for c in range(nc):
            touched[ci[0, c]] = True
            if ci[1, c] >= 0:
                touched[ci[1, c]] = True
        na = 0
        for u in range(m):
            if touched[u]:
                active[na] = u
                na += 1
            else:
                loc[L_JX, u], loc[L_JY, u], loc[L_JW, u] = 0.0, 0.0, 0.0
                servo_pull(loc, u, inv_m, inv_i, mass, moment, f_max, t_max)
        if na == 0:
            continue
        # (3) warm start: the contacts first, then the servos
        for c in range(nc):
            if ci[3, c]:
                _impulse(loc, ci[0, c], ci[1, c], cr, c, cr[C_JN, c], cr[C_JT, c], inv_m, inv_i)
        for v in range(na):
            u = active[v]
            loc[L_VX, u] += loc[L_JX, u] * inv_m
            loc[L_VY, u] += loc[L_JY, u] * inv_m
            loc[L_W, u] += loc[L_JW, u] * inv_i
        # (4) sequential impulses, until an iteration changes no impulse by more than
        # CONVERGED of its cap
        for _ in range(iters):
            change = 0.0
            for c in range(nc):
                a, b = ci[0, c], ci[1, c]
                nx, ny = cr[C_NX, c], cr[C_NY, c]
                # the contact points' relative velocity (b's minus a's), along n and t
                vrn = -(loc[L_VX, a] * nx + loc[L_VY, a] * ny + loc[L_W, a] * cr[C_CN1, c])
                vrt = -(-loc[L_VX, a] * ny + loc[L_VY, a] * nx + loc[L_W, a] * cr[C_CT1, c])
                if b >= 0:
                    vrn += loc[L_VX, b] * nx + loc[L_VY, b] * ny + loc[L_W, b] * cr[C_CN2, c]
                    vrt += -loc[L_VX, b] * ny + loc[L_VY, b] * nx + loc[L_W, b] * cr[C_CT2, c]
                jn_old = cr[C_JN, c]
                jn_acc = max(jn_old - vrn * cr[C_NMASS, c], 0.0)
                jt_max = cr[C_MU, c] * jn_acc
                jt_old = cr[C_JT, c]
                jt_acc = min(max(jt_old - vrt * cr[C_TMASS, c], -jt_max), jt_max)
                cr[C_JN, c], cr[C_JT, c] = jn_acc, jt_acc
                jn, jt = jn_acc - jn_old, jt_acc - jt_old
                _impulse(loc, a, b, cr, c, jn, jt, inv_m, inv_i)
                change = max(change, (abs(jn) + abs(jt)) / f_max)
            for v in range(na):
                change = max(change, servo_pull(loc, active[v], inv_m, inv_i, mass, moment,
                                                f_max, t_max))
            if change <= CONVERGED:
                break
        for c in range(nc):
            b, slot = ci[1, c], ci[2, c]
            if b >= 0:
                arb[A_JN, slot], arb[A_JT, slot] = cr[C_JN, c], cr[C_JT, c]
            elif b == WALL:
                i, second = slot // 2, slot % 2
                fs[F_WALL2_JN if second else F_WALL_JN, i] = cr[C_JN, c]
                fs[F_WALL2_JT if second else F_WALL_JT, i] = cr[C_JT, c]
            else:
                fs[F_RING_JN, slot], fs[F_RING_JT, slot] = cr[C_JN, c], cr[C_JT, c]
    for f in range(L_SIZE):
        for u in range(m):
            fs[_GATHER[f], members[u]] = loc[f, u]
    for u in range(m):
        i = members[u]
        fs[F_BX, i] = fs[F_X, i] + off * fs[F_C, i]
        fs[F_BY, i] = fs[F_Y, i] + off * fs[F_S, i]


@kernel()
def physics_scratch(wp, n, cap):
    """physics_step's work arrays for n robots and a pair list of cap entries, and the wall
    faces' unit normals (face k at angle 2 pi k / segments)."""
    segments = np.int64(wp[WP_WALL_SEGMENTS])
    faces = np.empty((2, max(segments, 1)))
    for k in range(segments):
        faces[0, k] = np.cos(2.0 * np.pi * k / segments)
        faces[1, k] = np.sin(2.0 * np.pi * k / segments)
    return (np.empty(cap, np.int64), np.empty(n, np.int64), np.empty((C_SIZE, cap + 4 * n)),
            np.empty((4, cap + 4 * n), np.int64), faces, np.empty(n, np.int64),
            np.zeros(n, np.bool_), np.empty((cap, 2), np.int64), np.empty((A_SIZE, cap)),
            np.empty((L_SIZE, n)), np.zeros(n, np.int64))


@kernel(borrows=True)
def physics_step(wp, wi, target, fs, ist, pairs, arb, tc, f, g, cand, members, cr, ci, faces,
                 active, touched, old, old_arb, loc, local):
    """(3) One control step of physics toward the servo targets in fs: mark who may touch what,
    move the free robots in closed form, solve the contact clusters by sequential impulses over
    wi[WI_SUBSTEPS] physics steps. f, g are flat views of fs, ist."""
    n = wi[WI_ROBOTS]
    nsub = wi[WI_SUBSTEPS]
    h = wp[WP_DT] / nsub
    mass, moment = wp[WP_MASS], wp[WP_MOMENT]
    n_cand = mark_clusters(wp, wi, target, fs, ist, pairs, arb, tc, cand, old, old_arb)
    free_motion(f, g, n, h, nsub, wp[WP_FMAX] * h / mass, wp[WP_TMAX] * h / moment, mass,
                moment, wp[WP_BODY_OFF])
    free_ramp(fs, ist, n, h, nsub, mass, moment, wp[WP_FMAX] * h, wp[WP_TMAX] * h,
              wp[WP_BODY_OFF])
    solve_clusters(wp, wi, target, fs, ist, pairs, arb, tc, cand, n_cand, members, cr, ci,
                   faces, active, touched, loc, local)


# ---- the step -----------------------------------------------------------------------------------
@kernel(borrows=True)
def decide_modes(n, kt, ist, ctl):
    """(1) Each robot whose segment has ended takes its controller's next motor mode; returns
    the kilo-tick at which the next one is due (none is before it)."""
    due = np.int64(1) << 62
    cs = ctl.cs
    for r in range(n):
        if kt >= cs[r, CS_DUE]:
            ist[I_MODE, r] = controller_tick(r, kt, ctl.kind, ctl.cf, ctl.ct, cs, ctl.crng,
                                             ctl.bn_state, ctl.bn_next, ctl.inputs, ctl.neg,
                                             ctl.k, ctl.gates, ctl.left_fold, ctl.scratch)
        due = min(due, cs[r, CS_DUE])
    return due


@kernel(borrows=True)
def detect(wp, wi, rng, target, fs, ist, tc, done, hear2):
    """(4) Target detection after the step: the reference point within range (proximity), or
    the beacon heard when the target transmits (its noisy distance in range)."""
    n = wi[WI_ROBOTS]
    tx, ty = target[0], target[1]
    kt_num, kt_den = wi[WI_KT_NUM], wi[WI_KT_DEN]
    if wi[WI_DETECT] == 0:
        det2 = wp[WP_DET_RANGE] * wp[WP_DET_RANGE]
        hits = 0
        for i in range(n):
            dx, dy = fs[F_X, i] - tx, fs[F_Y, i] - ty
            found = ist[I_FOUND, i]
            hit = (found < 0) & (dx * dx + dy * dy <= det2)
            ist[I_FOUND, i] = done if hit else found
            hits += hit
        tc[T_NFOUND] += hits
        return
    kt_done = kilo_ticks(done, kt_num, kt_den)
    if kt_done > tc[T_BEACON_KT] + wi[WI_BEACON_PERIOD]:
        # the target transmits; each robot hears it if its noisy distance is in range
        tc[T_BEACON_KT] = kt_done
        for i in range(n):
            dx, dy = fs[F_X, i] - tx, fs[F_Y, i] - ty
            if ist[I_FOUND, i] >= 0 or dx * dx + dy * dy > hear2:
                # found already, or too far to hear it whatever the noise: the robot still
                # takes its normal's draws from the stream (the others' noise stays what it
                # was), unused
                skip_normal(rng, 0)
                continue
            noisy = np.sqrt(dx * dx + dy * dy) + wp[WP_DET_NOISE] * normal(rng, 0)
            if noisy <= wp[WP_DET_RANGE]:
                ist[I_FOUND, i] = done
                tc[T_NFOUND] += 1


@kernel()
def advance(wp, wi, rng, target, fs, ist, pairs, arb, tc, n_steps, external, ctl):
    """Advance the trial by up to n_steps control steps (never past its end; with
    wi[WI_EARLY_END], the end comes as soon as every robot has found the target, as the
    authors' loop function ends an experiment: nothing after it can change a first passage
    record).

    Each step: (1) decide modes: the controllers (a kernels.Controllers bundle) give a motor
    mode per robot, unless `external`, where the caller has put the modes in ist[I_MODE] (the
    ROS lockstep); (2) servo targets
    from the wheel speeds; (3) physics: mark who may touch what, move the free robots in closed
    form, and solve the contact clusters by sequential impulses over wi[WI_SUBSTEPS] physics
    steps; (4) detection of the target.
    """
    if fs.shape[1] != ROW or ist.shape[1] != ROW:
        raise ValueError("fs and ist need rows of ROW entries")
    n = wi[WI_ROBOTS]
    jitter = wp[WP_FACTOR_SD]
    off = wp[WP_BODY_OFF]
    # beyond this distance no robot hears the beacon: normal() never exceeds NORMAL_MAX in size
    hear = wp[WP_DET_RANGE] + abs(wp[WP_DET_NOISE]) * NORMAL_MAX
    hear2 = hear * hear * (1.0 + 1e-12)
    kt_num, kt_den = wi[WI_KT_NUM], wi[WI_KT_DEN]
    v, turn_v, base = wp[WP_V], wp[WP_TURN_V], wp[WP_WHEEL_BASE]
    next_due = -1
    jz = np.zeros(2 * n)  # the step's wheel-speed jitter normals: left wheels, then right
    # each robot's wheel speeds (left, right), set on a mode change; a robot whose mode carries
    # over from an earlier call gets them now
    wv = np.zeros((2, ROW))
    for i in range(n):
        if ist[I_LAST_MODE, i] >= 0:
            wv[0, i], wv[1, i] = wheel_speeds(ist[I_LAST_MODE, i], fs[F_BIAS_L, i],
                                              fs[F_BIAS_R, i], v, turn_v)
    # flat views for the vectorised per-robot loops, made once per call (a reshape is a call
    # into numba's library, too dear to make in each of them every step)
    f, g, w = fs.reshape(-1), ist.reshape(-1), wv.reshape(-1)
    scratch = physics_scratch(wp, n, pairs.shape[0])
    for _ in range(n_steps):
        step = tc[T_STEP]
        if step >= wi[WI_STEPS]:
            break
        kt = kilo_ticks(step, kt_num, kt_den)
        # (1) modes: a robot mid-segment keeps its mode; none is due before next_due
        if not external and kt >= next_due:
            next_due = decide_modes(n, kt, ist, ctl)
        # (2) servo targets from the wheel speeds (set on a mode change; jittered every step)
        for i in range(n):
            mode = ist[I_MODE, i]
            if mode != ist[I_LAST_MODE, i]:
                wv[0, i], wv[1, i] = wheel_speeds(mode, fs[F_BIAS_L, i], fs[F_BIAS_R, i], v,
                                                  turn_v)
                ist[I_LAST_MODE, i] = mode
        if jitter > 0.0:
            normal_pairs(rng, 0, jz)
        servo_targets(f, w, jz, jitter, base, n)
        # (3) physics
        physics_step(wp, wi, target, fs, ist, pairs, arb, tc, f, g, *scratch)
        # (4) detection
        done = step + 1
        tc[T_STEP] = done
        detect(wp, wi, rng, target, fs, ist, tc, done, hear2)
        if wi[WI_EARLY_END] != 0 and tc[T_NFOUND] >= n:
            break


def new_trial_arrays(n_robots: int):
    """(rng, target, fs, ist, pairs, arb, tc) for one trial of n_robots."""
    n_pairs = max(n_robots * (n_robots - 1) // 2, 1)
    return (np.zeros(1, np.uint64), np.zeros(2), np.zeros((F_SIZE, ROW)),
            np.zeros((I_SIZE, ROW), np.int64), np.zeros((n_pairs, 2), np.int64),
            np.zeros((A_SIZE, n_pairs)), np.zeros(T_SIZE, np.int64))


class TrialWorld:
    """One trial's world, stepped from Python with externally given motor modes.

    This is the simulator node's lockstep mode. It runs the batch engine's own kernel, one step
    per call, so the same seed gives the same trajectories and first passage times.
    """

    def __init__(self, cfg: WorldConfig, seed: int, evaluation: int, trial: int):
        from kilobot_controllers.rng import STREAM_WORLD, WORLD, stream_seed

        self.cfg = cfg
        self.wp, self.wi = pack_world(cfg)
        (self.rng, self.target, self.fs, self.ist, self.pairs, self.arb,
         self.tc) = new_trial_arrays(cfg.robots)
        self.rng[0] = stream_seed(seed, evaluation, trial, WORLD, STREAM_WORLD)
        init_trial(self.wp, self.wi, self.rng, self.target, self.fs, self.ist, self.arb, self.tc)
        # advance() with external modes never calls a controller: a placeholder bundle
        from kilobot_controllers.specs import LMCRWSpec, controllers

        self._no_controller = controllers(LMCRWSpec(0.5, 1.0), cfg, 0, 0, 0, n=1)

    def step(self, modes) -> None:
        modes = np.asarray(modes, dtype=np.int64)
        if modes.shape != (self.cfg.robots,):
            raise ValueError(f"expected modes of shape ({self.cfg.robots},), got {modes.shape}")
        if self.done:
            raise RuntimeError("the trial has ended")
        self.ist[I_MODE, :self.cfg.robots] = modes
        advance(self.wp, self.wi, self.rng, self.target, self.fs, self.ist, self.pairs, self.arb,
                self.tc, 1, True, self._no_controller)

    @property
    def step_index(self) -> int:
        return int(self.tc[T_STEP])

    @property
    def done(self) -> bool:
        return self.step_index >= self.cfg.n_steps

    @property
    def first_passage_steps(self) -> np.ndarray:
        return self.ist[I_FOUND, :self.cfg.robots].copy()

    def poses(self) -> np.ndarray:
        """(robots, 3): x, y of the reference point and heading in radians."""
        return poses_of(self.fs, self.cfg.robots)

    def body_centres(self) -> np.ndarray:
        return body_centres(self.cfg, self.poses())


@kernel()
def write_poses(fs, out):
    """(robots, 3) poses: reference point x, y and heading in radians."""
    for r in range(out.shape[0]):
        out[r, 0] = fs[F_X, r]
        out[r, 1] = fs[F_Y, r]
        out[r, 2] = np.arctan2(fs[F_S, r], fs[F_C, r])


def poses_of(fs: np.ndarray, n_robots: int) -> np.ndarray:
    out = np.empty((n_robots, 3))
    write_poses(fs, out)
    return out


def turn_radius_from_bias(cfg: WorldConfig, bias_left: float, bias_right: float) -> float:
    """Radius of the circle traced by the reference point in straight mode with these biases."""
    vl = cfg.straight_speed_m_per_s + bias_left
    vr = cfg.straight_speed_m_per_s + bias_right
    if vr == vl:
        return math.inf
    return abs(0.5 * (vl + vr) * cfg.wheel_base_m / (vr - vl))


def wall_overreach(cfg: WorldConfig, centres: np.ndarray) -> np.ndarray:
    """How far each (..., 2) body centre lies beyond where its body touches the wall (negative:
    clear of it): the circle, or the nearest face of the polygon of wall_segments faces."""
    reach = cfg.arena_radius_m - cfg.body_radius_m
    if cfg.wall_segments == 0:
        return np.linalg.norm(centres, axis=-1) - reach
    angles = 2 * np.pi * np.arange(cfg.wall_segments) / cfg.wall_segments
    normals = np.stack([np.cos(angles), np.sin(angles)])
    return (centres @ normals).max(axis=-1) - reach


def body_centres(cfg: WorldConfig, poses: np.ndarray) -> np.ndarray:
    """(..., 2) body centres of (..., 3) reference-point poses."""
    off = cfg.body_offset_m
    return np.stack([poses[..., 0] + off * np.cos(poses[..., 2]),
                     poses[..., 1] + off * np.sin(poses[..., 2])], axis=-1)
