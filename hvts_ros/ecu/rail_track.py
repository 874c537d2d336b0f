"""Rail tracking: the pressure samples of one supply rail, as its RailState messages bring them.

RailTrack keeps at most RAIL_KEPT samples, RAIL_THIN apart (a sample behind the newest starts a
new run), and answers two questions: the pressure at a past time (`at`, interpolated; nan
outside the samples kept) and the pressure predicted at a future time from the samples up to a
given time (`predict`: the mean over the last period of the valves' draw, which leaves out the
ripple of valves opening one after another, plus its trend against the period before,
extrapolated as decaying with RAIL_TREND_TIME). The ECU predicts from the samples up to
RAIL_LAG_TICKS ticks before the crank state, those every hosting has by then, so that lockstep
runs are reproducible. Figures: docs/time.md (supply rail).

Plain floats in array.array, bisect and Python arithmetic, no NumPy: the ECU works on a rail
once a crank state, right after a sleep of a tick, when a few NumPy calls on short arrays cost
several times what they cost in a loop (their code and data are out of the caches; a batch of 50
samples taken in cost 78 us of CPU after a 4 ms sleep against 13 us in a loop, docs/performance.md).
The results are NumPy's to the bit: `at` is np.interp's arithmetic, the means sum in NumPy's
pairwise order (_pairwise_sum).
"""
from __future__ import annotations

import math
from array import array
from bisect import bisect_right

from .feedforward import supply_sensitivity
from .partial_lift import held_supply_sensitivity

RAIL_THIN = 1e-4       # [s] rail samples closer than this to the last one kept are dropped
RAIL_KEPT = 4096       # rail samples kept per rail (0.41 s at RAIL_THIN)
RAIL_LAG_TICKS = 2     # at a crank state t the ECU schedules with the rail samples up to t - 2 ticks
# [s] the trend is extrapolated as decaying with this time constant (its choice: docs/time.md)
RAIL_TREND_TIME = 0.06


class RailTrack:
    """The newest pressure samples of one supply rail (at most RAIL_KEPT, RAIL_THIN apart),
    as its RailState messages bring them, and the valves of ours it feeds."""

    def __init__(self, valve_ids):
        self.valve_ids = tuple(valve_ids)
        self.named = None  # (the valve ids the last batch named, valve_ids then) of attach_rail
        self.t = array('d', bytes(16 * RAIL_KEPT))  # (2 RAIL_KEPT zeros)
        self.p = array('d', bytes(16 * RAIL_KEPT))
        self.lo = self.hi = 0   # the samples kept are [lo, hi)
        self.added = 0          # samples taken in (the level and trend cache's key)
        self._trend_key, self._trend = None, (math.nan, math.nan, 0.0)

    def add(self, times, pressures):
        """Take in samples (times [s], pressures [Pa]): those not finite, not positive or closer
        than RAIL_THIN to the last one kept are dropped; a time behind it starts a new run."""
        t = times if type(times) is array and times.typecode == 'd' else array('d', map(float, times))
        p = pressures if type(pressures) is array and pressures.typecode == 'd' else array('d', map(float, pressures))
        n, last = len(t), self.t[self.hi - 1] if self.hi > self.lo else -math.inf
        if n and n == len(p) and self.hi + n <= len(self.t) and _all_kept(t, p, last):
            self.t[self.hi:self.hi + n], self.p[self.hi:self.hi + n] = t, p  # a batch kept whole: at once
            self.hi += n
            self.lo = max(self.lo, self.hi - RAIL_KEPT)
            self.added += n
            return
        for t, p in zip(times, pressures):  # sample by sample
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
        """The rail pressure at time t [Pa], interpolated; nan outside the samples kept. np.interp's
        float to the bit (its interval, its arithmetic: slope times the distance from the left end
        plus the left value) without its conversions (the closed loop asks it twice per event)."""
        lo, hi, ts, t = self.lo, self.hi, self.t, float(t)  # (in float64 whatever t's type, as np.interp)
        if hi <= lo or not ts[lo] <= t <= ts[hi - 1]:
            return math.nan
        j = bisect_right(ts, t, lo, hi) - 1  # ts[j] <= t < ts[j + 1] (hi - 1: the last)
        ps = self.p
        if j >= hi - 1 or ts[j] == t:
            return ps[j]
        x0, f0, f1 = ts[j], ps[j], ps[j + 1]
        slope = (f1 - f0) / (ts[j + 1] - x0)
        return slope * (t - x0) + f0  # (finite: the samples kept are finite, RAIL_THIN apart)

    def predict(self, known: float, t: float, period: float) -> float:
        """The rail pressure at time t [s] from the samples up to time `known` [s] [Pa]: its mean
        level and trend from the means over the last two periods of the valves' draw (period
        [s]: the means leave out the ripple of the valves opening one after another),
        the trend extrapolated as decaying with RAIL_TREND_TIME; nan without a sample."""
        t1, m1, slope = self._trend_of(known, period)
        if slope == 0.0:
            return m1
        h = max(t - t1, 0.0)
        return m1 + slope * (0.5 * period + RAIL_TREND_TIME * (1.0 - math.exp(-h / RAIL_TREND_TIME)))

    def forecast(self, known: float, period: float) -> tuple:
        """(predict(known, ., period) as a function of the time alone [s -> Pa], the same arithmetic
        with the level and trend found once; the lowest and the highest pressure it gives for any
        time [Pa]: the trend's extrapolation runs from half a period to half a period plus
        RAIL_TREND_TIME of the slope). nan without a sample."""
        t1, m1, slope = self._trend_of(known, period)
        if slope == 0.0:
            return (lambda t: m1), m1, m1
        half, tau, exp = 0.5 * period, RAIL_TREND_TIME, math.exp
        a, b = m1 + slope * half, m1 + slope * (half + tau)
        return (lambda t: m1 + slope * (half + tau * (1.0 - exp(-max(t - t1, 0.0) / tau)))), min(a, b), max(a, b)

    def _trend_of(self, known: float, period: float) -> tuple[float, float, float]:
        """_level_and_trend, kept for its key (one level and trend per crank state serves every
        valve)."""
        key = (known, period, self.added)
        if key != self._trend_key:
            self._trend_key, self._trend = key, self._level_and_trend(known, period)
        return self._trend

    def _level_and_trend(self, known: float, period: float) -> tuple[float, float, float]:
        """(time of the newest sample up to `known` [s], mean level over the last period [Pa],
        its slope against the period before [Pa/s]; 0 with less than two periods)."""
        ts, ps, lo = self.t, self.p, self.lo
        k = bisect_right(ts, known, lo, self.hi)  # (indices into the buffers, from lo)
        if k == lo:
            return math.nan, math.nan, 0.0
        t1 = ts[k - 1]
        a = bisect_right(ts, t1 - period, lo, k)
        m1 = _pairwise_sum(ps, a, k - a) / (k - a)  # (ndarray.mean's sum and division)
        b = bisect_right(ts, t1 - 2.0 * period, lo, k)
        if ts[lo] > t1 - 2.0 * period + RAIL_THIN or a - b < 1 or RAIL_TREND_TIME <= 0.0:
            return t1, m1, 0.0  # (less than two periods of samples: the level only)
        return t1, m1, (m1 - _pairwise_sum(ps, b, a - b) / (a - b)) / period


def _all_kept(t, p, last: float) -> bool:
    """Every sample of the batch (times t [s], pressures p [Pa], as many, at least one) is kept
    after the newest sample at time `last` (-inf: none): finite times each RAIL_THIN after the one
    before (rising, so finite if the ends are), pressures within (0, inf) (a nan fails every
    comparison)."""
    if not (-math.inf < t[0] and t[-1] < math.inf):
        return False
    for x in t:
        if not x >= last + RAIL_THIN - 1e-9:
            return False
        last = x
    for y in p:
        if not 0.0 < y < math.inf:
            return False
    return True


def _pairwise_sum(a, lo: int, n: int) -> float:
    """The sum of a[lo:lo + n] (n >= 1) in NumPy's pairwise order (np.add.reduce of a float64
    array, to the bit: blocks of up to 128 summed in eight interleaved partial sums, longer runs
    halved at a multiple of 8)."""
    if n < 8:
        s = -0.0
        for i in range(lo, lo + n):
            s += a[i]
        return s
    if n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = a[lo:lo + 8]
        end = lo + n - n % 8
        for j in range(lo + 8, end, 8):
            r0 += a[j]
            r1 += a[j + 1]
            r2 += a[j + 2]
            r3 += a[j + 3]
            r4 += a[j + 4]
            r5 += a[j + 5]
            r6 += a[j + 6]
            r7 += a[j + 7]
        s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        for i in range(end, lo + n):
            s += a[i]
        return s
    half = n // 2
    half -= half % 8
    return _pairwise_sum(a, lo, half) + _pairwise_sum(a, lo + half, n - half)


def attach_rail(rails: dict, valves: dict, rail_id: str, valve_ids):
    """The RailTrack of rail_id in rails (rail id -> RailTrack) for a RailState naming the valves
    it feeds, valve_ids; None if it feeds none of valves (valve id -> schedule.ValveSchedule),
    and then it is not kept. A valve fed by the rail gets its supply sensitivity (its offline
    runs now, not when a command is due); a valve it no longer feeds loses it, and a rail left
    without valves is dropped. A rail's batches name the same valves each time: a track whose
    batch before named them, and whose valves nothing changed since (another rail's attach
    gives it a new tuple), is returned at once."""
    named = valve_ids if type(valve_ids) is list else list(valve_ids)  # (an iterator once, an array's items)
    track = rails.get(rail_id)
    if track is not None and track.named is not None and track.named[1] is track.valve_ids \
            and track.named[0] == named:
        return track
    ours = tuple(vid for vid in named if vid in valves)
    if track is None or track.valve_ids != ours:
        for vid in (track.valve_ids if track is not None else ()):  # valves this rail no longer feeds
            v = valves[vid]
            if vid not in ours and v.rail == rail_id:
                v.rail, v.sens, v.dp_open, v.dp_close = None, None, 0.0, 0.0
                v.replan()
        if not ours:
            rails.pop(rail_id, None)
            return None
        track = rails.setdefault(rail_id, RailTrack(ours))
        track.valve_ids = ours
        for vid in ours:
            v = valves[vid]
            if v.rail != rail_id:
                v.rail, v.sens = rail_id, supply_sensitivity(v.params)
                v.replan()
                if v.branch is not None:  # (its offline runs now, not when a command is due)
                    held_supply_sensitivity(v.params)
        for rid in [r for r, tr in rails.items() if r != rail_id]:  # rails left without valves
            tr = rails[rid]
            tr.valve_ids = tuple(vid for vid in tr.valve_ids if valves[vid].rail == rid)
            if not tr.valve_ids:
                del rails[rid]
    track.named = (list(named), track.valve_ids)
    return track


def rail_forecasts(rails: dict, t: float, tick: float, period: float) -> dict:
    """Rail id -> RailTrack.forecast of each rail (rails: rail id -> RailTrack) from the samples
    the ECU schedules with at crank state t: those up to RAIL_LAG_TICKS ticks of `tick` [s]
    before it (period [s]: the valves' draw between two openings); none while the tick is not
    known."""
    if not math.isfinite(tick):
        return {}
    known = t - RAIL_LAG_TICKS * tick
    return {rid: track.forecast(known, period) for rid, track in rails.items()}


def rail_dp(v, predict, at: float) -> float:
    """Rail pressure of valve schedule v's rail predicted at time `at` [s] by `predict` (the
    first of its rail's rail_forecasts; None: no forecast), minus the feed-forward's reference
    [Pa]; 0 without a forecast or a prediction."""
    if predict is None:
        return 0.0
    p = predict(at)
    return p - v.sens.p_ref if math.isfinite(p) else 0.0


def rail_dp_at(rails: dict, v, t: float, sent) -> float:
    """Rail pressure of valve schedule v's rail at time t [s] minus the reference [Pa]: from the
    samples kept, else the one predicted when the command `sent` went out, else 0."""
    track = rails.get(v.rail) if v.sens is not None else None
    p = track.at(t) if track is not None else math.nan
    if math.isfinite(p):
        return p - v.sens.p_ref
    return sent.rail_dp if sent is not None and math.isfinite(sent.rail_dp) else 0.0
