"""The schedule: one valve's timing strategy (ValveSchedule), the room to change when and how
the ECU switches a valve. EcuCore asks it at every crank state for the commands due (plan) and
hands it every plausible event (learn).

For each valve it keeps the hydraulic delays from command to timing-threshold crossing (delays.py): the
feed-forward's (feedforward.delay_table at the valve's parameters, the plant's own once
EcuCore.set_valve_params has them; the closing delay taken at the time from OPEN to CLOSE) plus
a learned bias (closed loop: bias <- bias + loop_gain (measured - feed-forward), learned at the
rail's reference pressure), with the shares of the rail pressure (sensitivity x (predicted -
reference)) and of the cylinder's gas load (per map point, interpolated in the speed).
EcuCore sends a command at execution_time = t_target - delay once that is less than the lead
ahead. The delays are hydraulic (seconds), so they carry over a speed change.

Partial lift: per map point a HOLD delay (partial_lift.hold_delay, then learned from every
event's peak lift along the branch's slope, spread over the map points by their
interpolation weights and clamped to the branch); a plant whose branch ends before its
model's caps the delays (hold_cap) once a longer HOLD peaked lower by HOLD_FALL. A target
moved by up to HOLD_KEEP keeps its learned delay. A target beyond the branch's reach is a
ParameterError naming {kind}_lift[i], and nothing changes.

Each command sent is kept by its sequence (the last SENT_KEPT, with what it was sent with:
Sent), for the event that answers it.

Revisions (revise): a command sent and not yet due whose target time, predicted again from the
newest crank state, moved by more than the threshold (the crank's speed or acceleration changed
after it was sent: a set point change) is sent again at the moved time, with its delay as sent,
naming the one it supersedes; an OPEN's HOLD moves with it.

Work only where a command may be due (plan, revise): each schedule keeps, for its OPEN and for
its CLOSE, the earliest sim time at which that command may need work (wake_open, wake_close),
reckoned when its part of plan runs at crank state t, with the execution time E and the target
time T found then: E - lead - WAKE_MARGIN while its target awaits a command not yet missed (t <=
E + WAKE_MARGIN); else the next chance comes with the crank past T: for the OPEN, max(T, E' -
lead) - WAKE_MARGIN, E' the next target's execution time at the same delay; for the CLOSE
(whose next one waits for the next OPEN), T - WAKE_MARGIN. A wake holds while the execution
times move by less than WAKE_MARGIN, that is while
- the crank keeps the course at constant speed of the state it was reckoned on, within
  CRANK_DRIFT, with the same lead (EcuCore; else every valve is planned);
- nothing the commands are timed from changes: targets, map weights, delays (parameters, lift
  map, HOLD delays learnt, gas loads, rail attachment), the commands sent or revised (each
  plans both parts at the next crank state: replan); a bias learnt moves the wakes earlier by
  as much as it moves the execution times (learn);
- on a rail, the pressures predicted stay in the band within which the delay moves by less
  than RAIL_SHARE (rail_moved): the OPEN's delay is linear in the pressure (slope supply_open),
  the CLOSE's solves an equation in it and moves, to first order, by its slope over 1 + the
  slope of the delay over the OPEN -> CLOSE time, which close_delay's secant step bounds below
  by CLOSE_SLOPE_FLOOR: a band of RAIL_SHARE x CLOSE_SLOPE_FLOOR / the largest slope of the
  closing tables with the gas load's correction (close_rail_slope).
revise looks only at a valve with a command not yet due (due_until), and not while the crank
keeps the course on which it found every command within a quarter of its threshold (quiet).
The rail pressures dp_open and dp_close are those plan last predicted (the d_open property's;
dp_close for a CLOSE whose target awaited its command).
"""
from __future__ import annotations

import math
from collections import OrderedDict, deque
from dataclasses import replace
from typing import NamedTuple

from ..engine import CYCLE, CrankTrack, crank_time_to, cylinder_offset, parse_valve_id
from ..model.params import ParameterError, ValveParams
from ..schema import Command
from .delays import CLOSE_SLOPE_FLOOR, ValveDelays
from .feedforward import SupplySensitivity, delay_table, supply_sensitivity
from .gas_delays import GasDelays
from .rail_track import rail_dp
from .partial_lift import HOLD_FALL, HOLD_SAME, HoldBranch, HoldPoint, hold_branch, hold_delay

OPEN, CLOSE = Command.OPEN, Command.CLOSE
HOLD_KEEP = 0.5e-3  # [m] a lift target moved by up to this keeps its learned HOLD delay
HISTORY = 64  # timing errors kept per valve
SENT_KEPT = 64  # commands kept per valve for the events that answer them (about 20 cycles)
# [s] a command's part of plan runs from this long before its execution time less the lead (or
# its target time): more than its execution time moves between two plans of it (the crank's
# drift within CRANK_DRIFT, the delays with the rail within RAIL_SHARE)
WAKE_MARGIN = 0.3e-3
CRANK_DRIFT = 1e-6  # [s] a crank state keeps the course when its angle lies within this time of it
RAIL_SHARE = 0.25e-3  # [s] a delay may move this much with the rail pressure between two plans of its command


class Sent(NamedTuple):
    """A command sent to one valve, kept by its sequence for the event that answers it (a
    NamedTuple: one is made for every command sent)."""
    command: Command
    execution_time: float          # [s]
    hold_delay: float = math.nan   # HOLD: its delay after the OPEN [s]
    weights: tuple = ()            # HOLD: the map weights it was sent with
    rail_dp: float = math.nan      # OPEN, CLOSE: rail pressure predicted for it - the reference [Pa]
    gas: float = 0.0               # OPEN, CLOSE: the gas load's share of the delay it was sent with [s]
    target: float = math.nan       # the crank angle it aims at [rad]
    t_target: float = math.nan     # the time predicted for the target when it was sent (or revised) [s]
    cycle: int = 0                 # the engine cycle of its target [1]
    target_lift: float = 0.0       # OPEN, HOLD: the peak lift aimed at [m] (0: full lift)


class ValveSchedule(ValveDelays):
    """Bookkeeping of one valve: targets, delays (ValveDelays), HOLD delays, what has been sent."""

    def __init__(self, valve_id: str, n_cyl: int, tmap: dict, params: ValveParams | None = None):
        self.valve_id = valve_id
        self.cylinder, self.kind, _ = parse_valve_id(valve_id)
        self.offset = cylinder_offset(self.cylinder, n_cyl)
        self.target_open = self.target_close = 0.0
        self.params = params or ValveParams()
        self.table = delay_table(params)           # feed-forward delays
        self.bias_open = self.bias_close = 0.0     # learned: measured - feed-forward [s]
        self.open_exec = -math.inf                 # execution time of the last OPEN sent [s]
        self.sent_open_for = -math.inf   # target time of the last OPEN sent
        self.sent_close_for = -math.inf
        # (sequence, execution time) of the OPENs sent that no event has answered yet, oldest
        # first (with the lead, the next OPEN goes out before the event of the last one is in)
        self.unanswered: deque[tuple[int, float]] = deque(maxlen=64)
        self.last_answered = 0         # open_sequence of the last event used (0: none)
        self.clean_events = 0          # events in a row that answered an OPEN of their own
        self.seq = 0
        self.errors_deg: deque[tuple[float, float]] = deque(maxlen=HISTORY)  # (opening, closing)
        self.target_lift = 0.0   # peak lift aimed at now [m]; 0: full lift
        self.hold_points: list[HoldPoint] | None = None  # per map point; None: full lift
        self.branch: HoldBranch | None = None   # of self.params, once a lift map needs it
        self.open_hold = math.nan  # HOLD delay sent with the last OPEN [s] (nan: full lift)
        self.hold_cap = math.inf   # the plant's own branch ends before this HOLD delay [s] (learned)
        self.hold_seen: list[tuple[float, float]] = []  # (HOLD delay [s], peak [m]) of the last two
        self.weights: list[tuple[int, float]] = [(0, 1.0)]
        self.sent: OrderedDict[int, Sent] = OrderedDict()  # sequence -> the last SENT_KEPT commands
        self.newest: dict[Command, int] = {}  # command -> sequence of the newest of it sent (or revised)
        self.revised = 0               # commands revised (sent again, superseding one not yet due) [1]
        self.rail: str | None = None    # the supply rail feeding it (None: its own regulated supply)
        self.sens: SupplySensitivity | None = None  # of self.params, once a rail feeds it
        # rail pressure predicted - sens.p_ref at the next OPEN, CLOSE when plan last predicted it [Pa]
        self.dp_open = self.dp_close = 0.0
        self.gas: list[GasDelays] | None = None  # per map point, the cylinder's gas load (None: no gas load)
        # the earliest sim times at which the OPEN's and the CLOSE's parts of plan may have work
        # [s] (-inf: at the next crank state; see the module docstring)
        self.wake_open = self.wake_close = self.wake = -math.inf  # (wake: the earlier of the two)
        # [Pa] the rail's predicted pressure less the reference within which wake_open, wake_close hold
        self.open_dp_band = self.close_dp_band = (-math.inf, math.inf)
        self.p_band = (math.inf, -math.inf)  # [Pa] the rail pressures within both (empty: rail_moved decides)
        self.open_d_lo = -math.inf  # [s] d_open is not below this while wake_open holds
        self._close_slope: tuple = (None, 0.0)  # (sensitivity it is of, close_rail_slope's table bound)
        self.due_until = -math.inf  # [s] the latest execution time of the commands sent (revise: none after it)
        self.quiet = None  # (course, threshold) on which revise has nothing to do (revise)

    def replan(self) -> None:
        """Something plan's commands depend on changed: both its parts run at the next crank state."""
        self.wake_open = self.wake_close = self.wake = -math.inf

    def rail_moved(self, p_lo: float, p_hi: float) -> None:
        """The rail pressures now predicted for this valve lie within [p_lo, p_hi] [Pa] (nan: none,
        scheduled at the reference): each part of plan whose band (within which its delay moves by
        less than RAIL_SHARE) they leave runs at the next crank state."""
        if self.sens is None:
            return
        lo, hi = (p_lo - self.sens.p_ref, p_hi - self.sens.p_ref) if p_lo == p_lo else (0.0, 0.0)
        if lo < self.open_dp_band[0] or hi > self.open_dp_band[1]:
            self.wake_open = self.wake = -math.inf
        if lo < self.close_dp_band[0] or hi > self.close_dp_band[1]:
            self.wake_close = self.wake = -math.inf

    def plan(self, t: float, crank: CrankTrack, lead: float, half: float, rail_p, send) -> None:
        """The commands due at the crank state of sim time t [s]: the OPEN (with its HOLD for a
        partial lift) and the CLOSE whose execution time, the target time predicted by crank less
        the delay, lies within lead [s] ahead, each once per target (a target within half [s] of
        the last one sent is that one). send(command, execution_time, target_angle, target_lift)
        sends one (and records it: record); rail_p(at) is the rail pressure predicted at time
        `at` [Pa] (rail_track.rail_forecasts; None: none), asked for a valve on a rail only.
        Each command's part runs only from its wake on (wake_open, wake_close: the module
        docstring) and reckons it anew; the commands are those of running both at every crank
        state."""
        m = WAKE_MARGIN
        opened = t >= self.wake_open
        if opened:
            t_open = t + crank.time_to(self.target_open)
            if self.sens is not None:  # the rail pressure at the OPEN's execution
                self.dp_open = rail_dp(self, rail_p, t_open - self.d_open0)
            awaits = t_open > self.sent_open_for + half
            d_open, slope = self._open_delay()
            exec_open = t_open - d_open if awaits else -math.inf
            if exec_open >= t and exec_open - t <= lead:
                send(Command.OPEN, exec_open, self.target_open, self.target_lift, t_open)
                h = self.hold
                self.open_hold = h.delay if h is not None else math.nan
                self.unanswered.append((self.seq, exec_open))  # (bounded: a stuck valve's oldest is what counts)
                if h is not None:  # partial lift: the HOLD that stops the valve at its target
                    send(Command.HOLD, exec_open + h.delay, self.target_open, self.target_lift, t_open)
                    self.keep(self.seq, self.sent[self.seq]._replace(hold_delay=h.delay, weights=tuple(self.weights)))
                self.sent_open_for = t_open
                self.open_exec = exec_open
                awaits = False
                self.wake_close = -math.inf  # (what the CLOSE is timed from moved)
            if awaits and t <= exec_open + m:
                self.wake_open = exec_open - lead - m
            else:  # the next target's execution, once the crank is past this one
                c = crank.latest
                t_next = t + crank_time_to((self.target_open - c.angle) % CYCLE + CYCLE, c.speed, c.accel, c.setpoint)
                self.wake_open = max(t_open, t_next - d_open - lead) - m
            self.open_dp_band = self._band(self.dp_open, slope)
            self.open_d_lo = d_open - RAIL_SHARE  # (for the CLOSE's guard, below: room for the rail and rounding)
        if t >= self.wake_close:
            t_close = t + crank.time_to(self.target_close)
            # the cheap tests first: the rail pressure and the delay (pure, and the costly part of
            # a tick) only for a target that has no command yet
            awaits = self.sent_open_for < t_close and t_close > self.sent_close_for + half
            if awaits and self.sens is not None:
                self.dp_close = rail_dp(self, rail_p, t_close - self.d_close0)
            exec_close = t_close - self.close_delay(t_close) if awaits else -math.inf
            if (exec_close >= t and exec_close - t <= lead
                    and (exec_close > self.sent_open_for - self.open_d_lo
                         or exec_close > self.sent_open_for - self._d_open_now(opened, t, crank, rail_p))):
                send(Command.CLOSE, exec_close, self.target_close, 0.0, t_close)
                self.sent_close_for = t_close
                awaits = False
            self.wake_close = exec_close - lead - m if awaits and t <= exec_close + m else t_close - m
            self.close_dp_band = self._band(self.dp_close, self.close_rail_slope() / CLOSE_SLOPE_FLOOR
                                            if awaits and self.sens is not None else 0.0)
        self.wake = min(self.wake_open, self.wake_close)
        if self.sens is not None:
            p = self.sens.p_ref
            self.p_band = (p + max(self.open_dp_band[0], self.close_dp_band[0]),
                           p + min(self.open_dp_band[1], self.close_dp_band[1]))

    def _band(self, dp: float, slope: float) -> tuple[float, float]:
        """The rail pressures less the reference [Pa] within which a delay of this slope [s/Pa] at
        dp [Pa] moves by less than RAIL_SHARE (everything at slope 0)."""
        if not slope:
            return -math.inf, math.inf
        half = RAIL_SHARE / abs(slope)
        return dp - half, dp + half

    def _d_open_now(self, opened: bool, t: float, crank: CrankTrack, rail_p) -> float:
        """d_open at the rail pressure predicted now for the next OPEN (opened: plan's OPEN part has
        predicted it at this crank state already)."""
        if not opened and self.sens is not None:
            self.dp_open = rail_dp(self, rail_p, t + crank.time_to(self.target_open) - self.d_open0)
        return self.d_open

    def record(self, command, exec_time: float, target: float = math.nan, t_target: float = math.nan,
               cycle: int = 0, target_lift: float = 0.0) -> int:
        """A command sent: its sequence (the next), kept with what it was sent with (Sent)."""
        self.seq = seq = self.seq + 1
        command = command if command.__class__ is Command else Command(command)
        if command is OPEN:
            dp, gas = self.dp_open, self._gas_at(0)
        elif command is CLOSE:
            dp, gas = self.dp_close, self._gas_at(1)
        else:
            dp, gas = math.nan, 0.0
        self.keep(seq, Sent(command, exec_time, math.nan, (), dp if self.sens is not None else math.nan, gas, target,
                            t_target, cycle, target_lift))  # (Sent's fields in order: positional costs less)
        self.newest[command] = seq
        if exec_time > self.due_until:
            self.due_until = exec_time
        return seq

    def record_revision(self, sent: Sent) -> int:
        """A revision sent: its sequence (the next), kept with what it was sent with."""
        self.seq += 1
        self.keep(self.seq, sent)
        self.newest[sent.command] = self.seq
        self.due_until = max(self.due_until, sent.execution_time)
        self.replan()
        return self.seq

    def revise(self, t: float, crank: CrankTrack, threshold: float, half: float, send, course=None) -> None:
        """Re-time the OPEN (with its HOLD) and the CLOSE sent and not yet due at the crank state of
        sim time t [s] whose target time, predicted from crank, moved by more than threshold [s]
        (and less than half [s]: the target is still the one it was sent for) since it was sent:
        send(sequence, Sent, execution_time) sends the revision of the command kept as sequence
        (and records it: record_revision), at the moved time with its delay as sent (the delays are
        hydraulic), not before t. course: the crank's course (EcuCore._on_course, None: none): when
        every command looked at moved by at most a quarter of threshold, revise has nothing to do
        while the course and threshold stay (quiet: the course's states lie within an eighth of
        threshold of it, their predictions of a target within a quarter of each other's, so none
        of these moves, nor that of a command sent on the course, comes to threshold)."""
        quiet = course is not None
        for command in (Command.OPEN, Command.CLOSE):
            seq = self.newest.get(command)
            s = self.sent.get(seq) if seq is not None else None
            if s is None or not s.execution_time > t or not math.isfinite(s.t_target):
                continue
            t_new = t + crank.time_to(s.target)
            move = t_new - s.t_target
            if not threshold < abs(move) < half:
                quiet = quiet and abs(move) <= 0.25 * threshold
                continue
            exec_new = max(s.execution_time + move, t)
            hold_seq = self.newest.get(Command.HOLD) if command == Command.OPEN else None
            held = self.sent.get(hold_seq) if hold_seq is not None and hold_seq > seq else None
            send(seq, s._replace(execution_time=exec_new, t_target=t_new), exec_new)
            self.revised += 1
            if command == Command.OPEN:
                self.unanswered = deque(((self.seq, exec_new) if q == seq else (q, e) for q, e in self.unanswered),
                                        maxlen=self.unanswered.maxlen)
                self.sent_open_for, self.open_exec = t_new, exec_new
                if held is not None and held.execution_time > t:  # the HOLD after its OPEN moves with it
                    hold_new = max(held.execution_time + (exec_new - s.execution_time), t)
                    send(hold_seq, held._replace(execution_time=hold_new, t_target=t_new), hold_new)
                    self.revised += 1
            else:
                self.sent_close_for = t_new
        self.quiet = (course, threshold) if quiet else None

    @property
    def unanswered_open(self) -> float:
        """Execution time of the oldest OPEN not answered by an event [s] (inf: none)."""
        return self.unanswered[0][1] if self.unanswered else math.inf

    def answered(self, open_sequence: int):
        """An event for the OPEN of open_sequence answers it and every earlier one."""
        while self.unanswered and self.unanswered[0][0] <= open_sequence:
            self.unanswered.popleft()

    def keep(self, sequence: int, sent: Sent):
        self.sent[sequence] = sent
        while len(self.sent) > SENT_KEPT:
            self.sent.popitem(last=False)

    def forget_sent(self):
        self.sent_open_for = self.sent_close_for = -math.inf
        self.unanswered.clear()
        self.newest.clear()  # (a new run, or every valve closed: nothing sent before is re-timed)
        self.due_until = -math.inf
        self.replan()

    def check_lift_map(self, lifts: list[float], params: ValveParams | None = None):
        """ParameterError naming {kind}_lift[i], its value and the reachable range if a target
        lies beyond the branch of params (default: the valve's own)."""
        if not any(lifts):
            return
        p = params or self.params
        br = hold_branch(p)
        for i, lift in enumerate(lifts):
            if br is None:
                raise ParameterError(f'{self.kind}_lift[{i}]', lift, '0 (full lift)', f'{self.valve_id} has '
                                     'no rising branch of peak lift over the HOLD delay')
            lo, hi = br.reach
            if not lo <= lift <= hi:
                raise ParameterError(f'{self.kind}_lift[{i}]', lift, f'[{lo:.5f}, {hi:.5f}] m (or 0 for full lift)',
                                     f'the peak lifts of the monotonic branch of HOLD delays of {self.valve_id} '
                                     'with its parameters')

    def set_lift_map(self, lifts: list[float]):
        """Per-map-point lift targets; a point whose target moved by up to HOLD_KEEP keeps
        its learned delay (shifted along its slope, within the branch), others are found
        offline. ParameterError (nothing changes) for a target beyond the branch's reach."""
        if not any(lifts):
            self.hold_points = None
            self.replan()
            return
        self.check_lift_map(lifts)
        self.replan()
        self.branch = br = hold_branch(self.params)
        old = self.hold_points or []
        pts = []
        for i, lift in enumerate(lifts):
            p = old[i] if i < len(old) else None
            if p is not None and abs(lift - p.lift) <= HOLD_KEEP:
                pts.append(HoldPoint(lift, br.clamp(p.delay + (lift - p.lift) / p.slope), p.slope))
            else:  # (a copy: the cached one stays as found)
                pts.append(replace(hold_delay(round(lift, 7), self.params, f'{self.kind}_lift[{i}]')))
        self.hold_points = pts

    @property
    def hold(self) -> HoldPoint | None:
        """The HOLD delay at the current speed (None: full lift)."""
        if self.hold_points is None:
            return None
        pts = [(self.hold_points[i], w) for i, w in self.weights]
        return HoldPoint(sum(p.lift * w for p, w in pts), sum(p.delay * w for p, w in pts),
                         sum(p.slope * w for p, w in pts))

    def learn_hold(self, d_used: float, weights, target: float, peak: float, gain: float) -> bool:
        """Correct the map points of one actuation from its peak lift, along the branch's
        slope at the delay used and within the branch (past its end the peak falls and the
        correction would run away). The plant's own branch may end earlier than its
        model's: when of the last two actuations of distinct delays the longer one peaked
        lower (by HOLD_FALL), the longer one lies past the plant's branch end, which caps
        the delays from then on, and the next delay steps back below the shorter one by
        their distance (it may lie past the end too). True if a clamp held a point back."""
        pts, br = self.hold_points, self.branch
        if pts is None or br is None or any(i >= len(pts) for i, _ in weights):
            return False
        self.replan()
        seen = self.hold_seen
        if seen and abs(d_used - seen[-1][0]) < HOLD_SAME:
            seen[-1] = (d_used, peak)  # (an actuation in flight sent with the same delay)
        else:
            seen.append((d_used, peak))
            del seen[:-2]
        here = sum(pts[i].delay * w for i, w in weights)
        (d1, p1), (d2, p2) = sorted(seen) if len(seen) == 2 else (seen[0], seen[0])
        if d2 > d1 and p2 < p1 - HOLD_FALL:
            self.hold_cap = min(self.hold_cap, d2 - HOLD_SAME)
            e = d1 - (d2 - d1) - here
        else:
            lift_now = sum(pts[i].lift * w for i, w in weights)  # (the map may have moved since)
            e = d_used + (gain * (target - peak) + lift_now - target) / br.slope_at(d_used) - here
        norm = sum(w * w for _, w in weights)
        clamped = False
        for i, w in weights:
            wanted = pts[i].delay + w * e / norm
            pts[i].delay = min(br.clamp(wanted), max(self.hold_cap, float(br.delay[0])))
            pts[i].slope = br.slope_at(pts[i].delay)
            clamped |= pts[i].delay != wanted
        return clamped

    def learn(self, e, opened: Sent, closed: Sent, held: Sent | None, d_open_ff: float, gain: float,
              dp_open: float = 0.0, dp_close: float = 0.0) -> bool | None:
        """The closed loop from one event (a ValveEvent's fields) of a plausible actuation: the
        biases move by gain x the residuals against the feed-forward of the actuation's own HOLD
        delay (d_open_ff: its opening delay as sent), taken at the reference pressure (dp_open,
        dp_close: the rail pressure at the OPEN's and the CLOSE's time less the reference [Pa]);
        a partial lift corrects its HOLD delays (learn_hold). Returns learn_hold's answer, None
        when the event was no partial lift."""
        bias_open, bias_close = self.bias_open, self.bias_close
        d_open = e.opening_time - e.open_command_time
        d_close = e.closing_time - e.close_command_time
        h_used = held.hold_delay if held is not None else math.nan
        open_for = e.close_command_time - e.open_command_time
        if self.sens is not None:  # the delays at the reference pressure: the bias is the model's error
            d_open -= self.supply_open(h_used) * dp_open
            d_close -= self.rail_close_share(open_for, h_used, dp_close)
        self.bias_open += gain * (d_open - d_open_ff - self.bias_open)
        self.bias_close += gain * (d_close - self.close_delay0(open_for, h_used) - closed.gas - self.bias_close)
        # the execution times move by the biases' change, the CLOSE's (to first order) by at most
        # its change over CLOSE_SLOPE_FLOOR (module docstring): the wakes come as much earlier
        self.wake_open -= abs(self.bias_open - bias_open)
        self.wake_close -= abs(self.bias_close - bias_close) / CLOSE_SLOPE_FLOOR
        self.wake = min(self.wake_open, self.wake_close)
        self.open_d_lo -= abs(self.bias_open - bias_open)
        if held is not None and e.target_lift > 0.0 and math.isfinite(e.peak_lift):
            # from the HOLD delay that produced this peak, not the newest one: at speed the
            # next OPEN and HOLD are sent before this event arrives, and correcting the newest
            # delay again would count the last correction twice (the loop then oscillates)
            return self.learn_hold(held.hold_delay, list(held.weights), e.target_lift, e.peak_lift, gain)
        return None

    def set_targets(self, open_deg: float, close_deg: float, weights):
        self.replan()
        self.target_open = (self.offset + math.radians(open_deg)) % CYCLE
        self.target_close = (self.offset + math.radians(close_deg)) % CYCLE
        self.weights = weights
        h = self.hold
        self.target_lift = h.lift if h is not None else 0.0

    def set_params(self, params: ValveParams, tmap: dict):
        """Feed-forward from the plant's parameters: nominal delays (the closed loop starts
        over) and HOLD delays found anew."""
        if params == self.params:
            return
        self.check_lift_map(tmap[f'{self.kind}_lift'], params)  # (before anything changes)
        self.replan()
        self.params = params
        self.table = delay_table(params)
        self.sens = supply_sensitivity(params) if self.rail is not None else None
        self.bias_open = self.bias_close = 0.0
        self.hold_points = self.branch = None
        self.hold_cap, self.hold_seen = math.inf, []
        self.set_lift_map(tmap[f'{self.kind}_lift'])
