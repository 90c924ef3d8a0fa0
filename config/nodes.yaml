# Parameters of the nodes, all under /** so that every override wins over this file:
#   --ros-args --params-file config/nodes.yaml -p trial_length_s:=60
#   ros2 launch kilobot_swarm swarm.launch.py trial_length_s:=60
# (a section under a node's own name would beat a later global -p, so there is none). Each node
# reads the keys it declares and ignores the rest; a key that two nodes declare means the same
# to both. Nodes: kilobot_<i> (nodes/controller.py), kilobot_simulator (nodes/simulator.py),
# kilobot_evaluator (nodes/evaluator.py), kilobot_ga_driver (nodes/ga_driver.py).
/**:
  ros__parameters:
    # every node
    profile: argos             # argos (the default: the setup behind the paper's numbers) or paper
    # controllers (kilobot_<i>); nodes is also the GA driver's network size
    controller: lmcrw          # lmcrw, bn (network_file or genome) or rbn (nodes, network_seed)
    rho: 0.75
    alpha: 1.8
    nodes: 20
    network_seed: 0
    # simulator (and seed, trial_length_s for the GA driver)
    seed: 1
    evaluation: 0
    trials: 1
    trial_length_s: 0.0        # 0 = the profile's 3000 s
    reply_timeout_s: 2.0
    event_subscribers: 0       # trial-event readers to discover before the first trial
    on_timeout: fail           # or stop_robot
    pose_rate_hz: 10.0
    marker_rate_hz: 10.0       # RViz markers per wall-clock second, only while subscribed
    # the evaluate protocol (workers: lockstep:=false)
    max_queued_requests: 16    # goals waiting beyond this are answered busy
    max_request_robot_ticks: 2000000000  # cost bound of one goal: trials x steps x robots
    chunk_robot_ticks: 20000000          # per engine call; cancel is checked between calls
    # evaluator
    log_path: runs/evaluator/log.jsonl
    # GA driver
    population: 40
    trials_per_individual: 8
    generations: 700
    checkpoint: runs/evolve/checkpoint.jsonl
