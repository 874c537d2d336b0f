"""plant_container: the plant nodes of several valves in one process, on one executor.

ROS 2 composition for the plants: each valve is still its own plant_node, with its
own name (<engine>/<valve_id>/plant_node), parameters, topics, diagnostics and run-time
parameter service, exactly as `ros2 run hvts_ros plant_node` would start it; only the
process, the DDS participant, the executor and the integration are shared: the valves of
the container are integrated together (model.valve.SharedBank), one kernel call per clock
tick with the valves in SIMD lanes, bit-identical to one process per plant. It costs less
CPU than one process per plant, because the crank states reach one participant once
instead of once per process and the integration is batched.

    ros2 run hvts_ros plant_container --ros-args -p "valve_ids:=[cyl1_intake1, cyl1_intake2]" \\
        --params-file config/engine.yaml

Supply rail: with rail_id set (read-only, and rail.<name> for each model.params.RailParams
field, e.g. rail.accumulator_volume), one rail feeds every valve of the container and is
integrated together with them as one ODE (model.valve.RailBank); its samples go out as
hvts_msgs/RailState on <engine>/<rail_id>/state after each step. rail_id '' (the default):
each valve has its own regulated supply (the paper's model).

Parameters: valve_ids (string array) on the container node <engine>/plant_container; every
other -p and params-file entry reaches each plant node as it would a lone plant_node
(`/**/plant_node:` sections and `/**` apply to all of them; `/<valve_id>/plant_node:` to one).
Namespace: the container's own is the engine namespace (`-r __ns:=/engine_a` moves it with
its engine); each plant node gets <engine>/<valve_id> by a remap of its own, which rcl
applies before the process-wide one. The container subscribes to crank_state once for all
its plants, and to the command topic of each cylinder of its valves (one SolenoidCommandArray
per cylinder and crank state, each command to its valve's plant): count it as one subscriber in
the crank's start_gate_subscribers. Like a lone plant_node it also reads each cylinder's
command history while its plants join (fan_out, CommandHistory): a command sent before its
live reader matched still reaches its plant; the plants' join waits for the live stream.
"""
from __future__ import annotations

from rclpy.node import Node
from rclpy.parameter import Parameter

from hvts_msgs.msg import CrankState

from ..model.params import ParameterError
from ..model.valve import BankPool
from ..schema import CRANK_STATE_TOPIC, PLANT_STATUS_TOPIC, VALVE_EVENTS_TOPIC, command_topic, plant_namespace
from ..cdr import RawReader
from ..parameters import node_spec
from .common import RELIABLE, PlantReports, RawInput, declare_param
from .plant_node import CommandHistory, LiveCommands, PlantNode
from .rail import declare_rail, RailPublisher

RAIL_SAMPLE_DECIMATION = 10  # rail samples every 10th grid point (100 us at the default dt)


def fan_out(boot: Node, plants: list, reports: PlantReports) -> CommandHistory:
    """The subscriptions of one process's plants (PlantNode(fanout=True)), made on boot, the
    process's own node in the engine namespace: crank_state once, each plant taking the state in
    turn, and each cylinder's command topic once, its commands to their plants (LiveCommands: in
    real time taken at each crank state, in lockstep a callback each).

    And, as a lone plant_node has, the readers of each cylinder's command history (CommandHistory),
    made while a plant waits to join and when a live reader matches a new writer, once the topic
    has a writer that keeps a history (the ECU's): a command the ECU sent before the live reader
    matched (at the first crank state of a run started by hand, or of a container that restarts)
    comes in through it, instead of never reaching its plant (the lockstep crank then waited 3 s
    for that plant and left it out); destroyed once it brings nothing new. boot's destroy_node
    destroys them first. Returns the CommandHistory."""
    # (a raw take: rclpy's typed one costs about 20 us more; a malformed one refused: RawInput)
    read_crank = RawInput(boot, RawReader(CrankState), CRANK_STATE_TOPIC)
    by_topic: dict = {}
    for p in plants:
        by_topic.setdefault(command_topic(p.valve_id), []).append(p)
    live = LiveCommands(boot, by_topic, reports)
    for topic, group in by_topic.items():
        for p in group:
            p.live, p.live_topic = live, topic  # (PlantNode._apply: a status_period set at run time)
    history = CommandHistory(boot, live, by_topic, reports)

    def on_crank(msg):
        history.on_crank()
        for p in plants:
            p.on_crank(msg)
    boot.create_subscription(CrankState, CRANK_STATE_TOPIC, read_crank.to(on_crank), RELIABLE, raw=True)
    destroy = boot.destroy_node

    def destroy_node():
        history.destroy()
        return destroy()
    boot.destroy_node = destroy_node
    return history


def plant_container():
    """The container node and one PlantNode per entry of its valve_ids parameter."""
    boot = Node('plant_container')
    ids = list(declare_param(boot, node_spec('plant_container')['valve_ids']))
    if not ids or len(set(ids)) != len(ids):
        boot.destroy_node()
        raise ParameterError('valve_ids', ids, 'a non-empty list of distinct valve ids (cyl<N>_intake<M> '
                             'or cyl<N>_exhaust<M>)')
    nodes = [boot]
    # the valves integrated together: with a rail, as one ODE with it; else in shared banks (one
    # dt, NB valves per bank)
    try:
        rail = declare_rail(boot, RAIL_SAMPLE_DECIMATION)
    except BaseException:
        boot.destroy_node()
        raise
    pool = BankPool()

    def bank_for(dt):
        return pool if rail is None else rail.bank_for(dt)

    try:
        ns = boot.get_namespace()  # the engine's
        # one ValveEventArray and one PlantStatus a tick for all
        reports = PlantReports(len(ids)).bind(boot, PLANT_STATUS_TOPIC, VALVE_EVENTS_TOPIC)
        for vid in ids:
            # a node's own __ns remap beats the process-wide one, which moved the container
            nodes.append(PlantNode(valve_id=vid, namespace=plant_namespace(vid, ns), bank_for=bank_for,
                                   fanout=True, reports=reports, parameter_overrides=[Parameter('valve_id', value=vid)],
                                   cli_args=['--ros-args', '-r', f'__ns:={plant_namespace(vid, ns)}']))
        plants = nodes[1:]
        if rail is not None:  # its samples go out after each step of the rail that completes a batch
            rail.valve_ids = list(ids)
            pub = RailPublisher(boot, rail)
            rail.on_step = pub.publish
            def finish():  # the last, partial batch
                pub.publish(flush=True)
                return [pub.pub]
            boot.finish = finish

        fan_out(boot, plants, reports)
    except BaseException:
        for n in nodes:
            n.destroy_node()
        raise
    return nodes


def main(args=None):
    from .common import run_node
    return run_node(plant_container, args)


if __name__ == '__main__':
    raise SystemExit(main())
