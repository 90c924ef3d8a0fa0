"""The paper's studies: units of work in a results store (runner, store), their statistics, the
tidy export and the report, behind the `kilobot-swarm study` command (kilobot_sim.commands.study,
which also starts the ROS workers and the worker pool for --workers). Built on the model; the
runner's ROS backend (OverRos) only writes and reads the evaluate payloads of the pool it is given.
"""
