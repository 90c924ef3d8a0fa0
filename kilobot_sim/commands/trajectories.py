"""`kilobot-swarm trajectories`: the command (kilobot_sim.trajectories records and draws)."""
from __future__ import annotations

import sys
from pathlib import Path

from kilobot_sim.commands.options import (STRATEGY_NEEDS, _int, add_strategy_options,
                                          add_world_options, make_spec)
from kilobot_sim.config import SEED_MAX, ConfigError, check_int, check_number

NEEDS = {**STRATEGY_NEEDS,
         "frames": ("--animate", lambda a: a.animate),
         "size": ("--animate", lambda a: a.animate)}


def add_parser(sub):
    from kilobot_sim.trajectories import ANIMATION_DPI, ANIMATION_FRAMES, ANIMATION_SIZE_IN

    tr = sub.add_parser("trajectories", help="draw one trial's paths, a coverage heatmap over "
                                             "many trials, or an animation")
    add_strategy_options(tr)
    tr.add_argument("--trial", type=_int, default=0, help="the trial to draw")
    tr.add_argument("--every", type=_int, default=10, help="record poses every k steps")
    tr.add_argument("--coverage-trials", type=_int, default=0,
                    help="also draw a coverage heatmap over this many trials (0..M-1)")
    tr.add_argument("--animate", action="store_true", help="also write an animated GIF")
    tr.add_argument("--frames", type=_int, default=ANIMATION_FRAMES,
                    help="--animate: frames of the GIF (2 to 2000)")
    tr.add_argument("--size", type=float, default=ANIMATION_SIZE_IN,
                    help="--animate: the GIF's width and height in inches, at "
                         f"{ANIMATION_DPI} pixels per inch (1 to 20)")
    tr.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_world_options(tr, "argos (the setup behind the paper's numbers), paper or a YAML file")
    tr.add_argument("--out", default="runs/trajectories", help="folder for the figures")


def _run_trajectories(args) -> int:
    from kilobot_sim.config import load_profile, parse_overrides
    from kilobot_sim.trajectories import animate, coverage, draw_trial, record

    cfg = load_profile(args.profile, **parse_overrides(args.set))
    spec = make_spec(args)
    check_int("seed", args.seed, 0, SEED_MAX)
    check_int("evaluation", args.evaluation, 0, SEED_MAX)
    check_int("trial", args.trial, 0, SEED_MAX)
    check_int("every", args.every, 1, cfg.n_steps)
    check_int("coverage-trials", args.coverage_trials, 0, 10_000)
    check_int("frames", args.frames, 2, 2000)
    check_number("size", args.size, 1, 20, allowed="a width in inches from 1 to 20")
    from tqdm import tqdm

    from kilobot_sim.config import profile_note

    if profile_note(cfg.profile) and args.profile == cfg.profile:
        print(profile_note(cfg.profile), file=sys.stderr)
    out = Path(args.out)
    name = spec.name if args.controller != "rbn" else f"rbn{args.nodes}"
    label = (f"LMCRW(ρ={args.rho:g}, α={args.alpha:g})" if args.controller == "lmcrw"
             else f"{args.controller.upper()} N={spec.n_nodes}")
    with tqdm(total=cfg.n_steps, unit="step", desc=f"trial {args.trial}", file=sys.stderr,
              disable=True if args.no_progress else None) as bar:
        traj = record(cfg, spec, args.seed, args.trial, args.evaluation, args.every,
                      progress=bar.update)
    where = f"seed {args.seed}, evaluation {args.evaluation}"
    written = draw_trial(cfg, traj, f"{label}: trial {args.trial}\n({where}), {cfg.profile} "
                                    f"profile, {cfg.trial_length_s:g} s", out / f"{name}_trial{args.trial}")
    if args.coverage_trials:
        trajs = [record(cfg, spec, args.seed, t, args.evaluation, args.every)
                 for t in tqdm(range(args.coverage_trials), unit="trial", desc="coverage",
                               file=sys.stderr, disable=True if args.no_progress else None)]
        written += coverage(cfg, trajs, f"{label}: coverage over trials 0–{args.coverage_trials - 1}"
                                        f"\n({where}), {cfg.trial_length_s:g} s each, poses "
                                        f"every {args.every} steps",
                            out / f"{name}_coverage")
    if args.animate:
        written.append(animate(cfg, traj, f"{label}: trial {args.trial}",
                               out / f"{name}_trial{args.trial}", max_frames=args.frames,
                               size_in=args.size, progress=not args.no_progress))
    for p in written:
        print(p)
    return 0


def run(args) -> int:
    from kilobot_sim.runs import check_creatable, named, removed_if_failed

    check_creatable("out", Path(args.out))  # before a trial is run
    try:
        with removed_if_failed(Path(args.out)):
            return _run_trajectories(args)
    except OSError as exc:
        raise named(exc, args.out) from None
