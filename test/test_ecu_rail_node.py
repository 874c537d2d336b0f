"""ecu_node's rail_ids: the RailState topics it follows, their samples reaching the core, and
bad ids refused by name."""
import pytest
from rclpy.parameter import Parameter

from hvts_ros.model.params import ParameterError
from hvts_ros.nodes.common import RELIABLE

BASE = [Parameter('cylinders', value=1), Parameter('valves_per_cylinder', value=2)]


def _rail_topics(ecu):
    """The RailState topics the ECU node reads (its readers on its TakenReaders node) and none on
    the node itself (a batch wakes no callback)."""
    from hvts_msgs.msg import RailState
    assert not [s for s in ecu.subscriptions if s.msg_type is RailState]
    return sorted(s.topic_name for s in ecu.takes.node.subscriptions if s.msg_type is RailState)


def test_ecu_node_follows_the_rails_named(ros_context, spin_nodes):
    """The samples of a rail named reach the core at the next crank state (the watchdog, which
    takes them too every 0.1 s, stopped here)."""
    import rclpy
    from hvts_msgs.msg import CrankState, RailState

    from hvts_ros.nodes.ecu_node import EcuNode
    ecu = EcuNode(context=ros_context, parameter_overrides=BASE + [Parameter('rail_ids', value=['bank_a'])])
    feeder = rclpy.create_node('feeder', context=ros_context)
    pub = feeder.create_publisher(RailState, '/bank_a/state', RELIABLE)
    crank = feeder.create_publisher(CrankState, '/crank_state', RELIABLE)
    for t in ecu.timers:
        t.cancel()
    spin = spin_nodes(ecu, feeder)
    assert _rail_topics(ecu) == ['/bank_a/state']
    spin(30.0, until=lambda: pub.get_subscription_count() >= 1 and crank.get_subscription_count() >= 1, period=0.01)
    pub.publish(RailState(rail_id='bank_a', valve_ids=['cyl1_intake1', 'cyl1_exhaust1', 'cyl2_intake1'],
                          time=[1e-4, 2e-4], rail_pressure=[14.6e6, 14.5e6]))
    spin(0.3)
    assert 'bank_a' not in ecu.core.rails  # (held in its reader until a crank state)
    state = CrankState(crank_signal=True)
    state.header.stamp.nanosec = 5_000_000
    crank.publish(state)
    spin(10.0, until=lambda: 'bank_a' in ecu.core.rails, period=0.01)
    track = ecu.core.rails['bank_a']
    assert track.valve_ids == ('cyl1_intake1', 'cyl1_exhaust1') and track.newest == (2e-4, 14.5e6)
    assert all(v.rail == 'bank_a' and v.sens is not None for v in ecu.core.valves.values())


def test_ecu_node_without_rails_subscribes_to_none(ros_context):
    from hvts_ros.nodes.ecu_node import EcuNode
    ecu = EcuNode(context=ros_context, parameter_overrides=BASE + [Parameter('rail_ids', value=[])])
    try:
        assert _rail_topics(ecu) == []
    finally:
        ecu.destroy_node()
    ecu = EcuNode(context=ros_context, parameter_overrides=BASE)  # the default: the bench's engine rail
    try:
        assert _rail_topics(ecu) == ['/rail/state']
    finally:
        ecu.destroy_node()


@pytest.mark.parametrize('value, name', [(['ok', 'bad id'], 'rail_ids[1]'), ('rail', 'rail_ids'), (3, 'rail_ids')])
def test_ecu_node_refuses_bad_rail_ids_by_name(ros_context, value, name):
    from hvts_ros.nodes.ecu_node import EcuNode
    with pytest.raises(ParameterError, match=rf"'{name.replace('[', '.').replace(']', '.')}' = "):
        EcuNode(context=ros_context, parameter_overrides=BASE + [Parameter('rail_ids', value=value)])


@pytest.mark.slow
def test_the_ecu_of_a_graph_follows_each_rail_of_its_engine(domain_id):
    """One rail per plant_container (two rails): the ECU process hears both (its diagnostics give
    each rail's newest pressure)."""
    from hvts_ros.harness import EngineGraph
    with EngineGraph(domain_id=domain_id, cylinders=2, valves_per_cylinder=2, rpm=5000, rail='process',
                     processes=True, plants_per_process=2) as g:
        assert sorted(g.rails) == ['rail1', 'rail2']
        g.run_cycles(3, timeout=120)
        g.wait_for(lambda: {'rail_pressure_pa/rail1', 'rail_pressure_pa/rail2'} <= set(
            (g.diagnostic('hvts/ecu') or (0, '', {}))[2]), timeout=30)
        values = g.diagnostic('hvts/ecu')[2]
    for r in ('rail1', 'rail2'):
        assert 13e6 < float(values[f'rail_pressure_pa/{r}']) < 15.3e6, (r, values)


def test_ecu_node_takes_again_while_events_a_plant_status_announced_are_on_their_way(ros_context, spin_nodes):
    """In lockstep a plant status that announces events the ECU has not read yet (they travel on
    another topic and may come after it) arms the ECU's retry of its take; the retry stops once
    they are read, and a status that announces none arms nothing."""
    import rclpy
    from hvts_msgs.msg import PlantStatus, ValveEvent, ValveEventArray

    from hvts_ros.nodes.ecu_node import EcuNode
    ecu = EcuNode(context=ros_context, parameter_overrides=BASE)
    feeder = rclpy.create_node('feeder', context=ros_context)
    status = feeder.create_publisher(PlantStatus, '/plant_status', RELIABLE)
    events = feeder.create_publisher(ValveEventArray, '/valve_events', RELIABLE)
    spin = spin_nodes(ecu, feeder)
    assert spin(30.0, until=lambda: status.get_subscription_count() >= 1 and events.get_subscription_count() >= 1,
                period=0.01)

    def announce(n):
        status.publish(PlantStatus(valve_id=['cyl1_intake1'], events_published=[n]))
    announce(3)  # the first status of a valve: what it published before is no debt
    assert spin(10.0, until=lambda: 'cyl1_intake1' in ecu._owed, period=0.01)
    assert ecu._retry.is_canceled()
    announce(5)  # two more than read
    assert spin(10.0, until=lambda: not ecu._retry.is_canceled(), period=0.001)
    events.publish(ValveEventArray(events=[ValveEvent(valve_id='cyl1_intake1')]))
    events.publish(ValveEventArray(events=[ValveEvent(valve_id='cyl1_intake1')]))
    assert spin(10.0, until=lambda: ecu.events_seen['cyl1_intake1'] == 2 and ecu._retry.is_canceled(), period=0.001)


def test_a_plant_process_events_reach_the_ecu_in_arrays_and_an_array_too_long_is_refused_whole(ros_context,
                                                                                               spin_nodes):
    """nodes.common.PlantReports sends the events of a tick in arrays of at most
    MAX_EVENTS_PER_ARRAY (two valves' 300 each: 256, 256, 88), each event's fields as given and stamped with
    its seating time, then the PlantStatus; the ECU reads every event of every array. An array of
    more events than that, from another writer, is refused whole (counted, logged): the ECU
    reads none of its events."""
    import math
    import random

    import rclpy
    from hvts_msgs.msg import PlantStatus, ValveEvent, ValveEventArray

    from hvts_ros.nodes.common import PlantReports
    from hvts_ros.nodes.ecu_node import EcuNode
    from hvts_ros.schema import EVENT_FIELDS, MAX_EVENTS_PER_ARRAY, PlantStatusData, ValveEventData
    from hvts_ros.wire import s_to_sec_nanosec, stamp_to_s
    ecu = EcuNode(context=ros_context, parameter_overrides=BASE)
    plants = rclpy.create_node('plants', context=ros_context)
    reports = PlantReports(2).bind(plants, '/plant_status', '/valve_events')
    heard, statuses = [], []
    plants.create_subscription(ValveEventArray, '/valve_events', heard.append, RELIABLE)
    plants.create_subscription(PlantStatus, '/plant_status', statuses.append, RELIABLE)
    stray = plants.create_publisher(ValveEventArray, '/valve_events', RELIABLE)
    spin = spin_nodes(ecu, plants)
    assert spin(30.0, until=lambda: reports.events_pub.get_subscription_count() >= 2
                and reports.pub.get_subscription_count() >= 2, period=0.01)
    rnd = random.Random(4)
    valves = list(ecu.core.valves)  # (the ECU's two)
    sent = {v: [ValveEventData(valve_id=v, cycle=k, open_sequence=2 * k + 1, seating_time=0.995 + k * 1e-6,
                               peak_lift=rnd.random(), opening_angle=math.nan) for k in range(300)] for v in valves}
    for v in valves:
        reports.tick(v, 1.0, PlantStatusData(valve_id=v, sim_time=1.0), sent[v])
    assert spin(10.0, until=lambda: all(ecu.events_seen[v] == 300 for v in valves) and len(heard) == 3
                and statuses, period=0.01)
    n = MAX_EVENTS_PER_ARRAY
    assert [len(m.events) for m in heard] == [n, n, 600 - 2 * n]
    assert all(stamp_to_s(m.header.stamp) == 1.0 for m in heard)
    got = [e for m in heard for e in m.events]
    for e, want in zip(got, [e for v in valves for e in sent[v]]):
        assert (e.header.stamp.sec, e.header.stamp.nanosec) == s_to_sec_nanosec(want.seating_time)
        assert all(getattr(e, k) == getattr(want, k) or math.isnan(getattr(want, k)) for k in EVENT_FIELDS), e
    assert len(statuses) == 1 and sorted(statuses[0].valve_id) == sorted(valves)
    seen = dict(ecu.events_seen)
    refused = ecu._read_events.refused
    stray.publish(ValveEventArray(events=[ValveEvent(valve_id='cyl1_intake1')] * (MAX_EVENTS_PER_ARRAY + 1)))
    assert spin(10.0, until=lambda: ecu._read_events.refused == refused + 1, period=0.01)
    assert ecu.events_seen == seen
