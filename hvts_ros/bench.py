"""`hvts bench`: the simulated engine bench, recorded, analysed, ended by a per-valve table.

Runs the node suite (in one process by default, or --processes), shows progress
once a second, records every hvts topic into --out/bag (rosbag2, MCAP) with
recorder_node, and at the end analyses the bag exactly as `hvts analyze` does
(events.csv, summary.json, plots in --out). The crank stops by itself after
--cycles engine cycles (stop_after_cycles), so every figure covers exactly those
cycles. With --no-record the table and summary come from the events the harness
observed (no bag, no plots, no sample-based columns).
"""
from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

from .analysis import EVENT_FIELDS, Recording, analyze, event_rows, json_safe, msg_fields, summarize, write_csv


def run_bench(args) -> int:
    from .harness import EngineGraph
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bag = None if args.no_record else out / 'bag'
    if bag is not None and bag.exists():
        print(f'[bench] removing the previous bag {bag}')
        shutil.rmtree(bag)
    t0 = time.monotonic()

    def progress(g):
        c = g.obs.crank
        rpm = c.speed * 60 / (2 * math.pi) if c else 0.0
        print(f'[bench] sim {g.sim_time():7.3f} s  cycle {g.cycles():4d}/{args.cycles}  '
              f'{rpm:6.0f} rpm  events {len(g.obs.events):5d}  wall {time.monotonic() - t0:6.1f} s',
              flush=True)

    with EngineGraph(cylinders=args.cylinders, valves_per_cylinder=args.valves_per_cylinder,
                     rpm=args.rpm, mode=args.mode, processes=args.processes,
                     plants_per_process=getattr(args, 'plants_per_process', 1),
                     domain_id=args.domain_id, params_file=args.params, record=bag,
                     crank_params={'stop_after_cycles': args.cycles}) as g:
        hosting = ('one process' if not args.processes else 'one process per node'
                   if g.plants_per_process == 1 else f'{g.plants_per_process} plants per process')
        print(f'[bench] {len(g.ids)} valves, {args.mode}, {args.rpm:.0f} rpm, {hosting}; '
              f'recording into {bag}' if bag else '; not recording', flush=True)
        # the real-time factor counts from the clock's start: the start gate holds t = 0 until
        # every node is there (seconds, with one process per node), which is not the engine's pace
        g.wait_for(lambda: g.sim_time() > 0.0, timeout=600.0, progress=progress)
        t_start, s_start = time.monotonic(), g.sim_time()
        g.run_cycles(args.cycles, timeout=3600.0, progress=progress)
        wall = time.monotonic() - t_start
        sim = g.sim_time()
        sim_run = sim - s_start
        g.spin_for(0.3)
        observed = [msg_fields(e, EVENT_FIELDS) for e in g.obs.events]
        status = dict(g.obs.status)
        samples_seen = dict(g.obs.samples)
    missed = sum(s.missed_deadlines for s in status.values())
    rejected = sum(s.rejected_commands for s in status.values())
    if bag is not None:
        summary, rows = analyze(bag, out)
    else:
        rows = event_rows(Recording(events=observed))
        write_csv(rows, out / 'events.csv')
        summary = summarize(Recording(events=observed), rows)
    summary.update(
        mode=args.mode, rpm=args.rpm, processes=bool(args.processes), cycles=args.cycles,
        plants_per_process=g.plants_per_process,
        valves=len(status), sim_time_s=sim, wall_time_s=wall,
        real_time_factor=sim_run / wall if wall > 0 else None, missed_deadlines=missed,
        rejected_commands=rejected, events_observed=len(observed),
        samples_published=sum(s.samples_published for s in status.values()),
        samples_observed=sum(samples_seen.values()))
    (out / 'summary.json').write_text(json.dumps(json_safe(summary), indent=2))
    last = {}
    for r in rows:
        last[r['valve_id']] = r
    print(f'\n{"valve":16s} {"open cmd":>9s} {"open act":>9s} {"close cmd":>9s} {"close act":>9s} '
          f'{"peak mm":>8s} {"seat m/s":>8s}   (deg CA, last cycle)')
    for vid in sorted(last):
        r = last[vid]
        print(f'{vid:16s} {r["commanded_opening_deg"]:9.2f} {r["actual_opening_deg"]:9.2f} '
              f'{r["commanded_closing_deg"]:9.2f} {r["actual_closing_deg"]:9.2f} '
              f'{r["peak_lift_m"] * 1e3:8.3f} {r["seating_velocity_m_s"]:8.3f}')
    w = summary.get('worst_timing_error_deg')
    print(f'\nreal-time factor {summary["real_time_factor"]:.3f}  missed deadlines {missed}  '
          f'worst timing error (cycle >= {summary["adapted_from_cycle"]}) '
          f'{"n/a" if w is None else f"{w:.3f}"} deg')
    if bag is not None:
        print(f'samples recorded {summary["samples_recorded"]} of {summary["samples_expected"]} '
              f'published (from the batches\' sample numbers), {summary["batch_gaps"]} gaps; '
              f'bag {bag}; tables and plots in {out}')
    print(json.dumps(json_safe(summary)))
    return 0
