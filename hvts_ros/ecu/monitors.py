"""The ECU's monitors: the fault kinds it raises (FaultKind), their levels, the thresholds
(MONITOR, the run-time parameters of ecu_node: hvts_ros/parameters.py), the
book of standing faults with raise and clear (FaultBook), and the checks that need nothing but
their inputs.

A fault is raised per (kind, key), the key a valve id, 'crank' or 'ecu'; raising it again with
another message replaces the message without counting it again; it clears when its condition
is gone. Each raise and clear is a FaultChange in the output of the core call that made it.

  crank_signal_lost   crank_timeout_ticks crank states in a row flagged crank_signal false
                      (counted, not timed: an ECU lagging behind a fast lockstep does not take
                      its own lag for a loss), or no crank state for crank_timeout_wall of wall
                      time (at least 1 s longer than a lockstep crank waits on a silent plant):
                      every valve is commanded CLOSE at once and scheduling stops until the
                      crank state comes back (ERROR);
  supply_pressure_low an event reports a supply pressure below supply_pressure_min (ERROR);
  slow_spool          a measured opening delay above slow_spool_factor x the feed-forward's at
                      the actuation's HOLD delay (WARN);
  no_valve_events     a valve commanded OPEN has sent no event for event_timeout_cycles engine
                      cycles: stuck spool or lost valve signal (ERROR);
  clash_risk          a valve above the timing threshold within clash_margin_deg of the TDC of
                      the gas exchange of its cylinder (ERROR);
  lead_time_short     lead_time shorter than the crank's tick: the ECU schedules with two ticks
                      until lead_time is set (ERROR, key 'ecu');
  speed_beyond_map    the engine speed above the highest at which every valve type the map
                      opens fully reaches its stroke before its CLOSE acts
                      (timing_map.full_lift_limit): the closing timing cannot be met (ERROR,
                      key 'crank'; cleared below the limit);
  crank_time_jump     a crank state more than max_crank_step after the last one, or behind it,
                      that engine.RunGuard does not take for another genuine clock: refused and
                      counted (WARN, key 'crank');
  duplicate_valve_events  a second event answering the same OPEN: two plants simulate one valve
                      (ERROR; the duplicate is not used; cleared after DUPLICATE_CLEAR events in
                      a row without one);
  lift_off_target     a partial lift more than lift_tolerance from its target while the learning
                      holds its HOLD delay at an end of the branch: the plant is not its model, or
                      the target is out of its reach (WARN; cleared by a peak within tolerance).

Which injected plant fault each kind is expected to detect: hvts_ros/faults.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from ..engine import CYCLE
from ..parameters import MONITOR  # noqa: F401 (the thresholds: run-time parameters of ecu_node)
from ..schema import ERROR, OK, WARN


class FaultKind(StrEnum):
    """The faults the ECU raises (a str: FaultChange.kind and the keys of EcuCore.faults compare
    equal to their names)."""
    CRANK_SIGNAL_LOST = 'crank_signal_lost'
    SUPPLY_PRESSURE_LOW = 'supply_pressure_low'
    SLOW_SPOOL = 'slow_spool'
    NO_VALVE_EVENTS = 'no_valve_events'
    CLASH_RISK = 'clash_risk'
    LEAD_TIME_SHORT = 'lead_time_short'
    SPEED_BEYOND_MAP = 'speed_beyond_map'
    CRANK_TIME_JUMP = 'crank_time_jump'
    DUPLICATE_VALVE_EVENTS = 'duplicate_valve_events'
    LIFT_OFF_TARGET = 'lift_off_target'

    @property
    def level(self) -> int:
        """ERROR or WARN: the diagnostic level of this fault raised."""
        return ERROR if self in ERROR_FAULTS else WARN


ERROR_FAULTS = frozenset({FaultKind.CRANK_SIGNAL_LOST, FaultKind.SUPPLY_PRESSURE_LOW, FaultKind.NO_VALVE_EVENTS,
                          FaultKind.CLASH_RISK, FaultKind.LEAD_TIME_SHORT, FaultKind.DUPLICATE_VALVE_EVENTS,
                          FaultKind.SPEED_BEYOND_MAP})
DUPLICATE_CLEAR = 4  # events in a row without a duplicate that clear duplicate_valve_events


@dataclass(frozen=True)
class FaultChange:
    """A fault raised (message set) or cleared (message None)."""
    kind: FaultKind
    key: str                # valve id, or 'crank'
    message: str | None
    level: int              # ERROR, WARN (raised) or OK (cleared)

    @property
    def raised(self) -> bool:
        return self.message is not None


class FaultBook:
    """The faults standing, kind -> {key: message} (`active`), and how often each kind was
    raised (`counts`)."""

    def __init__(self):
        self.active: dict[FaultKind, dict[str, str]] = {}
        self.counts: dict[FaultKind, int] = {}

    def raise_fault(self, out: list, kind: FaultKind | str, key: str, message: str):
        """Raise (or re-word) a fault: a FaultChange to `out` when (kind, key) was not standing."""
        kind = FaultKind(kind)
        d = self.active.setdefault(kind, {})
        if d.get(key) != message:
            if key not in d:
                self.counts[kind] = self.counts.get(kind, 0) + 1
                out.append(FaultChange(kind, key, message, kind.level))
            d[key] = message

    def clear(self, out: list, kind: FaultKind | str, key: str):
        """Clear a standing fault: a FaultChange (level OK) to `out`; nothing if it was not standing."""
        d = self.active.get(kind)
        if d and key in d:
            del d[key]
            if not d:
                del self.active[kind]
            out.append(FaultChange(FaultKind(kind), key, None, OK))

    def standing(self, kind: FaultKind | str, key: str) -> bool:
        return key in self.active.get(kind, {})

    @property
    def level(self) -> int:
        """ERROR if an ERROR kind stands, WARN if another does, else OK."""
        return ERROR if ERROR_FAULTS & set(self.active) else WARN if self.active else OK


# checks ---------------------------------------------------------------------------
def check_speed(book: FaultBook, out: list, rpm: float, limit, resolution: float, top_rpm: float):
    """speed_beyond_map raised above limit (timing_map.full_lift_limit's: None or (rpm, valve
    type, peak lift [m] at top_rpm)) by more than resolution [rpm], cleared below it."""
    if limit is not None and rpm > limit[0] + resolution:
        top, kind, peak = limit
        book.raise_fault(out, FaultKind.SPEED_BEYOND_MAP, 'crank',
                         f'engine speed {rpm:.0f} rpm is above {top:.0f} rpm, the highest at which the '
                         f'{kind} valves reach their stroke before their CLOSE acts with the timing map\'s '
                         f'full lift (peak {peak * 1e3:.2f} mm at {top_rpm:.0f} rpm): the closing timing '
                         'cannot be met (lower the speed, or give the map a partial lift there)')
    elif book.standing(FaultKind.SPEED_BEYOND_MAP, 'crank'):
        book.clear(out, FaultKind.SPEED_BEYOND_MAP, 'crank')


def check_lead(book: FaultBook, out: list, lead: float, tick: float) -> float:
    """The lead to schedule with [s]: lead_time, or two ticks while lead_time_short stands
    (lead_time shorter than the crank tick, tick inf: not known yet)."""
    if not math.isfinite(tick) or lead >= tick:
        book.clear(out, FaultKind.LEAD_TIME_SHORT, 'ecu')
        return lead
    book.raise_fault(out, FaultKind.LEAD_TIME_SHORT, 'ecu',
                     f'lead_time {lead:g} s is shorter than the crank tick {tick:g} s: an '
                     f'execution time between two ticks would never be sent; scheduling with '
                     f'{2 * tick:g} s until lead_time is set')
    return 2.0 * tick


def check_answered(book: FaultBook, out: list, t: float, valve_id: str, unanswered_open: float, timeout: float):
    """no_valve_events raised when the oldest OPEN no event answered (its execution time, inf:
    none) lies more than timeout [s] before sim time t (cleared by the event: on_event)."""
    if t - unanswered_open > timeout:
        book.raise_fault(out, FaultKind.NO_VALVE_EVENTS, valve_id,
                         f'no event {t - unanswered_open:.4f} s after the OPEN at {unanswered_open:.4f} s '
                         '(stuck spool or lost valve signal)')


def near_tdc(offset: float, opening: float, closing: float, margin_deg: float) -> bool:
    """True if [TDC - margin, TDC + margin] meets the open window [opening, closing] [rad], TDC
    the gas-exchange TDC at engine angle offset [rad]."""
    m = math.radians(margin_deg)
    length = (closing - opening) % CYCLE
    d = (offset - m - opening) % CYCLE
    return d <= length or d >= CYCLE - 2 * m


def check_event(book: FaultBook, out: list, mon: dict, valve_id: str, offset: float, e, d_open: float,
                d_open_ff: float):
    """The checks of one valve event (a ValveEvent's fields) against the thresholds mon (MONITOR
    names): supply_pressure_low, slow_spool (measured opening delay d_open against the
    feed-forward's d_open_ff [s]) and clash_risk (offset: the gas-exchange TDC [rad]), each
    raised or cleared, in that order."""
    if math.isfinite(e.min_supply_pressure) and e.min_supply_pressure < mon['supply_pressure_min']:
        book.raise_fault(out, FaultKind.SUPPLY_PRESSURE_LOW, valve_id,
                         f'supply pressure fell to {e.min_supply_pressure / 1e6:.2f} MPa '
                         f'(limit {mon["supply_pressure_min"] / 1e6:.2f} MPa)')
    else:
        book.clear(out, FaultKind.SUPPLY_PRESSURE_LOW, valve_id)
    if d_open > mon['slow_spool_factor'] * d_open_ff:
        book.raise_fault(out, FaultKind.SLOW_SPOOL, valve_id, f'opening delay {d_open * 1e3:.3f} ms, nominal '
                         f'{d_open_ff * 1e3:.3f} ms (limit x{mon["slow_spool_factor"]})')
    else:
        book.clear(out, FaultKind.SLOW_SPOOL, valve_id)
    if near_tdc(offset, e.opening_angle, e.closing_angle, mon['clash_margin_deg']):
        book.raise_fault(out, FaultKind.CLASH_RISK, valve_id,
                         f'open from {math.degrees(e.opening_angle):.1f} to {math.degrees(e.closing_angle):.1f} '
                         f'deg, within {mon["clash_margin_deg"]} deg of the gas-exchange TDC at '
                         f'{math.degrees(offset):.0f} deg')
    else:
        book.clear(out, FaultKind.CLASH_RISK, valve_id)


def check_lift(book: FaultBook, out: list, valve_id: str, e, held_back: bool, tolerance: float, branch):
    """lift_off_target of one partial-lift event: cleared by a peak within tolerance [m] of its
    target, raised by one further off while the learning held its HOLD delay at an end of the
    branch (held_back; branch: the valve's partial_lift.HoldBranch)."""
    miss = e.peak_lift - e.target_lift
    if abs(miss) <= tolerance:
        book.clear(out, FaultKind.LIFT_OFF_TARGET, valve_id)
    elif held_back:
        book.raise_fault(out, FaultKind.LIFT_OFF_TARGET, valve_id,
                         f'peak lift {e.peak_lift * 1e3:.3f} mm for a target of {e.target_lift * 1e3:.3f} mm '
                         f'with the HOLD delay at the end of its branch ({branch.delay[0] * 1e3:.4f} to '
                         f'{branch.top * 1e3:.4f} ms): the plant is not its model (set its parameters) '
                         'or cannot reach the target')


def ecu_health(core) -> tuple[int, str, list[tuple[str, str]]]:
    """(level, message, [(key, value)]) for hvts/ecu on /diagnostics."""
    lvl = core.book.level
    msg = '; '.join(f'{k}: {", ".join(sorted(d))}' for k, d in sorted(core.faults.items())) or 'ok'
    worst = max((max(abs(a), abs(b)) for v in core.valves.values() for a, b in list(v.errors_deg)[-1:]),
                default=math.nan)
    values = [('worst_last_timing_error_deg', f'{worst:.4f}'),
              ('crank_signal', 'lost' if core.crank_lost else 'ok'),
              ('crank_states_refused', str(core.crank_states_refused)),
              ('events_of_other_epoch', str(core.events_other_epoch)),
              ('events_unmatched', str(core.events_unmatched)),
              ('events_refused', str(core.events_refused)),
              ('events_dropped', str(core.events_dropped)),
              ('rail_batches_refused', str(core.rail_batches_refused)),
              ('commands_revised', str(sum(v.revised for v in core.valves.values()))),
              ('ecu_epoch', str(core.epoch))]
    values += [(f'faults_raised/{k}', str(n)) for k, n in sorted(core.fault_counts.items())]
    values += [(f'commands_revised/{vid}', str(v.revised)) for vid, v in core.valves.items() if v.revised]
    values += [(f'rail_pressure_pa/{rid}', f'{tr.newest[1]:.0f}') for rid, tr in sorted(core.rails.items())]
    values += [(f'{k}/{key}', text) for k, d in sorted(core.faults.items()) for key, text in sorted(d.items())]
    return lvl, msg, values
