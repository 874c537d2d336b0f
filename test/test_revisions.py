"""Commands re-timed before they act (SolenoidCommand supersedes; docs/time.md, "Revisions"):
the ECU revises a command sent and not yet due when the crank's speed set point changes after it
was sent, so that a speed change at the default ramp keeps every valve within 1 deg (issue 27,
item 13); at constant speed it sends exactly the commands it sends without revisions. The
plant replaces the command a revision names if it has not been applied; a revision that comes
too late, names no command of its stream, another command, another epoch or a sequence at the
uint64 limit is refused and changes nothing."""
import math
import random
from types import SimpleNamespace

import pytest

from hvts_ros.core_engine import CoreEngine, deg_err
from hvts_ros.ecu import LOOP, EcuCore
from hvts_ros.model.params import ParameterError
from hvts_ros.plant import COMMAND_BURST, PlantCore
from hvts_ros.schema import Command
from test_plant_core import EPOCH, W, cmd, joined, run, stream_state

pytestmark = pytest.mark.unit

OPEN, CLOSE, HOLD = Command.OPEN, Command.CLOSE, Command.HOLD


def err(e) -> float:
    return max(abs(deg_err(e.opening_angle, e.target_opening_angle)),
               abs(deg_err(e.closing_angle, e.target_closing_angle)))


def speed_change(rpm0, rpm1, seed, cycles_after=12, ramp=2000.0, **ecu_kw):
    """4 cylinders x 2 valves in the lockstep core loop at rpm0 for 4 cycles and a random number
    of ticks (a random phase of the cycle), then engine_speed_rpm = rpm1 at `ramp` rpm/s, then
    cycles_after cycles: the engine and the events from the cycle of the set on."""
    rng = random.Random(seed)
    eng = CoreEngine(EcuCore(cylinders=4, valves_per_cylinder=2, epoch=EPOCH, **ecu_kw), rpm=rpm0)
    eng.run_cycles(4)
    for _ in range(rng.randrange(0, int(round(4 * math.pi / (rpm0 * math.pi / 30) / eng.tick)))):
        eng.step()
    c0 = eng.cycle
    eng.set_speed(rpm1, ramp)
    eng.run_cycles(cycles_after)
    return eng, [e for e in eng.events if e.cycle >= c0]


CHANGES = [(3000, 5000, 1, 12), (3000, 5000, 2, 12), (3000, 5000, 3, 12), (5000, 3000, 4, 12),
           (5000, 3000, 5, 12), (3000, 7000, 6, 110)]  # (the last covers the whole ramp, 2 s, and its end)


@pytest.mark.parametrize('rpm0, rpm1, seed, cycles', CHANGES, ids=[f'{a}-{b}-seed{s}' for a, b, s, _ in CHANGES])
def test_a_set_point_change_mid_run_keeps_every_event_within_1_deg(rpm0, rpm1, seed, cycles):
    """The commands sent in the lead time before the set carry the old speed's prediction (3 to
    4.6 deg off at the default 2000 rpm/s without revisions); the ECU re-times those not yet
    due from the first crank state of the ramp, and every plant replaces them: every event from
    the cycle of the set on within 1 deg, each naming the command applied, nothing refused or
    late."""
    eng, events = speed_change(rpm0, rpm1, seed, cycles)
    assert len(events) >= 8 * (cycles - 1)
    worst = max(events, key=err)
    assert err(worst) < 1.0, (err(worst), worst)
    revised = sum(p.commands_revised for p in eng.plants.values())
    assert revised > 0 and revised == sum(v.revised for v in eng.ecu.valves.values())
    assert sum(p.rejected for p in eng.plants.values()) == 0
    assert sum(p.missed for p in eng.plants.values()) == 0
    sent = {(c.valve_id, c.sequence): c for c in eng.commands}
    superseded = {(c.valve_id, c.supersedes) for c in eng.commands if c.supersedes}
    for e in events:  # the commands an event names are those applied, not the ones superseded
        for seq in (e.open_sequence, e.close_sequence):
            assert (e.valve_id, seq) in sent and (e.valve_id, seq) not in superseded
    assert eng.ecu.events_unmatched == 0


def test_without_revisions_the_set_point_change_misses_1_deg():
    """What the revisions repair (revise_threshold_deg = 360: never): the same change as the
    first case above misses 1 deg in the cycle of the set."""
    _, events = speed_change(3000, 5000, 1, revise_threshold_deg=360.0)
    assert max(err(e) for e in events) > 2.0


@pytest.mark.parametrize('rpm', [3000, 7000])
def test_at_constant_speed_the_commands_are_those_sent_without_revisions(rpm):
    """No revision at constant speed (the prediction moves by rounding only, far below the
    threshold): the commands and the events are exactly those of an ECU that never revises."""
    runs = []
    for thr in (LOOP['revise_threshold_deg'].default, 360.0):
        eng = CoreEngine(EcuCore(cylinders=4, valves_per_cylinder=2, epoch=EPOCH, revise_threshold_deg=thr),
                         rpm=rpm)
        eng.run_cycles(8)
        runs.append(eng)
    a, b = runs
    assert not any(c.supersedes for c in a.commands)
    assert a.commands == b.commands and a.events == b.events and len(a.events) >= 40


def test_the_threshold_is_range_checked_and_takes_effect_at_run_time():
    e = EcuCore(cylinders=1, valves_per_cylinder=2)
    for bad in (0.0, -1.0, math.nan, 361.0, 'x'):
        with pytest.raises(ParameterError, match='revise_threshold_deg'):
            e.configure({'revise_threshold_deg': bad})
    assert e.revise_deg == LOOP['revise_threshold_deg'].default
    e.configure({'revise_threshold_deg': 360.0})
    assert e.revise_deg == 360.0
    eng = CoreEngine(e, rpm=3000)
    eng.run_cycles(4)
    eng.set_speed(5000, 2000.0)
    eng.run_cycles(3)
    assert not any(c.supersedes for c in eng.commands)
    e.configure({'revise_threshold_deg': 0.05})
    eng.set_speed(3000, 2000.0)
    eng.run_cycles(3)
    assert any(c.supersedes for c in eng.commands)


def test_a_partial_lift_revises_the_hold_with_its_open():
    """A held valve's HOLD moves with its OPEN (the delay between them sets the lift)."""
    ecu = EcuCore(cylinders=1, valves_per_cylinder=2, epoch=EPOCH,
                  timing_map={'intake_lift': [0.004] * 4, 'exhaust_lift': [0.004] * 4})
    eng = CoreEngine(ecu, rpm=3000)
    eng.run_cycles(6)
    while not any(c.command == OPEN for c in eng.commands[-2:]):  # the set just after an OPEN went out
        eng.step()
    c0 = eng.cycle
    eng.set_speed(5000, 2000.0)
    eng.run_cycles(6)
    by_seq = {(c.valve_id, c.sequence): c for c in eng.commands}
    revs = [c for c in eng.commands if c.supersedes]
    holds = [c for c in revs if c.command == HOLD]
    assert holds
    for h in holds:  # its OPEN revised in the same crank state, by the same shift
        old = by_seq[(h.valve_id, h.supersedes)]
        o = next(c for c in revs if c.valve_id == h.valve_id and c.command == OPEN and c.stamp == h.stamp)
        o_old = by_seq[(o.valve_id, o.supersedes)]
        assert h.execution_time - o.execution_time == pytest.approx(old.execution_time - o_old.execution_time,
                                                                    abs=1e-12)
    events = [e for e in eng.events if e.cycle >= c0]
    assert max(err(e) for e in events) < 1.0
    assert max(abs(e.peak_lift - e.target_lift) for e in events) < 0.05e-3


# the plant --------------------------------------------------------------------------------------

def rev(command, t, seq, supersedes, **kw):
    c = cmd(command, t, seq, **kw)
    c.supersedes = supersedes
    return c


def plant_with_pending():
    """A joined plant with an OPEN (seq 1) and a CLOSE (seq 2) queued, none applied yet."""
    p = joined()
    run(p, 0.01)
    assert p.on_command(cmd(OPEN, 0.02, 1), 0.01) is None
    assert p.on_command(cmd(CLOSE, 0.03, 2), 0.01) is None
    return p


def test_a_revision_replaces_the_queued_command_and_the_event_names_it():
    p = plant_with_pending()
    assert p.on_command(rev(OPEN, 0.021, 3, 1), 0.011) is None
    assert p.on_command(rev(CLOSE, 0.0312, 4, 2), 0.011) is None
    assert p.valve.queued_commands == 2 and p.commands_revised == 2 and p.commands_applied == 2
    assert p.heard == (EPOCH, 4)  # (the lockstep handshake counts the revisions)
    (e,) = run(p, 0.05)
    assert (e.open_sequence, e.close_sequence) == (3, 4)
    assert (e.open_command_time, e.close_command_time) == (0.021, 0.0312)
    assert e.opening_time > 0.021 and p.lost_commands == 0 and p.rejected == 0
    assert ('commands_revised', '2') in p.health()[2]


def test_a_revision_of_a_revision_replaces_it_and_the_first_is_gone():
    p = plant_with_pending()
    assert p.on_command(rev(OPEN, 0.021, 3, 1), 0.011) is None
    before = stream_state(p)
    assert p.on_command(rev(OPEN, 0.022, 4, 1), 0.011) == 'unknown_superseded'  # (replaced already)
    assert stream_state(p) == before
    assert p.on_command(rev(OPEN, 0.022, 4, 3), 0.011) is None
    (e,) = run(p, 0.05)
    assert e.open_sequence == 4 and e.open_command_time == 0.022 and p.valve.queued_commands == 0


HOSTILE = [  # (what, the revision's fields, reason)
    ('unknown sequence', dict(seq=3, supersedes=99), 'unknown_superseded'),
    ('itself', dict(seq=3, supersedes=3), 'unknown_superseded'),
    ('a later sequence', dict(seq=3, supersedes=4), 'unknown_superseded'),
    ('another command', dict(seq=3, supersedes=2), 'unknown_superseded'),  # an OPEN naming the CLOSE
    ('supersedes 2^64-1', dict(seq=3, supersedes=2**64 - 1), 'unknown_superseded'),
    ('sequence 2^64-1', dict(seq=2**64 - 1, supersedes=1), 'sequence_jump'),
    ('a later epoch', dict(seq=3, supersedes=1, epoch=EPOCH + 1), 'unknown_superseded'),  # no takeover
    ('an earlier epoch', dict(seq=3, supersedes=1, epoch=EPOCH - 1), 'stale_sender'),
    ('a future epoch', dict(seq=3, supersedes=1, epoch=EPOCH + 3600 * 10**9), 'bad_sender'),
    ('a NaN time', dict(seq=3, supersedes=1, t=math.nan), 'nonfinite_time'),
    ('out of order', dict(seq=2, supersedes=1), 'out_of_order'),
]


@pytest.mark.parametrize('what, fields, reason', HOSTILE, ids=[h[0] for h in HOSTILE])
def test_a_hostile_revision_is_refused_and_changes_nothing(what, fields, reason):
    p = plant_with_pending()
    before = stream_state(p)
    f = dict(t=0.021, epoch=EPOCH)
    f.update(fields)
    assert p.on_command(rev(OPEN, f['t'], f['seq'], f['supersedes'], epoch=f['epoch']), 1e9,
                        wall_ns=EPOCH) == reason
    assert stream_state(p) == before and p.rejected_by[reason] == 1
    # the genuine stream goes on as without it: its own revision, then the event names it
    assert p.on_command(rev(OPEN, 0.0205, 3, 1), 0.011) is None
    (e,) = run(p, 0.05)
    assert e.open_sequence == 3 and e.close_sequence == 2


def test_a_revision_after_its_command_was_applied_is_refused_and_changes_nothing():
    p = plant_with_pending()
    run(p, 0.025)  # the OPEN at 0.02 has acted
    before = stream_state(p)
    assert p.on_command(rev(OPEN, 0.026, 3, 1), 0.025) == 'superseded_applied'
    assert stream_state(p) == before and p.rejected_by['superseded_applied'] == 1
    assert p.on_command(rev(CLOSE, 0.0305, 3, 2), 0.025) is None  # the CLOSE is still due: replaced
    (e,) = run(p, 0.05)
    assert (e.open_sequence, e.close_sequence) == (1, 3)


def test_a_flood_of_refused_revisions_costs_the_stream_nothing_and_holds_no_memory():
    """100000 revisions naming commands the plant does not hold, applied ones or a later
    sequence: every one refused before the rate limit, the state unchanged, the genuine
    revision taken."""
    p = plant_with_pending()
    run(p, 0.015)
    assert p.on_command(cmd(OPEN, 0.012, 3), 0.012) is None  # (a late one: applied at once)
    run(p, 0.0175)
    before = stream_state(p)
    for i in range(100000):
        sup = (99 + i, 3, 2**64 - 1 - i, 4)[i % 4]
        assert p.on_command(rev(OPEN, 0.021, 4, sup), 0.015) in ('unknown_superseded', 'superseded_applied')
    assert stream_state(p) == before and p.rejected == 100000
    assert all(len(kept) <= 64 for kept in p.commands_in_force.values()) and p._tokens <= COMMAND_BURST
    assert p.on_command(rev(CLOSE, 0.0302, 4, 2), 0.015) is None
    assert p.commands_revised == 1


def test_a_revision_from_the_writers_history_before_the_join_replaces_its_command_at_the_join():
    p = PlantCore('cyl1_intake1')
    for c in (cmd(OPEN, 0.02, 1), cmd(CLOSE, 0.03, 2), rev(OPEN, 0.021, 3, 1)):
        assert p.on_command(c, 0.01) == 'before_join'
    assert p.on_crank(0.0, 0.0, W, W).joined
    assert p.commands_revised == 1 and p.valve.queued_commands == 2
    (e,) = run(p, 0.05)
    assert e.open_sequence == 3


def test_a_revision_of_a_stuck_spool_or_a_valve_in_its_safe_state_goes_the_way_of_any_command():
    p = joined(fault='stuck_spool')
    run(p, 0.01)
    assert p.on_command(cmd(OPEN, 0.02, 1), 0.01) == 'stuck_spool'
    assert p.on_command(rev(OPEN, 0.021, 2, 1), 0.01) == 'stuck_spool'  # ignored, taken in sequence
    assert p.heard == (EPOCH, 2) and p.rejected == 0
