"""The feed-forward at full lift: offline runs of the physics core (hvts_ros.model) with a valve's
parameters, nothing of the ECU's state. Every function is pure and cached by its (hashable)
arguments. Partial lift is `partial_lift.py`'s, the cylinder's gas load `gas_delays.py`'s.

- delay_table: the hydraulic delays from command to timing-threshold crossing at full lift, the
  closing one over the time from OPEN to CLOSE (SWITCHING_GRID): a valve closed before it has
  settled at full lift closes with another delay.
- supply_sensitivity: d(delay) / d(supply pressure), central differences at supply_pressure p0
  (1 +- SUPPLY_STEP), for the rail feed-forward; for a valve at full lift the closing delay's
  change with the supply pressure is a table over the OPEN -> CLOSE time and the supply pressure
  instead (SupplySensitivity.close_share: near the time at which the valve just reaches its
  stroke it is far from linear in the pressure).

The figures these runs give for the default valve are in docs/time.md (supply rail).
"""
from __future__ import annotations

import bisect
import functools
import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from ..model.equations import NB
from ..model.offline_cache import offline_table
from ..model.params import ParameterError, ValveParams



@functools.lru_cache(maxsize=512)
def nominal_delays(params: ValveParams | None = None, switching_time: float = 4e-3) -> tuple[float, float]:
    """(OPEN command -> lift up through threshold, CLOSE command -> lift down through it) [s],
    from an offline run of the physics core with the CLOSE switching_time [s] after the OPEN
    (the closing delay depends on how far the valve has come when the CLOSE goes out)."""
    from ..model.simulate import simulate
    p = params or ValveParams()
    run = simulate(p, duration=switching_time + 0.012, open_at=1e-3, switching_time=switching_time)
    e = run.events[0] if run.events else None
    if e is None or not (math.isfinite(e['t_open']) and math.isfinite(e['t_close'])):
        raise ParameterError('valve', f'piston_diameter {p.piston_diameter:g} m, rod_diameter {p.rod_diameter:g} m, '
                             f'supply_pressure {p.supply_pressure:g} Pa',
                             'a valve that lifts through timing_lift_threshold after an OPEN and back after a CLOSE',
                             f'with these parameters it does not within {switching_time + 0.012:g} s of its OPEN '
                             f'(CLOSE {switching_time:g} s later): the ECU has no delay to time it by')
    return e['t_open'] - 1e-3, e['t_close'] - 1e-3 - switching_time


def interp(x: float, xp, fp) -> float:
    """np.interp(x, xp, fp) for one number x and tuples xp (ascending) and fp, to the bit (the same
    bisection and the same arithmetic as numpy's: the slope of the interval times the distance
    from its left end, plus its left value), without numpy's conversions: a tenth of its cost,
    which the ECU pays several times per valve and tick."""
    if x != x:  # (NaN: numpy's own handling)
        return float(np.interp(x, xp, fp))
    j = bisect.bisect_right(xp, x) - 1
    if j < 0:
        return fp[0]
    n = len(xp) - 1
    if j >= n:  # at or beyond the last point
        return fp[n]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    y = slope * (x - xp[j]) + fp[j]
    if y != y:  # (numpy's fallback: from the right end)
        y = slope * (x - xp[j + 1]) + fp[j + 1]
        if y != y and fp[j] == fp[j + 1]:
            y = fp[j]
    return y


SWITCHING_GRID = (1.0e-3, 1.5e-3, 2.0e-3, 2.5e-3, 2.75e-3, 3.0e-3, 3.25e-3, 3.5e-3, 3.75e-3, 4.0e-3, 5.0e-3,
                  6.0e-3, 8.0e-3, 0.012, 0.02, 0.05, 0.1)  # [s] OPEN -> CLOSE intervals of the table


class DelayTable(NamedTuple):
    d_open: float          # OPEN command -> lift up through the threshold [s]
    open_for: tuple        # OPEN -> CLOSE command intervals [s] (SWITCHING_GRID)
    d_close: tuple         # CLOSE command -> lift down through the threshold, after each [s]

    def close_at(self, open_for: float) -> float:
        """The closing delay of a CLOSE open_for [s] after the OPEN [s] (interpolated)."""
        return interp(open_for, self.open_for, self.d_close)


@functools.lru_cache(maxsize=64)
@offline_table
def delay_table(params: ValveParams | None = None) -> DelayTable:
    """The feed-forward delays from offline runs of the physics core: a valve
    closed before it has settled at full lift closes with another delay (at 7000 rpm the
    exhaust is commanded CLOSE 3.5 ms after its OPEN, 0.1 ms from where the delay falls off)."""
    rows = [nominal_delays(params, sw) for sw in SWITCHING_GRID]
    return DelayTable(rows[-1][0], SWITCHING_GRID, tuple(float(d_close) for _, d_close in rows))


CLOSE_TAIL = 6e-3        # [s] offline runs go on this long after their CLOSE (the valve has seated)
SUPPLY_STEP = 0.02  # [1] supply pressure step (relative) of the offline runs of supply_sensitivity


# the closing delay's table over the supply pressure (SupplySensitivity.close_share): relative
# supply pressures, and OPEN -> CLOSE times [s], 25 us apart from 2.5 to 4 ms, where the default
# valve just reaches its stroke (about 2.9 ms at p0, later at a lower pressure) and the closing
# delay is far from linear in the pressure (outside it the slope is within 3 us of the table at
# p0 - 5 %)
CLOSE_SUPPLY_STEPS = tuple(round(0.01 * k, 2) for k in range(-10, 3))
CLOSE_SHARE_GRID = tuple(round(2.5e-3 + 25e-6 * k, 7) for k in range(61))


class SupplySensitivity(NamedTuple):
    """How the feed-forward delays move with the supply (rail) pressure, about the pressure
    they were found at."""
    p_ref: float           # supply pressure of the feed-forward: the valve's supply_pressure [Pa]
    d_open: float          # d(opening delay) / d(supply pressure) [s/Pa]
    open_for: tuple        # OPEN -> CLOSE command intervals [s] (SWITCHING_GRID)
    d_close: tuple         # d(closing delay) / d(supply pressure) after each [s/Pa]
    share_p: tuple = None         # supply pressures of the closing table, ascending [Pa]
    share_open_for: tuple = None  # its OPEN -> CLOSE times [s] (CLOSE_SHARE_GRID)
    share: tuple = None           # closing delay at share_p[i] after share_open_for[j] less at p_ref [s]

    def close_at(self, open_for: float) -> float:
        """d(closing delay) / d(supply pressure) for a CLOSE open_for [s] after the OPEN [s/Pa]."""
        return interp(open_for, self.open_for, self.d_close)

    def close_share(self, open_for: float, dp: float) -> float:
        """The change of the closing delay of a valve at full lift, CLOSE open_for [s] after its
        OPEN, when the supply pressure is dp [Pa] off p_ref [s]: within the table's times the table,
        bilinear (beyond its pressures, the slope of its end interval); outside them, or without a
        table, close_at x dp. Plain floats and bisect (np.searchsorted's sides), the arithmetic of
        the column interpolation on the two rows it reads: a call of the ECU's every tick."""
        g = self.share_open_for
        if self.share is None or not g[0] <= open_for <= g[-1]:
            return self.close_at(open_for) * dp
        j = min(bisect.bisect_right(g, open_for), len(g) - 1)
        w = (open_for - g[j - 1]) / (g[j] - g[j - 1])
        p, ps = self.p_ref + dp, self.share_p
        i = min(max(bisect.bisect_left(ps, p) - 1, 0), len(ps) - 2)
        r0, r1 = self.share[i], self.share[i + 1]
        c0 = r0[j - 1] + (r0[j] - r0[j - 1]) * w
        c1 = r1[j - 1] + (r1[j] - r1[j - 1]) * w
        return c0 + (c1 - c0) * (p - ps[i]) / (ps[i + 1] - ps[i])


def closing_equation(table: DelayTable, sens: SupplySensitivity, dp: float, gas: float, bias: float, g3dp: float):
    """The closing delay's equation of a valve at full lift on a rail, as a function of the OPEN
    -> CLOSE time alone [s -> s]: table.close_at(open_for) + gas + bias + (sens.close_share(open_for,
    dp) + g3dp), the same arithmetic to the bit, in one function (close_delay asks it up to 27
    times per CLOSE, and the calls were most of its cost)."""
    xp, fp, sfp = table.open_for, table.d_close, sens.d_close
    if sens.open_for != xp:  # (the tables of delay_table and supply_sensitivity share their grid)
        return lambda x: interp(x, xp, fp) + gas + bias + (sens.close_share(x, dp) + g3dp)
    n = len(xp) - 1
    right = bisect.bisect_right
    if sens.share is not None:
        g = sens.share_open_for
        lo, hi, last = g[0], g[-1], len(g) - 1
        p, ps = sens.p_ref + dp, sens.share_p
        i = min(max(bisect.bisect_left(ps, p) - 1, 0), len(ps) - 2)
        r0, r1 = sens.share[i], sens.share[i + 1]
        num, den = p - ps[i], ps[i + 1] - ps[i]
    else:
        g, lo, hi = (), math.inf, -math.inf

    def equation(x: float) -> float:
        if x != x:
            return interp(x, xp, fp) + gas + bias + (sens.close_share(x, dp) + g3dp)
        j = right(xp, x) - 1  # (interp of table.close_at, and below of sens.close_at, on one bisection)
        inside = 0 <= j < n and xp[j] != x
        if inside:
            dx, span = x - xp[j], xp[j + 1] - xp[j]
            d = (fp[j + 1] - fp[j]) / span * dx + fp[j]
            if d != d:
                d = interp(x, xp, fp)
        else:
            d = fp[0] if j < 0 else fp[n] if j >= n else fp[j]
        if lo <= x <= hi:  # (close_share within its table's times)
            k = right(g, x)
            if k > last:
                k = last
            w = (x - g[k - 1]) / (g[k] - g[k - 1])
            c0 = r0[k - 1] + (r0[k] - r0[k - 1]) * w
            c1 = r1[k - 1] + (r1[k] - r1[k - 1]) * w
            return d + gas + bias + (c0 + (c1 - c0) * num / den + g3dp)
        if inside:
            s = (sfp[j + 1] - sfp[j]) / span * dx + sfp[j]
            if s != s:
                s = interp(x, xp, sfp)
        else:
            s = sfp[0] if j < 0 else sfp[n] if j >= n else sfp[j]
        return d + gas + bias + (s * dp + g3dp)
    return equation


def _close_runs(p: ValveParams, runs) -> list[float]:
    """For each (supply pressure [Pa], open_for [s]) of runs, one offline actuation at full lift:
    OPEN at 1 ms, CLOSE open_for after it. Returns CLOSE -> threshold down [s] (nan without an
    event). Up to NB runs at a time in one ValveBank, the longest first."""
    from ..model.valve import ValveBank
    out = {}
    order = sorted(range(len(runs)), key=lambda i: -runs[i][1])
    for i0 in range(0, len(order), NB):
        batch = order[i0:i0 + NB]
        bank = ValveBank([replace(p, supply_pressure=runs[i][0]) for i in batch], decimation=1_000_000)
        for j, i in enumerate(batch):
            bank.command(j, 1e-3, 'open')
            bank.command(j, 1e-3 + runs[i][1], 'close')
        end = 1e-3 + runs[batch[0]][1] + CLOSE_TAIL
        _, events = bank.advance_steps(int(math.ceil(end / bank.dt)))
        for j, i in enumerate(batch):
            e = events[j][0] if events[j] else None
            out[i] = e['t_close'] - 1e-3 - runs[i][1] if e is not None else math.nan
    return [out[i] for i in range(len(runs))]


def supply_close_table(p: ValveParams) -> tuple[tuple, tuple, tuple]:
    """(pressures [Pa], OPEN -> CLOSE times [s], closing delay there less at p0 [s]) of
    SupplySensitivity.close_share: offline runs at p0 (1 + CLOSE_SUPPLY_STEPS) over
    CLOSE_SHARE_GRID."""
    ps = [p.supply_pressure * (1.0 + s) for s in CLOSE_SUPPLY_STEPS]
    grid = list(CLOSE_SHARE_GRID)
    d = np.array(_close_runs(p, [(q, t) for q in ps for t in grid])).reshape(len(ps), len(grid))
    d0 = d[CLOSE_SUPPLY_STEPS.index(0.0)]
    return tuple(ps), tuple(grid), tuple(tuple(float(x) for x in row) for row in d - d0)


@functools.lru_cache(maxsize=64)
@offline_table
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
                             SWITCHING_GRID, tuple(float((h[1] - l[1]) / span) for h, l in rows),
                             *supply_close_table(p))
