"""The Fast DDS profile every hvts_ros process uses (hvts_ros/fastdds_profiles.xml).

UDPv4 instead of the built-in transports, with 4 MiB socket buffers (the XML says why). `use_profiles()` points
FASTRTPS_DEFAULT_PROFILES_FILE at it unless the environment names a profile of its own,
which then wins (a user's XML should give its UDP sockets the same buffers). It takes
effect for a process's participants when called before the process's first rclpy.init:
run_node (every node's main) and EngineGraph (its own participant, its in-process nodes,
and through the environment every node process it starts) call it.
"""
from __future__ import annotations

import os
from pathlib import Path

PROFILES = Path(__file__).with_name('fastdds_profiles.xml')
ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def use_profiles(env=None) -> str:
    """Set ENV to PROFILES in env (default os.environ) unless set; returns the file in use."""
    env = os.environ if env is None else env
    return env.setdefault(ENV, str(PROFILES))
