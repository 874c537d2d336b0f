"""Live view of a running engine in Foxglove without foxglove_bridge (`hvts view`, `hvts bench --live`).

A Foxglove WebSocket server (PyPI foxglove-sdk; protocol foxglove.sdk.v1) inside a ROS process
relays two topics of the engine as they come off the wire, as CDR bytes never decoded:
joint_states (sensor_msgs/JointState, joint_state_node) and crank_state (hvts_msgs/CrankState).
Each is one channel named after the resolved topic (/joint_states, /crank_state in the root
namespace) with its ROS 2 message definition (schema encoding ros2msg, message encoding cdr),
which Foxglove decodes as it does through foxglove_bridge, so one layout
(config/foxglove_layout.json) serves both ways. The log time of each message is its
header.stamp (sim time) [ns]. A channel without a subscribed client costs one callback per
message and no copy.

`hvts view` attaches to an engine already running on a domain; when nothing publishes
joint_states there it computes them in its own process (a JointStateNode, --cylinders and
--valves-per-cylinder naming the valves). `hvts bench --live` runs the joint_state_node in the
graph and this server in the bench process.
"""
from __future__ import annotations

import contextlib
import struct
import sys
import time
from pathlib import Path

from .schema import CRANK_STATE_TOPIC, JOINT_STATES_TOPIC

# (relative topic, ROS 2 type) of each relayed topic
RELAYED = ((JOINT_STATES_TOPIC, 'sensor_msgs/msg/JointState'), (CRANK_STATE_TOPIC, 'hvts_msgs/msg/CrankState'))
DEFAULT_PORT = 8765  # the Foxglove WebSocket default


def layout_path() -> Path:
    """The shipped Foxglove layout: share/hvts_ros/config (colcon or the venv's ament index), else
    the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory
        p = Path(get_package_share_directory('hvts_ros')) / 'config' / 'foxglove_layout.json'
        if p.exists():
            return p
    except Exception:  # not in the ament index: the source tree
        pass
    return Path(__file__).resolve().parents[1] / 'config' / 'foxglove_layout.json'


def message_definition(msgtype: str) -> str:
    """The ros2msg text of msgtype with its dependencies, as foxglove_bridge and rosbag2 give it."""
    from rosbags.typesys import Stores, get_typestore

    from .nodes.recorder_node import register_type
    store = get_typestore(Stores.ROS2_JAZZY)
    register_type(store, msgtype)
    return store.generate_msgdef(msgtype, ros_version=2)[0]


def _stamp_ns(raw: bytes) -> int | None:
    """header.stamp [ns] of a CDR message that begins with a std_msgs/Header (None for bytes too
    short to hold one: the viewer then logs it at its arrival)."""
    if len(raw) < 12:
        return None
    sec, nanosec = struct.unpack_from('<iI' if raw[1] & 1 else '>iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


class LiveView:
    """The Foxglove WebSocket server relaying `node`'s joint_states and crank_state (node's namespace).
    port 0: a free port (see .port). The node must be spun by its executor."""

    def __init__(self, node, host: str = '127.0.0.1', port: int = DEFAULT_PORT, option: str = '--port'):
        import foxglove

        from .model.params import ParameterError
        from .nodes.common import RELIABLE
        from .nodes.recorder_node import message_class
        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f'hvts {node.get_namespace()}', host=host, port=port,
                                                context=self.ctx)
        except RuntimeError as exc:  # e.g. the port is taken
            raise ParameterError(option, port, f'a TCP port free on {host} (0: any free one)', str(exc)) from None
        self.channels = {}
        for topic, msgtype in RELAYED:
            name = node.resolve_topic_name(topic)
            schema = foxglove.Schema(name=msgtype, encoding='ros2msg', data=message_definition(msgtype).encode())
            ch = foxglove.Channel(name, schema=schema, message_encoding='cdr', context=self.ctx)
            self.channels[name] = ch
            node.create_subscription(message_class(msgtype), topic, lambda raw, ch=ch: self._relay(ch, raw),
                                     RELIABLE, raw=True)
        self.host = host

    @staticmethod
    def _relay(ch, raw: bytes):
        if ch.has_sinks():
            ch.log(raw, log_time=_stamp_ns(raw))

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return f'ws://{self.host}:{self.port}'

    def banner(self) -> str:
        return (f'Foxglove WebSocket server on {self.url} ({", ".join(self.channels)}): in Foxglove, Open '
                f'connection > Foxglove WebSocket > {self.url}; layout {layout_path()}')

    def close(self):
        self.server.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def live_view(g, args):
    """For `hvts bench --live`: a LiveView on the graph's observer (spun by the graph), or nothing."""
    if not getattr(args, 'live', False):
        return contextlib.nullcontext()
    view = LiveView(g.observer, host=args.live_host, port=args.live_port, option='--live-port')
    quiet = getattr(args, 'quiet', False) or getattr(args, 'json', False)  # (stdout: the verdict or JSON only)
    print(f'[bench] {view.banner()}', flush=True, file=sys.stderr if quiet else sys.stdout)
    return view


def run_view(args) -> int:
    """`hvts view`: attach to the engine on a domain until SIGINT/SIGTERM (its normal end: exit code 0)."""
    import signal

    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from .engine import valve_ids, valves_in_graph
    from .dds import default_domain_id
    from .nodes.common import make_executor
    from .schema import engine_namespace
    domain = args.domain_id if args.domain_id is not None else default_domain_id()
    ns = engine_namespace(args.namespace)  # ParameterError for a malformed one
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    from .dds import use_profiles
    use_profiles()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('hvts_view', namespace=ns, context=ctx)
    executor = make_executor(ctx)
    executor.add_node(node)
    joint_states = view = None
    try:
        view = LiveView(node, host=args.host, port=args.port)
        print(f'[view] ROS domain {domain}, namespace {node.get_namespace()}; {view.banner()}', flush=True)
        topic = node.resolve_topic_name(JOINT_STATES_TOPIC)
        compute_at = time.monotonic() + args.wait  # discovery of the engine's publishers
        given = None if args.cylinders is None else valve_ids(args.cylinders, args.valves_per_cylinder or 4)
        seen, said = None, False
        while not stop:
            executor.spin_once(timeout_sec=0.1)
            if joint_states is None and args.joint_states != 'no' and time.monotonic() > compute_at \
                    and (args.joint_states == 'yes' or node.count_publishers(topic) == 0):
                ids = given
                if ids is None:  # the engine's valves, from its plants' state topics
                    found = valves_in_graph(node.get_topic_names_and_types(), ns)
                    ids, seen = (found if found and found == seen else None), found
                    if ids is None:
                        if not found and not said:
                            said = True
                            print(f'[view] no valve state topic under {node.get_namespace()} yet: waiting for '
                                  "the engine's plants", flush=True)
                        compute_at = time.monotonic() + 0.5  # (a set that holds still for 0.5 s)
                        continue
                from .nodes.joint_state_node import JointStateNode
                joint_states = JointStateNode(context=ctx, namespace=ns, parameter_overrides=[
                    Parameter('valve_ids', value=list(ids))])
                executor.add_node(joint_states)
                why = f'nothing publishes {topic}' if args.joint_states == 'auto' else '--joint-states yes'
                print(f'[view] {why}: joint states of {len(ids)} valves computed here ('
                      + ('--cylinders' if given else 'found on the graph') + f': {", ".join(ids)})', flush=True)
    finally:
        if view is not None:
            view.close()
        for n in (joint_states, node):
            if n is not None:
                executor.remove_node(n)
                n.destroy_node()
        executor.shutdown()
        ctx.try_shutdown()
    print(f'[view] stopped by {signal.Signals(stop[0]).name}', file=sys.stderr, flush=True)
    return 0
