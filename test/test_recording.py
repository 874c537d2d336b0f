"""Recording (rosbag2 MCAP via recorder_node) and analysis, on real rclpy nodes.

A bag written by a short bench run is read back by two independent readers
(rosbags, and the mcap + mcap-ros2-support packages); the analysis of the recorded
samples is compared with the plants' own event messages; a recorder process
interrupted with SIGINT or SIGTERM mid-run leaves a readable bag.
"""
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hvts_ros.analysis import analyze, event_rows, read_bag
from hvts_ros.harness import EngineGraph
from hvts_ros.model.params import ValveParams

SAMPLE_PERIOD = ValveParams().dt * 10  # the default dt x the default sample_decimation [s]


@pytest.fixture(scope='module')
def recorded(tmp_path_factory, new_domain_id):
    """A 1-cylinder, 4-valve lockstep run of 5 cycles, recorded in process."""
    bag = tmp_path_factory.mktemp('rec') / 'bag'
    domain = new_domain_id()
    with EngineGraph(cylinders=1, valves_per_cylinder=4, rpm=3000, domain_id=domain, record=bag,
                     crank_params={'stop_after_cycles': 5},
                     recorder_params={'chunk_period': 0.02}) as g:  # several chunks (for the recovery)
        g.run_cycles(5, timeout=300)
        g.spin_for(0.3)
    # close() has flushed the plants, drained the graph and closed the bag
    obs = g.obs
    return bag, obs


def _mcap_file(bag: Path) -> Path:
    files = list(bag.glob('*.mcap'))
    assert len(files) == 1
    return files[0]


def test_bag_read_by_rosbags_and_mcap_with_every_message(recorded):
    bag, obs = recorded
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        by_rosbags = {c.topic: (c.msgtype, c.msgcount) for c in r.connections}
        assert all(c.msgdef for c in r.connections)  # definitions are in the bag
    vids = sorted(obs.status)
    assert len(vids) == 4
    for vid in vids:
        st = obs.status[vid]
        # nothing lost: every batch the observer saw (it saw the final flush too) is in
        # the bag, and at least as many as the plant's last status reports
        assert by_rosbags[f'/{vid}/state'] == ('hvts_msgs/msg/ValveState', obs.batches[vid])
        assert obs.batches[vid] >= st.batches_published > 0
    # one ValveEventArray per crank state with events (the four valves' of one process)
    assert by_rosbags['/valve_events'][0] == 'hvts_msgs/msg/ValveEventArray'
    assert 0 < by_rosbags['/valve_events'][1] < len(obs.events)
    assert len(obs.events) >= 4 * 3
    assert by_rosbags['/crank_state'][0] == 'hvts_msgs/msg/CrankState'
    assert by_rosbags['/cyl1/solenoid_commands'][0] == 'hvts_msgs/msg/SolenoidCommandArray'

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    counts, schemas, decoded = {}, {}, {}
    with open(_mcap_file(bag), 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = (schema.name, schema.encoding)
            decoded.setdefault(channel.topic, msg)
    assert {t: (schemas[t][0], counts[t]) for t in counts} == \
        {t: v for t, v in by_rosbags.items() if v[1] > 0}
    assert all(enc == 'ros2msg' for _, enc in schemas.values())
    vs = decoded[f'/{vids[0]}/state']
    assert vs.valve_id == vids[0] and len(vs.lift) == len(vs.time) > 0
    ev = decoded['/valve_events'].events[0]
    assert ev.peak_lift > 7e-3 and ev.target_lift == pytest.approx(8e-3)


def test_samples_contiguous_and_counted(recorded):
    bag, obs = recorded
    rec = read_bag(bag)
    for vid, batches in rec.batches.items():
        nxt = 0
        for first, n in batches:
            assert first == nxt  # no batch missing between two recorded ones
            nxt = first + n
        assert nxt == obs.samples[vid] == len(rec.samples[vid]['time'])
        t = rec.samples[vid]['time']
        assert np.all(np.diff(t) > 0)
        assert np.allclose(np.diff(t), SAMPLE_PERIOD, rtol=1e-6)


def test_each_recorded_event_names_the_recorded_commands_it_answers(recorded):
    """The bag's ValveEvents (every one of its ValveEventArrays) against its SolenoidCommands: each event's (ecu_epoch,
    open_sequence) is an OPEN recorded for its valve, executed at the event's
    open_command_time (lockstep: none late), and its close_sequence a later CLOSE, at its
    close_command_time. The crank states carry their acceleration (0: 3000 rpm from the
    start), which the analysis reads."""
    bag, obs = recorded
    from rosbags.highlevel import AnyReader
    commands, events = {}, []
    with AnyReader([bag]) as r:
        for conn, _, raw in r.messages():
            if conn.msgtype == 'hvts_msgs/msg/SolenoidCommandArray':
                for m in r.deserialize(raw, conn.msgtype).commands:  # each valve's, one by one
                    commands[(m.valve_id, m.ecu_epoch, m.sequence)] = m
            elif conn.msgtype == 'hvts_msgs/msg/ValveEventArray':
                events += r.deserialize(raw, conn.msgtype).events
    assert len(events) == len(obs.events) >= 12
    assert len({epoch for _, epoch, _ in commands}) == 1
    for e in events:
        o = commands[(e.valve_id, e.ecu_epoch, e.open_sequence)]
        c = commands[(e.valve_id, e.ecu_epoch, e.close_sequence)]
        assert (o.command, c.command) == (1, 2) and c.sequence > o.sequence and o.cycle == e.cycle
        assert (o.execution_time, c.execution_time) == (e.open_command_time, e.close_command_time)
        assert e.hold_sequence == 0  # full lift: no HOLD
    crank = read_bag(bag).crank
    acc = crank['acceleration']
    assert len(acc) >= 40 and not acc.any()  # (5 cycles of 8 ticks)
    # one contiguous array per field: strided columns made np.interp and np.searchsorted copy the
    # whole crank record for each event (a 1200 s bag took hours to analyse; 6 min since)
    assert all(a.flags.c_contiguous for a in crank.values())


def test_an_observer_that_counts_no_samples_takes_no_batch_and_the_bag_holds_them_all(domain_id, tmp_path):
    """count_samples=False (what hvts bench does): the observer has no subscription to the state
    batches and counts none, the plants wait for the recorder alone, and the bag still holds every
    sample the plants' statuses say they published, from the first."""
    bag = tmp_path / 'bag'
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id, record=bag,
                     crank_params={'stop_after_cycles': 4}, count_samples=False) as g:
        g.run_cycles(4, timeout=300)
        g.spin_for(0.3)
        assert g.state_subs == [] and all(g.observer.count_subscribers(t) == 1 for t in
                                          (f'/{v}/state' for v in g.ids))  # the recorder's
    published = {vid: s.samples_published for vid, s in g.obs.status.items()}
    assert g.obs.samples == {} and set(published) == set(g.ids) and min(published.values()) > 0
    summary, _ = analyze(bag, tmp_path / 'out')
    # (the last status may precede the last, partial batch each plant flushes at its end)
    assert summary['samples_recorded'] == summary['samples_expected'] >= sum(published.values())
    assert summary['batch_gaps'] == 0


def test_analysis_of_samples_agrees_with_plant_events(recorded, tmp_path):
    bag, obs = recorded
    summary, _ = analyze(bag, tmp_path)
    rows = event_rows(read_bag(bag))
    assert len(rows) == len(obs.events)
    assert summary['samples_recorded'] == summary['samples_expected'] == sum(obs.samples.values())
    assert summary['batch_gaps'] == 0
    # the engine's sim time at the end, as the bench says it (it said 0.395 beside the bench's 0.4)
    assert summary['sim_time_s'] == obs.crank.header.stamp.sec + obs.crank.header.stamp.nanosec * 1e-9
    for name in ('events.csv', 'summary.json', 'lift_vs_crank_angle.png', 'pressures.png',
                 'timing_error.png'):
        assert (tmp_path / name).stat().st_size > 0
    for r in rows:
        # crank angle of the threshold crossing measured from the recorded samples versus
        # the plant's own measurement on every RK4 step: 3000 rpm is 1.8 deg per 100 us
        # sample, so the interpolation must do much better than one sample
        da = r['opening_angle_from_samples_deg'] - r['actual_opening_deg']
        dc = r['closing_angle_from_samples_deg'] - r['actual_closing_deg']
        tol = 0.03 * math.degrees(3000 * 2 * math.pi / 60 * SAMPLE_PERIOD)  # 3 % of a sample
        assert abs(da) < tol and abs(dc) < tol, (r['valve_id'], da, dc)
        assert r['peak_lift_from_samples_m'] == pytest.approx(r['peak_lift_m'], abs=0.2e-6)
        assert r['time_area_from_samples_m_s'] == pytest.approx(r['time_area_m_s'], rel=2e-3)
        # integral over crank angle = integral over time x crank speed (constant speed)
        w = 3000 * 2 * math.pi / 60
        assert r['crank_angle_area_m_rad'] == pytest.approx(r['time_area_m_s'] * w, rel=2e-3)
        assert 0 < r['opening_duration_s'] < 5e-3
        assert r['supply_energy_j'] > 0
        # *_time_s is a sim time, *_duration_s and *_delay_s a span (closing_time_s was a span)
        ev = next(e for e in obs.events if e.valve_id == r['valve_id'] and e.cycle == r['cycle'])
        assert (r['opening_time_s'], r['closing_time_s'], r['seating_time_s']) == (
            ev.opening_time, ev.closing_time, ev.seating_time)
        assert r['closing_duration_s'] == pytest.approx(ev.seating_time - ev.close_command_time, abs=1e-12)
        assert r['opening_delay_s'] == pytest.approx(ev.opening_time - ev.open_command_time, abs=1e-12)
        assert r['opening_time_from_samples_s'] == pytest.approx(ev.opening_time, abs=SAMPLE_PERIOD)
        assert not [k for k in r if 'from_samples' in k and not k.endswith(('_s', '_deg', '_m', '_m_s', '_m_rad'))]
    late = [r for r in rows if r['cycle'] >= 2]
    assert summary['worst_timing_error_deg'] == pytest.approx(
        max(max(abs(r['opening_error_deg']), abs(r['closing_error_deg'])) for r in late))
    assert summary['worst_timing_error_deg'] < 1.0


def test_hvts_analyze_cli(recorded, tmp_path):
    bag, _ = recorded
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'analyze', str(bag), '--out',
                        str(tmp_path / 'a'), '--no-plots', '--json'], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    import json
    (line,) = p.stdout.strip().splitlines()  # --json: the summary only
    s = json.loads(line)
    assert s['events'] > 0 and s['batch_gaps'] == 0
    assert s == json.loads((tmp_path / 'a' / 'summary.json').read_text())
    bad = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'analyze', str(tmp_path / 'nope')],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and 'metadata.yaml' in bad.stderr


def test_analyze_refuses_an_unknown_valve_before_writing_and_leaves_no_stale_plot(recorded, tmp_path):
    """--valve of no recorded valve: exit 2, one line, nothing written (it wrote events.csv and a
    plot first); --no-plots after a run with plots: no plot of the earlier run is left beside the
    new tables, and the command does not say 'and plots'."""
    bag, _ = recorded
    out = tmp_path / 'a'

    def analyze(*argv):
        return subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'analyze', str(bag), '--out', str(out), *argv],
                              capture_output=True, text=True, timeout=300)
    p = analyze('--valve', 'cyl9_intake1')
    assert p.returncode == 2 and "parameter '--valve' = 'cyl9_intake1'" in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and 'cyl1_intake1' in p.stderr, p.stderr
    assert not out.exists()
    p = analyze('--valve', 'cyl1_exhaust2')
    assert p.returncode == 0 and p.stdout.startswith(f'events.csv, summary.json and plots in {out}'), p.stderr
    assert (out / 'pressures.png').exists() and (out / 'lift_vs_crank_angle.png').exists()
    p = analyze('--no-plots')
    assert p.returncode == 0 and p.stdout.startswith(f'events.csv, summary.json in {out}\n'), p.stdout
    assert sorted(f.name for f in out.iterdir()) == ['events.csv', 'summary.json']


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_recorder_interrupted_mid_run_leaves_readable_bag(domain_id, tmp_path, sig):
    bag = tmp_path / 'bag'
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, processes=True,
                     domain_id=domain_id, record=bag) as g:
        g.run_cycles(2, timeout=180)
        rec = g.recorder_proc
        code = g.interrupt(rec, sig)  # mid-run: the crank keeps going
        err = g.log_tail(rec, 100000)
        assert code == 0, err[-2000:]
        assert 'bag closed' in err and 'Traceback' not in err
        g.run_cycles(1, timeout=180)  # the rest of the graph is unaffected
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        n_rosbags = {c.topic: c.msgcount for c in r.connections}
        states = [r.deserialize(raw, c.msgtype) for c, _, raw in
                  r.messages(connections=[c for c in r.connections if c.topic.endswith('/state')])]
        events = [e for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic == '/valve_events'])
                  for e in r.deserialize(raw, c.msgtype).events]
    assert len(events) >= 2
    assert sum(len(s.time) for s in states) >= 2 * 0.05 / SAMPLE_PERIOD  # 2 valves, 50 ms of samples
    from mcap.reader import make_reader
    with open(_mcap_file(bag), 'rb') as f:
        summary = make_reader(f).get_summary()
    # (a topic whose connection was registered but whose first message had not come: 0 in both)
    counts = {summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items() if v > 0}
    assert counts == {t: n for t, n in n_rosbags.items() if n > 0}


def test_bag_replays_as_jazzy_with_qos_zstd_chunks_and_sim_log_times(recorded):
    """What `ros2 bag play` needs: the distro, the offered QoS of each topic, and a timeline in
    sim time (the bag's log times were the system clock: 1.67 s of bag for 0.4 s of sim)."""
    bag, obs = recorded
    import yaml
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['ros_distro'] == 'jazzy'
    assert meta['custom_data']['hvts.log_time_clock'] == 'sim'
    for t in meta['topics_with_message_count']:
        qos = t['topic_metadata']['offered_qos_profiles']
        assert qos and all(q['reliability'] in ('reliable', 'best_effort') for q in qos), t
        if t['topic_metadata']['name'].endswith('/state'):
            assert qos[0]['reliability'] == 'reliable' and qos[0]['durability'] == 'volatile'
    from mcap.reader import make_reader
    with open(_mcap_file(bag), 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary.chunk_indexes and all(c.compression == 'zstd' for c in summary.chunk_indexes)
    assert sum(c.compressed_size for c in summary.chunk_indexes) < \
        0.7 * sum(c.uncompressed_size for c in summary.chunk_indexes)
    # the default compression, zstd_fast, is zstd's fast level (-5), not its default (3)
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2.storage_mcap import zstd
    with open(_mcap_file(bag), 'rb') as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(zstd.decompress(c.data) for c in chunks)
    at_3 = sum(len(zstd.compress(zstd.decompress(c.data), level=3)) for c in chunks)
    assert at_3 < 0.9 * sum(len(c.data) for c in chunks)
    from rosbags.highlevel import AnyReader
    tick = 5e-3
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == '/crank_state']
        stamps = [(log_ns * 1e-9, _stamp_s(r.deserialize(raw, c.msgtype))) for c, log_ns, raw in r.messages(conns)]
    sim_span = stamps[-1][1] - stamps[0][1]
    assert sim_span >= 5 * 0.04 - tick  # 5 cycles at 3000 rpm
    # each crank state is logged at its own stamp (the engine's sim time is read from it)
    assert all(abs(log - stamp) <= 1e-9 for log, stamp in stamps), stamps[:5]
    assert meta['duration']['nanoseconds'] * 1e-9 <= sim_span + 2 * tick


def _stamp_s(m):
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def test_hvts_analyze_recovers_a_cut_bag_and_refuses_an_empty_one(recorded, tmp_path):
    """A recorder killed by SIGKILL leaves an .mcap without summary and no metadata.yaml (a
    traceback before); an empty .mcap is one line and exit code 2."""
    bag, _ = recorded
    data = _mcap_file(bag).read_bytes()
    from mcap.reader import make_reader
    with open(_mcap_file(bag), 'rb') as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 2  # (a chunk per chunk_period of wall time)
    cut = tmp_path / 'cut'
    cut.mkdir()  # cut in the middle of the last chunk, as a SIGKILL while it was written
    (cut / 'cut.mcap').write_bytes(data[:chunks[-1].chunk_start_offset + chunks[-1].chunk_length // 2])
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'analyze', str(cut), '--out', str(tmp_path / 'a'),
                        '--no-plots', '--json'], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert 'recovered' in p.stderr and 'cut short' in p.stderr and 'Traceback' not in p.stderr
    import json
    s = json.loads(p.stdout.strip().splitlines()[-1])
    (r,) = s['recovered']
    total = sum(read_bag(bag).counts.values())
    assert 0 < r['messages'] < total and not r['complete']
    assert s['samples_recorded'] > 0
    # a bag folder whose metadata.yaml is there but whose .mcap was cut afterwards
    import shutil
    shutil.copytree(bag, tmp_path / 'cut2')
    _mcap_file(tmp_path / 'cut2').write_bytes((cut / 'cut.mcap').read_bytes())
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'analyze', str(tmp_path / 'cut2'), '--no-plots'],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and 'recovered' in p.stderr, p.stderr
    empty = tmp_path / 'empty'
    empty.mkdir()
    (empty / 'empty.mcap').write_bytes(b'')
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'analyze', str(empty)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and 'Traceback' not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and 'empty' in p.stderr


def test_recorder_run_time_parameters(domain_id, tmp_path):
    """exclude_topics set at run time takes effect at the next graph poll; bag_path is refused."""
    bag = tmp_path / 'bag'
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id, record=bag) as g:
        rec = g.recorder
        assert '/plant_status' not in rec.subscribed_topics()
        (r,) = g.set_params(rec, bag_path=str(tmp_path / 'other'))
        assert not r.successful and 'read-only parameter: bag_path' in r.reason
        (r,) = g.set_params(rec, exclude_topics=['/clock', '/rosout', '/parameter_events'])
        assert r.successful
        g.wait_for(lambda: '/plant_status' in rec.subscribed_topics(), timeout=30)
        g.run_cycles(1, timeout=120)
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        assert {c.topic: c.msgcount for c in r.connections}['/plant_status'] > 0
    assert not (tmp_path / 'other').exists()


def test_unwritable_bag_path_and_out_folder_are_one_line_errors(tmp_path, domain_id):
    ro = tmp_path / 'ro'
    ro.mkdir()
    ro.chmod(0o500)
    if os.access(ro / 'x', os.W_OK) or os.geteuid() == 0:
        ro = Path('/proc/hvts_no_such_dir')  # root writes anywhere a mode allows: use /proc
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.nodes.recorder_node', '--ros-args', '-p',
                        f'bag_path:={ro}/bag'], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)))
    assert p.returncode == 2 and 'Traceback' not in p.stderr, p.stderr
    assert "'bag_path'" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'bench', '--out', f'{ro}/out', '--cycles', '3'],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and 'Traceback' not in p.stderr and "'--out'" in p.stderr, p.stderr


def test_the_recorders_message_writes_are_rosbags_own_bytes_for_bytes(tmp_path):
    """recorder_node.write_message (the recorder's per-message path) and rosbags' Writer.write,
    fed the same messages (several topics, log times out of order, more than one chunk), write
    byte-identical bags: the same records, chunk indexes, statistics and metadata."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from hvts_ros.nodes.recorder_node import _CHUNK_BYTES, register_type, write_message
    rng = np.random.default_rng(7)
    msgs = [(int(rng.integers(3)), int(t), rng.bytes(int(rng.integers(40, 20000))))
            for t in rng.integers(0, 10**9, 400)]
    assert sum(len(m[2]) for m in msgs) > 3 * _CHUNK_BYTES
    files = []
    for way in ('rosbags', 'recorder'):
        store = get_typestore(Stores.ROS2_JAZZY)
        w = Writer(tmp_path / way / 'bag', version=9, storage_plugin=StoragePlugin.MCAP)
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        w.open()
        for name in ('hvts_msgs/msg/ValveState', 'hvts_msgs/msg/CrankState'):
            register_type(store, name)
        conns = [w.add_connection(topic, msgtype, typestore=store) for topic, msgtype in
                 (('/a/state', 'hvts_msgs/msg/ValveState'), ('/crank_state', 'hvts_msgs/msg/CrankState'),
                  ('/b/state', 'hvts_msgs/msg/ValveState'))]
        for i, t, data in msgs:
            if way == 'rosbags':
                w.write(conns[i], t, data)
            elif write_message(w, conns[i], t, data) > _CHUNK_BYTES:
                w.storage.close_chunk()
        assert way == 'rosbags' or len(w.storage.chunks) >= 3
        w.close()
        files.append([(tmp_path / way / 'bag' / f).read_bytes() for f in ('bag.mcap', 'metadata.yaml')])
    assert files[0] == files[1]
