"""The paper's studies: units of work in a results store (runner, store), their statistics, the
tidy export, the report and the `kilobot-swarm study` command. Built on the model; only the ROS backend (worker
processes and the worker pool, imported when --workers is given) touches ROS.
"""
