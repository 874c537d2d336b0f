"""The engine's 16 valves in one kernel: uncoupled (each its own supply, ValveBank), on one
shared rail (RailBank), and on the rail with the cylinders' gas loads, at 3000 and 7000 rpm.

Run: .venv/bin/python benchmarks/bench_engine_kernel.py [--seconds 0.4] [--repeats 3] [--digest]
         [--tree OTHER_CHECKOUT]
Prints, per case, the CPU seconds per simulated second (process time, best of the repeats)
and the real-time factor of one core (simulated seconds per CPU second). Nothing is asserted.
--tree compares this checkout's kernel with another's (e.g. a `git worktree` of an older
commit) in one process, the two run by turns, repeat after repeat: on a host whose speed drifts
by tens of per cent within minutes, a pair of runs a second apart shares the drift. Per case it
prints both bests and the median and range of the ratio this / other over the pairs. (The other
checkout's hvts_ros is imported as a copy named hvts_ros_other, in the temporary directory, kept
there so that its numba cache serves the next comparison.)
--digest adds, per case, the sha1 of every member's samples and events and of the bank's final
state (states, monitors, the rail's state): two checkouts whose digests agree integrate the
engine bit-identically.
The commands follow the firing order (1-3-4-2) at constant speed: OPEN 10 deg and CLOSE 230
deg of each cylinder's intake, 490 and 710 deg of its exhaust, advanced by the 3000 rpm
delays; advanced in 5 ms ticks through the first member, as a plant_container does, every
10th step's sample kept (the plants' sample_decimation).
CPU times are measured on a shared machine: expect noise of some 10-20 %.
"""
from __future__ import annotations

import argparse
import hashlib
import math
import time

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hvts_ros, not the installed one

import importlib
import shutil
import statistics
import tempfile
import types

import hvts_ros.engine as engine
import hvts_ros.model.cylinder as cylinder
import hvts_ros.model.params as params
import hvts_ros.model.valve as valve

THIS = types.SimpleNamespace(engine=engine, cylinder=cylinder, params=params, valve=valve)

ANGLES = {'intake': (10.0, 230.0), 'exhaust': (490.0, 710.0)}
D_OPEN, D_CLOSE = 1.50e-3, 3.9e-3  # [s] OPEN / CLOSE command to the threshold, about


def other_tree(tree: Path) -> types.SimpleNamespace:
    """The modules case() uses, from another checkout's hvts_ros (a copy named hvts_ros_other:
    its imports are relative)."""
    src = (tree / 'hvts_ros').resolve()
    if not (src / 'model' / 'integrator.py').is_file():
        raise SystemExit(f'--tree {tree}: no hvts_ros/model/integrator.py there')
    root = Path(tempfile.gettempdir()) / 'hvts_kernel_tree' / hashlib.sha1(str(src).encode()).hexdigest()[:12]
    dest = root / 'hvts_ros_other'
    fresh = lambda: all((dest / f.relative_to(src)).is_file() and (dest / f.relative_to(src)).read_bytes() == f.read_bytes()
                        for f in src.rglob('*.py'))
    if not dest.exists() or not fresh():
        shutil.rmtree(dest, ignore_errors=True)
        shutil.copytree(src, dest, ignore=shutil.ignore_patterns('__pycache__'))  # (mtimes kept: the cache's key)
    sys.path.insert(0, str(root))
    mod = lambda name: importlib.import_module(f'hvts_ros_other.{name}')
    return types.SimpleNamespace(engine=mod('engine'), cylinder=mod('model.cylinder'), params=mod('model.params'),
                                 valve=mod('model.valve'))


def case(rpm: float, rail: bool, gas: bool, seconds: float, digest=None, code=THIS) -> float:
    """CPU seconds per simulated second of the 16-valve engine; digest (a hashlib object), if
    given, is updated with every member's samples and events and the bank's final state. code:
    the modules of the checkout to run (THIS, or other_tree's)."""
    CYCLE, cylinder_offset, rpm_to_rad_s, valve_ids = (getattr(code.engine, k) for k in
                                                       ('CYCLE', 'cylinder_offset', 'rpm_to_rad_s', 'valve_ids'))
    CylinderParams, pressure_trace = code.cylinder.CylinderParams, code.cylinder.pressure_trace
    RailParams, ValveParams = code.params.RailParams, code.params.ValveParams
    p = ValveParams()
    bank = code.valve.RailBank(RailParams(), p.dt) if rail else code.valve.SharedBank(p.dt)
    if rail:
        bank.rail_decimation = 10  # as a plant_container's rail publishes
    w = rpm_to_rad_s(rpm)
    cycle = CYCLE / w
    c = CylinderParams()
    trace = pressure_trace(c)
    members = []
    for vid in valve_ids(4, 4):
        cyl = int(vid[3])
        kind = 'intake' if 'intake' in vid else 'exhaust'
        m = bank.member(p, 10)  # every 10th step kept, as the plants publish
        if gas:
            m.set_cylinder_trace(trace)
            m.set_gas_load(c.head_area(kind), c.port_pressure(kind), cylinder_offset(cyl, 4))
        m.set_crank(0.0, 0.0, w, 0.0)
        o, cl = ANGLES[kind]
        t0 = cylinder_offset(cyl, 4) / w
        k = 0
        while t0 + k * cycle < seconds + cycle:
            base = t0 + k * cycle
            for deg, d, cmd in ((o, D_OPEN, 'open'), (cl, D_CLOSE, 'close')):
                t = base + math.radians(deg) / w - d
                if t > 0.0:
                    m.command(t, cmd)
            k += 1
        members.append(m)
    members[0].advance_to(5e-3)  # load the kernel
    t_cpu = time.process_time()
    tick = 5e-3
    while members[0].t < seconds - 1e-9:
        t_next = members[0].t + tick
        for m in members:
            a = m.advance_to(t_next)
            if digest is not None:
                digest.update(a.samples.tobytes())
                digest.update(repr(a.events).encode())
    cpu = (time.process_time() - t_cpu) / (seconds - 5e-3)
    if digest is not None:
        for arr in (bank.S, bank.mons) + ((bank.R,) if rail else ()):
            digest.update(arr.tobytes())
    return cpu


def main():
    ap = argparse.ArgumentParser(description=' '.join(__doc__.split('\n\n')[0].split()))
    ap.add_argument('--seconds', type=float, default=0.4, help='simulated seconds per case (default: 0.4)')
    ap.add_argument('--repeats', type=int, default=3, help='repeats, the best kept (default: 3)')
    ap.add_argument('--digest', action='store_true',
                    help='also print the sha1 of each case\'s results and final state (one run of each)')
    ap.add_argument('--tree', type=Path, help='another checkout whose kernel runs by turns with this one\'s')
    args = ap.parse_args()
    if args.tree is not None:
        return compare(args, other_tree(args.tree))
    print(f'{"rpm":>5s} {"supply":<22s} {"CPU s per sim s":>16s} {"real-time factor, one core":>27s}'
          + ('  sha1 of results and final state' if args.digest else ''))
    for rpm in (3000.0, 7000.0):
        for rail, gas, label in ((False, False, 'each valve its own'), (True, False, 'one rail'),
                                 (True, True, 'one rail, gas loads')):
            best = min(case(rpm, rail, gas, args.seconds) for _ in range(args.repeats))
            line = f'{rpm:5.0f} {label:<22s} {best:16.3f} {1.0 / best:27.2f}'
            if args.digest:
                h = hashlib.sha1()
                case(rpm, rail, gas, args.seconds, h)
                line += f'  {h.hexdigest()}'
            print(line, flush=True)


def compare(args, other) -> None:
    """Per case: this checkout's and the other's best, and this / other over the pairs of runs."""
    print(f'{"rpm":>5s} {"supply":<22s} {"this: CPU s per sim s":>22s} {"other":>7s} {"this / other: median":>21s}'
          f' {"range":>13s}  (best of {args.repeats} pairs)')
    for rpm in (3000.0, 7000.0):
        for rail, gas, label in ((False, False, 'each valve its own'), (True, False, 'one rail'),
                                 (True, True, 'one rail, gas loads')):
            for code in (THIS, other):  # (compiled or loaded, warm)
                case(rpm, rail, gas, 0.02, code=code)
            pairs = []
            for i in range(args.repeats):
                order = (THIS, other) if i % 2 == 0 else (other, THIS)
                got = {id(code): case(rpm, rail, gas, args.seconds, code=code) for code in order}
                pairs.append((got[id(THIS)], got[id(other)]))
            ratio = [a / b for a, b in pairs]
            print(f'{rpm:5.0f} {label:<22s} {min(a for a, _ in pairs):22.3f} {min(b for _, b in pairs):7.3f} '
                  f'{statistics.median(ratio):21.3f} {min(ratio):6.3f}-{max(ratio):.3f}', flush=True)


if __name__ == '__main__':
    main()
