"""hvts sweep: the hydraulic valve against a camshaft, offline (no DDS)."""
import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from hvts_ros.ecu import DEFAULT_MAP
from hvts_ros.model.params import ParameterError, ValveParams
from hvts_ros.sweep import COLUMNS, CamProfile, actuation, parse_vary, sweep

pytestmark = pytest.mark.unit


def test_own_timing_cam_time_area_scales_exactly_as_one_over_rpm_and_its_angles_stay_fixed():
    p = ValveParams()
    rows = {r['rpm']: r for r in sweep(p, (1000, 3000, 7000)) if r['valve'] == 'intake'}
    for rpm, r in rows.items():
        assert r['time_area_cam_own_timing_m_s'] * rpm == pytest.approx(
            rows[1000]['time_area_cam_own_timing_m_s'] * 1000, rel=1e-12)
        assert r['opening_deg_cam_own_timing'] == pytest.approx(10.0, abs=0.01)  # the 3000 rpm map angles
        assert r['closing_deg_cam_own_timing'] == pytest.approx(230.0, abs=0.01)
        # the cam's acceleration grows as omega^2
        assert r['peak_acceleration_cam_own_timing_m_s2'] == pytest.approx(
            rows[1000]['peak_acceleration_cam_own_timing_m_s2'] * (rpm / 1000) ** 2, rel=1e-9)


def test_equal_terms_cam_crosses_the_threshold_where_the_hydraulic_valve_does():
    """The cam of the equal-terms columns is the 3-4-5 lobe through the hydraulic valve's own
    0.5 mm crossings at each speed. Against the lift law solved by scipy: the rise reaches
    r = 0.5 / 8 at u* of the rise (10 u^3 - 15 u^4 + 6 u^5 = r), so the lobe lasts
    (c - o) / (1 - u*) and its crank-angle area is h/2 of that (the symmetric 3-4-5 lobe's mean
    lift is h/2); its peak acceleration is (10 / sqrt(3)) h / T^2, T the rise time."""
    from scipy.optimize import brentq
    h, thr = 8e-3, 0.5e-3
    u_star = brentq(lambda u: 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5 - thr / h, 0.0, 1.0, xtol=1e-15)
    for rpm in (1000.0, 7000.0):
        for kind in ('intake', 'exhaust'):
            r = actuation(ValveParams(), rpm, kind)
            o, c = r['opening_deg_hydraulic'], r['closing_deg_hydraulic']
            assert r['opening_deg_cam'] == pytest.approx(o, abs=0.01)
            assert r['closing_deg_cam'] == pytest.approx(c, abs=0.01)
            duration = math.radians(c - o) / (1.0 - u_star)
            assert r['crank_angle_area_cam_m_rad'] == pytest.approx(h / 2 * duration, rel=1e-4)
            omega = rpm * 2 * math.pi / 60
            assert r['time_area_cam_m_s'] == pytest.approx(h / 2 * duration / omega, rel=1e-4)
            t_rise = duration / 2 / omega
            assert r['peak_acceleration_cam_m_s2'] == pytest.approx(10 / math.sqrt(3) * h / t_rise ** 2, rel=1e-6)


def test_sweep_writes_the_lift_profiles_over_crank_angle(tmp_path):
    """lift_profiles.png: per speed, the hydraulic lift and both cams over crank angle; the
    panel's lines are the rows' own profiles (equal-terms cam through the hydraulic crossings)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from hvts_ros.sweep import lift_profiles_figure, write
    rows = sweep(ValveParams(), (1000, 7000))
    paths = write(rows, tmp_path)
    assert (tmp_path / 'lift_profiles.png') in paths and (tmp_path / 'lift_profiles.png').stat().st_size > 10000
    fig = lift_profiles_figure(rows)
    assert len(fig.axes) == 2 and '7000 rpm' in fig.axes[1].get_title()
    lines = {ln.get_label(): ln for ln in fig.axes[1].get_lines()}
    hyd, cam = lines['intake, hydraulic'], lines['intake, cam through the same crossings']
    r = [x for x in rows if x['rpm'] == 7000 and x['valve'] == 'intake'][0]
    for ln in (hyd, cam):  # both cross 0.5 mm at the hydraulic valve's opening angle
        th, y = np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())
        i = np.argmax(y >= 0.5)
        # the first point at or above the threshold: one 10 us step is 0.42 deg at 7000 rpm
        assert 0.0 <= th[i] - r['opening_deg_hydraulic'] < 0.45
    plt.close(fig)


def test_hydraulic_valve_crosses_the_threshold_at_its_map_angles():
    p = ValveParams()
    for rpm in (1000, 5000, 7000):
        for kind in ('intake', 'exhaust'):
            r = actuation(p, rpm, kind)
            w = np.interp(rpm, DEFAULT_MAP['timing_map_rpm'], DEFAULT_MAP[f'{kind}_open_deg'])
            c = np.interp(rpm, DEFAULT_MAP['timing_map_rpm'], DEFAULT_MAP[f'{kind}_close_deg'])
            assert abs(r['opening_deg_hydraulic'] - w) < 0.5, (rpm, kind, r['opening_deg_hydraulic'])
            assert abs(r['closing_deg_hydraulic'] - c) < 0.5, (rpm, kind, r['closing_deg_hydraulic'])
            assert r['crank_angle_area_hydraulic_m_rad'] == pytest.approx(
                r['time_area_hydraulic_m_s'] * rpm * 2 * math.pi / 60, rel=1e-12)
            assert r['hydraulic_power_w'] == pytest.approx(r['supply_energy_j'] * rpm / 120, rel=1e-12)


def test_cam_profile_is_a_3_4_5_lobe_through_its_threshold_angles():
    cam = CamProfile.through(10.0, 230.0, 0.5e-3, 8e-3)
    th = np.linspace(cam.start_deg - 5, cam.start_deg + cam.duration_deg + 5, 20001)
    y = cam.lift(th)
    assert y.max() == pytest.approx(8e-3, rel=1e-9) and y.min() == 0.0
    i = np.argmax(y >= 0.5e-3)
    assert abs(th[i] - 10.0) < 0.05
    with pytest.raises(ParameterError, match='cam_duration_deg'):
        CamProfile(0.0, 500.0, 8e-3)


def test_vary_sweeps_one_parameter_and_bad_input_names_it(tmp_path):
    name, values = parse_vary('rod_diameter=0.003:0.008:6')
    assert name == 'rod_diameter' and len(values) == 6
    rows = sweep(ValveParams(), (3000,), (name, values[:2]))
    assert [r['value'] for r in rows] == [0.003, 0.003, 0.004, 0.004]
    assert rows[0]['time_area_hydraulic_m_s'] != rows[2]['time_area_hydraulic_m_s']
    for bad, word in (('rod_diameter=0.003:x:6', '--vary'), ('nope=1:2:3', 'nope'),
                      ('rod_diameter=0.2:0.3:2', 'rod_diameter')):
        with pytest.raises(ParameterError, match=word):
            sweep(ValveParams(), (3000,), parse_vary(bad))


def test_cli_writes_the_documented_columns(tmp_path):
    out = tmp_path / 'sw'
    r = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'sweep', '--rpm', '2000,6000', '--out', str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    with open(out / 'sweep.csv') as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == COLUMNS and len(rows) == 4
    assert (out / 'sweep.png').stat().st_size > 10000
    r = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'sweep', '--rpm', '2000,x', '--out', str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "'--rpm'" in r.stderr


def test_energy_split_columns_add_up_to_the_supply_energy():
    from hvts_ros.sweep import actuation
    from hvts_ros.model.params import ValveParams
    for rpm in (1000.0, 7000.0):
        r = actuation(ValveParams(), rpm, 'exhaust')
        parts = sum(r[k] for k in ('energy_throttling_j', 'energy_friction_j', 'energy_cushion_j',
                                   'energy_leakage_j', 'energy_other_j'))
        assert abs(r['supply_energy_j'] - parts) < 1e-4 * r['supply_energy_j'], r
        assert r['energy_throttling_j'] > r['energy_cushion_j'] > r['energy_leakage_j'] > 0.0


def test_the_sweep_figure_shows_the_rows_with_units_the_speed_and_seating_velocity():
    """--vary rod_diameter: the x axis had no unit, the title no speed, a legend sat on the data and
    seating velocity (a sweep.csv column) was not plotted."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from hvts_ros.sweep import sweep_figure
    rows = sweep(ValveParams(), (3000,), ('rod_diameter', np.array([0.004, 0.006])))
    fig = sweep_figure(rows)
    assert '3000 rpm' in fig._suptitle.get_text() and not any(a.get_legend() for a in fig.axes)
    assert len(fig.legends) == 1
    assert all(a.get_xlabel() == 'rod_diameter [m]' for a in fig.axes)
    (seat,) = [a for a in fig.axes if a.get_ylabel() == 'seating velocity [m/s]']
    got = {ln.get_label(): list(ln.get_ydata()) for ln in seat.get_lines()}
    assert got == {f'{k}, hydraulic': [r['seating_velocity_m_s'] for r in rows if r['valve'] == k]
                   for k in ('intake', 'exhaust')}
    plt.close(fig)


def test_with_a_gas_load_the_blowdown_starts_where_the_exhaust_valve_lifts_off():
    """--gas-load: the cylinder trace's exhaust opening is the valve's own lift-off angle (a
    fixed point: the load moves the lift-off), so that the valve opens against the expansion
    pressure there. Against the closed form of the motored cycle, p_int (V_BDC / V(theta))^n
    with the slider-crank volume by hand (bore 75, stroke 73.5, rod 130 mm, r 10.5, n 1.32)."""
    bore, stroke, rod, cr, n = 0.075, 0.0735, 0.13, 10.5, 1.32

    def vol(th_deg):
        th = math.radians(th_deg)
        a = math.pi / 4 * bore ** 2
        x = stroke / 2 * (1 - math.cos(th)) + rod - math.sqrt(rod ** 2 - (stroke / 2 * math.sin(th)) ** 2)
        return a * stroke / (cr - 1) + a * x
    for rpm in (3000.0, 7000.0):
        r = actuation(ValveParams(), rpm, 'exhaust', gas_load='motored')
        th, y = r['profiles']['hydraulic']
        liftoff = th[np.argmax(np.asarray(y) > 0.0)]  # first sample off the seat
        assert abs(r['blowdown_start_deg'] - liftoff) < 0.5  # within a 10 us step (0.42 deg at 7000)
        p = 1.0e5 * (vol(180.0) / vol(r['blowdown_start_deg'])) ** n
        assert r['gas_force_at_liftoff_n'] == pytest.approx(math.pi / 4 * 0.0235 ** 2 * (p - 1.1e5), rel=0.01)
        free = actuation(ValveParams(), rpm, 'exhaust')
        assert math.isnan(free['blowdown_start_deg'])
        assert r['opening_deg_hydraulic'] > free['opening_deg_hydraulic']  # the load delays the opening
        # fired: the blowdown follows the lift-off too (at 7000 rpm 33 deg before the fixed 490 deg)
        w = actuation(ValveParams(), rpm, 'exhaust', gas_load='wiebe')
        th, y = w['profiles']['hydraulic']
        assert abs(w['blowdown_start_deg'] - th[np.argmax(np.asarray(y) > 0.0)]) < 0.5
        assert w['gas_force_at_liftoff_n'] > 100.0


def test_a_varied_value_no_valve_can_be_timed_with_is_one_line_naming_vary(tmp_path):
    """A rod nearly as wide as the piston (9.9 of 10 mm) leaves an annulus too small to move the
    valve: the feed-forward has no delay to find. It ended in an IndexError traceback."""
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'sweep', '--rpm', '3000', '--vary',
                        'rod_diameter=0.0095:0.0099:2', '--out', str(tmp_path / 's')],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and 'Traceback' not in p.stderr, p.stderr[-2000:]
    (line,) = p.stderr.strip().splitlines()
    assert "'--vary'" in line and 'rod_diameter 0.0099 m' in line and 'timing_lift_threshold' in line
