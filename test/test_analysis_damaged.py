"""`hvts analyze` of damaged bags, written here with rosbags as the recorder writes them (MCAP,
zstd chunks; no ROS graph): a bag with no hvts topic, a chunk overwritten with 0xFF, payloads
that are no CDR of their type, a corrupted metadata.yaml. Each is one line per problem naming the
bag, the topic and what was recovered, exit code 2 when nothing is usable, never a traceback."""
import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
from rosbags.interfaces import Nodetype
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from hvts_ros.analysis import read_bag
from hvts_ros.nodes.recorder_node import register_type

pytestmark = pytest.mark.unit

CS, VS, VE = 'hvts_msgs/msg/CrankState', 'hvts_msgs/msg/ValveState', 'hvts_msgs/msg/ValveEvent'
W = 2 * math.pi * 3000 / 60  # 3000 rpm [rad/s]


def _zero(store, kind, detail):
    if kind == Nodetype.BASE:
        return '' if detail[0] == 'string' else False if detail[0] == 'bool' else 0
    if kind == Nodetype.NAME:
        return _message(store, detail)
    (k, d), n = detail
    if k == Nodetype.BASE and d[0] not in ('string', 'bool'):
        return np.zeros(n if kind == Nodetype.ARRAY else 0, dtype=np.dtype(d[0]))
    return [_zero(store, k, d) for _ in range(n if kind == Nodetype.ARRAY else 0)]


def _message(store, msgtype, **values):
    """A message of msgtype: the values given, zeros for the rest."""
    _, fields = store.fielddefs[msgtype]
    return store.types[msgtype](**{name: values[name] if name in values else _zero(store, *spec)
                                   for name, spec in fields})


def _stamp(store, t):
    return _message(store, 'std_msgs/msg/Header',
                    stamp=_message(store, 'builtin_interfaces/msg/Time', sec=int(t), nanosec=int(round(t % 1 * 1e9))))


def write_bag(path, hvts=True, bad_events=0, cycles=6, chunks_per_cycle=2, stray_valves=()):
    """A 1-valve bag of `cycles` engine cycles at 3000 rpm (crank states every 5 ms, a state batch
    every 5 ms, one valve event per cycle), a chunk closed every half cycle; bad_events payloads
    on /valve_events that are no ValveEvent; stray_valves: a plausible event of each of these valve
    ids too, which have no samples in the bag; hvts=False: only a std_msgs topic."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for t in (CS, VS, VE):
        register_type(store, t)
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.open()
    if not hvts:
        c = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=store)
        for k in range(200):
            w.write(c, k * 1000, store.serialize_cdr(_message(store, 'std_msgs/msg/String', data=f'x{k}'),
                                                     'std_msgs/msg/String'))
        w.close()
        return
    crank = w.add_connection('/crank_state', CS, typestore=store)
    state = w.add_connection('/cyl1_intake1/state', VS, typestore=store)
    events = w.add_connection('/valve_events', VE, typestore=store)
    tick, cycle_t = 0.005, 4 * math.pi / W
    n_ticks = int(round(cycles * cycle_t / tick))
    per_chunk = max(1, n_ticks // max(1, cycles * chunks_per_cycle))
    rng = np.random.default_rng(3)
    for k in range(n_ticks):
        t = k * tick
        ns = int(round(t * 1e9))
        cyc = int(t // cycle_t)
        w.write(crank, ns, store.serialize_cdr(_message(
            store, CS, header=_stamp(store, t), angle=(W * t) % (4 * math.pi), speed=W, speed_setpoint=W,
            cycle=cyc, cycle_start_time=cyc * cycle_t, crank_signal=True), CS))
        ts = t + 1e-4 * np.arange(1, 51)
        w.write(state, ns, store.serialize_cdr(_message(
            store, VS, header=_stamp(store, ts[-1]), valve_id='cyl1_intake1', first_sample=50 * k, sample_period=1e-4,
            time=ts, **{f: rng.random(50) for f in ('lift', 'velocity', 'spool_position', 'p_a', 'p_b',
                                                    'p_supply', 'supply_energy')}), VS))
        if k % int(round(cycle_t / tick)) == 5:
            w.write(events, ns, store.serialize_cdr(_message(
                store, VE, header=_stamp(store, t), valve_id='cyl1_intake1', cycle=cyc, open_command_time=t - 0.01,
                close_command_time=t - 0.004, opening_time=t - 0.009, closing_time=t - 0.002, seating_time=t - 0.001,
                opening_angle=1.0, closing_angle=2.0, target_opening_angle=1.001, target_closing_angle=2.002,
                timing_threshold=5e-4, target_lift=8e-3, peak_lift=8e-3, peak_velocity=2.0, seating_velocity=0.1,
                time_area=1e-5, supply_energy=10.0, min_supply_pressure=14e6), VE))
            for vid in stray_valves:
                w.write(events, ns + 2, store.serialize_cdr(_message(
                    store, VE, header=_stamp(store, t), valve_id=vid, cycle=cyc, peak_lift=0.5, target_lift=8e-3,
                    opening_time=t - 0.009, closing_time=t - 0.002, seating_time=t - 0.001), VE))
        if k < bad_events:
            w.write(events, ns + 1, b'\x00\x01\x00\x00' + b'\xff' * 7)  # a CDR header, then no ValveEvent
        if k % per_chunk == per_chunk - 1:
            w.storage.close_chunk()
    for k in range(bad_events if not n_ticks else 0):
        w.write(events, k, b'\x00\x01\x00\x00' + b'\xff' * 7)
    w.close()


def analyze_cli(bag, out):
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'analyze', str(bag), '--out', str(out), '--no-plots',
                        '--json'], capture_output=True, text=True, timeout=120)
    assert 'Traceback' not in p.stderr, p.stderr
    warnings = [line for line in p.stderr.splitlines() if line.startswith('hvts: warning: ')]
    return p, warnings


@pytest.fixture(scope='module')
def good_bag(tmp_path_factory):
    bag = tmp_path_factory.mktemp('bags') / 'good'
    write_bag(bag)
    rec = read_bag(bag)
    assert not getattr(rec, 'problems', None) and len(rec.events) == 6 and rec.recovered is None
    return bag, rec


def test_a_bag_without_hvts_topics_is_nothing_to_analyse(tmp_path):
    write_bag(tmp_path / 'chat', hvts=False)
    p, _ = analyze_cli(tmp_path / 'chat', tmp_path / 'out')
    assert p.returncode == 2, p.stdout + p.stderr
    (line,) = p.stderr.strip().splitlines()
    assert line.startswith('hvts: error: ') and str(tmp_path / 'chat') in line and 'no hvts topic' in line, line
    assert '/chatter' in line and not (tmp_path / 'out' / 'summary.json').exists()


def _chunks(bag):
    from mcap.reader import make_reader
    f = next(bag.glob('*.mcap'))
    with open(f, 'rb') as fh:
        return f, sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)


@pytest.mark.parametrize('where', ['start', 'middle'])
def test_a_chunk_of_0xff_is_skipped_and_named_with_the_messages_it_held(good_bag, tmp_path, where):
    """4 KiB of 0xFF over the start of a chunk's compressed data (the zstd frame header: rosbags
    stops, the chunk is skipped record by record) or its middle (zstd and rosbags read on, with
    messages missing): either way a line per topic that lost messages, naming the bag and the
    count, the rest of the bag read up to its end."""
    import re
    bag, whole = good_bag
    damaged = tmp_path / 'ff'
    shutil.copytree(bag, damaged)
    f, chunks = _chunks(damaged)
    assert len(chunks) >= 6
    c = chunks[len(chunks) // 2]
    assert c.chunk_length > 4096 + 200
    at = c.chunk_start_offset + (64 if where == 'start' else c.chunk_length // 2 - 2048)
    data = bytearray(f.read_bytes())
    data[at:at + 4096] = b'\xff' * 4096
    f.write_bytes(bytes(data))
    p, warnings = analyze_cli(damaged, tmp_path / 'out')
    assert p.returncode == 0, p.stderr
    assert warnings and all(str(damaged) in w for w in warnings), warnings
    rec = read_bag(damaged)
    for topic, n_whole, n_read in (('/crank_state', len(whole.crank['t']), len(rec.crank['t'])),
                                   ('/cyl1_intake1/state', len(whole.batches['cyl1_intake1']),
                                    len(rec.batches['cyl1_intake1']))):
        said = [int(m) for w in warnings for m in re.findall(rf'(\d+) (?:of \d+ )?messages on {topic}\b', w)]
        assert 0 < n_read < n_whole and sum(said) == n_whole - n_read, (topic, n_whole, n_read, warnings)
    assert rec.crank['t'][-1] == whole.crank['t'][-1]  # the chunks after it read too
    if where == 'start':
        (r,) = json.loads(p.stdout.strip().splitlines()[-1])['recovered']
        assert r['complete'] and len(r['lost_chunks']) == 1 and r['lost_chunks'][0]['byte'] == c.chunk_start_offset
        assert 'rosbags stopped reading it' in warnings[0], warnings


def test_payloads_that_are_no_cdr_of_their_type_are_left_out_and_counted(tmp_path):
    write_bag(tmp_path / 'cdr', bad_events=3)
    p, warnings = analyze_cli(tmp_path / 'cdr', tmp_path / 'out')
    assert p.returncode == 0, p.stderr
    (w,) = warnings
    assert f"bag '{tmp_path / 'cdr'}'" in w and '3 of 9 messages on /valve_events cannot be decoded' in w, w
    assert 'the other 6 read' in w
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s['events'] == 6
    only_bad = tmp_path / 'only_bad'
    write_bag(only_bad, bad_events=3, cycles=0)
    p, _ = analyze_cli(only_bad, tmp_path / 'out2')
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert 'nothing to analyse' in p.stderr and '/valve_events cannot be decoded' in p.stderr, p.stderr


def test_a_corrupted_metadata_yaml_is_named_as_such_and_the_bag_recovered(good_bag, tmp_path):
    bag, whole = good_bag
    damaged = tmp_path / 'meta'
    shutil.copytree(bag, damaged)
    (damaged / 'metadata.yaml').write_bytes(b'rosbag2_bagfile_information: [: {{{\n\x00\x01')
    p, warnings = analyze_cli(damaged, tmp_path / 'out')
    assert p.returncode == 0, p.stderr
    (w,) = warnings
    assert f"bag '{damaged}'" in w and 'metadata.yaml' in w and 'no metadata.yaml' not in w, w
    assert 'cannot be opened' in w and 'recovered' in w and 'complete file' in w, w
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s['events'] == len(whole.events) and s['samples_recorded'] == sum(len(v['time']) for v in whole.samples.values())


def test_analyze_prints_figures_or_quiet_one_line_or_json_only_as_bench_does(good_bag, tmp_path):
    """--quiet and --json mean what they mean for `hvts bench`: the one line naming the outputs,
    or the summary as one JSON line and nothing else; by default that line and the figures (no
    3.8 KB JSON line)."""
    bag, rec = good_bag

    def analyze(*argv):
        p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'analyze', str(bag), '--out', str(tmp_path / 'a'),
                            '--no-plots', *argv], capture_output=True, text=True, timeout=120)
        assert 'Traceback' not in p.stderr, p.stderr
        return p
    p = analyze()
    s = json.loads((tmp_path / 'a' / 'summary.json').read_text())
    lines = p.stdout.strip().splitlines()
    assert p.returncode == 0 and lines[0] == f'events.csv, summary.json in {tmp_path / "a"}', p.stdout
    assert not any(line.lstrip().startswith('{') for line in lines) and len(lines) <= 4, p.stdout
    assert f'{s["events"]} events' in lines[1] and f'samples recorded {s["samples_recorded"]} of ' in p.stdout
    p = analyze('--quiet')
    assert p.returncode == 0 and p.stdout == f'events.csv, summary.json in {tmp_path / "a"}\n', p.stdout
    p = analyze('--json')
    (line,) = p.stdout.strip().splitlines()
    assert p.returncode == 0 and json.loads(line) == json.loads((tmp_path / 'a' / 'summary.json').read_text())
    p = analyze('--quiet', '--json')
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and '--json' in p.stderr, p.stderr


def test_events_of_valves_without_samples_in_the_bag_are_left_out_and_named(tmp_path):
    """Events on valve_events naming valves of which the bag holds no sample (a stray's: 'bogus',
    '', a cylinder the engine has not) are not the engine's: they are left out of the events and
    the figures (a peak lift of 0.5 m would be the worst lift error), and rec.problems names them."""
    write_bag(tmp_path / 'strays', cycles=3, stray_valves=('bogus', '', 'cyl9_intake1'))
    rec = read_bag(tmp_path / 'strays')
    assert len(rec.events) == 3 and {e['valve_id'] for e in rec.events} == {'cyl1_intake1'}
    (line,) = [p for p in rec.problems if 'no samples' in p]
    assert "9 valve events name valves with no samples in the bag ('', 'bogus', 'cyl9_intake1')" in line, line
    assert 'left out, the other 3 read' in line, line
