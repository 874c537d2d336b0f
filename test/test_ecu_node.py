"""ecu_node's first crank state: one that came on its own, not one of a backlog (an ECU started
while the engine runs hears the states that piled up meanwhile in a burst; commands timed from
them would reach the plants late)."""
import math

from rclpy.parameter import Parameter

from hvts_ros.nodes.common import RELIABLE

BASE = [Parameter('cylinders', value=1), Parameter('valves_per_cylinder', value=2), Parameter('rail_ids', value=[])]
SPEED = 3000 * 2 * math.pi / 60  # [rad/s]


def _state(t):
    from hvts_msgs.msg import CrankState
    a = SPEED * t
    m = CrankState(angle=a % (4 * math.pi), speed=SPEED, speed_setpoint=SPEED, cycle=int(a // (4 * math.pi)),
                   crank_signal=True)
    m.header.stamp.sec, m.header.stamp.nanosec = int(t), round((t - int(t)) * 1e9)
    return m


def _ecu_and_crank(ros_context, spin_nodes):
    import rclpy
    from hvts_msgs.msg import CrankState

    from hvts_ros.nodes.ecu_node import EcuNode
    ecu = EcuNode(context=ros_context, parameter_overrides=BASE)
    feeder = rclpy.create_node('feeder', context=ros_context)
    crank = feeder.create_publisher(CrankState, '/crank_state', RELIABLE)
    spin = spin_nodes(feeder)
    assert spin(30.0, until=lambda: crank.get_subscription_count() >= 1, period=0.01)
    return ecu, crank, spin


def test_an_ecu_passes_over_the_crank_states_that_piled_up_before_it_spun(ros_context, spin_nodes):
    """40 states wait in the ECU's reader before its executor spins: none is acted on (its clock
    does not start, no command goes out); the next one, 10 ms later on its own, is."""
    import time
    ecu, crank, spin = _ecu_and_crank(ros_context, spin_nodes)
    sent = []
    ecu._emit = lambda out, _emit=ecu._emit: (sent.extend(out.commands), _emit(out))
    for k in range(1, 41):
        crank.publish(_state(k * 5e-3))
    time.sleep(0.3)  # (delivered into the reader: nothing spins the ECU yet)
    spin = spin_nodes(ecu)
    spin(1.0, until=lambda: ecu.crank_states_passed_over >= 40, period=0.01)
    assert ecu.crank_states_passed_over == 40 and ecu.core.last_clock == -math.inf and not sent
    time.sleep(0.01)
    crank.publish(_state(41 * 5e-3))
    assert spin(10.0, until=lambda: ecu.core.last_clock == 41 * 5e-3, period=0.005)
    assert ecu.crank_states_passed_over == 40


def test_an_ecu_acts_on_its_first_crank_state_at_once(ros_context, spin_nodes):
    """The first state this ECU hears, alone (an engine's start): acted on."""
    ecu, crank, spin = _ecu_and_crank(ros_context, spin_nodes)
    spin = spin_nodes(ecu)
    crank.publish(_state(5e-3))
    assert spin(10.0, until=lambda: ecu.core.last_clock == 5e-3, period=0.005)
    assert ecu.crank_states_passed_over == 0
