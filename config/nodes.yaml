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
    network_file: ""           # a network JSON file (controller bn)
    genome: [0]                # a BN genome (controller bn without a network file)
    fold: ""                   # pairwise or left; empty: a network file keeps its own
    network_seed: 0
    # simulator (and seed, trial_length_s for the GA driver)
    seed: 1
    evaluation: 0
    first_trial: 0             # index of the first lockstep trial
    trials: 1
    robots: 0                  # 0 = the profile's 20
    lockstep: true             # false: a worker, serving evaluate goals only
    public_command_gate: false # true: commands through rclpy's public API (slower, same trials)
    discovery_timeout_s: 60.0  # to wait for every robot to answer the readiness ping
    trial_length_s: 0.0        # 0 = the profile's 3000 s
    reply_timeout_s: 2.0
    event_subscribers: 0       # trial-event readers to discover before the first trial
    on_timeout: fail           # or stop_robot
    # settable while the simulator runs (ros2 param set /kilobot_simulator pose_rate_hz 5.0):
    pose_rate_hz: 0.0          # poses per simulated second: tick rate / a whole number; 0: every tick
    marker_rate_hz: 10.0       # RViz markers per wall-clock second, only while subscribed
    # the evaluate protocol (workers: lockstep:=false)
    max_queued_requests: 16    # goals waiting beyond this are answered busy
    max_request_robot_ticks: 2000000000  # cost bound of one goal: trials x steps x robots
    chunk_robot_ticks: 20000000          # per engine call; cancel is checked between calls
    # the lifecycle nodes (simulator, workers)
    autostart: true            # configure and activate at start (false: wait for ros2 lifecycle set)
    transition_listeners: 0    # transition-event readers to discover in configure (a launch: 1)
    # evaluator
    log_path: ""               # "": <ROS log folder>/kilobot_swarm/<namespace>/<node>/log.jsonl
    # GA driver
    population: 40
    trials_per_individual: 8
    generations: 700
    checkpoint: runs/evolve/checkpoint.jsonl
    fixed_trials: false        # true: one set of trials for the whole run
    job_timeout_s: 120.0       # a worker silent this long on a job loses it to another
    worker_wait_s: 120.0       # to wait for any worker
    workers_in_any_namespace: false  # true: every worker on the domain (false: its namespace's)
