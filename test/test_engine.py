"""The time <-> crank angle model (hvts_ros.engine) and the ECU's timing along a speed ramp,
without DDS."""
import math

import numpy as np
import pytest

from core_loop import CoreEngine, deg_err
from hvts_ros.engine import CYCLE, CrankTrack, crank_angles, crank_time_to, crank_turn, rpm_to_rad_s

pytestmark = pytest.mark.unit


def test_crank_model_time_to_angle_matches_a_fine_simulation_of_the_ramp():
    """engine.crank_time_to / crank_turn against the crank's speed ramp integrated with
    a 1 us trapezoidal rule (independent of the closed forms)."""
    w0, w_set, accel = rpm_to_rad_s(3000), rpm_to_rad_s(3100), rpm_to_rad_s(2000)  # ramp ends at 50 ms
    h = 1e-6
    t = [0.0]
    ang = [0.0]
    w = w0
    while t[-1] < 0.2:
        w1 = min(w + accel * h, w_set)
        ang.append(ang[-1] + 0.5 * (w + w1) * h)
        t.append(t[-1] + h)
        w = w1
    for tau in (0.004, 0.03, 0.05, 0.07, 0.15):
        i = round(tau / h)
        assert crank_turn(tau, w0, accel, w_set) == pytest.approx(ang[i], rel=1e-7, abs=1e-9)
        assert crank_time_to(ang[i], w0, accel, w_set) == pytest.approx(t[i], abs=1e-8)
    assert crank_time_to(1.0, w0, 0.0, w0) == pytest.approx(1.0 / w0)


def test_crank_track_measures_against_the_state_in_force_and_crank_angles_agrees():
    """CrankTrack.angle_at (the plants) and crank_angles over recorded arrays (the analysis)
    are one model: equal at any time, and within a state's tick exact for a ramp."""
    w0, a, ws = rpm_to_rad_s(3000), rpm_to_rad_s(2000), rpm_to_rad_s(3100)
    tr = CrankTrack()
    ts, angs, ws_, sps = [], [], [], []
    for k in range(20):
        t = 0.005 * k
        ang = crank_turn(t, w0, a, ws) % CYCLE
        w = min(w0 + a * t, ws)
        tr.add(t, ang, w, ws)
        ts.append(t), angs.append(ang), ws_.append(w), sps.append(ws)
    q = np.linspace(0.001, 0.094, 40)
    vec = crank_angles(q, ts, angs, ws_, sps)
    for t, v in zip(q, vec):
        assert tr.angle_at(t) == pytest.approx(v, abs=1e-12)
        assert v == pytest.approx(crank_turn(t, w0, a, ws) % CYCLE, abs=2e-3)  # (the ramp's end within a tick)
    tr.add(0.0, 0.0, w0, w0)  # the clock went back: a new run
    assert len(tr.states) == 1 and tr.time_to(1.0) == pytest.approx(1.0 / w0)


def test_ecu_holds_timing_during_a_speed_ramp():
    """A 2000 rpm/s ramp from 3000 to 7000 rpm (about 80 cycles): every event from 2 cycles
    after the step on within 0.5 deg CA (the ECU predicts along the ramp; a prediction at
    constant speed is 0.85 deg off during the ramp)."""
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(3)
    c_step = eng.cycle
    eng.set_speed(7000, 2000)
    while eng.speed < rpm_to_rad_s(7000):
        eng.step()
    c_end = eng.cycle
    eng.run_cycles(2)
    during = [e for e in eng.events if c_step + 2 <= e.cycle <= c_end + 2]
    assert len(during) >= 40
    worst = max(max(abs(deg_err(e.opening_angle, e.target_opening_angle)),
                    abs(deg_err(e.closing_angle, e.target_closing_angle))) for e in during)
    assert worst < 0.5, worst
    last_in = [e for e in eng.events if e.valve_id == 'cyl1_intake1'][-1]
    assert math.degrees(last_in.target_closing_angle) == pytest.approx(250.0)  # the map at 7000 rpm
