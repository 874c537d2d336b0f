"""Flood benchmark: one valve's commands flooded on its cylinder's command topic, in real time,
and what it costs the cylinder's other valve (whose plant hears the flood too).

    .venv/bin/python benchmarks/bench_flood.py                   # 10000 commands/s for 3 s
    .venv/bin/python benchmarks/bench_flood.py --rate 20000 --seconds 5 --mode lockstep

One cylinder, two valves, one process per node (realtime, 3000 rpm by default). After two
engine cycles this process (a stray peer on another participant) sends --rate valid
OPEN/CLOSE alternations per second of wall time for cyl1_intake1, with an ecu_epoch later
than the ECU's (so they take the valve over), for --seconds. It prints, for the flooded
valve, the commands sent, received, counted lost and refused by the rate limit, and, for
the cylinder's other valve (cyl1_exhaust1), the missed deadlines and the worst timing
error of its actuations during and after the flood, with the crank's overruns. Figures
are printed, not judged.
"""
from __future__ import annotations

import argparse
import json
import math
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rate', type=float, default=10000.0, help='flood commands per second of wall time')
    ap.add_argument('--seconds', type=float, default=3.0, help='flood duration [s of wall time]')
    ap.add_argument('--mode', choices=['realtime', 'lockstep'], default='realtime')
    ap.add_argument('--rpm', type=float, default=3000.0)
    args = ap.parse_args(argv)
    from hvts_msgs.msg import SolenoidCommand, SolenoidCommandArray

    from hvts_ros.engine import angle_error
    from hvts_ros.harness import EngineGraph
    from hvts_ros.nodes.common import RELIABLE
    vid, other = 'cyl1_intake1', 'cyl1_exhaust1'
    with EngineGraph(cylinders=1, valves_per_cylinder=2, processes=True, mode=args.mode, rpm=args.rpm) as g:
        # the ECU's commands for the valve: the sequence of its newest (it numbers them 1, 2, 3,
        # ...; its EcuProgress is for a lockstep crank only); the first epoch heard is the ECU's
        progress = {vid: 0}

        def count(msg):
            for m in msg.commands:
                if m.valve_id != vid:
                    continue
                progress.setdefault('epoch', m.ecu_epoch)
                if m.ecu_epoch == progress['epoch']:
                    progress[vid] = max(progress[vid], m.sequence)
        g.observer.create_subscription(SolenoidCommandArray, 'cyl1/solenoid_commands', count, RELIABLE)
        pub = g.observer.create_publisher(SolenoidCommandArray, 'cyl1/solenoid_commands', RELIABLE)
        g.run_cycles(2, timeout=180)
        g.wait_for(lambda: pub.get_subscription_count() >= 1 and 'epoch' in progress and vid in g.obs.status,
                   timeout=30)
        before = g.obs.status[other].missed_deadlines
        c0 = g.cycles()
        n = int(args.rate * args.seconds)
        epoch = progress['epoch'] + 1
        t0 = time.monotonic()
        t_sim = g.sim_time()
        for i in range(n):
            pub.publish(SolenoidCommandArray(commands=[SolenoidCommand(
                valve_id=vid, command=SolenoidCommand.OPEN if i % 2 == 0 else SolenoidCommand.CLOSE,
                execution_time=t_sim + 0.05 + i * 1e-6, sequence=i + 1, ecu_epoch=epoch)]))
            if i % 100 == 99:
                g.spin_for(max(0.0, t0 + (i + 1) / args.rate - time.monotonic()))
        wall = time.monotonic() - t0

        def accounted():
            s = g.obs.status.get(vid)
            return s is not None and s.commands_received + s.lost_commands >= progress[vid] + n
        try:
            g.wait_for(accounted, timeout=60)
        except TimeoutError:
            pass
        g.run_cycles(2, timeout=120)
        g.spin_for(1.5)  # the last diagnostics
        st, so = g.obs.status[vid], g.obs.status[other]
        kv = (g.diagnostic(f'hvts/plant/{vid}') or (0, '', {}))[2]
        crank = g.diagnostic('hvts/crank_node')
        errs = [max(abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))),
                    abs(math.degrees(angle_error(e.closing_angle, e.target_closing_angle))))
                for e in g.obs.events if e.valve_id == other and e.cycle > c0]
        out = {'mode': args.mode, 'rpm': args.rpm, 'flood_sent': n, 'flood_wall_s': round(wall, 3),
               'flood_rate_per_s': round(n / wall), 'ecu_commands_sent_to_flooded': progress[vid],
               'flooded_received': st.commands_received, 'flooded_lost_counted': st.lost_commands,
               'flooded_rate_limited': int(kv.get('rejected_rate_limited', -1)),
               'unaccounted': progress[vid] + n - st.commands_received - st.lost_commands,
               'other_missed_deadlines_during_and_after': so.missed_deadlines - before,
               'other_events_after_flood_start': len(errs),
               'other_worst_timing_error_deg': max(errs) if errs else None,
               'crank_overruns': crank[2].get('overruns') if crank else None}
    for k, v in out.items():
        print(f'{k:40s} {v}')
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
