"""`hvts figures`: the paper's Fig. 9-14, checked from the CSV numbers written next to the PNGs."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from hvts_ros.figures import PISTON_DIAMETERS, SUPPLY_PRESSURES, SWITCHING_TIMES, make_figures

KEYS = ('fig09_lift', 'fig10_pressures', 'fig11_spool_switching_time', 'fig12_lift_switching_time',
        'fig13_lift_piston_diameter', 'fig13b_lift_piston_diameter_light_spring',
        'fig14_lift_supply_pressure')


@pytest.fixture(scope='module')
def figs(tmp_path_factory):
    out = tmp_path_factory.mktemp('figs')
    make_figures(out)
    return out


def _csv(path):
    with open(path) as f:
        names = f.readline().strip().split(',')
    data = np.loadtxt(path, delimiter=',', skiprows=1)
    return {n: data[:, i] for i, n in enumerate(names)}


def _first_up(t, y, level):
    return t[np.argmax(y >= level)] if (y >= level).any() else np.inf


def test_every_figure_has_png_and_csv(figs):
    for k in KEYS:
        png = (figs / f'{k}.png').read_bytes()
        assert png[:8] == b'\x89PNG\r\n\x1a\n' and len(png) > 10_000
        assert len(_csv(figs / f'{k}.csv')['t']) > 100
    numbers = json.loads((figs / 'figures.json').read_text())
    assert set(numbers['figures']) == set(KEYS)


def test_fig10_pressure_rises_in_one_chamber_while_it_falls_in_the_other(figs):
    d = _csv(figs / 'fig10_pressures.csv')
    t, pa, pb = d['t'], d['p_a'], d['p_b']
    opening = (t > 1.2e-3) & (t < 3.0e-3)  # after OPEN at 1 ms, before CLOSE at 4.5 ms
    assert pa[opening].max() > 0.5 * 15e6 and pb[opening].min() < 0.1 * 15e6
    before = t < 0.9e-3
    assert pb[before].min() > 0.9 * 15e6 and pa[before].max() < 0.1 * 15e6


def test_fig12_switching_time_moves_closing_only(figs):
    d = _csv(figs / 'fig12_lift_switching_time.csv')
    t = d['t']
    labels = [f'{st * 1e3:.1f} ms' for st in SWITCHING_TIMES]
    early = t < 1e-3 + SWITCHING_TIMES[0]
    for lab in labels[1:]:
        np.testing.assert_array_equal(d[lab][early], d[labels[0]][early])
    closes = [t[np.nonzero(d[lab] > 0.5e-3)[0][-1]] for lab in labels]
    assert np.all(np.diff(closes) > 0.3e-3)
    s = _csv(figs / 'fig11_spool_switching_time.csv')
    for lab, st in zip(labels, SWITCHING_TIMES):  # the spool reverses after its switching time
        after = t > 1e-3 + st + 1.5e-3
        assert s[lab][after].max() < 0


def test_fig13_too_small_piston_misses_full_lift_against_the_valve_spring_only(figs):
    """The paper's trend needs the valve's real closing load, its spring: against it the 6 mm
    piston (424 N of opening force against 196-330 N of spring) gets to full lift only after its
    CLOSE, 3.5 ms after the OPEN (the oil cushions brake it by pressure, no damper holds it
    back); with the plant's light default spring it is there before. Large pistons are
    flow-limited with either spring."""
    for key, small_in_time in (('fig13_lift_piston_diameter', False),
                               ('fig13b_lift_piston_diameter_light_spring', True)):
        d = _csv(figs / f'{key}.csv')
        t = d['t']
        peaks = {D: d[f'D {D * 1e3:.0f} mm'].max() for D in PISTON_DIAMETERS}
        assert peaks[10e-3] > 0.99 * 8e-3, key
        full = _first_up(t, d['D 6 mm'], 0.99 * 8e-3)  # [s] of sim time, the OPEN at 1 ms
        assert (full < 1e-3 + 3.5e-3) == small_in_time, (key, full)
        assert peaks[14e-3] < 0.9 * 8e-3, (key, peaks)


def test_fig13_loads_are_the_sourced_spring_the_gas_at_the_opening_and_the_steel_piston(figs):
    """Against hand values: the 1MZ-FE valve spring (196 N installed, 45.5 mm free, 33.8 mm
    installed: 196 / 0.0117 N/m), a steel piston 10 mm long with a 62.3 mm rod of 0.6 D, and
    the intake cylinder pressure at the OPEN command's crank angle (3000 rpm, the command the
    opening delay before 10 deg): there the trace joins the exhaust pressure 1.1 bar to the
    intake pressure 1.0 bar by a smoothstep over +-20 deg (the blowdown's remainder from 490
    deg, exp(-213/25) of 4 bar, under 0.1 N on the head)."""
    numbers = json.loads((figs / 'figures.json').read_text())
    delay = numbers['figures']['fig09_lift']['curves']['lift']['opening_delay_s']
    theta = 10.0 - math.degrees(delay * 3000 * 2 * math.pi / 60)  # [deg], about -17
    r = (theta + 20.0) / 40.0
    p_cyl = 1.1e5 + (1.0e5 - 1.1e5) * r * r * (3 - 2 * r)
    gas = math.pi / 4 * 0.0275 ** 2 * (p_cyl - 1.0e5)
    rate = 196.0 / (45.5e-3 - 33.8e-3)
    for D in PISTON_DIAMETERS:
        c = numbers['figures']['fig13_lift_piston_diameter']['curves'][f'D {D * 1e3:.0f} mm']
        assert c['spring_force_seat_n'] == pytest.approx(196.0, abs=1e-9)
        assert c['spring_force_full_lift_n'] == pytest.approx(196.0 + rate * 8e-3, rel=1e-3)
        steel = 7850 * math.pi / 4 * (D ** 2 * 10e-3 + (0.6 * D) ** 2 * 62.3e-3)
        assert c['piston_mass_kg'] == pytest.approx(steel, rel=1e-3)
        assert c['gas_force_at_open_n'] == pytest.approx(gas, abs=0.1)
        assert c['open_command_deg'] == pytest.approx(theta % 720.0, abs=0.05)
    assert 3.0 < gas < 10.0  # the intake valve opens against about 6 N: the spring (196-330 N) sets the trend


def test_fig10_chamber_b_peak_is_that_of_the_stroke_the_meter_out_pressure(figs):
    """peak_p_b_pa is the largest p_B from the timing threshold to the CLOSE command, not the
    15 MPa at rest: the oil the piston drives out of chamber B, Q = A_2 v, through the open
    B->T land (area w x_max) at the orifice law p_B = p_T + rho / 2 (Q / (C_d w x_max))^2."""
    numbers = json.loads((figs / 'figures.json').read_text())
    f10 = numbers['figures']['fig10_pressures']['curves']
    v = numbers['figures']['fig09_lift']['curves']['lift']['peak_velocity_m_s']
    q = math.pi / 4 * (0.01 ** 2 - 0.006 ** 2) * v
    meter_out = 1e5 + 850.0 / 2 * (q / (0.65 * 6e-3 * 0.5e-3)) ** 2
    assert f10['peak_p_b_pa'] == pytest.approx(meter_out, rel=0.01)
    assert f10['rest_p_b_pa'] == pytest.approx(15e6, rel=1e-3)


def test_fig14_higher_supply_pressure_opens_faster(figs):
    d = _csv(figs / 'fig14_lift_supply_pressure.csv')
    ups = [_first_up(d['t'], d[f'{ps / 1e6:g} MPa'], 0.9 * 8e-3) for ps in SUPPLY_PRESSURES]
    assert np.all(np.diff(ups) < 0)


def test_cli_figures_with_a_bad_parameter_names_it(tmp_path):
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'figures', '--out', str(tmp_path),
                        '--set', 'supply_pressure=-1'], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "'supply_pressure'" in p.stderr and 'Traceback' not in p.stderr


def test_one_vocabulary_in_titles_and_labels(figs):
    numbers = json.loads((figs / 'figures.json').read_text())
    words = ' '.join([f['title'] for f in numbers['figures'].values()]
                     + [c for f in numbers['figures'].values() for c in f['curves']]).lower()
    assert 'spool' in words and 'slider' not in words and 'base' not in words
    assert list(_csv(figs / 'fig09_lift.csv')) == ['t', 'lift']


def test_command_markers_at_open_and_each_close():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from hvts_ros.figures import OPEN_AT, _command_markers
    fig, ax = plt.subplots()
    curves = [(f'{st}', None, st) for st in SWITCHING_TIMES]
    _command_markers(ax, curves, colours=['C0'] * len(SWITCHING_TIMES))
    xs = sorted(line.get_xdata()[0] for line in ax.get_lines())
    plt.close(fig)
    # OPEN at 1 ms, then CLOSE after each switching time (paper section 4) [ms]
    assert xs == pytest.approx([1.0] + [1.0 + st * 1e3 for st in SWITCHING_TIMES])
    assert OPEN_AT == 1e-3


def test_fig10_b_peaks_above_its_plateau_when_the_piston_outruns_the_opening_land():
    """Without the line oil's inertia (line_length 0) the lighter piston is at full speed while
    the B->T land still opens: p_B peaks above its free-stroke plateau, at the orifice law of
    the peak's own velocity and land opening, p_T + rho/2 (A_2 v / (C_d w x))^2."""
    from hvts_ros.figures import _fig10_numbers
    from hvts_ros.model.integrator import C_PB, C_SPOOL, C_T, C_VEL
    from hvts_ros.model.params import ValveParams
    from hvts_ros.model.simulate import simulate
    run = simulate(ValveParams(line_length=0.0), 0.012)
    n = _fig10_numbers(run)
    s = run.samples
    k = int(np.argmin(np.abs(s[:, C_T] - n['peak_p_b_t_s'])))
    v, x = s[k, C_VEL], s[k, C_SPOOL]
    q = math.pi / 4 * (0.01 ** 2 - 0.006 ** 2) * v
    assert n['peak_p_b_pa'] == pytest.approx(1e5 + 850.0 / 2 * (q / (0.65 * 6e-3 * x)) ** 2, rel=0.01)
    plateau = s[(s[:, C_T] > 3.4e-3) & (s[:, C_T] < 4.2e-3), C_PB].mean()
    assert n['peak_p_b_pa'] > 1.1 * plateau and x < 0.95 * 0.5e-3
