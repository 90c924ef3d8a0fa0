"""The node graph over DDS: lockstep equals the batch engine, failures are named, bad requests
are refused, the evaluator's log survives a restart. Each test has its own ROS domain and
localhost-only discovery, and ends every process it starts."""
import json

import numpy as np
import pytest

from kilobot_controllers.specs import LMCRWSpec, rbn_spec
from kilobot_sim.config import load_profile
from kilobot_sim.engine import simulate
from tests.ros_graph import collect_events, listener, node_processes, spin_until

SIM = "kilobot_sim.simulator_node"
CTRL = "kilobot_controllers.controller_node"


def ros_args(**params):
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={json.dumps(v) if isinstance(v, (list, bool)) else v}"]
    return out


@pytest.mark.parametrize("profile, controller", [("paper", "lmcrw"), ("argos", "rbn")])
def test_lockstep_trial_with_20_controller_nodes_equals_the_batch_engine(tmp_path, profile,
                                                                         controller):
    seconds = 120.0
    ctrl = {"controller": controller, "profile": profile, "rho": 0.75, "alpha": 1.8,
            "nodes": 20, "network_seed": 3}
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        procs = [nodes.start("ctrl_a", CTRL, "--robots", "0-9", *ros_args(**ctrl)),
                 nodes.start("ctrl_b", CTRL, "--robots", "10-19", *ros_args(**ctrl)),
                 nodes.start("sim", SIM, *ros_args(profile=profile, trial_length_s=seconds, seed=7,
                                                   evaluation=2, first_trial=3, trials=1))]
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 300, procs)
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed" and end["trial"] == 3
    cfg = load_profile(profile, trial_length_s=seconds)
    spec = LMCRWSpec(0.75, 1.8) if controller == "lmcrw" else rbn_spec(20, 3)
    batch = simulate(cfg, spec, 7, [3], evaluation=2)
    assert np.array_equal(end["first_passage_steps"], batch.first_passage_steps[0])
    assert (batch.first_passage_steps[0] >= 0).any()  # the short trial still records hits
    assert np.array_equal(np.array(end["final_poses"]), batch.final_poses[0])
