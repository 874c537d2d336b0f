"""Soak benchmark: the 16-valve engine for a long run (lockstep or real time), the memory of every process
sampled, the bag and its analysis checked.

    .venv/bin/python benchmarks/bench_soak.py --engine-seconds 600          # 10 min of engine time
    .venv/bin/python benchmarks/bench_soak.py --engine-seconds 3600 --no-processes
    .venv/bin/python benchmarks/bench_soak.py --mode realtime --rail engine --engine-seconds 600

It runs `hvts bench` (--mode, lockstep by default; 3000 rpm, 4 cylinders x 4 valves, recorded, node processes
with the plants in one plant_container, each valve with its own supply: --rail none) for the cycles of --engine-seconds, reads the engine time from the
bench's progress lines and samples the resident set size (VmRSS, /proc) of the bench and
of every process it started every --sample-every seconds of wall time. After --warm-up
seconds of engine time it fits a line to each process's RSS over engine time and prints
the growth in MB per hour of engine time, with the RSS at warm-up and at the end. It
then prints the bench's missed deadlines, verdict, recorded against published samples and
batch gaps (summary.json), and the size of the bag.

The plants publish every 100th RK4 step (sample_decimation 100: 1 kHz per valve), so that
an hour of 16 valves makes a bag of about 4 GB instead of 40 GB; the integration and every
message rate but the samples' are those of the default configuration.

Figures are printed, not judged (no limit here: docs/reliability.md gives the measured
ones). Exit code: the bench's.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process [MB], None if it is gone."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def descendants(pid: int) -> list[int]:
    """Every live process below pid (children, grandchildren, ...)."""
    parent = {}
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                rest = Path(f'/proc/{d}/stat').read_text().rsplit(')', 1)[1].split()
            except OSError:
                continue
            parent[int(d)] = int(rest[1])
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def label(pid: int) -> str:
    """A process's name from its command line: the node module and its namespace or valves."""
    try:
        argv = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
    except OSError:
        return str(pid)
    argv = [a.decode(errors='replace') for a in argv if a]
    mod = next((a for a in argv if a.startswith('hvts_ros.')), None)
    if mod is None:
        return 'bench (observer)' if 'bench' in argv else ' '.join(argv[:2])
    name = mod.rsplit('.', 1)[1]
    ns = [a.split(':=', 1)[1] for a in argv if a.startswith('__ns:=')]
    params = [a for a in argv if a.endswith('.params.yaml')]
    if name == 'plant_container' and params:  # the generated file is named after the process
        return f'{name} {Path(params[-1]).name.split(".")[1]}'
    return f'{name} {ns[0]}' if ns else name


def slope(points: list[tuple[float, float]]) -> float:
    """Least-squares slope of (x, y) points (0 for fewer than two)."""
    n = len(points)
    if n < 2:
        return 0.0
    mx = sum(x for x, _ in points) / n
    my = sum(y for _, y in points) / n
    sxx = sum((x - mx) ** 2 for x, _ in points)
    return sum((x - mx) * (y - my) for x, y in points) / sxx if sxx > 0 else 0.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--engine-seconds', type=float, default=600.0, help='engine time to run [s]')
    ap.add_argument('--rpm', type=float, default=3000.0, help='engine speed [rpm]')
    ap.add_argument('--mode', choices=['lockstep', 'realtime'], default='lockstep',
                    help='lockstep (default: as fast as the machine goes) or realtime (paced by the wall clock)')
    ap.add_argument('--processes', action=argparse.BooleanOptionalAction, default=True,
                    help='one process per node (default) or everything in the bench process')
    ap.add_argument('--plants-per-process', type=int, default=16,
                    help='plants per plant_container process (default 16: all in one, as a real-time bench hosts them)')
    ap.add_argument('--rail', choices=['engine', 'process', 'none'], default='none',
                    help="the bench's supply (default none: each valve its own regulated supply, the paper's)")
    ap.add_argument('--warm-up', type=float, default=60.0, help='engine time before the fit [s]')
    ap.add_argument('--sample-every', type=float, default=5.0, help='wall time between RSS samples [s]')
    ap.add_argument('--out', default='out/soak', help='the bench output folder (bag, summary.json)')
    args = ap.parse_args(argv)
    cycles = max(3, int(round(args.engine_seconds * args.rpm / 120.0)))
    params = Path(tempfile.mkdtemp(prefix='hvts_soak_')) / 'soak.yaml'
    params.write_text('/**/plant_node:\n  ros__parameters:\n    sample_decimation: 100\n')
    cmd = [sys.executable, '-m', 'hvts_ros.cli', 'bench', '--mode', args.mode, '--rpm', str(args.rpm),
           '--cycles', str(cycles), '--out', args.out, '--params', str(params),
           '--rail', args.rail, '--processes' if args.processes else '--no-processes']
    if args.processes and args.plants_per_process > 1:
        cmd += ['--plants-per-process', str(args.plants_per_process)]
    print('[soak] ' + ' '.join(cmd), flush=True)
    t0 = time.monotonic()
    bench = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, bufsize=1, cwd=ROOT)
    samples: dict[str, list[tuple[float, float]]] = {}   # label -> [(engine time [s], RSS [MB])]
    last_sample = -1e9
    sim_end = cycles * 120.0 / args.rpm
    tail = []
    for line in bench.stdout:
        tail = (tail + [line])[-60:]
        if not line.startswith('[bench] sim'):
            continue
        sim = float(line.split()[2])
        now = time.monotonic()
        if now - last_sample < args.sample_every or sim >= sim_end - 1e-6 or sim <= 0.0:
            continue
        last_sample = now
        for pid in [bench.pid, *descendants(bench.pid)]:
            r = rss_mb(pid)
            if r is not None:
                samples.setdefault(label(pid) if pid != bench.pid else 'bench (observer)'
                                   if args.processes else 'bench (every node)', []).append((sim, r))
        print(f'[soak] sim {sim:8.1f} s  wall {now - t0:7.1f} s  RSS total '
              f'{sum(v[-1][1] for v in samples.values() if v[-1][0] == sim):7.1f} MB', flush=True)
    code = bench.wait()
    wall = time.monotonic() - t0
    print(''.join(tail[-25:]), end='')
    print(f'\n[soak] {cycles} cycles = {sim_end:.0f} s of engine time at {args.rpm:.0f} rpm in {wall:.0f} s of '
          f'wall time; RSS after {args.warm_up:.0f} s of engine time (warm-up), growth fitted over engine time')
    print(f'{"process":34s} {"RSS warm MB":>11s} {"RSS end MB":>10s} {"MB / engine h":>14s} {"samples":>7s}')
    report = {}
    for name in sorted(samples):
        pts = [(t, r) for t, r in samples[name] if t >= args.warm_up]
        if not pts:
            continue
        per_h = slope(pts) * 3600.0
        report[name] = dict(rss_warm_mb=pts[0][1], rss_end_mb=pts[-1][1], mb_per_engine_hour=per_h,
                            samples=len(pts), span_s=pts[-1][0] - pts[0][0])
        print(f'{name:34s} {pts[0][1]:11.1f} {pts[-1][1]:10.1f} {per_h:14.2f} {len(pts):7d}')
    summary_path = ROOT / args.out / 'summary.json'
    s = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    bag = ROOT / args.out / 'bag'
    bag_mb = sum(f.stat().st_size for f in bag.glob('*') if f.is_file()) / 1e6 if bag.exists() else 0.0
    print(f'\nmissed deadlines {s.get("missed_deadlines")}  crank overruns {s.get("crank_overruns")}  verdict {s.get("verdict")}  samples recorded '
          f'{s.get("samples_recorded")} of {s.get("samples_expected")}  batch gaps {s.get("batch_gaps")}  '
          f'actuations {s.get("actuations")} of {s.get("actuations_expected")}  bag {bag_mb:.0f} MB')
    print(json.dumps({'engine_seconds': sim_end, 'wall_seconds': wall, 'rpm': args.rpm,
                      'processes': args.processes, 'warm_up_s': args.warm_up, 'rss': report,
                      'mode': args.mode, 'missed_deadlines': s.get('missed_deadlines'),
                      'crank_overruns': s.get('crank_overruns'), 'verdict_reasons': s.get('verdict_reasons'),
                      'worst_timing_error_deg': s.get('worst_timing_error_deg'), 'verdict': s.get('verdict'),
                      'samples_recorded': s.get('samples_recorded'), 'samples_expected': s.get('samples_expected'),
                      'batch_gaps': s.get('batch_gaps'), 'bag_mb': bag_mb}))
    return code


if __name__ == '__main__':
    raise SystemExit(main())
