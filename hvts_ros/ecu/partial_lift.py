"""The feed-forward of partial lift through the HOLD command: offline runs of the physics core,
pure and cached by their arguments, as feedforward.py's.

- hold_branch, hold_delay: the peak lift is not monotonic in the OPEN -> HOLD delay; the ECU
  uses only its first rising branch, from lift-off to the first maximum (scanned in HOLD_SCAN
  steps, the end refined by golden section, the highest delay used HOLD_TOP_MARGIN before it),
  with the opening delay along it and the closing delay over HOLD_ROWS x CLOSE_GRID. hold_delay
  bisects the delay of a target inside the scan's bracket and raises a ParameterError naming the
  target if the branch does not reach it.
- held_supply_sensitivity: the same delays' change with the supply pressure along the branch.

The figures these runs give for the default valve are in docs/time.md (partial lift).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ..model.equations import NB
from ..model.integrator import M_PEAK_LIFT, M_T_OPEN
from ..model.offline_cache import offline_table
from ..model.params import ParameterError, ValveParams
from .feedforward import CLOSE_TAIL, SUPPLY_STEP
from .timing_map import LIFT_MIN



@dataclass
class HoldPoint:
    """HOLD delay of one valve at one map point."""
    lift: float    # peak lift aimed at [m]
    delay: float   # OPEN -> HOLD [s]
    slope: float   # d peak / d delay [m/s]


HOLD_SCAN = 10e-6        # [s] step of the coarse scan of the peak lift over the HOLD delay
HOLD_SCAN_END = 4e-3     # [s] the scan stops here at the latest (the valve at its stroke end)
HOLD_TOP_MARGIN = 10e-6  # [s] the highest target's delay lies this far before the branch end
HOLD_FALL = 0.05e-3      # [m] a longer HOLD that peaks this much lower lies past the plant's branch end
HOLD_SAME = 1e-7         # [s] HOLD delays closer than this are one delay to the learning
HOLD_ROWS = 9            # HOLD delays of the closing-delay table along the branch
# [s] OPEN -> CLOSE intervals of the closing-delay table after a partial lift: fine where the
# valve still rebounds from its peak, held constant beyond (it has settled by then)
CLOSE_GRID = tuple(np.round(np.arange(2.0e-3, 10.01e-3, 0.25e-3), 7)) + (12e-3, 16e-3, 20e-3)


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
    from ..model.valve import ValveBank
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
@offline_table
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
@offline_table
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
