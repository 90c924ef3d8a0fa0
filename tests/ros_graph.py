"""Helpers for DDS tests: an isolated domain, node processes that always end, a listener node."""
import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

_next_domain = [100 + os.getpid() % 60]


def fresh_domain() -> int:
    """A ROS domain of its own for each test of this run (100..229)."""
    _next_domain[0] = 100 + (_next_domain[0] - 100 + 1) % 130
    return _next_domain[0]


def ros_env(domain: int) -> dict:
    from kilobot_sim.nodes.processes import dds_environment

    env = dds_environment(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)  # always the test's own domain
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONFAULTHANDLER"] = "1"  # a node that crashes leaves its threads' stacks in its log
    return env


class NodeProcesses:
    def __init__(self, domain: int, log_dir):
        self.domain, self.log_dir, self.procs = domain, log_dir, []

    def start(self, name: str, module: str, *args: str) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "w")
        proc = subprocess.Popen([sys.executable, "-m", module, *args], env=ros_env(self.domain),
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        proc.log_path = self.log_dir / f"{name}.log"
        self.procs.append(proc)
        return proc

    def stop(self, proc, sig=signal.SIGINT, timeout=10.0):
        if proc.poll() is None:
            os.killpg(proc.pid, sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)

    def stop_all(self):
        for proc in self.procs:
            self.stop(proc)


@contextmanager
def node_processes(tmp_path):
    from kilobot_sim.nodes.processes import clean_fastdds_shm, fastdds_shm_files

    domain = fresh_domain()
    group = NodeProcesses(domain, tmp_path)
    before = fastdds_shm_files()
    try:
        yield group
    finally:
        group.stop_all()
        assert all(p.poll() is not None for p in group.procs)
        clean_fastdds_shm(before)


@contextmanager
def listener(domain: int):
    """An rclpy context on the test's domain with one node; yields (node, executor)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("test_listener", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def spin_until(executor, predicate, timeout: float, procs=()):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        for p in procs:
            if p.poll() is not None and p.returncode not in (0, None):
                raise AssertionError(f"{p.args} exited with {p.returncode}: "
                                     + p.log_path.read_text()[-2000:])
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def collect_events(node, topic: str | None = None, qos=None) -> list[dict]:
    """The trial events on topic (kilobot/trial_events), as their dicts, as they arrive."""
    from msg_tools import contract as C

    events = []
    node.create_subscription(C.EventMsg, topic or C.TOPIC_TRIAL_EVENTS,
                             lambda m: events.append(C.trial_event_fields(m)),
                             qos or C.events_qos())
    return events


def collect_summaries(node, topic: str | None = None) -> list[dict]:
    """The evaluator's summaries on topic (kilobot/summary, latched), as their dicts."""
    from msg_tools import contract as C

    summaries = []
    node.create_subscription(C.SummaryMsg, topic or C.TOPIC_SUMMARY,
                             lambda m: summaries.append(C.summary_fields(m)), C.latched_qos())
    return summaries


def end_event(trial: int, first_passage_steps: list[int], n_steps: int = 100,
              step_s: float = 1.0, seed: int = 1, evaluation: int = 0):
    """A completed trial's typed END event, as the simulator sends it, for an evaluator to log
    (robots at the arena's centre, none stopped)."""
    from msg_tools import contract as C

    robots = len(first_passage_steps)
    return C.trial_event_msg(C.trial_event(
        "end", trial=trial, seed=seed, evaluation=evaluation, status="completed", robots=robots,
        steps_done=n_steps, n_steps=n_steps, step_s=step_s,
        first_passage_steps=first_passage_steps, final_poses=[[0.0, 0.0, 0.0]] * robots,
        failed_robots=[], stopped_robots=[], wall_s=0.0))


def call(node, executor, srv_type, name, request, timeout=60.0):
    client = node.create_client(srv_type, name)
    assert spin_until(executor, client.service_is_ready, 60), f"service {name} not discovered"
    future = client.call_async(request)
    assert spin_until(executor, future.done, timeout), f"no answer from {name}"
    node.destroy_client(client)
    return future.result()


def evaluate_goal(id: str, controller: dict, **request):
    """An Evaluate goal of the string protocol's request fields (msg_tools.evaluate.request_text's
    arguments, unchecked: a test may build a goal the worker must refuse), request_id id."""
    from msg_tools import contract as C
    from msg_tools.evaluate import request_text

    return C.evaluate_goal_msg(json.loads(request_text(id, controller, **request)))


def action_client(node, executor, worker: str, procs=()):
    """An ActionClient of a worker's Evaluate action (fully qualified worker name), once its
    server answers."""
    from rclpy.action import ActionClient

    from msg_tools import contract as C

    client = ActionClient(node, C.evaluate_action(), C.evaluate_action_name(worker))
    assert spin_until(executor, client.server_is_ready, 60, procs), f"{worker}'s action not found"
    return client


def accepted_goal(executor, client, goal, procs=(), feedback=None, resend_s=15.0):
    """The handle of an Evaluate goal, once the worker has accepted it. A goal unanswered for
    resend_s is sent again, as a WorkerPool does (a goal response can be lost while discovery
    is still matching the worker's writer with this client's reader); the worker holds one goal
    of a request_id however often it comes, so a re-sent goal that has one never runs twice."""
    if not goal.request_id:
        resend_s = 60.0  # without one, a re-sent goal would be a second goal
    sent = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        sent.append(client.send_goal_async(goal, feedback_callback=feedback))
        if spin_until(executor, lambda: any(s.done() for s in sent),
                      min(resend_s, deadline - time.monotonic()), procs):
            break
    answered = [s for s in sent if s.done()]
    assert answered, f"no goal response to {len(sent)} sends in 60 s"
    assert answered[0].result().accepted
    return answered[0].result()


def goal_result(executor, handle, procs=(), timeout=300):
    """(the goal's final status code, its result)."""
    done = handle.get_result_async()
    assert spin_until(executor, done.done, timeout, procs)
    return done.result().status, done.result().result


def run_goal(executor, client, goal, procs=(), feedback=None, timeout=300):
    """(final status code, result) of a goal sent and accepted (accepted_goal, goal_result)."""
    return goal_result(executor, accepted_goal(executor, client, goal, procs, feedback), procs,
                       timeout)
