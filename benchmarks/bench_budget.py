"""The real-time CPU budget of the default engine, process by process, against the budget of
docs/performance.md.

Run: .venv/bin/python benchmarks/bench_budget.py [--seconds 60] [--rpm 3000 7000] [--gas none wiebe] [--runs 5]

For each engine speed and gas-load setting it runs the default real-time bench as a user would
(`hvts bench --mode realtime`: 16 valves on one rail, every node its own process, recorded)
for --seconds of engine time, and reads the CPU of each process (CPU seconds per wall second,
from the bench's summary.json) and the run's verdict. The kernel's own cost is measured apart,
in this process, by benchmarks/bench_engine_kernel.py's engine case (16 valves on one rail with
the gas loads, CPU seconds per simulated second, best of --kernel-repeats). Prints one table per
run: each row's measured value, its budget and PASS/FAIL, the bench's verdict and the host's
CPU (llvmlite's name for it: figures differ between hosts); the kernel is measured again after a
speed's runs, and a change of more than SITTING (15 %) is said: the host's speed moved meanwhile
(a virtual machine's neighbours), and its runs are not of one sitting. With --runs N each setting runs N
times in a row, and a last table gives each row's median and worst over them. Exits 1 if any
row of any run or any run's verdict fails. Run it on an otherwise idle machine: CPU shares move with everything else.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

# (row, budget at 3000 rpm, budget at 7000 rpm) [cores, or CPU s per simulated s for the kernel]
BUDGET = (('plant_container', 0.45, 0.55),
          ('kernel (16 valves, rail, gas loads)', 0.22, 0.28),
          ('ecu_node', 0.10, 0.12),
          ('crank_node', 0.05, 0.05),
          ('recorder_node', 0.10, 0.12),
          ('bench (observer)', 0.05, 0.05),
          ('all processes', 0.75, 0.90))


def budget_for(row: str, rpm: float) -> float:
    """The row's budget at rpm: linear between the 3000 and 7000 rpm figures, held outside."""
    b3, b7 = next((b3, b7) for name, b3, b7 in BUDGET if name == row)
    f = min(max((rpm - 3000.0) / 4000.0, 0.0), 1.0)
    return b3 + f * (b7 - b3)


SITTING = 0.15  # the kernel's cost before and after a speed's runs within this share: one sitting of the host


def kernel_cost(rpm: float, repeats: int) -> float:
    sys.path.insert(0, str(HERE))
    import bench_engine_kernel
    return min(bench_engine_kernel.case(rpm, True, True, 0.4) for _ in range(repeats))


def run_bench(rpm: float, gas: str, seconds: float, out: Path, domain_id: int) -> dict:
    cycles = max(3, int(math.ceil(seconds * rpm / 120.0)))
    cmd = [sys.executable, '-m', 'hvts_ros.cli', 'bench', '--mode', 'realtime', '--rpm', str(rpm),
           '--cycles', str(cycles), '--gas-load', gas, '--out', str(out), '--domain-id', str(domain_id)]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    path = out / 'summary.json'
    if not path.exists():
        raise RuntimeError(f'{" ".join(cmd)} wrote no summary (exit {p.returncode}): {p.stderr[-2000:]}')
    s = json.loads(path.read_text())
    s['exit_code'] = p.returncode
    return s


def rows_of(summary: dict, kernel: float) -> list[tuple[str, float | None]]:
    cpu = summary.get('cpu_cores') or {}

    def proc(prefix):
        vals = [v for k, v in cpu.items() if k.split(' ')[0] == prefix or k == prefix]
        return sum(vals) if vals else None
    return [('plant_container', proc('plant_container')),
            ('kernel (16 valves, rail, gas loads)', kernel),
            ('ecu_node', proc('ecu_node')),
            ('crank_node', proc('crank_node')),
            ('recorder_node', proc('recorder_node')),
            ('bench (observer)', proc('bench (observer)')),
            ('all processes', summary.get('cpu_cores_total'))]


def run_setting(rpm: float, gas: str, kernel: float, args, base: Path, host: str) -> bool:
    """args.runs runs of one setting, each table printed, and the median and worst of each row over
    them when there are several; True if every row of every run and every verdict passed."""
    seen: dict = {}  # row -> its values over the runs
    verdicts, ok_all = [], True
    for run in range(args.runs):
        s = run_bench(rpm, gas, args.seconds, base / f'{rpm:.0f}_{gas}_{run + 1}', args.domain_id)
        verdicts.append(s.get('verdict'))
        print(f'\n{rpm:.0f} rpm, gas load {gas}, {args.seconds:.0f} s recorded, run {run + 1} of {args.runs}: '
              f'verdict {s.get("verdict")} (exit {s["exit_code"]}); missed deadlines {s.get("missed_deadlines")}, '
              f'crank overruns {s.get("crank_overruns")}, actuations {s.get("actuations")} of '
              f'{s.get("actuations_expected")}, worst timing error {s.get("worst_timing_error_deg")} deg; '
              f'host_cpu {s.get("host_cpu", host)}')
        if s.get('verdict') != 'PASS':
            ok_all = False
            print('  verdict reasons: ' + '; '.join(s.get('verdict_reasons') or []))
        print(f'  {"row":38s} {"measured":>9s} {"budget":>7s}  result')
        for row, value in rows_of(s, kernel):
            b = budget_for(row, rpm)
            ok = value is not None and value <= b
            ok_all &= ok
            seen.setdefault(row, []).append(value)
            shown = 'n/a' if value is None else f'{value:.3f}'
            print(f'  {row:38s} {shown:>9s} {b:7.2f}  {"PASS" if ok else "FAIL"}', flush=True)
    if args.runs > 1:
        print(f'\n{rpm:.0f} rpm, gas load {gas}: {args.runs} runs, verdicts {" ".join(map(str, verdicts))}')
        print(f'  {"row":38s} {"median":>9s} {"worst":>9s} {"budget":>7s}  result')
        for row, values in seen.items():
            b = budget_for(row, rpm)
            known = sorted(v for v in values if v is not None)
            ok = len(known) == len(values) and known[-1] <= b
            med = f'{statistics.median(known):.3f}' if known else 'n/a'  # (of an even count: the middle two's mean)
            worst = f'{known[-1]:.3f}' if known else 'n/a'
            print(f'  {row:38s} {med:>9s} {worst:>9s} {b:7.2f}  {"PASS" if ok else "FAIL"}', flush=True)
    return ok_all


def main() -> int:
    ap = argparse.ArgumentParser(description=' '.join(__doc__.split('\n\n')[0].split()))
    ap.add_argument('--seconds', type=float, default=60.0, help='engine time of each run [s] (default: 60)')
    ap.add_argument('--rpm', type=float, nargs='+', default=[3000.0, 7000.0], help='engine speeds (default: 3000 7000)')
    ap.add_argument('--gas', nargs='+', default=['none', 'wiebe'], choices=['none', 'wiebe', 'motored'],
                    help='gas-load settings (default: none wiebe)')
    ap.add_argument('--runs', type=int, default=1, help='consecutive runs of each setting (default: 1)')
    ap.add_argument('--kernel-repeats', type=int, default=3, help='kernel measurement repeats, best kept (default: 3)')
    ap.add_argument('--domain-id', type=int, default=91, help='ROS domain of the runs (default: 91)')
    ap.add_argument('--out', default=None, help='folder for the runs (default: a temporary folder)')
    args = ap.parse_args()
    import llvmlite.binding as llvm
    host = llvm.get_host_cpu_name()
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix='hvts_budget_'))
    failed = False
    print(f'host_cpu {host}; {os.cpu_count()} cores; runs in {base}', flush=True)
    for rpm in args.rpm:
        kernel = kernel_cost(rpm, args.kernel_repeats)
        for gas in args.gas:
            failed |= not run_setting(rpm, gas, kernel, args, base, host)
        after = kernel_cost(rpm, args.kernel_repeats)
        print(f'\nkernel at {rpm:.0f} rpm before the runs {kernel:.3f}, after them {after:.3f} CPU s per simulated s'
              + (f': the host\'s speed changed by {after / kernel - 1:+.0%} meanwhile, these runs are not of one '
                 'sitting' if abs(after / kernel - 1) > SITTING else ''), flush=True)
    print('\nbudget: ' + ('FAIL' if failed else 'PASS'))
    return 1 if failed else 0


if __name__ == '__main__':
    raise SystemExit(main())
