"""Node-group launcher: starts node processes, waits for them through discovery, shows progress,
and ends every process it started (also on Ctrl-C), leaving no Fast DDS shared-memory files.

Every child asks the kernel for SIGTERM when the launcher dies (PR_SET_PDEATHSIG), so even a
SIGKILLed launcher leaves no node running. A child that dies, or bad input, ends the launch
with a non-zero exit code and a line naming the node (and its robots).

  kilobot-swarm launch swarm --robots 20 --controller lmcrw --processes 2
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from kilobot_sim.config import ConfigError
from kilobot_sim import nodes as N


def add_launch_parser(sub, parser_class):
    la = sub.add_parser("launch", help="start a group of ROS nodes")
    groups = la.add_subparsers(dest="group", required=True, parser_class=parser_class)
    sw = groups.add_parser("swarm", help="lockstep trials: simulator, controller nodes, evaluator")
    sw.add_argument("--robots", type=int, default=20)
    sw.add_argument("--controller", choices=("lmcrw", "bn", "rbn"), default="lmcrw")
    sw.add_argument("--rho", type=float, default=0.75)
    sw.add_argument("--alpha", type=float, default=1.8)
    sw.add_argument("--network", help="network JSON file (controller bn)")
    sw.add_argument("--nodes", type=int, default=20)
    sw.add_argument("--network-seed", type=int, default=0)
    sw.add_argument("--processes", type=int, default=2, help="controller processes (default 2)")
    sw.add_argument("--trials", type=int, default=1)
    sw.add_argument("--seed", type=int, default=1)
    sw.add_argument("--profile", choices=("paper", "argos"), default="paper")
    sw.add_argument("--trial-length-s", type=float, default=0.0,
                    help="override the profile's trial length")
    sw.add_argument("--reply-timeout-s", type=float, default=5.0)
    sw.add_argument("--log", default="runs/swarm/evaluator.jsonl", help="the evaluator's log")
    sw.add_argument("--no-progress", action="store_true")

    ev = groups.add_parser("evolve", help="evolve Boolean networks on simulator workers")
    ev.add_argument("--nodes", type=int, default=20, help="network size N")
    ev.add_argument("--workers", type=int, default=2, help="simulator worker processes")
    ev.add_argument("--generations", type=int, default=5)
    ev.add_argument("--population", type=int, default=40)
    ev.add_argument("--trials-per-individual", type=int, default=8)
    ev.add_argument("--seed", type=int, default=1)
    ev.add_argument("--profile", choices=("paper", "argos"), default="paper")
    ev.add_argument("--trial-length-s", type=float, default=0.0)
    ev.add_argument("--fixed-trials", action="store_true",
                    help="one set of trials for the whole run (default: a new set each generation)")
    ev.add_argument("--checkpoint", default="runs/evolve/checkpoint.jsonl",
                    help="checkpoint file; an existing one of the same settings is resumed")
    ev.add_argument("--job-timeout-s", type=float, default=120.0)
    return la


PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM):
    """A preexec_fn: the child gets `sig` when the process that started it dies, even by
    SIGKILL (Linux prctl PR_SET_PDEATHSIG); if the parent is already gone it ends at once."""
    def preexec():
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        except (OSError, AttributeError):
            pass  # not Linux: the launcher's own stop() still ends its children
        if os.getppid() != parent_pid:
            os._exit(1)

    return preexec


class ProcessGroup:
    """Child processes in their own sessions; stop() ends every one of them, and each one ends
    by itself if the launcher dies."""

    def __init__(self, env: dict, log_dir: Path):
        self.env, self.log_dir, self.procs = env, log_dir, []

    def start(self, name: str, module: str, args: list[str], robots=(), log: bool = True
              ) -> subprocess.Popen:
        out = open(self.log_dir / f"{name}.log", "w") if log else None
        proc = subprocess.Popen([sys.executable, "-m", module, *args], env=self.env, stdout=out,
                                stderr=subprocess.STDOUT if log else None, start_new_session=True,
                                preexec_fn=die_with_parent(os.getpid()))
        proc.name = name
        proc.log_path = self.log_dir / f"{name}.log" if log else "(this terminal)"
        proc.robots = list(robots)
        self.procs.append(proc)
        return proc

    def failed(self):
        return [p for p in self.procs if p.poll() not in (None, 0)]

    @staticmethod
    def describe(proc) -> str:
        """One line: which node died, how, its robots and its log."""
        from msg_tools import contract as C

        rc = proc.returncode
        how = f"was killed by signal {-rc}" if rc is not None and rc < 0 else f"exited with {rc}"
        robots = (" (robots " + ", ".join(C.robot_name(r) for r in proc.robots) + ")"
                  if proc.robots else "")
        return f"{proc.name}{robots} {how}; see {proc.log_path}"

    def stop(self, grace_s: float = 5.0) -> None:
        # SIGTERM, not SIGINT: a node still importing ends silently (no KeyboardInterrupt
        # traceback), and a running one shuts rclpy down cleanly (rclpy handles SIGTERM)
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for p in self.procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5)


def _interrupt_on_sigterm() -> None:
    """SIGTERM ends a launch like Ctrl-C does: every child is stopped on the way out."""
    def raise_interrupt(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, raise_interrupt)


def new_group(prefix: str):
    """(domain, ProcessGroup, Fast DDS segments already present) for a run's node processes:
    the user's ROS_DOMAIN_ID, or one derived from this process, and localhost discovery."""
    from msg_tools import contract as C

    _interrupt_on_sigterm()
    domain = int(os.environ.get("ROS_DOMAIN_ID", 1 + os.getpid() % 100))
    env = C.dds_environment(os.environ, domain)
    env["PYTHONUNBUFFERED"] = "1"
    return domain, ProcessGroup(env, Path(tempfile.mkdtemp(prefix=prefix))), C.fastdds_shm_files()


def _params(**params) -> list[str]:
    out = ["--ros-args"]
    for key, value in params.items():
        out += ["-p", f"{key}:={value}"]
    return out


def _check_common(args) -> None:
    import math

    if not 0 <= args.seed < 2**63:
        raise ConfigError("seed", args.seed, "an integer from 0 to 2^63 - 1")
    if not (math.isfinite(args.trial_length_s) and 0 <= args.trial_length_s <= 1e6):
        raise ConfigError("trial-length-s", args.trial_length_s,
                          "a number from 0 (the profile's) to 10^6 seconds")


def _check_controller(args) -> None:
    """The controller's settings, checked as the controller nodes would check them."""
    from kilobot_controllers.boolean_network import BooleanNetwork
    from kilobot_controllers.specs import spec_from_dict

    if args.controller == "bn":
        BooleanNetwork.load(args.network)
    else:
        spec_from_dict({"name": args.controller, "rho": args.rho, "alpha": args.alpha,
                        "nodes": args.nodes, "network_seed": args.network_seed})


def run_swarm(args) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from tqdm import tqdm

    from kilobot_sim.config import load_profile
    from msg_tools import contract as C

    if args.processes < 1 or args.processes > args.robots:
        raise ConfigError("processes", args.processes, f"an integer from 1 to --robots ({args.robots})")
    if args.trials < 1:
        raise ConfigError("trials", args.trials, "an integer >= 1")
    if args.controller == "bn" and not (args.network and Path(args.network).is_file()):
        raise ConfigError("network", args.network, "an existing network JSON file for controller bn")
    _check_common(args)
    if not 0 <= args.network_seed < 2**63:
        raise ConfigError("network-seed", args.network_seed, "an integer from 0 to 2^63 - 1")
    if not 0.01 <= args.reply_timeout_s <= 3600:
        raise ConfigError("reply-timeout-s", args.reply_timeout_s, "a number from 0.01 to 3600")
    overrides = {"robots": args.robots}
    if args.trial_length_s > 0:
        overrides["trial_length_s"] = args.trial_length_s
    cfg = load_profile(args.profile, **overrides)  # validates before anything starts
    _check_controller(args)

    domain, group, shm_before = new_group("kilobot-launch-")
    log_dir = group.log_dir
    ctrl = dict(controller=args.controller, profile=args.profile, rho=args.rho, alpha=args.alpha,
                nodes=args.nodes, network_seed=args.network_seed)
    if args.network:
        ctrl["network_file"] = str(Path(args.network).resolve())
    from rclpy.signals import SignalHandlerOptions

    # Ctrl-C must reach this code (to stop the children), not only rclpy's own handler
    rclpy.init(domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("kilobot_launcher")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    summaries, events, latest_step = [], [], [0]
    node.create_subscription(C.SummaryMsg, C.TOPIC_SUMMARY,
                             lambda m: summaries.append(json.loads(m.data)), C.latched_qos())
    node.create_subscription(C.EventMsg, C.TOPIC_TRIAL_EVENTS,
                             lambda m: events.append(json.loads(m.data)), C.events_qos())
    node.create_subscription(C.PosesMsg, C.TOPIC_POSES,
                             lambda m: latest_step.__setitem__(0, C.time_to_step(m.header.stamp, cfg.step_s)),
                             C.reliable_qos())
    rc = 0
    try:
        print(f"domain {domain}, logs in {log_dir}", file=sys.stderr)
        group.start("evaluator", N.EVALUATOR, _params(log_path=Path(args.log).resolve()))
        _wait(executor, lambda: summaries, 120, group, "the evaluator")
        chunks = [list(range(args.robots))[i::args.processes] for i in range(args.processes)]
        for i, robots in enumerate(chunks):
            group.start(f"controllers_{i}", N.CONTROLLER,
                        ["--robots", ",".join(map(str, robots)), *_params(**ctrl)], robots=robots)
        sim = group.start("simulator", N.SIMULATOR, _params(
            profile=args.profile, robots=args.robots, seed=args.seed, trials=args.trials,
            trial_length_s=args.trial_length_s, reply_timeout_s=args.reply_timeout_s))
        total = args.trials * cfg.n_steps
        with tqdm(total=total, unit="tick", desc="lockstep", disable=True if args.no_progress else None,
                  file=sys.stderr) as bar:
            while sim.poll() is None:
                executor.spin_once(timeout_sec=0.1)
                ended = sum(e["event"] == "end" for e in events)
                done = min(total, ended * cfg.n_steps + (latest_step[0] if ended < args.trials else 0))
                bar.update(max(0, done - bar.n))
                if [p for p in group.failed() if p is not sim]:
                    break
        dead = [p for p in group.failed() if p is not sim]
        if dead:
            # a dead node ends the launch at once: name it (and its robots), exit non-zero
            for p in dead:
                print(f"kilobot-swarm: error: {group.describe(p)}", file=sys.stderr)
            raise _Failed()
        ends = [e for e in events if e["event"] == "end"]
        _wait(executor, lambda: summaries and summaries[-1].get("trials", 0) >= sum(
            e["status"] == "completed" for e in ends), 30, group, "the evaluator's summary",
            ignore=(sim,))
        for end in ends:
            extra = f" (failed: {', '.join(end['failed_robots'])})" if end["failed_robots"] else ""
            print(f"trial {end['trial']}: {end['status']}{extra}, "
                  f"{sum(s >= 0 for s in end['first_passage_steps'])}/{end['robots']} robots found the target")
        s = summaries[-1] if summaries else {}
        if s.get("t_f") is not None:
            print(f"evaluator summary over {s['trials']} trials: t_f = {s['t_f']:.1f} s "
                  f"(lambda = {s['lambda']:.1f}, k = {s['k']:.3f}), found {100 * s['fraction_found']:.1f}%")
        else:
            print(f"evaluator summary: {json.dumps(s)}")
        failed = [e for e in ends if e["status"] != "completed"]
        for e in failed:
            print(f"kilobot-swarm: error: trial {e['trial']} {e['status']}: no answer from "
                  + (", ".join(e["failed_robots"]) or "a robot"), file=sys.stderr)
        if sim.returncode not in (0, None) and not failed:
            print(f"kilobot-swarm: error: {group.describe(sim)}", file=sys.stderr)
        if len(ends) < args.trials and not failed and sim.returncode in (0, None):
            print(f"kilobot-swarm: error: {len(ends)} of {args.trials} trials ended",
                  file=sys.stderr)
        if sim.returncode not in (0, None) or failed or len(ends) < args.trials:
            rc = 1
    except KeyboardInterrupt:
        print("interrupted: stopping every node", file=sys.stderr)
        rc = 130
    except _Failed:
        rc = 1
    except RuntimeError as exc:
        print(f"kilobot-swarm: error: {exc}", file=sys.stderr)
        rc = 1
    finally:
        try:
            group.stop()
        finally:
            executor.shutdown()
            node.destroy_node()
            if rclpy.ok():
                rclpy.shutdown()
            C.clean_fastdds_shm(shm_before)
    return rc


class _Failed(Exception):
    """A node died; the reason has been printed."""


def run_evolve(args) -> int:
    import math

    from kilobot_sim.config import load_profile
    from kilobot_sim.evolution import Checkpoint, EvolutionSettings
    from msg_tools import contract as C

    settings = EvolutionSettings(nodes=args.nodes, population=args.population,
                                 trials_per_individual=args.trials_per_individual, seed=args.seed)
    _check_common(args)
    if args.workers < 1 or args.workers > 64:
        raise ConfigError("workers", args.workers, "an integer from 1 to 64")
    if args.generations < 1 or args.generations > 10**7:
        raise ConfigError("generations", args.generations, "an integer from 1 to 10^7")
    if not (math.isfinite(args.job_timeout_s) and 0.1 <= args.job_timeout_s <= 1e6):
        raise ConfigError("job-timeout-s", args.job_timeout_s, "a number from 0.1 to 10^6")
    overrides = {"trial_length_s": args.trial_length_s} if args.trial_length_s > 0 else {}
    cfg = load_profile(args.profile, **overrides)
    checkpoint = Path(args.checkpoint)
    if checkpoint.is_dir():
        raise ConfigError("checkpoint", str(checkpoint), "a file path, not a folder")
    # refuse a checkpoint of other settings or another world before anything starts
    Checkpoint(checkpoint, dataclasses.replace(
        settings, new_trials_each_generation=not args.fixed_trials), world=cfg.to_dict()).load()
    domain, group, shm_before = new_group("kilobot-launch-")
    log_dir = group.log_dir
    print(f"domain {domain}, logs in {log_dir}", file=sys.stderr)
    rc = 0
    try:
        for w in range(args.workers):
            group.start(f"worker_{w}", N.SIMULATOR,
                        [*_params(lockstep="false", profile=args.profile), "-r", f"__node:=worker_{w}"])
        Path(args.checkpoint).parent.mkdir(parents=True, exist_ok=True)
        driver_args = _params(nodes=args.nodes, population=args.population,
                              trials_per_individual=args.trials_per_individual, seed=args.seed,
                              generations=args.generations, profile=args.profile,
                              trial_length_s=args.trial_length_s,
                              fixed_trials=str(args.fixed_trials).lower(),
                              checkpoint=Path(args.checkpoint).resolve(),
                              job_timeout_s=args.job_timeout_s)
        driver = group.start("ga_driver", N.GA_DRIVER, driver_args, log=False)
        reported = set()
        while driver.poll() is None:
            for p in group.failed():
                if p is not driver and p.pid not in reported:
                    # the driver re-sends the dead worker's job to the others; the run goes on,
                    # and ends non-zero to say a worker died
                    print(f"kilobot-swarm: error: {group.describe(p)}", file=sys.stderr)
                    reported.add(p.pid)
            time.sleep(0.2)  # the driver does the ROS work; this only watches its process
        rc = driver.returncode
        if rc != 0:
            print(f"kilobot-swarm: error: {group.describe(driver)}", file=sys.stderr)
        elif reported:
            rc = 1
    except KeyboardInterrupt:
        print("interrupted: stopping every node; run again to resume from the checkpoint",
              file=sys.stderr)
        rc = 130
    finally:
        group.stop()
        C.clean_fastdds_shm(shm_before)
    return rc


def _wait(executor, predicate, timeout_s, group, what, ignore=()):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        dead = [p for p in group.failed() if p not in ignore]
        if dead:
            raise RuntimeError(group.describe(dead[0]))
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} did not appear within {timeout_s} s")
        executor.spin_once(timeout_sec=0.1)
