"""`hvts bench`: the simulated engine bench, ended by a per-valve table.

Runs the node suite (in one process by default, or --processes), shows progress
once a second, and writes events.csv and summary.json into --out. Recording to a
rosbag2 bag (recorder_node) is not built yet: --no-record is the only behaviour and
the bench says so.
"""
from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path


def run_bench(args) -> int:
    from .harness import EngineGraph
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.no_record:
        print('[bench] note: recording (recorder_node, rosbag2 MCAP) is not implemented yet; '
              'writing events.csv and summary.json only')
    t0 = time.monotonic()

    def progress(g):
        c = g.obs.crank
        rpm = c.speed * 60 / (2 * math.pi) if c else 0.0
        print(f'[bench] sim {g.sim_time():7.3f} s  cycle {g.cycles():4d}/{args.cycles}  '
              f'{rpm:6.0f} rpm  events {len(g.obs.events):5d}  wall {time.monotonic() - t0:6.1f} s',
              flush=True)

    with EngineGraph(cylinders=args.cylinders, valves_per_cylinder=args.valves_per_cylinder,
                     rpm=args.rpm, mode=args.mode, processes=args.processes,
                     domain_id=args.domain_id, params_file=args.params) as g:
        g.spin_for(0.5)  # drain what queued up during start-up before measuring
        t_start = time.monotonic()
        sim_start = g.sim_time()
        g.run_cycles(args.cycles, timeout=3600.0, progress=progress)
        wall = time.monotonic() - t_start
        sim = g.sim_time() - sim_start
        g.spin_for(0.3)
        events = list(g.obs.events)
        status = dict(g.obs.status)
    rows = []
    for e in events:
        rows.append(dict(
            valve_id=e.valve_id, cycle=e.cycle,
            target_opening_deg=math.degrees(e.target_opening_angle),
            actual_opening_deg=math.degrees(e.opening_angle),
            target_closing_deg=math.degrees(e.target_closing_angle),
            actual_closing_deg=math.degrees(e.closing_angle),
            opening_error_deg=_err_deg(e.opening_angle, e.target_opening_angle),
            closing_error_deg=_err_deg(e.closing_angle, e.target_closing_angle),
            peak_lift_m=e.peak_lift, peak_velocity_m_s=e.peak_velocity,
            seating_velocity_m_s=e.seating_velocity, time_area_m_s=e.time_area,
            supply_energy_j=e.supply_energy))
    if rows:
        with open(out / 'events.csv', 'w', newline='') as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    missed = sum(s.missed_deadlines for s in status.values())
    last = {}
    for r in rows:
        last[r['valve_id']] = r
    print(f'\n{"valve":16s} {"open tgt":>9s} {"open act":>9s} {"close tgt":>9s} {"close act":>9s} '
          f'{"peak mm":>8s} {"seat m/s":>8s}')
    for vid in sorted(last):
        r = last[vid]
        print(f'{vid:16s} {r["target_opening_deg"]:9.2f} {r["actual_opening_deg"]:9.2f} '
              f'{r["target_closing_deg"]:9.2f} {r["actual_closing_deg"]:9.2f} '
              f'{r["peak_lift_m"] * 1e3:8.3f} {r["seating_velocity_m_s"]:8.3f}')
    late = [r for r in rows if r['cycle'] >= 2]
    summary = dict(
        valves=len(status), cycles=args.cycles, rpm=args.rpm, mode=args.mode,
        processes=bool(args.processes), sim_time_s=sim, wall_time_s=wall,
        real_time_factor=sim / wall if wall > 0 else None, missed_deadlines=missed,
        events=len(rows),
        worst_timing_error_deg_after_cycle_2=max(
            (max(abs(r['opening_error_deg']), abs(r['closing_error_deg'])) for r in late), default=None),
        worst_seating_velocity_m_s=max((r['seating_velocity_m_s'] for r in rows), default=None))
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    print(f'\nreal-time factor {summary["real_time_factor"]:.3f}  missed deadlines {missed}  '
          f'worst timing error (cycle >= 2) {summary["worst_timing_error_deg_after_cycle_2"]} deg')
    print(json.dumps(summary))
    return 0


def _err_deg(actual, target):
    from .engine import angle_error
    if not (math.isfinite(actual) and math.isfinite(target)):
        return math.nan
    return math.degrees(angle_error(actual, target))
