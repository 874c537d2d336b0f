"""ecu_node: valve timing for every valve, sent ahead of time, corrected in closed loop,
and the monitoring of the valve train.

Timing map. Targets are crank angles of each cylinder's own cycle (0 = its intake
TDC, the TDC of the gas exchange), for the timing lift threshold crossing. They
come from a map over engine speed: `timing_map_rpm` and, for each of
intake_open_deg, intake_close_deg, exhaust_open_deg and exhaust_close_deg, an array
of the same length, interpolated linearly in the current speed (held constant
outside the map). A one-point map is a fixed timing. Opening must come before
closing at every map point, within the 0..720 deg cycle (a closing after the
next TDC is not representable and is rejected). Cylinders are offset by the
firing order 1-3-4-2.

Partial lift (through the HOLD command). intake_lift and exhaust_lift give, per map
speed, the peak lift aimed at [m]; 0 means full lift (no HOLD). For a partial lift the
ECU sends, with each OPEN, a HOLD at d_hold after it: the spool re-centres, the ports
close and the oil trapped in the chambers stops the valve. d_hold starts from an
offline run of the physics core (the HOLD delay whose peak lift is the target, by
bisection) and is corrected from every event: d_hold <- d_used + loop_gain (target - peak) /
(d peak / d d_hold), where d_used is the delay sent with that actuation's OPEN (at speed
the next OPEN goes out before the event is in) and the slope comes from the same
offline runs. The spool takes
about 1 ms to close the ports, so the HOLD goes out well before the target is reached,
and a held valve sags by about 0.15 mm per ms (piston leakage against the safety spring):
targets are allowed from 1.5 mm (the timing threshold must stay crossed until CLOSE). A
0 and a lift cannot be mixed in one array (the interpolation between them means nothing).

Commands. For each valve the ECU keeps the hydraulic delay from command to
threshold crossing, d_open and d_close (initialised from an offline run of the
physics core), and sends a command with execution_time = t_target - d as soon as
that time is less than lead_time ahead. t_target is predicted from the current
crank angle and speed and the speed ramp (the acceleration between the last two crank
states, up to the speed set point: engine.crank_time_to), so that the lead does not
cost accuracy while the engine speeds up. Closed loop: every ValveEvent gives the measured delays;
d <- d + loop_gain (measured - d), for delays between 0 and 4x their nominal value
(others come from actuations cut short or begun before a plant joined). The delays are hydraulic (seconds), so they
carry over a speed change.

Lockstep: after acting on each crank state the ECU publishes its stamp on
/hvts/ecu_reached (rosgraph_msgs/Clock); the crank waits for it.

Monitoring (reported on /diagnostics as hvts/ecu, and kept in `faults`):
  crank_signal_lost   crank_timeout_ticks crank states in a row flagged crank_signal
                      false (the sensor signal lost; counted, not timed, so that an ECU
                      lagging behind a fast lockstep does not mistake its own lag for a
                      loss), or no /crank_state at all for crank_timeout_wall of wall
                      time (the crank node gone): the ECU stops scheduling
                      and commands every valve CLOSE at once (ERROR); scheduling
                      resumes when the crank state comes back;
  supply_pressure_low an event reports a supply pressure below supply_pressure_min (ERROR);
  slow_spool          a measured opening delay above slow_spool_factor x nominal (WARN);
  no_valve_events     a valve commanded OPEN has sent no event for event_timeout_cycles
                      engine cycles: stuck spool or lost valve signal (ERROR);
  clash_risk          a valve above the timing threshold within clash_margin_deg of the
                      TDC of the gas exchange of its cylinder (ERROR).
A fault clears when the condition is gone (a normal event, the crank back).
"""
from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hvts_msgs.msg import CrankState, SolenoidCommand, ValveEvent
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ..engine import CYCLE, angle_error, crank_time_to, cylinder_offset, parse_valve_id, ramp_rate, valve_ids
from ..model.params import ValveParams
from .common import CLOCK_QOS, RELIABLE, check_range, declare, result, s_to_stamp, stamp_to_s

TIMING = ('intake_open_deg', 'intake_close_deg', 'exhaust_open_deg', 'exhaust_close_deg')
# default map: later intake closing and earlier exhaust opening at speed (gas dynamics);
# 3000 rpm gives the classic 10 / 230 / 490 / 710 deg
DEFAULT_MAP = {'timing_map_rpm': [1000.0, 3000.0, 5000.0, 7000.0],
               'intake_open_deg': [10.0, 10.0, 9.0, 8.0],
               'intake_close_deg': [215.0, 230.0, 240.0, 250.0],
               'exhaust_open_deg': [500.0, 490.0, 480.0, 470.0],
               'exhaust_close_deg': [710.0, 710.0, 711.0, 712.0],
               'intake_lift': [0.0, 0.0, 0.0, 0.0],
               'exhaust_lift': [0.0, 0.0, 0.0, 0.0]}
LIFTS = ('intake_lift', 'exhaust_lift')
LIFT_MIN, LIFT_MAX = 1.5e-3, 0.03  # [m] partial-lift targets allowed (0: full lift)
MONITOR = {  # name: (default, lo, hi, unit, description)
    'supply_pressure_min': (12e6, 1e5, 1e8, 'Pa', 'supply pressure below which supply_pressure_low is raised'),
    'slow_spool_factor': (1.25, 1.0, 100.0, '1', 'measured / nominal opening delay that raises slow_spool'),
    'event_timeout_cycles': (2.0, 0.5, 1000.0, 'cycles', 'engine cycles without an event after an OPEN '
                             'that raise no_valve_events'),
    'crank_timeout_ticks': (10.0, 2.0, 1e6, 'ticks', 'crank states in a row without the crank signal '
                            'that raise crank_signal_lost'),
    'crank_timeout_wall': (2.0, 0.05, 600.0, 's', 'wall time without /crank_state that raises crank_signal_lost'),
    'clash_margin_deg': (5.0, 0.0, 90.0, 'deg', 'a valve must be below the timing threshold within '
                         'this many degrees of the gas-exchange TDC'),
}
ERROR_FAULTS = {'crank_signal_lost', 'supply_pressure_low', 'no_valve_events', 'clash_risk'}


def nominal_delays(params: ValveParams | None = None) -> tuple[float, float]:
    """(OPEN command -> lift up through threshold, CLOSE command -> lift down through it) [s]."""
    from ..model.simulate import simulate
    run = simulate(params or ValveParams(), duration=0.015, open_at=1e-3, switching_time=4e-3)
    e = run.events[0]
    return e['t_open'] - 1e-3, e['t_close'] - 5e-3


@functools.lru_cache(maxsize=64)
def hold_delay(target_lift: float, params: ValveParams | None = None):
    """(d_hold, slope): the delay from OPEN to HOLD whose peak lift is target_lift [s], and
    d peak / d d_hold there [m/s], from offline runs of the physics core (bisection); None
    if the target is not below the full-lift peak (no HOLD needed)."""
    from ..model.valve import Valve
    p = params or ValveParams()

    def peak(d):
        v = Valve(p, decimation=5)
        v.command(1e-3, 'open')
        v.command(1e-3 + d, 'hold')
        return float(v.advance_to(1e-3 + d + 6e-3).samples[:, 1].max())

    lo, hi = 0.0, 4e-3
    if peak(hi) <= target_lift:
        return None
    for _ in range(30):  # to 4 ns
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if peak(mid) < target_lift else (lo, mid)
    d = 0.5 * (lo + hi)
    h = 20e-6
    return d, (peak(d + h) - peak(max(d - h, 0.0))) / (d + h - max(d - h, 0.0))


def check_timing_map(m: dict) -> str | None:
    """None if the map is valid, else the reason (naming parameter, value and range)."""
    rpm = m['timing_map_rpm']
    if not isinstance(rpm, (list, tuple)) or not 1 <= len(rpm) <= 64:
        return f"parameter 'timing_map_rpm' = {rpm!r} is invalid: allowed 1 to 64 speeds [rpm]"
    for i, r in enumerate(rpm):
        reason = check_range(f'timing_map_rpm[{i}]', r, 0.0, 9000.0, 'rpm')
        if reason:
            return reason
        if i and not r > rpm[i - 1]:
            return (f"parameter 'timing_map_rpm' = {list(rpm)} is invalid: allowed strictly "
                    'increasing speeds [rpm]')
    for k in TIMING + LIFTS:
        lift = k in LIFTS
        lo, hi, unit = (LIFT_MIN, LIFT_MAX, 'm') if lift else (0.0, 720.0, 'deg')
        v = m[k]
        if not isinstance(v, (list, tuple)) or len(v) != len(rpm):
            return (f"parameter '{k}' = {v!r} is invalid: allowed {len(rpm)} "
                    f"{'lifts, each 0 (full lift) or' if lift else 'angles'} in [{lo}, {hi}] {unit} "
                    '(one per timing_map_rpm entry)')
        for i, a in enumerate(v):
            if lift and isinstance(a, (int, float)) and not isinstance(a, bool) and a == 0.0:
                continue  # full lift
            reason = check_range(f'{k}[{i}]', a, lo, hi, unit + (' (or 0 for full lift)' if lift else ''))
            if reason:
                return reason
    for k in LIFTS:
        v = m[k]
        if 0.0 in v and any(a != 0.0 for a in v):
            return (f"parameter '{k}' = {list(v)} is invalid: allowed all 0 (full lift) or all in "
                    f'[{LIFT_MIN}, {LIFT_MAX}] m (a 0 and a lift cannot be interpolated)')
    for kind in ('intake', 'exhaust'):
        for i, (o, c) in enumerate(zip(m[f'{kind}_open_deg'], m[f'{kind}_close_deg'])):
            if not o < c:
                return (f"parameter '{kind}_close_deg[{i}]' = {c} is invalid: allowed ({o}, 720] deg "
                        f'(after {kind}_open_deg[{i}] at {rpm[i]} rpm)')
    return None


class ValveSchedule:
    """Bookkeeping of one valve (no ROS): targets, delays, what has been sent."""

    def __init__(self, valve_id, n_cyl, d_open, d_close):
        self.valve_id = valve_id
        c, kind, _ = parse_valve_id(valve_id)
        self.cylinder = c
        self.kind = kind
        self.offset = cylinder_offset(c, n_cyl)
        self.target_open = self.target_close = 0.0
        self.d_open, self.d_close = d_open, d_close
        self.sent_open_for = -math.inf   # target time of the last OPEN sent
        self.sent_close_for = -math.inf
        # execution times of the OPENs sent that no event has answered yet, oldest first (with
        # the lead, the next OPEN goes out before the event of the last one is in)
        self.unanswered: list[float] = []
        self.seq = 0
        self.errors_deg: list[tuple[float, float]] = []
        self.target_lift = 0.0   # peak lift aimed at [m]; 0: full lift
        self.hold = None         # (d_hold [s], d peak / d d_hold [m/s]) for a partial lift
        self.hold_used: dict[float, float] = {}  # OPEN execution time -> the d_hold sent with it

    @property
    def unanswered_open(self) -> float:
        """Execution time of the oldest OPEN not answered by an event [s] (inf: none)."""
        return self.unanswered[0] if self.unanswered else math.inf

    def answered(self, open_command_time: float):
        """An event for the OPEN executed at open_command_time answers it and every earlier one."""
        self.unanswered = [t for t in self.unanswered if t > open_command_time + 1e-12]

    def set_targets(self, open_deg, close_deg, lift=0.0):
        self.target_open = (self.offset + math.radians(open_deg)) % CYCLE
        self.target_close = (self.offset + math.radians(close_deg)) % CYCLE
        if abs(lift - self.target_lift) > 1e-6 or (lift > 0.0) != (self.hold is not None):
            self.hold = hold_delay(round(lift, 6)) if lift > 0.0 else None
        self.target_lift = lift if self.hold is not None else 0.0


class EcuNode(Node):
    def __init__(self, **kwargs):
        super().__init__('ecu_node', **kwargs)
        self.n_cyl = declare(self, 'cylinders', 4, 'number of cylinders', 1, 16)
        self.vpc = declare(self, 'valves_per_cylinder', 4, 'valves per cylinder (2 or 4)', 2, 4)
        self.map = {k: list(declare(self, k, v, f'timing map: {k} at each timing_map_rpm'
                                    if k != 'timing_map_rpm' else 'engine speeds of the timing map',
                                    unit='rpm' if k == 'timing_map_rpm' else 'deg'))
                    for k, v in DEFAULT_MAP.items()}
        reason = check_timing_map(self.map)
        if reason:
            raise ValueError(reason)
        self.closed_loop = declare(self, 'closed_loop', True, 'correct delays from valve events')
        self.gain = declare(self, 'loop_gain', 0.8, 'closed-loop gain on the delay error', 0.0, 1.0, '1')
        self.lead = declare(self, 'lead_time', 0.025, 'commands are sent this far ahead (more than the crank tick_period plus the latency)', 1e-4, 0.1, 's')
        self.mon = {k: declare(self, k, d, desc, lo, hi, unit) for k, (d, lo, hi, unit, desc) in MONITOR.items()}
        self.d_open0, self.d_close0 = nominal_delays()
        self.valves = {vid: ValveSchedule(vid, self.n_cyl, self.d_open0, self.d_close0)
                       for vid in valve_ids(self.n_cyl, self.vpc)}
        self._apply_map(0.0)
        self.pubs = {c: self.create_publisher(SolenoidCommand, f'/cyl{c}/solenoid_command', RELIABLE)
                     for c in range(1, self.n_cyl + 1)}
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.reached_pub = self.create_publisher(Clock, '/hvts/ecu_reached', CLOCK_QOS)
        self.create_subscription(CrankState, '/crank_state', self._on_crank, RELIABLE)
        self.create_subscription(ValveEvent, '/hvts/valve_events', self._on_event, RELIABLE)
        self.add_on_set_parameters_callback(self._on_set)
        self.cycle = 0
        self.speed = 0.0
        self.last_crank_t = None     # sim time of the last crank state
        self.prev_crank = (math.inf, 0.0)  # (t, speed) of the last crank state acted on
        self.last_crank_wall = None  # wall time it arrived
        self.last_clock = 0.0
        self.ticks_without_signal = 0
        self.crank_lost = False
        self.faults: dict[str, dict[str, str]] = {}   # kind -> {valve or 'crank': message}
        self.fault_counts: dict[str, int] = {}        # kind -> times raised
        self._last_watch = time.monotonic()
        self.create_timer(0.1, self._watchdog)
        self.create_timer(1.0, self._diagnostics)

    # parameters ---------------------------------------------------------------
    def _apply_map(self, rpm):
        r = self.map['timing_map_rpm']
        ang = {k: float(np.interp(rpm, r, self.map[k])) for k in TIMING + LIFTS}
        for v in self.valves.values():
            v.set_targets(ang[f'{v.kind}_open_deg'], ang[f'{v.kind}_close_deg'], ang[f'{v.kind}_lift'])

    def _on_set(self, params):
        new = dict(self.map)
        mon = dict(self.mon)
        for p in params:
            if p.name in new:
                # an array parameter arrives as a list or an array.array; a wrong type stays
                # as it is, for check_timing_map to name
                array_value = isinstance(p.value, Sequence) and not isinstance(p.value, str)
                new[p.name] = list(p.value) if array_value else p.value
            elif p.name in MONITOR:
                _, lo, hi, unit, _ = MONITOR[p.name]
                reason = check_range(p.name, p.value, lo, hi, unit)
                if reason:
                    return result(reason)
                mon[p.name] = float(p.value)
            elif p.name in ('cylinders', 'valves_per_cylinder'):
                return result(f"parameter '{p.name}' cannot change at run time: allowed at start only")
        reason = check_timing_map(new)
        if reason:
            return result(reason)
        self.map, self.mon = new, mon
        self._apply_map(self.speed * 60 / (2 * math.pi))
        return result(None)

    # faults ---------------------------------------------------------------------
    def _raise(self, kind, key, message):
        d = self.faults.setdefault(kind, {})
        if d.get(key) != message:
            new = key not in d
            d[key] = message
            if new:
                self.fault_counts[kind] = self.fault_counts.get(kind, 0) + 1
                if kind in ERROR_FAULTS:  # (rclpy wants one severity per call site)
                    self.get_logger().error(f'{kind}: {key}: {message}')
                else:
                    self.get_logger().warning(f'{kind}: {key}: {message}')
                self._diagnostics()

    def _clear(self, kind, key):
        d = self.faults.get(kind)
        if d and key in d:
            del d[key]
            if not d:
                del self.faults[kind]
            self.get_logger().info(f'{kind} cleared: {key}')
            self._diagnostics()

    def _crank_lost(self, why):
        if self.crank_lost:
            return
        self.crank_lost = True
        self._raise('crank_signal_lost', 'crank', why + '; every valve commanded CLOSE, scheduling stopped')
        for v in self.valves.values():
            self._send(v, SolenoidCommand.CLOSE, self.last_clock, v.target_close, self.last_clock)
            v.sent_open_for = v.sent_close_for = -math.inf
            v.unanswered.clear()

    def _no_signal(self, t):
        """A crank state flagged crank_signal false: a tick without the sensor signal."""
        self.ticks_without_signal += 1
        if self.last_crank_t is not None and self.ticks_without_signal > self.mon['crank_timeout_ticks']:
            self._crank_lost(f'{self.ticks_without_signal} clock ticks (to t = {t:.4f} s) '
                             f'without the crank signal since t = {self.last_crank_t:.4f} s')

    def _watchdog(self):
        now = time.monotonic()
        gap, self._last_watch = now - self._last_watch, now
        if gap > 0.5 * self.mon['crank_timeout_wall']:
            return  # this process itself was paused: no evidence about the crank
        if self.last_crank_wall is not None and now - self.last_crank_wall > self.mon['crank_timeout_wall']:
            self._crank_lost(f'no crank state for {now - self.last_crank_wall:.2f} s of wall time '
                             f'(limit {self.mon["crank_timeout_wall"]} s)')

    # scheduling -----------------------------------------------------------------
    def _time_to(self, target, angle, speed, accel, setpoint):
        """Time until the crank reaches `target` [s], following the speed ramp."""
        return crank_time_to((target - angle) % CYCLE, speed, accel, setpoint)

    def _on_crank(self, msg: CrankState):
        t = stamp_to_s(msg.header.stamp)
        self.last_crank_wall = time.monotonic()  # the crank node is alive
        self.last_clock = max(self.last_clock, t)
        try:
            if not msg.crank_signal:
                self._no_signal(t)
                return
            self.last_crank_t = t
            self.ticks_without_signal = 0
            if self.crank_lost:
                self.crank_lost = False
                self._clear('crank_signal_lost', 'crank')
            self._schedule(msg, t)
        finally:  # lockstep: this crank state has been acted on
            self.reached_pub.publish(Clock(clock=msg.header.stamp))

    def _schedule(self, msg: CrankState, t: float):
        w = msg.speed
        self.cycle = msg.cycle
        t_prev, w_prev = self.prev_crank
        self.prev_crank = (t, w)
        accel = ramp_rate(t_prev, w_prev, t, w)
        if w <= 1.0:
            return
        if abs(w - self.speed) > 1e-9:
            self.speed = w
            self._apply_map(w * 60 / (2 * math.pi))
        timeout = self.mon['event_timeout_cycles'] * CYCLE / w
        for v in self.valves.values():
            if t - v.unanswered_open > timeout:
                self._raise('no_valve_events', v.valve_id,
                            f'no event {t - v.unanswered_open:.4f} s after the OPEN at {v.unanswered_open:.4f} s '
                            '(stuck spool or lost valve signal)')
            t_open = t + self._time_to(v.target_open, msg.angle, w, accel, msg.speed_setpoint)
            exec_open = t_open - v.d_open
            if exec_open >= t and exec_open - t <= self.lead and t_open > v.sent_open_for + 0.5 * CYCLE / w:
                self._send(v, SolenoidCommand.OPEN, exec_open, v.target_open, t, v.target_lift)
                if v.hold is not None:  # partial lift: the HOLD that stops the valve at its target
                    self._send(v, SolenoidCommand.HOLD, exec_open + v.hold[0], v.target_open, t, v.target_lift)
                    v.hold_used[exec_open] = v.hold[0]
                    while len(v.hold_used) > 8:
                        del v.hold_used[next(iter(v.hold_used))]
                v.sent_open_for = t_open
                if len(v.unanswered) < 64:  # (a stuck valve: the oldest is what counts)
                    v.unanswered.append(exec_open)
            t_close = t + self._time_to(v.target_close, msg.angle, w, accel, msg.speed_setpoint)
            exec_close = t_close - v.d_close
            if (exec_close >= t and exec_close - t <= self.lead and v.sent_open_for < t_close
                    and t_close > v.sent_close_for + 0.5 * CYCLE / w
                    and exec_close > v.sent_open_for - v.d_open):
                self._send(v, SolenoidCommand.CLOSE, exec_close, v.target_close, t)
                v.sent_close_for = t_close

    def _send(self, v, command, exec_time, target, now, target_lift=0.0):
        v.seq += 1
        m = SolenoidCommand(valve_id=v.valve_id, command=command, execution_time=exec_time,
                            sequence=v.seq, cycle=self.cycle, target_angle=target, target_lift=target_lift)
        m.header.stamp = s_to_stamp(now)
        self.pubs[v.cylinder].publish(m)

    # events ---------------------------------------------------------------------
    def _on_event(self, e: ValveEvent):
        v = self.valves.get(e.valve_id)
        if v is None or not (math.isfinite(e.opening_time) and math.isfinite(e.closing_time)):
            return
        if math.isfinite(e.open_command_time):
            v.answered(e.open_command_time)
        self._clear('no_valve_events', v.valve_id)
        d_open = e.opening_time - e.open_command_time
        d_close = e.closing_time - e.close_command_time
        v.errors_deg.append((math.degrees(angle_error(e.opening_angle, e.target_opening_angle)),
                             math.degrees(angle_error(e.closing_angle, e.target_closing_angle))))
        if math.isfinite(e.min_supply_pressure) and e.min_supply_pressure < self.mon['supply_pressure_min']:
            self._raise('supply_pressure_low', v.valve_id,
                        f'supply pressure fell to {e.min_supply_pressure / 1e6:.2f} MPa '
                        f'(limit {self.mon["supply_pressure_min"] / 1e6:.2f} MPa)')
        else:
            self._clear('supply_pressure_low', v.valve_id)
        if d_open > self.mon['slow_spool_factor'] * self.d_open0:
            self._raise('slow_spool', v.valve_id, f'opening delay {d_open * 1e3:.3f} ms, nominal '
                        f'{self.d_open0 * 1e3:.3f} ms (limit x{self.mon["slow_spool_factor"]})')
        else:
            self._clear('slow_spool', v.valve_id)
        if self._near_tdc(v, e.opening_angle, e.closing_angle):
            self._raise('clash_risk', v.valve_id,
                        f'open from {math.degrees(e.opening_angle):.1f} to {math.degrees(e.closing_angle):.1f} '
                        f'deg, within {self.mon["clash_margin_deg"]} deg of the gas-exchange TDC at '
                        f'{math.degrees(v.offset):.0f} deg')
        else:
            self._clear('clash_risk', v.valve_id)
        # adapt only on plausible delays: an actuation that began before a plant (re)joined,
        # or was cut short by a forced CLOSE, says nothing about the hydraulic delay
        if self.closed_loop and 0.0 < d_open < 4 * self.d_open0 and 0.0 < d_close < 4 * self.d_close0:
            v.d_open += self.gain * (d_open - v.d_open)
            v.d_close += self.gain * (d_close - v.d_close)
            d_used = v.hold_used.pop(e.open_command_time, None)
            if (v.hold is not None and d_used is not None and abs(e.target_lift - v.target_lift) < 1e-9
                    and math.isfinite(e.peak_lift)):
                # from the HOLD delay that produced this peak, not the newest one: at speed the
                # next OPEN and HOLD are sent before this event arrives, and correcting the newest
                # delay again would count the last correction twice (the loop then oscillates)
                d_hold = d_used + self.gain * (v.target_lift - e.peak_lift) / v.hold[1]
                v.hold = (min(max(d_hold, 0.0), 4 * self.d_open0), v.hold[1])

    def _near_tdc(self, v, opening, closing) -> bool:
        """True if [TDC - margin, TDC + margin] meets the open window [opening, closing]."""
        m = math.radians(self.mon['clash_margin_deg'])
        length = (closing - opening) % CYCLE
        d = (v.offset - m - opening) % CYCLE
        return d <= length or d >= CYCLE - 2 * m

    def _diagnostics(self):
        lvl = (DiagnosticStatus.ERROR if ERROR_FAULTS & set(self.faults) else
               DiagnosticStatus.WARN if self.faults else DiagnosticStatus.OK)
        msg = '; '.join(f'{k}: {", ".join(sorted(d))}' for k, d in sorted(self.faults.items())) or 'ok'
        st = DiagnosticStatus(name='hvts/ecu', hardware_id='ecu', level=lvl, message=msg)
        worst = max((max(abs(a), abs(b)) for v in self.valves.values() for a, b in v.errors_deg[-1:]),
                    default=math.nan)
        st.values = [KeyValue(key='worst_last_timing_error_deg', value=f'{worst:.4f}'),
                     KeyValue(key='crank_signal', value='lost' if self.crank_lost else 'ok')]
        st.values += [KeyValue(key=f'{k}/{key}', value=text) for k, d in sorted(self.faults.items())
                      for key, text in sorted(d.items())]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = s_to_stamp(self.last_clock)
        self.diag_pub.publish(arr)


def main(args=None):
    from .common import run_node
    return run_node(EcuNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
