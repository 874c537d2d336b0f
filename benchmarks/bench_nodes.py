"""Node-suite benchmark: the 16-valve engine at 3000 and 7000 rpm.

For each speed it runs
  * lockstep, all nodes in one process (one executor): real-time factor achieved;
  * lockstep, one OS process per node: real-time factor achieved;
  * real time (real_time_factor 1), one OS process per node, and with the 4 plants of a
    cylinder in one plant_container process (composition): whether it keeps up,
    i.e. the sim time reached per wall second, the crank's overruns, the
    plants' missed deadlines, and the CPU the plant processes use (and, from it,
    the cores one valve needs to run in real time: integration plus ROS work).
and prints one table. Not a test: the figures depend on the machine's load.

    .venv/bin/python benchmarks/bench_nodes.py [--cycles 5] [--seconds 5] [--rpm 3000 7000]
"""
import argparse
import json
import math
import os
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from hvts_ros.harness import EngineGraph  # noqa: E402


def lockstep(rpm, cycles, processes, domain):
    with EngineGraph(cylinders=4, valves_per_cylinder=4, rpm=rpm, mode='lockstep', processes=processes,
                     domain_id=domain, crank_params={'stop_after_cycles': cycles + 1}) as g:
        g.run_cycles(1, timeout=600)  # warm-up cycle, not measured
        t0, s0 = time.monotonic(), g.sim_time()
        g.run_cycles(cycles, timeout=3600)
        wall, sim = time.monotonic() - t0, g.sim_time() - s0
        g.spin_for(0.3)
        missed = sum(s.missed_deadlines for s in g.obs.status.values())
    return dict(rtf=sim / wall, missed=missed, overruns=None, sim_s=sim, wall_s=wall)


def cpu_seconds(pid):
    """User + system CPU time of a process so far [s] (/proc/<pid>/stat)."""
    try:
        f = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf('SC_CLK_TCK')
    except OSError:
        return math.nan


def crank_time(g):
    """(wall time, sim time), both taken by the crank node when it sent a fresh
    hvts/crank_node diagnostics message: the crank's own pace, not the observer's view of
    it (which lags when the observer is busy)."""
    seen = g.obs.diagnostics.get('hvts/crank_node')
    g.wait_for(lambda: g.obs.diagnostics.get('hvts/crank_node') is not seen, timeout=10)
    kv = g.diagnostic('hvts/crank_node')[2]
    return float(kv['wall_time']), float(kv['sim_time'])


def realtime(rpm, seconds, processes, domain, vpc=4, per_process=1):
    with EngineGraph(cylinders=4, valves_per_cylinder=vpc, rpm=rpm, mode='realtime', processes=processes,
                     domain_id=domain, plants_per_process=per_process) as g:
        g.spin_for(1.0)  # let the start-up settle
        plants = [p.pid for p in g.procs if p.hvts_exe in ('plant_node', 'plant_container')]
        n_valves = len(g.ids)
        c0, w0 = sum(cpu_seconds(p) for p in plants), time.monotonic()
        t0, s0 = crank_time(g)
        g.spin_for(seconds)
        t1, s1 = crank_time(g)
        plant_cores = (sum(cpu_seconds(p) for p in plants) - c0) / (time.monotonic() - w0)
        wall, sim = t1 - t0, s1 - s0
        g.wait_for(lambda: g.diagnostic('hvts/crank_node') is not None, timeout=10)
        overruns = int(g.diagnostic('hvts/crank_node')[2]['overruns'])
        missed = sum(s.missed_deadlines for s in g.obs.status.values())
    return dict(rtf=sim / wall, missed=missed, overruns=overruns, sim_s=sim, wall_s=wall,
                plant_cores=plant_cores, plant_cores_per_valve_rt=plant_cores / max(sim / wall, 1e-9) / n_valves)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--cycles', type=int, default=5)
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--rpm', type=float, nargs='+', default=[3000.0, 7000.0])
    a = ap.parse_args()
    rows = []
    domain = 10 + os.getpid() % 90  # (ids above 101 map to ephemeral UDP ports on Linux)
    for rpm in a.rpm:
        for name, fn in (('lockstep, one process', lambda: lockstep(rpm, a.cycles, False, domain)),
                         ('lockstep, process per node', lambda: lockstep(rpm, a.cycles, True, domain)),
                         ('realtime, process per node', lambda: realtime(rpm, a.seconds, True, domain)),
                         ('realtime, process per cylinder', lambda: realtime(rpm, a.seconds, True, domain,
                                                                             per_process=4)),
                         ('realtime, 8 valves (1+1/cyl)', lambda: realtime(rpm, a.seconds, True, domain, 2))):
            r = fn()
            r.update(rpm=rpm, setup=name)
            rows.append(r)
            print(json.dumps(r), flush=True)
    print('\n4 cylinders x 4 valves = 16 plants unless stated; dt 4 us, tick 5 ms, lead 25 ms, batches every 20 ms')
    print('plant cores: CPU of all plant processes; per valve at RT: cores one valve needs for real time')
    print(f'{"rpm":>6s}  {"set-up":30s} {"RTF":>7s} {"overruns":>9s} {"missed":>7s} {"plant cores":>12s} '
          f'{"per valve at RT":>16s}')
    for r in rows:
        ov = '-' if r['overruns'] is None else str(r['overruns'])
        pc = f'{r["plant_cores"]:.2f}' if 'plant_cores' in r else '-'
        pv = f'{r["plant_cores_per_valve_rt"]:.3f}' if 'plant_cores' in r else '-'
        print(f'{r["rpm"]:6.0f}  {r["setup"]:30s} {r["rtf"]:7.3f} {ov:>9s} {r["missed"]:7d} {pc:>12s} {pv:>16s}')


if __name__ == '__main__':
    main()
