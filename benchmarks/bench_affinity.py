"""The default real-time bench with and without CPU affinity, by turns: the plant_container on
the last CPU, every other process of the run (the bench and its observer, the crank, the ECU,
the recorder) on the others.

Run: .venv/bin/python benchmarks/bench_affinity.py [--rpm 7000] [--cycles 1750] [--pairs 3]
         [--pinned-first] [--container-only] [--gas-load wiebe] [--domain-id 57]

Each pair runs `hvts bench --mode realtime` (16 valves on one rail, node processes, recorded)
twice, free (the scheduler places every thread) and pinned (each node process's threads set
with sched_setaffinity within half a second of its start, the bench's own as well), and prints
each run's verdict, worst timing error, missed deadlines and the cores of each process (CPU
seconds per wall second, summary.json). --container-only pins the plant_container alone (the
other processes free to run on any CPU). --pinned-first runs the pinned one first in each pair
(a host whose speed drifts favours the second). The question it measures: a woken process
whose core the container's kernel ran on finds its caches cold (docs/performance.md, "Waking
up"); on a core of their own the small processes share what stays warm. Nothing is asserted;
needs 2 CPUs or more.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _children(pid: int) -> list[int]:
    out = []
    for p in os.listdir('/proc'):
        if p.isdigit():
            try:
                if int(open(f'/proc/{p}/stat').read().rsplit(')', 1)[1].split()[1]) == pid:
                    out.append(int(p))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _pin(pid: int, cpus: set) -> None:
    """Every thread of pid on cpus (threads made later inherit the thread's affinity they come from)."""
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return
    for t in tids:
        try:
            os.sched_setaffinity(int(t), cpus)
        except OSError:
            pass


def run(pinned: bool, out: Path, args) -> dict:
    cmd = [sys.executable, '-m', 'hvts_ros.cli', 'bench', '--mode', 'realtime', '--rpm', str(args.rpm),
           '--cycles', str(args.cycles), '--gas-load', args.gas_load, '--out', str(out), '--quiet',
           '--domain-id', str(args.domain_id)]
    n = os.cpu_count()
    kernel_cpu, rest = {n - 1}, set(range(n - 1))
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    done: set = set()
    while p.poll() is None:
        time.sleep(0.5)
        if not pinned:
            continue
        if not args.container_only:
            _pin(p.pid, rest)  # (the bench's threads, its observer's among them)
        for c in _children(p.pid):
            if c not in done:
                try:
                    line = open(f'/proc/{c}/cmdline').read()
                except OSError:
                    continue
                if 'plant_container' in line or not args.container_only:
                    _pin(c, kernel_cpu if 'plant_container' in line else rest)
                done.add(c)
    return json.loads((out / 'summary.json').read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rpm', type=float, default=7000.0, help='engine speed [rpm] (default: 7000)')
    ap.add_argument('--cycles', type=int, default=1750, help='engine cycles of each run (default: 1750, 15 s at 7000)')
    ap.add_argument('--pairs', type=int, default=3, help='free/pinned pairs (default: 3)')
    ap.add_argument('--pinned-first', action='store_true', help='the pinned run first in each pair')
    ap.add_argument('--container-only', action='store_true', help='pin the plant_container alone')
    ap.add_argument('--gas-load', default='none', choices=('none', 'wiebe', 'motored'), help='(default: none)')
    ap.add_argument('--domain-id', type=int, default=57, help='ROS domain of the runs (default: 57)')
    args = ap.parse_args(argv)
    if (os.cpu_count() or 1) < 2:
        print('needs 2 CPUs or more')
        return 2
    work = Path(tempfile.mkdtemp(prefix='hvts_affinity_'))
    try:
        for r in range(args.pairs):
            for pinned in ((True, False) if args.pinned_first else (False, True)):
                s = run(pinned, work / f'{r}_{int(pinned)}', args)
                cores = ' '.join(f'{k.split()[0]} {v:.3f}' for k, v in s['cpu_cores'].items())
                print(f'pair {r + 1} {"pinned" if pinned else "free  "}: {s["verdict"]}, worst timing error '
                      f'{s["worst_timing_error_deg"]:.3f} deg, missed deadlines {s["missed_deadlines"]}; cores: '
                      f'{cores}, all {s["cpu_cores_total"]:.3f}', flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
