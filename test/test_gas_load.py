"""Cylinder gas loads on the valve heads (model.cylinder, equations.stage_forces): the trace
against closed forms, the load resolved inside the step, and its effect on the exhaust valve."""
import math

import numpy as np
import pytest

from hvts_ros.model.cylinder import CylinderParams, pressure_trace
from hvts_ros.model.equations import cylinder_pressure
from hvts_ros.model.integrator import C_LIFT
from hvts_ros.model.params import ParameterError, ValveParams
from hvts_ros.model.valve import SharedBank, Valve
from hvts_ros.plant import PlantCore

pytestmark = pytest.mark.unit
C = CylinderParams()


def test_motored_trace_is_the_polytropic_compression():
    """Without combustion the pressure at TDC is p_int (V_BDC / V_TDC)^n = p_int r^n."""
    p = pressure_trace(C.replace(combustion='motored'))
    k_tdc = len(p) // 2  # 360 deg
    expected = C.intake_pressure * C.compression_ratio ** C.polytropic_index
    assert abs(p[k_tdc] - expected) < 1e-6 * expected
    # symmetric about TDC: expansion retraces the compression until the exhaust opens
    k = len(p) // 8  # 90 deg either side
    assert abs(p[k_tdc - k] - p[k_tdc + k]) < 1e-6 * p[k_tdc]


def test_fired_trace_peaks_after_tdc_and_blows_down_to_the_exhaust_pressure():
    p = pressure_trace(C)
    theta = np.arange(len(p)) * 720.0 / len(p)
    pm = pressure_trace(C.replace(combustion='motored'))
    assert 360.0 < theta[p.argmax()] < 400.0 and p.max() > 2.0 * pm.max()
    # heat added at constant-ish volume raises p V^n by (n - 1) Q / V ... at least above motored
    k_evo = int(C.exhaust_opening_deg / 720.0 * len(p))
    assert p[k_evo] > 3.0 * C.exhaust_pressure
    assert abs(p[int(680 / 720 * len(p))] - C.exhaust_pressure) < 5e-3 * C.exhaust_pressure
    assert np.all(p[(theta >= 20.0) & (theta < 180.0)] == C.intake_pressure)


def test_a_given_trace_is_interpolated_periodically():
    c = C.replace(combustion='trace', trace_angles_deg=(0.0, 180.0, 360.0, 540.0),
                  trace_pressures=(1e5, 2e5, 3e5, 2e5))
    p = pressure_trace(c, n=8)  # every 90 deg
    assert np.allclose(p, [1e5, 1.5e5, 2e5, 2.5e5, 3e5, 2.5e5, 2e5, 1.5e5])


def test_kernel_interpolation_meets_the_table_and_is_smooth():
    p = pressure_trace(C)
    n = len(p)
    th = np.arange(n) * 4.0 * math.pi / n
    for i in range(0, n, 97):
        assert abs(cylinder_pressure(p, th[i]) - p[i]) < 1e-9 * p[i]
    # midway between nodes, Catmull-Rom is (-p0 + 9 p1 + 9 p2 - p3) / 16: within
    # (|p1 - p0| + |p3 - p2|) / 16 of the linear mean, the trace has no jump (through 720 = 0 too)
    mid = th + 0.5 * (th[1] - th[0])
    vals = np.array([cylinder_pressure(p, t) for t in mid])
    q = np.concatenate([p[-1:], p, p[:2]])  # q[i + 1] = p[i], periodic
    lin = 0.5 * (q[1:-2] + q[2:-1])
    bound = (np.abs(q[1:-2] - q[:-3]) + np.abs(q[3:] - q[2:-1])) / 16.0
    assert np.all(np.abs(vals - lin) <= bound + 1e-6 * p.max())
    assert np.abs(np.diff(q)).max() < 0.02 * p.max()


@pytest.mark.parametrize('bad', [dict(combustion='diesel'), dict(compression_ratio=1.0),
                                 dict(connecting_rod_length=0.03),
                                 dict(combustion='trace', trace_angles_deg=(0, 10, 5, 20),
                                      trace_pressures=(1e5,) * 4)])
def test_bad_cylinder_parameters_are_refused_by_name(bad):
    with pytest.raises(ParameterError) as exc:
        pressure_trace(C.replace(**bad))
    assert exc.value.name in bad or exc.value.name == 'connecting_rod_length'


def _exhaust(rpm, load=True, dt=None, t_open_deg=455.0, n_valves=1, bank=None):
    w = rpm * 2 * math.pi / 60
    t_open = math.radians(t_open_deg) / w
    p = ValveParams() if dt is None else ValveParams(dt=dt)
    v = Valve(p) if bank is None else bank.member(p)
    if load:
        v.set_cylinder_trace(pressure_trace(C))
        v.set_gas_load(C.head_area('exhaust'), C.exhaust_pressure, 0.0)
    v.set_crank(0.0, 0.0, w, 0.0)
    v.command(t_open, 'open')
    v.command(t_open + 4e-3, 'close')
    return v, t_open


def test_the_exhaust_valve_opens_later_against_blowdown_at_the_same_supply_energy():
    """The blowdown pressure (about 5 bar at the exhaust opening) closes the valve with
    A_head (p_cyl - p_exh), about 160 N: it crosses the timing threshold later. The supply is a
    pressure source: the oil drawn per stroke is the displacement, whatever the load."""
    runs = {}
    for load in (False, True):
        v, t_open = _exhaust(3000, load)
        e = v.advance_to(t_open + 0.012).events[0]
        runs[load] = e
    delay = runs[True]['t_open'] - runs[False]['t_open']
    assert 10e-6 < delay < 100e-6, delay
    assert abs(runs[True]['supply_energy'] - runs[False]['supply_energy']) < 0.01 * runs[False]['supply_energy']


def test_gas_load_keeps_the_step_accurate():
    """The load is evaluated at each RK4 stage's crank angle (not held per 5 ms tick, 210 deg at
    7000 rpm): the default dt meets a dt/10 run over the blowdown within 0.05 um of lift, as the
    valve does without a load."""
    lifts = {}
    for dt in (1e-5, 1e-6):
        v, t_open = _exhaust(7000, dt=dt)
        s = v.advance_to(t_open + 4e-3).samples
        step = int(round(1e-5 / dt))
        lifts[dt] = s[step - 1::step, C_LIFT]
    n = min(len(x) for x in lifts.values())
    assert np.abs(lifts[1e-5][:n] - lifts[1e-6][:n]).max() < 5e-8


def test_gas_loaded_valves_in_a_shared_bank_are_bit_identical_to_lone_ones():
    lone = [_exhaust(3000, t_open_deg=a)[0] for a in (455.0, 470.0)]
    bank = SharedBank(ValveParams().dt)
    shared = [_exhaust(3000, t_open_deg=a, bank=bank)[0] for a in (455.0, 470.0)]
    for k in range(1, 8):
        a = [v.advance_to(k * 5e-3).samples for v in lone]
        b = [v.advance_to(k * 5e-3).samples for v in shared]
        assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_plant_core_applies_the_gas_load_of_its_cylinder():
    """PlantCore with gas_load: its exhaust event crosses the threshold later than the same plant
    without, fed the same crank states and commands."""
    from types import SimpleNamespace
    w = 3000 * 2 * math.pi / 60
    t_open = math.radians(455.0) / w
    times = {}
    for gas in ('none', 'wiebe'):
        core = PlantCore('cyl1_exhaust1', gas_load=gas, n_cylinders=4)
        assert core.on_crank(0.0, 0.0, w, w).joined
        for seq, (c, t) in enumerate(((1, t_open), (2, t_open + 4e-3)), start=1):
            assert core.on_command(SimpleNamespace(valve_id='cyl1_exhaust1', command=c, execution_time=t,
                                                   sequence=seq, ecu_epoch=1, target_lift=0.0,
                                                   target_angle=0.0, cycle=0)) is None
        events = []
        for k in range(1, 100):
            events += core.on_crank(k * 5e-4, w * k * 5e-4, w, w).events
        times[gas] = events[0].opening_time
    assert times['wiebe'] > times['none'] + 10e-6, times


@pytest.mark.parametrize('kw, name', [(dict(gas_load='diesel'), 'gas_load'),
                                      (dict(gas_load='wiebe', n_cylinders=0), 'cylinders'),
                                      (dict(gas_load='wiebe', n_cylinders=2), 'cylinders')])
def test_plant_core_refuses_bad_gas_load_settings(kw, name):
    with pytest.raises(ParameterError) as exc:
        PlantCore('cyl3_exhaust1', **kw)
    assert exc.value.name == name
