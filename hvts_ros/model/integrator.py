"""Fixed-step classical RK4 core, compiled with numba (nopython, nogil, cached).

Time grid: the plant's time is always a grid point t_k = k dt (k an integer, no
accumulated rounding), so state samples are exactly equally spaced. A solenoid
command whose execution time falls inside a step splits that step: RK4 advances
to the command time, the command is applied, and a second RK4 sub-step returns
to the grid. Switching timing is therefore exact to rounding, independent of dt.

Event monitor: after every (sub)step the lift is checked for crossings of the
seat (y = 0) and of the timing threshold, interpolated linearly within the step.
One actuation runs from lift-off to re-seating; it yields one event record (see
``EV_*``). Actuations whose peak stays under the timing threshold (seat bounces)
are not reported as events.

Contact onsets: a step that crosses one of the model's non-smooth points (spool
stops, valve seat, end stop, spool centre; ``_switches``) is cut at the crossing,
found inside the step like a command time (``_step_located``), and finished from
there, so RK4 keeps its fourth order through impacts.

Numerical guard: a step that produces a non-finite state, an absolute pressure
below -1 MPa (far beyond any rounding of the E(p) floor) or above 20 times the
supply set point, or a lift outside [-1 mm, 1.5 x stroke], is undone and the
call returns with a status code (``STATUS_*``) and the state of the last good step.
So is a stall: pressures that stop moving while their true derivative is large
(RK4's spurious fixed point beyond its stability limit; ``STALL_*``).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .equations import (N_INTEGRATED, N_STATE, P_PS_SET, P_STROKE, P_XMAX, S_CMD, S_ENERGY, S_PA,
                        S_PB, S_PS, S_V, S_VX, S_X, S_Y, rhs)

# status codes returned by advance()
STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_PRESSURE_BOUND = 2
STATUS_LIFT_BOUND = 3
STATUS_SPURIOUS_REST = 4
STATUS_TEXT = {
    STATUS_OK: 'ok',
    STATUS_NONFINITE: 'state became non-finite (integrator diverged)',
    STATUS_PRESSURE_BOUND: 'chamber or supply pressure left physical bounds',
    STATUS_LIFT_BOUND: 'lift left physical bounds',
    STATUS_SPURIOUS_REST: 'pressures stopped moving while their derivative is large: a spurious '
                          'fixed point of RK4, dt beyond the stability limit of the stiffest mode',
}

# sample columns
(C_T, C_LIFT, C_VEL, C_SPOOL, C_PA, C_PB, C_PS, C_ENERGY) = range(8)
N_SAMPLE_COLS = 8
SAMPLE_COLUMNS = ('t', 'lift', 'velocity', 'spool_position', 'p_a', 'p_b', 'p_supply',
                  'supply_energy')

# event record fields
(EV_T_LIFTOFF, EV_T_OPEN, EV_T_CLOSE, EV_T_SEAT, EV_PEAK_LIFT, EV_PEAK_VEL, EV_SEAT_VEL,
 EV_TIME_AREA, EV_ENERGY) = range(9)
N_EVENT_FIELDS = 9
EVENT_FIELDS = ('t_liftoff', 't_open', 't_close', 't_seat', 'peak_lift', 'peak_velocity',
                'seating_velocity', 'time_area', 'supply_energy')

# monitor slots
(M_PHASE, M_T_LIFTOFF, M_T_OPEN, M_T_CLOSE, M_PEAK_LIFT, M_PEAK_VEL, M_TIME_AREA,
 M_E_LAST_SEAT, M_STALLED) = range(9)
N_MONITOR = 9

# spurious fixed point: a pressure whose step change stays below STALL_RATIO of h f(s)
# while h f(s) exceeds STALL_PRESSURE x p_set, for STALL_STEPS grid steps in a row. For a
# linear mode z = h lambda the ratio is (R(z) - 1)/z (R: RK4's amplification), 0.37 at
# z = -1.87 and 0 at the real-axis limit z = -2.785, where RK4 stalls on a false rest.
STALL_RATIO = 0.1
STALL_PRESSURE = 1e-3
STALL_STEPS = 4

_JIT = dict(nogil=True, cache=True, fastmath=False, error_model='numpy')
# the step, the guard and the event monitor are inlined into advance() (numba IR inlining):
# 2.75 -> 2.86 M steps/s; inlining rhs() as well was slower (2.76), so it stays a call
_INLINE = dict(_JIT, inline='always')


def new_monitor(state: np.ndarray) -> np.ndarray:
    m = np.zeros(N_MONITOR)
    m[M_PHASE] = 1.0 if state[S_Y] > 0.0 else 0.0
    m[M_T_OPEN] = np.nan
    m[M_T_CLOSE] = np.nan
    m[M_E_LAST_SEAT] = state[S_ENERGY]
    return m


@njit(**_INLINE)
def rk4_step(s, h, pv, f_ext, k1, k2, k3, k4, tmp, q):
    """One classical RK4 step of size h, in place on s (Butcher tableau 0,1/2,1/2,1; 1/6,1/3,1/3,1/6)."""
    rhs(s, pv, f_ext, k1, q)
    for i in range(N_INTEGRATED):
        tmp[i] = s[i] + 0.5 * h * k1[i]
    tmp[S_CMD] = s[S_CMD]
    rhs(tmp, pv, f_ext, k2, q)
    for i in range(N_INTEGRATED):
        tmp[i] = s[i] + 0.5 * h * k2[i]
    rhs(tmp, pv, f_ext, k3, q)
    for i in range(N_INTEGRATED):
        tmp[i] = s[i] + h * k3[i]
    rhs(tmp, pv, f_ext, k4, q)
    h6 = h / 6.0
    for i in range(N_INTEGRATED):
        s[i] += h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


# contact onsets: switching functions g_i(s), > 0 in contact (see _switches)
N_SWITCH = 5
SWITCH_NAMES = ('spool open stop', 'spool close stop', 'valve seat', 'valve end stop',
                'spool centre')
SWITCH_TOL = 1e-13  # [s] a located onset is bracketed to this width of time
MAX_LOCATIONS = 16  # onsets located per grid step; more (a chatter) are stepped through


@njit(**_INLINE)
def _switches(s, pv, g):
    """The model's non-smooth points as switching functions of the state [m].

    Spool stops (x = +-x_max) and valve seat and end stop (y = 0, y = stroke), where a
    contact force sets in, and the spool centre (x = 0), where the distributor's flows
    and flow forces change lands. Each is a position, so its time derivative is a
    velocity of the state, which the secant search below does not need.
    """
    x = s[S_X]
    xmax = pv[P_XMAX]
    y = s[S_Y]
    g[0] = x - xmax
    g[1] = -xmax - x
    g[2] = -y
    g[3] = y - pv[P_STROKE]
    g[4] = x


@njit(**_INLINE)
def _check(s, pv):
    for i in range(N_INTEGRATED):
        if not math.isfinite(s[i]):
            return STATUS_NONFINITE
    pmax = 20.0 * pv[P_PS_SET]
    for i in (S_PA, S_PB, S_PS):
        if s[i] < -1e6 or s[i] > pmax:
            return STATUS_PRESSURE_BOUND
    if s[S_Y] < -1e-3 or s[S_Y] > 1.5 * pv[P_STROKE]:
        return STATUS_LIFT_BOUND
    return STATUS_OK


@njit(**_INLINE)
def _monitor(mon, t0, y0, v0, t1, y1, v1, energy, thr, events, n_ev):
    """Update the event monitor for one (sub)step; returns the new event count."""
    if mon[M_PHASE] == 0.0:
        if y0 <= 0.0 < y1:
            f = -y0 / (y1 - y0)
            mon[M_PHASE] = 1.0
            mon[M_T_LIFTOFF] = t0 + f * (t1 - t0)
            mon[M_T_OPEN] = np.nan
            mon[M_T_CLOSE] = np.nan
            mon[M_PEAK_LIFT] = y1
            mon[M_PEAK_VEL] = abs(v1)
            mon[M_TIME_AREA] = 0.5 * y1 * (1.0 - f) * (t1 - t0)
        return n_ev
    # lifted
    ya = y0 if y0 > 0.0 else 0.0
    yb = y1 if y1 > 0.0 else 0.0
    mon[M_TIME_AREA] += 0.5 * (ya + yb) * (t1 - t0)
    if y1 > mon[M_PEAK_LIFT]:
        mon[M_PEAK_LIFT] = y1
    if abs(v1) > mon[M_PEAK_VEL]:
        mon[M_PEAK_VEL] = abs(v1)
    if y0 < thr <= y1 and math.isnan(mon[M_T_OPEN]):
        mon[M_T_OPEN] = t0 + (thr - y0) / (y1 - y0) * (t1 - t0)
    if y0 >= thr > y1:
        mon[M_T_CLOSE] = t0 + (y0 - thr) / (y0 - y1) * (t1 - t0)
    if y0 > 0.0 >= y1:
        f = y0 / (y0 - y1)
        t_seat = t0 + f * (t1 - t0)
        mon[M_PHASE] = 0.0
        if mon[M_PEAK_LIFT] >= thr and n_ev < events.shape[0]:
            e = events[n_ev]
            e[EV_T_LIFTOFF] = mon[M_T_LIFTOFF]
            e[EV_T_OPEN] = mon[M_T_OPEN]
            e[EV_T_CLOSE] = mon[M_T_CLOSE]
            e[EV_T_SEAT] = t_seat
            e[EV_PEAK_LIFT] = mon[M_PEAK_LIFT]
            e[EV_PEAK_VEL] = mon[M_PEAK_VEL]
            e[EV_SEAT_VEL] = abs(v0 + f * (v1 - v0))
            e[EV_TIME_AREA] = mon[M_TIME_AREA]
            e[EV_ENERGY] = energy - mon[M_E_LAST_SEAT]
            mon[M_E_LAST_SEAT] = energy
            n_ev += 1
    return n_ev


@njit(**_INLINE)
def _step_located(s, h, pv, f_ext, k1, k2, k3, k4, tmp, q, s0, g0, g1):
    """One RK4 (sub)step of at most h from s that stops at the first contact onset inside.

    s0 <- s (the start) is kept. Returns the length actually stepped. If the full step
    changes the side of a switching function (g_i changes sign), the crossing is found
    by regula falsi (Illinois) on the length of a single RK4 step from s0 and the step
    ends just past it: every RK4 step then sees a smooth right-hand side, as at a
    solenoid command, and RK4 keeps its fourth order (onsets otherwise inject
    first- or second-order errors wherever a step happens to land). Landing past the
    crossing (by at most SWITCH_TOL) puts the state on its new side, so the sides are
    read from the state alone. g0 holds the switching functions at s on entry and at
    the new s on return.
    """
    for i in range(N_STATE):
        s0[i] = s[i]
    rk4_step(s, h, pv, f_ext, k1, k2, k3, k4, tmp, q)
    _switches(s, pv, g1)
    first = -1
    f_first = 2.0
    for i in range(N_SWITCH):
        if (g1[i] > 0.0) != (g0[i] > 0.0):
            # estimate of the crossing's fraction of the step (linear in g)
            den = g0[i] - g1[i]
            f = g0[i] / den if den != 0.0 else 0.5
            if f < f_first:
                f_first = f
                first = i
    if first < 0:
        for i in range(N_SWITCH):
            g0[i] = g1[i]
        return h
    # bracket [a, b] in step length, ga on the start side, gb past it
    a = 0.0
    b = h
    ga = g0[first]
    gb = g1[first]
    kept = 0
    hc = h
    for _ in range(60):
        if b - a <= SWITCH_TOL:
            break
        den = ga - gb
        hc = a + (b - a) * (ga / den if den != 0.0 else 0.5)
        if not (a < hc < b):
            hc = 0.5 * (a + b)
        for i in range(N_STATE):
            s[i] = s0[i]
        rk4_step(s, hc, pv, f_ext, k1, k2, k3, k4, tmp, q)
        _switches(s, pv, g1)
        gc = g1[first]
        if (gc > 0.0) == (gb > 0.0):
            b = hc
            gb = gc
            if kept == -1:
                ga *= 0.5
            kept = -1
        else:
            a = hc
            ga = gc
            if kept == 1:
                gb *= 0.5
            kept = 1
    if hc != b:
        for i in range(N_STATE):
            s[i] = s0[i]
        rk4_step(s, b, pv, f_ext, k1, k2, k3, k4, tmp, q)
        _switches(s, pv, g1)
    for i in range(N_SWITCH):
        g0[i] = g1[i]
    return b


@njit(**_JIT)
def advance(s, k0, n_steps, dt, pv, f_ext, cmd_t, cmd_u, n_cmd, decim, thr,
            samples, mon, events, result):
    """Integrate one valve from grid point k0 over n_steps steps of dt.

    s: state (N_STATE), modified in place. cmd_t/cmd_u: the first n_cmd commands,
    sorted by execution time; those at or before k0*dt are applied at the start.
    Samples (SAMPLE_COLUMNS) are written at every grid point k in (k0, k0+n_steps]
    with k % decim == 0; events (EVENT_FIELDS) as actuations complete.
    Each grid step is split at the solenoid commands inside it and at the contact
    onsets inside it (_step_located); the split points are found from the state alone,
    so a run is bit-identical whatever the chunking of its calls.
    result <- [grid steps done, samples written, events written, commands applied,
    RK4 (sub)steps taken, status]. The number of samples and events must fit
    their arrays (the caller sizes them; overflowing events are dropped and
    counted as written = capacity).
    """
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    tmp = np.empty(N_STATE)
    q = np.empty(8)
    s0 = np.empty(N_STATE)
    g0 = np.empty(N_SWITCH)
    g1 = np.empty(N_SWITCH)
    last = s.copy()
    n_s = 0
    n_ev = 0
    ic = 0
    n_rk = 0
    status = STATUS_OK
    t = k0 * dt
    while ic < n_cmd and cmd_t[ic] <= t:
        s[S_CMD] = cmd_u[ic]
        ic += 1
    _switches(s, pv, g0)
    done = 0
    while done < n_steps:
        k = k0 + done + 1
        t_next = k * dt
        tcur = (k - 1) * dt
        for i in range(N_STATE):
            last[i] = s[i]
        n_loc = 0
        while True:
            if ic < n_cmd and cmd_t[ic] < t_next:
                t_to = cmd_t[ic]
            else:
                t_to = t_next
            while tcur < t_to:
                h = t_to - tcur
                y0 = s[S_Y]
                v0 = s[S_V]
                if n_loc < MAX_LOCATIONS:
                    hs = _step_located(s, h, pv, f_ext, k1, k2, k3, k4, tmp, q, s0, g0, g1)
                else:
                    rk4_step(s, h, pv, f_ext, k1, k2, k3, k4, tmp, q)
                    _switches(s, pv, g0)
                    hs = h
                n_rk += 1
                t1 = t_to if hs >= h else tcur + hs
                if hs < h:
                    n_loc += 1
                elif h > 0.99 * dt:  # a whole grid step (t_next - t_prev is dt to rounding)
                    stalled = False
                    for i in (S_PA, S_PB, S_PS):
                        f = h * k1[i]
                        if abs(f) > STALL_PRESSURE * pv[P_PS_SET] and \
                                abs(s[i] - s0[i]) < STALL_RATIO * abs(f):
                            stalled = True
                    mon[M_STALLED] = mon[M_STALLED] + 1.0 if stalled else 0.0
                n_ev = _monitor(mon, tcur, y0, v0, t1, s[S_Y], s[S_V], s[S_ENERGY], thr,
                                events, n_ev)
                tcur = t1
            if t_to == t_next:
                break
            s[S_CMD] = cmd_u[ic]
            ic += 1
        status = _check(s, pv)
        if status == STATUS_OK and mon[M_STALLED] >= STALL_STEPS:
            status = STATUS_SPURIOUS_REST
        if status != STATUS_OK:
            for i in range(N_STATE):
                s[i] = last[i]
            break
        done += 1
        if k % decim == 0 and n_s < samples.shape[0]:
            row = samples[n_s]
            row[C_T] = t_next
            row[C_LIFT] = s[S_Y]
            row[C_VEL] = s[S_V]
            row[C_SPOOL] = s[S_X]
            row[C_PA] = s[S_PA]
            row[C_PB] = s[S_PB]
            row[C_PS] = s[S_PS]
            row[C_ENERGY] = s[S_ENERGY]
            n_s += 1
    result[0] = done
    result[1] = n_s
    result[2] = n_ev
    result[3] = ic
    result[4] = n_rk
    result[5] = status


@njit(parallel=True, nogil=True, cache=True, error_model='numpy')
def advance_many(states, k0, n_steps, dt, pvs, f_ext, cmd_t, cmd_u, n_cmd, decim, thr,
                 samples, mons, events, results):
    """advance() for many valves (or parameter sets) at once, spread over all cores.

    Row i of each array is valve i: states (n, N_STATE), pvs (n, N_PARAMS),
    f_ext (n), cmd_t/cmd_u (n, K), n_cmd (n), samples (n, S, 8), mons (n, N_MONITOR),
    events (n, E, N_EVENT_FIELDS), results (n, 6). All valves share the time grid.
    """
    n = states.shape[0]
    for i in prange(n):
        advance(states[i], k0, n_steps, dt, pvs[i], f_ext[i], cmd_t[i], cmd_u[i], n_cmd[i],
                decim, thr, samples[i], mons[i], events[i], results[i])
