"""The ROS 2 shells: thin nodes around the model (simulator, controller, evaluator, GA driver), the
worker pool and the launcher. They may import rclpy and msg_tools; the model never imports them.

Each node module runs as `python -m <module>` (what the launcher starts) and as the executable of
the same name under lib/kilobot_swarm/ (what `ros2 run kilobot_swarm <name>` starts).
"""
SIMULATOR = "kilobot_sim.nodes.simulator"
CONTROLLER = "kilobot_sim.nodes.controller"
EVALUATOR = "kilobot_sim.nodes.evaluator"
GA_DRIVER = "kilobot_sim.nodes.ga_driver"
