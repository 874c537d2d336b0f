"""Revisions on DDS (SolenoidCommand supersedes, docs/time.md): a speed set point changed on the
crank at run time in a lockstep run; the ECU's revisions reach the plants through the message, and
a stranger's revision is refused and counted."""
import math

import pytest

from hvts_msgs.msg import SolenoidCommand, SolenoidCommandArray
from hvts_ros.nodes.common import RELIABLE
from hvts_ros.analysis import analyze_bag
from hvts_ros.engine import angle_error
from hvts_ros.harness import EngineGraph

pytestmark = pytest.mark.graph


def _err(e):
    return max(abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))),
               abs(math.degrees(angle_error(e.closing_angle, e.target_closing_angle))))


def test_a_speed_change_at_run_time_keeps_the_timing_through_revisions_on_the_topics(domain_id, tmp_path):
    bag = tmp_path / 'bag'
    with EngineGraph(cylinders=2, valves_per_cylinder=2, rpm=3000, domain_id=domain_id, record=bag) as g:
        g.run_cycles(4, timeout=120)
        c0 = g.cycles()
        for name, value in (('speed_ramp_rpm_per_s', 2000.0), ('engine_speed_rpm', 5000.0)):
            (r,) = g.set_params(g.crank, **{name: value})
            assert r.successful, r.reason
        g.run_cycles(5, timeout=240)
        revised = {vid: v.revised for vid, v in g.ecu.core.valves.items()}
        replaced = {p.plant.valve_id: p.plant.commands_revised for p in g.plants}
        assert sum(revised.values()) > 0 and replaced == revised  # every revision reached its plant
        assert all(p.plant.rejected == 0 and p.plant.missed == 0 for p in g.plants)
        events = [e for e in g.obs.events if e.cycle >= c0]
        assert len(events) >= 4 * 4 and max(map(_err, events)) < 1.0
        # (the ECU's diagnostics count them)
        g.wait_for(lambda: (g.diagnostic('hvts/ecu') or (0, '', {}))[2].get('commands_revised')
                   == str(sum(revised.values())), timeout=30)
        # a stranger's revision naming a command of the ECU's stream: refused, counted, nothing changed.
        # The clock is held meanwhile (stop_after_cycles), so that the ECU sends no command of the
        # number the stranger takes (it raced the ECU's next command and came out_of_order)
        plant = next(p.plant for p in g.plants if p.plant.valve_id == 'cyl1_intake1')
        pub = g.observer.create_publisher(SolenoidCommandArray, '/cyl1/solenoid_commands', RELIABLE)
        (r,) = g.set_params(g.crank, stop_after_cycles=g.cycles())
        assert r.successful, r.reason
        ecu_valve = g.ecu.core.valves['cyl1_intake1']
        g.wait_for(lambda: pub.get_subscription_count() >= 1 and g.crank.core.done()
                   and plant.heard == (g.ecu.core.epoch, ecu_valve.seq), timeout=30)
        pub.publish(SolenoidCommandArray(commands=[SolenoidCommand(
            valve_id='cyl1_intake1', command=SolenoidCommand.OPEN, execution_time=g.sim_time() + 0.01,
            sequence=ecu_valve.seq + 1, ecu_epoch=g.ecu.core.epoch, supersedes=2**64 - 1)]))
        g.wait_for(lambda: plant.rejected_by['unknown_superseded'] == 1, timeout=30)
        assert plant.rejected == 1, plant.rejected_by
        (r,) = g.set_params(g.crank, stop_after_cycles=0)
        assert r.successful, r.reason
        c1 = g.cycles()
        g.run_cycles(2, timeout=120)
        later = [e for e in g.obs.events if e.valve_id == 'cyl1_intake1' and e.cycle > c1]
        assert later and max(map(_err, later)) < 1.0  # the genuine stream goes on
    # the analysis of the bag counts each valve's revisions, and draws only the commands applied
    rec, summary, _ = analyze_bag(bag)
    assert summary['commands_revised'] == {vid: n for vid, n in revised.items() if n}
    n_sent = sum(sum(1 for c in rec.commands if c[0] == vid) for vid in revised)
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:  # every command of these valves in the bag, the revisions among them
        conns = [c for c in r.connections if c.msgtype == 'hvts_msgs/msg/SolenoidCommandArray']
        in_bag = sum(1 for c, _, raw in r.messages(connections=conns)
                     for m in r.deserialize(raw, c.msgtype).commands if m.valve_id in revised)
    assert n_sent == len(rec.commands) and in_bag == n_sent + sum(revised.values())  # (the stranger's,
    # naming nothing recorded, is drawn)
