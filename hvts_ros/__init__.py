"""hvts_ros: ROS 2 emulation of an ECU-driven camless electro-hydraulic valve train."""
