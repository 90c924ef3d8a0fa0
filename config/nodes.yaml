# Parameters for the nodes: --ros-args --params-file config/nodes.yaml (then -p key:=value wins).
# Keys a node does not declare are ignored, so the controller keys can sit under /** for every
# kilobot_<i> node. Sections by node: kilobot_<i> (kilobot_sim/nodes/controller.py),
# kilobot_simulator (nodes/simulator.py), kilobot_evaluator (nodes/evaluator.py),
# kilobot_ga_driver (nodes/ga_driver.py).
/**:
  ros__parameters:
    profile: paper
    controller: lmcrw          # lmcrw, bn (network_file or genome) or rbn (nodes, network_seed)
    rho: 0.75
    alpha: 1.8
    nodes: 20
    network_seed: 0
kilobot_simulator:
  ros__parameters:
    seed: 1
    evaluation: 0
    trials: 1
    trial_length_s: 0.0        # 0 = the profile's 3000 s
    reply_timeout_s: 2.0
    on_timeout: fail           # or stop_robot
    pose_rate_hz: 10.0
    # the evaluate protocol (workers: lockstep:=false)
    max_queued_requests: 16    # goals waiting beyond this are answered busy
    max_request_robot_ticks: 2000000000  # cost bound of one goal: trials x steps x robots
    chunk_robot_ticks: 20000000          # per engine call; cancel is checked between calls
kilobot_evaluator:
  ros__parameters:
    log_path: runs/evaluator/log.jsonl
kilobot_ga_driver:
  ros__parameters:
    population: 40
    trials_per_individual: 8
    generations: 700
    checkpoint: runs/evolve/checkpoint.jsonl
