"""The ECU's logic counted in instructions: what a shared host's load does not move.

Run: .venv/bin/python benchmarks/bench_ecu_replay.py [--rpm 7000] [--gas-load wiebe] [--cycles 40]
         [--tree OTHER_CHECKOUT ...] [--wake MS [--repeats N]]

Captures the calls ecu_node makes of EcuCore (on_crank, take_events_due, on_rail, hold_event,
with their arguments) over --cycles of the 16-valve engine on one rail
(core_engine.RailEngine, as benchmarks/bench_ecu_core.py drives it), then replays them under
valgrind's callgrind into a fresh EcuCore of this checkout and of each --tree (another
checkout's root, e.g. a `git worktree` of an older commit: the same captured calls for each),
and prints the instructions from the replay's first call to its last (callgrind's client
requests through a small C library built with gcc against valgrind/callgrind.h; a first replay
into another EcuCore warms every process-wide cache beforehand). A checkout whose ECU sends other
commands for the same calls says so (its command count differs). Each replay takes some minutes
(the interpreter's start-up under valgrind; 19 min for two trees on a fresh virtualenv, whose
offline tables an old tree computes under valgrind); nothing is asserted.
Needs valgrind (callgrind_annotate not needed) and gcc with valgrind's headers.

With --wake MS, no valgrind: the same calls replayed in a process of each tree by turns (--repeats
rounds), sleeping MS milliseconds after each on_crank, as ecu_node sleeps between two crank
states, and each call timed in thread CPU time: the CPU s per simulated s of each kind of call
as a node pays it, its code and data out of the caches after each sleep (on this virtual machine
a halted vCPU wakes with cold caches: docs/performance.md, "Waking up"). --wake 0 replays hot.
"""
from __future__ import annotations

import argparse
import glob
import os
import pickle
import re
import subprocess
import sys
import tempfile
import time
import types
from array import array
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CALLS = ('on_crank', 'take_events_due', 'on_rail', 'hold_event')
CONTROL_C = '''#include <valgrind/callgrind.h>
void hvts_count_start(void) { CALLGRIND_START_INSTRUMENTATION; CALLGRIND_ZERO_STATS; }
void hvts_count_stop(void) { CALLGRIND_DUMP_STATS; CALLGRIND_STOP_INSTRUMENTATION; }
'''


def _plain(x):
    """A call's argument as the replay gets it: a float64 array as array('d') (as cdr.RawReader
    gives it), another sequence as a list, an event as a namespace of its fields (picklable,
    the fields EcuCore reads by name)."""
    if isinstance(x, (str, int, float, tuple)) or x is None:
        return x
    if getattr(x, 'dtype', None) == np.float64:
        return array('d', x)
    if hasattr(x, '__len__'):
        return list(x)
    return types.SimpleNamespace(**{k: getattr(x, k) for k in dir(x)
                                    if not k.startswith('_') and not callable(getattr(x, k))})


def capture(rpm: float, gas_load: str, cycles: int, out: Path) -> int:
    sys.path.insert(0, str(ROOT))
    from hvts_ros.core_engine import RailEngine
    from hvts_ros.ecu import EcuCore
    ecu = EcuCore(4, 4, epoch=1, gas_load=gas_load)
    ecu.prepare_rails()
    eng = RailEngine(ecu, rpm=rpm, plant_kw={'gas_load': gas_load} if gas_load != 'none' else None)
    log = []
    for name in CALLS:
        def logged(*a, _f=getattr(ecu, name), _n=name, **k):
            log.append((_n, tuple(_plain(x) for x in a), k))
            return _f(*a, **k)
        setattr(ecu, name, logged)
    eng.run_cycles(cycles)
    out.write_bytes(pickle.dumps({'gas_load': gas_load, 'calls': log}))
    return len(log)


def _fresh_ecu(gas_load: str):
    """An EcuCore of the hvts_ros on sys.path as a replay starts it: its offline tables ready."""
    from hvts_ros.ecu import EcuCore
    ecu = EcuCore(4, 4, epoch=1, gas_load=gas_load)
    ecu.prepare_rails()
    ecu.prepare_speed_limit()
    return ecu


def replay(calls_file: str, control: str | None, wake: float | None = None) -> None:
    """Replay calls_file into a fresh EcuCore of the hvts_ros on sys.path (a warm-up replay into
    another first), counted by callgrind between the control library's start and stop; with
    wake [s], each call timed in thread CPU time, sleeping `wake` after each on_crank."""
    import ctypes
    d = pickle.loads(Path(calls_file).read_bytes())
    lib = ctypes.CDLL(control) if control else None
    if wake is not None:
        ecu = _fresh_ecu(d['gas_load'])
        cost, commands, clock, sleep = dict.fromkeys(CALLS, 0.0), 0, time.thread_time, time.sleep
        for name, a, k in d['calls']:
            f = getattr(ecu, name)
            t0 = clock()
            r = f(*a, **k)
            cost[name] += clock() - t0
            if name == 'on_crank':
                commands += len(r.commands)
                if wake > 0.0:
                    sleep(wake)
        ts = [a[0] for name, a, k in d['calls'] if name == 'on_crank']
        sim = ts[-1] - ts[0]
        print('WOKEN ' + ' '.join(f'{k} {v / sim:.5f}' for k, v in cost.items())
              + f' all {sum(cost.values()) / sim:.5f} commands {commands}')
        return
    for counted in (False, True):
        ecu = _fresh_ecu(d['gas_load'])
        calls = [(getattr(ecu, name), a, k, name == 'on_crank') for name, a, k in d['calls']]
        commands = 0
        if counted and lib:
            lib.hvts_count_start()
        for f, a, k, crank in calls:
            r = f(*a, **k)
            if crank:
                commands += len(r.commands)
        if counted and lib:
            lib.hvts_count_stop()
    print(f'REPLAYED {len(calls)} calls {commands} commands')


def count(tree: Path, calls_file: Path, control: Path, work: Path) -> tuple[int, str]:
    """(instructions, the replay's line) of tree's ECU replaying calls_file under callgrind."""
    out = work / f'cg.{abs(hash(str(tree)))}'
    env = dict(os.environ, PYTHONHASHSEED='0', PYTHONPATH=str(tree))
    cmd = ['valgrind', '--tool=callgrind', '--instr-atstart=no', '--trace-children=yes',
           f'--callgrind-out-file={out}.%p', sys.executable, str(Path(__file__).resolve()), '--replay',
           str(calls_file), '--control', str(control)]
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    line = next((x for x in p.stdout.splitlines() if x.startswith('REPLAYED')), None)
    dumps = [f for f in glob.glob(f'{out}.*') if f.endswith('.1')]  # (part 1: the client request's dump)
    if p.returncode or line is None or not dumps:
        raise SystemExit(f'{tree}: the replay under valgrind failed (exit {p.returncode}):\n{p.stderr[-2000:]}')
    m = re.search(r'^summary: (\d+)', Path(dumps[0]).read_text(errors='replace'), re.M)
    return int(m.group(1)), line


def woken(tree: Path, calls_file: Path, wake_ms: float) -> str:
    """The line of tree's ECU replaying calls_file timed, sleeping wake_ms after each crank state."""
    env = dict(os.environ, PYTHONHASHSEED='0', PYTHONPATH=str(tree))
    p = subprocess.run([sys.executable, str(Path(__file__).resolve()), '--replay', str(calls_file), '--wake',
                        str(wake_ms)], cwd=tree, env=env, capture_output=True, text=True)
    line = next((x for x in p.stdout.splitlines() if x.startswith('WOKEN')), None)
    if p.returncode or line is None:
        raise SystemExit(f'{tree}: the replay failed (exit {p.returncode}):\n{p.stderr[-2000:]}')
    return line.removeprefix('WOKEN ')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rpm', type=float, default=7000.0, help='engine speed [rpm] (default: 7000)')
    ap.add_argument('--gas-load', default='wiebe', choices=('none', 'wiebe', 'motored'),
                    help='the cylinders\' gas loads (default: wiebe)')
    ap.add_argument('--cycles', type=int, default=40, help='engine cycles captured (default: 40)')
    ap.add_argument('--tree', action='append', default=[], type=Path,
                    help='another checkout to count with the same calls (repeatable)')
    ap.add_argument('--wake', type=float, help='replay timed in thread CPU, sleeping this long after each '
                    'crank state [ms] (no valgrind; 0: hot)')
    ap.add_argument('--repeats', type=int, default=3, help='with --wake: rounds of the trees by turns (default: 3)')
    ap.add_argument('--replay', help=argparse.SUPPRESS)
    ap.add_argument('--control', help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.replay:
        replay(a.replay, a.control, None if a.wake is None else a.wake * 1e-3)
        return 0
    with tempfile.TemporaryDirectory(prefix='hvts_ecu_replay_') as tmp:
        work = Path(tmp)
        control = work / 'libhvts_count.so'
        (work / 'count.c').write_text(CONTROL_C)
        subprocess.run(['gcc', '-O1', '-shared', '-fPIC', '-o', str(control), str(work / 'count.c')], check=True)
        calls_file = work / 'calls.pkl'
        n = capture(a.rpm, a.gas_load, a.cycles, calls_file)
        print(f'{n} ECU calls captured: {a.cycles} cycles at {a.rpm:.0f} rpm, gas load {a.gas_load}, 16 valves, '
              'one rail')
        if a.wake is not None:
            for r in range(a.repeats):
                for tree in [ROOT] + [t.resolve() for t in a.tree]:
                    print(f'round {r + 1} {tree}: {woken(tree, calls_file, a.wake)} CPU s per sim s', flush=True)
            return 0
        for tree in [ROOT] + [t.resolve() for t in a.tree]:
            ir, line = count(tree, calls_file, control, work)
            print(f'{tree}: {ir / 1e6:.1f} M instructions ({line.removeprefix("REPLAYED ")})', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
