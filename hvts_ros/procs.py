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


def die_with_parent(parent_pid, niceness=0):
    """preexec_fn of a node process: SIGTERM when the parent dies, even by SIGKILL (an exec,
    `ip netns exec` too, keeps the setting), so that no node outlives its starter; niceness is
    added to the process's nice value (0: the parent's)."""
    def fn():
        _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os._exit(1)
        if niceness:
            os.nice(niceness)
    return fn


def renice_threads(niceness: int, relative: bool = False) -> None:
    """Set the nice value of every thread of this process (Linux keeps one per thread: the
    DDS threads started before would keep theirs), to niceness or, relative, raised by it.
    Raises OSError where that is not allowed (a lower value needs the right to)."""
    _each_thread(lambda tid: os.setpriority(
        os.PRIO_PROCESS, tid, niceness + os.getpriority(os.PRIO_PROCESS, tid) if relative else niceness))


def realtime_threads(priority: int) -> None:
    """Put every thread of this process in the SCHED_FIFO class at priority (1..99): it then
    runs as soon as it is runnable, before every ordinary (SCHED_OTHER) thread of the machine,
    whatever their nice values. Raises OSError where that is not allowed (it needs
    CAP_SYS_NICE or an RLIMIT_RTPRIO). A runaway SCHED_FIFO thread keeps its core from every
    ordinary thread, but for the 5 % of each second that the kernel's real-time throttling
    leaves them by default (kernel.sched_rt_runtime_us; -1 turns it off): the caller bounds
    its own use (crank_node._check_busy)."""
    _each_thread(lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority)))


def ordinary_threads() -> None:
    """Every thread of this process back in the ordinary class (SCHED_OTHER)."""
    def ordinary(tid):
        if os.sched_getscheduler(tid) != os.SCHED_OTHER:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    _each_thread(ordinary)


def _each_thread(change) -> None:
    """change(tid) for every thread of this process; a thread that has ended meanwhile is
    skipped, any other OSError raised."""
    for tid in _threads():
        try:
            change(tid)
        except ProcessLookupError:
            pass


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except FileNotFoundError:  # no /proc: this thread only
        return [0]


def stop(procs, timeout=10.0) -> list:
    """SIGINT each process group, then SIGKILL what has not exited within timeout [s]. Returns
    the processes that had to be killed (a node that does not stop on SIGINT is a defect: what it
    had not flushed is lost)."""
    killed = []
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
            killed.append(p)
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=5)
    return killed
