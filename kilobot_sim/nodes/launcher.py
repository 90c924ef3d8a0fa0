"""Node-group launcher: starts node processes, waits for them through discovery, shows progress,
and ends every process it started (also on Ctrl-C), leaving no Fast DDS shared-memory files.

Every child asks the kernel for SIGTERM when the launcher dies (PR_SET_PDEATHSIG), and a
guardian process (guardian.py) wakes and then kills those that a stop (SIGSTOP, Ctrl-Z) keeps
from it, so even a SIGKILLed launcher leaves no node running. A child that dies, or bad input,
ends the launch with a non-zero exit code and a line naming the node (and its robots).

  kilobot-swarm launch swarm --robots 20 --controller lmcrw --processes 2

The launch files (launch/swarm.launch.py, evolve.launch.py, workers.launch.py, for `ros2 launch`)
and this launcher take the same arguments, from the tables below, and start the same nodes, from
the same plans (swarm_nodes, evolve_nodes, worker_nodes); both load config/nodes.yaml first and
let the arguments override it. This launcher needs no `launch` package (the PyPI wheel set has
none): it starts each node as `python -m <module>`.

The simulator and the workers are lifecycle nodes (nodes/lifecycle.py): both ways start them
with autostart:=false and then configure and activate them, the launch files by launch's
lifecycle events, this launcher through each node's lifecycle services (activate), once
discovery shows them.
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
from dataclasses import dataclass, field
from pathlib import Path

from kilobot_sim.config import (DEFAULT_PROFILE, PROFILES, SEED_MAX, ConfigError, check_int,
                                check_number, config_dirs)
from kilobot_sim import nodes as N
from kilobot_sim.nodes.processes import clean_fastdds_shm, dds_environment, fastdds_shm_files

PACKAGE = "kilobot_swarm"


@dataclass(frozen=True)
class Arg:
    """One launch argument: `--trial-length-s 60` here, `trial_length_s:=60` for ros2 launch."""
    name: str
    type: type
    default: object
    help: str
    choices: tuple = ()

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def parse(self, text):
        """A launch argument's text (ros2 launch gives strings) as this argument's type."""
        if self.type is bool:
            value = str(text).strip().lower()
            if value not in ("true", "false", "1", "0"):
                raise ConfigError(self.name, text, "true or false")
            value = value in ("true", "1")
        else:
            try:
                value = self.type(text)
            except (TypeError, ValueError):
                kind = {int: "an integer", float: "a number"}.get(self.type, "a string")
                raise ConfigError(self.name, text, kind) from None
        if self.choices and value not in self.choices:
            raise ConfigError(self.name, value, "one of " + ", ".join(map(str, self.choices)))
        return value


SWARM_ARGS = (
    Arg("robots", int, 20, "robots in the swarm"),
    Arg("controller", str, "lmcrw", "the controller of every robot: lmcrw, bn (a network file) "
        "or rbn (a random network of `nodes` nodes from `network_seed`)", ("lmcrw", "bn", "rbn")),
    Arg("rho", float, 0.75, "LMCRW turn concentration, 0 <= rho < 1"),
    Arg("alpha", float, 1.8, "LMCRW stability index, 0 < alpha <= 2"),
    Arg("network", str, "", "Boolean network JSON file (controller bn)"),
    Arg("nodes", int, 20, "RBN size N (controller rbn)"),
    Arg("network_seed", int, 0, "RBN generator seed (controller rbn)"),
    Arg("processes", int, 2, "controller processes (the robots are shared out among them)"),
    Arg("trials", int, 1, "lockstep trials, one after the other"),
    Arg("seed", int, 1, "experiment seed (the trials are the batch engine's trials of this seed)"),
    Arg("profile", str, DEFAULT_PROFILE, "world profile", PROFILES),
    Arg("trial_length_s", float, 0.0, "trial length in simulated seconds (0: the profile's)"),
    Arg("reply_timeout_s", float, 5.0, "how long the simulator waits for a robot's command"),
    Arg("log", str, "", "the evaluator's log, resumed if present (empty: one of the "
        "evaluator's own under the ROS log folder, keyed by its namespace)"),
)

EVOLVE_ARGS = (
    Arg("nodes", int, 20, "network size N"),
    Arg("workers", int, 2, "simulator worker processes"),
    Arg("generations", int, 5, "generations to evolve (a resumed run carries on to this many)"),
    Arg("population", int, 40, "population size P"),
    Arg("trials_per_individual", int, 8, "trials S_e per individual and generation"),
    Arg("seed", int, 1, "experiment seed"),
    Arg("profile", str, DEFAULT_PROFILE, "world profile", PROFILES),
    Arg("trial_length_s", float, 0.0, "trial length in simulated seconds (0: the profile's)"),
    Arg("fixed_trials", bool, False, "one set of trials for the whole run (else a new set each "
        "generation)"),
    Arg("checkpoint", str, "runs/evolve/checkpoint.jsonl",
        "checkpoint file; an existing one of the same settings is resumed"),
    Arg("job_timeout_s", float, 120.0, "a worker silent this long is dropped, its job re-sent"),
)

WORKERS_ARGS = (
    Arg("workers", int, 2, "batch simulator workers on this machine"),
    Arg("first_worker", int, 0, "number of the first worker (worker_<k>): give each machine "
        "its own range"),
    Arg("profile", str, DEFAULT_PROFILE, "world profile (checked only: a worker has none of "
        "its own, each goal names one)", PROFILES),
)


def typed(args: tuple, raw: dict) -> dict:
    """{name: value} of raw texts or values (missing ones take the default), checked."""
    return {a.name: a.parse(raw[a.name]) if a.name in raw else a.default for a in args}


@dataclass
class NodePlan:
    """One node process: `ros2 run kilobot_swarm <executable> <arguments> --ros-args ...`."""
    label: str
    executable: str
    module: str
    arguments: list = field(default_factory=list)
    parameters: dict = field(default_factory=dict)
    name: str | None = None  # a new node name (one node per process only)
    managed: bool = False  # a lifecycle node, started unconfigured and driven by the launch

    @property
    def node_name(self) -> str:
        """The node's name: the new one, or the executable's own (a lifecycle node's)."""
        from msg_tools import contract as C

        return self.name or {"simulator": C.SIMULATOR_NODE, "worker": C.WORKER_NODE}[
            self.executable]


def params_file() -> str:
    """config/nodes.yaml of the source tree or of the installed share folder."""
    for d in config_dirs():
        if (d / "nodes.yaml").is_file():
            return str(d / "nodes.yaml")
    raise ConfigError("params_file", "nodes.yaml", "an installed config/nodes.yaml")


def _check_common(o: dict) -> None:
    check_int("seed", o["seed"], 0, SEED_MAX)
    check_number("trial-length-s", o["trial_length_s"], 0, 1e6,
                 allowed="a number from 0 (the profile's) to 10^6 seconds")


def _check_controller(o: dict) -> None:
    """The controller's settings, checked as the controller nodes would check them."""
    from kilobot_controllers.boolean_network import BooleanNetwork
    from kilobot_controllers.specs import spec_from_dict

    if o["controller"] == "bn":
        BooleanNetwork.load(o["network"])
    else:
        spec_from_dict({"name": o["controller"], "rho": o["rho"], "alpha": o["alpha"],
                        "nodes": o["nodes"], "network_seed": o["network_seed"]})


def swarm_nodes(o: dict) -> list[NodePlan]:
    """The swarm's nodes in the order they start: evaluator, controller processes, simulator."""
    from kilobot_sim.config import load_profile

    robots = o["robots"]
    check_int("processes", o["processes"], 1, robots, f"an integer from 1 to robots ({robots})")
    check_int("robots", robots, 1, 1000)  # the simulator's own range
    check_int("trials", o["trials"], 1, 10**6)
    if o["controller"] == "bn" and not (o["network"] and Path(o["network"]).is_file()):
        raise ConfigError("network", o["network"] or None,
                          "an existing network JSON file for controller bn")
    _check_common(o)
    check_int("network-seed", o["network_seed"], 0, SEED_MAX)
    check_number("reply-timeout-s", o["reply_timeout_s"], 0.01, 3600)
    overrides = {"robots": robots}
    if o["trial_length_s"] > 0:
        overrides["trial_length_s"] = o["trial_length_s"]
    load_profile(o["profile"], **overrides)  # validates before anything starts
    _check_controller(o)
    from kilobot_sim.runs import check_creatable, check_room

    if o["log"]:
        check_creatable("log", Path(o["log"]), folder=False)  # before any node starts
        check_room("log", Path(o["log"]))
    ctrl = dict(controller=o["controller"], profile=o["profile"], rho=o["rho"],
                alpha=o["alpha"], nodes=o["nodes"], network_seed=o["network_seed"])
    if o["network"]:
        ctrl["network_file"] = str(Path(o["network"]).resolve())
    plans = [NodePlan("evaluator", "evaluator", N.EVALUATOR,
                      parameters={"log_path": str(Path(o["log"]).resolve()) if o["log"] else ""})]
    for i in range(o["processes"]):
        chunk = list(range(robots))[i::o["processes"]]
        plans.append(NodePlan(f"controllers_{i}", "controller", N.CONTROLLER,
                              ["--robots", ",".join(map(str, chunk))], dict(ctrl)))
    plans.append(NodePlan("simulator", "simulator", N.SIMULATOR, parameters=dict(
        profile=o["profile"], robots=robots, seed=o["seed"], trials=o["trials"],
        trial_length_s=o["trial_length_s"], reply_timeout_s=o["reply_timeout_s"],
        event_subscribers=1), managed=True))  # the evaluator
    return plans


def worker_nodes(o: dict) -> list[NodePlan]:
    check_int("workers", o["workers"], 1, 64)
    first = o.get("first_worker", 0)
    # the worker executable has no world profile of its own (each goal names one)
    return [NodePlan(f"worker_{k}", "worker", N.WORKER, name=f"worker_{k}", managed=True)
            for k in range(first, first + o["workers"])]


def evolve_nodes(o: dict) -> list[NodePlan]:
    """The batch workers, then the GA driver (the last: the run ends when it does)."""
    from kilobot_sim.config import load_profile
    from kilobot_sim.evolution import Checkpoint, EvolutionSettings

    settings = EvolutionSettings(nodes=o["nodes"], population=o["population"],
                                 trials_per_individual=o["trials_per_individual"], seed=o["seed"])
    _check_common(o)
    check_int("generations", o["generations"], 1, 10**7)
    check_number("job-timeout-s", o["job_timeout_s"], 0.1, 1e6)
    overrides = {"trial_length_s": o["trial_length_s"]} if o["trial_length_s"] > 0 else {}
    cfg = load_profile(o["profile"], **overrides)
    checkpoint = Path(o["checkpoint"])
    from kilobot_sim.runs import check_creatable, check_room

    check_creatable("checkpoint", checkpoint, folder=False)
    check_room("checkpoint", checkpoint)
    # refuse a checkpoint of other settings or another world before anything starts
    Checkpoint(checkpoint, dataclasses.replace(
        settings, new_trials_each_generation=not o["fixed_trials"]), world=cfg.to_dict()).load()
    plans = worker_nodes(o)
    plans.append(NodePlan("ga_driver", "ga_driver", N.GA_DRIVER, parameters=dict(
        nodes=o["nodes"], population=o["population"],
        trials_per_individual=o["trials_per_individual"], seed=o["seed"],
        generations=o["generations"], profile=o["profile"], trial_length_s=o["trial_length_s"],
        fixed_trials=o["fixed_trials"], checkpoint=str(Path(o["checkpoint"]).resolve()),
        job_timeout_s=o["job_timeout_s"])))
    return plans


def add_args(parser, args: tuple) -> None:
    for a in args:
        if a.type is bool:
            parser.add_argument(a.flag, dest=a.name, action="store_true", help=a.help)
        else:
            parser.add_argument(a.flag, dest=a.name, type=a.type, default=a.default, help=a.help,
                                metavar=a.name.upper() if not a.choices else None,
                                choices=a.choices or None)


def add_launch_parser(sub, parser_class, **parser_kwargs):
    la = sub.add_parser("launch", help="start a group of ROS nodes (like ros2 launch, without it)",
                        description="Start a group of ROS nodes and end them all on exit or "
                        "Ctrl-C; the same groups and arguments as the package's launch files "
                        "(ros2 launch kilobot_swarm swarm.launch.py robots:=20 ...).",
                        **parser_kwargs)
    groups = la.add_subparsers(dest="group", required=True, parser_class=parser_class,
                               metavar="{swarm,evolve,workers}", help="the group of nodes to start")
    sw = groups.add_parser("swarm", help="lockstep trials: simulator, controller nodes, evaluator",
                           **parser_kwargs)
    add_args(sw, SWARM_ARGS)
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--json", action="store_true",
                    help="print the evaluator's summary as JSON instead of a sentence")
    ev = groups.add_parser("evolve", help="evolve Boolean networks on simulator workers",
                           **parser_kwargs)
    add_args(ev, EVOLVE_ARGS)
    wk = groups.add_parser("workers", help="batch simulator workers only (as workers.launch.py), "
                           "until Ctrl-C", **parser_kwargs)
    add_args(wk, WORKERS_ARGS)
    for p in (sw, ev, wk):
        p.add_argument("--keep-logs", action="store_true",
                       help="keep the nodes' log folder after a clean run (it is always kept "
                            "after a failure or Ctrl-C)")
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
    by itself if the launcher dies (PR_SET_PDEATHSIG), or, if it is stopped (SIGSTOP), by the
    group's guardian (guardian.py), which outlives the launcher."""

    def __init__(self, env: dict, log_dir: Path, grace_s: float = 5.0):
        self.env, self.log_dir, self.procs = env, log_dir, []
        self.grace_s = grace_s
        self.guardian = None

    def _tell_guardian(self, line: str) -> None:
        if self.guardian is None:
            if not line.startswith("+"):
                return  # none started yet, or stop() has ended it: nothing to forget
            self.guardian = subprocess.Popen(
                [sys.executable, str(Path(__file__).with_name("guardian.py")),
                 str(min(self.grace_s, 4.0))], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                start_new_session=True, text=True)
        try:
            self.guardian.stdin.write(line + "\n")
            self.guardian.stdin.flush()
        except (BrokenPipeError, ValueError):
            pass  # the guardian is gone: stop() still ends the children

    def start(self, name: str, module: str, args: list[str], robots=(), log: bool = True
              ) -> subprocess.Popen:
        out = open(self.log_dir / f"{name}.log", "w") if log else None
        proc = subprocess.Popen([sys.executable, "-m", module, *args], env=self.env, stdout=out,
                                stderr=subprocess.STDOUT if log else None, start_new_session=True,
                                preexec_fn=die_with_parent(os.getpid()))
        self._tell_guardian(f"+{proc.pid}")
        proc.name = name
        proc.log_path = self.log_dir / f"{name}.log" if log else "(this terminal)"
        proc.robots = list(robots)
        self.procs.append(proc)
        return proc

    def failed(self):
        for p in self.procs:
            if p.poll() is not None and not getattr(p, "forgotten", False):
                self._tell_guardian(f"-{p.pid}")  # reaped: its pid may be another's soon
                p.forgotten = True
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

    def stop(self, grace_s: float | None = None) -> None:
        """SIGTERM (and SIGCONT, for a stopped child) to every child, SIGKILL to those still
        there after grace_s; then the guardian, told that none is left, ends too."""
        grace_s = self.grace_s if grace_s is None else grace_s
        # SIGTERM, not SIGINT: a node still importing ends silently (no KeyboardInterrupt
        # traceback), and a running one shuts rclpy down cleanly (rclpy handles SIGTERM)
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                    os.killpg(p.pid, signal.SIGCONT)  # a stopped (Ctrl-Z) child acts on it too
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
        if self.guardian is not None:
            self.failed()  # every child is reaped: the guardian forgets them all
            self.guardian.stdin.close()
            self.guardian.wait(10)
            self.guardian = None


def _interrupt_on_sigterm() -> None:
    """SIGTERM and SIGHUP (a closed terminal) end a launch like Ctrl-C does: every child is
    stopped on the way out and the shared memory they leave is removed."""
    def raise_interrupt(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, raise_interrupt)
    signal.signal(signal.SIGHUP, raise_interrupt)


def new_group(prefix: str):
    """(domain, ProcessGroup, Fast DDS segments already present) for a run's node processes:
    the user's ROS_DOMAIN_ID, or one derived from this process, and localhost discovery."""
    _interrupt_on_sigterm()
    domain = int(os.environ.get("ROS_DOMAIN_ID", 1 + os.getpid() % 100))
    env = dds_environment(os.environ, domain)
    env["PYTHONUNBUFFERED"] = "1"
    return domain, ProcessGroup(env, Path(tempfile.mkdtemp(prefix=prefix))), fastdds_shm_files()


def _params(params_file: str | None = None, **params) -> list[str]:
    out = ["--ros-args"]
    if params_file:
        out += ["--params-file", params_file]
    for key, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        out += ["-p", f"{key}:={text}"]
    return out


def _start(group, plan: NodePlan, log: bool = True):
    rename = ["-r", f"__node:={plan.name}"] if plan.name else []
    robots = ()
    if "--robots" in plan.arguments:  # a controller process: name its robots if it dies
        from kilobot_sim.nodes.controller import parse_robots

        robots = parse_robots(plan.arguments[plan.arguments.index("--robots") + 1])
    parameters = {**plan.parameters, **({"autostart": False} if plan.managed else {})}
    proc = group.start(plan.label, plan.module,
                       [*plan.arguments, *_params(params_file(), **parameters), *rename],
                       robots=robots, log=log)
    proc.plan = plan
    return proc


def activate(node, executor, group, procs, timeout_s: float = 120.0) -> None:
    """Bring the lifecycle nodes of `procs` (started by _start) to active through their
    lifecycle services: GetState, then ChangeState configure and activate as their state asks,
    each call once discovery shows the services; a refused transition or a node that dies
    raises RuntimeError naming it."""
    from msg_tools import contract as C

    ChangeState, GetState, Transition, State = C.lifecycle_types()
    steps = {State.PRIMARY_STATE_UNCONFIGURED: (Transition.TRANSITION_CONFIGURE, "configure"),
             State.PRIMARY_STATE_INACTIVE: (Transition.TRANSITION_ACTIVATE, "activate")}

    def answer(client, request, what):
        future = client.call_async(request)
        _wait(executor, future.done, timeout_s, group, what)
        return future.result()

    for p in procs:
        name = "/" + p.plan.node_name
        change = node.create_client(ChangeState, C.change_state_service(name))
        get = node.create_client(GetState, C.get_state_service(name))
        try:
            _wait(executor, lambda: change.service_is_ready() and get.service_is_ready(),
                  timeout_s, group, f"{p.name}'s lifecycle services")
            while (state := answer(get, GetState.Request(), f"{p.name}'s state").current_state
                   ).id != State.PRIMARY_STATE_ACTIVE:
                if state.id not in steps:
                    raise RuntimeError(f"{p.name} is {state.label}; see {p.log_path}")
                transition, label = steps[state.id]
                request = ChangeState.Request(transition=Transition(id=transition))
                if not answer(change, request, f"{p.name}'s {label}").success:
                    raise RuntimeError(f"{p.name} refused to {label}; see {p.log_path}")
        finally:
            node.destroy_client(change)
            node.destroy_client(get)


def activate_alone(domain: int, group, procs) -> None:
    """activate() from a ROS context of its own, gone afterwards: the launchers of workers
    keep none (their nodes do the ROS work)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    # Ctrl-C must reach this code (to stop the children), not only rclpy's own handler
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("kilobot_launcher", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        activate(node, executor, group, procs)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def _say_profile(profile: str) -> None:
    """The one line on stderr that says what a non-default profile is."""
    from kilobot_sim.config import profile_note

    if profile_note(profile):
        print(profile_note(profile), file=sys.stderr)


def summary_sentence(summary: dict, robots: int, trial_length_s: float, profile: str,
                     paper_s_per_s: float = 1.0) -> str:
    """The evaluator's summary as a sentence, e.g. '0 of 40 robots found the target within 60 s;
    t_f undefined (profile argos)'. The evaluator fits simulated seconds; t_f and lambda are
    printed in the paper's unit ("s" = Kilobot ticks / 32), paper_s_per_s of them a second."""
    n = summary.get("n") or 0
    if not n:
        return f"no completed trial to summarise (profile {profile})"
    found = summary.get("n_found") or 0
    text = (f"{found} of {n} robots found the target within {trial_length_s:g} s over "
            f"{summary['trials']} trial{'s' if summary['trials'] != 1 else ''}; ")
    if summary.get("t_f") is None:
        text += "t_f undefined"
    else:
        text += (f"t_f = {summary['t_f'] * paper_s_per_s:.1f} s (Weibull lambda = "
                 f"{summary['lambda'] * paper_s_per_s:.1f} s, k = {summary['k']:.3f}, least "
                 "squares on the Kaplan-Meier CDF)")
    return text + f" (profile {profile})"


def run_swarm(args) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from tqdm import tqdm

    from kilobot_sim.config import load_profile
    from msg_tools import contract as C

    o = {a.name: getattr(args, a.name) for a in SWARM_ARGS}
    plans = swarm_nodes(o)  # validates before anything starts
    overrides = {"robots": args.robots}
    if args.trial_length_s > 0:
        overrides["trial_length_s"] = args.trial_length_s
    cfg = load_profile(args.profile, **overrides)
    _say_profile(args.profile)

    domain, group, shm_before = new_group("kilobot-launch-")
    log_dir = group.log_dir
    from rclpy.signals import SignalHandlerOptions

    # Ctrl-C must reach this code (to stop the children), not only rclpy's own handler
    rclpy.init(domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("kilobot_launcher")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    summaries, events, latest_step = [], [], [0]
    node.create_subscription(C.SummaryMsg, C.TOPIC_SUMMARY,
                             lambda m: summaries.append(C.summary_fields(m)), C.latched_qos())
    node.create_subscription(C.EventMsg, C.TOPIC_TRIAL_EVENTS,
                             lambda m: events.append(C.trial_event_fields(m)), C.events_qos())
    # progress from the simulated clock, keeping only the newest: never a backlog to catch up on
    node.create_subscription(C.ClockMsg, C.TOPIC_CLOCK,
                             lambda m: latest_step.__setitem__(0, C.time_to_step(m.clock, cfg.step_s)),
                             QoSProfile(depth=1))
    rc = 0
    try:
        print(f"domain {domain}, logs in {log_dir}", file=sys.stderr)
        evaluator, *controllers, simulator = plans
        simulator.parameters["event_subscribers"] = 2  # the evaluator and this launcher
        _start(group, evaluator)
        _wait(executor, lambda: summaries, 120, group, "the evaluator")
        for plan in controllers:
            _start(group, plan)
        sim = _start(group, simulator)
        activate(node, executor, group, [sim])
        total = args.trials * cfg.n_steps
        with tqdm(total=total, unit="tick", desc="lockstep", disable=True if args.no_progress else None,
                  file=sys.stderr) as bar:
            while sim.poll() is None:
                executor.spin_once(timeout_sec=0.1)
                ended = [e for e in events if e["event"] == "end"]
                started = sum(e["event"] == "start" for e in events)
                running = latest_step[0] if started > len(ended) else 0
                bar.update(max(0, min(total, len(ended) * cfg.n_steps + running) - bar.n))
                if len(ended) >= args.trials or any(e["status"] != "completed" for e in ended):
                    break  # the bar ends with the last trial, not with the processes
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
            found = sum(s >= 0 for s in end["first_passage_steps"])
            # with --json, stdout holds the JSON alone
            print(f"trial {end['trial']} {end['status']}{extra}: {found} of {end['robots']} robots "
                  f"found the target within {end['steps_done'] * end['step_s']:g} s "
                  f"(profile {args.profile})", file=sys.stderr if args.json else sys.stdout)
        s = summaries[-1] if summaries else {}
        if args.json:
            print(json.dumps({**s, "profile": args.profile}))
        else:
            print("evaluator: " + summary_sentence(s, args.robots, cfg.trial_length_s,
                                                    args.profile, cfg.paper_s_per_s))
        sim_rc = sim.wait(30)
        failed = [e for e in ends if e["status"] != "completed"]
        for e in failed:
            print(f"kilobot-swarm: error: trial {e['trial']} {e['status']}: no answer from "
                  + (", ".join(e["failed_robots"]) or "a robot"), file=sys.stderr)
        if sim_rc != 0 and not failed:
            print(f"kilobot-swarm: error: {group.describe(sim)}", file=sys.stderr)
        if len(ends) < args.trials and not failed and sim_rc == 0:
            print(f"kilobot-swarm: error: {len(ends)} of {args.trials} trials ended",
                  file=sys.stderr)
        if sim_rc != 0 or failed or len(ends) < args.trials:
            rc = 1
    except KeyboardInterrupt:
        print("interrupted: stopping every node", file=sys.stderr)
        rc = 130
    except _Failed:
        rc = 1
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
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
            clean_fastdds_shm(shm_before)
    _logs_done(group, rc, args.keep_logs)
    return rc


class _Failed(Exception):
    """A node died; the reason has been printed."""


def _logs_done(group, rc: int, keep: bool) -> None:
    """The log folder of a clean run goes (unless kept); a failed or interrupted run's stays."""
    import shutil

    if rc == 0 and not keep:
        shutil.rmtree(group.log_dir, ignore_errors=True)
    elif rc != 0:
        print(f"node logs kept in {group.log_dir}", file=sys.stderr)


def run_workers(args) -> int:
    """Batch workers (worker_<first>..) until Ctrl-C, SIGTERM or SIGHUP: 0 on a stop, 1 if a
    worker dies (naming it)."""
    o = {a.name: getattr(args, a.name) for a in WORKERS_ARGS}
    check_int("first-worker", o["first_worker"], 0, 10**6)
    plans = worker_nodes(o)  # validates before anything starts
    domain, group, shm_before = new_group("kilobot-launch-")
    print(f"domain {domain}, logs in {group.log_dir}", file=sys.stderr)
    rc = 0
    try:
        activate_alone(domain, group, [_start(group, plan) for plan in plans])
        print(f"{len(plans)} simulator workers ({', '.join(p.name for p in plans)}) serving the "
              f"evaluate protocol on domain {domain}; Ctrl-C stops them", file=sys.stderr,
              flush=True)
        while not group.failed():
            time.sleep(0.2)  # the workers do the ROS work; this only watches their processes
        for p in group.failed():
            print(f"kilobot-swarm: error: {group.describe(p)}", file=sys.stderr)
        rc = 1
    except KeyboardInterrupt:
        print("stopping every worker", file=sys.stderr)
        rc = 0
    except RuntimeError as exc:  # a worker died or refused its lifecycle transitions
        print(f"kilobot-swarm: error: {exc}", file=sys.stderr)
        rc = 1
    finally:
        group.stop()
        clean_fastdds_shm(shm_before)
    _logs_done(group, rc, args.keep_logs)
    return rc


def run_evolve(args) -> int:
    o = {a.name: getattr(args, a.name) for a in EVOLVE_ARGS}
    *workers, driver_plan = evolve_nodes(o)  # validates before anything starts
    _say_profile(args.profile)
    domain, group, shm_before = new_group("kilobot-launch-")
    log_dir = group.log_dir
    print(f"domain {domain}, logs in {log_dir}", file=sys.stderr)
    rc = 0
    try:
        started = [_start(group, plan) for plan in workers]
        Path(args.checkpoint).parent.mkdir(parents=True, exist_ok=True)
        driver = _start(group, driver_plan, log=False)
        activate_alone(domain, group, started)  # the driver meanwhile discovers them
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
    except RuntimeError as exc:  # a node died or refused its lifecycle transitions
        print(f"kilobot-swarm: error: {exc}", file=sys.stderr)
        rc = 1
    finally:
        group.stop()
        clean_fastdds_shm(shm_before)
    _logs_done(group, rc, args.keep_logs)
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
