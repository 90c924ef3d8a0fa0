"""The typed interfaces (interfaces/kilobot_interfaces, interfaces/tf2_msgs): each conversion in
msg_tools.contract gives back, bit for bit, what the topics' earlier JSON and MultiArray payloads
carried (and the evaluator's log still holds), also after the message went through its wire
format (CDR). No DDS is started: generated message
classes and rclpy.serialization need no context.

The README's set-up builds the packages (tools/build_interfaces.sh); where they are missing these
tests fail, saying how to build them."""
import math
import re
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from kilobot_sim.survival import PooledFirstPassage
from msg_tools import contract as C

ROOT = Path(__file__).resolve().parent.parent
INTERFACES = ROOT / "interfaces"


def over_the_wire(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def test_the_typed_interfaces_are_built_into_this_environment():
    m = C.typed_interfaces()
    from kilobot_interfaces.action import Evaluate

    assert {"Tick", "Hit", "TrialEvent", "Summary", "FirstPassageFit", "WeibullFit"} <= set(dir(m))
    assert {"Goal", "Result", "Feedback"} <= set(dir(Evaluate))


@pytest.mark.parametrize("fields", [(1, 0, 3, 17), (2**63 - 1, 5, C.PING_TRIAL, 0)])
def test_a_tick_round_trips_on_its_typed_message(fields):
    msg = over_the_wire(C.tick_msg(*fields))
    assert type(msg) is C.TickMsg is C.typed_interfaces().Tick
    assert C.tick_fields(msg) == fields
    assert C.typed_interfaces().Tick.PING_TRIAL == C.PING_TRIAL


def test_a_hit_round_trips_on_its_typed_message_as_the_evaluator_logs_it():
    rng = np.random.default_rng(3)
    trial, robot = 12, 19
    time_s, x, y = rng.uniform(0, 3000), rng.uniform(-0.47, 0.47), rng.uniform(-0.47, 0.47)
    msg = over_the_wire(C.hit_msg(trial, robot, time_s, x, y))
    assert type(msg) is C.HitMsg
    assert C.hit_fields(msg) == {"trial": trial, "robot": robot, "time_s": time_s, "x_m": x,
                                 "y_m": y}


def _events():
    """A start and an end as the simulator writes them, with floats that need every bit."""
    rng = np.random.default_rng(7)
    robots = 4
    start = C.trial_event("start", trial=2, seed=11, evaluation=1, robots=robots,
                          target=rng.uniform(-0.4, 0.4, 2).tolist(), step_s=0.1, n_steps=30000,
                          profile="argos")
    poses = np.column_stack([rng.uniform(-0.47, 0.47, (robots, 2)), rng.uniform(-np.pi, np.pi, robots)])
    end = C.trial_event("end", trial=2, seed=11, evaluation=1, status="failed", robots=robots,
                        steps_done=1234, n_steps=30000, step_s=0.1,
                        first_passage_steps=[-1, 17, 1233, -1], final_poses=poses.tolist(),
                        failed_robots=["kilobot_3"], stopped_robots=["kilobot_0", "kilobot_3"],
                        wall_s=float(rng.uniform(1, 100)))
    return start, end


@pytest.mark.parametrize("kind", ["start", "end"])
def test_a_trial_event_round_trips_as_its_json_carries_it(kind):
    event = dict(zip(("start", "end"), _events()))[kind]
    msg = over_the_wire(C.trial_event_msg(event))
    assert C.trial_event_fields(msg) == event
    assert msg.event == getattr(C.typed_interfaces().TrialEvent, kind.upper())


def test_a_trial_event_of_an_unknown_kind_is_refused_by_name():
    with pytest.raises(ValueError, match="event = 'pause' is not allowed: start or end"):
        C.trial_event_msg(C.trial_event("pause", trial=0))
    msg = C.typed_interfaces().TrialEvent(event=0)
    with pytest.raises(ValueError, match="event = 0 is not allowed"):
        C.trial_event_fields(msg)


def test_the_summary_round_trips_as_the_evaluators_json_carries_it():
    rng = np.random.default_rng(5)
    pooled = PooledFirstPassage()
    for _ in range(6):
        found = rng.random(20) < 0.7
        pooled.add(np.where(found, rng.uniform(1, 3000, 20).round(1), 3000.0).tolist(),
                   found.tolist(), 3000.0)
    summary = {"schema": C.SCHEMA_SUMMARY, "trials": 6, **pooled.summary()}
    assert summary["capped_t_f"] is None and math.isfinite(summary["t_f"])  # both kinds occur
    assert C.summary_fields(over_the_wire(C.summary_msg(summary))) == summary
    empty = {"schema": C.SCHEMA_SUMMARY, "trials": 0}
    msg = over_the_wire(C.summary_msg(empty))
    assert not msg.has_fit and C.summary_fields(msg) == empty


def test_a_fit_keeps_an_infinite_t_f_and_the_json_form_writes_it_as_null():
    fit = {"t_f": math.inf, "lambda": math.nan, "k": 0.5, "fraction_found": 0.0, "n": 20,
           "n_found": 0, "horizon": 3000.0, "extrapolated": True}
    msg = over_the_wire(C.fit_msg(fit))
    assert msg.least_squares.t_f == math.inf and math.isnan(msg.least_squares.scale)
    assert math.isnan(msg.mle.t_f) and math.isnan(msg.capped.shape)  # not run: NaN
    back = C.fit_fields(msg)
    assert back["t_f"] is None and back["lambda"] is None and back["k"] == 0.5
    assert back["mle_t_f"] is None and back["n"] == 20 and back["extrapolated"] is True


def test_tf2_msgs_has_upstreams_name_and_definition():
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    assert TFMessage.get_fields_and_field_types() == {
        "transforms": "sequence<geometry_msgs/TransformStamped>"}
    tf = C.static_frame_msg(C.step_to_time(0, 0.1))
    assert isinstance(tf, TFMessage) and isinstance(tf.transforms[0], TransformStamped)
    assert over_the_wire(tf).transforms[0].child_frame_id == C.FRAME


def _field_lines(path: Path):
    for line in path.read_text().splitlines():
        code = line.split("#", 1)[0].strip()
        if code and code != "---" and "=" not in code:  # constants explain themselves by name
            yield code, line


@pytest.mark.parametrize("path", sorted(INTERFACES.glob("kilobot_interfaces/*/*.*")),
                         ids=lambda p: p.name)
def test_every_interface_field_is_documented_where_it_is_declared(path):
    fields = list(_field_lines(path))
    assert fields, path
    for code, line in fields:
        assert re.fullmatch(r"[\w/]+(\[\])? [a-z][a-z0-9_]*", code), line
        assert "#" in line, f"{path.name}: {code} has no comment (meaning and unit)"


GOALS = [
    dict(id="g-1", controller={"name": "lmcrw", "rho": 0.75, "alpha": 1.8}, seed=3, trials=40,
         overrides={"trial_length_s": 600.0, "robots": 4, "detection": "proximity", "target_is_obstacle": False}),
    dict(id="g-2", controller={"name": "bn", "genome": [0, 1, 2, 1, 0, 2], "fold": "left"},
         seed=2**63 - 1, trial_indices=[0, 5, 2**62], evaluation=7, profile="paper"),
    dict(id="g-3", controller={"name": "rbn", "nodes": 3, "network_seed": 9}, seed=1, trials=1,
         overrides={"robots": 2}, initial_states=[[0, 1, 1], [1, 0, 0]]),
]


@pytest.mark.parametrize("goal", GOALS, ids=lambda g: g["controller"]["name"])
def test_an_evaluate_goal_round_trips_as_the_string_protocol_carries_it(goal):
    import json

    from msg_tools import evaluate as E

    request = json.loads(E.request_text(**goal))
    msg = over_the_wire(C.evaluate_goal_msg(request))
    assert msg.request_id == goal["id"]
    assert C.evaluate_goal_request(msg, goal["id"]) == request


def test_a_typed_goal_is_refused_as_its_json_form_is():
    """parse_job checks what evaluate_goal_request gives: the same one-line reasons."""
    from msg_tools import evaluate as E

    goal = C.evaluate_action().Goal(controller="lmcrw", rho=1.5, alpha=1.8, seed=1, trials=2)
    with pytest.raises(E.RequestError, match="rho"):
        E.parse_job(C.evaluate_goal_request(goal, "x"), "x")
    goal.rho, goal.trials = 0.5, 10**5
    with pytest.raises(E.RequestError, match="robot-ticks"):
        E.parse_job(C.evaluate_goal_request(goal, "x"), "x", max_robot_ticks=10**6)
    goal.controller = "levy"
    with pytest.raises(E.RequestError, match="controller.name"):
        E.parse_job(C.evaluate_goal_request(goal, "x"), "x")


def test_an_evaluate_result_carries_the_done_replys_result_bit_for_bit():
    import json

    from kilobot_controllers.specs import LMCRWSpec
    from kilobot_sim.config import load_profile
    from kilobot_sim.engine import simulate
    from kilobot_sim.survival import fit_records
    from msg_tools import evaluate as E

    cfg = load_profile("argos", trial_length_s=60.0, robots=5)
    records = simulate(cfg, LMCRWSpec(0.75, 1.8), 4, [0, 3])
    job = E.EvaluateJob("r", cfg, LMCRWSpec(0.75, 1.8), 4, 0, records.trials, None, "ab")
    reply = json.loads(E.done_text(job, records, fit_records(records, mle=False), 1.25, 2.5, 2))
    result = over_the_wire(C.evaluate_result_msg(reply))
    assert result.status == "done" and result.robots == 5
    fields = C.evaluate_result_fields(result)
    assert fields == {"status": "done", "trials": reply["trials"], "request_sha256": "ab",
                      **{k: reply[k] for k in E.RESULT_FIELDS}}
    refused = over_the_wire(C.evaluate_result_msg(json.loads(
        E.reply_text("r", "refused", "ab", reason="seed = -1 is not allowed"))))
    assert C.evaluate_result_fields(refused) == {"status": "refused", "request_sha256": "ab",
                                                 "reason": "seed = -1 is not allowed"}


@pytest.mark.ros
@pytest.mark.parametrize("module, prog, args", [
    ("kilobot_sim.nodes.controller", "controller", ["--robots", "0-1"]),
    ("kilobot_sim.nodes.simulator", "simulator", [])])
def test_a_lockstep_node_without_the_interfaces_ends_with_one_line_saying_how_to_build_them(
        module, prog, args):
    """The typed topics need kilobot_interfaces: where it cannot be imported, the node's first
    use of a typed message ends it with exit 1 and one line, no traceback."""
    import subprocess
    import sys

    from tests.ros_graph import fresh_domain, ros_env

    code = ("import runpy, sys; sys.modules['kilobot_interfaces'] = None; "
            f"sys.argv = {[prog, *args]!r}; runpy.run_module({module!r}, run_name='__main__')")
    proc = subprocess.run([sys.executable, "-c", code], env=ros_env(fresh_domain()), cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith(f"{prog}: error:")]
    assert len(errors) == 1 and "kilobot_interfaces is not built" in errors[0] \
        and "tools/build_interfaces.sh" in errors[0], proc.stderr[-3000:]
