"""Plots of a recorded run (hvts_ros/plots.py) on bags from real lockstep runs at 1000, 5000
and 7000 rpm: the plotted cycle spans the crank's whole 0-720 deg cycle (with a 5 ms tick,
cycles start between ticks), the pressure plot holds a whole actuation, the valve is
selectable."""
import math
import os

import numpy as np
import pytest

from hvts_ros import plots
from hvts_ros.analysis import event_rows, read_bag
from hvts_ros.harness import EngineGraph
from hvts_ros.model.params import ParameterError


@pytest.fixture(scope='module', params=[1000.0, 5000.0, 7000.0], ids=lambda r: f'{r:.0f}rpm')
def recording(request, tmp_path_factory):
    """One cylinder, one intake and one exhaust valve, 3 cycles in lockstep, recorded."""
    rpm = request.param
    bag = tmp_path_factory.mktemp(f'plots{rpm:.0f}') / 'bag'
    domain = 1 + (os.getpid() + int(rpm) // 1000) % 101
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=rpm, domain_id=domain, record=bag,
                     crank_params={'stop_after_cycles': 3}) as g:
        g.run_cycles(3, timeout=300)
        g.spin_for(0.3)
    return rpm, read_bag(bag)


def test_plotted_cycle_covers_0_to_720_deg(recording):
    rpm, rec = recording
    cyc, t0, t1, complete = plots.cycle_window(rec)
    assert complete and cyc == 2  # the newest cycle with a recorded end
    w = rpm * 2 * math.pi / 60
    assert t1 - t0 == pytest.approx(4 * math.pi / w, abs=1e-7)  # one whole cycle at constant speed
    for vid, s in rec.samples.items():
        step_deg = math.degrees(w * np.median(np.diff(s['time'])))  # crank angle per sample
        m = (s['time'] >= t0) & (s['time'] <= t1)
        deg = plots.cycle_angle_deg(rec, s['time'][m], t0, t1)
        assert deg.min() < 1.01 * step_deg and deg.max() > 720.0 - 1.01 * step_deg, vid
        gaps = np.diff(deg)
        assert gaps.min() > 0 and gaps.max() < 1.01 * step_deg, vid  # no hole, no wrap


def test_pressure_plot_holds_a_whole_actuation(recording):
    _, rec = recording
    window = plots.cycle_window(rec)
    for vid in rec.samples:
        ta, tb, ev = plots.pressure_window(rec, vid, window)
        assert ev is not None and ev['valve_id'] == vid
        assert ta < ev['open_command_time'] and tb > ev['seating_time'] + 0.9e-3


def test_plots_written_for_the_selected_valve(recording, tmp_path):
    _, rec = recording
    rows = event_rows(rec)
    files = plots.plot(rec, rows, tmp_path, valve='cyl1_exhaust1')
    assert [f.name for f in files] == ['lift_vs_crank_angle.png', 'pressures.png', 'timing_error.png']
    for f in files:
        assert f.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert plots.default_valve(rec.samples) == 'cyl1_intake1'
    with pytest.raises(ParameterError, match="'--valve' = 'cyl1_intake2'"):
        plots.plot(rec, rows, tmp_path, valve='cyl1_intake2')
