"""The event-driven schedule (ecu/schedule.py: each valve planned from its wakes on, revise only
for commands not yet due) sends the commands, field by field, of planning and revising every
valve at every crank state, through what moves the wakes: a map change, a set-point step and
ramp, a lead change, the closed loop's learning (jolted by events 3 ms off), a rail's
pressure and a partial lift."""
from __future__ import annotations

import dataclasses
import math

import pytest

from hvts_ros.core_engine import CoreEngine, RailEngine
from hvts_ros.ecu import EcuCore

pytestmark = pytest.mark.unit


class EveryTick(EcuCore):
    """EcuCore planning both commands of every valve and revising every valve at every crank
    state: the schedule without its wakes."""

    def _schedule(self, out, t, *args):
        for v in self.valves.values():
            v.replan()
            v.due_until, v.quiet = math.inf, None
        super()._schedule(out, t, *args)


class Jolted:
    """An engine whose ECU is told cylinder 1's intake opened 3 ms later than it did on odd
    cycles: its closed loop moves the delay by about 2.4 ms at every event."""

    def event_to_ecu(self, e):
        if e.valve_id == 'cyl1_intake1' and e.cycle % 2:
            return dataclasses.replace(e, opening_time=e.opening_time + 3e-3)
        return e


class JoltedCore(Jolted, CoreEngine):
    pass


class JoltedRail(Jolted, RailEngine):
    pass


def commands(eng) -> list[tuple]:
    return [(c.valve_id, int(c.command), c.execution_time, c.sequence, c.cycle, c.target_angle, c.target_lift,
             c.stamp, c.supersedes) for c in eng.commands]


def drive(eng):
    """Cycles at 3000 rpm, then a map change, a longer lead, a set-point step (a ramp of 10^5
    rpm/s) and a ramp down, each followed by cycles at the speed reached."""
    eng.run_cycles(4)
    eng.ecu.configure({'intake_open_deg': [14.0, 13.0, 12.0, 10.0], 'exhaust_close_deg': [705.0, 704.0, 706.0, 708.0]})
    eng.run_cycles(3)
    eng.ecu.configure({'lead_time': 0.04})
    eng.run_cycles(3)
    eng.set_speed(4500.0, 1e5)
    eng.run_cycles(4)
    eng.set_speed(3500.0, 3000.0)
    eng.run_cycles(8)
    return eng


@pytest.mark.parametrize('rail', [False, True])
def test_the_event_driven_schedule_sends_the_commands_of_planning_every_valve_at_every_crank_state(rail):
    runs = []
    for core in (EcuCore, EveryTick):
        ecu = core(2, 2, epoch=1, lead_time=0.0218)  # (a learnt delay moves an OPEN to the tick before)
        if rail:
            ecu.prepare_rails()
        runs.append(drive(JoltedRail(ecu, rpm=3000.0) if rail else JoltedCore(ecu, rpm=3000.0, stamps=True)))
    event_driven, every_tick = (commands(e) for e in runs)
    assert len(event_driven) > 150 and any(c[-1] for c in every_tick)  # (revisions: the set point moved)
    assert event_driven == every_tick
    assert [(e.valve_id, e.opening_time, e.closing_time) for e in runs[0].events] == \
        [(e.valve_id, e.opening_time, e.closing_time) for e in runs[1].events]


def test_a_partial_lift_on_a_rail_through_a_lift_map_change_sends_the_same_commands():
    runs = []
    for core in (EcuCore, EveryTick):
        ecu = core(1, 2, epoch=1, timing_map={'intake_lift': [4.5e-3] * 4})
        ecu.prepare_rails()
        eng = RailEngine(ecu, rpm=3000.0)
        eng.run_cycles(6)
        eng.ecu.configure({'intake_lift': [4.0e-3] * 4})
        eng.run_cycles(4)
        runs.append(eng)
    assert any(c[6] for c in commands(runs[0]))  # (HOLDs: a partial lift)
    assert commands(runs[0]) == commands(runs[1])
