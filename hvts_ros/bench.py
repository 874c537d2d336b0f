"""`hvts bench`: the simulated engine bench, recorded, analysed, judged, ended by a per-valve table.

Runs the node suite (in one process by default, or --processes), shows progress
once a second, records every hvts topic into --out/bag (rosbag2, MCAP) with
recorder_node, and at the end analyses the bag exactly as `hvts analyze` does
(events.csv, summary.json, plots in --out). The crank stops by itself after
--cycles engine cycles (stop_after_cycles), so every figure covers exactly those
cycles. With --no-record the table and summary come from the events the harness
observes (no bag, no plots, no sample-based columns): events.csv is written as they
arrive, in arrival order, and the summary's event figures (exact worsts) are aggregated
on the way (analysis.EventStream), so that the bench runs in memory that does not grow
with the run's length (the observer keeps the newest 1000 events, the actuation tally
its bounded runs of cycles).

Verdict: the run ends with one line `verdict: PASS` or `verdict: FAIL: <reasons>`
against these thresholds (see verdict()): missed command deadlines <= --max-missed;
crank overruns <= --max-overruns; worst timing error from cycle 2 on <=
--max-timing-error [deg CA]; every valve actuating exactly once in each complete
engine cycle (cycles 1 .. N-2 of N: the first cannot be commanded within the ECU's
lead time, the last is cut by the stop; at least one complete cycle, so --cycles >= 3:
nothing measured is no PASS); in realtime mode, a real-time factor >=
--min-rtf x --real-time-factor; and a recorder that lived to the end (a bag that is
cut or cannot be read leaves the actuations and the timing error to every event the
bench's observer heard, analysis.ActuationTally, and the run FAILs for the lost data,
with true numbers: summary.json `actuations_counted_from`). FAIL is
logged at ERROR on stderr, written to summary.json (`verdict`, `verdict_reasons`,
`thresholds`) and ends the command with exit code 1.

CPU: the cores each process used over the run (CPU seconds of all its threads per wall
second, from /proc), the bench's own (the observer, or every node in process) included,
in summary.json `cpu_cores` (the total in the printed figures).

Output: by default progress once a second, the per-valve table, the figures and the verdict
line; --quiet the verdict line only; --json the summary (as summary.json) as one JSON line
and nothing else on stdout (printed before the table too when summary.json could not be written). Errors and a FAIL are said at ERROR on stderr in every case.
The nodes' logs go to --out/logs (rcl's log file of the bench process for in-process nodes,
<node>.<n>.log for each node process, beside its generated parameter YAML), not to the
terminal (--verbose: to both); the figures say how many WARN/ERROR lines they hold.

The output folder is held by one bench at a time (an flock on the folder --out itself, taken
first, before the arguments are checked, when the folder is there, else once it is made; its pid in
--out/.hvts_bench.lock): a second bench is refused with exit code 2, naming the holder's pid, before
it touches anything. Every argument is checked before anything in --out is touched
(cli.cmd_bench, EngineGraph.check_arguments): a refused one leaves the previous result. The previous
run's outputs (bag, events.csv, summary.json, plots, logs) are removed before a run, except
a bag that some process still has open (it is recording there: refused, exit 2). The
ROS domain is --domain-id, else ROS_DOMAIN_ID, else one derived from the pid; the engine
runs under --namespace (default /: /crank_state, /cyl1_intake1/state, ...; /engine_a:
/engine_a/crank_state, ...), so that benches in different namespaces share a domain; a
domain held by another bench of this host (_lock_domain), or on which another engine
publishes this namespace's crank_state, is refused (exit 2); one that appears during the run
leaves the run going (a node that dies meanwhile is reported as such) and FAILs its verdict.

Signals: a SIGINT while the numba kernels are compiled for the first time (jit.compile_first,
said on stdout) ends the bench at once with exit code 130 (the compile runs in a child process).
SIGINT and SIGTERM stop the run between two steps (never inside a callback):
the graph is stopped as at the end of a run (the clock first, the recorder last),
the bag is closed and complete (metadata.yaml written), and the command ends with
exit code 128 + signal number (130 for SIGINT, 143 for SIGTERM) and one line saying
where the run stopped, without a traceback and without analysing the partial run
(`hvts analyze BAG` does that). Node processes (--processes) die with the bench
even when it is killed by SIGKILL (they get SIGTERM from the kernel and close
cleanly; the recorder closes its bag).
"""
from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import shutil
import socket
import struct
import sys
import time
from pathlib import Path

from .analysis import (OUTPUT_FILES, ActuationTally, EventStream, Recording, analyze_bag, event_rows, json_safe,
                       msg_fields, plot, summarize, write_csv)
from .engine import rad_s_to_rpm

LOCK_NAME = '.hvts_bench.lock'
LOG_DIR = 'logs'  # under --out: the nodes' logs (rcl's log file of the bench process, one file per node process)
# what a run writes into --out besides the bag (removed before the next run)
# (analysis.OUTPUT_FILES: events.csv, summary.json, the plots)


class BenchError(Exception):
    """A bench that cannot start (exit code 2, one line)."""


# [s] of sim time a plant's status may lag the clock, at the end of a run and (in real time) at
# any moment of it, as the bench's observer hears both: its status period in real time (0.05 s)
# and a tick, with a margin. A plant further behind had not kept up.
PLANT_LAG_LIMIT = 0.25


def verdict(summary: dict, rows: list[dict], limits: dict) -> tuple[bool, list[str]]:
    """(passed, reasons) of a finished run against `limits` (keys max_missed, max_overruns,
    max_timing_error_deg, min_rtf, real_time_factor). summary needs mode, cycles, valve_ids,
    missed_deadlines, crank_overruns, worst_timing_error_deg, real_time_factor and
    recorder_lost; rows are events.csv's rows (one per actuation)."""
    reasons = []
    if summary['missed_deadlines'] > limits['max_missed']:
        reasons.append(f'{summary["missed_deadlines"]} missed command deadlines (--max-missed '
                       f'{limits["max_missed"]})')
    over = summary.get('crank_overruns')
    if over is None and summary['mode'] == 'realtime':
        reasons.append('crank overruns unknown (no crank diagnostics received)')
    elif over is not None and over > limits['max_overruns']:
        reasons.append(f'{over} crank overruns (--max-overruns {limits["max_overruns"]})')
    w = summary.get('worst_timing_error_deg')
    if summary['cycles'] > 2:
        if w is None:
            reasons.append('no actuation from cycle 2 on to measure the timing error')
        elif w > limits['max_timing_error_deg']:
            reasons.append(f'worst timing error {w:.3f} deg CA from cycle 2 on (--max-timing-error '
                           f'{limits["max_timing_error_deg"]:g})')
    got, want = summary['actuations'], summary['actuations_expected']
    if not want:  # nothing measured is no PASS
        reasons.append(f'no actuation checked: {summary["cycles"]} cycles leave no complete cycle '
                       '(cycles 1 .. cycles-2) to count actuations in (--cycles 3 at least)')
    elif got != want or summary['actuation_faults']:
        faults = summary['actuation_faults']
        reasons.append(f'{got} of {want} actuations in cycles 1..{summary["cycles"] - 2} (one per valve and '
                       f'cycle): {", ".join(faults[:4])}{" ..." if len(faults) > 4 else ""}')
    if summary['mode'] == 'realtime':
        rtf, floor = summary.get('real_time_factor'), limits['min_rtf'] * limits['real_time_factor']
        if rtf is None or rtf < floor:
            reasons.append(f'real-time factor {"n/a" if rtf is None else f"{rtf:.3f}"} below {floor:.3f} '
                           f'(--min-rtf {limits["min_rtf"]:g} x --real-time-factor {limits["real_time_factor"]:g})')
    lag = summary.get('plant_lag_s')
    if lag is not None and lag > PLANT_LAG_LIMIT:
        reasons.append(f'plants behind the clock at the end by up to {lag:.3f} s of sim time '
                       f'({", ".join(summary.get("plants_behind", [])[:4])}; limit {PLANT_LAG_LIMIT} s): '
                       'they did not integrate in real time')
    worst = summary.get('plant_lag_max_s')
    if summary['mode'] == 'realtime' and worst is not None and worst > PLANT_LAG_LIMIT:
        reasons.append(f'plants fell behind the clock during the run by up to {worst:.3f} s of sim time '
                       f'({", ".join(summary.get("plants_fell_behind", [])[:4])}; limit {PLANT_LAG_LIMIT} s): '
                       'they did not integrate in real time')
    beyond = (summary.get('ecu_faults_raised') or {}).get('speed_beyond_map')
    if beyond:
        reasons.append(f'the ECU raised speed_beyond_map {beyond} time(s): the engine ran faster than its timing '
                       'map can meet the timing at (full lift does not fit between OPEN and CLOSE there; the '
                       "ECU's diagnostics name the speed and the limit)")
    if summary.get('stray_crank_publishers'):
        reasons.append(f'{summary["stray_crank_publishers"]} crank_state publisher(s) of another engine or a stray '
                       'participant appeared on the ROS domain during the run (its messages may have reached the '
                       'plants)')
    if summary.get('output_error') is not None:
        reasons.append(f'the outputs could not all be written: {summary["output_error"]}')
    if summary.get('recorder_failure') is not None:
        reasons.append(f'the recorder stopped: {summary["recorder_failure"]} (actuations and timing counted '
                       'from the events the bench observed)')
    elif summary.get('recorder_lost') is not None:
        reasons.append(f'recorder_node exited with {summary["recorder_lost"]} during the run (the bag is cut; '
                       'actuations and timing counted from the events the bench observed)')
    if summary.get('killed_at_stop'):
        reasons.append(f'{", ".join(summary["killed_at_stop"])} did not stop within 10 s of SIGINT and was '
                       'killed (what it had not flushed, its last samples and status, is lost)')
    return not reasons, reasons


def count_actuations(rows: list[dict], valve_ids, cycles: int) -> tuple[int, int, list[str]]:
    """(actuations, expected, faults) over the complete cycles 1 .. cycles-2: one per valve and cycle."""
    tally = ActuationTally()
    for r in rows:
        tally.add(r['valve_id'], r['cycle'])
    return tally.count(valve_ids, cycles)


def _ecu_faults_raised(g) -> dict:
    """{fault kind: times raised} of the project's ECU over the run: its core in process, else
    its newest diagnostics (hvts/ecu values faults_raised/<kind>); {} for an ECU of the user's."""
    core = getattr(getattr(g, 'ecu', None), 'core', None)
    if core is not None and hasattr(core, 'fault_counts'):
        return dict(core.fault_counts)
    d = g.diagnostic('hvts/ecu')
    return {k.split('/', 1)[1]: int(v) for k, v in (d[2] if d else {}).items() if k.startswith('faults_raised/')}


def _ecu_commands_revised(g) -> dict:
    """{valve: commands revised} of the project's ECU over the run (SolenoidCommand supersedes,
    valves with none left out): its core in process, else its newest diagnostics (hvts/ecu values
    commands_revised/<valve>); {} for an ECU of the user's."""
    core = getattr(getattr(g, 'ecu', None), 'core', None)
    if core is not None and hasattr(core, 'valves'):
        return {vid: v.revised for vid, v in core.valves.items() if v.revised}
    d = g.diagnostic('hvts/ecu')
    return {k.split('/', 1)[1]: int(v) for k, v in (d[2] if d else {}).items() if k.startswith('commands_revised/')}


OBSERVED_EVENTS = 1000  # [1] newest events the observer keeps (the table has them all: the bag or events.csv)


def _write_failure(exc: OSError, where, out: Path) -> str:
    """One line for an output `where` that could not be written: a full disk says so, and where."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"the disk is full: cannot write '{where}' ({exc.strerror}); under --out '{out}'"
    return f"cannot write '{where}' ({exc.strerror or exc}); under --out '{out}'"


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process, all its threads [s] (Linux /proc), None if gone."""
    try:
        rest = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(rest[11]) + int(rest[12])) / os.sysconf('SC_CLK_TCK')


def _processes(g) -> dict[str, int]:
    """label -> pid of this bench and of every node process it started."""
    procs = {'bench' + (' (observer)' if g.processes else ' (every node)'): os.getpid()}
    for p in g.procs:
        if not p.hvts_ended:
            label = p.hvts_exe + (f' {p.hvts_ns}' if p.hvts_ns else
                                  f' {",".join(p.hvts_valves)}' if p.hvts_exe == 'plant_container' else '')
            procs[label] = p.pid
    return procs


class _FolderLock:
    """An flock held on a folder's own file descriptor (released by close(), or by the kernel when
    the process ends)."""

    def __init__(self, fd: int):
        self.fd = fd

    def close(self):
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def lock_out(out: Path) -> _FolderLock:
    """Hold the folder --out for this bench: an flock on the folder itself, not on a file in it (a
    lock file that a clean-up removes while the bench runs let a second bench lock a new one and
    run beside the first). Its pid goes into LOCK_NAME, for people; the refusal of a second bench
    names the holder from /proc, which is right even before the holder has written the file.
    BenchError if another process holds it."""
    fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise BenchError(f"--out '{out}' is in use by another hvts bench (pid {_folder_holder(out)}): allowed a "
                         'folder no other bench writes into') from None
    try:
        (out / LOCK_NAME).write_text(f'{os.getpid()}\n')
    except OSError:  # (a folder this user cannot write into fails the run's first output instead)
        pass
    return _FolderLock(fd)


def _folder_holder(out: Path) -> str:
    """The pid of the other process that has the folder `out` itself open ('?' if none is found)."""
    root = str(out.resolve())
    return next((str(pid) for pid, target in _open_files() if target == root), '?')


def _lock_domain(domain_id: int, namespace: str):
    """Hold the engine of (domain, namespace) in this host's network namespace: two benches that
    share one never share it, whether or not DDS discovery has found the other yet (the graph's
    own check, over DDS, finds an engine of another host, of another network namespace joined
    to this one, or of a harness). The lock is a listening Unix socket in the abstract namespace
    (Linux), which belongs to the network namespace, not to a folder: benches with different
    TMPDIR, working folders or users see the same lock, and the kernel releases it when its
    process ends. Benches in separate network namespaces have separate DDS domains, and each
    holds its own."""
    token = namespace.strip('/').replace('/', '.') or 'root'
    name = f'\0hvts-bench-domain-{domain_id}-{token}'
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind(name)
    except OSError as exc:
        sock.close()
        if exc.errno != errno.EADDRINUSE:
            raise BenchError(f'the lock of ROS domain {domain_id} cannot be taken ({exc.strerror}): '
                             'hvts bench needs Unix domain sockets') from None
        raise BenchError(f'ROS domain {domain_id} already runs an engine in namespace {namespace} (hvts bench '
                         f'pid {_socket_holder(name)} on this host): choose another --namespace, --domain-id '
                         'or ROS_DOMAIN_ID') from None
    sock.listen(64)
    return sock


def _socket_holder(name: str) -> str:
    """The pid of the process listening on the abstract Unix socket `name` ('?' if unknown)."""
    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        c.setblocking(False)
        c.connect(name)
        pid, _uid, _gid = struct.unpack('3i', c.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                           struct.calcsize('3i')))
        return str(pid)
    except OSError:  # gone meanwhile, or its backlog full
        return '?'
    finally:
        c.close()


def _open_files():
    """(pid, path) of each file that another process has open (Linux /proc; what cannot be read
    is left out)."""
    for d in Path('/proc').iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            fds = list((d / 'fd').iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                yield int(d.name), os.readlink(fd)
            except OSError:
                continue


def _open_by(path: Path) -> list[int]:
    """Pids of other processes that have a file under `path` open."""
    root = str(path.resolve()) + '/'
    return list(dict.fromkeys(pid for pid, target in _open_files() if target.startswith(root)))


def _clear_outputs(out: Path, bag: Path, say=print):
    old_bag = out / 'bag'
    if old_bag.exists():
        pids = _open_by(old_bag)
        if pids:
            raise BenchError(f"bag '{old_bag}' is being written by process(es) {pids}: allowed an --out "
                             'whose bag no process is recording')
        say(f'[bench] removing the previous bag {old_bag}')
        shutil.rmtree(old_bag)
    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(out / LOG_DIR, ignore_errors=True)


def check_speed(rpm: float, params_file=None) -> None:
    """ParameterError naming --rpm if the engine cannot meet its timing at rpm: a valve type that
    the timing map opens fully there does not reach its stroke before its CLOSE acts
    (sweep.full_lift_speed_limit), with the valve parameters and the ECU's timing map of
    params_file (its plant_node and ecu_node sections) or the defaults."""
    from .ecu import DEFAULT_MAP, validate_timing_map
    from .model.params import ParameterError, ValveParams
    from .params_file import load_ros_params_yaml, valve_params_from_yaml
    from .sweep import full_lift_speed_limit
    params, tmap = ValveParams(), dict(DEFAULT_MAP)
    if params_file:
        params = valve_params_from_yaml(params_file)
        tmap.update({k: v for k, v in load_ros_params_yaml(params_file, 'ecu_node').items() if k in DEFAULT_MAP})
        tmap = validate_timing_map(tmap)
    limit = full_lift_speed_limit(params, tmap, rpm)
    if limit is not None:
        top, kind, peak = limit
        raise ParameterError('--rpm', rpm, f'[100, {top:g}] rpm with this timing map and valve',
                             f'at {rpm:g} rpm the {kind} valve reaches {peak * 1e3:.3f} of its {params.valve_stroke * 1e3:g} '
                             'mm stroke before its CLOSE acts, and its closing timing cannot be met; a later '
                             'closing angle or a partial lift in the timing map (--params) lets it')


def _log_warnings(folder: Path) -> int:
    """WARN, ERROR and FATAL lines in the node logs under folder (rcl's console format)."""
    n = 0
    for f in sorted(folder.glob('*.log')) if folder.is_dir() else []:
        try:
            text = f.read_text(errors='replace')
        except OSError:
            continue
        n += sum(1 for line in text.splitlines() if line.startswith(('[WARN]', '[ERROR]', '[FATAL]')))
    return n


def _printer(args):
    """print() for the progress and the table: nothing with --quiet or --json."""
    if getattr(args, 'quiet', False) or getattr(args, 'json', False):
        return lambda *a, **k: None
    return lambda *a, **k: print(*a, **k, flush=True)


def run_bench(args, out_lock: _FolderLock | None = None) -> int:
    """The bench of args (cli.cmd_bench checked them); out_lock: --out, held already."""
    from .dds import default_domain_id
    from .harness import DomainBusy, EngineGraph, Interrupted
    from .schema import engine_namespace
    out = Path(args.out)
    locks = [] if out_lock is None else [out_lock]
    try:
        if out_lock is None:
            try:
                out.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise BenchError(f"parameter '--out' = '{out}' is invalid: allowed a folder that can be created "
                                 f'({exc.strerror})') from None
            locks.append(lock_out(out))
        if args.domain_id is None:  # resolved here, so that the domain is held before any node starts
            args.domain_id = default_domain_id()
        locks.append(_lock_domain(args.domain_id, engine_namespace(args.namespace)))
        bag = None if args.no_record else out / 'bag'
    except BenchError as exc:
        for lock in locks:
            lock.close()
        print(f'hvts: error: {exc}', file=sys.stderr)
        return 2
    try:
        from .jit import compile_first
        try:  # (in LLVM no signal handler runs: a child compiles while this process waits for it)
            # (on stderr with --quiet and --json: stdout holds the verdict or the JSON only)
            quiet = getattr(args, 'quiet', False) or getattr(args, 'json', False)
            compile_first(say=lambda line: print(line.replace('[hvts]', '[bench]', 1), flush=True,
                                                 file=sys.stderr if quiet else sys.stdout))
        except KeyboardInterrupt:
            print('[bench] stopped by SIGINT while compiling the numba kernels: nothing ran (the next run '
                  'compiles again)', file=sys.stderr, flush=True)
            return 130
        check_speed(args.rpm, args.params)  # (ParameterError: nothing in --out touched yet)
        try:
            _clear_outputs(out, bag, say=_printer(args))
        except BenchError as exc:
            print(f'hvts: error: {exc}', file=sys.stderr)
            return 2
        return _run(args, out, bag, EngineGraph, Interrupted, DomainBusy)
    finally:
        for lock in locks:
            lock.close()


def _run(args, out, bag, EngineGraph, Interrupted, DomainBusy) -> int:
    from .live import live_view
    t0 = time.monotonic()
    show = _printer(args)

    def progress(g):
        c = g.obs.crank
        rpm = rad_s_to_rpm(c.speed) if c else 0.0
        show(f'[bench] sim {g.sim_time():7.3f} s  cycle {g.cycles():4d}/{args.cycles or "-"}  '
             f'{rpm:6.0f} rpm  events {g.obs.n_events:5d}  wall {time.monotonic() - t0:6.1f} s')

    g = None
    # without a bag, events.csv is written as the events arrive and the event figures are
    # aggregated on the way (analysis.EventStream): the observer keeps only the newest OBSERVED_EVENTS
    stream = EventStream(out / 'events.csv') if bag is None else None
    try:
        with EngineGraph(cylinders=args.cylinders, valves_per_cylinder=args.valves_per_cylinder,
                         rpm=args.rpm, mode=args.mode, processes=args.processes,
                         plants_per_process=args.plants_per_process, rail=args.rail, gas_load=args.gas_load,
                         real_time_factor=args.real_time_factor,
                         domain_id=args.domain_id, namespace=args.namespace, params_file=args.params,
                         record=bag,
                         crank_params={'stop_after_cycles': args.cycles},
                         handle_signals=True, exclusive_domain=True,
                         # the table comes from the bag or the stream: keep only the newest events
                         max_events=OBSERVED_EVENTS, event_sink=None if stream is None else stream.add,
                         # the samples are counted by the plants (samples_published) and in the bag:
                         # the observer takes no state batch (320 messages a second at 16 valves)
                         count_samples=False,
                         joint_states=args.live, log_dir=out / LOG_DIR,
                         console_logs=True if getattr(args, 'verbose', False) else False) as g, live_view(g, args):
            hosting = ('one process' if not args.processes else 'one process per node'
                       if g.plants_per_process == 1 else f'{g.plants_per_process} plants per process')
            rails = f'{len(g.rails)} supply rail(s)' if g.rails else 'a supply of its own per valve'
            show(f'[bench] {len(g.ids)} valves, {args.mode}, {args.rpm:.0f} rpm, '
                 + (f'{args.cycles} cycles, ' if args.cycles else 'until Ctrl-C, ')
                 + f'{hosting}, {rails}, ROS domain {g.domain_id}, namespace {g.namespace}; '
                 + (f'recording into {bag}' if bag else 'not recording'))
            # the real-time factor counts from the clock's start: the start gate holds t = 0 until
            # every node is there (seconds, with one process per node), which is not the engine's pace
            from .nodes.common import quiet_garbage_collector
            quiet_garbage_collector()  # the observer's (and in-process nodes') start-up objects, at t = 0
            g.wait_for(lambda: g.sim_time() > 0.0, timeout=600.0, progress=progress)
            if args.mode == 'realtime' and args.processes:  # the engine's processes first
                from .harness import OBSERVER_NICENESS
                from .procs import renice_threads
                try:
                    renice_threads(OBSERVER_NICENESS, relative=True)
                except OSError:  # a sandbox that forbids it: the observer as it is
                    pass
            t_start, s_start = time.monotonic(), g.sim_time()
            cpu0 = {k: _cpu_seconds(pid) for k, pid in _processes(g).items()}
            if not args.cycles:  # --live without --cycles: until SIGINT/SIGTERM (Interrupted, below)
                g.wait_for(lambda: False, timeout=math.inf, progress=progress)
            # to the crank's stop (stop_after_cycles, counted from its start): at a high real-time
            # factor the observer's first crank state past t = 0 may be of a later cycle already, and
            # --cycles more from there would never come
            g.run_to_cycle(args.cycles, timeout=3600.0, progress=progress)
            wall = time.monotonic() - t_start
            cpu1 = {k: _cpu_seconds(pid) for k, pid in _processes(g).items()}
            # cores per process over the run (CPU seconds per wall second)
            cpu = {k: round((cpu1[k] - cpu0[k]) / wall, 3) for k in cpu1
                   if wall > 0 and cpu1[k] is not None and cpu0.get(k) is not None}
            sim = g.sim_time()
            sim_run = sim - s_start
            # how far each plant is behind the clock now (the observer's newest of both); a plant
            # behind would catch up on its queued crank states during the drain below
            at_end = {vid: sim - s.sim_time for vid, s in g.obs.status.items()}
            max_lag = dict(g.obs.max_lag)
            g.spin_for(0.3)
            ecu_raised = _ecu_faults_raised(g)
            revised = _ecu_commands_revised(g)
            crank = getattr(g, 'crank', None)
            if crank is not None:
                overruns = crank.overruns
                pace = crank.run_pace()
            else:
                d = g.diagnostic('hvts/crank_node')
                overruns = int(d[2]['overruns']) if d and 'overruns' in d[2] else None
                pace = ((float(d[2]['run_sim_time']), float(d[2]['run_wall_time']))
                        if d and 'run_wall_time' in d[2] else None)
        g.check_interrupt()  # SIGINT/SIGTERM during the drain or the close: stopped, no analysis
        # the run's final figures: what the observer heard up to the graph's close, which takes in
        # each plant's last, partial batch and its status after it (the status before the close
        # lagged the bag's samples by up to a status period)
        observed = [msg_fields(e) for e in g.obs.events]
        n_events = g.obs.n_events
        status = dict(g.obs.status)
        rail_min = dict(g.obs.rail_min_pressure)
    except Interrupted as exc:
        if not args.cycles and g is not None:  # a live run's end (not judged: what went wrong is in the logs)
            warned = _log_warnings(out / LOG_DIR)
            print(f'[bench] {exc}: live run ended at sim time {g.sim_time():.3f} s, cycle {g.cycles()}, '
                  f'{g.obs.n_events} valve events; graph stopped'
                  + (f', bag {bag} closed (complete; `hvts analyze {bag}` reads it)' if bag and bag.exists() else '')
                  + (f'; {warned} WARN/ERROR lines in the node logs ({out / LOG_DIR})' if warned else ''),
                  file=sys.stderr, flush=True)
            return 0
        where = (f'at sim time {g.sim_time():.3f} s, cycle {g.cycles()} of {args.cycles}' if g is not None
                 else 'before the clock started')
        print(f'[bench] {exc} {where}: graph stopped'
              + (f', bag {bag} closed (complete; `hvts analyze {bag}` reads it)' if bag and bag.exists() else ''),
              file=sys.stderr, flush=True)
        return 128 + exc.signum
    except DomainBusy as exc:
        print(f'hvts: error: {exc}', file=sys.stderr)
        return 2
    except (RuntimeError, TimeoutError) as exc:  # a node process died, the graph stalled
        if getattr(args, 'json', False):
            print(json.dumps({'verdict': 'FAIL', 'verdict_reasons': [str(exc)]}), flush=True)
        _say_fail(args, str(exc))
        return 1
    finally:
        if stream is not None:
            stream.close()  # (what came until a stop is a readable table)
    missed = sum(s.missed_deadlines for s in status.values())
    behind = sorted(((lag, vid) for vid, lag in at_end.items()), reverse=True)
    plant_lag = max(0.0, behind[0][0]) if behind else None
    rejected = sum(s.rejected_commands for s in status.values())
    bag_error = None
    output_error = []  # the first output that could not be written (a full disk): one line

    def write(what, paths):
        """what() writes `paths`; if it fails, none of them is left half written."""
        try:
            what()
        except OSError as exc:
            for p in paths:
                p.unlink(missing_ok=True)
            if not output_error:
                output_error.append(_write_failure(exc, exc.filename or paths[0], out))
                print(f'[bench] ERROR: {output_error[0]}', file=sys.stderr, flush=True)
    if bag is not None:
        try:
            rec, summary, rows = analyze_bag(bag, namespace=g.namespace)
            for line in summary.get('problems') or []:
                print(f'[bench] WARNING: {line}', file=sys.stderr, flush=True)
            # one output at a time, so that one that cannot be written leaves the others
            write(lambda: write_csv(rows, out / 'events.csv'), [out / 'events.csv'])
            write(lambda: summary.update(plots=[str(p) for p in plot(rec, rows, out)]),
                  [out / n for n in OUTPUT_FILES if n.endswith('.png')])
            del rec
        except (ValueError, FileNotFoundError) as exc:  # a recorder that died before its first chunk
            bag_error = str(exc)
            print(f'[bench] ERROR: the bag cannot be analysed: {exc}; the table comes from the newest events '
                  'the bench observed', file=sys.stderr, flush=True)
            bag = None
    if stream is not None:
        rows = []  # (in events.csv, written as they came)
        summary = summarize(Recording(), rows)
        summary.update(stream.summary())
        if stream.failure is not None:
            output_error.append(_write_failure(stream.failure, stream.path, out))
            print(f'[bench] ERROR: {output_error[0]}', file=sys.stderr, flush=True)
    elif bag is None:  # a bag that cannot be analysed: the newest events the observer kept
        rows = event_rows(Recording(events=observed))
        write(lambda: write_csv(rows, out / 'events.csv'), [out / 'events.csv'])
        summary = summarize(Recording(events=observed), rows)
    actuations, expected, faults = count_actuations(rows, g.ids, args.cycles)
    import llvmlite.binding
    counted_from = 'bag'
    if bag is None or g.recorder_lost is not None or g.recorder_failure is not None:
        # no bag, or a cut one: the engine's own events, every one the bench heard (rows hold
        # only the newest of them when a bag was meant to hold the rest)
        if bag is not None:
            summary.update(actuations_in_bag=actuations,
                           worst_timing_error_in_bag_deg=summary.get('worst_timing_error_deg'))
        actuations, expected, faults = g.obs.tally.count(g.ids, args.cycles)
        summary['worst_timing_error_deg'] = g.obs.tally.worst_timing_error_deg
        counted_from = 'observer'
    summary.update(
        host_cpu=llvmlite.binding.get_host_cpu_name(),  # the host's CPU: speed figures differ between hosts
        mode=args.mode, rpm=args.rpm, processes=bool(args.processes), cycles=args.cycles,
        plants_per_process=g.plants_per_process, domain_id=g.domain_id, namespace=g.namespace,
        valve_ids=list(g.ids),
        valves=len(g.ids), sim_time_s=sim, wall_time_s=wall,
        # the crank's sim time over its wall time, both from its first tick to its last (the
        # observer's view of both lags by a delivery at each end, unequally: 1.174 at 1.0 asked)
        real_time_factor=(pace[0] / pace[1] if pace and pace[1] > 0 else sim_run / wall if wall > 0 else None),
        real_time_factor_from=('crank' if pace and pace[1] > 0 else 'observer'),
        crank_run_sim_time_s=pace[0] if pace else None, crank_run_wall_time_s=pace[1] if pace else None,
        missed_deadlines=missed,
        crank_overruns=overruns, rejected_commands=rejected, events_observed=n_events,
        actuations=actuations, actuations_expected=expected, actuation_faults=faults,
        actuations_counted_from=counted_from, node_log_warnings=_log_warnings(out / LOG_DIR),
        recorder_lost=g.recorder_lost, recorder_failure=g.recorder_failure, bag_error=bag_error,
        killed_at_stop=list(g.killed_at_stop),
        stray_crank_publishers=g.stray_cranks, ecu_faults_raised=ecu_raised,
        # commands the ECU re-timed before they acted (a speed change): per valve, and in all
        # (an ECU of the user's says none: the bag's commands, if recorded)
        commands_revised=revised or summary.get('commands_revised') or {},
        commands_revised_total=sum((revised or summary.get('commands_revised') or {}).values()),
        output_error=output_error[0] if output_error else None,
        cpu_cores=cpu, cpu_cores_total=round(sum(cpu.values()), 3),
        rail=args.rail, rails={r: list(ids) for r, ids in g.rails.items()},
        min_rail_pressure_pa=min(rail_min.values()) if rail_min else None,
        min_rail_pressure_by_rail_pa=rail_min,
        samples_published=sum(s.samples_published for s in status.values()),
        plant_lag_s=plant_lag, plants_behind=[f'{vid} {lag:.3f} s' for lag, vid in behind
                                              if lag > PLANT_LAG_LIMIT],
        plant_lag_max_s=max((lag for lag, _ in max_lag.values()), default=None),
        plants_fell_behind=[f'{vid} {lag:.3f} s at t = {t:.3f} s' for vid, (lag, t)
                            in sorted(max_lag.items(), key=lambda kv: -kv[1][0]) if lag > PLANT_LAG_LIMIT])
    limits = dict(max_missed=args.max_missed, max_overruns=args.max_overruns,
                  max_timing_error_deg=args.max_timing_error, min_rtf=args.min_rtf,
                  real_time_factor=args.real_time_factor)
    passed, reasons = verdict(summary, rows, limits)
    summary.update(verdict='PASS' if passed else 'FAIL', verdict_reasons=reasons, thresholds=limits)
    write(lambda: (out / 'summary.json').write_text(json.dumps(json_safe(summary), indent=2)), [out / 'summary.json'])
    if output_error and summary['output_error'] is None:  # summary.json was the first output that failed
        summary['output_error'] = output_error[0]
        passed, reasons = verdict(summary, rows, limits)
    if getattr(args, 'json', False) or not (out / 'summary.json').exists():
        # (a summary.json that could not be written, a full disk: the summary on stdout instead)
        print(json.dumps(json_safe(summary)), flush=True)
    if not getattr(args, 'json', False):
        _print_table(_printer(args), summary, rows, bag, out, output_error,
                     last={} if stream is None else dict(stream.last))
    if passed:
        if not getattr(args, 'json', False):
            print('verdict: PASS', flush=True)
        return 0
    _say_fail(args, "; ".join(reasons))
    return 1


def _same_terminal() -> bool:
    """Whether stdout and stderr are one terminal (what is printed on both shows twice there)."""
    try:
        return os.isatty(1) and os.isatty(2) and os.path.samestat(os.fstat(1), os.fstat(2))
    except OSError:
        return False


def _say_fail(args, reasons: str) -> None:
    """A FAIL: `verdict: FAIL: <reasons>` on stdout, one line (the first of reasons; not with
    --json: the JSON says it), and at ERROR on stderr with all of reasons (a dead node's log tail),
    which a log or a pipe of stderr alone keeps; where both are one terminal, the verdict once
    and the rest of reasons on stderr."""
    first, _, rest = reasons.partition('\n')
    shown = not getattr(args, 'json', False)
    if shown:
        print(f'verdict: FAIL: {first}', flush=True)
    if not (shown and _same_terminal()):
        print(f'[bench] ERROR: verdict FAIL: {reasons}', file=sys.stderr, flush=True)
    elif rest:
        print(rest, file=sys.stderr, flush=True)


def _print_table(show, summary: dict, rows: list[dict], bag, out: Path, output_error: list,
                 last: dict | None = None) -> None:
    """The per-valve table (each valve's last actuation: of rows, else of last, the rows an event
    stream kept) and the run's figures, through show()."""
    last = dict(last or {})
    for r in rows:
        last[r['valve_id']] = r
    show(f'\n{"valve":16s} {"open cmd":>9s} {"open act":>9s} {"close cmd":>9s} {"close act":>9s} '
         f'{"peak mm":>8s} {"seat m/s":>8s}   (deg CA, last cycle)')
    for vid in sorted(last):
        r = last[vid]
        show(f'{vid:16s} {r["commanded_opening_deg"]:9.2f} {r["actual_opening_deg"]:9.2f} '
             f'{r["commanded_closing_deg"]:9.2f} {r["actual_closing_deg"]:9.2f} '
             f'{r["peak_lift_m"] * 1e3:8.3f} {r["seating_velocity_m_s"]:8.3f}')
    w = summary.get('worst_timing_error_deg')
    overruns = summary.get('crank_overruns')
    rtf = summary.get('real_time_factor')
    show(f'\nreal-time factor {"n/a" if rtf is None else f"{rtf:.3f}"}  missed deadlines '
         f'{summary["missed_deadlines"]}  crank overruns {"n/a" if overruns is None else overruns}  '
         f'CPU {summary["cpu_cores_total"]:.2f} cores (per process: summary.json cpu_cores)')
    if summary.get('commands_revised_total'):
        show(f'commands revised {summary["commands_revised_total"]} (re-timed before they acted: a speed change; '
             'per valve: summary.json commands_revised)')
    show(f'actuations {summary["actuations"]} of {summary["actuations_expected"]} (one per valve in each '
         f'complete cycle 1..{summary["cycles"] - 2}; {summary["events_observed"]} events in all cycles)  '
         f'worst timing error (cycle >= {summary["adapted_from_cycle"]}) {"n/a" if w is None else f"{w:.3f}"} deg')
    if bag is not None:
        show(f'samples recorded {summary["samples_recorded"]} of {summary["samples_expected"]} '
             f'published (from the batches\' sample numbers), {summary["batch_gaps"]} gaps; '
             f'bag {bag}; ' + ('outputs not all written (above)' if output_error else f'tables and plots in {out}'))
    show(f'node logs in {out / LOG_DIR}' + (f' ({summary["node_log_warnings"]} WARN/ERROR lines)'
                                            if summary.get('node_log_warnings') else ''))
