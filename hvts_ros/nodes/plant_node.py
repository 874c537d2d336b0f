"""plant_node: one valve. Integrates the physics core up to the time of each crank state.

Time base: the crank states on /crank_state (one per clock tick, stamped with the
clock time, and carrying the crank angle at it, which the events are measured
against). /clock carries the same times for every other ROS node; a plant does not
subscribe to it, which halves the messages it takes per tick (measured, 4 valves of
one cylinder at 3000 rpm in real time: 0.154 to 0.147 cores per plant process).

Solenoid commands arrive on /<cylinder>/solenoid_command (e.g. /cyl1/solenoid_command)
with their execution time; each is applied exactly at that time inside the step
sequence. Samples (every sample_decimation-th RK4 step) are published in batches
on /hvts/<valve_id>/state every publish_period of sim time; one ValveEvent per
actuation on /hvts/valve_events; progress on /hvts/plant_status after every clock
tick (or every status_period of sim time, and after each event, when the crank runs
in real time and needs no handshake); health on /diagnostics (every second of wall time and at once on a fault).

Bad commands never stop the plant. Each is counted by reason, reported on
/diagnostics (level WARN) and in PlantStatus.rejected_commands:
  nonfinite_time   execution_time NaN or inf;
  unknown_valve    a valve_id that is malformed or not of this cylinder (commands
                   for the other valves of the same cylinder are simply not ours);
  unknown_command  command not HOLD, OPEN or CLOSE;
  out_of_order     sequence not greater than the last accepted one;
  too_far_ahead    execution_time more than max_command_horizon after the plant time;
  valve_fault      an OPEN or HOLD while the plant is in its safe state.
A command whose time has passed is applied at once and counted as a missed
deadline (not a rejection).

Numerical guard: a non-finite state, a negative absolute pressure or a lift far
past the stroke (the integrator's status) puts the plant in its safe state: the
state is replaced by the valve at rest on its seat with the spool held at CLOSE,
only CLOSE commands are accepted from then on, integration (and the lockstep
handshake) go on, and /diagnostics reports ERROR with the cause until the node is
restarted.

Fault injection (parameter `fault`, for testing the ECU's monitoring):
  none            normal valve;
  supply_loss     the pump's pressure set point falls to 40 % (failing regulator);
  slow_spool      the solenoid force falls to 30 % (weak coil): the spool moves late;
  stuck_spool     the spool seizes at its last commanded stop: commands are received but
                  have no effect;
  nonfinite_state a NaN is written into chamber pressure p_A (trips the guard).

Restart: a plant that starts while the clock is already running joins it at rest on
its seat and follows the commands from there. With start_gate_subscribers = n it
joins only once its state topic has n subscriptions and its event topic n + 1 (the
same n and the ECU), so that a recorder and an observer, which must discover the new
process first, miss none of its messages. On a running clock (t > 0) it joins only
once its streams agree: the newest command heard for its cylinder (any valve) was
sent within two clock ticks of the time t of the crank state in hand. It
then starts at the previous clock time t_join (one tick back), so that a command due
within the current tick is applied on time. A matched publisher is not enough: a reliable DDS
reader that matched a writer late holds back that writer's samples until the ones
sent before the match are repaired, so for a while after a start one stream runs
ahead of another (by up to 0.6 s of sim time, measured); a plant that joined then
missed up to 16 commands, or made no actuation for 8 engine cycles. Commands heard
before the join are kept (the last 64) and replayed at the join; those for a time
before t_join, and any backlog that arrives later for such a time, are counted as
commands_ignored_before_join.

Every valve parameter of ValveParams can be given as a ROS parameter (same name,
SI units); invalid values are rejected with the parameter, value and range.
"""
from __future__ import annotations

import array
import bisect
import math
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hvts_msgs.msg import CrankState, PlantStatus, SolenoidCommand, ValveEvent, ValveState
from rclpy.node import Node

from dataclasses import replace

from ..engine import angle_at, parse_valve_id, ramp_rate
from ..model.equations import S_PA, rest_state
from ..model.integrator import new_monitor
from ..model.integrator import (C_ENERGY, C_LIFT, C_PA, C_PB, C_PS, C_SPOOL, C_T, C_VEL)
from ..model.params import ParameterError, ValveParams
from ..model.valve import IntegrationError, Valve, warm_up
from .common import RELIABLE, declare, result, s_to_stamp, stamp_to_s

OK, WARN, ERROR = 0, 1, 2  # diagnostic levels as ints (DiagnosticStatus uses bytes)
FAULTS = ('none', 'supply_loss', 'slow_spool', 'stuck_spool', 'nonfinite_state')
REJECT_REASONS = ('nonfinite_time', 'unknown_valve', 'unknown_command', 'out_of_order',
                  'too_far_ahead', 'valve_fault')
COMMAND_TO_U = {SolenoidCommand.OPEN: 1.0, SolenoidCommand.CLOSE: -1.0, SolenoidCommand.HOLD: 0.0}


def _doubles(row: np.ndarray) -> array.array:
    """A contiguous float64 row as array.array('d')."""
    a = array.array('d')
    a.frombytes(row.tobytes())
    return a


class ValvePlant:
    """One valve's plant logic (no subscriptions of its own): commands, integration,
    outputs, guard and faults; PlantNode is its ROS plumbing. (A node hosting many
    ValvePlants and integrating them in threads was tried and measured slower than
    one process per plant: the per-valve Python work holds the GIL.)"""

    def __init__(self, node, valve_id, params: ValveParams, settings: dict, publishers: dict):
        self.node = node
        self.valve_id = valve_id
        self.cylinder = parse_valve_id(valve_id)[0]
        self.horizon = settings['max_command_horizon']
        self.gate_subscribers = settings['start_gate_subscribers']
        self.status_period = settings['status_period']
        self.decimation = settings['sample_decimation']
        self.publish_period = settings['publish_period']
        self.fault_mode = settings.get('fault', 'none')
        if self.fault_mode not in FAULTS:
            raise ParameterError('fault', self.fault_mode, ', '.join(FAULTS))
        self.next_status = 0.0
        self._events_at_status = -1
        self.params = params
        self.valve = Valve(self._faulty(self.params), decimation=self.decimation)
        if self.fault_mode == 'nonfinite_state':
            self.valve.state[S_PA] = math.nan
        self.state_pub = publishers['state']
        self.event_pub = publishers['event']
        self.status_pub = publishers['status']
        self.diag_pub = publishers['diagnostics']
        # recent crank states (t, angle, speed, accel, speed set point), oldest first
        self.crank_history: deque = deque(maxlen=512)
        self.pending: list[np.ndarray] = []
        self.next_publish = self.publish_period
        self.samples_published = 0
        self.batches = 0
        self.events_published = 0
        self.commands_applied = 0
        self.missed = 0
        self.rejected_by = dict.fromkeys(REJECT_REASONS, 0)
        self.ignored_stuck = 0
        self.ignored_before_join = 0
        self.last_command_stamp = -math.inf  # newest send stamp heard on the cylinder's topic [s]
        self.before_join: deque = deque(maxlen=64)  # commands heard before joining
        self.prev_clock = math.nan  # the crank state time before the current one (before joining) [s]
        self.clock_tick = math.inf  # shortest step seen between crank state times (before joining) [s]
        self.last_seq = -1
        self.joined = False
        self.t_join = 0.0
        self.min_ps = math.inf
        # the OPEN and CLOSE commands accepted, oldest first: (execution time, command, target
        # angle, cycle, target lift); an event is matched to the ones in force at its times
        self.commands_in_force: deque = deque(maxlen=64)
        self.fault = ''
        self.adv = None

    @property
    def rejected(self) -> int:
        return sum(self.rejected_by.values())

    # parameters ---------------------------------------------------------------
    def _faulty(self, params: ValveParams) -> ValveParams:
        """The parameters the integrator runs with under the injected fault."""
        if self.fault_mode == 'supply_loss':
            return replace(params, supply_pressure=max(0.4 * params.supply_pressure, 1e6))
        if self.fault_mode == 'slow_spool':
            return replace(params, solenoid_force=0.3 * params.solenoid_force)
        return params

    def check_set(self, params):
        """(new ValveParams, fault) for a set_parameters request, or raise ParameterError/ValueError."""
        changes = {p.name: p.value for p in params if p.name in ValveParams.spec()}
        fault = self.fault_mode
        for p in params:
            if p.name == 'fault':
                if p.value not in FAULTS:
                    raise ParameterError('fault', p.value, ', '.join(FAULTS))
                fault = p.value
            elif p.name in ('valve_id', 'sample_decimation'):
                raise ValueError(f"parameter '{p.name}' cannot change at run time: allowed at start only")
            elif p.name == 'max_command_horizon':
                if not (isinstance(p.value, float) and math.isfinite(p.value) and 1e-3 <= p.value <= 100.0):
                    raise ParameterError('max_command_horizon', p.value, '[0.001, 100.0] s')
        new = ValveParams.from_mapping(changes, base=self.params) if changes else self.params
        new.validate()
        if new.dt != self.valve.dt:
            raise ValueError(f"parameter 'dt' = {new.dt} is invalid: allowed only {self.valve.dt} s at "
                             'run time (the sample grid is fixed at start)')
        return new, fault

    def apply_set(self, params, new, fault):
        """Apply what check_set() accepted; the state carries over."""
        self.fault_mode = fault
        self.valve.set_params(self._faulty(new))
        self.params = new
        for p in params:
            if p.name == 'max_command_horizon':
                self.horizon = p.value
            elif p.name == 'status_period':
                self.status_period = p.value
        if fault == 'nonfinite_state':
            self.valve.state[S_PA] = math.nan  # the guard trips on the next step

    # inputs ---------------------------------------------------------------------
    def on_crank(self, msg: CrankState) -> float:
        """Keep the crank state; returns its time [s] (the clock time to integrate to)."""
        h, t = self.crank_history, stamp_to_s(msg.header.stamp)
        if h and t < h[-1][0]:
            h.clear()  # the clock went back (a new run)
        # the crank's ramp: the acceleration since the last crank state
        accel = ramp_rate(h[-1][0], h[-1][2], t, msg.speed) if h else 0.0
        h.append((t, msg.angle, msg.speed, accel, msg.speed_setpoint))
        return t

    def _angle(self, t):
        """Crank angle at sim time t [rad]: from the crank state in force at t (the last one
        at or before t, of the recent ones kept) and its speed ramp. An opening crossing lies
        up to a cycle before the event is published; extrapolating from the newest state
        instead was 0.9 deg off during a 2000 rpm/s ramp."""
        h = self.crank_history
        if not h:
            return 0.0  # no crank state yet
        i = bisect.bisect_right(h, t, key=lambda c: c[0]) - 1
        return angle_at(t, *h[max(i, 0)])

    def _reject(self, reason, msg):
        self.rejected_by[reason] += 1
        self.node.get_logger().warning(f'{self.valve_id}: command rejected ({reason}): valve_id '
                                  f'{msg.valve_id!r}, command {msg.command}, execution_time '
                                  f'{msg.execution_time!r}, sequence {msg.sequence}',
                                  throttle_duration_sec=1.0)

    def on_command(self, msg: SolenoidCommand):
        stamp = stamp_to_s(msg.header.stamp)
        if math.isfinite(stamp):
            self.last_command_stamp = max(self.last_command_stamp, stamp)
        if msg.valve_id != self.valve_id:
            try:
                ours = parse_valve_id(msg.valve_id)[0] == self.cylinder
            except ValueError:
                ours = False
            if not ours:
                self._reject('unknown_valve', msg)
            return  # a valve of the same cylinder: not ours
        if not self.joined:
            self.before_join.append(msg)  # replayed at the join
            return
        t = msg.execution_time
        if not math.isfinite(t):
            return self._reject('nonfinite_time', msg)
        if t < self.t_join:
            self.ignored_before_join += 1  # for a time before this plant ran: not for us
            return
        if msg.command not in COMMAND_TO_U:
            return self._reject('unknown_command', msg)
        if msg.sequence <= self.last_seq:
            return self._reject('out_of_order', msg)
        if t > self.valve.t + self.horizon:
            return self._reject('too_far_ahead', msg)
        if self.fault and msg.command != SolenoidCommand.CLOSE:
            return self._reject('valve_fault', msg)
        self.last_seq = msg.sequence
        if self.fault_mode == 'stuck_spool':
            self.ignored_stuck += 1
            return
        if t < self.valve.t:
            self.missed += 1
            t = self.valve.t
        self.valve.command(t, COMMAND_TO_U[msg.command])
        self.commands_applied += 1
        if msg.command in (SolenoidCommand.OPEN, SolenoidCommand.CLOSE):
            self.commands_in_force.append((msg.execution_time, msg.command, msg.target_angle, msg.cycle,
                                           msg.target_lift))

    def begin_tick(self, t) -> bool:
        """Before advancing to clock time t: False while the plant waits to join."""
        if not self.joined:
            if t > self.prev_clock:
                self.clock_tick = min(self.clock_tick, t - self.prev_clock)
            t_prev, self.prev_clock = self.prev_clock, t
            if self.gate_subscribers and (self.state_pub.get_subscription_count() < self.gate_subscribers
                                          or self.event_pub.get_subscription_count() < self.gate_subscribers + 1):
                self.node.get_logger().info(
                    f'{self.valve_id}: waiting to join until its topics are heard: state topic '
                    f'{self.state_pub.get_subscription_count()} of {self.gate_subscribers} subscriptions, '
                    f'event topic {self.event_pub.get_subscription_count()} of {self.gate_subscribers + 1}',
                    throttle_duration_sec=2.0)
                return False  # not yet heard: do not join (the lockstep goes on without this plant)
            if t > 0.0 and not (t - t_prev < 1.5 * self.clock_tick and self._streams_agree(t)):
                self.node.get_logger().info(f'{self.valve_id}: waiting to join the running clock (t = {t:.4f} s) '
                                            'until its command and crank streams agree with it',
                                            throttle_duration_sec=2.0)
                return False
            self.joined = True
            if t > 0.0:  # started (or restarted) while the engine runs: join at rest, at the
                # previous clock time, so that a command due within this tick is not missed
                self.valve.k = int(math.floor(t_prev / self.valve.dt + 1e-9))
                self.t_join = self.valve.t
                self.next_publish = self.valve.t + self.publish_period
                self.node.get_logger().info(f'{self.valve_id}: joined the running clock at t = {self.t_join:.6f} s')
            for msg in self.before_join:
                self.on_command(msg)
            self.before_join.clear()
        return True

    def _streams_agree(self, t) -> bool:
        """True when the cylinder's command stream and the crank states agree: the newest
        command heard was sent within two clock ticks (the shortest step seen between crank
        states) of t, the time of the crank state in hand: neither stream is held back."""
        return abs(self.last_command_stamp - t) <= 2.0 * self.clock_tick + 1e-9

    def advance(self, t):
        """The integration to t (the compiled RK4 releases the GIL)."""
        try:
            self.adv = self.valve.advance_to(t)
        except IntegrationError as exc:
            self.adv = exc

    def end_tick(self, t):
        """After advance(): guard, samples, events, batches and status (publishes)."""
        adv, self.adv = self.adv, None
        if isinstance(adv, IntegrationError):
            self._safe_state(str(adv))
            adv = self.valve.advance_to(t)  # from the safe state up to the clock
        if len(adv.samples):
            self.pending.append(adv.samples)
            self.min_ps = min(self.min_ps, float(adv.samples[:, C_PS].min()))
        for e in adv.events:
            self._publish_event(e)
        if self.valve.t >= self.next_publish - 1e-12:
            self._publish_batch()
            while self.next_publish <= self.valve.t + 1e-12:
                self.next_publish += self.publish_period
        self._status(t)

    # outputs --------------------------------------------------------------------
    def _publish_batch(self):
        if not self.pending:
            return
        s = np.concatenate(self.pending)
        self.pending = []
        m = ValveState(valve_id=self.valve_id, first_sample=self.samples_published,
                       sample_period=self.params.dt * self.decimation)
        m.header.stamp = s_to_stamp(float(s[-1, C_T]))
        # array.array('d') is the generated setters' fast path (a list is checked element by element)
        cols = np.ascontiguousarray(s.T)
        m.time = _doubles(cols[C_T])
        m.lift = _doubles(cols[C_LIFT])
        m.velocity = _doubles(cols[C_VEL])
        m.spool_position = _doubles(cols[C_SPOOL])
        m.p_a = _doubles(cols[C_PA])
        m.p_b = _doubles(cols[C_PB])
        m.p_supply = _doubles(cols[C_PS])
        m.supply_energy = _doubles(cols[C_ENERGY])
        self.state_pub.publish(m)
        self.samples_published += len(s)
        self.batches += 1

    def _in_force(self, command, t):
        """The last accepted `command` (OPEN or CLOSE) due at or before sim time t, or None.
        Commands arrive up to lead_time ahead: at 7000 rpm the next cycle's OPEN is heard
        before the current actuation has seated, so the newest one heard is not the one
        that moved the valve."""
        for c in reversed(self.commands_in_force):
            if c[1] == command and c[0] <= t + 1e-12:
                return c
        return None

    def _publish_event(self, e):
        t_end = e['t_close'] if math.isfinite(e['t_close']) else e['t_seat']
        o = self._in_force(SolenoidCommand.OPEN, e['t_liftoff'])
        c = self._in_force(SolenoidCommand.CLOSE, t_end)
        t_open_cmd, _, target_open, cycle, target_lift = o or (math.nan, 0, math.nan, 0, 0.0)
        t_close_cmd, _, target_close, _, _ = c or (math.nan, 0, math.nan, 0, 0.0)
        target_lift = target_lift if target_lift > 0 else self.params.valve_stroke
        m = ValveEvent(valve_id=self.valve_id, cycle=int(cycle), open_command_time=t_open_cmd,
                       close_command_time=t_close_cmd, opening_time=e['t_open'],
                       closing_time=e['t_close'], seating_time=e['t_seat'],
                       opening_angle=self._angle(e['t_open']) if math.isfinite(e['t_open']) else math.nan,
                       closing_angle=self._angle(e['t_close']) if math.isfinite(e['t_close']) else math.nan,
                       target_opening_angle=target_open, target_closing_angle=target_close,
                       timing_threshold=self.params.timing_lift_threshold, target_lift=target_lift,
                       peak_lift=e['peak_lift'],
                       peak_velocity=e['peak_velocity'], seating_velocity=e['seating_velocity'],
                       time_area=e['time_area'], supply_energy=e['supply_energy'],
                       min_supply_pressure=self.min_ps if math.isfinite(self.min_ps) else math.nan)
        m.header.stamp = s_to_stamp(e['t_seat'])
        self.event_pub.publish(m)
        self.events_published += 1
        self.min_ps = math.inf

    def _safe_state(self, cause: str):
        """Numerical guard tripped: the valve at rest on its seat, spool held at CLOSE; ERROR."""
        self.fault = f'numerical guard: {cause}; valve in safe state (seated, CLOSE held)'
        k = self.valve.k
        self.valve.state[:] = rest_state(self.valve.params)
        self.valve.monitor[:] = new_monitor(self.valve.state)
        self.valve.k = k
        self.valve._cmd_t.clear()
        self.valve._cmd_u.clear()
        self.node.get_logger().error(f'{self.valve_id}: {self.fault}')
        self.diagnostics()

    def _status(self, t):
        if self.status_period > 0.0:
            if t < self.next_status and self.events_published == self._events_at_status:
                return
            self.next_status = t + self.status_period
            self._events_at_status = self.events_published
        # lockstep: the plant has reached the clock when it sits on the last grid point before it
        reached = t if t - self.valve.t < self.valve.dt else self.valve.t
        m = PlantStatus(valve_id=self.valve_id, sim_time=reached,
                        samples_published=self.samples_published, batches_published=self.batches,
                        events_published=self.events_published, commands_applied=self.commands_applied,
                        missed_deadlines=self.missed, rejected_commands=self.rejected,
                        level=self._level(), message=self._message())
        m.header.stamp = s_to_stamp(self.valve.t)
        self.status_pub.publish(m)

    def finish(self, ack_timeout: float = 0.0):
        """Flush the samples not yet published (call before shutdown); with ack_timeout > 0,
        wait up to that long [s] for the subscribers to acknowledge them."""
        self._publish_batch()
        if ack_timeout > 0.0:
            from rclpy.duration import Duration
            for pub in (self.state_pub, self.event_pub):
                pub.wait_for_all_acked(Duration(seconds=ack_timeout))

    def _level(self):
        return ERROR if self.fault else WARN if (self.missed or self.rejected or self.fault_mode != 'none') else OK

    def _message(self):
        if self.fault:
            return self.fault
        parts = []
        if self.fault_mode != 'none':
            parts.append(f'injected fault {self.fault_mode}')
        if self.missed:
            parts.append(f'{self.missed} missed deadlines')
        if self.rejected:
            parts.append(f'{self.rejected} rejected commands (' + ', '.join(
                f'{k} {v}' for k, v in self.rejected_by.items() if v) + ')')
        return '; '.join(parts) or 'ok'

    def diagnostics(self):
        st = DiagnosticStatus(name=f'hvts/plant/{self.valve_id}', hardware_id=self.valve_id,
                              level=bytes([self._level()]), message=self._message())
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ('sim_time', f'{self.valve.t:.6f}'), ('missed_deadlines', self.missed),
            ('rejected_commands', self.rejected),
            *((f'rejected_{k}', v) for k, v in self.rejected_by.items()),
            ('commands_ignored_stuck_spool', self.ignored_stuck),
            ('commands_ignored_before_join', self.ignored_before_join), ('fault', self.fault_mode),
            ('samples_published', self.samples_published),
            ('events_published', self.events_published))]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = s_to_stamp(self.valve.t)
        self.diag_pub.publish(arr)


class PlantNode(Node):
    """ROS plumbing of one ValvePlant: parameters, subscriptions, publishers, timer."""

    def __init__(self, valve_id: str | None = None, **kwargs):
        super().__init__('plant_node', **kwargs)
        vid = declare(self, 'valve_id', valve_id or 'cyl1_intake1', 'valve simulated by this plant')
        parse_valve_id(vid)
        settings = declare_plant_settings(self)
        params = declare_valve_params(self)
        warm_up(params)
        cyl = vid.split('_')[0]
        self.plant = ValvePlant(self, vid, params, settings, plant_publishers(self, vid))
        self.create_subscription(SolenoidCommand, f'/{cyl}/solenoid_command', self.plant.on_command, RELIABLE)
        self.valve_id = vid
        self.add_on_set_parameters_callback(self._on_set)
        self.create_subscription(CrankState, '/crank_state', self._on_crank, RELIABLE)
        self.create_timer(1.0, self.plant.diagnostics)

    def _on_crank(self, msg: CrankState):
        t = self.plant.on_crank(msg)
        if self.plant.begin_tick(t):
            self.plant.advance(t)
            self.plant.end_tick(t)

    def _on_set(self, params):
        try:
            new, fault = self.plant.check_set(params)
        except (ParameterError, ValueError) as exc:
            return result(str(exc))
        self.plant.apply_set(params, new, fault)
        return result(None)

    def finish(self, ack_timeout: float = 1.0):
        """Flush the samples not yet published (call before shutdown) and wait up to
        ack_timeout [s] for their acknowledgement."""
        self.plant.finish(ack_timeout)


def declare_plant_settings(node) -> dict:
    """Declare the plant settings (everything but the valve parameters)."""
    s = dict(
        max_command_horizon=declare(node, 'max_command_horizon', 1.0,
                                    'commands further ahead of the plant time are rejected', 1e-3, 100.0, 's'),
        start_gate_subscribers=declare(node, 'start_gate_subscribers', 0,
                                       'wait, before joining the clock, until the state topic has '
                                       'this many subscriptions (observer, recorder) and the event '
                                       'topic one more (the ECU); 0: do not wait',
                                       0, 1000),
        status_period=declare(node, 'status_period', 0.0,
                              'sim time between PlantStatus messages; 0: after every clock tick '
                              '(what the lockstep needs)', 0.0, 10.0, 's'),
        fault=declare(node, 'fault', 'none', 'fault injection: ' + ', '.join(FAULTS)),
        sample_decimation=declare(node, 'sample_decimation', 10, 'publish every n-th RK4 step', 1, 100000),
        publish_period=declare(node, 'publish_period', 0.02, 'sim time between state batches (50 Hz: each '
                               'message costs every subscriber, whatever its size)', 1e-4, 1.0, 's'))
    if s['fault'] not in FAULTS:
        raise ParameterError('fault', s['fault'], ', '.join(FAULTS))
    return s


def declare_valve_params(node) -> ValveParams:
    """Every ValveParams field as a ROS parameter (same name, SI units, range); validated."""
    values = {name: declare(node, name, float(meta['default']), meta['description'],
                            meta['lo'], meta['hi'], meta['unit'])
              for name, meta in ValveParams.spec().items()}
    return ValveParams.from_mapping(values)  # raises ParameterError


def plant_publishers(node, vid) -> dict:
    """The publishers of one valve plant."""
    return dict(state=node.create_publisher(ValveState, f'/hvts/{vid}/state', RELIABLE),
                event=node.create_publisher(ValveEvent, '/hvts/valve_events', RELIABLE),
                status=node.create_publisher(PlantStatus, '/hvts/plant_status', RELIABLE),
                diagnostics=node.create_publisher(DiagnosticArray, '/diagnostics', 10))


def main(args=None):
    from .common import run_node
    return run_node(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
