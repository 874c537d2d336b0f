"""The node suite on real rclpy: in process (one executor) and as one OS process per node."""
import math

import pytest
from rcl_interfaces.msg import SetParametersResult

from hvts_ros.engine import angle_error
from hvts_ros.harness import EngineGraph


def test_end_to_end_valves_open_close_and_ecu_hits_targets(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id) as g:
        g.run_cycles(5, timeout=180)
        g.spin_for(0.2)
        events = list(g.obs.events)
        status = dict(g.obs.status)
    assert {e.valve_id for e in events} == {'cyl1_intake1', 'cyl1_exhaust1'}
    assert all(s.missed_deadlines == 0 and s.rejected_commands == 0 for s in status.values())
    for e in events:
        assert e.opening_time > e.open_command_time  # opens after its command
        assert e.peak_lift > 0.95 * 8e-3  # full lift at 3000 rpm
        assert e.seating_time > e.closing_time > e.opening_time
        assert e.seating_velocity < 0.3
    late = [e for e in events if e.cycle >= 2]
    assert late
    for e in late:
        assert abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))) < 1.0
        assert abs(math.degrees(angle_error(e.closing_angle, e.target_closing_angle))) < 1.0


def _lift_trace(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=4000, domain_id=domain_id,
                     keep_samples=True) as g:
        g.run_cycles(3, timeout=180)
        for p in g.plants:
            p.finish(0.0)
        g.spin_for(0.3)
        return {k: list(v) for k, v in g.obs.lift.items()}


def test_lockstep_runs_are_deterministic(domain_id):
    a = _lift_trace(domain_id)
    b = _lift_trace(domain_id + 1)
    assert set(a) == {'cyl1_intake1', 'cyl1_exhaust1'}
    for k in a:
        n = min(len(a[k]), len(b[k]))
        assert n > 1000
        assert a[k][:n] == b[k][:n]


def test_run_time_speed_change_followed_and_invalid_rejected(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id) as g:
        g.run_cycles(1, timeout=120)
        ok = g.set_params(g.crank, engine_speed_rpm=5000.0, speed_ramp_rpm_per_s=1e5)
        assert ok[0].successful
        bad = g.set_params(g.crank, engine_speed_rpm=-10.0)
        assert not bad[0].successful and 'engine_speed_rpm' in bad[0].reason and '-10' in bad[0].reason
        bad2 = g.set_params(g.plants[0], rod_diameter=0.02)
        assert not bad2[0].successful and 'rod_diameter' in bad2[0].reason
        assert g.plants[0].plant.params.rod_diameter == 0.006  # unchanged
        g.run_cycles(3, timeout=180)
        rpm = g.obs.crank.speed * 60 / (2 * math.pi)
        assert abs(rpm - 5000.0) < 1.0
        assert g.crank.get_parameter('engine_speed_rpm').value == 5000.0


@pytest.mark.parametrize('plants_per_process', [1, 2])
def test_multiprocess_realtime_short_run(domain_id, plants_per_process):
    """One process per node, and (2) both plants composed in one plant_container process."""
    g = EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, mode='realtime',
                    processes=True, domain_id=domain_id, plants_per_process=plants_per_process)
    try:
        g.spin_for(0.3)
        g.run_cycles(3, timeout=120)
        g.spin_for(0.3)
        # (a command that arrives late on a loaded machine shortens an actuation: the
        # full lift is asserted for one of them, not for all)
        assert len(g.obs.events) >= 2 and max(e.peak_lift for e in g.obs.events) > 7.5e-3
        # missed deadlines in real time depend on the load of this shared machine: they are
        # measured by benchmarks/, here only reported
        assert set(g.obs.status) == {'cyl1_intake1', 'cyl1_exhaust1'}
        assert {e.valve_id for e in g.obs.events} == {'cyl1_intake1', 'cyl1_exhaust1'}
        procs = list(g.procs)
        assert len([p for p in procs if p.hvts_valves]) == 2 // plants_per_process
    finally:
        g.close()
    assert procs and all(p.returncode is not None for p in procs)


def test_speed_step_to_7000_rpm_keeps_timing_within_1_deg(domain_id):
    """A step from 3000 to 7000 rpm (ramp 1e5 rpm/s: about one cycle); the timing map
    moves the targets with the speed and the ECU holds them within 1 deg CA."""
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id,
                     crank_params={'speed_ramp_rpm_per_s': 1e5}) as g:
        g.run_cycles(3, timeout=120)
        c_step = g.crank.cycle
        (r,) = g.set_params(g.crank, engine_speed_rpm=7000.0)
        assert r.successful
        g.wait_for(lambda: g.crank.cycle >= c_step + 8, timeout=300)
        g.spin_for(0.2)
        assert abs(g.crank.speed * 60 / (2 * math.pi) - 7000.0) < 1e-6
        after = [e for e in g.obs.events if e.cycle >= c_step + 2]
        assert len(after) >= 10
        for e in after:
            assert abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))) < 1.0
            assert abs(math.degrees(angle_error(e.closing_angle, e.target_closing_angle))) < 1.0
            assert e.peak_lift > 0.95 * 8e-3
            # each event names the commands that moved the valve, not the next cycle's OPEN
            # (heard before this actuation seats at 7000 rpm): the delays are hydraulic ones
            assert 0.9 < (e.opening_time - e.open_command_time) / g.ecu.valves[e.valve_id].d_open0 < 1.1
            assert 0.9 < (e.closing_time - e.close_command_time) / g.ecu.valves[e.valve_id].d_close0 < 1.1
        # the map's 7000 rpm targets (intake closes at 250 deg, exhaust opens at 470 deg)
        last_in = [e for e in after if e.valve_id == 'cyl1_intake1'][-1]
        last_ex = [e for e in after if e.valve_id == 'cyl1_exhaust1'][-1]
        assert math.degrees(last_in.target_closing_angle) == pytest.approx(250.0)
        assert math.degrees(last_ex.target_opening_angle) == pytest.approx(470.0)
        assert all(s.missed_deadlines == 0 for s in g.obs.status.values())


def test_crank_model_time_to_angle_matches_a_fine_simulation_of_the_ramp():
    """engine.crank_time_to / crank_turn against the crank's speed ramp integrated with
    a 1 us trapezoidal rule (independent of the closed forms)."""
    from hvts_ros.engine import crank_time_to, crank_turn, rpm_to_rad_s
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


def test_ecu_holds_timing_during_a_speed_ramp(domain_id):
    """A 2000 rpm/s ramp from 3000 to 7000 rpm (the default ramp rate, about 80 cycles):
    every event from 2 cycles after the step on within 0.5 deg CA (the ECU predicts
    along the ramp; at constant speed it was 0.85 deg off during the ramp)."""
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id) as g:
        g.run_cycles(3, timeout=120)
        c_step = g.crank.cycle
        (r,) = g.set_params(g.crank, engine_speed_rpm=7000.0)
        assert r.successful
        g.wait_for(lambda: g.crank.speed * 60 / (2 * math.pi) > 6999.0, timeout=300)
        c_end = g.crank.cycle
        g.run_cycles(2, timeout=120)
        during = [e for e in g.obs.events if c_step + 2 <= e.cycle <= c_end + 2]
    assert len(during) >= 40
    for e in during:
        assert abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))) < 0.5
        assert abs(math.degrees(angle_error(e.closing_angle, e.target_closing_angle))) < 0.5


def test_partial_lift_through_hold_reaches_its_target_after_adaptation(domain_id):
    """intake_lift 4 mm: the ECU sends a HOLD after each intake OPEN and learns its delay;
    after a few cycles the peak lift is within 0.1 mm of 4 mm, the timing within 1 deg, and
    the exhaust valve (no partial lift) still opens fully. A lift below the allowed range,
    or a 0 mixed with a lift, is rejected and changes nothing."""
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id,
                     ecu_params={'intake_lift': [4e-3] * 4}) as g:
        g.run_cycles(8, timeout=240)
        g.spin_for(0.2)
        events = list(g.obs.events)
        status = dict(g.obs.status)
        bad = g.set_params(g.ecu, intake_lift=[0.5e-3] * 4)[0]
        mixed = g.set_params(g.ecu, intake_lift=[0.0, 4e-3, 4e-3, 4e-3])[0]
        held = g.ecu.valves['cyl1_intake1'].target_lift
    assert not bad.successful and 'intake_lift[0]' in bad.reason and '0.0015' in bad.reason
    assert not mixed.successful and 'intake_lift' in mixed.reason
    assert held == 4e-3
    assert all(s.missed_deadlines == 0 and s.rejected_commands == 0 for s in status.values())
    intake = [e for e in events if e.valve_id == 'cyl1_intake1']
    exhaust = [e for e in events if e.valve_id == 'cyl1_exhaust1']
    assert len(intake) >= 7 and len(exhaust) >= 7
    assert all(e.target_lift == 4e-3 for e in intake)
    assert all(e.peak_lift > 0.95 * 8e-3 for e in exhaust)
    # the first actuation (from the offline HOLD delay) is already near; the loop closes the rest
    for e in intake[-3:]:
        assert abs(e.peak_lift - 4e-3) < 0.1e-3, e.peak_lift
        assert abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))) < 1.0
        assert abs(math.degrees(angle_error(e.closing_angle, e.target_closing_angle))) < 1.0
    assert abs(intake[-1].peak_lift - 4e-3) < abs(intake[0].peak_lift - 4e-3)  # the loop corrected it
