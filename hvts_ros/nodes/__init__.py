"""Thin ROS 2 plumbing around the model: crank, ECU, plant and recorder nodes."""
