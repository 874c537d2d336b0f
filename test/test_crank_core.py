"""The crank's core without ROS: time, ramp, start gate, lockstep handshake, real-time pacing.
Expected values are analytic (constant speed, a linear ramp) or follow from the rules the core
states, not from its own output."""
import math

import pytest

from hvts_ros.crank import GATE_WARN_AFTER, LOCKSTEP_POLL, REPEAT_AFTER, WARN, INFO, CrankCore

pytestmark = pytest.mark.unit

TICK = 0.005


def _ready(core, now=0.0, plants=('a', 'b'), t=0.0):
    for v in plants:
        core.on_status(v, t, 0, 0, 0, 0, now)
    if core.waiting_for_ecu():
        core.on_ecu_reached(t, now)


def test_constant_speed_angle_cycle_and_cycle_start_are_exact():
    core = CrankCore(rpm=3000.0, tick=TICK, mode='lockstep', n_plants=0, lockstep_ecu=False)
    w = 3000.0 * 2 * math.pi / 60
    n = 1000  # 5 s: 125 cycles of 40 ms
    for _ in range(n):
        s = core.step(0.0)
    assert s.t == n * TICK  # k whole ticks
    assert s.cycle == math.floor(w * s.t / (4 * math.pi) + 1e-9)
    assert s.angle == pytest.approx(math.fmod(w * s.t, 4 * math.pi), abs=1e-9)
    assert s.cycle_start == pytest.approx(s.cycle * 4 * math.pi / w, abs=1e-9)
    assert s.acceleration == 0.0 and s.speed == pytest.approx(w) and s.speed_setpoint == pytest.approx(w)


def test_a_set_point_change_ramps_at_the_ramp_rate_and_the_angle_integrates_it():
    core = CrankCore(rpm=3000.0, ramp=2000.0, tick=TICK, lockstep_ecu=False)
    core.rpm = 5000.0
    k = 0.5 / TICK  # half a second at 2000 rpm/s: 4000 rpm
    first = core.state()
    assert first.acceleration == pytest.approx(2000.0 * 2 * math.pi / 60)  # the next tick's ramp
    total = 0.0
    for _ in range(int(k)):
        a0 = core.angle
        s = core.step(0.0)
        total += (s.angle - a0) % (4 * math.pi)
    assert s.speed == pytest.approx(4000.0 * 2 * math.pi / 60, rel=1e-12)
    # the trapezoidal rule is exact on a linear ramp: 0.5 s at the mean of 3000 and 4000 rpm
    assert total == pytest.approx(0.5 * 3500.0 * 2 * math.pi / 60, rel=1e-12)
    for _ in range(int(k) + 10):
        s = core.step(0.0)
    assert s.speed == pytest.approx(5000.0 * 2 * math.pi / 60) and s.acceleration == 0.0  # held at the set point


def test_the_start_gate_holds_t0_repeats_it_and_says_what_it_waits_for():
    core = CrankCore(tick=TICK, n_plants=2, gate_subscribers=4, now=0.0)
    subs = [1]
    held = 2.5 * GATE_WARN_AFTER  # [s]: two WARNs
    outs = [core.on_timer(i * 0.05, lambda: subs[0]) for i in range(1, round(held / 0.05))]
    assert not any(o.ticks for o in outs) and core.k == 0
    repeats = sum(o.repeat for o in outs)
    assert held / REPEAT_AFTER / 2 <= repeats <= held / REPEAT_AFTER + 1
    warns = [text for o in outs for level, text in o.logs if level == WARN]
    assert len(warns) == 2
    assert '2 of 2 plant(s)' in warns[0] and 'the ECU' in warns[0] and '3 of 4 crank_state' in warns[0]
    _ready(core, held)
    assert not core.on_timer(held + 0.05, lambda: subs[0]).ticks  # the subscriptions are still missing
    subs[0] = 4
    o = core.on_timer(held + 0.1, lambda: subs[0])
    assert [t.t for t in o.ticks] == [TICK] and any('start gate open' in text for _, text in o.logs)


def test_lockstep_advances_one_tick_per_round_of_reports_only():
    core = CrankCore(tick=TICK, n_plants=2, now=0.0)
    _ready(core)
    now = 0.0
    for k in range(1, 50):
        now += 1e-3
        o = core.on_timer(now)
        assert [t.t for t in o.ticks] == [k * TICK]
        assert not core.on_timer(now + 1e-4).ticks  # nobody has reached the new tick yet
        core.on_status('a', k * TICK, 0, 0, 0, 0, now)
        assert not core.on_timer(now + 2e-4).ticks  # plant b and the ECU are still behind
        core.on_status('b', k * TICK, 0, 0, 0, 0, now)
        core.on_ecu_reached(k * TICK, now)


def test_lockstep_waits_until_every_command_and_event_has_been_delivered():
    core = CrankCore(tick=TICK, n_plants=1, now=0.0)
    core.on_progress(7, ['a'], [3], [0], 0.0, 0.0)  # the ECU sent valve a 3 commands, took in 0 events
    core.on_status('a', 0.0, 7, 2, 0, 2, 0.0)       # the plant has heard 2 of them
    assert not core.on_timer(0.001).ticks
    core.on_status('a', 0.0, 7, 3, 1, 3, 0.002)     # all 3; it published 1 event
    assert not core.on_timer(0.003).ticks           # which the ECU has not taken in
    core.on_progress(7, ['a'], [3], [1], 0.0, 0.004)
    assert [t.t for t in core.on_timer(0.005).ticks] == [TICK]


def test_at_the_start_gate_a_plant_must_hear_every_command_of_the_run_sent_before_its_first_report():
    """The ECU commands at the first t = 0 it hears, maybe before a plant whose readers are still
    matching has reported: that plant joins at t = 0 and must hear those commands before the first
    tick (not so the commands of an earlier run, commands_before_run); a plant that joins a running
    engine need not hear those sent before its first report."""
    core = CrankCore(tick=TICK, n_plants=1, now=0.0)
    core.on_progress(7, ['a'], [1], [0], 0.0, 0.0, [0])  # a fresh ECU: 1 command of this run sent
    core.on_status('a', 0.0, 0, 0, 0, 0, 0.0)            # the plant's first report: it heard none
    assert not core.on_timer(0.001).ticks and not core.on_timer(0.2).ticks
    core.on_status('a', 0.0, 7, 1, 0, 1, 0.25)           # heard it (through the command history)
    assert [t.t for t in core.on_timer(0.26).ticks] == [TICK]
    # an ECU of an earlier run (5 commands before it), nothing sent in this one: nothing to wait for
    core = CrankCore(tick=TICK, n_plants=1, now=0.0)
    core.on_progress(7, ['a'], [5], [0], 0.0, 0.0, [5])
    core.on_status('a', 0.0, 0, 0, 0, 0, 0.0)
    assert [t.t for t in core.on_timer(0.001).ticks] == [TICK]
    # a plant that joins the running engine (k > 0) need not hear the 6 sent before its report
    core.on_progress(7, ['a'], [6], [0], TICK, 0.002, [5])
    core.on_status('a', TICK, 0, 0, 0, 0, 0.002)
    core.plant_seen.pop('a')  # (as a restarted plant, new to the handshake)
    core.on_status('a', TICK, 0, 0, 0, 0, 0.003)
    assert [t.t for t in core.on_timer(0.004).ticks] == [2 * TICK]
    # an ECU that does not report commands_before_run: the commands before the first report excused
    core = CrankCore(tick=TICK, n_plants=1, now=0.0)
    core.on_progress(7, ['a'], [1], [0], 0.0, 0.0)
    core.on_status('a', 0.0, 0, 0, 0, 0, 0.0)
    assert [t.t for t in core.on_timer(0.001).ticks] == [TICK]


def test_a_long_start_gate_hold_does_not_count_against_the_first_ticks_wait():
    """lockstep_timeout counts from the gate's opening: a plant that reports after a hold longer
    than it, and has not yet heard a command of the run, is waited for, not left out."""
    core = CrankCore(tick=TICK, n_plants=1, lockstep_timeout=3.0, now=0.0)
    now = 0.0
    while now < 3.5:  # the gate held: no plant yet
        now += LOCKSTEP_POLL
        assert not core.on_timer(now).ticks
    core.on_progress(7, ['a'], [1], [0], 0.0, now, [0])
    core.on_status('a', 0.0, 0, 0, 0, 0, now)
    o = core.on_timer(now + 0.001)
    assert not o.ticks and not core.dropped, o.logs
    core.on_status('a', 0.0, 7, 1, 0, 1, now + 0.05)  # heard it 50 ms later
    assert [t.t for t in core.on_timer(now + 0.051).ticks] == [TICK] and not core.dropped


def test_a_silent_participant_is_left_out_after_the_timeout_and_taken_back_when_it_reports():
    core = CrankCore(tick=TICK, n_plants=2, lockstep_timeout=1.0, now=0.0)
    _ready(core)
    assert core.on_timer(0.001).ticks  # t = 5 ms
    core.on_status('a', TICK, 0, 0, 0, 0, 0.002)
    core.on_ecu_reached(TICK, 0.002)
    now, outs = 0.002, []
    while now < 0.9:  # b silent, but not for the timeout yet
        now += 0.01
        outs.append(core.on_timer(now))
    assert not any(o.ticks for o in outs) and sum(o.repeat for o in outs) >= 5  # t = 5 ms sent again
    o = core.on_timer(1.1)
    assert any(level == WARN and 'b has not reached' in text for level, text in o.logs) and o.ticks
    assert 'b' in core.dropped
    core.on_status('b', TICK, 0, 0, 0, 0, 1.2)
    assert 'b' not in core.dropped
    assert any(level == INFO and 'b reports again' in text for level, text in core.on_timer(1.21).logs)


def test_a_waiting_lockstep_tick_is_sent_again_every_repeat_after_and_a_new_tick_is_not():
    """The rule the node's repeated crank state follows (a lost state is repaired by the repeat,
    not by the DDS writer's next heartbeat): while a lockstep tick waits for its reports, the
    calls of the timer (every 1 ms here) ask for the same state again once REPEAT_AFTER of wall
    time has passed since it went out or was last repeated, and a tick just published is not
    repeated."""
    core = CrankCore(tick=TICK, n_plants=1, lockstep_ecu=False, lockstep_timeout=30.0, now=0.0)
    _ready(core, plants=('a',))
    o = core.on_timer(0.001)
    assert [t.t for t in o.ticks] == [TICK] and not o.repeat  # just published
    sent = core.state()
    repeats = []
    for i in range(2, 1002):  # 1 s of calls, plant a silent at t = 0
        now = i * 1e-3
        o = core.on_timer(now)
        assert not o.ticks
        if o.repeat:
            repeats.append(now)
    assert core.state() == sent and core.k == 1  # what goes out again is the tick's own state
    gaps = [b - a for a, b in zip([0.001] + repeats, repeats)]
    assert len(repeats) == int(1.0 / REPEAT_AFTER) - 1, repeats  # one every REPEAT_AFTER (+ a call)
    assert min(gaps) > REPEAT_AFTER and max(gaps) <= REPEAT_AFTER + 1.001e-3, gaps
    core.on_status('a', TICK, 0, 0, 0, 0, 1.0015)
    o = core.on_timer(1.002)
    assert [t.t for t in o.ticks] == [2 * TICK] and not o.repeat  # the next tick, and no repeat of it
    assert not core.on_timer(1.002 + 0.5 * REPEAT_AFTER).repeat


def test_a_paused_crank_process_does_not_leave_the_plants_out():
    core = CrankCore(tick=TICK, n_plants=1, lockstep_timeout=1.0, now=0.0)
    _ready(core, plants=('a',))
    assert core.on_timer(0.001).ticks
    o = core.on_timer(5.0)  # this process stopped for 5 s (SIGSTOP, a debugger): its timer was silent
    assert not o.ticks and not core.dropped


def test_real_time_paces_the_ticks_by_the_wall_clock_and_counts_overruns():
    core = CrankCore(mode='realtime', tick=TICK, rtf=1.0, n_plants=0, now=0.0)
    assert core.timer_period() == TICK  # one call a tick
    assert not core.on_timer(0.2 * TICK).ticks  # the first call sets the origin (this one came 0.2 tick late)
    ticks = []
    late = [0.0, 0.9, 0.3, 0.0, 0.95, 0.5, 0.1, 0.0, 0.6, 0.99] * 2  # [tick] each call's latency
    for i, lat in enumerate(late, start=1):  # one tick a call, none counted late
        o = core.on_timer((i + lat) * TICK)
        assert len(o.ticks) == 1, (i, lat)
        ticks += o.ticks
    assert [t.t for t in ticks] == pytest.approx([k * TICK for k in range(1, 21)]) and core.overruns == 0
    # the origin followed the calls of least latency: the first call's 0.2 tick is gone
    assert core.wall0[0] == pytest.approx(0.0, abs=1e-12)
    o = core.on_timer(0.100 + 0.0201)  # 4 ticks due at once: 3 of them late
    assert len(o.ticks) == 4 and core.overruns == 3 and any('falling behind' in t for _, t in o.logs)
    o = core.on_timer(0.125 + 0.0051)  # a call more than a tick late: its tick comes a tick late
    assert len(o.ticks) == 2 and core.overruns == 4
    assert not core.on_timer(0.131).ticks  # a call half a tick before a due time sends nothing, moves nothing
    assert core.wall0[0] == pytest.approx(0.0, abs=1e-12)
    core.set_rtf(2.0)  # the pacing counts from the change, at twice the rate
    assert core.timer_period() == TICK / 2
    n = sum(len(core.on_timer(0.1401 + i * TICK / 2).ticks) for i in range(1, 21))
    # the first call after the change sets the origin; 19 more, each one tick (10 ms of sim time in 5 ms)
    assert n == 19 and core.overruns == 4


def test_stop_after_cycles_is_reported_once_and_holds_the_clock():
    core = CrankCore(mode='realtime', tick=TICK, stop_after_cycles=2, now=0.0)
    outs = [core.on_timer(i * TICK) for i in range(1, 40)]
    assert sum(len(o.ticks) for o in outs) == 16 and core.cycle == 2  # 2 cycles of 40 ms at 3000 rpm
    assert sum(o.finished_now for o in outs) == 1
    core.set_stop_after_cycles(3)
    assert any(core.on_timer(0.2 + i * TICK).ticks for i in range(1, 5))


def test_a_bad_mode_is_refused_with_its_name():
    with pytest.raises(ValueError, match="'mode' = 'fast'"):
        CrankCore(mode='fast')
