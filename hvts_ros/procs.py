"""Child processes of the harness and of the two-host scripts: they die with their parent
and are stopped as process groups (no ROS import)."""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess

_PR_SET_PDEATHSIG = 1
# looked up here, in the parent: between fork and exec the child only calls it (a dlopen
# there could wait for a lock that another thread of the parent held at the fork)
_prctl = ctypes.CDLL(None, use_errno=True).prctl


def die_with_parent(parent_pid):
    """preexec_fn of a node process: SIGTERM when the parent dies, even by SIGKILL (an exec,
    `ip netns exec` too, keeps the setting), so that no node outlives its starter."""
    def fn():
        _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os._exit(1)
    return fn


def stop(procs, timeout=10.0):
    """SIGINT each process group, then SIGKILL what has not exited within timeout [s]."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=5)
