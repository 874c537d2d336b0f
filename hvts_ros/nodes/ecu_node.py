"""ecu_node: the ROS adapter of hvts_ros.ecu.EcuCore (timing map, schedule, closed loop,
partial lift, monitors: see there).

Names are relative, in the engine namespace (the node's own; the root by default).
In: crank_state, valve_events (ValveEventArray: each event held on its own), <rail_id>/state
for each of rail_ids (RailState: the rail pressure for the feed-forward; read-only, default
['rail'], the bench's engine rail; [] none; named, not discovered, so that the ECU hears a rail
from its first sample), plant_status (a wake-up only: the events and rail batches are taken,
from readers no executor spins, at each crank state, each plant status (which follows the
events its process published) and each watchdog call), the parameters of each valve's plant node
(<engine>/<valve_id>/plant_node, read once its parameter service is up and followed on
/parameter_events: the feed-forward uses the plant's own ValveParams; the defaults
until then) and <engine>/crank_node's mode and lockstep_timeout (the crank watchdog
outlasts the crank's wait on a silent plant). Out: cyl<N>/solenoid_commands (SolenoidCommandArray: the
commands of one cylinder issued at one crank state in one message, schema.command_topic), /diagnostics
(status hvts/ecu, <engine>/hvts/ecu outside the root: every second and at once on a fault
change), ecu_progress (hvts_msgs/EcuProgress, sent only to a crank in lockstep: after each crank
state acted on and each plant status that brought events in, the commands sent and events taken
in per valve).
An event is held (EcuCore.hold_event) and handed to the core's closed loop by the core's own
rule (EcuCore.take_events_due), so that it learns the same in every hosting. The crank watchdog
and the diagnostics run on a steady clock, so that they fire when the sim time stops.
gas_load, cylinders and cylinder.<name> (nodes/common.py declare_gas_load, the plants' own) give the
feed-forward the cylinder gas loads. These and valves_per_cylinder are read-only; every other
parameter takes effect when set.
"""
from __future__ import annotations

import math
import operator
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hvts_msgs.msg import (CrankState, EcuProgress, PlantStatus, RailState, SolenoidCommand, SolenoidCommandArray,
                           ValveEventArray)
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..ecu import DEFAULT_MAP, EcuCore
from ..parameters import LOOP, MONITOR, node_spec
from ..model.params import ParameterError, ValveParams
from ..schema import (CRANK_STATE_TOPIC, DIAGNOSTICS_TOPIC, PLANT_STATUS_TOPIC, VALVE_EVENTS_TOPIC,
                      command_topic, diagnostic_name, engine_topic, plant_node_name, rail_state_topic)
from ..schema import ECU_PROGRESS_TOPIC
from .common import (CLOCK_QOS, RELIABLE, LogThrottle, NodeParameters, RawInput, TakenReaders, declare_all, declare_gas_load,
                     declare_param, event_input, result, s_to_stamp, stamp_to_s, steady_clock, take_newest,
                     unless_destroyed)
from ..cdr import RawArrayWriter, RawReader
from ..wire import s_to_sec_nanosec


FAULT_DIAG_PERIOD = 0.1  # [s] of wall time: diagnostics sent at once on fault changes at most this often
EVENT_RETRY = 0.001      # [s] of wall time between takes while events a plant status announced are on their way
EVENT_RETRIES = 50       # takes at most after one status (then the watchdog's, every 0.1 s)
COMMAND_OUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=64, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)


CATCH_UP_GAP = 0.5e-3  # [s] of wall time after the crank state before: the first one acted on comes on its own


class EcuNode(Node):
    def __init__(self, **kwargs):
        super().__init__('ecu_node', **kwargs)
        spec = node_spec('ecu_node')
        gas = declare_gas_load(self, 'ecu_node')  # the engine's cylinders and gas loads, as the plants have them
        n_cyl = gas['n_cylinders']
        vpc = declare_param(self, spec['valves_per_cylinder'])
        tmap = {k: list(declare_param(self, spec[k])) for k in DEFAULT_MAP}
        loop = declare_all(self, LOOP)
        mon = declare_all(self, MONITOR)
        self.core = EcuCore(n_cyl, vpc, tmap, declare_param(self, spec['closed_loop']),
                            monitor=mon, gas_load=gas['gas_load'], cylinder=gas['cylinder'], **loop)
        # one topic per cylinder; TRANSIENT_LOCAL: a plant that starts late reads the last commands (plant_node)
        self.topic_of = {v: command_topic(v) for v in self.core.valves}
        self.pubs = {t: self.create_publisher(SolenoidCommandArray, t, COMMAND_OUT_QOS)
                     for t in dict.fromkeys(self.topic_of.values())}
        self.gate = self._gate_counts(spec['start_gate_subscribers'])  # topic -> count ({}: open)
        self._gate_logged = -math.inf
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        # a cylinder's commands as bytes: SolenoidCommand's fields after the header are EcuCommand's, by name
        self._write_commands = RawArrayWriter(SolenoidCommandArray)
        self._command_fields = operator.attrgetter(*tuple(SolenoidCommand.get_fields_and_field_types())[1:])
        self.progress_pub = self.create_publisher(EcuProgress, ECU_PROGRESS_TOPIC, CLOCK_QOS)
        self._throttle = LogThrottle()
        self._destroyed = False
        self.events_in = dict.fromkeys(self.core.valves, 0)  # events taken in per valve
        self.last_stamp = None          # stamp of the last crank state acted on
        # raw takes, read by cdr.RawReader and RawArrayReader (rclpy's typed take costs about 20 us
        # more a message); a malformed one is refused, counted and logged (RawInput)
        read_crank = RawInput(self, RawReader(CrankState), CRANK_STATE_TOPIC)
        self._read_events = event_input(self, VALVE_EVENTS_TOPIC)
        self._read_rail = RawInput(self, RawReader(RailState), 'rail state')
        # the valve events and the rail batches wait in readers no executor spins (a message wakes no
        # one) until a crank state, a plant status or the watchdog comes (_take): the core holds an
        # event until the crank state that may use it and schedules with the rail samples up to two
        # ticks before it, whenever they came in. A plant status says how many events each of its
        # valves has published (_on_status): in lockstep the ECU reports them at once, and takes
        # again every EVENT_RETRY while some are still on their way (another topic: they may come
        # after the status)
        self.events_seen = dict.fromkeys(self.core.valves, 0)  # events read per valve, held or refused
        self._owed: dict = {}   # valve -> (events_published of its newest status, events_seen then)
        self.takes = TakenReaders(self)
        self.takes.add(ValveEventArray, VALVE_EVENTS_TOPIC, RELIABLE, None)  # (key None: the events; a rail's, its id)
        rail_ids = self._rail_ids()
        for rail_id in rail_ids:
            self.takes.add(RailState, rail_state_topic(rail_id), RELIABLE, rail_id)
        read_status = RawInput(self, RawReader(PlantStatus), PLANT_STATUS_TOPIC)
        self.create_subscription(PlantStatus, PLANT_STATUS_TOPIC, read_status.to(self._alive(self._on_status)),
                                 RELIABLE, raw=True)
        if rail_ids:
            self.core.prepare_rails()
        self.core.prepare_speed_limit()  # (speed_beyond_map: 0.4 s of CPU, before the clock)
        self.add_on_set_parameters_callback(self._check)
        self.add_post_set_parameters_callback(self._apply)
        # the plants' parameters, for the feed-forward
        ns = self.get_namespace()
        self.plants = NodeParameters(self, {plant_node_name(v, ns): v for v in self.core.valves},
                                     list(ValveParams.spec()), self._plant_params, self._alive)
        # how long the crank waits on a silent plant in lockstep (the crank watchdog outlasts it)
        self.crank_params = {'mode': 'lockstep', 'lockstep_timeout': 0.0}
        self.crank = NodeParameters(self, {engine_topic(ns, 'crank_node'): 'crank'}, list(self.crank_params),
                                    self._crank_wait, self._alive)
        self.create_timer(0.1, self._alive(self._watchdog), clock=steady_clock())
        self.create_timer(1.0, self._alive(self._diagnostics), clock=steady_clock())
        self._retry = self.create_timer(EVENT_RETRY, self._alive(self._retry_take), clock=steady_clock())
        self._retry.cancel()
        self._retries = 0
        # the crank states last, once the rest is ready: a crank's start gate counts this subscription
        # among those it waits for, so the clock starts only after the preparation above
        self.read_crank, self.crank_states_passed_over, self._crank_heard = read_crank, 0, -math.inf
        self.crank_sub = self.create_subscription(CrankState, CRANK_STATE_TOPIC, read_crank.to(self._alive(self._on_crank)),
                                                  RELIABLE, raw=True)
        self.get_logger().info(f'ECU of {len(self.core.valves)} valves ready (ecu_epoch {self.core.epoch}); '
                               f'waiting for {self.resolve_topic_name(CRANK_STATE_TOPIC)}')

    # what tests and tools read
    faults = property(lambda self: self.core.faults)
    valves = property(lambda self: self.core.valves)
    map = property(lambda self: self.core.map)

    def _check(self, params):
        try:  # (the core's own check, so that what it accepts the apply makes)
            self.core.configure({p.name: p.value for p in params}, apply=False)
        except ParameterError as exc:
            return result(str(exc))
        return result(None)

    def _apply(self, params):
        self.core.configure({p.name: p.value for p in params})

    def _emit(self, out):
        """Publish the commands, one SolenoidCommandArray per cylinder with its valves' commands
        in the order the core gave them, as CDR bytes (cdr.RawArrayWriter, a raw publish: rclpy's
        message objects and their conversion cost more), and handle the fault changes."""
        if out.commands:
            fields, topic_of = self._command_fields, self.topic_of
            by_topic: dict = {}
            stamp, head = None, None  # (the commands of one call share their stamp: converted once)
            for c in out.commands:
                if c.stamp != stamp:
                    stamp, head = c.stamp, (*s_to_sec_nanosec(c.stamp), '')
                by_topic.setdefault(topic_of[c.valve_id], []).append((head, *fields(c)))
            for topic, commands in by_topic.items():
                self.pubs[topic].publish(self._write_commands(commands[0][0], commands))
        self._faults(out.faults)

    def _faults(self, changes):
        """Log each fault raised or cleared (a fault that comes and goes faster is logged once a
        second per valve and kind: rclpy's logger costs about 1 ms a line) and publish the
        diagnostics at once (at most every FAULT_DIAG_PERIOD: the timer sends them each second)."""
        for f in changes:
            if not self._throttle.due((f.kind, f.key, f.message is None), 1.0):
                continue
            if f.message is None:
                self.get_logger().info(f'{f.kind} cleared: {f.key}')
            elif f.level == 2:
                self.get_logger().error(f'{f.kind}: {f.key}: {f.message}')
            else:
                self.get_logger().warning(f'{f.kind}: {f.key}: {f.message}')
        if changes and self._throttle.due('diagnostics', FAULT_DIAG_PERIOD):
            self._diagnostics()

    def _gate_counts(self, p) -> dict:
        """start_gate_subscribers (Param p: one count per cylinder, or []), declared, as command
        topic -> count."""
        counts = declare_param(self, p)
        topics = list(self.pubs)  # (one per cylinder, cyl1 first)
        if counts and len(counts) != len(topics):
            raise ParameterError(p.name, list(counts), f'[] or {len(topics)} integers in [{p.lo}, {p.hi}], one '
                                 'per cylinder (cyl1, cyl2, ...)')
        return {t: n for t, n in zip(topics, counts) if n}

    def _gate_missing(self) -> str | None:
        """What the start gate (start_gate_subscribers) still waits for, None once it is open: each
        cylinder's command topic with its count of subscriptions, so that no command goes out before
        its plants listen (a lockstep crank holds t = 0 until the ECU acts on it; one in real time
        goes on)."""
        short = {t: (n, want) for t, want in self.gate.items() if (n := self.pubs[t].get_subscription_count()) < want}
        if not short:
            self.gate = {}
            self.get_logger().info('start gate open: every command topic has its subscribers')
            return None
        return ', '.join(f'{self.resolve_topic_name(t)} {n} of {want}' for t, (n, want) in short.items())

    def _on_crank(self, msg):
        """A crank state (a CrankState, or its fields as cdr.RawReader reads them). The first one
        acted on is one that came on its own: none waiting behind it in the reader (take_newest),
        and CATCH_UP_GAP or more after the one before (the first this process hears needs only the
        former; the start gate, if set, holds them all until it opens). An ECU that starts while the
        engine runs (one in the place of another) finds the states that came while its process
        started piled up, then hears them in a burst: those are past, and commands timed from them
        would reach the plants late. They are passed over (counted, logged with the first one
        acted on). (A stream of states steadily less than CATCH_UP_GAP apart would hold the first
        act off: a tick of 0.5 ms of wall time, beyond what an ECU in Python keeps up with.)"""
        if self.last_stamp is None:  # (none acted on yet: a state of a backlog is passed over)
            msg, before = take_newest(self.crank_sub, self.read_crank, msg)
            now, last = time.monotonic(), self._crank_heard
            self._crank_heard = now
            if before or now - last < CATCH_UP_GAP:
                self.crank_states_passed_over += 1 + before
                self.core.on_crank_repeat(now)  # (the crank is alive)
                return
        missing = self._gate_missing() if self.gate else None
        if missing:
            self.core.on_crank_repeat(time.monotonic())  # the crank is alive; nothing acted on, nothing sent
            if time.monotonic() - self._gate_logged > 2.0:
                self._gate_logged = time.monotonic()
                self.get_logger().info(f'waiting to act on the crank until the command topics have their '
                                       f'subscribers: {missing}')
            return
        if self.last_stamp is not None and msg.header.stamp == self.last_stamp:
            self.core.on_crank_repeat(time.monotonic())  # sent again: acted on already
            self._take()
            self._progress()
            return
        if self.last_stamp is None and self.crank_states_passed_over:
            self.get_logger().info(f'the first crank state acted on, t = {stamp_to_s(msg.header.stamp):.6g} s, came on '
                                   f'its own: {self.crank_states_passed_over} heard in a burst before it passed over')
        self._take()
        refused = self.core.crank_states_refused
        try:
            self._faults(self.core.take_events_due(stamp_to_s(msg.header.stamp), None if self.last_stamp is None
                                                   else stamp_to_s(self.last_stamp)))
            self._emit(self.core.on_crank(stamp_to_s(msg.header.stamp), msg.angle, msg.speed, msg.speed_setpoint,
                                          msg.cycle, msg.crank_signal, time.monotonic(),
                                          acceleration=msg.acceleration))
        finally:  # lockstep: this crank state has been acted on (a refused one, a stray's, is not
            # the clock: reported, it would hold the lockstep back until the crank sends again)
            if self.core.crank_states_refused == refused:
                self.last_stamp = msg.header.stamp
            self._progress()

    def _rail_ids(self) -> list:
        """rail_ids (read-only): the supply rails to follow. Typed here, not by rclpy: an empty
        list has no ROS type (None from a params file, a byte array from rclpy)."""
        from rcl_interfaces.msg import ParameterDescriptor
        p = node_spec('ecu_node')['rail_ids']
        d = ParameterDescriptor(read_only=True, dynamic_typing=True, description=p.described())
        ids = self.declare_parameter('rail_ids', p.default, d).value
        if ids is None or (not isinstance(ids, str) and hasattr(ids, '__len__') and not len(ids)):
            return []
        if isinstance(ids, str) or not hasattr(ids, '__len__'):
            raise ParameterError('rail_ids', ids, 'a list of rail ids (ROS name tokens), [] for none')
        for i, r in enumerate(ids):
            if not (isinstance(r, str) and r.isidentifier()):
                raise ParameterError(f'rail_ids[{i}]', r, 'a ROS name token (letters, digits, _)')
        return list(ids)

    def _take(self, report: bool = False):
        """The valve events (EcuCore.hold_event) and rail batches (EcuCore.on_rail) received since
        the last take, in the order they came; report: an EcuProgress if an event was taken."""
        taken = 0
        for _, rail_id, raw in self.takes.take():
            m = (self._read_events if rail_id is None else self._read_rail)(raw)
            if m is None:
                continue  # (refused: RawInput)
            if rail_id is not None:
                self.core.on_rail(m.rail_id, m.valve_ids, m.time, m.rail_pressure)
                continue
            for e in m.events:
                if e.valve_id in self.events_seen:
                    self.events_seen[e.valve_id] += 1
                if self.core.hold_event(e):  # (refused at the boundary: not held, not counted)
                    self.events_in[e.valve_id] += 1
                    taken += 1
        if report and taken:
            self._progress()

    def _on_status(self, m):
        """A plant status (PlantStatus read raw): take what came; in lockstep, if a valve of it has
        published more events since its status before than have been read since, they are on
        their way: take again every EVENT_RETRY (at most EVENT_RETRIES times, against a stray's
        or a restarted plant's counts)."""
        self._take(report=True)
        if self.crank_params['mode'] != 'lockstep':
            return
        owed = self._owed
        for vid, published in zip(m.valve_id, m.events_published):
            seen = self.events_seen.get(vid)
            if seen is None:
                continue
            before = owed.get(vid)
            # the events it published since its status before, against those read since then
            owed[vid] = (published, seen) if before is None or published < before[0] else \
                (published, before[1] + (published - before[0]))
        if self._missing():
            self._retries = 0
            self._retry.reset()

    def _missing(self) -> bool:
        """Events a plant status has announced that have not been read yet."""
        return any(self.events_seen[v] < due for v, (_, due) in self._owed.items())

    def _retry_take(self):
        self._take(report=True)
        self._retries += 1
        if not self._missing() or self._retries >= EVENT_RETRIES:
            self._retry.cancel()
            if self._retries >= EVENT_RETRIES:  # (counted as they are now: a stray's or a lost event)
                self._owed.clear()

    def _alive(self, callback):
        """callback, doing nothing once this node is destroyed (common.unless_destroyed: a plant
        status the executor had queued reset a destroyed timer)."""
        return unless_destroyed(self, callback)

    def destroy_node(self):
        self._destroyed = True  # (what the executor had queued comes to nothing: _alive)
        self.takes.destroy()
        return super().destroy_node()

    def _progress(self):
        """EcuProgress for the lockstep crank: the crank state acted on, the commands sent and the
        events taken in per valve."""
        if self.last_stamp is None or self.crank_params['mode'] != 'lockstep' \
                or not self.progress_pub.get_subscription_count():
            return  # only a lockstep crank uses it (a recorder listens to everything)
        m = EcuProgress(ecu_epoch=self.core.epoch, valve_ids=list(self.core.valves),
                        commands_sent=[v.seq for v in self.core.valves.values()],
                        events_received=list(self.events_in.values()),
                        commands_before_run=[self.core.sent_before_run[v] for v in self.core.valves])
        m.header.stamp = Time(sec=self.last_stamp.sec, nanosec=self.last_stamp.nanosec)
        self.progress_pub.publish(m)

    def _watchdog(self):
        self._take(report=True)  # (what came after the last crank state: the clock may have stopped)
        self._emit(self.core.watchdog(time.monotonic()))

    def _diagnostics(self):
        lvl, msg, values = self.core.health()
        ns = self.get_namespace()
        st = DiagnosticStatus(name=diagnostic_name(ns, 'hvts/ecu'), hardware_id=diagnostic_name(ns, 'ecu'),
                              level=bytes([lvl]), message=msg,
                              values=[KeyValue(key=k, value=v) for k, v in values])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = s_to_stamp(max(self.core.last_clock, 0.0))
        self.diag_pub.publish(arr)

    def _crank_wait(self, _key, values):
        self.crank_params.update(values)
        p = self.crank_params
        self.core.crank_wait = float(p['lockstep_timeout']) if p['mode'] == 'lockstep' else 0.0

    def _plant_params(self, vid, values):
        """Feed-forward from a plant's parameters (as read, and on every change)."""
        try:
            self.core.set_valve_params(vid, ValveParams.from_mapping(values, base=self.core.valves[vid].params))
        except (ParameterError, ValueError) as exc:  # a plant that has not all of them declared yet
            self.get_logger().warning(f'{vid}: plant parameters not used for the feed-forward: {exc}')


def main(args=None):
    from .common import run_node
    return run_node(EcuNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
