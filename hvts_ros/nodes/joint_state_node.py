"""joint_state_node: the engine as sensor_msgs/JointState, the ROS adapter of
hvts_ros.joint_states.JointStateCore (joints, units and alignment: see there).

In: crank_state (CrankState, every tick) and each valve's ValveState batches
(<engine>/<valve_id>/state). Out: joint_states (sensor_msgs/JointState, one per crank
tick: name = crank + every valve id, position = crank angle [rad] / lift [m], velocity =
crank speed [rad/s] / valve velocity [m/s], effort empty, header.stamp = the tick's sim
time), the standard topic that Foxglove (through foxglove_bridge or `hvts view`) and
PlotJuggler plot without plugins. Names are relative, in the engine namespace.

    ros2 run hvts_ros joint_state_node --ros-args -p cylinders:=1

It only listens: no start gate and no lockstep handshake wait for it. Parameters
(read-only): valve_ids (the valves, in that order), else cylinders and valves_per_cylinder
(engine.valve_ids order), and max_lag (how long a silent valve may hold the ticks). A tick emitted without
the sample of a valve that was heard and went silent is logged at WARN (throttled), naming the valves; one
before a valve's first sample (a node that joined a running engine, plants not yet publishing) is not.
"""
from __future__ import annotations

import array

from hvts_msgs.msg import CrankState, ValveState
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ..engine import parse_valve_id, valve_ids
from ..joint_states import VALVE_STATE_LAYOUT, JointStateCore, valve_state_samples
from ..model.params import ParameterError
from ..schema import CRANK_STATE_TOPIC, JOINT_STATES_TOPIC, state_topic
from ..parameters import node_spec
from .common import RELIABLE, LogThrottle, RawInput, declare_all, s_to_stamp, stamp_to_s

if tuple(ValveState.get_fields_and_field_types())[:len(VALVE_STATE_LAYOUT)] != VALVE_STATE_LAYOUT:
    raise ImportError(f'joint_state_node reads ValveState fields {VALVE_STATE_LAYOUT} from the wire in this '
                      f'order: ValveState.msg has {tuple(ValveState.get_fields_and_field_types())}')


class JointStateNode(Node):
    def __init__(self, **kwargs):
        super().__init__('joint_state_node', **kwargs)
        v = declare_all(self, node_spec('joint_state_node'))
        n_cyl, vpc, max_lag, given = v['cylinders'], v['valves_per_cylinder'], v['max_lag'], v['valve_ids']
        ids = list(given) if given else valve_ids(n_cyl, vpc)
        for vid in ids:
            parse_valve_id(vid, 'valve_ids')
        if len(set(ids)) != len(ids):
            raise ParameterError('valve_ids', ids, 'distinct valve ids')
        self.core = JointStateCore(ids, max_lag)
        self._throttle = LogThrottle()
        self.pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, RELIABLE)
        self.create_subscription(CrankState, CRANK_STATE_TOPIC, self._on_crank, RELIABLE)
        ns = self.get_namespace()
        for vid in self.core.valve_ids:  # raw: 3 of its 8 arrays are read (a malformed batch refused: RawInput)
            read = RawInput(self, valve_state_samples, state_topic(vid, ns))
            self.create_subscription(ValveState, state_topic(vid, ns), self._on_state(vid, read), RELIABLE, raw=True)
        self.n_published = 0
        self.msg = JointState(name=list(self.core.name))  # one message, its names set once
        self.get_logger().info(f'joint states of the crank and {len(self.core.valve_ids)} valves on '
                               f'{self.resolve_topic_name(JOINT_STATES_TOPIC)}; waiting for '
                               f'{self.resolve_topic_name(CRANK_STATE_TOPIC)} and the valve states')

    def _on_crank(self, m: CrankState):
        self._publish(self.core.on_crank(stamp_to_s(m.header.stamp), m.angle, m.speed))

    def _on_state(self, vid: str, read: RawInput):
        """The callback of vid's raw state batches."""
        def on_state(raw):
            samples = read(raw)
            if samples is not None:
                self._publish(self.core.on_valve_state(vid, *samples))
        return on_state

    def _publish(self, records):
        for r in records:
            m = self.msg
            m.position, m.velocity = array.array('d', r.position), array.array('d', r.velocity)
            m.header.stamp = s_to_stamp(r.stamp)
            self.pub.publish(m)
            self.n_published += 1
            if r.missing and self._throttle.due('missing', 1.0):
                self.get_logger().warning(f'joint state at {r.stamp:.4f} s without samples of '
                                          f'{", ".join(r.missing)} (NaN): no state within max_lag')

    def finish(self, timeout=None):
        """Log the stop (run_node calls this on SIGINT/SIGTERM)."""
        self.get_logger().info(f'joint_state_node stops after {self.n_published} joint states '
                               f'({self.core.n_missing} with silent valves, {self.core.n_unheard} before a '
                               "valve's first sample)")


def main(args=None):
    from .common import run_node
    return run_node(JointStateNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
