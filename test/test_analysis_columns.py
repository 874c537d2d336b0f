"""read_bag's sample columns (analysis._Columns), without DDS: batches read message by message
into one array per field, in sim-time order, whatever the order they arrived in and across the
growth of its arrays; and read_bag over them, fed messages as a bag reader yields them."""
import re
from types import SimpleNamespace

import numpy as np
import pytest

from hvts_ros import analysis
from hvts_ros.analysis import STATE_FIELDS, _Columns

pytestmark = pytest.mark.unit


def _batch(first_sample, t0, n, rng):
    """A ValveState-like message: n samples from time t0, every field random but time."""
    m = SimpleNamespace(first_sample=first_sample, time=t0 + 1e-4 * np.arange(n))
    for f in STATE_FIELDS[1:]:
        setattr(m, f, rng.standard_normal(n))
    return m


def _expected(msgs):
    """The batches and columns by the definition: non-empty messages sorted by their first time
    (stable), each field's arrays joined."""
    msgs = sorted((m for m in msgs if len(m.time)), key=lambda m: m.time[0])
    return ([(m.first_sample, len(m.time)) for m in msgs],
            {f: np.concatenate([getattr(m, f) for m in msgs]) for f in STATE_FIELDS})


@pytest.mark.parametrize('capacity', [3, 65536])
def test_columns_keep_sim_time_order_across_growth(monkeypatch, capacity):
    monkeypatch.setattr(_Columns, 'CAPACITY', capacity)
    rng = np.random.default_rng(7)
    msgs = [_batch(20 * k, 2e-3 * k, 20, rng) for k in range(11)]
    msgs[3], msgs[8] = msgs[8], msgs[3]          # two batches that arrived out of order
    msgs.insert(5, _batch(0, 0.0, 0, rng))       # an empty batch (none of it kept)
    msgs.append(_batch(0, 1e-3, 7, rng))         # a restarted plant: from sample 0, mid-run in time
    cols = _Columns('/cyl1_intake1/state', STATE_FIELDS)
    for m in msgs:
        cols.add(m)
    batches, columns = cols.finish()
    want_batches, want = _expected(msgs)
    assert batches == want_batches
    assert set(columns) == set(STATE_FIELDS)
    for f in STATE_FIELDS:
        np.testing.assert_array_equal(columns[f], want[f])
    assert np.all(np.diff(columns['time'][:20]) > 0)


def test_columns_in_order_are_joined_as_they_came(monkeypatch):
    monkeypatch.setattr(_Columns, 'CAPACITY', 2)
    rng = np.random.default_rng(1)
    msgs = [_batch(5 * k, 1e-3 * k, 5, rng) for k in range(5)]
    cols = _Columns('/cyl1_intake1/state', STATE_FIELDS)
    for m in msgs:
        cols.add(m)
    batches, columns = cols.finish()
    assert batches == [(5 * k, 5) for k in range(5)]
    np.testing.assert_array_equal(columns['lift'], np.concatenate([m.lift for m in msgs]))


@pytest.mark.parametrize('capacity', [4, 65536])
def test_ties_in_first_time_keep_their_arrival_order(monkeypatch, capacity):
    monkeypatch.setattr(_Columns, 'CAPACITY', capacity)
    rng = np.random.default_rng(5)
    msgs = [_batch(10, 1e-3, 4, rng), _batch(0, 0.0, 4, rng), _batch(99, 1e-3, 4, rng), _batch(4, 0.0, 4, rng)]
    cols = _Columns('/cyl1_intake1/state', STATE_FIELDS)
    for m in msgs:
        cols.add(m)
    batches, columns = cols.finish()
    want_batches, want = _expected(msgs)
    assert batches == want_batches == [(0, 4), (4, 4), (10, 4), (99, 4)]
    for f in STATE_FIELDS:
        np.testing.assert_array_equal(columns[f], want[f])


def test_a_batch_whose_fields_disagree_in_length_is_left_out_and_described():
    rng = np.random.default_rng(2)
    bad = _batch(40, 0.0, 5, rng)
    bad.lift = bad.lift[:3]
    good = _batch(45, 5e-4, 5, rng)
    cols = _Columns('/cyl2_exhaust1/state', STATE_FIELDS)
    cols.add(bad)
    cols.add(good)
    batches, columns = cols.finish()
    assert batches == [(45, 5)]
    np.testing.assert_array_equal(columns['lift'], good.lift)
    assert 'sample 40 on /cyl2_exhaust1/state' in cols.invalid and 'lift (3,)' in cols.invalid


# --- read_bag, fed the messages a bag reader yields (its source replaced; no bag file) ---------

def _rail(first_sample, t0, n, valve_ids, rng):
    m = SimpleNamespace(rail_id='rail', valve_ids=list(valve_ids), first_sample=first_sample,
                        time=t0 + 1e-4 * np.arange(n))
    for f in analysis.RAIL_FIELDS[1:]:
        setattr(m, f, rng.standard_normal(n))
    return m


def _crank(t):
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=int(t), nanosec=int(round(t % 1 * 1e9)))),
                           angle=0.0, speed=314.0, cycle=1, cycle_start_time=0.0, speed_setpoint=314.0,
                           acceleration=0.0)


def _read(monkeypatch, tmp_path, stream, namespace=None):
    """read_bag over stream [(topic, msgtype, message)], as if a rosbag2 folder held them."""
    (tmp_path / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')

    def source(rec, _path):
        for topic, t, _m in stream:
            rec.types[topic] = t
            rec.counts[topic] = 0
        for k, (topic, t, m) in enumerate(stream):
            yield topic, t, k, m, lambda raw, _t: raw
    monkeypatch.setattr(analysis, '_rosbag2_opens', lambda _p: True)
    monkeypatch.setattr(analysis, '_read_rosbag2', source)
    return analysis.read_bag(tmp_path, namespace=namespace)


VS, RS, CS = 'hvts_msgs/msg/ValveState', 'hvts_msgs/msg/RailState', 'hvts_msgs/msg/CrankState'


def test_read_bag_columns_rails_and_valves_without_samples(monkeypatch, tmp_path):
    rng = np.random.default_rng(11)
    a = [_batch(20 * k, 2e-3 * k, 20, rng) for k in range(4)]
    a[1], a[2] = a[2], a[1]
    for m in a:
        m.valve_id = 'cyl1_intake1'
    empty = _batch(0, 0.0, 0, rng)
    empty.valve_id = 'cyl1_exhaust1'  # a plant heard only in empty batches
    late, early = _rail(10, 1e-3, 3, ['cyl1_intake1', 'cyl1_exhaust1'], rng), _rail(0, 0.0, 3, ['cyl1_intake1'], rng)
    stream = [('/crank_state', CS, _crank(0.0))] + [('/cyl1_intake1/state', VS, m) for m in a] + \
             [('/cyl1_exhaust1/state', VS, empty), ('/rail/state', RS, late), ('/rail/state', RS, early)]
    rec = _read(monkeypatch, tmp_path, stream)
    want_batches, want = _expected(a)
    assert rec.batches == {'cyl1_intake1': want_batches}
    assert set(rec.samples) == {'cyl1_intake1'}
    np.testing.assert_array_equal(rec.samples['cyl1_intake1']['lift'], want['lift'])
    r = rec.rails['rail']
    np.testing.assert_array_equal(r['time'], np.concatenate([early.time, late.time]))
    np.testing.assert_array_equal(r['rail_pressure'], np.concatenate([early.rail_pressure, late.rail_pressure]))
    assert r['valve_ids'] == ['cyl1_intake1', 'cyl1_exhaust1']  # of the batch latest in sim time


def test_read_bag_names_a_bad_batch_of_its_engine_only(monkeypatch, tmp_path):
    rng = np.random.default_rng(4)
    good, bad = _batch(0, 0.0, 5, rng), _batch(0, 0.0, 5, rng)
    good.valve_id = bad.valve_id = 'cyl1_intake1'
    bad.lift = bad.lift[:2]
    stream = [('/e1/crank_state', CS, _crank(0.0)), ('/e2/crank_state', CS, _crank(0.0)),
              ('/e1/cyl1_intake1/state', VS, good), ('/e2/cyl1_intake1/state', VS, bad)]
    rec = _read(monkeypatch, tmp_path, stream, namespace='/e1')
    np.testing.assert_array_equal(rec.samples['cyl1_intake1']['lift'], good.lift)
    assert rec.problems == []
    rec = _read(monkeypatch, tmp_path, stream, namespace='/e2')  # left out and named, the rest read
    (line,) = rec.problems
    assert re.fullmatch(r"bag '.*': the batch from sample 0 on /e2/cyl1_intake1/state is invalid: allowed as many "
                        r"values in every field as its 5 times .*lift \(2,\).*: left out", line), line
    assert rec.samples == {} and len(rec.crank['t']) == 1


def _event(vid, cycle, rng):
    """The dict of a ValveEvent's fields (as msg_fields gives them), random timing errors."""
    t0 = 0.04 * cycle
    return dict(valve_id=vid, cycle=cycle, open_command_time=t0, close_command_time=t0 + 0.006,
                opening_time=t0 + 0.002, closing_time=t0 + 0.008, seating_time=t0 + 0.009,
                opening_angle=1.0 + 0.01 * rng.standard_normal(), closing_angle=3.0 + 0.01 * rng.standard_normal(),
                target_opening_angle=1.0, target_closing_angle=3.0, target_lift=0.0,
                peak_lift=8e-3 + 1e-4 * rng.standard_normal(), peak_velocity=4.0,
                seating_velocity=0.3 + 0.1 * rng.random(), time_area=1e-5, supply_energy=2.0,
                timing_threshold=1e-3, ecu_epoch=5, open_sequence=2 * cycle + 1,
                cavitation_count=int(rng.random() < 0.3))


def test_event_stream_writes_every_event_as_it_comes_and_keeps_the_figures_of_all(tmp_path):
    """analysis.EventStream (the bench without a bag): events.csv holds every row event_rows
    makes of the same events (in arrival order), and its figures are summarize()'s over them."""
    import csv
    rng = np.random.default_rng(3)
    events = [_event(v, c, rng) for c in range(40) for v in ('cyl1_intake1', 'cyl1_exhaust1')]
    stream = analysis.EventStream(tmp_path / 'events.csv')
    for e in events:
        stream.add(dict(e))
    stream.close()
    rows = analysis.event_rows(analysis.Recording(events=events))
    want = analysis.summarize(analysis.Recording(events=events), rows)
    with open(tmp_path / 'events.csv', newline='') as f:
        got = list(csv.DictReader(f))
    assert [(r['valve_id'], r['cycle']) for r in got] == [(e['valve_id'], str(e['cycle'])) for e in events]
    assert sorted(got, key=lambda r: (r['valve_id'], int(r['cycle']))) == [{k: str(v) for k, v in r.items()}
                                                                          for r in rows]
    assert stream.summary() == {k: want[k] for k in ('events', 'worst_timing_error_deg', 'actuations_with_cavitation',
                                                     'worst_seating_velocity_m_s', 'worst_lift_error_m')}
    assert stream.last['cyl1_intake1']['cycle'] == 39 and stream.failure is None


def test_event_stream_that_cannot_write_keeps_counting(tmp_path):
    """A file that cannot be written on stops the writing, not the figures: failure names it."""
    rng = np.random.default_rng(4)
    stream = analysis.EventStream(tmp_path / 'no such folder' / 'events.csv')
    for c in range(5):
        stream.add(_event('cyl1_intake1', c, rng))
    stream.close()
    assert isinstance(stream.failure, FileNotFoundError) and stream.summary()['events'] == 5
    assert stream.summary()['worst_timing_error_deg'] is not None


def test_every_events_csv_column_names_its_unit():
    """Each column of events.csv ends in its SI unit, but the ids and counts ([1]); the ValveEvent
    fields it passes through (timing_threshold, min_supply_pressure, ecu_epoch) had none."""
    from hvts_ros.schema import EVENT_FIELDS
    rng = np.random.default_rng(1)
    events = [{**{k: 0 for k in EVENT_FIELDS}, **_event('cyl1_intake1', c, rng)} for c in range(3)]
    (row, *_) = analysis.event_rows(analysis.Recording(events=events))
    counts = {'valve_id', 'cycle', 'open_sequence', 'close_sequence', 'hold_sequence', 'cavitation_count'}
    units = ('_s', '_deg', '_m', '_m_s', '_m_rad', '_pa', '_j', '_ns')
    assert set(EVENT_FIELDS) - counts <= set(analysis.USED_EVENT_FIELDS) | set(analysis.EVENT_COLUMN_UNITS)
    assert [k for k in row if k not in counts and not k.endswith(units)] == []
