"""The controllers: LMCRW and Boolean-network kernels, networks, genomes, RBNs, the chaos measure
and the one-robot controller that ROS nodes run. Imports only the model (kilobot_sim), never rclpy
or msg_tools; the controller node itself is kilobot_sim.nodes.controller.
"""
