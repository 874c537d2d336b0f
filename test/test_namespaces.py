"""Engine namespaces on real nodes: two engines side by side on one ROS domain, each under
its own namespace, hear only themselves; a plant's topics are under its node namespace in
every hosting; a bag is analysed for the engine it names."""
import time
from collections import Counter

import pytest

from hvts_ros.analysis import BagError, read_bag
from hvts_ros.engine import angle_error
from hvts_ros.harness import EngineGraph
from hvts_ros.model.params import ParameterError
from hvts_ros.schema import (command_topic, engine_namespace, engine_topic, parent_namespace, plant_node_name,
                             state_topic)

CYCLES = 6
RPM = {'/engine_a': 2000.0, '/engine_b': 4000.0}  # a cross-talk would mix two cycle periods


def _spin_all(graphs, pred, timeout=300.0):
    """Spin the graphs' executors in turn (both engines run in this process, interleaved)."""
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, 'the engines did not get there in time'
        for g in graphs:
            g.executor.spin_once(timeout_sec=0.002)


def _check_own_events(g, rpm):
    """Each valve actuates once per complete cycle, at this engine's speed and targets."""
    events = list(g.obs.events)
    per = Counter((e.valve_id, e.cycle) for e in events)
    assert max(per.values()) == 1, per  # an event of the other engine (same valve ids) would double one
    for vid in g.ids:
        assert all(per[(vid, c)] == 1 for c in range(1, CYCLES - 1)), (vid, per)
        opens = sorted(e.opening_time for e in events if e.valve_id == vid)
        period = 2 * 60.0 / rpm  # [s] one 720 deg cycle at the set point
        for a, b in zip(opens, opens[1:]):
            assert b - a == pytest.approx(period, rel=2e-3), (vid, opens)
    for e in events:
        if e.cycle >= 2:
            assert abs(angle_error(e.opening_angle, e.target_opening_angle)) < 0.0175  # 1 deg CA
    assert g.obs.crank.speed == pytest.approx(rpm * 2 * 3.141592653589793 / 60, rel=1e-9)


def test_namespace_helpers_resolve_as_rcl_does():
    assert engine_namespace('/') == '/' and engine_namespace('engine_a/') == '/engine_a'
    assert engine_topic('/', 'crank_state') == '/crank_state'
    assert engine_topic('/engine_a', command_topic('cyl1_intake1')) == '/engine_a/cyl1/solenoid_commands'
    assert command_topic('cyl3_exhaust2') == command_topic('cyl3_intake1') == 'cyl3/solenoid_commands'
    assert state_topic('cyl1_intake1', '/engine_a') == '/engine_a/cyl1_intake1/state'
    assert plant_node_name('cyl1_intake1') == '/cyl1_intake1/plant_node'
    assert parent_namespace('/engine_a/cyl1_intake1') == '/engine_a' and parent_namespace('/cyl1_intake1') == '/'
    for bad in ('/engine a', '/1engine', '//x', 7):
        with pytest.raises(ParameterError, match='namespace'):
            engine_namespace(bad)


@pytest.mark.graph
def test_two_engines_in_two_namespaces_share_one_domain_without_cross_talk(domain_id, monkeypatch, tmp_path):
    """Both in lockstep in this process on ROS_DOMAIN_ID (the harness honours it), spun in
    turn; a recorder in the root hears both, and the analysis reads one engine of its bag."""
    from rclpy.parameter import Parameter

    from hvts_ros.nodes.recorder_node import RecorderNode
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    opts = dict(cylinders=1, valves_per_cylinder=2, crank_params={'stop_after_cycles': CYCLES})
    with EngineGraph(namespace='engine_a', rpm=RPM['/engine_a'], **opts) as a, \
            EngineGraph(namespace='/engine_b', rpm=RPM['/engine_b'], **opts) as b:
        assert a.domain_id == b.domain_id == domain_id and a.namespace == '/engine_a'
        wanted = a.recorded_topics | b.recorded_topics
        # every writer of a wanted topic in either graph, and its matched readers before the root
        # recorder: the recorder hears a message only once that writer has matched its reader
        # (a reader that sees the writer is not enough: graph b's plants do not wait for it, and
        # a volatile writer sends nothing it published before it matched)
        writers = [(pub, pub.get_subscription_count()) for g in (a, b) for n in g.nodes
                   for pub in n.publishers if pub.topic_name in wanted]
        assert {pub.topic_name for pub, _ in writers} >= {engine_topic(g.namespace, 'valve_events') for g in (a, b)}
        # in the root: every topic of the domain (closed with graph a, which destroys its nodes)
        both = RecorderNode(context=a.ctx,
                            parameter_overrides=[Parameter('bag_path', value=str(tmp_path / 'both'))])
        a._add(both)
        end = time.monotonic() + 60.0
        while not (wanted <= both.subscribed_topics()
                   and all(pub.get_subscription_count() > before for pub, before in writers)):
            assert time.monotonic() < end, (wanted - both.subscribed_topics(),
                                            [pub.topic_name for pub, before in writers
                                             if pub.get_subscription_count() <= before])
            time.sleep(0.05)  # (no spin: the clocks stay at t = 0 meanwhile)
            both._discover()
        _spin_all([a, b], lambda: all(g.cycles() >= CYCLES for g in (a, b)))
        for g in (a, b):
            g.ecu._diagnostics()
        end = time.monotonic() + 0.5
        _spin_all([a, b], lambda: time.monotonic() > end)
        # the recorder has every event the observer has before graph b's writers go
        end = time.monotonic() + 10.0
        _spin_all([a, b], lambda: both.counts.get('/engine_b/valve_events', 0) >= len(b.obs.events)
                  or time.monotonic() > end)
        topics = {t for t, _ in a.observer.get_topic_names_and_types()}
        for g in (a, b):
            _check_own_events(g, RPM[g.namespace])
            for vid in g.ids:  # node and topic namespace agree
                (info,) = g.observer.get_publishers_info_by_topic(state_topic(vid, g.namespace))
                assert (info.node_namespace, info.node_name) == (f'{g.namespace}/{vid}', 'plant_node')
            # /diagnostics is shared: each engine's statuses carry its namespace
            assert g.obs.diagnostics[f'{g.namespace[1:]}/hvts/ecu'].hardware_id == f'{g.namespace[1:]}/ecu'
            assert g.diagnostic('hvts/ecu') is not None
        assert {'/engine_a/crank_state', '/engine_b/crank_state', '/engine_a/cyl1/solenoid_commands',
                '/engine_b/cyl1_exhaust1/state', '/engine_a/clock', '/engine_b/valve_events'} <= topics
        for t in ('/crank_state', '/clock', '/valve_events', '/plant_status'):  # nothing in the root
            assert a.observer.count_publishers(t) == 0, t
        n_b = len(b.obs.events)
        bag = both.path
    assert bag.exists()
    with pytest.raises(BagError, match='engine_a'):
        read_bag(bag)  # two engines: which one?
    rec = read_bag(bag, namespace='/engine_b')
    assert rec.namespace == '/engine_b' and len(rec.events) == n_b
    assert rec.crank['speed'].max() == pytest.approx(RPM['/engine_b'] * 2 * 3.141592653589793 / 60)
    # one timeline per engine: each crank state logged at its own stamp, each event at the sim time
    # of its own engine when it came (the tick it seated in: at or after its seating, within a
    # few ticks), although the two engines' sim times run apart (4000 against 2000 rpm)
    from rosbags.highlevel import AnyReader
    tick = 5e-3
    with AnyReader([bag]) as r:
        for ns in RPM:
            conns = [c for c in r.connections if c.topic in (f'{ns}/crank_state', f'{ns}/valve_events')]
            seen = Counter()
            for c, log_ns, raw in r.messages(conns):
                st = r.deserialize(raw, c.msgtype).header.stamp
                lag = log_ns * 1e-9 - (st.sec + st.nanosec * 1e-9)
                if c.topic.endswith('crank_state'):
                    assert abs(lag) <= 1e-9, (c.topic, lag)
                else:
                    assert -1e-9 <= lag <= 3 * tick, (c.topic, lag)
                seen[c.topic] += 1
            assert min(seen.values()) > 0 and len(seen) == 2, seen


@pytest.mark.graph
@pytest.mark.parametrize('plants_per_process', [1, 2])
@pytest.mark.slow
def test_a_namespaced_engine_of_node_processes_keeps_every_name_under_its_namespace(
        domain_id, tmp_path, plants_per_process):
    """One process per node (-r __ns:=/engine_c, each lone plant -r __ns:=/engine_c/<valve>) or
    the plants in a plant_container under /engine_c (each plant node remapped below it)."""
    bag = tmp_path / 'bag'
    with EngineGraph(cylinders=1, valves_per_cylinder=2, processes=True, plants_per_process=plants_per_process,
                     namespace='/engine_c', domain_id=domain_id, record=bag,
                     crank_params={'stop_after_cycles': 4}) as g:
        g.run_cycles(4, timeout=300)
        g.spin_for(0.3)
        expected = {('crank_node', '/engine_c'), ('ecu_node', '/engine_c'), ('recorder_node', '/engine_c'),
                    ('plant_node', '/engine_c/cyl1_intake1'), ('plant_node', '/engine_c/cyl1_exhaust1')}
        if plants_per_process > 1:
            expected.add(('plant_container', '/engine_c'))
        # the ROS graph is eventually consistent (each participant's node list is a message of
        # its own): a loaded machine can deliver one late, so wait for it a bounded time
        try:
            g.wait_for(lambda: expected <= set(g.observer.get_node_names_and_namespaces()), timeout=10.0)
        except TimeoutError:
            pass  # the assertion below names what is missing
        nodes = set(g.observer.get_node_names_and_namespaces())
        for vid in g.ids:
            (info,) = g.observer.get_publishers_info_by_topic(f'/engine_c/{vid}/state')
            assert (info.node_namespace, info.node_name) == (f'/engine_c/{vid}', 'plant_node')
        # a relative node name is this engine's
        (r,) = g.set_remote_params('cyl1_exhaust1/plant_node', fault='none')
        assert r.successful
        n_events = len(g.obs.events)
        assert n_events >= 2 * 2  # complete cycles 1 and 2
    assert expected <= nodes and all(ns.startswith('/engine_c') for _, ns in nodes), nodes
    rec = read_bag(bag)  # found by type under the namespace
    assert rec.namespace == '/engine_c' and len(rec.events) == n_events and set(rec.samples) == set(g.ids)
    assert all(t.startswith('/engine_c/') or t == '/diagnostics' for t in rec.counts), rec.counts


def test_a_plant_whose_namespace_does_not_end_in_its_valve_id_is_refused(ros_context):
    from rclpy.parameter import Parameter

    from hvts_ros.nodes.plant_node import PlantNode
    with pytest.raises(ParameterError, match=r"'__ns' = '/engine_a' is invalid: allowed <engine namespace>/cyl1_i"):
        PlantNode(context=ros_context, namespace='/engine_a',
                  parameter_overrides=[Parameter('valve_id', value='cyl1_intake1')])
