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
from kilobot_sim.rng import NORMAL_MAX, normal, normal_pairs, skip_normal, uniform

(WP_DT, WP_ARENA_R, WP_BODY_R, WP_BODY_OFF, WP_WHEEL_BASE, WP_V, WP_TURN_V, WP_BIAS_MEAN,
 WP_BIAS_SD, WP_FACTOR_SD, WP_OBST_R, WP_TARGET_MARGIN, WP_DET_RANGE, WP_DET_NOISE,
 WP_SPACING_MIN, WP_SPACING_MAX, WP_WALL_MU, WP_ROBOT_MU, WP_SIZE) = range(19)
(WI_ROBOTS, WI_STEPS, WI_KT_NUM, WI_KT_DEN, WI_TARGET_OBST, WI_TARGET_PLACE, WI_DETECT,
 WI_BEACON_PERIOD, WI_START_PLACE, WI_COLL_ITERS, WI_EARLY_END, WI_SIZE) = range(12)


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
# run-time overlap checks (with rows of the robot count's length it checked 228 pairs of rows
# per call, costlier at 20 robots than the scalar loop):
#   fs[F_*, r]  float64 per robot: pose, body centre, motion constants of the current mode (with
#               wheel-speed jitter, of the current step), wheel bias, Verlet anchor, body centre
#               at the start of the step (what friction measures displacement from)
#   ist[I_*, r] int64 per robot: motor mode, last mode, contact bookkeeping, first passage step
#   tc[T_*]     int64 per trial: steps done, candidate-pair count, last beacon kilo-tick
(F_X, F_Y, F_C, F_S, F_BX, F_BY, F_RCOS, F_RSIN, F_HCOS, F_HSIN, F_CHORD, F_HALF, F_BIAS_L,
 F_BIAS_R, F_ANCHOR_X, F_ANCHOR_Y, F_PBX, F_PBY, F_SIZE) = range(19)
I_MODE, I_LAST_MODE, I_STAMP, I_PINNED, I_FOUND, I_SIZE = range(6)
#: the length of a per-robot row of fs, ist and advance's own per-robot arrays
ROW = MAX_ROBOTS
T_STEP, T_NPAIRS, T_BEACON_KT, T_NFOUND, T_SIZE = range(5)

#: Verlet skin: the candidate pair list holds every pair closer than a diameter plus this margin,
#: and is rebuilt as soon as any body has moved half of it since the last build. The skin sets
#: only the speed, never the result: contacts are always within a diameter, and the list keeps
#: them in the same (i, j) order. 0.03 m was the fastest of 0.015 to 0.05 under both profiles
#: (fewer candidate pairs per pass against more rebuilds).
SKIN_M = 0.03


@kernel()
def init_trial(wp, wi, rng, target, fs, ist, tc):
    """Place target and robots and draw the wheel biases from the trial's world stream."""
    n = wi[WI_ROBOTS]
    x, y, c, s = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    place_trial(wp, wi, rng, x, y, c, s, target)
    bias = np.empty((n, 2))
    draw_biases(wp, rng, bias)
    fs[:, :] = 0.0
    for i in range(n):
        fs[F_X, i], fs[F_Y, i], fs[F_C, i], fs[F_S, i] = x[i], y[i], c[i], s[i]
        fs[F_BIAS_L, i], fs[F_BIAS_R, i] = bias[i, 0], bias[i, 1]
        ist[I_MODE, i] = STOP
        ist[I_LAST_MODE, i] = -1
        ist[I_STAMP, i] = 0
        ist[I_PINNED, i] = 0
        ist[I_FOUND, i] = -1
    tc[T_STEP] = 0
    tc[T_NPAIRS] = -1
    tc[T_BEACON_KT] = 0
    tc[T_NFOUND] = 0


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
def motion_constants(vl, vr, dt, base):
    """Exact differential-drive motion over one step with these wheel speeds: the rotation by
    w*dt (cos, sin), half of it (cos, sin) and the chord travelled by the reference point."""
    half = 0.5 * (vr - vl) / base * dt
    if abs(half) < 0.25:
        sinc, ch = _half_angle_series(half * half)
        sh = half * sinc
    else:
        sinc = np.sin(half) / half
        ch, sh = np.cos(half), np.sin(half)
    # the full-step rotation by the double-angle formulas
    return (ch * ch - sh * sh, 2.0 * sh * ch, ch, sh, 0.5 * (vl + vr) * dt * sinc)


@kernel(borrows=True)
def jittered_motion_constants(w, jz, jitter, dt, base, f, n):
    """motion_constants of robots 0..n-1 at once, for wheel speeds w[i] (left), w[ROW + i]
    (right) times the step's factors 1 + jitter * jz[i], jz[n + i], into f's rows F_RCOS ...
    F_CHORD (rotation cos, sin, half-rotation cos, sin, chord), and the half angle into F_HALF.
    f and w are flat views of fs and of advance's wheel speeds, rows of ROW entries (flat views
    made once per advance call: a reshape in here, every step, cost a library call each); jz
    holds the 2n normals normal_pairs fills, left wheels then right (as a strided view of longer
    rows it made normal_pairs' own loop slower than the constants loop gained).

    The same operations as motion_constants, in a loop without branches that the compiler
    vectorises across robots (the constants are some 50 floating-point operations a
    robot, redone every step); the rare robot with |half| >= 0.25 is then redone by
    motion_constants itself, so every value is the one it returns."""
    for i in range(n):
        vl = w[i] * (1.0 + jitter * jz[i])
        vr = w[ROW + i] * (1.0 + jitter * jz[n + i])
        half = 0.5 * (vr - vl) / base * dt
        sinc, ch = _half_angle_series(half * half)
        sh = half * sinc
        f[F_RCOS * ROW + i] = ch * ch - sh * sh
        f[F_RSIN * ROW + i] = 2.0 * sh * ch
        f[F_HCOS * ROW + i] = ch
        f[F_HSIN * ROW + i] = sh
        f[F_CHORD * ROW + i] = 0.5 * (vl + vr) * dt * sinc
        f[F_HALF * ROW + i] = half
    for i in range(n):
        if not abs(f[F_HALF * ROW + i]) < 0.25:
            vl = w[i] * (1.0 + jitter * jz[i])
            vr = w[ROW + i] * (1.0 + jitter * jz[n + i])
            (f[F_RCOS * ROW + i], f[F_RSIN * ROW + i], f[F_HCOS * ROW + i], f[F_HSIN * ROW + i],
             f[F_CHORD * ROW + i]) = motion_constants(vl, vr, dt, base)


@kernel(borrows=True)
def move_bodies(f, g, n, off, wall2, obstacle, tx, ty, reach2):
    """One step of differential-drive motion for robots 0..n-1 from the motion constants in
    f (a flat view of fs); a stopped robot keeps its pose exactly. Marks (I_PINNED, I_STAMP in
    g, a flat view of ist) each body that ends outside the wall or inside an obstacle target.

    Selects rather than branches, on flat rows at constant distances: the compiler vectorises
    it across robots."""
    for i in range(n):
        m = g[I_MODE * ROW + i]
        moving = m != STOP
        g[I_LAST_MODE * ROW + i] = m
        x, y = f[F_X * ROW + i], f[F_Y * ROW + i]
        ci, si = f[F_C * ROW + i], f[F_S * ROW + i]
        rc, rs = f[F_RCOS * ROW + i], f[F_RSIN * ROW + i]
        hc, hs = f[F_HCOS * ROW + i], f[F_HSIN * ROW + i]
        chord = f[F_CHORD * ROW + i]
        f[F_PBX * ROW + i] = x + off * ci
        f[F_PBY * ROW + i] = y + off * si
        mx = x + chord * (ci * hc - si * hs)
        my = y + chord * (si * hc + ci * hs)
        nc = ci * rc - si * rs
        ns = si * rc + ci * rs
        # keep the heading a unit vector (rounding drift over 10^5 rotations)
        norm = 1.5 - 0.5 * (nc * nc + ns * ns)
        nc, ns = nc * norm, ns * norm
        x, y = (mx, my) if moving else (x, y)
        ci, si = (nc, ns) if moving else (ci, si)
        f[F_X * ROW + i], f[F_Y * ROW + i] = x, y
        f[F_C * ROW + i], f[F_S * ROW + i] = ci, si
        bxi = x + off * ci
        byi = y + off * si
        f[F_BX * ROW + i], f[F_BY * ROW + i] = bxi, byi
        ox, oy = bxi - tx, byi - ty
        held = (bxi * bxi + byi * byi > wall2) | (obstacle & (ox * ox + oy * oy < reach2))
        g[I_PINNED * ROW + i] = held
        g[I_STAMP * ROW + i] = held


@kernel(borrows=True)
def reference_points(f, g, n, off):
    """The reference point of every body (of robots 0..n-1) that contacts moved this step
    (I_STAMP > 0), from its body centre; selects on the flat views f, g of fs, ist, vectorised
    like move_bodies."""
    for i in range(n):
        moved = g[I_STAMP * ROW + i] > 0
        x, y = f[F_X * ROW + i], f[F_Y * ROW + i]
        px = f[F_BX * ROW + i] - off * f[F_C * ROW + i]
        py = f[F_BY * ROW + i] - off * f[F_S * ROW + i]
        f[F_X * ROW + i], f[F_Y * ROW + i] = (px, py) if moved else (x, y)


@kernel()
def _contain(bxi, byi, pbx, pby, tx, ty, obstacle, reach, wall, mu):
    """Body centre moved out of the target obstacle and back inside the wall.

    With mu > 0 the wall has Coulomb friction: the projection onto the wall pushes with a normal
    displacement (the penetration), and friction takes back up to mu times that much of the
    tangential displacement since the step started at (pbx, pby). Sliding at an angle a to the
    wall thus keeps 1 - mu * tan(a) of the tangential motion, and stops for tan(a) >= 1 / mu.
    """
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
        r = np.sqrt(r2)
        nx, ny = bxi / r, byi / r
        bxi, byi = nx * wall, ny * wall
        if mu > 0.0:
            slide = (bxi - pbx) * -ny + (byi - pby) * nx
            cut = min(abs(slide), mu * (r - wall))
            cut = cut if slide > 0.0 else -cut
            bxi, byi = bxi + cut * ny, byi - cut * nx
            k = wall / np.sqrt(bxi * bxi + byi * byi)  # back onto the circle from its tangent
            bxi, byi = bxi * k, byi * k
    return bxi, byi


@kernel()
def _held_normal(bxi, byi, tx, ty, obstacle, reach, wall):
    """Unit normal of what holds a body: the target obstacle it touches, else the wall."""
    if obstacle:
        dx, dy = bxi - tx, byi - ty
        d2 = dx * dx + dy * dy
        if d2 < (reach * (1.0 + 1e-9)) ** 2 and d2 > 0.0:
            d = np.sqrt(d2)
            return dx / d, dy / d
    r = max(np.sqrt(bxi * bxi + byi * byi), 1e-300)
    return bxi / r, byi / r


@kernel()
def _rebuild_pairs(fs, n, reach, pairs):
    count = 0
    for i in range(n):
        fs[F_ANCHOR_X, i], fs[F_ANCHOR_Y, i] = fs[F_BX, i], fs[F_BY, i]
    for i in range(n - 1):
        for j in range(i + 1, n):
            dx, dy = fs[F_BX, j] - fs[F_BX, i], fs[F_BY, j] - fs[F_BY, i]
            if dx * dx + dy * dy < reach * reach:
                pairs[count, 0], pairs[count, 1] = i, j
                count += 1
    return count


@kernel()
def advance(wp, wi, rng, target, fs, ist, pairs, tc, n_steps, external, kind, cf, ct, cs, crng,
            bn_state, bn_next, inputs, neg, k, gates, left_fold, scratch):
    """Advance the trial by up to n_steps steps (never past its end; with wi[WI_EARLY_END], the
    end comes as soon as every robot has found the target, as the authors' loop function ends
    an experiment: nothing after it can change a first passage record).

    Each step: (1) controllers give a motor mode per robot, unless `external`, where the caller
    has put the modes in ist[I_MODE] (the ROS lockstep); (2) motion; (3) contacts;
    (4) detection of the target.

    Motion is exact differential drive over the step; its constants are recomputed on a mode
    change, or every step for all robots at once when the profile jitters wheel speeds.

    Contacts are resolved by projection, in Gauss-Seidel passes over a Verlet list of candidate
    pairs: every body is first kept inside the wall (and out of an obstacle target); the first
    pass checks every candidate pair, later passes only pairs with a body moved since. Contacts
    have Coulomb friction on displacements (position-based): a projection that removes a
    penetration depth d may also take back up to mu * d of the displacement across the contact
    normal made since the step began. At the wall (wall_friction_coefficient) that slows a
    robot sliding along it; between robots (robot_friction_coefficient) it holds the slip
    between the touching bodies, so that the two share the pusher's motion and move together
    instead of glancing off. Two free bodies share a correction equally (equal masses and equal
    motor forces: a pushed, stopped robot and its pusher move at half speed); a body held by the
    wall or the target moves only along it, the other takes the rest. Each correction is
    followed by containment, so no robot ever ends a step outside the arena. Contacts never
    turn a robot: they move its body, never its heading.
    """
    if fs.shape[1] != ROW or ist.shape[1] != ROW:
        raise ValueError("fs and ist need rows of ROW entries")
    n = wi[WI_ROBOTS]
    jitter = wp[WP_FACTOR_SD]
    rb = wp[WP_BODY_R]
    off = wp[WP_BODY_OFF]
    diam = 2.0 * rb
    diam2 = diam * diam
    wall = wp[WP_ARENA_R] - rb
    wall2 = wall * wall
    obstacle = wi[WI_TARGET_OBST] != 0
    reach = rb + wp[WP_OBST_R]
    reach2 = reach * reach
    tx, ty = target[0], target[1]
    half_skin2 = 0.25 * SKIN_M * SKIN_M
    beacon = wi[WI_DETECT] != 0
    det2 = wp[WP_DET_RANGE] * wp[WP_DET_RANGE]
    # beyond this distance no robot hears the beacon: normal() never exceeds NORMAL_MAX in size
    hear = wp[WP_DET_RANGE] + abs(wp[WP_DET_NOISE]) * NORMAL_MAX
    hear2 = hear * hear * (1.0 + 1e-12)
    iterations = wi[WI_COLL_ITERS]
    mu_wall, mu_robot = wp[WP_WALL_MU], wp[WP_ROBOT_MU]
    kt_num, kt_den = wi[WI_KT_NUM], wi[WI_KT_DEN]
    v, turn_v, dt, base = wp[WP_V], wp[WP_TURN_V], wp[WP_DT], wp[WP_WHEEL_BASE]
    next_due = -1
    jz = np.empty(2 * n)  # the step's wheel-speed jitter normals: left wheels, then right
    # each robot's wheel speeds (left, right), set on a mode change; with jitter every step
    # needs them, so a robot whose mode carries over from an earlier call gets them now
    wv = np.zeros((2, ROW))
    # flat views for the vectorised per-robot loops, made once per call (a reshape is a call
    # into numba's library, too dear to make in each of them every step)
    f, g, w = fs.reshape(-1), ist.reshape(-1), wv.reshape(-1)
    if jitter > 0.0:
        for i in range(n):
            if ist[I_LAST_MODE, i] >= 0:  # a robot whose mode stays needs its speeds now
                wv[0, i], wv[1, i] = wheel_speeds(ist[I_LAST_MODE, i], fs[F_BIAS_L, i],
                                                  fs[F_BIAS_R, i], v, turn_v)
    for _ in range(n_steps):
        step = tc[T_STEP]
        if step >= wi[WI_STEPS]:
            break
        kt = kilo_ticks(step, kt_num, kt_den)
        # (1) controllers: a robot mid-segment keeps its mode; none is due before next_due
        if not external and kt >= next_due:
            next_due = np.int64(1) << 62
            for r in range(n):
                if kt >= cs[r, CS_DUE]:
                    ist[I_MODE, r] = controller_tick(r, kt, kind, cf, ct, cs, crng, bn_state,
                                                     bn_next, inputs, neg, k, gates, left_fold,
                                                     scratch)
                next_due = min(next_due, cs[r, CS_DUE])
        # (2) motion constants: the wheel speeds on a mode change; their constants then too, or
        # (jitter) every step for all robots
        for i in range(n):
            m = ist[I_MODE, i]
            if m != ist[I_LAST_MODE, i]:
                wv[0, i], wv[1, i] = wheel_speeds(m, fs[F_BIAS_L, i], fs[F_BIAS_R, i], v, turn_v)
                if not jitter > 0.0:
                    (fs[F_RCOS, i], fs[F_RSIN, i], fs[F_HCOS, i], fs[F_HSIN, i],
                     fs[F_CHORD, i]) = motion_constants(wv[0, i], wv[1, i], dt, base)
        if jitter > 0.0:
            normal_pairs(rng, 0, jz)
            jittered_motion_constants(w, jz, jitter, dt, base, f, n)
        # (2) motion; a body outside the wall or in the target obstacle is marked held
        move_bodies(f, g, n, off, wall2, obstacle, tx, ty, reach2)
        # (3a) containment of each held body
        any_moved = False
        for i in range(n):
            if ist[I_PINNED, i]:
                fs[F_BX, i], fs[F_BY, i] = _contain(fs[F_BX, i], fs[F_BY, i], fs[F_PBX, i],
                                                    fs[F_PBY, i], tx, ty, obstacle, reach, wall,
                                                    mu_wall)
                any_moved = True
        # has any body moved half the skin since the pair list was built? (an or of
        # comparisons, not a max of squares: it vectorises, and it is the same test)
        stale = tc[T_NPAIRS] < 0
        if not stale:
            for i in range(n):
                dx = f[F_BX * ROW + i] - f[F_ANCHOR_X * ROW + i]
                dy = f[F_BY * ROW + i] - f[F_ANCHOR_Y * ROW + i]
                stale |= dx * dx + dy * dy > half_skin2
        # (3b) pairwise contacts
        if stale:
            tc[T_NPAIRS] = _rebuild_pairs(fs, n, diam + SKIN_M, pairs)
        m_pairs = tc[T_NPAIRS]
        p = 1
        while p <= iterations and (any_moved or p == 1):
            any_moved = False
            for q in range(m_pairs):
                # unsigned, so that indexing by them needs no negative-index wraparound
                i, j = np.uint64(pairs[q, 0]), np.uint64(pairs[q, 1])
                if p > 1 and ist[I_STAMP, i] < p - 1 and ist[I_STAMP, j] < p - 1:
                    continue  # neither body moved since this pair was last checked
                dx, dy = fs[F_BX, j] - fs[F_BX, i], fs[F_BY, j] - fs[F_BY, i]
                d2 = dx * dx + dy * dy
                if d2 < diam2:
                    d = np.sqrt(d2)
                    nx, ny = (dx / d, dy / d) if d > 1e-12 else (1.0, 0.0)
                    depth = diam - d
                    # slip: j's displacement relative to i since the step began, across the
                    # centre line; friction holds up to mu * depth of it (Coulomb)
                    slip = ((fs[F_BX, j] - fs[F_PBX, j] - fs[F_BX, i] + fs[F_PBX, i]) * -ny
                            + (fs[F_BY, j] - fs[F_PBY, j] - fs[F_BY, i] + fs[F_PBY, i]) * nx)
                    hold = min(abs(slip), mu_robot * depth)
                    hold = hold if slip > 0.0 else -hold
                    # (gx, gy): the change of B_j - B_i that ends the overlap and the held slip
                    gx, gy = depth * nx + hold * ny, depth * ny - hold * nx
                    # a free body takes half; a body held by the wall or target moves only
                    # along it (the least total displacement that satisfies the contact)
                    wx, wy = 0.5 * gx, 0.5 * gy
                    pin_i, pin_j = ist[I_PINNED, i], ist[I_PINNED, j]
                    if pin_i != pin_j:
                        h = i if pin_i else j
                        mx, my = _held_normal(fs[F_BX, h], fs[F_BY, h], tx, ty, obstacle, reach,
                                              wall)
                        gm = gx * mx + gy * my
                        wx, wy = 0.5 * (gx - gm * mx), 0.5 * (gy - gm * my)
                        if pin_i:
                            wx, wy = gx - wx, gy - wy
                    # i moves by (wx, wy) - g, j by (wx, wy)
                    ux, uy = fs[F_BX, i] + wx - gx, fs[F_BY, i] + wy - gy
                    vx, vy = fs[F_BX, j] + wx, fs[F_BY, j] + wy
                    fs[F_BX, i], fs[F_BY, i] = _contain(ux, uy, 0.0, 0.0, tx, ty, obstacle,
                                                        reach, wall, 0.0)
                    fs[F_BX, j], fs[F_BY, j] = _contain(vx, vy, 0.0, 0.0, tx, ty, obstacle,
                                                        reach, wall, 0.0)
                    if fs[F_BX, i] != ux or fs[F_BY, i] != uy:
                        ist[I_PINNED, i] = 1
                    if fs[F_BX, j] != vx or fs[F_BY, j] != vy:
                        ist[I_PINNED, j] = 1
                    ist[I_STAMP, i] = p
                    ist[I_STAMP, j] = p
                    any_moved = True
            p += 1
        # (4) detection, after the step
        done = step + 1
        tc[T_STEP] = done
        reference_points(f, g, n, off)
        if not beacon:
            hits = 0
            for i in range(n):
                dx, dy = fs[F_X, i] - tx, fs[F_Y, i] - ty
                found = ist[I_FOUND, i]
                hit = (found < 0) & (dx * dx + dy * dy <= det2)
                ist[I_FOUND, i] = done if hit else found
                hits += hit
            tc[T_NFOUND] += hits
        if beacon:
            kt_done = kilo_ticks(done, kt_num, kt_den)
            if kt_done > tc[T_BEACON_KT] + wi[WI_BEACON_PERIOD]:
                # the target transmits; each robot hears it if its noisy distance is in range
                tc[T_BEACON_KT] = kt_done
                for i in range(n):
                    dx, dy = fs[F_X, i] - tx, fs[F_Y, i] - ty
                    if ist[I_FOUND, i] >= 0 or dx * dx + dy * dy > hear2:
                        # found already, or too far to hear it whatever the noise: the robot
                        # still takes its normal's draws from the stream (the others' noise
                        # stays what it was), unused
                        skip_normal(rng, 0)
                        continue
                    noisy = np.sqrt(dx * dx + dy * dy) + wp[WP_DET_NOISE] * normal(rng, 0)
                    if noisy <= wp[WP_DET_RANGE]:
                        ist[I_FOUND, i] = done
                        tc[T_NFOUND] += 1
        if wi[WI_EARLY_END] != 0 and tc[T_NFOUND] >= n:
            break


def new_trial_arrays(n_robots: int):
    """(rng, target, fs, ist, pairs, tc) for one trial of n_robots."""
    return (np.zeros(1, np.uint64), np.zeros(2), np.zeros((F_SIZE, ROW)),
            np.zeros((I_SIZE, ROW), np.int64),
            np.zeros((max(n_robots * (n_robots - 1) // 2, 1), 2), np.int64),
            np.zeros(T_SIZE, np.int64))


class TrialWorld:
    """One trial's world, stepped from Python with externally given motor modes.

    This is the simulator node's lockstep mode. It runs the batch engine's own kernel, one step
    per call, so the same seed gives the same trajectories and first passage times.
    """

    def __init__(self, cfg: WorldConfig, seed: int, evaluation: int, trial: int):
        from kilobot_sim.rng import STREAM_WORLD, WORLD, stream_seed

        self.cfg = cfg
        self.wp, self.wi = pack_world(cfg)
        self.rng, self.target, self.fs, self.ist, self.pairs, self.tc = new_trial_arrays(cfg.robots)
        self.rng[0] = stream_seed(seed, evaluation, trial, WORLD, STREAM_WORLD)
        init_trial(self.wp, self.wi, self.rng, self.target, self.fs, self.ist, self.tc)
        # advance() with external modes never calls a controller: placeholder arrays
        from kilobot_controllers import kernels as K
        from kilobot_controllers.specs import NO_NETWORK

        inputs, neg, k, gates, left_fold = NO_NETWORK
        self._no_controller = (K.KIND_LMCRW, np.zeros(2), np.zeros(K.CT_SIZE),
                               np.zeros((1, K.CS_SIZE), np.int64), np.zeros(1, np.uint64),
                               np.zeros((1, 1), np.uint8), np.zeros(1, np.uint8), inputs, neg, k,
                               gates, left_fold, np.zeros(2, np.uint8))

    def step(self, modes) -> None:
        modes = np.asarray(modes, dtype=np.int64)
        if modes.shape != (self.cfg.robots,):
            raise ValueError(f"expected modes of shape ({self.cfg.robots},), got {modes.shape}")
        if self.done:
            raise RuntimeError("the trial has ended")
        self.ist[I_MODE, :self.cfg.robots] = modes
        advance(self.wp, self.wi, self.rng, self.target, self.fs, self.ist, self.pairs, self.tc,
                1, True, *self._no_controller)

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


def body_centres(cfg: WorldConfig, poses: np.ndarray) -> np.ndarray:
    """(..., 2) body centres of (..., 3) reference-point poses."""
    off = cfg.body_offset_m
    return np.stack([poses[..., 0] + off * np.cos(poses[..., 2]),
                     poses[..., 1] + off * np.sin(poses[..., 2])], axis=-1)
