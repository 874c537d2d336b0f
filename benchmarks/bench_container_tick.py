"""The wall time of one clock tick of a plant_container hosting the 16-valve engine on one rail,
in-process and hot: its real nodes (rclpy, no subscribers) fed crank states and the commands
of the firing order by direct calls, tick after tick, as fast as they go (the messages' bytes
made before the timing: what is timed is the container's).

Run: .venv/bin/python benchmarks/bench_container_tick.py [--ticks 800] [--rpm 3000] [--repeats 3]
         [--wake MS]
Prints the wall and CPU time per 5 ms tick (best of the repeats), the kernel's share, and the
budget it leaves in real time (a tick must take less than 5 ms of wall time, with the ECU,
the crank and the observer beside it on a 2-core machine). --wake MS sleeps that long after
each tick, as the container sleeps between two crank states in real time: the wall time is then
that of the ticks alone, their code and data out of the caches after each sleep
(docs/performance.md, "Waking up"). Nothing is asserted.
"""
from __future__ import annotations

import argparse
import math
import os
import time

TICK = 0.005


def run(ticks: int, rpm: float, wake: float = 0.0) -> tuple[float, float, float]:
    """(wall, CPU, kernel) seconds per tick, sleeping `wake` [s] after each."""
    import rclpy
    from hvts_msgs.msg import CrankState, SolenoidCommand, SolenoidCommandArray
    from rclpy.serialization import serialize_message
    from hvts_ros.engine import CYCLE, rpm_to_rad_s, valve_ids, wrap
    from hvts_ros.model import valve as model_valve
    from hvts_ros.nodes.common import s_to_stamp
    ids = valve_ids(4, 4)
    rclpy.init(args=['--ros-args', '-p', 'valve_ids:=[' + ', '.join(ids) + ']', '-p', 'rail_id:=rail',
                     '-p', 'status_period:=0.05', '-p', 'start_gate_subscribers:=0'])
    from hvts_ros.nodes.plant_container import plant_container
    nodes = plant_container()
    subs = nodes[0]._subscriptions
    on_crank = [s for s in subs if s.msg_type is CrankState][0].callback
    # each cylinder's arrays to its plants as the container's live readers hand them over (LiveCommands:
    # taken at each crank state, status_period > 0), through the same callbacks
    live = nodes[1].live
    on_commands = {live.takes.owner.resolve_topic_name(t): cb for t, cb in live.callbacks.items()}
    w = rpm_to_rad_s(rpm)
    cycle = CYCLE / w
    kernel = [0.0]
    step = model_valve.advance_rail

    def timed(*a):
        t = time.perf_counter()
        out = step(*a)
        kernel[0] += time.perf_counter() - t
        return out
    model_valve.advance_rail = timed
    seq = {}

    def messages(k):
        """The raw command arrays and the raw crank state of tick k (made before the timing)."""
        t = k * TICK
        by_cylinder = {}  # the commands of one cylinder and tick in one message, as the ECU sends them
        for i, vid in enumerate(ids):  # OPEN and CLOSE of each valve once a cycle, 25 ms ahead
            phase = (i // 4) * cycle / 4 + (0.0 if 'intake' in vid else cycle / 2)
            for offset, command in ((0.0, SolenoidCommand.OPEN), (0.011, SolenoidCommand.CLOSE)):
                te = phase + offset + cycle * math.ceil((t - phase - offset) / cycle)
                if t <= te < t + TICK:
                    seq[vid] = seq.get(vid, 0) + 1
                    m = SolenoidCommand(valve_id=vid, command=command, execution_time=te + 0.025,
                                        sequence=seq[vid], ecu_epoch=1)
                    m.header.stamp = s_to_stamp(t)
                    by_cylinder.setdefault(vid.partition('_')[0], []).append(m)
        arrays = [(on_commands[f'/{cyl}/solenoid_commands'], serialize_message(  # (raw, as the ECU sends them)
            SolenoidCommandArray(header=commands[0].header, commands=commands))) for cyl, commands in by_cylinder.items()]
        m = CrankState(angle=wrap(w * t), speed=w, speed_setpoint=w, cycle=int(w * t / CYCLE))
        m.header.stamp = s_to_stamp(t)
        return arrays, serialize_message(m)  # (the container's crank subscription is raw)

    def tick(arrays, crank):
        for callback, raw in arrays:
            callback(raw)
        on_crank(crank)
    try:
        for k in range(40):
            tick(*messages(k))
        made = [messages(k) for k in range(40, 40 + ticks)]
        kernel[0] = 0.0
        busy, clock, c0 = 0.0, time.perf_counter, time.process_time()
        for k in range(ticks):
            t0 = clock()
            tick(*made[k])
            busy += clock() - t0
            if wake > 0.0:
                time.sleep(wake)
        cpu = time.process_time() - c0
        return busy / ticks, cpu / ticks, kernel[0] / ticks
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
        model_valve.advance_rail = step


def main():
    ap = argparse.ArgumentParser(description=' '.join(__doc__.split('\n\n')[0].split()))
    ap.add_argument('--ticks', type=int, default=800, help='ticks timed (default: 800)')
    ap.add_argument('--rpm', type=float, default=3000.0, help='engine speed [rpm] (default: 3000)')
    ap.add_argument('--repeats', type=int, default=3, help='runs, each in a process of its own; the best kept')
    ap.add_argument('--wake', type=float, default=0.0, help='sleep after each tick [ms] (default: 0)')
    args = ap.parse_args()
    if os.environ.get('HVTS_BENCH_CHILD'):
        wall, cpu, kern = run(args.ticks, args.rpm, args.wake * 1e-3)
        print(f'{wall} {cpu} {kern}')
        return
    import subprocess
    import sys
    best = None
    for _ in range(args.repeats):
        out = subprocess.run([sys.executable, __file__, '--ticks', str(args.ticks), '--rpm', str(args.rpm),
                              '--wake', str(args.wake)],
                             env=dict(os.environ, HVTS_BENCH_CHILD='1'), capture_output=True, text=True, check=True)
        row = tuple(float(x) for x in out.stdout.split()[-3:])
        best = row if best is None or row[0] < best[0] else best
    wall, cpu, kern = best
    print(f'{args.rpm:.0f} rpm, 16 valves on one rail, one plant_container, {args.ticks} ticks of {TICK * 1e3:g} ms'
          + (f', {args.wake:g} ms of sleep after each' if args.wake > 0.0 else ''))
    print(f'wall per tick {wall * 1e3:.2f} ms ({wall / TICK:.0%} of the tick), CPU {cpu * 1e3:.2f} ms, '
          f'kernel {kern * 1e3:.2f} ms ({kern / wall:.0%} of the wall time), the rest {(wall - kern) * 1e3:.3f} ms')


if __name__ == '__main__':
    main()
