"""Review of the physics kernel (issue 12): bit-identity of Valve, ValveBank and SharedBank
under hostile use, accuracy away from the default operating point, the numerical guard
against validate()'s dt limit, contact location in pathological cases, the ln()/exp_neg()
domain and the validation of the new parameters.

References are independent of the code under test: scipy DOP853 (model.reference) for
accuracy, math.log/math.exp for the transcendentals, a lone Valve for every bank.
"""
import math

import numpy as np
import pytest

from hvts_ros.model import equations as eq
from hvts_ros.model import reference as ref
from hvts_ros.model.integrator import STATUS_OK
from hvts_ros.model.params import ParameterError, ValveParams, stable_dt_limit
from hvts_ros.model.valve import IntegrationError, SharedBank, Valve, ValveBank

BASE = ValveParams()
DT = BASE.dt
LIFT_TOL = 1e-6       # [m]
PRESSURE_TOL = 1e-3   # fraction of supply_pressure
TIMING_TOL = 0.5e-6   # [s]


def _lone(p, cmds, n, state=None, decimation=1):
    v = Valve(p, validate=False, state=state, decimation=decimation)
    for t, u in cmds:
        v.command(t, u)
    return v, v.advance_steps(n, raise_on_error=False)


def _chunked(p, cmds, n, seed, state=None):
    rng = np.random.default_rng(seed)
    v = Valve(p, validate=False, state=state)
    for t, u in cmds:
        v.command(t, u)
    rows, evs, left, status = [], [], n, STATUS_OK
    while left and status == STATUS_OK:
        k = min(left, int(rng.integers(1, 60)))
        a = v.advance_steps(k, raise_on_error=False)
        rows.append(a.samples)
        evs += a.events
        status = a.status
        left -= k
    return np.vstack(rows), evs, status


def _repeated_actuations(v, t_end, rng, dt):
    t = 1e-3
    while t < t_end - 0.02:
        v.command(t, 'open')
        if rng.random() < 0.5:
            v.command(t + rng.uniform(0.3e-3, 2e-3) + 0.37 * dt, 'hold')  # partial lift
        v.command(t + rng.uniform(0.5e-3, 4e-3) + 0.61 * dt, 'close')
        t += rng.uniform(6e-3, 12e-3)


# --- 1. bit-identity -------------------------------------------------------------------

def test_bank_of_32_mixed_valves_matches_lone_valves_under_random_chunking():
    rng = np.random.default_rng(3)
    ps = [BASE.replace(supply_pressure=float(rng.uniform(10e6, 30e6)),
                       piston_diameter=float(rng.uniform(8e-3, 12e-3)),
                       external_force=float(rng.uniform(0.0, 250.0))) for _ in range(32)]
    cmds = []
    for _ in range(32):
        t, c = float(rng.uniform(0.0, 2e-3)), []
        for _ in range(2):
            c.append((t, 'open'))
            if rng.random() < 0.5:
                c.append((t + float(rng.uniform(0.5e-3, 2e-3)), 'hold'))
            c.append((t + float(rng.uniform(1e-3, 4e-3)), 'close'))
            t += float(rng.uniform(8e-3, 10e-3))
        cmds.append(c)
    bank = ValveBank(ps)
    for i, c in enumerate(cmds):
        for t, u in c:
            bank.command(i, t, u)
    n, left, chunks, evs = 2200, 2200, [], [[] for _ in ps]
    while left:
        k = min(left, int(rng.integers(1, 300)))
        s, e = bank.advance_steps(k)
        chunks.append(s)
        for i in range(32):
            evs[i] += e[i]
        left -= k
    samples = np.concatenate(chunks, axis=1)
    for i, p in enumerate(ps):
        _, a = _lone(p, cmds[i], n)
        np.testing.assert_array_equal(a.samples, samples[i])
        assert a.events == evs[i] and len(a.events) >= 1


def test_bank_of_33_is_refused_with_the_limit():
    with pytest.raises(ValueError, match=r"'params_list'.*33.*at most 32"):
        ValveBank([BASE] * 33)


def test_shared_bank_random_operations_between_ticks_match_lone_valves():
    """Commands (some on grid points), reset, jump_to, set_params and a NaN put in p_A
    (the guard trips on that member only) between ticks, callbacks in random order."""
    rng = np.random.default_rng(21)
    nv = 6
    ps = [BASE.replace(supply_pressure=float(rng.uniform(10e6, 20e6))) for _ in range(nv)]
    bank = SharedBank(DT)
    dec = [int(rng.integers(1, 4)) for _ in range(nv)]
    mem = [bank.member(p, decimation=d) for p, d in zip(ps, dec)]
    lone = [Valve(p, decimation=d) for p, d in zip(ps, dec)]
    got = [([], []) for _ in range(nv)]
    t, trips = 0.0, 0
    for _ in range(40):
        t += float(rng.choice([1e-4, 5e-4, 1e-3, 2.3e-3, 3.7e-6]))
        for i in range(nv):
            r, pair, tt = rng.random(), (mem[i], lone[i]), max(mem[i].t, lone[i].t)
            if r < 0.35:
                tc = tt + float(rng.uniform(0.0, 3e-3))
                tc = round(tc / DT) * DT if rng.random() < 0.2 else tc
                u = float(rng.choice([1.0, -1.0, 0.0]))
                for v in pair:
                    v.command(tc, u)
            elif r < 0.42:
                for v in pair:
                    v.reset()
            elif r < 0.47:
                tj = tt + float(rng.uniform(0.0, 2e-3))
                for v in pair:
                    v.jump_to(tj)
            elif r < 0.55:
                p2 = BASE.replace(supply_pressure=float(rng.uniform(10e6, 20e6)),
                                  external_force=float(rng.uniform(0.0, 200.0)))
                for v in pair:
                    v.set_params(p2)
            elif r < 0.58:
                for v in pair:
                    v.state[eq.S_PA] = np.nan
        for i in rng.permutation(nv):
            for v, out in zip((mem[i], lone[i]), got[i]):
                a = v.advance_to(t, raise_on_error=False)
                out.append((a.samples, a.events, a.status))
                trips += a.status != STATUS_OK
    assert trips > 0  # the guard tripped on some member while the others went on
    for i in range(nv):
        (mb, lo) = got[i]
        np.testing.assert_array_equal(np.vstack([s for s, _, _ in mb]),
                                      np.vstack([s for s, _, _ in lo]))
        assert [e for _, ev, _ in mb for e in ev] == [e for _, ev, _ in lo for e in ev]
        assert [s for _, _, s in mb] == [s for _, _, s in lo]


def test_shared_bank_member_reset_after_a_peer_stepped_it_matches_a_lone_valve():
    """A plant resets (safe state, clock restart) in its own callback, after a peer's
    advance already stepped it: a lone Valve integrates the tick from rest, so must the
    member (or the loss must be loud); its samples of the tick must not vanish."""
    bank = SharedBank(DT)
    a, b = bank.member(BASE), bank.member(BASE)
    lone = Valve(BASE)
    for v in (b, lone):
        v.command(1e-3, 'open')
    t = 2e-3
    a.advance_to(t)        # steps b too
    for v in (b, lone):
        v.reset()
        v.command(t - 1e-3 + 0.3e-3, 'open')  # a command in the tick, after the reset
    got = b.advance_to(t)
    want = lone.advance_to(t)
    assert len(got.samples) == len(want.samples)
    np.testing.assert_array_equal(got.samples, want.samples)


def test_valve_bank_guard_trip_leaves_healthy_valves_at_the_bank_time():
    """After IntegrationError from one valve, the others' states must match the bank's
    time (bank.k): otherwise the next call integrates them from a wrong grid time and
    re-applies their commands already applied."""
    ps = [BASE, BASE.replace(supply_pressure=12e6)]
    bank = ValveBank(ps)
    for i in range(2):
        bank.command(i, 0.5e-3, 'open')
        bank.command(i, 3e-3, 'close')
    bank.advance_steps(100)
    bank.S[eq.S_PA, 1] = np.nan
    with pytest.raises(IntegrationError):
        bank.advance_steps(100)
    v, _ = _lone(ps[0], [(0.5e-3, 'open'), (3e-3, 'close')], bank.k)
    np.testing.assert_array_equal(bank.S[:, 0], v.state)


# --- 2. accuracy away from the default operating point ----------------------------------

@pytest.mark.parametrize('case,scenario', [
    (dict(supply_pressure=30e6), 'hold'),
    (dict(supply_pressure=10e6), 'open'),
    (dict(piston_diameter=8e-3), 'close'),
    (dict(piston_diameter=12e-3), 'open'),
    (dict(external_force=250.0), 'hold'),
    (dict(cushion_length=0.0), 'open'),
    (dict(flow_force_jet_angle=math.pi / 2), 'close'),
    (dict(line_length=0.0), 'hold'),
])
def test_default_dt_accuracy_holds_at_other_operating_points(case, scenario):
    p = BASE.replace(**case).validate()
    st = ref.phase_study(p, p.dt, scenario, n_phases=2, seed=31)
    w = st.worst
    assert max(e['status'] for e in st.errors) == STATUS_OK
    assert w['lift_err_m'] <= LIFT_TOL, w
    assert max(w['p_a_err'], w['p_b_err']) <= PRESSURE_TOL, w
    assert max(w[k + '_err_s'] for k in ref.TIMING_FIELDS) <= TIMING_TOL, w


# --- 3. the numerical guard against validate()'s dt limit -------------------------------

def _largest_accepted_dt(base):
    """The largest dt (0.25 us steps down from the stability limit) that validate() accepts."""
    dt = math.floor(stable_dt_limit(base) * 4e6) / 4e6
    while dt > 1e-6:
        try:
            return base.replace(dt=dt).validate()
        except ParameterError:
            dt -= 0.25e-6
    raise AssertionError(f'validate() accepts no dt above 1 us for {base}')


@pytest.mark.parametrize('case', [dict(supply_pressure=30e6), dict(piston_diameter=8e-3),
                                  dict(cushion_length=0.0), dict(supply_pressure=3e6)])
def test_no_false_guard_trip_at_the_largest_accepted_dt(case):
    base = BASE.replace(**case)
    p = _largest_accepted_dt(base)
    dt = p.dt
    v = Valve(p)
    _repeated_actuations(v, 0.3, np.random.default_rng(1), dt)
    a = v.advance_to(0.3, raise_on_error=False)
    assert a.status == STATUS_OK and len(a.events) >= 10


@pytest.mark.parametrize('case', [dict(supply_conductance=1e-6), dict(spool_damping=1e4)])
def test_validate_accepts_no_dt_at_which_the_guard_trips(case):
    """In-range parameters whose fastest mode validate()'s estimate leaves out: the
    pump's G_s / C_s and the spool's c / m_s (5e5 1/s here, h lambda = 5 at 10 us)."""
    p = BASE.replace(**case)
    try:
        p.validate()
    except ParameterError as e:
        assert e.name == 'dt'
        return
    v = Valve(p)
    v.command(1e-3, 'open')
    v.command(4.5e-3, 'close')
    a = v.advance_to(0.012, raise_on_error=False)
    assert a.status == STATUS_OK, (case, a.status)


def test_validate_accepts_no_dt_at_which_pressures_are_off_by_more_than_0p1_percent():
    """Issue 12: the limit validate() applies is measured by the pressure error. At
    10 MPa supply its largest accepted dt gives 0.18 % of p_s on p_B."""
    base = BASE.replace(supply_pressure=10e6)
    accepted = []
    for dt in (10e-6, 12e-6, 13e-6, 14e-6, math.floor(stable_dt_limit(base) * 1e8) / 1e8):
        try:
            p = base.replace(dt=dt).validate()
        except ParameterError as exc:
            assert "'dt'" in str(exc) and 'accuracy' in str(exc), str(exc)
            continue
        accepted.append(dt)
        st = ref.phase_study(p, dt, 'open', n_phases=2, seed=3)
        assert max(st.worst['p_a_err'], st.worst['p_b_err']) <= PRESSURE_TOL, (dt, st.worst)
    assert 10e-6 in accepted and max(accepted) < stable_dt_limit(base)


# --- 4. contact location in pathological cases ------------------------------------------

def _rest_at(y):
    s = eq.rest_state(BASE, eq.U_HOLD)
    s[eq.S_Y], s[eq.S_V], s[eq.S_X], s[eq.S_VX], s[eq.S_COIL] = y, 0.0, 0.0, 0.0, 0.0
    s[eq.S_PA] = 5e6
    s[eq.S_PB] = (BASE.area_a * 5e6 - BASE.area_rod * BASE.ambient_pressure
                  - BASE.safety_spring_preload - BASE.safety_spring_stiffness * y) / BASE.area_b
    return s


_STD = [(1e-3, 1.0), (4.5e-3, -1.0)]
_K0 = 100
_PATHOLOGICAL = {
    'elastic spool stop (chatter)': (BASE.replace(spool_stop_damping=0.0, spool_damping=0.0), _STD, None),
    'elastic seat, no cushion': (BASE.replace(seat_damping=0.0, cushion_length=0.0), _STD, None),
    'elastic end stop, no cushion': (BASE.replace(end_stop_damping=0.0, cushion_length=0.0), _STD, None),
    'at rest on the seat cushion boundary': (BASE, [], _rest_at(BASE.cushion_length)),
    'at rest on the end cushion boundary': (BASE, [], _rest_at(BASE.valve_stroke - BASE.cushion_length)),
    'at rest exactly on the seat, y = 0': (BASE, [], _rest_at(0.0)),
    'command on a grid point': (BASE, [(_K0 * DT, 1.0), ((_K0 + 350) * DT, -1.0)], None),
    'command one ulp before a grid point': (BASE, [(np.nextafter(_K0 * DT, 0.0), 1.0), (4.5e-3, -1.0)], None),
    'command one ulp after a grid point': (BASE, [(np.nextafter(_K0 * DT, 1.0), 1.0), (4.5e-3, -1.0)], None),
    'two commands in one step': (BASE, [(1e-3 + 0.2 * DT, 1.0), (1e-3 + 0.7 * DT, -1.0),
                                        (2e-3, 1.0), (5e-3, -1.0)], None),
    'two commands at one time': (BASE, [(1e-3 + 0.3 * DT, 1.0), (1e-3 + 0.3 * DT, -1.0),
                                        (2e-3 + 0.5 * DT, -1.0), (2e-3 + 0.5 * DT, 1.0), (5e-3, -1.0)], None),
    'twenty commands in one step': (BASE, [(1e-3 + i * DT / 20, 1.0 if i % 2 == 0 else -1.0)
                                           for i in range(20)] + [(5e-3, -1.0)], None),
}


@pytest.mark.parametrize('name', list(_PATHOLOGICAL))
def test_pathological_contacts_are_finite_deterministic_and_chunking_free(name):
    p, cmds, state = _PATHOLOGICAL[name]
    n = 1400
    _, a = _lone(p, cmds, n, state)
    _, b = _lone(p, cmds, n, state)
    assert a.status == STATUS_OK and len(a.samples) == n
    assert np.all(np.isfinite(a.samples))
    assert a.rk4_steps < 3 * n  # no runaway of located sub-steps
    np.testing.assert_array_equal(a.samples, b.samples)
    s, e, st = _chunked(p, cmds, n, 5, state)
    assert st == STATUS_OK
    np.testing.assert_array_equal(s, a.samples)
    assert e == a.events


@pytest.mark.parametrize('key', ref.TIMING_FIELDS)
def test_command_at_a_located_crossing(key):
    _, a = _lone(BASE, _STD, 1400)
    t_c = a.events[0][key]
    for u in (eq.U_HOLD, eq.U_CLOSE):
        cmds = _STD + [(t_c, u)]
        _, x = _lone(BASE, cmds, 1400)
        s, e, st = _chunked(BASE, cmds, 1400, 9)
        assert x.status == STATUS_OK and st == STATUS_OK
        np.testing.assert_array_equal(s, x.samples)
        assert e == x.events


# --- 5. ln() and exp_neg() over the reachable domain -------------------------------------

def test_ln_over_the_bulk_modulus_arguments_valid_parameters_reach():
    """z = 1 + 99 p / p_odn up to the guard's 20 p_s: with p_odn = 0.1 MPa and p_s = 50 MPa
    z reaches 1e6, beyond the 1e4 the docstring covers."""
    from hvts_ros.model.equations import exp_neg, ln
    spec = ValveParams.spec()
    z_max = 1.0 + 99.0 * 20.0 * spec['supply_pressure']['hi'] / spec['bulk_modulus_reference_pressure']['lo']
    z = np.geomspace(1.0 + 1e-6, z_max, 3001)
    assert max(abs(ln(v) - math.log(v)) / math.log(v) for v in z) < 1e-9
    u = np.concatenate([np.linspace(0.0, 40.0, 401), [41.0, 1e3, 1e300, math.inf]])
    for v in u:
        e = exp_neg(v)
        assert 0.0 <= e <= 1.0 and abs(e - math.exp(-min(v, 40.0))) <= 1e-9 * math.exp(-min(v, 40.0))


# --- 6. parameter validation of the new parameters ---------------------------------------

NEW_PARAMETERS = ('ambient_pressure', 'flow_force_jet_angle', 'line_length', 'line_bore',
                  'spool_stop_stiffness', 'spool_stop_damping', 'seat_damping', 'end_stop_damping')


@pytest.mark.parametrize('name', NEW_PARAMETERS)
def test_new_parameters_refuse_nonfinite_and_out_of_range_values(name):
    m = ValveParams.spec()[name]
    assert m['unit'] and m['source'] and m['description']
    for value in (math.nan, math.inf, -math.inf, m['lo'] - 1e-3 * max(abs(m['lo']), 1.0),
                  m['hi'] * 1.01):
        with pytest.raises(ParameterError) as ei:
            BASE.replace(**{name: value}).validate()
        msg = str(ei.value)
        assert ei.value.name == name and repr(name) in msg and 'allowed' in msg
        assert str(m['unit']) in msg


def test_damping_units_are_those_of_hunt_crossley_lambda():
    for name in ('spool_stop_damping', 'seat_damping', 'end_stop_damping'):
        assert ValveParams.spec()[name]['unit'] == 'N*s/m^2'


@pytest.mark.parametrize('change', [dict(line_length=0.16), dict(line_bore=6e-3),
                                    dict(dead_volume_b=1e-6)])
def test_line_larger_than_a_dead_volume_is_refused(change):
    with pytest.raises(ParameterError, match=r"dead_volume_[ab].*line volume"):
        BASE.replace(**change).validate()
