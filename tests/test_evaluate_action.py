"""The Evaluate action, a worker's one evaluate interface, on a real worker process: a typed goal
gives the batch engine's first passages with feedback per chunk, a re-sent request id is not run
again, a bad goal is aborted with the one-line reason, and a cancelled goal ends canceled."""
import numpy as np
import pytest

from kilobot_controllers.specs import LMCRWSpec
from kilobot_sim import nodes as N
from kilobot_sim.config import DEFAULT_PROFILE, load_profile
from kilobot_sim.engine import simulate
from msg_tools import contract as C
from tests.ros_graph import (accepted_goal, action_client, goal_result, listener,
                              node_processes, run_goal, spin_until)

pytestmark = pytest.mark.ros


def _goal(**fields):
    from rclpy.parameter import Parameter

    goal = C.evaluate_action().Goal(controller="lmcrw", rho=0.75, alpha=1.8, seed=4)
    goal.overrides = [Parameter("trial_length_s", value=60.0).to_parameter_msg()]
    for key, value in fields.items():
        setattr(goal, key, value)
    return goal


def test_a_typed_goal_gives_the_batch_engines_trials_feedback_and_its_result(tmp_path):
    from action_msgs.msg import GoalStatus

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", N.SIMULATOR, "--ros-args", "-p", "lockstep:=false",
                             "-p", "chunk_robot_ticks:=10000", "-r", "__node:=worker_1")
        client = action_client(node, ex, "/worker_1", [worker])
        feedback = []
        status, result = run_goal(ex, client, _goal(trials=3, request_id="t1"), [worker],
                              lambda f: feedback.append(f.feedback.trials_done))
        again = run_goal(ex, client, _goal(trials=3, request_id="t1"), [worker])
        bad = run_goal(ex, client, _goal(rho=1.5, trials=1), [worker])
        long = accepted_goal(ex, client, _goal(trials=10, overrides=[]), [worker])
        long.cancel_goal_async()
        cancelled = goal_result(ex, long, [worker])
        assert worker.poll() is None
    batch = simulate(load_profile(DEFAULT_PROFILE, trial_length_s=60.0), LMCRWSpec(0.75, 1.8), 4, 3)
    assert status == GoalStatus.STATUS_SUCCEEDED and result.status == "done"
    fields = C.evaluate_result_fields(result)
    assert fields["trials"] == [0, 1, 2]
    assert np.array_equal(fields["first_passage_steps"], batch.first_passage_steps)
    # per chunk and heartbeat, in order: at least one between the first chunk and the last
    assert feedback == sorted(feedback) and set(feedback) - {0, 3} and feedback[-1] <= 3
    # the same request id: the stored reply again, not a second run (the same engine time)
    assert again[0] == GoalStatus.STATUS_SUCCEEDED and again[1].engine_s == result.engine_s
    assert bad[0] == GoalStatus.STATUS_ABORTED and bad[1].status == "refused"
    assert "rho" in bad[1].reason
    assert cancelled[0] == GoalStatus.STATUS_CANCELED and cancelled[1].status == "cancelled"


def test_the_action_node_is_named_after_its_worker_and_takes_none_of_its_arguments(tmp_path):
    """A `-r __node:=` or `-p` given to the worker is not applied to the action's node: there is
    one node of the worker's name (its parameter services answer alone) and one `<name>_action`."""
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", N.SIMULATOR, "--ros-args", "-p", "lockstep:=false",
                             "-r", "__node:=worker_2", "-r", "__ns:=/arena_z")
        wanted = [("worker_2", "/arena_z"), ("worker_2_action", "/arena_z")]
        goal_service = "/arena_z/worker_2/evaluate/_action/send_goal"
        assert spin_until(ex, lambda: all(n in node.get_node_names_and_namespaces()
                                          for n in wanted)
                          and goal_service in dict(node.get_service_names_and_types()), 60,
                          [worker])
        names = node.get_node_names_and_namespaces()
        assert sorted(n for n in names if n[1] == "/arena_z") == wanted
        services = dict(node.get_service_names_and_types())
        assert "/arena_z/worker_2/get_parameters" in services
        assert not [s for s in services
                    if s.startswith("/arena_z/worker_2_action/") and "parameter" in s]
