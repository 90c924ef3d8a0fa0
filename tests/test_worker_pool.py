"""The worker pool over the Evaluate action: a re-sent goal runs once and ends every action goal
of its id, a busy worker is asked again, a stopping pool cancels what it still has out, and a
result whose sha256 is not that of the goal sent is never taken. (Two pools on one worker get
their own results: tests/test_ros_graph.py's concurrent clients.)"""
import re
import threading

import pytest

from kilobot_controllers.specs import LMCRWSpec
from kilobot_sim import nodes as N
from kilobot_sim.config import DEFAULT_PROFILE, load_profile
from kilobot_sim.engine import simulate
from kilobot_sim.nodes.worker_pool import WorkerPool
from msg_tools import contract as C
from msg_tools import evaluate as E
from tests.ros_graph import (accepted_goal, action_client, evaluate_goal, goal_result,
                              listener, node_processes, spin_until)

pytestmark = pytest.mark.ros

LMCRW = {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}


def _request(seed, trials=2, trial_length_s=30.0):
    return E.request_text("r", LMCRW, seed=seed, trials=trials,
                          overrides={"trial_length_s": trial_length_s})


def _goal(id, seed, trials, trial_length_s=600.0):
    """An Evaluate goal with its request_id."""
    return evaluate_goal(id, LMCRW, seed=seed, trials=trials,
                         overrides={"trial_length_s": trial_length_s})


def _steps(seed, trials=2, trial_length_s=30.0):
    cfg = load_profile(DEFAULT_PROFILE, trial_length_s=trial_length_s)
    return simulate(cfg, LMCRWSpec(0.75, 1.8), seed, trials).first_passage_steps.tolist()


def _discovered(ex, pool, names, procs=()):
    assert spin_until(ex, lambda: pool.discover() or set(pool.core.workers) == set(names), 60,
                      procs), f"workers {names} not discovered"


def _log_lines(proc, id, what):
    return re.findall(rf"goal '{re.escape(id)}' {what}", proc.log_path.read_text())


def test_a_re_sent_goal_runs_once_and_every_goal_of_its_id_ends_with_its_result(tmp_path):
    from action_msgs.msg import GoalStatus

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", N.WORKER, "--ros-args", "-r", "__node:=resend_worker")
        client = action_client(node, ex, "/resend_worker", [worker])
        # one goal answered first (re-sent until it is), so that the two raw sends below are
        # not lost to discovery still under way
        accepted_goal(ex, client, _goal("warm-up", 1, 1, 60.0), [worker], resend_s=5.0)
        goal = _goal("twice", 3, 3, 60.0)
        # the second goal before the first's answer, as a client that heard nothing re-sends
        sent = [client.send_goal_async(goal), client.send_goal_async(goal)]
        assert spin_until(ex, lambda: all(s.done() for s in sent), 60, [worker])
        ends = [s.result().get_result_async() for s in sent]
        assert spin_until(ex, lambda: all(e.done() for e in ends), 120, [worker])
        # a pool that re-sends every goal until it hears an acceptance
        pool = WorkerPool(node, ex, prefix="/resend_worker", resend_s=0.0)
        _discovered(ex, pool, ["/resend_worker"], [worker])
        results = pool.run([_request(s) for s in range(3)])
        ids = [f"{pool.core.client}/{k}" for k in (1, 2, 3)]
    assert [e.result().status for e in ends] == [GoalStatus.STATUS_SUCCEEDED] * 2
    first, second = (e.result().result for e in ends)
    assert first.first_passage_steps == second.first_passage_steps
    assert first.engine_s == second.engine_s  # one run's engine time: the same result
    assert C.evaluate_result_fields(first)["first_passage_steps"] == _steps(3, 3, 60.0)
    assert len(_log_lines(worker, "twice", "received")) == 2
    assert len(_log_lines(worker, "twice", "accepted:")) == 1
    assert len(_log_lines(worker, "twice", "done:")) == 1
    assert [r["first_passage_steps"] for r in results] == [_steps(s) for s in range(3)]
    assert all(len(_log_lines(worker, id, "done:")) == 1 for id in ids)


def _pool_in_thread(domain, prefix, requests, out):
    """A pool on a context of its own, run on a thread (the test's executor stays free)."""
    def run():
        with listener(domain) as (node, ex):
            pool = WorkerPool(node, ex, prefix=prefix)
            out["client"] = pool.core.client
            out["results"] = pool.run(requests)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_a_busy_worker_is_asked_again_until_it_takes_the_goal(tmp_path):
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", N.WORKER, "--ros-args", "-r", "__node:=busy_worker",
                             "-p", "max_queued_requests:=1", "-p", "chunk_robot_ticks:=100000")
        client = action_client(node, ex, "/busy_worker", [worker])
        # one goal running (long) and one queued: the queue is full
        held = [accepted_goal(ex, client, _goal(id, 1, trials), [worker])
                for id, trials in (("long", 1000), ("queued", 1))]
        assert spin_until(ex, lambda: _log_lines(worker, "queued", "accepted:"), 60, [worker])
        out = {}
        thread = _pool_in_thread(nodes.domain, "/busy_worker", [_request(5)], out)
        assert spin_until(ex, lambda: "client" in out
                          and _log_lines(worker, out["client"] + "/1", "busy"), 120, [worker])
        for handle in held:
            handle.cancel_goal_async()
        assert spin_until(ex, lambda: not thread.is_alive(), 120, [worker])
        busy = len(_log_lines(worker, out["client"] + "/1", "busy"))
    assert out["results"][0]["first_passage_steps"] == _steps(5)
    assert busy >= 1 and len(_log_lines(worker, out["client"] + "/1", "done:")) == 1


def test_a_stopping_pool_cancels_the_goals_it_still_has_out(tmp_path):
    from action_msgs.msg import GoalStatus

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        workers = [nodes.start(f"w{k}", N.WORKER, "--ros-args", "-r", f"__node:=stop_w{k}",
                               "-p", "chunk_robot_ticks:=100000") for k in range(2)]
        pool = WorkerPool(node, ex, prefix="/stop_w")
        _discovered(ex, pool, ["/stop_w0", "/stop_w1"], workers)

        def stop(index, reply):
            raise KeyboardInterrupt  # Ctrl-C while the other goal runs

        with pytest.raises(KeyboardInterrupt):
            pool.run([_request(1, trials=1), _request(2, trials=1000, trial_length_s=600.0)],
                     on_result=stop)
        long_id = f"{pool.core.client}/2"
        assert spin_until(ex, lambda: any(_log_lines(w, long_id, "cancelled") for w in workers),
                          60, workers)
        # a cancel sent the moment the goal is accepted (its execute callback may not have begun)
        handle = accepted_goal(ex, action_client(node, ex, "/stop_w0", workers),
                               _goal("at-once", 3, 1000), workers)
        handle.cancel_goal_async()
        end = goal_result(ex, handle, workers, 60)
    assert not any(_log_lines(w, long_id, "done") for w in workers)
    assert end[0] == GoalStatus.STATUS_CANCELED and end[1].status == "cancelled"


def test_a_result_of_another_goal_than_the_one_sent_is_never_taken(tmp_path):
    """Two in-process servers: one answers each goal with the result of another (a sha256 not
    the goal's), the other honestly; the liar's results are ignored, it falls silent and is
    dropped, and both goals end with the honest one's results."""
    from rclpy.action import ActionServer

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        Evaluate = C.evaluate_action()

        def server(name, lie):
            def execute(handle):
                goal = handle.request
                text = C.evaluate_goal_text(goal, goal.request_id)
                handle.succeed()
                return Evaluate.Result(
                    status="done", sha256=E.text_sha256(text + " " if lie else text),
                    trial_indices=[0], robots=1, first_passage_steps=[int(goal.seed)], step_s=1.0,
                    n_steps=10)

            return ActionServer(node, Evaluate, C.evaluate_action_name(name), execute)

        servers = [server("/fake_liar", True), server("/fake_honest", False)]
        pool = WorkerPool(node, ex, prefix="/fake_", job_timeout_s=1.0)
        _discovered(ex, pool, ["/fake_liar", "/fake_honest"])
        results = pool.run([_request(11), _request(12)])
        alive = {name: w.alive for name, w in pool.core.workers.items()}
        for s in servers:
            s.destroy()
    assert [r["first_passage_steps"] for r in results] == [[[11]], [[12]]]
    assert pool.ignored >= 1 and alive == {"/fake_liar": False, "/fake_honest": True}
