"""An ECU process killed (SIGKILL) and another started in its place while the engine runs in real
time: how long until the new one commands the valves, and do they then actuate in every cycle?

Run: .venv/bin/python benchmarks/bench_ecu_restart.py [--plants-per-process 2] [--domain-id 88]
         [--cycles 20]

One cylinder of two valves in real time at 3000 rpm (hvts_ros.harness.EngineGraph, node
processes); after 30 cycles the ECU is killed (kill_ecu), 1 s of wall time later it is started
again (restart_ecu: the same parameters, the graph's start gate among them). The takeover: from that start
to the first event answering the new ECU's commands (its ecu_epoch), in wall time and engine
cycles (a Python process's start-up, rclpy's and the ECU's imports and tables, discovery and the
25 ms lead; the plants meanwhile fall back to CLOSE and report "ECU silent"). Then --cycles more:
prints how many of them each valve actuated in under the new epoch, the worst opening error
there and the plants' last statuses. Exit code 0 when the new ECU took over within 30 s and
every valve actuated in each of those cycles, else 1. Not a test (test_reliability.py has one
like it): docs/reliability.md ("A dead or silent ECU") keeps what it gave."""
from __future__ import annotations

import argparse
import math
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--plants-per-process', type=int, default=2, help='2: a plant_container, 1: a plant_node each')
    ap.add_argument('--domain-id', type=int, default=88, help='ROS domain of the run (default: 88)')
    ap.add_argument('--cycles', type=int, default=20, help='engine cycles counted after the takeover (default: 20)')
    args = ap.parse_args(argv)
    from hvts_ros.engine import angle_error
    from hvts_ros.harness import EngineGraph
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, mode='realtime', processes=True,
                     plants_per_process=args.plants_per_process, domain_id=args.domain_id) as g:
        g.run_cycles(30, timeout=60)
        missed = [lambda: sum(m.missed_deadlines for m in g.obs.status.values())]
        missed.append(missed[0]())  # (the plants' missed deadlines: before the kill, at the takeover, at the end)
        g.kill_ecu()
        g.spin_for(1.0)
        epoch0 = max(e.ecu_epoch for e in g.obs.events)
        g.restart_ecu()
        started, cycle0 = time.monotonic(), g.cycles()
        try:
            g.wait_for(lambda: any(e.ecu_epoch > epoch0 for e in g.obs.events[-8:]), timeout=30,
                       what='an event answering the new ECU')
        except TimeoutError as e:
            print(f'FAIL: {e}')
            return 1
        took, took_cycles = time.monotonic() - started, g.cycles() - cycle0
        missed.append(missed[0]())
        start = g.cycles() + 1
        g.run_to_cycle(start + args.cycles + 1, timeout=60)  # (+1: the last cycle's events are in)
        events = list(g.obs.events)
        status = dict(g.obs.status)
        missed.append(missed[0]())
    late = [e for e in events if start <= e.cycle < start + args.cycles and e.ecu_epoch > epoch0]
    print(f'takeover: {took:.2f} s of wall time ({took_cycles} engine cycles) from the new ECU\'s start to the '
          'first event answering it')
    print(f'the plants\' missed deadlines: {missed[1]} before the kill, {missed[2]} at the takeover, {missed[3]} '
          'at the end')
    ok = True
    for vid in g.ids:
        n = len({e.cycle for e in late if e.valve_id == vid})
        ok = ok and n == args.cycles
        s = status.get(vid)
        print(f'{vid}: actuated in {n} of the {args.cycles} cycles after it; last status: '
              f'{s.message if s is not None else "none"}')
    worst = max((abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))) for e in late),
                default=math.nan)
    print(f'worst opening error there: {worst:.3f} deg')
    return 0 if ok else 1


if __name__ == '__main__':
    raise SystemExit(main())
