"""Shared ROS plumbing: QoS profiles, time conversion, declared parameters, a clean main()."""
from __future__ import annotations

import heapq
import math
import struct
import sys
import time
from operator import attrgetter, itemgetter

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..cdr import RawArrayWriter, RawWriter
from ..model.params import ParameterError, prefixed
from ..parameters import check_number
from ..schema import EVENT_FIELDS, MAX_EVENTS_PER_ARRAY
from ..wire import s_to_sec_nanosec, stamp_to_s  # noqa: F401 (stamp_to_s: for the nodes)

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE)



class BatchWriter:
    """A batch message (a std_msgs/Header, head fields, float64[] sample columns: ValveState,
    RailState) as its CDR bytes for a raw publish (cdr.RawWriter: rclpy's message object and its
    conversion cost more), from the stamp [s], the samples (rows, columns) and the head fields'
    values in message order.

        write = BatchWriter(ValveState, ('valve_id', 'first_sample', 'sample_period'), SAMPLE_COLUMN)
        pub.publish(write(stamp, samples, 'cyl1_intake1', 0, 1e-4))

    columns: each float64[] field's column of the samples; head: every other field after the
    header (TypeError when the writer is made if they are not)."""

    def __init__(self, msg_type, head: tuple, columns: dict):
        fields = tuple(msg_type.get_fields_and_field_types())[1:]
        if tuple(k for k in fields if k not in columns) != tuple(head) or not set(columns) <= set(fields):
            raise TypeError(f'BatchWriter({msg_type.__name__}): fields {fields} are not the head {tuple(head)} '
                            f'and the columns {tuple(columns)}')
        self._write = RawWriter(msg_type)
        # per field: its column, or None for the next head value
        self._plan = tuple(columns.get(k) for k in fields)

    def __call__(self, stamp: float, samples, *head) -> bytes:
        cols, values = np.ascontiguousarray(samples.T), iter(head)
        return self._write((*s_to_sec_nanosec(stamp), ''), *[next(values) if c is None else cols[c] for c in self._plan])


def s_to_stamp(t: float, msg_type=None):
    """Seconds -> builtin_interfaces/Time."""
    from builtin_interfaces.msg import Time
    sec, nanosec = s_to_sec_nanosec(t)
    return Time(sec=sec, nanosec=nanosec)


def steady_clock():
    """A steady clock for timers that must fire whatever the ROS time does (a watchdog
    on sim time stops with the clock it watches)."""
    from rclpy.clock import Clock, ClockType
    return Clock(clock_type=ClockType.STEADY_TIME)


def declare(node, name, default, description, lo=None, hi=None, unit='', read_only=False, allowed=None):
    """Declare a parameter with a descriptor (description with unit, and range).

    A start-up value (YAML or -p) of the wrong type or outside the range raises
    ParameterError naming the parameter, the value and `allowed` (default: the type and range),
    instead of rclpy's exception. The nodes declare through declare_param, from the spec.
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    d = ParameterDescriptor(description=f'{description}' + (f' [{unit}]' if unit else '')
                            + (' (read-only: set at start)' if read_only else ''), read_only=read_only)
    if lo is not None and isinstance(default, float):
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
    elif lo is not None and isinstance(default, int) and not isinstance(default, bool):
        d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi))]
    kind = ('true or false' if isinstance(default, bool) else 'an integer' if isinstance(default, int)
            else 'a floating-point number' if isinstance(default, float) else 'a string'
            if isinstance(default, str) else 'a non-empty list' if isinstance(default, (list, tuple))
            else f'a {type(default).__name__}')
    allowed = allowed or kind + (f' in [{lo}, {hi}]' if lo is not None else '') + (f' {unit}' if unit else '')
    try:
        value = node.declare_parameter(name, default, d).value
    except (InvalidParameterTypeException, InvalidParameterValueException):
        given = getattr(node, '_parameter_overrides', {}).get(name)
        raise ParameterError(name, given.value if given is not None else '?', allowed) from None
    if isinstance(value, float) and not math.isfinite(value):
        raise ParameterError(name, value, allowed)
    if value is None:  # e.g. `[]` in a params file: an empty array has no type
        raise ParameterError(name, [] if isinstance(default, (list, tuple)) else None, allowed,
                             'an empty array has no parameter type' if isinstance(default, (list, tuple)) else '')
    return value


def declare_param(node, p, name: str | None = None):
    """Declare the parameter of spec entry p (hvts_ros.parameters.Param) under `name` (default
    its own): descriptor from the spec (description with unit, range, read-only), the start-up
    value checked by p.check (ParameterError naming the parameter, the value and the range).
    An array parameter whose default is empty is declared with its type and may be unset (its
    value then the empty list)."""
    from rclpy.parameter import Parameter
    name = name or p.name
    if isinstance(p.default, list) and not p.default:
        d = ParameterDescriptor(description=p.described(), read_only=p.read_only)
        if p.type == 'int[]' and p.lo is not None:  # (the range of each entry: p.check)
            from rcl_interfaces.msg import IntegerRange
            d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=0)]
        kind = {'str[]': Parameter.Type.STRING_ARRAY, 'int[]': Parameter.Type.INTEGER_ARRAY}.get(
            p.type, Parameter.Type.DOUBLE_ARRAY)
        value = node.declare_parameter(name, kind, d).value
        value = list(value) if value is not None else []
    else:
        value = declare(node, name, p.default, p.description, p.lo, p.hi, p.unit, p.read_only, p.allowed())
    return p.check(value, name)


def declare_all(node, spec: dict) -> dict:
    """declare_param for every entry of spec (name -> Param); returns name -> value."""
    return {name: declare_param(node, p, name) for name, p in spec.items()}


def on_set_check(spec: dict, params) -> str | None:
    """The reason to refuse a set of run-time values (rclpy Parameters) by the spec: the first
    whose value p.check refuses, else None. (Read-only ones rclpy refuses itself.)"""
    for q in params:
        p = spec.get(q.name)
        if p is not None:
            try:
                p.check(q.value)
            except ParameterError as exc:
                return str(exc)
    return None


def declare_model(node, spec: dict, prefix: str) -> dict:
    """The parameters <prefix>.<name> of spec (hvts_ros.parameters: the entries of a model
    parameter set) declared; returns name (without the prefix) -> value, a trace as a tuple."""
    values = declare_all(node, spec)
    return {k[len(prefix) + 1:]: tuple(v) if isinstance(v, list) else v for k, v in values.items()}


def declare_gas_load(node, node_name: str) -> dict:
    """gas_load, cylinders and cylinder.<name> (model.cylinder.CylinderParams), all read-only:
    the cylinder pressure on a plant's valve head is set up at start. PlantCore's arguments."""
    from ..model.cylinder import CylinderParams
    from ..parameters import node_spec
    spec = node_spec(node_name)
    gas_load = declare_param(node, spec['gas_load'])
    cylinders = declare_param(node, spec['cylinders'])
    cylinder = CylinderParams(**declare_model(node, {k: p for k, p in spec.items() if k.startswith('cylinder.')},
                                              'cylinder'))
    if gas_load != 'none':  # checked here, to name the parameters as the node has them
        prefixed('cylinder', lambda: cylinder.replace(combustion=gas_load).validate())
    return dict(gas_load=gas_load, cylinder=cylinder, n_cylinders=cylinders)


def check_range(name, value, lo, hi, unit=''):
    """None if lo <= value <= hi and finite, else the rejection reason (ParameterError's text)."""
    try:
        check_number(name, value, lo, hi, unit)
    except ParameterError as exc:
        return str(exc)
    return None


def result(reason):
    return SetParametersResult(successful=reason is None, reason=reason or '')


def unless_destroyed(node, callback):
    """callback, doing nothing once node is destroyed (node._destroyed, set by its destroy_node): a
    message or a timer event the executor had queued may still come, and the readers, publishers
    and timers it would use are gone (InvalidHandle out of the spin)."""
    def call(*args):
        if not node._destroyed:
            callback(*args)
    return call


class NodeParameters:
    """Follow some parameters of other nodes: read them once each node's parameter service is
    up (asked on a steady 0.5 s timer), then every change on /parameter_events.
    on_values(key, {name: value}) is called with the names among `names` that it got. guard(f):
    the callback the executor calls for f (the owner's: doing nothing once it is destroyed)."""

    def __init__(self, node, keys: dict, names: list, on_values, guard=lambda f: f):
        from rcl_interfaces.msg import ParameterEvent
        from rcl_interfaces.srv import GetParameters
        self.node, self.keys, self.names, self.on_values = node, keys, list(names), on_values
        self.clients = {k: node.create_client(GetParameters, f'{fqn}/get_parameters') for fqn, k in keys.items()}
        self.asked: dict = {}
        self.request = GetParameters.Request(names=self.names)
        node.create_subscription(ParameterEvent, '/parameter_events', guard(self._on_event), 100)
        self.timer = node.create_timer(0.5, guard(self._ask), clock=steady_clock())

    def _ask(self):
        for k, client in self.clients.items():
            if k not in self.asked and client.service_is_ready():
                self.asked[k] = fut = client.call_async(self.request)
                fut.add_done_callback(lambda f, k=k: self._got(k, zip(self.names, f.result().values)))

    def _got(self, k, pairs):
        from rclpy.parameter import parameter_value_to_python
        values = {n: parameter_value_to_python(v) for n, v in pairs if n in self.names}
        values = {n: v for n, v in values.items() if v is not None}  # (not declared there)
        if values:
            self.on_values(k, values)

    def _on_event(self, ev):
        k = self.keys.get(ev.node)
        if k is not None and k in self.asked:
            self._got(k, [(p.name, p.value) for p in (*ev.new_parameters, *ev.changed_parameters)])


class RawInput:
    """The messages of one raw subscription or TakenReaders reader of a node, read by parse (a
    cdr.RawReader, cdr.peek_valve_state, ...) into what its callback takes. A message that parse
    refuses (ValueError or struct.error: not the CDR of its type, or cut short; a stray's or a
    broken peer's) is refused here: counted in `refused`, logged at WARN (the topic, the count and
    the reason) at most once a second, and None returned for it, instead of an exception that
    would end the node's process. It changes nothing else.

        read_crank = RawInput(node, RawReader(CrankState), 'crank_state')
        m = read_crank(raw)          # None: refused
        node.create_subscription(CrankState, 'crank_state', read_crank.to(on_crank), qos, raw=True)
    """

    def __init__(self, node, parse, topic: str):
        self.node, self.parse, self.topic = node, parse, topic
        self.refused = 0
        self._warned = -math.inf

    def __call__(self, raw):
        try:
            return self.parse(raw)
        except (ValueError, struct.error, IndexError, UnicodeDecodeError) as exc:
            self.refused += 1
            now = time.monotonic()
            if now - self._warned >= 1.0:
                self._warned = now
                self.node.get_logger().warning(f'{self.topic}: {self.refused} malformed message(s) refused so far '
                                               f'(not its type\'s CDR): {exc}')
            return None

    def to(self, callback):
        """A raw callback: callback(the message read) for each message, none for one refused."""
        def take(raw):
            m = self(raw)
            if m is not None:
                callback(m)
        return take


def take_newest(sub, read, first):
    """(the newest message, how many came before it): of `first` (the one sub's callback got,
    read) and those sub's reader holds beside it, taken now and read by read (a RawInput: one
    refused is skipped). For a node that acts on the newest state only, as an ECU on its first
    crank state: crank states that piled up while its process started are past, and commands
    timed from them would come late. The executor finds nothing left of those taken here (no
    callback for them)."""
    newest, before = first, 0
    with sub.handle:
        while (m := sub.handle.take_message(sub.msg_type, True)) is not None:
            r = read(m[0])
            if r is not None:
                newest, before = r, before + 1
    return newest, before


class LogThrottle:
    """Throttling of log lines before they reach rclpy's logger, which looks up its caller's
    source line (inspect, realpath) on every call, throttled or not: about 1 ms each, the
    cost of a clock tick when a node that falls behind says so on every tick."""

    def __init__(self):
        self._last: dict = {}

    def due(self, key, period: float) -> bool:
        """True (and the time noted) if the line of this key was last let through period [s]
        of wall time ago or more."""
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < period:
            return False
        self._last[key] = now
        return True


FINAL_ACK_TIMEOUT = 1.0  # how long a stopping process waits for its last messages' acknowledgement [s]


def wait_acked(publishers, timeout: float) -> bool:
    """Wait until every reliable reader of each publisher has acknowledged what it published, for
    at most timeout [s] in all (one deadline, not one per publisher). A reader acknowledges at its
    writer's heartbeat (hvts_ros/fastdds_profiles.xml: every 0.25 s). Returns whether all were."""
    from rclpy.duration import Duration
    end = time.monotonic() + timeout
    ok = True
    for pub in publishers:
        left = end - time.monotonic()
        ok = pub.wait_for_all_acked(Duration(nanoseconds=max(int(left * 1e9), 0))) and ok
    return ok


def make_executor(context=None):
    """rclpy's EventsExecutor (C++, rclpy.experimental): per message it costs a fraction of
    the SingleThreadedExecutor, which rebuilds its wait set from every publisher,
    subscription and QoS event handler each time it takes one message."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def _rclpy_error():
    from rclpy._rclpy_pybind11 import RCLError
    return RCLError


def quiet_garbage_collector():
    """Move every object made at start-up (modules, nodes, the numba dispatchers) out of the
    garbage collector's reach (gc.freeze): a full collection then scans only what the run
    itself makes, not the start-up objects (some 63 000 with rclpy, numpy and the hvts
    modules), whose full scan took 11.8 ms here, two real-time ticks."""
    import gc
    gc.collect()
    gc.freeze()


_ending: list = []       # exit codes asked for by end_process (the first one counts)
_run_node_loop: list = []  # non-empty while run_node spins this process's nodes


def end_process(code: int) -> bool:
    """Ask run_node to end this node process with exit code `code` after the current callback,
    its nodes finished and destroyed as on SIGTERM; False (nothing done) where no run_node loop
    runs (a node in a harness's process)."""
    if not _run_node_loop:
        return False
    _ending.append(code)
    return True


def run_node(factory, args=None):
    """main() body in the style of the ROS 2 demos: init, spin, destroy, try_shutdown.

    factory() returns the node, or a list of nodes that share the process and its
    executor (composition, as plant_container does).

    SIGINT and SIGTERM end the spin loop between two callbacks (a handler of our own
    instead of rclpy's, which shuts the context down at once): each node that has a
    finish() method is then asked to flush what it holds (a plant publishes the samples
    of its last, partial batch and its final status) while the context is still up; the
    process waits up to FINAL_ACK_TIMEOUT in all for the publishers each finish() returns
    to be acknowledged (wait_acked), and only then are the nodes destroyed.

    A ParameterError raised while the nodes are made (bad YAML or --ros-args value) ends
    the process with exit code 2 and one line naming the parameter, the value and the
    allowed range; an exception in a callback is a bug and ends it with its traceback. A node
    that cannot go on (end_process, e.g. a recorder whose disk is full) ends the loop as a
    signal does, and the process with the exit code it asked for.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from rclpy.exceptions import ParameterException
    import re
    name = re.sub(r'(?<!^)(?=[A-Z])', '_', getattr(factory, '__name__', 'node')).lower()
    import signal
    from rclpy.signals import SignalHandlerOptions
    stop = []
    from ..dds import use_profiles
    use_profiles()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, frame: stop.append(signum))
    except Exception as exc:  # e.g. a params file that is not valid YAML
        print(f'{name}: error: {exc}', file=sys.stderr)
        return 2
    nodes = []
    code = 0
    try:
        try:
            made = factory()
        except (ParameterException, ValueError) as exc:  # start-up configuration (ParameterError is one)
            print(f'{name}: error: {exc}', file=sys.stderr)
            rclpy.try_shutdown()
            return 2
        nodes = list(made) if isinstance(made, (list, tuple)) else [made]
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        quiet_garbage_collector()
        # spin_once with a timeout: in this rclpy the EventsExecutor's spin() and a
        # spin_once() without timeout never run the timers
        _run_node_loop.append(True)
        while rclpy.ok() and not stop and not _ending:
            executor.spin_once(timeout_sec=0.1)
        finals = [node.finish() for node in nodes if hasattr(node, 'finish') and rclpy.ok()]
        wait_acked([pub for pubs in finals if pubs for pub in pubs], FINAL_ACK_TIMEOUT)
        if _ending:
            code = _ending[0]
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy_error() as exc:
        if rclpy.ok():
            raise
        # SIGINT/SIGTERM shut the context down while the executor built its wait set:
        # that is an ordinary shutdown, not a failure
        del exc
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


_event_fields = attrgetter(*EVENT_FIELDS)  # a ValveEventData's values in ValveEvent's order


def event_input(node, topic: str) -> RawInput:
    """The parse of topic's valve event arrays as CDR bytes (cdr.RawArrayReader, at most
    MAX_EVENTS_PER_ARRAY events, as PlantReports sends them); bytes that are no ValveEventArray
    are refused and logged (RawInput). The ECU's and the bench observer's."""
    from hvts_msgs.msg import ValveEventArray
    from ..cdr import RawArrayReader
    return RawInput(node, RawArrayReader(ValveEventArray, MAX_EVENTS_PER_ARRAY), topic)


class PlantReports:
    """What the plants of one process report on each crank state: their valve events, in one
    hvts_msgs/ValveEventArray (at most MAX_EVENTS_PER_ARRAY a message; none without events), then
    their statuses, in one PlantStatus (one entry per valve that reports), sent once all `plants`
    of the process have acted on it (or when a newer crank state comes first); a status report
    outside a tick (after a command heard, in lockstep) goes out at once. A process of 16 plants
    sends an event array (none without events; another per MAX_EVENTS_PER_ARRAY more) and a
    status a tick: the lockstep crank's handshake, the ECU and the observers take one message per
    process instead of one per plant or event (930 events a second at 7000 rpm).
    The events go first: a status counts them (events_published), and the lockstep ECU waits
    for the events it announces."""

    def __init__(self, plants: int = 1):
        self.n = max(int(plants), 1)
        self.pub = None         # PlantStatus
        self.events_pub = None  # ValveEventArray
        self._stamp = None      # sim time of the crank state being reported [s]
        self._ticked: set = set()
        self._entries: list = []
        self._events: list = []

    def bind(self, node, status_topic: str, events_topic: str):
        """Publish through node on status_topic and events_topic (the first binding holds)."""
        if self.pub is None:
            from hvts_msgs.msg import PlantStatus, ValveEventArray
            self.pub = node.create_publisher(PlantStatus, status_topic, RELIABLE)
            self.events_pub = node.create_publisher(ValveEventArray, events_topic, RELIABLE)
            # the events as CDR bytes (cdr.RawArrayWriter, a raw publish: rclpy's message objects
            # and their conversion cost more); an event's fields after its header are ValveEventData's
            self._write_events = RawArrayWriter(ValveEventArray)
        return self

    @property
    def publishers(self) -> list:
        return [self.events_pub, self.pub]

    def tick(self, valve_id: str, t: float, status, events=()):
        """A plant has acted on the crank state of sim time t [s]; status: its PlantStatusData
        for it, or None (nothing to report: not joined, or not due); events: its ValveEventData
        of the integration to t, in the order they came."""
        if self._stamp is not None and t != self._stamp:
            self.flush()
        self._stamp = t
        self._ticked.add(valve_id)
        if status is not None:
            self._entries.append(status)
        if events:
            self._events += events
        if len(self._ticked) >= self.n:
            self.flush()

    def now(self, statuses, t: float):
        """The reports of one or more plants at once, in one message (stamped t [s]; None entries
        left out)."""
        entries = [s for s in statuses if s is not None]
        if entries:
            self._send(entries, t)

    def flush(self):
        """Send what the plants have reported on the crank state of the ticks so far."""
        if self._events:
            head = (*s_to_sec_nanosec(self._stamp), '')
            events = [((*s_to_sec_nanosec(e.seating_time), ''), *_event_fields(e)) for e in self._events]
            for i in range(0, len(events), MAX_EVENTS_PER_ARRAY):
                self.events_pub.publish(self._write_events(head, events[i:i + MAX_EVENTS_PER_ARRAY]))
        if self._entries:
            self._send(self._entries, self._stamp)
        self._stamp, self._ticked, self._entries, self._events = None, set(), [], []

    def _send(self, entries, t):
        from ..wire import status_message
        m = status_message(entries)
        m.header.stamp = s_to_stamp(t)
        self.pub.publish(m)


TAKES_SUFFIX = '_takes'  # the node of a TakenReaders: its owner's name and this


class TakenReaders:
    """Raw readers that no executor spins, taken in one go: for a node that needs its messages
    in order but not at once (a recorder, an observer). Their subscriptions belong to a second
    node of the process, <owner's node name><suffix> (default _takes) in the owner's namespace (no parameter
    services, no /rosout; topics resolved by the owner, remaps and all),
    which is never added to an executor: a message wakes no
    one, it waits in its reader's DDS history (the QoS depth given) until take() takes every
    reader's messages, in the order they were received (their DDS reception times). One wake-up
    of the owner's timer then serves every message that came meanwhile, instead of one each: a
    reader costs its owner about half the CPU per message at the engine's rates
    (docs/performance.md)."""

    def __init__(self, owner, suffix: str = TAKES_SUFFIX):
        from rclpy.node import Node
        self.owner = owner
        self.node = Node(owner.get_name() + suffix, namespace=owner.get_namespace(),
                         context=owner.context, use_global_arguments=False, start_parameter_services=False,
                         enable_rosout=False)
        self._readers: list = []  # (subscription, key)

    def add(self, msg_type, topic: str, qos, key):
        """A raw reader of topic, the name resolved as the owner resolves it (its namespace and
        its remaps: `-r valve_events:=...` moves the owner's readers as it does its
        subscriptions); take() names its messages by key. Returns the subscription."""
        sub = self.node.create_subscription(msg_type, self.owner.resolve_topic_name(topic), _never_called, qos,
                                            raw=True)
        self._readers.append((sub, key))
        return sub

    def remove(self, sub) -> None:
        """Destroy the reader sub (add's subscription); what it held and was not taken is dropped."""
        self._readers = [(s, k) for s, k in self._readers if s is not sub]
        self.node.destroy_subscription(sub)

    def take(self) -> list:
        """(reception time [ns, system clock], key, CDR bytes) of every message the readers hold,
        in the order of their reception, one reader's in the order it gives them."""
        each = []
        for sub, key in self._readers:
            h, cls, got = sub.handle, sub.msg_type, []
            with h:
                while (m := h.take_message(cls, True)) is not None:
                    got.append((m[1]['received_timestamp'], key, m[0]))
            if got:
                each.append(got)
        # merged by reception time, each reader's messages in the order it gives them (a reader's
        # history need not be in reception order: it orders the samples of several writers itself)
        return list(heapq.merge(*each, key=itemgetter(0))) if len(each) > 1 else each[0] if each else []

    def destroy(self):
        self.node.destroy_node()


def _never_called(_msg):
    """The callback of a TakenReaders subscription (no executor calls it)."""
