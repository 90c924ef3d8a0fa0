"""The node graph over DDS: lockstep equals the batch engine, failures are named, bad requests
are refused, the evaluator's log survives a restart. Each test has its own ROS domain and
localhost-only discovery, and ends every process it starts."""
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from kilobot_controllers.specs import LMCRWSpec, rbn_spec
from kilobot_sim import nodes as N
from kilobot_sim.config import DEFAULT_PROFILE, load_profile
from kilobot_sim.engine import simulate
from tests.ros_graph import (call, collect_events, collect_summaries, end_event, listener,
                             node_processes, spin_until)

SIM = N.SIMULATOR
CTRL = N.CONTROLLER
#: the least reply timeout beside a CPU hog, below what a loaded machine's ticks take (a fixed
#: timeout of 50 ms still passed beside the hog on a 2-core VM; 10 ms failed)
LOADED_REPLY_TIMEOUT_S = 0.01


def ros_args(**params):
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={json.dumps(v) if isinstance(v, (list, bool)) else v}"]
    return out


@pytest.mark.parametrize("profile, controller, public_gate", [
    ("paper", "lmcrw", False), ("argos", "rbn", False),
    ("argos", "lmcrw", True)])  # the command gate on rclpy's public API (command_gate.py)
def test_lockstep_trial_with_20_controller_nodes_equals_the_batch_engine(tmp_path, profile,
                                                                         controller, public_gate):
    seconds = 120.0
    ctrl = {"controller": controller, "profile": profile, "rho": 0.75, "alpha": 1.8,
            "nodes": 20, "network_seed": 3}
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        procs = [nodes.start("ctrl_a", CTRL, "--robots", "0-9", *ros_args(**ctrl)),
                 nodes.start("ctrl_b", CTRL, "--robots", "10-19", *ros_args(**ctrl)),
                 nodes.start("sim", SIM, *ros_args(profile=profile, trial_length_s=seconds, seed=7,
                                                   evaluation=2, first_trial=3, trials=1,
                                                   public_command_gate=public_gate))]
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 300, procs)
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed" and end["trial"] == 3
    cfg = load_profile(profile, trial_length_s=seconds)
    spec = LMCRWSpec(0.75, 1.8) if controller == "lmcrw" else rbn_spec(20, 3)
    batch = simulate(cfg, spec, 7, [3], evaluation=2)
    assert np.array_equal(end["first_passage_steps"], batch.first_passage_steps[0])
    assert (batch.first_passage_steps[0] >= 0).any()  # the short trial still records hits
    assert np.array_equal(np.array(end["final_poses"]), batch.final_poses[0])


def test_20_controller_processes_beside_a_cpu_hog_finish_a_trial_equal_to_the_batch_engine(
        tmp_path):
    """One process a robot, and busy loops on both cores: the reply times stretch, late ticks
    are sent again (and answered with the same command), and the trial still completes with the
    engine's numbers. Before, a tick unanswered for reply_timeout_s failed the whole trial;
    now the timeout is 20 x the measured reply times, with this small floor."""
    seconds = 30.0
    ctrl = {"controller": "lmcrw", "profile": "paper", "rho": 0.75, "alpha": 1.8}
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        procs = [nodes.start(f"ctrl_{r}", CTRL, *ros_args(robot_id=r, **ctrl)) for r in range(20)]
        with cpu_hog():
            procs.append(nodes.start("sim", SIM, *ros_args(
                profile="paper", trial_length_s=seconds, seed=5, evaluation=1, first_trial=2,
                trials=1, reply_timeout_s=LOADED_REPLY_TIMEOUT_S, discovery_timeout_s=600.0)))
            assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 900, procs)
        log = procs[-1].log_path.read_text()
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed", log[-2000:]
    batch = simulate(load_profile("paper", trial_length_s=seconds), LMCRWSpec(0.75, 1.8), 5, [2],
                     evaluation=1)
    assert np.array_equal(end["first_passage_steps"], batch.first_passage_steps[0])
    assert np.array_equal(np.array(end["final_poses"]), batch.final_poses[0])


def test_a_stalled_controller_is_sent_its_tick_again_and_answers_it_once(tmp_path):
    """A controller process stopped (SIGSTOP) for a second mid-trial: the simulator sends the
    tick again, the controller answers the copies with the same command (not "out of order"),
    and the trial is the engine's."""
    seconds = 120.0
    ctrl = ros_args(controller="lmcrw", profile="paper")
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        keep = nodes.start("ctrl_a", CTRL, "--robots", "0-9", *ctrl)
        stalled = nodes.start("ctrl_b", CTRL, "--robots", "10-19", *ctrl)
        sim = nodes.start("sim", SIM, *ros_args(profile="paper", trial_length_s=seconds, seed=2,
                                                trials=1, reply_timeout_s=30.0))
        assert spin_until(ex, lambda: any(e["event"] == "start" for e in events), 120,
                          [keep, stalled, sim])
        os.kill(stalled.pid, signal.SIGSTOP)
        try:
            stall_until = time.monotonic() + 1.0
            while time.monotonic() < stall_until:  # the fault's length, not a wait for DDS
                ex.spin_once(timeout_sec=0.05)
        finally:
            os.kill(stalled.pid, signal.SIGCONT)
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 300,
                          [keep, stalled, sim])
        assert sim.wait(60) == 0  # its last log line written
        nodes.stop(stalled)
        sim_log, ctrl_log = sim.log_path.read_text(), stalled.log_path.read_text()
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed", sim_log[-2000:]
    resent = int(sim_log.split(" ticks sent again")[0].rsplit(" ", 1)[1])
    assert resent >= 1 and "out of order" not in ctrl_log, (sim_log[-1000:], ctrl_log[-1000:])
    batch = simulate(load_profile("paper", trial_length_s=seconds), LMCRWSpec(0.75, 1.8), 2, [0])
    assert np.array_equal(end["first_passage_steps"], batch.first_passage_steps[0])
    assert np.array_equal(np.array(end["final_poses"]), batch.final_poses[0])


def test_a_killed_controller_fails_the_trial_and_is_named(tmp_path):
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        ctrl = ros_args(controller="lmcrw", profile="paper")
        keep = nodes.start("ctrl_a", CTRL, "--robots", "0-9,11-19", *ctrl)
        doomed = nodes.start("ctrl_b", CTRL, "--robots", "10", *ctrl)
        sim = nodes.start("sim", SIM, *ros_args(profile="paper", seed=1, trials=1,
                                                reply_timeout_s=1.5))
        assert spin_until(ex, lambda: any(e["event"] == "start" for e in events), 120,
                          [keep, doomed, sim])
        nodes.stop(doomed, signal.SIGKILL)
        t0 = time.monotonic()
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 30)
        waited = time.monotonic() - t0
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "failed" and end["failed_robots"] == ["kilobot_10"]
    assert waited < 1.5 + 10
    assert "kilobot_10" in sim.log_path.read_text()


def test_stop_robot_option_continues_without_the_dead_robot(tmp_path):
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        ctrl = ros_args(controller="lmcrw", profile="argos")
        keep = nodes.start("ctrl_a", CTRL, "--robots", "1-19", *ctrl)
        doomed = nodes.start("ctrl_b", CTRL, "--robots", "0", *ctrl)
        sim = nodes.start("sim", SIM, *ros_args(profile="argos", trial_length_s=400.0, trials=1,
                                                reply_timeout_s=1.0, on_timeout="stop_robot"))
        assert spin_until(ex, lambda: any(e["event"] == "start" for e in events), 120,
                          [keep, doomed, sim])
        nodes.stop(doomed, signal.SIGKILL)
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 120)
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed" and end["stopped_robots"] == ["kilobot_0"]
    assert end["steps_done"] == 4000


LMCRW = {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}


def _refused_goals():
    """Goals the worker refuses in one line naming the field: one that would have blocked it for
    an hour (100 000 trials), an unknown controller, a short genome, a genome value and a trial
    index out of range, too many trials, an unknown override. (Texts no typed goal can carry,
    unreadable JSON and 2**70 in a genome, are the server's own tests: tests/test_protocol.py.)"""
    from tests.ros_graph import evaluate_goal

    return [
        (evaluate_goal("huge", LMCRW, seed=1, trials=100_000), "robot-ticks"),
        (evaluate_goal("ppo", {"name": "ppo"}, seed=1, trials=5), "controller.name"),
        (evaluate_goal("short", {"name": "bn", "genome": [0] * 779}, seed=1, trials=5), "genome"),
        (evaluate_goal("g3", {"name": "bn", "genome": [3] * 780}, seed=1, trials=2), "genome"),
        (evaluate_goal("t63", LMCRW, seed=1, trial_indices=[2**63 - 1]), "trial_indices"),
        (evaluate_goal("many", LMCRW, seed=1, trials=10**9), "trials"),
        (evaluate_goal("typo", LMCRW, seed=1, trials=2, overrides={"trial_lenght_s": 60.0}),
         "trial_lenght_s"),
    ]


def test_huge_and_bad_goals_are_refused_and_the_worker_keeps_serving(tmp_path):
    from action_msgs.msg import GoalStatus

    from msg_tools import contract as C
    from tests.ros_graph import action_client, evaluate_goal, run_goal

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        # small engine calls: the good goal below runs in several chunks
        worker = nodes.start("worker", SIM, *ros_args(lockstep=False, chunk_robot_ticks=10_000),
                             "-r", "__node:=worker_1")
        client = action_client(node, ex, "/worker_1", [worker])
        for goal, word in _refused_goals():
            status, result = run_goal(ex, client, goal, [worker], timeout=60)
            assert status == GoalStatus.STATUS_ABORTED and result.status == "refused" \
                and word in result.reason, (goal.request_id, result.reason)
        good = evaluate_goal("d", LMCRW, seed=4, trials=3, overrides={"trial_length_s": 60.0})
        status, result = run_goal(ex, client, good, [worker])
        assert worker.poll() is None
    batch = simulate(load_profile(DEFAULT_PROFILE, trial_length_s=60.0), LMCRWSpec(0.75, 1.8), 4, 3)
    fields = C.evaluate_result_fields(result)
    assert status == GoalStatus.STATUS_SUCCEEDED and fields["trials"] == [0, 1, 2]
    assert np.array_equal(fields["first_passage_steps"], batch.first_passage_steps)


def test_a_running_goal_is_cancelled_and_the_node_answers_meanwhile(tmp_path):
    from action_msgs.msg import GoalStatus
    from rcl_interfaces.srv import DescribeParameters, SetParameters
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue

    from tests.ros_graph import accepted_goal, action_client, evaluate_goal, goal_result

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", SIM, *ros_args(lockstep=False, chunk_robot_ticks=200_000,
                                                      max_queued_requests=1),
                             "-r", "__node:=worker_1")
        client = action_client(node, ex, "/worker_1", [worker])
        done = []
        long = accepted_goal(ex, client, evaluate_goal("long", LMCRW, seed=1, trials=1000,
                                                       overrides={"trial_length_s": 300.0}),
                             [worker], lambda f: done.append(f.feedback.trials_done))
        # a chunk done (the heartbeat's feedback may still say 0 trials on a loaded machine)
        assert spin_until(ex, lambda: any(n > 0 for n in done), 120, [worker])
        # while it runs: parameter services answer, read-only parameters say so and refuse
        req = DescribeParameters.Request(names=["seed"])
        desc = call(node, ex, DescribeParameters, "/worker_1/describe_parameters", req, 30)
        assert desc.descriptors[0].read_only and desc.descriptors[0].description
        assert desc.descriptors[0].integer_range[0].from_value == 0
        sp = SetParameters.Request(parameters=[Parameter(name="seed", value=ParameterValue(
            type=ParameterType.PARAMETER_INTEGER, integer_value=5))])
        assert not call(node, ex, SetParameters, "/worker_1/set_parameters", sp, 30).results[0].successful
        # a second goal waits its turn
        nxt = evaluate_goal("next", LMCRW, seed=2, trials=2, overrides={"trial_length_s": 60.0})
        queued = accepted_goal(ex, client, nxt, [worker])
        assert spin_until(ex, lambda: _goal_lines(worker, "next", "accepted:"), 30, [worker])
        # the queue (1) is full: busy; the same goal sent again is not queued twice; its id
        # with another goal is refused
        third = evaluate_goal("third", LMCRW, seed=3, trials=2)
        busy = goal_result(ex, accepted_goal(ex, client, third, [worker]), [worker], 30)
        again = accepted_goal(ex, client, nxt, [worker])
        other = goal_result(ex, accepted_goal(ex, client, evaluate_goal("next", LMCRW, seed=9,
                                                                         trials=2), [worker]),
                            [worker], 30)
        long.cancel_goal_async()
        cancelled = goal_result(ex, long, [worker], 60)
        ends = [goal_result(ex, h, [worker], 120) for h in (queued, again)]
        assert worker.poll() is None
    assert busy[0] == GoalStatus.STATUS_ABORTED and busy[1].status == "busy"
    assert other[0] == GoalStatus.STATUS_ABORTED and other[1].status == "refused"
    assert "id" in other[1].reason
    assert cancelled[0] == GoalStatus.STATUS_CANCELED and cancelled[1].status == "cancelled"
    stopped_after = [int(n) for n in _goal_lines(worker, "long", r"cancelled after (\d+) of 1000")]
    assert len(stopped_after) == 1 and 0 < stopped_after[0] < 1000
    # the queued goal and its re-sent copy: one run, both succeed with its result
    assert [e[0] for e in ends] == [GoalStatus.STATUS_SUCCEEDED] * 2
    assert ends[0][1].engine_s == ends[1][1].engine_s
    assert len(_goal_lines(worker, "next", "accepted:")) == 1
    assert len(_goal_lines(worker, "next", "done:")) == 1


def _goal_lines(proc, id, what):
    """What a worker's log says of goal id (re.findall of `goal '<id>' <what>`)."""
    return re.findall(rf"goal '{re.escape(id)}' {what}", proc.log_path.read_text())


def _client_process(domain, out, seeds):
    """4 of these at once against one worker: the old protocol mixed their results up."""
    code = f"""
import json, rclpy
from rclpy.executors import SingleThreadedExecutor
from kilobot_sim.nodes.worker_pool import WorkerPool
from msg_tools.evaluate import request_text
rclpy.init(domain_id={domain})
node = rclpy.create_node("client")
ex = SingleThreadedExecutor(); ex.add_node(node)
pool = WorkerPool(node, ex, job_timeout_s=120.0, prefix="/shared_worker")
reqs = [request_text("r", {json.dumps(LMCRW)}, seed=s, trials=2, overrides={{"trial_length_s": 30.0}})
        for s in {seeds!r}]
res = pool.run(reqs)
open({str(out)!r}, "w").write(json.dumps([r["first_passage_steps"] for r in res]))
node.destroy_node(); rclpy.shutdown()
"""
    return code


def test_concurrent_clients_each_get_their_own_results(tmp_path):
    from tests.ros_graph import ros_env

    with node_processes(tmp_path) as nodes:
        nodes.start("worker", SIM, *ros_args(lockstep=False), "-r", "__node:=shared_worker")
        seeds = {c: [10 * c + k for k in range(5)] for c in range(4)}
        procs = [subprocess.Popen([sys.executable, "-c",
                                   _client_process(nodes.domain, tmp_path / f"c{c}.json", seeds[c])],
                                  env=ros_env(nodes.domain), stdout=subprocess.DEVNULL,
                                  stderr=open(tmp_path / f"c{c}.log", "w"), start_new_session=True)
                 for c in range(4)]
        nodes.procs.extend(procs)
        for p in procs:
            p.wait(300)
            assert p.returncode == 0, (tmp_path / f"c{procs.index(p)}.log").read_text()[-2000:]
    cfg = load_profile(DEFAULT_PROFILE, trial_length_s=30.0)
    for c in range(4):
        got = json.loads((tmp_path / f"c{c}.json").read_text())
        for seed, steps in zip(seeds[c], got):
            assert steps == simulate(cfg, LMCRWSpec(0.75, 1.8), seed, 2).first_passage_steps.tolist()


def test_evaluator_log_survives_a_restart(tmp_path):
    from msg_tools import contract as C

    log = tmp_path / "log.jsonl"
    ends = [end_event(t, [10 * (t + 1), -1]) for t in range(3)]
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events_pub = node.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.events_qos())
        summaries = collect_summaries(node)
        ev = nodes.start("evaluator", N.EVALUATOR, *ros_args(log_path=str(log)))
        assert spin_until(ex, lambda: events_pub.get_subscription_count() > 0, 60, [ev])
        for end in ends[:2]:
            events_pub.publish(end)
        assert spin_until(ex, lambda: summaries and summaries[-1]["trials"] == 2, 60, [ev])
        nodes.stop(ev, signal.SIGKILL)  # a crash
        node.destroy_publisher(events_pub)
        summaries.clear()
        ev2 = nodes.start("evaluator2", N.EVALUATOR, *ros_args(log_path=str(log)))
        # the restarted evaluator announces what it read back from its log
        assert spin_until(ex, lambda: summaries and summaries[-1]["trials"] == 2, 60, [ev2])
        reply = call(node, ex, C.SummarySrv, C.SERVICE_SUMMARY, C.SummarySrv.Request())
        assert C.summary_fields(reply.summary)["trials"] == 2
        events_pub = node.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.events_qos())
        assert spin_until(ex, lambda: events_pub.get_subscription_count() > 0, 60, [ev2])
        events_pub.publish(ends[2])
        summaries.clear()
        assert spin_until(ex, lambda: summaries and summaries[-1]["trials"] == 3, 60, [ev2])
    assert summaries[-1]["n"] == 6 and summaries[-1]["fraction_found"] == 0.5


GA = dict(nodes=6, population=6, trials_per_individual=2, seed=3, generations=2,
          profile="argos", trial_length_s=120.0)


def run_driver(nodes, tmp_path, name, workers, kill_one=False, **extra):
    started = [nodes.start(f"{name}_worker{w}", N.WORKER, "--ros-args", "-r",
                           f"__node:={name}_worker_{w}") for w in range(workers)]
    checkpoint = tmp_path / f"{name}.jsonl"
    driver = nodes.start(f"{name}_driver", N.GA_DRIVER,
                         *ros_args(checkpoint=str(checkpoint), **{**GA, **extra}))
    if kill_one:
        # once generation 0 is done both workers are busy with generation 1's jobs
        deadline = time.monotonic() + 120
        while "generation 0:" not in driver.log_path.read_text() and time.monotonic() < deadline:
            time.sleep(0.02)  # polling the driver's own log, not waiting for DDS
        nodes.stop(started[-1], signal.SIGKILL)
    driver.wait(300)
    for w in started:
        nodes.stop(w)
    assert driver.returncode == 0, driver.log_path.read_text()[-3000:]
    lines = checkpoint.read_text().splitlines()[1:]
    return [json.loads(line) for line in lines], driver.log_path.read_text()


def test_ga_driver_gives_the_same_generations_with_one_or_two_workers(tmp_path):
    from kilobot_sim.evolution import Evolution, EvolutionSettings, evaluate_locally

    with node_processes(tmp_path) as nodes:
        one, _ = run_driver(nodes, tmp_path, "one", 1)
        two, out = run_driver(nodes, tmp_path, "two", 2)
    assert [g["t_f"] for g in one] == [g["t_f"] for g in two]
    assert "generation 1: best t_f" in out
    # and the same as evolving without DDS on the batch engine
    settings = EvolutionSettings(nodes=6, population=6, trials_per_individual=2, seed=3)
    ev = Evolution(settings)
    cfg = load_profile("argos", trial_length_s=120.0)
    for _ in range(2):
        ev.tell(*evaluate_locally(cfg, ev.ask()))
    assert [h["t_f"] for h in ev.history] == [g["t_f"] for g in one]


def test_ga_driver_survives_a_killed_worker(tmp_path):
    slow = dict(profile="paper", trial_length_s=3000.0, trials_per_individual=8)
    with node_processes(tmp_path) as nodes:
        ref, _ = run_driver(nodes, tmp_path, "ref", 1, **slow)
        got, out = run_driver(nodes, tmp_path, "kill", 2, kill_one=True, job_timeout_s=5.0, **slow)
    assert [g["t_f"] for g in got] == [g["t_f"] for g in ref]
    assert "did not answer job" in out and "re-sending" in out


def _children_cmdlines(pid: int) -> list[str]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
                if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(open(f"/proc/{entry}/cmdline").read().replace("\0", " "))
            except (OSError, ValueError, IndexError):
                continue
    return out


def test_launch_workers_serves_goals_until_sighup_and_keeps_logs_only_on_request(tmp_path):
    """`launch workers` beside workers.launch.py (before, only ros2 launch had it); SIGHUP (a
    closed terminal) stops it as SIGTERM does."""
    from msg_tools import contract as C
    from tests.ros_graph import action_client, evaluate_goal, fresh_domain, ros_env, run_goal

    domain = fresh_domain()
    launch = subprocess.Popen([sys.executable, "-m", "kilobot_sim.commands", "launch", "workers",
                               "--workers", "1", "--first-worker", "3", "--keep-logs"],
                              env=ros_env(domain), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        # its line says the workers are active (configured and activated through their
        # lifecycle services): a goal sent before could be answered busy
        head = []
        while not (head and "serving the evaluate protocol" in head[-1]):
            head.append(launch.stdout.readline())
            assert head[-1], "".join(head)
        with listener(domain) as (node, ex):
            client = action_client(node, ex, "/worker_3", [launch])
            _, result = run_goal(ex, client, evaluate_goal("w", LMCRW, seed=2, trials=2,
                                                           overrides={"trial_length_s": 30.0}),
                                 [launch])
            done = C.evaluate_result_fields(result)
        children = _children(launch.pid)
        launch.send_signal(signal.SIGHUP)
        out, _ = launch.communicate(timeout=60)
        out = "".join(head) + out
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait(10)
    assert launch.returncode == 0 and "Traceback" not in out, out
    assert children and not any(_alive(p) for p in children)
    batch = simulate(load_profile(DEFAULT_PROFILE, trial_length_s=30.0), LMCRWSpec(0.75, 1.8), 2, 2)
    assert done["first_passage_steps"] == batch.first_passage_steps.tolist()
    logs = _launch_logs(out)
    assert logs and all(log.is_file() for log in logs)  # --keep-logs
    for log in logs:
        log.unlink()
    logs[0].parent.rmdir()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_interrupted_launch_leaves_no_process_and_no_shared_memory(tmp_path, sig):
    from kilobot_sim.nodes.processes import fastdds_shm_files
    from tests.ros_graph import fresh_domain, ros_env

    before = fastdds_shm_files()
    launch = subprocess.Popen([sys.executable, "-m", "kilobot_sim.commands", "launch", "swarm",
                               "--robots", "20", "--processes", "2", "--no-progress",
                               "--log", str(tmp_path / "log.jsonl")],
                              env=ros_env(fresh_domain()), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while not any(N.SIMULATOR in c for c in _children_cmdlines(launch.pid)):
        assert time.monotonic() < deadline and launch.poll() is None
        time.sleep(0.1)  # polling the process table, not waiting for DDS
    children = _children(launch.pid)  # this launch's own, not other runs on the machine
    launch.send_signal(sig)
    out, _ = launch.communicate(timeout=60)
    assert launch.returncode == 130 and "stopping every node" in out
    assert len(children) >= 4 and not any(_alive(p) for p in children)
    assert "Traceback" not in out
    for log in _launch_logs(out):
        assert "Traceback" not in log.read_text(), log
    assert _leaked_shm(before) == set()


@pytest.mark.parametrize("module", [SIM, "kilobot_sim.commands"])
def test_ctrl_c_while_still_importing_is_one_line(tmp_path, module):
    """Before, Ctrl-C during the seconds of imports gave a KeyboardInterrupt traceback."""
    from tests.ros_graph import fresh_domain, ros_env

    args = ["--ros-args", "-p", "lockstep:=false"] if module == SIM else ["evaluate"]
    proc = subprocess.Popen([sys.executable, "-m", module, *args], env=ros_env(fresh_domain()),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while True:  # the process table: llvmlite loaded means numba is being imported
            assert time.monotonic() < deadline and proc.poll() is None
            try:
                if "llvmlite" in open(f"/proc/{proc.pid}/maps").read():
                    break
            except OSError:
                pass
            time.sleep(0.01)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 1, err
    assert proc.returncode in (130, 0), err


def test_sighup_stops_a_node_cleanly_and_leaves_no_shared_memory(tmp_path):
    """Before, SIGHUP's default action ended a node without rclpy's shutdown: its Fast DDS
    shared memory stayed behind."""
    from kilobot_sim.nodes.processes import fastdds_shm_files
    from tests.ros_graph import action_client

    before = fastdds_shm_files()
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", SIM, *ros_args(lockstep=False), "-r", "__node:=hup")
        action_client(node, ex, "/hup", [worker])  # up and serving
        os.killpg(worker.pid, signal.SIGHUP)
        assert worker.wait(30) == 0
        log = worker.log_path.read_text()
    assert "Traceback" not in log, log
    assert _leaked_shm(before) == set()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_busy_worker_stops_on_a_signal_without_waiting_for_its_engine_call(tmp_path, sig):
    """One engine call of about a minute (4000 paper trials in one chunk). Before, the node
    shut down and then waited for the call to end before the process exited."""
    from tests.ros_graph import accepted_goal, action_client, evaluate_goal

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", SIM, *ros_args(lockstep=False, chunk_robot_ticks=10**12,
                                                      max_request_robot_ticks=10**12),
                             "-r", "__node:=busy_1")
        client = action_client(node, ex, "/busy_1", [worker])
        heard = []
        accepted_goal(ex, client, evaluate_goal("long", LMCRW, seed=1, trials=4000), [worker],
                      heard.append)
        # the heartbeat says it runs (it is sent only while a goal is on the engine thread)
        assert spin_until(ex, lambda: heard, 60, [worker])
        os.killpg(worker.pid, sig)
        assert worker.wait(20) == 0, worker.log_path.read_text()[-2000:]
        assert not _goal_lines(worker, "long", "done")
    assert "Traceback" not in worker.log_path.read_text()


def _leaked_shm(before: set) -> set:
    """Fast DDS segments that appeared since `before` and that no live process maps (other runs
    on the machine have segments of their own, in use)."""
    from kilobot_sim.nodes.processes import _mapped_shm_files, fastdds_shm_files

    used = _mapped_shm_files()

    def base(name):
        name = name[4:] if name.startswith("sem.") else name
        return name.removesuffix("_mutex").removesuffix("_el")

    return {n for n in fastdds_shm_files() - before if n not in used and base(n) not in used
            and base(n) + "_el" not in used}


def _launch_logs(out: str):
    """The node logs of a launch, from its 'logs in DIR' line."""
    from pathlib import Path

    for line in out.splitlines():
        if ", logs in " in line:
            return sorted(Path(line.split(", logs in ", 1)[1].strip()).glob("*.log"))
    return []


@contextlib.contextmanager
def cpu_hog(processes: int = 2):
    """Busy loops on every core, ended (and reaped) on leaving."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(processes)]
    try:
        yield hogs
    finally:
        for h in hogs:
            h.kill()
            h.wait(10)


def _end_event(t, robots=2):
    return end_event(t, [1 + t % 90] + [-1] * (robots - 1))


def test_the_evaluator_logs_a_2000_event_burst_and_every_event_sent_while_it_was_stalled(tmp_path):
    """Beside a CPU hog on both cores. Before, every event refitted Kaplan-Meier and the Weibull
    over the whole log: 218 of 2000 events were logged within 180 s on a loaded machine."""
    from msg_tools import contract as C

    log = tmp_path / "log.jsonl"

    end = _end_event
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        pub = node.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.events_qos())
        summaries = collect_summaries(node)
        ev = nodes.start("evaluator", N.EVALUATOR, *ros_args(log_path=str(log)))
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0 and summaries, 60, [ev])
        with cpu_hog():
            for t in range(2000):
                pub.publish(end(t))
            assert spin_until(ex, lambda: summaries[-1]["trials"] == 2000, 180, [ev]), \
                summaries[-1]
        # a stalled evaluator: 30 events while it is stopped for 15 s
        os.kill(ev.pid, signal.SIGSTOP)
        try:
            stalled_until = time.monotonic() + 15.0
            for t in range(2000, 2030):
                pub.publish(end(t))
                ex.spin_once(timeout_sec=0.3)
            while time.monotonic() < stalled_until:  # the fault's length, not a wait for DDS
                ex.spin_once(timeout_sec=0.1)
        finally:
            os.kill(ev.pid, signal.SIGCONT)
        assert spin_until(ex, lambda: summaries[-1]["trials"] == 2030, 120, [ev]), summaries[-1]
    trials = [json.loads(line) for line in log.read_text().splitlines()]
    assert sorted(r["trial"] for r in trials if r["type"] == "trial") == list(range(2030))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_events_the_evaluators_reader_holds_are_logged_when_it_stops(tmp_path, sig):
    """Every event its reader has acknowledged is in the log once the evaluator has stopped
    (before, those the executor had not handed over yet were lost)."""
    from rclpy.duration import Duration

    from msg_tools import contract as C

    log = tmp_path / "log.jsonl"
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        pub = node.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.events_qos())
        summaries = collect_summaries(node)
        ev = nodes.start("evaluator", N.EVALUATOR, *ros_args(log_path=str(log)))
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0 and summaries, 60, [ev])
        os.kill(ev.pid, signal.SIGSTOP)  # its executor takes nothing while the burst arrives
        try:
            for t in range(3000):
                pub.publish(_end_event(t, robots=20))
        finally:
            os.kill(ev.pid, signal.SIGCONT)
        assert pub.wait_for_all_acked(Duration(seconds=120))  # all in the evaluator's reader
        os.kill(ev.pid, sig)
        assert ev.wait(60) == 0, ev.log_path.read_text()[-2000:]
    trials = [json.loads(line) for line in log.read_text().splitlines()]
    assert sorted(r["trial"] for r in trials if r["type"] == "trial") == list(range(3000))


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
                if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry))
            except (OSError, ValueError, IndexError):
                continue
    return out


def _alive(pid: int) -> bool:
    try:
        return "zombie" not in open(f"/proc/{pid}/status").read().lower()
    except OSError:
        return False


def _start_launch(tmp_path, *args):
    from tests.ros_graph import fresh_domain, ros_env

    err = open(tmp_path / "launch.err", "w")
    return subprocess.Popen([sys.executable, "-m", "kilobot_sim.commands", "launch", *args],
                            env=ros_env(fresh_domain()), stdout=subprocess.DEVNULL, stderr=err,
                            text=True, start_new_session=True)


def _wait_for_children(launch, modules, timeout=120):
    deadline = time.monotonic() + timeout
    while True:
        cmds = {pid: open(f"/proc/{pid}/cmdline").read().replace("\0", " ")
                for pid in _children(launch.pid)
                if os.path.exists(f"/proc/{pid}/cmdline")}
        if all(any(m in c for c in cmds.values()) for m in modules):
            return cmds
        assert time.monotonic() < deadline and launch.poll() is None
        time.sleep(0.1)  # polling the process table, not waiting for DDS


@pytest.mark.parametrize("group", ["swarm", "swarm with a stopped controller", "evolve"])
def test_a_sigkilled_launcher_leaves_no_child_after_5_s(tmp_path, group):
    """A stopped (SIGSTOP) controller too: before, it kept its SIGTERM pending and lived on."""
    from kilobot_sim.nodes.processes import clean_fastdds_shm, fastdds_shm_files

    before = fastdds_shm_files()
    if group.startswith("swarm"):
        launch = _start_launch(tmp_path, "swarm", "--robots", "4", "--processes", "2",
                               "--no-progress", "--log", str(tmp_path / "log.jsonl"))
        modules = [N.SIMULATOR, N.CONTROLLER, N.EVALUATOR]
    else:
        launch = _start_launch(tmp_path, "evolve", "--nodes", "6", "--workers", "2",
                               "--population", "6", "--generations", "100",
                               "--trial-length-s", "600", "--checkpoint",
                               str(tmp_path / "ck.jsonl"))
        modules = [N.WORKER, N.GA_DRIVER]
    try:
        cmds = _wait_for_children(launch, modules)
        children = list(cmds)
        if group.endswith("stopped controller"):
            os.kill(next(p for p, c in cmds.items() if N.CONTROLLER in c), signal.SIGSTOP)
        os.kill(launch.pid, signal.SIGKILL)
        launch.wait(10)
        deadline = time.monotonic() + 5.0
        while any(_alive(p) for p in children) and time.monotonic() < deadline:
            time.sleep(0.1)  # the children's own exit, not DDS
        survivors = [p for p in children if _alive(p)]
    finally:
        for pid in _children(launch.pid) + children:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        clean_fastdds_shm(before)
    assert survivors == []


def test_a_killed_controller_gives_a_non_zero_exit_that_names_its_robots(tmp_path):
    launch = _start_launch(tmp_path, "swarm", "--robots", "4", "--processes", "2",
                           "--reply-timeout-s", "1", "--no-progress",
                           "--log", str(tmp_path / "log.jsonl"))
    try:
        cmds = _wait_for_children(launch, [N.SIMULATOR, N.CONTROLLER + " --robots 1,3"])
        victim = next(pid for pid, c in cmds.items() if "1,3" in c)
        os.kill(victim, signal.SIGKILL)
        launch.wait(60)
    finally:
        if launch.poll() is None:
            launch.send_signal(signal.SIGINT)
            launch.wait(30)
    err = (tmp_path / "launch.err").read_text()
    assert launch.returncode == 1, err
    assert "kilobot_1" in err and "kilobot_3" in err and "Traceback" not in err


def test_the_command_gate_falls_back_to_the_public_api_without_rclpys_internals(monkeypatch):
    """WaitSetGate reads rclpy internals; where they are missing the simulator still runs, on
    ExecutorGate (whose trials the lockstep test above compares with the batch engine)."""
    import rclpy
    from rclpy.node import Node

    from kilobot_sim.nodes import command_gate as G
    from tests.ros_graph import fresh_domain

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=fresh_domain())
    try:
        node = Node("gate_probe", context=ctx)
        gate = G.command_gate(node, 3, lambda robot, msg: None)
        assert isinstance(gate, G.WaitSetGate) and gate.poll(0.01) == 0
        gate.destroy()
        class Changed(G.WaitSetGate):  # an rclpy whose internals moved
            def __init__(self, *args):
                raise AttributeError("module 'rclpy_implementation' has no attribute 'WaitSet'")

        monkeypatch.setattr(G, "WaitSetGate", Changed)
        gate = G.command_gate(node, 3, lambda robot, msg: None)
        assert isinstance(gate, G.ExecutorGate) and gate.poll(0.01) == 0
        gate.destroy()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
