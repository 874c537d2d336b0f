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


def test_cam_time_area_scales_exactly_as_one_over_rpm_and_its_angles_stay_fixed():
    p = ValveParams()
    rows = {r['rpm']: r for r in sweep(p, (1000, 3000, 7000)) if r['valve'] == 'intake'}
    for rpm, r in rows.items():
        assert r['time_area_cam_m_s'] * rpm == pytest.approx(rows[1000]['time_area_cam_m_s'] * 1000, rel=1e-12)
        assert r['opening_deg_cam'] == pytest.approx(10.0, abs=0.01)  # the 3000 rpm map angles
        assert r['closing_deg_cam'] == pytest.approx(230.0, abs=0.01)
        # the cam's acceleration grows as omega^2
        assert r['peak_acceleration_cam_m_s2'] == pytest.approx(
            rows[1000]['peak_acceleration_cam_m_s2'] * (rpm / 1000) ** 2, rel=1e-9)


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
