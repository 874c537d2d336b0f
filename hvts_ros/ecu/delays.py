"""The hydraulic delays of one valve as the schedule uses them (ValveDelays, the base of
schedule.ValveSchedule): from a command to the timing-threshold crossing, the feed-forward's
(feedforward.delay_table at the valve's parameters; partial_lift's branch for a held actuation)
plus the bias the closed loop learned, the rail pressure's share (sensitivity x (predicted -
reference): SupplySensitivity, HeldSensitivity) and the cylinder gas load's (gas_delays, per map
point, interpolated in the speed). The closing delay and the CLOSE time depend on each other
(close_delay solves d = D(t_close - d - OPEN time)). The attributes it reads are ValveSchedule's
(table, branch, sens, gas, weights, bias_open, bias_close, dp_open, dp_close, open_exec,
open_hold, hold, params, kind, offset, hold_points)."""
from __future__ import annotations

import functools
import math

import numpy as np

from ..model.cylinder import CylinderParams
from .feedforward import closing_equation, interp
from .gas_delays import GasDelays, gas_load_delays
from .partial_lift import HeldSensitivity, held_supply_sensitivity

CLOSE_SOLVED = 1e-9        # [s] the closing delay is solved once a step moves it by less
CLOSE_SECANT_STEPS = 40    # [1] steps at most after the fixed-point ones (a bracket halved 40 times: 1e-12 of it)
CLOSE_SLOPE_FLOOR = 0.1    # [1] the least divisor of a secant step (where the delay falls with the CLOSE time)


class ValveDelays:
    """The delays of one valve (module docstring); a base of ValveSchedule, whose state it reads."""

    def close_rail_slope(self) -> float:
        """A bound of d(closing delay) / d(rail pressure) in close_delay's equation [s/Pa]: the
        largest slope over the pressure of the closing tables (full lift: SupplySensitivity's
        d_close and close_share's table; held, with a branch: HeldSensitivity's d_close) plus the
        gas load's correction at the current speed; a valve on a rail only."""
        sens, hs = self.sens, held_supply_sensitivity(self.params) if self.branch is not None else None
        key, bound = self._close_slope
        if key is None or key[0] is not sens or key[1] is not hs:
            bound = max(abs(x) for x in sens.d_close)
            if sens.share is not None:
                ps = sens.share_p
                bound = max(bound, max(abs(b - a) / (ps[i + 1] - ps[i]) for i in range(len(ps) - 1)
                                       for a, b in zip(sens.share[i], sens.share[i + 1])))
            if hs is not None:
                bound = max(bound, float(np.abs(hs.d_close).max()))
            self._close_slope = (sens, hs), bound
        return bound + abs(self._gas_at(3))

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
        return self.table.close_at(open_for)

    def close_delay(self, t_close: float) -> float:
        """The closing delay to schedule for a closing (threshold crossing) at t_close [s]
        after the last OPEN sent (the delay d and the CLOSE time depend on each other: d =
        D(t_close - d - OPEN time)): fixed-point steps from the settled delay (two at full lift,
        three held), then, at full lift while g(d) = d - D(t_close - d - OPEN time) is
        CLOSE_SOLVED or more from 0, secant steps through g's last two points (D is piecewise
        linear: a secant within one piece is exact), the slope held at CLOSE_SLOPE_FLOOR or more
        (where the delay falls with the CLOSE time), kept inside the bracket of the points
        with g < 0 and g > 0 seen (its middle else), until a step or the bracket is narrower
        than CLOSE_SOLVED: where the valve just reaches its stroke D rises almost as fast as the
        CLOSE time, and the fixed-point steps converge slowly, 60 us off after two of them at
        7700 rpm; where D jumps (the edge of the closing table over the supply pressure) g may
        step over 0, and the answer is the jump's time."""
        delay = self._close_equation()
        d = delay(math.inf)
        if not math.isfinite(self.open_exec):
            return d
        span = t_close - self.open_exec
        if not math.isnan(self.open_hold):
            for _ in range(3):
                d = delay(span - d)
            return d
        x0, x1 = d, delay(span - d)
        d = delay(span - x1)
        g0, g1 = x0 - x1, x1 - d
        lo, hi = -math.inf, math.inf  # g < 0 at lo, > 0 at hi
        for x, g in ((x0, g0), (x1, g1)):
            if g < 0.0:
                lo = max(lo, x)
            elif g > 0.0:
                hi = min(hi, x)
        for _ in range(CLOSE_SECANT_STEPS):
            if abs(g1) < CLOSE_SOLVED:
                break
            slope = (g1 - g0) / (x1 - x0) if x1 != x0 else 1.0
            x = x1 - g1 / max(slope, CLOSE_SLOPE_FLOOR)
            if not lo < x < hi and lo > -math.inf and hi < math.inf:
                x = 0.5 * (lo + hi)
            x0, g0 = x1, g1
            x1 = x
            d = delay(span - x1)
            g1 = x1 - d
            if g1 < 0.0:
                lo = max(lo, x1)
            elif g1 > 0.0:
                hi = min(hi, x1)
            if abs(x1 - x0) < CLOSE_SOLVED or hi - lo < CLOSE_SOLVED:
                d = x1
                break
        return d

    def _close_equation(self):
        """D(open_for) of close_delay: close_delay0 at the last OPEN's HOLD delay, plus the gas
        load's share, the bias and rail_close, with what does not change with open_for found once."""
        gas, bias, hold = self.gas_close, self.bias_close, self.open_hold
        held = math.isfinite(hold) and self.branch is not None
        if self.sens is not None and not held:  # (the ECU's most frequent case: one function)
            return closing_equation(self.table, self.sens, self.dp_close, gas, bias, self._gas_at(3) * self.dp_close)
        if held:
            ff = functools.partial(self.branch.close_delay_at, hold)
        else:
            xp, fp = self.table.open_for, self.table.d_close

            def ff(open_for):  # (DelayTable.close_at)
                return interp(open_for, xp, fp)
        if self.sens is None:
            return lambda open_for: ff(open_for) + gas + bias + 0.0
        dp, g3, hs = self.dp_close, self._gas_at(3), self.held_sens(hold)
        if hs is not None:
            return lambda open_for: ff(open_for) + gas + bias + (hs.close_at(hold, open_for) + g3) * dp
        return lambda open_for: ff(open_for) + gas + bias + (self.sens.close_share(open_for, dp) + g3 * dp)

    _gas_now: tuple = (None, None, ())  # (gas, weights, GasDelays' fields at those weights) of _gas_at

    def _gas_at(self, field: int) -> float:
        """Field `field` of GasDelays interpolated at the current speed (0: no gas load); the four
        fields found once per gas table and map weights (both are replaced, never changed in place,
        when they change), not at each of the ten-odd asks of a command."""
        gas = self.gas
        if gas is None:
            return 0.0
        now = self._gas_now
        if now[0] is not gas or now[1] is not self.weights:
            w = self.weights
            now = self._gas_now = (gas, w, tuple(sum(gas[i][f] * x for i, x in w) for f in range(len(GasDelays._fields))))
        return now[2][field]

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
        self.replan()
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
        return self.rail_close_share(open_for, self.open_hold, self.dp_close) if self.sens is not None else 0.0

    def rail_close_share(self, open_for: float, hold_delay: float, dp: float) -> float:
        """The closing delay's change [s] when the supply pressure is dp [Pa] off the reference, for
        a CLOSE open_for [s] after the OPEN of an actuation held hold_delay [s] after it (nan: full
        lift): a held valve's slope x dp, a valve at full lift SupplySensitivity.close_share (not
        linear where it just reaches its stroke), each with the gas load's correction x dp; a valve
        on a rail only."""
        hs = self.held_sens(hold_delay)
        if hs is not None:
            return (hs.close_at(hold_delay, open_for) + self._gas_at(3)) * dp
        return self.sens.close_share(open_for, dp) + self._gas_at(3) * dp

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
        rail pressure predicted for the next OPEN when plan last looked at it) [s]."""
        return self._open_delay()[0]

    def _open_delay(self) -> tuple[float, float]:
        """(d_open [s], its slope in the rail pressure [s/Pa], 0 without a rail)."""
        h = self.hold
        s = self.supply_open(h.delay if h is not None else math.nan) if self.sens is not None else 0.0
        rail = s * self.dp_open if self.sens is not None else 0.0
        return self.d_open_ff(h.delay if h is not None else math.nan) + self.gas_open + self.bias_open + rail, s

    @property
    def d_close(self) -> float:
        return self.d_close0 + self.bias_close
