"""The harness as a user's test tool: a third-party ECU, written against hvts_msgs and rclpy
only, tested against the simulated engine (crank, plants, observer) that the harness puts
around it. This is the example a user copies: the ECU opens cylinder 1's intake valve
at a fixed crank angle each cycle, open loop."""
import math
import time

import pytest
from hvts_msgs.msg import CrankState, SolenoidCommand, SolenoidCommandArray, ValveEventArray
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from rclpy.qos import QoSProfile, ReliabilityPolicy

from hvts_ros.harness import EngineGraph

CYCLE = 4 * math.pi  # one engine cycle, 720 deg CA [rad]


class FixedTimingEcu(Node):
    """Open cyl1_intake1 at OPEN_DEG and close it at CLOSE_DEG of every engine cycle.

    From each CrankState (crank angle [rad] in 0..4 pi, speed [rad/s], stamp = sim time) it
    computes when the crank reaches those angles of the next cycle at the present speed,
    and sends the two commands ahead of time; the plant applies each exactly at its
    execution_time. It listens to the valve events (what a closed-loop ECU learns from;
    the plants also wait for that subscription before they join the clock). With report, it
    tells the lockstep crank on ecu_reached the stamp of each crank state it has acted
    on, so that the clock waits for it (EngineGraph(ecu_reports=True))."""
    OPEN_DEG, CLOSE_DEG, SEND_AT_DEG = 10.0, 230.0, 500.0

    def __init__(self, report=False, qos=None, **kwargs):
        super().__init__('my_ecu', **kwargs)
        qos = qos or QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.reached = self.create_publisher(Clock, 'ecu_reached', qos) if report else None
        self.pub = self.create_publisher(SolenoidCommandArray, 'cyl1/solenoid_commands', qos)
        self.create_subscription(CrankState, 'crank_state', self.on_crank, qos)
        self.events = []  # every ValveEvent (a plant process sends those of one crank state in one array)
        self.create_subscription(ValveEventArray, 'valve_events', lambda m: self.events.extend(m.events), qos)
        self.epoch = time.time_ns()  # identifies this command stream [ns]
        self.sequence = 0
        self.sent_for_cycle = -1

    def on_crank(self, m: CrankState):
        self.schedule(m)
        if self.reached is not None:
            self.reached.publish(Clock(clock=m.header.stamp))

    def schedule(self, m: CrankState):
        t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        if m.speed <= 0 or math.degrees(m.angle) < self.SEND_AT_DEG or self.sent_for_cycle >= m.cycle + 1:
            return
        self.sent_for_cycle = m.cycle + 1
        out = SolenoidCommandArray()  # the cylinder's commands of this crank state, in one message
        out.header.stamp = m.header.stamp
        for command, deg in ((SolenoidCommand.OPEN, self.OPEN_DEG), (SolenoidCommand.CLOSE, self.CLOSE_DEG)):
            self.sequence += 1
            c = SolenoidCommand(valve_id='cyl1_intake1', command=command, sequence=self.sequence,
                                ecu_epoch=self.epoch, cycle=m.cycle + 1, target_angle=math.radians(deg),
                                execution_time=t + (CYCLE - m.angle + math.radians(deg)) / m.speed)
            c.header.stamp = m.header.stamp
            out.commands.append(c)
        self.pub.publish(out)


# in process, one executor runs the ECU's callbacks between the crank's ticks; with plant
# processes the ECU reports on ecu_reached, or its commands could reach them late
@pytest.mark.parametrize('processes,report', [(False, False), (True, True)])
@pytest.mark.slow
def test_a_third_party_ecu_against_the_simulated_engine(domain_id, processes, report):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id, processes=processes,
                     ecu=lambda context: FixedTimingEcu(context=context, report=report), ecu_reports=report,
                     crank_params={'stop_after_cycles': 4}) as g:
        g.run_cycles(4, timeout=180)
        g.spin_for(0.2)
        errors = g.timing_errors(from_cycle=1, valve='cyl1_intake1')
        status = g.obs.status['cyl1_intake1']
        events = [e for e in g.obs.events if e.valve_id == 'cyl1_intake1']
        assert len(g.ecu.events) == len(events)  # the ECU heard every event
    assert [e[1] for e in errors] == [1, 2, 3]  # one actuation per cycle from the first it could command
    assert all(e.peak_lift > 7.5e-3 for e in events)  # full lift
    assert status.missed_deadlines == 0 and status.rejected_commands == 0
    # open loop: the valve crosses the timing threshold later than the angle commanded (the
    # hydraulic delay), by the same amount every cycle at constant speed
    opening = [e[2] for e in errors]
    assert all(5.0 < d < 90.0 for d in opening), opening
    assert max(opening) - min(opening) < 0.5, opening
    assert not [e for e in g.obs.events if e.valve_id == 'cyl1_exhaust1']  # never commanded


def test_an_ecu_with_rclpy_default_qos_drives_the_plants_without_a_qos_warning(domain_id, capfd):
    """An ECU written from the README alone publishes with rclpy's default QoS (depth 10:
    reliable, volatile). Its commands reach the plants, and nothing warns: its writer logged
    'incompatible QoS ... DURABILITY' for each plant's command-history reader (TRANSIENT_LOCAL,
    for the ECU's kept commands), which a writer that keeps none does not need."""
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id,
                     ecu=lambda context: FixedTimingEcu(context=context, qos=10),
                     crank_params={'stop_after_cycles': 4}) as g:
        g.run_cycles(4, timeout=180)
        g.spin_for(0.2)
        cycles = [e[1] for e in g.timing_errors(from_cycle=1, valve='cyl1_intake1')]
    assert cycles == [1, 2, 3]
    err = capfd.readouterr().err
    assert 'incompatible QoS' not in err, err


def test_fault_injection_through_the_parameter_service(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id, processes=True,
                     ecu=lambda context: FixedTimingEcu(context=context, report=True), ecu_reports=True) as g:
        g.run_cycles(2, timeout=180)
        (r,) = g.set_remote_params('/cyl1_intake1/plant_node', fault='stuck_spool')
        assert r.successful, r.reason
        c = g.cycles()
        g.run_cycles(3, timeout=180)
        late = [e for e in g.obs.events if e.valve_id == 'cyl1_intake1' and e.cycle > c + 1]
    assert not late  # a seized spool: commands are received and have no effect


def test_a_third_party_ecu_as_its_own_process(domain_id):
    """ecu= a command line: the harness starts it on the graph's domain and stops it. It reports
    on ecu_reached (ecu_reports=True): in lockstep the clock would not wait for it
    otherwise, and a process of its own falls behind such a clock."""
    import sys
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id, ecu_reports=True,
                     ecu=[sys.executable, __file__], crank_params={'stop_after_cycles': 4}) as g:
        g.run_cycles(4, timeout=180)
        g.spin_for(0.2)
        cycles = [e[1] for e in g.timing_errors(from_cycle=1, valve='cyl1_intake1')]
        proc = g.ecu_proc
    assert cycles == [1, 2, 3]
    assert proc.poll() is not None  # stopped with the graph


if __name__ == '__main__':  # the ECU as a process of its own (ROS_DOMAIN_ID from the environment)
    import rclpy
    rclpy.init()
    node = FixedTimingEcu(report=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
