"""`hvts analyze BAG`: valve events, plots and headline figures from a recorded bag.

The bag is read with rosbags' AnyReader, which takes the message definitions from
the bag itself, so no ROS install and no hvts_msgs build is needed to analyse one.

Two sources are combined and cross-checked:
* the plants' own valve events (ValveEvent, in the ValveEventArray messages of valve_events):
  crank angles, peak lift, seating velocity, time-area, supply energy;
* the recorded lift samples (<valve>/state) and crank states (crank_state; topics are
  found by type, under any engine namespace), from which every actuation is measured
  again, independently:
  threshold crossings (linear interpolation between samples) converted to crank
  angle with the crank state in force at that time, peak lift, opening duration (OPEN
  command to 90 % of the target lift), time-area over time and over crank angle.
  The columns `*_from_samples_<unit>` hold those values, so the two can be compared.

Names: a column ends in its unit (`_deg` crank angle in the cycle, 0-720; `_s`, `_m`, `_m_s`,
`_pa`, `_j`, `_m_rad`); `*_time_s` is a sim time (opening_time_s, closing_time_s: the timing
threshold crossed; seating_time_s, open_command_time_s), `*_duration_s` and `*_delay_s` a
time span (opening_duration_s: OPEN command to 90 % of the target lift; closing_duration_s:
CLOSE command to seat contact; opening_delay_s: OPEN command to the threshold), as in
`hvts simulate --summary` and figures.json. The plants' other ValveEvent fields follow under
their message names (SI units, the .msg file).

Outputs (in --out): events.csv (one row per valve and cycle), summary.json,
lift_vs_crank_angle.png, pressures.png, timing_error.png.

Definitions: timing error = actual - commanded angle [deg CA], wrapped to
(-360, 360]; lift error = peak lift - target lift [m]; closing duration = CLOSE command
to seat contact [s]; supply energy = integral of p_s * Q_s dt over the actuation [J].
"worst" figures are taken from cycle `adapted_from_cycle` (2) on, when the ECU's
closed loop has adapted.
"""
from __future__ import annotations

import bisect
import csv
import json
from array import array
import math
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .engine import CYCLE_DEG, crank_angles, wrap_half

ADAPTED_FROM_CYCLE = 2
STATE_FIELDS = ('time', 'lift', 'velocity', 'spool_position', 'p_a', 'p_b', 'p_supply', 'supply_energy')
# the fields of an event are those of hvts_msgs/ValveEvent as the bag defines it (msg_fields):
# the columns of events.csv follow the message without a list kept by hand
# ValveEvent fields that events.csv passes through, named with their unit (counts such as the
# sequences and cavitation_count are [1] and keep their names)
EVENT_COLUMN_UNITS = {'timing_threshold': 'timing_threshold_m', 'min_supply_pressure': 'min_supply_pressure_pa',
                      'ecu_epoch': 'ecu_epoch_ns'}
USED_EVENT_FIELDS = ('valve_id', 'cycle', 'open_command_time', 'close_command_time', 'opening_time',
                     'closing_time', 'seating_time', 'opening_angle', 'closing_angle', 'target_opening_angle',
                     'target_closing_angle', 'target_lift', 'peak_lift', 'peak_velocity', 'seating_velocity',
                     'time_area', 'supply_energy')


@dataclass
class Recording:
    """What a bag holds, as plain arrays (SI units)."""
    events: list = field(default_factory=list)          # dicts of the ValveEvent fields
    samples: dict = field(default_factory=dict)         # valve -> {field: np.ndarray}
    batches: dict = field(default_factory=dict)         # valve -> [(first_sample, n)]
    crank: dict = field(default_factory=dict)           # t, angle, speed, cycle, log_ns, cycle_start,
                                                        # setpoint, acceleration arrays
    commands: list = field(default_factory=list)        # (valve, command, execution_time, log_ns), not superseded
    revised: dict = field(default_factory=dict)         # valve -> its commands that supersede one recorded
    diagnostics: dict = field(default_factory=dict)     # status name -> {key: value} (last one)
    rails: dict = field(default_factory=dict)           # rail id -> {RAIL_FIELDS: np.ndarray, valve_ids}
    counts: dict = field(default_factory=dict)          # topic -> messages
    types: dict = field(default_factory=dict)           # topic -> msgtype
    log_time_clock: str = 'system'
    recovered: list | None = None                       # read_bag of a cut bag: what was recovered
    invalid: list = field(default_factory=list)         # batches left out: what was wrong
    problems: list = field(default_factory=list)        # one line each: what could not be read, what was
                                                        # recovered (hvts analyze warns with them)
    declared: dict = field(default_factory=dict)        # topic -> messages the bag's index says it holds
    namespace: str = '/'                                # the engine's (that of its crank_state)


def msg_fields(msg, names=None):
    """{field: value} of a message (rosbags or rclpy), header left out; names: only those."""
    if names is None:
        if dataclasses.is_dataclass(msg):  # rosbags
            names = [f.name for f in dataclasses.fields(msg)]
        else:  # rclpy
            names = list(msg.get_fields_and_field_types())
        names = [n for n in names if n != 'header' and not n.startswith('_')]
    return {n: _plain(getattr(msg, n)) for n in names}


def _plain(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    return v


def _stamp(h):
    return h.stamp.sec + h.stamp.nanosec * 1e-9


_WANTED = ('hvts_msgs/msg/ValveState', 'hvts_msgs/msg/ValveEventArray', 'hvts_msgs/msg/ValveEvent',
           'hvts_msgs/msg/CrankState',
           'hvts_msgs/msg/SolenoidCommandArray', 'hvts_msgs/msg/SolenoidCommand',  # (the latter: bags of per-valve topics)
           'diagnostic_msgs/msg/DiagnosticArray', 'hvts_msgs/msg/RailState')
RAIL_FIELDS = ('time', 'rail_pressure', 'pump_flow', 'relief_flow', 'pump_energy', 'relief_energy')
# the sampled messages, read into columns (_Columns): msgtype -> (the field naming the source, its columns)
_SAMPLED = {'hvts_msgs/msg/ValveState': ('valve_id', STATE_FIELDS),
            'hvts_msgs/msg/RailState': ('rail_id', RAIL_FIELDS)}


def _rosbag2_opens(path: Path):
    """True if rosbags can open the bag (its metadata, its files' summaries and indexes intact),
    else why not (one line)."""
    from rosbags.highlevel import AnyReader
    try:
        with AnyReader([path]):
            return True
    except Exception as exc:  # rosbags' own errors, YAML's, a file's: any means "not by rosbags"
        return _why(exc)


def _why(exc: BaseException) -> str:
    """An exception in one line: its type and the first line of its message."""
    text = str(exc).strip().splitlines()
    return f'{type(exc).__name__}: {text[0][:200]}' if text else type(exc).__name__


def _read_rosbag2(rec: Recording, path: Path):
    """(topic, msgtype, log_ns, raw, deserialize) of every message of a complete rosbag2 bag."""
    from rosbags.highlevel import AnyReader
    try:
        import yaml
        meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        rec.log_time_clock = (meta.get('custom_data') or {}).get('hvts.log_time_clock', 'system')
    except Exception:
        pass
    with AnyReader([path]) as reader:
        for c in reader.connections:
            rec.types[c.topic] = c.msgtype
            rec.counts[c.topic] = 0
            rec.declared[c.topic] = rec.declared.get(c.topic, 0) + c.msgcount
        for conn, log_ns, raw in reader.messages():
            yield conn.topic, conn.msgtype, log_ns, raw, reader.deserialize


def _summary_channels(f: Path, store, declared: dict) -> tuple[dict, dict]:
    """The schemas and channels of an .mcap file's summary section ({} if it has none: a cut
    file), so that a message whose channel record was in a damaged chunk can still be read; the
    message counts of its statistics added to `declared` (topic -> count)."""
    from mcap.reader import make_reader
    from rosbags.typesys import get_types_from_msg
    try:
        with open(f, 'rb') as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # no summary (cut) or a damaged one: the records themselves then
        return {}, {}
    if summary is None:
        return {}, {}
    for sc in summary.schemas.values():
        if sc.name not in store.types and sc.encoding == 'ros2msg':
            try:
                store.register(get_types_from_msg(sc.data.decode(), sc.name))
            except Exception:
                pass
    channels = {c.id: (c.topic, summary.schemas[c.schema_id].name)
                for c in summary.channels.values() if c.schema_id in summary.schemas}
    if summary.statistics is not None:
        for cid, k in summary.statistics.channel_message_counts.items():
            if cid in channels:
                declared[channels[cid][0]] = declared.get(channels[cid][0], 0) + k
    return dict(summary.schemas), channels


def _recover_mcap(rec: Recording, files):
    """(topic, msgtype, log_ns, raw, deserialize) of every readable message of .mcap files that
    may have been cut short or damaged, read from the start with mcap's non-seeking StreamReader;
    the message definitions come from the files' own schema records (rosbags typestore). A chunk
    that cannot be decompressed or parsed is skipped (what it held, per topic, from the message
    index records after it, in rec.recovered's `lost_chunks`); the file is read on to its end or
    to the first record whose header is broken (`cut`)."""
    from mcap.records import Channel, Chunk, Message, MessageIndex, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    store = get_typestore(Stores.EMPTY)
    rec.log_time_clock = 'unknown'  # the bag's custom data is in the metadata, written at close
    rec.recovered = []
    for f in files:
        size = f.stat().st_size
        if size == 0:
            raise BagError(f"bag '{f}' is invalid: allowed an MCAP file with at least one complete chunk "
                           '(this one is empty: the recorder wrote nothing)')
        schemas, channels = _summary_channels(f, store, rec.declared)
        for topic, msgtype in channels.values():
            rec.types[topic] = msgtype
            rec.counts.setdefault(topic, 0)
        n, complete, cut, lost, unknown = 0, False, None, [], 0

        def inner(r):
            nonlocal n, unknown
            if isinstance(r, Schema):
                schemas[r.id] = r
                if r.name not in store.types and r.encoding == 'ros2msg':
                    store.register(get_types_from_msg(r.data.decode(), r.name))
            elif isinstance(r, Channel):
                channels[r.id] = (r.topic, schemas[r.schema_id].name)
                rec.types[r.topic] = schemas[r.schema_id].name
                rec.counts.setdefault(r.topic, 0)
            elif isinstance(r, Message):
                if r.channel_id not in channels:
                    unknown += 1
                    return None
                n += 1
                topic, msgtype = channels[r.channel_id]
                return topic, msgtype, r.log_time, r.data, store.deserialize_cdr
            elif isinstance(r, Metadata) and r.name == 'rosbag2':
                try:
                    import yaml
                    meta = yaml.safe_load(r.metadata.get('serialized_metadata', '')) or {}
                    rec.log_time_clock = (meta.get('custom_data') or {}).get('hvts.log_time_clock',
                                                                             rec.log_time_clock)
                except Exception:
                    pass
            return None

        with open(f, 'rb') as fh:
            reader = StreamReader(fh, validate_crcs=False, emit_chunks=True, record_size_limit=size)
            at, at_chunk = 8, None  # (the byte of the last chunk read: its message indexes follow it)
            try:
                for r in reader.records:
                    if isinstance(r, Chunk):
                        try:
                            records = breakup_chunk(r)
                            out = [inner(x) for x in records]
                        except Exception as exc:  # a damaged chunk: skipped, the file read on
                            lost.append(dict(byte=at, error=_why(exc), topics={}))
                            out = []
                        for m in out:
                            if m is not None:
                                yield m
                    elif isinstance(r, MessageIndex):
                        if lost and lost[-1]['byte'] == at_chunk:
                            topic = channels.get(r.channel_id, (f'channel {r.channel_id}',))[0]
                            lost[-1]['topics'][topic] = lost[-1]['topics'].get(topic, 0) + len(r.records)
                    else:
                        m = inner(r)
                        if m is not None:
                            yield m
                    if isinstance(r, Chunk):
                        at_chunk = at
                    at = fh.tell()
                complete = True
            except Exception as exc:  # a record cut short, or a broken record header: the end
                cut = f'{_why(exc)} at byte {fh.tell()} of {size}'
        rec.recovered.append(dict(file=str(f), bytes=size, messages=n, complete=complete, cut=cut,
                                  lost_chunks=lost, unknown_channel_messages=unknown))
        for c in lost:
            what = ', '.join(f'{k} messages on {t}' for t, k in sorted(c['topics'].items())) or 'its messages'
            rec.problems.append(f"bag '{f}': the chunk at byte {c['byte']} cannot be read ({c['error']}): "
                                f'skipped, {what} lost; the rest read')
        if unknown:
            rec.problems.append(f"bag '{f}': {unknown} messages on channels whose definition was in a lost "
                                'chunk: left out')
        if n == 0 and not complete:
            raise BagError(f"bag '{f}' is invalid: allowed an MCAP file with at least one complete chunk "
                           f'(no complete message in {size} bytes; {cut})')


class BagError(ValueError):
    """A bag that cannot be read at all (hvts analyze: one line, exit code 2)."""


class _Columns:
    """The sample batches of one topic (a valve's or a rail's state), read message by message
    into plain columns.

    The numbers are kept, not the messages (but the topic's latest): each batch's fields are
    copied into one growing array per field (its capacity doubled when full; the pages not yet
    written take no memory),
    so that an hour of engine time (three million batches) holds its samples once, with no
    small array per batch left between them for the allocator to keep. ``finish()`` gives the
    batches in sim-time order (of their first sample, stable: a plant restarted mid-run counts
    its samples from 0 again) and one array per field in that order; ``latest`` is the batch
    latest in sim time (for what is not a column, e.g. a rail's valve_ids). A batch whose fields
    do not each hold one value per time is left out and described in ``invalid`` (read_bag names
    it in rec.problems, for the engine it reads).
    """
    CAPACITY = 1 << 16  # samples of the first allocation

    def __init__(self, topic: str, fields):
        self.topic = topic
        self.fields = fields
        self.first_time, self.first_sample, self.length = array('d'), array('q'), array('q')
        self._columns = {f: np.empty(self.CAPACITY) for f in fields}
        self._n = 0
        self.latest = None
        self.invalid = None  # the first batch left out: what was wrong with it

    def add(self, m) -> None:
        n = len(m.time)
        if not n:
            return
        values = [getattr(m, f) for f in self.fields]
        wrong = [f'{f} {np.shape(v)}' for f, v in zip(self.fields, values) if np.shape(v) != (n,)]
        if wrong:
            if self.invalid is None:
                self.invalid = (f'the batch from sample {m.first_sample} on {self.topic} is invalid: allowed as '
                                f'many values in every field as its {n} times (shapes: {", ".join(wrong)})')
            return
        t0 = float(m.time[0])
        if self.latest is None or t0 >= self.first_time[self._latest]:  # (>=: of batches with one first
            self.latest, self._latest = m, len(self.first_time)        # time, the last heard: a stable sort)
        self.first_time.append(t0)
        self.first_sample.append(int(m.first_sample))
        self.length.append(n)
        k = self._n
        if k + n > len(self._columns[self.fields[0]]):
            for f in self.fields:  # one field at a time: the old and the new array of one field at once
                a = np.empty(max(2 * len(self._columns[f]), k + n))
                a[:k] = self._columns[f][:k]
                self._columns[f] = a
        for f, v in zip(self.fields, values):
            self._columns[f][k:k + n] = v
        self._n = k + n

    def finish(self) -> tuple[list, dict]:
        """([(first_sample, n)] in sim-time order, {field: samples in that order})."""
        order = np.argsort(np.frombuffer(self.first_time, dtype=float), kind='stable')
        n = np.frombuffer(self.length, dtype=np.int64)
        first = np.frombuffer(self.first_sample, dtype=np.int64)
        batches = [(int(first[i]), int(n[i])) for i in order]
        take = None
        if len(order) and np.any(order != np.arange(len(order))):  # batches that arrived out of order
            lengths = n[order]
            starts = (np.cumsum(n) - n)[order]  # where each batch, in sim-time order, lies in the columns
            take = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths) + np.arange(self._n)
        columns = {}
        for f in self.fields:  # one field at a time, its buffer let go at once
            a = self._columns.pop(f)[:self._n]
            columns[f] = a if take is None else a[take]
        return batches, columns


def read_bag(path, namespace=None, _keep=None) -> Recording:
    """Read an hvts bag (rosbag2, MCAP or sqlite3) into a Recording.

    The topics are found by type, under any engine namespace; a bag that holds several
    engines (CrankState on several topics, e.g. a recorder in the root while another engine
    ran in /engine_b) is read for the engine `namespace` only, which it must then name
    (BagError otherwise): its topics, and its statuses on /diagnostics.

    A rosbag2 folder with metadata.yaml is read with rosbags' AnyReader. A folder
    without metadata.yaml (a recorder killed by SIGKILL, or a power cut), one whose
    metadata.yaml or .mcap rosbags cannot open or read to its end (cut or damaged after the
    fact), or a bare .mcap file is recovered with mcap's non-seeking StreamReader, record by
    record from the start (_recover_mcap): every readable chunk is recovered, a damaged one
    skipped, the chunk being written when the recorder died is lost. rec.recovered then says
    what was read (file, messages, whether the file was complete, where it was cut, the chunks
    lost) and why the recovery was needed (`reason`). A message that cannot be decoded, or a
    sample batch whose fields disagree in length, is left out. Each of these is one line in
    rec.problems, naming the bag, the topic and what was recovered. An empty or unreadable
    file raises BagError.
    """
    path = Path(path)
    reason = None
    if path.is_dir() and (path / 'metadata.yaml').exists():
        opens = _rosbag2_opens(path)
        if opens is True:
            rec = Recording()
            try:
                _take(rec, _read_rosbag2(rec, path), _keep)
                return _finish(rec, path, namespace, _keep)
            except _SourceFailed as exc:
                reason = f'rosbags stopped reading it ({_why(exc.__cause__)})'
        else:
            reason = f'metadata.yaml or its files cannot be opened ({opens})'
    elif path.is_dir():
        reason = 'no metadata.yaml'
    files = [path] if path.is_file() else sorted(path.glob('*.mcap')) if path.is_dir() else []
    if not files:
        raise FileNotFoundError(f"bag '{path}' is invalid: allowed a rosbag2 folder with metadata.yaml, "
                                'or an .mcap file or a folder holding one (recovered without metadata)')
    rec = Recording()
    _take(rec, _recover_mcap(rec, files), _keep)
    for r in rec.recovered:
        r['reason'] = reason or 'a bare .mcap file'
    return _finish(rec, path, namespace, _keep)


class _SourceFailed(Exception):
    """The bag reader itself failed mid-read (the cause: its exception)."""


def _take(rec: Recording, source, _keep) -> None:
    """The messages of `source` into rec (see read_bag)."""
    rec._sampled = sampled = {}  # (msgtype, valve or rail id) -> its batches
    rec._crank = crank = []
    undecodable: dict[str, list] = {}  # topic -> [count, the first error]
    by_seq: dict = {}  # (valve, ecu_epoch, sequence) -> its index in rec.commands
    it = iter(source)
    while True:
        try:
            topic, t, log_ns, raw, deserialize = next(it)
        except StopIteration:
            break
        except BagError:
            raise
        except Exception as exc:
            raise _SourceFailed() from exc
        rec.counts[topic] += 1
        if t not in _WANTED or (_keep is not None and not _keep(topic)):
            continue
        try:
            m = deserialize(raw, t)
            if t in _SAMPLED:
                id_field, fields = _SAMPLED[t]
                key = (t, getattr(m, id_field))
                cols = sampled.get(key)
                if cols is None:
                    cols = sampled[key] = _Columns(topic, fields)
                cols.add(m)
            elif t in ('hvts_msgs/msg/ValveEventArray', 'hvts_msgs/msg/ValveEvent'):
                # (the latter: bags of a plant that sent each event on its own)
                rec.events += [msg_fields(e) for e in (m.events if t == 'hvts_msgs/msg/ValveEventArray' else (m,))]
            elif t == 'hvts_msgs/msg/CrankState':
                crank.append((_stamp(m.header), float(m.angle), float(m.speed), int(m.cycle), log_ns,
                              float(m.cycle_start_time), float(m.speed_setpoint), float(m.acceleration)))
            elif t in ('hvts_msgs/msg/SolenoidCommandArray', 'hvts_msgs/msg/SolenoidCommand'):
                for c in (m.commands if t == 'hvts_msgs/msg/SolenoidCommandArray' else (m,)):  # each valve's
                    sup = int(getattr(c, 'supersedes', 0))
                    if sup:  # a revision of a command recorded: the ECU re-timed it, and it is not drawn
                        i = by_seq.pop((c.valve_id, c.ecu_epoch, sup), None)
                        if i is not None:
                            rec.commands[i] = None
                            rec.revised[c.valve_id] = rec.revised.get(c.valve_id, 0) + 1
                    by_seq[(c.valve_id, c.ecu_epoch, int(c.sequence))] = len(rec.commands)
                    rec.commands.append((c.valve_id, int(c.command), c.execution_time, log_ns))
            else:
                for st in m.status:
                    rec.diagnostics[st.name] = dict({kv.key: kv.value for kv in st.values},
                                                    level=int(st.level), message=st.message)
        except Exception as exc:  # a payload that is no such message (bad CDR)
            u = undecodable.setdefault(topic, [0, _why(exc)])
            u[0] += 1
    rec._undecodable = undecodable
    rec.commands = [c for c in rec.commands if c is not None]  # (the superseded ones out)


def _finish(rec: Recording, path: Path, namespace, _keep) -> Recording:
    """The Recording of what _take read: columns joined, one engine's topics, the problems."""
    sampled, crank = rec.__dict__.pop('_sampled'), rec.__dict__.pop('_crank')
    # a valve or rail with no sample at all (only empty batches) is left out, as one never heard
    for (t, name) in list(sampled):
        cols = sampled.pop((t, name))
        rec.invalid += [(cols.topic, cols.invalid)] if cols.invalid else []
        if not cols.length:
            continue
        batches, columns = cols.finish()
        if t == 'hvts_msgs/msg/ValveState':
            rec.batches[name], rec.samples[name] = batches, columns
        else:
            rec.rails[name] = dict(columns, valve_ids=list(cols.latest.valve_ids))
    if crank:
        a = np.array(crank, dtype=float)
        order = np.argsort(a[:, 0], kind='stable')
        # one contiguous array per field: np.interp and np.searchsorted copy a strided column
        # on every call, which would make the per-event measurement quadratic in the bag's length
        a = np.ascontiguousarray(a[order].T)
        rec.crank = dict(t=a[0], angle=a[1], speed=a[2], cycle=a[3].astype(int),
                         log_ns=a[4], cycle_start=a[5], setpoint=a[6], acceleration=a[7])
    if _keep is not None:
        return rec
    rec = _one_engine(rec, path, namespace)
    # (of the engine read: another engine's messages are not decoded, their faults not its concern)
    undecodable = rec.__dict__.pop('_undecodable')
    head = [f"bag '{path}': {r['reason']}: recovered {r['messages']} messages from {r['file']}, "
            + ('complete file' if r['complete'] else f'cut short ({r["cut"]}); the chunk being written '
                                                     'when the recorder stopped is lost')
            for r in rec.recovered or []]
    rec.problems[:0] = head
    lost = {}
    for r in rec.recovered or []:
        for c in r['lost_chunks']:
            for t, k in c['topics'].items():
                lost[t] = lost.get(t, 0) + k
    for topic, want in sorted(rec.declared.items()):
        missing = want - rec.counts.get(topic, 0) - lost.get(topic, 0)
        if missing > 0 and topic in rec.counts:
            rec.problems.append(f"bag '{path}': {missing} of {want} messages on {topic} that the bag's index "
                                f'lists cannot be read (damaged data): the other {rec.counts[topic]} read')
    for topic, (k, why) in sorted(undecodable.items()):
        rec.problems.append(f"bag '{path}': {k} of {rec.counts[topic]} messages on {topic} cannot be decoded "
                            f'({why}): left out, the other {rec.counts[topic] - k} read')
    for _topic, why in rec.invalid:
        rec.problems.append(f"bag '{path}': {why}: left out")
    if rec.samples:  # (events of a valve whose samples the bag lacks: a stray's, or another engine's)
        strays = [e for e in rec.events if e.get('valve_id') not in rec.samples]
        if strays:
            ids = sorted({repr(e.get('valve_id')) for e in strays})
            rec.events = [e for e in rec.events if e.get('valve_id') in rec.samples]
            rec.problems.append(f"bag '{path}': {len(strays)} valve events name valves with no samples in the "
                                f"bag ({', '.join(ids[:5])}{', ...' if len(ids) > 5 else ''}): left out, the other "
                                f'{len(rec.events)} read')
    return rec


def _namespace(ns: str) -> str:
    """'/a/b/' or 'a/b' -> '/a/b' (schema.engine_namespace's form; analysis imports no hvts_msgs)."""
    return '/' + ns.strip('/')


def _one_engine(rec: Recording, path, namespace) -> Recording:
    """rec, or the bag read again for one engine if it holds several; rec.namespace set."""
    engines = sorted({tp.rpartition('/')[0] or '/' for tp, ty in rec.types.items()
                      if ty == 'hvts_msgs/msg/CrankState'})
    if not engines:  # no crank states: nothing to choose between
        rec.namespace = _namespace(namespace or '/')
        return rec
    ns = _namespace(namespace) if namespace is not None else engines[0] if len(engines) == 1 else None
    if ns not in engines:
        raise BagError(f"namespace {namespace!r} is invalid for bag '{path}': allowed one of {engines} (the "
                       'namespaces of its crank_state topics)' if namespace is not None else
                       f"bag '{path}' holds the engines {engines}: allowed a namespace (--namespace) naming one")
    rec.namespace = ns
    if len(engines) < 2:
        return rec

    def owner(topic):  # the engine of a topic: the longest engine namespace it is under
        under = [e for e in engines if e == '/' or topic.startswith(e + '/')]
        return max(under, key=len) if under else None
    again = read_bag(path, _keep=lambda tp: tp == '/diagnostics' or owner(tp) == ns)
    again.namespace = ns
    return again


def crank_angle(rec: Recording, t):
    """Crank angle [rad, 0..4 pi) at sim time(s) t: the plants' and the ECU's model
    (engine.crank_angles: the ramp at the recorded acceleration toward the set point, from
    the crank state in force)."""
    c = rec.crank
    return crank_angles(t, c['t'], c['angle'], c['speed'], c['acceleration'], c['setpoint'])


def timing_error_deg(ev) -> float:
    """The larger of the opening and the closing timing error of an event (a ValveEvent or the
    dict of its fields) [deg CA], as events.csv's columns wrap them."""
    get = ev.get if isinstance(ev, dict) else lambda k: getattr(ev, k)
    d = math.degrees
    return max(abs(wrap_half(d(get('opening_angle') - get('target_opening_angle')), CYCLE_DEG)),
               abs(wrap_half(d(get('closing_angle') - get('target_closing_angle')), CYCLE_DEG)))


class _Runs:
    """A set of integers as sorted, disjoint, inclusive runs [a, b], at most `cap` of them
    (a run more is not taken: `overflow`)."""

    def __init__(self, cap: int):
        self.runs: list[list[int]] = []
        self.cap = cap
        self.overflow = False

    def __contains__(self, c: int) -> bool:
        i = bisect.bisect_right(self.runs, [c, math.inf]) - 1
        return i >= 0 and self.runs[i][0] <= c <= self.runs[i][1]

    def add(self, c: int) -> None:
        r = self.runs
        i = bisect.bisect_right(r, [c, math.inf])  # runs[:i] start at or before c
        left = i > 0 and r[i - 1][1] >= c - 1
        right = i < len(r) and r[i][0] == c + 1
        if left and r[i - 1][1] >= c:
            return
        if left and right:
            r[i - 1][1] = r[i][1]
            del r[i]
        elif left:
            r[i - 1][1] = c
        elif right:
            r[i][0] = c
        elif len(r) < self.cap:
            r.insert(i, [c, c])
        else:
            self.overflow = True

    def within(self, lo: int, hi: int) -> tuple[int, int | None]:
        """(how many of lo..hi are in the set, the first of them or None)."""
        n, first = 0, None
        for a, b in self.runs:
            a, b = max(a, lo), min(b, hi)
            if a <= b:
                n += b - a + 1
                first = a if first is None else first
        return n, first

    def first_missing(self, lo: int, hi: int) -> int | None:
        c = lo
        for a, b in self.runs:
            if b < c:
                continue
            if a > c:
                break
            c = b + 1
        return c if c <= hi else None


class ActuationTally:
    """Actuations per valve and engine cycle and the worst timing error from cycle
    ADAPTED_FROM_CYCLE on, taken one event at a time (what the bench's observer heard), in memory
    that grows with the gaps in a valve's cycles, not with the run's length: per valve the
    cycles heard and those heard twice, as runs (at most MAX_RUNS each; a valve with more gaps
    is reported as such)."""
    MAX_RUNS = 256

    def __init__(self):
        self.seen: dict[str, _Runs] = {}
        self.twice: dict[str, _Runs] = {}
        self.events = 0
        self.worst_timing_error_deg = None

    def add(self, valve_id: str, cycle: int, timing_error: float = math.nan) -> None:
        self.events += 1
        cycle = int(cycle)
        seen = self.seen.get(valve_id)
        if seen is None:
            seen = self.seen[valve_id] = _Runs(self.MAX_RUNS)
            self.twice[valve_id] = _Runs(self.MAX_RUNS)
        (self.twice[valve_id] if cycle in seen else seen).add(cycle)
        if cycle >= ADAPTED_FROM_CYCLE and math.isfinite(timing_error):
            w = self.worst_timing_error_deg
            self.worst_timing_error_deg = timing_error if w is None else max(w, timing_error)

    def add_event(self, ev) -> None:
        """A ValveEvent (or the dict of its fields)."""
        get = ev.get if isinstance(ev, dict) else lambda k: getattr(ev, k)
        self.add(get('valve_id'), get('cycle'), timing_error_deg(ev))

    def count(self, valve_ids, cycles: int) -> tuple[int, int, list[str]]:
        """(actuations, expected, faults) of valve_ids over the complete cycles 1 .. cycles-2:
        one per valve and cycle."""
        lo, hi = 1, cycles - 2
        total, faults = 0, []
        for vid in valve_ids:
            seen = self.seen.get(vid) or _Runs(0)
            n, _ = seen.within(lo, hi)
            total += n
            if n < hi - lo + 1:
                faults.append(f'{vid} missing in {hi - lo + 1 - n} cycle(s) (first {seen.first_missing(lo, hi)})')
            extra, first = (self.twice.get(vid) or _Runs(0)).within(lo, hi)
            if extra:
                faults.append(f'{vid} twice in {extra} cycle(s) (first {first})')
            if seen.overflow or (vid in self.twice and self.twice[vid].overflow):
                faults.append(f'{vid} heard in more than {self.MAX_RUNS} separate runs of cycles (the count '
                              'covers the runs kept)')
        return total, len(valve_ids) * max(0, hi - lo + 1), faults


def _crossings(t, y, level, v=None):
    """Times where y crosses level upward and downward: on the cubic Hermite interpolant of y and
    its rate v between the two samples that bracket it (Newton's method from the linear
    estimate, kept in the bracket), or linearly without v. The samples carry the velocity: with
    it a crossing inside the cushions' deceleration, where the lift bends within one 100 us
    sample, is found to a small fraction of a sample (the line through the samples missed it by
    5 % of one)."""
    above = y >= level
    i = np.nonzero(above[1:] != above[:-1])[0]
    h = t[i + 1] - t[i]
    y0, y1 = y[i], y[i + 1]
    s = (level - y0) / (y1 - y0)
    if v is not None and len(i):
        m0, m1 = v[i] * h, v[i + 1] * h
        for _ in range(6):
            s2, s3 = s * s, s * s * s
            f = ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * m0 + (3 * s2 - 2 * s3) * y1
                 + (s3 - s2) * m1 - level)
            d = (6 * s2 - 6 * s) * (y0 - y1) + (3 * s2 - 4 * s + 1) * m0 + (3 * s2 - 2 * s) * m1
            step = np.divide(f, d, out=np.zeros_like(f), where=d != 0.0)
            s = np.clip(s - step, 0.0, 1.0)
    tc = t[i] + s * h
    return tc[above[i + 1]], tc[~above[i + 1]]


def _from_samples(rec: Recording, ev: dict) -> dict:
    """Measure one actuation again from the recorded samples."""
    out = dict(opening_time_from_samples_s=math.nan, closing_time_from_samples_s=math.nan,
               opening_angle_from_samples_deg=math.nan, closing_angle_from_samples_deg=math.nan,
               peak_lift_from_samples_m=math.nan, time_area_from_samples_m_s=math.nan,
               crank_angle_area_from_samples_m_rad=math.nan, opening_duration_s=math.nan)
    s = rec.samples.get(ev['valve_id'])
    if s is None or not rec.crank:
        return out
    t, y = s['time'], s['lift']
    lo = np.searchsorted(t, ev['open_command_time'])
    hi = np.searchsorted(t, ev['seating_time'], side='right') + 1
    if hi - lo < 3:
        return out
    tw, yw = t[lo:hi], y[lo:hi]
    vw = s['velocity'][lo:hi] if 'velocity' in s else None
    up, down = _crossings(tw, yw, ev['timing_threshold'], vw)
    if len(up):
        out['opening_time_from_samples_s'] = float(up[0])
        out['opening_angle_from_samples_deg'] = math.degrees(float(crank_angle(rec, up[0])))
    if len(down):
        out['closing_time_from_samples_s'] = float(down[-1])
        out['closing_angle_from_samples_deg'] = math.degrees(float(crank_angle(rec, down[-1])))
    out['peak_lift_from_samples_m'] = float(yw.max())
    yp = np.clip(yw, 0.0, None)
    dt = np.diff(tw)
    out['time_area_from_samples_m_s'] = float(np.sum(0.5 * (yp[1:] + yp[:-1]) * dt))
    w = np.interp(tw, rec.crank['t'], rec.crank['speed'])
    out['crank_angle_area_from_samples_m_rad'] = float(np.sum(0.5 * (yp[1:] * w[1:] + yp[:-1] * w[:-1]) * dt))
    up90, _ = _crossings(tw, yw, 0.9 * ev['target_lift'], vw)
    if len(up90):
        out['opening_duration_s'] = float(up90[0] - ev['open_command_time'])
    return out


def rail_pressure_at(rec: Recording, valve_id: str, t: float) -> float:
    """Pressure of the rail that feeds valve_id at sim time t [Pa] (nan without a rail)."""
    for r in rec.rails.values():
        if valve_id in r['valve_ids'] and len(r['time']) and r['time'][0] <= t <= r['time'][-1]:
            return float(np.interp(t, r['time'], r['rail_pressure']))
    return math.nan


def rail_summary(rec: Recording, rows: list[dict]) -> dict:
    """The rails' lowest pressure and dip (largest minus lowest after cycle 1), and the effect of
    the rail pressure at an OPEN command on the opening delay (OPEN command -> timing threshold):
    the least-squares slope over the events from ADAPTED_FROM_CYCLE on, and the delays' spread."""
    if not rec.rails:
        return dict(min_rail_pressure_pa=None)
    c = rec.crank
    t_from = -math.inf
    if c and (c['cycle'] >= 1).any():
        t_from = float(c['t'][np.argmax(c['cycle'] >= 1)])
    lows, dips = {}, {}
    for rid, r in rec.rails.items():
        p = r['rail_pressure'][r['time'] >= t_from] if (r['time'] >= t_from).any() else r['rail_pressure']
        lows[rid] = float(r['rail_pressure'].min())
        dips[rid] = float(p.max() - p.min())
    ev = [(x['rail_pressure_at_open_pa'], x['opening_delay_s']) for x in rows
          if x['cycle'] >= ADAPTED_FROM_CYCLE and math.isfinite(x['rail_pressure_at_open_pa'])]
    slope = None
    if len(ev) > 2 and np.ptp([e[0] for e in ev]) > 0:
        slope = float(np.polyfit([e[0] for e in ev], [e[1] for e in ev], 1)[0])
    d = [e[1] for e in ev]
    return dict(min_rail_pressure_pa=min(lows.values()), min_rail_pressure_by_rail_pa=lows,
                rail_pressure_dip_pa=max(dips.values()),
                opening_delay_per_rail_pressure_s_per_pa=slope,
                opening_delay_spread_s=float(np.ptp(d)) if d else None)


def event_rows(rec: Recording) -> list[dict]:
    """events.csv's rows: one per event of rec, sorted by valve, cycle and opening time."""
    return [event_row(rec, ev) for ev in sorted(rec.events, key=lambda e: (e['valve_id'], e['cycle'],
                                                                            e['opening_time']))]


def event_row(rec: Recording, ev: dict) -> dict:
    """The row of events.csv of one event (the dict of its ValveEvent fields), measured again
    from rec's samples and rails where it holds them (NaN columns where not)."""
    d = math.degrees
    r = dict(valve_id=ev['valve_id'], cycle=ev['cycle'],
             commanded_opening_deg=d(ev['target_opening_angle']),
             actual_opening_deg=d(ev['opening_angle']),
             opening_error_deg=wrap_half(d(ev['opening_angle'] - ev['target_opening_angle']), CYCLE_DEG),
             commanded_closing_deg=d(ev['target_closing_angle']),
             actual_closing_deg=d(ev['closing_angle']),
             closing_error_deg=wrap_half(d(ev['closing_angle'] - ev['target_closing_angle']), CYCLE_DEG),
             target_lift_m=ev['target_lift'], peak_lift_m=ev['peak_lift'],
             lift_error_m=ev['peak_lift'] - ev['target_lift'],
             opening_delay_s=ev['opening_time'] - ev['open_command_time'],
             closing_duration_s=ev['seating_time'] - ev['close_command_time'],
             peak_velocity_m_s=ev['peak_velocity'], seating_velocity_m_s=ev['seating_velocity'],
             time_area_m_s=ev['time_area'], supply_energy_j=ev['supply_energy'],
             open_command_time_s=ev['open_command_time'], opening_time_s=ev['opening_time'],
             closing_time_s=ev['closing_time'], seating_time_s=ev['seating_time'])
    for k, v in ev.items():  # the message's other fields, by their names with their SI unit
        if k not in USED_EVENT_FIELDS:
            r.setdefault(EVENT_COLUMN_UNITS.get(k, k), v)
    r['rail_pressure_at_open_pa'] = rail_pressure_at(rec, ev['valve_id'], ev['open_command_time'])
    fs = _from_samples(rec, ev)
    r['opening_duration_s'] = fs.pop('opening_duration_s')
    r['crank_angle_area_m_rad'] = fs['crank_angle_area_from_samples_m_rad']
    r.update(fs)
    return r


def _row_timing_error(r) -> float:
    return max(abs(r['opening_error_deg']), abs(r['closing_error_deg']))


def _row_lift_error(r) -> float:
    return abs(r['lift_error_m'])


def _row_seating_velocity(r) -> float:
    return r['seating_velocity_m_s']


class EventStream:
    """events.csv written one event at a time as the events arrive (a bench without a bag), and
    the summary's event figures aggregated as they go, in memory that does not grow with the
    run's length: the row count, the last row of each valve (the bench's table) and the exact
    worst timing error (from ADAPTED_FROM_CYCLE on), seating velocity and lift error, each a
    running maximum (a worst is a maximum: exact in O(1) memory). No median or other quantile
    is kept: no output of the project reports one (one would need a sketch, e.g. P^2 or a
    histogram at a stated resolution). The rows come in arrival order (from a bag they are
    sorted by valve, cycle and opening time), without the columns measured again from samples
    and rails (NaN: a bench without a bag keeps none). A file that cannot be written on (a full
    disk) stops the writing, not the run: `failure` holds the OSError; the figures go on."""

    def __init__(self, path):
        self.path = Path(path)
        self.rows = 0
        self.last: dict[str, dict] = {}  # valve id -> its newest row
        self.failure: OSError | None = None
        self._worst = {'worst_timing_error_deg': None, 'worst_seating_velocity_m_s': None,
                       'worst_lift_error_m': None}
        self.with_cavitation = 0  # actuations with a chamber pressure below cavitation_pressure
        self._file = None
        self._writer = None
        self._empty = Recording()

    def _max(self, key, v):
        if math.isfinite(v):
            w = self._worst[key]
            self._worst[key] = v if w is None else max(w, v)

    def add(self, ev) -> None:
        """One event: a ValveEvent or the dict of its fields."""
        r = event_row(self._empty, ev if isinstance(ev, dict) else msg_fields(ev))
        self.rows += 1
        self.last[r['valve_id']] = r
        if r['cycle'] >= ADAPTED_FROM_CYCLE:
            self._max('worst_timing_error_deg', _row_timing_error(r))
        self._max('worst_seating_velocity_m_s', _row_seating_velocity(r))
        self._max('worst_lift_error_m', _row_lift_error(r))
        self.with_cavitation += 1 if r.get('cavitation_count', 0) > 0 else 0
        if self.failure is not None:
            return
        try:
            if self._writer is None:
                self._file = open(self.path, 'w', newline='')
                self._writer = csv.DictWriter(self._file, fieldnames=list(r))
                self._writer.writeheader()
            self._writer.writerow(r)
        except OSError as exc:
            self.failure = exc
            self._close_quietly()

    def _close_quietly(self):
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except OSError:
                pass

    def close(self) -> None:
        """Flush and close events.csv (an empty file when no event came, as write_csv writes)."""
        if self.failure is not None:
            return
        try:
            if self._file is None:
                self.path.write_text('')
            else:
                f, self._file = self._file, None
                f.close()
        except OSError as exc:
            self.failure = exc

    def summary(self) -> dict:
        """The event figures of summarize(): events and the worsts (None where no event had one)."""
        return dict(events=self.rows, actuations_with_cavitation=self.with_cavitation, **self._worst)


def summarize(rec: Recording, rows: list[dict]) -> dict:
    late = [r for r in rows if r['cycle'] >= ADAPTED_FROM_CYCLE]

    def worst(rs, f):
        vals = [f(r) for r in rs if math.isfinite(f(r))]
        return max(vals) if vals else None

    samples_recorded = sum(len(s['time']) for s in rec.samples.values())
    samples_expected, gaps, restarts = 0, 0, 0
    for b in rec.batches.values():
        # segments: runs of one plant process (first_sample back to 0 = a restart)
        seg_start = b[0][0] if b else 0
        for (f0, n0), (f1, _) in zip(b, b[1:]):
            if f1 == 0 and f0 + n0 != 0:
                restarts += 1
                samples_expected += f0 + n0 - seg_start
                seg_start = 0
            elif f1 != f0 + n0:
                gaps += 1
        if b:
            samples_expected += b[-1][0] + b[-1][1] - seg_start
    rtf = None
    c = rec.crank
    if c and rec.log_time_clock == 'system' and len(c['t']) > 1 and c['log_ns'][-1] > c['log_ns'][0]:
        rtf = float((c['t'][-1] - c['t'][0]) / ((c['log_ns'][-1] - c['log_ns'][0]) * 1e-9))
    # this engine's plants (the bag may hold others'), named as schema.diagnostic_name does
    mine = 'hvts/plant/' if rec.namespace == '/' else f'{rec.namespace.strip("/")}/hvts/plant/'
    missed = [int(v.get('missed_deadlines', 0)) for k, v in rec.diagnostics.items() if k.startswith(mine)]
    return dict(
        valves=len(rec.samples), events=len(rows), cycles=int(c['cycle'][-1]) if c else 0,
        # the engine's sim time at the end (its clock starts at 0, as the bench's sim_time_s), and
        # the span the bag covers (less by the first tick's 5 ms, or a recorder that joined late)
        sim_time_s=float(c['t'][-1]) if c else 0.0,
        recorded_sim_span_s=float(c['t'][-1] - c['t'][0]) if c else 0.0,
        adapted_from_cycle=ADAPTED_FROM_CYCLE,
        worst_timing_error_deg=worst(late, _row_timing_error),
        worst_seating_velocity_m_s=worst(rows, _row_seating_velocity),
        worst_lift_error_m=worst(rows, _row_lift_error),
        # where the paper's no-cavitation assumption fails: actuations with a chamber pressure
        # below cavitation_pressure (ValveEvent cavitation_count)
        actuations_with_cavitation=sum(1 for r in rows if r.get('cavitation_count', 0) > 0),
        real_time_factor=rtf,
        # commands re-timed before they acted (SolenoidCommand supersedes, a speed change), per valve
        commands_revised=dict(sorted(rec.revised.items())),
        missed_deadlines_last_diagnostics=sum(missed) if missed else None,
        samples_recorded=samples_recorded, samples_expected=samples_expected, batch_gaps=gaps,
        plant_restarts=restarts,
        **rail_summary(rec, rows),
        messages=dict(rec.counts))


def plot(rec: Recording, rows: list[dict], out: Path, valve: str | None = None) -> list[Path]:
    """lift_vs_crank_angle.png, pressures.png (of `valve`) and timing_error.png: see plots.py."""
    from . import plots
    return plots.plot(rec, rows, out, valve=valve, adapted_from_cycle=ADAPTED_FROM_CYCLE)


def write_csv(rows, path):
    if not rows:
        Path(path).write_text('')
        return
    with open(path, 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def analyze(bag, out, make_plots=True, valve=None, namespace=None) -> tuple[dict, list[dict]]:
    """Read `bag`, write events.csv, summary.json and the plots into `out`; `valve` selects
    the valve of pressures.png (default: the first intake valve); `namespace` the engine
    of a bag that holds several (read_bag).

    Returns (summary, event rows)."""
    rec, summary, rows = analyze_bag(bag, namespace)
    write_outputs(rec, summary, rows, out, make_plots, valve)
    return summary, rows


def analyze_bag(bag, namespace=None) -> tuple[Recording, dict, list[dict]]:
    """(recording, summary, event rows) of `bag`, nothing written (analyze)."""
    rec = read_bag(bag, namespace)
    if not (rec.events or rec.samples or len(rec.crank.get('t', ()))):
        if not any(t in _WANTED for t in rec.types.values()):
            topics = ', '.join(f'{t} ({rec.types.get(t, "?")})' for t in sorted(rec.counts)[:6]) or 'none'
            raise BagError(f"bag '{bag}' holds no hvts topic, nothing to analyse (its topics: {topics}"
                           f'{" ..." if len(rec.counts) > 6 else ""})')
        raise BagError(f"bag '{bag}' holds nothing to analyse: no valve event, valve state or crank state "
                       'could be read' + (f' ({rec.problems[-1]})' if rec.problems else ''))
    rows = event_rows(rec)
    summary = summarize(rec, rows)
    summary['bag'] = str(bag)
    summary['namespace'] = rec.namespace
    if rec.recovered is not None:  # a cut bag: what read_bag could read of it
        summary['recovered'] = rec.recovered
    summary['problems'] = rec.problems
    return rec, summary, rows


def write_outputs(rec: Recording, summary: dict, rows: list[dict], out, make_plots=True, valve=None) -> None:
    """events.csv, the plots (their paths into summary['plots']) and summary.json into `out`
    (analyze), every OUTPUT_FILES of an earlier analysis there removed first (a plot this one
    does not make is not left beside its tables); OSError if one cannot be written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    write_csv(rows, out / 'events.csv')
    if make_plots:
        summary['plots'] = [str(p) for p in plot(rec, rows, out, valve)]
    (out / 'summary.json').write_text(json.dumps(json_safe(summary), indent=2))


def _output_files():
    from .plots import PLOT_FILES
    return ('events.csv', 'summary.json') + PLOT_FILES


# what an analysis writes into its folder (analyze, bench)
OUTPUT_FILES = _output_files()


def json_safe(v):
    """v with NaN/inf replaced by None, through dicts, lists and tuples (for JSON)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    return v
