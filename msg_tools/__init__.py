"""The ROS contract: topic and service names, message types, QoS, units and conversions."""
