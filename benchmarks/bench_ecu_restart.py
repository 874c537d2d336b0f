"""An ECU process killed (SIGKILL) and another started in its place while the engine runs in real
time: do the valves actuate in every cycle again?

Run: .venv/bin/python benchmarks/bench_ecu_restart.py [--plants-per-process 2] [--domain-id 88]

One cylinder of two valves in real time at 3000 rpm (hvts_ros.harness.EngineGraph, node
processes, the ECU a command line of its own: `ecu=`); after 30 cycles the ECU is killed, 1 s of
wall time later a second one is started with the same arguments, and the engine runs 40 cycles
more. Prints the ECU epochs heard, how many of the last 20 cycles each valve actuated in (the
new ECU's epoch), the worst opening error there and the plants' last statuses. Exit code 0 when
every valve actuated in each of the last 20 cycles, else 1. Not a test: docs/reliability.md ("A
dead or silent ECU") keeps what it gave."""
from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--plants-per-process', type=int, default=2, help='2: a plant_container, 1: a plant_node each')
    ap.add_argument('--domain-id', type=int, default=88, help='ROS domain of the run (default: 88)')
    args = ap.parse_args(argv)
    from hvts_ros.engine import angle_error
    from hvts_ros.harness import EngineGraph
    cmd = [sys.executable, '-m', 'hvts_ros.nodes.ecu_node', '--ros-args', '-p', 'cylinders:=1',
           '-p', 'valves_per_cylinder:=2']
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, mode='realtime', processes=True,
                     plants_per_process=args.plants_per_process, ecu=cmd, domain_id=args.domain_id) as g:
        g.run_cycles(30, timeout=60)
        first = g.ecu_proc
        g.procs.remove(first)  # (killed on purpose: not a node process that died)
        first.send_signal(signal.SIGKILL)
        first.wait()
        g.spin_for(1.0)
        env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id))
        env.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')  # (as the harness starts its node processes)
        second = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            g.run_cycles(40, timeout=60)
            end = g.cycles()
            events = list(g.obs.events)
            status = dict(g.obs.status)
        finally:
            second.terminate()
            second.wait()
    epochs = sorted({e.ecu_epoch for e in events})
    late = [e for e in events if e.cycle >= end - 20 and epochs and e.ecu_epoch == epochs[-1]]
    print(f'ECU epochs heard: {len(epochs)}; cycles to {end}')
    ok = True
    for vid in g.ids:
        n = len({e.cycle for e in late if e.valve_id == vid})
        ok = ok and n == 20
        s = status.get(vid)
        print(f'{vid}: actuated in {n} of the last 20 cycles; last status: '
              f'{s.message if s is not None else "none"}')
    worst = max((abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))) for e in late),
                default=math.nan)
    print(f'worst opening error there: {worst:.3f} deg')
    return 0 if ok else 1


if __name__ == '__main__':
    raise SystemExit(main())
