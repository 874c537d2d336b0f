"""recorder_node: writes the hvts topics into a rosbag2 bag with MCAP storage.

The bag is what `ros2 bag record -s mcap` would write: a folder with
metadata.yaml and one .mcap file, every connection carrying its full message
definition (ros2msg, dependencies included) and its offered QoS, so that
`ros2 bag info` / `ros2 bag play`, Foxglove, PlotJuggler and any MCAP reader
accept it. It is written with the pure-Python `rosbags` library (no rosbag2_py
wheel exists); subscriptions are raw (`raw=True`), so the CDR bytes go into the bag as they
came off the wire, never decoded. The readers are common.TakenReaders (on a second node of the
process, recorder_node_takes, that no executor spins): every TAKE_PERIOD (0.05 s of wall time)
the recorder takes what each reader holds and writes it in the order of its reception (the DDS
reception time of each message), one wake-up for some 90 messages of the 16-valve engine
instead of one each; each reader's history (KEEP_LAST 1000) holds them meanwhile.
Each message goes into the pending chunk by write_message: rosbags' own records, bytes for bytes.

Which topics: `topics` (explicit names) or, if that is empty, every topic of its
engine (under the recorder's namespace, the engine namespace: the whole graph in the
root) and /diagnostics, except `exclude_topics` (by default clock, which
`ros2 bag play --clock` regenerates; plant_status, the per-tick lockstep handshake;
/rosout and /parameter_events). Relative names in both lists are resolved against the
recorder's namespace, as rcl resolves a topic name. The graph is polled every
`discovery_period` seconds (topics, exclude_topics, discovery_period and chunk_period may be set
at run time and apply from the next poll on; bag_path, log_time and compression are
fixed at start); like `ros2 bag record`, a topic is recorded from the
moment its first publisher is discovered. `subscribed_topics()` tells a harness
what is already covered, so that it can start the clock only after that.

Timestamps: `log_time` (read-only) = sim (default): each message is logged at the
sim time of the newest crank state of its engine the recorder has heard (the header stamp of
<engine>/crank_state, read from its CDR bytes: the crank states are recorded anyway, and the
crank's clock carries the same stamps, so the recorder needs no clock subscription), so the
bag's timeline is the engine's and `ros2 bag play --clock` replays it at the engine's pace. A
message's engine is the deepest namespace above its topic that has a crank state (a recorder in
the root that hears two engines keeps one timeline per engine); a topic of none (/diagnostics)
takes the newest crank state heard. A crank state topic that is not recorded (topics,
exclude_topics) is still read for the time. A negative stamp moves nothing. = system: at its
reception time on the system clock (what `ros2 bag record` does without --use-sim-time). The
bag's custom data says which one (`hvts.log_time_clock` = sim | system).

The bag: metadata.yaml with `ros_distro: jazzy`, each topic's offered QoS profiles
(those of its publishers when the topic was discovered, as `ros2 bag record` stores
them, so that `ros2 bag play` offers the same), and MCAP chunks compressed with
zstd (`compression`, read-only: zstd_fast, the default, zstd at level ZSTD_FAST_LEVEL (-5), as
rosbag2's MCAP storage preset of that name; zstd, level 3, the default of the MCAP writers,
about a third smaller and six times the CPU: 3.7 against 0.63 ns a byte on the engine's chunks,
which hold about 11 MB a second at 3000 rpm; or none). A chunk is closed when
it holds 1 MiB of messages or is `chunk_period` seconds of wall time old, and flushed to
the file at once: a recorder killed by SIGKILL leaves a file without summary and
without metadata.yaml, of which `hvts analyze` recovers every complete chunk, so at
most the last chunk_period (1 s) of messages is lost.

Memory: the node fixes glibc's mmap threshold at CHUNK_MMAP_THRESHOLD (pin_mmap_threshold),
so that each chunk's buffers (about 1 MiB and its compressed copy) are mapped and given back
when the chunk is written, instead of growing the heap, whose free memory would grow over a
run. What grows is the MCAP chunk index the summary needs: about 0.4 kB per chunk (one chunk
per MiB of messages or per chunk_period of wall time, whichever comes first).

A write that fails (a full disk, a quota, an I/O error) stops the recording with one ERROR
line that says why and where; the file is cut back to the end of the last chunk written whole
(which gives the space of the chunk cut short back, for the bench's tables), the chunks before
stay, which `hvts analyze` recovers, and a recorder process then ends with exit code
EXIT_WRITE_FAILED (3).

SIGINT and SIGTERM end the node through run_node's handler; finish() and
destroy_node() close the bag, which writes the MCAP summary and metadata.yaml, so
the bag is readable. The node logs one INFO line when it is ready (where, which
topics) and one when it closes the bag.
"""
from __future__ import annotations

import errno
import functools
import importlib
import os
import re
import struct
import sys
import time
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..cdr import CDR_ENCAPSULATIONS
from ..schema import CRANK_STATE_TOPIC, DIAGNOSTICS_TOPIC
from ..parameters import node_spec
from .common import TakenReaders, declare_all

_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
               'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}


TAKE_PERIOD = 0.05  # [s] of wall time between two takes of every reader's messages (_take_all)
# an MCAP message record as rosbags' McapWriter.write writes it: opcode, record length, channel id,
# sequence, log time, publish time (the message's bytes follow)
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')
_OP_MESSAGE = 0x05
_CHUNK_BYTES = 2**20  # [B] a chunk is closed beyond this, as McapWriter.write closes it
ZSTD_FAST_LEVEL = -5  # zstd level of compression = zstd_fast (the MCAP library's CompressionLevel::Fastest)


def write_message(writer, conn, t: int, data) -> int:
    """Message `data` (CDR bytes) of connection conn, log time t [ns], into the pending chunk of
    rosbags' MCAP writer `writer` (open, MCAP storage, no per-message compression): the record and
    the bookkeeping of its Writer.write and McapWriter.write, bytes for bytes
    (test_recording.py compares the files), without their BytesIO and calls per field and the
    Writer's search of its connection list. Returns the pending chunk's size [B]; the caller
    closes the chunk beyond _CHUNK_BYTES, as McapWriter.write does."""
    st = writer.storage
    cid = conn.id
    writer.counts[cid] += 1
    st.channel_stats[cid] += 1
    if t < writer.min_timestamp:
        writer.min_timestamp = t
    if t > writer.max_timestamp:
        writer.max_timestamp = t
    if t < st.message_start_time:
        st.message_start_time = t
    if t > st.message_end_time:
        st.message_end_time = t
    chunk = st.chunk
    if t < chunk.message_start_time:
        chunk.message_start_time = t
    if t > chunk.message_end_time:
        chunk.message_end_time = t
    bio = chunk.bio
    chunk.msgs[cid].append((t, bio.tell()))
    bio.write(_MESSAGE_HEAD.pack(_OP_MESSAGE, _MESSAGE_HEAD.size - 9 + len(data), cid, 0, t, t))
    bio.write(data)
    return bio.tell()


CHUNK_MMAP_THRESHOLD = 128 * 1024  # [B] blocks of this size or more are mapped for themselves
_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter number (malloc.h)


class RecorderError(ValueError):
    pass


def pin_mmap_threshold(size: int = CHUNK_MMAP_THRESHOLD) -> bool:
    """Fix glibc's mmap threshold at size [B] for this process; False where that cannot be done
    (no glibc). Left to itself, glibc raises its threshold to the size of each mapped block freed
    (up to 32 MiB): the chunk buffers would then come from the heap, between long-lived small
    blocks, and the heap would keep their space as free memory that grows over a run (about 5 MB
    more free heap after a hundred chunks, the live blocks flat). Fixed, a block of size or more
    that the heap's free space cannot hold is mapped for itself and unmapped when freed."""
    import ctypes
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt(_M_MMAP_THRESHOLD, int(size)) == 1


def register_type(typestore, msgtype: str):
    """Make `msgtype` ('pkg/msg/Name') and what it depends on known to the rosbags typestore.

    Types missing from the Jazzy store (our hvts_msgs) are read from the installed
    .msg files (ament index share/<pkg>/msg/<Name>.msg).
    """
    from rosbags.typesys import get_types_from_msg
    if msgtype in typestore.types:
        return
    pkg, _, name = msgtype.split('/')
    text = _msg_file(pkg, name).read_text()
    for line in text.splitlines():
        parts = line.split('#', 1)[0].split()
        if len(parts) < 2 or '=' in parts[1]:  # blank, comment or constant (NAME=value)
            continue
        ftype = re.sub(r'(\[.*\]|<=\d+)$', '', parts[0])
        if ftype in _PRIMITIVES or re.match(r'w?string<=', ftype):
            continue
        dep = ftype.split('/')
        register_type(typestore, f'{dep[0]}/msg/{dep[1]}' if len(dep) == 2 else f'{pkg}/msg/{dep[0]}')
    typestore.register(get_types_from_msg(text, msgtype))


def _msg_file(pkg: str, name: str) -> Path:
    """The installed .msg of pkg/msg/name: ament index first, then this interpreter's prefix."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    candidates = []
    try:
        candidates.append(Path(get_package_share_directory(pkg)))
    except (PackageNotFoundError, EnvironmentError, ValueError, KeyError):
        pass
    candidates.append(Path(sys.prefix) / 'share' / pkg)
    for share in candidates:
        f = share / 'msg' / f'{name}.msg'
        if f.exists():
            return f
    raise FileNotFoundError(f'{pkg}/msg/{name}.msg not found in {[str(c) for c in candidates]} '
                            '(is AMENT_PREFIX_PATH set?)')


def message_class(msgtype: str):
    pkg, sub, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{sub}'), name)


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__('recorder_node', **kwargs)
        from rclpy.clock import Clock as RosClock, ClockType
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
        v = declare_all(self, node_spec('recorder_node'))
        path, self.discovery_period, self.chunk_period = v['bag_path'], v['discovery_period'], v['chunk_period']
        self.log_time, self.compression = v['log_time'], v['compression']
        self.topics = self._resolve(v['topics'])
        self.exclude = set(self._resolve(v['exclude_topics']))
        ns = self.get_namespace()
        self.scope = '/' if ns == '/' else ns + '/'  # the engine's topics
        if not path:
            path = time.strftime('hvts_bag_%Y%m%d_%H%M%S')
        self.path = Path(path)
        if self.path.exists():
            raise RecorderError(f"parameter 'bag_path' = '{path}' is invalid: allowed a folder that "
                                'does not exist yet (rosbag2 never overwrites a bag)')
        pin_mmap_threshold()  # (the chunk buffers given back, see the module docstring)
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self.writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if self.compression != 'none':
            self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self.writer.open()
        except OSError as exc:
            raise RecorderError(f"parameter 'bag_path' = '{path}' is invalid: allowed a folder that can "
                                f'be created ({exc.strerror})') from None
        storage = self.writer.storage
        if self.compression == 'zstd_fast':  # (rosbags compresses each chunk with zstd's default level)
            from rosbags.rosbag2.storage_mcap import zstd
            storage.compressor = functools.partial(zstd.compress, level=ZSTD_FAST_LEVEL)
        self._storage, self._chunks_flushed, self._chunk_opened = storage, 0, time.monotonic()
        close = storage.close
        # rosbags names itself as the distro; the bag is Jazzy's (in the file's metadata record too)
        storage.close = lambda version, meta: close(version, meta.replace('ros_distro: rosbags',
                                                                          'ros_distro: jazzy'))
        self.writer.set_custom_data('hvts.log_time_clock', self.log_time)
        self.sim_ns = 0  # newest crank state stamp heard, of any engine [ns]
        self.engine_ns: dict[str, int] = {}  # engine namespace -> its newest crank state stamp [ns]
        self._engines_of: dict[str, tuple] = {}  # topic -> the namespaces above it, deepest first
        self._time_subs = {}  # crank state topics read for the time only (not recorded)
        self.subs = {}
        self.counts: dict[str, int] = {}
        self.errors: dict[str, str] = {}  # topic -> why it cannot be recorded
        self.closed = False
        self.failure = None  # why the bag could not be written on (_fail), once it could not
        self._good_bytes = 0  # the length of the file's whole records: a failed write is cut back to it
        self.dropped = 0     # messages heard after that
        # the readers: taken every TAKE_PERIOD, not one callback per message (TakenReaders)
        self._takes = TakenReaders(self)
        self._discover()
        self.take_timer = self.create_timer(TAKE_PERIOD, self._take_all,
                                            clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.discovery_timer = self.create_timer(self.discovery_period, self._discover,
                                                 clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        which = (', '.join(self.topics) if self.topics else
                 f'every topic under {self.scope} and {DIAGNOSTICS_TOPIC} except '
                 + ', '.join(sorted(self.exclude)))
        self.get_logger().info(f'ready: recording into {self.path} (MCAP, {self.compression} chunks, '
                               f'{self.log_time} log time): {which}, each from its first publisher on')

    def _on_crank_state(self, topic: str, data: bytes):
        """Take the sim time of an engine from its crank state's header stamp (CDR bytes)."""
        if len(data) < 12 or data[1] not in CDR_ENCAPSULATIONS:
            return
        sec, nsec = struct.unpack_from(CDR_ENCAPSULATIONS[data[1]][0] + 'iI', data, 4)
        t = sec * 1_000_000_000 + nsec
        if t >= 0:
            self.engine_ns[topic.rpartition('/')[0] or '/'] = t
            self.sim_ns = max(self.sim_ns, t) if len(self.engine_ns) > 1 else t

    def _sim_time(self, topic: str) -> int:
        above = self._engines_of.get(topic)
        if above is None:
            parts = topic.split('/')[1:-1]
            above = self._engines_of[topic] = tuple('/' + '/'.join(parts[:i]) for i in range(len(parts), -1, -1))
        for ns in above:
            t = self.engine_ns.get(ns)
            if t is not None:
                return t
        return self.sim_ns

    def _on_set(self, params):
        from .common import on_set_check, result
        return result(on_set_check(node_spec('recorder_node'), params))

    def _post_set(self, params):
        """topics and exclude_topics apply from the next graph poll on (topics already recorded
        stay recorded: a bag's connections cannot be removed)."""
        for p in params:
            if p.name == 'topics':
                self.topics = self._resolve(p.value)
            elif p.name == 'exclude_topics':
                self.exclude = set(self._resolve(p.value))
            elif p.name == 'chunk_period':
                self.chunk_period = float(p.value)
            elif p.name == 'discovery_period':
                self.discovery_period = float(p.value)
                self.discovery_timer.timer_period_ns = int(self.discovery_period * 1e9)

    def _resolve(self, names) -> list[str]:
        return [self.resolve_topic_name(n) for n in (names or [])]

    def wanted(self, topic: str) -> bool:
        if self.topics:
            return topic in self.topics
        return (topic.startswith(self.scope) or topic == DIAGNOSTICS_TOPIC) and topic not in self.exclude

    def _discover(self):
        if self.closed:
            return
        for topic, types in self.get_topic_names_and_types():
            crank = self.log_time == 'sim' and topic.rpartition('/')[2] == CRANK_STATE_TOPIC \
                and topic.startswith(self.scope)
            if topic in self.subs or not self.wanted(topic):
                if crank and topic not in self.subs and topic not in self._time_subs:
                    self._time_subs[topic] = self._reader(
                        message_class(types[0]), topic, None, True,
                        QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                   reliability=ReliabilityPolicy.RELIABLE))
                continue
            msgtype = types[0]
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue
            offered = [_bag_qos(p.qos_profile) for p in pubs]
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in pubs)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
            try:
                register_type(self.typestore, msgtype)
                cls = message_class(msgtype)
            except Exception as exc:  # an unknown type is reported, the others still recorded
                self.get_logger().error(f'cannot record {topic} ({msgtype}): {exc}')
                self.errors[topic] = f'{msgtype}: {exc}'
                self.subs[topic] = None
                continue
            conn = self.writer.add_connection(topic, msgtype, typestore=self.typestore,
                                              offered_qos_profiles=offered)
            self.counts[topic] = 0
            # crank: recorded, and its stamps are the engine's sim time
            self.subs[topic] = self._reader(cls, topic, conn, crank, qos)

    def _reader(self, cls, topic: str, conn, crank: bool, qos):
        """A reader of topic, taken by _take_all; conn: its bag connection (None: a crank state read
        for the time only), crank: its stamps are its engine's sim time."""
        return self._takes.add(cls, topic, qos, (topic, conn, crank))

    def _take_all(self):
        """Write every message the readers hold in the order they were received, each crank state
        moving its engine's sim time as it comes: the log times of a callback per message, at one
        wake-up per TAKE_PERIOD."""
        if self.closed:
            return
        write, wrote = self._write, False
        for received, (topic, conn, crank), data in self._takes.take():
            if crank:
                self._on_crank_state(topic, data)
            if conn is not None:
                write(conn, topic, data, received)
                wrote = True
        if wrote and self.failure is None:
            self._chunk_check()

    def _write(self, conn, topic, data: bytes, received: int):
        """One message into the bag (received: its reception time, system clock [ns])."""
        if self.failure is not None:
            self.dropped += 1
            return
        t = self._sim_time(topic) if self.log_time == 'sim' else received
        try:
            size = write_message(self.writer, conn, t, data)
            self.counts[topic] += 1
            if size > _CHUNK_BYTES:
                self._storage.close_chunk()
                self._chunk_check()
        except OSError as exc:  # a full disk, a quota, an I/O error: the bag ends here
            self._fail(exc)

    def _chunk_check(self):
        """Close the pending chunk if it is chunk_period old; flush a chunk closed to the file."""
        st = self._storage
        try:
            if len(st.chunks) == self._chunks_flushed and time.monotonic() - self._chunk_opened > self.chunk_period:
                st.close_chunk()
            if len(st.chunks) != self._chunks_flushed:  # a chunk went to the file
                self._chunks_flushed = len(st.chunks)
                self._chunk_opened = time.monotonic()
                st.bio.flush()
                self._good_bytes = st.bio.tell()  # the file up to here is whole records
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError):
        """A write of the bag failed: recording stops (the messages that come later are counted in
        `dropped`), one ERROR line says why and where (print_failure's form on stderr too, which a
        harness reads), and a recorder process ends with EXIT_WRITE_FAILED once its bag is closed as
        far as it can be; the chunks already in the file stay readable (hvts analyze recovers them)."""
        what = 'the disk is full' if exc.errno in (errno.ENOSPC, errno.EDQUOT) else 'the bag cannot be written'
        self.failure = (f'{what}: writing {self.path} failed ({exc.strerror or exc}) at sim time '
                        f'{self.sim_ns * 1e-9:.3f} s after {sum(self.counts.values())} messages; recording '
                        'stopped, the chunks written before are readable (hvts analyze recovers them)')
        self.get_logger().error(self.failure)
        print(f'{FAILURE_PREFIX}{self.failure}', file=sys.stderr, flush=True)
        try:  # the record cut short goes, which gives its space back, and nothing more is written
            fd = self._storage.bio.fileno()
            os.ftruncate(fd, self._good_bytes)
            os.close(fd)  # (the buffered writer's tail is never flushed after it)
        except OSError:
            pass
        from .common import end_process
        end_process(EXIT_WRITE_FAILED)

    def subscribed_topics(self) -> set[str]:
        return {t for t, s in self.subs.items() if s is not None}

    def finish(self, timeout=None):
        """Close the bag while the context is up (run_node calls this on SIGINT/SIGTERM)."""
        self.close()

    def close(self):
        if not self.closed:
            if self.context.ok():
                self._take_all()  # what the readers still hold
            self.closed = True
            try:
                if self.failure is not None:  # (writing a summary after a record cut short would bury it)
                    raise OSError(errno.EIO, 'the bag stopped at a failed write')
                self.writer.close()
                meta = self.path / 'metadata.yaml'
                tmp = meta.with_suffix('.yaml.tmp')
                tmp.write_text(meta.read_text().replace('ros_distro: rosbags', 'ros_distro: jazzy'))
                tmp.replace(meta)
                text = f'bag closed: {self.path} ({sum(self.counts.values())} messages)'
            except OSError as exc:  # (the summary or metadata.yaml of a bag whose disk is full)
                if self.failure is None:
                    self._fail(exc)
                try:
                    self._storage.bio.close()  # (its buffered tail cannot be written either)
                except OSError:
                    pass
                text = (f'bag left without summary or metadata.yaml: {self.path} ({sum(self.counts.values())} '
                        f'messages recorded, {self.dropped} dropped after the failure)')
            if self.context.ok():
                self.get_logger().info(text)
            else:  # after SIGINT/SIGTERM the context is gone, and /rosout with it
                print(f'[recorder_node] {text}', file=sys.stderr, flush=True)

    def destroy_node(self):
        self.close()
        self._takes.destroy()
        return super().destroy_node()


# a recorder process whose bag could not be written on ends with this exit code, after a line
# FAILURE_PREFIX + the reason on stderr (EngineGraph reports the reason)
EXIT_WRITE_FAILED = 3
FAILURE_PREFIX = 'recorder_node: error: '


def _bag_qos(q):
    """rclpy QoSProfile -> rosbags Qos (the offered_qos_profiles entry of metadata.yaml)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def dur(d):
        ns = max(0, min(d.nanoseconds, 2**63 - 1))  # 2^63 - 1 ns: RMW_DURATION_INFINITE
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)
    return Qos(history=QosHistory(int(q.history)), depth=int(q.depth),
               reliability=QosReliability(int(q.reliability)), durability=QosDurability(int(q.durability)),
               deadline=dur(q.deadline), lifespan=dur(q.lifespan),
               liveliness=QosLiveliness(int(q.liveliness)),
               liveliness_lease_duration=dur(q.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def main(args=None):
    from .common import run_node
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
