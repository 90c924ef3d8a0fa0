"""LMCRW and Boolean-network controllers (no ROS imports)."""
