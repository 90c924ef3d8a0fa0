"""The Kilobot world for one trial: placement, differential drive, collisions, target detection.

All arrays of one trial have the robot axis first. A robot's pose is its reference point (the
midpoint of the wheel axle) `x, y` and its heading as a unit vector `c, s`; the body is a disk of
radius body_radius_m whose centre sits body_offset_m ahead of the reference point.

The scalar parameters travel in two vectors, `wp` (float64) and `wi` (int64), built by
`pack_world` from a WorldConfig, so the numba kernels take plain arrays.
"""
import math

import numpy as np
from numba import njit

from kilobot_controllers.kernels import LEFT, RIGHT, STOP, STRAIGHT
from kilobot_sim.config import WorldConfig
from kilobot_sim.rng import normal, uniform

(WP_DT, WP_ARENA_R, WP_BODY_R, WP_BODY_OFF, WP_WHEEL_BASE, WP_V, WP_TURN_V, WP_BIAS_MEAN,
 WP_BIAS_SD, WP_FACTOR_SD, WP_OBST_R, WP_TARGET_MARGIN, WP_DET_RANGE, WP_DET_NOISE,
 WP_SPACING_MIN, WP_SPACING_MAX, WP_SIZE) = range(17)
(WI_ROBOTS, WI_STEPS, WI_KT_NUM, WI_KT_DEN, WI_TARGET_OBST, WI_TARGET_PLACE, WI_DETECT,
 WI_BEACON_PERIOD, WI_START_PLACE, WI_COLL_ITERS, WI_SIZE) = range(11)

# segment cache columns: rotation per step (cos, sin), half rotation (cos, sin), chord length
SEG_COS, SEG_SIN, SEG_HCOS, SEG_HSIN, SEG_CHORD, SEG_SIZE = range(6)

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
    wp[WP_OBST_R] = cfg.target_obstacle_radius_m
    wp[WP_TARGET_MARGIN] = cfg.target_wall_margin_m
    wp[WP_DET_RANGE] = cfg.detection_range_m
    wp[WP_DET_NOISE] = cfg.detection_noise_sd_m
    wp[WP_SPACING_MIN] = cfg.start_spacing_min_m
    wp[WP_SPACING_MAX] = cfg.start_spacing_max_m
    wi = np.zeros(WI_SIZE, np.int64)
    wi[WI_ROBOTS] = cfg.robots
    wi[WI_STEPS] = cfg.n_steps
    f = cfg.kilo_ticks_per_step
    wi[WI_KT_NUM], wi[WI_KT_DEN] = f.numerator, f.denominator
    wi[WI_TARGET_OBST] = cfg.target_is_obstacle
    wi[WI_TARGET_PLACE] = cfg.target_placement == "radius_uniform"
    wi[WI_DETECT] = cfg.detection == "beacon"
    wi[WI_BEACON_PERIOD] = cfg.beacon_period_kilo_ticks
    wi[WI_START_PLACE] = cfg.start_placement == "argos_spacing"
    wi[WI_COLL_ITERS] = cfg.collision_iterations
    return wp, wi


@njit(cache=True, error_model="numpy")
def kilo_ticks(step, wi):
    return (step * wi[WI_KT_NUM]) // wi[WI_KT_DEN]


# ---- placement ----------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
def place_trial(wp, wi, rng, x, y, c, s, target):
    """Draw the target, then every robot's start pose, from the trial's world stream."""
    arena = wp[WP_ARENA_R]
    if wi[WI_TARGET_PLACE] == 0:
        rt = arena * np.sqrt(uniform(rng, 0))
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


@njit(cache=True, error_model="numpy")
def draw_biases(wp, rng, bias):
    """Per-wheel speed bias (left, right) of each robot for this trial."""
    for i in range(bias.shape[0]):
        bias[i, 0] = wp[WP_BIAS_MEAN] + wp[WP_BIAS_SD] * normal(rng, 0)
        bias[i, 1] = wp[WP_BIAS_MEAN] + wp[WP_BIAS_SD] * normal(rng, 0)


# ---- motion -------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def wheel_speeds(wp, mode, bl, br):
    """Commanded wheel speeds plus the bias, which acts whenever any wheel is on."""
    if mode == STRAIGHT:
        return wp[WP_V] + bl, wp[WP_V] + br
    if mode == LEFT:  # anticlockwise: the right wheel drives, the left one is off
        return bl, wp[WP_TURN_V] + br
    if mode == RIGHT:
        return wp[WP_TURN_V] + bl, br
    return 0.0, 0.0


@njit(cache=True, error_model="numpy")
def segment_motion(wp, vl, vr, seg, i):
    """Exact differential-drive motion over one step: rotation by w*dt and the chord travelled."""
    dt = wp[WP_DT]
    v = 0.5 * (vl + vr)
    half = 0.5 * (vr - vl) / wp[WP_WHEEL_BASE] * dt
    if abs(half) < 1e-6:
        sinc = 1.0 - half * half / 6.0
    else:
        sinc = np.sin(half) / half
    seg[i, SEG_COS], seg[i, SEG_SIN] = np.cos(2.0 * half), np.sin(2.0 * half)
    seg[i, SEG_HCOS], seg[i, SEG_HSIN] = np.cos(half), np.sin(half)
    seg[i, SEG_CHORD] = v * dt * sinc


@njit(cache=True, error_model="numpy")
def move_robots(wp, rng, modes, last_modes, bias, seg, x, y, c, s):
    """Integrate every robot over one step. Segment constants are recomputed on a mode change
    (or every step when the profile jitters wheel speeds)."""
    jitter = wp[WP_FACTOR_SD]
    for i in range(x.shape[0]):
        m = modes[i]
        if jitter > 0.0:
            vl, vr = wheel_speeds(wp, m, bias[i, 0], bias[i, 1])
            vl *= 1.0 + jitter * normal(rng, 0)
            vr *= 1.0 + jitter * normal(rng, 0)
            segment_motion(wp, vl, vr, seg, i)
        elif m != last_modes[i]:
            vl, vr = wheel_speeds(wp, m, bias[i, 0], bias[i, 1])
            segment_motion(wp, vl, vr, seg, i)
        last_modes[i] = m
        if m == STOP:
            continue
        ci, si = c[i], s[i]
        hc, hs, chord = seg[i, SEG_HCOS], seg[i, SEG_HSIN], seg[i, SEG_CHORD]
        x[i] += chord * (ci * hc - si * hs)
        y[i] += chord * (si * hc + ci * hs)
        rc, rs = seg[i, SEG_COS], seg[i, SEG_SIN]
        nc = ci * rc - si * rs
        ns = si * rc + ci * rs
        # keep the heading a unit vector (rounding drift over 10^5 rotations)
        norm = 1.5 - 0.5 * (nc * nc + ns * ns)
        c[i], s[i] = nc * norm, ns * norm


# ---- collisions ---------------------------------------------------------------------------------
#: Verlet skin: the candidate pair list holds every pair closer than a diameter plus this margin,
#: and is rebuilt as soon as any body has moved half of it since the last build.
SKIN_M = 0.01


@njit(cache=True, error_model="numpy")
def _separation(dx, dy, diam):
    """Half the correction that moves two overlapping bodies apart along their centre line."""
    d = np.sqrt(dx * dx + dy * dy)
    push = 0.5 * (diam - d)
    if d > 1e-12:
        return push * dx / d, push * dy / d
    return push, 0.0


@njit(cache=True, error_model="numpy")
def _contain(bxi, byi, tx, ty, obstacle, reach, wall):
    """Body centre moved out of the target obstacle and back inside the wall."""
    if obstacle:
        dx, dy = bxi - tx, byi - ty
        d2 = dx * dx + dy * dy
        if d2 < reach * reach:
            d = np.sqrt(d2)
            if d > 1e-12:
                bxi, byi = tx + dx / d * reach, ty + dy / d * reach
            else:
                bxi = tx + reach
    r2 = bxi * bxi + byi * byi
    if r2 > wall * wall:
        k = wall / np.sqrt(r2)
        bxi, byi = bxi * k, byi * k
    return bxi, byi


@njit(cache=True, error_model="numpy")
def _rebuild_pairs(bx, by, reach, pairs, anchor):
    n = bx.shape[0]
    count = 0
    for i in range(n):
        anchor[i, 0], anchor[i, 1] = bx[i], by[i]
    for i in range(n - 1):
        for j in range(i + 1, n):
            dx, dy = bx[j] - bx[i], by[j] - by[i]
            if dx * dx + dy * dy < reach * reach:
                pairs[count, 0], pairs[count, 1] = i, j
                count += 1
    return count


@njit(cache=True, error_model="numpy")
def resolve_collisions(wp, wi, target, x, y, c, s, bx, by, stamp, pairs, anchor, npairs):
    """Project bodies apart (robots share the correction), out of the target obstacle and back
    inside the wall, by Gauss-Seidel passes over a Verlet list of candidate pairs.

    Every body is first contained; the first pass then checks every candidate pair, later passes
    only pairs with a body moved since. Each correction is followed by containment, so no robot
    ever ends a step outside the arena. npairs[0] < 0 forces a rebuild of the pair list.
    """
    rb = wp[WP_BODY_R]
    off = wp[WP_BODY_OFF]
    diam = 2.0 * rb
    diam2 = diam * diam
    wall = wp[WP_ARENA_R] - rb
    obstacle = wi[WI_TARGET_OBST] != 0
    reach = rb + wp[WP_OBST_R]
    tx, ty = target[0], target[1]
    n = x.shape[0]
    half_skin2 = 0.25 * SKIN_M * SKIN_M
    wall2 = wall * wall
    reach2 = reach * reach
    rebuild = npairs[0] < 0
    any_moved = False
    # stamp[i] = the last pass that moved body i (0 = not moved in this step)
    for i in range(n):
        bxi = x[i] + off * c[i]
        byi = y[i] + off * s[i]
        stamp[i] = 0
        outside = bxi * bxi + byi * byi > wall2
        if obstacle:
            outside |= (bxi - tx) ** 2 + (byi - ty) ** 2 < reach2
        if outside:
            bxi, byi = _contain(bxi, byi, tx, ty, obstacle, reach, wall)
            stamp[i] = 1
            any_moved = True
        bx[i] = bxi
        by[i] = byi
        dx, dy = bxi - anchor[i, 0], byi - anchor[i, 1]
        rebuild |= dx * dx + dy * dy > half_skin2
    if rebuild:
        npairs[0] = _rebuild_pairs(bx, by, diam + SKIN_M, pairs, anchor)
    m = npairs[0]
    p = 1
    while p <= wi[WI_COLL_ITERS] and (any_moved or p == 1):
        any_moved = False
        for q in range(m):
            i, j = pairs[q, 0], pairs[q, 1]
            if p > 1 and stamp[i] < p - 1 and stamp[j] < p - 1:
                continue  # neither body moved since this pair was last checked
            dx, dy = bx[j] - bx[i], by[j] - by[i]
            if dx * dx + dy * dy < diam2:
                px, py = _separation(dx, dy, diam)
                bx[i], by[i] = _contain(bx[i] - px, by[i] - py, tx, ty, obstacle, reach, wall)
                bx[j], by[j] = _contain(bx[j] + px, by[j] + py, tx, ty, obstacle, reach, wall)
                stamp[i] = p
                stamp[j] = p
                any_moved = True
        p += 1
    for i in range(n):
        if stamp[i] > 0:
            x[i] = bx[i] - off * c[i]
            y[i] = by[i] - off * s[i]


@njit(cache=True, error_model="numpy")
def step_world(wp, wi, rng, modes, last_modes, bias, seg, target, x, y, c, s, bx, by, stamp, pairs,
               anchor, npairs):
    """One physics step: move every robot, then resolve contacts."""
    move_robots(wp, rng, modes, last_modes, bias, seg, x, y, c, s)
    resolve_collisions(wp, wi, target, x, y, c, s, bx, by, stamp, pairs, anchor, npairs)


class CollisionScratch:
    """Work arrays of resolve_collisions for one trial."""

    def __init__(self, n: int):
        self.bx, self.by = np.zeros(n), np.zeros(n)
        self.stamp = np.zeros(n, np.int64)
        self.pairs = np.zeros((max(n * (n - 1) // 2, 1), 2), np.int64)
        self.anchor = np.zeros((n, 2))
        self.npairs = np.full(1, -1, np.int64)

    def arrays(self):
        return (self.bx, self.by, self.stamp, self.pairs, self.anchor, self.npairs)


# ---- detection ----------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def detect(wp, wi, step_done, rng, target, x, y, found, beacon):
    """Record first passages after `step_done` steps. `beacon[0]` is the kilo-tick of the target's
    last transmission (beacon profile only)."""
    if wi[WI_DETECT] == 0:
        r2 = wp[WP_DET_RANGE] ** 2
        for i in range(x.shape[0]):
            if found[i] < 0:
                dx, dy = x[i] - target[0], y[i] - target[1]
                if dx * dx + dy * dy <= r2:
                    found[i] = step_done
        return
    kt = kilo_ticks(step_done, wi)
    if kt <= beacon[0] + wi[WI_BEACON_PERIOD]:
        return
    beacon[0] = kt
    for i in range(x.shape[0]):
        dist = np.sqrt((x[i] - target[0]) ** 2 + (y[i] - target[1]) ** 2)
        noisy = dist + wp[WP_DET_NOISE] * normal(rng, 0)
        if found[i] < 0 and noisy <= wp[WP_DET_RANGE]:
            found[i] = step_done


class TrialWorld:
    """One trial's world state, stepped from Python (the simulator node's lockstep mode).

    It calls the same kernels, in the same order, as the batch engine's inner loop.
    """

    def __init__(self, cfg: WorldConfig, seed: int, evaluation: int, trial: int):
        from kilobot_sim.rng import STREAM_WORLD, WORLD, new_stream

        self.cfg = cfg
        self.wp, self.wi = pack_world(cfg)
        n = cfg.robots
        self.rng = new_stream(seed, evaluation, trial, WORLD, STREAM_WORLD)
        self.x, self.y, self.c, self.s = (np.zeros(n) for _ in range(4))
        self.target = np.zeros(2)
        self.bias = np.zeros((n, 2))
        place_trial(self.wp, self.wi, self.rng, self.x, self.y, self.c, self.s, self.target)
        draw_biases(self.wp, self.rng, self.bias)
        self.seg = np.zeros((n, SEG_SIZE))
        self.last_modes = np.full(n, -1, np.int64)
        self.collision = CollisionScratch(n)
        self.found = np.full(n, -1, np.int64)
        self.beacon = np.zeros(1, np.int64)
        self.step_index = 0

    def step(self, modes) -> None:
        modes = np.asarray(modes, dtype=np.int64)
        if modes.shape != (self.cfg.robots,):
            raise ValueError(f"expected modes of shape ({self.cfg.robots},), got {modes.shape}")
        step_world(self.wp, self.wi, self.rng, modes, self.last_modes, self.bias, self.seg,
                   self.target, self.x, self.y, self.c, self.s, *self.collision.arrays())
        self.step_index += 1
        detect(self.wp, self.wi, self.step_index, self.rng, self.target, self.x, self.y,
               self.found, self.beacon)

    @property
    def done(self) -> bool:
        return self.step_index >= self.cfg.n_steps

    def poses(self) -> np.ndarray:
        """(robots, 3): x, y of the reference point and heading in radians."""
        return np.stack([self.x, self.y, np.arctan2(self.s, self.c)], axis=1)

    def body_centres(self) -> np.ndarray:
        return body_centres(self.cfg, self.poses())


def turn_radius_from_bias(cfg: WorldConfig, bias_left: float, bias_right: float) -> float:
    """Radius of the circle traced by the reference point in straight mode with these biases."""
    vl = cfg.straight_speed_m_per_s + bias_left
    vr = cfg.straight_speed_m_per_s + bias_right
    if vr == vl:
        return math.inf
    return abs(0.5 * (vl + vr) * cfg.wheel_base_m / (vr - vl))


def body_centres(cfg: WorldConfig, poses: np.ndarray) -> np.ndarray:
    """(..., 2) body centres of (..., 3) reference-point poses."""
    off = cfg.body_offset_m
    return np.stack([poses[..., 0] + off * np.cos(poses[..., 2]),
                     poses[..., 1] + off * np.sin(poses[..., 2])], axis=-1)
