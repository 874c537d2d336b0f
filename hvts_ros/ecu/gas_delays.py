"""The feed-forward with the cylinder's gas load on the valve head: offline runs of the physics
core at one map point, as corrections to the tables of feedforward.py and partial_lift.py,
pure and cached by their arguments.

- gas_load_delays: the delays with the gas load (ParameterError naming gas_load if the loaded
  valve gives no event).

The figures these runs give for the default valve are in docs/model.md (cylinder gas loads).
"""
from __future__ import annotations

import functools
import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from ..engine import rpm_to_rad_s
from ..model.cylinder import CylinderParams, pressure_trace
from ..model.offline_cache import offline_table
from ..model.params import ParameterError, ValveParams
from .feedforward import CLOSE_TAIL, SUPPLY_STEP, delay_table, supply_sensitivity
from .partial_lift import held_supply_sensitivity, hold_branch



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
    from ..model.valve import Valve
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
@offline_table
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
    w = rpm_to_rad_s(max(rpm, GAS_RPM_MIN))
    span = math.radians(close_deg - open_deg) / w  # threshold up -> threshold down [s]
    tab = delay_table(p)
    br = hold_branch(p) if hold_delay is not None else None
    if br is not None:
        ff_open = br.d_open_at(hold_delay)
        ff_close = functools.partial(br.close_delay_at, hold_delay)
    else:
        ff_open = tab.d_open
        ff_close = tab.close_at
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
