"""`kilobot-swarm study ...`: run the paper's studies, resumably, locally or on ROS workers."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from kilobot_sim.config import ConfigError

CHOICES = ("lmcrw-sweep", "rbn", "evolve", "behaviour", "report", "all", "headline", "status")


def add_study_parser(sub):
    st = sub.add_parser("study", help="run one of the paper's studies (resumable)")
    st.add_argument("study", help="one of: " + ", ".join(CHOICES))
    st.add_argument("--scale", default="quick", help="quick, paper or tiny")
    st.add_argument("--results", default="runs/study", help="results folder (SQLite store inside)")
    st.add_argument("--profile", default="argos", help="world profile (argos, unlike evaluate's "
                                                        "paper, to set results beside the paper's)")
    st.add_argument("--seed", type=int, default=1, help="experiment seed")
    st.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scale key, e.g. --set evaluations=10 --set sizes=[20,22]")
    st.add_argument("--world", action="append", default=[], metavar="KEY=VALUE",
                    help="override a profile key, e.g. --world trial_length_s=600")
    st.add_argument("--workers", type=int, default=0,
                    help="run units on this many ROS simulator workers (0: in this process)")
    st.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_study(args) -> int:
    from kilobot_sim.config import did_you_mean, parse_overrides
    from kilobot_sim.studies.runner import StudyRunner, make_scale

    if args.study not in CHOICES:
        raise ConfigError("study", args.study,
                          "one of " + ", ".join(CHOICES) + did_you_mean(args.study, CHOICES))
    scale = make_scale(args.scale, parse_overrides(args.set))
    world = parse_overrides(args.world)
    if args.workers < 0 or args.workers > 64:
        raise ConfigError("workers", args.workers, "an integer from 0 to 64")
    if args.study == "headline":
        import dataclasses

        scale = dataclasses.replace(scale, sizes=(20,))
    if args.study == "status":
        runner = StudyRunner(Path(args.results), scale, args.scale, args.profile, args.seed,
                             backend=None, progress=False, overrides=world)
        for name, s in runner.status().items():
            left = f", {s['of'] - s['done']} left" if "of" in s else ""
            print(f"{name}: {s['done']}{' of ' + str(s['of']) if 'of' in s else ''} units done{left}")
        return 0
    t0 = time.perf_counter()
    if args.workers:
        with ros_workers(args.workers, args.profile) as backend:
            runner = StudyRunner(Path(args.results), scale, args.scale, args.profile, args.seed,
                                 backend, not args.no_progress, world)
            path = _run(runner, args.study)
    else:
        from kilobot_sim.studies.runner import Local

        runner = StudyRunner(Path(args.results), scale, args.scale, args.profile, args.seed,
                             Local(), not args.no_progress, world)
        path = _run(runner, args.study)
    print(f"{args.study} (profile {args.profile}) done in {time.perf_counter() - t0:.0f} s; units: "
          f"{json.dumps(runner.store.counts())}")
    if path is not None:
        print(f"report: {path}")
    return 0


def _run(runner, study):
    from kilobot_sim.studies.report import Report

    steps = {"lmcrw-sweep": ["lmcrw_sweep"], "rbn": ["rbn"], "evolve": ["evolve"],
             "behaviour": ["behaviour"], "report": [],
             "all": ["lmcrw_sweep", "rbn", "evolve", "behaviour"],
             "headline": ["baseline_units", "rbn", "evolve", "behaviour"]}[study]
    for step in steps:
        getattr(runner, step)()
    if study in ("report", "all", "headline"):
        return Report(runner).write()
    return None


class ros_workers:
    """Start simulator worker processes and a WorkerPool on a domain of this run's own."""

    def __init__(self, count: int, profile: str):
        self.count, self.profile = count, profile

    def __enter__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from kilobot_sim.nodes.launcher import _params, new_group
        from kilobot_sim import nodes as N
        from kilobot_sim.studies.runner import OverRos
        from kilobot_sim.nodes.worker_pool import WorkerPool

        domain, self.group, self.shm_before = new_group("kilobot-study-")
        for w in range(self.count):
            self.group.start(f"worker_{w}", N.SIMULATOR,
                             [*_params(lockstep="false", profile=self.profile), "-r",
                              f"__node:=study_worker_{w}"])
        print(f"{self.count} ROS simulator workers on domain {domain}, logs in {self.group.log_dir}",
              file=sys.stderr)
        from rclpy.signals import SignalHandlerOptions

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("kilobot_study", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        return OverRos(WorkerPool(self.node, self.executor, job_timeout_s=600.0))

    def __exit__(self, *exc):
        import rclpy

        from msg_tools import contract as C

        try:
            self.group.stop()
        finally:
            self.executor.shutdown()
            self.node.destroy_node()
            if self.ctx.ok():
                rclpy.shutdown(context=self.ctx)
            C.clean_fastdds_shm(self.shm_before)
        return False
