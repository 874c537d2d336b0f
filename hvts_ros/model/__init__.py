"""Pure numerics of the hydraulic valve timing system model (no ROS imports)."""
