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
stops, valve seat, end stop, spool centre, the valve's reversal, the cushion entries, the
friction band's edges and the contacts' separation speeds; ``_switches``) is cut at the crossing,
found inside the step like a command time (``_step_located``), and finished from
there, so RK4 keeps its fourth order through impacts.

Numerical guard: a step that produces a non-finite state, an absolute pressure
below 0 (no oil in tension: eq. (3)'s modulus vanishes at the vapour pressure, so that
only a failed step gets there; equations.gas_pressure) or above 20 times the
supply set point, or a lift outside [-1 mm, 1.5 x stroke], is undone and the
call returns with a status code (``STATUS_*``) and the state of the last good step.
So is a stall: pressures that stop moving while their true derivative is large
(RK4's spurious fixed point beyond its stability limit; ``STALL_*``).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .equations import (GS_TC, N_FLOWS, N_GS, N_INTEGRATED, N_RAIL, N_STATE, NB, P_A1, P_A2, P_CUSH_ON, P_GBLEED2,
                        P_GENTRY2, P_VSEP_END, P_VSEP_SEAT,
                        P_INV_LCUSH, P_LCUSH, P_PCAV, P_PS_SET, P_STROKE, P_THR, P_VEPS, P_XMAX, cushion_pressures,
                        R_E_PUMP, R_E_RELIEF, R_P, R_Q_PUMP, RP_PSET, S_CMD, S_ENERGY, S_PA, S_PB, S_PS, S_V, S_X, S_Y,
                        rail_flows, rail_rhs, rhs_range, stage_forces, stage_forces_at)

# status codes of a valve in a call (results[j, R_STATUS])
STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_PRESSURE_BOUND = 2
STATUS_LIFT_BOUND = 3
STATUS_SPURIOUS_REST = 4
STATUS_IDLE = -1  # set by the caller: the column is left as it is (not stepped) in this call
STATUS_TEXT = {
    STATUS_OK: 'ok',
    STATUS_NONFINITE: 'state became non-finite (integrator diverged)',
    STATUS_PRESSURE_BOUND: 'chamber or supply pressure left physical bounds',
    STATUS_LIFT_BOUND: 'lift left physical bounds',
    STATUS_SPURIOUS_REST: 'pressures stopped moving while their derivative is large: a spurious '
                          'fixed point of RK4, dt beyond the stability limit of the stiffest mode',
}

# sample columns
(C_T, C_LIFT, C_VEL, C_SPOOL, C_PA, C_PB, C_PS, C_ENERGY, C_PCA, C_PCB) = range(10)
N_SAMPLE_COLS = 10
# p_cushion_a, p_cushion_b: the pressure on the piston's faces, p_a and p_b plus the rise in
# their cushions (equations.cushion_pressures; equal to p_a, p_b outside the cushions)
SAMPLE_COLUMNS = ('t', 'lift', 'velocity', 'spool_position', 'p_a', 'p_b', 'p_supply',
                  'supply_energy', 'p_cushion_a', 'p_cushion_b')

# event record fields
(EV_T_LIFTOFF, EV_T_OPEN, EV_T_CLOSE, EV_T_SEAT, EV_PEAK_LIFT, EV_PEAK_VEL, EV_SEAT_VEL,
 EV_TIME_AREA, EV_ENERGY, EV_CAVITATION) = range(10)
N_EVENT_FIELDS = 10
# cavitation_count: how often a chamber pressure fell below ValveParams.cavitation_pressure
# during the actuation (read at the end of every step and sub-step), where the paper's
# no-cavitation assumption fails
EVENT_FIELDS = ('t_liftoff', 't_open', 't_close', 't_seat', 'peak_lift', 'peak_velocity',
                'seating_velocity', 'time_area', 'supply_energy', 'cavitation_count')

# monitor slots
(M_PHASE, M_T_LIFTOFF, M_T_OPEN, M_T_CLOSE, M_PEAK_LIFT, M_PEAK_VEL, M_TIME_AREA,
 M_E_LAST_SEAT, M_STALLED, M_CAV_BELOW, M_CAV_COUNT) = range(11)
N_MONITOR = 11

# spurious fixed point: a pressure whose step change stays below STALL_RATIO of h f(s)
# while h f(s) exceeds STALL_PRESSURE x p_set, for STALL_STEPS grid steps in a row. For a
# linear mode z = h lambda the ratio is (R(z) - 1)/z (R: RK4's amplification), 0.37 at
# z = -1.87 and 0 at the real-axis limit z = -2.785, where RK4 stalls on a false rest.
STALL_RATIO = 0.1
STALL_PRESSURE = 1e-3
STALL_STEPS = 4

# The kernel runs without numba's reference counting (_nrt=False): no array is allocated inside
# it (advance_bank and advance_rail allocate the work arrays and hand them to _bank_steps and
# _rail_steps), and every array view, tuple of arrays and call passes without the atomic
# increments and decrements of the arrays' reference counts, which took about a sixth of the
# engine kernel's time (perf: lock incq/decq in NRT_incref/NRT_decref)
_KERNEL = dict(nogil=True, cache=True, fastmath={'contract'}, error_model='numpy', _nrt=False)  # fast-math: equations._JIT
_JIT = dict(_KERNEL, _nrt=True)  # the two entry points, which allocate
# the per-valve bookkeeping is inlined into advance_bank (numba IR inlining: a call passing
# numba arrays costs more than the work); rhs_range and _rk4_all are not, because IR
# inlining keeps LLVM from vectorising their loops over the valves
_INLINE = dict(_KERNEL, inline='always')

# per-valve result slots of advance_bank()
(R_DONE, R_SAMPLES, R_EVENTS, R_APPLIED, R_RK4, R_STATUS) = range(6)
N_RESULT = 6


def new_monitor(state: np.ndarray) -> np.ndarray:
    m = np.zeros(N_MONITOR)
    m[M_PHASE] = 1.0 if state[S_Y] > 0.0 else 0.0
    m[M_T_OPEN] = np.nan
    m[M_T_CLOSE] = np.nan
    m[M_E_LAST_SEAT] = state[S_ENERGY]
    return m


@njit(**_INLINE)
def _cushion_samples(samples, j, row, S, P):
    """samples[j, row, C_PCA / C_PCB] <- valve j's piston-face pressures p_a + dp_A, p_b + dp_B."""
    dca, dcb = cushion_pressures(S[S_Y, j], S[S_V, j], P[P_STROKE, j], P[P_LCUSH, j], P[P_INV_LCUSH, j],
                                 P[P_A1, j], P[P_A2, j], P[P_GBLEED2, j], P[P_GENTRY2, j], P[P_CUSH_ON, j])
    samples[j, row, C_PCA] = S[S_PA, j] + dca
    samples[j, row, C_PCB] = S[S_PB, j] + dcb


@njit(**_INLINE)
def _feed(FEED, j, t):
    """The supply lines' upstream pressures PU of FEED = (PU, t0, H, p0, d0, p1, d1) at time t
    [s]: as they are (H = 0: each line's set point), or valve j's line fed by a rail whose
    pressure over the grid step [t0, t0 + H] is the cubic Hermite interpolant of its values p0,
    p1 [Pa] and rates d0, d1 [Pa/s] at the step's ends (a valve stepped alone inside a coupled
    step: _rail_steps)."""
    PU, t0, H, p0, d0, p1, d1 = FEED
    if H > 0.0:
        u = (t - t0) / H
        u2 = u * u
        u3 = u2 * u
        PU[j] = ((2.0 * u3 - 3.0 * u2 + 1.0) * p0 + (u3 - 2.0 * u2 + u) * (H * d0)
                 + (3.0 * u2 - 2.0 * u3) * p1 + (u3 - u2) * (H * d1))
    return PU


@njit(**_INLINE)
def _rk4_col(S, j, t, h, P, LD, FEED, K1, K2, K3, K4, T, Q):
    """One classical RK4 step of size h from time t on valve j, in place on its column of S.

    Butcher tableau 0, 1/2, 1/2, 1; weights 1/6, 1/3, 1/3, 1/6. Arrays are the flat
    (rows x NB) views of rhs_range; LD the loads (stage_forces), FEED the supply (_feed). The
    same operations, in the same order, as _rk4_all, so that a valve stepped alone and in a
    bank agree to the bit.
    """
    hh = 0.5 * h
    jj = np.uint64(j)
    FO = LD[4]  # the stage's forces (stage_forces)
    stage_forces(LD, t, j, j + 1)
    rhs_range(S, P, FO, _feed(FEED, j, t), K1, Q, j, j + 1)
    for i in range(N_INTEGRATED):
        r = np.uint64(i * NB) + jj
        T[r] = S[r] + hh * K1[r]
    T[np.uint64(S_CMD * NB) + jj] = S[np.uint64(S_CMD * NB) + jj]
    stage_forces(LD, t + hh, j, j + 1)  # the two middle stages share their time
    rhs_range(T, P, FO, _feed(FEED, j, t + hh), K2, Q, j, j + 1)
    for i in range(N_INTEGRATED):
        r = np.uint64(i * NB) + jj
        T[r] = S[r] + hh * K2[r]
    rhs_range(T, P, FO, _feed(FEED, j, t + hh), K3, Q, j, j + 1)
    for i in range(N_INTEGRATED):
        r = np.uint64(i * NB) + jj
        T[r] = S[r] + h * K3[r]
    stage_forces(LD, t + h, j, j + 1)
    rhs_range(T, P, FO, _feed(FEED, j, t + h), K4, Q, j, j + 1)
    h6 = h / 6.0
    for i in range(N_INTEGRATED):
        r = np.uint64(i * NB) + jj
        S[r] += h6 * (K1[r] + 2.0 * K2[r] + 2.0 * K3[r] + K4[r])


@njit(**_INLINE)
def _stage(T, S, c, K):
    """The stage state T = S + c K of the integrated rows, S_CMD carried, over all NB columns of
    the flat (rows x NB) views: one loop of a constant trip count, vectorised with one alias
    check (a loop per row over n columns paid its set-up nine times)."""
    for r in range(np.uint64(N_INTEGRATED * NB)):  # (unsigned: no negative-index wraparound)
        T[r] = S[r] + c * K[r]
    for r in range(np.uint64(S_CMD * NB), np.uint64((S_CMD + 1) * NB)):
        T[r] = S[r]


@njit(**_INLINE)
def _rk4_sum(S, h6, K1, K2, K3, K4):
    """S += h/6 (K1 + 2 K2 + 2 K3 + K4) over the integrated rows, all NB columns (_stage)."""
    for r in range(np.uint64(N_INTEGRATED * NB)):
        S[r] += h6 * (K1[r] + 2.0 * K2[r] + 2.0 * K3[r] + K4[r])


@njit(**_KERNEL)
def _rk4_all(S, n, t, h, P, LD, PU, K1, K2, K3, K4, T, Q):
    """_rk4_col for valves 0..n-1 at once: loops over the valves innermost (SIMD lanes). The
    stage sums run over all NB columns (_stage): the columns from n on must hold finite states
    and zero derivatives."""
    hh = 0.5 * h
    FO = LD[4]  # the stage's forces (stage_forces)
    stage_forces_at(LD, t, n, False)
    rhs_range(S, P, FO, PU, K1, Q, 0, n)
    _stage(T, S, hh, K1)
    stage_forces(LD, t + hh, 0, n)  # the two middle stages share their time
    rhs_range(T, P, FO, PU, K2, Q, 0, n)
    _stage(T, S, hh, K2)
    rhs_range(T, P, FO, PU, K3, Q, 0, n)
    _stage(T, S, h, K3)
    stage_forces_at(LD, t + h, n, True)
    rhs_range(T, P, FO, PU, K4, Q, 0, n)
    _rk4_sum(S, h / 6.0, K1, K2, K3, K4)


# contact onsets: switching functions g_i(s), > 0 on one side (see _switches)
N_SWITCH = 12
SWITCH_NAMES = ('spool open stop', 'spool close stop', 'valve seat', 'valve end stop',
                'spool centre', 'valve reversal', 'seat cushion entry', 'end cushion entry',
                'friction band, opening side', 'friction band, closing side',
                'end stop separating', 'seat separating')
SWITCH_TOL = 1e-5  # a located onset is bracketed to this fraction of the step it lies in (docs/model.md)
MAX_LOCATIONS = 16  # onsets located per grid step; more (a chatter) are stepped through


@njit(**_INLINE)
def _switches(S, j, P, G):
    """The model's non-smooth points as switching functions of valve j's state.

    Spool stops (x = +-x_max) and valve seat and end stop (y = 0, y = stroke), where a
    contact force sets in; the spool centre (x = 0), where the distributor's flows and
    flow forces change lands; the valve's reversal (v = 0), where a cushion's check valve
    opens or closes; the cushion entries (y = l_c, y = stroke - l_c), where a spear enters
    its port (equations.cushion_pressures); the edges of the friction's band (v = +-v_e),
    where eq. (2)'s regularised sign(v) joins sign(v) (equations.stribeck_friction: at a
    reversal the valve crosses the band in well under a step, so that the joint acts on RK4
    as a jump would); and the valve's separation speeds k / lambda of the end stop and the
    seat, v = -k / lambda and v = +k / lambda, beyond which a Hunt-Crossley contact's force
    d (k + lambda d') would pull and is clamped at zero (equations.contact_force: a kink while
    the valve is still in the contact, as when it leaves the end stop at the CLOSE); out of
    the contact these two carry 1e6 1/s per metre of distance from it, so that they do not
    change sides in free flight (they are located only in the contact and as the valve leaves
    it, where the right-hand side is smooth: a spare location).
    G[:, j] <- the functions [m, m/s].
    """
    x = S[S_X, j]
    xmax = P[P_XMAX, j]
    y = S[S_Y, j]
    stroke = P[P_STROKE, j]
    lc = P[P_LCUSH, j]
    G[0, j] = x - xmax
    G[1, j] = -xmax - x
    G[2, j] = -y
    G[3, j] = y - stroke
    G[4, j] = x
    G[5, j] = S[S_V, j]
    G[6, j] = lc - y
    G[7, j] = y - (stroke - lc)
    G[8, j] = S[S_V, j] - P[P_VEPS, j]
    G[9, j] = -P[P_VEPS, j] - S[S_V, j]
    # in the contact only: out of it a term of 1e6 1/s per metre from the contact keeps the
    # function positive (no location in free flight)
    G[10, j] = S[S_V, j] + P[P_VSEP_END, j] + 1e6 * max(stroke - y, 0.0)
    G[11, j] = P[P_VSEP_SEAT, j] - S[S_V, j] + 1e6 * max(y, 0.0)


@njit(**_INLINE)
def _sides_changed(G0, G1, j):
    for i in range(N_SWITCH):
        if (G1[i, j] > 0.0) != (G0[i, j] > 0.0):
            return True
    return False


@njit(**_INLINE)
def _check(S, j, P):
    for i in range(N_INTEGRATED):
        if not math.isfinite(S[i, j]):
            return STATUS_NONFINITE
    pmax = 20.0 * P[P_PS_SET, j]
    for i in (S_PA, S_PB, S_PS):
        if S[i, j] < 0.0 or S[i, j] > pmax:
            return STATUS_PRESSURE_BOUND
    if S[S_Y, j] < -1e-3 or S[S_Y, j] > 1.5 * P[P_STROKE, j]:
        return STATUS_LIFT_BOUND
    return STATUS_OK


@njit(**_INLINE)
def _stall(S, S0, K1, j, h, P, mons):
    """Count grid steps in a row on which a pressure stood still against a large h f(s)."""
    stalled = False
    for i in (S_PA, S_PB, S_PS):
        f = h * K1[i, j]
        if abs(f) > STALL_PRESSURE * P[P_PS_SET, j] and abs(S[i, j] - S0[i, j]) < STALL_RATIO * abs(f):
            stalled = True
    mons[j, M_STALLED] = mons[j, M_STALLED] + 1.0 if stalled else 0.0


@njit(**_INLINE)
def _monitor(mons, j, t0, y0, v0, t1, y1, v1, energy, thr, events, n_ev, p_low, p_cav):
    """Update valve j's event monitor mons[j] for one (sub)step; returns its new event count.

    p_low: the lower chamber pressure at the step's end [Pa]; a fall below p_cav during the
    actuation counts one cavitation excursion.

    Indexes mons and events (N, E, N_EVENT_FIELDS) in place: views of rows would cost more
    than the check itself.
    """
    below = p_low < p_cav
    if below and mons[j, M_CAV_BELOW] == 0.0:
        mons[j, M_CAV_COUNT] += 1.0
    mons[j, M_CAV_BELOW] = 1.0 if below else 0.0
    if mons[j, M_PHASE] == 0.0:
        mons[j, M_CAV_COUNT] = 1.0 if below else 0.0  # (seated: counted from the lift-off)
        if y0 <= 0.0 < y1:
            f = -y0 / (y1 - y0)
            mons[j, M_PHASE] = 1.0
            mons[j, M_T_LIFTOFF] = t0 + f * (t1 - t0)
            mons[j, M_T_OPEN] = np.nan
            mons[j, M_T_CLOSE] = np.nan
            mons[j, M_PEAK_LIFT] = y1
            mons[j, M_PEAK_VEL] = abs(v1)
            mons[j, M_TIME_AREA] = 0.5 * y1 * (1.0 - f) * (t1 - t0)
        return n_ev
    # lifted
    ya = y0 if y0 > 0.0 else 0.0
    yb = y1 if y1 > 0.0 else 0.0
    mons[j, M_TIME_AREA] += 0.5 * (ya + yb) * (t1 - t0)
    if y1 > mons[j, M_PEAK_LIFT]:
        mons[j, M_PEAK_LIFT] = y1
    if abs(v1) > mons[j, M_PEAK_VEL]:
        mons[j, M_PEAK_VEL] = abs(v1)
    if y0 < thr <= y1 and math.isnan(mons[j, M_T_OPEN]):
        mons[j, M_T_OPEN] = t0 + (thr - y0) / (y1 - y0) * (t1 - t0)
    if y0 >= thr > y1:
        mons[j, M_T_CLOSE] = t0 + (y0 - thr) / (y0 - y1) * (t1 - t0)
    if y0 > 0.0 >= y1:
        f = y0 / (y0 - y1)
        t_seat = t0 + f * (t1 - t0)
        mons[j, M_PHASE] = 0.0
        if mons[j, M_PEAK_LIFT] >= thr and n_ev < events.shape[1]:
            events[j, n_ev, EV_T_LIFTOFF] = mons[j, M_T_LIFTOFF]
            events[j, n_ev, EV_T_OPEN] = mons[j, M_T_OPEN]
            events[j, n_ev, EV_T_CLOSE] = mons[j, M_T_CLOSE]
            events[j, n_ev, EV_T_SEAT] = t_seat
            events[j, n_ev, EV_PEAK_LIFT] = mons[j, M_PEAK_LIFT]
            events[j, n_ev, EV_PEAK_VEL] = mons[j, M_PEAK_VEL]
            events[j, n_ev, EV_SEAT_VEL] = abs(v0 + f * (v1 - v0))
            events[j, n_ev, EV_TIME_AREA] = mons[j, M_TIME_AREA]
            events[j, n_ev, EV_ENERGY] = energy - mons[j, M_E_LAST_SEAT]
            events[j, n_ev, EV_CAVITATION] = mons[j, M_CAV_COUNT]
            mons[j, M_E_LAST_SEAT] = energy
            n_ev += 1
    return n_ev


@njit(**_INLINE)
def _switch_rate(K, j, i):
    """d g_i / dt of valve j's switching function i (_switches) from the derivatives in column j
    of the flat (rows x NB) array K (a stage of _rk4_col)."""
    jj = np.uint64(j)
    if i == 0 or i == 4:
        return K[np.uint64(S_X * NB) + jj]
    if i == 1:
        return -K[np.uint64(S_X * NB) + jj]
    if i == 5 or i == 8 or i == 10:
        return K[np.uint64(S_V * NB) + jj]
    if i == 9 or i == 11:
        return -K[np.uint64(S_V * NB) + jj]
    if i == 3 or i == 7:
        return K[np.uint64(S_Y * NB) + jj]
    return -K[np.uint64(S_Y * NB) + jj]  # 2, 6


@njit(**_INLINE)
def _hermite_root(g0, d0, g1, d1, h):
    """The root in (0, h) of the cubic Hermite interpolant of g over a step of length h (g0, g1
    its values at the ends, of opposite signs; d0, d1 its rates there) [s], by Newton's method
    on the cubic from the linear estimate; -1 if it does not converge inside (0, h)."""
    den = g0 - g1
    u = g0 / den if den != 0.0 else 0.5  # the step fraction, from the chord
    a0 = h * d0
    a1 = h * d1
    for _ in range(8):
        u2 = u * u
        u3 = u2 * u
        g = (2.0 * u3 - 3.0 * u2 + 1.0) * g0 + (u3 - 2.0 * u2 + u) * a0 + (3.0 * u2 - 2.0 * u3) * g1 + (u3 - u2) * a1
        dg = (6.0 * u2 - 6.0 * u) * g0 + (3.0 * u2 - 4.0 * u + 1.0) * a0 + (6.0 * u - 6.0 * u2) * g1 + (3.0 * u2 - 2.0 * u) * a1
        if dg == 0.0:
            return -1.0
        du = g / dg
        u -= du
        if not (0.0 < u < 1.0):
            return -1.0
        if abs(du) < 1e-12:
            return u * h
    return -1.0


@njit(**_INLINE)
def _step_located(S, Sf, j, t, h, P, Pf, LD, FEED, K1, K2, K3, K4, T, Q, X0, G0, G1, known):
    """One RK4 (sub)step of at most h on valve j that stops at the first contact onset inside.

    X0[:, j] <- the start. Returns the length actually stepped. If the full step changes
    the side of a switching function (g_i changes sign), the crossing is found on the length
    of a single RK4 step from the start, by Newton's method (the function's rate at the end
    of each trial, from its last stage) safeguarded by regula falsi (Illinois) on the bracket,
    and the step ends just past it: every RK4 step then sees a smooth right-hand side, as at a solenoid
    command, and RK4 keeps its fourth order (onsets otherwise inject first- or
    second-order errors wherever a step happens to land). Landing past the crossing (by
    at most tol = SWITCH_TOL h) puts the state on its new side, so the sides are read from the
    state alone. G0[:, j] holds the switching functions at the start on entry and at the
    new state on return.

    The first trial inside the step is the root of the cubic Hermite interpolant of the
    crossing function over the full step (its values at both ends, its rates from the first
    and the last stage): a crossing within the step is found in one or two trials fewer than
    by Newton's method from the step's end. Each trial aims tol / 2 past the root it
    estimates, so that a converged estimate lands on the far side at once and the search ends
    there.

    known: the full step's trial has been made by the caller (a grid step of the bank that
    changed a side: its switching functions in G1[:, j], its stages' rates in column j of K1
    and K4), S[:, j] holds the start: the trial is not made again. (In a bank with each valve
    its own supply that trial is this one to the bit; on a rail it is the coupled step's, whose
    line pressures differ from the feed's by the interpolant's error: it only brackets the
    crossing and seeds the first estimate, every trial inside is made here.)
    """
    for i in range(N_STATE):
        X0[i, j] = S[i, j]
    tol = SWITCH_TOL * h
    at = -1.0  # the step length S[:, j] holds (-1: the start)
    if not known:
        _rk4_col(Sf, j, t, h, Pf, LD, FEED, K1, K2, K3, K4, T, Q)
        _switches(S, j, P, G1)
        at = h
    first = -1
    f_first = 2.0
    for i in range(N_SWITCH):
        if (G1[i, j] > 0.0) != (G0[i, j] > 0.0):
            den = G0[i, j] - G1[i, j]  # linear estimate of the crossing's fraction of the step
            f = G0[i, j] / den if den != 0.0 else 0.5
            if f < f_first:
                f_first = f
                first = i
    if first < 0:
        if at != h:  # (known: not met, the caller saw a side change by the same comparisons)
            _rk4_col(Sf, j, t, h, Pf, LD, FEED, K1, K2, K3, K4, T, Q)
            _switches(S, j, P, G1)
        for i in range(N_SWITCH):
            G0[i, j] = G1[i, j]
        return h
    # bracket [a, b] in step length, ga on the start side, gb past it; the last trial (hc, gc)
    # and the rate of the crossing function at its end, dc (from its last stage, _switch_rate)
    a = 0.0
    b = h
    ga = G0[first, j]
    gb = G1[first, j]
    kept = 0
    hc = h
    gc = gb
    dc = _switch_rate(K4, j, first)
    hn = _hermite_root(ga, _switch_rate(K1, j, first), gb, dc, h)
    if hn < 0.0:
        hn = hc - gc / dc if dc != 0.0 else -1.0
    for it in range(60):
        if b - a <= tol:
            break
        # Newton from the last trial where it stays inside the bracket: the end state's rate
        # is d g / d(step length) to the order of the step, so it converges quadratically (a
        # spool stop in 3 to 4 trials, where regula falsi took 10). The search ends when the
        # last trial lies past the root Newton names from it, within the tolerance. Else
        # regula falsi (Illinois) on the bracket. The first estimate: the Hermite root.
        if it > 0:
            hn = hc - gc / dc if dc != 0.0 else -1.0
        if hc == b and dc != 0.0 and a < hn and b - hn < tol:
            break  # b is past the root and within the tolerance of it
        hn += 0.5 * tol  # aimed just past the root
        newton = a < hn < b
        if newton:
            hc = hn
        else:
            den = ga - gb
            hc = a + (b - a) * (ga / den if den != 0.0 else 0.5)
            if not (a < hc < b):
                hc = 0.5 * (a + b)
        for i in range(N_STATE):
            S[i, j] = X0[i, j]
        _rk4_col(Sf, j, t, hc, Pf, LD, FEED, K1, K2, K3, K4, T, Q)
        _switches(S, j, P, G1)
        at = hc
        gc = G1[first, j]
        dc = _switch_rate(K4, j, first)
        if (gc > 0.0) == (gb > 0.0):
            b = hc
            gb = gc
            if newton:
                kept = 0
            else:
                if kept == -1:
                    ga *= 0.5
                kept = -1
        else:
            a = hc
            ga = gc
            if newton:
                kept = 0
            else:
                if kept == 1:
                    gb *= 0.5
                kept = 1
    if at != b:
        for i in range(N_STATE):
            S[i, j] = X0[i, j]
        _rk4_col(Sf, j, t, b, Pf, LD, FEED, K1, K2, K3, K4, T, Q)
        _switches(S, j, P, G1)
    for i in range(N_SWITCH):
        G0[i, j] = G1[i, j]
    return b


@njit(**_INLINE)
def _step_alone(S, Sf, j, t_prev, t_next, dt, P, Pf, LD, FEED, K1, K1f, K2f, K3f, K4f, Tf, Qf, X0, G0, G1,
                ic, n_cmd, cmd_t, cmd_u, mons, events, n_ev, results, known):
    """Valve j alone from its state at t_prev (in S, G0 its switching functions) to the grid
    point t_next: split at each of its commands inside the step (applied at their times) and at
    each contact onset (_step_located, up to MAX_LOCATIONS, then stepped through), its monitor
    updated on every sub-step, its line fed by FEED (_feed). known: the grid step's trial is in
    G1[:, j], K1f and K4f (_step_located; no command inside the step). Returns its event count."""
    thr = P[P_THR, j]
    tcur = t_prev
    n_loc = 0
    while True:
        if ic[j] < n_cmd[j] and cmd_t[j, ic[j]] < t_next:
            t_to = cmd_t[j, ic[j]]
        else:
            t_to = t_next
        while tcur < t_to:
            hs_max = t_to - tcur
            y0 = S[S_Y, j]
            v0 = S[S_V, j]
            if n_loc < MAX_LOCATIONS:
                hs = _step_located(S, Sf, j, tcur, hs_max, P, Pf, LD, FEED, K1f, K2f, K3f, K4f, Tf, Qf,
                                   X0, G0, G1, known)
                known = False
            else:
                for i in range(N_STATE):
                    X0[i, j] = S[i, j]
                _rk4_col(Sf, j, tcur, hs_max, Pf, LD, FEED, K1f, K2f, K3f, K4f, Tf, Qf)
                _switches(S, j, P, G0)
                hs = hs_max
            results[j, R_RK4] += 1
            if hs < hs_max:
                t1 = tcur + hs
                n_loc += 1
            else:
                t1 = t_to
                if hs_max > 0.99 * dt:  # a whole grid step
                    _stall(S, X0, K1, j, hs_max, P, mons)
            n_ev = _monitor(mons, j, tcur, y0, v0, t1, S[S_Y, j], S[S_V, j],
                            S[S_ENERGY, j], thr, events, n_ev, min(S[S_PA, j], S[S_PB, j]),
                            P[P_PCAV, j])
            tcur = t1
        if t_to == t_next:
            break
        S[S_CMD, j] = cmd_u[j, ic[j]]
        ic[j] += 1
    return n_ev


@njit(**_JIT)
def _advance_bank(S, n, k0, n_steps, dt, P, FE, GL, TAB, CR, cmd_t, cmd_u, n_cmd, decim, samples, mons,
                  events, results):
    """The compiled entry of advance_bank (its arrays unpacked): allocates the work arrays."""
    N = NB  # S, P and FE have NB columns (equations.NB): the layout rhs_range indexes
    W = (np.zeros((N_STATE, N)), np.zeros((N_STATE, N)), np.zeros((N_STATE, N)), np.zeros((N_STATE, N)),
         np.zeros((N_STATE, N)), np.empty((N_FLOWS, N)), np.empty((N_STATE, N)), np.empty((N_STATE, N)),
         np.empty((N_SWITCH, N)), np.empty((N_SWITCH, N)), np.zeros(N, np.int64), np.empty(N), np.empty((N_GS, N)))
    _bank_steps(S, n, k0, n_steps, dt, P, FE, GL, TAB, CR, cmd_t, cmd_u, n_cmd, decim, samples, mons, events,
                results, W)


@njit(**_KERNEL)
def _bank_steps(S, n, k0, n_steps, dt, P, FE, GL, TAB, CR, cmd_t, cmd_u, n_cmd, decim, samples, mons, events,
                results, W):
    """advance_bank's steps, on the work arrays W it allocated."""
    N = NB
    K1, K2, K3, K4, T, Q, S0, X0, G0, G1, ic, FO, GS = W
    # flat views (rows x NB) for the RK4 stages and rhs_range, made once
    Sf = S.reshape(S.size)
    Pf = P.reshape(P.size)
    K1f = K1.reshape(K1.size)
    K2f = K2.reshape(K2.size)
    K3f = K3.reshape(K3.size)
    K4f = K4.reshape(K4.size)
    Tf = T.reshape(T.size)
    Qf = Q.reshape(Q.size)
    PU = P[P_PS_SET]  # every supply line fed at its own set point p_set
    FEED = (PU, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    LD = (FE, GL, TAB, CR, FO, GS)
    GS[GS_TC, 0] = np.nan  # no forces kept (stage_forces_at)
    t_start = k0 * dt
    for j in range(n):
        idle = results[j, R_STATUS] == STATUS_IDLE
        for r in range(N_RESULT):
            results[j, r] = 0
        if idle:
            results[j, R_STATUS] = STATUS_IDLE
            continue
        while ic[j] < n_cmd[j] and cmd_t[j, ic[j]] <= t_start:
            S[S_CMD, j] = cmd_u[j, ic[j]]
            ic[j] += 1
        _switches(S, j, P, G0)
    for step in range(n_steps):
        k = k0 + step + 1
        t_prev = (k - 1) * dt
        t_next = k * dt
        h = t_next - t_prev
        for i in range(N_STATE):
            for j in range(n):
                S0[i, j] = S[i, j]
        _rk4_all(Sf, n, t_prev, h, Pf, LD, PU, K1f, K2f, K3f, K4f, Tf, Qf)
        for j in range(n):
            if results[j, R_STATUS] != STATUS_OK:
                for i in range(N_STATE):
                    S[i, j] = S0[i, j]
                continue
            thr = P[P_THR, j]
            n_ev = results[j, R_EVENTS]
            alone = ic[j] < n_cmd[j] and cmd_t[j, ic[j]] < t_next
            known = False  # (the bank's step is the valve's own trial to the bit: _step_located)
            if not alone:
                _switches(S, j, P, G1)
                alone = known = _sides_changed(G0, G1, j)
            if not alone:
                results[j, R_RK4] += 1
                _stall(S, S0, K1, j, h, P, mons)
                n_ev = _monitor(mons, j, t_prev, S0[S_Y, j], S0[S_V, j], t_next, S[S_Y, j],
                                S[S_V, j], S[S_ENERGY, j], thr, events, n_ev, min(S[S_PA, j], S[S_PB, j]),
                                P[P_PCAV, j])
                for i in range(N_SWITCH):
                    G0[i, j] = G1[i, j]
            else:
                for i in range(N_STATE):
                    S[i, j] = S0[i, j]
                n_ev = _step_alone(S, Sf, j, t_prev, t_next, dt, P, Pf, LD, FEED, K1, K1f, K2f, K3f, K4f, Tf, Qf,
                                   X0, G0, G1, ic, n_cmd, cmd_t, cmd_u, mons, events, n_ev, results, known)
            results[j, R_EVENTS] = n_ev
            status = _check(S, j, P)
            if status == STATUS_OK and mons[j, M_STALLED] >= STALL_STEPS:
                status = STATUS_SPURIOUS_REST
            if status != STATUS_OK:
                for i in range(N_STATE):
                    S[i, j] = S0[i, j]
                results[j, R_STATUS] = status
                continue
            results[j, R_DONE] += 1
            ns = results[j, R_SAMPLES]
            if k % decim == 0 and ns < samples.shape[1]:
                samples[j, ns, C_T] = t_next
                samples[j, ns, C_LIFT] = S[S_Y, j]
                samples[j, ns, C_VEL] = S[S_V, j]
                samples[j, ns, C_SPOOL] = S[S_X, j]
                samples[j, ns, C_PA] = S[S_PA, j]
                samples[j, ns, C_PB] = S[S_PB, j]
                samples[j, ns, C_PS] = S[S_PS, j]
                samples[j, ns, C_ENERGY] = S[S_ENERGY, j]
                _cushion_samples(samples, j, ns, S, P)
                results[j, R_SAMPLES] = ns + 1
    for j in range(n):
        results[j, R_APPLIED] = ic[j]


# --- valves coupled through a shared supply rail ---------------------------------------
STATUS_RAIL_BOUND = 5
STATUS_TEXT[STATUS_RAIL_BOUND] = 'rail pressure left physical bounds'
# rail sample columns
(CR_T, CR_P, CR_Q_PUMP, CR_Q_RELIEF, CR_E_PUMP, CR_E_RELIEF) = range(6)
N_RAIL_COLS = 6
RAIL_COLUMNS = ('t', 'rail_pressure', 'pump_flow', 'relief_flow', 'pump_energy', 'relief_energy')


@njit(**_KERNEL)
def _rk4_rail(Sf, n, R, RP, t, h, Pf, LD, PU, A, K1, K2, K3, K4, T, Q, RK, RT):
    """One classical RK4 step of size h of the valves 0..n-1 and their rail together.

    The valves' stages are _rk4_all's; at every stage the rail's stage pressure feeds each
    valve's supply line (PU) and the lines' flows at the valves' stage states drive the rail
    (rail_rhs), so that the coupled system is one ODE stepped with one tableau. RK (4, N_RAIL)
    holds the rail's stage derivatives, RT its stage state. The stage sums run over all NB
    columns (_stage): the columns from n on must hold finite states and zero derivatives.
    """
    hh = 0.5 * h
    m = np.uint64(n)
    for jj in range(m):
        PU[jj] = R[R_P]
    FO = LD[4]  # the stage's forces (stage_forces)
    stage_forces_at(LD, t, n, False)
    rhs_range(Sf, Pf, FO, PU, K1, Q, 0, n)
    rail_rhs(R, RP, Sf, Pf, A, n, RK[0])
    _stage(T, Sf, hh, K1)
    for i in range(N_RAIL):
        RT[i] = R[i] + hh * RK[0, i]
    for jj in range(m):
        PU[jj] = RT[R_P]
    stage_forces(LD, t + hh, 0, n)  # the two middle stages share their time
    rhs_range(T, Pf, FO, PU, K2, Q, 0, n)
    rail_rhs(RT, RP, T, Pf, A, n, RK[1])
    _stage(T, Sf, hh, K2)
    for i in range(N_RAIL):
        RT[i] = R[i] + hh * RK[1, i]
    for jj in range(m):
        PU[jj] = RT[R_P]
    rhs_range(T, Pf, FO, PU, K3, Q, 0, n)
    rail_rhs(RT, RP, T, Pf, A, n, RK[2])
    _stage(T, Sf, h, K3)
    for i in range(N_RAIL):
        RT[i] = R[i] + h * RK[2, i]
    for jj in range(m):
        PU[jj] = RT[R_P]
    stage_forces_at(LD, t + h, n, True)
    rhs_range(T, Pf, FO, PU, K4, Q, 0, n)
    rail_rhs(RT, RP, T, Pf, A, n, RK[3])
    h6 = h / 6.0
    _rk4_sum(Sf, h6, K1, K2, K3, K4)
    for i in range(N_RAIL):
        R[i] += h6 * (RK[0, i] + 2.0 * RK[1, i] + 2.0 * RK[2, i] + RK[3, i])


@njit(**_INLINE)
def _hold_out(S, S0, R, R0, n, A):
    """Columns held out of the step (A[j] = 0) back to their state at its start; the rail is
    rolled forward from R0 only by the others (rail_rhs weighs lines by A)."""
    for j in range(n):
        if A[j] == 0.0:
            for i in range(N_STATE):
                S[i, j] = S0[i, j]


@njit(**_INLINE)
def _copy_rail_state(S_to, R_to, S_from, R_from, n):
    """The valve columns (all NB: loops of constant trip counts, vectorised; no reshape, whose
    call per step cost more than the copy) and the rail state, from S_from and R_from into S_to
    and R_to."""
    for i in range(np.uint64(N_STATE)):
        for j in range(np.uint64(NB)):
            S_to[i, j] = S_from[i, j]
    for i in range(N_RAIL):
        R_to[i] = R_from[i]


# flags of _grid_checks, per valve
F_SIDES = 1   # a switching function changed sides: the valve is stepped again alone, split at the onset
F_BAD = 2     # the guard's bounds (_check) failed: the scalar check names the status
F_STALL = 4   # a pressure stood still against a large h f(s) (_stall)


@njit(**_KERNEL)
def _grid_checks(Sf, S0f, Pf, K1f, G0f, G1f, A, n, h, FL):
    """The per-valve checks of one coupled grid step of length h, as one loop over the valves
    that LLVM vectorises (flat (rows x NB) views, as rhs_range): the switching functions of the
    new state into G1 (_switches), and in FL[j] the flags F_SIDES (a side changed against G0:
    _sides_changed), F_BAD (_check would not return STATUS_OK) and F_STALL (_stall's test), 0
    for a column held out (A[j] = 0). The
    same comparisons, on the same values, as the scalar functions they stand for, so that the
    step's path and result do not change."""
    for jj in range(n):
        j = np.uint64(jj)
        x = Sf[np.uint64(S_X * NB) + j]
        y = Sf[np.uint64(S_Y * NB) + j]
        v = Sf[np.uint64(S_V * NB) + j]
        xmax = Pf[np.uint64(P_XMAX * NB) + j]
        stroke = Pf[np.uint64(P_STROKE * NB) + j]
        lc = Pf[np.uint64(P_LCUSH * NB) + j]
        g0 = x - xmax
        g1 = -xmax - x
        g2 = -y
        g3 = y - stroke
        g4 = x
        g5 = v
        g6 = lc - y
        g7 = y - (stroke - lc)
        veps = Pf[np.uint64(P_VEPS * NB) + j]
        g8 = v - veps
        g9 = -veps - v
        g10 = v + Pf[np.uint64(P_VSEP_END * NB) + j] + 1e6 * max(stroke - y, 0.0)
        g11 = Pf[np.uint64(P_VSEP_SEAT * NB) + j] - v + 1e6 * max(y, 0.0)
        G1f[np.uint64(0 * NB) + j] = g0
        G1f[np.uint64(1 * NB) + j] = g1
        G1f[np.uint64(2 * NB) + j] = g2
        G1f[np.uint64(3 * NB) + j] = g3
        G1f[np.uint64(4 * NB) + j] = g4
        G1f[np.uint64(5 * NB) + j] = g5
        G1f[np.uint64(6 * NB) + j] = g6
        G1f[np.uint64(7 * NB) + j] = g7
        G1f[np.uint64(8 * NB) + j] = g8
        G1f[np.uint64(9 * NB) + j] = g9
        G1f[np.uint64(10 * NB) + j] = g10
        G1f[np.uint64(11 * NB) + j] = g11
        sides = (((g0 > 0.0) != (G0f[np.uint64(0 * NB) + j] > 0.0))
                 | ((g1 > 0.0) != (G0f[np.uint64(1 * NB) + j] > 0.0))
                 | ((g2 > 0.0) != (G0f[np.uint64(2 * NB) + j] > 0.0))
                 | ((g3 > 0.0) != (G0f[np.uint64(3 * NB) + j] > 0.0))
                 | ((g4 > 0.0) != (G0f[np.uint64(4 * NB) + j] > 0.0))
                 | ((g5 > 0.0) != (G0f[np.uint64(5 * NB) + j] > 0.0))
                 | ((g6 > 0.0) != (G0f[np.uint64(6 * NB) + j] > 0.0))
                 | ((g7 > 0.0) != (G0f[np.uint64(7 * NB) + j] > 0.0))
                 | ((g8 > 0.0) != (G0f[np.uint64(8 * NB) + j] > 0.0))
                 | ((g9 > 0.0) != (G0f[np.uint64(9 * NB) + j] > 0.0))
                 | ((g10 > 0.0) != (G0f[np.uint64(10 * NB) + j] > 0.0))
                 | ((g11 > 0.0) != (G0f[np.uint64(11 * NB) + j] > 0.0)))
        # _check: every integrated row finite (|s| < inf is false for NaN and inf), the bounds
        finite = True
        for i in range(N_INTEGRATED):
            finite &= abs(Sf[np.uint64(i * NB) + j]) < np.inf
        pset = Pf[np.uint64(P_PS_SET * NB) + j]
        pmax = 20.0 * pset
        pa = Sf[np.uint64(S_PA * NB) + j]
        pb = Sf[np.uint64(S_PB * NB) + j]
        ps = Sf[np.uint64(S_PS * NB) + j]
        bad = ((not finite) | (pa < 0.0) | (pa > pmax) | (pb < 0.0) | (pb > pmax) | (ps < 0.0) | (ps > pmax)
               | (y < -1e-3) | (y > 1.5 * stroke))
        # _stall
        lim = STALL_PRESSURE * pset
        fa = h * K1f[np.uint64(S_PA * NB) + j]
        fb = h * K1f[np.uint64(S_PB * NB) + j]
        fs = h * K1f[np.uint64(S_PS * NB) + j]
        stall = (((abs(fa) > lim) & (abs(pa - S0f[np.uint64(S_PA * NB) + j]) < STALL_RATIO * abs(fa)))
                 | ((abs(fb) > lim) & (abs(pb - S0f[np.uint64(S_PB * NB) + j]) < STALL_RATIO * abs(fb)))
                 | ((abs(fs) > lim) & (abs(ps - S0f[np.uint64(S_PS * NB) + j]) < STALL_RATIO * abs(fs))))
        on = A[j] != 0.0
        flags = (F_SIDES if sides else 0) + (F_BAD if bad else 0) + (F_STALL if stall else 0)
        FL[j] = flags if on else 0


@njit(**_JIT)
def rail_work():
    """The work arrays of _rail_steps (W: K1, K2, K3, K4, T, Q, S0, X0, G0, G1, RK, RT, R0, PU, PUL,
    FO, A, ic, FL, GS)."""
    N = NB
    return (np.zeros((N_STATE, N)), np.zeros((N_STATE, N)), np.zeros((N_STATE, N)), np.zeros((N_STATE, N)),
            np.zeros((N_STATE, N)), np.empty((N_FLOWS, N)), np.empty((N_STATE, N)), np.empty((N_STATE, N)),
            np.empty((N_SWITCH, N)), np.empty((N_SWITCH, N)), np.empty((4, N_RAIL)), np.empty(N_RAIL),
            np.empty(N_RAIL), np.empty(N), np.empty(N), np.empty(N), np.zeros(N),
            np.zeros(N, np.int64), np.zeros(N, np.int64), np.empty((N_GS, N)))


@njit(**_JIT)
def _advance_rail(S, n, R, RP, k0, n_steps, dt, P, FE, GL, TAB, CR, cmd_t, cmd_u, n_cmd, decim, samples,
                  mons, events, results, rail_samples):
    """The compiled entry of advance_rail (its arrays unpacked): allocates the work arrays."""
    return _rail_steps(S, n, R, RP, k0, n_steps, dt, P, FE, GL, TAB, CR, cmd_t, cmd_u, n_cmd, decim, samples,
                       mons, events, results, rail_samples, rail_work())


@njit(**_KERNEL)
def _rail_steps(S, n, R, RP, k0, n_steps, dt, P, FE, GL, TAB, CR, cmd_t, cmd_u, n_cmd, decim, samples,
                mons, events, results, rail_samples, W):
    """advance_rail's steps, on the work arrays W it allocated."""
    N = NB
    # PUL: the line pressure of a valve stepped alone (_step_alone, fed along the rail's step)
    K1, K2, K3, K4, T, Q, S0, X0, G0, G1, RK, RT, R0, PU, PUL, FO, A, ic, FL, GS = W
    LD = (FE, GL, TAB, CR, FO, GS)
    GS[GS_TC, 0] = np.nan  # no forces kept (stage_forces_at)
    Sf = S.reshape(S.size)
    Pf = P.reshape(P.size)
    K1f = K1.reshape(K1.size)
    K2f = K2.reshape(K2.size)
    K3f = K3.reshape(K3.size)
    K4f = K4.reshape(K4.size)
    Tf = T.reshape(T.size)
    Qf = Q.reshape(Q.size)
    p_max = 20.0 * RP[RP_PSET]
    for j in range(n):
        idle = results[j, R_STATUS] == STATUS_IDLE
        for r in range(N_RESULT):
            results[j, r] = 0
        if idle:
            results[j, R_STATUS] = STATUS_IDLE
            continue
        A[j] = 1.0
        _switches(S, j, P, G0)
    S0f = S0.reshape(S0.size)
    G0f = G0.reshape(G0.size)
    G1f = G1.reshape(G1.size)
    ns = 0
    done = 0
    for step in range(n_steps):
        k = k0 + step + 1
        t_prev = (k - 1) * dt
        t_next = k * dt
        h = t_next - t_prev
        for j in range(n):  # the commands due at the step's start, before the coupled step feeds the rail
            while A[j] != 0.0 and ic[j] < n_cmd[j] and cmd_t[j, ic[j]] <= t_prev:
                S[S_CMD, j] = cmd_u[j, ic[j]]
                ic[j] += 1
        _copy_rail_state(S0, R0, S, R, n)
        # the coupled grid step: the rail's step stands; a valve with a command inside it or
        # whose step crossed a contact onset is stepped again alone, from the step's start, its
        # line fed along the rail's pressure over the step
        _rk4_rail(Sf, n, R, RP, t_prev, h, Pf, LD, PU, A, K1f, K2f, K3f, K4f, Tf, Qf, RK, RT)
        _hold_out(S, S0, R, R0, n, A)
        p = R[R_P]
        if not (math.isfinite(p) and 0.0 < p < p_max and math.isfinite(R[R_Q_PUMP])
                and math.isfinite(R[R_E_PUMP]) and math.isfinite(R[R_E_RELIEF])):
            _copy_rail_state(S, R, S0, R0, n)  # (before any valve's monitor or commands move on)
            for j in range(n):
                if A[j] != 0.0:
                    results[j, R_STATUS] = STATUS_RAIL_BOUND
            break
        _grid_checks(Sf, S0f, Pf, K1f, G0f, G1f, A, n, h, FL)
        feed = (PUL, t_prev, h, R0[R_P], RK[0, R_P], R[R_P], RK[3, R_P])
        for j in range(n):
            if A[j] == 0.0:
                continue
            command = ic[j] < n_cmd[j] and cmd_t[j, ic[j]] < t_next
            if FL[j] & F_SIDES or command:
                for i in range(N_STATE):
                    S[i, j] = S0[i, j]
                results[j, R_EVENTS] = _step_alone(S, Sf, j, t_prev, t_next, dt, P, Pf, LD, feed, K1, K1f, K2f,
                                                   K3f, K4f, Tf, Qf, X0, G0, G1, ic, n_cmd, cmd_t, cmd_u, mons,
                                                   events, results[j, R_EVENTS], results, not command)
                FL[j] |= F_BAD  # (its checks are of the trial: _check reads the state)
            else:
                results[j, R_RK4] += 1
                mons[j, M_STALLED] = mons[j, M_STALLED] + 1.0 if FL[j] & F_STALL else 0.0
                results[j, R_EVENTS] = _monitor(mons, j, t_prev, S0[S_Y, j], S0[S_V, j], t_next,
                                                S[S_Y, j], S[S_V, j], S[S_ENERGY, j], P[P_THR, j],
                                                events, results[j, R_EVENTS], min(S[S_PA, j], S[S_PB, j]),
                                                P[P_PCAV, j])
                for i in range(N_SWITCH):
                    G0[i, j] = G1[i, j]
        done += 1
        for j in range(n):
            if A[j] == 0.0:
                continue
            status = _check(S, j, P) if FL[j] & F_BAD else STATUS_OK
            if status == STATUS_OK and mons[j, M_STALLED] >= STALL_STEPS:
                status = STATUS_SPURIOUS_REST
            if status != STATUS_OK:
                for i in range(N_STATE):
                    S[i, j] = S0[i, j]
                results[j, R_STATUS] = status
                A[j] = 0.0
                continue
            results[j, R_DONE] += 1
            nsj = results[j, R_SAMPLES]
            if k % decim == 0 and nsj < samples.shape[1]:
                samples[j, nsj, C_T] = t_next
                samples[j, nsj, C_LIFT] = S[S_Y, j]
                samples[j, nsj, C_VEL] = S[S_V, j]
                samples[j, nsj, C_SPOOL] = S[S_X, j]
                samples[j, nsj, C_PA] = S[S_PA, j]
                samples[j, nsj, C_PB] = S[S_PB, j]
                samples[j, nsj, C_PS] = S[S_PS, j]
                samples[j, nsj, C_ENERGY] = S[S_ENERGY, j]
                _cushion_samples(samples, j, nsj, S, P)
                results[j, R_SAMPLES] = nsj + 1
        if k % decim == 0 and ns < rail_samples.shape[0]:
            q_rel, _ = rail_flows(p, RP)
            rail_samples[ns, CR_T] = t_next
            rail_samples[ns, CR_P] = p
            rail_samples[ns, CR_Q_PUMP] = R[R_Q_PUMP]
            rail_samples[ns, CR_Q_RELIEF] = q_rel
            rail_samples[ns, CR_E_PUMP] = R[R_E_PUMP]
            rail_samples[ns, CR_E_RELIEF] = R[R_E_RELIEF]
            ns += 1
    for j in range(n):
        results[j, R_APPLIED] = ic[j]
    return done, ns


# --- the entry points -------------------------------------------------------------------
# Each kernel call takes its arrays in three bundles: the valves' block (Bank: what the caller
# keeps between calls), the call (Call: which valves, from where, how far, with which commands,
# and where their samples and events go) and, for advance_rail, the rail (Rail). The wrappers
# unpack them for the compiled entries (_advance_bank, _advance_rail).

class Bank(NamedTuple):
    """The arrays of a block of valves, one column per valve (structure of arrays: NB =
    equations.NB columns, the first n of them stepped), changed in place by a call."""
    S: np.ndarray        # (N_STATE, NB) states (equations.S_*)
    P: np.ndarray        # (N_PARAMS, NB) packed parameters (equations.pack)
    FE: np.ndarray       # (NB) external force on each valve [N], positive toward the seat
    GL: np.ndarray       # (N_GAS, NB) each valve's gas load (equations.G_*: head area [m^2],
    #                      port pressure [Pa], its cylinder's phase [rad]; equations.stage_forces)
    TAB: np.ndarray      # the cylinder pressure [Pa] over the 720 deg cycle (equations.pad_trace)
    CR: np.ndarray       # (N_CM) the crank's motion over the call (equations.CM_*)
    mons: np.ndarray     # (>= n, N_MONITOR) each valve's event monitor (M_*)
    results: np.ndarray  # (>= n, N_RESULT) int64, each valve's R_* of the call; a row whose
    #                      R_STATUS the caller set to STATUS_IDLE is not stepped


class Call(NamedTuple):
    """One kernel call: valves 0..n-1 of a Bank from grid point k0 over n_steps steps of dt."""
    n: int               # valves stepped [1]
    k0: int              # grid point the call starts at (t = k0 dt) [1]
    n_steps: int         # grid steps [1]
    dt: float            # step [s]
    cmd_t: np.ndarray    # (>= n, K) valve j's first n_cmd[j] command execution times [s], sorted
    cmd_u: np.ndarray    # (>= n, K) their commands (equations.U_OPEN, U_CLOSE, U_HOLD)
    n_cmd: np.ndarray    # (>= n) int64, commands of each valve
    decim: int           # samples are kept at every grid point k with k % decim == 0 [1]
    samples: np.ndarray  # (>= n, rows, N_SAMPLE_COLS) out: valve j's samples (SAMPLE_COLUMNS)
    events: np.ndarray   # (>= n, capacity, N_EVENT_FIELDS) out: valve j's events (EVENT_FIELDS)


class Rail(NamedTuple):
    """The supply rail of a RailBank's valves."""
    R: np.ndarray        # (N_RAIL) rail state (equations.R_*), changed in place
    RP: np.ndarray       # (N_RAIL_PARAMS) packed rail parameters (equations.pack_rail)
    samples: np.ndarray  # (rows, N_RAIL_COLS) out: the rail's samples (RAIL_COLUMNS)


def advance_bank(bank: Bank, call: Call) -> None:
    """Integrate valves 0..call.n-1 of bank from grid point call.k0 over call.n_steps steps of
    call.dt, each fed by its own supply regulator.

    A valve's commands at or before k0 dt are applied at the start. Its samples go to
    call.samples[j] at every grid point k in (k0, k0 + n_steps] with k % decim == 0, its events
    to call.events[j] as actuations complete; bank.results[j] <- [grid steps done, samples
    written, events written, commands applied, RK4 (sub)steps taken, status] (R_*). A valve whose
    guard trips is left at its last good state and not stepped further in this call; the others
    go on. The caller sizes samples and events (events beyond the capacity are dropped).

    Each grid step is one RK4 step of all valves at once (_rk4_all, vectorised over the
    valves). A valve with a solenoid command inside the step, or whose step crossed a
    contact onset, is then stepped again from the step's start on its own: split at
    each command and each onset (_step_located). The split points follow from the
    valve's own state and commands, so a valve gives bit-identical results alone, in
    any bank and whatever the chunking of the calls.
    """
    b, c = bank, call
    _advance_bank(b.S, c.n, c.k0, c.n_steps, c.dt, b.P, b.FE, b.GL, b.TAB, b.CR, c.cmd_t, c.cmd_u, c.n_cmd,
                  c.decim, c.samples, b.mons, c.events, b.results)


def advance_rail(bank: Bank, rail: Rail, call: Call) -> tuple[int, int]:
    """advance_bank for valves fed by one supply rail: the valves and the rail are one coupled
    ODE, stepped together. Returns (grid steps the rail made, rail samples written).

    Each grid step is one coupled RK4 step (_rk4_rail), and the rail's step stands. A valve with
    a solenoid command inside the step, or whose step crossed a contact onset, is stepped again
    alone from the step's start, split at its commands and onsets as in advance_bank
    (_step_alone), its supply line fed along the rail's pressure over the step: the cubic
    Hermite interpolant of the rail pressure at the step's ends and of its rates at the first
    and the last stage, within O(dt^4) of the coupled solution's. Its flows at the split stages
    differ from those the rail's step took by the unsplit step's error in the valve's supply
    pressure, which moves the rail by about G_s dp_s dt / C_r. Against splitting the whole
    coupled system at every onset of any valve (which cost every valve its RK4 steps again:
    some 26 000 coupled steps a simulated second for 16 valves at 3000 rpm), the 16-valve
    engine of benchmarks/bench_engine_kernel.py (3000 rpm, gas loads, 0.4 s) differs by at
    most 1.2e-9 of the rail pressure, 0.006 um of lift, 4.3e-4 % of p_s in a chamber and
    0.002 us in an event time, against RK4's own error at the default dt of 0.03 to 0.12 um
    and 0.01 to 0.03 % (docs/performance.md); the coupled reference (test_rail.py) converges
    at orders 3.6 to 3.8. The rail takes a split valve's line flow from its unsplit trial, the
    valve its own from the split steps: the oil the two count in that step differs by G_s times
    the difference of the two supply pressures over it (test_rail.py's oil balance holds to
    0.1 % of the oil moved). A
    valve's splits follow from its own state and commands and from the rail's step, so the
    results do not depend on the chunking of the calls or the order of the members. The
    rail's samples go to rail.samples at every grid point k with k % decim == 0, the valves'
    samples and events as in advance_bank.

    A valve whose guard trips is held at its last good state and, from the next step on, out of
    the rail's flow sum (its results give the status); the others go on. A rail pressure outside (0, 20 x pump set
    pressure) or non-finite stops every valve at the last good step with STATUS_RAIL_BOUND.
    Columns whose status the caller set to STATUS_IDLE are held out from the start.
    """
    b, c = bank, call
    return _advance_rail(b.S, c.n, rail.R, rail.RP, c.k0, c.n_steps, c.dt, b.P, b.FE, b.GL, b.TAB, b.CR, c.cmd_t,
                         c.cmd_u, c.n_cmd, c.decim, c.samples, b.mons, c.events, b.results, rail.samples)


# the compiled entry points, whose presence in numba's cache hvts_ros.jit checks
ENTRY_KERNELS = (_advance_bank, _advance_rail)
