"""The controllers: LMCRW and Boolean-network kernels, networks, genomes, RBNs, the chaos measure
and the one-robot controller that ROS nodes run; the random streams and the kernel decorator
(base) that the model shares. Imports nothing of the model (kilobot_sim, which imports it), nor
rclpy or msg_tools; the controller node itself is kilobot_sim.nodes.controller.
"""
