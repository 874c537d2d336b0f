"""distributed.missing_in: what an engine's graph lacks before its crank may start, from the
endpoints of its state and command topics (a plain view of the graph, as graph_missing collects
it from rclpy)."""
import pytest

from hvts_ros.distributed import missing_in

pytestmark = pytest.mark.unit
A, B, ECU, REC = 'container_a', 'container_b', 'ecu', 'recorder'  # participants


def graph(hosts: dict, readers: dict) -> dict:
    """hosts: valve -> the participant publishing its state; readers: cylinder topic -> the
    participants subscribed to it (the ECU publishes, the recorder reads everything)."""
    g = {f'/{v}/state': ([('plant_node', p)], [('recorder_node_takes', REC)]) for v, p in hosts.items()}
    for t, ps in readers.items():
        g[t] = ([('ecu_node', ECU)], [('plant_container', p) for p in ps] + [('recorder_node_takes', REC)])
    return g


def test_each_valve_needs_a_command_reader_in_its_own_process():
    valves = ['cyl1_intake1', 'cyl1_exhaust1']
    # one container hosting both valves, reading the cylinder's topic: nothing missing
    assert missing_in(graph({v: A for v in valves}, {'/cyl1/solenoid_commands': [A]}), valves) == []
    # the cylinder split over two containers, the second one's reader not yet matched: named
    got = missing_in(graph({'cyl1_intake1': A, 'cyl1_exhaust1': B}, {'/cyl1/solenoid_commands': [A]}), valves)
    assert got == ['/cyl1/solenoid_commands: no subscription of the plant of cyl1_exhaust1 (or its plant_container)']
    assert missing_in(graph({'cyl1_intake1': A, 'cyl1_exhaust1': B}, {'/cyl1/solenoid_commands': [A, B]}),
                      valves) == []


def test_a_plant_not_up_an_ecu_not_up_and_no_recorder_are_named():
    g = graph({'cyl1_intake1': A}, {'/cyl1/solenoid_commands': [A]})
    got = missing_in(g, ['cyl1_intake1', 'cyl1_exhaust1'])
    assert got == ['/cyl1_exhaust1/state: no publisher (the plant of cyl1_exhaust1)']
    g['/cyl1/solenoid_commands'] = ([], [('plant_container', A)])
    got = missing_in(g, ['cyl1_intake1'])
    assert got == ['/cyl1/solenoid_commands: no publisher (the ECU)',
                   '/cyl1/solenoid_commands: no subscription of the recorder']
    assert missing_in(g, ['cyl1_intake1'], recorder=False) == ['/cyl1/solenoid_commands: no publisher (the ECU)']
