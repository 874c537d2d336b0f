"""EcuCore without DDS: timing map, scheduling, closed loop, partial-lift learning, monitors,
bounded history, feed-forward from the plants' parameters, impossible timing refused."""
import dataclasses
import math

import pytest

from hvts_ros import ecu as ecu_mod
from hvts_ros.core_engine import CoreEngine, deg_err
from hvts_ros.ecu import (DEFAULT_MAP, HISTORY, MONITOR, SENT_KEPT, EcuCore, delay_table, map_weights,
                          nominal_delays, validate_timing_map)
from hvts_ros.engine import CYCLE, cylinder_offset, rpm_to_rad_s
from hvts_ros.model.equations import S_Y
from hvts_ros.model.params import ParameterError, ValveParams
from hvts_ros.plant import PlantCore
from hvts_ros.schema import Command

pytestmark = pytest.mark.unit

BAD_MAPS = [  # (entries, words of the error)
    ({'intake_close_deg': [5.0, 5.0, 5.0, 5.0]}, ["'intake_close_deg[0]'", '5.0', '(10.0, 720]']),
    ({'timing_map_rpm': [3000.0, 1000.0, 5000.0, 7000.0]}, ["'timing_map_rpm'", 'increasing']),
    ({'exhaust_open_deg': [490.0]}, ["'exhaust_open_deg'", '4 angles']),
    ({'exhaust_close_deg': [710.0, 710.0, 730.0, 900.0]}, ["'exhaust_close_deg[2]'", '730.0', '720']),
    ({'intake_lift': [0.0005, 0.004, 0.004, 0.004]}, ["'intake_lift[0]'", '0.0005', '0.0015']),
    ({'intake_lift': [0.0, 0.004, 0.004, 0.004]}, ["'intake_lift'", 'cannot be interpolated']),
    ({'timing_map_rpm': []}, ["'timing_map_rpm'", '1 to 64']),
    ({'timing_map_rpm': [1000.0, math.nan, 5000.0, 7000.0]}, ["'timing_map_rpm[1]'", 'nan']),
    ({'intake_open_deg': [10.0, 'x', 9.0, 8.0]}, ["'intake_open_deg[1]'", "'x'"]),
]


@pytest.mark.parametrize('entries,words', BAD_MAPS, ids=[next(iter(e)) + str(i) for i, (e, _) in enumerate(BAD_MAPS)])
def test_invalid_timing_map_is_refused_naming_parameter_value_and_range(entries, words):
    with pytest.raises(ParameterError) as ei:
        validate_timing_map(dict(DEFAULT_MAP, **entries))
    for w in words:
        assert w in str(ei.value), (w, str(ei.value))
    core = EcuCore(1, 2)
    before = dict(core.map)
    with pytest.raises(ParameterError):
        core.set_timing_map(entries)
    assert core.map == before


def test_map_weights_interpolate_like_np_interp():
    assert map_weights(500.0, [1000.0, 3000.0]) == [(0, 1.0)]
    assert map_weights(9000.0, [1000.0, 3000.0]) == [(1, 1.0)]
    assert map_weights(2500.0, [1000.0, 3000.0, 5000.0]) == [(0, 0.25), (1, 0.75)]


def test_commands_are_sent_within_the_lead_for_the_targets_of_each_cylinder():
    """4 cylinders at constant speed: each valve gets one OPEN and one CLOSE per cycle, sent
    at most lead_time ahead, executed d_open (d_close) before the crank reaches the target,
    the targets offset by the firing order."""
    core = EcuCore(4, 2)
    eng = CoreEngine(core, rpm=3000)
    eng.run_cycles(3)
    w = rpm_to_rad_s(3000)
    for vid, v in core.valves.items():
        mine = [c for c in eng.commands if c.valve_id == vid]
        opens = [c for c in mine if c.command == Command.OPEN]
        closes = [c for c in mine if c.command == Command.CLOSE]
        assert 3 <= len(opens) <= 4 and 3 <= len(closes) <= 4, vid
        assert all(0.0 <= c.execution_time - c.stamp <= core.lead for c in mine)
        assert [c.sequence for c in mine] == list(range(1, len(mine) + 1))
        kind = v.kind
        assert v.target_open == pytest.approx((cylinder_offset(v.cylinder, 4)
                                               + math.radians(DEFAULT_MAP[f'{kind}_open_deg'][1])) % CYCLE)
        for a, b in zip(opens, opens[1:]):
            assert b.execution_time - a.execution_time == pytest.approx(CYCLE / w, abs=1e-4)
    # every actuation of every valve on target (the plants follow the schedule)
    late = [e for e in eng.events if e.cycle >= 1]
    assert len(late) >= 8
    assert all(abs(deg_err(e.opening_angle, e.target_opening_angle)) < 0.1 for e in late)


def test_closed_loop_corrects_the_delay_from_each_event():
    """A plant slower than the feed-forward (lower supply pressure, not known to the ECU):
    the first events are late; the loop moves d_open toward the measured delay by loop_gain
    per event and the timing error falls below 0.05 deg."""
    params = ValveParams(supply_pressure=12.5e6)
    eng = CoreEngine(rpm=3000, plants={v: PlantCore(v, params) for v in ('cyl1_intake1', 'cyl1_exhaust1')})
    v = eng.ecu.valves['cyl1_intake1']
    d0 = v.d_open
    eng.run_cycles(2)
    first = eng.events_of('cyl1_intake1')[0]
    measured = first.opening_time - first.open_command_time
    assert measured > 1.02 * d0
    assert abs(deg_err(first.opening_angle, first.target_opening_angle)) > 0.3
    assert len(eng.events_of('cyl1_intake1')) == 1
    assert v.d_open == pytest.approx(d0 + 0.8 * (measured - d0), rel=1e-9)
    eng.run_cycles(5)
    last = eng.events_of('cyl1_intake1')[-1]
    assert abs(deg_err(last.opening_angle, last.target_opening_angle)) < 0.05
    assert abs(deg_err(last.closing_angle, last.target_closing_angle)) < 0.05


def test_speed_step_to_7000_rpm_keeps_timing_within_1_deg_from_the_second_cycle():
    """3000 -> 7000 rpm in about one cycle (1e5 rpm/s): the targets follow the map, and the
    closing delay follows the time from OPEN to CLOSE (at 7000 rpm the exhaust is commanded
    CLOSE before it has settled at full lift, where the delay falls off)."""
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(3)
    c = eng.cycle
    eng.set_speed(7000, 1e5)
    eng.run_cycles(9)  # (the closed loop learns each event two ticks after its seating: take_events_due)
    after = [e for e in eng.events if e.cycle >= c + 2]
    assert len(after) >= 10
    for e in after:
        assert abs(deg_err(e.opening_angle, e.target_opening_angle)) < 1.0
        assert abs(deg_err(e.closing_angle, e.target_closing_angle)) < 1.0, e
    assert max(abs(deg_err(e.closing_angle, e.target_closing_angle)) for e in after[-4:]) < 0.05
    v = eng.ecu.valves['cyl1_exhaust1']
    assert v.close_delay0(3.2e-3) < v.close_delay0(10e-3) - 30e-6  # (what the table is for)


def test_a_speed_the_map_cannot_meet_is_a_named_error_raised_above_the_limit_and_cleared_below():
    """The crank set to 8000 rpm at run time (ramp 2e4 rpm/s): above the full-lift speed limit
    of the defaults (sweep.full_lift_speed_limit, which the CLI refuses a --rpm by) the ECU
    raises speed_beyond_map (ERROR, naming the speed and the limit) instead of mistiming
    silently; back at 3000 rpm it is cleared. Below the limit it is never raised."""
    from hvts_ros.sweep import full_lift_speed_limit
    top, kind, _ = full_lift_speed_limit(ValveParams(), DEFAULT_MAP, 9000.0)
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(2)
    eng.set_speed(8000, 2e4)
    first = None
    while eng.speed < rpm_to_rad_s(8000) - 1e-6:
        eng.step()
        if first is None and 'speed_beyond_map' in eng.ecu.faults:
            first = eng.speed * 60 / (2 * math.pi)
    assert first is not None and top < first <= top + 10.0 + 2e4 * eng.tick + 1e-6  # (one tick's speed step)
    (raised,) = [f for f in eng.faults if f.kind == 'speed_beyond_map' and f.message]
    assert raised.level == 2 and f'{top:.0f} rpm' in raised.message and kind in raised.message
    lvl, msg, values = eng.ecu.health()
    assert lvl == 2 and 'speed_beyond_map' in msg and dict(values)['faults_raised/speed_beyond_map'] == '1'
    eng.set_speed(3000, 2e4)
    eng.run_cycles(20)
    assert 'speed_beyond_map' not in eng.ecu.faults and eng.ecu.fault_counts['speed_beyond_map'] == 1


def test_open_loop_keeps_the_feed_forward():
    eng = CoreEngine(rpm=3000, closed_loop=False,
                     plants={v: PlantCore(v, ValveParams(supply_pressure=12.5e6)) for v in ('cyl1_intake1', 'cyl1_exhaust1')})
    d0 = eng.ecu.valves['cyl1_intake1'].d_open
    eng.run_cycles(3)
    assert eng.ecu.valves['cyl1_intake1'].d_open == d0


def test_feed_forward_from_the_plants_parameters():
    """set_valve_params: the nominal delays come from the plant's own parameters, and the
    first actuation is already on time."""
    params = ValveParams(supply_pressure=12.5e6)
    core = EcuCore(1, 2)
    for vid in core.valves:
        core.set_valve_params(vid, params)
    v = core.valves['cyl1_intake1']
    assert v.table is delay_table(params) and v.table.d_close[-1] != delay_table(None).d_close[-1]
    assert v.d_open0 == nominal_delays(params)[0] != nominal_delays(None)[0]
    eng = CoreEngine(core, plants={vid: PlantCore(vid, params) for vid in core.valves})
    eng.run_cycles(2)
    first = eng.events_of('cyl1_intake1')[0]
    assert abs(deg_err(first.opening_angle, first.target_opening_angle)) < 0.02


def test_partial_lift_is_learned_per_map_point_and_kept_across_small_target_changes():
    """intake_lift 4 mm: within 0.02 mm after 6 cycles, exhaust at full lift. A target moved
    by 0.2 mm shifts the learned HOLD delay along its slope (no new bisection) and is met
    within 0.1 mm on the next actuation."""
    eng = CoreEngine(rpm=3000, timing_map={'intake_lift': [4e-3] * 4})
    eng.run_cycles(6)
    intake = eng.events_of('cyl1_intake1')
    assert len(intake) >= 5 and all(e.target_lift == 4e-3 for e in intake)
    assert abs(intake[-1].peak_lift - 4e-3) < 0.02e-3
    assert abs(intake[-1].peak_lift - 4e-3) < abs(intake[0].peak_lift - 4e-3)
    assert all(e.peak_lift > 0.95 * 8e-3 for e in eng.events_of('cyl1_exhaust1'))
    v = eng.ecu.valves['cyl1_intake1']
    learned = v.hold_points[1].delay
    misses = ecu_mod.hold_delay.cache_info().misses
    eng.ecu.set_timing_map({'intake_lift': [4.2e-3] * 4})
    assert ecu_mod.hold_delay.cache_info().misses == misses  # kept, not re-bisected
    assert v.hold_points[1].delay == pytest.approx(learned + 0.2e-3 / v.hold_points[1].slope)
    t_change = eng.t
    eng.run_cycles(3)
    nxt = [e for e in eng.events_of('cyl1_intake1') if e.open_command_time > t_change + eng.ecu.lead]
    assert len(nxt) >= 2 and abs(nxt[0].peak_lift - 4.2e-3) < 0.05e-3, [e.peak_lift for e in nxt]
    assert abs(nxt[-1].peak_lift - 4.2e-3) < 0.01e-3


def test_partial_lift_target_is_interpolated_over_speed():
    """A lift map 3 mm at 1000 rpm and 4.5 mm at 5000 rpm: at 3000 rpm the target is 3.75 mm
    and the HOLD delay the mean of the two map points' (each found offline)."""
    m = dict(timing_map_rpm=[1000.0, 5000.0], intake_open_deg=[10.0, 10.0], intake_close_deg=[230.0, 230.0],
             exhaust_open_deg=[490.0, 490.0], exhaust_close_deg=[710.0, 710.0], intake_lift=[3e-3, 4.5e-3],
             exhaust_lift=[0.0, 0.0])
    eng = CoreEngine(rpm=3000, timing_map=m)
    eng.run_cycles(5)
    v = eng.ecu.valves['cyl1_intake1']
    assert v.target_lift == pytest.approx(3.75e-3)
    last = eng.events_of('cyl1_intake1')[-1]
    assert last.target_lift == pytest.approx(3.75e-3) and abs(last.peak_lift - 3.75e-3) < 0.05e-3


def test_timing_errors_are_a_bounded_window():
    eng = CoreEngine(rpm=7000)
    eng.run_cycles(HISTORY + 6)
    v = eng.ecu.valves['cyl1_intake1']
    assert len(eng.events_of('cyl1_intake1')) > HISTORY
    assert len(v.errors_deg) == HISTORY
    assert len(v.unanswered) <= 2 and len(v.sent) == SENT_KEPT


def test_events_are_correlated_by_their_sequences_not_their_float_times():
    """Every time of every event shifted by 0.1 us on its way to the ECU (the delays it
    measures unchanged, no time equal to a command's): each event still finds its OPEN,
    CLOSE and HOLD by sequence; partial lift is learned from the HOLD delay of its own
    actuation, the delays converge, no event is left unmatched or unanswered."""
    eng = CoreEngine(rpm=3000, timing_map={'intake_lift': [4e-3] * 4},
                     plants={v: PlantCore(v, ValveParams(supply_pressure=12.5e6, solenoid_force=76.0))
                             for v in ('cyl1_intake1', 'cyl1_exhaust1')})
    shift = 1e-7
    times = ('open_command_time', 'close_command_time', 'opening_time', 'closing_time', 'seating_time')
    eng.event_to_ecu = lambda e: dataclasses.replace(e, **{k: getattr(e, k) + shift for k in times})
    v = eng.ecu.valves['cyl1_intake1']
    offline = v.hold_points[1].delay
    eng.run_cycles(6)
    intake = eng.events_of('cyl1_intake1')
    assert len(intake) >= 5 and all(e.hold_sequence == e.open_sequence + 1 for e in intake)
    assert v.hold_points[1].delay != offline and v.bias_open > 0.0  # learned (the plant is slower)
    assert abs(intake[-1].peak_lift - 4e-3) < 0.02e-3 < abs(intake[0].peak_lift - 4e-3)
    last = eng.events_of('cyl1_exhaust1')[-1]
    assert abs(deg_err(last.opening_angle, last.target_opening_angle)) < 0.05
    assert eng.ecu.events_unmatched == eng.ecu.events_other_epoch == 0
    assert len(v.unanswered) <= 1 and not eng.ecu.faults


def test_an_event_of_another_epoch_or_an_unknown_sequence_is_counted_and_not_learned_from():
    """Events that would move the delays (1 ms late) but name another ECU's epoch, an OPEN
    never sent, or a sequence that was a CLOSE: each counted, none learned from, none
    answering the OPEN in wait; the real event then is."""
    eng = CoreEngine(rpm=3000)
    held = []
    eng.event_to_ecu = lambda e: held.append(e) or dataclasses.replace(e, valve_id='none')  # (not delivered)
    eng.run_cycles(2)
    core = eng.ecu
    e = next(x for x in held if x.valve_id == 'cyl1_intake1')
    v = core.valves[e.valve_id]
    late = dict(opening_time=e.opening_time + 1e-3, closing_time=e.closing_time + 1e-3)
    close_seq = next(c.sequence for c in eng.commands if c.valve_id == e.valve_id and c.command == Command.CLOSE)
    strays = [dataclasses.replace(e, ecu_epoch=core.epoch + 1, **late),
              dataclasses.replace(e, ecu_epoch=0, **late),
              dataclasses.replace(e, open_sequence=10**6, **late),
              dataclasses.replace(e, open_sequence=0, **late),
              dataclasses.replace(e, open_sequence=close_seq, **late)]
    before = (v.bias_open, v.bias_close, len(v.errors_deg), list(v.unanswered))
    for x in strays:
        assert core.on_event(x) == []
    assert (core.events_other_epoch, core.events_unmatched) == (2, 3)
    assert (v.bias_open, v.bias_close, len(v.errors_deg), list(v.unanswered)) == before
    values = dict(core.health()[2])
    assert (values['events_of_other_epoch'], values['events_unmatched']) == ('2', '3')
    core.on_event(dataclasses.replace(e, **late))
    assert v.bias_open > before[0] and len(v.errors_deg) == before[2] + 1
    assert e.open_sequence not in [s for s, _ in v.unanswered]


def _faults(eng):
    return {k: set(d) for k, d in eng.ecu.faults.items()}


def test_supply_pressure_loss_is_an_error_of_that_valve():
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(1)
    eng.plants['cyl1_intake1'].configure({'fault': 'supply_loss'})
    eng.run_cycles(3)
    assert _faults(eng) == {'supply_pressure_low': {'cyl1_intake1'}}
    assert 'MPa' in eng.ecu.faults['supply_pressure_low']['cyl1_intake1']
    assert eng.ecu.health()[0] == 2


def test_slow_spool_is_a_warning_and_the_loop_keeps_the_timing():
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(1)
    eng.plants['cyl1_exhaust1'].configure({'fault': 'slow_spool'})
    eng.run_cycles(5)
    assert _faults(eng) == {'slow_spool': {'cyl1_exhaust1'}}
    assert eng.ecu.health()[0] == 1
    last = eng.events_of('cyl1_exhaust1')[-1]
    assert abs(deg_err(last.opening_angle, last.target_opening_angle)) < 1.0


def test_stuck_spool_raises_no_valve_events():
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(1)
    eng.plants['cyl1_intake1'].configure({'fault': 'stuck_spool'})
    eng.run_cycles(4)
    assert _faults(eng) == {'no_valve_events': {'cyl1_intake1'}}
    assert eng.ecu.health()[0] == 2


def test_clash_risk_raised_and_cleared_with_the_map():
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(1)
    eng.ecu.set_timing_map({'exhaust_close_deg': [718.0] * 4})
    eng.run_cycles(3)
    assert _faults(eng) == {'clash_risk': {'cyl1_exhaust1'}}
    eng.ecu.set_timing_map({'exhaust_close_deg': [710.0] * 4})
    eng.run_cycles(3)
    assert _faults(eng) == {}
    assert [f.message is None for f in eng.faults if f.kind == 'clash_risk'] == [False, True]


def test_crank_signal_loss_closes_every_valve_stops_scheduling_and_recovers():
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(2)
    while not 60 < math.degrees(eng.angle) < 130:  # the intake valve open
        eng.step()
    eng.crank_signal = False
    n = len(eng.commands)
    for _ in range(int(MONITOR['crank_timeout_ticks'].default) + 1):
        eng.step()
    closes = eng.commands[n:]
    assert {c.valve_id for c in closes} == {'cyl1_intake1', 'cyl1_exhaust1'}
    assert all(c.command == Command.CLOSE for c in closes)
    assert _faults(eng) == {'crank_signal_lost': {'crank'}}
    n = len(eng.commands)
    eng.run_for(0.06)
    assert len(eng.commands) == n  # nothing scheduled while blind
    assert all(p.valve.state[S_Y] < 1e-4 for p in eng.plants.values())  # every valve seated
    eng.crank_signal = True
    eng.step()
    # (the exhaust OPEN sent just before the loss held the valve open over TDC until the
    # forced CLOSE: a true clash risk)
    assert set(_faults(eng)) <= {'clash_risk'}
    ev = len(eng.events)
    eng.run_cycles(3)
    assert len(eng.events) >= ev + 4


def test_crank_wall_timeout_is_longer_than_the_cranks_lockstep_timeout_and_ignores_own_pauses():
    """No crank state for crank_timeout_wall of wall time: crank_signal_lost and CLOSE for
    every valve. The default (5 s) exceeds crank_node's lockstep_timeout (3 s), for which a
    lockstep crank waits on a dead plant. A watchdog call after a long pause of the ECU's
    own process says nothing about the crank."""
    core = EcuCore(1, 2)
    assert core.mon['crank_timeout_wall'] > 3.0
    w = rpm_to_rad_s(3000)
    core.on_crank(0.0, 0.0, w, w, now=100.0)
    for now in (100.1, 101.0, 103.0, 103.1, 104.9):
        out = core.watchdog(now)
        assert out.commands == [] and not core.faults, now
    assert core.watchdog(110.0).commands == []  # a pause of 5.1 s: this process was stopped
    out = core.watchdog(110.1)
    assert {c.valve_id for c in out.commands} == set(core.valves)
    assert [f.kind for f in out.faults] == ['crank_signal_lost']
    assert core.on_crank(0.005, 0.1, w, w, now=110.2).faults[0].message is None  # back


def test_crank_wall_timeout_outlasts_a_longer_lockstep_wait_of_the_crank():
    core = EcuCore(1, 2)
    core.crank_wait = 10.0  # the crank's lockstep_timeout, as the adapter reads it
    w = rpm_to_rad_s(3000)
    core.on_crank(0.0, 0.0, w, w, now=0.0)
    for now in range(1, 12):  # past crank_timeout_wall (5 s), within the crank's wait + 1 s
        assert core.watchdog(float(now)).commands == [] and not core.faults, now
    assert {c.valve_id for c in core.watchdog(11.2).commands} == set(core.valves)
    assert 'limit 11 s' in core.faults['crank_signal_lost']['crank']


def test_lead_time_shorter_than_the_tick_is_refused():
    """lead_time 1 ms with a 5 ms tick: an execution time between two ticks would never be sent.
    Found at the first ticks: ERROR lead_time_short, scheduling with two ticks so that every
    valve is still commanded; once the tick is known, setting it is refused."""
    eng = CoreEngine(rpm=3000, lead_time=0.001)
    eng.run_cycles(3)
    assert 'lead_time_short' in eng.ecu.faults and eng.ecu.health()[0] == 2
    assert {e.valve_id for e in eng.events} == {'cyl1_intake1', 'cyl1_exhaust1'}
    assert len(eng.events_of('cyl1_intake1')) >= 2
    with pytest.raises(ParameterError, match="'lead_time'.*0.002.*crank tick"):
        eng.ecu.set_loop('lead_time', 0.002)
    eng.ecu.set_loop('lead_time', 0.025)
    eng.step()
    assert 'lead_time_short' not in eng.ecu.faults


def test_crank_state_far_ahead_is_refused_and_counted():
    core = EcuCore(1, 2)
    w = rpm_to_rad_s(3000)
    for k in range(4):
        core.on_crank(k * 0.005, k * 0.005 * w, w, w)
    out = core.on_crank(1e6, 0.0, w, w)
    assert out.commands == [] and core.crank_states_refused == 1 and 'crank_time_jump' in core.faults
    assert core.last_clock == pytest.approx(0.015)
    core.on_crank(0.02, 0.02 * w, w, w)
    assert core.last_clock == pytest.approx(0.02)


def test_a_stray_crank_state_behind_the_clock_is_refused_and_schedules_nothing():
    """A crank state far behind the running clock while it runs (a stray's, at another angle):
    refused and counted, no command from it and the schedule goes on; a restarted crank is
    followed (the old clock silent for 1 s, three states of the new one in a row)."""
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(2)
    w = rpm_to_rad_s(3000)
    n = len(eng.commands)
    for k in range(5):  # a burst of consistent ticks at another angle
        out = eng.ecu.on_crank(0.001 + 0.005 * k, 1.0 + 0.005 * k * w, w, w, now=eng.wall)
        assert out.commands == []
    assert eng.ecu.crank_states_refused == 5 and 'crank_time_jump' in eng.ecu.faults
    assert eng.ecu.last_clock == pytest.approx(eng.t - eng.tick)
    c = eng.cycle
    eng.run_cycles(2)
    assert len(eng.commands) > n and {e.cycle for e in eng.events} >= {c, c + 1}
    assert all(abs(math.degrees(e.closing_angle - e.target_closing_angle)) < 1.0 for e in eng.events
               if e.cycle >= c)
    # a restart: three states of the new clock after 1 s of silence, the third one is a new run
    later = eng.wall + 1.0
    for k in range(3):
        eng.ecu.on_crank(0.005 * k, 0.005 * k * w, w, w, now=later)
    assert eng.ecu.crank_states_refused == 7 and eng.ecu.last_clock == pytest.approx(0.010)


def test_a_crank_restarted_at_zero_is_a_new_run():
    """The clock going back (the crank restarted: no crank state for a second of wall time,
    then the new clock from 0): the schedule starts over instead of waiting for the new
    clock to pass the old one."""
    eng = CoreEngine(rpm=3000)
    eng.run_cycles(3)
    eng.k, eng.angle, eng.cycle = 0, 0.0, 0
    eng.wall += 1.0
    for p in eng.plants.values():
        p.valve.reset()
    n = len(eng.events)
    sent = {vid: v.seq for vid, v in eng.ecu.valves.items()}
    assert set(eng.ecu.sent_before_run.values()) == {0} and min(sent.values()) > 0
    eng.run_cycles(2)
    assert len(eng.events) >= n + 2
    # the commands sent before the new run (EcuProgress commands_before_run: a plant that joins at
    # the new run's t = 0 need not hear them)
    assert eng.ecu.sent_before_run == sent


def test_each_command_carries_the_epoch_and_a_per_valve_sequence():
    a, b = EcuCore(1, 2, epoch=5), EcuCore(1, 2)
    assert b.epoch > 10**18  # ns since the Unix epoch
    eng = CoreEngine(a)
    eng.run_cycles(1)
    assert {c.ecu_epoch for c in eng.commands} == {5}


def test_monitor_and_loop_settings_are_range_checked():
    core = EcuCore(1, 2)
    with pytest.raises(ParameterError, match="'slow_spool_factor'.*0.5"):
        core.set_monitor('slow_spool_factor', 0.5)
    with pytest.raises(ParameterError, match="'loop_gain'.*nan"):
        core.check_loop('loop_gain', math.nan)
    core.check_loop('loop_gain', 0.5)
    assert core.gain == 0.8
    with pytest.raises(ParameterError, match="'cylinders'"):
        EcuCore(0, 2)


def test_a_second_plant_for_a_valve_is_an_error_and_its_events_are_not_used():
    """Two plants for cyl1_intake1 (each answers the same commands): duplicate_valve_events
    (ERROR), the loop keeps the delays of one; it clears once the second plant is gone."""
    eng = CoreEngine(rpm=3000)
    twin = PlantCore('cyl1_intake1')
    real_deliver = eng.deliver

    def deliver(out):
        real_deliver(out)
        for c in out.commands:
            if c.valve_id == 'cyl1_intake1':
                twin.on_command(c, c.stamp)
    eng.deliver = deliver
    real_step = eng.step

    def step():
        real_step()
        for e in twin.on_crank((eng.k - 1) * eng.tick, eng.angle, eng.speed, eng.setpoint).events:
            eng.faults += eng.ecu.on_event(e)
    eng.step = step
    eng.run_cycles(3)
    assert _faults(eng) == {'duplicate_valve_events': {'cyl1_intake1'}} and eng.ecu.health()[0] == 2
    eng.step = real_step
    eng.run_cycles(6)
    assert _faults(eng) == {}


def test_an_ecu_left_behind_by_the_clock_follows_it_again():
    """Crank states far ahead while the ECU's own clock is silent (left out of a lockstep while
    it lagged, its process stalled for a second): the third in a row is a clock that ran on
    without the ECU, followed, and the ECU schedules again instead of refusing every later
    state; while the running clock sends, a burst far ahead is refused."""
    core = EcuCore(cylinders=1, valves_per_cylinder=2)
    w = 2 * math.pi * 50.0
    for k in range(10):
        core.on_crank(k * 0.005, (k * 0.005 * w) % (4 * math.pi), w, w, now=k * 0.005)
    for k in range(5):  # a stray's burst, the running clock alive
        assert core.on_crank(3.0 + 0.005 * k, 0.0, w, w, now=0.05 + 0.01 * k).commands == []
    assert core.crank_states_refused == 5 and core.last_clock == pytest.approx(0.045)
    core.on_crank(0.05, (0.05 * w) % (4 * math.pi), w, w, now=0.1)  # the running clock again
    sent = []
    for k in range(1, 40):
        t = 5.0 + k * 0.005
        sent += core.on_crank(t, ((t - 5.0) * w) % (4 * math.pi), w, w, now=1.5 + 0.005 * k).commands
    assert core.crank_states_refused == 7 and sent and min(c.execution_time for c in sent) > 5.0


def test_a_crank_cycle_at_the_uint64_limit_wraps_and_a_cycle_out_of_range_is_refused():
    """A crank state with cycle 2^64-1: the commands for the next cycle carry cycle 0 (the
    count wraps as the uint64 field does; 2^64 killed the ECU with OverflowError when
    published); a cycle outside [0, 2^64-1] is refused and counted."""
    eng = CoreEngine(rpm=3000)
    eng.cycle = 2**64 - 1
    eng.run_cycles(1)
    cycles = {c.cycle for c in eng.commands}
    assert cycles and all(0 <= c <= 2**64 - 1 for c in cycles) and 0 in cycles
    core = EcuCore(1, 2)
    w = 2 * math.pi * 50.0
    for bad in (2**64, -1, 1.5):
        assert core.on_crank(0.0, 0.0, w, w, bad).commands == []
    assert core.crank_states_refused == 3


ACCEPTED_CHANGES = [{'intake_lift': [4e-3] * 4}, {'exhaust_open_deg': [500.0, 490.0, 480.0, 470.0]},
                    {'loop_gain': 0.5}, {'slow_spool_factor': 2.0}, {'closed_loop': False},
                    {'intake_lift': (3e-3, 3e-3, 3e-3, 3e-3)}, {'use_sim_time': True}]
REFUSED_CHANGES = [({'intake_lift': [0.01] * 4}, "'intake_lift[0]'", '0.01'),
                   ({'intake_lift': [4e-3] * 4, 'loop_gain': math.nan}, "'loop_gain'", 'nan'),
                   ({'intake_close_deg': [5.0] * 4}, "'intake_close_deg[0]'", '5.0'),
                   ({'closed_loop': 'yes'}, "'closed_loop'", 'yes')]


@pytest.mark.parametrize('changes', ACCEPTED_CHANGES, ids=[next(iter(c)) for c in ACCEPTED_CHANGES])
def test_what_the_parameter_check_accepts_the_apply_makes(changes):
    core = EcuCore(1, 2)
    core.configure(changes, apply=False)
    core.configure(changes)
    for k, v in changes.items():
        if k in DEFAULT_MAP:
            assert core.map[k] == list(v)
    assert core.gain == changes.get('loop_gain', 0.8) and core.closed_loop == changes.get('closed_loop', True)


@pytest.mark.parametrize('changes, name, value', REFUSED_CHANGES, ids=[n for _, n, _ in REFUSED_CHANGES])
def test_a_run_time_change_beyond_reach_is_refused_by_the_check_and_changes_nothing(changes, name, value):
    """intake_lift = [0.01] * 4 lies inside the declared range but beyond the reach of the
    HOLD branch (4.68 mm): refused by the check (it passed it, and the apply raised and ended
    the ECU), naming the parameter, the value and the reach; nothing changes."""
    core = EcuCore(1, 2)
    before = (dict(core.map), core.gain, core.closed_loop, dict(core.mon))
    for apply in (False, True):
        with pytest.raises(ParameterError) as ei:
            core.configure(changes, apply=apply)
        assert name in str(ei.value) and value in str(ei.value)
        assert (core.map, core.gain, core.closed_loop, core.mon) == before


def test_events_with_times_out_of_reach_are_refused_and_the_held_events_are_bounded():
    """100000 events seated at +inf (or NaN, or far after the clock) are refused at the
    boundary, none held; valid events are held at most EVENTS_HELD per valve and handed on
    in the order of their seating times."""
    from hvts_ros.schema import ValveEventData
    core = EcuCore(1, 2)
    w = 2 * math.pi * 50.0
    core.on_crank(1.0, 0.0, w, w)
    ev = ValveEventData(valve_id='cyl1_intake1', opening_time=0.9, closing_time=0.95)
    for t in (math.inf, math.nan, -math.inf, 1e9) * 25000:
        assert not core.hold_event(dataclasses.replace(ev, seating_time=t))
    assert core.events_refused == 100000 and not any(core.events_held.values())
    assert not core.hold_event(dataclasses.replace(ev, valve_id='cyl9_intake1', seating_time=0.96))
    for k in range(ecu_mod.EVENTS_HELD + 10):
        assert core.hold_event(dataclasses.replace(ev, seating_time=0.5 + 1e-3 * (ecu_mod.EVENTS_HELD + 10 - k)))
    assert len(core.events_held['cyl1_intake1']) == ecu_mod.EVENTS_HELD and core.events_dropped == 10
    assert core.hold_event(dataclasses.replace(ev, valve_id='cyl1_exhaust1', seating_time=0.6001))
    seen = []
    core.on_event = lambda e: seen.append((e.seating_time, e.valve_id)) or []
    core.take_events(0.6)
    assert seen == sorted(seen) and len(seen) == ecu_mod.EVENTS_HELD
    core.take_events(math.inf)
    assert seen[-1] == (0.6001, 'cyl1_exhaust1') and not any(core.events_held.values())
    assert dict(core.health()[2])['events_refused'] == '100001'


def test_an_event_reaches_the_closed_loop_two_ticks_after_its_seating_or_at_a_new_run():
    """The hand-over rule of every hosting (EcuCore.take_events_due): at the crank state of t the
    held events that seated at or before t - 2 ticks go on, in the order of their seating; a
    crank state behind the previous one (a new run) takes every event held."""
    from hvts_ros.schema import ValveEventData
    core = EcuCore(1, 2)
    tick = core.tick = 0.005
    w = 2 * math.pi * 50.0
    core.on_crank(1.0, 0.0, w, w)
    seen = []
    core.on_event = lambda e: seen.append((e.seating_time, e.valve_id)) or []
    ev = ValveEventData(valve_id='cyl1_intake1', opening_time=0.9, closing_time=0.95)
    for vid, ts in (('cyl1_intake1', 0.9921), ('cyl1_exhaust1', 0.9901), ('cyl1_intake1', 0.9971)):
        assert core.hold_event(dataclasses.replace(ev, valve_id=vid, seating_time=ts))
    assert core.take_events_due(1.0, 1.0 - tick) == [] and seen == []  # none seated by 0.990
    core.take_events_due(1.0 + tick, 1.0)   # cut 0.995: the two before it, in seating order
    assert seen == [(0.9901, 'cyl1_exhaust1'), (0.9921, 'cyl1_intake1')]
    core.take_events_due(1.0 + 1.5 * tick, 1.0 + tick)  # cut 0.9975: the third
    assert seen[-1] == (0.9971, 'cyl1_intake1') and not any(core.events_held.values())
    assert core.hold_event(dataclasses.replace(ev, seating_time=1.0))
    core.take_events_due(0.005, 1.0 + 1.5 * tick)  # the clock went back: a new run takes them all
    assert seen[-1] == (1.0, 'cyl1_intake1') and not any(core.events_held.values())


def test_the_event_inbox_hands_over_what_its_rule_says_under_floods_and_drops():
    """EventInbox against its rule applied by a plain list here: random events of three valves
    (seating times out of the order they came, repeats, floods that overrun EVENTS_HELD) and
    random cuts; each take gives the events held that seated by the cut, ordered by seating
    time, valve id, then arrival, the oldest of a valve dropped past EVENTS_HELD. A flood of one
    valve while nothing is taken leaves the heap bounded."""
    import random
    from types import SimpleNamespace
    from hvts_ros.ecu.events import EVENTS_HELD, EventInbox
    rnd = random.Random(3)
    vids = ['cyl1_intake1', 'cyl1_exhaust1', 'cyl2_intake1']
    for trial in range(40):
        box, ref, n, dropped = EventInbox(vids), [], 0, 0
        for _ in range(rnd.randint(1, 30)):
            for _ in range(rnd.choice((0, 1, 3, 10, 150))):
                vid = rnd.choice(vids)
                e = SimpleNamespace(valve_id=vid, seating_time=round(rnd.uniform(0.0, 1.0), 2))
                assert box.hold(e, math.inf, 1.0)
                n += 1
                ref.append((n, e))
                mine = [x for x in ref if x[1].valve_id == vid]
                if len(mine) > EVENTS_HELD:
                    ref.remove(mine[0])
                    dropped += 1
            cut = rnd.choice((rnd.uniform(0.0, 1.0), math.inf, -1.0))
            want = sorted((x for x in ref if x[1].seating_time <= cut),
                          key=lambda x: (x[1].seating_time, x[1].valve_id, x[0]))
            ref = [x for x in ref if x[1].seating_time > cut]
            assert box.take(cut) == [e for _, e in want], trial
            assert box.dropped == dropped
            assert {v: list(q) for v, q in box.held.items()} == \
                {v: [e for _, e in ref if e.valve_id == v] for v in vids}, trial
    box = EventInbox(vids)
    for k in range(20000):
        box.hold(SimpleNamespace(valve_id='cyl1_intake1', seating_time=1.0 - k * 1e-5), math.inf, 1.0)
    assert len(box._heap) <= 2 * EVENTS_HELD + 64 and box.dropped == 20000 - EVENTS_HELD
    assert [e.seating_time for e in box.take(math.inf)] == sorted(1.0 - k * 1e-5 for k in range(20000 - EVENTS_HELD, 20000))
