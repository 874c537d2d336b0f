"""RK4 accuracy at every command phase, against the independent scipy reference.

The reference (hvts_ros.model.reference) integrates the same right-hand side with DOP853
at rtol 1e-12, one segment per command; its own convergence is checked here first.
Specification (issue 12), at the default dt over random command phases inside a step:
lift <= 1 um, p_A and p_B <= 0.1 % of p_s, threshold-crossing and seating times <= 0.5 us,
fourth-order convergence (error ratio >= 10 per halving of dt), a true rest at the end.
"""
import math

import numpy as np
import pytest

from hvts_ros.model import equations as eq
from hvts_ros.model import reference as ref
from hvts_ros.model.params import ValveParams

SEED = 12
N_PHASES = 10
LIFT_TOL = 1e-6          # [m]
PRESSURE_TOL = 1e-3      # fraction of supply_pressure
TIMING_TOL = 0.5e-6      # [s]
# The true rest has a slow supply-line mode still decaying at t_end (|dp_B/dt| about
# 4.5e6 Pa/s); RK4's final state must have the same true derivative. A spurious fixed
# point of the step map (dt past the stability limit) shows about 4.4e9 Pa/s.
REST_EXCESS_TOL = 1e5    # [Pa/s]


@pytest.fixture(scope='module')
def studies():
    p = ValveParams()
    return {sc: ref.phase_study(p, p.dt, sc, n_phases=N_PHASES, seed=SEED) for sc in ref.SCENARIOS}


def _table(st, keys):
    rows = [f'dt = {st.dt * 1e6:g} us, scenario {st.scenario}']
    for f, e in zip(st.phases, st.errors):
        rows.append(f'  phase {f:.3f}: ' + ', '.join(f'{k} {e[k]:.3g}' for k in keys))
    return '\n'.join(rows)


# --- the reference itself -------------------------------------------------------------

@pytest.fixture(scope='module')
def ref_case():
    p = ValveParams()
    cmds = ref.scenario_commands('open', 4e-6, 0.37)
    grid = np.arange(1, int(ref.T_END / 4e-6) + 1) * 4e-6
    return p, cmds, grid, ref.reference_run(p, cmds, ref.T_END, grid)


def _ref_diff(p, a, b):
    d = np.abs(a.samples - b.samples).max(axis=0)
    ev = max(abs(a.events[0][k] - b.events[0][k]) for k in ref.TIMING_FIELDS)
    return d[1], max(d[4], d[5], d[6]) / p.supply_pressure, ev


def test_reference_dop853_agrees_with_radau(ref_case):
    """Two unrelated methods (explicit order 8, implicit order 5) at rtol 1e-12."""
    p, cmds, grid, r = ref_case
    radau = ref.reference_run(p, cmds, ref.T_END, grid, method='Radau')
    lift, pres, ev = _ref_diff(p, r, radau)
    assert len(r.events) == len(radau.events) == 1
    assert lift < 1e-10 and pres < 1e-6 and ev < 1e-11, (lift, pres, ev)


def test_reference_is_converged_in_its_tolerance(ref_case):
    """rtol 1e-11 and 1e-13 bracket the 1e-12 reference: its error is far below what the
    RK4 measurements resolve (1e-9 m, 1e-6 of p_s, 1e-9 s)."""
    p, cmds, grid, r = ref_case
    for rtol, tol_lift, tol_p, tol_t in ((1e-11, 1e-10, 1e-6, 1e-10), (1e-13, 1e-11, 3e-7, 1e-11)):
        other = ref.reference_run(p, cmds, ref.T_END, grid, rtol=rtol)
        lift, pres, ev = _ref_diff(p, r, other)
        assert lift < tol_lift and pres < tol_p and ev < tol_t, (rtol, lift, pres, ev)


def test_reference_events_are_roots_of_its_solution(ref_case):
    p, cmds, grid, r = ref_case
    e = r.events[0]
    thr = p.timing_lift_threshold
    assert e['t_liftoff'] < e['t_open'] < cmds[1][0] < e['t_close'] < e['t_seat']
    for k, level in (('t_liftoff', 0.0), ('t_open', thr), ('t_close', thr), ('t_seat', 0.0)):
        t = e[k]
        y = r.state_at([t - 1e-9, t, t + 1e-9])[:, eq.S_Y] - level
        # a root at t to 1e-12 s: |y(t)| below the lift change over 1e-12 s, sign change across
        assert abs(y[1]) < 1e-12 * abs(y[2] - y[0]) / 2e-9 + 1e-15, (k, y)
        assert y[0] * y[2] < 0, (k, y)
    assert abs(e['peak_lift'] - r.samples[:, 1].max()) < 1e-9


def test_rk4_at_a_tiny_step_meets_the_reference(ref_case):
    """The instrument drives RK4 as the plant does (rest state, exact command times):
    at dt = 0.5 us both agree far inside the specification."""
    p, cmds, _, r = ref_case
    e = ref.compare(p.replace(dt=0.5e-6), cmds, ref.T_END, ref=r)
    assert e['status'] == 0 and e['n_events'] == e['n_events_ref'] == 1
    assert e['lift_err_m'] < 0.1e-6, e['lift_err_m']
    assert max(e['p_a_err'], e['p_b_err'], e['p_s_err']) < 1e-4
    assert max(e[k + '_err_s'] for k in ref.TIMING_FIELDS) < 20e-9


# --- the RK4 core at the default dt, over command phases -------------------------------

@pytest.mark.parametrize('scenario', ref.SCENARIOS)
def test_lift_within_1um_at_every_phase(studies, scenario):
    st = studies[scenario]
    assert st.worst['lift_err_m'] <= LIFT_TOL, _table(st, ['lift_err_m'])


@pytest.mark.parametrize('scenario', ref.SCENARIOS)
def test_chamber_pressures_within_0p1_percent_at_every_phase(studies, scenario):
    st = studies[scenario]
    assert max(st.worst['p_a_err'], st.worst['p_b_err']) <= PRESSURE_TOL, \
        _table(st, ['p_a_err', 'p_b_err'])


@pytest.mark.parametrize('scenario', ref.SCENARIOS)
def test_threshold_and_seating_times_within_0p5us_at_every_phase(studies, scenario):
    st = studies[scenario]
    keys = ['t_open_err_s', 't_close_err_s', 't_seat_err_s']
    for e in st.errors:
        assert e['n_events'] == e['n_events_ref'] == 1, _table(st, ['n_events', 'n_events_ref'])
    assert max(st.worst[k] for k in keys) <= TIMING_TOL, _table(st, keys)


@pytest.mark.parametrize('scenario', ref.SCENARIOS)
def test_ends_at_a_true_rest(studies, scenario):
    st = studies[scenario]
    for e in st.errors:
        assert e['status'] == 0 and e['ref_seated'], e['status_text']
    assert st.worst['rest_dpb_dt_excess'] <= REST_EXCESS_TOL, \
        _table(st, ['rest_dpb_dt', 'rest_dpb_dt_ref', 'rest_dpb_dt_excess'])


def test_fourth_order_convergence():
    """Error ratio per halving of dt >= 10 (fourth order: 16) from 4 to 1 us: worst over
    three phases of the OPEN and HOLD profiles, the same commands at every dt (one
    reference per case). At 1 us the worst errors stay well above the floors (reference:
    lift 1e-13 m, pressures 1e-7 of p_s, from its rtol; RK4 rounding and event location:
    lift 1e-11 m, p_A 1e-8 of p_s), so the ratio is the step's own."""
    p = ValveParams()
    dts = (4e-6, 2e-6, 1e-6)
    keys = ('lift_err_m', 'spool_err_m', 'p_a_err')
    rows = []  # (scenario, phase, {metric: errors per dt})
    for scenario in ('open', 'hold'):
        for f in ref.phases(3, SEED):
            cmds = ref.scenario_commands(scenario, dts[0], float(f))
            r = ref.reference_run(p, cmds, ref.T_END, t_grid=[ref.T_END])
            errs = {k: [] for k in keys}
            for dt in dts:
                e = ref.compare(p.replace(dt=dt), cmds, ref.T_END, ref=r)
                assert e['status'] == 0, e['status_text']
                for k in keys:
                    errs[k].append(e[k])
            rows.append((scenario, f, errs))
    for k in keys:
        w = np.max([row[2][k] for row in rows], axis=0)
        ratio = math.sqrt(w[0] / w[-1])  # geometric mean per halving
        detail = '\n'.join(f'  {sc} phase {f:.3f}: ' + ' '.join(f'{x:.3g}' for x in errs[k])
                           for sc, f, errs in rows)
        assert ratio >= 10.0, (f'{k}: worst errors {w} at dt {dts}: {ratio:.2f} per halving\n'
                               + detail)
