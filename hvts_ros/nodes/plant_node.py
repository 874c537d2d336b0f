"""plant_node: the ROS adapter of hvts_ros.plant.PlantCore, one valve (commands, join,
integration, events, faults: see there).

Names: the node is plant_node in the namespace <engine>/<valve_id> (`-r
__ns:=/cyl1_intake1` in the root engine, /engine_a/cyl1_intake1 in engine /engine_a; a
namespace that does not end in the valve id is refused), so one `plant_node:` section of a
params file reaches every plant. Its own topic is the relative `state`, under its node
namespace; the engine's topics are one level up, named from the engine namespace (the
parent of the node's: schema.engine_topic). In: <engine>/crank_state (the time base: one
state per clock tick; a plant does not subscribe to the clock, which halves the messages
it takes per tick) and <engine>/cyl<N>/solenoid_commands (its cylinder's SolenoidCommandArray: it
takes the commands for its own valve, at each crank state while it reports every status_period,
each as it comes while it reports after every tick: LiveCommands). Out: ValveState batches on
<engine>/<valve_id>/state every publish_period of sim time, one ValveEvent per actuation in
the process's ValveEventArray on <engine>/valve_events (one message per process and clock tick
with events), its entry of the process's PlantStatus on <engine>/plant_status (one message per
process: nodes/common.PlantReports) after every clock tick (or every status_period of sim time,
when the crank runs in real time: the events carry their own message),
health on /diagnostics (status hvts/plant/<valve_id>, prefixed with the engine namespace
outside the root; every second of wall time, on a steady clock, and at once on an ERROR).

Every ValveParams field is a parameter (same name, SI units); with the plant settings
(plant.SETTINGS) and `fault` they take effect when set at run time; valve_id, dt (the sample
grid), sample_decimation, start_gate_subscribers and the gas load are read-only
(hvts_ros/parameters.py node_spec('plant_node')). start_gate_subscribers = n:
join the clock only once the state topic has n subscriptions and the event topic n + 1
(the same n and the ECU), and at least start_gate_event_subscribers (an observer of the events
alone), so that a recorder and an observer miss none of its messages.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hvts_msgs.msg import CrankState, SolenoidCommandArray, ValveState
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..engine import parse_valve_id
from ..model.params import ParameterError, ValveParams
from ..model.valve import warm_up
from ..parameters import node_spec
from ..plant import REJECT_REASONS, SETTINGS, PlantCore
from ..schema import (CRANK_STATE_TOPIC, DIAGNOSTICS_TOPIC, ERROR, MAX_COMMANDS_PER_ARRAY,
                      PLANT_STATUS_TOPIC, SAMPLE_COLUMN, VALVE_EVENTS_TOPIC, VALVE_STATE_TOPIC, WARN,
                      command_topic, diagnostic_name, engine_topic, parent_namespace)
from .common import (RELIABLE, BatchWriter, LogThrottle, PlantReports, RawInput, TakenReaders, declare_all, declare_gas_load, declare_param, result,
                     s_to_stamp, stamp_to_s, steady_clock)
from ..cdr import RawArrayReader, RawReader

# solenoid commands: a reader history far deeper than any ECU's burst, so that a flood is
# taken in and its excess refused (rate_limited) and counted, instead of overwritten unseen
# in the reader's history (KEEP_LAST 1000 lost a fifth of 10000 commands sent in 1 s)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
# the ECU's writers keep their last 64 commands for a reader that matches late (TRANSIENT_LOCAL):
# a plant that starts or restarts while the engine runs reads them once, until it joins, so that
# a command sent before its reader matched is not missed (a writer that keeps none, e.g. an ECU
# of your own, does not match this reader, and that is no error)
COMMAND_HISTORY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=64,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)


HISTORY_TAKE_PERIOD = 0.01  # [s] of wall time between two takes of the history readers (and at each crank state)
HISTORY_KEPT_FOR = 1.0      # [s] of wall time a history reader stays once it brings nothing the live reader does not
HISTORY_LOOK_PERIOD = 0.05  # [s] of wall time between two looks at the writers once every plant has joined
LIVE_SUFFIX = '_commands'   # LiveCommands' readers are on the node <plant_node or plant_container>_commands
LIVE_TAKE_PERIOD = 0.05     # [s] of wall time: LiveCommands' readers taken at least this often (the clock may stand)
LIVE_OVERLAP = 1.0          # [s] of wall time a taken reader stays beside the subscription that replaces it, at least
LIVE_KEPT = 4096            # [1] arrays handed over, kept meanwhile to know the other reader's copy of each


class CommandHistory:
    """The readers of the ECU's command history (COMMAND_HISTORY_QOS) for the plants of one
    process: one per cylinder command topic, beside its live reader (COMMAND_QOS).

    A topic gets a history reader once it has a writer that keeps a history (the ECU's) while
    a plant on it waits to join, and again when its live reader matches a new writer (an ECU
    that starts or restarts; looked for at each crank state while a plant waits to join, every
    HISTORY_LOOK_PERIOD once all have): a command sent before the live reader matched its
    writer still reaches its plant (PlantNode.on_history_command; the copy the live reader brings as well is
    a duplicate). The readers are raw readers that no executor spins (TakenReaders), taken at
    each crank state (on_crank) and every HISTORY_TAKE_PERIOD of wall time while one exists,
    and read by cdr.RawArrayReader through RawInput, as the live reader: bytes that are no
    SolenoidCommandArray are refused and logged. A reader is destroyed once, for
    HISTORY_KEPT_FOR, every plant on its topic has joined and the live reader has matched as
    many writers as it: from then on it would hear every live command a second time, a DDS
    delivery and a parse of each command array for nothing. (The readers are on their own
    node because a subscription the EventsExecutor spins cannot be destroyed while it runs:
    with the QoS event handler it holds, that ended the executor with InvalidHandle.)

    live: the topics' LiveCommands (taken at each crank state and destroyed with these);
    groups: topic -> the plants (PlantNode) on it; reports: their PlantReports."""

    def __init__(self, node: Node, live: dict, groups: dict, reports: PlantReports):
        self.node, self.live, self.groups = node, live, groups
        self.callbacks = {t: history_to(g, reports) for t, g in groups.items()}
        self.takes = TakenReaders(node)
        self.readers: dict = {}   # topic -> (subscription, RawInput)
        self.keeping: dict = {}   # topic -> writers that keep a history, as last counted
        self._matched = {t: 0 for t in groups}  # topic -> writers its live reader matched, last seen
        self._quiet: dict = {}    # topic -> monotonic time since which its history reader brings nothing new
        self._next_look, self._waiting = -math.inf, True  # (when to look again; a plant waited at the last look)
        self.timer = node.create_timer(HISTORY_TAKE_PERIOD, self.take, clock=steady_clock())
        self.timer.cancel()

    def on_crank(self) -> None:
        """At each crank state, before the plants take it: take the live readers (LiveCommands.take),
        then the history readers; make and retire these
        at each crank state while a plant waits to join, else every HISTORY_LOOK_PERIOD of wall
        time (the writers' counts are calls into rcl, four a crank state for a container; an
        ECU that restarts meanwhile keeps its last 64 arrays for the reader made after it)."""
        self.live.take()
        now = time.monotonic()
        if self._waiting or now >= self._next_look:
            self._next_look = now + HISTORY_LOOK_PERIOD
            self._look(now)
        if self.readers:
            self.take()

    def _look(self, now: float) -> None:
        self._waiting = False
        for topic, group in self.groups.items():
            n = self.live.publisher_count(topic)
            new_writer, self._matched[topic] = n > self._matched[topic], n
            waiting = not all(p.plant.joined for p in group)
            self._waiting = self._waiting or waiting
            if waiting or (new_writer and topic not in self.readers):
                self.keeping[topic] = sum(
                    1 for i in self.node.get_publishers_info_by_topic(self.node.resolve_topic_name(topic))
                    if i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL)
            reader = self.readers.get(topic)
            if reader is None:
                if (waiting or new_writer) and self.keeping.get(topic):
                    # (made only once such a writer is there: a TRANSIENT_LOCAL reader beside a writer
                    # that keeps none, e.g. an ECU of your own with default QoS, is harmless, but that
                    # writer's rclpy logs 'incompatible QoS ... DURABILITY' for it)
                    self.readers[topic] = (self.takes.add(SolenoidCommandArray, topic, COMMAND_HISTORY_QOS, topic),
                                           command_input(self.node, topic))
                    self.timer.reset()
            elif waiting or new_writer or n < reader[0].get_publisher_count():
                self._quiet.pop(topic, None)
            else:
                self._quiet.setdefault(topic, now)

    def unmatched(self, topic: str) -> int:
        """Writers of topic that keep a history and its history reader has not matched yet."""
        reader = self.readers.get(topic)
        return self.keeping.get(topic, 0) - (reader[0].get_publisher_count() if reader else 0)

    def take(self) -> None:
        """Every command array the history readers hold, to their plants; then the readers that
        have brought nothing new for HISTORY_KEPT_FOR are destroyed."""
        for _, topic, raw in self.takes.take():
            reader = self.readers.get(topic)
            m = reader[1](raw) if reader is not None else None
            if m is not None:
                self.callbacks[topic](m)
        now = time.monotonic()
        for topic in [t for t, since in self._quiet.items() if now - since >= HISTORY_KEPT_FOR]:
            self._retire(topic)
        if not self.readers:
            self.timer.cancel()

    def _retire(self, topic: str) -> None:
        sub, _ = self.readers.pop(topic)
        self._quiet.pop(topic, None)
        self.takes.remove(sub)

    def destroy(self) -> None:
        self.readers.clear()
        self.takes.destroy()
        self.live.destroy()


def command_input(node: Node, topic: str) -> RawInput:
    """The parse of topic's command arrays as CDR bytes (cdr.RawArrayReader, at most
    MAX_COMMANDS_PER_ARRAY commands: rclpy's typed take of each command costs more); bytes that
    are no SolenoidCommandArray are refused and logged (RawInput). The live reader's and the
    history reader's."""
    return RawInput(node, RawArrayReader(SolenoidCommandArray, MAX_COMMANDS_PER_ARRAY), topic)


class LiveCommands:
    """The live readers (COMMAND_QOS, raw: command_input) of the cylinder command topics of one
    process's plants, each array to the plants on its topic (commands_to).

    While every plant on a topic reports only every status_period (> 0: a crank in real time),
    the topic's reader is one that no executor spins (TakenReaders), taken at each crank state
    before the plants act on it (take): the arrays that came before the crank state reach the
    plants, in the order they came, before the integration to it, as a callback each would have
    brought them, without a wake-up and an executor round per array (736 a second at 7000 rpm).
    While a plant on it reports after every tick (status_period 0: the lockstep, whose crank waits
    for the report of the commands a plant has heard, PlantNode.on_command), a subscription's
    callback takes each array as it comes. The taken readers are also taken every
    LIVE_TAKE_PERIOD of wall time that brought no crank state (a clock that stands: what comes
    meanwhile is counted, and refused or kept, as a callback would have).

    A topic whose plant comes to report after every tick (status_period set at run time: follow)
    gets its subscription then, beside its taken reader: an array one of them has brought (the
    same bytes) is not handed over again when the other brings it, so that nothing is counted
    twice, refused or not; the taken reader goes once the subscription has brought an array and
    LIVE_OVERLAP has passed (a writer matches a new reader some time after the reader matched it:
    until then its arrays reach the taken reader alone, so that none is lost). A subscription
    stays once made (one the executor spins, destroyed, can end the spin: CommandHistory's note),
    so a topic goes back to a taken reader only with a new process.

    groups: topic -> the plants (PlantNode) on it; reports: their PlantReports."""

    def __init__(self, node: Node, groups: dict, reports: PlantReports):
        self.node, self.groups = node, groups
        self.callbacks = {t: command_input(node, t).to(commands_to(g, reports)) for t, g in groups.items()}
        self.takes = TakenReaders(node, LIVE_SUFFIX)  # (<node>_takes is CommandHistory's)
        self.taken: dict = {}   # topic -> its reader in takes
        self.prompt: dict = {}  # topic -> its subscription with a callback
        self._both: dict = {}   # topic -> [since (monotonic), the subscription has brought one, bytes handed over]
        self._taken_at = time.monotonic()
        self.timer = node.create_timer(LIVE_TAKE_PERIOD, self._stood, clock=steady_clock())  # (while any is taken)
        for topic in groups:
            self.follow(topic)
        if not self.taken:
            self.timer.cancel()

    def _stood(self) -> None:
        if time.monotonic() - self._taken_at >= LIVE_TAKE_PERIOD:
            self.take()

    def follow(self, topic: str) -> None:
        """The reader of topic that its plants' status_period asks for (the class docstring)."""
        if any(p.plant.settings['status_period'] == 0.0 for p in self.groups[topic]):
            if topic not in self.prompt:
                callback = self.callbacks[topic]
                if topic in self.taken:  # (beside the taken reader until it goes: take)
                    self._both[topic] = [time.monotonic(), False, set()]
                    callback = functools.partial(self._prompt_beside, topic)
                self.prompt[topic] = self.node.create_subscription(
                    SolenoidCommandArray, topic, callback, COMMAND_QOS, raw=True)
        elif topic not in self.prompt and topic not in self.taken:
            self.taken[topic] = self.takes.add(SolenoidCommandArray, topic, COMMAND_QOS, topic)

    def _hand_over(self, topic: str, raw) -> None:
        """raw to topic's plants, unless the other of its two readers has brought it already."""
        both = self._both.get(topic)
        if both is not None:
            if raw in both[2]:
                return
            if len(both[2]) >= LIVE_KEPT:  # (bounded: a writer that never matches the subscription)
                both[2].clear()
            both[2].add(raw)
        self.callbacks[topic](raw)

    def _prompt_beside(self, topic: str, raw) -> None:
        both = self._both.get(topic)
        if both is not None:
            both[1] = True
        self._hand_over(topic, raw)

    def publisher_count(self, topic: str) -> int:
        """The writers topic's live readers have matched."""
        return max(sub.get_publisher_count() for sub in (self.prompt.get(topic), self.taken.get(topic)) if sub)

    def take(self) -> None:
        """The arrays the taken readers hold, to their plants in the order they came (at each crank
        state, before the plants act on it, every LIVE_TAKE_PERIOD without one, and before the
        process stops); a taken reader beside a subscription goes once that has brought an array
        and LIVE_OVERLAP has passed."""
        self._taken_at = time.monotonic()
        if not self.taken:
            return
        for _, topic, raw in self.takes.take():
            self._hand_over(topic, raw)
        now = time.monotonic()
        for topic in [t for t, (since, heard, _) in self._both.items() if heard and now - since >= LIVE_OVERLAP]:
            del self._both[topic]
            self.takes.remove(self.taken.pop(topic))
            if not self.taken:
                self.timer.cancel()

    def destroy(self) -> None:
        self.taken.clear()
        self.takes.destroy()


def commands_to(plants: list, reports: PlantReports):
    """The callback of one cylinder's command topic for the plants of one process on it (a lone
    plant_node: itself; a plant_container: those of its valves in the cylinder): each command to
    its valve's plant (PlantNode.on_command), a command for a valve the process does not host to
    each of them (another valve of the cylinder is another process's; one of another cylinder
    each refuses); then one PlantStatus with the entries of the plants that report now (in
    lockstep)."""
    by_valve = {p.valve_id: p for p in plants}

    def on_commands(msg):
        report = {}
        for c in msg.commands:
            p = by_valve.get(c.valve_id)
            for q in (p,) if p is not None else plants:
                if q.on_command(c):
                    report[q.valve_id] = q
        if report:
            reports.now([q.plant.status_now() for q in report.values()], plants[0].plant.valve.t)
    return on_commands



def history_to(plants: list, reports: PlantReports):
    """The callback of a history reader of one cylinder's command topic (CommandHistory) for
    the plants of one process on it: each command to its valve's plant (PlantNode.on_history;
    another valve's is no plant's here), then one PlantStatus with the entries of the plants
    that took one after their join (in lockstep), as commands_to."""
    by_valve = {p.valve_id: p for p in plants}

    def on_history(msg):
        report = {}
        for c in msg.commands:
            p = by_valve.get(c.valve_id)
            if p is not None and p.on_history_command(c):
                report[p.valve_id] = p
        if report:
            reports.now([q.plant.status_now() for q in report.values()], plants[0].plant.valve.t)
    return on_history


class PlantNode(Node):
    def __init__(self, valve_id: str | None = None, bank_for=None, fanout: bool = False,
                 reports: PlantReports | None = None, **kwargs):
        """bank_for: dt -> an object with member() (model.valve.BankPool or SharedBank), given by
        plant_container so that the valves of one process are integrated together. fanout: the
        container's subscriptions hand this node each crank state (on_crank) and the commands
        of its valve's cylinder (commands_to), instead of subscriptions of its own. reports: the valve
        events and PlantStatus of the process's plants (PlantReports), shared by the plants of one
        process; None: this plant's own."""
        super().__init__('plant_node', **kwargs)
        spec = node_spec('plant_node')
        vid = declare_param(self, replace(spec['valve_id'], default=valve_id or spec['valve_id'].default))
        parse_valve_id(vid)  # a malformed id is named first
        self.gate = declare_param(self, spec['start_gate_subscribers'])
        self.event_gate = declare_param(self, spec['start_gate_event_subscribers'])
        settings = declare_all(self, SETTINGS)
        fault = declare_param(self, spec['fault'])
        decimation = declare_param(self, spec['sample_decimation'])
        params = ValveParams.from_mapping(declare_all(self, {k: spec[k] for k in ValveParams.spec()}))
        gas = declare_gas_load(self, 'plant_node')
        warm_up(params)
        self.plant = PlantCore(vid, params, decimation, fault,
                               bank=bank_for(params.dt) if bank_for else None, **gas, **settings)
        # the namespace once every parameter is checked (PlantCore checks fault): a bad value is named first
        own = self.get_namespace()
        if own.rstrip('/').rpartition('/')[2] != vid:
            raise ParameterError('__ns', own, f'<engine namespace>/{vid}, the valve id last (e.g. -r __ns:=/{vid})',
                                 "a plant's node and topics are under its valve")
        self.engine_ns = ns = parent_namespace(own)
        self.valve_id = vid
        self._warned = 0.0  # monotonic time of the last rejection WARN [s]
        self._throttle = LogThrottle()
        self.state_pub = self.create_publisher(ValveState, VALVE_STATE_TOPIC, RELIABLE)
        self._write_state = BatchWriter(ValveState, ('valve_id', 'first_sample', 'sample_period'), SAMPLE_COLUMN)
        # the process's events and statuses (a container's are bound to its own node already)
        self.reports = (reports or PlantReports(1)).bind(self, engine_topic(ns, PLANT_STATUS_TOPIC),
                                                       engine_topic(ns, VALVE_EVENTS_TOPIC))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.history = None  # a lone plant's reader of the command history (a container has its own: fan_out)
        self.live = None     # a lone plant's live command reader (LiveCommands; a container's: fan_out)
        self._command_topic = engine_topic(ns, command_topic(vid))
        self.live_topic = self._command_topic  # (its topic among the live readers' topics)
        if not fanout:
            self.live = LiveCommands(self, {self._command_topic: [self]}, self.reports)
            self.history = CommandHistory(self, self.live, {self._command_topic: [self]}, self.reports)
        if not fanout:
            # (a raw take: rclpy's typed one costs about 20 us more; a malformed one refused: RawInput)
            read_crank = RawInput(self, RawReader(CrankState), engine_topic(ns, CRANK_STATE_TOPIC))
            self.create_subscription(CrankState, engine_topic(ns, CRANK_STATE_TOPIC),
                                     read_crank.to(self.on_crank), RELIABLE, raw=True)
        self.add_on_set_parameters_callback(self._check)
        self.add_post_set_parameters_callback(self._apply)
        self.create_timer(1.0, self.diagnostics, clock=steady_clock())
        self.get_logger().info(f'{vid}: plant ready; waiting for {engine_topic(ns, CRANK_STATE_TOPIC)}')

    def _log(self, level, text, throttle=0.0):
        if throttle and not self._throttle.due((level, text[:40]), throttle):  # (per message kind)
            return
        log = self.get_logger()
        if level == ERROR:
            log.error(text)
        elif level == WARN:
            log.warning(text)
        else:
            log.info(text)

    def on_command(self, c) -> bool:
        """One command of a SolenoidCommandArray (PlantCore.on_command); True if the plant
        reports its status for it now: in lockstep (status_period 0) the crank waits until the
        plant has heard every command the ECU sent for the tick, and hears it from that report
        rather than after the next crank state."""
        why = self.plant.on_command(c, stamp_to_s(c.header.stamp))
        if why in ('other_valve', 'duplicate'):  # (a duplicate: reported when its first copy came, via the history)
            return False
        if why in REJECT_REASONS:
            now = time.monotonic()
            if now - self._warned < 1.0:  # throttled before formatting: a flood costs no log work
                return False
            self._warned = now
            self.get_logger().warning(f'{self.valve_id}: command rejected ({why}): valve_id {c.valve_id!r}, '
                                      f'command {c.command}, execution_time {c.execution_time!r}, sequence '
                                      f'{c.sequence}, ecu_epoch {c.ecu_epoch}; {self.plant.message()}')
            if why == 'rate_limited':
                return False
        return self.plant.settings['status_period'] == 0.0

    def on_history_command(self, c) -> bool:
        """One command of the ECU's command history (PlantCore.on_history); True if the plant
        took it after its join and reports its status for it now (in lockstep, as on_command)."""
        return (self.plant.on_history(c, stamp_to_s(c.header.stamp)) is None  # (another valve's: 'not_ours')
                and self.plant.settings['status_period'] == 0.0)

    def _gate(self):
        n = self.gate
        ne = max(self.event_gate, n + 1 if n else 0)
        s, e = self.state_pub.get_subscription_count(), self.reports.events_pub.get_subscription_count()
        if not (s >= n and e >= ne):
            return f'state topic {s} of {n} subscriptions, event topic {e} of {ne}'
        if self.history is not None and self.history.unmatched(self._command_topic) > 0:
            # every command writer that keeps a history (the ECU's) matched by the history reader,
            # so that the commands sent before this plant's readers matched are in before the join
            return f'the command history of {self.history.keeping[self._command_topic]} writer(s) not yet matched'
        return None

    def on_crank(self, msg):
        """A crank state (a CrankState, or its fields as cdr.RawReader reads them)."""
        if self.history is not None:  # (a lone plant's readers; a container's take for all: fan_out)
            self.history.on_crank()
        tick = self.plant.on_crank(stamp_to_s(msg.header.stamp), msg.angle, msg.speed, msg.speed_setpoint,
                                   self._gate() if not self.plant.joined else None, msg.acceleration)
        for log in tick.logs:
            self._log(log.level, log.text, log.throttle)
        if tick.batch is not None:
            self._publish_batch(tick.batch)
        self.reports.tick(self.valve_id, stamp_to_s(msg.header.stamp), tick.status, tick.events)
        if tick.alarm:
            self.diagnostics()

    def _publish_status(self, s):
        self.reports.now([s], self.plant.valve.t)

    def _publish_batch(self, b):
        """A state batch as its CDR bytes (cdr.RawWriter, a raw publish)."""
        self.state_pub.publish(self._write_state(b.stamp, b.samples, self.valve_id, b.first_sample, b.sample_period))

    def _changes(self, params) -> dict:
        return {p.name: p.value for p in params if p.name in SETTINGS or p.name == 'fault'
                or p.name in ValveParams.spec()}

    def _check(self, params):
        try:
            self.plant.configure(self._changes(params), apply=False)
        except ParameterError as exc:
            return result(str(exc))
        return result(None)

    def _apply(self, params):
        self.plant.configure(self._changes(params))
        if self.live is not None and any(p.name == 'status_period' for p in params):
            self.live.follow(self.live_topic)  # (a plant that reports after every tick takes each command as it comes)

    def diagnostics(self):
        lvl, msg, values = self.plant.health()
        st = DiagnosticStatus(name=diagnostic_name(self.engine_ns, f'hvts/plant/{self.valve_id}'),
                              hardware_id=diagnostic_name(self.engine_ns, self.valve_id), level=bytes([lvl]),
                              message=msg, values=[KeyValue(key=k, value=v) for k, v in values])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = s_to_stamp(self.plant.valve.t)
        self.diag_pub.publish(arr)

    def destroy_node(self):
        if self.history is not None:
            self.history.destroy()
        return super().destroy_node()

    def finish(self) -> list:
        """Publish the samples not yet published (call before shutdown), then the plant's final
        status (its counts with that last batch: what a bench reports). Returns the publishers
        whose acknowledgement run_node waits for (nodes.common.wait_acked: once for every node of
        the process, not a wait per plant)."""
        if self.live is not None:  # (what came after the last crank state, counted in the final status)
            self.live.take()
        b = self.plant.take_batch()
        if b is not None:
            self._publish_batch(b)
        self.reports.flush()  # (the events of a tick not every plant of the process acted on)
        self._publish_status(self.plant.status_now())
        return [self.state_pub, *self.reports.publishers]


def main(args=None):
    from .common import run_node
    return run_node(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
