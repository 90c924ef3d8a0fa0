"""The ARGoS contact probes (../shared/reference/argos-contact-probes) run three ways: ARGoS's own
logs, pymunk (Chipmunk 2D, the engine inside ARGoS's dynamics2d) built with ARGoS's constants as
an oracle, and this project's contact solver. Each scenario gives robots' start poses (body
centres), open-loop modes and an optional wall; the bias scenarios are driven by each robot's
own wheel speeds, read off its free-running ARGoS log.

The metrics are those of `argos_probe_summary.csv` (recomputed from ARGoS's logs, they give its
every value): from the first tick in robot contact (groups 1 and 4; otherwise from the start) over
the scenario's window, each robot's body-centre displacement, heading change, time in robot
contact (centre distance < 2r + 1 mm), first separation, time on the wall.
"""
from __future__ import annotations

import csv
import importlib.util
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

PROBES = Path(__file__).resolve().parents[2] / "shared" / "reference" / "argos-contact-probes"
TICK_S = 0.1
V, TURN, BASE = 0.01, math.pi / 4, 0.025   # the probes' ideal actuator
WALL_FACE_M = 0.47                          # the authors' arena: inner face of the wall boxes


@lru_cache(maxsize=1)
def scenarios() -> list[dict]:
    spec = importlib.util.spec_from_file_location("argos_probe_scenarios", PROBES / "scenarios.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return [s for s in module.scenarios() if s["group"] != "4_bias_free"]


def argos_log(name: str) -> dict[str, np.ndarray]:
    """Per robot: (ticks + 1, 3) reference-point poses x, y, yaw from ARGoS."""
    rows: dict[str, list] = {}
    with open(PROBES / "argos_logs" / f"{name}.csv") as f:
        for row in csv.DictReader(f):
            rows.setdefault(row["id"], []).append((float(row["x"]), float(row["y"]), float(row["yaw"])))
    return {k: np.array(v) for k, v in rows.items()}


@lru_cache(maxsize=1)
def argos_summary() -> dict[tuple[str, str], dict[str, float]]:
    with open(PROBES / "argos_probe_summary.csv") as f:
        return {(r["scenario"], r["robot"]): {k: float(v) for k, v in r.items()
                                              if k not in ("scenario", "group", "robot", "mode")}
                for r in csv.DictReader(f)}


def body_centres(poses: np.ndarray, offset: float) -> np.ndarray:
    return np.stack([poses[:, 0] + offset * np.cos(poses[:, 2]),
                     poses[:, 1] + offset * np.sin(poses[:, 2])], axis=1)


def window_s(s: dict) -> float:
    if "window" in s:
        return s["window"]
    if s["group"].startswith("5"):
        return 20.0
    return s["duration_s"] - (2.0 if s["group"].startswith("1") else 0.0)


def metrics(s: dict, traj: dict[str, np.ndarray], radius: float = 0.0165,
            offset: float = 0.0092) -> dict[str, dict[str, float]]:
    ids = [r[0] for r in s["robots"]]
    c = {k: body_centres(traj[k], offset) for k in ids}
    ticks = len(c[ids[0]])
    contact = {}
    for k in ids:
        d = np.full(ticks, np.inf)
        for j in ids:
            if j != k:
                d = np.minimum(d, np.hypot(*(c[k] - c[j]).T))
        contact[k] = d < 2 * radius + 0.001
    touching = np.any([contact[k] for k in ids], axis=0)
    first = int(np.argmax(touching)) if s["group"].startswith(("1", "4")) and touching.any() else 0
    w = slice(first, min(ticks, first + int(round(window_s(s) / TICK_S)) + 1))
    out = {}
    for k in ids:
        cc = c[k][w]
        yaw = np.unwrap(traj[k][w, 2])
        apart = np.flatnonzero(~contact[k][w])
        on_wall = (np.hypot(*cc.T) > WALL_FACE_M - radius - 0.001 if s.get("arena")
                   else np.zeros(len(cc), bool))
        out[k] = dict(t_contact_s=first * TICK_S, dx_cm=100 * (cc[-1, 0] - cc[0, 0]),
                      dy_cm=100 * (cc[-1, 1] - cc[0, 1]),
                      dtheta_deg=math.degrees(yaw[-1] - yaw[0]),
                      robot_contact_s=contact[k][w].sum() * TICK_S,
                      first_separation_s=apart[0] * TICK_S if len(apart) else math.nan,
                      wall_contact_s=on_wall.sum() * TICK_S)
    return out


def mode_drive(mode: str, t: float) -> tuple[float, float]:
    """(linear, angular) velocity of an open-loop mode at time t."""
    if mode in ("sleft", "sright"):
        mode = "straight" if t < 5.0 else mode[1:]
    if mode == "straight":
        return V, 0.0
    if mode == "stop":
        return 0.0, 0.0
    return 0.5 * TURN * BASE, TURN if mode == "left" else -TURN


def free_drive(name: str, ids) -> dict[str, list[tuple[float, float]]]:
    """Each robot's per-tick (linear, angular) drive that reproduces its free ARGoS log under the
    servo model: a tick's first physics step moves with the last tick's velocity, the other
    nine with this tick's."""
    log = argos_log(name)
    out = {}
    for k in ids:
        p = log[k]
        vx0 = vy0 = w0 = 0.0
        drive = []
        for t in range(len(p) - 1):
            da = (p[t + 1, 2] - p[t, 2] + math.pi) % (2 * math.pi) - math.pi
            w = (da / 0.01 - w0) / 9
            vx = ((p[t + 1, 0] - p[t, 0]) / 0.01 - vx0) / 9
            vy = ((p[t + 1, 1] - p[t, 1]) / 0.01 - vy0) / 9
            drive.append((vx * math.cos(p[t, 2]) + vy * math.sin(p[t, 2]), w))
            vx0, vy0, w0 = vx, vy, w
        out[k] = drive
    return out


def drives(s: dict):
    """A function (robot index, tick) -> (linear, angular) for scenario s."""
    ids = [r[0] for r in s["robots"]]
    if s["group"].startswith("4"):
        table = free_drive(s["name"] + "_free", ids)
    elif s["group"].startswith("5"):
        table = free_drive(s["free"], ids)
    else:
        return lambda i, t: mode_drive(s["robots"][i][1], t * TICK_S)
    return lambda i, t: table[ids[i]][t]


def start_poses(s: dict, offset: float = 0.0092) -> np.ndarray:
    """(robots, 3) reference-point poses from the scenario's body centres and headings."""
    out = []
    for _, _, x, y, th in s["robots"]:
        a = math.radians(th)
        out.append((x - offset * math.cos(a), y - offset * math.sin(a), a))
    return np.array(out)


# ---- the oracle: pymunk with ARGoS's constants --------------------------------------------------
def pymunk_run(s: dict, wall: str = "boxes") -> dict[str, np.ndarray]:
    """The scenario in pymunk. wall="boxes": the authors' 50 wall boxes, 1 cm thick, inner faces
    0.47 m from the centre, as ARGoS has them (the argos profile's wall); wall="circle": the
    circle of that radius as 720 static segments (within 0.01 mm of it)."""
    import pymunk

    space = pymunk.Space()
    space.iterations = 10
    space.collision_slop = 0.1
    bodies, controls = [], []
    for (x, y, a) in start_poses(s):
        body = pymunk.Body(0.01, 6.29e-6)
        body.position, body.angle = (x, y), a
        shape = pymunk.Circle(body, 0.0165, (0.0092, 0))
        shape.friction, shape.elasticity = 2.5, 0.0
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        pivot = pymunk.PivotJoint(body, control, (0, 0), (0, 0))
        pivot.max_bias, pivot.max_force = 0.0, 0.001
        gear = pymunk.GearJoint(body, control, 0.0, 1.0)
        gear.max_bias, gear.max_force = 0.0, 0.001
        space.add(body, shape, control, pivot, gear)
        bodies.append(body)
        controls.append(control)
    if s.get("arena") and wall == "circle":
        corners = [(WALL_FACE_M * math.cos(2 * math.pi * i / 720),
                    WALL_FACE_M * math.sin(2 * math.pi * i / 720)) for i in range(721)]
        for a, b in zip(corners[:-1], corners[1:]):
            segment = pymunk.Segment(space.static_body, a, b, 0.0)
            segment.friction, segment.elasticity = 0.1, 0.0
            space.add(segment)
    elif s.get("arena"):
        length = 2 * WALL_FACE_M * math.tan(math.pi / 50)  # they tile the 50-gon
        for i in range(50):
            phi = 2 * math.pi * i / 50
            wall = pymunk.Body(body_type=pymunk.Body.STATIC)
            wall.position, wall.angle = (0.475 * math.cos(phi), 0.475 * math.sin(phi)), phi
            box = pymunk.Poly.create_box(wall, (0.01, length))
            box.friction, box.elasticity = 0.1, 0.0
            space.add(wall, box)
    drive = drives(s)
    ids = [r[0] for r in s["robots"]]
    traj = {k: [(b.position.x, b.position.y, b.angle)] for k, b in zip(ids, bodies)}
    for t in range(int(round(s["duration_s"] / TICK_S))):
        for i, (body, control) in enumerate(zip(bodies, controls)):
            lin, ang = drive(i, t)
            control.velocity = (lin * math.cos(body.angle), lin * math.sin(body.angle))
            control.angular_velocity = ang
        for _ in range(10):
            space.step(TICK_S / 10)
        for k, b in zip(ids, bodies):
            traj[k].append((b.position.x, b.position.y, b.angle))
    return {k: np.array(v) for k, v in traj.items()}


# ---- this project's solver ----------------------------------------------------------------------
def solver_run(s: dict, drive=None, **overrides) -> dict[str, np.ndarray]:
    """The scenario in the project's physics kernel (world.physics_step), with the argos
    profile's constants; no target ring, and no wall unless the scenario has one. `drive`
    replaces the scenario's (robot index, tick) -> (linear, angular)."""
    from kilobot_sim import world as W
    from kilobot_sim.config import load_profile

    n = len(s["robots"])
    cfg = load_profile("argos", robots=max(n, 2), **overrides)
    wp, wi = W.pack_world(cfg)
    wi[W.WI_ROBOTS] = n
    wi[W.WI_TARGET_OBST] = 0
    if not s.get("arena"):
        wp[W.WP_ARENA_R] = 1e3
    else:
        wp[W.WP_ARENA_R] = WALL_FACE_M
    rng, target, fs, ist, pairs, arb, tc = W.new_trial_arrays(n)
    target[:] = 1e3
    poses = start_poses(s, cfg.body_offset_m)
    fs[:] = 0.0
    fs[W.F_X, :n], fs[W.F_Y, :n] = poses[:, 0], poses[:, 1]
    fs[W.F_C, :n], fs[W.F_S, :n] = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    fs[W.F_BX, :n] = fs[W.F_X, :n] + cfg.body_offset_m * fs[W.F_C, :n]
    fs[W.F_BY, :n] = fs[W.F_Y, :n] + cfg.body_offset_m * fs[W.F_S, :n]
    ist[:] = 0
    ist[W.I_WALL_STAMP, :], ist[W.I_RING_STAMP, :] = W.NEVER, W.NEVER
    arb[W.A_STAMP, :] = W.NEVER
    tc[:] = 0
    tc[W.T_NPAIRS] = -1
    scratch = W.physics_scratch(wp, n, pairs.shape[0])
    drive = drive or drives(s)
    ids = [r[0] for r in s["robots"]]
    traj = {k: [W.poses_of(fs, n)[i]] for i, k in enumerate(ids)}
    for t in range(int(round(s["duration_s"] / TICK_S))):
        for i in range(n):
            lin, ang = drive(i, t)
            fs[W.F_TVX, i], fs[W.F_TVY, i] = lin * fs[W.F_C, i], lin * fs[W.F_S, i]
            fs[W.F_TW, i] = ang
        W.physics_step(wp, wi, target, fs, ist, pairs, arb, tc, fs.reshape(-1), ist.reshape(-1),
                       *scratch)
        p = W.poses_of(fs, n)
        for i, k in enumerate(ids):
            traj[k].append(p[i])
    return {k: np.array(v) for k, v in traj.items()}
