"""Generated messages round-trip through real rclpy; executables sit where `ros2 run` looks."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _sample_messages():
    from hvts_msgs.msg import CrankState, PlantStatus, SolenoidCommand, ValveEvent, ValveState
    c = CrankState(angle=1.25, speed=314.159, speed_setpoint=320.0, cycle=7, cycle_start_time=0.5)
    cmd = SolenoidCommand(valve_id='cyl1_intake1', command=SolenoidCommand.OPEN,
                          execution_time=0.123456789, sequence=42, cycle=3, target_angle=0.1)
    st = ValveState(valve_id='cyl2_exhaust1', first_sample=100, sample_period=4e-6,
                    time=[0.1, 0.2], lift=[1e-3, 2e-3], velocity=[1.0, -1.0],
                    spool_position=[5e-4, -5e-4], p_a=[1e7, 2e7], p_b=[3e6, 4e6],
                    p_supply=[1.5e7, 1.49e7], supply_energy=[0.5, 0.6])
    ev = ValveEvent(valve_id='cyl3_intake2', cycle=9, opening_time=0.01, closing_time=0.02,
                    peak_lift=8e-3, seating_velocity=0.2, time_area=3e-5)
    ps = PlantStatus(valve_id=['cyl4_exhaust2', 'cyl4_exhaust1'], sim_time=[1.5, 1.5], samples_published=[1000, 0],
                     missed_deadlines=[1, 0], level=[1, 0], message=['warn', ''])
    return [c, cmd, st, ev, ps]


def test_message_types_round_trip_through_rclpy(ros_context, spin_nodes):
    import rclpy
    node = rclpy.create_node('roundtrip', context=ros_context)
    msgs = _sample_messages()
    got = {}
    pubs = []
    for i, m in enumerate(msgs):
        t = type(m)
        node.create_subscription(t, f'rt{i}', lambda msg, i=i: got.setdefault(i, msg), 10)
        pubs.append(node.create_publisher(t, f'rt{i}', 10))
    spin = spin_nodes(node)
    spin(15.0, until=lambda: len(got) == len(msgs), each=lambda: [p.publish(m) for p, m in zip(pubs, msgs)])
    assert len(got) == len(msgs)
    for i, m in enumerate(msgs):
        assert got[i] == m, type(m).__name__


def test_units_on_every_message_field():
    """Every field has a comment with its [unit]; a comment may go on over the indented comment
    lines that follow the field. A field of a message type (a Header, a SolenoidCommand[]) has
    the units in that message's own fields."""
    for f in (ROOT / 'msg_defs' / 'msg').glob('*.msg'):
        lines = f.read_text().splitlines()
        for i, line in enumerate(lines):
            s = line.strip()
            if not s or s.startswith('#'):
                continue
            assert '#' in s, f'{f.name}: field without a comment: {s}'
            comment = s.split('#', 1)[1]
            for more in lines[i + 1:]:
                if not (more.startswith(' ') and more.strip().startswith('#')):
                    break
                comment += more.strip()[1:]
            nested = s.split()[0].removesuffix('[]').rpartition('/')[2][:1].isupper()  # a message type
            assert '[' in comment or nested or 'string' in s or '=' in s, \
                f'{f.name}: no [unit] in comment: {s}'


def test_colcon_install_puts_executables_where_ros2_run_finds_them(tmp_path):
    ws = tmp_path / 'ws'
    (ws / 'src').mkdir(parents=True)
    src = ws / 'src' / 'hvts_ros'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns('.venv', 'build', 'install', 'log',
                                                              '.git', 'out', '__pycache__',
                                                              'msg_defs', '*.egg-info'))
    env = dict(os.environ)
    colcon = os.path.join(os.path.dirname(sys.executable), 'colcon')
    r = subprocess.run([colcon, 'build', '--packages-select', 'hvts_ros'], cwd=ws, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    probe = (
        'from ament_index_python.packages import get_package_prefix, get_package_share_directory\n'
        'import os\n'
        'prefix = get_package_prefix("hvts_ros")\n'
        'print(prefix)\n'
        'for exe in ("crank_node", "ecu_node", "plant_node", "plant_container", "recorder_node", "hvts"):\n'
        '    p = os.path.join(prefix, "lib", "hvts_ros", exe)\n'
        '    assert os.path.isfile(p) and os.access(p, os.X_OK), p\n'
        'assert os.path.isfile(os.path.join(get_package_share_directory("hvts_ros"), "config", "engine.yaml"))\n'
    )
    env['AMENT_PREFIX_PATH'] = f'{ws / "install" / "hvts_ros"}:{sys.prefix}'
    r = subprocess.run([sys.executable, '-c', probe], env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(ws / 'install' / 'hvts_ros')


@pytest.mark.parametrize('frame_id,valve_id,n', [('', 'cyl1_intake1', 0), ('a', 'cyl12_exhaust2', 3),
                                                  ('map_frame', 'x', 200), ('abcd', 'cyl1_intake12', 1)])
def test_peek_valve_state_reads_what_rclpy_serialized(frame_id, valve_id, n):
    """The observer counts samples from serialized batches: the peek agrees with rclpy's CDR for
    string lengths on every alignment, and refuses what is not CDR."""
    from hvts_msgs.msg import ValveState
    from rclpy.serialization import deserialize_message, serialize_message
    from hvts_ros.cdr import peek_valve_state
    m = ValveState(valve_id=valve_id, first_sample=123456789012, sample_period=1e-4,
                   time=[0.5 + i for i in range(n)], lift=[1e-3] * n)
    m.header.frame_id = frame_id
    raw = serialize_message(m)
    back = deserialize_message(raw, ValveState)
    assert peek_valve_state(raw) == (back.valve_id, back.first_sample, len(back.time)) == (valve_id, 123456789012, n)
    with pytest.raises(ValueError, match='not a CDR'):
        peek_valve_state(b'\x00\x05' + raw[2:])  # (0, 1, 6, 7: CDR, XCDR2)


@pytest.mark.unit
@pytest.mark.parametrize('frame_id', ['', 'a', 'abc', 'map_frame'])
def test_raw_reader_reads_every_field_as_rclpy_deserializes_it(frame_id):
    """cdr.RawReader (the raw subscriptions of the ECU and the observer) gives every field of
    each hvts message as rclpy's deserialization does (strings of every length, so every
    alignment after them; empty and filled sequences), and refuses what is not CDR or is cut short."""
    import array
    import random
    from rclpy.serialization import deserialize_message, serialize_message
    from hvts_ros.cdr import RawReader
    rnd = random.Random(len(frame_id))
    for m in _sample_messages() + [_sample_rail()]:
        m.header.frame_id = frame_id
        m.header.stamp.sec, m.header.stamp.nanosec = rnd.randint(-5, 10**6), rnd.randint(0, 999999999)
        for k, v in m.get_fields_and_field_types().items():  # odd lengths: the next field's alignment moves
            if v == 'string':
                setattr(m, k, 'v' * rnd.randint(0, 9))
        raw = serialize_message(m)
        back, read = deserialize_message(raw, type(m)), RawReader(type(m))(raw)
        assert read.header.stamp == (back.header.stamp.sec, back.header.stamp.nanosec)
        assert read.header.frame_id == frame_id
        for k in m.get_fields_and_field_types():
            if k != 'header':
                want, got = getattr(back, k), getattr(read, k)
                if isinstance(want, array.array):
                    assert isinstance(got, array.array) and got.typecode == want.typecode
                assert (list(got) if not isinstance(got, (str, int, float)) else got) == \
                       (list(want) if not isinstance(want, (str, int, float)) else want), (type(m).__name__, k)
        with pytest.raises(ValueError, match='not a CDR'):
            RawReader(type(m))(b'\x00\x05' + raw[2:])
        with pytest.raises(ValueError, match='cut short'):
            RawReader(type(m))(raw[:len(raw) // 2])


@pytest.mark.unit
def test_one_raw_reader_reads_each_message_of_a_stream_as_rclpy_does():
    """One RawReader over a stream of rail batches (it keeps the string sequence it read last and
    reuses it when the next message's bytes there are the same): the same ids, ids changed in
    one letter (same length), in number, the same again, a rail id of another length before them
    (another alignment), then one cut short inside the ids and one not CDR: each read as rclpy
    deserializes it, the last two refused, and the list handed out is the reader's copy."""
    from rclpy.serialization import deserialize_message, serialize_message
    from hvts_msgs.msg import RailState
    from hvts_ros.cdr import RawReader
    read = RawReader(RailState)
    ids = ['cyl1_intake1', 'cyl1_intake2', 'cyl2_exhaust1']
    stream = [('rail', ids), ('rail', ids), ('rail', ['cyl1_intake1', 'cyl1_intakeX', 'cyl2_exhaust1']),
              ('rail', ids[:2]), ('rail', ids[:2]), ('rail_b', ids[:2]), ('r', ids), ('rail', ids)]
    for rail_id, vids in stream:
        m = _sample_rail()
        m.rail_id, m.valve_ids = rail_id, vids
        raw = serialize_message(m)
        got = read(raw)
        assert (got.rail_id, list(got.valve_ids)) == (rail_id, list(deserialize_message(raw, RailState).valve_ids))
        got.valve_ids.append('mine')  # (the reader's own copy: the next read is not changed by it)
    head = raw.index(b'cyl2_exhaust1')
    with pytest.raises(ValueError, match='cut short'):
        read(raw[:head + 4])
    with pytest.raises(ValueError, match='not a CDR'):
        read(b'\x00\x05' + raw[2:])
    assert list(read(raw).valve_ids) == ids


def _sample_rail():
    from hvts_msgs.msg import RailState
    return RailState(rail_id='rail', valve_ids=['cyl1_intake1', 'c'], first_sample=7, sample_period=1e-4,
                     time=[0.1, 0.2, 0.3], rail_pressure=[1.5e7, 1.49e7, 1.48e7])


def test_log_throttle_lets_one_line_per_key_and_period_through():
    import time as _time
    from hvts_ros.nodes.common import LogThrottle
    th = LogThrottle()
    assert th.due('a', 0.2) and not th.due('a', 0.2)
    assert th.due('b', 0.2)  # another kind of line is not held back
    _time.sleep(0.25)
    assert th.due('a', 0.2)


@pytest.mark.unit
def test_a_plant_status_carries_an_entry_per_valve_and_a_malformed_one_none():
    """One PlantStatus per plant process: entry i of every array is valve_id[i]'s; a message whose
    arrays differ in length (a stray's, a truncated one) gives no entry (whose would it be?)."""
    from hvts_ros.schema import PlantStatusData
    from hvts_ros.wire import status_entries, status_message
    a = PlantStatusData(valve_id='cyl1_intake1', sim_time=0.125, samples_published=12, events_published=3,
                        ecu_epoch=2**64 - 1, last_sequence=7, level=2, message='ERROR: stuck')
    b = PlantStatusData(valve_id='cyl1_exhaust1', sim_time=0.125, missed_deadlines=1)
    m = status_message([a, b])
    assert list(m.valve_id) == ['cyl1_intake1', 'cyl1_exhaust1'] and list(m.sim_time) == [0.125, 0.125]
    assert status_entries(m) == [a, b]
    m.sim_time = [0.125]  # one time for two valves
    assert status_entries(m) == []


@pytest.mark.unit
def test_raw_writer_writes_the_bytes_rclpy_serializes():
    """cdr.RawWriter (the ECU's raw publish of its commands) gives the CDR bytes of rclpy's own
    serialization (but the padding, which rclpy leaves as it finds it and RawWriter zeroes), for
    strings of every length (so every alignment after them), frame ids, stamps and the extremes
    of the integer fields; a value out of its field's range is refused, and so are one value too
    few or too many."""
    import random
    import struct
    from hvts_msgs.msg import CrankState, SolenoidCommand, ValveEvent
    from rclpy.serialization import deserialize_message, serialize_message
    from hvts_ros.cdr import RawWriter
    rnd = random.Random(3)
    for cls in (SolenoidCommand, ValveEvent, CrankState):
        write = RawWriter(cls)
        for i in range(40):
            m = cls()
            m.header.frame_id = 'f' * rnd.randint(0, 5)
            m.header.stamp.sec, m.header.stamp.nanosec = rnd.randint(-2**31, 2**31 - 1), rnd.randint(0, 999999999)
            values = [(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id)]
            for k, v in list(m.get_fields_and_field_types().items())[1:]:
                x = ('v' * rnd.randint(0, 13) if v == 'string' else rnd.random() < 0.5 if v == 'boolean'
                     else rnd.uniform(-1e9, 1e9) if v == 'double'
                     else rnd.choice([0, 2**(8 * struct.calcsize({'uint8': 'B', 'uint32': 'I'}.get(v, 'Q'))) - 1,
                                      rnd.randint(0, 255)]))
                setattr(m, k, x)
                values.append(x)
            ours, theirs = write(*values), serialize_message(m)
            assert len(ours) == len(theirs) and deserialize_message(ours, cls) == m, (cls.__name__, i)
    from rosgraph_msgs.msg import Clock  # a builtin_interfaces/Time field (the crank's clock)
    write = RawWriter(Clock)
    for sec, nanosec in ((0, 0), (-2**31, 999999999), (2**31 - 1, 1), (rnd.randint(0, 2**31 - 1), 123456789)):
        m = Clock()
        m.clock.sec, m.clock.nanosec = sec, nanosec
        assert write((sec, nanosec)) == serialize_message(m), (sec, nanosec)
    with pytest.raises(struct.error):
        RawWriter(SolenoidCommand)((0, 0, ''), 'cyl1_intake1', 256, 0.0, 1, 1, 1, 0.0, 0.0, 0)
    full = [(0, 0, ''), 'cyl1_intake1', 1, 0.0, 1, 1, 1, 0.0, 0.0, 0]
    assert RawWriter(SolenoidCommand)(*full)
    for values in (full[:-1], full + [0]):  # a value too few or too many: refused, not written shifted
        with pytest.raises(ValueError):
            RawWriter(SolenoidCommand)(*values)



@pytest.mark.unit
def test_raw_writer_writes_the_sequences_of_state_and_rail_batches_as_rclpy_serializes_them():
    """cdr.RawWriter's float64[] and string[] (the plants' state batches, a rail's batches): the
    bytes of rclpy's own serialization for sequences of every length from 0 (so every
    alignment after a string and around an empty sequence) and strings of every length: read
    back by rclpy and by cdr.RawReader as what was written, and rclpy's own bytes read by
    cdr.RawReader as the same."""
    import random
    import numpy as np
    from hvts_msgs.msg import RailState, ValveState
    from rclpy.serialization import deserialize_message, serialize_message
    from hvts_ros.cdr import RawReader, RawWriter
    rnd = random.Random(5)
    for cls in (ValveState, RailState):
        write, read = RawWriter(cls), RawReader(cls)
        for i in range(60):
            m = cls()
            m.header.frame_id = 'f' * rnd.randint(0, 3)
            m.header.stamp.sec, m.header.stamp.nanosec = rnd.randint(0, 2**31 - 1), rnd.randint(0, 999999999)
            values = [(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id)]
            for k, v in list(m.get_fields_and_field_types().items())[1:]:
                if v == 'sequence<double>':
                    x = np.array([rnd.uniform(-1e7, 1e7) for _ in range(rnd.choice([0, 1, 2, 3, 50]))])
                    if x.size and rnd.random() < 0.3:
                        x[0] = np.nan
                    setattr(m, k, x.tolist())
                    values.append(x[::-1][::-1] if rnd.random() < 0.5 else x.tolist())
                    continue
                x = (['v' * rnd.randint(0, 13) for _ in range(rnd.randint(0, 4))] if v == 'sequence<string>'
                     else 'v' * rnd.randint(0, 13) if v == 'string' else rnd.uniform(-1.0, 1.0) if v == 'double'
                     else rnd.choice([0, 2**64 - 1, rnd.randint(0, 2**40)]))
                setattr(m, k, x)
                values.append(x)
            # (rclpy leaves its padding unset, and its buffer may run on past the message's end:
            # the bytes are compared as rclpy and RawReader read them)
            ours, theirs = write(*values), serialize_message(m)
            assert len(ours) <= len(theirs), (cls.__name__, i)
            back, r, r_theirs = deserialize_message(ours, cls), read(ours), read(theirs)
            assert back.header == m.header and (r.header.stamp.sec, r.header.stamp.nanosec, r.header.frame_id) \
                == values[0], (cls.__name__, i)
            for (k, v), x in zip(list(m.get_fields_and_field_types().items())[1:], values[1:]):
                for got in (getattr(back, k), getattr(r, k), getattr(r_theirs, k)):
                    if v == 'sequence<double>':
                        np.testing.assert_array_equal(np.asarray(got), np.asarray(x, dtype=float))
                    else:
                        assert (list(got) if v == 'sequence<string>' else got) == x, (cls.__name__, i, k)

def _random_command_array(rnd):
    """A SolenoidCommandArray of 0 to 4 commands with random fields: strings of every length up to
    15 (so every alignment after them), the extremes of the integer fields, random stamps."""
    from hvts_msgs.msg import SolenoidCommand, SolenoidCommandArray
    cmds = []
    for _ in range(rnd.randint(0, 4)):
        c = SolenoidCommand(valve_id='v' * rnd.randint(0, 15), command=rnd.randint(0, 2),
                            execution_time=rnd.uniform(-1e3, 1e3), sequence=rnd.randint(0, 2**64 - 1),
                            ecu_epoch=rnd.randint(0, 2**64 - 1), cycle=rnd.randint(0, 2**64 - 1),
                            target_angle=rnd.random(), target_lift=rnd.random(), supersedes=rnd.randint(0, 9))
        c.header.stamp.sec, c.header.stamp.nanosec = rnd.randint(-2**31, 2**31 - 1), rnd.randint(0, 999999999)
        c.header.frame_id = 'f' * rnd.randint(0, 5)
        cmds.append(c)
    m = SolenoidCommandArray(commands=cmds)
    m.header.frame_id = 'g' * rnd.randint(0, 6)
    m.header.stamp.sec, m.header.stamp.nanosec = rnd.randint(0, 2**31 - 1), rnd.randint(0, 999999999)
    return m


def _random_event_array(rnd):
    """A ValveEventArray of 0 to 4 events with random fields (strings of every length up to 15,
    the extremes of the integer fields, random stamps and floats)."""
    from hvts_msgs.msg import ValveEvent, ValveEventArray
    events = []
    for _ in range(rnd.randint(0, 4)):
        e = ValveEvent()
        for k, v in list(e.get_fields_and_field_types().items())[1:]:
            setattr(e, k, 'v' * rnd.randint(0, 15) if v == 'string' else rnd.uniform(-1e3, 1e3) if v == 'double'
                    else rnd.choice([0, 2**32 - 1 if v == 'uint32' else 2**64 - 1, rnd.randint(0, 255)]))
        e.header.stamp.sec, e.header.stamp.nanosec = rnd.randint(-2**31, 2**31 - 1), rnd.randint(0, 999999999)
        events.append(e)
    m = ValveEventArray(events=events)
    m.header.stamp.sec, m.header.stamp.nanosec = rnd.randint(0, 2**31 - 1), rnd.randint(0, 999999999)
    return m


@pytest.mark.unit
def test_raw_array_writer_writes_what_rclpy_reads_back():
    """cdr.RawArrayWriter (the ECU's raw publish of one cylinder's commands, the plants' of their
    events) gives a SolenoidCommandArray (a ValveEventArray) that rclpy deserializes to the
    message it was written from, with the length of rclpy's own serialization, for 0 to 4
    elements whose strings of every length put each element's 8-byte fields at every alignment;
    it refuses a message of another shape."""
    import operator
    import random
    from hvts_msgs.msg import CrankState, SolenoidCommandArray, ValveEventArray
    from rclpy.serialization import deserialize_message, serialize_message
    from hvts_ros.cdr import RawArrayWriter
    rnd = random.Random(5)
    for cls, random_array, name in ((SolenoidCommandArray, _random_command_array, 'commands'),
                                    (ValveEventArray, _random_event_array, 'events')):
        write = RawArrayWriter(cls)
        fields = None
        for i in range(200):
            m = random_array(rnd)
            items = list(getattr(m, name))
            if fields is None and items:
                fields = operator.attrgetter(*tuple(items[0].get_fields_and_field_types())[1:])
            h = m.header
            ours = write((h.stamp.sec, h.stamp.nanosec, h.frame_id),
                         [((c.header.stamp.sec, c.header.stamp.nanosec, c.header.frame_id), *fields(c))
                          for c in items])
            assert len(ours) == len(serialize_message(m)) and deserialize_message(ours, cls) == m, (cls.__name__, i)
    with pytest.raises(TypeError):
        RawArrayWriter(CrankState)


@pytest.mark.unit
def test_raw_array_reader_reads_what_rclpy_serializes():
    """cdr.RawArrayReader (the plants' raw take of a cylinder's commands) reads every field of every
    command of a SolenoidCommandArray as rclpy serialized it, at every alignment its strings give
    the elements; junk and a message cut anywhere are refused (ValueError)."""
    import random
    from hvts_msgs.msg import SolenoidCommand, SolenoidCommandArray
    from rclpy.serialization import serialize_message
    from hvts_ros.cdr import RawArrayReader
    rnd = random.Random(7)
    read = RawArrayReader(SolenoidCommandArray)
    names = tuple(SolenoidCommand.get_fields_and_field_types())[1:]
    for i in range(200):
        m = _random_command_array(rnd)
        cmds = list(m.commands)
        raw = serialize_message(m)
        got = read(raw)
        assert (got.header.stamp.sec, got.header.stamp.nanosec, got.header.frame_id) == \
            (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id), i
        assert len(got.commands) == len(cmds), i
        for g, c in zip(got.commands, cmds):
            assert (g.header.stamp.sec, g.header.stamp.nanosec, g.header.frame_id) == \
                (c.header.stamp.sec, c.header.stamp.nanosec, c.header.frame_id), i
            assert all(getattr(g, k) == getattr(c, k) for k in names), i
        if cmds:
            for cut in range(4, len(raw) - 1, 7):
                with pytest.raises(ValueError):
                    read(raw[:cut])
    for junk in (b'', b'\x00\x01', b'\x00\x01\x00\x00' + b'\xff' * 40):
        with pytest.raises(ValueError):
            read(junk)
    many = serialize_message(SolenoidCommandArray(commands=[SolenoidCommand(valve_id='cyl1_intake1')] * 65))
    assert len(read(many).commands) == 65
    with pytest.raises(ValueError, match='65 elements, more than the 64 allowed'):
        RawArrayReader(SolenoidCommandArray, 64)(many)


@pytest.mark.unit
def test_the_fast_dds_profile_is_well_formed_xml_with_its_buffers_and_heartbeat():
    """hvts_ros/fastdds_profiles.xml parses as XML by a strict parser (Fast DDS's tinyxml2 lets
    a comment with a double hyphen pass; other tools that read a profile do not), and holds the
    4 MiB socket buffers and the 0.25 s writer heartbeat its comment speaks of."""
    import xml.etree.ElementTree as ET
    from hvts_ros.dds import PROFILES
    ns = {'d': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ET.parse(PROFILES).getroot()
    t = root.find('.//d:transport_descriptor', ns)
    assert t.find('d:type', ns).text == 'UDPv4'
    assert t.find('d:sendBufferSize', ns).text == t.find('d:receiveBufferSize', ns).text == '4194304'
    hb = root.find('.//d:data_writer/d:times/d:heartbeatPeriod', ns)
    assert (hb.find('d:sec', ns).text, hb.find('d:nanosec', ns).text) == ('0', '250000000')
