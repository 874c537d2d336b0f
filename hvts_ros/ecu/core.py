"""EcuCore: the ECU over plain values (no ROS), composing the timing map, the feed-forward, the
schedule of each valve, rail tracking and the monitors. ecu_node is its ROS adapter.

    core = EcuCore(cylinders=4, valves_per_cylinder=4)
    out = core.on_crank(t, angle, speed, setpoint, cycle, acceleration=a)  # -> EcuOutput(commands, faults)
    core.hold_event(event); faults = core.take_events_due(t, previous)   # events, by the hand-over rule
    out = core.watchdog(now)                                              # wall-clock crank watchdog

What it promises:
- at each crank state, for each valve, the OPEN (with a HOLD for a partial lift) and CLOSE whose
  execution time (target time predicted with engine.CrankTrack from the newest crank state, less
  the valve's delay) lies within the lead ahead, each once per target (schedule.ValveSchedule),
  worked out only for the valves whose next command may be due (schedule: the wakes; a crank
  state off the course at constant speed of the one they were reckoned from, within
  schedule.CRANK_DRIFT, or another lead, has every valve planned);
- every command carries the ECU's epoch (its start time) and a sequence per valve; an event is
  matched to its commands by (ecu_epoch, sequence), never by time. An event of another epoch is
  counted (events_of_other_epoch), one naming no OPEN kept is counted (events_unmatched); neither
  is used;
- events are held until the crank state that may use them (hold_event) and handed over by one
  rule in every hosting (take_events_due), so that lockstep runs are reproducible;
- the closed loop learns from plausible delays only (between 0 and 4x the feed-forward's:
  others come from actuations cut short or begun before a plant joined);
- run-time changes (configure) are checked in full before any is made: a ParameterError names the
  first bad value and nothing changes;
- the faults of monitors.FaultKind, raised and cleared in the output of the call that found them.
"""
from __future__ import annotations

import functools
import math
import operator
import time
from dataclasses import dataclass
from itertools import repeat
from typing import NamedTuple

import numpy as np

from ..engine import CYCLE, CrankTrack, RunGuard, angle_error, rad_s_to_rpm, valve_ids
from ..model.cylinder import CylinderParams
from ..model.params import ParameterError, ValveParams
from ..parameters import CYLINDERS, LOOP, VALVES_PER_CYLINDER
from ..schema import Command
from .closed_loop import use_event
from .events import EventInbox
from .feedforward import supply_sensitivity
from .gas_delays import GAS_LOADS
from .partial_lift import held_supply_sensitivity
from .monitors import (MONITOR, FaultBook, FaultChange, FaultKind, check_answered, check_lead, check_speed,
                       ecu_health, near_tdc)
from .rail_track import RailTrack, attach_rail, rail_forecasts
from .schedule import CRANK_DRIFT, Sent, ValveSchedule
from .timing_map import (DEFAULT_MAP, LIMIT_RESOLUTION, TIMING, TOP_RPM, _map_key, full_lift_limit, map_weights,
                         validate_timing_map)

NO_FORECAST = (None, math.nan, math.nan)  # a valve whose rail has no forecast (rail_track.rail_forecasts)
CYCLE_MAX = 2**64 - 1  # [1] the largest crank cycle (CrankState.cycle, uint64); the count wraps to 0


class EcuCommand(NamedTuple):
    """One solenoid command to send (the fields of hvts_msgs/SolenoidCommand). A NamedTuple: made
    for every command sent, a quarter of a frozen dataclass's cost."""
    valve_id: str
    cylinder: int
    command: Command
    execution_time: float   # [s]
    sequence: int           # per valve and epoch, from 1 [1]
    ecu_epoch: int          # the sending ECU's start time [ns since the Unix epoch]
    cycle: int              # engine cycle [1]
    target_angle: float     # [rad]
    target_lift: float      # [m], 0: full lift
    stamp: float            # sim time of sending [s]
    supersedes: int = 0     # sequence of the command not yet due that this one re-times (0: none) [1]


@dataclass
class EcuOutput:
    commands: list
    faults: list


class EcuCore:
    """The ECU's logic over plain values; see the module docstring."""

    def __init__(self, cylinders: int = 4, valves_per_cylinder: int = 4, timing_map: dict | None = None,
                 closed_loop: bool = True, loop_gain: float = 0.8, lead_time: float = 0.025,
                 revise_threshold_deg: float = 0.05,
                 monitor: dict | None = None, epoch: int | None = None, rail_feedforward: bool = True,
                 gas_load: str = 'none', cylinder: CylinderParams | None = None):
        CYLINDERS.check(cylinders)
        VALVES_PER_CYLINDER.check(valves_per_cylinder)
        if gas_load not in GAS_LOADS:
            raise ParameterError('gas_load', gas_load, ' or '.join(repr(c) for c in GAS_LOADS))
        # the engine's cylinders as the plants have them (plant.PlantCore's gas_load, cylinder)
        self.gas_cylinder = (None if gas_load == 'none'
                             else (cylinder or CylinderParams()).replace(combustion=gas_load).validate())
        self.n_cyl = cylinders
        self.map = validate_timing_map(dict(DEFAULT_MAP, **(timing_map or {})))
        self.closed_loop = bool(closed_loop)
        self.rail_feedforward = bool(rail_feedforward)  # False: rail samples are ignored
        self.rails: dict[str, RailTrack] = {}  # rail id -> its samples, for the rails feeding our valves
        self.gain = LOOP['loop_gain'].check(loop_gain)
        self.lead = LOOP['lead_time'].check(lead_time)
        self.revise_deg = LOOP['revise_threshold_deg'].check(revise_threshold_deg)
        self.mon = {k: p.default for k, p in MONITOR.items()}
        for k, v in (monitor or {}).items():
            self.set_monitor(k, v)
        self.epoch = time.time_ns() if epoch is None else int(epoch)
        self.valves = {vid: ValveSchedule(vid, cylinders, self.map)
                       for vid in valve_ids(cylinders, valves_per_cylinder)}
        self._limit = None             # full-lift speed limit (speed_limit()), None: not yet known
        self.crank = CrankTrack(maxlen=1)
        self._course = None  # (t, angle, speed, lead, threshold) the valves' wakes were reckoned on (_on_course)
        self.cycle = 0
        self.angle = 0.0  # [rad] crank angle of the newest crank state
        self.speed = 0.0
        self.rpm = 0.0
        self.last_crank_t = None       # sim time of the last crank state with the signal
        self.last_clock = -math.inf    # sim time of the last crank state accepted
        self.last_crank_wall = None    # wall time it arrived
        self.tick = math.inf           # shortest step seen between crank states [s]
        self.ticks_without_signal = 0
        self.crank_lost = False
        self.crank_states_refused = 0
        self.rail_batches_refused = 0  # rail batches stamped out of the running clock's reach (on_rail)
        self.run_guard = RunGuard()    # when a crank state behind the running clock starts a new run
        # per valve: the commands sent before the current run (the clock's start as this ECU
        # heard it: its first crank state, or one that took the clock back); EcuProgress carries it
        self.sent_before_run = dict.fromkeys(self.valves, 0)
        self.crank_wait = 0.0          # how long a lockstep crank waits on a silent plant [s] (0: unknown)
        self.events_other_epoch = 0    # events answering another ECU's commands (not used)
        self.events_unmatched = 0      # events of this epoch naming no OPEN kept (not used)
        self.inbox = EventInbox(self.valves)  # events held until the crank state that may use them
        self.book = FaultBook()
        self.faults = self.book.active         # kind -> {valve, 'crank' or 'ecu': message}
        self.fault_counts = self.book.counts   # kind -> times raised
        self._last_watch = None
        for v in self.valves.values():
            v.set_lift_map(self.map[f'{v.kind}_lift'])
            v.set_gas(self.gas_cylinder, self.map)
        self._apply_map(0.0)

    # configuration --------------------------------------------------------------
    def _apply_map(self, rpm: float):
        r = self.map['timing_map_rpm']
        ang = {k: float(np.interp(rpm, r, self.map[k])) for k in TIMING}
        w = map_weights(rpm, r)
        for v in self.valves.values():
            v.set_targets(ang[f'{v.kind}_open_deg'], ang[f'{v.kind}_close_deg'], w)

    def set_timing_map(self, changes: dict):
        """Change map entries (ParameterError if the resulting map is invalid; then nothing changes)."""
        new = validate_timing_map(dict(self.map, **changes))
        for v in self.valves.values():
            v.check_lift_map(new[f'{v.kind}_lift'])
        old, self.map = self.map, new
        self._limit = None
        w = map_weights(self.rpm, new['timing_map_rpm'])
        for v in self.valves.values():
            v.weights = w
            lifts = f'{v.kind}_lift'
            if new[lifts] != old[lifts] or len(new['timing_map_rpm']) != len(old['timing_map_rpm']):
                v.set_lift_map(new[lifts])
            v.set_gas(self.gas_cylinder, new)
        self._apply_map(self.rpm)

    def configure(self, changes: dict, apply: bool = True):
        """Check (and with apply, make) run-time changes: timing-map entries (DEFAULT_MAP),
        MONITOR and LOOP settings and closed_loop; other names are not the core's and are left
        alone. ParameterError naming the first bad value, and nothing changed. What the check
        (apply=False) accepts, the apply makes: the same checks, every one before any change."""
        tmap = {k: list(v) if hasattr(v, '__len__') and not isinstance(v, str) else v
                for k, v in changes.items() if k in DEFAULT_MAP}
        if tmap:
            new = validate_timing_map(dict(self.map, **tmap))
            for v in self.valves.values():  # (the reach of a partial lift: the valve's own branch)
                v.check_lift_map(new[f'{v.kind}_lift'])
        for k, v in changes.items():
            if k in MONITOR:
                MONITOR[k].check(v)
            elif k in LOOP:
                self.check_loop(k, v)
            elif k == 'closed_loop' and not isinstance(v, bool):
                raise ParameterError(k, v, 'true or false')
        if not apply:
            return
        if tmap:
            self.set_timing_map(tmap)
        for k, v in changes.items():
            if k in MONITOR:
                self.set_monitor(k, v)
            elif k in LOOP:
                self.set_loop(k, v)
            elif k == 'closed_loop':
                self.closed_loop = v

    def set_monitor(self, name: str, value: float):
        self.mon[name] = MONITOR[name].check(value)

    def set_loop(self, name: str, value: float):
        """loop_gain, lead_time (a lead_time shorter than the crank's tick is refused) or
        revise_threshold_deg."""
        p = LOOP[name]
        value = p.check(value)
        if name == 'lead_time':
            if math.isfinite(self.tick) and value < self.tick:
                raise ParameterError(name, value, f'[{self.tick:g}, {p.hi}] {p.unit}',
                                     'not shorter than the crank tick, or commands fall between ticks')
            self.lead = value
        elif name == 'revise_threshold_deg':
            self.revise_deg = value
        else:
            self.gain = value

    def check_loop(self, name: str, value: float):
        """ParameterError if set_loop(name, value) would refuse it (nothing changes)."""
        saved = self.lead, self.gain, self.revise_deg
        try:
            self.set_loop(name, value)
        finally:
            self.lead, self.gain, self.revise_deg = saved

    def set_valve_params(self, valve_id: str, params: ValveParams):
        """The parameters of the plant of one valve: its feed-forward is computed from them."""
        v = self.valves[valve_id]
        v.set_params(params.validate(), self.map)
        self._limit = None
        v.set_gas(self.gas_cylinder, self.map)
        v.set_targets(*(float(np.interp(self.rpm, self.map['timing_map_rpm'], self.map[f'{v.kind}_{e}_deg']))
                        for e in ('open', 'close')), v.weights)

    def speed_limit(self):
        """The lowest full_lift_limit over the valves' parameter sets with the map in force: None
        (every speed up to TOP_RPM fits) or (rpm, valve type, peak lift [m] at TOP_RPM)."""
        if self._limit is None:
            key = _map_key(self.map)
            found = [lim for lim in {full_lift_limit(v.params, key) for v in self.valves.values()} if lim]
            self._limit = (min(found),) if found else (None,)
        return self._limit[0]

    def prepare_speed_limit(self) -> None:
        """Compute speed_limit() now (before the clock: it costs 0.4 s of CPU per parameter set)."""
        self.speed_limit()

    def _check_speed(self, out: list, rpm: float):
        """speed_beyond_map raised above speed_limit(), cleared below it."""
        check_speed(self.book, out, rpm, self.speed_limit(), LIMIT_RESOLUTION, TOP_RPM)

    # faults -----------------------------------------------------------------------
    def _raise(self, out: list, kind: FaultKind, key: str, message: str):
        self.book.raise_fault(out, kind, key, message)

    def _clear(self, out: list, kind: FaultKind, key: str):
        self.book.clear(out, kind, key)

    def _crank_lost(self, out: EcuOutput, why: str):
        if self.crank_lost:
            return
        self.crank_lost = True
        self._raise(out.faults, FaultKind.CRANK_SIGNAL_LOST, 'crank',
                    why + '; every valve commanded CLOSE, scheduling stopped')
        t = self.last_clock if math.isfinite(self.last_clock) else 0.0
        for v in self.valves.values():
            out.commands.append(self._command(v, Command.CLOSE, t, v.target_close, t))
            v.forget_sent()

    def on_crank_repeat(self, now: float | None = None) -> None:
        """The crank state acted on last, sent again (a lockstep crank that waits, or holds t = 0
        at its start gate): the crank is alive (now: wall time of arrival [s, monotonic]);
        nothing else changes."""
        self.last_crank_wall = time.monotonic() if now is None else now
        self.run_guard.alive(self.last_crank_wall)

    def watchdog(self, now: float | None = None) -> EcuOutput:
        """Call periodically (on a steady clock): crank_signal_lost after crank_timeout_wall
        of wall time `now` [s, monotonic] without a crank state."""
        now = time.monotonic() if now is None else now
        out = EcuOutput([], [])
        last, self._last_watch = self._last_watch, now
        if last is not None and now - last > 0.5 * self.crank_timeout():
            return out  # this process itself was paused: no evidence about the crank
        limit = self.crank_timeout()
        if self.last_crank_wall is not None and now - self.last_crank_wall > limit:
            self._crank_lost(out, f'no crank state for {now - self.last_crank_wall:.2f} s of wall time '
                                  f'(limit {limit:g} s)')
        return out

    def crank_timeout(self) -> float:
        """Wall time without a crank state that is a crank loss [s]: crank_timeout_wall, and at
        least 1 s more than a lockstep crank waits on a silent plant (crank_wait)."""
        return max(self.mon['crank_timeout_wall'], self.crank_wait + 1.0 if self.crank_wait else 0.0)

    # supply rails -------------------------------------------------------------------
    def prepare_rails(self) -> None:
        """Run the rail feed-forward's offline sensitivities of every valve now (cached), before
        the clock: at the first rail sample they stalled a realtime ECU for their runs."""
        if self.rail_feedforward:
            for v in self.valves.values():
                supply_sensitivity(v.params)
                if v.branch is not None:
                    held_supply_sensitivity(v.params)

    def on_rail(self, rail_id: str, valve_ids, t, p_rail):
        """Samples of one supply rail (a RailState message): the valves it feeds, sample times
        t [s] and rail pressures p_rail [Pa]. Rails feeding none of this ECU's valves are not
        kept; a valve moved to another rail follows it. A batch with a sample stamped more than
        max_crank_step after or before the newest crank state is refused whole and counted
        (rail_batches_refused), as it changes nothing: no plant integrates that far ahead, and a
        plant that far behind joins the clock afresh (a stray's, or a new run the ECU has not
        followed yet; kept, it would end the track's run and its history)."""
        if not self.rail_feedforward:
            return
        clock = self.last_clock
        if math.isfinite(clock) and len(t):
            step = self.mon['max_crank_step']
            hi, lo = clock + step, clock - step
            if any(map(operator.lt, repeat(hi), t)) or any(map(operator.gt, repeat(lo), t)):  # (nan: RailTrack's)
                self.rail_batches_refused += 1
                return
        track = attach_rail(self.rails, self.valves, rail_id, valve_ids)
        if track is not None:
            track.add(t, p_rail)

    # scheduling -------------------------------------------------------------------
    def on_crank(self, t: float, angle: float, speed: float, setpoint: float, cycle: int = 0,
                 crank_signal: bool = True, now: float | None = None, acceleration: float = 0.0) -> EcuOutput:
        """One crank state (sim time t [s], angle [rad], speed and its set point [rad/s],
        acceleration [rad/s^2], 0 for a crank at constant speed); now: wall time of arrival
        [s, monotonic]. Returns the commands to send."""
        out = EcuOutput([], [])
        self.last_crank_wall = time.monotonic() if now is None else now
        if not math.isfinite(t) or not (isinstance(cycle, (int, np.integer)) and 0 <= cycle <= CYCLE_MAX):
            self.crank_states_refused += 1
            return out
        step = self.mon['max_crank_step']
        if t < self.last_clock - 1e-9 or (math.isfinite(self.last_clock) and t - self.last_clock > step):
            # not the running clock: a stray's, or a restarted crank, or a clock that ran on without
            # this ECU (left out of a lockstep while it lagged, or its process stalled): RunGuard
            if self.run_guard.repeat(t):
                return out  # refused already
            if self.run_guard.other(t, self.last_crank_wall, step) is None:
                self.crank_states_refused += 1
                where = (f'{self.last_clock - t:.6g} s behind the running clock' if t < self.last_clock else
                         f'{t - self.last_clock:.6g} s after the last one (limit max_crank_step {step} s)')
                self._raise(out.faults, FaultKind.CRANK_TIME_JUMP, 'crank',
                            f'{self.crank_states_refused} crank states refused: t = {t:.6g} s is {where} (a '
                            'stray, or another clock not yet confirmed)')
                return out
            if t < self.last_clock:  # the clock went back: a new run (the crank restarted)
                for v in self.valves.values():
                    v.forget_sent()
                self.sent_before_run = {vid: v.seq for vid, v in self.valves.items()}
                self.crank = CrankTrack(maxlen=1)
                self._course = None
                self.last_clock = -math.inf
                self.last_crank_t = None
        if math.isfinite(self.last_clock) and t > self.last_clock:
            self.tick = min(self.tick, t - self.last_clock)
        self.last_clock = max(self.last_clock, t)
        self.run_guard.alive(self.last_crank_wall)
        if not crank_signal:
            self.ticks_without_signal += 1
            if self.last_crank_t is not None and self.ticks_without_signal > self.mon['crank_timeout_ticks']:
                self._crank_lost(out, f'{self.ticks_without_signal} clock ticks (to t = {t:.4f} s) '
                                      f'without the crank signal since t = {self.last_crank_t:.4f} s')
            return out
        self.last_crank_t = t
        self.ticks_without_signal = 0
        if self.crank_lost:
            self.crank_lost = False
            self._clear(out.faults, FaultKind.CRANK_SIGNAL_LOST, 'crank')
        self._schedule(out, t, angle, speed, acceleration, setpoint, cycle)
        return out

    def effective_lead(self, out: list) -> float:
        return check_lead(self.book, out, self.lead, self.tick)

    def _schedule(self, out: EcuOutput, t, angle, w, accel, setpoint, cycle):
        self.cycle = cycle
        self.angle = angle
        self.crank.add(t, angle, w, accel, setpoint)
        if w <= 1.0:
            return
        if abs(w - self.speed) > 1e-9:
            self.speed = w
            self.rpm = rad_s_to_rpm(w)
            self._apply_map(self.rpm)
        self._check_speed(out.faults, self.rpm)
        lead = self.effective_lead(out.faults)
        timeout = self.mon['event_timeout_cycles'] * CYCLE / w
        half = 0.5 * CYCLE / w
        threshold = math.radians(self.revise_deg) / w
        period = CYCLE / self.n_cyl / max(self.speed, 1.0)
        on_course = self._on_course(t, angle, w, accel, lead, threshold)
        quiet = (self._course, threshold)
        forecasts = rail_forecasts(self.rails, t, self.tick, period) if self.rails else {}
        for v in self.valves.values():
            if v.unanswered and t - v.unanswered[0][1] > timeout:  # (check_answered's own test, first)
                check_answered(self.book, out.faults, t, v.valve_id, v.unanswered_open, timeout)
            if not on_course:
                v.replan()
            elif v.sens is not None:
                _, lo, hi = forecasts.get(v.rail, NO_FORECAST)
                if not (v.p_band[0] <= lo and hi <= v.p_band[1]):
                    v.rail_moved(lo, hi)
            if t < v.due_until and v.quiet != quiet:  # (revise has work only for a command not yet due)
                v.revise(t, self.crank, threshold, half, functools.partial(self._revise, out.commands, v, t),
                         self._course)
            if t >= v.wake:
                v.plan(t, self.crank, lead, half, forecasts.get(v.rail, NO_FORECAST)[0],
                       functools.partial(self._send, out.commands, v, t))

    def _on_course(self, t: float, angle: float, w: float, accel: float, lead: float, threshold: float) -> bool:
        """True if the crank state (t [s], angle [rad], speed w [rad/s], acceleration accel
        [rad/s^2]) keeps the course at constant speed of the state the valves' wakes were reckoned
        on, within CRANK_DRIFT and an eighth of the revision threshold [s] (schedule.revise), with
        the same lead and threshold; else this state starts a new course (none while the crank
        accelerates) and False."""
        c = self._course
        if (c is not None and accel == 0.0 and w == c[2] and lead == c[3] and threshold == c[4]
                and abs(angle_error(angle, c[1] + w * (t - c[0]))) <= w * min(CRANK_DRIFT, 0.125 * threshold)):
            return True
        self._course = (t, angle, w, lead, threshold) if accel == 0.0 else None
        return False

    def _send(self, commands: list, v: ValveSchedule, now: float, command, exec_time, target, target_lift=0.0,
              t_target=math.nan):
        commands.append(self._command(v, command, exec_time, target, now, target_lift, t_target))

    def _revise(self, commands: list, v: ValveSchedule, now: float, supersedes: int, sent: Sent, exec_time: float):
        """The revision of v's command `supersedes` (kept as sent): sent again at exec_time [s]."""
        seq = v.record_revision(sent)
        commands.append(EcuCommand(v.valve_id, v.cylinder, sent.command, exec_time, seq, self.epoch, sent.cycle,
                                   sent.target, sent.target_lift, now, supersedes))

    def _command(self, v: ValveSchedule, command, exec_time, target, now, target_lift=0.0,
                 t_target=math.nan) -> EcuCommand:
        # the engine cycle of the target angle: the next one when the target lies behind the
        # crank (with the lead a command can be sent in the cycle before its target's)
        cycle = self.cycle + (1 if self.angle + (target - self.angle) % CYCLE >= CYCLE else 0)
        cycle &= CYCLE_MAX  # (the count wraps, as a uint64 counter does)
        command = command if command.__class__ is Command else Command(command)
        return EcuCommand(v.valve_id, v.cylinder, command, exec_time, v.record(command, exec_time, target, t_target,
                                                                           cycle, target_lift),
                          self.epoch, cycle, target, target_lift, now)

    # events -----------------------------------------------------------------------
    events_held = property(lambda self: self.inbox.held)
    events_refused = property(lambda self: self.inbox.refused)
    events_dropped = property(lambda self: self.inbox.dropped)

    def hold_event(self, e) -> bool:
        """Hold a valve event until the crank state that may use it (events.EventInbox.hold, the
        newest crank state and max_crank_step bounding its seating time)."""
        return self.inbox.hold(e, self.last_clock, self.mon['max_crank_step'])

    def take_events_due(self, t: float, previous: float | None = None) -> list[FaultChange]:
        """The hand-over rule of every hosting (events.EventInbox.due) at the crank state of sim
        time t (previous: the one acted on before, None for the first): the events due go to
        on_event; returns the fault changes."""
        return self._use(self.inbox.due(t, previous, self.tick))

    def take_events(self, cut: float) -> list[FaultChange]:
        """The events held that seated at or before sim time `cut` to on_event, in the order of
        their seating times (then valve ids); returns the fault changes."""
        return self._use(self.inbox.take(cut))

    def _use(self, events) -> list[FaultChange]:
        out: list[FaultChange] = []
        for e in events:
            out += self.on_event(e)
        return out

    def on_event(self, e) -> list[FaultChange]:
        """One valve event (a ValveEvent, or anything with its fields): the closed loop's use of
        it (closed_loop.use_event); returns the fault changes."""
        return use_event(self, e)

    def near_tdc(self, v: ValveSchedule, opening: float, closing: float) -> bool:
        """True if [TDC - margin, TDC + margin] meets the open window [opening, closing]."""
        return near_tdc(v.offset, opening, closing, self.mon['clash_margin_deg'])

    # reporting --------------------------------------------------------------------
    def health(self) -> tuple[int, str, list[tuple[str, str]]]:
        """(level, message, [(key, value)]) for hvts/ecu on /diagnostics (monitors.ecu_health)."""
        return ecu_health(self)
