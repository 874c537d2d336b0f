"""`hvts` command line: simulate (one valve offline), figures (the paper's Fig. 9-14),
bench (the node suite), analyze (a recorded bag).

Errors in the arguments or parameters end the command with exit code 2 and one
line `hvts: error: parameter 'NAME' = VALUE is invalid: allowed RANGE (...)`.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .model.params import ParameterError, ValveParams


def _load_params(args) -> ValveParams:
    base = ValveParams.from_yaml(args.params) if getattr(args, 'params', None) else ValveParams()
    sets = {}
    for item in getattr(args, 'set', None) or []:
        if '=' not in item:
            raise ParameterError('--set', item, 'NAME=VALUE')
        name, value = item.split('=', 1)
        sets[name.strip()] = value.strip()
    if getattr(args, 'dt', None) is not None:
        sets['dt'] = args.dt
    return ValveParams.from_mapping(sets, base=base)


def cmd_simulate(args) -> int:
    from .model.integrator import SAMPLE_COLUMNS
    from .model.simulate import simulate, summary
    params = _load_params(args)
    run = simulate(params, duration=args.duration, open_at=args.open_at,
                   switching_time=args.switching_time)
    if args.out:
        import numpy as np
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        cols = ['t', 'spool_position', 'p_a', 'p_b', 'p_supply', 'lift', 'velocity', 'supply_energy']
        idx = [SAMPLE_COLUMNS.index(c) for c in cols]
        np.savetxt(out, run.samples[:, idx], delimiter=',', header=','.join(cols), comments='',
                   fmt='%.9g')
    if args.summary:
        print(json.dumps(summary(run)))
    elif not args.out:
        s = summary(run)
        for k, v in s.items():
            print(f'{k:28s} {v}')
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench
    for name, value, lo, hi in (('--cylinders', args.cylinders, 1, 16), ('--cycles', args.cycles, 1, 10**6),
                                ('--rpm', args.rpm, 100.0, 9000.0),
                                ('--valves-per-cylinder', args.valves_per_cylinder, 2, 4)):
        if not (lo <= value <= hi):
            raise ParameterError(name, value, f'[{lo}, {hi}]')
    from .engine import valve_ids
    n_valves = len(valve_ids(args.cylinders, args.valves_per_cylinder))
    if not 1 <= args.plants_per_process <= n_valves:
        raise ParameterError('--plants-per-process', args.plants_per_process, f'[1, {n_valves}]')
    if args.plants_per_process > 1 and not args.processes:
        raise ParameterError('--plants-per-process', args.plants_per_process,
                             '1 without --processes (in one process every node already shares it)')
    return run_bench(args)


def cmd_figures(args) -> int:
    from .figures import make_figures
    numbers = make_figures(args.out, _load_params(args))
    for key, fig in numbers['figures'].items():
        print(f'{args.out}/{fig["png"]}  {fig["title"]}')
    return 0


def cmd_analyze(args) -> int:
    from .analysis import analyze, json_safe
    out = args.out or str(Path(args.bag).resolve()) + '_analysis'
    try:
        summary, _ = analyze(args.bag, out, make_plots=not args.no_plots, valve=args.valve)
    except FileNotFoundError as exc:
        print(f'hvts: error: {exc}', file=sys.stderr)
        return 2
    print(f'events.csv, summary.json and plots in {out}')
    print(json.dumps(json_safe(summary)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='hvts', description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest='command', required=True)

    def add_params(p):
        p.add_argument('--params', help='ROS parameter YAML (plant_node / /** sections)')
        p.add_argument('--set', action='append', metavar='NAME=VALUE',
                       help='override any valve parameter by name, SI units (repeatable)')

    s = sub.add_parser('simulate', help='one valve, offline, with the paper\'s command profile')
    add_params(s)
    s.add_argument('--dt', type=float, help='RK4 step [s]')
    s.add_argument('--duration', type=float, default=0.02, help='simulated time [s]')
    s.add_argument('--open-at', type=float, default=1e-3, help='OPEN command time [s]')
    s.add_argument('--switching-time', type=float, default=3.5e-3,
                   help='time from OPEN to CLOSE command [s] (paper: 3.5 ms)')
    s.add_argument('--out', help='CSV of every step (SI columns)')
    s.add_argument('--summary', action='store_true', help='print one JSON summary line')
    s.set_defaults(func=cmd_simulate)

    b = sub.add_parser('bench', help='the simulated engine bench (ROS 2 node suite)')
    b.add_argument('--params', help='ROS parameter YAML for all nodes')
    b.add_argument('--cylinders', type=int, default=4)
    b.add_argument('--valves-per-cylinder', type=int, default=4,
                   help='2 intake + 2 exhaust (4) or 1 + 1 (2)')
    b.add_argument('--rpm', type=float, default=3000.0)
    b.add_argument('--cycles', type=int, default=10)
    b.add_argument('--mode', choices=['realtime', 'lockstep'], default='lockstep')
    b.add_argument('--processes', action='store_true', help='one OS process per node')
    b.add_argument('--plants-per-process', type=int, default=1,
                   help='with --processes: plant nodes per plant_container process (4: one per '
                        'cylinder, 16 %% less CPU per valve than 1)')
    b.add_argument('--out', default='out/bench', help='output folder (bag, tables, plots)')
    b.add_argument('--no-record', action='store_true')
    b.add_argument('--domain-id', type=int, default=None)
    b.set_defaults(func=cmd_bench)

    f = sub.add_parser('figures', help="the paper's Fig. 9-14 (PNG, CSV, figures.json)")
    add_params(f)
    f.add_argument('--out', default='out/figures', help='output folder')
    f.set_defaults(func=cmd_figures)

    a = sub.add_parser('analyze', help='events table, plots and summary of a recorded bag')
    a.add_argument('bag', help='rosbag2 folder written by recorder_node or hvts bench')
    a.add_argument('--out', help='output folder (default: <bag>_analysis)')
    a.add_argument('--no-plots', action='store_true')
    a.add_argument('--valve', help='valve of pressures.png, e.g. cyl2_exhaust1 (default: the first intake valve)')
    a.set_defaults(func=cmd_analyze)

    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except (ParameterError, ValueError) as exc:
        print(f'hvts: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
