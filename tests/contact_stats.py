"""Contact statistics of whole trials, as `argos-contact-probes/argos_lmcrw_contact_summary.csv`
and `argos_mobility_in_contact.csv` give them for ARGoS: from per-step poses, the fraction of
robot-time touching another robot (body centres closer than 2r + 1 mm) and the wall (body centre
beyond R - r - 1 mm), the mean length of a pair's contact episode, and the mean body-centre
speed (cm/s) while free, touching a robot, the wall, or both (the state at each step's end)."""
from __future__ import annotations

import numpy as np

from kilobot_sim import trajectories
from kilobot_sim.world import body_centres

TOUCH_M = 0.001


def trial_contacts(cfg, spec, seed: int, trial: int, initial_states=None) -> dict:
    rec = trajectories.record(cfg, spec, seed, trial, every=1, initial_states=initial_states)
    c = body_centres(cfg, rec.poses)                      # (steps + 1, robots, 2)
    n = c.shape[1]
    d = np.linalg.norm(c[:, :, None, :] - c[:, None, :, :], axis=-1)
    d[:, np.arange(n), np.arange(n)] = np.inf
    pair = d < 2 * cfg.body_radius_m + TOUCH_M            # (steps + 1, robots, robots)
    robot = pair.any(axis=2)
    wall = np.linalg.norm(c, axis=-1) > cfg.arena_radius_m - cfg.body_radius_m - TOUCH_M
    speed = np.linalg.norm(np.diff(c, axis=0), axis=-1) / cfg.step_s * 100  # cm/s, per step
    r_end, w_end = robot[1:], wall[1:]
    iu = np.triu_indices(n, 1)
    episodes = []
    for i, j in zip(*iu):
        on = pair[:, i, j].astype(np.int8)
        edges = np.diff(np.concatenate([[0], on, [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        episodes.extend((ends - starts) * cfg.step_s)
    return dict(robot=robot[1:].mean(), wall=wall[1:].mean(),
                episodes=np.array(episodes),
                speed_free=speed[~r_end & ~w_end], speed_robot=speed[r_end],
                speed_wall=speed[w_end & ~r_end], speed_both=speed[r_end & w_end],
                found=int((rec.first_passage_steps >= 0).sum()))


def contact_summary(cfg, spec, seed: int, trials: int, initial_states=None) -> dict:
    per = [trial_contacts(cfg, spec, seed, t, initial_states) for t in range(trials)]
    cat = lambda k: np.concatenate([p[k] for p in per])  # noqa: E731
    return dict(frac_robot_contact=float(np.mean([p["robot"] for p in per])),
                frac_wall=float(np.mean([p["wall"] for p in per])),
                pair_episode_mean_s=float(cat("episodes").mean()),
                speed_free_cm_s=float(cat("speed_free").mean()),
                speed_robot_contact_cm_s=float(cat("speed_robot").mean()),
                speed_wall_cm_s=float(cat("speed_wall").mean()),
                speed_robot_and_wall_cm_s=float(cat("speed_both").mean()),
                found=float(np.mean([p["found"] for p in per])) / cfg.robots)
