"""`hvts bench` as a user runs it (a subprocess, real nodes): its verdict, its output folder,
its domain, its signals and its children."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hvts_ros.bench import count_actuations, verdict

HVTS = [sys.executable, '-m', 'hvts_ros.cli']


def bench(*argv, timeout=240):
    """hvts bench argv; a bench that does not end within timeout [s] (under pytest-timeout's 300 s,
    so that what it printed is kept) fails the test with the tails of its stdout and stderr."""
    try:
        return subprocess.run([*HVTS, 'bench', *map(str, argv)], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        out, err = (x.decode(errors='replace') if isinstance(x, bytes) else (x or '') for x in (exc.stdout, exc.stderr))
        pytest.fail(f'hvts bench {" ".join(map(str, argv))} did not end within {timeout} s\n'
                    f'stdout: {out[-3000:]}\nstderr: {err[-5000:]}')


def test_lockstep_run_passes_with_its_verdict_in_summary_and_an_old_folder_cleared(domain_id, tmp_path):
    out = tmp_path / 'out'
    (out / 'bag').mkdir(parents=True)  # an earlier recorded run (nobody records there any more)
    (out / 'bag' / 'bag.mcap').write_bytes(b'old')
    (out / 'lift_vs_crank_angle.png').write_bytes(b'old')
    (out / 'rail.png').write_bytes(b'old')
    (out / 'logs').mkdir()
    (out / 'logs' / 'python_1_1.log').write_text('[INFO] [0.0] [x]: an earlier run\n')
    p = bench('--cylinders', 1, '--valves-per-cylinder', 2, '--cycles', 4, '--no-record', '--out', out,
              '--domain-id', domain_id)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    lines = p.stdout.strip().splitlines()
    assert lines[-1] == 'verdict: PASS'
    header = next(line for line in lines if line.startswith('[bench] 2 valves'))
    assert 'lockstep' in header and 'not recording' in header and f'ROS domain {domain_id}' in header
    s = json.loads((out / 'summary.json').read_text())
    assert s['verdict'] == 'PASS' and s['verdict_reasons'] == []
    assert s['actuations'] == s['actuations_expected'] == 2 * 2  # 2 valves, complete cycles 1 and 2
    assert s['thresholds']['max_missed'] == 0 and s['thresholds']['max_timing_error_deg'] == 1.0
    assert list(s['cpu_cores']) == ['bench (every node)'] and s['cpu_cores']['bench (every node)'] >= 0
    import llvmlite.binding
    assert s['host_cpu'] == llvmlite.binding.get_host_cpu_name() != ''  # speed figures name their host
    # --no-record leaves no older bag or plots beside the new tables
    assert not (out / 'bag').exists() and not (out / 'lift_vs_crank_angle.png').exists()
    assert not (out / 'rail.png').exists() and not (out / 'logs' / 'python_1_1.log').exists()
    assert (out / 'events.csv').stat().st_size > 0
    # the default output: progress, the table, the figures, the verdict; no JSON line, no CPU
    # line per process, no node log on the terminal (it is in --out/logs)
    assert not any(line.startswith('{') for line in lines) and 'CPU [cores]' not in p.stdout, p.stdout
    assert any(line.startswith('cyl1_intake1 ') for line in lines), p.stdout  # the table's row
    figures = next(line for line in lines if line.startswith('actuations 4 of 4'))
    assert 'complete cycle 1..2' in figures and 'events in all cycles' in figures, figures
    assert '[INFO]' not in p.stderr and '[INFO]' not in p.stdout, p.stderr
    logs = ''.join(f.read_text() for f in (out / 'logs').glob('*.log'))
    assert 'cyl1_intake1: plant ready' in logs and '[crank_node]: start gate open' in logs, logs


@pytest.mark.parametrize('shown', ['--quiet', '--json'])
def test_quiet_prints_the_verdict_only_and_json_the_summary_only(domain_id, tmp_path, shown):
    """--quiet: stdout is the verdict line; --json: stdout is the summary (summary.json's) as one
    JSON line. Node processes' logs go to --out/logs, not the terminal."""
    out = tmp_path / 'out'
    p = bench('--cylinders', 1, '--valves-per-cylinder', 2, '--cycles', 3, '--no-record', '--processes',
              '--out', out, '--domain-id', domain_id, shown)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    if shown == '--quiet':
        assert p.stdout == 'verdict: PASS\n', p.stdout
    else:
        assert json.loads(p.stdout) == json.loads((out / 'summary.json').read_text()), p.stdout
    assert '[INFO]' not in p.stderr, p.stderr
    assert 'start gate open' in ''.join(f.read_text() for f in (out / 'logs').glob('crank_node.*.log'))


def test_a_bench_without_a_bag_keeps_a_bounded_window_of_events_and_writes_them_all(domain_id, tmp_path,
                                                                                     monkeypatch):
    """--no-record (in process, to see the observer): the observer keeps the newest
    OBSERVED_EVENTS events only (it kept every one: 0.5 MB per engine second with 16 valves,
    without a bound), events.csv gets every event as it arrives, and the summary's figures
    are those of all of them."""
    import csv

    from hvts_ros import bench as bench_mod
    from hvts_ros import cli, harness
    monkeypatch.setattr(bench_mod, 'OBSERVED_EVENTS', 10, raising=False)
    graphs = []

    class Kept(harness.EngineGraph):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            graphs.append(self)
    monkeypatch.setattr(harness, 'EngineGraph', Kept)
    out = tmp_path / 'out'
    rc = cli.main(['bench', '--cylinders', '1', '--valves-per-cylinder', '2', '--cycles', '12', '--no-record',
                   '--out', str(out), '--domain-id', str(domain_id)])
    (g,) = graphs
    with open(out / 'events.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    s = json.loads((out / 'summary.json').read_text())
    assert rc == 0 and s['verdict'] == 'PASS'
    assert len(g.obs.events) == 10 < g.obs.n_events == len(rows) == s['events'] == s['events_observed']
    assert {(r['valve_id'], int(r['cycle'])) for r in rows} >= {(v, c) for v in g.ids for c in range(1, 11)}
    late = [r for r in rows if int(r['cycle']) >= 2]
    worst = max(max(abs(float(r['opening_error_deg'])), abs(float(r['closing_error_deg']))) for r in late)
    assert s['worst_timing_error_deg'] == pytest.approx(worst)
    assert s['worst_seating_velocity_m_s'] == pytest.approx(max(float(r['seating_velocity_m_s']) for r in rows))


def test_a_speed_set_at_run_time_beyond_the_map_fails_the_bench_naming_the_fault(domain_id, tmp_path, monkeypatch,
                                                                                  capfd):
    """engine_speed_rpm set to 8000 on the crank during a 3000 rpm bench (in process, ramp 1e5
    rpm/s): a speed the CLI refuses as --rpm (above the full-lift limit, 7740 rpm) mistimed the
    closing by 8-16 deg silently; the ECU raises speed_beyond_map (ERROR) and the verdict FAILs
    naming it."""
    from hvts_ros import cli, harness

    class SpeedChanged(harness.EngineGraph):
        def run_to_cycle(self, cycle, *args, **kwargs):
            (r,) = self.set_params(self.crank, speed_ramp_rpm_per_s=1e5)
            (r2,) = self.set_params(self.crank, engine_speed_rpm=8000.0)
            assert r.successful and r2.successful
            return super().run_to_cycle(cycle, *args, **kwargs)
    monkeypatch.setattr(harness, 'EngineGraph', SpeedChanged)
    out = tmp_path / 'out'
    rc = cli.main(['bench', '--cylinders', '1', '--valves-per-cylinder', '2', '--cycles', '12', '--no-record',
                   '--out', str(out), '--domain-id', str(domain_id)])
    s = json.loads((out / 'summary.json').read_text())
    assert rc == 1 and s['verdict'] == 'FAIL' and s['ecu_faults_raised'].get('speed_beyond_map') == 1
    assert any('speed_beyond_map' in r for r in s['verdict_reasons']), s['verdict_reasons']
    assert "speed_beyond_map" in capfd.readouterr().out


@pytest.mark.slow
def test_a_run_that_falls_behind_fails_loudly(domain_id, tmp_path):
    """Real time at 100 x: no machine keeps that pace, the crank overruns and the valves miss
    their cycles; the bench must say FAIL, log it at ERROR and exit 1 (it exited 0)."""
    out = tmp_path / 'out'
    p = bench('--cylinders', 1, '--valves-per-cylinder', 2, '--cycles', 20, '--mode', 'realtime',
              '--real-time-factor', 100, '--no-record', '--out', out, '--domain-id', domain_id)
    assert p.returncode == 1, p.stdout[-3000:] + p.stderr[-3000:]
    assert p.stdout.strip().splitlines()[-1].startswith('verdict: FAIL: ')
    assert '[bench] ERROR: verdict FAIL' in p.stderr and 'Traceback' not in p.stderr
    s = json.loads((out / 'summary.json').read_text())
    assert s['verdict'] == 'FAIL' and s['crank_overruns'] > 0
    assert any('crank overruns' in r for r in s['verdict_reasons'])
    # the crank catches up in one step, so the sim time may keep the pace on average: what fell
    # short is then the plants (behind the clock, deadlines), or else the real-time factor
    assert any(k in r for r in s['verdict_reasons'] for k in ('real-time factor', 'behind the clock', 'missed'))


def _naive_count(pairs, valve_ids, cycles):
    """count_actuations as a dict of every (valve, cycle): the reference for the tally."""
    full = range(1, cycles - 1)
    per = {}
    for vid, c in pairs:
        per[(vid, c)] = per.get((vid, c), 0) + 1
    faults = []
    for vid in valve_ids:
        missing = [c for c in full if (vid, c) not in per]
        extra = [c for c in full if per.get((vid, c), 0) > 1]
        if missing:
            faults.append(f'{vid} missing in {len(missing)} cycle(s) (first {missing[0]})')
        if extra:
            faults.append(f'{vid} twice in {len(extra)} cycle(s) (first {extra[0]})')
    return sum(1 for v, c in per if v in valve_ids and c in full), len(valve_ids) * len(full), faults


@pytest.mark.graph
@pytest.mark.slow
def test_a_realtime_run_reports_the_pace_its_crank_kept(domain_id, tmp_path):
    """The real-time factor is the crank's sim time over its wall time, both from its first tick's
    publication to its last: a paced crank publishes no tick before it is due, so at 1.0 asked it
    exceeds 1 only by the lateness of its first tick over the run: under 4 ticks of it, and one
    more for each overrun (a call a tick late publishes two ticks, one of them counted late), on
    any load (it reported 1.174: 0.4 s of sim time over 0.336 s of the observer's wall time, an
    interval of its own)."""
    out = tmp_path / 'out'
    p = bench('--cylinders', 1, '--valves-per-cylinder', 2, '--cycles', 10, '--mode', 'realtime', '--no-record',
              '--min-rtf', 0, '--out', out, '--domain-id', domain_id)
    # (the figure is under test, not the verdict: a loaded host may overrun a tick)
    assert p.returncode in (0, 1) and (out / 'summary.json').exists(), p.stdout[-3000:] + p.stderr[-3000:]
    s = json.loads((out / 'summary.json').read_text())
    # tick 1 (t = 5 ms) to the stop; the first tick's lateness at most
    run, late = 0.4 - 0.005, (4 + s['crank_overruns']) * 0.005
    assert late >= run or s['real_time_factor'] <= run / (run - late), (s['real_time_factor'], s['crank_overruns'])
    assert s['real_time_factor_from'] == 'crank' and s['crank_run_sim_time_s'] == pytest.approx(run)
    assert s['real_time_factor'] == s['crank_run_sim_time_s'] / s['crank_run_wall_time_s']


def test_the_actuation_tally_counts_as_the_rows_do_in_bounded_memory():
    """The observer's tally of every event heard (what the verdict counts when the recorder died
    and the bag is cut): the same actuations, expected count and faults as a full table, for
    events out of order, repeated, missing and of strangers; a long gapless run in one run per
    valve; a valve with more gaps than runs kept is reported, not miscounted silently."""
    import random

    from hvts_ros.analysis import ActuationTally
    rnd = random.Random(7)
    ids = ['cyl1_intake1', 'cyl1_exhaust1']
    for trial in range(200):
        cycles = rnd.randint(1, 40)
        pairs = [(v, c) for v in ids for c in range(cycles) if rnd.random() > 0.1]
        pairs += [(rnd.choice(ids + ['cyl9_intake1']), rnd.randint(0, cycles + 2)) for _ in range(rnd.randint(0, 8))]
        rnd.shuffle(pairs)
        t = ActuationTally()
        for v, c in pairs:
            t.add(v, c)
        assert t.count(ids, cycles) == _naive_count(pairs, ids, cycles), (trial, cycles, sorted(pairs))
    t = ActuationTally()
    for c in range(200000):
        for v in ids:
            t.add(v, c, timing_error=0.25 if c == 5000 else 0.1)
        t.add(ids[0], 1, timing_error=7.0)  # an early cycle's error is not judged (ADAPTED_FROM_CYCLE)
    assert all(len(r.runs) == 1 for r in t.seen.values()) and t.worst_timing_error_deg == 0.25
    assert t.count(ids, 200000)[:2] == (2 * 199998, 2 * 199998)
    gappy = ActuationTally()
    for c in range(0, 4 * ActuationTally.MAX_RUNS, 2):
        gappy.add(ids[0], c)
    n, want, faults = gappy.count(ids[:1], 4 * ActuationTally.MAX_RUNS)
    assert len(gappy.seen[ids[0]].runs) == ActuationTally.MAX_RUNS and n < want
    assert any('more than 256 separate runs' in f for f in faults), faults


def test_verdict_thresholds():
    limits = dict(max_missed=0, max_overruns=0, max_timing_error_deg=1.0, min_rtf=0.99, real_time_factor=1.0)
    ids = ['cyl1_intake1', 'cyl1_exhaust1']
    rows = [dict(valve_id=v, cycle=c) for v in ids for c in range(5)]
    n, want, faults = count_actuations(rows, ids, 5)
    assert (n, want, faults) == (6, 6, [])
    base = dict(mode='realtime', cycles=5, missed_deadlines=0, crank_overruns=0, worst_timing_error_deg=0.2,
                real_time_factor=0.995, recorder_lost=None, actuations=n, actuations_expected=want,
                actuation_faults=faults)
    assert verdict(base, rows, limits) == (True, [])
    assert verdict(dict(base, plant_lag_s=0.05, plants_behind=[]), rows, limits) == (True, [])  # a status period
    for change, word in ((dict(missed_deadlines=1), 'missed'), (dict(crank_overruns=3), 'overruns'),
                         (dict(worst_timing_error_deg=1.5), 'timing error'),
                         (dict(worst_timing_error_deg=None), 'timing error'),
                         (dict(real_time_factor=0.9), 'real-time factor'),
                         (dict(recorder_lost=-9), 'recorder_node'),
                         (dict(killed_at_stop=['plant_container']), 'did not stop within 10 s of SIGINT'),
                         (dict(plant_lag_s=3.4, plants_behind=['cyl1_intake1 3.400 s']), 'behind the clock'),
                         # behind during the run, caught up by the end (the real-time soak: 4.8 s)
                         (dict(plant_lag_max_s=4.8, plants_fell_behind=['cyl1_intake1 4.800 s at t = 545.000 s']),
                          'fell behind the clock during the run'),
                         # the speed set above what the timing map can meet at run time
                         (dict(ecu_faults_raised={'speed_beyond_map': 1}), 'speed_beyond_map')):
        ok, reasons = verdict(dict(base, **change), rows, limits)
        assert not ok and len(reasons) == 1 and word in reasons[0], (change, reasons)
    assert verdict(dict(base, mode='lockstep', real_time_factor=0.3), rows, limits)[0]  # no RTF in lockstep
    assert verdict(dict(base, plant_lag_max_s=0.06, plants_fell_behind=[]), rows, limits) == (True, [])
    # in lockstep a plant left out (killed) and restarted lags the clock by design
    assert verdict(dict(base, mode='lockstep', plant_lag_max_s=2.0, plants_fell_behind=['x']), rows, limits)[0]
    n, want, faults = count_actuations([r for r in rows if (r['valve_id'], r['cycle']) != (ids[0], 1)]
                                      + [dict(valve_id=ids[1], cycle=2)], ids, 5)
    assert (n, want) == (5, 6) and len(faults) == 2  # cyl1_intake1 missing in cycle 1, exhaust twice in 2
    ok, reasons = verdict(dict(base, actuations=n, actuation_faults=faults), rows, limits)
    assert not ok and '5 of 6 actuations' in reasons[0]
    # nothing measured is no PASS: 0 of 0 actuations (--cycles 1 and 2 passed so)
    for cycles in (1, 2):
        n, want, faults = count_actuations(rows, ids, cycles)
        ok, reasons = verdict(dict(base, cycles=cycles, actuations=n, actuations_expected=want,
                                   actuation_faults=faults), rows, limits)
        assert (n, want) == (0, 0) and not ok and 'no actuation checked' in reasons[-1], reasons


PREVIOUS = {'bag/bag.mcap': b'old bag', 'events.csv': b'old events', 'summary.json': b'{}',
            'lift_vs_crank_angle.png': b'old plot'}
REFUSED_BENCH = [(['--processes', '--plants-per-process', 4, '--cycles', 4], "'--plants-per-process'"),  # one rail
                 (['--cylinders', 16, '--cycles', 4], "'--cylinders'"),  # 64 valves on one rail of at most 32
                 (['--cylinders', 16, '--rail', 'engine', '--cycles', 4], "'--rail'"),
                 (['--params', 'no_such_file.yaml', '--cycles', 4], "'--params'"),
                 (['--cycles', 2], "'--cycles'"), (['--cycles', 1], "'--cycles'")]


@pytest.mark.parametrize('argv, flag', REFUSED_BENCH, ids=[' '.join(map(str, a)) for a, _ in REFUSED_BENCH])
def test_a_refused_argument_leaves_the_previous_result_alone(tmp_path, domain_id, argv, flag):
    """Every argument is checked before anything in --out is touched: the earlier bag, tables
    and plots survive a refusal (exit 2, one line naming the flag typed, no traceback)."""
    out = tmp_path / 'out'
    for name, data in PREVIOUS.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_bytes(data)
    p = subprocess.run([*HVTS, 'bench', *map(str, argv), '--out', str(out), '--domain-id', str(domain_id)],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and flag in p.stderr and 'Traceback' not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and 'removing' not in p.stdout, p.stdout + p.stderr
    assert {name: (out / name).read_bytes() for name in PREVIOUS} == PREVIOUS


@pytest.mark.parametrize('command', [['figures'], ['sweep', '--rpm', '3000'], ['simulate', '--duration', '0.01']],
                         ids=['figures', 'sweep', 'simulate'])
def test_an_unwritable_out_is_one_line_naming_the_flag(tmp_path, command):
    blocker = tmp_path / 'a_file'
    blocker.write_text('')
    target = blocker / 'sub' / ('x.csv' if command[0] == 'simulate' else 'folder')
    p = subprocess.run([*HVTS, *command, '--out', str(target)], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert p.returncode == 2 and "'--out'" in p.stderr and 'Traceback' not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_simulate_into_a_folder_that_is_not_there_is_refused_and_makes_none(tmp_path):
    target = tmp_path / 'nonexistent' / 'dir' / 'run.csv'
    p = subprocess.run([*HVTS, 'simulate', '--duration', '0.001', '--out', str(target)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 2 and f"parameter '--out' = '{target}'" in p.stderr and 'Traceback' not in p.stderr, \
        p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and f"no folder '{target.parent}'" in p.stderr, p.stderr
    assert not (tmp_path / 'nonexistent').exists()


def test_a_bad_params_file_is_named_as_the_flag(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('plant_node: [unclosed\n')
    for command in (['simulate'], ['sweep', '--rpm', '3000', '--out', str(tmp_path / 's')]):
        p = subprocess.run([*HVTS, *command, '--params', str(bad)], capture_output=True, text=True, timeout=120,
                           cwd=tmp_path)
        assert p.returncode == 2 and "'--params'" in p.stderr and "parameter 'params_file'" not in p.stderr, p.stderr


def test_bad_options_are_refused_and_every_option_has_help_with_its_default(tmp_path):
    out = tmp_path / 'out'
    p = bench('--valves-per-cylinder', 3, '--cycles', 3, '--out', out)  # it ran 2 per cylinder
    assert p.returncode == 2 and '--valves-per-cylinder' in p.stderr and 'Traceback' not in p.stderr
    p = bench('--max-timing-error', 'nan', '--out', out)
    assert p.returncode == 2 and "'--max-timing-error'" in p.stderr
    p = bench('--namespace', '/engine a', '--cycles', 3, '--out', out)
    assert p.returncode == 2 and "'--namespace'" in p.stderr and 'Traceback' not in p.stderr
    # one rail for the engine cannot span four plant containers: named as the flag, before any node
    p = bench('--processes', '--plants-per-process', 4, '--cycles', 3, '--out', out)
    assert p.returncode == 2 and "'--plants-per-process'" in p.stderr and "'process'" in p.stderr \
        and 'Traceback' not in p.stderr
    assert not out.exists()  # refused before anything was made
    from hvts_ros.cli import build_parser
    ap = build_parser()
    subs = next(a for a in ap._actions if a.__class__.__name__ == '_SubParsersAction')
    for name, sp in subs.choices.items():
        text = ' '.join(sp.format_help().split())
        for a in sp._actions:
            if a.dest == 'help':
                continue
            assert a.help, (name, a.dest)
            # each default said once: by the formatter, or by the help itself (a flag's False is not said)
            said = sp.formatter_class(prog=name)._get_help_string(a)
            assert said.count('default:') <= 1, (name, a.dest, said)
            if a.option_strings and a.default is not None and a.default is not False:
                assert f'(default: {a.default})' in text or 'default' in a.help, (name, a.dest)
            if a.choices:
                assert '{' + ','.join(map(str, a.choices)) + '}' in text, (name, a.dest)
    help_text = ' '.join(subs.choices['bench'].format_help().split())
    for opt in ('--domain-id', '--max-missed', '--max-timing-error', '--min-rtf', '--max-overruns'):
        assert opt in help_text
    assert 'ROS_DOMAIN_ID' in help_text and '(default: 0)' in help_text and '(default: 1.0)' in help_text


def _children(pid):
    """Pids whose parent is pid (from /proc)."""
    kids = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                fields = (d / 'stat').read_text().rsplit(')', 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(d.name))
    return kids


def _alive(pid):
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def _cmdline(pid):
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode()
    except OSError:
        return ''


def _start_long_bench(out, domain_id, *extra):
    p = subprocess.Popen([*HVTS, 'bench', '--cylinders', '1', '--valves-per-cylinder', '2', '--cycles', '100000',
                          '--mode', 'realtime', '--out', str(out), '--domain-id', str(domain_id), *extra],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 120
    for line in p.stdout:  # progress lines once a second, from the clock's start
        if line.startswith('[bench] sim') and float(line.split()[2]) > 0.2:
            return p
        assert time.monotonic() < end, 'the bench did not start its clock'
    raise AssertionError(f'bench ended early: {p.wait()} {p.stderr.read()[-3000:]}')


@pytest.mark.slow
def test_two_benches_started_at_once_on_one_out_one_runs_the_other_is_refused_before_touching_it(domain_id,
                                                                                                   tmp_path):
    """Two real processes started together on one --out (three tries): one runs and PASSes, the
    other is refused with exit code 2 naming the first's pid and prints nothing else: it read,
    compiled, cleared and started nothing."""
    out = tmp_path / 'out'
    out.mkdir()
    for attempt in range(3):
        procs = [subprocess.Popen([*HVTS, 'bench', '--cylinders', '1', '--valves-per-cylinder', '2', '--cycles', '3',
                                   '--out', str(out), '--domain-id', str(domain_id + k)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in (0, 1)]
        done = [(p, *p.communicate(timeout=240)) for p in procs]
        codes = sorted(p.returncode for p, _, _ in done)
        assert codes == [0, 2], [(p.returncode, o[-2000:], e[-2000:]) for p, o, e in done]
        (ran, ran_out, _), = [d for d in done if d[0].returncode == 0]
        (refused, refused_out, refused_err), = [d for d in done if d[0].returncode == 2]
        assert refused_err == (f"hvts: error: --out '{out}' is in use by another hvts bench (pid {ran.pid}): allowed "
                               'a folder no other bench writes into\n'), (attempt, refused_err)
        assert refused_out == '', (attempt, refused_out)
        assert ran_out.strip().splitlines()[-1] == 'verdict: PASS', ran_out[-3000:]
        s = json.loads((out / 'summary.json').read_text())
        assert s['domain_id'] == domain_id + procs.index(ran) and s['actuations'] == s['actuations_expected'] == 2
        from hvts_ros.analysis import read_bag
        assert len(read_bag(out / 'bag').events) == s['events']  # (the events of every ValveEventArray)


def _read_bag_counts(bag):
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        return {c.topic: c.msgcount for c in r.connections}


@pytest.mark.slow
def test_one_bench_per_output_folder_and_per_domain_and_sigterm_closes_the_bag(domain_id, tmp_path):
    # the first bench runs through the whole test: at a fifth of real time it takes a fifth of
    # the CPU from the benches the test starts beside it (and from the other worker's tests)
    first = _start_long_bench(tmp_path / 'a', domain_id, '--real-time-factor', '0.2')
    try:
        # the same folder: refused, and the first bench's bag is left alone (it was deleted), even
        # with the lock file cleaned away meanwhile (the second bench locked a new one and ran)
        (tmp_path / 'a' / '.hvts_bench.lock').unlink()
        p = bench('--cylinders', 1, '--cycles', 3, '--out', tmp_path / 'a', '--domain-id', domain_id + 1, timeout=60)
        assert p.returncode == 2 and 'in use by another hvts bench' in p.stderr, p.stderr
        assert f'pid {first.pid}' in p.stderr
        assert (tmp_path / 'a' / 'bag').is_dir()
        # the same domain: refused
        p = bench('--cylinders', 1, '--cycles', 3, '--out', tmp_path / 'b', '--domain-id', domain_id, timeout=60)
        assert p.returncode == 2 and f'ROS domain {domain_id} already runs an engine' in p.stderr, p.stderr
        # from another TMPDIR as well (the lock was a file in the temp folder)
        (tmp_path / 'tmp2').mkdir()
        p = subprocess.run([*HVTS, 'bench', '--cylinders', '1', '--cycles', '3', '--out', str(tmp_path / 'b2'),
                            '--domain-id', str(domain_id)], env=dict(os.environ, TMPDIR=str(tmp_path / 'tmp2')),
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and f'already runs an engine in namespace / (hvts bench pid {first.pid}' \
            in p.stderr, p.stderr
        # ROS_DOMAIN_ID is honoured as well
        p = subprocess.run([*HVTS, 'bench', '--cylinders', '1', '--cycles', '3', '--out', str(tmp_path / 'c')],
                           env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)), capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 2 and f'ROS domain {domain_id} already runs an engine' in p.stderr, p.stderr
        # the same domain in another engine namespace: runs beside it, and records only its own engine
        p = bench('--cylinders', 1, '--valves-per-cylinder', 2, '--cycles', 3, '--out', tmp_path / 'd',
                  '--domain-id', domain_id, '--namespace', '/engine_b', timeout=240)
        assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
        assert f'ROS domain {domain_id}, namespace /engine_b' in p.stdout
        s = json.loads((tmp_path / 'd' / 'summary.json').read_text())
        assert s['namespace'] == '/engine_b' and s['actuations'] == s['actuations_expected'] == 2
        topics = _read_bag_counts(tmp_path / 'd' / 'bag')
        assert '/engine_b/crank_state' in topics and '/engine_b/cyl1_intake1/state' in topics
        assert all(t.startswith('/engine_b/') or t == '/diagnostics' for t in topics), topics
        assert first.poll() is None  # the first bench runs on
    finally:
        first.send_signal(signal.SIGTERM)
        code = first.wait(timeout=60)
        err = first.stderr.read()
    assert code == 143, err[-3000:]
    assert 'Traceback' not in err and 'stopped by SIGTERM' in err, err[-3000:]
    bag = tmp_path / 'a' / 'bag'
    assert (bag / 'metadata.yaml').exists()
    counts = _read_bag_counts(bag)
    assert counts['/crank_state'] > 10 and counts['/valve_events'] > 0


@pytest.mark.parametrize('sig,processes', [(signal.SIGINT, False), (signal.SIGTERM, True)])
@pytest.mark.slow
def test_a_signalled_bench_stops_its_nodes_and_exits_128_plus_signal_with_a_complete_bag(
        domain_id, tmp_path, sig, processes):
    p = _start_long_bench(tmp_path / 'a', domain_id,
                          *(['--processes', '--plants-per-process', '1', '--rail', 'none'] if processes
                            else ['--no-processes']))
    kids = _children(p.pid)
    assert len(kids) == (5 if processes else 0)
    p.send_signal(sig)
    code = p.wait(timeout=60)
    err = p.stderr.read()
    assert code == 128 + sig and 'Traceback' not in err and f'stopped by {sig.name}' in err, err[-3000:]
    assert not [k for k in kids if _alive(k)]  # every node process stopped before the bench ended
    assert _read_bag_counts(tmp_path / 'a' / 'bag')['/crank_state'] > 10


@pytest.mark.slow
def test_node_processes_die_with_a_sigkilled_bench_and_the_recorder_closes_its_bag(domain_id, tmp_path):
    p = _start_long_bench(tmp_path / 'a', domain_id, '--processes', '--plants-per-process', '1', '--rail', 'none')
    kids = _children(p.pid)
    names = ' '.join(_cmdline(k) for k in kids)
    assert len(kids) == 5 and 'recorder_node' in names and 'crank_node' in names, names
    p.kill()
    p.wait(timeout=30)
    end = time.monotonic() + 30
    while any(_alive(k) for k in kids) and time.monotonic() < end:
        time.sleep(0.2)
    assert not [k for k in kids if _alive(k)], [_cmdline(k) for k in kids if _alive(k)]
    # the recorder got SIGTERM from the kernel and closed the bag: complete and readable
    assert _read_bag_counts(tmp_path / 'a' / 'bag')['/crank_state'] > 10


def _mcap_has_chunk(bag, after: float) -> bool:
    """Whether an .mcap file in folder bag holds a whole Chunk record with messages logged after
    `after` [s of sim time] (the recorder closes a chunk at 1 MiB or once it is a second of wall
    time old: one of the start, before the clock or just after it, comes first): the records
    after the 8-byte magic are opcode, uint64 length, content; a Chunk's content starts with its
    messages' first and last log times [ns] (uint64 each); a record still being written is not
    whole."""
    for f in Path(bag).glob('*.mcap'):
        data = f.read_bytes()
        pos = 8
        while pos + 9 <= len(data):
            op, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], 'little')
            if pos + 9 + length > len(data):
                break
            if op == 0x06 and int.from_bytes(data[pos + 17:pos + 25], 'little') > after * 1e9:  # Chunk
                return True
            pos += 9 + length
    return False


@pytest.mark.slow
def test_a_recorder_killed_alone_does_not_take_the_bench_down(domain_id, tmp_path):
    """The bench runs to its end, says FAIL (the bag is cut), analyses what the cut bag holds,
    recovered without metadata.yaml (it died with a traceback and an unreadable bag), and counts
    the actuations and the timing from the events it observed."""
    out = tmp_path / 'a'
    cycles = 100  # 4 s of sim time: the kill at 0.5 to 1.5 s, then the run goes on
    p = subprocess.Popen([*HVTS, 'bench', '--cylinders', '1', '--valves-per-cylinder', '2', '--cycles', str(cycles),
                          '--processes', '--out', str(out), '--domain-id', str(domain_id)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # the kill once the bag holds a whole chunk of the first 0.5 s of the run (12 cycles: the
        # valves' events in it), whenever a loaded recorder writes it
        end = time.monotonic() + 240  # a guard against a hang, not a performance limit
        while not _mcap_has_chunk(out / 'bag', after=0.5):
            assert p.poll() is None and time.monotonic() < end, 'the bench ended before its bag held a chunk'
            time.sleep(0.05)
        rec = [k for k in _children(p.pid) if 'recorder_node' in _cmdline(k)]
        assert len(rec) == 1
        os.kill(rec[0], signal.SIGKILL)
        stdout = p.stdout.read()
        code = p.wait(timeout=600)
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
    assert code == 1, err[-3000:]
    assert 'Traceback' not in err and 'recorder_node exited with -9' in err, err[-3000:]
    assert stdout.strip().splitlines()[-1].startswith('verdict: FAIL: ') and 'recorder_node exited' in stdout
    s = json.loads((out / 'summary.json').read_text())
    assert s['recorder_lost'] == -9 and s['verdict'] == 'FAIL'
    assert s['cycles'] == cycles  # the engine ran to its end
    assert not (out / 'bag' / 'metadata.yaml').exists()
    (r,) = s['recovered']
    assert r['messages'] > 0 and not r['complete'] and s['events'] > 0
    # the numbers are the engine's (the events the bench heard), not the cut bag's ("69 of 296
    # actuations missing"); the lost data alone FAILs the run
    assert s['actuations_counted_from'] == 'observer' and s['actuations_in_bag'] < s['actuations'], s
    assert s['actuations'] == s['actuations_expected'] == 2 * (cycles - 2) and s['actuation_faults'] == [], s
    assert len(s['verdict_reasons']) == 1 and 'recorder_node exited with -9' in s['verdict_reasons'][0], s
    assert s['worst_timing_error_deg'] < 1.0


@pytest.mark.parametrize('processes', [False, True])
@pytest.mark.slow
def test_a_full_disk_under_out_is_one_line_a_verdict_and_a_readable_bag(domain_id, tmp_path, processes):
    """--out on a 2 MiB tmpfs that the bag fills: the recorder says once that the disk is full and
    where, and stops recording (a chained traceback and no verdict in process; "recorder_node
    exited with 1" without the reason, an empty events.csv and no summary with --processes); the
    bag is cut back to its last whole chunk, which hvts analyze reads, an output that does not fit
    is not left half written, and the verdict FAILs with the engine's true counts."""
    from hvts_ros.analysis import read_bag
    if os.geteuid() != 0:
        pytest.fail('this test mounts a tmpfs: it needs root')
    disk = tmp_path / 'disk'
    disk.mkdir()
    subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=2m', 'tmpfs', str(disk)], check=True)
    try:
        out = disk / 'out'
        p = bench('--cylinders', 1, '--valves-per-cylinder', 2, '--cycles', 60, '--out', out, '--domain-id', domain_id,
                  *(['--processes'] if processes else []), timeout=240)
        assert p.returncode == 1, p.stdout[-2000:] + p.stderr[-3000:]
        assert 'Traceback' not in p.stderr, p.stderr[-3000:]
        full = [line for line in p.stderr.splitlines() if line.startswith('[harness] ERROR: recorder_node: ')]
        assert len(full) == 1 and f'the disk is full: writing {out / "bag"} failed' in full[0], p.stderr[-3000:]
        last = p.stdout.strip().splitlines()[-1]
        assert last.startswith('verdict: FAIL: ') and 'the disk is full' in last, last
        # the summary: in summary.json if that fitted, else on stdout (one JSON line)
        printed = [line for line in p.stdout.splitlines() if line.startswith('{')]
        assert len(printed) == (not (out / 'summary.json').exists()), p.stdout[-3000:]
        s = json.loads(printed[0] if printed else (out / 'summary.json').read_text())
        assert s['verdict'] == 'FAIL' and 'the disk is full' in s['recorder_failure']
        assert s['actuations_counted_from'] == 'observer' and s['actuations'] == s['actuations_expected'] == 2 * 58
        # what was written is whole (a table cut short by the full disk is removed): the space the
        # bag's cut chunk gave back usually takes both tables, not always
        if (out / 'summary.json').exists():
            assert json.loads((out / 'summary.json').read_text())['actuations'] == s['actuations']
        if (out / 'events.csv').exists():
            import csv
            with open(out / 'events.csv') as f:
                assert len(list(csv.DictReader(f))) > 0
        rec = read_bag(out / 'bag')  # what was written, read as hvts analyze reads it
        (r,) = rec.recovered
        assert r['messages'] > 0 and len(rec.events) > 0 and r['cut'].startswith('EndOfFile')
    finally:
        subprocess.run(['umount', str(disk)], check=False)


@pytest.mark.unit
def test_a_compile_says_how_long_it_has_been_at_it():
    """The first compile sat silent about 56 s after its first line: while the child compiles, a
    line every `every` seconds says how long it has been at it."""
    import re
    from hvts_ros.jit import wait_saying
    child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(0.35)'])  # longer than `every`
    lines = []
    assert wait_saying(child, lines.append, every=0.1) == 0
    assert lines and all(re.fullmatch(r'\[hvts\] compiling the numba kernels: \d+ s', line) for line in lines), lines


def test_sigint_during_the_first_compile_is_said_and_stops_the_bench_at_once(domain_id, tmp_path):
    """A cold numba cache: the bench says that it compiles, and a SIGINT then ends it with exit
    code 130 and one line, the compile (in a child process, since in LLVM no signal handler
    runs: the SIGINT took 10 to 13 s and a second one was ignored) killed, nothing started."""
    env = dict(os.environ, HVTS_NUMBA_CACHE=str(tmp_path / 'cache'))
    # SIGINT at its default in the bench, as a terminal starts it: a shell's background job (a CI
    # runner's) inherits it ignored, and Python then installs no handler of its own
    p = subprocess.Popen([*HVTS, 'bench', '--cylinders', '1', '--valves-per-cylinder', '2', '--cycles', '3',
                          '--no-record', '--out', str(tmp_path / 'out'), '--domain-id', str(domain_id)],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        first = p.stdout.readline()
        assert first.startswith('[bench] compiling the numba kernels') and 'Ctrl-C stops it' in first, first
        compiling, end = [], time.monotonic() + 60
        while not compiling and time.monotonic() < end:  # (the child starts just after the line)
            compiling = [k for k in _children(p.pid) if 'warm_up' in _cmdline(k)]
            time.sleep(0.01)
        assert len(compiling) == 1
        p.send_signal(signal.SIGINT)
        code = p.wait(timeout=120)
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
    assert code == 130 and 'Traceback' not in err, err
    assert err.strip().splitlines() == ['[bench] stopped by SIGINT while compiling the numba kernels: nothing ran '
                                        '(the next run compiles again)'], err
    assert not _alive(compiling[0]) and p.stdout.read() == ''  # the compile gone, no node started


@pytest.mark.slow
def test_a_stray_crank_during_the_run_neither_ends_it_nor_hides_a_dead_plant_container(ros_context, domain_id,
                                                                                       tmp_path):
    """A crank_state publisher of a stranger appears on the domain of a running bench (plants in
    a plant_container): the bench says so once and runs on (it ended at once with "ROS domain N
    already runs an engine", exit 2); a plant_container that dies then is reported as the dead
    node it is, verdict FAIL, exit 1. The bench is realtime without hosting flags: crank, ECU,
    recorder and one plant_container for every valve, each its own process (the plants do not
    share a GIL with the rest)."""
    import threading

    import rclpy
    from hvts_msgs.msg import CrankState
    p = _start_long_bench(tmp_path / 'a', domain_id)
    names = [_cmdline(k) for k in _children(p.pid)]
    err = []
    reader = threading.Thread(target=lambda: err.extend(p.stderr), daemon=True)
    reader.start()
    node = rclpy.create_node('stray_crank', context=ros_context)
    try:
        assert sum('plant_container' in n for n in names) == 1 and not any('plant_node' in n for n in names), names
        assert sum('crank_node' in n or 'ecu_node' in n or 'recorder_node' in n for n in names) == 3, names
        node.create_publisher(CrankState, '/crank_state', 10)  # (it never publishes: being there is enough)
        end = time.monotonic() + 60
        while not any('other /crank_state publisher(s) appeared' in line for line in err) and p.poll() is None \
                and time.monotonic() < end:
            time.sleep(0.05)
        assert p.poll() is None, ''.join(err)[-3000:]  # the bench runs on
        (said,) = [line for line in err if 'appeared' in line]
        assert f'ROS domain {domain_id}' in said and 'the run goes on' in said, said
        (container,) = [k for k in _children(p.pid) if 'plant_container' in _cmdline(k)]
        os.kill(container, signal.SIGKILL)
        code = p.wait(timeout=120)
        reader.join(timeout=30)
    finally:
        node.destroy_node()
        if p.poll() is None:
            p.kill()
    text = ''.join(err)
    assert code == 1, text[-3000:]
    assert 'node process plant_container exited with -9' in text and 'already runs an engine' not in text, text[-3000:]
    last = p.stdout.read().strip().splitlines()[-1]
    assert last.startswith('verdict: FAIL: ') and 'plant_container exited with -9' in last, last


@pytest.mark.graph
def test_a_bag_another_process_is_writing_is_never_deleted(tmp_path):
    out = tmp_path / 'out'
    (out / 'bag').mkdir(parents=True)
    with open(out / 'bag' / 'bag.mcap', 'wb') as f:  # as a recorder started by hand would hold it
        f.write(b'\x89MCAP0\r\n')
        f.flush()
        p = bench('--cylinders', 1, '--cycles', 3, '--out', out, timeout=60)
        assert p.returncode == 2 and 'is being written by process' in p.stderr and str(os.getpid()) in p.stderr, \
            p.stderr
        assert (out / 'bag' / 'bag.mcap').exists()


def test_the_domain_lock_is_held_per_network_namespace(tmp_path):
    """A bench's (domain, namespace) lock is refused to a second bench of its network namespace
    and free in another one, which has DDS domains of its own (a namespace this test makes)."""
    import shutil
    import uuid

    from hvts_ros.bench import _lock_domain
    if shutil.which('ip') is None or os.geteuid() != 0:
        pytest.fail('this test makes a network namespace: it needs root and iproute2 (ip)')
    netns = f'hvts_lock_{uuid.uuid4().hex[:8]}'
    subprocess.run(['ip', 'netns', 'add', netns], check=True)
    holder = None
    try:
        code = ('import sys, time; from hvts_ros.bench import _lock_domain; l = _lock_domain(91, "/"); '
                'print("held", flush=True); time.sleep(60)')
        holder = subprocess.Popen(['ip', 'netns', 'exec', netns, sys.executable, '-c', code],
                                  stdout=subprocess.PIPE, text=True)
        assert holder.stdout.readline().strip() == 'held'
        lock = _lock_domain(91, '/')  # this namespace: free
        try:
            same = subprocess.run(['ip', 'netns', 'exec', netns, sys.executable, '-c',
                                   'from hvts_ros.bench import _lock_domain; _lock_domain(91, "/")'],
                                  capture_output=True, text=True, timeout=60)
            assert same.returncode != 0 and 'ROS domain 91 already runs an engine' in same.stderr, same.stderr
        finally:
            lock.close()
    finally:
        if holder is not None:
            holder.kill()
            holder.wait()
        subprocess.run(['ip', 'netns', 'del', netns], check=False)


@pytest.mark.unit
def test_the_domain_lock_does_not_depend_on_tmpdir_or_the_working_folder(tmp_path):
    """Two benches with different TMPDIR and working folders on one domain and namespace: the
    second is refused naming the first's pid (the lock was a file in the temp folder, so both ran
    cranks and the healthy first bench ended mid-run), and the lock is free once its holder ends."""
    import uuid
    ns = f'/lock_test_{uuid.uuid4().hex[:8]}'  # a namespace no bench uses
    take = f'from hvts_ros.bench import _lock_domain; l = _lock_domain(61, "{ns}"); print("held", flush=True); '
    env = {}
    for k in 'ab':
        (tmp_path / k).mkdir()
        env[k] = dict(os.environ, TMPDIR=str(tmp_path / k), PYTHONPATH=str(Path(__file__).parents[1]))
    holder = subprocess.Popen([sys.executable, '-c', take + 'import time; time.sleep(60)'], env=env['a'],
                              cwd=tmp_path / 'a', stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'held'
        second = subprocess.run([sys.executable, '-c', take], env=env['b'], cwd=tmp_path / 'b',
                                capture_output=True, text=True, timeout=60)
        assert second.returncode != 0 and 'held' not in second.stdout, second.stdout + second.stderr
        assert f'ROS domain 61 already runs an engine in namespace {ns} (hvts bench pid {holder.pid}' \
            in second.stderr, second.stderr
    finally:
        holder.kill()
        holder.wait()
    again = subprocess.run([sys.executable, '-c', take], env=env['b'], capture_output=True, text=True, timeout=60)
    assert again.returncode == 0 and again.stdout.strip() == 'held', again.stderr


@pytest.mark.unit
def test_the_observer_keeps_each_plants_largest_lag_behind_the_clock():
    """A plant that falls seconds behind the clock and catches up again before the end (the
    real-time soak: 4.8 s at 545 s, 0.05 s at the end) must show in the summary, not only
    its lag at the end: the observer keeps each plant's largest lag behind the newest crank
    state it heard."""
    from types import SimpleNamespace

    from hvts_msgs.msg import CrankState

    from hvts_ros.harness import EngineGraph, Observed
    from hvts_ros.schema import PlantStatusData
    from hvts_ros.wire import status_message

    def crank(t):
        m = CrankState()
        m.header.stamp.sec, m.header.stamp.nanosec = int(t), int(round((t - int(t)) * 1e9))
        return m
    g = SimpleNamespace(_obs=Observed())  # (what obs gives, once taken)
    for t_crank, t_plant in ((0.10, 0.10), (545.0, 540.2), (546.0, 542.0), (600.0, 599.95)):
        g._obs.crank = crank(t_crank)
        EngineGraph._on_status(g, status_message([PlantStatusData(valve_id='cyl1_intake1', sim_time=t_plant)]))
    lag, when = g._obs.max_lag['cyl1_intake1']
    assert abs(lag - 4.8) < 1e-6 and when == 545.0
    assert g._obs.status['cyl1_intake1'].sim_time == 599.95  # the newest status is the one kept


def test_hvts_version_and_a_whole_description():
    import importlib.metadata
    p = subprocess.run([*HVTS, '--version'], capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout.strip() == f"hvts {importlib.metadata.version('hvts_ros')}", p
    p = subprocess.run([*HVTS, '--help'], capture_output=True, text=True)
    text = ' '.join(p.stdout.split())
    assert p.returncode == 0 and 'analyze (a recorded bag).' in text, text  # the description ends its sentence


@pytest.mark.slow
def test_a_fail_on_a_terminal_says_its_verdict_once(domain_id, tmp_path):
    """stdout and stderr on one terminal: the FAIL's verdict line shows once (it showed on both);
    with stderr apart (a log, a pipe) stderr has it too, at ERROR."""
    import pty
    argv = [*HVTS, 'bench', '--cylinders', '1', '--valves-per-cylinder', '2', '--cycles', '3', '--no-record',
            '--max-timing-error', '0', '--out', str(tmp_path / 'out'), '--domain-id', str(domain_id)]
    main, sub = pty.openpty()
    try:
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=sub, stderr=sub)
        os.close(sub)
        chunks = []
        while True:
            try:
                data = os.read(main, 65536)
            except OSError:  # EIO: the terminal's other side is closed
                break
            if not data:
                break
            chunks.append(data)
        code = p.wait(timeout=240)
    finally:
        os.close(main)
    text = b''.join(chunks).decode(errors='replace')
    assert code == 1, text[-3000:]
    said = [line for line in text.splitlines() if 'verdict' in line and 'FAIL' in line]
    assert len(said) == 1 and said[0].startswith('verdict: FAIL: worst timing error'), text[-3000:]
    p = bench(*argv[4:])  # stdout and stderr apart
    assert p.returncode == 1 and p.stdout.strip().splitlines()[-1].startswith('verdict: FAIL: worst timing error')
    assert '[bench] ERROR: verdict FAIL: worst timing error' in p.stderr, p.stderr


SHIPPED_CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'engine.yaml'


@pytest.mark.parametrize('hosting', [[], ['--processes', '--params', SHIPPED_CONFIG]],
                         ids=['in-process', 'processes-shipped-config'])
@pytest.mark.slow
def test_the_summary_sample_counts_are_the_final_ones_and_agree_with_the_bag(domain_id, tmp_path, hosting):
    """samples_published (the plants' own count, from their status) is the run's final figure, the
    last partial batch of each plant included, and agrees with the samples the bag holds: it was
    read from the last status before the graph's close, up to a status period behind them. The
    node processes run from the shipped config/engine.yaml, and pass (its `/**: use_sim_time:
    true` reached the crank, the one time source, whose clock then waited on itself: 0 /clock
    messages)."""
    out = tmp_path / 'out'
    p = bench('--cylinders', 1, '--valves-per-cylinder', 2, '--cycles', 3, *hosting, '--out', out,
              '--domain-id', domain_id)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert p.stdout.strip().splitlines()[-1] == 'verdict: PASS', p.stdout[-3000:]
    s = json.loads((out / 'summary.json').read_text())
    from rosbags.highlevel import AnyReader
    in_bag = {}
    with AnyReader([out / 'bag']) as r:
        for c, _, raw in r.messages(connections=[c for c in r.connections if c.msgtype == 'hvts_msgs/msg/ValveState']):
            m = r.deserialize(raw, c.msgtype)
            in_bag[m.valve_id] = in_bag.get(m.valve_id, 0) + len(m.time)
    total = sum(in_bag.values())
    assert set(in_bag) == {'cyl1_intake1', 'cyl1_exhaust1'} and total > 0
    assert s['samples_published'] == s['samples_recorded'] == s['samples_expected'] == total, \
        {k: s[k] for k in ('samples_published', 'samples_recorded', 'samples_expected')}
    assert f'samples recorded {total} of {total} published' in p.stdout
