"""Independent reference for one valve, and the accuracy measurements of the RK4 core.

The reference integrates the project's own right-hand side (``equations.rhs``) with a
tight adaptive scipy solver (DOP853, or Radau as a cross-check) at rtol 1e-12, one
segment per solenoid command: the solver restarts at every command time with the new
command held in ``s[S_CMD]``, so no solver step straddles a command. It starts from
``equations.rest_state`` like ``Valve``. Event times (lift-off, timing-threshold
crossings, seating) are roots of the dense output found by scipy's event location
(Brent's method to a few ulp of t), not interpolated between samples.

Because it shares the right-hand side, the reference measures the integrator's error
only (step size, non-smooth points, event interpolation, rest-state fixed points), not
the model's. scipy is imported inside the functions: the package itself does not need it.

Cost: one 14 ms run takes about 1300 DOP853 steps, 26 000 calls of the compiled rhs,
0.12-0.16 s of CPU; the Radau cross-check about 20 times more. Its own error, from
rtol 1e-11/1e-13 and Radau (test/test_accuracy.py): lift about 1e-13 m, pressures
about 3e-8 of p_s (in the fast P->B transient as the spool leaves its stop), event
times about 1e-13 s.

Functions:
  reference_run(params, commands, t_end, t_grid)   the converged solution
  rk4_run(params, commands, t_end)                 the same case through ``Valve``
  compare(params, commands, t_end)                 errors of the second against the first
  scenario_commands(scenario, dt, phase)           the paper's profile with a command phase
  phase_study(params, dt, scenario, n_phases)      compare() over command phases in one step
  rest_residual(params, state)                     the true ds/dt at a state
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import equations as eq
from .integrator import EVENT_FIELDS, SAMPLE_COLUMNS, STATUS_OK, STATUS_TEXT
from .params import ParameterError, ValveParams
from .valve import COMMAND_U, Valve

# The paper's profile (section 4): OPEN near 1 ms, CLOSE one switching time (3.5 ms)
# later. T_END leaves the valve seated and rung down (seat about 7.5 ms, the seat
# bounce and the pressure transients of the close stroke are over by 10 ms).
OPEN_AT = 1e-3            # [s]
SWITCHING_TIME = 3.5e-3   # [s]
HOLD_AFTER = 1.5e-3       # [s] HOLD this long after OPEN: the valve is mid-stroke (partial lift)
T_END = 14e-3             # [s]
SCENARIOS = ('open', 'close', 'hold')

# Magnitude of each state component: absolute tolerance = rtol * scale, so that every
# component is resolved to the same relative accuracy of its range.
STATE_SCALE = {'coil': 1.0, 'spool_position': 1e-3, 'spool_velocity': 1.0, 'lift': 1e-3,
               'velocity': 1.0, 'p_a': 1e7, 'p_b': 1e7, 'p_supply': 1e7, 'supply_energy': 1.0}

REF_RTOL = 1e-12


def _scale() -> np.ndarray:
    names = getattr(eq, 'STATE_NAMES', ())
    return np.array([STATE_SCALE.get(names[i] if i < len(names) else '', 1.0)
                     for i in range(eq.N_INTEGRATED)])


def _commands(commands) -> list[tuple[float, float]]:
    """(time, command) pairs, command as u (+1 OPEN, -1 CLOSE, 0 HOLD) or its name; sorted
    stably by time, as Valve.command queues them."""
    out = []
    for t, c in commands:
        u = COMMAND_U[c] if isinstance(c, str) else float(c)
        if not math.isfinite(t):
            raise ParameterError('execution_time', t, 'finite times [s]')
        out.append((float(t), u))
    out.sort(key=lambda tc: tc[0])
    return out


@dataclass
class RefRun:
    """The reference solution: dense output per command segment, samples and events."""
    params: ValveParams
    commands: list            # [(t, u)], sorted
    t_end: float
    method: str
    rtol: float
    segments: list            # [(t_a, t_b, u, OdeSolution)]
    samples: np.ndarray       # (n, 8) SAMPLE_COLUMNS on t_grid (t in (0, t_end])
    events: list              # dicts: t_liftoff, t_open, t_close, t_seat, peak_lift, seating_velocity
    crossings: list           # [(t, kind, direction)] every root found; kind 'seat' | 'threshold'
    final_state: np.ndarray   # (N_STATE,) at t_end
    n_rhs: int                # right-hand side evaluations
    n_steps: int              # accepted solver steps
    cpu_s: float              # process CPU time of the integration [s]

    def state_at(self, t) -> np.ndarray:
        """States (len(t), N_STATE) at times t in [0, t_end] from the dense output; a time
        on a command boundary belongs to the segment that ends there (as a grid sample)."""
        t = np.atleast_1d(np.asarray(t, float))
        out = np.empty((len(t), eq.N_STATE))
        ends = np.array([b for _, b, _, _ in self.segments])
        idx = np.minimum(np.searchsorted(ends, t, side='left'), len(self.segments) - 1)
        for j in np.unique(idx):
            a, b, u, sol = self.segments[j]
            m = idx == j
            out[m, :eq.N_INTEGRATED] = sol(t[m]).T
            out[m, eq.S_CMD] = u
        return out


def _sample_rows(t, st, params: ValveParams) -> np.ndarray:
    cols = {'t': None, 'lift': eq.S_Y, 'velocity': eq.S_V, 'spool_position': eq.S_X,
            'p_a': eq.S_PA, 'p_b': eq.S_PB, 'p_supply': eq.S_PS, 'supply_energy': eq.S_ENERGY}
    out = np.empty((len(t), len(SAMPLE_COLUMNS)))
    dca, dcb = eq.cushion_pressures_at(params, st[:, eq.S_Y], st[:, eq.S_V]) if len(t) else ([], [])
    for j, name in enumerate(SAMPLE_COLUMNS):
        if name == 'p_cushion_a':
            out[:, j] = st[:, eq.S_PA] + dca
        elif name == 'p_cushion_b':
            out[:, j] = st[:, eq.S_PB] + dcb
        else:
            out[:, j] = t if name == 't' else st[:, cols[name]]
    return out


def reference_run(params: ValveParams, commands, t_end: float = T_END, t_grid=None,
                  method: str = 'DOP853', rtol: float = REF_RTOL) -> RefRun:
    """Integrate from the rest state (CLOSE held) at t = 0 to t_end with scipy solve_ivp.

    commands: (execution_time, command) pairs as for Valve.command; one at or before
    t = 0 is in force from the start. t_grid: sample times (default: the grid k * dt
    of params.dt, k >= 1). method: 'DOP853' (explicit, order 8) or 'Radau' (implicit,
    order 5), the cross-check. atol = rtol * STATE_SCALE per component.
    """
    from scipy.integrate import solve_ivp

    cmds = _commands(commands)
    pv = eq.pack(params)
    f_ext = float(params.external_force)
    thr = float(params.timing_lift_threshold)
    s = eq.rest_state(params)
    ds = np.empty(eq.N_STATE)
    q = np.empty(8)
    ni = eq.N_INTEGRATED
    rhs = eq.rhs
    iy, iv = eq.S_Y, eq.S_V
    n_rhs = [0]

    def f(t, y):
        s[:ni] = y
        rhs(s, pv, f_ext, ds, q)
        n_rhs[0] += 1
        return ds[:ni].copy()

    def jac(t, y):  # forward differences, for Radau only
        f0 = f(t, y)
        jm = np.empty((ni, ni))
        for i in range(ni):
            h = 1e-7 * max(abs(y[i]), scale[i])
            yp = y.copy()
            yp[i] += h
            jm[:, i] = (f(t, yp) - f0) / h
        return jm

    def ev_seat(t, y):
        return y[iy]

    def ev_thr(t, y):
        return y[iy] - thr

    def ev_peak(t, y):  # velocity through zero downward: a local maximum of the lift
        return y[iv]
    ev_peak.direction = -1.0

    scale = _scale()
    atol = rtol * scale
    bounds = [0.0]
    us = []
    u0 = s[eq.S_CMD]
    for t, u in cmds:
        if t <= 0.0:
            u0 = u
        elif t < t_end:
            bounds.append(t)
            us.append(u)
    bounds.append(t_end)
    seg_u = [u0] + us
    y = s[:ni].copy()
    segments, crossings, peaks = [], [], []
    n_steps = 0
    c0 = time.process_time()
    for (a, b), u in zip(zip(bounds[:-1], bounds[1:]), seg_u):
        if b <= a:  # two commands at one time: the later one is in force
            continue
        s[eq.S_CMD] = u
        kw = dict(jac=jac) if method == 'Radau' else {}
        sol = solve_ivp(f, (a, b), y, method=method, rtol=rtol, atol=atol, dense_output=True,
                        events=(ev_seat, ev_thr, ev_peak), **kw)
        if sol.status != 0:
            raise RuntimeError(f'reference {method} failed on [{a:.9g}, {b:.9g}] s: {sol.message}')
        n_steps += len(sol.t) - 1
        segments.append((a, b, u, sol.sol))
        for kind, te, ye in zip(('seat', 'threshold'), sol.t_events[:2], sol.y_events[:2]):
            for t_, y_ in zip(te, ye):
                crossings.append((float(t_), kind, 1.0 if y_[iv] > 0 else -1.0, float(y_[iv])))
        for t_, y_ in zip(sol.t_events[2], sol.y_events[2]):
            peaks.append((float(t_), float(y_[iy])))
        y = sol.y[:, -1].copy()
    cpu = time.process_time() - c0
    crossings.sort()
    # drop a root found twice at a command boundary (end of one segment, start of the next)
    dedup = []
    for c in crossings:
        if dedup and c[1] == dedup[-1][1] and c[2] == dedup[-1][2] and c[0] - dedup[-1][0] < 1e-13:
            continue
        dedup.append(c)
    final = s.copy()
    final[:ni] = y
    final[eq.S_CMD] = seg_u[-1] if segments else u0
    if t_grid is None:
        t_grid = np.arange(1, int(math.floor(t_end / params.dt + 1e-9)) + 1) * params.dt
    t_grid = np.asarray(t_grid, float)
    run = RefRun(params, cmds, t_end, method, rtol, segments, np.empty((0, len(SAMPLE_COLUMNS))),
                 [], [c[:3] for c in dedup], final, n_rhs[0], n_steps, cpu)
    if len(t_grid):
        run.samples = _sample_rows(t_grid, run.state_at(t_grid), params)
    run.events = _actuations(dedup, peaks, thr, lifted=eq.rest_state(params)[iy] > 0.0)
    return run


def _actuations(crossings, peaks, thr, lifted=False) -> list[dict]:
    """Group crossings into actuations as the RK4 event monitor does: lift-off to seating,
    first upward and last downward threshold crossing, only actuations reaching thr."""
    out = []
    cur = None
    for t, kind, direction, v in crossings:
        if kind == 'seat' and direction > 0 and not lifted:
            lifted = True
            cur = dict(t_liftoff=t, t_open=math.nan, t_close=math.nan)
        elif kind == 'threshold' and lifted and cur is not None:
            if direction > 0 and math.isnan(cur['t_open']):
                cur['t_open'] = t
            elif direction < 0:
                cur['t_close'] = t
        elif kind == 'seat' and direction < 0 and lifted:
            lifted = False
            if cur is not None and not math.isnan(cur['t_open']):
                pk = [y for tp, y in peaks if cur['t_liftoff'] <= tp <= t]
                cur.update(t_seat=t, peak_lift=max(pk) if pk else math.nan,
                           seating_velocity=abs(v))
                out.append(cur)
            cur = None
    return out


@dataclass
class Rk4Run:
    """The case through Valve: samples on t_k = k dt, events, final state."""
    params: ValveParams
    samples: np.ndarray
    events: list
    final_state: np.ndarray
    t_final: float            # grid time of final_state: the last t_k <= t_end [s]
    rk4_steps: int
    status: int
    cpu_s: float


def rk4_run(params: ValveParams, commands, t_end: float = T_END, validate: bool = False) -> Rk4Run:
    """The RK4 core driven as the plant drives it (Valve.command, Valve.advance_to).

    validate=False lets the measurement go beyond the dt that validate() accepts; a run
    stopped by the numerical guard returns with its status (no exception).
    """
    v = Valve(params, validate=validate)
    for t, u in _commands(commands):
        v.command(t, u)
    c0 = time.process_time()
    a = v.advance_to(t_end, raise_on_error=False)
    cpu = time.process_time() - c0
    return Rk4Run(params, a.samples, a.events, v.state.copy(), v.t, a.rk4_steps, a.status, cpu)


def rest_residual(params: ValveParams, state: np.ndarray) -> np.ndarray:
    """ds/dt of the true right-hand side at a state (N_STATE): zero at a real rest state."""
    ds = np.empty(eq.N_STATE)
    eq.rhs(np.array(state, float), eq.pack(params), float(params.external_force), ds, np.empty(8))
    return ds


TIMING_FIELDS = ('t_liftoff', 't_open', 't_close', 't_seat')


def compare(params: ValveParams, commands, t_end: float = T_END, ref: RefRun | None = None,
            method: str = 'DOP853') -> dict:
    """Errors of the RK4 core (at params.dt) against the reference, same commands.

    Keys (SI): lift_err_m, spool_err_m (max |error| over the grid t_k), p_a_err, p_b_err,
    p_s_err (max |error| / supply_pressure, a fraction), t_liftoff_err_s, t_open_err_s,
    t_close_err_s, t_seat_err_s (first actuation; inf when one side lacks it), n_events
    and n_events_ref, rest_dpb_dt (|dp_B/dt| [Pa/s] of the true rhs at the RK4 final
    state), rest_dp_dt (max over p_A, p_B, p_s [Pa/s]), rest_deriv (the full ds/dt),
    rest_dpb_dt_ref (the same at the reference's final state: the slow supply-line mode
    still decays there), rest_dpb_dt_excess (|difference| of the two [Pa/s]: near zero at a
    true rest, about 4e9 Pa/s at a spurious fixed point of the step map), final_p_b_err,
    ref_seated (the reference is on its seat at t_end), status (RK4 guard).
    """
    rk = rk4_run(params, commands, t_end)
    if ref is None:
        ref = reference_run(params, commands, t_end, t_grid=rk.samples[:, 0], method=method)
    elif len(ref.samples) != len(rk.samples) or not np.array_equal(ref.samples[:, 0], rk.samples[:, 0]):
        ref = dataclasses.replace(ref, samples=_sample_rows(rk.samples[:, 0],
                                                            ref.state_at(rk.samples[:, 0]), params))
    return _errors(params, rk, ref)


def _errors(params, rk: Rk4Run, ref: RefRun) -> dict:
    ps = params.supply_pressure
    col = {name: j for j, name in enumerate(SAMPLE_COLUMNS)}
    n = len(rk.samples)
    out = {'status': rk.status, 'status_text': STATUS_TEXT.get(rk.status, str(rk.status)),
           'rk4_steps': rk.rk4_steps, 'n_events': len(rk.events), 'n_events_ref': len(ref.events)}
    ok = rk.status == STATUS_OK and n == len(ref.samples)
    r, s = ref.samples, rk.samples

    def err(name):
        return float(np.abs(s[:, col[name]] - r[:n, col[name]]).max()) if ok and n else math.inf
    out['lift_err_m'] = err('lift')
    out['spool_err_m'] = err('spool_position')
    out['p_a_err'] = err('p_a') / ps
    out['p_b_err'] = err('p_b') / ps
    out['p_s_err'] = err('p_supply') / ps
    e_rk = rk.events[0] if rk.events else None
    e_ref = ref.events[0] if ref.events else None
    for k in TIMING_FIELDS:
        if e_rk is None or e_ref is None or math.isnan(e_rk.get(k, math.nan)) \
                or math.isnan(e_ref.get(k, math.nan)):
            out[k + '_err_s'] = math.inf  # one side lacks the event: a failure, not 0
        else:
            out[k + '_err_s'] = abs(e_rk[k] - e_ref[k])
    # both at RK4's final grid time (t_end itself need not be on the grid)
    ref_final = ref.state_at([rk.t_final])[0] if rk.t_final < ref.t_end else ref.final_state
    d = rest_residual(params, rk.final_state)
    dref = rest_residual(params, ref_final)
    out['rest_deriv'] = d
    out['rest_dpb_dt'] = abs(float(d[eq.S_PB]))
    out['rest_dp_dt'] = float(np.abs(d[[eq.S_PA, eq.S_PB, eq.S_PS]]).max())
    out['rest_dpb_dt_ref'] = abs(float(dref[eq.S_PB]))
    out['rest_dpb_dt_excess'] = abs(float(d[eq.S_PB] - dref[eq.S_PB]))
    out['ref_seated'] = bool(ref_final[eq.S_Y] <= 0.0)
    out['final_p_b_err'] = abs(float(rk.final_state[eq.S_PB] - ref_final[eq.S_PB])) / ps
    return out


def scenario_commands(scenario: str, dt: float, phase: float) -> list[tuple[float, float]]:
    """The paper's profile with one command placed at a fraction `phase` in [0, 1) of a step.

    'open':  OPEN at t_0 + phase dt (t_0 the grid point nearest 1 ms), CLOSE one switching
             time (3.5 ms) later: both commands move inside their steps with the phase.
    'close': OPEN on the grid point t_0, CLOSE at the grid point nearest t_0 + 3.5 ms plus
             phase dt: only the CLOSE phase varies.
    'hold':  OPEN at t_0 + phase dt, HOLD 1.5 ms later (mid-stroke, partial lift), CLOSE
             3.5 ms after OPEN.
    """
    if scenario not in SCENARIOS:
        raise ParameterError('scenario', scenario, ', '.join(SCENARIOS))
    if not 0.0 <= phase < 1.0:
        raise ParameterError('phase', phase, '[0, 1)')
    t0 = round(OPEN_AT / dt) * dt
    if scenario == 'close':
        tc = round((t0 + SWITCHING_TIME) / dt) * dt + phase * dt
        return [(t0, eq.U_OPEN), (tc, eq.U_CLOSE)]
    to = t0 + phase * dt
    out = [(to, eq.U_OPEN)]
    if scenario == 'hold':
        out.append((to + HOLD_AFTER, eq.U_HOLD))
    out.append((to + SWITCHING_TIME, eq.U_CLOSE))
    return out


def phases(n_phases: int, seed: int | None = None) -> np.ndarray:
    """n_phases fractions of a step spread uniformly over [0, 1): one in each of n equal
    bins, at the bin centre (seed None) or at a seeded uniform position inside it."""
    if n_phases < 1:
        raise ParameterError('n_phases', n_phases, 'integers >= 1')
    j = 0.5 * np.ones(n_phases) if seed is None else np.random.default_rng(seed).random(n_phases)
    return (np.arange(n_phases) + j) / n_phases


METRICS = ('lift_err_m', 'spool_err_m', 'p_a_err', 'p_b_err', 'p_s_err', 't_liftoff_err_s',
           't_open_err_s', 't_close_err_s', 't_seat_err_s', 'rest_dpb_dt', 'rest_dp_dt',
           'rest_dpb_dt_excess', 'final_p_b_err')


@dataclass
class PhaseStudy:
    scenario: str
    dt: float
    phases: np.ndarray
    commands: list            # per phase
    errors: list              # compare() dict per phase
    worst: dict = field(default_factory=dict)    # metric -> max over phases
    median: dict = field(default_factory=dict)   # metric -> median over phases
    ref_cpu_s: float = 0.0    # CPU time of all reference runs [s]
    rk4_cpu_s: float = 0.0


def phase_study(params: ValveParams, dt: float | None = None, scenario: str = 'open',
                n_phases: int = 40, seed: int | None = None, t_end: float = T_END,
                method: str = 'DOP853') -> PhaseStudy:
    """compare() for n_phases command phases spread over one step of dt (see phases() and
    scenario_commands()); worst and median of every metric in METRICS."""
    dt = params.dt if dt is None else dt
    p = params.replace(dt=dt)
    ph = phases(n_phases, seed)
    cmds, errs = [], []
    ref_cpu = rk_cpu = 0.0
    for f in ph:
        c = scenario_commands(scenario, dt, float(f))
        rk = rk4_run(p, c, t_end)
        ref = reference_run(p, c, t_end, t_grid=rk.samples[:, 0], method=method)
        ref_cpu += ref.cpu_s
        rk_cpu += rk.cpu_s
        cmds.append(c)
        errs.append(_errors(p, rk, ref))
    st = PhaseStudy(scenario, dt, ph, cmds, errs, ref_cpu_s=ref_cpu, rk4_cpu_s=rk_cpu)
    for m in METRICS:
        vals = np.array([e[m] for e in errs], float)
        st.worst[m] = float(vals.max())
        st.median[m] = float(np.median(vals))
    return st


def rail_reference_run(rail, params_list, commands_list, t_grid, rtol: float = 1e-10):
    """The converged solution of valves fed by one supply rail (valve.RailBank's coupled ODE):
    scipy DOP853 on the valves' and the rail's states together, one segment per solenoid
    command of any valve, from RailBank's initial state. commands_list[i]: (execution_time,
    command) pairs of valve i. Returns (valve states (n, len(t_grid), N_STATE), rail states
    (len(t_grid), N_RAIL)) at t_grid."""
    from scipy.integrate import solve_ivp

    from .valve import COMMAND_U, RailBank

    start = RailBank(rail, params_list[0].dt)
    for prm in params_list:
        start.member(prm)
    n = len(params_list)
    NB, ni, nr = eq.NB, eq.N_INTEGRATED, eq.N_RAIL
    S = np.zeros(eq.N_STATE * NB)
    P = np.zeros(eq.N_PARAMS * NB)
    D = np.empty(eq.N_STATE * NB)
    Q = np.empty(eq.N_FLOWS * NB)
    FE = np.zeros(NB)
    PU = np.zeros(NB)
    A = np.ones(NB)
    DR = np.empty(nr)
    for i, prm in enumerate(params_list):
        P[np.arange(eq.N_PARAMS) * NB + i] = eq.pack(prm)
        FE[i] = prm.external_force
    RP = start.RP
    rows = np.arange(ni)[:, None] * NB + np.arange(n)[None, :]  # (ni, n) flat indices
    cmd_rows = eq.S_CMD * NB + np.arange(n)

    def f(t, y):
        S[rows] = y[:ni * n].reshape(ni, n)
        R = y[ni * n:]
        PU[:n] = R[eq.R_P]
        eq.rhs_range(S, P, FE, PU, D, Q, 0, n)
        eq.rail_rhs(R, RP, S, P, A, n, DR)
        return np.concatenate([D[rows].ravel(), DR])

    events = sorted((float(t), i, COMMAND_U[c] if isinstance(c, str) else float(c))
                    for i, cmds in enumerate(commands_list) for t, c in cmds)
    u = start.S[eq.S_CMD, :n].copy()
    y = np.concatenate([start.S[:ni, :n].ravel(), start.R.copy()])
    scale = np.concatenate([np.repeat(_scale()[:ni], n), [1e7, 1e-3, 1e3, 1e3]])
    t_grid = np.asarray(t_grid, float)
    out = np.empty((len(t_grid), len(y)))
    cmd_out = np.empty((len(t_grid), n))
    bounds = sorted({0.0, float(t_grid[-1])} | {t for t, _, _ in events if 0.0 < t < t_grid[-1]})
    for a, b in zip(bounds[:-1], bounds[1:]):
        for t, i, ui in events:
            if t <= a:
                u[i] = ui
        S[cmd_rows] = u
        sol = solve_ivp(f, (a, b), y, method='DOP853', rtol=rtol, atol=rtol * scale, dense_output=True)
        if sol.status != 0:
            raise RuntimeError(f'rail reference failed on [{a:.9g}, {b:.9g}] s: {sol.message}')
        sel = (t_grid > a) & (t_grid <= b) if a > 0.0 else (t_grid >= a) & (t_grid <= b)
        if sel.any():
            out[sel] = sol.sol(t_grid[sel]).T
            cmd_out[sel] = u
        y = sol.y[:, -1]
    states = np.empty((n, len(t_grid), eq.N_STATE))
    states[:, :, :ni] = out[:, :ni * n].reshape(len(t_grid), ni, n).transpose(2, 0, 1)
    states[:, :, eq.S_CMD] = cmd_out.T
    return states, out[:, ni * n:]
