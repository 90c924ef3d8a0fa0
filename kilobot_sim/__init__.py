"""Kilobot swarm world model, batch engine and first-passage evaluation (no ROS imports)."""
