"""An ECU process killed (SIGKILL) and another started in its place while the engine runs in real
time: how long until the new one commands the valves, and do they then actuate in every cycle?

Run: .venv/bin/python benchmarks/bench_ecu_restart.py [--plants-per-process 2] [--domain-id 88]
         [--cycles 20]

One cylinder of two valves in real time at 3000 rpm (hvts_ros.harness.EngineGraph, node
processes, the ECU a command line of its own: `ecu=`); after 30 cycles the ECU is killed, 1 s of
wall time later a second one is started with the same arguments. The takeover: from that start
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
import os
import signal
import subprocess
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--plants-per-process', type=int, default=2, help='2: a plant_container, 1: a plant_node each')
    ap.add_argument('--domain-id', type=int, default=88, help='ROS domain of the run (default: 88)')
    ap.add_argument('--cycles', type=int, default=20, help='engine cycles counted after the takeover (default: 20)')
    args = ap.parse_args(argv)
    from hvts_ros.engine import angle_error
    from hvts_ros.harness import EngineGraph
    cmd = [sys.executable, '-m', 'hvts_ros.nodes.ecu_node', '--ros-args', '-p', 'cylinders:=1',
           '-p', 'valves_per_cylinder:=2']
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, mode='realtime', processes=True,
                     plants_per_process=args.plants_per_process, ecu=cmd, domain_id=args.domain_id) as g:
        g.run_cycles(30, timeout=60)
        missed = [lambda: sum(m.missed_deadlines for m in g.obs.status.values())]
        missed.append(missed[0]())  # (the plants' missed deadlines: before the kill, at the takeover, at the end)
        first = g.ecu_proc
        g.procs.remove(first)  # (killed on purpose: not a node process that died)
        first.send_signal(signal.SIGKILL)
        first.wait()
        g.spin_for(1.0)
        env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id))
        env.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')  # (as the harness starts its node processes)
        # (its start gate as the graph's own ECU has it: no command before its plants' readers match)
        second = subprocess.Popen(cmd + ['-p', f'start_gate_subscribers:={g.ecu_start_gate}'], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        started, cycle0 = time.monotonic(), g.cycles()
        try:
            epoch0 = max(e.ecu_epoch for e in g.obs.events)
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
        finally:
            second.terminate()
            second.wait()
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
