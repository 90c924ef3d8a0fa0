"""Trajectories: one trial drawn, a coverage heatmap over many, and an animation.

Poses are recorded every k steps from the engine's own step kernel (`world.advance`, called for k
steps at a time, with the controller arrays built as `engine.run_trial` builds them), so trial k
of a seed is the same trial that `evaluate` and every study simulate: the same first passage
times and the same final poses.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from kilobot_sim import world as W
from kilobot_sim.config import WorldConfig, check_int


@dataclasses.dataclass
class Trajectory:
    """Poses of one trial every `every` steps: poses[i] is after step i * every (the last one is
    after the final step)."""

    steps: np.ndarray  # (F,) step index of each frame
    poses: np.ndarray  # (F, R, 3) reference point x, y (m) and heading (rad)
    target: np.ndarray  # (2,)
    first_passage_steps: np.ndarray  # (R,) -1 = not found
    step_s: float

    def found_poses(self) -> np.ndarray:
        """(R, 2) where each robot was at the first frame at or after its first passage (nan if
        it never found the target)."""
        out = np.full((self.poses.shape[1], 2), np.nan)
        for r, s in enumerate(self.first_passage_steps):
            if s >= 0:
                i = min(int(np.searchsorted(self.steps, s)), len(self.steps) - 1)
                out[r] = self.poses[i, r, :2]
        return out


def record(cfg: WorldConfig, spec, seed: int, trial: int, evaluation: int = 0, every: int = 10,
           initial_states: np.ndarray | None = None, progress=None) -> Trajectory:
    """Run one trial with the engine's kernel, keeping the poses every `every` steps;
    progress(steps), if given, is called with the steps run after each frame."""
    from kilobot_controllers.specs import controllers
    from kilobot_controllers.rng import STREAM_WORLD, WORLD, stream_seed

    check_int("every", every, 1, allowed="an integer number of steps >= 1")
    n = cfg.robots
    wp, wi = W.pack_world(cfg)
    rng, tgt, fs, ist, pairs, arb, tc = W.new_trial_arrays(n)
    rng[0] = stream_seed(seed, evaluation, trial, WORLD, STREAM_WORLD)
    W.init_trial(wp, wi, rng, tgt, fs, ist, arb, tc)
    # the controllers, as the batch engine builds them (a network file's fixed initial states
    # included)
    ctl = controllers(spec, cfg, seed, evaluation, trial, initial_states)
    frames, steps = [W.poses_of(fs, n)], [0]
    while tc[W.T_STEP] < cfg.n_steps:
        W.advance(wp, wi, rng, tgt, fs, ist, pairs, arb, tc, every, False, ctl)
        frames.append(W.poses_of(fs, n))
        steps.append(int(tc[W.T_STEP]))
        if progress is not None:
            progress(steps[-1] - steps[-2])
    return Trajectory(np.array(steps), np.array(frames), tgt.copy(), ist[W.I_FOUND, :n].copy(),
                      cfg.step_s)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _arena(ax, cfg: WorldConfig, target):
    plt = _plt()
    ax.add_patch(plt.Circle((0, 0), cfg.arena_radius_m, fill=False, color="k", lw=1.2))
    ax.add_patch(plt.Circle(tuple(target), cfg.detection_range_m, color="tab:red", alpha=0.15,
                            label=f"detection range {100 * cfg.detection_range_m:.0f} cm"))
    if cfg.target_is_obstacle:
        ax.add_patch(plt.Circle(tuple(target), cfg.target_obstacle_radius_m, color="tab:red",
                                alpha=0.5))
    ax.plot(*target, marker="*", color="tab:red", ms=12, ls="", label="target")
    r = cfg.arena_radius_m * 1.04
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_trial(cfg: WorldConfig, traj: Trajectory, title: str, path: Path) -> list[Path]:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 6))
    _arena(ax, cfg, traj.target)
    for r in range(traj.poses.shape[1]):
        ax.plot(traj.poses[:, r, 0], traj.poses[:, r, 1], lw=0.5, color=f"C{r % 10}", alpha=0.6)
    ax.plot(traj.poses[0, :, 0], traj.poses[0, :, 1], "o", ms=4, mfc="white", mec="k",
            label="start")
    found = traj.found_poses()
    ax.plot(found[:, 0], found[:, 1], "X", ms=8, color="k",
            label=f"found the target ({int(np.isfinite(found[:, 0]).sum())} of "
                  f"{traj.poses.shape[1]})")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def coverage(cfg: WorldConfig, trajs: list[Trajectory], title: str, path: Path,
             bins: int = 60) -> list[Path]:
    """Occupancy: the fraction of recorded robot poses in each cell, over all trials."""
    plt = _plt()
    xy = np.concatenate([t.poses[1:, :, :2].reshape(-1, 2) for t in trajs])
    r = cfg.arena_radius_m
    h, xe, ye = np.histogram2d(xy[:, 0], xy[:, 1], bins=bins, range=[[-r, r], [-r, r]])
    h = h / max(h.sum(), 1)
    cx, cy = np.meshgrid(0.5 * (xe[1:] + xe[:-1]), 0.5 * (ye[1:] + ye[:-1]), indexing="ij")
    h[cx ** 2 + cy ** 2 > r ** 2] = np.nan
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    im = ax.imshow(h.T, origin="lower", extent=[-r, r, -r, r], cmap="magma_r")
    ax.add_patch(plt.Circle((0, 0), r, fill=False, color="k", lw=1.2))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.colorbar(im, label="fraction of robot-time in the cell")
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


#: the animation's defaults: frames and size (inches, at ANIMATION_DPI) that keep a 3000 s
#: trial's GIF under 3 MB
ANIMATION_FRAMES = 150
ANIMATION_SIZE_IN = 4.0
ANIMATION_DPI = 80


def animate(cfg: WorldConfig, traj: Trajectory, title: str, path: Path, fps: int = 15,
            max_frames: int = ANIMATION_FRAMES, tail: int = 10, size_in: float = ANIMATION_SIZE_IN,
            progress: bool = True) -> Path:
    """A GIF: robots as dots with a short trail; at most max_frames frames of size_in x size_in
    inches, a progress bar on stderr while they are drawn. Drawn without antialiasing in 32
    flat colours: antialiased frames took 4 MB for 150 frames of 4 inches, these about 0.4 MB."""
    import matplotlib

    with matplotlib.rc_context({"lines.antialiased": False, "patch.antialiased": False,
                                "text.antialiased": False}):
        return _animate(cfg, traj, title, Path(path), fps, max_frames, tail, size_in, progress)


def _animate(cfg, traj, title, path, fps, max_frames, tail, size_in, progress) -> Path:
    import sys

    from tqdm import tqdm

    plt = _plt()
    stride = max(1, math.ceil(len(traj.steps) / max_frames))
    idx = np.arange(0, len(traj.steps), stride)
    fig, ax = plt.subplots(figsize=(size_in, size_in))
    _arena(ax, cfg, traj.target)
    n = traj.poses.shape[1]
    trails = [ax.plot([], [], lw=0.8, color=f"C{r % 10}")[0] for r in range(n)]
    dots = ax.scatter(traj.poses[0, :, 0], traj.poses[0, :, 1], s=18, c="k")
    label = ax.set_title(title, fontsize=8)

    def frame(i):
        f = idx[i]
        lo = max(0, f - tail * stride)
        for r, line in enumerate(trails):
            line.set_data(traj.poses[lo:f + 1, r, 0], traj.poses[lo:f + 1, r, 1])
        dots.set_offsets(traj.poses[f, :, :2])
        found = (traj.first_passage_steps >= 0) & (traj.first_passage_steps <= traj.steps[f])
        dots.set_color(np.where(found, "tab:red", "k"))
        label.set_text(f"{title}\nt = {traj.steps[f] * traj.step_s:.0f} s, found "
                       f"{int(found.sum())} of {n}")
        return [*trails, dots, label]

    path = path.with_suffix(".gif")
    images = []
    fig.set_dpi(ANIMATION_DPI)
    fig.tight_layout()
    with tqdm(total=len(idx), unit="frame", desc="animate", file=sys.stderr,
              disable=None if progress else True) as bar:
        for i in range(len(idx)):
            frame(i)
            fig.canvas.draw()
            images.append(_gif_frame(fig))
            bar.update(1)
    plt.close(fig)
    # flat colours without dithering compress well (matplotlib's PillowWriter, antialiased and
    # dithered, wrote 6.4 MB for 150 frames of 4 inches)
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps),
                   loop=0, optimize=True, disposal=1)
    return path


def _gif_frame(fig):
    """The figure's canvas as a paletted image (32 colours, no dithering)."""
    from PIL import Image

    rgba = np.asarray(fig.canvas.buffer_rgba())
    image = Image.fromarray(rgba[..., :3])
    return image.quantize(colors=32, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)


def _save(fig, path: Path) -> list[Path]:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for ext in (".png", ".svg"):
        p = path.with_suffix(ext)
        fig.savefig(p, dpi=110, bbox_inches="tight")
        out.append(p)
    _plt().close(fig)
    return out
