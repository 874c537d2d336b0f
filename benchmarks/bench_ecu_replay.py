"""The ECU's logic counted in instructions: what a shared host's load does not move.

Run: .venv/bin/python benchmarks/bench_ecu_replay.py [--rpm 7000] [--gas-load wiebe] [--cycles 40]
         [--tree OTHER_CHECKOUT ...]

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
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CALLS = ('on_crank', 'take_events_due', 'on_rail', 'hold_event')
CONTROL_C = '''#include <valgrind/callgrind.h>
void hvts_count_start(void) { CALLGRIND_START_INSTRUMENTATION; CALLGRIND_ZERO_STATS; }
void hvts_count_stop(void) { CALLGRIND_DUMP_STATS; CALLGRIND_STOP_INSTRUMENTATION; }
'''


def _plain(x):
    """A call's argument as the replay gets it: a sequence as a list, an event as a namespace
    of its fields (picklable, the fields EcuCore reads by name)."""
    if isinstance(x, (str, int, float, tuple)) or x is None:
        return x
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


def replay(calls_file: str, control: str | None) -> None:
    """Replay calls_file into a fresh EcuCore of the hvts_ros on sys.path (a warm-up replay into
    another first), counted by callgrind between the control library's start and stop."""
    import ctypes
    from hvts_ros.ecu import EcuCore
    d = pickle.loads(Path(calls_file).read_bytes())
    lib = ctypes.CDLL(control) if control else None
    for counted in (False, True):
        ecu = EcuCore(4, 4, epoch=1, gas_load=d['gas_load'])
        ecu.prepare_rails()
        ecu.prepare_speed_limit()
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rpm', type=float, default=7000.0, help='engine speed [rpm] (default: 7000)')
    ap.add_argument('--gas-load', default='wiebe', choices=('none', 'wiebe', 'motored'),
                    help='the cylinders\' gas loads (default: wiebe)')
    ap.add_argument('--cycles', type=int, default=40, help='engine cycles captured (default: 40)')
    ap.add_argument('--tree', action='append', default=[], type=Path,
                    help='another checkout to count with the same calls (repeatable)')
    ap.add_argument('--replay', help=argparse.SUPPRESS)
    ap.add_argument('--control', help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.replay:
        replay(a.replay, a.control)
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
        for tree in [ROOT] + [t.resolve() for t in a.tree]:
            ir, line = count(tree, calls_file, control, work)
            print(f'{tree}: {ir / 1e6:.1f} M instructions ({line.removeprefix("REPLAYED ")})', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
