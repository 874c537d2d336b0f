"""Where each process's core goes in a real-time run: its main thread, its other Python threads
and Fast DDS's threads, in cores and in wake-ups a second.

Run: .venv/bin/python benchmarks/bench_threads.py [--rpm 3000] [--gas-load none] [--window 8]
         [--lead-in 10] [--domain-id D] [-- further hvts bench arguments]

Starts `hvts bench --mode realtime` (recorded, the default hosting) for --lead-in + --window + 6
s of engine time, and over --window seconds of wall time from --lead-in on (the nodes started,
the clock running) reads every thread of each node process and of the bench (its observer) in
/proc: its CPU time (utime + stime) and its voluntary context switches (each a sleep, so each a
wake-up). Prints per process and kind of thread (main: the thread that runs the executor and
every callback; python: the process's other threads, e.g. the EventsExecutor's timers; dds:
Fast DDS's receive, event and watchdog threads, named dds.*) the cores and the wake-ups a
second, then the bench's verdict line. Nothing is asserted; the figures depend on the host
(docs/performance.md, "Hosts")."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TICKS_PER_S = os.sysconf('SC_CLK_TCK')


def _node_name(pid: int) -> str | None:
    """The node of a process of the run (hvts_ros.nodes.<name>), 'bench' for the bench itself."""
    try:
        argv = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
    except OSError:
        return None
    for a in argv:
        if a.startswith(b'hvts_ros.nodes.'):
            return a.decode().removeprefix('hvts_ros.nodes.')
    return None


def snapshot(pids: dict) -> dict:
    """(process, kind) -> [CPU s, voluntary switches] summed over its threads now."""
    out: dict = {}
    for pid, name in pids.items():
        for task in Path(f'/proc/{pid}/task').glob('*'):
            try:
                comm = (task / 'comm').read_text().strip()
                stat = (task / 'stat').read_text().rsplit(')', 1)[1].split()
                switches = next(int(line.split()[1]) for line in (task / 'status').read_text().splitlines()
                                if line.startswith('voluntary_ctxt_switches'))
            except (OSError, StopIteration):
                continue  # (a thread that ended meanwhile)
            kind = 'main' if int(task.name) == pid else 'dds' if comm.startswith('dds.') else 'python'
            cell = out.setdefault((name, kind), [0.0, 0])
            cell[0] += (int(stat[11]) + int(stat[12])) / TICKS_PER_S  # (utime, stime: fields 14, 15)
            cell[1] += switches
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rpm', type=float, default=3000.0, help='engine speed [rpm] (default: 3000)')
    ap.add_argument('--gas-load', default='none', help="the bench's --gas-load (default: none)")
    ap.add_argument('--window', type=float, default=8.0, help='wall time measured [s] (default: 8)')
    ap.add_argument('--lead-in', type=float, default=10.0, help='wall time before the window [s] (default: 10)')
    ap.add_argument('--domain-id', type=int, default=None, help="the bench's ROS domain (default: the bench's)")
    args, rest = ap.parse_known_args(argv)
    rest = [a for a in rest if a != '--']
    seconds = args.lead_in + args.window + 6.0
    out = Path(tempfile.mkdtemp(prefix='bench_threads_'))
    cmd = [sys.executable, '-m', 'hvts_ros.cli', 'bench', '--mode', 'realtime', '--rpm', f'{args.rpm:g}',
           '--cycles', str(max(3, int(seconds * args.rpm / 120.0))), '--gas-load', args.gas_load, '--out', str(out),
           '--quiet', *(['--domain-id', str(args.domain_id)] if args.domain_id is not None else []), *rest]
    bench = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(args.lead_in)
    pids = {bench.pid: 'bench (observer)'}
    for p in Path('/proc').iterdir():
        if p.name.isdigit() and (name := _node_name(int(p.name))) is not None:
            pids[int(p.name)] = name
    t0, a = time.monotonic(), snapshot(pids)
    time.sleep(args.window)
    t1, b = time.monotonic(), snapshot(pids)
    log = bench.communicate()[0]
    wall = t1 - t0
    print(f'{args.rpm:.0f} rpm, gas load {args.gas_load}, {wall:.1f} s of wall time from {args.lead_in:g} s on')
    print(f'{"process":<22} {"thread":<7} {"cores":>6} {"wake-ups/s":>11}')
    for key in sorted(b):
        cpu0, sw0 = a.get(key, (0.0, 0))
        print(f'{key[0]:<22} {key[1]:<7} {(b[key][0] - cpu0) / wall:6.3f} {(b[key][1] - sw0) / wall:11.0f}')
    print(next((line for line in reversed(log.splitlines()) if 'verdict' in line), log[-500:]))
    return bench.returncode


if __name__ == '__main__':
    raise SystemExit(main())
