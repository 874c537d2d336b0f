"""ECU core (no ROS): valve timing for every valve, sent ahead of time, corrected in
closed loop, and the monitoring of the valve train. ecu_node is its ROS adapter.

    core = EcuCore(cylinders=4, valves_per_cylinder=4)
    out = core.on_crank(t, angle, speed, setpoint, cycle, acceleration=a)  # -> EcuOutput(commands, faults)
    faults = core.on_event(event)                            # -> [FaultChange]
    out = core.watchdog(now)                                 # wall-clock crank watchdog

Timing map. Targets are crank angles of each cylinder's own cycle (0 = its intake TDC,
the TDC of the gas exchange), for the timing lift threshold crossing. They come from a
map over engine speed: `timing_map_rpm` and, for each of intake_open_deg,
intake_close_deg, exhaust_open_deg and exhaust_close_deg, an array of the same length,
interpolated linearly in the current speed (held constant outside the map). A one-point
map is a fixed timing. Opening must come before closing at every map point, within the
0..720 deg cycle (a closing after the next TDC is not representable and is rejected).
Cylinders are offset by the firing order 1-3-4-2.

Partial lift (through the HOLD command). intake_lift and exhaust_lift give, per map
speed, the peak lift aimed at [m]; 0 means full lift (no HOLD). For a partial lift the
ECU sends, with each OPEN, a HOLD at d_hold after it: the coil current decays, the
centring spring swings the spool back, the ports close and the oil trapped in the
chambers stops the valve. The peak lift is not monotonic in d_hold (default valve: 0.35 /
0.50 / 0.65 / 0.70 / 0.95 / 1.45 / 1.50 / 1.55 / 2.5 ms give 0.58 / 2.42 / 4.77 / 3.54 /
2.62 / 5.87 / 5.20 / 5.08 / 8.02 mm). A HOLD while the spool is still on its way lets it
coast across centre and back on its spring, the longer the later the HOLD, up to the
d_hold at which the spool just reaches its stroke stop (0.655 ms, 4.83 mm); past it the
stop throws the spool back early and the peak falls (1.2 mm within 40 us); later HOLDs
find the valve already moving and the spool rebounding on its stop, and the curve has
more rising and falling branches. The ECU uses only the first rising branch
(hold_branch): from lift-off to that first maximum, the peak strictly rising, scanned
offline with the valve's parameters in HOLD_SCAN steps, its end refined by golden
section. Targets must lie in its reach, [1.5 mm, the peak HOLD_TOP_MARGIN before its end]
(4.68 mm for the default valve); others are refused with a ParameterError naming
{kind}_lift[i], the value and the reach, at configuration and for a plant's parameters
that do not reach a target. d_hold is kept per map point, interpolated in the speed like
the targets. Each point starts from the delay bisected inside the scan's bracket of its
target (hold_delay) and is corrected from every event: the delay wanted at the event's
speed is d_used + loop_gain (target - peak) / slope, with d_used the delay sent with that
actuation's OPEN (at speed the next OPEN goes out before the event is in) and slope the
branch's at d_used; the difference to the interpolated value is spread over the map
points in proportion to their interpolation weights, and each point is clamped to the
branch (past its end the peak falls and the correction would run away). A plant's own
branch may end before its model's (a stronger solenoid): when of the last two actuations
of distinct delays the longer one peaked lower by HOLD_FALL, the longer one caps the
delays from then on (hold_cap) and the next delay steps back below the shorter one by
their distance, until the peak rises with the delay again. A target missed by more than
lift_tolerance with its point held at a clamp raises lift_off_target. A
target moved by up to HOLD_KEEP shifts the learned delay by the slope instead of
re-running the bisection. A held valve opens later (1.5 / 3 / 4.5 mm: 2.09 / 1.76 / 1.63
ms from OPEN to the threshold, against 1.50 ms at full lift), peaks about 3.1 ms after
its OPEN, settles at about two thirds of its peak (the spool overshoots centre) and stays
there (less than 0.01 mm in 12 ms), and closes from that lower lift sooner (0.9 / 1.3 /
1.6 ms from CLOSE to the threshold, against 3.8 ms): the feed-forward tabulates the
opening delay over d_hold and the closing delay over d_hold and the time from OPEN to
CLOSE (HOLD_ROWS x CLOSE_GRID), both taken at the actuation's own d_hold. With the plant
as modelled, the lockstep loop meets its targets from the first actuation (0.01 mm, 0.2
deg); see docs/time.md for the figures. A 0 and a lift cannot be mixed in one array (the
interpolation between them means nothing).

Commands. For each valve the ECU keeps the hydraulic delay from command to threshold
crossing, d_open and d_close: a feed-forward (offline runs of the physics core with the
valve's parameters, the plant's own once set_valve_params has them, else the defaults;
the closing delay tabulated over the time from OPEN to CLOSE, since a valve closed
before it has settled at full lift closes with another delay) plus a learned bias,
and sends a command with execution_time = t_target - d as soon as that time is less
than lead_time ahead. t_target is predicted with engine.CrankTrack from the newest crank
state (its speed and acceleration, the ramp up to its set point), so that the lead does
not cost accuracy while the engine speeds up. Closed loop: every event gives the
measured delays; bias <- bias + loop_gain (measured - d), for delays between 0 and 4x
their nominal value (others come from actuations cut short or begun before a plant
joined). The delays are hydraulic (seconds), so they carry over a speed change. Every
command carries the ECU's epoch (its start time), which identifies the command stream:
a restarted ECU has a later epoch and takes the valves over.

Supply rail. The delays depend on the supply pressure (default valve: -10.3 us/MPa
opening, -84 us/MPa closing from full lift), and a shared rail's pressure moves: its pump
loop's start-up dip (about -0.5 MPa over the first cycles at 7000 rpm, then a recovery of
+0.27 MPa) and dips of kPa as valves open. on_rail(rail_id, valve_ids, t, p_rail) takes a
rail's samples (RailState), as a camless ECU reads its rail pressure sensor; a valve fed by
a rail then gets d(delay)/d(supply pressure) from offline runs at its parameters
(supply_sensitivity: the paper's actuation at supply_pressure p0 (1 +- SUPPLY_STEP), the
closing one over the OPEN -> CLOSE times of the delay table). (1) Scheduling adds
sensitivity x (p_pred - p0), p_pred the rail pressure predicted at the command's execution:
from the samples up to RAIL_LAG_TICKS ticks before the crank state (those any hosting has
by then, so that lockstep runs are reproducible), the mean over the last period of the
valves' draw (720 deg / cylinders: the ripple of valves opening one after another left
out) plus its trend from the mean over the period before, extrapolated as decaying with
RAIL_TREND_TIME (a command acts about 30 ms after the newest sample it is scheduled
with, the pump loop's time scale). (2) The closed loop learns the bias at p0: before the
update the measured delay loses sensitivity x (p - p0), p the rail's pressure at the
command's time (from the RAIL_KEPT samples kept per rail, else the one predicted when it
was sent), so that a rail pressure change does not look like a delay error. With no rail
samples (no rail, or a rail feeding none of this ECU's valves) or rail_feedforward=False
nothing changes. A held valve closes from its partial lift with another slope (-25 to -90
us/MPa): its sensitivities are tabulated over the branch's HOLD delays and CLOSE times
(held_supply_sensitivity) and taken at the actuation's own HOLD delay. 16 valves on one
rail, lockstep core loop (test_ecu_rail): worst timing error from cycle 2 0.40 deg at 7000
rpm (2.07 without the rail feed-forward) and 0.35 deg at 3000 rpm; at partial lift (3 / 4
mm) 0.24 deg at 7000 rpm (0.49 without, 1.10 with the full-lift sensitivities); see
docs/time.md.

Cylinder gas loads. With gas_load ('wiebe', 'motored', 'trace'; 'none' by default) and
cylinder (model.cylinder.CylinderParams), the plants' own, the feed-forward has the cylinder
pressure on each valve head: the exhaust opens against the blowdown, 36 us later at 3000 rpm
(0.64 deg at 490 deg), 55 us at 7000 (2.3 deg at 470 deg, before the trace's blowdown). The
load depends on crank angle, so on speed: per valve and map point, gas_load_delays runs a
throwaway Valve with the trace on its head (set_cylinder_trace, set_gas_load with its
cylinder phase, set_crank at the point's speed), its lift crossing the threshold at the
map's opening and closing angles (GAS_ITER fixed-point steps on the command times); the
delays are kept as corrections to the tables at the run's own OPEN -> CLOSE time (so that
the schedule has the loaded valve's delays at the map point, the tables' interpolation
error there included) and interpolated in the speed as the map is, and so are the loaded
valve's supply-pressure sensitivities (the blowdown's exhaust, 3.5 ms after its OPEN at 7000
rpm, closes with -64 us/MPa against the table's -88). Each OPEN and CLOSE keeps the share it
was sent with (Sent.gas), from which the closed loop takes its residual. Lockstep core loop of
8 valves with the Wiebe load, 4 random crank starts (test_ecu_gas): every event within 0.000
deg at 3000 rpm and 0.015 deg at 7000 from cycle 0 (without the gas load in the feed-forward
the first exhaust openings are 0.64 / 2.20 deg late); 16 valves on one rail at 7000 rpm
0.89 deg worst from cycle 2. The map's angles, the valve's parameters and its HOLD delays at
the map points (as found offline, or learned by the time the map changes) set the runs: a
map change or a plant's parameters run them anew (about 0.8 s for 16 valves and 4 points).

Events and commands. An event names the commands it answers as the plant applied them:
ecu_epoch and the sequences of its OPEN, CLOSE and HOLD. The ECU keeps the last
SENT_KEPT commands of each valve by sequence and finds an event's commands there (the
HOLD delay and map weights an actuation was sent with come from its HOLD's record):
nothing is matched by time. An event of another epoch (an ECU before a restart, or a
second ECU) is counted (events_of_other_epoch) and not used, and so is one whose OPEN
is not a command this ECU sent and still keeps (events_unmatched).

Monitoring (kept in `faults`, reported by the adapter):
  crank_signal_lost   crank_timeout_ticks crank states in a row flagged crank_signal
                      false (counted, not timed, so that an ECU lagging behind a fast
                      lockstep does not mistake its own lag for a loss), or no crank state
                      at all for crank_timeout_wall of wall time (the crank gone; longer
                      than the crank's lockstep_timeout, 3 s by default, for which a
                      lockstep crank waits on a dead plant, and kept 1 s longer than the
                      crank's value once known, crank_wait): the ECU stops scheduling and
                      commands every valve CLOSE at once (ERROR); scheduling resumes when
                      the crank state comes back;
  supply_pressure_low an event reports a supply pressure below supply_pressure_min (ERROR);
  slow_spool          a measured opening delay above slow_spool_factor x nominal (the
                      feed-forward at the actuation's HOLD delay) (WARN);
  no_valve_events     a valve commanded OPEN has sent no event for event_timeout_cycles
                      engine cycles: stuck spool or lost valve signal (ERROR);
  clash_risk          a valve above the timing threshold within clash_margin_deg of the
                      TDC of the gas exchange of its cylinder (ERROR);
  lead_time_short     lead_time shorter than the crank's tick: an execution time could
                      fall between two ticks and its command never be sent; the ECU
                      schedules with two ticks instead until lead_time is set (ERROR);
  speed_beyond_map    the engine speed (the crank state's) above the highest at which every
                      valve type that the timing map opens fully reaches its stroke before
                      its CLOSE acts (full_lift_limit: sweep.full_lift_speed_limit of each
                      valve's parameters and the map, to LIMIT_RESOLUTION; the CLI refuses such
                      a --rpm, this is the run-time side, e.g. engine_speed_rpm set on the
                      crank): the closing timing cannot be met there, the valves close late by
                      up to tens of degrees (ERROR, key 'crank', naming the speed, the limit and
                      the valve type; cleared below the limit). The limit is computed once per
                      parameter set and map (0.4 s: prepare_speed_limit, before the clock) and
                      again after a change of either.
  crank_time_jump     a crank state more than max_crank_step after the last one, or one
                      behind it, that engine.RunGuard does not take for another genuine clock
                      (a restarted crank, or one that ran on without this ECU): a stray's,
                      which would restart the schedule on the stray's angle; another clock is
                      followed once the running one has been silent for 0.5 s of wall time and
                      3 of its states came in a row: refused and counted (WARN);
  duplicate_valve_events  a second event answering the same OPEN: two plants simulate one
                      valve (ERROR; the duplicate is not used; cleared after DUPLICATE_CLEAR
                      events in a row without one);
  lift_off_target     a partial lift more than lift_tolerance from its target while the
                      learning holds its HOLD delay at an end of the branch: the plant's branch
                      lies elsewhere than its model's (parameters not known to the ECU, wear)
                      and the target is out of its reach there (WARN; cleared by a peak within
                      lift_tolerance).
A fault clears when the condition is gone (a normal event, the crank back).
"""
from __future__ import annotations

import functools
import math
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from .engine import CYCLE, CrankTrack, RunGuard, angle_error, cylinder_offset, parse_valve_id, valve_ids
from .model.cylinder import CylinderParams, pressure_trace
from .model.equations import NB
from .model.integrator import M_PEAK_LIFT, M_T_OPEN
from .model.params import ParameterError, ValveParams
from .schema import ERROR, OK, WARN, Command, check_number

TIMING = ('intake_open_deg', 'intake_close_deg', 'exhaust_open_deg', 'exhaust_close_deg')
LIFTS = ('intake_lift', 'exhaust_lift')
# default map: later intake closing and earlier exhaust opening at speed (gas dynamics);
# 3000 rpm gives the classic 10 / 230 / 490 / 710 deg
DEFAULT_MAP = {'timing_map_rpm': [1000.0, 3000.0, 5000.0, 7000.0],
               'intake_open_deg': [10.0, 10.0, 9.0, 8.0],
               'intake_close_deg': [215.0, 230.0, 240.0, 250.0],
               'exhaust_open_deg': [500.0, 490.0, 480.0, 470.0],
               'exhaust_close_deg': [710.0, 710.0, 711.0, 712.0],
               'intake_lift': [0.0, 0.0, 0.0, 0.0],
               'exhaust_lift': [0.0, 0.0, 0.0, 0.0]}
LIFT_MIN, LIFT_MAX = 1.5e-3, 0.03  # [m] partial-lift targets allowed (0: full lift)
HOLD_KEEP = 0.5e-3  # [m] a lift target moved by up to this keeps its learned HOLD delay
MONITOR = {  # name: (default, lo, hi, unit, description)
    'supply_pressure_min': (12e6, 1e5, 1e8, 'Pa', 'supply pressure below which supply_pressure_low is raised'),
    'slow_spool_factor': (1.25, 1.0, 100.0, '1', 'measured / nominal opening delay that raises slow_spool'),
    'event_timeout_cycles': (2.0, 0.5, 1000.0, 'cycles', 'engine cycles without an event after an OPEN '
                             'that raise no_valve_events'),
    'crank_timeout_ticks': (10.0, 2.0, 1e6, 'ticks', 'crank states in a row without the crank signal '
                            'that raise crank_signal_lost'),
    'crank_timeout_wall': (5.0, 0.05, 600.0, 's', 'wall time without a crank state that raises '
                           'crank_signal_lost (longer than the crank\'s lockstep_timeout)'),
    'clash_margin_deg': (5.0, 0.0, 90.0, 'deg', 'a valve must be below the timing threshold within '
                         'this many degrees of the gas-exchange TDC'),
    'max_crank_step': (0.5, 1e-4, 100.0, 's', 'crank states further ahead of the last one are refused'),
    'lift_tolerance': (0.1e-3, 1e-6, 0.01, 'm', 'a partial lift further than this from its target, with its '
                       'HOLD delay held at the end of its branch, raises lift_off_target'),
}
LOOP = {  # name: (default, lo, hi, unit, description)
    'loop_gain': (0.8, 0.0, 1.0, '1', 'closed-loop gain on the delay error'),
    'lead_time': (0.025, 1e-4, 0.1, 's', 'commands are sent this far ahead (more than the crank '
                  'tick_period plus the latency)'),
}
ERROR_FAULTS = {'crank_signal_lost', 'supply_pressure_low', 'no_valve_events', 'clash_risk',
                'lead_time_short', 'duplicate_valve_events', 'speed_beyond_map'}
TOP_RPM = 9000.0   # [rpm] the highest engine speed the nodes accept (crank_node engine_speed_rpm)
LIMIT_RESOLUTION = 10.0  # [rpm] the resolution of the full-lift speed limit (sweep.full_lift_speed_limit)


def _map_key(tmap: dict) -> tuple:
    return tuple(sorted((k, tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in tmap.items()))


@functools.lru_cache(maxsize=32)
def full_lift_limit(params: ValveParams, map_key: tuple):
    """sweep.full_lift_speed_limit of params and the map (_map_key of it) up to TOP_RPM: None,
    or (the highest speed [rpm] at which every valve type the map opens fully reaches its stroke
    before its CLOSE acts, the valve type, its peak lift [m] at TOP_RPM). Cached: 0.4 s of CPU."""
    from .sweep import full_lift_speed_limit
    return full_lift_speed_limit(params, dict(map_key), TOP_RPM, LIMIT_RESOLUTION)
HISTORY = 64  # timing errors kept per valve
DUPLICATE_CLEAR = 4  # events in a row without a duplicate that clear duplicate_valve_events
SENT_KEPT = 64  # commands kept per valve for the events that answer them (about 20 cycles)
EVENTS_HELD = 64  # events held per valve until the crank state that may use them (a valve has 1 or 2)
CYCLE_MAX = 2**64 - 1  # [1] the largest crank cycle (CrankState.cycle, uint64); the count wraps to 0


@dataclass(frozen=True)
class EcuCommand:
    """One solenoid command to send (the fields of hvts_msgs/SolenoidCommand)."""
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


@dataclass(frozen=True)
class Sent:
    """A command sent to one valve, kept by its sequence for the event that answers it."""
    command: Command
    execution_time: float          # [s]
    hold_delay: float = math.nan   # HOLD: its delay after the OPEN [s]
    weights: tuple = ()            # HOLD: the map weights it was sent with
    rail_dp: float = math.nan      # OPEN, CLOSE: rail pressure predicted for it - the reference [Pa]
    gas: float = 0.0               # OPEN, CLOSE: the gas load's share of the delay it was sent with [s]


@dataclass(frozen=True)
class FaultChange:
    """A fault raised (message set) or cleared (message None)."""
    kind: str
    key: str                # valve id, or 'crank'
    message: str | None
    level: int              # ERROR, WARN (raised) or OK (cleared)

    @property
    def raised(self) -> bool:
        return self.message is not None


@dataclass
class EcuOutput:
    commands: list
    faults: list


@dataclass
class HoldPoint:
    """HOLD delay of one valve at one map point."""
    lift: float    # peak lift aimed at [m]
    delay: float   # OPEN -> HOLD [s]
    slope: float   # d peak / d delay [m/s]


@functools.lru_cache(maxsize=512)
def nominal_delays(params: ValveParams | None = None, switching_time: float = 4e-3) -> tuple[float, float]:
    """(OPEN command -> lift up through threshold, CLOSE command -> lift down through it) [s],
    from an offline run of the physics core with the CLOSE switching_time [s] after the OPEN
    (the closing delay depends on how far the valve has come when the CLOSE goes out)."""
    from .model.simulate import simulate
    run = simulate(params or ValveParams(), duration=switching_time + 0.012, open_at=1e-3,
                   switching_time=switching_time)
    e = run.events[0]
    return e['t_open'] - 1e-3, e['t_close'] - 1e-3 - switching_time


SWITCHING_GRID = (1.0e-3, 1.5e-3, 2.0e-3, 2.5e-3, 2.75e-3, 3.0e-3, 3.25e-3, 3.5e-3, 3.75e-3, 4.0e-3, 5.0e-3,
                  6.0e-3, 8.0e-3, 0.012, 0.02, 0.05, 0.1)  # [s] OPEN -> CLOSE intervals of the table


class DelayTable(NamedTuple):
    d_open: float          # OPEN command -> lift up through the threshold [s]
    open_for: np.ndarray   # OPEN -> CLOSE command intervals [s]
    d_close: np.ndarray    # CLOSE command -> lift down through the threshold, after each [s]


@functools.lru_cache(maxsize=64)
def delay_table(params: ValveParams | None = None) -> DelayTable:
    """The feed-forward delays from offline runs of the physics core: a valve
    closed before it has settled at full lift closes with another delay (at 7000 rpm the
    exhaust is commanded CLOSE 3.5 ms after its OPEN, 0.1 ms from where the delay falls off)."""
    rows = [nominal_delays(params, sw) for sw in SWITCHING_GRID]
    return DelayTable(rows[-1][0], np.array(SWITCHING_GRID), np.array([d_close for _, d_close in rows]))


SUPPLY_STEP = 0.02  # [1] supply pressure step (relative) of the offline runs of supply_sensitivity


class SupplySensitivity(NamedTuple):
    """How the feed-forward delays move with the supply (rail) pressure, about the pressure
    they were found at."""
    p_ref: float           # supply pressure of the feed-forward: the valve's supply_pressure [Pa]
    d_open: float          # d(opening delay) / d(supply pressure) [s/Pa]
    open_for: np.ndarray   # OPEN -> CLOSE command intervals [s] (SWITCHING_GRID)
    d_close: np.ndarray    # d(closing delay) / d(supply pressure) after each [s/Pa]

    def close_at(self, open_for: float) -> float:
        """d(closing delay) / d(supply pressure) for a CLOSE open_for [s] after the OPEN [s/Pa]."""
        return float(np.interp(open_for, self.open_for, self.d_close))


@functools.lru_cache(maxsize=64)
def supply_sensitivity(params: ValveParams | None = None) -> SupplySensitivity:
    """Central differences of the feed-forward delays over the supply pressure: the paper's
    actuation (nominal_delays, over SWITCHING_GRID) run offline at supply_pressure
    p0 (1 - SUPPLY_STEP) and p0 (1 + SUPPLY_STEP). With the defaults -10.3 us/MPa opening,
    -84 us/MPa closing from full lift (-14 to -89 us/MPa over the CLOSE times of the grid)."""
    p = params or ValveParams()
    lo, hi = (replace(p, supply_pressure=p.supply_pressure * (1.0 + s)) for s in (-SUPPLY_STEP, SUPPLY_STEP))
    span = 2.0 * SUPPLY_STEP * p.supply_pressure
    rows = [(nominal_delays(hi, sw), nominal_delays(lo, sw)) for sw in SWITCHING_GRID]
    return SupplySensitivity(p.supply_pressure, (rows[-1][0][0] - rows[-1][1][0]) / span,
                             np.array(SWITCHING_GRID), np.array([(h[1] - l[1]) / span for h, l in rows]))


RAIL_THIN = 1e-4       # [s] rail samples closer than this to the last one kept are dropped
RAIL_KEPT = 4096       # rail samples kept per rail (0.41 s at RAIL_THIN)
RAIL_LAG_TICKS = 2     # at a crank state t the ECU schedules with the rail samples up to t - 2 ticks
# [s] the trend is extrapolated as decaying with this time constant (tuned in the core loop of
# test_ecu_rail: worst at 7000 rpm 0.65 / 0.52 / 0.40 / 0.44 deg with 0.02 / 0.03 / 0.06 / 0.08 s)
RAIL_TREND_TIME = 0.06


class RailTrack:
    """The newest pressure samples of one supply rail (at most RAIL_KEPT, RAIL_THIN apart),
    as its RailState messages bring them, and the valves of ours it feeds."""

    def __init__(self, valve_ids):
        self.valve_ids = tuple(valve_ids)
        self.t = np.zeros(2 * RAIL_KEPT)
        self.p = np.zeros(2 * RAIL_KEPT)
        self.lo = self.hi = 0   # the samples kept are [lo, hi)
        self.added = 0          # samples taken in (the level and trend cache's key)
        self._trend_key, self._trend = None, (math.nan, math.nan, 0.0)

    def add(self, times, pressures):
        for t, p in zip(times, pressures):
            t, p = float(t), float(p)
            if not (math.isfinite(t) and math.isfinite(p) and p > 0.0):
                continue
            if self.hi > self.lo:
                last = self.t[self.hi - 1]
                if t < last - 1e-9:  # the clock went back: a new run
                    self.lo = self.hi = 0
                elif t < last + RAIL_THIN - 1e-9:
                    continue
            if self.hi == len(self.t):  # keep the newest RAIL_KEPT - 1 at the front
                n = RAIL_KEPT - 1
                self.t[:n], self.p[:n] = self.t[self.hi - n:self.hi], self.p[self.hi - n:self.hi]
                self.lo, self.hi = 0, n
            elif self.hi - self.lo >= RAIL_KEPT:
                self.lo += 1
            self.t[self.hi], self.p[self.hi] = t, p
            self.hi += 1
            self.added += 1

    @property
    def newest(self) -> tuple[float, float]:
        """(time [s], pressure [Pa]) of the newest sample; nan without one."""
        return (self.t[self.hi - 1], self.p[self.hi - 1]) if self.hi > self.lo else (math.nan, math.nan)

    def at(self, t: float) -> float:
        """The rail pressure at time t [Pa], interpolated; nan outside the samples kept."""
        ts = self.t[self.lo:self.hi]
        if not len(ts) or not ts[0] <= t <= ts[-1]:
            return math.nan
        return float(np.interp(t, ts, self.p[self.lo:self.hi]))

    def predict(self, known: float, t: float, period: float) -> float:
        """The rail pressure at time t [s] from the samples up to time `known` [s] [Pa]: its mean
        level and trend from the means over the last two periods of the valves' draw (period
        [s]: the means leave out the ripple of the valves opening one after another),
        the trend extrapolated as decaying with RAIL_TREND_TIME; nan without a sample."""
        key = (known, period, self.added)
        if key != self._trend_key:  # (one level and trend per crank state serves every valve)
            self._trend_key, self._trend = key, self._level_and_trend(known, period)
        t1, m1, slope = self._trend
        if slope == 0.0:
            return m1
        h = max(t - t1, 0.0)
        return m1 + slope * (0.5 * period + RAIL_TREND_TIME * (1.0 - math.exp(-h / RAIL_TREND_TIME)))

    def _level_and_trend(self, known: float, period: float) -> tuple[float, float, float]:
        """(time of the newest sample up to `known` [s], mean level over the last period [Pa],
        its slope against the period before [Pa/s]; 0 with less than two periods)."""
        ts = self.t[self.lo:self.hi]
        k = int(np.searchsorted(ts, known, side='right'))
        if k == 0:
            return math.nan, math.nan, 0.0
        t1 = float(ts[k - 1])
        ps = self.p[self.lo:self.lo + k]
        a = int(np.searchsorted(ts[:k], t1 - period, side='right'))
        m1 = float(ps[a:].mean())
        b = int(np.searchsorted(ts[:k], t1 - 2.0 * period, side='right'))
        if ts[0] > t1 - 2.0 * period + RAIL_THIN or a - b < 1 or RAIL_TREND_TIME <= 0.0:
            return t1, m1, 0.0  # (less than two periods of samples: the level only)
        return t1, m1, (m1 - float(ps[b:a].mean())) / period


GAS_LOADS = ('none',) + CylinderParams.spec()['combustion']['choices']  # the plants' gas_load choices
GAS_OPEN_AT = 1e-3   # [s] OPEN of the offline gas-load runs (as nominal_delays)
GAS_ITER = 4         # fixed-point steps of the offline gas-load runs (the last moves < 0.5 us at 7000 rpm)
GAS_RPM_MIN = 100.0  # [rpm] a map point below this is run at this speed (the crank must turn)


class GasDelays(NamedTuple):
    """One valve's delays with its cylinder's gas load at one map point, as corrections to the
    feed-forward's tables (delay_table, or hold_branch at the point's HOLD delay)."""
    d_open: float    # opening delay with the gas load - the table's [s]
    d_close: float   # closing delay with the gas load - the table's at the same OPEN -> CLOSE time [s]
    d_open_dp: float   # d(opening delay) / d(supply pressure) with the gas load - supply_sensitivity's [s/Pa]
    d_close_dp: float  # d(closing delay) / d(supply pressure) with the gas load - supply_sensitivity's [s/Pa]


@functools.lru_cache(maxsize=8)
def _cylinder_trace(cylinder: CylinderParams) -> np.ndarray:
    return pressure_trace(cylinder)


def _gas_run(p: ValveParams, close_at: float, hold_delay: float | None, load) -> tuple[float, float]:
    """(OPEN -> threshold up, CLOSE -> threshold down) [s] of one offline actuation: OPEN at
    GAS_OPEN_AT, HOLD hold_delay after it (None: full lift), CLOSE at close_at [s]; load =
    (trace, head area, port pressure, phase, crank angle at t = 0, speed): the gas load on a
    crank turning at constant speed. nan without an event."""
    from .model.valve import Valve
    v = Valve(p, validate=False)
    trace, area, p_port, phase, theta0, w = load
    v.set_cylinder_trace(trace)
    v.set_gas_load(area, p_port, phase)
    v.set_crank(0.0, theta0, w, 0.0)
    v.command(GAS_OPEN_AT, 'open')
    if hold_delay is not None:
        v.command(GAS_OPEN_AT + hold_delay, 'hold')
    v.command(close_at, 'close')
    events = v.advance_to(close_at + CLOSE_TAIL).events
    if not events:
        return math.nan, math.nan
    return events[0]['t_open'] - GAS_OPEN_AT, events[0]['t_close'] - close_at


@functools.lru_cache(maxsize=512)
def gas_load_delays(params: ValveParams, cylinder: CylinderParams, kind: str, phase: float, rpm: float,
                    open_deg: float, close_deg: float, hold_delay: float | None = None) -> GasDelays:
    """The delays of one valve at one timing-map point with its cylinder's gas load, from offline
    runs of the physics core with the cylinder's pressure trace on the valve head (kind
    'intake' or 'exhaust'; phase: its cylinder's intake TDC in the engine cycle [rad]) on a
    crank turning at rpm [rpm], the lift crossing the threshold at open_deg and close_deg [deg
    of the cylinder's cycle] (the command times found by GAS_ITER fixed-point steps from the
    delays with the load). Returned as corrections to the feed-forward's tables at the run's
    own OPEN -> CLOSE time, so that at the map point the schedule has the loaded valve's delays
    (the correction then also takes out the tables' interpolation error there: up to 10 us
    where the closing delay dips, at 3.5 ms from OPEN to CLOSE). hold_delay: OPEN -> HOLD [s]
    of a partial lift (None: full lift). The delays' supply-pressure sensitivities with the load
    too, from the last step's command times at supply_pressure p0 (1 +- SUPPLY_STEP), as
    corrections to supply_sensitivity's (or held_supply_sensitivity's): the exhaust slowed by the
    blowdown is 3.5 ms after its OPEN at 7000 rpm elsewhere on its way when its CLOSE comes
    (closing -64 us/MPa against the table's -88, opening -15 against -10). ParameterError
    naming gas_load if the loaded valve does not open and close."""
    p = params
    w = max(rpm, GAS_RPM_MIN) * 2.0 * math.pi / 60.0
    span = math.radians(close_deg - open_deg) / w  # threshold up -> threshold down [s]
    tab = delay_table(p)
    br = hold_branch(p) if hold_delay is not None else None
    if br is not None:
        ff_open = br.d_open_at(hold_delay)
        ff_close = functools.partial(br.close_delay_at, hold_delay)
    else:
        ff_open = tab.d_open
        ff_close = lambda open_for: float(np.interp(open_for, tab.open_for, tab.d_close))  # noqa: E731
    d_o, d_c = ff_open, ff_close(math.inf)
    trace = _cylinder_trace(cylinder)
    area, p_port = cylinder.head_area(kind), cylinder.port_pressure(kind)
    dd = (0.0, 0.0)
    for _ in range(GAS_ITER):
        t_open = GAS_OPEN_AT + d_o
        close_at = t_open + span - d_c
        theta0 = phase + math.radians(open_deg) - w * t_open  # the threshold crossing at open_deg
        g_o, g_c = _gas_run(p, close_at, hold_delay, (trace, area, p_port, phase, theta0, w))
        if not (math.isfinite(g_o) and math.isfinite(g_c)):
            raise ParameterError('gas_load', cylinder.combustion, 'a gas load the valve opens and closes against',
                                 f'the {kind} valve gives no event with it at {rpm:g} rpm, {open_deg:g} to '
                                 f'{close_deg:g} deg')
        dd = (g_o - ff_open, g_c - ff_close(close_at - GAS_OPEN_AT))
        # (the closing step damped: at 7000 rpm the exhaust closes where its delay falls off steeply
        # with the OPEN -> CLOSE time, and the undamped step overshoots)
        d_o, d_c = g_o, 0.5 * (d_c + g_c)
    load = (trace, area, p_port, phase, theta0, w)
    (hi_o, hi_c), (lo_o, lo_c) = (_gas_run(replace(p, supply_pressure=p.supply_pressure * (1.0 + f)), close_at,
                                           hold_delay, load) for f in (SUPPLY_STEP, -SUPPLY_STEP))
    dp = 2.0 * SUPPLY_STEP * p.supply_pressure
    open_for = close_at - GAS_OPEN_AT
    hs = held_supply_sensitivity(p) if hold_delay is not None else None
    if hs is not None:
        s_open, s_close = hs.open_at(hold_delay), hs.close_at(hold_delay, open_for)
    else:
        s = supply_sensitivity(p)
        s_open, s_close = s.d_open, s.close_at(open_for)
    return GasDelays(*dd, (hi_o - lo_o) / dp - s_open, (hi_c - lo_c) / dp - s_close)


HOLD_SCAN = 10e-6        # [s] step of the coarse scan of the peak lift over the HOLD delay
HOLD_SCAN_END = 4e-3     # [s] the scan stops here at the latest (the valve at its stroke end)
HOLD_TOP_MARGIN = 10e-6  # [s] the highest target's delay lies this far before the branch end
HOLD_FALL = 0.05e-3      # [m] a longer HOLD that peaks this much lower lies past the plant's branch end
HOLD_SAME = 1e-7         # [s] HOLD delays closer than this are one delay to the learning
HOLD_ROWS = 9            # HOLD delays of the closing-delay table along the branch
# [s] OPEN -> CLOSE intervals of the closing-delay table after a partial lift: fine where the
# valve still rebounds from its peak, held constant beyond (it has settled by then)
CLOSE_GRID = tuple(np.round(np.arange(2.0e-3, 10.01e-3, 0.25e-3), 7)) + (12e-3, 16e-3, 20e-3)
CLOSE_TAIL = 6e-3        # [s] offline runs go on this long after their CLOSE (the valve has seated)


class HoldBranch(NamedTuple):
    """The first rising branch of peak lift over the HOLD delay (see the module docstring),
    from offline runs of the physics core."""
    delay: np.ndarray       # HOLD delays of the scan on the branch [s], increasing
    peak: np.ndarray        # peak lift with each [m], strictly increasing
    d_open: np.ndarray      # OPEN command -> lift up through the threshold, with each [s]
    end: float              # the branch end: first maximum of the peak lift [s]
    top: float              # the highest delay the ECU uses: end - HOLD_TOP_MARGIN [s]
    top_peak: float         # its peak lift: the highest reachable target [m]
    rows: np.ndarray        # HOLD delays of the closing-delay table [s]
    open_for: np.ndarray    # OPEN -> CLOSE command intervals of the table [s]
    d_close: np.ndarray     # (rows, open_for): CLOSE command -> lift down through the threshold [s]

    @property
    def reach(self) -> tuple[float, float]:
        """The partial-lift targets the branch reaches [m]."""
        return max(LIFT_MIN, float(self.peak[0])), self.top_peak

    def clamp(self, d: float) -> float:
        return min(max(d, float(self.delay[0])), self.top)

    def d_open_at(self, d: float) -> float:
        return float(np.interp(d, self.delay, self.d_open))

    def slope_at(self, d: float) -> float:
        """d peak / d delay at delay d [m/s] (the scan's chord there)."""
        k = int(np.clip(np.searchsorted(self.delay, d) - 1, 0, len(self.delay) - 2))
        return float((self.peak[k + 1] - self.peak[k]) / (self.delay[k + 1] - self.delay[k]))

    def close_delay_at(self, d: float, open_for: float) -> float:
        """The closing delay of an actuation held at delay d, commanded CLOSE open_for after its OPEN [s]."""
        col = [np.interp(open_for, self.open_for, row) for row in self.d_close]
        return float(np.interp(d, self.rows, col))


def _held_runs(p: ValveParams, runs) -> list[tuple[float, float, float]]:
    """For each (d, close_at) of runs, one offline actuation: OPEN at 1 ms, HOLD d after it,
    CLOSE close_at after it (nan: none). Returns (peak lift [m], OPEN -> threshold up [s],
    CLOSE -> threshold down [s], nan without a CLOSE), the peak as the plant's event monitor
    takes it (every step). Up to NB runs at a time in one ValveBank (each bit-identical to a
    lone Valve)."""
    from .model.valve import ValveBank
    out = []
    for i0 in range(0, len(runs), NB):
        batch = runs[i0:i0 + NB]
        bank = ValveBank([p] * len(batch), decimation=1_000_000)
        end = 0.0
        for i, (d, close_at) in enumerate(batch):
            bank.command(i, 1e-3, 'open')
            bank.command(i, 1e-3 + d, 'hold')
            if math.isfinite(close_at):
                bank.command(i, 1e-3 + close_at, 'close')
            end = max(end, 1e-3 + (close_at + CLOSE_TAIL if math.isfinite(close_at) else d + 8e-3))
        _, events = bank.advance_steps(int(math.ceil(end / bank.dt)))
        for i, (d, close_at) in enumerate(batch):
            if not math.isfinite(close_at):
                m = bank.mons[i]
                out.append((float(m[M_PEAK_LIFT]), float(m[M_T_OPEN]) - 1e-3, math.nan))
            elif events[i]:
                e = events[i][0]
                out.append((e['peak_lift'], e['t_open'] - 1e-3, e['t_close'] - 1e-3 - close_at))
            else:
                out.append((0.0, math.nan, math.nan))
    return out


def _peak(p: ValveParams, d: float) -> float:
    return _held_runs(p, [(d, math.nan)])[0][0]


@functools.lru_cache(maxsize=64)
def hold_branch(params: ValveParams | None = None) -> HoldBranch | None:
    """Peak lift over the HOLD delay on its first rising branch: a coarse scan (HOLD_SCAN steps
    from lift-off to the first fall of the peak), the branch end refined by golden section,
    and the opening and closing delays along it. None if the peak never falls before the
    valve reaches its stroke end (no branch end: not a valve this ECU holds)."""
    p = params or ValveParams()
    thr = p.timing_lift_threshold
    delay, peak, d_open = [], [], []
    grid = np.arange(1, int(round(HOLD_SCAN_END / HOLD_SCAN)) + 1) * HOLD_SCAN
    fell = None
    for i0 in range(0, len(grid), NB):
        ds = grid[i0:i0 + NB]
        for d, (pk, t_open, _) in zip(ds, _held_runs(p, [(float(d), math.nan) for d in ds])):
            if pk >= thr and math.isfinite(t_open):
                if peak and pk <= peak[-1]:
                    fell = float(d)
                    break
                delay.append(float(d))
                peak.append(pk)
                d_open.append(t_open)
        if fell is not None:
            break
    if fell is None or len(delay) < 3:
        return None
    # the first maximum lies between the last two points that rose and the one that fell
    a, b = delay[-2], fell
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    while b - a > 1e-10:
        c1, c2 = b - g * (b - a), a + g * (b - a)
        pk1, pk2 = (r[0] for r in _held_runs(p, [(c1, math.nan), (c2, math.nan)]))
        a, b = (c1, b) if pk1 < pk2 else (a, c2)
    end = 0.5 * (a + b)
    top = end - HOLD_TOP_MARGIN
    keep = [i for i, x in enumerate(delay) if x < top]
    delay, peak, d_open = ([v[i] for i in keep] for v in (delay, peak, d_open))
    top_peak, t_open, _ = _held_runs(p, [(top, math.nan)])[0]
    delay.append(top)
    peak.append(top_peak)
    d_open.append(t_open)
    # closing delays over the part of the branch that targets use (from LIFT_MIN)
    first = float(np.interp(LIFT_MIN, peak, delay)) if peak[0] < LIFT_MIN < top_peak else delay[0]
    rows = np.linspace(first, top, HOLD_ROWS)
    res = _held_runs(p, [(float(r), sw) for r in rows for sw in CLOSE_GRID])
    d_close = np.array([r[2] for r in res]).reshape(len(rows), len(CLOSE_GRID))
    for row in d_close:  # a run without a closing event (none seen with the defaults): its neighbours'
        ok = np.isfinite(row)
        if not ok.any():
            return None
        row[~ok] = np.interp(np.array(CLOSE_GRID)[~ok], np.array(CLOSE_GRID)[ok], row[ok])
    return HoldBranch(np.array(delay), np.array(peak), np.array(d_open), end, top, top_peak, rows,
                      np.array(CLOSE_GRID), d_close)


class HeldSensitivity(NamedTuple):
    """How the delays of a held actuation (partial lift) move with the supply pressure, over
    the HOLD delays and OPEN -> CLOSE times of the branch's closing-delay table."""
    rows: np.ndarray       # HOLD delays [s] (HoldBranch.rows)
    d_open: np.ndarray     # d(opening delay) / d(supply pressure) with each [s/Pa]
    open_for: np.ndarray   # OPEN -> CLOSE command intervals [s] (CLOSE_GRID)
    d_close: np.ndarray    # (rows, open_for): d(closing delay) / d(supply pressure) [s/Pa]

    def open_at(self, d: float) -> float:
        return float(np.interp(d, self.rows, self.d_open))

    def close_at(self, d: float, open_for: float) -> float:
        col = [np.interp(open_for, self.open_for, row) for row in self.d_close]
        return float(np.interp(d, self.rows, col))


@functools.lru_cache(maxsize=64)
def held_supply_sensitivity(params: ValveParams | None = None) -> HeldSensitivity | None:
    """supply_sensitivity for held actuations: the branch's table runs (HOLD_ROWS x CLOSE_GRID)
    at supply_pressure p0 (1 +- SUPPLY_STEP), at the same HOLD delays (a held valve closes from
    its partial lift with -25 to -90 us/MPa, against -84 from full lift). None without a branch."""
    p = params or ValveParams()
    br = hold_branch(p)
    if br is None:
        return None
    runs = [(float(r), sw) for r in br.rows for sw in CLOSE_GRID]
    lo, hi = (_held_runs(replace(p, supply_pressure=p.supply_pressure * (1.0 + s)), runs)
              for s in (-SUPPLY_STEP, SUPPLY_STEP))
    span = 2.0 * SUPPLY_STEP * p.supply_pressure
    d = np.array([[(h[k] - l[k]) / span for h, l in zip(hi, lo)] for k in (1, 2)]).reshape(2, len(br.rows),
                                                                                       len(CLOSE_GRID))
    for row in d.reshape(-1, len(CLOSE_GRID)):  # a run without an event: its neighbours'
        ok = np.isfinite(row)
        if not ok.any():
            return None
        row[~ok] = np.interp(np.array(CLOSE_GRID)[~ok], np.array(CLOSE_GRID)[ok], row[ok])
    return HeldSensitivity(br.rows, d[0, :, -1], np.array(CLOSE_GRID), d[1])


@functools.lru_cache(maxsize=256)
def hold_delay(target_lift: float, params: ValveParams | None = None, name: str = 'lift') -> HoldPoint:
    """The delay from OPEN to HOLD on the branch whose peak lift is target_lift [s], and d peak
    / d delay there [m/s]: bracketed by the scan of hold_branch, bisected inside the bracket
    (to below a nanosecond). ParameterError naming `name` if the branch does not reach it."""
    p = params or ValveParams()
    br = hold_branch(p)
    if br is None:
        raise ParameterError(name, target_lift, '0 (full lift): this valve has no rising branch of '
                             'peak lift over the HOLD delay')
    lo_lift, hi_lift = br.reach
    if not lo_lift <= target_lift <= hi_lift:
        raise ParameterError(name, target_lift, f'[{lo_lift:.5f}, {hi_lift:.5f}] m (or 0 for full lift)',
                             'the peak lifts of the monotonic branch of HOLD delays with this valve\'s '
                             'parameters')
    k = int(np.clip(np.searchsorted(br.peak, target_lift) - 1, 0, len(br.delay) - 2))
    lo, hi = float(br.delay[k]), float(br.delay[k + 1])
    while hi - lo > 1e-10:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _peak(p, mid) < target_lift else (lo, mid)
    d = 0.5 * (lo + hi)
    return HoldPoint(target_lift, d, br.slope_at(d))


def validate_timing_map(m: dict) -> dict:
    """The map with float lists, or ParameterError naming parameter, value and range."""
    rpm = m['timing_map_rpm']
    if isinstance(rpm, (str, bytes)) or not hasattr(rpm, '__len__') or not 1 <= len(rpm) <= 64:
        raise ParameterError('timing_map_rpm', rpm, '1 to 64 speeds [rpm]')
    rpm = list(rpm)
    for i, r in enumerate(rpm):
        check_number(f'timing_map_rpm[{i}]', r, 0.0, 9000.0, 'rpm')
        if i and not r > rpm[i - 1]:
            raise ParameterError('timing_map_rpm', rpm, 'strictly increasing speeds [rpm]')
    out = {'timing_map_rpm': [float(r) for r in rpm]}
    for k in TIMING + LIFTS:
        lift = k in LIFTS
        lo, hi, unit = (LIFT_MIN, LIFT_MAX, 'm') if lift else (0.0, 720.0, 'deg')
        v = m[k]
        if isinstance(v, (str, bytes)) or not hasattr(v, '__len__') or len(v) != len(rpm):
            raise ParameterError(k, v, f"{len(rpm)} {'lifts, each 0 (full lift) or' if lift else 'angles'} "
                                 f'in [{lo}, {hi}] {unit} (one per timing_map_rpm entry)')
        v = list(v)
        for i, a in enumerate(v):
            if lift and isinstance(a, (int, float)) and not isinstance(a, bool) and a == 0.0:
                continue  # full lift
            check_number(f'{k}[{i}]', a, lo, hi, unit + (' (or 0 for full lift)' if lift else ''))
        if lift and 0.0 in v and any(a != 0.0 for a in v):
            raise ParameterError(k, v, f'all 0 (full lift) or all in [{LIFT_MIN}, {LIFT_MAX}] m',
                                 'a 0 and a lift cannot be interpolated')
        out[k] = [float(a) for a in v]
    for kind in ('intake', 'exhaust'):
        for i, (o, c) in enumerate(zip(out[f'{kind}_open_deg'], out[f'{kind}_close_deg'])):
            if not o < c:
                raise ParameterError(f'{kind}_close_deg[{i}]', c, f'({o}, 720] deg',
                                     f'after {kind}_open_deg[{i}] at {rpm[i]} rpm')
    return out


def map_weights(rpm: float, map_rpm) -> list[tuple[int, float]]:
    """Linear-interpolation weights (map index, weight) of speed rpm over map_rpm (held
    constant outside it), as np.interp uses them."""
    n = len(map_rpm)
    if rpm <= map_rpm[0] or n == 1:
        return [(0, 1.0)]
    if rpm >= map_rpm[-1]:
        return [(n - 1, 1.0)]
    j = int(np.searchsorted(map_rpm, rpm, side='right'))
    w = (rpm - map_rpm[j - 1]) / (map_rpm[j] - map_rpm[j - 1])
    return [(j - 1, 1.0 - w), (j, w)]


class ValveSchedule:
    """Bookkeeping of one valve: targets, delays, HOLD delays, what has been sent."""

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
        self.rail: str | None = None    # the supply rail feeding it (None: its own regulated supply)
        self.sens: SupplySensitivity | None = None  # of self.params, once a rail feeds it
        self.dp_open = self.dp_close = 0.0  # rail pressure predicted - sens.p_ref at the next OPEN, CLOSE [Pa]
        self.gas: list[GasDelays] | None = None  # per map point, the cylinder's gas load (None: no gas load)

    @property
    def d_open0(self) -> float:
        """Feed-forward opening delay [s]."""
        return self.table.d_open

    @property
    def d_close0(self) -> float:
        """Feed-forward closing delay of a valve settled at full lift [s]."""
        return float(self.table.d_close[-1])

    def d_open_ff(self, hold_delay: float = math.nan) -> float:
        """Feed-forward opening delay of an actuation held hold_delay [s] after its OPEN
        (nan: full lift): a valve held early crosses the threshold later."""
        if math.isfinite(hold_delay) and self.branch is not None:
            return self.branch.d_open_at(hold_delay)
        return self.table.d_open

    def close_delay0(self, open_for: float, hold_delay: float = math.nan) -> float:
        """Feed-forward closing delay for a CLOSE open_for [s] after the OPEN, of an actuation
        held hold_delay [s] after its OPEN (nan: full lift): a valve closes from its partial
        lift sooner, and its delay follows the rebound from its peak."""
        if math.isfinite(hold_delay) and self.branch is not None:
            return self.branch.close_delay_at(hold_delay, open_for)
        return float(np.interp(open_for, self.table.open_for, self.table.d_close))

    def close_delay(self, t_close: float) -> float:
        """The closing delay to schedule for a closing (threshold crossing) at t_close [s]
        after the last OPEN sent (the delay and the CLOSE time depend on each other:
        fixed-point steps from the settled delay, each far below a microsecond off at the
        table's steepest)."""
        gas = self.gas_close
        d = self.close_delay0(math.inf, self.open_hold) + gas + self.bias_close + self.rail_close(math.inf)
        if math.isfinite(self.open_exec):
            for _ in range(2 if math.isnan(self.open_hold) else 3):
                open_for = t_close - d - self.open_exec
                d = self.close_delay0(open_for, self.open_hold) + gas + self.bias_close + self.rail_close(open_for)
        return d

    def _gas_at(self, field: int) -> float:
        """Field `field` of GasDelays interpolated at the current speed (0: no gas load)."""
        return sum(self.gas[i][field] * w for i, w in self.weights) if self.gas is not None else 0.0

    @property
    def gas_open(self) -> float:
        """The gas load's share of the opening delay at the current speed [s] (0: no gas load)."""
        return self._gas_at(0)

    @property
    def gas_close(self) -> float:
        """The gas load's share of the closing delay at the current speed [s] (0: no gas load)."""
        return self._gas_at(1)

    def set_gas(self, cylinder: CylinderParams | None, tmap: dict):
        """The gas load's share of the delays at each map point (gas_load_delays at the point's
        speed, angles and HOLD delay, with this valve's parameters and cylinder phase); cylinder
        None or a head without area: no gas load."""
        if cylinder is None or cylinder.head_area(self.kind) == 0.0:
            self.gas = None
            return
        holds = [h.delay for h in self.hold_points] if self.hold_points is not None else None
        opens, closes = tmap[f'{self.kind}_open_deg'], tmap[f'{self.kind}_close_deg']
        self.gas = [gas_load_delays(self.params, cylinder, self.kind, self.offset, rpm, opens[i], closes[i],
                                    holds[i] if holds is not None else None)
                    for i, rpm in enumerate(tmap['timing_map_rpm'])]

    def rail_close(self, open_for: float) -> float:
        """The closing delay's change with the rail pressure predicted for the next CLOSE, a CLOSE
        open_for [s] after its OPEN [s] (0 without a rail)."""
        return self.supply_close(open_for, self.open_hold) * self.dp_close if self.sens is not None else 0.0

    def held_sens(self, hold_delay: float) -> HeldSensitivity | None:
        return (held_supply_sensitivity(self.params)
                if math.isfinite(hold_delay) and self.branch is not None else None)

    def supply_open(self, hold_delay: float = math.nan) -> float:
        """d(opening delay) / d(supply pressure) [s/Pa] of an actuation held hold_delay [s] after
        its OPEN (nan: full lift), with the gas load's correction at the current speed; a valve on a
        rail only."""
        hs = self.held_sens(hold_delay)
        return (hs.open_at(hold_delay) if hs is not None else self.sens.d_open) + self._gas_at(2)

    def supply_close(self, open_for: float, hold_delay: float = math.nan) -> float:
        """d(closing delay) / d(supply pressure) [s/Pa] for a CLOSE open_for [s] after the OPEN of
        an actuation held hold_delay [s] after it (nan: full lift), with the gas load's correction at
        the current speed; a valve on a rail only."""
        hs = self.held_sens(hold_delay)
        return (hs.close_at(hold_delay, open_for) if hs is not None else self.sens.close_at(open_for)) + self._gas_at(3)

    @property
    def d_open(self) -> float:
        """OPEN command -> threshold crossing, as scheduled now (at the current HOLD delay and the
        rail pressure predicted for the next OPEN) [s]."""
        h = self.hold
        rail = (self.supply_open(h.delay if h is not None else math.nan) * self.dp_open
                if self.sens is not None else 0.0)
        return self.d_open_ff(h.delay if h is not None else math.nan) + self.gas_open + self.bias_open + rail

    @property
    def d_close(self) -> float:
        return self.d_close0 + self.bias_close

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
            return
        self.check_lift_map(lifts)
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

    def set_targets(self, open_deg: float, close_deg: float, weights):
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
        self.params = params
        self.table = delay_table(params)
        self.sens = supply_sensitivity(params) if self.rail is not None else None
        self.bias_open = self.bias_close = 0.0
        self.hold_points = self.branch = None
        self.hold_cap, self.hold_seen = math.inf, []
        self.set_lift_map(tmap[f'{self.kind}_lift'])


class EcuCore:
    """The ECU's logic over plain values; see the module docstring."""

    def __init__(self, cylinders: int = 4, valves_per_cylinder: int = 4, timing_map: dict | None = None,
                 closed_loop: bool = True, loop_gain: float = 0.8, lead_time: float = 0.025,
                 monitor: dict | None = None, epoch: int | None = None, rail_feedforward: bool = True,
                 gas_load: str = 'none', cylinder: CylinderParams | None = None):
        check_number('cylinders', cylinders, 1, 16, '', integer=True)
        check_number('valves_per_cylinder', valves_per_cylinder, 2, 4, '', integer=True)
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
        self.gain = check_number('loop_gain', loop_gain, *LOOP['loop_gain'][1:4])
        self.lead = check_number('lead_time', lead_time, *LOOP['lead_time'][1:4])
        self.mon = {k: d for k, (d, *_rest) in MONITOR.items()}
        for k, v in (monitor or {}).items():
            self.set_monitor(k, v)
        self.epoch = time.time_ns() if epoch is None else int(epoch)
        self.valves = {vid: ValveSchedule(vid, cylinders, self.map)
                       for vid in valve_ids(cylinders, valves_per_cylinder)}
        self._limit = None             # full-lift speed limit (speed_limit()), None: not yet known
        self.crank = CrankTrack(maxlen=1)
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
        self.run_guard = RunGuard()    # when a crank state behind the running clock starts a new run
        self.crank_wait = 0.0          # how long a lockstep crank waits on a silent plant [s] (0: unknown)
        self.events_other_epoch = 0    # events answering another ECU's commands (not used)
        self.events_unmatched = 0      # events of this epoch naming no OPEN kept (not used)
        self.events_held: dict[str, deque] = {vid: deque() for vid in self.valves}  # until they may be used
        self.events_refused = 0        # events with a time that is not finite, or far after the clock
        self.events_dropped = 0        # events held longest, dropped for newer ones (EVENTS_HELD)
        self.faults: dict[str, dict[str, str]] = {}   # kind -> {valve or 'crank': message}
        self.fault_counts: dict[str, int] = {}        # kind -> times raised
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
                check_number(k, v, *MONITOR[k][1:4])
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
        _, lo, hi, unit, _ = MONITOR[name]
        self.mon[name] = check_number(name, value, lo, hi, unit)

    def set_loop(self, name: str, value: float):
        """loop_gain or lead_time (a lead_time shorter than the crank's tick is refused)."""
        _, lo, hi, unit, _ = LOOP[name]
        value = check_number(name, value, lo, hi, unit)
        if name == 'lead_time':
            if math.isfinite(self.tick) and value < self.tick:
                raise ParameterError(name, value, f'[{self.tick:g}, {hi}] {unit}',
                                     'not shorter than the crank tick, or commands fall between ticks')
            self.lead = value
        else:
            self.gain = value

    def check_loop(self, name: str, value: float):
        """ParameterError if set_loop(name, value) would refuse it (nothing changes)."""
        saved = self.lead, self.gain
        try:
            self.set_loop(name, value)
        finally:
            self.lead, self.gain = saved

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
        lim = self.speed_limit()
        if lim is not None and rpm > lim[0] + LIMIT_RESOLUTION:
            top, kind, peak = lim
            self._raise(out, 'speed_beyond_map', 'crank',
                        f'engine speed {rpm:.0f} rpm is above {top:.0f} rpm, the highest at which the '
                        f'{kind} valves reach their stroke before their CLOSE acts with the timing map\'s '
                        f'full lift (peak {peak * 1e3:.2f} mm at {TOP_RPM:.0f} rpm): the closing timing '
                        'cannot be met (lower the speed, or give the map a partial lift there)')
        elif 'crank' in self.faults.get('speed_beyond_map', {}):
            self._clear(out, 'speed_beyond_map', 'crank')

    # faults -----------------------------------------------------------------------
    def _raise(self, out: list, kind: str, key: str, message: str):
        d = self.faults.setdefault(kind, {})
        if d.get(key) != message:
            if key not in d:
                self.fault_counts[kind] = self.fault_counts.get(kind, 0) + 1
                out.append(FaultChange(kind, key, message, ERROR if kind in ERROR_FAULTS else WARN))
            d[key] = message

    def _clear(self, out: list, kind: str, key: str):
        d = self.faults.get(kind)
        if d and key in d:
            del d[key]
            if not d:
                del self.faults[kind]
            out.append(FaultChange(kind, key, None, OK))

    def _crank_lost(self, out: EcuOutput, why: str):
        if self.crank_lost:
            return
        self.crank_lost = True
        self._raise(out.faults, 'crank_signal_lost', 'crank', why + '; every valve commanded CLOSE, scheduling stopped')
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
        kept; a valve moved to another rail follows it."""
        if not self.rail_feedforward:
            return
        ours = tuple(vid for vid in valve_ids if vid in self.valves)
        track = self.rails.get(rail_id)
        if track is None or track.valve_ids != ours:
            for vid in (track.valve_ids if track is not None else ()):  # valves this rail no longer feeds
                v = self.valves[vid]
                if vid not in ours and v.rail == rail_id:
                    v.rail, v.sens, v.dp_open, v.dp_close = None, None, 0.0, 0.0
            if not ours:
                self.rails.pop(rail_id, None)
                return
            track = self.rails.setdefault(rail_id, RailTrack(ours))
            track.valve_ids = ours
            for vid in ours:
                v = self.valves[vid]
                if v.rail != rail_id:
                    v.rail, v.sens = rail_id, supply_sensitivity(v.params)
                    if v.branch is not None:  # (its offline runs now, not when a command is due)
                        held_supply_sensitivity(v.params)
            for rid in [r for r, tr in self.rails.items() if r != rail_id]:  # rails left without valves
                tr = self.rails[rid]
                tr.valve_ids = tuple(vid for vid in tr.valve_ids if self.valves[vid].rail == rid)
                if not tr.valve_ids:
                    del self.rails[rid]
        track.add(t, p_rail)

    def _rail_predict(self, v: ValveSchedule, t: float, at: float) -> float:
        """Rail pressure of v's rail predicted at time `at` [s] from the samples the ECU schedules
        with at crank state t, minus the feed-forward's reference [Pa] (0 without)."""
        track = self.rails.get(v.rail) if v.sens is not None else None
        if track is None or not math.isfinite(self.tick):
            return 0.0
        p = track.predict(t - RAIL_LAG_TICKS * self.tick, at, CYCLE / self.n_cyl / max(self.speed, 1.0))
        return p - v.sens.p_ref if math.isfinite(p) else 0.0

    def _rail_at(self, v: ValveSchedule, t: float, sent: Sent | None) -> float:
        """Rail pressure of v's rail at time t [s] minus the reference [Pa]: from the samples
        kept, else the one predicted when the command was sent, else 0."""
        track = self.rails.get(v.rail) if v.sens is not None else None
        p = track.at(t) if track is not None else math.nan
        if math.isfinite(p):
            return p - v.sens.p_ref
        return sent.rail_dp if sent is not None and math.isfinite(sent.rail_dp) else 0.0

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
                self._raise(out.faults, 'crank_time_jump', 'crank',
                            f'{self.crank_states_refused} crank states refused: t = {t:.6g} s is {where} (a '
                            'stray, or another clock not yet confirmed)')
                return out
            if t < self.last_clock:  # the clock went back: a new run (the crank restarted)
                for v in self.valves.values():
                    v.forget_sent()
                self.crank = CrankTrack(maxlen=1)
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
            self._clear(out.faults, 'crank_signal_lost', 'crank')
        self._schedule(out, t, angle, speed, acceleration, setpoint, cycle)
        return out

    def effective_lead(self, out: list) -> float:
        if not math.isfinite(self.tick) or self.lead >= self.tick:
            self._clear(out, 'lead_time_short', 'ecu')
            return self.lead
        self._raise(out, 'lead_time_short', 'ecu',
                    f'lead_time {self.lead:g} s is shorter than the crank tick {self.tick:g} s: an '
                    f'execution time between two ticks would never be sent; scheduling with '
                    f'{2 * self.tick:g} s until lead_time is set')
        return 2.0 * self.tick

    def _schedule(self, out: EcuOutput, t, angle, w, accel, setpoint, cycle):
        self.cycle = cycle
        self.angle = angle
        self.crank.add(t, angle, w, accel, setpoint)
        if w <= 1.0:
            return
        if abs(w - self.speed) > 1e-9:
            self.speed = w
            self.rpm = w * 60 / (2 * math.pi)
            self._apply_map(self.rpm)
        self._check_speed(out.faults, self.rpm)
        lead = self.effective_lead(out.faults)
        timeout = self.mon['event_timeout_cycles'] * CYCLE / w
        half = 0.5 * CYCLE / w
        for v in self.valves.values():
            if t - v.unanswered_open > timeout:
                self._raise(out.faults, 'no_valve_events', v.valve_id,
                            f'no event {t - v.unanswered_open:.4f} s after the OPEN at {v.unanswered_open:.4f} s '
                            '(stuck spool or lost valve signal)')
            t_open = t + self.crank.time_to(v.target_open)
            t_close = t + self.crank.time_to(v.target_close)
            if v.sens is not None:  # the rail pressure at the commands' execution
                v.dp_open = self._rail_predict(v, t, t_open - v.d_open0)
                v.dp_close = self._rail_predict(v, t, t_close - v.d_close0)
            exec_open = t_open - v.d_open
            if exec_open >= t and exec_open - t <= lead and t_open > v.sent_open_for + half:
                out.commands.append(self._command(v, Command.OPEN, exec_open, v.target_open, t, v.target_lift))
                h = v.hold
                v.open_hold = h.delay if h is not None else math.nan
                v.unanswered.append((v.seq, exec_open))  # (bounded: a stuck valve's oldest is what counts)
                if h is not None:  # partial lift: the HOLD that stops the valve at its target
                    out.commands.append(self._command(v, Command.HOLD, exec_open + h.delay, v.target_open, t,
                                                      v.target_lift))
                    v.keep(v.seq, Sent(Command.HOLD, exec_open + h.delay, h.delay, tuple(v.weights)))
                v.sent_open_for = t_open
                v.open_exec = exec_open
            exec_close = t_close - v.close_delay(t_close)
            if (exec_close >= t and exec_close - t <= lead and v.sent_open_for < t_close
                    and t_close > v.sent_close_for + half and exec_close > v.sent_open_for - v.d_open):
                out.commands.append(self._command(v, Command.CLOSE, exec_close, v.target_close, t))
                v.sent_close_for = t_close

    def _command(self, v: ValveSchedule, command, exec_time, target, now, target_lift=0.0) -> EcuCommand:
        v.seq += 1
        dp = v.dp_open if command == Command.OPEN else v.dp_close if command == Command.CLOSE else math.nan
        gas = v.gas_open if command == Command.OPEN else v.gas_close if command == Command.CLOSE else 0.0
        v.keep(v.seq, Sent(Command(command), exec_time, rail_dp=dp if v.sens is not None else math.nan, gas=gas))
        # the engine cycle of the target angle: the next one when the target lies behind the
        # crank (with the lead a command can be sent in the cycle before its target's)
        cycle = self.cycle + (1 if self.angle + (target - self.angle) % CYCLE >= CYCLE else 0)
        cycle &= CYCLE_MAX  # (the count wraps, as a uint64 counter does)
        return EcuCommand(v.valve_id, v.cylinder, Command(command), exec_time, v.seq, self.epoch, cycle,
                          target, target_lift, now)

    # events -----------------------------------------------------------------------
    def hold_event(self, e) -> bool:
        """Hold a valve event until the crank state that may use it (take_events). Refused
        (False, counted as events_refused) for a valve of another engine, a seating time that
        is not finite or more than max_crank_step after the newest crank state (no plant has
        integrated that far), so that no event is held for good; at most EVENTS_HELD per valve
        are held (a valve has one or two waiting), the oldest dropped for a newer one."""
        q = self.events_held.get(getattr(e, 'valve_id', None))
        t = getattr(e, 'seating_time', math.nan)
        if q is None or not isinstance(t, (int, float)) or not math.isfinite(t) or (
                math.isfinite(self.last_clock) and t > self.last_clock + self.mon['max_crank_step']):
            self.events_refused += 1
            return False
        if len(q) >= EVENTS_HELD:
            q.popleft()
            self.events_dropped += 1
        q.append(e)
        return True

    def take_events_due(self, t: float, previous: float | None = None) -> list[FaultChange]:
        """The hand-over rule of every hosting, at the crank state of sim time t (previous: the
        one acted on before, None for the first): the held events that seated two clock ticks or
        more before t go to on_event (all of them when t starts a new run, t < previous). In
        lockstep the crank sends t only once the ECU has every event of the plants' integration
        up to the previous tick, and an event of the integration up to t seats less than one tick
        before t: the events used at t are then the same in every run and hosting, whatever the
        order of their arrival (they are taken in the order of their seating times)."""
        if not any(self.events_held.values()):
            return []
        tick = self.tick if math.isfinite(self.tick) else 0.0
        new_run = previous is not None and t < previous
        return self.take_events(math.inf if new_run else t - 2.0 * tick + 1e-12)

    def take_events(self, cut: float) -> list[FaultChange]:
        """The events held that seated at or before sim time `cut`, to on_event in the order of
        their seating times (then valve ids); returns the fault changes."""
        ready = []
        for q in self.events_held.values():
            if any(e.seating_time <= cut for e in q):
                ready += [e for e in q if e.seating_time <= cut]
                keep = [e for e in q if e.seating_time > cut]
                q.clear()
                q.extend(keep)
        out: list[FaultChange] = []
        for e in sorted(ready, key=lambda e: (e.seating_time, e.valve_id)):
            out += self.on_event(e)
        return out

    def on_event(self, e) -> list[FaultChange]:
        """One valve event (a ValveEvent, or anything with its fields); returns the fault changes.
        Its commands are found by (ecu_epoch, sequence) among those sent (see the module
        docstring)."""
        out: list[FaultChange] = []
        v = self.valves.get(e.valve_id)
        if v is None or not (math.isfinite(e.opening_time) and math.isfinite(e.closing_time)):
            return out
        if e.ecu_epoch != self.epoch:
            self.events_other_epoch += 1
            return out
        if e.open_sequence and e.open_sequence == v.last_answered:
            v.clean_events = 0
            self._raise(out, 'duplicate_valve_events', v.valve_id,
                        f'two events answer the OPEN of sequence {e.open_sequence}: a second plant '
                        'simulates this valve')
            return out
        opened = v.sent.get(e.open_sequence)
        if opened is None or opened.command != Command.OPEN:
            self.events_unmatched += 1
            return out
        v.answered(e.open_sequence)
        self._clear(out, 'no_valve_events', v.valve_id)
        v.last_answered = e.open_sequence
        v.clean_events += 1
        if v.clean_events >= DUPLICATE_CLEAR:
            self._clear(out, 'duplicate_valve_events', v.valve_id)
        d_open = e.opening_time - e.open_command_time
        d_close = e.closing_time - e.close_command_time
        held = v.sent.get(e.hold_sequence)
        held = held if held is not None and held.command == Command.HOLD else None
        # as sent: at the actuation's HOLD delay, with the gas load's share it was scheduled with
        d_open_ff = v.d_open_ff(held.hold_delay if held is not None else math.nan) + opened.gas
        v.errors_deg.append((math.degrees(angle_error(e.opening_angle, e.target_opening_angle)),
                             math.degrees(angle_error(e.closing_angle, e.target_closing_angle))))
        if math.isfinite(e.min_supply_pressure) and e.min_supply_pressure < self.mon['supply_pressure_min']:
            self._raise(out, 'supply_pressure_low', v.valve_id,
                        f'supply pressure fell to {e.min_supply_pressure / 1e6:.2f} MPa '
                        f'(limit {self.mon["supply_pressure_min"] / 1e6:.2f} MPa)')
        else:
            self._clear(out, 'supply_pressure_low', v.valve_id)
        if d_open > self.mon['slow_spool_factor'] * d_open_ff:
            self._raise(out, 'slow_spool', v.valve_id, f'opening delay {d_open * 1e3:.3f} ms, nominal '
                        f'{d_open_ff * 1e3:.3f} ms (limit x{self.mon["slow_spool_factor"]})')
        else:
            self._clear(out, 'slow_spool', v.valve_id)
        if self.near_tdc(v, e.opening_angle, e.closing_angle):
            self._raise(out, 'clash_risk', v.valve_id,
                        f'open from {math.degrees(e.opening_angle):.1f} to {math.degrees(e.closing_angle):.1f} '
                        f'deg, within {self.mon["clash_margin_deg"]} deg of the gas-exchange TDC at '
                        f'{math.degrees(v.offset):.0f} deg')
        else:
            self._clear(out, 'clash_risk', v.valve_id)
        # adapt only on plausible delays: an actuation that began before a plant (re)joined,
        # or was cut short by a forced CLOSE, says nothing about the hydraulic delay
        closed = v.sent.get(e.close_sequence)
        if (self.closed_loop and closed is not None and closed.command == Command.CLOSE
                and 0.0 < d_open < 4 * d_open_ff and 0.0 < d_close < 4 * v.d_close0):
            # residuals against the feed-forward of this actuation's own HOLD delay
            h_used = held.hold_delay if held is not None else math.nan
            open_for = e.close_command_time - e.open_command_time
            if v.sens is not None:  # the delays at the reference pressure: the bias is the model's error
                d_open -= v.supply_open(h_used) * self._rail_at(v, e.open_command_time, opened)
                d_close -= v.supply_close(open_for, h_used) * self._rail_at(v, e.close_command_time, closed)
            v.bias_open += self.gain * (d_open - d_open_ff - v.bias_open)
            v.bias_close += self.gain * (d_close - v.close_delay0(open_for, h_used) - closed.gas - v.bias_close)
            if held is not None and e.target_lift > 0.0 and math.isfinite(e.peak_lift):
                # from the HOLD delay that produced this peak, not the newest one: at speed the
                # next OPEN and HOLD are sent before this event arrives, and correcting the newest
                # delay again would count the last correction twice (the loop then oscillates)
                held_back = v.learn_hold(held.hold_delay, list(held.weights), e.target_lift, e.peak_lift,
                                         self.gain)
                miss = e.peak_lift - e.target_lift
                if abs(miss) <= self.mon['lift_tolerance']:
                    self._clear(out, 'lift_off_target', v.valve_id)
                elif held_back:
                    self._raise(out, 'lift_off_target', v.valve_id,
                                f'peak lift {e.peak_lift * 1e3:.3f} mm for a target of {e.target_lift * 1e3:.3f} mm '
                                f'with the HOLD delay at the end of its branch ({v.branch.delay[0] * 1e3:.4f} to '
                                f'{v.branch.top * 1e3:.4f} ms): the plant is not its model (set its parameters) '
                                'or cannot reach the target')
        return out

    def near_tdc(self, v: ValveSchedule, opening: float, closing: float) -> bool:
        """True if [TDC - margin, TDC + margin] meets the open window [opening, closing]."""
        m = math.radians(self.mon['clash_margin_deg'])
        length = (closing - opening) % CYCLE
        d = (v.offset - m - opening) % CYCLE
        return d <= length or d >= CYCLE - 2 * m

    # reporting --------------------------------------------------------------------
    def health(self) -> tuple[int, str, list[tuple[str, str]]]:
        """(level, message, [(key, value)]) for hvts/ecu on /diagnostics."""
        lvl = ERROR if ERROR_FAULTS & set(self.faults) else WARN if self.faults else OK
        msg = '; '.join(f'{k}: {", ".join(sorted(d))}' for k, d in sorted(self.faults.items())) or 'ok'
        worst = max((max(abs(a), abs(b)) for v in self.valves.values() for a, b in list(v.errors_deg)[-1:]),
                    default=math.nan)
        values = [('worst_last_timing_error_deg', f'{worst:.4f}'),
                  ('crank_signal', 'lost' if self.crank_lost else 'ok'),
                  ('crank_states_refused', str(self.crank_states_refused)),
                  ('events_of_other_epoch', str(self.events_other_epoch)),
                  ('events_unmatched', str(self.events_unmatched)),
                  ('events_refused', str(self.events_refused)),
                  ('events_dropped', str(self.events_dropped)),
                  ('ecu_epoch', str(self.epoch))]
        values += [(f'faults_raised/{k}', str(n)) for k, n in sorted(self.fault_counts.items())]
        values += [(f'rail_pressure_pa/{rid}', f'{tr.newest[1]:.0f}') for rid, tr in sorted(self.rails.items())]
        values += [(f'{k}/{key}', text) for k, d in sorted(self.faults.items()) for key, text in sorted(d.items())]
        return lvl, msg, values
