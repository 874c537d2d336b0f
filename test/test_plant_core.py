"""PlantCore without DDS: command validation and ordering, the command stream's sender,
join, events, batches, safe state, the solenoid-driver watchdog, implausible crank
states, run-time configuration."""
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from hvts_ros.engine import parse_valve_id
from hvts_ros.model.equations import S_Y
from hvts_ros.model.params import ParameterError, ValveParams
from hvts_ros.model.simulate import simulate
from hvts_ros.plant import SETTINGS, PlantCore
from hvts_ros.schema import ERROR, OK, WARN, Command

pytestmark = pytest.mark.unit

OPEN, CLOSE, HOLD = Command.OPEN, Command.CLOSE, Command.HOLD
EPOCH = 1_700_000_000 * 10**9
W = 2 * math.pi * 50.0  # 3000 rpm [rad/s]


def cmd(command, t, seq, vid='cyl1_intake1', epoch=EPOCH, lift=0.0, target=0.0, cycle=0):
    return SimpleNamespace(valve_id=vid, command=command, execution_time=t, sequence=seq, ecu_epoch=epoch,
                           target_lift=lift, target_angle=target, cycle=cycle)


def joined(vid='cyl1_intake1', **kw):
    p = PlantCore(vid, **kw)
    assert p.on_crank(0.0, 0.0, W, W).joined
    return p


def run(p, t_end, tick=0.005):
    """Crank states every tick up to t_end; returns the events."""
    events = []
    t = p.valve.t
    while t < t_end - 1e-12:
        t = min(t + tick, t_end)
        events += p.on_crank(t, (W * t) % (4 * math.pi), W, W).events
    return events


@pytest.mark.parametrize('vid', ['cyl1_intake9', 'cyl1_intake1 ', 'cyl1_intake+1', ' cyl1_intake1', 'cyl0_intake1',
                                 'cyl17_exhaust1', 'cyl1_exhaust0', 'cyl1_piston1', 'cyl01_intake1', ''])
def test_malformed_valve_ids_are_refused_naming_the_parameter(vid):
    with pytest.raises(ParameterError, match="'valve_id'"):
        parse_valve_id(vid)
    with pytest.raises(ParameterError):
        PlantCore(vid)


def test_every_bad_command_is_refused_by_reason_and_the_plant_runs_on():
    p = joined()
    run(p, 0.01)
    assert p.on_command(cmd(OPEN, 0.02, 1)) is None
    bad = [(cmd(OPEN, 0.02, 2, vid='cyl2_intake1'), 'unknown_valve'),
           (cmd(OPEN, 0.02, 2, vid='bogus'), 'unknown_valve'),
           (cmd(OPEN, 0.02, 2, vid='cyl1_intake9'), 'unknown_valve'),
           (cmd(OPEN, 0.02, 2, vid='cyl1_intake1 '), 'unknown_valve'),
           (cmd(OPEN, math.nan, 2), 'nonfinite_time'), (cmd(OPEN, math.inf, 2), 'nonfinite_time'),
           (cmd(OPEN, -math.inf, 2), 'nonfinite_time'), (cmd(7, 0.02, 2), 'unknown_command'),
           (cmd(OPEN, 0.02, 2, lift=math.nan), 'bad_target_lift'), (cmd(OPEN, 0.02, 2, lift=-1.0), 'bad_target_lift'),
           (cmd(OPEN, 0.02, 2, lift=math.inf), 'bad_target_lift'), (cmd(OPEN, 0.02, 2, lift=0.5e-3), 'bad_target_lift'),
           (cmd(OPEN, 0.02, 2, epoch=EPOCH - 1), 'stale_sender'),
           (cmd(OPEN, 0.02, 2, epoch=2**64 - 1), 'bad_sender'),
           (cmd(CLOSE, 0.02, 1), 'out_of_order'), (cmd(OPEN, 0.02, 2**64 - 1), 'sequence_jump'),
           (cmd(OPEN, 1e6, 2), 'too_far_ahead')]
    for c, reason in bad:
        assert p.on_command(c) == reason, (c, reason)
    # another valve's of this cylinder (on the cylinder's topic): its plant's, not refused, not counted
    received = p.commands_received
    for vid in ('cyl1_intake2', 'cyl1_exhaust1', 'cyl1_exhaust2'):
        assert p.on_command(cmd(OPEN, 0.02, 2, vid=vid)) == 'other_valve'
    assert p.commands_received == received
    expected = {}
    for _, r in bad:
        expected[r] = expected.get(r, 0) + 1
    assert {k: v for k, v in p.rejected_by.items() if v} == expected
    assert p.rejected == len(bad) and p.health()[0] == WARN and 'rejected' in p.health()[1]
    assert p.on_command(cmd(CLOSE, 0.03, 2)) is None  # the stream goes on
    events = run(p, 0.05)
    assert len(events) == 1 and events[0].peak_lift > 7.5e-3


def test_a_stray_sequence_number_cannot_lock_the_valve_out_and_a_restarted_ecu_takes_over():
    """A stray CLOSE with sequence 2^64-1 in the ECU's epoch is refused (the old rule, 'greater
    than the last accepted', would have made every later real command out_of_order); a
    restarted ECU (later epoch) starting again at sequence 1 takes the valve over, and the
    old epoch is refused from then on."""
    p = joined()
    assert p.on_command(cmd(OPEN, 0.01, 1)) is None
    assert p.on_command(cmd(CLOSE, 0.011, 2**64 - 1)) == 'sequence_jump'
    assert p.on_command(cmd(CLOSE, 0.02, 2)) is None
    run(p, 0.05)
    assert p.on_command(cmd(OPEN, 0.06, 1, epoch=EPOCH + 10**9)) is None  # the restarted ECU
    assert p.takeovers == 1 and p.epoch == EPOCH + 10**9
    assert p.on_command(cmd(CLOSE, 0.065, 3)) == 'stale_sender'
    assert p.on_command(cmd(CLOSE, 0.07, 2, epoch=EPOCH + 10**9)) is None
    assert len(run(p, 0.1)) == 1


def test_commands_that_come_behind_later_ones_are_not_lost_and_take_their_place_in_time():
    """The stream's commands 2 and 3 come after 4 (a reader that matched late delivers them
    behind, or only the history reader has them): counted lost at 4, then taken off that count
    and applied at their times, so that the valve makes both actuations; a second copy of one
    is a duplicate, not out_of_order; one whose time passed after a later command took effect
    is superseded (a missed deadline, not applied)."""
    p = joined()
    assert p.on_command(cmd(OPEN, 0.001, 1)) is None
    assert p.on_command(cmd(CLOSE, 0.005, 2 + 2)) is None  # 2 and 3 not yet come
    assert p.lost_commands == 2
    events = run(p, 0.01)
    assert p.on_command(cmd(OPEN, 0.015, 2)) is None
    assert p.on_history(cmd(CLOSE, 0.019, 3), 0.009) is None  # through the history reader
    assert p.on_history(cmd(CLOSE, 0.019, 3), 0.009) == 'duplicate'
    assert p.lost_commands == 0 and p.rejected == 0 and p.commands_received == 4
    assert p.on_command(cmd(CLOSE, 0.019, 3)) == 'duplicate' and p.rejected == 0
    events += run(p, 0.04)
    assert [round(e.open_command_time, 6) for e in events] == [0.001, 0.015]
    assert [e.open_sequence for e in events] == [1, 2]
    assert p.missed == 0
    # 6 and 7 lost at 8; 7 comes after its time, behind 8, which has taken effect: not applied
    assert p.on_command(cmd(OPEN, 0.041, 5)) is None
    assert p.on_command(cmd(CLOSE, 0.046, 8)) is None
    run(p, 0.05)
    assert p.on_command(cmd(OPEN, 0.044, 7)) == 'superseded'
    assert p.missed == 1 and p.lost_commands == 1 and p.rejected == 0
    # one actuation, of 5 and 8: the late OPEN did not open the valve again after its CLOSE
    assert [(e.open_sequence, e.close_sequence) for e in run(p, 0.1)] == [(5, 8)]


def test_a_command_is_taken_from_whichever_reader_brings_it_first_and_counted_once():
    """The history reader brings the ECU's next command before the live reader, which a late
    match holds back: it is applied on time, and its live copy is a duplicate, counted once; a
    different command under a number already heard is refused (out_of_order), not dropped as a
    duplicate."""
    p = joined()
    assert p.on_command(cmd(OPEN, 0.001, 1)) is None
    assert p.on_history(cmd(CLOSE, 0.005, 2), 0.0) is None  # first through the history reader
    events = run(p, 0.01)
    assert p.on_command(cmd(CLOSE, 0.005, 2)) == 'duplicate'  # the live copy, after its time
    assert p.missed == 0 and p.rejected == 0 and p.commands_received == 2
    assert [(e.open_sequence, e.close_sequence) for e in events + run(p, 0.03)] == [(1, 2)]
    assert p.on_command(cmd(OPEN, 0.04, 2)) == 'out_of_order'  # not the command heard as 2
    assert p.rejected == 1 and p.commands_received == 3


def test_a_flood_of_another_stream_cannot_make_the_ecus_second_copies_count_twice():
    """5000 commands of a stray stream between the live copy of the ECU's command and its copy
    through the history reader: that copy is still known as a duplicate, counted once."""
    p = joined()
    assert p.on_command(cmd(OPEN, 0.001, 1)) is None
    for i in range(5000):
        p.on_command(cmd(CLOSE, 0.002, i + 1, epoch=EPOCH - 1))  # (older: stale_sender)
    assert p.on_history(cmd(OPEN, 0.001, 1), 0.0) == 'duplicate'
    assert p.commands_received == 5001 and p.rejected_by['stale_sender'] == 5000


def test_commands_are_applied_at_their_execution_times_between_ticks():
    """An OPEN at 1 ms and a CLOSE 4 ms later, ticks of 5 ms: the event equals the offline
    run's (commands applied inside the step sequence, not at ticks)."""
    p = joined()
    p.on_command(cmd(OPEN, 1e-3, 1, target=0.5))
    p.on_command(cmd(CLOSE, 5e-3, 2, target=4.0, cycle=0))
    (e,) = run(p, 0.02)
    ref = simulate(ValveParams(), duration=0.02, open_at=1e-3, switching_time=4e-3).events[0]
    assert e.opening_time == pytest.approx(ref['t_open'], abs=1e-9)
    assert e.closing_time == pytest.approx(ref['t_close'], abs=1e-9)
    assert (e.open_command_time, e.close_command_time) == (1e-3, 5e-3)
    assert (e.target_opening_angle, e.target_closing_angle) == (0.5, 4.0)
    assert e.target_lift == ValveParams().valve_stroke  # full lift
    assert e.opening_angle == pytest.approx(W * e.opening_time, rel=1e-12)
    assert e.min_supply_pressure < ValveParams().supply_pressure


def test_an_events_min_supply_pressure_is_the_lowest_sample_since_the_last_event_and_memory_stays_bounded():
    """min_supply_pressure: the lowest p_s of every sample since the previous event (the sample
    blocks are kept until an event, folded every SUPPLY_FOLD ticks: bounded for a valve that never
    actuates); the second event counts only the samples after the first."""
    from hvts_ros.model.integrator import C_PS
    from hvts_ros.plant import SUPPLY_FOLD
    p = joined()
    t_open = [0.5, 1.5]  # 100 and 300 ticks in: more than SUPPLY_FOLD blocks before each
    blocks, events, t = [], [], 0.0
    while t < 2.0 - 1e-12:
        for i, t_o in enumerate(t_open):  # each pair sent 20 ms ahead
            if abs(t - (t_o - 0.02)) < 1e-9:
                assert p.on_command(cmd(OPEN, t_o, 2 * i + 1), t) is None
                assert p.on_command(cmd(CLOSE, t_o + 4e-3, 2 * i + 2), t) is None
        t = round(t + 0.005, 9)
        tick = p.on_crank(t, (W * t) % (4 * math.pi), W, W)
        assert len(p._since_event) < SUPPLY_FOLD
        if tick.batch is not None:
            blocks.append(tick.batch.samples)
        for e in tick.events:
            events.append((e, sum(len(b) for b in blocks) + sum(len(b) for b in p.pending)))
    last = p.take_batch()
    every = np.concatenate(blocks + ([last.samples] if last is not None else []))
    (e1, n1), (e2, n2) = events
    assert e1.min_supply_pressure == every[:n1, C_PS].min()
    assert e2.min_supply_pressure == every[n1:n2, C_PS].min()
    assert e2.min_supply_pressure < ValveParams().supply_pressure


def test_a_command_whose_time_has_passed_is_applied_at_once_as_a_missed_deadline():
    p = joined()
    run(p, 0.01)
    assert p.on_command(cmd(OPEN, 0.002, 1)) is None
    assert p.missed == 1 and p.commands_applied == 1
    p.on_command(cmd(CLOSE, 0.016, 2))
    (e,) = run(p, 0.04)
    # the event gives the time the OPEN took effect, so that the ECU learns the hydraulic
    # delay from it and not the message's lateness (it learnt 8 ms and opened 60 deg early)
    assert e.open_command_time == pytest.approx(0.01, abs=1e-12)
    assert 1.3e-3 < e.opening_time - e.open_command_time < 1.7e-3


def test_an_event_names_the_commands_that_moved_the_valve_not_the_next_cycles_open():
    """At 7000 rpm the next OPEN is heard before the valve seats: the event still names the
    OPEN and CLOSE in force at its lift-off and closing."""
    p = joined()
    p.on_command(cmd(OPEN, 1e-3, 1, target=1.0, cycle=3))
    p.on_command(cmd(CLOSE, 5e-3, 2, target=2.0, cycle=3))
    p.on_command(cmd(OPEN, 9e-3, 3, target=3.0, cycle=4))
    events = run(p, 0.008)
    p.on_command(cmd(CLOSE, 13e-3, 4, target=4.0, cycle=4))
    events += run(p, 0.03)
    assert [(e.cycle, e.open_command_time, e.close_command_time) for e in events] == [(3, 1e-3, 5e-3), (4, 9e-3, 13e-3)]
    # and names them as the ECU numbered them (the ECU correlates by these, not by the times)
    assert [(e.ecu_epoch, e.open_sequence, e.close_sequence, e.hold_sequence) for e in events] == [
        (EPOCH, 1, 2, 0), (EPOCH, 3, 4, 0)]


def test_partial_lift_target_is_reported_and_hold_stops_the_valve():
    p = joined()
    p.on_command(cmd(OPEN, 1e-3, 1, lift=4e-3))
    p.on_command(cmd(HOLD, 2.3e-3, 2, lift=4e-3))
    p.on_command(cmd(CLOSE, 8e-3, 3))
    (e,) = run(p, 0.03)
    assert e.target_lift == 4e-3 and 2e-3 < e.peak_lift < 6e-3
    assert (e.ecu_epoch, e.open_sequence, e.hold_sequence, e.close_sequence) == (EPOCH, 1, 2, 3)


def test_cavitation_excursions_are_counted_in_the_plants_diagnostics():
    """A HOLD at partial lift pulls chamber A below cavitation_pressure (the samples show it): the
    event counts it (ValveEvent cavitation_count) and so do the diagnostics; a plain actuation
    does not."""
    from hvts_ros.model.integrator import C_PA, C_PB
    p = joined()
    p.on_command(cmd(OPEN, 1e-3, 1))
    p.on_command(cmd(CLOSE, 4.5e-3, 2))
    (e,) = run(p, 0.02)
    assert e.cavitation_count == 0 and dict(p.health()[2])['cavitation_excursions'] == '0'
    b = p.take_batch()
    assert np.minimum(b.samples[:, C_PA], b.samples[:, C_PB]).min() > p.params.cavitation_pressure
    p.on_command(cmd(OPEN, 21e-3, 3, lift=4e-3))
    p.on_command(cmd(HOLD, 22.5e-3, 4, lift=4e-3))
    p.on_command(cmd(CLOSE, 24.5e-3, 5))
    (e,) = run(p, 0.04)
    b = p.take_batch()
    assert np.minimum(b.samples[:, C_PA], b.samples[:, C_PB]).min() < p.params.cavitation_pressure
    values = dict(p.health()[2])
    assert e.cavitation_count >= 1 and int(values['cavitation_excursions']) == e.cavitation_count
    assert values['actuations_with_cavitation'] == '1'


def test_an_event_names_no_command_it_did_not_answer():
    """A late OPEN is named with the sequence it came with; an actuation ended by the driver
    watchdog names no CLOSE (0: the ECU's last CLOSE lay before this OPEN); after a takeover
    the new epoch's commands are named with the new epoch."""
    p = joined(driver_watchdog=0.02)
    run(p, 0.01)
    assert p.on_command(cmd(CLOSE, 0.012, 5)) is None
    assert p.on_command(cmd(OPEN, 0.002, 6)) is None and p.missed == 1  # late: applied at 0.01
    (e,) = run(p, 0.06)  # the CLOSE at 12 ms ends it
    assert (e.open_sequence, e.close_sequence, e.open_command_time) == (6, 5, pytest.approx(0.01))
    assert p.on_command(cmd(OPEN, 0.065, 7)) is None  # no CLOSE follows: the watchdog closes at 85 ms
    (e,) = run(p, 0.12)
    assert p.watchdog_closes == 1
    assert (e.open_sequence, e.close_sequence, e.hold_sequence) == (7, 0, 0) and math.isnan(e.close_command_time)
    later = EPOCH + 10**9
    assert p.on_command(cmd(OPEN, 0.125, 1, epoch=later)) is None
    assert p.on_command(cmd(CLOSE, 0.13, 2, epoch=later)) is None
    (e,) = run(p, 0.16)
    assert (e.ecu_epoch, e.open_sequence, e.close_sequence) == (later, 1, 2)


def test_join_at_t0_replays_the_commands_heard_before():
    p = PlantCore('cyl1_intake1')
    assert p.on_command(cmd(OPEN, 1e-3, 1), stamp=0.0) == 'before_join'
    tick = p.on_crank(0.0, gate='state topic 0 of 1 subscriptions')
    assert not tick.joined and 'waiting to join until its topics are heard' in tick.logs[0].text
    assert p.on_crank(0.0).joined
    assert p.commands_applied == 1


def test_join_of_a_running_clock_waits_for_the_streams_and_starts_one_tick_back():
    p = PlantCore('cyl1_intake1')
    assert not p.on_crank(1.0, 0.0, W, W).joined  # one tick seen: the tick length unknown
    p.on_command(cmd(OPEN, 0.9, 40), stamp=0.88)   # an old backlog: not for us
    assert not p.on_crank(1.005, 0.0, W, W).joined  # command stream behind the crank
    p.on_command(cmd(OPEN, 1.012, 41), stamp=1.005)
    tick = p.on_crank(1.01, 0.0, W, W)
    assert tick.joined and p.t_join == pytest.approx(1.005) and 'joined the running clock' in tick.logs[-1].text
    assert p.ignored_before_join == 1 and p.commands_applied == 1
    assert p.on_command(cmd(CLOSE, 1.0, 42)) == 'ignored_before_join'
    assert tick.status.sim_time == pytest.approx(1.01)


def test_a_restarted_plant_joins_on_the_history_readers_commands_when_the_live_reader_holds_back():
    """A reader matched late can hold the live commands back; the same commands through the
    history reader show that the command stream has caught up with the clock."""
    p = PlantCore('cyl1_intake1')
    assert not p.on_crank(1.0, 0.0, W, W).joined
    assert not p.on_crank(1.005, 0.0, W, W).joined  # nothing heard yet
    p.on_history(cmd(OPEN, 1.012, 41), stamp=1.005)
    assert p.on_crank(1.01, 0.0, W, W).joined and p.commands_applied == 1
    assert p.on_command(cmd(OPEN, 1.012, 41), stamp=1.005) == 'duplicate'


def test_numerical_guard_puts_the_valve_in_its_safe_state():
    p = joined()
    p.on_command(cmd(OPEN, 1e-3, 1))
    run(p, 0.005)
    p.configure({'fault': 'nonfinite_state'})
    tick = p.on_crank(0.01, 0.0, W, W)
    assert tick.alarm and 'numerical guard' in p.fault and p.health()[0] == ERROR
    assert tick.status.level == ERROR
    assert np.isfinite(p.valve.state).all() and p.valve.state[S_Y] < 1e-6
    assert p.on_command(cmd(OPEN, 0.02, 2)) == 'valve_fault'
    assert p.on_command(cmd(CLOSE, 0.02, 3)) is None
    run(p, 0.05)
    assert p.valve.t == pytest.approx(0.05, abs=p.valve.dt)  # integration goes on


def test_solenoid_driver_watchdog_closes_a_valve_left_open_by_a_silent_ecu():
    """OPEN, then the ECU dies: driver_watchdog after the OPEN the driver falls back to
    CLOSE, the valve seats, ERROR until the next command."""
    p = joined()
    limit = SETTINGS['driver_watchdog'].default
    assert 0.1 < limit < 1.0  # longer than an opening at 300 rpm, far shorter than forever
    p.on_command(cmd(OPEN, 0.01, 1))
    logs = []
    t = 0.0
    while t < 0.01 + limit + 0.1:
        t += 0.005
        tick = p.on_crank(t, 0.0, W, W)
        logs += tick.logs
        if 0.02 < t < 0.01 + limit - 0.005:
            assert p.watchdog_closes == 0 and p.valve.state[S_Y] > 7e-3, t
    assert p.watchdog_closes == 1 and p.valve.state[S_Y] < 1e-5
    # (the silence of 2 engine cycles is reported first, the fallback to CLOSE then)
    assert [g.level for g in logs] == [ERROR, ERROR] and 'driver watchdog' in logs[1].text
    assert p.health()[0] == ERROR and 'CLOSE applied' in p.health()[1]
    assert p.on_command(cmd(OPEN, t + 0.01, 2)) is None
    assert p.health()[0] == OK


def test_partial_lift_held_open_also_falls_back_to_close():
    p = joined()
    p.on_command(cmd(OPEN, 0.01, 1, lift=4e-3))
    p.on_command(cmd(HOLD, 0.0113, 2, lift=4e-3))
    run(p, 0.0113 + SETTINGS['driver_watchdog'].default + 0.05)
    assert p.watchdog_closes == 1 and p.valve.state[S_Y] < 1e-5


def test_a_crank_state_far_ahead_is_refused_and_counted():
    """A crank state 1e6 s ahead: refused (no integration, no allocation), counted, WARN;
    the next plausible state goes on."""
    p = joined()
    run(p, 0.02)
    tick = p.on_crank(1e6, 0.0, W, W)
    assert not tick.joined and tick.batch is None and tick.events == []
    assert p.crank_states_refused == 1 and p.valve.t == pytest.approx(0.02) and 'refused' in tick.logs[0].text
    assert tick.status.sim_time == pytest.approx(0.02)
    assert p.health()[0] == WARN and dict(p.health()[2])['crank_states_refused'] == '1'
    again = p.on_crank(1e6, 0.0, W, W)  # the same state again (a waiting lockstep crank sends it so)
    assert p.crank_states_refused == 1 and again.logs == [] and again.status.sim_time == pytest.approx(0.02)
    assert p.on_crank(0.025, 0.0, W, W).joined and p.valve.t == pytest.approx(0.025)


def test_a_crank_restarted_at_zero_is_joined_afresh():
    """A crank that restarts (its predecessor silent for 1 s of wall time, the new clock from
    t = 0): followed at its third state, at rest, from its previous tick (RunGuard)."""
    p = joined()
    p.on_command(cmd(OPEN, 0.01, 5))
    run(p, 0.03)
    later = time.monotonic() + 1.0  # the old crank's process is gone: no state for a second
    assert not p.on_crank(0.0, 0.0, W, W, wall=later).joined and p.valve.t == pytest.approx(0.03)
    assert not p.on_crank(0.005, 0.0, W, W, wall=later).joined
    tick = p.on_crank(0.010, 0.0, W, W, wall=later)
    assert tick.joined and 'clock went back' in tick.logs[0].text and p.valve.t == pytest.approx(0.010)
    assert abs(p.valve.state[S_Y]) < 1e-4
    assert p.on_command(cmd(OPEN, 0.02, 1, epoch=EPOCH)) is None  # a new stream of the same ECU
    assert p.on_command(cmd(CLOSE, 0.03, 2, epoch=EPOCH)) is None
    assert len(run(p, 0.06)) == 1


def test_a_new_run_behind_the_old_clock_takes_the_ecus_commands_at_their_rate():
    """A crank restarted after 2 s of engine time (a new run from t = 0): the plant's rate
    budget, silence and jump bounds count from the new run's time, so that the ECU's commands
    (the same ECU's stream, numbered on) are taken and the valve actuates in every
    cycle (the budget refilled only once the new clock passed the old one's 2 s: every command
    rate_limited after the first 32)."""
    p = joined()
    _, _, seq = ecu_cycles(p, range(50), 0)  # 2 s of engine time
    later = time.monotonic() + 1.0
    for t in (0.0, 0.005, 0.010):
        tick = p.on_crank(t, 0.0, W, W, wall=later)
    assert tick.joined and p.valve.t == pytest.approx(0.010)
    events, verdicts, _ = ecu_cycles(p, range(1, 40), seq)  # (the ECU numbers on across a new run)
    assert verdicts == [None] * 78 and [e.cycle for e in events] == list(range(1, 40))
    assert p.rejected == 0


def test_a_crank_state_behind_the_clock_is_refused_while_the_running_clock_sends():
    """States behind the plant's time while the running clock is alive (a stray: single, a
    repeat, a burst of consistent ticks, or ticks of another clock interleaved with the
    running one) are refused and counted and change nothing of the valve; a restarted clock
    needs its states in a row (one of the running clock breaks the row) and the running
    clock silent for RESTART_SILENCE of wall time."""
    p = joined()
    run(p, 0.05)
    w = time.monotonic()
    tick = p.on_crank(0.05 + 0.005, 0.0, W, W, wall=w)  # the running clock, alive at wall time w
    y, t = p.valve.state.copy(), p.valve.t
    for k in range(10):  # a burst of consistent ticks of another clock, within 0.4 s
        tick = p.on_crank(0.001 + k * 0.005, 0.0, W, W, wall=w + 0.04 * k)
        assert not tick.joined and tick.status.sim_time == pytest.approx(t)
    assert p.crank_states_refused == 10 and 'behind the plant time' in tick.logs[0].text
    np.testing.assert_array_equal(p.valve.state, y)
    assert p.valve.t == t and p.joined
    # the running clock again, then two more of the other one after 1 s: the row starts afresh
    assert p.on_crank(t + 0.005, 0.0, W, W, wall=w + 0.45).joined
    for k in (10, 11):
        assert not p.on_crank(0.001 + k * 0.005, 0.0, W, W, wall=w + 1.5).joined
    assert p.valve.t == pytest.approx(t + 0.005)
    # the third in a row, the running clock silent for 1 s: a restarted crank
    assert p.on_crank(0.001 + 12 * 0.005, 0.0, W, W, wall=w + 1.5).joined
    assert p.valve.t == pytest.approx(0.001 + 12 * 0.005) and p.crank_states_refused == 12


def test_batches_every_publish_period_contiguous_and_the_rest_on_request():
    p = joined(publish_period=0.02)
    first, n = [], 0
    t = 0.0
    for _ in range(9):
        t += 0.005
        b = p.on_crank(t, 0.0, W, W).batch
        if b is not None:
            first.append(b.first_sample)
            n += len(b.samples)
            assert b.sample_period == pytest.approx(p.params.dt * 10)
    assert first == [0, n // 2] and n == round(0.04 / (p.params.dt * 10))
    rest = p.take_batch()
    assert rest.first_sample == n and rest.stamp == pytest.approx(0.045)
    assert p.take_batch() is None


def test_status_every_tick_or_every_status_period_and_after_events():
    p = joined(status_period=0.02)
    statuses = [p.on_crank(0.005 * k, 0.0, W, W).status for k in range(1, 9)]
    assert [s is not None for s in statuses] == [False, False, False, True, False, False, False, True]
    q = joined()
    assert all(q.on_crank(0.005 * k, 0.0, W, W).status is not None for k in range(1, 5))


BAD_SETS = [dict(piston_diameter=math.nan), dict(piston_diameter=math.inf), dict(rod_diameter=0.02),
            dict(supply_pressure=-1.0), dict(fault='explode'), dict(sample_decimation=3), dict(valve_stroke=0.0),
            dict(timing_lift_threshold=0.02), dict(dt=5e-6), dict(max_command_horizon=0.0),
            dict(publish_period=math.nan), dict(driver_watchdog=-1.0),
            dict(external_force=-9.8e4)]  # (in range, but dt is then beyond the stability limit: named as set)


@pytest.mark.parametrize('values', BAD_SETS, ids=[next(iter(v)) for v in BAD_SETS])
def test_a_bad_run_time_setting_is_refused_and_changes_nothing(values):
    p = joined()
    before = (p.params, p.fault_mode, dict(p.settings))
    with pytest.raises(ParameterError) as ei:
        p.configure(values)
    assert repr(next(iter(values))) in str(ei.value) and 'allowed' in str(ei.value)
    assert (p.params, p.fault_mode, p.settings) == before


def test_run_time_settings_take_effect():
    p = joined()
    p.configure({'supply_pressure': 12e6, 'max_command_horizon': 0.01, 'publish_period': 0.005})
    assert p.params.supply_pressure == 12e6 and p.valve.params.supply_pressure == 12e6
    assert p.on_command(cmd(OPEN, 0.02, 1)) == 'too_far_ahead'
    assert p.on_crank(0.005, 0.0, W, W).batch is not None


def test_a_silent_ecu_is_an_error_while_the_crank_turns():
    """No command for 2 engine cycles with the crank turning: ERROR (also with the valve
    closed); a stopped crank sends nothing and is no fault; the next command clears it."""
    p = joined()
    for k in range(1, 16):  # 75 ms < 2 cycles at 3000 rpm (80 ms)
        p.on_crank(0.005 * k, 0.0, W, W)
    assert p.health()[0] == OK
    logs = p.on_crank(0.085, 0.0, W, W).logs
    assert p.health()[0] == ERROR and 'ECU silent' in p.health()[1] and logs[0].level == ERROR
    assert p.on_command(cmd(CLOSE, 0.09, 1)) is None and p.health()[0] == OK
    q = joined()
    for k in range(1, 100):
        q.on_crank(0.005 * k, 0.0, 0.0, 0.0)
    assert q.health()[0] == OK



def test_a_plant_left_behind_by_the_clock_joins_it_afresh():
    """Crank states far ahead while the plant's own clock is silent (the plant left out of a
    lockstep, its process stalled for a second): the third in a row is a clock that ran on
    without the plant, joined at once at rest, instead of refusing every later state."""
    p = joined()
    run(p, 0.02)
    later = time.monotonic() + 1.0
    assert not p.on_crank(2.0, 0.0, W, W, wall=later).joined and p.crank_states_refused == 1
    assert not p.on_crank(2.005, 0.0, W, W, wall=later).joined and p.crank_states_refused == 2
    tick = p.on_crank(2.010, 0.0, W, W, wall=later)
    assert tick.joined and 'ahead of the plant' in tick.logs[0].text and p.valve.t == pytest.approx(2.010)
    p.on_command(cmd(OPEN, 2.02, 1, epoch=EPOCH), stamp=2.010)  # the running stream heard
    for k in range(1, 5):
        tick = p.on_crank(2.010 + k * 0.005, 0.0, W, W)
    assert tick.joined and p.valve.t == pytest.approx(2.03) and p.commands_applied == 1


def test_a_stray_burst_far_ahead_changes_nothing_while_the_clock_runs():
    """Two (or ten) consistent crank states 1e6 s ahead, a stray's burst between two ticks of
    the running clock: refused and counted; the valve actuates in every cycle (two in a row
    made the plant follow the stray's clock and leave the valve)."""
    p = joined()
    _, _, seq = ecu_cycles(p, range(3), 0)
    for n in (2, 10):
        w = time.monotonic()
        p.on_crank(p.valve.t, 0.0, W, W, wall=w)  # the running clock (its newest state again)
        y, t = p.valve.state.copy(), p.valve.t
        for k in range(n):
            assert not p.on_crank(1e6 + 0.005 * k, 0.0, W, W, wall=w + 0.01 * k).joined
        np.testing.assert_array_equal(p.valve.state, y)
        assert p.valve.t == t and p.joined
    assert p.crank_states_refused == 12
    events, verdicts, _ = ecu_cycles(p, range(3, 6), seq)
    assert verdicts == [None] * 6 and [e.cycle for e in events] == [3, 4, 5]


def test_a_repeated_crank_state_is_answered_with_a_status_and_changes_nothing():
    """A waiting lockstep crank sends its state again: the plant answers, integrates nothing
    and keeps one crank state for it."""
    p = joined()
    run(p, 0.01)
    t, n_states, samples = p.valve.t, len(p.crank.states), p.samples_published
    for _ in range(3):
        tick = p.on_crank(0.01, (W * 0.01) % (4 * math.pi), W, W)
        assert tick.status is not None and tick.status.sim_time == pytest.approx(0.01)
        assert tick.batch is None and not tick.events
    assert p.valve.t == t and len(p.crank.states) == n_states and p.samples_published == samples
    run(p, 0.02)
    assert p.valve.t == pytest.approx(0.02)


CYCLE = 0.04  # one engine cycle at 3000 rpm [s]


def ecu_cycles(p, cycles, seq, epoch=EPOCH, wall_ns=EPOCH):
    """The ECU's OPEN (5 ms into each cycle) and CLOSE (4 ms later) for each engine cycle k
    in `cycles`, sent at the cycle's start, the plant run to its end. Returns (events, the
    verdicts of the commands, the last sequence sent)."""
    events, verdicts = [], []
    for k in cycles:
        t0 = k * CYCLE
        if p.valve.t < t0:
            events += run(p, t0)
        for command, dt in ((OPEN, 0.005), (CLOSE, 0.009)):
            seq += 1
            verdicts.append(p.on_command(cmd(command, t0 + dt, seq, epoch=epoch, cycle=k), t0, wall_ns=wall_ns))
        events += run(p, t0 + CYCLE)
    return events, verdicts, seq


def stream_state(p):
    """Everything of the plant a command can change, but the counts of commands received and
    refused (and the valve's commands queued)."""
    import copy
    skip = ('commands_received', 'rejected_by', 'valve', 'crank', 'pending', '_since_event', 'params')
    state = {k: copy.deepcopy(v) for k, v in vars(p).items() if k not in skip}
    return state, (list(p.valve._cmd_t), list(p.valve._cmd_u), p.valve.t)


REFUSED = [('nonfinite_time', dict(t=math.nan)), ('unknown_command', dict(command=7)),
           ('bad_target_lift', dict(lift=0.5e-3)), ('bad_sender', dict(epoch=EPOCH + 3600 * 10**9)),
           ('stale_sender', dict(epoch=EPOCH - 1)), ('out_of_order', dict(seq=1)),
           ('sequence_jump', dict(seq=2 + 65536)), ('sequence_jump', dict(seq=2**64 - 1)),
           ('too_far_ahead', dict(t=1e6)), ('unknown_valve', dict(vid='cyl2_intake1'))]


@pytest.mark.parametrize('reason, bad', REFUSED, ids=[f'{r}-{i}' for i, (r, _) in enumerate(REFUSED)])
def test_a_refused_command_changes_no_state(reason, bad):
    """A refused command, whatever its reason and its send stamp, changes nothing but the
    counts of commands received and refused: no sequence, newest stamp, rate budget, epoch or
    history; a stream goes on exactly as without it."""
    p = joined()
    _, verdicts, seq = ecu_cycles(p, range(2), 0)
    assert verdicts == [None] * 4
    before = stream_state(p)
    assert before == stream_state(p)  # (comparable)
    fields = dict(command=OPEN, t=p.valve.t + 0.01, seq=seq + 1, vid='cyl1_intake1', epoch=EPOCH, lift=0.0)
    fields.update(bad)
    c = cmd(fields['command'], fields['t'], fields['seq'], vid=fields['vid'], epoch=fields['epoch'],
            lift=fields['lift'])
    assert p.on_command(c, 1e9, wall_ns=EPOCH) == reason
    assert stream_state(p) == before
    events, verdicts, _ = ecu_cycles(p, range(2, 5), seq)
    assert verdicts == [None] * 6 and len(events) == 3 and p.lost_commands == 0


def test_a_stray_sequence_in_the_window_of_the_ecus_stream_cannot_lock_the_valve_out():
    """One command with the ECU's epoch and sequence last + 65536: more than the stream can
    have sent since its last command (the rate limit's commands in that time), refused; a
    stray step the stream could have made (last + 20) is taken, and the ECU's next commands,
    counted lost by it, are taken as come late: every cycle actuates."""
    p = joined()
    _, _, seq = ecu_cycles(p, range(2), 0)
    assert p.on_command(cmd(CLOSE, p.valve.t + 0.03, seq + 65536), wall_ns=EPOCH) == 'sequence_jump'
    events, verdicts, seq = ecu_cycles(p, range(2, 4), seq)
    assert verdicts == [None] * 4 and len(events) == 2
    assert p.on_command(cmd(CLOSE, p.valve.t + 0.03, seq + 20), wall_ns=EPOCH) is None
    events, verdicts, seq = ecu_cycles(p, range(4, 16), seq)
    assert verdicts == [None] * 24 and len(events) == 12 and p.rejected == 1
    # a stream cut off for 10 s resumes 5000 commands further on (more than it can have sent in a
    # cycle, within what it can have sent in 10 s): followed again
    run(p, p.valve.t + 10.0, tick=0.05)
    events, verdicts, _ = ecu_cycles(p, range(math.ceil(p.valve.t / CYCLE) + 1, math.ceil(p.valve.t / CYCLE) + 3),
                                     seq + 5000)
    assert verdicts == [None] * 4 and len(events) == 2


def test_an_epoch_from_the_future_is_refused_and_a_takeover_by_a_silent_stream_falls_back():
    """An ecu_epoch 1 h ahead of the plant's wall clock is refused (bad_sender). One command of
    an epoch 1 s ahead (within the skew) takes the valve over, logged at ERROR naming both
    epochs; the new stream stays silent while the ECU's still sends: after one engine cycle
    the plant goes back to the ECU's stream, refuses the stray epoch from then on, and a
    restarted ECU still takes over."""
    p = joined()
    _, _, seq = ecu_cycles(p, range(2), 0)
    assert p.on_command(cmd(OPEN, p.valve.t + 0.01, 1, epoch=EPOCH + 3600 * 10**9), wall_ns=EPOCH) == 'bad_sender'
    stray = EPOCH + 10**9
    assert p.on_command(cmd(CLOSE, p.valve.t + 0.002, 1, epoch=stray), wall_ns=EPOCH) is None
    assert p.epoch == stray and p.takeovers == 1
    tick = p.on_crank(p.valve.t + 0.005, 0.0, W, W)
    (note,) = [g for g in tick.logs if 'taken over' in g.text]
    assert note.level == ERROR and str(stray) in note.text and str(EPOCH) in note.text and tick.alarm
    events, verdicts, seq = ecu_cycles(p, range(3, 8), seq)
    assert p.epoch == EPOCH and verdicts.count(None) >= 8 and len(events) >= 4
    assert events[-1].cycle == 7 and events[-1].ecu_epoch == EPOCH
    assert p.on_command(cmd(OPEN, p.valve.t + 0.01, 2, epoch=stray), wall_ns=EPOCH) == 'stale_sender'
    restarted = EPOCH + 2 * 10**9
    events, verdicts, _ = ecu_cycles(p, range(8, 10), 0, epoch=restarted)
    assert verdicts == [None] * 4 and p.epoch == restarted and p.takeovers == 2 and len(events) == 2


def test_the_fallback_to_the_live_stream_is_logged_at_error():
    p = joined()
    _, _, seq = ecu_cycles(p, range(2), 0)
    stray = EPOCH + 10**9
    assert p.on_command(cmd(CLOSE, p.valve.t + 0.002, 1, epoch=stray), wall_ns=EPOCH) is None
    logs = []
    t = p.valve.t
    for k in range(2, 6):
        seq += 1
        p.on_command(cmd(OPEN, k * CYCLE + 0.005, seq), k * CYCLE, wall_ns=EPOCH)
        while t < (k + 1) * CYCLE - 1e-9:
            t += 0.005
            logs += p.on_crank(t, 0.0, W, W).logs
    (back,) = [g for g in logs if 'back to ecu_epoch' in g.text]
    assert back.level == ERROR and f'ecu_epoch {stray} silent' in back.text and p.epoch == EPOCH


def test_stray_crank_and_command_stamps_cannot_keep_a_plant_off_the_clock():
    """A crank state stamped 0.001 s while the engine runs is refused (it made the plant
    leave the clock); a command refused anyway (NaN execution time) stamped 1e9 s changes no
    stamp: the valve actuates in every cycle."""
    p = joined()
    _, _, seq = ecu_cycles(p, range(5), 0)
    tick = p.on_crank(0.001, 0.0, W, W)
    assert tick.joined is False and p.joined and p.crank_states_refused == 1
    assert p.on_command(cmd(OPEN, math.nan, seq + 1), 1e9, wall_ns=EPOCH) == 'nonfinite_time'
    events, verdicts, _ = ecu_cycles(p, range(5, 8), seq)
    assert verdicts == [None] * 6 and [e.cycle for e in events] == [5, 6, 7]


def test_a_flood_of_refused_commands_does_not_use_up_the_rate_limit():
    """10000 commands of the ECU's epoch with sequence 1 (out_of_order): refused, and the
    ECU's own commands after them are taken, not rate_limited."""
    p = joined()
    _, _, seq = ecu_cycles(p, range(2), 0)
    for _ in range(10000):
        assert p.on_command(cmd(OPEN, p.valve.t + 0.01, 1), wall_ns=EPOCH) == 'out_of_order'
    events, verdicts, _ = ecu_cycles(p, range(2, 5), seq)
    assert verdicts == [None] * 6 and len(events) == 3 and p.rejected_by['rate_limited'] == 0


def test_a_rejoin_cannot_integrate_past_max_crank_step():
    """A restarted crank (new run from 0.001 s), one command, then crank states from 1e6 s (the
    running clock silent): the plant does not integrate 1e6 s (it died with MemoryError); it
    joins the clock that goes on from there, at rest."""
    p = joined()
    run(p, 0.02)
    later = time.monotonic() + 1.0
    for t in (0.001, 0.006, 0.011):
        tick = p.on_crank(t, 0.0, W, W, wall=later)
    assert tick.joined and p.valve.t == pytest.approx(0.011)
    p.on_command(cmd(OPEN, 0.012, 1), 0.011, wall_ns=EPOCH)
    tick = p.on_crank(1e6, 0.0, W, W, wall=later + 1.0)
    assert not tick.joined and p.valve.t < 1.0
    p.on_crank(1e6 + 0.005, 0.0, W, W, wall=later + 1.0)
    assert p.valve.t < 1.0
    p.on_command(cmd(OPEN, 1e6 + 0.017, 2), 1e6 + 0.010, wall_ns=EPOCH)
    assert p.on_crank(1e6 + 0.010, 0.0, W, W, wall=later + 1.0).joined  # the clock ran on: at rest
    assert p.valve.t == pytest.approx(1e6 + 0.010)
    assert p.on_crank(1e6 + 0.015, 0.0, W, W, wall=later + 1.0).joined and p.valve.t == pytest.approx(1e6 + 0.015)


